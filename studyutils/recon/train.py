"""Training, checkpoints and frame-by-frame reconstruction of whole surveys.

``python -m studyutils train --dataset ur --variant ours --preset full`` runs :func:`train`:
Adam, batch 1, the lr halved every 5 epochs down to a floor (DESIGN.md sec. 5), a progress bar,
a CSV loss log, and a resumable checkpoint (model, optimiser, step, random states) every few
hundred steps. At the end the model is exported (fp16 weights, no optimiser) with its config,
variant, dataset key, code version and log, which is what ships in ``data/checkpoints/``.

Under ``torchrun`` (``WORLD_SIZE`` > 1) the same command trains with DistributedDataParallel
(nccl on GPUs, gloo on CPUs): each rank takes every WORLD_SIZE-th frame and rank 0 writes the
files. The network runs on ``cuda:<LOCAL_RANK>`` when torch sees a GPU (:func:`default_device`);
the diffusion arithmetic and the inputs stay on the CPU and move to the network per call.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from studyutils.recon import diffusion, gate, model, pipeline, sparse
from studyutils.sim import dataset as dsm
from studyutils.study import paths
from studyutils.study.config import StudyConfig, from_dict, to_dict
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
def write_checkpoint(path: Path, net: torch.nn.Module, payload: dict,
                     optimizer: torch.optim.Optimizer | None = None, half: bool = False) -> None:
    """Write ``payload`` plus the network's weights (fp16 when ``half``) and the optimiser state,
    atomically (a killed run never leaves a truncated file)."""
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in net.state_dict().items()}
    payload = {**payload, "model": state}
    if optimizer is not None:
        payload["optimizer"] = optimizer.state_dict()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def without_budget(config: dict) -> dict:
    """A config dict as JSON stores it, less the budget: a run may resume with more time or steps."""
    config = json.loads(json.dumps(config))
    for key in ("max_minutes", "max_steps"):
        config["train"].pop(key, None)
    return config


def write_log(path: Path, rows: list[dict]) -> None:
    """The training log as CSV: step, epoch, lr, loss, elapsed_s."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["step", "epoch", "lr", "loss", "elapsed_s"])
        writer.writeheader()
        writer.writerows(rows)


def save_checkpoint(path: Path, recon: pipeline.Reconstructor, cfg: StudyConfig, meta: dict,
                    optimizer: torch.optim.Optimizer | None = None, half: bool = False) -> None:
    payload = {"format": CHECKPOINT_FORMAT, "config": to_dict(cfg), "variant": cfg.model.variant,
               "meta": meta, "code_version": code_version()}
    write_checkpoint(path, recon.net, payload, optimizer, half)


def _config_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _config_diff(va, vb, f"{prefix}{key}.")
        elif json.dumps(va) != json.dumps(vb):
            out.append(f"{prefix}{key}: checkpoint {va!r} vs expected {vb!r}")
    return out


