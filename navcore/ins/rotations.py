"""Rotations: Hamilton quaternions (scalar first), direction cosine matrices, Euler ZYX
angles, rotation vectors and the skew-symmetric matrix.

Conventions (see :mod:`navcore`): ``q_nb`` is the quaternion of ``C_nb``, so
``v_n = C_nb @ v_b = q_nb ⊗ [0, v_b] ⊗ q_nb*``; composition follows the letters,
``C_ac = C_ab @ C_bc`` and ``q_ac = q_ab ⊗ q_bc``. Euler angles are (roll, pitch, yaw),
``C_nb = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.

References
----------
.. [Groves] P. D. Groves, "Principles of GNSS, Inertial, and Multisensor Integrated
   Navigation Systems", 2nd ed., 2013, §2.2 (Euler angles, coordinate transformation
   matrix, quaternion, rotation vector) and Appendix E (quaternion algebra).
.. [Shepperd] S. W. Shepperd, "Quaternion from rotation matrix", J. Guidance and Control
   1(3), 1978, pp. 223-224.
.. [Savage] P. G. Savage, "Strapdown Analytics", 2nd ed., 2007, §3.2.2 (rotation vector to
   quaternion, series for small angles).

Single-item functions are ``numba.njit(cache=True)`` and may be called from other kernels;
``*_batch`` functions take and return time-first arrays ``(N, ...)``.
"""

import numpy as np
from numba import njit

# Below this angle (rad) the rotation-vector functions use their Taylor series: with
# |phi| < 1e-4 the first omitted term is < 1e-20 relative, far below double precision.
_SMALL_ANGLE_RAD = 1e-4

# Below this angle (rad) quat_from_rotvec_into evaluates cos(a/2) and sin(a/2)/a by their
# series to the 10th power of a (one IMU interval's rotation is far below it: 0.2 rad in
# 1/64 s is 730 deg/s); the first omitted term is < 3e-21 relative.
_SERIES_ANGLE_RAD = 0.2

# cos(pitch) below this value is treated as gimbal lock in euler_from_dcm (|pitch| within
# ~2e-4 arcsec of 90 deg), where roll and yaw are no longer separable.
_GIMBAL_LOCK_COS = 1e-9


# --- quaternion algebra -------------------------------------------------------------------
@njit(cache=True)
def quat_mult_s(p0, p1, p2, p3, q0, q1, q2, q3):
    """:func:`quat_mult` on scalar components, returning the tuple ``(w, x, y, z)`` (the
    allocation-free core for kernels)."""
    return (p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
            p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
            p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
            p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0)


@njit(cache=True)
def quat_mult_into(p, q, out):
    """:func:`quat_mult` written into ``out`` (shape (4,), may alias ``p`` or ``q``)."""
    out[0], out[1], out[2], out[3] = quat_mult_s(p[0], p[1], p[2], p[3], q[0], q[1], q[2], q[3])


@njit(cache=True)
def quat_mult(p, q):
    """Hamilton product ``p ⊗ q`` (scalar first; [Groves] Appendix E).

    Parameters
    ----------
    p, q : ndarray, shape (4,)
        Quaternions ``[w, x, y, z]``.

    Returns
    -------
    ndarray, shape (4,)
        ``p ⊗ q``; with ``p = q_ab`` and ``q = q_bc`` this is ``q_ac``.
    """
    r = np.empty(4)
    quat_mult_into(p, q, r)
    return r


@njit(cache=True)
def quat_conj(q):
    """Conjugate ``q* = [w, -x, -y, -z]`` (the inverse of a unit quaternion: ``q_ba``).

    Parameters
    ----------
    q : ndarray, shape (4,)

    Returns
    -------
    ndarray, shape (4,)
    """
    r = np.empty(4)
    r[0] = q[0]
    r[1] = -q[1]
    r[2] = -q[2]
    r[3] = -q[3]
    return r


