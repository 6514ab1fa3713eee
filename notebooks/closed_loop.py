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
# # Closed loop: sonar -> reconstruction -> terrain map -> MPPI while the AUV flies (beyond the paper)
#
# **Reproduces:** nothing in the paper, which builds its maps first and plans on them offline
# (Sec. V-VI, VII-D). Here the loop is closed: the REMUS 100 model (the truth model with actuator
# lags) flies from a start to a goal over the held-out navigation tile, which it has never
# mapped. Every simulated second it pings the sonar simulator at its true pose, reconstructs the
# frame (raw input, gated Mid-I or Ours with the shipped checkpoint at `tab4_runtime`'s fast
# sampler setting), fuses it into the terrain map with the odometry pose (INS drift on), and
# MPPI replans at 2 Hz on the map built so far (`studyutils.nav.closed_loop`). Collisions and
# clearance are checked against the true seabed every 0.1 s.
#
# **Claim checked:** (ours, not the paper's) the whole chain works while the vehicle moves:
# with Ours' reconstructions every run reaches the goal without touching the true seabed and
# keeps the planner's hard clearance (1 m) above it. The verdict is printed and stored
# (`closed_loop.json`); the assert checks that the loop itself works, i.e. the runs on gated
# Mid-I's map (a faithful map) reach the goal without a collision, and that every sonar period
# was timed. Whether the compute fits the 1 s budget is reported, not asserted.
#
# **Deviations from the paper:** the paper's sonar looks straight down from 50 m; a vehicle
# following the seabed at 15 m (the sonar's 10 m range gate cuts nearer returns) must see
# ahead, so the fan is tilted 20 deg forward (it covers 0-12.6 m ahead at 15 m). The
# checkpoints were trained on 50 m nadir frames, so these frames lie outside their training
# distribution (the map errors below say how much that costs). The simulation does not wait
# for the computer: the time per sonar period is measured against the 1 s budget but a slow
# reconstruction does not delay the map. The route is Table III's (150 m across three ridges,
# start and goal 15 m above the seabed; quick mode: its first 45 m), 3 seeds per method (quick:
# 1), K = 512 (quick: 128), 1 m map cells (quick: 2 m, the quick preset's 600-point frames);
# the parameters `N_SEEDS`, `NUM_SAMPLES` and `MAP_RESOLUTION_M` change them.
#
# **Outputs:** `closed_loop.png` (the paths over the true seabed and each method's final map),
# `closed_loop_clearance.png` (true clearance over time), `closed_loop_table.png` (the table)
# with their `.json`, `closed_loop.json` (every run, the verdict), and `closed_loop_map.gif`
# beside the PNGs (Ours' map growing under the vehicle, seed 0).
#
# **Runtime:** quick about 30 s; full about 7 min (9 runs of about 75 sonar periods; Ours'
# reconstruction is about 1 s of each). 2 cores, one thread.

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
N_SEEDS: int = 0  # runs per method (seeds); 0: 1 in quick mode, 3 in full mode
NUM_SAMPLES: int = 0  # MPPI samples K; 0: 128 in quick mode, 512 in full mode
MAP_RESOLUTION_M: float = 0.0  # map cell size (m); 0: 2.0 in quick mode, 1.0 in full mode

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("closed_loop");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation

from studyutils.nav import closed_loop as cl
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, plots

CFG = config.preset_for(QUICK, SEED)
METHODS = {"raw": "raw input", "mid_i": "Mid-I (gated)", "ours": "Ours"}
COLOURS = {"raw": "0.35", "mid_i": "tab:orange", "ours": "tab:red"}
# paths that overlap stay separable: the thickest below, the thinnest on top, each its own line style
STYLES = {"raw": {"ls": "-", "lw": 4.0, "zorder": 2}, "mid_i": {"ls": "--", "lw": 2.4, "zorder": 3},
          "ours": {"ls": "-", "lw": 1.1, "zorder": 4}}
# the fast sampler: tab4_runtime's choice, the cheapest (guidance, steps) whose CD on validation
# frames lies within 2 % of 50 steps at the preset's guidance (`tab4_runtime_steps.json` in this
# mode's figures folder; the committed one in full mode). Where tab4_runtime has not run in this
# mode yet: 5 steps at the preset's guidance.
try:
    _chosen = figures.load_numbers("tab4_runtime_steps")["chosen"]
    FAST_SAMPLING = {"guidance": float(_chosen[0]), "steps": int(_chosen[1])}
    print(f"fast sampler from tab4_runtime_steps.json: w = {FAST_SAMPLING['guidance']:g}, {FAST_SAMPLING['steps']} steps")
