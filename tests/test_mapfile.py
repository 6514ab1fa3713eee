"""The survey map: the cell rule, the grid and its CRS, many files, resuming, Dask, and the ``map``
command on the real files (a known sounding in its cell; the reconstruction never worse than the
raw map where the sonar covered the seabed)."""

import shutil

import numpy as np
import pytest

from studyutils import cli
from studyutils.io import registry
from studyutils.nav import gridding, mapfile
from studyutils.nav.ptm import PTMConfig, TerrainMap
from studyutils.recon.checkpoint import shipped_checkpoint

xr = pytest.importorskip("xarray")
rasterio = pytest.importorskip("rasterio")
CKPT = shipped_checkpoint("ur", "ours", "quick")
FULL = shipped_checkpoint("ur", "ours", "full")
needs_ckpt = pytest.mark.skipif(not CKPT.is_file(), reason="the quick checkpoint is not shipped")


def _real(name):
    try:
        return registry.fetch(name)
    except registry.DataError as err:
        pytest.skip(f"real data file not available: {err}")


def _survey_npz(path, f=3, m=400, seed=0):
    """npz frames of a tilted plane 40 m below the sensor (z = 40 + 0.1 north), 3 m apart along north."""
    rng = np.random.default_rng(seed)
    frames, poses = [], []
    for i in range(f):
        xy = rng.uniform(-12, 12, (m, 2))
        frames.append(np.column_stack([xy, 40 + 0.1 * (xy[:, 0] + 3.0 * i) + 0.02 * rng.normal(size=m)]))
        pose = np.eye(4)
        pose[0, 3] = 3.0 * i
        poses.append(pose)
    np.savez(path, points=np.concatenate(frames), frame=np.repeat(np.arange(f), m), poses=np.stack(poses))
    return path


def test_resolution_follows_the_depth():
    assert mapfile.resolution_for(10.5) == 0.5 and mapfile.resolution_for(0) == 0.5
    assert mapfile.resolution_for(200) == 10 and mapfile.resolution_for(1684) == 50
    assert mapfile.resolution_for(45) == 2 and mapfile.resolution_for(3000) == 100


