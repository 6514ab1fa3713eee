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
# # Temporal context: what the past frames hold, and who uses it
#
# **Reproduces:** beyond the paper: a benchmark of the paper's central idea (Sec. IV, eq. 4),
# that past sonar frames guide the reconstruction of the current one. The paper's contribution is that the previous sonar frame, fused by attention
# (eq. 4), guides the reconstruction of the current one. At the paper's density the current
# frame may leave the past ones little to add (compare Table I's methods with its floor row),
# so that claim may have no room to show. Here the current frame lacks something the past
# frames saw:
#
# * **sparse**: every frame thinned to N / 4 returns (1,000 at the full preset), the current
#   frame and its past frames alike, and a sweep over N / 4, N / 2 and N returns;
# * **holes**: the full frames, with a beam sector removed from the current frame only (a failed
#   transducer section under the vehicle, or the starboard swath edge lost in a turn), scored on
#   the whole frame and on the *hole region*: ground-truth points farther than `HOLE_DISTANCE_M` (2 m) from every
#   current return but within that distance of a return of the past 4 frames.
#
# **Rows.** GP and single-frame LiDiff; the **oracle**: the same trained LiDiff, and GP, fed the
# union of the current frame and its k past frames (moved into the current frame's coordinates
# by the odometry, cropped to its footprint; k = 1, 2, 4), which says how much the past frames
# can give (GP fits its hyper-parameters on 4,000 of a larger union's returns and conditions on
# all of them: `docs/decisions.md`); **Ours (paper)**: the paper's model, temporal attention on X_{i-1} at the bottleneck
# (`ours_paper`); **Ours**, the study's model: the same network trained with k ~ U{0..4} past
# frames in its condition (`model.past_frames = 4`, `data/checkpoints/<set>_ours_<preset>.pt`,
# fine-tuned from Ours (paper)), so that past
# returns enter every level of the condition match and the point branch and generated points can
# start where only a past frame saw the seabed (`studyutils.recon.context`). Its **controls**:
# the past frames replaced by the current frame k times (no new information), by frames from
# half a survey away (another seabed, the same relative motion), or left out (k = 0). (The
# union merges repeated points, so for the context mechanism the current frame as past adds
# nothing: that row isolates what X_{i-1}, by attention, still does.)
#
# **Claim checked** (test frames, paired 90 % intervals): on the sparse frames the context model
# beats GP and single-frame LiDiff in CD and FS-0.5 and gets at least 80 % of the oracle's CD gain
# over single-frame LiDiff; in the holes it beats single-frame LiDiff in hole-region CD; its
# past frames matter (wrong or no past frames raise its CD by more than twice the spread between
# two training runs, where a second run exists); at the paper's density (N returns) it is no
# worse than the paper's Ours and beats single-frame LiDiff.
#
# **Deviations:** not in the paper (a benchmark the paper does not run). Acoustic shadows behind
# relief are not simulated as holes; the beam sectors are.
#
# **Outputs:** `temporal_context.png` (CD and hole-region CD against k and against density),
# `temporal_context_table.png`, `temporal_context.json`, `temporal_context_claims.json`.
#
# **Runtime:** quick about 1 min (2 test frames per set); full about 75 min on one core the
# first time (90 rows of 14 + 11 test frames; the diffusion models on the 17,000-point conditions
# of 4 past frames at 4,000 returns are the slowest rows, about 6 s a frame;
# `scripts/warm_context.py` fills one survey's cache per core: 42 min for URTerrain-like and
# 29 min for RMTerrain-like, side by side on 2 cores), about 3 min afterwards (cached
# reconstructions).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
BOOTSTRAP_RESAMPLES: int = 2000  # resamples of every paired bootstrap interval
HOLE_DISTANCE_M: float = 2.0  # d of the hole region (docs/temporal_context.md); rescores, never reconstructs

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("temporal_context");  # the semicolon: show the figures, not the list of their paths

# %%
import matplotlib.pyplot as plt
import numpy as np

from studyutils.recon import checkpoint, context, context_bench, methods
from studyutils.recon.context_bench import Row, mean
from studyutils.sim import dataset as dsm
from studyutils.study import config, figures, plots, stats

