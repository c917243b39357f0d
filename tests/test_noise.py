"""Noise synthesis: each Allan term against its IEEE Std 952-1997 (Annex C) Allan variance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navcore.imu.allan import allan_deviation, allan_variance_model
from navcore.imu.profiles import PROFILES, TABLE2_ACCEL, TABLE2_GYRO, AllanCoeffs, get_profile
from navcore.imu.noise import allan_noise, flicker_components, gauss_markov_avar, imu_noise

DT_S = 1.0 / 64.0
FLOOR = math.sqrt(2.0 * math.log(2.0) / math.pi)  # 0.664


def test_table2_copied_from_paper():
    # Table II with the paper's decimal commas read as points; "x" -> None.
    assert TABLE2_GYRO[0] == AllanCoeffs(1.504e-6, 1.368e-5, None, 5.617e-7, None)
    assert TABLE2_GYRO[1] == AllanCoeffs(1.655e-6, 1.517e-5, 5.315e-6, None, None)
    assert TABLE2_GYRO[2] == AllanCoeffs(1.668e-6, 1.535e-5, 5.556e-6, 4.892e-7, None)
    assert TABLE2_ACCEL[0] == AllanCoeffs(1.352e-5, 4.734e-5, 4.155e-5, 1.161e-5, None)
    assert TABLE2_ACCEL[1] == AllanCoeffs(1.400e-5, 5.169e-5, 4.713e-5, 7.588e-6, 5.0685e-7)
    assert TABLE2_ACCEL[2] == AllanCoeffs(1.339e-5, 5.688e-5, 4.025e-5, 9.197e-6, 7.4025e-7)


def test_profiles_shapes_and_unknown_name():
    for p in PROFILES.values():
        assert p.gyro_bias_rad_per_s.shape == (3,)
        assert np.all(np.diag(p.gyro_misalignment_rad) == 0.0)
        assert np.all(np.diag(p.accel_misalignment_rad) == 0.0)
    ds = get_profile("datasheet")
    # ADXRS300 0.1 deg/s/sqrt(Hz); ADXL210E 200 ug/sqrt(Hz)
    assert ds.gyro[0].Q == pytest.approx(0.1 * math.pi / 180.0, rel=1e-12)
    assert ds.accel[0].Q == pytest.approx(200e-6 * 9.80665, rel=1e-12)
    with pytest.raises(ValueError, match="datasheet, table2"):
        get_profile("nope")


def test_same_seed_same_bytes_different_seed_differs():
    p = get_profile("table2")
    a1, v1 = imu_noise(5000, DT_S, p, np.random.default_rng(7))
    a2, v2 = imu_noise(5000, DT_S, p, np.random.default_rng(7))
    a3, _ = imu_noise(5000, DT_S, p, np.random.default_rng(8))
    assert a1.tobytes() == a2.tobytes() and v1.tobytes() == v2.tobytes()
    assert not np.array_equal(a1, a3)


def test_quantization_term_is_bounded_white_angle_of_std_qz():
    qz = 2.0e-6
    n = 400_000
    d = allan_noise(n, DT_S, AllanCoeffs(Qz=qz), np.random.default_rng(1))
    theta = np.cumsum(d)
    # accumulated angle error = Qz (u_k - u_0): white with std Qz about a constant, no drift
    assert np.std(theta) == pytest.approx(qz, rel=0.01)
    assert abs(np.mean(theta[: n // 2]) - np.mean(theta[n // 2 :])) < 0.02 * qz
    ad = allan_deviation(d, DT_S)
    expected = math.sqrt(3.0) * qz / ad.tau_s
    sel = ad.edf > 100
    assert np.all(np.abs(ad.adev[sel] / expected[sel] - 1.0) < 0.03)


def test_white_rate_term():
    q = 1.5e-5
    d = allan_noise(64 * 3600, DT_S, AllanCoeffs(Q=q), np.random.default_rng(2))
    assert np.std(d) == pytest.approx(q * math.sqrt(DT_S), rel=0.01)
    ad = allan_deviation(d, DT_S)
    sel = ad.tau_s <= 30.0
    assert np.all(np.abs(ad.adev[sel] / (q / np.sqrt(ad.tau_s[sel])) - 1.0) < 0.05)


def test_rate_ramp_term_is_exact():
    r = 7.0e-7
    n = 20_000
    d = allan_noise(n, DT_S, AllanCoeffs(R=r), np.random.default_rng(3))
    t_end = n * DT_S
    assert np.sum(d) == pytest.approx(0.5 * r * t_end**2, rel=1e-12)  # integral of R t
    ad = allan_deviation(d, DT_S)
    np.testing.assert_allclose(ad.adev, r * ad.tau_s / math.sqrt(2.0), rtol=1e-7)


def test_rate_random_walk_term():
    # mean Allan variance of 24 independent 30-min realizations (one realization at long tau
    # has only tens of degrees of freedom)
    k = 1.0e-5
    rng = np.random.default_rng(4)
    taus = np.array([2.0, 8.0, 32.0, 128.0])
    avars = [allan_deviation(allan_noise(64 * 1800, DT_S, AllanCoeffs(K=k), rng), DT_S, taus=taus).avar for _ in range(24)]
    ratio = np.sqrt(np.mean(avars, axis=0) / (k**2 * taus / 3.0))
    assert np.all(np.abs(ratio - 1.0) < 0.1), ratio


def test_gauss_markov_avar_limits():
    sigma, T = 2.0e-5, 50.0
    tau_short = np.array([0.05, 0.1])
    tau_long = np.array([5e4, 1e5])
    # tau << T: rate random walk with K^2 = 2 sigma^2 / T
    np.testing.assert_allclose(gauss_markov_avar(tau_short, T, sigma), 2 * sigma**2 * tau_short / (3 * T), rtol=2e-3)
    # tau >> T: white rate noise with Q^2 = 2 sigma^2 T
    np.testing.assert_allclose(gauss_markov_avar(tau_long, T, sigma), 2 * sigma**2 * T / tau_long, rtol=2e-3)


def test_flicker_components_give_flat_floor_analytically():
    b, tau_max = 5.0e-6, 1000.0
    T_s, sig = flicker_components(b, DT_S, tau_max)
    for lo, hi, tol in ((30 * DT_S, tau_max / 3, 0.05), (100 * DT_S, tau_max / 10, 0.015)):
        tau = np.logspace(math.log10(lo), math.log10(hi), 60)
        avar = sum(gauss_markov_avar(tau, T, s) for T, s in zip(T_s, sig))
        ratio = np.sqrt(avar) / (FLOOR * b)
        assert np.all(np.abs(ratio - 1.0) < tol), ratio


def test_flicker_term_simulated_floor():
    b = 5.0e-6
    d = allan_noise(64 * 7200, DT_S, AllanCoeffs(B=b), np.random.default_rng(5), flicker_tau_max_s=3000.0)
    ad = allan_deviation(d, DT_S)
    sel = (ad.tau_s >= 1.0) & (ad.tau_s <= 300.0)
    ratio = ad.adev[sel] / (FLOOR * b)
    assert np.all(np.abs(ratio - 1.0) < 0.12), ratio


def test_imu_noise_axes_follow_profile():
    p = get_profile("table2")
    dth, dv = imu_noise(64 * 600, DT_S, p, np.random.default_rng(6))
    assert dth.shape == (64 * 600, 3) and dv.shape == (64 * 600, 3)
    for arr, coeffs in ((dth, p.gyro), (dv, p.accel)):
        for i in range(3):
            ad = allan_deviation(arr[:, i], DT_S, taus=[DT_S, 4 * DT_S])
            model = np.sqrt(allan_variance_model(ad.tau_s, coeffs[i]))
            np.testing.assert_allclose(ad.adev, model, rtol=0.02)
