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
# # Fig. 9: depth, flatness and slope errors of the multilayer terrain map over one frame
#
# **Reproduces:** paper Sec. VII-C, Fig. 9: the error of each layer of the multilayer
# probabilistic terrain map (depth, flatness, slope) built from Ours' reconstructions, over the
# footprint of a single frame, with the paper's statistics: depth mean error 1.74 m and 74.23 %
# of cells under 1 m; flatness mean error 2.31 and 90 % of cells under 5; slope mean error 0.31
# and 66 % of cells under 0.25. Mid-I and LiDiff are given in the same table.
#
# **Claim checked:** "the terrain maps reconstructed by our method ... achieve an accuracy
# sufficient for AUV path planning", read as: over the frame's footprint, at least the paper's
# share of cells has a depth error under 1 m (74.23 %) and a slope error under 0.25 rad (66 %).
# The verdict is measured and printed in the last cells (asserted in full mode); note that the
# bound does not single out Ours: the table shows Mid-I's and LiDiff's maps against it too.
# Beyond the paper (printed and stored, not asserted): whether Ours' map, its points fused
# with their diffusion spread as variance, is calibrated (the true depth within 1 map std in
# 68.3 % +- 10 points of the cells, within 2 std in 95.4 % +- 5) and has a lower depth error
# than the same points fused with one common variance; and whether a per-cell std built from
# what the map knows (`nav.calibration`), fitted on one region of the tile and chosen on a
# second, covers 68.3 +- 2 / 95.4 +- 1.5 % of a third region's cells at 1 / 2 std with narrower
# intervals and a better NLL or CRPS than one common std (and what it does on the other seabed).
#
# **Deviations from the paper:** the seabed, survey and models are ours (`fig00_dataset`). "One
# frame" is the footprint of the mapped frame nearest the tile's centre (the 2 m bins its
# noise-free ground truth falls in; 3 m in quick mode, where frames hold fewer points), read
# from the global map of all mapped frames (`mapping_frames`, as in `fig07_fig08_global_ptm`).
# Our reference is the true seabed (`TerrainMap.from_surface`, its slope and flatness by the
# same plane fit); the paper compares with the map of the raw point clouds, which we give too
# (the GT-frames map). **Units:** our slope is the plane's inclination (errors in degrees; the
# paper's 0.31 and 0.25 carry no unit and are read here as radians, 0.25 rad = 14.3 deg, with
# 5 deg added); our flatness is the plane-fit residual RMS over a 5 x 5-cell (2.5 m) window, in
# metres (0 on a plane). The paper defines no flatness formula and its errors (mean 2.31, 90 %
# under 5) are unitless and cannot be on our scale (the true seabed's flatness is centimetres),
# so we give the share under 0.25 m instead of under 5 and compare only its shape.
#
# **Outputs:** `fig09_layer_errors.png` (error maps, rows Ours, LiDiff, Mid-I),
# `fig09_layer_errors_table.png`, `fig09_layer_errors_calibration.png` (beyond the paper: the
# reliability diagram and the depth error with and without uncertainty weighting for Ours,
# LiDiff, Mid-I and raw), `fig09_layer_errors_calibrated.png` (the calibrated per-cell std on
# cells it was not fitted on), each with its `.json` (statistics, region, verdicts), and
# `fig09_layer_errors_fusion.json` (the depth error of the map fused with calibrated point
# variances).
#
# **Runtime:** quick about 40 s and full about 20 s with the reconstructions cached by
# `fig07_fig08_global_ptm` (else add that notebook's first-run reconstruction time) and the
# S = 4 runs of LiDiff and Ours on 6 (quick) / 12 (full) frames of five regions cached. A full
# run with nothing cached (the two navigation surveys built, every reconstruction and run
# afresh) took 20 min on a 2-core machine shared with two other runs.

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
FOOTPRINT_BIN_CELLS: int = 0  # footprint raster bin in 0.5 m cells; 0: 6 (3 m) in quick mode, 4 (2 m) in full mode
N_UNC_FRAMES: int = 0  # mapped frames near the footprint fused for the uncertainty maps; 0: 6 in quick mode, 12 in full mode
N_RUNS: int = 4  # S, reverse runs per frame for the diffusion spread

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("fig09_layer_errors");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils.nav import calibration, mapstats, ptm
from studyutils.recon import methods
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, plots

