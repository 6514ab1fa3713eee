"""Kongsberg EM ``.all`` datagrams: :func:`read_kongsberg_all` (XYZ88 soundings, position,
attitude; the two heads of a dual-head system combined per ping). The file is read through a
read-only memory map."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from studyutils.io.readers.common import Swath, _mapped, _posix, _resample

ALL_STX, ALL_ETX = 0x02, 0x03
ALL_XYZ88, ALL_POSITION, ALL_ATTITUDE = 0x58, 0x50, 0x41
ALL_INVALID_DETECTION = 0x80
"""Kongsberg detection-information bit 7: no valid detection for this beam."""
ALL_DATAGRAM_TYPES = frozenset(b"013ABCDEFGHIJKNOPRSTUWXYefhiklnr")
"""EM datagram type bytes (installation 'I'/'i', runtime 'R', XYZ88 'X', position 'P', attitude
'A', clock 'C', sound speed 'U'/'G', raw range and angle 'N'/'f', seabed image 'Y'/'S', water
column 'k', ...): what :func:`~studyutils.io.readers.sniff` accepts as the first datagram."""

_XYZ88_BEAM = np.dtype([("z", "<f4"), ("y", "<f4"), ("x", "<f4"), ("window", "<u2"), ("quality", "u1"),
                        ("incidence_adj", "i1"), ("detection", "u1"), ("cleaning", "i1"), ("reflectivity", "<i2")])
_ATTITUDE_ENTRY = np.dtype([("dt_ms", "<u2"), ("status", "<u2"), ("roll", "<i2"), ("pitch", "<i2"),
                            ("heave", "<i2"), ("heading", "<u2")])


def _all_time(date: int, ms: int) -> float:
    return _posix(date // 10000, (date // 100) % 100, date % 100, 0, 0, 0) + 1e-3 * ms


def _scan_all(path: Path, data) -> tuple[dict, list, list, dict]:
    """Walk the datagrams of ``data`` (bytes or a read-only map): checks length, STX/ETX and
    checksum of each; returns the type counts and the XYZ88, position and attitude contents
    (copies: nothing returned refers to ``data``)."""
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
    return counts, xyz, fixes, attitude_sets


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
    with _mapped(path) as (path, data):
        counts, xyz, fixes, attitude_sets = _scan_all(path, data)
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
