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
# # Fig. 6: sensitivity to attention depth, voxel size and guidance weight
#
# **Reproduces:** paper Fig. 6 (Sec. VII-B(5)): CD on URTerrain-like against the attention depth
# (blue), the voxel size of the finest level (green) and the classifier-free guidance weight (red).
#
# **Claim checked:** (a) deeper attention gives no significant improvement over depth 1; (b) a
# smaller voxel gives no significant improvement over the chosen one, while a larger one costs
# accuracy; (c) CD has an interior optimum in the guidance weight (paper: at w = 6).
#
# **Deviations from the paper:** the paper's text gives no numbers for Fig. 6, only its reading of
# the curves, so only the claims are compared. CPU sizes: the voxel is 0.5 m at 20,000 output
# points (the paper's 0.2 m at 40,000 scaled, docs/decisions.md, "CPU sizes"); the swept voxels are 0.35, 0.5
# and 1.0 m. Every depth and voxel model changes one setting of the paper's Ours (`ur_ours_paper_full`,
# depth 1, 0.5 m; the study's Ours adds past frames to it, docs/temporal_context.md) and is
# trained from scratch for the same steps with the same seed (`ur_ours_paper_full_sweep_*`,
# `scripts/train_checkpoints.sh`; Ours (paper) is the reference of both sweeps and the model of
# the guidance sweep). The voxel 1.0 m, depth 2, depth 3 and voxel
# 0.35 m models are all trained at the 4,000-point preset (the steps of each model are printed
# beside its score: a model whose time budget ran out before the reference's steps is marked; a
# setting whose checkpoint is absent is left out, and a claim that needs it reads "not
# checked"). The evaluation uses every second URTerrain-like test frame (21 frames;
# `TEST_EVERY`) to bound the runtime; the statistical claims use a paired bootstrap on those
# frames. Cost is the measured time per frame (10 steps, one thread, its own process) and the
# parameter count.
#
# **Outputs:** `fig06_sensitivity.png` (three curves with cost), `fig06_sensitivity.json`,
# `fig06_sensitivity_claims.json`.
#
# **Runtime:** quick about 1 min; full about 10 min the first time (11 settings x 21 frames, plus
# the timings), about 2 min afterwards (cached reconstructions; the timings rerun).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
GUIDANCE: list = []  # guidance weights of the sweep; []: [1, 3, 6] in quick mode, [1, 2, 3, 4, 6, 8, 10] in full mode
TEST_EVERY: int = 2  # evaluate every TEST_EVERY-th URTerrain-like test frame
TIMING_REPEATS: int = 2  # repeats of each isolated sampling-time measurement

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("fig06_sensitivity");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils import bench
from studyutils.recon import checkpoint, methods
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, stats

CFG = config.preset_for(QUICK, SEED)
REF_VOXEL = CFG.model.voxel_m
if QUICK:
    DEPTHS, VOXELS, GUIDANCE = [1, 2], [REF_VOXEL, 2.0], GUIDANCE or [1.0, 3.0, 6.0]
else:
    DEPTHS, VOXELS, GUIDANCE = [1, 2, 3], [0.35, REF_VOXEL, 1.0], GUIDANCE or [1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0]


def tag(depth=1, voxel=REF_VOXEL):
    """The checkpoint tag of one sweep setting ("": the shipped Ours, depth 1 at the preset's voxel)."""
    if depth == 1 and voxel == REF_VOXEL:
        return ""
    return f"sweep_depth{depth}" if depth != 1 else f"sweep_voxel{voxel}"


ds = dsm.build_dataset(CFG, "ur", progress=False)
idx = ds.indices("test")[::TEST_EVERY]
print(f"{len(idx)} test frames; depths {DEPTHS}, voxels {VOXELS} m, guidance {GUIDANCE}")

# %% [markdown]
# ## Attention depth and voxel size: one model per setting, same training budget