CFG = config.preset_for(QUICK, SEED)
METHODS = ("gt", "mid_i", "lidiff", "ours")
LABELS = {"gt": "GT (stitched frames)", **{m: methods.LABELS[m] for m in METHODS[1:]}}
FOOTPRINT_BIN_CELLS = FOOTPRINT_BIN_CELLS or (6 if QUICK else 4)  # footprint raster: 3 m / 2 m bins of 0.5 m cells
TOLERANCES = {"depth_tol_m": 1.0, "flat_tol_m": 0.25, "slope_tol_rad": 0.25, "slope_tol_deg": 5.0}  # shares under these
PAPER = {"depth_mean_m": 1.74, "depth_share_under_1m": 0.7423, "flatness_mean": 2.31,
         "flatness_share_under_5": 0.90, "slope_mean": 0.31, "slope_share_under_0.25": 0.66}
print(CFG.preset)

# %% [markdown]
# ## The maps: every mapped frame of each method, fused into the 250 m x 250 m PTM
# The same frames and reconstructions as Figs. 7-8 (cached on disk); the occupancy tree does not
# feed the depth, slope and flatness layers, so these maps run without it.

# %%
nav = dsm.build_nav_survey(CFG, "ur")
idx = dsm.mapping_frames(nav, QUICK)
poses = nav.frames.poses[idx]
missing = [m for m in METHODS[1:] if not methods.available(m, CFG)]
assert not missing, f"no {CFG.preset} checkpoint for {missing}: train them first (python -m studyutils train ...)"
frames = {"gt": [nav.frames.gt[i].astype(np.float64) for i in idx]}
for m in METHODS[1:]:
    frames[m] = methods.reconstruct_frames(m, nav.frames, idx, CFG, train_family="ur", seed=SEED, progress=True)
ptm_cfg = ptm.PTMConfig.from_tile(nav.tile, occupancy_backend="none")
layers = {m: ptm.build_map(frames[m], poses, ptm_cfg).layers() for m in METHODS}
truth_map = ptm.TerrainMap.from_surface(nav.surface, ptm_cfg)
truth = truth_map.layers()
print({m: f"{100 * l['valid'].mean():.1f} % of the tile observed" for m, l in layers.items()})

# %% [markdown]
# ## The region: the footprint of one frame
# The mapped frame whose sensor is nearest the tile's centre; its footprint is the set of map
# cells whose bin holds a point of the frame's noise-free ground truth (`mapstats.footprint_cells`).

# %%
x0, x1, y0, y1 = nav.tile
res = ptm_cfg.resolution_m
centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
k = int(np.argmin(np.linalg.norm(poses[:, :2, 3] - centre, axis=1)))
frame = int(idx[k])
w = nav.frames.to_world(frame, "gt_clean")  # (rN, 3) NED
region, ok = mapstats.footprint_cells(w, ptm_cfg, FOOTPRINT_BIN_CELLS)  # (n, n) cells of the footprint
rows_i, cols_j = np.flatnonzero(region.any(axis=1)), np.flatnonzero(region.any(axis=0))
box = (rows_i[0], rows_i[-1] + 1, cols_j[0], cols_j[-1] + 1)
region_info = {"frame": frame, "sensor_north_east_m": poses[k, :2, 3].tolist(), "cells": int(region.sum()),
               "area_m2": float(region.sum() * res ** 2), "share_of_footprint_in_tile": float(ok.mean()),
               "bbox_north_m": [float(x0 + box[0] * res), float(x0 + box[1] * res)],
               "bbox_east_m": [float(y0 + box[2] * res), float(y0 + box[3] * res)]}
print(region_info)

# %% [markdown]
# ## Layer errors over the footprint
# Per cell of the footprint that both maps hold: |depth error| (m), |flatness error| (m) and
# |slope error| (deg). Slope and flatness need 6 observed cells in their 5 x 5 window, so they
# cover slightly fewer cells than depth (`mapstats.layer_errors`, `mapstats.region_stats`).

# %%
whole_tile = truth["valid"]
stats = {m: mapstats.region_stats(layers[m], truth, region, **TOLERANCES) for m in METHODS}
stats_vs_gt_map = {m: mapstats.region_stats(layers[m], layers["gt"], region, **TOLERANCES) for m in METHODS[1:]}
stats_tile = {m: mapstats.region_stats(layers[m], truth, whole_tile, **TOLERANCES) for m in METHODS}
for m in METHODS:
    print(LABELS[m], {key: round(v, 3) for key, v in stats[m].items()})

