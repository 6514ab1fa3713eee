"""The map grid's CRS (UTM zone, meridian convergence) and the frame rule that brings a real
survey to the training geometry."""

import json
import math

import numpy as np
import pytest

from studyutils.io import framing, registry
from studyutils.io.crs import GridProjection, parse_crs, utm_for
from studyutils.sim.dataset import training_frame
from studyutils.study.config import get_preset
from studyutils.study.paths import ROOT


def test_utm_zone_of_a_position_north_and_south():
    assert utm_for(37.8, -122.4).to_epsg() == 32610  # San Francisco Bay
    assert utm_for(-33.9, 151.2).to_epsg() == 32756  # Sydney
    assert utm_for(51.4, 3.0).to_epsg() == 32631  # the Belgian coast
    with pytest.raises(ValueError, match="UTM covers"):
        utm_for(86.0, 0.0)
    assert parse_crs("EPSG:32610").to_epsg() == 32610 and parse_crs("32631").to_epsg() == 32631
    with pytest.raises(ValueError, match="not projected"):
        parse_crs("EPSG:4326")
    with pytest.raises(ValueError, match="unknown CRS"):
        parse_crs("EPSG:999999")


def test_grid_heading_turns_by_the_meridian_convergence():
    import pyproj

    proj = GridProjection(pyproj.CRS.from_epsg(32610))
    lat, lon = np.array([37.8, 37.8, 10.0]), np.array([-122.4, -125.9, -123.0])  # east, west of and on the meridian
    got = np.rad2deg(proj.convergence_rad(lat, lon))
    want = [pyproj.Proj(proj.crs).get_factors(o, a).meridian_convergence for a, o in zip(lat, lon)]
    np.testing.assert_allclose(got, -np.array(want), atol=1e-6)  # true north's grid bearing is minus the convergence
    assert got[0] < 0 < got[1] and abs(got[2]) < 1e-6
    assert proj.cf_attrs()["epsg_code"] == "EPSG:32610" and "crs_wkt" in proj.cf_attrs()


def test_training_frame_is_the_study_fan_over_a_flat_seabed():
    t = training_frame(get_preset("full"), "ur")
    assert t.across_m == pytest.approx(2 * 50 * math.tan(math.radians(60)))
    assert t.along_m == pytest.approx(2 * 50 * math.tan(math.radians(20)))
    assert t.points_in == 4000 and training_frame(get_preset("full"), "rm").altitude_m == 35
    with pytest.raises(ValueError, match="family"):
        training_frame(get_preset("full"), "xx")


def _geom(**kw):
    base = dict(altitude_m=10.5, swath_width_m=38.7, ping_step_m=0.038, ping_period_s=0.052, returns_per_ping=255,
                pings=923)
    return framing.SurveyGeometry(**{**base, **kw})


def test_frame_rule_matches_the_training_footprint_and_says_where_it_cannot():
    t = training_frame(get_preset("full"), "ur")
    s = framing.frame_settings(_geom(), t)
    assert s.scale == pytest.approx(t.across_m / 38.7)
    assert s.pings_per_frame * 0.038 * s.scale == pytest.approx(t.along_m, rel=0.01)
    assert s.chosen == {"scale": True, "pings_per_frame": True} and s.notes == ()
    user = framing.frame_settings(_geom(), t, scale=2.0, pings_per_frame=10)
    assert (user.scale, user.pings_per_frame) == (2.0, 10) and not any(user.chosen.values())
    assert any("training altitude" in n for n in user.notes)  # 21 m above the seabed at scale 2, not 50
    sparse = framing.frame_settings(_geom(), t, pings_per_frame=2)
    assert any("fewer than any training frame" in n for n in sparse.notes)  # 2 x 255 returns < 1000
    short = framing.frame_settings(_geom(pings=9, returns_per_ping=100), t)
    assert short.pings_per_frame == 9 and any("the file holds 9" in n for n in short.notes)
    with pytest.raises(ValueError, match="swath width"):
        framing.frame_settings(_geom(swath_width_m=float("nan")), t)
    with pytest.raises(ValueError, match="outside"):
        framing.frame_settings(_geom(), t, scale=1e4)


def test_the_real_xtf_measures_as_fig05_reports():
    from studyutils.io import frames as fio

    try:
        path = registry.fetch("r2sonic_xtf")
    except registry.DataError as err:
        pytest.skip(f"real data file not available: {err}")
    src = fio.open_frames(path, train=training_frame(get_preset("full")))
    geom = src.geometry
    assert geom.pings == 923 and 250 < geom.returns_per_ping <= 256
    assert 0.05 < geom.ping_period_s < 0.055 and 10 < geom.altitude_m < 11
    swath = json.loads((ROOT / "figures" / "fig05_realworld_swath.json").read_text())["numbers"]["real"]
    assert geom.swath_width_m == pytest.approx(swath["swath_width_m"], rel=0.02)
    assert geom.ping_step_m == pytest.approx(swath["ping_step_m"], rel=0.03)
    assert src.crs.epsg == 32610 and src.n_frames == math.ceil(923 / src.settings.pings_per_frame)
