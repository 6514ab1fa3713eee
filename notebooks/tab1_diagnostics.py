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
# # Table I, beyond the paper: the settings behind the reconstructions, and what limits them
#
# **Reproduces:** nothing of the paper directly; this notebook holds the diagnostics behind Table I
# (`tab1_reconstruction`): how the model does at other input densities (1,000 returns, the
# dataset's 4,000, the whole ping), the sampling settings chosen on validation frames (where the
# reverse process starts, what it returns, the added points' depth), Grad-PU's descent step, what
# one network call can undo at each diffusion step, and the RMTerrain-like models pre-trained on
# URTerrain-like frames.
#
# **Claim checked:** (beyond the paper) Ours beats its own gated input on every frame at every
# density; (sanity) the network's one-step denoising beats doing nothing at every step the sampler
# calls; with URTerrain-like pre-training, Ours (paper) beats LiDiff on RMTerrain-like frames.
#
# **Deviations from the paper:** as in `tab1_reconstruction` (CPU sizes, 10 solver steps, w = 4).
# Every choice here is made on the validation split; test frames are scored only for the
# density table and the pre-trained models, once.
#
# **Outputs:** `tab1_diagnostics_density`, `tab1_diagnostics_gradpu_step.json`,
# `tab1_diagnostics_start` and `tab1_diagnostics_surface` (the sampling settings on validation
# frames), `tab1_diagnostics_denoising`, `tab1_diagnostics_pretraining`, the claims JSON.
#
# **Runtime:** quick about 1 min; full about 15 min the first time on one core (72
# validation-frame runs of the reverse process for the sampling settings, the density table, the
# pre-trained models), a few minutes afterwards (cached reconstructions). It reads Table I's
# cached RMTerrain-like reconstructions, so it runs after `tab1_reconstruction`.

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
GRADPU_ETAS: tuple = (0.0, 0.01, 0.05)  # Grad-PU descent steps eta tried on validation frames (0: the interpolation alone)
DENOISE_TS: list = [5, 20, 50, 100, 200, 400, 700, 900]  # diffusion steps t of the one-step denoising diagnostic
LOW_DENSITY: int = 0  # the sparse input of the density table (returns per frame); 0: a quarter of the preset's

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("tab1_diagnostics");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils.recon import checkpoint, methods, metrics
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, plots, stats

CFG = config.preset_for(QUICK, SEED)
FAMILIES = {"ur": "URTerrain", "rm": "RMTerrain"}
LABELS = methods.LABELS
TABLE_I = ["raw", "gated", "mid_i_raw", "mid_i", "gp", "x_t", "gradpu", "pointr", "pudm", "lidiff", "ours_paper", "ours",
           "gt_clean"]  # Table I's rows (tab1_reconstruction)

# %% [markdown]
# ## Any density in: 1,000 returns, the dataset's 4,000, the whole ping
# A sonar frame may hold any number of returns. Every third URTerrain-like test frame is given to
# each method thinned to 1,000 returns (`LOW_DENSITY`), as the dataset holds it (4,000 drawn from the ping), and as
# the whole ping (every return the simulator gave, about 16,000; `studyutils.sim.pings`). The
# output size stays r x N = 20,000 and the ground truth the same. The question a user asks: does
# the reconstruction improve on its own gated input at every density, frame by frame?

