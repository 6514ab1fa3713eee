"""A survey grid a hydrographer can use: robust per-cell depth from soundings and reconstruction.

The navigation map (:class:`studyutils.nav.ptm.TerrainMap`, the paper's Sec. V) fuses each
frame as it comes and lets the shallowest surface win a cell, which suits a planner (a stray
shallow point is a cautious error) but not a chart: one stray point sets a cell. A survey grid is
built once from every sounding, so it can be robust. :func:`grid_cells` is the cell rule:

1. **Measured first.** A cell with at least ``dense`` measured soundings is estimated from them
   alone: the reconstruction never changes a cell the sonar covered well. A cell with fewer
   pools its soundings with the reconstructed points that fell in it.
2. **Median with an outlier gate** (the per-cell form of the robust filters of swath
   processing): the pool's median ``m`` and its median absolute deviation; a point is kept when
   ``|z - m| <= k max(1.4826 MAD, sigma_i)``, ``sigma_i`` its own stated std (a point is never
   gated for lying within its own uncertainty; two points alone cannot gate each other away).
3. **The estimate** is the mean of the kept points; its standard error is
   ``sqrt(max(s^2, mean sigma_i^2) / n)`` with ``s^2`` the kept points' sample variance
   (0 for one point): the in-cell spread where there is one, the points' own variance where
   the spread says nothing.

Before the cells, :func:`gate_reconstruction` drops reconstructed points that no measurement
supports: above the sea surface (depth <= 0), or farther outside their frame's measured depth
range than ``k`` of their own std.

Everything is vectorised over sorted cell ids: ``O(N log N)`` for N points, no Python loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAD_TO_STD = 1.482_602_218_505_602
GATE_K = 3.0
"""Outlier gate and reconstruction gate, in stds (a 3-sigma gate: 0.27 % of Gaussian points lost)."""
DENSE = 3
"""Measured soundings from which a cell ignores the reconstruction (3: a median needs 3)."""


@dataclass(frozen=True)
class Grid:
    """A regular grid: cell (row i, column j) covers north ``[y0 + i res, y0 + (i+1) res)`` and
    east ``[x0 + j res, x0 + (j+1) res)``: rows run north (``y``), columns east (``x``)."""

    x0_m: float
    y0_m: float
    resolution_m: float
    nx: int
    ny: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.ny, self.nx

    @property
    def x(self) -> np.ndarray:
        """(nx,) cell-centre eastings."""
        return self.x0_m + self.resolution_m * (np.arange(self.nx) + 0.5)

    @property
    def y(self) -> np.ndarray:
        """(ny,) cell-centre northings."""
        return self.y0_m + self.resolution_m * (np.arange(self.ny) + 0.5)

    def cell_of(self, east: np.ndarray, north: np.ndarray) -> np.ndarray:
        """(N,) int64 flat cell id (row * nx + column) of each point; -1 outside the grid."""
        j = np.floor((np.asarray(east) - self.x0_m) / self.resolution_m)
        i = np.floor((np.asarray(north) - self.y0_m) / self.resolution_m)
        inside = (i >= 0) & (i < self.ny) & (j >= 0) & (j < self.nx)
        out = np.full(len(j), -1, dtype=np.int64)
        out[inside] = i[inside].astype(np.int64) * self.nx + j[inside].astype(np.int64)
        return out

    @classmethod
    def covering(cls, extent_ne: tuple[float, float, float, float], resolution_m: float,
                 margin_m: float = 0.0) -> Grid:
        """The grid on multiples of ``resolution_m`` that holds the (north min, north max, east min,
        east max) extent with ``margin_m`` to spare."""
        if not (resolution_m > 0 and np.isfinite(resolution_m)):
            raise ValueError(f"resolution must be a positive number of metres, got {resolution_m}")
        n0, n1, e0, e1 = extent_ne
        x0 = np.floor((e0 - margin_m) / resolution_m) * resolution_m
        y0 = np.floor((n0 - margin_m) / resolution_m) * resolution_m
        nx = int(np.floor((e1 + margin_m - x0) / resolution_m)) + 1
        ny = int(np.floor((n1 + margin_m - y0) / resolution_m)) + 1
        return cls(float(x0), float(y0), float(resolution_m), nx, ny)


def gate_reconstruction(depth: np.ndarray, std: np.ndarray, measured_range: tuple[float, float],
                        k: float = GATE_K, surface: bool = True) -> np.ndarray:
    """(N,) bool: reconstructed points to keep: within ``k`` of their own std of the frame's
    measured depth range ``(lo, hi)`` and, with ``surface`` (depths below the sea surface, as
    for sonar files), below the surface."""
    lo, hi = measured_range
    d, s = np.asarray(depth), np.asarray(std)
    keep = (d >= lo - k * s) & (d <= hi + k * s)
    return keep & (d > 0) if surface else keep


def _group_starts(sorted_cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cells, start, count) of the runs of equal ids in a sorted array."""
    if len(sorted_cells) == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z, z
    edge = np.flatnonzero(np.diff(sorted_cells)) + 1
    start = np.concatenate([[0], edge])
    count = np.diff(np.concatenate([start, [len(sorted_cells)]]))
    return sorted_cells[start], start, count


