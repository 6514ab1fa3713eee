"""The training loop shared by the diffusion model and the upsampling baselines.

Every method trains the same way (docs/model.md, "Training recipe"): one frame per step in a random
order redrawn each epoch, the lr set per epoch, a wall-time and a step budget (whichever is spent
first), a CSV loss log, a resumable ``last.pt`` (weights, optimiser, step, random states) every
``checkpoint_every_steps`` steps, and at the end an exported checkpoint (fp16 weights, no
optimiser) with a JSON sidecar. With a validation score (``Recipe.validate``) and
``validate_every_steps`` > 0, the run trains as long as the validation score still improves: it
scores the network every that many steps, keeps the best weights in ``best.pt``, stops once
``patience`` validations in a row have not improved on the best by ``min_improvement`` (relative),
and exports the best weights. What differs between methods -- the network, how a step draws its
input and computes the loss, the lr, what the checkpoint holds besides the weights -- comes in a
:class:`Recipe`; :func:`run` does the rest::

    recipe = Recipe(name, cfg, net, optimizer, train_idx, rng, loss=..., lr=..., meta=...,
                    payload=..., sidecar=...)
    final = run(recipe, out_dir, export_dir)

Run folder ``out_dir``: ``last.pt``, ``best.pt`` (with validation) and ``log.csv`` (step, epoch,
lr, loss, elapsed_s). Export
folder: ``<name>.pt`` and ``<name>.json``. Under DistributedDataParallel (``world`` > 1) every
rank steps until rank 0's budget says stop, and only rank 0 writes files.
"""

from __future__ import annotations

import contextlib
import csv
import json
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from studyutils.study import paths
from studyutils.study.config import SAMPLING_FIELDS, StudyConfig, to_dict

BUDGET_FIELDS = ("max_minutes", "max_steps", "validate_every_steps", "validate_frames", "patience",
                 "min_improvement")
"""The fields of ``cfg.train`` that say when a run stops: a run may resume with other values."""

RNG_KEYS = ("rng_state", "torch_rng_state")
"""The keys of a run's random states in ``meta``: kept in ``last.pt``, dropped from the export."""


# ----------------------------------------------------------------------------- checkpoints
def write_checkpoint(path: Path, net: torch.nn.Module, payload: dict,
                     optimizer: torch.optim.Optimizer | None = None, half: bool = False) -> None:
    """Write ``payload`` plus the network's weights (fp16 when ``half``) and the optimiser state,
    atomically (a killed run never leaves a truncated file)."""
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in net.state_dict().items()}
    payload = {**payload, "model": state}
    if optimizer is not None:
        payload["optimizer"] = optimizer.state_dict()
    path.parent.mkdir(parents=True, exist_ok=True)
    with paths.atomic_path(path) as tmp:
        torch.save(payload, tmp)


def without_budget(config: dict) -> dict:
    """A config dict as JSON stores it, less the budget (:data:`BUDGET_FIELDS`) and the sampling
    settings (:data:`~studyutils.study.config.SAMPLING_FIELDS`): a run may resume with more time or
    steps, another stopping rule or other sampling settings (the validation uses the current ones)."""
    config = json.loads(json.dumps(config))
    for key in BUDGET_FIELDS:
        config["train"].pop(key, None)
    for key in SAMPLING_FIELDS:  # sampling settings are not trained
        config.get("model", {}).pop(key, None)
    return config


def config_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Every leaf where two config dicts differ, as ``"<prefix>section.field: checkpoint a vs expected b"``."""
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += config_diff(va, vb, f"{prefix}{key}.")
        elif json.dumps(va) != json.dumps(vb):
            out.append(f"{prefix}{key}: checkpoint {va!r} vs expected {vb!r}")
    return out


def write_log(path: Path, rows: list[dict]) -> None:
    """The training log as CSV: step, epoch, lr, loss, elapsed_s."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["step", "epoch", "lr", "loss", "elapsed_s"])
        writer.writeheader()
        writer.writerows(rows)


# -------------------------------------------------------------------------------- the loop
def _postfix(loss: float, lr: float) -> dict:
    return {"loss": f"{loss:.3f}", "lr": f"{lr:.0e}"}


