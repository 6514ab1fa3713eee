"""Readers for real multibeam (MBES) swath files, all returning one :class:`Swath` type.

The paper evaluates on real EM2040 swaths (Sec. VII-A); these readers turn the offline real
files of ``../shared/data/real/README.md`` into per-ping beam points, for noise and outlier
statistics and for hold-out ground truths:

* :func:`read_r2sonic_xtf`   XTF container, QINSy R2Sonic BTH0 packets (type 65), position
  (type 107) and attitude (type 3) packets; ranges from two-way travel time, roll and pitch
  applied here.
* :func:`read_gsf`           GSF swath pings through ``gsfpy`` (depth, across/along track,
  beam flags, beam angles).
* :func:`read_kongsberg_all` Kongsberg ``.all`` datagrams: XYZ88 ('X') soundings, position
  ('P'), attitude ('A'); the two heads of a dual-head system combined per ping.
* :func:`read_point_cloud` / :func:`write_point_cloud`  PLY and PCD through open3d.

Conventions shared by every reader
----------------------------------
* ``points`` are in a levelled vessel frame: x forward, y starboard, z down (metres), with roll
  and pitch removed but heading not applied. The origin is reader-specific (sonar head,
  transmit transducer or vertical datum) and documented per reader; ``position[:, 2]`` is the
  depth of that origin below the vertical reference, so ``z + position[:, 2]`` is a depth.
* ``time_s`` is POSIX time (seconds since 1970-01-01 UTC) for every reader.
* ``position`` is (latitude deg, longitude deg, origin depth m) when ``position_crs`` is
  ``"latlon"``; (northing m, easting m, origin depth m) when it is ``"projected"``.
* ``attitude`` is (roll, pitch, heading) in radians: roll positive starboard down, pitch
  positive bow up, heading clockwise from north in [0, 2 pi).
* ``beam_angle_deg`` is positive to starboard.
* Every reader refuses a truncated or foreign file with a :class:`ValueError` that names the
  file and what is wrong; nothing partial is returned silently.
"""

from __future__ import annotations

import calendar
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from studyutils.study.checks import as_cloud

WGS84_A_M = 6_378_137.0
WGS84_E2 = 6.694_379_990_14e-3

XTF_FILE_MAGIC = 0x7B
XTF_PACKET_MAGIC = 0xFACE
XTF_PACKET_HEADER_BYTES = 14
XTF_PING_HEADER_BYTES = 256
XTF_ATTITUDE = 3
XTF_QINSY_R2SONIC_BATHY = 65
XTF_POSITION = 107
XTF_NAV_UNITS_LATLON = 3

GSF_IGNORE_BEAM = 0x01
"""GSF beam flag bit 0: the beam is ignored (rejected); bits 1-7 give the reason."""
GSF_EOF_CODE = -23

