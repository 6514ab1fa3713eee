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
# # Table III and Fig. 10: MPPI path planning on the terrain maps from GT, Mid-I, LiDiff and Ours
#
# **Reproduces:** paper Sec. VI and VII-D: closed-loop MPPI runs (10 s horizon at 2 Hz, the
# 6-DOF torpedo model of Sec. VI-B) with the same start, goal and single terminal constraint on
# the probabilistic terrain maps built from the ground truth, Mid-I, LiDiff and Ours; Table III
# (path length, smoothness, depth variation, min and mean distance to the terrain) and Fig. 10
# (the paths over the map, in 2-D and 3-D); plus the planner's time per MPPI cycle (Table IV,
# paper: 42 ms on an RTX 4090).
#
# **Claim checked:** the map from Ours gives the shortest and smoothest safe path: its runs
# reach the goal without touching the true seabed, and their mean path length and mean
# smoothness are below those of Mid-I and LiDiff (a baseline whose runs do not all reach the
# goal counts as beaten). If this fails in full mode the notebook prints
# `CLAIM NOT REPRODUCED` with the numbers and records it in the JSON; the assert then checks
# only what makes the comparison meaningful: every run on the GT map reaches the goal without a
# collision against the true seabed, and the straight route crosses at least 5 m of relief.
# Collisions of the other maps' runs are reported, not asserted away.
#
# **Deviations from the paper:**
# * The paper gives neither its start and goal nor its seabed; ours is the held-out 250 m x
#   250 m navigation tile of the URTerrain-like seabed (about 9 m of relief: ridges, 1-2 m
#   boulders), and the route a 150 m diagonal, from (310, 520) to (385, 650) m (north, east),
#   chosen after looking at the seabed so that the straight line crosses three ridges and
#   troughs (about 25 m of total depth variation of the seabed under it). Start and goal lie
#   6 m above the true seabed (the planner's target altitude); the AUV starts at 1.67 m/s
#   heading at the goal.
# * Map cells: the paper's 0.5 m cells hold about 10 GT points each at its 40,000 points per
#   frame; at our 20,000 (full) they would hold half as many and leave more bilinear look-ups on
#   an empty cell, so the maps here use 1.0 m cells (more points per cell than the paper); quick
#   mode, with 3,000 points per frame, 2.0 m. The valid fraction at 0.5 m is reported for every map.
#   Occupancy (OctoMap) is not needed by the planner and is off (`occupancy_backend="none"`).
# * The AUV is flown by the full truth model (actuator lags) and every 0.1 s step is checked
#   against the TRUE seabed; the planner sees only its map. The paper does not say how it
#   checked collisions.
# * Each map is planned on with 3 MPPI seeds (`N_SEEDS`; the paper: one run); the table gives
#   the mean and the JSON every run. Fig. 10 shows seed 0. The GT map is the paper's: the stitched
#   ground truth of each map frame fused like the reconstructions; a run on the exact true
#   seabed ("oracle", beyond the paper) is added as a reference.
# * Distances to the terrain are measured against the true seabed (vertical clearance and 3-D
#   distance to the nearest seabed sample) and against the planning map (vertical clearance),
#   since the paper's "distance to the terrain map" is ambiguous. Smoothness is
#   sum |d2p/dt2|^2 over the path sampled at the 0.5 s replanning instants (m^2/s^4; the last,
#   shorter interval at the goal enters with its true dt); the paper gives no units or dt.
# * Timing is on 2 CPU cores (numpy), not a GPU.
# * Beyond the paper: the runs on the LiDiff and Ours maps are repeated with the
#   clearance cost on the map's lower confidence bound, depth - k std with k = 2
#   (`LCB_SIGMAS`, `CostWeights.depth_sigma_k`; the paper's runs are k = 0). The std is that of the map's
#   Kalman fusion (each point's variance from the sonar noise model); the per-point diffusion
#   uncertainty of `studyutils.recon.uncertainty` is not yet fed into these maps. Table III gains
#   the minimum true clearance of each map's runs and the share of the path's length flown over
#   cells whose true depth is shallower than the bound the run planned with.
#
# **Outputs:** `tab3_fig10_planning_table.png` / `.json` (Table III beside the paper's),
# `tab3_fig10_planning_2d.png` / `.json` (paths over the true depth, altitude profiles),
# `tab3_fig10_planning_3d.png` (pyvista: each map with its path), `tab3_fig10_planning.json`
# (every run, map statistics, ms per MPPI cycle at K = 512 and 1024, the claim's outcome).
#
# **Runtime:** quick about 1 min (K = 128 in the runs, 1 seed, 10 s timing runs; plus about
# 90 s once to reconstruct the quick frames); full about 2.5 min with cached reconstructions
# (23 closed-loop runs of about 150 cycles), plus about 4 min the first time to reconstruct the
# 70 map frames with LiDiff and Ours (2 cores).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
K_RUNS: int = 0  # MPPI samples K of the comparison runs (paper: K >= 512); 0: 128 in quick mode, 512 in full mode
N_SEEDS: int = 0  # MPPI seeds per map; 0: 1 in quick mode, 3 in full mode
LCB_SIGMAS: float = 2.0  # k of the lower-confidence-bound runs (beyond the paper): clearance to depth - k std

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("tab3_fig10_planning");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils.nav import mapstats
from studyutils.nav import path_metrics as pm
from studyutils.nav import planner as mppi
from studyutils.nav import ptm
from studyutils.recon import methods
from studyutils.sim import auv
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, plots, render

