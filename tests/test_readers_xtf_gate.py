"""R2Sonic validity: the median residual gate on synthetic swaths with injected outliers,
and on the real XTF file against an independent outlier measure (the local-plane residuals of
``realworld``, the statistic the real-data notebook reports)."""

import numpy as np
import pytest

from studyutils.io import readers, realworld
from studyutils.io.readers.xtf import R2S_REJECT_RESIDUAL, median_residual_gate
from studyutils.study import paths

needs_data = pytest.mark.skipif(
    paths.data_mirror() is None, reason="STUDYUTILS_DATA_MIRROR not set (make test sets it)"
)


def _synthetic(rng, n_p=300, n_b=64):
    """A tilted, gently curved seabed 10 m down with per-column noise of 3-9 mm (like the file)."""
    p, b = np.meshgrid(np.arange(n_p), np.arange(n_b), indexing="ij")
    y = (b - n_b / 2) * 0.3  # m across track
    x = p * 0.05  # m along track
    surface = 10.0 + 0.15 * y + 0.05 * x + 0.002 * y**2  # slopes up to ~0.2: the median must follow them
    sigma = 0.003 + 0.006 * np.abs(b - n_b / 2) / (n_b / 2)  # (P, B) m
    return surface + rng.normal(size=(n_p, n_b)) * sigma, sigma


def test_gate_rejects_injected_outliers_and_keeps_clean_beams():
    rng = np.random.default_rng(0)
    depth, sigma = _synthetic(rng)
    valid = np.ones(depth.shape, bool)
    hit = rng.random(depth.shape) < 0.01
    offset = rng.choice([-1.0, 1.0], hit.sum()) * rng.uniform(10.0, 100.0, hit.sum()) * sigma[hit]
    depth[hit] += offset  # 10-100 sigma, either side: a gross outlier at any size
    rejected, residual, sig = median_residual_gate(depth, valid)
    tested = np.isfinite(residual)
    assert not tested[[0, -1]].any()  # the first and last ping have 2 pairs only
    assert tested[3:-3].all() and tested[1:-1, 1:-1].all()  # the first and last beam: 3 along-track pairs
    assert rejected[hit & tested].all()  # every injected outlier
    # clean beams with at most one outlier in their window (one spoiled pair) are kept:
    # Gaussian noise alone exceeds 5 sigma with P = 5.7e-7 (0.01 expected among 19,000)
    hp, hb = readers.xtf.GATE_HALF_WINDOW
    pad = np.pad(hit, ((hp, hp), (hb, hb))).astype(int)
    nearby = sum(pad[hp + i:hp + i + hit.shape[0], hb + j:hb + j + hit.shape[1]]
                 for i in range(-hp, hp + 1) for j in range(-hb, hb + 1)) - hit
    assert (rejected & ~hit & (nearby <= 1)).sum() == 0
    assert (rejected & ~hit).sum() <= 0.001 * (~hit).sum()  # and hardly any where outliers crowd
    # the residual's scale is the beam noise plus the estimate's own error (a median of 17 pair
    # means: +2 %; of 3 at the first and last beam: +10 %); a MAD of 298 residuals scatters by
    # 1.17 / sqrt(298) = 7 %, so every column lies within 4 of those (0.3)
    ratio = sig / sigma[0]
    assert 0.98 < np.median(ratio[1:-1]) < 1.1
    np.testing.assert_allclose(ratio[1:-1], 1.0, atol=0.3)
    np.testing.assert_allclose(ratio[[0, -1]], 1.1, atol=0.3)


def test_gate_leaves_a_clean_swath_alone_and_ignores_invalid_beams():
    rng = np.random.default_rng(1)
    depth, _ = _synthetic(rng)
    valid = np.ones(depth.shape, bool)
    valid[::7, ::5] = False
    depth[~valid] = 1e6  # an invalid beam is neither a neighbour nor a candidate
    rejected, residual, _ = median_residual_gate(depth, valid)
    assert not rejected.any()
    assert np.isnan(residual[~valid]).all() and not (rejected & ~valid).any()


