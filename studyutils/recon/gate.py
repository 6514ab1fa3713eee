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


def gate_and_resample(points: np.ndarray, n: int, rng: np.random.Generator, gate_m: float = 1.0) -> np.ndarray:
    """Gate a frame, then draw exactly ``n`` of the kept points (with replacement only if fewer)."""
    p = np.asarray(points, dtype=np.float64)
    kept = p[outlier_gate(p, gate_m)]
    if len(kept) == 0:
        raise ValueError("the outlier gate removed every point of the frame")
    idx = rng.choice(len(kept), size=n, replace=len(kept) < n)
    return kept[idx]
