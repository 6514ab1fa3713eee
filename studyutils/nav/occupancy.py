"""The occupancy layer of the terrain map: OctoMap log-odds voxels (paper Sec. V; Hornung et al. 2013).

Per-voxel log-odds ``L <- clamp(L + l_hit | l_miss)`` along each ray from the sensor origin to a
return, one update per voxel and scan, occupied wins over free (Hornung et al. 2013).
Three backends with the same methods (``insert``, ``logodds``, ``occupancy``, ``labels``):

* :class:`OctoMapOccupancy`, the real OctoMap (``octomap-python``, an optional dependency; the
  reference);
* :class:`BlockOccupancy`, the same log-odds voxels in a two-level grid (a table of 8 x 8 x 8
  voxel blocks, allocated where rays pass), updated with vectorised NumPy: the fast backend;
* :class:`NumpyOccupancy`, a dense log-odds grid over a bounded z band (the test oracle).

**Truncated rays** (``PTMConfig.occupancy_free_depth_m`` = L, the same for every backend): each
ray carves free space only over its last L metres before the return, as if its origin were moved
along the ray to L m before the hit (:func:`scan_rays`). The water column far above the seabed,
which the terrain map never reads, is left unknown; voxels within L of the surface along the rays
get the same updates as with full rays. ``None`` inserts full rays (OctoMap's own
``insertPointCloud``). A 20,000-point frame of the full preset (49-100 m range) visits 4.1 million
voxels (0.8 million distinct) with full rays, 0.31 million with L = 5 m.

The ray traversal for truncated rays and for the grids is :func:`ray_keys` (exact, Amanatides
and Woo); OctoMap then applies the keys with ``updateNodes``. All read their parameters (hit,
miss, clamps, threshold, voxel size, max range, L) from a :class:`studyutils.nav.ptm.PTMConfig`.
World NED coordinates, metres.
"""

from __future__ import annotations

import math

import numpy as np

