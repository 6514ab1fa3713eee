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
# # Cross-dataset generalisation: trained on URTerrain, tested on RMTerrain
#
# **Reproduces:** paper Sec. VII-E (b): the model trained on URTerrain and tested on RMTerrain
# (paper: CD 1.9081 m) against the model trained and tested on RMTerrain (paper: 1.2808 m),
# "still better than traditional optimisation-based methods such as GP" (paper GP on RMTerrain:
# 4.8034 m).
#
# **Claim checked:** transfer costs accuracy (UR-trained CD > RM-trained CD on RM test) but the
# transferred model still beats GP.
#
# **Deviations from the paper:** CPU sizes and training budgets (see `tab1_reconstruction`); the
# RM-trained checkpoint is used only if it ships (`data/checkpoints/rm_ours_<preset>.pt`).
#
# **Outputs:** `crossdataset.png` (CD per test frame), `crossdataset.json`.
#
# **Runtime:** quick about 30 s, full about 3 min the first time (cached afterwards).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
TEST_EVERY: int = 1  # score every TEST_EVERY-th RMTerrain-like test frame (1: all of them)
BOOTSTRAP_RESAMPLES: int = 2000  # resamples of the paired bootstrap interval

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("crossdataset");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils.recon import methods
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, stats

CFG = config.preset_for(QUICK, SEED)
PAPER = {"ur->rm": 1.9081, "rm->rm": 1.2808, "gp": 4.8034}
ds = dsm.build_dataset(CFG, "rm", progress=False)
idx = ds.indices("test")[::TEST_EVERY]

# %% [markdown]
# ## The same RMTerrain test frames, three ways

# %%
runs = {}
runs["ur->rm"] = methods.evaluate("ours", ds, idx, CFG, train_family="ur", seed=SEED, progress=True)
if methods.available("ours", CFG, train_family="rm"):
    runs["rm->rm"] = methods.evaluate("ours", ds, idx, CFG, train_family="rm", seed=SEED, progress=True)
else:
    print(f"no rm_ours_{CFG.preset}.pt: the RM-trained comparison is not run")
runs["gp"] = methods.evaluate("gp", ds, idx, CFG, seed=SEED, progress=True)
runs["mid_i"] = methods.evaluate("mid_i", ds, idx, CFG, seed=SEED)
for k, r in runs.items():
    print(f"{k:8s} CD {r['cd_mean']:.4f} +- {r['cd_std']:.4f} m  FS {r['fscore_mean']:.4f}   paper CD {PAPER.get(k, '-')}")

# %%
fig, ax = plt.subplots(figsize=(9, 3.8), layout="constrained")
for k, r in runs.items():
    ax.plot(r["frames"], r["cd_m"], ".-", label=f"{k}: mean {r['cd_mean']:.3f} m")
ax.set(xlabel="RMTerrain-like test frame", ylabel="CD (m)",
       title="Cross-dataset test (model: ours)\norderings, not absolute values, compare with the paper (own simulation)")
ax.legend()
summary = {k: {"cd_mean": r["cd_mean"], "cd_std": r["cd_std"], "fscore_mean": r["fscore_mean"]} for k, r in runs.items()}
figures.save_figure(fig, "crossdataset", {"summary": summary, "per_frame": runs, "paper": PAPER}, CFG)

# %% [markdown]
# ## Check: the paper's claims
# Verdicts printed and stored (CLAIM NOT REPRODUCED where one fails); the asserts check that
# each run covered every test frame with finite scores. "Transfer costs accuracy" is read as in
# `fig06_sensitivity`: the paired bootstrap 90 % interval of the per-frame CD difference (UR-trained
# minus RM-trained, `stats.paired_bootstrap`, `BOOTSTRAP_RESAMPLES` = 2,000 resamples by
# default) lies wholly above zero; a difference of means alone could be noise.

# %%
verdicts = {"UR-trained beats GP on RM": bool(runs["ur->rm"]["cd_mean"] < runs["gp"]["cd_mean"])}
interval = None
if "rm->rm" in runs:
    interval = stats.paired_bootstrap(runs["ur->rm"]["cd_m"], runs["rm->rm"]["cd_m"], np.random.default_rng(0),
                                      n_boot=BOOTSTRAP_RESAMPLES)
    print(f"CD UR-trained - RM-trained: {interval[0]:+.4f} m (90 % CI {interval[1]:+.4f} .. {interval[2]:+.4f})")
    verdicts["transfer costs accuracy (UR->RM worse than RM->RM)"] = bool(interval[1] > 0)
for k, v in verdicts.items():
    print(f"{k:55s} {v}{'' if v else '   <- CLAIM NOT REPRODUCED'}")
figures.save_numbers("crossdataset_claims", {"verdicts": verdicts, "summary": summary, "ci90_ur_minus_rm_m": interval}, CFG)
assert all(len(r["cd_m"]) == len(idx) and np.isfinite(r["cd_m"]).all() for r in runs.values())
assert "ur->rm" in runs and "gp" in runs

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("crossdataset")
figures.provenance(CFG)["packages"]
