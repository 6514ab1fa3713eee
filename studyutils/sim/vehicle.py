"""The vehicle model: a 6-DOF REMUS 100 / cruciform torpedo (paper Sec. VI-B, eqs. 7-10).

The paper models its vehicle after Fossen [29] as "a cylindrical rotating body with a single rear
propeller and cruciform control surfaces" (eq. 7) moving by the kinematics of eq. 8-10:

    M nu_dot + C(nu) nu + (D(nu) + D_n(nu)) nu + g(eta) = tau          (eq. 7, with restoring g)
    eta_dot = J(eta) nu,   J = diag(J1, J2)                             (eq. 8, 9, 10)

It gives no numbers, so the REMUS 100 values of Fossen's models are used (Fossen, Handbook of Marine Craft
Hydrodynamics and Motion Control): a prolate spheroid hull, Lamb's added mass, linear damping from time constants and damping
ratios, hull lift/drag, strip-theory cross-flow drag, fin drag, a Wageningen-type propeller and
lumped rudder / stern-plane forces. Written from those equations; no code was copied.

Conventions (fixed for the package):

* World frame NED (x north, y east, z down, metres); body frame x forward, y starboard, z down.
* state (..., 12) = eta [x, y, z, phi, theta, psi] + nu [u, v, w, p, q, r] (m, rad, m/s, rad/s).
  psi is not wrapped (continuous), so rollouts have no jumps.
* controls (..., 3) = [delta_r rudder (rad), delta_s stern plane (rad), n propeller (rpm)].
  Positive delta_r turns to starboard (psi grows); positive delta_s pitches the nose down.

This module is the planner's model (:func:`step`, :func:`rollout`): controls held (zero-order
hold), no actuator lag, semi-implicit Euler at h <= 0.1 s, vectorised over any leading axes. The
truth simulator :class:`studyutils.sim.auv.TorpedoAUV` adds first-order actuator lags to it.
"""

from __future__ import annotations

import numpy as np

from studyutils.sim.auv_params import DEFAULT_PARAMS, AUVParams, _Derived

MAX_STEP_S = 0.1
"""Largest integration step accepted: the reference saw rollouts diverge at h = 0.25 s."""

RPM_TO_SPEED = 1.675e-3
"""Steady surge speed per rpm (m/s per rpm) of this model: 1.674 m/s at 1000 rpm."""


# ----------------------------------------------------------------------------------------------
# Kinematics (eqs. 8-10)
# ----------------------------------------------------------------------------------------------
def J1(phi, theta, psi) -> np.ndarray:
    """Body-to-world rotation R_zyx(phi, theta, psi) (paper eq. 9): (...,) rad -> (..., 3, 3)."""
    ang = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (phi, theta, psi)))
    cf, sf, ct, st, cp, sp = (f(a) for a in ang for f in (np.cos, np.sin))
    rows = ((cp * ct, cp * st * sf - sp * cf, sp * sf + cp * cf * st),
            (sp * ct, cp * cf + sf * st * sp, st * sp * cf - cp * sf),
            (-st, ct * sf, ct * cf))
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def J2(phi, theta) -> np.ndarray:
    """Body rates to Euler-angle rates T_zyx(phi, theta) (paper eq. 10). (...,) rad -> (..., 3, 3).

    Singular at theta = +-90 deg; the planner's pitch limits keep far from it.
    """
    phi, theta = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (phi, theta)))
    cf, sf, ct, tt = np.cos(phi), np.sin(phi), np.cos(theta), np.tan(theta)
    T = np.zeros(phi.shape + (3, 3))
    T[..., 0, 0], T[..., 0, 1], T[..., 0, 2] = 1.0, sf * tt, cf * tt
    T[..., 1, 1], T[..., 1, 2] = cf, -sf
    T[..., 2, 1], T[..., 2, 2] = sf / ct, cf / ct
    return T


def pose_matrix(eta: np.ndarray) -> np.ndarray:
    """Body-to-world (NED) homogeneous transforms: eta (..., 6) -> (..., 4, 4).

    eta = [x, y, z, phi, theta, psi]; a (..., 12) state works too (its first 6 entries are read).
    """
    eta = np.asarray(eta, dtype=np.float64)
    if eta.ndim < 1 or eta.shape[-1] < 6:
        raise ValueError(f"eta must have shape (..., 6) or (..., 12), got {eta.shape}")
    T = np.zeros(eta.shape[:-1] + (4, 4))
    T[..., :3, :3] = J1(eta[..., 3], eta[..., 4], eta[..., 5])
    T[..., :3, 3] = eta[..., :3]
    T[..., 3, 3] = 1.0
    return T


