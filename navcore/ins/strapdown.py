"""Strapdown mechanization in the local-level NED frame from angle and velocity increments.

Two methods share one state layout ``(lat, lon, h, v_n, q_nb)`` (rad, rad, m, m/s in NED,
scalar-first quaternion of ``C_nb``) so that they can be swapped and compared:

``full``
    :func:`mech_step_full`: quaternion attitude with the two-sample coning correction,
    velocity with second-order rotation compensation and two-sample sculling, Earth rate and transport
    rate in attitude and velocity, Coriolis and WGS84 normal gravity at the mid interval,
    trapezoidal position with the WGS84 radii of curvature. Second order in ``dt``
    (Savage 1998; Shin 2001 §2.3; Groves 2013 §5.4-5.5).
``paper``
    :func:`mech_step_paper`: the paper's equations (1)-(5) (Tran Duc-Tan et al., REV J.
    2011, section 2): Euler-angle rates, body-frame velocities, DCM, NED velocity,
    latitude/longitude/height with one Earth radius; no Earth rate, no coning or sculling,
    explicit Euler integration. First order in ``dt``.

Increments (the IMU and the simulator produce them this way):
``dtheta_k = ∫ omega_ib_b dt`` and ``dv_k = ∫ f_ib_b dt`` over ``(t_{k-1}, t_k]``, raw
integrals in the body frame with no compensation applied; ``dt_k = t_k - t_{k-1}``.

References
----------
.. [Savage98] P. G. Savage, "Strapdown inertial navigation integration algorithm design,
   part 1: attitude algorithms" and "part 2: velocity and position algorithms", J. Guidance,
   Control, and Dynamics 21(1) and 21(2), 1998.
.. [Shin01] E.-H. Shin, "Accuracy improvement of low cost INS/GPS for land applications",
   M.Sc. thesis, University of Calgary, UCGE 20156, 2001, §2.3 (eqs. 2.39-2.55).
.. [Groves] P. D. Groves, "Principles of GNSS, Inertial, and Multisensor Integrated
   Navigation Systems", 2nd ed., 2013, §5.4 (local-navigation-frame equations), §5.5
   (precision attitude, velocity and position integration).
.. [Paper] T. Duc-Tan, P. Fortier, H.-T. Huynh, "Design, simulation, and performance
   analysis of an INS/GPS system using parallel Kalman filters structure", REV Journal on
   Electronics and Communications 1(2), 2011, eqs. (1)-(5).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from navcore.ins.earth import (
    WGS84_A_M,
    WGS84_B_M,
    earth_terms,
    normal_gravity,
    omega_en_n_from,
    omega_ie_n_from,
)
from navcore.ins.rotations import (
    dcm_from_euler,
    dcm_from_quat,
    euler_from_dcm,
    euler_from_quat_batch,
    quat_from_dcm,
    quat_from_rotvec_s,
    quat_mult_s,
    quat_normalize_s,
    quat_rotate_ss,
)

R_EARTH_MEAN_M = (2.0 * WGS84_A_M + WGS84_B_M) / 3.0
"""Mean Earth radius R_1 = (2a + b) / 3 = 6371008.77 m (IUGG), the single Earth radius of
the paper's eq. (5)."""


class Trajectory(NamedTuple):
    """Navigation states at the sample boundaries; row 0 is the initial state, row ``k``
    the state at the end of increment ``k - 1`` (time ``t_0 + sum(dt[:k])``).

    Attributes
    ----------
    lat, lon : ndarray, shape (N + 1,)
        Geodetic latitude and longitude (rad).
    h : ndarray, shape (N + 1,)
        Ellipsoidal height (m).
    v_n : ndarray, shape (N + 1, 3)
        Velocity with respect to the Earth in NED (m/s).
    q_nb : ndarray, shape (N + 1, 4)
        Attitude quaternion of ``C_nb`` (scalar first).
    """

    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    v_n: np.ndarray
    q_nb: np.ndarray

    def euler(self) -> np.ndarray:
        """Euler ZYX angles ``[roll, pitch, yaw]`` (rad), shape (N + 1, 3)."""
        return euler_from_quat_batch(self.q_nb)