CFG = config.preset_for(QUICK, SEED)
METHODS = {"gt": "GT", "mid_i": "Mid-I", "lidiff": "LiDiff", "ours": "Ours"}
ORACLE = "true"                                   # the exact true seabed (beyond the paper)
LABELS = {**METHODS, ORACLE: "true seabed (oracle)"}
COLOURS = {"gt": "black", "mid_i": "tab:orange", "lidiff": "tab:blue", "ours": "tab:red", ORACLE: "0.5"}
PAPER = {  # Table III: length (m), smoothness, depth variation (m), min / mean distance (m)
    "mid_i": {"length_m": 164.79, "smoothness": 19.45, "depth_variation_m": 22.92, "min_distance_m": 2.44,
              "mean_distance_m": 10.43},
    "lidiff": {"length_m": 158.67, "smoothness": 18.38, "depth_variation_m": 22.18, "min_distance_m": 3.13,
               "mean_distance_m": 10.60},
    "ours": {"length_m": 153.65, "smoothness": 13.97, "depth_variation_m": 21.92, "min_distance_m": 3.22,
             "mean_distance_m": 11.58},
    "plan_ms": 42.0,
}
START_XY = np.array([310.0, 520.0])               # north, east (m), inside the navigation tile
GOAL_XY = np.array([385.0, 650.0])                # 150 m away, across the ridges
WEIGHTS = mppi.CostWeights()                      # target altitude 6 m, hard clearance 1 m; k = 0
LCB_METHODS = ("lidiff", "ours")                  # the learned maps, planned on again at k = LCB_SIGMAS
ALTITUDE_M = WEIGHTS.target_altitude_m
SPEED_MPS = 1000.0 * auv.RPM_TO_SPEED             # trim: 1000 rpm
MAP_RES_M = 2.0 if QUICK else 1.0                 # budget: the points per frame set the cell size
K_RUNS = K_RUNS or (128 if QUICK else 512)        # MPPI samples of the comparison runs (paper: K >= 512)
N_SEEDS = N_SEEDS or (1 if QUICK else 3)
DURATION_S = 200.0                                # the longest run (the straight line takes 90 s)
TIMING_S = 10.0 if QUICK else DURATION_S          # the K = 512 / 1024 timing runs
print(CFG.preset, f"map cells {MAP_RES_M} m, K = {K_RUNS}, {N_SEEDS} seed(s)")

