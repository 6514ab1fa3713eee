"""Seeded seabed terrains at AUV scale: a real macro shape plus synthetic obstacles.

Two families (paper Sec. VII-A):

* ``ur`` -- URTerrain-like: undulating ridges and scattered rocks. Macro shape: the GMT
  ridge-flank grid ``mb.par.surf.1km.sq.nc`` scaled by 1/200 (1 km cells -> 5 m), i.e. an
  800 m x 800 m seabed with about 14 m of relief.
* ``rm`` -- RMTerrain-like: rugged, mountainous, steeper. Macro shape: a fully valid
  128 x 128 seamount window of ``data_w_nans.nc`` scaled by 1/25 (107 m cells -> 4.3 m),
  550 m x 550 m with about 19 m of relief, plus stronger rough detail.

One factor scales x, y and z, so the real slopes are kept. On top come seeded details that
matter to the paper's argument (midpoint interpolation wrongly fills obstacles in): ridges,
boulders, steps/cliffs and fractal roughness. The terrain is a function of world position, so
any window (the survey strip, the held-out navigation tile) is sampled from the same seabed.

Coordinates are NED: x north, y east, z down; the seabed is ``depth(x, y)`` in metres, positive
down. The mesh of a window splits every cell along the same diagonal, and :meth:`Surface.depth_at`
evaluates exactly that piecewise-planar surface, so ray casts and height queries agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import RectBivariateSpline
from scipy.ndimage import map_coordinates

from studyutils.io.grids import Grid, load_grid
from studyutils.study.seeding import stream

FAMILIES = ("ur", "rm")


@dataclass(frozen=True)
class TerrainConfig:
    """Parameters of one terrain family. Lengths in metres; counts per hectare (1e4 m^2)."""

    family: str
    macro_grid: str
    macro_rows: tuple[int, int]
    macro_cols: tuple[int, int]
    scale: float
    """One factor for x, y and z (keeps slopes)."""
    base_depth_m: float
    """Mean seabed depth of the macro shape."""
    ridge_amplitude_m: float
    ridge_wavelength_m: tuple[float, float]
    n_ridges: int
    boulders_per_ha: float
    boulder_radius_m: tuple[float, float]
    boulder_height_m: tuple[float, float]
    cliffs_per_ha: float
    cliff_height_m: tuple[float, float]
    cliff_length_m: tuple[float, float]
    roughness_m: float
    """Standard deviation of the fractal roughness (octaves 32 m down to 2 m)."""

    def __post_init__(self):
        if self.family not in FAMILIES:
            raise ValueError(f"unknown terrain family {self.family!r}; choose one of {FAMILIES}")
        if self.scale <= 0:
            raise ValueError("scale must be positive")


TERRAINS = {
    "ur": TerrainConfig(
        family="ur", macro_grid="gmt_ridges", macro_rows=(0, 160), macro_cols=(0, 160), scale=1 / 200,
        base_depth_m=110.0, ridge_amplitude_m=1.2, ridge_wavelength_m=(40.0, 90.0), n_ridges=4,
        boulders_per_ha=12.0, boulder_radius_m=(0.8, 2.5), boulder_height_m=(0.6, 2.0),
        cliffs_per_ha=0.15, cliff_height_m=(1.0, 3.0), cliff_length_m=(30.0, 80.0), roughness_m=0.12,
    ),
    "rm": TerrainConfig(
        family="rm", macro_grid="gmt_seamounts", macro_rows=(193, 321), macro_cols=(758, 886), scale=1 / 25,
        base_depth_m=90.0, ridge_amplitude_m=1.5, ridge_wavelength_m=(25.0, 60.0), n_ridges=3,
        boulders_per_ha=25.0, boulder_radius_m=(1.0, 4.0), boulder_height_m=(1.0, 4.0),
        cliffs_per_ha=0.4, cliff_height_m=(3.0, 8.0), cliff_length_m=(20.0, 60.0), roughness_m=0.35,
    ),
}


def terrain_config(family: str) -> TerrainConfig:
    try:
        return TERRAINS[family]
    except KeyError:
        raise ValueError(f"unknown terrain family {family!r}; choose one of {FAMILIES}") from None


@dataclass(frozen=True)
class Surface:
    """A sampled window of a seabed: a regular grid of depths and its triangle mesh.

    Attributes
    ----------
    x0, y0 : float
        North and east of sample (0, 0), metres.
    resolution_m : float
    depth : (nx, ny) float64
        Depth (positive down) at north ``x0 + i * res`` and east ``y0 + j * res``.
    """

    x0: float
    y0: float
    resolution_m: float
    depth: np.ndarray

    @classmethod
    def sample(cls, fn, x_range: tuple[float, float], y_range: tuple[float, float],
               resolution_m: float) -> "Surface":
        """A Surface of ``depth = fn(x, y)`` (broadcast over ij grids) on a window, endpoints included."""
        x = np.arange(x_range[0], x_range[1] + 1e-9, resolution_m)
        y = np.arange(y_range[0], y_range[1] + 1e-9, resolution_m)
        gx, gy = np.meshgrid(x, y, indexing="ij")
        return cls(float(x[0]), float(y[0]), float(resolution_m), np.asarray(fn(gx, gy), dtype=float))

    @property
    def x(self) -> np.ndarray:
        return self.x0 + self.resolution_m * np.arange(self.depth.shape[0])

    @property
    def y(self) -> np.ndarray:
        return self.y0 + self.resolution_m * np.arange(self.depth.shape[1])

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) in metres."""
        x, y = self.x, self.y
        return float(x[0]), float(x[-1]), float(y[0]), float(y[-1])

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (V, 3) float64 in NED and triangles (F, 3) int64.

        Cell (i, j) with corners a=(i, j), b=(i+1, j), c=(i+1, j+1), d=(i, j+1) is split along
        a-c into triangles (a, b, c) and (a, c, d).
        """
        nx, ny = self.depth.shape
        gx, gy = np.meshgrid(self.x, self.y, indexing="ij")
        vertices = np.column_stack([gx.ravel(), gy.ravel(), self.depth.ravel()])
        idx = np.arange(nx * ny).reshape(nx, ny)
        a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
        c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        triangles = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
        return vertices, triangles

    def contains(self, x, y) -> np.ndarray:
        x0, x1, y0, y1 = self.extent
        x, y = np.asarray(x), np.asarray(y)
        return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)

    def depth_at(self, x, y, clamp: bool = False) -> np.ndarray:
        """Exact depth of the meshed surface at north ``x``, east ``y`` (any matching shapes).

        Raises ValueError outside the window (the surface is not defined there), unless
        ``clamp`` is set: then a query outside takes the depth at the nearest edge point (for
        look-aheads of an autopilot, never for collision checks).
        """
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        if not np.isfinite(x).all() or not np.isfinite(y).all():
            raise ValueError("depth_at: non-finite query position")
        if clamp:
            x0, x1, y0, y1 = self.extent
            x, y = np.clip(x, x0, x1), np.clip(y, y0, y1)
        elif not self.contains(x, y).all():
            raise ValueError(f"depth_at: query outside the surface window {self.extent}")
        nx, ny = self.depth.shape
        u = (x - self.x0) / self.resolution_m
        v = (y - self.y0) / self.resolution_m
        i = np.clip(np.floor(u).astype(int), 0, nx - 2)
        j = np.clip(np.floor(v).astype(int), 0, ny - 2)
        fu, fv = u - i, v - j
        z = self.depth
        za, zb, zc, zd = z[i, j], z[i + 1, j], z[i + 1, j + 1], z[i, j + 1]
        lower = fu >= fv  # triangle (a, b, c)
        return np.where(lower, za + fu * (zb - za) + fv * (zc - zb), za + fv * (zd - za) + fu * (zc - zd))


class Terrain:
    """A seeded seabed of one family, defined at every (x, y) of its macro extent.

    Parameters
    ----------
    family : ``"ur"`` or ``"rm"``
    seed : int
        Seeds every synthetic detail through named streams (``terrain/<family>/...``).
    """

    def __init__(self, family: str, seed: int = 0):
        self.config = cfg = terrain_config(family)
        self.family, self.seed = family, int(seed)
        grid: Grid = load_grid(cfg.macro_grid)
        window = grid.heights[slice(*cfg.macro_rows), slice(*cfg.macro_cols)]
        if not np.isfinite(window).all():
            raise ValueError(f"macro window of {cfg.macro_grid} has NaN cells; choose a fully valid one")
        # grid rows run south->north (x), columns west->east (y); one factor scales all axes
        self.macro_res_m = (grid.resolution_m[1] * cfg.scale, grid.resolution_m[0] * cfg.scale)
        depth = -window * cfg.scale
        depth = depth - depth.mean() + cfg.base_depth_m
        nx, ny = depth.shape
        self.size_m = ((nx - 1) * self.macro_res_m[0], (ny - 1) * self.macro_res_m[1])
        self._macro = RectBivariateSpline(np.arange(nx) * self.macro_res_m[0],
                                          np.arange(ny) * self.macro_res_m[1], depth, kx=3, ky=3)
        self._draw_details()

    # ----------------------------------------------------------------------------- details
    def _draw_details(self):
        cfg, (lx, ly) = self.config, self.size_m
        area_ha = lx * ly / 1e4
        rng = stream(self.seed, f"terrain/{self.family}/ridges")
        self._ridges = [
            dict(angle=rng.uniform(0, np.pi), wavelength=rng.uniform(*cfg.ridge_wavelength_m),
                 phase=rng.uniform(0, 2 * np.pi), amplitude=cfg.ridge_amplitude_m * rng.uniform(0.5, 1.0))
            for _ in range(cfg.n_ridges)
        ]
        rng = stream(self.seed, f"terrain/{self.family}/boulders")
        n = rng.poisson(cfg.boulders_per_ha * area_ha)
        self._boulders = np.column_stack([
            rng.uniform(0, lx, n), rng.uniform(0, ly, n),
            rng.uniform(*cfg.boulder_radius_m, n), rng.uniform(*cfg.boulder_height_m, n),
        ])
        rng = stream(self.seed, f"terrain/{self.family}/cliffs")
        n = max(1, rng.poisson(cfg.cliffs_per_ha * area_ha))
        self._cliffs = np.column_stack([
            rng.uniform(0, lx, n), rng.uniform(0, ly, n), rng.uniform(0, np.pi, n),
            rng.uniform(*cfg.cliff_length_m, n), rng.uniform(*cfg.cliff_height_m, n) * rng.choice([-1, 1], n),
            rng.uniform(10.0, 30.0, n),
        ])
        rng = stream(self.seed, f"terrain/{self.family}/roughness")
        # fractal value noise: one random lattice per octave, amplitude halving with the spacing
        self._octaves = []
        for spacing in (32.0, 16.0, 8.0, 4.0, 2.0):
            shape = (int(lx / spacing) + 4, int(ly / spacing) + 4)
            self._octaves.append((spacing, rng.standard_normal(shape) * spacing / 32.0))
        norm = np.sqrt(sum((s / 32.0) ** 2 for s, _ in self._octaves))
        self._rough_scale = cfg.roughness_m / norm

    def _detail(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Synthetic detail (positive = shallower, i.e. up) on the grid ``xs`` (nx,) x ``ys`` (ny,)."""
        x, y = np.meshgrid(xs, ys, indexing="ij")
        up = np.zeros_like(x)
        for r in self._ridges:  # long-crested undulating ridges
            s = x * np.cos(r["angle"]) + y * np.sin(r["angle"])
            up += r["amplitude"] * np.sin(2 * np.pi * s / r["wavelength"] + r["phase"])
        for bx, by, radius, height in self._boulders:  # boulders: steep-sided domes
            i0, i1 = np.searchsorted(xs, [bx - radius, bx + radius])
            j0, j1 = np.searchsorted(ys, [by - radius, by + radius])
            if i1 > i0 and j1 > j0:
                rr = ((x[i0:i1, j0:j1] - bx) ** 2 + (y[i0:i1, j0:j1] - by) ** 2) / radius**2
                up[i0:i1, j0:j1] += height * np.sqrt(np.clip(1 - rr, 0, None))
        for cx, cy, angle, length, height, width in self._cliffs:
            # a terrace: a steep step (1 m wide tanh edge) along a segment, then a plateau that
            # slopes back to the surrounding seabed over ``width``; the ends taper over 5 m
            along = (x - cx) * np.cos(angle) + (y - cy) * np.sin(angle)
            across = -(x - cx) * np.sin(angle) + (y - cy) * np.cos(angle)
            taper = np.clip((length / 2 - np.abs(along)) / 5.0, 0, 1)
            back = np.clip(1 - across / width, 0, 1) ** 2
            up += height * 0.5 * (1 + np.tanh(across / 0.5)) * back * taper
        for spacing, lattice in self._octaves:
            up += self._rough_scale * map_coordinates(lattice, [x / spacing + 1, y / spacing + 1],
                                                      order=3, mode="nearest")
        return up

    # --------------------------------------------------------------------------- sampling
    def surface(self, x_range: tuple[float, float], y_range: tuple[float, float],
                resolution_m: float = 0.5) -> Surface:
        """Sample the seabed on a window (north range, east range) at ``resolution_m``."""
        (xa, xb), (ya, yb) = x_range, y_range
        lx, ly = self.size_m
        if not (0 <= xa < xb <= lx and 0 <= ya < yb <= ly):
            raise ValueError(f"window {x_range} x {y_range} is outside the terrain (0..{lx:.0f}, 0..{ly:.0f}) m")
        if resolution_m <= 0:
            raise ValueError("resolution_m must be positive")
        xs = xa + resolution_m * np.arange(int(np.floor((xb - xa) / resolution_m)) + 1)
        ys = ya + resolution_m * np.arange(int(np.floor((yb - ya) / resolution_m)) + 1)
        depth = self._macro(xs, ys) - self._detail(xs, ys)
        return Surface(float(xs[0]), float(ys[0]), float(resolution_m), depth)