@njit(cache=True)
def mech_full_s(lat, lon, h, vn0, vn1, vn2, q0, q1, q2, q3, a0, a1, a2, b0, b1, b2, x0, x1, x2,
                y0, y1, y2, dt):
    """:func:`mech_step_full` on scalars: the state ``(lat, lon, h)``, ``v_n = (vn0, vn1,
    vn2)``, ``q_nb = (q0, q1, q2, q3)``, the previous increments ``a = dtheta_prev``,
    ``b = dv_prev`` and this sample's ``x = dtheta``, ``y = dv`` in; the tuple ``(lat, lon,
    h, vn0, vn1, vn2, q0, q1, q2, q3)`` at ``t_k`` out. The core of every full mechanization
    loop: it takes no array (arrays passed to a call in a per-sample loop, even an inlined
    one, cost atomic reference-count updates)."""

    # 1. mid-interval extrapolation of velocity and position
    _s, _c, rn, _re, g0 = earth_terms(lat, h)
    d0, d1, d2 = quat_rotate_ss(q0, q1, q2, q3, y0, y1, y2)
    m0 = vn0 + 0.5 * d0
    m1 = vn1 + 0.5 * d1
    m2 = vn2 + 0.5 * (d2 + g0 * dt)  # v_mid
    h_mid = h - 0.25 * (vn2 + m2) * dt
    lat_mid = lat + 0.25 * (vn0 + m0) * dt / (rn + h_mid)
    s_m, c_m, rn_m, re_m, g_mid = earth_terms(lat_mid, h_mid)
    ie0, ie1, ie2 = omega_ie_n_from(s_m, c_m)
    en0, en1, en2 = omega_en_n_from(s_m / c_m, rn_m, re_m, h_mid, m0, m1)

    # 2. velocity: rotation compensation + two-sample sculling in b (dv_rs), rotation
    #    of n over the interval, gravity and Coriolis at the midpoint
    e0 = y0 + 0.5 * (x1 * y2 - x2 * y1) + ((a1 * y2 - a2 * y1) + (b1 * x2 - b2 * x1)) / 12.0
    e1 = y1 + 0.5 * (x2 * y0 - x0 * y2) + ((a2 * y0 - a0 * y2) + (b2 * x0 - b0 * x2)) / 12.0
    e2 = y2 + 0.5 * (x0 * y1 - x1 * y0) + ((a0 * y1 - a1 * y0) + (b0 * x1 - b1 * x0)) / 12.0
    # second-order rotation compensation dtheta x (dtheta x dv) / 6 [Savage98 part 2]
    xy = (x0 * y0 + x1 * y1 + x2 * y2) / 6.0
    xx = (x0 * x0 + x1 * x1 + x2 * x2) / 6.0
    e0 += x0 * xy - y0 * xx
    e1 += x1 * xy - y1 * xx
    e2 += x2 * xy - y2 * xx
    d0, d1, d2 = quat_rotate_ss(q0, q1, q2, q3, e0, e1, e2)
    z0 = (ie0 + en0) * dt
    z1 = (ie1 + en1) * dt
    z2 = (ie2 + en2) * dt
    c0 = 2.0 * ie0 + en0
    c1 = 2.0 * ie1 + en1
    c2 = 2.0 * ie2 + en2
    u0 = vn0 + d0 - 0.5 * (z1 * d2 - z2 * d1) - (c1 * m2 - c2 * m1) * dt
    u1 = vn1 + d1 - 0.5 * (z2 * d0 - z0 * d2) - (c2 * m0 - c0 * m2) * dt
    u2 = vn2 + d2 - 0.5 * (z0 * d1 - z1 * d0) - (c0 * m1 - c1 * m0) * dt + g_mid * dt

    # 3. position: trapezoid on velocity, radii at the mid point
    h_new = h - 0.5 * (vn2 + u2) * dt
    h_mid = 0.5 * (h + h_new)
    lat_new = lat + 0.5 * (vn0 + u0) * dt / (rn + h_mid)
    lat_mid = 0.5 * (lat + lat_new)
    s_m, c_m, rn_m, re_m, _g = earth_terms(lat_mid, h_mid)
    lon_new = lon + 0.5 * (vn1 + u1) * dt / ((re_m + h_mid) * c_m)

    # 4. attitude: coning-corrected body rotation vector, n-frame rotation re-evaluated
    #    at the updated midpoint
    ie0, ie1, ie2 = omega_ie_n_from(s_m, c_m)
    en0, en1, en2 = omega_en_n_from(s_m / c_m, rn_m, re_m, h_mid, 0.5 * (vn0 + u0), 0.5 * (vn1 + u1))
    # q_n(k)n(k-1) from -zeta
    na0, na1, na2, na3 = quat_from_rotvec_s(-(ie0 + en0) * dt, -(ie1 + en1) * dt, -(ie2 + en2) * dt)
    na0, na1, na2, na3 = quat_mult_s(na0, na1, na2, na3, q0, q1, q2, q3)
    # q_b(k-1)b(k) from the coning-corrected phi
    nb0, nb1, nb2, nb3 = quat_from_rotvec_s(x0 + (a1 * x2 - a2 * x1) / 12.0,
                                            x1 + (a2 * x0 - a0 * x2) / 12.0,
                                            x2 + (a0 * x1 - a1 * x0) / 12.0)
    w0, w1, w2, w3 = quat_normalize_s(*quat_mult_s(na0, na1, na2, na3, nb0, nb1, nb2, nb3))
    return lat_new, lon_new, h_new, u0, u1, u2, w0, w1, w2, w3


