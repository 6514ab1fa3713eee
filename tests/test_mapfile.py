"""The terrain map as a CF netCDF grid: the tile, the variance weighting, the file's layers against
the TerrainMap, and the ``map`` command on a small npz survey and on the real R2Sonic file."""

import numpy as np
import pytest

from studyutils import cli
from studyutils.io.frames import FrameSource
from studyutils.nav import mapfile
from studyutils.nav.ptm import PTMConfig, TerrainMap
from studyutils.recon.train import shipped_checkpoint

xr = pytest.importorskip("xarray")
CKPT = shipped_checkpoint("ur", "ours", "quick")
needs_ckpt = pytest.mark.skipif(not CKPT.is_file(), reason="the quick checkpoint is not shipped")


def _survey(f=3, m=400, seed=0):
    """Frames of a tilted plane 40 m below the sensor (z = 40 + 0.1 x), 3 m apart along north."""
    rng = np.random.default_rng(seed)
    frames, poses = [], []
    for i in range(f):
        xy = rng.uniform(-12, 12, (m, 2))
        frames.append(np.column_stack([xy, 40 + 0.1 * (xy[:, 0] + 3.0 * i) + 0.02 * rng.normal(size=m)]))
        pose = np.eye(4)
        pose[0, 3] = 3.0 * i
        poses.append(pose)
    return frames, np.stack(poses)


def _source(frames, poses, attrs=None):
    def gen():
        for f, p in zip(frames, poses):
            yield f, p, float("nan")

    return FrameSource("survey.npz", "npz", len(frames), f"{len(frames)} test frames", gen, attrs=attrs or {})


def test_tile_holds_every_point_with_the_margin_on_the_grid():
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(-33.3, 71.2, 500), rng.uniform(10.1, 24.9, 500), rng.uniform(9, 11, 500)])
    x0, y0, size = mapfile.tile_for(pts, 0.5, 2.0)
    assert x0 % 0.5 == 0 and y0 % 0.5 == 0 and (size / 0.5) == round(size / 0.5)
    assert x0 <= pts[:, 0].min() - 2.0 and x0 + size > pts[:, 0].max() + 2.0
    assert y0 <= pts[:, 1].min() - 2.0 and y0 + size > pts[:, 1].max() + 2.0
    assert size <= (71.2 + 33.3) + 4.0 + 1.0  # no bigger than the span, margins and a cell each side
    assert mapfile.tile_for(np.array([[0.2, 0.3, 1.0]]), 1.0, 0.0) == (0.0, 0.0, 1.0)  # one point, one cell
    with pytest.raises(ValueError, match="resolution"):
        mapfile.tile_for(pts, 0.0, 1.0)
    with pytest.raises(ValueError, match="non-empty"):
        mapfile.tile_for(np.zeros((0, 3)), 0.5, 1.0)


def test_fusion_weights_the_low_variance_measurement_more():
    cfg = PTMConfig(x0_m=0, y0_m=0, size_m=4, resolution_m=1, occupancy_backend="none")
    pose = np.eye(4)
    z, s2 = np.array([10.0, 10.6]), np.array([0.01, 1.0])  # one cell, two measurements (m, m^2)
    want_h = (s2[1] * z[0] + s2[0] * z[1]) / (s2[0] + s2[1])  # the scalar Kalman rule
    want_s2 = s2[0] * s2[1] / (s2[0] + s2[1])
    for order in ([0, 1], [1, 0]):  # one frame with both points, either order
        tmap = TerrainMap(cfg)
        tmap.update(np.column_stack([[1.5, 1.5], [2.5, 2.5], z[order]]), pose, s2[order])
        h, v = tmap.layers()["depth"][1, 2], tmap.layers()["variance"][1, 2]
        np.testing.assert_allclose([h, v], [want_h, want_s2], rtol=1e-12)
        assert abs(h - z[0]) < 0.01 < abs(h - z[1])  # pulled to the precise one
    tmap = TerrainMap(cfg)  # two frames: the same rule across scans
    tmap.update(np.array([[1.5, 2.5, 10.6]]), pose, np.array([1.0]))
    tmap.update(np.array([[1.5, 2.5, 10.0]]), pose, np.array([0.01]))
    np.testing.assert_allclose(tmap.layers()["depth"][1, 2], want_h, rtol=1e-12)


