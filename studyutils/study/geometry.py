"""Rigid transforms of point clouds: the one sensor-to-world transform of the package.

A pose is a (4, 4) sensor-to-world matrix ``[[R, t], [0, 1]]`` (NED world; the sensor frame of
``studyutils.sim.sonar``). Every module that moves points between a frame and the world, or
from one frame into another, calls these; they sit on the lowest floor of the package so that
``io``, ``sim``, ``recon`` and ``nav`` share them.
"""

from __future__ import annotations

import numpy as np


def _checked(points, pose) -> tuple[np.ndarray, np.ndarray]:
    points, pose = np.asarray(points), np.asarray(pose)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    if pose.shape != (4, 4):
        raise ValueError(f"pose must be a (4, 4) sensor-to-world matrix, got {pose.shape}")
    return points, pose


def to_world(points_sensor, pose) -> np.ndarray:
    """Sensor-frame points into the world: ``p_w = R p_s + t``.

    points_sensor (N, 3); pose (4, 4). Returns (N, 3), float64 for float32 or float64 input.
    """
    p, pose = _checked(points_sensor, pose)
    return p @ pose[:3, :3].T + pose[:3, 3]


def to_sensor(points_world, pose) -> np.ndarray:
    """World points into the sensor frame of ``pose``: ``p_s = R^T (p_w - t)``."""
    p, pose = _checked(points_world, pose)
    return (p - pose[:3, 3]) @ pose[:3, :3]


def relative(pose_to, pose_from) -> np.ndarray:
    """The (4, 4) transform taking points of the frame at ``pose_from`` into the frame at
    ``pose_to``: ``inv(pose_to) @ pose_from``."""
    return np.linalg.inv(np.asarray(pose_to, dtype=np.float64)) @ np.asarray(pose_from, dtype=np.float64)


__all__ = ["relative", "to_sensor", "to_world"]
