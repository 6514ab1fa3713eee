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
# # Missions where the map decides the outcome: low terrain following over rough relief (beyond the paper)
#
# **Reproduces:** nothing in the paper, which plans offline on finished maps (Sec. VI, VII-D).
# `closed_loop` flies the whole chain online, but at 15 m over the smooth tile every map gets
# the vehicle to its goal alike. This notebook sets the loop where a map's holes and errors
# matter (`studyutils.nav.missions`): the rougher navigation tile (RMTerrain-like), terrain
# following at 3 m with a sonar gated from 1 m and tilted 35 deg forward, 1,000 returns per
# ping, and straight 40 m routes over which the seabed rises at least 3 m above the line from
# start to goal (relief taller than the 3 m target clearance). Every map is built online from
# the sonar as the vehicle flies: the raw returns, gated Mid-I, GP, LiDiff and Ours (the shipped
# RMTerrain-like checkpoints at the fast sampler, w = 1 and 3 steps); the oracle plans on the
# true seabed.
#
# The planner keeps its clearance against a calibrated lower bound, depth - k sigma: sigma is
# each map's common std fitted on the validation missions (the 68.3 % quantile of its depth
# errors there), k is chosen on the same validation missions from {0, 1, 2, 3}: the smallest k
# with no collision, no clearance violation and no fewer goals than k = 0. The test missions
# (other routes, in another strip of the tile) are flown once, at the chosen k.
#
# **Claim checked:** (ours, not the paper's; three of them) (1) the mission set separates the maps: the raw
# map's row differs from the oracle's in goals, violations or minimum clearance beyond the
# missions' spread (paired 90 % bootstrap interval over the routes); (2) Ours never collides
# and has no more clearance violations than any other learned map at a path no longer than
# theirs; (3) Ours' loop fits the 1 s sonar period (median and 95th percentile). Verdicts are
# printed and stored (`closed_loop_missions.json`); the assert checks only that the missions
# ran (every mission ended for a known reason, every map flew every test mission).
#
# **Deviations from the paper:** the sonar set-up (1 m gate, 35 deg tilt, 3 m altitude) is a
# small AUV's, not the paper's 50 m survey; the checkpoints were trained on 50 m nadir frames,
# so these frames lie far outside their training distribution (the map errors below say what
# that costs). The simulation does not wait for the computer: the time per sonar period is
# measured, not imposed.
#
# **Outputs:** `closed_loop_missions_routes.png` (the tile, the routes and the rise search),
# `closed_loop_missions_validation.png` (k per map), `closed_loop_missions_table.png` (the test
# table), `closed_loop_missions_clearance.png` (minimum true clearance per mission),
# `closed_loop_missions.gif` (one mission, every map side by side: the vehicle, the map growing,
# its std and the sampled MPPI rollouts), with their `.json`, and `closed_loop_missions.json`.
#
# **Runtime:** quick about 2 min; full about 45 min with 2 worker processes (486 missions: 6
# validation routes at k = 0 for the 6 maps and at 3 more k for the 5 maps with a std, 20 test
# routes x 3 seeds x 6 maps). GP's fit of every ping, about 2.2 s, is most of it; none of the
# cheaper fits measured keeps its maps (docs/decisions.md, "The missions' GP fits every ping
# afresh"). Each mission is cached (`data/cache/missions`), so a stopped run resumes.

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
WORKERS: int = 2  # processes flying missions at once
N_TEST: int = 0  # test routes; 0: 2 in quick mode, 20 in full mode
SEEDS: int = 0  # seeds per test route; 0: 1 in quick mode, 3 in full mode

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("closed_loop_missions");  # the semicolon: show the figures, not the list of their paths

# %%

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation

from studyutils.nav import closed_loop as cl
from studyutils.nav import missions as mi
from studyutils.study import config, figures, plots

CFG = config.preset_for(QUICK, SEED)
# the fast sampler: tab4_runtime's choice, as in `closed_loop` (w = 1 and 3 steps where that
# notebook has not run in this mode)
SAMPLING, source = mi.fast_sampling()
print(source)
MS = mi.study_set(QUICK, SAMPLING, n_test=N_TEST, seeds=SEEDS)
MAPS = mi.MAPS
COLOURS = {"oracle": "k", "raw": "0.55", "mid_i": "tab:orange", "gp": "tab:green", "lidiff": "tab:blue", "ours": "tab:red"}
surface, tile = mi.nav_tile(MS.family, CFG.seed, CFG.data.nav_tile_m)
LOOP = MS.loop(CFG)
HARD = LOOP.cost_weights.hard_clearance_m
print(CFG.preset, MS)

