"""A terrain map a hydrographer can open: a survey's multilayer map as a CF netCDF grid.

``python -m studyutils map`` reads a survey (any input of ``reconstruct``: npz frames with their
poses, PLY/PCD, or a raw sonar file), densifies every frame with a diffusion checkpoint (or maps
the input points as they are, ``method="raw"``), fuses the frames in order into the paper's
probabilistic terrain map (Sec. V; :class:`studyutils.nav.ptm.TerrainMap`) and writes its
layers as a CF-1.8 netCDF grid, plus the dense cloud as PLY/PCD::

    smap = survey_map(open_frames("line.xtf"), recon, samples=4)   # SurveyMap: map, hits, cloud
    ds = to_dataset(smap, {"history": "..."})                      # xarray.Dataset
    write_map(smap, "map.nc", attrs={"history": "..."}, cloud="dense.ply")

The tile. :class:`~studyutils.nav.ptm.PTMConfig` maps a square tile: here the smallest square on
the ``resolution_m`` grid that holds every mapped point with ``margin_m`` to spare
(:func:`tile_for`); the netCDF keeps the rows and columns that hold an observed cell or a hit.

Variances. With ``samples`` S > 1 every point carries the spread of its world depth over S
reverse runs (:mod:`studyutils.recon.uncertainty`) plus the map's ``variance_floor_m2`` (the
odometry and in-cell spread the floor stands for); otherwise the map's sonar model
(:func:`~studyutils.nav.elevation.point_variance`).

The grid (``to_dataset``). Dimensions ``x`` (north, m) and ``y`` (east, m) of the survey's local
north-east-down frame, the package's convention (axis 0 north): ``x`` carries CF's
``projection_y_coordinate`` and ``axis = "Y"``, ``y`` ``projection_x_coordinate`` and
``axis = "X"``, so a CF reader (GMT, xarray, Panoply) draws east across and north up. Variables,
float32 with ``_FillValue`` NaN on unobserved cells: ``depth`` (the elevation layer, m, positive
down as the map stores it), ``depth_std`` (the square root of its Kalman variance, m), ``slope``
(rad), ``roughness`` (the flatness layer: RMS plane-fit residual, m), ``hits`` (int32, points per
cell, 0 unobserved) and, with the OctoMap backend, ``occupancy`` (the occupancy probability of
the voxel at the cell's depth). For a sonar file the depth is below the transducer's vertical
reference (the sea surface, no tide), and the frame's origin (latitude, longitude) is a global
attribute.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from studyutils.nav.ptm import PTMConfig, TerrainMap

METHODS = ("diffusion", "raw")
MAX_CELLS = 4000 * 4000
"""Largest tile (cells) a map may take: the map holds six float64 layers of this size (0.8 GB)."""


def tile_for(points_world: np.ndarray, resolution_m: float, margin_m: float) -> tuple[float, float, float]:
    """(x0_m, y0_m, size_m) of the square tile on the ``resolution_m`` grid that holds every point.

    ``points_world`` (N, 3) north-east-down metres. The tile's corner lies on a multiple of the
    resolution and every point is at least ``margin_m`` from its edge.
    """
    p = np.asarray(points_world, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 2 or len(p) == 0 or not np.isfinite(p[:, :2]).all():
        raise ValueError(f"need a non-empty, finite (N, 3) cloud to place the tile, got shape {p.shape}")
    if not (resolution_m > 0 and math.isfinite(resolution_m)):
        raise ValueError(f"resolution must be a positive number of metres, got {resolution_m}")
    if not (margin_m >= 0 and math.isfinite(margin_m)):
        raise ValueError(f"margin must be a non-negative number of metres, got {margin_m}")
    lo, hi = p[:, :2].min(0) - margin_m, p[:, :2].max(0) + margin_m  # (2,) north, east
    corner = np.floor(lo / resolution_m)
    n = int(np.max(np.floor(hi / resolution_m) - corner)) + 1  # cells per side
    return float(corner[0] * resolution_m), float(corner[1] * resolution_m), n * resolution_m


@dataclass
class SurveyMap:
    """A survey's terrain map and what went into it.

    ``tmap``: the fused :class:`~studyutils.nav.ptm.TerrainMap`; ``hits`` (nx, ny) int64 points
    per cell; ``cloud`` (N, 3) the mapped points in world NED metres, ``cloud_variance`` (N,)
    their depth variance from the diffusion runs (m^2, None without ``samples``); ``attrs``:
    what to say about the map in the file (method, checkpoint, settings, the input).
    """

    tmap: TerrainMap
    hits: np.ndarray
    cloud: np.ndarray
    cloud_variance: np.ndarray | None
    n_frames: int
    attrs: dict = field(default_factory=dict)


def hit_counts(tmap: TerrainMap, points_world: np.ndarray) -> np.ndarray:
    """(nx, ny) int64: how many of ``points_world`` (N, 3) fall in each cell (the update's rule)."""
    cfg = tmap.config
    i = np.floor((points_world[:, 0] - cfg.x0_m) / cfg.resolution_m)
    j = np.floor((points_world[:, 1] - cfg.y0_m) / cfg.resolution_m)
    inside = (i >= 0) & (i < tmap.nx) & (j >= 0) & (j < tmap.ny)
    flat = i[inside].astype(np.int64) * tmap.ny + j[inside].astype(np.int64)
    return np.bincount(flat, minlength=tmap.nx * tmap.ny).reshape(tmap.shape)


def _reconstructed(source, recon, checkpoint, seed, steps, guidance, points, samples, workers, progress):
    """(frames, poses, variances or None) of the densified survey, each frame in its coordinates."""
    from studyutils.recon.survey import reconstruct_stream

    res = reconstruct_stream(recon, source.frames(), checkpoint=checkpoint, workers=workers, total=source.n_frames,
                             seed=seed, steps=steps, guidance=guidance, points=points, samples=samples,
                             progress=progress)
    return res.points, res.poses, res.variances


def survey_map(source, recon=None, *, checkpoint=None, seed: int = 0, steps: int | None = None,
               guidance: float | None = None, points: int | None = None, samples: int = 1, workers: int = 1,
               resolution_m: float = PTMConfig.resolution_m, margin_m: float = 2.0, occupancy: str = "none",
               progress: bool = False) -> SurveyMap:
    """Densify a survey (or not) and fuse it into a terrain map on a tile that holds it.

    Parameters
    ----------
    source : a :class:`~studyutils.io.frames.FrameSource` (:func:`~studyutils.io.frames.open_frames`).
    recon : a diffusion :class:`~studyutils.recon.pipeline.Reconstructor`, or None to map the
        input points as they are (``method = "raw"``; no outlier gate: the map's Mahalanobis gate
        is the only filter).
    checkpoint : the checkpoint's path (the worker processes load it; named in ``attrs``).
    seed, steps, guidance, points, samples, workers : as for ``reconstruct``
        (:func:`studyutils.recon.survey.iter_survey`); ``samples`` S > 1 gives every point the
        spread of S runs as its variance.
    resolution_m : cell size (default the paper's 0.5 m). margin_m : free border around the data.
    occupancy : ``"none"`` or ``"octomap"`` (adds the occupancy layer; its cost per
        20,000-point frame is the "terrain (OctoMap)" row of ``figures/tab4_runtime.json``).

    Returns
    -------
    :class:`SurveyMap`. Raises ValueError for a bad option, a raw map asked for samples, or a
    tile over :data:`MAX_CELLS` cells (choose a coarser resolution or fewer frames).
    """
    from studyutils.recon.uncertainty import check_samples

    samples = check_samples(samples)
    if occupancy not in ("none", "octomap"):
        raise ValueError(f"occupancy must be 'none' or 'octomap', got {occupancy!r}")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if recon is None:
        if samples > 1:
            raise ValueError("samples > 1 needs a diffusion checkpoint (a raw map has no reverse runs)")
        items = list(source.frames())
        frames, poses, spreads = [p for p, _, _ in items], np.stack([q for _, q, _ in items]), None
    else:
        frames, poses, spreads = _reconstructed(source, recon, checkpoint, seed, steps, guidance, points, samples,
                                                workers, progress)
    world = [f @ p[:3, :3].T + p[:3, 3] for f, p in zip(frames, poses)]  # (M_i, 3) NED
    cloud = np.concatenate(world)
    x0, y0, size = tile_for(cloud, resolution_m, margin_m)
    n = round(size / resolution_m)
    if n * n > MAX_CELLS:
        raise ValueError(f"the survey spans a {size:.0f} m tile: {n} x {n} cells at {resolution_m:g} m is over "
                         f"{MAX_CELLS} cells; choose a coarser --resolution or fewer frames (--max-frames)")
    cfg = PTMConfig(x0_m=x0, y0_m=y0, size_m=size, resolution_m=resolution_m, occupancy_backend=occupancy)
    variances = None if spreads is None else [v + cfg.variance_floor_m2 for v in spreads]
    tmap = TerrainMap(cfg)
    from tqdm.auto import tqdm

    for k in tqdm(range(len(frames)), desc="terrain map", disable=not progress):
        tmap.update(frames[k], poses[k], None if variances is None else variances[k])
    attrs = {"method": "raw" if recon is None else "diffusion", "samples": samples,
             "resolution_m": float(resolution_m), "occupancy_backend": occupancy, "frames": len(frames),
             "points": int(len(cloud)), **source.attrs}
    if recon is not None:
        attrs.update(checkpoint=Path(checkpoint).name if checkpoint else "", variant=recon.cfg.variant, seed=seed,
                     steps=int(steps or recon.cfg.sample_steps),
                     guidance=float(recon.cfg.guidance if guidance is None else guidance),
                     points_per_frame=int(points or recon.m))
    attrs["input"] = f"{Path(source.path).name}: {source.describe}"
    attrs["vertical_reference"] = ("the transducer's vertical reference (sea surface, no tide correction)"
                                   if source.kind in ("xtf", "gsf", "all") else "z = 0 of the input's poses")
    return SurveyMap(tmap, hit_counts(tmap, cloud), cloud, None if spreads is None else np.concatenate(spreads),
                     len(frames), attrs)


def _crop(smap: SurveyMap) -> tuple[slice, slice]:
    """Rows and columns of the map that hold an observed cell or a hit."""
    seen = np.isfinite(smap.tmap.height.reshape(smap.tmap.shape)) | (smap.hits > 0)
    if not seen.any():
        raise ValueError("no point of the survey fell on the map: nothing to write")
    rows, cols = np.flatnonzero(seen.any(1)), np.flatnonzero(seen.any(0))
    return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)


