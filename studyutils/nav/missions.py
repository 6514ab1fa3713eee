"""A mission set where the map decides the outcome: low terrain following over rough relief.

Beyond the paper. :mod:`studyutils.nav.closed_loop` flies one route; at 15 m over the smooth
tile every map gets the vehicle there alike. Here the loop is set where a map's holes and
errors matter (docs/navigation.md, "Missions where the map matters"):

* the rougher navigation tile (RM; slopes up to 34 deg at the 95th percentile);
* terrain following at ``altitude_m`` (3 m) with a sonar gated from 1 m (a small AUV's sonar;
  the paper's 10 m gate sees nothing below a vehicle this low), tilted 35 deg forward;
* 1,000 returns drawn from each ping;
* straight routes of ``length_m`` (40 m) over which the seabed rises at least ``min_rise_m``
  above the line from start to goal: relief taller than the clearance;
* every map built online from the sonar as the vehicle flies (:func:`closed_loop.run`), apart
  from the oracle, which plans on the true seabed (``TerrainMap.from_surface``).

The planner keeps its clearance against a calibrated lower bound, depth - k sigma: sigma is the
map's common std fitted on the validation missions (the 68.3 % quantile of |map depth - true
depth| over the cells those maps observed: a split-conformal 1-std interval), k is chosen on
the same validation missions (:func:`choose_k`). Validation routes lie in the first
``validation_share`` of the tile's north extent, test routes in the rest; the test missions are
flown once, at the chosen k.

Each flown mission is cached as JSON under ``data/cache/missions`` (key: the mission, the loop
settings and the source of the closed loop and everything it imports), so a stopped run resumes.
"""

from __future__ import annotations

import hashlib
import json
import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from multiprocessing import get_context

import numpy as np

from studyutils.nav import closed_loop as cl
from studyutils.nav.cost import CostWeights
from studyutils.nav.ptm import PTMConfig, TerrainMap
from studyutils.recon.checkpoint import source_version
from studyutils.sim import dataset as dsm
from studyutils.study import config as config_mod
from studyutils.study import figures
from studyutils.study.paths import atomic_path, cache_dir
from studyutils.study.seeding import stream

MAPS = ("oracle", "raw", "mid_i", "gp", "lidiff", "ours")
LABELS = {"oracle": "true seabed (oracle)", "raw": "raw input", "mid_i": "Mid-I (gated)", "gp": "GP",
          "lidiff": "LiDiff", "ours": "Ours"}
MISSIONS_VERSION = 1


@dataclass(frozen=True)
class MissionSetConfig:
    """The mission set (defaults: the notebook's full mode)."""

    family: str = "rm"
    """Navigation tile (and the checkpoints' training family)."""
    altitude_m: float = 3.0
    sonar_tilt_deg: float = 35.0
    range_min_m: float = 1.0
    returns_per_frame: int = 1000
    length_m: float = 40.0
    """Straight-line length of a route (m)."""
    min_rise_m: float = 3.0
    """The seabed rises at least this far above the start-goal line somewhere on the route."""
    n_validation: int = 6
    n_test: int = 20
    seeds: int = 3
    """Seeds per test route (validation: 1)."""
    validation_share: float = 0.3
    """Validation routes lie in the first share of the tile's north (x) extent, test routes in the rest."""
    k_grid: tuple[float, ...] = (0.0, 1.0, 2.0, 3.0)
    num_samples: int = 512
    map_resolution_m: float = 1.0
    duration_s: float = 60.0
    sampling: dict = field(default_factory=lambda: {"guidance": 1.0, "steps": 3})
    """Sampler of the diffusion maps (guidance, steps)."""
    gp_warm_iterations: int = 0
    """0 (the study's): the GP map fits every ping afresh; W > 0: every ping after a mission's
    first runs W Adam steps from the last ping's hyper-parameters
    (:class:`~studyutils.recon.baselines.OnlineGP`; measured worse, docs/decisions.md)."""

    def __post_init__(self):
        if self.family not in dsm.LAYOUTS:
            raise ValueError(f"unknown family {self.family!r}: choose one of {', '.join(dsm.LAYOUTS)}")
        if not (0.0 < self.validation_share < 1.0):
            raise ValueError(f"validation_share must lie in (0, 1), got {self.validation_share!r}")
        if int(self.gp_warm_iterations) < 0:
            raise ValueError(f"gp_warm_iterations must be >= 0, got {self.gp_warm_iterations!r}")
        for name in ("n_validation", "n_test", "seeds", "returns_per_frame", "num_samples"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"MissionSetConfig.{name} must be >= 1")
        if not self.k_grid or any(k < 0 for k in self.k_grid):
            raise ValueError(f"k_grid must be non-empty and non-negative, got {self.k_grid!r}")

    def loop(self, cfg) -> cl.ClosedLoopConfig:
        """The closed-loop settings of one mission (planner weights at the mission's altitude)."""
        return cl.ClosedLoopConfig(altitude_m=self.altitude_m, sonar_tilt_deg=self.sonar_tilt_deg,
                                   range_min_m=self.range_min_m, beam_resolution_deg=cfg.data.beam_resolution_deg,
                                   points_per_frame=self.returns_per_frame, num_samples=self.num_samples,
                                   map_resolution_m=self.map_resolution_m, duration_s=self.duration_s)


