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
defaults (the tests run a double integrator through the same core).

Speed (one thread): the default dynamics are :func:`fast_rollout`, ``auv.rollout``
restated in fewer numpy operations (the same states to 1e-9 relative; the simulator's code,
which keys the cached datasets, is untouched), the cost reads a ``ptm.TerrainMap`` through
``lookup_layers`` (the same numbers as ``lookup``, faster) and works on (T, K) arrays, and the
noise is scaled and clipped on (K, T nu) rows. ``scripts/bench_mppi.py`` times a cycle against
a baseline revision and splits it into its parts; tests/test_planner.py holds the fast path to the
straightforward one.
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

    The paper gives no weights. These follow a first quick closed-loop check
    (docs/navigation.md, "Cost weights"), retuned here with lambda = 3 on a 12 m ridge and a flat
    seabed (tests/test_planner.py): altitude 6.0 +- 0.05 m in cruise, ESS about 50-120 of 512.
    Two changes from that check: the crash penalty is paid once per rollout, not per step
    (per step, a crash later in the horizon is cheaper, so the planner slowed down in front of
    the ridge and then lacked the speed to climb), and progress is 50x that check's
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


def _relu(a):
    return np.maximum(a, 0.0)


def _sumsq(a):
    """(T, K) -> (K,) sum over time of a^2 (a is a temporary: squared in place)."""
    return np.square(a, out=a).sum(axis=0)


# ----------------------------------------------------------------------------------------------
# The AUV rollout restated for speed: the same model as auv.rollout, fewer operations
# ----------------------------------------------------------------------------------------------
# Rows of the feature matrix F (_NF, K) of one substep: nu, then the factors the forces of eq. 7
# are linear in; nu+ = G @ F folds M^-1, the step h and the Euler update into one product.
_F_ANN, _F_UA, _F_DR, _F_DS, _F_FU, _F_XLD, _F_ZLD, _F_CTSF, _F_ST, _F_CF = \
    6, 7, 8, 10, 12, 14, 15, 16, 17, 18
# the Coriolis monomials nu_i nu_j, in runs nu_i * nu[j0:j1:step] filled by one multiply each
_F_MONO_RUNS = ((0, slice(4, 6), 20), (3, slice(3, 6), 22), (2, slice(3, 5), 25),
                (1, slice(3, 6, 2), 27), (4, slice(4, 6), 29))
_F_MONO = {(i, j): row + n for i, js, row in _F_MONO_RUNS
           for n, j in enumerate(range(6)[js])}
_NF = 31


def _coriolis_quadratic(d, tol: float = 1e-12) -> dict:
    """C(nu) nu of the vehicle model as a quadratic form: {(i, j): (6,) coefficients}, i <= j.

    The terms of ``studyutils.sim.vehicle._coriolis_core``: C(nu) nu = [w x a1; v x a1 + w x a2]
    with a = M nu, less the Munk and coupling entries of C_A that it removes. Coefficients under
    ``tol`` max|M| (what is left of terms that cancel, e.g. u w in pitch) are dropped.
    """
    a = [dict(row) for row in d.M_nz]                               # a = M nu, linear forms
    C = [{} for _ in range(6)]

    def add(k, coef, i, form):                                      # C_k += coef nu_i form
        for j, c in form.items():
            key = (min(i, j), max(i, j))
            C[k][key] = C[k].get(key, 0.0) + coef * c

    def cross(rows, x, y):                                          # x (indices) cross y (forms)
        for k, (i1, j1, i2, j2) in zip(rows, ((1, 2, 2, 1), (2, 0, 0, 2), (0, 1, 1, 0))):
            add(k, 1.0, x[i1], y[j1])
            add(k, -1.0, x[i2], y[j2])

    cross((0, 1, 2), (3, 4, 5), a[:3])                              # w x a1
    cross((3, 4, 5), (0, 1, 2), a[:3])                              # v x a1
    cross((3, 4, 5), (3, 4, 5), a[3:])                              # w x a2
    A1, A2, A3 = d.M_A[0, 0], d.M_A[1, 1], d.M_A[2, 2]
    for k, coef, i, j in ((0, -A3, 2, 4), (0, A2, 1, 5), (1, -A1, 0, 5), (2, A1, 0, 4),
                          (4, -(A1 - A3), 0, 2), (5, -(A2 - A1), 0, 1)):
        add(k, coef, i, {j: 1.0})
    out, small = {}, tol * np.abs(d.M).max()
    for k in range(6):
        for key, c in C[k].items():
            if abs(c) > small:
                out.setdefault(key, np.zeros(6))[k] = c
    return out


