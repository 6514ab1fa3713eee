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
# # Fig. 4: reconstructions of four test frames by every method
#
# **Reproduces:** paper Fig. 4 (Sec. VII-B(2)): four raw input frames (two from each simulated
# dataset), each method's reconstruction and the stitched ground truth, coloured by height; and
# the paper's reading of it, that Mid-I fills non-continuous terrain, putting seabed where there is
# an obstacle (a cliff, a boulder), which then misleads the terrain map.
#
# **Claim checked:** near obstacles Mid-I leaves the seabed more often than ours: the share of
# reconstructed points in relief areas (the ground truth within 2 m spans more than 1 m of depth)
# that lie farther than 0.5 m from the ground truth is higher for Mid-I than for ours.
#
# **Deviations from the paper:** the paper picks its frames by hand; here they are the two test
# frames of each dataset with the most relief (5-95 % depth range of the ground truth, at least
# 10 frames apart; `FRAMES_PER_DATASET` and `MIN_APART_FRAMES` in the parameters). Colours:
# height normalised per row on the ground truth's range (the paper: per cloud), so that one
# row's clouds can be compared. One camera per frame (fixed on the ground truth's bounds),
# vertical exaggeration x2. Methods without a checkpoint are left blank and listed.
#
# **Outputs:** `fig04_qualitative.png` (4 frames x every method), `fig04_qualitative_obstacles.png`
# (top-down: points off the seabed in relief areas, Mid-I against ours and GP), their JSON and
# `fig04_qualitative_claims.json`.
#
# **Runtime:** quick about 1 min; full about 3 min (16 reconstructions of the learned methods,
# 36 off-screen renders).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
FRAMES_PER_DATASET: int = 2  # test frames per dataset, those with the most relief
MIN_APART_FRAMES: int = 10  # the chosen frames lie at least this many frames apart (closer on a short quick split)

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("fig04_qualitative");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils.recon import methods, metrics
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, render

CFG = config.preset_for(QUICK, SEED)
FAMILIES = {"ur": "URTerrain-like", "rm": "RMTerrain-like"}
ORDER = ["raw", "mid_i", "gp", "gradpu", "pointr", "pudm", "lidiff", "ours"]
CAMERA = render.Camera(azimuth_deg=-15.0, elevation_deg=35.0, zoom=1.9, z_exaggeration=2.0)
SIZE = (480, 270)


def relief(gt):
    """The 5-95 % depth range of a frame's ground truth (m)."""
    return float(np.subtract(*np.percentile(gt[:, 2], [95, 5])))


