"""The closed loop sonar -> reconstruction -> map -> MPPI (studyutils.nav.closed_loop): seeded runs on a flat seabed."""

import numpy as np
import pytest

from studyutils.nav import closed_loop as cl
from studyutils.recon.gate import outlier_gate
from studyutils.sim.terrain import Surface

TILE = (-20.0, 100.0, -60.0, 60.0)
START, GOAL = (0.0, 0.0), (40.0, 10.0)
# the quick preset's sonar (2 deg beams, 600 returns a frame), K = 128, 2 m cells: a few seconds a run
CFG = cl.ClosedLoopConfig(beam_resolution_deg=2.0, points_per_frame=600, num_samples=128, duration_s=60.0,
                          map_resolution_m=2.0)


@pytest.fixture(scope="module")
def flat():
    surf = Surface.sample(lambda gx, gy: np.full_like(gx, 40.0), (-40.0, 120.0), (-80.0, 80.0), 1.0)
    return surf, cl.make_sonar(surf, CFG)


def gated(frame, prev, i):
    """The frame as the sonar gave it, outliers gated (a raw outlier at half the range maps 20 m shallow)."""
    return frame[outlier_gate(frame)]


@pytest.fixture(scope="module")
def flat_run(flat):
    surf, mbes = flat
    return cl.run(gated, surf, TILE, START, GOAL, CFG, seed=0, mbes=mbes)


def test_a_quick_run_reaches_its_goal_on_a_flat_seabed(flat_run):
    r = flat_run
    assert r.stop_reason == "goal" and r.reached and not r.collided, r.message
    assert np.hypot(*(r.states[-1, :2] - np.array(GOAL))) < CFG.goal_tol_m
    # it flew at about its target altitude the whole way, never near the seabed
    assert r.min_clearance_m > CFG.altitude_m - 3.0
    assert abs(np.median(r.clearance) - CFG.altitude_m) < 1.5
    # it mapped as it went: one ping a second, every frame fused, the map under the path observed
    assert len(r.ping_t) == int(np.ceil(r.t[-1] / CFG.ping_period_s)) and (r.n_points > 0).all()
    look = r.tmap.lookup(r.states[2:, 0], r.states[2:, 1])
    assert look["valid"].mean() > 0.9
    err = np.abs(look["depth"][look["valid"]] - 40.0)
    assert np.median(err) < 0.05 and np.mean(err < 0.3) > 0.9       # a few outliers pass the gate
    m = r.metrics()
    assert m["length_m"] >= np.hypot(*(np.array(GOAL) - START)) - CFG.goal_tol_m
    assert m["pings"] == len(r.period_ms) and len(r.snapshots) >= 2


def test_the_run_layout_and_the_odometry(flat_run):
    r = flat_run
    n = len(r.t)
    assert r.states.shape == r.estimates.shape == (n, 12) and r.plan_ms.shape == (n - 1,)
    assert np.all(np.diff(r.t) > 0) and len(r.clearance) == len(r.clearance_t)
    assert r.period_ms.shape == r.recon_ms.shape == r.map_ms.shape == r.ping_t.shape
    assert np.all(r.period_ms >= r.recon_ms + r.map_ms)            # plus the period's MPPI cycles
    # the INS error: a random walk, small after ~20 s, but not the truth
    err = np.hypot(*(r.estimates[:, :2] - r.states[:, :2]).T)
    assert 0 < err[-1] < 1.0
    s = cl.summarise([r])
    assert s["n_reached"] == 1 and s["n_collided"] == 0 and s["length_m"] == pytest.approx(r.metrics()["length_m"])


def test_same_seed_same_run_and_no_ins_noise_means_odometry_is_truth(flat):
    surf, mbes = flat
    short = cl.ClosedLoopConfig(beam_resolution_deg=2.0, points_per_frame=600, num_samples=64, duration_s=4.0,
                                map_resolution_m=2.0, ins_noise=None)
    a = cl.run(gated, surf, TILE, START, GOAL, short, seed=3, mbes=mbes)
    b = cl.run(gated, surf, TILE, START, GOAL, short, seed=3, mbes=mbes)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.estimates, a.states)
    assert a.stop_reason == "time" and "time limit" in a.message


def test_the_loop_stops_with_a_clear_message_when_the_map_says_the_goal_is_unreachable(flat):
    surf, mbes = flat
    buried = np.array([GOAL[0], GOAL[1], 42.0])                  # 2 m below the 40 m seabed
    r = cl.run(gated, surf, TILE, START, GOAL, CFG, seed=0, mbes=mbes, goal=buried)
    assert r.stop_reason == "unreachable" and not r.reached and not r.collided
    assert "cannot be reached" in r.message and "below the mapped seabed" in r.message
    # it stopped once the sonar had mapped the goal's cell, well before the time limit
    assert r.t[-1] < CFG.duration_s / 2 and r.tmap.lookup(GOAL[0], GOAL[1])["valid"]


def test_bad_input_raises(flat):
    surf, mbes = flat
    with pytest.raises(ValueError, match="outside the map's tile"):
        cl.run(gated, surf, TILE, START, (200.0, 0.0), CFG, mbes=mbes)
    with pytest.raises(ValueError, match="multiple of replan_dt_s"):
        cl.ClosedLoopConfig(ping_period_s=0.7)
    with pytest.raises(ValueError, match="positive integer"):
        cl.ClosedLoopConfig(num_samples=0)
    with pytest.raises(ValueError, match="unknown method"):
        cl.frame_reconstructor("nope", None)


def test_the_gp_map_fits_every_ping_afresh_or_starts_it_from_the_last_pings_fit():
    from studyutils.recon import baselines, methods
    from studyutils.study import config
    from studyutils.study.seeding import stream

    cfg = config.preset_for(True, 0)
    rng = np.random.default_rng(0)

    def ping():
        xy = rng.uniform(-10, 10, (300, 2))
        return np.column_stack([xy, 40.0 + 0.1 * xy[:, 0] + rng.normal(0, 0.05, 300)])

    a, b = ping(), ping()
    online, afresh = cl.frame_reconstructor("gp", cfg, seed=3, gp_warm_iterations=15), cl.frame_reconstructor("gp", cfg, seed=3)

    def cold(frame, i):
        return methods.reconstruct_inputs("gp", frame, None, cfg, rng=stream(3, f"closed_loop/gp/{i}"))
    # the first ping is fit afresh either way; the second starts from the first's hyper-parameters
    np.testing.assert_array_equal(online(a, None, 0), cold(a, 0))
    np.testing.assert_array_equal(afresh(a, None, 0), cold(a, 0))
    np.testing.assert_array_equal(afresh(b, a, 1), cold(b, 1))
    warm = online(b, a, 1)
    assert warm.shape == cold(b, 1).shape and not np.array_equal(warm, cold(b, 1))
    hyper = baselines.gp_reconstruction(a[outlier_gate(a, cfg.model.gate_m)], len(warm), stream(3, "closed_loop/gp/0"),
                                        with_hyper=True)[1]
    again = baselines.OnlineGP(15)
    again.hyper = hyper
    np.testing.assert_array_equal(warm, again(b[outlier_gate(b, cfg.model.gate_m)], len(warm), stream(3, "closed_loop/gp/1")))