def test_netcdf_layers_equal_the_terrain_map(tmp_path):
    frames, poses = _survey()
    smap = mapfile.survey_map(_source(frames, poses, {"origin_latitude_deg": 37.7, "origin_longitude_deg": -122.4}),
                              None, resolution_m=0.5, margin_m=1.0)
    dest = mapfile.write_map(smap, tmp_path / "map.nc", attrs={"history": "test"}, cloud=tmp_path / "cloud.ply")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cloud.ply", "map.nc"]  # no temporary left
    ds = xr.open_dataset(dest)
    assert ds.attrs["Conventions"] == "CF-1.8" and ds.attrs["history"] == "test" and ds.attrs["method"] == "raw"
    assert ds.attrs["origin_latitude_deg"] == 37.7
    for name in ("depth", "depth_std", "slope", "roughness", "hits"):
        assert name in ds.data_vars and ds[name].dims == ("x", "y") and ds[name].attrs["long_name"]
    for name in ("depth", "depth_std", "roughness"):
        assert ds[name].attrs["units"] == "m"
    assert ds["slope"].attrs["units"] == "rad" and ds["depth"].attrs["positive"] == "down"
    assert ds["depth"].attrs["standard_name"] == "sea_floor_depth_below_sea_surface"
    assert ds.x.attrs["units"] == "m" and ds.x.attrs["axis"] == "Y" and ds.y.attrs["axis"] == "X"
    # the file's cells are the map's cells, located by their coordinates
    tmap, layers = smap.tmap, smap.tmap.layers()
    i = np.round((ds.x.values - tmap.config.x0_m) / 0.5 - 0.5).astype(int)
    j = np.round((ds.y.values - tmap.config.y0_m) / 0.5 - 0.5).astype(int)
    np.testing.assert_allclose(ds.x.values, tmap.x[i])
    np.testing.assert_allclose(ds.y.values, tmap.y[j])
    sub = np.ix_(i, j)
    np.testing.assert_array_equal(ds["depth"].values, layers["depth"][sub].astype(np.float32))  # NaN = NaN
    np.testing.assert_array_equal(ds["depth_std"].values, np.sqrt(layers["variance"][sub]).astype(np.float32))
    np.testing.assert_array_equal(ds["slope"].values, layers["slope"][sub].astype(np.float32))
    np.testing.assert_array_equal(np.isnan(ds["depth"].values), ~layers["valid"][sub])
    assert np.isnan(ds["depth"].values).any()  # unobserved cells are NaN (the fill value)
    assert int(ds["hits"].sum()) == sum(len(f) for f in frames)  # every point in the tile, counted once
    # the cropped grid still holds every observed cell, and the depth is the plane's
    assert layers["valid"].sum() == np.isfinite(ds["depth"].values).sum()
    gx, _ = np.meshgrid(ds.x.values, ds.y.values, indexing="ij")
    err = ds["depth"].values - (40 + 0.1 * gx)
    assert np.nanmedian(np.abs(err)) < 0.1


@needs_ckpt
def test_diffusion_map_with_samples_fuses_the_spread(tmp_path):
    from studyutils.recon.train import load_checkpoint

    recon = load_checkpoint(CKPT, device="cpu")[0]
    frames, poses = _survey(2, 300)
    smap = mapfile.survey_map(_source(frames, poses), recon, checkpoint=CKPT, steps=2, points=300, samples=3)
    assert smap.cloud.shape == (600, 3) and smap.cloud_variance.shape == (600,)
    assert smap.attrs["samples"] == 3 and smap.attrs["checkpoint"] == CKPT.name
    # the map's variance: the spread (plus the floor) fused by the Kalman rule; a cell hit once keeps it
    cfg = smap.tmap.config
    i = np.floor((smap.cloud[:, 0] - cfg.x0_m) / cfg.resolution_m).astype(int)
    j = np.floor((smap.cloud[:, 1] - cfg.y0_m) / cfg.resolution_m).astype(int)
    once = smap.hits[i, j] == 1
    var = smap.tmap.layers()["variance"][i[once], j[once]]
    want = np.maximum(smap.cloud_variance[once] + cfg.variance_floor_m2, cfg.min_variance_m2)
    ok = np.isfinite(var)
    assert ok.mean() > 0.9
    np.testing.assert_allclose(var[ok], want[ok], rtol=1e-9)
    with pytest.raises(ValueError, match="diffusion checkpoint"):
        mapfile.survey_map(_source(frames, poses), None, samples=2)


@needs_ckpt
def test_map_command_on_a_small_npz_survey(tmp_path, capsys):
    frames, poses = _survey(2, 300)
    src = tmp_path / "survey.npz"
    np.savez(src, points=np.concatenate(frames), frame=np.repeat([0, 1], 300), poses=poses)
    out, cloud = tmp_path / "map.nc", tmp_path / "dense.ply"
    argv = ["map", "--input", str(src), "--checkpoint", str(CKPT), "--output", str(out), "--cloud", str(cloud),
            "--steps", "2", "--points", "400", "--samples", "2", "--resolution", "1"]
    assert cli.main(argv) == 0
    assert "wrote" in capsys.readouterr().out
    ds = xr.open_dataset(out)
    assert ds.attrs["checkpoint"] == CKPT.name and "--samples 2" in ds.attrs["history"]
    assert np.allclose(np.diff(ds.x.values), 1.0) and int(ds["hits"].sum()) == 800
    assert np.nanmax(ds["depth_std"].values) > 0
    import open3d as o3d

    pcd = o3d.t.io.read_point_cloud(str(cloud))
    assert pcd.point.positions.shape == (800, 3) and pcd.point["variance"].shape == (800, 1)
    raw = tmp_path / "raw.nc"
    assert cli.main(["map", "--input", str(src), "--checkpoint", "none", "--output", str(raw)]) == 0
    ds = xr.open_dataset(raw)
    assert ds.attrs["method"] == "raw" and int(ds["hits"].sum()) == 600 and "checkpoint" not in ds.attrs
    assert "standard_name" not in ds["depth"].attrs  # the npz's world frame has no sea surface


@needs_ckpt
def test_map_command_on_the_real_r2sonic_file(tmp_path):
    from studyutils.io import registry

    try:
        src = registry.fetch("r2sonic_xtf")
    except registry.DataError as err:
        pytest.skip(f"real data file not available: {err}")
    out = tmp_path / "r2sonic.nc"
    assert cli.main(["map", "--input", str(src), "--checkpoint", str(CKPT), "--output", str(out),
                     "--steps", "2", "--points", "500", "--max-frames", "2", "--pings-per-frame", "2",
                     "--cloud", str(tmp_path / "r2sonic.ply")]) == 0
    ds = xr.open_dataset(out)
    assert ds["depth"].attrs["standard_name"] == "sea_floor_depth_below_sea_surface"
    assert 35 < ds.attrs["origin_latitude_deg"] < 40 and int(ds["hits"].sum()) == 1000
    depth = ds["depth"].values
    assert np.isfinite(depth).sum() > 50 and 5 < np.nanmedian(depth) < 20  # the file's ~10 m seabed
