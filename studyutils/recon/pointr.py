"""PoinTr (Yu et al., ICCV 2021), compact and in pure PyTorch: a Table I baseline.

A frame is completed as a whole, in its unit sphere (centred on the input centroid, scaled by the
farthest input point; the ground truth uses the same transform), following the authors' design
(docs/model.md, "Upsampling baselines"):

1. **Point proxies** (:class:`Grouper`): DGCNN-style k-NN edge convolutions (k = 16) while farthest
   point sampling shrinks the frame N -> N/4 -> ``proxies`` points; each proxy carries its feature
   plus an MLP embedding of its position.
2. **Transformer encoder** over the proxies (``enc_depth`` blocks, ``dim`` wide, MLP ratio 2).
3. **Coarse prediction**: the max-pooled encoder output, lifted to ``global_dim`` channels, regresses
   ``M = ceil(r N / fold^2)`` coarse centres.
4. **Transformer decoder**: one query per coarse centre (an MLP of the global feature and the
   centre), self-attention among queries and cross-attention to the proxies.
5. **Folding head**: each query folds a ``fold x fold`` 2-D grid into 3-D offsets around its centre
   (two folds, as FoldingNet), giving M x fold^2 points; at test the input is concatenated and the
   union farthest-point sampled to r x N.
6. **Loss**: L1 Chamfer, (mean sqrt d1 + mean sqrt d2) / 2, on the coarse centres and the fine
   points (AdamW 5e-4, weight decay 5e-4).

Deviations (compact for 2 CPU cores, and a shipped checkpoint under 8 MiB): ``dim`` 192 instead of
384, 3 + 3 blocks instead of 6 + 8, a 512- instead of 1,024-channel global feature,
no k-NN attention in the first encoder blocks, and the Chamfer loss on random subsets of
``loss_points`` of prediction and ground truth per step (a full 10,000 x 10,000 distance matrix
per step would dominate training).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from studyutils.recon.gradpu import farthest_points
from studyutils.study.checks import as_cloud


@dataclass(frozen=True)
class PoinTrConfig:
    proxies: int = 128
    """Point proxies (PoinTr: 128)."""
    k: int = 16
    dim: int = 192
    """Transformer width (PoinTr: 384)."""
    heads: int = 6
    enc_depth: int = 3
    """Encoder blocks (PoinTr: 6)."""
    dec_depth: int = 3
    """Decoder blocks (PoinTr: 8)."""
    fold: int = 8
    """Each query folds a fold x fold grid (PoinTr: 8 x 8 = 64 points)."""
    global_dim: int = 512
    """Width of the max-pooled global feature (PoinTr: 1024)."""
    loss_points: int = 4096
    """Points of each side in the training Chamfer distance."""
    lr: float = 5e-4
    weight_decay: float = 5e-4


def config_for(preset: str) -> PoinTrConfig:
    """The network's size in each preset (quick: a tiny one for CI)."""
    if preset == "quick":
        return PoinTrConfig(proxies=16, dim=32, heads=4, enc_depth=1, dec_depth=1, fold=4, global_dim=64,
                            loss_points=1024)
    return PoinTrConfig()


def normalise(points: np.ndarray) -> tuple[np.ndarray, float]:
    centre = points.mean(0)
    return centre, float(np.linalg.norm(points - centre, axis=1).max()) or 1.0