from studyutils.nav.ptm_config import PTMConfig


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def scan_rays(points_world: np.ndarray, origin: np.ndarray, max_range_m: float = -1.0,
              free_depth_m: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rays of one scan as OctoMap inserts them, optionally truncated.

    ``max_range_m`` >= 0 (OctoMap's ``maxrange``): a longer ray is cut to that length and its end
    is not a hit. ``free_depth_m`` = L: a ray longer than L starts L metres before its (cut) end.

    Returns
    -------
    starts : (M, 3) ray origins, m; ends : (M, 3) ray ends, m; hit : (M,) bool, the end is a return.
    """
    ends = np.asarray(points_world, np.float64).reshape(-1, 3)
    org = np.asarray(origin, np.float64).reshape(3)
    if not (np.all(np.isfinite(ends)) and np.all(np.isfinite(org))):
        raise ValueError("scan points and origin must be finite")
    hit = np.ones(len(ends), bool)
    vec = ends - org  # (M, 3)
    dist = np.linalg.norm(vec, axis=1)
    if max_range_m >= 0:  # a longer ray marks free space up to max range, no hit
        hit = dist <= max_range_m
        scale = np.minimum(1.0, max_range_m / np.maximum(dist, 1e-300))
        ends, vec, dist = org + vec * scale[:, None], vec * scale[:, None], np.minimum(dist, max_range_m)
    starts = np.broadcast_to(org, ends.shape)
    if free_depth_m is not None:
        back = np.maximum(dist - free_depth_m, 0.0) / np.maximum(dist, 1e-300)  # share of the ray dropped
        starts = org + vec * back[:, None]
    return np.ascontiguousarray(starts), ends, hit


def _crossings(origin: np.ndarray, ends: np.ndarray, resolution_m: float,
               rays: list | None = None) -> tuple[np.ndarray, ...]:
    """Every voxel the rays visit, the end voxel included: (F,) int64 key arrays kx, ky, kz
    (and, appended to ``rays`` if given, the ray of each key after the M origin voxels).

    A ray visits its origin voxel and, at each crossing of a voxel plane, the voxel it enters
    (Amanatides and Woo, without ordering the crossings); the voxel entered last is the end
    voxel. Along axis ``a`` the k-th crossing (k = 0 .. n_a - 1) is at ray parameter
    ``t_k = t_0 + k / |d_a|``, where the other coordinates are ``o_b + d_b t_k``; rays with the
    same n_a are done together as one (rays, n_a) array.
    """
    e = np.asarray(ends, np.float64).reshape(-1, 3) / resolution_m  # (M, 3) in voxel units
    o = np.broadcast_to(np.asarray(origin, np.float64) / resolution_m, e.shape)  # (M, 3)
    d = e - o
    ko = np.floor(o)
    n = np.abs(np.floor(e) - ko).astype(np.int64)  # (M, 3) planes crossed along each axis
    out = [[ko[:, b].astype(np.int64)] for b in range(3)]  # the origin voxels
    for a in range(3):
        order = np.argsort(n[:, a], kind="stable")
        bounds = np.r_[0, np.cumsum(np.bincount(n[:, a]))]  # rays with n_a = v: order[bounds[v]:bounds[v + 1]]
        moving = order[bounds[1]:]
        if not len(moving):
            continue
        oa, da, sign = o[moving, a], d[moving, a], np.sign(d[moving, a])
        with np.errstate(divide="ignore", invalid="ignore"):
            t0 = (ko[moving, a] + (sign > 0) - oa) / da  # first crossing
            dt = 1.0 / np.abs(da)
        coef = []  # per axis b: the coordinate at the first crossing, and its step per crossing
        for b in range(3):
            if b == a:  # the voxel entered: ko + 1 + k going up, ko - 1 - k going down
                coef.append((ko[moving, a] + sign, sign))
            else:
                coef.append((o[moving, b] + d[moving, b] * t0, d[moving, b] * dt))
        for v in np.flatnonzero(np.diff(bounds)):
            if v == 0:
                continue
            i0, i1 = bounds[v] - bounds[1], bounds[v + 1] - bounds[1]
            k = np.arange(v, dtype=np.float64)
            for b, (c0, c1) in enumerate(coef):
                key = c0[i0:i1, None] + c1[i0:i1, None] * k  # (rays, v)
                out[b].append(np.floor(key, out=key).astype(np.int64).reshape(-1))
            if rays is not None:
                rays.append(np.repeat(moving[i0:i1], v))
    return tuple(np.concatenate(k) for k in out)


def ray_keys(origin: np.ndarray, ends: np.ndarray, resolution_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxel keys (integer ``floor(coord / res)``) that rays from ``origin`` to ``ends`` cross.

    Exact traversal (Amanatides and Woo) without ordering: a ray visits its origin voxel and,
    at each crossing of a voxel plane, the voxel it enters; the voxel entered last is the end
    voxel, excluded from the free set as in OctoMap's ``computeRayKeys``. ``origin`` is one (3,)
    point or one per ray (M, 3). Degenerate rays through a voxel edge or corner may name a
    different (adjacent) voxel than OctoMap.

    Returns
    -------
    free : (F, 3) int64, free keys (with repeats, in no order); end : (M, 3) int64, the end voxels.
    """
    ends = np.asarray(ends, np.float64).reshape(-1, 3)
    end = np.floor(ends / resolution_m).astype(np.int64)
    rays = [np.arange(len(end))]
    free = np.stack(_crossings(origin, ends, resolution_m, rays), axis=1)
    return free[np.any(free != end[np.concatenate(rays)], axis=1)], end


_KEY_BITS = 21  # packed keys: 3 x 21 bits, |key| < 2^20 voxels (524 km at 0.5 m)


def _pack(keys) -> np.ndarray:
    """(K, 3) int64 keys, or their (kx, ky, kz) columns -> (K,) int64 (one number per voxel)."""
    kx, ky, kz = (keys[:, 0], keys[:, 1], keys[:, 2]) if isinstance(keys, np.ndarray) else keys
    off = 1 << _KEY_BITS - 1
    return ((kx + off) << 2 * _KEY_BITS) | ((ky + off) << _KEY_BITS) | (kz + off)


def _unpack(packed: np.ndarray) -> np.ndarray:
    m = (1 << _KEY_BITS) - 1
    return np.c_[packed >> 2 * _KEY_BITS, (packed >> _KEY_BITS) & m, packed & m] - (1 << _KEY_BITS - 1)


class _Occupancy:
    """Shared interface: ``insert(points_world, origin)``, ``occupancy(points)``, ``labels``."""

    def __init__(self, config: PTMConfig) -> None:
        self.resolution_m = config.occupancy_resolution_m
        self.l_hit, self.l_miss = _logit(config.prob_hit), _logit(config.prob_miss)
        self.l_min, self.l_max = _logit(config.clamp_min), _logit(config.clamp_max)
        self.l_thres = _logit(config.occupancy_threshold)
        self.max_range_m = config.occupancy_max_range_m
        self.free_depth_m = config.occupancy_free_depth_m

    def scan_keys(self, points_world: np.ndarray, origin: np.ndarray) -> tuple[tuple, tuple]:
        """Free keys (repeats, and the hit voxels among them) and hit keys of one scan, each as
        (kx, ky, kz) int64 arrays. A hit ray's own end voxel is left in the free keys: it is in
        the hit keys too, and occupied wins; a max-range ray's end voxel is excluded."""
        starts, ends, hit = scan_rays(points_world, origin, self.max_range_m, self.free_depth_m)
        free = _crossings(starts[hit], ends[hit], self.resolution_m)
        if not hit.all():
            miss = ray_keys(starts[~hit], ends[~hit], self.resolution_m)[0]
            free = tuple(np.concatenate([f, miss[:, b]]) for b, f in enumerate(free))
        occ = np.floor(ends[hit] / self.resolution_m).astype(np.int64)
        return free, (occ[:, 0], occ[:, 1], occ[:, 2])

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

    def _apply(self, values: np.ndarray, free: np.ndarray, occ: np.ndarray) -> None:
        """One scan on a flat float32 log-odds array: each listed voxel updated once (repeats
        write the same value), occupied wins over free, then clamped; NaN = unknown = 0."""
        old_occ = values[occ]
        values[free] = np.clip(np.nan_to_num(values[free], nan=0.0) + np.float32(self.l_miss), self.l_min, self.l_max)
        values[occ] = np.clip(np.nan_to_num(old_occ, nan=0.0) + np.float32(self.l_hit), self.l_min, self.l_max)


class OctoMapOccupancy(_Occupancy):
    """The real OctoMap (``octomap-python``) with the config's hit, miss and clamp values.

    Full rays go through OctoMap's ``insertPointCloud`` (its own ray casting); truncated rays,
    which have one origin each, through :func:`ray_keys` and ``updateNodes`` on the unique
    free and hit voxels (the same once-per-scan, occupied-wins rule), with one
    ``updateInnerOccupancy`` per scan."""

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
        if self.free_depth_m is None:
            self.tree.insertPointCloud(np.ascontiguousarray(points_world, np.float64),
                                       np.ascontiguousarray(origin, np.float64), maxrange=float(self.max_range_m))
            return
        free, occ = (_pack(k) for k in self.scan_keys(points_world, origin))
        occ = np.unique(occ)
        free = np.setdiff1d(free, occ)  # unique; occupied wins
        for keys, occupied in ((free, False), (occ, True)):
            if len(keys):
                self.tree.updateNodes((_unpack(keys) + 0.5) * self.resolution_m, occupied, lazy_eval=True)
        self.tree.updateInnerOccupancy()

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


class BlockOccupancy(_Occupancy):
    """OctoMap's log-odds voxels in a two-level grid: a table of blocks of 8 x 8 x 8 voxels (4 m
    at 0.5 m), allocated where a ray passes, over keys ``floor(coord / res)`` like OctoMap's.

    Unbounded (the table grows), vectorised and without sorting: the fast backend. No octree
    pruning or inner nodes (queries are per leaf voxel). float32 like OctoMap's nodes.
    """

    SHIFT = 3  # log2 of the block side in voxels
    MARGIN = 4  # blocks added on each side when the table grows

    def __init__(self, config: PTMConfig) -> None:
        super().__init__(config)
        self._table = np.full((0, 0, 0), -1, np.int64)  # block -> its row in the pool, -1 none
        self._t0 = np.zeros(3, np.int64)  # block coordinates of table[0, 0, 0]
        self._pool = np.full((0, 1 << 3 * self.SHIFT), np.nan, np.float32)  # (capacity, 512)
        self._n_blocks = 0

    def _grow_table(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """Make the table cover blocks lo..hi (inclusive, (3,) int)."""
        shape = np.asarray(self._table.shape)
        if self._table.size and np.all(lo >= self._t0) and np.all(hi < self._t0 + shape):
            return
        if self._table.size:
            lo, hi = np.minimum(lo, self._t0), np.maximum(hi, self._t0 + shape - 1)
        lo, hi = lo - self.MARGIN, hi + self.MARGIN
        table = np.full(tuple(hi - lo + 1), -1, np.int64)
        if self._table.size:
            o = self._t0 - lo
            table[o[0]:o[0] + shape[0], o[1]:o[1] + shape[1], o[2]:o[2] + shape[2]] = self._table
        self._table, self._t0 = table, lo

    def _index(self, keys: tuple, allocate: bool) -> np.ndarray:
        """(K,) flat index into the pool of each key (kx, ky, kz); -1 where its block is absent
        (or, with ``allocate``, a new block of unknown voxels)."""
        s, m = self.SHIFT, (1 << self.SHIFT) - 1
        kx, ky, kz = keys
        bx, by, bz = kx >> s, ky >> s, kz >> s  # floor division, also for negative keys
        if allocate and len(kx):
            self._grow_table(np.array([bx.min(), by.min(), bz.min()]), np.array([bx.max(), by.max(), bz.max()]))
        nx, ny, nz = self._table.shape
        bx, by, bz = bx - self._t0[0], by - self._t0[1], bz - self._t0[2]
        flat = (bx * ny + by) * nz + bz
        table = self._table.reshape(-1)
        if allocate:
            row = table[flat]
        else:
            inside = (bx >= 0) & (bx < nx) & (by >= 0) & (by < ny) & (bz >= 0) & (bz < nz)
            row = np.where(inside, table[np.where(inside, flat, 0)], -1)
        if allocate and np.any(row < 0):
            table[flat[row < 0]] = -2  # mark the new blocks (repeats are harmless) ...
            new = np.flatnonzero(table == -2)  # ... and find them once each (the table is small)
            table[new] = self._n_blocks + np.arange(len(new))
            self._n_blocks += len(new)
            if self._n_blocks > len(self._pool):
                grown = np.empty((max(self._n_blocks, 2 * len(self._pool)), self._pool.shape[1]), np.float32)
                grown[:len(self._pool)] = self._pool
                self._pool = grown
            self._pool[self._n_blocks - len(new):self._n_blocks] = np.nan  # unknown
            row = table[flat]
        local = ((kx & m) << 2 * s) | ((ky & m) << s) | (kz & m)
        return (row << 3 * s) | local if allocate else np.where(row >= 0, (row << 3 * s) | local, -1)

    def insert(self, points_world: np.ndarray, origin: np.ndarray) -> None:
        """One scan, OctoMap's rules: each voxel updated once, occupied wins, then clamped."""
        free, occ = self.scan_keys(points_world, origin)
        idx = self._index(tuple(np.concatenate([f, o]) for f, o in zip(free, occ)), allocate=True)
        self._apply(self._pool.reshape(-1), idx[:len(free[0])], idx[len(free[0]):])

    def logodds(self, points: np.ndarray) -> np.ndarray:
        keys = np.floor(np.asarray(points, np.float64).reshape(-1, 3) / self.resolution_m).astype(np.int64)
        idx = self._index((keys[:, 0], keys[:, 1], keys[:, 2]), allocate=False)
        out = np.full(len(keys), np.nan)
        out[idx >= 0] = self._pool.reshape(-1)[idx[idx >= 0]]
        return out

    def nbytes(self) -> int:
        return int(self._n_blocks * self._pool.shape[1] * self._pool.itemsize + self._table.nbytes)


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

    def _flat(self, keys: tuple) -> np.ndarray:
        """Flat grid index of the keys (kx, ky, kz) inside the grid."""
        k = np.stack(keys, axis=1) - self.key_lo
        inside = np.all((k >= 0) & (k < np.asarray(self.shape)), axis=1)
        return np.ravel_multi_index(tuple(k[inside].T), self.shape)

    def insert(self, points_world: np.ndarray, origin: np.ndarray) -> None:
        """One scan, OctoMap's rules: each voxel updated once, occupied wins, then clamped."""
        free, occ = self.scan_keys(points_world, origin)
        self._apply(self.grid.reshape(-1), self._flat(free), self._flat(occ))

    def logodds(self, points: np.ndarray) -> np.ndarray:
        keys = np.floor(np.asarray(points, np.float64).reshape(-1, 3) / self.resolution_m).astype(np.int64)
        k = keys - self.key_lo
        inside = np.all((k >= 0) & (k < np.asarray(self.shape)), axis=1)
        out = np.full(len(keys), np.nan)
        out[inside] = self.grid[tuple(k[inside].T)]
        return out

    def nbytes(self) -> int:
        return int(self.grid.nbytes)
