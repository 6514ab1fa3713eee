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
# 50-step CD, whether the whole loop fits in the sonar's 1 s period, and the distilled sampler
# (one network evaluation, `distilled_sampler`) against 250 ms a frame on one core and, with the
# terrain update and MPPI at K = 2048, 400 ms, on one thread and with the sampler on both cores.
#
# **Claim checked:** the paper's: the loop runs in real time (sampler + terrain + planning under
# the 1 s period at 1 Hz), here on a CPU instead of a GPU. The verdict is printed and stored.
#
# **Deviations from the paper:** CPU, CPU sizes (N = 4,000, 20,000 output points, widths
# 16-128); memory is the peak resident memory added by each module in its own process, not GPU
# memory. The terrain map's occupancy carves free space over the last
# `PTMConfig.occupancy_free_depth_m` = 5 m of each ray only (the labels near the seabed are
# compared with full rays below), and the "terrain" row uses the `blocks` backend: OctoMap's
# log-odds update on the same voxels (equal to OctoMap's values in `tests/test_ptm.py`), in a
# vectorised block grid instead of the octree; OctoMap's own rows stand beside it.
#
# **Outputs:** `tab4_runtime.png` (the table), `tab4_runtime_steps.png` (CD and time against the
# solver steps), with their `.json`; `tab4_runtime_profile.json` (where the sampler's time goes).
#
# **Runtime:** quick about 2 min, full about 9 min (2 cores, idle machine).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
STEP_SWEEP: list = []  # solver step counts of the sweep; []: [2, 4, 8] in quick mode, [3, 5, 10, 20, 50] in full mode
N_FRAMES: int = 0  # validation frames of the step sweep; 0: 2 in quick mode, 6 in full mode

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("tab4_runtime");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils import bench
from studyutils.nav import ptm
from studyutils.recon import checkpoint, methods, metrics
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, plots, seeding

CFG = config.preset_for(QUICK, SEED)
PAPER = {"encoder": (5.31, 12), "sampler": (847, 840), "terrain": (34, 124), "mppi": (42, 431)}
TARGET_MS = {"encoder": 5.0, "sampler": 1000.0, "terrain": 34.0, "mppi": 42.0, "loop": 1000.0}  # speed targets, this CPU
ROW_TARGET_MS = {"sampler (distilled)": 250.0, "loop (distilled)": 400.0}  # the distilled sampler's targets
FREE_DEPTH_M = ptm.PTMConfig.occupancy_free_depth_m  # the map's default ray truncation, m
STEP_SWEEP = STEP_SWEEP or ([2, 4, 8] if QUICK else [3, 5, 10, 20, 50])  # the largest is the reference
N_FRAMES = N_FRAMES or (2 if QUICK else 6)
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
recon, _, _ = checkpoint.load_checkpoint(checkpoint.shipped_checkpoint("ur", "ours", CFG.preset))
sweep = {}
for w in (recon.cfg.guidance, 1.0):
    for steps in STEP_SWEEP:
        cds, secs = [], []
        for i in frames:
            frame, prev = methods.model_inputs(ds, int(i), CFG, past=recon.cfg.past_frames)  # with its past frames
            c, p = recon.prepare(frame), recon.prepare(prev)
            setting = recon.sampling.updated(sample_steps=steps, guidance=w)
            out, sec = bench.timed(recon.reconstruct, c, p, setting, seeding.torch_generator(SEED, f"tab4/{i}/noise"))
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
# ## The terrain map's occupancy: truncated rays against full rays
# OctoMap with full rays (sensor to return, 49-100 m through 0.5 m voxels) against rays that
# carve free space over their last 5 m only, after a few consecutive frames of the survey: the
# labels (occupied, free, unknown) of every voxel from 1 m below the true seabed up to 5 m above
# it, over the voxels the full rays know. A ray at incidence theta reaches only 5 cos(theta) m
# above the seabed within its last 5 m, so the upper part of the band becomes unknown; the
# question is whether any known voxel changes its label.

# %%
agree = bench.run_isolated("occupancy", preset=CFG.preset, seed=SEED, frames=2 if QUICK else 6,
                           free_depth_m=FREE_DEPTH_M)
for band, a in agree["bands"].items():
    print(f"up to {band} m above the seabed: same label {100 * a['same']:.2f} %, unknown {100 * a['unknown']:.2f} %, "
          f"other label {100 * a['other_label']:.3f} % of {a['voxels']:,} voxels")
