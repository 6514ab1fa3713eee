"""How well a trained diffusion network denoises, step by step: a diagnostic for the notebooks.

:func:`denoising_error` noises a frame's ground truth to step t with the model's own forward
process (eq. 2 for the local variants, the global DDPM in the unit sphere for PUDM), runs the
network once, and compares its one-step estimate of the clean points with the truth, and with
the estimate that does nothing (x0 = x_t, rescaled for PUDM). A ratio of the two errors below 1
means the network removes noise at step t; a network whose output is unit noise independent of
the true eps (what the loss's std regulariser pulls an unlearnt output to) gives sqrt(2).
"""

from __future__ import annotations

import numpy as np
import torch

from studyutils.recon import diffusion, threads
from studyutils.recon.pipeline import Reconstructor


@torch.no_grad()
def denoising_error(recon: Reconstructor, cond: np.ndarray, prev: np.ndarray | None, gt: np.ndarray,
                    ts, seed: int = 0) -> list[dict]:
    """Per step t: ``{"t", "eps_mse", "x0_error_median_m", "identity_error_median_m", "ratio", "noise_m"}``.

    ``cond`` (N, 3) and ``prev`` are prepared frames (:meth:`Reconstructor.prepare`), ``gt`` the
    frame's (rN, 3) ground truth, all in metres in the frame's coordinates. ``noise_m`` is the std
    of the noise at t in metres (for PUDM: sigma / sqrt(abar) times the frame's radius).
    """
    recon.net.eval()
    s, process = recon.schedule, recon.process
    frame = process.frame(np.asarray(cond, np.float64), prev)
    c_in, p_in, voxel, fscale, scale = frame.cond, frame.prev, frame.voxel_m, frame.scale_m, frame.metres
    g = torch.as_tensor(frame.to_model(gt), dtype=torch.float32)
    c, cb, p, pb = recon._inputs([c_in], None if p_in is None else [p_in])
    gen = torch.Generator().manual_seed(int(seed))
    rows = []
    for t in ts:
        eps = torch.randn(g.shape, generator=gen)
        tt = torch.full((len(g),), int(t))
        x_t = process.noised(g, tt, eps)
        with threads.single_thread():
            eps_hat = recon.net(x_t, torch.zeros(len(g), dtype=torch.long), c, cb, p, pb, torch.tensor([int(t)]),
                                torch.tensor([False]), voxel_m=voxel, scale_m=fscale)
        sigma = float(s.sigma(torch.tensor([int(t)]))[0])
        a = process.signal(t)
        x0 = (x_t - sigma * eps_hat) / a
        err = float((x0 - g).norm(dim=1).median()) * scale
        nothing = float((x_t / a - g).norm(dim=1).median()) * scale
        rows.append({"t": int(t), "eps_mse": float(((eps_hat - eps) ** 2).mean()), "x0_error_median_m": err,
                     "identity_error_median_m": nothing, "ratio": err / nothing, "noise_m": sigma / a * scale})
    return rows


def local_plane_bound(gt: np.ndarray, sigmas, k: int = 16, seed: int = 0) -> list[dict]:
    """What local geometry alone can undo at each noise level: an optimistic yardstick for
    :func:`denoising_error`'s ratio.

    ``gt`` (P, 3) is noised by ``sigma`` (metres, the local process's ``sqrt(1 - abar_t)``); each
    point's depth is predicted by the least-squares plane through its ``k`` nearest noisy
    neighbours in (x, y) (itself left out), and the normal (z) noise it implies is scaled by the
    one factor that fits the true noise best (fitted on the truth, so no denoiser of this kind does
    better). The (x, y) noise of a surface sample cannot be predicted and is left as it is. Per
    sigma: ``{"sigma_m", "ratio", "scale"}``, ``ratio`` as in :func:`denoising_error` (median
    error after / before); at 1 nothing local is left to remove.
    """
    from scipy.spatial import cKDTree

    g = np.asarray(gt, np.float64)
    if g.ndim != 2 or g.shape[1] != 3 or len(g) <= k:
        raise ValueError(f"gt must be (P, 3) with P > k = {k}, got {g.shape}")
    rng = np.random.default_rng(seed)
    rows = []
    for sigma in sigmas:
        eps = rng.standard_normal(g.shape)
        x = g + float(sigma) * eps
        _, nn = cKDTree(x[:, :2]).query(x[:, :2], k=k + 1)
        nb = x[nn[:, 1:]]                                   # (P, k, 3), the point itself left out
        design = np.concatenate([nb[..., :2] - x[:, None, :2], np.ones(nb.shape[:2] + (1,))], axis=-1)
        gram = np.einsum("pki,pkj->pij", design, design) + 1e-9 * np.eye(3)
        rhs = np.einsum("pki,pk->pi", design, nb[..., 2])
        plane_z = np.linalg.solve(gram, rhs[..., None])[:, 2, 0]   # the plane's depth under the point
        e_z = (x[:, 2] - plane_z) / float(sigma)
        scale = float((e_z * eps[:, 2]).sum() / max((e_z ** 2).sum(), 1e-12))
        eps_hat = np.zeros_like(eps)
        eps_hat[:, 2] = scale * e_z
        ratio = float(np.median(np.linalg.norm(eps - eps_hat, axis=1)) / np.median(np.linalg.norm(eps, axis=1)))
        rows.append({"sigma_m": float(sigma), "ratio": ratio, "scale": scale})
    return rows


def noise_m(model_cfg, ts) -> list[float]:
    """The local process's noise std ``sqrt(1 - abar_t)`` (metres) at each step of ``ts``."""
    s = diffusion.Schedule(model_cfg.schedule, model_cfg.timesteps)
    return [float(s.sigma(torch.tensor([int(t)]))[0]) for t in ts]


def solver_timesteps(model_cfg, steps: int) -> list[int]:
    """The steps t at which the local sampler (:func:`diffusion.sample_local`) calls the network."""
    s = diffusion.Schedule(model_cfg.schedule, model_cfg.timesteps)
    return [int(t) for t in diffusion._solver(diffusion.vp_twin_betas(s.alphas_cumprod), int(steps)).timesteps]
