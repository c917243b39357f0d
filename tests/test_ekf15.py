"""navcore.filters.ekf15: known-answer cases and a fixed-seed consistency test."""

import numpy as np
import pytest
from scipy.stats import chi2

from navcore.ins.earth import gravity_n, omega_ie_n
from navcore.filters.ekf15_model import error_model_F
from navcore.filters.ekf15 import run_ekf15_full
from navcore.filters.config import FilterConfig
from navcore.metrics import TruthTrack, evaluate_nav, interpolate_truth, nees_diag, position_error_ned
from navcore.engine.nav_types import GpsData, ImuData, Mounting
from navcore.ins.rotations import dcm_from_euler, skew
from navcore.sim.simulate import simulate

LAT = np.deg2rad(45.0)
atol_rad = 1e-12


def _truth(sim):
    return TruthTrack(sim.truth_t_s, sim.truth_lat, sim.truth_lon, sim.truth_h, sim.truth_vel_n,
                      np.column_stack([sim.truth_roll, sim.truth_pitch, sim.truth_yaw]))


def test_F_blocks_analytic():
    """Tilt-to-velocity is -[f x], bias couplings are C_nb, Earth-rate attitude coupling
    -[omega_ie x] at rest, and the vertical channel has +2g/R (unstable)."""
    C = dcm_from_euler(0.1, -0.2, 0.7)
    f_n = np.array([0.3, -0.1, -9.8])
    F = error_model_F(LAT, 100.0, np.zeros(3), C, f_n, 300.0, 600.0)
    np.testing.assert_allclose(F[3:6, 6:9], -skew(f_n), atol=atol_rad)
    np.testing.assert_allclose(F[3:6, 12:15], C, atol=atol_rad)
    np.testing.assert_allclose(F[6:9, 9:12], C, atol=atol_rad)
    np.testing.assert_allclose(F[6:9, 6:9], -skew(omega_ie_n(LAT)), atol=atol_rad)
    np.testing.assert_allclose(F[0:3, 3:6], np.eye(3), atol=atol_rad)
    assert F[5, 2] == pytest.approx(2 * gravity_n(LAT, 100.0)[2] / 6.37e6, rel=3e-3)
    np.testing.assert_allclose(np.diag(F)[9:12], -1 / 300.0)
    np.testing.assert_allclose(np.diag(F)[12:15], -1 / 600.0)


def _static_case(duration_s=300.0):
    """Error-free increments of an IMU at rest (Earth rate + gravity), 64 Hz."""
    sim = simulate("static", duration_s=duration_s, seed=0)
    return sim


def test_static_imu_known_biases_converge():
    sim = _static_case()
    bg = np.array([1.0e-4, -2.0e-4, 0.5e-4])  # rad/s
    ba = np.array([0.0, 0.0, 0.02])  # m/s^2 (horizontal ones are tilt at rest)
    n = sim.n_samples
    imu = ImuData(sim.t_s, sim.dtheta_true + bg * sim.dt, sim.dv_true + ba * sim.dt, np.full(n, sim.dt))
    # GPS position at the true (fixed) point every second, no noise
    tg = np.arange(1.0, sim.duration_s + 0.5, 1.0)
    m = tg.size
    gps = GpsData(tg, np.full(m, sim.truth_lat[0]), np.full(m, sim.truth_lon[0]),
                  np.full(m, sim.truth_h[0]), np.zeros((m, 3)), np.full((m, 3), 0.5),
                  np.full((m, 3), 0.05))
    cfg = FilterConfig.from_profile("table2")
    ini = dict(lat=sim.truth_lat[0], lon=sim.truth_lon[0], h=sim.truth_h[0], v_n=np.zeros(3),
               q_nb=sim.truth_q_nb[0], heading_known=True, heading_sigma_rad=np.deg2rad(0.5))
    run = run_ekf15_full(imu, gps, cfg, Mounting(), ini, at_rest=np.ones(n, bool),
                         gps_pos_correlation_s=0.0)
    b_est = run.bias[-1]
    sig = np.sqrt(np.diagonal(run.P_plus[-1]))[9:15]
    # horizontal gyro biases and the vertical accelerometer bias are observable at rest
    for i, truth, tol in ((0, bg[0], 3e-6), (1, bg[1], 3e-6), (5, ba[2], 2e-4)):
        est = b_est[i]
        assert abs(est - truth) < tol, (i, est, truth)
        assert abs(est - truth) < 3 * sig[i] + 1e-7
    # level: with no horizontal accelerometer bias the tilt stays within 0.03 deg
    e = run.nav.euler_rad[-1] - np.array([sim.truth_roll[-1], sim.truth_pitch[-1], sim.truth_yaw[-1]])
    assert np.all(np.abs(e[:2]) < 5e-4)
    # ZUPT keeps the velocity at zero
    assert np.max(np.abs(run.nav.vel_n[-64:])) < 1e-3


