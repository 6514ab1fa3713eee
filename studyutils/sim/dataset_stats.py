"""Statistics of a survey dataset's frames, for the comparison with the paper (Sec. VII-A; ``fig00_dataset``).

:func:`frame_statistics` summarises a :class:`~studyutils.sim.dataset.MBESDataset`: returns per
ping, points per frame, footprint size and overlap, track length and speed, split sizes, and,
with the true seabed, how far the stitched ground truth and the input frames lie from it.
"""

from __future__ import annotations

import numpy as np

from studyutils.sim.dataset import FOOTPRINT_CELL_M, SPLITS, MBESDataset, footprint_cells
from studyutils.sim.terrain import Surface
from studyutils.study import geometry


def frame_statistics(ds: MBESDataset, surface: Surface | None = None) -> dict:
    """Per-dataset frame statistics (means over frames) for the comparison with the paper.

    With the true ``surface``, ``stitch_error_m`` is the mean vertical distance of the stitched
    ground-truth points (placed with the true pose) to the true seabed, and ``input_error_m``
    the same for the input frames: the analogue of the paper's "2 cm mean Chamfer distance
    error" of its global maps.
    """
    cells = [footprint_cells(ds.to_world(i, "gt_clean")[:, :2]) for i in range(len(ds))]
    overlap = [np.isin(cells[i], cells[i - 1], assume_unique=True).mean() for i in range(1, len(ds))]
    ext = []
    for i in range(0, len(ds), max(1, len(ds) // 50)):
        g = ds.gt_clean[i].astype(np.float64)
        ext.append(g[:, :2].max(0) - g[:, :2].min(0))
    ext = np.array(ext)

    def vertical_error(which: str) -> float | None:
        if surface is None:
            return None
        errs = []
        for i in range(0, len(ds), max(1, len(ds) // 40)):
            w = geometry.to_world(getattr(ds, which)[i].astype(np.float64), ds.true_poses[i])
            inside = surface.contains(w[:, 0], w[:, 1])
            errs.append(np.abs(w[inside, 2] - surface.depth_at(w[inside, 0], w[inside, 1])))
        return float(np.concatenate(errs).mean())
    speed = np.linalg.norm(np.diff(ds.true_poses[:, :3, 3], axis=0), axis=1) / np.diff(ds.t)
    out = {
        "frames": len(ds),
        "returns_per_ping_mean": float(ds.n_returns.mean()),
        "returns_per_ping_min": int(ds.n_returns.min()),
        "returns_per_ping_max": int(ds.n_returns.max()),
        "points_per_frame": int(ds.points.shape[1]),
        "gt_points_per_frame": int(ds.gt.shape[1]),
        "map_points_in_footprint_mean": float(ds.n_map_points.mean()),
        "footprint_m2_mean": float(np.mean([len(c) for c in cells]) * FOOTPRINT_CELL_M**2),
        "footprint_along_m": float(ext[:, 0].mean()),
        "footprint_across_m": float(ext[:, 1].mean()),
        "consecutive_overlap_mean": float(np.mean(overlap)) if overlap else None,
        "track_length_m": float(np.linalg.norm(np.diff(ds.true_poses[:, :3, 3], axis=0), axis=1).sum()),
        "speed_mps_mean": float(speed.mean()),
        "outliers_per_ping_mean": float(np.mean(ds.meta.get("n_outliers", [np.nan]))),
        "stitch_error_m": vertical_error("gt"),
        "input_error_m": vertical_error("points"),
    }
    for k, name in enumerate(SPLITS):
        out[f"{name}_frames"] = int((ds.split == k).sum())
    out["dropped_frames"] = int((ds.split < 0).sum())
    return out


__all__ = ["frame_statistics"]
