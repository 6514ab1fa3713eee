"""Tests of the probabilistic terrain map (studyutils.nav.ptm) against independent references:
the scalar per-point Kalman rule written out here, the closed-form precision sum, OctoMap's
log-odds formula, analytic planes and a bilinear function."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from studyutils.nav.ptm import (
    BlockOccupancy,
    NumpyOccupancy,
    OctoMapOccupancy,
    PTMConfig,
    TerrainMap,
    build_map,
    plane_fit,
    point_variance,
    scan_rays,
)
from studyutils.sim.sonar import SonarConfig, range_sigma
from studyutils.sim.terrain import Surface

SMALL = dict(x0_m=-2.0, y0_m=-1.0, size_m=4.0, resolution_m=0.5, occupancy_backend="none")


def logit(p):
    return math.log(p / (1 - p))


def rigid_pose(rng, t=(0.0, 0.0, 0.0)):
    """A random rigid 4 x 4 sensor-to-world pose."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = q, t
    return pose


def scalar_map(frames, cfg: PTMConfig):
    """Fankhauser's rule, one point at a time, in plain Python (NED: 'higher' = shallower).

    frames: list of (cells (M,) int, z (M,), var (M,)). Returns dicts cell -> h, cell -> s2
    and the count of points per branch."""
    h, v, n = {}, {}, dict(n_new=0, n_fused=0, n_ignored=0, n_replaced=0, n_inflated=0)
    for cells, zs, vs in frames:
        changed = set()
        for c, z, s in zip(cells.tolist(), zs.tolist(), vs.tolist()):
            if c not in h:
                h[c], v[c] = z, s
                changed.add(c)
                n["n_new"] += 1
                continue
            gv = v[c] + s if cfg.gate_variance == "innovation" else v[c]
            if abs(z - h[c]) / math.sqrt(gv) > cfg.mahalanobis_threshold:
                if c in changed and z > h[c]:
                    n["n_ignored"] += 1  # deeper point of the same scan loses
                elif c in changed:
                    a = cfg.replace_alpha
                    h[c], v[c] = a * h[c] + (1 - a) * z, a * v[c] + (1 - a) * s
                    n["n_replaced"] += 1
                else:
                    v[c] = v[c] + cfg.multi_height_noise_m2
                    n["n_inflated"] += 1
                continue
            h[c], v[c] = (v[c] * z + s * h[c]) / (v[c] + s), (s * v[c]) / (s + v[c])
            changed.add(c)
            n["n_fused"] += 1
        for c in changed | {c for c in v}:
            if v[c] < cfg.min_variance_m2:
                v[c] = cfg.min_variance_m2
            if v[c] > cfg.max_variance_m2:
                del h[c], v[c]
    return h, v, n


def random_frames(rng, cfg, n_frames=4, n_pts=300, outlier_frac=0.0):
    """Frames of world points on a few cells (many points per cell), identity-free poses."""
    frames, world = [], []
    for _ in range(n_frames):
        pose = rigid_pose(rng, t=rng.normal(size=3))
        xy = rng.uniform([cfg.x0_m - 0.5, cfg.y0_m - 0.5], [cfg.x0_m + cfg.size_m + 0.5, cfg.y0_m + cfg.size_m + 0.5],
                         (n_pts, 2))
        z = 30.0 + 0.3 * xy[:, 0] + rng.normal(0, 0.1, n_pts)
        jump = rng.random(n_pts) < outlier_frac
        z[jump] += rng.choice([-4.0, 4.0], jump.sum())
        pw = np.c_[xy, z]
        ps = (pw - pose[:3, 3]) @ pose[:3, :3]  # into the sensor frame
        var = rng.uniform(0.005, 0.05, n_pts)
        frames.append((ps, pose, var))
        world.append(ps @ pose[:3, :3].T + pose[:3, 3])
    return frames, world


def to_cells(pw, cfg):
    i = np.floor((pw[:, 0] - cfg.x0_m) / cfg.resolution_m)
    j = np.floor((pw[:, 1] - cfg.y0_m) / cfg.resolution_m)
    n = cfg.n_cells
    ok = (i >= 0) & (i < n) & (j >= 0) & (j < n)
    return (i * n + j)[ok].astype(int), ok


