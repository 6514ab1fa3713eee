"""Temporal context: past frames in the current frame's coordinates, holes, region scores."""

import numpy as np
import pytest

from studyutils.recon import context, methods, train
from studyutils.sim.dataset import in_aperture, sonar_config
from studyutils.study import config


def _fan(angles_deg, depth=40.0):
    """Sensor-frame points straight below the sonar at the given across-track angles."""
    a = np.radians(np.asarray(angles_deg, float))
    return np.column_stack([np.zeros_like(a), depth * np.tan(a), np.full_like(a, depth)])


def test_across_angle_and_sector_drop():
    pts = _fan([-50, -20, -5, 0, 5, 20, 50])
    np.testing.assert_allclose(context.across_deg(pts), [-50, -20, -5, 0, 5, 20, 50], atol=1e-9)
    kept = context.drop_sectors(pts, [(-10, 10)])
    np.testing.assert_allclose(context.across_deg(kept), [-50, -20, 20, 50], atol=1e-9)
    np.testing.assert_allclose(context.across_deg(context.drop_sectors(pts, "edge")), [-50, -20, -5, 0, 5, 20], atol=1e-9)
    with pytest.raises(ValueError, match="hole pattern"):
        context.drop_sectors(pts, "middle")


def test_union_keeps_the_current_frame_first_and_merges_repeats():
    rng = np.random.default_rng(0)
    cur, past = rng.normal(size=(50, 3)), rng.normal(size=(30, 3))
    u = context.union(cur, [past, cur])
    np.testing.assert_array_equal(u[:50], cur)
    assert len(u) == 80
    np.testing.assert_array_equal(context.union(cur, []), cur)


def test_hole_mask_is_what_only_the_past_saw():
    xy = np.stack(np.meshgrid(np.arange(0, 20.0, 0.5), np.arange(0, 10.0, 0.5)), -1).reshape(-1, 2)
    gt = np.column_stack([xy, np.zeros(len(xy))])
    cur = gt[gt[:, 0] < 8]                     # the current frame covers x < 8
    past = [gt[gt[:, 0] < 15]]                 # the past frames cover x < 15
    mask = context.hole_mask(gt, cur, past, d_m=2.0)
    x = gt[:, 0]
    assert mask[(x > 9.6) & (x < 15)].all()    # farther than 2 m from the current, within the past
    assert not mask[x < 9.4].any() and not mask[x > 17.1].any()
    assert not context.hole_mask(gt, cur, [], d_m=2.0).any()


def test_region_scores_against_an_analytic_offset():
    gt = np.column_stack([np.arange(100.0), np.zeros(100), np.zeros(100)])
    mask = gt[:, 0] >= 50
    exact = context.region_scores(gt, gt, mask)
    assert exact["cd_m"] == 0 and exact["fscore"] == 1 and exact["points"] == 50
    lifted = gt + [0, 0, 0.3]                  # every point 0.3 m off: both terms 0.3 m
    r = context.region_scores(lifted, gt, mask)
    assert r["cd_m"] == pytest.approx(0.6) and r["fscore"] == 1.0
    missing = context.region_scores(gt[:50], gt, mask)   # nothing in the region: completeness pays
    assert missing["accuracy_m"] == 0 and missing["completeness_m"] == pytest.approx(np.mean(np.arange(1, 51)))
    assert np.isnan(context.region_scores(gt, gt, np.zeros(100, bool))["cd_m"])


def test_context_frames_are_moved_cropped_and_controlled(quick_ur):
    cfg, ds = quick_ur
    i = int(ds.indices("test")[3])
    assert methods.context_frames(ds, i, cfg, 0) == []
    past = methods.context_frames(ds, i, cfg, 2)
    assert len(past) == 2 and all(len(p) > 0.5 * ds.points.shape[1] for p in past)
    assert all(in_aperture(p, sonar_config(cfg.data)).all() for p in past)
    whole = ds.previous_in_frame(i).astype(float)
    np.testing.assert_allclose(past[0], whole[in_aperture(whole, sonar_config(cfg.data))], atol=1e-5)
    cur = methods.context_frames(ds, i, cfg, 2, control="current")
    np.testing.assert_array_equal(cur[1], ds.points[i])
    far = methods.context_frames(ds, i, cfg, 1, control="elsewhere")[0]
    assert np.abs(np.median(far[:, 2]) - np.median(past[0][:, 2])) > 0 or len(far) != len(past[0])
    with pytest.raises(ValueError, match="control"):
        methods.context_frames(ds, i, cfg, 1, control="future")


def test_model_inputs_without_context_are_the_frames(quick_ur):
    cfg, ds = quick_ur
    cur, prev = methods.input_frames(ds, 7, cfg, density=200)
    c2, p2 = methods.model_inputs(ds, 7, cfg, density=200)
    np.testing.assert_array_equal(cur, c2)
    np.testing.assert_array_equal(prev, p2)
    u, _ = methods.model_inputs(ds, 7, cfg, density=200, past=2)
    np.testing.assert_array_equal(u[:200], cur)
    assert len(u) > 200 + 100
    holed, _ = methods.model_inputs(ds, 7, cfg, holes="sector")
    assert len(holed) < len(ds.points[7]) and (np.abs(context.across_deg(holed)) > 15).all()


def test_training_input_draws_its_past_frames():
    cfg = config.get_preset("quick")
    rng = np.random.default_rng(0)
    cur = _fan(np.linspace(-60, 60, 200))
    past = [_fan(np.linspace(-60, 60, 200) + 0.1 * (k + 1)) for k in range(3)]
    sizes = {len(train.context_input(cur, past, 200, 200, cfg, rng)) for _ in range(60)}
    assert min(sizes) == 200 and max(sizes) > 600    # k = 0 draws the frame alone, k = 3 all four


def test_past_frames_is_checked():
    with pytest.raises(ValueError, match="past_frames"):
        config.ModelConfig(past_frames=-1)
    assert config.ModelConfig().past_frames == 0
