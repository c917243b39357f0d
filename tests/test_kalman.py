"""Kalman functions, configuration and measurement models: analytic values, independent
oracles (scipy's expm and chi-square), finite differences of the measurement models."""

import numpy as np
import pytest
import scipy.linalg
import scipy.special
import scipy.stats

from navcore.filters import kalman as kf
from navcore.filters import measurements as ms
from navcore.filters.config import FilterConfig
from navcore.ins.rotations import dcm_from_euler, dcm_from_rotvec, quat_from_dcm
from navcore.ins.earth import meridian_radius
from navcore.filters.measurements import ned_difference


def test_van_loan_double_integrator_matches_closed_form():
    # x = [p, v], v' = w, E[w w] = q: Phi = [[1, T], [0, 1]], Qd = q [[T^3/3, T^2/2], [T^2/2, T]]
    F = np.array([[0.0, 1.0], [0.0, 0.0]])
    G = np.array([[0.0], [1.0]])
    q, T = 2.5, 0.5
    Phi, Qd = kf.van_loan(F, G, np.array([[q]]), T)
    np.testing.assert_allclose(Phi, [[1.0, T], [0.0, 1.0]], atol=1e-14)
    np.testing.assert_allclose(Qd, q * np.array([[T**3 / 3, T**2 / 2], [T**2 / 2, T]]), rtol=1e-12)


def test_van_loan_gauss_markov_matches_closed_form():
    beta, q, T = 1.0 / 300.0, 3e-13, 0.5
    Phi, Qd = kf.van_loan(np.array([[-beta]]), np.eye(1), np.array([[q]]), T)
    assert Phi[0, 0] == pytest.approx(np.exp(-beta * T), rel=1e-13)
    assert Qd[0, 0] == pytest.approx(q / (2 * beta) * (1 - np.exp(-2 * beta * T)), rel=1e-10)


def test_expm_matches_scipy_for_large_norms():
    rng = np.random.default_rng(1)
    for scale in (1e-3, 0.3, 5.0, 40.0):
        A = rng.normal(size=(9, 9)) * scale / 3
        ref = scipy.linalg.expm(A)
        np.testing.assert_allclose(kf.expm(A), ref, rtol=1e-11 * max(1.0, scale), atol=1e-12 * np.abs(ref).max())


def test_correct_scalar_analytic():
    x, P, y, S, nis = kf.correct(np.zeros(1), np.array([[4.0]]), np.array([1.0]), np.eye(1), np.eye(1))
    assert x[0] == pytest.approx(0.8)        # K = 4 / 5
    assert P[0, 0] == pytest.approx(0.8)     # (1 - K)^2 4 + K^2 1
    assert S[0, 0] == pytest.approx(5.0)
    assert nis == pytest.approx(0.2)


def test_joseph_equals_standard_form_and_stays_symmetric_pd():
    rng = np.random.default_rng(2)
    n, m = 8, 3
    A = rng.normal(size=(n, n))
    P = A @ A.T + n * np.eye(n)
    H = rng.normal(size=(m, n))
    R = np.diag(rng.uniform(0.5, 2.0, m))
    x = rng.normal(size=n)
    z = rng.normal(size=m)
    x1, P1, y, S, nis = kf.correct(x, P, z, H, R)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    np.testing.assert_allclose(x1, x + K @ (z - H @ x), rtol=1e-10)
    np.testing.assert_allclose(P1, (np.eye(n) - K @ H) @ P, rtol=1e-9, atol=1e-10)
    assert np.array_equal(P1, P1.T)
    assert np.all(np.linalg.eigvalsh(P1) > 0)


def test_predict_propagates_and_symmetrizes():
    Phi = np.array([[1.0, 0.5], [0.0, 1.0]])
    x, P = kf.predict(np.array([1.0, 2.0]), np.eye(2), Phi, 0.1 * np.eye(2))
    np.testing.assert_allclose(x, [2.0, 2.0])
    np.testing.assert_allclose(P, Phi @ Phi.T + 0.1 * np.eye(2))
    assert np.array_equal(P, P.T)