def run_both(cfg, frames, world):
    tmap = TerrainMap(cfg)
    ref_frames = []
    for (ps, pose, var), pw in zip(frames, world):
        tmap.update(ps, pose, var)
        cells, ok = to_cells(pw, cfg)
        ref_frames.append((cells, pw[ok, 2], var[ok]))
    return tmap, scalar_map(ref_frames, cfg)


def assert_equal_maps(tmap, ref):
    h_ref, v_ref, n_ref = ref
    assert {k: tmap.stats[k] for k in n_ref} == n_ref
    lay = tmap.layers()
    depth, var = lay["depth"].ravel(), lay["variance"].ravel()
    obs = np.flatnonzero(np.isfinite(depth))
    assert sorted(obs.tolist()) == sorted(h_ref)
    cells = np.array(sorted(h_ref))
    np.testing.assert_allclose(depth[cells], [h_ref[c] for c in cells], rtol=0, atol=1e-12)
    np.testing.assert_allclose(var[cells], [v_ref[c] for c in cells], rtol=1e-12, atol=0)


def test_batched_fusion_equals_scalar_and_closed_form_without_gating():
    rng = np.random.default_rng(0)
    cfg = PTMConfig(**SMALL, mahalanobis_threshold=math.inf, min_variance_m2=1e-12)
    frames, world = random_frames(rng, cfg)
    tmap, ref = run_both(cfg, frames, world)
    assert_equal_maps(tmap, ref)
    assert tmap.stats["n_fused"] > 3 * tmap.stats["n_new"] > 0  # several points per cell
    # the static-state Kalman filter in closed form: precisions add, means precision-weighted
    pw, var = np.concatenate(world), np.concatenate([f[2] for f in frames])
    cells, ok = to_cells(pw, cfg)
    prec = np.bincount(cells, 1 / var[ok], minlength=64)
    mean = np.bincount(cells, pw[ok, 2] / var[ok], minlength=64) / np.where(prec > 0, prec, 1)
    lay = tmap.layers()
    seen = prec > 0
    np.testing.assert_allclose(lay["depth"].ravel()[seen], mean[seen], rtol=1e-12)
    np.testing.assert_allclose(lay["variance"].ravel()[seen], 1 / prec[seen], rtol=1e-12)


@pytest.mark.parametrize("gate", ["innovation", "cell"])
def test_batched_fusion_equals_scalar_with_gating(gate):
    rng = np.random.default_rng(1)
    cfg = PTMConfig(**SMALL, gate_variance=gate, multi_height_noise_m2=0.05, replace_alpha=0.25)
    frames, world = random_frames(rng, cfg, n_frames=5, outlier_frac=0.15)
    tmap, ref = run_both(cfg, frames, world)
    assert_equal_maps(tmap, ref)
    for key in ("n_ignored", "n_replaced", "n_inflated", "n_fused", "n_new", "n_outside"):
        assert tmap.stats[key] > 0, key  # every branch of the rule was exercised
    assert tmap.stats["n_replaced"] + tmap.stats["n_ignored"] > 20


def test_gate_cases_and_clamps():
    cfg = PTMConfig(**SMALL, min_variance_m2=1e-3, max_variance_m2=1.0, multi_height_noise_m2=0.02)
    tmap, pose = TerrainMap(cfg), np.eye(4)
    p = np.array([[0.1, 0.1, 30.0]])  # all in one cell
    # same scan: a deeper gated point is dropped, a shallower one replaces (top surface wins)
    s = tmap.update(np.r_[p, p + [0, 0, 5.0], p - [0, 0, 3.0]], pose, np.full(3, 0.01))
    assert (s.n_new, s.n_ignored, s.n_replaced) == (1, 1, 1)
    depth, var = tmap.layers()["depth"], tmap.layers()["variance"]
    i, j = 4, 2
    assert depth[i, j] == 27.0 and var[i, j] == 0.01
    # later scan: a gated point only inflates the variance by multi_height_noise
    s = tmap.update(p + [0, 0, 5.0], pose, np.array([0.01]))
    assert s.n_inflated == 1 and tmap.layers()["variance"][i, j] == pytest.approx(0.03, abs=1e-15)
    # min clamp: many precise points drive the variance to min_variance_m2
    tmap.update(np.repeat(p - [0, 0, 3.0], 50, axis=0), pose, np.full(50, 0.01))
    assert tmap.layers()["variance"][i, j] == 1e-3
    # max clamp: a point whose variance exceeds max_variance_m2 leaves its cell unobserved
    s = tmap.update(np.array([[1.6, 1.6, 30.0]]), pose, np.array([2.0]))
    assert s.n_new == 1 and s.n_invalidated == 1
    lay = tmap.layers()
    assert not lay["valid"][7, 5] and np.isnan(lay["depth"][7, 5]) and lay["valid"].sum() == 1


