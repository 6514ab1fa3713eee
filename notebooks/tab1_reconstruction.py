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
# input itself are reported too. Two rows of our model: **Ours (paper)**, the paper's model as
# trained here (X_{i-1} through its temporal attention), and **Ours**, the study's model: the same
# network with the returns of its 4 past frames (moved by the odometry, cropped to the footprint)
# joined to its condition (docs/temporal_context.md). The claims are checked for Ours.
#
# **Claim checked:** ours beats LiDiff on both datasets (CD lower, FS higher), and the local
# diffusion methods beat the normalising ones (PUDM, Grad-PU, PoinTr); beside the means, paired
# per-frame intervals, and a second training run of Ours and LiDiff that says how far training
# itself moves a model.
#
# **Deviations from the paper:** CPU sizes (N = 4,000 points in, 20,000 out, the paper's real-world
# density; 25-55 min of training per model on one core, so fewer steps than the paper's (each
# checkpoint's steps are listed below the table, with the validation curve of the runs that
# trained until validation stopped improving); 10 solver steps and guidance w = 4 (the paper: 6),
# chosen on the validation split). Every method is conditioned on the whole gated frame; the
# diffusion models start from replicas spread evenly over its footprint and keep the measured
# points in their output (both chosen on validation frames in `tab1_diagnostics`). Grad-PU and
# PoinTr are compact pure-PyTorch versions (`studyutils/recon/gradpu.py`, `pointr.py`); PUDM is a
# variant of our network with a global (unit-sphere) diffusion, not the authors' PointNet++
# (`studyutils/recon/model.py`). A method without a checkpoint at this preset in
# `data/checkpoints/` is listed as "not run". Beyond the paper: "gated input" (what every method
# starts from, and what a reconstruction must beat), "x_T (start)" (the local diffusion's starting
# point, eq. 2 at t = T: the yardstick of what the reverse process adds), the two terms of CD
# (accuracy: output to GT; completeness: GT to output), and a floor row (true-surface samples of
# the same count, scored against the stitched GT: what a perfect sampling of the seabed scores;
# not a bound for an output made of returns, since the stitched GT is itself returns placed with
# the same odometry, so Ours, whose output keeps the returns of its current and past frames, can
# score below it). The diagnostics behind the model's settings (input density, where the reverse
# process starts, the added points' depth, one-step denoising, pre-training on the other seabed)
# are in the companion notebook `tab1_diagnostics`.
#
# **Outputs:** `tab1_reconstruction.png` (the table), `tab1_reconstruction.json` (per-frame numbers),
# `tab1_reconstruction_frames`, `tab1_reconstruction_training_length` (validation curves of the
# checkpoints trained with validation), the claims JSON (with the second training runs).
#
# **Runtime:** quick about 1.5 min; full about 40 min the first time on one core (GP ~4 s, Grad-PU
# ~2 s, each diffusion model ~3.5 s per frame; 64 test frames, and the second runs), a few
# minutes afterwards (cached reconstructions).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
BOOTSTRAP: int = 2000  # resamples of the paired bootstrap intervals
CI_QUANTILES: tuple = (0.05, 0.95)  # the interval's quantiles (the two-sided 90 % interval)

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("tab1_reconstruction");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils.recon import checkpoint, methods
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, plots

CFG = config.preset_for(QUICK, SEED)
FAMILIES = {"ur": "URTerrain", "rm": "RMTerrain"}
ORDER = ["raw", "gated", "mid_i_raw", "mid_i", "gp", "x_t", "gradpu", "pointr", "pudm", "lidiff", "ours_paper", "ours",
         "gt_clean"]
LABELS = methods.LABELS
CI = f"{100 * (CI_QUANTILES[1] - CI_QUANTILES[0]):g} % CI"  # the paired intervals' name (the JSON keys say ci90)
PAPER = {  # Table I: (CD m, FS-0.5) per dataset; Mid-I's FS is blank in the paper
    "mid_i": {"ur": (0.8232, None), "rm": (1.1033, None)},
    "gp": {"ur": (7.2018, 0.6576), "rm": (4.8034, 0.5283)},
    "gradpu": {"ur": (21.5288, 0.3231), "rm": (34.3028, 0.2614)},
    "pointr": {"ur": (15.2360, 0.5229), "rm": (30.8864, 0.3025)},
    "pudm": {"ur": (1.0091, 0.8629), "rm": (1.3196, 0.8887)},
    "lidiff": {"ur": (0.8451, 0.8709), "rm": (1.3751, 0.8493)},
    "ours_paper": {"ur": (0.7180, 0.9002), "rm": (1.2808, 0.8970)},
    "ours": {"ur": (0.7180, 0.9002), "rm": (1.2808, 0.8970)},  # the paper's Ours: the row the claims compare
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
                ("not run" if r is None else f"{np.mean(r['accuracy_m']):.3f} / {np.mean(r['completeness_m']):.3f}"),
                ("-" if p[1] is None else f"{p[1]:.4f}"), ("not run" if r is None else f"{r['fscore_mean']:.4f}")]
    rows.append(row)
