"""Probabilistic terrain map (PTM): OctoMap occupancy + a Kalman elevation layer (paper Sec. V).

The paper builds its PTM "based on the probabilistic point cloud representation method of
OctoMap [26] and the probabilistic terrain mapping framework developed by [27]" (Fankhauser et
al. 2018), incrementally from each (reconstructed) sonar frame and the odometry pose, and reads
a 250 m x 250 m, 0.5 m multilayer map of depth, flatness and slope from it (Sec. V, VII-C).

What the map computes (paper Sec. V):

* **Occupancy** (Hornung et al. 2013): per-voxel log-odds ``L <- clamp(L + l_hit | l_miss)``
  along each ray (by default only its last ``occupancy_free_depth_m`` metres), one update per
  voxel and scan, occupied wins over free. Three backends with the same methods:
  :class:`OctoMapOccupancy` (the real OctoMap, ``octomap-python``; the reference),
  :class:`BlockOccupancy` (the same voxels in a vectorised block grid; the fast one) and
  :class:`NumpyOccupancy` (a dense grid over a bounded z band; the test oracle), in
  :mod:`studyutils.nav.occupancy`.
* **Elevation** (Fankhauser et al. 2018, their ``ElevationMap::add``): per cell a depth mean
  ``h`` and variance ``s2``, fused point by point in arrival order with the static 1-D Kalman
  rule ``h+ = (s2 z + s2_p h) / (s2 + s2_p)``, ``s2+ = s2 s2_p / (s2 + s2_p)``, a Mahalanobis
  gate and variance clamps (see :func:`fuse_scan`), vectorised and exactly equal to the scalar
  rule applied point by point.
* **Slope and flatness** from a least-squares plane fit over a k x k window of observed cells
  (box filters of the plane-fit moments, :func:`plane_fit`). Both in :mod:`studyutils.nav.elevation`.

This module holds the config (:class:`PTMConfig`) and the multilayer map that puts the layers
together (:class:`TerrainMap`, :func:`build_map`); the layers' names are re-exported from it.

Conventions: world NED (x north, y east, z down), depth positive down; sensor frame x forward,
y starboard, z down; a pose is the 4 x 4 sensor-to-world matrix. Layer arrays are (nx, ny) with
axis 0 north and axis 1 east, like :class:`studyutils.sim.terrain.Surface`; cell (i, j) covers
``[x0 + i res, x0 + (i + 1) res) x [y0 + j res, y0 + (j + 1) res)``, its centre half a cell in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from studyutils.nav.elevation import UpdateStats, fuse_scan, plane_fit, point_variance
from studyutils.nav.occupancy import BlockOccupancy, NumpyOccupancy, OctoMapOccupancy, ray_keys, scan_rays
from studyutils.sim.sonar import SonarConfig, check_pose

__all__ = ["LAYERS", "BlockOccupancy", "NumpyOccupancy", "OctoMapOccupancy", "PTMConfig", "TerrainMap",
           "UpdateStats", "build_map", "fuse_scan", "plane_fit", "point_variance", "ray_keys", "scan_rays"]

LAYERS = ("depth", "variance", "slope", "flatness", "valid")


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
    """``"octomap"`` (the real OctoMap), ``"blocks"`` (the same log-odds voxels in a block grid,
    vectorised: the fast backend), ``"numpy"`` (dense band, needs ``occupancy_band_z_m``; the
    test oracle) or ``"none"`` (elevation layers only)."""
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
    occupancy_free_depth_m: float | None = 5.0
    """L: each ray carves free space over its last L metres (along the ray) before the return
    only (:func:`studyutils.nav.occupancy.scan_rays`); ``None`` = full rays from the sensor
    (OctoMap's own ``insertPointCloud``). Deviation from OctoMap, for speed. 5 m: on six frames
    of the full preset, the voxels from 1 m below to 2 m above the seabed (the band the map
    reads) keep 99.86 % of the full rays' labels (0.14 % become unknown, 0.003 % change label),
    and a 20,000-point frame visits 0.31 million voxels instead of 4.1 million; 21 % of the
    voxels up to 5 m above the seabed become unknown (a ray at incidence theta reaches only
    L cos(theta) above the seabed within its last L m). ``bench.occupancy_agreement``."""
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
        if self.occupancy_backend not in ("octomap", "blocks", "numpy", "none"):
            raise ValueError(f"occupancy_backend must be octomap, blocks, numpy or none, got {self.occupancy_backend!r}")
        L = self.occupancy_free_depth_m
        if L is not None and not (L > 0 and math.isfinite(L)):
            raise ValueError(f"occupancy_free_depth_m must be positive and finite or None, got {L}")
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
        self.occ = {"octomap": OctoMapOccupancy, "blocks": BlockOccupancy, "numpy": NumpyOccupancy,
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

    def lookup_layers(self, x, y, names=("depth", "slope", "flatness", "variance")) -> dict[str, np.ndarray]:
        """:meth:`lookup` of the layers ``names`` only (and valid), with the same numbers, faster
        on many points in a small part of the tile (the MPPI cost: K T points of the rollouts).

        The same cells, weights and sums as :meth:`lookup`, read from a (layers, cells) stack of
        the window of cells the points fall in: four gathers for all layers instead of four per
        layer, and the validity (all four corners observed) from one gather.
        """
        sources = {"depth": self.height, "variance": self.var, "slope": self._slope, "flatness": self._flat}
        if any(n not in sources for n in names):
            raise ValueError(f"names must be among {tuple(sources)}, got {names!r}")
        self._refresh_features()
        cfg = self.config
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        shape = x.shape
        x, y = x.ravel(), y.ravel()
        with np.errstate(invalid="ignore"):
            inside = ((x >= cfg.x0_m) & (x <= cfg.x0_m + cfg.size_m)
                      & (y >= cfg.y0_m) & (y <= cfg.y0_m + cfg.size_m))
        u = (x - cfg.x0_m) / cfg.resolution_m - 0.5
        v = (y - cfg.y0_m) / cfg.resolution_m - 0.5
        all_inside = bool(inside.all())
        if not all_inside:
            u, v = np.where(inside, u, 0.0), np.where(inside, v, 0.0)
        i = np.clip(np.floor(u), 0, self.nx - 2).astype(np.int64)
        j = np.clip(np.floor(v), 0, self.ny - 2).astype(np.int64)
        fu, fv = np.clip(u - i, 0.0, 1.0), np.clip(v - j, 0.0, 1.0)
        if not len(x):
            i0 = i1 = j0 = j1 = 0
        else:
            i0, i1, j0, j1 = int(i.min()), int(i.max()) + 2, int(j.min()), int(j.max()) + 2
        wj = j1 - j0
        win = np.empty((len(names), i1 - i0, wj))                   # the window's layers
        for k, n in enumerate(names):
            win[k] = sources[n].reshape(self.shape)[i0:i1, j0:j1]
        win = win.reshape(len(names), (i1 - i0) * wj)
        known = np.isfinite(self.height.reshape(self.shape)[i0:i1, j0:j1])
        known[:-1] &= known[1:]                                     # all 4 corners observed
        known[:, :-1] &= known[:, 1:]
        f = (i - i0) * wj + (j - j0)
        valid = np.take(known.ravel(), f)
        if not all_inside:
            valid &= inside
        if not names:
            return {"valid": valid.reshape(shape)}
        val = None
        for ff, wt in ((f, (1 - fu) * (1 - fv)), (f + wj, fu * (1 - fv)),
                       (f + 1, (1 - fu) * fv), (f + wj + 1, fu * fv)):
            c = np.take(win, ff, axis=1)                            # (layers, N)
            val = wt * c if val is None else np.add(val, np.multiply(wt, c, out=c), out=val)
        out = val if valid.all() else np.where(valid, val, np.nan)
        res = {"valid": valid.reshape(shape)}
        for k, n in enumerate(names):
            res[n] = out[k].reshape(shape)
        return res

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
