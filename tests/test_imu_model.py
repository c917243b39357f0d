"""navcore.imu.model: deterministic errors, stochastic wiring, int16 quantization with carry."""

import numpy as np
import pytest

from navcore.imu.model import INT16_MAX, INT16_MIN, apply_deterministic, apply_imu_errors, error_matrix, quantize
from navcore.imu.profiles import AllanCoeffs, ImuProfile, get_profile

DT = 1.0 / 64.0
LSB_RAD = 2.5e-6


def _profile(**kw) -> ImuProfile:
    base = dict(
        name="test",
        gyro=(AllanCoeffs(),) * 3,
        accel=(AllanCoeffs(),) * 3,
        gyro_bias_rad_per_s=np.array([1e-3, -2e-3, 3e-3]),
        accel_bias_m_per_s2=np.array([0.01, 0.02, -0.03]),
        gyro_scale_ppm=np.array([1000.0, -2000.0, 500.0]),
        accel_scale_ppm=np.array([300.0, 0.0, -400.0]),
        gyro_misalignment_rad=np.array([[0.0, 1e-3, -2e-3], [3e-3, 0.0, 4e-3], [-5e-3, 6e-3, 0.0]]),
        accel_misalignment_rad=np.array([[0.0, -1e-3, 0.0], [0.0, 0.0, 2e-3], [1e-3, 0.0, 0.0]]),
        bias_instability_tau_s=100.0,
    )
    base.update(kw)
    return ImuProfile(**base)


def test_deterministic_unit_axes_give_matrix_columns_plus_bias():
    p = _profile()
    dth = np.eye(3) * 0.01  # 0.01 rad about x, y, z in turn
    dv = np.eye(3) * 0.2
    mth, mdv = apply_deterministic(dth, dv, DT, p)
    for j in range(3):
        col_g = np.zeros(3)
        col_g[j] = 0.01 * (1.0 + p.gyro_scale_ppm[j] * 1e-6)
        for i in range(3):
            if i != j:
                col_g[i] = 0.01 * p.gyro_misalignment_rad[i, j]
        np.testing.assert_allclose(mth[j], col_g + p.gyro_bias_rad_per_s * DT, rtol=0, atol=1e-17)
        col_a = np.zeros(3)
        col_a[j] = 0.2 * (1.0 + p.accel_scale_ppm[j] * 1e-6)
        for i in range(3):
            if i != j:
                col_a[i] = 0.2 * p.accel_misalignment_rad[i, j]
        np.testing.assert_allclose(mdv[j], col_a + p.accel_bias_m_per_s2 * DT, rtol=0, atol=1e-16)


def test_deterministic_zero_input_is_bias_times_dt_and_linear():
    p = _profile()
    z = np.zeros((5, 3))
    mth, mdv = apply_deterministic(z, z, 0.5, p)
    np.testing.assert_array_equal(mth, np.tile(p.gyro_bias_rad_per_s * 0.5, (5, 1)))
    np.testing.assert_array_equal(mdv, np.tile(p.accel_bias_m_per_s2 * 0.5, (5, 1)))
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 7, 3))
    ma, _ = apply_deterministic(a, a, DT, p)
    mb, _ = apply_deterministic(b, b, DT, p)
    mab, _ = apply_deterministic(a + b, a + b, DT, p)
    bias = p.gyro_bias_rad_per_s * DT
    np.testing.assert_allclose(mab - bias, (ma - bias) + (mb - bias), atol=1e-15)


def test_error_matrix_rejects_bad_shapes_and_apply_rejects_bad_input():
    with pytest.raises(ValueError):
        error_matrix(np.zeros(2), np.zeros((3, 3)))
    with pytest.raises(ValueError):
        apply_deterministic(np.zeros((3, 2)), np.zeros((3, 2)), DT, _profile())
    with pytest.raises(ValueError):
        apply_deterministic(np.zeros((3, 3)), np.zeros((3, 3)), 0.0, _profile())


