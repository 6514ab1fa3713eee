"""PLY and PCD point clouds: :func:`read_point_cloud` / :func:`write_point_cloud` (open3d's
tensor I/O, full float64 precision), with the header checked against the bytes present."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from studyutils.io.readers.common import _count_nonblank_lines, _mapped
from studyutils.study.checks import as_cloud

CLOUD_KINDS = ("ply", "pcd")

_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def _point_cloud_kind(path: Path) -> str:
    kind = path.suffix.lower().lstrip(".")
    if kind not in CLOUD_KINDS:
        raise ValueError(f"{path}: unsupported point-cloud format {path.suffix!r} (use .ply or .pcd)")
    return kind


def _check_ply(path: Path, data) -> int:
    """Parse a PLY header and check the body is complete; returns the vertex count.

    ``data``: the file's bytes or a read-only map of them (only the header is copied).
    """
    if not (data[:4] == b"ply\n" or data[:5] == b"ply\r\n"):
        raise ValueError(f"{path}: not a PLY file: bad magic (does not start with 'ply')")
    end = data.find(b"end_header")
    if end < 0:
        raise ValueError(f"{path}: truncated or not a PLY file: no 'end_header'")
    newline = data.find(b"\n", end)
    body = newline + 1 if newline >= 0 else len(data)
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
        lines = _count_nonblank_lines(data, body)
        if lines < sum(e[1] for e in elements):
            raise ValueError(f"{path}: truncated: {lines} data lines, the header announces {sum(e[1] for e in elements)}")
    return n_vertex


def _check_pcd(path: Path, data) -> int:
    """Parse a PCD header and check the body is complete; returns the point count.

    ``data``: the file's bytes or a read-only map of them (only header lines are copied).
    """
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
        lines = _count_nonblank_lines(data, pos)
        if lines < n_points:
            raise ValueError(f"{path}: truncated: {lines} data lines, the header announces {n_points}")
    return n_points


def read_point_cloud(path, *, kind: str | None = None) -> np.ndarray:
    """Read a PLY or PCD point cloud (open3d's tensor I/O, full float64 precision).

    The header is checked first (magic, declared size against the bytes present, through a
    read-only memory map), because open3d returns a partly filled cloud for a truncated PLY
    with only a warning.

    Parameters
    ----------
    path : str or Path
    kind : {"ply", "pcd"} or None
        The format; None (default) takes it from the suffix. :func:`~studyutils.io.readers.read`
        passes the format sniffed from the content, so a renamed file reads too.

    Returns
    -------
    (N, 3) float64
        Point coordinates (units of the file, usually metres).

    Raises
    ------
    ValueError
        Unsupported extension (or ``kind``), not a PLY/PCD file, truncated, or no points.
    """
    import open3d as o3d

    with _mapped(path) as (path, data):
        if kind is None:
            kind = _point_cloud_kind(path)
        elif kind not in CLOUD_KINDS:
            raise ValueError(f"{path}: unsupported point-cloud format {kind!r} (use 'ply' or 'pcd')")
        declared = _check_ply(path, data) if kind == "ply" else _check_pcd(path, data)
    cloud = o3d.t.io.read_point_cloud(str(path), format=kind)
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
