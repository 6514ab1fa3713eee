"""Sonar frames in and reconstructed frames out, for the ``reconstruct`` command.

A *frame* is what the model densifies: the soundings of one or more consecutive pings in a
sensor-like frame (x forward along the heading, y starboard, z down, the sensor at the origin),
with its pose, the 4 x 4 map from frame to world coordinates. :func:`open_frames` takes every
input the command accepts, recognised by content (:func:`studyutils.io.readers.sniff`), not by
suffix:

- **npz** with ``points`` (M, 3), ``frame`` (M,) and ``poses`` (F, 4, 4): frames already in their
  sensor coordinates (the format ``reconstruct`` writes, and the simulator's).
- **PLY / PCD**: one frame, identity pose.
- **XTF (R2Sonic), GSF, Kongsberg .all**: the swath is georeferenced
  (:meth:`~studyutils.io.readers.Swath.georeference`, north-east-down metres from the first
  position), its accepted beams (the reader's quality flags) grouped into frames of
  ``pings_per_frame`` consecutive pings, each placed with
  :func:`studyutils.io.realworld.place_frame`: heading = the pings' circular mean, origin above
  the frame's centroid at the median beam depth below the transducer, and an optional isotropic
  ``scale`` (model units per real metre) so a frame can be brought to the training footprint
  (``fig05_realworld`` measures what that changes). The pose is then a similarity transform.

Frames are produced one at a time (a generator), so the reconstruction streams; the XTF and
.all readers memory-map the file (libgsf reads a GSF itself), and the swath's beam arrays are held
in memory. :func:`write_frames` writes npz or PLY/PCD to a temporary
name beside the destination and renames it at the end: an error never leaves a partial file.
With per-point variances (``reconstruct --samples S``) the npz gains ``variance`` (sum M_i,)
and a PLY/PCD a scalar property ``variance`` per vertex (:func:`write_cloud`; CloudCompare and
open3d's tensor reader show it as a scalar field).
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from studyutils.io import framing, readers, realworld
from studyutils.io.crs import GridProjection
from studyutils.study import geometry
from studyutils.study.paths import atomic_path

SONAR_KINDS = ("xtf", "gsf", "all")
CLOUD_KINDS = ("ply", "pcd")
OUTPUT_SUFFIXES = (".npz", ".ply", ".pcd")


@dataclass
class FrameSource:
    """The frames of one input file, read lazily.

    ``frames()`` yields ``(points (M_i, 3) float64 in frame coordinates, pose (4, 4), time_s)``
    in order; ``time_s`` is the frame's mean ping time (POSIX s), NaN where the input has none.
    ``attrs``: what is known of the world frame, e.g. ``origin_latitude_deg`` and
    ``origin_longitude_deg`` of a sonar file's local north-east-down origin.
    """

    path: Path
    kind: str
    n_frames: int
    describe: str
    frames: Callable[[], Iterator[tuple[np.ndarray, np.ndarray, float]]]
    notes: list[str] = field(default_factory=list)
    attrs: dict = field(default_factory=dict)
    crs: object = None
    """Sonar files: the :class:`~studyutils.io.crs.GridProjection` of the frames' world (None:
    local metres)."""
    origin_ne: tuple | None = None
    """Sonar files: the (northing, easting) on that grid the world frame is relative to."""
    extent_ne: tuple | None = None
    """Sonar files: (north min, north max, east min, east max) of the used soundings, world metres."""
    depth_median_m: float | None = None
    """Sonar files: the median sounding depth."""
    geometry: object = None
    """Sonar files: the :class:`~studyutils.io.framing.SurveyGeometry` the frame rule measured."""
    settings: object = None
    """Sonar files: the frame rule's :class:`~studyutils.io.framing.FrameSettings`."""


def _check_points(path: Path, points: np.ndarray, what: str = "points") -> np.ndarray:
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{path}: {what} must be (M, 3), got {points.shape}")
    if len(points) == 0:
        raise ValueError(f"{path}: {what} is empty (no point to reconstruct)")
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise ValueError(f"{path}: {int(bad.sum())} {what} are NaN or inf")
    return points.astype(np.float64)


