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
# # Table II: ablation of the spatial and the temporal attention
#
# **Reproduces:** paper Table II (Sec. VII-B(4)): CD mean, CD std (metres, paper eq. 11) and
# FS-0.5 on the URTerrain-like test set for LiDiff (closest-point linear fusion only), Ours-S
# (+ spatial attention, eq. 5), Ours-T (+ temporal attention, eq. 4) and Ours (paper) (both).
# Beside them, beyond the paper, the study's Ours: the same network with its 4 past frames
# joined to the condition (docs/temporal_context.md), and the switched-off test for it.
#
# **Claim checked:** each attention helps (Ours-S and Ours-T beat LiDiff) and both together help
# most (Ours (paper) beats Ours-S and Ours-T), in CD mean and FS-0.5.
#
# **Deviations from the paper:** CPU sizes (N = 4,000 in, 20,000 out; widths 16-128). Ours and
# LiDiff are trained for the same wall time on one core each; Ours-S and Ours-T for the same
# number of steps as Ours (every model's steps are listed below; `scripts/train_checkpoints.sh`
# holds the runs). The study's Ours is fine-tuned from Ours (paper) with its past frames in the
# condition; its steps read "start + own", and its own run keeps the step that scored best on
# validation, which may be step 0: the paper model's weights, used with 4 past frames. A model
# without a checkpoint at this preset reads "not run" and the claims that need it "not checked". Spatial attention is added to LiDiff's fusion rather than replacing it
# (`studyutils/recon/model.py`). A paired comparison per frame is shown because the models see the
# same test frames.
#
# **Outputs:** `tab2_ablation.png` (the table), `tab2_ablation_frames.png` (paired per-frame
# differences against LiDiff), `tab2_ablation_switched_off.png` (each trained model with its
# attention switched off at test time), `tab2_ablation_two_runs.png` (a second training run of
# every variant), `tab2_ablation_sparse.png` (the temporal mechanisms at 1,000 returns per frame,
# the paper's attention beside past frames in the condition), `tab2_ablation.json`,
# `tab2_ablation_claims.json`.
#
# **Runtime:** quick about 30 s; full about 10 min the first time (4 models x 42 test frames and 5
# switched-off runs x 21, about 3 s per frame), seconds afterwards (cached reconstructions, the
# Ours and LiDiff ones shared with `tab1_reconstruction`).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
BOOTSTRAP_RESAMPLES: int = 2000  # resamples of every paired bootstrap interval
SWITCHED_OFF_EVERY: int = 2  # the switched-off runs use every SWITCHED_OFF_EVERY-th test frame

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("tab2_ablation");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils.recon import checkpoint, context_bench, methods
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, plots, stats

CFG = config.preset_for(QUICK, SEED)
ORDER = ["lidiff", "ours_s", "ours_t", "ours_paper"]  # the paper's four
STUDY = ["ours"]  # beyond the paper: the study's Ours, the paper's attention and 4 past frames in the condition
PAPER = {  # Table II: CD mean (m), CD std (m), FS-0.5
    "lidiff": (0.8451, 0.1937, 0.8709),
    "ours_s": (0.7238, 0.1398, 0.8770),
    "ours_t": (0.7291, 0.1447, 0.8747),
    "ours_paper": (0.7180, 0.1294, 0.9002),
}
ds = dsm.build_dataset(CFG, "ur", progress=False)
idx = ds.indices("test")

# %% [markdown]
# ## The checkpoints
# Which file produced each number, with its training budget.

# %%
ckpts = {}
RUN = [m for m in ORDER + STUDY if methods.available(m, CFG, "ur")]
for m in ORDER + STUDY:
    if m not in RUN:
        print(f"{methods.LABELS[m]:8s} not run: no checkpoint ur_{m}_{CFG.preset}.pt at this preset "
              "(scripts/train_checkpoints.sh lists the run)")
        continue
    info = checkpoint.checkpoint_meta(checkpoint.shipped_checkpoint("ur", m, CFG.preset))
    ckpts[m] = {k: info[k] for k in ("file", "steps", "train_min")}
    init = info.get("init") or {}
    # a fine-tuned model counts its start's steps too: the exported step of its own run can be 0
    # (its run never beat its starting weights on validation), which is not an untrained model
    fine_tuned = init.get("steps") is not None
    ckpts[m]["steps_text"] = f"{init['steps']} + {info['steps']}" if fine_tuned else str(info["steps"])
    print(f"{methods.LABELS[m]:8s} {info['file']:22s} {info['steps']:5d} steps  {info['train_min']:5.1f} min"
          + (f"  (fine-tuned from {init['file']}, {init['steps']} steps; exported step {info['steps']} "
             f"of its {info.get('run_steps', '?')}-step run)" if fine_tuned else ""))