def test_gate_rejects_outlier_and_accepts_inlier():
    thr = kf.chi2_threshold(3, 0.9999)
    P = np.eye(3) * 4.0
    H = np.eye(3)
    R = np.eye(3) * 4.0
    x0 = np.zeros(3)
    xr, Pr, y, S, nis, acc = kf.correct_gated(x0, P, np.array([100.0, 0.0, 0.0]), H, R, thr)
    assert not acc and nis == pytest.approx(100.0**2 / 8.0)
    assert np.array_equal(xr, x0) and np.array_equal(Pr, P)
    xa, Pa, y, S, nis, acc = kf.correct_gated(x0, P, np.array([1.0, -1.0, 2.0]), H, R, thr)
    assert acc and xa[0] == pytest.approx(0.5)


def test_chi2_threshold_matches_scipy_and_known_values():
    assert kf.chi2_threshold(1, 0.9973002039367398) == pytest.approx(9.0, rel=1e-9)  # 3 sigma
    assert kf.chi2_threshold(3, 0.95) == pytest.approx(7.814727903251178)
    tab = kf.chi2_thresholds(0.99, 6)
    assert np.isinf(tab[0])
    np.testing.assert_allclose(tab[1:], scipy.stats.chi2.ppf(0.99, np.arange(1, 7)))
    with pytest.raises(ValueError):
        kf.chi2_threshold(0, 0.9)


def test_nees_of_identity_covariance():
    err = np.array([[1.0, 2.0, 2.0]])
    assert kf.nees(err, np.eye(3)[None])[0] == pytest.approx(9.0)


def test_layouts_declare_blocks():
    assert kf.LAYOUT_KF2[kf.L_N] == 11 and kf.LAYOUT_KF2[kf.L_NATT] == 2 and kf.LAYOUT_KF2[kf.L_POS] == -1
    assert kf.LAYOUT_KF2[kf.L_GYRO] == 5 and kf.LAYOUT_KF2[kf.L_ACCEL] == 8 and kf.KF2_PAPER_N == 8
    assert kf.LAYOUT_EKF15[kf.L_YAW] == 8 and kf.LAYOUT_EKF15[kf.L_ACCEL] == 12
    assert kf.LAYOUT_KF1[kf.L_VEL] == 3 and kf.LAYOUT_KF1[kf.L_ATT] == -1


# --- configuration ----------------------------------------------------------------------
def test_config_from_profile_maps_allan_terms():
    c = FilterConfig.from_profile("table2")
    # Table II gyro Y: Q = 1.517e-5, B = 5.315e-6, K absent; Z: K = 4.892e-7
    assert c.gyro_white_noise_rad_per_sqrt_s[1] == 1.517e-5
    assert c.gyro_rate_random_walk_rad_per_s_per_sqrt_s[1] == 0.0
    beta = 1.0 / c.bias_correlation_time_s
    q = c.gyro_drift_psd()
    assert q[1] == pytest.approx(2 * beta * 5.315e-6**2, rel=1e-12)
    assert q[2] == pytest.approx(2 * beta * 5.556e-6**2 + 4.892e-7**2, rel=1e-12)
    assert q[0] == pytest.approx(5.617e-7**2, rel=1e-6)   # B absent: K only
    np.testing.assert_allclose(c.gyro_arw_psd(), np.array([1.368e-5, 1.517e-5, 1.535e-5]) ** 2)


def test_config_dict_round_trip_and_unknown_key():
    c = FilterConfig.from_profile()
    d = c.to_dict()
    d["filter"]["kf_period_s"] = 0.25
    d["mounting"]["lever_arm_m"] = [0.5, 0.0, -1.0]
    c2 = FilterConfig.from_dict(d)
    assert c2.kf_period_s == 0.25 and c2.to_dict() == d
    with pytest.raises(ValueError, match="filter.kf_perid_s"):
        FilterConfig.from_dict({"filter": {"kf_perid_s": 0.5}})
    with pytest.raises(ValueError, match="noyse"):
        FilterConfig.from_dict({"noyse": {}})
    with pytest.raises(ValueError, match="shape"):
        FilterConfig.from_dict({"noise": {"gyro_quantization_rad": [1.0, 2.0]}})
    with pytest.raises(ValueError):
        FilterConfig.from_dict({"filter": {"gate_probability": 1.5}})