@dataclass
class Recipe:
    """The per-method parts of a training run.

    Parameters
    ----------
    name : the run's name, ``<family>_<method>_<preset>[_<tag>]``: the export is ``<name>.pt``.
    cfg : the study config; ``cfg.train`` gives the budget and the log / checkpoint periods.
    net : the bare network (not a DDP wrapper): its ``state_dict`` is saved and resumed.
    optimizer : the optimiser of ``net``'s parameters.
    train_idx : (F,) the frame indices this rank trains on; one epoch is one pass in random order.
    rng : the run's numpy stream: the epoch orders, and whatever ``loss`` draws from it.
    loss : ``loss(i)`` -> scalar loss tensor of one step on frame ``i`` (sets ``net`` to train mode).
    lr : ``lr(epoch)`` -> the learning rate of that epoch (logged as is).
    meta : the fixed part of the checkpoint's ``meta`` (family, dataset key, ...); the loop
        appends step, epoch, train_s, log and the random states.
    payload : ``payload(meta)`` -> the checkpoint dict less ``model`` and ``optimizer``.
    sidecar : ``sidecar(meta)`` -> the exported checkpoint's JSON sidecar.
    gen : the run's torch generator (noise), saved and resumed with ``rng``; None if it has none.
    resume_diff : ``resume_diff(payload)`` -> differences beyond the study config (e.g. the
        network config) that forbid resuming from that ``last.pt``.
    backward : a context manager factory around ``loss.backward()``.
    postfix : ``postfix(mean_loss, lr)`` -> the progress bar's postfix at each log row.
    validate : ``validate()`` -> the network's validation score as it is now, lower is better
        (the diffusion models and baselines: mean CD on validation frames); None: no validation.
        Called with the torch random state forked, so it does not move the run's streams.
    initialised : the weights start from another run's checkpoint (fine-tuning): a fresh run with
        validation scores them at step 0, so that the export is those weights if training on this
        data never improves them.
    device : where ``net`` lives (a resumed state is moved there).
    rank, world : this process's rank and the number of processes (DDP).
    """

    name: str
    cfg: StudyConfig
    net: torch.nn.Module
    optimizer: torch.optim.Optimizer
    train_idx: np.ndarray
    rng: np.random.Generator
    loss: Callable[[int], torch.Tensor]
    lr: Callable[[int], float]
    meta: dict
    payload: Callable[[dict], dict]
    sidecar: Callable[[dict], dict]
    gen: torch.Generator | None = None
    resume_diff: Callable[[dict], list[str]] = lambda payload: []
    backward: Callable[[], AbstractContextManager] = contextlib.nullcontext
    postfix: Callable[[float, float], dict] = _postfix
    validate: Callable[[], float] | None = None
    initialised: bool = False
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    rank: int = 0
    world: int = 1


@dataclass
class _State:
    """What a resume restores besides the weights, optimiser and random states."""

    step: int = 0
    epoch: int = 0
    spent_s: float = 0.0
    log: list = field(default_factory=list)
    validation: list = field(default_factory=list)
    """One row per validation: step, epoch, score, elapsed_s, validate_s, best (a new best)."""

    def best(self) -> dict | None:
        """The validation row of the best weights so far (None before the first validation)."""
        rows = [v for v in self.validation if v["best"]]
        return rows[-1] if rows else None

    def stale(self) -> int:
        """Validations since the best one."""
        best = self.best()
        return len(self.validation) - 1 - self.validation.index(best) if best else 0


def _resume(r: Recipe, last: Path) -> _State:
    """Load ``last`` into ``r``'s network, optimiser and random states; the step, epoch, time, log."""
    payload = torch.load(last, map_location="cpu", weights_only=False)
    diffs = config_diff(without_budget(payload["config"]), without_budget(to_dict(r.cfg))) + r.resume_diff(payload)
    if diffs:
        raise ValueError(f"{last} was trained with another config; delete it or pass --no-resume:\n  "
                         + "\n  ".join(diffs))
    r.net.load_state_dict({k: v.to(r.device) for k, v in payload["model"].items()})
    r.optimizer.load_state_dict(payload["optimizer"])
    m = payload["meta"]
    state = _State(m["step"], m["epoch"], m["train_s"], m["log"], m.get("validation", []))
    r.rng.bit_generator.state = m["rng_state"]
    if r.gen is not None:
        r.gen.set_state(torch.tensor(m["torch_rng_state"], dtype=torch.uint8))
    print(f"resuming {r.name} at step {state.step} (epoch {state.epoch}, {state.spent_s / 60:.1f} min trained)")
    return state


