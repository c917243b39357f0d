"""navcore.sim.simulate: exact increments (checked by mechanization and by closed forms), truth
consistency, scenarios, schedules, GPS statistics and representability, determinism."""

import math

import numpy as np
import pytest

from navcore.ins import earth
from navcore.ins import rotations
from navcore.sim.constants import (
    DEFAULT_T0_NS,
    GEOID_SEPARATION_M,
    GPS_POS_CORRELATION_S,
    GPS_POS_GM_SIGMA_NED_M,
    GPS_POS_SIGMA_NED_M,
    GPS_POS_WHITE_SIGMA_NED_M,
    MULTI_POSITION_ORIENTATIONS_DEG,
    RATE_TABLE_RATES_DEG_PER_S,
    SCENARIOS,
    START_HEIGHT_M,
    START_LAT_RAD,
    START_LON_RAD,
    VIBRATION_ACCEL_M_PER_S2,
    _LEVEL,
    _RATE,
)
from navcore.sim.simulate import simulate
from navcore.sim.trajectory import _eval_channel
from navcore.ins import strapdown
from navcore.imu.profiles import get_profile
from navcore.ins.units import DEG_TO_RAD

ATOL_M_12MIN = 1.0  # the must-show figure: ideal increments -> truth within 1 m after 12 min


@pytest.fixture(scope="module")
def paper():
    return simulate("paper-drive", seed=0, outages=None)


def _ned(lat, lon, h, ref):
    return earth.lla_to_ned(lat, lon, h, ref.truth_lat[0], ref.truth_lon[0], ref.truth_h[0])


def _mechanize(res, method):
    i = res.initial
    return strapdown.mechanize(i.lat, i.lon, i.h, i.v_n, i.q_nb, res.dtheta_true, res.dv_true,
                               np.full(res.n_samples, res.dt), method=method)


def test_paper_drive_shape_of_the_experiment(paper):
    # ~12-13 min, ~5 km, 60 s at rest first, default outage 650-750 s
    assert paper.duration_s == 780.0
    assert 4500.0 < paper.distance_m < 5500.0
    assert paper.n_samples == 780 * 64 and paper.truth_t_s.shape == (780 * 64 + 1,)
    k60 = 60 * 64
    assert np.all(paper.truth_speed[: k60 + 1] == 0.0) and paper.truth_speed[k60 + 64] > 0.0
    assert paper.engine_intervals[0] == (0.0, 60.0)
    assert paper.outages == ((650.0, 750.0),)
    ned = _ned(paper.truth_lat, paper.truth_lon, paper.truth_h, paper)
    assert np.ptp(ned[:, 2]) > 15.0  # a hill
    assert np.ptp(np.unwrap(paper.truth_yaw)) > math.pi  # turns


def test_ideal_paper_drive_increments_reproduce_truth_full_mechanization(paper):
    tr = _mechanize(paper, "full")
    err = _ned(tr.lat, tr.lon, tr.h, paper) - _ned(paper.truth_lat, paper.truth_lon, paper.truth_h, paper)
    e = np.linalg.norm(err, axis=1)
    k12 = 12 * 60 * 64
    assert e[k12] < ATOL_M_12MIN, f"position error after 12 min {e[k12]:.4f} m"
    assert e.max() < ATOL_M_12MIN, f"max position error {e.max():.4f} m"
    assert np.abs(tr.v_n - paper.truth_vel_n).max() < 1e-3
    dq = rotations.quat_mult_batch(rotations.quat_conj_batch(paper.truth_q_nb), tr.q_nb)
    ang = 2.0 * np.arcsin(np.minimum(1.0, np.linalg.norm(dq[:, 1:], axis=1)))
    assert ang.max() < 1e-6  # rad


def test_paper_mechanization_is_worse_than_full_on_ideal_increments(paper):
    full = _mechanize(paper, "full")
    simple = _mechanize(paper, "paper")
    t = paper
    ef = np.linalg.norm(_ned(full.lat[-1:], full.lon[-1:], full.h[-1:], t)
                        - _ned(t.truth_lat[-1:], t.truth_lon[-1:], t.truth_h[-1:], t))
    ep = np.linalg.norm(_ned(simple.lat[-1:], simple.lon[-1:], simple.h[-1:], t)
                        - _ned(t.truth_lat[-1:], t.truth_lon[-1:], t.truth_h[-1:], t))
    # the simple form integrates the Earth rate sensed by the gyros as a body rotation
    assert np.isfinite(ep) and ep > 100.0 * max(ef, 1e-3)


