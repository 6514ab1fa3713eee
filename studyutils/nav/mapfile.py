"""A survey map a hydrographer can open: georeferenced grids from one or many sonar files.

``python -m studyutils map`` reads a survey (one or more sonar files, a folder of them, a
datalist, or npz / PLY frames), densifies every frame with a diffusion checkpoint (or maps the
soundings as they are, ``method="raw"``), grids soundings and reconstruction with the robust
cell rule of :mod:`studyutils.nav.gridding` and writes the grid as CF-1.8 netCDF, GeoTIFF or
BAG, and the mapped points as LAS/LAZ or PLY::

    survey = open_survey(["line1.xtf", "line2.xtf"])          # Survey: sources, CRS, extent
    smap = survey_map(survey, recon, parts="map.nc.parts")    # SurveyMap: grid layers, cloud
    write_map(smap, "map.nc")                                 # or .tif / .bag

Opening the survey and planning its grid are :mod:`studyutils.nav.mapinputs`'s, writing the
grid :mod:`studyutils.nav.mapwriter`'s; this module maps the frames, and re-exports their names.

The survey (:func:`open_survey`). Every sonar file is drawn on one projected grid: the UTM zone
of the first file's first position, or the CRS the user names (:mod:`studyutils.io.crs`), with
the local frames relative to the first position, so the files of a survey mosaic into one
map. Each file's frames are cut by the frame rule (:mod:`studyutils.io.framing`). The grid
covers the survey's extent (a rectangle, not a square) at a cell size that follows the depth
(:func:`resolution_for`) unless one is named; its size is checked before any reconstruction.

Streaming and resuming. Frames are read one file at a time and reconstructed one at a time;
each finished frame's mapped points (cell, depth, variance, measured or not) go to a small
file in the ``parts`` folder, so an interrupted run (Ctrl-C) resumes where it stopped and ends
equal to an uninterrupted one; the grid is computed from the parts at the end, one frame's
arrays at a time. What stays in memory grows by 17 bytes per mapped point (33 when the points
are kept for a cloud output), not by the survey's beams.

Variances. A sounding's variance is the study sonar's model at its depth below the sensor
(:func:`studyutils.sim.sonar.range_sigma`, 1 cm + 0.15 % of range); a reconstructed point's is
the spread of its depth over ``samples`` reverse runs where S > 1, else the same sonar model,
plus the navigation map's ``variance_floor_m2`` (2.5e-3 m^2) either way.

The grid (:func:`to_dataset`): dims ``y`` (northing, rows) and ``x`` (easting, columns) in the
CRS's metres (``projection_y_coordinate`` / ``projection_x_coordinate``), a grid-mapping
variable ``crs`` (``crs_wkt``, EPSG code) for sonar files, and float32 layers with NaN on empty
cells: ``depth`` (``sea_floor_depth_below_sea_surface``, m, positive down), ``depth_std`` (its
standard error, ``ancillary_variables``), ``slope`` (rad) and ``roughness`` (m) from a plane fit
over 5 x 5 cells (:func:`studyutils.nav.elevation.plane_fit`, the navigation map's), and int32
``hits`` (observations in the estimate), ``measured`` (sonar soundings in the cell),
``reconstructed`` (reconstructed points kept), with the OctoMap backend also ``occupancy``.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections import deque
from dataclasses import asdict
from pathlib import Path

import numpy as np

from studyutils.io import frames as fio
from studyutils.nav import gridding
from studyutils.nav.mapinputs import (DATALIST_SUFFIXES, MAX_CELLS, SONAR_SUFFIXES, Survey, expand_inputs, open_survey,
                                      plan_grid, resolution_for)
from studyutils.nav.mapwriter import FORMATS, SurveyMap, to_dataset, write_map
from studyutils.nav.elevation import plane_fit
from studyutils.nav.occupancy import OctoMapOccupancy
from studyutils.nav.ptm import PTMConfig
from studyutils.recon.checkpoint import load_checkpoint
from studyutils.recon.survey import iter_survey
from studyutils.recon.uncertainty import check_samples
from studyutils.sim.sonar import SonarConfig, range_sigma
from studyutils.study import geometry
from studyutils.study.config import SamplingConfig

METHODS = ("diffusion", "raw")
VARIANCE_FLOOR_M2 = 2.5e-3
"""Added to every reconstructed point's variance (the navigation map's ``variance_floor_m2``)."""


def sounding_variance(depth_below_m: np.ndarray) -> np.ndarray:
    """Variance (m^2) of a sounding at ``depth_below_m`` under the sensor: the study sonar's range
    std (:func:`studyutils.sim.sonar.range_sigma`) at that range (a flat-seabed nadir model)."""
    return range_sigma(SonarConfig(), np.abs(np.asarray(depth_below_m, np.float64))) ** 2


PARTS_FORMAT = 2
"""The layout of a finished frame's npz (2: with the sensor position the occupancy layer's rays start at)."""


class Parts:
    """The finished frames of a map run, one small npz each, in a folder beside the output.

    The folder's ``manifest.json`` records what the parts were made from (the inputs' names,
    sizes and modification times, and every setting that changes a point); a run whose manifest
    differs refuses to reuse them (ValueError: remove the folder or change the output).
    """

    def __init__(self, folder, manifest: dict):
        self.folder = Path(folder)
        self.manifest = manifest
        mf = self.folder / "manifest.json"
        if mf.is_file():
            old = json.loads(mf.read_text())
            if old != manifest:
                raise ValueError(f"{self.folder} holds the finished frames of a run with other inputs or settings; "
                                 f"remove it to start afresh")
        else:
            self.folder.mkdir(parents=True, exist_ok=True)
            mf.write_text(json.dumps(manifest, indent=1, sort_keys=True))

    def path(self, k: int) -> Path:
        return self.folder / f"frame{k:06d}.npz"

    def done(self, k: int) -> bool:
        return self.path(k).is_file()

    def save(self, k: int, arrays: dict) -> None:
        tmp = self.folder / f".frame{k:06d}.tmp.npz"
        np.savez(tmp, **arrays)
        tmp.replace(self.path(k))

    def load(self, k: int) -> dict:
        with np.load(self.path(k)) as f:
            return {name: f[name] for name in f.files}

    def count(self) -> int:
        return len(list(self.folder.glob("frame*.npz")))

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def manifest_for(survey: Survey, settings: dict) -> dict:
    """What a run's parts depend on: each input's name, size and modification time, and ``settings``."""
    files = []
    for s in survey.sources:
        st = Path(s.path).stat()
        files.append([Path(s.path).name, st.st_size, int(st.st_mtime)])
    blob = json.dumps({"files": files, "settings": settings}, sort_keys=True, default=str)
    return {"files": files, "settings": json.loads(json.dumps(settings, default=str)),
            "key": hashlib.sha256(blob.encode()).hexdigest()[:16]}


def _frame_points(grid, crs_origin, frame, pose, out, out_var, surface: bool):
    """One frame's mapped points: measured soundings and gated reconstruction, as compact arrays."""
    n0, e0 = crs_origin
    world = geometry.to_world(frame, pose)  # (M, 3) local north, east, down
    below = world[:, 2] - pose[2, 3]
    cells_m = grid.cell_of(world[:, 1] + e0, world[:, 0] + n0)
    var_m = sounding_variance(below)
    parts = {"cell": [cells_m], "depth": [world[:, 2]], "var": [var_m], "measured": [np.ones(len(world), bool)],
             "east": [world[:, 1] + e0], "north": [world[:, 0] + n0]}
    if out is not None:
        w = geometry.to_world(out, pose)
        var = (sounding_variance(w[:, 2] - pose[2, 3]) if out_var is None else np.asarray(out_var, np.float64))
        var = var + VARIANCE_FLOOR_M2
        lo, hi = float(world[:, 2].min()), float(world[:, 2].max())
        keep = gridding.gate_reconstruction(w[:, 2], np.sqrt(var), (lo, hi), surface=surface)
        w, var = w[keep], var[keep]
        parts["cell"].append(grid.cell_of(w[:, 1] + e0, w[:, 0] + n0))
        parts["depth"].append(w[:, 2])
        parts["var"].append(var)
        parts["measured"].append(np.zeros(len(w), bool))
        parts["east"].append(w[:, 1] + e0)
        parts["north"].append(w[:, 0] + n0)
        parts["gated"] = np.array(int((~keep).sum()))
    arrays = {k: np.concatenate(v) for k, v in parts.items() if isinstance(v, list)}
    arrays["gated"] = parts.get("gated", np.array(0))
    arrays["sensor"] = np.asarray(pose[:3, 3], np.float64)  # local north, east, down: the rays' origin
    arrays["depth"] = arrays["depth"].astype(np.float32)
    arrays["var"] = arrays["var"].astype(np.float32)
    return arrays


