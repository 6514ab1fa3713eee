"""Readers for real multibeam (MBES) swath files, all returning one :class:`Swath` type.

The paper evaluates on real EM2040 swaths (Sec. VII-A); these readers turn the offline real
files of the data registry (docs/data.md, "Registry") into per-ping beam points, for noise and outlier
statistics and for hold-out ground truths:

* :func:`read_r2sonic_xtf`   XTF container, QINSy R2Sonic BTH0 packets (type 65), position
  (type 107) and attitude (type 3) packets; ranges from two-way travel time, roll and pitch
  applied here; outliers rejected by a median residual gate (the Q0 flags reject none).
* :func:`read_gsf`           GSF swath pings through ``gsfpy`` (depth, across/along track,
  beam flags, beam angles).
* :func:`read_kongsberg_all` Kongsberg ``.all`` datagrams: XYZ88 ('X') soundings, position
  ('P'), attitude ('A'); the two heads of a dual-head system combined per ping.
* :func:`read_point_cloud` / :func:`write_point_cloud`  PLY and PCD through open3d.
* :func:`sniff` / :func:`read`  the format from the file's first bytes (never the suffix), and
  the matching reader.

One module per format: ``common`` (:class:`Swath`, memory-mapped access, time-series and
rotation helpers), ``xtf``, ``gsf``, ``kongsberg``, ``ply``, and ``detect`` (sniff, read).
Readers that parse the raw bytes themselves (XTF, .all, the PLY/PCD header checks) map the file
read-only (``mmap``) instead of loading it.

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
  file and what is wrong; nothing partial is returned silently. A missing file: ValueError from
  the format readers (as before), FileNotFoundError from :func:`sniff` and :func:`read`.
"""

from studyutils.io.readers.common import MAD_TO_STD, WGS84_A_M, WGS84_E2, Swath
from studyutils.io.readers.detect import FORMATS, read, sniff
from studyutils.io.readers.gsf import GSF_EOF_CODE, GSF_IGNORE_BEAM, read_gsf
from studyutils.io.readers.kongsberg import (ALL_ATTITUDE, ALL_DATAGRAM_TYPES, ALL_ETX, ALL_INVALID_DETECTION,
                                             ALL_POSITION, ALL_STX, ALL_XYZ88, read_kongsberg_all)
from studyutils.io.readers.ply import read_point_cloud, write_point_cloud
from studyutils.io.readers.xtf import (GATE_SD, R2S_REJECT_RULES, XTF_ATTITUDE, XTF_FILE_MAGIC, XTF_NAV_UNITS_LATLON,
                                       XTF_PACKET_HEADER_BYTES, XTF_PACKET_MAGIC, XTF_PING_HEADER_BYTES, XTF_POSITION,
                                       XTF_QINSY_R2SONIC_BATHY, median_residual_gate, read_r2sonic_xtf)

__all__ = ["Swath", "read", "sniff", "FORMATS", "read_r2sonic_xtf", "read_gsf", "read_kongsberg_all",
           "read_point_cloud", "write_point_cloud", "median_residual_gate"]
