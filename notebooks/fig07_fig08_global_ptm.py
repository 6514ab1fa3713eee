# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Figs. 7 and 8: global terrain point maps and depth-error maps of the probabilistic terrain map
#
# **Reproduces:** paper Sec. VII-C, Fig. 7 (the global point maps stitched from the GT and the
# reconstructed frames along the AUV track, coloured by height) and Fig. 8 (the error of each
# method's probabilistic terrain depth map), plus the time of each map update inside the mapping
# run (the per-module timing of Table IV's "terrain modelling" row is `tab4_runtime`'s). The map
# is the PTM of Sec. V (`studyutils.nav.ptm`): OctoMap occupancy and a Kalman elevation layer,
# 250 m x 250 m at 0.5 m, updated frame by frame with the odometry pose.
#
# **Claim checked:** "our method's reconstruction results exhibit the largest deep blue regions
# in the error map" (Fig. 8): of Mid-I, LiDiff and Ours, the map built from Ours has the largest
# area of the tile whose depth error against the true seabed is under 0.5 m. The verdict is
# measured and printed in the last cells and stored in the JSON; the claim is not asserted (the
# check cell asserts the maps' validity instead), and the verdict cell at the end states it.
#
# **Deviations from the paper:** the seabed, the survey and the models are ours (CPU-scale
# presets, `fig00_dataset`); the maps fuse every 8th frame of the lawn-mower survey (every 4th in
# quick mode, `mapping_frames`), the same frames for every method. The paper's error map is
# against the map of the raw (GT) point clouds; our primary reference is the exact depth of the
# true seabed at each cell (`TerrainMap.from_surface`), and we also give the error against the
# map of the stitched GT frames, the paper's reference. The paper gives no numbers for Fig. 8, so
# the statistics (mean |error|, share of cells under 0.5 m and 1 m, observed share) are ours.
# Only the Ours map is built with the OctoMap backend (timed per frame); the other maps use
# `occupancy_backend="none"`, because a 50 m sonar ray crosses about 100 voxels and OctoMap's
# ray insertion dominates the cost. The occupancy tree never feeds the depth, slope and
# flatness layers, so this changes no layer (checked below). In quick mode only the first
# frames are inserted into OctoMap (its timing, not the maps, is the budget there).
#
# **Outputs:** `fig07_fig08_global_ptm_points.png` (pyvista, 2 x 2), `fig07_fig08_global_ptm_errors.png`,
# `fig07_fig08_global_ptm_table.png`, each with its `.json` (the statistics, timings and verdict).
#
# **Runtime:** quick about 20 s once the quick reconstructions are cached (about 2 min more the
# first time, 139 frames per learned model); full about 45 s with cached reconstructions (OctoMap
# about 25 s of it), plus 2-5 min per learned model the first time (70 frames). 2 cores.

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
RENDER_POINTS: int = 0  # points per cloud in the pyvista views; 0: 60,000 in quick mode, 200,000 in full mode
OCTOMAP_FRAMES: int = 0  # frames inserted into the timed OctoMap map; 0: 12 in quick mode, every mapped frame in full mode
PROBE_ABOVE_M: float = 2.0  # the occupancy check: the voxel this far above the mapped seabed should be free

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("fig07_fig08_global_ptm");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils import bench
from studyutils.nav import mapstats, ptm
from studyutils.recon import methods
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, plots, render
from studyutils.study.seeding import stream

CFG = config.preset_for(QUICK, SEED)
METHODS = ("gt", "mid_i", "lidiff", "ours")
LABELS = {"gt": "GT (stitched frames)", **{m: methods.LABELS[m] for m in METHODS[1:]}}
COMPARED = ("mid_i", "lidiff", "ours")  # the three methods of the paper's Fig. 8
THRESHOLDS_M = (0.5, 1.0)  # "low error" (deep blue) thresholds on |depth error|
OCTOMAP_METHOD = "ours"
RENDER_POINTS = RENDER_POINTS or (200_000 if not QUICK else 60_000)  # points per cloud in the pyvista views
PAPER = {"terrain_modelling_ms": 34.0, "terrain_modelling_MB": 124.0, "map_size_m": 250.0, "resolution_m": 0.5,
         "claim": "Ours has the largest low-error (deep blue) area in the depth-error map (Fig. 8)"}
print(CFG.preset, CFG.data)

