"""The closed loop: sonar -> reconstruction -> terrain map -> MPPI while the AUV flies.

Beyond the paper, which maps and plans offline (Sec. V-VI, VII-D). The REMUS 100 model
(:class:`studyutils.sim.auv.TorpedoAUV`, actuator lags on) flies from a start to a goal over a
tile it has never mapped. One simulated run (:func:`run`):

* every ``ping_period_s`` (1 s, the sonar's 1 Hz) the sonar simulator
  (:class:`studyutils.sim.sonar.MBESSonar`) pings at the vehicle's TRUE pose; ``N`` returns are
  drawn from the ping (as the dataset's frames), the frame is reconstructed by a
  ``reconstruct(frame, prev, i, past=...)`` callable (:func:`frame_reconstructor`: raw, gated
  Mid-I or a diffusion checkpoint, X_{i-1} and the earlier frames moved into frame i by the
  odometry and cropped to its footprint, which a context model joins to its condition), and fused into a
  :class:`~studyutils.nav.ptm.TerrainMap` with the ODOMETRY pose (an INS random walk, the
  error model of :class:`studyutils.sim.auv.INSNoise`, drawn step by step);
* every ``replan_dt_s`` (0.5 s, 2 Hz) MPPI (:class:`~studyutils.nav.planner.MPPI`) plans from
  the odometry state on the map built so far and the truth model flies the command for 0.5 s in
  0.1 s steps, each checked against the TRUE seabed (a collision stops the run);
* the run ends at the goal (horizontal distance under ``goal_tol_m``), a collision, leaving the
  seabed window, the time limit, or when the map says the goal cannot be reached
  (``stop_reason = "unreachable"`` with :attr:`ClosedLoopRun.message`): the mapped seabed lies
  less than the hard clearance below the goal, or every sampled rollout has crashed into the
  mapped seabed for ``stuck_cycles`` cycles in a row.

The compute of one sonar period (reconstruction + map update + the period's MPPI cycles) is
timed against the 1 s budget; the simulation does not wait for it (the time is simulated), so
the table says whether the loop *would* keep up, not what happens when it does not.

Geometry: the paper's sonar looks straight down from 50 m; a vehicle that follows the seabed at
``altitude_m`` (15 m: the 10 m range gate cuts everything nearer) needs to see ahead, so the
fan is tilted forward by ``sonar_tilt_deg`` (20 deg: the 40 deg along-track aperture then spans
0-40 deg forward, 0-12.6 m ahead at 15 m). The checkpoints were trained on 50 m frames looking
down; these frames lie outside that distribution (say so in the results).
"""

from __future__ import annotations

import inspect
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from studyutils.nav import path_metrics as pm
from studyutils.nav.cost import CostWeights, TerrainCost
from studyutils.nav.mppi import MPPI, MPPIConfig
from studyutils.nav.planner import fly
from studyutils.nav.ptm import PTMConfig, TerrainMap
from studyutils.recon import baselines, context, methods
from studyutils.sim import sonar as sonar_mod
from studyutils.sim.auv import RPM_TO_SPEED, INSNoise, TorpedoAUV, pose_matrix
from studyutils.study.config import SamplingConfig
from studyutils.study.seeding import stream, torch_generator

STOP_REASONS = ("goal", "collision", "left_map", "unreachable", "time")
PAST_KEPT = 8
"""Earlier frames the loop keeps for the reconstructor (X_{i-1} and a context model's past)."""