# --- measurement models: finite differences of the nonlinear z -------------------------
LAT, LON, H0_M = 0.6, 0.2, 100.0


def _perturbed_attitude(C, psi):
    # C_ins = (I + [psi x]) C to first order: the exact rotation exp([psi x]) C
    return dcm_from_rotvec(psi) @ C


def test_gps_position_H_matches_finite_difference_with_lever_arm():
    C = dcm_from_euler(0.05, -0.02, 1.1)
    l_b = np.array([1.2, -0.4, -1.5])
    lay = kf.LAYOUT_EKF15
    sig = np.array([2.0, 2.0, 4.0])
    z0, H, R = ms.gps_position_meas(lay, LAT, LON, H0_M, C, l_b, LAT, LON, H0_M, sig)
    np.testing.assert_allclose(z0, C @ l_b, atol=1e-9)
    np.testing.assert_allclose(R, np.diag(sig**2))
    psi = np.array([1e-4, -2e-4, 3e-4])
    z1, _, _ = ms.gps_position_meas(lay, LAT, LON, H0_M, _perturbed_attitude(C, psi), l_b, LAT, LON, H0_M, sig)
    np.testing.assert_allclose(z1 - z0, H[:, 6:9] @ psi, atol=1e-7)  # second order: |psi|^2 |v|
    # a position error of +1 m north: z changes by +1 m north
    dlat = 1.0 / float(meridian_radius(LAT) + H0_M)  # ~ R_N at lat 0.6
    z2, _, _ = ms.gps_position_meas(lay, LAT + dlat, LON, H0_M, C, l_b, LAT, LON, H0_M, sig)
    assert (z2 - z0)[0] == pytest.approx(1.0, rel=1e-6)
    np.testing.assert_array_equal(H[:, 0:3], np.eye(3))


def test_ned_difference_against_pymap3d():
    import pymap3d
    lat2, lon2, h2 = LAT + 2e-6, LON - 3e-6, H0_M + 1.5
    d = ned_difference(lat2, lon2, h2, LAT, LON, H0_M)
    n, e, dd = pymap3d.geodetic2ned(lat2, lon2, h2, LAT, LON, H0_M, deg=False)
    np.testing.assert_allclose(d, [n, e, dd], atol=2e-3)  # atol_m: curvilinear first order


def test_gps_velocity_H_attitude_and_gyro_columns():
    C = dcm_from_euler(0.1, 0.05, -0.7)
    w = np.array([0.1, -0.2, 0.5])
    l_b = np.array([0.8, 0.3, -1.2])
    v = np.array([5.0, -3.0, 0.2])
    lay = kf.LAYOUT_EKF15
    s = np.full(3, 0.1)
    z0, H, _ = ms.gps_velocity_meas(lay, v, C, w, l_b, v, s)
    np.testing.assert_allclose(z0, C @ np.cross(w, l_b), atol=1e-12)
    psi = np.array([2e-4, 1e-4, -3e-4])
    z1, _, _ = ms.gps_velocity_meas(lay, v, _perturbed_attitude(C, psi), w, l_b, v, s)
    np.testing.assert_allclose(z1 - z0, H[:, 6:9] @ psi, atol=1e-7)  # second order: |psi|^2 |v|
    b = np.array([1e-3, -2e-3, 5e-4])  # gyro bias: the measured rate is w + b
    z2, _, _ = ms.gps_velocity_meas(lay, v, C, w + b, l_b, v, s)
    np.testing.assert_allclose(z2 - z0, H[:, 9:12] @ b, atol=1e-12)


