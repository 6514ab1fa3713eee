"""MPPI path planning on the torpedo AUV with the terrain-map layers as costs (paper Sec. VI-A).

The paper plans with Model Predictive Path Integral control [28] (Williams et al., T-RO 2018,
Alg. 2) over a 10 s horizon at 2 Hz, rolling out the AUV model of Sec. VI-B, with the map's
depth, slope and flatness layers as costs, and "pitch angle limits, collision avoidance and
velocity bounds" as constraints. It gives no weights; ours are in :class:`CostWeights`.

One MPPI iteration (:meth:`MPPI.command`), controls U (T, nu) centred at trim:

1. eps_k ~ N(0, Sigma), k = 1..K (sample 0 is the nominal itself, a few are pure trim);
   v_k = clip(U + eps_k) and eps_k := v_k - U (clipped noise is not penalised).
2. Roll out x_{t+1} = F(x_t, v_{k,t}) (``auv.rollout``, zero-order hold, 5 substeps of 0.1 s) and
   cost S_k = phi(x_T) + sum_t q(x_t) + gamma sum_t (u_t - trim)^T Sigma^-1 eps_{k,t}; gamma = 0
   (alpha = 1): the importance term drives the rpm to zero unless controls sit at trim
   (reference/nav-anchors.md sec. 3.2, trap 3).
3. w_k = exp(-(S_k - min S) / lambda) / sum_j (...)        (log-sum-exp, never overflows).
4. U <- clip(U + SG(sum_k w_k eps_k)), a Savitzky-Golay filter along time on the update.
5. Apply u_0; warm start: shift U left by one step and append trim.

The core takes any ``dynamics(x0 (nx,), V (K, T, nu)) -> (K, T + 1, nx)`` and
``cost(states, V, terrain_map, goal) -> (K,)``; the AUV and :class:`TerrainCost` are the
defaults (the tests run a double integrator through the same core).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.signal import savgol_filter

from studyutils.sim import auv
from studyutils.sim.auv import DEFAULT_PARAMS, RPM_TO_SPEED, AUVParams, TorpedoAUV


# ----------------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CostWeights:
    """Running and terminal cost of a sampled AUV trajectory (per 0.5 s step, summed over T).

    alt = depth(x, y) - z is the altitude above the map's seabed (m, NED), reduced by
    ``depth_sigma_k`` standard deviations of the map's variance (0: the mean surface).

    The paper gives no weights. These follow the reference's quick closed-loop check
    (reference/nav-anchors.md sec. 6b), retuned here with lambda = 3 on a 12 m ridge and a flat
    seabed (tests/test_planner.py): altitude 6.0 +- 0.05 m in cruise, ESS about 50-120 of 512.
    Two changes from the reference: the crash penalty is paid once per rollout, not per step
    (per step, a crash later in the horizon is cheaper, so the planner slowed down in front of
    the ridge and then lacked the speed to climb), and progress is 50x the reference's
    w_g = 0.02, plus a terminal distance (otherwise a 15-20 m lateral drift costs less than
    lambda and goes uncorrected), with the minimum-speed bound raised to 1 m/s at weight 200.
    """

    collision: float = 1e3            # once per rollout if ever alt < hard_clearance_m (a crash)
    hard_clearance_m: float = 1.0
    clearance: float = 50.0           # w relu(min_clearance_m - alt)^2, soft margin
    min_clearance_m: float = 3.0
    altitude: float = 0.5             # w (alt - target_altitude_m)^2
    target_altitude_m: float = 6.0
    slope_pitch: float = 20.0         # w slope (rad) theta^2: no steep pitching over steep seabed
    pitch_limit: float = 200.0        # w relu(|theta| - pitch_max_rad)^2
    pitch_max_rad: float = math.radians(25.0)
    flatness: float = 0.5             # w exp(-rms / flatness_ref_m): flat seabed costs more (TAN)
    flatness_ref_m: float = 0.3
    speed: float = 200.0              # w (relu(u - speed_max)^2 + relu(speed_min - u)^2)
    speed_min_mps: float = 1.0
    speed_max_mps: float = 2.0
    surface: float = 50.0             # w relu(surface_clearance_m - z)^2: stay submerged
    surface_clearance_m: float = 1.0
    unknown: float = 20.0             # per step over an invalid (unknown) map cell
    unknown_depth_m: float | None = None   # seabed assumed there; None: shallowest valid in view
    depth_sigma_k: float = 0.0        # clearance from depth - k sqrt(variance) (beyond the paper)
    progress: float = 1.0             # w |p_xy - goal_xy| per step: time to goal
    terminal: float = 5.0             # w |p_T - goal| at the end of the horizon

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if name == "unknown_depth_m":
                continue
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"CostWeights.{name} must be finite and >= 0, got {value!r}")
        if self.speed_min_mps >= self.speed_max_mps:
            raise ValueError("CostWeights: speed_min_mps must be below speed_max_mps")
        if self.flatness_ref_m <= 0:
            raise ValueError("CostWeights.flatness_ref_m must be positive")


@dataclass(frozen=True)
class MPPIConfig:
    """MPPI settings (DESIGN.md sec. 8): 20 steps of 0.5 s (10 s at 2 Hz), K = 512, gamma = 0.

    Controls are (rudder rad, stern plane rad, rpm); Sigma = diag(noise_std^2). ``u_min`` /
    ``u_max`` default to the vehicle's saturation, rpm in [0, n_max].
    """

    horizon_steps: int = 20
    dt_s: float = 0.5
    substeps: int = 5
    num_samples: int = 512
    lambda_: float = 3.0
    noise_std: tuple[float, ...] = (0.15, 0.15, 100.0)
    u_trim: tuple[float, ...] = (0.0, 0.0, 1000.0)
    u_min: tuple[float, ...] | None = None
    u_max: tuple[float, ...] | None = None
    gamma: float = 0.0
    null_fraction: float = 0.02       # samples held at trim (exploration around "do nothing")
    sg_window: int = 7                # Savitzky-Golay window on the update (0: no smoothing)
    sg_order: int = 2
    n_keep_rollouts: int = 32         # sampled rollouts kept for plotting
    weights: CostWeights = CostWeights()

    def __post_init__(self):
        for name in ("horizon_steps", "substeps", "num_samples"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"MPPIConfig.{name} must be a positive integer, got {v!r}")
        if not self.dt_s > 0 or not self.lambda_ > 0 or self.gamma < 0:
            raise ValueError("MPPIConfig: dt_s and lambda_ must be positive, gamma >= 0")
        nu = len(self.noise_std)
        for name in ("u_trim", "u_min", "u_max"):
            v = getattr(self, name)
            if v is not None and len(v) != nu:
                raise ValueError(f"MPPIConfig.{name} has {len(v)} entries, noise_std has {nu}")
        if not all(s > 0 for s in self.noise_std):
            raise ValueError("MPPIConfig.noise_std must be positive")
        if not 0 <= self.null_fraction < 1:
            raise ValueError("MPPIConfig.null_fraction must be in [0, 1)")
        if self.sg_window and (self.sg_window % 2 == 0 or self.sg_order >= self.sg_window
                               or self.sg_window > self.horizon_steps):
            raise ValueError("MPPIConfig.sg_window must be odd, > sg_order and <= horizon_steps")

    @property
    def horizon_s(self) -> float:
        return self.horizon_steps * self.dt_s


def _relu(a):
    return np.maximum(a, 0.0)


# ----------------------------------------------------------------------------------------------
# Cost: the terrain layers (paper Sec. V-VI: depth, slope, flatness)
# ----------------------------------------------------------------------------------------------
class TerrainCost:
    """S_k of each sampled AUV trajectory from the terrain map; one ``lookup`` for all K T points.

    ``terrain_map.lookup(x (N,), y (N,))`` returns float arrays 'depth' (m, positive down),
    'slope' (rad), 'flatness' (plane-fit residual RMS, m), 'variance' (m^2) and bool 'valid'.
    Unknown cells get a penalty and the shallow seabed ``unknown_depth_m`` (default the
    shallowest valid depth of this lookup), so the planner climbs over what it cannot see.
    """

    def __init__(self, weights: CostWeights = CostWeights()):
        self.w = weights

    def __call__(self, states, controls, terrain_map, goal) -> np.ndarray:
        return sum(self.terms(states, controls, terrain_map, goal).values())

    def terms(self, states, controls, terrain_map, goal) -> dict:
        """Each cost term summed over the horizon: {name: (K,)}.

        states (K, T + 1, 12) from the current state on (t = 0 is the same for all samples and
        is skipped); controls (K, T, 3) (unused: the control limits are hard bounds);
        goal (3,) NED.
        """
        w = self.w
        if terrain_map is None or not hasattr(terrain_map, "lookup"):
            raise ValueError("TerrainCost needs a terrain map with lookup(x, y)")
        goal = np.asarray(goal, dtype=np.float64)
        if goal.shape != (3,) or not np.isfinite(goal).all():
            raise ValueError(f"goal must be 3 finite numbers (NED, m), got {goal!r}")
        X = states[:, 1:]                                            # (K, T, 12), t = dt..T dt
        K, T = X.shape[:2]
        x, y, z = X[..., 0], X[..., 1], X[..., 2]
        theta, u = X[..., 4], X[..., 6]
        L = terrain_map.lookup(x.ravel(), y.ravel())
        depth = np.asarray(L["depth"], dtype=np.float64).reshape(K, T)
        valid = np.asarray(L["valid"], dtype=bool).reshape(K, T) & np.isfinite(depth)
        if w.depth_sigma_k:
            var = np.asarray(L["variance"], dtype=np.float64).reshape(K, T)
            var = np.where(valid & np.isfinite(var), np.maximum(var, 0.0), 0.0)
            depth = depth - w.depth_sigma_k * np.sqrt(var)          # lower confidence bound
        if not valid.all():                                          # unknown: assume shallow
            d_unknown = w.unknown_depth_m
            if d_unknown is None and valid.any():
                d_unknown = depth[valid].min()                       # shallowest seabed in view
            elif d_unknown is None:                                  # nothing known at all
                d_unknown = states[0, 0, 2] + w.target_altitude_m
            depth = np.where(valid, depth, d_unknown)
        slope = np.asarray(L["slope"], dtype=np.float64).reshape(K, T)
        rms = np.asarray(L["flatness"], dtype=np.float64).reshape(K, T)
        slope = np.where(valid & np.isfinite(slope), slope, 0.0)    # unknown: no slope term,
        rms = np.where(valid & np.isfinite(rms), rms, 0.0)          # and "flat" (worst for TAN)
        alt = depth - z                                              # (K, T) m above the seabed
        crashed = (alt < w.hard_clearance_m).any(axis=1)            # a crash costs the same
        over_pitch = _relu(np.abs(theta) - w.pitch_max_rad)
        off_speed = _relu(u - w.speed_max_mps) + _relu(w.speed_min_mps - u)   # one is 0
        d_xy = np.hypot(x - goal[0], y - goal[1])
        d_T = np.sqrt(d_xy[:, -1] ** 2 + (z[:, -1] - goal[2]) ** 2)
        return {
            "collision": w.collision * crashed,
            "clearance": w.clearance * (_relu(w.min_clearance_m - alt) ** 2).sum(axis=1),
            "altitude": w.altitude * ((alt - w.target_altitude_m) ** 2).sum(axis=1),
            "slope_pitch": w.slope_pitch * (slope * theta**2).sum(axis=1),
            "pitch_limit": w.pitch_limit * (over_pitch**2).sum(axis=1),
            "flatness": w.flatness * np.exp(-rms / w.flatness_ref_m).sum(axis=1),
            "speed": w.speed * (off_speed**2).sum(axis=1),
            "surface": w.surface * (_relu(w.surface_clearance_m - z) ** 2).sum(axis=1),
            "unknown": w.unknown * (~valid).sum(axis=1),
            "progress": w.progress * d_xy.sum(axis=1),
            "terminal": w.terminal * d_T,
        }


# ----------------------------------------------------------------------------------------------
# MPPI core (Williams et al. 2018, Alg. 2)
# ----------------------------------------------------------------------------------------------
class MPPI:
    """Sampling MPC: ``command(state, terrain_map, goal) -> control`` once per 0.5 s cycle.

    Parameters
    ----------
    config : MPPIConfig
    params : AUVParams of the model rolled out (and its control bounds).
    seed : int, seeds a numpy Generator; same seed and inputs give the same controls.
    dynamics : optional ``f(x0 (nx,), V (K, T, nu)) -> (K, T + 1, nx)``; default ``auv.rollout``.
    cost : optional ``f(states, V, terrain_map, goal) -> (K,)``; default TerrainCost(weights).

    Attributes after a command
    --------------------------
    last_costs (K,), last_weights (K,), ess (effective sample size 1 / sum w^2),
    nominal_cost (cost of the nominal before the update: sample 0 has no noise),
    sampled_rollouts (n_keep, T + 1, nx) and their sampled_costs (n_keep,), planned_controls
    (T, nu), nominal_rollout (T + 1, nx) of the updated plan (rolled out on first access).
    U (T, nu) is the warm-started nominal the next command starts from.
    """

    def __init__(self, config: MPPIConfig = MPPIConfig(), params: AUVParams = DEFAULT_PARAMS,
                 seed: int = 0, *, dynamics: Callable | None = None, cost: Callable | None = None):
        self.config, self.params, self.seed = config, params, seed
        c = config
        dm = params.delta_max_rad
        self.u_min = np.array(c.u_min if c.u_min is not None else (-dm, -dm, 0.0), dtype=float)
        self.u_max = np.array(c.u_max if c.u_max is not None else (dm, dm, params.n_max_rpm),
                              dtype=float)
        self.u_trim = np.array(c.u_trim, dtype=float)
        self.std = np.array(c.noise_std, dtype=float)
        if self.u_min.shape != self.std.shape or np.any(self.u_min >= self.u_max) \
                or np.any(self.u_trim < self.u_min) or np.any(self.u_trim > self.u_max):
            raise ValueError("control bounds must match noise_std, with u_min < u_trim <= u_max")
        if dynamics is None:
            dynamics = lambda x0, V: auv.rollout(x0, V, c.dt_s, c.substeps, params)  # noqa: E731
        self.dynamics = dynamics
        self.cost = TerrainCost(c.weights) if cost is None else cost
        T = c.horizon_steps
        # Savitzky-Golay is linear along time: precompute it as a (T, T) matrix
        self._sg = (savgol_filter(np.eye(T), c.sg_window, c.sg_order, axis=0, mode="nearest")
                    if c.sg_window else np.eye(T))
        self._n_null = int(math.floor(c.null_fraction * c.num_samples))
        keep = min(c.n_keep_rollouts, c.num_samples)
        self._keep = np.unique(np.linspace(0, c.num_samples - 1, keep).astype(int)) if keep else \
            np.zeros(0, dtype=int)
        self.reset()

    def reset(self):
        """Nominal back to trim, the generator re-seeded, the diagnostics cleared."""
        self.rng = np.random.default_rng(self.seed)
        self.U = np.tile(self.u_trim, (self.config.horizon_steps, 1))        # (T, nu)
        self.last_costs = self.last_weights = self.sampled_rollouts = self.sampled_costs = None
        self.ess = self.nominal_cost = float("nan")
        self._plan = self._x0 = self._nominal = None

    def command(self, state, terrain_map=None, goal=None, *, shift: bool = True) -> np.ndarray:
        """One MPPI iteration from ``state`` (12,); returns the control (3,) to apply now.

        With ``shift=False`` the nominal is refined in place (repeated calls iterate the
        optimisation at one state) instead of being advanced by one step.
        """
        c = self.config
        x0 = np.asarray(state, dtype=np.float64)
        if x0.ndim != 1 or not np.isfinite(x0).all():
            raise ValueError(f"state must be a finite 1-D vector, got shape {x0.shape}")
        K, T, nu = c.num_samples, c.horizon_steps, len(self.std)
        U = self.U
        eps = self.rng.standard_normal((K, T, nu)) * self.std           # (K, T, nu)
        eps[0] = 0.0                                                    # the nominal itself
        eps[1:1 + self._n_null] = self.u_trim - U                       # null samples at trim
        V = np.clip(U + eps, self.u_min, self.u_max)                    # (K, T, nu)
        eps = V - U
        X = self.dynamics(x0, V)                                        # (K, T + 1, nx)
        ok = np.isfinite(X).all(axis=(1, 2))
        if not ok.all():                                                # diverged rollouts
            X = np.where(ok[:, None, None], X, x0)
        S = np.asarray(self.cost(X, V, terrain_map, goal), dtype=np.float64)
        if c.gamma:                                                     # gamma u^T Sigma^-1 eps
            S = S + c.gamma * np.einsum("tn,ktn->k", (U - self.u_trim) / self.std**2, eps)
        S = np.where(ok & np.isfinite(S), S, np.inf)
        if not np.isfinite(S).any():
            raise FloatingPointError("every MPPI rollout diverged or had a non-finite cost")
        rho = S.min()
        w = np.exp(-(S - rho) / c.lambda_)                              # (K,) exp(-inf) = 0
        w /= w.sum()
        dU = self._sg @ np.einsum("k,ktn->tn", w, eps)                  # (T, nu), smoothed
        plan = np.clip(U + dU, self.u_min, self.u_max)
        self.last_costs, self.last_weights = S, w
        self.ess = float(1.0 / np.sum(w**2))
        self.nominal_cost = float(S[0])
        self.sampled_rollouts, self.sampled_costs = X[self._keep], S[self._keep]
        self._plan, self._x0, self._nominal = plan, x0, None
        u0 = plan[0].copy()
        self.U = np.concatenate([plan[1:], self.u_trim[None]]) if shift else plan.copy()
        return u0

    @property
    def planned_controls(self) -> np.ndarray | None:
        """(T, nu) the plan of the last command, before the warm-start shift."""
        return self._plan

    @property
    def nominal_rollout(self) -> np.ndarray | None:
        """(T + 1, nx) the last plan rolled out from the last state (computed on first access)."""
        if self._plan is not None and self._nominal is None:
            self._nominal = self.dynamics(self._x0, self._plan[None])[0]
        return self._nominal


# ----------------------------------------------------------------------------------------------
# Closed loop on the truth simulator
# ----------------------------------------------------------------------------------------------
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
        for _ in range(n_sub):
            x, act = vehicle.step(x, act, u, h)
            k += 1
            t = k * h
            if not np.isfinite(x).all():
                raise FloatingPointError(f"the truth simulation diverged at t = {t:.1f} s")
            if not bool(true_surface.contains(x[0], x[1])):
                reason = "left_map"
                break
            clear = float(true_surface.depth_at(x[0], x[1])) - x[2]
            min_clear = min(min_clear, clear)
            if clear < collision_margin_m:
                collided, reason = True, "collision"
                break
            if math.hypot(x[0] - goal[0], x[1] - goal[1]) < goal_tol_m:
                reached, reason = True, "goal"
                break
        ts.append(t)
        xs.append(x)
        acts.append(act)
        if reason != "time":
            break
    return ClosedLoopResult(t=np.array(ts), states=np.array(xs), controls=np.array(cmds),
                            actuators=np.array(acts), plan_ms=np.array(plan_ms),
                            collided=collided, reached=reached, min_clearance_m=min_clear,
                            stop_reason=reason)
