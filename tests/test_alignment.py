"""Static-start alignment: rest detection, leveling, biases and the in-motion heading, on
synthetic static IMUs with known errors and on the simulator's straight drive."""

import numpy as np
import pytest

from navcore.ins.alignment import align, initial_rest_period, level
from navcore.ins.earth import normal_gravity, omega_ie_n
from navcore.filters.config import FilterConfig
from navcore.engine.nav_types import GpsData, ImuData
from navcore.ins.rotations import dcm_from_euler
from navcore.sim.simulate import simulate

LAT, LON, H = 0.8, 0.1, 200.0
DT = 1.0 / 64.0


def static_imu(duration_s, roll, pitch, yaw, gyro_bias, accel_bias, config, seed, lat=LAT, h=H):
    """Increments of an IMU at rest on the rotating Earth with constant biases and the
    white noise of ``config`` (ARW, VRW)."""
    n = int(round(duration_s / DT))
    C_bn = dcm_from_euler(roll, pitch, yaw).T
    w_b = C_bn @ omega_ie_n(lat)
    f_b = C_bn @ np.array([0.0, 0.0, -float(normal_gravity(lat, h))])
    rng = np.random.default_rng(seed)
    dth = (w_b + gyro_bias) * DT + rng.normal(size=(n, 3)) * config.gyro_white_noise_rad_per_sqrt_s * np.sqrt(DT)
    dv = (f_b + accel_bias) * DT + rng.normal(size=(n, 3)) * config.accel_white_noise_m_per_s_per_sqrt_s * np.sqrt(DT)
    t = DT * np.arange(1, n + 1)
    return ImuData(t_s=t, dtheta_b=dth, dv_b=dv, dt_s=np.full(n, DT))


def static_gps(duration_s, seed, lat=LAT, lon=LON, h=H, sigma_m=1.0):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s + 1e-9, 1.0)
    m = len(t)
    dn = rng.normal(size=(m, 3)) * sigma_m
    return GpsData(
        t_s=t, lat_rad=lat + dn[:, 0] / 6.37e6, lon_rad=lon + dn[:, 1] / (6.37e6 * np.cos(lat)),
        height_m=h - dn[:, 2], vel_n=rng.normal(size=(m, 3)) * 0.02,
        sigma_pos_ned_m=np.full((m, 3), sigma_m), sigma_vel_ned_m_per_s=np.full((m, 3), 0.05),
    )


def test_level_inverts_the_gravity_projection():
    for roll, pitch in ((0.3, -0.2), (-2.0, 1.0), (0.0, 0.0)):
        f = dcm_from_euler(roll, pitch, 0.7).T @ np.array([0.0, 0.0, -9.8])
        r, p = level(f)
        assert r == pytest.approx(roll, abs=1e-12) and p == pytest.approx(pitch, abs=1e-12)


def test_static_alignment_recovers_attitude_and_biases():
    c = FilterConfig.from_profile()
    roll, pitch, yaw = np.radians(2.0), np.radians(-1.5), np.radians(40.0)
    b_g = np.array([1.7e-4, -1.4e-4, 2.1e-4])
    b_a = np.array([0.0, 0.0, 0.02])
    T = 120.0
    imu = static_imu(T, roll, pitch, yaw, b_g, np.zeros(3), c, seed=3)
    # the accelerometer bias along gravity: add it along the measured gravity direction
    u = -dcm_from_euler(roll, pitch, yaw).T[:, 2]
    imu = ImuData(imu.t_s, imu.dtheta_b, imu.dv_b - 0.02 * u * DT, imu.dt_s)
    al, ev = align(imu, static_gps(T, 4), c, initial={"yaw": yaw})
    assert al["rest_found"] and al["rest_start_s"] == 0.0
    assert al["rest_end_s"] == pytest.approx(T, abs=1.0 + 1e-9)
    atol_rad = 5 * c.accel_white_noise_m_per_s_per_sqrt_s.max() / np.sqrt(T) / 9.8
    assert al["roll_rad"] == pytest.approx(roll, abs=atol_rad)
    assert al["pitch_rad"] == pytest.approx(pitch, abs=atol_rad)
    atol_rad_per_s = 5 * c.gyro_white_noise_rad_per_sqrt_s.max() / np.sqrt(T)
    np.testing.assert_allclose(al["gyro_bias_rad_per_s"], b_g, atol=atol_rad_per_s)
    # only the component along gravity: magnitude 0.02 m/s^2 (sign: along -u)
    assert np.dot(al["accel_bias_m_per_s2"], -u) == pytest.approx(0.02, abs=2e-4)
    assert al["heading_source"] == "given" and ev.kind == "alignment"


def test_rest_period_ends_when_the_vehicle_starts():
    c = FilterConfig.from_profile()
    imu = static_imu(60.0, 0.0, 0.0, 0.0, np.zeros(3), np.zeros(3), c, seed=5)
    dv = imu.dv_b.copy()
    start = int(30.0 / DT)
    ramp = np.minimum(np.arange(len(dv) - start) * DT / 2.0, 1.0)   # 0 -> 0.5 m/s^2 in 2 s
    dv[start:, 0] += 0.5 * ramp * DT
    rest = initial_rest_period(ImuData(imu.t_s, imu.dtheta_b, dv, imu.dt_s), c)
    assert rest is not None
    i0, i1 = rest
    assert i0 == 0
    assert 29.0 <= i1 * DT <= 31.0


def test_heading_from_gps_course_on_the_straight_drive():
    s = simulate("straight", duration_s=60.0, seed=1)
    c = FilterConfig.from_profile()
    al, _ = align(s.imu_data(), s.gps_data(), c)
    assert al["heading_source"] == "gps_course"
    assert abs(al["yaw_rad"] - s.truth_yaw[0]) < np.radians(0.5)
    assert al["rest_start_s"] == 0.0 and 8.0 <= al["rest_end_s"] <= 11.0
    # roll and pitch: the leveling error is the horizontal accel residual over g (~1.5 mrad)
    assert abs(al["roll_rad"] - s.truth_roll[0]) < 3e-3
    assert abs(al["pitch_rad"] - s.truth_pitch[0]) < 3e-3


def test_window_gps_slow_reads_a_position_only_receiver():
    """Fixes without a velocity: their positions' speed says "moving" at 8 m/s (SPS sigmas),
    but never "slow" (noise), and a fix standing still stays unknown."""
    from navcore.engine.nav_types import GpsData
    from navcore.ins.alignment import window_gps_slow

    n = 30
    t = np.arange(n, dtype=float)
    lat0 = np.radians(45.0)
    north = np.where(t < 15, 0.0, 8.0 * (t - 15))  # standing 15 s, then 8 m/s north
    g = GpsData(t_s=t, lat_rad=lat0 + north / 6.36e6, lon_rad=np.full(n, 0.1), height_m=np.zeros(n),
                vel_n=np.full((n, 3), np.nan), sigma_pos_ned_m=np.full((n, 3), 2.5),
                sigma_vel_ned_m_per_s=np.full((n, 3), np.nan))
    edges = np.arange(0.0, 31.0, 1.0) - 0.5
    w = window_gps_slow(edges, g)
    assert np.all(w[20:28] == 0)  # moving
    assert np.all(w[:12] == -1)  # still: unknown, not "slow" (the positions cannot say)