# %% [markdown]
# ## The routes, and the search for them
# Starts and headings are drawn uniformly in each split's strip of the tile (validation: the
# first 30 % of its north extent; test: the rest), and a route is kept when the seabed rises at
# least `min_rise_m` above the straight line from start to goal and the vehicle can fly it:
# planning on the true seabed (the oracle, seed 0), it reaches the goal without coming within
# the hard clearance of the seabed. A route that even the oracle cannot fly tests the vehicle's
# climb rate, not the map; the search's counts say how many were dropped. Left: the true seabed (never
# given to the planner, apart from the oracle) and the routes; right: the rise over every kept
# route against the target altitude.

# %%
missions, search = mi.draw_missions(surface, tile, MS, seed=SEED, feasible=lambda m: mi.oracle_flies(m, MS, CFG))
val = [m for m in missions if m.split == "validation"]
test = [m for m in missions if m.split == "test"]
ix = (surface.x >= tile[0]) & (surface.x <= tile[1])
iy = (surface.y >= tile[2]) & (surface.y <= tile[3])
fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5.2), layout="constrained", width_ratios=(1.2, 1))
im = ax.imshow(-surface.depth[np.ix_(ix, iy)], origin="lower", cmap="viridis",
               extent=(surface.y[iy][0], surface.y[iy][-1], surface.x[ix][0], surface.x[ix][-1]))
for m in missions:
    c = "w" if m.split == "validation" else "r"
    ax.annotate("", xy=m.goal_xy[::-1], xytext=m.start_xy[::-1], arrowprops={"arrowstyle": "->", "color": c, "lw": 1.4})
cut = tile[0] + MS.validation_share * (tile[1] - tile[0])
ax.axhline(cut, color="w", ls=":", lw=1)
ax.set(title=f"{MS.family.upper()} navigation tile: validation (white) and test (red) routes",
       xlabel="east (m)", ylabel="north (m)", aspect="equal")
fig.colorbar(im, ax=ax, label="seabed height (m, -depth)", shrink=0.8)
ax2.bar(np.arange(len(missions)), [m.rise_m for m in missions],
        color=["0.6" if m.split == "validation" else "tab:red" for m in missions])
ax2.axhline(MS.altitude_m, color="k", ls="--", lw=1, label=f"target altitude {MS.altitude_m:g} m")
ax2.axhline(HARD, color="r", ls=":", lw=1, label=f"hard clearance {HARD:g} m")
ax2.set(xlabel="route (validation, then test)", ylabel="rise of the seabed over the route (m)",
        title="relief on every route")
ax2.legend(fontsize=8)
figures.save_figure(fig, "closed_loop_missions_routes",
                    {"missions": [config.to_dict(m) for m in missions], "tile": tile, "search": search}, CFG)
print(f"{len(val)} validation and {len(test)} test routes; rise {min(m.rise_m for m in missions):.1f}-"
      f"{max(m.rise_m for m in missions):.1f} m")
for split, c in search.items():
    print(f"{split}: {c['drawn']} drawn, {c['in_strip']} inside the strip, {c['rising']} rising >= {MS.min_rise_m:g} m, "
          f"{c['feasible']} flown by the oracle (rejected rises: {', '.join(f'{r:.1f}' for r in c['rises_rejected']) or 'none'} m)")

# %% [markdown]
# ## Validation: each map's common std, and k
# Every map flies the validation routes at k = 0; the pooled depth errors of its final maps give
# its sigma (the oracle's is 0). Then the routes are flown again at every k of the grid, the
# planner's bound lowered by k sigma, and k is chosen as above.

# %%
base = mi.fly_all([(m, r, 0, 0.0, MS, CFG) for m in MAPS for r in val], workers=WORKERS)
sigma = {m: mi.common_sigma([b for b in base if b["method"] == m]) for m in MAPS}
print({m: round(s, 3) for m, s in sigma.items()})
tasks = [(m, r, 0, k * sigma[m], MS, CFG) for m in MAPS if sigma[m] > 0 for k in MS.k_grid[1:] for r in val]
more = mi.fly_all(tasks, workers=WORKERS)
by_k = {m: {0.0: [b for b in base if b["method"] == m]} for m in MAPS}
for (m, r, _, margin, _, _), res in zip(tasks, more):
    by_k[m].setdefault(round(margin / sigma[m], 6), []).append(res)