# %%
settings = [("depth", d, tag(depth=d)) for d in DEPTHS] + [("voxel", v, tag(voxel=v)) for v in VOXELS]
missing = [t for _, _, t in settings if not methods.available("ours_paper", CFG, "ur", tag=t)]
for t in missing:
    print(f"{t}: no checkpoint ur_ours_paper_{CFG.preset}_{t}.pt (scripts/train_checkpoints.sh trains it): left out")
DEPTHS = [d for d in DEPTHS if tag(depth=d) not in missing]
VOXELS = [v for v in VOXELS if tag(voxel=v) not in missing]
runs = {}
for kind, value, t in settings:
    if t in runs or t in missing:
        continue
    info = checkpoint.checkpoint_meta(checkpoint.shipped_checkpoint("ur", "ours_paper", CFG.preset, t))
    r = methods.evaluate("ours_paper", ds, idx, CFG, train_family="ur", seed=SEED, tag=t, progress=True)
    timing = bench.run_isolated("sampler", preset=CFG.preset, seed=SEED, repeats=TIMING_REPEATS, tag=t,
                                 variant="ours_paper")
    runs[t] = {**r, "checkpoint": info["file"], "steps": info["steps"], "train_min": info["train_min"],
               "parameters": info["parameters"], "ms_per_frame": timing["median_ms"]}
    short = t and info["steps"] < runs.get("", {}).get("steps", info["steps"])
    print(f"{t or 'reference':16s} CD {r['cd_mean']:.4f} +- {r['cd_std']:.4f} m  FS {r['fscore_mean']:.4f}  "
          f"{info['steps']} steps  {info['parameters'] / 1e6:.2f} M params  {timing['median_ms']:.0f} ms/frame"
          + ("   (FEWER TRAINING STEPS THAN THE REFERENCE: not a like-for-like comparison)" if short else ""))

# %% [markdown]
# ## Guidance weight: Ours (paper), sampled at each w

# %%
guid = {}
for w in GUIDANCE:
    guid[w] = methods.evaluate("ours_paper", ds, idx, CFG, train_family="ur", seed=SEED, guidance=w, progress=True)
    print(f"w = {w:4.1f}  CD {guid[w]['cd_mean']:.4f} m  FS {guid[w]['fscore_mean']:.4f}")

# %%
fig, axes = plt.subplots(1, 3, figsize=(14, 3.9), layout="constrained")
panels = [("depth", DEPTHS, "attention depth", "tab:blue"), ("voxel", VOXELS, "voxel size (m)", "tab:green")]
for ax, (kind, values, label, colour) in zip(axes, panels):
    keys = [tag(depth=v) if kind == "depth" else tag(voxel=v) for v in values]
    cd = [runs[k]["cd_mean"] for k in keys]
    sd = [runs[k]["cd_std"] / np.sqrt(len(idx)) for k in keys]
    ax.errorbar(values, cd, yerr=sd, color=colour, marker="o", capsize=3, label="CD (mean +- s.e.)")
    ax.set(xlabel=label, ylabel="CD (m)", title=f"{label}: {runs[keys[0]]['steps']}-step models", xticks=values)
    cost = ax.twinx()
    cost.plot(values, [runs[k]["ms_per_frame"] / 1000 for k in keys], "k--", marker="x", label="s per frame")
    cost.set_ylabel("sampling time per frame (s)")
    ax.legend(loc="upper left", fontsize=8)
    cost.legend(loc="upper right", fontsize=8)
ax = axes[2]
ax.errorbar(GUIDANCE, [guid[w]["cd_mean"] for w in GUIDANCE],
            yerr=[guid[w]["cd_std"] / np.sqrt(len(idx)) for w in GUIDANCE], color="tab:red", marker="o", capsize=3)
ax.set(xlabel="guidance weight w", ylabel="CD (m)", title=f"guidance weight: shipped Ours ({runs['']['steps']} steps)")
fig.suptitle(f"Fig. 6 sensitivity, URTerrain-like, {len(idx)} test frames ({CFG.preset} preset): orderings, not "
             "absolute values, compare with the paper (own simulation)", fontsize=10)