# %% [markdown]
# ## Evaluate on every URTerrain-like test frame

# %%
results = {m: methods.evaluate(m, ds, idx, CFG, train_family="ur", seed=SEED, progress=True) for m in RUN}
rows = []
for m in ORDER + STUDY:
    p = PAPER.get(m, ("-",) * 3)
    if m not in RUN:
        rows.append([methods.LABELS[m], f"{p[0]}", "not run", f"{p[1]}", "not run", f"{p[2]}", "not run", "-"])
        continue
    r = results[m]
    rows.append([methods.LABELS[m] + (" + 4 past" if m in STUDY else ""), f"{p[0]}", f"{r['cd_mean']:.4f}", f"{p[1]}",
                 f"{r['cd_std']:.4f}", f"{p[2]}", f"{r['fscore_mean']:.4f}", ckpts[m]["steps_text"]])
header = ["method", "CD mean paper", "CD mean ours", "CD std paper", "CD std ours", "FS paper", "FS ours", "train steps"]
fig = plots.table_figure(rows, header, title=f"Table II, URTerrain-like ({CFG.preset} preset; CD = eq. 11, m)\n"
                         "orderings, not absolute values, compare with the paper (own simulation)", col_width=1.35)
summary = {m: {k: results[m][k] for k in ("cd_mean", "cd_std", "fscore_mean", "fscore_std")} for m in RUN}
figures.save_figure(fig, "tab2_ablation", {"summary": summary, "per_frame": results, "paper": PAPER,
                                           "checkpoints": ckpts}, CFG)
for r in rows:
    print(" | ".join(f"{c:>9s}" for c in r))

# %% [markdown]
# ## Paired differences against LiDiff, frame by frame
# A mean difference of a few centimetres means little if it flips sign from frame to frame: the
# share of frames where each variant beats LiDiff, and a paired bootstrap 90 % interval of the
# mean CD difference (`stats.paired_bootstrap`, `BOOTSTRAP_RESAMPLES` = 2,000 resamples by
# default, one generator seeded with `SEED` for the variants in turn), say how firm each ordering
# is.

# %%
rng = np.random.default_rng(SEED)
paired = {}
fig, ax = plt.subplots(figsize=(9, 3.6), layout="constrained")
base = np.array(results["lidiff"]["cd_m"])
for m in [m for m in RUN if m != "lidiff"]:
    d = np.array(results[m]["cd_m"]) - base
    mean_diff, lo, hi = stats.paired_bootstrap(results[m]["cd_m"], base, rng, n_boot=BOOTSTRAP_RESAMPLES)
    paired[m] = {"mean_diff_m": mean_diff, "ci90_m": [lo, hi], "share_better": float((d < 0).mean())}
    ax.plot(results[m]["frames"], d, ".-", label=f"{methods.LABELS[m]} - LiDiff: mean {d.mean():+.3f} m")
    print(f"{methods.LABELS[m]:7s} - LiDiff: {d.mean():+.4f} m (90 % CI {paired[m]['ci90_m'][0]:+.4f} .. "
          f"{paired[m]['ci90_m'][1]:+.4f}), better on {100 * paired[m]['share_better']:.0f} % of frames")
ax.axhline(0, color="k", lw=0.8)
ax.set(xlabel="URTerrain-like test frame", ylabel="CD difference to LiDiff (m)", title="Negative = better than LiDiff")
ax.legend(fontsize=8)
figures.save_figure(fig, "tab2_ablation_frames", {"paired": paired}, CFG)

# %% [markdown]
# ## What the trained attention contributes: switched off at test time
# Table II compares models trained apart, so a difference mixes what the attention adds with how
# each training run went. Here each trained model runs again with its attention module switched
# off (`methods.reconstruct_frames(..., ablate=...)`: the module is skipped and its input passes
# on unchanged; every other weight is the trained one), on every second test frame
# (`SWITCHED_OFF_EVERY`), paired with the same model as trained. A CD rise means the trained
# network relies on the attention; no change means it learnt to do without it, which would
# explain a variant that does not beat LiDiff.

