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
# # Fig. 2: local diffusion with spatial-temporal attention, step by step
#
# **Reproduces:** the method figure of the paper (Fig. 2, Sec. IV) as a teaching walkthrough on
# one validation frame of the URTerrain-like dataset, with the paper's model as trained here
# (`ours_paper`; the study's Ours is the same network with past frames joined to its condition,
# `temporal_context`): the local forward process (eq. 2), the denoising trajectory (eq. 3), what
# the temporal (eq. 4) and spatial (eq. 5) attention look at, and the effect of the guidance
# weight (eq. 6). Also the training curve of that checkpoint.
#
# **Claim checked:** the reverse process turns the replicated sparse frame plus unit noise into a
# reconstruction that is closer to the ground truth than the sparse input (CD, paper eq. 11).
#
# **Deviations from the paper:** CPU sizes (full preset: N = 4,000 input points, 20,000 output
# points, the paper's real-world density; widths 16-128, 2.9 M parameters, voxel 0.5 m, 10 solver
# steps; the paper: 40,000 points, LiDiff's widths, 50 steps); guidance w = 4, chosen on the validation split (paper: 6). The
# sampler runs DPM-Solver on the VP twin of the local process (docs/model.md, "Sampler: DPM-Solver on the VP twin"). Beyond the
# paper: the whole gated frame conditions the network whatever its size, the start is
# spread evenly over it, a point branch gives each noisy point sub-voxel features, and the noise
# regulariser is off (gamma = 0); the last two sections show these.
#
# **Outputs:** `fig02_local_diffusion_{forward,trajectory,attention,guidance,training,density}.png`,
# each with its `.json`.
#
# **Runtime:** quick about 20 s, full about 2 min (2 cores).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
GUIDANCE_SWEEP: list = []  # guidance weights w of the sweep; []: [1, 2, 4] in quick mode, [1, 2, 3, 4, 6] in full mode
FORWARD_STEPS: list = [0, 250, 500, 750, 999]  # diffusion steps t shown in the forward-process figure
STRIP_HALF_WIDTH_M: float = 5.0  # the side views show the points with |y| below this (m)

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("fig02_local_diffusion");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils.recon import checkpoint, diffusion, metrics
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, seeding

CFG = config.preset_for(QUICK, SEED)
CKPT = checkpoint.shipped_checkpoint("ur", "ours_paper", CFG.preset)
GUIDANCE_SWEEP = GUIDANCE_SWEEP or ([1.0, 2.0, 4.0] if QUICK else [1.0, 2.0, 3.0, 4.0, 6.0])
recon, ckpt_cfg, payload = checkpoint.load_checkpoint(CKPT, expect=CFG, fields=("data.points_per_frame", "data.gt_ratio"))
print(f"{CKPT.name}: variant {ckpt_cfg.model.variant}, {payload['meta']['step']} steps, "
      f"{payload['meta']['train_s'] / 60:.1f} min of training")

# %% [markdown]
# ## One validation frame
# X_i (the sparse frame), X_{i-1} moved into frame i's coordinates with the odometry, and the
# ground truth G_i cropped from the stitched map. The side view (along-track x against depth z)
# of a strip across the swath centre (2 x `STRIP_HALF_WIDTH_M`, 10 m by default) shows the sonar
# noise and the outliers.