except FileNotFoundError:
    FAST_SAMPLING = {"steps": 5, "guidance": CFG.model.guidance}
    print(f"no tab4_runtime_steps.json in this mode's figures folder: 5 steps at w = {CFG.model.guidance:g}")
START_XY = np.array([310.0, 520.0])               # Table III's route (north, east), m
GOAL_FULL_XY = np.array([385.0, 650.0])
GOAL_XY = START_XY + (45.0 / 150.0) * (GOAL_FULL_XY - START_XY) if QUICK else GOAL_FULL_XY
N_SEEDS = N_SEEDS or (1 if QUICK else 3)
LOOP = cl.ClosedLoopConfig(beam_resolution_deg=CFG.data.beam_resolution_deg, points_per_frame=CFG.data.points_per_frame,
                           num_samples=NUM_SAMPLES or (128 if QUICK else 512),
                           map_resolution_m=MAP_RESOLUTION_M or (2.0 if QUICK else 1.0),
                           duration_s=80.0 if QUICK else 200.0)
print(CFG.preset, LOOP, f"route {np.linalg.norm(GOAL_XY - START_XY):.0f} m, {N_SEEDS} seed(s)")

# %% [markdown]
# ## The tile, the sonar and the three reconstructions
# The navigation tile's true seabed (never given to the planner), the sonar over its mesh with
# the forward tilt, and one `reconstruct(frame, previous frame, i)` per method.

# %%
nav = dsm.build_nav_survey(CFG, "ur")
surface = nav.surface
mbes = cl.make_sonar(surface, LOOP)
recon = {m: cl.frame_reconstructor(m, CFG, seed=SEED, **(FAST_SAMPLING if m == "ours" else {})) for m in METHODS}
state0, goal = cl.route_state(surface, START_XY, GOAL_XY, LOOP.altitude_m, LOOP.speed_mps)
print(f"{mbes.n_beams} beams per ping; start depth {state0[2]:.1f} m, goal {np.round(goal, 1)}")

# %% [markdown]
# ## The runs
# Every method flies the same route with the same seeds (MPPI, sonar noise, frame sampling and
# odometry error are seeded per run). Each run stops at the goal (5 m), at a collision with the
# true seabed, when the map says the goal is unreachable, or at the time limit.

# %%
runs = {m: [] for m in METHODS}
for m in METHODS:
    for k in range(N_SEEDS):
        r = cl.run(recon[m], surface, nav.tile, START_XY, GOAL_XY, LOOP, seed=1000 * SEED + k, mbes=mbes)
        runs[m].append(r)
        met = r.metrics(LOOP.budget_s)
        print(f"{METHODS[m]:14s} seed {k}: {r.stop_reason:11s} t {met['time_s']:5.1f} s  L {met['length_m']:6.1f} m  "
              f"clearance min {met['min_clearance_m']:5.2f} m  per period {met['period_ms_median']:6.0f} ms "
              f"(recon {met['recon_ms_median']:.0f}, map {met['map_ms_median']:.1f}, MPPI {met['plan_ms_median']:.0f})"
              f"  | {r.message}")

# %% [markdown]
# ## The table
# Per method over its seeds: runs that reached the goal, collisions, mean time and path length
# of the runs that reached it, the smallest true clearance of any 0.1 s step, and the compute of
# one sonar period (reconstruction + map update + two MPPI cycles; median and 95th percentile
# over every period of every run) against the 1 s budget. The map's depth error is that of its
# bilinear look-up along the flown path against the true seabed.

# %%
table = {m: cl.summarise(runs[m], LOOP.budget_s) for m in METHODS}
for m in METHODS:
    errs = []
    for r in runs[m]:
        look = r.tmap.lookup(r.states[:, 0], r.states[:, 1])
        errs.append(np.abs(look["depth"] - surface.depth_at(r.states[:, 0], r.states[:, 1]))[look["valid"]])
    table[m]["map_error_on_path_m"] = float(np.mean(np.concatenate(errs)))
header = ["method", "reached", "collisions", "time (s)", "length (m)", "min clearance (m)", "map |err| on path (m)",
          "period median (ms)", "period p95 (ms)", "over 1 s"]
rows = [[METHODS[m], f"{s['n_reached']}/{s['n_runs']}", str(s["n_collided"]), f"{s['time_s']:.1f}", f"{s['length_m']:.1f}",
         f"{s['min_clearance_m']:.2f}", f"{s['map_error_on_path_m']:.2f}", f"{s['period_ms_median']:.0f}",
         f"{s['period_ms_p95']:.0f}", f"{100 * s['share_over_budget']:.0f} %"] for m, s in table.items()]