def test_constant_velocity_tilt_error_is_removed():
    """Straight drive at constant speed, error-free increments, 1 deg initial roll error and
    0.5 deg pitch error: GPS velocity makes the tilt observable (dv' = -[f x] psi)."""
    sim = simulate("straight", duration_s=120.0, seed=1)
    n = sim.n_samples
    imu = ImuData(sim.t_s, sim.dtheta_true, sim.dv_true, np.full(n, sim.dt))
    cfg = FilterConfig.from_profile("table2")
    ini = dict(lat=sim.truth_lat[0], lon=sim.truth_lon[0], h=sim.truth_h[0], v_n=np.zeros(3),
               roll=sim.truth_roll[0] + np.deg2rad(1.0), pitch=sim.truth_pitch[0] - np.deg2rad(0.5),
               yaw=sim.truth_yaw[0], heading_known=True, heading_sigma_rad=np.deg2rad(1.0),
               sigmas={"att_rad": np.deg2rad([2.0, 2.0, 1.0])})
    run = run_ekf15_full(imu, sim.gps_data(), cfg, Mounting(), ini, at_rest=sim.truth_speed[1:] < 1e-6)
    tr = interpolate_truth(_truth(sim), run.nav.t_s)
    de = np.rad2deg(run.nav.euler_rad - tr.euler_rad)
    last = slice(-64 * 20, None)  # last 20 s, cruising
    assert np.max(np.abs(de[last, 0])) < 0.05
    assert np.max(np.abs(de[last, 1])) < 0.05
    # the initial error was there and the filter knew it was uncertain
    assert abs(de[0, 0]) == pytest.approx(1.0, abs=1e-6)
    assert np.all(np.abs(de[last, :2]) < 3 * np.rad2deg(run.nav.sigma_euler_rad[last, :2]) + 1e-3)


@pytest.fixture(scope="module")
def drive_run():
    sim = simulate("paper-drive", seed=3, imu_profile="table2")
    cfg = FilterConfig.from_profile("table2")
    ini = dict(lat=sim.gps_lat[0], lon=sim.gps_lon[0], h=sim.gps_h[0], v_n=np.zeros(3),
               roll=sim.truth_roll[0] + np.deg2rad(0.3), pitch=sim.truth_pitch[0] - np.deg2rad(0.3),
               yaw=sim.truth_yaw[0] + np.deg2rad(1.0), heading_known=True,
               heading_sigma_rad=np.deg2rad(2.0))
    rest = sim.truth_speed[1:] < 1e-6
    run = run_ekf15_full(sim.imu_data(), sim.gps_data(), cfg, Mounting(), ini, at_rest=rest,
                         use_constraints=False)
    return sim, run


def test_fixed_seed_consistency_on_simulated_drive(drive_run):
    sim, run = drive_run
    tr = _truth(sim)
    m = evaluate_nav(run.nav, tr, sim.outages)
    assert m.within_3sigma >= 0.9
    trs = interpolate_truth(tr, run.nav.t_s)
    e = position_error_ned(run.nav.lat_rad, run.nav.lon_rad, run.nav.height_m, trs)
    idx = np.arange(0, len(e), 640)  # every 10 s
    # the errors are correlated over the GPS error correlation time (60 s, the config's
    # gps_error_correlation_time_s): the mean of the 10 s samples has the spread of about
    # one independent sample per 60 s
    k = idx.size * 10.0 / FilterConfig.from_profile("table2").gps_error_correlation_time_s
    lo, hi = chi2.ppf(0.005, 2 * k) / k, chi2.ppf(0.995, 2 * k) / k
    nees_v = np.mean(nees_diag((run.nav.vel_n - trs.vel_n)[idx, :2],
                               run.nav.sigma_vel_ned_m_per_s[idx, :2]))
    assert lo < nees_v < hi, (nees_v, lo, hi)
    nees_p = np.mean(nees_diag(e[idx, :2], run.nav.sigma_pos_ned_m[idx, :2]))
    assert nees_p < hi  # not overconfident (GPS errors are correlated: R is inflated)
    # innovation gate: NIS of accepted GPS velocity updates averages about its dof (2)
    inn = run.innovations
    sel = (inn.kind == 1) & inn.accepted
    assert 1.0 < np.mean(inn.nis[sel]) < 3.0
    # roll and pitch under 0.5 deg RMS with the table2 profile
    assert np.rad2deg(m.roll_rms_rad) < 0.5 and np.rad2deg(m.pitch_rms_rad) < 0.5