# %%
ds = dsm.build_dataset(CFG, "ur", progress=False)
i = int(ds.indices("val")[len(ds.indices("val")) // 2])
x_i, x_prev, g_i = ds.points[i].astype(float), ds.previous_in_frame(i).astype(float), ds.gt[i].astype(float)
cond, prev = recon.prepare(x_i), recon.prepare(x_prev)  # every point that passes the outlier gate
strip = lambda p: p[np.abs(p[:, 1]) < STRIP_HALF_WIDTH_M]  # noqa: E731
print(f"frame {i}: {len(x_i)} input points, {len(g_i)} GT points; the gate kept {len(cond)} of them")

# %% [markdown]
# ## The local forward process (eq. 2)
# Noise is added to each ground-truth point in metres, g_t = g + sqrt(1 - abar_t) eps, with no
# sqrt(abar_t) shrinking: the process is variance exploding and its noise never exceeds 1 m, so
# the network learns offsets at the scene's own scale. Right: the noise scale of the cosine and
# linear schedules, and abar' = 1 / (2 - abar) of the VP twin the solver runs on (abar' never falls
# below 0.5, where the cosine abar reaches 4.9e-5: dividing by sqrt(abar) is the sampler trap).

# %%
sched = recon.schedule
gen = seeding.torch_generator(SEED, "fig02/forward")
steps_shown = FORWARD_STEPS
fig, axes = plt.subplots(1, len(steps_shown) + 1, figsize=(20, 3.6), layout="constrained")
for ax, t in zip(axes, steps_shown):
    s = strip(recon.noised(g_i, t, gen))
    ax.scatter(s[:, 0], -s[:, 2], s=1)
    ax.set(title=f"t = {t}: sigma = {np.sqrt(1 - float(sched.alphas_cumprod[t])):.2f} m", xlabel="x (m)")
axes[0].set_ylabel("height in sensor frame (m)")
cos, lin = diffusion.Schedule("cosine"), diffusion.Schedule("linear")
tt = np.arange(1000)
ax = axes[-1]
ax.plot(tt, np.sqrt(1 - cos.alphas_cumprod), label="sigma_t, cosine")
ax.plot(tt, np.sqrt(1 - lin.alphas_cumprod), label="sigma_t, linear")
ax.plot(tt, cos.alphas_cumprod, "--", label="abar_t, cosine")
ax.plot(tt, 1 / (2 - cos.alphas_cumprod), ":", label="abar'_t (VP twin)")
ax.set(xlabel="t", title="schedules"); ax.legend(fontsize=7)
figures.save_figure(fig, "fig02_local_diffusion_forward", {"frame": i, "abar_T_cosine": float(cos.alphas_cumprod[-1]),
                                           "abar_T_linear": float(lin.alphas_cumprod[-1])}, CFG)

# %% [markdown]
# ## The denoising trajectory (eq. 3)
# X_i (every gated point) is replicated to the output size, spread evenly over the frame (each
# point r times when the frame holds N points; `gate.spread`), and unit noise is added (x_init);
# DPM-Solver++ then removes the noise
# step by step, each step one batched forward pass for the conditional and the unconditional
# branch (eq. 6). The CD to the ground truth after each step:

# %%
trajectory = []
out = recon.reconstruct(cond, prev, generator=seeding.torch_generator(SEED, "fig02/sample"),
                        callback=lambda k, t, x: trajectory.append((k, t, x.numpy().copy())))
cd_traj = [metrics.chamfer_distance(x, g_i) for _, _, x in trajectory]
show = np.unique(np.linspace(0, len(trajectory) - 1, 4).astype(int))
fig, axes = plt.subplots(1, len(show) + 1, figsize=(20, 3.6), layout="constrained")
for ax, k in zip(axes, show):
    s = strip(trajectory[k][2])
    ax.scatter(s[:, 0], -s[:, 2], s=1, label="x_t")
    sg = strip(g_i)
    ax.scatter(sg[:, 0], -sg[:, 2], s=1, c="k", alpha=0.3, label="GT")
    ax.set(title=f"step {trajectory[k][0]} (t = {trajectory[k][1]}): CD {cd_traj[k]:.2f} m", xlabel="x (m)")
axes[0].legend(markerscale=8)
axes[-1].plot([k for k, _, _ in trajectory], cd_traj, "o-")
axes[-1].set(xlabel="solver step", ylabel="CD to GT (m)", title="CD along the trajectory")
cd_in = metrics.evaluate(x_i, g_i)
cd_out = metrics.evaluate(out, g_i)
figures.save_figure(fig, "fig02_local_diffusion_trajectory", {"cd_trajectory_m": cd_traj, "input": cd_in, "output": cd_out}, CFG)
print(f"input  CD {cd_in['cd_m']:.3f} m, F {cd_in['fscore']:.3f}\noutput CD {cd_out['cd_m']:.3f} m, F {cd_out['fscore']:.3f}")

# %% [markdown]
# ## What the attention looks at
# Both attention modules act on the bottleneck voxels (stride 16, 8 m in the full preset). For
# the query voxel nearest the swath centre we plot its attention weights (averaged over heads):
# temporal attention (eq. 4) over the voxels of X_{i-1}, spatial attention (eq. 5) over the
# condition voxels F_c (the library records each module's inputs with a forward hook).

# %%
maps = recon.attention_maps(cond, prev, recon.noised(g_i, 500, gen), 500)
fig, axes = plt.subplots(1, 2, figsize=(14, 4.5), layout="constrained")
attn_numbers = {}
for ax, name in zip(axes, ("temporal", "spatial")):
    if name not in maps:
        ax.set_title(f"{name}: not in this variant"); continue
    kp, w, qp = maps[name]["keys"], maps[name]["weights"], maps[name]["query"]
    sc = ax.scatter(kp[:, 1], kp[:, 0], c=w, s=60, cmap="magma")
    ax.scatter([qp[1]], [qp[0]], marker="*", s=250, c="cyan", label="query voxel")
    ax.set(title=f"{name} attention of one bottleneck voxel (t = 500)", xlabel="y starboard (m)",
           ylabel="x forward (m)"); ax.legend()
    fig.colorbar(sc, ax=ax, label="weight")
    attn_numbers[name] = {"n_keys": int(len(kp)), "max_weight": float(w.max()), "uniform_weight": 1 / len(kp),
                          "entropy": float(-(w * np.log(w + 1e-12)).sum()), "max_entropy": float(np.log(len(kp)))}
figures.save_figure(fig, "fig02_local_diffusion_attention", attn_numbers, CFG)
attn_numbers

# %% [markdown]
# ## The guidance weight (eq. 6)
# eps = eps_u + w (eps_c - eps_u); w = 1 is the purely conditional model. The paper uses w = 6.
# The full preset's w and step count are chosen on the validation split for this model
# (`python -m studyutils validate`, recorded in `data/checkpoints/ur_ours_paper_full.sampling.json`).
# The same frame, the same noise seed, the weights of `GUIDANCE_SWEEP`:

# %%
guid = {}
for w in GUIDANCE_SWEEP:
    o = recon.reconstruct(cond, prev, recon.sampling.updated(guidance=w),
                          generator=seeding.torch_generator(SEED, "fig02/sample"))
    guid[w] = metrics.evaluate(o, g_i)
fig, ax = plt.subplots(figsize=(6, 3.5), layout="constrained")
ax.plot(GUIDANCE_SWEEP, [guid[w]["cd_m"] for w in GUIDANCE_SWEEP], "o-", label="CD (m)")
ax.plot(GUIDANCE_SWEEP, [guid[w]["fscore"] for w in GUIDANCE_SWEEP], "s-", label="F-score")
ax.set(xlabel="guidance weight w", title=f"frame {i}: one frame, one seed"); ax.legend()
figures.save_figure(fig, "fig02_local_diffusion_guidance", {str(w): v for w, v in guid.items()}, CFG)

# %% [markdown]
# ## The shipped checkpoint's training curve

# %%
log = payload["meta"]["log"]
fig, ax = plt.subplots(figsize=(7, 3.5), layout="constrained")
ax.plot([r["step"] for r in log], [r["loss"] for r in log])
ax.set(xlabel="step", ylabel=f"loss (MSE + {ckpt_cfg.model.reg_weight:g} x regulariser)", yscale="log",
       title=f"{CKPT.name}: {payload['meta']['step']} steps, {payload['meta']['train_s'] / 60:.1f} min on 2 cores")
figures.save_figure(fig, "fig02_local_diffusion_training", {"log": log, "checkpoint": CKPT.name}, CFG)

# %% [markdown]
# ## Any density in, and what each point sees below its voxel
# A sonar frame holds any number of returns: 1,000 after heavy thinning, the dataset's 4,000, or a
# whole ping of about 16,000. The model is conditioned on every gated point (the voxel features
# are per-voxel means, so they do not depend on the count) and was trained with the input
# density drawn per step between 1,000 and 4,000 points (`TrainConfig.min_points_per_frame`).
# The output size is a parameter (20,000 here). The start is spread evenly over the seabed, not
# over the input: each gated point gets replicas in proportion to the part of the footprint it
# stands for (the squared distance to its 8th nearest neighbour), so a return alone in a gap
# gets many and a return in the dense nadir few (`ModelConfig.start = "area"`). And the output
# keeps the measurements: every gated point, plus the generated points that lie farthest from
# them inside the footprint, i.e. those that fill the gaps (`ModelConfig.merge = "hull"`; with
# more inputs than outputs an even subset of the inputs). On a whole ping the model so adds what
# the frame lacks instead of replacing returns with its own estimates of them. Last, each added
# point's depth is blended with the least-squares plane through its 6 nearest gated returns
# (`z <- 0.25 z + 0.75 z_plane`, `ModelConfig.surface_k` and `surface_weight`): the generated
# depth is one sample with the sampler's spread, the plane an independent estimate of the same
# depth, and their blend lies closer to the seabed than either; the (x, y) of the added points,
# where the gaps are filled, stay the model's. These settings need no retraining and were
# chosen on validation frames (`tab1_reconstruction`, "Where the reverse process starts" and
# "The added points' depth", which also applies the blend to the start x_T alone).
#
# Below its 0.5 m voxel the U-Net gives every point the same feature. The point branch (an MLP
# per noisy point, SPVConv's point-voxel idea) adds what the voxel cannot see: the point's offset
# inside its voxel and the offsets to its 8 nearest input points, with the timestep embedding;
# its output is added to the voxel feature before the head. And the loss is plain MSE: LiDiff's
# std regulariser forced the unpredictable tangential noise into the normal component
# (docs/decisions.md, "No noise regulariser on the CPU presets"). The same frame at three densities, against its own gated input:

# %%
from studyutils.recon import methods
from studyutils.sim.pings import survey_pings

ping = survey_pings(CFG, "ur")[i]
thin = x_i[seeding.stream(SEED, "fig02/thin").choice(len(x_i), max(len(x_i) // 4, 50), replace=False)]
dens = {}
fig, axes = plt.subplots(1, 3, figsize=(18, 3.6), layout="constrained")
for ax, (name, frame) in zip(axes, [(f"{len(thin):,} returns", thin), (f"{len(x_i):,} (dataset)", x_i),
                                    (f"whole ping ({len(ping):,})", ping)]):
    c = recon.prepare(frame)
    o = recon.reconstruct(c, prev, generator=seeding.torch_generator(SEED, "fig02/density"))
    dens[name] = {"n_in": int(len(frame)), "n_gated": int(len(c)), "gated": metrics.evaluate(c, g_i),
                  "output": metrics.evaluate(o, g_i)}
    sc, so, sg = strip(c), strip(o), strip(g_i)
    ax.scatter(sg[:, 0], -sg[:, 2], s=1, c="k", alpha=0.25, label="GT")
    ax.scatter(so[:, 0], -so[:, 2], s=1, label=f"ours ({len(o):,})")
    ax.scatter(sc[:, 0], -sc[:, 2], s=3, c="r", label=f"gated input ({len(c):,})")
    ax.set(title=f"{name}: CD input {dens[name]['gated']['cd_m']:.2f} -> ours {dens[name]['output']['cd_m']:.2f} m",
           xlabel="x (m)")
axes[0].set_ylabel("height in sensor frame (m)")
axes[0].legend(markerscale=6, fontsize=8)
figures.save_figure(fig, "fig02_local_diffusion_density", dens, CFG)
for name, d in dens.items():
    print(f"{name:>22s}: gated input CD {d['gated']['cd_m']:.3f} (acc {d['gated']['accuracy_m']:.3f}, comp "
          f"{d['gated']['completeness_m']:.3f}) -> ours {d['output']['cd_m']:.3f} (acc {d['output']['accuracy_m']:.3f}, "
          f"comp {d['output']['completeness_m']:.3f})")

# %% [markdown]
# ## Check: the reconstruction is closer to the ground truth than the sparse input
# The input frame has N points; the reconstruction r x N. The paper's claim for Fig. 2 is that the
# local diffusion densifies the frame towards the ground truth (full mode: the shipped checkpoint).
# In quick mode the checkpoint is a 40-step toy that does not denoise yet, so quick mode checks
# only that the pipeline ran end to end: r x N finite points, all within 20 m of the ground truth.

# %%
print(f"{'':12s} {'CD (m)':>8s} {'F-0.5':>8s}")
print(f"{'input':12s} {cd_in['cd_m']:8.3f} {cd_in['fscore']:8.3f}")
print(f"{'ours':12s} {cd_out['cd_m']:8.3f} {cd_out['fscore']:8.3f}")
print(f"first and last step of the trajectory: CD {cd_traj[0]:.3f} -> {cd_traj[-1]:.3f} m")
assert out.shape == (recon.m, 3) and np.isfinite(out).all()
assert all(d["n_gated"] <= d["n_in"] for d in dens.values())
assert metrics.nearest_distances(out, g_i)[0].max() < 20.0, "reconstructed points far outside the frame"
if not QUICK:
    assert cd_traj[-1] < cd_traj[0], "the reverse process did not reduce the distance to the ground truth"
    assert cd_out["cd_m"] < cd_in["cd_m"], "the reconstruction is not closer to the GT than the input"
    for name, d in dens.items():  # (beyond the paper) never worse than its own gated input
        print(f"{name}: ours beats its gated input: {d['output']['cd_m'] < d['gated']['cd_m']}")

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("fig02_local_diffusion")
figures.provenance(CFG)["packages"]