CFG = config.preset_for(QUICK, SEED)
N = CFG.data.points_per_frame
SPARSE = N // 4
DENSITIES = (N // 4, N // 2, N)
FAMILIES = {"ur": "URTerrain-like", "rm": "RMTerrain-like"}
LABELS = methods.LABELS
data = {f: dsm.build_dataset(CFG, f, progress=False) for f in FAMILIES}
test = {f: context_bench.test_frames(data[f], f, QUICK) for f in FAMILIES}
surfaces = {f: dsm.survey_surface(CFG, f) for f in FAMILIES}
have_ctx = {f: methods.available("ours", CFG, f) and methods.default_past("ours", CFG, f) > 0 for f in FAMILIES}
have_run2 = {f: methods.available("ours", CFG, f, tag="run2") for f in FAMILIES}
for f, name in FAMILIES.items():
    line = f"{name}: {len(test[f])} test frames"
    if have_ctx[f]:
        info = checkpoint.checkpoint_meta(methods.checkpoint_path("ours", CFG, f))
        line += (f"; Ours: {info['file']}, {info['steps']} steps ({info['train_min']} min) of "
                 f"{info['run_steps']} from {info['init']['file']}, the steps validation kept")
    else:
        line += f"; {f}_ours_{CFG.preset}.pt has no past frames: the context model's rows are not run"
    print(line)

# %% [markdown]
# ## Sparse frames, the density sweep and the holes
# Every row is `methods.reconstruct_frames` with its number of past frames (`past`) and what
# stands in for them (`control`); `context_bench.rows_for` lists them per benchmark.

# %%
def sparse_rows(family):
    return context_bench.rows_for("sparse", have_ctx[family])


def hole_rows(family):
    return context_bench.rows_for("holes", have_ctx[family])


results = {}
for f in FAMILIES:
    results[f] = context_bench.run_family(data[f], CFG, f, test[f], have_ctx[f], seed=SEED, surface=surfaces[f],
                                          hole_m=HOLE_DISTANCE_M)
    print(f"{FAMILIES[f]} scored")

# %% [markdown]
# ## What the past frames give: CD against k and against density
# Left: the sparse frames, CD against the number of past frames joined to the input. Middle:
# CD against density, without (k = 0) and with 4 past frames. Right: the hole-region CD of the
# two hole patterns.

# %%
fig, axes = plt.subplots(2, 3, figsize=(14, 7.5), layout="constrained")
for r, f in enumerate(FAMILIES):
    sp = results[f][f"density_{SPARSE}"]
    ax = axes[r, 0]
    for method, tag, style in (("gp", "", "s--"), ("lidiff", "", "o-"), ("ours", "", "D-")):
        keys = [Row(method, k, tag=tag).name for k in (0,) + context_bench.PAST]
        if all(k in sp for k in keys):
            ax.plot((0,) + context_bench.PAST, [mean(sp[k]["cd_m"]) for k in keys], style,
                    label=LABELS[method + (f"_{tag}" if tag else "")] + (" (k > 0: oracle)" if method != "ours" else ""))
    if Row("ours_paper").name in sp:
        ax.axhline(mean(sp[Row("ours_paper").name]["cd_m"]), color="tab:red", ls=":", label="Ours (paper), X_{i-1} by attention")
    ax.set(xlabel="past frames k in the input", ylabel="test CD (m)", title=f"{FAMILIES[f]}: {SPARSE} returns per frame")
    ax.legend(fontsize=7)
    ax = axes[r, 1]
    for method, tag, k, style in (("gp", "", 0, "s--"), ("gp", "", 4, "s-"), ("lidiff", "", 0, "o--"),
                                  ("lidiff", "", 4, "o-"), ("ours", "", 0, "D--"), ("ours", "", 4, "D-")):
        key = Row(method, k, tag=tag).name
        if all(key in results[f][f"density_{d}"] for d in DENSITIES):
            ax.plot(DENSITIES, [mean(results[f][f"density_{d}"][key]["cd_m"]) for d in DENSITIES], style,
                    label=Row(method, k, tag=tag).label(LABELS))
    ax.set(xscale="log", xticks=DENSITIES, xticklabels=[str(d) for d in DENSITIES], xlabel="returns per frame",
           ylabel="test CD (m)", title=f"{FAMILIES[f]}: CD against density\n(dashed: no past frames)")
    ax.minorticks_off()
    ax.legend(fontsize=7)
    ax = axes[r, 2]
    hrows = hole_rows(f)
    for j, h in enumerate(context.HOLES):
        res = results[f][f"holes_{h}"]
        ax.barh(np.arange(len(hrows)) + 0.4 * j, [mean(res[row.name]["hole_cd_m"]) for row in hrows], 0.4,
                label=f"{h} {context.HOLES[h]} deg")
    ax.set(yticks=np.arange(len(hrows)) + 0.2, yticklabels=[row.label(LABELS) for row in hrows],
           xlabel="hole-region CD (m)", title=f"{FAMILIES[f]}: beam sectors missing\nfrom the current frame")
    ax.invert_yaxis()
    ax.legend(fontsize=7)
figures.save_figure(fig, "temporal_context", {"frames": {f: [int(i) for i in test[f]] for f in FAMILIES},
                                              "results": results}, CFG)

# %% [markdown]
# ## The table, with paired intervals
# Every row against single-frame LiDiff on the same frames (paired bootstrap of the per-frame
# CD difference, 90 %, `BOOTSTRAP_RESAMPLES` = 2,000 resamples by default).

# %%
rng = np.random.default_rng(SEED)


def paired(res, a, b, key="cd_m"):
    x, y = np.asarray(res[a][key], float), np.asarray(res[b][key], float)
    ok = np.isfinite(x) & np.isfinite(y)
    d, lo, hi = stats.paired_bootstrap(x[ok], y[ok], rng, n_boot=BOOTSTRAP_RESAMPLES)
    return {"mean_diff_m": d, "ci90_m": [lo, hi]}


table, cells = [], {}
base = Row("lidiff").name
for f in FAMILIES:
    for bench, make in ((f"density_{SPARSE}", sparse_rows), ("holes_sector", hole_rows), ("holes_edge", hole_rows)):
        res, key = results[f][bench], "hole_cd_m" if bench.startswith("holes") else "cd_m"
        for row in make(f):
            p = cells[(f, bench, row.name)] = paired(res, row.name, base, key)
            r = res[row.name]
            table.append([FAMILIES[f][:2], bench.replace("density_", "").replace("holes_", "holes: "),
                          row.label(LABELS), f"{mean(r['cd_m']):.3f}", f"{mean(r['fscore']):.3f}",
                          f"{mean(r['hole_cd_m']):.3f}", f"{mean(r['vertical_median_m']):.3f}",
                          "-" if row.name == base else f"{p['mean_diff_m']:+.3f} [{p['ci90_m'][0]:+.3f}, {p['ci90_m'][1]:+.3f}]"])
header = ["set", "input", "method", "CD (m)", "FS-0.5", "hole CD (m)", "vert. err. (m)", "vs LiDiff (CD; holes: hole CD)"]
fig = plots.table_figure(table, header, title=f"Temporal context ({CFG.preset} preset, test frames)", col_width=1.5)
figures.save_figure(fig, "temporal_context_table", {"rows": table, "paired": {" / ".join(k): v for k, v in cells.items()}},
                    CFG)
for r in table:
    print(" | ".join(r))

# %% [markdown]
# ## Check: the claims
# Each verdict is printed and stored; a target not reached is flagged TARGET NOT MET, with the
# oracle beside it (it says whether the information was there). In quick mode the checkpoints
# are a few dozen steps and only the asserts matter: every row was scored on every frame with
# finite CD.

# %%
NOT_RUN = "not checked (no context model at this preset)"
verdicts, explain = {}, {}
for f in FAMILIES:
    sp, tag = results[f][f"density_{SPARSE}"], FAMILIES[f]
    ours4, lid0, lid4, gp0 = Row("ours", 4).name, Row("lidiff").name, Row("lidiff", 4).name, Row("gp").name
    if not have_ctx[f]:
        verdicts[f"{tag}: context model checks"] = NOT_RUN
        continue
    vs_gp, vs_lid = paired(sp, ours4, gp0), paired(sp, ours4, lid0)
    fs = {k: mean(sp[k]["fscore"]) for k in (ours4, lid0, gp0)}
    gain_oracle = mean(sp[lid0]["cd_m"]) - mean(sp[lid4]["cd_m"])
    gain_ours = mean(sp[lid0]["cd_m"]) - mean(sp[ours4]["cd_m"])
    explain[tag] = {"ours_vs_gp": vs_gp, "ours_vs_lidiff": vs_lid, "fscore": fs, "oracle_gain_m": gain_oracle,
                    "ours_gain_m": gain_ours}
    verdicts[f"{tag}, sparse: Ours beats GP in CD (90 % CI below 0) and FS"] = bool(
        vs_gp["ci90_m"][1] < 0 and fs[ours4] > fs[gp0])
    verdicts[f"{tag}, sparse: Ours beats single-frame LiDiff in CD (90 % CI below 0) and FS"] = bool(
        vs_lid["ci90_m"][1] < 0 and fs[ours4] > fs[lid0])
    verdicts[f"{tag}, sparse: Ours gets >= 80 % of the oracle's CD gain over LiDiff (or beats it)"] = bool(
        gain_ours >= 0.8 * gain_oracle)
    for h in context.HOLES:
        p = paired(results[f][f"holes_{h}"], ours4, lid0, "hole_cd_m")
        explain[tag][f"holes_{h}"] = p
        verdicts[f"{tag}, holes ({h}): Ours beats single-frame LiDiff in hole-region CD (90 % CI below 0)"] = bool(
            p["ci90_m"][1] < 0)
    for ctrl in ("elsewhere", "current"):
        p = paired(sp, Row("ours", 4, ctrl).name, ours4)
        explain[tag][f"control_{ctrl}"] = p
    off = paired(sp, Row("ours", 0).name, ours4)
    explain[tag]["switched_off"] = off
    if have_run2[f]:
        run2 = methods.evaluate("ours", data[f], test[f], CFG, train_family=f, seed=SEED, tag="run2",
                                density=SPARSE, past=4)
        spread = abs(run2["cd_mean"] - mean(sp[ours4]["cd_m"]))
        explain[tag]["run_spread_m"] = spread
        verdicts[f"{tag}, sparse: frames from elsewhere or none raise Ours' CD by > 2x the two-run spread"] = bool(
            max(explain[tag]["control_elsewhere"]["mean_diff_m"], off["mean_diff_m"]) > 2 * spread)
    else:
        verdicts[f"{tag}, sparse: frames from elsewhere or none raise Ours' CD by > 2x the two-run spread"] = (
            "not checked (no second training run of the context model)")
    verdicts[f"{tag}, sparse: frames from elsewhere or none raise Ours' CD (90 % CI above 0)"] = bool(
        max(explain[tag]["control_elsewhere"]["ci90_m"][0], off["ci90_m"][0]) > 0)
    dense = results[f][f"density_{N}"]  # the paper's density: nothing may get worse
    explain[tag]["dense_vs_ours_paper"] = paired(dense, ours4, Row("ours_paper").name)
    explain[tag]["dense_vs_lidiff"] = paired(dense, ours4, lid0)
    explain[tag]["dense_vs_lidiff_4_past"] = paired(dense, ours4, lid4)
    explain[tag]["dense_cd_m"] = {k: mean(dense[k]["cd_m"]) for k in (ours4, Row("ours_paper").name, lid0, lid4)}
    verdicts[f"{tag}, full frames: Ours is no worse than Ours (paper) (90 % CI upper end <= 0)"] = bool(
        explain[tag]["dense_vs_ours_paper"]["ci90_m"][1] <= 0)
    verdicts[f"{tag}, full frames: Ours beats single-frame LiDiff (90 % CI below 0)"] = bool(
        explain[tag]["dense_vs_lidiff"]["ci90_m"][1] < 0)
for k, v in verdicts.items():
    print(f"{k:100s} {v}{'   <- TARGET NOT MET' if v is False else ''}")
for tag, e in explain.items():
    print(f"{tag}: oracle (LiDiff + 4 past) gains {e['oracle_gain_m']:+.3f} m over single-frame LiDiff, "
          f"Ours {e['ours_gain_m']:+.3f} m; elsewhere {e['control_elsewhere']['mean_diff_m']:+.3f} m, "
          f"current as past {e['control_current']['mean_diff_m']:+.3f} m, none {e['switched_off']['mean_diff_m']:+.3f} m "
          "(CD change against Ours + 4 past)")
figures.save_numbers("temporal_context_claims", {"verdicts": verdicts, "explain": explain}, CFG)
unscored = [(f, bench, key) for f in FAMILIES for bench, res in results[f].items() for key, per in res.items()
            if key != "hole_points" and not (len(per["cd_m"]) == len(test[f]) and np.isfinite(per["cd_m"]).all())]
assert not unscored, f"rows without a finite CD on every frame: {unscored}"
assert all(isinstance(v, (bool, str)) for v in verdicts.values())

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("temporal_context")
figures.provenance(CFG)["packages"]