def test_truth_velocity_is_the_derivative_of_truth_position(paper):
    t = paper
    ned = _ned(t.truth_lat, t.truth_lon, t.truth_h, t)
    # central differences over 2 samples against the mean of the sample velocities
    d = (ned[2:] - ned[:-2]) / (2 * t.dt)
    v = t.truth_vel_n[1:-1]
    # local-plane curvature over 2.5 km adds < 1e-3 relative; the difference error < 1e-5 m/s
    np.testing.assert_allclose(d, v, atol=5e-3)


def test_land_vehicle_has_no_lateral_or_vertical_body_velocity(paper):
    C = rotations.dcm_from_quat_batch(paper.truth_q_nb)
    v_b = np.einsum("nji,nj->ni", C, paper.truth_vel_n)
    np.testing.assert_allclose(v_b[:, 1:], 0.0, atol=1e-9)
    np.testing.assert_allclose(v_b[:, 0], paper.truth_speed, atol=1e-9)
    assert np.abs(paper.truth_roll).max() < 2 * DEG_TO_RAD


@pytest.fixture(scope="module")
def paper_off_axle():
    return simulate("paper-drive", seed=0, outages=None, imu_from_point_m=[1.5, 0.3, -0.6])


def test_imu_off_the_rear_axle_increments_reproduce_its_truth(paper_off_axle, paper):
    """An IMU 1.5 m ahead of, 0.3 m right of and 0.6 m above the rear axle centre: the
    exact increments mechanize to its own truth as tightly as at the axle, the truth
    velocity is its position's derivative, and in the body frame it slides sideways at
    ``w_z r_x - w_x r_z`` (and vertically at ``w_x r_y - w_y r_x``) while the axle does not."""
    t = paper_off_axle
    tr = _mechanize(t, "full")
    e = np.linalg.norm(_ned(tr.lat, tr.lon, tr.h, t) - _ned(t.truth_lat, t.truth_lon, t.truth_h, t), axis=1)
    assert e.max() < ATOL_M_12MIN, f"max position error {e.max():.4f} m"
    assert np.abs(tr.v_n - t.truth_vel_n).max() < 1e-3
    ned = _ned(t.truth_lat, t.truth_lon, t.truth_h, t)
    np.testing.assert_allclose((ned[2:] - ned[:-2]) / (2 * t.dt), t.truth_vel_n[1:-1], atol=5e-3)
    C = rotations.dcm_from_quat_batch(t.truth_q_nb)
    v_b = np.einsum("nji,nj->ni", C, t.truth_vel_n)
    # omega_nb^b between samples from the truth attitudes (C_k^T C_k+1 = I + [w dt x])
    D = np.einsum("nji,njk->nik", C[:-1], C[1:])
    w = np.stack([D[:, 2, 1] - D[:, 1, 2], D[:, 0, 2] - D[:, 2, 0], D[:, 1, 0] - D[:, 0, 1]], 1) / (2 * t.dt)
    vm = 0.5 * (v_b[:-1] + v_b[1:])
    r = np.array([1.5, 0.3, -0.6])
    np.testing.assert_allclose(vm[:, 1:], np.cross(w, r)[:, 1:], atol=2e-3)
    np.testing.assert_allclose(vm[:, 0], 0.5 * (t.truth_speed[:-1] + t.truth_speed[1:]) + np.cross(w, r)[:, 0],
                               atol=2e-3)
    assert np.abs(vm[:, 1]).max() > 0.1
    # the attitude is the same as at the axle; the IMU's path is not
    np.testing.assert_allclose(t.truth_q_nb, paper.truth_q_nb, atol=1e-12)


