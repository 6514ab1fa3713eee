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
# # Fig. 0a: the real seabed grids behind the simulated terrains
#
# **Reproduces:** no figure of the paper directly. It shows the real bathymetry that gives the
# simulated URTerrain-like and RMTerrain-like seabeds (paper Sec. VII-A) their macro shape
# (docs/data.md, "Real seabed grids").
#
# **Claim checked:** each grid, read through the data registry, has the resolution and the depth
# range its source documents (the registry's stated values).
#
# **Deviations from the paper:** the paper's terrains come from Gazebo worlds that are not
# public; we use four public real grids instead.
#
# **Outputs:** `fig00_seabed_sources.png` (hillshades), `fig00_seabed_sources_3d.png` (pyvista
# render of an 800 m block of JD211 and of a seamount window), each with its `.json`.
#
# **Runtime:** quick about 10 s, full about 15 s (2 cores).

# %% tags=["parameters"]
QUICK: bool = False
SEED: int = 0
STRIDE: int = 0  # render every STRIDE-th cell; 0: 4 in quick mode, 1 in full mode (statistics use the whole grid)
JD211_EXAGGERATION: float = 50.0  # vertical exaggeration of the JD211 block (2 m of relief)
SEAMOUNT_EXAGGERATION: float = 3.0  # vertical exaggeration of the seamount window

# %% [markdown]
# ## The committed results
# What `make figures` gave at the commit named below; every cell after this one recomputes it.

# %%
from studyutils.study import claims
claims.show_committed("fig00_seabed_sources");  # the semicolon: show the figures, not the list of their paths

# %%
from studyutils.io import grids
from studyutils.study import config, figures, plots, render

CFG = config.preset_for(QUICK, SEED)
# in quick mode render coarser (every 4th cell); the statistics always use the whole grid
STRIDE = STRIDE or (4 if QUICK else 1)

# %% [markdown]
# ## Load every grid through the registry
# The BAG and the two GMT grids come from the registry (a mirror named by
# `STUDYUTILS_DATA_MIRROR`, else a download verified by sha256); `topobathy` ships with matplotlib.

# %%
loaded = {name: grids.load_grid(name) for name in grids.LOADERS}
stats = {name: g.stats() for name, g in loaded.items()}
for name, s in stats.items():
    print(f"{name:14s} {s['shape']}  cell {s['resolution_m'][0]:.1f} x {s['resolution_m'][1]:.1f} m "
          f"({s['resolution_native']}), extent {s['extent_m'][0] / 1e3:.1f} x {s['extent_m'][1] / 1e3:.1f} km, "
          f"heights {s['height_min_m']:.2f} .. {s['height_max_m']:.2f} m, relief {s['relief_m']:.1f} m, "
          f"valid {100 * s['valid_fraction']:.1f} %")

# %% [markdown]
# ## Hillshades
# JD211 is nearly flat (2 m of relief over 3 km) but carries real micro-roughness; the GMT
# grids carry seamounts, ridges and abyssal hills; `topobathy` spans land and sea.

# %%
import matplotlib.pyplot as plt

fig, axes = plt.subplots(2, 2, figsize=(12, 10), layout="constrained")
for ax, (name, g) in zip(axes.ravel(), loaded.items()):
    plots.hillshade(ax, g.heights[::STRIDE, ::STRIDE],
                    (g.resolution_m[0] * STRIDE, g.resolution_m[1] * STRIDE), title=name)
fig.suptitle("Real seabed grids (colour: height, shaded from the north-west)")
figures.save_figure(fig, "fig00_seabed_sources", {"grids": stats}, CFG)

# %% [markdown]
# ## 3-D views (pyvista, off-screen)
# An 800 m x 800 m fully valid block of JD211 (rows 600:1000, cols 500:900; vertical
# exaggeration `JD211_EXAGGERATION`, 50x by default: its relief is 2 m) and a 128 x 128-cell
# seamount window of `data_w_nans` (true slopes; vertical exaggeration `SEAMOUNT_EXAGGERATION`, 3x by default).