@njit(cache=True)
def _mech_full_into(lat, lon, h, v_n, q_nb, dtheta_prev, dv_prev, dtheta, dv, dt, v_out, q_out):
    # mech_full_s on arrays: writes v_out (3,), q_out (4,) (may alias v_n, q_nb), returns
    # (lat, lon, h) at t_k
    (la, lo, hh, v_out[0], v_out[1], v_out[2], q_out[0], q_out[1], q_out[2], q_out[3]) = mech_full_s(
        lat, lon, h, v_n[0], v_n[1], v_n[2], q_nb[0], q_nb[1], q_nb[2], q_nb[3],
        dtheta_prev[0], dtheta_prev[1], dtheta_prev[2], dv_prev[0], dv_prev[1], dv_prev[2],
        dtheta[0], dtheta[1], dtheta[2], dv[0], dv[1], dv[2], dt)
    return la, lo, hh


@njit(cache=True)
def mech_step_full(lat, lon, h, v_n, q_nb, dtheta_prev, dv_prev, dtheta, dv, dt):
    """One step of the full NED strapdown mechanization (second order in ``dt``).

    Update order ([Shin01] §2.3, [Savage98]):

    1. *Mid-interval extrapolation.* ``v_mid = v + (C_nb dv + g dt) / 2`` and the
       position half a step ahead along ``v_mid``; Earth rate ``omega_ie_n``, transport rate
       ``omega_en_n`` and normal gravity ``g_n`` evaluated there
       (``zeta = (omega_ie_n + omega_en_n) dt``).
    2. *Velocity.* Rotation compensation (to second order, [Savage98] part 2) and
       two-sample sculling in the body frame,
       ``dv_rs = dv + dtheta x dv / 2 + dtheta x (dtheta x dv) / 6
       + (dtheta_prev x dv + dv_prev x dtheta) / 12`` (the ``/ 6`` term, dropped in
       [Shin01], removes a second-order error of ``g beta^2 (W h)^2 / 6`` under coning);
       the n-frame rotation over the interval,
       ``dv_f_n = (I - [zeta x] / 2) C_nb(k-1) dv_rs``; gravity and Coriolis
       ``dv_gc_n = (g_n - (2 omega_ie_n + omega_en_n) x v_mid) dt``;
       ``v_k = v_{k-1} + dv_f_n + dv_gc_n``.
    3. *Position.* Trapezoid on velocity: ``h_k = h - (v_D + v_D,k) dt / 2``; latitude with
       ``R_N`` and longitude with ``R_E`` (at the mid latitude) at the mid height.
    4. *Attitude.* Body rotation vector with the two-sample coning correction
       ``phi = dtheta + dtheta_prev x dtheta / 12``; n-frame rotation
       ``zeta = (omega_ie_n + omega_en_n) dt`` re-evaluated with the updated mid-interval
       position and velocity; ``q_nb,k = q(-zeta) ⊗ q_nb,k-1 ⊗ q(phi)``, normalised.

    The two-sample corrections assume the previous increment covers an interval of the
    same length (uniform sampling).

    Parameters
    ----------
    lat, lon : float
        Geodetic latitude and longitude at ``t_{k-1}`` (rad).
    h : float
        Ellipsoidal height at ``t_{k-1}`` (m).
    v_n : ndarray, shape (3,)
        NED velocity at ``t_{k-1}`` (m/s).
    q_nb : ndarray, shape (4,)
        Attitude at ``t_{k-1}`` (unit quaternion of ``C_nb``).
    dtheta_prev, dv_prev : ndarray, shape (3,)
        Previous sample's increments (rad, m/s); zeros for the first sample.
    dtheta, dv : ndarray, shape (3,)
        This sample's increments over ``(t_{k-1}, t_k]`` (rad, m/s).
    dt : float
        ``t_k - t_{k-1}`` (s), positive.

    Returns
    -------
    lat, lon, h : float
        Position at ``t_k``.
    v_n : ndarray, shape (3,)
        NED velocity at ``t_k``.
    q_nb : ndarray, shape (4,)
        Attitude at ``t_k``.
    """
    v_out = np.empty(3)
    q_out = np.empty(4)
    la, lo, hh = _mech_full_into(
        lat, lon, h, v_n, q_nb, dtheta_prev, dv_prev, dtheta, dv, dt, v_out, q_out
    )
    return la, lo, hh, v_out, q_out


