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
# # Fig. 5: reconstruction of real multibeam swaths (and the 0.8094 m real-data CD)
#
# **Reproduces:** paper Sec. VII-B(3) and Fig. 5: the model trained on simulated frames
# reconstructs raw real MBES frames, scored by the Chamfer distance (paper eq. 11) against a
# ground truth stitched from the survey (paper: CD 0.8094 m for ours, no baseline given). Also a
# check of our simulator's noise model against real swaths (supports Sec. VII-A).
#
# **Claim checked:** on real data the reconstruction is closer to the ground truth than the
# sparse input and than Mid-I (lower CD), with Mid-I, GP and the raw input on the same frames.
#
# **Deviations from the paper:** the paper's Antarctic EM2040 survey (100 m altitude) is not
# reachable offline; we use a real R2Sonic 2026 swath from San Francisco Bay (923 pings x 256
# beams, about 10 m depth, 38 m swath, one 36 m line). Its footprint is about 4.5x smaller than a
# training frame's, so each real frame is scaled isotropically about a sensor-like origin until
# its across-track footprint matches the training footprint (slopes kept), reconstructed, and
# scaled back; the model is never fine-tuned on real data. A frame is a window of consecutive
# pings as long (after scaling) as a training frame, sub-sampled to the model's N. The paper's
# ground truth includes the input soundings; ours is **held out**: input from the odd pings only,
# ground truth stitched from the even pings only (no sounding is in both); the paper-style ground
# truth (all pings) is reported too. CD is given in real metres (our frames are 10 m deep, the
# paper's 100 m, so the magnitudes are not comparable) and at the training scale; the F-score
# (beta 0.5) is computed at 0.5 m at the training scale (0.11 m real).
#
# **Outputs:** `fig05_realworld_swath.png` (pyvista: the stitched real swath, coloured by
# height, with the frames), `fig05_realworld.png` (pyvista: input, Mid-I, GP, ours, ground
# truth of one frame, and a simulated training frame for comparison), `fig05_realworld_metrics.png`
# (per-frame CD and F-score), `fig05_realworld_noise.png` (real vs simulated noise and outlier
# statistics per beam angle), `fig05_realworld_table.png`, `fig05_realworld_claim.json`, each
# PNG with its `.json`.
#
# **Runtime:** quick about 30 s (4 frames, GP on 2 of them), full about 2.5 min (16 frames; GP
# and the model about 3 s per frame each on 2 cores), once the simulated dataset is cached (a
# rebuild adds about 1 min).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
N_FRAMES: int = 0  # real frames along the line; 0: 4 in quick mode, 16 in full mode
GP_FRAMES: int = 0  # the GP runs on the first GP_FRAMES frames (about 4 s each); 0: 2 in quick mode, every frame in full mode
SIM_PINGS: int = 0  # simulated pings over a flat seabed for the noise check; 0: 4 in quick mode, 12 in full mode

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("fig05_realworld");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils import bench
from studyutils.io import framing, readers, realworld, registry, stitching
from studyutils.recon import checkpoint, context, gate, methods, metrics
from studyutils.sim import dataset as dsm
from studyutils.sim import dataset_stats
from studyutils.sim import sonar
from studyutils.sim.terrain import Surface
from studyutils.study import config, figures, plots, render
from studyutils.study.seeding import stream, torch_generator

CFG = config.preset_for(QUICK, SEED)
N_FRAMES = N_FRAMES or (4 if QUICK else 16)
GP_FRAMES = GP_FRAMES or (2 if QUICK else N_FRAMES)  # GP costs about 4 s per frame
SIM_PINGS = SIM_PINGS or (4 if QUICK else 12)  # simulated pings over a flat seabed for the noise check
PAPER = {"cd_ours_m": 0.8094, "points_in": 4000, "points_out": 20000, "altitude_m": 100.0,
         "sonar": "Kongsberg EM2040, 400 beams, 120 deg", "gt": "stitched from the same survey (input included)"}
print(CFG.preset, CFG.data.points_per_frame, CFG.data.gt_ratio)

# %% [markdown]
# ## The real swath: read and georeference the R2Sonic pings
# Ranges from the two-way travel times, roll and pitch applied by the reader, heading and the
# positions (local north-east-down, metres) by `Swath.georeference()`. The reader marks a beam
# invalid when its depth lies more than 5 robust std from the median of its neighbours
# (`readers.xtf.median_residual_gate`: the file's Q0 quality nibble rejects no beam); `valid_fraction`
# below is the share it keeps.

