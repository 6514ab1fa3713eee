"""The occupancy layer of the terrain map: OctoMap log-odds voxels (paper Sec. V; Hornung et al. 2013).

Per-voxel log-odds ``L <- clamp(L + l_hit | l_miss)`` along each ray from the sensor origin to a
return, one update per voxel and scan, occupied wins over free (reference/nav-anchors.md sec. 2).
Two backends with the same methods (``insert``, ``logodds``, ``occupancy``, ``labels``):

* :class:`OctoMapOccupancy`, the real OctoMap (``octomap-python``, an optional dependency);
* :class:`NumpyOccupancy`, a dense log-odds grid over a bounded z band, with the exact ray
  traversal :func:`ray_keys` (the test oracle).

Both read their parameters (hit, miss, clamps, threshold, voxel size) from a
:class:`studyutils.nav.ptm.PTMConfig`. World NED coordinates, metres.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from studyutils.nav.ptm import PTMConfig


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


class _Occupancy:
    """Shared interface: ``insert(points_world, origin)``, ``occupancy(points)``, ``labels``."""

    def __init__(self, config: PTMConfig) -> None:
        self.resolution_m = config.occupancy_resolution_m
        self.l_hit, self.l_miss = _logit(config.prob_hit), _logit(config.prob_miss)
        self.l_min, self.l_max = _logit(config.clamp_min), _logit(config.clamp_max)
        self.l_thres = _logit(config.occupancy_threshold)
        self.max_range_m = config.occupancy_max_range_m

    def insert(self, points_world: np.ndarray, origin: np.ndarray) -> None:
        """Insert one scan: rays from ``origin`` (3,) to the hits ``points_world`` (M, 3), m."""
        raise NotImplementedError

    def logodds(self, points: np.ndarray) -> np.ndarray:
        """(K,) log-odds of the voxels holding ``points`` (K, 3); NaN where unknown."""
        raise NotImplementedError

    def nbytes(self) -> int:
        raise NotImplementedError

    def labels(self, points: np.ndarray) -> np.ndarray:
        """(K,) int8: 1 occupied, 0 free, -1 unknown (OctoMap's ``getLabels`` convention)."""
        logodds = self.logodds(points)
        out = np.full(len(logodds), -1, np.int8)
        known = np.isfinite(logodds)
        out[known] = (logodds[known] >= self.l_thres).astype(np.int8)
        return out

    def occupancy(self, points: np.ndarray) -> np.ndarray:
        """(K,) occupancy probability of the voxels holding ``points`` (K, 3); NaN if unknown."""
        return 1.0 / (1.0 + np.exp(-self.logodds(points)))


class OctoMapOccupancy(_Occupancy):
    """The real OctoMap (``octomap-python``) with the config's hit, miss and clamp values."""

    def __init__(self, config: PTMConfig) -> None:
        super().__init__(config)
        import octomap  # optional dependency, imported only when this backend is used

        self._octomap = octomap
        self.tree = octomap.OcTree(self.resolution_m)
        self.tree.setProbHit(config.prob_hit)
        self.tree.setProbMiss(config.prob_miss)
        self.tree.setClampingThresMin(config.clamp_min)
        self.tree.setClampingThresMax(config.clamp_max)
        self.tree.setOccupancyThres(config.occupancy_threshold)

    def insert(self, points_world: np.ndarray, origin: np.ndarray) -> None:
        """One scan: rays from ``origin`` (3,) to ``points_world`` (M, 3), metres, NED."""
        self.tree.insertPointCloud(np.ascontiguousarray(points_world, np.float64),
                                   np.ascontiguousarray(origin, np.float64), maxrange=float(self.max_range_m))

    def logodds(self, points: np.ndarray) -> np.ndarray:
        """(K,) log-odds of the leaves holding ``points``; NaN where unknown. One ``search`` per
        known point (a Python loop): query few points, never the whole tree in a loop."""
        pts = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
        out = np.full(len(pts), np.nan)
        for k in np.flatnonzero(self.tree.getLabels(pts) != -1):
            out[k] = self.tree.search(pts[k]).getLogOdds()
        return out

    def nbytes(self) -> int:
        return int(self.tree.memoryUsage())


def ray_keys(origin: np.ndarray, ends: np.ndarray, resolution_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxel keys (integer ``floor(coord / res)``) that rays from ``origin`` to ``ends`` cross.

    Exact traversal (Amanatides and Woo): every crossing of a voxel plane by a ray closes one
    segment, whose midpoint names the voxel traversed; the segment after the last crossing is
    the end voxel, excluded from the free set as in OctoMap's ``computeRayKeys``. Degenerate
    rays through a voxel edge or corner may name a different (adjacent) voxel than OctoMap.

    Returns
    -------
    free : (F, 3) int64, free keys (with repeats); end : (M, 3) int64, the end voxels.
    """
    o = np.asarray(origin, np.float64) / resolution_m  # (3,) in voxel units
    e = np.asarray(ends, np.float64) / resolution_m  # (M, 3)
    d = e - o
    ko, ke = np.floor(o), np.floor(e)
    ray_ids, ts = [], []
    for a in range(3):
        lo = np.where(d[:, a] > 0, ko[a] + 1, ke[:, a] + 1)  # first plane index crossed
        n = np.abs(ke[:, a] - ko[a]).astype(np.int64)  # planes crossed along axis a
        rid = np.repeat(np.arange(len(e)), n)
        first = np.repeat(np.cumsum(n) - n, n)
        plane = lo[rid] + (np.arange(n.sum()) - first)
        ray_ids.append(rid)
        ts.append((plane - o[a]) / d[rid, a])
    rid, t = np.concatenate(ray_ids), np.concatenate(ts)
    order = np.lexsort((t, rid))
    rid, t = rid[order], t[order]
    t_prev = np.concatenate([[0.0], t[:-1]])
    t_prev[np.r_[True, rid[1:] != rid[:-1]]] = 0.0  # each ray starts at its origin
    mid = 0.5 * (t_prev + t)
    free = np.floor(o + d[rid] * mid[:, None]).astype(np.int64)
    return free, ke.astype(np.int64)


class NumpyOccupancy(_Occupancy):
    """Dense log-odds voxel grid over the tile and a bounded z band (the test oracle).

    Voxels are aligned with OctoMap's keys (``floor(coord / res)``); rays and endpoints outside
    the band are dropped. NaN marks unknown voxels. float32 like OctoMap's nodes.
    """

    def __init__(self, config: PTMConfig, bounds: tuple[float, float, float, float, float, float] | None = None):
        super().__init__(config)
        if bounds is None:
            if config.occupancy_band_z_m is None:
                raise ValueError("NumpyOccupancy needs config.occupancy_band_z_m (z_min, z_max) or bounds")
            z0, z1 = config.occupancy_band_z_m
            bounds = (config.x0_m, config.x0_m + config.size_m, config.y0_m, config.y0_m + config.size_m, z0, z1)
        lo = np.floor(np.asarray(bounds[0::2], np.float64) / self.resolution_m).astype(np.int64)
        hi = np.ceil(np.asarray(bounds[1::2], np.float64) / self.resolution_m).astype(np.int64)
        if np.any(hi <= lo):
            raise ValueError(f"empty occupancy bounds {bounds}")
        self.key_lo, self.shape = lo, tuple(int(v) for v in hi - lo)
        self.grid = np.full(self.shape, np.nan, np.float32)

    def _flat(self, keys: np.ndarray) -> np.ndarray:
        k = keys - self.key_lo
        inside = np.all((k >= 0) & (k < np.asarray(self.shape)), axis=1)
        return np.ravel_multi_index(tuple(k[inside].T), self.shape)

    def insert(self, points_world: np.ndarray, origin: np.ndarray) -> None:
        """One scan, OctoMap's rules: each voxel updated once, occupied wins, then clamped."""
        pts = np.asarray(points_world, np.float64).reshape(-1, 3)
        org = np.asarray(origin, np.float64)
        hit = np.ones(len(pts), bool)
        if self.max_range_m >= 0:  # a longer ray marks free space up to max range, no hit
            dist = np.linalg.norm(pts - org, axis=1)
            hit = dist <= self.max_range_m
            scale = np.minimum(1.0, self.max_range_m / np.maximum(dist, 1e-300))
            pts = org + (pts - org) * scale[:, None]
        free_keys, end_keys = ray_keys(org, pts, self.resolution_m)
        occ = np.unique(self._flat(end_keys[hit]))
        free = np.setdiff1d(self._flat(free_keys), occ)
        flat = self.grid.reshape(-1)
        for idx, dl in ((free, self.l_miss), (occ, self.l_hit)):
            flat[idx] = np.clip(np.nan_to_num(flat[idx], nan=0.0) + np.float32(dl), self.l_min, self.l_max)

    def logodds(self, points: np.ndarray) -> np.ndarray:
        keys = np.floor(np.asarray(points, np.float64).reshape(-1, 3) / self.resolution_m).astype(np.int64)
        k = keys - self.key_lo
        inside = np.all((k >= 0) & (k < np.asarray(self.shape)), axis=1)
        out = np.full(len(keys), np.nan)
        out[inside] = self.grid[tuple(k[inside].T)]
        return out

    def nbytes(self) -> int:
        return int(self.grid.nbytes)
