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
# # The distilled sampler: the study's reconstruction in one network evaluation
#
# **Reproduces:** beyond the paper. The paper's sampler is its cost: 847 ms a frame on an RTX
# 4090 (Table IV), and the paper names the remedy it did not try (Sec. VIII, limitations:
# "knowledge distillation"). The study's sampler (guidance w = 4, 10 DPM-Solver++ steps, a
# conditional and an unconditional pass per step: 20 network evaluations) is distilled into one
# step at w = 1: one evaluation (`studyutils.recon.distill`, docs/model.md, "The distilled
# sampler"). The student is the same network, started from the study's Ours and trained on
# about 270 of the teacher's own input-output pairs per set to land, point for point, where the
# teacher takes each start; its training length was chosen on validation frames. It also runs
# fewer starts: with its past frames a frame's input holds about 17,000 of the 20,000 output
# points, and the merge adds only the rest, so the student runs 3 starts per point to add (the
# replicas in the frame's gaps; `SamplingConfig.candidates`, chosen on validation frames by
# `scripts/bench_sampler.py candidates`) instead of all 20,000.
#
# **Rows** (the study's Ours, 4 past frames in its condition, on each set's test frames, at the
# dataset's 4,000 returns and thinned to 1,000; and, as a diagnostic, the generated points
# alone, before the merge with the measurements that the study's output applies, from every
# start, as there is no merge to choose among them): the **study** sampler (the teacher); **fast**
# (w = 1, 3 steps: the command line's default, 3 evaluations); **one step** (the teacher's
# weights at one step, w = 1: what one evaluation gives without distillation, the yardstick);
# **distilled** (the student, one evaluation, its pruned starts); **distilled, every start** (the
# same student from all 20,000 starts: what the pruning costs). The validation frames are scored too: they chose
# the student's training length and the fast setting.
#
# **Claim checked:** the distilled sampler's CD lies within 1 % of the study sampler's, on
# validation and on test frames, on both sets: the upper end of the paired 90 % interval of
# (CD distilled - CD study) / mean CD study is at most +1 % (a non-inferiority margin fixed
# before the run). Its time per frame is measured in `tab4_runtime` (each setting in its own
# process, on an idle machine); the times here place the samplers on the plot's time axis.
#
# **Deviations:** not in the paper. One-step distillation on a fixed pool of teacher pairs
# (Luhman & Luhman 2021), not progressive or consistency distillation: the pool is computed
# once (about 20 min per set on one core) and the student needs no teacher during training.
#
# **Outputs:** `distilled_sampler.png` (CD against time per frame, and the validation curves of
# the distillation), `distilled_sampler_table.png`, `distilled_sampler.json`,
# `distilled_sampler_claims.json`.
#
# **Runtime:** quick about 2 min; full about 20 min on one core the first time (the teacher on
# 211 frames is 4-5 s a frame; its test-frame reconstructions are Table I's and the temporal-context
# benchmark's, shared through the cache), a minute afterwards.

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
BOOTSTRAP_RESAMPLES: int = 2000  # resamples of every paired bootstrap interval
MARGIN: float = 0.01  # the non-inferiority margin: +1 % of the study sampler's mean CD
TIMED_FRAMES: int = 0  # validation frames timed per sampler; 0: 2 in quick mode, 6 in full mode

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("distilled_sampler");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils import bench
from studyutils.recon import checkpoint, methods
from studyutils.recon.distill import TAG
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, plots, seeding, stats

CFG = config.preset_for(QUICK, SEED)
TIMED_FRAMES = TIMED_FRAMES or (2 if QUICK else 6)
FAMILIES = {"ur": "URTerrain-like", "rm": "RMTerrain-like"}
SPARSE = CFG.data.points_per_frame // 4  # 1,000 returns at the full preset
study = checkpoint.load_checkpoint(checkpoint.shipped_checkpoint("ur", "ours", CFG.preset))[1].model
SAMPLERS = {  # name -> reconstruct_frames' arguments, and the network evaluations per frame
    "study": ({}, 2 * study.sample_steps if study.guidance != 1.0 else study.sample_steps),
    "fast": ({"steps": 3, "guidance": 1.0}, 3),
    "one step": ({"steps": 1, "guidance": 1.0}, 1),
    "distilled": ({"tag": TAG}, 1),
    "distilled, every start": ({"tag": TAG, "candidates": 0.0}, 1),
}
print(f"study sampler: w = {study.guidance:g}, {study.sample_steps} steps; {bench.machine()}")

# %% [markdown]
# ## How the students were trained
# Each student's run, read from its checkpoint: the teacher, the pool, the steps and minutes,
# and the validation CD (mean over validation frames at 1,000 returns, the student's one-step
# sampler) every 250 steps. Step 0 is the teacher's weights at one step: the distillation's
# starting point, which competed for the export.