# %% [markdown]
# ## Fig. 9: the error maps (footprint only; white: outside it or undefined)

# %%
SHOW = ("ours", "lidiff", "mid_i")
SCALES = {"depth": (1.0, "|depth error| (m)"), "flatness": (0.5, "|flatness error| (m)"),
          "slope": (20.0, "|slope error| (deg)")}
cmap = plt.get_cmap("jet").copy(); cmap.set_bad("white")
sl = (slice(box[0], box[1]), slice(box[2], box[3]))
extent = (region_info["bbox_east_m"][0], region_info["bbox_east_m"][1],
          region_info["bbox_north_m"][0], region_info["bbox_north_m"][1])
fig, axes = plt.subplots(len(SHOW), 3, figsize=(18, 2.0 * len(SHOW) + 1.6), layout="constrained", squeeze=False)
for r, m in enumerate(SHOW):
    err = mapstats.layer_errors(layers[m], truth)
    s = stats[m]
    notes = {"depth": f"mean {s['depth_mean_m']:.2f} m, {100 * s['depth_share_under_1m']:.1f} % < 1 m",
             "flatness": f"mean {s['flatness_mean_m']:.3f} m, {100 * s['flatness_share_under_0.25m']:.1f} % < 0.25 m",
             "slope": f"mean {s['slope_mean_deg']:.1f} deg, {100 * s['slope_share_under_0.25rad']:.1f} % < 0.25 rad"}
    for c, key in enumerate(SCALES):
        vmax, label = SCALES[key]
        ax = axes[r, c]
        im = ax.imshow(np.where(region, err[key], np.nan)[sl], origin="lower", extent=extent, cmap=cmap,
                       vmin=0.0, vmax=vmax, interpolation="nearest")
        ax.set(title=f"{LABELS[m]}, {key}: {notes[key]}", xlabel="east (m)", ylabel="north (m)", aspect="equal")
        ax.title.set_fontsize(9)
        if r == len(SHOW) - 1:
            fig.colorbar(im, ax=axes[:, c], orientation="horizontal", shrink=0.8, label=label, extend="max")
fig.suptitle(f"Layer errors against the true seabed over the footprint of frame {frame} ({CFG.preset} preset)")
figures.save_figure(fig, "fig09_layer_errors", {"region": region_info, "vs_true_seabed": stats,
                                                "vs_gt_frames_map": stats_vs_gt_map}, CFG)

# %% [markdown]
# ## The paper's numbers beside ours

# %%
def pct(v):
    return f"{100 * v:.1f} %"


header = ["map (reference)", "depth mean (m)", "depth < 1 m", "flatness mean", "flat. < 0.25 m",
          "slope mean", "slope < 0.25 rad", "slope < 5 deg", "observed"]
rows = [["paper, Ours (raw-cloud map)", PAPER["depth_mean_m"], pct(PAPER["depth_share_under_1m"]),
         f"{PAPER['flatness_mean']} (no unit)", "(90 % < 5)", f"{PAPER['slope_mean']} (rad?)",
         pct(PAPER["slope_share_under_0.25"]), "-", "-"]]


def row(label, s):
    return [label, round(s["depth_mean_m"], 3), pct(s["depth_share_under_1m"]), f"{s['flatness_mean_m']:.3f} m",
            pct(s["flatness_share_under_0.25m"]), f"{s['slope_mean_deg']:.2f} deg = {s['slope_mean_rad']:.3f} rad",
            pct(s["slope_share_under_0.25rad"]), pct(s["slope_share_under_5deg"]), pct(s["observed_share"])]


for m in ("ours", "lidiff", "mid_i", "gt"):
    rows.append(row(f"{LABELS[m]} (true seabed)", stats[m]))
rows.append(row("Ours (GT-frames map)", stats_vs_gt_map["ours"]))
rows.append(row("Ours, whole tile (true seabed)", stats_tile["ours"]))
fig = plots.table_figure(rows, header, col_width=1.7,
                         title=f"Fig. 9 statistics over the footprint of frame {frame} "
                               f"({region_info['area_m2']:.0f} m^2, {CFG.preset} preset); orderings, not absolute "
                               "values, compare with the paper (own simulation)")

o = stats["ours"]
claim = {"depth_share_under_1m_at_least_paper": o["depth_share_under_1m"] >= PAPER["depth_share_under_1m"],
         "slope_share_under_0.25rad_at_least_paper": o["slope_share_under_0.25rad"] >= PAPER["slope_share_under_0.25"]}
