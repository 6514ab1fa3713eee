"""Tests of studyutils.nav.path_metrics (Table III) against analytic paths and surfaces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from studyutils.nav import path_metrics as pm
from studyutils.sim.terrain import Surface


def _surface(fn, x_range=(-10.0, 110.0), y_range=(-30.0, 30.0), res=0.5) -> Surface:
    return Surface.sample(fn, x_range, y_range, res)


class ConstantMap:
    """A planning map with one seabed depth, valid inside a box only (the lookup protocol)."""

    def __init__(self, depth, x_max):
        self.depth, self.x_max = depth, x_max

    def lookup(self, x, y):
        x = np.asarray(x, dtype=float)
        n = x.shape
        return {"depth": np.full(n, self.depth), "slope": np.zeros(n), "flatness": np.zeros(n),
                "variance": np.zeros(n), "valid": x <= self.x_max}


def test_straight_line_has_zero_smoothness_and_exact_length():
    t = np.arange(0.0, 60.0, 0.5)                                   # 120 samples
    v = np.array([1.5, -0.8, 0.2])
    p = np.array([10.0, 5.0, 20.0]) + t[:, None] * v
    m = pm.path_metrics(t, p)
    assert m["length_m"] == pytest.approx(np.linalg.norm(v) * t[-1], rel=1e-12)
    assert m["smoothness"] == pytest.approx(0.0, abs=1e-18)
    assert m["smoothness_geometric_m2"] == pytest.approx(0.0, abs=1e-20)
    assert m["depth_variation_m"] == pytest.approx(0.2 * t[-1], rel=1e-12)
    assert m["n_points"] == 120 and m["dt_median_s"] == pytest.approx(0.5)


def test_circle_smoothness_matches_closed_form():
    # uniform circle x = R cos(w t): the second difference has norm 2 R (1 - cos(w dt)) / dt^2
    R, w, dt = 20.0, 0.08, 0.5
    t = np.arange(200) * dt
    p = np.column_stack([R * np.cos(w * t), R * np.sin(w * t), np.full_like(t, 15.0)])
    a = 2 * R * (1 - math.cos(w * dt)) / dt**2
    assert a == pytest.approx(w**2 * R, rel=1e-3)                   # ~ v^2 / R
    assert pm.smoothness(t, p) == pytest.approx(198 * a**2, rel=1e-9)
    assert pm.smoothness_geometric(p) == pytest.approx(198 * (a * dt**2) ** 2, rel=1e-9)
    assert pm.path_length(p) == pytest.approx(199 * 2 * R * math.sin(w * dt / 2), rel=1e-12)


def test_accelerations_exact_for_quadratic_with_nonuniform_times():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.2, 0.8, 30))
    acc = np.array([0.3, -0.1, 0.05])
    p = 0.5 * t[:, None] ** 2 * acc + t[:, None] * np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(pm.accelerations(t, p), np.tile(acc, (28, 1)), atol=1e-9)
    assert pm.smoothness(t, p) == pytest.approx(28 * acc @ acc, rel=1e-6)


def test_depth_variation_of_zigzag():
    z = np.tile([10.0, 14.0], 10)                                   # 19 legs of 4 m
    p = np.column_stack([np.arange(20.0), np.zeros(20), z])
    assert pm.depth_variation(p) == pytest.approx(19 * 4.0)
    # a monotone path's variation is just its net depth change
    assert pm.depth_variation(np.column_stack([np.arange(5.0), np.zeros(5), [3, 4, 6, 9, 13.0]])) \
        == pytest.approx(10.0)


def test_constant_altitude_over_flat_seabed():
    surf = _surface(lambda gx, gy: np.full_like(gx, 30.0))
    rng = np.random.default_rng(1)
    t = np.arange(80) * 0.5
    p = np.column_stack([t * 1.7, rng.uniform(-5, 5, 80), np.full(80, 24.0)])
    m = pm.path_metrics(t, p, surface=surf, terrain_map=ConstantMap(30.0, x_max=1e9))
    assert m["true_clearance_min_m"] == pytest.approx(6.0, abs=1e-12)
    assert m["true_clearance_mean_m"] == pytest.approx(6.0, abs=1e-12)
    # nearest grid sample: between the altitude and sqrt(6^2 + half cell diagonal^2)
    bound = math.hypot(6.0, 0.5 / math.sqrt(2))
    assert 6.0 - 1e-12 <= m["true_distance_min_m"] <= m["true_distance_mean_m"] <= bound
    assert m["map_clearance_min_m"] == pytest.approx(6.0) and m["map_clearance_mean_m"] == \
        pytest.approx(6.0)
    assert m["n_invalid_map"] == 0 and m["n_outside_true"] == 0


def test_distance_to_sloped_plane_is_the_perpendicular_distance():
    s = 0.4                                                         # depth = 40 - s x
    surf = _surface(lambda gx, gy: 40.0 - s * gx, res=0.25)
    x = np.linspace(20.0, 80.0, 25)
    p = np.column_stack([x, np.full_like(x, 3.1), 40.0 - s * x - 8.0])   # 8 m above, vertically
    d = pm.surface_distance(p, surf)
    np.testing.assert_allclose(d, 8.0 * math.cos(math.atan(s)), atol=0.25 / math.sqrt(2))
    np.testing.assert_allclose(pm.vertical_clearance(p, surf), 8.0, atol=1e-9)


def test_map_clearance_excludes_and_counts_invalid_points():
    t = np.arange(40) * 0.5
    p = np.column_stack([np.arange(40.0), np.zeros(40), np.linspace(20.0, 25.0, 40)])
    m = pm.path_metrics(t, p, terrain_map=ConstantMap(30.0, x_max=29.5))   # x = 30..39 unknown
    assert m["n_invalid_map"] == 10
    z_ok = p[:30, 2]
    assert m["map_clearance_min_m"] == pytest.approx((30.0 - z_ok).min())
    assert m["map_clearance_mean_m"] == pytest.approx((30.0 - z_ok).mean())


def test_points_outside_the_true_surface_are_counted():
    surf = _surface(lambda gx, gy: np.full_like(gx, 30.0))
    p = np.column_stack([np.linspace(90.0, 130.0, 41), np.zeros(41), np.full(41, 25.0)])
    m = pm.path_metrics(np.arange(41.0), p, surface=surf)
    assert m["n_outside_true"] == 20                                # x = 111..130
    assert m["true_clearance_mean_m"] == pytest.approx(5.0)


class StepMap:
    """Depth 30.5 m for x < 25, 29.0 m beyond, std 0.2 m everywhere; unknown for x > 70."""

    def lookup(self, x, y):
        x = np.asarray(x, dtype=float)
        return {"depth": np.where(x < 25.0, 30.5, 29.0), "variance": np.full(x.shape, 0.04),
                "valid": x <= 70.0}


@pytest.mark.parametrize("k, below, outside", [
    (0.0, 0.25, 1.0),      # the mean: truth (30 m) shallower on x < 25, off it everywhere
    (2.0, 0.25, 1.0),      # bounds 30.1 / 28.6 m: still below on x < 25; |30 - 29| > 0.4 beyond
    (3.0, 0.0, 0.75),      # bounds 29.9 / 28.4 m: never below; |30 - 30.5| = 0.5 < 0.6 inside
])
def test_bound_violation_hand_case(k, below, outside):
    surf = _surface(lambda gx, gy: np.full_like(gx, 30.0))
    # segments of 10, 10, 20, 40, 20 m with midpoints x = 5, 15 | 30, 60 | 90 (unknown)
    p = np.column_stack([[0.0, 10.0, 20.0, 40.0, 80.0, 100.0], np.zeros(6), np.full(6, 24.0)])
    r = pm.bound_violation(p, StepMap(), surf, k)
    assert r["share_below_bound"] == pytest.approx(below)
    assert r["share_outside_interval"] == pytest.approx(outside)
    assert r["share_unknown"] == pytest.approx(0.2)
    assert r["true_clearance_min_m"] == pytest.approx(6.0)
    with pytest.raises(ValueError):
        pm.bound_violation(p, StepMap(), surf, -1.0)


@pytest.mark.parametrize("t, p", [
    (np.arange(3.0), np.zeros((3, 2))),                             # not 3-D
    (np.arange(3.0), np.array([[0, 0, 0], [1, 1, np.nan], [2, 2, 2.0]])),
    (np.array([0.0, 1.0, 1.0]), np.zeros((3, 3))),                  # not increasing
    (np.arange(4.0), np.zeros((3, 3))),                             # length mismatch
])
def test_bad_input_raises(t, p):
    with pytest.raises(ValueError):
        pm.path_metrics(t, p)
