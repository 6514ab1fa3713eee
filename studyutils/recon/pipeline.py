"""From a sonar frame to its dense reconstruction: gate, condition, diffuse, denoise.

:class:`Reconstructor` ties the network (:mod:`studyutils.recon.model`) to the diffusion process
(:mod:`studyutils.recon.diffusion`) for every variant:

* input: frame X_i (any number of points, sensor coordinates, metres) and, for the temporal
  variants, X_{i-1} already moved into frame i's coordinates. Both pass the outlier gate
  (:mod:`studyutils.recon.gate`); every point that passes conditions the network, whatever the
  frame's size (1,000 points or a whole 16,000-return ping: any density in, docs/model.md, "Any density in").
* training loss (:meth:`Reconstructor.loss`): eq. 2 on the ground truth, condition dropped with
  probability ``cond_dropout`` for every item, whatever the batch size.
* reconstruction (:meth:`Reconstructor.reconstruct`, its setting one
  :class:`~studyutils.study.config.SamplingConfig`): ``points`` output points (default r x N),
  started from replicas spread evenly over the gated X_i's footprint
  (:func:`studyutils.recon.gate.spread`, ``start``) plus unit noise, reversed by DPM-Solver
  with guidance. With ``merge`` (the presets: ``"hull"``) the output is every gated input point plus the
  generated points that fill its gaps (:func:`studyutils.recon.gate.keep_measured`): on a frame
  that is already dense (a whole ping) the model adds what is missing instead of replacing
  measurements with its estimates of them. The added points' depth is blended with the plane
  through their ``surface_k`` nearest gated points (weight ``surface_weight``).
"""

from __future__ import annotations

import numpy as np
import torch

from studyutils.recon import diffusion, sparse
from studyutils.recon.gate import gated, keep_measured, spread
from studyutils.recon.model import DiffusionNet
from studyutils.study.config import ModelConfig, SamplingConfig


def _tensor(a) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a, dtype=np.float32))


