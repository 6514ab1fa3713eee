"""The mission set of low terrain following (studyutils.nav.missions): routes, k, the table, one flown mission."""

import json

import numpy as np
import pytest

from studyutils.nav import closed_loop as cl
from studyutils.nav import missions as mi
from studyutils.sim.terrain import Surface
from studyutils.study import config

TILE = (0.0, 200.0, 0.0, 200.0)


def _ridges():
    """A seabed at 50 m with 4 m ridges every 25 m along x (heights rise 4 m over them)."""
    return Surface.sample(lambda gx, gy: 50.0 - 4.0 * np.sin(np.pi * gx / 25.0) ** 2, (-10.0, 210.0), (-10.0, 210.0), 1.0)


def test_the_config_refuses_what_cannot_be_flown():
    for bad in ({"family": "moon"}, {"validation_share": 1.0}, {"k_grid": ()}, {"k_grid": (-1.0,)}, {"n_test": 0},
                {"gp_warm_iterations": -1}):
        with pytest.raises(ValueError):
            mi.MissionSetConfig(**bad)


def test_the_study_set_in_each_mode():
    full, quick = mi.study_set(False, {"guidance": 1.0, "steps": 3}), mi.study_set(True, {"guidance": 1.0, "steps": 3})
    assert (full.n_validation, full.n_test, full.seeds, full.returns_per_frame) == (6, 20, 3, 1000)
    assert (quick.n_validation, quick.n_test, quick.seeds, quick.returns_per_frame) == (2, 2, 1, 300)
    assert full.gp_warm_iterations == 0  # the study's GP fits every ping afresh
    some = mi.study_set(False, {"guidance": 2.0, "steps": 5}, n_test=4, gp_warm_iterations=15)
    assert (some.n_test, some.seeds, some.sampling["steps"], some.gp_warm_iterations) == (4, 3, 5, 15)


def test_route_rise_measures_relief_above_the_straight_line():
    surf = _ridges()
    assert mi.route_rise(surf, (0.0, 50.0), (25.0, 50.0)) == pytest.approx(4.0, abs=0.05)   # across one ridge
    assert mi.route_rise(surf, (0.0, 50.0), (0.0, 90.0)) == pytest.approx(0.0, abs=1e-9)    # along a trough


def test_routes_lie_in_their_strip_rise_enough_and_pass_the_feasibility_check():
    surf = _ridges()
    ms = mi.MissionSetConfig(n_validation=3, n_test=5, length_m=40.0, min_rise_m=3.0)
    asked = []

    def feasible(m):
        asked.append(m)
        return len(asked) % 2 == 0                                  # every other candidate rejected

    routes, search = mi.draw_missions(surf, TILE, ms, seed=0, feasible=feasible)
    cut = TILE[0] + ms.validation_share * (TILE[1] - TILE[0])
    assert [r.split for r in routes] == ["validation"] * 3 + ["test"] * 5
    for r in routes:
        xs = (r.start_xy[0], r.goal_xy[0])
        assert (max(xs) <= cut) if r.split == "validation" else (min(xs) >= cut)
        assert np.hypot(*np.subtract(r.goal_xy, r.start_xy)) == pytest.approx(40.0)
        assert r.rise_m >= 3.0 and r.rise_m == pytest.approx(mi.route_rise(surf, r.start_xy, r.goal_xy))
    assert [r.index for r in routes] == [0, 1, 2, 0, 1, 2, 3, 4]
    assert search["test"]["feasible"] == 5 and len(search["test"]["rises_rejected"]) >= 4
    assert search["validation"]["drawn"] >= search["validation"]["in_strip"] >= search["validation"]["rising"]
    again, _ = mi.draw_missions(surf, TILE, ms, seed=0)            # seeded: the same candidates
    assert len(again) == 8 and again[0].split == "validation"


def test_a_seabed_without_relief_says_so():
    flat = Surface.sample(lambda gx, gy: np.full_like(gx, 50.0), (-10.0, 210.0), (-10.0, 210.0), 2.0)
    with pytest.raises(ValueError, match="lower min_rise_m"):
        mi.draw_missions(flat, TILE, mi.MissionSetConfig(n_validation=1, n_test=1))


def _result(index, seed, violation=False, collided=False, reached=True, clearance=2.0, length=40.0, errors=()):
    return {"index": index, "seed": seed, "violation": violation, "collided": collided, "reached": reached,
            "min_clearance_m": clearance, "mean_clearance_m": clearance + 1.0, "length_m": length, "time_s": 20.0,
            "smoothness": 1.0, "depth_variation_m": 3.0, "energy_trim_s": 20.0, "map_error_mean_m": 0.1,
            "time_below_hard_s": 0.0, "period_ms": [10.0, 20.0], "stop_reason": "goal" if reached else "collision",
            "map_errors_sample": list(errors)}