def fast_sampling() -> tuple[dict, str]:
    """The diffusion maps' sampler: tab4_runtime's fast setting (the cheapest guidance and steps
    within 2 % of 50 steps' CD on validation frames, ``tab4_runtime_steps.json`` of this mode's
    figures folder), else w = 1 and 3 steps, the full preset's choice; with where it came from."""
    try:
        chosen = figures.load_numbers("tab4_runtime_steps")["chosen"]
    except FileNotFoundError:
        return {"guidance": 1.0, "steps": 3}, "no tab4_runtime_steps.json in this mode's figures folder: w = 1, 3 steps"
    sampling = {"guidance": float(chosen[0]), "steps": int(chosen[1])}
    return sampling, f"fast sampler from tab4_runtime_steps.json: w = {sampling['guidance']:g}, {sampling['steps']} steps"


def study_set(quick: bool, sampling: dict, n_test: int = 0, seeds: int = 0, **overrides) -> MissionSetConfig:
    """The mission set of the ``closed_loop_missions`` notebook in quick or full mode (``n_test``,
    ``seeds``: 0 for the mode's own; ``overrides``: any other field)."""
    base = dict(sampling=dict(sampling), n_validation=2 if quick else 6, n_test=n_test or (2 if quick else 20),
                seeds=seeds or (1 if quick else 3), k_grid=(0.0, 2.0) if quick else (0.0, 1.0, 2.0, 3.0),
                returns_per_frame=300 if quick else 1000, num_samples=128 if quick else 512,
                duration_s=40.0 if quick else 60.0, length_m=25.0 if quick else 40.0)
    return MissionSetConfig(**{**base, **overrides})


@dataclass(frozen=True)
class Mission:
    """One route: start and goal (north, east, m), the rise of the seabed over it, its split."""

    start_xy: tuple[float, float]
    goal_xy: tuple[float, float]
    rise_m: float
    split: str
    index: int


# ------------------------------------------------------------------------------ the tile and its routes
@lru_cache(maxsize=4)
def nav_tile(family: str, seed: int, tile_m: float):
    """(surface, tile) of ``family``'s navigation tile (:func:`studyutils.sim.dataset.nav_tile`), once per process."""
    cfg = config_mod.preset_for(False, seed)                       # only the seed and the tile's side matter
    return dsm.nav_tile(replace(cfg, data=replace(cfg.data, nav_tile_m=tile_m)), family)


def route_rise(surface, start_xy, goal_xy, n: int = 161) -> float:
    """Largest height of the true seabed above the straight line between its heights at start and goal (m)."""
    s, g = np.asarray(start_xy, float), np.asarray(goal_xy, float)
    tt = np.linspace(0.0, 1.0, n)
    line = s + tt[:, None] * (g - s)
    h = -surface.depth_at(line[:, 0], line[:, 1])
    return float(np.max(h - (h[0] * (1 - tt) + h[-1] * tt)))


def oracle_flies(mission: Mission, ms: MissionSetConfig, cfg) -> bool:
    """The route can be flown: planning on the true seabed, seed 0 reaches the goal without a
    violation (the notebook's ``feasible`` test of :func:`draw_missions`)."""
    r = fly_mission("oracle", mission, 0, 0.0, ms, cfg)
    return bool(r["reached"] and not r["violation"])


