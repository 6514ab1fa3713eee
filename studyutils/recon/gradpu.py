"""Grad-PU (He et al., CVPR 2023), compact and in pure PyTorch: a Table I baseline.

The algorithm, as in the authors' code (docs/model.md, "Upsampling baselines"):

1. **Midpoint interpolation** (:func:`midpoint_interpolation`): the midpoints between every input
   point and its k = 2r nearest neighbours, farthest-point sampled down to r x N points.
2. **P2PNet** (:class:`P2PNet`): a point-to-point distance network. A DenseNet-style stack of
   k-NN edge convolutions (k = 16) encodes a patch of input points; a query's feature is the
   inverse-distance-weighted mix of its 3 nearest patch points' features, concatenated with the
   patch's max-pooled global feature and the query itself; a 4-layer MLP with a positive output
   regresses the distance from the query to the nearest ground-truth point.
3. **Training** (:func:`loss`): queries are interpolated points plus N(0, 0.02^2) noise, in the
   patch's unit sphere; L1 loss on the distance to the nearest ground-truth point.
4. **Test** (:func:`reconstruct`): every interpolated point is moved by 10 steps of gradient
   descent on the predicted distance, x <- x - eta * grad d(x), inside the unit sphere of its patch.

Deviation: the regressor ends in a softplus (beta 20) instead of Grad-PU's ReLU. With the ReLU the
full-preset run died: after a few hundred steps every output was 0 (the loss stayed at the sum of
the targets, ~62 per patch, and the descent had no gradient), leaving midpoint interpolation alone.

Replacements for the CUDA parts: k-NN by ``scipy.spatial.cKDTree`` and ``torch.cdist``, farthest
point sampling by open3d. Deviations: patches of the frame are k-NN neighbourhoods of FPS seeds as
in Grad-PU, but the step eta = 0.05 is Grad-PU's 50 over the 1,024 queries of its patches, applied
per point so that it does not depend on how many queries a patch holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn

from studyutils.study.checks import as_cloud


@dataclass(frozen=True)
class GradPUConfig:
    patch_points: int = 256
    """Input points per patch (Grad-PU: 256)."""
    k: int = 16
    """Neighbours of the edge convolutions (Grad-PU: 16)."""
    feat_dim: int = 32
    """Width of the stem and of each transition (Grad-PU: 32)."""
    growth: int = 32
    """Channels each dense layer adds (Grad-PU: 32)."""
    blocks: int = 3
    layers_per_block: int = 3
    query_noise: float = 0.02
    """Std of the noise added to training queries, in patch units (Grad-PU: 0.02)."""
    patches_per_step: int = 4
    iterations: int = 10
    """Gradient-descent steps at test (Grad-PU: 10)."""
    eta: float = 0.05
    """Per-point step of the descent (Grad-PU: 50 on the mean over 1,024 queries)."""


def config_for(preset: str) -> GradPUConfig:
    """The network's size in each preset (quick: a tiny one for CI)."""
    if preset == "quick":
        return GradPUConfig(patch_points=64, feat_dim=8, growth=8, blocks=2, layers_per_block=2, patches_per_step=2)
    return GradPUConfig()


# ------------------------------------------------------------------------------ geometry
def farthest_points(points: np.ndarray, n: int) -> np.ndarray:
    """``n`` farthest-point samples of ``points`` (open3d); all of them when there are fewer."""
    import open3d as o3d

    if len(points) <= n:
        return points
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    return np.asarray(cloud.farthest_point_down_sample(n).points)


def midpoint_interpolation(points, ratio: int) -> np.ndarray:
    """Grad-PU's interpolation: midpoints to the k = 2r nearest neighbours, FPS to r x N; (rN, 3)."""
    p = as_cloud(points, "the frame", min_points=2)
    k = min(2 * ratio, len(p) - 1)
    _, idx = cKDTree(p).query(p, k=k + 1)
    mids = 0.5 * (p[:, None, :] + p[idx[:, 1:]])  # (N, k, 3)
    mids = np.unique(mids.reshape(-1, 3), axis=0)
    return farthest_points(mids, ratio * len(p))