def _map_source(src, k0: int, grid, origin_ne, surface: bool, recon, sampler: dict, store, memory, bar) -> int:
    """Map the frames of one file (survey frames ``k0``, ``k0 + 1``, ...) into ``store`` (or
    ``memory``), skipping the finished ones; returns the number of frames."""
    # the file's earlier frames, oldest first (X_{k-1} and a context model's past)
    previous, k = deque(maxlen=max(recon.cfg.past_frames, 1) if recon is not None else 1), k0
    for frame, pose, _t in src.frames():
        if not (store is not None and store.done(k)):
            out = var = None
            if recon is not None:
                out = _reconstruct_one(recon, frame, pose, list(previous) or None, k, **sampler)
                if sampler["samples"] > 1:
                    out, var = out
            arrays = _frame_points(grid, origin_ne, frame, pose, out, var, surface)
            if store is not None:
                store.save(k, arrays)
            else:
                memory[k] = arrays
        if bar is not None:
            bar.update(1)
        previous.append((frame, pose))
        k += 1
    return k - k0


def _file_job(job: dict) -> int:
    """One file of a survey on a Dask worker: reopen it as the main process did, load the
    checkpoint (one torch thread), write its finished frames to the parts folder."""
    import torch

    torch.set_num_threads(1)
    src = fio.open_frames(job["path"], pings_per_frame=job["pings_per_frame"], scale=job["scale"],
                          max_frames=job["max_frames"], crs=job["crs"], origin_ne=job["origin_ne"],
                          min_points=job["min_points"], train=job["train"])
    recon = None
    if job["checkpoint"] is not None:
        recon = load_checkpoint(job["checkpoint"], device="cpu")[0]
    store = Parts(job["parts"], job["manifest"])
    return _map_source(src, job["k0"], job["grid"], job["origin_ne"], job["surface"], recon, job["sampler"], store,
                       None, None)


