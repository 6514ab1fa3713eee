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

This module holds the multilayer map that puts the layers together (:class:`TerrainMap`,
:func:`build_map`); the config (:class:`PTMConfig`, :mod:`studyutils.nav.ptm_config`) and the
layers' names are re-exported from it.

Conventions: world NED (x north, y east, z down), depth positive down; sensor frame x forward,
y starboard, z down; a pose is the 4 x 4 sensor-to-world matrix. Layer arrays are (nx, ny) with
axis 0 north and axis 1 east, like :class:`studyutils.sim.terrain.Surface`; cell (i, j) covers
``[x0 + i res, x0 + (i + 1) res) x [y0 + j res, y0 + (j + 1) res)``, its centre half a cell in.
"""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np

from studyutils.nav.elevation import UpdateStats, fuse_scan, plane_fit, point_variance
from studyutils.nav.occupancy import BlockOccupancy, NumpyOccupancy, OctoMapOccupancy, ray_keys, scan_rays
from studyutils.nav.ptm_config import PTMConfig
from studyutils.sim.sonar import check_pose
from studyutils.study import geometry

__all__ = ["LAYERS", "BlockOccupancy", "NumpyOccupancy", "OctoMapOccupancy", "PTMConfig", "TerrainMap",
           "UpdateStats", "build_map", "fuse_scan", "plane_fit", "point_variance", "ray_keys", "scan_rays"]

LAYERS = ("depth", "variance", "slope", "flatness", "valid")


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
        world = geometry.to_world(pts, pose)  # (M, 3) NED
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
