"""Ragged point clouds on disk: per-frame arrays of different lengths in one npz.

Frames differ in size, so each keyword's frames are concatenated and stored beside one
``offsets`` array (F + 1,): frame i is rows ``offsets[i]:offsets[i + 1]``. The reconstruction
caches (:mod:`studyutils.recon.methods`), the map statistics' spread cache
(:mod:`studyutils.nav.mapstats`) and the whole pings (:mod:`studyutils.sim.pings`) are stored so.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from studyutils.study import paths


def save_clouds(path: Path, **lists) -> None:
    """Write per-frame arrays (each keyword a list of (N_i, ...) arrays, the same N_i in every
    list) as one npz with their ``offsets``, atomically (a killed run leaves no partial file)."""
    sizes = [[len(a) for a in v] for v in lists.values()]
    if any(s != sizes[0] for s in sizes):
        raise ValueError("every list needs the same per-frame sizes")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with paths.atomic_path(path) as tmp:
        np.savez(tmp, offsets=np.concatenate([[0], np.cumsum(sizes[0])]), **{k: np.concatenate(v) for k, v in lists.items()})


def load_clouds(path: Path, *names: str) -> tuple[list[np.ndarray], ...]:
    """The lists ``names`` of :func:`save_clouds`'s file, as float64; a file without ``offsets``
    (the first release's reconstruction caches) holds equal-size frames."""
    with np.load(path, allow_pickle=False) as f:
        if "offsets" not in f.files:
            return tuple(list(f[k].astype(np.float64)) for k in names)
        cuts = f["offsets"][1:-1]
        return tuple(np.split(f[k].astype(np.float64), cuts) for k in names)


__all__ = ["load_clouds", "save_clouds"]
