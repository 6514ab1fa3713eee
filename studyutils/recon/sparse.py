"""Sparse 3-D convolutions on spconv: voxelisation, the MinkUNet-style blocks, slicing.

LiDiff builds on MinkowskiEngine, which no longer builds; spconv's layers map onto it one to
one (docs/model.md, "Sparse U-Net"):

* ``SubMConv3d(k=3)``          ME's stride-1 conv (output sites = input sites, "submanifold");
* ``SparseConv3d(k=2, s=2)``   ME's strided conv: site ``c -> floor(c / 2)``;
* ``SparseInverseConv3d(k=2)`` ME's transposed conv back onto the cached finer sites, which is
  what lines the skip connections up.

Convolutions carry no bias (ME's default; spconv's CPU build refuses ``bias=True``). Batch norm is
a plain ``BatchNorm1d`` over all voxels of the batch.

spconv 2.3.8's CPU backward calls ``torch.cuda.current_stream()`` unconditionally (spconv #366);
:func:`_patch_spconv_cpu_backward` is the one place that patches it, applied on import when CUDA
is absent.

Every sparse forward and backward runs on one torch thread: spconv's CPU convolutions race with
more (measured, :mod:`studyutils.recon.threads`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

import spconv.pytorch as spconv
import spconv.pytorch.ops as _spconv_ops


def _patch_spconv_cpu_backward() -> None:
    """spconv's backward asks CUDA for its current stream; on a CPU-only torch there is none."""
    if not torch.cuda.is_available():
        _spconv_ops.get_current_stream = lambda: 0


_patch_spconv_cpu_backward()


N_LEVELS = 5
"""Levels of the U-Net: stride 1 (level 0, the stem) down to stride 16 (level 4, the bottleneck)."""


@dataclass
class Voxels:
    """Points of a batch quantised onto one voxel grid.

    Attributes
    ----------
    indices : (V, 4) int32, [batch, i, j, k] voxel indices (spconv's layout)
    features : (V, F) float32 input features of each voxel
    point_voxel : (P,) int64, the voxel of each input point
    point_offset : (P, 3) float32, each point's offset from its voxel centre, in voxel units
    centres : (V, 3) float32, voxel centres in metres (the grid's frame)
    spatial_shape : [3] ints, multiples of 16
    batch_size : int
    """

    indices: torch.Tensor
    features: torch.Tensor
    point_voxel: torch.Tensor
    point_offset: torch.Tensor
    centres: torch.Tensor
    spatial_shape: list
    batch_size: int

    def tensor(self) -> spconv.SparseConvTensor:
        return spconv.SparseConvTensor(self.features, self.indices, self.spatial_shape, self.batch_size)


def grid_origin(point_sets: list[torch.Tensor], voxel_m: float, margin_voxels: int = 2) -> torch.Tensor:
    """A common grid origin (3,) below every point of every set, aligned to 16 voxels."""
    lo = torch.stack([p.min(0).values for p in point_sets if len(p)]).min(0).values
    step = voxel_m * 2 ** (N_LEVELS - 1)
    return torch.floor(lo / step) * step - margin_voxels * step