def run(r: Recipe, out_dir: Path, export_dir: Path, resume: bool = True, progress: bool = True) -> Path:
    """Train ``r`` until its budget is spent; returns the exported checkpoint (``last.pt`` on rank > 0).

    Stops after ``cfg.train.max_minutes`` of wall time or ``cfg.train.max_steps`` steps, whichever
    comes first, or (with validation, module doc) once the validation score has stopped improving;
    with ``resume`` a run continues from ``out_dir/last.pt`` (its config must match but for the
    budget). The epoch order is redrawn from the restored ``rng`` on resume.
    """
    from tqdm.auto import tqdm

    cfg, t = r.cfg, r.cfg.train
    out_dir, export_dir = Path(out_dir), Path(export_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    last, best_pt = out_dir / "last.pt", out_dir / "best.pt"
    validating = r.validate is not None and t.validate_every_steps > 0
    s = _resume(r, last) if resume and last.is_file() else _State()

    def snapshot() -> dict:
        rng = {"rng_state": r.rng.bit_generator.state}
        if r.gen is not None:
            rng["torch_rng_state"] = r.gen.get_state().tolist()
        return {**r.meta, "step": s.step, "epoch": s.epoch, "train_s": s.spent_s, "log": s.log,
                "validation": s.validation, **rng}

    def save(path: Path, meta: dict, optimizer=None, half: bool = False) -> None:
        write_checkpoint(path, r.net, r.payload(meta), optimizer, half)

    def keep_going() -> bool:
        go = s.step < t.max_steps and s.spent_s < t.max_minutes * 60 and not (validating and s.stale() >= t.patience)
        if r.world > 1:  # every rank stops on the same step (rank 0's clock), or DDP's allreduce hangs
            flag = torch.tensor([float(go)])
            torch.distributed.broadcast(flag, src=0)
            go = bool(flag.item())
        return go

    def validate() -> None:
        t0 = time.perf_counter()
        with torch.random.fork_rng(devices=[]):
            score = float(r.validate())
        best = s.best()
        improved = bool(np.isfinite(score) and (best is None or score < best["score"] * (1 - t.min_improvement)))
        s.validation.append({"step": s.step, "epoch": s.epoch, "score": score, "elapsed_s": round(s.spent_s, 1),
                             "validate_s": round(time.perf_counter() - t0, 1), "best": improved})
        if improved:
            save(best_pt, snapshot())
        best = s.best()
        bar.write(f"{r.name} step {s.step}: validation {score:.4f}" + (" (best)" if improved else
                  f" (best {best['score']:.4f} at step {best['step']})" if best else ""))

    order, pos = r.rng.permutation(r.train_idx), 0
    bar = tqdm(total=t.max_steps, initial=s.step, desc=f"train {r.name}", disable=not progress or r.rank != 0)
    recent, start = [], time.perf_counter() - s.spent_s
    if r.rank == 0 and validating and not s.validation and (s.step > 0 or r.initialised):
        validate()  # a resumed run without validation, or a fine-tuning, scores the weights it starts from
        start = time.perf_counter() - s.spent_s
    while keep_going():
        if pos >= len(order):
            order, pos, s.epoch = r.rng.permutation(r.train_idx), 0, s.epoch + 1
        i = int(order[pos])
        pos += 1
        lr = r.lr(s.epoch)
        for group in r.optimizer.param_groups:
            group["lr"] = lr
        loss = r.loss(i)
        r.optimizer.zero_grad()
        with r.backward():
            loss.backward()
        r.optimizer.step()
        s.step += 1
        s.spent_s = time.perf_counter() - start
        recent.append(loss.item())
        bar.update(1)
        if s.step % t.log_every_steps == 0:
            s.log.append({"step": s.step, "epoch": s.epoch, "lr": lr, "loss": float(np.mean(recent)),
                          "elapsed_s": round(s.spent_s, 1)})
            bar.set_postfix(**r.postfix(np.mean(recent), lr))
            recent = []
        validated = r.rank == 0 and validating and s.step % t.validate_every_steps == 0
        if validated:
            validate()
            start = time.perf_counter() - s.spent_s  # validation time is not training time
        if r.rank == 0 and (validated or s.step % t.checkpoint_every_steps == 0):
            save(last, snapshot(), r.optimizer)  # at once after a validation: last.pt and best.pt agree
    if r.rank == 0 and validating and s.step > 0 and (not s.validation or s.validation[-1]["step"] != s.step):
        validate()  # the last weights compete too
    bar.close()
    if r.rank != 0:
        return last
    save(last, snapshot(), r.optimizer)
    write_log(out_dir / "log.csv", s.log)
    final = export_dir / f"{r.name}.pt"
    meta = {k: v for k, v in snapshot().items() if k not in RNG_KEYS}
    best = s.best()
    if validating and best is not None:  # export the best weights, with the whole run's log
        stored = torch.load(best_pt, map_location="cpu", weights_only=False)
        if stored["meta"]["step"] != best["step"]:
            raise ValueError(f"{best_pt} holds step {stored['meta']['step']}, not the best step {best['step']}; "
                             "delete the run folder or pass --no-resume")
        r.net.load_state_dict({k: v.to(r.device) for k, v in stored["model"].items()})
        meta.update(step=best["step"], epoch=best["epoch"], train_s=stored["meta"]["train_s"],
                    run_steps=s.step, run_train_s=s.spent_s)
    save(final, meta, half=True)
    (export_dir / f"{r.name}.json").write_text(json.dumps(r.sidecar(meta), indent=1) + "\n")
    chose = f" (the best of {len(s.validation)} validations: step {best['step']})" if validating and best else ""
    print(f"trained {r.name}: {s.step} steps, {s.epoch + 1} epochs, {s.spent_s / 60:.1f} min; exported {final}{chose}")
    return final
