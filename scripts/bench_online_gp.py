"""The GP map of the missions with its hyper-parameters carried from ping to ping: map error,
outcomes and time on the validation missions (CPU, one thread per process).

    .venv/bin/python scripts/bench_online_gp.py [--values 0,10,15,20] [--workers 2] [--quick]

``closed_loop_missions`` flies a GP map built online, one SGPR fit per ping (60 Adam steps,
about 2 s a ping at 1,000 returns: most of the notebook's time). Consecutive pings see the same
seabed a few metres apart, so :class:`studyutils.recon.baselines.OnlineGP` starts each ping's
fit from the last ping's hyper-parameters and runs fewer steps. For each ``--values`` W
(``gp_warm_iterations``; 0 = every ping fit afresh, the reference and the study's setting), the
notebook's validation routes are flown by the GP map at k = 0 exactly as the notebook flies them
(the same mission set, seeds and cache, so the notebook reuses the reference's flights): per W
the mean over the routes of the map's mean and 68.3 % quantile depth error with the paired
difference from the reference (90 % bootstrap interval over the routes), goals reached,
violations and collisions, and the median compute of one sonar period. Its answer (every W
tried makes the maps clearly worse) is why the study keeps W = 0 (docs/decisions.md).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studyutils.nav import missions as mi  # noqa: E402
from studyutils.study import config, seeding, stats  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--values", default="0,10,15,20", help="gp_warm_iterations values, the reference first")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="the quick preset's mission set")
    a = ap.parse_args()
    values = [int(v) for v in a.values.split(",")]
    cfg = config.preset_for(a.quick, 0)
    ms = mi.study_set(a.quick, mi.fast_sampling()[0])
    surface, tile = mi.nav_tile(ms.family, cfg.seed, cfg.data.nav_tile_m)
    missions, _ = mi.draw_missions(surface, tile, ms, seed=0, feasible=lambda m: mi.oracle_flies(m, ms, cfg))
    val = [m for m in missions if m.split == "validation"]
    runs = {}
    for w in values:
        s = replace(ms, gp_warm_iterations=w)
        runs[w] = mi.fly_all([("gp", r, 0, 0.0, s, cfg) for r in val], workers=a.workers, progress=False)
    print(f"GP map on {len(val)} validation missions (k = 0, seed 0), {cfg.preset} preset; reference: W = {values[0]}")
    rng = seeding.stream(0, "bench_online_gp")
    for w in values:
        row = [f"W = {w:>2}:"]
        for name in ("map_error_mean_m", "map_error_q683_m"):
            x = np.array([r[name] for r in runs[w]])
            ref = np.array([r[name] for r in runs[values[0]]])
            d, lo, hi = stats.paired_bootstrap(x, ref, rng, 2000)
            m = ref.mean()
            row.append(f"{name[10:-2]} {x.mean():.3f} m ({100 * d / m:+.1f} % [{100 * lo / m:+.1f}, {100 * hi / m:+.1f}])")
        period = np.concatenate([r["period_ms"] for r in runs[w]])
        row.append(f"goals {sum(r['reached'] for r in runs[w])}/{len(val)}, violations "
                   f"{sum(r['violation'] for r in runs[w])}, collisions {sum(r['collided'] for r in runs[w])}, "
                   f"period median {np.median(period):.0f} ms")
        print("  ".join(row), flush=True)


if __name__ == "__main__":
    main()
