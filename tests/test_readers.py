"""Sonar file readers: counts and ranges against the data README and the registry's stated facts,
independent geometric checks (roll stabilisation, across-track consistency, geodesy), and clean
refusal of truncated, corrupted and foreign files."""

import datetime as dt
import shutil

import numpy as np
import pytest

from studyutils.io import readers
from studyutils.io.readers import Swath
from studyutils.io.readers.common import _level, _resample
from studyutils.study import paths

needs_data = pytest.mark.skipif(
    paths.data_mirror() is None, reason="STUDYUTILS_DATA_MIRROR not set (make test sets it)"
)


def _fetch(name):
    from studyutils.io.registry import fetch

    return fetch(name)


def _stated(name):
    from studyutils.io.registry import REGISTRY

    return REGISTRY[name].stated


@pytest.fixture(scope="module")
def xtf():
    return readers.read_r2sonic_xtf(_fetch("r2sonic_xtf"))


@pytest.fixture(scope="module")
def gsf():
    return readers.read_gsf(_fetch("noaa_em302_gsf"))


@pytest.fixture(scope="module")
def em2040():
    return readers.read_kongsberg_all(_fetch("belgica_em2040_all"))


def _utc_date(t):
    return dt.datetime.fromtimestamp(float(t), dt.timezone.utc).date()