def chamfer_l1(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """PoinTr's L1 Chamfer distance (mean sqrt d1 + mean sqrt d2) / 2; a (Na, 3), b (Nb, 3)."""
    d = torch.cdist(a, b)
    return 0.5 * (d.min(1).values.mean() + d.min(0).values.mean())


def _mlp(*widths: int) -> nn.Sequential:
    layers = []
    for a, b in zip(widths[:-1], widths[1:]):
        layers += [nn.Linear(a, b), nn.GELU()]
    return nn.Sequential(*layers[:-1])


class Grouper(nn.Module):
    """DGCNN grouper: edge convolutions while FPS shrinks the cloud to the proxies."""

    def __init__(self, cfg: PoinTrConfig):
        super().__init__()
        self.cfg = cfg
        w = cfg.dim
        self.stem = nn.Linear(3, w // 4)
        self.edges = nn.ModuleList([_mlp(2 * (w // 4), w // 2), _mlp(2 * (w // 2), w // 2), _mlp(2 * (w // 2), w)])

    def _edge(self, xyz_src, f_src, xyz_dst, idx_dst, mlp):
        k = min(self.cfg.k, len(xyz_src))
        nb = torch.cdist(xyz_dst, xyz_src).topk(k, largest=False).indices  # (M, k)
        centre = f_src[idx_dst].unsqueeze(1).expand(-1, k, -1)
        return mlp(torch.cat([f_src[nb] - centre, centre], -1)).amax(1)

    def forward(self, xyz: torch.Tensor, sample) -> tuple[torch.Tensor, torch.Tensor]:
        """xyz (N, 3) -> proxy centres (P, 3) and features (P, dim); ``sample(xyz, n)`` gives FPS indices."""
        f = self.stem(xyz)
        everyone = torch.arange(len(xyz))
        f = self._edge(xyz, f, xyz, everyone, self.edges[0])
        for n, mlp in ((max(self.cfg.proxies, len(xyz) // 4), self.edges[1]), (self.cfg.proxies, self.edges[2])):
            keep = sample(xyz, n)
            f = self._edge(xyz, f, xyz[keep], keep, mlp)
            xyz = xyz[keep]
        return xyz, f


class PoinTr(nn.Module):
    """Frame (N, 3) in its unit sphere -> coarse centres (M, 3) and fine points (M fold^2, 3)."""

    def __init__(self, cfg: PoinTrConfig, n_out: int):
        super().__init__()
        self.cfg, self.n_out = cfg, n_out
        self.queries = math.ceil(n_out / cfg.fold**2)
        d = cfg.dim
        self.grouper = Grouper(cfg)
        self.pos = _mlp(3, d, d)
        block = dict(d_model=d, nhead=cfg.heads, dim_feedforward=2 * d, dropout=0.0, batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(nn.TransformerEncoderLayer(**block), cfg.enc_depth, enable_nested_tensor=False)
        self.decoder = nn.TransformerDecoder(nn.TransformerDecoderLayer(**block), cfg.dec_depth)
        self.lift = _mlp(d, cfg.global_dim)
        self.coarse = _mlp(cfg.global_dim, cfg.global_dim, 3 * self.queries)
        self.query = _mlp(cfg.global_dim + 3, d, d)
        self.fold1 = _mlp(d + 2, d, d // 2, 3)
        self.fold2 = _mlp(d + 3, d, d // 2, 3)
        g = torch.linspace(-0.05, 0.05, cfg.fold)
        self.register_buffer("grid", torch.stack(torch.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2))

    def forward(self, xyz: torch.Tensor, sample) -> tuple[torch.Tensor, torch.Tensor]:
        centres, f = self.grouper(xyz, sample)
        memory = self.encoder((f + self.pos(centres))[None])  # (1, P, d)
        g = self.lift(memory).amax(1)  # (1, G)
        coarse = self.coarse(g).reshape(self.queries, 3)  # (M, 3)
        q = self.query(torch.cat([g.expand(self.queries, -1), coarse], -1))[None]
        q = self.decoder(q, memory)[0]  # (M, d)
        s = self.grid.shape[0]
        qq = q.unsqueeze(1).expand(-1, s, -1)
        f1 = self.fold1(torch.cat([qq, self.grid.expand(self.queries, -1, -1)], -1))
        offsets = self.fold2(torch.cat([qq, f1], -1))
        fine = (coarse.unsqueeze(1) + offsets).reshape(-1, 3)
        return coarse, fine


def _fps_indices(xyz: torch.Tensor, n: int) -> torch.Tensor:
    """Indices of ``n`` farthest-point samples of the detached coordinates (open3d)."""
    from scipy.spatial import cKDTree

    pts = xyz.detach().double().numpy()
    if len(pts) <= n:
        return torch.arange(len(pts))
    return torch.as_tensor(cKDTree(pts).query(farthest_points(pts, n))[1])


def loss(net: PoinTr, points: np.ndarray, gt: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
    """L1 Chamfer of the coarse and fine outputs against the frame's ground truth (unit sphere)."""
    centre, scale = normalise(points)
    x = torch.as_tensor((points - centre) / scale, dtype=torch.float32)
    y = torch.as_tensor((gt - centre) / scale, dtype=torch.float32)
    coarse, fine = net(x, _fps_indices)
    n = net.cfg.loss_points
    pick = lambda t: t[torch.as_tensor(rng.choice(len(t), min(n, len(t)), replace=False))]  # noqa: E731
    y_sub = pick(y)
    return chamfer_l1(coarse, y_sub) + chamfer_l1(pick(fine), y_sub)


def reconstruct(net: PoinTr, points, n_out: int) -> np.ndarray:
    """Complete one (gated) frame to ``n_out`` points: fine output + input, FPS; (n_out, 3)."""
    p = as_cloud(points, "the frame", min_points=net.cfg.k)
    centre, scale = normalise(p)
    net.eval()
    with torch.no_grad():
        _, fine = net(torch.as_tensor((p - centre) / scale, dtype=torch.float32), _fps_indices)
    out = np.concatenate([fine.double().numpy() * scale + centre, p])
    return farthest_points(out, n_out)
