"""The reconstruction network: condition encoder, spatial-temporal attention, noise U-Net (Sec. IV).

One code path for every variant of Table II (and PUDM's network), chosen by ``ModelConfig``:

======== ======================== ===================== ==================================
variant  condition per stage       temporal attn (eq. 4) spatial attn (eq. 5)
======== ======================== ===================== ==================================
lidiff   nearest condition voxel   -                     -
ours_t   nearest condition voxel   yes                   -
ours_s   nearest condition voxel   -                     yes
ours     nearest condition voxel   yes                   yes
pudm     nearest condition voxel   -                     -   (global DDPM, normalised coords)
======== ======================== ===================== ==================================

* Condition encoder eps_c: a sparse U-Net encoder (stem + 4 strided stages) run on X_i and, for
  the temporal variants, on X_{i-1} (already moved into frame i's coordinates) in the same batch.
* Temporal attention (eq. 4) at the bottleneck (stride 16): Q from F_i, K and V from F_{i-1};
  F_c = MLP(attn) + F_i.
* Noise network eps_n: sparse U-Net (stem, 4 encoder stages, 4 decoder stages with skips). A
  sinusoidal timestep embedding and the matched condition feature modulate every one of the 8
  stages (LiDiff's fusion, ``x * (1 + MLP([tau, c]))``). With ``cond_match="per_level"`` each voxel
  takes the condition voxel of its own stride (plus the relative offset) instead of LiDiff's
  bottleneck feature: the prototype's main lever (docs/model.md, "Per-level condition match").
* Spatial attention (eq. 5) after the encoder: Q from the noisy bottleneck F_n, K and V from F_c;
  F_f = F_n + MLP(attn) goes to the decoder.
* Point branch (beyond the paper, docs/model.md, "Point branch"; SPVConv's
  point-voxel design): the voxel U-Net gives every point of a voxel the same feature, which is
  coarse against the small-t noise. Each noisy point also sees its offset inside its voxel and
  the offsets to its ``point_knn`` nearest input points (in voxel units, nearest first), with the
  timestep embedding, through a per-point MLP; its output is added to the point's voxel feature
  before the head. Every variant has it (one code path); ``point_knn = 0`` gives LiDiff's head.

Deviation, documented: the paper's Ours-S *replaces* LiDiff's nearest-condition fusion by the
spatial attention; here the attention is *added* to it, because without per-stage conditioning
the decoder sees the condition only through the 8 m bottleneck (the prototype's round 1 lost
0.03 m CD that way). The attention blocks are designed from the paper's text (the authors' code is
not public): full multi-head attention over the bottleneck voxels of one frame, with a learned
encoding of the voxel positions added to queries and keys, a zero-initialised output projection
and a feed-forward residual; ``attention_depth`` blocks are stacked.

Condition dropout (classifier-free guidance, eq. 6): for a dropped batch item every condition
feature, offset and attention key/value is zero (an empty condition).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree
from torch import nn

from studyutils.recon import sparse
from studyutils.recon.threads import query_workers, single_thread
from studyutils.study.config import ModelConfig

OFFSET_CLAMP = 8.0
"""Relative offsets to the matched condition voxel are clamped to +-8 voxels of that level."""
KNN_CLAMP = 4.0
"""The point branch's offsets to the nearest input points are clamped to +-4 finest voxels."""


KEY_BITS = 20
"""Voxel indices below 2**20 per axis pack into one int64 key (the match memo is kept per batch item)."""


def _voxel_keys(indices: np.ndarray) -> np.ndarray | None:
    """(V, 4) [batch, i, j, k] -> (V,) int64 keys of (i, j, k), or None where they do not fit."""
    ijk = indices[:, 1:].astype(np.int64)
    if len(ijk) and (ijk.min() < 0 or ijk.max() >= 2**KEY_BITS):
        return None
    return (ijk[:, 0] << (2 * KEY_BITS)) | (ijk[:, 1] << KEY_BITS) | ijk[:, 2]


