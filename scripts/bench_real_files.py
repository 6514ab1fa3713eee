"""Benchmark: the ``map`` and ``reconstruct`` commands on every real sonar file of the data registry.

Runs each command as a user would (its own process, one torch thread per process, the defaults:
frames from the frame rule, the fast sampler setting) and reports, per file (R2Sonic XTF, EM302
GSF, EM2040 .all):

- the default map against the raw map of the same file (cells both cover: median and 99th
  percentile of |difference|, cells of each, the shallowest depth) and the targets it is held to
  (median <= 0.10 m or 0.1 % of the depth, 99th percentile <= 0.5 m or 0.5 %, nothing above the
  surface, at least as many cells);
- pings per second of the reconstruction (the command's own time, checkpoint load excluded)
  against the file's ping rate, and the wall time and peak memory of the process;

and, for a survey of copies of the XTF: peak memory of one copy against eight (one mosaic), and
the map of two copies serially against ``--workers 2`` on Dask (equal, and the times).
Writes build/bench_real_files.json.

    .venv/bin/python scripts/bench_real_files.py [--checkpoint data/checkpoints/ur_ours_full.pt]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studyutils.bench import machine  # noqa: E402
from studyutils.io import registry  # noqa: E402

FILES = ("r2sonic_xtf", "noaa_em302_gsf", "belgica_em2040_all")
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def run(args: list[str]) -> dict:
    """Run ``python -m studyutils ARGS``: wall time and stdout."""
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "studyutils", *args], cwd=ROOT, env=ENV, capture_output=True,
                          text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed:\n{proc.stderr[-2000:]}")
    return {"wall_s": time.perf_counter() - start, "stdout": proc.stdout}


def run_measured(args: list[str]) -> dict:
    """As :func:`run`, and the peak resident memory (MB) of the process: the command runs in a
    wrapper that reports its own ``ru_maxrss`` (Dask worker processes are not counted)."""
    code = ("import resource, runpy, sys; sys.argv = ['studyutils'] + sys.argv[1:]\n"
            "try:\n    runpy.run_module('studyutils', run_name='__main__')\n"
            "except SystemExit as e:\n    code = e.code\nelse:\n    code = 0\n"
            "print('PEAK_KB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\n"
            "sys.exit(code)")
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, env=ENV, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed:\n{proc.stderr[-2000:]}")
    peak = re.search(r"PEAK_KB (\d+)", proc.stderr)
    return {"wall_s": wall, "stdout": proc.stdout, "peak_mb": int(peak.group(1)) / 1024 if peak else None}


def layers(path: Path) -> dict:
    import xarray as xr

    with xr.open_dataset(path) as ds:
        return {k: ds[k].load() for k in ("depth", "hits", "measured")}


def agreement(raw: Path, rec: Path) -> dict:
    import xarray as xr

    a, b = layers(raw)["depth"], layers(rec)["depth"]
    a, b = xr.align(a, b, join="outer")
    both = np.isfinite(a.values) & np.isfinite(b.values)
    diff = np.abs(a.values - b.values)[both]
    depth = float(np.nanmedian(a.values))
    out = {"median_depth_m": depth, "cells_raw": int(np.isfinite(a.values).sum()),
           "cells_map": int(np.isfinite(b.values).sum()), "cells_both": int(both.sum()),
           "median_abs_diff_m": float(np.median(diff)), "p99_abs_diff_m": float(np.percentile(diff, 99)),
           "max_abs_diff_m": float(diff.max()), "shallowest_m": float(np.nanmin(b.values))}
    out["targets"] = {"median": out["median_abs_diff_m"] <= max(0.10, 1e-3 * depth),
                      "p99": out["p99_abs_diff_m"] <= max(0.5, 5e-3 * depth),
                      "no_depth_above_surface": out["shallowest_m"] > 0,
                      "at_least_the_raw_cells": out["cells_map"] >= out["cells_raw"]}
    return out


def said(pattern: str, text: str) -> float | None:
    m = re.search(pattern, text)
    return float(m.group(1)) if m else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=str(ROOT / "data/checkpoints/ur_ours_full.pt"))
    ap.add_argument("--copies", type=int, default=8, help="copies of the XTF in the memory test (default 8)")
    args = ap.parse_args()
    from studyutils.io import frames as fio

    result = {"machine": machine(), "checkpoint": Path(args.checkpoint).name, "files": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name in FILES:
            path = registry.fetch(name)
            src = fio.open_frames(path)
            raw, rec = tmp / f"{name}_raw.nc", tmp / f"{name}_map.nc"
            run(["map", "--input", str(path), "--method", "raw", "--output", str(raw)])
            m = run_measured(["map", "--input", str(path), "--checkpoint", args.checkpoint, "--output", str(rec)])
            r = run_measured(["reconstruct", "--input", str(path), "--checkpoint", args.checkpoint,
                              "--output", str(tmp / f"{name}.laz")])
            row = {"frames": src.n_frames, "pings": src.geometry.pings, "ping_rate_hz": src.geometry.ping_rate_hz,
                   "frame_rule": src.settings.describe(src.geometry), "notes": list(src.notes),
                   "map": {**agreement(raw, rec), "wall_s": m["wall_s"], "peak_mb": m["peak_mb"],
                           "pings_per_s": said(r"([0-9.]+) pings per second", m["stdout"])},
                   "reconstruct": {"wall_s": r["wall_s"], "peak_mb": r["peak_mb"],
                                   "pings_per_s": said(r"([0-9.]+) pings per second", r["stdout"])}}
            row["faster_than_the_sonar"] = (row["reconstruct"]["pings_per_s"] or 0) >= row["ping_rate_hz"]
            result["files"][name] = row
            print(name, json.dumps({k: v for k, v in row.items() if k != "notes"}, default=float), flush=True)
        xtf = registry.fetch("r2sonic_xtf")
        survey = {}
        for n in (1, args.copies):
            folder = tmp / f"copies{n}"
            folder.mkdir()
            for i in range(n):
                shutil.copy(xtf, folder / f"line{i}.xtf")
            res = run_measured(["map", "--input", str(folder), "--checkpoint", args.checkpoint,
                                "--output", str(tmp / f"copies{n}.nc")])
            survey[f"{n}_files"] = {"wall_s": res["wall_s"], "peak_mb": res["peak_mb"]}
        survey["peak_ratio"] = survey[f"{args.copies}_files"]["peak_mb"] / survey["1_files"]["peak_mb"]
        folder = tmp / "copies2"
        folder.mkdir()
        for i in range(2):
            shutil.copy(xtf, folder / f"line{i}.xtf")
        timing = {}
        for workers in (1, 2):
            res = run(["map", "--input", str(folder), "--checkpoint", args.checkpoint,
                       "--output", str(tmp / f"w{workers}.nc"), "--workers", str(workers)])
            timing[f"workers_{workers}_wall_s"] = res["wall_s"]
        a, b = layers(tmp / "w1.nc"), layers(tmp / "w2.nc")
        timing["equal"] = all(np.array_equal(a[k].values, b[k].values, equal_nan=True) for k in a)
        survey["two_files"] = timing
        result["survey_of_copies"] = survey
        print("survey", json.dumps(survey), flush=True)
    dest = ROOT / "build" / "bench_real_files.json"
    dest.parent.mkdir(exist_ok=True)
    dest.write_text(json.dumps(result, indent=1, default=float) + "\n")
    print(f"wrote {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
