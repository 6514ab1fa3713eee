"""Map projections for sonar surveys: the grid a georeferenced map is drawn on.

A swath file gives positions in latitude and longitude (WGS84). The package's maps are drawn on
a projected grid, so that a cell is a square in metres and every tool of the field (GDAL, QGIS,
Caris, Qimera, GMT) places it without resampling: by default the UTM zone of the survey's first
position (:func:`utm_for`), or any projected CRS the user names (:func:`parse_crs`: an EPSG
code, ``EPSG:xxxx``, or WKT).

:class:`GridProjection` projects positions and turns a true heading into a grid heading: on a
transverse Mercator grid, grid north differs from true north by the meridian convergence (up
to about 2 deg at a UTM zone's edge), which would rotate a swath about its nadir by that much
were it ignored. The convergence is measured, not looked up: the grid bearing of a point 1 m
true north of each position (``pyproj.Geod``), so its sign convention cannot go wrong.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def parse_crs(text):
    """A projected :class:`pyproj.CRS` from ``text`` (``"32610"``, ``"EPSG:32610"``, WKT, PROJ).

    Raises ValueError, in one line, for an unknown or a geographic (degrees) CRS: a map needs
    metres on both axes.
    """
    import pyproj

    try:
        crs = pyproj.CRS.from_user_input(int(text) if str(text).strip().isdigit() else text)
    except pyproj.exceptions.CRSError as err:
        raise ValueError(f"unknown CRS {text!r} ({' '.join(str(err).split())[:120]})") from None
    if not crs.is_projected:
        raise ValueError(f"CRS {crs.name!r} is not projected (its units are not metres on both axes); "
                         f"name a projected one, e.g. a UTM zone EPSG:326xx / 327xx")
    return crs


def utm_for(lat_deg: float, lon_deg: float):
    """The WGS84 UTM zone CRS (EPSG 326zz north, 327zz south) that holds (lat, lon)."""
    import pyproj
    from pyproj.aoi import AreaOfInterest
    from pyproj.database import query_utm_crs_info

    if not (np.isfinite(lat_deg) and np.isfinite(lon_deg) and -80.0 <= lat_deg <= 84.0):
        raise ValueError(f"no UTM zone for latitude {lat_deg}, longitude {lon_deg} (UTM covers 80 S to 84 N); "
                         f"name a CRS with --crs")
    lon = (float(lon_deg) + 180.0) % 360.0 - 180.0
    infos = query_utm_crs_info(datum_name="WGS 84", area_of_interest=AreaOfInterest(lon, lat_deg, lon, lat_deg))
    zone = int((lon + 180.0) // 6.0) + 1
    want = (32600 if lat_deg >= 0 else 32700) + zone
    codes = {int(i.code) for i in infos if i.auth_name == "EPSG"}
    return pyproj.CRS.from_epsg(want if want in codes or not codes else sorted(codes)[0])


@dataclass(frozen=True)
class GridProjection:
    """Latitude/longitude to a projected grid (easting, northing in metres), and grid headings.

    ``crs``: the :class:`pyproj.CRS` of the grid (projected).
    """

    crs: object

    @classmethod
    def for_positions(cls, lat_deg: np.ndarray, lon_deg: np.ndarray, crs=None) -> GridProjection:
        """``crs`` (anything :func:`parse_crs` takes) or, when None, the UTM zone of the first
        finite position."""
        if crs is not None:
            return cls(crs if hasattr(crs, "to_wkt") else parse_crs(crs))
        known = np.isfinite(lat_deg) & np.isfinite(lon_deg)
        if not known.any():
            raise ValueError("no position is known: cannot choose a map projection")
        k = int(np.argmax(known))
        return cls(utm_for(float(lat_deg[k]), float(lon_deg[k])))

    @property
    def epsg(self) -> int | None:
        return self.crs.to_epsg()

    def _transformer(self):
        import pyproj

        return pyproj.Transformer.from_crs("EPSG:4326", self.crs, always_xy=True)

    def project(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(easting, northing) in metres of each (lat, lon); NaN in, NaN out."""
        e, n = self._transformer().transform(np.asarray(lon_deg, np.float64), np.asarray(lat_deg, np.float64))
        return np.asarray(e, np.float64), np.asarray(n, np.float64)

    def convergence_rad(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
        """Grid bearing of true north at each position (rad): grid heading = true heading + this."""
        import pyproj

        lat = np.asarray(lat_deg, np.float64)
        lon = np.asarray(lon_deg, np.float64)
        out = np.full(lat.shape, np.nan)
        ok = np.isfinite(lat) & np.isfinite(lon)
        if not ok.any():
            return out
        lon2, lat2, _ = pyproj.Geod(ellps="WGS84").fwd(lon[ok], lat[ok], np.zeros(int(ok.sum())),
                                                       np.ones(int(ok.sum())))
        e1, n1 = self.project(lat[ok], lon[ok])
        e2, n2 = self.project(lat2, lon2)
        out[ok] = np.arctan2(e2 - e1, n2 - n1)
        return out

    def cf_attrs(self) -> dict:
        """The CF grid-mapping attributes (``crs_wkt``, ``grid_mapping_name``, ...) and EPSG code."""
        attrs = dict(self.crs.to_cf())
        if self.epsg is not None:
            attrs["epsg_code"] = f"EPSG:{self.epsg}"
        return attrs
