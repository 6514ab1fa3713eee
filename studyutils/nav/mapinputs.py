"""The survey a map is made of: inputs expanded, opened on one grid, the grid planned.

:func:`expand_inputs` turns files, folders and datalists into sonar files; :func:`open_survey`
opens each (:func:`studyutils.io.frames.open_frames`, its frames cut by the frame rule of
:mod:`studyutils.io.framing` to match the training frames) on one projected grid: the UTM zone
of the first file's first position, or the CRS the user names, with the local frames relative
to the first position, so the files of a survey mosaic into one map. :func:`plan_grid` covers
the survey's extent at a cell size that follows the depth (:func:`resolution_for`) unless one is
named, and checks its size before any reconstruction. :mod:`studyutils.nav.mapfile` maps the
survey, :mod:`studyutils.nav.mapwriter` writes the grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from studyutils.io import frames as fio
from studyutils.io.crs import GridProjection
from studyutils.io.frames import SONAR_KINDS
from studyutils.io.framing import TrainingFrame
from studyutils.nav import gridding
from studyutils.sim.dataset import training_frame
from studyutils.study import geometry
from studyutils.study.config import get_preset

MAX_CELLS = 4000 * 4000
"""Largest grid (cells) a map may take: about 16 bytes a cell in each of ten layers (2.6 GB)."""
SONAR_SUFFIXES = (".xtf", ".gsf", ".all", ".mb121", ".npz", ".ply", ".pcd")
"""File names a folder input picks up (each is then recognised by content)."""
DATALIST_SUFFIXES = (".txt", ".datalist", ".mb-1", ".list")
"""A text file of input paths, one per line (MB-System's datalist: a path, optionally a format
and a weight after it; ``#`` starts a comment; relative paths are relative to the list)."""


def resolution_for(depth_m: float) -> float:
    """The default cell size for a survey at ``depth_m``: the largest of 1, 2 and 5 x 10^k that is
    at most 5 % of the depth, and never below the paper's 0.5 m (10 m of water: 0.5 m; 200 m:
    10 m; 1,700 m: 50 m). A multibeam's footprint grows with depth (about 1.7 % of the depth per
    degree of beam width), and so must the cell for it to hold soundings."""
    target = 0.05 * float(depth_m)
    if not (target > 0.5):
        return 0.5
    k = math.floor(math.log10(target))
    return float(max(m * 10.0 ** k for m in (1, 2, 5) if m * 10.0 ** k <= target + 1e-12))


def expand_inputs(inputs) -> list[Path]:
    """The files of ``inputs`` (paths of files, folders or datalists), in order, each once.

    A folder gives its files with a :data:`SONAR_SUFFIXES` suffix, sorted by name; a datalist
    (:data:`DATALIST_SUFFIXES`) its listed paths. Raises FileNotFoundError for a missing path
    and ValueError for an empty folder or list.
    """
    out: list[Path] = []
    for item in [inputs] if isinstance(inputs, (str, Path)) else inputs:
        path = Path(item)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in SONAR_SUFFIXES)
            if not found:
                raise ValueError(f"input folder {path} holds no sonar or frame file ({', '.join(SONAR_SUFFIXES)})")
            out.extend(found)
        elif path.suffix.lower() in DATALIST_SUFFIXES and path.is_file():
            listed = []
            for line in path.read_text(errors="replace").splitlines():
                text = line.split("#", 1)[0].strip()
                if text:
                    p = Path(text.split()[0])
                    listed.append(p if p.is_absolute() else path.parent / p)
            if not listed:
                raise ValueError(f"datalist {path} lists no file")
            out.extend(expand_inputs(listed))
        elif not path.exists():
            raise FileNotFoundError(f"input {path} does not exist")
        else:
            out.append(path)
    seen, unique = set(), []
    for p in out:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(p)
    return unique


@dataclass
class Survey:
    """The files of a survey, opened on one grid.

    ``sources``: one :class:`~studyutils.io.frames.FrameSource` per file; ``crs``: their
    :class:`~studyutils.io.crs.GridProjection` (None for npz / PLY frames in local metres);
    ``origin_ne``: the (northing, easting) the frames are relative to; ``extent_ne``: (north min,
    north max, east min, east max) of every sounding, local metres; ``depth_m``: the median
    sounding depth; ``train``: the :class:`~studyutils.io.framing.TrainingFrame` the sonar files'
    frames were cut to match.
    """

    sources: list
    crs: object
    origin_ne: tuple
    extent_ne: tuple
    depth_m: float
    train: TrainingFrame | None = None

    @property
    def n_frames(self) -> int:
        return sum(s.n_frames for s in self.sources)

    @property
    def sonar(self) -> bool:
        return all(s.kind in SONAR_KINDS for s in self.sources)


