"""Chamfer distance (paper eq. 11) and F-score against hand-computed values."""

import numpy as np
import pytest

from studyutils.recon import metrics


def test_hand_computed_tiny_clouds():
    pred = np.array([[0.0, 0, 0], [1, 0, 0]])
    gt = np.array([[0.0, 0, 0], [0, 0, 2], [1, 0, 0.3]])
    # pred->gt: 0, 0.3 -> mean 0.15 ; gt->pred: 0, 2, 0.3 -> mean 2.3/3
    acc, comp = metrics.chamfer_terms(pred, gt)
    assert acc == pytest.approx(0.15) and comp == pytest.approx(2.3 / 3)
    assert metrics.chamfer_distance(pred, gt) == pytest.approx(0.15 + 2.3 / 3)
    # tau 0.5: P = 2/2, R = 2/3 -> F = 1.25 * 1 * (2/3) / (0.25 * 1 + 2/3)
    f, p, r = metrics.f_score(pred, gt)
    assert (p, r) == (pytest.approx(1.0), pytest.approx(2 / 3))
    assert f == pytest.approx(1.25 * (2 / 3) / (0.25 + 2 / 3))
    m = metrics.evaluate(pred, gt)
    assert m["cd_half_m"] == pytest.approx(m["cd_m"] / 2)


def test_identical_and_shifted_clouds():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 100, (2000, 3))
    assert metrics.chamfer_distance(a, a) == 0.0
    assert metrics.f_score(a, a)[0] == 1.0
    # a grid shifted by less than half its spacing along z: every nearest distance is the shift
    g = np.stack(np.meshgrid(np.arange(10.0), np.arange(10.0), np.arange(3.0), indexing="ij"), -1).reshape(-1, 3)
    assert metrics.chamfer_distance(g, g + [0, 0, 0.3]) == pytest.approx(0.6)
    assert metrics.f_score(g, g + [0, 0, 0.3])[0] == 1.0 and metrics.f_score(g, g + [0, 0, 0.45], tau_m=0.4)[0] == 0.0


def test_fscore_is_bounded():
    rng = np.random.default_rng(1)
    for _ in range(20):
        f, p, r = metrics.f_score(rng.normal(size=(50, 3)), rng.normal(size=(80, 3)) * 2)
        assert 0.0 <= f <= 1.0 and 0 <= p <= 1 and 0 <= r <= 1


def test_bad_clouds_fail_clearly():
    good = np.zeros((3, 3))
    with pytest.raises(ValueError, match="empty"):
        metrics.chamfer_distance(np.zeros((0, 3)), good)
    with pytest.raises(ValueError, match="non-finite"):
        metrics.chamfer_distance(np.array([[np.nan, 0, 0]]), good)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        metrics.f_score(np.zeros((4, 2)), good)


def test_obstacle_errors_flag_points_bridging_a_cliff():
    from studyutils.recon.metrics import obstacle_errors

    g = np.stack(np.meshgrid(np.arange(0, 20, 0.25), np.arange(0, 10, 0.25)), -1).reshape(-1, 2)
    gt = np.column_stack([g, np.where(g[:, 0] < 10, 50.0, 47.0)])  # a 3 m cliff at x = 10
    on = gt[::7]
    bridge = np.column_stack([np.full(20, 10.0), np.linspace(1, 9, 20), np.full(20, 48.5)])  # mid-air
    out = obstacle_errors(np.concatenate([on, bridge]), gt)
    assert out["off"][len(on):].all() and not out["off"][:len(on)].any()
    assert out["relief"][len(on):].all()  # the bridge lies where the seabed spans 3 m
    assert out["share_off"] == pytest.approx(20 / (len(on) + 20))
    far = np.abs(on[:, 0] - 10) > 2.5
    assert not out["relief"][:len(on)][far].any()  # flat seabed away from the cliff is not relief
    n_relief = out["relief"].sum()
    assert out["share_off_in_relief"] == pytest.approx(20 / n_relief) and 20 < n_relief < 20 + len(on) / 3
    assert obstacle_errors(on, gt)["share_off"] == 0.0
