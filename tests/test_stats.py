"""The paired bootstrap of Table II and Fig. 6 (studyutils.study.stats)."""

import itertools

import numpy as np
import pytest

from studyutils.study import stats


def _exact_bootstrap_quantile(d, q):
    """The q-quantile of the exact bootstrap distribution of the mean: all n^n resamples, equally likely."""
    means = np.sort([d[list(ix)].mean() for ix in itertools.product(range(len(d)), repeat=len(d))])
    cdf = np.arange(1, len(means) + 1) / len(means)
    return float(means[np.searchsorted(cdf, q)])  # the smallest mean with F >= q


def test_interval_matches_the_exact_bootstrap_distribution():
    # n = 5 frames: the 3,125 resamples enumerated by brute force; the means sit on a 0.1 m grid
    # and the 5 % / 95 % points fall clear of a jump of the exact CDF (0.055, 0.958), so
    # 20,000 resamples give each quantile to within one grid step
    a, b = np.array([1.0, 1.5, 2.0, 3.0, 5.0]), np.ones(5)  # d = 0, 0.5, 1, 2, 4 (skewed)
    mean, lo, hi = stats.paired_bootstrap(a, b, np.random.default_rng(0), n_boot=20_000)
    assert mean == pytest.approx(1.5, abs=1e-12)
    assert _exact_bootstrap_quantile(a - b, 0.05) == pytest.approx(0.5)
    assert _exact_bootstrap_quantile(a - b, 0.95) == pytest.approx(2.6)
    assert lo == pytest.approx(0.5, abs=0.1 + 1e-9) and hi == pytest.approx(2.6, abs=0.1 + 1e-9)


def test_a_constant_difference_has_a_zero_width_interval():
    # hand case: every frame 0.1 m better, so every resample's mean is -0.1 m
    a = np.array([0.5, 0.7, 0.9, 1.1, 0.6])
    assert stats.paired_bootstrap(a, a + 0.1, np.random.default_rng(3)) == pytest.approx((-0.1, -0.1, -0.1), abs=1e-12)


def test_same_seed_same_interval_and_the_generator_advances():
    rng = np.random.default_rng(7)
    a, b = rng.normal(1.0, 0.2, 21), rng.normal(1.1, 0.2, 21)
    first = stats.paired_bootstrap(a, b, np.random.default_rng(0))
    assert stats.paired_bootstrap(a, b, np.random.default_rng(0)) == first
    shared = np.random.default_rng(0)
    one, two = stats.paired_bootstrap(a, b, shared), stats.paired_bootstrap(a, b, shared)
    assert one == first and two[0] == one[0] and two[1:] != one[1:]  # same mean, fresh resamples


def test_parity_with_the_former_notebook_code():
    # the inline bootstrap that fig06_sensitivity and tab2_ablation used before it moved here:
    # same draws, same arithmetic, bit for bit (so the notebooks' numbers do not move)
    rng_data = np.random.default_rng(11)
    a, b = list(rng_data.normal(0.8, 0.1, 21)), list(rng_data.normal(0.85, 0.1, 21))
    rng = np.random.default_rng(0)
    d = np.asarray(a) - np.asarray(b)
    boot = [d[rng.integers(0, len(d), len(d))].mean() for _ in range(2000)]
    expected = (float(d.mean()), float(np.quantile(boot, 0.05)), float(np.quantile(boot, 0.95)))
    assert stats.paired_bootstrap(a, b, np.random.default_rng(0)) == expected


@pytest.mark.parametrize("a, b, match", [
    ([1.0, 2.0], [1.0], "paired 1-D"),
    ([], [], "at least one frame"),
    ([1.0, np.nan], [1.0, 2.0], "non-finite"),
    ([[1.0, 2.0]], [[1.0, 2.0]], "paired 1-D"),
])
def test_bad_input_fails_clearly(a, b, match):
    with pytest.raises(ValueError, match=match):
        stats.paired_bootstrap(a, b, np.random.default_rng(0))


def test_bad_quantiles_and_resample_count_fail_clearly():
    with pytest.raises(ValueError, match="quantiles"):
        stats.paired_bootstrap([1.0, 2.0], [0.0, 0.0], np.random.default_rng(0), quantiles=(0.95, 0.05))
    with pytest.raises(ValueError, match="n_boot"):
        stats.paired_bootstrap([1.0, 2.0], [0.0, 0.0], np.random.default_rng(0), n_boot=0)
