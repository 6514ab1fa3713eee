"""Benchmark: `python -m studyutils reconstruct` on every real sonar file of the data registry.

For each file (R2Sonic XTF, EM302 GSF, EM2040 .all) and each worker count, runs the command as a
user would (its own process, one torch thread per process) on the first frames of the file and
reports wall time (process start and checkpoint load included, as a user waits), the command's own
seconds per frame, frames, input and output points per second (of the wall time). Writes
build/bench_real_files.json.

    .venv/bin/python scripts/bench_real_files.py [--checkpoint data/checkpoints/ur_ours_full.pt]
        [--frames 6] [--pings-per-frame 10] [--workers 1 2]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studyutils.io import frames as fio, registry  # noqa: E402
from studyutils.bench import machine  # noqa: E402

FILES = ("r2sonic_xtf", "noaa_em302_gsf", "belgica_em2040_all")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=str(ROOT / "data/checkpoints/ur_ours_full.pt"))
    ap.add_argument("--frames", type=int, default=None, help="the first frames of each file (default: all)")
    ap.add_argument("--pings-per-frame", type=int, default=10)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in FILES:
            path = registry.fetch(name)
            source = fio.open_frames(path, args.pings_per_frame, max_frames=args.frames)
            n_in = sum(len(f) for f, _, _ in source.frames())
            for k in args.workers:
                out = Path(tmp) / f"{name}_{k}.npz"
                cmd = [sys.executable, "-m", "studyutils", "reconstruct", "--checkpoint", args.checkpoint,
                       "--input", str(path), "--output", str(out), "--pings-per-frame", str(args.pings_per_frame),
                       "--workers", str(k)] + (["--max-frames", str(args.frames)] if args.frames else [])
                start = time.perf_counter()
                run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
                wall = time.perf_counter() - start
                if run.returncode != 0:
                    print(run.stderr[-2000:], file=sys.stderr)
                    return run.returncode
                with np.load(out) as f:
                    n_out, n_frames = len(f["points"]), len(f["poses"])
                said = re.search(r"\(([0-9.]+) s per frame", run.stdout)  # the command's own reconstruction time
                row = {"file": name, "workers": k, "frames": n_frames, "points_in": n_in, "points_out": n_out,
                       "wall_s": round(wall, 2), "s_per_frame_reconstruct": float(said.group(1)) if said else None,
                       "points_in_per_s": round(n_in / wall, 1), "points_out_per_s": round(n_out / wall, 1)}
                rows.append(row)
                print(json.dumps(row), flush=True)
    dest = ROOT / "build" / "bench_real_files.json"
    dest.parent.mkdir(exist_ok=True)
    dest.write_text(json.dumps({"machine": machine(), "checkpoint": Path(args.checkpoint).name,
                                "pings_per_frame": args.pings_per_frame, "rows": rows}, indent=1) + "\n")
    print(f"wrote {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