@dataclass(frozen=True)
class ClosedLoopConfig:
    """Settings of one closed-loop run (defaults: the notebook's full mode)."""

    altitude_m: float = 15.0
    """Planner's target altitude (m); start and goal lie this far above the true seabed."""
    sonar_tilt_deg: float = 20.0
    """Forward tilt of the fan (deg); 0 = the paper's boresight down."""
    range_min_m: float = 10.0
    """Near end of the sonar's range gate (m; the paper's 10 m). A vehicle flying lower than
    this sees nothing straight below; a small AUV's sonar gates from about 1 m."""
    beam_resolution_deg: float = 0.5
    """Beam spacing (the preset's ``data.beam_resolution_deg``)."""
    points_per_frame: int = 4000
    """Returns drawn from each ping (the preset's N)."""
    ping_period_s: float = 1.0
    replan_dt_s: float = 0.5
    duration_s: float = 200.0
    goal_tol_m: float = 5.0
    map_resolution_m: float = 1.0
    num_samples: int = 512
    """MPPI's K."""
    speed_mps: float = 1000.0 * RPM_TO_SPEED
    """Initial surge speed (trim: 1000 rpm)."""
    budget_s: float = 1.0
    """Compute budget of one sonar period (s)."""
    ins_noise: INSNoise | None = field(default_factory=INSNoise)
    """Odometry error; None: the odometry is the truth."""
    snapshot_every_s: float = 5.0
    """Period of the map snapshots kept for the animation (s)."""
    stuck_cycles: int = 6
    """Consecutive cycles with every rollout crashing that end a run as unreachable."""
    h_s: float = 0.1
    unknown_weight: float = 0.5
    """Cost per rollout step over an unknown cell (Table III's maps: 20). Ahead of the sonar's
    reach every cell is unknown; at 20 the planner slows down and turns into the swath it has
    already mapped. The unknown seabed is still assumed as shallow as the shallowest in view."""
    weights: CostWeights | None = None
    """Planner weights; None: ``CostWeights(target_altitude_m=altitude_m, unknown=unknown_weight)``."""

    def __post_init__(self):
        for name in ("altitude_m", "range_min_m", "ping_period_s", "replan_dt_s", "duration_s", "goal_tol_m", "map_resolution_m",
                     "budget_s", "snapshot_every_s", "h_s", "speed_mps", "beam_resolution_deg"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"ClosedLoopConfig.{name} must be positive and finite, got {v!r}")
        per = self.ping_period_s / self.replan_dt_s
        if abs(per - round(per)) > 1e-9:
            raise ValueError(f"ping_period_s ({self.ping_period_s}) must be a multiple of replan_dt_s ({self.replan_dt_s})")
        for name in ("points_per_frame", "num_samples", "stuck_cycles"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"ClosedLoopConfig.{name} must be a positive integer, got {v!r}")

    @property
    def cost_weights(self) -> CostWeights:
        if self.weights is not None:
            return self.weights
        return CostWeights(target_altitude_m=self.altitude_m, unknown=self.unknown_weight)