# %% [markdown]
# ## The navigation tile and the route
# The navigation survey (lawn-mower lines 50 m above a held-out tile of the URTerrain-like
# seabed) gives the map frames; the AUV then plans 6 m above the same seabed. The straight
# line from start to goal crosses ridges and troughs: the planner has to climb and dive.

# %%
nav = dsm.build_nav_survey(CFG, "ur")
surface = nav.surface
idx = dsm.mapping_frames(nav, QUICK)
x0, x1, y0, y1 = nav.tile
inside = lambda p: x0 + 20 <= p[0] <= x1 - 20 and y0 + 20 <= p[1] <= y1 - 20   # noqa: E731
assert inside(START_XY) and inside(GOAL_XY), "start and goal must lie 20 m inside the tile"
line = START_XY + np.linspace(0.0, 1.0, 601)[:, None] * (GOAL_XY - START_XY)    # (601, 2)
line_depth = surface.depth_at(line[:, 0], line[:, 1])
route = {"start_xy_m": START_XY, "goal_xy_m": GOAL_XY,
         "straight_length_m": float(np.linalg.norm(GOAL_XY - START_XY)),
         "seabed_relief_on_line_m": float(line_depth.max() - line_depth.min()),
         "seabed_depth_variation_on_line_m": float(np.abs(np.diff(line_depth)).sum()),
         "target_altitude_m": ALTITUDE_M}
start_depth, goal_depth = (float(surface.depth_at(*p)) for p in (START_XY, GOAL_XY))
heading = float(np.arctan2(*(GOAL_XY - START_XY)[::-1]))
state0 = np.zeros(12)                                  # eta (x, y, z, phi, theta, psi) + nu
state0[[0, 1, 2, 5, 6]] = START_XY[0], START_XY[1], start_depth - ALTITUDE_M, heading, SPEED_MPS
goal = np.array([GOAL_XY[0], GOAL_XY[1], goal_depth - ALTITUDE_M])             # the terminal constraint
print(f"{len(nav.frames)} survey frames, {len(idx)} map frames; route {route}")
print("start state", np.round(state0, 3), "goal", np.round(goal, 2))

# %% [markdown]
# ## One terrain map per method
# Every map fuses the same frames (`mapping_frames`) with the odometry poses: the stitched
# ground truth of each frame (GT), or that frame's reconstruction by Mid-I, LiDiff or Ours
# (r x N points each, shared with the terrain-map notebooks through the reconstruction cache).
# Table: the share of observed cells, at our cell size and at the paper's 0.5 m, and the depth
# error of the map's look-up against the true seabed at 20,000 points drawn uniformly from a 40 m
# corridor around the route (`mapstats.corridor_points`, `mapstats.lookup_depth_errors`).

# %%
frames = {"gt": [nav.frames.gt[i] for i in idx]}
for m in ("mid_i", "lidiff", "ours"):
    frames[m] = methods.reconstruct_frames(m, nav.frames, idx, CFG, train_family="ur", seed=SEED, progress=True)
poses = nav.frames.poses[idx]
map_cfg = ptm.PTMConfig.from_tile(nav.tile, occupancy_backend="none", resolution_m=MAP_RES_M)
maps = {m: ptm.build_map(frames[m], poses, map_cfg) for m in METHODS}
maps[ORACLE] = ptm.TerrainMap.from_surface(surface, map_cfg)

corridor = mapstats.corridor_points(START_XY, GOAL_XY, 20.0, 20000, np.random.default_rng(SEED))  # (20000, 2)
corridor_true = surface.depth_at(corridor[:, 0], corridor[:, 1])
paper_res_cfg = ptm.PTMConfig.from_tile(nav.tile, occupancy_backend="none", resolution_m=0.5)
map_stats = {}
for m in METHODS:
    map_stats[m] = {
        "points_per_frame": float(np.mean([len(f) for f in frames[m]])),
        "cells_valid": float(maps[m].layers()["valid"].mean()),
        "cells_valid_at_0.5m": float(ptm.build_map(frames[m], poses, paper_res_cfg).layers()["valid"].mean()),
        **{f"corridor_{k}": v for k, v in mapstats.lookup_depth_errors(maps[m], corridor, corridor_true).items()},
    }
