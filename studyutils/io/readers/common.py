"""What every sonar reader shares: the :class:`Swath` type, memory-mapped file access, and the
time-series and rotation helpers (see the package docstring for the conventions)."""

from __future__ import annotations

import calendar
import mmap
import os
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

WGS84_A_M = 6_378_137.0
WGS84_E2 = 6.694_379_990_14e-3
MAD_TO_STD = 1.482_602_218_505_602
"""std / median absolute deviation for a Gaussian (as ``realworld.MAD_TO_STD``)."""


@dataclass(frozen=True)
class Swath:
    """Per-ping beam soundings of one swath file.

    Attributes
    ----------
    points : (P, B, 3) float64
        Beam points in the levelled vessel frame (x forward, y starboard, z down), metres.
        NaN where ``valid`` is False.
    valid : (P, B) bool
        The beam holds an accepted detection.
    time_s : (P,) float64
        Ping time, POSIX seconds (UTC).
    position : (P, 3) float64
        (latitude deg, longitude deg, origin depth m) or, for ``position_crs="projected"``,
        (northing m, easting m, origin depth m). The origin depth is the depth of the points'
        z = 0 below the vertical reference (positive down). NaN where not known.
    attitude : (P, 3) float64
        (roll, pitch, heading) in radians; NaN where not known.
    beam_angle_deg : (P, B) float64
        Beam angle from vertical in degrees, positive to starboard (its exact meaning per
        reader: array-relative steering angle, sonar's angle or geometric angle).
    source : str
        What was read (file name and format).
    flags : (P, B) uint8 or None
        The raw per-beam flags of the format (R2Sonic Q0 nibble, GSF beam flags, Kongsberg
        detection information).
    meta : dict
        Packet counts, per-ping extras and notes (documented per reader).
    position_crs : str
        ``"latlon"`` or ``"projected"``.
    """

    points: np.ndarray
    valid: np.ndarray
    time_s: np.ndarray
    position: np.ndarray
    attitude: np.ndarray
    beam_angle_deg: np.ndarray
    source: str
    flags: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    position_crs: str = "latlon"

    def __post_init__(self):
        pts = np.array(self.points, dtype=np.float64)  # copy: the NaN fill must not alias input
        if pts.ndim != 3 or pts.shape[2] != 3 or pts.shape[0] < 1 or pts.shape[1] < 1:
            raise ValueError(f"swath {self.source!r}: points must be (P, B, 3) with P, B >= 1, got {pts.shape}")
        p, b = pts.shape[:2]
        valid = np.asarray(self.valid, dtype=bool)
        arrays = {
            "valid": (valid, (p, b)),
            "time_s": (np.asarray(self.time_s, dtype=np.float64), (p,)),
            "position": (np.asarray(self.position, dtype=np.float64), (p, 3)),
            "attitude": (np.asarray(self.attitude, dtype=np.float64), (p, 3)),
            "beam_angle_deg": (np.asarray(self.beam_angle_deg, dtype=np.float64), (p, b)),
        }
        if self.flags is not None:
            arrays["flags"] = (np.asarray(self.flags), (p, b))
        for name, (arr, shape) in arrays.items():
            if arr.shape != shape:
                raise ValueError(f"swath {self.source!r}: {name} must have shape {shape}, got {arr.shape}")
            object.__setattr__(self, name, arr)
        if not np.isfinite(arrays["time_s"][0]).all():
            raise ValueError(f"swath {self.source!r}: non-finite ping times")
        bad = valid & ~np.isfinite(pts).all(axis=2)
        if bad.any():
            raise ValueError(f"swath {self.source!r}: {int(bad.sum())} beams marked valid have non-finite points")
        if self.position_crs not in ("latlon", "projected"):
            raise ValueError(f"swath {self.source!r}: position_crs must be 'latlon' or 'projected', got {self.position_crs!r}")
        pts[~valid] = np.nan
        object.__setattr__(self, "points", pts)

    @property
    def n_pings(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_beams(self) -> int:
        return int(self.points.shape[1])

    @property
    def valid_fraction(self) -> float:
        """Fraction of beam slots holding an accepted detection."""
        return float(self.valid.mean())

    def georeference(self, projection=None, origin_ne: tuple[float, float] | None = None) -> np.ndarray:
        """Beam points in a local north-east-down frame, metres.

        The origin is the horizontal position of the first ping with a known position (and
        the vertical reference, depth positive down). Latitude and longitude are projected on
        the plane tangent there with the WGS84 meridional and prime-vertical radii (a local
        flat-earth projection, good to about 1e-3 relative over a few kilometres); the
        heading rotates the vessel frame: ``N = n0 + x cos(psi) - y sin(psi)``,
        ``E = e0 + x sin(psi) + y cos(psi)``, ``D = z + position[:, 2]``.

        With ``projection`` (a :class:`studyutils.io.crs.GridProjection`) north and east are
        the grid's northing and easting less ``origin_ne`` (default: the first known
        position's), and the heading is turned into a grid heading by the meridian
        convergence: exact on the grid, so a map written in that CRS needs no resampling.
        For a swath whose positions are already projected (``position_crs = "projected"``)
        ``projection`` is taken to be their CRS.

        Returns
        -------
        (P, B, 3) float64
            (north, east, down) per beam; NaN for invalid beams and for pings without a
            position or heading.
        """
        pos = self.position
        known = np.isfinite(pos[:, :2]).all(axis=1)
        if not known.any():
            raise ValueError(f"swath {self.source!r}: no ping has a position, cannot georeference")
        ref = pos[np.argmax(known)]
        psi = self.attitude[:, 2][:, None]  # (P, 1)
        if projection is not None and self.position_crs == "latlon":
            e_all, n_all = projection.project(pos[:, 0], pos[:, 1])
            n0, e0 = origin_ne if origin_ne is not None else (n_all[np.argmax(known)], e_all[np.argmax(known)])
            north, east = n_all - n0, e_all - e0
            psi = psi + projection.convergence_rad(pos[:, 0], pos[:, 1])[:, None]
        elif projection is not None:
            n0, e0 = origin_ne if origin_ne is not None else (ref[0], ref[1])
            north, east = pos[:, 0] - n0, pos[:, 1] - e0
        elif self.position_crs == "latlon":
            lat0 = np.deg2rad(ref[0])
            w = np.sqrt(1.0 - WGS84_E2 * np.sin(lat0) ** 2)
            r_meridian = WGS84_A_M * (1.0 - WGS84_E2) / w**3
            r_normal = WGS84_A_M / w
            dlon = (pos[:, 1] - ref[1] + 180.0) % 360.0 - 180.0
            north = np.deg2rad(pos[:, 0] - ref[0]) * r_meridian  # (P,)
            east = np.deg2rad(dlon) * r_normal * np.cos(lat0)  # (P,)
        else:
            north, east = pos[:, 0] - ref[0], pos[:, 1] - ref[1]
        x, y, z = self.points[..., 0], self.points[..., 1], self.points[..., 2]  # (P, B)
        n = north[:, None] + np.cos(psi) * x - np.sin(psi) * y
        e = east[:, None] + np.sin(psi) * x + np.cos(psi) * y
        d = z + pos[:, 2][:, None]
        return np.stack([n, e, d], axis=-1)


# --------------------------------------------------------------------------------------------
# shared helpers


@contextmanager
def _mapped(path) -> Iterator[tuple[Path, mmap.mmap | bytes]]:
    """``(path, buffer)``: the whole file mapped read-only, so the raw file is not copied.

    ``struct.unpack_from``, ``np.frombuffer``, indexing (an int) and slicing (bytes, a copy)
    work on the buffer as on ``bytes``; an empty file gives ``b""`` (an empty file cannot be
    mapped). Parsers must not let ``np.frombuffer`` views outlive the ``with`` block (copy what
    they keep); if one does (an exception's traceback holding a frame), the map is left to be
    closed when its last view is collected.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    with open(path, "rb") as f:
        if os.fstat(f.fileno()).st_size == 0:
            yield path, b""
            return
        buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    try:
        yield path, buf
    finally:
        try:
            buf.close()
        except BufferError:  # a view is still alive: closed when it is collected
            pass


_WHITESPACE = np.zeros(256, dtype=bool)
_WHITESPACE[list(b" \t\n\r\x0b\x0c")] = True
_NEWLINE = np.zeros(256, dtype=bool)
_NEWLINE[list(b"\n\r")] = True


def _count_nonblank_lines(buf, start: int, chunk_bytes: int = 1 << 22) -> int:
    """``sum(1 for ln in buf[start:].splitlines() if ln.strip())`` without copying the buffer.

    The buffer is scanned in chunks of ``chunk_bytes``; a line counts when it holds a byte
    other than ASCII whitespace (lines end at ``\\n``, ``\\r`` or ``\\r\\n``, as ``bytes.splitlines``).
    """
    count, open_line = 0, False  # open_line: the line running into this chunk holds content
    for lo in range(start, len(buf), chunk_bytes):
        a = np.frombuffer(buf, np.uint8, min(chunk_bytes, len(buf) - lo), lo)
        ends = np.flatnonzero(_NEWLINE[a])
        content = np.concatenate([[0], np.cumsum(~_WHITESPACE[a])])  # prefix counts, (n + 1,)
        seg_start = np.concatenate([[0], ends + 1])
        seg_end = np.concatenate([ends, [len(a)]])
        has = content[seg_end] > content[seg_start]  # per segment between line ends
        del a
        if len(ends) == 0:
            open_line = open_line or bool(has[0])
            continue
        count += int(open_line or has[0]) + int(has[1:-1].sum())
        open_line = bool(has[-1])
    return count + int(open_line)


def _resample(t_src, values, t, *, max_gap_s: float, extrapolate_s: float = 0.0, angle: bool = False):
    """Values of a time series at times ``t`` (linear interpolation).

    Parameters
    ----------
    t_src : (M,) float64, seconds
    values : (M, K) float64 (radians when ``angle``: unwrapped, interpolated, wrapped to [0, 2 pi))
    t : (P,) float64, seconds
    max_gap_s : float
        NaN where the nearest source sample is further away than this.
    extrapolate_s : float
        Outside the covered span, linear extrapolation (from the two end samples) up to
        ``max(extrapolate_s, max_gap_s)`` beyond it; NaN further out.

    Returns
    -------
    out : (P, K) float64
    extrapolated : (P,) bool
        Ping times outside the covered span that were extrapolated.
    """
    t_src = np.asarray(t_src, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64).reshape(len(t_src), -1)
    out = np.full((len(t), values.shape[1]), np.nan)
    extrapolated = np.zeros(len(t), dtype=bool)
    if len(t_src) == 0:
        return out, extrapolated
    t_src, first = np.unique(t_src, return_index=True)
    values = values[first]
    if angle:
        values = np.unwrap(values, axis=0)
    if len(t_src) == 1:
        near = np.abs(t - t_src[0]) <= max_gap_s
        out[near] = values[0]
        return (np.mod(out, 2 * np.pi) if angle else out), extrapolated
    for k in range(values.shape[1]):
        out[:, k] = np.interp(t, t_src, values[:, k])
    before, after = t < t_src[0], t > t_src[-1]
    for side, i0, i1 in ((before, 0, 1), (after, -2, -1)):
        slope = (values[i1] - values[i0]) / (t_src[i1] - t_src[i0])
        anchor = t_src[0] if i0 == 0 else t_src[-1]
        base = values[0] if i0 == 0 else values[-1]
        out[side] = base + slope * (t[side] - anchor)[:, None]
    outside = before | after
    dist_out = np.where(before, t_src[0] - t, np.where(after, t - t_src[-1], 0.0))
    idx = np.clip(np.searchsorted(t_src, t), 1, len(t_src) - 1)
    dist_in = np.minimum(np.abs(t - t_src[idx - 1]), np.abs(t_src[idx] - t))
    too_far = np.where(outside, dist_out > max(extrapolate_s, max_gap_s), dist_in > max_gap_s)
    out[too_far] = np.nan
    extrapolated = outside & ~too_far & (dist_out > 0)
    if angle:
        out = np.mod(out, 2 * np.pi)
    return out, extrapolated


def _level(y_body, z_body, roll, pitch):
    """Rotate body-frame beam vectors (0, y, z) into the levelled frame: R_y(pitch) R_x(roll).

    roll positive starboard down, pitch positive bow up (radians, broadcast against y, z).
    Returns x, y, z of the levelled frame.
    """
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    y1 = cr * y_body - sr * z_body  # R_x(roll)
    z1 = sr * y_body + cr * z_body
    return sp * z1, y1, cp * z1  # R_y(pitch) applied to (0, y1, z1)


def _posix(year, month, day, hour, minute, second) -> float:
    return float(calendar.timegm((int(year), int(month), int(day), int(hour), int(minute), int(second))))