claim_holds = all(claim.values())
verdict = ("reproduced: over the frame's footprint Ours' map has at least the paper's share of cells under 1 m "
           "depth error and under 0.25 rad slope error" if claim_holds else
           f"CLAIM NOT REPRODUCED: {', '.join(key for key, v in claim.items() if not v)} fails "
           f"(depth < 1 m {pct(o['depth_share_under_1m'])} vs 74.23 %, slope < 0.25 rad "
           f"{pct(o['slope_share_under_0.25rad'])} vs 66 %)")
numbers = {"rows": rows, "header": header, "region": region_info, "vs_true_seabed": stats,
           "vs_gt_frames_map": stats_vs_gt_map, "whole_tile_vs_true_seabed": stats_tile, "paper": PAPER,
           "units": {"depth": "m", "flatness": "m, RMS of the vertical plane-fit residual over a 5 x 5-cell window",
                     "slope": "deg (inclination of the 5 x 5-cell plane fit)"},
           "claim": claim, "claim_holds": claim_holds, "verdict": verdict}
figures.save_figure(fig, "fig09_layer_errors_table", numbers, CFG)
for r in rows:
    print(" | ".join(str(v) for v in r))
print(verdict)

# %% [markdown]
# ## Beyond the paper: where can the map be trusted?
# Each map cell carries the standard deviation of its Kalman fusion. Here every point enters
# the fusion with a variance of its own: for LiDiff and Ours the spread of its world depth over
# S reverse runs of the diffusion model (`recon.uncertainty`, run 0's points are mapped; plus the
# map's variance floor), for Mid-I and the raw input the sonar noise model (`ptm.point_variance`);
# "Ours, sonar var." maps Ours' points with the sonar model's variance instead. Against the true
# seabed at each cell centre: the depth error of the map fused with these variances and of the
# same points fused with one common variance (their mean: no weighting), and calibration, the
# share of cells whose true depth lies within 1 and 2 map standard deviations (68.3 % and 95.4 %
# for a calibrated Gaussian map) and the reliability diagram over k. The maps fuse the
# `N_UNC_FRAMES` mapped frames nearest the footprint's frame (several survey lines overlap
# there), so the S-run reconstructions stay affordable (`mapstats.spread_frames`, cached).

# %%
N_UNC_FRAMES = N_UNC_FRAMES or (6 if QUICK else 12)
near = np.sort(np.argsort(np.linalg.norm(poses[:, :2, 3] - poses[k, :2, 3], axis=1))[:N_UNC_FRAMES])
unc_idx, unc_poses = idx[near], poses[near]
truth_depth = truth["depth"]
sonar_var = lambda pts_list: [ptm.point_variance(p, T[:3, :3], ptm_cfg) for p, T in zip(pts_list, unc_poses)]  # noqa: E731
unc_inputs = {"raw": [nav.frames.points[i].astype(np.float64) for i in unc_idx]}
unc_inputs["mid_i"] = [frames["mid_i"][j] for j in near]
unc_vars = {m: sonar_var(unc_inputs[m]) for m in ("raw", "mid_i")}
for m in ("lidiff", "ours"):
    unc_inputs[m], spread = mapstats.spread_frames(m, nav.frames, unc_idx, CFG, N_RUNS, seed=SEED, progress=True)
    unc_vars[m] = [v + ptm_cfg.variance_floor_m2 for v in spread]
unc_inputs["ours_sonar"], unc_vars["ours_sonar"] = unc_inputs["ours"], sonar_var(unc_inputs["ours"])
UNC_LABELS = {"ours": "Ours (diffusion spread)", "lidiff": "LiDiff (diffusion spread)", "mid_i": "Mid-I (sonar var.)",
              "raw": "raw input (sonar var.)", "ours_sonar": "Ours, sonar var."}
fusion = {m: mapstats.fusion_comparison(unc_inputs[m], unc_poses, unc_vars[m], ptm_cfg, truth_depth)
          for m in UNC_LABELS}
unc_rows = []
for m, f in fusion.items():
    w, u = f["weighted"], f["unweighted"]
    unc_rows.append([UNC_LABELS[m], f"{np.sqrt(f['mean_variance_m2']):.3f}", f"{w['depth']['mean_abs_m']:.3f}",
                     f"{u['depth']['mean_abs_m']:.3f}", f"{100 * w['calibration']['within_1sigma']:.1f} %",
                     f"{100 * w['calibration']['within_2sigma']:.1f} %", f"{w['calibration']['std_median_m']:.3f}",
                     f"{100 * u['calibration']['within_1sigma']:.1f} %", f"{100 * u['calibration']['within_2sigma']:.1f} %"])
    print(" | ".join(unc_rows[-1]))