def _frames_extent(source) -> tuple[tuple, float]:
    """Extent and median depth of an npz / cloud source, from its frames (held in memory)."""
    lo, hi, depths = np.full(3, np.inf), np.full(3, -np.inf), []
    for pts, pose, _ in source.frames():
        w = geometry.to_world(pts, pose)
        lo, hi = np.minimum(lo, w.min(0)), np.maximum(hi, w.max(0))
        depths.append(np.median(w[:, 2]))
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])), float(np.median(depths))


def open_survey(inputs, *, crs=None, scale: float | None = None, pings_per_frame: int | None = None,
                train=None, max_frames: int | None = None, min_points: int = 16) -> Survey:
    """Open every file of ``inputs`` (:func:`expand_inputs`) on one grid (see the module doc).

    ``scale`` / ``pings_per_frame``: the frame rule's numbers for every file (None: chosen per
    file from its own geometry); ``train``: the :class:`~studyutils.io.framing.TrainingFrame`
    to match (default the full preset's URTerrain-like frame,
    :func:`studyutils.sim.dataset.training_frame`); ``max_frames``: the first frames of the
    survey only.
    """
    train = train or training_frame(get_preset("full"))
    paths = expand_inputs(inputs)
    sources, proj, origin = [], None, None
    for path in paths:
        src = fio.open_frames(path, pings_per_frame=pings_per_frame, scale=scale, min_points=min_points,
                              crs=proj if proj is not None else crs, origin_ne=origin, train=train)
        if src.kind in fio.SONAR_KINDS:
            if proj is None:
                proj, origin = src.crs, src.origin_ne
        sources.append(src)
    kinds = {s.kind in fio.SONAR_KINDS for s in sources}
    if len(kinds) > 1:
        raise ValueError("a survey mixes sonar files with npz / PLY frames; map them apart (their frames "
                         "share no georeference)")
    if max_frames is not None:
        if max_frames < 1:
            raise ValueError(f"max frames must be at least 1, got {max_frames}")
        kept, left = [], max_frames
        for src in sources:
            if left <= 0:
                break
            if src.n_frames > left:
                src = fio.open_frames(src.path, pings_per_frame=pings_per_frame, scale=scale, min_points=min_points,
                                      max_frames=left, crs=proj if proj is not None else crs, origin_ne=origin,
                                      train=train)
            kept.append(src)
            left -= src.n_frames
        sources = kept
    extents, depths = [], []
    for src in sources:
        if src.extent_ne is not None:
            extents.append(src.extent_ne)
            depths.append(src.depth_median_m)
        else:
            ext, dep = _frames_extent(src)
            extents.append(ext)
            depths.append(dep)
    e = np.array(extents)
    extent = (float(e[:, 0].min()), float(e[:, 1].max()), float(e[:, 2].min()), float(e[:, 3].max()))
    if crs is not None and proj is None:
        proj = GridProjection.for_positions(np.zeros(1), np.zeros(1), crs)  # frames already in this CRS
        origin = (0.0, 0.0)
    return Survey(sources, proj, origin or (0.0, 0.0), extent, float(np.median(depths)), train)


def plan_grid(survey: Survey, resolution_m: float | None = None, margin_m: float = 2.0) -> gridding.Grid:
    """The grid of the survey's extent, on multiples of the cell size, in the CRS's coordinates
    (easting, northing); refused (ValueError) over :data:`MAX_CELLS` cells, before any work."""
    res = resolution_for(survey.depth_m) if resolution_m is None else float(resolution_m)
    if not (res > 0 and math.isfinite(res)):
        raise ValueError(f"resolution must be a positive number of metres, got {resolution_m}")
    if not (margin_m >= 0 and math.isfinite(margin_m)):
        raise ValueError(f"margin must be a non-negative number of metres, got {margin_m}")
    n0, e0 = survey.origin_ne
    ext = survey.extent_ne
    grid = gridding.Grid.covering((ext[0] + n0, ext[1] + n0, ext[2] + e0, ext[3] + e0), res, margin_m)
    if grid.nx * grid.ny > MAX_CELLS:
        raise ValueError(f"the survey spans {grid.nx * res:.0f} m x {grid.ny * res:.0f} m: {grid.nx} x {grid.ny} cells "
                         f"at {res:g} m is over {MAX_CELLS} cells; choose a coarser --resolution or fewer files")
    return grid
