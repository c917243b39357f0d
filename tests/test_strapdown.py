"""Strapdown mechanization against known-truth motions with exact increments.

Each truth is an analytic motion; its increments ``dtheta = ∫ omega_ib_b dt`` and
``dv = ∫ f_ib_b dt`` are either constant (closed form) or integrated by 8-point
Gauss-Legendre quadrature of the analytic integrands (exact to double precision for these
smooth motions), independently of the code under test.
"""

import numpy as np
import pytest

from navcore.ins import earth as E
from navcore.ins import rotations as R
from navcore.ins import strapdown as S

DT_S = 1.0 / 64.0
GL_X, GL_W = np.polynomial.legendre.leggauss(8)


def _stationary_increments(lat, h, q_nb, dt):
    """Exact increments of an IMU at rest on the rotating Earth.

    At rest ``C_nb`` is constant and the n-frame rotates with the Earth, so
    ``omega_ib_b = C_bn omega_ie_n`` and the specific force is ``f_b = -C_bn g_n`` (normal
    gravity already contains the centrifugal term); both are constant, so the increments
    are these times ``dt`` exactly.
    """
    C_bn = R.dcm_from_quat(q_nb).T
    w_b = C_bn @ E.omega_ie_n(lat)
    f_b = -C_bn @ E.gravity_n(lat, h)
    dt = np.asarray(dt)
    return w_b[None, :] * dt[:, None], f_b[None, :] * dt[:, None]


# --- stationary ---------------------------------------------------------------------------
def test_stationary_hour_stays_within_centimetres():
    lat0, lon0, h0 = np.deg2rad(45.0), np.deg2rad(7.0), 200.0
    q0 = R.quat_from_euler(0.02, -0.03, 1.0)
    n = 3600 * 64
    dt = np.full(n, DT_S)
    dth, dv = _stationary_increments(lat0, h0, q0, dt)
    tr = S.mechanize(lat0, lon0, h0, np.zeros(3), q0, dth, dv, dt)
    assert tr.lat.shape == (n + 1,) and tr.v_n.shape == (n + 1, 3) and tr.q_nb.shape == (n + 1, 4)
    ned = E.lla_to_ned(tr.lat, tr.lon, tr.h, lat0, lon0, h0)
    atol_horizontal_m, atol_vertical_m = 1e-3, 1e-2
    assert np.abs(ned[:, :2]).max() < atol_horizontal_m
    assert np.abs(ned[:, 2]).max() < atol_vertical_m
    assert np.abs(tr.v_n).max() < 1e-5
    att_err = R.rotvec_from_quat(R.quat_mult(R.quat_conj(q0), tr.q_nb[-1]))
    assert np.linalg.norm(att_err) < 1e-9


def test_stationary_with_irregular_intervals():
    # dt is per sample: irregular intervals (and a 1 s gap) are real time
    rng = np.random.default_rng(3)
    lat0, lon0, h0 = np.deg2rad(-33.0), 2.0, 30.0
    q0 = R.quat_from_euler(0.1, 0.05, -2.0)
    dt = rng.uniform(1.0 / 80.0, 1.0 / 50.0, 20000)
    dt[5000] = 1.0
    dth, dv = _stationary_increments(lat0, h0, q0, dt)
    tr = S.mechanize(lat0, lon0, h0, np.zeros(3), q0, dth, dv, dt)
    ned = E.lla_to_ned(tr.lat, tr.lon, tr.h, lat0, lon0, h0)
    assert np.abs(ned).max() < 1e-3
    assert np.abs(tr.v_n).max() < 1e-6


def test_schuler_period_from_initial_velocity_error():
    # At the equator the Foucault coupling (omega_ie sin lat) and the latitude gradient of
    # gravity vanish, so a 0.1 m/s north velocity error gives a pure Schuler oscillation of
    # the north position error, period 2 pi sqrt((R_N + h) / g), the textbook 84.4 min.
    lat0, lon0, h0 = 0.0, 0.5, 0.0
    q0 = R.quat_from_euler(0.0, 0.0, 0.3)
    n = int(2.2 * 3600 * 64)
    dt = np.full(n, DT_S)
    dth, dv = _stationary_increments(lat0, h0, q0, dt)
    v0 = np.array([0.1, 0.0, 0.0])
    tr = S.mechanize(lat0, lon0, h0, v0, q0, dth, dv, dt)
    north_m = (tr.lat - lat0) * E.meridian_radius(lat0)
    t = np.arange(n + 1) * DT_S
    i = np.nonzero(np.sign(north_m[1:-1]) != np.sign(north_m[2:]))[0] + 1
    t_cross = t[i] - north_m[i] * DT_S / (north_m[i + 1] - north_m[i])
    assert len(t_cross) == 3  # 42, 84, 126 min
    period_s = t_cross[2] - t_cross[0]
    expected_s = 2 * np.pi * np.sqrt(E.meridian_radius(lat0) / E.normal_gravity(lat0, 0.0))
    assert period_s == pytest.approx(expected_s, rel=1e-4)
    assert period_s / 60.0 == pytest.approx(84.4, abs=0.2)
    # amplitude v0 / omega_s
    assert np.abs(north_m).max() == pytest.approx(0.1 * expected_s / (2 * np.pi), rel=1e-3)
    # the whole curve is the sinusoid A sin(omega_s t) (least squares on omega_s)
    from scipy.optimize import curve_fit

    sub = slice(None, None, 640)
    (amp, omega), _ = curve_fit(
        lambda tt, a_, w_: a_ * np.sin(w_ * tt), t[sub], north_m[sub], p0=(80.0, 2 * np.pi / 5000)
    )
    assert 2 * np.pi / omega == pytest.approx(expected_s, rel=1e-4)


