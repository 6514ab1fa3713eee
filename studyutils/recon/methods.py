"""Every reconstruction method behind one call, with per-frame results cached on disk.

``reconstruct_frames(method, ds, indices, cfg)`` returns, for each frame index, r x N points in
that frame's sensor coordinates. Methods:

* ``raw``        the input frame itself (N points, not gated): the reference "do nothing";
* ``gated``      the outlier-gated input itself: what every method starts from, and what a
  reconstruction must beat (docs/decisions.md, "The gated input as yardstick");
* ``mid_i_raw``  Mid-I on the raw (ungated) input;
* ``mid_i``      Mid-I on the outlier-gated input (the baseline to beat; docs/model.md,
  "Outlier gate");
* ``gp``         the sparse GP on the gated input;
* ``x_t``        the local diffusion's starting point x_T (gated input spread to r x N + N(0, 1 m^2)):
  not a paper method, the yardstick of what the reverse process adds;
* ``lidiff``, ``ours``, ``ours_s``, ``ours_t``, ``pudm``, ``ours_paper``: a trained checkpoint
  (``data/checkpoints/<train_family>_<method>_<preset>[_<tag>].pt``), X_{i-1} from the survey.
  ``ours`` is the study's model: the paper's attention plus its ``past_frames`` K past frames in
  the condition (temporal context, :mod:`studyutils.recon.context`; docs/temporal_context.md),
  fed them by default; ``ours_paper`` the same network with the paper's attention alone (no past
  frames in the condition), trained as the paper describes;
* ``gradpu``, ``pointr``: the trained upsampling baselines (:mod:`studyutils.recon.upsamplers`) on
  the gated input;
* ``gt_clean``   the floor: r x N samples of the true surface over the frame's footprint (not a
  method: the score of a perfect reconstruction of that size against the stitched ground truth).

``density`` sets the input of every method ("any density in"): ``None`` the dataset's
frame (N returns), an int n a seeded random thinning of that frame to n returns, ``"ping"`` the
whole ping (:mod:`studyutils.sim.pings`). X_{i-1} gets the same treatment.

Results are cached in ``<cache>/recon/`` under a key of the method, the dataset key, the frame
indices, the seed, the sampling settings, the checkpoint file's sha256 and the model code's
version (or the baselines' code), so notebooks that need the same reconstructions share them and
any code change recomputes them. The points are rounded to float32 (what the cache holds) whether
they were computed or read, so a score does not depend on which notebook computed them first.
"""

from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path

import numpy as np

from studyutils.io.clouds import load_clouds, save_clouds
from studyutils.recon import baselines, context, gate, metrics, upsamplers
from studyutils.recon.checkpoint import checkpoint_past_frames, checkpoint_sampler, code_version, load_checkpoint
from studyutils.sim.dataset import in_aperture, sonar_config
from studyutils.sim.pings import survey_pings
from studyutils.study import paths
from studyutils.study.config import UPSAMPLERS, VARIANTS, SamplingConfig, StudyConfig
from studyutils.study.seeding import stream

BASELINES = ("raw", "gated", "mid_i_raw", "mid_i", "gp", "x_t", "gt_clean")
DIFFUSION = VARIANTS + ("ours_paper",)
LEARNED = DIFFUSION + UPSAMPLERS
METHODS = BASELINES + LEARNED
LABELS = {"raw": "raw input", "gated": "gated input", "mid_i_raw": "Mid-I (raw input)", "mid_i": "Mid-I", "gp": "GP", "x_t": "x_T (start)",
          "lidiff": "LiDiff", "ours_s": "Ours-S", "ours_t": "Ours-T", "ours": "Ours", "ours_paper": "Ours (paper)", "pudm": "PUDM",
          "gradpu": "Grad-PU", "pointr": "PoinTr", "gt_clean": "true surface (floor)"}


def _file_sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def checkpoint_path(method: str, cfg: StudyConfig, train_family: str, tag: str = "") -> Path:
    return paths.CHECKPOINTS_DIR / (f"{train_family}_{method}_{cfg.preset}" + (f"_{tag}" if tag else "") + ".pt")


def available(method: str, cfg: StudyConfig, train_family: str = "ur", tag: str = "") -> bool:
    """Whether ``method`` can run: baselines always, learned ones when their checkpoint exists."""
    return method in BASELINES or checkpoint_path(method, cfg, train_family, tag).is_file()


