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
# # Table IV: runtime and memory of each module, and real time on a CPU
#
# **Reproduces:** paper Table IV (Sec. VII-E): time and memory of the condition encoder, the
# diffusion sampler (one frame), the terrain-map update (one frame) and one MPPI planning cycle;
# the paper measured them on an RTX 4090 (encoder 5.31 ms / 12 MB, sampler 847 ms / 840 MB,
# terrain 34 ms / 124 MB, planning 42 ms / 431 MB). Here: 2 CPU cores, full preset. Beyond the
# paper: the solver step count against CD, to find the cheapest sampling within 2 % of the
# 50-step CD, and whether the whole loop fits in the sonar's 1 s period.
#
# **Claim checked:** the paper's: the loop runs in real time (sampler + terrain + planning under
# the 1 s period at 1 Hz), here on a CPU instead of a GPU. The verdict is printed and stored.
#
# **Deviations from the paper:** CPU, CPU sizes (N = 4,000, 20,000 output points, widths
# 16-128); memory is the peak resident memory added by each module in its own process, not GPU
# memory.
#
# **Outputs:** `tab4_runtime.png` (the table), `tab4_runtime_steps.png` (CD and time against the
# solver steps), with their `.json`; `tab4_runtime_profile.json` (where the sampler's time goes).
#
# **Runtime:** quick about 1.5 min, full about 8 min (2 cores, idle machine).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils import bench
from studyutils.recon import metrics, train
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, plots, seeding

CFG = config.preset_for(QUICK, SEED)
PAPER = {"encoder": (5.31, 12), "sampler": (847, 840), "terrain": (34, 124), "mppi": (42, 431)}
STEP_SWEEP = [2, 4, 8] if QUICK else [3, 5, 10, 20, 50]
N_FRAMES = 2 if QUICK else 6
REPEATS = {"encoder": 5 if QUICK else 20, "sampler": 1 if QUICK else 3, "terrain": 3 if QUICK else 10,
           "mppi": 5 if QUICK else 20}
print(bench.machine())

# %% [markdown]
# ## Profile first: where one frame's sampling spends its time
# cProfile's own time per function for one reconstruction at the preset's settings (10 steps,
# the preset's w), in a separate process. The sparse convolutions are `indice_conv`, `gather_cpu`,
# `scatter_add_cpu` and `mm`; `get_indice_pairs` builds spconv's index maps for every step; the
# condition branch (encoder, temporal attention, KD-trees) is computed once per frame.

# %%
prof = bench.run_isolated("profile", preset=CFG.preset, seed=SEED)
for name, share in prof["top"]:
    print(f"{100 * share:5.1f} %  {name}")
print(f"total {prof['total_s']:.2f} s")
figures.save_numbers("tab4_runtime_profile", prof, CFG)

# %% [markdown]
# ## Where the sampler's time goes: steps, guidance and CD
# A few validation frames (validation chooses, the test split only reports) reconstructed with the
# shipped `ours` checkpoint at several solver step counts,
# with the preset's guidance (two network passes per step, batched) and w = 1 (one pass). CD against the
# stitched ground truth.