# %%
ABLATIONS = [(m, off) for m, off in (("ours_s", ("spatial",)), ("ours_t", ("temporal",)), ("ours_paper", ("spatial",)),
                                     ("ours_paper", ("temporal",)), ("ours_paper", ("spatial", "temporal")),
                                     ("ours", ("temporal",)), ("ours", ("spatial", "temporal"))) if m in RUN]
sub = list(range(0, len(idx), SWITCHED_OFF_EVERY))
switched = {}
for m, off in ABLATIONS:
    r = methods.evaluate(m, ds, [idx[k] for k in sub], CFG, train_family="ur", seed=SEED, ablate=off)
    on = [results[m]["cd_m"][k] for k in sub]
    mean_diff, lo, hi = stats.paired_bootstrap(r["cd_m"], on, rng, n_boot=BOOTSTRAP_RESAMPLES)
    name = f"{methods.LABELS[m]} without {' and '.join(off)}"
    switched[name] = {"model": m, "off": list(off), "cd_mean": r["cd_mean"], "cd_mean_as_trained": float(np.mean(on)),
                      "fscore_mean": r["fscore_mean"], "mean_diff_m": mean_diff, "ci90_m": [lo, hi],
                      "share_worse": float((np.array(r["cd_m"]) > np.array(on)).mean())}
    print(f"{name:32s} CD {r['cd_mean']:.4f} m (as trained {np.mean(on):.4f}): {mean_diff:+.4f} m "
          f"(90 % CI {lo:+.4f} .. {hi:+.4f}), worse on {100 * switched[name]['share_worse']:.0f} % of {len(sub)} frames")
if switched:
    fig, ax = plt.subplots(figsize=(8, 0.5 + 0.45 * len(switched)), layout="constrained")
    names = list(switched)
    mid = [switched[n]["mean_diff_m"] for n in names]
    err = np.array([[switched[n]["mean_diff_m"] - switched[n]["ci90_m"][0], switched[n]["ci90_m"][1] - switched[n]["mean_diff_m"]]
                    for n in names]).T
    ax.barh(names, mid, xerr=err, color="tab:purple", alpha=0.7, capsize=3)
    ax.axvline(0, color="k", lw=0.8)
    ax.invert_yaxis()
    ax.set(xlabel="CD with the attention off minus as trained (m; 90 % CI)",
           title=f"What each trained attention contributes ({len(sub)} URTerrain-like test frames)")
    figures.save_figure(fig, "tab2_ablation_switched_off", {"frames": [int(idx[k]) for k in sub], "switched_off": switched}, CFG)

# %% [markdown]
# ## Beyond the paper: a second training run of every variant
# The rows above are one training run each, and the margins between them may be smaller
# than what training itself moves. A second run of each variant (tag `run2`: the same data,
# config, code and steps, another initial draw and epoch order; `scripts/train_checkpoints.sh`)
# measures how far training itself moves a row. Each variant's two runs are scored on the same
# test frames, and the per-frame mean of its two runs is compared with LiDiff's two-run mean
# (paired bootstrap, as above): an ordering that holds for the mean of two runs is less a matter
# of one run's luck. The figure shows each variant's two runs with their range (left; the CD axis
# is truncated, its label gives the range) and each two-run mean minus LiDiff's with its paired
# 90 % interval (right, on an axis through 0).

