"""The elevation layers of the terrain map: Kalman depth, variance, slope, flatness (paper Sec. V).

* **Elevation** (Fankhauser et al. 2018, their ``ElevationMap::add``): per cell a depth mean
  ``h`` and variance ``s2``, fused point by point in arrival order with the static 1-D Kalman
  rule ``h+ = (s2 z + s2_p h) / (s2 + s2_p)``, ``s2+ = s2 s2_p / (s2 + s2_p)``, a Mahalanobis
  gate and variance clamps (:func:`fuse_scan`), vectorised and exactly equal to the scalar rule
  applied point by point; each point's variance from the sonar model (:func:`point_variance`).
* **Slope and flatness** from a least-squares plane fit over a k x k window of observed cells
  (box filters of the plane-fit moments, :func:`plane_fit`).

Parameters come from a :class:`studyutils.nav.ptm.PTMConfig`; the layers are assembled by
:class:`studyutils.nav.ptm.TerrainMap`. Conventions as there: world NED, depth positive down,
layer arrays (nx, ny) with axis 0 north.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import correlate1d

from studyutils.nav.ptm_config import PTMConfig
from studyutils.sim.sonar import range_sigma


# ---------------------------------------------------------------------------------------------
# Elevation layer (Fankhauser et al. 2018)

@dataclass(frozen=True)
class UpdateStats:
    """What one frame did: point counts per branch of the fusion rule (:func:`fuse_scan`)."""

    n_points: int = 0  # points given
    n_outside: int = 0  # outside the tile, ignored
    n_new: int = 0  # first observation of a cell
    n_fused: int = 0  # Kalman update
    n_ignored: int = 0  # gated, same scan, deeper than the cell: dropped
    n_replaced: int = 0  # gated, same scan, shallower: replaces the cell
    n_inflated: int = 0  # gated against an earlier scan: variance += multi_height_noise
    n_invalidated: int = 0  # cells whose variance passed max_variance_m2


def point_variance(points_sensor: np.ndarray, rotation: np.ndarray, config: PTMConfig) -> np.ndarray:
    """Vertical variance (M,) in m^2 of sonar points (M, 3) in the sensor frame.

    ``s2_p = (cos(phi) sigma_R(R))^2 + (R sin(phi) sigma_theta)^2 + floor``: the sonar model's
    total propagated uncertainty (sim.sonar docstring) with R the slant range and phi the beam's
    angle from the world vertical (``rotation`` (3, 3) sensor-to-world), i.e. the incidence on
    a flat seabed (the map does not know the true normal), plus ``variance_floor_m2``.
    """
    r = np.linalg.norm(points_sensor, axis=1)
    vert = np.abs(points_sensor @ np.asarray(rotation)[2])  # world-z component, (M,)
    cos_phi = np.divide(vert, r, out=np.ones_like(r), where=r > 0)
    sin_phi = np.sqrt(np.clip(1.0 - cos_phi ** 2, 0.0, None))
    sig_theta = math.radians(config.sonar.angle_sigma_deg)
    return ((cos_phi * range_sigma(config.sonar, r)) ** 2 + (r * sin_phi * sig_theta) ** 2
            + config.variance_floor_m2)


def fuse_scan(height: np.ndarray, variance: np.ndarray, cell: np.ndarray, z: np.ndarray,
              var_z: np.ndarray, config: PTMConfig) -> tuple[np.ndarray, dict]:
    """Fuse one scan into flat cell arrays in place, exactly as the scalar rule point by point.

    The scalar rule (Fankhauser et al. 2018, ``ElevationMap::add``; NED, so "higher" = smaller
    depth), for each point (cell c, depth z, variance s2_p) in order, with cell state (h, s2):

    1. c unobserved (NaN): h = z, s2 = s2_p.
    2. d = |z - h| / sqrt(s2 + s2_p) (``gate_variance="cell"``: sqrt(s2)); if d > threshold:
       c already changed in this scan and z > h (deeper): drop the point; c changed in this scan
       and z < h: h = a h + (1 - a) z, s2 = a s2 + (1 - a) s2_p (a = ``replace_alpha``: the top
       surface wins, the conservative one for an AUV); otherwise s2 += multi_height_noise.
    3. else Kalman: h = (s2 z + s2_p h) / (s2 + s2_p), s2 = s2 s2_p / (s2 + s2_p).

    After the scan (Fankhauser's ``clean``): s2 < min_variance -> min_variance; s2 >
    max_variance -> the cell is unobserved again. "Changed in this scan" = cases 1, 2-replace, 3
    (Fankhauser stamps time only in case 3; we count every change, so one scan = one call).

    Vectorisation: points are grouped by cell (stable sort keeps their order) and the loop runs
    over the rank within the cell, all cells at once; each cell sees the same float operations
    in the same order as the scalar loop, so the result is bit-for-bit equal. Cost: one pass of
    a few array operations per rank (the most points any cell receives in this scan).

    Parameters
    ----------
    height, variance : (C,) float64, modified in place; NaN = unobserved.
    cell : (M,) int, flat cell index of each point. z, var_z : (M,) depth (m) and variance (m^2).

    Returns
    -------
    touched : (T,) unique cells touched. counts : dict of the branch counts (UpdateStats names).
    """
    order = np.argsort(cell, kind="stable")
    cs, zs, ss = cell[order], z[order], var_z[order]
    ucell, start, count = np.unique(cs, return_index=True, return_counts=True)
    g = np.argsort(-count, kind="stable")  # groups by decreasing count: active ones are a prefix
    ucell, start, count = ucell[g], start[g], count[g]
    h, s2, in_scan = height[ucell].copy(), variance[ucell].copy(), np.zeros(len(ucell), bool)
    max_count = int(count[0]) if len(count) else 0
    n_active = np.searchsorted(-count, -np.arange(1, max_count + 1), side="right")  # #(count > r)
    stats = dict(n_new=0, n_fused=0, n_ignored=0, n_replaced=0, n_inflated=0)
    thr, a, q = config.mahalanobis_threshold, config.replace_alpha, config.multi_height_noise_m2
    with np.errstate(invalid="ignore", divide="ignore"):
        for r, n in enumerate(n_active):  # n cells hold a point of rank r
            zz, sp = zs[start[:n] + r], ss[start[:n] + r]
            hh, vv, ins = h[:n], s2[:n], in_scan[:n]
            empty = np.isnan(hh)
            gvar = vv + sp if config.gate_variance == "innovation" else vv
            gated = ~empty & (np.abs(zz - hh) / np.sqrt(gvar) > thr)
            deeper = zz > hh  # NED: the point lies below the cell's surface
            ignore = gated & ins & deeper
            replace = gated & ins & ~deeper
            inflate = gated & ~ins
            fuse = ~empty & ~gated
            new_h = np.where(empty, zz, np.where(replace, a * hh + (1.0 - a) * zz,
                                                 np.where(fuse, (vv * zz + sp * hh) / (vv + sp), hh)))
            new_v = np.where(empty, sp, np.where(replace, a * vv + (1.0 - a) * sp,
                                                 np.where(fuse, (sp * vv) / (sp + vv),
                                                          np.where(inflate, vv + q, vv))))
            h[:n], s2[:n], in_scan[:n] = new_h, new_v, ins | empty | replace | fuse
            for key, m in (("n_new", empty), ("n_fused", fuse), ("n_ignored", ignore),
                           ("n_replaced", replace), ("n_inflated", inflate)):
                stats[key] += int(m.sum())
    s2 = np.where(s2 < config.min_variance_m2, config.min_variance_m2, s2)
    drop = s2 > config.max_variance_m2
    h[drop], s2[drop] = np.nan, np.nan
    stats["n_invalidated"] = int(drop.sum())
    height[ucell], variance[ucell] = h, s2
    return ucell, stats


# ---------------------------------------------------------------------------------------------
# Slope and flatness from a local plane fit

def plane_fit(depth: np.ndarray, valid: np.ndarray, window_cells: int, resolution_m: float,
              min_cells: int = 6, z_ref: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Slope (rad) and flatness (m) of the least-squares plane over a k x k window of cells.

    For each observed cell p, fit ``z = a + b dx + c dy`` to the observed cells q of its window
    (dx, dy the offsets in cells); the moments ``sum_q dx^i dy^j z^l`` are box filters
    (separable ``correlate1d``, zero outside the map). Then

    * slope = arctan |grad h| = acos(n_z), with the normal n ~ (-b/res, -c/res, 1) (grid_map's
      ``NormalVectorsFilter`` + ``slope = acos(n_z)``, nav-anchors 1.6);
    * flatness = sqrt(RSS / (n - 3)), the unbiased RMS of the vertical plane-fit residuals in
      metres (0 on a plane, the noise std on a noisy plane). The perpendicular RMS is this times
      cos(slope). The paper gives no formula for its flatness layer (its Fig. 9 errors, mean
      2.31, are unitless); ours is the roughness of the traversability filters: large = rough,
      "non-flat", where terrain-matching navigation has features to match.

    Parameters
    ----------
    depth : (nx, ny) float64, m (NaN where unobserved). valid : (nx, ny) bool.
    window_cells : odd k >= 3. min_cells : fewest observed cells in a window for a fit (>= 4).
    z_ref : depth subtracted before the moments (conditioning); default the mean depth.

    Returns
    -------
    slope, flatness : (nx, ny) float64, NaN where the cell is unobserved or the fit is
    under-determined (fewer than ``min_cells`` cells, or collinear ones).
    """
    k = int(window_cells)
    w = valid.astype(np.float64)
    if z_ref is None:
        z_ref = float(np.mean(depth[valid])) if valid.any() else 0.0
    z = np.where(valid, depth - z_ref, 0.0)
    one, off = np.ones(k), np.arange(k, dtype=np.float64) - k // 2

    def box(arr, kx, ky):  # sum over the window of arr * kx[dx] * ky[dy]
        return correlate1d(correlate1d(arr, kx, axis=0, mode="constant"), ky, axis=1, mode="constant")

    n = box(w, one, one)
    with np.errstate(invalid="ignore", divide="ignore"):
        mx, my, mz = box(w, off, one) / n, box(w, one, off) / n, box(z, one, one) / n
        cxx = box(w, off ** 2, one) / n - mx * mx
        cyy = box(w, one, off ** 2) / n - my * my
        cxy = box(w, off, off) / n - mx * my
        cxz = box(z, off, one) / n - mx * mz
        cyz = box(z, one, off) / n - my * mz
        czz = box(z * z, one, one) / n - mz * mz
        det = cxx * cyy - cxy * cxy
        ok = valid & (n >= max(min_cells, 4) - 0.5) & (det > 1e-9)
        b = (cyy * cxz - cxy * cyz) / det  # dz per cell north
        c = (cxx * cyz - cxy * cxz) / det  # dz per cell east
        rss = n * np.clip(czz - b * cxz - c * cyz, 0.0, None)
        slope = np.where(ok, np.arctan(np.hypot(b, c) / resolution_m), np.nan)
        flat = np.where(ok, np.sqrt(rss / (n - 3.0)), np.nan)
    return slope, flat