def test_events_and_outage_flags(drive_run):
    sim, run = drive_run
    kinds = [e.kind for e in run.events]
    assert "outage_start" in kinds and "outage_end" in kinds and "zupt_start" in kinds
    t_start = [e.t_s for e in run.events if e.kind == "outage_start"][0]
    t_end = [e.t_s for e in run.events if e.kind == "outage_end"][0]
    # simulated outage: no fix for 650 <= t < 750 s; last fix 649 s, first back 750 s
    assert t_start == pytest.approx(649.0) and t_end == pytest.approx(750.0)
    # no GPS update inside the outage
    inn = run.innovations
    assert not np.any((inn.kind == 0) & (inn.t_s > 649.5) & (inn.t_s < 749.5))


@pytest.fixture(scope="module")
def scale_runs():
    """The paper drive with error-free increments and known scale factors (gyro z
    +5000 ppm, accel x +4000, y -3000 ppm), GPS as simulated; the EKF with and without the
    scale-factor states."""
    sim = simulate("paper-drive", seed=0)
    n = sim.n_samples
    sg = np.array([0.0, 0.0, 5000e-6])
    sa = np.array([4000e-6, -3000e-6, 0.0])
    imu = ImuData(sim.t_s, sim.dtheta_true * (1.0 + sg), sim.dv_true * (1.0 + sa), np.full(n, sim.dt))
    ini = dict(lat=sim.gps_lat[0], lon=sim.gps_lon[0], h=sim.gps_h[0], v_n=np.zeros(3),
               q_nb=sim.truth_q_nb[0], heading_known=True, heading_sigma_rad=np.deg2rad(0.5))
    rest = sim.truth_speed[1:] < 1e-6
    out = {}
    for states in (False, True):
        cfg = FilterConfig.from_profile("table2", scale_factor_states=states,
                                        gyro_scale_sigma_ppm=5000.0, accel_scale_sigma_ppm=5000.0)
        out[states] = run_ekf15_full(imu, sim.gps_data(), cfg, Mounting(), ini, at_rest=rest)
    return sim, sg, sa, out


def test_scale_factor_states_recover_an_injected_scale_factor(scale_runs):
    sim, sg, sa, out = scale_runs
    run = out[True]
    assert run.P_plus.shape[1:] == (21, 21)
    est = run.bias[-1, 6:12]
    sig = np.sqrt(np.diagonal(run.P_plus[-1]))[15:21]
    truth = np.concatenate([sg, sa])
    # consistent: every scale-factor error within 3 sigma
    assert np.all(np.abs(est - truth) < 3.0 * sig), (est * 1e6, sig * 1e6)
    # the yaw-axis gyro scale (observable in the turns) recovered to within 30 % of its
    # size, the forward accelerometer scale (observable in the accelerations) to 60 %
    assert abs(est[2] - sg[2]) < 0.3 * sg[2]
    assert abs(est[3] - sa[0]) < 0.6 * sa[0]
    # without the states the 15-state run keeps zero scale estimates
    assert np.all(out[False].bias[-1, 6:12] == 0.0) and out[False].P_plus.shape[1:] == (15, 15)


def test_scale_factor_states_reduce_the_heading_error(scale_runs):
    sim, sg, sa, out = scale_runs
    tr = _truth(sim)
    h = {k: evaluate_nav(r.nav, tr, sim.outages, t_start_s=60.0).heading_rms_rad for k, r in out.items()}
    assert h[True] < 0.8 * h[False], {k: np.rad2deg(v) for k, v in h.items()}