fig = plots.table_figure(rows, header, col_width=1.55,
                         title=f"Closed loop ({CFG.preset} preset, {N_SEEDS} seed(s), K = {LOOP.num_samples}, "
                               f"{np.linalg.norm(GOAL_XY - START_XY):.0f} m route at {LOOP.altitude_m:g} m altitude)")
figures.save_figure(fig, "closed_loop_table", {"rows": rows, "header": header, "table": table}, CFG)
for r in rows:
    print(" | ".join(r))

# %% [markdown]
# ## The paths over the true seabed, and each method's final map
# Left: the true seabed around the route with every run's path (seed 0 at full width, the
# other seeds at half width). The paths of the three maps often run on top of each other, so
# each method has its own colour, line style and width (raw input: wide grey, below; Mid-I:
# dashed orange; Ours: thin red, on top). Right: the final map of each method's seed-0 run
# (white: never observed), its path on top.

# %%
margin = 30.0
lo, hi = np.minimum(START_XY, GOAL_XY) - margin, np.maximum(START_XY, GOAL_XY) + margin
ix, iy = (surface.x >= lo[0]) & (surface.x <= hi[0]), (surface.y >= lo[1]) & (surface.y <= hi[1])
true_crop = surface.depth[np.ix_(ix, iy)]
vmin, vmax = -float(true_crop.max()), -float(true_crop.min())
ext = (lo[1], hi[1], lo[0], hi[0])
fig, axes = plt.subplots(1, 1 + len(METHODS), figsize=(5.2 * (1 + len(METHODS)), 5.2), layout="constrained")
im = axes[0].imshow(-true_crop, origin="lower", extent=(surface.y[iy][0], surface.y[iy][-1], surface.x[ix][0],
                    surface.x[ix][-1]), cmap="viridis", vmin=vmin, vmax=vmax)
for m in METHODS:
    for k, r in enumerate(runs[m]):
        st = STYLES[m]
        axes[0].plot(r.states[:, 1], r.states[:, 0], color=COLOURS[m], ls=st["ls"], zorder=st["zorder"] + (0 if k == 0 else 0.5),
                     lw=st["lw"] if k == 0 else 0.5 * st["lw"], alpha=1.0 if k == 0 else 0.7,
                     label=f"{METHODS[m]}: {table[m]['n_reached']}/{N_SEEDS} reached" if k == 0 else None)
axes[0].set(title="true seabed and every run", xlabel="east (m)", ylabel="north (m)")
cmap = plt.get_cmap("viridis").copy(); cmap.set_bad("white")
tmx, tmy = runs["ours"][0].tmap.x, runs["ours"][0].tmap.y
sx, sy = (tmx >= lo[0]) & (tmx <= hi[0]), (tmy >= lo[1]) & (tmy <= hi[1])
for ax, m in zip(axes[1:], METHODS):
    r = runs[m][0]
    ax.imshow(-r.tmap.height.reshape(r.tmap.shape)[np.ix_(sx, sy)], origin="lower", cmap=cmap, vmin=vmin, vmax=vmax,
              extent=(tmy[sy][0], tmy[sy][-1], tmx[sx][0], tmx[sx][-1]), interpolation="nearest")
    ax.plot(r.states[:, 1], r.states[:, 0], color="r", lw=1.5)
    ax.set(title=f"{METHODS[m]}: final map, seed 0 ({r.stop_reason}, {r.t[-1]:.0f} s)", xlabel="east (m)")
for ax in axes:
    ax.plot(*START_XY[::-1], "wo", ms=8, mec="k", zorder=6); ax.plot(*GOAL_XY[::-1], "w*", ms=14, mec="k", zorder=6)
    ax.set(xlim=ext[:2], ylim=ext[2:], aspect="equal")
axes[0].legend(loc="upper left", fontsize=8)
fig.colorbar(im, ax=axes, label="seabed height (m, -depth)", shrink=0.8)
figures.save_figure(fig, "closed_loop", {"paths": {m: [r.states[:, :3] for r in runs[m]] for m in METHODS},
                                         "start_xy": START_XY, "goal": goal}, CFG)

# %% [markdown]
# ## Clearance above the true seabed over time

# %%
fig, ax = plt.subplots(figsize=(11, 4), layout="constrained")
for m in METHODS:
    for k, r in enumerate(runs[m]):
        st = STYLES[m]
        ax.plot(r.clearance_t, r.clearance, color=COLOURS[m], ls=st["ls"], zorder=st["zorder"],
                lw=0.6 * st["lw"] if k == 0 else 0.3 * st["lw"], alpha=1 if k == 0 else 0.6,
                label=f"{METHODS[m]} (min {table[m]['min_clearance_m']:.2f} m)" if k == 0 else None)