def _median_sorted(values: np.ndarray, start: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Per-group median of ``values`` sorted within each group."""
    lo = values[start + (count - 1) // 2]
    hi = values[start + count // 2]
    return 0.5 * (lo + hi)


@dataclass
class CellLayers:
    """The grid's layers, each (ny, nx): ``depth`` (m, NaN empty), ``depth_std`` (its standard
    error, m), ``hits`` (points kept in the estimate), ``measured`` (sonar soundings in the cell,
    before the gate), ``reconstructed`` (reconstructed points kept), ``rejected`` (points the
    outlier gate dropped)."""

    depth: np.ndarray
    depth_std: np.ndarray
    hits: np.ndarray
    measured: np.ndarray
    reconstructed: np.ndarray
    rejected: np.ndarray


def grid_cells(grid: Grid, cells: np.ndarray, depth: np.ndarray, var: np.ndarray, is_measured: np.ndarray,
               dense: int = DENSE, k: float = GATE_K) -> CellLayers:
    """The cell rule of the module doc.

    Parameters
    ----------
    grid : the :class:`Grid`. cells : (N,) flat cell ids (:meth:`Grid.cell_of`; -1 is ignored).
    depth, var : (N,) depth (m, positive down) and its variance (m^2) per point.
    is_measured : (N,) bool, True for sonar soundings, False for reconstructed points.
    dense, k : :data:`DENSE`, :data:`GATE_K`.
    """
    cells = np.asarray(cells, np.int64)
    depth = np.asarray(depth, np.float64)
    var = np.asarray(var, np.float64)
    meas = np.asarray(is_measured, bool)
    if not (cells.shape == depth.shape == var.shape == meas.shape) or cells.ndim != 1:
        raise ValueError(f"cells, depth, var and is_measured must be (N,) alike, got {cells.shape}, "
                         f"{depth.shape}, {var.shape}, {meas.shape}")
    ok = (cells >= 0) & np.isfinite(depth) & np.isfinite(var) & (var >= 0)
    cells, depth, var, meas = cells[ok], depth[ok], var[ok], meas[ok]
    n_cells = grid.nx * grid.ny
    measured = np.bincount(cells[meas], minlength=n_cells)
    # 1. measured first: a dense cell drops its reconstructed points
    use = meas | (measured[cells] < dense)
    cells, depth, var, meas = cells[use], depth[use], var[use], meas[use]
    # 2. median and MAD per cell
    order = np.lexsort((depth, cells))
    c, d = cells[order], depth[order]
    ids, start, count = _group_starts(c)
    med = _median_sorted(d, start, count)
    med_pt = np.repeat(med, count)
    dev = np.abs(d - med_pt)
    order2 = np.lexsort((dev, c))
    mad = _median_sorted(dev[order2], start, count)
    sig = np.sqrt(var[order])
    gate = k * np.maximum(MAD_TO_STD * np.repeat(mad, count), sig)
    keep = dev <= gate
    # 3. mean and standard error of the kept points
    grp = np.repeat(np.arange(len(ids)), count)[keep]
    n = np.bincount(grp, minlength=len(ids)).astype(np.float64)
    dk = d[keep]
    s1 = np.bincount(grp, dk, minlength=len(ids))
    mean = s1 / np.maximum(n, 1)
    resid = dk - mean[grp]
    ss = np.bincount(grp, resid * resid, minlength=len(ids))
    spread = np.where(n > 1, ss / np.maximum(n - 1, 1), 0.0)
    own = np.bincount(grp, var[order][keep], minlength=len(ids)) / np.maximum(n, 1)
    se = np.sqrt(np.maximum(spread, own) / np.maximum(n, 1))
    recon_kept = np.bincount(grp[~meas[order][keep]], minlength=len(ids))

    def layer(values, fill, dtype):
        out = np.full(n_cells, fill, dtype=dtype)
        out[ids] = values
        return out.reshape(grid.shape)

    return CellLayers(depth=layer(mean, np.nan, np.float64), depth_std=layer(se, np.nan, np.float64),
                      hits=layer(n.astype(np.int64), 0, np.int64), measured=measured.reshape(grid.shape),
                      reconstructed=layer(recon_kept, 0, np.int64),
                      rejected=layer(count - n.astype(np.int64), 0, np.int64))