def test_gps_reacquired_after_consecutive_rejections():
    """A 300 m north jump of every GPS fix from 60 s on (as after an outage whose error grew
    beyond the model): the first GATE_RECOVERY_FIXES - 1 fixes are rejected, the next
    inflates the covariance and is taken, and the solution follows the GPS."""
    from navcore.filters.kalman import GATE_RECOVERY_FIXES
    from navcore.ins.earth import meridian_radius

    sim = simulate("straight", duration_s=120.0, seed=2)
    g = sim.gps_data()
    lat = np.array(g.lat_rad)
    jump = g.t_s >= 60.0
    lat[jump] += 300.0 / (meridian_radius(lat[jump]) + g.height_m[jump])
    gps = GpsData(g.t_s, lat, g.lon_rad, g.height_m, g.vel_n, g.sigma_pos_ned_m, g.sigma_vel_ned_m_per_s)
    cfg = FilterConfig.from_profile("table2")
    ini = dict(lat=g.lat_rad[0], lon=g.lon_rad[0], h=g.height_m[0], v_n=sim.truth_vel_n[0],
               q_nb=sim.truth_q_nb[0], heading_known=True, heading_sigma_rad=np.deg2rad(0.5))
    run = run_ekf15_full(sim.imu_data(), gps, cfg, Mounting(), ini)
    rej = [e.t_s for e in run.events if e.kind == "fix_rejected"]
    resets = [e.t_s for e in run.events if e.kind == "filter_reset"]
    assert rej[: GATE_RECOVERY_FIXES - 1] == pytest.approx([60.0 + i for i in range(GATE_RECOVERY_FIXES - 1)])
    assert resets and resets[0] == pytest.approx(60.0 + GATE_RECOVERY_FIXES - 1)
    tr = _truth(sim)
    trs = interpolate_truth(tr, run.nav.t_s[-1:])
    e = position_error_ned(run.nav.lat_rad[-1:], run.nav.lon_rad[-1:], run.nav.height_m[-1:], trs)[0]
    assert abs(e[0] - 300.0) < 5.0, e


def test_zaru_holds_heading_at_rest():
    """Static IMU, error-free increments plus a constant gyro bias, no GPS, heading known:
    with ZUPT only the vertical gyro bias is unobservable and the yaw drifts by ``b_z t``
    (the analytic drift of the unaided heading); the zero angular rate update estimates the
    bias and holds the heading."""
    from navcore.filters.ekf15_model import IG
    from navcore.engine.nav_types import MEAS_ZUPT

    sim = _static_case(300.0)
    bg = np.array([3.0e-5, -2.0e-5, 1.0e-4])  # rad/s (b_z = 20.6 deg/h)
    n = sim.n_samples
    imu = ImuData(sim.t_s, sim.dtheta_true + bg * sim.dt, sim.dv_true.copy(), np.full(n, sim.dt))
    cfg = FilterConfig.from_profile("table2")
    ini = dict(lat=sim.truth_lat[0], lon=sim.truth_lon[0], h=sim.truth_h[0], v_n=np.zeros(3),
               q_nb=sim.truth_q_nb[0], heading_known=True, heading_sigma_rad=np.deg2rad(0.5),
               sigmas={"gyro_bias_rad_per_s": np.full(3, 2.0e-4)})
    yaw_err = {}
    for zaru in (False, True):
        run = run_ekf15_full(imu, None, cfg, Mounting(), ini, at_rest=np.ones(n, bool), use_zaru=zaru)
        assert np.all(run.innovations.accepted[run.innovations.kind == MEAS_ZUPT])
        yaw_err[zaru] = run.nav.euler_rad[-1, 2] - sim.truth_yaw[-1]
        if zaru:
            b_est = run.bias[-1, 0:3]
            sig = np.sqrt(np.diagonal(run.P_plus[-1])[IG:IG + 3])
            np.testing.assert_allclose(b_est, bg, atol=5e-7)
            assert np.all(np.abs(b_est - bg) < 3 * sig)
            # yaw error within the filter's 3-sigma
            assert abs(yaw_err[zaru]) < 3 * run.nav.sigma_euler_rad[-1, 2]
    drift = bg[2] * sim.duration_s  # 0.03 rad = 1.7 deg
    assert abs(yaw_err[False]) > 0.5 * drift
    assert abs(yaw_err[True]) < 0.02 * drift  # < 0.035 deg