for m, s in map_stats.items():
    print(f"{LABELS[m]:8s} " + "  ".join(f"{k} {val:.3g}" for k, val in s.items()))

# %% [markdown]
# ## Closed loop: plan on the map, fly the truth
# Every 0.5 s the planner (K samples, 20 steps of 0.5 s) reads its map; the truth model with
# actuator lags flies the command for 0.5 s in 0.1 s steps, each checked against the true
# seabed (a collision stops the run). A run ends at the goal (5 m horizontally) or after
# 200 s. Same start, goal, weights and seeds for every map.

# %%
def fly(m, weights, k):
    """One closed-loop run of seed ``k`` on map ``m`` with cost ``weights``: the result and its metrics."""
    res = mppi.run_closed_loop(mppi.MPPI(mppi.MPPIConfig(num_samples=K_RUNS, weights=weights), seed=1000 * SEED + k),
                               state0, maps[m], goal, surface, duration_s=DURATION_S)
    met = pm.path_metrics(res.t, res.states[:, :3], surface=surface, terrain_map=maps[m])
    met.update(stop_reason=res.stop_reason, reached=res.reached, collided=res.collided,
               truth_min_clearance_m=res.min_clearance_m, plan_ms_median=float(np.median(res.plan_ms)),
               pitch_abs_max_deg=float(np.degrees(np.abs(res.states[:, 4]).max())),
               **pm.bound_violation(res.states[:, :3], maps[m], surface, weights.depth_sigma_k))
    return {"result": res, "metrics": met}


runs = {}
for m in (*METHODS, ORACLE):
    runs[m] = []
    for k in range(N_SEEDS):
        runs[m].append(fly(m, WEIGHTS, k))
        res, met = runs[m][-1]["result"], runs[m][-1]["metrics"]
        print(f"{LABELS[m]:22s} seed {k}: {res.stop_reason:9s} L {met['length_m']:6.1f} m  J {met['smoothness']:6.3f}  "
              f"dz {met['depth_variation_m']:5.1f} m  true clearance min {met['true_clearance_min_m']:5.2f} "
              f"mean {met['true_clearance_mean_m']:5.2f} m  map clearance min {met['map_clearance_min_m']:6.2f} m  "
              f"{met['plan_ms_median']:.0f} ms/cycle")

# %% [markdown]
# ## Beyond the paper: planning on the lower confidence bound of the seabed
# The clearance terms (target altitude, soft margin, hard clearance) above are measured to the
# map's mean depth. Here the learned maps are planned on again with the clearance measured to
# depth - k std (depths positive down: the seabed assumed closer to the vehicle), std the square
# root of the map's Kalman variance. That variance comes from the sonar noise model of each
# fused point, not from the diffusion model's own spread (`studyutils.recon.uncertainty` is not
# yet fed into these maps). Unknown cells keep their handling (the shallowest seabed in view, now
# of the lowered one). For every run, "below bound" is the share of the path's length flown over
# cells whose true depth is shallower than the bound that run planned with (at k = 0: the mean).

# %%
lcb_weights = mppi.CostWeights(depth_sigma_k=LCB_SIGMAS)
lcb_key = lambda m: f"{m}_k{LCB_SIGMAS:g}"                            # noqa: E731
LABELS.update({lcb_key(m): f"{LABELS[m]}, k = {LCB_SIGMAS:g}" for m in LCB_METHODS})
for m in LCB_METHODS:
    runs[lcb_key(m)] = []
    for k in range(N_SEEDS):
        runs[lcb_key(m)].append(fly(m, lcb_weights, k))
        res, met = runs[lcb_key(m)][-1]["result"], runs[lcb_key(m)][-1]["metrics"]
        print(f"{LABELS[lcb_key(m)]:22s} seed {k}: {res.stop_reason:9s} L {met['length_m']:6.1f} m  "
              f"J {met['smoothness']:6.3f}  true clearance min {met['truth_min_clearance_m']:5.2f} m  "
              f"below bound {100 * met['share_below_bound']:5.1f} % (k = 0 run: "
              f"{100 * runs[m][k]['metrics']['share_below_bound']:5.1f} %)")

