"""Training, checkpoints and reconstruction for the point-upsampling baselines Grad-PU and PoinTr.

``python -m studyutils train --dataset ur --variant gradpu`` (or ``pointr``) runs :func:`train`
on the same gated training frames as the diffusion models, with the same wall-time / step budget,
lr schedule (:func:`studyutils.recon.train.lr_at`), resumable ``last.pt`` every few hundred steps,
CSV log, and an exported ``data/checkpoints/<family>_<method>_<preset>.pt`` holding the network's
config, the study config, the dataset key and the loss log.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from studyutils.recon import gate, gradpu, pointr
from studyutils.sim import dataset as dsm
from studyutils.study import paths
from studyutils.study.config import StudyConfig, from_dict, to_dict
from studyutils.study.seeding import stream

METHODS = {"gradpu": gradpu, "pointr": pointr}
FORMAT = 1


def code_version() -> str:
    digest = hashlib.sha256()
    for module in (gradpu, pointr, gate):
        digest.update(Path(module.__file__).read_bytes())
    return digest.hexdigest()[:12]


def _module(method: str):
    try:
        return METHODS[method]
    except KeyError:
        raise ValueError(f"unknown upsampling baseline {method!r}; choose one of {', '.join(METHODS)}") from None


def build(method: str, net_cfg, cfg: StudyConfig) -> torch.nn.Module:
    _module(method)
    if method == "gradpu":
        return gradpu.P2PNet(net_cfg)
    return pointr.PoinTr(net_cfg, cfg.data.points_per_frame * cfg.data.gt_ratio)


def _loss(method, net, points, gt, gt_tree, cfg, rng):
    if method == "gradpu":
        return gradpu.loss(net, points, gt, cfg.data.gt_ratio, rng, gt_tree)
    return pointr.loss(net, points, gt, rng)


def _optimizer(method, net, net_cfg, cfg):
    if method == "pointr":
        return torch.optim.AdamW(net.parameters(), lr=net_cfg.lr, weight_decay=net_cfg.weight_decay)
    return torch.optim.Adam(net.parameters(), lr=cfg.train.lr)


def _save(path: Path, method, net, net_cfg, cfg, meta, optimizer=None, half: bool = False):
    from studyutils.recon.train import write_checkpoint

    payload = {"format": FORMAT, "method": method, "net_config": dataclasses.asdict(net_cfg), "config": to_dict(cfg),
               "meta": meta, "code_version": code_version()}
    write_checkpoint(path, net, payload, optimizer, half)


def train(cfg: StudyConfig, family: str, method: str, out_dir: Path | None = None, resume: bool = True,
          progress: bool = True, export_dir: Path | None = None) -> Path:
    """Train ``method`` (``gradpu`` | ``pointr``) on ``family``'s training split; returns the checkpoint."""
    from tqdm.auto import tqdm

    from studyutils.recon.train import lr_at, without_budget, write_log

    module = _module(method)
    net_cfg = module.config_for(cfg.preset)
    name = f"{family}_{method}_{cfg.preset}"
    out_dir = Path(out_dir or paths.BUILD_DIR / "train" / name)
    export_dir = Path(export_dir or paths.CHECKPOINTS_DIR)
    ds = dsm.build_dataset(cfg, family, progress=progress)
    train_idx = ds.indices("train")
    frames = {int(i): ds.points[i].astype(np.float64) for i in train_idx}
    inputs = {i: p[gate.outlier_gate(p, cfg.model.gate_m)] for i, p in frames.items()}
    trees: dict[int, cKDTree] = {}
    net = build(method, net_cfg, cfg)
    optimizer = _optimizer(method, net, net_cfg, cfg)
    base_lr = optimizer.param_groups[0]["lr"]
    rng = stream(cfg.seed, f"train/{name}")
    torch.manual_seed(int(stream(cfg.seed, f"train/{name}/init").integers(2**31)))
    step, epoch, spent_s, log_rows = 0, 0, 0.0, []
    last = out_dir / "last.pt"
    if resume and last.is_file():
        payload = torch.load(last, map_location="cpu", weights_only=False)
        if without_budget(payload["config"]) != without_budget(to_dict(cfg)) \
                or payload["net_config"] != json.loads(json.dumps(dataclasses.asdict(net_cfg))):
            raise ValueError(f"{last} was trained with another config; delete it or pass --no-resume")
        net.load_state_dict(payload["model"])
        optimizer.load_state_dict(payload["optimizer"])
        m = payload["meta"]
        step, epoch, spent_s, log_rows = m["step"], m["epoch"], m["train_s"], m["log"]
        rng.bit_generator.state = m["rng_state"]
        print(f"resuming {name} at step {step} (epoch {epoch}, {spent_s / 60:.1f} min trained)")
    meta_base = {"family": family, "dataset_key": ds.meta["key"], "train_frames": int(len(train_idx)),
                 "threads": torch.get_num_threads()}

    def snapshot() -> dict:
        return {**meta_base, "step": step, "epoch": epoch, "train_s": spent_s, "log": log_rows,
                "rng_state": rng.bit_generator.state}

    order, pos, recent = rng.permutation(train_idx), 0, []
    start = time.perf_counter() - spent_s
    bar = tqdm(total=cfg.train.max_steps, initial=step, desc=f"train {name}", disable=not progress)
    n = cfg.data.points_per_frame
    while step < cfg.train.max_steps and spent_s < cfg.train.max_minutes * 60:
        if pos >= len(order):
            order, pos, epoch = rng.permutation(train_idx), 0, epoch + 1
        i = int(order[pos])
        pos += 1
        lr = base_lr * lr_at(epoch, cfg) / cfg.train.lr
        for group in optimizer.param_groups:
            group["lr"] = lr
        pts = inputs[i][rng.choice(len(inputs[i]), n, replace=len(inputs[i]) < n)]
        if i not in trees:
            trees[i] = cKDTree(ds.gt[i])
        net.train()
        loss = _loss(method, net, pts, ds.gt[i].astype(np.float64), trees[i], cfg, rng)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        step += 1
        spent_s = time.perf_counter() - start
        recent.append(loss.item())
        bar.update(1)
        if step % cfg.train.log_every_steps == 0:
            log_rows.append({"step": step, "epoch": epoch, "lr": lr, "loss": float(np.mean(recent)),
                             "elapsed_s": round(spent_s, 1)})
            bar.set_postfix(loss=f"{np.mean(recent):.4f}")
            recent = []
        if step % cfg.train.checkpoint_every_steps == 0:
            _save(last, method, net, net_cfg, cfg, snapshot(), optimizer)
    bar.close()
    _save(last, method, net, net_cfg, cfg, snapshot(), optimizer)
    write_log(out_dir / "log.csv", log_rows)
    final = export_dir / f"{name}.pt"
    meta = {k: v for k, v in snapshot().items() if k != "rng_state"}
    _save(final, method, net, net_cfg, cfg, meta, half=True)
    (export_dir / f"{name}.json").write_text(json.dumps(
        {"method": method, "net_config": dataclasses.asdict(net_cfg), "config": to_dict(cfg), "meta": meta,
         "code_version": code_version(), "parameters": sum(p.numel() for p in net.parameters())}, indent=1) + "\n")
    print(f"trained {name}: {step} steps, {epoch + 1} epochs, {spent_s / 60:.1f} min; exported {final}")
    return final


