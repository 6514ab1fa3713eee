"""Terrain-map grids and point clouds out, in the files hydrographic tools read.

The grid is the ``xarray.Dataset`` of a survey map: dims ``("y", "x")``, ``x`` / ``y`` the
easting / northing of the cell centres (metres, ascending, regular steps), ``depth`` (m,
positive DOWN, NaN = no data), ``depth_std`` (m), ``hits`` (observations per cell) and a scalar
grid-mapping variable ``crs`` holding :meth:`pyproj.CRS.to_cf` attributes (read by
:func:`crs_of`). Without ``crs`` the grid is in local metres and the georeferenced formats
(GeoTIFF, BAG, LAS/LAZ) refuse it.

- :func:`write_geotiff`: one north-up, deflate-compressed GeoTIFF with three float32 bands
  ``depth`` (positive down, tag ``depth_positive=down``), ``depth_std`` and ``hits``, NaN nodata.
- :func:`write_bag`: a Bathymetry Attributed Grid (GDAL's BAG driver): band 1 elevation positive
  UP (``-depth``), band 2 uncertainty (``depth_std``), nodata 1e6.
- :func:`write_points`: an (N, 3) cloud of (easting, northing, depth down) as LAS/LAZ (z up,
  1 mm scale, CRS as a WKT VLR, optional ``variance`` extra dimension) or PLY (z up, optional
  ``variance`` vertex property, CRS in an ESRI-style ``.prj`` beside it).

netCDF, the third of :data:`RASTER_FORMATS`, is written by :func:`studyutils.nav.mapfile.write_map`.
Every writer writes to a temporary name beside the destination and renames it at the end
(:func:`~studyutils.study.paths.atomic_path`): an error leaves no partial file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from studyutils.io import frames
from studyutils.study.paths import atomic_path

RASTER_FORMATS = ("netcdf", "geotiff", "bag")
"""The grid formats the study writes (netCDF by :func:`studyutils.nav.mapfile.write_map`)."""

POINT_SUFFIXES = (".las", ".laz", ".ply")
"""The suffixes :func:`write_points` accepts."""

GRID_BANDS = ("depth", "depth_std", "hits")
"""The grid variables written as raster bands, in band order."""

BAG_NODATA = 1.0e6
"""The no-data value of BAG elevation and uncertainty (the format's convention)."""

LAS_SCALE_M = 0.001
"""LAS/LAZ coordinate resolution (1 mm)."""

_NO_CRS_HINT = ("give it a CRS: ds['crs'] = xr.Variable((), 0, pyproj.CRS.from_epsg(EPSG).to_cf()) "
                "and ds['depth'].attrs['grid_mapping'] = 'crs'")


def crs_of(ds):
    """The coordinate reference system of a grid, or None for local metres.

    Parameters
    ----------
    ds : xarray.Dataset
        The grid; its CRS is the variable named by ``depth.attrs["grid_mapping"]`` (default
        ``crs``), with :meth:`pyproj.CRS.to_cf` attributes.

    Returns
    -------
    pyproj.CRS or None
        None when the grid has no grid-mapping variable.
    """
    import pyproj

    name = ds["depth"].attrs.get("grid_mapping", "crs") if "depth" in ds else "crs"
    if name not in ds.variables:
        return None
    attrs = ds[name].attrs
    if "crs_wkt" in attrs:
        return pyproj.CRS.from_wkt(attrs["crs_wkt"])
    return pyproj.CRS.from_cf(attrs)


def _require_crs(ds, dest: Path):
    crs = crs_of(ds)
    if crs is None:
        raise ValueError(f"{dest}: the grid has no CRS: {_NO_CRS_HINT}")
    return crs


def _grid_geometry(ds, dest: Path) -> tuple[float, float, float, float]:
    """(west, north, dx, dy) of a grid: the outer corner of its north-west cell and the cell
    size; checks the dims and that x and y are ascending with regular steps."""
    missing = [name for name in GRID_BANDS if name not in ds]
    if missing:
        raise ValueError(f"{dest}: the grid lacks {', '.join(missing)}")
    if ds["depth"].dims != ("y", "x"):
        raise ValueError(f"{dest}: depth must have dims ('y', 'x'), got {ds['depth'].dims}")
    steps = []
    for dim in ("x", "y"):
        c = np.asarray(ds[dim].values, dtype=np.float64)
        d = np.diff(c)
        if len(c) < 2 or not (d > 0).all() or not np.allclose(d, d[0], rtol=1e-6, atol=0):
            raise ValueError(f"{dest}: coordinate {dim} must be ascending with a regular step (at least 2 cells)")
        steps.append(float(d[0]))
    dx, dy = steps
    x, y = ds["x"].values, ds["y"].values
    return float(x[0]) - dx / 2, float(y[-1]) + dy / 2, dx, dy


def write_geotiff(ds, path) -> Path:
    """Write the grid as one GeoTIFF through rioxarray.

    Parameters
    ----------
    ds : xarray.Dataset
        The grid (see the module docstring); it must have a CRS.
    path : str or Path
        Destination (``.tif``).

    Returns
    -------
    Path
        ``path``. Bands 1-3 are ``depth`` (m, positive down), ``depth_std`` (m) and ``hits``,
        all float32 with NaN nodata (``hits`` keeps its zeros); band descriptions are the
        variable names, each band's ``description`` tag its ``long_name`` and ``units`` its
        units. North-up (negative y step), deflate-compressed, dataset tag
        ``depth_positive=down``.

    Raises
    ------
    ValueError
        No CRS, missing variables, or irregular coordinates.
    """
    import rioxarray  # noqa: F401  (registers the .rio accessor)
    import xarray as xr

    dest = Path(path)
    crs = _require_crs(ds, dest)
    _grid_geometry(ds, dest)
    bands = {}
    for name in GRID_BANDS:
        src = ds[name]
        attrs = {"long_name": name}  # rioxarray takes the band description from long_name
        for key, tag in (("long_name", "description"), ("units", "units")):
            if key in src.attrs:
                attrs[tag] = str(src.attrs[key])
        bands[name] = xr.DataArray(src.values.astype(np.float32), dims=("y", "x"), attrs=attrs)
    out = xr.Dataset(bands, coords={"x": ds["x"].values, "y": ds["y"].values})
    out = out.isel(y=slice(None, None, -1))  # north-up: first row is the northernmost
    for name in GRID_BANDS:
        out[name] = out[name].rio.write_nodata(np.float32(np.nan))
    out = out.rio.set_spatial_dims(x_dim="x", y_dim="y").rio.write_crs(crs.to_wkt())
    with atomic_path(dest) as tmp:
        out.rio.to_raster(tmp, driver="GTiff", dtype="float32", compress="DEFLATE",
                          tags={"depth_positive": "down"})
    return dest


def write_bag(ds, path) -> Path:
    """Write the grid as a Bathymetry Attributed Grid (BAG) through GDAL's BAG driver.

    Parameters
    ----------
    ds : xarray.Dataset
        The grid (see the module docstring); it must have a CRS.
    path : str or Path
        Destination (``.bag``).

    Returns
    -------
    Path
        ``path``. Band 1 is elevation positive UP (``-depth``), band 2 uncertainty
        (``depth_std``), both float32 with nodata :data:`BAG_NODATA`; north-up, the CRS in the
        file's metadata. GDAL reads the CRS back as a compound CRS whose vertical part is
        unknown (the grid has no vertical datum); its horizontal part is the grid's CRS.

    Raises
    ------
    ValueError
        No CRS, missing variables, or irregular coordinates.
    """
    import rasterio
    import rasterio.shutil
    from affine import Affine
    from rasterio.io import MemoryFile

    dest = Path(path)
    crs = _require_crs(ds, dest)
    west, north, dx, dy = _grid_geometry(ds, dest)
    depth = np.asarray(ds["depth"].values, dtype=np.float32)[::-1]
    std = np.asarray(ds["depth_std"].values, dtype=np.float32)[::-1]
    bad = ~np.isfinite(depth)
    elevation = np.where(bad, BAG_NODATA, -depth).astype(np.float32)
    uncertainty = np.where(bad | ~np.isfinite(std), BAG_NODATA, std).astype(np.float32)
    profile = dict(driver="GTiff", width=depth.shape[1], height=depth.shape[0], count=2,
                   dtype="float32", crs=rasterio.crs.CRS.from_wkt(crs.to_wkt()),
                   transform=Affine(dx, 0.0, west, 0.0, -dy, north), nodata=BAG_NODATA)
    # the BAG driver creates files by CreateCopy: stage the two bands in memory first
    with MemoryFile() as mem:
        with mem.open(**profile) as stage:
            stage.write(elevation, 1)
            stage.write(uncertainty, 2)
        with mem.open() as stage, atomic_path(dest) as tmp:
            rasterio.shutil.copy(stage, tmp, driver="BAG")
    return dest


def _as_points(points, variance, dest: Path) -> tuple[np.ndarray, np.ndarray | None]:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"{dest}: points must be a non-empty (N, 3) array, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError(f"{dest}: the points hold NaN or inf")
    if variance is None:
        return pts, None
    var = np.asarray(variance, dtype=np.float32)
    if var.shape != (len(pts),):
        raise ValueError(f"{dest}: variance must have shape ({len(pts)},), got {var.shape}")
    if not np.isfinite(var).all():
        raise ValueError(f"{dest}: the variances hold NaN or inf")
    return pts, var


def write_points(path, points, crs=None, variance=None, measured=None) -> Path:
    """Write a georeferenced point cloud as LAS, LAZ or PLY, chosen by the suffix.

    Parameters
    ----------
    path : str or Path
        Destination; the suffix must be one of :data:`POINT_SUFFIXES`.
    points : array_like, shape (N, 3)
        (easting, northing, depth positive DOWN), metres. Written with z UP (``-depth``).
    crs : pyproj.CRS or str or int, optional
        Anything :meth:`pyproj.CRS.from_user_input` takes. Required for LAS/LAZ; for PLY it goes
        into ``name.prj`` (ESRI WKT) beside ``name.ply``.
    variance : array_like, shape (N,), optional
        Per-point depth variance (m^2): a float32 extra dimension ``variance`` in LAS/LAZ, a
        float32 vertex property ``variance`` in PLY.
    measured : array_like of bool, shape (N,), optional
        LAS/LAZ only: a uint8 extra dimension ``measured`` (1 for a sonar sounding, 0 for a
        reconstructed point).

    Returns
    -------
    Path
        ``path``. LAS/LAZ are version 1.4, point format 6, 1 mm scale, the CRS as a WKT VLR.

    Raises
    ------
    ValueError
        A bad suffix, empty / non-finite / wrongly shaped points or variances, or LAS/LAZ
        without a CRS.
    """
    import pyproj

    dest = Path(path)
    suffix = dest.suffix.lower()
    if suffix not in POINT_SUFFIXES:
        raise ValueError(f"{dest}: the suffix must be one of {', '.join(POINT_SUFFIXES)}")
    pts, var = _as_points(points, variance, dest)
    if measured is not None:
        measured = np.asarray(measured, dtype=bool)
        if measured.shape != (len(pts),):
            raise ValueError(f"{dest}: measured must be ({len(pts)},), got {measured.shape}")
    crs = None if crs is None else pyproj.CRS.from_user_input(crs)
    up = pts * np.array([1.0, 1.0, -1.0])
    if suffix == ".ply":
        return _write_ply(dest, up, crs, var)
    if crs is None:
        raise ValueError(f"{dest}: the point cloud has no CRS: give one (crs=EPSG code or pyproj.CRS)")
    return _write_las(dest, up, crs, var, measured)


def _write_las(dest: Path, up: np.ndarray, crs, var: np.ndarray | None, measured: np.ndarray | None = None) -> Path:
    import laspy

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.full(3, LAS_SCALE_M)
    header.offsets = np.floor(up.min(axis=0))
    header.add_crs(crs)  # point format >= 6: a WKT VLR and the global-encoding WKT bit
    if var is not None:
        header.add_extra_dim(laspy.ExtraBytesParams(name="variance", type=np.float32,
                                                    description="depth variance m^2"))
    if measured is not None:
        header.add_extra_dim(laspy.ExtraBytesParams(name="measured", type=np.uint8,
                                                    description="1 sounding, 0 reconstructed"))
    las = laspy.LasData(header)
    las.x, las.y, las.z = up[:, 0], up[:, 1], up[:, 2]
    if var is not None:
        las.variance = var
    if measured is not None:
        las.measured = measured.astype(np.uint8)
    with atomic_path(dest) as tmp:
        las.write(tmp, do_compress=dest.suffix.lower() == ".laz")
    return dest


def _write_ply(dest: Path, up: np.ndarray, crs, var: np.ndarray | None) -> Path:
    from pyproj.enums import WktVersion

    if crs is None:
        with atomic_path(dest) as tmp:
            frames.write_cloud(tmp, up, var)
        return dest
    prj = dest.with_suffix(".prj")
    with atomic_path(dest) as tmp, atomic_path(prj) as tmp_prj:
        tmp_prj.write_text((crs.to_wkt(WktVersion.WKT1_ESRI) or crs.to_wkt()) + "\n")
        frames.write_cloud(tmp, up, var)
    return dest
