"""Loaders for the real seabed grids, all returning one :class:`Grid` type.

Sources (docs/data.md, "Real seabed grids"; the registry entries of studyutils/io/registry.py):

* ``navo_jd211``   NAVO JD211 BAG, 2 m cells, flat seabed with real micro-roughness (HDF5, h5py)
* ``gmt_seamounts`` GMT ``data_w_nans.nc``, 0.001 deg, seamounts and abyssal hills, 51 % NaN
* ``gmt_ridges``   GMT ``mb.par.surf.1km.sq.nc``, 1 km, ridge flank and abyssal-hill fabric
* ``topobathy``    matplotlib's sample ``topobathy.npz``, 2 arc-minutes (needs no download)

The two GMT grids are netCDF-4 files, i.e. HDF5 underneath, so h5py reads them too.
Heights are elevations in metres (positive up, negative below sea level); invalid cells are NaN.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import h5py
import numpy as np

from studyutils.io import registry

M_PER_DEG_LAT = 110_574.0
"""Metres per degree of latitude (WGS84, mid-latitudes; good to 0.5 % everywhere)."""
M_PER_DEG_LON_EQUATOR = 111_320.0
BAG_NODATA = 1.0e6


@dataclass(frozen=True)
class Grid:
    """A regular seabed grid.

    Attributes
    ----------
    name : str
    heights : (ny, nx) float64
        Elevation in metres, positive up; NaN where the cell holds no data. Row 0 is the
        southernmost (smallest y) row.
    resolution_m : (float, float)
        Cell size (dx, dy) in metres (converted from degrees at the grid's mid-latitude).
    resolution_native : str
        The cell size in the file's own units, e.g. ``"0.001 deg"`` or ``"2 m"``.
    source : str
        Registry name of the file (or ``"matplotlib"``).
    """

    name: str
    heights: np.ndarray
    resolution_m: tuple[float, float]
    resolution_native: str
    source: str

    def __post_init__(self):
        h = np.asarray(self.heights, dtype=np.float64)
        if h.ndim != 2 or min(h.shape) < 2:
            raise ValueError(f"grid {self.name!r}: heights must be 2-D with at least 2x2 cells, got {h.shape}")
        if not np.isfinite(h).any():
            raise ValueError(f"grid {self.name!r} holds no valid cell")
        if min(self.resolution_m) <= 0:
            raise ValueError(f"grid {self.name!r}: resolution must be positive, got {self.resolution_m}")
        object.__setattr__(self, "heights", h)

    @property
    def valid(self) -> np.ndarray:
        """(ny, nx) bool: cells that hold data."""
        return np.isfinite(self.heights)

    @property
    def valid_fraction(self) -> float:
        return float(self.valid.mean())

    @property
    def extent_m(self) -> tuple[float, float]:
        """(width, height) of the grid in metres."""
        ny, nx = self.heights.shape
        return nx * self.resolution_m[0], ny * self.resolution_m[1]

    @property
    def height_range_m(self) -> tuple[float, float]:
        """(min, max) of the valid heights, metres."""
        return float(np.nanmin(self.heights)), float(np.nanmax(self.heights))

    @property
    def relief_m(self) -> float:
        lo, hi = self.height_range_m
        return hi - lo

    def window(self, rows: slice, cols: slice, name: str | None = None) -> "Grid":
        """A sub-grid (same resolution)."""
        return Grid(name or f"{self.name}[window]", self.heights[rows, cols], self.resolution_m,
                    self.resolution_native, self.source)

    def stats(self) -> dict:
        """Extent, resolution, relief and valid fraction, as plain numbers."""
        lo, hi = self.height_range_m
        return {
            "shape": list(self.heights.shape),
            "resolution_m": [round(r, 3) for r in self.resolution_m],
            "resolution_native": self.resolution_native,
            "extent_m": [round(e, 1) for e in self.extent_m],
            "height_min_m": lo,
            "height_max_m": hi,
            "relief_m": hi - lo,
            "valid_fraction": self.valid_fraction,
        }


def load_navo_jd211() -> Grid:
    """The NAVO JD211 BAG: elevation with nodata 1e6, resolution from the embedded ISO metadata."""
    path = registry.fetch("navo_jd211_bag")
    with h5py.File(path, "r") as f:
        try:
            elev = f["BAG_root/elevation"][()].astype(np.float64)
            meta = f["BAG_root/metadata"][()]
        except KeyError as err:
            raise ValueError(f"{path} is not a BAG file (no {err})") from err
    xml = b"".join(np.atleast_1d(meta)).decode("utf-8", errors="replace")
    found = re.findall(r"<resolution>\s*<smXML:Measure>\s*<smXML:value>([0-9.eE+-]+)<", xml)
    if not found:
        raise ValueError(f"{path}: no <resolution> in the BAG metadata")
    res = float(found[0])
    elev[elev >= BAG_NODATA * 0.5] = np.nan
    return Grid("navo_jd211", elev, (res, res), f"{res:g} m", "navo_jd211_bag")


def _read_gmt(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    path = registry.fetch(name)
    with h5py.File(path, "r") as f:
        try:
            x, y, zvar = f["x"][()], f["y"][()], f["z"]
        except KeyError as err:
            raise ValueError(f"{path} is not a GMT grid (no variable {err})") from err
        z = zvar[()].astype(np.float64)
        fill = zvar.attrs.get("_FillValue")
        if fill is not None:
            z[z == np.asarray(fill).item()] = np.nan
        z = z * float(np.asarray(zvar.attrs.get("scale_factor", 1.0)).item()) + float(
            np.asarray(zvar.attrs.get("add_offset", 0.0)).item()
        )
    if y[0] > y[-1]:  # make row 0 the southernmost
        y, z = y[::-1], z[::-1]
    return x, y, z


def load_gmt_seamounts() -> Grid:
    """GMT ``data_w_nans.nc``: geographic, 0.001 deg; converted to metres at the mid-latitude."""
    x, y, z = _read_gmt("gmt_data_w_nans")
    dlon, dlat = float(np.diff(x).mean()), float(np.diff(y).mean())
    lat = float(np.deg2rad(y.mean()))
    res = (float(dlon * M_PER_DEG_LON_EQUATOR * np.cos(lat)), dlat * M_PER_DEG_LAT)
    return Grid("gmt_seamounts", z, res, f"{dlon:g} deg", "gmt_data_w_nans")


def load_gmt_ridges() -> Grid:
    """GMT ``mb.par.surf.1km.sq.nc``: projected, 1 km cells."""
    x, y, z = _read_gmt("gmt_mb_par_surf")
    dx, dy = float(np.diff(x).mean()), float(np.diff(y).mean())
    return Grid("gmt_ridges", z, (dx, dy), f"{dx:g} m", "gmt_mb_par_surf")


def load_topobathy() -> Grid:
    """matplotlib's ``topobathy.npz`` (2 arc-minute topography and bathymetry, Salish Sea)."""
    import matplotlib.cbook as cbook

    data = cbook.get_sample_data("topobathy.npz")
    lon, lat, z = (np.asarray(data[k], dtype=np.float64) for k in ("longitude", "latitude", "topo"))
    if lat[0] > lat[-1]:
        lat, z = lat[::-1], z[::-1]
    dlon, dlat = float(np.diff(lon).mean()), float(np.diff(lat).mean())
    res = (float(dlon * M_PER_DEG_LON_EQUATOR * np.cos(np.deg2rad(lat.mean()))), dlat * M_PER_DEG_LAT)
    return Grid("topobathy", z, res, f"{dlon * 60:.3g} arcmin", "matplotlib")


LOADERS = {
    "navo_jd211": load_navo_jd211,
    "gmt_seamounts": load_gmt_seamounts,
    "gmt_ridges": load_gmt_ridges,
    "topobathy": load_topobathy,
}

STATED = {
    # what each source's documentation states (registry entries; matplotlib's sample-data note)
    "navo_jd211": registry.REGISTRY["navo_jd211_bag"].stated,
    "gmt_seamounts": registry.REGISTRY["gmt_data_w_nans"].stated,
    "gmt_ridges": registry.REGISTRY["gmt_mb_par_surf"].stated,
    "topobathy": {"resolution_arcmin": 2.0},
}


def load_grid(name: str) -> Grid:
    """Load a real seabed grid by name (see :data:`LOADERS`)."""
    try:
        loader = LOADERS[name]
    except KeyError:
        raise ValueError(f"unknown grid {name!r}; known grids: {', '.join(LOADERS)}") from None
    return loader()
