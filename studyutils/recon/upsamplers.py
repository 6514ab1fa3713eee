"""Training, checkpoints and reconstruction for the point-upsampling baselines Grad-PU and PoinTr.

``python -m studyutils train --dataset ur --variant gradpu`` (or ``pointr``) runs :func:`train`
on the same gated training frames as the diffusion models, with the same wall-time / step budget,
lr schedule (:func:`studyutils.recon.train.lr_at`), resumable ``last.pt`` every few hundred steps,
CSV log, and an exported ``data/checkpoints/<family>_<method>_<preset>.pt`` holding the network's
config, the study config, the dataset key and the loss log: the loop of
:mod:`studyutils.recon.loop`, shared with the diffusion model.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from studyutils.recon import gate, gradpu, loop, pointr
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


def _payload(method: str, net_cfg, cfg: StudyConfig, meta: dict) -> dict:
    return {"format": FORMAT, "method": method, "net_config": dataclasses.asdict(net_cfg), "config": to_dict(cfg),
            "meta": meta, "code_version": code_version()}


def train(cfg: StudyConfig, family: str, method: str, out_dir: Path | None = None, resume: bool = True,
          progress: bool = True, export_dir: Path | None = None) -> Path:
    """Train ``method`` (``gradpu`` | ``pointr``) on ``family``'s training split; returns the checkpoint.

    One step: ``N`` points drawn from a gated training frame (with replacement when it holds
    fewer) and the method's loss against the frame's ground truth; the loop, budget and resume
    are :func:`studyutils.recon.loop.run`'s.
    """
    from studyutils.recon.train import lr_at, validator

    module = _module(method)
    net_cfg = module.config_for(cfg.preset)
    name = f"{family}_{method}_{cfg.preset}"
    ds = dsm.build_dataset(cfg, family, progress=progress)
    train_idx = ds.indices("train")
    frames = {int(i): ds.points[i].astype(np.float64) for i in train_idx}
    inputs = {i: p[gate.outlier_gate(p, cfg.model.gate_m)] for i, p in frames.items()}
    trees: dict[int, cKDTree] = {}
    torch.manual_seed(int(stream(cfg.seed, f"train/{name}/init").integers(2**31)))  # the initial weights too
    net = build(method, net_cfg, cfg)
    optimizer = _optimizer(method, net, net_cfg, cfg)
    base_lr = optimizer.param_groups[0]["lr"]
    rng = stream(cfg.seed, f"train/{name}")
    n = cfg.data.points_per_frame

    def loss(i: int) -> torch.Tensor:
        pts = inputs[i][rng.choice(len(inputs[i]), n, replace=len(inputs[i]) < n)]
        if i not in trees:
            trees[i] = cKDTree(ds.gt[i])
        net.train()
        return _loss(method, net, pts, ds.gt[i].astype(np.float64), trees[i], cfg, rng)

    def resume_diff(payload: dict) -> list[str]:
        return loop.config_diff(payload["net_config"], json.loads(json.dumps(dataclasses.asdict(net_cfg))),
                                "net_config.")

    recipe = loop.Recipe(
        name, cfg, net, optimizer, train_idx, rng, loss=loss,
        lr=lambda epoch: base_lr * lr_at(epoch, cfg) / cfg.train.lr,  # the method's own lr on the study's schedule
        meta={"family": family, "dataset_key": ds.meta["key"], "train_frames": int(len(train_idx)),
              "threads": torch.get_num_threads()},
        payload=lambda meta: _payload(method, net_cfg, cfg, meta),
        sidecar=lambda meta: {"method": method, "net_config": dataclasses.asdict(net_cfg), "config": to_dict(cfg),
                              "meta": meta, "code_version": code_version(),
                              "parameters": sum(p.numel() for p in net.parameters())},
        resume_diff=resume_diff, postfix=lambda loss, lr: {"loss": f"{loss:.4f}"},
        validate=validator(method, net, ds, cfg))
    return loop.run(recipe, Path(out_dir or paths.BUILD_DIR / "train" / name),
                    Path(export_dir or paths.CHECKPOINTS_DIR), resume=resume, progress=progress)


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
