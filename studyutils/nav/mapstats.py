"""Statistics of terrain maps against a reference: the numbers of Figs. 7-9 and Table III's maps.

The paper checks its probabilistic terrain map (PTM, Sec. V; :mod:`studyutils.nav.ptm`) by the
global point map stitched from the frames (Fig. 7), the depth-error map of each method (Fig. 8)
and the depth, flatness and slope errors over the footprint of one frame (Fig. 9, Sec. VII-C).
This module computes those statistics from the layer dicts of :meth:`TerrainMap.layers`
(``depth`` (m), ``slope`` (rad), ``flatness`` (m), ``valid`` (bool), each (nx, ny)).

Conventions as in :mod:`studyutils.nav.ptm`: world NED (x north, y east, z down, depth
positive down); a pose is the 4 x 4 sensor-to-world matrix; layer axis 0 is north, axis 1
east, and cell (i, j) covers ``[x0 + i res, x0 + (i + 1) res) x [y0 + j res, y0 + (j + 1) res)``.
A signed depth error ``est - ref`` > 0 means the map lies deeper than the reference.
"""

from __future__ import annotations

import numpy as np

from studyutils.io.clouds import load_clouds, save_clouds
from studyutils.nav.ptm import PTMConfig, TerrainMap, build_map
from studyutils.recon import methods
from studyutils.recon.checkpoint import load_checkpoint
from studyutils.recon.uncertainty import check_samples, run_generators, sample_runs
from studyutils.study import paths
from studyutils.study.geometry import to_world


def _check_layers(est: dict, ref: dict, keys: tuple[str, ...]) -> None:
    for name, layers in (("est", est), ("ref", ref)):
        missing = [k for k in keys if k not in layers]
        if missing:
            raise ValueError(f"{name} lacks the layer(s) {missing} (pass TerrainMap.layers())")
    shapes = {np.shape(layers[k]) for layers in (est, ref) for k in keys}
    if len(shapes) != 1:
        raise ValueError(f"the layers of est and ref must share one (nx, ny) shape, got {sorted(shapes)}")


# ------------------------------------------------------------------ frames into the world (Fig. 7)
def stitch(frames_points, poses) -> np.ndarray:
    """The global point map of Fig. 7: every frame in the world with its pose, concatenated.

    ``frames_points``: F sensor-frame clouds (N_i, 3); ``poses``: (F, 4, 4). Returns
    (sum N_i, 3) world NED points, in frame order.
    """
    if len(frames_points) != len(poses) or len(poses) == 0:
        raise ValueError(f"need one pose per frame and at least one frame: {len(frames_points)} frames, "
                         f"{len(poses)} poses")
    return np.concatenate([to_world(p, T) for p, T in zip(frames_points, poses)])


def in_tile(points_world: np.ndarray, tile: tuple[float, float, float, float]) -> np.ndarray:
    """(N,) bool: the point lies in ``tile`` = (x0, x1, y0, y1), i.e. x0 <= x < x1, y0 <= y < y1."""
    points_world = np.asarray(points_world)
    if points_world.ndim != 2 or points_world.shape[1] < 2:
        raise ValueError(f"points_world must be (N, 2) or (N, 3), got {points_world.shape}")
    x0, x1, y0, y1 = tile
    x, y = points_world[:, 0], points_world[:, 1]
    return (x >= x0) & (x < x1) & (y >= y0) & (y < y1)