@njit(cache=True)
def mech_step_paper(lat, lon, h, v_n, q_nb, dtheta, dv, dt):
    """One step of the paper's simple mechanization, eqs. (1)-(5) of [Paper].

    Explicit Euler integration of, in this order (all right-hand sides at ``t_{k-1}``):

    - eq. (1), Euler-angle rates from the body rates ``[p, q, r] = dtheta / dt``:
      ``roll' = p + (q sin roll + r cos roll) tan pitch``,
      ``pitch' = q cos roll - r sin roll``,
      ``yaw' = (q sin roll + r cos roll) / cos pitch``;
    - eq. (2), body-frame velocities ``[U, V, W] = C_bn v_n`` driven by the specific force
      ``[a_x, a_y, a_z] = dv / dt`` (FRD, what accelerometers measure: ``-g`` at rest)::

          U' = a_x + V r - W q - g sin(pitch)
          V' = a_y - U r + W p + g cos(pitch) sin(roll)
          W' = a_z + U q - V p + g cos(pitch) cos(roll)

      i.e. ``d(v_b)/dt = f_b - omega x v_b + C_bn [0, 0, g]``. The printed eq. (2) has
      typos: its gravity terms carry the opposite signs (they would double, not cancel,
      the specific force of a level vehicle at rest) and its ``W'`` reads ``- U q + W p``
      where ``(omega x v_b)_z = p V - q U`` gives ``+ U q - V p``; ``g`` is the WGS84
      normal gravity at the current position;
    - eq. (3), ``DCM = C_bn(roll, pitch, yaw)`` (its printed (2,3) and (3,3) entries read
      ``sin pitch cos pitch`` and ``cos pitch cos pitch`` for ``sin roll cos pitch`` and
      ``cos roll cos pitch``); eq. (4), ``v_n = DCM^T [U, V, W]`` at the new epoch;
    - eq. (5), ``lat' = v_N / R``, ``lon' = v_E / (R cos lat)``, ``h' = -v_D`` with one
      Earth radius ``R = R_EARTH_MEAN_M``.

    No Earth rate, transport rate or Coriolis term, no coning or sculling. Singular at
    ``pitch = +-90 deg`` (eq. 1).

    Parameters
    ----------
    lat, lon, h, v_n, q_nb
        State at ``t_{k-1}``, as in :func:`mech_step_full`.
    dtheta, dv : ndarray, shape (3,)
        This sample's increments (rad, m/s).
    dt : float
        Sample interval (s).

    Returns
    -------
    lat, lon, h, v_n, q_nb
        State at ``t_k``.
    """
    C_nb = dcm_from_quat(q_nb)
    e = euler_from_dcm(C_nb)
    roll, pitch, yaw = e[0], e[1], e[2]
    p = dtheta[0] / dt
    q = dtheta[1] / dt
    r = dtheta[2] / dt
    # sines and cosines of roll and pitch read off C_nb (C20 = -sin pitch,
    # C21 = sin roll cos pitch, C22 = cos roll cos pitch)
    sp = -C_nb[2, 0]
    cp = np.sqrt(C_nb[2, 1] * C_nb[2, 1] + C_nb[2, 2] * C_nb[2, 2])
    sr = C_nb[2, 1] / cp
    cr = C_nb[2, 2] / cp
    # eq. (1)
    qr = q * sr + r * cr
    roll_dot = p + qr * sp / cp
    pitch_dot = q * cr - r * sr
    yaw_dot = qr / cp
    # eq. (2), corrected signs; body velocity from the current NED velocity
    U = C_nb[0, 0] * v_n[0] + C_nb[1, 0] * v_n[1] + C_nb[2, 0] * v_n[2]
    V = C_nb[0, 1] * v_n[0] + C_nb[1, 1] * v_n[1] + C_nb[2, 1] * v_n[2]
    W = C_nb[0, 2] * v_n[0] + C_nb[1, 2] * v_n[1] + C_nb[2, 2] * v_n[2]
    g = normal_gravity(lat, h)
    ax = dv[0] / dt
    ay = dv[1] / dt
    az = dv[2] / dt
    U_dot = ax + V * r - W * q - g * sp
    V_dot = ay - U * r + W * p + g * cp * sr
    W_dot = az + U * q - V * p + g * cp * cr
    # eq. (5) with the state at t_{k-1}
    lat_new = lat + v_n[0] / R_EARTH_MEAN_M * dt
    lon_new = lon + v_n[1] / (R_EARTH_MEAN_M * np.cos(lat)) * dt
    h_new = h - v_n[2] * dt
    # integrate eq. (1) and (2), then eq. (3)-(4) at the new epoch
    roll_n = roll + roll_dot * dt
    pitch_n = pitch + pitch_dot * dt
    yaw_n = yaw + yaw_dot * dt
    U += U_dot * dt
    V += V_dot * dt
    W += W_dot * dt
    C_new = dcm_from_euler(roll_n, pitch_n, yaw_n)
    v_new = np.empty(3)
    for i in range(3):
        v_new[i] = C_new[i, 0] * U + C_new[i, 1] * V + C_new[i, 2] * W
    return lat_new, lon_new, h_new, v_new, quat_from_dcm(C_new)


