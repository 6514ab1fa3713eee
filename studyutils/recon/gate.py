"""The input outlier gate every method's input passes before sub-sampling (DESIGN.md sec. 11).

Farthest-point sampling and midpoint interpolation both favour isolated points, and the sonar's
range outliers sit 10-30 m off the seabed. A point is dropped when its depth (sensor z) is
farther than ``gate_m`` from the median depth of its ``k`` nearest neighbours in the horizontal
(x, y) plane. The prototype measured CD 1.47 -> 0.94 m from this gate alone.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from studyutils.study.checks import as_cloud


def outlier_gate(points: np.ndarray, gate_m: float = 1.0, k: int = 16) -> np.ndarray:
    """Boolean mask (M,) of the points that pass the gate; ``points`` (M, 3) in a sensor frame."""
    p = as_cloud(points, "the frame")
    if len(p) <= 2:
        return np.ones(len(p), bool)
    kk = min(k + 1, len(p))
    _, idx = cKDTree(p[:, :2]).query(p[:, :2], k=kk)
    med = np.median(p[idx[:, 1:], 2], axis=1)
    return np.abs(p[:, 2] - med) <= gate_m


def gated(points: np.ndarray, gate_m: float = 1.0) -> np.ndarray:
    """Every point of a frame that passes the gate, (M, 3) -> (K, 3); a clear error if none does."""
    p = np.asarray(points, dtype=np.float64)
    kept = p[outlier_gate(p, gate_m)]
    if len(kept) == 0:
        raise ValueError("the outlier gate removed every point of the frame")
    return kept


def spread(points: np.ndarray, m: int) -> np.ndarray:
    """``m`` starting points spread evenly over a frame's points (K, 3) -> (m, 3).

    The local diffusion starts from replicas of the input (eq. 3). Each of the K points is
    replicated ``m // K`` times and the remaining ``m % K`` replicas go to a farthest-point sample
    (open3d), so the start covers the footprint evenly; for ``m < K`` it is the farthest-point
    sample of ``m`` points. Deterministic: the same frame gives the same start.
    """
    import open3d as o3d

    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"spread needs a non-empty (K, 3) cloud, got shape {p.shape}")
    if m < 1:
        raise ValueError(f"the output size must be at least 1, got {m}")
    k = len(p)

    def fps(n: int) -> np.ndarray:
        if n == 0:
            return p[:0]
        if n >= k:
            return p
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        return np.asarray(pcd.farthest_point_down_sample(n).points)

    return np.concatenate([np.repeat(p, m // k, axis=0), fps(m % k)]) if m >= k else fps(m)
