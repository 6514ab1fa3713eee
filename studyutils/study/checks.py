"""Input checks shared by every module that takes a point cloud."""

from __future__ import annotations

import numpy as np


def as_cloud(points, name: str = "points", min_points: int = 1) -> np.ndarray:
    """``points`` as a float64 (N, 3) array, or a ValueError that says what is wrong.

    Refuses other shapes, fewer than ``min_points`` points (an empty cloud when 1) and any
    NaN or inf, naming ``name`` in the message.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) point cloud, got shape {p.shape}")
    if len(p) < min_points:
        raise ValueError(f"{name} is empty" if len(p) == 0 else
                         f"{name} needs at least {min_points} points, got {len(p)}")
    if not np.isfinite(p).all():
        raise ValueError(f"{name} holds {int((~np.isfinite(p)).any(axis=1).sum())} non-finite (NaN or inf) points")
    return p
