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
# # Fig. 0b: the simulated MBES datasets (URTerrain-like, RMTerrain-like)
#
# **Reproduces:** the simulated datasets of paper Sec. VII-A: an AUV (6-DOF REMUS 100 model)
# flies a survey line 50 m (URTerrain) or 35 m (RMTerrain) above the seabed with a 3-D MBES
# (120 deg x 40 deg at 0.5 deg, 10-100 m, 1 Hz); ground truth per frame from the stitched global
# map; a chronological 70/20/10 split without spatial overlap; plus the navigation survey over a
# held-out 250 m x 250 m tile.
#
# **Claim checked:** the set-up of the paper holds in our data: 420 and 220 frames at 50 m and
# 35 m altitude, and no validation or test footprint overlaps a training footprint (nor a test
# footprint a validation one).
#
# **Deviations from the paper:** the paper's Gazebo terrains are not public; ours are real grids
# rescaled plus seeded ridges, boulders and terraces. The paper says its AUV "traveled 100 m"
# for 420 frames at 1 Hz (0.24 m/s); a REMUS 100 at 1000 rpm cruises at 1.67 m/s, so our lines
# are 700 m and 367 m long. Our raw pings hold about 16,000 returns (0.5 deg beams, 15 %
# dropouts), more than the paper's 5,000-8,000, and are sub-sampled to the preset's N (full:
# 4,000, the paper's real-world density; the paper preset 8,000); ground truth is r x N = 5 N
# points (full: 20,000; paper: 40,000). The whole pings stay available (`studyutils.sim.pings`).
#
# **Outputs:** `fig00_dataset.png` (terrains, tracks, split footprints), `fig00_dataset_frames.png`
# (pyvista: input frames over their ground truth), `fig00_dataset_auv.png` (altitude and pitch),
# `fig00_dataset_table.png` / `.json` (frame statistics beside the paper's).
#
# **Runtime:** quick about 30 s, full about 60 s when the datasets are built (about 25 s to build
# both, 40 s for the navigation survey, cached afterwards; 2 cores).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
FOOTPRINT_EVERY: int = 10  # draw the footprint of one frame in FOOTPRINT_EVERY on the split map
ALTITUDE_TOL_M: float = 1.0  # the check: mean altitude within this of the preset's 50 m / 35 m

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("fig00_dataset");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils.sim import dataset as dsm
from studyutils.sim import dataset_stats
from studyutils.study import config, figures, plots, render

CFG = config.preset_for(QUICK, SEED)
FAMILIES = {"ur": "URTerrain-like", "rm": "RMTerrain-like"}
PAPER = {
    "ur": {"frames": 420, "altitude_m": 50.0, "track_length_m": 100.0},
    "rm": {"frames": 220, "altitude_m": 35.0, "track_length_m": None},
    "points_per_frame": "5,000-8,000", "gt_points_per_frame": 40000, "stitch_error_m": 0.02,
}
print(CFG.preset, CFG.data)

# %% [markdown]
# ## Build (or load from the cache) both survey datasets and the navigation survey
# The cache key covers the data config, the seed, the terrain and sonar configs and the code's
# dataset version; a change of any of them rebuilds.

# %%
data = {fam: dsm.build_dataset(CFG, fam) for fam in FAMILIES}
surfaces = {fam: dsm.survey_surface(CFG, fam) for fam in FAMILIES}
nav = dsm.build_nav_survey(CFG, "ur")
stats = {fam: dataset_stats.frame_statistics(data[fam], surfaces[fam]) for fam in FAMILIES}
stats["nav_ur"] = dataset_stats.frame_statistics(nav.frames, nav.surface)
for fam, ds in data.items():
    print(f"{fam}: {len(ds)} frames, built in {ds.meta['build_s']:.1f} s; gaps dropped "
          f"{ds.meta['train_dropped']} train and {ds.meta['val_dropped']} val frames")

# %% [markdown]
# ## The terrains, the tracks and the split footprints
# Each dot cloud is the footprint of one frame in `FOOTPRINT_EVERY` (ten by default; its
# noise-free ground truth), coloured by split; grey frames are the ones the guard gaps drop.
# Right: the navigation tile (black square) with its lawn-mower track.