def _run_jobs(jobs: list[dict], workers: int, scheduler: str | None, progress: bool) -> None:
    """Run the file jobs on Dask: an existing cluster at ``scheduler`` or a LocalCluster of
    ``workers`` single-threaded processes."""
    from dask.distributed import Client, LocalCluster, as_completed
    from tqdm.auto import tqdm

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               env={"OMP_NUM_THREADS": "1"})
    try:
        with Client(scheduler or cluster) as client:
            futures = client.map(_file_job, jobs, pure=False)
            bar = tqdm(total=sum(j["n_frames"] for j in jobs), desc="map (files on Dask)", disable=not progress)
            for fut in as_completed(futures):
                bar.update(fut.result())
            bar.close()
    finally:
        if cluster is not None:
            cluster.close()


def survey_map(survey: Survey, recon=None, *, grid: gridding.Grid | None = None, seed: int = 0,
               sampling: SamplingConfig | None = None, points: int | None = None,
               samples: int = 1, resolution_m: float | None = None, margin_m: float = 2.0,
               occupancy: str = "none", parts=None, keep_parts: bool = False, checkpoint=None,
               workers: int = 1, scheduler: str | None = None, keep_cloud: bool = True,
               progress: bool = False) -> SurveyMap:
    """Densify a survey (or not) and grid it (see the module doc).

    Parameters
    ----------
    survey : :func:`open_survey`'s :class:`Survey`.
    recon : a diffusion :class:`~studyutils.recon.pipeline.Reconstructor`, or None for the raw map.
    grid : the grid (default :func:`plan_grid` with ``resolution_m`` and ``margin_m``).
    seed, sampling, points, samples : the sampler's (as for ``reconstruct``; ``sampling`` default
        the checkpoint's, a :class:`~studyutils.study.config.SamplingConfig`); frame k of the
        survey draws its noise from ``reconstruct/<k>/noise`` whatever file it is in, and its
        X_{k-1} is the previous frame of the same file (none for a file's first), so the result
        does not depend on how the files are shared out.
    occupancy : ``"none"`` or ``"octomap"`` (the navigation map's occupancy layer at each cell's depth),
        built in this process from the finished frames in survey order, so that workers and
        resumed runs give the serial layer.
    parts : a folder for the finished frames (resumable runs; default: none, all in memory);
        removed at the end unless ``keep_parts``.
    checkpoint : the checkpoint's path (named in ``attrs``; the Dask workers load it).
    workers, scheduler : files in parallel on Dask (``workers`` > 1: a LocalCluster of that many
        processes; ``scheduler``: the address of a running cluster); the result equals the serial one.
    keep_cloud : keep the mapped points (``cloud``, ``cloud_variance``, ``cloud_measured``; else
        None): 16 more bytes per point in memory.
    """
    import tempfile

    from tqdm.auto import tqdm

    samples = check_samples(samples)
    if occupancy not in ("none", "octomap"):
        raise ValueError(f"occupancy must be 'none' or 'octomap', got {occupancy!r}")
    if recon is None and samples > 1:
        raise ValueError("samples > 1 needs a diffusion checkpoint (a raw map has no reverse runs)")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    parallel = workers > 1 or scheduler is not None
    if parallel and recon is not None and checkpoint is None:
        raise ValueError("parallel workers need the checkpoint's path (each loads it)")
    grid = grid or plan_grid(survey, resolution_m, margin_m)
    if recon is not None:
        sampling = recon.sampling if sampling is None else sampling
    settings = {"parts_format": PARTS_FORMAT, "method": "raw" if recon is None else "diffusion", "seed": seed,
                "sampling": None if recon is None else asdict(sampling), "points": points, "samples": samples, "grid": [grid.x0_m, grid.y0_m, grid.resolution_m, grid.nx, grid.ny],
                "checkpoint": Path(checkpoint).name if checkpoint else None,
                "frames": [[Path(s.path).name, s.n_frames, s.describe] for s in survey.sources]}
    scratch = None
    if parallel and parts is None:
        scratch = tempfile.mkdtemp(prefix="studyutils-map-")
        parts = scratch
    manifest = manifest_for(survey, settings)
    store = Parts(parts, manifest) if parts is not None else None
    memory: dict[int, dict] = {}
    occ = None
    if occupancy == "octomap":
        occ = OctoMapOccupancy(PTMConfig(occupancy_backend="octomap"))
    sampler = {"seed": seed, "sampling": sampling, "points": points, "samples": samples}
    k = 0
    if parallel:
        jobs = []
        for src in survey.sources:
            st = src.settings
            jobs.append({"path": str(src.path), "pings_per_frame": st.pings_per_frame if st else None,
                         "scale": st.scale if st else None, "max_frames": src.n_frames,
                         "crs": survey.crs.crs.to_wkt() if survey.crs is not None else None,
                         "origin_ne": survey.origin_ne if survey.crs is not None else None, "min_points": 16,
                         "train": survey.train,
                         "checkpoint": None if recon is None else str(checkpoint), "parts": str(parts),
                         "manifest": manifest, "k0": k, "grid": grid, "surface": survey.sonar, "sampler": sampler,
                         "n_frames": src.n_frames})
            k += src.n_frames
        _run_jobs(jobs, workers, scheduler, progress)
    else:
        bar = tqdm(total=survey.n_frames, desc="map", disable=not progress)
        try:
            for src in survey.sources:
                k += _map_source(src, k, grid, survey.origin_ne, survey.sonar, recon, sampler, store, memory, bar)
        finally:
            bar.close()
    load = (lambda i: memory[i]) if store is None else store.load
    if k == 0:
        raise ValueError("the survey holds no frame: nothing to map")
    names = ("cell", "depth", "var", "measured") + (("east", "north") if keep_cloud else ())
    cat, gated = {name: [] for name in names}, 0
    n0, e0 = survey.origin_ne
    for i in range(k):  # one frame's arrays at a time: the grid needs 17 bytes per point, the cloud 16 more
        c = load(i)
        if occ is not None:  # in survey order, in this process, whichever process mapped the frame
            occ.insert(np.column_stack([c["north"] - n0, c["east"] - e0, c["depth"]]), c["sensor"])
        for name in names:
            cat[name].append(c[name])
        gated += int(c["gated"])
        del c
    cat = {name: np.concatenate(v) for name, v in cat.items()}
    layers = gridding.grid_cells(grid, cat["cell"], cat["depth"], cat["var"], cat["measured"])
    if not np.isfinite(layers.depth).any():
        raise ValueError("no point of the survey fell on the grid: nothing to write")
    slope, rough = _plane_layers(layers.depth, grid.resolution_m)
    occ_layer = None
    if occ is not None:
        occ_layer = np.full(grid.shape, np.nan)
        ok = np.isfinite(layers.depth)
        gy, gx = np.meshgrid(grid.y, grid.x, indexing="ij")
        occ_layer[ok] = occ.occupancy(np.column_stack([gy[ok] - n0, gx[ok] - e0, layers.depth[ok]]))
    cloud = np.column_stack([cat["east"], cat["north"], cat["depth"].astype(np.float64)]) if keep_cloud else None
    attrs = {"method": settings["method"], "samples": samples, "resolution_m": grid.resolution_m,
             "frames": k, "points": int(len(cat["depth"])), "reconstructed_points_gated": gated,
             "cell_rule": (f"measured soundings alone where a cell holds >= {gridding.DENSE}, else with the "
                           f"reconstruction; median with a {gridding.GATE_K:g}-sigma outlier gate; mean of the kept"),
             "input": "; ".join(f"{Path(s.path).name}: {s.describe}" for s in survey.sources),
             "vertical_reference": ("the transducer's vertical reference (sea surface, no tide correction)"
                                    if survey.sonar else "z = 0 of the input's poses")}
    if recon is not None:
        attrs.update(checkpoint=Path(checkpoint).name if checkpoint else "", variant=recon.cfg.variant, seed=seed,
                     steps=int(sampling.sample_steps), guidance=float(sampling.guidance),
                     points_per_frame=int(points or recon.m))
    smap = SurveyMap(grid, layers, slope, rough, occ_layer, cloud, cat["var"] if keep_cloud else None,
                     cat["measured"] if keep_cloud else None,
                     survey.crs, k, attrs)
    if store is not None and (scratch is not None or not keep_parts):
        store.remove()
    return smap


