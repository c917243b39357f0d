"""The paper's KF1 ∥ KF2 on cases with known answers: the transition matrix against the
paper's printed increment form, a static IMU with a known gyro drift, a constant-velocity
drive with a tilt error, the combined mode's switching times, feed-forward leaving the INS
free-running, position NEES on a simulated drive, and the gate on a 100 m outlier."""

from dataclasses import replace

import numpy as np
import pytest
import scipy.stats

from navcore.engine.engine import run_variant, run_variants
from navcore.ins.earth import lla_to_ned
from navcore.filters.config import FilterConfig
from navcore.filters.kalman import van_loan
from navcore.filters.measurements import ned_difference
from navcore.engine.nav_types import ImuData, MEAS_GPS_POS, MODE_FEEDBACK, MODE_FEEDFORWARD
from navcore.filters.parallel_kf_model import kf2_model
from navcore.ins.rotations import dcm_from_euler
from navcore.sim.simulate import simulate
from test_alignment import LAT, LON, H, static_gps, static_imu

H_N = 1.0 / 64.0
CONFIG = FilterConfig.from_profile("table2")


def _true_increments_imu(s, seed):
    """The simulator's exact increments plus the config's white noise only (no
    deterministic errors): a truth for which tilt errors are observable."""
    rng = np.random.default_rng(seed)
    n = len(s.t_s)
    dth = s.dtheta_true + rng.normal(size=(n, 3)) * CONFIG.gyro_white_noise_rad_per_sqrt_s * np.sqrt(s.dt)
    dv = s.dv_true + rng.normal(size=(n, 3)) * CONFIG.accel_white_noise_m_per_s_per_sqrt_s * np.sqrt(s.dt)
    return ImuData(t_s=s.t_s, dtheta_b=dth, dv_b=dv, dt_s=np.full(n, s.dt))


def _ned_error(nav, s):
    lat0, lon0, h0 = s.truth_lat[0], s.truth_lon[0], s.truth_h[0]
    return lla_to_ned(nav.lat_rad, nav.lon_rad, nav.height_m, lat0, lon0, h0) - lla_to_ned(
        s.truth_lat, s.truth_lon, s.truth_h, lat0, lon0, h0)


@pytest.fixture(scope="module")
def straight():
    return simulate("straight", duration_s=200.0, seed=2, outages=[(100.0, 130.0)])


def test_kf2_transition_matches_the_papers_increment_form():
    C = dcm_from_euler(0.02, -0.01, 0.8)
    g = 9.81
    beta = 1.0 / 300.0
    F, G, Qc = kf2_model(C, -g, beta, np.full(3, 1e-10), np.full(3, 1e-8), np.full(3, 1e-13))
    # the paper's printed A with D_vd = +g h_N (gravity velocity increment)
    A = np.zeros((8, 8))
    A[0, 5:8] = H_N * C[0]
    A[1, 5:8] = H_N * C[1]
    D_vd = g * H_N
    A[2, 1] = -D_vd
    A[3, 0] = D_vd
    A[5:8, 5:8] = -H_N * beta * np.eye(3)
    Phi, Qd = van_loan(F, G, Qc, H_N)
    # the paper's eight states: its A; the three accelerometer-bias states of the extension
    # reach nothing of them (they only feed the velocity) and get no noise
    np.testing.assert_allclose(Phi[:8, :8] - np.eye(8), A, atol=(g * H_N) * H_N)  # O(h_N^2) terms
    assert np.all(Phi[8:, :8] == 0.0) and np.all(Qd[8:, :] == 0.0) and np.all(Qd[:, 8:] == 0.0)
    # and exactly the exponential of F over the interval
    np.testing.assert_allclose(Phi[5, 5], np.exp(-beta * H_N), rtol=1e-14)
    assert np.all(np.linalg.eigvalsh(Qd) > -1e-30) and np.array_equal(Qd, Qd.T)


