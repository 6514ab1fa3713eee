"""Probabilistic terrain map (PTM): OctoMap occupancy + a Kalman elevation layer (paper Sec. V).

The paper builds its PTM "based on the probabilistic point cloud representation method of
OctoMap [26] and the probabilistic terrain mapping framework developed by [27]" (Fankhauser et
al. 2018), incrementally from each (reconstructed) sonar frame and the odometry pose, and reads
a 250 m x 250 m, 0.5 m multilayer map of depth, flatness and slope from it (Sec. V, VII-C).

What this module computes (reference/nav-anchors.md secs. 1, 2, 6a):

* **Occupancy** (Hornung et al. 2013): per-voxel log-odds ``L <- clamp(L + l_hit | l_miss)``
  along each ray, one update per voxel and scan, occupied wins over free. Two backends with the
  same two methods: :class:`OctoMapOccupancy` (the real OctoMap, ``octomap-python``) and
  :class:`NumpyOccupancy` (a dense log-odds grid over a bounded z band; the test oracle).
* **Elevation** (Fankhauser et al. 2018, their ``ElevationMap::add``): per cell a depth mean
  ``h`` and variance ``s2``, fused point by point in arrival order with the static 1-D Kalman
  rule ``h+ = (s2 z + s2_p h) / (s2 + s2_p)``, ``s2+ = s2 s2_p / (s2 + s2_p)``, a Mahalanobis
  gate and variance clamps (see :func:`fuse_scan`), vectorised and exactly equal to the scalar
  rule applied point by point.
* **Slope and flatness** from a least-squares plane fit over a k x k window of observed cells
  (box filters of the plane-fit moments, :func:`plane_fit`).

Conventions: world NED (x north, y east, z down), depth positive down; sensor frame x forward,
y starboard, z down; a pose is the 4 x 4 sensor-to-world matrix. Layer arrays are (nx, ny) with
axis 0 north and axis 1 east, like :class:`studyutils.sim.terrain.Surface`; cell (i, j) covers
``[x0 + i res, x0 + (i + 1) res) x [y0 + j res, y0 + (j + 1) res)``, its centre half a cell in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np
from scipy.ndimage import correlate1d

from studyutils.sim.sonar import SonarConfig, check_pose, range_sigma

LAYERS = ("depth", "variance", "slope", "flatness", "valid")


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class PTMConfig:
    """Geometry and parameters of the probabilistic terrain map (paper Sec. V; defaults cited)."""

    x0_m: float = 0.0
    """North of the tile's south-west corner (world NED, m)."""
    y0_m: float = 0.0
    """East of the tile's corner (m)."""
    size_m: float = 250.0
    """Side of the square tile (paper: 250 m x 250 m)."""
    resolution_m: float = 0.5
    """Cell size of the 2-D layers (paper: 0.5 m), giving 500 x 500 cells."""

    occupancy_backend: str = "octomap"
    """``"octomap"`` (the real OctoMap), ``"numpy"`` (dense band, needs ``occupancy_band_z_m``)
    or ``"none"`` (elevation layers only)."""
    occupancy_resolution_m: float = 0.5
    """Voxel size of the occupancy tree (paper: 0.5 m)."""
    prob_hit: float = 0.7
    """OctoMap default, l_hit = logit(0.7) = +0.847."""
    prob_miss: float = 0.4
    """OctoMap default, l_miss = logit(0.4) = -0.405."""
    clamp_min: float = 0.1192
    """OctoMap default lower clamp, logit = -2.0."""
    clamp_max: float = 0.971
    """OctoMap default upper clamp, logit = +3.51."""
    occupancy_threshold: float = 0.5
    """A voxel is occupied when its probability is >= this (OctoMap default)."""
    occupancy_max_range_m: float = -1.0
    """OctoMap's ``maxrange``: longer rays mark free space only up to it; negative = unlimited."""
    occupancy_band_z_m: tuple[float, float] | None = None
    """(z_min, z_max) NED band of the numpy backend (it is dense: 500 x 500 x band / res)."""

    mahalanobis_threshold: float = 2.5
    """Gate on |z - h| / sqrt(gate variance) (Fankhauser default 2.5); ``inf`` disables it."""
    gate_variance: str = "innovation"
    """Variance in the gate: ``"innovation"`` = s2 + s2_p (the innovation's own variance; our
    default) or ``"cell"`` = s2 (Fankhauser's code). Deviation, on purpose: after a few pings a
    cell's s2 falls well below one sonar point's s2_p (about 8e-3 m^2), and the cell-only gate
    then rejects most good points of later pings; the innovation gate rejects ~1 % of them."""
    min_variance_m2: float = 1.0e-4
    """Lower variance clamp after each frame (1 cm std; Fankhauser's long-range demo value)."""
    max_variance_m2: float = 1.0e2
    """Upper clamp: a cell whose variance exceeds it becomes unobserved again. Fankhauser's
    default 9e-4 m^2 (3 cm std) would blank every sonar cell (one point's variance is ~8e-3 m^2
    at 50 m altitude); 1e2 m^2 (10 m std) drops only cells inflated by repeated conflicts."""
    multi_height_noise_m2: float = 1.0e-2
    """Added to a cell's variance by a gated point of a later scan (Fankhauser: 9e-6 at robot
    scale). 1e-2 m^2 is about one sonar point's variance: a persistent disagreement of d metres
    is accepted after about (d / 2.5)^2 / 1e-2 such points instead of never."""
    replace_alpha: float = 0.0
    """In-scan shallower gated point: h <- a h + (1 - a) z (Fankhauser ``increase_height_alpha``)."""

    slope_window_cells: int = 5
    """Plane-fit window for the slope layer (5 x 5 cells = 2.5 m; nav-anchors 6a)."""
    flatness_window_cells: int = 5
    """Plane-fit window for the flatness layer."""
    min_fit_cells: int = 6
    """Observed cells a window needs for a plane fit (>= 4, so that the residual has a dof)."""

    sonar: SonarConfig = field(default_factory=SonarConfig)
    """Noise model of the points' variance (range and pointing std, sim.sonar)."""
    variance_floor_m2: float = 2.5e-3
    """Added to every modelled point variance (5 cm std). Assumption: covers what the sonar
    model leaves out, odometry error and the height spread inside a 0.5 m cell (a 30 deg slope
    spreads heights by res tan(30 deg) / sqrt(12) = 8 cm)."""

    def __post_init__(self) -> None:
        if self.occupancy_band_z_m is not None:
            object.__setattr__(self, "occupancy_band_z_m", tuple(float(v) for v in self.occupancy_band_z_m))
        for name in ("size_m", "resolution_m", "occupancy_resolution_m", "min_variance_m2"):
            if not (getattr(self, name) > 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be positive and finite, got {getattr(self, name)}")
        n = self.size_m / self.resolution_m
        if abs(n - round(n)) > 1e-9 * n:
            raise ValueError(f"size_m / resolution_m must be an integer, got {n}")
        if not all(math.isfinite(getattr(self, k)) for k in ("x0_m", "y0_m")):
            raise ValueError("x0_m and y0_m must be finite")
        if self.occupancy_backend not in ("octomap", "numpy", "none"):
            raise ValueError(f"occupancy_backend must be octomap, numpy or none, got {self.occupancy_backend!r}")
        for name in ("prob_hit", "prob_miss", "clamp_min", "clamp_max", "occupancy_threshold"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in (0, 1), got {getattr(self, name)}")
        if not (self.prob_miss < 0.5 < self.prob_hit and self.clamp_min < self.clamp_max):
            raise ValueError("need prob_miss < 0.5 < prob_hit and clamp_min < clamp_max")
        if self.gate_variance not in ("innovation", "cell"):
            raise ValueError(f"gate_variance must be 'innovation' or 'cell', got {self.gate_variance!r}")
        if not self.mahalanobis_threshold > 0:
            raise ValueError(f"mahalanobis_threshold must be > 0, got {self.mahalanobis_threshold}")
        if not self.min_variance_m2 < self.max_variance_m2:
            raise ValueError("need min_variance_m2 < max_variance_m2")
        if not (self.multi_height_noise_m2 >= 0 and self.variance_floor_m2 >= 0 and 0 <= self.replace_alpha <= 1):
            raise ValueError("need multi_height_noise_m2 >= 0, variance_floor_m2 >= 0, 0 <= replace_alpha <= 1")
        for name in ("slope_window_cells", "flatness_window_cells"):
            k = getattr(self, name)
            if not (isinstance(k, int) and k >= 3 and k % 2 == 1):
                raise ValueError(f"{name} must be an odd int >= 3, got {k}")
        if not 4 <= self.min_fit_cells <= min(self.slope_window_cells, self.flatness_window_cells) ** 2:
            raise ValueError(f"min_fit_cells must be in [4, window^2], got {self.min_fit_cells}")

    @classmethod
    def from_tile(cls, tile: tuple[float, float, float, float], **kwargs) -> PTMConfig:
        """Config for a square ``tile`` = (x0, x1, y0, y1) in metres (e.g. ``NavSurvey.tile``)."""
        x0, x1, y0, y1 = map(float, tile)
        if not math.isclose(x1 - x0, y1 - y0, rel_tol=1e-9) or x1 <= x0:
            raise ValueError(f"tile must be a non-empty square (x0, x1, y0, y1), got {tile}")
        return cls(x0_m=x0, y0_m=y0, size_m=x1 - x0, **kwargs)

    @property
    def n_cells(self) -> int:
        """Cells per side (500 at the defaults)."""
        return int(round(self.size_m / self.resolution_m))


# ---------------------------------------------------------------------------------------------
# Occupancy (Hornung et al. 2013)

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


# ---------------------------------------------------------------------------------------------
# The multilayer map

class TerrainMap:
    """Multilayer probabilistic terrain map: occupancy + depth, variance, slope, flatness, valid.

    ``update`` fuses one frame at a time (paper Sec. V: local sonar-based update with the
    odometry pose); slope and flatness are recomputed lazily, on the cells a frame touched (plus
    the window's halo), the next time a layer is read.
    """

    def __init__(self, config: PTMConfig | None = None) -> None:
        self.config = config = config or PTMConfig()
        self.nx = self.ny = config.n_cells
        self.height = np.full(self.nx * self.ny, np.nan)  # (nx*ny,) fused depth mean, m
        self.var = np.full(self.nx * self.ny, np.nan)  # (nx*ny,) its variance, m^2
        self._slope = np.full((self.nx, self.ny), np.nan)
        self._flat = np.full((self.nx, self.ny), np.nan)
        self._dirty: list[int] | None = None  # [i0, i1, j0, j1) of cells changed since the fit
        self._z_ref: float | None = None
        self.occ = {"octomap": OctoMapOccupancy, "numpy": NumpyOccupancy,
                    "none": lambda _: None}[config.occupancy_backend](config)
        self.n_frames = 0
        self.stats = {f.name: 0 for f in fields(UpdateStats)}

    @property
    def shape(self) -> tuple[int, int]:
        return self.nx, self.ny

    @property
    def x(self) -> np.ndarray:
        """(nx,) north of the cell centres, m."""
        return self.config.x0_m + self.config.resolution_m * (np.arange(self.nx) + 0.5)

    @property
    def y(self) -> np.ndarray:
        """(ny,) east of the cell centres, m."""
        return self.config.y0_m + self.config.resolution_m * (np.arange(self.ny) + 0.5)

    def update(self, points_sensor: np.ndarray, pose: np.ndarray, variances: np.ndarray | None = None) -> UpdateStats:
        """Fuse one frame: (M, 3) points in the sensor frame, (4, 4) sensor-to-world pose.

        ``variances`` (M,) m^2 gives each point's depth variance (reconstructed points that
        carry their own); by default :func:`point_variance`. Points outside the tile are
        ignored (counted in ``n_outside``); inside, they go to the occupancy backend (rays from
        the sensor origin ``pose[:3, 3]``) and to :func:`fuse_scan`.
        """
        pts = np.asarray(points_sensor, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise ValueError(f"points_sensor must be a non-empty (M, 3) array, got shape {pts.shape}")
        n_bad = int((~np.isfinite(pts).all(axis=1)).sum())
        if n_bad:
            raise ValueError(f"points_sensor has {n_bad} of {len(pts)} points with NaN or inf; drop them first")
        pose = check_pose(pose)
        if pose.ndim != 2:
            raise ValueError(f"pose must be one (4, 4) matrix, got shape {pose.shape}")
        if variances is None:
            var = point_variance(pts, pose[:3, :3], self.config)
        else:
            var = np.asarray(variances, dtype=np.float64)
            if var.shape != (len(pts),):
                raise ValueError(f"variances must have shape ({len(pts)},), got {var.shape}")
            if not (np.all(np.isfinite(var)) and np.all(var > 0)):
                raise ValueError("variances must be finite and > 0")
        world = pts @ pose[:3, :3].T + pose[:3, 3]  # (M, 3) NED
        cfg = self.config
        i = np.floor((world[:, 0] - cfg.x0_m) / cfg.resolution_m)
        j = np.floor((world[:, 1] - cfg.y0_m) / cfg.resolution_m)
        inside = (i >= 0) & (i < self.nx) & (j >= 0) & (j < self.ny)
        i, j, world, var = i[inside].astype(np.int64), j[inside].astype(np.int64), world[inside], var[inside]
        counts = dict(n_new=0, n_fused=0, n_ignored=0, n_replaced=0, n_inflated=0, n_invalidated=0)
        if len(world):
            if self.occ is not None:
                self.occ.insert(world, pose[:3, 3])
            if self._z_ref is None:
                self._z_ref = float(np.round(np.median(world[:, 2])))
            _, counts = fuse_scan(self.height, self.var, i * self.ny + j, world[:, 2], var, cfg)
            box = [int(i.min()), int(i.max()) + 1, int(j.min()), int(j.max()) + 1]
            if self._dirty is not None:
                box = [min(box[0], self._dirty[0]), max(box[1], self._dirty[1]),
                       min(box[2], self._dirty[2]), max(box[3], self._dirty[3])]
            self._dirty = box
        stats = UpdateStats(n_points=len(pts), n_outside=int((~inside).sum()), **counts)
        for f in fields(UpdateStats):
            self.stats[f.name] += getattr(stats, f.name)
        self.n_frames += 1
        return stats

    def _refresh_features(self) -> None:
        """Re-fit slope and flatness where cells changed (window halo included), exactly as a
        full-map fit would give there (same sums over the same cells)."""
        if self._dirty is None:
            return
        cfg = self.config
        m = max(cfg.slope_window_cells, cfg.flatness_window_cells) // 2
        i0, i1, j0, j1 = self._dirty
        o0, o1, p0, p1 = max(i0 - m, 0), min(i1 + m, self.nx), max(j0 - m, 0), min(j1 + m, self.ny)
        a0, a1, b0, b1 = max(o0 - m, 0), min(o1 + m, self.nx), max(p0 - m, 0), min(p1 + m, self.ny)
        depth = self.height.reshape(self.shape)[a0:a1, b0:b1]
        valid = np.isfinite(depth)
        out = (slice(o0 - a0, o1 - a0), slice(p0 - b0, p1 - b0))
        fits = {}
        for name, k in (("slope", cfg.slope_window_cells), ("flat", cfg.flatness_window_cells)):
            if k not in fits:
                fits[k] = plane_fit(depth, valid, k, cfg.resolution_m, cfg.min_fit_cells, self._z_ref)
            layer = fits[k][0] if name == "slope" else fits[k][1]
            getattr(self, f"_{name}")[o0:o1, p0:p1] = layer[out]
        self._dirty = None

    def layers(self) -> dict[str, np.ndarray]:
        """Copies of the (nx, ny) layers: depth (m), variance (m^2), slope (rad), flatness (m),
        valid (bool, observed cells). Unobserved cells are NaN in the float layers; slope and
        flatness are also NaN where a window holds fewer than ``min_fit_cells`` observed cells."""
        self._refresh_features()
        depth = self.height.reshape(self.shape).copy()
        return {"depth": depth, "variance": self.var.reshape(self.shape).copy(), "slope": self._slope.copy(),
                "flatness": self._flat.copy(), "valid": np.isfinite(depth)}

    def lookup(self, x, y) -> dict[str, np.ndarray]:
        """Bilinear interpolation between cell centres at north ``x``, east ``y`` (m, any shapes).

        Returns depth, slope, flatness, variance (float, broadcast shape of x, y) and valid
        (bool): False outside the tile ``[x0, x0 + size] x [y0, y0 + size]`` or if any of the
        4 neighbouring cells is unobserved (even with weight 0); then the values are NaN. In
        the outer half cell the nearest edge cells are used (constant extrapolation).
        """
        self._refresh_features()
        cfg = self.config
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        with np.errstate(invalid="ignore"):
            inside = ((x >= cfg.x0_m) & (x <= cfg.x0_m + cfg.size_m)
                      & (y >= cfg.y0_m) & (y <= cfg.y0_m + cfg.size_m))
        u = np.where(inside, (x - cfg.x0_m) / cfg.resolution_m - 0.5, 0.0)
        v = np.where(inside, (y - cfg.y0_m) / cfg.resolution_m - 0.5, 0.0)
        i = np.clip(np.floor(u), 0, self.nx - 2).astype(np.int64)
        j = np.clip(np.floor(v), 0, self.ny - 2).astype(np.int64)
        fu, fv = np.clip(u - i, 0.0, 1.0), np.clip(v - j, 0.0, 1.0)
        depth = self.height.reshape(self.shape)
        corners = ((i, j, (1 - fu) * (1 - fv)), (i + 1, j, fu * (1 - fv)),
                   (i, j + 1, (1 - fu) * fv), (i + 1, j + 1, fu * fv))
        valid = inside.copy()
        for ii, jj, _ in corners:
            valid &= np.isfinite(depth[ii, jj])
        out = {"valid": valid}
        for name, layer in (("depth", depth), ("slope", self._slope), ("flatness", self._flat),
                            ("variance", self.var.reshape(self.shape))):
            val = sum(wt * layer[ii, jj] for ii, jj, wt in corners)
            out[name] = np.where(valid, val, np.nan)
        return out

    def occupancy(self, points: np.ndarray) -> np.ndarray:
        """(K,) occupancy probability at world ``points`` (K, 3), NaN unknown (the backend's)."""
        if self.occ is None:
            raise ValueError("this map has no occupancy backend (occupancy_backend='none')")
        return self.occ.occupancy(points)

    def nbytes(self) -> int:
        """Memory of the map's arrays and occupancy tree, bytes."""
        arrays = (self.height, self.var, self._slope, self._flat)
        return int(sum(a.nbytes for a in arrays) + (self.occ.nbytes() if self.occ is not None else 0))

    @classmethod
    def from_surface(cls, surface, config: PTMConfig | None = None) -> TerrainMap:
        """Exact layers of a known seabed (the ground-truth map): depth of the meshed
        :class:`~studyutils.sim.terrain.Surface` at each cell centre, variance 0, slope and
        flatness by the same plane fit as an estimated map. Cells whose centre lies outside
        the surface window stay unobserved. No occupancy backend."""
        cfg = config or PTMConfig()
        if cfg.occupancy_backend != "none":
            cfg = replace(cfg, occupancy_backend="none")
        tmap = cls(cfg)
        gx, gy = np.meshgrid(tmap.x, tmap.y, indexing="ij")
        inside = surface.contains(gx, gy)
        if not inside.any():
            raise ValueError(f"surface window {surface.extent} does not cover any cell of the tile")
        depth = np.full(tmap.shape, np.nan)
        depth[inside] = surface.depth_at(gx[inside], gy[inside])
        tmap.height[:] = depth.ravel()
        tmap.var[:] = np.where(inside, 0.0, np.nan).ravel()
        tmap._z_ref = float(np.round(np.mean(depth[inside])))
        tmap._dirty = [0, tmap.nx, 0, tmap.ny]
        return tmap


def build_map(frames_points, poses: np.ndarray, config: PTMConfig | None = None,
              variances=None, progress: bool = False) -> TerrainMap:
    """Map of a whole survey: ``frames_points`` (F, N, 3) or a list of (N_i, 3) sensor-frame
    frames, ``poses`` (F, 4, 4), optional per-frame ``variances`` (a list of (N_i,) or (F, N)).
    Frames are fused in order (one scan each)."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or len(poses) != len(frames_points):
        raise ValueError(f"need one (4, 4) pose per frame: {len(frames_points)} frames, poses {poses.shape}")
    if variances is not None and len(variances) != len(poses):
        raise ValueError(f"variances: {len(variances)} entries for {len(poses)} frames")
    from tqdm.auto import tqdm

    tmap = TerrainMap(config)
    for f in tqdm(range(len(poses)), desc="terrain map", disable=not progress):
        tmap.update(frames_points[f], poses[f], None if variances is None else variances[f])
    return tmap
