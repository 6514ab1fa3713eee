"""The whole pings behind a survey dataset: every return of every frame, not only the N kept.

A dataset frame X_i holds N returns drawn at random from its ping (:mod:`studyutils.sim.dataset`);
a real MBES ping holds them all (about 16,000 at the paper's 0.5 deg beams). Table I's
any-density-in study needs the whole pings, so :func:`survey_pings` flies the
same survey with the same seeds again and returns every ping: the N points of frame i are a
subset of ping i (a test checks it). Cached in ``<cache>/datasets/`` beside the dataset, under
the dataset's own key, so a change to the simulation rebuilds both.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from studyutils.io.clouds import load_clouds, save_clouds
from studyutils.sim import dataset as dsm
from studyutils.sim.terrain import Terrain
from studyutils.study import paths
from studyutils.study.config import StudyConfig


def pings_path(cfg: StudyConfig, family: str):
    return paths.cache_dir() / "datasets" / f"pings_{family}_{dsm.cache_key(cfg, family, 'survey')}.npz"


def survey_pings(cfg: StudyConfig, family: str, progress: bool = False) -> list[np.ndarray]:
    """Every whole ping of ``family``'s survey, in its frame's sensor coordinates: list of (M_i, 3).

    Frame i of :func:`studyutils.sim.dataset.build_dataset` (same config) holds N of ping i's
    returns. About as long as building the dataset the first time (seconds afterwards; the
    arrays are kept for the process, so treat them as read-only).
    """
    return _load_or_build(cfg, family, progress)


@lru_cache(maxsize=2)
def _load_or_build(cfg: StudyConfig, family: str, progress: bool) -> list[np.ndarray]:
    """Once per process and (config, family): every caller of a density study asks per frame."""
    path = pings_path(cfg, family)
    if path.is_file():
        return load_clouds(path, "points")[0]
    n_frames, altitude = dsm.family_params(cfg.data, family)
    lay = dsm.LAYOUTS[family]
    surface = Terrain(family, cfg.seed).surface(lay.strip_x, lay.strip_y, dsm.MESH_RESOLUTION_M)
    waypoints = np.array([[lay.line_x0, lay.line_y], [lay.strip_x[1] - 25.0, lay.line_y]])
    *_, pings = dsm.fly_and_ping(surface, waypoints, altitude, n_frames, cfg.data, cfg.seed,
                                  f"{family}-survey", progress)
    # float32 as stored, so a fresh build and a cached read give the same arrays
    points = [np.asarray(p.points, dtype=np.float32).astype(np.float64) for p in pings]
    save_clouds(path, points=[p.astype(np.float32) for p in points])
    return points