def default_past(method: str, cfg: StudyConfig, train_family: str = "ur", tag: str = "") -> int:
    """The number of past frames ``method`` is fed when the caller does not say: a diffusion
    checkpoint's ``model.past_frames`` (the K it was trained with), 0 for every other method."""
    if method not in DIFFUSION:
        return 0
    return checkpoint_past_frames(checkpoint_path(method, cfg, train_family, tag))


@functools.lru_cache(maxsize=4)
def _loaded(path: str, mtime_ns: int):
    return load_checkpoint(path)[0]


def diffusion_model(method: str, cfg: StudyConfig, train_family: str = "ur", tag: str = "", fresh: bool = False):
    """The Reconstructor of a diffusion ``method``'s shipped checkpoint: loaded once per process
    and shared (again if the file changes), or a private copy with ``fresh`` (for a caller that
    changes it, e.g. switching an attention off); the clear error of
    :func:`~studyutils.recon.checkpoint.load_checkpoint` when there is no such file."""
    ckpt = checkpoint_path(method, cfg, train_family, tag)
    if fresh or not ckpt.is_file():
        return load_checkpoint(ckpt)[0]
    return _loaded(str(ckpt), ckpt.stat().st_mtime_ns)


def sampling_for(method: str, cfg: StudyConfig, train_family: str = "ur", tag: str = "",
                 sampling: SamplingConfig | None = None, **asked) -> SamplingConfig:
    """The sampling setting a run of ``method`` uses (:meth:`SamplingConfig.resolve`): ``sampling``
    if given, else ``cfg``'s (the preset's) under what the method's checkpoint fixes (a distilled
    sampler's steps and guidance); ``asked`` (SamplingConfig field names; None: not asked) on top."""
    ckpt = checkpoint_path(method, cfg, train_family, tag)
    fixed = checkpoint_sampler(ckpt) if method in DIFFUSION and ckpt.is_file() and sampling is None else {}
    return SamplingConfig.resolve(sampling or cfg.model, fixed, **asked)


ATTENTIONS = ("spatial", "temporal")
"""The attention modules :func:`reconstruct_frames` can switch off in a trained model (``ablate``)."""


def cache_key(method, ds, indices, cfg, train_family, seed, sampling: SamplingConfig, tag="", density=None,
              extra: dict | None = None, ablate: tuple = (), past: int = 0, control: str = "past",
              holes: str | None = None) -> str:
    """The cache key of ``method``'s reconstructions of frames ``indices`` (``sampling`` resolved,
    :func:`sampling_for`); ``extra``: further parts for a derived cache (e.g. the S-run spread of
    :func:`studyutils.nav.mapstats.spread_frames`)."""
    parts = {"method": method, "dataset": ds.meta["key"], "indices": [int(i) for i in indices], "seed": seed,
             "n": cfg.data.points_per_frame, "r": cfg.data.gt_ratio, "gate": cfg.model.gate_m}
    if density is not None:
        parts["density"] = density
    if past:
        parts.update(past=int(past), control=control)
    if holes:
        parts["holes"] = holes
    if past or holes:
        parts["context_code"] = _file_sha(Path(context.__file__))
    if method in DIFFUSION:
        parts.update(ckpt=_file_sha(checkpoint_path(method, cfg, train_family, tag)), **sampling.key(),
                     code=code_version())
        if ablate:
            parts["ablate"] = sorted(ablate)
    elif method in UPSAMPLERS:
        parts.update(ckpt=_file_sha(checkpoint_path(method, cfg, train_family)), code=upsamplers.code_version())
    else:
        parts.update(code=_file_sha(Path(baselines.__file__)) + _file_sha(Path(gate.__file__)))
        if method == "x_t":
            parts["start"] = sampling.start
    if extra:
        parts.update(extra)
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def _frame_at(ds, k: int, cfg: StudyConfig, density, seed: int) -> np.ndarray:
    """Frame ``k``'s returns (its own sensor coordinates) at ``density`` (see the module doc):
    every frame is thinned by its own seeded draw, so a frame is the same as current or as past."""
    if density is None:
        return ds.points[k].astype(np.float64)
    if density == "ping":
        return np.asarray(survey_pings(cfg, ds.meta["family"])[k], dtype=np.float64)
    if isinstance(density, (int, np.integer)) and not isinstance(density, bool) and density > 0:
        pts = ds.points[k].astype(np.float64)
        if len(pts) <= density:
            return pts
        return pts[stream(seed, f"methods/density/{int(density)}/{k}").choice(len(pts), int(density), replace=False)]
    raise ValueError(f"density must be None, a positive int or 'ping', got {density!r}")


