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


def rule_comparison(path: Path, checkpoint: str) -> dict:
    """The cell rule against its alternatives on one file (in this process, the defaults of
    ``map``): each map of the same soundings and reconstructed points against the raw map."""
    from studyutils.nav import gridding, mapfile
    from studyutils.nav.ptm import PTMConfig, TerrainMap
    from studyutils.recon.checkpoint import load_checkpoint
    from studyutils.study.config import SAMPLER_SETTINGS

    recon = load_checkpoint(checkpoint, device="cpu")[0]
    survey = mapfile.open_survey([path])
    grid = mapfile.plan_grid(survey)
    fast = recon.sampling.updated(**SAMPLER_SETTINGS["fast"])
    smap = mapfile.survey_map(survey, recon, grid=grid, sampling=fast)
    pts, var, meas = smap.cloud, smap.cloud_variance, smap.cloud_measured
    cells = grid.cell_of(pts[:, 0], pts[:, 1])
    raw = gridding.grid_cells(grid, cells[meas], pts[meas, 2], var[meas], meas[meas]).depth
    maps = {"measured first, median + gate (the rule)": smap.layers.depth,
            "median + gate over all points": gridding.grid_cells(grid, cells, pts[:, 2], var, meas,
                                                                 dense=len(pts) + 1).depth}
    side = max(grid.nx, grid.ny) * grid.resolution_m  # the navigation map: a square tile, x north
    tmap = TerrainMap(PTMConfig(x0_m=grid.y0_m, y0_m=grid.x0_m, size_m=side, resolution_m=grid.resolution_m,
                                occupancy_backend="none"))
    n0, e0 = survey.origin_ne
    local = np.column_stack([pts[:, 1], pts[:, 0], pts[:, 2]])  # (north, east, depth) absolute
    tmap.update(local, np.eye(4), np.maximum(var, 1e-4))
    maps["navigation map (Kalman, shallowest wins)"] = tmap.layers()["depth"][:grid.ny, :grid.nx]
    out = {}
    for name, depth in maps.items():
        both = np.isfinite(raw) & np.isfinite(depth)
        d = np.abs(raw - depth)[both]
        out[name] = {"median_abs_diff_m": float(np.median(d)), "p99_abs_diff_m": float(np.percentile(d, 99)),
                     "cells": int(np.isfinite(depth).sum()), "cells_raw": int(np.isfinite(raw).sum()),
                     "above_surface": int((depth[np.isfinite(depth)] <= 0).sum())}
    return out


def sparse_comparison(path: Path, checkpoint: str, keep: float = 0.02, seed: int = 0) -> dict:
    """What the reconstruction buys where soundings are few: the file thinned to ``keep`` of its
    soundings (each frame its own seeded draw), mapped raw and with the model, each map against
    the raw map of the whole file (the reference: every sounding) on the reference's cells."""
    from studyutils.nav import mapfile
    from studyutils.recon.checkpoint import load_checkpoint
    from studyutils.study.config import SAMPLER_SETTINGS
    from studyutils.study.seeding import stream

    recon = load_checkpoint(checkpoint, device="cpu")[0]
    fast = recon.sampling.updated(**SAMPLER_SETTINGS["fast"])
    full = mapfile.open_survey([path])
    grid = mapfile.plan_grid(full)
    ref = mapfile.survey_map(full, None, grid=grid).layers.depth

    def thinned():
        survey = mapfile.open_survey([path])
        src = survey.sources[0]
        whole = src.frames

        def frames():
            for k, (pts, pose, t) in enumerate(whole()):
                rng = stream(seed, f"bench/thin/{k}")
                yield pts[rng.random(len(pts)) < keep], pose, t

        src.frames = frames
        return survey

    out = {"keep": keep, "reference_cells": int(np.isfinite(ref).sum())}
    depth = {}
    for name, model in (("raw", None), ("ours", recon)):
        smap = mapfile.survey_map(thinned(), model, grid=grid, sampling=fast)
        depth[name] = smap.layers.depth
        both = np.isfinite(ref) & np.isfinite(depth[name])
        d = np.abs(ref - depth[name])[both]
        out[name] = {"cells_of_the_reference": int(both.sum()),
                     "coverage": float(both.sum() / np.isfinite(ref).sum()),
                     "median_abs_diff_m": float(np.median(d)), "p99_abs_diff_m": float(np.percentile(d, 99)),
                     "soundings": int(smap.cloud_measured.sum())}
    new = np.isfinite(ref) & np.isfinite(depth["ours"]) & ~np.isfinite(depth["raw"])
    d = np.abs(ref - depth["ours"])[new]
    out["ours_on_cells_the_thinned_raw_map_lacks"] = {
        "cells": int(new.sum()), "median_abs_diff_m": float(np.median(d)) if len(d) else None,
        "p99_abs_diff_m": float(np.percentile(d, 99)) if len(d) else None}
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
    from studyutils.sim.dataset import training_frame
    from studyutils.study.config import get_preset

    result = {"machine": machine(), "checkpoint": Path(args.checkpoint).name, "files": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name in FILES:
            path = registry.fetch(name)
            src = fio.open_frames(path, train=training_frame(get_preset("full")))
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
            row["cell_rules"] = rule_comparison(path, args.checkpoint)
            row["sparse"] = sparse_comparison(path, args.checkpoint)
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