# %% [markdown]
# ## The navigation survey and the frames every map fuses
# Lawn-mower lines 50 m above the held-out 250 m x 250 m tile of the URTerrain-like seabed
# (`build_nav_survey`); every method reconstructs and maps the same frames (`mapping_frames`,
# shared with the planning notebook so the cached reconstructions are reused).

# %%
nav = dsm.build_nav_survey(CFG, "ur")
idx = dsm.mapping_frames(nav, QUICK)
poses = nav.frames.poses[idx]
print(f"{len(nav.frames)} survey frames, {len(idx)} mapped; tile {nav.tile}; "
      f"{nav.frames.points.shape[1]} input and {nav.frames.gt.shape[1]} GT points per frame")

# %% [markdown]
# ## Reconstruct the mapped frames
# GT is the stitched ground truth of each frame (`nav.frames.gt`); Mid-I runs on the
# outlier-gated input; LiDiff and Ours are the trained checkpoints of this preset (cached on disk).

# %%
missing = [m for m in METHODS[1:] if not methods.available(m, CFG)]
assert not missing, f"no {CFG.preset} checkpoint for {missing}: train them first (python -m studyutils train ...)"
frames = {"gt": [nav.frames.gt[i].astype(np.float64) for i in idx]}
recon_s = {}
for m in METHODS[1:]:
    frames[m], recon_s[m] = bench.timed(methods.reconstruct_frames, m, nav.frames, idx, CFG, train_family="ur",
                                        seed=SEED, progress=True)
print({m: f"{s:.1f} s" for m, s in recon_s.items()}, {m: frames[m][0].shape for m in METHODS})

# every frame placed in the world with its odometry pose (sensor -> world NED), in survey order
world = {m: mapstats.stitch(frames[m], poses) for m in METHODS}
x0, x1, y0, y1 = nav.tile
inside = {m: mapstats.in_tile(w, nav.tile) for m, w in world.items()}
in_tile = {m: float(k.mean()) for m, k in inside.items()}
print({m: f"{len(w)} points, {100 * in_tile[m]:.1f} % in the tile" for m, w in world.items()})

# %% [markdown]
# ## Fig. 7: the global terrain point maps (pyvista)
# The mapped frames of each method placed in the world with their odometry poses, cropped to
# the map's tile (the survey's turns reach beyond it). One colour range for all four views: the
# 1st to 99th percentile of the heights of the four clouds together, so that a colour means the
# same height in every view (the paper normalises each cloud to its own range); a random subset
# of the points is drawn so that each view holds the same number of points (3x vertical
# exaggeration).

# %%
rng = stream(SEED, "fig07/render")
cam = render.Camera(azimuth_deg=-30.0, elevation_deg=55.0, z_exaggeration=3.0, zoom=1.1)
views, render_numbers = [], {}
# one height range (m, -depth) for every view: the 1st-99th percentile of all four clouds in the tile
height_clim = tuple(float(v) for v in np.percentile(np.concatenate([-world[m][inside[m]][:, 2] for m in METHODS]), [1, 99]))
for m in METHODS:
    w = world[m][inside[m]]
    keep = w[rng.choice(len(w), min(RENDER_POINTS, len(w)), replace=False)]
    views.append(render.render_layers([{"points": keep, "point_size": 2.0}], camera=cam, clim=height_clim,
                                      title=f"{LABELS[m]}: {len(w):,} points in the tile", scalar_bar="height (m)"))
    render_numbers[m] = {"points": len(w), "rendered": len(keep), "height_p1_p99_m":
                         [float(-np.percentile(w[:, 2], 99)), float(-np.percentile(w[:, 2], 1))]}
image = np.concatenate([np.concatenate(views[:2], axis=1), np.concatenate(views[2:], axis=1)], axis=0)
plt.figure(figsize=(16, 11)); plt.imshow(image); plt.axis("off")
figures.save_image(image, "fig07_fig08_global_ptm_points",
                   {"frames": [int(i) for i in idx], "clouds": render_numbers, "share_in_tile": in_tile,
                    "height_clim_m": height_clim}, CFG)

# %% [markdown]
# Optional: `STUDYUTILS_INTERACTIVE=1 jupyter lab` makes the last map above (Ours) interactive (pyvista, trame); the study
# site (`make site`) shows it as an interactive vtk.js scene.