def test_no_zupt_while_the_ins_moves():
    """A rest detector fooled by a cruise (at_rest everywhere) inside a GPS outage: the EKF
    offers no ZUPT while the INS velocity says the vehicle moves, and does at the initial
    rest; the cruise keeps its speed."""
    from navcore.filters.ekf15_model import EPOCH_ZUPT
    from navcore.engine.nav_types import MEAS_ZUPT

    sim = simulate("straight", duration_s=120.0, seed=2)
    cfg = FilterConfig.from_profile("table2")
    gps = sim.gps_data()
    keep = gps.t_s < 45.0  # outage from 45 s: cruise at 15 m/s, then the stop at 105-120 s
    import dataclasses as dc

    gps = dc.replace(gps, **{f.name: getattr(gps, f.name)[keep] for f in dc.fields(gps)})
    ini = dict(lat=sim.truth_lat[0], lon=sim.truth_lon[0], h=sim.truth_h[0], v_n=np.zeros(3),
               roll=sim.truth_roll[0], pitch=sim.truth_pitch[0], yaw=sim.truth_yaw[0], heading_known=True,
               heading_sigma_rad=np.deg2rad(1.0))
    n = sim.n_samples
    run = run_ekf15_full(sim.imu_data(), gps, cfg, Mounting(), ini, at_rest=np.ones(n, bool))
    inn = run.innovations
    tz = inn.t_s[inn.kind == MEAS_ZUPT]
    speed_at = np.interp(tz, sim.truth_t_s, sim.truth_speed)
    assert np.sum(tz < 10.0) >= 15  # the initial rest: ZUPTs
    assert np.all(speed_at < 0.5), speed_at.max()  # none while moving
    moving = np.interp(run.epoch_t_s, sim.truth_t_s, sim.truth_speed) > 0.5
    assert not np.any(run.epoch_flags[moving] & EPOCH_ZUPT)
    # the cruise inside the outage keeps its speed (a ZUPT would have zeroed it)
    m = (run.nav.t_s > 50.0) & (run.nav.t_s < 100.0)
    v_err = np.linalg.norm(run.nav.vel_n[m] - np.array([np.interp(run.nav.t_s[m], sim.truth_t_s, sim.truth_vel_n[:, i])
                                                         for i in range(3)]).T, axis=1)
    assert v_err.max() < 0.5


def test_no_zupt_when_the_velocity_sigma_is_large():
    """The motion test has no power when the velocity sigma is large (late in a GPS
    outage): a cruise at 15 m/s with a 10 m/s velocity sigma is "consistent" with rest at
    1.5 sigma. With a rest detector fooled by the cruise and no GPS, the EKF takes no ZUPT
    while the INS shows the cruise speed, keeps the speed, and takes ZUPTs at the final
    stop (INS speed below navcore.filters.measurements.ZUPT_INS_SPEED_M_PER_S)."""
    from navcore.filters.ekf15_model import EPOCH_ZUPT, ZUPT_MOTION_PROBABILITY
    from navcore.filters.measurements import ZUPT_INS_SPEED_M_PER_S

    sim = simulate("straight", duration_s=140.0, seed=2)  # cruise 15 m/s 25-115 s, stop 130 s
    # the cruise threshold of the discrimination test out of the way: this case is about
    # the INS speed bound (see test_no_zupt_when_the_ins_velocity_drifted_to_zero)
    cfg = FilterConfig.from_profile("table2", heading_speed_threshold_m_per_s=1e6)
    # error-free increments: the INS keeps the true speed, so the final stop shows as one
    i0 = int(np.searchsorted(sim.t_s, 40.0))
    imu = ImuData(sim.t_s[i0:], sim.dtheta_true[i0:], sim.dv_true[i0:], np.full(sim.n_samples - i0, sim.dt))
    t_init = imu.t_s[0] - imu.dt_s[0]
    tr = interpolate_truth(_truth(sim), np.array([t_init]))
    v_sig = 10.0
    # the premise: the old test alone (NIS of the INS velocity against rest) passes
    nis = 15.0**2 / (v_sig**2 + cfg.zupt_sigma_m_per_s**2)
    assert nis < chi2.ppf(ZUPT_MOTION_PROBABILITY, 2)
    ini = dict(lat=tr.lat_rad[0], lon=tr.lon_rad[0], h=tr.height_m[0], v_n=tr.vel_n[0],
               roll=tr.euler_rad[0, 0], pitch=tr.euler_rad[0, 1], yaw=tr.euler_rad[0, 2],
               heading_known=True, heading_sigma_rad=np.deg2rad(1.0))
    # the detector fooled by the cruise (a quiet IMU), not by the braking
    spd = np.interp(imu.t_s, sim.truth_t_s, sim.truth_speed)
    quiet = np.abs(np.gradient(spd, imu.t_s)) < 1e-3
    run = run_ekf15_full(imu, None, cfg, Mounting(), ini, at_rest=quiet,
                         initial_sigmas={"vel_m_per_s": np.full(3, v_sig)})
    speed = np.interp(run.epoch_t_s, sim.truth_t_s, sim.truth_speed)
    zupt = (run.epoch_flags & EPOCH_ZUPT) != 0
    assert not np.any(zupt & (speed > ZUPT_INS_SPEED_M_PER_S))
    assert np.sum(zupt & (run.epoch_t_s > 131.0)) >= 10  # the final rest: ZUPTs
    m = (run.nav.t_s > 45.0) & (run.nav.t_s < 110.0)
    v_true = np.array([np.interp(run.nav.t_s[m], sim.truth_t_s, sim.truth_vel_n[:, i]) for i in range(3)]).T
    assert np.linalg.norm(run.nav.vel_n[m] - v_true, axis=1).max() < 0.5