# ----------------------------------------------------------------------------------------------
# Kinetics (eq. 7). The cores work on component tuples (u, v, w, ...) of arrays of any shape, so a
# batch of K states costs the same few hundred numpy operations as one state.
# ----------------------------------------------------------------------------------------------
def _matvec(nz, x):
    """(A x)_i for a sparse 6 x 6 A given as its nonzeros per row, x a sequence of 6 arrays."""
    return tuple(sum(a * x[j] for j, a in row) for row in nz)


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _coriolis_core(nu_r, d: _Derived) -> tuple:
    """C(nu_r) nu_r as 6 components.

    Fossen's m2c in cross-product form, C(nu) nu = [w x a1 ; v x a1 + w x a2] with a = M nu,
    applied once to M = M_RB + M_A (C is linear in M). Then the Munk-moment and coupling entries
    of C_A, (1,5) (5,1) (1,6) (6,1) (2,6) (6,2) (3,5) (5,3) (1-based), are removed as in the
    reference ("they destabilise the model without quadratic rotational damping"). The removed
    pairs are skew, so nu^T C nu = 0 still holds (C does no work).
    """
    u, v, w, p, q, r = nu_r
    a = _matvec(d.M_nz, nu_r)
    lin, ang = (u, v, w), (p, q, r)
    t1 = _cross(ang, a[:3])
    t2a, t2b = _cross(lin, a[:3]), _cross(ang, a[3:])
    A1, A2, A3 = d.M_A[0, 0], d.M_A[1, 1], d.M_A[2, 2]
    return (
        t1[0] - (A3 * w * q - A2 * v * r),
        t1[1] - A1 * u * r,
        t1[2] + A1 * u * q,
        t2a[0] + t2b[0],
        t2a[1] + t2b[1] - (A1 - A3) * u * w,                         # Munk moment in pitch removed
        t2a[2] + t2b[2] - (A2 - A1) * u * v,                         # Munk moment in yaw removed
    )


def _controls_core(ctrl, p: AUVParams) -> tuple:
    """Saturated controls (3 arrays) -> the control terms held over a step (zero-order hold)."""
    dm = p.delta_max_rad
    dr = np.minimum(np.maximum(ctrl[0], -dm), dm)
    ds = np.minimum(np.maximum(ctrl[1], -dm), dm)
    n = np.minimum(np.maximum(ctrl[2], -p.n_max_rpm), p.n_max_rpm) / 60.0   # rps
    an = np.abs(n)
    cr = 0.5 * p.rho * p.A_r_m2 * p.CL_delta_r
    cs = 0.5 * p.rho * p.A_s_m2 * p.CL_delta_s
    Dp = p.D_prop_m
    return (cr * dr, cr * dr * dr, cs * ds, cs * ds * ds,
            p.rho * Dp**4 * p.K_T0 * an * n,                        # bollard thrust K_T0 |n| n
            p.rho * Dp**5 * p.K_Q0 * an * n,                        # bollard torque K_Q0 |n| n
            np.where(n > 0, an, 0.0))                               # |n| on the forward branch


def _trig(eta):
    return tuple(f(eta[i]) for i in (3, 4, 5) for f in (np.cos, np.sin))