# %% [markdown]
# ## Time per MPPI cycle at K = 512 and K = 1024
# The wall time of `MPPI.command` (sampling, 512 or 1024 rollouts of the 6-DOF model over 100
# substeps, terrain look-ups, weights, smoothing), median over the cycles of one run on the GT
# map (quick mode: a 10 s run). Paper: 42 ms per cycle on an RTX 4090.

# %%
timing = {}
for K in (512, 1024):
    res = mppi.run_closed_loop(mppi.MPPI(mppi.MPPIConfig(num_samples=K, weights=WEIGHTS), seed=1000 * SEED),
                               state0, maps["gt"], goal, surface, duration_s=TIMING_S)
    timing[f"K{K}"] = {"ms_median": float(np.median(res.plan_ms)), "ms_p95": float(np.percentile(res.plan_ms, 95)),
                       "cycles": int(len(res.plan_ms)), "stop_reason": res.stop_reason,
                       "length_m": pm.path_length(res.states[:, :3])}
    print(f"K = {K}: {timing[f'K{K}']['ms_median']:.1f} ms per cycle (median of {len(res.plan_ms)}), "
          f"p95 {timing[f'K{K}']['ms_p95']:.1f} ms; run ended: {res.stop_reason}")

# %% [markdown]
# ## Table III beside the paper's
# Our columns are means (+- std) over the seeds; where not every run reached the goal, the mean
# over the runs that did follows in brackets. "min/mean dist (true)" is the 3-D distance to the true
# seabed, "clearance (map)" the vertical clearance above the run's own planning map (the
# paper's reading, probably); "runs reached" counts runs that got to the goal without a
# collision. Beyond the paper: "true clear. min" is the smallest vertical clearance above the true
# seabed at any 0.1 s step of the map's runs, "below bound" the mean share of the path's length
# over cells whose true depth is shallower than the bound planned with (k = 0: the map's mean
# depth), and the rows with k are the lower-confidence-bound runs of the section above.

# %%
def summary(m):
    rs = [r["metrics"] for r in runs[m]]
    mean = lambda key: float(np.mean([r[key] for r in rs]))   # noqa: E731
    return {"length_m": mean("length_m"), "smoothness": mean("smoothness"),
            "depth_variation_m": mean("depth_variation_m"),
            "true_distance_min_m": float(min(r["true_distance_min_m"] for r in rs)),
            "true_distance_mean_m": mean("true_distance_mean_m"),
            "true_clearance_min_m": float(min(r["true_clearance_min_m"] for r in rs)),
            "map_clearance_min_m": float(min(r["map_clearance_min_m"] for r in rs)),
            "map_clearance_mean_m": mean("map_clearance_mean_m"),
            "truth_min_clearance_m": float(min(r["truth_min_clearance_m"] for r in rs)),
            "share_below_bound": mean("share_below_bound"),
            "n_reached": sum(r["reached"] for r in rs), "n_collided": sum(r["collided"] for r in rs),
            "n_runs": len(rs), "length_std_m": float(np.std([r["length_m"] for r in rs])),
            "smoothness_std": float(np.std([r["smoothness"] for r in rs])),
            "length_reached_m": float(np.mean([r["length_m"] for r in rs if r["reached"]] or [np.nan])),
            "smoothness_reached": float(np.mean([r["smoothness"] for r in rs if r["reached"]] or [np.nan]))}