def pick_frames(ds, n=FRAMES_PER_DATASET, apart=MIN_APART_FRAMES):
    """The n test frames with the most relief, at least ``apart`` frames from each other."""
    idx = ds.indices("test")
    apart = max(1, min(apart, len(idx) // (2 * n)))  # a short (quick) test split: closer frames
    chosen = []
    for i in sorted(idx, key=lambda i: -relief(ds.gt[i])):
        if all(abs(int(i) - j) >= apart for j in chosen):
            chosen.append(int(i))
        if len(chosen) == n:
            break
    return chosen


data = {fam: dsm.build_dataset(CFG, fam, progress=False) for fam in FAMILIES}
frames = [(fam, i) for fam in FAMILIES for i in pick_frames(data[fam])]
for fam, i in frames:
    print(f"{FAMILIES[fam]} frame {i}: relief {relief(data[fam].gt[i]):.1f} m")

# %% [markdown]
# ## Every method on the four frames
# Learned methods run with their own dataset's checkpoint (`<family>_<method>_<preset>.pt`).

# %%
recons = {}
for fam in FAMILIES:
    chosen = [i for f, i in frames if f == fam]
    for m in ORDER:
        if not methods.available(m, CFG, train_family=fam):
            print(f"{fam}: {methods.LABELS[m]} has no checkpoint: left blank")
            continue
        for i, pts in zip(chosen, methods.reconstruct_frames(m, data[fam], chosen, CFG, train_family=fam, seed=SEED)):
            recons[(fam, i, m)] = pts
scores = {f"{fam}/{i}/{m}": metrics.evaluate(p, data[fam].gt[i]) for (fam, i, m), p in recons.items()}

# %%
columns = ORDER + ["gt"]
fig, axes = plt.subplots(len(frames), len(columns), figsize=(2.2 * len(columns), 1.75 * len(frames)),
                         layout="constrained", squeeze=False)
for row, (fam, i) in zip(axes, frames):
    gt = data[fam].gt[i]
    clim = (float(np.percentile(-gt[:, 2], 1)), float(np.percentile(-gt[:, 2], 99)))
    for ax, m in zip(row, columns):
        ax.set_axis_off()
        pts = gt if m == "gt" else recons.get((fam, i, m))
        if pts is None:
            ax.set_title(f"{methods.LABELS.get(m, m)}\n(no checkpoint)", fontsize=8)
            continue
        img = render.render_layers([{"points": pts, "point_size": 2.0}], camera=CAMERA, window_size=SIZE,
                                   scalar_bar=None, clim=clim, extent=gt)
        ax.imshow(img)
        label = "GT" if m == "gt" else methods.LABELS[m]
        cd = "" if m == "gt" else f"\nCD {scores[f'{fam}/{i}/{m}']['cd_m']:.2f} m"
        ax.set_title(label + cd, fontsize=8)
    row[0].text(-0.05, 0.5, f"{FAMILIES[fam]}\nframe {i}", transform=row[0].transAxes, ha="right", va="center",
                fontsize=8)
figures.save_figure(fig, "fig04_qualitative", {"frames": frames, "scores": scores}, CFG, dpi=150)

# %% [markdown]
# Optional: `STUDYUTILS_INTERACTIVE=1 jupyter lab` makes Ours on the last frame above interactive (pyvista, trame); the study
# site (`make site`) shows it as an interactive vtk.js scene.

# %%
key = (fam, i, "ours")  # the last row above; its ground truth if Ours has no checkpoint
render.show_layers([{"points": recons.get(key, gt), "point_size": 2.0}], camera=CAMERA, clim=clim, extent=gt,
                   title=f"{'Ours' if key in recons else 'GT'}, {FAMILIES[fam]} frame {i}", static=False,
                   scene="fig04_qualitative")

# %% [markdown]
# ## Where the reconstructions leave the seabed near obstacles
# Top-down view of each frame: ground truth in grey, each method's points that lie farther than
# 0.5 m from it in relief areas in red (Mid-I's straight segments can bridge cliffs and boulders).

# %%
SHOW = [m for m in ("mid_i", "gp", "ours") if all((fam, i, m) in recons for fam, i in frames)]
obstacles = {}
fig, axes = plt.subplots(len(frames), len(SHOW), figsize=(4.6 * len(SHOW), 1.35 * len(frames)),
                         layout="constrained", squeeze=False)
for row, (fam, i) in zip(axes, frames):
    gt = data[fam].gt[i]
    for m in ORDER:
        if (fam, i, m) in recons:
            o = metrics.obstacle_errors(recons[(fam, i, m)], gt)
            obstacles[f"{fam}/{i}/{m}"] = {k: o[k] for k in ("share_off", "share_off_in_relief", "share_in_relief")}
    for ax, m in zip(row, SHOW):
        pts = recons[(fam, i, m)]
        o = metrics.obstacle_errors(pts, gt)
        bad = o["off"] & o["relief"]
        ax.scatter(gt[:, 1], gt[:, 0], s=0.3, c="0.8")
        ax.scatter(pts[bad, 1], pts[bad, 0], s=1.5, c="tab:red")
        ax.set(aspect="equal", xticks=[], yticks=[],
               title=f"{FAMILIES[fam]} {i}: {methods.LABELS[m]}, {100 * o['share_off_in_relief']:.1f} % off in relief")
        ax.title.set_fontsize(8)
figures.save_figure(fig, "fig04_qualitative_obstacles", {"frames": frames, "obstacles": obstacles}, CFG)
for k, v in obstacles.items():
    print(f"{k:18s} off seabed {100 * v['share_off']:5.1f} %   in relief {100 * v['share_in_relief']:5.1f} % of points, "
          f"of which off {100 * v['share_off_in_relief']:5.1f} %")

# %% [markdown]
# ## Check: the paper's claim
# The verdict is printed and stored (CLAIM NOT REPRODUCED where it fails); in quick mode the
# checkpoints are 40-step toys and only the asserts matter. The asserts check that every
# reconstruction has r x N finite points and that each chosen frame has relief to look at.

# %%
def mean_share(m):
    return float(np.nanmean([obstacles[f"{fam}/{i}/{m}"]["share_off_in_relief"] for fam, i in frames]))


shares = {m: mean_share(m) for m in ORDER if all(f"{fam}/{i}/{m}" in obstacles for fam, i in frames)}
verdicts = {}
if "mid_i" in shares and "ours" in shares:
    verdicts["Mid-I leaves the seabed near obstacles more than ours"] = bool(shares["mid_i"] > shares["ours"])
for k, v in verdicts.items():
    print(f"{k:55s} {v}{'' if v else '   <- CLAIM NOT REPRODUCED'}")
print({methods.LABELS[m]: round(100 * s, 1) for m, s in shares.items()})
figures.save_numbers("fig04_qualitative_claims", {"verdicts": verdicts, "share_off_in_relief": shares,
                                                  "frames": frames}, CFG)
n_out = CFG.data.points_out
assert all(p.shape == (n_out, 3) and np.isfinite(p).all() for (_, _, m), p in recons.items() if m != "raw")
assert len(frames) == len(FAMILIES) * FRAMES_PER_DATASET and all(relief(data[fam].gt[i]) > 0 for fam, i in frames)
assert {"mid_i", "ours"} <= set(shares)

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("fig04_qualitative")
figures.provenance(CFG)["packages"]