# -------------------------------------------------------------- depth error of a whole map (Fig. 8)
def depth_stats(est: dict, ref: dict, tile_cells: int, resolution_m: float,
                thresholds_m: tuple[float, ...] = (0.5, 1.0)) -> dict[str, float]:
    """Depth-error statistics of map ``est`` against ``ref`` over the cells both observe (Fig. 8).

    With ``e = est.depth - ref.depth`` on the cells valid in both (> 0: ``est`` lies deeper):

    * ``observed_share``: cells valid in both / ``tile_cells``;
    * ``mean_abs_m``, ``median_abs_m``, ``p95_abs_m``: of |e|; ``bias_m``: mean of e;
    * per threshold t (named with ``f"{t:g}"``): ``share_observed_under_{t}m`` = share of the
      compared cells with |e| < t; ``low_error_area_under_{t}m`` = those cells / ``tile_cells``
      (the paper's "deep blue regions": an unobserved cell is not low-error), and
      ``low_error_area_under_{t}m_m2`` the same area in m^2.

    Parameters
    ----------
    est, ref : layer dicts of :meth:`TerrainMap.layers` (``depth``, ``valid``), (nx, ny).
    tile_cells : number of cells the shares refer to (the notebooks: the cells of the true map).
    resolution_m : cell size (m), for the areas in m^2.
    thresholds_m : the |e| thresholds (m).

    Returns
    -------
    dict of floats, in the order above.
    """
    _check_layers(est, ref, ("depth", "valid"))
    if tile_cells <= 0:
        raise ValueError(f"tile_cells must be positive, got {tile_cells}")
    both = est["valid"] & ref["valid"]
    if not both.any():
        raise ValueError("est and ref share no observed cell: no depth error to measure")
    signed = (est["depth"] - ref["depth"])[both]  # (K,) > 0: the map lies deeper than the reference
    err = np.abs(signed)
    out = {"observed_share": float(both.sum() / tile_cells), "mean_abs_m": float(err.mean()),
           "bias_m": float(signed.mean()), "median_abs_m": float(np.median(err)),
           "p95_abs_m": float(np.percentile(err, 95))}
    for t in thresholds_m:
        out[f"share_observed_under_{t:g}m"] = float(np.mean(err < t))
        out[f"low_error_area_under_{t:g}m"] = float((err < t).sum() / tile_cells)
        out[f"low_error_area_under_{t:g}m_m2"] = float((err < t).sum() * resolution_m ** 2)
    return out


# ------------------------------------------------------ layer errors over one footprint (Fig. 9)
def layer_errors(est: dict, ref: dict) -> dict[str, np.ndarray]:
    """(nx, ny) absolute errors of the depth (m), flatness (m) and slope (deg) layers.

    NaN where either map leaves the layer undefined (unobserved cell, or a plane-fit window
    with too few cells for slope and flatness).
    """
    _check_layers(est, ref, ("depth", "flatness", "slope"))
    return {"depth": np.abs(est["depth"] - ref["depth"]), "flatness": np.abs(est["flatness"] - ref["flatness"]),
            "slope": np.degrees(np.abs(est["slope"] - ref["slope"]))}