@dataclass
class ClosedLoopRun:
    """One flown run.

    t (N,) s and states (N, 12) true states at every replanning instant (and at the stop);
    estimates (N, 12) the odometry the planner saw; plan_ms (N - 1,) per MPPI command;
    clearance_t, clearance (M,) the true vertical clearance at every 0.1 s step; per sonar
    period (P,): ping_t, n_returns (points drawn from the ping), n_points (reconstructed points),
    recon_ms, map_ms, period_ms (reconstruction + map update + that period's MPPI commands);
    commands (N - 1, 3) the MPPI command of every cycle (rudder, stern plane rad, rpm);
    snapshots: list of (t, depth (nx, ny) float32 copy of the map's depth layer, true (x, y),
    std (nx, ny) float32 the map's std layer, rollouts (n_keep, T + 1, 3) float32 the last
    cycle's sampled MPPI rollouts, NED positions, empty before the first cycle);
    tmap: the final map.
    """

    t: np.ndarray
    states: np.ndarray
    estimates: np.ndarray
    plan_ms: np.ndarray
    commands: np.ndarray
    clearance_t: np.ndarray
    clearance: np.ndarray
    ping_t: np.ndarray
    n_returns: np.ndarray
    n_points: np.ndarray
    recon_ms: np.ndarray
    map_ms: np.ndarray
    period_ms: np.ndarray
    snapshots: list
    tmap: TerrainMap
    goal: np.ndarray
    reached: bool
    collided: bool
    stop_reason: str
    message: str

    @property
    def min_clearance_m(self) -> float:
        return float(self.clearance.min()) if len(self.clearance) else float("nan")

    @property
    def energy_trim_s(self) -> float:
        """Propulsive energy in trim-seconds: sum of (rpm / 1000)^3 dt over the commands (thrust
        power grows with the cube of the propeller speed; 1 trim-second = 1 s at 1000 rpm)."""
        n = min(len(self.commands), len(self.t) - 1)                  # a run that stopped at a plan: no flight after it
        return float(np.sum((self.commands[:n, 2] / 1000.0) ** 3 * np.diff(self.t)[:n]))

    def metrics(self, budget_s: float = 1.0) -> dict:
        """The table's row: goal, time, path length, smoothness, depth variation, energy,
        clearance, collisions, compute per period."""
        p = self.period_ms
        path = self.states[:, :3]
        moved = len(path) >= 3
        return {"stop_reason": self.stop_reason, "reached": self.reached, "collided": self.collided,
                "time_s": float(self.t[-1]), "length_m": pm.path_length(path),
                "smoothness": pm.smoothness(self.t, path) if moved else float("nan"),
                "depth_variation_m": pm.depth_variation(path), "energy_trim_s": self.energy_trim_s,
                "min_clearance_m": self.min_clearance_m, "mean_clearance_m": float(self.clearance.mean()),
                "goal_distance_m": float(np.hypot(*(self.states[-1, :2] - self.goal[:2]))),
                "pings": int(len(p)), "period_ms_median": float(np.median(p)), "period_ms_p95": float(np.percentile(p, 95)),
                "period_ms_max": float(p.max()), "share_over_budget": float(np.mean(p > 1e3 * budget_s)),
                "recon_ms_median": float(np.median(self.recon_ms)), "map_ms_median": float(np.median(self.map_ms)),
                "plan_ms_median": float(np.median(self.plan_ms)), "points_median": float(np.median(self.n_points)),
                "map_cells_valid": float(np.isfinite(self.tmap.height).mean()),
                "odometry_error_end_m": float(np.hypot(*(self.estimates[-1, :2] - self.states[-1, :2]))),
                "message": self.message}


# ------------------------------------------------------------------------------ pieces
def make_sonar(surface, config: ClosedLoopConfig) -> sonar_mod.MBESSonar:
    """The MBES over ``surface``'s mesh with the run's beam spacing and forward tilt."""
    cfg = sonar_mod.SonarConfig(resolution_deg=config.beam_resolution_deg, tilt_deg=config.sonar_tilt_deg,
                                range_min_m=config.range_min_m)
    return sonar_mod.MBESSonar(cfg, *surface.mesh())


