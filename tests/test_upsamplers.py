"""Grad-PU and PoinTr: shapes, the algorithm's pieces, training, checkpoints and clear errors."""

import numpy as np
import pytest
import torch

from studyutils.recon import gradpu, pointr, train, upsamplers
from studyutils.study.config import get_preset


def _frame(rng, m=120):
    xy = rng.uniform(-20, 20, (m, 2))
    return np.column_stack([xy, 50 + 0.05 * xy[:, 0] + np.sin(xy[:, 1] / 6)])


def test_midpoint_interpolation_gives_rn_midpoints_of_near_neighbours():
    rng = np.random.default_rng(0)
    f = _frame(rng, 60)
    out = gradpu.midpoint_interpolation(f, 4)
    assert out.shape == (240, 3) and np.isfinite(out).all()
    # every output is the midpoint of two inputs: 2 x out - some input is another input
    from scipy.spatial import cKDTree

    tree = cKDTree(f)
    pairs = [tree.query(2 * q - f, k=1)[0].min() for q in out[:20]]
    assert max(pairs) < 1e-9


def test_gradient_descent_moves_queries_onto_the_zero_set_of_the_distance():
    class Plane(gradpu.P2PNet):  # an exact distance field: |z| in patch units
        def forward(self, patch, queries, feats=None):
            return queries[..., 2].abs()

    net = Plane(gradpu.GradPUConfig(patch_points=64, feat_dim=8, growth=8, blocks=1, layers_per_block=1,
                                        iterations=40, eta=0.05))
    rng = np.random.default_rng(1)
    f = np.column_stack([rng.uniform(-10, 10, (200, 2)), rng.normal(0, 0.5, 200)])
    out = gradpu.reconstruct(net, f, 800)
    assert out.shape == (800, 3)
    # each step moves eta (in patch units) towards the patch's centre height: spread shrinks
    assert np.abs(out[:, 2] - np.median(out[:, 2])).mean() < 0.5 * np.abs(f[:, 2]).mean()


@pytest.mark.parametrize("method", ["gradpu", "pointr"])
def test_untrained_networks_return_rn_finite_points_near_the_frame(method):
    torch.manual_seed(0)
    cfg = get_preset("quick")
    net = upsamplers.build(method, upsamplers.METHODS[method].config_for("quick"), cfg)
    f = _frame(np.random.default_rng(2), 150)
    n_out = cfg.data.points_per_frame * cfg.data.gt_ratio
    out = upsamplers.reconstruct(net, f, n_out)
    assert out.shape == (n_out, 3) and np.isfinite(out).all()
    centre, radius = f.mean(0), np.linalg.norm(f - f.mean(0), axis=1).max()
    assert (np.linalg.norm(out - centre, axis=1) < 2 * radius).all()


def test_pointr_chamfer_is_zero_on_identical_clouds_and_the_shift_on_a_shifted_copy():
    a = torch.rand(50, 3)
    assert pointr.chamfer_l1(a, a).item() == pytest.approx(0.0, abs=1e-4)  # float32 cdist
    grid = torch.stack(torch.meshgrid(torch.arange(5.0), torch.arange(5.0), indexing="ij"), -1).reshape(-1, 2)
    plane = torch.cat([grid, torch.zeros(25, 1)], 1)
    shifted = plane + torch.tensor([0.0, 0.0, 0.3])
    assert pointr.chamfer_l1(plane, shifted).item() == pytest.approx(0.3, abs=1e-4)


@pytest.mark.parametrize("method", ["gradpu", "pointr"])
def test_training_exports_a_loadable_checkpoint_and_resumes_with_more_steps(method, tmp_path):
    from dataclasses import replace

    cfg = get_preset("quick")
    cfg = replace(cfg, train=replace(cfg.train, max_steps=6, checkpoint_every_steps=3, log_every_steps=3))
    ckpt = train.train_upsampler(cfg, "ur", method, out_dir=tmp_path / "run", export_dir=tmp_path, progress=False)
    net, got, payload = upsamplers.load(ckpt, expect=cfg)
    assert payload["meta"]["step"] == 6 and len(payload["meta"]["log"]) == 2
    assert got.data == cfg.data
    more = replace(cfg, train=replace(cfg.train, max_steps=9))
    train.train_upsampler(more, "ur", method, out_dir=tmp_path / "run", export_dir=tmp_path, progress=False)
    assert upsamplers.load(ckpt)[2]["meta"]["step"] == 9
    other = replace(cfg, train=replace(cfg.train, lr=5e-4))
    with pytest.raises(ValueError, match="another config"):
        train.train_upsampler(other, "ur", method, out_dir=tmp_path / "run", export_dir=tmp_path, progress=False)
    with pytest.raises(ValueError, match=r"\(N, r\)"):
        upsamplers.load(ckpt, expect=get_preset("full"))


def test_training_validates_and_exports_the_best_weights(tmp_path):
    from dataclasses import replace

    from studyutils.recon import methods
    from studyutils.sim import dataset as dsm

    cfg = get_preset("quick")
    cfg = replace(cfg, train=replace(cfg.train, max_steps=4, checkpoint_every_steps=2, log_every_steps=2,
                                     validate_every_steps=2, validate_frames=2, patience=5))
    ckpt = train.train_upsampler(cfg, "ur", "pointr", out_dir=tmp_path / "run", export_dir=tmp_path, progress=False)
    meta = upsamplers.load(ckpt)[2]["meta"]
    rows = meta["validation"]
    assert [v["step"] for v in rows] == [2, 4] and meta["step"] == [v for v in rows if v["best"]][-1]["step"]
    net = upsamplers.load(tmp_path / "run" / "best.pt")[0]
    ds = dsm.build_dataset(cfg, "ur", progress=False)
    score = methods.validation_score("pointr", net, ds, methods.validation_frames(ds, 2), cfg)
    assert score == pytest.approx([v for v in rows if v["best"]][-1]["score"], rel=1e-9)

def test_bad_checkpoints_and_frames_fail_clearly(tmp_path):
    with pytest.raises(FileNotFoundError, match="train one"):
        upsamplers.load(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable"):
        upsamplers.load(bad)
    torch.save({"format": 1, "method": "other"}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="Grad-PU / PoinTr"):
        upsamplers.load(tmp_path / "foreign.pt")
    net = gradpu.P2PNet(gradpu.config_for("quick"))
    with pytest.raises(ValueError, match="NaN"):
        gradpu.reconstruct(net, np.full((10, 3), np.nan), 40)
    with pytest.raises(ValueError, match="unknown upsampling"):
        upsamplers.build("pu-gan", None, get_preset("quick"))