def _npz_source(path: Path) -> FrameSource:
    try:
        f = np.load(path, allow_pickle=False)
    except Exception as err:  # a corrupt zip or a member numpy cannot read
        raise ValueError(f"{path}: not a readable npz ({type(err).__name__}: {err})") from None
    with f:
        missing = [k for k in ("points", "frame", "poses") if k not in f.files]
        if missing:
            raise ValueError(f"{path} lacks {missing}; it needs points (M, 3), frame (M,), poses (F, 4, 4)")
        try:
            points, frame, poses = f["points"], f["frame"], f["poses"]
        except ValueError as err:
            raise ValueError(f"{path}: an array cannot be read without pickle ({err})") from None
    points = _check_points(path, np.asarray(points))
    if frame.shape != (len(points),):
        raise ValueError(f"{path}: points must be (M, 3) and frame (M,), got {points.shape} and {frame.shape}")
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"{path}: poses must be (F, 4, 4), got {poses.shape}")
    if not np.isfinite(poses).all():
        raise ValueError(f"{path}: poses hold NaN or inf")
    if not np.issubdtype(frame.dtype, np.integer):
        raise ValueError(f"{path}: frame must hold integer frame ids, got {frame.dtype}")
    if len(poses) == 0 or frame.min() < 0 or frame.max() >= len(poses):
        raise ValueError(f"{path}: frame ids must lie in 0..{len(poses) - 1}")
    counts = np.bincount(frame, minlength=len(poses))
    empty = np.flatnonzero(counts == 0)
    if len(empty):
        raise ValueError(f"{path}: frame(s) {empty[:10].tolist()} hold no point")
    poses = poses.astype(np.float64)

    def frames():
        for i in range(len(poses)):
            yield points[frame == i], poses[i], float("nan")

    return FrameSource(path, "npz", len(poses), f"npz, {len(poses)} frame(s), {len(points)} points", frames)


def _cloud_source(path: Path, kind: str) -> FrameSource:
    points = _check_points(path, np.asarray(readers.read(path), dtype=np.float64))

    def frames():
        yield points, np.eye(4), float("nan")

    return FrameSource(path, kind, 1, f"{kind.upper()}, one frame of {len(points)} points", frames)