# %%
runs = {}
for fam in FAMILIES:
    meta = checkpoint.checkpoint_meta(methods.checkpoint_path("ours", CFG, fam, TAG))
    side = meta["validation"]
    runs[fam] = {"file": meta["file"], "steps": meta["steps"], "train_min": meta["train_min"],
                 "run_steps": meta["run_steps"], "run_min": meta["run_min"], "teacher": meta["init"]["file"],
                 "validation": [{"step": v["step"], "score": v["score"]} for v in side]}
    print(f"{FAMILIES[fam]}: {meta['file']} from {meta['init']['file']}: exported step {meta['steps']} "
          f"({meta['train_min']} min) of {meta['run_steps']} ({meta['run_min']} min); validation CD "
          + ", ".join(f"{v['step']}: {v['score']:.4f}" for v in side))

# %% [markdown]
# ## CD of every sampler on validation and test frames
# The same frames, inputs, past frames and seeds for every sampler; CD against the stitched
# ground truth (eq. 11). Paired differences against the study sampler, with 90 % bootstrap
# intervals over frames, relative to the study sampler's mean CD; and the distilled sampler
# against the undistilled one step (the teacher's weights at one step): what the distillation
# itself adds.

# %%
# "frames": the dataset's N returns; "sparse": N / 4; "generated": N returns, the generated points
# alone (no merge with the measurements: the sampler's own output, which the merge partly hides)
cases = [("val", None, "frames"), ("test", None, "frames"), ("test", SPARSE, "sparse"), ("test", None, "generated")]
results, paired = {}, {}
rng = seeding.stream(SEED, "distilled_sampler/bootstrap")
for fam in FAMILIES:
    ds = dsm.build_dataset(CFG, fam, progress=False)
    for split, density, kind in cases:
        idx = ds.indices(split)
        case = f"{fam}/{split}/{kind}"
        results[case] = {}
        for name, (kwargs, _) in SAMPLERS.items():
            r = methods.evaluate("ours", ds, idx, CFG, train_family=fam, seed=SEED, density=density, progress=True,
                                 **({"merge": "none"} if kind == "generated" else {}), **kwargs)
            results[case][name] = {"cd_m": r["cd_m"], "cd_mean": r["cd_mean"], "fscore_mean": r["fscore_mean"]}
        ref = np.asarray(results[case]["study"]["cd_m"])
        for name in SAMPLERS:
            if name == "study":
                continue
            diff, lo, hi = stats.paired_bootstrap(results[case][name]["cd_m"], ref, rng, BOOTSTRAP_RESAMPLES)
            paired[f"{case}: {name} - study"] = {"cd_diff_m": diff, "cd_ci90_m": [lo, hi],
                                                 "rel": diff / ref.mean(), "rel_ci90": [lo / ref.mean(), hi / ref.mean()],
                                                 "frames": len(ref)}
        one = np.asarray(results[case]["one step"]["cd_m"])   # what the distillation itself adds
        diff, lo, hi = stats.paired_bootstrap(results[case]["distilled"]["cd_m"], one, rng, BOOTSTRAP_RESAMPLES)
        paired[f"{case}: distilled - one step"] = {"cd_diff_m": diff, "cd_ci90_m": [lo, hi], "rel": diff / one.mean(),
                                                   "rel_ci90": [lo / one.mean(), hi / one.mean()], "frames": len(one)}
        print(f"{case} ({len(idx)} frames): " + ", ".join(
            f"{n} {results[case][n]['cd_mean']:.4f}" for n in SAMPLERS))
for k, v in paired.items():
    lo, hi = v["rel_ci90"]
    print(f"{k}: {100 * v['rel']:+.2f} % (90 % CI {100 * lo:+.2f} .. {100 * hi:+.2f} %)")

# %% [markdown]
# ## Time per frame, one core
# Each sampler on `TIMED_FRAMES` URTerrain-like validation frames (4,000 returns and their past
# frames), uncached, in this process (one thread, as every notebook run): median wall time of one
# reconstruction (condition encoder, the network evaluations, the merge with the measurements).
# These times place the samplers on the plot's time axis; no claim rests on them. In `make
# figures` another notebook may run on the second core beside this one, so they can read up to a
# few tens of percent slower than on an idle machine. The time claim is `tab4_runtime`'s, which
# measures the distilled sampler on an idle machine, each setting in its own process, beside the
# paper's RTX 4090 numbers.

# %%
ds = dsm.build_dataset(CFG, "ur", progress=False)
timed_idx = methods.validation_frames(ds, TIMED_FRAMES)
timing = {}
for name, (kwargs, evals) in SAMPLERS.items():
    tag = kwargs.get("tag", "")
    recon, _, _ = checkpoint.load_checkpoint(methods.checkpoint_path("ours", CFG, "ur", tag))
    # the setting the scoring cells above ran (reconstruct_frames resolves it the same way)
    setting = methods.sampling_for("ours", CFG, "ur", tag, sample_steps=kwargs.get("steps"),
                                   guidance=kwargs.get("guidance"), candidates=kwargs.get("candidates"))
    steps, w = setting.sample_steps, setting.guidance
    secs = []
    for i in timed_idx:
        frame, prev = methods.model_inputs(ds, int(i), CFG, past=recon.cfg.past_frames)
        c, p = recon.prepare(frame), recon.prepare(prev)
        _, sec = bench.timed(recon.reconstruct, c, p, setting, seeding.torch_generator(SEED, f"distilled/{i}"),
                             points=CFG.data.points_out)
        secs.append(sec)
    timing[name] = {"ms_median": 1e3 * float(np.median(secs)), "ms_all": [1e3 * s for s in secs],
                    "steps": int(steps), "guidance": float(w), "evaluations": evals}
    print(f"{name}: {timing[name]['ms_median']:.0f} ms per frame ({evals} network evaluation(s))")