def test_choose_k_takes_the_smallest_safe_k_and_otherwise_the_fewest_failures():
    safe = {0.0: [_result(0, 0, violation=True), _result(1, 0)], 1.0: [_result(0, 0), _result(1, 0)],
            2.0: [_result(0, 0), _result(1, 0)]}
    assert mi.choose_k(safe)[0] == 1.0
    # a k that is safe only because it reaches fewer goals is passed over for a larger one that reaches them
    lazy = {0.0: [_result(0, 0, violation=True), _result(1, 0)],
            1.0: [_result(0, 0, reached=False), _result(1, 0)], 2.0: [_result(0, 0), _result(1, 0)]}
    assert mi.choose_k(lazy)[0] == 2.0
    never = {0.0: [_result(0, 0, violation=True, collided=True)], 1.0: [_result(0, 0, violation=True)],
             2.0: [_result(0, 0, violation=True)]}
    k, score = mi.choose_k(never)
    assert k == 1.0 and score[0.0] == {"violations": 1, "collisions": 1, "reached": 1, "n": 1}


def test_common_sigma_is_the_683_quantile_of_the_pooled_errors():
    rs = [_result(0, 0, errors=np.linspace(0, 1, 101)), _result(1, 0, errors=np.linspace(0, 1, 101))]
    assert mi.common_sigma(rs) == pytest.approx(0.683, abs=0.005)
    assert mi.common_sigma([_result(0, 0)]) == 0.0


def test_paired_difference_pairs_missions_and_separates_only_beyond_the_spread():
    a = [_result(i, s, clearance=1.0 + 0.01 * i) for i in range(10) for s in range(3)]
    b = [_result(i, s, clearance=2.0 + 0.01 * i) for i in range(10) for s in range(3)]
    d = mi.paired_difference(a, b, "min_clearance_m")
    assert d["mean"] == pytest.approx(-1.0) and d["separated"] and d["n_routes"] == 10
    same = mi.paired_difference(a, a, "violation")
    assert same["mean"] == 0.0 and not same["separated"]
    noisy = [_result(i, s, clearance=2.0 + (0.5 if i % 2 else -0.5)) for i in range(10) for s in range(3)]
    assert not mi.paired_difference(noisy, b[:], "min_clearance_m")["separated"]
    with pytest.raises(ValueError, match="share no mission"):
        mi.paired_difference(a, [_result(99, 0)], "violation")


def test_summarise_counts_and_averages_the_reached_missions():
    rs = [_result(0, 0), _result(1, 0, violation=True, clearance=0.5), _result(2, 0, reached=False, collided=True,
                                                                           clearance=-0.2, length=10.0)]
    s = mi.summarise(rs)
    assert (s["n"], s["reached"], s["collisions"], s["violations"]) == (3, 2, 1, 1)
    assert s["min_clearance_m"] == -0.2 and s["length_m"] == 40.0
    assert s["period_ms_median"] == 15.0 and s["stop_reasons"]["collision"] == 1
    with pytest.raises(ValueError):
        mi.summarise([])


def test_run_needs_a_reconstructor_or_a_known_map():
    surf = _ridges()
    with pytest.raises(ValueError, match="either a reconstruct"):
        cl.run(None, surf, TILE, (10.0, 10.0), (50.0, 10.0))


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    cfg = config.preset_for(True, 0)
    ms = mi.MissionSetConfig(n_validation=1, n_test=1, returns_per_frame=300, num_samples=64, length_m=25.0,
                             duration_s=30.0)
    surface, tile = mi.nav_tile(ms.family, cfg.seed, cfg.data.nav_tile_m)
    routes, _ = mi.draw_missions(surface, tile, ms)
    return cfg, ms, routes[-1]


def test_one_mission_flown_on_the_oracle_and_on_the_raw_map(flown, tmp_path, monkeypatch):
    cfg, ms, route = flown
    monkeypatch.setenv("STUDYUTILS_CACHE_DIR", str(tmp_path))
    oracle, run = mi.fly_mission("oracle", route, 0, 0.0, ms, cfg, keep_run=True)
    assert oracle["map_error_q683_m"] == 0.0 and run.n_returns.sum() == 0       # the oracle pings nothing
    assert oracle["violation"] == (oracle["min_clearance_m"] < 1.0)
    raw = mi.fly_all([("raw", route, 0, 0.5, ms, cfg)])[0]
    assert raw["margin_m"] == 0.5 and raw["stop_reason"] in cl.STOP_REASONS and raw["map_error_q683_m"] > 0
    assert 0 < len(raw["map_errors_sample"]) <= 400 and len(raw["period_ms"]) == raw["pings"]
    cached = list((tmp_path / "missions").glob("raw_*.json"))
    assert len(cached) == 1 and json.loads(cached[0].read_text()) == raw
    assert mi.fly_all([("raw", route, 0, 0.5, ms, cfg)])[0] == raw                # read back, not flown again
    with pytest.raises(ValueError, match="unknown map"):
        mi.fly_mission("lidar", route, 0, 0.0, ms, cfg)


def test_the_mission_cache_key_follows_the_source_of_every_module_the_loop_reaches(tmp_path, monkeypatch):
    import hashlib
    import shutil

    from studyutils.recon import checkpoint
    from studyutils.study import sources

    nothing, key = hashlib.sha256().hexdigest()[:12], mi._code_key()
    assert key != nothing and key != checkpoint.source_version(cl)    # not only the recon modules
    # a copy of the package with one edited module the closed loop imports (the cost) hashes differently
    copy = tmp_path / "studyutils"
    shutil.copytree(sources.ROOT, copy, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(sources, "ROOT", copy)
    assert mi._code_key() == key
    (copy / "nav" / "cost.py").write_text((copy / "nav" / "cost.py").read_text() + "\n# edited\n")
    assert mi._code_key() != key