ax.axhline(LOOP.cost_weights.hard_clearance_m, color="r", ls=":", lw=1, label="planner's hard clearance")
ax.axhline(LOOP.altitude_m, color="k", ls="--", lw=0.8, label="target altitude")
ax.axhline(0.0, color="k", lw=0.8)
ax.set(xlabel="time (s)", ylabel="clearance above the true seabed (m)",
       title="true vertical clearance at every 0.1 s step (every run)")
ax.legend(fontsize=8, loc="lower right")
figures.save_figure(fig, "closed_loop_clearance",
                    {m: {"t": [r.clearance_t for r in runs[m]], "clearance_m": [r.clearance for r in runs[m]]}
                     for m in METHODS}, CFG)

# %% [markdown]
# ## The map growing under the vehicle (Ours, seed 0)
# One frame per 5 s of flight (`ClosedLoopConfig.snapshot_every_s`), written as
# `closed_loop_map.gif` beside the PNGs with matplotlib's Pillow writer.

# %%
snaps = runs["ours"][0].snapshots
fig, ax = plt.subplots(figsize=(5.5, 5), layout="constrained")
img = ax.imshow(-snaps[0][1][np.ix_(sx, sy)], origin="lower", cmap=cmap, vmin=vmin, vmax=vmax,
                extent=(tmy[sy][0], tmy[sy][-1], tmx[sx][0], tmx[sx][-1]), interpolation="nearest")
trail, = ax.plot([], [], "r-", lw=1.5)
dot, = ax.plot([], [], "ro", ms=5)
ax.plot(*GOAL_XY[::-1], "w*", ms=14, mec="k")
ax.set(xlabel="east (m)", ylabel="north (m)", aspect="equal")
path = runs["ours"][0].states
path_t = runs["ours"][0].t


def draw(f):
    t, depth, xy = snaps[f][:3]
    img.set_data(-depth[np.ix_(sx, sy)])
    upto = path_t <= t + 1e-9
    trail.set_data(path[upto, 1], path[upto, 0])
    dot.set_data([xy[1]], [xy[0]])
    ax.set_title(f"Ours' map at t = {t:.0f} s")
    return img, trail, dot


anim = animation.FuncAnimation(fig, draw, frames=len(snaps), blit=False)
gif = figures.save_animation(anim, "closed_loop_map", fps=3, cfg=CFG)
print(f"{len(snaps)} frames -> {gif.name}")
plt.close(fig)

# %% [markdown]
# ## Check: the claim, and whether the loop works
# The claim (ours): every run on Ours' map reaches the goal without a collision and never comes
# within the planner's hard clearance of the true seabed. The asserts check only that the loop
# is meaningful: gated Mid-I's runs (a faithful map) reach the goal without a collision, every
# sonar period of every run was timed, and every run ended for a known reason.

# %%
ours = table["ours"]
verdicts = {
    "ours: every run reaches the goal without a collision": ours["n_reached"] == ours["n_runs"] and ours["n_collided"] == 0,
    "ours: true clearance never below the hard clearance":
        ours["min_clearance_m"] >= LOOP.cost_weights.hard_clearance_m,
    "ours: the loop's compute per sonar period fits the 1 s budget (median)": ours["period_ms_median"] <= 1e3 * LOOP.budget_s,
}
claim_holds = all(list(verdicts.values())[:2])
print("claim reproduced" if claim_holds else "CLAIM NOT REPRODUCED" + (" (quick preset)" if QUICK else ""), verdicts)
figures.save_numbers("closed_loop", {
    "claim_holds": claim_holds, "verdicts": verdicts, "table": table, "config": config.to_dict(LOOP), "fast_sampling": FAST_SAMPLING,
    "route": {"start_xy_m": START_XY, "goal": goal, "length_m": float(np.linalg.norm(GOAL_XY - START_XY))},
    "runs": {m: [r.metrics(LOOP.budget_s) for r in runs[m]] for m in METHODS}, "n_seeds": N_SEEDS}, CFG)
meaningful = {"mid_i_runs_reach_goal_without_collision": table["mid_i"]["n_reached"] == N_SEEDS
              and table["mid_i"]["n_collided"] == 0,
              "every_period_timed": all(len(r.period_ms) > 0 and np.isfinite(r.period_ms).all()
                                        for rs in runs.values() for r in rs),
              "known_stop_reasons": all(r.stop_reason in cl.STOP_REASONS for rs in runs.values() for r in rs)}
print(meaningful)
assert all(meaningful.values()), meaningful

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("closed_loop")
figures.provenance(CFG)["packages"]