# %%
DENSITIES = [LOW_DENSITY or max(CFG.data.points_per_frame // 4, 50), None, "ping"]
DENSITY_NAMES = {str(DENSITIES[0]): f"{DENSITIES[0]:,} returns", "None": f"{CFG.data.points_per_frame:,} (dataset)",
                 "ping": "whole ping"}
ds_ur = dsm.build_dataset(CFG, "ur", progress=False)
den_idx = ds_ur.indices("test")[::3]
den_methods = [m for m in ("raw", "gated", "mid_i", "gp", "lidiff", "ours") if methods.available(m, CFG, "ur")]
density = {}
for d in DENSITIES:
    density[str(d)] = {m: methods.evaluate(m, ds_ur, den_idx, CFG, train_family="ur", seed=SEED, density=d)
                       for m in den_methods}
    n_in = np.mean([len(methods.input_frames(ds_ur, int(i), CFG, d, SEED)[0]) for i in den_idx])
    density[str(d)]["n_in"] = float(n_in)
    print(f"{DENSITY_NAMES[str(d)]:>18s} (mean {n_in:,.0f} in): " + "  ".join(
        f"{LABELS[m]} {density[str(d)][m]['cd_mean']:.3f}/{density[str(d)][m]['fscore_mean']:.3f}" for m in den_methods))
beats_input = {}
for d in density:
    if "ours" in density[d]:
        diff = np.array(density[d]["ours"]["cd_m"]) - np.array(density[d]["gated"]["cd_m"])
        beats_input[d] = {"frames_better": int((diff < 0).sum()), "frames": int(len(diff)),
                          "mean_cd_change_m": float(diff.mean())}
rows_d = [[DENSITY_NAMES[d] + f" ({density[d]['n_in']:,.0f})"] + [f"{density[d][m]['cd_mean']:.3f} / {density[d][m]['fscore_mean']:.3f}"
                                                               for m in den_methods] for d in density]
fig = plots.table_figure(rows_d, ["input (mean points)"] + [LABELS[m] + " CD / FS" for m in den_methods],
                         title=f"URTerrain-like, {len(den_idx)} test frames: CD (m) / FS-0.5 by input density",
                         col_width=1.5)
figures.save_figure(fig, "tab1_diagnostics_density", {"frames": [int(i) for i in den_idx], "methods": den_methods,
                                                         "density": density, "ours_vs_gated_input": beats_input}, CFG)
for d, b in beats_input.items():
    print(f"{DENSITY_NAMES[d]:>18s}: ours beats its gated input on {b['frames_better']} of {b['frames']} frames "
          f"(mean CD change {b['mean_cd_change_m']:+.3f} m)")

# %% [markdown]
# ## Grad-PU's descent step, on the validation split
# Table I runs Grad-PU as specified: 10 steps of x <- x - eta grad d(x) with eta = 0.05 (in patch
# units) after the midpoint interpolation. Here the same URTerrain-like checkpoint runs on every
# third validation frame with the steps of `GRADPU_ETAS`; eta = 0 is the interpolation alone.

# %%
from studyutils.recon import gate, gradpu, upsamplers

val_idx = ds_ur.indices("val")[::3]
eta_sweep, ETAS = {}, GRADPU_ETAS
if methods.available("gradpu", CFG, "ur"):
    gp_net, _, _ = upsamplers.load(methods.checkpoint_path("gradpu", CFG, "ur"), expect=CFG)
else:
    print(f"Grad-PU not run: no checkpoint ur_gradpu_{CFG.preset}.pt")
    ETAS = ()
for eta in ETAS:
    cds = []
    for i in val_idx:
        frame = ds_ur.points[i].astype(np.float64)
        out = gradpu.reconstruct(gp_net, frame[gate.outlier_gate(frame, CFG.model.gate_m)],
                                 CFG.data.points_out, eta=eta)
        cds.append(metrics.evaluate(out, ds_ur.gt[i])["cd_m"])
    eta_sweep[eta] = float(np.mean(cds))
    print(f"eta = {eta:4.2f}: CD {eta_sweep[eta]:.4f} m on {len(val_idx)} validation frames")
figures.save_numbers("tab1_diagnostics_gradpu_step", {"eta_cd_m": eta_sweep, "frames": [int(i) for i in val_idx]}, CFG)

# %% [markdown]
# ## Where the reverse process starts and what it returns, on the validation split
# Three sampling settings need no retraining, so validation frames choose them (the preset's
# choice, `ModelConfig.start`, `merge`, `surface_k` and `surface_weight`, is checked here): the
# replicas the reverse process starts from are spread either by **count** (each input point
# replicated equally, the first release) or by **area** (in proportion to the part of the
# footprint each point stands for, so an isolated return in a gap gets more replicas); and the
# output is either the generated points alone (**none**) or keeps the measured (gated) points and
# adds the generated points that lie farthest from them (**far**), or farthest among those inside
# the measured footprint's convex hull first (**hull**: the farthest include points that strayed
# past the swath's edges). Every fourth validation frame of each dataset, ours, at the dataset's
# 4,000 returns and (URTerrain-like) the whole ping. The reverse process runs once per start
# (merge "none", cached); every merge is then applied to those generated points with
# `gate.keep_measured`, the function `reconstruct` calls, on the measured points `reconstruct`
# keeps: the gated frame with the model's past frames joined (`recon.validation`; the cache
# holds float32, so the scores equal the pipeline's to about 1e-6 m). Where that condition holds
# more returns than the output size (the whole ping with its past frames), a merge returns an
# even subset of the measurements whatever the start, so those settings tie.

# %%
from studyutils.recon import validation

START_SETTINGS = [("count", "none"), ("count", "hull"), ("area", "none"), ("area", "far"), ("area", "hull")]
VAL_CASES = [(fam, d) for fam in FAMILIES if methods.available("ours", CFG, fam)
             for d in ([None, "ping"] if fam == "ur" else [None])]
val_sets = {fam: (ds_v := dsm.build_dataset(CFG, fam, progress=False), [int(i) for i in ds_v.indices("val")[::4]])
            for fam in {f for f, _ in VAL_CASES}}


def merged(fam, d, start, merge, surface=(0, 0.0), method="ours"):
    """Validation reconstructions of one setting (`recon.validation.setting_reconstructions`)."""
    ds_v, v_idx = val_sets[fam]
    return validation.setting_reconstructions(method, ds_v, v_idx, CFG, fam, start, merge, surface, SEED, d)


def scored(fam, clouds):
    ds_v, v_idx = val_sets[fam]
    return validation.setting_scores(clouds, ds_v, v_idx)


start_val = {}
for fam, d in VAL_CASES:
    for st, merge in START_SETTINGS:
        start_val[f"{fam}/{d}/{st}/{merge}"] = scored(fam, merged(fam, d, st, merge))
rows_v = [[k.replace("/None/", " / 4,000 / ").replace("/ping/", " / whole ping / ").replace("/", " / "),
           f"{v['cd_mean']:.4f}", f"{v['accuracy_mean']:.3f} / {v['completeness_mean']:.3f}", f"{v['fscore_mean']:.4f}"]
          for k, v in start_val.items()]
preset_key = f"{CFG.model.start}/{CFG.model.merge}"
best_per_case = {}
for case in {k.rsplit("/", 2)[0] for k in start_val}:
    cands = {k.split("/", 2)[2]: v["cd_mean"] for k, v in start_val.items() if k.startswith(case + "/")}
    tied = sorted(k for k, v in cands.items() if v <= min(cands.values()) + 1e-9)  # equal outputs score equal
    best_per_case[case] = {"best": preset_key if preset_key in tied else tied[0], "tied": tied, "preset": preset_key,
                           "preset_cd_m": cands[preset_key], "best_cd_m": min(cands.values())}
    print(f"{case:10s} lowest validation CD: {best_per_case[case]['best']:16s} ({best_per_case[case]['best_cd_m']:.4f} m"
          + (f", tied with {', '.join(t for t in tied if t != best_per_case[case]['best'])}" if len(tied) > 1 else "")
          + f"); the preset's {preset_key}: {cands[preset_key]:.4f} m")
if rows_v:
    fig = plots.table_figure(rows_v, ["dataset / input / start / merge", "CD (m)", "acc / comp", "FS-0.5"],
                             title="ours on validation frames: start spread and merge (the preset: "
                                   f"{preset_key})", col_width=2.2)
    figures.save_figure(fig, "tab1_diagnostics_start", {"settings": start_val, "choice": best_per_case}, CFG)

# %% [markdown]
# ## The added points' depth: generated, or blended with the local measured surface
# A generated point is one sample: its depth carries the sampler's spread. The plane through its
# k nearest gated returns is a second, independent estimate of the same depth, and a blend of
# the two can lie closer to the seabed than either (FS-0.5 weighs precision, which is where ours
# lost to Grad-PU in the first version of this table). With the preset's start and merge, the
# blend `z <- (1 - w) z + w z_plane` for k in 4 / 6 / 8 / 12 and w in 0.5 / 0.75 / 1, and
# k = 0 (the generated depth as it is). The setting with the lowest CD relative to k = 0,
# averaged over the validation cases, is the choice; the preset's (`surface_k`,
# `surface_weight`) is checked against it. The same blend on the start x_T (replicas plus unit
# noise, no reverse process) shows what the reverse process adds beyond where it starts.
#
# The settings were chosen one after the other: the blend (6 / 0.75) first at w = 6,
# then the guidance re-chosen (w = 4, `python -m studyutils validate`) with that blend. At w = 4
# the grid below may prefer a neighbouring blend; the margin is printed in
# metres, and the preset keeps its blend while that margin is below a millimetre (a new blend
# changes every reconstruction of every notebook).

# %%
SURFACES = [(0, 0.0)] + [(k, w) for k in (4, 6, 8, 12) for w in (0.5, 0.75, 1.0)]
preset_surface = (CFG.model.surface_k, CFG.model.surface_weight)
if preset_surface[0] and preset_surface not in SURFACES:
    SURFACES.append(preset_surface)
surface_val = {f"{fam}/{d}": {f"{k}/{w:g}": scored(fam, merged(fam, d, CFG.model.start, CFG.model.merge, (k, w)))
                              for k, w in SURFACES} for fam, d in VAL_CASES}
ratio = {s: float(np.mean([surface_val[c][s]["cd_mean"] / surface_val[c]["0/0"]["cd_mean"] for c in surface_val]))
         for s in surface_val[next(iter(surface_val))]} if surface_val else {}
surface_choice = min(ratio, key=ratio.get) if ratio else None
preset_s = f"{preset_surface[0]}/{preset_surface[1]:g}" if preset_surface[0] else "0/0"
xt_val = {c: scored(c.split("/")[0], merged(c.split("/")[0], None if c.endswith("None") else "ping", CFG.model.start,
                                               CFG.model.merge, preset_surface, method="x_t")) for c in surface_val}
if ratio:
    margin_m = float(np.mean([surface_val[c][preset_s]["cd_mean"] - surface_val[c][surface_choice]["cd_mean"]
                              for c in surface_val]))
    print(f"lowest mean CD ratio to k = 0: {surface_choice} ({ratio[surface_choice]:.4f}); the preset's {preset_s}: "
          f"{ratio[preset_s]:.4f}" + ("" if surface_choice == preset_s else
                                      f"   PRESET IS NOT THE VALIDATION CHOICE (the choice is {margin_m:.4f} m lower "
                                      "in mean CD over the cases)"))
    for c in surface_val:
        a, b, x = surface_val[c]["0/0"], surface_val[c][preset_s], xt_val[c]
        print(f"{c:8s} generated depth: CD {a['cd_mean']:.4f} FS {a['fscore_mean']:.4f} P {a['precision_mean']:.4f}   "
              f"blend {preset_s}: CD {b['cd_mean']:.4f} FS {b['fscore_mean']:.4f} P {b['precision_mean']:.4f}   "
              f"x_T + the same blend: CD {x['cd_mean']:.4f} FS {x['fscore_mean']:.4f}")
    case_names = {c: c.replace("/None", " 4,000").replace("/ping", " ping") for c in surface_val}
    rows_s = [[("k = 0 (generated)" if s == "0/0" else f"k = {s.split('/')[0]}, w = {s.split('/')[1]}")]
              + [f"{surface_val[c][s]['cd_mean']:.4f} / {surface_val[c][s]['fscore_mean']:.4f}" for c in surface_val]
              + [f"{ratio[s]:.4f}"] for s in ratio]
    rows_s.append([f"x_T + k = {preset_surface[0]}, w = {preset_surface[1]:g}"]
                  + [f"{xt_val[c]['cd_mean']:.4f} / {xt_val[c]['fscore_mean']:.4f}" for c in surface_val] + ["-"])
    fig = plots.table_figure(rows_s, ["added depth"] + [f"{case_names[c]} CD / FS" for c in surface_val]
                             + ["CD / CD(k=0)"], title=f"ours on validation frames: the added points' depth "
                             f"(choice {surface_choice}, preset {preset_s})", col_width=2.0)
    figures.save_figure(fig, "tab1_diagnostics_surface",
                        {"settings": surface_val, "cd_ratio_to_generated": ratio, "choice": surface_choice,
                         "preset": preset_s, "choice_below_preset_m": margin_m, "x_t_with_preset_blend": xt_val}, CFG)

# %% [markdown]
# ## What one network call can undo, step by step (validation frames)
# For three URTerrain-like validation frames, the ground truth is noised to step t with each
# model's own forward process and denoised by one network call. The plot divides the error of
# that one-step estimate of the clean points by the error of doing nothing (x0 = x_t), averaged
# over the frames: below 1 the network removes noise at step t; at sqrt(2) its output is as good
# as unit noise independent of the true one. The first release's networks (voxel-only head,
# LiDiff's std regulariser) sat at 1.2-1.45 below t of about 100, so the last solver steps added
# noise (docs/decisions.md, "No noise regulariser on the CPU presets"); the point branch and the plain MSE loss are meant to bring every t
# below 1 (the target, checked below).
#
# The dashed line is a yardstick for what can be undone at all: each point's depth predicted by the
# least-squares plane through its 16 nearest *noisy* neighbours, its implied normal noise scaled
# by the best factor fitted on the truth (so optimistic), the (x, y) noise of a surface sample left
# as it is (`diagnostics.local_plane_bound`). Where it sits at 1, the noise is smaller than the
# seabed's own relief between neighbouring ground-truth points, and nothing local is left to
# remove; a network's ratio above 1 there means it adds noise. Which steps a sampler evaluates
# is printed below it (for the study's step count, the fast 3 and 50), and the grey band marks the
# steps the study's sampler never calls. The steps t of the plot are `DENOISE_TS`.

# %%
from studyutils.recon import diagnostics

val_all = ds_ur.indices("val")
diag_frames = [int(i) for i in val_all[:: max(1, len(val_all) // 3)][:3]]
TS = DENOISE_TS
denoise = {}
fig, ax = plt.subplots(figsize=(7, 3.8), layout="constrained")
for m in [m for m in ("lidiff", "ours", "pudm") if methods.available(m, CFG, "ur")]:
    recon, _, _ = checkpoint.load_checkpoint(methods.checkpoint_path(m, CFG, "ur"))
    per_frame = []
    for i0 in diag_frames:
        cond = recon.prepare(ds_ur.points[i0].astype(float))
        prev = recon.prepare(ds_ur.previous_in_frame(i0).astype(float))
        per_frame.append(diagnostics.denoising_error(recon, cond, prev, ds_ur.gt[i0].astype(float), TS, seed=SEED))
    denoise[m] = [{"t": t, "ratio": float(np.mean([f[k]["ratio"] for f in per_frame])),
                   "ratio_per_frame": [f[k]["ratio"] for f in per_frame]} for k, t in enumerate(TS)]
    ax.semilogx(TS, [r["ratio"] for r in denoise[m]], "o-", label=LABELS[m])
    print(LABELS[m], " ".join(f"t={r['t']}: {r['ratio']:.2f}" for r in denoise[m]))
sigma_t = diagnostics.noise_m(CFG.model, TS)
bound_per_frame = [diagnostics.local_plane_bound(ds_ur.gt[i0].astype(float), sigma_t, k=16, seed=SEED)
                   for i0 in diag_frames]
bound = [{"t": t, "sigma_m": sigma_t[k], "ratio": float(np.mean([f[k]["ratio"] for f in bound_per_frame])),
          "ratio_per_frame": [f[k]["ratio"] for f in bound_per_frame]} for k, t in enumerate(TS)]
ax.semilogx(TS, [r["ratio"] for r in bound], "k--", lw=1.2, label="local plane, best scale (yardstick)")
print("yardstick", " ".join(f"t={r['t']} (sigma {100 * r['sigma_m']:.1f} cm): {r['ratio']:.3f}" for r in bound))
visited = {n: diagnostics.solver_timesteps(CFG.model, n) for n in sorted({3, CFG.model.sample_steps, 50})}
for n, ts_n in visited.items():
    print(f"{n} solver steps call the network at t = {ts_n if n <= 20 else f'{ts_n[:3]} ... {ts_n[-3:]}'}")
ax.axhline(1.0, color="k", lw=0.8)
ax.axhline(np.sqrt(2), color="0.5", lw=0.8, ls="--")
ax.axvspan(min(TS) * 0.8, min(visited[CFG.model.sample_steps]), color="0.9", zorder=0,
           label=f"never called by the study's {CFG.model.sample_steps} steps")
ax.set(xlabel="diffusion step t", ylabel="one-step x0 error / error of x0 = x_t",
       title=f"URTerrain-like validation frames {diag_frames}: below 1 the network removes noise")
ax.legend(fontsize=8)
figures.save_figure(fig, "tab1_diagnostics_denoising", {"frames": diag_frames, "denoising": denoise,
                                                           "local_plane_bound": bound, "solver_steps_t": visited,
                                                           "study_steps": CFG.model.sample_steps}, CFG)

# %% [markdown]
# ## Beyond the paper: pre-trained on URTerrain-like, fine-tuned on RMTerrain-like
# The RMTerrain-like split has fewer training frames than URTerrain-like (printed below), and
# its models' runs stopped on validation; if the URTerrain-trained models, never shown an
# RMTerrain-like frame, score as well on RMTerrain-like validation frames as the RMTerrain-trained
# ones (printed below), what the RMTerrain-like models lack is data, not steps. So the
# URTerrain-like checkpoint of each method, trained on with the RMTerrain-like training frames
# (tag `ftur`: `scripts/train_checkpoints.sh pretrained`; the same recipe for both methods: the
# lr at its floor, 1e-4, where the URTerrain runs ended; validation every 500 steps from step 0,
# so the starting weights compete for the export). The paper trains each dataset from scratch, so
# Table I (`tab1_reconstruction`) keeps that protocol; this section asks whether the paper's attention (Ours
# (paper), `PRE`; the fine-tuned checkpoints are of that model) pays on RMTerrain-like once the
# model has seen enough terrain. The validation scores say which
# training a user should take for RMTerrain-like frames; the test frames score all three once.

# %%
pre = {}
PRE = "ours_paper"  # the model the fine-tuning recipe starts from
fam = "rm"
ds = dsm.build_dataset(CFG, fam, progress=False)
n_train = {f: len(dsm.build_dataset(CFG, f, progress=False).indices("train")) for f in FAMILIES}
print("training frames: " + ", ".join(f"{FAMILIES[f]}-like {n}" for f, n in n_train.items()))
settings = {"RM-trained (Table I)": ("rm", ""), "UR-trained": ("ur", ""), "UR-trained, RM fine-tuned": ("rm", "ftur")}
val_frames = methods.validation_frames(ds, CFG.train.validate_frames)
for m in (PRE, "lidiff"):
    if not methods.available(m, CFG, train_family="rm") or not methods.available(m, CFG, train_family="rm", tag="ftur"):
        print(f"{fam}: no fine-tuned {LABELS[m]} (rm_{m}_{CFG.preset}_ftur.pt) at the {CFG.preset} preset")
        continue
    for name, (train_fam, tag) in settings.items():
        path = methods.checkpoint_path(m, CFG, train_fam, tag)
        val = methods.evaluate(m, ds, val_frames, CFG, train_family=train_fam, seed=0, tag=tag)["cd_mean"]  # cached
        r = methods.evaluate(m, ds, ds.indices("test"), CFG, train_family=train_fam, seed=SEED, tag=tag,
                             progress=True)  # the RM-trained: Table I's row, cached
        info = checkpoint.checkpoint_meta(path)
        pre[m, name] = {"checkpoint": info["file"], "steps": info["steps"], "train_min": info["train_min"],
                        "validation_cd_m": val, "cd_m": r["cd_m"], "fscore": r["fscore"],
                        "cd_mean": r["cd_mean"], "fscore_mean": r["fscore_mean"],
                        "init": info["init"]}
        print(f"{fam}: {LABELS[m]:7s} {name:26s} validation CD {val:.4f}   test CD {r['cd_mean']:.4f} / FS "
              f"{r['fscore_mean']:.4f}   ({info['file']}, {info['steps']} steps)")
        if info["validation"] and tag:
            print(f"    its fine-tuning's validation curve (step: CD): "
                  + ", ".join(f"{v['step']}: {v['score']:.4f}" for v in info["validation"])
                  + f"; exported step {info['steps']} of {info['run_steps']}")
pre_pair = {}
for name in settings:
    if (PRE, name) in pre and ("lidiff", name) in pre:
        a, b = pre[PRE, name], pre["lidiff", name]
        d = stats.paired_bootstrap(a["cd_m"], b["cd_m"], np.random.default_rng(SEED))
        pre_pair[name] = {"cd_diff_m": d[0], "cd_ci90_m": [d[1], d[2]], "fs_diff": a["fscore_mean"] - b["fscore_mean"],
                          "validation_diff_m": a["validation_cd_m"] - b["validation_cd_m"]}
        print(f"{fam}: {name:26s} Ours (paper) - LiDiff: test CD {d[0]:+.4f} m (90 % CI {d[1]:+.4f} .. {d[2]:+.4f}), FS "
              f"{pre_pair[name]['fs_diff']:+.4f}; validation CD {pre_pair[name]['validation_diff_m']:+.4f} m")
if pre:
    chosen = {m: min((k for k in pre if k[0] == m), key=lambda k: pre[k]["validation_cd_m"])[1]
              for m in (PRE, "lidiff") if any(k[0] == m for k in pre)}
    print("chosen on validation: " + ", ".join(f"{LABELS[m]} {c}" for m, c in chosen.items()))
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.6), layout="constrained")
    for m, colour in ((PRE, "C0"), ("lidiff", "C1")):
        v = pre.get((m, "UR-trained, RM fine-tuned"))
        if v is None:
            continue
        rows_v = checkpoint.checkpoint_meta(methods.checkpoint_path(m, CFG, "rm", "ftur"))["validation"]
        axes[0].plot([r["step"] for r in rows_v], [r["score"] for r in rows_v], "o-", ms=3, color=colour,
                     label=f"{LABELS[m]} fine-tuned (step 0: the UR-trained model)")
        axes[0].axhline(pre[m, "RM-trained (Table I)"]["validation_cd_m"], color=colour, ls="--", lw=1,
                        label=f"{LABELS[m]} RM-trained (Table I)")
    axes[0].set(xlabel="fine-tuning step", ylabel="validation CD (m)", title="RMTerrain-like validation frames")
    axes[0].legend(fontsize=7)
    x = np.arange(len(settings))
    for k, (m, colour) in enumerate(((PRE, "C0"), ("lidiff", "C1"))):
        got = [pre.get((m, name)) for name in settings]
        axes[1].bar(x + (k - 0.5) * 0.38, [g["cd_mean"] if g else np.nan for g in got], 0.38, color=colour,
                    label=LABELS[m])
    lo, hi = min(v["cd_mean"] for v in pre.values()), max(v["cd_mean"] for v in pre.values())
    for (m, name), v in pre.items():
        k, j = (PRE, "lidiff").index(m), list(settings).index(name)
        axes[1].text(j + (k - 0.5) * 0.38, v["cd_mean"], f"{v['cd_mean']:.4f}" + (" *" if chosen.get(m) == name else ""),
                     ha="center", va="bottom", fontsize=7)
    axes[1].set(xticks=x, xticklabels=list(settings), ylabel="test CD (m)", ylim=(lo - 2 * (hi - lo) - 0.002, hi + 0.4 * (hi - lo) + 0.001),
                title="RMTerrain-like test frames (* chosen on validation)")
    axes[1].legend(fontsize=8)
    figures.save_figure(fig, "tab1_diagnostics_pretraining",
                        {"training_frames": n_train, "runs": {f"{m}/{name}": v for (m, name), v in pre.items()},
                         "ours_paper_minus_lidiff": pre_pair, "chosen_on_validation": chosen}, CFG)

# %% [markdown]
# ## Check
# The verdicts of the diagnostics, printed and stored in `tab1_diagnostics_claims.json` (a failed
# one is flagged CLAIM NOT REPRODUCED, never hidden): Ours beats its own gated input on every
# frame at every density of the density table; its one-step denoising ratio stays below 1 at every
# step t (and at every t the study's sampler calls); pre-trained on URTerrain-like frames and
# fine-tuned, Ours (paper) beats LiDiff fine-tuned alike on the RMTerrain-like test frames (CD with
# its paired 90 % interval below 0, and FS), and is the best of every method there. The asserts
# check what the tables need to mean anything: every method of the density table scored on every
# frame at every density. In quick mode the checkpoints are 40-step toys, so only the asserts
# matter there.

# %%
verdicts = {}
ft = pre_pair.get("UR-trained, RM fine-tuned")  # (beyond the paper) with UR pre-training, does the attention pay on RM?
verdicts["rm: (beyond the paper) pre-trained on URTerrain and fine-tuned, Ours (paper) beats LiDiff (CD, paired CI below 0, and FS)"] = (
    bool(ft["cd_ci90_m"][1] < 0 and ft["fs_diff"] > 0) if ft else "not checked (no fine-tuned checkpoints)")
if ft:  # against every Table I method on the RMTerrain-like test frames (cached)
    others = {m: methods.evaluate(m, ds, ds.indices("test"), CFG, train_family="rm", seed=SEED)
              for m in TABLE_I if m not in (PRE, "lidiff", "gt_clean") and methods.available(m, CFG, "rm")}
    others["lidiff fine-tuned"] = pre["lidiff", "UR-trained, RM fine-tuned"]  # beside Table I's LiDiff
    o = pre[PRE, "UR-trained, RM fine-tuned"]
    verdicts["rm: (beyond the paper) pre-trained on URTerrain and fine-tuned, Ours (paper) best of every method (CD and FS)"] = bool(
        o["cd_mean"] < min(v["cd_mean"] for v in others.values()) and o["fscore_mean"] > max(v["fscore_mean"] for v in others.values()))
else:
    verdicts["rm: (beyond the paper) pre-trained on URTerrain and fine-tuned, Ours (paper) best of every method (CD and FS)"] = (
        "not checked (no fine-tuned checkpoints)")
if "ours" in denoise:  # (sanity, a target) the network removes noise at every step
    verdicts["ur: (sanity) ours' one-step denoising ratio below 1 at every t (validation)"] = bool(
        max(r["ratio"] for r in denoise["ours"]) < 1.0)
    called = [r for r in denoise["ours"] if r["t"] >= min(visited[CFG.model.sample_steps])]
    verdicts["ur: (sanity) ours' one-step denoising ratio below 1 at every t the study's sampler calls"] = bool(
        max(r["ratio"] for r in called) < 1.0)
if beats_input:  # (beyond the paper) a reconstruction must never be worse than its own input
    verdicts["ur: (beyond the paper) ours beats its gated input on every frame at every density"] = bool(
        all(b["frames_better"] == b["frames"] for b in beats_input.values()))
for k, v in verdicts.items():
    print(f"{k:55s} {v}{'' if v is not False else '   <- CLAIM NOT REPRODUCED'}")
figures.save_numbers("tab1_diagnostics_claims", {"verdicts": verdicts, "ours_vs_gated_input": beats_input,
                                                 "pretrained_ours_minus_lidiff": pre_pair}, CFG)
assert all(len(density[d][m]["cd_m"]) == len(den_idx) for d in density for m in den_methods)
assert all(np.isfinite(density[d][m]["cd_m"]).all() for d in density for m in den_methods)

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("tab1_diagnostics")
figures.provenance(CFG)["packages"]
