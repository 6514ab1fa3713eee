"""The AUV model's rollout restated for speed: the same model as ``auv.rollout``, fewer operations.

MPPI (:mod:`studyutils.nav.mppi`) rolls out K sampled control sequences every cycle; this module
gives it :func:`fast_rollout`, the torpedo AUV of :mod:`studyutils.sim.auv` (paper Sec. VI-B,
eq. 7: semi-implicit Euler, zero-order hold) with the forces written as one matrix product per
substep. The same states to 1e-9 relative (tests/test_planner.py); 2-2.5x faster on one thread.
The simulator's own code, which keys the cached datasets, is untouched.
"""

from __future__ import annotations

import numpy as np

from studyutils.sim import auv
from studyutils.sim.auv import DEFAULT_PARAMS, AUVParams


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
