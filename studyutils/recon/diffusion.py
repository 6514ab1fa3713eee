"""The local diffusion process, its loss and its sampler (paper Sec. IV, eqs. 2, 3, 6).

Training (eq. 2, LiDiff's local forward process): noise is added to the ground-truth points,
in metres, without the sqrt(abar) scaling of a DDPM::

    g_t = g + sqrt(1 - abar_t) eps                              (variance exploding)

Loss: ``MSE(eps, eps_hat) + gamma (mean(eps_hat)^2 + (std(eps_hat) - 1)^2)``, gamma = 5.

Sampling (eq. 3): the input frame replicated r times is ``x_init``; the solver runs on the offsets
``u = x_t - x_init`` from ``u_T = sigma_T eps``. The trap (docs/model.md, "Sampler: DPM-Solver
on the VP twin"): DPM-Solver is a VP solver (``x_t = alpha_t x_0 + sigma_t eps``), while ``u_t = d + sigma_t eps`` is variance
exploding. Built from the training betas it divides by sqrt(abar_t) (4.9e-5 at t = 999 under the
cosine schedule) and diverges. The exact fix keeps eps prediction: the VP twin of the same process
has ``abar'_t = 1 / (2 - abar_t)``, because then ``sqrt(abar'_t) u_t = sqrt(abar'_t) d +
sqrt(1 - abar'_t) eps``. The solver is built from the betas of ``abar'`` (``trained_betas``) and
stepped on ``sqrt(abar'_t) u_t``; dividing by the solver's own alpha afterwards gives ``u``.

Guidance (eq. 6): ``eps = eps_u + w (eps_c - eps_u)``, the conditional and unconditional passes in
one batch; at w = 1 only the conditional pass runs.

PUDM (the normalising baseline) is a global DDPM on unit-sphere-normalised coordinates:
``x_t = sqrt(abar) x_0 + sqrt(1 - abar) eps``, sampled from pure noise with the training betas.

The two processes are two objects with one interface, :class:`LocalProcess` and
:class:`GlobalProcess` (as diffusers' schedulers are): the units the network sees
(:meth:`~LocalProcess.frame`, :meth:`~LocalProcess.training_items`), the forward process
(:meth:`~LocalProcess.noised`) and the reverse one (:meth:`~LocalProcess.sample`);
:func:`process_for` picks one for a model variant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

LINEAR_BETAS = (3.5e-5, 0.007)
"""The authors' released config (and LiDiff's): linear betas."""


def make_betas(schedule: str, timesteps: int = 1000) -> torch.Tensor:
    """Betas (T,) float64: ``cosine`` (Nichol & Dhariwal 2021, s = 0.008, clipped at 0.999) or ``linear``."""
    if schedule == "linear":
        return torch.linspace(*LINEAR_BETAS, timesteps, dtype=torch.float64)
    if schedule == "cosine":
        s = 0.008
        f = lambda t: math.cos((t / timesteps + s) / (1 + s) * math.pi / 2) ** 2  # noqa: E731
        return torch.tensor([min(1 - f(i + 1) / f(i), 0.999) for i in range(timesteps)], dtype=torch.float64)
    raise ValueError(f"unknown schedule {schedule!r}; choose 'cosine' or 'linear'")


def vp_twin_betas(alphas_cumprod: torch.Tensor) -> torch.Tensor:
    """Betas of the VP process with ``abar' = 1 / (2 - abar)``: the local process's twin."""
    twin = 1.0 / (2.0 - alphas_cumprod)
    prev = torch.cat([torch.ones(1, dtype=twin.dtype), twin[:-1]])
    return 1.0 - twin / prev


class Schedule:
    """A noise schedule: betas, ``alphas_cumprod`` and the per-step noise scales."""

    def __init__(self, schedule: str = "cosine", timesteps: int = 1000):
        self.name, self.T = schedule, timesteps
        self.betas = make_betas(schedule, timesteps)
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, 0)

    def sigma(self, t: torch.Tensor) -> torch.Tensor:
        """sqrt(1 - abar_t): the std of the local noise at step t (metres)."""
        return torch.sqrt(1.0 - self.alphas_cumprod[t]).float()

    def q_sample_local(self, g: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """Eq. 2: ``g + sqrt(1 - abar_t) eps`` (t broadcast per point)."""
        return g + self.sigma(t)[:, None] * eps

    def q_sample_global(self, x0: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """DDPM: ``sqrt(abar_t) x0 + sqrt(1 - abar_t) eps`` (PUDM)."""
        a = torch.sqrt(self.alphas_cumprod[t]).float()[:, None]
        return a * x0 + self.sigma(t)[:, None] * eps


def diffusion_loss(eps_hat: torch.Tensor, eps: torch.Tensor, reg_weight: float = 5.0) -> torch.Tensor:
    """``MSE + gamma (mean(eps_hat)^2 + (std(eps_hat) - 1)^2)`` over every predicted scalar."""
    return torch.mean((eps_hat - eps) ** 2) + reg_weight * (eps_hat.mean() ** 2 + (eps_hat.std() - 1.0) ** 2)


def _solver(betas: torch.Tensor, steps: int, **kwargs):
    from diffusers import DPMSolverMultistepScheduler

    sched = DPMSolverMultistepScheduler(num_train_timesteps=len(betas), trained_betas=betas.numpy(),
                                        algorithm_type="dpmsolver++", solver_order=2, **kwargs)
    sched.set_timesteps(steps)
    return sched


def _alpha(sigma) -> float:
    """The VP alpha of a DPM-Solver sigma = sqrt((1 - abar) / abar): 1 / sqrt(1 + sigma^2)."""
    return float(1.0 / math.sqrt(1.0 + float(sigma) ** 2))


def sample_local(eps_fn, x_init: torch.Tensor, schedule: Schedule, steps: int,
                 generator: torch.Generator | None = None, callback=None,
                 noise: torch.Tensor | None = None) -> torch.Tensor:
    """Reverse the local process from ``x_init`` with DPM-Solver++(2M) on the VP twin.

    Parameters
    ----------
    eps_fn : callable(x_t (P, 3), t int) -> eps_hat (P, 3)
    x_init : (P, 3) the replicated input points.
    steps : number of solver steps.
    callback : optional callable(k, t, x_t) called before every step and once at the end
        (k = steps, t = -1) with the current points, e.g. to record the denoising trajectory.
    noise : optional (P, 3) unit normal draw of the start, ``u_T = sigma_T noise`` (default: drawn
        from ``generator``).

    Returns
    -------
    (P, 3) the reconstructed points ``x_init + u_0``.
    """
    if steps < 1:
        raise ValueError("steps must be at least 1")
    sched = _solver(vp_twin_betas(schedule.alphas_cumprod), steps)
    sigmas = sched.sigmas
    if noise is None:
        noise = torch.randn(x_init.shape, generator=generator)
    u = float(sigmas[0]) * noise   # u_T = sigma_T eps
    for k, t in enumerate(sched.timesteps):
        a_t = _alpha(sigmas[k])
        if callback is not None:
            callback(k, int(t), x_init + u)
        eps = eps_fn(x_init + u, int(t))
        x_twin = sched.step(eps.double(), t, (a_t * u).double()).prev_sample
        u = (x_twin / _alpha(sigmas[k + 1])).float()
    if callback is not None:
        callback(len(sched.timesteps), -1, x_init + u)
    return x_init + u


def one_step_local(eps_fn, x_init: torch.Tensor, schedule: Schedule, noise: torch.Tensor) -> torch.Tensor:
    """:func:`sample_local` with one solver step, written out so that gradients flow through it.

    One DPM-Solver++ step from t = T to 0 returns the solver's data prediction: ``x_init + u_T -
    sigma_T eps_hat(x_init + u_T, t_1)`` with ``u_T = sigma_T noise`` and t_1 the solver's one
    timestep (a test checks it equals ``sample_local(..., steps=1, noise=noise)``). The distilled
    sampler (:mod:`studyutils.recon.distill`) is trained through it.
    """
    sched = _solver(vp_twin_betas(schedule.alphas_cumprod), 1)
    sigma, t = float(sched.sigmas[0]), int(sched.timesteps[0])
    u = sigma * noise
    return x_init + u - sigma * eps_fn(x_init + u, t)


def sample_global(eps_fn, shape, schedule: Schedule, steps: int, generator: torch.Generator | None = None):
    """Reverse a global DDPM (PUDM) from pure noise with DPM-Solver++(2M) on the training betas.

    The data lie in the unit sphere, so the solver's x_0 predictions are thresholded at 1.5
    (diffusers' dynamic thresholding): near t = T it divides by sqrt(abar_T) ~ 1e-4.
    """
    if steps < 1:
        raise ValueError("steps must be at least 1")
    sched = _solver(schedule.betas, steps, thresholding=True, sample_max_value=1.5)
    x = torch.randn(shape, generator=generator)
    as_image = lambda a: a.double().T[None]  # noqa: E731  (N, 3) -> (1, 3, N): diffusers' thresholding layout
    for t in sched.timesteps:
        x = sched.step(as_image(eps_fn(x, int(t))), t, as_image(x)).prev_sample[0].T.float()
    return x


def guided(eps_cond: torch.Tensor, eps_uncond: torch.Tensor, w: float) -> torch.Tensor:
    """Eq. 6: ``eps_u + w (eps_c - eps_u)``."""
    return eps_uncond + w * (eps_cond - eps_uncond)


def normalise(points: np.ndarray) -> tuple[np.ndarray, float]:
    """PUDM's normalisation: centre (3,) and scale so the frame fits the unit sphere."""
    centre = points.mean(0)
    scale = float(np.linalg.norm(points - centre, axis=1).max()) or 1.0
    return centre, scale


# ------------------------------------------------------------------------------ the two processes
PUDM_MIN_VOXEL = 0.02
"""PUDM's finest voxel in normalised units (1/50 of the unit radius): at t = T the normalised
cloud spans about +-4, and a finer grid overflows spconv's int32 sites."""


@dataclass(frozen=True)
class ModelFrame:
    """A prepared frame in the units a process's network sees.

    ``cond`` (K, 3) and ``prev`` (R, 3) or None: the condition and X_{i-1}; ``voxel_m`` and
    ``scale_m``: the grid's voxel and the features' scale in those units; ``finish(x)``: the
    network's points (P, 3) tensor back in metres, float64; ``to_model(points)``: points in
    metres (e.g. the frame's ground truth) in the network's units; ``metres``: one unit in metres."""

    cond: np.ndarray
    prev: np.ndarray | None
    voxel_m: float
    scale_m: float
    finish: Callable
    to_model: Callable
    metres: float = 1.0


class LocalProcess:
    """The local diffusion (eq. 2, 3): metres in the frame's coordinates, started from replicas of
    the input (``x_init``) plus ``sigma_T`` unit noise, reversed by DPM-Solver++ on the VP twin."""

    is_global = False
    start_margin = 5.0
    """Metres below the start the shared grid reaches (the noisy points stay within a few sigma)."""
    feature_scale_m = 50.0
    """What divides the mean position in the voxel features (metres)."""

    def __init__(self, schedule: Schedule, voxel_m: float):
        self.schedule, self.voxel_m = schedule, float(voxel_m)

    def voxel(self, scale: float = 1.0) -> float:
        """The voxel in the network's units: the metric one."""
        return self.voxel_m

    def frame(self, cond: np.ndarray, prev: np.ndarray | None) -> ModelFrame:
        return ModelFrame(cond, prev, self.voxel_m, self.feature_scale_m,
                          lambda x: x.numpy().astype(np.float64), lambda points: points)

    def training_items(self, conds: list, gts: list) -> tuple[list, list, float, float]:
        """A training batch in the network's units: ``(conds, gts, voxel, feature scale)``."""
        return conds, gts, self.voxel_m, self.feature_scale_m

    def noised(self, g: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """The forward process, eq. 2."""
        return self.schedule.q_sample_local(g, t, eps)

    def signal(self, t: int) -> float:
        """The factor on x_0 in x_t (1: the local process does not shrink the data)."""
        return 1.0

    def sample(self, eps_fn, x_init: torch.Tensor, steps: int, generator: torch.Generator | None = None,
               callback=None, noise: torch.Tensor | None = None) -> torch.Tensor:
        """:func:`sample_local` from ``x_init``."""
        return sample_local(eps_fn, x_init, self.schedule, steps, generator, callback, noise)

    def one_step(self, eps_fn, x_init: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """:func:`one_step_local`: the one-evaluation sampler, with gradients."""
        return one_step_local(eps_fn, x_init, self.schedule, noise)


class GlobalProcess:
    """PUDM's global DDPM: each frame normalised to the unit sphere (:func:`normalise`), sampled
    from pure noise (:func:`sample_global`); the voxel is the metric one in normalised units, at
    least :data:`PUDM_MIN_VOXEL`."""

    is_global = True
    start_margin = 6.0
    """Normalised units below the start the shared grid reaches (pure noise spans about +-4)."""
    feature_scale_m = 1.0
    """What divides the mean position in the voxel features (normalised units: none)."""

    def __init__(self, schedule: Schedule, voxel_m: float):
        self.schedule, self.voxel_m = schedule, float(voxel_m)

    def voxel(self, scale: float) -> float:
        """The voxel in the units of a frame of radius ``scale``."""
        return max(self.voxel_m / scale, PUDM_MIN_VOXEL)

    def frame(self, cond: np.ndarray, prev: np.ndarray | None) -> ModelFrame:
        centre, scale = normalise(cond)
        return ModelFrame((cond - centre) / scale, None, self.voxel(scale), self.feature_scale_m,
                          lambda x: x.numpy().astype(np.float64) * scale + centre,
                          lambda points: (points - centre) / scale, scale)

    def training_items(self, conds: list, gts: list) -> tuple[list, list, float, float]:
        """Each item normalised by its condition's centre and radius; the voxel at their mean radius."""
        out_c, out_g, scales = [], [], []
        for c, g in zip(conds, gts):
            centre, scale = normalise(np.asarray(c))
            out_c.append((np.asarray(c) - centre) / scale)
            out_g.append((np.asarray(g) - centre) / scale)
            scales.append(scale)
        return out_c, out_g, self.voxel(float(np.mean(scales))), self.feature_scale_m

    def noised(self, g: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        return self.schedule.q_sample_global(g, t, eps)

    def signal(self, t: int) -> float:
        """sqrt(abar_t), the factor on x_0 in x_t."""
        return float(torch.sqrt(self.schedule.alphas_cumprod[int(t)]))

    def sample(self, eps_fn, x_init: torch.Tensor, steps: int, generator: torch.Generator | None = None,
               callback=None, noise: torch.Tensor | None = None) -> torch.Tensor:
        """:func:`sample_global` of ``x_init``'s shape; the start is pure noise, so ``x_init``
        sets only the size, and a given ``noise`` or ``callback`` is refused."""
        if noise is not None or callback is not None:
            raise ValueError("PUDM samples from pure noise: a given start noise or a trajectory callback "
                             "applies to the local diffusion only")
        return sample_global(eps_fn, x_init.shape, self.schedule, steps, generator)

    def one_step(self, eps_fn, x_init: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        raise ValueError("one_step is the local diffusion's sampler; PUDM samples from pure noise")


def process_for(variant: str, schedule: Schedule, voxel_m: float) -> LocalProcess | GlobalProcess:
    """The process of a model variant: PUDM's global DDPM, the local diffusion for every other."""
    return (GlobalProcess if variant == "pudm" else LocalProcess)(schedule, voxel_m)