def _half_copy(src, dst):
    data = src.read_bytes()
    dst.write_bytes(data[: len(data) // 2])
    return dst


def _rejected_rate(swath, lo, hi):
    ang = np.abs(swath.beam_angle_deg)
    m = np.isfinite(ang) & (ang >= lo) & (ang < hi)
    return float((~swath.valid[m]).mean()), int(m.sum())


# ------------------------------------------------------------------------------------------
# Swath type and helpers (no data needed)


def _toy_swath(heading_deg=0.0, lat=45.0, lon=10.0, n_pings=2):
    pts = np.zeros((n_pings, 3, 3))
    pts[:, 0] = [1.0, 0.0, 10.0]  # 1 m forward
    pts[:, 1] = [0.0, 1.0, 10.0]  # 1 m starboard
    pts[:, 2] = np.nan
    valid = np.array([[True, True, False]] * n_pings)
    position = np.array([[lat + 1e-3 * i, lon + 1e-3 * i, 0.5] for i in range(n_pings)])
    attitude = np.array([[0.0, 0.0, np.deg2rad(heading_deg)]] * n_pings)
    return Swath(pts, valid, np.arange(n_pings, dtype=float), position, attitude,
                 np.zeros((n_pings, 3)), "toy")


def test_georeference_applies_heading_and_origin_depth():
    g = _toy_swath(heading_deg=90.0).georeference()  # heading east
    np.testing.assert_allclose(g[0, 0], [0.0, 1.0, 10.5], atol=1e-12)  # forward -> east
    np.testing.assert_allclose(g[0, 1], [-1.0, 0.0, 10.5], atol=1e-12)  # starboard -> south
    assert np.isnan(g[0, 2]).all()  # invalid beam stays NaN


def test_georeference_flat_earth_matches_series_for_metres_per_degree():
    # independent: metres per degree on WGS84 from the standard series at 45 deg latitude
    phi = np.deg2rad(45.0)
    m_lat = 111132.954 - 559.822 * np.cos(2 * phi) + 1.175 * np.cos(4 * phi)
    m_lon = 111412.84 * np.cos(phi) - 93.5 * np.cos(3 * phi) + 0.118 * np.cos(5 * phi)
    g = _toy_swath(heading_deg=0.0).georeference()
    shift = g[1, 0] - g[0, 0]  # second ping is 0.001 deg north and east of the first
    np.testing.assert_allclose(shift[:2], [1e-3 * m_lat, 1e-3 * m_lon], rtol=2e-4)


def test_swath_refuses_bad_shapes_and_inconsistent_validity():
    s = _toy_swath()
    with pytest.raises(ValueError, match="points must be"):
        Swath(np.zeros((2, 3)), s.valid, s.time_s, s.position, s.attitude, s.beam_angle_deg, "bad")
    with pytest.raises(ValueError, match="attitude must have shape"):
        Swath(s.points, s.valid, s.time_s, s.position, s.attitude[:1], s.beam_angle_deg, "bad")
    with pytest.raises(ValueError, match="marked valid have non-finite"):
        Swath(s.points, np.ones((2, 3), bool), s.time_s, s.position, s.attitude, s.beam_angle_deg, "bad")
    with pytest.raises(ValueError, match="position_crs"):
        Swath(s.points, s.valid, s.time_s, s.position, s.attitude, s.beam_angle_deg, "bad", position_crs="utm")


def test_swath_blanks_invalid_beams_without_touching_input():
    pts = np.ones((1, 2, 3))
    s = Swath(pts, np.array([[True, False]]), [0.0], [[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]], np.zeros((1, 2)), "t")
    assert np.isnan(s.points[0, 1]).all() and np.isfinite(s.points[0, 0]).all()
    assert (pts == 1).all()
    assert (s.n_pings, s.n_beams, s.valid_fraction) == (1, 2, 0.5)


def test_resample_interpolates_extrapolates_and_wraps_heading():
    t_src = np.array([0.0, 1.0, 2.0])
    out, extra = _resample(t_src, 2.0 * t_src, np.array([0.5, 2.5, 5.0]), max_gap_s=0.6)
    np.testing.assert_allclose(out[:2, 0], [1.0, 5.0])  # linear inside and 0.5 s beyond
    assert np.isnan(out[2, 0]) and extra.tolist() == [False, True, False]
    out, _ = _resample(np.array([0.0, 10.0, 20.0]), np.array([0.0, 10.0, 15.0]), np.array([5.0]),
                       max_gap_s=1.0)
    assert np.isnan(out[0, 0])  # 5 s from the nearest sample
    heading = np.deg2rad([[359.0], [1.0]])
    out, _ = _resample(np.array([0.0, 1.0]), heading, np.array([0.5]), max_gap_s=1.0, angle=True)
    assert abs(np.rad2deg(out[0, 0]) % 360.0) < 1e-9 or abs(np.rad2deg(out[0, 0]) - 360.0) < 1e-9


def test_level_rotation_matches_matrix_product():
    roll, pitch = 0.1, -0.05
    rx = np.array([[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]])
    ry = np.array([[np.cos(pitch), 0, np.sin(pitch)], [0, 1, 0], [-np.sin(pitch), 0, np.cos(pitch)]])
    v = np.array([0.0, 3.0, 10.0])
    np.testing.assert_allclose(_level(v[1], v[2], roll, pitch), ry @ rx @ v, atol=1e-12)


# ------------------------------------------------------------------------------------------
# PLY / PCD


@pytest.mark.parametrize("ext", ["ply", "pcd"])
def test_point_cloud_round_trip_is_exact(tmp_path, ext):
    pts = np.random.default_rng(0).normal(size=(500, 3)) * 1e3 + [4.5e5, 6.1e6, -30.0]
    path = readers.write_point_cloud(tmp_path / f"cloud.{ext}", pts)
    back = readers.read_point_cloud(path)
    assert back.dtype == np.float64 and back.shape == pts.shape
    np.testing.assert_array_equal(back, pts)


def test_write_point_cloud_refuses_bad_clouds(tmp_path):
    with pytest.raises(ValueError, match="empty"):
        readers.write_point_cloud(tmp_path / "a.ply", np.zeros((0, 3)))
    with pytest.raises(ValueError, match="NaN"):
        readers.write_point_cloud(tmp_path / "a.ply", np.array([[0.0, 1.0, np.nan]]))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        readers.write_point_cloud(tmp_path / "a.ply", np.zeros((4, 2)))
    with pytest.raises(ValueError, match="unsupported"):
        readers.write_point_cloud(tmp_path / "a.xyz", np.zeros((4, 3)))
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("ext", ["ply", "pcd"])
def test_read_point_cloud_refuses_truncated_and_foreign(tmp_path, ext):
    full = readers.write_point_cloud(tmp_path / f"full.{ext}", np.arange(3000.0).reshape(1000, 3))
    half = _half_copy(full, tmp_path / f"half.{ext}")
    with pytest.raises(ValueError, match="truncated") as err:
        readers.read_point_cloud(half)
    assert str(half) in str(err.value)
    foreign = tmp_path / f"foreign.{ext}"
    foreign.write_bytes(b"\x7b\xca" + b"\0" * 2000)
    with pytest.raises(ValueError, match=f"not a {ext.upper()} file"):
        readers.read_point_cloud(foreign)


# ------------------------------------------------------------------------------------------
# R2Sonic XTF


@needs_data
def test_xtf_counts_and_timing_match_readme(xtf):
    stated = _stated("r2sonic_xtf")
    assert (xtf.n_pings, xtf.n_beams) == (stated["pings"], stated["beams"]) == (923, 256)
    assert xtf.meta["n_position_packets"] == 1204 and xtf.meta["n_attitude_packets"] == 1203
    assert xtf.meta["packet_counts"] == {3: 1203, 65: 923, 107: 1204}
    assert np.median(np.diff(xtf.time_s)) == pytest.approx(0.052, abs=0.001)
    assert np.all(np.diff(xtf.time_s) > 0)
    assert _utc_date(xtf.time_s[0]) == dt.date(2015, 7, 8)  # file name 150708
    assert xtf.meta["frequency_hz"] == 400e3 and xtf.meta["model"] == "2026"
    lat, lon = np.nanmean(xtf.position[:, 0]), np.nanmean(xtf.position[:, 1])
    assert 37.4 < lat < 38.2 and -122.6 < lon < -122.1  # San Francisco Bay
    # every beam has a Q0 detection that passed both R2Sonic filters: only the residual gate rejects
    assert set(np.unique(xtf.meta["reject_rule"]).tolist()) == {0, readers.xtf.R2S_REJECT_RESIDUAL}
    assert np.array_equal(xtf.valid, xtf.meta["reject_rule"] == 0) and xtf.valid_fraction > 0.99


@needs_data
def test_xtf_georeferenced_depth_and_swath_width(xtf):
    g = xtf.georeference()
    d = g[..., 2][xtf.valid]
    assert 9.5 < np.median(d) < 11.5  # README: about 10 m
    lo, hi = np.percentile(d, [1, 99])
    assert 8.5 < lo and hi < 12.5
    width = np.nanmax(xtf.points[..., 1], axis=1) - np.nanmin(xtf.points[..., 1], axis=1)
    assert 33.0 < np.median(width) < 42.0  # README: 36 m; measured 38.7 m (beams to +-61.8 deg)
    east = g[..., 1]
    assert np.nanmax(east) - np.nanmin(east) < 200.0  # a compact patch, not a wild projection


@needs_data
def test_xtf_beams_are_roll_stabilised_once_roll_is_removed(xtf):
    # independent evidence for the roll sign and timing: the sonar steers its beams against
    # roll, so array angle minus interpolated roll is constant (+-61.8 deg, README +-62)
    roll = np.rad2deg(xtf.attitude[:, 0])
    outer_port, outer_stbd = xtf.beam_angle_deg[:, 0], xtf.beam_angle_deg[:, -1]
    assert np.std(outer_port) > 1.0
    assert np.std(outer_port - roll) < 0.2 and np.std(outer_stbd - roll) < 0.2
    assert np.mean(outer_port - roll) == pytest.approx(-62.0, abs=0.5)
    assert np.mean(outer_stbd - roll) == pytest.approx(62.0, abs=0.5)


@needs_data
def test_xtf_roll_makes_across_track_profiles_consistent(xtf):
    # ping-to-ping change of the across-track seabed slope: smallest with roll applied as read
    r = xtf.meta["range_m"]
    a = np.deg2rad(xtf.beam_angle_deg)
    inner = np.abs(xtf.beam_angle_deg) < 45

    def slope_jitter(roll):
        theta = a - roll[:, None]
        y, z = r * np.sin(theta), r * np.cos(theta)
        s = [np.polyfit(y[i, inner[i]], z[i, inner[i]], 1)[0] for i in range(len(r))]
        return np.std(np.diff(s))

    roll = xtf.attitude[:, 0]
    applied = slope_jitter(roll)
    assert applied * 5 < slope_jitter(np.zeros_like(roll))
    assert applied * 5 < slope_jitter(-roll)
    y_read = xtf.points[..., 1]
    np.testing.assert_allclose(y_read[xtf.valid], (r * np.sin(a - roll[:, None]))[xtf.valid], atol=0.2)  # small pitch


@needs_data
def test_xtf_heave_sign_reduces_nadir_depth_jitter(xtf):
    # heave (positive up) moves the sonar: depth below the mean surface = z - heave
    levelled = np.deg2rad(xtf.beam_angle_deg) - xtf.attitude[:, :1]
    nadir = np.where(np.abs(levelled) < np.deg2rad(10.0), xtf.points[..., 2], np.nan)
    z = np.nanmedian(nadir, axis=1)  # (P,) depth below the sonar
    heave = xtf.meta["heave_m"]
    np.testing.assert_allclose(xtf.position[:, 2], -heave)

    def jitter(series):  # along-track high-pass: minus a 41-ping running mean
        return np.std((series - np.convolve(series, np.ones(41) / 41, "same"))[30:-30])

    assert jitter(z - heave) < jitter(z) < jitter(z + heave)


@needs_data
def test_xtf_refuses_truncated_corrupt_and_foreign(tmp_path):
    src = _fetch("r2sonic_xtf")
    half = _half_copy(src, tmp_path / "half.xtf")
    with pytest.raises(ValueError, match="truncated at byte") as err:
        readers.read_r2sonic_xtf(half)
    assert str(half) in str(err.value)
    ply = readers.write_point_cloud(tmp_path / "cloud.ply", np.ones((5, 3)))
    with pytest.raises(ValueError, match="not an XTF file: bad magic"):
        readers.read_r2sonic_xtf(ply)
    with pytest.raises(ValueError, match="not an XTF file"):
        readers.read_r2sonic_xtf(_fetch("belgica_em2040_all"))
    bad = tmp_path / "bad.xtf"
    data = bytearray(src.read_bytes())
    first_bth0 = data.find(b"BTH0")
    data[first_bth0: first_bth0 + 4] = b"XXXX"
    bad.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="expected 'BTH0'"):
        readers.read_r2sonic_xtf(bad)


# ------------------------------------------------------------------------------------------
# EM302 GSF


@needs_data
def test_gsf_counts_depths_and_flags_match_readme(gsf):
    stated = _stated("noaa_em302_gsf")
    assert (gsf.n_pings, gsf.n_beams) == (stated["pings"], stated["beams"]) == (50, 432)
    depth = gsf.points[..., 2][gsf.valid]
    lo, hi = np.percentile(depth, [1, 99])
    assert lo == pytest.approx(1240.0, abs=20.0) and hi == pytest.approx(2290.0, abs=20.0)  # README 1.24-2.29 km
    assert 1.0 - gsf.valid_fraction == pytest.approx(0.03, abs=0.005)  # README: 3 % rejected
    assert set(np.unique(gsf.flags)) <= {0, 5}  # accepted, or ignore + manually edited
    assert np.array_equal(gsf.valid, (gsf.flags & 1) == 0)
    assert _utc_date(gsf.time_s[0]) == dt.date(2018, 11, 2)
    assert np.all(np.diff(gsf.time_s) > 0)


@needs_data
def test_gsf_rejections_rise_with_beam_angle(gsf):
    inner, n_inner = _rejected_rate(gsf, 0, 30)
    mid, _ = _rejected_rate(gsf, 30, 40)
    outer, n_outer = _rejected_rate(gsf, 50, 60)
    assert n_inner > 5000 and n_outer > 1000
    assert inner < 0.02 and outer > 0.05  # README: about 1 % below 30 deg, 6.5 % at 50-60 deg
    assert inner < mid < outer


@needs_data
def test_gsf_latlon_swap_is_detected_and_geometry_consistent(gsf):
    assert gsf.meta["latlon_swapped"] is True
    assert 17.0 < gsf.position[0, 0] < 19.0 and -66.0 < gsf.position[0, 1] < -63.0  # Caribbean
    # beam angles positive to starboard: same side as the across-track distance off nadir
    ang, y = gsf.beam_angle_deg, gsf.points[..., 1]
    m = gsf.valid & (np.abs(ang) > 15)
    assert np.mean(np.sign(ang[m]) == np.sign(y[m])) > 0.99
    g = gsf.georeference()
    track = np.hypot(*(g[-1, :, :2] - g[0, :, :2]).T)
    assert 200 < np.nanmedian(track) < 2000  # 50 pings at ~6.3 s


@needs_data
def test_gsf_refuses_truncated_and_foreign(tmp_path):
    src = _fetch("noaa_em302_gsf")
    half = _half_copy(src, tmp_path / "half.gsf")
    with pytest.raises(ValueError, match="truncated or corrupt") as err:
        readers.read_gsf(half)
    assert str(half) in str(err.value)
    with pytest.raises(ValueError, match="not a GSF file"):
        readers.read_gsf(_fetch("r2sonic_xtf"))
    tiny = tmp_path / "tiny.gsf"
    tiny.write_bytes(src.read_bytes()[:100])
    with pytest.raises(ValueError, match="tiny.gsf"):
        readers.read_gsf(tiny)


# ------------------------------------------------------------------------------------------
# EM2040 .all


@needs_data
def test_all_datagram_rows_match_stated_counts():
    s = readers.read_kongsberg_all(_fetch("belgica_em2040_all"), combine_heads=False)
    stated = _stated("belgica_em2040_all")
    assert (s.n_pings, s.n_beams) == (stated["pings"], stated["beams"]) == (9, 256)
    assert sorted(set(s.meta["head_serial"].tolist())) == [2004, 2031]


@needs_data
def test_all_dual_head_combined_per_ping(em2040):
    assert (em2040.n_pings, em2040.n_beams) == (5, 512)
    assert em2040.meta["heads_per_ping"].tolist() == [2, 2, 2, 2, 1]
    assert not em2040.valid[-1, 256:].any() and em2040.valid[-1, :256].all()  # last ping: one head
    y = em2040.points[..., 1]
    assert np.nanmean(y[:, :256]) < 0 < np.nanmean(y[:, 256:])  # port head first
    z = em2040.points[..., 2][em2040.valid]
    assert 9.0 < z.min() and z.max() < 10.5  # README: about 10 m below the transducer
    assert np.all(np.diff(em2040.time_s) == pytest.approx(1.013, abs=0.01))
    assert _utc_date(em2040.time_s[0]) == dt.date(2022, 11, 9)
    assert 51.0 < em2040.position[2, 0] < 51.7 and 2.5 < em2040.position[2, 1] < 3.5  # Belgian coast
    assert em2040.meta["datagram_counts"]["P"] == 8 and em2040.meta["datagram_counts"]["A"] == 8


@needs_data
def test_all_attitude_sensor_choice_agrees_with_sonar_heading(em2040):
    sensor = np.rad2deg(em2040.meta["sensor_heading_rad"])
    sonar = np.rad2deg(em2040.attitude[:, 2])
    known = np.isfinite(sensor)
    assert known.sum() >= 3
    np.testing.assert_allclose(sensor[known], sonar[known], atol=0.1)
    assert np.isnan(em2040.attitude[~known, :2]).all()  # no attitude datagram near the first pings


@needs_data
def test_all_refuses_truncated_corrupt_and_foreign(tmp_path):
    src = _fetch("belgica_em2040_all")
    half = _half_copy(src, tmp_path / "half.all")
    with pytest.raises(ValueError, match="truncated at byte") as err:
        readers.read_kongsberg_all(half)
    assert str(half) in str(err.value)
    with pytest.raises(ValueError, match="not a Kongsberg .all file"):
        readers.read_kongsberg_all(_fetch("r2sonic_xtf"))
    corrupt = tmp_path / "corrupt.all"
    shutil.copy(src, corrupt)
    with open(corrupt, "r+b") as f:
        f.seek(11_000)  # inside the first XYZ88 datagram's beams
        byte = f.read(1)
        f.seek(11_000)
        f.write(bytes([byte[0] ^ 0xFF]))
    with pytest.raises(ValueError, match="checksum mismatch"):
        readers.read_kongsberg_all(corrupt)
