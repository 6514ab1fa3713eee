"""Real-swath frames and noise statistics: checked against hand-built cases and closed forms."""

import numpy as np
import pytest

from studyutils.io import realworld as rw
from studyutils.io.stitching import stitch_map
from studyutils.sim import dataset as dsm


# ------------------------------------------------------------------------------------ stitching
def test_stitch_map_averages_per_voxel():
    pts = np.array([[0.1, 0.1, 10.0], [0.3, 0.2, 10.2], [1.6, 0.1, 10.0], [1.8, 0.3, 10.4]])
    out = stitch_map(pts, voxel_m=1.0, cell_m=5.0, gate_m=1.0)
    np.testing.assert_allclose(sorted(map(tuple, out)), [(0.2, 0.15, 10.1), (1.7, 0.2, 10.2)])


def test_stitch_map_gates_a_spike_but_keeps_a_step():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 4, (400, 2))
    z = np.where(xy[:, 0] < 2.0, 10.0, 12.0) + 0.01 * rng.standard_normal(400)  # a 2 m step
    spike = np.array([[1.0, 1.0, 4.0]])  # a return 6 m above the seabed
    out = stitch_map(np.vstack([np.column_stack([xy, z]), spike]), voxel_m=0.5, cell_m=4.0, gate_m=0.5)
    assert out[:, 2].min() > 9.9  # the spike is gone
    assert np.isclose(out[:, 2], 12.0, atol=0.1).sum() > 10 and np.isclose(out[:, 2], 10.0, atol=0.1).sum() > 10


def test_one_stitcher_for_the_simulated_and_the_real_ground_truth():
    rng = np.random.default_rng(1)
    frames = [np.column_stack([rng.uniform(0, 10, (500, 2)), 40 + 0.05 * rng.standard_normal(500)]) for _ in range(3)]
    frames[1][:5, 2] -= 15.0   # range outliers in the water column
    ours = stitch_map(np.concatenate(frames), 0.25, dsm.MAP_CELL_M, dsm.MAP_GATE_M)
    np.testing.assert_array_equal(dsm._global_map(frames, 0.25), ours)
    assert ours[:, 2].min() > 39.0
    far = np.concatenate(frames) + [5.0e6, 3.0e5, 0.0]   # projected coordinates: columns keyed without overflow
    moved = stitch_map(far, 0.25, dsm.MAP_CELL_M, dsm.MAP_GATE_M)
    assert len(moved) == len(ours) or abs(len(moved) - len(ours)) < 0.02 * len(ours)
    assert moved[:, 2].min() > 39.0
    for bad in (np.zeros((0, 3)), np.full((4, 3), np.nan)):
        with pytest.raises(ValueError):
            stitch_map(bad, 0.25, 1.0, 1.0)
    with pytest.raises(ValueError, match="voxel_m"):
        stitch_map(np.zeros((4, 3)), 0.0, 1.0, 1.0)


# ------------------------------------------------------------------------------------ frames
def test_circular_mean_wraps_across_north():
    assert rw.circular_mean(np.deg2rad([359.0, 1.0])) == pytest.approx(0.0, abs=1e-9) or \
        rw.circular_mean(np.deg2rad([359.0, 1.0])) == pytest.approx(2 * np.pi, abs=1e-9)
    assert np.rad2deg(rw.circular_mean(np.deg2rad([80.0, 100.0]))) == pytest.approx(90.0)