# %%
render.show_layers([{"points": keep, "point_size": 2.0}], camera=cam, clim=height_clim,  # keep, m: the loop's last view
                   title=f"{LABELS[m]}: {len(keep):,} of {len(w):,} points in the tile", static=False,
                   scene="fig07_fig08_global_ptm")

# %% [markdown]
# ## Build the probabilistic terrain maps
# Each method's frames are fused in survey order into a 250 m x 250 m, 0.5 m map
# (`TerrainMap.update`, one call per frame, the point variances from the sonar model). The true
# map holds the exact depth of the true seabed at every cell centre (`TerrainMap.from_surface`),
# its slope and flatness by the same plane fit.
#
# The Ours map is built a second time with the real OctoMap behind it, each update timed: one
# `TerrainMap.update` per frame, i.e. the point variances, OctoMap's octree ray insertion (over the
# last `PTMConfig.occupancy_free_depth_m` of each ray) and the Kalman fusion of the elevation
# layer, without reading the layers, in this notebook's process, averaged over the timed frames
# as the tree grows over the tile. That is not the per-module number of the paper's Table IV
# ("terrain modelling", 34 ms on its machine): `tab4_runtime` times the module alone in its own
# process (median of repeated updates plus a layer read; its `terrain` row with the vectorised
# `blocks` occupancy backend, its `terrain (OctoMap)` row with the octree), and that is the
# number to set beside the paper's.

# %%
ptm_none = ptm.PTMConfig.from_tile(nav.tile, occupancy_backend="none")
ptm_octo = ptm.PTMConfig.from_tile(nav.tile, occupancy_backend="octomap")
truth = ptm.TerrainMap.from_surface(nav.surface, ptm_none).layers()
maps, update_ms = {}, {}
for m in METHODS:
    maps[m], took = bench.build_map_timed(frames[m], poses, ptm_none)  # the map, and each update's wall time (s)
    update_ms[m] = 1e3 * float(np.mean(took))
layers = {m: maps[m].layers() for m in METHODS}
print("elevation-only update (ms per frame):", {m: round(v, 2) for m, v in update_ms.items()})

n_octo = OCTOMAP_FRAMES or (12 if QUICK else len(idx))  # quick: time the first frames only
octo_map, octo_took = bench.build_map_timed(frames[OCTOMAP_METHOD][:n_octo], poses[:n_octo], ptm_octo)
same_map, _ = bench.build_map_timed(frames[OCTOMAP_METHOD][:n_octo], poses[:n_octo], ptm_none)
octo_layers, same_layers = octo_map.layers(), same_map.layers()
layers_identical = all(np.array_equal(octo_layers[k], same_layers[k], equal_nan=True) for k in ptm.LAYERS)

# the occupancy tree at work: at 500 observed cells, the voxel at the mapped depth should be
# occupied and the voxel PROBE_ABOVE_M (2 m) above it free (shares over the voxels the tree
# knows). The map carves free space along the last PTMConfig.occupancy_free_depth_m = 5 m of each
# ray only, which reaches about 5 m cos(theta) above the seabed on a slant ray: 2 m lies inside
# that band on every beam of the fan.
obs_cells = np.argwhere(octo_layers["valid"])
probe = obs_cells[stream(SEED, "fig07/probe").choice(len(obs_cells), min(500, len(obs_cells)), replace=False)]
px, py = octo_map.x[probe[:, 0]], octo_map.y[probe[:, 1]]
pz = octo_layers["depth"][probe[:, 0], probe[:, 1]]
p_seabed = octo_map.occupancy(np.column_stack([px, py, pz]))
p_above = octo_map.occupancy(np.column_stack([px, py, pz - PROBE_ABOVE_M]))
timing = {
    "method": OCTOMAP_METHOD, "frames_timed": int(n_octo), "points_per_frame": int(len(frames[OCTOMAP_METHOD][0])),
    "octomap_ms_per_frame_mean": 1e3 * float(octo_took.mean()),
    "octomap_ms_per_frame_median": 1e3 * float(np.median(octo_took)),
    "octomap_ms_measures": ("one TerrainMap.update per frame with the OctoMap octree backend: point variances, ray "
                            f"insertion over the last {ptm_octo.occupancy_free_depth_m:g} m of each ray, elevation "
                            "Kalman fusion; no layer read; in the notebook's process, as the tree grows"),
    "elevation_only_ms_per_frame": update_ms[OCTOMAP_METHOD],
    "octomap_map_MB": octo_map.nbytes() / 1e6, "elevation_only_map_MB": maps[OCTOMAP_METHOD].nbytes() / 1e6,
    "layers_identical_with_and_without_octomap": bool(layers_identical),
    "probe_cells": int(len(probe)),
    "seabed_voxel_known_share": float(np.mean(np.isfinite(p_seabed))),
    "occupied_at_seabed_share": float(np.mean(p_seabed[np.isfinite(p_seabed)] >= 0.5)),
    "probe_above_m": PROBE_ABOVE_M, "above_voxel_known_share": float(np.mean(np.isfinite(p_above))),
    "free_above_share": float(np.mean(p_above[np.isfinite(p_above)] < 0.5)),
    "paper_ms": PAPER["terrain_modelling_ms"], "paper_MB": PAPER["terrain_modelling_MB"],
}
print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in timing.items()})

