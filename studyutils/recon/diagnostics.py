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

from studyutils.recon import diffusion, sparse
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
    s = recon.schedule
    if recon.is_global:
        centre, scale = diffusion.normalise(np.asarray(cond, np.float64))
        c_in, p_in, voxel = (cond - centre) / scale, None, recon._global_voxel(scale)
        g = torch.as_tensor((gt - centre) / scale, dtype=torch.float32)
        fscale = 1.0
    else:
        scale, c_in, p_in, voxel, fscale = 1.0, cond, prev, recon.cfg.voxel_m, 50.0
        g = torch.as_tensor(gt, dtype=torch.float32)
    c, cb, p, pb = recon._inputs([c_in], None if p_in is None else [p_in])
    gen = torch.Generator().manual_seed(int(seed))
    rows = []
    for t in ts:
        eps = torch.randn(g.shape, generator=gen)
        tt = torch.full((len(g),), int(t))
        x_t = s.q_sample_global(g, tt, eps) if recon.is_global else s.q_sample_local(g, tt, eps)
        with sparse.single_thread():
            eps_hat = recon.net(x_t, torch.zeros(len(g), dtype=torch.long), c, cb, p, pb, torch.tensor([int(t)]),
                                torch.tensor([False]), voxel_m=voxel, scale_m=fscale)
        sigma = float(s.sigma(torch.tensor([int(t)]))[0])
        a = float(torch.sqrt(s.alphas_cumprod[int(t)])) if recon.is_global else 1.0
        x0 = (x_t - sigma * eps_hat) / a
        err = float((x0 - g).norm(dim=1).median()) * scale
        nothing = float((x_t / a - g).norm(dim=1).median()) * scale
        rows.append({"t": int(t), "eps_mse": float(((eps_hat - eps) ** 2).mean()), "x0_error_median_m": err,
                     "identity_error_median_m": nothing, "ratio": err / nothing, "noise_m": sigma / a * scale})
    return rows