table = {m: summary(m) for m in (*METHODS, ORACLE)}
table_lcb = {m: summary(lcb_key(m)) for m in LCB_METHODS}
header = ["map", "length (m)", "smoothness", "depth var. (m)", "min dist (m)", "mean dist (m)",
          "map clear. min/mean (m)", "true clear. min (m)", "below bound", "runs reached"]
rows = []
for m in (*METHODS, *(lcb_key(b) for b in LCB_METHODS), ORACLE):
    if m in PAPER:
        p = PAPER[m]
        rows.append([f"{LABELS[m]} (paper)", *(f"{p[k]:.2f}" for k in ("length_m", "smoothness", "depth_variation_m",
                                                                        "min_distance_m", "mean_distance_m")),
                     "-", "-", "-", "-"])
    s = {**table, **{lcb_key(b): table_lcb[b] for b in LCB_METHODS}}[m]
    reached_only = s["n_reached"] < s["n_runs"] and s["n_reached"] > 0
    rows.append([f"{LABELS[m]} (ours)", f"{s['length_m']:.2f} +- {s['length_std_m']:.2f}"
                 + (f" [{s['length_reached_m']:.1f}]" if reached_only else ""),
                 f"{s['smoothness']:.3f} +- {s['smoothness_std']:.3f}"
                 + (f" [{s['smoothness_reached']:.2f}]" if reached_only else ""), f"{s['depth_variation_m']:.2f}",
                 f"{s['true_distance_min_m']:.2f}", f"{s['true_distance_mean_m']:.2f}",
                 f"{s['map_clearance_min_m']:.2f} / {s['map_clearance_mean_m']:.2f}",
                 f"{s['truth_min_clearance_m']:.2f}", f"{100 * s['share_below_bound']:.1f} %",
                 f"{s['n_reached']}/{s['n_runs']}"])
fig = plots.table_figure(rows, header, title=f"Table III: path planner performance ({CFG.preset} preset, "
                         f"K = {K_RUNS}, {N_SEEDS} seed(s); ours: mean +- std over all runs, [mean over the runs that reached the "
                         "goal]; smoothness in m^2/s^4 at 0.5 s)\norderings, not absolute values, compare with the paper "
                         "(own simulation)",
                         col_width=2.1)
figures.save_figure(fig, "tab3_fig10_planning_table", {"rows": rows, "table": table, "table_lcb": table_lcb,
                                                      "lcb_sigmas": LCB_SIGMAS, "paper": PAPER}, CFG)
for r in rows:
    print(" | ".join(f"{c:.2f}" if isinstance(c, float) else str(c) for c in r))

# %% [markdown]
# ## Fig. 10 (2-D): the paths over the true depth, and their altitude
# Left: seed-0 path of every map over the true seabed of the tile (shaded depth; the other
# seeds thin), start (o) and goal (*). Right: the vertical clearance above the true seabed along each path, and the seabed
# under the straight line (grey, right axis).

# %%
fig, (ax, ax2) = plt.subplots(1, 2, figsize=(16, 7), layout="constrained", gridspec_kw={"width_ratios": [1, 1.2]})
ix = (surface.x >= x0) & (surface.x <= x1)
iy = (surface.y >= y0) & (surface.y <= y1)
tile_depth = surface.depth[np.ix_(ix, iy)]
im = ax.imshow(-tile_depth, origin="lower", cmap="viridis", extent=(y0, y1, x0, x1))
ax.contour(surface.y[iy], surface.x[ix], -tile_depth, 12, colors="w", linewidths=0.3, alpha=0.6)
fig.colorbar(im, ax=ax, label="seabed height (m, -depth)", shrink=0.8)
paths_2d = {}
for m in (ORACLE, *METHODS):
    for r in runs[m][1:]:                                     # the other seeds, thin
        ax.plot(r["result"].states[:, 1], r["result"].states[:, 0], color=COLOURS[m], lw=0.8, alpha=0.5)
    S = runs[m][0]["result"].states
    paths_2d[m] = S[:, :3]
    ax.plot(S[:, 1], S[:, 0], color=COLOURS[m], lw=2 if m != ORACLE else 1.2, ls="--" if m == ORACLE else "-",
            label=f"{LABELS[m]}: {runs[m][0]['metrics']['length_m']:.1f} m, {runs[m][0]['result'].stop_reason}")
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(S[:, :2], axis=0), axis=1))])
    ax2.plot(along, surface.depth_at(S[:, 0], S[:, 1]) - S[:, 2], color=COLOURS[m], ls="--" if m == ORACLE else "-",
             label=LABELS[m])
