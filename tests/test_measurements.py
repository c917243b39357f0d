"""navcore.filters.measurements: the zero angular rate update against its nonlinear model."""

import numpy as np
import pytest

from navcore.ins.earth import OMEGA_IE_RAD_PER_S, omega_ie_n
from navcore.filters.kalman import LAYOUT_EKF15, LAYOUT_KF2
from navcore.filters.measurements import zaru_meas
from navcore.ins.rotations import dcm_from_euler, skew

LAT = np.deg2rad(48.0)


def _rot(phi):
    # exact rotation matrix of a rotation vector (Rodrigues)
    a = np.linalg.norm(phi)
    K = skew(phi / a)
    return np.eye(3) + np.sin(a) * K + (1.0 - np.cos(a)) * K @ K


def test_zaru_true_rate_gives_zero_innovation():
    """A perfect gyro at rest with the true attitude measures C_bn omega_ie: z = 0."""
    C = dcm_from_euler(0.02, -0.05, 2.1)
    w_b = C.T @ omega_ie_n(LAT)
    z, H, R = zaru_meas(LAYOUT_EKF15, w_b, C, LAT, np.full(3, 1e-5))
    np.testing.assert_allclose(z, 0.0, atol=1e-18)
    np.testing.assert_allclose(np.diag(R), 1e-10)
    assert abs(np.linalg.norm(omega_ie_n(LAT)) - OMEGA_IE_RAD_PER_S) < 1e-15


def test_zaru_linear_model_matches_nonlinear_errors():
    """Residual bias b and attitude error psi (C_nb_ins = exp([psi x]) C_nb): the innovation
    of the exact model equals H x to second order in psi."""
    C_true = dcm_from_euler(0.03, 0.01, -0.7)
    b = np.array([2e-5, -3e-5, 5e-5])
    psi = np.array([1e-3, -2e-3, 0.02])
    C_ins = _rot(psi) @ C_true
    w_meas = C_true.T @ omega_ie_n(LAT) + b
    z, H, R = zaru_meas(LAYOUT_EKF15, w_meas, C_ins, LAT, np.full(3, 1e-5))
    x = np.zeros(15)
    x[9:12] = b
    x[6:9] = psi
    # second-order remainder: Omega |psi|^2 / 2 ~ 1.5e-8 rad/s
    np.testing.assert_allclose(z, H @ x, atol=2e-8)
    # the attitude part is what the bias-only model would miss
    assert np.max(np.abs(z - b)) > 20 * 2e-8
    np.testing.assert_allclose(H[:, 9:12], np.eye(3))
    np.testing.assert_allclose(H[:, 6:9], -C_ins.T @ skew(omega_ie_n(LAT)), atol=1e-20)
    assert np.all(H[:, 0:6] == 0.0) and np.all(H[:, 12:15] == 0.0)


def test_zaru_kf2_layout_fills_drift_and_tilt_columns():
    """KF2 [Tn, Te, eVN, eVE, eVD, Gbx, Gby, Gbz, Abx, Aby, Abz]: drift columns 5..7 = I, tilts 0..1 the
    N, E columns of the attitude coupling, no yaw state."""
    C = dcm_from_euler(0.0, 0.0, 0.4)
    z, H, R = zaru_meas(LAYOUT_KF2, C.T @ omega_ie_n(LAT) + 1e-4, C, LAT, np.full(3, 2e-5))
    assert H.shape == (3, 11)
    np.testing.assert_allclose(H[:, 5:8], np.eye(3))
    assert np.all(H[:, 8:11] == 0.0)  # the accelerometer bias of the extension: no rate
    np.testing.assert_allclose(H[:, 0:2], (-C.T @ skew(omega_ie_n(LAT)))[:, 0:2], atol=1e-20)
    assert np.all(H[:, 2:5] == 0.0)
    np.testing.assert_allclose(z, 1e-4, atol=1e-15)


def test_correlated_constraint_variance_holds_the_posterior_at_the_constraint():
    """One scalar update with R = correlated_constraint_variance(p, s) leaves the posterior
    variance p R / (p + R) = s^2 exactly; repeated updates leave it there; a prior already
    below s^2 gets no update (inf)."""
    from navcore.filters.measurements import correlated_constraint_variance

    s = 3.0
    for p in (9.0001, 10.0, 50.0, 1e4):
        R = correlated_constraint_variance(p, s)
        assert p * R / (p + R) == pytest.approx(s * s, rel=1e-9)
    assert correlated_constraint_variance(s * s, s) == np.inf
    assert correlated_constraint_variance(4.0, s) == np.inf
    # a chain: predict (no process noise), update: the variance stays at s^2 after the first
    p = 100.0
    for _ in range(5):
        R = correlated_constraint_variance(p, s)
        p = p if not np.isfinite(R) else p * R / (p + R)
    assert p == pytest.approx(s * s, rel=1e-9)