@njit(cache=True)
def _mechanize_full(lat0, lon0, h0, v0_n, q0_nb, dtheta, dv, dt, dtheta_prev0, dv_prev0):
    n = dtheta.shape[0]
    lat = np.empty(n + 1)
    lon = np.empty(n + 1)
    h = np.empty(n + 1)
    v = np.empty((n + 1, 3))
    q = np.empty((n + 1, 4))
    lat[0], lon[0], h[0] = lat0, lon0, h0
    v[0] = v0_n
    q[0] = q0_nb
    a0, a1, a2 = dtheta_prev0[0], dtheta_prev0[1], dtheta_prev0[2]
    b0, b1, b2 = dv_prev0[0], dv_prev0[1], dv_prev0[2]
    for k in range(n):
        x0, x1, x2 = dtheta[k, 0], dtheta[k, 1], dtheta[k, 2]
        y0, y1, y2 = dv[k, 0], dv[k, 1], dv[k, 2]
        (lat[k + 1], lon[k + 1], h[k + 1], v[k + 1, 0], v[k + 1, 1], v[k + 1, 2],
         q[k + 1, 0], q[k + 1, 1], q[k + 1, 2], q[k + 1, 3]) = mech_full_s(
            lat[k], lon[k], h[k], v[k, 0], v[k, 1], v[k, 2], q[k, 0], q[k, 1], q[k, 2], q[k, 3],
            a0, a1, a2, b0, b1, b2, x0, x1, x2, y0, y1, y2, dt[k])
        a0, a1, a2 = x0, x1, x2
        b0, b1, b2 = y0, y1, y2
    return lat, lon, h, v, q