# %%
swath = readers.read_r2sonic_xtf(registry.fetch("r2sonic_xtf"))
ned = swath.georeference()  # (P, B, 3)
valid = swath.valid & np.isfinite(ned).all(axis=2)
n_pings, n_beams = valid.shape
# the swath's geometry (ping spacing, width) from every detection, before the gate: a per-ping
# mean over the accepted beams only would move with each rejected beam
r2_raw = readers.read_r2sonic_xtf(registry.fetch("r2sonic_xtf"), gate_sd=None)  # Q0 only, no residual gate
centre = np.nanmean(r2_raw.georeference(), axis=1)  # (P, 3) mean sounding per ping
ping_step_m = float(np.nanmedian(np.linalg.norm(np.diff(centre[:, :2], axis=0), axis=1)))
width_m = float(np.nanmedian(np.nanmax(r2_raw.points[..., 1], axis=1) - np.nanmin(r2_raw.points[..., 1], axis=1)))
heading_deg = np.rad2deg(swath.attitude[:, 2])
real = {
    "pings": n_pings, "beams": n_beams, "valid_fraction": swath.valid_fraction,
    "depth_below_sonar_m_p1_p50_p99": np.nanpercentile(swath.points[..., 2][valid], [1, 50, 99]),
    "swath_width_m": width_m, "ping_step_m": ping_step_m,
    "track_length_m": float(np.nansum(np.linalg.norm(np.diff(centre[:, :2], axis=0), axis=1))),
    "heading_deg_min_max": [float(heading_deg.min()), float(heading_deg.max())],
    "ping_period_s": float(np.median(np.diff(swath.time_s))),
}
for k, v in real.items():
    print(f"{k:32s} {np.round(v, 4)}")

# %% [markdown]
# ## Adapting the real frames to the training geometry
# The model was trained on URTerrain-like frames: one ping of a 120 deg x 40 deg fan 50 m above
# the seabed, N points over a footprint of about 173 m x 36 m. The real swath is 38 m wide at
# 10 m depth. The frame rule that `reconstruct` and `map` apply to every survey
# (`studyutils.io.framing`) sets both numbers from the swath itself: the scale `s` = (training
# across-track footprint) / (real swath width), so that the across-track footprints match, and
# the pings per frame, the window of consecutive pings whose along-track length, times `s`,
# equals the training along-track footprint. X_{i-1} is the window moved back by the distance the simulated AUV travels
# between two frames (1 s at its survey speed), divided by `s`. Each frame is expressed in a
# sensor-like frame: x forward along the window's mean heading, y starboard, z down, origin
# above the centroid of the input soundings, at 50 m / `s` (so 50 m after scaling, the
# training altitude). Reconstructions are scaled back by 1 / `s` before they are scored.

# %%
sim_ds = dsm.build_dataset(CFG, "ur")
sim_stats = dataset_stats.frame_statistics(sim_ds)
ALTITUDE_M = CFG.data.ur_altitude_m
TRAIN_FRAME = dsm.training_frame(CFG, "ur")
RULE = framing.frame_settings(framing.survey_geometry(swath, ned, valid), TRAIN_FRAME)
SCALE, PINGS_PER_FRAME = RULE.scale, RULE.pings_per_frame
print("frame rule:", RULE.describe(framing.survey_geometry(swath, ned, valid)), *RULE.notes)
sonar_cfg = dsm.sonar_config(CFG.data)
SHIFT = max(1, int(round(sim_stats["speed_mps_mean"] / sonar_cfg.rate_hz / SCALE / ping_step_m)))
geometry = {
    "scale": SCALE, "pings_per_frame": PINGS_PER_FRAME, "previous_shift_pings": SHIFT,
    "train_footprint_along_m": TRAIN_FRAME.along_m, "train_footprint_across_m": TRAIN_FRAME.across_m,
    "train_footprint_measured_along_across_m": [sim_stats["footprint_along_m"], sim_stats["footprint_across_m"]],
    "real_frame_along_m": PINGS_PER_FRAME * ping_step_m, "real_frame_across_m": width_m,
    "train_speed_mps": sim_stats["speed_mps_mean"], "train_altitude_m": ALTITUDE_M,
    "real_altitude_m": float(real["depth_below_sonar_m_p1_p50_p99"][1]),
    "origin_altitude_real_m": ALTITUDE_M / SCALE,
}
for k, v in geometry.items():
    print(f"{k:40s} {np.round(v, 4)}")

# %% [markdown]
# ## Protocol: input from the odd pings, ground truth held out (even pings only)
# Ground truth as the paper builds it (all soundings stitched into one map by the simulated
# datasets' own stitcher, `io.stitching.stitch_map`: their per-column depth gate, then open3d's
# voxel averaging at the preset's map voxel divided by `s`),
# but from the **even pings only**; the inputs come from the odd pings. A frame's ground truth is
# the map inside the footprint swept by its window (map points within two voxels of a sounding
# of the window), r x N of them drawn at random. The paper-style ground truth (map of all pings,
# input soundings included) is scored too. The frames are spread evenly over the line, so
# neighbouring frames overlap.

