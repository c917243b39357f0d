"""The error-state model of the 15-state EKF (:mod:`navcore.filters.ekf15`): state indices,
epoch flags and event codes, the system matrix ``F``, the noise input ``G``, the sensor-error
noise, the closed-loop correction and the attitude sigmas.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from navcore.ins.earth import (
    OMEGA_IE_RAD_PER_S,
    meridian_radius,
    normal_gravity,
    omega_en_n,
    omega_ie_n,
    transverse_radius,
)
from navcore.filters.kalman import (
    EKF15_ACCEL,
    EKF15_ATT,
    EKF15_GYRO,
    EKF15_N,
    EKF15_POS,
    EKF15_VEL,
    EKF21_ACCEL_SCALE,
    EKF21_GYRO_SCALE,
    mat_mul,
    mat_mul_t,
)
from navcore.ins.rotations import quat_from_rotvec_s, quat_mult_s, quat_normalize_into, skew


# first index of each block (from the one declaration in navcore.filters.kalman)
IP = EKF15_POS.start
IV = EKF15_VEL.start
IA = EKF15_ATT.start
IG = EKF15_GYRO.start
IB = EKF15_ACCEL.start
NX = EKF15_N
ISG = EKF21_GYRO_SCALE.start
ISA = EKF21_ACCEL_SCALE.start
NW = 12  # noise inputs [w_g, w_a, w_bg, w_ba]
#: Order of the Taylor discretization (:func:`navcore.filters.kalman.discretize_series`): the first
#: that carries the gyro noise into the position (``dt^5``); at ``dt = 0.5 s`` it matches
#: Van Loan to 5e-12 (Phi) and 2e-5 (Qd, relative to ``sqrt(Qd_ii Qd_jj)``).
EKF15_SERIES_ORDER = 5

#: Number of GPS position error states (N, E, D) appended to the state vector with
#: ``FilterConfig.gps_error_states`` (module doc, "GPS position error states").
GPS_ERR_N = 3

#: Probability of the motion test that must pass before an interval the rest detector
#: calls quiet is used for a ZUPT (:func:`_motion_nis`, 2 dof). Below the gate probability
#: of the updates on purpose: a ZUPT taken while the vehicle moves corrupts the velocity by
#: the whole speed and the filter never knows, a missed ZUPT only leaves the velocity to
#: the other measurements.
ZUPT_MOTION_PROBABILITY = 0.95

# epoch flags (bit field stored per filter epoch)
EPOCH_GPS = 1
EPOCH_OUTAGE = 2
EPOCH_ZUPT = 4
EPOCH_HEADING_RESET = 8
EPOCH_IMU_GAP = 16

# event codes of the kernel, turned into navcore.engine.nav_types.Event by the wrapper
_EV_OUTAGE_START = 0
_EV_OUTAGE_END = 1
_EV_FIX_REJECTED = 2
_EV_HEADING_INIT = 3
_EV_ZUPT_START = 4
_EV_ZUPT_END = 5
_EV_IMU_GAP = 6
_EV_FILTER_RESET = 7
_EV_NAMES = ("outage_start", "outage_end", "fix_rejected", "heading_init", "zupt_start",
             "zupt_end", "imu_gap", "filter_reset")


@njit(cache=True)
def error_model_F(lat, h, v_n, C_nb, f_n, tau_g_s, tau_a_s):
    """Continuous-time system matrix of the 15-state psi-angle error model (module doc).

    Parameters
    ----------
    lat : float
        Latitude (rad).
    h : float
        Ellipsoidal height (m).
    v_n : ndarray, shape (3,)
        NED velocity (m/s).
    C_nb : ndarray, shape (3, 3)
        Attitude.
    f_n : ndarray, shape (3,)
        Specific force in NED (m/s^2).
    tau_g_s, tau_a_s : float
        Gauss-Markov correlation times of the gyro and accelerometer biases (s); ``inf``
        for random constants.

    Returns
    -------
    ndarray, shape (15, 15)
        ``F`` (1/s and mixed units, state order of the module doc).
    """
    F = np.zeros((NX, NX))
    rn = meridian_radius(lat) + h
    re = transverse_radius(lat) + h
    sl = np.sin(lat)
    cl = np.cos(lat)
    tl = sl / cl
    vN = v_n[0]
    vE = v_n[1]
    vD = v_n[2]
    W = OMEGA_IE_RAD_PER_S

    # position rows
    F[IP + 0, IV + 0] = 1.0
    F[IP + 1, IV + 1] = 1.0
    F[IP + 2, IV + 2] = 1.0
    F[IP + 0, IP + 0] = -vD / rn
    F[IP + 0, IP + 2] = vN / rn
    F[IP + 1, IP + 0] = vE * tl / rn
    F[IP + 1, IP + 1] = -(vD / re + vN * tl / rn)
    F[IP + 1, IP + 2] = vE / re

    # rate-error sensitivities: d omega_ie / d dp, d omega_en / d dp, d omega_en / d dv
    Mie_p = np.zeros((3, 3))
    Mie_p[0, 0] = -W * sl / rn
    Mie_p[2, 0] = -W * cl / rn
    Men_p = np.zeros((3, 3))
    Men_p[0, 2] = vE / (re * re)
    Men_p[1, 2] = -vN / (rn * rn)
    Men_p[2, 0] = -vE / (rn * re * cl * cl)
    Men_p[2, 2] = -vE * tl / (re * re)
    Men_v = np.zeros((3, 3))
    Men_v[0, 1] = 1.0 / re
    Men_v[1, 0] = -1.0 / rn
    Men_v[2, 1] = -tl / re

    w_ie = omega_ie_n(lat)
    w_en = omega_en_n(lat, h, v_n)
    Sv = skew(v_n)

    # velocity rows
    A_vv = -skew(2.0 * w_ie + w_en) + mat_mul(Sv, Men_v)
    A_vp = mat_mul(Sv, 2.0 * Mie_p + Men_p)
    A_vpsi = -skew(f_n)
    g = normal_gravity(lat, h)
    A_vp[2, 2] += 2.0 * g / (np.sqrt(meridian_radius(lat) * transverse_radius(lat)) + h)
    # attitude rows
    A_pp = -skew(w_ie + w_en)
    A_pv = -Men_v
    A_pdp = -(Mie_p + Men_p)
    for i in range(3):
        for j in range(3):
            F[IV + i, IV + j] = A_vv[i, j]
            F[IV + i, IP + j] = A_vp[i, j]
            F[IV + i, IA + j] = A_vpsi[i, j]
            F[IV + i, IB + j] = C_nb[i, j]
            F[IA + i, IA + j] = A_pp[i, j]
            F[IA + i, IV + j] = A_pv[i, j]
            F[IA + i, IP + j] = A_pdp[i, j]
            F[IA + i, IG + j] = C_nb[i, j]
    for i in range(3):
        F[IG + i, IG + i] = -1.0 / tau_g_s
        F[IB + i, IB + i] = -1.0 / tau_a_s
    return F


@njit(cache=True)
def noise_input_G(C_nb):
    """Noise input matrix ``G`` (15, 12) for ``w = [w_g, w_a, w_bg, w_ba]`` (module doc)."""
    G = np.zeros((NX, NW))
    for i in range(3):
        for j in range(3):
            G[IA + i, j] = C_nb[i, j]
            G[IV + i, 3 + j] = C_nb[i, j]
        G[IG + i, 6 + i] = 1.0
        G[IB + i, 9 + i] = 1.0
    return G


@njit(cache=True)
def sensor_error_noise(C_nb, omega_b, f_dyn_b, sig, T_c):
    """PSDs (3, 3) of the attitude and velocity error rates caused by the scale-factor
    and misalignment residuals the filter has no states for.

    A residual scale factor ``s_i`` and misalignment ``M_ij`` make the sensor error
    ``(diag(s) + M) u`` proportional to the measured quantity ``u`` (rate or specific
    force): no error at rest, a coherent one through each turn or braking. For independent
    elements of 1-sigma ``sigma_s`` (scale) and ``sigma_m`` (misalignment), body axis ``i``
    has variance ``sigma_s^2 u_i^2 + sigma_m^2 (|u|^2 - u_i^2)``. An error held over a
    manoeuvre of duration ``T_c`` is modelled as white noise of PSD ``var T_c``: over the
    manoeuvre it gives the variance ``var T_c^2`` of the coherent error ``(s + M) u T_c``
    (Groves 2013 ch. 14 for the error terms, ch. 3 for the white-noise approximation of
    correlated errors). The accelerometer part acts on the specific force less the
    gravity held at rest (its constant part is in the bias states).

    Parameters
    ----------
    C_nb : (3, 3) mean attitude of the interval.
    omega_b : (3,) mean body rate (rad/s);  f_dyn_b : (3,) specific force less gravity,
        body axes (m/s^2).
    sig : (4,) ``[sigma_s gyro, sigma_m gyro, sigma_s accel, sigma_m accel]``
        (dimensionless, rad).
    T_c : float, manoeuvre correlation time (s).

    Returns
    -------
    Q_att, Q_vel : (3, 3) NED PSDs, rad^2/s and m^2/s^3.
    """
    w2 = omega_b[0] * omega_b[0] + omega_b[1] * omega_b[1] + omega_b[2] * omega_b[2]
    f2 = f_dyn_b[0] * f_dyn_b[0] + f_dyn_b[1] * f_dyn_b[1] + f_dyn_b[2] * f_dyn_b[2]
    dg = np.zeros((3, 3))
    da = np.zeros((3, 3))
    for i in range(3):
        wi = omega_b[i] * omega_b[i]
        fi = f_dyn_b[i] * f_dyn_b[i]
        dg[i, i] = (sig[0] * sig[0] * wi + sig[1] * sig[1] * (w2 - wi)) * T_c
        da[i, i] = (sig[2] * sig[2] * fi + sig[3] * sig[3] * (f2 - fi)) * T_c
    return mat_mul_t(mat_mul(C_nb, dg), C_nb), mat_mul_t(mat_mul(C_nb, da), C_nb)


@njit(cache=True)
def apply_correction(lat, lon, h, v_n, q_nb, x):
    """Remove an estimated error ``x`` (15,) from a nominal state (closed-loop reset).

    ``lat -= dN / (R_N + h)``, ``lon -= dE / ((R_E + h) cos lat)``, ``h += dD``,
    ``v -= dv``, ``C_nb <- exp(-[psi x]) C_nb_ins`` i.e. ``q <- q(-psi) ⊗ q``.

    Returns
    -------
    lat, lon, h : float;  v_n : (3,);  q_nb : (4,)
    """
    v2 = np.empty(3)
    q2 = np.empty(4)
    lat2, lon2, h2 = apply_correction_into(lat, lon, h, v_n, q_nb, x, v2, q2)
    return lat2, lon2, h2, v2, q2


@njit(cache=True)
def apply_correction_into(lat, lon, h, v_n, q_nb, x, v_out, q_out):
    """:func:`apply_correction` writing the velocity and attitude into ``v_out`` (3,) and
    ``q_out`` (4,) (they may be ``v_n`` / ``q_nb`` themselves). The same operations in the
    same order: bit-identical results, no allocation.

    Returns
    -------
    lat, lon, h : float
    """
    rn = meridian_radius(lat) + h
    re = transverse_radius(lat) + h
    lat2 = lat - x[IP + 0] / rn
    lon2 = lon - x[IP + 1] / (re * np.cos(lat))
    h2 = h + x[IP + 2]
    for i in range(3):
        v_out[i] = v_n[i] - x[IV + i]
    # q(-psi) ⊗ q_nb, all of q_nb read before q_out (which may be q_nb) is written
    w, a, b, c = quat_from_rotvec_s(-x[IA], -x[IA + 1], -x[IA + 2])
    q_out[0], q_out[1], q_out[2], q_out[3] = quat_mult_s(w, a, b, c, q_nb[0], q_nb[1], q_nb[2], q_nb[3])
    quat_normalize_into(q_out, q_out)
    return lat2, lon2, h2


@njit(cache=True)
def euler_sigma(P_att, yaw):
    """1-sigma of roll, pitch, yaw from the NED tilt covariance (3, 3).

    For small tilts roll and pitch errors are the tilts about the horizontal heading axes
    (forward, right): ``Rz(-yaw)`` applied to the N, E block; the yaw error is ``psi_D``.
    """
    c = np.cos(yaw)
    s = np.sin(yaw)
    a = P_att[0, 0]
    b = P_att[0, 1]
    d = P_att[1, 1]
    s_f = c * c * a + 2.0 * c * s * b + s * s * d
    s_r = s * s * a - 2.0 * c * s * b + c * c * d
    out = np.empty(3)
    out[0] = np.sqrt(max(s_f, 0.0))
    out[1] = np.sqrt(max(s_r, 0.0))
    out[2] = np.sqrt(max(P_att[2, 2], 0.0))
    return out


@njit(cache=True)
def _velocity_sigma_max(P):
    """Largest 1-sigma of the horizontal velocity (m/s): the square root of the larger
    eigenvalue of the N, E velocity covariance."""
    a = P[IV, IV]
    b = P[IV, IV + 1]
    d = P[IV + 1, IV + 1]
    return np.sqrt(max(0.5 * (a + d) + np.sqrt(0.25 * (a - d) * (a - d) + b * b), 0.0))


@njit(cache=True)
def _motion_nis(v_n, P, zupt_sig):
    """NIS of the hypothesis "at rest" on the horizontal INS velocity (2 dof):
    ``v_h^T (P_vh + zupt_sig^2 I)^-1 v_h`` with ``P_vh`` the N, E velocity covariance."""
    a = P[IV, IV] + zupt_sig * zupt_sig
    b = P[IV, IV + 1]
    d = P[IV + 1, IV + 1] + zupt_sig * zupt_sig
    det = a * d - b * b
    if det <= 0.0:
        return np.inf
    return (d * v_n[0] * v_n[0] - 2.0 * b * v_n[0] * v_n[1] + a * v_n[1] * v_n[1]) / det


#: Fixes after an outage that re-acquire the GPS at once when the gate rejects them (the
#: INS error grew in the outage; the covariance is inflated by the innovation, as after
#: GATE_RECOVERY_FIXES rejections in a row).