print("seabed voxel occupied:", agree["seabed_voxel_occupied"])

# %% [markdown]
# ## Table IV: each module in its own process
# Wall time per call (median, with the 10th-90th percentile) after warm-up, and the peak resident
# memory the module adds, against the paper (RTX 4090) and the speed targets `TARGET_MS` (this CPU).
# The sampler runs at the chosen step count and guidance; the terrain update includes reading
# the layers. The distilled sampler runs twice: on one thread, and on two, where its KD-tree
# queries (the condition match, the point branch's neighbours, the start spread, the merge and
# the blend) use both cores and the sparse convolutions stay on one (spconv's CPU kernels race
# on more, `studyutils.recon.threads`); the two runs must return the same points (their sha256).

# %%
rows, measured = [], {}
measured["encoder"] = bench.run_isolated("encoder", preset=CFG.preset, seed=SEED, repeats=REPEATS["encoder"])
measured["sampler"] = bench.run_isolated("sampler", preset=CFG.preset, seed=SEED, repeats=REPEATS["sampler"],
                                         steps=int(chosen[0][1]), guidance=float(chosen[0][0]))
measured["sampler (distilled)"] = bench.run_isolated("sampler", preset=CFG.preset, seed=SEED,
                                                    repeats=3 * REPEATS["sampler"], tag="distilled", threads=1)
measured["sampler (distilled, 2 threads)"] = bench.run_isolated("sampler", preset=CFG.preset, seed=SEED,
                                                               repeats=3 * REPEATS["sampler"], tag="distilled",
                                                               threads=2)
measured["sampler (whole ping in)"] = bench.run_isolated("sampler", preset=CFG.preset, seed=SEED,
                                                         repeats=REPEATS["sampler"], steps=int(chosen[0][1]),
                                                         guidance=float(chosen[0][0]), ping=True)
NO_TARGET = {"sampler (distilled, 2 threads)", "sampler (whole ping in)"}  # no paper number, no target of their own
terrain_runs = {"terrain": ("blocks", FREE_DEPTH_M), "terrain (OctoMap)": ("octomap", FREE_DEPTH_M),
                "terrain (OctoMap, full rays)": ("octomap", None), "terrain (no occupancy)": ("none", None)}
for name, (backend, free_depth) in terrain_runs.items():
    measured[name] = bench.run_isolated("terrain", preset=CFG.preset, seed=SEED, repeats=REPEATS["terrain"],
                                        occupancy=backend, occupancy_free_depth_m=free_depth)
for k in (512, 1024, 2048):
    measured[f"mppi K={k}"] = bench.run_isolated("mppi", preset=CFG.preset, seed=SEED, repeats=REPEATS["mppi"], samples=k)
for name, b in measured.items():
    module = name.split()[0]
    beyond = name in NO_TARGET
    paper = PAPER[module] if not beyond else (None, None)
    target = ROW_TARGET_MS.get(name, TARGET_MS[module]) if not beyond and not (
        module == "mppi" and b["samples"] < 2048) else None
    label = name
    if "points_in" in b:
        label = f"{name} ({b['points_in']:,} pts)"
    if module == "terrain":
        ray = ("" if b["occupancy_backend"] == "none" else f", L = {b['occupancy_free_depth_m']:g} m"
               if b["occupancy_free_depth_m"] else ", full rays")
        label = f"{name.split(' (')[0]} ({b['occupancy_backend']}, {b['points_per_frame']:,} pts{ray})"
    b["target_ms"], b["meets_target"] = target, None if target is None else bool(b["median_ms"] <= target)
    rows.append([label, "-" if paper[0] is None else f"{paper[0]:g}", "-" if target is None else f"<= {target:g}",
                 f"{b['median_ms']:.1f}", f"{b['p10_ms']:.1f}-{b['p90_ms']:.1f}",
                 "-" if target is None else ("yes" if b["meets_target"] else "NO"),
                 "-" if paper[1] is None else f"{paper[1]:g}", f"{b['peak_mb']:.0f}"])