def _nu_dot_core(trig, nu, cc, p: AUVParams) -> tuple:
    """nu_dot (6 components) from trig of eta, nu (6), control terms cc (eq. 7 solved for nu_dot).

    nu_dot = nu_c_dot + M^-1 (tau - C(nu_r) nu_r - D(nu_r) nu_r - g(eta)), nu_r = nu - nu_c.
    """
    d = p.derived
    cf, sf, ct, st, cp, sp = trig
    if d.has_current:                                               # nu_c = J1^T v_c (body frame)
        vx, vy, vz = d.current
        uc = cp * ct * vx + sp * ct * vy - st * vz
        vc = (-sp * cf + cp * st * sf) * vx + (cp * cf + sf * st * sp) * vy + ct * sf * vz
        wc = (sp * sf + cp * cf * st) * vx + (-cp * sf + st * sp * cf) * vy + ct * cf * vz
        nu_r = (nu[0] - uc, nu[1] - vc, nu[2] - wc, nu[3], nu[4], nu[5])
    else:
        nu_r = tuple(nu)
    u, v, w, p_, q, r = nu_r
    crd, crd2, csd, csd2, T0, Q0, an_fwd = cc
    uu, vv, ww = u * u, v * v, w * w
    Urh2, Urv2 = uu + vv, uu + ww
    U2 = Urh2 + ww
    U = np.sqrt(U2)

    # linear damping D nu; surge and sway faded by exp(-3 U_r) (quadratic terms take over)
    fade = np.exp(-p.damping_fade * U)
    Dl = d.D_lin

    # hull lift and drag (part of D_n), alpha = atan2(w_r, u_r)
    alpha = np.arctan2(w, u)
    CL = d.CL_alpha * alpha
    CD = d.CD0 + CL * CL * d.k_induced
    qS = d.q_hull * U2
    ca, sa = np.cos(alpha), np.sin(alpha)
    X_ld = qS * (sa * CL - ca * CD)
    Z_ld = -qS * (sa * CD + ca * CL)

    # cross-flow drag by strip theory over the hull stations x_i (part of D_n)
    xs = d.cf_x.reshape(d.cf_x.shape[:1] + (1,) * np.ndim(v))
    vr = v + xs * r                                                  # (S + 1, ...)
    cfl = np.abs(vr) * vr
    Y_cf, N_cf = np.tensordot(d.cf_w, cfl, axes=(1, 0))             # -k sum(.), -k sum(x_i .)

    # propeller: X_p = rho D^4 (K_T0 |n| n + (K_Tmax - K_T0)/J_max (V_a / D) |n|) for n > 0,
    # rho D^4 K_T0 |n| n in reverse; K_p likewise with D^5 and K_Q; V_a = 0.944 |nu_r| (water)
    X_p = T0 + d.kT1 * U * an_fwd
    K_p = Q0 + d.kQ1 * U * an_fwd

    # lumped rudder and stern planes (lift, and drag in X); positive delta_s -> negative pitch
    Y_r = -crd * Urh2
    Z_s = -csd * Urv2
    X_fin = -(crd2 * Urh2 + csd2 * Urv2)

    # restoring g(eta), W = B and r_b = 0 (neutrally buoyant): only z_g W terms in roll and pitch
    zW = p.z_g_m * d.W
    C = _coriolis_core(nu_r, d)
    f = (
        (1 - p.t_prop) * X_p + X_fin + X_ld - Dl[0] * fade * u - C[0],
        Y_r + Y_cf - Dl[1] * fade * v - C[1],
        Z_s + Z_ld - Dl[2] * w - C[2],
        p.prop_torque_scale * K_p - Dl[3] * p_ - zW * ct * sf - C[3],
        -p.x_s_m * Z_s - Dl[4] * q - zW * st - C[4],
        p.x_r_m * Y_r + N_cf - Dl[5] * r - C[5],
    )
    acc = _matvec(d.M_inv_nz, f)
    if d.has_current:                                               # nu_c_dot = nu_c x omega
        dc = _cross((uc, vc, wc), (nu[3], nu[4], nu[5]))
        acc = (acc[0] + dc[0], acc[1] + dc[1], acc[2] + dc[2]) + acc[3:]
    return acc


def _eta_dot_core(trig, nu) -> tuple:
    """eta_dot = J(eta) nu (eqs. 8-10) as 6 components."""
    cf, sf, ct, st, cp, sp = trig
    u, v, w, p, q, r = nu
    qs, qc = q * sf + r * cf, q * cf - r * sf
    return (
        cp * ct * u + (cp * st * sf - sp * cf) * v + (sp * sf + cp * cf * st) * w,
        sp * ct * u + (cp * cf + sf * st * sp) * v + (st * sp * cf - cp * sf) * w,
        -st * u + ct * sf * v + ct * cf * w,
        p + qs * st / ct,
        qc,
        qs / ct,
    )