def test_nhc_zero_for_forward_motion_and_H_by_finite_difference():
    C_vb = dcm_from_euler(0.0, 0.0, 0.02)     # IMU yawed 0.02 rad in the vehicle
    C_nv = dcm_from_euler(0.01, 0.03, 0.9)
    C_nb = C_nv @ C_vb
    v_n = C_nv @ np.array([12.0, 0.0, 0.0])
    lay = kf.LAYOUT_KF2
    z0, H, R = ms.nhc_meas(lay, v_n, C_nb, C_vb, np.array([0.1, 0.1]))
    np.testing.assert_allclose(z0, 0.0, atol=1e-12)
    dv = np.array([0.05, -0.02, 0.03])
    z1, _, _ = ms.nhc_meas(lay, v_n + dv, C_nb, C_vb, np.array([0.1, 0.1]))
    np.testing.assert_allclose(z1 - z0, H[:, 2:5] @ dv, atol=1e-12)
    psi = np.array([1e-4, -1e-4, 0.0])   # KF2 has Tn, Te only
    z2, _, _ = ms.nhc_meas(lay, v_n, _perturbed_attitude(C_nb, psi), C_vb, np.array([0.1, 0.1]))
    np.testing.assert_allclose(z2 - z0, H[:, 0:2] @ psi[:2], atol=2e-7)  # second order in psi


def test_nhc_at_a_point_off_the_imu():
    """A turning car whose IMU sits 1.4 m ahead of the rear axle: the IMU moves sideways at
    omega_z * 1.4 m, the axle does not; the constraint at the axle point is zero, at the IMU
    it is the IMU's sideways velocity, and the Jacobian is the same."""
    C_vb = np.eye(3)
    C_nb = dcm_from_euler(0.0, 0.0, 0.7)
    w = np.array([0.0, 0.0, 0.4])                      # turning right at 0.4 rad/s
    d = np.array([-1.4, 0.0, 0.0])                     # the axle, from the IMU
    v_b = np.array([10.0, 0.0, 0.0]) - np.cross(w, d)  # the IMU's velocity: axle's + w x r_imu
    v_n = C_nb @ v_b
    lay = kf.LAYOUT_KF2
    z_imu, H0, _ = ms.nhc_meas(lay, v_n, C_nb, C_vb, np.array([0.1, 0.1]))
    np.testing.assert_allclose(z_imu, [0.4 * 1.4, 0.0], atol=1e-12)
    z_pt, H1, _ = ms.nhc_meas(lay, v_n, C_nb, C_vb, np.array([0.1, 0.1]), np.cross(w, d))
    np.testing.assert_allclose(z_pt, 0.0, atol=1e-12)
    np.testing.assert_array_equal(H0, H1)


def test_height_zupt_heading_models():
    z, H, R = ms.height_meas(kf.LAYOUT_KF1, 105.0, 100.0, 1.0)
    assert z[0] == -5.0 and H[0, 2] == 1.0 and R[0, 0] == 1.0
    z, H, R = ms.zupt_meas(kf.LAYOUT_KF2, np.array([0.1, 0.2, 0.3]), 0.02)
    np.testing.assert_array_equal(H[:, 2:5], np.eye(3))
    # course over ground 30 deg; the vehicle heading 31 deg -> +1 deg yaw error
    v = 10.0 * np.array([np.cos(np.radians(30)), np.sin(np.radians(30)), 0.0])
    C = dcm_from_euler(0.0, 0.0, np.radians(31.0))
    z, H, R = ms.cog_heading_meas(kf.LAYOUT_HEADING, C, np.eye(3), v, 0.1)
    assert z[0] == pytest.approx(np.radians(1.0), abs=1e-12)
    assert H[0, 0] == 1.0 and R[0, 0] == pytest.approx((0.1 / 10.0) ** 2)
    # wrap across +-pi
    z, _, _ = ms.heading_meas(kf.LAYOUT_EKF15, np.radians(179.0), np.radians(-179.0), 0.01)
    assert z[0] == pytest.approx(np.radians(-2.0))


def test_python_plugins_return_none_when_not_applicable():
    c = FilterConfig.from_profile()
    nom = ms.Nominal(LAT, LON, H0_M, np.array([1.0, 0.0, 0.0]), quat_from_dcm(np.eye(3)), np.zeros(3))
    assert ms.plugin_gps_velocity(0.0, nom, c, kf.LAYOUT_KF2, np.full(3, np.nan)) is None
    assert ms.plugin_heading(0.0, nom, c, kf.LAYOUT_KF2, gps_vel_n=np.array([10.0, 0, 0])) is None
    assert ms.plugin_heading(0.0, nom, c, kf.LAYOUT_HEADING, gps_vel_n=np.array([1.0, 0, 0])) is None
    assert ms.plugin_zupt(0.0, nom, c, kf.LAYOUT_KF1, at_rest=False) is None
    out = ms.plugin_gps_position(0.0, nom, c, kf.LAYOUT_KF1, (LAT, LON, H0_M, np.full(3, np.nan)))
    np.testing.assert_allclose(out[2], np.diag(c.gps_pos_sigma_m**2))