def route_state(surface, start_xy, goal_xy, altitude_m: float, speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """Start state (12,) ``altitude_m`` above the true seabed at ``start_xy``, heading at the goal at
    ``speed_mps``, and the goal (3,) NED ``altitude_m`` above the seabed at ``goal_xy`` (as Table III)."""
    start_xy, goal_xy = np.asarray(start_xy, dtype=float), np.asarray(goal_xy, dtype=float)
    if start_xy.shape != (2,) or goal_xy.shape != (2,) or np.allclose(start_xy, goal_xy):
        raise ValueError(f"start_xy and goal_xy must be two different (2,) points, got {start_xy}, {goal_xy}")
    x0 = np.zeros(12)
    x0[[0, 1, 2, 5, 6]] = (*start_xy, float(surface.depth_at(*start_xy)) - altitude_m,
                           math.atan2(*(goal_xy - start_xy)[::-1]), speed_mps)
    goal = np.array([*goal_xy, float(surface.depth_at(*goal_xy)) - altitude_m])
    return x0, goal


class _Odometry:
    """The INS error of :class:`INSNoise` drawn step by step: a random walk on x, y, z, psi and
    white noise on roll and pitch (``sim.autopilot._add_ins_noise`` draws it for a whole trajectory)."""

    def __init__(self, noise: INSNoise | None, rng: np.random.Generator):
        self.noise, self.rng, self.walk = noise, rng, np.zeros(4)

    def estimate(self, state: np.ndarray, dt: float) -> np.ndarray:
        if self.noise is None:
            return state.copy()
        n = self.noise
        sig = np.array([n.xy_rw_m_per_sqrt_s, n.xy_rw_m_per_sqrt_s, n.z_rw_m_per_sqrt_s, n.psi_rw_rad_per_sqrt_s])
        self.walk = self.walk + sig * math.sqrt(dt) * self.rng.standard_normal(4)
        odo = state.copy()
        odo[[0, 1, 2, 5]] += self.walk
        odo[3:5] += n.roll_pitch_std_rad * self.rng.standard_normal(2)
        return odo


class _CrashCountingCost(TerrainCost):
    """The planner's :class:`TerrainCost`, remembering whether every rollout of the last call crashed."""

    all_crashed = False

    def __call__(self, states, controls, terrain_map, goal):
        terms = self.terms(states, controls, terrain_map, goal)
        self.all_crashed = bool((terms["collision"] > 0).all())
        return sum(terms.values())


def frame_reconstructor(method: str, cfg, steps: int | None = None, guidance: float | None = None,
                        seed: int = 0, train_family: str = "ur", sampling: SamplingConfig | None = None,
                        gp_warm_iterations: int = 0) -> Callable:
    """``f(frame (N, 3), prev (N', 3) or None, i, past=()) -> (M, 3)``, sensor frame, for one method.

    ``raw``: the frame itself; ``mid_i``: Mid-I on the outlier-gated frame (r x N points);
    ``gp``: the GP on the gated frame, every ping fit afresh (``gp_warm_iterations`` > 0: each
    ping after the first starts from the last one's hyper-parameters and runs that many steps,
    :class:`~studyutils.recon.baselines.OnlineGP`; one reconstructor is one run); a diffusion
    variant (``ours``, ``lidiff``, ...): its shipped checkpoint for ``cfg``'s preset, conditioned
    on the gated frame joined with the first ``past_frames`` of ``past`` (the earlier frames in
    frame i's coordinates, cropped to its footprint, nearest first: the checkpoint's temporal
    context, none for a model trained without) and the gated X_{i-1}, sampled with
    :func:`~studyutils.recon.methods.sampling_for`'s setting (``sampling``, default the preset's,
    with ``steps`` and ``guidance`` on top where given), the noise of frame i from stream
    ``closed_loop/<method>/<seed>/<i>``. ``cfg`` is the preset's :class:`StudyConfig`. The
    checkpoint is loaded once per process, however many runs ask for it.
    """
    if method not in ("raw", "mid_i", "gp", *methods.DIFFUSION):
        raise ValueError(f"unknown method {method!r}: choose raw, mid_i, gp or one of {', '.join(methods.DIFFUSION)}")
    if method not in methods.DIFFUSION:
        online = baselines.OnlineGP(gp_warm_iterations) if method == "gp" and gp_warm_iterations else None

        def baseline(frame, prev, i, past=()):
            return methods.reconstruct_inputs(method, frame, prev, cfg, model=online,
                                              rng=stream(seed, f"closed_loop/{method}/{i}"))
        return baseline
    recon = methods.diffusion_model(method, cfg, train_family)
    sampling = methods.sampling_for(method, cfg, train_family, sampling=sampling, sample_steps=steps, guidance=guidance)
    k = recon.cfg.past_frames

    def diffusion(frame, prev, i, past=()):
        return methods.reconstruct_inputs(method, context.union(frame, list(past)[:k]) if k else frame, prev, cfg,
                                          model=recon, sampling=sampling,
                                          generator=torch_generator(seed, f"closed_loop/{method}/{i}"))
    return diffusion


# ------------------------------------------------------------------------------ the loop
def _snapshot(t: float, tmap: TerrainMap, x: np.ndarray, planner: MPPI) -> tuple:
    """(t, depth, true (x, y), std, rollouts): what the animation draws at one instant."""
    std = np.sqrt(np.maximum(tmap.var, 0.0)).reshape(tmap.shape).astype(np.float32)
    roll = planner.sampled_rollouts
    roll = np.zeros((0, 0, 3), np.float32) if roll is None else roll[..., :3].astype(np.float32)
    return t, tmap.height.reshape(tmap.shape).astype(np.float32), x[:2].copy(), std, roll


def run(reconstruct: Callable, surface, tile, start_xy, goal_xy, config: ClosedLoopConfig = ClosedLoopConfig(),
        seed: int = 0, *, mbes: sonar_mod.MBESSonar | None = None, goal=None, progress: bool = False,
        known_map: TerrainMap | None = None) -> ClosedLoopRun:
    """Fly one closed-loop run (module docstring) and return it.

    Parameters
    ----------
    reconstruct : ``f(frame, prev, i, past=()) -> (M, 3)`` (:func:`frame_reconstructor`); a
        callable without ``past`` is called as ``f(frame, prev, i)``. None: the vehicle plans on
        ``known_map`` and pings nothing (the oracle: ``TerrainMap.from_surface`` of the true seabed).
    surface : the true seabed (:class:`~studyutils.sim.terrain.Surface`), for the sonar, the
        start and goal depths and the collision checks.
    tile : (x0, x1, y0, y1) square tile of the map (m); start and goal must lie inside it.
    start_xy, goal_xy : (2,) north, east (m). goal : optional (3,) NED goal overriding the one
        ``altitude_m`` above the seabed at ``goal_xy``.
    config : :class:`ClosedLoopConfig`. seed : seeds MPPI, the sonar noise, the frame sampling
        and the odometry error (streams ``closed_loop/<name>/<seed>``).
    mbes : a prebuilt sonar (:func:`make_sonar`; building the ray-casting scene takes a second).
    """
    c = config
    x0_t, x1_t, y0_t, y1_t = map(float, tile)
    for name, p in (("start", start_xy), ("goal", goal_xy)):
        if not (x0_t <= p[0] <= x1_t and y0_t <= p[1] <= y1_t):
            raise ValueError(f"the {name} {tuple(p)} lies outside the map's tile {tuple(tile)}")
    x, goal_auto = route_state(surface, start_xy, goal_xy, c.altitude_m, c.speed_mps)
    goal = goal_auto if goal is None else np.asarray(goal, dtype=np.float64)
    if goal.shape != (3,) or not np.isfinite(goal).all():
        raise ValueError(f"goal must be 3 finite numbers (NED, m), got {goal!r}")
    weights = c.cost_weights
    cost = _CrashCountingCost(weights)
    planner = MPPI(MPPIConfig(num_samples=c.num_samples, weights=weights), seed=seed, cost=cost)
    if (reconstruct is None) == (known_map is None):
        raise ValueError("give either a reconstruct callable (a map built from the sonar) or known_map (the oracle)")
    if known_map is None:
        mbes = mbes if mbes is not None else make_sonar(surface, c)
        tmap = TerrainMap(PTMConfig.from_tile(tile, occupancy_backend="none", resolution_m=c.map_resolution_m))
    else:
        tmap = known_map
    vehicle = TorpedoAUV(planner.params)
    act = vehicle.saturate([0.0, 0.0, min(c.speed_mps / RPM_TO_SPEED, planner.params.n_max_rpm)])
    rng_sonar, rng_pick = stream(seed, "closed_loop/sonar"), stream(seed, "closed_loop/frame")
    odo = _Odometry(c.ins_noise, stream(seed, "closed_loop/odometry"))
    n_sub = int(round(c.replan_dt_s / c.h_s))
    per_ping = int(round(c.ping_period_s / c.replan_dt_s))
    snap_every = max(1, int(round(c.snapshot_every_s / c.ping_period_s)))
    n_cycles = int(math.ceil(c.duration_s / c.replan_dt_s - 1e-9))
    est = odo.estimate(x, 0.0)
    ts, xs, es, plan_ms, commands, clear_t, clear = [0.0], [x], [est], [], [], [], []
    ping_t, n_ret, n_pts, rec_ms, map_ms, period_ms, snaps = [], [], [], [], [], [], []
    history: deque = deque(maxlen=PAST_KEPT)                          # (points, odometry pose) of the last frames, nearest first
    takes_past = reconstruct is not None and "past" in inspect.signature(reconstruct).parameters
    reached = collided = False
    reason, message, crashed_cycles, k = "time", "", 0, 0
    cycles = range(n_cycles)
    if progress:
        from tqdm.auto import tqdm
        cycles = tqdm(cycles, desc="closed loop", unit="cycle")
    for cyc in cycles:
        t_now = k * c.h_s
        if cyc % per_ping == 0 and known_map is not None:             # the oracle's period: nothing to sense
            ping_t.append(t_now)
            for a in (n_ret, n_pts, rec_ms, map_ms, period_ms):
                a.append(0)
        elif cyc % per_ping == 0:                                     # the sonar's period: ping, rebuild, fuse
            i = len(ping_t)
            true_pose = sonar_mod.sensor_pose(pose_matrix(x), mbes.config)
            odo_pose = sonar_mod.sensor_pose(pose_matrix(est), mbes.config)
            ping = mbes.ping(true_pose, rng_sonar)
            pts = ping.points
            if len(pts) > c.points_per_frame:
                pts = pts[rng_pick.choice(len(pts), c.points_per_frame, replace=False)]
            r_ms = m_ms = 0.0
            n_out = 0
            if len(pts) >= 3:
                t0 = time.perf_counter()
                moved = context.move_into(history, odo_pose)
                prev_in = moved[0] if moved else None
                if takes_past:
                    rec = np.asarray(reconstruct(pts, prev_in, i, past=context.crop(moved, mbes.config)),
                                     dtype=np.float64)
                else:
                    rec = np.asarray(reconstruct(pts, prev_in, i), dtype=np.float64)
                r_ms = 1e3 * (time.perf_counter() - t0)
                rec = rec[np.isfinite(rec).all(axis=1)]
                n_out = len(rec)
                if n_out:
                    t0 = time.perf_counter()
                    tmap.update(rec, odo_pose)
                    m_ms = 1e3 * (time.perf_counter() - t0)
                history.appendleft((pts, odo_pose))
            ping_t.append(t_now)
            n_ret.append(len(pts))
            n_pts.append(n_out)
            rec_ms.append(r_ms)
            map_ms.append(m_ms)
            period_ms.append(r_ms + m_ms)
            if i % snap_every == 0:
                snaps.append(_snapshot(t_now, tmap, x, planner))
        t0 = time.perf_counter()
        u = planner.command(est, tmap, goal)
        plan_ms.append(1e3 * (time.perf_counter() - t0))
        commands.append(np.asarray(u, dtype=np.float64))
        period_ms[-1] += plan_ms[-1]
        g = tmap.lookup(goal[0], goal[1])
        if bool(g["valid"]) and float(g["depth"]) - goal[2] < weights.hard_clearance_m:
            reason = "unreachable"
            gap = float(g["depth"]) - goal[2]
            where = f"{-gap:.2f} m below" if gap < 0 else f"only {gap:.2f} m above"
            message = (f"the goal cannot be reached: the map puts it {where} the mapped seabed ({float(g['depth']):.2f} m "
                       f"deep at the goal, goal depth {goal[2]:.2f} m; hard clearance {weights.hard_clearance_m:g} m)")
            break
        crashed_cycles = crashed_cycles + 1 if cost.all_crashed else 0
        if crashed_cycles >= c.stuck_cycles:
            reason = "unreachable"
            message = (f"every sampled path has crashed into the mapped seabed for {crashed_cycles} cycles in a row "
                       f"(t = {t_now:.1f} s): the map leaves no way to the goal")
            break
        flight = fly(vehicle, x, act, u, surface, goal, steps=n_sub, h=c.h_s, k=k, goal_tol_m=c.goal_tol_m)
        x, act, k = flight.x, flight.act, flight.k
        clear_t += flight.clearance_t
        clear += flight.clearance
        if flight.stop_reason:
            reason = flight.stop_reason
            collided, reached = reason == "collision", reason == "goal"
            message = {"left_map": "the vehicle left the seabed window",
                       "collision": f"hit the true seabed at t = {k * c.h_s:.1f} s",
                       "goal": f"goal reached at t = {k * c.h_s:.1f} s"}[reason]
        est = odo.estimate(x, c.replan_dt_s)
        ts.append(k * c.h_s)
        xs.append(x)
        es.append(est)
        if reason != "time":
            break
    if reason == "time":
        message = f"time limit {c.duration_s:g} s reached {np.hypot(*(x[:2] - goal[:2])):.1f} m from the goal"
    if known_map is None or not snaps:
        snaps.append(_snapshot(k * c.h_s, tmap, x, planner))
    return ClosedLoopRun(t=np.array(ts), states=np.array(xs), estimates=np.array(es), plan_ms=np.array(plan_ms),
                         commands=np.array(commands).reshape(-1, 3),
                         clearance_t=np.array(clear_t), clearance=np.array(clear), ping_t=np.array(ping_t),
                         n_returns=np.array(n_ret), n_points=np.array(n_pts), recon_ms=np.array(rec_ms),
                         map_ms=np.array(map_ms), period_ms=np.array(period_ms), snapshots=snaps, tmap=tmap,
                         goal=goal, reached=reached, collided=collided, stop_reason=reason, message=message)


def summarise(runs: list[ClosedLoopRun], budget_s: float = 1.0) -> dict:
    """One method's row over its seeds: reached / collided counts, means of time and length over
    the runs that reached the goal, the smallest true clearance, and the compute per sonar period
    (median and p95 over every period of every run, the share over the budget)."""
    if not runs:
        raise ValueError("no runs to summarise")
    rs = [r.metrics(budget_s) for r in runs]
    ok = [r for r in rs if r["reached"]]
    periods = np.concatenate([r.period_ms for r in runs])
    return {"n_runs": len(rs), "n_reached": len(ok), "n_collided": sum(r["collided"] for r in rs),
            "time_s": float(np.mean([r["time_s"] for r in ok])) if ok else float("nan"),
            "length_m": float(np.mean([r["length_m"] for r in ok])) if ok else float("nan"),
            "min_clearance_m": float(min(r["min_clearance_m"] for r in rs)),
            "mean_clearance_m": float(np.mean([r["mean_clearance_m"] for r in rs])),
            "period_ms_median": float(np.median(periods)), "period_ms_p95": float(np.percentile(periods, 95)),
            "share_over_budget": float(np.mean(periods > 1e3 * budget_s)),
            "recon_ms_median": float(np.median(np.concatenate([r.recon_ms for r in runs]))),
            "map_ms_median": float(np.median(np.concatenate([r.map_ms for r in runs]))),
            "plan_ms_median": float(np.median(np.concatenate([r.plan_ms for r in runs]))),
            "stop_reasons": [r["stop_reason"] for r in rs]}


__all__ = ["ClosedLoopConfig", "ClosedLoopRun", "STOP_REASONS", "frame_reconstructor", "make_sonar", "route_state",
           "run", "summarise"]