def _swath_source(path: Path, kind: str, pings_per_frame: int | None, scale: float | None, min_points: int,
                  crs=None, origin_ne=None, train=None) -> FrameSource:
    swath = readers.read(path)
    projection = crs
    if swath.position_crs == "latlon" and (crs is None or not isinstance(crs, GridProjection)):
        projection = GridProjection.for_positions(swath.position[:, 0], swath.position[:, 1], crs)
    elif crs is not None and not isinstance(crs, GridProjection):
        projection = GridProjection.for_positions(np.zeros(1), np.zeros(1), crs)
    ned = swath.georeference(projection, origin_ne)  # (P, B, 3) grid north, east, down
    ok = swath.valid & np.isfinite(ned).all(axis=2) & np.isfinite(swath.attitude[:, 2])[:, None]
    n_p = swath.n_pings
    if not ok.any():
        raise ValueError(f"{path}: no accepted beam with a position and heading ({swath.source})")
    geom = framing.survey_geometry(swath, ned, ok)
    if train is None:
        raise ValueError(f"{path}: a sonar file's frames are cut to match the training frames: give the "
                         f"TrainingFrame (studyutils.sim.dataset.training_frame)")
    settings = framing.frame_settings(geom, train, scale, pings_per_frame)
    scale, pings_per_frame = settings.scale, settings.pings_per_frame
    starts = np.arange(0, n_p, pings_per_frame)
    windows = [(int(a), int(min(a + pings_per_frame, n_p))) for a in starts]
    kept = [(a, b) for a, b in windows if ok[a:b].sum() >= min_points]
    notes = list(settings.notes)
    if len(kept) < len(windows):
        notes.append(f"{len(windows) - len(kept)} of {len(windows)} ping windows hold fewer than {min_points} "
                     f"accepted beams and are skipped")
    if not kept:
        raise ValueError(f"{path}: no window of {pings_per_frame} pings holds {min_points} accepted beams")
    used = ned[ok]
    extent = (float(used[:, 0].min()), float(used[:, 0].max()), float(used[:, 1].min()), float(used[:, 1].max()))
    depth_median = float(np.median(used[:, 2]))
    known = np.isfinite(swath.position[:, :2]).all(axis=1)  # the origin georeference() takes
    first = int(np.argmax(known))
    if origin_ne is None:
        if projection is not None and swath.position_crs == "latlon":
            e0, n0 = projection.project(swath.position[first:first + 1, 0], swath.position[first:first + 1, 1])
            origin_ne = (float(n0[0]), float(e0[0]))
        else:
            origin_ne = (float(swath.position[first, 0]), float(swath.position[first, 1]))
    del swath, ned, ok, used  # frames() reads the file again: one file's beams in memory at a time

    def frames():
        sw = readers.read(path)
        pts_ned = sw.georeference(projection, origin_ne)
        good = sw.valid & np.isfinite(pts_ned).all(axis=2) & np.isfinite(sw.attitude[:, 2])[:, None]
        depth_below = sw.points[..., 2]  # (P, B) beam depth below the transducer, levelled frame
        for a, b in kept:
            sel = good[a:b]
            inp = pts_ned[a:b][sel]
            alt = float(np.median(depth_below[a:b][sel]))
            place = realworld.place_frame(inp, sw.attitude[a:b, 2], scale, max(alt, 1e-3) * scale)
            pose = np.eye(4)
            pose[:3, :3] = place.rotation / place.scale
            pose[:3, 3] = place.origin_ned
            yield place.to_frame(inp), pose, float(np.mean(sw.time_s[a:b]))

    desc = (f"{kind} ({geom.pings} pings x {geom.returns_per_ping:.0f} accepted beams, ping period "
            f"{1e3 * geom.ping_period_s:.0f} ms, depth about {depth_median:.0f} m); {len(kept)} frame(s): "
            f"{settings.describe(geom)}")
    attrs = {"origin_northing_m": origin_ne[0], "origin_easting_m": origin_ne[1]}
    if projection is not None:
        attrs["crs_epsg"] = projection.epsg or 0
    return FrameSource(path, kind, len(kept), desc, frames, notes, attrs, crs=projection, origin_ne=origin_ne,
                       extent_ne=extent, depth_median_m=depth_median, geometry=geom, settings=settings)


def open_frames(path, pings_per_frame: int | None = None, scale: float | None = None, min_points: int = 16,
                max_frames: int | None = None, crs=None, origin_ne=None, train=None) -> FrameSource:
    """The frames of ``path`` (npz, PLY/PCD, XTF, GSF or Kongsberg .all, by content).

    ``pings_per_frame`` and ``scale`` apply to sonar files (see the module doc); None (the
    default) lets the frame rule choose them from the survey (:mod:`studyutils.io.framing`,
    against ``train``, a :class:`~studyutils.io.framing.TrainingFrame`, which sonar files need:
    :func:`studyutils.sim.dataset.training_frame`). ``crs``: the map grid of a sonar file (a
    :class:`~studyutils.io.crs.GridProjection` or anything :func:`~studyutils.io.crs.parse_crs`
    takes; default the UTM zone of its first position); ``origin_ne``: the (northing, easting)
    its frames are relative to (default its first position; a survey of several files shares
    the first file's). A ping window with fewer than ``min_points`` accepted beams is skipped
    (and said so in ``notes``); ``max_frames`` keeps the first frames only. Raises
    FileNotFoundError or ValueError naming the file.
    """
    source = _open(path, pings_per_frame, scale, min_points, crs, origin_ne, train)
    if max_frames is not None:
        if max_frames < 1:
            raise ValueError(f"max frames must be at least 1, got {max_frames}")
        if max_frames < source.n_frames:
            whole = source.frames
            source.frames = lambda: itertools.islice(whole(), max_frames)
            source.notes.append(f"the first {max_frames} of {source.n_frames} frames only (--max-frames)")
            source.n_frames = max_frames
    return source


def _open(path, pings_per_frame: int | None, scale: float | None, min_points: int, crs=None, origin_ne=None,
          train=None) -> FrameSource:
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"input {path} is a folder, not a file")
    if not path.is_file():
        raise FileNotFoundError(f"input {path} does not exist")
    if pings_per_frame is not None and pings_per_frame < 1:
        raise ValueError(f"pings per frame must be at least 1, got {pings_per_frame}")
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number, got {scale}")
    kind = readers.sniff(path)
    if kind == "npz":
        return _npz_source(path)
    if kind in CLOUD_KINDS:
        return _cloud_source(path, kind)
    return _swath_source(path, kind, pings_per_frame, scale, min_points, crs, origin_ne, train)