# %%
ds = dsm.build_dataset(CFG, "ur", progress=False)
frames = ds.indices("val")[:: max(1, len(ds.indices("val")) // N_FRAMES)][:N_FRAMES]
recon, _, _ = train.load_checkpoint(train.shipped_checkpoint("ur", "ours", CFG.preset))
sweep = {}
for w in (recon.cfg.guidance, 1.0):
    for steps in STEP_SWEEP:
        cds, secs = [], []
        for i in frames:
            c, p = recon.prepare(ds.points[i].astype(float)), recon.prepare(ds.previous_in_frame(int(i)).astype(float))
            out, sec = bench.timed(recon.reconstruct, c, p, steps, w, seeding.torch_generator(SEED, f"tab4/{i}/noise"))
            secs.append(sec)
            cds.append(metrics.chamfer_distance(out, ds.gt[i]))
        sweep[(w, steps)] = {"cd_m": float(np.mean(cds)), "s_per_frame": float(np.median(secs))}
        print(f"w = {w:g}, {steps:2d} steps: CD {np.mean(cds):.4f} m, {np.median(secs):.2f} s per frame")

# %%
fig, axes = plt.subplots(1, 2, figsize=(12, 3.8), layout="constrained")
for w in (recon.cfg.guidance, 1.0):
    axes[0].plot(STEP_SWEEP, [sweep[(w, s)]["cd_m"] for s in STEP_SWEEP], "o-", label=f"w = {w:g}")
    axes[1].plot(STEP_SWEEP, [sweep[(w, s)]["s_per_frame"] for s in STEP_SWEEP], "o-", label=f"w = {w:g}")
axes[0].set(xlabel="solver steps", ylabel="CD (m)", xscale="log")
axes[1].axhline(1.0, color="k", ls="--", lw=1, label="1 s sonar period")
axes[1].set(xlabel="solver steps", ylabel="s per frame", xscale="log", yscale="log")
for ax in axes:
    ax.legend()
ref_key = (recon.cfg.guidance, max(STEP_SWEEP))
ok = [(k, v) for k, v in sweep.items() if v["cd_m"] <= 1.02 * sweep[ref_key]["cd_m"]]
chosen = min(ok, key=lambda kv: kv[1]["s_per_frame"])
print(f"reference: w = {ref_key[0]:g}, {ref_key[1]} steps, CD {sweep[ref_key]['cd_m']:.4f} m")
print(f"cheapest within 2 % of it: w = {chosen[0][0]:g}, {chosen[0][1]} steps: CD {chosen[1]['cd_m']:.4f} m, "
      f"{chosen[1]['s_per_frame']:.2f} s per frame")
figures.save_figure(fig, "tab4_runtime_steps", {"sweep": {f"w={w:g},steps={s}": v for (w, s), v in sweep.items()},
                                                "frames": frames, "reference": list(ref_key),
                                                "chosen": list(chosen[0])}, CFG)

# %% [markdown]
# ## Table IV: each module in its own process
# Wall time per call (median, with the 10th-90th percentile) after warm-up, and the peak resident
# memory the module adds. The sampler runs at the chosen step count and guidance.

# %%
rows, measured = [], {}
measured["encoder"] = bench.run_isolated("encoder", preset=CFG.preset, seed=SEED, repeats=REPEATS["encoder"])
measured["sampler"] = bench.run_isolated("sampler", preset=CFG.preset, seed=SEED, repeats=REPEATS["sampler"],
                                         steps=int(chosen[0][1]), guidance=float(chosen[0][0]))
measured["sampler (whole ping in)"] = bench.run_isolated("sampler", preset=CFG.preset, seed=SEED,
                                                         repeats=REPEATS["sampler"], steps=int(chosen[0][1]),
                                                         guidance=float(chosen[0][0]), ping=True)
measured["terrain"] = bench.run_isolated("terrain", preset=CFG.preset, seed=SEED, repeats=REPEATS["terrain"])
measured["terrain (no OctoMap)"] = bench.run_isolated("terrain", preset=CFG.preset, seed=SEED,
                                                      repeats=REPEATS["terrain"], occupancy="none")
for k in (512, 1024):
    measured[f"mppi K={k}"] = bench.run_isolated("mppi", preset=CFG.preset, seed=SEED, repeats=REPEATS["mppi"], samples=k)
for name, b in measured.items():
    paper = PAPER.get(name.split()[0], (None, None)) if "ping" not in name else (None, None)
    if "points_in" in b:
        name = f"{name} ({b['points_in']:,} pts)"
    rows.append([name, "-" if paper[0] is None else f"{paper[0]:g}", f"{b['median_ms']:.1f}",
                 f"{b['p10_ms']:.1f}-{b['p90_ms']:.1f}", "-" if paper[1] is None else f"{paper[1]:g}", f"{b['peak_mb']:.0f}"])
fig = plots.table_figure(rows, ["module", "paper ms (4090)", "ours ms (CPU)", "p10-p90 ms", "paper MB", "ours MB"],
                         title=f"Table IV ({CFG.preset} preset, {bench.machine()['cpus']} CPU cores, "
                               f"OMP_NUM_THREADS={bench.machine()['omp_threads']})", col_width=1.5)
loop_ms = measured["sampler"]["median_ms"] + measured["terrain"]["median_ms"] + measured["mppi K=512"]["median_ms"]
figures.save_figure(fig, "tab4_runtime", {"bench": measured, "paper": PAPER, "loop_ms": loop_ms}, CFG)
for r in rows:
    print(" | ".join(f"{c:>18s}" for c in r))

# %% [markdown]
# ## Check: does the loop fit in the 1 s sonar period?
# The paper's claim is real time (on a GPU). Sampler + terrain update + one planning cycle per
# frame against 1 s; the verdict is printed and stored, and the asserts check that every module
# was measured with finite positive times.

# %%
fits = bool(loop_ms <= 1000.0)
print(f"sampler {measured['sampler']['median_ms']:.0f} ms + terrain {measured['terrain']['median_ms']:.0f} ms + "
      f"planning {measured['mppi K=512']['median_ms']:.0f} ms = {loop_ms:.0f} ms per 1 s sonar frame: "
      f"{'fits' if fits else 'does NOT fit (CLAIM NOT REPRODUCED on this CPU)'}")
print(f"paper (RTX 4090): {sum(v[0] for k, v in PAPER.items() if k != 'encoder'):.0f} ms")
figures.save_numbers("tab4_runtime_claims", {"loop_ms": loop_ms, "fits_1s": fits,
                                             "chosen_sampling": {"guidance": chosen[0][0], "steps": chosen[0][1]},
                                             "cd_cost_vs_reference": chosen[1]["cd_m"] / sweep[ref_key]["cd_m"] - 1}, CFG)
assert all(np.isfinite(b["median_ms"]) and b["median_ms"] > 0 for b in measured.values())
assert chosen[1]["cd_m"] <= 1.02 * sweep[ref_key]["cd_m"]

# %%
figures.provenance(CFG)["packages"]
