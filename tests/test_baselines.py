"""Mid-I and GP baselines on a tiny frame: r x N finite points near the frame, seeded."""

import numpy as np
import pytest

from studyutils.recon import baselines, gate


def _frame(rng, m=120):
    xy = rng.uniform(-20, 20, (m, 2))
    return np.column_stack([xy, 50 + 0.05 * xy[:, 0] + np.sin(xy[:, 1] / 6)])


@pytest.mark.parametrize("name", ["mid_i", "gp", "x_t"])
def test_baselines_return_rn_points_inside_the_frame_neighbourhood(name):
    rng = np.random.default_rng(0)
    f = _frame(rng)
    fn = {"mid_i": baselines.mid_interpolation, "gp": baselines.gp_reconstruction, "x_t": baselines.diffusion_start}[name]
    kw = {"gp": {"n_inducing": 40, "iterations": 30}, "x_t": {"sigma_m": 0.2}}.get(name, {})
    out = fn(f, 600, np.random.default_rng(1), **kw)
    assert out.shape == (600, 3) and np.isfinite(out).all()
    lo, hi = f.min(0) - 1.0, f.max(0) + 1.0
    assert ((out >= lo) & (out <= hi)).all()
    again = fn(f, 600, np.random.default_rng(1), **kw)
    np.testing.assert_array_equal(out, again)  # deterministic given the seed


def test_mid_i_points_are_midpoints_of_the_input():
    f = np.array([[0.0, 0, 50], [2.0, 0, 50], [0.0, 2, 52]])
    out = baselines.mid_interpolation(f, 5, np.random.default_rng(0))
    # first generation: the inputs plus midpoints of nearest-neighbour pairs
    allowed = {tuple(p) for p in f} | {(1.0, 0.0, 50.0), (0.0, 1.0, 51.0)}
    assert {tuple(p) for p in out} <= allowed


def test_gp_recovers_a_smooth_surface():
    rng = np.random.default_rng(2)
    f = _frame(rng, 300)
    out = baselines.gp_reconstruction(f, 500, np.random.default_rng(3), n_inducing=60, iterations=60)
    truth = 50 + 0.05 * out[:, 0] + np.sin(out[:, 1] / 6)
    assert np.sqrt(np.mean((out[:, 2] - truth) ** 2)) < 0.1


def _rmse(out):
    truth = 50 + 0.05 * out[:, 0] + np.sin(out[:, 1] / 6)
    return float(np.sqrt(np.mean((out[:, 2] - truth) ** 2)))


def test_gp_fit_subset_leaves_small_frames_alone_and_conditions_on_every_return():
    rng = np.random.default_rng(2)
    f = _frame(rng, 400)
    kw = {"n_inducing": 60, "iterations": 60}
    full = baselines.gp_reconstruction(f, 500, np.random.default_rng(3), fit_points=0, **kw)
    # a frame no larger than fit_points takes the very same path (no extra draw)
    assert np.array_equal(full, baselines.gp_reconstruction(f, 500, np.random.default_rng(3), fit_points=400, **kw))
    # noisy returns: the hyper-parameters from 100 of them, the posterior on all 400, is about as
    # good as the full fit and clearly better than a GP that sees only 100 returns
    f[:, 2] += np.random.default_rng(5).normal(0, 0.2, len(f))
    full = _rmse(baselines.gp_reconstruction(f, 500, np.random.default_rng(3), fit_points=0, **kw))
    subset_fit = _rmse(baselines.gp_reconstruction(f, 500, np.random.default_rng(3), fit_points=100, **kw))
    only_100 = min(_rmse(baselines.gp_reconstruction(f[np.random.default_rng(9 + s).choice(len(f), 100, replace=False)],
                                                     500, np.random.default_rng(3), fit_points=0, **kw))
                   for s in range(3))
    assert subset_fit < 1.2 * full and subset_fit < 0.8 * only_100, (full, subset_fit, only_100)


def test_gate_removes_range_outliers_and_keeps_the_seabed():
    rng = np.random.default_rng(4)
    f = _frame(rng, 400)
    f[:10, 2] -= 15.0  # ten returns 15 m above the seabed
    keep = gate.outlier_gate(f, 1.0)
    assert not keep[:10].any() and keep[10:].mean() > 0.98


def test_bad_frames_fail_clearly():
    with pytest.raises(ValueError, match="at least 3"):
        baselines.mid_interpolation(np.zeros((2, 3)), 5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="NaN"):
        baselines.gp_reconstruction(np.full((5, 3), np.nan), 5, np.random.default_rng(0))


def test_diffusion_start_is_the_spread_input_plus_unit_noise():
    from studyutils.recon.gate import spread

    f = _frame(np.random.default_rng(5), 100)
    out = baselines.diffusion_start(f, 1050, np.random.default_rng(6))
    d = out - spread(f, 1050)                   # 10 replicas of each point + 50 farthest-point picks
    assert out.shape == (1050, 3) and abs(d.std() - 1.0) < 0.05 and abs(d.mean()) < 0.05


def test_gp_hyper_parameters_carry_in_metres_between_frames():
    rng = np.random.default_rng(2)
    f = _frame(rng, 300)
    _, h = baselines.gp_reconstruction(f, 200, np.random.default_rng(3), n_inducing=40, with_hyper=True)
    assert 1.0 < h.lengthscale_m < 40.0 and h.noise_m2 > 0 and 48.0 < h.mean_m < 52.0
    # another frame (another normalisation: 10 m deeper, twice the extent): no step taken, the
    # same hyper-parameters come back in metres
    g = _frame(np.random.default_rng(4), 200) * np.array([2.0, 2.0, 1.0]) + np.array([0.0, 0.0, 10.0])
    _, h2 = baselines.gp_reconstruction(g, 200, np.random.default_rng(3), n_inducing=40, iterations=0,
                                        start=h, with_hyper=True)
    for name in ("mean_m", "outputscale_m2", "lengthscale_m", "noise_m2"):
        assert getattr(h2, name) == pytest.approx(getattr(h, name), rel=1e-6), name


def test_online_gp_fits_the_first_frame_afresh_and_starts_the_next_from_it():
    rng = np.random.default_rng(2)
    frames = []
    for k in range(3):  # overlapping frames along x, as consecutive pings
        xy = rng.uniform(-20, 20, (300, 2)) + np.array([4.0 * k, 0.0])
        frames.append(np.column_stack([xy, 50 + 0.05 * xy[:, 0] + np.sin(xy[:, 1] / 6) + rng.normal(0, 0.05, 300)]))
    online = baselines.OnlineGP(warm_iterations=15)
    first = online(frames[0], 500, np.random.default_rng(3))
    np.testing.assert_array_equal(first, baselines.gp_reconstruction(frames[0], 500, np.random.default_rng(3)))
    assert online.hyper is not None
    for f in frames[1:]:
        warm = _rmse(online(f, 500, np.random.default_rng(3)))
        cold = _rmse(baselines.gp_reconstruction(f, 500, np.random.default_rng(3)))
        # 15 steps from the last frame's fit are about as good as 60 from gpytorch's start
        assert warm < 1.25 * cold + 0.005, (warm, cold)
    # 15 steps from gpytorch's start are not (the carried start is what makes them enough here;
    # on the missions' small pings it is not near enough: docs/decisions.md)
    short = _rmse(baselines.gp_reconstruction(frames[2], 500, np.random.default_rng(3), iterations=15))
    assert short > 1.5 * _rmse(baselines.gp_reconstruction(frames[2], 500, np.random.default_rng(3))), short
    with pytest.raises(ValueError, match="warm_iterations"):
        baselines.OnlineGP(0)
