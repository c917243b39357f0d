"""Rotations: round trips, composition, analytic values and small-angle behaviour."""

import numpy as np
import pytest

from navcore.ins import rotations as R

ATOL_RAD = 1e-12
rng = np.random.default_rng(7)


def _random_quats(n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_dcm_from_euler_is_zyx_product():
    for roll, pitch, yaw in [(0.1, -0.4, 2.9), (-2.0, 1.2, -0.3), (0.0, 0.0, 0.0)]:
        C = R.dcm_from_euler(roll, pitch, yaw)
        np.testing.assert_allclose(C, _rz(yaw) @ _ry(pitch) @ _rx(roll), atol=1e-15)


def test_analytic_quaternion_and_rotation():
    # 90 deg yaw: body x (forward) points east
    q = R.quat_from_euler(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)
    np.testing.assert_allclose(R.quat_rotate(q, np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(R.dcm_from_quat(q) @ [1.0, 0, 0], [0, 1, 0], atol=1e-15)
    # rotation vector pi/2 about z is the same rotation
    np.testing.assert_allclose(R.quat_from_rotvec(np.array([0, 0, np.pi / 2])), q, atol=1e-15)
    # skew is the cross product
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(R.skew(a) @ b, np.cross(a, b), atol=1e-15)


def test_quat_mult_is_composition_of_dcms():
    qa = _random_quats(50)
    qb = _random_quats(50)
    qab = R.quat_mult_batch(qa, qb)
    Ca = R.dcm_from_quat_batch(qa)
    Cb = R.dcm_from_quat_batch(qb)
    np.testing.assert_allclose(R.dcm_from_quat_batch(qab), Ca @ Cb, atol=1e-14)
    # conjugate is the inverse
    ident = R.quat_mult_batch(qa, R.quat_conj_batch(qa))
    np.testing.assert_allclose(ident, np.tile([1.0, 0, 0, 0], (50, 1)), atol=1e-15)
    # q v q* equals C v
    v = rng.normal(size=(50, 3))
    np.testing.assert_allclose(
        R.quat_rotate_batch(qa, v), np.einsum("nij,nj->ni", Ca, v), atol=1e-14
    )
    # explicit Hamilton product via the quaternion <-> 4x4 matrix form
    p, q = qa[0], qb[0]
    Lp = np.array(
        [
            [p[0], -p[1], -p[2], -p[3]],
            [p[1], p[0], -p[3], p[2]],
            [p[2], p[3], p[0], -p[1]],
            [p[3], -p[2], p[1], p[0]],
        ]
    )
    np.testing.assert_allclose(R.quat_mult(p, q), Lp @ q, atol=1e-15)


def test_quat_dcm_round_trip_all_branches():
    q = _random_quats(400)
    # rotations of ~180 deg about each axis exercise every Shepperd pivot
    q = np.vstack([q, [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1e-9, 0.6, 0.8, 0]]])
    q = R.quat_normalize_batch(q)
    q2 = R.quat_from_dcm_batch(R.dcm_from_quat_batch(q))
    # same rotation; q and -q are one rotation, both normalised to w >= 0
    dots = np.abs(np.sum(q * q2, axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(q2, axis=1), 1.0, atol=1e-15)


def test_euler_round_trip_generic():
    n = 300
    roll = rng.uniform(-np.pi, np.pi, n)
    pitch = rng.uniform(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, n)
    yaw = rng.uniform(-np.pi, np.pi, n)
    e = R.euler_from_dcm_batch(R.dcm_from_euler_batch(roll, pitch, yaw))
    np.testing.assert_allclose(e[:, 1], pitch, atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (e[:, 0] - roll))), 0, atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (e[:, 2] - yaw))), 0, atol=1e-12)
    # through quaternions too
    eq = R.euler_from_quat_batch(R.quat_from_euler_batch(roll, pitch, yaw))
    np.testing.assert_allclose(np.angle(np.exp(1j * (eq - e))), 0, atol=1e-12)
    # quaternion and DCM paths describe the same matrix
    np.testing.assert_allclose(
        R.dcm_from_quat_batch(R.quat_from_euler_batch(roll, pitch, yaw)),
        R.dcm_from_euler_batch(roll, pitch, yaw),
        atol=1e-14,
    )