loop_ms = measured["sampler"]["median_ms"] + measured["terrain"]["median_ms"] + measured["mppi K=512"]["median_ms"]
loop_octomap_ms = loop_ms - measured["terrain"]["median_ms"] + measured["terrain (OctoMap)"]["median_ms"]
planning_ms = measured["terrain"]["median_ms"] + measured["mppi K=2048"]["median_ms"]
distilled_loop_ms = measured["sampler (distilled)"]["median_ms"] + planning_ms
distilled_loop_2t_ms = measured["sampler (distilled, 2 threads)"]["median_ms"] + planning_ms
same_points = measured["sampler (distilled)"]["points_sha256"] == measured["sampler (distilled, 2 threads)"]["points_sha256"]
rows.append(["loop: sampler + terrain + mppi K=512", "-", f"<= {TARGET_MS['loop']:g}", f"{loop_ms:.0f}", "-",
             "yes" if loop_ms <= TARGET_MS["loop"] else "NO", "-", "-"])
for label, ms in (("loop: distilled + terrain + mppi K=2048", distilled_loop_ms),
                  ("loop: the same, sampler on 2 threads", distilled_loop_2t_ms)):
    rows.append([label, "-", f"<= {ROW_TARGET_MS['loop (distilled)']:g}", f"{ms:.0f}", "-",
                 "yes" if ms <= ROW_TARGET_MS["loop (distilled)"] else "NO", "-", "-"])
fig = plots.table_figure(rows, ["module", "paper ms (4090)", "target ms (CPU)", "ours ms (CPU)", "p10-p90 ms",
                                "meets target", "paper MB", "ours MB"],
                         title=f"Table IV ({CFG.preset} preset, {bench.machine()['cpus']} CPU cores, "
                               f"OMP_NUM_THREADS={bench.machine()['omp_threads']})", col_width=1.5)
figures.save_figure(fig, "tab4_runtime", {"bench": measured, "paper": PAPER, "target_ms": TARGET_MS,
                                          "row_target_ms": ROW_TARGET_MS, "loop_ms": loop_ms,
                                          "distilled_loop_ms": distilled_loop_ms,
                                          "distilled_loop_2threads_ms": distilled_loop_2t_ms,
                                          "loop_with_octomap_ms": loop_octomap_ms, "occupancy_agreement": agree}, CFG)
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
print(f"with OctoMap's tree instead of the block grid: {loop_octomap_ms:.0f} ms")
distilled_ok = {"sampler": bool(measured["sampler (distilled)"]["median_ms"] <= ROW_TARGET_MS["sampler (distilled)"]),
                "loop": bool(min(distilled_loop_ms, distilled_loop_2t_ms) <= ROW_TARGET_MS["loop (distilled)"])}
print(f"distilled sampler {measured['sampler (distilled)']['median_ms']:.0f} ms on one thread (target <= "
      f"{ROW_TARGET_MS['sampler (distilled)']:g}), "
      f"{measured['sampler (distilled, 2 threads)']['median_ms']:.0f} ms on two; loop with it at K = 2048: "
      f"{distilled_loop_ms:.0f} ms, {distilled_loop_2t_ms:.0f} ms with the sampler on two threads (target <= "
      f"{ROW_TARGET_MS['loop (distilled)']:g})")
print("the same points on one thread and on two (sha256 of the output):", same_points)
figures.save_numbers("tab4_runtime_claims", {"loop_ms": loop_ms, "fits_1s": fits, "loop_with_octomap_ms": loop_octomap_ms,
                                             "distilled_ms": measured["sampler (distilled)"]["median_ms"],
                                             "distilled_loop_ms": distilled_loop_ms,
                                             "distilled_2threads_ms": measured["sampler (distilled, 2 threads)"]["median_ms"],
                                             "distilled_loop_2threads_ms": distilled_loop_2t_ms,
                                             "distilled_meets": distilled_ok,
                                             "meets_target": {k: b["meets_target"] for k, b in measured.items()},
                                             "chosen_sampling": {"guidance": chosen[0][0], "steps": chosen[0][1]},
                                             "cd_cost_vs_reference": chosen[1]["cd_m"] / sweep[ref_key]["cd_m"] - 1}, CFG)
assert all(np.isfinite(b["median_ms"]) and b["median_ms"] > 0 for b in measured.values())
assert agree["bands"]["2"]["other_label"] < 1e-3  # truncated rays change no known label near the seabed
assert chosen[1]["cd_m"] <= 1.02 * sweep[ref_key]["cd_m"]
assert same_points  # two threads change the time, not the points

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("tab4_runtime")
figures.provenance(CFG)["packages"]