ax.plot(*START_XY[::-1], "wo", ms=9, mec="k"); ax.plot(*GOAL_XY[::-1], "w*", ms=15, mec="k")
ax.set(xlabel="east (m)", ylabel="north (m)", aspect="equal", title="seed-0 paths over the true seabed")
ax.legend(loc="upper left", fontsize=8)
ax2.axhline(WEIGHTS.hard_clearance_m, color="r", lw=0.8, ls=":", label="planner's hard clearance")
ax2.axhline(0.0, color="k", lw=0.8)
ax2.set(xlabel="distance along the path (m)", ylabel="clearance above the true seabed (m)",
        title="altitude along the path (target 6 m)")
axr = ax2.twinx()
axr.plot(np.linspace(0, route["straight_length_m"], len(line_depth)), -line_depth, color="0.6", lw=3, alpha=0.4)
axr.set_ylabel("seabed height under the straight line (m)", color="0.5")
ax2.legend(loc="lower right", fontsize=8)
figures.save_figure(fig, "tab3_fig10_planning_2d", {"paths_seed0": paths_2d, "route": route}, CFG)

# %% [markdown]
# ## Fig. 10 (3-D): each map with the path planned on it (pyvista, off-screen)
# The depth layer of each map (a 40 m margin around the route, height exaggerated 3x) with its
# seed-0 path (red) and the oracle path on the true seabed (white) for reference.

# %%
def map_crop(tmap, margin=40.0):
    L = tmap.layers()
    lo, hi = np.minimum(START_XY, GOAL_XY) - margin, np.maximum(START_XY, GOAL_XY) + margin
    sx, sy = (tmap.x >= lo[0]) & (tmap.x <= hi[0]), (tmap.y >= lo[1]) & (tmap.y <= hi[1])
    return tmap.x[sx], tmap.y[sy], L["depth"][np.ix_(sx, sy)].T            # depth (ny, nx) for render


def dense(path, step=0.25):
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.arange(0.0, s[-1], step)
    return np.column_stack([np.interp(q, s, path[:, k]) for k in range(3)])


cam = render.Camera(azimuth_deg=-30.0, elevation_deg=35.0, z_exaggeration=3.0, zoom=1.3)
views = []
for m in METHODS:
    views.append(render.render_layers(
        [{"surface": map_crop(maps[m])},
         {"points": dense(paths_2d[ORACLE]), "color": "white", "point_size": 4.0},
         {"points": dense(paths_2d[m]), "color": "red", "point_size": 6.0}],
        camera=cam, window_size=(800, 560), title=f"{LABELS[m]} map, seed 0: {runs[m][0]['metrics']['length_m']:.1f} m, "
        f"{runs[m][0]['result'].stop_reason}; {table[m]['n_reached']}/{N_SEEDS} runs reached the goal",
        scalar_bar="seabed height (m)"))
image = np.concatenate([np.concatenate(views[:2], axis=1), np.concatenate(views[2:], axis=1)], axis=0)
plt.figure(figsize=(16, 11)); plt.imshow(image); plt.axis("off")
figures.save_image(image, "tab3_fig10_planning_3d", {"image_std": float(image.std())}, CFG)

# %% [markdown]
# Optional: `STUDYUTILS_INTERACTIVE=1 jupyter lab` makes the Ours map above interactive (pyvista, trame); the study
# site (`make site`) shows it as an interactive vtk.js scene.

