"""Frame-by-frame reconstruction of a whole survey with a trained diffusion model.

Each frame i is densified with its predecessor as X_{i-1} (the first frame is its own
predecessor), the predecessor moved into frame i's sensor coordinates by the two poses, and, for
a model trained with temporal context (``past_frames`` K > 0), with its K predecessors joined to
its condition, moved and cropped to its footprint (:func:`studyutils.recon.context.condition`)::

    for dense in iter_survey(recon, frames, poses, seed=0):   # one output per frame, as it comes
        ...
    outputs = reconstruct_survey(recon, frames, poses)        # the same, as a list

:func:`iter_survey` reads frames and poses one at a time and holds only the previous frame, so a
long survey streams from disk (the K previous frames for a context model); frame i's noise is the stream ``reconstruct/<i>/noise`` of
``seed`` whatever the frames around it, so a frame's output does not depend on how the survey is
consumed.

With ``samples=S > 1`` each frame is reconstructed S times (runs of
:func:`studyutils.recon.uncertainty.sample_runs`; run 0 is the stream above, so the points are
the single-sample output bit for bit) and each output is ``(points, variance)``: the points of
run 0 and the variance (M,) of their world depth across the runs (m^2, see
:meth:`~studyutils.recon.uncertainty.PointUncertainty.vertical_variance`).
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from studyutils.recon import context, pipeline
from studyutils.recon.checkpoint import load_checkpoint
from studyutils.recon.uncertainty import check_samples, run_generators, sample_runs
from studyutils.study import geometry
from studyutils.study.config import SamplingConfig
from studyutils.study.seeding import torch_generator


def iter_survey(recon: pipeline.Reconstructor, frames: Iterable[np.ndarray], poses: Iterable[np.ndarray],
                seed: int = 0, sampling: SamplingConfig | None = None,
                points: int | None = None, *, progress: bool = False, total: int | None = None,
                first: int = 0, previous=None, samples: int = 1,
                past: int | None = None) -> Iterator[np.ndarray | tuple[np.ndarray, np.ndarray]]:
    """Reconstruct the frames of a sequence one by one, each with its predecessor as X_{i-1}
    and its ``past`` predecessors in its condition.

    Parameters
    ----------
    recon : the trained model (:func:`studyutils.recon.checkpoint.load_checkpoint`).
    frames : iterable of (M_i, 3) arrays in their sensor coordinates (m), of any size; every gated
        point of a frame conditions it. Consumed one at a time, in step with ``poses``.
    poses : iterable of (4, 4) sensor-to-world transforms, one per frame.
    seed : frame i draws its noise from ``torch_generator(seed, f"reconstruct/{i}/noise")``.
    sampling : the sampling setting (default ``recon.sampling``, the checkpoint's).
    points : output points per frame (default r x N of the checkpoint's preset).
    progress, total : a progress bar, of ``total`` frames when known.
    first, previous : the index in the survey of the first frame given, and the frames before
        it: one ``(frame, pose)`` tuple or a list of them, oldest first (a part of a longer survey, as
        :func:`reconstruct_parallel` hands out): the outputs equal those of the whole survey.
    samples : reverse runs per frame (S); for S > 1 run s > 0 draws from the stream
        ``reconstruct/<i>/noise/run<s>``.
    past : how many previous frames join each condition (default the checkpoint's
        ``past_frames``; 0 for the paper's model, which sees X_{i-1} through its attention only).

    Yields
    ------
    (points, 3) array per frame, in that frame's sensor coordinates, as soon as it is ready;
    for ``samples > 1`` a tuple of that array and its (points,) world-depth variance (m^2).
    Raises ValueError for a pose that is not 4 x 4, when frames and poses differ in number, or
    for ``samples < 1``.
    """
    samples = check_samples(samples)  # refused before any frame is read
    from tqdm.auto import tqdm

    past = recon.cfg.past_frames if past is None else int(past)
    if past < 0:
        raise ValueError(f"past must be an integer >= 0, got {past}")
    bar = tqdm(total=total, desc="reconstruct", disable=not progress)
    frames, poses = iter(frames), iter(poses)
    history: deque = deque(maxlen=max(past, 1))  # (frame, pose) of frames i - 1, i - 2, ..., oldest first
    if previous is not None:
        if isinstance(previous, tuple):
            previous = [previous]  # one (frame, pose)
        for f, p in previous:
            history.append((np.asarray(f, np.float64), np.asarray(p, np.float64)))
    i = int(first)
    try:
        while True:
            frame = next(frames, None)
            pose = next(poses, None)
            if frame is None or pose is None:
                if frame is not None or pose is not None:
                    short = "poses" if frame is not None else "frames"
                    raise ValueError(f"frames and poses differ in number: the {short} end after {i - first}")
                return
            pose = np.asarray(pose, dtype=np.float64)
            if pose.shape != (4, 4):
                raise ValueError(f"pose {i} must be (4, 4), got {pose.shape}")
            frame = np.asarray(frame, np.float64)
            prev_frame, prev_pose = history[-1] if history else (frame, pose)
            cond = recon.prepare(context.condition(frame, pose, list(history)[::-1][:past]) if past else frame)
            # frame i-1's sensor coordinates -> frame i's
            prev = recon.prepare(geometry.to_world(prev_frame, geometry.relative(pose, prev_pose)))
            name = f"reconstruct/{i}/noise"
            if samples == 1:
                out = recon.reconstruct(cond, prev, sampling, torch_generator(seed, name), points=points)
            else:
                unc = sample_runs(recon, cond, prev, run_generators(seed, name, samples), sampling, points)
                out = (unc.first, unc.vertical_variance(pose[:3, :3]))
            history.append((frame, pose))
            bar.update(1)
            i += 1
            yield out
    finally:
        bar.close()


def reconstruct_survey(recon: pipeline.Reconstructor, frames: list[np.ndarray], poses: np.ndarray,
                       seed: int = 0, sampling: SamplingConfig | None = None,
                       progress: bool = False, points: int | None = None) -> list[np.ndarray]:
    """Reconstruct every frame of a sequence, each with its predecessor as X_{i-1}.

    ``frames``: list of (M_i, 3) arrays in their sensor coordinates, of any size; ``poses``
    (F, 4, 4) sensor-to-world. Every gated point of a frame conditions it. Returns a list of
    (points, 3) arrays in the same coordinates (default r x N of the checkpoint's preset): the
    outputs of :func:`iter_survey`.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (len(frames), 4, 4):
        raise ValueError(f"poses must be ({len(frames)}, 4, 4), got {poses.shape}")
    return list(iter_survey(recon, frames, poses, seed, sampling, points, progress=progress,
                            total=len(frames)))


def _worker(job: dict) -> list[np.ndarray]:
    """One process of :func:`reconstruct_parallel`: load the checkpoint, reconstruct its frames."""
    import torch

    torch.set_num_threads(1)
    recon, _, _ = load_checkpoint(job["checkpoint"], device="cpu")
    return list(iter_survey(recon, job["frames"], job["poses"], job["seed"], job["sampling"], job["points"], first=job["first"], previous=job["previous"], samples=job["samples"]))


def reconstruct_parallel(checkpoint, frames: list[np.ndarray], poses: np.ndarray, workers: int = 2,
                         seed: int = 0, sampling: SamplingConfig | None = None,
                         points: int | None = None, progress: bool = False, samples: int = 1) -> list:
    """:func:`reconstruct_survey` in ``workers`` processes (one torch thread each).

    The survey is cut into ``workers`` runs of consecutive frames; each process loads the
    checkpoint and reconstructs its run, given the frames before it (X_{i-1} and the past
    frames of a context model, up to 16) and its index offset, so the output equals the one-process output exactly (frame i's noise is the stream
    ``reconstruct/<i>/noise`` of ``seed``); ``samples`` as for :func:`iter_survey`.
    """
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from tqdm.auto import tqdm

    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (len(frames), 4, 4):
        raise ValueError(f"poses must be ({len(frames)}, 4, 4), got {poses.shape}")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    samples = check_samples(samples)
    cuts = np.linspace(0, len(frames), min(workers, len(frames)) + 1).round().astype(int)
    jobs = [{"checkpoint": str(checkpoint), "frames": frames[a:b], "poses": poses[a:b], "seed": seed,
             "sampling": sampling, "points": points, "first": int(a), "samples": samples,
             "previous": [(frames[j], poses[j]) for j in range(max(a - 16, 0), a)] or None}
            for a, b in zip(cuts[:-1], cuts[1:])]
    out: list[np.ndarray] = []
    with ProcessPoolExecutor(len(jobs), mp_context=mp.get_context("spawn")) as pool:
        for part in tqdm(pool.map(_worker, jobs), total=len(jobs), desc="reconstruct (runs)", disable=not progress):
            out += part
    return out


@dataclass
class SurveyOutput:
    """What :func:`reconstruct_stream` returns: one entry per frame, in order."""

    points: list[np.ndarray]
    """(points, 3) per frame, in that frame's coordinates."""
    poses: np.ndarray
    """(F, 4, 4) frame-to-world."""
    times_s: np.ndarray
    """(F,) the frames' times as the source gave them (NaN where none)."""
    variances: list[np.ndarray] | None
    """(points,) world-depth variance per frame for ``samples > 1``, else None."""
    points_in: int
    """Input points over all frames."""


def reconstruct_stream(recon: pipeline.Reconstructor, items: Iterable[tuple[np.ndarray, np.ndarray, float]],
                       *, checkpoint=None, workers: int = 1, total: int | None = None, seed: int = 0,
                       sampling: SamplingConfig | None = None, points: int | None = None,
                       samples: int = 1, progress: bool = False) -> SurveyOutput:
    """Reconstruct the ``(points, pose, time_s)`` frames of a source (e.g.
    :meth:`studyutils.io.frames.FrameSource.frames`) in one process, streamed through
    :func:`iter_survey`, or in ``workers`` processes (:func:`reconstruct_parallel`, which loads
    ``checkpoint`` in each; the frames are then read first). The outputs are the same either way.
    """
    poses, times, n_in = [], [], 0

    def frames():
        nonlocal n_in
        for pts, pose, t in items:
            poses.append(pose)
            times.append(t)
            n_in += len(pts)
            yield pts, pose

    if workers > 1:
        if checkpoint is None:
            raise ValueError("workers > 1 needs the checkpoint's path (each process loads it)")
        listed = list(frames())
        out = reconstruct_parallel(checkpoint, [f for f, _ in listed], np.stack([p for _, p in listed]),
                                   workers=workers, seed=seed, sampling=sampling, points=points,
                                   progress=progress, samples=samples)
    else:
        a, b = itertools.tee(frames())  # iter_survey takes a frame, then its pose: tee holds at most one
        out = list(iter_survey(recon, (f for f, _ in a), (p for _, p in b), seed=seed, sampling=sampling,
                               points=points, progress=progress, total=total, samples=samples))
    variances = None
    if samples > 1:
        out, variances = [o for o, _ in out], [v for _, v in out]
    return SurveyOutput(out, np.stack(poses), np.array(times, dtype=np.float64), variances, n_in)
