"""The input outlier gate every method's input passes (docs/model.md, "Outlier gate"), the diffusion's start
spread over the gated frame, and the merge that keeps the measured points in the output.

Farthest-point sampling and midpoint interpolation both favour isolated points, and the sonar's
range outliers sit 10-30 m off the seabed. A point is dropped when its depth (sensor z) is
farther than ``gate_m`` from the median depth of its ``k`` nearest neighbours in the horizontal
(x, y) plane. The prototype measured CD 1.47 -> 0.94 m from this gate alone.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from studyutils.recon.threads import query_workers
from studyutils.study.checks import as_cloud


def outlier_gate(points: np.ndarray, gate_m: float = 1.0, k: int = 16) -> np.ndarray:
    """Boolean mask (M,) of the points that pass the gate; ``points`` (M, 3) in a sensor frame."""
    p = as_cloud(points, "the frame")
    if len(p) <= 2:
        return np.ones(len(p), bool)
    kk = min(k + 1, len(p))
    _, idx = cKDTree(p[:, :2]).query(p[:, :2], k=kk, workers=query_workers())
    med = np.median(p[idx[:, 1:], 2], axis=1)
    return np.abs(p[:, 2] - med) <= gate_m


def gated(points: np.ndarray, gate_m: float = 1.0) -> np.ndarray:
    """Every point of a frame that passes the gate, (M, 3) -> (K, 3); a clear error if none does."""
    p = np.asarray(points, dtype=np.float64)
    kept = p[outlier_gate(p, gate_m)]
    if len(kept) == 0:
        raise ValueError("the outlier gate removed every point of the frame")
    return kept


def footprint_weights(points: np.ndarray, k: int = 8) -> np.ndarray:
    """(K,) each point's share of the frame's footprint: ``d_k^2``, the squared horizontal distance
    to its k-th nearest neighbour, normalised to sum 1 (equal shares for K <= 1)."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) <= 1:
        return np.ones(len(p))
    d, _ = cKDTree(p[:, :2]).query(p[:, :2], k=min(k + 1, len(p)), workers=query_workers())
    a = d[:, -1] ** 2
    total = a.sum()
    return a / total if total > 0 else np.full(len(p), 1.0 / len(p))