def test_unobserved_cells_stay_invalid():
    cfg = PTMConfig(**SMALL)
    tmap = TerrainMap(cfg)
    lay = tmap.layers()
    assert not lay["valid"].any() and all(np.isnan(lay[k]).all() for k in ("depth", "variance", "slope", "flatness"))
    xs, ys = np.meshgrid(np.arange(-1.75, 0.0, 0.5), np.arange(-0.75, 1.0, 0.5), indexing="ij")  # 4 x 4 cells
    pts = np.c_[xs.ravel(), ys.ravel(), 30.0 + 0.1 * xs.ravel()]
    tmap.update(pts, np.eye(4), np.full(len(pts), 0.01))
    lay = tmap.layers()
    assert lay["valid"].sum() == 16 and lay["valid"][:4, :4].all()
    for k in ("depth", "variance", "slope", "flatness"):
        assert np.isnan(lay[k][~lay["valid"]]).all(), k
    assert np.isfinite(lay["slope"][:4, :4]).all()


def test_point_variance_matches_sonar_model():
    cfg = PTMConfig(**SMALL, sonar=SonarConfig(angle_sigma_deg=0.1))
    pts = np.array([[0.0, 0.0, 50.0], [0.0, 50.0, 50.0]])  # nadir; 45 deg to starboard
    var = point_variance(pts, np.eye(3), cfg)
    r = np.linalg.norm(pts, axis=1)
    sr = range_sigma(cfg.sonar, r)
    expect = [sr[0] ** 2 + 2.5e-3,
              0.5 * sr[1] ** 2 + (r[1] * math.sqrt(0.5) * math.radians(0.1)) ** 2 + 2.5e-3]
    np.testing.assert_allclose(var, expect, rtol=1e-12)
    # rolling the sensor by 45 deg about x makes the starboard beam vertical
    c = math.sqrt(0.5)
    rot = np.array([[1.0, 0, 0], [0, c, -c], [0, c, c]])
    assert point_variance(pts[1:], rot, cfg)[0] == pytest.approx(sr[1] ** 2 + 2.5e-3, rel=1e-12)


@pytest.mark.parametrize("free_depth", [None, 12.0])
@pytest.mark.parametrize("backend", [OctoMapOccupancy, BlockOccupancy, NumpyOccupancy])
def test_occupancy_logodds_formula(backend, free_depth):
    cfg = PTMConfig(**SMALL, occupancy_band_z_m=(-5.0, 20.0), occupancy_free_depth_m=free_depth)
    occ = backend(cfg)
    origin = np.array([0.1, 0.1, 0.1])
    target = np.array([[0.1, 0.1, 5.1]])
    occ.insert(target, origin)  # hit
    occ.insert(np.array([[0.1, 0.1, 10.1]]), origin)  # passes through: miss
    assert occ.logodds(target)[0] == pytest.approx(logit(0.7) + logit(0.4), abs=1e-5)
    beyond = np.array([[0.1, 0.1, 15.1]])
    for _ in range(10):
        occ.insert(beyond, origin)
    assert occ.logodds(beyond)[0] == pytest.approx(min(10 * logit(0.7), logit(0.971)), abs=1e-5)
    assert occ.logodds(target)[0] == pytest.approx(logit(0.1192), abs=1e-4)  # clamped from below
    # occupied wins in one scan: a ray ending in a voxel and a ray passing through it
    occ.insert(np.array([[0.1, 2.6, 5.1], [0.1, 2.6, 9.1]]), np.array([0.1, 2.6, 0.1]))
    assert occ.logodds(np.array([[0.1, 2.6, 5.1]]))[0] == pytest.approx(logit(0.7), abs=1e-5)
    assert np.isnan(occ.occupancy(np.array([[0.1, 0.1, 19.0]])))[0]  # behind the hits: unknown