# %%
fig, (ax, axb) = plt.subplots(1, 2, figsize=(14, 5.2), layout="constrained")
UNC_COLOURS = {"ours": "tab:red", "lidiff": "tab:blue", "mid_i": "tab:orange", "raw": "0.4", "ours_sonar": "tab:pink"}
ax.plot([0, 1], [0, 1], "k:", lw=1, label="calibrated")
for m, f in fusion.items():
    c = f["weighted"]["calibration"]
    ax.plot(c["expected"], c["observed"], "o-", color=UNC_COLOURS[m], label=f"{UNC_LABELS[m]} ({c['cells']} cells)")
    for kk in (1.0, 2.0):
        ax.annotate(f"{kk:g}σ", (c["expected"][c["ks"].index(kk)], c["observed"][c["ks"].index(kk)]), fontsize=7,
                    xytext=(3, -9), textcoords="offset points", color=UNC_COLOURS[m])
ax.set(xlabel="expected coverage erf(k / √2)", ylabel="observed share of cells with |error| ≤ k std",
       title="reliability of the map's std (weighted fusion)", xlim=(0, 1), ylim=(0, 1), aspect="equal")
ax.legend(fontsize=8, loc="upper left")
xs = np.arange(len(fusion))
axb.bar(xs - 0.2, [f["weighted"]["depth"]["mean_abs_m"] for f in fusion.values()], 0.4, label="weighted by the variances")
axb.bar(xs + 0.2, [f["unweighted"]["depth"]["mean_abs_m"] for f in fusion.values()], 0.4, label="one common variance")
axb.set_xticks(xs, [UNC_LABELS[m].replace(" (", "\n(") for m in fusion], fontsize=8)
axb.set(ylabel="mean |depth error| on common cells (m)", title="depth error against the true seabed")
axb.legend(fontsize=8)
fig.suptitle(f"Uncertainty in the terrain map: {N_UNC_FRAMES} frames near frame {frame}, S = {N_RUNS} runs "
             f"({CFG.preset} preset)")
unc_header = ["map (point variance)", "point std rms (m)", "|err| weighted (m)", "|err| unweighted (m)",
              "within 1 std", "within 2 std", "median std (m)", "unweighted: 1 std", "unweighted: 2 std"]
weighting_helps = {m: f["weighted"]["depth"]["mean_abs_m"] <= f["unweighted"]["depth"]["mean_abs_m"]
                   for m, f in fusion.items()}
CALIBRATION_TOL = {"within_1sigma": 0.10, "within_2sigma": 0.05}  # calibrated: 68.3 % +- 10 points, 95.4 % +- 5
calibrated = {m: all(abs(f["weighted"]["calibration"][key] - f["weighted"]["calibration"][key.replace("within", "expected")])
                     <= tol for key, tol in CALIBRATION_TOL.items()) for m, f in fusion.items()}
unc_verdicts = {"ours: map std calibrated (68.3 % +- 10 within 1 std, 95.4 % +- 5 within 2 std)": calibrated["ours"],
                "ours: fusing with the diffusion spread lowers the map's depth error": weighting_helps["ours"]}
figures.save_figure(fig, "fig09_layer_errors_calibration", {
    "fusion": fusion, "rows": unc_rows, "header": unc_header, "frames": unc_idx, "samples": N_RUNS,
    "labels": UNC_LABELS, "weighting_lowers_error": weighting_helps, "calibrated": calibrated,
    "calibration_tolerance": CALIBRATION_TOL, "verdicts": unc_verdicts,
    "note": "weighted: each point's own variance; unweighted: every point with the mean variance; depth errors on "
            "the cells valid in both maps and the truth; calibration over each map's cells, truth at the cell centres"}, CFG)
print("weighting lowers the depth error:", weighting_helps)
print("calibrated:", calibrated)
print(unc_verdicts)