header = ["method"] + [f"{f.upper()} {k}" for f in FAMILIES
                       for k in ("CD paper", "CD ours", "acc / comp", "FS paper", "FS ours")]
fig = plots.table_figure(rows, header, title=f"Table I ({CFG.preset} preset; UR = URTerrain, RM = RMTerrain; CD = paper "
                         "eq. 11 = accuracy + completeness, metres)\norderings, not absolute values, compare with the "
                         "paper (own simulation)", col_width=1.3)
summary = {fam: {m: {**{k: results[fam][m][k] for k in ("cd_mean", "cd_std", "fscore_mean", "fscore_std")},
                     "accuracy_mean": float(np.mean(results[fam][m]["accuracy_m"])),
                     "completeness_mean": float(np.mean(results[fam][m]["completeness_m"]))}
                 for m in results[fam]} for fam in FAMILIES}
ckpts = {f"{fam}/{m}": checkpoint.checkpoint_meta(methods.checkpoint_path(m, CFG, fam))
         for fam in FAMILIES for m in results[fam] if m in methods.LEARNED}
ckpts = {k: {f: v[f] for f in ("file", "steps", "train_min", "run_steps", "run_min", "validation")}
         for k, v in ckpts.items()}
figures.save_figure(fig, "tab1_reconstruction", {"summary": summary, "per_frame": results, "paper": PAPER,
                                                  "checkpoints": ckpts,
                                                  "cd_convention": "sum of both means (paper eq. 11)"}, CFG)
for r in rows:
    print(" | ".join(f"{c:>11s}" for c in r))
for k, v in ckpts.items():
    how = (f"; validation kept step {v['steps']} of {v['run_steps']} ({v['run_min']:.1f} min in all)"
           if v["validation"] else "; fixed budget, no validation")
    print(f"{k:10s} {v['file']:22s} {v['steps']:5d} steps {v['train_min']:5.1f} min{how}")

# %% [markdown]
# ## How long each model trained: the validation curve
# A checkpoint trained with validation (`TrainConfig.validate_every_steps`) was scored every so many
# steps on 8 validation frames (mean CD at the preset's sampling settings); the run stopped once
# `patience` validations in a row no longer improved on the best, or when its time budget ran out,
# and the best weights were exported (the marked point). A run resumed from an earlier checkpoint
# without validation scores its starting weights first. Checkpoints trained to a fixed budget
# before validation existed have no curve here. The second runs of a model (tag `run2`, below)
# that trained with validation are drawn too, with the same validation score of the table's
# checkpoint (dashed): which of the two runs is the table's is chosen by this number.

# %%
curves = {k: v for k, v in ckpts.items() if v["validation"]}
table_score = {}
for fam in FAMILIES:
    for m in ("ours", "lidiff"):
        path2 = methods.checkpoint_path(m, CFG, fam, "run2")
        if m in results[fam] and path2.is_file() and checkpoint.checkpoint_meta(path2)["validation"]:
            curves[f"{fam}/{m} run2"] = checkpoint.checkpoint_meta(path2)
            ds = dsm.build_dataset(CFG, fam, progress=False)
            vd = checkpoint.checkpoint_meta(path2)["config"]["train"].get("validate_density") or None  # as its run validated
            table_score[f"{fam}/{m} run2"] = methods.evaluate(  # = the loop's validation score, cached
                m, ds, methods.validation_frames(ds, CFG.train.validate_frames), CFG, train_family=fam, seed=0,
                density=vd)["cd_mean"]
            print(f"{fam}/{m}: the table's checkpoint scores {table_score[f'{fam}/{m} run2']:.4f} on the same "
                  f"validation frames; its second run's best {min(r['score'] for r in curves[f'{fam}/{m} run2']['validation']):.4f}")