# --- moving: constant velocity east along a parallel ------------------------------------
def _east_parallel(lat0, h0, speed, n, dt):
    # body level and heading east; C_nb constant, so the body turns with the n-frame:
    # omega_ib_b = C_bn (omega_ie_n + omega_en_n), and dv_n/dt = 0 requires
    # f_n = (2 omega_ie_n + omega_en_n) x v_n - g_n. All constant: exact increments.
    q0 = R.quat_from_euler(0.0, 0.0, np.pi / 2)
    C_bn = R.dcm_from_quat(q0).T
    v_n = np.array([0.0, speed, 0.0])
    re = E.transverse_radius(lat0)
    w_ie = 7.292115e-5 * np.array([np.cos(lat0), 0.0, -np.sin(lat0)])
    w_en = np.array([speed / (re + h0), 0.0, -speed * np.tan(lat0) / (re + h0)])
    f_n = np.cross(2 * w_ie + w_en, v_n) - np.array([0.0, 0.0, E.normal_gravity(lat0, h0)])
    dth = np.tile(C_bn @ (w_ie + w_en) * dt, (n, 1))
    dv = np.tile(C_bn @ f_n * dt, (n, 1))
    dlon_dt = speed / ((re + h0) * np.cos(lat0))
    return q0, v_n, dth, dv, dlon_dt


def test_east_along_parallel_full_vs_paper():
    lat0, lon0, h0, speed = np.deg2rad(45.0), 0.1, 100.0, 30.0
    n = 10 * 60 * 64
    q0, v0, dth, dv, dlon_dt = _east_parallel(lat0, h0, speed, n, DT_S)
    dt = np.full(n, DT_S)
    T = n * DT_S
    full = S.mechanize(lat0, lon0, h0, v0, q0, dth, dv, dt, method="full")
    paper = S.mechanize(lat0, lon0, h0, v0, q0, dth, dv, dt, method="paper")

    def err_m(tr):
        ned = E.lla_to_ned(tr.lat[-1:], tr.lon[-1:], tr.h[-1:], lat0, lon0 + dlon_dt * T, h0)
        return np.linalg.norm(ned[0])

    atol_full_m = 0.01
    assert err_m(full) < atol_full_m
    np.testing.assert_allclose(full.v_n[-1], v0, atol=1e-4)
    att = R.rotvec_from_quat(R.quat_mult(R.quat_conj(q0), full.q_nb[-1]))
    assert np.linalg.norm(att) < 1e-8
    # no Coriolis, Earth rate or transport rate in the paper's equations: hundreds of m
    assert err_m(paper) > 100.0
    assert err_m(paper) > 1e4 * err_m(full)


# --- classical coning ---------------------------------------------------------------------
BETA_RAD = np.deg2rad(5.0)
OMEGA_CONE = 2 * np.pi * 1.0


def _rz(a):
    c, s, o, i = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, o], -1), np.stack([s, c, o], -1), np.stack([o, o, i], -1)], -2)


def _rx(a):
    c, s, o, i = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([i, o, o], -1), np.stack([o, c, -s], -1), np.stack([o, s, c], -1)], -2)


def _cone_C_nb(t):
    # C_nb(t) = Rz(W t) Rx(beta) Rz(-W t): the body z axis sweeps a cone of half-angle beta
    return _rz(OMEGA_CONE * t) @ _rx(np.full_like(t, BETA_RAD)) @ _rz(-OMEGA_CONE * t)


def _cone_omega_nb_b(t):
    # from C_nb^T dC_nb/dt = [omega x]:  W [-sin b sin Wt, sin b cos Wt, cos b - 1]
    sb, cb = np.sin(BETA_RAD), np.cos(BETA_RAD)
    wt = OMEGA_CONE * t
    return OMEGA_CONE * np.stack([-sb * np.sin(wt), sb * np.cos(wt), np.full_like(t, cb - 1.0)], -1)


