"""Study configuration: frozen dataclasses with the paper's values as defaults, and presets.

Three presets share one set of fields (DESIGN.md sec. 4):

* ``paper`` -- the paper's sizes; meant for a GPU.
* ``full``  -- the study default on 2 CPU cores (the shipped checkpoints and ``figures/``).
* ``quick`` -- tiny sizes for CI; differs from ``full`` only in budget fields
  (point counts, frame counts, widths, steps, epochs), never in what is computed.

A config is hashed (:func:`config_hash`) to key caches and to check that a checkpoint or a cached
dataset belongs to the config that asks for it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any

PRESET_NAMES = ("quick", "full", "paper")


@dataclass(frozen=True)
class DataConfig:
    """Simulated MBES datasets (paper Sec. VII-A)."""

    points_per_frame: int = 6000
    """N: points kept per sonar frame after gating and sub-sampling (paper: 5,000-8,000)."""
    gt_ratio: int = 10
    """r: ground-truth points per frame are r x N (paper: r = 10)."""
    ur_frames: int = 420
    """Frames of the URTerrain-like survey (paper: 420)."""
    rm_frames: int = 220
    """Frames of the RMTerrain-like survey (paper: 220)."""
    ur_altitude_m: float = 50.0
    """AUV altitude above the seabed on URTerrain-like (paper: 50 m)."""
    rm_altitude_m: float = 35.0
    """AUV altitude above the seabed on RMTerrain-like (paper: 35 m)."""
    beam_resolution_deg: float = 0.5
    """Angular spacing of the simulated MBES beams (paper: 0.5 deg)."""
    nav_tile_m: float = 250.0
    """Side of the held-out navigation tile (paper: 250 m x 250 m)."""
    map_voxel_m: float = 0.25
    """Voxel of the stitched global map the ground truth is cropped from (averaged per voxel)."""
    ins_noise: bool = True
    """Odometry with INS drift (the poses used for stitching and for X_{i-1}); False: perfect."""


@dataclass(frozen=True)
class StudyConfig:
    """Everything a notebook needs to know about its budget, in one frozen object."""

    preset: str = "full"
    seed: int = 0
    data: DataConfig = field(default_factory=DataConfig)


def _quick() -> StudyConfig:
    return StudyConfig(
        preset="quick",
        data=DataConfig(points_per_frame=300, ur_frames=150, rm_frames=100, beam_resolution_deg=2.0,
                        map_voxel_m=0.5),
    )


def _full() -> StudyConfig:
    return StudyConfig(preset="full", data=DataConfig(points_per_frame=1000, map_voxel_m=0.5))


def _paper() -> StudyConfig:
    return StudyConfig(preset="paper", data=DataConfig(points_per_frame=4000))


_PRESETS = {"quick": _quick, "full": _full, "paper": _paper}


def get_preset(name: str, seed: int = 0) -> StudyConfig:
    """The config of preset ``name`` (``quick``, ``full`` or ``paper``) with ``seed``.

    Raises
    ------
    ValueError
        For an unknown preset name; the message lists the known ones.
    """
    try:
        make = _PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown preset {name!r}; choose one of {', '.join(PRESET_NAMES)}"
        ) from None
    return replace(make(), seed=int(seed))


def preset_for(quick: bool, seed: int = 0) -> StudyConfig:
    """The preset a notebook runs: ``quick`` when ``QUICK`` is set, else ``full``."""
    return get_preset("quick" if quick else "full", seed=seed)


def to_dict(cfg: Any) -> dict:
    """A plain, JSON-serialisable dict of a (nested) config dataclass."""
    if not is_dataclass(cfg):
        raise TypeError(f"expected a config dataclass, got {type(cfg).__name__}")
    return dataclasses.asdict(cfg)


def from_dict(cls: type, values: dict) -> Any:
    """Rebuild a (nested) config dataclass from :func:`to_dict` output; unknown keys fail."""
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ValueError(f"{cls.__name__} has no field(s) {unknown}; the config is from another version")
    kwargs = {}
    for name, value in values.items():
        ftype = known[name].type
        sub = _DATACLASSES.get(ftype if isinstance(ftype, str) else getattr(ftype, "__name__", ""))
        kwargs[name] = from_dict(sub, value) if sub is not None and isinstance(value, dict) else value
    return cls(**kwargs)


def config_hash(cfg: Any, length: int = 12) -> str:
    """A stable hex digest of a config: the same values give the same hash on every machine."""
    text = json.dumps(to_dict(cfg), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:length]


_DATACLASSES = {"DataConfig": DataConfig, "StudyConfig": StudyConfig}
