"""Temporal context: past sonar frames in the current frame's coordinates (paper Sec. IV).

The paper's temporal attention (eq. 4) lets frame X_i look at X_{i-1} through bottleneck
features of about 8 m. The *context* mechanism hands the network the past returns themselves:
the union of X_i and the k previous frames, each moved into frame i's sensor coordinates by the
odometry and cropped to frame i's footprint (the sonar's two apertures and its range gate), is
the condition *and* the set the reverse process starts from. The past returns then enter every
level of the condition match and the point branch, and generated points can land where only a
past frame saw the seabed (multi-sweep LiDAR pipelines work the same way; docs/temporal_context.md).

This module also builds the inputs of the temporal-context benchmark:

* :func:`drop_sectors`: the current frame with contiguous beam sectors removed (a failed
  transducer section, a swath edge lost in a turn) while its past frames keep them;
* :func:`hole_mask`: the ground-truth points of the *hole region*, farther than ``d`` from every
  current return but within ``d`` of a past return: what only the past can tell;
* :func:`region_scores`: CD (eq. 11) and F-score restricted to such a region.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from studyutils.sim import sonar as sonar_mod
from studyutils.sim.dataset import in_aperture
from studyutils.study import geometry
from studyutils.study.checks import as_cloud

CONTROLS = ("past", "current", "elsewhere")
"""What stands in the place of the k past frames: the ``past`` frames themselves; the
``current`` frame k times (no new information); frames from ``elsewhere`` in the survey (the
same relative motion, another seabed)."""

HOLES = {"sector": (-15.0, 15.0), "edge": (35.0, 60.0)}
"""The beam sectors (across-track degrees, port negative) dropped from the current frame by the
holes benchmark: ``sector`` a failed transducer section under the vehicle, ``edge`` the
starboard swath edge lost in a turn."""

HOLE_DISTANCE_M = 2.0
"""d of the hole region: about three ground-truth spacings and twice the spacing of a
4,000-return frame, so that the ordinary gaps between current returns are not holes."""


def across_deg(points: np.ndarray) -> np.ndarray:
    """Across-track beam angle (degrees, starboard positive) of sensor-frame points (N, 3)."""
    p = np.asarray(points, dtype=np.float64)
    r = np.maximum(np.linalg.norm(p, axis=1), 1e-9)
    return np.degrees(np.arcsin(np.clip(p[:, 1] / r, -1.0, 1.0)))


def drop_sectors(points: np.ndarray, sectors_deg) -> np.ndarray:
    """``points`` (N, 3) without the returns whose across-track angle lies in any
    ``(lo, hi)`` degree sector of ``sectors_deg``."""
    p = np.asarray(points, dtype=np.float64)
    if isinstance(sectors_deg, str):
        if sectors_deg not in HOLES:
            raise ValueError(f"unknown hole pattern {sectors_deg!r}; choose one of {', '.join(HOLES)}")
        sectors_deg = [HOLES[sectors_deg]]
    a = across_deg(p)
    keep = np.ones(len(p), bool)
    for lo, hi in sectors_deg:
        keep &= ~((a >= lo) & (a <= hi))
    return p[keep]


def union(current: np.ndarray, past: list) -> np.ndarray:
    """The condition of the context mechanism: X_i and its past frames (each (M_k, 3), already
    in frame i's coordinates and cropped), stacked, with repeated points merged (a frame given
    twice adds nothing): (M, 3), X_i's points first in their order."""
    cur = np.asarray(current, dtype=np.float64).reshape(-1, 3)
    parts = [np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in past]
    if not parts:
        return cur
    both = np.concatenate([cur] + parts)
    _, first = np.unique(both, axis=0, return_index=True)
    return both[np.sort(first)]


def move_into(past: list, pose: np.ndarray) -> list:
    """Each ``(points (M_k, 3), pose_k (4, 4))`` of ``past`` moved into the sensor coordinates of
    ``pose`` (sensor-to-world, like each ``pose_k``): ``inv(pose) @ pose_k`` applied to its points."""
    moved = []
    for pts, pose_k in past:
        rel = geometry.relative(pose, pose_k)
        moved.append(geometry.to_world(np.asarray(pts, dtype=np.float64).reshape(-1, 3), rel))
    return moved


