"""Training and checkpoints of the diffusion model.

``python -m studyutils train --dataset ur --variant ours --preset full`` runs :func:`train`: Adam,
batch 1, the lr halved every 5 epochs down to a floor (docs/model.md, "Training recipe"), a
progress bar, a CSV loss log, and a resumable checkpoint (model, optimiser, step, random states)
every few hundred steps -- the loop of :mod:`studyutils.recon.loop`, shared with the upsampling
baselines. At the end the model is exported (fp16 weights, no optimiser) with its config, variant,
dataset key, code version and log, which is what ships in ``data/checkpoints/``;
:func:`studyutils.recon.checkpoint.load_checkpoint` reads it back. :func:`train_upsampler` trains
the upsampling baselines on the same loop. Whole surveys are reconstructed frame by frame by
:mod:`studyutils.recon.survey`.

Under ``torchrun`` (``WORLD_SIZE`` > 1) the same command trains with DistributedDataParallel
(nccl on GPUs, gloo on CPUs): each rank takes every WORLD_SIZE-th frame and rank 0 writes the
files. The network runs on ``cuda:<LOCAL_RANK>`` when torch sees a GPU (:func:`default_device`);
the diffusion arithmetic and the inputs stay on the CPU and move to the network per call.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from studyutils.recon import context, gate, loop, model, pipeline, threads, upsamplers
from studyutils.recon.checkpoint import (checkpoint_past_frames, code_version, default_device, init_meta,
                                         load_checkpoint, payload)
from studyutils.recon.methods import context_frames
from studyutils.recon.validation import validator
from studyutils.sim import dataset as dsm
from studyutils.study import paths
from studyutils.study.config import StudyConfig, to_dict
from studyutils.study.seeding import stream, torch_generator


def run_name(cfg: StudyConfig, family: str, tag: str = "") -> str:
    """``<family>_<variant>_<preset>``, plus ``_<tag>`` for a run with overridden settings."""
    return f"{family}_{cfg.model.variant}_{cfg.preset}" + (f"_{tag}" if tag else "")


def _world() -> tuple[int, int]:
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def lr_at(epoch: int, cfg: StudyConfig) -> float:
    """lr halved every ``lr_halve_every_epochs`` epochs, never below ``lr_floor``."""
    t = cfg.train
    return max(t.lr * 0.5 ** (epoch // t.lr_halve_every_epochs), t.lr_floor)


# -------------------------------------------------------------------------------- training
def gated_frames(ds: dsm.MBESDataset, idx: np.ndarray, cfg: StudyConfig):
    """Gated input points of frames ``idx`` and of their predecessors (in each frame's coordinates)."""
    keep = {}
    for i in idx:
        for j, pts in ((i, ds.points[i]), (-i - 1, ds.previous_in_frame(int(i)))):
            p = pts.astype(np.float64)
            keep[j] = p[gate.outlier_gate(p, cfg.model.gate_m)]
    return keep


def past_context(ds: dsm.MBESDataset, idx: np.ndarray, cfg: StudyConfig) -> dict:
    """Per training frame, its ``cfg.model.past_frames`` past frames in its coordinates, cropped
    to its footprint (:func:`studyutils.recon.methods.context_frames`), ungated."""
    if cfg.model.past_frames == 0:
        return {}
    return {int(i): context_frames(ds, int(i), cfg, cfg.model.past_frames) for i in idx}


def context_input(cur: np.ndarray, past: list, n: int, frame_size: int, cfg: StudyConfig,
                  rng: np.random.Generator) -> np.ndarray:
    """The condition of one training step with temporal context: the gated current frame ``cur``
    thinned to n points, joined by k ~ U{0..K} of its ``past`` frames, each thinned by the same
    share n / ``frame_size`` (as a test frame and its past frames are thinned alike), the union
    gated as a test input is (:meth:`~studyutils.recon.pipeline.Reconstructor.prepare`)."""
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
    inputs = gated_frames(ds, train_idx, cfg)
    pasts = past_context(ds, train_idx, cfg)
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
        payload=lambda meta: payload(cfg, meta),
        sidecar=lambda meta: {"config": to_dict(cfg), "meta": meta, "code_version": code_version(),
                              "parameters": model.count_parameters(net)},
        gen=gen, backward=threads.single_thread, device=device, rank=rank, world=world,
        validate=validator(cfg.model.variant, recon, ds, cfg), initialised=started is not None,
        resume_diff=lambda payload: ([] if payload["meta"].get("init") == started else
                                     [f"init: {payload['meta'].get('init')} -> {started}"]))
    return loop.run(recipe, Path(out_dir or paths.BUILD_DIR / "train" / name),
                    Path(export_dir or paths.CHECKPOINTS_DIR), resume=resume, progress=progress)


