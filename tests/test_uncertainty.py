"""Per-point uncertainty from S reverse runs: the estimator against known Gaussians, the run
correspondence and seeding on the quick checkpoint, and the survey's ``samples`` option."""

import numpy as np
import pytest
import torch

from studyutils.recon.gate import fill_indices, keep_measured, spread
from studyutils.recon.survey import iter_survey
from studyutils.recon.checkpoint import load_checkpoint, shipped_checkpoint
from studyutils.recon.uncertainty import PointUncertainty, check_samples, run_generators, sample_runs
from studyutils.study.seeding import torch_generator

CKPT = shipped_checkpoint("ur", "ours", "quick")
needs_ckpt = pytest.mark.skipif(not CKPT.is_file(), reason="the quick checkpoint is not shipped")


@pytest.fixture(scope="module")
def recon():
    return load_checkpoint(CKPT, device="cpu")[0]


def _frame(m=300, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-15, 15, (m, 2))
    return np.column_stack([xy, 50 + 0.3 * np.sin(xy[:, 0] / 5) + 0.05 * rng.normal(size=m)])


def _rotation(yaw, pitch):
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    return np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]) @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])


# ------------------------------------------------------------------------------ the estimator
def test_estimator_recovers_a_known_covariance_unbiased_at_three_runs():
    rng = np.random.default_rng(0)
    cov = np.array([[0.50, 0.10, 0.05], [0.10, 0.30, -0.02], [0.05, -0.02, 0.04]])  # m^2
    mu = rng.uniform(-10, 10, (50_000, 3))
    s = mu + rng.multivariate_normal(np.zeros(3), cov, size=(3, len(mu)))  # (S=3, M, 3)
    unc = PointUncertainty(s)
    assert unc.mean.shape == (len(mu), 3) and unc.variance.shape == (len(mu),)
    np.testing.assert_allclose(unc.mean, s.mean(0))
    # unbiased (ddof = 1): the average estimate is the covariance within 2 % (ddof = 0 gives 2/3 of it)
    np.testing.assert_allclose(unc.covariance.mean(0), cov, atol=0.02 * cov[0, 0])
    np.testing.assert_allclose(unc.variance, np.var(s[..., 2], axis=0, ddof=1), rtol=1e-12)
    np.testing.assert_allclose(unc.axis_variance, np.var(s, axis=0, ddof=1), rtol=1e-12)
    # the world depth's variance is r C r^T: equal to the variance of the rotated samples' z
    r = _rotation(0.7, 0.3) / 2.0  # a similarity pose, as for a sonar file at scale 2
    world_z = (s @ r.T)[..., 2]
    np.testing.assert_allclose(unc.vertical_variance(r), np.var(world_z, axis=0, ddof=1), rtol=1e-9)
    np.testing.assert_allclose(unc.vertical_variance(_rotation(1.2, 0.0)), unc.variance, rtol=1e-12)  # yaw only


def test_estimator_variance_grows_as_the_square_of_the_noise():
    rng = np.random.default_rng(1)
    base = rng.normal(size=(4, 20_000, 3))
    means = [PointUncertainty(5.0 + sigma * base).variance.mean() for sigma in (0.1, 0.3, 1.0)]
    np.testing.assert_allclose(means, np.array([0.01, 0.09, 1.0]) * means[2], rtol=1e-9)
    assert 0.95 < means[2] < 1.05
    assert np.isnan(PointUncertainty(base[:1]).variance).all()  # one run: no spread to estimate


def test_estimator_refuses_bad_samples():
    for bad in (np.zeros((3, 3)), np.zeros((2, 5, 2)), np.zeros((0, 5, 3)), np.full((2, 5, 3), np.nan)):
        with pytest.raises(ValueError):
            PointUncertainty(bad)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="samples"):
            check_samples(bad)


class _NoisyStart:
    """A stand-in reconstructor: the spread start plus ``sigma`` unit noise from the generator."""

    is_global = False

    def __init__(self, sigma):
        self.sigma = sigma

    def reconstruct(self, cond, prev=None, sampling=None, generator=None, points=None):
        start = spread(cond, points)
        return start + self.sigma * torch.randn(start.shape, generator=generator, dtype=torch.float64).numpy()


