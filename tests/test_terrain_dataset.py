"""Terrain surface, simulated datasets, splits and the torch dataset (paper Sec. VII-A)."""

import dataclasses

import numpy as np
import pytest

from studyutils.sim import dataset as dsm
from studyutils.sim.terrain import Surface, Terrain
from studyutils.study import config, paths

needs_data = pytest.mark.skipif(paths.data_mirror() is None, reason="STUDYUTILS_DATA_MIRROR not set")


def _tilted_surface():
    x = np.arange(0, 40.5, 0.5)
    y = np.arange(0, 30.5, 0.5)
    depth = 50 + 0.1 * x[:, None] - 0.05 * y[None, :] + 0.3 * np.sin(x[:, None] / 3) * np.cos(y[None, :] / 2)
    return Surface(0.0, 0.0, 0.5, depth)


def test_depth_at_agrees_with_ray_casting_the_mesh():
    s = _tilted_surface()
    v, f = s.mesh()
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(v.astype(np.float32), f.astype(np.uint32))
    rng = np.random.default_rng(0)
    xy = rng.uniform([1, 1], [39, 29], size=(500, 2))
    rays = np.column_stack([xy, np.zeros(500), np.zeros(500), np.zeros(500), np.ones(500)]).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    np.testing.assert_allclose(s.depth_at(xy[:, 0], xy[:, 1]), hit, atol=2e-4)
    # on the grid nodes the query returns the samples themselves
    np.testing.assert_allclose(s.depth_at(s.x[3], s.y[7]), s.depth[3, 7])
    with pytest.raises(ValueError, match="outside"):
        s.depth_at(100.0, 5.0)
    assert np.isfinite(s.depth_at(100.0, 5.0, clamp=True))


@needs_data
def test_terrains_are_seeded_and_carry_obstacles():
    a = Terrain("ur", seed=0).surface((100, 160), (200, 260))
    b = Terrain("ur", seed=0).surface((100, 160), (200, 260))
    c = Terrain("ur", seed=1).surface((100, 160), (200, 260))
    np.testing.assert_array_equal(a.depth, b.depth)
    assert np.abs(a.depth - c.depth).max() > 0.5
    # the rugged family is steeper than the undulating one
    ur = Terrain("ur", 0).surface((100, 300), (150, 350), 1.0)
    rm = Terrain("rm", 0).surface((100, 300), (50, 200), 1.0)
    slope = lambda s: np.median(np.hypot(*np.gradient(s.depth, s.resolution_m)))  # noqa: E731
    assert slope(rm) > slope(ur)
    with pytest.raises(ValueError, match="unknown terrain family"):
        Terrain("xx")
    with pytest.raises(ValueError, match="outside the terrain"):
        Terrain("ur").surface((0, 5000), (0, 10))


def test_dataset_shapes_and_frames(quick_ur):
    cfg, ds = quick_ur
    n, r = cfg.data.points_per_frame, cfg.data.gt_ratio
    assert ds.points.shape == (cfg.data.ur_frames, n, 3) and ds.gt.shape == (cfg.data.ur_frames, r * n, 3)
    assert np.isfinite(ds.points).all() and np.isfinite(ds.gt).all()
    # sensor frame: z down, the seabed about 50 m below the sonar head
    assert 35 < np.median(ds.gt_clean[..., 2]) < 65
    # the GT lies inside the frame's fan and range gate (float32 storage: 0.01 deg / 1 cm slack)
    g = ds.gt[0].astype(float)
    r = np.linalg.norm(g, axis=1)
    across = np.degrees(np.arcsin(g[:, 1] / r))
    along = np.degrees(np.arctan2(g[:, 0], g[:, 2]))
    assert np.abs(across).max() <= 60.01 and np.abs(along).max() <= 20.01
    assert r.min() >= 10 - 0.01 and r.max() <= 100 + 0.01


