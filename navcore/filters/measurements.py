"""Measurement plug-ins for the error-state filters: each builds ``(z, H, R)`` for a given
state layout (:mod:`navcore.filters.kalman`: ``LAYOUT_KF1``, ``LAYOUT_KF2``, ``LAYOUT_EKF15``,
``LAYOUT_HEADING``) from the nominal (INS) state and the aiding data.

``z`` is always *INS-predicted minus measured* (the measurement of an error state that is
INS minus truth), ``H`` maps the error state to it (columns of blocks absent from the layout
are simply not there), ``R`` is the measurement noise covariance. Error convention: see
:mod:`navcore.filters.kalman` (``C_nb_ins = (I + [psi x]) C_nb``).

The ``*_meas`` functions are ``numba.njit(cache=True)`` with explicit arguments, for the
kernels. The Python plug-ins :func:`plugin_gps_position` ... take
``(t, nominal, config, layout, ...)`` with a :class:`Nominal` state and a
:class:`navcore.filters.config.FilterConfig`, and return ``(z, H, R)`` or ``None`` when the
measurement does not apply.

Models (first order in the errors; [Groves] §14.2, §16.3, [Shin] §5.3, [Dissanayake])
------------------------------------------------------------------------------------
GPS position (antenna at lever arm ``l_b``): ``z = p_ins + C_nb l_b - p_gps`` (NED metres at
the INS position), ``H_pos = I``, ``H_att = -[(C_nb l_b) x]``.
GPS velocity: ``z = v_ins + C_nb (omega_ib_b x l_b) - v_gps``, ``H_vel = I``,
``H_att = -[(C_nb (omega x l_b)) x]``, ``H_gyro = -C_nb [l_b x]`` (Earth rate neglected).
Non-holonomic constraint (vehicle frame ``v``): lateral and vertical velocity are zero,
``z = (C_vb C_bn v_ins)[1:3]``, ``H_vel = (C_vb C_bn)[1:3]``,
``H_att = (C_vb C_bn [v_n x])[1:3]``.
Height constraint: ``z = -(h_ins - h_ref)`` (down position error), ``H_pos_D = 1``, with a
sigma that grows with the distance travelled (:func:`height_constraint_sigma`); its error
is nearly constant from epoch to epoch, so the filters apply it with
:func:`correlated_constraint_variance` (the vertical variance is held at the constraint's,
not averaged below it).
ZUPT: ``z = v_ins``, ``H_vel = I``.
ZARU (zero angular rate update, [Groves] §15.3.3): at rest the compensated mean rate is the
residual gyro bias plus the Earth rate in body axes, ``z = omega_c - C_bn_ins omega_ie_n``,
``H_gyro = I``, ``H_att = -C_bn [omega_ie_n x]``.
Heading: ``z = wrap(yaw_ins - yaw_meas)``, ``H_yaw = 1`` (the yaw error is ``psi_D`` for
small tilts). With GPS course over ground the vehicle's heading is the measurement and the
INS vehicle heading is that of ``C_nb C_vb^T e_x``; its noise ``sigma_v / speed``.

References
----------
.. [Groves] P. D. Groves, "Principles of GNSS, Inertial, and Multisensor Integrated
   Navigation Systems", 2nd ed., 2013: §14.2 (INS error models), §14.3 and eq. 14.109-14.111
   (loosely coupled position and velocity measurement matrices with lever arm).
.. [Shin] E.-H. Shin, "Estimation techniques for low-cost inertial navigation", PhD thesis,
   University of Calgary, UCGE 20219, 2005, §5.3 (non-holonomic constraints).
.. [Dissanayake] G. Dissanayake, S. Sukkarieh, E. Nebot, H. Durrant-Whyte, "The aiding of a
   low-cost strapdown inertial measurement unit using vehicle model constraints for land
   vehicle applications", IEEE Trans. Robotics and Automation 17(5), 2001.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from navcore.ins.earth import OMEGA_IE_RAD_PER_S, meridian_radius, transverse_radius
from navcore.filters.kalman import L_ATT, L_GYRO, L_N, L_NATT, L_POS, L_VEL, L_YAW
from navcore.filters.linalg_small import mat_mul, mat_mul_t, mat_vec
from navcore.ins.rotations import dcm_from_quat, skew

#: A ZUPT is taken over an interval the IMU rest detector calls quiet only when the epoch's
#: GPS fix is slower than this (m/s) ...
ZUPT_GPS_SPEED_M_PER_S = 0.3
#: ... or, with no fix, when the horizontal INS speed is below this (m/s). An IMU cannot
#: tell a cruise at constant velocity from rest; without GPS the INS speed is the best
#: estimate of the vehicle's. A test of "consistent with rest" alone (the INS velocity
#: within its own sigma of zero) has no power when the velocity sigma is large, as late in
#: a GPS outage: an INS showing 8 m/s with a 2.8 m/s along-track sigma passes it.
ZUPT_INS_SPEED_M_PER_S = 0.5


@njit(cache=True)
def wrap_pi(a):
    """Angle wrapped to (-pi, pi] (rad)."""
    w = (a + np.pi) % (2.0 * np.pi) - np.pi
    if w <= -np.pi:
        w += 2.0 * np.pi
    return w


@njit(cache=True)
def _put_minus_skew(H, row0, layout, a):
    # attitude columns of -[a x] (3 rows), the lever-arm sensitivity of position / velocity
    A = np.zeros((3, 3))
    A[0, 1] = a[2]
    A[0, 2] = -a[1]
    A[1, 0] = -a[2]
    A[1, 2] = a[0]
    A[2, 0] = a[1]
    A[2, 1] = -a[0]
    _put_att(H, row0, 3, layout, A)


@njit(cache=True)
def _diag(sig):
    m = sig.shape[0]
    R = np.zeros((m, m))
    for i in range(m):
        R[i, i] = sig[i] * sig[i]
    return R


@njit(cache=True)
def _put_att(H, row0, nrows, layout, A):
    # A: (nrows, 3) sensitivity to psi_ned; keep the columns the layout has (N, E[, D])
    ia = layout[L_ATT]
    if ia >= 0:
        for r in range(nrows):
            for c in range(layout[L_NATT]):
                H[row0 + r, ia + c] = A[r, c]
    elif layout[L_YAW] >= 0:
        for r in range(nrows):
            H[row0 + r, layout[L_YAW]] = A[r, 2]


@njit(cache=True)
def ned_difference(lat, lon, h, lat_ref, lon_ref, h_ref):
    """Small NED offset of (lat, lon, h) from a reference, curvilinear to first order.

    ``dN = (lat - lat_ref)(R_N + h)``, ``dE = (lon - lon_ref)(R_E + h) cos lat``,
    ``dD = -(h - h_ref)`` ([Groves] eq. 2.119, small differences).

    Parameters
    ----------
    lat, lon, h : float
        Point (rad, rad, m).
    lat_ref, lon_ref, h_ref : float
        Reference (rad, rad, m).

    Returns
    -------
    ndarray, shape (3,)
        NED offset (m).
    """
    d = np.empty(3)
    d[0] = (lat - lat_ref) * (meridian_radius(lat) + h)
    d[1] = wrap_pi(lon - lon_ref) * (transverse_radius(lat) + h) * np.cos(lat)
    d[2] = -(h - h_ref)
    return d


@njit(cache=True)
def gps_position_meas(layout, lat, lon, h, C_nb, lever_arm_b, gps_lat, gps_lon, gps_h, sigma_ned_m):
    """GPS position measurement with antenna lever arm.

    Parameters
    ----------
    layout : ndarray, shape (LAYOUT_SIZE,), int64
    lat, lon, h : float
        INS position (rad, rad, m).
    C_nb : ndarray, shape (3, 3)
        INS attitude.
    lever_arm_b : ndarray, shape (3,)
        IMU to antenna in body axes (m).
    gps_lat, gps_lon, gps_h : float
        GPS fix (rad, rad, m).
    sigma_ned_m : ndarray, shape (3,)
        1-sigma noise N, E, D (m).

    Returns
    -------
    z : (3,) m;  H : (3, n);  R : (3, 3) m^2
    """
    la_n = mat_vec(C_nb, lever_arm_b)
    z = ned_difference(lat, lon, h, gps_lat, gps_lon, gps_h)
    for i in range(3):
        z[i] += la_n[i]
    H = np.zeros((3, layout[L_N]))
    ip = layout[L_POS]
    if ip >= 0:
        for i in range(3):
            H[i, ip + i] = 1.0
    _put_minus_skew(H, 0, layout, la_n)
    R = _diag(sigma_ned_m)
    return z, H, R


@njit(cache=True)
def gps_velocity_meas(layout, v_n, C_nb, omega_ib_b, lever_arm_b, gps_vel_n, sigma_ned_m_per_s):
    """GPS velocity measurement with the lever-arm rotation term.

    Parameters
    ----------
    layout : ndarray, int64
    v_n : (3,) INS velocity (m/s); C_nb : (3, 3); omega_ib_b : (3,) body rate (rad/s,
        bias-compensated); lever_arm_b : (3,) m; gps_vel_n : (3,) m/s;
    sigma_ned_m_per_s : (3,) 1-sigma (m/s).

    Returns
    -------
    z : (3,) m/s;  H : (3, n);  R : (3, 3)
    """
    w_x_l = np.empty(3)
    w_x_l[0] = omega_ib_b[1] * lever_arm_b[2] - omega_ib_b[2] * lever_arm_b[1]
    w_x_l[1] = omega_ib_b[2] * lever_arm_b[0] - omega_ib_b[0] * lever_arm_b[2]
    w_x_l[2] = omega_ib_b[0] * lever_arm_b[1] - omega_ib_b[1] * lever_arm_b[0]
    la_v = mat_vec(C_nb, w_x_l)
    z = np.empty(3)
    for i in range(3):
        z[i] = v_n[i] + la_v[i] - gps_vel_n[i]
    H = np.zeros((3, layout[L_N]))
    iv = layout[L_VEL]
    if iv >= 0:
        for i in range(3):
            H[i, iv + i] = 1.0
    _put_minus_skew(H, 0, layout, la_v)
    ig = layout[L_GYRO]
    if ig >= 0:
        # -(C_nb [l x]): column j is -C_nb (e_j x l)
        lx, ly, lz = lever_arm_b[0], lever_arm_b[1], lever_arm_b[2]
        for i in range(3):
            c0, c1, c2 = C_nb[i, 0], C_nb[i, 1], C_nb[i, 2]
            H[i, ig + 0] = -(c1 * lz - c2 * ly)
            H[i, ig + 1] = -(-c0 * lz + c2 * lx)
            H[i, ig + 2] = -(c0 * ly - c1 * lx)
    R = _diag(sigma_ned_m_per_s)
    return z, H, R


@njit(cache=True)
def nhc_meas(layout, v_n, C_nb, C_vb, sigma_lat_vert_m_per_s, v_point_b=None):
    """Non-holonomic constraint: zero lateral and vertical velocity in the vehicle frame at
    the point where the vehicle does not slip (a car's rear axle centre).

    The IMU need not sit there: at ``d`` from it (body axes) the point moves at
    ``v_n + C_nb (omega_nb^b x d)``, so the constraint is
    ``[C_vb (C_bn v_n + omega x d)]_{y,z} = 0`` (the i2Nav group's NHC / odometer lever arm,
    e.g. KF-GINS's successor OB_GINS; Groves 2nd ed. §16.3.5). ``omega x d`` is taken from the
    gyros as known: its error through the gyro bias is ``|b_g| |d|``, micrometres per second.

    Parameters
    ----------
    layout : ndarray, int64
    v_n : (3,) INS velocity (m/s); C_nb : (3, 3); C_vb : (3, 3) mounting (body to vehicle);
    sigma_lat_vert_m_per_s : (2,) 1-sigma lateral, vertical (m/s);
    v_point_b : (3,), optional
        ``omega_nb^b x d``, the point's velocity relative to the IMU in body axes (m/s);
        default zeros (the IMU at the point).

    Returns
    -------
    z : (2,) m/s;  H : (2, n);  R : (2, 2)
    """
    C_vn = mat_mul_t(C_vb, C_nb)
    v_v = mat_vec(C_vn, v_n)
    if v_point_b is not None:
        v_v = v_v + mat_vec(C_vb, v_point_b)
    z = v_v[1:3].copy()
    H = np.zeros((2, layout[L_N]))
    iv = layout[L_VEL]
    if iv >= 0:
        for r in range(2):
            for c in range(3):
                H[r, iv + c] = C_vn[r + 1, c]
    A = mat_mul(C_vn, skew(v_n))[1:3, :]
    _put_att(H, 0, 2, layout, A)
    R = np.diag(sigma_lat_vert_m_per_s**2)
    return z, H, R


@njit(cache=True)
def height_meas(layout, h, h_ref, sigma_m):
    """Height constraint: height held at ``h_ref`` (last GPS height before the outage).

    Returns
    -------
    z : (1,) m (down position error ``-(h - h_ref)``);  H : (1, n);  R : (1, 1)
    """
    z = np.empty(1)
    z[0] = -(h - h_ref)
    H = np.zeros((1, layout[L_N]))
    if layout[L_POS] >= 0:
        H[0, layout[L_POS] + 2] = 1.0
    R = np.full((1, 1), sigma_m * sigma_m)
    return z, H, R


@njit(cache=True)
def height_constraint_sigma(sigma0_m, grade, distance_m):
    """1-sigma of the outage height constraint after ``distance_m`` travelled.

    The reference is the last GPS height before the outage; a land vehicle on a road of
    1-sigma grade ``grade`` (rise over run) leaves it by ``grade * d`` after a distance
    ``d``, so ``sigma = sqrt(sigma0^2 + (grade d)^2)``: tight right after the fix, then
    loose enough that a climb is not pulled back to the starting height, while the
    non-holonomic constraint (no vertical velocity in the vehicle frame) keeps the
    vertical velocity along the road ([Shin] §5.3). The growth is linear in ``d`` (a
    grade held over the outage), the conservative choice for outages of a few hundred
    metres, shorter than the length over which a road's grade changes.

    Parameters
    ----------
    sigma0_m : float
        Sigma at the start of the outage (m): the GPS height noise plus the flat-road
        tolerance (``height_constraint_sigma_m``).
    grade : float
        1-sigma road grade (dimensionless, ``height_constraint_grade``); 0 holds the
        height with ``sigma0_m`` for the whole outage.
    distance_m : float
        Distance travelled since the outage started (m).

    Returns
    -------
    float
        Sigma (m).
    """
    gd = grade * distance_m
    return np.sqrt(sigma0_m * sigma0_m + gd * gd)


def white_equivalent_factor(interval_s: float, correlation_s: float) -> float:
    """Sigma factor that turns a first-order Gauss-Markov error sampled every
    ``interval_s`` into the white sequence with the same low-frequency power,
    ``sqrt((1 + rho) / (1 - rho))``, ``rho = exp(-interval_s / correlation_s)`` (the
    variance of the mean of ``n`` samples of a Gauss-Markov sequence is that of ``n``
    independent samples times ``(1 + rho) / (1 - rho)`` for large ``n``; Gelb 1974 §3.8).
    1 for ``correlation_s <= 0`` (white errors)."""
    if correlation_s <= 0.0:
        return 1.0
    rho = np.exp(-float(interval_s) / float(correlation_s))
    return float(np.sqrt((1.0 + rho) / (1.0 - rho)))


def nhc_white_equivalent_sigma(config) -> np.ndarray:
    """Noise of the non-holonomic constraint as the EKF applies it every ``kf_period_s``:
    ``nhc_sigma_m_per_s`` times :func:`white_equivalent_factor` of
    ``nhc_correlation_time_s``. Constraint violations (side slip, suspension travel, and
    the first-order model of the constraint about an INS velocity and attitude in error)
    are correlated over seconds; applied at 2 Hz as white noise they are averaged and the
    filter claims an attitude (heading) it cannot observe (2, (2,) m/s). Used by the EKF
    and by the paper's KF1/KF2 (``combined_constrained``) alike."""
    f = white_equivalent_factor(config.kf_period_s, config.nhc_correlation_time_s)
    return np.asarray(config.nhc_sigma_m_per_s, dtype=float) * f


@njit(cache=True)
def correlated_constraint_variance(prior_var, sigma_c):
    """Noise variance of a constraint whose error is the same from epoch to epoch.

    The height constraint's error ``h_true - h_ref`` (the GPS height error of the reference
    fix plus the road's rise since) hardly changes between 2 Hz epochs. Applied every epoch
    as white noise of variance ``sigma_c^2`` it is averaged like independent measurements:
    after ``n`` epochs the filter claims ``~sigma_c^2 / n`` (the 1 h outage of the
    ``table2`` profile: 4.8 m vertical sigma for a 45 m error). A measurement whose error
    is fully correlated with the previous ones brings no more than the first did: the
    posterior variance of the constrained quantity is held at ``sigma_c^2`` and never goes
    below (Gelb 1974 §7.1 on correlated measurement noise, in its fully correlated
    limit). With prior variance ``p = H P- H^T`` the noise that gives the posterior
    ``p R / (p + R) = sigma_c^2`` is ``R = p sigma_c^2 / (p - sigma_c^2)``; for
    ``p <= sigma_c^2`` the constraint carries no information (``inf``: skip it).

    Parameters
    ----------
    prior_var : float
        ``H P- H^T`` of the constrained quantity (m^2).
    sigma_c : float
        1-sigma of the constraint's error (m).

    Returns
    -------
    float
        ``R`` (m^2), ``inf`` when the constraint is not to be applied.
    """
    s2 = sigma_c * sigma_c
    if not (prior_var > s2 * (1.0 + 1e-9)):
        return np.inf
    return prior_var * s2 / (prior_var - s2)


@njit(cache=True)
def zupt_meas(layout, v_n, sigma_m_per_s):
    """Zero-velocity update: ``z = v_ins`` (the true velocity is zero).

    Returns
    -------
    z : (3,) m/s;  H : (3, n);  R : (3, 3)
    """
    z = v_n.copy()
    H = np.zeros((3, layout[L_N]))
    if layout[L_VEL] >= 0:
        for i in range(3):
            H[i, layout[L_VEL] + i] = 1.0
    R = np.eye(3) * sigma_m_per_s * sigma_m_per_s
    return z, H, R


@njit(cache=True)
def zaru_meas(layout, omega_b, C_nb, lat, sigma_rad_per_s):
    """Zero angular rate update: the IMU at rest turns with the Earth only.

    Model ([Groves] §15.3.3, "zero angular rate update"): at rest the true body rate is the
    Earth rate, ``omega_ib_b = C_bn omega_ie_n`` with ``omega_ie_n = Omega [cos L, 0,
    -sin L]``. The compensated rate is ``omega_c = omega_meas - b_g_est = omega_ib_b + b_g``
    (``b_g`` the residual bias state, measured minus true). With ``C_nb_ins = (I + [psi x])
    C_nb`` the true ``C_bn = C_bn_ins (I + [psi x])`` to first order, so::

        z = omega_c - C_bn_ins omega_ie_n = b_g - C_bn_ins [omega_ie_n x] psi + noise,

    ``H_gyro = I`` (body axes) and ``H_att = -C_bn_ins [omega_ie_n x]`` (the gyrocompassing
    coupling: 1 deg of attitude error is ``Omega * 1 deg = 1.3e-6 rad/s``; only the columns
    of the attitude states present in the layout are filled, e.g. the tilts of KF2).

    Parameters
    ----------
    layout : ndarray, shape (LAYOUT_SIZE,), int64
        Needs a gyro block (``L_GYRO >= 0``) to be useful.
    omega_b : ndarray, shape (3,)
        Mean compensated body rate over the rest interval (rad/s): the sum of the
        bias-compensated angle increments divided by the interval length.
    C_nb : ndarray, shape (3, 3)
        INS attitude (body to NED).
    lat : float
        Latitude (rad).
    sigma_rad_per_s : ndarray, shape (3,)
        1-sigma of the mean rate per body axis (rad/s): white rate noise over the interval
        ``sqrt(Q^2 / T)`` plus what vibration leaves in the mean.

    Returns
    -------
    z : (3,) rad/s;  H : (3, n);  R : (3, 3) (rad/s)^2
    """
    w_n = np.empty(3)
    w_n[0] = OMEGA_IE_RAD_PER_S * np.cos(lat)
    w_n[1] = 0.0
    w_n[2] = -OMEGA_IE_RAD_PER_S * np.sin(lat)
    z = np.empty(3)
    for i in range(3):
        # (C_bn w_n)_i = sum_j C_nb[j, i] w_n[j]
        z[i] = omega_b[i] - (C_nb[0, i] * w_n[0] + C_nb[1, i] * w_n[1] + C_nb[2, i] * w_n[2])
    H = np.zeros((3, layout[L_N]))
    ig = layout[L_GYRO]
    if ig >= 0:
        for i in range(3):
            H[i, ig + i] = 1.0
    # -C_bn [w x]: row i, column c = -sum_j C_nb[j, i] [w x]_{j c}
    Wx = skew(w_n)
    A = np.zeros((3, 3))
    for i in range(3):
        for c in range(3):
            s = 0.0
            for j in range(3):
                s += C_nb[j, i] * Wx[j, c]
            A[i, c] = -s
    _put_att(H, 0, 3, layout, A)
    R = _diag(sigma_rad_per_s)
    return z, H, R


@njit(cache=True)
def vehicle_heading(C_nb, C_vb):
    """Heading of the vehicle's forward axis ``C_nb C_vb^T e_x`` (rad, from north)."""
    u = mat_vec(C_nb, C_vb[0, :])
    return np.arctan2(u[1], u[0])


@njit(cache=True)
def course_over_ground(vel_n):
    """Course over ground and horizontal speed of a NED velocity.

    Returns
    -------
    cog : float
        rad from north, clockwise.
    speed : float
        m/s.
    """
    return np.arctan2(vel_n[1], vel_n[0]), np.hypot(vel_n[0], vel_n[1])


@njit(cache=True)
def heading_meas(layout, yaw_ins, yaw_meas, sigma_rad):
    """Heading measurement (magnetometer heading or GPS course as a heading).

    Parameters
    ----------
    layout : ndarray, int64 (needs a yaw state: ``L_YAW >= 0``)
    yaw_ins : float
        INS heading of the measured axis (rad).
    yaw_meas : float
        Measured heading (rad).
    sigma_rad : float

    Returns
    -------
    z : (1,) rad;  H : (1, n);  R : (1, 1)
    """
    z = np.empty(1)
    z[0] = wrap_pi(yaw_ins - yaw_meas)
    H = np.zeros((1, layout[L_N]))
    if layout[L_YAW] >= 0:
        H[0, layout[L_YAW]] = 1.0
    R = np.full((1, 1), sigma_rad * sigma_rad)
    return z, H, R


@njit(cache=True)
def cog_heading_meas(layout, C_nb, C_vb, gps_vel_n, sigma_vel_m_per_s):
    """GPS course over ground as a vehicle-heading measurement.

    ``z = wrap(heading(C_nb C_vb^T e_x) - cog)``, ``sigma = sigma_v / speed``. Call only
    above the speed threshold (``FilterConfig.heading_speed_threshold_m_per_s``).

    Returns
    -------
    z : (1,) rad;  H : (1, n);  R : (1, 1)
    """
    cog, speed = course_over_ground(gps_vel_n)
    sig = sigma_vel_m_per_s / max(speed, 1e-3)
    return heading_meas(layout, vehicle_heading(C_nb, C_vb), cog, sig)


# --- Python plug-ins ----------------------------------------------------------------------
class Nominal(NamedTuple):
    """Nominal (INS) state handed to the Python plug-ins.

    lat, lon (rad), h (m); v_n (3,) m/s; q_nb (4,); omega_ib_b (3,) rad/s (compensated).
    """

    lat: float
    lon: float
    h: float
    v_n: np.ndarray
    q_nb: np.ndarray
    omega_ib_b: np.ndarray


def _sig(measured, default):
    s = np.array(measured, dtype=np.float64)
    return np.where(np.isfinite(s), s, default)


def plugin_gps_position(t, nominal: Nominal, config, layout, fix):
    """GPS position plug-in. ``fix = (lat, lon, h, sigma_ned (3,) or NaN)``.

    Returns ``(z, H, R)`` or ``None`` when the fix has a NaN coordinate.
    """
    lat, lon, h, sig = fix
    if not np.all(np.isfinite([lat, lon, h])):
        return None
    C = dcm_from_quat(np.asarray(nominal.q_nb, dtype=np.float64))
    return gps_position_meas(layout, nominal.lat, nominal.lon, nominal.h, C,
                             np.asarray(config.lever_arm_m, dtype=np.float64), lat, lon, h,
                             _sig(sig, config.gps_pos_sigma_m))


def plugin_gps_velocity(t, nominal: Nominal, config, layout, vel_n, sigma=None):
    """GPS velocity plug-in; ``None`` when the receiver gave no velocity (NaN)."""
    vel_n = np.asarray(vel_n, dtype=np.float64)
    if not np.all(np.isfinite(vel_n)):
        return None
    C = dcm_from_quat(np.asarray(nominal.q_nb, dtype=np.float64))
    s = config.gps_vel_sigma_m_per_s if sigma is None else _sig(sigma, config.gps_vel_sigma_m_per_s)
    return gps_velocity_meas(layout, np.asarray(nominal.v_n, dtype=np.float64), C,
                             np.asarray(nominal.omega_ib_b, dtype=np.float64),
                             np.asarray(config.lever_arm_m, dtype=np.float64), vel_n, s)


def plugin_nhc(t, nominal: Nominal, config, layout, C_vb=None):
    """Non-holonomic constraint plug-in (always applicable to a land vehicle)."""
    C = dcm_from_quat(np.asarray(nominal.q_nb, dtype=np.float64))
    C_vb = config.C_vb() if C_vb is None else np.asarray(C_vb, dtype=np.float64)
    return nhc_meas(layout, np.asarray(nominal.v_n, dtype=np.float64), C, C_vb,
                    config.nhc_sigma_m_per_s)


def plugin_height(t, nominal: Nominal, config, layout, h_ref):
    """Height constraint plug-in; ``None`` when no reference height is held (NaN)."""
    if not np.isfinite(h_ref):
        return None
    return height_meas(layout, float(nominal.h), float(h_ref), config.height_constraint_sigma_m)


def plugin_zupt(t, nominal: Nominal, config, layout, at_rest: bool):
    """ZUPT plug-in; ``None`` unless ``at_rest``."""
    if not at_rest:
        return None
    return zupt_meas(layout, np.asarray(nominal.v_n, dtype=np.float64), config.zupt_sigma_m_per_s)


def plugin_heading(t, nominal: Nominal, config, layout, gps_vel_n=None, mag_heading=None,
                   C_vb=None):
    """Heading plug-in: magnetometer heading if given, else GPS course over ground above
    ``config.heading_speed_threshold_m_per_s``; ``None`` otherwise or without a yaw state."""
    if layout[L_YAW] < 0:
        return None
    C = dcm_from_quat(np.asarray(nominal.q_nb, dtype=np.float64))
    C_vb = config.C_vb() if C_vb is None else np.asarray(C_vb, dtype=np.float64)
    if mag_heading is not None and np.isfinite(mag_heading):
        return heading_meas(layout, vehicle_heading(C, C_vb), float(mag_heading), config.heading_sigma_rad)
    if gps_vel_n is None:
        return None
    v = np.asarray(gps_vel_n, dtype=np.float64)
    if not np.all(np.isfinite(v[:2])) or np.hypot(v[0], v[1]) < config.heading_speed_threshold_m_per_s:
        return None
    return cog_heading_meas(layout, C, C_vb, v, float(np.max(config.gps_vel_sigma_m_per_s[:2])))


__all__ = [
    "Nominal",
    "wrap_pi",
    "ned_difference",
    "gps_position_meas",
    "gps_velocity_meas",
    "nhc_meas",
    "height_meas",
    "height_constraint_sigma",
    "zupt_meas",
    "zaru_meas",
    "heading_meas",
    "cog_heading_meas",
    "vehicle_heading",
    "course_over_ground",
    "plugin_gps_position",
    "plugin_gps_velocity",
    "plugin_nhc",
    "plugin_height",
    "plugin_zupt",
    "plugin_heading",
]