def input_frames(ds, i: int, cfg: StudyConfig, density=None, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """X_i and X_{i-1} (in frame i's coordinates) of frame ``i`` at ``density`` (see the module doc)."""
    j = max(int(i) - 1, 0)
    cur, prev = _frame_at(ds, int(i), cfg, density, seed), _frame_at(ds, j, cfg, density, seed)
    return cur, ds.past_in_frame(int(i), 1, prev).astype(np.float64)


def context_frames(ds, i: int, cfg: StudyConfig, past: int, density=None, seed: int = 0, control: str = "past",
                   current: np.ndarray | None = None) -> list[np.ndarray]:
    """The ``past`` frames before frame ``i`` in its coordinates, cropped to its footprint
    (:mod:`studyutils.recon.context`): list of (M_k, 3), nearest first; fewer near the start of
    the survey (frame i has i predecessors), as a vehicle has them.

    ``control`` (:data:`~studyutils.recon.context.CONTROLS`): ``past`` the frames i-1 .. i-k;
    ``current`` the current frame (``current``, default X_i) k times; ``elsewhere`` the frames half
    a survey away, moved by the same relative odometry as i-1 .. i-k (another seabed).
    """
    if control not in context.CONTROLS:
        raise ValueError(f"unknown context control {control!r}; choose one of {', '.join(context.CONTROLS)}")
    if isinstance(past, bool) or not isinstance(past, (int, np.integer)) or past < 0:
        raise ValueError(f"past must be an integer >= 0, got {past!r}")
    if control == "current":
        cur = _frame_at(ds, int(i), cfg, density, seed) if current is None else current
        return [np.asarray(cur, dtype=np.float64)] * int(past)
    sonar_cfg = sonar_config(cfg.data)
    out = []
    for k in range(1, min(int(past), int(i)) + 1):
        j = int(i) - k
        src = (j + len(ds) // 2) % len(ds) if control == "elsewhere" else j
        pts = ds.past_in_frame(int(i), k, _frame_at(ds, src, cfg, density, seed)).astype(np.float64)
        out.append(pts[in_aperture(pts, sonar_cfg)])
    return out


def reconstruct_frames(method: str, ds, indices, cfg: StudyConfig, train_family: str = "ur", seed: int = 0,
                       steps: int | None = None, guidance: float | None = None, progress: bool = False,
                       cache: bool = True, tag: str = "", density=None, start: str | None = None,
                       merge: str | None = None, ablate: tuple = (), past: int | None = None,
                       control: str = "past", holes: str | None = None,
                       sampling: SamplingConfig | None = None, candidates: float | None = None) -> list[np.ndarray]:
    """Reconstructions of frames ``indices`` of dataset ``ds`` by ``method``: list of (rN, 3).

    ``tag`` picks a diffusion checkpoint trained with overridden settings (e.g. ``sweep_depth2``);
    the sampling setting is :func:`sampling_for`'s: ``sampling`` (default the preset's, or the
    steps, guidance and candidates a distilled checkpoint fixes, e.g. ``tag="distilled"``) with
    ``steps``, ``guidance``, ``start``, ``merge`` and ``candidates`` on top where given; it applies
    to the diffusion methods only (``start`` also to ``x_t``);
    ``density`` picks the input (module doc). The output has r x N points whatever the input
    size (``raw`` returns the input itself). ``ablate`` (diffusion methods): attention modules of
    :data:`ATTENTIONS` switched off in the trained model at test time (the module skipped: its
    input passes on unchanged), to measure what the trained attention contributes.

    ``past`` (temporal context, :mod:`studyutils.recon.context`): the k past frames, in frame i's
    coordinates and cropped to its footprint, join every method's input (for a model trained
    without them, and for GP, this is the oracle of what the past frames hold); default
    (``None``): :func:`default_past`, the K a diffusion checkpoint was trained with, else 0; ``control``
    replaces them (:func:`context_frames`). ``holes``: a beam-sector pattern of
    :data:`~studyutils.recon.context.HOLES` removed from the current frame only.
    """
    from tqdm.auto import tqdm

    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    indices = [int(i) for i in indices]
    ckpt = checkpoint_path(method, cfg, train_family, tag)
    sampling = sampling_for(method, cfg, train_family, tag, sampling, sample_steps=steps, guidance=guidance,
                            start=start, merge=merge, candidates=candidates)
    if tag and method not in DIFFUSION:
        raise ValueError(f"tag {tag!r} applies to the diffusion methods only, not {method!r}")
    ablate = tuple(sorted(set(ablate)))
    if ablate and method not in DIFFUSION:
        raise ValueError(f"ablate applies to the diffusion methods only, not {method!r}")
    if set(ablate) - set(ATTENTIONS):
        raise ValueError(f"unknown attention(s) {sorted(set(ablate) - set(ATTENTIONS))}; choose from {ATTENTIONS}")
    if method in LEARNED and not ckpt.is_file():
        (upsamplers.load if method in UPSAMPLERS else load_checkpoint)(ckpt)  # the clear "no checkpoint" error
    past = default_past(method, cfg, train_family, tag) if past is None else past
    if method == "gt_clean":
        return [ds.gt_clean[i].astype(np.float64) for i in indices]
    key = cache_key(method, ds, indices, cfg, train_family, seed, sampling, tag, density,
                    ablate=ablate, past=past, control=control, holes=holes)
    path = paths.cache_dir() / "recon" / f"{method}{'_' + tag if tag else ''}{'_no_' + '_'.join(ablate) if ablate else ''}_{key}.npz"
    if cache and path.is_file():
        return load_clouds(path, "points")[0]
    recon = net = None
    if method in DIFFUSION:  # loaded only when something has to be reconstructed
        # any density in: the output size is this preset's m; a private copy to switch attention off
        recon = diffusion_model(method, cfg, train_family, tag, fresh=bool(ablate))
        for name in ablate:
            if getattr(recon.net, name) is None:
                raise ValueError(f"{method} has no {name} attention to switch off")
            setattr(recon.net, name, None)
    elif method in UPSAMPLERS:
        net, _, _ = upsamplers.load(ckpt, expect=cfg)
    # rounded to float32, as the cache holds them (and read back as float64): a notebook scores the
    # same points whether it computed them or another notebook did
    out = [_reconstruct_one(method, ds, i, cfg, recon, net, density, seed, sampling, past, control, holes)
           .astype(np.float32) for i in tqdm(indices, desc=f"{LABELS[method]}", disable=not progress)]
    if cache:
        save_clouds(path, points=out)
    return [o.astype(np.float64) for o in out]


def model_inputs(ds, i: int, cfg: StudyConfig, density=None, seed: int = 0, past: int = 0, control: str = "past",
                 holes: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """What every method of frame ``i`` starts from: (X_i joined with its ``past`` context
    frames, X_{i-1} for the paper's temporal attention), both in frame i's coordinates, ungated.
    ``holes`` removes beam sectors from X_i alone; ``control`` as :func:`context_frames`
    (``current``: X_{i-1} is X_i too; ``elsewhere``: X_{i-1} is the first context frame)."""
    frame, prev_frame = input_frames(ds, i, cfg, density, seed)
    if holes:
        frame = context.drop_sectors(frame, holes)
    if not past:
        return frame, prev_frame
    ctx = context_frames(ds, i, cfg, past, density, seed, control, current=frame)
    if control == "current":
        prev_frame = frame
    elif control == "elsewhere" and ctx:
        prev_frame = ctx[0]
    return context.union(frame, ctx), prev_frame


def reconstruct_inputs(method: str, frame: np.ndarray, prev_frame: np.ndarray | None, cfg: StudyConfig, *,
                       model=None, sampling: SamplingConfig | None = None, rng=None, generator=None,
                       points: int | None = None) -> np.ndarray:
    """One frame by ``method`` from its arrays: the one per-frame path of every harness (a
    dataset's frames, :func:`reconstruct_frames` and :func:`validation_score`; the closed loop,
    :func:`studyutils.nav.closed_loop.frame_reconstructor`; a real survey's frames in the
    notebooks).

    ``frame`` (M, 3): X_i as the method starts from it, ungated, its context frames already joined
    (:func:`model_inputs`); ``prev_frame``: X_{i-1} in frame i's coordinates (ungated; None or
    fewer than 3 points: the frame stands in). ``model``: the Reconstructor of a diffusion method
    (sampled with ``sampling``, default its own, and ``generator``), the network of an upsampler
    or, for ``gp``, a :class:`~studyutils.recon.baselines.OnlineGP` (a stream of frames; default:
    every frame fit afresh);
    ``rng`` (numpy) draws the baselines' randomness. Returns (points, 3), default r x N (``raw``
    and ``gated`` return their input).
    """
    m = int(points or cfg.data.points_out)
    if method == "raw":
        return frame
    if method == "mid_i_raw":
        return baselines.mid_interpolation(frame, m, rng)
    if method in DIFFUSION:
        if model is None:
            raise ValueError(f"{method} needs its model (diffusion_model(...))")
        cond = model.prepare(frame)
        prev = model.prepare(prev_frame) if prev_frame is not None and len(prev_frame) > 2 else cond
        return model.reconstruct(cond, prev, sampling, generator, points=m)
    kept = frame[gate.outlier_gate(frame, cfg.model.gate_m)]
    if method in UPSAMPLERS:
        if model is None:
            raise ValueError(f"{method} needs its network (upsamplers.load(...))")
        return upsamplers.reconstruct(model, kept, m)
    if method == "gated":
        return kept
    start = (sampling or SamplingConfig.of(cfg.model)).start
    fn = {"mid_i": baselines.mid_interpolation, "gp": model or baselines.gp_reconstruction,
          "x_t": lambda k, n_out, g: baselines.diffusion_start(k, n_out, g, weighting=start)}.get(method)
    if fn is None:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    return fn(kept, m, rng)


def _reconstruct_one(method: str, ds, i: int, cfg: StudyConfig, recon, net, density, seed: int,
                     sampling: SamplingConfig, past: int = 0, control: str = "past",
                     holes: str | None = None) -> np.ndarray:
    """Frame ``i`` of ``ds`` by ``method`` (:func:`reconstruct_inputs` on :func:`model_inputs`),
    its randomness from the stream ``methods/<method>/<i>`` of ``seed``: ``recon`` a diffusion
    model's Reconstructor, ``net`` an upsampler (both None for the other methods)."""
    import torch

    rng = stream(seed, f"methods/{method}/{i}")
    frame, prev_frame = model_inputs(ds, i, cfg, density, seed, past, control, holes)
    gen = torch.Generator().manual_seed(int(rng.integers(2**62))) if recon is not None else None
    return reconstruct_inputs(method, frame, prev_frame, cfg, model=recon if recon is not None else net,
                              sampling=sampling, rng=rng, generator=gen)


def validation_frames(ds, count: int) -> np.ndarray:
    """``count`` validation frames of ``ds``, evenly spaced over the split (all of them if fewer)."""
    idx = ds.indices("val")
    if len(idx) == 0:
        raise ValueError(f"{ds.meta['family']}: the validation split is empty")
    return idx[np.unique(np.linspace(0, len(idx) - 1, min(count, len(idx))).round().astype(int))]


def validation_score(method: str, model, ds, indices, cfg: StudyConfig, seed: int = 0) -> float:
    """Mean CD (paper eq. 11, against the stitched GT) of a model in memory on frames ``indices``:
    the training loop's validation score (:mod:`studyutils.recon.loop`). ``model``: the
    Reconstructor of a diffusion ``method`` or the network of an upsampler; the preset's sampling
    settings, at ``cfg.train.validate_density`` with the model's ``past_frames`` context frames;
    nothing cached. The model is left in train mode."""
    if method not in LEARNED:
        raise ValueError(f"validation_score scores a learned method ({', '.join(LEARNED)}), not {method!r}")
    recon, net = (model, None) if method in DIFFUSION else (None, model)
    module = recon.net if recon is not None else net
    module.eval()
    past = recon.cfg.past_frames if recon is not None else 0
    density = cfg.train.validate_density or None
    try:
        cds = [metrics.evaluate(_reconstruct_one(method, ds, int(i), cfg, recon, net, density, seed,
                                                 SamplingConfig.of(cfg.model), past),
                                ds.gt[int(i)])["cd_m"]
               for i in indices]
    finally:
        module.train()
    return float(np.mean(cds))


def evaluate(method: str, ds, indices, cfg: StudyConfig, against: str = "gt", **kwargs) -> dict:
    """Per-frame CD (paper eq. 11) and F-score of ``method`` on frames ``indices``, with mean and std.

    ``against``: ``gt`` (the stitched ground truth, as the paper) or ``gt_clean`` (the true surface).
    Returns ``{"frames": [...], "cd_m": [...], "fscore": [...], ..., "cd_mean", "cd_std", "fscore_mean"}``.
    """
    recs = reconstruct_frames(method, ds, indices, cfg, **kwargs)
    rows = [metrics.evaluate(r, getattr(ds, against)[i]) for r, i in zip(recs, indices)]
    out = {"method": method, "frames": [int(i) for i in indices]}
    for key in rows[0]:
        out[key] = [float(r[key]) for r in rows]
    out["cd_mean"], out["cd_std"] = float(np.mean(out["cd_m"])), float(np.std(out["cd_m"]))
    out["fscore_mean"], out["fscore_std"] = float(np.mean(out["fscore"])), float(np.std(out["fscore"]))
    return out
