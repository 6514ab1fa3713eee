"""Path metrics of Table III (paper Sec. VII-D).

For a path p_i (T, 3) in NED (z positive down, metres) sampled at times t_i (T,):

* length            L = sum_i |p_{i+1} - p_i|                                    (m)
* smoothness        J = sum_i |a_i|^2, a_i the second divided difference of p in time,
                    a_i = 2 [v_i - v_{i-1}] / (dt_{i-1} + dt_i), v_i = (p_{i+1} - p_i) / dt_i,
                    i.e. (p_{i+1} - 2 p_i + p_{i-1}) / dt^2 for a uniform dt: "the sum of the
                    squared accelerations in x, y and z along the path" (m^2 / s^4). It depends on
                    the sampling period, so compare paths sampled alike (the planner's 0.5 s).
                    Also the dt-free J_geo = sum_i |p_{i+1} - 2 p_i + p_{i-1}|^2 (m^2).
* depth variation   sum_i |z_{i+1} - z_i|                                        (m)
* distance to the terrain, min and mean over the path:
  (a) against the true seabed (a ``Surface``): the vertical clearance depth_at(x, y) - z, and the
      3-D distance to the nearest grid sample (x_j, y_j, depth_j) of the surface (a KD-tree; an
      upper bound on the distance to the meshed surface, off by at most half a cell diagonal,
      res / sqrt(2) on a flat seabed);
  (b) against a planning map (``lookup(x, y)['depth']``): the vertical clearance, with points on
      invalid cells left out and counted.
* share below the bound (beyond the paper): the share of the path's length flown over
  cells whose true depth is shallower than the map's lower confidence bound depth - k std, the
  bound the planner's clearance cost uses (``CostWeights.depth_sigma_k``); the two-sided share
  outside [depth - k std, depth + k std] is given beside it.

The paper's "distance to the terrain map" is not defined more closely; both readings are given.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def _path(t, path) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(path, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        raise ValueError(f"path must have shape (T >= 2, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("path contains NaN or inf")
    if t is None:
        return None, p
    t = np.asarray(t, dtype=np.float64)
    if t.shape != (len(p),) or not np.isfinite(t).all() or np.any(np.diff(t) <= 0):
        raise ValueError(f"t must be {len(p)} strictly increasing finite times, "
                         f"got shape {t.shape}")
    return t, p


def path_length(path) -> float:
    """sum |p_{i+1} - p_i| (m)."""
    _, p = _path(None, path)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def accelerations(t, path) -> np.ndarray:
    """(T - 2, 3) second divided differences of p in t (m/s^2); exact for a quadratic path."""
    t, p = _path(t, path)
    dt = np.diff(t)[:, None]                                        # (T - 1, 1)
    vel = np.diff(p, axis=0) / dt                                   # (T - 1, 3)
    return 2.0 * np.diff(vel, axis=0) / (dt[:-1] + dt[1:])          # (T - 2, 3)


def smoothness(t, path) -> float:
    """sum |a_i|^2 over the interior samples (m^2 / s^4); 0 for fewer than 3 samples."""
    return float((accelerations(t, path) ** 2).sum())


def smoothness_geometric(path) -> float:
    """dt-free sum |p_{i+1} - 2 p_i + p_{i-1}|^2 (m^2)."""
    _, p = _path(None, path)
    return float((np.diff(p, n=2, axis=0) ** 2).sum())


def depth_variation(path) -> float:
    """sum |z_{i+1} - z_i| (m), the total variation of depth."""
    _, p = _path(None, path)
    return float(np.abs(np.diff(p[:, 2])).sum())


def vertical_clearance(path, surface) -> np.ndarray:
    """(T,) depth_at(x, y) - z above the true seabed (m); NaN where the path leaves the window."""
    _, p = _path(None, path)
    inside = np.asarray(surface.contains(p[:, 0], p[:, 1]), dtype=bool)
    out = np.full(len(p), np.nan)
    if inside.any():
        out[inside] = surface.depth_at(p[inside, 0], p[inside, 1]) - p[inside, 2]
    return out


def surface_distance(path, surface) -> np.ndarray:
    """(T,) 3-D distance to the nearest grid sample of the true surface (m); NaN off the window.

    Only the samples within the largest vertical clearance (plus one cell) of the path's
    footprint can be nearest, so the KD-tree is built on that crop of the grid.
    """
    _, p = _path(None, path)
    vert = vertical_clearance(p, surface)
    inside = np.isfinite(vert)
    out = np.full(len(p), np.nan)
    if not inside.any():
        return out
    q = p[inside]
    reach = np.abs(vert[inside]).max() + 2 * surface.resolution_m
    xs, ys = surface.x, surface.y
    ix = (xs >= q[:, 0].min() - reach) & (xs <= q[:, 0].max() + reach)
    iy = (ys >= q[:, 1].min() - reach) & (ys <= q[:, 1].max() + reach)
    gx, gy = np.meshgrid(xs[ix], ys[iy], indexing="ij")
    pts = np.column_stack([gx.ravel(), gy.ravel(), surface.depth[np.ix_(ix, iy)].ravel()])
    out[inside], _ = cKDTree(pts).query(q)
    return out


def map_clearance(path, terrain_map) -> np.ndarray:
    """(T,) lookup(x, y)['depth'] - z above the planning map's seabed (m); NaN on invalid cells."""
    _, p = _path(None, path)
    L = terrain_map.lookup(p[:, 0], p[:, 1])
    valid = np.asarray(L["valid"], dtype=bool)
    return np.where(valid, np.asarray(L["depth"], dtype=np.float64) - p[:, 2], np.nan)


