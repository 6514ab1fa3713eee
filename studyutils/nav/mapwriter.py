"""The survey grid as a file a hydrographer can open: CF-1.8 netCDF, GeoTIFF or BAG.

:func:`to_dataset` turns a :class:`SurveyMap` (what :func:`studyutils.nav.mapfile.survey_map`
computes) into an xarray Dataset: dims ``y`` (northing, rows) and ``x`` (easting, columns) in
the CRS's metres, a grid-mapping variable ``crs`` for sonar files, and the float32 layers
(``depth``, ``depth_std``, ``slope``, ``roughness``, NaN on empty cells) and int32 counts
(``hits``, ``measured``, ``reconstructed``), with the OctoMap backend also ``occupancy``.
:func:`write_map` writes it (format by suffix, :data:`FORMATS`) and the mapped points, both
through temporary names: an error leaves no file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from studyutils.io import rasters
from studyutils.nav import gridding
from studyutils.study.paths import atomic_path


@dataclass
class SurveyMap:
    """A survey's grid and what went into it: ``grid`` (:class:`~studyutils.nav.gridding.Grid`),
    ``layers`` (:class:`~studyutils.nav.gridding.CellLayers`), ``slope`` and ``roughness`` (ny, nx),
    ``occupancy`` (ny, nx) or None, ``cloud`` (N, 3) the mapped points as (easting, northing,
    depth), ``cloud_variance`` (N,) m^2, ``cloud_measured`` (N,) bool (all three None unless kept), ``crs`` (GridProjection or
    None), ``attrs`` (what the file says of the map)."""

    grid: gridding.Grid
    layers: gridding.CellLayers
    slope: np.ndarray
    roughness: np.ndarray
    occupancy: np.ndarray | None
    cloud: np.ndarray | None
    cloud_variance: np.ndarray | None
    cloud_measured: np.ndarray | None
    crs: object
    n_frames: int
    attrs: dict = field(default_factory=dict)


def _crop(smap: SurveyMap) -> tuple[slice, slice]:
    seen = np.isfinite(smap.layers.depth) | (smap.layers.measured > 0)
    rows, cols = np.flatnonzero(seen.any(1)), np.flatnonzero(seen.any(0))
    return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)


def to_dataset(smap: SurveyMap, attrs: dict | None = None, crop: bool = True):
    """The map as an :class:`xarray.Dataset` with CF-1.8 metadata (see the module doc)."""
    import xarray as xr

    grid, lay = smap.grid, smap.layers
    rs, cs = _crop(smap) if crop else (slice(None), slice(None))
    f32 = lambda a: np.asarray(a[rs, cs], dtype=np.float32)  # noqa: E731
    i32 = lambda a: np.asarray(a[rs, cs], dtype=np.int32)  # noqa: E731
    dims = ("y", "x")
    geo = {"grid_mapping": "crs"} if smap.crs is not None else {}
    sea = str(smap.attrs.get("vertical_reference", "")).startswith("the transducer")
    std_name = (lambda name, mod="": {"standard_name": f"{name} {mod}".strip()} if sea else {})  # noqa: E731
    data = {
        "depth": (dims, f32(lay.depth), {**std_name("sea_floor_depth_below_sea_surface"),
                                         "long_name": "seabed depth (robust cell estimate)", "units": "m",
                                         "positive": "down", "ancillary_variables": "depth_std hits",
                                         "comment": f"positive down below {smap.attrs.get('vertical_reference')}",
                                         **geo}),
        "depth_std": (dims, f32(lay.depth_std), {**std_name("sea_floor_depth_below_sea_surface", "standard_error"),
                                                 "long_name": "standard error of the cell's depth", "units": "m",
                                                 **geo}),
        "hits": (dims, i32(lay.hits), {**std_name("sea_floor_depth_below_sea_surface", "number_of_observations"),
                                       "long_name": "points in the cell's estimate (after the outlier gate)",
                                       "units": "1", **geo}),
        "measured": (dims, i32(lay.measured), {"long_name": "sonar soundings in the cell (before the gate)",
                                               "units": "1", **geo}),
        "reconstructed": (dims, i32(lay.reconstructed),
                          {"long_name": "reconstructed points in the cell's estimate", "units": "1", **geo}),
        "slope": (dims, f32(smap.slope), {"long_name": "seabed slope, arctan of the plane-fit gradient over 5 x 5 "
                                                       "cells", "units": "rad", **geo}),
        "roughness": (dims, f32(smap.roughness),
                      {"long_name": "RMS vertical residual of the plane fit over 5 x 5 cells", "units": "m", **geo}),
    }
    if smap.occupancy is not None:
        data["occupancy"] = (dims, f32(smap.occupancy),
                             {"long_name": "OctoMap occupancy probability of the voxel at the cell's depth",
                              "units": "1", "valid_min": np.float32(0.0), "valid_max": np.float32(1.0), **geo})
    what = "in the CRS" if smap.crs is not None else "in the survey's local frame"
    coords = {
        "x": ("x", grid.x[cs], {"long_name": f"easting of the cell centre {what}",
                                "standard_name": "projection_x_coordinate", "units": "m", "axis": "X"}),
        "y": ("y", grid.y[rs], {"long_name": f"northing of the cell centre {what}",
                                "standard_name": "projection_y_coordinate", "units": "m", "axis": "Y"}),
    }
    meta = {"Conventions": "CF-1.8",
            "title": "Survey grid (depth, its standard error, hits, slope, roughness)",
            "source": "studyutils (reproduction of 'Spatial-temporal Diffusion Model for Underwater Scene "
                      "Reconstruction with Application to AUV Navigation')",
            "resolution_m": grid.resolution_m}
    for key, value in {**smap.attrs, **(attrs or {})}.items():
        meta[key] = value if isinstance(value, (str, int, float, np.integer, np.floating)) else str(value)
    ds = xr.Dataset({k: xr.Variable(*v) for k, v in data.items()},
                    coords={k: xr.Variable(*v) for k, v in coords.items()}, attrs=meta)
    if smap.crs is not None:
        ds["crs"] = xr.Variable((), np.int32(0), smap.crs.cf_attrs())
    return ds


FORMATS = {".nc": "netcdf", ".tif": "geotiff", ".tiff": "geotiff", ".bag": "bag"}
"""Grid formats by suffix."""


def write_map(smap: SurveyMap, dest, attrs: dict | None = None, cloud=None) -> Path:
    """Write the grid to ``dest`` (format by suffix: :data:`FORMATS`) and optionally the mapped
    points to ``cloud`` (.las / .laz / .ply: :func:`studyutils.io.rasters.write_points`, z up, the
    CRS inside or beside). Both go to temporary names first: an error leaves no file."""
    dest = Path(dest)
    fmt = FORMATS.get(dest.suffix.lower())
    if fmt is None:
        raise ValueError(f"output {dest}: the suffix must be one of {', '.join(FORMATS)}")
    ds = to_dataset(smap, attrs)

    def grid_file():
        if fmt == "geotiff":
            rasters.write_geotiff(ds, dest)
        elif fmt == "bag":
            rasters.write_bag(ds, dest)
        else:
            encoding = {name: {"_FillValue": np.float32(np.nan)} for name in ds.data_vars
                        if ds[name].dtype == np.float32}
            encoding.update({name: {"_FillValue": None} for name in ds.data_vars if ds[name].dtype != np.float32})
            encoding.update({c: {"_FillValue": None} for c in ds.coords})
            with atomic_path(dest) as tmp:
                ds.to_netcdf(tmp, engine="scipy", encoding=encoding)

    if cloud is None:
        grid_file()
    else:
        if smap.cloud is None:
            raise ValueError("the map kept no points (survey_map(keep_cloud=False)): no cloud to write")
        crs = smap.crs.crs if smap.crs is not None else None
        las = Path(cloud).suffix.lower() in (".las", ".laz")
        rasters.write_points(cloud, smap.cloud, crs=crs, variance=smap.cloud_variance,
                             measured=smap.cloud_measured if las else None)
        try:
            grid_file()
        except BaseException:
            Path(cloud).unlink(missing_ok=True)
            raise
    return dest