def region_stats(est: dict, ref: dict, mask: np.ndarray, depth_tol_m: float = 1.0, flat_tol_m: float = 0.25,
                 flat_tol_paper: float = 5.0, slope_tol_rad: float = 0.25, slope_tol_deg: float = 5.0) -> dict:
    """Fig. 9's statistics of the layer errors of ``est`` against ``ref`` over the cells of ``mask``.

    Each layer's errors (:func:`layer_errors`) are taken on the cells of ``mask`` where they are
    defined. The paper's bounds are 1 m (depth), 5 (flatness, no unit given) and 0.25 (slope,
    read as rad); the keys carry the tolerances (``f"{tol:g}"``):

    * ``observed_share``: share of the mask's cells that ``est`` observes;
      ``cells_depth``, ``cells_slope``: cells with a defined depth / slope error;
    * ``depth_mean_m``, ``depth_share_under_{depth_tol_m}m``;
    * ``flatness_mean_m``, ``flatness_share_under_{flat_tol_m}m``,
      ``flatness_share_under_{flat_tol_paper}m``;
    * ``slope_mean_deg``, ``slope_mean_rad``, ``slope_share_under_{slope_tol_rad}rad``,
      ``slope_share_under_{slope_tol_deg}deg``;
    * ``true_flatness_median_m``, ``true_slope_median_deg``: medians of ``ref``'s layers on the
      mask (NaN ignored), the scale the errors compare with.

    Parameters
    ----------
    est, ref : layer dicts of :meth:`TerrainMap.layers`, (nx, ny).
    mask : (nx, ny) bool, the cells of the region (e.g. :func:`footprint_cells`).

    Returns
    -------
    dict of floats and ints, in the order above.
    """
    _check_layers(est, ref, ("depth", "flatness", "slope", "valid"))
    mask = np.asarray(mask)
    if mask.dtype != bool or mask.shape != np.shape(est["depth"]):
        raise ValueError(f"mask must be a bool array of the layers' shape {np.shape(est['depth'])}, "
                         f"got {mask.dtype} {mask.shape}")
    if not mask.any():
        raise ValueError("the region (mask) holds no cell")
    err = layer_errors(est, ref)
    d, f, s = (err[key][mask & np.isfinite(err[key])] for key in ("depth", "flatness", "slope"))
    if len(d) == 0:
        raise ValueError("est and ref share no observed cell in the region: no layer error to measure")
    return {"observed_share": float(np.mean(est["valid"][mask])), "cells_depth": len(d), "cells_slope": len(s),
            "depth_mean_m": float(d.mean()), f"depth_share_under_{depth_tol_m:g}m": float(np.mean(d < depth_tol_m)),
            "flatness_mean_m": float(f.mean()), f"flatness_share_under_{flat_tol_m:g}m": float(np.mean(f < flat_tol_m)),
            f"flatness_share_under_{flat_tol_paper:g}m": float(np.mean(f < flat_tol_paper)),
            "slope_mean_deg": float(s.mean()), "slope_mean_rad": float(np.radians(s.mean())),
            f"slope_share_under_{slope_tol_rad:g}rad": float(np.mean(s < np.degrees(slope_tol_rad))),
            f"slope_share_under_{slope_tol_deg:g}deg": float(np.mean(s < slope_tol_deg)),
            "true_flatness_median_m": float(np.nanmedian(ref["flatness"][mask])),
            "true_slope_median_deg": float(np.degrees(np.nanmedian(ref["slope"][mask])))}