def load_checkpoint(path, expect: StudyConfig | None = None, fields: tuple = ("model", "data.points_per_frame",
                                                                                "data.gt_ratio"), device=None):
    """Load a checkpoint: returns (Reconstructor, StudyConfig, payload).

    With ``expect``, the checkpoint's config must agree on ``fields`` (dotted names; a whole
    section or one field); a mismatch raises ValueError listing every differing value. The
    sampling settings (``guidance``, ``sample_steps``) are taken from the current code's preset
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
    cfg = from_dict(StudyConfig, payload["config"])
    if cfg.preset in ("quick", "full", "paper"):
        # sampling settings need no retraining: they come from the code's preset, not the file
        from studyutils.study.config import get_preset

        now = get_preset(cfg.preset).model
        cfg = replace(cfg, model=replace(cfg.model, guidance=now.guidance, sample_steps=now.sample_steps))
    if expect is not None:
        got, want = to_dict(cfg), to_dict(expect)
        diffs = []
        for f in fields:
            section, _, name = f.partition(".")
            a, b = got[section], want[section]
            if name:
                a, b = {name: a[name]}, {name: b[name]}
            diffs += _config_diff(a, b, f"{section}.")
        if diffs:
            raise ValueError(f"checkpoint {path} does not match the requested config:\n  " + "\n  ".join(diffs))
    recon = pipeline.Reconstructor(cfg.model, cfg.data.points_per_frame, cfg.data.gt_ratio)
    state = {k: v.float() if v.is_floating_point() else v for k, v in payload["model"].items()}
    recon.net.load_state_dict(state)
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


def input_density(cfg: StudyConfig, rng: np.random.Generator) -> int:
    """The input size n of one training step: log-uniform in [min_points_per_frame, N]."""
    lo, hi = min(cfg.train.min_points_per_frame, cfg.data.points_per_frame), cfg.data.points_per_frame
    return int(round(np.exp(rng.uniform(np.log(lo), np.log(hi)))))


def train(cfg: StudyConfig, family: str, out_dir: Path | None = None, resume: bool = True,
          progress: bool = True, export_dir: Path | None = None, tag: str = "") -> Path:
    """Train ``cfg.model.variant`` on ``family``'s training split; returns the exported checkpoint.

    Stops after ``cfg.train.max_minutes`` of wall time or ``cfg.train.max_steps`` steps, whichever
    comes first; a rerun with ``resume`` continues from ``out_dir/last.pt``.
    """
    from tqdm.auto import tqdm

    rank, world = _world()
    device = default_device()
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
    name = run_name(cfg, family, tag)
    out_dir = Path(out_dir or paths.BUILD_DIR / "train" / name)
    export_dir = Path(export_dir or paths.CHECKPOINTS_DIR)
    out_dir.mkdir(parents=True, exist_ok=True)
    ds = dsm.build_dataset(cfg, family, progress=progress and rank == 0)
    train_idx = ds.indices("train")[rank::world]
    inputs = _frames(ds, train_idx, cfg)
    recon = pipeline.Reconstructor(cfg.model, cfg.data.points_per_frame, cfg.data.gt_ratio)
    recon.net.to(device)
    optimizer = torch.optim.Adam(recon.net.parameters(), lr=cfg.train.lr, betas=(0.9, 0.999))
    net = recon.net
    ddp = lambda m: torch.nn.parallel.DistributedDataParallel(  # noqa: E731
        m, device_ids=[device.index] if device.type == "cuda" else None, find_unused_parameters=True)
    if world > 1:
        recon.net = ddp(net)
    rng, gen = stream(cfg.seed, f"train/{name}/{rank}"), torch_generator(cfg.seed, f"train/{name}/{rank}/torch")
    step, epoch, spent_s, log_rows = 0, 0, 0.0, []
    last = out_dir / "last.pt"
    if resume and last.is_file():
        payload = torch.load(last, map_location="cpu", weights_only=False)
        diffs = _config_diff(without_budget(payload["config"]), without_budget(to_dict(cfg)))
        if diffs:
            raise ValueError(f"{last} was trained with another config; delete it or pass --no-resume:\n  "
                             + "\n  ".join(diffs))
        net.load_state_dict({k: v.to(device) for k, v in payload["model"].items()})
        optimizer.load_state_dict(payload["optimizer"])
        m = payload["meta"]
        step, epoch, spent_s, log_rows = m["step"], m["epoch"], m["train_s"], m["log"]
        rng.bit_generator.state = m["rng_state"]
        gen.set_state(torch.tensor(m["torch_rng_state"], dtype=torch.uint8))
        print(f"resuming {name} at step {step} (epoch {epoch}, {spent_s / 60:.1f} min trained)")
    budget_s = cfg.train.max_minutes * 60
    meta_base = {"family": family, "dataset_key": ds.meta["key"], "train_frames": int(len(ds.indices("train"))),
                 "world_size": world, "threads": torch.get_num_threads()}

    def snapshot() -> dict:
        return {**meta_base, "step": step, "epoch": epoch, "train_s": spent_s, "log": log_rows,
                "rng_state": rng.bit_generator.state, "torch_rng_state": gen.get_state().tolist()}

    order, pos = rng.permutation(train_idx), 0
    bar = tqdm(total=cfg.train.max_steps, initial=step, desc=f"train {name}", disable=not progress or rank != 0)
    recent, start = [], time.perf_counter() - spent_s
    def keep_going() -> bool:
        go = step < cfg.train.max_steps and spent_s < budget_s
        if world > 1:  # every rank stops on the same step (rank 0's clock), or DDP's allreduce hangs
            flag = torch.tensor([float(go)])
            torch.distributed.broadcast(flag, src=0)
            go = bool(flag.item())
        return go

    while keep_going():
        if pos >= len(order):
            order, pos, epoch = rng.permutation(train_idx), 0, epoch + 1
        i = int(order[pos])
        pos += 1
        for group in optimizer.param_groups:
            group["lr"] = lr_at(epoch, cfg)
        n = input_density(cfg, rng)
        draw = lambda p: p if len(p) <= n else p[rng.choice(len(p), n, replace=False)]  # noqa: E731
        recon.net.train()
        loss = recon.loss([draw(inputs[i])], [draw(inputs[-i - 1])], [ds.gt[i]], gen)
        optimizer.zero_grad()
        with sparse.single_thread():
            loss.backward()
        optimizer.step()
        step += 1
        spent_s = time.perf_counter() - start
        recent.append(loss.item())
        bar.update(1)
        if step % cfg.train.log_every_steps == 0:
            log_rows.append({"step": step, "epoch": epoch, "lr": lr_at(epoch, cfg),
                             "loss": float(np.mean(recent)), "elapsed_s": round(spent_s, 1)})
            bar.set_postfix(loss=f"{np.mean(recent):.3f}", lr=f"{lr_at(epoch, cfg):.0e}")
            recent = []
        if rank == 0 and step % cfg.train.checkpoint_every_steps == 0:
            recon.net = net
            save_checkpoint(last, recon, cfg, snapshot(), optimizer)
            if world > 1:
                recon.net = ddp(net)
    bar.close()
    recon.net = net
    if rank != 0:
        return last
    save_checkpoint(last, recon, cfg, snapshot(), optimizer)
    write_log(out_dir / "log.csv", log_rows)
    final = export_dir / f"{name}.pt"
    meta = {k: v for k, v in snapshot().items() if k not in ("rng_state", "torch_rng_state")}
    save_checkpoint(final, recon, cfg, meta, half=True)
    (export_dir / f"{name}.json").write_text(json.dumps(
        {"config": to_dict(cfg), "meta": meta, "code_version": code_version(),
         "parameters": model.count_parameters(net)}, indent=1) + "\n")
    print(f"trained {name}: {step} steps, {epoch + 1} epochs, {spent_s / 60:.1f} min; exported {final}")
    return final


def shipped_checkpoint(family: str, variant: str, preset: str = "full", tag: str = "") -> Path:
    """The path of a shipped checkpoint (which may not exist yet: :func:`load_checkpoint` says so)."""
    return paths.CHECKPOINTS_DIR / (f"{family}_{variant}_{preset}" + (f"_{tag}" if tag else "") + ".pt")


def checkpoint_meta(path: Path) -> dict:
    """What a shipped checkpoint's JSON sidecar says: ``{"file", "steps", "train_min", "config", ...}``."""
    side = Path(path).with_suffix(".json")
    if not side.is_file():
        raise FileNotFoundError(f"no {side.name} beside {Path(path).name}; train the checkpoint with "
                                f"`python -m studyutils train` (scripts/train_checkpoints.sh lists every run)")
    info = json.loads(side.read_text())
    meta = info["meta"]
    return {"file": Path(path).name, "steps": int(meta["step"]), "train_min": round(meta["train_s"] / 60, 1),
            "dataset_key": meta.get("dataset_key"), "config": info["config"], "parameters": info.get("parameters")}