# --- truncated Taylor discretization ------------------------------------------------------
def test_discretize_series_exact_for_the_double_integrator():
    # F^2 = 0: order 3 is exact (the closed form of the van Loan test above)
    F = np.array([[0.0, 1.0], [0.0, 0.0]])
    G = np.array([[0.0], [1.0]])
    q, T = 2.5, 0.5
    Phi, Qd = kf.discretize_series(F, G, np.array([[q]]), T, 3)
    np.testing.assert_allclose(Phi, [[1.0, T], [0.0, 1.0]], atol=1e-15)
    np.testing.assert_allclose(Qd, q * np.array([[T**3 / 3, T**2 / 2], [T**2 / 2, T]]), rtol=1e-14)
    # order 1 is the Euler form Phi = I + F T, Qd = G Qc G^T T
    Phi1, Qd1 = kf.discretize_series(F, G, np.array([[q]]), T, 1)
    np.testing.assert_allclose(Qd1, [[0.0, 0.0], [0.0, q * T]], atol=1e-15)


def test_discretize_series_gauss_markov_truncation_error_is_the_next_term():
    beta, q, T = 0.2, 3.0, 0.5
    for order in (2, 3, 4):
        Phi, Qd = kf.discretize_series(np.array([[-beta]]), np.eye(1), np.array([[q]]), T, order)
        # exp(-bT) = sum (-bT)^k / k!: the remainder is within one next term
        nxt = (beta * T) ** (order + 1) / scipy.special.factorial(order + 1)
        assert abs(Phi[0, 0] - np.exp(-beta * T)) <= nxt
        exact = q / (2 * beta) * (1 - np.exp(-2 * beta * T))
        nxt_q = q * (2 * beta) ** order * T ** (order + 1) / scipy.special.factorial(order + 1)
        assert abs(Qd[0, 0] - exact) <= nxt_q


@pytest.mark.parametrize("profile", ["table2", "datasheet"])
def test_discretize_series_matches_van_loan_for_the_filter_models(profile):
    """KF2 and EKF15 models at 0.5 s, at the orders the filters use: Phi within 1e-10 of
    the largest element of its row, Qd within 1e-6 (KF2) and 1e-4 (EKF15) of
    sqrt(Qd_ii Qd_jj) (the table in discretize_series' docstring)."""
    from navcore.filters.ekf15_model import EKF15_SERIES_ORDER, error_model_F, noise_input_G
    from navcore.filters.ekf15 import process_noise_psd
    from navcore.filters.parallel_kf_model import KF2_SERIES_ORDER, kf2_model

    c = FilterConfig.from_profile(profile)
    C = dcm_from_euler(0.02, -0.03, 1.0)
    # (with the accelerometer-bias states of the extension driven: every state has noise)
    F2, G2, Q2 = kf2_model(C, -9.81, c.beta_per_s, c.gyro_arw_psd(), c.kf2_velocity_psd(), c.gyro_drift_psd(),
                           c.accel_bias_psd())
    v = np.array([14.0, -14.0, 0.3])
    f_n = C @ np.array([1.0, 0.5, -9.81])
    tau = c.bias_correlation_time_s
    F15 = error_model_F(0.8, 100.0, v, C, f_n, tau, tau)
    G15 = noise_input_G(C)
    Q15 = np.diag(process_noise_psd(c))
    for (F, G, Q, order, tol_q) in ((F2, G2, Q2, KF2_SERIES_ORDER, 1e-6), (F15, G15, Q15, EKF15_SERIES_ORDER, 1e-4)):
        Phi_ref, Qd_ref = kf.van_loan(np.ascontiguousarray(F), np.ascontiguousarray(G), np.ascontiguousarray(Q), 0.5)
        Phi, Qd = kf.discretize_series(F, G, Q, 0.5, order)
        row = np.abs(Phi_ref).max(axis=1, keepdims=True)
        assert np.max(np.abs(Phi - Phi_ref) / row) < 1e-10
        d = np.sqrt(np.outer(np.diag(Qd_ref), np.diag(Qd_ref)))
        assert np.max(np.abs(Qd - Qd_ref) / d) < tol_q
        np.testing.assert_array_equal(Qd, Qd.T)
        # one order less is measurably worse: the order is not larger than needed for
        # nothing (KF2 Qd at order 3: ~1e-6; EKF15 at order 4: the position noise missing)
        Phi_l, Qd_l = kf.discretize_series(F, G, Q, 0.5, order - 1)
        assert np.max(np.abs(Qd_l - Qd_ref) / d) > 10 * np.max(np.abs(Qd - Qd_ref) / d)