def test_placement_axes_scale_and_altitude():
    # a vessel heading east: moving east is +x (forward), moving south is +y (starboard)
    inp = np.array([[0.0, 0.0, 10.0], [0.0, 2.0, 10.0], [-2.0, 0.0, 12.0], [2.0, 2.0, 8.0]])
    pl = rw.place_frame(inp, np.deg2rad([90.0, 90.0]), scale=4.0, altitude_m=50.0)
    local = pl.to_frame(inp)
    np.testing.assert_allclose(local.mean(axis=0), [0.0, 0.0, 50.0], atol=1e-9)  # centroid 50 m below
    d = pl.to_frame(inp[1]) - pl.to_frame(inp[0])  # 2 m east
    np.testing.assert_allclose(d, [8.0, 0.0, 0.0], atol=1e-9)
    d = pl.to_frame(inp[0] + [-1.0, 0.0, 0.0]) - pl.to_frame(inp[0])  # 1 m south
    np.testing.assert_allclose(d, [0.0, 4.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(pl.to_ned(local), inp, atol=1e-12)  # round trip
    # distances scale by s exactly
    assert np.linalg.norm(local[3] - local[2]) == pytest.approx(4.0 * np.linalg.norm(inp[3] - inp[2]))


def test_ping_groups_span_the_survey():
    g = rw.ping_groups(100, 30, 4, first=5)
    assert g.shape == (4, 2) and g[0, 0] == 5 and g[-1, 1] == 100
    assert np.all(g[:, 1] - g[:, 0] == 30) and np.all(np.diff(g[:, 0]) > 0)
    with pytest.raises(ValueError, match="does not fit"):
        rw.ping_groups(20, 30, 2)


def _toy_swath(n_pings=40, n_beams=16, heading_deg=0.0):
    """A flat-ish seabed under a vessel heading north, 0.5 m per ping, beams 1 m apart."""
    p, b = np.meshgrid(np.arange(n_pings), np.arange(n_beams), indexing="ij")
    ned = np.stack([0.5 * p, b - n_beams / 2, 10.0 + 0.01 * b], axis=-1).astype(float)
    return ned, np.ones((n_pings, n_beams), bool), np.full(n_pings, np.deg2rad(heading_deg))


def test_swath_frames_split_input_and_held_out_pings():
    ned, valid, heading = _toy_swath()
    odd = np.arange(40) % 2 == 1
    groups = np.array([[4, 14], [20, 30]])
    frames = rw.swath_frames(ned, valid, heading, groups, odd, shift=2, scale=3.0, altitude_m=30.0)
    for fr, (a, b) in zip(frames, groups):
        pings_in = set((fr.input_ned[:, 0] / 0.5).round().astype(int))
        assert pings_in == set(range(a + 1, b, 2))  # odd pings of the window only
        assert set((fr.previous_ned[:, 0] / 0.5).round().astype(int)) == set(range(a - 1, b - 2, 2))
        assert len(fr.footprint_ned) == (b - a) * 16  # every ping of the window
        assert fr.placement.heading_rad == pytest.approx(0.0)
    with pytest.raises(ValueError, match="does not fit"):
        rw.swath_frames(ned, valid, heading, np.array([[1, 10]]), odd, shift=2, scale=3.0, altitude_m=30.0)


def test_footprint_mask_radius():
    fp = np.array([[0.0, 0.0, 10.0], [1.0, 0.0, 10.0]])
    m = np.array([[0.5, 0.2, 10.0], [0.5, 0.6, 10.0], [3.0, 0.0, 10.0], [1.2, 0.0, 99.0]])
    np.testing.assert_array_equal(rw.footprint_mask(m, fp, 0.55), [True, False, False, True])


# ------------------------------------------------------------------------------------ statistics
def test_local_plane_residuals_have_the_noise_std_on_a_tilted_plane():
    rng = np.random.default_rng(3)
    p, b = np.meshgrid(np.arange(200), np.arange(120), indexing="ij")
    x, y = 2.0 * p + 0.3 * rng.standard_normal(p.shape), 1.5 * b
    sigma = 0.05
    z = 100.0 + 0.2 * x - 0.1 * y + sigma * rng.standard_normal(p.shape)
    pts = np.stack([x, y, z], axis=-1)
    res = rw.local_plane_residuals(pts, np.ones(p.shape, bool), (1, 2))
    inner = res[1:-1, 2:-2]
    assert np.isfinite(inner).all()
    # standardised leave-one-out residuals: std sigma (without the correction, ~6 % too high)
    assert np.std(inner) == pytest.approx(sigma, rel=0.03)
    exact = rw.local_plane_residuals(np.stack([x, y, 100.0 + 0.2 * x - 0.1 * y], -1), np.ones(p.shape, bool))
    assert np.nanmax(np.abs(exact)) < 1e-9


def test_local_plane_residuals_skip_invalid_and_sparse_beams():
    pts = np.stack([*np.meshgrid(np.arange(5.0), np.arange(5.0), indexing="ij"), np.full((5, 5), 10.0)], -1)
    valid = np.ones((5, 5), bool)
    valid[2, 2] = False
    res = rw.local_plane_residuals(pts, valid, (1, 1), min_neighbours=6)
    assert np.isnan(res[2, 2]) and np.isnan(res[0, 0])  # invalid; a corner has only 3 neighbours
    assert np.isfinite(res[1, 2])


def test_beam_angle_statistics_counts_per_bin():
    ang = np.array([10.0] * 100 + [35.0] * 100 + [-55.0] * 100)
    slot = np.ones(300, bool)
    rej = np.zeros(300, bool)
    rej[:1], rej[100:104], rej[200:210] = True, True, True
    rng = np.random.default_rng(5)
    depth = np.full(300, 200.0)
    res = 0.2 * rng.standard_normal(300)  # 0.1 % of depth
    res[150] = 50.0  # one gross residual in 30-40
    st = rw.beam_angle_statistics(res, depth, ang, slot, rej)
    assert st["bins"] == ["0-30", "30-40", "40-50", "50-60"]
    assert st["slots"] == [100, 100, 0, 100]
    np.testing.assert_allclose(st["rejected_pct"][:2] + st["rejected_pct"][3:], [1.0, 4.0, 10.0])
    assert np.isnan(st["rejected_pct"][2])
    assert st["residual_std_pct"][0] == pytest.approx(0.1, rel=0.25)
    assert st["gross_pct"][1] == pytest.approx(100 / 96)  # 1 of the 96 accepted beams
    with pytest.raises(ValueError, match="subset"):
        rw.beam_angle_statistics(res, depth, ang, np.zeros(300, bool), rej)


def test_scatter_beams_roundtrip_and_refusals():
    out = rw.scatter_beams(np.array([[1.0, 2, 3], [4, 5, 6]]), np.array([3, 0]), 5)
    np.testing.assert_array_equal(out[3], [1, 2, 3])
    np.testing.assert_array_equal(out[0], [4, 5, 6])
    assert np.isnan(out[[1, 2, 4]]).all()
    with pytest.raises(ValueError, match="unique"):
        rw.scatter_beams(np.zeros((2, 3)), np.array([1, 1]), 5)