def train_upsampler(cfg: StudyConfig, family: str, method: str, out_dir: Path | None = None, resume: bool = True,
                    progress: bool = True, export_dir: Path | None = None) -> Path:
    """Train the upsampling baseline ``method`` (``gradpu`` | ``pointr``,
    :mod:`studyutils.recon.upsamplers`) on ``family``'s training split; returns the checkpoint.

    One step: ``N`` points drawn from a gated training frame (with replacement when it holds
    fewer) and the method's loss against the frame's ground truth; the loop, budget, lr schedule
    (the method's own lr on :func:`lr_at`'s schedule) and resume are the diffusion model's.
    """
    net_cfg = upsamplers.module(method).config_for(cfg.preset)
    name = f"{family}_{method}_{cfg.preset}"
    ds = dsm.build_dataset(cfg, family, progress=progress)
    train_idx = ds.indices("train")
    frames = {int(i): ds.points[i].astype(np.float64) for i in train_idx}
    inputs = {i: p[gate.outlier_gate(p, cfg.model.gate_m)] for i, p in frames.items()}
    trees: dict[int, cKDTree] = {}
    torch.manual_seed(int(stream(cfg.seed, f"train/{name}/init").integers(2**31)))  # the initial weights too
    net = upsamplers.build(method, net_cfg, cfg)
    optimizer = upsamplers.optimizer(method, net, net_cfg, cfg)
    base_lr = optimizer.param_groups[0]["lr"]
    rng = stream(cfg.seed, f"train/{name}")
    n = cfg.data.points_per_frame

    def loss(i: int) -> torch.Tensor:
        pts = inputs[i][rng.choice(len(inputs[i]), n, replace=len(inputs[i]) < n)]
        if i not in trees:
            trees[i] = cKDTree(ds.gt[i])
        net.train()
        return upsamplers.loss(method, net, pts, ds.gt[i].astype(np.float64), trees[i], cfg, rng)

    def resume_diff(payload: dict) -> list[str]:
        return loop.config_diff(payload["net_config"], json.loads(json.dumps(dataclasses.asdict(net_cfg))),
                                "net_config.")

    recipe = loop.Recipe(
        name, cfg, net, optimizer, train_idx, rng, loss=loss,
        lr=lambda epoch: base_lr * lr_at(epoch, cfg) / cfg.train.lr,  # the method's own lr on the study's schedule
        meta={"family": family, "dataset_key": ds.meta["key"], "train_frames": int(len(train_idx)),
              "threads": torch.get_num_threads()},
        payload=lambda meta: upsamplers.payload(method, net_cfg, cfg, meta),
        sidecar=lambda meta: {"method": method, "net_config": dataclasses.asdict(net_cfg), "config": to_dict(cfg),
                              "meta": meta, "code_version": upsamplers.code_version(),
                              "parameters": sum(p.numel() for p in net.parameters())},
        resume_diff=resume_diff, postfix=lambda loss, lr: {"loss": f"{loss:.4f}"},
        validate=validator(method, net, ds, cfg))
    return loop.run(recipe, Path(out_dir or paths.BUILD_DIR / "train" / name),
                    Path(export_dir or paths.CHECKPOINTS_DIR), resume=resume, progress=progress)