chosen, scores = {}, {}
for m in MAPS:
    chosen[m], scores[m] = mi.choose_k(by_k[m])
    print(f"{mi.LABELS[m]:22s} sigma {sigma[m]:.3f} m  k = {chosen[m]:g}  " +
          "  ".join(f"k {k:g}: {s['violations']} viol / {s['collisions']} coll / {s['reached']} of {s['n']} goals"
                    for k, s in sorted(scores[m].items())))

fig, ax = plt.subplots(figsize=(8, 4), layout="constrained")
for m in MAPS:
    ks = sorted(scores[m])
    ax.plot(ks, [scores[m][k]["violations"] + scores[m][k]["collisions"] for k in ks], "o-", color=COLOURS[m],
            label=f"{mi.LABELS[m]} (sigma {sigma[m]:.2f} m, k = {chosen[m]:g})")
ax.set(xlabel="k (bound = depth - k sigma)", ylabel="violations + collisions",
       title=f"validation missions ({len(val)} routes, 1 seed)")
ax.legend(fontsize=8)
figures.save_figure(fig, "closed_loop_missions_validation",
                    {"sigma_m": sigma, "chosen_k": chosen, "scores": {m: {str(k): v for k, v in s.items()}
                                                                       for m, s in scores.items()}}, CFG)

# %% [markdown]
# ## The test missions
# Every map flies every test route with every seed (MPPI, sonar noise, frame sampling and
# odometry error seeded per mission, the same for every map) at its chosen k. Per map: goals
# reached, collisions with the true seabed, violations (missions whose true clearance fell
# below the hard clearance), the smallest and the mean of the missions' minimum true clearance,
# mean clearance; over the missions that reached the goal: path length, smoothness (sum of
# squared accelerations at 0.5 s), depth variation, energy (trim-seconds: the sum of
# (rpm / 1000)^3 dt) and time; the map's mean depth error; the compute of one sonar period.

# %%
tasks = [(m, r, s, chosen[m] * sigma[m], MS, CFG) for m in MAPS for r in test for s in range(MS.seeds)]
res = mi.fly_all(tasks, workers=WORKERS)
runs = {m: [x for x in res if x["method"] == m] for m in MAPS}
table = {m: mi.summarise(runs[m], LOOP.budget_s) for m in MAPS}
header = ["map", "k", "reached", "collisions", "violations", "min clr (m)", "mean min clr (m)", "length (m)",
          "smoothness", "depth var. (m)", "energy (trim s)", "time (s)", "map |err| (m)", "period med / p95 (ms)"]
rows = [[mi.LABELS[m], f"{chosen[m]:g}", f"{s['reached']}/{s['n']}", str(s["collisions"]), str(s["violations"]),
         f"{s['min_clearance_m']:.2f}", f"{s['mean_min_clearance_m']:.2f}", f"{s['length_m']:.1f}",
         f"{s['smoothness']:.2f}", f"{s['depth_variation_m']:.2f}", f"{s['energy_trim_s']:.1f}", f"{s['time_s']:.1f}",
         f"{s['map_error_mean_m']:.3f}", f"{s['period_ms_median']:.0f} / {s['period_ms_p95']:.0f}"]
        for m, s in table.items()]
fig = plots.table_figure(rows, header, col_width=1.35,
                         title=f"Test missions ({len(test)} routes x {MS.seeds} seeds, {MS.family.upper()} tile, "
                               f"{MS.altitude_m:g} m altitude, {MS.returns_per_frame} returns per ping, K = {MS.num_samples})")
for r in rows:
    print(" | ".join(r))

# %% [markdown]
# ## Do the maps separate?
# Paired over the same missions (each route's seeds averaged, a 90 % bootstrap interval over the
# routes): each map minus the oracle in violations (share of missions), minimum true clearance
# and goals reached, and Ours minus each other learned map.

# %%
diffs = {}
for m in MAPS[1:]:
    diffs[f"{m} - oracle"] = {name: mi.paired_difference(runs[m], runs["oracle"], name, seed=SEED)
                              for name in ("violation", "min_clearance_m", "reached")}
for m in ("mid_i", "gp", "lidiff"):
    diffs[f"ours - {m}"] = {name: mi.paired_difference(runs["ours"], runs[m], name, seed=SEED)
                            for name in ("violation", "min_clearance_m", "length_m")}
for k, d in diffs.items():
    print(f"{k:16s} " + "  ".join(f"{n} {v['mean']:+.3f} [{v['lo']:+.3f}, {v['hi']:+.3f}]{' *' if v['separated'] else ''}"
                                 for n, v in d.items()))
figures.save_figure(fig, "closed_loop_missions_table", {"rows": rows, "header": header, "table": table,
                                                        "paired": diffs}, CFG)