def normalise(patch: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and scale of the patch's unit sphere (centroid, farthest distance)."""
    centre = patch.mean(0)
    return centre, float(np.linalg.norm(patch - centre, axis=1).max()) or 1.0


# ------------------------------------------------------------------------------- network
def _edge(f: torch.Tensor, idx: torch.Tensor, mlp: nn.Module) -> torch.Tensor:
    """Edge convolution: max_j MLP([f_j - f_i, f_i]); f (B, P, C), idx (B, P, k) -> (B, P, C')."""
    b, p, c = f.shape
    nb = torch.gather(f, 1, idx.reshape(b, -1, 1).expand(-1, -1, c)).reshape(b, p, -1, c)
    centre = f.unsqueeze(2).expand_as(nb)
    return mlp(torch.cat([nb - centre, centre], -1)).amax(2)


class P2PNet(nn.Module):
    """Point-to-point distance network: patch (B, P, 3), queries (B, Q, 3) -> distances (B, Q)."""

    def __init__(self, cfg: GradPUConfig):
        super().__init__()
        self.cfg = cfg
        self.stem = nn.Linear(3, cfg.feat_dim)
        self.blocks, self.transitions = nn.ModuleList(), nn.ModuleList()
        width = cfg.feat_dim
        for _ in range(cfg.blocks):
            layers = nn.ModuleList()
            for j in range(cfg.layers_per_block):
                layers.append(nn.Sequential(nn.Linear(2 * (width + j * cfg.growth), cfg.growth), nn.ReLU()))
            self.blocks.append(layers)
            dense = width + cfg.layers_per_block * cfg.growth
            self.transitions.append(nn.Sequential(nn.Linear(dense, cfg.feat_dim * 2), nn.ReLU()))
            width = cfg.feat_dim * 2
        self.regressor = nn.Sequential(nn.Linear(2 * width + 3, 256), nn.ReLU(), nn.Linear(256, 128), nn.ReLU(),
                                       nn.Linear(128, 64), nn.ReLU(), nn.Linear(64, 1), nn.Softplus(beta=20.0))

    def encode(self, patch: torch.Tensor) -> torch.Tensor:
        k = min(self.cfg.k, patch.shape[1])
        idx = torch.cdist(patch, patch).topk(k, largest=False).indices  # (B, P, k)
        f = self.stem(patch)
        for layers, transition in zip(self.blocks, self.transitions):
            for layer in layers:
                f = torch.cat([f, _edge(f, idx, layer)], -1)
            f = transition(f)
        return f  # (B, P, C)

    def forward(self, patch: torch.Tensor, queries: torch.Tensor, feats: torch.Tensor | None = None) -> torch.Tensor:
        f = self.encode(patch) if feats is None else feats
        g = f.amax(1, keepdim=True).expand(-1, queries.shape[1], -1)
        dist, idx = torch.cdist(queries, patch).topk(3, largest=False)  # (B, Q, 3)
        w = 1.0 / (dist + 1e-8)
        w = w / w.sum(-1, keepdim=True)
        c = f.shape[-1]
        nb = torch.gather(f, 1, idx.reshape(f.shape[0], -1, 1).expand(-1, -1, c)).reshape(*idx.shape, c)
        interp = (w.unsqueeze(-1) * nb).sum(2)
        return self.regressor(torch.cat([interp, g, queries], -1)).squeeze(-1)


# ------------------------------------------------------------------------------ training
def _patch(points: np.ndarray, seed: np.ndarray, cfg: GradPUConfig, tree: cKDTree) -> np.ndarray:
    k = min(cfg.patch_points, len(points))
    _, idx = tree.query(seed, k=k)
    return points[np.atleast_1d(idx)]


def loss(net: P2PNet, points: np.ndarray, gt: np.ndarray, ratio: int, rng: np.random.Generator,
         gt_tree: cKDTree | None = None) -> torch.Tensor:
    """Grad-PU's training loss on ``patches_per_step`` random patches of one frame (L1 on distances)."""
    cfg = net.cfg
    tree, gt_tree = cKDTree(points), gt_tree or cKDTree(gt)
    patches, queries, targets = [], [], []
    for seed in points[rng.choice(len(points), cfg.patches_per_step, replace=False)]:
        patch = _patch(points, seed, cfg, tree)
        centre, scale = normalise(patch)
        q = midpoint_interpolation(patch, ratio)
        q = q[rng.choice(len(q), ratio * len(patch), replace=len(q) < ratio * len(patch))]
        q = (q - centre) / scale + rng.normal(0.0, cfg.query_noise, q.shape)
        targets.append(gt_tree.query(q * scale + centre)[0] / scale)
        patches.append((patch - centre) / scale)
        queries.append(q)
    pred = net(torch.as_tensor(np.stack(patches), dtype=torch.float32),
               torch.as_tensor(np.stack(queries), dtype=torch.float32))
    return (pred - torch.as_tensor(np.stack(targets), dtype=torch.float32)).abs().sum(1).mean()


# ----------------------------------------------------------------------------------- test
def reconstruct(net: P2PNet, points, n_out: int, eta: float | None = None) -> np.ndarray:
    """Upsample one (gated) frame to ``n_out`` points: interpolate, then descend on d(x); (n_out, 3).

    ``eta`` overrides the config's descent step (0: midpoint interpolation alone).
    """
    cfg = net.cfg
    eta = cfg.eta if eta is None else float(eta)
    p = as_cloud(points, "the frame", min_points=4)
    ratio = max(1, int(np.ceil(n_out / len(p))))
    x = midpoint_interpolation(p, ratio)
    if len(x) < n_out:  # too few distinct midpoints: keep the input too
        x = np.concatenate([x, p])
    x = farthest_points(x, n_out)
    n_seeds = int(np.ceil(3 * len(p) / cfg.patch_points))
    seeds = farthest_points(p, n_seeds)
    owner = cKDTree(seeds).query(x)[1]
    tree, out = cKDTree(p), x.copy()
    net.eval()
    for s, seed in enumerate(seeds):
        mine = np.flatnonzero(owner == s)
        if len(mine) == 0:
            continue
        patch = _patch(p, seed, cfg, tree)
        centre, scale = normalise(patch)
        pt = torch.as_tensor((patch - centre) / scale, dtype=torch.float32)[None]
        q = torch.as_tensor((x[mine] - centre) / scale, dtype=torch.float32)[None]
        with torch.no_grad():
            feats = net.encode(pt)
        for _ in range(cfg.iterations):
            q.requires_grad_(True)
            d = net(pt, q, feats)
            (grad,) = torch.autograd.grad(d.sum(), q)
            q = (q - eta * grad).detach()
        out[mine] = q[0].numpy().astype(np.float64) * scale + centre
    return out
