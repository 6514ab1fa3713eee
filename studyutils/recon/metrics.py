"""Reconstruction metrics: Chamfer distance (paper eq. 11) and F-score (docs/metrics.md, "F-score").

* ``chamfer_distance``: CD = mean_y min_g |y - g| + mean_g min_y |g - y|, Euclidean distances
  (not squared), the *sum* of the two means, in metres, as paper eq. 11. LiDiff reports half of
  it; :func:`chamfer_distance` returns the paper's sum and :func:`chamfer_terms` both halves.
* ``f_score``: precision P = share of reconstructed points within ``tau`` of the GT, recall
  R = share of GT points within ``tau`` of the reconstruction,
  F = (1 + b^2) P R / (b^2 P + R), b = 0.5, tau = 0.5 m. It lies in [0, 1].

Nearest neighbours come from ``scipy.spatial.cKDTree`` (exact).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from studyutils.study.checks import as_cloud


def nearest_distances(a, b) -> tuple[np.ndarray, np.ndarray]:
    """(d_ab, d_ba): for every point of a its distance to b's nearest point, and vice versa."""
    a, b = as_cloud(a, "a"), as_cloud(b, "b")
    d_ab, _ = cKDTree(b).query(a)
    d_ba, _ = cKDTree(a).query(b)
    return d_ab, d_ba


def chamfer_terms(pred, gt) -> tuple[float, float]:
    """(mean_y min_g |y - g|, mean_g min_y |g - y|): accuracy and completeness terms, metres."""
    d_pg, d_gp = nearest_distances(as_cloud(pred, "reconstruction"), as_cloud(gt, "ground truth"))
    return float(d_pg.mean()), float(d_gp.mean())


def chamfer_distance(pred, gt) -> float:
    """Paper eq. 11: the sum of the two mean nearest-neighbour distances (metres)."""
    return evaluate(pred, gt)["cd_m"]


def f_score(pred, gt, tau_m: float = 0.5, beta: float = 0.5) -> tuple[float, float, float]:
    """(F, precision, recall) at threshold ``tau_m`` with weight ``beta`` (paper: 0.5 m, 0.5)."""
    m = evaluate(pred, gt, tau_m, beta)
    return m["fscore"], m["precision"], m["recall"]


def evaluate(pred, gt, tau_m: float = 0.5, beta: float = 0.5) -> dict:
    """CD (paper, sum), CD/2 (LiDiff's half), both terms, F-score, precision, recall."""
    if tau_m <= 0 or beta <= 0:
        raise ValueError("tau_m and beta must be positive")
    d_pg, d_gp = nearest_distances(as_cloud(pred, "reconstruction"), as_cloud(gt, "ground truth"))
    acc, comp = float(d_pg.mean()), float(d_gp.mean())
    p, r = float((d_pg <= tau_m).mean()), float((d_gp <= tau_m).mean())
    b2 = beta * beta
    f = 0.0 if p == 0 and r == 0 else (1 + b2) * p * r / (b2 * p + r)
    return {"cd_m": acc + comp, "cd_half_m": 0.5 * (acc + comp), "accuracy_m": acc, "completeness_m": comp,
            "fscore": f, "precision": p, "recall": r}


def obstacle_errors(pred, gt, tau_m: float = 0.5, radius_m: float = 2.0, relief_m: float = 1.0) -> dict:
    """Where a reconstruction leaves the seabed near obstacles (paper Sec. VII-B(2), Fig. 4).

    A reconstructed point is *in relief* when the ground truth within ``radius_m`` of it
    (horizontally) spans more than ``relief_m`` in depth: a cliff, a boulder or a ridge flank. It is
    *off the seabed* when its nearest ground-truth point is farther than ``tau_m``. Straight-line
    filling (Mid-I) puts points across such places that no seabed supports.

    Returns ``{"off": (M,) bool, "relief": (M,) bool, "share_off": float, "share_off_in_relief": float,
    "share_in_relief": float}`` for the M reconstructed points (``share_off_in_relief`` is NaN when
    no point lies in relief).
    """
    pred, gt = as_cloud(pred, "reconstruction"), as_cloud(gt, "ground truth")
    d, _ = cKDTree(gt).query(pred)
    off = d > tau_m
    z = gt[:, 2]
    relief = np.zeros(len(pred), bool)
    for i, nb in enumerate(cKDTree(gt[:, :2]).query_ball_point(pred[:, :2], r=radius_m)):
        if len(nb) > 1:
            relief[i] = np.ptp(z[nb]) > relief_m
    share = float(off[relief].mean()) if relief.any() else float("nan")
    return {"off": off, "relief": relief, "share_off": float(off.mean()), "share_off_in_relief": share,
            "share_in_relief": float(relief.mean())}