@pytest.mark.parametrize("free_depth", [None, 3.0])
def test_backends_agree_with_octomap(free_depth):
    """Full rays: OctoMap's own insertPointCloud against our traversal (ray_keys); truncated
    rays: the same keys through OctoMap's tree (updateNodes) and through the two grids."""
    rng = np.random.default_rng(2)
    cfg = PTMConfig(x0_m=-6.0, y0_m=-6.0, size_m=12.0, occupancy_band_z_m=(-1.0, 14.0),
                    occupancy_free_depth_m=free_depth)
    octo, dense, blocks = OctoMapOccupancy(cfg), NumpyOccupancy(cfg), BlockOccupancy(cfg)
    for k in range(3):
        origin = np.array([0.13 + k, 0.27 - k, 1.11])
        xy = rng.uniform(-4.5, 4.5, (150, 2))
        pts = np.c_[xy, 9.0 + 0.3 * xy[:, 0] + rng.normal(0, 0.2, 150)]
        for occ in (octo, dense, blocks):
            occ.insert(pts, origin)
    probe = np.c_[rng.uniform(-6, 6, (4000, 2)), rng.uniform(-1, 14, 4000)]
    lo = octo.labels(probe)
    assert set(np.unique(lo)) == {-1, 0, 1}
    for occ in (dense, blocks):
        np.testing.assert_array_equal(occ.labels(probe), lo)
        np.testing.assert_allclose(occ.logodds(probe), octo.logodds(probe), atol=1e-6, equal_nan=True)
    near_sensor = np.array([[0.13, 0.27, 2.0]])  # 7 m above the returns: carved by full rays only
    assert np.isnan(blocks.logodds(near_sensor)[0]) == (free_depth is not None)


def test_truncated_rays_equal_full_rays_near_the_seabed():
    """Truncated rays (L = 3 m) give OctoMap's full-ray log-odds on every voxel that lies within
    L cos(theta_max) of a tilted seabed (every ray crosses it within its last L metres), and
    leave the water column above unknown."""
    rng = np.random.default_rng(7)
    L, res = 3.0, 0.5
    full_cfg = PTMConfig(x0_m=-20.0, y0_m=-20.0, size_m=40.0, occupancy_free_depth_m=None)
    full, trunc = OctoMapOccupancy(full_cfg), BlockOccupancy(replace(full_cfg, occupancy_free_depth_m=L))
    normal = np.array([-0.2, 0.1, 1.0]) / np.linalg.norm([-0.2, 0.1, 1.0])  # seabed z = 12 + 0.2 x - 0.1 y
    cos_min = 1.0
    for k in range(3):  # three scans, sensor about 11 m above the seabed
        origin = np.array([0.37 * k - 0.41, 0.53 - 0.29 * k, 1.07])
        xy = origin[:2] + rng.uniform(-8, 8, (600, 2))
        pts = np.c_[xy, 12.0 + 0.2 * xy[:, 0] - 0.1 * xy[:, 1]]
        u = (pts - origin) / np.linalg.norm(pts - origin, axis=1, keepdims=True)
        cos_min = min(cos_min, float(np.min(u @ normal)))
        full.insert(pts, origin)
        trunc.insert(pts, origin)
    keys = np.stack(np.meshgrid(*[np.arange(-40, 40)] * 2, np.arange(0, 60), indexing="ij"), -1).reshape(-1, 3)
    centres = (keys + 0.5) * res
    above = -(centres - [0.0, 0.0, 12.0]) @ normal  # distance of a voxel centre above the seabed plane
    top = above + 0.5 * res * np.abs(normal).sum()  # of its highest corner
    band = (top <= L * cos_min) & (above > -res)
    lf, lt = full.logodds(centres), trunc.logodds(centres)
    known = np.isfinite(lf)
    assert (band & known).sum() > 2000 and cos_min > 0.5
    np.testing.assert_allclose(lt[band], lf[band], atol=1e-6, equal_nan=True)
    high = known & (above > L + 2 * res)  # carved by the full rays only
    assert high.sum() > 2000 and np.isnan(lt[high]).all()
    assert np.all(np.isfinite(lt) <= known)  # truncation only forgets