# %% [markdown]
# ## Where the compute goes
# Per map, the compute of every sonar period summed over every mission it flew here (validation
# at every k, and test): the reconstruction, the map update and the period's MPPI cycles, as
# timed in the loop (the route search's oracle flights and the simulation itself aside). The
# GP's fit of each ping is most of it; docs/decisions.md ("The missions' GP fits every ping
# afresh") says which cheaper fits were measured, and why none is taken.

# %%
flown = {m: [x for x in [*base, *more, *res] if x["method"] == m] for m in MAPS}
compute = {m: {"missions": len(flown[m]), "pings": int(sum(x["pings"] for x in flown[m])),
               "loop_s": float(sum(sum(x["period_ms"]) for x in flown[m]) / 1e3)} for m in MAPS}
total_s = sum(c["loop_s"] for c in compute.values())
for m, c in compute.items():
    print(f"{mi.LABELS[m]:22s} {c['missions']:3d} missions, {c['pings']:5d} pings, loop compute {c['loop_s']:7.0f} s "
          f"({100 * c['loop_s'] / total_s:4.1f} %)")
print(f"all maps: {total_s:.0f} s of loop compute")

# %% [markdown]
# ## Minimum true clearance of every test mission
# One dot per mission (route x seed), per map; the red line is the planner's hard clearance,
# the dashed one its target altitude.

# %%
fig, ax = plt.subplots(figsize=(10, 4.2), layout="constrained")
for j, m in enumerate(MAPS):
    v = np.array([x["min_clearance_m"] for x in runs[m]])
    ax.scatter(j + np.linspace(-0.25, 0.25, len(v)), v, s=12, color=COLOURS[m], alpha=0.8)
    ax.plot([j - 0.3, j + 0.3], [np.median(v)] * 2, color="k", lw=1.5)
ax.axhline(HARD, color="r", ls=":", label=f"hard clearance {HARD:g} m")
ax.axhline(MS.altitude_m, color="k", ls="--", lw=0.8, label=f"target altitude {MS.altitude_m:g} m")
ax.axhline(0.0, color="k", lw=0.8)
ax.set_xticks(range(len(MAPS)), [mi.LABELS[m] for m in MAPS])
ax.set(ylabel="minimum true clearance (m)", title="every test mission (black bar: median)")
ax.legend(fontsize=8)
figures.save_figure(fig, "closed_loop_missions_clearance",
                    {m: [x["min_clearance_m"] for x in runs[m]] for m in MAPS}, CFG)

# %% [markdown]
# ## One mission, every map side by side
# The test route on which the maps' minimum clearances spread the most, seed 0, flown again
# with its runs kept: per map, the map growing under the vehicle (top; white: never observed),
# its std layer (bottom), the vehicle's true track and the last MPPI cycle's sampled rollouts.
# Written as `closed_loop_missions.gif` with matplotlib's Pillow writer.

# %%
spread = {r.index: np.ptp([x["min_clearance_m"] for x in res if x["index"] == r.index and x["seed"] == 0])
          for r in test}
shown = next(r for r in test if r.index == max(spread, key=spread.get))
kept = {m: mi.fly_mission(m, shown, 0, chosen[m] * sigma[m], MS, CFG, keep_run=True)[1] for m in MAPS}
lo = np.minimum(shown.start_xy, shown.goal_xy) - 10.0
hi = np.maximum(shown.start_xy, shown.goal_xy) + 10.0
tm = kept["raw"].tmap
sx, sy = (tm.x >= lo[0]) & (tm.x <= hi[0]), (tm.y >= lo[1]) & (tm.y <= hi[1])
true_crop = -surface.depth_at(*np.meshgrid(tm.x[sx], tm.y[sy], indexing="ij"))
vmin, vmax = float(true_crop.min()), float(true_crop.max())
ext = (tm.y[sy][0], tm.y[sy][-1], tm.x[sx][0], tm.x[sx][-1])
n_frames = max(len(kept[m].snapshots) for m in MAPS if m != "oracle")
cmap = plt.get_cmap("viridis").copy(); cmap.set_bad("white")
scm = plt.get_cmap("magma").copy(); scm.set_bad("white")
fig, axes = plt.subplots(2, len(MAPS), figsize=(3.0 * len(MAPS), 6.4), layout="constrained")
arts = []
for j, m in enumerate(MAPS):
    r = kept[m]
    a_map = axes[0, j].imshow(np.full((sx.sum(), sy.sum()), np.nan), origin="lower", cmap=cmap, vmin=vmin, vmax=vmax,
                              extent=ext, interpolation="nearest")
    a_std = axes[1, j].imshow(np.full((sx.sum(), sy.sum()), np.nan), origin="lower", cmap=scm, vmin=0.0, vmax=0.3,
                              extent=ext, interpolation="nearest")
    rolls = [axes[0, j].plot([], [], color="w", lw=0.4, alpha=0.6)[0] for _ in range(8)]
    trail, = axes[0, j].plot([], [], "r-", lw=1.2)
    dot, = axes[0, j].plot([], [], "ro", ms=4)
    for ax in axes[:, j]:
        ax.plot(*shown.goal_xy[::-1], "w*", ms=11, mec="k")
        ax.set(xlim=ext[:2], ylim=ext[2:], aspect="equal", xticks=[], yticks=[])
    axes[1, j].set_xlabel(f"min clr {r.min_clearance_m:.2f} m, {r.stop_reason}", fontsize=8)
    arts.append((m, r, a_map, a_std, rolls, trail, dot))