def test_yaw_wrapped_to_half_open_interval():
    e = R.euler_from_dcm(R.dcm_from_euler(0.0, 0.0, np.pi))
    assert e[2] == pytest.approx(np.pi, abs=1e-15)
    e = R.euler_from_dcm(R.dcm_from_euler(0.0, 0.0, -np.pi))
    assert -np.pi < e[2] <= np.pi


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_euler_near_and_at_gimbal_lock(sign):
    # close to +-90 deg pitch the angles still come back (error grows like eps / cos)
    for dp in [1e-3, 1e-6]:
        pitch = sign * (np.pi / 2 - dp)
        e = R.euler_from_dcm(R.dcm_from_euler(0.3, pitch, -1.1))
        assert e[1] == pytest.approx(pitch, abs=1e-12)
        tol = 1e-15 / dp * 10
        assert e[0] == pytest.approx(0.3, abs=tol)
        assert e[2] == pytest.approx(-1.1, abs=tol)
    # exactly at 90 deg: roll set to 0, the matrix is reproduced
    C = R.dcm_from_euler(0.3, sign * np.pi / 2, -1.1)
    e = R.euler_from_dcm(C)
    assert e[0] == 0.0
    assert e[1] == pytest.approx(sign * np.pi / 2, abs=1e-12)
    np.testing.assert_allclose(R.dcm_from_euler(e[0], e[1], e[2]), C, atol=1e-12)
    # and the combination that is observable is right: yaw - roll (+90) or yaw + roll (-90)
    expected = -1.1 - 0.3 if sign > 0 else -1.1 + 0.3
    assert np.angle(np.exp(1j * (e[2] - expected))) == pytest.approx(0.0, abs=1e-12)


def test_rotvec_round_trip_including_tiny_and_large_angles():
    axes = rng.normal(size=(60, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [np.logspace(-14, -4.5, 20), np.logspace(-4.2, 0, 20), np.linspace(1.0, np.pi - 1e-6, 20)]
    )
    phi = axes * angles[:, None]
    q = R.quat_from_rotvec_batch(phi)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    phi2 = R.rotvec_from_quat_batch(q)
    # relative accuracy holds down to the tiniest angle
    np.testing.assert_allclose(phi2, phi, rtol=1e-12, atol=1e-300)
    # small-angle series and closed form agree across the switch-over
    a = 1e-4
    for eps in (-1e-12, 1e-12):
        v = np.array([a + eps, 0.0, 0.0])
        q_small = R.quat_from_rotvec(v)
        exact = np.array([np.cos((a + eps) / 2), np.sin((a + eps) / 2), 0, 0])
        np.testing.assert_allclose(q_small, exact, atol=1e-17)


def test_rotvec_dcm_rodrigues():
    phi = np.array([0.3, -0.5, 0.9])
    th = np.linalg.norm(phi)
    K = R.skew(phi / th)
    C = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
    np.testing.assert_allclose(R.dcm_from_rotvec(phi), C, atol=1e-15)
    np.testing.assert_allclose(R.rotvec_from_dcm(C), phi, atol=1e-14)


def test_quaternion_frame_chain():
    # C_ab @ C_bc == C_ac and q_ab (x) q_bc == q_ac for Euler-built frames
    q_ab = R.quat_from_euler(0.2, -0.7, 1.9)
    q_bc = R.quat_from_euler(-1.3, 0.4, -2.5)
    C_ac = R.dcm_from_quat(q_ab) @ R.dcm_from_quat(q_bc)
    q_ac = R.quat_mult(q_ab, q_bc)
    np.testing.assert_allclose(R.dcm_from_quat(q_ac), C_ac, atol=1e-14)
    np.testing.assert_allclose(R.quat_from_dcm(C_ac), R.quat_normalize(q_ac), atol=1e-14)
    v_c = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(
        R.quat_rotate(q_ab, R.quat_rotate(q_bc, v_c)), C_ac @ v_c, atol=1e-14
    )


def test_skew_batch_and_normalize_sign():
    v = rng.normal(size=(5, 3))
    S = R.skew_batch(v)
    np.testing.assert_allclose(S, -np.transpose(S, (0, 2, 1)), atol=0)
    q = R.quat_normalize(np.array([-2.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(q, [1.0, 0, 0, 0], atol=0)


def test_rotvec_from_dcm_batch_matches_single():
    phi = rng.normal(size=(20, 3))
    C = np.array([R.dcm_from_rotvec(p) for p in phi])
    out = R.rotvec_from_dcm_batch(C)
    for i in range(20):
        np.testing.assert_allclose(out[i], R.rotvec_from_dcm(C[i]), atol=0)
        np.testing.assert_allclose(R.dcm_from_rotvec(out[i]), C[i], atol=1e-14)