if curves:
    fig, axes = plt.subplots(1, len(curves), figsize=(3.6 * len(curves), 3.2), layout="constrained", squeeze=False)
    for ax, (k, v) in zip(axes[0], curves.items()):
        rows_v = v["validation"]
        ax.plot([r["step"] for r in rows_v], [r["score"] for r in rows_v], "o-", ms=3)
        best = [r for r in rows_v if r["best"]][-1]
        ax.plot(best["step"], best["score"], "r*", ms=12, label=f"exported: step {best['step']}")
        if k in table_score:
            ax.axhline(table_score[k], color="k", ls="--", lw=1, label=f"table's run: {table_score[k]:.4f}")
        ax.set(title=k, xlabel="step", ylabel="validation CD (m)")
        ax.legend(fontsize=8)
    figures.save_figure(fig, "tab1_reconstruction_training_length",
                        {k: {"validation": v["validation"], "steps": v["steps"], "run_steps": v["run_steps"],
                             "table_checkpoint_validation_cd_m": table_score.get(k)} for k, v in curves.items()}, CFG)
    for k, v in curves.items():
        print(k, " ".join(f"{r['step']}:{r['score']:.4f}" for r in v["validation"]))
else:
    print("no checkpoint of this table was trained with validation")

# %% [markdown]
# ## CD per frame along the test line
# Where along the line each method does well or badly (the test frames are consecutive). Every
# series has its own colour; the reference rows (the raw and gated input, the start x_T and the
# floor) also have their own line style (dotted, dashed, dash-dot) and marker, the methods are
# solid lines.

# %%
FRAME_STYLES = {  # colour, line style, marker, width
    "raw": ("0.6", ":", "x", 1.0), "gated": ("0.35", "--", "+", 1.0), "x_t": ("tab:blue", "-.", "v", 1.0),
    "gt_clean": ("black", "--", "s", 1.4),
    "mid_i_raw": ("tab:olive", "-", ".", 1.0), "mid_i": ("tab:orange", "-", ".", 1.0), "gp": ("tab:green", "-", ".", 1.0),
    "gradpu": ("tab:purple", "-", ".", 1.0), "pointr": ("tab:brown", "-", ".", 1.0), "pudm": ("tab:pink", "-", ".", 1.0),
    "lidiff": ("tab:cyan", "-", ".", 1.2), "ours": ("tab:red", "-", "o", 1.6),
}
spare = iter(plt.get_cmap("tab20").colors)  # a method not in the table above still gets its own colour
fig, axes = plt.subplots(1, 2, figsize=(14, 3.8), layout="constrained")
for ax, fam in zip(axes, FAMILIES):
    for m, r in results[fam].items():
        colour, ls, marker, lw = FRAME_STYLES.get(m) or FRAME_STYLES.setdefault(m, (next(spare), "-", ".", 1.0))
        ax.plot(r["frames"], r["cd_m"], color=colour, ls=ls, marker=marker, ms=3.5, lw=lw, label=LABELS[m])
    ax.set(title=FAMILIES[fam] + "-like", xlabel="frame", ylabel="CD (m)")
axes[0].legend(fontsize=7, ncol=2)
figures.save_figure(fig, "tab1_reconstruction_frames", {"summary": summary}, CFG)

# %% [markdown]
# ## A second training run: how far apart two runs of one recipe land
# The margins between Ours and LiDiff here (and between the variants of Table II) may be of the
# order of what training itself moves a model. A second training run of a model (tag `run2`:
# `data/checkpoints/<family>_<method>_<preset>_run2.pt`; the same data, config and code, another
# initial draw or epoch order, and for the RMTerrain-like pair another training length: each
# JSON and `scripts/train_checkpoints.sh` say how it was made) measures how far training itself
# moves a model. Which of the two runs is the table's was chosen on the validation split
# (`scripts/validation_score.py`, the training loop's 8 validation frames); the other is scored
# on the test frames here only to measure the spread, never to choose.

# %%
from studyutils.study import stats