def test_apply_imu_errors_without_noise_terms_is_deterministic():
    p = _profile()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(100, 3)) * 1e-3
    y = rng.normal(size=(100, 3)) * 1e-2
    a = apply_imu_errors(x, y, DT, p, np.random.default_rng(5))
    b = apply_deterministic(x, y, DT, p)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_apply_imu_errors_white_noise_level_and_seed():
    Q_g, Q_a = 1.5e-5, 5e-5
    p = _profile(gyro=(AllanCoeffs(Q=Q_g),) * 3, accel=(AllanCoeffs(Q=Q_a),) * 3)
    n = 200_000
    z = np.zeros((n, 3))
    g1, a1 = apply_imu_errors(z, z, DT, p, np.random.default_rng(42))
    g2, a2 = apply_imu_errors(z, z, DT, p, np.random.default_rng(42))
    np.testing.assert_array_equal(g1, g2)
    np.testing.assert_array_equal(a1, a2)
    # white rate noise of PSD Q^2: per-sample increment std Q sqrt(dt); 200k samples -> 0.3 %
    std_g = (g1 - p.gyro_bias_rad_per_s * DT).std(axis=0)
    std_a = (a1 - p.accel_bias_m_per_s2 * DT).std(axis=0)
    np.testing.assert_allclose(std_g, Q_g * np.sqrt(DT), rtol=0.01)
    np.testing.assert_allclose(std_a, Q_a * np.sqrt(DT), rtol=0.01)


def test_quantize_without_carry_is_plain_rounding():
    rng = np.random.default_rng(3)
    x = rng.uniform(-1000, 1000, size=(1000, 3)) * LSB_RAD
    c, sat = quantize(x, np.full(3, LSB_RAD), carry=False)
    assert c.dtype == np.int16 and not sat.any()
    np.testing.assert_array_equal(c, np.rint(x / LSB_RAD).astype(np.int16))


def test_quantize_carry_keeps_running_sum_within_half_lsb():
    rng = np.random.default_rng(4)
    x = rng.normal(0.0, 3.3, size=(50_000, 3)) * LSB_RAD + 0.37 * LSB_RAD
    lsb = np.full(3, LSB_RAD)
    c, sat = quantize(x, lsb)
    assert not sat.any()
    err = np.cumsum(c * lsb, axis=0) - np.cumsum(x, axis=0)
    assert np.max(np.abs(err)) <= 0.5 * LSB_RAD * (1 + 1e-9)
    # a busy signal leaves a uniform accumulated error: rms LSB / sqrt(12) (IEEE 952 Qz)
    np.testing.assert_allclose(err.std(axis=0), LSB_RAD / np.sqrt(12.0), rtol=0.02)
    # without carry, a constant sub-LSB input is lost entirely; with carry it is not
    const = np.full((640, 3), 0.3 * LSB_RAD)
    c0, _ = quantize(const, lsb, carry=False)
    c1, _ = quantize(const, lsb, carry=True)
    assert c0.sum() == 0
    np.testing.assert_array_equal(c1.sum(axis=0), np.full(3, round(640 * 0.3)))


def test_quantize_saturation_clips_flags_and_drops_excess():
    lsb = np.array([1.0, 1.0, 1.0])
    x = np.array([[40000.0, 0.0, 0.0], [0.4, 0.0, 0.0], [0.4, -40000.5, 0.0], [0.0, 0.4, 10.0]])
    c, sat = quantize(x, lsb)
    np.testing.assert_array_equal(sat, [True, False, True, False])
    assert c[0, 0] == INT16_MAX and c[2, 1] == INT16_MIN
    # the clipped excess is not carried: sample 1 starts from a zero remainder on x
    assert c[1, 0] == 0
    # the x remainder 0.4 of sample 1 carries into sample 2 (0.8 -> 1)
    assert c[2, 0] == 1
    # y's remainder was reset by its saturation in sample 2: 0.4 -> 0
    assert c[3, 1] == 0 and c[3, 2] == 10


def test_quantize_rejects_bad_input():
    with pytest.raises(ValueError):
        quantize(np.zeros((4, 2)), np.ones(3))
    with pytest.raises(ValueError):
        quantize(np.zeros((4, 3)), np.array([1.0, 0.0, 1.0]))
    with pytest.raises(ValueError):
        quantize(np.array([[np.nan, 0.0, 0.0]]), np.ones(3))


def test_table2_profile_through_the_model_has_its_biases():
    p = get_profile("table2")
    n = 64 * 600
    z = np.zeros((n, 3))
    g, a = apply_imu_errors(z, z, DT, p, np.random.default_rng(7))
    # 10 min mean: flicker/random-walk terms of Table II leave < 3e-5 rad/s and 1e-3 m/s^2
    np.testing.assert_allclose(g.mean(axis=0) / DT, p.gyro_bias_rad_per_s, atol=3e-5)
    np.testing.assert_allclose(a.mean(axis=0) / DT, p.accel_bias_m_per_s2, atol=2e-3)
