"""Which format a file holds, from its first bytes (:func:`sniff`), and one entry point that
reads any sonar or point-cloud file (:func:`read`). The suffix is never consulted."""

from __future__ import annotations

import struct
import zipfile
from pathlib import Path

import numpy as np

from studyutils.io.readers.common import Swath
from studyutils.io.readers.gsf import read_gsf
from studyutils.io.readers.kongsberg import ALL_DATAGRAM_TYPES, ALL_ETX, ALL_STX, read_kongsberg_all
from studyutils.io.readers.ply import read_point_cloud
from studyutils.io.readers.xtf import XTF_FILE_MAGIC, XTF_PACKET_MAGIC, _xtf_header_bytes, read_r2sonic_xtf

FORMATS = {
    "xtf": "XTF (first byte 0x7B, packet magic 0xFACE right after the file header)",
    "gsf": "GSF (a header record, id 1, whose text starts 'GSF-v')",
    "all": "Kongsberg .all (u32 length, STX 0x02, a known datagram type, ETX 0x03 where it ends)",
    "ply": "PLY ('ply' and a line end)",
    "pcd": "PCD (first line '# .PCD' or 'VERSION')",
    "npz": "npz (zip magic 'PK\\x03\\x04', every member a .npy)",
}
"""The kinds :func:`sniff` returns, with the rule that recognises each."""
SONAR_KINDS = ("xtf", "gsf", "all")
CLOUD_KINDS = ("ply", "pcd")

_HEAD_BYTES = 1024
_ALL_MAX_FIRST_DATAGRAM = 1 << 24  # a cut first datagram is believed up to 16 MiB


def _is_xtf(f, head: bytes, size: int) -> bool:
    if len(head) < _HEAD_BYTES or head[0] != XTF_FILE_MAGIC:
        return False
    header = _xtf_header_bytes(head)
    if size < header + 2:
        return False
    f.seek(header)
    return struct.unpack("<H", f.read(2))[0] == XTF_PACKET_MAGIC


def _is_gsf(head: bytes) -> bool:
    if len(head) < 13:
        return False
    record_id, = struct.unpack_from(">I", head, 4)
    return (record_id & 0x003F_FFFF) == 1 and head[8:13] == b"GSF-v"


def _is_all(f, head: bytes, size: int) -> bool:
    if len(head) < 8 or head[4] != ALL_STX or head[5] not in ALL_DATAGRAM_TYPES:
        return False
    n, = struct.unpack_from("<I", head, 0)
    if n < 16 + 3:
        return False
    if size < 4 + n:  # the first datagram is cut: the reader will say so
        return n <= _ALL_MAX_FIRST_DATAGRAM
    f.seek(4 + n - 3)
    return f.read(1)[0] == ALL_ETX


def _is_npz(path: Path, head: bytes) -> bool:
    if head[:4] != b"PK\x03\x04":
        return False
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
    except (zipfile.BadZipFile, OSError) as err:
        raise ValueError(f"{path}: starts like a zip (npz) archive but its directory cannot be read "
                         f"(truncated?): {err}") from err
    return bool(names) and all(n.endswith(".npy") for n in names)


def sniff(path) -> str:
    """The format of ``path`` from its content: one of ``"xtf"``, ``"gsf"``, ``"all"``, ``"ply"``,
    ``"pcd"``, ``"npz"`` (the rules in :data:`FORMATS`; the suffix is not looked at).

    Only the first bytes are read (1 KiB, plus 2 bytes at the end of an XTF header and 1 byte
    at the end of the first .all datagram; the central directory of a zip). A file whose start
    is intact but which is cut further on is still recognised; its reader then refuses it.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    IsADirectoryError
        ``path`` is a folder.
    ValueError
        No rule matches (the message names the file and the formats accepted), or a zip whose
        directory cannot be read.
    """
    path = Path(path)
    kinds, size, head = _matching_kinds(path)
    if len(kinds) == 1:
        return kinds[0]
    if kinds:  # the rules are exclusive by construction; refuse rather than guess
        raise ValueError(f"{path}: ambiguous content, matches the rules of {', '.join(kinds)}")
    what = "an empty file" if size == 0 else f"{size} bytes starting {head[:8]!r}"
    raise ValueError(f"{path}: not a recognised file ({what}); accepted by content: "
                     + "; ".join(f"{k}: {v}" for k, v in FORMATS.items()))


def _matching_kinds(path: Path) -> tuple[list[str], int, bytes]:
    """Every kind whose rule matches ``path`` (exactly one for a supported file), its size and
    its first bytes."""
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a folder, not a file")
    kinds = []
    with open(path, "rb") as f:
        head = f.read(_HEAD_BYTES)
        size = path.stat().st_size
        if _is_xtf(f, head, size):
            kinds.append("xtf")
        if _is_gsf(head):
            kinds.append("gsf")
        if _is_all(f, head, size):
            kinds.append("all")
    if head[:4] == b"ply\n" or head[:5] == b"ply\r\n":
        kinds.append("ply")
    if head.startswith(b"# .PCD") or head.startswith(b"VERSION"):
        kinds.append("pcd")
    if _is_npz(path, head):
        kinds.append("npz")
    return kinds, size, head


def read(path, **kw) -> Swath | np.ndarray:
    """Read a sonar or point-cloud file of any supported format, chosen by :func:`sniff`.

    ``xtf`` -> :func:`read_r2sonic_xtf`, ``gsf`` -> :func:`read_gsf`, ``all`` ->
    :func:`read_kongsberg_all` (each a :class:`Swath`); ``ply`` / ``pcd`` ->
    :func:`read_point_cloud` with the sniffed kind (an (N, 3) float64 array, whatever the
    suffix). ``kw`` goes to that reader (e.g. ``gate_sd`` for XTF, ``combine_heads`` for .all).
    An npz is recognised by :func:`sniff` but not read here: it holds arrays of any layout, so
    the caller branches on ``sniff(path) == "npz"`` and loads it with ``numpy.load``.

    Raises
    ------
    FileNotFoundError, IsADirectoryError, ValueError
        As :func:`sniff`; ValueError for an npz; the reader's ValueError for a truncated or
        corrupt file.
    """
    path = Path(path)
    kind = sniff(path)
    if kind == "xtf":
        return read_r2sonic_xtf(path, **kw)
    if kind == "gsf":
        return read_gsf(path, **kw)
    if kind == "all":
        return read_kongsberg_all(path, **kw)
    if kind in CLOUD_KINDS:
        return read_point_cloud(path, kind=kind, **kw)
    raise ValueError(f"{path}: an npz archive (numpy arrays), not a sonar or point-cloud file: load it with numpy.load")