def test_inputs_expand_folders_and_datalists_once_each(tmp_path):
    a, b = tmp_path / "a.xtf", tmp_path / "sub" / "b.all"
    b.parent.mkdir()
    a.write_bytes(b"x")
    b.write_bytes(b"y")
    (tmp_path / "sub" / "notes.md").write_text("not a survey file")
    lst = tmp_path / "survey.datalist"
    lst.write_text(f"# lines of the survey\n{a.name} 261 1.0\nsub   # the folder\n{a}\n")
    assert mapfile.expand_inputs([lst]) == [a, b]
    assert mapfile.expand_inputs([tmp_path / "sub", a]) == [b, a]
    with pytest.raises(FileNotFoundError, match="does not exist"):
        mapfile.expand_inputs([tmp_path / "nope.xtf"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no sonar"):
        mapfile.expand_inputs([tmp_path / "empty"])
    (tmp_path / "blank.txt").write_text("# nothing\n")
    with pytest.raises(ValueError, match="lists no file"):
        mapfile.expand_inputs([tmp_path / "blank.txt"])


def test_grid_covers_the_extent_as_a_rectangle_on_the_cell_multiples():
    g = gridding.Grid.covering((10.2, 30.7, -5.1, 4.9), 0.5, margin_m=1.0)
    assert g.x0_m == -6.5 and g.y0_m == 9.0 and (g.nx, g.ny) == (25, 46)
    cells = g.cell_of(np.array([-6.5, -6.49, 5.9, 100.0]), np.array([9.0, 9.6, 31.7, 10.0]))
    np.testing.assert_array_equal(cells, [0, g.nx, 45 * g.nx + 24, -1])
    assert np.allclose(g.x[:2], [-6.25, -5.75]) and np.allclose(g.y[-1], 9.0 + 45.5 * 0.5)


def test_cell_rule_measured_first_median_gate_and_standard_error():
    g = gridding.Grid(0.0, 0.0, 1.0, 3, 1)
    # cell 0: 4 soundings (dense) and a far reconstructed point: the reconstruction is ignored;
    # cell 1: one sounding and three reconstructed points, one of them an outlier: pooled, gated;
    # cell 2: reconstruction alone
    cells = np.array([0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2])
    depth = np.array([10.0, 10.02, 9.98, 10.0, 12.0, 20.0, 20.1, 19.9, 25.0, 30.0, 30.2])
    var = np.full(len(cells), 1e-4)
    meas = np.array([1, 1, 1, 1, 0, 1, 0, 0, 0, 0, 0], bool)
    lay = gridding.grid_cells(g, cells, depth, var, meas)
    np.testing.assert_allclose(lay.depth[0], [10.0, 20.0, 30.1])
    np.testing.assert_array_equal(lay.hits[0], [4, 3, 2])
    np.testing.assert_array_equal(lay.measured[0], [4, 1, 0])
    np.testing.assert_array_equal(lay.reconstructed[0], [0, 2, 2])
    np.testing.assert_array_equal(lay.rejected[0], [0, 1, 0])
    s2 = np.var([10.0, 10.02, 9.98, 10.0], ddof=1)
    np.testing.assert_allclose(lay.depth_std[0, 0], np.sqrt(s2 / 4))
    # one point: its own std is the standard error; a point within its own std is never gated
    one = gridding.grid_cells(g, np.array([0, 1, 1]), np.array([5.0, 7.0, 7.5]), np.array([0.04, 0.09, 0.09]),
                              np.ones(3, bool))
    np.testing.assert_allclose(one.depth_std[0, 0], 0.2)
    assert one.hits[0, 1] == 2 and np.isnan(one.depth[0, 2])
    keep = gridding.gate_reconstruction(np.array([-0.5, 9.0, 10.5, 11.4, 11.6]), np.full(5, 0.2), (10.0, 10.8))
    np.testing.assert_array_equal(keep, [False, False, True, True, False])


def test_the_navigation_map_still_weights_the_low_variance_measurement_more():
    cfg = PTMConfig(x0_m=0, y0_m=0, size_m=4, resolution_m=1, occupancy_backend="none")
    z, s2 = np.array([10.0, 10.6]), np.array([0.01, 1.0])
    tmap = TerrainMap(cfg)
    tmap.update(np.column_stack([[1.5, 1.5], [2.5, 2.5], z]), np.eye(4), s2)
    want = (s2[1] * z[0] + s2[0] * z[1]) / (s2[0] + s2[1])
    np.testing.assert_allclose(tmap.layers()["depth"][1, 2], want, rtol=1e-12)


def test_raw_map_of_local_frames_writes_cf_netcdf_and_refuses_georeferenced_formats(tmp_path, capsys):
    src = _survey_npz(tmp_path / "survey.npz")
    out = tmp_path / "map.nc"
    assert cli.main(["map", "--input", str(src), "--checkpoint", "none", "--output", str(out),
                     "--resolution", "0.5", "--cloud", str(tmp_path / "pts.ply")]) == 0
    ds = xr.open_dataset(out)
    assert ds.attrs["Conventions"] == "CF-1.8" and ds.attrs["method"] == "raw" and "crs" not in ds
    assert ds["depth"].dims == ("y", "x") and ds.x.attrs["axis"] == "X" and ds.y.attrs["axis"] == "Y"
    assert "standard_name" not in ds["depth"].attrs  # local frames have no sea surface
    gy = np.broadcast_to(ds.y.values[:, None], ds["depth"].shape)
    err = ds["depth"].values - (40 + 0.1 * gy)
    assert np.nanmedian(np.abs(err)) < 0.05
    assert int(ds["measured"].sum()) == 1200 and sorted(p.name for p in tmp_path.iterdir()) == [
        "map.nc", "pts.ply", "survey.npz"]  # no parts folder, no temporary left
    for bad, match in (("m.tif", "needs a CRS"), ("m.bag", "needs a CRS")):
        assert cli.main(["map", "--input", str(src), "--checkpoint", "none", "--output", str(tmp_path / bad)]) == 2
        assert match in capsys.readouterr().err
    assert cli.main(["map", "--input", str(src), "--checkpoint", "none", "--output", str(out), "--format",
                     "geotiff"]) == 2
    assert "by its suffix" in capsys.readouterr().err


def test_the_real_xtf_raw_map_is_in_utm_with_a_known_sounding_in_its_cell(tmp_path):
    import pyproj

    from studyutils.io import readers
    from studyutils.io.crs import GridProjection

    path = _real("r2sonic_xtf")
    out = {fmt: tmp_path / f"raw.{fmt}" for fmt in ("nc", "tif", "bag")}
    for dest in out.values():
        assert cli.main(["map", "--input", str(path), "--method", "raw", "--output", str(dest)]) == 0
    ds = xr.open_dataset(out["nc"])
    assert ds["crs"].attrs["epsg_code"] == "EPSG:32610" and ds["depth"].attrs["grid_mapping"] == "crs"
    assert ds["depth"].attrs["standard_name"] == "sea_floor_depth_below_sea_surface"
    assert ds["depth_std"].attrs["standard_name"].endswith("standard_error")
    # a known sounding: project it independently (pyproj, the swath's own heading and offsets)
    sw = readers.read(path)
    proj = GridProjection(pyproj.CRS.from_epsg(32610))
    ned = sw.georeference(proj, origin_ne=(0.0, 0.0))  # absolute northing, easting
    ok = sw.valid & np.isfinite(ned).all(axis=2)
    lay = ds["measured"].values
    single = np.argwhere(lay == 1)
    assert len(single) > 0
    r, c = single[len(single) // 2]
    e, n = float(ds.x[c]), float(ds.y[r])
    pts = ned[ok]
    inside = (np.abs(pts[:, 1] - e) <= 0.25) & (np.abs(pts[:, 0] - n) <= 0.25)
    assert inside.sum() == 1
    sounding = pts[inside][0]
    np.testing.assert_allclose(float(ds["depth"][r, c]), sounding[2], atol=1e-4)
    # the same sounding through GDAL: each raster's CRS, geotransform and the cell it lands in
    lat, lon = sw.position[0, 0], sw.position[0, 1]
    e0, n0 = pyproj.Transformer.from_crs(4326, 32610, always_xy=True).transform(lon, lat)
    assert abs(e0 - sw.georeference(proj, origin_ne=(0.0, 0.0))[0, 0, 1]) < 40  # the ship is near its soundings
    for fmt, name in (("nc", f"netcdf:{out['nc']}:depth"), ("tif", str(out["tif"])), ("bag", str(out["bag"]))):
        with rasterio.open(name) as src:
            epsg = src.crs.to_epsg() or pyproj.CRS(src.crs.to_wkt()).sub_crs_list[0].to_epsg()
            assert epsg == 32610, fmt
            assert src.transform.a == 0.5 and src.transform.e == -0.5, fmt
            assert src.transform.c == pytest.approx(float(ds.x[0]) - 0.25) and \
                src.transform.f == pytest.approx(float(ds.y[-1]) + 0.25), fmt
            row, col = src.index(sounding[1], sounding[0])
            value = float(src.read(1)[row, col])
            want = -sounding[2] if fmt == "bag" else sounding[2]  # BAG: elevation positive up
            assert value == pytest.approx(want, abs=1e-3), fmt


@pytest.mark.slow
@pytest.mark.skipif(not FULL.is_file(), reason="the full checkpoint is not shipped")
@pytest.mark.parametrize("name", ["r2sonic_xtf", "noaa_em302_gsf", "belgica_em2040_all"])
def test_the_default_map_of_each_real_file_agrees_with_its_raw_map(name, tmp_path):
    path = _real(name)
    maps = {}
    for method in ("raw", "diffusion"):
        dest = tmp_path / f"{method}.nc"
        argv = ["map", "--input", str(path), "--output", str(dest), "--method", method]
        assert cli.main(argv + ([] if method == "raw" else ["--checkpoint", str(FULL)])) == 0
        maps[method] = xr.open_dataset(dest)
    raw, rec = maps["raw"]["depth"], maps["diffusion"]["depth"]
    raw, rec = xr.align(raw, rec, join="outer")
    both = np.isfinite(raw.values) & np.isfinite(rec.values)
    diff = np.abs(raw.values - rec.values)[both]
    depth = float(np.nanmedian(raw.values))
    assert np.median(diff) <= max(0.10, 1e-3 * depth)
    assert np.percentile(diff, 99) <= max(0.5, 5e-3 * depth)
    assert np.isfinite(rec.values).sum() >= np.isfinite(raw.values).sum()
    assert np.nanmin(rec.values) > 0  # nothing above the sea surface


@needs_ckpt
def test_scale_two_and_point_outputs_with_the_crs(tmp_path):
    import laspy

    path = _real("belgica_em2040_all")
    out, cloud = tmp_path / "m.nc", tmp_path / "m.laz"
    assert cli.main(["map", "--input", str(path), "--checkpoint", str(CKPT), "--output", str(out), "--scale", "2",
                     "--cloud", str(cloud), "--samples", "2"]) == 0
    ds = xr.open_dataset(out)
    assert ds.attrs["samples"] == 2 and np.isfinite(ds["depth"].values).sum() > 100
    las = laspy.read(cloud)
    assert las.header.parse_crs().to_epsg() == 32631
    assert -20 < float(np.median(las.z)) < -10  # z up: the ~15 m seabed is at about -15 m
    assert 0 < int(np.sum(las.measured)) < len(las.points)  # soundings and reconstructed points, flagged
    rec = tmp_path / "r.las"
    assert cli.main(["reconstruct", "--input", str(path), "--checkpoint", str(CKPT), "--output", str(rec)]) == 0
    assert laspy.read(rec).header.parse_crs().to_epsg() == 32631


def _survey_of_copies(tmp_path, n):
    folder = tmp_path / "lines"
    folder.mkdir()
    src = _real("belgica_em2040_all")
    for i in range(n):
        shutil.copy(src, folder / f"line{i}.all")
    return folder


def _layers(path):
    ds = xr.open_dataset(path)
    return {k: ds[k].values for k in ("depth", "depth_std", "hits", "measured", "reconstructed", "occupancy")
            if k in ds}


@needs_ckpt
def test_an_interrupted_map_resumes_and_ends_equal(tmp_path, monkeypatch, capsys):
    folder = _survey_of_copies(tmp_path, 2)
    argv = ["map", "--input", str(folder), "--checkpoint", str(CKPT)]
    assert cli.main(argv + ["--output", str(tmp_path / "whole.nc")]) == 0
    calls = {"n": 0}
    real = mapfile._reconstruct_one

    def stop_at_third(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(mapfile, "_reconstruct_one", stop_at_third)
    out = tmp_path / "resumed.nc"
    assert cli.main(argv + ["--output", str(out)]) == 130
    err = capsys.readouterr().err
    said = [line for line in err.splitlines() if line.startswith("interrupted")]
    assert len(said) == 1 and said[0].startswith("interrupted: 2 of 4 frame(s)") and "Traceback" not in err
    assert not out.exists()
    monkeypatch.setattr(mapfile, "_reconstruct_one", real)
    assert cli.main(argv + ["--output", str(out)]) == 0
    assert "resuming: 2 finished frame(s)" in capsys.readouterr().out
    assert not (tmp_path / "resumed.nc.parts").exists()
    a, b = _layers(tmp_path / "whole.nc"), _layers(out)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    # parts of another run are not reused
    parts = mapfile.Parts(tmp_path / "p", {"key": "one"})
    assert parts.count() == 0
    with pytest.raises(ValueError, match="other inputs or settings"):
        mapfile.Parts(tmp_path / "p", {"key": "two"})


@pytest.mark.slow
@needs_ckpt
def test_files_on_dask_workers_give_the_serial_mosaic(tmp_path):
    pytest.importorskip("dask.distributed")
    folder = _survey_of_copies(tmp_path, 2)
    argv = ["map", "--input", str(folder), "--checkpoint", str(CKPT), "--occupancy", "octomap"]
    assert cli.main(argv + ["--output", str(tmp_path / "serial.nc")]) == 0
    assert cli.main(argv + ["--output", str(tmp_path / "dask.nc"), "--workers", "2"]) == 0
    a, b = _layers(tmp_path / "serial.nc"), _layers(tmp_path / "dask.nc")
    assert "occupancy" in a and np.isfinite(a["occupancy"]).any()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_size_checks_run_before_any_work(tmp_path, capsys, monkeypatch):
    # two real files on two continents: one grid would span thousands of km
    called = []
    monkeypatch.setattr(mapfile, "_reconstruct_one", lambda *a, **k: called.append(1))
    lst = tmp_path / "survey.txt"
    lst.write_text(f"{_real('r2sonic_xtf')}\n{_real('belgica_em2040_all')}\n")
    assert cli.main(["map", "--input", str(lst), "--checkpoint", "none", "--output", str(tmp_path / "m.nc")]) == 2
    assert "coarser --resolution" in capsys.readouterr().err and not called
    npz = _survey_npz(tmp_path / "f.npz")
    assert cli.main(["map", "--input", str(npz), str(_real("belgica_em2040_all")), "--checkpoint", "none",
                     "--output", str(tmp_path / "m.nc")]) == 2
    assert "mixes sonar files" in capsys.readouterr().err


@needs_ckpt
def test_the_cuda_path_runs_where_a_gpu_is_present(tmp_path, capsys):
    import torch

    path = _real("belgica_em2040_all")
    argv = ["map", "--input", str(path), "--checkpoint", str(CKPT)]
    if not torch.cuda.is_available():
        assert cli.main(argv + ["--output", str(tmp_path / "g.nc"), "--device", "cuda"]) == 2
        assert "torch sees no CUDA GPU" in capsys.readouterr().err and not (tmp_path / "g.nc").exists()
        return
    assert cli.main(argv + ["--output", str(tmp_path / "c.nc")]) == 0
    assert cli.main(argv + ["--output", str(tmp_path / "g.nc"), "--device", "cuda"]) == 0
    a, b = _layers(tmp_path / "c.nc"), _layers(tmp_path / "g.nc")
    np.testing.assert_array_equal(a["measured"], b["measured"])  # the soundings do not depend on the device
    both = np.isfinite(a["depth"]) & np.isfinite(b["depth"])
    assert np.nanmedian(np.abs(a["depth"] - b["depth"])[both]) < 0.05