def test_kf2_accelerometer_bias_extension_drives_the_velocity():
    """Extension of the paper: the residual accelerometer bias A_b enters the velocity error as
    C_nb A_b ([Groves] eq. 14.65) and decays with beta like the gyro drift."""
    C = dcm_from_euler(0.02, -0.01, 0.8)
    beta = 1.0 / 300.0
    F, G, Qc = kf2_model(C, -9.81, beta, np.full(3, 1e-10), np.full(3, 1e-8), np.full(3, 1e-13),
                         np.full(3, 4e-9))
    np.testing.assert_array_equal(F[2:5, 8:11], C)
    np.testing.assert_array_equal(np.diag(F)[8:11], -beta)
    Phi, Qd = van_loan(F, G, Qc, 0.5)
    # a bias held for T moves the velocity by ~C A_b T
    np.testing.assert_allclose(Phi[2:5, 8:11], C * 0.5, rtol=2e-3)
    assert np.all(np.diag(Qd)[8:11] > 0.0)


def test_static_imu_gyro_drift_estimate_converges_to_the_true_bias():
    b_g = np.array([2e-4, -1.5e-4, 1e-4])
    T = 300.0
    imu = static_imu(T, 0.0, 0.0, 0.3, b_g, np.zeros(3), CONFIG, seed=7)
    init = dict(gyro_bias_rad_per_s=np.zeros(3), gyro_bias_sigma_rad_per_s=5e-4,
                roll=0.0, pitch=0.0, yaw=0.3, lat=LAT, lon=LON, h=H)
    r = run_variant("feedback", imu, static_gps(T, 8), CONFIG, initial=init)
    est = r.filt.ins_error[-1, 9:12]
    sig = r.filt.ins_error_sigma[-1, 9:12]
    # x and y drifts tilt the platform and are observed through the velocity; the z drift
    # is not observable by KF2 at level (no yaw state, no heading aiding at rest)
    np.testing.assert_allclose(est[:2], b_g[:2], atol=5e-6)
    assert np.all(np.abs(est[:2] - b_g[:2]) < 4 * sig[:2])
    assert np.max(np.abs(np.degrees(r.nav.euler_rad[-1, :2]))) < 0.02
    assert np.max(np.abs(r.nav.vel_n[-1])) < 0.01


def test_constant_velocity_drive_estimates_an_initial_tilt(straight):
    s = straight
    imu = _true_increments_imu(s, seed=11)
    err0 = np.radians([0.5, -0.4])
    init = dict(roll=s.truth_roll[0] + err0[0], pitch=s.truth_pitch[0] + err0[1],
                gyro_bias_rad_per_s=np.zeros(3), tilt_sigma_rad=np.radians(1.0))
    r = run_variant("feedback", imu, s.gps_data(), CONFIG, initial=init)
    rp_err = r.nav.euler_rad[:, :2] - np.c_[s.truth_roll, s.truth_pitch]
    t = r.nav.t_s
    np.testing.assert_allclose(rp_err[0], err0, atol=1e-9)
    late = (t > 60.0) & (t < 100.0)
    assert np.max(np.abs(rp_err[late])) < np.radians(0.02)
    # the filter's own 1-sigma roll/pitch shrinks from the initial 1 deg to below 0.05 deg
    assert np.all(r.nav.sigma_euler_rad[late, :2] < np.radians(0.05))


def test_combined_switches_exactly_at_outage_start_and_end(straight):
    s = straight
    r = run_variant("combined", s.imu_data(), s.gps_data(), CONFIG)
    sw = [(e.t_s, e.message) for e in r.events if e.kind == "mode_switch"]
    # last fix at 99 s; the outage is declared once no fix came for more than 1.5 s, i.e.
    # at the first 0.5 s epoch after 100.5 s; feedback again at the first fix (130 s)
    assert sw == [(101.0, "mode -> feed-forward"), (130.0, "mode -> feedback")]
    kinds = [e.kind for e in r.events]
    assert kinds.count("outage_start") == 1 and kinds.count("outage_end") == 1
    t = r.nav.t_s
    ff = r.nav.mode == MODE_FEEDFORWARD
    assert np.all(ff[(t > 101.0) & (t < 130.0)])
    assert not np.any(ff[(t < 101.0 - 1e-9) | (t >= 130.0)])
    fm = r.filt.mode
    assert np.all(fm[r.filt.t_s < 101.0 - 1e-9] == MODE_FEEDBACK)


