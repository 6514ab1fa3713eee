"""The autopilot and the navigation error: what flies the vehicle model along a survey line.

* :class:`Autopilot`: horizontal LOS guidance (Fossen 2011, sec. 10.3), heading, depth/altitude
  (vertical LOS) and speed loops, giving commands [delta_r rad, delta_s rad, n rpm] for the
  truth simulator :class:`studyutils.sim.auv.TorpedoAUV` (paper Sec. VII-A: survey lines at a
  constant altitude). Conventions as in :mod:`studyutils.sim.vehicle`.
* :class:`INSNoise`: the navigation-error model added to the odometry of a flown survey (random
  walks on x, y, z, psi, white noise on roll and pitch); the truth is unaffected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from studyutils.sim.vehicle import DEFAULT_PARAMS, RPM_TO_SPEED, AUVParams


# ----------------------------------------------------------------------------------------------
# Autopilot: LOS guidance + heading, depth/altitude and speed loops
# ----------------------------------------------------------------------------------------------
def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class AutopilotGains:
    """Gains of :class:`Autopilot` (tuned on this model at 1.67 m/s; see tests/test_auv.py)."""

    los_lookahead_m: float = 10.0     # horizontal LOS look-ahead Delta (~6 hull lengths)
    acceptance_m: float = 20.0        # switch lines this far before the end (~ turn radius)
    heading_kp: float = 1.0           # rudder rad per rad of heading error
    heading_kd: float = 1.0           # rudder rad per rad/s of yaw rate
    heading_ki: float = 0.05          # rudder rad per rad*s (clamped to +-heading_i_max)
    heading_i_max: float = 0.05
    vertical_lookahead_m: float = 10.0  # vertical LOS: aim at the depth profile this far ahead
    depth_ki: float = 0.002           # pitch rad per m*s of depth error (clamped to +-0.1 rad)
    pitch_max_rad: float = math.radians(20.0)
    pitch_kp: float = 2.0             # stern plane rad per rad of pitch error
    pitch_kd: float = 1.5             # stern plane rad per rad/s of pitch rate
    speed_kp: float = 300.0           # rpm per m/s of speed error, on top of the feed-forward
    speed_ki: float = 30.0            # rpm per m (clamped to +-200 rpm)


class Autopilot:
    """Follow straight lines between waypoints at a speed and an altitude (or depth).

    * Guidance, horizontal LOS (Fossen 2011, sec. 10.3): psi_d = alpha_k - atan(e / Delta),
      e the cross-track error to segment k, alpha_k its course.
    * Heading: delta_r = kp wrap(psi_d - psi) - kd r + ki int(e_psi).
    * Depth: vertical LOS on the reference profile z_d(s) along track:
      theta_d = -atan((z_d(s + Delta_z) - z) / Delta_z) + ki int(z - z_d), clipped to +-20 deg.
      In altitude mode z_d = depth_fn(x, y) - altitude, read at the look-ahead point (averaged over
      0.5..1.5 Delta_z ahead on the line), so the vehicle climbs before the seabed rises.
      Pitch: delta_s = kp (theta - theta_d) + kd q (positive delta_s pitches the nose down).
    * Speed: n = u_d / 1.675e-3 (the model's steady rpm-speed line) + PI on u_d - u.
    """

    def __init__(self, waypoints_xy, speed_mps: float = 1.67, *, altitude_m: float | None = None,
                 depth_fn: Callable | None = None, depth_m: float | None = None,
                 gains: AutopilotGains = AutopilotGains(), params: AUVParams = DEFAULT_PARAMS):
        wp = np.asarray(waypoints_xy, dtype=np.float64)
        if wp.ndim != 2 or wp.shape[1] != 2 or wp.shape[0] < 2:
            raise ValueError(f"waypoints_xy must have shape (W >= 2, 2), got {wp.shape}")
        if not np.all(np.isfinite(wp)):
            raise ValueError("waypoints_xy contains NaN or inf")
        seg = np.diff(wp, axis=0)
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        if np.any(self.seg_len < 1e-6):
            raise ValueError("consecutive waypoints must differ")
        if not 0 < speed_mps <= RPM_TO_SPEED * params.n_max_rpm:
            raise ValueError(f"speed_mps must be in (0, {RPM_TO_SPEED * params.n_max_rpm:.2f}], "
                             f"got {speed_mps!r}")
        altitude_mode = altitude_m is not None or depth_fn is not None
        if altitude_mode == (depth_m is not None):
            raise ValueError("give either altitude_m with depth_fn (altitude keeping) or depth_m")
        if altitude_mode and (altitude_m is None or depth_fn is None or altitude_m <= 0):
            raise ValueError("altitude keeping needs a positive altitude_m and a depth_fn(x, y)")
        self.wp, self.unit = wp, seg / self.seg_len[:, None]
        self.course = np.arctan2(seg[:, 1], seg[:, 0])
        self.speed, self.altitude = float(speed_mps), altitude_m
        self.depth_fn, self.depth_m = depth_fn, depth_m
        self.gains, self.params = gains, params
        self.reset()

    def reset(self):
        self.segment, self.done = 0, False
        self.cross_track_m, self.z_ref = 0.0, float("nan")
        self._i_psi = self._i_z = self._i_u = 0.0
        self._t_last = None

    def reference_depth(self, x: float, y: float) -> float:
        """z_d at the horizontal point (x, y): depth_fn(x, y) - altitude, or the fixed depth."""
        if self.depth_m is not None:
            return float(self.depth_m)
        x, y = np.atleast_1d(x), np.atleast_1d(y)
        zb = np.asarray(self.depth_fn(x, y), dtype=np.float64)
        if zb.size == 0 or not np.all(np.isfinite(zb)):
            raise ValueError("depth_fn returned no finite seabed depth near "
                             f"x={x[0]:.1f}, y={y[0]:.1f} (outside the terrain?)")
        return float(np.mean(zb)) - self.altitude

    def __call__(self, t: float, state, actuators=None) -> np.ndarray:
        return self.command(t, state, actuators)

    def command(self, t: float, state, actuators=None) -> np.ndarray:
        """Commands (3,) [delta_r rad, delta_s rad, n rpm] for the state (12,) at time t (s)."""
        g, p = self.gains, self.params
        x, y, z, _, theta, psi, u, _, _, _, q, r = np.asarray(state, dtype=np.float64)
        dt = 0.0 if self._t_last is None else max(t - self._t_last, 0.0)
        self._t_last = t
        # --- guidance: segment switching and LOS heading
        k = self.segment
        rel = np.array([x, y]) - self.wp[k]
        s = rel @ self.unit[k]
        while k < len(self.seg_len) - 1 and s >= self.seg_len[k] - g.acceptance_m:
            k += 1
            rel = np.array([x, y]) - self.wp[k]
            s = rel @ self.unit[k]
        self.segment = k
        if k == len(self.seg_len) - 1 and s >= self.seg_len[k]:
            self.done = True
        e = -rel[0] * self.unit[k, 1] + rel[1] * self.unit[k, 0]      # > 0: right of the line
        self.cross_track_m = float(e)
        psi_d = self.course[k] - math.atan2(e, g.los_lookahead_m)
        e_psi = float(_wrap(psi_d - psi))
        i_max = g.heading_i_max
        self._i_psi = float(np.clip(self._i_psi + g.heading_ki * e_psi * dt, -i_max, i_max))
        delta_r = g.heading_kp * e_psi - g.heading_kd * r + self._i_psi
        # --- depth / altitude: vertical LOS on the reference profile ahead
        dz = g.vertical_lookahead_m
        if self.depth_m is None:
            ahead = s + dz * np.linspace(0.5, 1.5, 5)
            normal = np.array([-self.unit[k, 1], self.unit[k, 0]])   # to the right of the line
            pts = self.wp[k] + ahead[:, None] * self.unit[k] + e * normal
            z_ahead = self.reference_depth(pts[:, 0], pts[:, 1])
            self.z_ref = self.reference_depth(x, y)
        else:
            z_ahead = self.z_ref = float(self.depth_m)
        self._i_z = float(np.clip(self._i_z + g.depth_ki * (z - self.z_ref) * dt, -0.1, 0.1))
        theta_d = -math.atan2(z_ahead - z, dz) + self._i_z
        theta_d = float(np.clip(theta_d, -g.pitch_max_rad, g.pitch_max_rad))
        delta_s = g.pitch_kp * (theta - theta_d) + g.pitch_kd * q
        # --- speed: feed-forward on the rpm-speed line + PI
        e_u = self.speed - u
        self._i_u = float(np.clip(self._i_u + g.speed_ki * e_u * dt, -200.0, 200.0))
        n = self.speed / RPM_TO_SPEED + g.speed_kp * e_u + self._i_u
        lim = p.delta_max_rad
        return np.array([np.clip(delta_r, -lim, lim), np.clip(delta_s, -lim, lim),
                         np.clip(n, 0.0, p.n_max_rpm)])


# ----------------------------------------------------------------------------------------------
# Navigation error (INS drift)
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class INSNoise:
    """Navigation error added to the odometry of :func:`studyutils.sim.auv.fly_survey`.

    The truth is unaffected. Random walks (std grows as sqrt(t)) on x, y, z, psi, white noise on
    phi, theta. Order-of-magnitude values for a DVL-aided INS on a small AUV, not from the paper
    (its simulated odometry is the noise-free model state): xy 0.033 m/sqrt(s) gives 0.33 m after
    100 s, i.e. 0.2 % of the 167 m flown at 1.67 m/s, inside the 0.1-1 % of distance travelled
    quoted for DVL-aided INS; z is pressure-aided (cm-level); psi 4.4e-5 rad/sqrt(s) is a
    0.15 deg/sqrt(h) angle random walk (tactical-grade gyro); roll/pitch 0.05 deg (1 sigma).
    """

    xy_rw_m_per_sqrt_s: float = 0.033
    z_rw_m_per_sqrt_s: float = 0.005
    psi_rw_rad_per_sqrt_s: float = 4.4e-5
    roll_pitch_std_rad: float = math.radians(0.05)


def _add_ins_noise(t, states, noise: INSNoise, rng: np.random.Generator) -> np.ndarray:
    dt = np.diff(t, prepend=t[0])                                   # (T,), first 0: no error at t0
    sig = np.array([noise.xy_rw_m_per_sqrt_s, noise.xy_rw_m_per_sqrt_s, noise.z_rw_m_per_sqrt_s,
                    noise.psi_rw_rad_per_sqrt_s])
    walk = np.cumsum(rng.standard_normal((len(t), 4)) * sig * np.sqrt(dt)[:, None], axis=0)
    odo = states.copy()
    odo[:, [0, 1, 2, 5]] += walk
    odo[:, 3:5] += noise.roll_pitch_std_rad * rng.standard_normal((len(t), 2))
    return odo