# %%
SPLIT_COLOURS = {0: "tab:blue", 1: "tab:orange", 2: "tab:red", -1: "0.6"}
fig, axes = plt.subplots(1, 3, figsize=(15, 9), layout="constrained")
for ax, (fam, name) in zip(axes, FAMILIES.items()):
    s, ds = surfaces[fam], data[fam]
    ax.imshow(-s.depth, origin="lower", cmap="viridis", extent=(s.y[0], s.y[-1], s.x[0], s.x[-1]))
    for i in range(0, len(ds), FOOTPRINT_EVERY):
        w = ds.to_world(i, "gt_clean")[::20]
        ax.scatter(w[:, 1], w[:, 0], s=1, color=SPLIT_COLOURS[int(ds.split[i])], alpha=0.5)
    track = ds.true_poses[:, :3, 3]
    ax.plot(track[:, 1], track[:, 0], "k-", lw=1.5)
    ax.set(title=f"{name}: {len(ds)} frames", xlabel="east (m)", ylabel="north (m)", aspect="equal")
handles = [plt.Line2D([], [], marker="o", ls="", color=c, label=l)
           for l, c in zip(("train", "val", "test", "dropped (guard gap)"), SPLIT_COLOURS.values())]
axes[0].legend(handles=handles, loc="lower left", fontsize=8)
s = nav.surface
ax = axes[2]
ax.imshow(-s.depth, origin="lower", cmap="viridis", extent=(s.y[0], s.y[-1], s.x[0], s.x[-1]))
track = nav.frames.true_poses[:, :3, 3]
ax.plot(track[:, 1], track[:, 0], "w-", lw=1.5)
x0, x1, y0, y1 = nav.tile
ax.plot([y0, y1, y1, y0, y0], [x0, x0, x1, x1, x0], "k-", lw=2)
ax.set(title=f"navigation survey (URTerrain-like seabed): {len(nav.frames)} frames", xlabel="east (m)",
       ylabel="north (m)", aspect="equal")
figures.save_figure(fig, "fig00_dataset", {"stats": stats}, CFG)

# %% [markdown]
# ## Frames over their ground truth (pyvista)
# A test frame of each dataset: the ground truth cropped from the stitched map (coloured by
# height) and the sparse input frame X_i (red) in the sensor frame (z down, shown as height).