def load(path: Path, expect: StudyConfig | None = None) -> tuple[torch.nn.Module, StudyConfig, dict]:
    """A trained Grad-PU / PoinTr checkpoint: (network in eval mode, its study config, payload).

    Raises ``FileNotFoundError`` (with how to train one) for a missing file and ``ValueError`` for a
    foreign file or one whose point counts differ from ``expect``'s.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}; train one with `python -m studyutils train "
                                f"--variant gradpu|pointr` or use a shipped one from {paths.CHECKPOINTS_DIR}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:
        raise ValueError(f"{path} is not a readable checkpoint: {err}") from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT or payload.get("method") not in METHODS:
        raise ValueError(f"{path} is not a Grad-PU / PoinTr checkpoint of format {FORMAT}")
    method = payload["method"]
    cfg = from_dict(StudyConfig, payload["config"])
    if expect is not None:
        got = (cfg.data.points_per_frame, cfg.data.gt_ratio)
        want = (expect.data.points_per_frame, expect.data.gt_ratio)
        if got != want:
            raise ValueError(f"checkpoint {path} was trained for (N, r) = {got}, asked for {want}")
    module = _module(method)
    net_cfg = type(module.config_for(cfg.preset))(**payload["net_config"])
    net = build(method, net_cfg, cfg)
    net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in payload["model"].items()})
    net.eval()
    return net, cfg, payload


def reconstruct(net: torch.nn.Module, points, n_out: int) -> np.ndarray:
    """One frame (gated, sensor coordinates) -> ``n_out`` points by the network's method."""
    if isinstance(net, gradpu.P2PNet):
        return gradpu.reconstruct(net, points, n_out)
    return pointr.reconstruct(net, points, n_out)