def _check_last(x, n: int, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim < 1 or x.shape[-1] != n:
        raise ValueError(f"{name} must have shape (..., {n}), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contains NaN or inf")
    return x


def _check_h(h: float) -> float:
    if not isinstance(h, (int, float, np.floating, np.integer)) or not np.isfinite(h) \
            or h <= 0 or h > MAX_STEP_S * (1 + 1e-9):
        raise ValueError(f"integration step h must be in (0, {MAX_STEP_S}] s, got {h!r} "
                         "(coarser steps diverge)")
    return float(h)


def nu_dot(eta, nu, controls, params: AUVParams = DEFAULT_PARAMS) -> np.ndarray:
    """Body accelerations M^-1 (tau - C(nu_r) nu_r - D(nu_r) nu_r - g(eta)) (paper eq. 7).

    Parameters
    ----------
    eta : (..., 6) pose [x, y, z, phi, theta, psi] (m, rad), NED.
    nu : (..., 6) body velocities [u, v, w, p, q, r] (m/s, rad/s).
    controls : (..., 3) [delta_r (rad), delta_s (rad), n (rpm)], clipped to +-delta_max, +-n_max.
    params : AUVParams

    Returns
    -------
    (..., 6) nu_dot (m/s^2, rad/s^2); the leading axes broadcast.
    """
    eta, nu = _check_last(eta, 6, "eta"), _check_last(nu, 6, "nu")
    controls = _check_last(controls, 3, "controls")
    shape = np.broadcast_shapes(eta.shape[:-1], nu.shape[:-1], controls.shape[:-1])
    e, v, c = (np.moveaxis(np.broadcast_to(x, shape + x.shape[-1:]), -1, 0)
               for x in (eta, nu, controls))
    acc = _nu_dot_core(_trig(e), v, _controls_core(c, params), params)
    return np.stack(np.broadcast_arrays(*acc), axis=-1)


def coriolis(nu_r, params: AUVParams = DEFAULT_PARAMS) -> np.ndarray:
    """C(nu_r) nu_r (..., 6) for nu_r (..., 6), with the Munk entries of C_A removed."""
    nu_r = _check_last(nu_r, 6, "nu_r")
    return np.stack(_coriolis_core(np.moveaxis(nu_r, -1, 0), params.derived), axis=-1)


def _step_core(X, cc, h, p):
    """One semi-implicit Euler step on component-first X (12, ...): nu first, then eta with it."""
    trig = _trig(X)
    acc = _nu_dot_core(trig, X[6:], cc, p)
    out = np.empty_like(X)
    for i in range(6):
        out[6 + i] = X[6 + i] + h * acc[i]
    ed = _eta_dot_core(trig, out[6:])
    for i in range(6):
        out[i] = X[i] + h * ed[i]
    return out


def step(state, controls, h: float = MAX_STEP_S, params: AUVParams = DEFAULT_PARAMS) -> np.ndarray:
    """Advance states by h seconds with the controls held (zero-order hold, no actuator lag).

    Semi-implicit Euler (as in Fossen's simulators): nu_{k+1} = nu_k + h nu_dot(eta_k, nu_k, u),
    then eta_{k+1} = eta_k + h J(eta_k) nu_{k+1}.

    Parameters
    ----------
    state : (..., 12) [eta, nu]; controls : (..., 3); the leading axes broadcast.
    h : float, step in (0, 0.1] s (the reference saw coarser steps diverge).

    Returns
    -------
    (..., 12) the new states.
    """
    h = _check_h(h)
    state, controls = _check_last(state, 12, "state"), _check_last(controls, 3, "controls")
    shape = np.broadcast_shapes(state.shape[:-1], controls.shape[:-1])
    X = np.moveaxis(np.broadcast_to(state, shape + (12,)), -1, 0)
    c = np.moveaxis(np.broadcast_to(controls, shape + (3,)), -1, 0)
    return np.moveaxis(_step_core(X, _controls_core(c, params), h, params), 0, -1)


def rollout(state, controls_seq, dt: float = 0.5, substeps: int = 5,
            params: AUVParams = DEFAULT_PARAMS) -> np.ndarray:
    """Roll K states through T held controls: the MPPI model (paper Sec. VI).

    Parameters
    ----------
    state : (K, 12) or (12,) initial states (a single state is shared by all K).
    controls_seq : (K, T, 3) controls [delta_r rad, delta_s rad, n rpm], each held for dt s and
        clipped to the saturation limits.
    dt : float, control period (s), integrated as ``substeps`` steps of dt / substeps <= 0.1 s.
    substeps : int >= 1.

    Returns
    -------
    (K, T + 1, 12) states at t = 0, dt, ..., T dt.
    """
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    h = _check_h(dt / substeps)
    U = np.asarray(controls_seq, dtype=np.float64)
    if U.ndim != 3 or U.shape[-1] != 3 or U.shape[0] < 1:
        raise ValueError(f"controls_seq must have shape (K, T, 3), got {U.shape}")
    if not np.all(np.isfinite(U)):
        raise ValueError("controls_seq contains NaN or inf")
    K, T = U.shape[:2]
    x0 = _check_last(state, 12, "state")
    if x0.shape not in ((12,), (K, 12)):
        raise ValueError(f"state must have shape (12,) or ({K}, 12) to match controls_seq, "
                         f"got {x0.shape}")
    X = np.ascontiguousarray(np.broadcast_to(x0, (K, 12)).T)        # (12, K)
    Uc = np.ascontiguousarray(U.transpose(1, 2, 0))                 # (T, 3, K)
    out = np.empty((T + 1, 12, K))
    out[0] = X
    for t in range(T):
        cc = _controls_core(Uc[t], params)                          # held over the substeps
        for _ in range(substeps):
            X = _step_core(X, cc, h, params)
        out[t + 1] = X
    return np.ascontiguousarray(out.transpose(2, 0, 1))             # (K, T + 1, 12)