def test_sample_runs_draw_one_stream_per_run_and_the_variance_follows_the_noise():
    cond = _frame(200)
    got = []
    for sigma in (0.05, 0.2, 0.8):
        unc = sample_runs(_NoisyStart(sigma), cond, None, run_generators(0, "t/noise", 6), points=4000)
        got.append(unc.variance.mean())
        # the runs share the start: the mean over runs sits on it to within sigma / sqrt(S) noise
        assert np.sqrt(((unc.mean - spread(cond, 4000)) ** 2).sum(1).mean()) < 3 * sigma * np.sqrt(3 / 6)
    np.testing.assert_allclose(got, np.array([0.05, 0.2, 0.8]) ** 2, rtol=0.05)
    same = sample_runs(_NoisyStart(0.8), cond, None, [torch_generator(0, "t/noise") for _ in range(4)], points=500)
    assert np.all(same.variance == 0.0)
    with pytest.raises(ValueError, match="local variant"):
        stub = _NoisyStart(1.0)
        stub.is_global = True
        sample_runs(stub, cond, None, run_generators(0, "t", 2), points=10)


# ------------------------------------------------------------------------------ the quick checkpoint
@needs_ckpt
def test_quick_model_same_seed_gives_zero_variance_and_run0_is_the_single_sample(recon):
    cond = recon.prepare(_frame())
    two = recon.sampling.updated(sample_steps=2)
    same = sample_runs(recon, cond, cond, [torch_generator(5, "f/noise") for _ in range(3)], two, points=400)
    assert same.samples.shape == (3, 400, 3)
    assert np.all(same.covariance == 0.0)
    runs = sample_runs(recon, cond, cond, run_generators(5, "f/noise", 3), two, points=400)
    single = recon.reconstruct(cond, cond, two, torch_generator(5, "f/noise"), points=400)
    np.testing.assert_array_equal(runs.first, single)
    np.testing.assert_array_equal(runs.first, same.first)
    var, k = runs.variance, len(cond)
    assert recon.cfg.merge == "hull" and var.shape == (400,) and np.isfinite(var).all()
    assert np.all(var[:k] == 0.0) and (var[k:] > 0).all()  # the measured points, then the generated ones
    np.testing.assert_array_equal(runs.samples[:, :k], np.broadcast_to(cond, (3, k, 3)))
    # point k is the same replica in every run: two runs' point k lie closer than random pairs
    a, b = runs.samples[1, k:], runs.samples[2, k:]
    paired = np.linalg.norm(a - b, axis=1).mean()
    shuffled = np.linalg.norm(a - b[np.random.default_rng(0).permutation(len(a))], axis=1).mean()
    assert paired < 0.3 * shuffled, (paired, shuffled)


def _survey(n=3, m=200):
    frames, poses = [], []
    for k in range(n):
        frames.append(_frame(m, seed=k))
        pose = np.eye(4)
        pose[:3, :3] = _rotation(0.05 * k, 0.02 * k)
        pose[:3, 3] = [4.0 * k, 0.5 * k, 0.1 * k]
        poses.append(pose)
    return frames, np.stack(poses)


@needs_ckpt
def test_survey_samples_keep_the_points_and_add_the_world_depth_variance(recon):
    frames, poses = _survey()
    one = list(iter_survey(recon, frames, poses, seed=2, sampling=recon.sampling.updated(sample_steps=2), points=300, past=0))  # X_{i-1} only, as below
    three = list(iter_survey(recon, frames, poses, seed=2, sampling=recon.sampling.updated(sample_steps=2), points=300, samples=3, past=0))
    for i, (pts, (p3, var)) in enumerate(zip(one, three)):
        np.testing.assert_array_equal(pts, p3)  # run 0 is the samples = 1 output, bit for bit
        cond = recon.prepare(frames[i])
        k = len(cond)
        assert var.shape == (300,) and np.isfinite(var).all() and np.all(var[:k] == 0) and (var[k:] > 0).all()
        # by hand: the three runs of frame i (gaps filled by run 0's choice), their world depth's variance
        j = max(i - 1, 0)
        rel = np.linalg.inv(poses[i]) @ poses[j]
        prev = recon.prepare(frames[j] @ rel[:3, :3].T + rel[:3, 3])
        gen = [recon.generate(cond, prev, recon.sampling.updated(sample_steps=2), g, points=300) for g in run_generators(2, f"reconstruct/{i}/noise", 3)]
        fill = fill_indices(cond, gen[0], 300, recon.cfg.merge)
        runs = [keep_measured(cond, g, 300, fill, surface_k=recon.cfg.surface_k, surface_weight=recon.cfg.surface_weight)
                for g in gen]
        world_z = np.stack([r @ poses[i][2, :3] for r in runs])
        np.testing.assert_allclose(var, np.var(world_z, axis=0, ddof=1), rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="samples"):
        list(iter_survey(recon, frames, poses, sampling=recon.sampling.updated(sample_steps=2), samples=0))