def test_sensor_error_noise_analytic():
    """Scale / misalignment noise: a yaw rate w about body z with C_nb = I gives attitude
    PSDs diag(sm^2 w^2, sm^2 w^2, ss^2 w^2) T; a forward specific force a gives velocity
    PSDs diag(ss^2 a^2, sm^2 a^2, sm^2 a^2) T; rotated by C_nb, C Q C^T; zero at rest."""
    from navcore.filters.ekf15_model import sensor_error_noise

    ss_g, sm_g, ss_a, sm_a, T = 5e-3, 3e-3, 4e-3, 2e-3, 10.0
    sig = np.array([ss_g, sm_g, ss_a, sm_a])
    w, a = 0.2, 1.5
    Qa, Qv = sensor_error_noise(np.eye(3), np.array([0.0, 0.0, w]), np.array([a, 0.0, 0.0]), sig, T)
    np.testing.assert_allclose(Qa, np.diag([sm_g**2, sm_g**2, ss_g**2]) * w * w * T, rtol=1e-14)
    np.testing.assert_allclose(Qv, np.diag([ss_a**2, sm_a**2, sm_a**2]) * a * a * T, rtol=1e-14)
    C = dcm_from_euler(0.1, -0.2, 0.7)
    Qa2, Qv2 = sensor_error_noise(C, np.array([0.0, 0.0, w]), np.array([a, 0.0, 0.0]), sig, T)
    np.testing.assert_allclose(Qa2, C @ Qa @ C.T, atol=1e-18)
    np.testing.assert_allclose(Qv2, C @ Qv @ C.T, atol=1e-18)
    Z = sensor_error_noise(C, np.zeros(3), np.zeros(3), sig, T)
    assert not np.any(Z[0]) and not np.any(Z[1])


def test_no_zupt_when_the_ins_velocity_drifted_to_zero():
    """An INS whose velocity has drifted to zero while the vehicle cruises (v_ins = 0, the
    truth 15 m/s, velocity sigma 10 m/s, a rest detector fooled by the quiet cruise): the
    INS speed and the NIS both say rest; the test cannot tell rest from a cruise at
    heading_speed_threshold_m_per_s with that sigma, so no ZUPT is taken. With the cruise
    threshold out of the way (1e6 m/s) the same run does take ZUPTs."""
    from navcore.filters.ekf15_model import EPOCH_ZUPT

    sim = simulate("straight", duration_s=140.0, seed=2)
    i0 = int(np.searchsorted(sim.t_s, 40.0))
    imu = ImuData(sim.t_s[i0:], sim.dtheta_true[i0:], sim.dv_true[i0:], np.full(sim.n_samples - i0, sim.dt))
    t_init = imu.t_s[0] - imu.dt_s[0]
    tr = interpolate_truth(_truth(sim), np.array([t_init]))
    ini = dict(lat=tr.lat_rad[0], lon=tr.lon_rad[0], h=tr.height_m[0], v_n=np.zeros(3),
               roll=tr.euler_rad[0, 0], pitch=tr.euler_rad[0, 1], yaw=tr.euler_rad[0, 2],
               heading_known=True, heading_sigma_rad=np.deg2rad(1.0))
    spd = np.interp(imu.t_s, sim.truth_t_s, sim.truth_speed)
    quiet = np.abs(np.gradient(spd, imu.t_s)) < 1e-3
    n_zupt = {}
    for thr in (FilterConfig.from_profile("table2").heading_speed_threshold_m_per_s, 1e6):
        cfg = FilterConfig.from_profile("table2", heading_speed_threshold_m_per_s=thr)
        run = run_ekf15_full(imu, None, cfg, Mounting(), ini, at_rest=quiet,
                             initial_sigmas={"vel_m_per_s": np.full(3, 10.0)})
        cruise = (run.epoch_t_s > 41.0) & (run.epoch_t_s < 110.0)
        n_zupt[thr] = int(np.sum((run.epoch_flags[cruise] & EPOCH_ZUPT) != 0))
    assert n_zupt[3.0] == 0
    assert n_zupt[1e6] > 10


