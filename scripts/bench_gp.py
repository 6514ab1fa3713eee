"""The GP baseline's hyper-parameter fit on a subset of a large frame: CD and time (CPU, one thread).

    .venv/bin/python scripts/bench_gp.py [--family ur|rm|both] [--frames 12] [--values 0,2000,4000]
                                         [--inputs 4000+4,2000+4] [--iterations 60]

GP's frames grow to about 17,000 returns where it is the oracle of the temporal-context
benchmark (a 4,000-return frame joined with its 4 past frames), and its hyper-parameter fit
(60 Adam steps on the SGPR marginal likelihood) grows with them. ``fit_points`` = S fits the
hyper-parameters on S of the returns drawn at random and conditions the posterior on all of
them (``baselines.gp_reconstruction``). For each S (0 = every return, the reference), on
``--frames`` validation frames spread over each set's validation split, at the benchmark's
largest GP inputs (N and N / 2 returns per frame with 4 past frames): mean CD against the ground
truth, its paired difference from the reference with a 90 % bootstrap interval (relative to the
reference's mean CD), and the median time of a frame (thread CPU). ``--inputs`` picks other
inputs ("returns+past frames", e.g. ``1000+0``, the sparse single frames) and ``--iterations``
other fit lengths (each with every ``--values``; the first pair is the reference).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studyutils.recon import baselines, gate, methods, metrics  # noqa: E402
from studyutils.sim import dataset as dsm  # noqa: E402
from studyutils.study import config, seeding, stats  # noqa: E402


def bench(family: str, n_frames: int, values: list[int], inputs: list[tuple[int, int]], iterations: list[int]) -> None:
    cfg = config.preset_for(False, 0)
    ds = dsm.build_dataset(cfg, family, progress=False)
    val = ds.indices("val")
    picks = val[np.linspace(0, len(val) - 1, min(n_frames, len(val))).round().astype(int)]
    n = cfg.data.points_per_frame
    settings = [(it, s) for it in iterations for s in values]
    for returns, past in inputs:
        density = None if returns == n else returns
        cds = {k: [] for k in settings}
        secs = {k: [] for k in settings}
        sizes = []
        for i in picks:
            frame, _ = methods.model_inputs(ds, int(i), cfg, density=density, past=past)
            kept = frame[gate.outlier_gate(frame, cfg.model.gate_m)]
            sizes.append(len(kept))
            for it, s in settings:
                rng = seeding.stream(0, f"methods/gp/{int(i)}")
                t = time.thread_time()
                out = baselines.gp_reconstruction(kept, cfg.data.points_out, rng, iterations=it, fit_points=s)
                secs[it, s].append(time.thread_time() - t)
                cds[it, s].append(metrics.chamfer_distance(out, ds.gt[int(i)]))
        ref = np.asarray(cds[settings[0]])
        mean = float(ref.mean())
        rng = seeding.stream(0, "bench_gp")
        print(f"{family}: {len(picks)} validation frames at {returns} returns + {past} past frames "
              f"(GP input {int(np.median(sizes)):,} returns median, {min(sizes):,}-{max(sizes):,}); "
              f"{settings[0][0]} iterations, fit_points {settings[0][1]} = the reference", flush=True)
        for it, s in settings:
            diff, lo, hi = stats.paired_bootstrap(cds[it, s], ref, rng, 2000)
            print(f"  {it:>3} iterations, fit_points {s:>6}: CD {np.mean(cds[it, s]):.4f} m, {100 * diff / mean:+.2f} % "
                  f"[{100 * lo / mean:+.2f}, {100 * hi / mean:+.2f}], {np.median(secs[it, s]):.1f} s a frame", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--family", choices=["ur", "rm", "both"], default="both")
    ap.add_argument("--frames", type=int, default=12, help="validation frames per set")
    ap.add_argument("--values", default="0,2000,4000", help="fit_points values, the reference first")
    ap.add_argument("--inputs", default="4000+4,2000+4", help="returns+past frames of each input, comma-separated")
    ap.add_argument("--iterations", default="60", help="Adam steps of the fit, the reference first")
    a = ap.parse_args()
    torch.set_num_threads(1)
    inputs = [tuple(int(x) for x in v.split("+")) for v in a.inputs.split(",")]
    for fam in (("ur", "rm") if a.family == "both" else (a.family,)):
        bench(fam, a.frames, [int(v) for v in a.values.split(",")], inputs, [int(v) for v in a.iterations.split(",")])


if __name__ == "__main__":
    main()