def test_scan_rays_truncates_along_each_ray():
    origin = np.array([1.0, 2.0, 3.0])
    ends = np.array([[1.0, 2.0, 13.0], [1.0, 4.0, 3.0], [7.0, 2.0, 11.0]])  # 10, 2 and 10 m long
    starts, out, hit = scan_rays(ends, origin, free_depth_m=4.0)
    np.testing.assert_allclose(np.linalg.norm(out - starts, axis=1), [4.0, 2.0, 4.0])
    np.testing.assert_allclose(starts[2], origin + 0.6 * (ends[2] - origin))  # on the ray
    np.testing.assert_array_equal(starts[1], origin)  # shorter than L: unchanged
    starts, out, hit = scan_rays(ends, origin, max_range_m=5.0, free_depth_m=4.0)
    assert hit.tolist() == [False, True, False]
    np.testing.assert_allclose(out[0], [1.0, 2.0, 8.0])
    np.testing.assert_allclose(starts[0], [1.0, 2.0, 4.0])


def tilted_surface(cfg, gx, gy, d0=40.0, bilinear=0.0):
    """Surface with vertices at the map's cell centres: depth = d0 + gx x + gy y + b x y."""
    res = cfg.resolution_m
    x = cfg.x0_m + res * (np.arange(cfg.n_cells) + 0.5)
    y = cfg.y0_m + res * (np.arange(cfg.n_cells) + 0.5)
    gxx, gyy = np.meshgrid(x, y, indexing="ij")
    return Surface(x[0], y[0], res, d0 + gx * gxx + gy * gyy + bilinear * gxx * gyy)


def test_from_surface_plane_slope_and_zero_flatness():
    cfg = PTMConfig(x0_m=100.0, y0_m=-50.0, size_m=40.0)
    gx, gy = 0.3, -0.4
    lay = TerrainMap.from_surface(tilted_surface(cfg, gx, gy), cfg).layers()
    assert lay["valid"].all()
    np.testing.assert_allclose(lay["slope"], math.atan(math.hypot(gx, gy)), atol=1e-9)  # 26.57 deg
    assert np.nanmax(lay["flatness"]) < 1e-6
    assert (lay["variance"] == 0).all()


def test_noisy_plane_flatness_near_noise_sigma():
    rng = np.random.default_rng(3)
    cfg = PTMConfig(**{**SMALL, "size_m": 30.0}, flatness_window_cells=7)
    tmap = TerrainMap(cfg)
    surf = tilted_surface(cfg, 0.2, 0.1)
    gx, gy = np.meshgrid(tmap.x, tmap.y, indexing="ij")
    sigma = 0.1
    pts = np.c_[gx.ravel(), gy.ravel(), surf.depth.ravel() + rng.normal(0, sigma, gx.size)]  # one per cell
    tmap.update(pts, np.eye(4), np.full(len(pts), 0.01))
    lay = tmap.layers()
    assert abs(np.nanmean(lay["flatness"]) / sigma - 1) < 0.15
    assert abs(np.nanmedian(lay["slope"]) - math.atan(math.hypot(0.2, 0.1))) < 0.05