ALL_STX, ALL_ETX = 0x02, 0x03
ALL_XYZ88, ALL_POSITION, ALL_ATTITUDE = 0x58, 0x50, 0x41
ALL_INVALID_DETECTION = 0x80
"""Kongsberg detection-information bit 7: no valid detection for this beam."""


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

    def georeference(self) -> np.ndarray:
        """Beam points in a local north-east-down frame, metres.

        The origin is the horizontal position of the first ping with a known position (and
        the vertical reference, depth positive down). Latitude and longitude are projected on
        the plane tangent there with the WGS84 meridional and prime-vertical radii (a local
        flat-earth projection, good to about 1e-3 relative over a few kilometres); the
        heading rotates the vessel frame: ``N = n0 + x cos(psi) - y sin(psi)``,
        ``E = e0 + x sin(psi) + y cos(psi)``, ``D = z + position[:, 2]``.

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
        if self.position_crs == "latlon":
            lat0 = np.deg2rad(ref[0])
            w = np.sqrt(1.0 - WGS84_E2 * np.sin(lat0) ** 2)
            r_meridian = WGS84_A_M * (1.0 - WGS84_E2) / w**3
            r_normal = WGS84_A_M / w
            dlon = (pos[:, 1] - ref[1] + 180.0) % 360.0 - 180.0
            north = np.deg2rad(pos[:, 0] - ref[0]) * r_meridian  # (P,)
            east = np.deg2rad(dlon) * r_normal * np.cos(lat0)  # (P,)
        else:
            north, east = pos[:, 0] - ref[0], pos[:, 1] - ref[1]
        psi = self.attitude[:, 2][:, None]  # (P, 1)
        x, y, z = self.points[..., 0], self.points[..., 1], self.points[..., 2]  # (P, B)
        n = north[:, None] + np.cos(psi) * x - np.sin(psi) * y
        e = east[:, None] + np.sin(psi) * x + np.cos(psi) * y
        d = z + pos[:, 2][:, None]
        return np.stack([n, e, d], axis=-1)


# --------------------------------------------------------------------------------------------
# shared helpers


def _read_bytes(path) -> tuple[Path, bytes]:
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    return path, path.read_bytes()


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


# --------------------------------------------------------------------------------------------
# XTF with QINSy R2Sonic BTH0


def _xtf_header_size(path: Path, data: bytes) -> int:
    """Size of the XTF file header: 1024 bytes, plus 1024 per further 8 channel records."""
    n_sonar, n_bathy = struct.unpack_from("<HH", data, 166)
    n_snip, n_fwd = data[170], data[171]
    n_echo, = struct.unpack_from("<H", data, 172)
    n_inter = data[174]
    n_chan = n_sonar + n_bathy + n_snip + n_fwd + n_echo + n_inter
    size = 1024 + 1024 * int(np.ceil(max(0, n_chan - 6) / 8))
    if len(data) < size:
        raise ValueError(f"{path}: truncated at byte {len(data)}: the XTF file header needs {size} bytes")
    return size


def _parse_bth0(path: Path, data: bytes, start: int, limit: int, packet_at: int) -> dict:
    """Decode one big-endian R2Sonic BTH0 packet (sections H0, R0, A0/A2, Q0, ...)."""
    where = f"{path}: BTH0 packet in XTF packet at byte {packet_at}"
    if start + 12 > limit:
        raise ValueError(f"{where}: no room for the BTH0 header")
    name, size, _ = struct.unpack_from(">4sII", data, start)
    if name != b"BTH0":
        raise ValueError(f"{where}: expected 'BTH0', found {name!r}")
    end = start + size
    if size < 12 + 116 or end > limit:
        raise ValueError(f"{where}: BTH0 declares {size} bytes, the XTF packet holds {limit - start}")
    sections, p = {}, start + 12
    while p + 4 <= end:
        sname, ssize = struct.unpack_from(">2sH", data, p)
        if ssize < 4 or p + ssize > end:
            raise ValueError(f"{where}: section {sname!r} at byte {p} declares {ssize} bytes, beyond the packet")
        sections[sname.decode("ascii", errors="replace")] = (p, ssize)
        p += ssize
    for need in ("H0", "R0"):
        if need not in sections:
            raise ValueError(f"{where}: no {need} section (found {sorted(sections)})")
    h0 = sections["H0"][0]
    if sections["H0"][1] < 116:
        raise ValueError(f"{where}: H0 section too short ({sections['H0'][1]} bytes)")
    (model, serial, t_sec, t_ns, ping_number, ping_period, sound_speed, frequency) = struct.unpack_from(
        ">12s12sIIIfff", data, h0 + 4)
    rx_mount_tilt, = struct.unpack_from(">f", data, h0 + 4 + 24 + 48 + 4 + 24)
    n_points, = struct.unpack_from(">H", data, h0 + 114)

    def array_section(sname, header_bytes, dtype):
        off, ssize = sections[sname]
        nbytes = n_points * np.dtype(dtype).itemsize
        if header_bytes + nbytes > ssize:
            raise ValueError(f"{where}: section {sname} holds {ssize} bytes, {n_points} points need {header_bytes + nbytes}")
        return off, np.frombuffer(data, dtype, n_points, off + header_bytes)

    off, raw = array_section("R0", 8, ">u2")
    twtt = raw * struct.unpack_from(">f", data, off + 4)[0]  # (B,) s two-way
    if "A2" in sections:  # equidistant mode: angle[n] = first + sum(step[0..n]) * scale
        off, steps = array_section("A2", 36, ">u2")
        first, scale = struct.unpack_from(">ff", data, off + 4)
        angles = first + np.cumsum(steps.astype(np.int64)) * scale
    elif "A0" in sections:  # equiangular mode
        off, ssize = sections["A0"]
        first, last = struct.unpack_from(">ff", data, off + 4)
        angles = np.linspace(first, last, n_points)
    else:
        raise ValueError(f"{where}: no beam-angle section A0 or A2 (found {sorted(sections)})")
    if "Q0" in sections:  # 4-bit flags, 8 per big-endian u32, first point in the high nibble
        off, ssize = sections["Q0"]
        n_words = (n_points + 7) // 8
        if 4 + 4 * n_words > ssize:
            raise ValueError(f"{where}: Q0 section too short for {n_points} points")
        words = np.frombuffer(data, ">u4", n_words, off + 4).astype(np.uint32)
        shifts = np.arange(28, -1, -4, dtype=np.uint32)
        quality = ((words[:, None] >> shifts[None, :]) & 0xF).reshape(-1)[:n_points].astype(np.uint8)
    else:
        quality = np.full(n_points, 0x0F, dtype=np.uint8)
    return {
        "model": model.rstrip(b"\0").decode("ascii", errors="replace"),
        "serial": serial.rstrip(b"\0").decode("ascii", errors="replace"),
        "time_s": t_sec + 1e-9 * t_ns,
        "ping_number": ping_number,
        "ping_period_s": ping_period,
        "sound_speed_m_s": sound_speed,
        "frequency_hz": frequency,
        "rx_mount_tilt_rad": rx_mount_tilt,
        "twtt_s": np.asarray(twtt, dtype=np.float64),
        "angle_rad": np.asarray(angles, dtype=np.float64),
        "quality": quality,
    }


def read_r2sonic_xtf(path) -> Swath:
    """Read an XTF file of QINSy R2Sonic bathymetry (BTH0 in packet type 65).

    The XTF container is little-endian: a 1024-byte file header (first byte 0x7B), then
    packets, each starting with the 14-byte header (magic 0xFACE, type, ..., total size). A
    type-65 packet holds a 256-byte XTF ping header and then an R2Sonic BTH0 packet, which is
    big-endian: sections H0 (time, sound speed, ping period), R0 (two-way travel times), A2 or
    A0 (beam angles), Q0 (4-bit quality per beam), I1, G0. Type 3 packets carry attitude
    (pitch, roll, heave, heading in degrees), type 107 packets positions (latitude, longitude,
    altitude as doubles).

    Geometry: range ``R = twtt * c / 2`` with ``c`` the H0 sound speed; the beam vector
    ``R (0, sin(a + tilt), cos(a + tilt))`` in the sonar frame (``a`` the BTH0 angle, positive
    to starboard, ``tilt`` the H0 receiver mount tilt) is levelled with ``R_y(pitch) R_x(roll)``,
    the attitude linearly interpolated to the ping times. The origin is the sonar head; heave
    (positive up, from the attitude packets) goes into the origin depth,
    ``position[:, 2] = -heave`` (no static draft is recorded); on the San Francisco Bay file
    this lowers the along-track jitter of the nadir depth (adding heave would raise it).
    Sound-speed refraction and lever arms are not applied.

    Validity: a beam is valid when its travel time is positive, its Q0 nibble reports a
    detection (bit 3 phase or bit 2 magnitude) and both filter bits (bit 1 colinearity, bit 0
    brightness) passed, and attitude is known within 0.5 s of the ping.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Swath
        ``points (P, B, 3)``; ``time_s`` POSIX from H0; ``position`` (lat, lon, -heave) from
        the type-107 packets (falling back to the ping header's sensor coordinates);
        ``attitude`` interpolated from the type-3 packets; ``beam_angle_deg`` the BTH0 angle
        (array-relative, before roll); ``flags`` the Q0 nibble. ``meta`` holds
        ``packet_counts`` ({type: count}), ``n_position_packets``, ``n_attitude_packets``,
        ``range_m``, ``twtt_s`` (P, B), ``sound_speed_m_s``, ``ping_number``,
        ``ping_period_s``, ``heave_m``, ``header_attitude`` (the ping headers' own roll,
        pitch, heading, rad), ``file_header`` and notes.

    Raises
    ------
    ValueError
        Not an XTF file, truncated, malformed packets, or no BTH0 packets.
    """
    path, data = _read_bytes(path)
    if len(data) < 1 or data[0] != XTF_FILE_MAGIC:
        found = f"0x{data[0]:02X}" if data else "an empty file"
        raise ValueError(f"{path}: not an XTF file: bad magic (first byte {found}, expected 0x7B)")
    if len(data) < 1024:
        raise ValueError(f"{path}: truncated at byte {len(data)}: shorter than the 1024-byte XTF file header "
                         "(or not an XTF file)")
    header_size = _xtf_header_size(path, data)
    nav_units, = struct.unpack_from("<H", data, 164)
    file_header = {
        "recording_program": data[2:10].rstrip(b"\0").decode("ascii", errors="replace"),
        "program_version": data[10:18].rstrip(b"\0").decode("ascii", errors="replace"),
        "sonar_type": struct.unpack_from("<H", data, 34)[0],
        "nav_units": nav_units,
        "header_bytes": header_size,
    }

    pings, att, pos, counts = [], [], [], {}
    off = header_size
    while off < len(data):
        if off + XTF_PACKET_HEADER_BYTES > len(data):
            raise ValueError(f"{path}: truncated at byte {len(data)}: packet header at byte {off} is cut")
        magic, htype = struct.unpack_from("<HB", data, off)
        if magic != XTF_PACKET_MAGIC:
            what = "not an XTF file: no packet magic 0xFACE after the header" if off == header_size else \
                f"bad packet magic 0x{magic:04X} at byte {off}"
            raise ValueError(f"{path}: {what}")
        nbytes, = struct.unpack_from("<I", data, off + 10)
        if nbytes < XTF_PACKET_HEADER_BYTES:
            raise ValueError(f"{path}: packet at byte {off} declares an impossible size of {nbytes} bytes")
        if off + nbytes > len(data):
            raise ValueError(
                f"{path}: truncated at byte {len(data)}: packet type {htype} at byte {off} declares {nbytes} bytes, "
                f"only {len(data) - off} left")
        counts[htype] = counts.get(htype, 0) + 1
        if htype == XTF_QINSY_R2SONIC_BATHY:
            if nbytes < XTF_PING_HEADER_BYTES + 12:
                raise ValueError(f"{path}: type-65 packet at byte {off} too short ({nbytes} bytes)")
            ping = _parse_bth0(path, data, off + XTF_PING_HEADER_BYTES, off + nbytes, off)
            (ping["hdr_sensor_y"], ping["hdr_sensor_x"]) = struct.unpack_from("<dd", data, off + 160)
            ping["hdr_pitch"], ping["hdr_roll"], ping["hdr_heading"] = struct.unpack_from("<fff", data, off + 204)
            pings.append(ping)
        elif htype == XTF_ATTITUDE:
            if nbytes < 64:
                raise ValueError(f"{path}: attitude packet at byte {off} too short ({nbytes} bytes)")
            epoch_us, source_epoch, pitch, roll, heave, _yaw, _tag, heading = struct.unpack_from(
                "<IIffffIf", data, off + 22)
            if source_epoch:
                t = source_epoch + 1e-6 * epoch_us
            else:
                y, mo, d, h, mi, s, ms = struct.unpack_from("<HBBBBBH", data, off + 54)
                t = _posix(y, mo, d, h, mi, s) + 1e-3 * ms
            att.append((t, roll, pitch, heave, heading))
        elif htype == XTF_POSITION:
            if nbytes < 47:
                raise ValueError(f"{path}: position packet at byte {off} too short ({nbytes} bytes)")
            y, mo, d, h, mi, s, tenth_ms = struct.unpack_from("<HBBBBBH", data, off + 14)
            lat, lon, alt = struct.unpack_from("<ddd", data, off + 23)
            pos.append((_posix(y, mo, d, h, mi, s) + 1e-4 * tenth_ms, lat, lon, alt))
        off += nbytes
    if not pings:
        raise ValueError(f"{path}: no QINSy R2Sonic BTH0 (type 65) packets; packet types found: {counts}")

    n_p, n_b = len(pings), max(len(pg["twtt_s"]) for pg in pings)

    def stack(key, fill):
        out = np.full((n_p, n_b), fill, dtype=np.asarray(pings[0][key]).dtype)
        for i, pg in enumerate(pings):
            out[i, : len(pg[key])] = pg[key]
        return out

    twtt = stack("twtt_s", np.nan)  # (P, B) s
    angle = stack("angle_rad", np.nan)  # (P, B) rad
    quality = stack("quality", 0)  # (P, B) uint8
    time_s = np.array([pg["time_s"] for pg in pings])  # (P,)
    c = np.array([pg["sound_speed_m_s"] for pg in pings])  # (P,)
    tilt = np.array([pg["rx_mount_tilt_rad"] for pg in pings])  # (P,)
    range_m = twtt * c[:, None] / 2.0  # (P, B)

    notes = []
    if att:
        a = np.array(att)
        rph, _ = _resample(a[:, 0], np.deg2rad(a[:, 1:3]), time_s, max_gap_s=0.5)  # roll, pitch
        head, _ = _resample(a[:, 0], np.deg2rad(a[:, 4:5]), time_s, max_gap_s=0.5, angle=True)
        heave, _ = _resample(a[:, 0], a[:, 3:4], time_s, max_gap_s=0.5)
        attitude = np.column_stack([rph, head])
        heave = heave[:, 0]
    else:
        notes.append("no attitude packets: roll, pitch and heading taken from the XTF ping headers")
        attitude = np.deg2rad([[pg["hdr_roll"], pg["hdr_pitch"], pg["hdr_heading"]] for pg in pings])
        attitude[:, 2] = np.mod(attitude[:, 2], 2 * np.pi)
        heave = np.zeros(n_p)
    if pos:
        q = np.array(pos)
        latlon, _ = _resample(q[:, 0], q[:, 1:3], time_s, max_gap_s=0.5)
    else:
        notes.append("no position packets: positions taken from the XTF ping headers")
        latlon = np.array([[pg["hdr_sensor_y"], pg["hdr_sensor_x"]] for pg in pings])
    position = np.column_stack([latlon, -heave])

    roll, pitch = attitude[:, 0:1], attitude[:, 1:2]
    theta = angle + tilt[:, None]
    x, y, z = _level(range_m * np.sin(theta), range_m * np.cos(theta), roll, pitch)
    points = np.stack([x, y, z], axis=-1)  # (P, B, 3)
    detected = (quality & 0b1100) != 0
    filters_passed = (quality & 0b0011) == 0b0011
    valid = (twtt > 0) & detected & filters_passed & np.isfinite(points).all(axis=2)

    header_attitude = np.deg2rad([[pg["hdr_roll"], pg["hdr_pitch"], pg["hdr_heading"]] for pg in pings])
    meta = {
        "format": "XTF / QINSy R2Sonic BTH0",
        "file_header": file_header,
        "packet_counts": dict(sorted(counts.items())),
        "n_bathy_packets": counts.get(XTF_QINSY_R2SONIC_BATHY, 0),
        "n_position_packets": len(pos),
        "n_attitude_packets": len(att),
        "model": pings[0]["model"],
        "serial": pings[0]["serial"],
        "frequency_hz": pings[0]["frequency_hz"],
        "ping_number": np.array([pg["ping_number"] for pg in pings]),
        "ping_period_s": np.array([pg["ping_period_s"] for pg in pings]),
        "sound_speed_m_s": c,
        "rx_mount_tilt_rad": tilt,
        "twtt_s": twtt,
        "range_m": range_m,
        "heave_m": heave,
        "header_attitude": header_attitude,
        "time_reference": "POSIX UTC (BTH0 H0 time)",
        "origin": "sonar head; heave in position[:, 2] = -heave; no static draft recorded",
        "notes": notes,
    }
    crs = "latlon" if nav_units == XTF_NAV_UNITS_LATLON else "projected"
    return Swath(points, valid, time_s, position, attitude, np.rad2deg(angle), f"{path.name} (XTF/R2Sonic BTH0)",
                 flags=quality, meta=meta, position_crs=crs)


# --------------------------------------------------------------------------------------------
# GSF through gsfpy


def _gsf_array(ping, name: str, n: int, dtype=np.float64):
    ptr = getattr(ping, name)
    if not ptr:
        return None
    return np.ctypeslib.as_array(ptr, shape=(n,)).astype(dtype, copy=True)


def _gsf_latlon_swapped(a, b, course_deg, heading_deg) -> tuple[bool, str]:
    """Decide whether gsfpy's ``longitude``/``latitude`` fields hold (latitude, longitude).

    ``a`` is the value read from the field called longitude, ``b`` from latitude.
    Evidence, in order: a field outside [-90, 90] cannot be a latitude; else the track
    direction implied by each reading, compared with the recorded course (or heading).
    """
    if np.nanmax(np.abs(b)) > 90.0 >= np.nanmax(np.abs(a)):
        return True, "the 'latitude' field exceeds 90 deg"
    if np.nanmax(np.abs(a)) > 90.0 >= np.nanmax(np.abs(b)):
        return False, "the 'longitude' field exceeds 90 deg"

    def track_error(lat, lon):
        dn = np.diff(lat) * 111_000.0
        de = ((np.diff(lon) + 180.0) % 360.0 - 180.0) * 111_000.0 * np.cos(np.deg2rad(lat[1:]))
        moving = np.hypot(dn, de) > 1.0
        ref = np.where(course_deg[1:] != 0.0, course_deg[1:], heading_deg[1:])
        if moving.sum() < 2:
            return np.nan
        track = np.rad2deg(np.arctan2(de, dn))
        diff = (track - ref + 180.0) % 360.0 - 180.0
        return float(np.median(np.abs(diff[moving])))

    err_swapped, err_plain = track_error(a, b), track_error(b, a)
    if np.isfinite(err_swapped) and np.isfinite(err_plain):
        swapped = err_swapped < err_plain
        return swapped, (f"track direction matches the recorded course within {min(err_swapped, err_plain):.1f} deg "
                         f"when read as {'swapped' if swapped else 'labelled'} (other reading: "
                         f"{max(err_swapped, err_plain):.1f} deg)")
    return True, "undecidable from the data (vessel not moving); assumed swapped as documented for gsfpy"


def read_gsf(path) -> Swath:
    """Read the swath bathymetry pings of a GSF file through ``gsfpy``.

    All records are read in sequence (``GSF_NEXT_RECORD``) until libgsf reports the end of
    the file; the swath pings are kept. Reading every record, rather than asking libgsf for
    ping records only, lets a truncated file show up: libgsf reports a partial record at the
    end (error -52), which a ping-only read turns into a plain end of file.

    Points: ``x = along_track``, ``y = across_track`` (positive starboard), ``z = depth``
    (metres). GSF depths are already reduced to the file's vertical datum (draft, heave and
    tide correctors applied by the processing), so the origin depth ``position[:, 2]`` is 0.
    A beam is valid when its beam flag has the ignore bit (0x01) clear and its depth is finite
    and non-zero. GSF beam angles are positive to port; ``beam_angle_deg`` flips the sign.

    gsfpy's ctypes structure lists ``longitude`` before ``latitude``, so for these files the
    field called ``longitude`` holds the latitude. The reader decides from the data which way
    round they are (see ``meta["latlon_swapped"]`` and ``meta["latlon_evidence"]``).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Swath
        ``time_s`` POSIX from the ping time; ``position`` (lat, lon, 0); ``attitude`` the
        ping's roll, pitch, heading; ``flags`` the GSF beam flags. ``meta`` holds
        ``n_records`` (per record id), ``sensor_id``, ``heave_m``, ``tide_corrector_m``,
        ``depth_corrector_m``, ``height_m`` (NaN for 9999.99), ``travel_time_s``,
        ``quality_factor``, ``vertical_error_m`` (P, B, where present), the lat/lon decision.

    Raises
    ------
    ValueError
        Not a GSF file, truncated or corrupt records, or no swath pings.
    """
    from gsfpy import open_gsf
    from gsfpy.enums import RecordType

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    ping_id = int(RecordType.GSF_RECORD_SWATH_BATHYMETRY_PING)
    rows, n_records = [], {}
    try:
        gsf = open_gsf(path)
    except Exception as err:
        raise ValueError(f"{path}: not a GSF file or unreadable ({err})") from err
    with gsf:
        while True:
            try:
                data_id, records = gsf.read()
            except Exception as err:
                if getattr(err, "error_code", None) == GSF_EOF_CODE:
                    break
                raise ValueError(
                    f"{path}: truncated or corrupt after {sum(n_records.values())} records "
                    f"({len(rows)} pings): libgsf error {err}") from err
            rid = int(data_id.recordID)
            n_records[rid] = n_records.get(rid, 0) + 1
            if rid != ping_id:
                continue
            m = records.mb_ping
            nb = int(m.number_beams)
            if nb <= 0:
                continue
            row = {
                "time_s": m.ping_time.tv_sec + 1e-9 * m.ping_time.tv_nsec,
                "field_longitude": m.longitude, "field_latitude": m.latitude,
                "height": m.height, "heading": m.heading, "pitch": m.pitch, "roll": m.roll,
                "heave": m.heave, "course": m.course, "tide": m.tide_corrector,
                "depth_corrector": m.depth_corrector, "sensor_id": int(m.sensor_id),
            }
            for name, dtype in (("depth", np.float64), ("across_track", np.float64), ("along_track", np.float64),
                                ("beam_angle", np.float64), ("beam_flags", np.uint8), ("travel_time", np.float64),
                                ("quality_factor", np.float64), ("vertical_error", np.float64)):
                row[name] = _gsf_array(m, name, nb, dtype)
            for need in ("depth", "across_track"):
                if row[need] is None:
                    raise ValueError(f"{path}: ping {len(rows)} has no {need} array")
            rows.append(row)
    if not rows:
        raise ValueError(f"{path}: no swath bathymetry pings (records read: {n_records})")

    n_p, n_b = len(rows), max(len(r["depth"]) for r in rows)

    def stack(name, fill, dtype=np.float64):
        out = np.full((n_p, n_b), fill, dtype=dtype)
        for i, r in enumerate(rows):
            if r[name] is not None:
                out[i, : len(r[name])] = r[name]
        return out

    depth, across = stack("depth", np.nan), stack("across_track", np.nan)
    along = stack("along_track", 0.0)
    flags = stack("beam_flags", GSF_IGNORE_BEAM, np.uint8)  # missing slots count as ignored
    angle = -stack("beam_angle", np.nan)  # GSF: positive to port; ours: positive to starboard
    points = np.stack([along, across, depth], axis=-1)  # (P, B, 3)
    valid = ((flags & GSF_IGNORE_BEAM) == 0) & np.isfinite(points).all(axis=2) & (depth != 0.0)

    per_ping = {k: np.array([r[k] for r in rows], dtype=np.float64)
                for k in ("time_s", "field_longitude", "field_latitude", "height", "heading", "pitch",
                          "roll", "heave", "course", "tide", "depth_corrector")}
    swapped, evidence = _gsf_latlon_swapped(per_ping["field_longitude"], per_ping["field_latitude"],
                                            per_ping["course"], per_ping["heading"])
    lat, lon = ((per_ping["field_longitude"], per_ping["field_latitude"]) if swapped
                else (per_ping["field_latitude"], per_ping["field_longitude"]))
    position = np.column_stack([lat, lon, np.zeros(n_p)])
    attitude = np.column_stack([np.deg2rad(per_ping["roll"]), np.deg2rad(per_ping["pitch"]),
                                np.mod(np.deg2rad(per_ping["heading"]), 2 * np.pi)])
    height = per_ping["height"].copy()
    height[np.abs(height - 9999.99) < 1e-6] = np.nan
    meta = {
        "format": "GSF (gsfpy)",
        "n_records": dict(sorted(n_records.items())),
        "sensor_id": rows[0]["sensor_id"],
        "latlon_swapped": bool(swapped),
        "latlon_evidence": evidence,
        "heave_m": per_ping["heave"],
        "tide_corrector_m": per_ping["tide"],
        "depth_corrector_m": per_ping["depth_corrector"],
        "height_m": height,
        "course_deg": per_ping["course"],
        "time_reference": "POSIX UTC (GSF ping time)",
        "origin": "vertical datum of the GSF depths (correctors applied); position[:, 2] = 0",
    }
    for name, key in (("travel_time", "travel_time_s"), ("quality_factor", "quality_factor"),
                      ("vertical_error", "vertical_error_m")):
        if all(r[name] is not None for r in rows):
            meta[key] = stack(name, np.nan)
    return Swath(points, valid, per_ping["time_s"], position, attitude, angle, f"{path.name} (GSF)",
                 flags=flags, meta=meta)


# --------------------------------------------------------------------------------------------
# Kongsberg .all

_XYZ88_BEAM = np.dtype([("z", "<f4"), ("y", "<f4"), ("x", "<f4"), ("window", "<u2"), ("quality", "u1"),
                        ("incidence_adj", "i1"), ("detection", "u1"), ("cleaning", "i1"), ("reflectivity", "<i2")])
_ATTITUDE_ENTRY = np.dtype([("dt_ms", "<u2"), ("status", "<u2"), ("roll", "<i2"), ("pitch", "<i2"),
                            ("heave", "<i2"), ("heading", "<u2")])


def _all_time(date: int, ms: int) -> float:
    return _posix(date // 10000, (date // 100) % 100, date % 100, 0, 0, 0) + 1e-3 * ms


def read_kongsberg_all(path, *, combine_heads: bool = True) -> Swath:
    """Read the XYZ88 soundings of a Kongsberg EM ``.all`` file, with position and attitude.

    Datagrams (little-endian): a u32 length (bytes that follow), STX 0x02, type byte, EM
    model (u16), date (u32, yyyymmdd), time (u32, ms since midnight), counter (u16), system
    serial (u16), body, ETX 0x03 and a u16 checksum (sum of the bytes between STX and ETX),
    which is verified. XYZ88 ('X'): heading (0.01 deg), sound speed (0.1 m/s), transmit
    transducer depth (f32 m, re water level), beam count, ..., then 20 bytes per beam:
    depth z, across-track y, along-track x (f32 m, vessel frame, already levelled), window,
    quality, incidence adjustment, detection information, real-time cleaning, reflectivity.
    Position ('P'): latitude (i32, 1/2e7 deg), longitude (i32, 1/1e7 deg), ...; only the
    active system (descriptor bit 7) is used. Attitude ('A'): entries of ms offset, status,
    roll, pitch (0.01 deg), heave (cm), heading (0.01 deg); the sensor whose descriptor marks
    roll, pitch and heave as active (bits 1-3 clear) is used.

    Dual head: each head sends its own XYZ88 datagram with the same ping counter and time and
    its own system serial. With ``combine_heads`` (default) the datagrams of one ping are
    concatenated into one row, the head whose soundings lie further to port first (B = sum of
    the heads' beams, e.g. 2 x 256); a ping missing a head has that half invalid (NaN), and
    ``meta["heads_per_ping"]`` says how many heads each row has. With ``combine_heads=False``
    every datagram is its own row (``meta["head_serial"]`` per row), which is the "9 pings x
    256 beams" count of the data README for the Belgica file.

    Points are x, y, z as given by XYZ88 (origin: z from the transmit transducer, x and y
    from the vessel reference point); ``position[:, 2]`` is the transmit transducer depth.
    A beam is valid when detection information bit 7 is clear. ``beam_angle_deg`` is the
    geometric angle ``atan2(y, z)`` (XYZ88 does not carry the steering angle). The heading
    comes from XYZ88; roll and pitch are interpolated from the attitude datagrams (NaN where
    none lies within 0.2 s); the position is interpolated, extrapolated linearly up to 3 s
    beyond the first/last fix (``meta["position_extrapolated"]``), NaN beyond.

    Parameters
    ----------
    path : str or Path
    combine_heads : bool

    Returns
    -------
    Swath
        ``time_s`` POSIX from the datagram date and time; ``flags`` the detection
        information. ``meta`` holds ``datagram_counts`` (by type letter), ``ping_counter``,
        ``head_serials``, ``attitude_descriptor_used``, ``sensor_heading_rad`` (that sensor's
        heading at the pings, a check on the choice), ``heads_per_ping`` or ``head_serial``, ``sound_speed_m_s``,
        ``transducer_depth_m``, ``quality_factor``, ``cleaning`` (P, B), the counts of position
        and attitude datagrams used, and notes.

    Raises
    ------
    ValueError
        Not a Kongsberg .all file, truncated or corrupt datagrams, or no XYZ88 datagrams.
    """
    path, data = _read_bytes(path)
    if len(data) < 8 or data[4] != ALL_STX:
        raise ValueError(f"{path}: not a Kongsberg .all file: bad magic (no STX 0x02 in the first datagram)")
    counts, xyz, fixes, attitude_sets = {}, [], [], {}
    off = 0
    while off < len(data):
        if off + 4 > len(data):
            raise ValueError(f"{path}: truncated at byte {len(data)}: datagram length at byte {off} is cut")
        n, = struct.unpack_from("<I", data, off)
        end = off + 4 + n
        if n < 16 + 3:
            raise ValueError(f"{path}: datagram at byte {off} declares an impossible length of {n} bytes")
        if end > len(data):
            raise ValueError(f"{path}: truncated at byte {len(data)}: datagram at byte {off} declares {n} bytes, "
                             f"only {len(data) - off - 4} left")
        if data[off + 4] != ALL_STX or data[end - 3] != ALL_ETX:
            raise ValueError(f"{path}: corrupt datagram at byte {off}: missing STX/ETX")
        checksum, = struct.unpack_from("<H", data, end - 2)
        payload = np.frombuffer(data, np.uint8, end - 3 - (off + 5), off + 5)
        if (int(payload.sum(dtype=np.int64)) & 0xFFFF) != checksum:
            raise ValueError(f"{path}: corrupt datagram at byte {off}: checksum mismatch")
        dtype_byte, model, date, ms, counter, serial = struct.unpack_from("<BHIIHH", data, off + 5)
        key = chr(dtype_byte) if 32 <= dtype_byte < 127 else f"0x{dtype_byte:02X}"
        counts[key] = counts.get(key, 0) + 1
        t = _all_time(date, ms)
        body = off + 20
        if dtype_byte == ALL_XYZ88:
            heading, sound_speed, tx_depth, n_beams = struct.unpack_from("<HHfH", data, body)
            if body + 20 + 20 * n_beams > end - 3:
                raise ValueError(f"{path}: XYZ88 datagram at byte {off} too short for {n_beams} beams")
            beams = np.frombuffer(data, _XYZ88_BEAM, n_beams, body + 20)
            xyz.append({"t": t, "date": date, "ms": ms, "counter": counter, "serial": serial, "model": model,
                        "heading": heading * 0.01, "sound_speed": sound_speed * 0.1, "tx_depth": tx_depth,
                        "beams": beams.copy()})
        elif dtype_byte == ALL_POSITION:
            lat, lon, _q, _sog, _cog, _hdg, descriptor = struct.unpack_from("<iiHHHHB", data, body)
            fixes.append((t, lat / 2e7, lon / 1e7, descriptor))
        elif dtype_byte == ALL_ATTITUDE:
            n_entries, = struct.unpack_from("<H", data, body)
            if body + 2 + 12 * n_entries + 1 > end - 3:
                raise ValueError(f"{path}: attitude datagram at byte {off} too short for {n_entries} entries")
            entries = np.frombuffer(data, _ATTITUDE_ENTRY, n_entries, body + 2)
            descriptor = data[body + 2 + 12 * n_entries]
            attitude_sets.setdefault(descriptor, []).append(
                np.column_stack([t + 1e-3 * entries["dt_ms"], 0.01 * entries["roll"], 0.01 * entries["pitch"],
                                 0.01 * entries["heave"], 0.01 * entries["heading"]]))
        off = end
    if not xyz:
        raise ValueError(f"{path}: no XYZ88 ('X') datagrams; datagram types found: {counts}")

    serials = sorted({d["serial"] for d in xyz})
    mean_y = {s: float(np.nanmean(np.concatenate([d["beams"]["y"] for d in xyz if d["serial"] == s])))
              for s in serials}
    head_order = sorted(serials, key=lambda s: mean_y[s])  # port-most head first
    if combine_heads:
        groups: dict[tuple, dict] = {}
        for d in xyz:
            groups.setdefault((d["date"], d["ms"], d["counter"]), {})[d["serial"]] = d
        rows = list(groups.values())
        width = {s: max(len(d["beams"]) for d in xyz if d["serial"] == s) for s in head_order}
        slots = [(s, width[s]) for s in head_order]
    else:
        rows = [{d["serial"]: d} for d in xyz]
        slots = None
    n_p = len(rows)
    n_b = sum(w for _, w in slots) if combine_heads else max(len(d["beams"]) for d in xyz)
    fields = {k: np.full((n_p, n_b), np.nan) for k in ("x", "y", "z", "quality", "cleaning")}
    detection = np.full((n_p, n_b), ALL_INVALID_DETECTION, dtype=np.uint8)  # empty slots: invalid
    first = []
    for i, row in enumerate(rows):
        layout = slots if combine_heads else [(next(iter(row)), n_b)]
        col = 0
        for serial, w in layout:
            d = row.get(serial)
            if d is not None:
                b = d["beams"]
                for k in ("x", "y", "z"):
                    fields[k][i, col: col + len(b)] = b[k]
                fields["quality"][i, col: col + len(b)] = b["quality"]
                fields["cleaning"][i, col: col + len(b)] = b["cleaning"]
                detection[i, col: col + len(b)] = b["detection"]
            col += w
        first.append(row[min(row, key=lambda s: head_order.index(s))])
    time_s = np.array([d["t"] for d in first])
    points = np.stack([fields["x"], fields["y"], fields["z"]], axis=-1)  # (P, B, 3)
    valid = ((detection & ALL_INVALID_DETECTION) == 0) & np.isfinite(points).all(axis=2)
    beam_angle = np.rad2deg(np.arctan2(fields["y"], fields["z"]))

    notes = []
    active = [f for f in fixes if f[3] & 0x80]
    if fixes and not active:
        active = fixes
        notes.append("no position datagram marked active: all position systems used")
    if active:
        fx = np.array([f[:3] for f in active])
        latlon, extrapolated = _resample(fx[:, 0], fx[:, 1:3], time_s, max_gap_s=3.0, extrapolate_s=3.0)
    else:
        notes.append("no position datagrams: positions unknown")
        latlon, extrapolated = np.full((n_p, 2), np.nan), np.zeros(n_p, dtype=bool)
    position = np.column_stack([latlon, [d["tx_depth"] for d in first]])

    roll_pitch = np.full((n_p, 2), np.nan)
    sensor_heading = np.full((n_p, 1), np.nan)
    chosen = None
    if attitude_sets:
        active_sensors = [k for k in attitude_sets if (k & 0b1110) == 0]
        chosen = active_sensors[0] if active_sensors else sorted(attitude_sets)[0]
        if not active_sensors:
            notes.append(f"no attitude sensor marked active: used descriptor {chosen}")
        a = np.concatenate(attitude_sets[chosen])
        roll_pitch, _ = _resample(a[:, 0], np.deg2rad(a[:, 1:3]), time_s, max_gap_s=0.2)
        sensor_heading, _ = _resample(a[:, 0], np.deg2rad(a[:, 4:5]), time_s, max_gap_s=0.2, angle=True)
    heading = np.mod(np.deg2rad([d["heading"] for d in first]), 2 * np.pi)
    attitude = np.column_stack([roll_pitch, heading])

    meta = {
        "format": "Kongsberg .all (XYZ88)",
        "datagram_counts": dict(sorted(counts.items())),
        "n_xyz88_datagrams": len(xyz),
        "n_position_datagrams": len(fixes),
        "n_position_used": len(active),
        "n_attitude_datagrams": sum(len(v) for v in attitude_sets.values()),
        "attitude_descriptor_used": chosen,
        "sensor_heading_rad": sensor_heading[:, 0],
        "em_model": xyz[0]["model"],
        "ping_counter": np.array([d["counter"] for d in first]),
        "head_serials": head_order,
        "sound_speed_m_s": np.array([d["sound_speed"] for d in first]),
        "transducer_depth_m": position[:, 2].copy(),
        "quality_factor": fields["quality"],
        "cleaning": fields["cleaning"],
        "position_extrapolated": extrapolated,
        "time_reference": "POSIX UTC (datagram date and time)",
        "origin": "z from the transmit transducer, x/y from the vessel reference point; "
                  "position[:, 2] = transducer depth re water level",
        "notes": notes,
    }
    if combine_heads:
        meta["heads_per_ping"] = np.array([len(r) for r in rows])
        meta["head_beam_slices"] = {}
        col = 0
        for s, w in slots:
            meta["head_beam_slices"][s] = (col, col + w)
            col += w
    else:
        meta["head_serial"] = np.array([next(iter(r)) for r in rows])
    return Swath(points, valid, time_s, position, attitude, beam_angle, f"{path.name} (Kongsberg .all XYZ88)",
                 flags=detection, meta=meta)


# --------------------------------------------------------------------------------------------
# PLY / PCD point clouds

_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def _point_cloud_kind(path: Path) -> str:
    kind = path.suffix.lower().lstrip(".")
    if kind not in ("ply", "pcd"):
        raise ValueError(f"{path}: unsupported point-cloud format {path.suffix!r} (use .ply or .pcd)")
    return kind


def _check_ply(path: Path, data: bytes) -> int:
    """Parse a PLY header and check the body is complete; returns the vertex count."""
    if not (data.startswith(b"ply\n") or data.startswith(b"ply\r\n")):
        raise ValueError(f"{path}: not a PLY file: bad magic (does not start with 'ply')")
    end = data.find(b"end_header")
    if end < 0:
        raise ValueError(f"{path}: truncated or not a PLY file: no 'end_header'")
    body = data.index(b"\n", end) + 1 if b"\n" in data[end:] else len(data)
    fmt, elements = None, []
    for line in data[:end].decode("ascii", errors="replace").splitlines():
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            elements.append([words[1], int(words[2]), 0, False])
        elif words[0] == "property" and elements:
            if words[1] == "list":
                elements[-1][3] = True
            else:
                elements[-1][2] += _PLY_SIZES.get(words[1], 0)
    n_vertex = next((e[1] for e in elements if e[0] == "vertex"), 0)
    if fmt is None:
        raise ValueError(f"{path}: not a PLY file: no format line")
    if fmt.startswith("binary") and not any(e[3] for e in elements):
        need = sum(e[1] * e[2] for e in elements)
        if len(data) - body < need:
            raise ValueError(f"{path}: truncated at byte {len(data)}: the header announces {need} data bytes, "
                             f"{len(data) - body} present")
    elif fmt == "ascii":
        lines = sum(1 for ln in data[body:].splitlines() if ln.strip())
        if lines < sum(e[1] for e in elements):
            raise ValueError(f"{path}: truncated: {lines} data lines, the header announces {sum(e[1] for e in elements)}")
    return n_vertex


def _check_pcd(path: Path, data: bytes) -> int:
    """Parse a PCD header and check the body is complete; returns the point count."""
    head = {}
    pos = 0
    while pos < len(data):
        nl = data.find(b"\n", pos)
        nl = len(data) if nl < 0 else nl
        line = data[pos:nl].decode("ascii", errors="replace").strip()
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        key, _, value = line.partition(" ")
        if not key.isupper():
            raise ValueError(f"{path}: not a PCD file: unexpected header line {line[:40]!r}")
        head[key] = value.split()
        if key == "DATA":
            break
    if "DATA" not in head or "FIELDS" not in head:
        raise ValueError(f"{path}: not a PCD file or truncated header (no FIELDS/DATA lines)")
    n_points = int(head.get("POINTS", ["0"])[0])
    if head["DATA"][0] == "binary":
        sizes, count = head.get("SIZE", []), head.get("COUNT", ["1"] * len(head.get("SIZE", [])))
        need = n_points * sum(int(s) * int(c) for s, c in zip(sizes, count))
        if len(data) - pos < need:
            raise ValueError(f"{path}: truncated at byte {len(data)}: the header announces {need} data bytes, "
                             f"{len(data) - pos} present")
    elif head["DATA"][0] == "ascii":
        lines = sum(1 for ln in data[pos:].splitlines() if ln.strip())
        if lines < n_points:
            raise ValueError(f"{path}: truncated: {lines} data lines, the header announces {n_points}")
    return n_points


def read_point_cloud(path) -> np.ndarray:
    """Read a PLY or PCD point cloud (open3d's tensor I/O, full float64 precision).

    The header is checked first (magic, declared size against the bytes present), because
    open3d returns a partly filled cloud for a truncated PLY with only a warning.

    Returns
    -------
    (N, 3) float64
        Point coordinates (units of the file, usually metres).

    Raises
    ------
    ValueError
        Unsupported extension, not a PLY/PCD file, truncated, or no points.
    """
    import open3d as o3d

    path, data = _read_bytes(path)
    kind = _point_cloud_kind(path)
    declared = _check_ply(path, data) if kind == "ply" else _check_pcd(path, data)
    cloud = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in cloud.point:
        raise ValueError(f"{path}: open3d read no points (corrupt {kind.upper()} file?)")
    pts = cloud.point.positions.numpy().astype(np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"{path}: no points read")
    if len(pts) != declared:
        raise ValueError(f"{path}: read {len(pts)} points, the header announces {declared}")
    return pts


def write_point_cloud(path, points) -> Path:
    """Write an (N, 3) point cloud as PLY or PCD (binary, float64), chosen by the extension.

    Raises
    ------
    ValueError
        Wrong shape, an empty cloud, NaN or infinite coordinates, or an unsupported extension.
    OSError
        open3d could not write the file.
    """
    import open3d as o3d

    path = Path(path)
    _point_cloud_kind(path)
    pts = as_cloud(points, f"{path}: the cloud to write")
    cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.ascontiguousarray(pts)))
    if not o3d.t.io.write_point_cloud(str(path), cloud, write_ascii=False):
        raise OSError(f"{path}: open3d could not write the point cloud")
    return path