@njit(cache=True)
def quat_normalize_s(w, x, y, z):
    """:func:`quat_normalize` on scalar components, returning the tuple ``(w, x, y, z)``
    (the operations of :func:`quat_normalize_into`, for kernels' per-sample loops: arrays
    passed to a call there cost atomic reference counting)."""
    n = np.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return w / n, x / n, y / n, z / n


@njit(cache=True)
def quat_normalize_into(q, out):
    """:func:`quat_normalize` written into ``out`` (shape (4,), may be ``q`` itself)."""
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0.0:
        n = -n
    for i in range(4):
        out[i] = q[i] / n


@njit(cache=True)
def quat_normalize(q):
    """Unit quaternion ``q / |q|`` with a non-negative scalar part (canonical sign).

    Parameters
    ----------
    q : ndarray, shape (4,)
        Non-zero quaternion.

    Returns
    -------
    ndarray, shape (4,)
    """
    r = np.empty(4)
    quat_normalize_into(q, r)
    return r


@njit(cache=True)
def quat_rotate_s(q, vx, vy, vz):
    """:func:`quat_rotate` of the vector ``(vx, vy, vz)``, returning a tuple (the
    allocation-free core for kernels); ``q`` (4,) array."""
    return quat_rotate_ss(q[0], q[1], q[2], q[3], vx, vy, vz)


@njit(cache=True)
def quat_rotate_ss(w, ux, uy, uz, vx, vy, vz):
    """:func:`quat_rotate` of the vector ``(vx, vy, vz)`` by the quaternion
    ``(w, ux, uy, uz)``, scalars in and out (for kernels' per-sample loops)."""
    # v' = v + 2 w (u x v) + 2 u x (u x v), u = vector part (expansion of q v q*)
    tx = 2.0 * (uy * vz - uz * vy)
    ty = 2.0 * (uz * vx - ux * vz)
    tz = 2.0 * (ux * vy - uy * vx)
    return (vx + w * tx + (uy * tz - uz * ty),
            vy + w * ty + (uz * tx - ux * tz),
            vz + w * tz + (ux * ty - uy * tx))


@njit(cache=True)
def quat_rotate_into(q, v, out):
    """:func:`quat_rotate` written into ``out`` (shape (3,), may alias ``v``)."""
    out[0], out[1], out[2] = quat_rotate_s(q, v[0], v[1], v[2])


@njit(cache=True)
def quat_rotate(q, v):
    """Rotate a vector: ``q ⊗ [0, v] ⊗ q*`` = ``C(q) @ v`` (``q_nb``, ``v_b`` -> ``v_n``).

    Parameters
    ----------
    q : ndarray, shape (4,)
        Unit quaternion.
    v : ndarray, shape (3,)

    Returns
    -------
    ndarray, shape (3,)
    """
    r = np.empty(3)
    quat_rotate_into(q, v, r)
    return r


# --- rotation vector ----------------------------------------------------------------------
@njit(cache=True)
def quat_from_rotvec_into(phi, out):
    """:func:`quat_from_rotvec` written into ``out`` (shape (4,))."""
    out[0], out[1], out[2], out[3] = quat_from_rotvec_s(phi[0], phi[1], phi[2])


@njit(cache=True)
def quat_from_rotvec_s(x, y, z):
    """:func:`quat_from_rotvec` of the rotation vector ``(x, y, z)`` (rad), returning the
    tuple ``(w, x, y, z)`` (the allocation-free core for kernels)."""
    a2 = x * x + y * y + z * z
    if a2 < _SERIES_ANGLE_RAD * _SERIES_ANGLE_RAD:
        # cos(a/2) = sum (-u)^k / (2k)!, sin(a/2)/a = 1/2 sum (-u)^k / (2k+1)!, u = a^2/4,
        # to k = 5 (Horner); the first omitted term is u^6/12! < 3e-21 for a < 0.2 rad
        u = 0.25 * a2
        c = 1.0 - u * (1.0 / 2.0 - u * (1.0 / 24.0 - u * (1.0 / 720.0 - u * (1.0 / 40320.0
                                                                          - u / 3628800.0))))
        s = 0.5 * (1.0 - u * (1.0 / 6.0 - u * (1.0 / 120.0 - u * (1.0 / 5040.0 - u * (1.0 / 362880.0
                                                                                  - u / 39916800.0)))))
    else:
        a = np.sqrt(a2)
        c = np.cos(0.5 * a)
        s = np.sin(0.5 * a) / a
    return c, s * x, s * y, s * z