class _AUVRollout:
    """``auv.rollout`` (``vehicle.step``: semi-implicit Euler, zero-order hold) in fewer numpy
    operations, for the MPPI cycle; equal to it to rounding (tests/test_planner.py: 1e-9).

    Per substep the same forces as ``vehicle._nu_dot_core``, rearranged: the forces are linear in
    31 factors (nu, |n| n, U |n|, delta U^2, the faded u and v, hull lift and drag, restoring, the
    two cross-flow sums and 11 Coriolis monomials), so ``nu + h M^-1 f`` is one (6, 31) matrix
    product; cos and sin alpha are (u, w) / sqrt(u^2 + w^2) instead of cos(atan2), cos and sin
    of the Euler angles come from one tangent of the half angle (eta is kept with its angles
    halved, which is exact), and the strip sums of the cross-flow drag over the 21 hull stations
    are in closed form (the stations where v + x_i r < 0 are a run of them, so the sums are
    quadratics in v, r with prefix-sum coefficients). Row views and work arrays are made once
    per call. With a current (``has_current``) :func:`fast_rollout` calls ``auv.rollout``.
    """

    def __init__(self, params: AUVParams, dt: float, substeps: int):
        p, d = params, params.derived
        self.params, self.substeps = p, int(substeps)
        self.h = h = float(dt) / int(substeps)
        quad = _coriolis_quadratic(d)
        self.supported = not d.has_current and set(quad) <= set(_F_MONO)
        B = np.zeros((6, _NF))                                      # f = B @ F (eq. 7's forces)
        Dl = d.D_lin
        cr = 0.5 * p.rho * p.A_r_m2 * p.CL_delta_r
        cs = 0.5 * p.rho * p.A_s_m2 * p.CL_delta_s
        zW = p.z_g_m * d.W
        B[2, 2], B[3, 3], B[4, 4], B[5, 5] = -Dl[2], -Dl[3], -Dl[4], -Dl[5]
        B[0, _F_ANN] = (1 - p.t_prop) * p.rho * p.D_prop_m**4 * p.K_T0      # |n| n, bollard
        B[3, _F_ANN] = p.prop_torque_scale * p.rho * p.D_prop_m**5 * p.K_Q0
        B[0, _F_UA] = (1 - p.t_prop) * d.kT1                                 # U |n|, n > 0
        B[3, _F_UA] = p.prop_torque_scale * d.kQ1
        B[1, _F_DR], B[5, _F_DR], B[0, _F_DR + 1] = -cr, -cr * p.x_r_m, -cr  # dr, dr^2 U_h^2
        B[2, _F_DS], B[4, _F_DS], B[0, _F_DS + 1] = -cs, cs * p.x_s_m, -cs   # ds, ds^2 U_v^2
        B[0, _F_FU], B[1, _F_FU + 1] = -Dl[0], -Dl[1]                       # e^(-3 U) (u, v)
        B[0, _F_XLD], B[2, _F_ZLD] = d.q_hull, -d.q_hull                     # hull lift, drag
        B[3, _F_CTSF], B[4, _F_ST] = -zW, -zW                                # restoring
        B[1, _F_CF], B[5, _F_CF + 1] = 1.0, 1.0                              # cross-flow sums
        for key, c in quad.items():
            if key in _F_MONO:
                B[:, _F_MONO[key]] = -c
        G = h * (d.M_inv @ B)                                       # nu+ = G @ F
        G[:, :6] += np.eye(6)
        self.G = np.asfortranarray(G)                               # OpenBLAS: faster so
        # cross-flow: sum_i |v + x_i r| (v + x_i r) (1, x_i). With k = #{x_i < -v / r} (the
        # stations where v + x_i r has the sign of -r) it is sign(r) (Q0 v^2 + 2 Q1 v r + Q2 r^2,
        # Q1 v^2 + 2 Q2 v r + Q3 r^2), Qj(k) = sum_i x_i^j - 2 sum_{i < k} x_i^j
        x = d.cf_x[:, 0]
        self.cf_a, self.cf_b = -1.0 / (x[1] - x[0]), -x[0] / (x[1] - x[0])   # k = ceil(a v/r + b)
        self.cf_n = float(len(x))
        P = np.zeros((4, len(x) + 1))
        P[:, 1:] = np.cumsum(x[None, :] ** np.arange(4)[:, None], axis=1)
        self.cf_q = -d.cf_k * (P[:, -1:] - 2.0 * P)                  # (4, S + 2), times -cf_k

    def __call__(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """x0 (12,) or (K, 12), U (K, T, 3), both finite -> states (T + 1, 12, K)."""
        p, h, d = self.params, self.h, self.params.derived
        K, T = U.shape[:2]
        Uc = np.ascontiguousarray(U.transpose(1, 2, 0))             # (T, 3, K)
        dm, nm = p.delta_max_rad, p.n_max_rpm
        D = np.empty((T, 2, 2, K))                                  # (dr, dr^2), (ds, ds^2)
        np.minimum(np.maximum(Uc[:, :2], -dm), dm, out=D[:, :, 0])
        np.multiply(D[:, :, 0], D[:, :, 0], out=D[:, :, 1])
        n = np.minimum(np.maximum(Uc[:, 2], -nm), nm) / 60.0         # rps
        ann, an_fwd = np.abs(n) * n, np.maximum(n, 0.0)              # |n| n, |n| if n > 0
        out = np.empty((T + 1, 12, K))
        out[0] = np.broadcast_to(x0, (K, 12)).T
        E = out[0, :6].copy()                                       # eta, the angles halved
        E[3:] *= 0.5                                                # (exact: 2 E is the angle)
        h_e = np.array([h, h, h, 0.5 * h, 0.5 * h, 0.5 * h])[:, None]
        Fa, Fb = np.empty((_NF, K)), np.empty((_NF, K))             # features, nu in rows 0-5
        Fa[:6] = out[0, 6:]
        TH, T2, COS, SIN, SQ = np.empty((5, 3, K))
        cf, ct, cp = COS
        sf, st, sp = SIN
        uu, vv, ww = SQ
        U2, Us, fade, alpha, Uuw, Gq, rr, h1, tmp, kf, sgn = np.empty((11, K))
        UHV = np.empty((2, K))                                      # u^2 + v^2, u^2 + w^2
        Urh2, Urv2 = UHV
        CLD, WM, UM, YN2 = np.empty((4, 2, K))                      # (CL, CD), w (..), u (..)
        CL, CD = CLD
        TK = np.empty((4, K))
        ED = np.empty((6, K))                                       # eta_dot
        ED0, ED1, ED2, ED3, ED4, ED5 = ED
        P1, P2, BQ1, BQ2 = np.empty((4, 2, K))
        B1, QS = BQ1
        B2, QC = BQ2
        G, cLa, CD0, kind, fk = self.G, d.CL_alpha, d.CD0, d.k_induced, -p.damping_fade
        cf_q, cf_a, cf_b, cf_n = self.cf_q, self.cf_a, self.cf_b, self.cf_n

        def views(F):                                               # row views, made once
            return (tuple(F[:6]), F[0:3], F[0:2], F[1:6:3], F[2:6:3], F[0], F[3],
                    F[_F_UA], F[_F_DR:_F_DR + 2], F[_F_DS:_F_DS + 2], F[_F_FU:_F_FU + 2],
                    F[_F_XLD], F[_F_ZLD], F[_F_CTSF], F[_F_ST], F[_F_CF:_F_CF + 2],
                    F[_F_MONO[(1, 5)]], tuple((F[i], F[js], F[row:row + len(range(6)[js])])
                                              for i, js, row in _F_MONO_RUNS))

        cur, nxt = (Fa, views(Fa)), (Fb, views(Fb))
        with np.errstate(divide="ignore", invalid="ignore"):        # v / r at r = 0: clamped
            for t in range(T):
                Fa[_F_ANN] = ann[t]
                Fb[_F_ANN] = ann[t]
                drt, dst, anf = D[t, 0], D[t, 1], an_fwd[t]
                for _ in range(self.substeps):
                    (u, v, w, _, _, r), F03, F01, _, _, _, _, fUA, fDR, fDS, fFU, fXLD, fZLD, \
                        fCTSF, fST, fCF, vr, monos = cur[1]
                    Fn, (VQ, WR, un, pn) = nxt[0], nxt[1][3:7]
                    # cos, sin (phi, theta, psi) = 2 / (1 + t^2) - 1, t 2 / (1 + t^2), t = tan(E)
                    np.tan(E[3:6], TH)
                    np.multiply(TH, TH, T2)
                    np.add(T2, 1.0, T2)
                    np.divide(2.0, T2, T2)
                    np.subtract(T2, 1.0, COS)
                    np.multiply(TH, T2, SIN)
                    # speeds, linear damping faded by exp(-3 U)
                    np.multiply(F03, F03, SQ)
                    np.add(uu, SQ[1:3], UHV)
                    np.add(Urh2, ww, U2)
                    np.sqrt(U2, Us)
                    np.multiply(Us, fk, fade)
                    np.exp(fade, fade)
                    np.multiply(F01, fade, fFU)
                    # hull lift and drag: (cos, sin) alpha = (u, w) / sqrt(u^2 + w^2)
                    np.arctan2(w, u, alpha)
                    np.multiply(alpha, cLa, CL)
                    np.multiply(CL, kind, CD)
                    np.multiply(CD, CL, CD)
                    np.add(CD, CD0, CD)
                    np.sqrt(Urv2, Uuw)
                    np.divide(U2, Uuw, Gq)
                    np.multiply(CLD, w, WM)
                    np.multiply(CLD, u, UM)
                    np.subtract(WM[0], UM[1], fXLD)                # U^2 (sin a CL - cos a CD)
                    np.multiply(fXLD, Gq, fXLD)
                    np.add(WM[1], UM[0], fZLD)                     # U^2 (sin a CD + cos a CL)
                    np.multiply(fZLD, Gq, fZLD)
                    if not Uuw.all():                              # u = w = 0: alpha = 0
                        z = Uuw == 0.0
                        fXLD[z] = -CD0 * U2[z]
                        fZLD[z] = 0.0
                    # propeller, fins, restoring, Coriolis monomials
                    np.multiply(Us, anf, fUA)
                    np.multiply(drt, Urh2, fDR)
                    np.multiply(dst, Urv2, fDS)
                    np.multiply(ct, sf, fCTSF)
                    fST[...] = st
                    for nu_i, nu_js, rows in monos:
                        np.multiply(nu_js, nu_i, rows)
                    # cross-flow drag, the strip sums in closed form
                    np.divide(v, r, kf)
                    np.multiply(kf, cf_a, kf)
                    np.add(kf, cf_b, kf)
                    np.ceil(kf, kf)
                    np.fmin(kf, cf_n, kf)                          # k < 0, -inf, NaN (v = r =
                    np.take(cf_q, kf.astype(np.intp), axis=1, out=TK, mode="clip")  # 0): 0
                    np.multiply(r, r, rr)
                    np.multiply(vr, 2.0, tmp)
                    np.multiply(TK[0:2], vv, fCF)
                    np.multiply(TK[1:3], tmp, YN2)
                    np.add(fCF, YN2, fCF)
                    np.multiply(TK[2:4], rr, YN2)
                    np.add(fCF, YN2, fCF)
                    np.copysign(1.0, r, sgn)
                    np.multiply(fCF, sgn, fCF)
                    # nu+ = nu + h M^-1 f
                    np.matmul(G, cur[0], Fn[:6])
                    # eta+ = eta + h J(eta) nu+ (eqs. 8-10, the old angles' trig)
                    np.multiply(VQ, sf, P1)
                    np.multiply(WR, cf, P2)
                    np.add(P1, P2, BQ1)                            # sf (v, q) + cf (w, r)
                    np.multiply(VQ, cf, P1)
                    np.multiply(WR, sf, P2)
                    np.subtract(P1, P2, BQ2)                       # cf (v, q) - sf (w, r)
                    np.multiply(ct, un, h1)
                    np.multiply(st, B1, tmp)
                    np.add(h1, tmp, h1)
                    np.multiply(cp, h1, ED0)
                    np.multiply(sp, B2, tmp)
                    np.subtract(ED0, tmp, ED0)
                    np.multiply(sp, h1, ED1)
                    np.multiply(cp, B2, tmp)
                    np.add(ED1, tmp, ED1)
                    np.multiply(ct, B1, ED2)
                    np.multiply(st, un, tmp)
                    np.subtract(ED2, tmp, ED2)
                    np.divide(QS, ct, ED5)
                    np.multiply(ED5, st, ED3)
                    np.add(ED3, pn, ED3)
                    ED4[...] = QC
                    np.multiply(ED, h_e, ED)
                    np.add(E, ED, E)
                    cur, nxt = nxt, cur
                out[t + 1, :3] = E[:3]
                np.multiply(E[3:], 2.0, out[t + 1, 3:6])
                out[t + 1, 6:] = cur[0][:6]
        return out


def fast_rollout(state, controls_seq, dt: float = 0.5, substeps: int = 5,
                 params: AUVParams = DEFAULT_PARAMS, _model: _AUVRollout | None = None
                 ) -> np.ndarray:
    """``auv.rollout`` (same arguments, same checks, same states to rounding), 2-2.5x faster.

    Returns (K, T + 1, 12), a transposed view of a components-first (T + 1, 12, K) array (not
    C-contiguous). Models with a current go to ``auv.rollout``.
    """
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    U = np.asarray(controls_seq, dtype=np.float64)
    x0 = np.asarray(state, dtype=np.float64)
    model = _model
    if model is None or model.params is not params or model.substeps != substeps \
            or model.h != float(dt) / int(substeps):
        model = _AUVRollout(params, dt, substeps)
    ok = (model.supported and U.ndim == 3 and U.shape[-1] == 3 and U.shape[0] >= 1
          and 0 < model.h <= auv.MAX_STEP_S * (1 + 1e-9) and x0.shape in ((12,), (U.shape[0], 12))
          and np.isfinite(U).all() and np.isfinite(x0).all())
    if not ok:                                                      # auv.rollout's errors
        return auv.rollout(state, controls_seq, dt, substeps, params)
    return model(x0, U).transpose(2, 0, 1)


# ----------------------------------------------------------------------------------------------
# Cost: the terrain layers (paper Sec. V-VI: depth, slope, flatness)
# ----------------------------------------------------------------------------------------------
class TerrainCost:
    """S_k of each sampled AUV trajectory from the terrain map; one look-up for all K T points
    (``lookup_layers`` where the map has it, as ``ptm.TerrainMap`` does, else ``lookup``).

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
        # every (K, T) array is used as its (T, K) transpose: contiguous for fast_rollout
        x, y, z = X[..., 0].T, X[..., 1].T, X[..., 2].T
        theta, u = X[..., 4].T, X[..., 6].T
        names = ("depth", "slope", "flatness") + (("variance",) if w.depth_sigma_k else ())
        if hasattr(terrain_map, "lookup_layers"):                    # ptm.TerrainMap: faster
            L = terrain_map.lookup_layers(x.ravel(), y.ravel(), names)
        else:
            L = terrain_map.lookup(x.ravel(), y.ravel())
        depth = np.asarray(L["depth"], dtype=np.float64).reshape(T, K)
        valid = np.asarray(L["valid"], dtype=bool).reshape(T, K) & np.isfinite(depth)
        if w.depth_sigma_k:
            var = np.asarray(L["variance"], dtype=np.float64).reshape(T, K)
            var = np.where(valid & np.isfinite(var), np.maximum(var, 0.0), 0.0)
            depth = depth - w.depth_sigma_k * np.sqrt(var)          # lower confidence bound
        all_valid = bool(valid.all())
        if not all_valid:                                            # unknown: assume shallow
            d_unknown = w.unknown_depth_m
            if d_unknown is None and valid.any():
                d_unknown = depth[valid].min()                       # shallowest seabed in view
            elif d_unknown is None:                                  # nothing known at all
                d_unknown = states[0, 0, 2] + w.target_altitude_m
            depth = np.where(valid, depth, d_unknown)
        slope = np.asarray(L["slope"], dtype=np.float64).reshape(T, K)
        rms = np.asarray(L["flatness"], dtype=np.float64).reshape(T, K)
        ok_s, ok_r = np.isfinite(slope), np.isfinite(rms)            # unknown: no slope term,
        if not (all_valid and ok_s.all()):                           # and "flat" (worst for TAN)
            slope = np.where(valid & ok_s, slope, 0.0)
        if not (all_valid and ok_r.all()):
            rms = np.where(valid & ok_r, rms, 0.0)
        alt = depth - z                                              # (T, K) m above the seabed
        crashed = (alt < w.hard_clearance_m).any(axis=0)            # a crash costs the same
        over_pitch = _relu(np.abs(theta) - w.pitch_max_rad)
        off_speed = _relu(u - w.speed_max_mps) + _relu(w.speed_min_mps - u)   # one is 0
        d_xy = np.hypot(x - goal[0], y - goal[1])
        d_T = np.sqrt(d_xy[-1] ** 2 + (z[-1] - goal[2]) ** 2)
        return {
            "collision": w.collision * crashed,
            "clearance": w.clearance * _sumsq(_relu(w.min_clearance_m - alt)),
            "altitude": w.altitude * _sumsq(alt - w.target_altitude_m),
            "slope_pitch": w.slope_pitch * (slope * theta**2).sum(axis=0),
            "pitch_limit": w.pitch_limit * _sumsq(over_pitch),
            "flatness": w.flatness * np.exp(-rms / w.flatness_ref_m).sum(axis=0),
            "speed": w.speed * _sumsq(off_speed),
            "surface": w.surface * _sumsq(_relu(w.surface_clearance_m - z)),
            "unknown": w.unknown * (T - np.count_nonzero(valid, axis=0)),
            "progress": w.progress * d_xy.sum(axis=0),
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