def footprint_cells(points_world: np.ndarray, config: PTMConfig, bin_cells: int) -> tuple[np.ndarray, np.ndarray]:
    """The map cells a frame covers (Fig. 9's "one frame"), rasterised in bins of cells.

    The map is cut into square bins of ``bin_cells`` x ``bin_cells`` cells (the last bin of a
    side may be shorter); a cell belongs to the footprint when its bin holds at least one of
    the points. Bins smooth the gaps between a sparse frame's points.

    Parameters
    ----------
    points_world : (N, 3) or (N, 2) world NED points of the frame (m), e.g. its noise-free GT.
    config : the map's :class:`PTMConfig` (origin ``x0_m``, ``y0_m``, ``resolution_m``, ``n_cells``).
    bin_cells : bin side in cells (>= 1).

    Returns
    -------
    region : (n, n) bool, the footprint's cells.
    inside : (N,) bool, the points that fall in the map's tile (the others are left out).
    """
    points_world = np.asarray(points_world)
    if points_world.ndim != 2 or points_world.shape[1] < 2 or len(points_world) == 0:
        raise ValueError(f"points_world must be a non-empty (N, 2) or (N, 3) array, got {points_world.shape}")
    b = int(bin_cells)
    if b < 1:
        raise ValueError(f"bin_cells must be >= 1, got {bin_cells}")
    res, n = config.resolution_m, config.n_cells
    ci = np.floor((points_world[:, 0] - config.x0_m) / res).astype(int)  # (N,) cell north
    cj = np.floor((points_world[:, 1] - config.y0_m) / res).astype(int)  # (N,) cell east
    inside = (ci >= 0) & (ci < n) & (cj >= 0) & (cj < n)
    bins = np.zeros((-(-n // b), -(-n // b)), bool)  # (ceil(n / b), ceil(n / b))
    bins[ci[inside] // b, cj[inside] // b] = True
    region = bins[np.arange(n)[:, None] // b, np.arange(n)[None, :] // b]  # (n, n)
    return region, inside


# ---------------------------------------------------------- the map along a route (Table III)
def corridor_points(start_xy, goal_xy, half_width_m: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 2) points drawn uniformly from the rectangle around the straight route start -> goal.

    ``p = start + u (goal - start) + v n_hat`` with ``u ~ U(0, 1)``, ``v ~ U(-w, w)`` (drawn in
    that order: all u, then all v) and ``n_hat`` the unit normal of the route in the
    north-east plane. ``start_xy``, ``goal_xy``: (2,) north, east (m).
    """
    start_xy, goal_xy = np.asarray(start_xy, dtype=float), np.asarray(goal_xy, dtype=float)
    if start_xy.shape != (2,) or goal_xy.shape != (2,):
        raise ValueError(f"start_xy and goal_xy must be (2,) north, east, got {start_xy.shape}, {goal_xy.shape}")
    length = float(np.linalg.norm(goal_xy - start_xy))
    if length == 0.0 or half_width_m <= 0 or n < 1:
        raise ValueError(f"need start != goal, half_width_m > 0 and n >= 1 (length {length}, "
                         f"half_width_m {half_width_m}, n {n})")
    u, v = rng.uniform(0.0, 1.0, n), rng.uniform(-half_width_m, half_width_m, n)
    normal = np.array([-(goal_xy - start_xy)[1], (goal_xy - start_xy)[0]]) / length
    return start_xy + u[:, None] * (goal_xy - start_xy) + v[:, None] * normal  # (n, 2)


def lookup_depth_errors(tmap: TerrainMap, xy: np.ndarray, true_depth: np.ndarray) -> dict[str, float]:
    """Depth error of a map's look-up (:meth:`TerrainMap.lookup`, bilinear) at points ``xy``.

    ``xy``: (K, 2) north, east (m); ``true_depth``: (K,) the reference depth there (m). Over the
    points where the look-up is valid, with ``e = lookup depth - true depth``: ``lookup_valid``
    (share of valid points), ``depth_error_mean_m`` (mean e), ``depth_error_abs_mean_m`` and
    ``depth_error_abs_p99_m`` (of |e|).
    """
    xy, true_depth = np.asarray(xy), np.asarray(true_depth)
    if xy.ndim != 2 or xy.shape[1] != 2 or true_depth.shape != (len(xy),):
        raise ValueError(f"xy must be (K, 2) and true_depth (K,), got {xy.shape} and {true_depth.shape}")
    L = tmap.lookup(xy[:, 0], xy[:, 1])
    if not L["valid"].any():
        raise ValueError("the map is valid at none of the points: no depth error to measure")
    err = L["depth"][L["valid"]] - true_depth[L["valid"]]  # (K_valid,)
    return {"lookup_valid": float(L["valid"].mean()), "depth_error_mean_m": float(err.mean()),
            "depth_error_abs_mean_m": float(np.abs(err).mean()),
            "depth_error_abs_p99_m": float(np.percentile(np.abs(err), 99))}


# -------------------------------------------------- uncertainty: calibration and weighted fusion
def _gaussian_coverage(k: np.ndarray) -> np.ndarray:
    """P(|Z| <= k) for a standard normal Z: erf(k / sqrt 2)."""
    from scipy.special import erf

    return erf(np.asarray(k, dtype=np.float64) / np.sqrt(2.0))


def calibration(est: dict, truth_depth: np.ndarray, ks=(0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0),
                mask: np.ndarray | None = None) -> dict:
    """How well a map's standard deviation covers its depth error against the true seabed.

    Over the cells where the map is valid with a finite positive variance, the truth is finite
    and ``mask`` holds: ``z = |depth - truth| / sqrt(variance)``. A calibrated Gaussian map has
    ``P(z <= k) = erf(k / sqrt 2)`` (68.3 % at k = 1, 95.4 % at k = 2).

    Parameters
    ----------
    est : layer dict of :meth:`TerrainMap.layers` (``depth``, ``variance``, ``valid``), (nx, ny).
    truth_depth : (nx, ny) true depth at the cell centres (m), NaN where unknown.
    ks : the multiples of the standard deviation for the reliability diagram.
    mask : optional (nx, ny) bool, the cells to use.

    Returns
    -------
    dict: ``cells``; ``within_1sigma``, ``within_2sigma`` (observed shares); ``expected_1sigma``,
    ``expected_2sigma``; ``std_median_m``; ``abs_error_median_m``; ``z_median``; and the
    reliability diagram ``ks``, ``expected`` (erf(k / sqrt 2)), ``observed`` (lists), with
    ``reliability_gap`` = mean |observed - expected| over the ks (0: calibrated).
    """
    _check_layers(est, {"depth": truth_depth}, ("depth",))
    for key in ("variance", "valid"):
        if key not in est:
            raise ValueError(f"est lacks the layer {key!r} (pass TerrainMap.layers())")
    var = np.asarray(est["variance"], dtype=np.float64)
    use = est["valid"] & np.isfinite(var) & (var > 0) & np.isfinite(truth_depth) & np.isfinite(est["depth"])
    if mask is not None:
        mask = np.asarray(mask)
        if mask.dtype != bool or mask.shape != use.shape:
            raise ValueError(f"mask must be a bool array of shape {use.shape}, got {mask.dtype} {mask.shape}")
        use &= mask
    if not use.any():
        raise ValueError("no cell holds a valid depth, a positive variance and a true depth: nothing to calibrate")
    err = np.abs(est["depth"][use] - truth_depth[use])  # (C,) m
    std = np.sqrt(var[use])
    z = err / std
    ks = np.asarray(ks, dtype=np.float64)
    if ks.ndim != 1 or len(ks) == 0 or not (np.isfinite(ks).all() and (ks > 0).all()):
        raise ValueError(f"ks must be a non-empty 1-D array of positive numbers, got {ks!r}")
    observed = (z[:, None] <= ks[None, :]).mean(axis=0)
    expected = _gaussian_coverage(ks)
    return {"cells": int(use.sum()), "within_1sigma": float(np.mean(z <= 1.0)), "within_2sigma": float(np.mean(z <= 2.0)),
            "expected_1sigma": float(_gaussian_coverage(1.0)), "expected_2sigma": float(_gaussian_coverage(2.0)),
            "std_median_m": float(np.median(std)), "abs_error_median_m": float(np.median(err)),
            "z_median": float(np.median(z)), "ks": ks.tolist(), "expected": expected.tolist(),
            "observed": observed.tolist(), "reliability_gap": float(np.mean(np.abs(observed - expected)))}


def depth_error_on(est: dict, truth_depth: np.ndarray, cells: np.ndarray) -> dict[str, float]:
    """|depth - truth| statistics (m) over the bool (nx, ny) ``cells``: mean, median, p95, bias."""
    cells = np.asarray(cells)
    if cells.dtype != bool or cells.shape != np.shape(est["depth"]) or not cells.any():
        raise ValueError("cells must be a non-empty bool mask of the layers' shape")
    e = (est["depth"] - truth_depth)[cells]
    if not np.isfinite(e).all():
        raise ValueError("the map or the truth is undefined on some of the given cells")
    a = np.abs(e)
    return {"cells": int(cells.sum()), "mean_abs_m": float(a.mean()), "median_abs_m": float(np.median(a)),
            "p95_abs_m": float(np.percentile(a, 95)), "bias_m": float(e.mean())}


def fusion_comparison(frames_points, poses, variances, config: PTMConfig, truth_depth: np.ndarray,
                      ks=(0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0)) -> dict:
    """The same frames fused with and without their per-point variances, against the truth.

    * ``weighted``: each point enters the Kalman fusion with its own variance (``variances``:
      per frame an (N_i,) array, m^2; from the diffusion model's spread or the sonar model);
    * ``unweighted``: every point with one variance, the mean of all of them (the same overall
      confidence, so the gate and the clamps see the same scale, but no weighting).

    Depth errors are compared on the cells valid in both maps (and in the truth), so the two
    rows count the same cells; calibration (:func:`calibration`) is over each map's own cells.

    Parameters
    ----------
    frames_points : F sensor-frame clouds (N_i, 3); poses : (F, 4, 4); variances : F arrays (N_i,).
    config : the maps' :class:`PTMConfig`. truth_depth : (n, n) true depth at the cell centres.

    Returns
    -------
    {"weighted": {"depth": ..., "calibration": ...}, "unweighted": {...}, "common_cells": int,
    "mean_variance_m2": float}
    """
    if len(variances) != len(frames_points):
        raise ValueError(f"need one variance array per frame: {len(variances)} for {len(frames_points)} frames")
    flat = np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in variances])
    if not (np.isfinite(flat).all() and (flat > 0).all()):
        raise ValueError("variances must be finite and > 0")
    mean_var = float(flat.mean())
    maps = {"weighted": build_map(frames_points, poses, config, variances=list(variances)).layers(),
            "unweighted": build_map(frames_points, poses, config,
                                    variances=[np.full(len(p), mean_var) for p in frames_points]).layers()}
    common = maps["weighted"]["valid"] & maps["unweighted"]["valid"] & np.isfinite(truth_depth)
    if not common.any():
        raise ValueError("the weighted and unweighted maps share no cell with the truth")
    out = {name: {"depth": depth_error_on(lay, truth_depth, common), "calibration": calibration(lay, truth_depth, ks)}
           for name, lay in maps.items()}
    out.update(common_cells=int(common.sum()), mean_variance_m2=mean_var)
    return out


def spread_frames(method: str, ds, indices, cfg, samples: int, train_family: str = "ur", seed: int = 0,
                  steps: int | None = None, guidance: float | None = None, cache: bool = True,
                  progress: bool = False, sampling=None) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """S reverse runs per frame of a diffusion method: run 0's points and their world-depth variance.

    For each frame index i of ``ds`` (an :class:`~studyutils.sim.dataset.MBESDataset`):
    :func:`studyutils.recon.uncertainty.sample_runs` with ``samples`` generators of stream
    ``f"mapstats/spread/{method}/{i}"``, then ``points`` = run 0 (sensor frame, (M, 3)) and
    ``variance`` = the spread of each point's world depth over the runs,
    :meth:`~studyutils.recon.uncertainty.PointUncertainty.vertical_variance` with the frame's
    odometry rotation (m^2, ddof = 1; without any floor). The sampling setting is
    :func:`~studyutils.recon.methods.sampling_for`'s (``sampling``, ``steps``, ``guidance``).
    Cached on disk beside the reconstructions of
    :func:`studyutils.recon.methods.reconstruct_frames`, under their key
    (:func:`~studyutils.recon.methods.cache_key`: method, dataset, frames, seed, sizes, every
    sampling setting, checkpoint sha256, model code) plus the sample count.

    Returns
    -------
    points : list of (M, 3); variance : list of (M,).
    """
    from tqdm.auto import tqdm

    samples = check_samples(samples)
    if samples < 2:
        raise ValueError("a spread needs samples >= 2")
    if method not in methods.DIFFUSION:
        raise ValueError(f"spread_frames needs a diffusion method ({', '.join(methods.DIFFUSION)}), got {method!r}")
    indices = [int(i) for i in indices]
    sampling = methods.sampling_for(method, cfg, train_family, sampling=sampling, sample_steps=steps,
                                    guidance=guidance)
    ckpt = methods.checkpoint_path(method, cfg, train_family)
    if not ckpt.is_file():
        load_checkpoint(ckpt)  # the clear "no checkpoint" error
    past = methods.default_past(method, cfg, train_family)
    key = methods.cache_key(method, ds, indices, cfg, train_family, seed, sampling, extra={"samples": samples},
                            past=past)
    path = paths.cache_dir() / "recon" / f"{method}_spread{samples}_{key}.npz"
    if cache and path.is_file():
        return load_clouds(path, "points", "variance")
    recon = methods.diffusion_model(method, cfg, train_family)
    m = cfg.data.points_out
    pts, var = [], []
    for i in tqdm(indices, desc=f"{methods.LABELS[method]} x {samples} runs", disable=not progress):
        frame, prev = methods.model_inputs(ds, i, cfg, past=past)  # with the checkpoint's past frames
        unc = sample_runs(recon, recon.prepare(frame), recon.prepare(prev),
                          run_generators(seed, f"mapstats/spread/{method}/{i}", samples), sampling, points=m)
        pts.append(unc.first)
        var.append(unc.vertical_variance(ds.poses[i][:3, :3]))
    if cache:
        save_clouds(path, points=pts, variance=var)
    return pts, var
