"""Training and checkpoints of the diffusion model.

``python -m studyutils train --dataset ur --variant ours --preset full`` runs :func:`train`: Adam,
batch 1, the lr halved every 5 epochs down to a floor (docs/model.md, "Training recipe"), a
progress bar, a CSV loss log, and a resumable checkpoint (model, optimiser, step, random states)
every few hundred steps -- the loop of :mod:`studyutils.recon.loop`, shared with the upsampling
baselines. At the end the model is exported (fp16 weights, no optimiser) with its config, variant,
dataset key, code version and log, which is what ships in ``data/checkpoints/``;
:func:`load_checkpoint` reads it back. Whole surveys are reconstructed frame by frame by
:mod:`studyutils.recon.survey`.

Under ``torchrun`` (``WORLD_SIZE`` > 1) the same command trains with DistributedDataParallel
(nccl on GPUs, gloo on CPUs): each rank takes every WORLD_SIZE-th frame and rank 0 writes the
files. The network runs on ``cuda:<LOCAL_RANK>`` when torch sees a GPU (:func:`default_device`);
the diffusion arithmetic and the inputs stay on the CPU and move to the network per call.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from studyutils.recon import diffusion, gate, loop, model, pipeline, sparse
from studyutils.recon.loop import config_diff, write_checkpoint
from studyutils.sim import dataset as dsm
from studyutils.study import paths
from studyutils.study.config import SAMPLING_FIELDS, StudyConfig, from_dict, to_dict
from studyutils.study.seeding import stream, torch_generator

CHECKPOINT_FORMAT = 1


def code_version() -> str:
    """Hash of the source of the modules a checkpoint's weights depend on."""
    digest = hashlib.sha256()
    for module in (model, sparse, diffusion, pipeline, gate):
        digest.update(Path(module.__file__).read_bytes())
    return digest.hexdigest()[:12]


def run_name(cfg: StudyConfig, family: str, tag: str = "") -> str:
    """``<family>_<variant>_<preset>``, plus ``_<tag>`` for a run with overridden settings."""
    return f"{family}_{cfg.model.variant}_{cfg.preset}" + (f"_{tag}" if tag else "")


def _world() -> tuple[int, int]:
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def default_device() -> torch.device:
    """``cuda:<LOCAL_RANK>`` when torch sees a GPU, else the CPU."""
    if torch.cuda.is_available():
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    return torch.device("cpu")