def _static_gps_with_offset(sim, offset, white_sigma, seed):
    """1 Hz fixes of a static IMU's true point plus ``offset`` (M, 3) NED metres (GPS minus
    truth) and white noise; reported sigma 1.5, 1.5, 3 m."""
    from navcore.ins.earth import meridian_radius, transverse_radius

    tg = np.arange(1.0, sim.duration_s + 0.5, 1.0)
    m = tg.size
    lat0, lon0, h0 = sim.truth_lat[0], sim.truth_lon[0], sim.truth_h[0]
    rng = np.random.default_rng(seed)
    e = offset(tg) + np.asarray(white_sigma) * rng.standard_normal((m, 3))
    lat = lat0 + e[:, 0] / (meridian_radius(lat0) + h0)
    lon = lon0 + e[:, 1] / ((transverse_radius(lat0) + h0) * np.cos(lat0))
    return GpsData(tg, lat, lon, h0 - e[:, 2], np.zeros((m, 3)), np.tile([1.5, 1.5, 3.0], (m, 1)),
                   np.full((m, 3), 0.05))


def test_gps_error_states_track_a_slowly_varying_gps_offset():
    """Static IMU (error-free increments, ZUPT) whose start position is known to 0.1 m;
    the GPS carries a known offset (constant 1.5 m north and 2 m down, a ramp from -1 to
    0 m east over 300 s) plus white noise. With the GPS error states the filter's estimate
    of the offset follows it within 3 sigma and the position stays within 3 sigma of the
    truth; treating the fixes as white and independent instead pulls the position onto the
    offset, far outside its (small) sigma."""
    from navcore.filters.ekf15_model import GPS_ERR_N

    sim = _static_case(300.0)
    n = sim.n_samples
    imu = ImuData(sim.t_s, sim.dtheta_true, sim.dv_true, np.full(n, sim.dt))

    def offset(t):
        return np.column_stack([np.full(t.size, 1.5), -1.0 + t / 300.0, np.full(t.size, 2.0)])

    gps = _static_gps_with_offset(sim, offset, [0.5, 0.5, 1.0], seed=4)
    lat0, lon0, h0 = sim.truth_lat[0], sim.truth_lon[0], sim.truth_h[0]
    ini = dict(lat=lat0, lon=lon0, h=h0, v_n=np.zeros(3), q_nb=sim.truth_q_nb[0], heading_known=True,
               heading_sigma_rad=np.deg2rad(0.5), sigmas={"pos_m": np.full(3, 0.1)})
    cfg = FilterConfig.from_profile("table2")
    from navcore.filters.measurements import ned_difference

    def pos_err(run):
        nav = run.nav
        r = slice(None, None, 64)
        e = np.array([ned_difference(a, b, c, lat0, lon0, h0)
                      for a, b, c in zip(nav.lat_rad[r], nav.lon_rad[r], nav.height_m[r])])
        return e, nav.sigma_pos_ned_m[r]

    run = run_ekf15_full(imu, gps, cfg, Mounting(), ini, at_rest=np.ones(n, bool), gps_error_states=True)
    i = run.gps_error_index
    assert i == 15 and run.P_plus.shape[1:] == (15 + GPS_ERR_N, 15 + GPS_ERR_N)
    ke = np.searchsorted(run.epoch_t_s, gps.t_s)
    ok = ke < run.epoch_t_s.size
    b_err = run.gps_error[ke[ok]] - offset(gps.t_s[ok])
    b_sig = np.sqrt(np.diagonal(run.P_plus, axis1=1, axis2=2))[ke[ok], i:i + 3]
    after = gps.t_s[ok] > 30.0
    assert np.all(np.abs(b_err[after]) < 3.0 * b_sig[after])
    # the estimate is nearer the offset than zero at the end (N and D: 1.5 and 2 m)
    assert np.all(np.abs(b_err[-1, [0, 2]]) < 0.5 * np.array([1.5, 2.0]))
    e, s = pos_err(run)
    assert np.max(np.abs(e) / s) < 3.0
    assert np.all(np.mean((e / s) ** 2, axis=0) < 1.0)
    # white, independent fixes (no states, no inflation): position pulled onto the offset
    run_w = run_ekf15_full(imu, gps, cfg, Mounting(), ini, at_rest=np.ones(n, bool), gps_pos_correlation_s=0.0)
    assert run_w.gps_error_index == -1 and run_w.P_plus.shape[1:] == (15, 15)
    e_w, s_w = pos_err(run_w)
    assert abs(e_w[-1, 0]) > 0.8  # of the 1.5 m north offset
    assert np.max(np.abs(e_w) / s_w) > 5.0