def test_gate_threshold_and_input_checks():
    rng = np.random.default_rng(2)
    depth, sigma = _synthetic(rng, n_b=32)
    depth[150, 16] += 8.0 * sigma[150, 16]  # between the two thresholds below
    valid = np.ones(depth.shape, bool)
    assert median_residual_gate(depth, valid, k_sd=5.0)[0][150, 16]
    assert not median_residual_gate(depth, valid, k_sd=12.0)[0][150, 16]
    with pytest.raises(ValueError, match="k_sd"):
        median_residual_gate(depth, valid, k_sd=0.0)
    with pytest.raises(ValueError, match=r"\(P, B\)"):
        median_residual_gate(depth, valid[:, :3])


def test_gate_blocks_give_the_same_answer():
    rng = np.random.default_rng(4)
    depth, _ = _synthetic(rng, n_p=90, n_b=20)
    depth[rng.random(depth.shape) < 0.02] += 0.5
    valid = rng.random(depth.shape) > 0.05
    whole = median_residual_gate(depth, valid)
    blocks = median_residual_gate(depth, valid, block_pings=7)
    for a, b in zip(whole, blocks):
        np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------------------------------
# the real R2Sonic file


@pytest.fixture(scope="module")
def both():
    from studyutils.io.registry import fetch

    path = fetch("r2sonic_xtf")
    return readers.read_r2sonic_xtf(path, gate_sd=None), readers.read_r2sonic_xtf(path)


@needs_data
def test_only_validity_changes_with_the_gate(both):
    raw, gated = both
    assert raw.valid.all() and raw.meta["gate"] is None  # Q0 rejects nothing in this file
    assert np.array_equal(gated.valid, gated.meta["reject_rule"] == 0)
    assert np.array_equal(~gated.valid, (gated.meta["reject_rule"] & R2S_REJECT_RESIDUAL) != 0)
    assert gated.meta["reject_counts"]["residual"] == gated.meta["gate"]["n_rejected"] == (~gated.valid).sum()
    np.testing.assert_array_equal(gated.points[gated.valid], raw.points[gated.valid])
    for name in ("time_s", "position", "attitude", "beam_angle_deg", "flags"):
        np.testing.assert_array_equal(getattr(gated, name), getattr(raw, name))


@needs_data
def test_real_rejections_against_independent_local_plane_outliers(both):
    raw, gated = both
    rejected = ~gated.valid
    ned = raw.georeference()
    depth = raw.points[..., 2]
    residual = realworld.local_plane_residuals(ned, raw.valid)  # (P, B), least-squares plane, 3 x 5 beams
    ang = np.abs(raw.beam_angle_deg)
    edges = list(realworld.ANGLE_BINS_DEG) + [90.0]

    def beyond(k):  # residual beyond k robust std of its |angle| bin (the notebook's "gross" at k = 5)
        out = np.zeros(depth.shape, bool)
        for lo, hi in zip(edges[:-1], edges[1:]):
            m = (ang >= lo) & (ang < hi) & np.isfinite(residual)
            v = residual[m] / depth[m]
            out[m] = np.abs(v - np.median(v)) > k * realworld.robust_std(v)
        return out

    gross, extreme = beyond(5.0), beyond(20.0)
    # the range, from the data: at least the extreme outliers, at most what the independent
    # measure calls gross (measured: 0.012 % <= 0.410 % <= 0.708 %)
    assert extreme.mean() <= rejected.mean() <= gross.mean()
    assert rejected[extreme].all()  # every beam 20 robust std off its local plane
    # the rejections are outliers by the other measure too: 79 % of them against a 0.7 % base rate
    assert gross[rejected].mean() > 50 * gross.mean()
    assert (rejected & ~gross & np.isfinite(residual)).mean() < 0.005  # good beams lost (0.085 %)
    slot = np.isfinite(raw.beam_angle_deg)
    before = realworld.beam_angle_statistics(residual, depth, raw.beam_angle_deg, slot, slot & ~raw.valid)
    after = realworld.beam_angle_statistics(realworld.local_plane_residuals(gated.georeference(), gated.valid),
                                            depth, raw.beam_angle_deg, slot, slot & rejected)
    assert all(a < b for a, b in zip(after["gross_pct"], before["gross_pct"]))  # fewer gross residuals in every bin