def to_dataset(smap: SurveyMap, attrs: dict | None = None, crop: bool = True):
    """The map as an :class:`xarray.Dataset` with CF-1.8 metadata (see the module doc).

    ``attrs``: global attributes to add (``history``, ``title``, ...). ``crop``: keep only the rows
    and columns holding data (else the whole tile).
    """
    import xarray as xr

    tmap, cfg = smap.tmap, smap.tmap.config
    layers = tmap.layers()
    rs, cs = _crop(smap) if crop else (slice(None), slice(None))
    f32 = lambda a: np.asarray(a[rs, cs], dtype=np.float32)  # noqa: E731
    dims = ("x", "y")
    sonar = "origin_latitude_deg" in smap.attrs
    depth_attrs = {"long_name": "seabed depth (the map's elevation layer, Kalman mean)", "units": "m",
                   "positive": "down", "comment": f"depth positive down below {smap.attrs.get('vertical_reference')}"}
    if sonar:
        depth_attrs["standard_name"] = "sea_floor_depth_below_sea_surface"
    data = {
        "depth": (dims, f32(layers["depth"]), depth_attrs),
        "depth_std": (dims, f32(np.sqrt(layers["variance"])),
                      {"long_name": "standard deviation of the seabed depth (square root of the Kalman variance)",
                       "units": "m"}),
        "slope": (dims, f32(layers["slope"]),
                  {"long_name": f"seabed slope, arctan of the plane-fit gradient over "
                                f"{cfg.slope_window_cells} x {cfg.slope_window_cells} cells", "units": "rad"}),
        "roughness": (dims, f32(layers["flatness"]),
                      {"long_name": f"seabed roughness (the map's flatness layer): RMS vertical residual of the "
                                    f"plane fit over {cfg.flatness_window_cells} x {cfg.flatness_window_cells} cells",
                       "units": "m"}),
        "hits": (dims, np.asarray(smap.hits[rs, cs], dtype=np.int32),
                 {"long_name": "mapped points per cell (before the map's gate)", "units": "1"}),
    }
    if tmap.occ is not None:
        depth = layers["depth"][rs, cs]
        gx, gy = np.meshgrid(tmap.x[rs], tmap.y[cs], indexing="ij")
        occ = np.full(depth.shape, np.nan)
        ok = np.isfinite(depth)
        occ[ok] = tmap.occupancy(np.column_stack([gx[ok], gy[ok], depth[ok]]))
        data["occupancy"] = (dims, occ.astype(np.float32),
                             {"long_name": "OctoMap occupancy probability of the voxel at the cell's depth",
                              "units": "1", "valid_min": np.float32(0.0), "valid_max": np.float32(1.0)})
    coords = {
        "x": ("x", tmap.x[rs], {"long_name": "northing of the cell centre in the survey's local frame",
                                "standard_name": "projection_y_coordinate", "units": "m", "axis": "Y"}),
        "y": ("y", tmap.y[cs], {"long_name": "easting of the cell centre in the survey's local frame",
                                "standard_name": "projection_x_coordinate", "units": "m", "axis": "X"}),
    }
    meta = {"Conventions": "CF-1.8",
            "title": "Probabilistic terrain map (depth, depth std, slope, roughness, hits)",
            "source": "studyutils (reproduction of 'Spatial-temporal Diffusion Model for Underwater Scene "
                      "Reconstruction with Application to AUV Navigation'), the map of Sec. V",
            "references": "Fankhauser et al. 2018 (elevation mapping); Hornung et al. 2013 (OctoMap)",
            "tile_x0_m": cfg.x0_m, "tile_y0_m": cfg.y0_m, "tile_size_m": cfg.size_m}
    for key, value in {**smap.attrs, **(attrs or {})}.items():
        meta[key] = value if isinstance(value, (str, int, float, np.integer, np.floating)) else str(value)
    ds = xr.Dataset({k: xr.Variable(*v) for k, v in data.items()},
                    coords={k: xr.Variable(*v) for k, v in coords.items()}, attrs=meta)
    return ds


def write_map(smap: SurveyMap, dest, attrs: dict | None = None, cloud=None) -> Path:
    """Write the map to ``dest`` (netCDF-3, xarray's scipy engine) and optionally the dense cloud
    to ``cloud`` (PLY/PCD, world NED metres, with a per-vertex ``variance`` when the map has one).

    Both are written to temporary names and renamed at the end: an error leaves no file.
    """
    from studyutils.io.frames import write_cloud
    from studyutils.study.paths import atomic_path

    ds = to_dataset(smap, attrs)
    encoding = {name: {"_FillValue": np.float32(np.nan)} for name in ds.data_vars if name != "hits"}
    encoding["hits"] = {"_FillValue": None}
    encoding.update({c: {"_FillValue": None} for c in ds.coords})
    dest = Path(dest)
    with atomic_path(dest) as tmp:
        if cloud is None:
            ds.to_netcdf(tmp, engine="scipy", encoding=encoding)
        else:
            with atomic_path(cloud) as tmp_cloud:
                write_cloud(tmp_cloud, smap.cloud, smap.cloud_variance)
                ds.to_netcdf(tmp, engine="scipy", encoding=encoding)
    return dest