def draw_missions(surface, tile, ms: MissionSetConfig, seed: int = 0, margin_m: float = 15.0,
                  feasible=None) -> tuple[list[Mission], dict]:
    """The validation and test routes: uniform starts and headings in each split's strip of the
    tile, kept when the whole route lies in the strip, the seabed rises ``min_rise_m`` over it and
    ``feasible(mission)`` (if given; the notebook's: the oracle, planning on the true seabed, flies
    it to the goal without a violation) holds. Returns the routes and the search's counts per
    split (drawn, in the strip, rising enough, feasible)."""
    x0, x1, y0, y1 = tile
    cut = x0 + ms.validation_share * (x1 - x0)
    out, search = [], {}
    for split, n, (lo, hi) in (("validation", ms.n_validation, (x0, cut)), ("test", ms.n_test, (cut, x1))):
        rng, found = stream(seed, f"missions/{split}"), []
        count = {"drawn": 0, "in_strip": 0, "rising": 0, "feasible": 0, "rises_rejected": []}
        while len(found) < n:
            count["drawn"] += 1
            if count["drawn"] > 20000:
                raise ValueError(f"only {len(found)} of {n} {split} routes of {ms.length_m:g} m rise "
                                 f"{ms.min_rise_m:g} m in the tile's strip and can be flown: lower min_rise_m or length_m")
            s = rng.uniform([lo + margin_m, y0 + margin_m], [hi - margin_m, y1 - margin_m])
            a = rng.uniform(0.0, 2.0 * math.pi)
            g = s + ms.length_m * np.array([math.cos(a), math.sin(a)])
            if not (lo + margin_m <= g[0] <= hi - margin_m and y0 + margin_m <= g[1] <= y1 - margin_m):
                continue
            count["in_strip"] += 1
            rise = route_rise(surface, s, g)
            if rise < ms.min_rise_m:
                continue
            count["rising"] += 1
            m = Mission(tuple(map(float, s)), tuple(map(float, g)), rise, split, len(found))
            if feasible is not None and not feasible(m):
                count["rises_rejected"].append(rise)
                continue
            count["feasible"] += 1
            found.append(m)
        out += found
        search[split] = count
    return out, search


# ------------------------------------------------------------------------------ one mission
_SONARS: dict = {}


def _sonar(family: str, seed: int, tile_m: float, loop: cl.ClosedLoopConfig):
    key = (family, seed, tile_m, loop.beam_resolution_deg, loop.sonar_tilt_deg, loop.range_min_m)
    if key not in _SONARS:
        surface, _ = nav_tile(family, seed, tile_m)
        _SONARS.clear()
        _SONARS[key] = cl.make_sonar(surface, loop)
    return _SONARS[key]


@lru_cache(maxsize=2)
def _oracle(family: str, seed: int, tile_m: float, resolution_m: float) -> TerrainMap:
    surface, tile = nav_tile(family, seed, tile_m)
    return TerrainMap.from_surface(surface, PTMConfig.from_tile(tile, occupancy_backend="none",
                                                                resolution_m=resolution_m))


def _reconstructor(method: str, cfg, seed: int, ms: MissionSetConfig):
    kw = dict(ms.sampling) if method in ("ours", "lidiff") else {}
    if method == "gp":
        kw["gp_warm_iterations"] = ms.gp_warm_iterations
    return cl.frame_reconstructor(method, cfg, seed=seed, train_family=ms.family, **kw)


def _code_key() -> str:
    return source_version(cl, package="studyutils")


def mission_key(method: str, mission: Mission, seed: int, margin_m: float, ms: MissionSetConfig, cfg) -> str:
    spec = {"method": method, "mission": asdict(mission), "seed": seed, "margin_m": round(float(margin_m), 9),
            "set": asdict(ms), "preset": cfg.preset, "study_seed": cfg.seed, "code": _code_key(),
            "version": MISSIONS_VERSION}
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:16]


