"""Map statistics of Figs. 7-9 and Table III (studyutils.nav.mapstats): hand cases and brute force."""

import math

import numpy as np
import pytest

from studyutils.nav import mapstats
from studyutils.nav.ptm import PTMConfig


def _rot_z(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pose(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


# ------------------------------------------------------------------------------- to_world, stitch
def test_to_world_hand_case_and_homogeneous_reference():
    # hand case: heading 90 deg (sensor x forward points east), sensor at (10, 20, 5) NED
    T = _pose(_rot_z(np.pi / 2), [10.0, 20.0, 5.0])
    p = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 2.0]])
    np.testing.assert_allclose(mapstats.to_world(p, T), [[10.0, 21.0, 5.0], [9.0, 20.0, 7.0]], atol=1e-12)
    # reference: the 4 x 4 matrix on homogeneous coordinates, for an arbitrary rotation
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T = _pose(Q * np.sign(np.linalg.det(Q)), rng.normal(size=3) * 50)
    pts = rng.normal(size=(100, 3)) * 30
    ref = (T @ np.column_stack([pts, np.ones(100)]).T).T[:, :3]
    np.testing.assert_allclose(mapstats.to_world(pts, T), ref, atol=1e-9)


def test_stitch_keeps_frame_order_and_in_tile_is_half_open():
    frames = [np.zeros((2, 3)), np.ones((3, 3))]
    poses = [_pose(np.eye(3), [100.0, 0.0, 0.0]), _pose(np.eye(3), [0.0, 100.0, 0.0])]
    w = mapstats.stitch(frames, poses)
    assert w.shape == (5, 3)
    np.testing.assert_array_equal(w[:2], [[100.0, 0.0, 0.0]] * 2)
    np.testing.assert_array_equal(w[2:], [[1.0, 101.0, 1.0]] * 3)
    pts = np.array([[0.0, 0.0], [10.0, 5.0], [9.99, 9.99], [-0.01, 5.0], [5.0, 10.0]])
    np.testing.assert_array_equal(mapstats.in_tile(pts, (0.0, 10.0, 0.0, 10.0)), [True, False, True, False, False])
    with pytest.raises(ValueError, match="one pose per frame"):
        mapstats.stitch(frames, poses[:1])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        mapstats.to_world(np.zeros(3), np.eye(4))


# ------------------------------------------------------------------------------------ depth_stats
def test_depth_stats_hand_case():
    ref = {"depth": np.full((2, 2), 10.0), "valid": np.ones((2, 2), bool)}
    est = {"depth": np.array([[10.25, 11.0], [np.nan, 9.0]]), "valid": np.array([[True, True], [False, True]])}
    s = mapstats.depth_stats(est, ref, tile_cells=4, resolution_m=0.5)
    # signed errors +0.25, +1, -1 on the 3 shared cells; |e| = 0.25, 1, 1 (1 is not under 1 m)
    assert s["observed_share"] == 0.75
    assert s["mean_abs_m"] == pytest.approx(2.25 / 3) and s["bias_m"] == pytest.approx(0.25 / 3)
    assert s["median_abs_m"] == 1.0 and s["p95_abs_m"] == 1.0
    assert s["share_observed_under_0.5m"] == pytest.approx(1 / 3)
    assert s["share_observed_under_1m"] == pytest.approx(1 / 3)
    assert s["low_error_area_under_0.5m"] == 0.25 and s["low_error_area_under_1m_m2"] == 0.25
    assert list(s) == ["observed_share", "mean_abs_m", "bias_m", "median_abs_m", "p95_abs_m",
                       "share_observed_under_0.5m", "low_error_area_under_0.5m", "low_error_area_under_0.5m_m2",
                       "share_observed_under_1m", "low_error_area_under_1m", "low_error_area_under_1m_m2"]


def test_depth_stats_brute_force():
    rng = np.random.default_rng(1)
    est = {"depth": 20 + rng.normal(0, 0.7, (30, 30)), "valid": rng.random((30, 30)) < 0.7}
    ref = {"depth": 20 + rng.normal(0, 0.1, (30, 30)), "valid": rng.random((30, 30)) < 0.9}
    s = mapstats.depth_stats(est, ref, tile_cells=850, resolution_m=2.0, thresholds_m=(0.3,))
    e = [est["depth"][i, j] - ref["depth"][i, j] for i in range(30) for j in range(30)
         if est["valid"][i, j] and ref["valid"][i, j]]
    assert s["observed_share"] == pytest.approx(len(e) / 850)
    assert s["bias_m"] == pytest.approx(sum(e) / len(e))
    assert s["mean_abs_m"] == pytest.approx(sum(abs(x) for x in e) / len(e))
    under = sum(abs(x) < 0.3 for x in e)
    assert s["share_observed_under_0.3m"] == pytest.approx(under / len(e))
    assert s["low_error_area_under_0.3m_m2"] == pytest.approx(under * 4.0)


