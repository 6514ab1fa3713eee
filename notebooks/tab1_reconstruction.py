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
# # Table I: reconstruction accuracy on the two simulated test sets
#
# **Reproduces:** paper Table I (Sec. VII-B): mean Chamfer distance (eq. 11, the sum of both mean
# nearest-neighbour distances, metres) and F-score (beta = 0.5 at 0.5 m) of every method on the
# test split of URTerrain-like and RMTerrain-like, against the stitched ground truth, as the
# paper does. Every method gets the same outlier-gated input; Mid-I on the raw input and the raw
# input itself are reported too.
#
# **Claim checked:** ours beats LiDiff on both datasets (CD lower, FS higher), and the local
# diffusion methods beat the normalising ones (PUDM, Grad-PU, PoinTr).
#
# **Deviations from the paper:** CPU sizes (N = 1,000 points in, 10,000 out; 15-30 min of training
# per model on 2 cores; 10 solver steps; guidance w = 6 as the paper). Grad-PU and PoinTr are
# compact pure-PyTorch versions (`studyutils/recon/gradpu.py`, `pointr.py`: PoinTr at width 192
# with 4 + 4 transformer blocks instead of 384 with 6 + 8); PUDM is a variant of our network with a
# global (unit-sphere) diffusion, not the authors' PointNet++ (`studyutils/recon/model.py`). Which
# checkpoint produced each number, and its training steps, is listed below the table. A method
# without a checkpoint in `data/checkpoints/` is listed as "not run". Beyond the paper: "x_T (start)"
# is the local diffusion's own starting point (the gated input tiled r times plus N(0, 1 m^2)
# noise, eq. 2 at t = T), the yardstick of how much the reverse process adds.
#
# **Outputs:** `tab1_reconstruction.png` (the table), `tab1_reconstruction.json` (per-frame numbers).
#
# **Runtime:** quick about 1 min; full about 15 min the first time (GP ~4 s, Grad-PU ~2 s, each
# diffusion model ~1.5-3 s per frame, 64 test frames), seconds afterwards (cached reconstructions).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils.recon import methods, metrics, train
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, plots

CFG = config.preset_for(QUICK, SEED)
FAMILIES = {"ur": "URTerrain", "rm": "RMTerrain"}
ORDER = ["raw", "mid_i_raw", "mid_i", "gp", "x_t", "gradpu", "pointr", "pudm", "lidiff", "ours"]
LABELS = methods.LABELS
PAPER = {  # Table I: (CD m, FS-0.5) per dataset; Mid-I's FS is blank in the paper
    "mid_i": {"ur": (0.8232, None), "rm": (1.1033, None)},
    "gp": {"ur": (7.2018, 0.6576), "rm": (4.8034, 0.5283)},
    "gradpu": {"ur": (21.5288, 0.3231), "rm": (34.3028, 0.2614)},
    "pointr": {"ur": (15.2360, 0.5229), "rm": (30.8864, 0.3025)},
    "pudm": {"ur": (1.0091, 0.8629), "rm": (1.3196, 0.8887)},
    "lidiff": {"ur": (0.8451, 0.8709), "rm": (1.3751, 0.8493)},
    "ours": {"ur": (0.7180, 0.9002), "rm": (1.2808, 0.8970)},
}

# %% [markdown]
# ## Evaluate every available method on every test frame
# Per-frame reconstructions are cached (keyed by the checkpoint's sha256, the frames, the seed),
# so a rerun only recomputes what changed.

# %%
results = {}
for fam in FAMILIES:
    ds = dsm.build_dataset(CFG, fam, progress=False)
    idx = ds.indices("test")
    results[fam] = {}
    for m in ORDER:
        if m not in methods.METHODS or not methods.available(m, CFG, train_family=fam):
            print(f"{fam}: {LABELS[m]} not run (no implementation or no checkpoint {fam}_{m}_{CFG.preset}.pt)")
            continue
        results[fam][m] = methods.evaluate(m, ds, idx, CFG, train_family=fam, seed=SEED, progress=True)
        r = results[fam][m]
        print(f"{fam}: {LABELS[m]:18s} CD {r['cd_mean']:.4f} +- {r['cd_std']:.4f} m   FS {r['fscore_mean']:.4f}"
              f"   ({len(idx)} frames)")

# %% [markdown]
# ## Table I, ours beside the paper's

