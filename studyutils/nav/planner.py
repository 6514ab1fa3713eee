"""Planning and flying: MPPI on the torpedo AUV over the terrain map, against the true seabed.

Table III and Fig. 10 (paper Sec. VII-C) plan with MPPI (:mod:`studyutils.nav.mppi`) on a map's
layers (:mod:`studyutils.nav.cost`) and fly the truth model of the vehicle, actuator lags on,
over the true seabed: :func:`run_closed_loop` plans every 0.5 s on a fixed map, and
:func:`fly` is the flight between two plans, shared with the online closed loop of
:mod:`studyutils.nav.closed_loop` (the map built from the sonar as the vehicle flies). The
planner's names are re-exported here.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from studyutils.nav.cost import CostWeights, TerrainCost  # noqa: F401 (the planner's names, re-exported)
from studyutils.nav.mppi import MPPI, MPPIConfig  # noqa: F401
from studyutils.sim.auv import RPM_TO_SPEED, TorpedoAUV
from studyutils.sim.rollout import fast_rollout  # noqa: F401

__all__ = ["ClosedLoopResult", "Flight", "fly", "run_closed_loop"]
"""This module's own names (the API reference documents them here; the re-exported ones where they live)."""


@dataclass(frozen=True)
class ClosedLoopResult:
    """A planned-and-flown run.

    t (N,) s and states (N, 12) at every replanning instant (and at the stop); controls
    (N - 1, 3) the command held from t[i] to t[i + 1]; actuators (N, 3) actuator positions;
    plan_ms (N - 1,) wall time of each ``command``; min_clearance_m the smallest true
    vertical clearance seen at any 0.1 s step; stop_reason 'goal', 'collision', 'left_map' or
    'time'.
    """

    t: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    actuators: np.ndarray
    plan_ms: np.ndarray
    collided: bool
    reached: bool
    min_clearance_m: float
    stop_reason: str = "time"


@dataclass
class Flight:
    """The vehicle after one command held: state ``x``, actuators ``act``, truth steps ``k`` taken
    since the start, the true clearance after each step (``clearance_t`` s, ``clearance`` m), and
    why it stopped early: ``"left_map"``, ``"collision"``, ``"goal"``, or ``""`` (it did not)."""

    x: np.ndarray
    act: np.ndarray
    k: int
    clearance_t: list = field(default_factory=list)
    clearance: list = field(default_factory=list)
    stop_reason: str = ""


def fly(vehicle: TorpedoAUV, x, act, u, true_surface, goal, *, steps: int, h: float, k: int, goal_tol_m: float,
        collision_margin_m: float = 0.0) -> Flight:
    """Hold command ``u`` for ``steps`` truth steps of ``h`` s (``vehicle.step``, actuator lags
    on) over ``true_surface``; stop at the first step that leaves the seabed window, comes closer
    to the true seabed than ``collision_margin_m`` (a collision) or within ``goal_tol_m``
    (horizontally) of ``goal``. ``k``: the truth steps taken before (the clock)."""
    out = Flight(x, act, k)
    for _ in range(steps):
        out.x, out.act = vehicle.step(out.x, out.act, u, h)
        out.k += 1
        t = out.k * h
        x = out.x
        if not np.isfinite(x).all():
            raise FloatingPointError(f"the truth simulation diverged at t = {t:.1f} s")
        if not bool(true_surface.contains(x[0], x[1])):
            out.stop_reason = "left_map"
            break
        clear = float(true_surface.depth_at(x[0], x[1])) - x[2]
        out.clearance_t.append(t)
        out.clearance.append(clear)
        if clear < collision_margin_m:
            out.stop_reason = "collision"
            break
        if math.hypot(x[0] - goal[0], x[1] - goal[1]) < goal_tol_m:
            out.stop_reason = "goal"
            break
    return out


def run_closed_loop(planner: MPPI, state0, terrain_map, goal, true_surface, duration_s: float,
                    replan_dt: float = 0.5, goal_tol_m: float = 5.0, progress: bool = False, *,
                    h: float = 0.1, collision_margin_m: float = 0.0, actuators0=None,
                    reset_planner: bool = True) -> ClosedLoopResult:
    """Plan every ``replan_dt`` s on ``terrain_map`` and fly the truth model (actuator lags on).

    Parameters
    ----------
    planner : MPPI (reset first unless ``reset_planner`` is False).
    state0 : (12,) initial state; actuators0 : (3,) default [0, 0, rpm of the surge speed].
    terrain_map : the map the planner reads (``lookup`` protocol).
    goal : (3,) NED; the run stops when the *horizontal* distance is under ``goal_tol_m``.
    true_surface : studyutils.sim.terrain.Surface, the real seabed: the run stops at a
        collision (depth_at(x, y) - z < collision_margin_m, checked every h) or off the window.
    duration_s : the longest run (s); h : truth integration step (s, <= 0.1).
    """
    goal = np.asarray(goal, dtype=np.float64)
    if goal.shape != (3,) or not np.isfinite(goal).all():
        raise ValueError(f"goal must be 3 finite numbers (NED, m), got {goal!r}")
    n_sub = replan_dt / h
    if replan_dt <= 0 or abs(n_sub - round(n_sub)) > 1e-6:
        raise ValueError(f"replan_dt ({replan_dt}) must be a positive multiple of h ({h})")
    n_sub = int(round(n_sub))
    if not duration_s > 0:
        raise ValueError(f"duration_s must be positive, got {duration_s!r}")
    x = np.asarray(state0, dtype=np.float64)
    if x.shape != (12,) or not np.isfinite(x).all():
        raise ValueError(f"state0 must be 12 finite numbers, got shape {x.shape}")
    vehicle = TorpedoAUV(planner.params)
    if actuators0 is None:
        actuators0 = [0.0, 0.0, min(max(x[6], 0.0) / RPM_TO_SPEED, planner.params.n_max_rpm)]
    act = vehicle.saturate(actuators0)
    if reset_planner:
        planner.reset()
    n_cycles = int(math.ceil(duration_s / replan_dt - 1e-9))
    ts, xs, acts, cmds, plan_ms = [0.0], [x], [act], [], []
    collided = reached = False
    reason = "time"
    min_clear = float("inf")
    cycles = range(n_cycles)
    if progress:
        from tqdm.auto import tqdm
        cycles = tqdm(cycles, desc="closed loop", unit="cycle")
    k = 0                                                           # truth steps taken
    for _ in cycles:
        t0 = time.perf_counter()
        u = planner.command(x, terrain_map, goal)
        plan_ms.append(1e3 * (time.perf_counter() - t0))
        cmds.append(u)
        flight = fly(vehicle, x, act, u, true_surface, goal, steps=n_sub, h=h, k=k, goal_tol_m=goal_tol_m,
                     collision_margin_m=collision_margin_m)
        x, act, k = flight.x, flight.act, flight.k
        min_clear = min([min_clear, *flight.clearance])
        if flight.stop_reason:
            reason = flight.stop_reason
            collided, reached = reason == "collision", reason == "goal"
        ts.append(k * h)
        xs.append(x)
        acts.append(act)
        if reason != "time":
            break
    return ClosedLoopResult(t=np.array(ts), states=np.array(xs), controls=np.array(cmds),
                            actuators=np.array(acts), plan_ms=np.array(plan_ms),
                            collided=collided, reached=reached, min_clearance_m=min_clear,
                            stop_reason=reason)
