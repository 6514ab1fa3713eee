"""The per-cell uncertainty calibration (studyutils.nav.calibration)."""

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.stats import norm

from studyutils.nav import calibration as cal
from studyutils.nav.ptm import PTMConfig


def _synthetic(n: int, seed: int, shift: float = 0.0) -> cal.CellData:
    """Cells whose true error std grows with the distance to a return and the depth spread,
    while the map's std knows only half of it (overconfident where the data are thin)."""
    rng = np.random.default_rng(seed)
    feats = rng.normal(size=(n, len(cal.FEATURES)))
    feats[:, cal.FEATURES.index("log_return_distance")] += shift
    log_var = -4.0 + 0.8 * feats[:, cal.FEATURES.index("log_return_distance")] + 0.5 * feats[:, 2]
    std = np.exp(0.5 * log_var)
    error = rng.normal(size=n) * std
    map_std = np.exp(0.5 * (-4.5 + 0.4 * feats[:, cal.FEATURES.index("log_return_distance")]))
    cells = np.column_stack([np.arange(n) // 100, np.arange(n) % 100])
    return cal.CellData(error, map_std, feats, cells, (n // 100 + 1, 100))


def test_the_variance_model_is_calibrated_on_new_cells_and_beats_the_common_std():
    fit_data, test = _synthetic(20000, 0), _synthetic(20000, 1)
    fitted = {m: cal.fit(m, fit_data) for m in cal.METHODS}
    scores = {m: cal.evaluate(c, test) for m, c in fitted.items()}
    for m in ("model", "conformal"):
        assert abs(scores[m]["within_1sigma"] - 0.6827) < 0.015, (m, scores[m])
        assert abs(scores[m]["within_2sigma"] - 0.9545) < 0.01, (m, scores[m])
    assert scores["map"]["within_2sigma"] < 0.9  # the map's own std is overconfident here
    assert scores["model"]["nll"] < scores["common"]["nll"] and scores["model"]["crps_m"] < scores["common"]["crps_m"]
    cover = scores["model"]["within_2sigma"]
    assert scores["model"]["width_2sigma_mean_m"] < cal.width_at_coverage(fitted["common"], test, cover)
    coef = fitted["model"].describe()["coefficients"]
    assert coef["log_return_distance"] > 0.5 and abs(coef["slope"]) < 0.05


def test_a_shift_of_the_cells_shows_in_the_coverage():
    fitted = cal.fit("model", _synthetic(20000, 0))
    moved = cal.evaluate(fitted, _synthetic(20000, 2, shift=1.0))
    assert abs(moved["within_1sigma"] - 0.6827) < 0.015  # the model follows the feature it was fitted on
    common = cal.evaluate(cal.fit("common", _synthetic(20000, 0)), _synthetic(20000, 2, shift=1.0))
    assert common["within_2sigma"] < 0.9  # one std for all cells does not


def test_the_crps_is_the_integral_of_the_squared_cdf_difference():
    for e, s in ((0.3, 0.5), (-1.2, 0.2), (0.0, 2.0)):
        num = quad(lambda x: (norm.cdf(x, scale=s) - (x >= e)) ** 2, -20, 20, points=[e], limit=200)[0]
        assert cal.gaussian_crps(np.array([e]), np.array([s]))[0] == pytest.approx(num, rel=1e-6)


def test_conformal_intervals_exist_at_their_levels_only():
    c = cal.fit("conformal", _synthetic(2000, 0))
    assert set(c.quantiles) == set(cal.LEVELS)
    with pytest.raises(ValueError, match="fitted levels"):
        c.half_width(_synthetic(100, 1), 1.5)
    assert "observed" not in cal.evaluate(c, _synthetic(2000, 1))


def test_cell_data_counts_what_fell_in_each_cell():
    cfg = PTMConfig(x0_m=0, y0_m=0, size_m=10, resolution_m=1, occupancy_backend="none")
    rng = np.random.default_rng(0)
    pose = np.eye(4)
    pose[2, 3] = -20.0  # the sensor 20 m above z = 0
    xy = rng.uniform(0.2, 4.8, size=(400, 2))  # the west half only
    pts = np.column_stack([xy, 20.0 + 0.05 * rng.normal(size=400)])  # seabed at z = 0 in the world
    var = np.full(400, 0.01)
    truth = np.zeros((10, 10))
    data = cal.cell_data([pts], pose[None], [var], [pts[:50]], cfg, truth)
    assert data.features.shape == (len(data.error), len(cal.FEATURES)) and data.cells[:, 0].max() <= 4
    hits = np.expm1(data.features[:, cal.FEATURES.index("log_hits")])
    assert hits.sum() == pytest.approx(400)
    assert np.all(np.abs(data.error) < 0.5) and data.mask().sum() == len(data.error)
    dist = np.expm1(data.features[:, cal.FEATURES.index("log_return_distance")])
    ret = np.expm1(data.features[:, cal.FEATURES.index("log_returns")])
    assert np.all(dist[ret > 0] == 0) and np.all(dist[ret == 0] > 0)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="unknown calibration"):
        cal.fit("isotonic", _synthetic(200, 0))
    d = _synthetic(200, 0)
    with pytest.raises(ValueError, match="nothing to calibrate"):
        d.where(np.zeros(200, bool))
    with pytest.raises(ValueError, match="finite"):
        cal.CellData(d.error * np.nan, d.map_std, d.features, d.cells, d.shape)
    cfg = PTMConfig(x0_m=0, y0_m=0, size_m=10, resolution_m=1, occupancy_backend="none")
    with pytest.raises(ValueError, match="one pose"):
        cal.cell_data([], np.zeros((0, 4, 4)), [], [], cfg, np.zeros((10, 10)))


def test_point_variances_fitted_on_the_errors_lower_the_fused_depth_error():
    """Two frames cover the same cells with the same diffusion spread: one's points lie among its
    sonar returns (2 cm of noise), the other's far from any (30 cm). Fused with the fitted point
    variances the map is closer to the truth than with the spread alone."""
    cfg = PTMConfig(x0_m=0, y0_m=0, size_m=20, resolution_m=1, occupancy_backend="none",
                    mahalanobis_threshold=float("inf"))
    rng = np.random.default_rng(0)
    pose = np.eye(4)
    pose[2, 3] = -20.0
    raws = [np.column_stack([rng.uniform(0, 20, (2000, 2)), np.full(2000, 20.0)]),  # returns everywhere
            np.array([[40.0, 40.0, 20.0]])]                                      # one return, far away
    frames, spread = [], []
    for noise in (0.02, 0.3):
        xy = rng.uniform(0.1, 19.9, (6000, 2))
        frames.append(np.column_stack([xy, 20.0 + rng.normal(size=6000) * noise]))
        spread.append(np.full(6000, 0.01))
    poses = np.stack([pose, pose])
    feats = cal.point_features(frames, poses, spread, raws)
    model = cal.fit_point_variance(frames, poses, feats, lambda x, y: np.zeros_like(x))
    assert model.describe()["coefficients"]["log_return_distance"] > 0.5
    truth = {"depth": np.zeros((20, 20)), "slope": np.tile(np.linspace(0, 0.3, 20), (20, 1))}
    out = cal.fusion_errors(frames, poses, {"spread": spread, "fitted": [model.variance(f) for f in feats]}, cfg, truth)
    assert out["fitted"]["mean_abs_m"] < 0.5 * out["spread"]["mean_abs_m"]
    assert out["relief_cells"] < out["cells"] and out["relief_slope_min_deg"] > 10