def crop(clouds: list, sonar_cfg=None) -> list:
    """Each cloud (in a frame's sensor coordinates) cut to that frame's footprint
    (:func:`studyutils.sim.dataset.in_aperture`; ``sonar_cfg`` default the study's sonar)."""
    sonar_cfg = sonar_mod.SonarConfig() if sonar_cfg is None else sonar_cfg
    return [q[in_aperture(q, sonar_cfg)] for q in clouds]


def condition(current: np.ndarray, pose: np.ndarray, past: list, sonar_cfg=None) -> np.ndarray:
    """The condition of a frame of a sequence: X_i joined with its past frames, each moved into
    frame i's sensor coordinates by the two poses (:func:`move_into`) and cropped to frame i's
    footprint (:func:`crop`), repeats merged (:func:`union`).

    ``current`` (N, 3) in its sensor coordinates with ``pose`` (4, 4) sensor-to-world; ``past``:
    a list of ``(points (M_k, 3), pose_k (4, 4))`` of earlier frames (any order); ``sonar_cfg``:
    the footprint's sonar (default the study's, :func:`studyutils.sim.dataset.sonar_config`).
    The streaming harnesses (:func:`studyutils.recon.survey.iter_survey`, the closed loop) build
    their condition from these, as :func:`studyutils.recon.methods.model_inputs` does from a dataset.
    """
    cur = np.asarray(current, dtype=np.float64).reshape(-1, 3)
    if not past:
        return cur
    return union(cur, crop(move_into(past, pose), sonar_cfg))


def hole_mask(gt: np.ndarray, current: np.ndarray, past: list, d_m: float = HOLE_DISTANCE_M) -> np.ndarray:
    """(M,) bool over ground-truth points: farther than ``d_m`` from every current return and
    within ``d_m`` of a return of a past frame (horizontal distance: the seabed is a height field
    in the sensor's down-looking frame)."""
    gt = as_cloud(gt, "ground truth")
    far = cKDTree(np.asarray(current)[:, :2]).query(gt[:, :2])[0] > d_m if len(current) else np.ones(len(gt), bool)
    pts = [np.asarray(p).reshape(-1, 3) for p in past if len(p)]
    if not pts:
        return np.zeros(len(gt), bool)
    near = cKDTree(np.concatenate(pts)[:, :2]).query(gt[:, :2])[0] <= d_m
    return far & near


def region_scores(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray, tau_m: float = 0.5, beta: float = 0.5) -> dict:
    """CD (eq. 11) and F-score restricted to the ground-truth points ``gt[mask]``.

    Completeness: the hole points' distances to the nearest reconstructed point. Accuracy: the
    distances to the ground truth of the reconstructed points whose nearest ground-truth point
    lies in the region (a reconstruction that puts nothing there pays in completeness alone).
    Returns NaN entries when the region is empty.
    """
    pred, gt = as_cloud(pred, "reconstruction"), as_cloud(gt, "ground truth")
    mask = np.asarray(mask, bool)
    nan = {"cd_m": np.nan, "accuracy_m": np.nan, "completeness_m": np.nan, "fscore": np.nan, "points": 0}
    if not mask.any():
        return nan
    d_gp = cKDTree(pred).query(gt[mask])[0]
    d_pg, j = cKDTree(gt).query(pred)
    own = mask[j]
    acc = float(d_pg[own].mean()) if own.any() else 0.0
    comp = float(d_gp.mean())
    p = float((d_pg[own] <= tau_m).mean()) if own.any() else 0.0
    r = float((d_gp <= tau_m).mean())
    b2 = beta * beta
    f = 0.0 if p == 0 and r == 0 else (1 + b2) * p * r / (b2 * p + r)
    return {"cd_m": acc + comp, "accuracy_m": acc, "completeness_m": comp, "fscore": f, "points": int(mask.sum())}


def vertical_error(points_world: np.ndarray, surface) -> dict:
    """|z - true depth(x, y)| of points in world NED (metres): median and 95th percentile."""
    p = as_cloud(points_world, "points")
    inside = surface.contains(p[:, 0], p[:, 1])
    e = np.abs(p[inside, 2] - surface.depth_at(p[inside, 0], p[inside, 1]))
    return {"vertical_median_m": float(np.median(e)), "vertical_p95_m": float(np.percentile(e, 95))}
