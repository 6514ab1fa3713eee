"""A per-cell depth uncertainty a planner can trust: features of what the map knows, calibrated.

The terrain map's own standard deviation (the Kalman fusion's, :mod:`studyutils.nav.elevation`)
is not calibrated: fused with the diffusion spread it is overconfident, fused with one common
variance under-confident at 1 std (``fig09_layer_errors``). This module turns what the map
knows about each cell into a predictive standard deviation and checks it against the true
seabed on cells it was not fitted on (docs/navigation.md, "Calibrated uncertainty").

**What a cell knows** (:func:`cell_data`): the map's fused variance, how many points fell in it
and how far their depths spread, the mean diffusion spread of those points, how many of the
sonar's own returns fell in it and how far it lies from the nearest cell that holds one, and
the map's slope and flatness there.

**Predictive std, four ways** (each fitted on one region's cells, :func:`fit`):

* ``common``: one std for every cell, the RMS depth error of the fitting cells;
* ``map``: the map's own std, as it is (nothing fitted);
* ``model``: a variance model, log sigma^2 = b0 + b . phi(cell) over the standardised features,
  fitted by the Gaussian likelihood (convex in b; L-BFGS);
* ``conformal``: split conformal intervals on the model's std: the fitting cells' scores
  |error| / sigma_model give the half-widths q_k sigma_model at each level of
  :data:`LEVELS` (1 and 2 std of a Gaussian: 68.27 % and 95.45 %), distribution-free, exact on
  exchangeable cells. Its "std" at level k is q_k / k times the model's.

**Scores** (:func:`evaluate`): coverage at 1 and 2 std, the reliability diagram, the mean width
of the 2-std interval, and two proper scores of the Gaussian predictive distribution N(depth,
sigma^2), the mean negative log-likelihood and the CRPS (closed form; for ``conformal`` the
Gaussian of its 2-std width).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.optimize import minimize
from scipy.spatial import cKDTree
from scipy.special import erf
from scipy.stats import norm

from studyutils.nav.ptm import PTMConfig, build_map
from studyutils.study.geometry import to_world

METHODS = ("common", "map", "model", "conformal")
LEVELS = (1.0, 2.0)
"""The multiples of the std whose coverage the study reports (Gaussian: 68.27 % and 95.45 %)."""
KS = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0)
"""The multiples of the std of the reliability diagram."""
FEATURES = ("log_map_var", "log_hits", "log_hit_spread", "log_point_var", "log_returns", "log_return_distance",
            "slope", "flatness")
"""The cell features of the variance model, in its coefficient order."""
SPREAD_FLOOR_M = 0.01
"""Added to a cell's depth spread (std of its points' depths, m) before the log: one point has none."""


def expected_coverage(k) -> np.ndarray:
    """P(|Z| <= k) for a standard normal Z."""
    return erf(np.asarray(k, dtype=np.float64) / np.sqrt(2.0))


@dataclass
class CellData:
    """The cells of one map with a true depth: ``error`` (C,) map depth minus true depth (m),
    ``map_std`` (C,) the map's std (m), ``features`` (C, len(FEATURES)), ``cells`` (C, 2) their
    (i, j) indices in the map, ``shape`` the map's."""

    error: np.ndarray
    map_std: np.ndarray
    features: np.ndarray
    cells: np.ndarray
    shape: tuple

    def __post_init__(self):
        n = len(self.error)
        if n == 0:
            raise ValueError("no cell holds a valid depth and a true depth: nothing to calibrate")
        if self.map_std.shape != (n,) or self.features.shape != (n, len(FEATURES)) or self.cells.shape != (n, 2):
            raise ValueError("error, map_std, features and cells must describe the same cells")
        if not (np.isfinite(self.error).all() and np.isfinite(self.features).all()
                and np.isfinite(self.map_std).all() and (self.map_std > 0).all()):
            raise ValueError("cell data must be finite, with a positive map std")

    def where(self, keep: np.ndarray) -> CellData:
        """The cells where ``keep`` (C,) holds."""
        return CellData(self.error[keep], self.map_std[keep], self.features[keep], self.cells[keep], self.shape)

    def mask(self) -> np.ndarray:
        """(nx, ny) bool: the map cells these data hold."""
        out = np.zeros(self.shape, bool)
        out[self.cells[:, 0], self.cells[:, 1]] = True
        return out


def _cell_index(world: np.ndarray, config: PTMConfig) -> np.ndarray:
    """Flat index of each world point's cell, -1 outside the tile."""
    n, res = config.n_cells, config.resolution_m
    i = np.floor((world[:, 0] - config.x0_m) / res).astype(np.int64)
    j = np.floor((world[:, 1] - config.y0_m) / res).astype(np.int64)
    inside = (i >= 0) & (i < n) & (j >= 0) & (j < n)
    return np.where(inside, i * n + j, -1)