# %%
RUN2 = [m for m in RUN if methods.available(m, CFG, "ur", tag="run2")]
runs2, two_run = {}, {}
for m in RUN2:
    runs2[m] = methods.evaluate(m, ds, idx, CFG, train_family="ur", seed=SEED, tag="run2", progress=True)
    info = checkpoint.checkpoint_meta(methods.checkpoint_path(m, CFG, "ur", "run2"))
    two_run[m] = {"run1_cd_mean": results[m]["cd_mean"], "run2_cd_mean": runs2[m]["cd_mean"],
                  "run1_fscore_mean": results[m]["fscore_mean"], "run2_fscore_mean": runs2[m]["fscore_mean"],
                  "cd_m": list((np.array(results[m]["cd_m"]) + runs2[m]["cd_m"]) / 2),
                  "fscore_mean": (results[m]["fscore_mean"] + runs2[m]["fscore_mean"]) / 2,
                  "run2_checkpoint": info["file"], "run2_steps": info["steps"], "run2_train_min": info["train_min"]}
    two_run[m]["cd_mean"] = float(np.mean(two_run[m]["cd_m"]))
    print(f"{methods.LABELS[m]:7s} run 1 CD {results[m]['cd_mean']:.4f} / FS {results[m]['fscore_mean']:.4f}, run 2 "
          f"{runs2[m]['cd_mean']:.4f} / {runs2[m]['fscore_mean']:.4f} ({info['steps']} steps): mean of the two "
          f"{two_run[m]['cd_mean']:.4f} / {two_run[m]['fscore_mean']:.4f}")
if "lidiff" in two_run:
    for m in [m for m in two_run if m != "lidiff"]:
        d = stats.paired_bootstrap(two_run[m]["cd_m"], two_run["lidiff"]["cd_m"], rng, n_boot=BOOTSTRAP_RESAMPLES)
        two_run[m]["minus_lidiff_cd_m"], two_run[m]["minus_lidiff_ci90_m"] = d[0], [d[1], d[2]]
        print(f"two-run mean, {methods.LABELS[m]:7s} - LiDiff: CD {d[0]:+.4f} m (90 % CI {d[1]:+.4f} .. {d[2]:+.4f}), "
              f"FS {two_run[m]['fscore_mean'] - two_run['lidiff']['fscore_mean']:+.4f}")
if two_run:
    # left: each variant's two runs (points) and their range (line), the mean of the two (tick); the CD
    # axis is truncated (the runs differ by far less than CD itself), and its label says so. Right: the
    # two-run mean minus LiDiff's with its paired 90 % interval, on an axis through 0
    names = list(two_run)
    vs = [m for m in names if "minus_lidiff_cd_m" in two_run[m]]
    fig, axes = plt.subplots(1, 2 if vs else 1, figsize=(12 if vs else 7, 3.8), layout="constrained", squeeze=False)
    ax = axes[0, 0]
    x = np.arange(len(names))
    r1 = np.array([two_run[m]["run1_cd_mean"] for m in names])
    r2 = np.array([two_run[m]["run2_cd_mean"] for m in names])
    ax.vlines(x, np.minimum(r1, r2), np.maximum(r1, r2), color="0.5", lw=2, label="run-to-run range")
    ax.plot(x - 0.06, r1, "o", color="tab:blue", ms=7, label="run 1 (Table II)")
    ax.plot(x + 0.06, r2, "s", color="tab:orange", ms=7, label="run 2")
    ax.plot(x, [two_run[m]["cd_mean"] for m in names], "_", color="k", ms=22, mew=2, label="mean of the two")
    lo_y, hi_y = min(r1.min(), r2.min()), max(r1.max(), r2.max())
    pad = max(0.25 * (hi_y - lo_y), 1e-4)
    ax.set(xticks=x, xticklabels=[methods.LABELS[m] for m in names], xlim=(-0.5, len(names) - 0.5),
           ylim=(lo_y - pad, hi_y + pad),
           ylabel=f"test CD (m); axis truncated to {lo_y - pad:.4f}-{hi_y + pad:.4f}",
           title=f"Table II's variants, two training runs each ({len(idx)} test frames)")
    ax.legend(fontsize=8)
    if vs:
        ax = axes[0, 1]
        d = np.array([two_run[m]["minus_lidiff_cd_m"] for m in vs])
        ci = np.array([two_run[m]["minus_lidiff_ci90_m"] for m in vs])
        ax.errorbar(np.arange(len(vs)), d, yerr=[np.clip(d - ci[:, 0], 0, None), np.clip(ci[:, 1] - d, 0, None)],
                    fmt="o", color="tab:purple", capsize=5, label="two-run mean - LiDiff's (paired 90 % CI)")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set(xticks=np.arange(len(vs)), xticklabels=[methods.LABELS[m] for m in vs], xlim=(-0.5, len(vs) - 0.5),
               ylabel="CD difference to LiDiff (m)", title="negative = better than LiDiff (both two-run means)")
        ax.legend(fontsize=8)
    figures.save_figure(fig, "tab2_ablation_two_runs", {"two_runs": two_run}, CFG)