# %%
rows = np.arange(n_pings)
odd = rows % 2 == 1
VOXEL_M = CFG.data.map_voxel_m / SCALE
gt_map = stitching.stitch_map(ned[valid & ~odd[:, None]], VOXEL_M, cell_m=1.0 / SCALE, gate_m=1.0 / SCALE)
paper_map = stitching.stitch_map(ned[valid], VOXEL_M, cell_m=1.0 / SCALE, gate_m=1.0 / SCALE)
groups = realworld.ping_groups(n_pings, PINGS_PER_FRAME, N_FRAMES, first=SHIFT)
frames = realworld.swath_frames(ned, valid, swath.attitude[:, 2], groups, odd, SHIFT, SCALE, ALTITUDE_M)
N, M = CFG.data.points_per_frame, CFG.data.points_out
overlap = max(0.0, 1.0 - (groups[1, 0] - groups[0, 0]) / PINGS_PER_FRAME) if len(groups) > 1 else 0.0
protocol = {"input_pings": "odd", "gt_pings": "even", "map_voxel_real_m": VOXEL_M,
            "gt_map_points": len(gt_map), "paper_map_points": len(paper_map), "frames": len(frames),
            "windows": groups.tolist(), "consecutive_frame_overlap": overlap, "N": N, "rN": M}
print(protocol)


def sample(points, n, rng):
    """n of the points at random (without replacement when there are enough)."""
    return points[rng.choice(len(points), size=n, replace=len(points) < n)]


cases = []
for i, fr in enumerate(frames):
    rng = stream(SEED, f"fig05/frame/{i}")
    pl = fr.placement
    gt_all = gt_map[realworld.footprint_mask(gt_map, fr.footprint_ned, 2 * VOXEL_M)]
    gt_paper_all = paper_map[realworld.footprint_mask(paper_map, fr.footprint_ned, 2 * VOXEL_M)]
    cases.append({
        "x": sample(pl.to_frame(fr.input_ned), N, rng),  # X_i, model coordinates
        "x_prev": sample(pl.to_frame(fr.previous_ned), N, rng),  # X_{i-1} in frame i's coordinates
        "dense_input": sample(pl.to_frame(fr.input_ned), M, rng),  # reference: r x N real input soundings
        "gt": sample(pl.to_frame(gt_all), M, rng), "gt_paper": sample(pl.to_frame(gt_paper_all), M, rng),
        "gt_available": len(gt_all), "input_soundings": len(fr.input_ned),
    })
print(f"per frame: {np.mean([c['input_soundings'] for c in cases]):.0f} input soundings -> N = {N}; "
      f"{np.mean([c['gt_available'] for c in cases]):.0f} held-out map points -> rN = {M}")
# the scaled real frame beside a simulated training frame
train_i = int(sim_ds.indices("test")[0])
spacing = {"train_input_m": realworld.mean_spacing(sim_ds.points[train_i]),
           "real_input_scaled_m": float(np.mean([realworld.mean_spacing(c["x"]) for c in cases])),
           "train_relief_m": float(np.ptp(np.percentile(sim_ds.gt[train_i][:, 2], [1, 99]))),
           "real_relief_scaled_m": float(np.mean([np.ptp(np.percentile(c["gt"][:, 2], [1, 99])) for c in cases])),
           "real_depth_scaled_m": float(np.mean([c["gt"][:, 2].mean() for c in cases]))}
print({k: round(v, 3) for k, v in spacing.items()})
# the footprints actually swept by the frames, after scaling: along-track length of the central
# strip (|y| < 10 m) and across-track width of the central strip (|x| < 2 m); the vessel turns by
# about 8 deg per frame, so the swath's outer edge sweeps a longer strip than its centre
def swept_extent(p):
    return [np.ptp(p[np.abs(p[:, 1]) < 10.0, 0]), np.ptp(p[np.abs(p[:, 0]) < 2.0, 1])]


swept = np.array([swept_extent(fr.placement.to_frame(fr.footprint_ned)) for fr in frames])
geometry["frame_footprint_scaled_along_across_m"] = swept.mean(axis=0).tolist()
print("scaled frame footprint (along, across):", np.round(swept.mean(axis=0), 1), "m; training:",
      round(TRAIN_FRAME.along_m, 1), round(TRAIN_FRAME.across_m, 1), "m (flat seabed);",
      round(sim_stats["footprint_along_m"], 1), round(sim_stats["footprint_across_m"], 1), "m measured on the frames")
# no input sounding of any frame is a sounding of a ground-truth (even) ping
as_rows = lambda a: np.ascontiguousarray(a).view(np.dtype((np.void, 24))).ravel()  # noqa: E731
even_rows = as_rows(ned[valid & ~odd[:, None]])
input_in_gt = sum(int(np.isin(as_rows(fr.input_ned), even_rows).sum()) for fr in frames)
protocol["input_soundings_in_gt_pings"] = input_in_gt
print("input soundings that belong to ground-truth pings:", input_in_gt)

# %% [markdown]
# ## The real swath (pyvista)
# The stitched map of all pings, coloured by height, with the first frame's input soundings
# (red) and the input of the frame shown below (black).