def cell_data(frames_points, poses, variances, raw_points, config: PTMConfig, truth_depth: np.ndarray) -> CellData:
    """Build the map of ``frames_points`` (sensor frames, each point with its variance in
    ``variances``, m^2) and describe each of its cells with a true depth (``truth_depth``, the
    tile's (n, n) true depth at the cell centres).

    ``raw_points``: the sonar's own returns of the same frames (sensor frames), for the return
    count and the distance to the nearest return.
    """
    if not (len(frames_points) == len(poses) == len(variances) == len(raw_points)) or len(frames_points) == 0:
        raise ValueError("need one pose, one variance array and one raw frame per mapped frame (and at least one)")
    tmap = build_map(frames_points, poses, config, variances=list(variances))
    lay = tmap.layers()
    n = config.n_cells
    if truth_depth.shape != (n, n):
        raise ValueError(f"truth_depth must be ({n}, {n}), got {truth_depth.shape}")
    world = np.concatenate([to_world(p, T) for p, T in zip(frames_points, poses)])
    pvar = np.concatenate([np.asarray(v, np.float64).ravel() for v in variances])
    idx = _cell_index(world, config)
    ok = idx >= 0
    idx, z, pvar = idx[ok], world[ok, 2], pvar[ok]
    hits = np.bincount(idx, minlength=n * n).astype(np.float64)
    s1 = np.bincount(idx, weights=z, minlength=n * n)
    s2 = np.bincount(idx, weights=z * z, minlength=n * n)
    sv = np.bincount(idx, weights=pvar, minlength=n * n)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / hits
        spread = np.sqrt(np.maximum(s2 / hits - mean ** 2, 0.0))
        point_var = sv / hits
    raw = np.concatenate([to_world(np.asarray(p, np.float64), T) for p, T in zip(raw_points, poses)])
    ridx = _cell_index(raw, config)
    returns = np.bincount(ridx[ridx >= 0], minlength=n * n).astype(np.float64)
    distance = distance_transform_edt(returns.reshape(n, n) == 0) * config.resolution_m
    use = lay["valid"] & np.isfinite(truth_depth) & np.isfinite(lay["variance"]) & (lay["variance"] > 0)
    use &= (hits.reshape(n, n) > 0)
    if not use.any():
        raise ValueError("no cell holds a valid depth and a true depth: nothing to calibrate")
    ii, jj = np.nonzero(use)
    flat = ii * n + jj
    slope, flatness = lay["slope"][use], lay["flatness"][use]
    slope = np.where(np.isfinite(slope), slope, np.nanmedian(slope) if np.isfinite(slope).any() else 0.0)
    flatness = np.where(np.isfinite(flatness), flatness, np.nanmedian(flatness) if np.isfinite(flatness).any() else 0.0)
    feats = np.column_stack([np.log(lay["variance"][use]), np.log1p(hits[flat]), np.log(spread[flat] + SPREAD_FLOOR_M),
                             np.log(point_var[flat]), np.log1p(returns[flat]), np.log1p(distance[use]), slope, flatness])
    return CellData(error=lay["depth"][use] - truth_depth[use], map_std=np.sqrt(lay["variance"][use]), features=feats,
                    cells=np.column_stack([ii, jj]), shape=(n, n))


@dataclass
class Calibration:
    """A fitted predictive std: ``method`` (one of :data:`METHODS`), and what it fitted: the
    common std, the variance model's feature centre, scale and coefficients, the conformal
    quantiles per level."""

    method: str
    common_std: float = float("nan")
    centre: np.ndarray | None = None
    scale: np.ndarray | None = None
    coef: np.ndarray | None = None
    quantiles: dict = field(default_factory=dict)
    fitted_cells: int = 0

    def _model_std(self, data: CellData) -> np.ndarray:
        return np.exp(0.5 * log_variance(data.features, self.centre, self.scale, self.coef))

    def half_width(self, data: CellData, k: float) -> np.ndarray:
        """The half-width of the interval at ``k`` std (Gaussian coverage ``expected_coverage(k)``)."""
        if self.method == "conformal":
            if k not in self.quantiles:
                raise ValueError(f"conformal intervals exist at the fitted levels {sorted(self.quantiles)}, not {k}")
            return self.quantiles[k] * self._model_std(data)
        return k * self.std(data)

    def std(self, data: CellData) -> np.ndarray:
        """Each cell's predictive std (m); for ``conformal`` the Gaussian of its 2-std interval."""
        if self.method == "common":
            return np.full(len(data.error), self.common_std)
        if self.method == "map":
            return data.map_std.copy()
        if self.method == "model":
            return self._model_std(data)
        return self.half_width(data, 2.0) / 2.0

    def describe(self) -> dict:
        out = {"method": self.method, "fitted_cells": self.fitted_cells}
        if self.method == "common":
            out["common_std_m"] = self.common_std
        if self.coef is not None:
            out["coefficients"] = dict(zip(("intercept",) + FEATURES, map(float, self.coef)))
        if self.quantiles:
            out["quantiles"] = {f"{k:g}": float(q) for k, q in self.quantiles.items()}
        return out


