"""R2Sonic bathymetry in XTF (QINSy packets): :func:`read_r2sonic_xtf`, and the residual gate
that decides which of its beams are valid, :func:`median_residual_gate`.

The XTF container is little-endian: a 1024-byte file header (first byte 0x7B), then packets,
each starting with the 14-byte header (magic 0xFACE, type, ..., total size). A type-65 packet
holds a 256-byte XTF ping header and then an R2Sonic BTH0 packet, which is big-endian: sections
H0 (time, sound speed, ping period), R0 (two-way travel times), A2 or A0 (beam angles), Q0
(4-bit quality per beam), I1, G0. Type 3 packets carry attitude (pitch, roll, heave, heading in
degrees), type 107 packets positions (latitude, longitude, altitude as doubles). The file is
read through a read-only memory map.

Q0 quality nibble (one per beam, 8 per big-endian u32, the first beam in the high nibble), bits
from high to low: 3 phase detect, 2 magnitude detect, 1 colinearity filter passed, 0 brightness
filter passed. Sources: the project's notes hold no BTH0 bit definitions (docs/data.md, "Real
multibeam files", says only that this reader decodes BTH0 itself); CIDCO-dev/MBES-lib (the
repository the R2Sonic test file comes from), ``src/datagrams/xtf/vendors/QuinsyR2Sonic.hpp`` @
e5bb2bf, documents Q0 as "8 groups of 4 flags bits (phase detect, magnitude detect, reserved,
reserved), packed left-to-right"; other public R2Sonic decoders quote R2Sonic's later text "(phase
detect, magnitude detect, colinearity, brightness)". On the San Francisco Bay file every beam is
0b1011 (phase) or 0b0111 (magnitude): the nibble says which detector was used and rejects nothing,
so the beams that are outliers have to be found from the data (:func:`median_residual_gate`).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from studyutils.io.readers.common import MAD_TO_STD, Swath, _level, _mapped, _posix, _resample

XTF_FILE_MAGIC = 0x7B
XTF_PACKET_MAGIC = 0xFACE
XTF_PACKET_HEADER_BYTES = 14
XTF_PING_HEADER_BYTES = 256
XTF_ATTITUDE = 3
XTF_QINSY_R2SONIC_BATHY = 65
XTF_POSITION = 107
XTF_NAV_UNITS_LATLON = 3

Q0_PHASE_DETECT, Q0_MAGNITUDE_DETECT, Q0_COLINEARITY, Q0_BRIGHTNESS = 0b1000, 0b0100, 0b0010, 0b0001
Q0_FILTERS = Q0_COLINEARITY | Q0_BRIGHTNESS

R2S_REJECT_NO_RANGE, R2S_REJECT_QUALITY, R2S_REJECT_NO_POINT, R2S_REJECT_RESIDUAL = 1, 2, 4, 8
R2S_REJECT_NAMES = {1: "no_range", 2: "quality", 4: "no_point", 8: "residual"}
R2S_REJECT_RULES = {
    R2S_REJECT_NO_RANGE: "no_range: two-way travel time not positive (or an empty beam slot)",
    R2S_REJECT_QUALITY: "quality: Q0 nibble without a detection (bits 3-2) or with a filter bit (1-0) clear",
    R2S_REJECT_NO_POINT: "no_point: point not finite (no attitude within 0.5 s of the ping)",
    R2S_REJECT_RESIDUAL: "residual: depth off the median of its neighbour pairs' means by more than gate_sd "
                         "robust std (median_residual_gate)",
}
"""Bits of ``meta["reject_rule"]`` of :func:`read_r2sonic_xtf`: every rule that rejected a beam."""

GATE_SD = 5.0
"""Default gate: 5 robust std. For Gaussian noise P(|r| > 5 sigma) = 5.7e-7, about 0.1 of the
236,288 beams of the San Francisco Bay file; the same 5 std that ``realworld.beam_angle_statistics``
calls gross."""
GATE_HALF_WINDOW = (3, 2)
"""Neighbourhood of the gate: pings p +- 3, beams b +- 2 (34 neighbours, 17 symmetric pairs)."""
GATE_MIN_PAIRS = 3
"""Fewest symmetric neighbour pairs for a beam to be tested: a median of 3 ignores one spoiled
pair. Inside the swath all 17 count; the first and last beam have the 3 along-track pairs; the
first and last ping only 2 across-track pairs, so they are not tested."""


def _xtf_header_bytes(data) -> int:
    """Size of the XTF file header from its first 1024 bytes: 1024, plus 1024 per further 8
    channel records (above 6)."""
    n_sonar, n_bathy = struct.unpack_from("<HH", data, 166)
    n_snip, n_fwd = data[170], data[171]
    n_echo, = struct.unpack_from("<H", data, 172)
    n_inter = data[174]
    n_chan = n_sonar + n_bathy + n_snip + n_fwd + n_echo + n_inter
    return 1024 + 1024 * int(np.ceil(max(0, n_chan - 6) / 8))


def _xtf_header_size(path: Path, data) -> int:
    """Size of the XTF file header, checked against the bytes present."""
    size = _xtf_header_bytes(data)
    if len(data) < size:
        raise ValueError(f"{path}: truncated at byte {len(data)}: the XTF file header needs {size} bytes")
    return size


def _parse_bth0(path: Path, data, start: int, limit: int, packet_at: int) -> dict:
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


def _scan_xtf(path: Path, data) -> tuple[dict, int, list, list, list, dict]:
    """Walk the packets of ``data`` (bytes or a read-only map); returns the file header, its
    navigation units, the decoded pings, attitude and position samples and the packet counts
    (copies: nothing returned refers to ``data``)."""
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
    return file_header, nav_units, pings, att, pos, counts


def median_residual_gate(depth, valid, *, k_sd: float = GATE_SD, half_window: tuple[int, int] = GATE_HALF_WINDOW,
                         min_pairs: int = GATE_MIN_PAIRS, min_scale_samples: int = 30, block_pings: int = 2048):
    """Beams whose depth is off a robust local estimate by more than ``k_sd`` robust std.

    The estimate for beam (p, b) is the median, over the symmetric pairs of neighbours
    ``(p + i, b + j)`` and ``(p - i, b - j)`` with ``|i| <= half_window[0]``,
    ``|j| <= half_window[1]``, ``(i, j) != (0, 0)`` and both beams valid, of the pair's mean
    depth; at least ``min_pairs`` pairs are needed. A pair's mean equals the centre's depth on
    any plane (whatever the slope), so on a locally planar seabed only noise is left, at the
    swath's edges and around missing beams too; an outlier spoils only its own pair, and the
    median ignores them while they spoil fewer than half the pairs. The residual is ``r = d -
    estimate``; its scale is per beam column, because the noise changes with beam angle and
    detector (magnitude near nadir, phase outside): ``sigma_b = 1.4826 MAD`` of column b's
    residuals over all pings (at least ``min_scale_samples`` and ``sigma_b > 0``, else the
    column is not tested). A beam is rejected when ``|r| > k_sd sigma_b``.

    Parameters
    ----------
    depth : (P, B) float, metres, positive down (any vertical reference shared by the pings).
    valid : (P, B) bool, the beams that take part (as neighbours and as candidates).
    k_sd : float, positive.

    Returns
    -------
    rejected : (P, B) bool, a subset of ``valid``.
    residual : (P, B) float64, metres; NaN where not tested.
    sigma : (B,) float64, metres; NaN for columns not tested.
    """
    d = np.asarray(depth, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    if d.ndim != 2 or ok.shape != d.shape:
        raise ValueError(f"need depth (P, B) and valid (P, B), got {d.shape}, {ok.shape}")
    if not k_sd > 0:
        raise ValueError(f"k_sd must be positive, got {k_sd}")
    ok = ok & np.isfinite(d)
    n_p, n_b = d.shape
    hp, hb = half_window
    pad = np.pad(np.where(ok, d, np.nan), ((hp, hp), (hb, hb)), constant_values=np.nan)
    pairs = [(i, j) for i in range(0, hp + 1) for j in range(-hb, hb + 1) if i > 0 or j > 0]
    residual = np.full((n_p, n_b), np.nan)
    for p0 in range(0, n_p, block_pings):  # bounded memory: (block, B, K) at a time
        p1 = min(p0 + block_pings, n_p)

        def shifted(i, j):
            return pad[hp + i + p0:hp + i + p1, hb + j:hb + j + n_b]

        mid = np.sort(np.stack([0.5 * (shifted(i, j) + shifted(-i, -j)) for i, j in pairs], axis=-1),
                      axis=-1)  # (p1 - p0, B, K) pair means, NaN (a beam of the pair invalid) last
        count = np.isfinite(mid).sum(axis=-1)  # (p1 - p0, B)
        lo = np.take_along_axis(mid, np.maximum(count - 1, 0)[..., None] // 2, axis=-1)[..., 0]
        hi = np.take_along_axis(mid, (count // 2)[..., None], axis=-1)[..., 0]
        tested = ok[p0:p1] & (count >= min_pairs)
        residual[p0:p1][tested] = (d[p0:p1] - 0.5 * (lo + hi))[tested]
    sigma = np.full(n_b, np.nan)
    for b in range(n_b):
        v = residual[:, b]
        v = v[np.isfinite(v)]
        if len(v) >= min_scale_samples:
            sigma[b] = MAD_TO_STD * np.median(np.abs(v - np.median(v)))
    sigma[~(sigma > 0)] = np.nan
    residual[:, np.isnan(sigma)] = np.nan
    with np.errstate(invalid="ignore"):
        rejected = np.abs(residual) > k_sd * sigma[None, :]
    return rejected, residual, sigma


def read_r2sonic_xtf(path, *, gate_sd: float | None = GATE_SD) -> Swath:
    """Read an XTF file of QINSy R2Sonic bathymetry (BTH0 in packet type 65).

    The packets are described in the module docstring. Geometry: range ``R = twtt * c / 2``
    with ``c`` the H0 sound speed; the beam vector ``R (0, sin(a + tilt), cos(a + tilt))`` in
    the sonar frame (``a`` the BTH0 angle, positive to starboard, ``tilt`` the H0 receiver
    mount tilt) is levelled with ``R_y(pitch) R_x(roll)``, the attitude linearly interpolated
    to the ping times. The origin is the sonar head; heave (positive up, from the attitude
    packets) goes into the origin depth, ``position[:, 2] = -heave`` (no static draft is
    recorded); on the San Francisco Bay file this lowers the along-track jitter of the nadir
    depth (adding heave would raise it). Sound-speed refraction and lever arms are not applied.

    Validity: a beam is valid when no rule rejects it (``meta["reject_rule"]`` holds, per beam,
    the bit of every rule that did; ``meta["reject_rules"]`` says what each bit means):

    1. ``no_range`` (1): its two-way travel time is positive;
    2. ``quality`` (2): its Q0 nibble reports a detection (bit 3 phase or bit 2 magnitude) and
       both filter bits (bit 1 colinearity, bit 0 brightness) are set (bits: module docstring);
    3. ``no_point`` (4): attitude is known within 0.5 s of the ping (else the point is NaN);
    4. ``residual`` (8), unless ``gate_sd`` is None: its depth below the mean surface
       (``z + position[:, 2]``) lies within ``gate_sd`` robust std (per beam column) of the
       median of the mean depths of its symmetric neighbour pairs, pings +-3 x beams +-2
       (:func:`median_residual_gate`); the first and last ping are not tested. On the San
       Francisco Bay file Q0 rejects nothing and this gate 0.41 % of the beams (0.16 % at
       |angle| < 30 deg, 0.49-0.66 % beyond): every beam more than 20 robust std off its local
       plane, and 79 % of those it rejects lie beyond 5 (``tests/test_readers_xtf_gate.py``).

    Parameters
    ----------
    path : str or Path
    gate_sd : float or None
        Threshold of the residual gate in robust std (default 5); None leaves the gate out
        (validity from the format's own fields only, no residual gate).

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
        pitch, heading, rad), ``file_header``, notes, ``reject_rule`` (P, B) uint8,
        ``reject_rules``, ``reject_counts`` ({rule name: beams}) and ``gate`` (None, or the
        gate's ``rule``, ``k_sd``, ``half_window``, ``min_pairs``, ``residual_m`` (P, B),
        ``sigma_m`` (B,), ``n_tested``, ``n_rejected``).

    Raises
    ------
    ValueError
        Not an XTF file, truncated, malformed packets, or no BTH0 packets.
    """
    with _mapped(path) as (path, data):
        file_header, nav_units, pings, att, pos, counts = _scan_xtf(path, data)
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
    rule = np.zeros((n_p, n_b), dtype=np.uint8)  # (P, B) bit mask of the rules that rejected a beam
    rule[~(twtt > 0)] |= R2S_REJECT_NO_RANGE
    detected = (quality & (Q0_PHASE_DETECT | Q0_MAGNITUDE_DETECT)) != 0
    filters_passed = (quality & Q0_FILTERS) == Q0_FILTERS
    rule[~(detected & filters_passed)] |= R2S_REJECT_QUALITY
    rule[~np.isfinite(points).all(axis=2)] |= R2S_REJECT_NO_POINT
    gate = None
    if gate_sd is not None:
        depth = points[..., 2] + position[:, 2:3]  # (P, B) below the mean surface: heave removed
        rejected, residual, sigma = median_residual_gate(depth, rule == 0, k_sd=gate_sd)
        rule[rejected] |= R2S_REJECT_RESIDUAL
        gate = {"rule": f"|depth - median of the means of the symmetric pairs of valid beams among pings "
                        f"+-{GATE_HALF_WINDOW[0]} x beams +-{GATE_HALF_WINDOW[1]}| > {gate_sd:g} x sigma_b "
                        f"(1.4826 MAD of beam column b's residuals)",
                "k_sd": float(gate_sd), "half_window": GATE_HALF_WINDOW, "min_pairs": GATE_MIN_PAIRS,
                "residual_m": residual, "sigma_m": sigma, "n_tested": int(np.isfinite(residual).sum()),
                "n_rejected": int(rejected.sum())}
    valid = rule == 0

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
        "reject_rule": rule,
        "reject_rules": dict(R2S_REJECT_RULES),
        "reject_counts": {name: int(((rule & bit) != 0).sum()) for bit, name in R2S_REJECT_NAMES.items()},
        "gate": gate,
    }
    crs = "latlon" if nav_units == XTF_NAV_UNITS_LATLON else "projected"
    return Swath(points, valid, time_s, position, attitude, np.rad2deg(angle), f"{path.name} (XTF/R2Sonic BTH0)",
                 flags=quality, meta=meta, position_crs=crs)