def check_output(dest, suffixes: tuple[str, ...] = OUTPUT_SUFFIXES) -> Path:
    """Refuse, before any work, an output whose suffix is not one of ``suffixes`` or whose folder
    is missing or not writable."""
    dest = Path(dest)
    if dest.suffix.lower() not in suffixes:
        raise ValueError(f"output {dest}: the suffix must be one of {', '.join(suffixes)}")
    if dest.is_dir():
        raise ValueError(f"output {dest} is a folder")
    folder = dest.parent
    if not folder.is_dir():
        raise FileNotFoundError(f"output folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise PermissionError(f"output folder {folder} is not writable")
    return dest


def write_cloud(path, points: np.ndarray, variance: np.ndarray | None = None) -> Path:
    """Write an (N, 3) cloud as PLY/PCD (binary, float64) at ``path`` (not atomic: see
    :func:`atomic_path`); with ``variance`` (N,) m^2 each vertex carries a float32 scalar
    property ``variance``."""
    if variance is None:
        return readers.write_point_cloud(path, points)
    import open3d as o3d

    pts = np.asarray(points, dtype=np.float64)
    var = np.asarray(variance, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or var.shape != (len(pts),):
        raise ValueError(f"{path}: need a non-empty (N, 3) cloud and (N,) variances, got {pts.shape} and {var.shape}")
    if not (np.isfinite(pts).all() and np.isfinite(var).all()):
        raise ValueError(f"{path}: the cloud or its variances hold NaN or inf")
    cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.ascontiguousarray(pts)))
    cloud.point["variance"] = o3d.core.Tensor(np.ascontiguousarray(var[:, None]))
    if not o3d.t.io.write_point_cloud(str(path), cloud, write_ascii=False):
        raise OSError(f"{path}: open3d could not write the point cloud")
    return Path(path)


def write_frames(dest, outputs: list[np.ndarray], poses: np.ndarray, times_s: np.ndarray,
                 to_world: bool, variances: list[np.ndarray] | None = None) -> Path:
    """Write reconstructed frames to ``dest`` (npz or PLY/PCD), atomically.

    npz: ``points`` (sum M_i, 3) float32, ``frame`` (sum M_i,), ``poses`` (F, 4, 4), ``time_s``
    (F,), and ``coordinates`` ("frame" or "world"). With ``to_world`` the points are mapped by
    their poses (sonar files: north-east-down metres); otherwise they stay in each frame's
    coordinates (npz and cloud inputs, as before). PLY/PCD hold the points only (world for sonar
    files). ``variances``: one (M_i,) array per frame, the world-depth variance of each point
    (m^2, ``reconstruct --samples``), written as ``variance`` (sum M_i,) float32 in the npz and as
    a per-vertex scalar property in PLY/PCD; without it the files are as before.
    """
    dest = check_output(dest)
    pts = [geometry.to_world(o, p) if to_world else o for o, p in zip(outputs, poses)]
    cloud = np.concatenate(pts) if pts else np.zeros((0, 3))
    var = None
    if variances is not None:
        if len(variances) != len(outputs) or any(np.shape(v) != (len(o),) for v, o in zip(variances, outputs)):
            raise ValueError("variances must hold one (M_i,) array per frame")
        var = np.concatenate(variances) if len(variances) else np.zeros(0)
    with atomic_path(dest) as tmp:
        if dest.suffix.lower() == ".npz":
            extra = {} if var is None else {"variance": var.astype(np.float32)}
            with open(tmp, "wb") as f:
                np.savez(f, points=cloud.astype(np.float32),
                         frame=np.repeat(np.arange(len(outputs)), [len(o) for o in outputs]),
                         poses=np.asarray(poses, np.float64), time_s=np.asarray(times_s, np.float64),
                         coordinates=np.array("world" if to_world else "frame"), **extra)
        else:
            write_cloud(tmp, cloud, var)
    return dest