# %%
render.show_layers([{"surface": map_crop(maps["ours"])},
                    {"points": dense(paths_2d[ORACLE]), "color": "white", "point_size": 4.0},
                    {"points": dense(paths_2d["ours"]), "color": "red", "point_size": 6.0}],
                   camera=cam, window_size=(800, 560), title=f"{LABELS['ours']} map, seed 0",
                   scalar_bar="seabed height (m)", static=False,
                   scene="tab3_fig10_planning")

# %% [markdown]
# ## Check: the paper's numbers beside ours, and the claim
# The claim holds when every Ours run reaches the goal without a collision against the true
# seabed and, against each of Mid-I and LiDiff, its mean length and mean smoothness are lower
# (or that baseline did not reach the goal in every run). Whatever the outcome, the comparison
# is only meaningful if the planner works on a correct map: every GT-map run must reach the goal
# without a collision, over a route with at least 5 m of relief. That is what is asserted;
# the claim's outcome is printed and recorded, never bent.

# %%
def safe(m):
    return table[m]["n_reached"] == table[m]["n_runs"] and table[m]["n_collided"] == 0


beats = {b: (not safe(b)) or (table["ours"]["length_m"] < table[b]["length_m"]
                              and table["ours"]["smoothness"] < table[b]["smoothness"]) for b in ("mid_i", "lidiff")}
claim_holds = bool(safe("ours") and all(beats.values()))
meaningful = {"gt_runs_reached_without_collision": safe("gt"),
              "route_relief_over_5m": route["seabed_relief_on_line_m"] > 5.0}
collisions = {m: table[m]["n_collided"] for m in (*METHODS, ORACLE)}
for m in ("mid_i", "lidiff", "ours"):
    p, s = PAPER[m], table[m]
    print(f"{LABELS[m]:7s} paper L {p['length_m']:7.2f} J {p['smoothness']:6.2f} dz {p['depth_variation_m']:6.2f} "
          f"min {p['min_distance_m']:5.2f} mean {p['mean_distance_m']:6.2f} | ours L {s['length_m']:7.2f} "
          f"J {s['smoothness']:6.3f} dz {s['depth_variation_m']:6.2f} min {s['true_distance_min_m']:5.2f} "
          f"mean {s['true_distance_mean_m']:5.2f} (true seabed), reached {s['n_reached']}/{s['n_runs']}")
print(f"ms per MPPI cycle: K=512 {timing['K512']['ms_median']:.1f}, K=1024 {timing['K1024']['ms_median']:.1f} "
      f"(paper {PAPER['plan_ms']} ms, RTX 4090)")
print("collisions against the true seabed:", collisions)
if claim_holds:
    print("claim reproduced: Ours gives the shortest and smoothest safe path", beats)
else:
    print("CLAIM NOT REPRODUCED" + (" (quick preset: checkpoints trained for seconds)" if QUICK else ""),
          {"ours_safe": safe("ours"), "beats": beats,
           "length_m": {m: table[m]["length_m"] for m in METHODS},
           "smoothness": {m: table[m]["smoothness"] for m in METHODS}})
figures.save_numbers("tab3_fig10_planning", {
    "claim_holds": claim_holds, "claim_not_reproduced": not claim_holds, "beats": beats, "ours_safe": safe("ours"),
    "meaningful": meaningful, "collisions": collisions, "table": table, "paper": PAPER, "timing_ms": timing,
    "table_lcb": table_lcb, "lcb_sigmas": LCB_SIGMAS,
    "map_stats": map_stats, "route": route, "map_resolution_m": MAP_RES_M, "k_runs": K_RUNS, "n_seeds": N_SEEDS,
    "runs": {m: [r["metrics"] for r in runs[m]] for m in runs},
    "smoothness_convention": "sum over interior samples of |second divided difference of p in t|^2, path sampled "
                             "at the 0.5 s replanning instants (last interval: its true dt), m^2/s^4",
}, CFG)
assert all(meaningful.values()), meaningful

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("tab3_fig10_planning")
figures.provenance(CFG)["packages"]
