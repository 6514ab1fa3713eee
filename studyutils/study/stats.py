"""Statistics of per-frame scores shared by the notebooks (pure NumPy, imports nothing above it).

The models of a comparison see the same test frames, so their scores are paired: the claims of
Table II and Fig. 6 (Sec. VII-B(4), VII-B(5)) are read from the per-frame differences
``d_i = a_i - b_i`` (e.g. the Chamfer distance of eq. 11 of two models on frame i), not from two
independent means.
"""

from __future__ import annotations

import numpy as np


def paired_bootstrap(a, b, rng: np.random.Generator, n_boot: int = 2000,
                     quantiles: tuple[float, float] = (0.05, 0.95)) -> tuple[float, float, float]:
    """Mean of the paired differences ``a - b`` with a percentile bootstrap interval.

    The frames are resampled with replacement (``n_boot`` resamples of all n frames, one
    ``rng.integers(0, n, n)`` draw each, in turn), and the interval is given by the
    ``quantiles`` of the resampled means (``numpy.quantile``, linear interpolation). The
    default is the two-sided 90 % interval. "Significantly lower" is read in the notebooks as
    ``hi < 0``.

    Parameters
    ----------
    a, b : (n,) array-like, the scores of two methods on the same n frames (e.g. CD, m).
    rng : the generator drawn from; it advances, so successive calls on one generator give
        independent resamples (the notebooks share one per section, seeded with ``SEED``).
    n_boot : number of bootstrap resamples.
    quantiles : (lower, upper) quantiles of the resampled means, in [0, 1].

    Returns
    -------
    (mean, lo, hi) : floats, in the units of ``a`` and ``b``: mean(a - b) and the interval.
    """
    a, b = np.asarray(a), np.asarray(b)
    if a.ndim != 1 or a.shape != b.shape:
        raise ValueError(f"a and b must be paired 1-D arrays of one length, got shapes {a.shape} and {b.shape}")
    if len(a) == 0:
        raise ValueError("paired_bootstrap needs at least one frame, got none")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("paired_bootstrap got a non-finite score (NaN or inf)")
    if n_boot < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    lo_q, hi_q = quantiles
    if not 0.0 <= lo_q <= hi_q <= 1.0:
        raise ValueError(f"quantiles must satisfy 0 <= lower <= upper <= 1, got {quantiles}")
    d = a - b  # (n,)
    boot = [d[rng.integers(0, len(d), len(d))].mean() for _ in range(n_boot)]  # (n_boot,) resampled means
    return float(d.mean()), float(np.quantile(boot, lo_q)), float(np.quantile(boot, hi_q))