# %% [markdown]
# ## Beyond the paper: a calibrated per-cell uncertainty
# The map's std above is not calibrated. `nav.calibration` gives each cell a predictive std from
# what the map knows there: its fused variance, the number of points in the cell and the spread of
# their depths, their mean diffusion spread, the number of the sonar's own returns in it, the
# distance to the nearest cell that holds one, and the slope and flatness. Four predictive stds:
# one common std (the RMS error), the map's own, a variance model (log variance linear in the
# standardised features, fitted by the Gaussian likelihood) and split conformal intervals on that
# model's std. Each is **fitted** on the map of the frames near one point of the tile, the method
# is **chosen** on a second region (coverage within 68.3 +- 2 / 95.4 +- 1.5 % at 1 / 2 std, then
# the lowest CRPS), and all are **tested** on a third region (the frames of the uncertainty maps
# above, near the footprint) and on the RMTerrain-like tile (its own Ours, fitted on nothing of
# it: what a change of seabed does). Cells of the fitting region's map are left out of the
# others. Ours' points carry their diffusion spread plus the map's variance floor, as above.

# %%
REGION_CENTRES = {"fit": ("ur", (0.25, 0.25)), "validation": ("ur", (0.75, 0.75)), "rm_test": ("rm", (0.5, 0.5))}
CAL_TOL = {1.0: 0.02, 2.0: 0.015}  # the target: within 68.3 % +- 2 and 95.4 % +- 1.5 points
navs = {"ur": nav, "rm": dsm.build_nav_survey(CFG, "rm")}
truths = {"ur": truth_depth}
truths["rm"] = ptm.TerrainMap.from_surface(
    navs["rm"].surface, ptm.PTMConfig.from_tile(navs["rm"].tile, occupancy_backend="none")).layers()["depth"]


def region_frames(fam, frac):
    """The N_UNC_FRAMES mapped frames of ``fam``'s navigation survey nearest a point of its tile."""
    nv = navs[fam]
    ids = dsm.mapping_frames(nv, QUICK)
    t = nv.tile
    point = np.array([t[0] + frac[0] * (t[1] - t[0]), t[2] + frac[1] * (t[3] - t[2])])
    near_ = np.argsort(np.linalg.norm(nv.frames.poses[ids, :2, 3] - point, axis=1))[:N_UNC_FRAMES]
    return ids[np.sort(near_)], point


region_inputs = {}


def region_cells(name, fam, ids):
    nv = navs[fam]
    cfg_f = ptm.PTMConfig.from_tile(nv.tile, occupancy_backend="none")
    pts, spread = mapstats.spread_frames("ours", nv.frames, ids, CFG, N_RUNS, train_family=fam, seed=SEED, progress=True)
    var = [v + cfg_f.variance_floor_m2 for v in spread]
    raw = [nv.frames.points[i].astype(np.float64) for i in ids]
    region_inputs[name] = {"family": fam, "points": pts, "spread": spread, "variance": var, "raw": raw,
                           "poses": nv.frames.poses[ids], "config": cfg_f}
    return calibration.cell_data(pts, nv.frames.poses[ids], var, raw, cfg_f, truths[fam])


regions, region_meta = {}, {}
for name, (fam, frac) in REGION_CENTRES.items():
    ids, point = region_frames(fam, frac)
    regions[name] = region_cells(name, fam, ids)
    region_meta[name] = {"family": fam, "point_north_east_m": point.tolist(), "frames": ids.tolist()}
regions["test"] = region_cells("test", "ur", unc_idx)  # the frames of the uncertainty maps above (cached runs)
region_meta["test"] = {"family": "ur", "frames": unc_idx.tolist(), "point_north_east_m": poses[k, :2, 3].tolist()}
fit_mask = regions["fit"].mask()
for name in ("validation", "test"):  # no cell of the fitting map is scored on the UR tile
    keep = ~fit_mask[regions[name].cells[:, 0], regions[name].cells[:, 1]]
    region_meta[name]["cells_left_out"] = int((~keep).sum())
    regions[name] = regions[name].where(keep)
for name, d in regions.items():
    region_meta[name]["cells"] = len(d.error)
    print(f"{name}: {region_meta[name]}")

fitted = {m: calibration.fit(m, regions["fit"]) for m in calibration.METHODS}
scores = {name: {m: calibration.evaluate(c, regions[name]) for m, c in fitted.items()} for name in regions}


def meets(s):
    return all(abs(s[f"within_{kk:g}sigma"] - s[f"expected_{kk:g}sigma"]) <= tol for kk, tol in CAL_TOL.items())