def test_depth_stats_refuses_disjoint_maps():
    a = {"depth": np.zeros((2, 2)), "valid": np.array([[True, False], [False, False]])}
    b = {"depth": np.zeros((2, 2)), "valid": np.array([[False, True], [False, False]])}
    with pytest.raises(ValueError, match="no observed cell"):
        mapstats.depth_stats(a, b, tile_cells=4, resolution_m=1.0)
    with pytest.raises(ValueError, match="shape"):
        mapstats.depth_stats(a, {"depth": np.zeros((3, 3)), "valid": np.ones((3, 3), bool)}, 4, 1.0)


# ---------------------------------------------------------------------- layer_errors, region_stats
def _layers(rng, n, nan_share):
    depth = 30 + rng.normal(0, 1, (n, n))
    depth[rng.random((n, n)) < nan_share] = np.nan
    slope = np.where(np.isfinite(depth), rng.uniform(0, 0.6, (n, n)), np.nan)
    flat = np.where(np.isfinite(depth), rng.uniform(0, 0.5, (n, n)), np.nan)
    slope[rng.random((n, n)) < 0.1] = np.nan  # windows with too few cells
    flat[np.isnan(slope)] = np.nan
    return {"depth": depth, "slope": slope, "flatness": flat, "valid": np.isfinite(depth)}


def test_layer_errors_hand_case():
    est = {"depth": np.array([[10.5]]), "flatness": np.array([[0.25]]), "slope": np.array([[0.1]])}
    ref = {"depth": np.array([[10.0]]), "flatness": np.array([[0.5]]), "slope": np.array([[0.1 + np.pi / 36]])}
    e = mapstats.layer_errors(est, ref)
    assert e["depth"][0, 0] == 0.5 and e["flatness"][0, 0] == 0.25
    assert e["slope"][0, 0] == pytest.approx(5.0)  # pi / 36 rad = 5 deg


def test_region_stats_brute_force():
    rng = np.random.default_rng(2)
    est, ref = _layers(rng, 25, 0.3), _layers(rng, 25, 0.05)
    mask = np.zeros((25, 25), bool)
    mask[3:17, 5:22] = True
    s = mapstats.region_stats(est, ref, mask)
    cells = [(i, j) for i in range(25) for j in range(25) if mask[i, j]]
    d = [abs(est["depth"][c] - ref["depth"][c]) for c in cells if np.isfinite(est["depth"][c] - ref["depth"][c])]
    f = [abs(est["flatness"][c] - ref["flatness"][c]) for c in cells
         if np.isfinite(est["flatness"][c] - ref["flatness"][c])]
    sl = [math.degrees(abs(est["slope"][c] - ref["slope"][c])) for c in cells
          if np.isfinite(est["slope"][c] - ref["slope"][c])]
    assert s["observed_share"] == pytest.approx(sum(bool(est["valid"][c]) for c in cells) / len(cells))
    assert (s["cells_depth"], s["cells_slope"]) == (len(d), len(sl)) and len(sl) < len(d)
    assert s["depth_mean_m"] == pytest.approx(np.mean(d))
    assert s["depth_share_under_1m"] == pytest.approx(np.mean([x < 1.0 for x in d]))
    assert s["flatness_mean_m"] == pytest.approx(np.mean(f))
    assert s["flatness_share_under_0.25m"] == pytest.approx(np.mean([x < 0.25 for x in f]))
    assert s["flatness_share_under_5m"] == 1.0
    assert s["slope_mean_deg"] == pytest.approx(np.mean(sl))
    assert s["slope_mean_rad"] == pytest.approx(math.radians(np.mean(sl)))
    assert s["slope_share_under_0.25rad"] == pytest.approx(np.mean([x < math.degrees(0.25) for x in sl]))
    assert s["slope_share_under_5deg"] == pytest.approx(np.mean([x < 5.0 for x in sl]))
    true_flat = [ref["flatness"][c] for c in cells if np.isfinite(ref["flatness"][c])]
    assert s["true_flatness_median_m"] == pytest.approx(np.median(true_flat))
    with pytest.raises(ValueError, match="no cell"):
        mapstats.region_stats(est, ref, np.zeros((25, 25), bool))
    with pytest.raises(ValueError, match="bool array"):
        mapstats.region_stats(est, ref, mask.astype(float))