def voxelize(points: torch.Tensor, batch: torch.Tensor, batch_size: int, voxel_m: float,
             origin: torch.Tensor, scale_m: float = 50.0) -> Voxels:
    """Quantise points onto the grid: ``floor((p - origin) / voxel)``, features averaged per voxel.

    Parameters
    ----------
    points : (P, 3) float32, metres; batch : (P,) int64 batch index of each point.
    origin : (3,) grid origin from :func:`grid_origin` (shared by all tensors that are matched).
    scale_m : divides the mean position in the features (keeps them of order one).

    Features per voxel (6): the mean offset of its points from the voxel centre (voxel units) and
    the mean position / ``scale_m``. LiDiff uses the raw mean xyz (its UNWEIGHTED_AVERAGE
    quantisation); the split keeps the fine position visible after batch norm.
    """
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (P, 3), got {tuple(points.shape)}")
    if len(points) == 0:
        raise ValueError("cannot voxelise an empty point cloud")
    if not torch.isfinite(points).all():
        raise ValueError("points hold NaN or inf")
    rel = (points - origin) / voxel_m
    ijk = torch.floor(rel).long()
    if (ijk < 0).any():
        raise ValueError("points lie below the grid origin")
    shape = (ijk.max(0).values + 1 + 2 ** (N_LEVELS - 1)) // 2 ** (N_LEVELS - 1) * 2 ** (N_LEVELS - 1)
    key = ((batch * shape[0] + ijk[:, 0]) * shape[1] + ijk[:, 1]) * shape[2] + ijk[:, 2]
    uniq, inverse = torch.unique(key, return_inverse=True)
    n_vox = len(uniq)
    dev = points.device
    count = torch.zeros(n_vox, device=dev).index_add_(0, inverse, torch.ones(len(points), device=dev))
    offset = (rel - ijk.float() - 0.5).float()
    mean_off = torch.zeros(n_vox, 3, device=dev).index_add_(0, inverse, offset) / count[:, None]
    mean_pos = torch.zeros(n_vox, 3, device=dev).index_add_(0, inverse, points.float()) / count[:, None]
    b = uniq // (shape[0] * shape[1] * shape[2])
    r = uniq % (shape[0] * shape[1] * shape[2])
    i, j, k = r // (shape[1] * shape[2]), (r // shape[2]) % shape[1], r % shape[2]
    indices = torch.stack([b, i, j, k], 1).int()
    centres = (torch.stack([i, j, k], 1).float() + 0.5) * voxel_m + origin
    feats = torch.cat([mean_off, mean_pos / scale_m], 1)
    return Voxels(indices, feats, inverse, offset, centres.float(), [int(s) for s in shape], batch_size)


def level_centres(indices: torch.Tensor, level: int, voxel_m: float, origin: torch.Tensor) -> torch.Tensor:
    """Centres (V, 3) in metres of the sites of a tensor at ``level`` (stride 2**level)."""
    size = voxel_m * 2**level
    return (indices[:, 1:].float() + 0.5) * size + origin


class BNReLU(spconv.SparseModule):
    def __init__(self, channels: int, relu: bool = True):
        super().__init__()
        self.bn = nn.BatchNorm1d(channels)
        self.relu = relu

    def forward(self, x: spconv.SparseConvTensor) -> spconv.SparseConvTensor:
        f = self.bn(x.features)
        return x.replace_feature(torch.relu(f) if self.relu else f)


class ConvBlock(spconv.SparseModule):
    """SubM conv 3 -> BN -> ReLU (ME's BasicConvolutionBlock, stride 1)."""

    def __init__(self, c_in: int, c_out: int, key: str):
        super().__init__()
        self.net = spconv.SparseSequential(spconv.SubMConv3d(c_in, c_out, 3, bias=False, indice_key=key),
                                           BNReLU(c_out))

    def forward(self, x):
        return self.net(x)


class ResidualBlock(spconv.SparseModule):
    """conv3 -> BN -> ReLU -> conv3 -> BN, plus a (1x1 conv + BN) shortcut when widths differ."""

    def __init__(self, c_in: int, c_out: int, key: str):
        super().__init__()
        self.body = spconv.SparseSequential(
            spconv.SubMConv3d(c_in, c_out, 3, bias=False, indice_key=key), BNReLU(c_out),
            spconv.SubMConv3d(c_out, c_out, 3, bias=False, indice_key=key), BNReLU(c_out, relu=False))
        self.short = None if c_in == c_out else spconv.SparseSequential(
            spconv.SubMConv3d(c_in, c_out, 1, bias=False, indice_key=key + "_1x1"), BNReLU(c_out, relu=False))

    def forward(self, x):
        out = self.body(x)
        skip = x if self.short is None else self.short(x)
        return out.replace_feature(torch.relu(out.features + skip.features))


class Down(spconv.SparseModule):
    """Strided conv k=2, s=2 (keeps the width) -> BN -> ReLU; caches its site map under ``key``."""

    def __init__(self, c: int, key: str):
        super().__init__()
        self.net = spconv.SparseSequential(spconv.SparseConv3d(c, c, 2, stride=2, bias=False, indice_key=key),
                                           BNReLU(c))

    def forward(self, x):
        return self.net(x)


class Up(spconv.SparseModule):
    """Transposed conv k=2 onto the finer sites cached by the :class:`Down` of the same ``key``."""

    def __init__(self, c_in: int, c_out: int, key: str):
        super().__init__()
        self.net = spconv.SparseSequential(spconv.SparseInverseConv3d(c_in, c_out, 2, bias=False, indice_key=key),
                                           BNReLU(c_out))

    def forward(self, x):
        return self.net(x)