val = scores["validation"]
candidates = [m for m in calibration.METHODS if meets(val[m])]
chosen = (min(candidates, key=lambda m: val[m]["crps_m"]) if candidates else
          min(calibration.METHODS, key=lambda m: sum(abs(val[m][f"within_{kk:g}sigma"] - val[m][f"expected_{kk:g}sigma"])
                                                      for kk in CAL_TOL)))
common_width = {name: calibration.width_at_coverage(fitted["common"], regions[name],  # at the chosen one's coverage
                                                    min(scores[name][chosen]["within_2sigma"], 0.999))
                for name in ("test", "rm_test")}
cal_rows = [[name, m,
             f"{100 * s['within_1sigma']:.1f} %", f"{100 * s['within_2sigma']:.1f} %", f"{s['width_2sigma_mean_m']:.3f}",
             f"{s['nll']:.3f}", f"{s['crps_m']:.4f}"]
            for name in ("validation", "test", "rm_test") for m, s in scores[name].items()]
print(f"chosen on validation: {chosen}")
for r in cal_rows:
    print(" | ".join(r))

# %%
CAL_COLOURS = {"common": "0.45", "map": "tab:orange", "model": "tab:blue", "conformal": "tab:red"}
fig, axs = plt.subplots(1, 3, figsize=(16, 5), layout="constrained")
ax = axs[0]
ax.plot([0, 1], [0, 1], "k:", lw=1, label="calibrated")
for m in ("common", "map", "model"):
    for name, style in (("test", "o-"), ("rm_test", "s--")):
        s = scores[name][m]
        ax.plot(s["expected"], s["observed"], style, color=CAL_COLOURS[m], ms=4,
                label=f"{m}, {'UR test' if name == 'test' else 'RM tile'}")
for name, marker in (("test", "o"), ("rm_test", "s")):
    s = scores[name]["conformal"]
    ax.plot([s["expected_1sigma"], s["expected_2sigma"]], [s["within_1sigma"], s["within_2sigma"]], marker,
            color=CAL_COLOURS["conformal"], ms=8, label=f"conformal, {'UR test' if name == 'test' else 'RM tile'}")
ax.set(xlabel="expected coverage erf(k / √2)", ylabel="observed share of cells with |error| ≤ k std",
       title="reliability on cells not fitted on", xlim=(0, 1), ylim=(0, 1), aspect="equal")
ax.legend(fontsize=7, loc="upper left")
xs = np.arange(len(calibration.METHODS))
for ax, key, title in ((axs[1], "width_2sigma_mean_m", "mean 2-std interval width (m)"), (axs[2], "crps_m", "CRPS (m)")):
    for off, name in ((-0.2, "test"), (0.2, "rm_test")):
        ax.bar(xs + off, [scores[name][m][key] for m in calibration.METHODS], 0.4,
               color=[CAL_COLOURS[m] for m in calibration.METHODS], alpha=1.0 if name == "test" else 0.45, edgecolor="k")
    ax.set_xticks(xs, [m + (" (chosen)" if m == chosen else "") for m in calibration.METHODS])
    ax.set(title=f"{title}: left UR test region, right (pale) RM tile")
fig.suptitle(f"Calibrated per-cell std of Ours' map: fitted on {region_meta['fit']['cells']} cells, chosen on "
             f"{region_meta['validation']['cells']}, tested on {region_meta['test']['cells']} (UR) and "
             f"{region_meta['rm_test']['cells']} (RM) ({CFG.preset} preset)")
t = scores["test"]
cal_verdicts = {
    "ours: calibrated std covers 68.3 +- 2 / 95.4 +- 1.5 % of the UR test cells at 1 / 2 std": meets(t[chosen]),
    "ours: calibrated 2-std interval narrower than the common std's at equal coverage":
        t[chosen]["width_2sigma_mean_m"] < common_width["test"],
    "ours: calibrated std has a lower NLL or CRPS than the common std":
        t[chosen]["nll"] < t["common"]["nll"] or t[chosen]["crps_m"] < t["common"]["crps_m"],
}
figures.save_figure(fig, "fig09_layer_errors_calibrated", {
    "scores": scores, "chosen": chosen, "candidates_on_validation": candidates, "tolerance": {f"{kk:g}": v for kk, v in CAL_TOL.items()},
    "common_width_at_chosen_coverage_m": common_width, "regions": region_meta, "fitted": {m: c.describe() for m, c in fitted.items()}, "features": list(calibration.FEATURES),
    "rows": cal_rows, "header": ["region", "method", "within 1 std", "within 2 std", "2-std width (m)", "NLL", "CRPS (m)"],
    "verdicts": cal_verdicts, "samples": N_RUNS}, CFG)
