"""Tests of studyutils.sim.auv: the REMUS 100 / torpedo model (paper eqs. 7-10).

Each test checks against something independent of the module's code: the numbers of Fossen's
reference implementation (docs/navigation.md, "Vehicle model"), elementary rotations, finite
differences, the explicit m2c matrix, a fine-step integration, or plain physics.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from studyutils.sim import auv

P = auv.DEFAULT_PARAMS
DMAX = P.delta_max_rad


def _cruise(u=1.674):
    x = np.zeros(12)
    x[6] = u
    return x


def _run(x, controls, seconds, h=0.1):
    for _ in range(int(round(seconds / h))):
        x = auv.step(x, controls, h)
    return x


# ---------------------------------------------------------------- parameters (golden values)
def test_derived_quantities_match_reference_numbers():
    d = P.derived
    assert d.m == pytest.approx(31.03, abs=0.01)
    np.testing.assert_allclose(d.inertia, [0.1120, 4.0278, 4.0278], atol=1e-4)
    np.testing.assert_allclose(d.lamb_k, [0.02704, 0.9487, 0.8507], atol=1e-4)
    M_A_ref = [0.839, 29.44, 29.44, 0.0336, 3.426, 3.426]
    np.testing.assert_allclose(np.diag(d.M_A), M_A_ref, rtol=2e-3)
    np.testing.assert_allclose(np.diag(d.M), [31.87, 60.47, 60.47, 0.158, 7.466, 7.454], rtol=2e-3)
    mzg = d.m * P.z_g_m
    assert d.M[0, 4] == pytest.approx(mzg) and d.M[4, 0] == pytest.approx(mzg)
    assert d.M[1, 3] == pytest.approx(-mzg) and d.M[3, 1] == pytest.approx(-mzg)
    np.testing.assert_allclose(d.D_lin, [1.593, 3.023, 3.023, 0.5885, 10.79, 7.454], rtol=2e-3)
    hull = (d.S_hull, d.CD0, d.AR, d.CL_alpha)
    assert hull == pytest.approx((0.2128, 0.0560, 0.1696, 0.266), rel=2e-3)
    assert d.cf_k == pytest.approx(9.34, abs=0.01)
    np.testing.assert_allclose(d.M @ d.M_inv, np.eye(6), atol=1e-12)


# ---------------------------------------------------------------- kinematics
def _Rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _Ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _Rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_J1_is_a_rotation_equal_to_Rz_Ry_Rx():
    rng = np.random.default_rng(0)
    ang = rng.uniform(-np.pi, np.pi, (200, 3))
    ang[:, 1] /= 2.0                                               # theta in (-90, 90) deg
    R = auv.J1(ang[:, 0], ang[:, 1], ang[:, 2])                   # (200, 3, 3)
    assert R.shape == (200, 3, 3)
    eye = np.broadcast_to(np.eye(3), R.shape)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), eye, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    for (phi, th, psi), Ri in zip(ang[:20], R[:20]):
        np.testing.assert_allclose(Ri, _Rz(psi) @ _Ry(th) @ _Rx(phi), atol=1e-12)


def test_J2_maps_body_rates_to_euler_rates():
    # independent relation: S(omega) = R^T dR/dt, with dR/dt from central finite differences
    rng = np.random.default_rng(1)
    for _ in range(20):
        phi, th, psi = rng.uniform(-1.2, 1.2, 3)
        omega = rng.normal(size=3)
        euler_rate = auv.J2(phi, th) @ omega
        eps = 1e-6
        Rp = auv.J1(*(np.array([phi, th, psi]) + eps * euler_rate))
        Rm = auv.J1(*(np.array([phi, th, psi]) - eps * euler_rate))
        S = auv.J1(phi, th, psi).T @ (Rp - Rm) / (2 * eps)
        np.testing.assert_allclose(S, -S.T, atol=1e-6)
        np.testing.assert_allclose([S[2, 1], S[0, 2], S[1, 0]], omega, atol=1e-6)
        # and omega = J2^-1 eta_dot
        np.testing.assert_allclose(np.linalg.solve(auv.J2(phi, th), euler_rate), omega, atol=1e-10)


def test_pose_matrix_is_body_to_world():
    eta = np.array([[10.0, -5.0, 30.0, 0.1, -0.2, 2.0], [0, 0, 0, 0, 0, 0]])
    T = auv.pose_matrix(eta)
    assert T.shape == (2, 4, 4)
    fwd = T[0] @ np.array([1.0, 0, 0, 1])                          # 1 m ahead of the vehicle
    expected = eta[0, :3] + _Rz(2.0) @ _Ry(-0.2) @ _Rx(0.1) @ [1, 0, 0]
    np.testing.assert_allclose(fwd[:3], expected, atol=1e-12)
    np.testing.assert_allclose(T[1], np.eye(4))
    np.testing.assert_allclose(auv.pose_matrix(np.concatenate([eta, np.ones((2, 6))], -1)), T)


# ---------------------------------------------------------------- kinetics
def _m2c(M, nu):
    """Fossen's C(nu) as an explicit 6 x 6 matrix (test oracle, not the module's code)."""
    def S(a):
        return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    a1 = M[:3, :3] @ nu[:3] + M[:3, 3:] @ nu[3:]
    a2 = M[3:, :3] @ nu[:3] + M[3:, 3:] @ nu[3:]
    return np.block([[np.zeros((3, 3)), -S(a1)], [-S(a1), -S(a2)]])


def test_coriolis_matches_explicit_matrix_with_munk_terms_removed():
    d = P.derived
    rng = np.random.default_rng(2)
    nus = rng.normal(size=(50, 6)) * [1.5, 0.3, 0.3, 0.5, 0.3, 0.3]
    got = auv.coriolis(nus)
    for nu, g in zip(nus, got):
        CA = _m2c(d.M_A, nu)
        for i, j in [(0, 4), (4, 0), (0, 5), (5, 0), (1, 5), (5, 1), (2, 4), (4, 2)]:
            CA[i, j] = 0.0
        C = _m2c(d.M_RB, nu) + CA
        np.testing.assert_allclose(g, C @ nu, atol=1e-10)
        assert abs(nu @ g) < 1e-10                                 # C does no work


def test_forces_at_rest_restoring_and_bollard_thrust():
    # at rest only g(eta) (Fossen's gvect, W = B, r_b = 0) and the propeller act
    d = P.derived
    phi, th = 0.4, -0.3
    eta = np.array([0, 0, 10.0, phi, th, 1.0])
    tau = d.M @ auv.nu_dot(eta, np.zeros(6), [0.0, 0.0, 0.0])
    zW = P.z_g_m * d.W
    g_eta = [0, 0, 0, zW * math.cos(th) * math.sin(phi), zW * math.sin(th), 0]
    np.testing.assert_allclose(tau, -np.array(g_eta), atol=1e-12)
    n = 1200 / 60.0                                                # rps
    tau = d.M @ auv.nu_dot(np.zeros(6), np.zeros(6), [0.0, 0.0, 1200.0])
    thrust = (1 - 0.1) * 1026 * 0.14**4 * 0.4566 * n * n           # (1 - t) rho D^4 K_T0 n^2
    torque = 1026 * 0.14**5 * 0.0700 * n * n / 10                  # rho D^5 K_Q0 n^2 / 10
    np.testing.assert_allclose(tau, [thrust, 0, 0, torque, 0, 0], atol=1e-12)
    tau_rev = d.M @ auv.nu_dot(np.zeros(6), np.zeros(6), [0.0, 0.0, -1200.0])
    np.testing.assert_allclose(tau_rev, [-thrust, 0, 0, -torque, 0, 0], atol=1e-12)


@pytest.mark.parametrize("rpm, u_ref", [(500, 0.831), (1000, 1.674), (1525, 2.554)])
def test_steady_surge_speed_matches_reference(rpm, u_ref):
    x = _run(np.zeros(12), [0.0, 0.0, rpm], 60.0)
    assert x[6] == pytest.approx(u_ref, rel=0.03)
    assert x[6] / rpm == pytest.approx(auv.RPM_TO_SPEED, rel=0.02)   # roughly linear in rpm
    assert abs(x[7]) < 0.01 and abs(x[4]) < 1e-3                   # straight and level


def test_vehicle_at_rest_stays_at_rest():
    x0 = np.zeros(12)
    x0[:3] = [5.0, -3.0, 40.0]
    x = _run(x0, [0.0, 0.0, 0.0], 60.0)
    np.testing.assert_allclose(x, x0, atol=1e-12)                  # neutrally buoyant, no drift
    np.testing.assert_array_equal(auv.nu_dot(x0[:6], x0[6:], [0, 0, 0]), np.zeros(6))


def test_roll_restoring_matches_design_frequency_and_damping():
    # design: omega_4 = sqrt(W z_g / M44), zeta_4 = 0.3; the sway coupling shifts omega by ~2 %
    d = P.derived
    w4 = math.sqrt(d.W * P.z_g_m / d.M[3, 3])
    h, x = 0.005, np.zeros(12)
    x[3] = 0.1
    phis = []
    for _ in range(int(3.0 / h)):
        x = auv.step(x, [0, 0, 0], h)
        phis.append(x[3])
    phis = np.array(phis)
    peaks = [i for i in range(1, len(phis) - 1)
             if phis[i - 1] < phis[i] > phis[i + 1] and phis[i] > 0]
    period = (peaks[1] - peaks[0]) * h
    assert 2 * np.pi / period == pytest.approx(w4 * math.sqrt(1 - 0.3**2), rel=0.05)
    delta = math.log(phis[peaks[0]] / phis[peaks[1]])             # logarithmic decrement
    assert delta / math.sqrt(4 * np.pi**2 + delta**2) == pytest.approx(0.3, abs=0.04)


def test_control_sign_conventions():
    rudder = _run(_cruise(), [0.1, 0.0, 1000], 5.0)
    assert rudder[5] > 0.05 and rudder[11] > 0                      # +delta_r turns to starboard
    stern = _run(_cruise(), [0.0, 0.1, 1000], 5.0)
    assert stern[4] < -0.05 and stern[2] > 0.2                      # +delta_s: nose down, dives
    stern_up = _run(_cruise(), [0.0, -DMAX, 1000], 10.0)
    assert math.degrees(stern_up[4]) == pytest.approx(26.6, abs=1.5)  # reference: +26.6 deg
    assert stern_up[2] == pytest.approx(-5.2, abs=0.5)                # and rises 5.2 m


def test_full_rudder_turn_radius():
    h, x = 0.1, _cruise()
    xy = []
    for k in range(1200):
        x = auv.step(x, [DMAX, 0.0, 1000], h)
        if k >= 600:
            xy.append(x[:2])
    xy = np.array(xy)
    # algebraic circle fit x^2 + y^2 + a x + b y + c = 0 on the last 60 s
    A = np.c_[xy, np.ones(len(xy))]
    a, b, c = np.linalg.lstsq(A, -(xy**2).sum(1), rcond=None)[0]
    radius = math.sqrt(a * a / 4 + b * b / 4 - c)
    assert 15.0 < radius < 30.0
    assert radius == pytest.approx(20.3, rel=0.05)                 # reference: ~20 m
    assert radius == pytest.approx(math.hypot(x[6], x[7]) / x[11], rel=0.02)


def test_vehicle_drifts_with_a_current():
    params = auv.AUVParams(current_ned_mps=(0.3, 0.0, 0.0))
    x = np.zeros(12)
    x[5] = math.pi / 2                                             # pointing east, current north
    for _ in range(4000):
        x = auv.step(x, [0, 0, 0], 0.1, params)
    ground_vel = auv.J1(*x[3:6]) @ x[6:9]
    np.testing.assert_allclose(ground_vel, [0.3, 0.0, 0.0], atol=0.01)


# ---------------------------------------------------------------- integration and batching
def test_step_h01_agrees_with_h001():
    rng = np.random.default_rng(3)
    K = 64
    U = np.array([0.0, 0.0, 1000.0]) + rng.standard_normal((K, 20, 3)) * [0.15, 0.15, 100.0]
    U = np.clip(U, [-DMAX, -DMAX, 0], [DMAX, DMAX, P.n_max_rpm])
    coarse = auv.rollout(_cruise(1.67), U, 0.5, 5)
    fine = auv.rollout(_cruise(1.67), U, 0.5, 50)
    err = np.linalg.norm(coarse[..., :3] - fine[..., :3], axis=-1)
    assert err.max() < 0.08                                        # reference: max 5.3 cm (K=512)
    assert np.median(err[:, -1]) < 0.04                            # reference: median 2.2 cm


def test_vectorised_step_equals_separate_calls():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(16, 12)) * [10, 10, 10, 0.3, 0.3, 3, 1, 0.3, 0.3, 0.3, 0.2, 0.2]
    X[:, 6] += 1.5
    U = rng.uniform([-DMAX, -DMAX, -200], [DMAX, DMAX, 1525], (16, 3))
    batch = auv.step(X, U, 0.1)
    single = np.array([auv.step(x, u, 0.1) for x, u in zip(X, U)])
    np.testing.assert_allclose(batch, single, rtol=1e-13, atol=1e-13)
    grid = auv.step(X.reshape(4, 4, 12), U.reshape(4, 4, 3), 0.1)  # any leading axes
    np.testing.assert_allclose(grid.reshape(16, 12), single, rtol=1e-13, atol=1e-13)
    acc = auv.nu_dot(X[:, :6], X[:, 6:], U)
    np.testing.assert_allclose(acc[5], auv.nu_dot(X[5, :6], X[5, 6:], U[5]), rtol=1e-13, atol=1e-13)


def test_rollout_equals_repeated_steps_and_shares_a_single_state():
    rng = np.random.default_rng(5)
    U = rng.uniform([-DMAX, -DMAX, 0], [DMAX, DMAX, 1525], (3, 4, 3))
    X = auv.rollout(_cruise(), U, dt=0.5, substeps=5)
    assert X.shape == (3, 5, 12)
    x = np.broadcast_to(_cruise(), (3, 12))
    np.testing.assert_array_equal(X[:, 0], x)
    for t in range(4):
        for _ in range(5):
            x = auv.step(x, U[:, t], 0.1)
        np.testing.assert_allclose(X[:, t + 1], x, rtol=1e-12, atol=1e-12)


def test_random_rollouts_within_bounds_stay_finite():
    rng = np.random.default_rng(6)
    K = 512
    U = rng.uniform([-DMAX, -DMAX, 0], [DMAX, DMAX, P.n_max_rpm], (K, 20, 3))
    x0 = np.zeros((K, 12))
    x0[:, 6] = rng.uniform(0.0, 2.5, K)                           # from rest to full speed
    X = auv.rollout(x0, U, dt=0.5, substeps=5)
    assert np.all(np.isfinite(X))
    assert np.abs(X[..., 4]).max() < math.radians(60)              # far from the J2 singularity


# ---------------------------------------------------------------- truth simulator and autopilot
def test_actuator_lags_are_first_order():
    sim = auv.TorpedoAUV()
    cmd = np.array([DMAX, 0.0, 1000.0])
    tr = sim.simulate(np.zeros(12), lambda t, x, a: cmd, 3.0, h=0.05)
    i1 = np.searchsorted(tr.t, 1.0 - 1e-9)                         # t = T_n = 1 s
    assert tr.controls[i1, 2] == pytest.approx(1000 * (1 - math.exp(-1.0)), rel=1e-6)
    i01 = np.searchsorted(tr.t, 0.1 - 1e-9)                        # t = T_delta = 0.1 s
    assert tr.controls[i01, 0] == pytest.approx(DMAX * (1 - math.exp(-1.0)), rel=1e-6)
    over = sim.simulate(np.zeros(12), lambda t, x, a: [1.0, -1.0, 5000.0], 2.0)
    assert np.abs(over.controls[:, :2]).max() <= DMAX + 1e-12      # saturation
    assert over.controls[:, 2].max() <= P.n_max_rpm + 1e-9


def _sloping_seabed(x, y):
    return 80.0 - 0.10 * np.asarray(x) + 0.05 * np.asarray(y)     # rises 10 % northwards


def _cross_track(xy, wp):
    best = np.full(len(xy), np.inf)
    for a, b in zip(wp[:-1], wp[1:]):
        t = np.clip((xy - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        best = np.minimum(best, np.linalg.norm(xy - (a + t[:, None] * (b - a)), axis=1))
    return best


def test_autopilot_holds_altitude_over_a_slope_and_follows_the_line():
    wp = np.array([[0.0, 0.0], [250.0, 0.0]])
    x0 = np.zeros(12)
    x0[1], x0[2], x0[5], x0[6] = 8.0, 80.0 - 20.0 + 3.0, 0.3, 1.0  # 8 m off, 3 m low, 17 deg off
    tr = auv.fly_survey(wp, 20.0, _sloping_seabed, start_state=x0)
    s = tr.states
    np.testing.assert_allclose(np.diff(tr.t), 1.0)                # 1 Hz samples
    altitude = _sloping_seabed(s[:, 0], s[:, 1]) - s[:, 2]
    settled = tr.t > 60.0
    assert np.abs(altitude[settled] - 20.0).max() < 1.0
    assert np.abs(s[settled, 1]).max() < 2.0                       # cross-track error (m)
    assert np.abs(s[settled, 6] - 1.67).max() < 0.05               # speed held
    assert s[-1, 0] == pytest.approx(250.0, abs=2.0)               # stops at the end of the line
    np.testing.assert_array_equal(tr.odometry, tr.states)          # no INS noise: odometry = truth
    assert tr.poses().shape == (len(tr.t), 4, 4)


def test_autopilot_turns_onto_the_next_line():
    wp = np.array([[0.0, 0.0], [200.0, 0.0], [200.0, 150.0]])
    tr = auv.fly_survey(wp, 20.0, _sloping_seabed)
    xt = _cross_track(tr.states[:, :2], wp)
    assert xt.max() < 8.0                                          # the 90 deg turn overshoots
    far_from_corner = np.linalg.norm(tr.states[:, :2] - wp[1], axis=1) > 60.0
    assert xt[far_from_corner].max() < 1.0
    assert np.linalg.norm(tr.states[-1, :2] - wp[-1]) < 3.0


def test_ins_noise_is_seeded_and_has_the_documented_size():
    wp = np.array([[0.0, 0.0], [400.0, 0.0]])
    flat = lambda x, y: np.full(np.shape(x), 60.0)                 # noqa: E731
    a = auv.fly_survey(wp, 20.0, flat, ins_noise=True, rng=np.random.default_rng(7))
    b = auv.fly_survey(wp, 20.0, flat, ins_noise=auv.INSNoise(), rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a.odometry, b.odometry)
    np.testing.assert_array_equal(a.odometry[:, 6:], a.states[:, 6:])   # velocities untouched
    err = a.odometry - a.states
    assert np.all(err[0, [0, 1, 2, 5]] == 0.0)                     # the walks start at zero
    noise = auv.INSNoise()
    steps = np.diff(err, axis=0)                                   # walk increments, dt = 1 s
    assert np.std(steps[:, 0]) == pytest.approx(noise.xy_rw_m_per_sqrt_s, rel=0.2)
    assert np.std(steps[:, 2]) == pytest.approx(noise.z_rw_m_per_sqrt_s, rel=0.2)
    assert np.std(steps[:, 5]) == pytest.approx(noise.psi_rw_rad_per_sqrt_s, rel=0.2)
    assert np.std(err[:, 3]) == pytest.approx(noise.roll_pitch_std_rad, rel=0.2)


# ---------------------------------------------------------------- bad input
def test_bad_input_raises_value_error():
    x, u = _cruise(), np.array([0.0, 0.0, 1000.0])
    with pytest.raises(ValueError, match="h must be"):
        auv.step(x, u, 0.2)
    with pytest.raises(ValueError, match="h must be"):
        auv.step(x, u, 0.0)
    with pytest.raises(ValueError, match="shape"):
        auv.step(x[:11], u, 0.1)
    with pytest.raises(ValueError, match="NaN"):
        auv.step(np.full(12, np.nan), u, 0.1)
    with pytest.raises(ValueError, match="shape"):
        auv.nu_dot(x[:6], x[6:], u[:2])
    with pytest.raises(ValueError, match="h must be"):
        auv.rollout(x, np.zeros((4, 5, 3)), dt=0.5, substeps=2)
    with pytest.raises(ValueError, match="substeps"):
        auv.rollout(x, np.zeros((4, 5, 3)), dt=0.5, substeps=0)
    with pytest.raises(ValueError, match=r"\(K, T, 3\)"):
        auv.rollout(x, np.zeros((4, 3)))
    with pytest.raises(ValueError, match="state must have shape"):
        auv.rollout(np.zeros((3, 12)), np.zeros((4, 5, 3)))
    with pytest.raises(ValueError, match="duration_s"):
        auv.TorpedoAUV().simulate(x, lambda t, s, a: u, 0.0)
    with pytest.raises(ValueError, match="multiple of h"):
        auv.TorpedoAUV().simulate(x, lambda t, s, a: u, 5.0, h=0.1, sample_dt=0.25)
    with pytest.raises(ValueError, match="waypoints_xy"):
        auv.fly_survey(np.zeros((1, 2)), 20.0, _sloping_seabed)
    with pytest.raises(ValueError, match="rng"):
        auv.fly_survey([[0, 0], [100, 0]], 20.0, _sloping_seabed, ins_noise=True)
    with pytest.raises(ValueError, match="seabed"):
        auv.fly_survey([[0, 0], [100, 0]], 20.0, lambda x, y: np.full(np.shape(x), np.nan))
    with pytest.raises(ValueError, match="positive"):
        auv.AUVParams(length_m=-1.0)