fig.colorbar(axes[0, -1].images[0], ax=axes[0, :], label="height (m)", shrink=0.8)
fig.colorbar(axes[1, -1].images[0], ax=axes[1, :], label="map std (m)", shrink=0.8)


def draw(f):
    for m, r, a_map, a_std, rolls, trail, dot in arts:
        t, depth, xy, std, roll = r.snapshots[min(f, len(r.snapshots) - 1)]
        a_map.set_data(-depth[np.ix_(sx, sy)])
        a_std.set_data(std[np.ix_(sx, sy)])
        for i, line in enumerate(rolls):
            line.set_data((roll[i, :, 1], roll[i, :, 0]) if i < len(roll) else ([], []))
        upto = r.t <= t + 1e-9
        trail.set_data(r.states[upto, 1], r.states[upto, 0])
        dot.set_data([xy[1]], [xy[0]])
        a_map.axes.set_title(f"{mi.LABELS[m]}\nt = {t:.0f} s", fontsize=9)
    return []


anim = animation.FuncAnimation(fig, draw, frames=n_frames, blit=False)
gif = figures.save_animation(anim, "closed_loop_missions", fps=2, cfg=CFG)
draw(n_frames - 1)
plt.show()
print(f"route {shown.index} (rise {shown.rise_m:.1f} m), {n_frames} frames -> {gif.name}")

# %% [markdown]
# ## Check: the claims, and whether the missions ran
# The asserts check only that the missions ran: every mission ended for a known reason, every
# map flew every test mission, and every sonar period was timed.

# %%
learned = ("mid_i", "gp", "lidiff")
o, raw = table["ours"], diffs["raw - oracle"]
no_worse = all(o["violations"] <= table[m]["violations"] for m in learned)
no_longer = all(o["length_m"] <= table[m]["length_m"] + 1e-9 or o["violations"] < table[m]["violations"]
                for m in learned)
verdicts = {
    "the raw map differs from the oracle beyond the missions' spread (violations, min clearance or goals)":
        any(raw[n]["separated"] for n in ("violation", "min_clearance_m", "reached")),
    "ours: no collision": o["collisions"] == 0,
    "ours: no more clearance violations than any other learned map, at a path no longer than theirs":
        no_worse and no_longer,
    "ours: the loop fits the 1 s sonar period (median and p95)": o["period_ms_p95"] <= 1e3 * LOOP.budget_s,
}
claim_holds = all(verdicts.values())
print("claims hold" if claim_holds else "NOT ALL CLAIMS HOLD" + (" (quick preset)" if QUICK else ""))
for k, v in verdicts.items():
    print(f"  {'holds' if v else 'FAILS'}: {k}")
figures.save_numbers("closed_loop_missions", {
    "claim_holds": claim_holds, "verdicts": verdicts, "table": table, "paired": diffs, "sigma_m": sigma,
    "chosen_k": chosen, "validation_scores": {m: {str(k): v for k, v in s.items()} for m, s in scores.items()},
    "mission_set": config.to_dict(MS), "loop": config.to_dict(LOOP), "compute": compute,
    "runs": {m: [{k: v for k, v in x.items() if k not in ("map_errors_sample", "period_ms")} for x in runs[m]]
             for m in MAPS}}, CFG)
meaningful = {"known_stop_reasons": all(x["stop_reason"] in cl.STOP_REASONS for x in res),
              "every_map_flew_every_mission": all(len(runs[m]) == len(test) * MS.seeds for m in MAPS),
              "every_period_timed": all(np.isfinite(x["period_ms_median"]) for x in res)}
print(meaningful)
assert all(meaningful.values()), meaningful

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
claims.show_verdict("closed_loop_missions")
figures.provenance(CFG)["packages"]