print(cal_verdicts)

# %% [markdown]
# ### Fusion with calibrated point variances
# The cell std above says how far to trust the map; the fusion itself weights each point by its
# variance. Here each reconstructed point gets a variance from a model fitted, on the fitting
# region's points, to their depth errors against the true seabed (`calibration.fit_point_variance`:
# log sigma^2 linear in the point's diffusion spread, its distance to the nearest sonar return of
# its frame and its depth below the sensor). The test regions' points are fused three ways: with
# their diffusion spread (as above), with one common variance, and with the calibrated one; the
# depth error against the true seabed on the cells all three maps hold, and on the relief (the
# tenth of those cells with the steepest true slope).

# %%
fit_in = region_inputs["fit"]
point_feats = {name: calibration.point_features(r["points"], r["poses"], r["spread"], r["raw"])
               for name, r in region_inputs.items()}
point_model = calibration.fit_point_variance(fit_in["points"], fit_in["poses"], point_feats["fit"],
                                             navs["ur"].surface.depth_at, seed=SEED)
truth_layers = {"ur": truth, "rm": ptm.TerrainMap.from_surface(navs["rm"].surface, region_inputs["rm_test"]["config"]).layers()}
fusion_cal = {}
for name in ("test", "rm_test"):
    r = region_inputs[name]
    mean_var = float(np.mean(np.concatenate(r["variance"])))
    sets = {"diffusion spread": r["variance"], "one common variance": [np.full(len(v), mean_var) for v in r["variance"]],
            "calibrated": [point_model.variance(f) for f in point_feats[name]]}
    keep = ~fit_mask if r["family"] == "ur" else None
    fusion_cal[name] = calibration.fusion_errors(r["points"], r["poses"], sets, r["config"], truth_layers[r["family"]],
                                                 cells=keep)
    print(name, {k: v for k, v in fusion_cal[name].items()})
print(point_model.describe())
t = fusion_cal["test"]
fusion_verdicts = {
    "ours: fusing with calibrated point variances lowers the depth error on the UR test cells":
        t["calibrated"]["mean_abs_m"] < min(t["diffusion spread"]["mean_abs_m"], t["one common variance"]["mean_abs_m"]),
    "ours: fusing with calibrated point variances lowers the depth error on the UR test relief":
        t["calibrated"]["relief_mean_abs_m"] < min(t["diffusion spread"]["relief_mean_abs_m"],
                                                  t["one common variance"]["relief_mean_abs_m"]),
}
figures.save_numbers("fig09_layer_errors_fusion", {"fusion": fusion_cal, "point_model": point_model.describe(),
                                                  "point_features": list(calibration.POINT_FEATURES),
                                                  "verdicts": fusion_verdicts}, CFG)
print(fusion_verdicts)

# %% [markdown]
# ## Check: the paper's claim
# The claim (at least 74.23 % of the footprint's cells under 1 m of depth error and 66 % under
# 0.25 rad of slope error for Ours) is asserted in full mode, with the trained checkpoints;
# quick checkpoints are trained for seconds, so quick mode prints the verdict. In both modes the
# comparison must be meaningful: the footprint holds at least 2,000 cells inside the tile, the
# GT-frames map observes at least 40 % of it and meets both of the paper's bounds itself.
#
# The table above gives each map's mean error and the shares under the paper's bounds. Our
# simulated seabed is smooth at the scale of a cell (the statistics of `fig00_dataset`), so every
# map may clear the paper's bounds by far; the comparison that tells is between the maps, and
# each map's depth bias is the one of its Fig. 8 map. Our flatness errors cannot be set beside
# the paper's 2.31: its unit is not stated.
# %%
checks = {
    "footprint_cells": region_info["cells"] >= 2000,
    "gt_map_observes_40pc": stats["gt"]["observed_share"] > 0.4,
    "gt_map_depth_under_1m": stats["gt"]["depth_share_under_1m"] >= PAPER["depth_share_under_1m"],
    "gt_map_slope_under_0.25rad": stats["gt"]["slope_share_under_0.25rad"] >= PAPER["slope_share_under_0.25"],
}
print(checks, "|", verdict)
assert all(checks.values()), checks
if not QUICK:
    assert claim_holds, verdict

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("fig09_layer_errors")
figures.provenance(CFG)["packages"]
