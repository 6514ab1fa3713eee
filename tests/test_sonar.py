"""Tests of the MBES simulator (studyutils.sim.sonar) against closed forms and literal numbers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from studyutils.sim.sonar import (
    MBESSonar,
    SonarConfig,
    beam_directions,
    sensor_pose,
    to_world,
)

QUIET = dict(outlier_prob=(0.0,) * 4, dropout_prob=(0.0,) * 4, dropout_grazing_prob=0.0)
"""Noise on, outliers and dropouts off: only the range / pointing error remains."""


def plane(depth_m: float, half_m: float = 2000.0, offset=(0.0, 0.0)):
    """Two triangles: the horizontal plane z = depth_m (NED), (4, 3) vertices, (2, 3) triangles."""
    x0, y0 = offset
    v = np.array([[x0 - half_m, y0 - half_m, depth_m], [x0 + half_m, y0 - half_m, depth_m],
                  [x0 + half_m, y0 + half_m, depth_m], [x0 - half_m, y0 + half_m, depth_m]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def height_field(z: np.ndarray, cell_m: float):
    """A triangulated height field: z (ny, nx) depths, centred on the origin."""
    ny, nx = z.shape
    xs, ys = np.meshgrid((np.arange(nx) - nx / 2) * cell_m, (np.arange(ny) - ny / 2) * cell_m)
    v = np.stack([xs.ravel(), ys.ravel(), z.ravel()], axis=1)
    i = np.arange(ny * nx).reshape(ny, nx)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    return v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def pose_from(yaw_deg=0.0, roll_deg=0.0, xyz=(0.0, 0.0, 0.0)):
    """R_z(yaw) R_x(roll) with translation xyz, written out by hand."""
    y, r = np.radians(yaw_deg), np.radians(roll_deg)
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rz @ rx, xyz
    return t


def test_beam_grid_matches_the_fan_geometry():
    d, a, b = beam_directions(SonarConfig())
    assert d.shape == (241 * 81, 3) and a.shape == b.shape == (19521,)
    assert np.allclose(np.unique(a), np.arange(-60, 60.25, 0.5))
    assert np.allclose(np.unique(b), np.arange(-20, 20.25, 0.5))
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    row = b == 0  # the across-track swath line: rotation in the y-z plane only
    ar = np.radians(a[row])
    assert np.allclose(d[row], np.stack([0 * ar, np.sin(ar), np.cos(ar)], 1))
    col = a == 0  # the along-track line: rotation in the x-z plane only
    bc = np.radians(b[col])
    assert np.allclose(d[col], np.stack([np.sin(bc), 0 * bc, np.cos(bc)], 1))
    d30, a30, b30 = beam_directions(SonarConfig(tilt_deg=30.0))
    assert np.allclose(d30[(a30 == 0) & (b30 == 0)], [[0.5, 0.0, np.sqrt(3) / 2]])


@pytest.mark.parametrize("offset", [(0.0, 0.0), (512_345.37, 7_412_345.81)])  # local and UTM-sized
def test_flat_plane_noise_free_ranges_are_analytic(offset):
    cfg = SonarConfig(noise=False)
    sonar = MBESSonar(cfg, *plane(50.0, offset=offset))
    pose = pose_from(xyz=(offset[0] + 0.13, offset[1] - 0.29, 0.0))
    p = sonar.ping(pose, np.random.default_rng(0))  # noise off: the generator is ignored
    a, b = np.radians(p.across_deg), np.radians(p.along_deg)
    expect = 50.0 / (np.cos(a) * np.cos(b))
    np.testing.assert_allclose(p.ranges, expect, atol=1e-4, rtol=0)
    np.testing.assert_allclose(p.points[:, 2], 50.0, atol=1e-4)
    np.testing.assert_allclose(to_world(p)[:, 2], 50.0, atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(p.points, axis=1), p.ranges, atol=1e-9)
    np.testing.assert_allclose(p.incidence_deg, np.degrees(np.arccos(np.cos(a) * np.cos(b))), atol=1e-3)
    _, a_all, b_all = beam_directions(cfg)
    r_all = 50.0 / (np.cos(np.radians(a_all)) * np.cos(np.radians(b_all)))
    assert len(p) == np.count_nonzero(r_all <= 100.0) < 19521  # the far corners leave the gate
    assert not p.outlier.any()
    q = MBESSonar(SonarConfig(), *plane(50.0, offset=offset)).ping(pose, None)  # rng=None: exact
    np.testing.assert_array_equal(q.ranges, p.ranges)


def test_sloped_plane_at_utm_coordinates_keeps_float64_accuracy():
    x0, y0, slope = 512_345.37, 7_412_345.81, 0.4  # z = 50 + slope (x - x0): float32 would lose cm
    v = np.array([[x0 - 900, y0 - 900, 0.0], [x0 + 900, y0 - 900, 0.0], [x0 + 900, y0 + 900, 0.0],
                  [x0 - 900, y0 + 900, 0.0]])
    v[:, 2] = 50.0 + slope * (v[:, 0] - x0)
    sonar = MBESSonar(SonarConfig(noise=False, range_max_m=300.0), v, np.array([[0, 1, 2], [0, 2, 3]]))
    pose = pose_from(yaw_deg=-20.0, xyz=(x0 + 3.13, y0 - 7.29, 1.7))
    p = sonar.ping(pose)
    d = beam_directions(sonar.config)[0][p.beam_index] @ pose[:3, :3].T  # (M, 3) world
    o = pose[:3, 3]
    expect = (50.0 + slope * (o[0] - x0) - o[2]) / (d[:, 2] - slope * d[:, 0])
    assert len(p) > 10000
    np.testing.assert_allclose(p.ranges, expect, atol=1e-4, rtol=0)


def test_rotated_pose_hits_the_plane_where_geometry_says():
    sonar = MBESSonar(SonarConfig(noise=False), *plane(50.0))
    pose = pose_from(yaw_deg=37.0, roll_deg=12.0, xyz=(100.0, -50.0, 10.0))
    p = sonar.ping(pose)
    d, _, _ = beam_directions(sonar.config)
    world_dz = (d[p.beam_index] @ pose[:3, :3].T)[:, 2]
    np.testing.assert_allclose(p.ranges, 40.0 / world_dz, atol=1e-4)
    np.testing.assert_allclose(to_world(p)[:, 2], 50.0, atol=1e-4)


@pytest.mark.parametrize("noise", [False, True])
def test_returns_stay_inside_gate_and_aperture_with_tilt(noise):
    rng = np.random.default_rng(3)
    z = 45.0 + 8.0 * rng.standard_normal((120, 120)).cumsum(0).cumsum(1) / 120.0
    cfg = SonarConfig(tilt_deg=25.0, range_min_m=20.0, range_max_m=70.0, noise=noise)
    sonar = MBESSonar(cfg, *height_field(z, 2.0))
    p = sonar.ping(pose_from(yaw_deg=10.0), np.random.default_rng(1))
    assert 1000 < len(p) < sonar.n_beams  # the gate cuts part of the fan
    assert np.all((p.ranges >= 20.0) & (p.ranges <= 70.0))
    r = np.linalg.norm(p.points, axis=1)
    across = np.degrees(np.arcsin(p.points[:, 1] / r))
    along = np.degrees(np.arctan2(p.points[:, 0], p.points[:, 2])) - 25.0
    slack = 0.5 if noise else 1e-6  # pointing noise is 0.04 deg std
    assert np.all(np.abs(across) <= 60.0 + slack) and np.all(np.abs(along) <= 20.0 + 1e-6)
    if not noise:
        np.testing.assert_allclose(across, p.across_deg, atol=1e-6)
        np.testing.assert_allclose(along, p.along_deg, atol=1e-6)


def test_range_noise_std_matches_the_configured_sigma():
    cfg = SonarConfig(range_max_m=1000.0, angle_sigma_deg=0.0, **QUIET)
    sonar = MBESSonar(cfg, *plane(50.0))
    pings = sonar.ping_batch(np.stack([np.eye(4)] * 3), np.random.default_rng(7))
    res, sig = [], []
    for p in pings:
        true = 50.0 / (np.cos(np.radians(p.across_deg)) * np.cos(np.radians(p.along_deg)))
        res.append(p.ranges - true)
        sig.append(np.hypot(0.01, 0.0015 * true))  # SonarConfig defaults, written out
    zscore = np.concatenate(res) / np.concatenate(sig)
    assert zscore.size == 3 * 19521
    assert abs(zscore.mean()) < 0.03 and 0.9 < zscore.std() < 1.1


def test_depth_error_follows_the_tpu_form_and_the_em302_level():
    cfg = SonarConfig(range_max_m=1000.0, **QUIET)
    sonar = MBESSonar(cfg, *plane(50.0))
    pings = sonar.ping_batch(np.stack([np.eye(4)] * 3), np.random.default_rng(8))
    a = np.radians(np.concatenate([p.across_deg for p in pings]))
    b = np.radians(np.concatenate([p.along_deg for p in pings]))
    dz = np.concatenate([p.points[:, 2] for p in pings]) - 50.0
    r = 50.0 / (np.cos(a) * np.cos(b))
    # sigma_z^2 = (cos(theta) sigma_R)^2 + (R sin(theta) sigma_theta)^2, linearised per beam
    sig_z = np.hypot(np.cos(a) * np.cos(b) * np.hypot(0.01, 0.0015 * r), 50.0 * np.tan(a) * np.radians(0.04))
    absa = np.degrees(np.abs(a))
    for lo, hi in [(0, 20), (20, 40), (40, 50), (50, 61)]:
        m = (absa >= lo) & (absa < hi)
        assert 0.9 < np.std(dz[m] / sig_z[m]) < 1.1
        assert 0.0014 < np.std(dz[m]) / 50.0 < 0.0021  # EM302: 0.15-0.20 % of depth


@pytest.mark.parametrize("seed", [11, 12])
def test_outlier_rate_per_beam_angle_matches_the_table(seed):
    cfg = SonarConfig(range_max_m=1000.0, dropout_prob=(0.0,) * 4, dropout_grazing_prob=0.0)
    sonar = MBESSonar(cfg, *plane(30.0))
    pings = sonar.ping_batch(np.stack([np.eye(4)] * 8), np.random.default_rng(seed))
    absa = np.abs(np.concatenate([p.across_deg for p in pings]))
    out = np.concatenate([p.outlier for p in pings])
    assert absa.size == 8 * 19521  # nothing dropped
    for (lo, hi), rate in zip([(0, 30), (30, 40), (40, 50), (50, 61)], [0.012, 0.039, 0.043, 0.065]):
        m = (absa >= lo) & (absa < hi)
        assert abs(out[m].mean() - rate) < 0.005
    a = np.radians(np.concatenate([p.across_deg for p in pings]))
    b = np.radians(np.concatenate([p.along_deg for p in pings]))
    ratio = np.concatenate([p.ranges for p in pings]) * np.cos(a) * np.cos(b) / 30.0
    assert np.all((ratio[out] >= 0.5) & (ratio[out] <= 1.2))
    assert abs(ratio[out].mean() - 0.85) < 0.02  # U(0.5, 1.2): mean 0.85, std 0.7 / sqrt(12)
    assert abs(ratio[out].std() - 0.7 / np.sqrt(12)) < 0.02
    assert np.all(np.abs(ratio[~out] - 1.0) < 0.012)  # 0.15 % std: within 8 sigma


def test_dropout_rate_per_beam_angle_matches_the_table():
    cfg = SonarConfig(range_max_m=1000.0, outlier_prob=(0.0,) * 4)
    sonar = MBESSonar(cfg, *plane(30.0))
    pings = sonar.ping_batch(np.stack([np.eye(4)] * 8), np.random.default_rng(5))
    _, a_all, _ = beam_directions(cfg)
    kept = np.zeros(sonar.n_beams)
    for p in pings:
        kept[p.beam_index] += 1
    drop = 1.0 - kept / 8
    for (lo, hi), rate in zip([(0, 30), (30, 45), (45, 55), (55, 61)], [0.05, 0.15, 0.30, 0.45]):
        m = (np.abs(a_all) >= lo) & (np.abs(a_all) < hi)
        assert abs(drop[m].mean() - rate) < 0.01
    assert 0.13 <= drop.mean() <= 0.16  # DotsonEast: 13-16 % of beam slots empty


def test_grazing_beams_drop_out_more():
    cfg = SonarConfig(tilt_deg=60.0, range_max_m=1000.0, outlier_prob=(0.0,) * 4)
    sonar = MBESSonar(cfg, *plane(30.0, half_m=5000.0))
    pings = sonar.ping_batch(np.stack([np.eye(4)] * 8), np.random.default_rng(6))
    _, a_all, b_all = beam_directions(cfg)
    kept = np.zeros(sonar.n_beams)
    for p in pings:
        kept[p.beam_index] += 1
    inc = np.degrees(np.arccos(np.cos(np.radians(a_all)) * np.cos(np.radians(b_all + 60.0))))
    absa = np.abs(a_all)
    table = np.select([absa < 30, absa < 45, absa < 55], [0.05, 0.15, 0.30], 0.45)
    expect = np.minimum(table + 0.5 * np.clip((inc - 65.0) / 25.0, 0, 1), 1.0)
    for lo, hi in [(40, 65), (65, 75), (75, 90)]:
        m = (inc >= lo) & (inc < hi)
        assert abs((1.0 - kept[m] / 8).mean() - expect[m].mean()) < 0.015
    assert expect[inc >= 75].mean() > expect[inc < 65].mean() + 0.2  # the check has teeth


def test_same_seed_same_ping_other_seed_differs_and_batch_equals_sequential():
    rng = np.random.default_rng(0)
    sonar = MBESSonar(SonarConfig(), *height_field(50.0 + rng.random((60, 60)), 2.0))
    poses = np.stack([pose_from(xyz=(x, 0.0, 0.0)) for x in (0.0, 3.0, 6.0)])
    p1, p2 = sonar.ping(poses[0], np.random.default_rng(42)), sonar.ping(poses[0], np.random.default_rng(42))
    for f in dataclasses.fields(p1):
        np.testing.assert_array_equal(getattr(p1, f.name), getattr(p2, f.name))
    p3 = sonar.ping(poses[0], np.random.default_rng(43))
    assert len(p1) != len(p3) or not np.array_equal(p1.ranges, p3.ranges)
    batch = sonar.ping_batch(poses, np.random.default_rng(9))
    g = np.random.default_rng(9)
    for q, pose in zip(batch, poses):
        s = sonar.ping(pose, g)
        np.testing.assert_array_equal(q.beam_index, s.beam_index)
        np.testing.assert_allclose(q.points, s.points, atol=1e-9)


def test_navigation_jitter_moves_only_the_reported_pose():
    base = dict(resolution_deg=10.0, range_max_m=1000.0, **QUIET)
    jit = SonarConfig(nav_sigma_xyz_m=(1.0, 2.0, 0.5), **base)
    sonar = MBESSonar(jit, *plane(50.0))
    pose = pose_from(yaw_deg=20.0, xyz=(5.0, 5.0, 0.0))
    pings = sonar.ping_batch(np.stack([pose] * 400), np.random.default_rng(2))
    shift = np.array([p.pose[:3, 3] - p.true_pose[:3, 3] for p in pings]) @ pose[:3, :3]  # body axes
    np.testing.assert_allclose(shift.std(axis=0), [1.0, 2.0, 0.5], rtol=0.1)
    p = pings[0]
    np.testing.assert_array_equal(p.true_pose, pose)
    np.testing.assert_allclose(to_world(p, true_pose=True)[:, 2], 50.0, atol=0.5)
    np.testing.assert_allclose(to_world(p)[:, 2] - to_world(p, true_pose=True)[:, 2],
                               p.pose[2, 3] - pose[2, 3], atol=1e-9)
    plain = MBESSonar(SonarConfig(**base), *plane(50.0)).ping(pose, np.random.default_rng(2))
    np.testing.assert_array_equal(plain.pose, pose)  # off by default


def test_sensor_pose_puts_the_head_at_the_mount():
    body = pose_from(yaw_deg=90.0, xyz=(10.0, 20.0, 30.0))  # heading east
    s = sensor_pose(body)
    np.testing.assert_allclose(s[:3, 3], [10.0, 20.6, 30.1], atol=1e-12)  # 0.6 m fwd = east
    np.testing.assert_allclose(s[:3, :3], body[:3, :3])
    rolled = pose_from(roll_deg=90.0)  # starboard down: body z (down) points to port (-y)
    np.testing.assert_allclose(sensor_pose(rolled, SonarConfig(mount_xyz_m=(0, 0, 1)))[:3, 3], [0, -1, 0],
                               atol=1e-12)
    many = np.broadcast_to(body, (2, 3, 4, 4))
    np.testing.assert_allclose(sensor_pose(many), np.broadcast_to(s, (2, 3, 4, 4)))


def test_empty_ping_is_not_an_error():
    sonar = MBESSonar(SonarConfig(), *plane(50.0))
    for pose in (pose_from(xyz=(0, 0, 60.0)), pose_from(xyz=(0, 0, -500.0))):  # below it; too far
        p = sonar.ping(pose, np.random.default_rng(0))
        assert len(p) == 0 and p.points.shape == (0, 3) and p.beam_index.shape == (0,)
        assert to_world(p).shape == (0, 3)


@pytest.mark.parametrize("kwargs", [
    dict(across_aperture_deg=0.0), dict(along_aperture_deg=-5.0), dict(resolution_deg=0.0),
    dict(range_min_m=100.0, range_max_m=10.0), dict(range_min_m=-1.0), dict(rate_hz=0.0),
    dict(tilt_deg=120.0), dict(outlier_prob=(0.1, 0.2, 1.5, 0.0)), dict(outlier_prob=(0.1, 0.2)),
    dict(dropout_prob=(-0.1, 0.0, 0.0, 0.0)), dict(dropout_edges_deg=(30.0, 20.0, 55.0)),
    dict(outlier_scale=(1.2, 0.5)), dict(range_sigma_m=-0.1), dict(dropout_grazing_prob=2.0),
    dict(nav_sigma_xyz_m=(1.0, 1.0)), dict(mount_xyz_m=(0.0, float("nan"), 0.0)),
])
def test_bad_config_raises(kwargs):
    with pytest.raises(ValueError):
        SonarConfig(**kwargs)


def test_bad_pose_and_bad_mesh_raise():
    sonar = MBESSonar(SonarConfig(resolution_deg=5.0), *plane(50.0))
    nan = np.eye(4)
    nan[0, 3] = np.nan
    scaled = np.diag([2.0, 2.0, 2.0, 1.0])
    mirrored = np.diag([1.0, 1.0, -1.0, 1.0])
    last_row = np.eye(4)
    last_row[3, 0] = 1.0
    for bad in (np.eye(3), np.eye(4)[:3], nan, scaled, mirrored, last_row, np.stack([np.eye(4)] * 2)):
        with pytest.raises(ValueError):
            sonar.ping(bad)
    with pytest.raises(ValueError):
        sonar.ping_batch(np.eye(4))
    with pytest.raises(ValueError):
        sensor_pose(np.eye(3))
    v, t = plane(50.0)
    for verts, tris in [(np.zeros((0, 3)), t), (v, np.zeros((0, 3), int)), (v, t + 2), (v * np.nan, t),
                        (v[:, :2], t)]:
        with pytest.raises(ValueError):
            MBESSonar(SonarConfig(), verts, tris)