def test_feedforward_leaves_the_ins_untouched(straight):
    s = straight
    res = run_variants(["ins_only", "feedforward"], s.imu_data(), s.gps_data(), CONFIG)
    ins, ff = res["ins_only"], res["feedforward"]
    assert np.all(ff.nav.mode == MODE_FEEDFORWARD)
    # at each filter epoch: output = INS - KF1 estimate, and the INS is ins_only's
    rows = np.searchsorted(ff.nav.t_s, ff.filt.t_s)
    d = np.array([ned_difference(ins.nav.lat_rad[i], ins.nav.lon_rad[i], ins.nav.height_m[i],
                                 ff.nav.lat_rad[i], ff.nav.lon_rad[i], ff.nav.height_m[i]) for i in rows])
    np.testing.assert_allclose(d, ff.filt.kf1_x[:, 0:3], atol=1e-6)  # atol_m
    np.testing.assert_allclose(ff.nav.vel_n[rows] + ff.filt.kf1_x[:, 3:6], ins.nav.vel_n[rows], atol=1e-9)
    # and the estimates are not zero: the filter did work
    assert np.max(np.abs(ff.filt.kf1_x[:, 0:3])) > 1.0


def test_position_nees_of_the_combined_filter_is_consistent():
    s = simulate("straight", duration_s=300.0, seed=4, outages=[])
    r = run_variant("combined", s.imu_data(), s.gps_data(), CONFIG)
    e = _ned_error(r.nav, s)
    t = r.nav.t_s
    sel = (t > 30.0) & (np.arange(len(t)) % 32 == 0)
    sig = r.nav.sigma_pos_ned_m[sel, :2]
    nees = np.sum((e[sel, :2] / sig) ** 2, axis=1)
    # time-correlated errors: count one independent sample per GPS correlation time
    k_eff = (t[sel][-1] - t[sel][0]) / CONFIG.gps_error_correlation_time_s
    lo, hi = scipy.stats.chi2.ppf([0.005, 0.995], 2 * k_eff) / k_eff
    assert lo < nees.mean() < hi, (lo, nees.mean(), hi)
    assert np.all(np.isfinite(r.nav.lat_rad)) and np.all(sig > 0)


def test_gate_rejects_a_100_m_outlier(straight):
    s = straight
    gps = s.gps_data()
    k = int(np.searchsorted(gps.t_s, 60.0))
    lat = gps.lat_rad.copy()
    lat[k] += 100.0 / 6.36e6   # 100 m north
    bad = replace(gps, lat_rad=lat)
    r = run_variant("combined", s.imu_data(), bad, CONFIG)
    inn = r.innovations
    pos = inn.kind == MEAS_GPS_POS
    hit = pos & np.isclose(inn.t_s, gps.t_s[k])
    assert hit.sum() == 1 and not inn.accepted[hit][0] and inn.nis[hit][0] > 1e3
    assert np.all(inn.accepted[pos & ~hit])
    assert r.alignment["n_fixes_rejected"] == 1
    assert [e.t_s for e in r.events if e.kind == "fix_rejected"] == [gps.t_s[k]]
    e = _ned_error(r.nav, s)
    near = (r.nav.t_s > 55.0) & (r.nav.t_s < 70.0)
    assert np.max(np.hypot(e[near, 0], e[near, 1])) < 5.0


def test_zero_angular_rate_update_holds_the_heading_at_rest():
    """The paper's laboratory case (Figs. 8-9): an IMU at rest with an uncalibrated vertical
    gyro bias and no GPS. The free INS drifts in heading by ``b_z t`` (the analytic drift);
    with the KF (ZUPT + ZARU at the detected rest) the drift states estimate the bias and
    hold the heading."""
    from navcore.engine.nav_types import MEAS_ZARU

    sim = simulate("static", duration_s=300.0, seed=0)
    bg = np.array([3.0e-5, -2.0e-5, 1.0e-4])  # rad/s (b_z = 20.6 deg/h)
    n = sim.n_samples
    imu = ImuData(sim.t_s, sim.dtheta_true + bg * sim.dt, sim.dv_true.copy(), np.full(n, sim.dt))
    cfg = FilterConfig.from_profile("table2")
    ini = dict(lat=float(sim.truth_lat[0]), lon=float(sim.truth_lon[0]), h=float(sim.truth_h[0]),
               yaw=float(sim.truth_yaw[0]), v_n=np.zeros(3), gyro_bias_rad_per_s=np.zeros(3),
               gyro_bias_sigma_rad_per_s=np.full(3, 2.0e-4))
    res = run_variants(["ins_only", "feedback"], imu, None, cfg, initial=ini)
    drift = bg[2] * sim.duration_s  # 0.03 rad = 1.7 deg
    yaw_free = res["ins_only"].nav.euler_rad[-1, 2] - sim.truth_yaw[-1]
    yaw_kf = res["feedback"].nav.euler_rad[-1, 2] - sim.truth_yaw[-1]
    assert abs(yaw_free - drift) < 0.05 * drift
    assert abs(yaw_kf) < 0.03 * drift
    inn = res["feedback"].innovations
    zaru = inn.kind == MEAS_ZARU
    assert zaru.sum() > 0.9 * sim.duration_s / cfg.kf_period_s - 10 and inn.accepted[zaru].all()
    # the estimated gyro bias (compensation + drift state) at the end
    np.testing.assert_allclose(res["feedback"].filt.ins_error[-1, 9:12], bg, atol=2e-6)


