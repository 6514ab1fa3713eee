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


# ------------------------------------------------------------- calibration and weighted fusion
def _unc_layers(depth, variance):
    return {"depth": depth, "variance": variance, "valid": np.isfinite(depth)}


def test_calibration_hand_case_and_brute_force():
    truth = np.zeros((2, 2))
    depth = np.array([[0.5, -1.5], [2.5, np.nan]])   # errors 0.5, 1.5, 2.5 over std 1; one cell unobserved
    c = mapstats.calibration(_unc_layers(depth, np.ones((2, 2))), truth, ks=(1.0, 2.0, 3.0))
    assert c["cells"] == 3
    assert c["within_1sigma"] == pytest.approx(1 / 3) and c["within_2sigma"] == pytest.approx(2 / 3)
    np.testing.assert_allclose(c["observed"], [1 / 3, 2 / 3, 1.0])
    np.testing.assert_allclose(c["expected"], [math.erf(k / math.sqrt(2)) for k in (1, 2, 3)], rtol=1e-12)
    # brute force on random maps, with a mask and invalid cells
    rng = np.random.default_rng(3)
    depth, var, truth = rng.normal(size=(30, 30)), rng.uniform(0.1, 2.0, (30, 30)), rng.normal(size=(30, 30))
    depth[rng.random((30, 30)) < 0.2] = np.nan
    mask = rng.random((30, 30)) < 0.7
    c = mapstats.calibration(_unc_layers(depth, var), truth, ks=(0.5, 1.0), mask=mask)
    use = [(i, j) for i in range(30) for j in range(30) if mask[i, j] and np.isfinite(depth[i, j])]
    z = [abs(depth[i, j] - truth[i, j]) / math.sqrt(var[i, j]) for i, j in use]
    assert c["cells"] == len(use)
    assert c["observed"] == pytest.approx([np.mean([v <= 0.5 for v in z]), np.mean([v <= 1.0 for v in z])])


def test_calibration_of_a_gaussian_map_is_near_the_diagonal_and_overconfidence_shows():
    rng = np.random.default_rng(0)
    std = rng.uniform(0.1, 1.0, (200, 200))
    truth = rng.normal(size=(200, 200)) * 5
    depth = truth + std * rng.normal(size=std.shape)      # errors drawn with the map's own std
    c = mapstats.calibration(_unc_layers(depth, std ** 2), truth)
    assert abs(c["within_1sigma"] - 0.6827) < 0.01 and abs(c["within_2sigma"] - 0.9545) < 0.01
    assert c["reliability_gap"] < 0.01
    over = mapstats.calibration(_unc_layers(depth, (std / 3) ** 2), truth)   # the map claims 3x too little spread
    assert over["within_1sigma"] < 0.3 and over["reliability_gap"] > 0.2


def test_calibration_refuses_bad_input():
    with pytest.raises(ValueError, match="nothing to calibrate"):
        mapstats.calibration(_unc_layers(np.full((2, 2), np.nan), np.ones((2, 2))), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="variance"):
        mapstats.calibration({"depth": np.zeros((2, 2)), "valid": np.ones((2, 2), bool)}, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="ks"):
        mapstats.calibration(_unc_layers(np.zeros((2, 2)), np.ones((2, 2))), np.zeros((2, 2)), ks=(0.0, 1.0))


def test_uncertainty_weighting_lowers_the_map_error_when_the_variances_are_informative():
    # (the cell-level rule, a low-variance point pulls harder, is tests/test_mapfile.py's
    # test_fusion_weights_the_low_variance_measurement_more; here the map-level effect)
    cfg = PTMConfig(x0_m=0, y0_m=0, size_m=20, resolution_m=1, occupancy_backend="none", mahalanobis_threshold=np.inf)
    rng = np.random.default_rng(1)
    truth = np.full((20, 20), 30.0)
    frames, variances = [], []
    for f in range(6):                                    # each frame: half precise, half noisy points
        xy = rng.uniform(0, 20, (2000, 2))
        std = np.where(rng.random(2000) < 0.5, 0.05, 1.0)
        frames.append(np.column_stack([xy, 30.0 + std * rng.normal(size=2000)]))
        variances.append(std ** 2)
    out = mapstats.fusion_comparison(frames, np.tile(np.eye(4), (6, 1, 1)), variances, cfg, truth)
    w, u = out["weighted"], out["unweighted"]
    assert out["common_cells"] == 400
    assert w["depth"]["mean_abs_m"] < 0.5 * u["depth"]["mean_abs_m"]
    # the weighted map's std is the Kalman std of its inputs: calibrated within a few points
    assert abs(w["calibration"]["within_1sigma"] - 0.683) < 0.08 and abs(w["calibration"]["within_2sigma"] - 0.954) < 0.05
    with pytest.raises(ValueError, match="one variance array per frame"):
        mapstats.fusion_comparison(frames, np.tile(np.eye(4), (6, 1, 1)), variances[:2], cfg, truth)
    with pytest.raises(ValueError, match="finite and > 0"):
        mapstats.fusion_comparison(frames[:1], np.eye(4)[None], [np.zeros(2000)], cfg, truth)


def test_depth_error_on_hand_case():
    est = {"depth": np.array([[1.0, 2.0], [3.0, np.nan]])}
    s = mapstats.depth_error_on(est, np.array([[0.0, 2.5], [3.0, 0.0]]), np.array([[True, True], [True, False]]))
    assert s == pytest.approx({"cells": 3, "mean_abs_m": 0.5, "median_abs_m": 0.5, "p95_abs_m": 0.95, "bias_m": 1 / 6})
    with pytest.raises(ValueError, match="undefined"):
        mapstats.depth_error_on(est, np.zeros((2, 2)), np.ones((2, 2), bool))
