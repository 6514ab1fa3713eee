"""Checkpoints and reconstruction for the point-upsampling baselines Grad-PU and PoinTr.

``python -m studyutils train --dataset ur --variant gradpu`` (or ``pointr``) runs
:func:`studyutils.recon.train.train_upsampler` on the same gated training frames as the diffusion models, with the same wall-time / step budget,
lr schedule (:func:`studyutils.recon.train.lr_at`), resumable ``last.pt`` every few hundred steps,
CSV log, and an exported ``data/checkpoints/<family>_<method>_<preset>.pt`` holding the network's
config, the study config, the dataset key and the loss log: the loop of
:mod:`studyutils.recon.loop`, shared with the diffusion model.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from studyutils.recon import gate, gradpu, pointr
from studyutils.recon.checkpoint import read_payload, source_version
from studyutils.study.config import StudyConfig, from_dict, to_dict

METHODS = {"gradpu": gradpu, "pointr": pointr}
FORMAT = 1


def code_version() -> str:
    """The baselines' code version: their networks and what they import, and the outlier gate."""
    return source_version(gradpu, pointr, gate)


def module(method: str):
    """The module of an upsampling baseline (``gradpu`` | ``pointr``)."""
    try:
        return METHODS[method]
    except KeyError:
        raise ValueError(f"unknown upsampling baseline {method!r}; choose one of {', '.join(METHODS)}") from None


def build(method: str, net_cfg, cfg: StudyConfig) -> torch.nn.Module:
    module(method)
    if method == "gradpu":
        return gradpu.P2PNet(net_cfg)
    return pointr.PoinTr(net_cfg, cfg.data.points_out)


def loss(method, net, points, gt, gt_tree, cfg, rng):
    """One training step's loss of ``method``'s network on ``points`` against the ground truth ``gt``."""
    if method == "gradpu":
        return gradpu.loss(net, points, gt, cfg.data.gt_ratio, rng, gt_tree)
    return pointr.loss(net, points, gt, rng)


def optimizer(method, net, net_cfg, cfg):
    """The method's optimiser: AdamW with its own lr and weight decay for PoinTr, Adam for Grad-PU."""
    if method == "pointr":
        return torch.optim.AdamW(net.parameters(), lr=net_cfg.lr, weight_decay=net_cfg.weight_decay)
    return torch.optim.Adam(net.parameters(), lr=cfg.train.lr)


def payload(method: str, net_cfg, cfg: StudyConfig, meta: dict) -> dict:
    """A baseline checkpoint's payload apart from the weights."""
    return {"format": FORMAT, "method": method, "net_config": dataclasses.asdict(net_cfg), "config": to_dict(cfg),
            "meta": meta, "code_version": code_version()}


def load(path: Path, expect: StudyConfig | None = None) -> tuple[torch.nn.Module, StudyConfig, dict]:
    """A trained Grad-PU / PoinTr checkpoint: (network in eval mode, its study config, payload).

    Raises ``FileNotFoundError`` (with how to train one) for a missing file and ``ValueError`` for a
    foreign file or one whose point counts differ from ``expect``'s.
    """
    path = Path(path)
    payload = read_payload(path, "`python -m studyutils train --variant gradpu|pointr`")
    if not isinstance(payload, dict) or payload.get("format") != FORMAT or payload.get("method") not in METHODS:
        raise ValueError(f"{path} is not a Grad-PU / PoinTr checkpoint of format {FORMAT}")
    method = payload["method"]
    cfg = from_dict(StudyConfig, payload["config"])
    if expect is not None:
        got = (cfg.data.points_per_frame, cfg.data.gt_ratio)
        want = (expect.data.points_per_frame, expect.data.gt_ratio)
        if got != want:
            raise ValueError(f"checkpoint {path} was trained for (N, r) = {got}, asked for {want}")
    net_cfg = type(module(method).config_for(cfg.preset))(**payload["net_config"])
    net = build(method, net_cfg, cfg)
    net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in payload["model"].items()})
    net.eval()
    return net, cfg, payload


def reconstruct(net: torch.nn.Module, points, n_out: int) -> np.ndarray:
    """One frame (gated, sensor coordinates) -> ``n_out`` points by the network's method."""
    if isinstance(net, gradpu.P2PNet):
        return gradpu.reconstruct(net, points, n_out)
    return pointr.reconstruct(net, points, n_out)
