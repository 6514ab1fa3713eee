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
   (docs/navigation.md, "MPPI settings").
3. w_k = exp(-(S_k - min S) / lambda) / sum_j (...)        (log-sum-exp, never overflows).
4. U <- clip(U + SG(sum_k w_k eps_k)), a Savitzky-Golay filter along time on the update.
5. Apply u_0; warm start: shift U left by one step and append trim.

The core takes any ``dynamics(x0 (nx,), V (K, T, nu)) -> (K, T + 1, nx)`` and
``cost(states, V, terrain_map, goal) -> (K,)``; the AUV and :class:`TerrainCost` are the
defaults (the tests run a double integrator through the same core). The cost is
:mod:`studyutils.nav.cost`'s; flying the plan against the true seabed is
:mod:`studyutils.nav.planner`'s.

Speed (one thread): the default dynamics are :func:`~studyutils.sim.rollout.fast_rollout`, ``auv.rollout``
restated in fewer numpy operations (the same states to 1e-9 relative; the simulator's code,
which keys the cached datasets, is untouched), the cost reads a ``ptm.TerrainMap`` through
``lookup_layers`` (the same numbers as ``lookup``, faster) and works on (T, K) arrays, and the
noise is scaled and clipped on (K, T nu) rows. ``scripts/bench_mppi.py`` times a cycle against
a baseline revision and splits it into its parts; tests/test_planner.py holds the fast path to the
straightforward one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.signal import savgol_filter

from studyutils.nav.cost import CostWeights, TerrainCost
from studyutils.sim.auv import DEFAULT_PARAMS, AUVParams
from studyutils.sim.rollout import _AUVRollout, fast_rollout


@dataclass(frozen=True)
class MPPIConfig:
    """MPPI settings (docs/navigation.md, "MPPI settings"): 20 steps of 0.5 s (10 s at 2 Hz),
    K = 512, gamma = 0.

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


class MPPI:
    """Sampling MPC: ``command(state, terrain_map, goal) -> control`` once per 0.5 s cycle.

    Parameters
    ----------
    config : MPPIConfig
    params : AUVParams of the model rolled out (and its control bounds).
    seed : int, seeds a numpy Generator; same seed and inputs give the same controls.
    dynamics : optional ``f(x0 (nx,), V (K, T, nu)) -> (K, T + 1, nx)``; default
        :func:`fast_rollout` (``auv.rollout``, faster; its states are a transposed view).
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
        if dynamics is None:                                            # auv.rollout, faster
            model = _AUVRollout(params, c.dt_s, c.substeps)
            dynamics = lambda x0, V: fast_rollout(x0, V, c.dt_s, c.substeps, params,  # noqa: E731
                                                  _model=model)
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
        eps = self.rng.standard_normal((K, T, nu))                      # (K, T, nu)
        flat = eps.reshape(K, T * nu)                                   # (K, T nu): long rows
        flat *= np.tile(self.std, T)
        eps[0] = 0.0                                                    # the nominal itself
        eps[1:1 + self._n_null] = self.u_trim - U                       # null samples at trim
        V = U.reshape(T * nu) + flat                                    # clipped to the bounds
        np.maximum(V, np.tile(self.u_min, T), out=V)
        np.minimum(V, np.tile(self.u_max, T), out=V)
        np.subtract(V, U.reshape(T * nu), out=flat)
        V = V.reshape(K, T, nu)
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
        dU = self._sg @ (w @ eps.reshape(K, T * nu)).reshape(T, nu)     # (T, nu), smoothed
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