def _reconstruct_one(recon, frame, pose, previous, k, *, seed, sampling, points, samples):
    """Frame ``k`` of the survey through :func:`~studyutils.recon.survey.iter_survey` (X_{k-1} the
    previous frame of the same file, none for a file's first; a context model's past frames the
    file's earlier frames), as a whole-survey run gives it."""
    return next(iter_survey(recon, [frame], [pose], seed=seed, sampling=sampling, points=points,
                            first=k, previous=previous, samples=samples))


def _plane_layers(depth: np.ndarray, resolution_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Slope (rad) and roughness (m) of the depth grid: the navigation map's 5 x 5 plane fit."""
    cfg = PTMConfig()
    valid = np.isfinite(depth)
    z_ref = float(np.round(np.nanmedian(depth))) if valid.any() else 0.0
    slope, _ = plane_fit(depth, valid, cfg.slope_window_cells, resolution_m, cfg.min_fit_cells, z_ref)
    _, rough = plane_fit(depth, valid, cfg.flatness_window_cells, resolution_m, cfg.min_fit_cells, z_ref)
    return slope, rough


__all__ = ["DATALIST_SUFFIXES", "FORMATS", "MAX_CELLS", "METHODS", "SONAR_SUFFIXES", "Parts", "Survey", "SurveyMap",
           "expand_inputs", "manifest_for", "open_survey", "plan_grid", "resolution_for", "sounding_variance",
           "survey_map", "to_dataset", "write_map"]
