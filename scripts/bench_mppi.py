"""Time one MPPI planning cycle against a baseline revision, interleaved.

The same map, state and goal as ``studyutils.bench.bench_mppi`` (tab4_runtime's "mppi" rows:
the full preset's ground-truth map of the "ur" navigation tile, K samples, seed 0). The
baseline is the planner as of ``--baseline`` (git; :func:`load_baseline`), loaded beside the
current one; both plan on the same map object. Old and new alternate call by call (the machine is
shared, so only interleaved medians compare), and each call is timed in wall-clock and in
thread CPU time (less sensitive to other processes on the cores).

``--profile`` splits one call into noise sampling, dynamics rollout, map look-up, cost terms and
the rest (noise scaling and clipping, weighting, Savitzky-Golay filter, bookkeeping), by timing
wrappers around the planner's generator, dynamics, cost and map; ``--substeps`` adds cProfile's
split of the baseline's ``auv.rollout`` into its functions.

    STUDYUTILS_DATA_MIRROR=... OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_mppi.py --profile
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studyutils.nav import planner  # noqa: E402


def setup(preset: str = "full", seed: int = 0):
    """(map, state, goal): the scene of ``studyutils.bench.bench_mppi`` (``bench.mppi_scene``)."""
    from studyutils import bench

    return bench.mppi_scene(preset, seed)


def _git_show(rev: str, path: str) -> str | None:
    done = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=ROOT, capture_output=True, text=True)
    return done.stdout if done.returncode == 0 else None


def _load(name: str, src: str, folder: Path):
    path = folder / f"{name}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod                                    # dataclasses look it up
    spec.loader.exec_module(mod)
    return mod


def load_baseline(rev: str):
    """The planner (MPPI, its cost and the fast rollout) as of git revision ``rev``, as separate
    modules: ``nav/mppi.py`` with the ``nav/cost.py`` and ``sim/rollout.py`` of that revision, or,
    at a revision where the planner was one file, its ``nav/planner.py``."""
    folder = Path(tempfile.mkdtemp())
    mppi = _git_show(rev, "studyutils/nav/mppi.py")
    if mppi is None:
        return _load("planner_baseline", _git_show(rev, "studyutils/nav/planner.py"), folder)
    _load("rollout_baseline", _git_show(rev, "studyutils/sim/rollout.py"), folder)
    _load("cost_baseline", _git_show(rev, "studyutils/nav/cost.py"), folder)
    mppi = (mppi.replace("from studyutils.nav.cost import", "from cost_baseline import")
            .replace("from studyutils.sim.rollout import", "from rollout_baseline import"))
    sys.path.insert(0, str(folder))
    return _load("mppi_baseline", mppi, folder)


def interleaved(calls: dict, repeats: int, warmup: int = 3) -> dict:
    """{name: fn} called in turn ``repeats`` times: medians of wall and thread-CPU ms."""
    for _ in range(warmup):
        for fn in calls.values():
            fn()
    wall = {k: [] for k in calls}
    cpu = {k: [] for k in calls}
    for _ in range(repeats):
        for k, fn in calls.items():
            t0, c0 = time.perf_counter(), time.thread_time()
            fn()
            cpu[k].append(1e3 * (time.thread_time() - c0))
            wall[k].append(1e3 * (time.perf_counter() - t0))
    return {k: {"wall_ms": float(np.median(wall[k])), "cpu_ms": float(np.median(cpu[k])),
                "wall_p10_p90_ms": [float(np.percentile(wall[k], 10)), float(np.percentile(wall[k], 90))]}
            for k in calls}


class _Timer:
    def __init__(self):
        self.t = {}

    def wrap(self, name, fn):
        def timed(*args, **kwargs):
            c0 = time.thread_time()
            out = fn(*args, **kwargs)
            self.t[name] = self.t.get(name, 0.0) + time.thread_time() - c0
            return out
        return timed


class _MapProxy:
    """The map with its look-ups timed (``lookup_layers`` only where the map has it)."""

    def __init__(self, tmap, timer):
        self.lookup = timer.wrap("map lookup", tmap.lookup)
        if hasattr(tmap, "lookup_layers"):
            self.lookup_layers = timer.wrap("map lookup", tmap.lookup_layers)


class _RngProxy:
    def __init__(self, rng, timer):
        self.standard_normal = timer.wrap("noise sampling", rng.standard_normal)


def profile(module, tmap, state, goal, samples: int, calls: int = 10, seed: int = 0) -> dict:
    """Thread-CPU ms per command in each part (medians are not needed: sums over ``calls``)."""
    mppi = module.MPPI(module.MPPIConfig(num_samples=samples), seed=seed)
    for _ in range(3):
        mppi.command(state, tmap, goal)
    timer = _Timer()
    mppi.rng = _RngProxy(mppi.rng, timer)
    dyn, cost = mppi.dynamics, mppi.cost
    mppi.dynamics = timer.wrap("dynamics rollout", dyn)
    mppi.cost = timer.wrap("cost (with lookup)", cost)
    proxy = _MapProxy(tmap, timer)
    c0 = time.thread_time()
    for _ in range(calls):
        mppi.command(state, proxy, goal)
    total = time.thread_time() - c0
    t = {k: 1e3 * v / calls for k, v in timer.t.items()}
    out = {"noise sampling": t["noise sampling"], "dynamics rollout": t["dynamics rollout"],
           "map lookup": t["map lookup"], "cost terms": t["cost (with lookup)"] - t["map lookup"]}
    # weighting + SG on the last call's costs, as command computes them
    S, eps = mppi.last_costs, np.zeros((samples, mppi.config.horizon_steps, 3))
    c0 = time.thread_time()
    for _ in range(calls):
        w = np.exp(-(S - S.min()) / mppi.config.lambda_)
        w /= w.sum()
        mppi._sg @ (w @ eps.reshape(samples, -1)).reshape(-1, 3)
    out["weighting + SG filter"] = 1e3 * (time.thread_time() - c0) / calls
    out["rest (noise scaling, clipping, checks)"] = 1e3 * total / calls - sum(out.values())
    out["total"] = 1e3 * total / calls
    return out


def rollout_substeps(samples: int, seed: int = 0) -> dict:
    """cProfile's own time (ms) of auv.rollout's functions, one K-sample rollout."""
    import cProfile
    import pstats

    from studyutils.sim import auv

    rng = np.random.default_rng(seed)
    x0 = np.zeros(12)
    x0[5], x0[6] = np.pi / 4, 1.67
    V = np.clip([0.0, 0.0, 1000.0] + rng.standard_normal((samples, 20, 3)) * [0.15, 0.15, 100.0],
                [-0.26, -0.26, 0.0], [0.26, 0.26, 1525.0])
    auv.rollout(x0, V)
    prof = cProfile.Profile()
    prof.enable()
    auv.rollout(x0, V)
    prof.disable()
    st = pstats.Stats(prof).stats
    rows = {}
    for (file, _, name), (_, _, tt, ct, _) in st.items():
        if file.endswith("vehicle.py"):
            rows[name] = {"own_ms": 1e3 * tt, "cumulative_ms": 1e3 * ct}
    return dict(sorted(rows.items(), key=lambda kv: -kv[1]["own_ms"]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default="516c55e", help="git revision of the old planner.py")
    ap.add_argument("--samples", type=int, nargs="+", default=[512, 1024, 2048])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--profile", action="store_true", help="split one K = 2048 call into parts")
    ap.add_argument("--substeps", action="store_true", help="cProfile of the baseline auv.rollout")
    ap.add_argument("--json", type=Path, help="write the numbers here")
    args = ap.parse_args(argv)
    tmap, state, goal = setup()
    old = load_baseline(args.baseline)
    res = {"baseline": args.baseline, "timings": {}, "profile": {}}
    for k in args.samples:
        a = old.MPPI(old.MPPIConfig(num_samples=k), seed=0)
        b = planner.MPPI(planner.MPPIConfig(num_samples=k), seed=0)
        r = interleaved({"old": lambda: a.command(state, tmap, goal), "new": lambda: b.command(state, tmap, goal)},
                        args.repeats)
        r["ratio_wall"] = r["old"]["wall_ms"] / r["new"]["wall_ms"]
        r["ratio_cpu"] = r["old"]["cpu_ms"] / r["new"]["cpu_ms"]
        res["timings"][k] = r
        print(f"K = {k:5d}: old {r['old']['wall_ms']:6.1f} ms wall ({r['old']['cpu_ms']:6.1f} cpu), "
              f"new {r['new']['wall_ms']:6.1f} ms wall ({r['new']['cpu_ms']:6.1f} cpu), "
              f"ratio {r['ratio_wall']:.2f} wall / {r['ratio_cpu']:.2f} cpu", flush=True)
    if args.profile:
        for name, mod in (("old", old), ("new", planner)):
            runs = [profile(mod, tmap, state, goal, 2048) for _ in range(3)]
            res["profile"][name] = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
        print("\none command at K = 2048, thread-CPU ms (median of 3 x 10 calls)")
        print(f"{'part':40s} {'old':>8s} {'new':>8s}")
        for k in res["profile"]["old"]:
            print(f"{k:40s} {res['profile']['old'][k]:8.2f} {res['profile']['new'][k]:8.2f}")
    if args.substeps:
        res["rollout_substeps"] = rollout_substeps(2048)
        print("\nbaseline auv.rollout at K = 2048, cProfile own / cumulative ms:")
        for k, v in res["rollout_substeps"].items():
            print(f"  {k:20s} {v['own_ms']:8.2f} {v['cumulative_ms']:8.2f}")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
