"""The distilled sampler: the study's sampler in one network evaluation per frame.

The paper names the lever for real time (Sec. VIII, limitations: "knowledge distillation").
The study's sampler (guidance w, S DPM-Solver++ steps, a conditional and an unconditional pass
per step: 2 S network evaluations) is the *teacher*; the *student* is the same network, started
from the teacher's weights, sampled with one solver step at w = 1 (one evaluation, guidance
folded in). It is trained on the teacher's own input-output pairs (one-step knowledge
distillation, Luhman & Luhman 2021): for a start ``x_init + sigma_T eps`` the teacher's reverse
process is deterministic (an ODE solver), so the student learns, point by point, where the
teacher takes each start (docs/model.md, "The distilled sampler").

* **Pool** (:func:`teacher_pool`): per training frame, ``draws`` items, each a condition drawn as a
  training step draws it (input density log-uniform in [min, N], k ~ U{0..K} past frames:
  :func:`studyutils.recon.train.context_input`), X_{i-1}, a unit normal start ``eps`` (r x N, 3)
  and the teacher's generated points from it (before the merge with the measurements). Cached
  under ``<cache>/distill/`` per item, so a stopped run resumes.
* **Loss**: the mean squared distance between the student's one-step points
  (:meth:`~studyutils.recon.pipeline.Reconstructor.one_step`, gradients through it) and the
  teacher's, point for point, over the starts the student's sampler runs (its candidates: where
  the input is dense, only the replicas in the frame's gaps, so the student learns to place
  them without the others around). BatchNorm stays in eval mode (the teacher's statistics), as at
  sampling.
* **Loop**: the training loop of :mod:`studyutils.recon.loop` (resumable ``last.pt``, budget,
  validation CD at the student's sampler on validation frames, best weights exported). A
  fine-tuning-style run: the teacher's weights at one step are scored at step 0 and compete for
  the export, so the export is never worse on validation than the undistilled one-step sampler.
* **Export**: ``<family>_<variant>_<preset>_distilled.pt``; its config says guidance 1 and one
  step, and its payload's ``sampler`` fixes them (:func:`studyutils.recon.checkpoint.load_checkpoint`
  never replaces them with the preset's); ``meta["distilled"]`` records the teacher (file,
  sha256, its sampler) and the pool.

``python -m studyutils distill --dataset ur`` runs :func:`distil`; scripts/train_checkpoints.sh
lists the runs that made the shipped students.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from studyutils.recon import loop, model, threads
from studyutils.recon.checkpoint import code_version, init_meta, load_checkpoint, payload
from studyutils.recon.train import context_input, gated_frames, input_density, past_context
from studyutils.recon.validation import validator
from studyutils.sim import dataset as dsm
from studyutils.study import paths
from studyutils.study.config import StudyConfig, to_dict
from studyutils.study.seeding import stream, torch_generator

TAG = "distilled"
"""The checkpoint tag of a distilled student: ``<family>_<variant>_<preset>_distilled.pt``."""
STUDENT_SAMPLER = {"guidance": 1.0, "sample_steps": 1, "candidates": 3.0}
"""The student's sampler: one DPM-Solver step, the conditional pass alone, from three starts per
point the merge adds (:attr:`~studyutils.study.config.SamplingConfig.candidates`; chosen on
validation frames of both sets, ``scripts/bench_sampler.py candidates``: docs/model.md, "The
distilled sampler")."""
STUDENT_TRAIN = {"lr": 1e-4, "lr_floor": 1e-5, "max_minutes": 30.0, "validate_every_steps": 250,
                 "checkpoint_every_steps": 50, "patience": 3}
"""The distillation's optimisation (the rest of ``cfg.train`` is the teacher's): a tenth of the
teacher's learning rate (the student starts at the teacher's weights), validated every 250 steps."""


def _key(teacher: Path, cfg: StudyConfig, family: str) -> str:
    """The pool's key: the teacher, its sampler, the densities and the code (not the number of
    draws: item (i, d) is drawn from its own seeded stream, so a larger pool extends a smaller one)."""
    parts = {"teacher": hashlib.sha256(Path(teacher).read_bytes()).hexdigest()[:16], "family": family,
             "seed": cfg.seed, "n": cfg.data.points_per_frame, "m": cfg.data.points_out,
             "min_n": cfg.train.min_points_per_frame, "sampler": [cfg.model.guidance, cfg.model.sample_steps],
             "start": cfg.model.start, "code": code_version()}
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def pool_dir(teacher: Path, cfg: StudyConfig, family: str) -> Path:
    """Where the teacher pool of ``teacher`` (at ``cfg``'s sampler) is cached."""
    return paths.cache_dir() / "distill" / f"{Path(teacher).stem}_{_key(teacher, cfg, family)}"


def teacher_pool(teacher: Path, cfg: StudyConfig, family: str, ds: dsm.MBESDataset, draws: int = 2,
                 progress: bool = True, recon=None) -> list[Path]:
    """The teacher's input-output pairs (module doc), built where missing; returns the item files.

    ``cfg``: the teacher's study config (its ``model.guidance`` and ``model.sample_steps`` are the
    teacher's sampler); ``recon``: the teacher already loaded (default: loaded here when an item
    is missing). Each item is an npz of ``cond`` (K, 3), ``prev`` (K', 3), ``noise`` and
    ``target`` (r x N, 3), float32.
    """
    from tqdm.auto import tqdm

    folder = pool_dir(teacher, cfg, family)
    idx = ds.indices("train")
    items = [(int(i), d) for i in idx for d in range(draws)]
    files = [folder / f"{i:05d}_{d}.npz" for i, d in items]
    todo = [(item, f) for item, f in zip(items, files) if not f.is_file()]
    if not todo:
        return files
    recon = recon if recon is not None else load_checkpoint(teacher)[0]
    inputs, pasts = gated_frames(ds, idx, cfg), past_context(ds, idx, cfg)
    m = cfg.data.points_out
    for (i, d), f in tqdm(todo, desc=f"teacher pool {Path(teacher).stem}", disable=not progress):
        rng = stream(cfg.seed, f"distill/{family}/{i}/{d}")
        n = input_density(cfg, rng)
        draw = lambda p: p if len(p) <= n else p[rng.choice(len(p), n, replace=False)]  # noqa: E731
        cond = draw(inputs[i])
        if pasts:
            cond = context_input(cond, pasts[i], n, len(ds.points[i]), cfg, rng)
        prev = draw(inputs[-i - 1])
        noise = torch.randn((m, 3), generator=torch_generator(cfg.seed, f"distill/{family}/{i}/{d}/noise"))
        target = recon.generate(cond, prev, points=m, noise=noise)
        f.parent.mkdir(parents=True, exist_ok=True)
        with paths.atomic_path(f) as tmp:
            np.savez(tmp, cond=cond.astype(np.float32), prev=prev.astype(np.float32), noise=noise.numpy(),
                     target=target.astype(np.float32))
    return files


def student_config(teacher_cfg: StudyConfig) -> StudyConfig:
    """The student's study config: the teacher's, at the student's sampler and optimisation."""
    return replace(teacher_cfg, model=replace(teacher_cfg.model, **STUDENT_SAMPLER),
                   train=replace(teacher_cfg.train, **STUDENT_TRAIN))


def distil(teacher: Path, family: str, draws: int = 2, out_dir: Path | None = None,
           export_dir: Path | None = None, resume: bool = True, progress: bool = True,
           max_minutes: float | None = None) -> Path:
    """Distil ``teacher`` (a diffusion checkpoint of a local variant, at its study sampler:
    :func:`~studyutils.recon.checkpoint.load_checkpoint`) into a one-step student trained on
    ``family``'s training split (module doc); returns the exported checkpoint."""
    teacher = Path(teacher)
    recon, tcfg, _ = load_checkpoint(teacher)
    if recon.is_global:
        raise ValueError(f"{teacher.name} is a PUDM checkpoint: only the local diffusion has a one-step sampler")
    ds = dsm.build_dataset(tcfg, family, progress=progress)
    files = teacher_pool(teacher, tcfg, family, ds, draws, progress, recon=recon)
    scfg = student_config(tcfg)
    if max_minutes is not None:
        scfg = replace(scfg, train=replace(scfg.train, max_minutes=float(max_minutes)))
    student, _, _ = load_checkpoint(teacher)
    student.cfg = scfg.model
    net = student.net
    optimizer = torch.optim.Adam(net.parameters(), lr=scfg.train.lr)
    name = f"{family}_{scfg.model.variant}_{scfg.preset}_{TAG}"
    pool_idx = np.arange(len(files))
    rng = stream(scfg.seed, f"distill/{name}")
    cache: dict[int, dict] = {}

    def loss(k: int) -> torch.Tensor:
        if k not in cache:
            with np.load(files[k]) as z:
                cache[k] = {key: z[key] for key in z.files}
        item = cache[k]
        net.eval()   # the teacher's BatchNorm statistics, as at sampling
        x0, rows = student.one_step(item["cond"].astype(np.float64), item["prev"].astype(np.float64),
                                    torch.as_tensor(item["noise"]))
        target = item["target"] if rows is None else item["target"][rows]
        return torch.mean(torch.sum((x0 - torch.as_tensor(target)) ** 2, dim=1))

    started = init_meta(teacher)
    distilled = {"teacher": started, "teacher_sampler": {"guidance": tcfg.model.guidance,
                                                         "sample_steps": tcfg.model.sample_steps},
                 "pool": {"draws": int(draws), "items": len(files), "folder": files[0].parent.name}}
    meta = {"family": family, "dataset_key": ds.meta["key"], "train_frames": int(len(ds.indices("train"))),
            "world_size": 1, "threads": torch.get_num_threads(), "init": started, "distilled": distilled}

    def student_payload(meta: dict) -> dict:
        return {**payload(scfg, meta), "sampler": dict(STUDENT_SAMPLER)}

    recipe = loop.Recipe(
        name, scfg, net, optimizer, pool_idx, rng, loss=loss, lr=lambda epoch: scfg.train.lr,
        meta=meta, payload=student_payload,
        sidecar=lambda meta: {"config": to_dict(scfg), "meta": meta, "code_version": code_version(),
                              "sampler": dict(STUDENT_SAMPLER), "parameters": model.count_parameters(net)},
        backward=threads.single_thread, validate=validator(scfg.model.variant, student, ds, scfg), initialised=True,
        postfix=lambda loss, lr: {"loss": f"{loss:.5f}"})
    return loop.run(recipe, Path(out_dir or paths.BUILD_DIR / "train" / name),
                    Path(export_dir or paths.CHECKPOINTS_DIR), resume=resume, progress=progress)
