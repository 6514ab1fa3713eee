"""Grid and point-cloud writers (studyutils.io.rasters): GeoTIFF, BAG, LAS/LAZ, PLY + .prj."""

import numpy as np
import pyproj
import pytest
import xarray as xr

from studyutils.io import rasters

EPSG = 32610  # WGS 84 / UTM zone 10N
NX, NY, CELL = 7, 5, 0.5
X0, Y0 = 552000.25, 4182000.25  # centre of the south-west cell
NAN_CELLS = [(0, 0), (2, 3), (4, 6)]  # (j, i) = (row from the south, column)


def make_grid(with_crs=True) -> xr.Dataset:
    x = X0 + CELL * np.arange(NX)
    y = Y0 + CELL * np.arange(NY)
    j, i = np.meshgrid(np.arange(NY), np.arange(NX), indexing="ij")
    depth = (20.0 + 1.0 * j + 0.1 * i).astype(np.float32)
    std = (0.05 + 0.01 * j + 0.001 * i).astype(np.float32)
    hits = (1 + j + i).astype(np.int32)
    for jj, ii in NAN_CELLS:
        depth[jj, ii] = std[jj, ii] = np.nan
        hits[jj, ii] = 0
    ds = xr.Dataset(
        {"depth": (("y", "x"), depth, {"long_name": "depth below the sea surface", "units": "m"}),
         "depth_std": (("y", "x"), std, {"units": "m"}),
         "hits": (("y", "x"), hits)},
        coords={"x": ("x", x, {"standard_name": "projection_x_coordinate"}),
                "y": ("y", y, {"standard_name": "projection_y_coordinate"})})
    if with_crs:
        ds["crs"] = xr.Variable((), 0, pyproj.CRS.from_epsg(EPSG).to_cf())
        ds["depth"].attrs["grid_mapping"] = "crs"
    return ds


def sounding(j, i):
    """An easting/northing inside cell (j, i), off its centre, and the cell's values."""
    ds = make_grid()
    e = float(ds.x[i]) + 0.1
    n = float(ds.y[j]) - 0.15
    return e, n, float(ds.depth[j, i]), float(ds.depth_std[j, i])


def check_transform(src):
    t = src.transform
    assert t.a == pytest.approx(CELL) and t.e == pytest.approx(-CELL)
    assert t.b == 0 and t.d == 0
    assert t.c == pytest.approx(X0 - CELL / 2)  # west edge of the north-west cell
    assert t.f == pytest.approx(Y0 + (NY - 1) * CELL + CELL / 2)  # its north edge
    assert (src.width, src.height) == (NX, NY)


def test_crs_of():
    assert rasters.crs_of(make_grid()).to_epsg() == EPSG
    assert rasters.crs_of(make_grid(with_crs=False)) is None
    assert rasters.RASTER_FORMATS == ("netcdf", "geotiff", "bag")
    assert rasters.POINT_SUFFIXES == (".las", ".laz", ".ply")


def test_geotiff(tmp_path):
    import rasterio

    out = rasters.write_geotiff(make_grid(), tmp_path / "map.tif")
    assert out == tmp_path / "map.tif" and [p.name for p in tmp_path.iterdir()] == ["map.tif"]
    with rasterio.open(out) as src:
        assert src.crs.to_epsg() == EPSG
        check_transform(src)
        assert src.count == 3 and set(src.dtypes) == {"float32"}
        assert src.descriptions == ("depth", "depth_std", "hits")
        assert src.tags()["depth_positive"] == "down"
        assert src.tags(1)["description"] == "depth below the sea surface"
        assert src.compression.name.lower() == "deflate"
        assert all(np.isnan(v) for v in src.nodatavals)
        depth, std, hits = src.read()
        for j, i in [(1, 2), (4, 0), (0, 6), (3, 5)]:
            e, n, d, s = sounding(j, i)
            row, col = src.index(e, n)
            assert (row, col) == (NY - 1 - j, i)
            assert depth[row, col] == pytest.approx(d) and d > 0  # positive down
            assert std[row, col] == pytest.approx(s)
            assert hits[row, col] == 1 + j + i
        for j, i in NAN_CELLS:
            row, col = src.index(*sounding(j, i)[:2])
            assert np.isnan(depth[row, col]) and np.isnan(std[row, col])
            assert hits[row, col] == 0  # zero hits are kept, not nodata
        assert np.isnan(depth).sum() == len(NAN_CELLS)


def test_bag(tmp_path):
    import rasterio

    out = rasters.write_bag(make_grid(), tmp_path / "map.bag")
    assert [p.name for p in tmp_path.iterdir()] == ["map.bag"]
    with rasterio.open(out, driver="BAG") as src:
        assert src.driver == "BAG"
        # GDAL reports a compound CRS (horizontal + unknown vertical datum)
        crs = pyproj.CRS.from_wkt(src.crs.to_wkt())
        horizontal = crs.sub_crs_list[0] if crs.is_compound else crs
        assert horizontal.to_epsg() == EPSG
        check_transform(src)
        assert src.count == 2
        assert src.nodatavals == (rasters.BAG_NODATA, rasters.BAG_NODATA)
        elevation, uncertainty = src.read(1), src.read(2)
        for j, i in [(1, 2), (4, 0), (0, 6), (3, 5)]:
            e, n, d, s = sounding(j, i)
            row, col = src.index(e, n)
            assert (row, col) == (NY - 1 - j, i)
            assert elevation[row, col] == pytest.approx(-d) and elevation[row, col] < 0  # up
            assert uncertainty[row, col] == pytest.approx(s)
        for j, i in NAN_CELLS:
            row, col = src.index(*sounding(j, i)[:2])
            assert elevation[row, col] == rasters.BAG_NODATA
            assert uncertainty[row, col] == rasters.BAG_NODATA
        assert (elevation == rasters.BAG_NODATA).sum() == len(NAN_CELLS)