# %% [markdown]
# ## Fig. 8: depth error of each map against the true seabed
# |depth of the map - depth of the true seabed| per cell, on the cells the map observed (white:
# unobserved). Statistics per map: mean and median |error| over observed cells, the share of
# observed cells under 0.5 m and 1 m, the bias (mean signed error, > 0: the map lies deeper than
# the seabed), the observed share of the tile, and the low-error area:
# the share of the *whole tile* that is observed with an error under the threshold (the paper's
# "deep blue regions"; an unobserved cell is not low-error). The shares of the tile count the
# cells of the true map (`mapstats.depth_stats`). Colours: one perceptual scale (viridis) for all
# four maps, from 0 to the 99th percentile of the errors of all of them (dark: small error, the
# paper's deep blue; larger errors saturate at the top of the bar).

# %%
n_tile = truth["valid"].sum()
stats = {m: mapstats.depth_stats(layers[m], truth, n_tile, ptm_none.resolution_m, THRESHOLDS_M) for m in METHODS}
stats_vs_gt_map = {m: mapstats.depth_stats(layers[m], layers["gt"], n_tile, ptm_none.resolution_m, THRESHOLDS_M)
                   for m in COMPARED}
errors = {m: np.where(layers[m]["valid"], np.abs(layers[m]["depth"] - truth["depth"]), np.nan) for m in METHODS}

cmap = plt.get_cmap("viridis").copy(); cmap.set_bad("white")
extent = (y0, y1, x0, x1)
# one colour range for every map, from the data: 0 to the 99th percentile of all their errors
error_vmax = float(np.percentile(np.concatenate([e[np.isfinite(e)] for e in errors.values()]), 99))
fig, axes = plt.subplots(2, 2, figsize=(12, 11.5), layout="constrained")
for ax, m in zip(axes.ravel(), METHODS):
    im = ax.imshow(errors[m], origin="lower", extent=extent, cmap=cmap, vmin=0.0, vmax=error_vmax,
                   interpolation="nearest")
    s = stats[m]
    ax.set(title=f"{LABELS[m]}: mean {s['mean_abs_m']:.2f} m, {100 * s['low_error_area_under_0.5m']:.1f} % "
                 f"of tile < 0.5 m", xlabel="east (m)", ylabel="north (m)", aspect="equal")
fig.colorbar(im, ax=axes, shrink=0.6, extend="max",
             label="|depth error| against the true seabed (m; one scale for all maps, top: 99th percentile)")
figures.save_figure(fig, "fig07_fig08_global_ptm_errors", {"vs_true_seabed": stats, "vs_gt_frames_map": stats_vs_gt_map,
                                                    "frames": [int(i) for i in idx], "colour_range_m": [0.0, error_vmax]},
                    CFG)

# %% [markdown]
# ## The numbers behind Fig. 8, the runtime, and the paper's
# The time in the title is the map update inside this mapping run (see "Build the probabilistic
# terrain maps" for what it includes); the per-module time to compare with the paper's Table IV
# is `tab4_runtime`'s terrain row.

# %%
header = ["map", "mean |e| (m)", "bias (m)", "median |e| (m)", "< 0.5 m (obs.)", "< 1 m (obs.)", "observed",
          "area < 0.5 m", "area < 1 m", "vs GT map (m)"]