class Reconstructor:
    """The model of one variant with its schedule; ``net`` is built fresh unless given."""

    def __init__(self, cfg: ModelConfig, points_per_frame: int, gt_ratio: int, net: DiffusionNet | None = None):
        self.cfg, self.n, self.r = cfg, int(points_per_frame), int(gt_ratio)
        self.net = net if net is not None else DiffusionNet(cfg)
        self.schedule = diffusion.Schedule(cfg.schedule, cfg.timesteps)
        self.process = diffusion.process_for(cfg.variant, self.schedule, cfg.voxel_m)
        """The diffusion process (:class:`~studyutils.recon.diffusion.LocalProcess`, or PUDM's
        :class:`~studyutils.recon.diffusion.GlobalProcess`): every difference between the two."""

    @property
    def is_global(self) -> bool:
        """Whether the model is PUDM's global DDPM (for callers that need the local diffusion)."""
        return self.process.is_global

    # ------------------------------------------------------------------------------ inputs
    @property
    def m(self) -> int:
        """The default output size r x N of the preset the model was trained at."""
        return self.n * self.r

    def prepare(self, points: np.ndarray) -> np.ndarray:
        """Gate a frame: (M, 3) -> (K, 3), every point that passes (no sub-sampling)."""
        return gated(points, self.cfg.gate_m)

    def _inputs(self, conds, prevs):
        """Concatenate per-item (N, 3) arrays into the network's point sets with batch indices."""
        b = len(conds)
        cond = torch.cat([_tensor(c) for c in conds])
        cond_batch = torch.repeat_interleave(torch.arange(b), torch.tensor([len(c) for c in conds]))
        if prevs is None or not self.cfg.temporal:
            return cond, cond_batch, None, None
        prev = torch.cat([_tensor(p) for p in prevs])
        prev_batch = torch.repeat_interleave(torch.arange(b), torch.tensor([len(p) for p in prevs]))
        return cond, cond_batch, prev, prev_batch

    # ------------------------------------------------------------------------------ training
    def loss(self, conds: list, prevs: list | None, gts: list, generator: torch.Generator) -> torch.Tensor:
        """Training loss on a batch: ``conds``/``prevs`` prepared (K_b, 3) of any size, ``gts`` (M_b, 3)."""
        b = len(conds)
        t = torch.randint(0, self.schedule.T, (b,), generator=generator)
        drop = torch.rand(b, generator=generator) < self.cfg.cond_dropout   # also at batch size 1
        conds, gts, voxel, scale = self.process.training_items(conds, gts)
        g = torch.cat([_tensor(x) for x in gts])
        g_batch = torch.repeat_interleave(torch.arange(b), torch.tensor([len(x) for x in gts]))
        eps = torch.randn(g.shape, generator=generator)
        tt = t[g_batch]
        x_t = self.process.noised(g, tt, eps)
        cond, cond_batch, prev, prev_batch = self._inputs(conds, prevs)
        eps_hat = self.net(x_t, g_batch, cond, cond_batch, prev, prev_batch, t, drop, voxel_m=voxel, scale_m=scale)
        return diffusion.diffusion_loss(eps_hat, eps, self.cfg.reg_weight)

    # ------------------------------------------------------------------------------ sampling
    @property
    def sampling(self) -> SamplingConfig:
        """The model's sampling setting (its config's; a loaded checkpoint's as
        :func:`~studyutils.recon.checkpoint.load_checkpoint` resolved it)."""
        return SamplingConfig.of(self.cfg)

    def _sampling(self, sampling) -> SamplingConfig:
        if sampling is None:
            return self.sampling
        if not isinstance(sampling, SamplingConfig):
            raise TypeError(f"sampling must be a SamplingConfig (e.g. recon.sampling.updated(guidance=1)), "
                            f"got {type(sampling).__name__}")
        return sampling

    @torch.no_grad()
    def reconstruct(self, cond: np.ndarray, prev: np.ndarray | None = None, sampling: SamplingConfig | None = None,
                    generator: torch.Generator | None = None, callback=None, points: int | None = None) -> np.ndarray:
        """Dense reconstruction (points, 3) of one prepared frame ``cond`` (K, 3) (and ``prev``).

        ``sampling``: the setting (default :attr:`sampling`, the model's). ``points``: the output
        size (default :attr:`m`, r x N of the training preset), whatever K. ``callback(k, t, x_t)``
        sees the denoising trajectory (local variants only). The output is :meth:`generate`'s
        points, merged with the measured ones by ``sampling.merge`` (unless "none").
        """
        s = self._sampling(sampling)
        m = int(points or self.m)
        merge = s.merge != "none"
        if merge and np.ndim(cond) == 2 and len(cond) >= m:
            return keep_measured(cond, cond[:0], m)   # denser than asked: an even subset of the measurements
        out = self.generate(cond, prev, s, generator, callback, m)
        return keep_measured(cond, out, m, rule=s.merge, surface_k=s.surface_k,
                             surface_weight=s.surface_weight) if merge else out

    @torch.no_grad()
    def generate(self, cond: np.ndarray, prev: np.ndarray | None = None, sampling: SamplingConfig | None = None,
                 generator: torch.Generator | None = None, callback=None, points: int | None = None,
                 noise: torch.Tensor | None = None) -> np.ndarray:
        """The reverse process alone: (points, 3) generated points of one prepared frame ``cond``
        (``sampling``'s guidance, steps and start; its merge is :meth:`reconstruct`'s). With
        ``sampling.candidates`` (and a merge) only :meth:`SamplingConfig.starts` of the ``points``
        replicas are run, and that many points come back: the merge's candidates.

        ``noise``: the unit normal draw (one row per start) the local process starts from
        (default: drawn from ``generator``)."""
        s = self._sampling(sampling)
        m = int(points or self.m)
        x_init, eps_fn, finish, _ = self._reverse_process(cond, prev, s.guidance, m, s.start,
                                                          keep=s.starts(len(cond), m))
        return finish(self.process.sample(eps_fn, x_init, s.sample_steps, generator, callback, noise))

    def one_step(self, cond: np.ndarray, prev: np.ndarray | None,
                 noise: torch.Tensor) -> tuple[torch.Tensor, np.ndarray | None]:
        """The one-evaluation sampler of a local variant, with gradients: ``(points, rows)``, the
        points (P', 3) of the starts that :attr:`sampling`'s candidates keep of P = len(noise)
        replicas, and their rows (None: all P).

        ``points`` equals ``generate(cond, prev, sampling.updated(sample_steps=1, guidance=1),
        noise=noise[rows], points=P)`` (a test checks); the distilled sampler
        (:mod:`studyutils.recon.distill`) is trained through it. The network's mode is the caller's."""
        if self.is_global:   # refused before the network runs
            self.process.one_step(None, None, noise)
        s = self.sampling
        x_init, eps_fn, _, rows = self._reverse_process(cond, prev, 1.0, len(noise), s.start, set_eval=False,
                                                        keep=s.starts(len(cond), len(noise)))
        return self.process.one_step(eps_fn, x_init, noise if rows is None else noise[torch.from_numpy(rows)]), rows

    def _reverse_process(self, cond, prev, w: float, m: int, start: str, set_eval: bool = True,
                         keep: int | None = None):
        """What every pass of the reverse process shares: ``(x_init, eps_fn, finish, rows)``.

        ``x_init`` (m', 3) the replicas the local process starts from (``keep`` of the m, rows
        ``rows`` of them: :func:`~studyutils.recon.gate.spread`); ``eps_fn(x, t)`` the guided
        noise prediction (the conditional and unconditional passes in one batch, the condition
        branch computed once on one grid); ``finish(x)`` the sampler's output as float64 metres."""
        if set_eval:
            self.net.eval()
        cond = np.asarray(cond, dtype=np.float64)
        if cond.ndim != 2 or cond.shape[1] != 3 or len(cond) == 0:
            raise ValueError(f"the prepared frame must be (K, 3) with K >= 1, got {cond.shape}; call prepare() first")
        frame = self.process.frame(cond, prev)
        cond_in, prev_in, voxel, fscale, finish = frame.cond, frame.prev, frame.voxel_m, frame.scale_m, frame.finish
        items = [False] if w == 1.0 else [False, True]        # the cond and uncond passes in one batch
        c, cb, p, pb = self._inputs([cond_in] * len(items), None if prev_in is None else [prev_in] * len(items))
        drop = torch.tensor(items)
        x_init, rows = spread(cond_in, m, start, keep=keep, rows=True)
        x_init = _tensor(x_init)
        m = len(x_init)
        # one grid for the whole reverse process: the condition branch is computed once. The
        # origin lies two coarse voxels (16 voxels) below every input point; the noisy points
        # stay within a few sigma (<= 1 m local, ~4 normalised units for PUDM) of it.
        span = [torch.cat([x_init, x_init - self.process.start_margin]), c]
        grid = {"origin": sparse.grid_origin(span + ([p] if p is not None else []), voxel)}
        grid["state"] = self.net.condition(c, cb, p, pb, len(items), grid["origin"], voxel_m=voxel, scale_m=fscale)

        def eps_fn(x, t):
            if (x.min(0).values < grid["origin"]).any():  # a diverging sample left the grid: regrid
                grid["origin"] = sparse.grid_origin([x.detach(), c] + ([p] if p is not None else []), voxel)
                grid["state"] = self.net.condition(c, cb, p, pb, len(items), grid["origin"], voxel_m=voxel,
                                                   scale_m=fscale)
            xb = torch.repeat_interleave(torch.arange(len(items)), m)
            tt = torch.full((len(items),), t, dtype=torch.long)
            eps = self.net(x.repeat(len(items), 1), xb, c, cb, p, pb, tt, drop, voxel_m=voxel, scale_m=fscale,
                           origin=grid["origin"], cond_state=grid["state"])
            if len(items) == 1:
                return eps
            return diffusion.guided(eps[:m], eps[m:], w)

        return x_init, eps_fn, finish, rows

    # ------------------------------------------------------------------------------ teaching
    def noised(self, gt: np.ndarray, t: int, generator: torch.Generator | None = None) -> np.ndarray:
        """The forward process at step t (eq. 2, or the global DDPM for PUDM) on points (M, 3)."""
        g = _tensor(gt)
        tt = torch.full((len(g),), int(t))
        eps = torch.randn(g.shape, generator=generator)
        return self.process.noised(g, tt, eps).numpy().astype(np.float64)

    @torch.no_grad()
    def attention_maps(self, cond: np.ndarray, prev: np.ndarray, x_t: np.ndarray, t: int) -> dict:
        """What the attention modules look at, for the bottleneck query voxel nearest the frame centre.

        Runs one forward pass on noisy points ``x_t`` at step ``t`` with forward hooks on the
        temporal (eq. 4) and spatial (eq. 5) attention. Returns, per present module,
        ``{"query": (3,), "keys": (K, 3) positions in metres, "weights": (K,)}`` (the first block's
        weights, averaged over heads).
        """
        captured, handles = {}, []
        for name in ("temporal", "spatial"):
            module = getattr(self.net, name)
            if module is not None:
                handles.append(module.register_forward_hook(
                    lambda mod, args, out, name=name: captured.__setitem__(name, args)))
        self.net.eval()
        c, cb, p, pb = self._inputs([cond], [prev])
        x = _tensor(x_t)
        try:
            self.net(x, torch.zeros(len(x), dtype=torch.long), c, cb, p, pb, torch.tensor([int(t)]),
                     torch.tensor([False]))
        finally:
            for h in handles:
                h.remove()
        out = {}
        for name, (q, q_pos, q_b, kv, kv_pos, kv_b, _) in captured.items():
            qi, ki = q_b == 0, kv_b == 0
            qp, kp = q_pos[qi], kv_pos[ki]
            centre = int(torch.argmin((qp[:, :2] ** 2).sum(1)))
            w = getattr(self.net, name).blocks[0].weights(q[qi], qp, kv[ki], kp)[centre]
            out[name] = {"query": qp[centre].numpy(), "keys": kp.numpy(), "weights": w.numpy()}
        return out