def test_correct_equals_the_textbook_joseph_form():
    rng = np.random.default_rng(3)
    n, m = 9, 3
    A = rng.normal(size=(n, n))
    P = A @ A.T + n * np.eye(n)
    H = rng.normal(size=(m, n))
    R = np.diag([0.5, 1.0, 2.0])
    x = rng.normal(size=n)
    z = rng.normal(size=m)
    xn, Pn, y, S, nis = kf.correct(x, P, z, H, R)
    S_ref = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S_ref)
    IKH = np.eye(n) - K @ H
    np.testing.assert_allclose(xn, x + K @ (z - H @ x), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Pn, IKH @ P @ IKH.T + K @ R @ K.T, rtol=1e-11, atol=1e-12)
    assert nis == pytest.approx((z - H @ x) @ np.linalg.solve(S_ref, z - H @ x), rel=1e-12)
    np.testing.assert_allclose(kf.mat_mul(H, P), H @ P, rtol=1e-14)
    np.testing.assert_allclose(kf.mat_mul_t(H, A), H @ A.T, rtol=1e-13)


def test_height_constraint_sigma_grows_with_distance():
    assert ms.height_constraint_sigma(1.0, 0.03, 0.0) == 1.0
    assert ms.height_constraint_sigma(1.0, 0.0, 5000.0) == 1.0
    # 3 % over 400 m: 12 m held grade, with the 1 m start sigma in quadrature
    assert ms.height_constraint_sigma(1.0, 0.03, 400.0) == pytest.approx(np.hypot(1.0, 12.0), rel=1e-14)


def test_config_error_sigmas_from_profile_and_scale_state_switch():
    from navcore.imu.profiles import get_profile

    p = get_profile("datasheet")
    c = FilterConfig.from_profile("datasheet")
    assert c.gyro_scale_sigma_ppm == pytest.approx(np.sqrt(np.mean(p.gyro_scale_ppm**2)))
    assert c.accel_bias_sigma_m_per_s2 == pytest.approx(np.sqrt(np.mean(p.accel_bias_m_per_s2**2)))
    # misalignment sigmas: RMS of the six off-diagonal elements
    off = ~np.eye(3, dtype=bool)
    assert c.accel_misalignment_sigma_rad == pytest.approx(np.sqrt(np.mean(p.accel_misalignment_rad[off] ** 2)))
    assert c.gyro_misalignment_sigma_rad == pytest.approx(np.sqrt(np.mean(p.gyro_misalignment_rad[off] ** 2)))
    assert c.scale_factor_states is False
    d = c.to_dict()
    d["filter"]["scale_factor_states"] = True
    c2 = FilterConfig.from_dict(d)
    assert c2.scale_factor_states is True and c2.to_dict() == d
    with pytest.raises(ValueError, match="scale_factor_states"):
        FilterConfig.from_dict({"filter": {"scale_factor_states": 1.0}})
    with pytest.raises(ValueError, match="height_constraint_grade"):
        FilterConfig.from_dict({"filter": {"height_constraint_grade": -0.1}})
    with pytest.raises(ValueError, match="maneuver_correlation_time_s"):
        FilterConfig.from_dict({"filter": {"maneuver_correlation_time_s": -1.0}})
