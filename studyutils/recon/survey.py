"""Frame-by-frame reconstruction of a whole survey with a trained diffusion model.

Each frame i is densified with its predecessor as X_{i-1} (the first frame is its own
predecessor), the predecessor moved into frame i's sensor coordinates by the two poses::

    for dense in iter_survey(recon, frames, poses, seed=0):   # one output per frame, as it comes
        ...
    outputs = reconstruct_survey(recon, frames, poses)        # the same, as a list

:func:`iter_survey` reads frames and poses one at a time and holds only the previous frame, so a
long survey streams from disk; frame i's noise is the stream ``reconstruct/<i>/noise`` of
``seed`` whatever the frames around it, so a frame's output does not depend on how the survey is
consumed.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from studyutils.recon import pipeline
from studyutils.study.seeding import torch_generator


def iter_survey(recon: pipeline.Reconstructor, frames: Iterable[np.ndarray], poses: Iterable[np.ndarray],
                seed: int = 0, steps: int | None = None, guidance: float | None = None,
                points: int | None = None, *, progress: bool = False, total: int | None = None
                ) -> Iterator[np.ndarray]:
    """Reconstruct the frames of a sequence one by one, each with its predecessor as X_{i-1}.

    Parameters
    ----------
    recon : the trained model (:func:`studyutils.recon.train.load_checkpoint`).
    frames : iterable of (M_i, 3) arrays in their sensor coordinates (m), of any size; every gated
        point of a frame conditions it. Consumed one at a time, in step with ``poses``.
    poses : iterable of (4, 4) sensor-to-world transforms, one per frame.
    seed : frame i draws its noise from ``torch_generator(seed, f"reconstruct/{i}/noise")``.
    steps, guidance : solver steps and guidance weight (default: the checkpoint's).
    points : output points per frame (default r x N of the checkpoint's preset).
    progress, total : a progress bar, of ``total`` frames when known.

    Yields
    ------
    (points, 3) array per frame, in that frame's sensor coordinates, as soon as it is ready.
    Raises ValueError for a pose that is not 4 x 4 or when frames and poses differ in number.
    """
    from tqdm.auto import tqdm

    bar = tqdm(total=total, desc="reconstruct", disable=not progress)
    frames, poses = iter(frames), iter(poses)
    prev_frame = prev_pose = None  # (M_{i-1}, 3) and (4, 4) of frame i - 1
    i = 0
    try:
        while True:
            frame = next(frames, None)
            pose = next(poses, None)
            if frame is None or pose is None:
                if frame is not None or pose is not None:
                    short = "poses" if frame is not None else "frames"
                    raise ValueError(f"frames and poses differ in number: the {short} end after {i}")
                return
            pose = np.asarray(pose, dtype=np.float64)
            if pose.shape != (4, 4):
                raise ValueError(f"pose {i} must be (4, 4), got {pose.shape}")
            frame = np.asarray(frame, np.float64)
            if prev_frame is None:
                prev_frame, prev_pose = frame, pose
            cond = recon.prepare(frame)
            rel = np.linalg.inv(pose) @ prev_pose  # frame i-1's sensor coordinates -> frame i's
            prev = recon.prepare(prev_frame @ rel[:3, :3].T + rel[:3, 3])
            out = recon.reconstruct(cond, prev, steps, guidance, torch_generator(seed, f"reconstruct/{i}/noise"),
                                    points=points)
            prev_frame, prev_pose = frame, pose
            bar.update(1)
            i += 1
            yield out
    finally:
        bar.close()


def reconstruct_survey(recon: pipeline.Reconstructor, frames: list[np.ndarray], poses: np.ndarray,
                       seed: int = 0, steps: int | None = None, guidance: float | None = None,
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
    return list(iter_survey(recon, frames, poses, seed, steps, guidance, points, progress=progress,
                            total=len(frames)))