def test_gt_covers_the_frame_footprint(quick_ur):
    _, ds = quick_ur
    from scipy.spatial import cKDTree

    from scipy.spatial import ConvexHull

    for i in (0, len(ds) // 2, len(ds) - 1):
        # every clean footprint point has a stitched-GT point near it: the GT covers the footprint.
        # The bound is in units of the GT's sample spacing: a uniform sample of density rho has a
        # 95 % nearest-neighbour distance of sqrt(-ln 0.05 / (pi rho)); holes show as a multiple
        # of it (2.2 = the former 3 m bound at 3,000 GT points per quick frame).
        d, _ = cKDTree(ds.gt[i]).query(ds.gt_clean[i])
        rho = len(ds.gt[i]) / ConvexHull(ds.gt_clean[i][:, :2]).volume
        assert np.quantile(d, 0.95) < 2.2 * np.sqrt(-np.log(0.05) / (np.pi * rho))
        # and the stitched GT lies on the true surface up to the sonar noise (median)
        d2, _ = cKDTree(ds.gt_clean[i]).query(ds.gt[i])
        assert np.median(d2) < 1.5


def test_splits_do_not_overlap(quick_ur):
    _, ds = quick_ur
    # independent of the code's own cell keys: rasterise the footprints at 1 m with a Python set
    cells = [{(int(a), int(b)) for a, b in np.floor(ds.to_world(i, "gt_clean")[:, :2])} for i in range(len(ds))]
    by_split = {s: set().union(*(cells[i] for i in ds.indices(s))) for s in dsm.SPLITS}
    assert not by_split["train"] & by_split["val"]
    assert not by_split["train"] & by_split["test"]
    assert not by_split["val"] & by_split["test"]
    # chronological: all train frames precede all val frames, which precede all test frames
    assert ds.indices("train").max() < ds.indices("val").min() <= ds.indices("val").max() < ds.indices("test").min()
    assert ds.meta["train_dropped"] > 0


@pytest.mark.slow
def test_same_seed_same_data_other_seed_differs(quick_ur):
    cfg, ds = quick_ur
    again = dsm.build_dataset(cfg, "ur", progress=False, use_cache=False)
    np.testing.assert_array_equal(ds.points, again.points)
    np.testing.assert_array_equal(ds.gt, again.gt)
    other = dsm.build_dataset(dataclasses.replace(cfg, seed=1), "ur", progress=False, use_cache=False)
    assert not np.allclose(ds.points, other.points)


def test_cache_key_follows_the_config(quick_ur):
    cfg, ds = quick_ur
    assert dsm.dataset_path(cfg, "ur").is_file()
    loaded = dsm.build_dataset(cfg, "ur", progress=False)
    np.testing.assert_array_equal(loaded.gt, ds.gt)
    other = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, points_per_frame=301))
    assert dsm.dataset_path(other, "ur") != dsm.dataset_path(cfg, "ur")


def test_torch_dataset_moves_the_previous_frame(quick_ur):
    _, ds = quick_ur
    fd = dsm.FrameDataset(ds, "train")
    prev, x, g, pose = fd[5]
    i = int(fd.index[5])
    assert prev.shape == x.shape and g.shape[1] == 3 and pose.shape == (4, 4)
    # moving X_{i-1} into frame i and back to the world gives X_{i-1} in the world
    back = prev.numpy().astype(float) @ ds.poses[i][:3, :3].T + ds.poses[i][:3, 3]
    np.testing.assert_allclose(back, ds.to_world(i - 1), atol=1e-3)
    with pytest.raises(IndexError):
        fd[len(fd)]


def test_bad_configs_fail_clearly(tmp_path, monkeypatch):
    if paths.data_mirror() is None:
        pytest.skip("STUDYUTILS_DATA_MIRROR not set")
    monkeypatch.setenv(paths.ENV_CACHE_DIR, str(tmp_path))
    cfg = config.get_preset("quick")
    high = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, ur_altitude_m=120.0, ur_frames=20))
    with pytest.raises(ValueError, match="range gate"):
        dsm.build_dataset(high, "ur", progress=False)
    short = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, ur_frames=20))
    with pytest.raises(ValueError, match="guard gaps leave no"):
        dsm.build_dataset(short, "ur", progress=False)
    with pytest.raises(ValueError, match="unknown dataset family"):
        dsm.build_dataset(cfg, "zz", progress=False)
    with pytest.raises(ValueError, match="empty frame"):
        dsm._sample(np.random.default_rng(0), np.zeros((0, 3)), 5)