@njit(cache=True)
def _mechanize_paper(lat0, lon0, h0, v0_n, q0_nb, dtheta, dv, dt):
    n = dtheta.shape[0]
    lat = np.empty(n + 1)
    lon = np.empty(n + 1)
    h = np.empty(n + 1)
    v = np.empty((n + 1, 3))
    q = np.empty((n + 1, 4))
    lat[0], lon[0], h[0] = lat0, lon0, h0
    v[0] = v0_n
    q[0] = q0_nb
    for k in range(n):
        la, lo, hh, vv, qq = mech_step_paper(lat[k], lon[k], h[k], v[k], q[k], dtheta[k], dv[k], dt[k])
        lat[k + 1] = la
        lon[k + 1] = lo
        h[k + 1] = hh
        v[k + 1] = vv
        q[k + 1] = qq
    return lat, lon, h, v, q


METHODS = ("full", "paper")


def mechanize(
    lat0,
    lon0,
    h0,
    v0_n,
    q0_nb,
    dtheta,
    dv,
    dt,
    method="full",
    dtheta_prev0=None,
    dv_prev0=None,
) -> Trajectory:
    """Mechanize a sequence of IMU increments from an initial state.

    Parameters
    ----------
    lat0, lon0 : float
        Initial geodetic latitude and longitude (rad).
    h0 : float
        Initial ellipsoidal height (m).
    v0_n : array_like, shape (3,)
        Initial NED velocity (m/s).
    q0_nb : array_like, shape (4,)
        Initial attitude quaternion of ``C_nb`` (normalised here).
    dtheta, dv : array_like, shape (N, 3)
        Angle (rad) and velocity (m/s) increments, sample ``k`` over ``(t_k, t_{k+1}]``.
    dt : array_like, shape (N,)
        Interval of each sample (s), all positive; a gap is a longer interval.
    method : {"full", "paper"}
        :func:`mech_step_full` or :func:`mech_step_paper`.
    dtheta_prev0, dv_prev0 : array_like, shape (3,), optional
        Increments of the sample before ``dtheta[0]`` (for continuing a run in chunks);
        zeros by default. Only used by ``"full"``.

    Returns
    -------
    Trajectory
        States at the ``N + 1`` sample boundaries, row 0 the initial state.

    Raises
    ------
    ValueError
        On an unknown method, inconsistent shapes, or a non-positive / non-finite ``dt``.
    """
    if method not in METHODS:
        raise ValueError(f"unknown mechanization method {method!r}; expected one of {METHODS}")
    dtheta = np.ascontiguousarray(dtheta, dtype=np.float64)
    dv = np.ascontiguousarray(dv, dtype=np.float64)
    dt = np.ascontiguousarray(dt, dtype=np.float64)
    if dtheta.ndim != 2 or dtheta.shape[1] != 3 or dv.shape != dtheta.shape:
        raise ValueError(
            f"dtheta and dv must both have shape (N, 3); got {dtheta.shape} and {dv.shape}"
        )
    if dt.shape != (dtheta.shape[0],):
        raise ValueError(f"dt must have shape ({dtheta.shape[0]},); got {dt.shape}")
    if dt.size and not (np.all(np.isfinite(dt)) and np.all(dt > 0.0)):
        raise ValueError("dt must be finite and positive for every sample")
    v0 = np.ascontiguousarray(v0_n, dtype=np.float64).reshape(3)
    q0 = np.ascontiguousarray(q0_nb, dtype=np.float64).reshape(4)
    q0 = q0 / np.linalg.norm(q0)
    if method == "full":
        dth_p = np.zeros(3) if dtheta_prev0 is None else np.asarray(dtheta_prev0, np.float64)
        dv_p = np.zeros(3) if dv_prev0 is None else np.asarray(dv_prev0, np.float64)
        out = _mechanize_full(
            float(lat0), float(lon0), float(h0), v0, q0, dtheta, dv, dt,
            np.ascontiguousarray(dth_p.reshape(3)), np.ascontiguousarray(dv_p.reshape(3)),
        )
    else:
        out = _mechanize_paper(float(lat0), float(lon0), float(h0), v0, q0, dtheta, dv, dt)
    return Trajectory(*out)
