"""Sampling settings chosen on the validation split (docs/decisions.md, "Validation chooses, test reports").

The guidance weight w (eq. 6) and the number of solver steps need no retraining, so they are
picked after training, on validation frames only: :func:`sampling_sweep` scores a grid of (w,
steps) by mean CD (paper eq. 11) on every ``stride``-th validation frame (the guidance first, at
a fixed step count; then the steps at the best guidance), and :func:`choose` takes the fewest
steps whose CD lies within ``tolerance`` of the CD at the most steps (0.005 for the presets:
within 0.5 %, so that twice the sampler time never buys less than that; ``tab4_runtime`` makes
its own runtime choice within 2 %). ``python -m
studyutils validate`` runs both for a shipped checkpoint and writes ``<checkpoint>.sampling.json`` beside it; the preset's ``guidance`` and ``sample_steps``
(:mod:`studyutils.study.config`) are set from that file, and a test checks they agree.

The other sampling settings (the start spread, the merge with the measurements and the blend of
the added depths) are chosen on validation frames in ``tab1_diagnostics`` with
:func:`setting_reconstructions` and :func:`setting_scores`: the reverse process runs once per
start, and every merge and blend is applied to its points afterwards, on the measured points the
pipeline itself keeps (the gated frame with the method's past frames joined), so each score is
that of the output ``reconstruct`` would give.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from studyutils.recon import gate, methods, metrics
from studyutils.sim import dataset as dsm
from studyutils.study import paths
from studyutils.study.config import StudyConfig


def sampling_sweep(cfg: StudyConfig, family: str, variant: str, guidances, steps, guidance_steps: int = 10,
                   stride: int = 4, seed: int = 0, progress: bool = False) -> dict:
    """Mean CD / FS-0.5 on every ``stride``-th validation frame, in two stages.

    First every weight of ``guidances`` at ``guidance_steps`` solver steps; then the lowest-CD
    weight at every count of ``steps``. Returns ``{"frames": [...], "best_guidance": w, "grid":
    {"w=<w>,steps=<s>": {"guidance", "steps", "cd_mean", "fscore_mean", "cd_m"}}}``.
    """
    ds = dsm.build_dataset(cfg, family, progress=False)
    idx = ds.indices("val")[::stride]
    if len(idx) == 0:
        raise ValueError(f"{family}: the validation split is empty")
    grid = {}

    def run(w, s):
        key = f"w={float(w):g},steps={int(s)}"
        if key not in grid:
            r = methods.evaluate(variant, ds, idx, cfg, train_family=family, seed=seed, steps=int(s),
                                 guidance=float(w), progress=progress)
            grid[key] = {"guidance": float(w), "steps": int(s), "cd_mean": r["cd_mean"],
                         "fscore_mean": r["fscore_mean"], "cd_m": r["cd_m"]}
        return grid[key]

    best = min(guidances, key=lambda w: run(w, guidance_steps)["cd_mean"])
    for s in steps:
        run(best, s)
    return {"frames": [int(i) for i in idx], "best_guidance": float(best), "guidance_steps": int(guidance_steps),
            "grid": grid}


def choose(sweep: dict, tolerance: float = 0.0) -> dict:
    """At the sweep's best guidance: the fewest solver steps whose CD lies within ``tolerance``
    (relative) of the CD at the most steps run. Returns ``{"guidance", "steps", "cd_mean",
    "reference_steps", "reference_cd_mean", "tolerance"}``."""
    w = sweep["best_guidance"]
    runs = sorted((v for v in sweep["grid"].values() if v["guidance"] == w), key=lambda v: v["steps"])
    if not runs:
        raise ValueError(f"the sweep has no run at its best guidance w = {w:g}")
    ref = runs[-1]
    pick = next(v for v in runs if v["cd_mean"] <= ref["cd_mean"] * (1 + tolerance))
    return {"guidance": w, "steps": pick["steps"], "cd_mean": pick["cd_mean"], "reference_steps": ref["steps"],
            "reference_cd_mean": ref["cd_mean"], "tolerance": tolerance}


def sampling_path(checkpoint: Path) -> Path:
    return Path(checkpoint).with_suffix(".sampling.json")


def write(checkpoint: Path, sweep: dict, chosen: dict, meta: dict) -> Path:
    """Write the sweep and the choice beside ``checkpoint`` (atomically)."""
    path = sampling_path(checkpoint)
    with paths.atomic_path(path) as tmp:
        tmp.write_text(json.dumps({"checkpoint": Path(checkpoint).name, "chosen": chosen, **meta, **sweep}, indent=1) + "\n")
    return path


def read(checkpoint: Path) -> dict | None:
    """The recorded choice for ``checkpoint`` (None when it was never validated)."""
    path = sampling_path(checkpoint)
    return json.loads(path.read_text()) if path.is_file() else None


def summary_line(result: dict) -> str:
    c = result["chosen"]
    return (f"chosen on {len(result['frames'])} validation frames: w = {c['guidance']:g}, {c['steps']} steps "
            f"(CD {c['cd_mean']:.4f} m; {c['reference_steps']} steps: {c['reference_cd_mean']:.4f} m)")


def validator(method: str, model, ds: dsm.MBESDataset, cfg: StudyConfig):
    """The training loop's validation score of ``model``: mean CD on ``cfg.train.validate_frames``
    validation frames (:func:`studyutils.recon.methods.validation_score`); None when the preset
    does not validate."""
    if cfg.train.validate_every_steps <= 0:
        return None
    frames = methods.validation_frames(ds, cfg.train.validate_frames)
    return lambda: methods.validation_score(method, model, ds, frames, cfg)


def setting_reconstructions(method: str, ds, indices, cfg: StudyConfig, family: str, start: str, merge: str,
                            surface: tuple = (0, 0.0), seed: int = 0, density=None) -> list[np.ndarray]:
    """Reconstructions of frames ``indices`` at one setting of the start, merge and added-depth
    blend (``surface`` = (k, w)): the generated points of ``start`` (merge ``"none"``, cached by
    :func:`~studyutils.recon.methods.reconstruct_frames`), merged by
    :func:`~studyutils.recon.gate.keep_measured` with the measured points the pipeline keeps (the
    gated input with the method's default past frames). Equal to the pipeline's output at that
    setting, to the float32 rounding of the cache."""
    gen = methods.reconstruct_frames(method, ds, indices, cfg, train_family=family, seed=seed, density=density,
                                     start=start, merge="none")
    if merge == "none":
        return gen
    past = methods.default_past(method, cfg, family)
    m = cfg.data.points_out
    out = []
    for i, g in zip(indices, gen):
        measured = gate.gated(methods.model_inputs(ds, int(i), cfg, density, seed, past)[0], cfg.model.gate_m)
        out.append(gate.keep_measured(measured, g.astype(np.float64), m, rule=merge, surface_k=surface[0],
                                      surface_weight=surface[1]))
    return out


def setting_scores(clouds, ds, indices) -> dict:
    """Mean CD, accuracy, completeness, F-score and precision (paper eq. 11, against the stitched
    ground truth) of reconstructions ``clouds`` of frames ``indices``."""
    rows = [metrics.evaluate(c, ds.gt[int(i)]) for c, i in zip(clouds, indices)]
    mean = lambda k: float(np.mean([r[k] for r in rows]))  # noqa: E731
    return {"cd_mean": mean("cd_m"), "fscore_mean": mean("fscore"), "accuracy_mean": mean("accuracy_m"),
            "completeness_mean": mean("completeness_m"), "precision_mean": mean("precision"),
            "frames": [int(i) for i in indices]}