def test_lazy_feature_refresh_equals_full_fit():
    rng = np.random.default_rng(4)
    cfg = PTMConfig(size_m=50.0, occupancy_backend="none", slope_window_cells=3, flatness_window_cells=5)
    tmap = TerrainMap(cfg)
    for k in range(4):  # overlapping patches, layers read between updates
        c = rng.uniform(10, 40, 2)
        xy = c + rng.uniform(-8, 8, (2000, 2))
        tmap.update(np.c_[xy, 20 + np.sin(xy[:, 0] / 3) + rng.normal(0, 0.05, 2000)], np.eye(4),
                    np.full(2000, 0.01))
        lay = tmap.layers()
    slope, _ = plane_fit(lay["depth"], lay["valid"], 3, 0.5, cfg.min_fit_cells, tmap._z_ref)
    _, flat = plane_fit(lay["depth"], lay["valid"], 5, 0.5, cfg.min_fit_cells, tmap._z_ref)
    np.testing.assert_allclose(lay["slope"], slope, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(lay["flatness"], flat, atol=1e-12, equal_nan=True)


def test_lookup_is_bilinear_and_invalid_outside_or_near_holes():
    rng = np.random.default_rng(5)
    cfg = PTMConfig(x0_m=10.0, y0_m=20.0, size_m=20.0, occupancy_backend="none")
    surf = tilted_surface(cfg, 0.1, -0.2, bilinear=0.01)  # bilinear in (x, y): reproduced exactly
    tmap = TerrainMap.from_surface(surf, cfg)
    xq, yq = rng.uniform(10.25, 29.75, 500), rng.uniform(20.25, 39.75, 500)
    out = tmap.lookup(xq, yq)
    assert out["valid"].all()
    np.testing.assert_allclose(out["depth"], 40 + 0.1 * xq - 0.2 * yq + 0.01 * xq * yq, rtol=0, atol=1e-9)
    bad = tmap.lookup([9.9, 15.0, 30.1, 15.0, np.nan], [25.0, 19.9, 25.0, 40.2, 25.0])
    assert not bad["valid"].any() and np.isnan(bad["depth"]).all()
    # a hole: cells next to an unobserved cell are invalid, farther ones are not
    tmap.height.reshape(tmap.shape)[10, 10] = np.nan  # cell centre (15.25, 25.25)
    near = tmap.lookup([15.0, 15.5, 15.25, 16.0], [25.0, 25.5, 25.25, 26.0])
    assert near["valid"].tolist() == [False, False, False, True]
    assert np.isnan(near["slope"][:3]).all() and np.isfinite(near["slope"][3])


@pytest.mark.parametrize("backend", ["octomap", "blocks"])
def test_octomap_backend_in_the_map_and_build_map(backend):
    rng = np.random.default_rng(6)
    cfg = PTMConfig(size_m=40.0, occupancy_backend=backend)
    pose = np.eye(4)
    pose[:3, 3] = [20.1, 20.1, 1.1]
    frames = [np.r_[[[0.2, 0.2, 10.0]],  # the probe point, hit by every frame
                    np.c_[rng.uniform(-10, 10, (400, 2)), np.full(400, 10.0) + rng.normal(0, 0.05, 400)]]
              for _ in range(3)]
    tmap = build_map(frames, [pose] * 3, cfg)
    seq = TerrainMap(cfg)
    for f in frames:
        seq.update(f, pose)
    for k in ("depth", "variance"):
        np.testing.assert_array_equal(tmap.layers()[k], seq.layers()[k])
    probs = tmap.occupancy(np.array([[20.3, 20.3, 11.1], [20.3, 20.3, 6.0], [20.3, 20.3, 14.0]]))
    assert probs[0] > 0.5 and probs[1] < 0.5 and np.isnan(probs[2])
    assert tmap.nbytes() > 4 * 80 * 80 * 8 and tmap.n_frames == 3


def test_bad_input_raises():
    cfg = PTMConfig(**SMALL)
    tmap = TerrainMap(cfg)
    pts = np.array([[0.0, 0.0, 30.0], [0.1, 0.0, 30.0]])
    with pytest.raises(ValueError, match="M, 3"):
        tmap.update(pts[:, :2], np.eye(4))
    with pytest.raises(ValueError, match="non-empty"):
        tmap.update(np.zeros((0, 3)), np.eye(4))
    with pytest.raises(ValueError, match="1 of 2 points"):
        tmap.update(np.array([[0.0, 0.0, np.nan], [0.1, 0.0, 30.0]]), np.eye(4))
    with pytest.raises(ValueError, match="rotation"):
        tmap.update(pts, np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="variances"):
        tmap.update(pts, np.eye(4), np.array([0.1]))
    with pytest.raises(ValueError, match="variances"):
        tmap.update(pts, np.eye(4), np.array([0.1, -1.0]))
    s = tmap.update(np.r_[pts, [[50.0, 0.0, 30.0]]], np.eye(4))  # outside the tile: counted, ignored
    assert s.n_outside == 1 and s.n_new == 1 and tmap.stats["n_outside"] == 1
    for bad in (dict(slope_window_cells=4), dict(occupancy_backend="voxblox"), dict(resolution_m=0.3),
                dict(gate_variance="both"), dict(min_variance_m2=1.0, max_variance_m2=0.5),
                dict(occupancy_free_depth_m=0.0), dict(occupancy_free_depth_m=float("inf"))):
        with pytest.raises(ValueError):
            PTMConfig(**{**SMALL, **bad})
    with pytest.raises(ValueError, match="square"):
        PTMConfig.from_tile((0.0, 250.0, 0.0, 200.0))
    with pytest.raises(ValueError, match="band"):
        TerrainMap(PTMConfig(**{**SMALL, "occupancy_backend": "numpy"}))
    with pytest.raises(ValueError, match="pose per frame"):
        build_map([pts, pts], [np.eye(4)], cfg)
    assert PTMConfig.from_tile((0.0, 250.0, 10.0, 260.0)).n_cells == 500
