"""Every reconstruction method behind one call, with per-frame results cached on disk.

``reconstruct_frames(method, ds, indices, cfg)`` returns, for each frame index, r x N points in
that frame's sensor coordinates. Methods:

* ``raw``        the input frame itself (N points, not gated): the reference "do nothing";
* ``mid_i_raw``  Mid-I on the raw (ungated) input;
* ``mid_i``      Mid-I on the outlier-gated input (the baseline to beat, DESIGN.md sec. 11);
* ``gp``         the sparse GP on the gated input;
* ``x_t``        the local diffusion's starting point x_T (gated input tiled r times + N(0, 1 m^2)):
  not a paper method, the yardstick of what the reverse process adds;
* ``lidiff``, ``ours``, ``ours_s``, ``ours_t``, ``pudm``: a trained checkpoint
  (``data/checkpoints/<train_family>_<variant>_<preset>[_<tag>].pt``), X_{i-1} from the survey;
* ``gradpu``, ``pointr``: the trained upsampling baselines (:mod:`studyutils.recon.upsamplers`) on
  the gated input.

Results are cached in ``<cache>/recon/`` under a key of the method, the dataset key, the frame
indices, the seed, the sampling settings, the checkpoint file's sha256 and the model code's
version (or the baselines' code), so notebooks that need the same reconstructions share them and
any code change recomputes them.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from studyutils.recon import baselines, gate
from studyutils.study import paths
from studyutils.study.config import UPSAMPLERS, VARIANTS, StudyConfig
from studyutils.study.seeding import stream

BASELINES = ("raw", "mid_i_raw", "mid_i", "gp", "x_t")
DIFFUSION = VARIANTS
LEARNED = DIFFUSION + UPSAMPLERS
METHODS = BASELINES + LEARNED
LABELS = {"raw": "raw input", "mid_i_raw": "Mid-I (raw input)", "mid_i": "Mid-I", "gp": "GP", "x_t": "x_T (start)",
          "lidiff": "LiDiff", "ours_s": "Ours-S", "ours_t": "Ours-T", "ours": "Ours", "pudm": "PUDM",
          "gradpu": "Grad-PU", "pointr": "PoinTr"}


def _file_sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def checkpoint_path(method: str, cfg: StudyConfig, train_family: str, tag: str = "") -> Path:
    return paths.CHECKPOINTS_DIR / (f"{train_family}_{method}_{cfg.preset}" + (f"_{tag}" if tag else "") + ".pt")


def available(method: str, cfg: StudyConfig, train_family: str = "ur", tag: str = "") -> bool:
    """Whether ``method`` can run: baselines always, learned ones when their checkpoint exists."""
    return method in BASELINES or checkpoint_path(method, cfg, train_family, tag).is_file()


def _key(method, ds, indices, cfg, train_family, seed, steps, guidance, tag) -> str:
    parts = {"method": method, "dataset": ds.meta["key"], "indices": [int(i) for i in indices], "seed": seed,
             "n": cfg.data.points_per_frame, "r": cfg.data.gt_ratio, "gate": cfg.model.gate_m}
    if method in DIFFUSION:
        from studyutils.recon.train import code_version

        parts.update(ckpt=_file_sha(checkpoint_path(method, cfg, train_family, tag)), steps=steps, guidance=guidance,
                     code=code_version())
    elif method in UPSAMPLERS:
        from studyutils.recon.upsamplers import code_version

        parts.update(ckpt=_file_sha(checkpoint_path(method, cfg, train_family)), code=code_version())
    else:
        parts.update(code=_file_sha(Path(baselines.__file__)) + _file_sha(Path(gate.__file__)))
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def reconstruct_frames(method: str, ds, indices, cfg: StudyConfig, train_family: str = "ur", seed: int = 0,
                       steps: int | None = None, guidance: float | None = None, progress: bool = False,
                       cache: bool = True, tag: str = "") -> list[np.ndarray]:
    """Reconstructions of frames ``indices`` of dataset ``ds`` by ``method``: list of (rN, 3).

    ``tag`` picks a diffusion checkpoint trained with overridden settings (e.g. ``sweep_depth2``);
    ``steps`` and ``guidance`` (default: the preset's) apply to the diffusion methods only.
    """
    from tqdm.auto import tqdm

    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    indices = [int(i) for i in indices]
    steps = cfg.model.sample_steps if steps is None else steps
    guidance = cfg.model.guidance if guidance is None else guidance
    n, m = cfg.data.points_per_frame, cfg.data.points_per_frame * cfg.data.gt_ratio
    if tag and method not in DIFFUSION:
        raise ValueError(f"tag {tag!r} applies to the diffusion methods only, not {method!r}")
    ckpt = checkpoint_path(method, cfg, train_family, tag)
    if method in LEARNED and not ckpt.is_file():
        from studyutils.recon import train, upsamplers

        (upsamplers.load if method in UPSAMPLERS else train.load_checkpoint)(ckpt)  # the clear "no checkpoint" error
    key = _key(method, ds, indices, cfg, train_family, seed, steps, guidance, tag)
    path = paths.cache_dir() / "recon" / f"{method}{'_' + tag if tag else ''}_{key}.npz"
    if cache and path.is_file():
        with np.load(path) as f:
            return list(f["points"].astype(np.float64))
    recon = net = None
    if method in DIFFUSION:  # loaded only when something has to be reconstructed
        from studyutils.recon.train import load_checkpoint

        recon, _, _ = load_checkpoint(ckpt, expect=cfg, fields=("data.points_per_frame", "data.gt_ratio"))
    elif method in UPSAMPLERS:
        from studyutils.recon import upsamplers

        net, _, _ = upsamplers.load(ckpt, expect=cfg)
    out = []
    for i in tqdm(indices, desc=f"{LABELS[method]}", disable=not progress):
        rng = stream(seed, f"methods/{method}/{i}")
        frame = ds.points[i].astype(np.float64)
        if method == "raw":
            out.append(frame)
            continue
        if method == "mid_i_raw":
            out.append(baselines.mid_interpolation(frame, m, rng))
            continue
        if recon is None:
            kept = frame[gate.outlier_gate(frame, cfg.model.gate_m)]
            if net is not None:
                from studyutils.recon import upsamplers

                out.append(upsamplers.reconstruct(net, kept, m))
                continue
            fn = {"mid_i": baselines.mid_interpolation, "gp": baselines.gp_reconstruction,
                  "x_t": baselines.diffusion_start}[method]
            out.append(fn(kept, m, rng))
            continue
        import torch

        cond = recon.prepare(frame, rng)
        prev = recon.prepare(ds.previous_in_frame(i).astype(np.float64), rng)
        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        out.append(recon.reconstruct(cond, prev, steps, guidance, gen))
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, points=np.stack(out).astype(np.float32))
        tmp.replace(path)
    return out


def evaluate(method: str, ds, indices, cfg: StudyConfig, against: str = "gt", **kwargs) -> dict:
    """Per-frame CD (paper eq. 11) and F-score of ``method`` on frames ``indices``, with mean and std.

    ``against``: ``gt`` (the stitched ground truth, as the paper) or ``gt_clean`` (the true surface).
    Returns ``{"frames": [...], "cd_m": [...], "fscore": [...], ..., "cd_mean", "cd_std", "fscore_mean"}``.
    """
    from studyutils.recon import metrics

    recs = reconstruct_frames(method, ds, indices, cfg, **kwargs)
    rows = [metrics.evaluate(r, getattr(ds, against)[i]) for r, i in zip(recs, indices)]
    out = {"method": method, "frames": [int(i) for i in indices]}
    for key in rows[0]:
        out[key] = [float(r[key]) for r in rows]
    out["cd_mean"], out["cd_std"] = float(np.mean(out["cd_m"])), float(np.std(out["cd_m"]))
    out["fscore_mean"], out["fscore_std"] = float(np.mean(out["fscore"])), float(np.std(out["fscore"]))
    return out