def fly_mission(method: str, mission: Mission, seed: int, margin_m: float, ms: MissionSetConfig, cfg,
                keep_run: bool = False):
    """Fly one mission on ``method``'s map with the planner's bound ``depth - margin_m``.

    Returns the run's metrics (``ClosedLoopRun.metrics``) with the map's depth errors (a sample of
    |map - true| over the cells it observed, and their 68.3 % quantile), and the run itself when
    ``keep_run``.
    """
    if method not in MAPS:
        raise ValueError(f"unknown map {method!r}: choose one of {', '.join(MAPS)}")
    surface, tile = nav_tile(ms.family, cfg.seed, cfg.data.nav_tile_m)
    loop = ms.loop(cfg)
    loop = replace(loop, snapshot_every_s=1.0 if keep_run else loop.snapshot_every_s, weights=CostWeights(target_altitude_m=loop.altitude_m, unknown=loop.unknown_weight,
                                             depth_margin_m=float(margin_m)))
    run_seed = 1000 * mission.index + seed + (0 if mission.split == "test" else 500)
    if method == "oracle":
        r = cl.run(None, surface, tile, mission.start_xy, mission.goal_xy, loop, seed=run_seed,
                   known_map=_oracle(ms.family, cfg.seed, cfg.data.nav_tile_m, ms.map_resolution_m))
        errors = np.zeros(0)
    else:
        rec = _reconstructor(method, cfg, run_seed, ms)
        r = cl.run(rec, surface, tile, mission.start_xy, mission.goal_xy, loop, seed=run_seed,
                   mbes=_sonar(ms.family, cfg.seed, cfg.data.nav_tile_m, loop))
        gx, gy = np.meshgrid(r.tmap.x, r.tmap.y, indexing="ij")
        ok = np.isfinite(r.tmap.height) & surface.contains(gx.ravel(), gy.ravel())
        errors = np.abs(r.tmap.height[ok] - surface.depth_at(gx.ravel()[ok], gy.ravel()[ok]))
    met = r.metrics(loop.budget_s)
    hard = loop.cost_weights.hard_clearance_m
    met.update({"method": method, "split": mission.split, "index": mission.index, "seed": seed,
                "margin_m": float(margin_m), "rise_m": mission.rise_m,
                "violation": bool(met["min_clearance_m"] < hard),
                "time_below_hard_s": float(np.sum(r.clearance < hard) * loop.h_s),
                "time_below_soft_s": float(np.sum(r.clearance < loop.cost_weights.min_clearance_m) * loop.h_s),
                "map_error_q683_m": float(np.quantile(errors, 0.683)) if len(errors) else 0.0,
                "map_error_mean_m": float(errors.mean()) if len(errors) else 0.0,
                "map_errors_sample": (stream(run_seed, "missions/errors").choice(errors, min(400, len(errors)),
                                                                               replace=False).round(4).tolist()
                                      if len(errors) else []),
                "period_ms": r.period_ms.round(2).tolist()})
    return (met, r) if keep_run else met


def _cached(task) -> dict:
    method, mission, seed, margin, ms, cfg = task
    path = cache_dir() / "missions" / f"{method}_{mission_key(method, mission, seed, margin, ms, cfg)}.json"
    if path.is_file():
        return json.loads(path.read_text())
    met = fly_mission(method, mission, seed, margin, ms, cfg)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(met))
    return met


def fly_all(tasks: list, workers: int = 1, progress: bool = True) -> list[dict]:
    """Fly (method, mission, seed, margin_m, ms, cfg) tasks, cached, in ``workers`` processes; results in task order."""
    if workers <= 1:
        it = map(_cached, tasks)
        if progress:
            from tqdm.auto import tqdm
            it = tqdm(it, total=len(tasks), desc="missions", unit="mission")
        return list(it)
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        it = pool.map(_cached, tasks, chunksize=1)
        if progress:
            from tqdm.auto import tqdm
            it = tqdm(it, total=len(tasks), desc="missions", unit="mission")
        return list(it)


# ------------------------------------------------------------------------------ calibration and k
def common_sigma(results: list[dict]) -> float:
    """The map's calibrated common std: the 68.3 % quantile of the pooled |map - true| samples."""
    errs = np.concatenate([np.asarray(r["map_errors_sample"], float) for r in results]) if results else np.zeros(0)
    return float(np.quantile(errs, 0.683)) if len(errs) else 0.0


