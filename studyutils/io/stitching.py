"""The one ground-truth stitcher: every sounding of a survey -> one map (the simulated datasets'
ground truth, :mod:`studyutils.sim.dataset`, and the real survey's, :mod:`studyutils.io.realworld`).

Two steps:

* **a robust per-column depth gate**: in every ``cell_m`` x ``cell_m`` column the depths of all
  soundings give a median and a robust spread (IQR / 1.349); a sounding farther from the median
  than ``max(gate_m, spread_factor x spread)`` is dropped. Dozens of overlapping pings fall in each
  column, so a sonar's range outliers (a few per cent, scattered through the water column) go
  while true steps keep their soundings (a step widens the column's spread). Without the gate the
  outliers survive the averaging (each in its own voxel) and swamp the map.
* **voxel averaging** (open3d's ``voxel_down_sample``): one point per occupied ``voxel_m`` cube,
  the mean of its soundings, on open3d's grid (anchored half a voxel below the kept soundings'
  lower bound).
"""

from __future__ import annotations

import numpy as np

from studyutils.study.checks import as_cloud


def stitch_map(points, voxel_m: float, cell_m: float, gate_m: float, spread_factor: float = 4.0) -> np.ndarray:
    """Stitch soundings into one map: the per-column gate, then voxel averaging (module doc).

    Parameters
    ----------
    points : (M, 3) float, metres in one world frame (georeferenced, finite), z down.
    voxel_m, cell_m, gate_m : float, metres, positive.

    Returns
    -------
    (K, 3) float64, K <= M, in open3d's order of the voxels.
    """
    import open3d as o3d

    p = as_cloud(points)
    for name, v in (("voxel_m", voxel_m), ("cell_m", cell_m), ("gate_m", gate_m)):
        if not v > 0:
            raise ValueError(f"{name} must be positive, got {v}")
    ij = np.floor(p[:, :2] / cell_m).astype(np.int64)
    ij -= ij.min(0)
    key = ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]   # columns in (i, j) order
    order = np.lexsort((p[:, 2], key))                      # by column, then by depth within it
    p, key = p[order], key[order]
    _, start, count = np.unique(key, return_index=True, return_counts=True)
    med = p[start + count // 2, 2]
    spread = (p[start + (3 * count) // 4, 2] - p[start + count // 4, 2]) / 1.349
    gate = np.maximum(gate_m, spread_factor * spread)
    keep = np.abs(p[:, 2] - np.repeat(med, count)) <= np.repeat(gate, count)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p[keep]))
    return np.asarray(pcd.voxel_down_sample(voxel_m).points)