def _coning_run(dt, T, lat0, lon0, h0, method):
    n = int(round(T / dt))
    tk = np.arange(n + 1) * dt
    ts = (tk[:-1, None] + 0.5 * dt * (GL_X[None, :] + 1.0)).ravel()
    ws = np.tile(0.5 * dt * GL_W, n)[:, None]
    C_bn = np.transpose(_cone_C_nb(ts), (0, 2, 1))
    w_ie = 7.292115e-5 * np.array([np.cos(lat0), 0.0, -np.sin(lat0)])
    g_n = np.array([0.0, 0.0, E.normal_gravity(lat0, h0)])
    w_ib = _cone_omega_nb_b(ts) + C_bn @ w_ie  # at rest: omega_in = omega_ie
    f_b = -(C_bn @ g_n)
    dth = (w_ib * ws).reshape(n, 8, 3).sum(1)
    dv = (f_b * ws).reshape(n, 8, 3).sum(1)
    q0 = R.quat_from_dcm(_cone_C_nb(np.zeros(1))[0])
    tr = S.mechanize(lat0, lon0, h0, np.zeros(3), q0, dth, dv, np.full(n, dt), method=method)
    every = int(round(0.25 / dt))
    Ce = R.dcm_from_quat_batch(tr.q_nb[::every])
    Ct = _cone_C_nb(tk[::every])
    att = R.rotvec_from_dcm_batch(np.ascontiguousarray(Ce @ np.transpose(Ct, (0, 2, 1))))
    return tk[::every], att, tr


def test_coning_drift_matches_two_sample_theory():
    # The two-sample (previous-sample) coning correction leaves a drift about the cone
    # axis of  W sin^2(b) (W h)^4 / 60  (expansion of the exact coning increment
    # sin^2(b) (W h - sin W h) / 2 against the algorithm's (1/12) dtheta_prev x dtheta).
    lat0, lon0, h0 = np.deg2rad(40.0), 0.2, 100.0
    rates = []
    for dt in (DT_S, DT_S / 2):
        t, att, tr = _coning_run(dt, 120.0, lat0, lon0, h0, "full")
        sel = t > 10.0
        rate = np.polyfit(t[sel], att[sel, 2], 1)[0]
        theory = OMEGA_CONE * np.sin(BETA_RAD) ** 2 * (OMEGA_CONE * dt) ** 4 / 60.0
        assert abs(rate) == pytest.approx(theory, rel=0.02)
        rates.append(abs(rate))
        # velocity: rotating specific force in b, handled by rotation compensation and
        # sculling; what remains is third order
        assert np.abs(tr.v_n).max() < 5e-5 * (dt / DT_S) ** 3
    assert rates[0] / rates[1] == pytest.approx(16.0, rel=0.05)


def test_coning_full_much_better_than_paper():
    lat0, lon0, h0 = np.deg2rad(40.0), 0.2, 100.0
    _, att_f, tr_f = _coning_run(DT_S, 60.0, lat0, lon0, h0, "full")
    _, att_p, tr_p = _coning_run(DT_S, 60.0, lat0, lon0, h0, "paper")
    err_f = np.linalg.norm(att_f, axis=1).max()
    err_p = np.linalg.norm(att_p, axis=1).max()
    assert err_f < 1e-5
    assert err_p > 100 * err_f
    assert np.abs(tr_f.v_n).max() < 1e-4
    assert np.abs(tr_p.v_n).max() > 1e3 * np.abs(tr_f.v_n).max()


# --- paper variant on its own terms -------------------------------------------------------
def test_paper_at_rest_on_flat_nonrotating_earth_corrected_gravity_signs():
    # the paper's model ignores Earth rate: an IMU at rest measures dtheta = 0 and
    # dv = -C_bn g_n dt. With the corrected eq. (2) signs a tilted IMU stays at rest
    # (the printed signs would accelerate it by 2 g sin(pitch) etc.).
    lat0, lon0, h0 = np.deg2rad(30.0), 1.0, 50.0
    q0 = R.quat_from_euler(np.deg2rad(10.0), np.deg2rad(-5.0), 0.7)
    n = 64 * 60
    C_bn = R.dcm_from_quat(q0).T
    dv = np.tile(-C_bn @ E.gravity_n(lat0, h0) * DT_S, (n, 1))
    tr = S.mechanize(lat0, lon0, h0, np.zeros(3), q0, np.zeros((n, 3)), dv, np.full(n, DT_S), "paper")
    assert np.abs(tr.v_n).max() < 1e-12
    assert abs(tr.h[-1] - h0) < 1e-9
    np.testing.assert_allclose(R.euler_from_quat(tr.q_nb[-1]), [np.deg2rad(10.0), np.deg2rad(-5.0), 0.7], atol=1e-12)


