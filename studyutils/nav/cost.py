"""The cost MPPI minimises: the terrain map's layers and the vehicle's limits (paper Sec. VI-A).

The paper reads the map's depth, slope and flatness layers as costs, with "pitch angle limits,
collision avoidance and velocity bounds" as constraints, and gives no weights;
:class:`CostWeights` holds ours (docs/navigation.md, "Cost weights") and :class:`TerrainCost`
scores the K sampled trajectories of one MPPI cycle (:mod:`studyutils.nav.mppi`) from one map
look-up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CostWeights:
    """Running and terminal cost of a sampled AUV trajectory (per 0.5 s step, summed over T).

    alt = depth(x, y) - z is the altitude above the map's seabed (m, NED), reduced by
    ``depth_sigma_k`` standard deviations of the map's variance and by ``depth_margin_m``
    (0, 0: the mean surface; the margin is k sigma of a map's calibrated common std,
    :mod:`studyutils.nav.missions`).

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
    depth_margin_m: float = 0.0       # and from depth - this (k sigma of a calibrated common std)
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


def _relu(a):
    return np.maximum(a, 0.0)


def _sumsq(a):
    """(T, K) -> (K,) sum over time of a^2 (a is a temporary: squared in place)."""
    return np.square(a, out=a).sum(axis=0)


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
        if w.depth_margin_m:
            depth = depth - w.depth_margin_m                          # calibrated common bound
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