def bound_violation(path, terrain_map, surface, k: float) -> dict:
    """Share of the path's length over cells whose true depth lies outside the map's bound.

    Each segment p_i -> p_{i+1} is weighted by its 3-D length and judged at its midpoint:
    d_map, s2 = ``lookup`` 'depth' and 'variance' (std s = sqrt(s2)) and d_true =
    ``surface.depth_at``, depths positive down. The planner's clearance is taken to
    d_map - k s (seabed assumed shallower), so the unsafe side is

        below bound:       d_true < d_map - k s     (the seabed closer than the planner assumed)
        outside interval:  |d_true - d_map| > k s   (two-sided, for calibration)

    Segments over invalid (unknown) map cells or off the true window have no bound and are left
    out of both shares; their share of the length is returned.

    Parameters
    ----------
    path : (T >= 2, 3) NED positions (m); terrain_map : ``lookup(x, y)`` with 'depth',
    'variance', 'valid'; surface : the true seabed (``Surface``); k : std multiplier, >= 0.

    Returns
    -------
    dict: share_below_bound, share_outside_interval (of the length over known cells; NaN if
    none), share_unknown (of the whole length), true_clearance_min_m (``vertical_clearance``).
    """
    _, p = _path(None, path)
    if not (np.isfinite(k) and k >= 0):
        raise ValueError(f"k must be finite and >= 0, got {k!r}")
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)                # (T - 1,) m
    mid = 0.5 * (p[1:] + p[:-1])                                    # (T - 1, 3)
    L = terrain_map.lookup(mid[:, 0], mid[:, 1])
    d_map = np.asarray(L["depth"], dtype=np.float64)
    s = np.sqrt(np.maximum(np.asarray(L["variance"], dtype=np.float64), 0.0))
    known = (np.asarray(L["valid"], dtype=bool) & np.isfinite(d_map) & np.isfinite(s)
             & np.asarray(surface.contains(mid[:, 0], mid[:, 1]), dtype=bool))
    d_true = np.full(len(mid), np.nan)
    d_true[known] = surface.depth_at(mid[known, 0], mid[known, 1])
    below = known & (d_true < d_map - k * s)
    outside = known & (np.abs(d_true - d_map) > k * s)
    total, n_known = seg.sum(), seg[known].sum()
    share = (lambda m: float(seg[m].sum() / n_known)) if n_known > 0 else (lambda m: float("nan"))
    clear = vertical_clearance(p, surface)
    return {"share_below_bound": share(below), "share_outside_interval": share(outside),
            "share_unknown": float(1.0 - n_known / total) if total > 0 else float("nan"),
            "true_clearance_min_m": _min_mean(clear)[0]}


def _min_mean(d: np.ndarray) -> tuple[float, float]:
    ok = np.isfinite(d)
    return (float(d[ok].min()), float(d[ok].mean())) if ok.any() else (float("nan"),) * 2


def path_metrics(t, path, surface=None, terrain_map=None) -> dict:
    """All Table III metrics of one path (see the module docstring for the definitions).

    Parameters
    ----------
    t : (T,) strictly increasing times (s); path : (T, 3) NED positions (m).
    surface : optional studyutils.sim.terrain.Surface, the true seabed.
    terrain_map : optional planning map with ``lookup(x, y) -> {'depth', 'valid', ...}``.

    Returns
    -------
    dict: length_m, smoothness (sum |d2p/dt2|^2, m^2/s^4), smoothness_geometric_m2,
    depth_variation_m, duration_s, n_points, dt_median_s; with a surface:
    true_clearance_{min,mean}_m (vertical), true_distance_{min,mean}_m (3-D), n_outside_true;
    with a map: map_clearance_{min,mean}_m, n_invalid_map.
    """
    t, p = _path(t, path)
    out = {
        "length_m": path_length(p),
        "smoothness": smoothness(t, p),
        "smoothness_geometric_m2": smoothness_geometric(p),
        "depth_variation_m": depth_variation(p),
        "duration_s": float(t[-1] - t[0]),
        "n_points": int(len(p)),
        "dt_median_s": float(np.median(np.diff(t))),
    }
    if surface is not None:
        vert = vertical_clearance(p, surface)
        out["true_clearance_min_m"], out["true_clearance_mean_m"] = _min_mean(vert)
        out["true_distance_min_m"], out["true_distance_mean_m"] = \
            _min_mean(surface_distance(p, surface))
        out["n_outside_true"] = int((~np.isfinite(vert)).sum())
    if terrain_map is not None:
        mc = map_clearance(p, terrain_map)
        out["map_clearance_min_m"], out["map_clearance_mean_m"] = _min_mean(mc)
        out["n_invalid_map"] = int((~np.isfinite(mc)).sum())
    return out