# %% [markdown]
# ## Beyond the paper: the temporal mechanisms where the current frame lacks data
# At the test density above the current frame may leave the previous one little to add. Here
# every frame (the current one and its past frames alike) is thinned to N / 4 returns (1,000 at
# the full preset), on the
# test frames of the `temporal_context` notebook (every third): LiDiff, the paper's temporal
# attention alone (Ours-T) and with the spatial one (Ours (paper)), and the study's Ours with its 4
# past frames in the condition (`model.past_frames = 4`; docs/temporal_context.md). The
# switched-off test is repeated for each mechanism of that model: the past frames left out
# (k = 0), and the paper's temporal attention skipped with the past frames kept.

# %%
sparse_idx = context_bench.test_frames(ds, "ur", QUICK)
n_sparse = CFG.data.points_per_frame // 4
SPARSE_ROWS = [(m, 0, ()) for m in ("lidiff", "ours_t", "ours_paper") if m in RUN]
if "ours" in RUN and methods.default_past("ours", CFG, "ur") >= 4:
    SPARSE_ROWS += [("ours", 4, ()), ("ours", 0, ()), ("ours", 4, ("temporal",))]
sparse = {}
for m, k, off in SPARSE_ROWS:
    label = methods.LABELS[m] + (f", {k} past" if m in STUDY else "") + (" without temporal attention" if off else "")
    sparse[label] = methods.evaluate(m, ds, sparse_idx, CFG, train_family="ur", seed=SEED, density=n_sparse,
                                     past=k, ablate=off)
base_label = methods.LABELS["lidiff"]
sparse_paired = {}
for label, r in sparse.items():
    if label != base_label and base_label in sparse:
        d, lo, hi = stats.paired_bootstrap(r["cd_m"], sparse[base_label]["cd_m"], rng, n_boot=BOOTSTRAP_RESAMPLES)
        sparse_paired[label] = {"mean_diff_m": d, "ci90_m": [lo, hi]}
    print(f"{label:45s} CD {r['cd_mean']:.4f}  FS {r['fscore_mean']:.4f}" + (
        f"  - LiDiff {sparse_paired[label]['mean_diff_m']:+.4f} m (90 % CI {sparse_paired[label]['ci90_m'][0]:+.4f} .. "
        f"{sparse_paired[label]['ci90_m'][1]:+.4f})" if label in sparse_paired else ""))
fig = plots.table_figure(
    [[label, f"{r['cd_mean']:.4f}", f"{r['fscore_mean']:.4f}",
      f"{sparse_paired[label]['mean_diff_m']:+.4f} [{sparse_paired[label]['ci90_m'][0]:+.4f}, "
      f"{sparse_paired[label]['ci90_m'][1]:+.4f}]" if label in sparse_paired else "-"] for label, r in sparse.items()],
    ["model", "CD (m)", "FS-0.5", "CD - LiDiff (90 % CI)"],
    title=f"Table II at {n_sparse} returns per frame ({len(sparse_idx)} URTerrain-like test frames)", col_width=2.2)
figures.save_figure(fig, "tab2_ablation_sparse", {"frames": [int(i) for i in sparse_idx], "density": n_sparse,
                                                  "results": sparse, "paired": sparse_paired}, CFG)

# %% [markdown]
# ## Check: the paper's claims
# Verdicts are printed and stored; a failed claim is flagged CLAIM NOT REPRODUCED. In quick mode
# the checkpoints are 40-step toys and only the asserts matter. The asserts check that all four
# models were evaluated on every test frame with finite scores.

# %%
cd = {m: results[m]["cd_mean"] for m in RUN if m in ORDER}  # the paper's four
fs = {m: results[m]["fscore_mean"] for m in RUN if m in ORDER}
NOT_RUN = "not checked (a variant has no checkpoint at this preset)"


def check(needed, holds):
    return bool(holds()) if set(needed) <= set(RUN) else NOT_RUN