# %%
SHOW = min(len(frames) // 2, GP_FRAMES - 1)  # a frame that the GP ran on
show_map = paper_map[:: max(1, len(paper_map) // 60000)]
image = render.render_layers(
    [{"points": show_map, "point_size": 2.0},
     {"points": frames[0].input_ned[::4], "color": "red", "point_size": 2.0},
     {"points": frames[SHOW].input_ned[::4], "color": "black", "point_size": 2.0}],
    camera=render.Camera(azimuth_deg=-30, elevation_deg=45, z_exaggeration=3.0),
    title=f"R2Sonic 2026 swath, San Francisco Bay: {n_pings} pings x {n_beams} beams (z x3)",
    scalar_bar="height (m)")
plt.figure(figsize=(10, 6.5)); plt.imshow(image); plt.axis("off")
figures.save_image(image, "fig05_realworld_swath", {"real": real, "geometry": geometry}, CFG)

# %% [markdown]
# Optional: `STUDYUTILS_INTERACTIVE=1 jupyter lab` makes the swath above interactive (pyvista, trame); the study
# site (`make site`) shows it as an interactive vtk.js scene.

# %%
render.show_layers([{"points": show_map, "point_size": 2.0},
                    {"points": frames[0].input_ned[::4], "color": "red", "point_size": 2.0},
                    {"points": frames[SHOW].input_ned[::4], "color": "black", "point_size": 2.0}],
                   camera=render.Camera(azimuth_deg=-30, elevation_deg=45, z_exaggeration=3.0),
                   title=f"R2Sonic 2026 swath: {n_pings} pings x {n_beams} beams (z x3)", static=False,
                   scene="fig05_realworld")

# %% [markdown]
# ## Reconstruct every frame with the shipped checkpoint and the baselines
# All methods see the same X_i (N points in the scaled frame). The raw input is X_i itself;
# Mid-I and GP run on X_i after the outlier gate (like every method, docs/decisions.md, "Outlier gate on every input"); ours
# is the shipped `ur_ours_<preset>` checkpoint (no fine-tuning), with X_{i-1} from the earlier
# window and, as on the simulated surveys, its K past frames (the earlier windows' inputs, moved
# into frame i's coordinates and cropped to its footprint) joined to its condition; where the
# windows do not overlap, the crop keeps little of them. "Ours (paper)" is the paper's model
# (`ur_ours_paper_<preset>`, X_i and X_{i-1} only), to show what the temporal context does on real
# frames, which it was not trained on. "Ours, not rescaled" feeds the same frame at its real size (no adaptation), to show
# what the rescaling does. "input soundings (r x N)" is a reference, not a method: r x N real
# soundings of the input pings, i.e. a perfect densification that keeps the sensor noise.

# %%
recon, ckpt_cfg, payload = checkpoint.load_checkpoint(checkpoint.shipped_checkpoint("ur", "ours", CFG.preset), expect=CFG,
                                                 fields=("data.points_per_frame", "data.gt_ratio"))
recon_paper = checkpoint.load_checkpoint(checkpoint.shipped_checkpoint("ur", "ours_paper", CFG.preset), expect=CFG,
                                    fields=("data.points_per_frame", "data.gt_ratio"))[0]
METHODS = {"raw": "raw input", "mid_i": "Mid-I", "gp": "GP", "ours": "Ours", "ours_paper": "Ours (paper)",
           "ours_unscaled": "Ours, not rescaled", "dense_input": "input soundings (r x N)"}
outputs = {k: [] for k in METHODS}
timing = {k: [] for k in METHODS}
gated = []
K_PAST = recon.cfg.past_frames  # the checkpoint's temporal context (0: the paper's X_{i-1} alone)
for i, c in enumerate(cases):  # frame j's own input X_j, moved into frame i's coordinates, nearest first
    moved = [frames[i].placement.to_frame(frames[j].placement.to_ned(cases[j]["x"]))
             for j in range(i - 1, max(i - K_PAST, 0) - 1, -1)]
    c["x_past"] = [q[dsm.in_aperture(q, dsm.sonar_config(CFG.data))] for q in moved]
print(f"past frames joined to Ours' condition: {K_PAST}; returns they add inside each footprint: "
      f"{[sum(len(q) for q in c['x_past']) for c in cases]}")


def run_method(key, i, c, rng):
    """Method ``key`` on frame ``i``: (rN, 3) in the scaled frame (X_i itself for the raw input),
    through the per-frame path every study frame takes (`methods.reconstruct_inputs`)."""
    if key == "dense_input":
        return c["dense_input"]
    if key == "gp" and i >= GP_FRAMES:
        return None
    if key in ("raw", "mid_i", "gp"):
        return methods.reconstruct_inputs(key, c["x"], None, CFG, rng=rng, points=M)
    if key == "ours_paper":  # the paper's model: X_i and X_{i-1}, no past frames in its condition
        return methods.reconstruct_inputs("ours_paper", c["x"], c["x_prev"], CFG, model=recon_paper, points=M,
                                          generator=torch_generator(SEED, f"fig05/ours_paper/{i}"))
    scale = SCALE if key == "ours_unscaled" else 1.0  # unscaled: the real frame at its own size (origin 50 m / s above it)
    out = methods.reconstruct_inputs("ours", context.union(c["x"], c["x_past"]) / scale, c["x_prev"] / scale, CFG,
                                     model=recon, points=M, generator=torch_generator(SEED, f"fig05/{key}/{i}"))
    return scale * out


for i, c in enumerate(cases):
    rng = stream(SEED, f"fig05/methods/{i}")
    gated.append(float(1 - gate.outlier_gate(c["x"], recon.cfg.gate_m).mean()))
    for key in METHODS:
        out, seconds = bench.timed(run_method, key, i, c, rng)
        outputs[key].append(out)
        if out is not None:
            timing[key].append(seconds)
print(f"outlier gate removed {100 * np.mean(gated):.2f} % of the input points; "
      f"seconds per frame: " + ", ".join(f"{METHODS[k]} {np.mean(v):.2f}" for k, v in timing.items()))


def score(key, against):
    """Per-frame metrics of method ``key``: CD in real metres (paper eq. 11), F-score at 0.5 m at the
    training scale (and at 0.5 m real)."""
    rows = []
    for out, c in zip(outputs[key], cases):
        if out is None:
            continue
        model_units = metrics.evaluate(out, c[against])  # scaled frame: 0.5 m at the training scale
        real_units = metrics.evaluate(out / SCALE, c[against] / SCALE)
        rows.append({"cd_m": real_units["cd_m"], "cd_train_scale_m": model_units["cd_m"],
                     "accuracy_m": real_units["accuracy_m"], "completeness_m": real_units["completeness_m"],
                     "fscore": model_units["fscore"], "fscore_real_0p5": real_units["fscore"],
                     "height_bias_m": float(c[against][:, 2].mean() - out[:, 2].mean()) / SCALE})
    return {k: [r[k] for r in rows] for k in rows[0]}


results = {against: {k: score(k, against) for k in METHODS} for against in ("gt", "gt_paper")}
summary = {against: {k: {m: float(np.mean(v)) for m, v in r.items()} | {"cd_std_m": float(np.std(r["cd_m"])),
                                                                          "frames": len(r["cd_m"])}
                     for k, r in res.items()} for against, res in results.items()}
print(f"{'method':26s} {'CD held-out GT (m)':>19s} {'CD at train scale':>18s} {'F (0.5 m, train)':>17s} "
      f"{'CD paper-style GT':>18s} {'height bias (m)':>16s} frames")
for k, name in METHODS.items():
    s, p = summary["gt"][k], summary["gt_paper"][k]
    print(f"{name:26s} {s['cd_m']:19.4f} {s['cd_train_scale_m']:18.4f} {s['fscore']:17.4f} {p['cd_m']:18.4f} "
          f"{s['height_bias_m']:16.3f} {s['frames']:6d}")
# the GP runs on the first GP_FRAMES frames only (quick mode): compare on those too
sub = {k: float(np.mean(results["gt"][k]["cd_m"][:GP_FRAMES])) for k in METHODS}
print("on the GP frames:", {METHODS[k]: round(v, 4) for k, v in sub.items()})

# %% [markdown]
# ## One frame: input, Mid-I, GP, ours, ground truth (pyvista)
# Frame coordinates in real metres (x forward, y starboard, z down; shown as height, z x3),
# one colour scale for all panels. The last panel is a simulated URTerrain-like test frame
# divided by `s`: what the model was trained on, at the real frame's size.

# %%
c = cases[SHOW]
panels = [("raw input X_i", c["x"]), ("Mid-I", outputs["mid_i"][SHOW]),
          ("GP", outputs["gp"][SHOW]),
          ("Ours", outputs["ours"][SHOW]), ("ground truth (held-out pings)", c["gt"]),
          ("simulated training frame / s", sim_ds.points[train_i].astype(np.float64))]
clim = tuple(np.percentile(-c["gt"][:, 2] / SCALE, [1, 99]))
cam = render.Camera(azimuth_deg=-8, elevation_deg=55, zoom=1.3, z_exaggeration=3.0)
views = []
for name, pts in panels:
    pts = pts / SCALE
    scored = not name.startswith(("ground", "simulated"))
    cd = f": CD {metrics.evaluate(pts, c['gt'] / SCALE)['cd_m']:.3f} m" if scored else ""
    views.append(render.render_layers([{"points": pts, "point_size": 5.0 if len(pts) <= N else 3.0}], camera=cam,
                                      window_size=(700, 450),
                                      title=f"{name}, {len(pts)} pts{cd}", scalar_bar=None,
                                      clim=None if name.startswith("simulated") else clim))
image = np.concatenate([np.concatenate(views[:3], axis=1), np.concatenate(views[3:], axis=1)], axis=0)
plt.figure(figsize=(16, 7)); plt.imshow(image); plt.axis("off")
figures.save_image(image, "fig05_realworld", {"frame": SHOW, "window": groups[SHOW].tolist(),
                                              "height_clim_m": clim, "spacing": spacing}, CFG)

# %% [markdown]
# ## Per-frame scores

# %%
fig, axes = plt.subplots(1, 3, figsize=(16, 4.2), layout="constrained")
for k, name in METHODS.items():
    if k == "ours_unscaled":  # off the scale (see the table)
        continue
    r = results["gt"][k]
    x = np.arange(len(r["cd_m"]))
    style = dict(marker="o", ms=3, ls=":" if k == "dense_input" else "-")
    axes[0].plot(x, r["cd_m"], label=name, **style)
    axes[1].plot(x, r["cd_train_scale_m"], label=name, **style)
    axes[2].plot(x, r["fscore"], label=name, **style)
axes[1].axhline(PAPER["cd_ours_m"], color="k", lw=1, ls="--", label="paper, ours (other data: 100 m, 4k -> 20k pts)")
axes[0].set(xlabel="frame", ylabel="CD (m, real)", title="CD vs held-out ground truth")
axes[1].set(xlabel="frame", ylabel="CD x s (m)", title="CD at the training scale")
axes[2].set(xlabel="frame", ylabel="F-score", title="F-score (0.5 m at the training scale)", ylim=(0, 1))
axes[2].legend(*axes[1].get_legend_handles_labels(), fontsize=8, loc="lower left")
figures.save_figure(fig, "fig05_realworld_metrics", {"results": results, "summary": summary, "timing_s": timing}, CFG)

# %% [markdown]
# ## Simulator check: real noise and outlier statistics beside our simulated sonar
# Per |beam angle| bin: the depth residual against a local plane (fitted to the neighbouring
# beams of the ping and its neighbours, the beam itself left out, standardised for the fit's own
# error) as a robust std in % of depth, and the rate of rejected beams. Real: the EM302 GSF
# (accept/reject flags of the processing) and the R2Sonic XTF used above, read once more without
# the reader's gate (its Q0 quality nibble only names the detector and rejects nothing; "gross"
# counts residuals beyond 5 robust std; the reader's median-residual gate, which the rest of this
# notebook uses, is shown beside it as "gated"). Simulated: pings of our sonar
# (the training datasets' configuration) over a flat seabed 50 m below, where the local plane is
# exact and the residual is the noise model alone. The residual of a real survey also holds
# seabed roughness and ping-to-ping motion error, which depend on the fit window: the error bar
# is the EM302 value over windows of 3 x 3 to 5 x 5 beams. Agreement, decided with fixed
# tolerances: depth noise within 0.05 % of depth in every bin, rejected / outlier rates within
# 1 percentage point. The outlier table of `SonarConfig` was taken from this same EM302 file, so
# agreement of the rates checks the simulator's implementation, not an independent validation;
# the depth noise model is a two-parameter form fitted to the 0.15-0.20 % range.

# %%
def swath_stats(sw, pts, depth, half_window=(1, 2)):
    slot = np.isfinite(sw.beam_angle_deg)
    res = realworld.local_plane_residuals(pts, sw.valid, half_window)
    return realworld.beam_angle_statistics(res, depth, sw.beam_angle_deg, slot, slot & ~sw.valid)


em302 = readers.read_gsf(registry.fetch("noaa_em302_gsf"))
em_ned = em302.georeference()
noise = {"em302": swath_stats(em302, em_ned, em_ned[..., 2]),
         "r2sonic": swath_stats(r2_raw, r2_raw.georeference(), r2_raw.points[..., 2]),
         "r2sonic_gated": swath_stats(swath, ned, swath.points[..., 2])}
print(f"R2Sonic reader gate: {100 * (1 - swath.valid_fraction / r2_raw.valid_fraction):.2f} % of the beams rejected; "
      f"gross % per bin without / with it: {np.round(noise['r2sonic']['gross_pct'], 2)} / "
      f"{np.round(noise['r2sonic_gated']['gross_pct'], 2)}")
em_windows = [swath_stats(em302, em_ned, em_ned[..., 2], hw)["residual_std_pct"] for hw in ((1, 1), (2, 2))]

flat = Surface(-250.0, -250.0, 10.0, np.full((51, 51), ALTITUDE_M))
mbes = sonar.MBESSonar(sonar_cfg, *flat.mesh())
grid_shape = (sonar_cfg.n_along, sonar_cfg.n_across)
rng = stream(SEED, "fig05/sim_noise")
acc = {k: [] for k in ("res", "depth", "angle", "slot", "rej")}
for k in range(SIM_PINGS):
    pose = np.eye(4)
    pose[0, 3] = 5.0 * k
    ping = mbes.ping(pose, rng)
    pts = realworld.scatter_beams(ping.points, ping.beam_index, mbes.n_beams).reshape(*grid_shape, 3)
    ret = realworld.scatter_beams(np.ones(len(ping), bool), ping.beam_index, mbes.n_beams, False).reshape(grid_shape)
    out = realworld.scatter_beams(ping.outlier, ping.beam_index, mbes.n_beams, False).reshape(grid_shape)
    acc["res"].append(realworld.local_plane_residuals(pts, ret & ~out))
    acc["depth"].append(pts[..., 2]); acc["angle"].append(mbes.across_deg.reshape(grid_shape))
    acc["slot"].append(ret); acc["rej"].append(out)
noise["simulated"] = realworld.beam_angle_statistics(
    *(np.concatenate(acc[k]) for k in ("res", "depth", "angle", "slot", "rej")))
bins = noise["em302"]["bins"]
mid_deg = np.array([15.0, 35.0, 45.0, 55.0])
noise["sonar_config_outlier_pct"] = (100 * sonar.outlier_probability(sonar_cfg, mid_deg)).tolist()
a = np.deg2rad(mid_deg)  # the model's depth std on a flat seabed (sonar module docstring, TPU form)
noise["sonar_config_depth_pct"] = (100 * np.sqrt((np.cos(a) * sonar_cfg.range_sigma_m / ALTITUDE_M) ** 2
                                                 + sonar_cfg.range_sigma_frac ** 2
                                                 + (np.tan(a) * np.deg2rad(sonar_cfg.angle_sigma_deg)) ** 2)).tolist()
em_res, sim_res = np.array(noise["em302"]["residual_std_pct"]), np.array(noise["simulated"]["residual_std_pct"])
em_rej, sim_rej = np.array(noise["em302"]["rejected_pct"]), np.array(noise["simulated"]["rejected_pct"])
lo_w, hi_w = np.minimum(*em_windows), np.maximum(*em_windows)
# tolerances: depth noise within 0.05 % of depth (the EM302 measure itself moves by up to 0.04 %
# with the fit window), rejected / outlier rates within 1 percentage point
agreement = {
    "depth_noise_diff_pct_of_depth": (sim_res - em_res).tolist(),
    "depth_noise_agrees_0p05": bool(np.all(np.abs(sim_res - em_res) <= 0.05)),
    "rejected_diff_points": (sim_rej - em_rej).tolist(),
    "rejected_agrees_1_point": bool(np.all(np.abs(sim_rej - em_rej) <= 1.0)),
    "r2sonic_over_sim_depth_noise": (np.array(noise["r2sonic"]["residual_std_pct"]) / sim_res).tolist(),
}
print(f"{'bin (deg)':10s} {'EM302 %d':>9s} {'sim %d':>7s} {'model %d':>8s} {'R2Sonic %d':>10s} | "
      f"{'EM302 rej %':>11s} {'sim %':>6s} {'table %':>7s} {'R2S gross %':>11s}")
for j, b in enumerate(bins):
    print(f"{b:10s} {em_res[j]:9.3f} {sim_res[j]:7.3f} {noise['sonar_config_depth_pct'][j]:8.3f} "
          f"{noise['r2sonic']['residual_std_pct'][j]:10.3f} | {em_rej[j]:11.2f} {sim_rej[j]:6.2f} "
          f"{noise['sonar_config_outlier_pct'][j]:7.2f} {noise['r2sonic']['gross_pct'][j]:11.2f}")
print(f"simulator vs EM302: depth noise {'agrees' if agreement['depth_noise_agrees_0p05'] else 'DISAGREES'} "
      f"(max |diff| {np.max(np.abs(sim_res - em_res)):.3f} % of depth), outlier rates "
      f"{'agree' if agreement['rejected_agrees_1_point'] else 'DISAGREE'} "
      f"(max |diff| {np.max(np.abs(sim_rej - em_rej)):.2f} points); the R2Sonic is "
      f"{min(agreement['r2sonic_over_sim_depth_noise']):.2f}-{max(agreement['r2sonic_over_sim_depth_noise']):.2f} "
      f"x as noisy as the simulator and flags no beam")

fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), layout="constrained")
x = np.arange(len(bins))
axes[0].errorbar(x - 0.15, em_res, yerr=[np.clip(em_res - lo_w, 0, None), np.clip(hi_w - em_res, 0, None)], fmt="o",
                 capsize=4, label="EM302 (real, 1.2-2.3 km)")
axes[0].plot(x, sim_res, "s", label="our sonar, simulated pings (flat seabed)")
axes[0].plot(x, noise["sonar_config_depth_pct"], "k_", ms=20, label="SonarConfig model (formula)")
axes[0].plot(x + 0.15, noise["r2sonic"]["residual_std_pct"], "^", label="R2Sonic (real, 10 m)")
axes[0].set(xticks=x, xticklabels=bins, xlabel="|beam angle| (deg)", ylabel="robust std (% of depth)",
            title="depth residual against a local plane", ylim=(0, None))
axes[0].legend(fontsize=8)
w = 0.2
axes[1].bar(x - 1.5 * w, em_rej, w, label="EM302 rejected (flags)")
axes[1].bar(x - 0.5 * w, sim_rej, w, label="simulated outliers (measured)")
axes[1].bar(x + 0.5 * w, noise["sonar_config_outlier_pct"], w, label="SonarConfig outlier table")
axes[1].bar(x + 1.5 * w, noise["r2sonic"]["gross_pct"], w, label="R2Sonic gross residuals (> 5 sd)")
axes[1].set(xticks=x, xticklabels=bins, xlabel="|beam angle| (deg)", ylabel="% of beams",
            title="outliers / rejected beams")
axes[1].legend(fontsize=8)
figures.save_figure(fig, "fig05_realworld_noise", {"noise": noise, "em302_window_range_pct": [lo_w, hi_w],
                                                   "agreement": agreement}, CFG)

# %% [markdown]
# ## The paper's number beside ours, and the claim
# The full run's numbers are in `figures/fig05_realworld_claim.json` and printed below: CD and F of
# the rescaled model against the raw input, Mid-I and the GP (suited to a smooth, gently sloping
# bay floor), the r x N input soundings as the reference no method should need to beat, and the
# model without the rescaling (it has learnt the training geometry). Our CD is in real metres at
# 10 m depth and cannot be set against the paper's 0.8094 m at 100 m altitude with 4,000 -> 20,000
# points; the number at the training scale is printed too. (The quick preset's tiny model need not
# beat the raw input: a quick run may print CLAIM NOT REPRODUCED.)
#
# The claim is an ordering on the same real frames: CD(ours) < CD(raw input) and
# CD(ours) < CD(Mid-I), against the held-out ground truth. If it does not hold, the notebook
# says CLAIM NOT REPRODUCED, records it in `fig05_realworld_claim.json`, and asserts only what
# the numbers need to be meaningful: finite positive scores on every frame, ground truths of
# r x N held-out points that share no ping with the input, a scaled footprint that matches the
# training footprint, and a metric that ranks a perfect densification (the input soundings)
# above the sparse input.

# %%
s = summary["gt"]
table = [[METHODS[k], "0.8094" if k == "ours" else "-", s[k]["cd_m"], s[k]["cd_std_m"], s[k]["cd_train_scale_m"],
          s[k]["fscore"], summary["gt_paper"][k]["cd_m"], s[k]["frames"]] for k in METHODS]
fig = plots.table_figure(table, ["method", "paper CD (m)", "CD (m)", "CD std", "CD x s (m)", "F (0.5 m x s)",
                                 "CD, paper-style GT", "frames"],
                         title=f"Real R2Sonic frames ({CFG.preset} preset, scale s = {SCALE:.2f}, held-out GT)")
figures.save_figure(fig, "fig05_realworld_table", {"table": table}, CFG)
for row in table:
    print(" | ".join(f"{v:.4f}" if isinstance(v, float) else str(v) for v in row))

ours, raw, mid = s["ours"]["cd_m"], s["raw"]["cd_m"], s["mid_i"]["cd_m"]
holds = bool(ours < raw and ours < mid)
claim = {"claim": "CD(ours) < CD(raw input) and CD(ours) < CD(Mid-I) on real frames (held-out GT)",
         "holds": holds, "preset": CFG.preset, "ours_beats_gp": bool(ours < s["gp"]["cd_m"]),
         "ours_beats_ours_paper": bool(ours < s["ours_paper"]["cd_m"]), "cd_m": {METHODS[k]: s[k]["cd_m"] for k in METHODS},
         "cd_paper_style_gt_m": {METHODS[k]: summary["gt_paper"][k]["cd_m"] for k in METHODS},
         "fscore": {METHODS[k]: s[k]["fscore"] for k in METHODS}, "paper": PAPER, "geometry": geometry,
         "protocol": protocol, "simulator_agreement": agreement,
         "asserted": "the claim" if holds else "only the sanity conditions (claim not reproduced)",
         "seconds_per_frame": {METHODS[k]: float(np.mean(v)) for k, v in timing.items()}}
figures.save_numbers("fig05_realworld_claim", claim, CFG)
paper_model = s["ours_paper"]["cd_m"]
print(f"temporal context on real frames: Ours (4 past frames) CD {ours:.4f} m, Ours (paper) {paper_model:.4f} m: "
      f"the past frames {'help' if ours < paper_model else 'do not help'} on these frames (the returns they add "
      f"inside each footprint are printed above)")
if holds:
    print(f"claim holds: CD ours {ours:.4f} m < raw {raw:.4f} m and < Mid-I {mid:.4f} m (paper: ours 0.8094 m)")
else:
    print(f"CLAIM NOT REPRODUCED ({CFG.preset} preset): CD ours {ours:.4f} m, raw input {raw:.4f} m, "
          f"Mid-I {mid:.4f} m, GP {s['gp']['cd_m']:.4f} m (paper: ours 0.8094 m). Asserting only the sanity checks.")
scores = [v for k in METHODS for v in results["gt"][k]["cd_m"] + results["gt"][k]["fscore"]]
assert all(np.isfinite(v) for v in scores) and min(results["gt"]["raw"]["cd_m"]) > 0, "non-finite scores"
assert all(c["gt"].shape == (M, 3) and c["gt_available"] >= M // 2 for c in cases), "ground truths too small"
assert input_in_gt == 0, "input soundings found in the ground-truth pings"
train_footprint = [TRAIN_FRAME.along_m, TRAIN_FRAME.across_m]  # what the frame rule matches (flat seabed)
assert np.allclose(swept.mean(axis=0), train_footprint, rtol=0.1), (swept.mean(axis=0), train_footprint)
assert s["dense_input"]["cd_m"] < s["raw"]["cd_m"], "the metric does not rank a dense input above the sparse one"
if holds:
    assert ours < raw and ours < mid, claim

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("fig05_realworld")
figures.provenance(CFG)["packages"]