def fit_log_variance(features: np.ndarray, error: np.ndarray, ridge: float = 1e-3):
    """(centre, scale, coef) of the variance model log sigma^2 = coef[0] + coef[1:] . (f - centre) / scale,
    fitted to ``error`` (N,) by the mean Gaussian negative log-likelihood (convex in coef; L-BFGS)
    with a small ridge on the slopes."""
    features, error = np.asarray(features, np.float64), np.asarray(error, np.float64)
    if features.ndim != 2 or len(features) != len(error) or len(error) < features.shape[1] + 2:
        raise ValueError("need (N, F) features and (N,) errors with N > F + 1")
    if not (np.isfinite(features).all() and np.isfinite(error).all()):
        raise ValueError("features and errors must be finite")
    centre = features.mean(axis=0)
    scale = features.std(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    phi = np.column_stack([np.ones(len(error)), (features - centre) / scale])
    e2 = error ** 2

    def nll(b):  # mean Gaussian NLL in the log variance eta = phi b (up to a constant), convex
        eta = phi @ b
        r = e2 * np.exp(-eta)
        return 0.5 * np.mean(eta + r) + 0.5 * ridge * b[1:] @ b[1:], phi.T @ (0.5 * (1.0 - r)) / len(e2) + ridge * np.r_[0.0, b[1:]]

    b0 = np.zeros(phi.shape[1])
    b0[0] = np.log(np.mean(e2) + 1e-12)
    res = minimize(nll, b0, jac=True, method="L-BFGS-B")
    if not np.isfinite(res.x).all():
        raise ValueError("the variance model did not converge")
    return centre, scale, res.x


def log_variance(features: np.ndarray, centre, scale, coef) -> np.ndarray:
    """The fitted model's log sigma^2 at ``features`` (N, F)."""
    return coef[0] + ((np.asarray(features, np.float64) - centre) / scale) @ coef[1:]


def _fit_model(data: CellData) -> Calibration:
    centre, scale, coef = fit_log_variance(data.features, data.error)
    return Calibration("model", centre=centre, scale=scale, coef=coef, fitted_cells=len(data.error))


def fit(method: str, data: CellData) -> Calibration:
    """Fit ``method``'s predictive std on ``data`` (see the module doc)."""
    if method not in METHODS:
        raise ValueError(f"unknown calibration {method!r}; choose one of {', '.join(METHODS)}")
    if method == "common":
        return Calibration("common", common_std=float(np.sqrt(np.mean(data.error ** 2))), fitted_cells=len(data.error))
    if method == "map":
        return Calibration("map")
    model = _fit_model(data)
    if method == "model":
        return model
    scores = np.abs(data.error) / model._model_std(data)
    n = len(scores)
    quantiles = {}
    for k in LEVELS:  # the finite-sample conformal quantile: the ceil((n + 1) a)-th smallest score
        rank = min(n, int(np.ceil((n + 1) * float(expected_coverage(k)))))
        quantiles[k] = float(np.sort(scores)[rank - 1])
    return Calibration("conformal", centre=model.centre, scale=model.scale, coef=model.coef, quantiles=quantiles,
                       fitted_cells=n)


def gaussian_crps(error: np.ndarray, std: np.ndarray) -> np.ndarray:
    """CRPS of N(0, std^2) at ``error`` (closed form, Gneiting and Raftery 2007), m."""
    z = error / std
    return std * (z * (2 * norm.cdf(z) - 1) + 2 * norm.pdf(z) - 1 / np.sqrt(np.pi))


def evaluate(cal: Calibration, data: CellData) -> dict:
    """Coverage at :data:`LEVELS`, the reliability diagram over :data:`KS` (not for
    ``conformal``, which has intervals at its levels only), the mean 2-std interval width, and
    the mean NLL and CRPS of the Gaussian predictive distribution."""
    std = cal.std(data)
    err = np.abs(data.error)
    out = {"cells": int(len(err)), "std_median_m": float(np.median(std))}
    for k in LEVELS:
        out[f"within_{k:g}sigma"] = float(np.mean(err <= cal.half_width(data, k)))
        out[f"expected_{k:g}sigma"] = float(expected_coverage(k))
    out["width_2sigma_mean_m"] = float(np.mean(2 * cal.half_width(data, 2.0)))
    if cal.method != "conformal":
        out["ks"] = list(KS)
        out["observed"] = [float(np.mean(err <= k * std)) for k in KS]
        out["expected"] = expected_coverage(KS).tolist()
    out["nll"] = float(np.mean(0.5 * np.log(2 * np.pi * std ** 2) + 0.5 * (data.error / std) ** 2))
    out["crps_m"] = float(np.mean(gaussian_crps(data.error, std)))
    return out


def width_at_coverage(cal: Calibration, data: CellData, coverage: float) -> float:
    """The mean full width of ``cal``'s intervals scaled by one factor so that they cover
    ``coverage`` of ``data``'s cells: interval widths compared at equal coverage."""
    if not 0 < coverage < 1:
        raise ValueError(f"coverage must be in (0, 1), got {coverage}")
    std = cal.std(data)
    factor = float(np.quantile(np.abs(data.error) / std, coverage))
    return float(np.mean(2 * factor * std))


# ------------------------------------------------------------------ fusion with calibrated point variances
POINT_FEATURES = ("log_spread_var", "log_return_distance", "log_range")
"""The per-point features of the point variance model: the point's diffusion spread (m^2), its
horizontal distance to the nearest sonar return of its frame (m) and its depth below the sensor."""


def point_features(frames_points, poses, spread_variances, raw_points) -> list[np.ndarray]:
    """Per frame an (N_i, len(POINT_FEATURES)) array of each reconstructed point's features."""
    out = []
    for pts, pose, var, raw in zip(frames_points, poses, spread_variances, raw_points):
        w, r = to_world(np.asarray(pts, np.float64), pose), to_world(np.asarray(raw, np.float64), pose)
        dist = cKDTree(r[:, :2]).query(w[:, :2])[0]
        depth_below = np.maximum(w[:, 2] - pose[2, 3], 1e-3)
        out.append(np.column_stack([np.log(np.asarray(var, np.float64) + 1e-8), np.log1p(dist), np.log(depth_below)]))
    return out


@dataclass
class PointVariance:
    """A fitted per-point variance model (:func:`fit_point_variance`): ``variance(features)`` in m^2."""

    centre: np.ndarray
    scale: np.ndarray
    coef: np.ndarray
    fitted_points: int

    def variance(self, features: np.ndarray) -> np.ndarray:
        return np.exp(log_variance(features, self.centre, self.scale, self.coef))

    def describe(self) -> dict:
        return {"fitted_points": self.fitted_points,
                "coefficients": dict(zip(("intercept",) + POINT_FEATURES, map(float, self.coef)))}


def fit_point_variance(frames_points, poses, features, true_depth_at, max_points: int = 200_000,
                       seed: int = 0) -> PointVariance:
    """Fit log sigma^2 of a reconstructed point's depth error (its world depth minus the true
    seabed's at its position, ``true_depth_at(x, y)``) on ``features`` (:func:`point_features`),
    over at most ``max_points`` points drawn at random."""
    world = np.concatenate([to_world(np.asarray(p, np.float64), T) for p, T in zip(frames_points, poses)])
    feats = np.concatenate(features)
    if len(feats) != len(world):
        raise ValueError("one feature row per point")
    keep = np.random.default_rng(seed).permutation(len(world))[:max_points]
    world, feats = world[keep], feats[keep]
    err = world[:, 2] - np.asarray(true_depth_at(world[:, 0], world[:, 1]), np.float64)
    ok = np.isfinite(err)
    centre, scale, coef = fit_log_variance(feats[ok], err[ok])
    return PointVariance(centre, scale, coef, int(ok.sum()))


def fusion_errors(frames_points, poses, variance_sets: dict, config: PTMConfig, truth: dict,
                  relief_quantile: float = 0.9, cells: np.ndarray | None = None) -> dict:
    """The map of the same points fused with each variance set of ``variance_sets`` (name -> per
    frame (N_i,) m^2), its depth error against ``truth`` (the true map's layers) on the cells
    every map and the truth hold (and ``cells``, if given): all of them, and the relief (the cells
    whose true slope is in the top ``1 - relief_quantile``)."""
    maps = {name: build_map(frames_points, poses, config, variances=list(v)).layers() for name, v in variance_sets.items()}
    common = np.isfinite(truth["depth"]) & np.isfinite(truth["slope"])
    for lay in maps.values():
        common &= lay["valid"]
    if cells is not None:
        common &= cells
    if not common.any():
        raise ValueError("the maps share no cell with the truth")
    relief = common & (truth["slope"] >= np.quantile(truth["slope"][common], relief_quantile))
    out = {"cells": int(common.sum()), "relief_cells": int(relief.sum()),
           "relief_slope_min_deg": float(np.degrees(truth["slope"][relief].min()))}
    for name, lay in maps.items():
        err = np.abs(lay["depth"] - truth["depth"])
        out[name] = {"mean_abs_m": float(err[common].mean()), "relief_mean_abs_m": float(err[relief].mean()),
                     "p95_abs_m": float(np.percentile(err[common], 95))}
    return out