replicas = {}
runs2 = {}
for fam, m in (("ur", "ours"), ("ur", "lidiff"), ("rm", "ours"), ("rm", "lidiff")):
    if m not in results[fam] or not methods.available(m, CFG, train_family=fam, tag="run2"):
        print(f"{fam}: no second training run of {LABELS[m]} at the {CFG.preset} preset")
        continue
    ds = dsm.build_dataset(CFG, fam, progress=False)
    r2 = methods.evaluate(m, ds, ds.indices("test"), CFG, train_family=fam, seed=SEED, tag="run2", progress=True)
    runs2[fam, m] = r2
    d = stats.paired_bootstrap(r2["cd_m"], results[fam][m]["cd_m"], np.random.default_rng(SEED), BOOTSTRAP,
                             CI_QUANTILES)
    info = checkpoint.checkpoint_meta(methods.checkpoint_path(m, CFG, fam, "run2"))
    replicas[f"{fam}/{m}"] = {"family": fam, "method": m, "cd_mean": r2["cd_mean"], "fscore_mean": r2["fscore_mean"],
                              "table_cd_mean": results[fam][m]["cd_mean"], "cd_diff_m": d[0], "cd_ci90_m": [d[1], d[2]],
                              "checkpoint": info["file"], "steps": info["steps"], "train_min": info["train_min"]}
    print(f"{fam}: {LABELS[m]:7s} run2 CD {r2['cd_mean']:.4f} / FS {r2['fscore_mean']:.4f} against the table's "
          f"{results[fam][m]['cd_mean']:.4f} / {results[fam][m]['fscore_mean']:.4f}: run2 - table {d[0]:+.4f} m "
          f"({CI} {d[1]:+.4f} .. {d[2]:+.4f}; {info['steps']} steps, {info['train_min']} min)")
second_pair = {}
for fam in FAMILIES:  # the comparison of Table I between the two second runs
    if (fam, "ours") in runs2 and (fam, "lidiff") in runs2:
        d = stats.paired_bootstrap(runs2[fam, "ours"]["cd_m"], runs2[fam, "lidiff"]["cd_m"], np.random.default_rng(SEED),
                                  BOOTSTRAP, CI_QUANTILES)
        second_pair[fam] = {"cd_diff_m": d[0], "cd_ci90_m": [d[1], d[2]]}
        print(f"{fam}: the second runs, ours - LiDiff CD {d[0]:+.4f} m ({CI} {d[1]:+.4f} .. {d[2]:+.4f})")

# %% [markdown]
# ## Check: the paper's claims
# Only claims whose methods ran are checked; the verdict of each is printed and stored in
# `tab1_reconstruction_claims.json` (and a failed claim is flagged CLAIM NOT REPRODUCED, never
# hidden). The asserts check what the comparison needs to mean anything: every available method
# evaluated on every test frame with finite scores, the baselines present on both datasets. In
# quick mode the checkpoints are 40-step toys, so only the asserts matter there. Where the best
# F-score belongs to another method, the precision and recall printed beside it show which side
# loses it (FS-0.5 weighs precision: a method whose points lie between the measured ones, like
# Grad-PU's midpoints, keeps the gated input's precision). Beside the means, the paired
# per-frame differences of ours against LiDiff and against the best other method (paired
# bootstrap intervals, `CI_QUANTILES`, as in Table II) say whether a small margin is more than noise.