# %%
rows = []
for m in ORDER:
    row = [LABELS[m]]
    for fam in FAMILIES:
        p = PAPER.get(m, {}).get(fam, (None, None))
        r = results[fam].get(m)
        row += [("-" if p[0] is None else f"{p[0]:.4f}"), ("not run" if r is None else f"{r['cd_mean']:.4f}"),
                ("-" if p[1] is None else f"{p[1]:.4f}"), ("not run" if r is None else f"{r['fscore_mean']:.4f}")]
    rows.append(row)
header = ["method"] + [f"{FAMILIES[f]} {k}" for f in FAMILIES for k in ("CD paper", "CD ours", "FS paper", "FS ours")]
fig = plots.table_figure(rows, header, title=f"Table I ({CFG.preset} preset; CD = paper eq. 11, metres)", col_width=1.3)
summary = {fam: {m: {k: results[fam][m][k] for k in ("cd_mean", "cd_std", "fscore_mean", "fscore_std")}
                 for m in results[fam]} for fam in FAMILIES}
ckpts = {f"{fam}/{m}": train.checkpoint_meta(methods.checkpoint_path(m, CFG, fam))
         for fam in FAMILIES for m in results[fam] if m in methods.LEARNED}
ckpts = {k: {f: v[f] for f in ("file", "steps", "train_min")} for k, v in ckpts.items()}
figures.save_figure(fig, "tab1_reconstruction", {"summary": summary, "per_frame": results, "paper": PAPER,
                                                  "checkpoints": ckpts,
                                                  "cd_convention": "sum of both means (paper eq. 11)"}, CFG)
for r in rows:
    print(" | ".join(f"{c:>9s}" for c in r))
for k, v in ckpts.items():
    print(f"{k:10s} {v['file']:22s} {v['steps']:5d} steps {v['train_min']:5.1f} min")

# %% [markdown]
# ## CD per frame along the test line
# Where along the line each method does well or badly (the test frames are consecutive).

# %%
fig, axes = plt.subplots(1, 2, figsize=(14, 3.8), layout="constrained")
for ax, fam in zip(axes, FAMILIES):
    for m, r in results[fam].items():
        ax.plot(r["frames"], r["cd_m"], ".-", label=LABELS[m])
    ax.set(title=FAMILIES[fam] + "-like", xlabel="frame", ylabel="CD (m)")
axes[0].legend(fontsize=8)
figures.save_figure(fig, "tab1_reconstruction_frames", {"summary": summary}, CFG)

# %% [markdown]
# ## Grad-PU's descent step, on the validation split
# Table I runs Grad-PU as specified: 10 steps of x <- x - eta grad d(x) with eta = 0.05 (in patch
# units) after the midpoint interpolation. Here the same URTerrain-like checkpoint runs on every
# third validation frame with other steps; eta = 0 is the interpolation alone.

# %%
from studyutils.recon import gate, gradpu, upsamplers

ds_ur = dsm.build_dataset(CFG, "ur", progress=False)
val_idx = ds_ur.indices("val")[::3]
gp_net, _, _ = upsamplers.load(methods.checkpoint_path("gradpu", CFG, "ur"), expect=CFG)
eta_sweep = {}
for eta in (0.0, 0.01, 0.05):
    cds = []
    for i in val_idx:
        frame = ds_ur.points[i].astype(np.float64)
        out = gradpu.reconstruct(gp_net, frame[gate.outlier_gate(frame, CFG.model.gate_m)],
                                 CFG.data.points_per_frame * CFG.data.gt_ratio, eta=eta)
        cds.append(metrics.evaluate(out, ds_ur.gt[i])["cd_m"])
    eta_sweep[eta] = float(np.mean(cds))
    print(f"eta = {eta:4.2f}: CD {eta_sweep[eta]:.4f} m on {len(val_idx)} validation frames")
figures.save_numbers("tab1_reconstruction_gradpu_step", {"eta_cd_m": eta_sweep, "frames": [int(i) for i in val_idx]}, CFG)

# %% [markdown]
# ## Why the diffusion models fall short here: what one network call can undo
# For the first URTerrain-like test frame, the ground truth is noised to step t with each model's
# own forward process and denoised by one network call. The plot divides the error of that
# one-step estimate of the clean points by the error of doing nothing (x0 = x_t): below 1 the
# network removes noise at step t; at sqrt(2) its output is as good as unit noise independent of
# the true one (what the loss's std regulariser makes of an output that has learnt nothing). LiDiff's network gives every point of a voxel the same
# noise (reference/anchors-model.md sec. 2.1); at this CPU scale the finest voxel (0.5 m) is
# as large as most of the local process's noise (sigma <= 1 m), and PUDM's unit-sphere voxel is
# 1-2 m at frame scale.