verdicts = {
    "spatial attention helps (Ours-S beats LiDiff, CD and FS)":
        check(("ours_s", "lidiff"), lambda: cd["ours_s"] < cd["lidiff"] and fs["ours_s"] > fs["lidiff"]),
    "temporal attention helps (Ours-T beats LiDiff, CD and FS)":
        check(("ours_t", "lidiff"), lambda: cd["ours_t"] < cd["lidiff"] and fs["ours_t"] > fs["lidiff"]),
    "both help most (Ours (paper) best in CD and FS)":
        check(ORDER, lambda: cd["ours_paper"] == min(cd.values()) and fs["ours_paper"] == max(fs.values())),
    # the same claims in CD alone, with the paired interval: the two metrics can disagree
    "CD alone: Ours-S below LiDiff (90 % CI below 0)": check(("ours_s", "lidiff"), lambda: paired["ours_s"]["ci90_m"][1] < 0),
    "CD alone: Ours-T below LiDiff (90 % CI below 0)": check(("ours_t", "lidiff"), lambda: paired["ours_t"]["ci90_m"][1] < 0),
    "CD alone: Ours (paper) below Ours-S and Ours-T": check(ORDER, lambda: cd["ours_paper"] < min(cd["ours_s"], cd["ours_t"])),
    "CD alone: Ours (paper) below LiDiff (90 % CI below 0)": check(("ours_paper", "lidiff"),
                                                                   lambda: paired["ours_paper"]["ci90_m"][1] < 0),
    "(beyond the paper) Ours (4 past frames) below LiDiff (90 % CI below 0)": check(
        ("ours", "lidiff"), lambda: paired["ours"]["ci90_m"][1] < 0),
}
TWO = "not checked (no second run of every variant needed)"
two_ok = lambda needed: set(needed) <= set(two_run) and all("minus_lidiff_ci90_m" in two_run[m] for m in needed if m != "lidiff")  # noqa: E731
verdicts["(beyond the paper) two runs each: Ours-S below LiDiff in mean CD (90 % CI below 0)"] = (
    bool(two_run["ours_s"]["minus_lidiff_ci90_m"][1] < 0) if two_ok(("ours_s", "lidiff")) else TWO)
verdicts["(beyond the paper) two runs each: Ours-T below LiDiff in mean CD (90 % CI below 0)"] = (
    bool(two_run["ours_t"]["minus_lidiff_ci90_m"][1] < 0) if two_ok(("ours_t", "lidiff")) else TWO)
verdicts["(beyond the paper) two runs each: Ours (paper) lowest mean CD of the four"] = (
    bool(two_run["ours_paper"]["cd_mean"] == min(two_run[m]["cd_mean"] for m in ORDER)) if set(ORDER) <= set(two_run)
    else TWO)
both_off = "Ours (paper) without spatial and temporal"
verdicts["(beyond the paper) the trained Ours (paper) relies on its attention (CD rises with both off, 90 % CI above 0)"] = (
    bool(switched[both_off]["ci90_m"][0] > 0) if both_off in switched else NOT_RUN)
ctx4 = "Ours, 4 past"
verdicts["(beyond the paper) at 1,000 returns the paper's temporal attention helps (Ours-T below LiDiff, 90 % CI below 0)"] = (
    bool(sparse_paired["Ours-T"]["ci90_m"][1] < 0) if "Ours-T" in sparse_paired else NOT_RUN)
verdicts["(beyond the paper) at 1,000 returns past frames in the condition help (Ours below LiDiff, 90 % CI below 0)"] = (
    bool(sparse_paired[ctx4]["ci90_m"][1] < 0) if ctx4 in sparse_paired else NOT_RUN)
for k, v in verdicts.items():
    print(f"{k:60s} {v}{'   <- CLAIM NOT REPRODUCED' if v is False else ''}")
figures.save_numbers("tab2_ablation_claims", {"verdicts": verdicts, "summary": summary, "paired": paired,
                                              "switched_off": switched, "checkpoints": ckpts, "two_runs": two_run,
                                              "sparse": {k: {"cd_mean": v["cd_mean"], "fscore_mean": v["fscore_mean"]}
                                                         for k, v in sparse.items()}, "sparse_paired": sparse_paired}, CFG)
assert {"lidiff", "ours_paper"} <= set(RUN), "Table II needs at least LiDiff and Ours (paper)"
assert all(len(results[m]["cd_m"]) == len(idx) and np.isfinite(results[m]["cd_m"]).all() for m in RUN)
assert all(0 <= results[m]["fscore_mean"] <= 1 for m in RUN)

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("tab2_ablation")
figures.provenance(CFG)["packages"]