# %%
verdicts, pr, paired = {}, {}, {}
rng_pair = np.random.default_rng(SEED)
for fam in FAMILIES:
    res = results[fam]
    for other in [m for m in ("lidiff", "gradpu", "gp") if m in res and "ours" in res]:
        d_cd = stats.paired_bootstrap(res["ours"]["cd_m"], res[other]["cd_m"], rng_pair, BOOTSTRAP, CI_QUANTILES)
        d_fs = stats.paired_bootstrap(res["ours"]["fscore"], res[other]["fscore"], rng_pair, BOOTSTRAP, CI_QUANTILES)
        paired[f"{fam}: ours - {other}"] = {"cd_mean_diff_m": d_cd[0], "cd_ci90_m": [d_cd[1], d_cd[2]],
                                            "fs_mean_diff": d_fs[0], "fs_ci90": [d_fs[1], d_fs[2]],
                                            "cd_share_better": float(np.mean(np.array(res["ours"]["cd_m"]) < res[other]["cd_m"]))}
        print(f"{fam}: ours - {LABELS[other]:8s} CD {d_cd[0]:+.4f} m ({CI} {d_cd[1]:+.4f} .. {d_cd[2]:+.4f}, lower on "
              f"{100 * paired[f'{fam}: ours - {other}']['cd_share_better']:.0f} % of frames), FS {d_fs[0]:+.4f} "
              f"({d_fs[1]:+.4f} .. {d_fs[2]:+.4f})")
    if "ours" in res and "lidiff" in res:
        verdicts[f"{fam}: ours beats LiDiff (CD and FS)"] = bool(
            res["ours"]["cd_mean"] < res["lidiff"]["cd_mean"] and res["ours"]["fscore_mean"] > res["lidiff"]["fscore_mean"])
    spread = [abs(v["cd_diff_m"]) for v in replicas.values() if v["family"] == fam]
    if "ours" in res and "lidiff" in res:  # (beyond the paper) is the margin more than training's own spread?
        verdicts[f"{fam}: (beyond the paper) ours' CD margin over LiDiff exceeds the spread between two training runs"] = (
            bool(res["lidiff"]["cd_mean"] - res["ours"]["cd_mean"] > max(spread)) if spread
            else "not checked (no second training run)")
    if "ours" in res and "mid_i" in res:
        verdicts[f"{fam}: ours beats gated Mid-I (CD and FS)"] = bool(
            res["ours"]["cd_mean"] < res["mid_i"]["cd_mean"] and res["ours"]["fscore_mean"] > res["mid_i"]["fscore_mean"])
    if "ours" in res and "x_t" in res:  # not a paper claim: a sanity check of the reverse process
        verdicts[f"{fam}: (sanity, not in the paper) ours beats its start x_T in CD"] = bool(
            res["ours"]["cd_mean"] < res["x_t"]["cd_mean"])
    if "ours" in res:  # the target: ours has the lowest CD and the highest FS of every method
        others = [m for m in res if m not in ("ours", "gt_clean")]
        best_cd = min(others, key=lambda m: res[m]["cd_mean"])
        best_fs = max(others, key=lambda m: res[m]["fscore_mean"])
        verdicts[f"{fam}: ours best of every method run (CD and FS)"] = bool(
            res["ours"]["cd_mean"] < res[best_cd]["cd_mean"] and res["ours"]["fscore_mean"] > res[best_fs]["fscore_mean"])
        print(f"{fam}: best other CD {LABELS[best_cd]} {res[best_cd]['cd_mean']:.4f}, best other FS "
              f"{LABELS[best_fs]} {res[best_fs]['fscore_mean']:.4f}; ours {res['ours']['cd_mean']:.4f} / "
              f"{res['ours']['fscore_mean']:.4f}; floor {res['gt_clean']['cd_mean']:.4f} / {res['gt_clean']['fscore_mean']:.4f}")
        # FS-0.5 (beta = 0.5) weighs precision (output points within 0.5 m of the GT) over recall:
        # where FS is lost, these two say which side loses it
        pr[fam] = {m: {"precision": float(np.mean(res[m]["precision"])), "recall": float(np.mean(res[m]["recall"]))}
                   for m in ("gated", "ours", best_fs) if m in res}
        print(f"{fam}: precision / recall " + ", ".join(f"{LABELS[m]} {v['precision']:.3f} / {v['recall']:.3f}"
                                                         for m, v in pr[fam].items()))
    normalising = [m for m in ("pudm", "gradpu", "pointr") if m in res]
    local = [m for m in ("lidiff", "ours") if m in res]
    if normalising and local:
        verdicts[f"{fam}: local diffusion beats normalising"] = bool(
            max(res[m]["cd_mean"] for m in local) < min(res[m]["cd_mean"] for m in normalising))
    else:
        verdicts[f"{fam}: local diffusion beats normalising"] = "not checked (normalising methods not run)"
for k, v in verdicts.items():
    print(f"{k:55s} {v}{'' if v is not False else '   <- CLAIM NOT REPRODUCED'}")
figures.save_numbers("tab1_reconstruction_claims", {"verdicts": verdicts, "summary": summary, "paired": paired,
                                                    "replicas": replicas, "second_runs_ours_minus_lidiff": second_pair,
                                                    "precision_recall": pr,
                                                    "interval": {"bootstrap": BOOTSTRAP, "quantiles": list(CI_QUANTILES)}}, CFG)
for fam in FAMILIES:
    ds_frames = len(dsm.build_dataset(CFG, fam, progress=False).indices("test"))
    for m, r in results[fam].items():
        assert len(r["cd_m"]) == ds_frames and np.isfinite(r["cd_m"]).all() and 0 <= r["fscore_mean"] <= 1
assert {"raw", "gated", "mid_i", "gp", "gt_clean"} <= set(results["ur"]) and {"raw", "mid_i", "gp"} <= set(results["rm"])

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("tab1_reconstruction")
figures.provenance(CFG)["packages"]
