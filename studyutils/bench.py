"""Runtime and memory of the system's modules (paper Table IV): timed in isolated processes.

This module measures the others (``sim``, ``recon``, ``nav``), so it sits above them, beside the
notebooks; the modules it measures are imported inside each benchmark, so that importing it stays
cheap and a benchmark's process loads only what it times.

Each benchmark runs in its own fresh Python process (``python -m studyutils.bench
<name> <json-args>``), so its peak memory is its own: the peak resident set size during the work
(the kernel's VmHWM, reset once the inputs are set up) minus the resident set size at that point.
Times are wall-clock medians over repeats after warm-up, with the 10th and 90th percentiles, on the
thread count of the process (``OMP_NUM_THREADS``).

Benchmarks:

* ``encoder``  the condition encoder (eps_c) on one frame and its predecessor (and the temporal
  attention, for the temporal variants);
* ``sampler``  one frame's reverse diffusion (``steps`` solver steps, guidance ``w``), on ``threads``
  torch threads (the sha256 of its points, so runs on other thread counts can be compared);
* ``terrain``  one terrain-map update with a reconstructed frame (r x N points), with any
  occupancy backend (or none) and ray truncation;
* ``occupancy`` not a timing: the labels of truncated rays against OctoMap's full rays;
* ``mppi``     one MPPI command with K samples on a terrain map.

In-process timings (:func:`timed`, :func:`time_repeats`, :func:`build_map_timed`) serve the
notebooks that time a step as they compute it (Figs. 7-8: the terrain modelling per frame).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def _rss_mb() -> float:
    """Current resident set size (MB); also resets the kernel's peak-RSS mark (VmHWM) to it.

    Writing 5 to /proc/self/clear_refs resets VmHWM (Linux >= 4.0), so :func:`_peak_mb` after
    the work sees the work's own peak, not the set-up's.
    """
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _peak_mb() -> float:
    """Peak resident set size (MB) since the last reset (VmHWM), else the process's lifetime peak."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def time_repeats(fn, repeats: int, warmup: int = 1) -> dict:
    """Median, p10, p90 (ms) of ``fn()`` over ``repeats`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - start))
    t = np.asarray(times)
    return {"median_ms": float(np.median(t)), "p10_ms": float(np.percentile(t, 10)),
            "p90_ms": float(np.percentile(t, 90)), "repeats": repeats}


def timed(fn, *args, **kwargs):
    """``(fn(*args, **kwargs), seconds)``: one wall-clock measurement."""
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start


def build_map_timed(frames_points, poses, config):
    """Fuse the frames into a fresh :class:`~studyutils.nav.ptm.TerrainMap` in order, timing each update.

    ``frames_points``: F sensor-frame clouds (N_i, 3); ``poses``: (F, 4, 4) sensor-to-world;
    ``config``: the map's :class:`~studyutils.nav.ptm.PTMConfig`. Returns the map and the (F,)
    wall time of each :meth:`~studyutils.nav.ptm.TerrainMap.update` (s), one scan per frame
    (paper Sec. V; the "terrain modelling" row of Table IV).
    """
    from studyutils.nav import ptm

    if len(frames_points) != len(poses):
        raise ValueError(f"need one pose per frame: {len(frames_points)} frames, {len(poses)} poses")
    tmap, took = ptm.TerrainMap(config), []
    for p, T in zip(frames_points, poses):
        took.append(timed(tmap.update, p, T)[1])
    return tmap, np.array(took)


def machine() -> dict:
    """The machine a timing ran on: architecture, CPU count, Python, ``OMP_NUM_THREADS``, processor
    (its model name where the system gives one)."""
    from studyutils.study.figures import cpu_model

    return {"machine": platform.machine(), "cpus": os.cpu_count(), "python": platform.python_version(),
            "omp_threads": os.environ.get("OMP_NUM_THREADS"), "processor": cpu_model()}


# ------------------------------------------------------------------------------ the benchmarks
def _setup_frame(preset: str, seed: int):
    from studyutils.sim import dataset as dsm
    from studyutils.study.config import get_preset

    cfg = get_preset(preset, seed)
    ds = dsm.build_dataset(cfg, "ur", progress=False)
    i = int(ds.indices("test")[0])
    return cfg, ds, i


def _condition(ds, i: int, cfg, recon) -> tuple[np.ndarray, np.ndarray]:
    """Frame i's condition as the study feeds the model (its checkpoint's past frames joined,
    :func:`studyutils.recon.methods.model_inputs`) and X_{i-1}."""
    from studyutils.recon import methods

    return methods.model_inputs(ds, i, cfg, past=recon.cfg.past_frames)


def bench_encoder(preset="full", seed=0, repeats=20, variant="ours"):
    import torch

    from studyutils.recon import sparse, threads
    from studyutils.recon.checkpoint import load_checkpoint, shipped_checkpoint

    cfg, ds, i = _setup_frame(preset, seed)
    recon, mcfg, _ = load_checkpoint(shipped_checkpoint("ur", variant, preset))
    frame, prev = _condition(ds, i, cfg, recon)
    c = torch.as_tensor(recon.prepare(frame), dtype=torch.float32)
    p = torch.as_tensor(recon.prepare(prev), dtype=torch.float32)
    net = recon.net
    base = _rss_mb()

    def run():
        with torch.no_grad(), threads.single_thread():
            origin = sparse.grid_origin([c, p], mcfg.model.voxel_m)
            pts, bat = torch.cat([c, p]), torch.cat([torch.zeros(len(c)), torch.ones(len(p))]).long()
            levels = net.encoder(sparse.voxelize(pts, bat, 2, mcfg.model.voxel_m, origin).tensor())
            if net.temporal is not None:
                l4 = levels[4]
                cur = l4.indices[:, 0] == 0
                pos = sparse.level_centres(l4.indices, 4, mcfg.model.voxel_m, origin)
                net.temporal(l4.features[cur], pos[cur], l4.indices[cur, 0], l4.features[~cur], pos[~cur],
                             l4.indices[~cur, 0] - 1, 1)

    out = time_repeats(run, repeats, warmup=3)
    out["peak_mb"] = max(0.0, _peak_mb() - base)
    return out


def bench_sampler(preset="full", seed=0, repeats=3, variant="ours", steps=None, guidance=None, tag="", ping=False,
                  threads=None):
    """One frame's reconstruction, conditioned as the study feeds the model (the dataset's N returns
    joined with the checkpoint's past frames); ``ping``: on the whole ping (~16,000 returns)
    instead, with the same output size. ``threads``: torch's thread count for the run (default:
    the process's); the sparse convolutions stay on one, the KD-tree queries use them all
    (:mod:`studyutils.recon.threads`: the same points)."""
    import torch

    if threads is not None:
        torch.set_num_threads(int(threads))

    from studyutils.recon.checkpoint import load_checkpoint, shipped_checkpoint

    cfg, ds, i = _setup_frame(preset, seed)
    recon, _, _ = load_checkpoint(shipped_checkpoint("ur", variant, preset, tag))
    if ping:
        from studyutils.sim.pings import survey_pings

        frame, prev = survey_pings(cfg, "ur")[i], ds.previous_in_frame(i).astype(float)
    else:
        frame, prev = _condition(ds, i, cfg, recon)
    c = recon.prepare(frame)
    p = recon.prepare(prev)
    sampling = recon.sampling.updated(sample_steps=steps, guidance=guidance)
    base = _rss_mb()
    last = {}

    def run():
        last["points"] = recon.reconstruct(c, p, sampling, torch.Generator().manual_seed(0))

    out = time_repeats(run, repeats, warmup=1)
    out["peak_mb"] = max(0.0, _peak_mb() - base)
    out["points_in"] = int(len(c))
    out["threads"] = torch.get_num_threads()
    out["points_sha256"] = hashlib.sha256(np.ascontiguousarray(last["points"]).tobytes()).hexdigest()
    return out


def bench_terrain(preset="full", seed=0, repeats=10, occupancy="octomap", **map_config):
    """One map update and layer read per call; ``map_config``: further
    :class:`~studyutils.nav.ptm.PTMConfig` fields (e.g. ``occupancy_free_depth_m=None`` for
    full rays)."""
    from studyutils.nav import ptm
    from studyutils.sim import dataset as dsm
    from studyutils.study.config import get_preset

    cfg = get_preset(preset, seed)
    nav = dsm.build_nav_survey(cfg, "ur", progress=False)
    pcfg = ptm.PTMConfig.from_tile(nav.tile, occupancy_backend=occupancy, **map_config)
    tmap = ptm.TerrainMap(pcfg)
    frames = nav.frames
    base = _rss_mb()
    k = {"i": 0}

    def run():  # the stitched GT frame stands in for a reconstruction: r x N points
        i = k["i"] % len(frames)
        tmap.update(frames.gt[i].astype(np.float64), frames.poses[i])
        tmap.layers()
        k["i"] += 7

    out = time_repeats(run, repeats, warmup=2)
    out["peak_mb"] = max(0.0, _peak_mb() - base)
    out["map_mb"] = tmap.nbytes() / 2**20
    out["points_per_frame"] = int(frames.gt.shape[1])
    out["occupancy_backend"], out["occupancy_free_depth_m"] = occupancy, pcfg.occupancy_free_depth_m
    return out


def occupancy_agreement(preset="full", seed=0, frames=6, free_depth_m=5.0, bands=(1.0, 2.0, 5.0)):
    """Labels of truncated rays (``free_depth_m``, :class:`~studyutils.nav.occupancy.BlockOccupancy`)
    against OctoMap's full rays, after ``frames`` consecutive survey frames (stitched GT).

    Probes every voxel of the columns the frames hit, from 1 m below the true seabed up to the
    highest band; per band (height above the seabed <= b m) over the voxels full rays know: the
    share with the same label, unknown with truncated rays, and with the other label."""
    from dataclasses import replace

    from studyutils.nav import ptm
    from studyutils.nav.occupancy import BlockOccupancy, OctoMapOccupancy
    from studyutils.sim import dataset as dsm
    from studyutils.study import geometry
    from studyutils.study.config import get_preset

    cfg = get_preset(preset, seed)
    nav = dsm.build_nav_survey(cfg, "ur", progress=False)
    pcfg = ptm.PTMConfig.from_tile(nav.tile, occupancy_free_depth_m=None)
    full, trunc = OctoMapOccupancy(pcfg), BlockOccupancy(replace(pcfg, occupancy_free_depth_m=free_depth_m))
    first = len(nav.frames.poses) // 3
    hits = []
    for i in range(first, first + frames):
        T = nav.frames.poses[i]
        world = geometry.to_world(nav.frames.gt[i].astype(np.float64), T)
        full.insert(world, T[:3, 3])
        trunc.insert(world, T[:3, 3])
        hits.append(world)
    res = pcfg.occupancy_resolution_m
    cols = np.unique(np.floor(np.concatenate(hits)[:, :2] / res).astype(np.int64), axis=0)
    cx, cy = (cols[:, 0] + 0.5) * res, (cols[:, 1] + 0.5) * res
    on = nav.surface.contains(cx, cy)
    cx, cy = cx[on], cy[on]
    heights = np.arange(-1.0, max(bands) + 1e-9, res)  # above the true seabed, m
    probe = np.c_[np.repeat(cx, len(heights)), np.repeat(cy, len(heights)),
                  (nav.surface.depth_at(cx, cy)[:, None] - heights).ravel()]
    h = np.tile(heights, len(cx))
    ref, lab = full.labels(probe), trunc.labels(probe)
    out = {"frames": frames, "free_depth_m": free_depth_m, "bands": {}}
    for b in bands:
        m = (h <= b) & (ref != -1)
        out["bands"][f"{b:g}"] = {"same": float(np.mean(lab[m] == ref[m])), "unknown": float(np.mean(lab[m] == -1)),
                                  "other_label": float(np.mean((lab[m] != -1) & (lab[m] != ref[m]))),
                                  "voxels": int(m.sum())}
    seabed = np.abs(h) < 1e-9
    out["seabed_voxel_occupied"] = {"full": float(np.mean(ref[seabed] == 1)), "truncated": float(np.mean(lab[seabed] == 1))}
    return out


def mppi_scene(preset="full", seed=0):
    """(terrain map, state, goal) of the MPPI benchmark: the URTerrain-like navigation tile's true
    surface, the vehicle 8 m above the seabed near one corner heading for the opposite one."""
    from studyutils.nav import ptm
    from studyutils.sim import dataset as dsm
    from studyutils.study.config import get_preset

    cfg = get_preset(preset, seed)
    nav = dsm.build_nav_survey(cfg, "ur", progress=False)
    tmap = ptm.TerrainMap.from_surface(nav.surface, ptm.PTMConfig.from_tile(nav.tile, occupancy_backend="none"))
    x0, x1, y0, y1 = nav.tile
    state = np.zeros(12)
    state[:2] = (x0 + 30, y0 + 30)
    state[2] = float(nav.surface.depth_at(state[0], state[1])) - 8.0
    state[5], state[6] = np.pi / 4, 1.67
    goal = np.array([x1 - 30, y1 - 30, state[2]])
    return tmap, state, goal


def bench_mppi(preset="full", seed=0, repeats=20, samples=512):
    from studyutils.nav import planner

    tmap, state, goal = mppi_scene(preset, seed)
    mppi = planner.MPPI(planner.MPPIConfig(num_samples=samples), seed=seed)
    base = _rss_mb()
    out = time_repeats(lambda: mppi.command(state, tmap, goal), repeats, warmup=3)
    out["peak_mb"] = max(0.0, _peak_mb() - base)
    out["samples"] = samples
    return out


def profile_sampler(preset="full", seed=0, variant="ours", steps=None, guidance=None, top: int = 8) -> dict:
    """Where one frame's sampling spends its time: cProfile's own time per function, as shares.

    Returns ``{"total_s": ..., "top": [(function, share of the total), ...]}`` over the ``top``
    functions by own time (the sparse convolutions are ``indice_conv``/``gather``/``scatter``,
    the index-pair building ``get_indice_pairs``, the condition matching ``_match``).
    """
    import cProfile
    import pstats

    import torch

    from studyutils.recon.checkpoint import load_checkpoint, shipped_checkpoint

    cfg, ds, i = _setup_frame(preset, seed)
    recon, _, _ = load_checkpoint(shipped_checkpoint("ur", variant, preset))
    frame, prev = _condition(ds, i, cfg, recon)
    c, p = recon.prepare(frame), recon.prepare(prev)
    sampling = recon.sampling.updated(sample_steps=steps, guidance=guidance)
    recon.reconstruct(c, p, sampling.updated(sample_steps=2), torch.Generator().manual_seed(0))  # warm-up
    prof = cProfile.Profile()
    prof.enable()
    recon.reconstruct(c, p, sampling, torch.Generator().manual_seed(0))
    prof.disable()
    stats = pstats.Stats(prof).stats  # {(file, line, name): (cc, nc, tottime, cumtime, callers)}
    total = sum(v[2] for v in stats.values())
    rows = sorted(((f"{k[2]} ({Path(k[0]).name}:{k[1]})", v[2] / total) for k, v in stats.items()),
                  key=lambda r: -r[1])[:top]
    return {"total_s": total, "top": rows}


BENCHMARKS = {"encoder": bench_encoder, "sampler": bench_sampler, "terrain": bench_terrain, "mppi": bench_mppi,
              "profile": profile_sampler, "occupancy": occupancy_agreement}


def run_isolated(name: str, timeout_s: float = 900, **kwargs) -> dict:
    """Run benchmark ``name`` in a fresh process and return its numbers (plus the machine)."""
    if name not in BENCHMARKS:
        raise ValueError(f"unknown benchmark {name!r}; choose one of {', '.join(BENCHMARKS)}")
    cmd = [sys.executable, "-m", "studyutils.bench", name, json.dumps(kwargs)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if done.returncode != 0:
        raise RuntimeError(f"benchmark {name} failed:\n{done.stderr[-3000:]}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result.update(machine())
    return result


if __name__ == "__main__":
    result = BENCHMARKS[sys.argv[1]](**json.loads(sys.argv[2] if len(sys.argv) > 2 else "{}"))
    print(json.dumps(result))
