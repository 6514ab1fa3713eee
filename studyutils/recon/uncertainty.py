"""Per-point uncertainty of a reconstruction from S reverse runs of the diffusion model.

The paper names the model's probabilistic nature as a strength and uses one sample per frame
(Sec. IV); this module turns the spread of several samples into a per-point variance the terrain
map can fuse (:meth:`studyutils.nav.ptm.TerrainMap.update` with ``variances``).

Correspondence. :meth:`~studyutils.recon.pipeline.Reconstructor.reconstruct` starts replica k
from the k-th point of :func:`studyutils.recon.gate.spread` (eq. 3), a deterministic function
of the prepared frame and the output size, and draws from its generator only the start noise
``u_T = sigma_T eps`` (the DPM-Solver++(2M) steps add none). Run s is one ``reconstruct`` call
with its own generator, so replica k of every run starts at the same point, and the S runs
differ only in their noise: point k of the output is the same replica in every run, and its
spread over the runs is that point's uncertainty::

    unc = sample_runs(recon, cond, prev, run_generators(seed, "reconstruct/0/noise", 8), steps=10)
    unc.mean               # (M, 3) mean over the runs
    unc.variance           # (M,)   variance of the sensor-frame depth z, m^2
    unc.vertical_variance(pose[:3, :3])   # (M,) variance of the world depth (map units)

With ``cfg.merge`` (the presets: ``"hull"``) the output's first K points are the measured ones, the
same in every run (zero spread: the map adds its sonar variance floor), and the generated points
that fill the gaps are chosen once, on run 0, so point k is still one replica in every run.

Run 0 uses the stream ``name`` itself, so ``samples[0]`` equals the single-sample output of
the same stream bit for bit (``reconstruct --samples S`` keeps its points and adds the
variance). The variance is the spread of one sample (unbiased, ddof = 1), not the variance of
the mean: it is the uncertainty of the points the survey writes.

Memory and time. The runs are sequential calls, each with the memory of one reconstruction
(the condition encoder plus the sampler on M points); the S outputs are held as (S, M, 3)
float64, 24 S M bytes (3.8 MB for S = 8, M = 20,000). A batched pass (S items in one
forward) would need the sampler's internals and S times the activations; on the CPU the
sparse convolutions cost about linearly in the points, so it would save only the S - 1 extra
condition-encoder passes (one per call, against ``steps`` noise-network passes).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from studyutils.recon.gate import fill_indices, keep_measured
from studyutils.study.seeding import torch_generator


def check_samples(samples) -> int:
    """``samples`` as an int >= 1 (the number of reverse runs); ValueError otherwise."""
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"samples must be an integer >= 1, got {samples!r}")
    return int(samples)


def run_generators(seed: int, name: str, samples: int) -> list:
    """The S torch generators of S runs: run 0 is stream ``name``, run s > 0 ``f"{name}/run{s}"``."""
    return [torch_generator(seed, name if s == 0 else f"{name}/run{s}") for s in range(check_samples(samples))]


@dataclass(frozen=True)
class PointUncertainty:
    """S corresponding samples of one frame's reconstruction and their per-point spread.

    ``samples`` (S, M, 3): run s's point k is replica k of that run (same start in every run),
    in the frame's sensor coordinates (m). The statistics are over axis 0 with ddof = 1 (S >= 2;
    for S = 1 every variance is NaN).
    """

    samples: np.ndarray

    def __post_init__(self) -> None:
        s = np.asarray(self.samples, dtype=np.float64)
        if s.ndim != 3 or s.shape[2] != 3 or s.shape[0] < 1 or s.shape[1] < 1:
            raise ValueError(f"samples must be (S, M, 3) with S, M >= 1, got {s.shape}")
        if not np.isfinite(s).all():
            raise ValueError("samples hold NaN or inf")
        object.__setattr__(self, "samples", s)

    @property
    def n_runs(self) -> int:
        return self.samples.shape[0]

    @property
    def first(self) -> np.ndarray:
        """(M, 3) run 0: the single-sample output of the first stream."""
        return self.samples[0]

    @cached_property
    def mean(self) -> np.ndarray:
        """(M, 3) per-point mean over the runs, m."""
        return self.samples.mean(axis=0)

    @cached_property
    def covariance(self) -> np.ndarray:
        """(M, 3, 3) per-point covariance over the runs (ddof = 1), m^2."""
        if self.n_runs < 2:
            return np.full((self.samples.shape[1], 3, 3), np.nan)
        # deviations from run 0 (the shifted-data formula): exactly zero for identical runs, where
        # the mean of S equal float64 values need not round back to that value
        d = self.samples - self.samples[0]  # (S, M, 3)
        dm = d.mean(axis=0)
        return (np.einsum("smi,smj->mij", d, d) - self.n_runs * np.einsum("mi,mj->mij", dm, dm)) / (self.n_runs - 1)

    @property
    def axis_variance(self) -> np.ndarray:
        """(M, 3) variance of x, y, z (sensor frame), m^2."""
        return np.diagonal(self.covariance, axis1=1, axis2=2).copy()

    @property
    def variance(self) -> np.ndarray:
        """(M,) variance of the depth z in the sensor frame (z down), m^2."""
        return self.covariance[:, 2, 2].copy()

    def vertical_variance(self, linear: np.ndarray) -> np.ndarray:
        """(M,) variance of the world depth ``linear[2] . p``: ``r C r^T`` with r = ``linear[2]``.

        ``linear`` (3, 3) is the pose's sensor-to-world part (``pose[:3, :3]``, a rotation, or a
        rotation over a scale for sonar files, so the result is in world units squared).
        """
        r = np.asarray(linear, dtype=np.float64)
        if r.shape != (3, 3):
            raise ValueError(f"linear must be (3, 3), got {r.shape}")
        return np.einsum("i,mij,j->m", r[2], self.covariance, r[2])


def sample_runs(recon, cond: np.ndarray, prev: np.ndarray | None, generators: list,
                sampling=None, points: int | None = None) -> PointUncertainty:
    """S reverse runs of one prepared frame, one per generator, and their per-point spread.

    Parameters
    ----------
    recon : a :class:`~studyutils.recon.pipeline.Reconstructor` (local variants: the replicas
        share their start; for PUDM, which starts from pure noise, point k of two runs is not
        the same replica, and this raises ValueError).
    cond, prev : the prepared frame (K, 3) and X_{i-1} in its coordinates, as for
        ``reconstruct``.
    generators : S torch generators (:func:`run_generators`); the same generator state twice
        gives the same run, so S copies of one seed give zero variance.
    sampling, points : as for ``reconstruct`` (default: the checkpoint's setting, r x N points).

    Returns
    -------
    :class:`PointUncertainty` of the (S, M, 3) samples.
    """
    if getattr(recon, "is_global", False):
        raise ValueError("the per-point spread needs a local variant (PUDM starts every run from pure noise, "
                         "so its points do not correspond across runs)")
    if len(generators) < 1:
        raise ValueError("need at least one generator (one run)")
    s = sampling if sampling is not None else getattr(recon, "sampling", None)
    if s is None or s.merge == "none":
        return PointUncertainty(np.stack([recon.reconstruct(cond, prev, sampling, g, points=points)
                                          for g in generators]))
    m = int(points or recon.m)
    if len(cond) >= m:   # denser than asked: the measurements themselves, no spread
        return PointUncertainty(np.stack([recon.reconstruct(cond, prev, s, points=m)] * len(generators)))
    runs = [recon.generate(cond, prev, s, g, points=m) for g in generators]
    fill = fill_indices(cond, runs[0], m, s.merge)   # run 0's gap fillers, the same replicas in every run
    surface = {"surface_k": s.surface_k, "surface_weight": s.surface_weight}
    return PointUncertainty(np.stack([keep_measured(cond, r, m, fill, **surface) for r in runs]))
