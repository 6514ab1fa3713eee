"""The Table IV benchmarks' harness (studyutils.bench): timing helpers and the isolated-process entry."""

import importlib.util
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from studyutils import bench


def test_time_repeats_calls_warmup_plus_repeats_and_orders_its_percentiles():
    calls = []
    out = bench.time_repeats(lambda: calls.append(1), repeats=7, warmup=2)
    assert len(calls) == 9 and out["repeats"] == 7
    assert 0 <= out["p10_ms"] <= out["median_ms"] <= out["p90_ms"]


def test_run_isolated_names_this_module_and_refuses_unknown_benchmarks(monkeypatch):
    with pytest.raises(ValueError, match="unknown benchmark 'gpu'"):
        bench.run_isolated("gpu")
    # the child process runs ``python -m <module>``: that module must be this one (it moved from
    # studyutils.study.benchmark), and its arguments must round-trip through JSON
    seen = []
    run = subprocess.run

    def fake_run(cmd, **kwargs):  # the benchmark's child only; others (platform's uname) run
        if cmd[0] != bench.sys.executable:
            return run(cmd, **kwargs)
        seen.append(cmd)
        return subprocess.CompletedProcess(cmd, 0, stdout='{"median_ms": 1.0}\n', stderr="")

    monkeypatch.setattr(bench.subprocess, "run", fake_run)
    out = bench.run_isolated("mppi", preset="quick", samples=16)
    assert len(seen) == 1 and seen[0][1] == "-m" and seen[0][3] == "mppi"
    assert json.loads(seen[0][4]) == {"preset": "quick", "samples": 16}
    spec = importlib.util.find_spec(seen[0][2])
    assert spec is not None and Path(spec.origin).resolve() == Path(bench.__file__).resolve()
    assert out["median_ms"] == 1.0 and out["cpus"] is not None


def test_build_map_timed_equals_build_map():
    from studyutils.nav import ptm

    cfg = ptm.PTMConfig(x0_m=0.0, y0_m=0.0, size_m=20.0, resolution_m=1.0, occupancy_backend="none")
    rng = np.random.default_rng(0)
    frames = [np.column_stack([rng.uniform(-8, 8, 400), rng.uniform(-8, 8, 400), 30 + rng.normal(0, 0.1, 400)])
              for _ in range(2)]
    poses = np.stack([np.eye(4), np.eye(4)])
    poses[:, :2, 3] = [[10.0, 10.0], [11.0, 9.0]]
    tmap, took = bench.build_map_timed(frames, poses, cfg)
    ref = ptm.build_map(frames, poses, cfg).layers()
    assert took.shape == (2,) and (took > 0).all()
    for k, layer in tmap.layers().items():
        np.testing.assert_array_equal(layer, ref[k])
    assert tmap.layers()["valid"].sum() > 100
    with pytest.raises(ValueError, match="one pose per frame"):
        bench.build_map_timed(frames, poses[:1], cfg)