def _memo_query(memo: dict, keys: np.ndarray | None, pos: np.ndarray, tree) -> np.ndarray:
    """Nearest-neighbour indices of ``pos`` in ``tree``, from ``memo`` (sorted keys -> answers)
    where a query's key was seen before, from the tree for the others (then added to memo)."""
    if keys is None:
        return tree.query(pos, workers=query_workers())[1]
    known, answers = memo.get("keys"), memo.get("answers")
    out = np.empty(len(keys), dtype=np.int64)
    if known is None or len(known) == 0:
        miss = np.ones(len(keys), bool)
    else:
        at = np.minimum(np.searchsorted(known, keys), len(known) - 1)
        miss = known[at] != keys
        hit = ~miss
        out[hit] = answers[at[hit]]
    if miss.any():
        new = tree.query(pos[miss], workers=query_workers())[1].astype(np.int64)
        out[miss] = new
        k_all = np.concatenate([known, keys[miss]]) if known is not None else keys[miss]
        a_all = np.concatenate([answers, new]) if answers is not None else new
        order = np.argsort(k_all, kind="stable")
        memo["keys"], memo["answers"] = k_all[order], a_all[order]
    return out


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding (B,) -> (B, dim): ``[sin(t f_i), cos(t f_i)]``, f_i = 10000^(-i/(half-1))."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / max(half - 1, 1))
    args = t.float()[:, None] * freqs[None]
    return torch.cat([torch.sin(args), torch.cos(args)], dim=1)


class Film(nn.Module):
    """``x * (1 + MLP([tau, c]))`` per voxel; the last layer starts at zero (identity)."""

    def __init__(self, channels: int, time_dim: int, cond_dim: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(time_dim + cond_dim, channels), nn.LeakyReLU(0.1),
                                 nn.Linear(channels, channels))
        nn.init.zeros_(self.net[2].weight)
        nn.init.zeros_(self.net[2].bias)

    def forward(self, x, tau: torch.Tensor, cond: torch.Tensor):
        return x.replace_feature(x.features * (1 + self.net(torch.cat([tau, cond], 1))))