# %%
views = []
for fam, name in FAMILIES.items():
    ds = data[fam]
    i = int(ds.indices("test")[len(ds.indices("test")) // 2])
    views.append(render.render_layers(
        [{"points": ds.gt[i], "point_size": 2.0}, {"points": ds.points[i], "color": "red", "point_size": 5.0}],
        camera=render.Camera(azimuth_deg=-35, elevation_deg=40, z_exaggeration=2.0),
        title=f"{name}, test frame {i}: {ds.points.shape[1]} input points (red), {ds.gt.shape[1]} GT",
        scalar_bar="height in sensor frame (m)"))
image = np.concatenate(views, axis=1)
plt.figure(figsize=(16, 5)); plt.imshow(image); plt.axis("off")
figures.save_image(image, "fig00_dataset_frames", {"image_std": float(image.std())}, CFG)

# %% [markdown]
# Optional: `STUDYUTILS_INTERACTIVE=1 jupyter lab` makes the last frame above interactive (pyvista, trame); the study
# site (`make site`) shows it as an interactive vtk.js scene.

# %%
render.show_layers([{"points": ds.gt[i], "point_size": 2.0}, {"points": ds.points[i], "color": "red", "point_size": 5.0}],
                   camera=render.Camera(azimuth_deg=-35, elevation_deg=40, z_exaggeration=2.0),
                   title=f"{name}, test frame {i}", scalar_bar="height in sensor frame (m)", static=False,
                   scene="fig00_dataset")

# %% [markdown]
# ## The AUV holds its altitude
# Altitude above the true seabed under the vehicle and pitch angle along both survey lines.

# %%
fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True, layout="constrained")
auv_stats = {}
for fam, name in FAMILIES.items():
    ds = data[fam]
    alt = np.asarray(ds.meta["auv_altitude_m"])
    pitch = np.degrees(np.arcsin(-ds.true_poses[:, 2, 0]))
    axes[0].plot(ds.t, alt, label=name)
    axes[1].plot(ds.t, pitch, label=name)
    auv_stats[fam] = {"altitude_mean_m": float(alt.mean()), "altitude_std_m": float(alt.std()),
                      "pitch_abs_max_deg": float(np.abs(pitch).max())}
axes[0].set_ylabel("altitude (m)"); axes[1].set_ylabel("pitch (deg)"); axes[1].set_xlabel("time (s)")
axes[0].legend()
figures.save_figure(fig, "fig00_dataset_auv", auv_stats, CFG)
auv_stats

# %% [markdown]
# ## Frame statistics beside the paper's

# %%
rows = []
keys = [("frames", "frames"), ("returns_per_ping_mean", "returns per ping"), ("points_per_frame", "points per frame N"),
        ("gt_points_per_frame", "GT points per frame"), ("footprint_along_m", "footprint along-track (m)"),
        ("footprint_across_m", "footprint across-track (m)"), ("footprint_m2_mean", "footprint area (m^2)"),
        ("consecutive_overlap_mean", "overlap of consecutive frames"), ("track_length_m", "track length (m)"),
        ("speed_mps_mean", "speed (m/s)"), ("train_frames", "train frames"), ("val_frames", "val frames"),
        ("test_frames", "test frames"), ("dropped_frames", "dropped by guard gaps"),
        ("stitch_error_m", "stitched GT error to true seabed (m)"), ("input_error_m", "input error to true seabed (m)")]
paper_col = {
    "frames": ("420", "220"), "returns_per_ping_mean": ("5,000-8,000", "5,000-8,000"),
    "points_per_frame": ("5,000-8,000", "5,000-8,000"), "gt_points_per_frame": ("40,000", "40,000"),
    "track_length_m": ("100", "-"), "train_frames": ("70 % (294)", "70 % (154)"),
    "val_frames": ("20 % (84)", "20 % (44)"), "test_frames": ("10 % (42)", "10 % (22)"),
    "stitch_error_m": ("0.02 (CD)", "0.02 (CD)"),
}
for key, label in keys:
    p = paper_col.get(key, ("-", "-"))
    rows.append([label, p[0], stats["ur"][key], p[1], stats["rm"][key]])
fig = plots.table_figure(rows, ["quantity", "paper URTerrain", "ours UR-like", "paper RMTerrain", "ours RM-like"],
                         title=f"Simulated datasets ({CFG.preset} preset)", col_width=2.4)
figures.save_figure(fig, "fig00_dataset_table", {"rows": rows, "stats": stats, "paper": PAPER}, CFG)
for r in rows:
    print(f"{r[0]:40s} {r[1]:>12s} {r[2]:>12.4g} {r[3]:>12s} {r[4]:>12.4g}")

# %% [markdown]
# ## Check: the paper's set-up holds
# Frame counts are the preset's (the paper's 420 and 220 in full mode), the mean altitude is
# within `ALTITUDE_TOL_M` (1 m by default) of 50 m and 35 m, and the split footprints are
# pairwise disjoint (an independent 1 m raster of the noise-free footprints, not the code's own
# 2 m cells). Where we differ from the paper (returns per ping, track length, GT size, stitching
# error) the table above says so.

# %%
checks = {}
for fam, want_alt in (("ur", CFG.data.ur_altitude_m), ("rm", CFG.data.rm_altitude_m)):
    ds = data[fam]
    want_frames = CFG.data.ur_frames if fam == "ur" else CFG.data.rm_frames
    cells = [{(int(a), int(b)) for a, b in np.floor(ds.to_world(i, "gt_clean")[:, :2])} for i in range(len(ds))]
    split_cells = {k: set().union(*(cells[i] for i in ds.indices(k))) for k in dsm.SPLITS}
    checks[fam] = {
        "frames": len(ds) == want_frames,
        "altitude": abs(auv_stats[fam]["altitude_mean_m"] - want_alt) < ALTITUDE_TOL_M,
        "train/val disjoint": not split_cells["train"] & split_cells["val"],
        "train/test disjoint": not split_cells["train"] & split_cells["test"],
        "val/test disjoint": not split_cells["val"] & split_cells["test"],
    }
print(checks)
if not QUICK:
    assert (CFG.data.ur_frames, CFG.data.rm_frames) == (PAPER["ur"]["frames"], PAPER["rm"]["frames"])
assert all(all(c.values()) for c in checks.values()), checks

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("fig00_dataset")
figures.provenance(CFG)["packages"]
