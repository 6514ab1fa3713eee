"""The AUV that flies the surveys: the truth simulator and survey flight (paper Sec. VI-B, VII-A).

The vehicle model (eqs. 7-10, REMUS 100 parameters, :func:`step`, :func:`rollout`) lives in
:mod:`studyutils.sim.vehicle`, the autopilot and the INS error model in
:mod:`studyutils.sim.autopilot`; this module puts them together:

* :class:`TorpedoAUV`, the "truth" vehicle: the model plus first-order actuator lags and
  saturation, sampled as a :class:`Trajectory`;
* :func:`fly_survey`, the truth vehicle flown by the :class:`Autopilot` (LOS guidance, heading,
  depth/altitude and speed loops) along straight lines at an altitude, with optional INS drift.

The names of the two other modules are re-exported, so ``from studyutils.sim import auv`` gives
the whole vehicle (``auv.step``, ``auv.rollout``, ``auv.AUVParams``, ``auv.Autopilot``, ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from studyutils.sim.autopilot import Autopilot, AutopilotGains, INSNoise, _add_ins_noise
from studyutils.sim.vehicle import (DEFAULT_PARAMS, MAX_STEP_S, RPM_TO_SPEED, AUVParams, J1, J2,
                                    _check_h, _check_last, coriolis, nu_dot, pose_matrix, rollout,
                                    step)

__all__ = ["AUVParams", "Autopilot", "AutopilotGains", "DEFAULT_PARAMS", "INSNoise", "J1", "J2",
           "MAX_STEP_S", "RPM_TO_SPEED", "TorpedoAUV", "Trajectory", "coriolis", "fly_survey",
           "nu_dot", "pose_matrix", "rollout", "step"]


# ----------------------------------------------------------------------------------------------
# Truth simulator: actuator lags and saturation
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Trajectory:
    """A flown trajectory sampled at fixed times.

    t : (T,) s.  states : (T, 12) true states.  odometry : (T, 12) the navigation estimate (equal
    to ``states`` unless INS noise was added).  controls : (T, 3) actuator positions
    [delta_r rad, delta_s rad, n rpm] at those times.
    """

    t: np.ndarray
    states: np.ndarray
    odometry: np.ndarray
    controls: np.ndarray

    def poses(self, source: str = "odometry") -> np.ndarray:
        """(T, 4, 4) body-to-world poses of ``odometry`` (default) or the true ``states``."""
        if source not in ("odometry", "states"):
            raise ValueError(f"source must be 'odometry' or 'states', got {source!r}")
        return pose_matrix(getattr(self, source))


class TorpedoAUV:
    """The truth vehicle: eq. 7-10 plus first-order actuators with saturation.

    delta_dot = (delta_c - delta) / T_delta (T_delta = 0.1 s), n_dot = (n_c - n) / T_n (T_n = 1 s);
    commands and actuator positions are clipped to |delta| <= 15 deg, |n| <= 1525 rpm. The lags are
    integrated exactly over a step (zero-order-hold discretisation), so any h <= 0.1 s is stable.
    """

    def __init__(self, params: AUVParams = DEFAULT_PARAMS):
        self.params = params

    def saturate(self, u) -> np.ndarray:
        p = self.params
        lim = np.array([p.delta_max_rad, p.delta_max_rad, p.n_max_rpm])
        return np.clip(np.asarray(u, dtype=np.float64), -lim, lim)

    def step(self, state, actuators, commands, h: float):
        """One step of h s: the dynamics see the current actuators, which then move toward the
        commands. Returns (state (12,), actuators (3,))."""
        p = self.params
        act = self.saturate(actuators)
        new_state = step(state, act, h, p)
        lag = np.array([p.T_delta_s, p.T_delta_s, p.T_n_s])
        act = act + (1.0 - np.exp(-h / lag)) * (self.saturate(commands) - act)
        return new_state, act

    def simulate(self, state0, command_fn: Callable, duration_s: float, h: float = MAX_STEP_S,
                 actuators0=None, sample_dt: float | None = None,
                 stop_fn: Callable | None = None) -> Trajectory:
        """Fly ``duration_s`` seconds with ``command_fn(t, state, actuators) -> (3,)`` commands.

        Parameters
        ----------
        state0 : (12,) initial state; actuators0 : (3,) initial actuators (default rest: zeros).
        duration_s : float > 0; h : step (s) in (0, 0.1]; sample_dt : sampling period of the
            returned trajectory (a multiple of h; default h). stop_fn(t, state) -> bool ends early.
        """
        h = _check_h(h)
        if not np.isfinite(duration_s) or duration_s <= 0:
            raise ValueError(f"duration_s must be positive, got {duration_s!r}")
        sample_dt = h if sample_dt is None else float(sample_dt)
        every = sample_dt / h
        if sample_dt <= 0 or abs(every - round(every)) > 1e-6:
            raise ValueError(f"sample_dt ({sample_dt}) must be a positive multiple of h ({h})")
        every = int(round(every))
        x = _check_last(state0, 12, "state0")
        if x.shape != (12,):
            raise ValueError(f"state0 must have shape (12,), got {x.shape}")
        act0 = np.zeros(3) if actuators0 is None else _check_last(actuators0, 3, "actuators0")
        act = self.saturate(act0)
        n_steps = int(math.floor(duration_s / h + 1e-9))
        ts, xs, us = [0.0], [x], [act]
        for k in range(1, n_steps + 1):
            cmd = np.asarray(command_fn((k - 1) * h, x, act), dtype=np.float64)
            if cmd.shape != (3,) or not np.all(np.isfinite(cmd)):
                raise ValueError(f"command_fn must return 3 finite numbers, got {cmd!r}")
            x, act = self.step(x, act, cmd, h)
            if not np.all(np.isfinite(x)):
                raise FloatingPointError(f"the simulation diverged at t = {k * h:.1f} s")
            if k % every == 0:
                ts.append(k * h)
                xs.append(x)
                us.append(act)
            if stop_fn is not None and stop_fn(k * h, x):
                break
        states = np.array(xs)
        return Trajectory(t=np.array(ts), states=states, odometry=states.copy(),
                          controls=np.array(us))


# ----------------------------------------------------------------------------------------------
# Survey flight with optional INS drift
# ----------------------------------------------------------------------------------------------
def fly_survey(waypoints_xy, altitude_m: float, depth_fn: Callable, speed_mps: float = 1.67,
               h: float = MAX_STEP_S, sample_dt: float = 1.0, start_state=None,
               ins_noise: INSNoise | bool | None = None,
               rng: np.random.Generator | int | None = None,
               gains: AutopilotGains = AutopilotGains(), params: AUVParams = DEFAULT_PARAMS,
               max_duration_s: float | None = None) -> Trajectory:
    """Fly straight survey lines between waypoints at a constant altitude (paper Sec. VII-A).

    Parameters
    ----------
    waypoints_xy : (W, 2) north, east (m), W >= 2.
    altitude_m : float, height above the seabed to keep (m).
    depth_fn : callable(x (N,), y (N,)) -> (N,) seabed depth (m, positive down, NED z). The
        autopilot reads it under the vehicle and 0.5-1.5 x 10 m ahead on the line (a perfect
        altimeter plus a forward look at the seabed).
    speed_mps : float, surge speed to hold (1.67 m/s is about 1000 rpm).
    h : integration step (s), <= 0.1.  sample_dt : sampling period of the output (1 Hz sonar).
    start_state : (12,) or None: default on the first waypoint, on course, at altitude, at speed.
    ins_noise : INSNoise, True (= INSNoise()) or None (odometry = truth).
    rng : numpy Generator or int seed; required with ins_noise.
    max_duration_s : stop after this long (default 1.5 x path length / speed + 60 s).

    Returns
    -------
    Trajectory, sampled every sample_dt until the end of the last line is passed.
    """
    pilot = Autopilot(waypoints_xy, speed_mps, altitude_m=altitude_m, depth_fn=depth_fn,
                      gains=gains, params=params)
    if ins_noise is True:
        ins_noise = INSNoise()
    if ins_noise is not None and not isinstance(ins_noise, INSNoise):
        raise ValueError(f"ins_noise must be an INSNoise, True or None, got {ins_noise!r}")
    if ins_noise is not None:
        if rng is None:
            raise ValueError("ins_noise needs an rng (numpy Generator or int seed); "
                             "there is no global random state")
        rng = np.random.default_rng(rng) if not isinstance(rng, np.random.Generator) else rng
    wp = pilot.wp
    if start_state is None:
        x0 = np.zeros(12)
        x0[:2] = wp[0]
        x0[2] = pilot.reference_depth(wp[0, 0], wp[0, 1])
        x0[5] = pilot.course[0]
        x0[6] = speed_mps
    else:
        x0 = _check_last(start_state, 12, "start_state")
        if x0.shape != (12,):
            raise ValueError(f"start_state must have shape (12,), got {x0.shape}")
    duration = max_duration_s
    if duration is None:
        duration = 1.5 * pilot.seg_len.sum() / speed_mps + 60.0
    act0 = np.array([0.0, 0.0, min(speed_mps / RPM_TO_SPEED, params.n_max_rpm)])
    traj = TorpedoAUV(params).simulate(x0, pilot, duration, h, actuators0=act0, sample_dt=sample_dt,
                                       stop_fn=lambda t, x: pilot.done)
    if ins_noise is None:
        return traj
    odometry = _add_ins_noise(traj.t, traj.states, ins_noise, rng)
    return Trajectory(t=traj.t, states=traj.states, odometry=odometry, controls=traj.controls)