def test_gps_error_state_layout_and_initial_covariance():
    """18 / 24 states with the GPS error states (after the scale factors), the same first
    15; the default start (position = a fix) correlates position and GPS error by sqrt(f);
    the configuration chooses the variants."""
    from navcore.filters.ekf15 import initial_covariance, state_layout, uses_gps_error_states
    from navcore.filters.kalman import L_N, LAYOUT_EKF15

    for sf, ge, n, ige in ((False, False, 15, -1), (False, True, 18, 15), (True, False, 21, -1), (True, True, 24, 21)):
        lay, i = state_layout(sf, ge)
        assert lay[L_N] == n and i == ige
        np.testing.assert_array_equal(lay[1:], LAYOUT_EKF15[1:])
        cfg = FilterConfig.from_profile("table2", scale_factor_states=sf)
        P0 = initial_covariance(cfg, gps_error_states=ge)
        assert P0.shape == (n, n)
        np.testing.assert_array_equal(P0[:15, :15], initial_covariance(cfg, gps_error_states=False)[:15, :15])
        if ge:
            f = cfg.gps_error_correlated_fraction
            np.testing.assert_allclose(np.diag(P0)[i:i + 3], f * cfg.gps_pos_sigma_m**2, rtol=1e-12)
            np.testing.assert_allclose(np.diag(P0[0:3, i:i + 3]), f * cfg.gps_pos_sigma_m**2, rtol=1e-12)
            assert np.all(np.linalg.eigvalsh(P0) > 0.0)
            P1 = initial_covariance(cfg, {"pos_m": np.ones(3)}, gps_error_states=True)
            assert not np.any(P1[0:3, i:i + 3])
    cfg = FilterConfig.from_profile("table2")
    assert cfg.gps_error_states == "smoother"
    assert not uses_gps_error_states(cfg, "ekf15") and uses_gps_error_states(cfg, "smoother")
    assert uses_gps_error_states(cfg.replace(gps_error_states="all"), "ekf15")
    assert not uses_gps_error_states(cfg.replace(gps_error_states="none"), "smoother")
    assert not uses_gps_error_states(cfg, "smoother", gps_pos_correlation_s=0.0)
    d = cfg.replace(gps_error_states="all", gps_error_correlated_fraction=0.5).to_dict()
    back = FilterConfig.from_dict(d)
    assert back.gps_error_states == "all" and back.gps_error_correlated_fraction == 0.5
    with pytest.raises(ValueError, match="gps_error_states"):
        FilterConfig.from_profile("table2", gps_error_states=True)
    with pytest.raises(ValueError, match="gps_error_correlated_fraction"):
        FilterConfig.from_profile("table2", gps_error_correlated_fraction=1.0)


def test_levelling_ties_the_tilt_to_the_accelerometer_biases():
    """A levelling at rest cannot tell a horizontal accelerometer bias from a tilt: the
    initial covariance ties them so that the horizontal velocity error rate of the filter's
    own error model (``F`` at rest, ``-[f_n x] psi + C_nb b_a``) starts with the levelling's
    scatter only, whatever the attitude; uncoupled, the biases' full sigma shows there."""
    from navcore.filters.ekf15 import initial_covariance, levelling_coupled_covariance, state_layout
    from navcore.filters.ekf15_model import IV
    from navcore.ins.earth import normal_gravity

    cfg = FilterConfig.generic_mems()
    layout, _ige = state_layout(True, False)
    lat, h = np.radians(45.0), 200.0
    g = float(normal_gravity(lat, h))
    lev = np.radians(0.1)
    for rpy in ((0.0, 0.0, 0.0), (4.0, 11.0, -92.0), (-1.0, 0.5, 158.0)):
        C = dcm_from_euler(*np.radians(rpy))
        P0 = initial_covariance(cfg, {"att_rad": np.array([lev, lev, np.pi])})
        P = levelling_coupled_covariance(P0, layout, C, g)
        F = error_model_F(lat, h, np.zeros(3), C, np.array([0.0, 0.0, -g]), np.inf, np.inf)
        n = F.shape[1]
        M = F[IV:IV + 2, :]
        rate = M @ P[:n, :n] @ M.T
        np.testing.assert_allclose(rate, (g * lev) ** 2 * np.eye(2), rtol=1e-6, atol=1e-12)
        rate0 = M @ P0[:n, :n] @ M.T
        assert np.all(np.diag(rate0) > 50 * (g * lev) ** 2)
        # a valid covariance, the tilt now as uncertain as the biases make it
        assert np.all(np.linalg.eigvalsh(P) > -1e-15)
        tilt = np.sqrt(np.diag(P)[layout[3]:layout[3] + 2])
        assert np.all(tilt > 0.5 * cfg.accel_bias_sigma_m_per_s2 / g)
