"""The diffusion model: sampler against an exact noise oracle, variants, loss, dropout, checkpoints."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from studyutils.recon import diffusion, sparse, threads
from studyutils.recon.pipeline import Reconstructor
from studyutils.recon.checkpoint import load_checkpoint, save_checkpoint
from studyutils.study import config


@pytest.mark.parametrize("schedule", ["cosine", "linear"])
@pytest.mark.parametrize("steps", [10, 50])
def test_sampler_recovers_a_known_offset_field_with_an_exact_oracle(schedule, steps):
    sch = diffusion.Schedule(schedule)
    g = torch.Generator().manual_seed(0)
    x_init = torch.randn(500, 3, generator=g) * 10
    d = torch.randn(500, 3, generator=g) * 0.5  # the offsets to recover (metres)
    sig = torch.sqrt(1 - sch.alphas_cumprod).float()

    def oracle(x_t, t):  # u_t = d + sigma_t eps  =>  eps = (u_t - d) / sigma_t
        return (x_t - x_init - d) / sig[t]

    out = diffusion.sample_local(oracle, x_init, sch, steps, generator=g)
    torch.testing.assert_close(out, x_init + d, atol=2e-3, rtol=0)


def test_the_literal_scheduler_leaves_the_training_distribution_and_the_twin_does_not():
    # docs/model.md, "Sampler: DPM-Solver on the VP twin": DPM-Solver built from the raw cosine
    # betas and stepped on the offsets divides by sqrt(abar_t): even with an exact oracle its
    # intermediate offsets jump to tens of metres, where a learned net has never been trained
    # (sigma_t <= 1 m), so a real model diverges.
    sch = diffusion.Schedule("cosine")
    g = torch.Generator().manual_seed(1)
    x_init, d = torch.zeros(200, 3), torch.randn(200, 3, generator=g) * 0.5
    sig = torch.sqrt(1 - sch.alphas_cumprod).float()
    seen = {"literal": [], "twin": []}

    def oracle_for(name):
        def oracle(x, t):
            seen[name].append(float((x - x_init).abs().max()))
            return (x - x_init - d) / sig[t]
        return oracle

    solver = diffusion._solver(sch.betas, 10)
    u = torch.randn(200, 3, generator=g)
    literal = oracle_for("literal")
    for t in solver.timesteps:
        u = solver.step(literal(x_init + u, int(t)).double(), t, u.double()).prev_sample.float()
    diffusion.sample_local(oracle_for("twin"), x_init, sch, 10, generator=g)
    assert max(seen["literal"]) > 20.0
    assert max(seen["twin"]) < 6.0  # unit noise plus the 0.5 m offsets


def test_vp_twin_has_the_local_noise_scale():
    sch = diffusion.Schedule("cosine")
    twin = torch.cumprod(1 - diffusion.vp_twin_betas(sch.alphas_cumprod), 0)
    # sigma'/alpha' of the twin equals the local sigma sqrt(1 - abar)
    torch.testing.assert_close(torch.sqrt((1 - twin) / twin), torch.sqrt(1 - sch.alphas_cumprod))



def test_the_local_and_the_global_process_share_one_interface_and_differ_in_their_units():
    sch = diffusion.Schedule("cosine")
    local, glob = diffusion.process_for("ours", sch, 0.2), diffusion.process_for("pudm", sch, 0.2)
    assert isinstance(local, diffusion.LocalProcess) and isinstance(glob, diffusion.GlobalProcess)
    public = lambda c: {n for n in dir(c) if not n.startswith("_")}  # noqa: E731
    assert public(diffusion.LocalProcess) == public(diffusion.GlobalProcess)
    rng = np.random.default_rng(0)
    cond = rng.normal(0, 5, (200, 3)) + [0, 0, 50]
    lf, gf = local.frame(cond, cond[:10]), glob.frame(cond, cond[:10])
    assert lf.cond is cond and lf.voxel_m == 0.2 and lf.metres == 1.0
    assert gf.prev is None and np.linalg.norm(gf.cond, axis=1).max() == pytest.approx(1.0)
    assert gf.voxel_m == max(0.2 / gf.metres, diffusion.PUDM_MIN_VOXEL)
    x = torch.as_tensor(gf.cond, dtype=torch.float32)
    np.testing.assert_allclose(gf.finish(x), cond, atol=1e-4 * gf.metres)
    np.testing.assert_allclose(gf.to_model(cond), gf.cond)
    assert local.signal(999) == 1.0 and glob.signal(999) == pytest.approx(float(sch.alphas_cumprod[999]) ** 0.5)
    with pytest.raises(ValueError, match="pure noise"):
        glob.sample(lambda x, t: x, torch.zeros(5, 3), 2, noise=torch.zeros(5, 3))
    with pytest.raises(ValueError, match="local diffusion's sampler"):
        glob.one_step(None, None, torch.zeros(5, 3))

def _tiny(variant, n=60, r=4):
    cfg = config.get_preset("quick")
    mc = dataclasses.replace(cfg.model, variant=variant)
    torch.manual_seed(0)
    return Reconstructor(mc, n, r), cfg


def _surface(rng, m):
    xy = rng.uniform(-15, 15, (m, 2))
    return np.column_stack([xy, 50 + 2 * np.sin(xy[:, 0] / 4)])


@pytest.mark.parametrize("variant", config.VARIANTS)
def test_every_variant_gives_finite_noise_and_points_of_the_right_shape(variant):
    rec, _ = _tiny(variant)
    rng = np.random.default_rng(0)
    c, p = rec.prepare(_surface(rng, 200)), rec.prepare(_surface(rng, 200))
    loss = rec.loss([c, c], [p, p], [_surface(rng, 240), _surface(rng, 240)], torch.Generator().manual_seed(0))
    assert loss.ndim == 0 and torch.isfinite(loss)
    out = rec.reconstruct(c, p, rec.sampling.updated(sample_steps=2), generator=torch.Generator().manual_seed(0))
    assert out.shape == (rec.n * rec.r, 3) and out.dtype == np.float64 and np.isfinite(out).all()
    assert rec.net.cfg.spatial == (variant in ("ours", "ours_s"))
    assert (rec.net.temporal is not None) == (variant in ("ours", "ours_t"))


def test_loss_falls_when_overfitting_one_tiny_frame():
    rec, _ = _tiny("ours")
    rng = np.random.default_rng(0)
    gt = _surface(rng, 240)
    c, p = rec.prepare(gt[:100]), rec.prepare(gt[100:200])
    opt = torch.optim.Adam(rec.net.parameters(), 3e-3)
    gen = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(60):
        loss = rec.loss([c], [p], [gt], gen)
        opt.zero_grad()
        with threads.single_thread():
            loss.backward()
        opt.step()
        losses.append(loss.item())
    # eps-prediction MSE: an untrained net scores ~1 (predicting zero scores 1); the tangential
    # 2/3 of the noise cannot be predicted from a surface sample, so the floor lies near 0.67
    assert np.mean(losses[:10]) > 0.95 and np.mean(losses[-10:]) < 0.9


@pytest.mark.slow
def test_condition_dropout_happens_at_batch_one_with_the_configured_rate(monkeypatch):
    rec, _ = _tiny("lidiff", n=20, r=2)
    rng = np.random.default_rng(0)
    c = rec.prepare(_surface(rng, 40))
    gt = _surface(rng, 40)
    seen = []
    real = rec.net.forward

    def spy(*args, **kwargs):
        seen.append(bool(args[7][0]))  # the `drop` argument of the real forward
        return real(*args, **kwargs)

    monkeypatch.setattr(rec.net, "forward", spy)
    gen = torch.Generator().manual_seed(3)
    for _ in range(400):
        rec.loss([c], None, [gt], gen)
    rate = np.mean(seen)
    # binomial(400, 0.2): std 0.02; a 4-sigma band
    assert abs(rate - rec.cfg.cond_dropout) < 0.08 and len(seen) == 400


def test_checkpoint_round_trip_same_seed_same_reconstruction(tmp_path):
    rec, cfg = _tiny("ours")
    cfg = dataclasses.replace(cfg, model=rec.cfg, data=dataclasses.replace(cfg.data, points_per_frame=rec.n,
                                                                          gt_ratio=rec.r))
    rng = np.random.default_rng(0)
    c = rec.prepare(_surface(rng, 200))
    path = tmp_path / "m.pt"
    save_checkpoint(path, rec, cfg, {"step": 0})
    again, cfg2, _ = load_checkpoint(path, expect=cfg)
    a = rec.reconstruct(c, c, rec.sampling.updated(sample_steps=2), generator=torch.Generator().manual_seed(5))
    b = again.reconstruct(c, c, again.sampling.updated(sample_steps=2), generator=torch.Generator().manual_seed(5))
    np.testing.assert_array_equal(a, b)
    other = rec.reconstruct(c, c, rec.sampling.updated(sample_steps=2), generator=torch.Generator().manual_seed(6))
    assert not np.allclose(a, other)
    wrong = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, voxel_m=0.3))
    with pytest.raises(ValueError, match="model.voxel_m"):
        load_checkpoint(path, expect=wrong)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "bad.pt")


def test_bad_frames_fail_clearly():
    rec, _ = _tiny("lidiff")
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="empty"):
        rec.prepare(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        rec.prepare(np.array([[np.nan, 0, 0]] * 5))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        rec.prepare(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="prepare"):
        rec.reconstruct(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="prepare"):
        rec.reconstruct(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="unknown variant"):
        config.ModelConfig(variant="nope")
    with pytest.raises(TypeError, match="SamplingConfig"):   # the setting is one object, not loose numbers
        rec.reconstruct(rng.normal(size=(20, 3)), None, 2)


def test_cached_condition_branch_gives_the_same_noise():
    rec, _ = _tiny("ours")
    rng = np.random.default_rng(0)
    c, p = rec.prepare(_surface(rng, 200)), rec.prepare(_surface(rng, 200))
    cond, cb, prev, pb = rec._inputs([c, c], [p, p])
    x = torch.as_tensor(np.repeat(c, rec.r, 0), dtype=torch.float32).repeat(2, 1)
    xb = torch.repeat_interleave(torch.arange(2), len(x) // 2)
    t, drop = torch.tensor([300, 300]), torch.tensor([False, True])
    origin = sparse.grid_origin([x - 5.0, cond, prev], rec.cfg.voxel_m)
    rec.net.eval()
    with torch.no_grad():
        direct = rec.net(x, xb, cond, cb, prev, pb, t, drop, origin=origin)
        state = rec.net.condition(cond, cb, prev, pb, 2, origin)
        cached = rec.net(x, xb, cond, cb, prev, pb, t, drop, origin=origin, cond_state=state)
    torch.testing.assert_close(direct, cached, rtol=0, atol=0)


def test_training_exports_and_resumes_with_a_larger_budget(tmp_path):
    from dataclasses import replace

    from studyutils.recon import checkpoint, train

    cfg = config.get_preset("quick")
    cfg = replace(cfg, train=replace(cfg.train, max_steps=4, checkpoint_every_steps=2, log_every_steps=2))
    path = train.train(cfg, "ur", out_dir=tmp_path / "run", export_dir=tmp_path, progress=False, tag="t")
    assert path.name == "ur_ours_quick_t.pt"
    assert checkpoint.checkpoint_meta(path)["steps"] == 4 and (tmp_path / "run" / "log.csv").is_file()
    more = replace(cfg, train=replace(cfg.train, max_steps=6))
    train.train(more, "ur", out_dir=tmp_path / "run", export_dir=tmp_path, progress=False, tag="t")
    assert checkpoint.checkpoint_meta(path)["steps"] == 6
    load_checkpoint(path, expect=more)
    other = replace(cfg, model=replace(cfg.model, attention_depth=2))
    with pytest.raises(ValueError, match="another config"):
        train.train(other, "ur", out_dir=tmp_path / "run", export_dir=tmp_path, progress=False, tag="t")


def test_training_validates_on_validation_frames_and_exports_the_best_weights(tmp_path):
    """Train as long as validation improves: the score is the model's mean CD on validation frames
    (the same number methods.validation_score gives for the weights it kept)."""
    from dataclasses import replace

    from studyutils.recon import checkpoint, methods, train
    from studyutils.sim import dataset as dsm

    cfg = config.get_preset("quick")
    cfg = replace(cfg, train=replace(cfg.train, max_steps=6, checkpoint_every_steps=3, log_every_steps=3,
                                     validate_every_steps=3, validate_frames=2, patience=5))
    path = train.train(cfg, "ur", out_dir=tmp_path / "run", export_dir=tmp_path, progress=False, tag="v")
    meta = json.loads(path.with_suffix(".json").read_text())["meta"]
    rows = meta["validation"]
    assert [v["step"] for v in rows] == [3, 6] and all(np.isfinite(v["score"]) and v["score"] > 0 for v in rows)
    best = [v for v in rows if v["best"]][-1]
    assert meta["step"] == best["step"] and meta["run_steps"] == 6
    ds = dsm.build_dataset(cfg, "ur", progress=False)
    frames = methods.validation_frames(ds, 2)
    assert set(frames) <= set(ds.indices("val")) and len(frames) == 2
    recon, _, _ = checkpoint.load_checkpoint(tmp_path / "run" / "best.pt")
    assert methods.validation_score("ours", recon, ds, frames, cfg) == pytest.approx(best["score"], rel=1e-9)

def test_fine_tuning_starts_from_another_checkpoint_scores_it_first_and_records_it(tmp_path):
    """``train(init=...)``: a model trained on one dataset, trained on (fine-tuned) on the other;
    the starting weights are validated at step 0, the export names the checkpoint it came from,
    and a resume with another starting checkpoint is refused."""
    import hashlib
    from dataclasses import replace

    from studyutils.recon import checkpoint, train

    cfg = config.get_preset("quick")
    cfg = replace(cfg, train=replace(cfg.train, max_steps=2, checkpoint_every_steps=2, log_every_steps=2))
    src = train.train(cfg, "ur", out_dir=tmp_path / "ur", export_dir=tmp_path, progress=False, tag="src")
    ft = replace(cfg, train=replace(cfg.train, max_steps=3, validate_every_steps=3, validate_frames=1, patience=2))
    path = train.train(ft, "rm", out_dir=tmp_path / "rm", export_dir=tmp_path, progress=False, tag="ft", init=src)
    meta = json.loads(path.with_suffix(".json").read_text())["meta"]
    assert meta["family"] == "rm" and meta["init"]["file"] == src.name and meta["init"]["family"] == "ur"
    assert meta["init"]["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest() and meta["init"]["steps"] == 2
    assert [v["step"] for v in meta["validation"]] == [0, 3]  # the starting weights compete for the export
    start = checkpoint.load_checkpoint(src)[0].net.state_dict()
    if meta["step"] == 0:  # the fine-tuning did not improve on its start: the export is the start
        kept = checkpoint.load_checkpoint(path)[0].net.state_dict()
        assert all(torch.equal(kept[k], start[k].half().float()) for k in start)
    other = train.train(cfg, "ur", out_dir=tmp_path / "ur2", export_dir=tmp_path, progress=False, tag="src2")
    with pytest.raises(ValueError, match="init"):
        train.train(replace(ft, train=replace(ft.train, max_steps=4)), "rm", out_dir=tmp_path / "rm",
                    export_dir=tmp_path, progress=False, tag="ft", init=other)
    lidiff = train.train(checkpoint.with_variant(cfg, "lidiff"), "ur", out_dir=tmp_path / "li", export_dir=tmp_path,
                         progress=False, tag="src")
    with pytest.raises(ValueError, match="does not match"):  # another variant's weights do not fit
        train.train(ft, "rm", out_dir=tmp_path / "rm3", export_dir=tmp_path, progress=False, tag="ft3", init=lidiff)


def test_any_density_in_the_requested_size_out_and_every_input_point_used():
    """The whole gated frame conditions the output (no random subset), of any size."""
    rec, _ = _tiny("ours")
    rng = np.random.default_rng(0)
    for n_in, n_out in ((30, 100), (200, 1000), (900, 700)):
        c = rec.prepare(_surface(rng, n_in))
        out = rec.reconstruct(c, c, rec.sampling.updated(sample_steps=2), generator=torch.Generator().manual_seed(0), points=n_out)
        assert out.shape == (n_out, 3) and np.isfinite(out).all()
    # moving one input point far from the others changes the output near it, and only there
    c = rec.prepare(_surface(np.random.default_rng(1), 200))
    moved = c.copy()
    far = np.argmax(c[:, 0])                     # the northernmost point: nothing else near it
    moved[far, 0] += 10.0                        # 10 m beyond the footprint
    a = rec.reconstruct(c, c, rec.sampling.updated(sample_steps=2), generator=torch.Generator().manual_seed(0), points=1000)
    b = rec.reconstruct(moved, c, rec.sampling.updated(sample_steps=2), generator=torch.Generator().manual_seed(0), points=1000)
    near_new = np.linalg.norm(b[:, :2] - moved[far, :2], axis=1) < 1.5
    assert near_new.sum() >= 3 and np.linalg.norm(a[:, :2] - moved[far, :2], axis=1).min() > 1.5


def test_spread_covers_the_frame_evenly_and_keeps_every_point():
    from studyutils.recon.gate import spread

    rng = np.random.default_rng(0)
    p = _surface(rng, 500)
    start = spread(p, 1234, "count")             # 2 replicas of each + 234 farthest-point picks
    assert start.shape == (1234, 3)
    uniq, counts = np.unique(start, axis=0, return_counts=True)
    assert len(uniq) == 500 and set(counts) <= {2, 3} and (counts == 3).sum() == 234
    fewer = spread(p, 100, "count")              # farther apart than 100 random picks would be
    from scipy.spatial import cKDTree

    gap = lambda q: cKDTree(q).query(q, k=2)[0][:, 1].min()  # noqa: E731
    assert gap(fewer) > gap(p[rng.choice(500, 100, replace=False)])
    with pytest.raises(ValueError, match="non-empty"):
        spread(p[:0], 10)
    with pytest.raises(ValueError, match="weighting"):
        spread(p, 10, "nearest")


def test_area_spread_gives_an_isolated_point_more_replicas_and_the_requested_size():
    from studyutils.recon.gate import spread

    rng = np.random.default_rng(1)
    dense = np.column_stack([rng.uniform(0, 10, (400, 2)), np.zeros(400)])   # 4 points per m^2
    sparse = np.column_stack([rng.uniform(30, 50, (25, 2)), np.zeros(25)])   # 1 point per 16 m^2
    p = np.concatenate([dense, sparse])
    for m in (425, 2000, 3001, 300):
        assert spread(p, m).shape == (m, 3)
    start = spread(p, 4250)                      # 10 replicas per point on average
    _, counts = np.unique(start, axis=0, return_counts=True)
    per = dict(zip(map(tuple, np.unique(start, axis=0)), counts))
    n_sparse = np.mean([per.get(tuple(q), 0) for q in sparse])
    n_dense = np.mean([per.get(tuple(q), 0) for q in dense])
    assert n_sparse > 8 * n_dense                # in proportion to the footprint each stands for


def test_pruned_starts_are_the_gap_replicas_of_the_full_spread():
    from studyutils.recon.gate import spread

    rng = np.random.default_rng(1)
    dense = np.column_stack([rng.uniform(0, 10, (400, 2)), np.zeros(400)])
    sparse = np.column_stack([rng.uniform(30, 50, (25, 2)), np.zeros(25)])
    p = np.concatenate([dense, sparse])
    full = spread(p, 2000)
    in_gap = lambda q: q[:, 0] >= 30            # noqa: E731  the sparse block's replicas
    gap = int(in_gap(full).sum())
    assert 1000 < gap < 1900                     # most of the 2,000 replicas stand in the gap
    kept, rows = spread(p, 2000, keep=1900, rows=True)
    assert kept.shape == (1900, 3) and np.array_equal(kept, full[rows]) and np.all(np.diff(rows) > 0)
    assert in_gap(kept).sum() == gap             # the dropped 100 are replicas of densely measured points
    few = spread(p, 2000, keep=500)
    assert in_gap(few).all()                     # fewer than the gap holds: only gap replicas
    same, none = spread(p, 2000, keep=2000, rows=True)
    assert none is None and np.array_equal(same, full)
    with pytest.raises(ValueError, match="area"):
        spread(p, 2000, "count", keep=100)


def test_candidates_set_the_starts_from_the_points_the_merge_adds():
    s = config.SamplingConfig(candidates=3.0)
    assert s.starts(17000, 20000) == 9000 and s.starts(1000, 20000) == 20000 and s.starts(19999, 20000) == 3
    assert config.SamplingConfig().starts(17000, 20000) == 20000           # 0: every start
    assert s.updated(merge="none").starts(17000, 20000) == 20000          # no merge: the m points themselves
    assert "candidates" in s.key() and "candidates" not in config.SamplingConfig().key()
    for bad in (0.5, -1.0):
        with pytest.raises(ValueError, match="candidates"):
            config.SamplingConfig(candidates=bad)
    with pytest.raises(ValueError, match="area"):
        config.SamplingConfig(candidates=2.0, start="count")


def test_keep_measured_keeps_every_input_point_and_fills_the_largest_gaps():
    from studyutils.recon.gate import fill_indices, keep_measured

    measured = np.column_stack([np.arange(10.0), np.zeros(10), np.zeros(10)])   # a line, 1 m apart
    near = measured + [0.1, 0.0, 0.0]
    gap = np.array([[5.0, 4.0, 0.0], [5.0, 3.0, 0.0]])                          # 3-4 m off the line
    generated = np.concatenate([near, gap])
    out = keep_measured(measured, generated, 12)
    assert out.shape == (12, 3)
    np.testing.assert_array_equal(out[:10], measured)
    np.testing.assert_array_equal(np.sort(fill_indices(measured, generated, 12)), [10, 11])
    assert keep_measured(measured, generated, 6).shape == (6, 3)    # denser than asked: a subset
    assert {tuple(q) for q in keep_measured(measured, generated, 6)} <= {tuple(q) for q in measured}
    # "hull": a gap inside the footprint is filled before a point that strayed past its edge
    xx, yy = np.meshgrid(np.arange(10.0), np.arange(10.0))
    grid = np.column_stack([xx.ravel(), yy.ravel(), np.zeros(100)])
    grid = grid[np.hypot(grid[:, 0] - 4.5, grid[:, 1] - 4.5) > 2.0]            # a hole of radius 2 m
    hole, outside = [4.5, 4.5, 0.0], [9.0, 14.0, 0.0]                          # 2.1 m and 4 m from the grid
    gen = np.concatenate([grid + [0.05, 0.0, 0.0], [hole, outside]])
    n = len(grid) + 1
    assert fill_indices(grid, gen, n, "far").tolist() == [len(gen) - 1]       # the outsider
    assert fill_indices(grid, gen, n, "hull").tolist() == [len(gen) - 2]      # the hole
    with pytest.raises(ValueError, match="fill rule"):
        fill_indices(grid, gen, n, "near")


def test_surface_depth_is_the_local_plane_and_the_blend_moves_only_the_added_depths():
    from studyutils.recon.gate import keep_measured, surface_depth

    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 20, (400, 2))
    plane = lambda q: 0.2 * q[:, 0] - 0.1 * q[:, 1] + 30.0                    # noqa: E731
    measured = np.column_stack([xy, plane(xy)])
    query = np.column_stack([rng.uniform(2, 18, (50, 2)), np.zeros(50)])
    np.testing.assert_allclose(surface_depth(measured, query, 6), plane(query), atol=1e-4)
    off = query.copy()
    off[:, 2] = plane(query) + 1.0                                            # 1 m below the seabed
    out0 = keep_measured(measured, off, 450, rule="far")
    out = keep_measured(measured, off, 450, rule="far", surface_k=6, surface_weight=0.75)
    np.testing.assert_array_equal(out[:400], measured)                        # the returns stay as measured
    np.testing.assert_array_equal(out[400:, :2], out0[400:, :2])             # (x, y) unchanged
    np.testing.assert_allclose(out[400:, 2] - plane(out[400:]), 0.25, atol=1e-4)  # 1 m -> 0.25 m
    with pytest.raises(ValueError, match="surface_k"):
        from studyutils.study.config import ModelConfig

        ModelConfig(surface_k=-1)


def test_the_point_branch_sees_offsets_below_the_voxel_size():
    """Two noisy points a fraction of a voxel apart see different nearest-input offsets in the
    point branch, and get different noise."""
    rec, _ = _tiny("lidiff")
    rng = np.random.default_rng(0)
    c = rec.prepare(_surface(rng, 200))
    cond, cb, _, _ = rec._inputs([c], None)
    x = torch.as_tensor(c[:1], dtype=torch.float32).repeat(2, 1)
    x[1, 2] += 0.3 * rec.cfg.voxel_m             # same voxel (or its neighbour), other height
    for mod in rec.net.point.modules():          # a branch that is not all-zero
        if isinstance(mod, torch.nn.Linear):
            torch.nn.init.normal_(mod.weight, std=0.5)
    rec.net.eval()
    with torch.no_grad():
        eps = rec.net(x, torch.zeros(2, dtype=torch.long), cond, cb, None, None, torch.tensor([20]),
                      torch.tensor([False]))
        feats = rec.net._point_features(x, torch.zeros(2, dtype=torch.long),
                                        sparse.voxelize(x, torch.zeros(2, dtype=torch.long), 1, rec.cfg.voxel_m,
                                                        sparse.grid_origin([x, cond], rec.cfg.voxel_m)),
                                        torch.zeros(1, rec.cfg.time_dim), torch.ones(1),
                                        rec.net.condition(cond, cb, None, None, 1,
                                                          sparse.grid_origin([x, cond], rec.cfg.voxel_m)),
                                        rec.cfg.voxel_m)
    k = rec.cfg.point_knn
    knn = feats[:, 3:3 + 3 * k].reshape(2, k, 3)
    assert torch.isclose(knn[0, 0], torch.zeros(3), atol=1e-6).all()  # its own input point first
    assert not torch.allclose(knn[0], knn[1]) and not torch.allclose(eps[0], eps[1])


def _reference_cond_for(self, x, level, cond_state, origin, voxel_m, keep, cache=None):
    """The condition matching as first written (the reference the memo must equal): every call
    matched every voxel of every item."""
    from studyutils.recon.model import OFFSET_CLAMP, DiffusionNet

    src = level if self.cfg.cond_match == "per_level" else 4
    c, cond_pos = cond_state["levels"][src], cond_state["pos"]
    pos = sparse.level_centres(x.indices, level, voxel_m, origin)
    idx = DiffusionNet._match(x.indices, pos, cond_state["trees"][src])
    size = voxel_m * 2**src
    offset = ((pos - cond_pos[src][idx]) / size).clamp(-OFFSET_CLAMP, OFFSET_CLAMP) / OFFSET_CLAMP
    feat = torch.cat([c.features[idx], offset], 1)
    return feat * keep[x.indices[:, 0].long()][:, None]


@pytest.mark.parametrize("cond_match", ["per_level", "coarse"])
def test_the_match_memo_and_level_cache_leave_the_samples_bit_for_bit(monkeypatch, cond_match):
    """The memo of matched voxels (kept with the condition state across solver steps),
    the per-pass cache of the decoder's levels and skipping dropped items change no bit of the
    reverse process, with every weight random (the zero-initialised Film outputs included)."""
    from studyutils.recon.model import DiffusionNet

    cfg = config.get_preset("quick")
    mc = dataclasses.replace(cfg.model, variant="ours", cond_match=cond_match)
    torch.manual_seed(0)
    rec = Reconstructor(mc, 60, 4)
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for prm in rec.net.parameters():
            prm.copy_(0.3 * torch.randn(prm.shape, generator=gen))
    rng = np.random.default_rng(0)
    c, p = rec.prepare(_surface(rng, 200)), rec.prepare(_surface(rng, 200))
    new = rec.generate(c, p, rec.sampling.updated(sample_steps=4, guidance=3.0), generator=torch.Generator().manual_seed(0))
    monkeypatch.setattr(DiffusionNet, "_cond_for", _reference_cond_for)
    old = rec.generate(c, p, rec.sampling.updated(sample_steps=4, guidance=3.0), generator=torch.Generator().manual_seed(0))
    assert np.isfinite(new).all() and np.array_equal(new, old)


def test_memo_query_answers_as_the_tree_does():
    from scipy.spatial import cKDTree

    from studyutils.recon.model import _memo_query, _voxel_keys

    rng = np.random.default_rng(0)
    keys_pts = rng.integers(0, 30, (300, 3))
    tree = cKDTree((keys_pts + 0.5).astype(np.float32))
    memo = {}
    for step in range(4):   # overlapping query sets, as the noisy voxels of successive steps
        q = np.unique(rng.integers(0, 40, (500, 3)), axis=0)
        idx = np.column_stack([np.zeros(len(q), int), q])
        got = _memo_query(memo, _voxel_keys(idx), (q + 0.5).astype(np.float32), tree)
        np.testing.assert_array_equal(got, tree.query((q + 0.5).astype(np.float32))[1])
    assert len(memo["keys"]) == len(np.unique(memo["keys"])) and (np.diff(memo["keys"]) > 0).all()
    assert _voxel_keys(np.array([[0, 2**20, 0, 0]])) is None   # too large to pack: no memo


def test_switching_an_attention_off_is_checked_and_changes_the_output(quick_ur):
    """methods.reconstruct_frames(..., ablate=...): unknown names and absent modules are refused;
    switching the spatial attention off in a trained Ours changes its output (the module is used)."""
    import numpy as np
    import pytest

    from studyutils.recon import methods

    cfg, ds = quick_ur
    if not methods.available("ours", cfg, "ur"):
        pytest.skip("no quick Ours checkpoint")
    i = [int(ds.indices("test")[0])]
    with pytest.raises(ValueError, match="unknown attention"):
        methods.reconstruct_frames("ours", ds, i, cfg, ablate=("fusion",), cache=False)
    with pytest.raises(ValueError, match="no spatial attention"):
        methods.reconstruct_frames("lidiff", ds, i, cfg, ablate=("spatial",), cache=False)
    with pytest.raises(ValueError, match="diffusion methods only"):
        methods.reconstruct_frames("gp", ds, i, cfg, ablate=("spatial",), cache=False)
    on = methods.reconstruct_frames("ours", ds, i, cfg, cache=False)[0]
    off = methods.reconstruct_frames("ours", ds, i, cfg, ablate=("spatial",), cache=False)[0]
    assert on.shape == off.shape and not np.allclose(on, off)
    assert methods.cache_key("ours", ds, i, cfg, "ur", 0, config.SamplingConfig(4.0, 4)) != \
        methods.cache_key("ours", ds, i, cfg, "ur", 0, config.SamplingConfig(4.0, 4), ablate=("spatial",))


@pytest.mark.slow
def test_the_validation_score_script_scores_a_shipped_checkpoint_as_training_does():
    import subprocess
    import sys
    from pathlib import Path

    from studyutils.recon import checkpoint, methods
    from studyutils.sim import dataset as dsm

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, str(root / "scripts" / "validation_score.py"), "ur", "ours", "--preset", "quick"],
                         capture_output=True, text=True, check=True, cwd=root)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    cfg = config.get_preset("quick")
    ds = dsm.build_dataset(cfg, "ur", progress=False)
    frames = methods.validation_frames(ds, cfg.train.validate_frames)
    assert got["frames"] == [int(i) for i in frames]
    recon, _, _ = checkpoint.load_checkpoint(methods.checkpoint_path("ours", cfg, "ur"))
    assert got["validation_cd_m"] == pytest.approx(methods.validation_score("ours", recon, ds, frames, cfg), abs=1e-5)


def test_the_validation_of_start_merge_and_blend_scores_what_the_pipeline_outputs(quick_ur):
    """recon.validation.setting_reconstructions merges by hand what one reverse run generated; at
    the preset's setting it equals reconstruct_frames' own output (the measured points with the
    checkpoint's past frames kept), for a context model; the x_T start scores too."""
    from studyutils.recon import methods, validation

    cfg, ds = quick_ur
    if not methods.available("ours", cfg, "ur"):
        pytest.skip("no quick Ours checkpoint")
    assert methods.default_past("ours", cfg, "ur") > 0   # the case where the measured points include past frames
    idx = [int(i) for i in ds.indices("val")[:2]]
    s = cfg.model
    for method in ("ours", "x_t"):
        by_hand = validation.setting_reconstructions(method, ds, idx, cfg, "ur", s.start, s.merge,
                                                     (s.surface_k, s.surface_weight))
        pipeline_out = methods.reconstruct_frames(method, ds, idx, cfg, cache=False) if method == "ours" else None
        if pipeline_out is not None:
            for a, b in zip(by_hand, pipeline_out):
                assert a.shape == b.shape
                np.testing.assert_allclose(a, b, atol=1e-4)
        scores = validation.setting_scores(by_hand, ds, idx)
        assert scores["frames"] == idx and 0 < scores["cd_mean"] < 5


def test_a_reconstruction_is_the_same_points_computed_or_read_from_the_cache(quick_ur, tmp_path, monkeypatch):
    """reconstruct_frames returns the cache's float32 values either way, so a notebook's scores do
    not depend on whether it or another notebook computed the reconstructions first."""
    from studyutils.recon import methods
    from studyutils.study import paths

    cfg, ds = quick_ur
    monkeypatch.setattr(paths, "cache_dir", lambda: tmp_path)
    idx = [int(i) for i in ds.indices("test")[:2]]
    for method in ("mid_i", "ours"):
        if not methods.available(method, cfg, "ur"):
            continue
        computed = methods.reconstruct_frames(method, ds, idx, cfg)
        read = methods.reconstruct_frames(method, ds, idx, cfg)
        uncached = methods.reconstruct_frames(method, ds, idx, cfg, cache=False)
        for a, b, c in zip(computed, read, uncached):
            assert np.array_equal(a, a.astype(np.float32))   # float32 values
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(a, c)