rows = []
for m in METHODS:
    s = stats[m]
    vs_gt = f"{stats_vs_gt_map[m]['mean_abs_m']:.3f}" if m in stats_vs_gt_map else "(reference)"
    rows.append([LABELS[m], round(s["mean_abs_m"], 3), round(s["bias_m"], 3), round(s["median_abs_m"], 3),
                 f"{100 * s['share_observed_under_0.5m']:.1f} %", f"{100 * s['share_observed_under_1m']:.1f} %",
                 f"{100 * s['observed_share']:.1f} %", f"{100 * s['low_error_area_under_0.5m']:.1f} %",
                 f"{100 * s['low_error_area_under_1m']:.1f} %", vs_gt])
rows.append(["paper (Fig. 8)", "-", "-", "-", "-", "-", "-", "largest: Ours", "-", "-"])
fig = plots.table_figure(rows, header, col_width=1.55,
                         title=f"Depth error of the PTM against the true seabed ({CFG.preset} preset, {len(idx)} frames); "
                               "orderings, not absolute values, compare with the paper (own simulation)\n"
                               f"map update with OctoMap's octree in this run (point variances, ray insertion over the last "
                               f"{ptm_octo.occupancy_free_depth_m:g} m of each ray, elevation fusion; no layer read; mean of "
                               f"{n_octo} frames): {timing['octomap_ms_per_frame_mean']:.0f} ms/frame, without occupancy "
                               f"{timing['elevation_only_ms_per_frame']:.1f} ms\n(the paper's terrain modelling, 34 ms, "
                               "is a per-module time: see tab4_runtime's terrain row)")

best = max(COMPARED, key=lambda m: stats[m]["low_error_area_under_0.5m"])
claim_holds = best == "ours"
verdict = ("reproduced: Ours has the largest low-error area" if claim_holds else
           f"CLAIM NOT REPRODUCED: {LABELS[best]} has the largest low-error area, not Ours")
numbers = {"rows": rows, "header": header, "vs_true_seabed": stats, "vs_gt_frames_map": stats_vs_gt_map,
           "timing": timing, "update_ms_elevation_only": update_ms, "paper": PAPER,
           "largest_low_error_area": best, "claim_holds": claim_holds, "verdict": verdict}
figures.save_figure(fig, "fig07_fig08_global_ptm_table", numbers, CFG)
for r in rows:
    print(" | ".join(str(v) for v in r))
print(f"map update in this mapping run, OctoMap octree + elevation layers (no layer read): "
      f"{timing['octomap_ms_per_frame_mean']:.0f} ms per frame ({timing['elevation_only_ms_per_frame']:.1f} ms "
      f"elevation layers only); paper's per-module terrain modelling 34 ms (ours: tab4_runtime); map "
      f"{timing['octomap_map_MB']:.0f} MB (paper 124 MB)")
print(verdict)

# %% [markdown]
# ## Check: the paper's claim
# The table above gives, for each map, the share of the whole tile observed with a depth error
# under 0.5 m (the paper's "deep blue regions"), the bias (a map that lies shallower or deeper
# than the seabed loses cells to the threshold even when its relief is right) and the observed
# share (a method whose points cluster around its input points observes less of the tile). The
# verdict below says which map has the largest low-error area with the shipped full-preset
# checkpoints (guidance and solver steps of the preset, chosen on the validation split); the
# map-update time of this run is in the table's JSON (`timing`), the per-module time in
# `tab4_runtime`'s.
#
# The cell below does **not** assert the claim. It prints the verdict (also in
# `fig07_fig08_global_ptm_table.json`: `verdict`, `claim_holds`, `largest_low_error_area`) and asserts
# what must hold for the comparison to mean something, in both modes: the GT-frames map lies
# within 0.5 m of the true seabed on average and observes at least 40 % of the tile; every map
# observes at least 25 % of it; the OctoMap backend leaves every layer unchanged; and its tree
# is free `PROBE_ABOVE_M` (2 m by default) above the mapped seabed. (Quick checkpoints are
# trained for seconds; their verdict means nothing.)

# %%
checks = {
    "gt_map_mean_abs_under_0.5m": stats["gt"]["mean_abs_m"] < 0.5,
    "gt_map_observes_40pc": stats["gt"]["observed_share"] > 0.4,
    "every_map_observes_25pc": all(s["observed_share"] > 0.25 for s in stats.values()),
    "octomap_layers_identical": layers_identical,
    "octomap_free_above_seabed": timing["free_above_share"] > 0.9,
}
print(verdict)
print(checks)
assert all(checks.values()), checks

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("fig07_fig08_global_ptm")
figures.provenance(CFG)["packages"]