@njit(cache=True)
def quat_from_rotvec(phi):
    """Quaternion of a rotation vector, [Savage] §3.2.2.

    ``q = [cos(|phi|/2), phi sin(|phi|/2) / |phi|]``; for ``|phi| < 1e-4`` the series
    ``sin(a/2)/a = 1/2 - a^2/48 + a^4/3840`` and ``cos(a/2) = 1 - a^2/8 + a^4/384``.

    Parameters
    ----------
    phi : ndarray, shape (3,)
        Rotation vector (rad): axis times angle.

    Returns
    -------
    ndarray, shape (4,)
        Unit quaternion.
    """
    q = np.empty(4)
    quat_from_rotvec_into(phi, q)
    return q


@njit(cache=True)
def rotvec_from_quat(q):
    """Rotation vector of a unit quaternion (shortest rotation, angle in [0, pi]).

    ``phi = u * 2 atan2(|u|, w) / |u|`` after choosing the sign with ``w >= 0``; for
    ``|u| < 1e-4 |w|`` the series ``2 atan(t)/(t w) = (2/w)(1 - t^2/3 + t^4/5)``, t = |u|/w.

    Parameters
    ----------
    q : ndarray, shape (4,)
        Unit quaternion.

    Returns
    -------
    ndarray, shape (3,)
        Rotation vector (rad).
    """
    w = q[0]
    x, y, z = q[1], q[2], q[3]
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = np.sqrt(x * x + y * y + z * z)
    if s < _SMALL_ANGLE_RAD * w:
        t2 = (s / w) ** 2
        k = 2.0 / w * (1.0 - t2 / 3.0 + t2 * t2 / 5.0)
    else:
        k = 2.0 * np.arctan2(s, w) / s
    r = np.empty(3)
    r[0] = k * x
    r[1] = k * y
    r[2] = k * z
    return r


@njit(cache=True)
def skew(v):
    """Skew-symmetric (cross-product) matrix: ``skew(a) @ b == a x b``, [Groves] §2.3.

    Parameters
    ----------
    v : ndarray, shape (3,)

    Returns
    -------
    ndarray, shape (3, 3)
    """
    S = np.zeros((3, 3))
    S[0, 1] = -v[2]
    S[0, 2] = v[1]
    S[1, 0] = v[2]
    S[1, 2] = -v[0]
    S[2, 0] = -v[1]
    S[2, 1] = v[0]
    return S


# --- DCM <-> quaternion -------------------------------------------------------------------
@njit(cache=True)
def dcm_from_quat(q):
    """Direction cosine matrix of a unit quaternion, [Groves] §2.2.3.

    Parameters
    ----------
    q : ndarray, shape (4,)
        ``q_ab`` (unit).

    Returns
    -------
    ndarray, shape (3, 3)
        ``C_ab``.
    """
    C = np.empty((3, 3))
    (C[0, 0], C[0, 1], C[0, 2], C[1, 0], C[1, 1], C[1, 2],
     C[2, 0], C[2, 1], C[2, 2]) = dcm_from_quat_s(q[0], q[1], q[2], q[3])
    return C


@njit(cache=True)
def dcm_from_quat_s(w, x, y, z):
    """:func:`dcm_from_quat` on scalar components, returning the nine elements row by row
    ``(C00, C01, C02, C10, ..., C22)`` (the allocation-free core for kernels)."""
    return (w * w + x * x - y * y - z * z,
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
            2.0 * (x * y + w * z),
            w * w - x * x + y * y - z * z,
            2.0 * (y * z - w * x),
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            w * w - x * x - y * y + z * z)