def lr_at(epoch: int, cfg: StudyConfig) -> float:
    """lr halved every ``lr_halve_every_epochs`` epochs, never below ``lr_floor``."""
    t = cfg.train
    return max(t.lr * 0.5 ** (epoch // t.lr_halve_every_epochs), t.lr_floor)


# ----------------------------------------------------------------------------- checkpoints
def _payload(cfg: StudyConfig, meta: dict) -> dict:
    return {"format": CHECKPOINT_FORMAT, "config": to_dict(cfg), "variant": cfg.model.variant,
            "meta": meta, "code_version": code_version()}


def save_checkpoint(path: Path, recon: pipeline.Reconstructor, cfg: StudyConfig, meta: dict,
                    optimizer: torch.optim.Optimizer | None = None, half: bool = False) -> None:
    """Write ``recon``'s network with ``cfg``, ``meta`` and the code version (:func:`loop.write_checkpoint`)."""
    write_checkpoint(path, recon.net, _payload(cfg, meta), optimizer, half)


def load_checkpoint(path, expect: StudyConfig | None = None, fields: tuple = ("model", "data.points_per_frame",
                                                                                "data.gt_ratio"), device=None):
    """Load a checkpoint: returns (Reconstructor, StudyConfig, payload).

    With ``expect``, the checkpoint's config must agree on ``fields`` (dotted names; a whole
    section or one field); a mismatch raises ValueError listing every differing value. The
    sampling settings (:data:`SAMPLING_FIELDS`) are taken from the current code's preset
    of the checkpoint's name, since they need no retraining.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}; train one with `python -m studyutils train` "
                                f"or use a shipped one from {paths.CHECKPOINTS_DIR}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # truncated or foreign file
        raise ValueError(f"{path} is not a readable checkpoint: {err}") from err
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a checkpoint of format {CHECKPOINT_FORMAT}")
    if "method" in payload:
        raise ValueError(f"{path} is a {payload['method']} checkpoint (an upsampling baseline, loaded by "
                         f"studyutils.recon.upsamplers.load); this needs a diffusion model's checkpoint")
    if not {"config", "model"} <= payload.keys():
        raise ValueError(f"{path} lacks its config or weights: not a diffusion model's checkpoint")
    cfg = from_dict(StudyConfig, payload["config"])
    if cfg.preset in ("quick", "full", "paper"):
        # sampling settings need no retraining: they come from the code's preset, not the file
        from studyutils.study.config import get_preset

        now = get_preset(cfg.preset).model
        cfg = replace(cfg, model=replace(cfg.model, **{k: getattr(now, k) for k in SAMPLING_FIELDS}))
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


# -------------------------------------------------------------------------------- training
def _frames(ds: dsm.MBESDataset, idx: np.ndarray, cfg: StudyConfig):
    """Gated input points of frames ``idx`` and of their predecessors (in each frame's coordinates)."""
    keep = {}
    for i in idx:
        for j, pts in ((i, ds.points[i]), (-i - 1, ds.previous_in_frame(int(i)))):
            p = pts.astype(np.float64)
            keep[j] = p[gate.outlier_gate(p, cfg.model.gate_m)]
    return keep


def _context(ds: dsm.MBESDataset, idx: np.ndarray, cfg: StudyConfig) -> dict:
    """Per training frame, its ``cfg.model.past_frames`` past frames in its coordinates, cropped
    to its footprint (:func:`studyutils.recon.methods.context_frames`), ungated."""
    if cfg.model.past_frames == 0:
        return {}
    from studyutils.recon.methods import context_frames

    return {int(i): context_frames(ds, int(i), cfg, cfg.model.past_frames) for i in idx}


def context_input(cur: np.ndarray, past: list, n: int, frame_size: int, cfg: StudyConfig,
                  rng: np.random.Generator) -> np.ndarray:
    """The condition of one training step with temporal context: the gated current frame ``cur``
    thinned to n points, joined by k ~ U{0..K} of its ``past`` frames, each thinned by the same
    share n / ``frame_size`` (as a test frame and its past frames are thinned alike), the union
    gated as a test input is (:meth:`~studyutils.recon.pipeline.Reconstructor.prepare`)."""
    from studyutils.recon import context

    k = int(rng.integers(0, len(past) + 1))
    share = min(1.0, n / max(frame_size, 1))
    parts = [p[rng.random(len(p)) < share] for p in past[:k]]
    if not parts:
        return cur
    both = context.union(cur, parts)
    return both[gate.outlier_gate(both, cfg.model.gate_m)]


def input_density(cfg: StudyConfig, rng: np.random.Generator) -> int:
    """The input size n of one training step: log-uniform in [min_points_per_frame, N]."""
    lo, hi = min(cfg.train.min_points_per_frame, cfg.data.points_per_frame), cfg.data.points_per_frame
    return int(round(np.exp(rng.uniform(np.log(lo), np.log(hi)))))


def validator(method: str, model, ds: dsm.MBESDataset, cfg: StudyConfig):
    """The training loop's validation score of ``model``: mean CD on ``cfg.train.validate_frames``
    validation frames (:func:`studyutils.recon.methods.validation_score`); None when the preset
    does not validate."""
    if cfg.train.validate_every_steps <= 0:
        return None
    from studyutils.recon import methods

    frames = methods.validation_frames(ds, cfg.train.validate_frames)
    return lambda: methods.validation_score(method, model, ds, frames, cfg)


def init_meta(path: Path) -> dict:
    """What a fine-tuned checkpoint records of the checkpoint its weights started from."""
    path = Path(path)
    side = json.loads(path.with_suffix(".json").read_text()) if path.with_suffix(".json").is_file() else {}
    meta = side.get("meta", {})
    return {"file": path.name, "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "family": meta.get("family"), "steps": meta.get("step"), "train_s": meta.get("train_s"),
            "dataset_key": meta.get("dataset_key")}


def train(cfg: StudyConfig, family: str, out_dir: Path | None = None, resume: bool = True,
          progress: bool = True, export_dir: Path | None = None, tag: str = "",
          init: Path | None = None, name: str | None = None) -> Path:
    """Train ``cfg.model.variant`` on ``family``'s training split; returns the exported checkpoint.

    One step: a training frame and its predecessor, each thinned to the same random
    input size n (:func:`input_density`), and the diffusion loss of the frame's ground truth.
    With ``cfg.model.past_frames`` K > 0 the condition is the frame joined with k ~ U{0..K} of
    its past frames (:func:`context_input`; temporal context, :mod:`studyutils.recon.context`).
    Stops after ``cfg.train.max_minutes`` of wall time or ``cfg.train.max_steps`` steps, whichever
    comes first, or when the validation CD stops improving (``cfg.train.validate_every_steps``:
    the best weights are exported); a rerun with ``resume`` continues from ``out_dir/last.pt``
    (:func:`loop.run`).

    With ``init`` (a diffusion checkpoint of the same model and densities, e.g. one trained on the
    other dataset) the weights start from that checkpoint instead of a random draw: fine-tuning.
    The checkpoint is recorded in the export's ``meta["init"]`` (file, sha256, its steps); with
    validation the starting weights are scored first and compete for the export.

    ``name``: the run's and the exported checkpoint's stem (default :func:`run_name`); the random
    streams stay those of :func:`run_name`, so a renamed run trains the same weights.
    """
    rank, world = _world()
    device = default_device()
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
    seeds = run_name(cfg, family, tag)
    name = name or seeds
    target = Path(export_dir or paths.CHECKPOINTS_DIR) / f"{name}.pt"
    if target.is_file() and checkpoint_past_frames(target) != cfg.model.past_frames:
        raise ValueError(f"{target} holds a model trained with {checkpoint_past_frames(target)} past frames, this run "
                         f"has {cfg.model.past_frames}: give the run a --name (e.g. {family}_ours_paper_{cfg.preset}) "
                         "so that it does not replace it")
    # a fine-tuning may add past frames to a model trained without them (the weights fit either way)
    init_fields = tuple(f"model.{k}" for k in to_dict(cfg.model) if k != "past_frames") + ("data.points_per_frame",
                                                                                           "data.gt_ratio")
    start, started = ((load_checkpoint(init, expect=cfg, fields=init_fields, device=device)[0], init_meta(init))
                      if init else (None, None))
    ds = dsm.build_dataset(cfg, family, progress=progress and rank == 0)
    train_idx = ds.indices("train")[rank::world]
    inputs = _frames(ds, train_idx, cfg)
    pasts = _context(ds, train_idx, cfg)
    torch.manual_seed(int(stream(cfg.seed, f"train/{seeds}/init").integers(2**31)))  # the initial weights
    recon = pipeline.Reconstructor(cfg.model, cfg.data.points_per_frame, cfg.data.gt_ratio)
    recon.net.to(device)
    if init is not None:
        recon.net.load_state_dict(start.net.state_dict())
    optimizer = torch.optim.Adam(recon.net.parameters(), lr=cfg.train.lr, betas=(0.9, 0.999))
    net = recon.net
    if world > 1:
        recon.net = torch.nn.parallel.DistributedDataParallel(
            net, device_ids=[device.index] if device.type == "cuda" else None, find_unused_parameters=True)
    rng, gen = stream(cfg.seed, f"train/{seeds}/{rank}"), torch_generator(cfg.seed, f"train/{seeds}/{rank}/torch")

    def loss(i: int) -> torch.Tensor:
        n = input_density(cfg, rng)
        draw = lambda p: p if len(p) <= n else p[rng.choice(len(p), n, replace=False)]  # noqa: E731
        cond = draw(inputs[i])
        if pasts:
            cond = context_input(cond, pasts[i], n, len(ds.points[i]), cfg, rng)
        recon.net.train()
        return recon.loss([cond], [draw(inputs[-i - 1])], [ds.gt[i]], gen)

    recipe = loop.Recipe(
        name, cfg, net, optimizer, train_idx, rng, loss=loss, lr=lambda epoch: lr_at(epoch, cfg),
        meta={"family": family, "dataset_key": ds.meta["key"], "train_frames": int(len(ds.indices("train"))),
              "world_size": world, "threads": torch.get_num_threads(), **({"init": started} if started else {})},
        payload=lambda meta: _payload(cfg, meta),
        sidecar=lambda meta: {"config": to_dict(cfg), "meta": meta, "code_version": code_version(),
                              "parameters": model.count_parameters(net)},
        gen=gen, backward=sparse.single_thread, device=device, rank=rank, world=world,
        validate=validator(cfg.model.variant, recon, ds, cfg), initialised=started is not None,
        resume_diff=lambda payload: ([] if payload["meta"].get("init") == started else
                                     [f"init: {payload['meta'].get('init')} -> {started}"]))
    return loop.run(recipe, Path(out_dir or paths.BUILD_DIR / "train" / name),
                    Path(export_dir or paths.CHECKPOINTS_DIR), resume=resume, progress=progress)


def shipped_checkpoint(family: str, variant: str, preset: str = "full", tag: str = "") -> Path:
    """The path of a shipped checkpoint (which may not exist yet: :func:`load_checkpoint` says so)."""
    return paths.CHECKPOINTS_DIR / (f"{family}_{variant}_{preset}" + (f"_{tag}" if tag else "") + ".pt")


def checkpoint_past_frames(path: Path) -> int:
    """``model.past_frames`` of a diffusion checkpoint (0 for one trained before the field
    existed), read from its JSON sidecar, or from the checkpoint itself where there is none;
    a missing checkpoint raises :func:`load_checkpoint`'s error."""
    path = Path(path)
    side = path.with_suffix(".json")
    if side.is_file():
        return int(json.loads(side.read_text())["config"]["model"].get("past_frames", 0))
    return int(load_checkpoint(path)[1].model.past_frames)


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