def spread(points: np.ndarray, m: int, weighting: str = "area", k: int = 8, keep: int | None = None,
           rows: bool = False):
    """``m`` starting points spread evenly over a frame's points (K, 3) -> (m, 3).

    The local diffusion starts from replicas of the input (eq. 3). Deterministic: the same frame
    gives the same start. ``weighting``:

    * ``"area"`` (the presets): point i gets a share of the m replicas proportional to the part of
      the footprint it stands for (:func:`footprint_weights`, largest-remainder rounding), so the
      start is even over the seabed where the input is not: a sonar frame is dense at nadir and
      sparse at the swath edges and in shadows, and an input point alone in a gap gets more
      replicas to fill it (completeness on URTerrain-like validation frames 0.41 ->
      0.36 m at 4,000 points). For m < K the points with the smallest shares get none.
    * ``"count"`` (the first release): each of the K points is replicated ``m // K`` times and
      the remaining ``m % K`` replicas go to a farthest-point sample (open3d); for ``m < K`` the
      farthest-point sample of ``m`` points.

    ``keep`` (area only; :attr:`~studyutils.study.config.SamplingConfig.candidates`): of the m
    replicas, the ``keep`` whose points have the largest footprint shares (ties by row), in row
    order: the starts in the frame's gaps, where the merge takes its generated points; the
    replicas of densely measured points, which it rarely takes, are not run. ``rows``: return
    ``(starts, kept rows)`` (rows into the m replicas; None for all of them).
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"spread needs a non-empty (K, 3) cloud, got shape {p.shape}")
    if m < 1:
        raise ValueError(f"the output size must be at least 1, got {m}")
    if weighting not in ("area", "count"):
        raise ValueError(f"unknown start weighting {weighting!r}; choose 'area' or 'count'")
    kept = None
    if weighting == "area":
        w = footprint_weights(p, k) * m
        n = np.floor(w).astype(np.int64)
        n[np.argsort(-(w - n), kind="stable")[: m - int(n.sum())]] += 1
        src = np.repeat(np.arange(len(p)), n)
        if keep is not None and keep < m:
            kept = np.sort(np.argsort(-w[src], kind="stable")[:max(int(keep), 1)])
            src = src[kept]
        out = p[src]
    elif keep is not None and keep < m:
        raise ValueError("pruned starts (keep < m) need the 'area' weighting")
    else:
        out = np.concatenate([np.repeat(p, m // len(p), axis=0), farthest_points(p, m % len(p))]) \
            if m >= len(p) else farthest_points(p, m)
    return (out, kept) if rows else out


def farthest_points(points: np.ndarray, n: int) -> np.ndarray:
    """A farthest-point sample (open3d) of ``n`` of the K points (all of them for n >= K)."""
    import open3d as o3d

    p = np.asarray(points, dtype=np.float64)
    if n <= 0:
        return p[:0]
    if n >= len(p):
        return p
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    return np.asarray(pcd.farthest_point_down_sample(n).points)


MERGE_RULES = ("none", "far", "hull")


def _inside_hull(measured: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(P,) whether each point lies in the convex hull of the measured (x, y); all True when the
    measured points span no area (fewer than 3, or collinear).

    The hull's facets (qhull, ``ConvexHull.equations``: ``a x + b y + c <= 0`` inside) tested one
    at a time: a few milliseconds for 20,000 points, where locating them in a Delaunay
    triangulation of the measurements took a network evaluation's time (the same answer:
    ``scripts/bench_sampler.py merge``)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        facets = ConvexHull(measured[:, :2]).equations
    except (QhullError, ValueError):
        return np.ones(len(points), bool)
    x, y = points[:, 0], points[:, 1]
    inside = np.ones(len(points), bool)
    for a, b, c in facets:
        inside &= a * x + b * y + c <= 1e-12
    return inside


def fill_indices(measured: np.ndarray, generated: np.ndarray, m: int, rule: str = "hull") -> np.ndarray:
    """Which generated points complete the measured ones to an output of ``m`` points.

    The output keeps every measured (gated) point and adds ``m - K`` generated points, those that
    fill the gaps. ``rule``: ``"far"``, the generated points farthest from any measured point;
    ``"hull"`` (the presets), the same among the points inside the measured footprint's convex
    hull (x, y) first, then the outside ones nearest first: the farthest points also include
    those that strayed past the swath's edges, where there is no seabed to find (chosen on
    validation frames, ``tab1_reconstruction``). Ties broken by index. Returns sorted indices
    (m - K,) into ``generated`` (none when K >= m).
    """
    if rule not in ("far", "hull"):
        raise ValueError(f"unknown fill rule {rule!r}; choose 'far' or 'hull'")
    measured, generated = np.asarray(measured, np.float64), np.asarray(generated, np.float64)
    extra = m - len(measured)
    if extra <= 0:
        return np.zeros(0, np.int64)
    if extra > len(generated):
        raise ValueError(f"need {extra} generated points to reach {m}, got {len(generated)}")
    d, _ = cKDTree(measured).query(generated, workers=query_workers())
    score = d if rule == "far" else np.where(_inside_hull(measured, generated), d, -1.0 / (1.0 + d))
    return np.sort(np.argsort(-score, kind="stable")[:extra])


def surface_depth(measured: np.ndarray, points: np.ndarray, k: int = 6) -> np.ndarray:
    """(P,) the depth z of the local measured surface under each point: the least-squares plane
    ``z = a x + b y + c`` through the ``k`` measured points horizontally nearest to it, evaluated
    at the point's (x, y). Offsets are taken from the point, so ``c`` is the answer; a small
    ridge keeps the fit finite when the neighbours are collinear (it then tends to their mean)."""
    measured, points = np.asarray(measured, np.float64), np.asarray(points, np.float64)
    if len(points) == 0:
        return np.zeros(0)
    k = int(min(k, len(measured)))
    if k < 1:
        raise ValueError("surface_depth needs at least one measured point")
    _, nb = cKDTree(measured[:, :2]).query(points[:, :2], k=k, workers=query_workers())
    nb = nb.reshape(len(points), k)
    near = measured[nb]                                                   # (P, k, 3)
    a = np.concatenate([near[..., :2] - points[:, None, :2], np.ones((len(points), k, 1))], axis=-1)
    ata = np.einsum("pki,pkj->pij", a, a) + 1e-6 * np.eye(3)
    atb = np.einsum("pki,pk->pi", a, near[..., 2])
    return np.linalg.solve(ata, atb[..., None])[:, 2, 0]


def keep_measured(measured: np.ndarray, generated: np.ndarray, m: int, indices: np.ndarray | None = None,
                  rule: str = "hull", surface_k: int = 0, surface_weight: float = 0.0) -> np.ndarray:
    """(m, 3) the reconstruction that keeps the measurements: every measured point (a
    farthest-point sample of them when K > m) followed by the generated points ``indices``
    (default :func:`fill_indices` with ``rule``). A sonar return is the best estimate of the
    seabed where it was measured; the diffusion model adds the points the frame lacks.

    With ``surface_k > 0`` each added point's depth is pulled toward the local measured surface:
    ``z <- (1 - surface_weight) z + surface_weight * surface_depth(measured, point, surface_k)``,
    its (x, y) unchanged. The generated points are a sample, so each carries the sampler's spread
    in z; the plane through the nearest returns is an independent estimate of the same depth,
    and the blend of the two is closer to the seabed than either (the presets: k = 6, weight
    0.75, chosen on validation frames in ``tab1_reconstruction``, where the blend is also
    applied to the start x_T alone, to show what the reverse process adds).
    """
    measured = np.asarray(measured, np.float64)
    if len(measured) >= m:
        return farthest_points(measured, m)
    sel = fill_indices(measured, generated, m, rule) if indices is None else np.asarray(indices)
    fill = np.array(np.asarray(generated, np.float64)[sel])
    if surface_k > 0 and surface_weight > 0 and len(fill):
        fill[:, 2] = (1.0 - surface_weight) * fill[:, 2] + surface_weight * surface_depth(measured, fill, surface_k)
    return np.concatenate([measured, fill])
