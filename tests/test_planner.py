"""Tests of studyutils.nav.planner: MPPI on the torpedo AUV with terrain-layer costs (Sec. VI).

Behavioural, seeded tests in the style of pytorch_mppi's: same seed gives the same control, the
cost falls as the optimisation iterates, bounds hold, the closed loop clears a ridge that a
constant-depth line would hit; plus a cross-check of the MPPI core against ``pytorch_mppi`` on a
double integrator and analytic checks of the cost terms.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.signal import savgol_filter

from studyutils.nav.planner import (ClosedLoopResult, CostWeights, MPPI, MPPIConfig, TerrainCost,
                                    run_closed_loop)
from studyutils.sim.terrain import Surface


# ---------------------------------------------------------------------------- test terrain maps
def _surface(fn, x_range=(-20.0, 160.0), y_range=(-60.0, 60.0), res=1.0) -> Surface:
    return Surface.sample(fn, x_range, y_range, res)


class GridMap:
    """The terrain-map protocol on a Surface: bilinear depth, slope from the grid gradient,
    constant flatness and variance; valid inside the grid (and where ``valid_fn`` says so);
    with ``nan_invalid`` the layers are NaN where invalid."""

    def __init__(self, surface: Surface, flatness=0.1, variance=0.01, valid_fn=None,
                 nan_invalid=False):
        self.s, self.valid_fn, self.nan_invalid = surface, valid_fn, nan_invalid
        gx, gy = np.gradient(surface.depth, surface.resolution_m)
        self.layers = {"depth": surface.depth, "slope": np.arctan(np.hypot(gx, gy)),
                       "flatness": np.full_like(surface.depth, flatness),
                       "variance": np.full_like(surface.depth, variance)}
        self.n_calls = 0

    def lookup(self, x, y):
        self.n_calls += 1
        s = self.s
        u = (np.asarray(x, dtype=float) - s.x0) / s.resolution_m
        v = (np.asarray(y, dtype=float) - s.y0) / s.resolution_m
        nx, ny = s.depth.shape
        valid = (u >= 0) & (u <= nx - 1) & (v >= 0) & (v <= ny - 1)
        if self.valid_fn is not None:
            valid &= self.valid_fn(np.asarray(x), np.asarray(y))
        i = np.clip(np.floor(u).astype(int), 0, nx - 2)
        j = np.clip(np.floor(v).astype(int), 0, ny - 2)
        fu, fv = np.clip(u - i, 0, 1), np.clip(v - j, 0, 1)
        out = {k: (a[i, j] * (1 - fu) * (1 - fv) + a[i + 1, j] * fu * (1 - fv)
                   + a[i, j + 1] * (1 - fu) * fv + a[i + 1, j + 1] * fu * fv)
               for k, a in self.layers.items()}
        if self.nan_invalid:                                        # as the real map does
            out = {k: np.where(valid, a, np.nan) for k, a in out.items()}
        out["valid"] = valid
        return out


def _flat(depth=40.0) -> Surface:
    return _surface(lambda gx, gy: np.full_like(gx, depth))


def _ridge(gx, gy):
    """30 m seabed, a 12 m ridge across the path: crest at x = 70 m, 18 m deep, slopes to 31 deg."""
    return 30.0 - 12.0 * np.exp(-0.5 * ((gx - 70.0) / 10.0) ** 2)


def _cruise(x=0.0, z=24.0, psi=0.0, u=1.67) -> np.ndarray:
    s = np.zeros(12)
    s[[0, 2, 5, 6]] = x, z, psi, u
    return s


# ---------------------------------------------------------------------------- configuration
def test_defaults_follow_the_paper_and_design():
    c = MPPIConfig()
    assert c.horizon_s == 10.0 and c.dt_s == 0.5 and c.horizon_steps == 20 and c.substeps == 5
    assert c.num_samples >= 512 and c.gamma == 0.0
    pl = MPPI(c)
    np.testing.assert_allclose(pl.u_max, [math.radians(15), math.radians(15), 1525.0])
    np.testing.assert_allclose(pl.U, np.tile([0.0, 0.0, 1000.0], (20, 1)))   # starts at trim


@pytest.mark.parametrize("kw", [dict(num_samples=0), dict(lambda_=0.0), dict(sg_window=6),
                                dict(sg_window=25), dict(noise_std=(0.1, 0.1)),
                                dict(u_trim=(0.0, 0.0, 2000.0))])
def test_bad_config_raises(kw):
    with pytest.raises(ValueError):
        MPPI(MPPIConfig(**kw))


def test_savgol_matrix_equals_scipy_filter():
    pl = MPPI(MPPIConfig(num_samples=8))
    dU = np.random.default_rng(0).standard_normal((20, 3))
    np.testing.assert_allclose(pl._sg @ dU, savgol_filter(dU, 7, 2, axis=0, mode="nearest"),
                               atol=1e-12)


# ---------------------------------------------------------------------------- cost terms
def test_cost_terms_on_handmade_rollouts():
    w = CostWeights()
    m = GridMap(_flat(30.0), flatness=0.0)
    goal = np.array([100.0, 0.0, 24.0])
    X = np.zeros((3, 4, 12))                                        # K = 3, T = 3
    X[:, :, 0] = [0.0, 1.0, 2.0, 3.0]
    X[:, :, 6] = 1.5
    X[0, :, 2] = 24.0                                               # at the target altitude
    X[1, :, 2] = [24.0, 27.5, 29.5, 27.5]                           # dips to 0.5 m once
    X[2, :, 2] = 24.0
    X[2, :, 4] = math.radians(35.0)                                 # 10 deg past the pitch limit
    terms = TerrainCost(w).terms(X, np.zeros((3, 3, 3)), m, goal)
    assert terms["collision"].tolist() == [0.0, w.collision, 0.0]   # once, not per step
    assert terms["clearance"][0] == 0.0
    assert terms["clearance"][1] == pytest.approx(w.clearance * (0.5**2 + 2.5**2 + 0.5**2))
    assert terms["altitude"][0] == pytest.approx(0.0, abs=1e-20)
    assert terms["pitch_limit"][2] == pytest.approx(3 * w.pitch_limit * math.radians(10.0) ** 2)
    assert terms["slope_pitch"][2] == pytest.approx(0.0, abs=1e-12)    # flat: slope 0
    assert terms["flatness"][0] == pytest.approx(3 * w.flatness)       # exp(0) on a flat seabed
    assert terms["speed"][0] == 0.0
    np.testing.assert_allclose(terms["progress"][0], w.progress * (99 + 98 + 97))
    assert terms["terminal"][0] == pytest.approx(w.terminal * 97.0)


def test_unknown_cells_are_penalised_and_assumed_shallow():
    # known seabed slopes up to the north (depth 40 - 0.1 x); x > 50 is unknown
    surf = _surface(lambda gx, gy: 40.0 - 0.1 * gx)
    m = GridMap(surf, valid_fn=lambda x, y: x <= 50.0, nan_invalid=True)
    X = np.zeros((2, 3, 12))
    X[:, :, 6] = 1.5
    X[0, :, 0] = [0.0, 10.0, 20.0]                                  # known: depth 39, 38
    X[1, :, 0] = [60.0, 70.0, 80.0]                                 # unknown
    X[:, :, 2] = 30.0
    w = dataclasses.replace(CostWeights(), target_altitude_m=0.0)  # altitude term = alt^2
    terms = TerrainCost(w).terms(X, np.zeros((2, 2, 3)), m, np.array([100.0, 0.0, 30.0]))
    assert terms["unknown"].tolist() == [0.0, 2 * w.unknown]
    # the unknown seabed is taken as the shallowest valid depth in view (38 m): alt = 8 m
    assert terms["altitude"][0] == pytest.approx(w.altitude * (9.0**2 + 8.0**2))
    assert terms["altitude"][1] == pytest.approx(w.altitude * 2 * 8.0**2)
    w2 = dataclasses.replace(w, unknown_depth_m=32.0)
    t2 = TerrainCost(w2).terms(X, np.zeros((2, 2, 3)), m, np.array([100.0, 0.0, 30.0]))
    assert t2["altitude"][1] == pytest.approx(w.altitude * 2 * 2.0**2)
    assert t2["clearance"][1] == pytest.approx(w.clearance * 2 * 1.0**2)
    assert all(np.isfinite(v).all() for v in t2.values())


def test_depth_lower_confidence_bound():
    m = GridMap(_flat(30.0), variance=0.25)                         # sigma 0.5 m
    X = np.zeros((1, 3, 12))
    X[..., 2], X[..., 6] = 24.0, 1.5
    goal = np.array([100.0, 0.0, 24.0])
    for k, alt in ((0.0, 6.0), (2.0, 5.0)):
        w = dataclasses.replace(CostWeights(), depth_sigma_k=k, target_altitude_m=0.0)
        terms = TerrainCost(w).terms(X, np.zeros((1, 2, 3)), m, goal)
        assert terms["altitude"][0] == pytest.approx(w.altitude * 2 * alt**2)


def test_depth_sigma_k_zero_ignores_the_variance_and_k_prices_it():
    # 30 m flat seabed; variance 1e-4 m^2 for y < 0 and 4 m^2 (std 2 m) for y >= 0
    surf = _flat(30.0)
    lo, hi = GridMap(surf, variance=1e-4), GridMap(surf, variance=1e-4)
    hi.layers["variance"] = np.where(surf.y[None, :] >= 0.0, 4.0, 1e-4) + 0 * surf.depth
    X = np.zeros((2, 4, 12))
    X[..., 0] = np.array([0.0, 5.0, 10.0, 15.0])
    X[0, :, 1], X[1, :, 1] = -20.0, 20.0                            # low- and high-variance lane
    X[..., 2], X[..., 6] = 27.0, 1.5                                # 3 m above the mean seabed
    goal, V = np.array([100.0, 0.0, 27.0]), np.zeros((2, 3, 3))
    base = TerrainCost(CostWeights()).terms(X, V, lo, goal)
    w0 = dataclasses.replace(CostWeights(), depth_sigma_k=0.0)
    for m in (lo, hi):                                              # k = 0: the variance is unused
        t0 = TerrainCost(w0).terms(X, V, m, goal)
        assert all(np.array_equal(t0[n], base[n]) for n in base)
    assert base["altitude"][0] == base["altitude"][1] and not base["collision"].any()
    w2 = dataclasses.replace(CostWeights(), depth_sigma_k=2.0)
    t2 = TerrainCost(w2).terms(X, V, hi, goal)
    # low lane: bound 30 - 2 * 0.01 m, alt 2.98 m; high lane: bound 26 m, alt -1 m (a crash)
    assert t2["altitude"][0] == pytest.approx(w2.altitude * 3 * (2.98 - 6.0) ** 2)
    assert t2["altitude"][1] == pytest.approx(w2.altitude * 3 * (-1.0 - 6.0) ** 2)
    assert t2["clearance"][1] == pytest.approx(w2.clearance * 3 * 4.0**2)
    assert t2["collision"].tolist() == [0.0, w2.collision]
    S = TerrainCost(w2)(X, V, hi, goal)
    assert S[1] > S[0] + w2.collision                               # flying low costs more there
    assert TerrainCost(w2)(X, V, lo, goal)[1] == pytest.approx(S[0])   # same lane, low variance


# ---------------------------------------------------------------------------- MPPI behaviour
def test_same_seed_gives_same_control():
    m, goal = GridMap(_flat()), np.array([100.0, 0.0, 34.0])
    cfg = MPPIConfig(num_samples=128)
    a, b, c = MPPI(cfg, seed=7), MPPI(cfg, seed=7), MPPI(cfg, seed=8)
    x = _cruise(z=30.0, psi=0.3)
    for _ in range(3):
        ua, ub, uc = a.command(x, m, goal), b.command(x, m, goal), c.command(x, m, goal)
    np.testing.assert_array_equal(ua, ub)
    assert not np.allclose(ua, uc)                                  # the seed matters
    a.reset()
    np.testing.assert_array_equal(a.command(x, m, goal), MPPI(cfg, seed=7).command(x, m, goal))


def test_cost_falls_over_repeated_commands():
    # flat seabed 40 m, vehicle 20 m up (target 6 m) and 40 deg off the bearing to the goal
    m, goal = GridMap(_flat(40.0)), np.array([100.0, 0.0, 34.0])
    pl = MPPI(MPPIConfig(num_samples=256), seed=0)
    x = _cruise(z=20.0, psi=math.radians(40.0))
    costs = []
    for _ in range(12):
        pl.command(x, m, goal, shift=False)                         # iterate at one state
        costs.append(pl.nominal_cost)
    costs = np.array(costs)
    assert costs[-1] < 0.9 * costs[0]
    assert np.all(np.diff(costs) < 0.01 * costs[0])                 # (almost) monotone
    assert m.n_calls == 12                                          # one lookup per command
    assert 1.0 < pl.ess <= 256
    # the plan dives toward the target altitude and turns toward the goal
    nom = pl.nominal_rollout
    assert nom.shape == (21, 12) and nom[-1, 2] > x[2] + 3.0 and nom[-1, 5] < x[5]
    assert pl.sampled_rollouts.shape == (32, 21, 12) and pl.last_costs.shape == (256,)


def test_controls_stay_within_bounds():
    m, goal = GridMap(_flat()), np.array([100.0, 50.0, 34.0])
    cfg = MPPIConfig(num_samples=128, noise_std=(1.0, 1.0, 3000.0))    # noise far past bounds
    pl = MPPI(cfg, seed=3)
    x, us = _cruise(z=30.0, psi=1.0), []
    for _ in range(5):
        us.append(pl.command(x, m, goal))
        for U in (pl.planned_controls, pl.U):
            assert np.all(U >= pl.u_min) and np.all(U <= pl.u_max)
    us = np.array(us)
    assert np.all(us >= pl.u_min) and np.all(us <= pl.u_max)
    assert np.isclose(np.abs(pl.planned_controls[:, :2]), pl.u_max[0]).any()   # bounds active


# ---------------------------------------------------------------------------- closed loop
@pytest.fixture(scope="module")
def ridge_run():
    surf = _surface(_ridge)
    x0, goal = _cruise(x=10.0, z=24.0), np.array([125.0, 0.0, 24.0])
    res = run_closed_loop(MPPI(MPPIConfig(), seed=0), x0, GridMap(surf), goal, surf,
                          duration_s=120.0)
    return surf, x0, goal, res


def test_closed_loop_clears_the_ridge(ridge_run):
    surf, x0, goal, res = ridge_run
    # a straight line at the start depth would hit the ridge (crest 18 m deep, line at 24 m)
    xs = np.linspace(x0[0], goal[0], 500)
    assert (surf.depth_at(xs, np.zeros_like(xs)) - x0[2]).min() < -5.0
    assert res.reached and not res.collided and res.stop_reason == "goal"
    assert res.min_clearance_m > 1.0                                # never inside the hard margin
    S = res.states
    alt = surf.depth_at(S[:, 0], S[:, 1]) - S[:, 2]
    assert S[:, 2].min() < 18.0 - 1.0                               # it climbed over the crest
    assert np.abs(alt[-20:] - 6.0).max() < 1.0                      # back at 6 m altitude after
    assert np.degrees(np.abs(S[:, 4]).max()) < 35.0


def test_closed_loop_result_layout(ridge_run):
    _, x0, _, res = ridge_run
    assert isinstance(res, ClosedLoopResult)
    n = len(res.t)
    assert res.states.shape == (n, 12) and res.actuators.shape == (n, 3)
    assert res.controls.shape == (n - 1, 3) and res.plan_ms.shape == (n - 1,)
    np.testing.assert_allclose(np.diff(res.t)[:-1], 0.5, atol=1e-9)    # replanning at 2 Hz
    np.testing.assert_array_equal(res.states[0], x0)
    assert np.all(res.plan_ms > 0)


def test_closed_loop_stops_at_collision():
    # a wall too steep to climb (14 m in 2 m) hit at full speed, with the planner blind to it
    surf = _surface(lambda gx, gy: np.where(gx > 30.0, 10.0, 30.0))
    blind = GridMap(_flat(30.0))
    res = run_closed_loop(MPPI(MPPIConfig(num_samples=64), seed=0), _cruise(z=24.0), blind,
                          np.array([120.0, 0.0, 24.0]), surf, duration_s=60.0)
    assert res.collided and not res.reached and res.stop_reason == "collision"
    assert 29.0 < res.states[-1, 0] < 32.0 and res.min_clearance_m < 0.0


# ---------------------------------------------------------------------------- cross-check
def test_core_matches_pytorch_mppi_on_double_integrator():
    torch = pytest.importorskip("torch")
    pytorch_mppi = pytest.importorskip("pytorch_mppi")
    dt, T, K, n_steps = 0.1, 20, 256, 60
    A = np.array([[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    B = np.array([[0.5 * dt**2, 0], [0, 0.5 * dt**2], [dt, 0], [0, dt]])

    def q(x):                                                       # the shared quadratic cost
        return (x[..., :2] ** 2).sum(-1) + 0.1 * (x[..., 2:] ** 2).sum(-1)

    def rollout(x0, V):                                             # adapter: (K, T + 1, 4)
        X = np.empty((V.shape[0], V.shape[1] + 1, 4))
        X[:, 0] = x0
        for t in range(V.shape[1]):
            X[:, t + 1] = X[:, t] @ A.T + V[:, t] @ B.T
        return X

    def closed_loop(command):
        x, qs = np.array([4.0, -3.0, 0.0, 0.0]), []
        for _ in range(n_steps + 1):
            qs.append(q(x))
            x = A @ x + B @ np.clip(np.asarray(command(x), dtype=float), -1.0, 1.0)
        return np.array(qs)

    cfg = MPPIConfig(horizon_steps=T, dt_s=dt, num_samples=K, lambda_=1.0, noise_std=(0.5, 0.5),
                     u_trim=(0.0, 0.0), u_min=(-1.0, -1.0), u_max=(1.0, 1.0),
                     null_fraction=0.0, sg_window=0)
    ours = MPPI(cfg, seed=0, dynamics=rollout, cost=lambda X, V, _m, _g: q(X[:, 1:]).sum(1))
    q_ours = closed_loop(ours.command)

    At, Bt = torch.tensor(A), torch.tensor(B)
    f64 = dict(dtype=torch.float64)
    with torch.random.fork_rng():
        torch.manual_seed(0)
        ref = pytorch_mppi.MPPI(
            lambda x, u: x.contiguous() @ At.T + u.contiguous() @ Bt.T,   # no stride-0 trap
            lambda x, u: q(x), 4, 0.25 * torch.eye(2, **f64), num_samples=K, horizon=T,
            lambda_=1.0, u_min=-torch.ones(2, **f64), u_max=torch.ones(2, **f64),
            u_init=torch.zeros(2, **f64), U_init=torch.zeros(T, 2, **f64))
        q_ref = closed_loop(lambda x: ref.command(torch.tensor(x)).numpy())

    for qs in (q_ours, q_ref):                                      # both converge ...
        assert qs[40] < 0.05 * qs[0] and qs[40:].max() < 0.05 * qs[0]
    assert 0.8 < q_ours.sum() / q_ref.sum() < 1.25                  # ... about equally fast


# --------------------------------------------------------------------------------------- fast path
# MPPI's default rollout (planner.fast_rollout), TerrainCost's look-up (TerrainMap.lookup_layers)
# and command's sums are restated for speed; these tests hold them to the straightforward code:
# auv.rollout, TerrainMap.lookup and the cost terms as first written (_reference_terms below).
RTOL = 1e-9                                                         # the fast path's tolerance


def _reference_terms(w: CostWeights, states, terrain_map, goal) -> dict:
    """TerrainCost.terms as first written, the reference the fast path must equal (states
    (K, T + 1, 12), one lookup, sums over axis 1)."""
    relu = lambda a: np.maximum(a, 0.0)                             # noqa: E731
    X = states[:, 1:]
    K, T = X.shape[:2]
    x, y, z = X[..., 0], X[..., 1], X[..., 2]
    theta, u = X[..., 4], X[..., 6]
    L = terrain_map.lookup(x.ravel(), y.ravel())
    depth = np.asarray(L["depth"], dtype=np.float64).reshape(K, T)
    valid = np.asarray(L["valid"], dtype=bool).reshape(K, T) & np.isfinite(depth)
    if w.depth_sigma_k:
        var = np.asarray(L["variance"], dtype=np.float64).reshape(K, T)
        var = np.where(valid & np.isfinite(var), np.maximum(var, 0.0), 0.0)
        depth = depth - w.depth_sigma_k * np.sqrt(var)
    if not valid.all():
        d_unknown = w.unknown_depth_m
        if d_unknown is None and valid.any():
            d_unknown = depth[valid].min()
        elif d_unknown is None:
            d_unknown = states[0, 0, 2] + w.target_altitude_m
        depth = np.where(valid, depth, d_unknown)
    slope = np.asarray(L["slope"], dtype=np.float64).reshape(K, T)
    rms = np.asarray(L["flatness"], dtype=np.float64).reshape(K, T)
    slope = np.where(valid & np.isfinite(slope), slope, 0.0)
    rms = np.where(valid & np.isfinite(rms), rms, 0.0)
    alt = depth - z
    crashed = (alt < w.hard_clearance_m).any(axis=1)
    over_pitch = relu(np.abs(theta) - w.pitch_max_rad)
    off_speed = relu(u - w.speed_max_mps) + relu(w.speed_min_mps - u)
    d_xy = np.hypot(x - goal[0], y - goal[1])
    d_T = np.sqrt(d_xy[:, -1] ** 2 + (z[:, -1] - goal[2]) ** 2)
    return {
        "collision": w.collision * crashed,
        "clearance": w.clearance * (relu(w.min_clearance_m - alt) ** 2).sum(axis=1),
        "altitude": w.altitude * ((alt - w.target_altitude_m) ** 2).sum(axis=1),
        "slope_pitch": w.slope_pitch * (slope * theta**2).sum(axis=1),
        "pitch_limit": w.pitch_limit * (over_pitch**2).sum(axis=1),
        "flatness": w.flatness * np.exp(-rms / w.flatness_ref_m).sum(axis=1),
        "speed": w.speed * (off_speed**2).sum(axis=1),
        "surface": w.surface * (relu(w.surface_clearance_m - z) ** 2).sum(axis=1),
        "unknown": w.unknown * (~valid).sum(axis=1),
        "progress": w.progress * d_xy.sum(axis=1),
        "terminal": w.terminal * d_T,
    }


class _LookupOnly:
    """A map with ``lookup`` and nothing else: TerrainCost takes its general path."""

    def __init__(self, tmap):
        self.lookup = tmap.lookup


@pytest.fixture(scope="module")
def random_map():
    """A ptm.TerrainMap (1 m cells, 100 m tile) of a random bumpy seabed that covers x <= 60 m
    only: the cells beyond are unknown, as are some holes."""
    from studyutils.nav import ptm

    rng = np.random.default_rng(15)
    c, a, s = rng.uniform(0, 100, (12, 2)), rng.uniform(-4, 4, 12), rng.uniform(4, 15, 12)

    def fn(gx, gy):
        d = 40.0 + 0.05 * gx
        for (cx, cy), ai, si in zip(c, a, s):
            d = d + ai * np.exp(-0.5 * ((gx - cx) ** 2 + (gy - cy) ** 2) / si**2)
        return d

    surf = Surface.sample(fn, (0.0, 60.0), (0.0, 100.0), 0.5)
    tmap = ptm.TerrainMap.from_surface(surf, ptm.PTMConfig(size_m=100.0, resolution_m=1.0,
                                                           occupancy_backend="none"))
    holes = rng.integers(0, tmap.height.size, 40)
    tmap.height[holes] = np.nan                                     # unobserved cells
    tmap.var[holes] = np.nan
    tmap._dirty = [0, tmap.nx, 0, tmap.ny]                          # refit slope and flatness
    return tmap


def _random_states(rng, n):
    """n states over the random map: cruising, at rest, drifting sideways with r = 0, turning."""
    S = np.zeros((n, 12))
    S[:, 0], S[:, 1] = rng.uniform(30, 55, n), rng.uniform(20, 80, n)
    S[:, 2] = rng.uniform(28, 36, n)
    S[:, 3:6] = rng.normal(0, [0.05, 0.1, 3.0], (n, 3))             # psi far from 0 as well
    S[:, 6:] = rng.normal([1.6, 0, 0, 0, 0, 0], [0.3, 0.1, 0.05, 0.05, 0.05, 0.1], (n, 6))
    S[0, 3:] = 0.0                                                  # at rest: u = w = 0
    S[1, 11] = 0.0                                                  # sway, no yaw rate
    S[2, 7], S[2, 11] = -0.2, -0.0
    return S


@pytest.mark.parametrize("dt, substeps", [(0.5, 5), (0.3, 3), (0.1, 1)])
def test_fast_rollout_equals_auv_rollout(dt, substeps):
    from studyutils.nav.planner import fast_rollout
    from studyutils.sim import auv

    rng = np.random.default_rng(int(100 * dt) + substeps)
    K, T = 96, 20
    states = _random_states(rng, K)
    # controls past the saturation too (both clip them), reverse rpm included
    V = rng.normal([0.0, 0.0, 900.0], [0.3, 0.3, 900.0], (K, T, 3))
    V[:4] = [0.0, 0.0, 1000.0]                                      # trim: symmetric rollouts
    for x0 in (states, states[0], states[5]):                       # (K, 12) and (12,) starts
        ref = auv.rollout(x0, V, dt, substeps)
        fast = fast_rollout(x0, V, dt, substeps)
        assert fast.shape == ref.shape == (K, T + 1, 12)
        scale = np.abs(ref).max(axis=(0, 1))                        # per state component
        np.testing.assert_allclose(fast, ref, rtol=RTOL, atol=1e-12 * scale.max())
        assert np.all(np.abs(fast - ref) <= RTOL * np.maximum(np.abs(ref), 1e-3 * scale))


def test_fast_rollout_checks_and_falls_back_like_auv_rollout():
    from studyutils.nav.planner import fast_rollout
    from studyutils.sim import auv

    x0, V = _cruise(), np.tile([0.05, -0.05, 1100.0], (3, 10, 1))
    for bad in (dict(controls_seq=V[0]), dict(controls_seq=np.where(V > 1000, np.nan, V)),
                dict(state=np.ones(11)), dict(state=np.ones((2, 12))), dict(dt=1.0),
                dict(substeps=0), dict(substeps=2.5)):
        kw = dict(state=x0, controls_seq=V, dt=0.5, substeps=5) | bad
        with pytest.raises(ValueError):
            fast_rollout(**kw)
    current = auv.AUVParams(current_ned_mps=(0.2, -0.1, 0.0))        # not restated: auv.rollout
    np.testing.assert_array_equal(fast_rollout(x0, V, 0.5, 5, current),
                                  auv.rollout(x0, V, 0.5, 5, current))


def test_lookup_layers_equals_lookup(random_map):
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-5, 105, (2, 300, 7))                        # outside the tile too
    x[0, :3], y[0, :3] = 100.0, 0.0                                 # the tile's edges
    x[1, 0] = np.nan
    ref = random_map.lookup(x, y)
    assert 0.2 < ref["valid"].mean() < 0.9
    for names in (("depth", "slope", "flatness", "variance"), ("flatness", "depth")):
        out = random_map.lookup_layers(x, y, names)
        assert set(out) == {"valid", *names}
        for k in out:                                               # the same numbers, bit for bit
            assert out[k].shape == x.shape
            np.testing.assert_array_equal(out[k], ref[k])
    with pytest.raises(ValueError):
        random_map.lookup_layers(x, y, ("height",))


@pytest.mark.parametrize("sigma_k", [0.0, 1.0])
def test_terrain_cost_fast_path_equals_the_reference_terms(random_map, sigma_k):
    from studyutils.nav.planner import fast_rollout

    rng = np.random.default_rng(2)
    w = dataclasses.replace(CostWeights(), depth_sigma_k=sigma_k)
    V = rng.normal([0.0, 0.0, 1000.0], [0.15, 0.15, 300.0], (200, 20, 3))
    x0 = _random_states(rng, 8)[5]
    x0[:6] = (50.0, 50.0, 30.0, 0.0, 0.0, 0.3)                      # north: some rollouts leave
    X = fast_rollout(x0, V)                                         # the known map (x > 60 m)
    goal = np.array([90.0, 60.0, 30.0])
    ref = _reference_terms(w, np.ascontiguousarray(X), random_map, goal)
    assert 0 < ref["unknown"].sum() < 0.9 * w.unknown * V.shape[0] * V.shape[1]   # known, unknown
    for states, tmap in ((X, random_map), (np.ascontiguousarray(X), _LookupOnly(random_map))):
        got = TerrainCost(w).terms(states, V, tmap, goal)
        assert list(got) == list(ref)
        for k in ref:
            np.testing.assert_allclose(got[k], ref[k], rtol=1e-12, atol=0, err_msg=k)


def test_optimised_mppi_equals_the_straightforward_one(random_map):
    """The default MPPI (fast rollout, lookup_layers, flat noise and sums) against auv.rollout with
    the reference terms on a map with lookup only: same samples, rollouts, costs and commands."""
    from studyutils.sim import auv

    cfg = MPPIConfig(num_samples=256)
    fast = MPPI(cfg, seed=11)
    w = cfg.weights
    slow = MPPI(cfg, seed=11,
                dynamics=lambda x0, V: auv.rollout(x0, V, cfg.dt_s, cfg.substeps),
                cost=lambda X, V, m, g: sum(_reference_terms(w, X, m, g).values()))
    x = _random_states(np.random.default_rng(3), 4)[3]
    x[:6] = (48.0, 40.0, 32.0, 0.0, 0.0, 0.4)
    goal = np.array([90.0, 70.0, 32.0])
    for _ in range(3):                                              # warm starts carry any error
        u_fast = fast.command(x, random_map, goal)
        u_slow = slow.command(x, _LookupOnly(random_map), goal)
        np.testing.assert_allclose(fast.sampled_rollouts, slow.sampled_rollouts, rtol=RTOL,
                                   atol=1e-12 * np.abs(slow.sampled_rollouts).max())
        np.testing.assert_allclose(fast.last_costs, slow.last_costs, rtol=RTOL)
        np.testing.assert_allclose(fast.last_weights, slow.last_weights, rtol=1e-7, atol=1e-15)
        np.testing.assert_allclose(u_fast, u_slow, rtol=RTOL, atol=1e-12)
        np.testing.assert_allclose(fast.planned_controls, slow.planned_controls, rtol=RTOL,
                                   atol=1e-12)
        np.testing.assert_allclose(fast.nominal_rollout, slow.nominal_rollout, rtol=RTOL,
                                   atol=1e-12 * np.abs(slow.nominal_rollout).max())
        assert fast.ess == pytest.approx(slow.ess, rel=1e-7)


def test_depth_margin_lowers_the_mapped_seabed_everywhere():
    # the calibrated common bound depth - k sigma: a constant margin, with or without a variance layer
    m = GridMap(_flat(30.0), variance=0.25)
    X = np.zeros((1, 3, 12))
    X[..., 2], X[..., 6] = 24.0, 1.5
    goal = np.array([100.0, 0.0, 24.0])
    for margin, alt in ((0.0, 6.0), (0.7, 5.3)):
        w = dataclasses.replace(CostWeights(), depth_margin_m=margin, target_altitude_m=0.0)
        terms = TerrainCost(w).terms(X, np.zeros((1, 2, 3)), m, goal)
        assert terms["altitude"][0] == pytest.approx(w.altitude * 2 * alt**2)
    with pytest.raises(ValueError, match="depth_margin_m"):
        CostWeights(depth_margin_m=-1.0)