def cloud(n=50, seed=0):
    rng = np.random.default_rng(seed)
    pts = np.column_stack([552000 + rng.uniform(0, 30, n), 4182000 + rng.uniform(0, 30, n),
                           rng.uniform(10, 40, n)])
    return pts, rng.uniform(0.001, 0.1, n)


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las(tmp_path, suffix):
    import laspy

    pts, var = cloud()
    out = rasters.write_points(tmp_path / f"pts{suffix}", pts, crs=EPSG, variance=var)
    assert [p.name for p in tmp_path.iterdir()] == [f"pts{suffix}"]
    las = laspy.read(out)
    assert las.header.point_format.id == 6
    assert las.header.parse_crs().to_epsg() == EPSG
    assert np.abs(np.asarray(las.x) - pts[:, 0]).max() <= 1e-3
    assert np.abs(np.asarray(las.y) - pts[:, 1]).max() <= 1e-3
    assert np.abs(np.asarray(las.z) + pts[:, 2]).max() <= 1e-3  # z up = -depth
    assert "variance" in las.point_format.extra_dimension_names
    np.testing.assert_allclose(las.variance, var.astype(np.float32))
    if suffix == ".laz":
        with laspy.open(out) as reader:
            assert reader.header.are_points_compressed


def test_las_without_variance(tmp_path):
    import laspy

    pts, _ = cloud(5)
    las = laspy.read(rasters.write_points(tmp_path / "pts.las", pts, crs=pyproj.CRS.from_epsg(EPSG)))
    assert list(las.point_format.extra_dimension_names) == []
    assert len(las.points) == 5


def test_ply(tmp_path):
    import open3d as o3d

    pts, var = cloud()
    out = rasters.write_points(tmp_path / "pts.ply", pts, crs=EPSG, variance=var)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pts.ply", "pts.prj"]
    pc = o3d.t.io.read_point_cloud(str(out))
    xyz = pc.point.positions.numpy()
    np.testing.assert_allclose(xyz[:, :2], pts[:, :2])
    np.testing.assert_allclose(xyz[:, 2], -pts[:, 2])  # z up
    np.testing.assert_allclose(pc.point["variance"].numpy()[:, 0], var.astype(np.float32))
    assert pyproj.CRS.from_wkt((tmp_path / "pts.prj").read_text()).to_epsg() == EPSG


def test_ply_without_crs_has_no_prj(tmp_path):
    pts, _ = cloud(5)
    rasters.write_points(tmp_path / "pts.ply", pts)
    assert [p.name for p in tmp_path.iterdir()] == ["pts.ply"]


@pytest.mark.parametrize("write, name", [(rasters.write_geotiff, "map.tif"), (rasters.write_bag, "map.bag")])
def test_grid_without_crs(tmp_path, write, name):
    with pytest.raises(ValueError, match="has no CRS: give it a CRS"):
        write(make_grid(with_crs=False), tmp_path / name)
    assert list(tmp_path.iterdir()) == []


def test_las_without_crs(tmp_path):
    pts, _ = cloud(5)
    for suffix in (".las", ".laz"):
        with pytest.raises(ValueError, match="has no CRS: give one"):
            rasters.write_points(tmp_path / f"pts{suffix}", pts)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("points, variance, match", [
    (np.zeros((0, 3)), None, "non-empty"),
    (np.zeros((4, 2)), None, r"\(N, 3\)"),
    (np.array([[1.0, 2.0, np.nan]]), None, "NaN"),
    (np.ones((3, 3)), np.ones(2), "variance must have shape"),
    (np.ones((3, 3)), np.array([1.0, np.nan, 1.0]), "variances hold NaN"),
])
def test_bad_points(tmp_path, points, variance, match):
    for suffix in rasters.POINT_SUFFIXES:
        with pytest.raises(ValueError, match=match):
            rasters.write_points(tmp_path / f"pts{suffix}", points, crs=EPSG, variance=variance)
    assert list(tmp_path.iterdir()) == []


def test_bad_suffix(tmp_path):
    with pytest.raises(ValueError, match=r"one of \.las, \.laz, \.ply"):
        rasters.write_points(tmp_path / "pts.xyz", np.ones((3, 3)), crs=EPSG)
    assert list(tmp_path.iterdir()) == []


def test_failing_writes_leave_nothing(tmp_path, monkeypatch):
    import laspy
    import rasterio.shutil

    from studyutils.io import frames

    def partial_then_fail(dest):
        def fail(*args, **kwargs):
            (tmp_path / "written").write_text(str(dest(args)))
            dest(args).write_bytes(b"partial")
            raise OSError("disk full")
        return fail

    pts, var = cloud(5)
    monkeypatch.setattr(laspy.LasData, "write", partial_then_fail(lambda a: a[1]))
    monkeypatch.setattr(frames, "write_cloud", partial_then_fail(lambda a: a[0]))
    monkeypatch.setattr(rasterio.shutil, "copy", partial_then_fail(lambda a: a[1]))
    for call in (lambda: rasters.write_points(tmp_path / "pts.laz", pts, crs=EPSG, variance=var),
                 lambda: rasters.write_points(tmp_path / "pts.ply", pts, crs=EPSG, variance=var),
                 lambda: rasters.write_bag(make_grid(), tmp_path / "map.bag")):
        with pytest.raises(OSError, match="disk full"):
            call()
        written = tmp_path / "written"
        assert ".partial-" in written.read_text()  # the failure hit the temporary file
        written.unlink()
        assert list(tmp_path.iterdir()) == []  # no partial file, no orphan .prj