def test_static_ideal_increments_are_earth_rate_and_gravity():
    res = simulate("static", duration_s=120.0, seed=1)
    lat, h = START_LAT_RAD, START_HEIGHT_M
    dt = res.dt
    w = earth.OMEGA_IE_RAD_PER_S * np.array([math.cos(lat), 0.0, -math.sin(lat)]) * dt
    np.testing.assert_allclose(res.dtheta_true, np.tile(w, (res.n_samples, 1)), rtol=0, atol=1e-18)
    g = earth.normal_gravity(lat, h)
    np.testing.assert_allclose(res.dv_true, np.tile([0.0, 0.0, -g * dt], (res.n_samples, 1)), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(res.truth_lat, lat)
    np.testing.assert_array_equal(res.truth_h, h)
    tr = _mechanize(res, "full")
    err = _ned(tr.lat, tr.lon, tr.h, res)
    assert np.abs(err).max() < 0.01  # metres over 2 minutes at rest


def test_rate_table_increments_and_schedule():
    n_rates = len(RATE_TABLE_RATES_DEG_PER_S)
    D = 3 * 40.0 + 3 * n_rates * 12.0
    res = simulate("rate-table", duration_s=D, seed=0)
    assert res.duration_s == pytest.approx(D, abs=res.dt)
    # per axis: 30 s at rest after remounting (rate 0), then the rate sequence
    assert len(res.schedule) == 3 * (n_rates + 1)
    assert [e["axis"] for e in res.schedule] == ["z"] * (n_rates + 1) + ["x"] * (n_rates + 1) + ["y"] * (n_rates + 1)
    rates = [e["rate_rad_per_s"] for e in res.schedule[: n_rates + 1]]
    np.testing.assert_allclose(rates, np.r_[0.0, RATE_TABLE_RATES_DEG_PER_S] * DEG_TO_RAD)
    axis_index = {"x": 0, "y": 1, "z": 2}
    C = rotations.dcm_from_quat_batch(res.truth_q_nb)
    g = earth.normal_gravity(START_LAT_RAD, START_HEIGHT_M)
    w_ie_n = earth.omega_ie_n(START_LAT_RAD)
    for e in res.schedule:
        k0 = int(round(e["t_start_s"] / res.dt))
        k1 = int(round(e["t_end_s"] / res.dt))
        sl = slice(k0, k1)  # increments fully inside the constant-rate hold
        j = axis_index[e["axis"]]
        # at a constant table rate about local down, the IMU rotates about body axis j:
        # omega_ib_b = rate e_j + C_bn omega_ie_n.  Over one sample the Earth-rate components
        # across axis j turn by D = rate dt, so their mean is sinc(D/2) times the value at
        # mid-interval (the midpoint attitude: the normalized mean of the end quaternions).
        qa, qb = res.truth_q_nb[k0:k1], res.truth_q_nb[k0 + 1:k1 + 1]
        qb = qb * np.sign(np.sum(qa * qb, axis=1))[:, None]
        C_mid = rotations.dcm_from_quat_batch(rotations.quat_normalize_batch(0.5 * (qa + qb)))
        expect = np.einsum("nji,j->ni", C_mid, w_ie_n)
        half = 0.5 * e["rate_rad_per_s"] * res.dt
        across = [i for i in range(3) if i != j]
        expect[:, across] *= (math.sin(half) / half) if half != 0.0 else 1.0
        expect[:, j] += e["rate_rad_per_s"]
        np.testing.assert_allclose(res.dtheta_true[sl] / res.dt, expect, rtol=0, atol=1e-14)
        # body axis j stays along local down: f_b = -g along j
        assert np.allclose(C[k0:k1, 2, j], 1.0, atol=1e-12)
        np.testing.assert_allclose(res.dv_true[sl, j] / res.dt, -g, rtol=1e-12)
    assert np.ptp(res.truth_lat) == 0.0 and np.ptp(res.truth_lon) == 0.0


def test_multi_position_specific_force_points_each_axis_up_and_down():
    res = simulate("multi-position", duration_s=6 * 25.0, seed=0)
    assert len(res.schedule) == len(MULTI_POSITION_ORIENTATIONS_DEG)
    g = earth.normal_gravity(START_LAT_RAD, START_HEIGHT_M)
    seen = set()
    for e, (r, p, y) in zip(res.schedule, MULTI_POSITION_ORIENTATIONS_DEG):
        assert (e["roll_rad"], e["pitch_rad"], e["yaw_rad"]) == (r * DEG_TO_RAD, p * DEG_TO_RAD, y * DEG_TO_RAD)
        k0 = int(round(e["t_start_s"] / res.dt))
        k1 = int(round(e["t_end_s"] / res.dt))
        f = res.dv_true[k0:k1].mean(axis=0) / res.dt
        # independent: f_b = C_bn [0, 0, -g] from the scheduled Euler angles
        C_nb = rotations.dcm_from_euler(e["roll_rad"], e["pitch_rad"], e["yaw_rad"])
        np.testing.assert_allclose(f, C_nb.T @ np.array([0.0, 0.0, -g]), atol=1e-9)
        j = int(np.argmax(np.abs(f)))
        seen.add((j, int(np.sign(f[j]))))
    assert seen == {(0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)}


@pytest.mark.parametrize("scenario", [s for s in SCENARIOS if s != "paper-drive"])
def test_every_scenario_runs_with_requested_duration_and_ends_at_rest(scenario):
    D = {"rate-table": 3 * 40.0 + 12 * 11.0, "multi-position": 6 * 21.0, "long-drive": 400.0}.get(scenario, 90.0)
    res = simulate(scenario, duration_s=D, seed=3)
    assert res.duration_s == pytest.approx(D, abs=1e-9)
    assert res.scenario == scenario
    assert np.all(np.isfinite(res.dtheta_meas)) and np.all(np.isfinite(res.dv_meas))
    assert res.truth_speed[-1] == 0.0
    np.testing.assert_allclose(res.truth_vel_n[-1], 0.0, atol=1e-12)
    if scenario in ("straight", "figure-eight", "long-drive"):
        assert res.distance_m > 100.0
    if scenario == "long-drive":
        assert len(res.outages) == 3
        fixes = res.gps_fix_quality > 0
        for a, b in res.outages:
            inside = (res.gps_t_s >= a) & (res.gps_t_s < b)
            assert inside.any() and not fixes[inside].any()


def test_unknown_inputs_are_rejected():
    with pytest.raises(ValueError, match="valid scenarios"):
        simulate("moon-walk")
    with pytest.raises(ValueError, match="valid profiles"):
        simulate("static", duration_s=10.0, imu_profile="nope")
    with pytest.raises(ValueError):
        simulate("static", duration_s=10.0, rate_hz=50)
    with pytest.raises(ValueError):
        simulate("static", duration_s=10.0, t0_ns=DEFAULT_T0_NS + 1)
    with pytest.raises(ValueError):
        simulate("static", duration_s=10.0, outages=[(5.0, 2.0)])


def test_same_seed_identical_other_seed_different():
    a = simulate("straight", duration_s=60.0, seed=11, gyro_lsb_rad=np.full(3, 2.5e-6),
                     accel_lsb_m_per_s=np.full(3, 5e-5))
    b = simulate("straight", duration_s=60.0, seed=11, gyro_lsb_rad=np.full(3, 2.5e-6),
                     accel_lsb_m_per_s=np.full(3, 5e-5))
    c = simulate("straight", duration_s=60.0, seed=12, gyro_lsb_rad=np.full(3, 2.5e-6),
                     accel_lsb_m_per_s=np.full(3, 5e-5))
    for name in ("dtheta_meas", "dv_meas", "counts_gyro", "counts_accel", "gps_lat", "gps_h", "gps_speed"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.counts_gyro, c.counts_gyro)
    np.testing.assert_array_equal(a.dtheta_true, c.dtheta_true)  # truth does not depend on the seed


def test_quantized_measurements_are_counts_times_lsb_and_carry_the_profile_bias():
    lsb_g, lsb_a = np.full(3, 2.5e-6), np.full(3, 5e-5)
    res = simulate("static", duration_s=300.0, seed=5, gyro_lsb_rad=lsb_g, accel_lsb_m_per_s=lsb_a)
    np.testing.assert_array_equal(res.dtheta_meas, res.counts_gyro * lsb_g)
    np.testing.assert_array_equal(res.dv_meas, res.counts_accel * lsb_a)
    p = get_profile("table2")
    from navcore.imu.model import error_matrix

    err = (res.dtheta_meas - res.dtheta_true @ error_matrix(p.gyro_scale_ppm, p.gyro_misalignment_rad).T)
    np.testing.assert_allclose(err.mean(axis=0) / res.dt, p.gyro_bias_rad_per_s, atol=3e-5)
    assert not res.gyro_saturated.any() and not res.accel_saturated.any()
    assert res.dtheta_vibration.any() == False  # noqa: E712  static lab scenario: engine off


def test_engine_vibration_only_at_rest_with_engine_on_and_zero_mean(paper):
    vib = np.linalg.norm(paper.dv_vibration, axis=1)
    t_mid = paper.t_s - 0.5 * paper.dt
    on = np.zeros(paper.n_samples, bool)
    for a, b in paper.engine_intervals:
        on |= (t_mid > a) & (t_mid < b)
    assert np.all(vib[~on] == 0.0) and np.all(paper.dtheta_vibration[~on] == 0.0)
    k = slice(64, 59 * 64)  # inside the first rest, away from the tapers
    rms_a = np.sqrt(np.mean((paper.dv_vibration[k] / paper.dt) ** 2, axis=0))
    assert np.all(rms_a > 0.3 * VIBRATION_ACCEL_M_PER_S2 / np.sqrt(2))
    # sinusoids: the 58 s mean is tiny compared with the amplitude (no fake bias)
    mean_a = paper.dv_vibration[k].sum(axis=0) / (58.0)
    assert np.all(np.abs(mean_a) < 1e-3 * VIBRATION_ACCEL_M_PER_S2)


def test_gps_outage_epochs_and_representable_values(paper):
    g = paper
    assert np.array_equal(g.gps_t_s, np.arange(0, 781, dtype=float))
    out = (g.gps_t_s >= 650) & (g.gps_t_s < 750)
    assert np.all(g.gps_fix_quality[out] == 0) and np.all(g.gps_fix_quality[~out] == 1)
    assert np.all(np.isnan(g.gps_lat[out])) and np.all(g.gps_num_sats[out] == 0)
    fix = ~out
    # latitude/longitude on the 1e-7 arc-minute grid; altitude on the mm grid
    for a in (g.gps_lat[fix], g.gps_lon[fix]):
        u = np.abs(a) / DEG_TO_RAD * 60e7
        assert np.max(np.abs(u - np.rint(u))) < 1e-4
    alt_mm = (g.gps_h[fix] - GEOID_SEPARATION_M) * 1000.0
    assert np.max(np.abs(alt_mm - np.rint(alt_mm))) < 1e-6
    kn = g.gps_speed[fix] / (1852.0 / 3600.0) * 1000.0
    assert np.max(np.abs(kn - np.rint(kn))) < 1e-6
    assert np.all((g.gps_course[fix] >= 0) & (g.gps_course[fix] < 2 * math.pi))


def test_gps_noise_statistics_match_the_model():
    res = simulate("static", duration_s=3600.0, seed=2, rate_hz=8)  # GPS needs no fast IMU
    fix = res.gps_fix_quality > 0
    lat, lon, h = START_LAT_RAD, START_LON_RAD, START_HEIGHT_M
    e = earth.lla_to_ned(res.gps_lat[fix], res.gps_lon[fix], res.gps_h[fix], lat, lon, h)
    # first differences: Var = 2 s_w^2 + 2 s_gm^2 (1 - phi), independent of the slow GM level
    phi = math.exp(-1.0 / GPS_POS_CORRELATION_S)
    expect = np.sqrt(2 * GPS_POS_WHITE_SIGMA_NED_M**2 + 2 * GPS_POS_GM_SIGMA_NED_M**2 * (1 - phi))
    np.testing.assert_allclose(np.diff(e, axis=0).std(axis=0), expect, rtol=0.06)
    # lag-1 correlation of the position error: (s_gm^2 phi) / (s_gm^2 + s_w^2)
    x = e - e.mean(axis=0)
    rho = np.sum(x[1:] * x[:-1], axis=0) / np.sum(x * x, axis=0)
    rho_expect = GPS_POS_GM_SIGMA_NED_M**2 * phi / GPS_POS_SIGMA_NED_M**2
    np.testing.assert_allclose(rho, rho_expect, atol=0.06)
    # velocity noise: horizontal speed of a static receiver is Rayleigh, mean s sqrt(pi/2)
    np.testing.assert_allclose(res.gps_speed[fix].mean(), 0.05 * math.sqrt(math.pi / 2), rtol=0.05)


def test_segments_and_channels_closed_forms():
    # one rate step of D over T: value after the step is D (t - t_a - T/2)
    dt = 1 / 64
    steps = np.array([[_RATE, 1.0, 2.0, 0.3], [_LEVEL, 0.5, 1.0, 2.0]])
    t = np.arange(0, 6 * 64 + 1) * dt
    x, xd, xdd = _eval_channel(steps[:1], t)
    after = t >= 3.0
    np.testing.assert_allclose(x[after], 0.3 * (t[after] - 1.0 - 1.0), atol=1e-14)
    np.testing.assert_allclose(xd[after], 0.3, atol=1e-15)
    # numerical derivative of the value equals the rate everywhere (smooth shape)
    np.testing.assert_allclose(np.gradient(x, dt)[1:-1], xd[1:-1], atol=1e-4)
    y, yd, ydd = _eval_channel(steps[1:], t)
    np.testing.assert_allclose(y[t >= 1.5], 2.0, atol=1e-15)
    np.testing.assert_allclose(yd.sum() * dt, 2.0, rtol=1e-12)
    assert yd.max() == pytest.approx(2 * 2.0 / 1.0, rel=1e-3)  # peak rate 2 D / T


def test_sim_result_converts_to_engine_inputs(paper):
    imu = paper.imu_data()
    gps = paper.gps_data()
    assert imu.dtheta_b.shape == (paper.n_samples, 3) and np.all(imu.dt_s == paper.dt)
    assert gps.t_s.shape[0] == np.sum(paper.gps_fix_quality > 0)
    np.testing.assert_allclose(np.hypot(gps.vel_n[:, 0], gps.vel_n[:, 1]),
                               paper.gps_speed[paper.gps_fix_quality > 0], rtol=1e-12)
