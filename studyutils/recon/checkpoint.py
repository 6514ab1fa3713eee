"""Checkpoints of the diffusion model: the file format, the code version, the shipped files.

:func:`save_checkpoint` writes a network with its study config, meta (training log, dataset key,
validation curve) and :func:`code_version`; :func:`load_checkpoint` reads it back as a
:class:`~studyutils.recon.pipeline.Reconstructor`, checking it against the config a caller
expects. :func:`shipped_checkpoint` names a file of ``data/checkpoints/``, and
:func:`checkpoint_meta` reads what its JSON sidecar says about how it was trained (the steps,
the validation curve, and for a fine-tuning the checkpoint it started from). Training itself is
:mod:`studyutils.recon.train`'s.

:func:`source_version` hashes the source of the modules of :mod:`studyutils.recon` that given
modules import, directly or through one another: the diffusion model's version is that of
:mod:`~studyutils.recon.pipeline` and what it imports, so a new module of the model enters the
version (and the reconstruction caches' keys, :func:`studyutils.recon.methods.cache_key`)
without a list to keep.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from dataclasses import asdict, replace
from pathlib import Path
from types import ModuleType

import torch

from studyutils.recon import pipeline
from studyutils.recon.loop import config_diff, write_checkpoint
from studyutils.study import paths, sources
from studyutils.study.config import SamplingConfig, StudyConfig, from_dict, get_preset, to_dict

CHECKPOINT_FORMAT = 1
PACKAGE = "studyutils.recon"
"""The package whose modules :func:`source_version` follows (the study's helpers below it are left out)."""


def source_version(*modules: ModuleType, package: str = PACKAGE) -> str:
    """:func:`studyutils.study.sources.source_version` following the modules of ``package``
    (default :data:`PACKAGE`, the diffusion model's)."""
    return sources.source_version(*modules, package=package)


def code_version() -> str:
    """The diffusion model's code version: :mod:`~studyutils.recon.pipeline` and what it imports
    (the network, the sparse layers, the diffusion arithmetic, the outlier gate)."""
    return source_version(pipeline)


def default_device() -> torch.device:
    """``cuda:<LOCAL_RANK>`` when torch sees a GPU, else the CPU."""
    if torch.cuda.is_available():
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    return torch.device("cpu")


def payload(cfg: StudyConfig, meta: dict) -> dict:
    """A diffusion checkpoint's payload apart from the weights: format, config, variant, meta, code version."""
    return {"format": CHECKPOINT_FORMAT, "config": to_dict(cfg), "variant": cfg.model.variant,
            "meta": meta, "code_version": code_version()}


def save_checkpoint(path: Path, recon: pipeline.Reconstructor, cfg: StudyConfig, meta: dict,
                    optimizer: torch.optim.Optimizer | None = None, half: bool = False) -> None:
    """Write ``recon``'s network with ``cfg``, ``meta`` and the code version (:func:`loop.write_checkpoint`)."""
    write_checkpoint(path, recon.net, payload(cfg, meta), optimizer, half)


def read_payload(path: Path, train_command: str):
    """The object a checkpoint file holds (on the CPU): FileNotFoundError naming ``train_command``
    (how to train one) for a missing file, ValueError for one torch cannot read."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"no checkpoint at {path}; train one with {train_command} "
                                f"or use a shipped one from {paths.CHECKPOINTS_DIR}")
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # truncated or foreign file
        raise ValueError(f"{path} is not a readable checkpoint: {err}") from err


def load_checkpoint(path, expect: StudyConfig | None = None, fields: tuple = ("model", "data.points_per_frame",
                                                                                "data.gt_ratio"), device=None):
    """Load a checkpoint: returns (Reconstructor, StudyConfig, payload).

    With ``expect``, the checkpoint's config must agree on ``fields`` (dotted names; a whole
    section or one field); a mismatch raises ValueError listing every differing value. The
    sampling setting (``recon.sampling``, a :class:`~studyutils.study.config.SamplingConfig`) is
    :meth:`SamplingConfig.resolve` of the current code's preset of the checkpoint's name (its
    values were chosen on validation frames after training, and need no retraining) under what
    the checkpoint's ``sampler`` fixes (a distilled sampler, :mod:`studyutils.recon.distill`: its
    weights are trained for one step at w = 1, and no preset overrides that).
    """
    path = Path(path)
    payload = read_payload(path, "`python -m studyutils train`")
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a checkpoint of format {CHECKPOINT_FORMAT}")
    if "method" in payload:
        raise ValueError(f"{path} is a {payload['method']} checkpoint (an upsampling baseline, loaded by "
                         f"studyutils.recon.upsamplers.load); this needs a diffusion model's checkpoint")
    if not {"config", "model"} <= payload.keys():
        raise ValueError(f"{path} lacks its config or weights: not a diffusion model's checkpoint")
    cfg = from_dict(StudyConfig, payload["config"])
    if cfg.preset in ("quick", "full", "paper"):
        # sampling settings need no retraining: they come from the code's preset, not the file,
        # except those the weights were trained for (a distilled sampler's ``sampler``)
        sampling = SamplingConfig.resolve(get_preset(cfg.preset).model, payload.get("sampler", {}))
        cfg = replace(cfg, model=replace(cfg.model, **asdict(sampling)))
    if expect is not None:
        got, want = to_dict(cfg), to_dict(expect)
        diffs = []
        for f in fields:
            section, _, name = f.partition(".")
            a, b = got[section], want[section]
            if name:
                a, b = {name: a[name]}, {name: b[name]}
            diffs += config_diff(a, b, f"{section}.")
        if diffs:
            raise ValueError(f"checkpoint {path} does not match the requested config:\n  " + "\n  ".join(diffs))
    recon = pipeline.Reconstructor(cfg.model, cfg.data.points_per_frame, cfg.data.gt_ratio)
    state = {k: v.float() if v.is_floating_point() else v for k, v in payload["model"].items()}
    try:
        recon.net.load_state_dict(state)
    except RuntimeError as err:  # weights of another architecture than the config describes
        first = str(err).splitlines()[0]
        raise ValueError(f"{path}: the weights do not fit the model its config describes ({first}); it was "
                         f"written by another version of the code (checkpoint code {payload.get('code_version')}, "
                         f"this code {code_version()})") from None
    recon.net.to(device or default_device())
    recon.net.eval()
    return recon, cfg, payload


def init_meta(path: Path) -> dict:
    """What a fine-tuned checkpoint records of the checkpoint its weights started from."""
    path = Path(path)
    side = json.loads(path.with_suffix(".json").read_text()) if path.with_suffix(".json").is_file() else {}
    meta = side.get("meta", {})
    return {"file": path.name, "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "family": meta.get("family"), "steps": meta.get("step"), "train_s": meta.get("train_s"),
            "dataset_key": meta.get("dataset_key")}


def shipped_checkpoint(family: str, variant: str, preset: str = "full", tag: str = "") -> Path:
    """The path of a shipped checkpoint (which may not exist yet: :func:`load_checkpoint` says so)."""
    return paths.CHECKPOINTS_DIR / (f"{family}_{variant}_{preset}" + (f"_{tag}" if tag else "") + ".pt")


def _described(path: Path) -> dict:
    """What a diffusion checkpoint says of itself (``config``, ``sampler``, ...): its JSON sidecar,
    or the checkpoint's payload where there is none (checked by :func:`load_checkpoint`, whose
    errors a missing or foreign file raises)."""
    path = Path(path)
    side = path.with_suffix(".json")
    if side.is_file():
        return json.loads(side.read_text())
    return load_checkpoint(path)[2]


def checkpoint_past_frames(path: Path) -> int:
    """``model.past_frames`` of a diffusion checkpoint (0 for one trained before the field
    existed), from :func:`_described`."""
    return int(_described(path)["config"]["model"].get("past_frames", 0))


def checkpoint_sampler(path: Path) -> dict:
    """The sampling settings a diffusion checkpoint fixes (``{"guidance": 1.0, "sample_steps": 1}``
    for a distilled sampler; ``{}`` for every other), from :func:`_described`."""
    return dict(_described(path).get("sampler", {}))


@functools.lru_cache(maxsize=4)
def _shipped_by_sha256(folder: Path) -> dict[str, str]:
    """sha256 -> file name of every checkpoint in ``folder`` (hashed once per process)."""
    return {hashlib.sha256(p.read_bytes()).hexdigest(): p.name for p in sorted(Path(folder).glob("*.pt"))}


def checkpoint_meta(path: Path) -> dict:
    """What a shipped checkpoint's JSON sidecar says: ``{"file", "steps", "train_min", "run_steps",
    "run_min", "validation", "config", ...}``: ``steps`` / ``train_min`` of the exported weights,
    ``run_*`` of the whole run (more when validation kept earlier weights), ``validation`` the
    run's validation curve (``[]`` when it had none), ``init`` the checkpoint a fine-tuning started
    from (:func:`init_meta`, its ``file`` the name it has now, found by its sha256, and
    ``file_when_trained`` the name it had then if that differs; None for a run from random weights)."""
    side = Path(path).with_suffix(".json")
    if not side.is_file():
        raise FileNotFoundError(f"no {side.name} beside {Path(path).name}; train the checkpoint with "
                                f"`python -m studyutils train` (scripts/train_checkpoints.sh lists every run)")
    info = json.loads(side.read_text())
    meta = info["meta"]
    init = dict(meta["init"]) if meta.get("init") else None
    if init and init.get("sha256"):  # the start's name today (shipped checkpoints are renamed, never changed)
        now = _shipped_by_sha256(Path(path).parent).get(init["sha256"])
        if now and now != init["file"]:
            init["file_when_trained"], init["file"] = init["file"], now
    return {"file": Path(path).name, "steps": int(meta["step"]), "train_min": round(meta["train_s"] / 60, 1),
            "run_steps": int(meta.get("run_steps", meta["step"])),
            "run_min": round(meta.get("run_train_s", meta["train_s"]) / 60, 1),
            "validation": meta.get("validation", []), "init": init,
            "dataset_key": meta.get("dataset_key"), "config": info["config"], "parameters": info.get("parameters")}


def with_variant(cfg: StudyConfig, variant: str) -> StudyConfig:
    """The same study config with another model variant."""
    return replace(cfg, model=replace(cfg.model, variant=variant))