# --------------------------------------------------------------------------------- footprint_cells
def test_footprint_cells_hand_case():
    cfg = PTMConfig(x0_m=100.0, y0_m=200.0, size_m=5.0, resolution_m=1.0, occupancy_backend="none")  # 5 x 5 cells
    pts = np.array([[100.5, 200.5, 30.0],    # cell (0, 0) -> bin (0, 0): cells 0-1 x 0-1
                    [104.5, 204.9, 30.0],    # cell (4, 4) -> the short last bin (2, 2): cell (4, 4) alone
                    [99.9, 201.0, 30.0]])    # outside the tile
    region, inside = mapstats.footprint_cells(pts, cfg, bin_cells=2)
    expected = np.zeros((5, 5), bool)
    expected[0:2, 0:2] = True
    expected[4, 4] = True
    np.testing.assert_array_equal(region, expected)
    np.testing.assert_array_equal(inside, [True, True, False])


def test_footprint_cells_brute_force():
    cfg = PTMConfig(x0_m=-20.0, y0_m=10.0, size_m=30.0, resolution_m=0.5, occupancy_backend="none")  # 60 x 60
    rng = np.random.default_rng(4)
    pts = np.column_stack([rng.uniform(-25, 0, 300), rng.uniform(5, 30, 300)])
    region, inside = mapstats.footprint_cells(pts, cfg, bin_cells=4)
    cells = {(math.floor((x + 20.0) / 0.5), math.floor((y - 10.0) / 0.5)) for x, y in pts}
    cells = {c for c in cells if 0 <= c[0] < 60 and 0 <= c[1] < 60}
    bins = {(i // 4, j // 4) for i, j in cells}
    ref = np.array([[(i // 4, j // 4) in bins for j in range(60)] for i in range(60)])
    np.testing.assert_array_equal(region, ref)
    assert inside.sum() == sum(-20 <= x < 10 and 10 <= y < 40 for x, y in pts)


# ------------------------------------------------------------------------ corridor, lookup errors
def test_corridor_points_lie_in_the_corridor_and_fill_it():
    start, goal = np.array([310.0, 520.0]), np.array([385.0, 650.0])
    p = mapstats.corridor_points(start, goal, 20.0, 5000, np.random.default_rng(0))
    assert p.shape == (5000, 2)
    axis = (goal - start) / np.linalg.norm(goal - start)
    along = (p - start) @ axis                          # distance along the route
    across = (p - start) @ np.array([-axis[1], axis[0]])  # signed distance from it
    assert along.min() >= 0 and along.max() <= np.linalg.norm(goal - start) + 1e-9
    assert np.abs(across).max() <= 20.0 + 1e-9 and np.abs(across).max() > 19.9
    assert abs(np.mean(across > 0) - 0.5) < 0.03     # both sides drawn alike
    np.testing.assert_array_equal(p, mapstats.corridor_points(start, goal, 20.0, 5000, np.random.default_rng(0)))
    with pytest.raises(ValueError, match="start != goal"):
        mapstats.corridor_points(start, start, 20.0, 10, np.random.default_rng(0))


class _PlaneMap:
    """A stand-in map: depth 10 + x / 10, valid where x < 5."""

    def lookup(self, x, y):
        x = np.asarray(x, float)
        valid = x < 5.0
        return {"valid": valid, "depth": np.where(valid, 10.0 + x / 10.0, np.nan)}


def test_lookup_depth_errors_hand_case():
    xy = np.array([[0.0, 0.0], [1.0, 3.0], [2.0, 1.0], [9.0, 9.0]])
    s = mapstats.lookup_depth_errors(_PlaneMap(), xy, np.array([10.5, 10.0, 10.0, 0.0]))
    # errors -0.5, +0.1, +0.2 on the 3 valid points; the 4th is off the map
    assert s["lookup_valid"] == 0.75
    assert s["depth_error_mean_m"] == pytest.approx(-0.2 / 3)
    assert s["depth_error_abs_mean_m"] == pytest.approx(0.8 / 3)
    assert s["depth_error_abs_p99_m"] == pytest.approx(0.2 + 0.98 * 0.3)  # linear between 0.2 and 0.5
    with pytest.raises(ValueError, match="valid at none"):
        mapstats.lookup_depth_errors(_PlaneMap(), xy[3:], np.array([0.0]))
