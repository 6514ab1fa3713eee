"""Study configuration: frozen dataclasses with the paper's values as defaults, and presets.

Three presets share one set of fields (docs/architecture.md, "Presets"):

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
import math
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

    @property
    def points_out(self) -> int:
        """r x N: the points of a ground-truth frame, and of every reconstruction of one."""
        return self.points_per_frame * self.gt_ratio


VARIANTS = ("lidiff", "ours_s", "ours_t", "ours", "pudm")
UPSAMPLERS = ("gradpu", "pointr")
"""The point-upsampling baselines (Grad-PU, PoinTr) trained by :mod:`studyutils.recon.upsamplers`."""
START_RULES = ("area", "count")
MERGE_RULES = ("none", "far", "hull")


def _check_count(name: str, value, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


@dataclass(frozen=True)
class SamplingConfig:
    """How a trained diffusion model is sampled: the settings that need no retraining, passed as
    one object (``Reconstructor.reconstruct(..., sampling=...)``) and hashed into the
    reconstruction caches' keys (:meth:`key`).

    Where a run's values come from, in one place (:meth:`resolve`): the preset's (the
    ``ModelConfig`` fields of the same names, chosen on validation frames), under what a
    checkpoint fixes (a distilled sampler's steps and guidance, its ``sampler``), under what the
    caller asks. The defaults here are the paper's."""

    guidance: float = 6.0
    """Classifier-free guidance weight w (eq. 6; paper: 6); at w = 1 one network pass per step."""
    sample_steps: int = 10
    """DPM-Solver++ steps (paper: 50)."""
    start: str = "area"
    """How the replicas the local process starts from are spread over the gated frame
    (:func:`studyutils.recon.gate.spread`): ``area`` or ``count``."""
    merge: str = "hull"
    """What a reconstruction returns: ``none``, the generated points alone; ``far`` or ``hull``,
    every gated input point plus the generated points that fill its gaps
    (:func:`studyutils.recon.gate.keep_measured`)."""
    surface_k: int = 6
    """With a merge: the added points' depth blended with the plane through their ``surface_k``
    nearest gated points; 0 = the generated depth as it is."""
    surface_weight: float = 0.75
    """The plane's weight in that blend, in [0, 1]."""
    candidates: float = 0.0
    """With a merge, how many starts the reverse process runs: ``candidates`` times the points the
    merge adds (m - K for K gated input points), at most m; the replicas of the input points with
    the largest footprint shares (:func:`studyutils.recon.gate.spread`, ``keep``), those in the
    frame's gaps. 0 (the presets) = all m replicas. The distilled sampler's (3) was chosen on
    validation frames (docs/model.md, "The distilled sampler")."""

    def __post_init__(self):
        if not self.guidance >= 0:
            raise ValueError(f"guidance must be >= 0, got {self.guidance!r}")
        _check_count("sample_steps", self.sample_steps, 1)
        if self.start not in START_RULES:
            raise ValueError(f"start must be 'area' or 'count', got {self.start!r}")
        if self.merge not in MERGE_RULES:
            raise ValueError(f"merge must be 'none', 'far' or 'hull', got {self.merge!r}")
        _check_count("surface_k", self.surface_k, 0)
        if not 0.0 <= self.surface_weight <= 1.0:
            raise ValueError(f"surface_weight must lie in [0, 1], got {self.surface_weight!r}")
        if not (self.candidates == 0 or self.candidates >= 1):
            raise ValueError(f"candidates must be 0 (every start) or at least 1, got {self.candidates!r}")
        if self.candidates and self.start != "area":
            raise ValueError("candidates (pruned starts) need the 'area' start")

    def starts(self, measured: int, m: int) -> int:
        """How many of the m replicas the reverse process starts from, for ``measured`` gated input
        points: m, or with ``candidates`` and a merge ``ceil(candidates * (m - measured))``, at most
        m and at least 1 (the merge never needs more generated points than that)."""
        if not self.candidates or self.merge == "none":
            return int(m)
        return int(min(m, max(1, math.ceil(self.candidates * (m - measured)))))

    @classmethod
    def of(cls, model) -> "SamplingConfig":
        """The sampling fields of a ``ModelConfig`` (a preset's or a checkpoint's)."""
        return cls(**{f: getattr(model, f) for f in SAMPLING_FIELDS})

    @classmethod
    def resolve(cls, base, fixed: dict | None = None, **asked) -> "SamplingConfig":
        """The setting a run uses: ``base`` (a ``ModelConfig`` or a SamplingConfig: the preset's),
        with what a checkpoint ``fixed`` on top, with what the caller ``asked`` (a None value: not
        asked) on top of both."""
        out = base if isinstance(base, SamplingConfig) else cls.of(base)
        return out.updated(**(fixed or {})).updated(**asked)

    def updated(self, **changes) -> "SamplingConfig":
        """A copy with ``changes`` (field names of this class; None values are left out)."""
        unknown = set(changes) - set(SAMPLING_FIELDS)
        if unknown:
            raise ValueError(f"unknown sampling setting(s) {sorted(unknown)}; choose from {', '.join(SAMPLING_FIELDS)}")
        return replace(self, **{k: v for k, v in changes.items() if v is not None})

    def key(self) -> dict:
        """What of the setting changes a reconstruction (the blend only applies with a merge)."""
        out = {"steps": int(self.sample_steps), "guidance": float(self.guidance), "start": self.start,
               "keep": self.merge}
        if self.merge != "none":
            out["surface"] = [int(self.surface_k), float(self.surface_weight)]
            if self.candidates:
                out["candidates"] = float(self.candidates)
        return out

    def words(self) -> str:
        """The setting in words, e.g. ``guidance 4, 10 solver steps``."""
        out = f"guidance {self.guidance:g}, {self.sample_steps} solver step{'s' if self.sample_steps != 1 else ''}"
        return out + (f", {self.candidates:g}x the added points as starts" if self.candidates else "")


SAMPLING_FIELDS = tuple(f.name for f in fields(SamplingConfig))
"""The :class:`SamplingConfig` fields, also ``ModelConfig`` fields: settings that need no
retraining, so a run may resume with other values."""
SAMPLER_SETTINGS = {"fast": {"guidance": 1.0, "sample_steps": 3}, "study": {}}
"""The command line's sampler settings (:meth:`SamplingConfig.updated` arguments): ``fast``
(guidance 1, so one network pass per step, and 3 DPM-Solver steps: ``tab4_runtime`` measures it
within 2 % of the study setting's CD on validation frames at about a fifth of its time) and
``study`` (the checkpoint's own guidance and steps)."""


@dataclass(frozen=True)
class ModelConfig:
    """The reconstruction network and its diffusion process (paper Sec. IV; docs/model.md)."""

    variant: str = "ours"
    """``lidiff`` | ``ours_s`` (spatial attention) | ``ours_t`` (temporal) | ``ours`` (both) | ``pudm``."""
    widths: tuple = (32, 32, 64, 128, 256)
    """Channels of the stem and the 4 encoder stages (the decoder mirrors them); LiDiff's widths."""
    voxel_m: float = 0.2
    """Voxel of the finest level (paper: 0.2 m at 40,000 points)."""
    attention_depth: int = 1
    """Stacked attention blocks in each attention module (paper Fig. 6: 1 is the trade-off)."""
    attention_heads: int = 4
    time_dim: int = 64
    """Sinusoidal timestep embedding size."""
    cond_match: str = "per_level"
    """``coarse``: every voxel takes its nearest bottleneck condition feature (LiDiff);
    ``per_level``: the nearest condition voxel of the same stride, with its relative offset."""
    schedule: str = "cosine"
    """``cosine`` (paper) or ``linear`` (the authors' released config: 3.5e-5 .. 0.007)."""
    timesteps: int = 1000
    reg_weight: float = 5.0
    """gamma of the noise regulariser (mean^2 + (std - 1)^2 over every predicted scalar; paper and
    LiDiff: 5). On a seabed the tangential noise cannot be predicted from a surface sample, so the
    regulariser pushes the normal component to std 1.3-2.0 at every t and the denoiser injects
    noise at small t (docs/decisions.md, "No noise regulariser on the CPU presets"); the CPU
    presets use 0 (plain eps-prediction MSE)."""
    point_knn: int = 8
    """k: every noisy point sees the offsets to its k nearest input points (the point branch,
    SPVConv-style, fused with the voxel features before the head); 0 = LiDiff's head only."""
    cond_dropout: float = 0.2
    """Probability of dropping the condition in training (also at batch size 1)."""
    # the sampling settings (SamplingConfig's fields and defaults; a preset's are chosen on
    # validation frames: guidance and steps by studyutils.recon.validation, the start, merge and
    # blend in tab1_reconstruction)
    guidance: float = SamplingConfig.guidance
    sample_steps: int = SamplingConfig.sample_steps
    start: str = SamplingConfig.start
    merge: str = SamplingConfig.merge
    surface_k: int = SamplingConfig.surface_k
    surface_weight: float = SamplingConfig.surface_weight
    candidates: float = SamplingConfig.candidates
    gate_m: float = 1.0
    """Input outlier gate: drop points whose depth is farther than this from the median of their
    16 horizontal neighbours (docs/model.md, "Outlier gate")."""
    past_frames: int = 0
    """K: the largest number of past frames whose returns, moved into frame i's coordinates by
    the odometry and cropped to its footprint, join the condition X_i in training
    (:mod:`studyutils.recon.context`); each training step draws k uniformly in 0..K, so one
    model serves a frame with any number of past frames up to K, none included. 0: the
    condition is the current frame alone (the paper and every model of Table I and II)."""

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; choose one of {', '.join(VARIANTS)}")
        if len(self.widths) != 5:
            raise ValueError(f"widths needs 5 entries (stem + 4 stages), got {self.widths}")
        if self.cond_match not in ("coarse", "per_level"):
            raise ValueError(f"cond_match must be 'coarse' or 'per_level', got {self.cond_match!r}")
        if self.schedule not in ("cosine", "linear"):
            raise ValueError(f"schedule must be 'cosine' or 'linear', got {self.schedule!r}")
        if not 0 <= self.cond_dropout < 1:
            raise ValueError("cond_dropout must lie in [0, 1)")
        SamplingConfig.of(self)   # the sampling fields' checks
        _check_count("past_frames", self.past_frames, 0)

    @property
    def spatial(self) -> bool:
        return self.variant in ("ours_s", "ours")

    @property
    def temporal(self) -> bool:
        return self.variant in ("ours_t", "ours")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation (docs/model.md, "Training recipe"): Adam 1e-3, batch 1, lr halved every 5
    epochs, floor 1e-4."""

    lr: float = 1e-3
    lr_floor: float = 1e-4
    lr_halve_every_epochs: int = 5
    batch_size: int = 1
    max_minutes: float = 30.0
    max_steps: int = 100_000
    checkpoint_every_steps: int = 250
    log_every_steps: int = 25
    validate_every_steps: int = 0
    """Train as long as the validation score still improves (:mod:`studyutils.recon.loop`): every
    that many steps the network's mean CD on ``validate_frames`` validation frames (evenly spaced
    over the split; the preset's sampling settings) is measured, the best weights are kept and
    exported, and the run stops after ``patience`` validations in a row that do not lower the
    best by ``min_improvement`` (relative). 0: no validation, the budget alone stops the run."""
    validate_frames: int = 8
    validate_density: int = 0
    """Returns per frame of the validation input (each frame thinned alike, the context frames
    too, :func:`studyutils.recon.methods.input_frames`); 0: the dataset's frames. A model with
    ``past_frames`` K is validated with its K past frames."""
    patience: int = 3
    min_improvement: float = 0.001
    min_points_per_frame: int = 1000
    """Input density varied per step: each training frame keeps n input points, n drawn
    log-uniformly from [min_points_per_frame, N] (every point of a smaller frame), so that one
    checkpoint serves sparse and dense frames alike (docs/model.md, "Any density in")."""


@dataclass(frozen=True)
class StudyConfig:
    """Everything a notebook needs to know about its budget, in one frozen object."""

    preset: str = "full"
    seed: int = 0
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


def _quick() -> StudyConfig:
    return StudyConfig(
        preset="quick",
        data=DataConfig(points_per_frame=600, gt_ratio=5, ur_frames=150, rm_frames=100, beam_resolution_deg=2.0,
                        map_voxel_m=0.5),
        model=ModelConfig(widths=(8, 8, 16, 16, 32), voxel_m=1.0, sample_steps=4, time_dim=16, reg_weight=0.0,
                          guidance=4.0),
        train=TrainConfig(max_minutes=0.5, max_steps=40, checkpoint_every_steps=20, log_every_steps=5,
                          min_points_per_frame=150),
    )


def _full() -> StudyConfig:
    # the paper's real-world density: 4,000 points in, 20,000 out (r = 5). 20,000 GT points are
    # ~0.55 m apart over a URTerrain-like footprint: the paper's 0.2 m voxel at 40,000 points
    # scales to ~0.3-0.5 m; 0.5 m keeps a training step near 1 s on one core.
    # guidance and solver steps: chosen for Ours (paper) on 14 URTerrain-like validation frames
    # (`python -m studyutils validate`, data/checkpoints/ur_ours_paper_full.sampling.json; a test
    # checks): w = 4 (w = 3-5 within 0.0003 m; 6: +0.0008 m), 10 steps; the RMTerrain-like frames
    # choose the same. One setting serves every model: for the study's Ours (4 past frames) it
    # scores within the 0.5 % tolerance of that model's own choice on both sets
    # (ur_ours_full.sampling.json: w = 4, 5 steps; rm_ours_full.sampling.json: w = 6, 10 steps)
    return StudyConfig(preset="full", data=DataConfig(points_per_frame=4000, gt_ratio=5, map_voxel_m=0.5),
                       model=ModelConfig(widths=(16, 16, 32, 64, 128), voxel_m=0.5, reg_weight=0.0,
                                         guidance=4.0, sample_steps=10),
                       train=TrainConfig(max_minutes=120.0, validate_every_steps=1000))


def _paper() -> StudyConfig:
    # the paper's 4,000-8,000 points in and 40,000 GT points, at the full preset's r = 5; the
    # paper's noise regulariser (gamma = 5) is kept here as the reference
    return StudyConfig(preset="paper", data=DataConfig(points_per_frame=8000, gt_ratio=5),
                       model=ModelConfig(sample_steps=50),
                       train=TrainConfig(max_minutes=24 * 60, validate_every_steps=2000))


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


def override(cfg: StudyConfig, assignments: list[str]) -> StudyConfig:
    """``cfg`` with fields set from ``"section.field=value"`` strings (the value is parsed as JSON,
    else kept as a string), e.g. ``["model.attention_depth=2", "model.voxel_m=0.75"]``.

    Raises
    ------
    ValueError
        For a malformed assignment, an unknown section or field, or a value the field refuses.
    """
    for text in assignments:
        key, sep, raw = text.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot:
            raise ValueError(f"override {text!r} is not of the form section.field=value")
        sub = getattr(cfg, section, None)
        if section not in ("data", "model", "train") or name not in {f.name for f in fields(sub)}:
            raise ValueError(f"override {text!r}: no field {key!r} (sections: data, model, train)")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        current = getattr(sub, name)
        if isinstance(current, tuple):
            value = tuple(value)
        elif isinstance(current, float) and isinstance(value, int):
            value = float(value)
        if type(value) is not type(current):
            raise ValueError(f"override {text!r}: {key} takes a {type(current).__name__}, got {value!r}")
        cfg = replace(cfg, **{section: replace(sub, **{name: value})})
    return cfg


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
        if sub is not None and isinstance(value, dict):
            value = from_dict(sub, value)
        elif isinstance(value, list):  # JSON turns tuples into lists
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


def config_hash(cfg: Any, length: int = 12) -> str:
    """A stable hex digest of a config: the same values give the same hash on every machine."""
    text = json.dumps(to_dict(cfg), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:length]


_DATACLASSES = {c.__name__: c for c in (DataConfig, ModelConfig, TrainConfig, StudyConfig)}
