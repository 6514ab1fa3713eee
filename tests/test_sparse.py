"""spconv layers against dense torch conv3d on small grids: forward and gradients (float64)."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

import spconv.pytorch as spconv
from studyutils.recon import sparse, threads


def _random_sites(rng, shape=(8, 8, 8), n=60):
    flat = rng.choice(np.prod(shape), size=n, replace=False)
    return np.stack(np.unravel_index(flat, shape), 1)


def _dense(feats, sites, shape, c):
    d = torch.zeros(1, c, *shape, dtype=feats.dtype)
    d[0, :, sites[:, 0], sites[:, 1], sites[:, 2]] = feats.T
    return d


@pytest.mark.parametrize("kind", ["subm", "down"])
def test_sparse_conv_matches_dense_conv3d(kind):
    rng = np.random.default_rng(0)
    shape, cin, cout = (8, 8, 8), 3, 4
    sites = _random_sites(rng, shape)
    idx = torch.from_numpy(np.column_stack([np.zeros(len(sites)), sites])).int()
    feats = torch.from_numpy(rng.normal(size=(len(sites), cin)))
    feats_s = feats.clone().requires_grad_(True)
    feats_d = feats.clone().requires_grad_(True)
    if kind == "subm":
        conv = spconv.SubMConv3d(cin, cout, 3, bias=False, indice_key="t").double()
    else:
        conv = spconv.SparseConv3d(cin, cout, 2, stride=2, bias=False, indice_key="t").double()
    # spconv stores weights as (cout, k, k, k, cin); dense conv3d wants (cout, cin, k, k, k)
    w_dense = conv.weight.detach().permute(0, 4, 1, 2, 3).clone().requires_grad_(True)
    with threads.single_thread():
        out_s = conv(spconv.SparseConvTensor(feats_s, idx, list(shape), 1))
    dense_in = _dense(feats_d, sites, shape, cin)
    if kind == "subm":
        out_d = F.conv3d(dense_in, w_dense, padding=1)
        sel = sites  # submanifold: outputs only at the input sites
    else:
        out_d = F.conv3d(dense_in, w_dense, stride=2)
        sel = out_s.indices[:, 1:].long().numpy()
    got = out_s.features
    ref = out_d[0, :, sel[:, 0], sel[:, 1], sel[:, 2]].T
    if kind == "down":  # output sites are floor(c / 2) of the inputs
        np.testing.assert_array_equal(np.unique(sites // 2, axis=0), np.unique(sel, axis=0))
    torch.testing.assert_close(got, ref, rtol=1e-10, atol=1e-10)
    g = torch.from_numpy(rng.normal(size=got.shape))
    with threads.single_thread():  # the backward races too
        (got * g).sum().backward()
    (ref * g).sum().backward()
    torch.testing.assert_close(feats_s.grad, feats_d.grad, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(conv.weight.grad.permute(0, 4, 1, 2, 3), w_dense.grad, rtol=1e-10, atol=1e-10)


def test_inverse_conv_returns_to_the_cached_sites():
    rng = np.random.default_rng(1)
    sites = _random_sites(rng)
    idx = torch.from_numpy(np.column_stack([np.zeros(len(sites)), sites])).int()
    x = spconv.SparseConvTensor(torch.randn(len(sites), 4), idx, [8, 8, 8], 1)
    down, up = sparse.Down(4, "k"), sparse.Up(4, 6, "k")
    y = up(down(x))
    assert y.features.shape == (len(sites), 6)
    torch.testing.assert_close(y.indices, x.indices)


def test_voxelize_averages_and_maps_points():
    pts = torch.tensor([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [1.2, 0.1, 0.1], [0.1, 0.1, 0.1]])
    batch = torch.tensor([0, 0, 0, 1])
    origin = torch.zeros(3)
    v = sparse.voxelize(pts, batch, 2, 0.5, origin)
    assert len(v.indices) == 3  # two voxels in item 0, one in item 1
    assert v.point_voxel[0] == v.point_voxel[1] != v.point_voxel[2]
    first = v.point_voxel[0]
    torch.testing.assert_close(v.features[first, 3:] * 50.0, torch.tensor([0.2, 0.2, 0.2]))
    assert all(s % 16 == 0 for s in v.spatial_shape)
    with pytest.raises(ValueError, match="empty"):
        sparse.voxelize(torch.zeros(0, 3), torch.zeros(0, dtype=torch.long), 1, 0.5, origin)
    with pytest.raises(ValueError, match="NaN"):
        sparse.voxelize(torch.tensor([[float("nan"), 0, 0]]), torch.zeros(1, dtype=torch.long), 1, 0.5, origin)


def test_single_thread_guard_makes_multithreaded_subm_exact():
    # spconv's CPU SubMConv3d races with several torch threads; the guard must remove that
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        for seed in range(20):
            rng = np.random.default_rng(seed)
            sites = _random_sites(rng)
            idx = torch.from_numpy(np.column_stack([np.zeros(len(sites)), sites])).int()
            f = torch.from_numpy(rng.normal(size=(len(sites), 3)))
            conv = spconv.SubMConv3d(3, 4, 3, bias=False, indice_key="g").double()
            with threads.single_thread():
                got = conv(spconv.SparseConvTensor(f, idx, [8, 8, 8], 1)).features
            dense = F.conv3d(_dense(f, sites, (8, 8, 8), 3), conv.weight.detach().permute(0, 4, 1, 2, 3), padding=1)
            torch.testing.assert_close(got, dense[0, :, sites[:, 0], sites[:, 1], sites[:, 2]].T)
        assert torch.get_num_threads() == 2  # restored
    finally:
        torch.set_num_threads(n)


def test_query_workers_is_torchs_thread_count_outside_single_thread():
    n = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        assert threads.query_workers() == 2
        with threads.single_thread():
            assert torch.get_num_threads() == 1 and threads.query_workers() == 2
            with threads.single_thread():
                assert threads.query_workers() == 2
        assert torch.get_num_threads() == 2
        torch.set_num_threads(1)
        assert threads.query_workers() == 1
    finally:
        torch.set_num_threads(n)


def test_the_sampler_gives_the_same_points_on_one_thread_or_two(monkeypatch):
    """The KD-tree queries of the sampler (the condition match, the point branch, the start
    spread, the merge and the blend) take the process's threads; the points are the same bit for
    bit, with every weight random."""
    import dataclasses

    from studyutils.recon import gate, model
    from studyutils.recon.pipeline import Reconstructor
    from studyutils.study import config

    asked = []

    def recorded():
        asked.append(threads.query_workers())
        return asked[-1]

    monkeypatch.setattr(model, "query_workers", recorded)
    monkeypatch.setattr(gate, "query_workers", recorded)
    torch.manual_seed(0)
    rec = Reconstructor(dataclasses.replace(config.get_preset("quick").model, variant="ours"), 800, 3)
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for prm in rec.net.parameters():
            prm.copy_(0.3 * torch.randn(prm.shape, generator=gen))
    rng = np.random.default_rng(0)
    xy = rng.uniform(-25, 25, (1600, 2))
    cloud = np.column_stack([xy, 50 + 2 * np.sin(xy[:, 0] / 4)])
    c, p = rec.prepare(cloud[:800]), rec.prepare(cloud[800:])
    setting = rec.sampling.updated(sample_steps=2)
    n = torch.get_num_threads()
    out = {}
    try:
        for k in (1, 2):
            torch.set_num_threads(k)
            out[k] = rec.reconstruct(c, p, setting, torch.Generator().manual_seed(0))
    finally:
        torch.set_num_threads(n)
    assert 2 in asked and 1 in asked
    assert np.isfinite(out[1]).all() and np.array_equal(out[1], out[2])