def test_kf2_velocity_states_stay_consistent_over_hours():
    """Two hours with GPS vertical velocity: the feedback reset must not let KF2's velocity
    states drift away from the INS velocity error (the GPS velocity NIS stays near its 3 dof
    and good fixes are not rejected). Shifting KF2's velocity by KF1's estimate at each reset
    made the NIS grow to ~8 and rejected 2 % of the fixes."""
    from navcore.engine.nav_types import GpsData, MEAS_GPS_VEL

    s = simulate("long-drive", duration_s=7200.0, seed=5)
    g = s.gps_data()
    m = s.gps_fix_quality > 0
    g = GpsData(g.t_s, g.lat_rad, g.lon_rad, g.height_m, s.gps_vel_n[m], g.sigma_pos_ned_m, g.sigma_vel_ned_m_per_s)
    r = run_variants(["feedback"], s.imu_data(), g, FilterConfig.from_profile("table2"))["feedback"]
    inn = r.innovations
    k = inn.kind == 1  # MEAS_GPS_VEL
    assert MEAS_GPS_VEL == 1
    late = inn.t_s[k] > 3600.0
    assert inn.nis[k][late].mean() < 5.0
    assert abs(inn.z[k, 2][late].mean()) < 0.05
    assert r.alignment["n_fixes_rejected"] < 0.005 * m.sum()


def test_constrained_outage_nhc_white_equivalent():
    """combined_constrained in a 100 s outage: the NHC is applied with the white-equivalent
    sigma of its correlated violations (every NHC innovation sigma sqrt(S) >= that sigma;
    with the raw 0.1 m/s it falls below)."""
    from navcore.engine.engine import run_variants
    from navcore.filters.config import FilterConfig
    from navcore.filters.measurements import nhc_white_equivalent_sigma
    from navcore.engine.nav_types import MEAS_NHC
    from navcore.sim.simulate import simulate

    a, b = 100.0, 200.0
    sim = simulate("long-drive", duration_s=260.0, seed=3, outages=[(a, b)])
    cfg = FilterConfig.from_profile("table2")
    r = run_variants(["combined_constrained"], sim.imu_data(), sim.gps_data(), cfg)["combined_constrained"]
    we = nhc_white_equivalent_sigma(cfg)
    assert np.all(we > 2.5 * np.asarray(cfg.nhc_sigma_m_per_s))  # 2.8x at the defaults
    inn = r.innovations
    m = inn.kind == MEAS_NHC
    assert m.sum() > 100
    assert np.all(inn.sigma[m, :2] >= we * (1.0 - 1e-9))


def test_kf2_accelerometer_bias_states_estimate_a_known_bias():
    """The extension of the paper on the simulated drive with a horizontal accelerometer bias
    added: KF2's accelerometer-bias states find it (the paper's KF2 has none and reports
    none beyond the levelling's vertical one)."""
    from navcore.engine.nav_types import ImuData

    s = simulate("paper-drive", duration_s=600.0, seed=0)
    imu = s.imu_data()
    ba = np.array([0.05, -0.04, 0.0])
    imu = ImuData(imu.t_s, imu.dtheta_b, np.asarray(imu.dv_b) + ba * np.asarray(imu.dt_s)[:, None], imu.dt_s)
    cfg = CONFIG.replace(accel_bias_sigma_m_per_s2=0.1)
    est = {}
    for on in (False, True):
        r = run_variant("feedback", imu, s.gps_data(), cfg.replace(kf2_accel_bias_states=on))
        est[on] = r.filt.ins_error[-1, 12:15]
    np.testing.assert_allclose(est[True][:2], ba[:2], rtol=0.25)
    assert np.all(np.abs(est[False][:2]) < 0.01)