@njit(cache=True)
def quat_from_dcm(C):
    """Unit quaternion of a rotation matrix by Shepperd's method [Shepperd].

    The largest of ``4w^2, 4x^2, 4y^2, 4z^2`` (from the trace and diagonal) is taken as
    the pivot, which keeps the division well conditioned for every rotation.

    Parameters
    ----------
    C : ndarray, shape (3, 3)
        ``C_ab`` (orthonormal).

    Returns
    -------
    ndarray, shape (4,)
        ``q_ab`` with ``w >= 0``.
    """
    tr = C[0, 0] + C[1, 1] + C[2, 2]
    q = np.empty(4)
    if tr >= C[0, 0] and tr >= C[1, 1] and tr >= C[2, 2]:
        s = 2.0 * np.sqrt(1.0 + tr)  # 4 w
        q[0] = 0.25 * s
        q[1] = (C[2, 1] - C[1, 2]) / s
        q[2] = (C[0, 2] - C[2, 0]) / s
        q[3] = (C[1, 0] - C[0, 1]) / s
    elif C[0, 0] >= C[1, 1] and C[0, 0] >= C[2, 2]:
        s = 2.0 * np.sqrt(1.0 + 2.0 * C[0, 0] - tr)  # 4 x
        q[0] = (C[2, 1] - C[1, 2]) / s
        q[1] = 0.25 * s
        q[2] = (C[0, 1] + C[1, 0]) / s
        q[3] = (C[0, 2] + C[2, 0]) / s
    elif C[1, 1] >= C[2, 2]:
        s = 2.0 * np.sqrt(1.0 + 2.0 * C[1, 1] - tr)  # 4 y
        q[0] = (C[0, 2] - C[2, 0]) / s
        q[1] = (C[0, 1] + C[1, 0]) / s
        q[2] = 0.25 * s
        q[3] = (C[1, 2] + C[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + 2.0 * C[2, 2] - tr)  # 4 z
        q[0] = (C[1, 0] - C[0, 1]) / s
        q[1] = (C[0, 2] + C[2, 0]) / s
        q[2] = (C[1, 2] + C[2, 1]) / s
        q[3] = 0.25 * s
    return quat_normalize(q)


@njit(cache=True)
def dcm_from_rotvec(phi):
    """Rotation matrix of a rotation vector (Rodrigues), via :func:`quat_from_rotvec`.

    Parameters
    ----------
    phi : ndarray, shape (3,)
        Rotation vector (rad).

    Returns
    -------
    ndarray, shape (3, 3)
    """
    return dcm_from_quat(quat_from_rotvec(phi))


@njit(cache=True)
def rotvec_from_dcm(C):
    """Rotation vector of a rotation matrix, via :func:`quat_from_dcm`.

    Parameters
    ----------
    C : ndarray, shape (3, 3)

    Returns
    -------
    ndarray, shape (3,)
        Rotation vector (rad), angle in [0, pi].
    """
    return rotvec_from_quat(quat_from_dcm(C))


# --- Euler ZYX ----------------------------------------------------------------------------
@njit(cache=True)
def dcm_from_euler(roll, pitch, yaw):
    """``C_nb = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` from Euler ZYX angles, [Groves] §2.2.2
    (transposed: Groves writes ``C_bn``).

    Parameters
    ----------
    roll, pitch, yaw : float
        Euler angles (rad).

    Returns
    -------
    ndarray, shape (3, 3)
        ``C_nb`` (body to NED).
    """
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    sy, cy = np.sin(yaw), np.cos(yaw)
    C = np.empty((3, 3))
    C[0, 0] = cp * cy
    C[0, 1] = -cr * sy + sr * sp * cy
    C[0, 2] = sr * sy + cr * sp * cy
    C[1, 0] = cp * sy
    C[1, 1] = cr * cy + sr * sp * sy
    C[1, 2] = -sr * cy + cr * sp * sy
    C[2, 0] = -sp
    C[2, 1] = sr * cp
    C[2, 2] = cr * cp
    return C


@njit(cache=True)
def _wrap_pi(a):
    # atan2 can return -pi exactly; the convention is (-pi, pi]
    if a <= -np.pi:
        return a + 2.0 * np.pi
    return a


@njit(cache=True)
def euler_from_dcm(C):
    """Euler ZYX angles (roll, pitch, yaw) of ``C_nb``, [Groves] §2.2.2.

    ``roll = atan2(C21, C22)``, ``pitch = atan2(-C20, sqrt(C21^2 + C22^2))`` (accurate near
    +-90 deg, unlike ``asin``), ``yaw = atan2(C10, C00)``. At gimbal lock
    (``cos(pitch) < 1e-9``) only ``yaw -+ roll`` is defined: roll is set to 0 and
    ``yaw = atan2(-C01, C11)``, so ``dcm_from_euler(*euler_from_dcm(C))`` reproduces ``C``.

    Parameters
    ----------
    C : ndarray, shape (3, 3)
        ``C_nb``.

    Returns
    -------
    ndarray, shape (3,)
        ``[roll, pitch, yaw]`` (rad); roll and yaw in (-pi, pi], pitch in [-pi/2, pi/2].
    """
    e = np.empty(3)
    e[0], e[1], e[2] = euler_from_dcm_s(C[0, 0], C[0, 1], C[1, 0], C[1, 1], C[2, 0], C[2, 1], C[2, 2])
    return e


@njit(cache=True)
def euler_from_dcm_s(c00, c01, c10, c11, c20, c21, c22):
    """:func:`euler_from_dcm` from the seven elements it uses, returning the tuple
    ``(roll, pitch, yaw)`` (the allocation-free core for kernels)."""
    cp = np.sqrt(c21 * c21 + c22 * c22)
    pitch = np.arctan2(-c20, cp)
    if cp < _GIMBAL_LOCK_COS:
        return 0.0, pitch, _wrap_pi(np.arctan2(-c01, c11))
    return _wrap_pi(np.arctan2(c21, c22)), pitch, _wrap_pi(np.arctan2(c10, c00))


@njit(cache=True)
def quat_from_euler(roll, pitch, yaw):
    """``q_nb = q_z(yaw) ⊗ q_y(pitch) ⊗ q_x(roll)`` in closed form, [Groves] §2.2.3.

    Parameters
    ----------
    roll, pitch, yaw : float
        Euler angles (rad).

    Returns
    -------
    ndarray, shape (4,)
        ``q_nb`` (unit, ``w >= 0``).
    """
    sr, cr = np.sin(0.5 * roll), np.cos(0.5 * roll)
    sp, cp = np.sin(0.5 * pitch), np.cos(0.5 * pitch)
    sy, cy = np.sin(0.5 * yaw), np.cos(0.5 * yaw)
    q = np.empty(4)
    q[0] = cr * cp * cy + sr * sp * sy
    q[1] = sr * cp * cy - cr * sp * sy
    q[2] = cr * sp * cy + sr * cp * sy
    q[3] = cr * cp * sy - sr * sp * cy
    return quat_normalize(q)


@njit(cache=True)
def euler_from_quat(q):
    """Euler ZYX angles of ``q_nb`` (through :func:`dcm_from_quat`, :func:`euler_from_dcm`).

    Parameters
    ----------
    q : ndarray, shape (4,)
        ``q_nb`` (unit).

    Returns
    -------
    ndarray, shape (3,)
        ``[roll, pitch, yaw]`` (rad).
    """
    return euler_from_dcm(dcm_from_quat(q))


# --- batch variants: time-first (N, ...) --------------------------------------------------
@njit(cache=True)
def quat_mult_batch(p, q):
    """Row-wise :func:`quat_mult`. p, q: (N, 4) -> (N, 4)."""
    n = p.shape[0]
    out = np.empty((n, 4))
    for i in range(n):
        out[i] = quat_mult(p[i], q[i])
    return out


@njit(cache=True)
def quat_conj_batch(q):
    """Row-wise :func:`quat_conj`. q: (N, 4) -> (N, 4)."""
    n = q.shape[0]
    out = np.empty((n, 4))
    for i in range(n):
        out[i] = quat_conj(q[i])
    return out


@njit(cache=True)
def quat_normalize_batch(q):
    """Row-wise :func:`quat_normalize`. q: (N, 4) -> (N, 4)."""
    n = q.shape[0]
    out = np.empty((n, 4))
    for i in range(n):
        out[i] = quat_normalize(q[i])
    return out


@njit(cache=True)
def quat_rotate_batch(q, v):
    """Row-wise :func:`quat_rotate`. q: (N, 4), v: (N, 3) -> (N, 3)."""
    n = q.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        out[i] = quat_rotate(q[i], v[i])
    return out


@njit(cache=True)
def quat_from_rotvec_batch(phi):
    """Row-wise :func:`quat_from_rotvec`. phi: (N, 3) rad -> (N, 4)."""
    n = phi.shape[0]
    out = np.empty((n, 4))
    for i in range(n):
        out[i] = quat_from_rotvec(phi[i])
    return out


@njit(cache=True)
def rotvec_from_quat_batch(q):
    """Row-wise :func:`rotvec_from_quat`. q: (N, 4) -> (N, 3) rad."""
    n = q.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        out[i] = rotvec_from_quat(q[i])
    return out


@njit(cache=True)
def dcm_from_quat_batch(q):
    """Row-wise :func:`dcm_from_quat`. q: (N, 4) -> (N, 3, 3)."""
    n = q.shape[0]
    out = np.empty((n, 3, 3))
    for i in range(n):
        out[i] = dcm_from_quat(q[i])
    return out


@njit(cache=True)
def quat_from_dcm_batch(C):
    """Row-wise :func:`quat_from_dcm`. C: (N, 3, 3) -> (N, 4)."""
    n = C.shape[0]
    out = np.empty((n, 4))
    for i in range(n):
        out[i] = quat_from_dcm(C[i])
    return out


@njit(cache=True)
def dcm_from_euler_batch(roll, pitch, yaw):
    """Element-wise :func:`dcm_from_euler`. roll, pitch, yaw: (N,) rad -> (N, 3, 3)."""
    n = roll.shape[0]
    out = np.empty((n, 3, 3))
    for i in range(n):
        out[i] = dcm_from_euler(roll[i], pitch[i], yaw[i])
    return out


@njit(cache=True)
def euler_from_dcm_batch(C):
    """Row-wise :func:`euler_from_dcm`. C: (N, 3, 3) -> (N, 3) [roll, pitch, yaw] rad."""
    n = C.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        out[i] = euler_from_dcm(C[i])
    return out


@njit(cache=True)
def quat_from_euler_batch(roll, pitch, yaw):
    """Element-wise :func:`quat_from_euler`. roll, pitch, yaw: (N,) rad -> (N, 4)."""
    n = roll.shape[0]
    out = np.empty((n, 4))
    for i in range(n):
        out[i] = quat_from_euler(roll[i], pitch[i], yaw[i])
    return out


@njit(cache=True, nogil=True)
def euler_from_quat_batch(q):
    """Row-wise :func:`euler_from_quat`. q: (N, 4) -> (N, 3) [roll, pitch, yaw] rad."""
    n = q.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        c00, c01, _c02, c10, c11, _c12, c20, c21, c22 = dcm_from_quat_s(q[i, 0], q[i, 1], q[i, 2], q[i, 3])
        out[i, 0], out[i, 1], out[i, 2] = euler_from_dcm_s(c00, c01, c10, c11, c20, c21, c22)
    return out


@njit(cache=True)
def skew_batch(v):
    """Row-wise :func:`skew`. v: (N, 3) -> (N, 3, 3)."""
    n = v.shape[0]
    out = np.empty((n, 3, 3))
    for i in range(n):
        out[i] = skew(v[i])
    return out


@njit(cache=True)
def rotvec_from_dcm_batch(C):
    """Row-wise :func:`rotvec_from_dcm`. C: (N, 3, 3) -> (N, 3) rad."""
    n = C.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        out[i] = rotvec_from_dcm(C[i])
    return out