# %%
fig, axes = plt.subplots(1, 3, figsize=(15, 4), layout="constrained")
colours = {"study": "k", "fast": "tab:blue", "one step": "tab:grey", "distilled": "tab:red",
           "distilled, every start": "tab:orange"}
for ax, fam in zip(axes[:2], FAMILIES):
    for name in SAMPLERS:
        for kind, marker in (("frames", "o"), ("sparse", "s")):
            case = f"{fam}/test/{kind}"
            ax.scatter(timing[name]["ms_median"], results[case][name]["cd_mean"], c=colours[name], marker=marker,
                       label=f"{name}, {SPARSE if kind == 'sparse' else CFG.data.points_per_frame:,} returns")
    ax.set(xscale="log", xlabel="ms per frame (one core, UR validation frames)", ylabel="test CD (m)",
           title=f"{FAMILIES[fam]} test frames")
axes[0].legend(fontsize=7)
for fam in FAMILIES:
    v = runs[fam]["validation"]
    axes[2].plot([x["step"] for x in v], [x["score"] for x in v], "o-", label=FAMILIES[fam])
axes[2].set(xlabel="distillation step", ylabel="validation CD (m), one step", title="distillation (step 0: teacher's weights)")
axes[2].legend()
figures.save_figure(fig, "distilled_sampler", {"results": results, "paired": paired, "timing": timing, "runs": runs,
                                               "samplers": {n: {"args": a, "evaluations": e} for n, (a, e) in SAMPLERS.items()},
                                               "frames_timed": timed_idx}, CFG)
plt.show()

# %%
rows = []
for case in results:
    for name in SAMPLERS:
        p = paired.get(f"{case}: {name} - study")
        rows.append([f"{case} {name}", f"{results[case][name]['cd_mean']:.4f}", f"{results[case][name]['fscore_mean']:.3f}",
                     "-" if p is None else f"{100 * p['rel']:+.2f} % ({100 * p['rel_ci90'][0]:+.2f} .. {100 * p['rel_ci90'][1]:+.2f})",
                     f"{timing[name]['ms_median']:.0f}", str(SAMPLERS[name][1])])
fig = plots.table_figure(rows, ["set / split / returns, sampler", "CD (m)", "FS-0.5", "CD vs study (90 % CI)",
                                "ms / frame", "evaluations"],
                         title=f"The distilled sampler ({CFG.preset} preset, one core)", col_width=1.9)
figures.save_figure(fig, "distilled_sampler_table", {"rows": rows}, CFG)
plt.show()

# %% [markdown]
# ## Check: the claim, and whether every sampler ran
# The asserts check only that every sampler scored every frame with finite numbers.

# %%
verdicts = {}
for fam in FAMILIES:
    for split, density, kind in cases[:3]:   # the study's output (merged); "generated" is a diagnostic
        case = f"{fam}/{split}/{kind}"
        verdicts[f"{case}: distilled within {100 * MARGIN:g} % of the study sampler's CD (90 % CI upper end)"] = bool(
            paired[f"{case}: distilled - study"]["rel_ci90"][1] <= MARGIN)
speedup = timing["study"]["ms_median"] / timing["distilled"]["ms_median"]
claim_holds = all(verdicts.values())
print("claims hold" if claim_holds else "NOT ALL CLAIMS HOLD" + (" (quick preset)" if QUICK else ""))
for k, v in verdicts.items():
    print(f"  {'holds' if v else 'FAILS'}: {k}")
print(f"distilled {timing['distilled']['ms_median']:.0f} ms against the study sampler's "
      f"{timing['study']['ms_median']:.0f} ms per frame: {speedup:.1f}x")
figures.save_numbers("distilled_sampler_claims", {"claim_holds": claim_holds, "verdicts": verdicts, "paired": paired,
                                                  "margin": MARGIN, "speedup": speedup,
                                                  "ms_per_frame": {n: t["ms_median"] for n, t in timing.items()}}, CFG)
assert all(np.isfinite(r["cd_mean"]) for case in results.values() for r in case.values())
assert all(len(results[c][n]["cd_m"]) == len(results[c]["study"]["cd_m"]) for c in results for n in SAMPLERS)

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
claims.show_verdict("distilled_sampler")
figures.provenance(CFG)["packages"]