# %%
import numpy as np

jd = loaded["navo_jd211"].window(slice(600, 1000, STRIDE), slice(500, 900, STRIDE), "JD211 block")
sm = loaded["gmt_seamounts"].window(slice(198, 326, max(1, STRIDE // 2)), slice(772, 900, max(1, STRIDE // 2)),
                                    "seamount window")
views = []
for g, exaggeration in ((jd, JD211_EXAGGERATION), (sm, SEAMOUNT_EXAGGERATION)):
    ny, nx = g.heights.shape
    north = np.arange(ny) * g.resolution_m[1]
    east = np.arange(nx) * g.resolution_m[0]
    # render_surface takes NED: x north (columns of the mesh grid follow east)
    views.append(render.render_layers(
        [{"surface": (east, north, -g.heights.T)}],
        camera=render.Camera(z_exaggeration=exaggeration), title=f"{g.name} (z x{exaggeration:g})"))
image = np.concatenate(views, axis=1)
plt.figure(figsize=(14, 5)); plt.imshow(image); plt.axis("off")
figures.save_image(image, "fig00_seabed_sources_3d",
                   {"jd211_block": jd.stats(), "seamount_window": sm.stats(),
                    "image_std": float(image.std())}, CFG)

# %% [markdown]
# Optional: `STUDYUTILS_INTERACTIVE=1 jupyter lab` makes the seamount window above interactive (pyvista, trame); the study
# site (`make site`) shows it as an interactive vtk.js scene.

# %%
render.show_layers([{"surface": (east, north, -g.heights.T)}], camera=render.Camera(z_exaggeration=exaggeration),
                   title=f"{g.name} (z x{exaggeration:g})", static=False,
                   scene="fig00_seabed_sources")

# %% [markdown]
# ## Check: stated resolution and depth range against what was read
# Resolution within 1 % of the stated value, compared in the file's native unit (degrees are
# converted to metres only afterwards); shape exact; depth range within half the last digit the
# source states (JD211 is documented to 0.01 m, the GMT grids to the metre).

# %%
rows = []
for name, g in loaded.items():
    stated = grids.STATED[name]
    native = float(g.resolution_native.split()[0])
    want = stated.get("resolution_m", stated.get("resolution_deg", stated.get("resolution_arcmin")))
    res_ok = abs(native - want) <= 0.01 * want
    lo, hi = g.height_range_m
    tol = 0.5 * stated.get("depth_precision_m", 0.0)
    depth_ok = ("depth_min_m" not in stated) or (
        abs(lo - stated["depth_min_m"]) <= tol and abs(hi - stated["depth_max_m"]) <= tol)
    shape_ok = ("shape_rows_cols" not in stated) or list(g.heights.shape) == stated["shape_rows_cols"]
    rows.append((name, want, native, stated.get("depth_min_m"), lo, stated.get("depth_max_m"), hi,
                 res_ok and depth_ok and shape_ok))
print(f"{'grid':14s} {'stated res':>10s} {'read':>8s} {'stated min':>10s} {'read min':>9s} {'stated max':>10s} {'read max':>9s} ok")
for r in rows:
    print(f"{r[0]:14s} {r[1]:10g} {r[2]:8g} {str(r[3]):>10s} {r[4]:9.2f} {str(r[5]):>10s} {r[6]:9.2f} {r[7]}")
assert all(r[-1] for r in rows), "a grid does not match its documented resolution, shape or depth range"

# %% [markdown]
# ## Verdict
# The lines below are generated from this run's figure JSONs (`claims.show_verdict`), so they
# never go stale; the package versions of this run follow them.

# %%
from studyutils.study import claims
claims.show_verdict("fig00_seabed_sources")
figures.provenance(CFG)["packages"]