def test_paper_north_motion_uses_one_earth_radius():
    lat0, lon0, h0 = np.deg2rad(30.0), 1.0, 50.0
    n = 64 * 100
    q0 = R.quat_from_euler(0.0, 0.0, 0.0)
    dv = np.tile([0.0, 0.0, -E.normal_gravity(lat0, h0) * DT_S], (n, 1))
    v0 = np.array([10.0, 0.0, 0.0])
    tr = S.mechanize(lat0, lon0, h0, v0, q0, np.zeros((n, 3)), dv, np.full(n, DT_S), "paper")
    # 1 km north: latitude change 1000 m / R_mean (g changes by ~1e-5 m/s^2 along the way)
    assert (tr.lat[-1] - lat0) * S.R_EARTH_MEAN_M == pytest.approx(1000.0, abs=0.05)
    assert S.R_EARTH_MEAN_M == pytest.approx(6371008.77, abs=0.01)


def test_paper_circle_first_order_convergence():
    # level turn at constant speed U and yaw rate r: dtheta = [0, 0, r dt],
    # dv = [0, U r, -g] dt (centripetal to the right); truth is a circle of radius U / r.
    lat0, lon0, h0, U, r = np.deg2rad(45.0), 0.0, 0.0, 10.0, 2 * np.pi / 60.0
    errs = []
    for dt in (DT_S, DT_S / 2):
        n = int(round(60.0 / dt))
        g = E.normal_gravity(lat0, h0)
        dth = np.tile([0.0, 0.0, r * dt], (n, 1))
        dv = np.tile([0.0, U * r * dt, -g * dt], (n, 1))
        tr = S.mechanize(lat0, lon0, h0, np.array([U, 0, 0]), R.quat_from_euler(0, 0, 0), dth, dv, np.full(n, dt), "paper")
        yaw = R.euler_from_quat_batch(tr.q_nb)[:, 2]
        np.testing.assert_allclose(np.unwrap(yaw), r * dt * np.arange(n + 1), atol=1e-9)
        north = (tr.lat - lat0) * S.R_EARTH_MEAN_M
        east = (tr.lon - lon0) * S.R_EARTH_MEAN_M * np.cos(tr.lat)
        radius = np.hypot(north, east - U / r)
        errs.append(np.abs(radius - U / r).max())
    assert errs[0] < 0.5
    assert errs[0] / errs[1] == pytest.approx(2.0, rel=0.15)


# --- driver contracts -----------------------------------------------------------------------
def test_step_function_and_chunked_driver_agree():
    rng = np.random.default_rng(11)
    n = 400
    dth = rng.normal(0, 1e-3, (n, 3))
    dv = rng.normal(0, 1e-2, (n, 3)) + [0, 0, -9.8 * DT_S]
    dt = np.full(n, DT_S)
    args = (np.deg2rad(50.0), 0.3, 120.0, np.array([5.0, -2.0, 0.1]), R.quat_from_euler(0.1, 0.2, 0.3))
    whole = S.mechanize(*args, dth, dv, dt)
    a = S.mechanize(*args, dth[:150], dv[:150], dt[:150])
    b = S.mechanize(
        a.lat[-1], a.lon[-1], a.h[-1], a.v_n[-1], a.q_nb[-1], dth[150:], dv[150:], dt[150:],
        dtheta_prev0=dth[149], dv_prev0=dv[149],
    )
    np.testing.assert_array_equal(np.concatenate([a.lat, b.lat[1:]]), whole.lat)
    np.testing.assert_array_equal(np.concatenate([a.q_nb, b.q_nb[1:]]), whole.q_nb)
    # the public step function is the same kernel
    st = S.mech_step_full(*args, np.zeros(3), np.zeros(3), dth[0], dv[0], DT_S)
    assert st[0] == whole.lat[1] and st[2] == whole.h[1]
    np.testing.assert_array_equal(st[3], whole.v_n[1])
    stp = S.mech_step_paper(*args, dth[0], dv[0], DT_S)
    paper = S.mechanize(*args, dth[:1], dv[:1], dt[:1], method="paper")
    np.testing.assert_array_equal(stp[4], paper.q_nb[1])
    assert whole.euler().shape == (n + 1, 3)


def test_mechanize_rejects_bad_input():
    z = np.zeros((3, 3))
    with pytest.raises(ValueError, match="method"):
        S.mechanize(0, 0, 0, np.zeros(3), [1, 0, 0, 0], z, z, np.full(3, DT_S), method="rk4")
    with pytest.raises(ValueError, match="dt"):
        S.mechanize(0, 0, 0, np.zeros(3), [1, 0, 0, 0], z, z, np.array([DT_S, 0.0, DT_S]))
    with pytest.raises(ValueError, match="shape"):
        S.mechanize(0, 0, 0, np.zeros(3), [1, 0, 0, 0], z, np.zeros((2, 3)), np.full(3, DT_S))
