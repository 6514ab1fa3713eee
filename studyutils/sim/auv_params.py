"""REMUS 100 parameters of the vehicle model, and the matrices derived from them once.

:class:`AUVParams` holds the values of Fossen's REMUS 100 model (SI units; the paper gives no
numbers, Sec. VI-B); its ``derived`` property computes mass, inertia, the rigid-body and
added-mass matrices (Lamb's k-factors of a prolate spheroid), M^-1, linear damping and the
hull, cross-flow and propeller constants once per parameter object. The equations of motion
that use them are :mod:`studyutils.sim.vehicle`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class AUVParams:
    """REMUS 100 parameters (Fossen's REMUS 100 model), SI units."""

    rho: float = 1026.0            # sea water density (kg/m^3)
    g: float = 9.81                # gravity (m/s^2)
    length_m: float = 1.6          # hull length L
    diameter_m: float = 0.19       # hull diameter D
    z_g_m: float = 0.02            # centre of gravity below the centre of origin (CO = CB)
    # added mass: roll fraction of I_x (Lamb's factors give the rest)
    roll_added_inertia_frac: float = 0.3
    # linear damping: time constants (s) and damping ratios
    T_surge_s: float = 20.0        # T1
    T_sway_s: float = 20.0         # T2 (also used for heave)
    T_yaw_s: float = 1.0           # T6
    zeta_roll: float = 0.3         # zeta4
    zeta_pitch: float = 0.8        # zeta5
    damping_fade: float = 3.0      # D11, D22 multiplied by exp(-damping_fade * U_r)
    # hull lift/drag and cross-flow drag
    oswald_e: float = 0.7          # span efficiency of the hull "wing"
    cd_2d: float = 1.198           # Hoerner cross-flow drag coefficient, B / 2T = 0.5
    crossflow_strips: int = 20     # strips; sums run over strips + 1 stations
    # propeller (Wageningen B-series fit, 3 blades, BAR 0.718)
    D_prop_m: float = 0.14
    t_prop: float = 0.1            # thrust deduction
    wake_frac: float = 0.944       # V_a = wake_frac * U
    K_T0: float = 0.4566
    K_Tmax: float = 0.1798
    K_Q0: float = 0.0700
    K_Qmax: float = 0.0312
    J_max: float = 0.6632
    prop_torque_scale: float = 0.1  # "K_p / 10 to match experiments"
    # control surfaces (two fins per pair)
    A_r_m2: float = 2 * 0.00665
    A_s_m2: float = 2 * 0.00665
    CL_delta_r: float = 0.5
    CL_delta_s: float = 0.7
    x_r_m: float = -0.8
    x_s_m: float = -0.8
    # actuators (truth simulator) and saturation (both models)
    delta_max_rad: float = math.radians(15.0)
    n_max_rpm: float = 1525.0
    T_delta_s: float = 0.1
    T_n_s: float = 1.0
    # ocean current in NED (m/s), constant and irrotational
    current_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        for name in ("rho", "g", "length_m", "diameter_m", "T_surge_s", "T_sway_s", "T_yaw_s",
                     "D_prop_m", "J_max", "delta_max_rad", "n_max_rpm", "T_delta_s", "T_n_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"AUVParams.{name} must be positive, got {getattr(self, name)!r}")
        if self.z_g_m <= 0:
            raise ValueError("AUVParams.z_g_m must be positive (a vehicle with z_g <= 0 has no "
                             "roll/pitch restoring and its damping ratios are undefined)")
        if len(self.current_ned_mps) != 3 or not np.all(np.isfinite(self.current_ned_mps)):
            raise ValueError(f"current_ned_mps must be 3 finite numbers, "
                             f"got {self.current_ned_mps!r}")

    @cached_property
    def derived(self) -> "_Derived":
        """Mass, inertia, M_RB, M_A, M, M^-1, linear damping: computed once per params object."""
        return _derive(self)


@dataclass(frozen=True)
class _Derived:
    m: float
    W: float                        # weight = buoyancy (neutrally buoyant)
    inertia: np.ndarray             # (3,) I_x, I_y, I_z about the CG
    lamb_k: tuple[float, float, float]  # k1, k2, k'
    M_RB: np.ndarray                # (6, 6) rigid-body inertia at the CO
    M_A: np.ndarray                 # (6, 6) added mass (diagonal)
    M: np.ndarray                   # (6, 6)
    M_inv: np.ndarray               # (6, 6)
    D_lin: np.ndarray               # (6,) diagonal linear damping, before the exp(-3 U) fade
    S_hull: float
    CD0: float
    AR: float
    CL_alpha: float
    k_induced: float                # 1 / (pi e AR): induced-drag factor, CD = CD0 + k CL^2
    q_hull: float                   # 0.5 rho S_hull
    cf_x: np.ndarray                # (S + 1, 1) cross-flow stations
    cf_k: float                     # 0.5 rho D Cd_2D dx
    cf_w: np.ndarray                # (2, S + 1) rows -cf_k and -cf_k x_i: the two strip sums
    kT1: float                      # rho D^3 (K_Tmax - K_T0) / J_max * wake: thrust per (U |n|)
    kQ1: float                      # rho D^4 (K_Qmax - K_Q0) / J_max * wake: torque per (U |n|)
    M_nz: tuple                     # nonzeros of M per row: ((j, M_ij), ...)
    M_inv_nz: tuple                 # nonzeros of M^-1 per row
    current: np.ndarray             # (3,)
    has_current: bool


def _lamb_k_factors(a: float, b: float) -> tuple[float, float, float]:
    """Lamb's k-factors of a prolate spheroid with semi-axes a > b (Fossen 2011, sec. 8.4.2)."""
    e = math.sqrt(1.0 - (b / a) ** 2)
    log_term = math.log((1.0 + e) / (1.0 - e))
    alpha0 = 2.0 * (1.0 - e**2) / e**3 * (0.5 * log_term - e)
    beta0 = 1.0 / e**2 - (1.0 - e**2) / (2.0 * e**3) * log_term
    k1 = alpha0 / (2.0 - alpha0)
    k2 = beta0 / (2.0 - beta0)
    kp = e**4 * (beta0 - alpha0) / ((2.0 - e**2) * (2.0 * e**2 - (2.0 - e**2) * (beta0 - alpha0)))
    return k1, k2, kp


def _nonzeros(A: np.ndarray) -> tuple:
    tol = 1e-12 * np.abs(A).max()
    return tuple(tuple((j, float(A[i, j])) for j in range(A.shape[1]) if abs(A[i, j]) > tol)
                 for i in range(A.shape[0]))


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _derive(p: AUVParams) -> _Derived:
    a, b = p.length_m / 2.0, p.diameter_m / 2.0
    m = 4.0 / 3.0 * math.pi * p.rho * a * b**2                        # spheroid mass
    Ix, Iy = 0.4 * m * b**2, 0.2 * m * (a**2 + b**2)                  # spheroid inertia at CG
    I_g = np.diag([Ix, Iy, Iy])
    r_g = np.array([0.0, 0.0, p.z_g_m])
    S = _skew(r_g)
    # M_RB at the CO = H^T(r_g) diag(m I, I_g) H(r_g)  (Fossen 2011, eq. 3.44)
    M_RB = np.block([[m * np.eye(3), -m * S], [m * S, I_g - m * S @ S]])
    k1, k2, kp = _lamb_k_factors(a, b)
    M_A = np.diag([m * k1, m * k2, m * k2, p.roll_added_inertia_frac * Ix, kp * Iy, kp * Iy])
    M = M_RB + M_A
    W = m * p.g
    w4 = math.sqrt(W * p.z_g_m / M[3, 3])                              # roll natural frequency
    w5 = math.sqrt(W * p.z_g_m / M[4, 4])                              # pitch natural frequency
    D_lin = np.array([M[0, 0] / p.T_surge_s, M[1, 1] / p.T_sway_s, M[2, 2] / p.T_sway_s,
                      2 * p.zeta_roll * w4 * M[3, 3], 2 * p.zeta_pitch * w5 * M[4, 4],
                      M[5, 5] / p.T_yaw_s])
    S_hull = 0.7 * p.length_m * p.diameter_m                          # hull "wing" area
    CD0 = 0.42 * math.pi * b**2 / S_hull
    AR = p.diameter_m**2 / S_hull
    CL_alpha = math.pi * AR / (1.0 + math.sqrt(1.0 + (AR / 2.0) ** 2))
    dx = p.length_m / p.crossflow_strips
    cf_x = (-p.length_m / 2 + dx * np.arange(p.crossflow_strips + 1))[:, None]
    current = np.asarray(p.current_ned_mps, dtype=np.float64)
    M_inv = np.linalg.inv(M)
    cf_k = 0.5 * p.rho * p.diameter_m * p.cd_2d * dx
    cf_w = -cf_k * np.stack([np.ones(len(cf_x)), cf_x[:, 0]])
    cf_w.setflags(write=False)
    arrays = [I_g.diagonal().copy(), M_RB, M_A, M, M_inv, D_lin, cf_x, current]
    for arr in arrays:
        arr.setflags(write=False)
    Dp = p.D_prop_m
    return _Derived(
        m=m, W=W, inertia=arrays[0], lamb_k=(k1, k2, kp), M_RB=M_RB, M_A=M_A, M=M, M_inv=M_inv,
        D_lin=D_lin, S_hull=S_hull, CD0=CD0, AR=AR, CL_alpha=CL_alpha,
        k_induced=1.0 / (math.pi * p.oswald_e * AR), q_hull=0.5 * p.rho * S_hull,
        cf_x=cf_x, cf_k=cf_k, cf_w=cf_w,
        kT1=p.rho * Dp**3 * (p.K_Tmax - p.K_T0) / p.J_max * p.wake_frac,
        kQ1=p.rho * Dp**4 * (p.K_Qmax - p.K_Q0) / p.J_max * p.wake_frac,
        M_nz=_nonzeros(M), M_inv_nz=_nonzeros(M_inv),
        current=current, has_current=bool(np.any(current != 0.0)))


DEFAULT_PARAMS = AUVParams()


__all__ = ["AUVParams", "DEFAULT_PARAMS"]
