"""GSF swath pings through ``gsfpy`` (libgsf): :func:`read_gsf`.

libgsf opens and reads the file itself, record by record, so nothing here holds the whole file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from studyutils.io.readers.common import Swath

GSF_IGNORE_BEAM = 0x01
"""GSF beam flag bit 0: the beam is ignored (rejected); bits 1-7 give the reason."""
GSF_EOF_CODE = -23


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