def choose_k(by_k: dict[float, list[dict]]) -> tuple[float, dict]:
    """The smallest k whose validation missions have no collision and no clearance violation and
    reach as many goals as k = 0; where none does, the k with the fewest violations + collisions
    (then the most goals, then the smallest k). Returns (k, the score of every k)."""
    score = {k: {"violations": sum(r["violation"] for r in rs), "collisions": sum(r["collided"] for r in rs),
                 "reached": sum(r["reached"] for r in rs), "n": len(rs)} for k, rs in by_k.items()}
    ks = sorted(score)
    base = score[ks[0]]["reached"]
    clean = [k for k in ks if score[k]["violations"] == 0 and score[k]["collisions"] == 0 and score[k]["reached"] >= base]
    if clean:
        return clean[0], score
    return min(ks, key=lambda k: (score[k]["violations"] + score[k]["collisions"], -score[k]["reached"], k)), score


# ------------------------------------------------------------------------------ the table
def summarise(results: list[dict], budget_s: float = 1.0) -> dict:
    """One map's row over its missions: goals, collisions, violations (missions whose true
    clearance fell below the hard clearance), clearance, path metrics over the missions that
    reached the goal, energy, time, and the compute per sonar period (median, p95)."""
    if not results:
        raise ValueError("no missions to summarise")
    ok = [r for r in results if r["reached"]]
    periods = np.concatenate([np.asarray(r["period_ms"], float) for r in results])

    def mean_ok(name):
        return float(np.mean([r[name] for r in ok])) if ok else float("nan")

    return {"n": len(results), "reached": sum(r["reached"] for r in results),
            "collisions": sum(r["collided"] for r in results), "violations": sum(r["violation"] for r in results),
            "min_clearance_m": float(min(r["min_clearance_m"] for r in results)),
            "mean_min_clearance_m": float(np.mean([r["min_clearance_m"] for r in results])),
            "mean_clearance_m": float(np.mean([r["mean_clearance_m"] for r in results])),
            "time_below_hard_s": float(np.sum([r["time_below_hard_s"] for r in results])),
            "length_m": mean_ok("length_m"), "time_s": mean_ok("time_s"), "smoothness": mean_ok("smoothness"),
            "depth_variation_m": mean_ok("depth_variation_m"), "energy_trim_s": mean_ok("energy_trim_s"),
            "map_error_mean_m": float(np.mean([r["map_error_mean_m"] for r in results])),
            "period_ms_median": float(np.median(periods)), "period_ms_p95": float(np.percentile(periods, 95)),
            "share_over_budget": float(np.mean(periods > 1e3 * budget_s)),
            "stop_reasons": {s: sum(r["stop_reason"] == s for r in results) for s in cl.STOP_REASONS}}


def paired_difference(a: list[dict], b: list[dict], name: str, n_boot: int = 4000, seed: int = 0) -> dict:
    """Mean of ``name`` on map a minus map b over the same missions (a bool counts as 0/1), with a
    90 % bootstrap interval over the routes (a route's seeds resampled together)."""
    key = lambda r: (r["index"], r["seed"])
    bm = {key(r): float(r[name]) for r in b}
    pairs = [(r["index"], float(r[name]) - bm[key(r)]) for r in a if key(r) in bm]
    if not pairs:
        raise ValueError("the two maps share no mission")
    routes = sorted({i for i, _ in pairs})
    per = np.array([np.mean([d for i, d in pairs if i == j]) for j in routes])
    rng = stream(seed, f"missions/bootstrap/{name}")
    boot = per[rng.integers(0, len(per), (n_boot, len(per)))].mean(axis=1)
    lo, hi = np.percentile(boot, [5, 95])
    return {"mean": float(per.mean()), "lo": float(lo), "hi": float(hi), "n_routes": len(routes),
            "separated": bool(lo > 0 or hi < 0)}


__all__ = ["LABELS", "MAPS", "Mission", "MissionSetConfig", "choose_k", "common_sigma", "draw_missions", "fast_sampling", "fly_all",
           "fly_mission", "mission_key", "nav_tile", "oracle_flies", "paired_difference", "route_rise", "study_set",
           "summarise"]