def reconstruct_survey(recon: pipeline.Reconstructor, frames: list[np.ndarray], poses: np.ndarray,
                       seed: int = 0, steps: int | None = None, guidance: float | None = None,
                       progress: bool = False, points: int | None = None) -> list[np.ndarray]:
    """Reconstruct every frame of a sequence, each with its predecessor as X_{i-1}.

    ``frames``: list of (M_i, 3) arrays in their sensor coordinates, of any size; ``poses``
    (F, 4, 4) sensor-to-world. Every gated point of a frame conditions it. Returns a list of
    (points, 3) arrays in the same coordinates (default r x N of the checkpoint's preset).
    """
    from tqdm.auto import tqdm

    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (len(frames), 4, 4):
        raise ValueError(f"poses must be ({len(frames)}, 4, 4), got {poses.shape}")
    out = []
    for i in tqdm(range(len(frames)), desc="reconstruct", disable=not progress):
        cond = recon.prepare(np.asarray(frames[i], np.float64))
        j = max(i - 1, 0)
        rel = np.linalg.inv(poses[i]) @ poses[j]
        prev_pts = np.asarray(frames[j], np.float64) @ rel[:3, :3].T + rel[:3, 3]
        prev = recon.prepare(prev_pts)
        out.append(recon.reconstruct(cond, prev, steps, guidance, torch_generator(seed, f"reconstruct/{i}/noise"),
                                     points=points))
    return out


def with_variant(cfg: StudyConfig, variant: str) -> StudyConfig:
    """The same study config with another model variant."""
    return replace(cfg, model=replace(cfg.model, variant=variant))