class CrossAttention(nn.Module):
    """Multi-head cross-attention of query voxels on key/value voxels, with position encodings.

    ``out = q + W_o SDPA(W_q (q + P(x_q)), W_k (kv + P(x_kv)), W_v kv)``, then a feed-forward
    residual. ``W_v`` and ``W_o`` carry no bias, so an all-zero (dropped) condition adds nothing
    through the attention.
    """

    def __init__(self, dim: int, heads: int, pos_scale_m: float):
        super().__init__()
        self.heads = heads if dim % heads == 0 else 1
        self.pos_scale = pos_scale_m
        self.pos = nn.Sequential(nn.Linear(3, dim), nn.LeakyReLU(0.1), nn.Linear(dim, dim))
        self.q, self.k = nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.v, self.o = nn.Linear(dim, dim, bias=False), nn.Linear(dim, dim, bias=False)
        nn.init.zeros_(self.o.weight)
        self.ffn = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, 2 * dim), nn.GELU(), nn.Linear(2 * dim, dim))
        nn.init.zeros_(self.ffn[3].weight)
        nn.init.zeros_(self.ffn[3].bias)

    def weights(self, q, q_pos, kv, kv_pos) -> torch.Tensor:
        """The attention weights (Nq, Nk), averaged over heads (what each query looks at)."""
        h, c = self.heads, q.shape[1]
        split = lambda a: a.view(a.shape[0], h, c // h).transpose(0, 1)  # noqa: E731
        qq = split(self.q(q + self.pos(q_pos / self.pos_scale)))
        kk = split(self.k(kv + self.pos(kv_pos / self.pos_scale)))
        return torch.softmax(qq @ kk.transpose(1, 2) / math.sqrt(c // h), dim=-1).mean(0)

    def forward(self, q, q_pos, kv, kv_pos):
        """q (Nq, C), q_pos (Nq, 3) m; kv (Nk, C), kv_pos (Nk, 3) m -> (Nq, C)."""
        h, c = self.heads, q.shape[1]
        split = lambda a: a.view(a.shape[0], h, c // h).transpose(0, 1)  # noqa: E731  (h, N, c/h)
        qq = split(self.q(q + self.pos(q_pos / self.pos_scale)))
        kk = split(self.k(kv + self.pos(kv_pos / self.pos_scale)))
        vv = split(self.v(kv))
        att = F.scaled_dot_product_attention(qq[None], kk[None], vv[None])[0]  # (h, Nq, c/h)
        out = q + self.o(att.transpose(0, 1).reshape(q.shape[0], c))
        return out + self.ffn(out)


class AttentionStack(nn.Module):
    """``depth`` cross-attention blocks applied per batch item (full attention within a frame)."""

    def __init__(self, dim: int, heads: int, depth: int, pos_scale_m: float):
        super().__init__()
        self.blocks = nn.ModuleList(CrossAttention(dim, heads, pos_scale_m) for _ in range(depth))

    def forward(self, q, q_pos, q_batch, kv, kv_pos, kv_batch, batch_size: int):
        out = q.clone()
        for b in range(batch_size):
            qi, ki = q_batch == b, kv_batch == b
            if not qi.any() or not ki.any():
                continue
            x = q[qi]
            for block in self.blocks:
                x = block(x, q_pos[qi], kv[ki], kv_pos[ki])
            out[qi] = x
        return out


class ConditionEncoder(nn.Module):
    """eps_c: stem + 4 strided stages; returns the sparse tensors of levels 0..4."""

    def __init__(self, widths):
        super().__init__()
        w = widths
        self.stem = sparse.spconv.SparseSequential(sparse.ConvBlock(6, w[0], "c0"), sparse.ConvBlock(w[0], w[0], "c0"))
        self.stages = nn.ModuleList(
            sparse.spconv.SparseSequential(sparse.Down(w[l - 1], f"cd{l}"), sparse.ResidualBlock(w[l - 1], w[l], f"c{l}"))
            for l in range(1, 5))

    def forward(self, x):
        levels = [self.stem(x)]
        for stage in self.stages:
            levels.append(stage(levels[-1]))
        return levels


class DiffusionNet(nn.Module):
    """The noise-prediction network eps_theta(x_t, X_i, X_{i-1}, t) for every variant.

    Call with :meth:`forward`; all point sets are concatenated over the batch with a batch index.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        w, td = cfg.widths, cfg.time_dim
        self.encoder = ConditionEncoder(w)
        self.time = nn.Sequential(nn.Linear(td, td), nn.LeakyReLU(0.1), nn.Linear(td, td))
        cdim = (lambda l: w[l] + 3) if cfg.cond_match == "per_level" else (lambda l: w[4] + 3)
        self.stem = sparse.spconv.SparseSequential(sparse.ConvBlock(6, w[0], "n0"), sparse.ConvBlock(w[0], w[0], "n0"))
        self.enc_film = nn.ModuleList(Film(w[l], td, cdim(l)) for l in range(4))            # at levels 0..3
        self.enc = nn.ModuleList(
            sparse.spconv.SparseSequential(sparse.Down(w[l - 1], f"nd{l}"), sparse.ResidualBlock(w[l - 1], w[l], f"n{l}"))
            for l in range(1, 5))
        self.dec_film = nn.ModuleList(Film(w[l], td, cdim(l)) for l in range(4, 0, -1))     # at levels 4..1
        self.up = nn.ModuleList(sparse.Up(w[l], w[l - 1], f"nd{l}") for l in range(4, 0, -1))
        self.dec = nn.ModuleList(sparse.ResidualBlock(2 * w[l - 1], w[l - 1], f"n{l - 1}") for l in range(4, 0, -1))
        coarse = cfg.voxel_m * 16
        self.temporal = AttentionStack(w[4], cfg.attention_heads, cfg.attention_depth, 8 * coarse) if cfg.temporal else None
        self.spatial = AttentionStack(w[4], cfg.attention_heads, cfg.attention_depth, 8 * coarse) if cfg.spatial else None
        self.head = nn.Sequential(nn.Linear(w[0] + 3, 32), nn.LeakyReLU(0.1), nn.Linear(32, 3))
        k = cfg.point_knn
        self.point = nn.Sequential(nn.Linear(3 + 3 * k + 1 + td, 2 * w[0]), nn.LeakyReLU(0.1),
                                   nn.Linear(2 * w[0], 2 * w[0]), nn.LeakyReLU(0.1),
                                   nn.Linear(2 * w[0], w[0])) if k > 0 else None

    # -------------------------------------------------------------------------------- helpers
    @staticmethod
    def _key_trees(key_idx, key_pos, batch_size) -> list:
        """Per batch item: (indices of its key voxels, a KD-tree of their positions), or None."""
        kb, kp = key_idx[:, 0].cpu().numpy(), key_pos.detach().cpu().numpy()
        out = []
        for b in range(batch_size):
            ki = np.flatnonzero(kb == b)
            out.append((ki, cKDTree(kp[ki])) if len(ki) else None)
        return out

    @staticmethod
    def _match(query_idx, query_pos, trees, memo: dict | None = None, skip=None):
        """For every query voxel, the index of the nearest key voxel of the same batch item.

        ``memo`` (optional, a dict kept with the condition state): the answers already found for
        query voxels of the same level, keyed by their indices; only new voxels are looked up.
        A KD-tree answers each query independently, so the result is the same with or without it.
        ``skip`` (B,) bool: items whose answer is not needed (left at 0).
        """
        out = torch.zeros(len(query_idx), dtype=torch.long)
        qidx, qp = query_idx.cpu().numpy(), query_pos.detach().cpu().numpy()
        qb = qidx[:, 0]
        keys = _voxel_keys(qidx) if memo is not None else None
        for b, tree in enumerate(trees):
            if tree is None or (skip is not None and bool(skip[b])):
                continue
            qi = np.flatnonzero(qb == b)
            if len(qi) == 0:
                continue
            if keys is None:
                _, nn_idx = tree[1].query(qp[qi], workers=query_workers())
            else:
                nn_idx = _memo_query(memo.setdefault(b, {}), keys[qi], qp[qi], tree[1])
            out[torch.from_numpy(qi)] = torch.from_numpy(tree[0][nn_idx])
        return out.to(query_idx.device)

    def _cond_for(self, x, level, cond_state, origin, voxel_m, keep, cache: dict | None = None):
        """Matched condition feature + relative offset (V, C + 3) for the voxels of ``x``.

        ``cache`` (one forward pass): the result per level, reused when the same sites come back
        (the decoder's levels 3..1 are the encoder's sites). Items with ``keep == 0`` (a dropped
        condition) get zeros without being matched.
        """
        if cache is not None and level in cache and torch.equal(cache[level][0], x.indices):
            return cache[level][1]
        src = level if self.cfg.cond_match == "per_level" else 4
        c, cond_pos = cond_state["levels"][src], cond_state["pos"]
        pos = sparse.level_centres(x.indices, level, voxel_m, origin)
        memo = cond_state.setdefault("match_memo", {}).setdefault(
            (level, src, float(voxel_m), tuple(origin.tolist())), {}) if "trees" in cond_state else None
        idx = self._match(x.indices, pos, cond_state["trees"][src], memo, skip=(keep == 0).tolist())
        size = voxel_m * 2**src
        offset = ((pos - cond_pos[src][idx]) / size).clamp(-OFFSET_CLAMP, OFFSET_CLAMP) / OFFSET_CLAMP
        feat = torch.cat([c.features[idx], offset], 1)
        feat = feat * keep[x.indices[:, 0].long()][:, None]
        if cache is not None:
            cache[level] = (x.indices, feat)
        return feat

    # -------------------------------------------------------------------------------- forward
    def forward(self, x_t: torch.Tensor, x_batch: torch.Tensor, cond: torch.Tensor, cond_batch: torch.Tensor,
                prev: torch.Tensor | None, prev_batch: torch.Tensor | None, t: torch.Tensor,
                drop: torch.Tensor, voxel_m: float | None = None, scale_m: float = 50.0,
                origin: torch.Tensor | None = None, cond_state: dict | None = None) -> torch.Tensor:
        """Predict the noise of every point of x_t.

        Parameters
        ----------
        x_t : (P, 3) noisy points; x_batch (P,) their batch index (0..B-1).
        cond : (Q, 3) the condition frame X_i; cond_batch (Q,).
        prev : (R, 3) X_{i-1} in frame i's coordinates, or None (used by the temporal variants).
        t : (B,) int timesteps; drop : (B,) bool, True where the condition is dropped.
        voxel_m, scale_m : grid size and feature scale (PUDM passes its normalised units).
        origin : (3,) grid origin shared by every tensor; default: below all the points given.
        cond_state : the output of :meth:`condition` for the same condition, batch and origin:
            the condition branch is then not recomputed (it does not change during sampling).

        Returns
        -------
        (P, 3) predicted noise.
        """
        dev = next(self.parameters()).device  # inputs may live on the CPU; the net where it was put
        to = lambda a: None if a is None else a.to(dev)  # noqa: E731
        voxel_m = voxel_m or self.cfg.voxel_m
        if origin is None:
            sets = [x_t, cond] + ([prev] if prev is not None and self.temporal is not None else [])
            origin = sparse.grid_origin(sets, voxel_m)
        with single_thread():
            if cond_state is None:
                cond_state = self._condition(to(cond), to(cond_batch), to(prev), to(prev_batch), len(t),
                                             voxel_m, to(origin), scale_m)
            out = self._forward(to(x_t), to(x_batch), to(t), to(drop), voxel_m, scale_m, to(origin), cond_state)
        return out.to(x_t.device)

    @torch.no_grad()
    def condition(self, cond, cond_batch, prev, prev_batch, batch_size: int, origin: torch.Tensor,
                  voxel_m: float | None = None, scale_m: float = 50.0) -> dict:
        """The condition branch alone (encoder and temporal attention), to reuse across solver steps."""
        dev = next(self.parameters()).device
        to = lambda a: None if a is None else a.to(dev)  # noqa: E731
        with single_thread():
            return self._condition(to(cond), to(cond_batch), to(prev), to(prev_batch), batch_size,
                                   voxel_m or self.cfg.voxel_m, to(origin), scale_m)

    def _condition(self, cond, cond_batch, prev, prev_batch, bsz, voxel_m, origin, scale_m) -> dict:
        # condition encoder on X_i (items 0..B-1) and X_{i-1} (items B..2B-1) in one batch
        use_prev = self.temporal is not None and prev is not None
        c_pts = torch.cat([cond, prev]) if use_prev else cond
        c_bat = torch.cat([cond_batch, prev_batch + bsz]) if use_prev else cond_batch
        cv = sparse.voxelize(c_pts, c_bat, 2 * bsz if use_prev else bsz, voxel_m, origin, scale_m)
        c_all = self.encoder(cv.tensor())
        cur = [c.indices[:, 0] < bsz for c in c_all]
        cond_levels = [self._subset(c, m) for c, m in zip(c_all, cur)]
        cond_pos = [sparse.level_centres(c.indices, l, voxel_m, origin) for l, c in enumerate(cond_levels)]
        if use_prev:  # eq. 4 at the bottleneck: F_c = F_i + MLP(attn(Q=F_i, K,V=F_{i-1}))
            c4 = c_all[4]
            pm = ~cur[4]
            pos4 = sparse.level_centres(c4.indices, 4, voxel_m, origin)
            fused = self.temporal(cond_levels[4].features, cond_pos[4], cond_levels[4].indices[:, 0],
                                  c4.features[pm], pos4[pm], c4.indices[pm, 0] - bsz, bsz)
            cond_levels[4] = cond_levels[4].replace_feature(fused)
        trees = [self._key_trees(c.indices, pos, bsz) for c, pos in zip(cond_levels, cond_pos)]
        cb = cond_batch.cpu().numpy()
        points = [cond[torch.from_numpy(np.flatnonzero(cb == b))].detach().cpu().numpy() for b in range(bsz)]
        point_trees = [cKDTree(p) if len(p) else None for p in points] if self.point is not None else None
        return {"levels": cond_levels, "pos": cond_pos, "trees": trees, "points": points, "point_trees": point_trees}

    def _point_features(self, x_t, x_batch, xv, tau, keep, cond_state, voxel_m) -> torch.Tensor:
        """The point branch's input (P, 3 + 3k + 1 + td): offset in the voxel, the offsets to the
        k nearest input points of the same item (voxel units, clamped, nearest first; zero for a
        dropped condition), a keep flag, and the timestep embedding."""
        k = self.cfg.point_knn
        xp, xb = x_t.detach().cpu().numpy(), x_batch.cpu().numpy()
        knn = np.zeros((len(xp), k, 3), np.float32)
        for b, tree in enumerate(cond_state["point_trees"]):
            qi = np.flatnonzero(xb == b)
            if len(qi) == 0 or tree is None or not keep[b]:
                continue
            kk = min(k, tree.n)
            _, idx = tree.query(xp[qi], k=kk, workers=query_workers())
            idx = idx.reshape(len(qi), kk)
            knn[qi, :kk] = cond_state["points"][b][idx] - xp[qi, None, :]
        knn = torch.from_numpy(knn).to(x_t.device) / voxel_m
        knn = knn.clamp(-KNN_CLAMP, KNN_CLAMP).reshape(len(xp), 3 * k) / KNN_CLAMP
        pb = x_batch.long()
        return torch.cat([xv.point_offset, knn, keep[pb][:, None], tau[pb]], 1)

    def _forward(self, x_t, x_batch, t, drop, voxel_m, scale_m, origin, cond_state):
        bsz = len(t)
        keep = (~drop).float()
        cond_levels, cond_pos = cond_state["levels"], cond_state["pos"]
        tau = self.time(timestep_embedding(t, self.cfg.time_dim))  # (B, td)

        xv = sparse.voxelize(x_t, x_batch, bsz, voxel_m, origin, scale_m)
        x = self.stem(xv.tensor())
        skips, cond_cache = [], {}
        for l in range(4):  # encoder stages 1..4, each modulated at its input level l
            x = self.enc_film[l](x, tau[x.indices[:, 0].long()],
                                 self._cond_for(x, l, cond_state, origin, voxel_m, keep, cond_cache))
            skips.append(x)
            x = self.enc[l](x)
        if self.spatial is not None:  # eq. 5: F_f = F_n + MLP(attn(Q=F_n, K,V=F_c))
            npos = sparse.level_centres(x.indices, 4, voxel_m, origin)
            kv = cond_levels[4].features * keep[cond_levels[4].indices[:, 0].long()][:, None]
            x = x.replace_feature(self.spatial(x.features, npos, x.indices[:, 0], kv, cond_pos[4],
                                               cond_levels[4].indices[:, 0], bsz))
        for k, l in enumerate(range(4, 0, -1)):  # decoder stages, modulated at their input level
            x = self.dec_film[k](x, tau[x.indices[:, 0].long()],
                                 self._cond_for(x, l, cond_state, origin, voxel_m, keep, cond_cache))
            x = self.up[k](x)
            x = x.replace_feature(torch.cat([x.features, skips[l - 1].features], 1))
            x = self.dec[k](x)
        feat = x.features[xv.point_voxel]
        if self.point is not None:  # the point branch, fused with the voxel features
            feat = feat + self.point(self._point_features(x_t, x_batch, xv, tau, keep, cond_state, voxel_m))
        return self.head(torch.cat([feat, xv.point_offset], 1))

    @staticmethod
    def _subset(x, mask):
        """The sites of a sparse tensor where ``mask`` holds (features and indices only)."""
        return sparse.spconv.SparseConvTensor(x.features[mask], x.indices[mask], x.spatial_shape, x.batch_size)


def count_parameters(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())