# %%
from studyutils.recon import diagnostics

i0 = int(ds_ur.indices("test")[0])
TS = [5, 20, 50, 100, 200, 400, 700, 900]
denoise = {}
fig, ax = plt.subplots(figsize=(7, 3.8), layout="constrained")
for m in [m for m in ("lidiff", "ours", "pudm") if m in results["ur"]]:
    recon, _, _ = train.load_checkpoint(methods.checkpoint_path(m, CFG, "ur"))
    rng = np.random.default_rng(SEED)
    cond = recon.prepare(ds_ur.points[i0].astype(float), rng)
    prev = recon.prepare(ds_ur.previous_in_frame(i0).astype(float), rng)
    denoise[m] = diagnostics.denoising_error(recon, cond, prev, ds_ur.gt[i0].astype(float), TS, seed=SEED)
    ax.semilogx(TS, [r["ratio"] for r in denoise[m]], "o-", label=LABELS[m])
    print(LABELS[m], " ".join(f"t={r['t']}: {r['ratio']:.2f}" for r in denoise[m]))
ax.axhline(1.0, color="k", lw=0.8)
ax.axhline(np.sqrt(2), color="0.5", lw=0.8, ls="--")
ax.set(xlabel="diffusion step t", ylabel="one-step x0 error / error of x0 = x_t",
       title=f"URTerrain-like frame {i0}: below 1 the network removes noise")
ax.legend()
figures.save_figure(fig, "tab1_reconstruction_denoising", {"frame": i0, "denoising": denoise}, CFG)

# %% [markdown]
# ## Check: the paper's claims
# Only claims whose methods ran are checked; the verdict of each is printed and stored in
# `tab1_reconstruction_claims.json` (and a failed claim is flagged CLAIM NOT REPRODUCED, never
# hidden). The asserts check what the comparison needs to mean anything: every available method
# evaluated on every test frame with finite scores, the baselines present on both datasets. In
# quick mode the checkpoints are 40-step toys, so only the asserts matter there.

# %%
verdicts = {}
for fam in FAMILIES:
    res = results[fam]
    if "ours" in res and "lidiff" in res:
        verdicts[f"{fam}: ours beats LiDiff (CD and FS)"] = bool(
            res["ours"]["cd_mean"] < res["lidiff"]["cd_mean"] and res["ours"]["fscore_mean"] > res["lidiff"]["fscore_mean"])
    if "ours" in res and "mid_i" in res:
        verdicts[f"{fam}: ours beats gated Mid-I (CD and FS)"] = bool(
            res["ours"]["cd_mean"] < res["mid_i"]["cd_mean"] and res["ours"]["fscore_mean"] > res["mid_i"]["fscore_mean"])
    if "ours" in res and "x_t" in res:  # not a paper claim: a sanity check of the reverse process
        verdicts[f"{fam}: (sanity, not in the paper) ours beats its start x_T in CD"] = bool(
            res["ours"]["cd_mean"] < res["x_t"]["cd_mean"])
    normalising = [m for m in ("pudm", "gradpu", "pointr") if m in res]
    local = [m for m in ("lidiff", "ours") if m in res]
    if normalising and local:
        verdicts[f"{fam}: local diffusion beats normalising"] = bool(
            max(res[m]["cd_mean"] for m in local) < min(res[m]["cd_mean"] for m in normalising))
    else:
        verdicts[f"{fam}: local diffusion beats normalising"] = "not checked (normalising methods not run)"
for k, v in verdicts.items():
    print(f"{k:55s} {v}{'' if v is not False else '   <- CLAIM NOT REPRODUCED'}")
figures.save_numbers("tab1_reconstruction_claims", {"verdicts": verdicts, "summary": summary}, CFG)
for fam in FAMILIES:
    ds_frames = len(dsm.build_dataset(CFG, fam, progress=False).indices("test"))
    for m, r in results[fam].items():
        assert len(r["cd_m"]) == ds_frames and np.isfinite(r["cd_m"]).all() and 0 <= r["fscore_mean"] <= 1
assert {"raw", "mid_i", "gp"} <= set(results["ur"]) and {"raw", "mid_i", "gp"} <= set(results["rm"])

# %%
figures.provenance(CFG)["packages"]