summary = {"depth": {d: {k: runs[tag(depth=d)][k] for k in ("cd_mean", "cd_std", "fscore_mean", "ms_per_frame", "parameters", "steps")}
                     for d in DEPTHS},
           "voxel_m": {v: {k: runs[tag(voxel=v)][k] for k in ("cd_mean", "cd_std", "fscore_mean", "ms_per_frame", "parameters", "steps")}
                       for v in VOXELS},
           "guidance": {w: {k: guid[w][k] for k in ("cd_mean", "cd_std", "fscore_mean")} for w in GUIDANCE}}
figures.save_figure(fig, "fig06_sensitivity", {"summary": summary, "frames": [int(i) for i in idx],
                                               "checkpoints": {t or "reference": runs[t]["checkpoint"] for t in runs}}, CFG)

# %% [markdown]
# ## Check: the paper's claims
# "Significant" is read as: the paired bootstrap 90 % interval of the per-frame CD difference lies
# wholly below zero (`stats.paired_bootstrap`: 2,000 resamples of the frames, one generator seeded
# with `SEED` for all the intervals, in the order below). Verdicts are printed and stored (CLAIM
# NOT REPRODUCED where one fails); in quick mode the models are 40-step toys and only the asserts
# matter. The asserts check that every setting covered every chosen frame with finite scores.

# %%
rng = np.random.default_rng(SEED)
ref = runs[""]["cd_m"]
intervals = {f"depth {d} - depth 1": stats.paired_bootstrap(runs[tag(depth=d)]["cd_m"], ref, rng)
             for d in DEPTHS if d != 1}
intervals |= {f"voxel {v} - voxel {REF_VOXEL}": stats.paired_bootstrap(runs[tag(voxel=v)]["cd_m"], ref, rng)
              for v in VOXELS if v != REF_VOXEL}
for k, (m, lo, hi) in intervals.items():
    print(f"{k:22s} {m:+.4f} m  (90 % CI {lo:+.4f} .. {hi:+.4f})")
smaller = [v for v in VOXELS if v < REF_VOXEL]
larger = [v for v in VOXELS if v > REF_VOXEL]
best_w = min(GUIDANCE, key=lambda w: guid[w]["cd_mean"])
verdicts = {
    "deeper attention: no significant improvement": bool(all(intervals[f"depth {d} - depth 1"][2] >= 0 for d in DEPTHS if d != 1))
    if len(DEPTHS) > 1 else "not checked (no deeper model trained)",
    "larger voxel costs accuracy": bool(all(intervals[f"voxel {v} - voxel {REF_VOXEL}"][0] > 0 for v in larger))
    if larger else "not checked (no larger voxel trained)",
    "guidance weight has an interior optimum": bool(GUIDANCE[0] < best_w < GUIDANCE[-1]),
}
verdicts["smaller voxel: no significant improvement"] = bool(
    all(intervals[f"voxel {v} - voxel {REF_VOXEL}"][2] >= 0 for v in smaller)) if smaller else "not checked (no smaller voxel trained)"
verdicts["optimum at w = 6 (paper)"] = bool(best_w == 6.0)
for k, v in verdicts.items():
    print(f"{k:50s} {v}{'   <- CLAIM NOT REPRODUCED' if v is False else ''}")
print(f"best guidance weight on these frames: w = {best_w}")
figures.save_numbers("fig06_sensitivity_claims", {"verdicts": verdicts, "intervals_m": intervals, "best_guidance": best_w,
                                                  "summary": summary}, CFG)
assert all(len(r["cd_m"]) == len(idx) and np.isfinite(r["cd_m"]).all() for r in [*runs.values(), *guid.values()])
assert {tag(depth=d) for d in DEPTHS} | {tag(voxel=v) for v in VOXELS} <= set(runs) and "" in runs

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("fig06_sensitivity")
figures.provenance(CFG)["packages"]
