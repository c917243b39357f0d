"""15-state error-state extended Kalman filter (closed loop) for loosely coupled INS/GPS.

State (layout declared once in :mod:`navcore.filters.kalman`: ``EKF15_POS``, ``EKF15_VEL``,
``EKF15_ATT``, ``EKF15_GYRO``, ``EKF15_ACCEL``)::

    x = [dp_ned (3) m, dv_ned (3) m/s, psi_ned (3) rad, b_g (3) rad/s, b_a (3) m/s^2]

optionally followed by the gyro and accelerometer scale factors (6, ``EKF21_*``) and the
GPS position errors (3, m, "GPS position error states" below; :func:`state_layout`).

errors are *INS minus truth* (see :mod:`navcore.filters.kalman`): ``C_nb_ins = (I + [psi x]) C_nb``,
``b_g`` / ``b_a`` the residual gyro / accelerometer biases (measured minus true) left after
the running bias estimates are subtracted from the increments.

Error model (psi-angle form in NED; Groves 2013 §14.2.4 eq. 14.63-14.71 without the
simplifications, Shin 2005 §2.4). With ``R_N' = R_N + h``, ``R_E' = R_E + h``, ``L`` the
latitude, ``omega_in = omega_ie + omega_en``, ``f_n = C_nb f_b``:

* position (NED metres ``dN = R_N' dL``, ``dE = R_E' cos L dlambda``, ``dD = -dh``),
  derived from ``dL' = dv_N / R_N' + ...``::

      dN' = dv_N - v_D dN / R_N' + v_N dD / R_N'
      dE' = dv_E + v_E tan L dN / R_N' - (v_D / R_E' + v_N tan L / R_N') dE + v_E dD / R_E'
      dD' = dv_D

* velocity: ``dv' = -[f_n x] psi + C_nb b_a - [(2 omega_ie + omega_en) x] dv
  + [v x] (2 d omega_ie + d omega_en) + dg``, with ``dg_D = 2 g dD / (sqrt(R_N R_E) + h)``;
* attitude: ``psi' = -[omega_in x] psi - d omega_in + C_nb b_g``, where the rate errors
  ``d omega_ie = Omega [-sin L, 0, -cos L] dL`` and
  ``d omega_en = [dv_E / R_E' + v_E dD / R_E'^2, -dv_N / R_N' - v_N dD / R_N'^2,
  -tan L dv_E / R_E' - v_E dN / (R_N' R_E' cos^2 L) - v_E tan L dD / R_E'^2]``;
* biases: random walks ``b' = w`` driven by the PSDs ``2 B^2 / tau + K^2`` of
  :class:`~navcore.filters.config.FilterConfig` (``tau`` = ``bias_correlation_time_s``).
  A first-order Gauss-Markov state ``b' = -b / tau + w`` with the same PSD (the paper's
  drift model, still available: ``bias_random_walk=False``) reverts to the steady-state
  sigma ``sqrt(B^2 + K^2 tau / 2)`` after a few ``tau``: it forgets the turn-on residual,
  the rate random walk ``K`` (unbounded) and the flicker floor's long correlation times,
  and after a 1 h GPS outage it claimed a z-gyro bias known to 1.7 deg/h when the
  simulated one was off by 4-14 deg/h. The random walk has the same short-term growth
  (``2 B^2 t / tau`` against ``2 B^2 t / tau`` for ``t << tau``) and keeps growing.

System noise ``G w`` with ``w = [w_g, w_a, w_bg, w_ba]``: ``psi' += C_nb w_g`` (ARW PSD
``Q_g^2``), ``dv' += C_nb w_a`` (VRW PSD ``Q_a^2``), identity on the bias states.
The scale-factor and misalignment residuals (no states with 15; misalignment only with
the 21-state option) add white noise on ``psi'`` and ``dv'`` proportional to the interval's
mean rate and specific force less gravity, :func:`sensor_error_noise`: without it the
filter read the vertical velocity error a braking leaves through the accelerometer
misalignment (0.8 mrad of 1 m/s^2 over 12 s: 1 cm/s) as the drift of a whole outage, and
each stop's ZUPT moved the height by metres (a 1 h outage, ``table2``: 60 m vertical error
against a 5.5 m sigma; 8 m against 4 m with it).

Processing loop (one numba kernel, :func:`ekf15_kernel`)
-------------------------------------------------------
1. Every IMU sample: subtract the running bias estimates from the increments, one
   full mechanization step (:mod:`navcore.ins.strapdown`), and accumulate the time-weighted
   attitude quaternion and the NED velocity increment ``C_nb dv``.
2. Every ``kf_period_s`` and at the first IMU sample at or after each GPS fix (filter
   epoch, on an IMU sample time; at most one fix epoch per half period, the period restarts
   at each epoch): ``F`` at the interval's
   mean attitude (normalized mean quaternion) and mean specific force (``F`` is linear in
   both, so this equals the mean of ``F`` over the interval to second order in the turn
   within it) with the epoch's position and velocity; ``Phi, Qd`` by the truncated Taylor
   series of :func:`navcore.filters.kalman.discretize_series` (order :data:`EKF15_SERIES_ORDER`)
   and ``P- = Phi P+ Phi^T + Qd`` (``x- = Phi x+ = 0`` in closed loop).
3. Measurements, each gated by a chi-square test on its NIS (:func:`navcore.filters.kalman.
   correct_gated`): GPS position and velocity with lever arm (the latest fix of the
   interval, moved to the epoch, at most one sample period later, with the INS velocity); vehicle heading from GPS course
   once at start (in-motion heading initialization, a hard reset of yaw); during a GPS
   outage the non-holonomic constraint (white-equivalent sigma of a constraint error
   correlated over ``nhc_correlation_time_s``, :func:`nhc_white_equivalent_sigma`) and a
   height constraint at the last GPS height (sigma: ``height_constraint_sigma_m`` and the
   fix's vertical sigma, growing with the distance travelled; its error is the same every
   epoch, so the vertical variance is held at the constraint's and not averaged below,
   :func:`navcore.filters.measurements.correlated_constraint_variance`); a zero-velocity update and a zero angular
   rate update (ZARU, :func:`navcore.filters.measurements.zaru_meas`, [Groves] §15.3.3) while at
   rest. Rest is an interval the detector (``at_rest``) calls quiet *and* whose horizontal
   INS velocity is consistent with zero (:func:`_motion_nis`, gate
   :data:`ZUPT_MOTION_PROBABILITY`) *and* slower than
   :data:`navcore.filters.measurements.ZUPT_INS_SPEED_M_PER_S`: an IMU cannot tell a cruise at
   constant velocity from rest, the INS velocity can (the test alone has no power once the
   velocity sigma is large: late in a 100 s outage an INS at 8 m/s with a 2.8 m/s
   along-track sigma passed it, and the ZUPT threw the position 150 m off) *and* with a
   velocity sigma small enough for the test to tell rest from a cruise at
   ``heading_speed_threshold_m_per_s`` (largest horizontal velocity sigma times the gate's
   sigma below it): an INS whose velocity drifted to zero during a cruise (``datasheet``,
   40 s into a long outage) otherwise took ZUPTs at 12 m/s. GPS positions are updated (without the GPS error states)
   with the white-equivalent noise of their correlated error but gated on their marginal
   sigma
   (:func:`navcore.filters.kalman.correct_gated_split`), so that single outliers of a few tens of
   metres are rejected. After
   :data:`navcore.filters.kalman.GATE_RECOVERY_FIXES` consecutive rejected GPS positions
   (velocities) the position (velocity) covariance is inflated by the innovation and the
   fix is taken (a ``filter_reset`` event): the filter re-acquires the GPS after an outage
   whose error grew beyond the model; the first :data:`REACQUIRE_FIXES` fixes after an
   outage are taken that way at once.
4. Feedback: position, velocity and attitude corrected with ``x+``, ``x+`` of the biases
   added to the running bias estimates, ``x <- 0``.

GPS position error states
-------------------------
A receiver's position error is mostly correlated over minutes (atmosphere, orbit and
clock, multipath; [Groves] §9.4): with ``FilterConfig.gps_error_states`` the GPS error
``b = p_gps - p`` (NED, m) is carried as three more states, the last of the vector
(:func:`state_layout`), first-order Gauss-Markov ``b' = -b / tau + w`` with ``tau =
gps_error_correlation_time_s`` and the steady-state variance ``f sigma_fix^2`` (``f =
gps_error_correlated_fraction``, ``sigma_fix`` the latest fix's reported sigma): the
augmentation of the state with the time-correlated part of the measurement noise
([Groves] ch. 3 and 14: time-correlated measurement errors as states; [Bryson]). The position measurement becomes

    z = p_ins - p_gps = dp - b + w,   R = (1 - f) sigma_fix^2 (the white part),

gated on its marginal sigma (``H P H^T`` holds the correlated part). In closed loop the
state is the residual of a running estimate ``b_hat`` (``z`` is formed with ``p_gps -
b_hat``; ``b_hat`` decays by ``exp(-dt / tau)`` each interval and takes the state at each
feedback, like the bias estimates). During an outage the states only propagate (not
observable); the smoother smooths them with the others, which lets it tell the GPS error
at the end of an outage from the INS error. Without the states the fixes' noise is
inflated to a white equivalent instead (:func:`ekf15_kernel`, ``gps_corr_s``).

Everything the RTS smoother (:mod:`navcore.filters.smoother`) needs is stored: at each epoch
``x+`` (the correction applied), ``P-``, ``P+``, ``Phi`` (from the previous epoch), and the
nominal (corrected) trajectory at the IMU rate.

References
----------
.. [Groves] P. D. Groves, "Principles of GNSS, Inertial, and Multisensor Integrated
   Navigation Systems", 2nd ed., Artech House, 2013, ch. 14 (INS error models, system
   noise), §14.3 and ch. 16 (loosely coupled integration, closed-loop correction).
.. [Bryson] A. E. Bryson, L. J. Henrikson, "Estimation using sampled data containing
   sequentially correlated noise", Journal of Spacecraft and Rockets 5(6), 1968,
   pp. 662-665.
.. [Shin] E.-H. Shin, "Estimation techniques for low-cost inertial navigation", PhD thesis,
   University of Calgary, UCGE 20219, 2005, §2.4 (psi-angle error model), §5.3 (NHC).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from navcore.ins.units import G0_M_PER_S2
from navcore.ins.earth import (
    OMEGA_IE_RAD_PER_S,
    meridian_radius,
    normal_gravity,
    omega_en_n,
    omega_ie_n,
    transverse_radius,
)
from navcore.filters.kalman import (
    propagate_covariance,
    record_innovation,
    assign_state,
    EKF15_ACCEL,
    EKF15_ATT,
    EKF15_GYRO,
    EKF15_N,
    EKF15_POS,
    EKF15_VEL,
    EKF21_ACCEL_SCALE,
    EKF21_GYRO_SCALE,
    EKF21_N,
    GATE_RECOVERY_FIXES,
    LAYOUT_EKF15,
    LAYOUT_EKF21,
    make_layout,
    chi2_threshold,
    chi2_thresholds,
    correct_gated,
    correct_gated_split,
    discretize_series,
    mat_mul,
    mat_mul_t,
    mat_vec,
)
from navcore.filters.measurements import (  # noqa: F401 (white-equivalent helpers re-exported)
    ZUPT_INS_SPEED_M_PER_S,
    nhc_white_equivalent_sigma,
    white_equivalent_factor,
    correlated_constraint_variance,
    course_over_ground,
    gps_position_meas,
    gps_velocity_meas,
    height_constraint_sigma,
    height_meas,
    nhc_meas,
    vehicle_heading,
    wrap_pi,
    zaru_meas,
    zupt_meas,
)
from navcore.engine.nav_types import (
    MEAS_GPS_POS,
    MEAS_GPS_VEL,
    MEAS_HEADING,
    MEAS_HEIGHT,
    MEAS_NHC,
    MEAS_ZUPT,
    MODE_FEEDBACK,
    Event,
    FilterLog,
    GpsData,
    ImuData,
    Innovations,
    Mounting,
    NavSolution,
    VariantResult,
)
from navcore.ins.rotations import (
    dcm_from_quat,
    euler_from_quat,
    quat_from_rotvec,
    quat_from_rotvec_s,
    quat_mult,
    quat_mult_s,
    quat_normalize,
    quat_normalize_into,
    quat_rotate_ss,
    skew,
)
from navcore.ins.strapdown import mech_full_s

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


# --- error model ----------------------------------------------------------------------------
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
REACQUIRE_FIXES = 2
#: Samples of INS velocity kept for the receiver's velocity latency (0.5 s at 2 kHz).
VEL_HISTORY = 1024


@njit(cache=True)
def _velocity_at(rb_t, rb_v, rb_i, tt, v_now, t_now, out):
    # INS velocity at time tt from the history ring (linear between samples); the current
    # velocity at or after t_now, the oldest kept before the history
    if tt >= t_now:
        for i in range(3):
            out[i] = v_now[i]
        return
    R = rb_t.shape[0]
    j = (rb_i - 1) % R  # newest
    for _n in range(R - 1):
        jp = (j - 1) % R
        if rb_t[jp] == -np.inf:
            break  # no older sample kept: the oldest one
        if rb_t[jp] <= tt:
            w = (tt - rb_t[jp]) / (rb_t[j] - rb_t[jp]) if rb_t[j] > rb_t[jp] else 0.0
            for i in range(3):
                out[i] = rb_v[jp, i] + w * (rb_v[j, i] - rb_v[jp, i])
            return
        j = jp
    for i in range(3):
        out[i] = rb_v[j, i]


@njit(cache=True)
def _push_event(ev_code, ev_t, ne, code, t):
    # the buffer is sized for every epoch event; only IMU-gap events can exhaust it, and
    # the ones beyond the capacity are dropped (their epochs still carry EPOCH_IMU_GAP)
    if ne < ev_code.shape[0]:
        ev_code[ne] = code
        ev_t[ne] = t
        return ne + 1
    return ne


@njit(cache=True, nogil=True)
def ekf15_kernel(t, dth, dvel, dts,
                 gps_t, gps_lat, gps_lon, gps_h, gps_vel, gps_sp, gps_sv,
                 lat0, lon0, h0, v0, q0, bg0, ba0, P0,
                 qc, tau_g, tau_a, period, lever_b, C_vb, gates,
                 def_pos_sig, def_vel_sig, nhc_sig, height_sig, zupt_sig, at_rest,
                 outage_thr, heading_thr, heading_init_needed, use_constraints, gps_corr_s,
                 layout, sg0, sa0, height_grade, motion_gate, zaru_sig, use_zaru, rest_speed,
                 sensor_sig, maneuver_T, ige, gps_frac, vel_lag):
    """The whole EKF run, 15 or 21 states (see the module doc for the steps).

    Parameters
    ----------
    t, dts : (N,) sample end times and periods (s);  dth, dvel : (N, 3) increments.
    gps_t : (M,); gps_lat, gps_lon, gps_h : (M,); gps_vel, gps_sp, gps_sv : (M, 3)
        GPS fixes, velocity (NaN where absent) and 1-sigma (NaN -> defaults).
    lat0, lon0, h0, v0 (3,), q0 (4,) : initial nominal state at ``t[0] - dts[0]``.
    bg0, ba0 : (3,) initial bias estimates;  P0 : (n, n) initial covariance, ``n`` = 15
        or 21 (with scale-factor states, ``layout`` = ``LAYOUT_EKF21``).
    qc : (12,) PSDs of ``w``;  tau_g, tau_a : bias correlation times (s).
    period : filter interval (s);  lever_b : (3,);  C_vb : (3, 3).
    gates : (16,) NIS gate per dimension.
    def_pos_sig, def_vel_sig : (3,);  nhc_sig : (2,);  height_sig, zupt_sig : float.
    at_rest : (N,) bool, rest detector per sample (ZUPT over an interval at rest).
    outage_thr : no fix for longer than this (s) is an outage.
    heading_thr : speed (m/s) above which GPS course initializes the heading.
    heading_init_needed : bool, initialize yaw from GPS course at the first chance.
    use_constraints : bool, NHC + height during outages.
    gps_corr_s : correlation time of the GPS position errors (s), 0 for white errors.
        Without GPS error states (``ige < 0``) the position noise is inflated to the
        variance of a white sequence with the same low-frequency power,
        ``R (1 + rho) / (1 - rho)``, ``rho = exp(-dt_fix / tau)``; with them it is the
        time constant of their Gauss-Markov model.
    layout : (LAYOUT_SIZE,) int64, from :func:`state_layout` (``L_N`` = the state size
        ``n``: 15, 18, 21 or 24).
    sg0, sa0 : (3,) initial scale-factor estimates (dimensionless, used with 21 states).
    height_grade : float, 1-sigma road grade (dimensionless): the height constraint's sigma
        grows with the distance travelled in the outage
        (:func:`navcore.filters.measurements.height_constraint_sigma`).
    motion_gate : float, chi-square gate (2 dof) of the motion test: an interval the rest
        detector calls quiet is taken as rest only if the INS horizontal velocity is
        consistent with zero, ``v_h^T (P_vh + R_zupt)^-1 v_h <= motion_gate``.
    zaru_sig : (3,) 1-sigma of the mean rate over one interval at rest (rad/s).
    use_zaru : bool, zero angular rate update with each ZUPT.
    rest_speed : float, the horizontal INS speed must also be below this (m/s) for a ZUPT
        (:data:`navcore.filters.measurements.ZUPT_INS_SPEED_M_PER_S`): the motion test alone has no
        power when the velocity sigma is large.
    sensor_sig : (4,) scale-factor and misalignment residual sigmas (gyro scale, gyro
        misalignment, accel scale, accel misalignment; the scale terms 0 with scale-factor
        states), :func:`sensor_error_noise`;  maneuver_T : its correlation time (s).
    ige : int, index of the first GPS position error state (N, E, D; the last three
        states), -1 without them (module doc, "GPS position error states").
    gps_frac : float, fraction of each fix's variance that is time-correlated (the GPS
        error states' share); the rest is the white noise of the update.
    vel_lag : float, latency of the receiver's velocity behind its position (s): a fix's
        velocity is compared with the INS velocity at the fix time minus ``vel_lag``
        (kept for the last :data:`VEL_HISTORY` samples, corrected with each feedback).

    Returns
    -------
    tuple of arrays, unpacked by :func:`run_ekf15`.
    """
    N = t.shape[0]
    # epochs: every ``period`` and at the IMU sample of each fix (at most one per half period)
    K = int(np.ceil((t[N - 1] - (t[0] - dts[0])) / (0.5 * period))) + 2
    # nominal trajectory at the IMU rate (row 0 = initial state)
    n_lat = np.empty(N + 1)
    n_lon = np.empty(N + 1)
    n_h = np.empty(N + 1)
    n_v = np.empty((N + 1, 3))
    n_q = np.empty((N + 1, 4))
    s_pos = np.empty((N + 1, 3))
    s_vel = np.empty((N + 1, 3))
    s_eul = np.empty((N + 1, 3))
    # filter epochs
    e_t = np.empty(K)
    e_row = np.empty(K, dtype=np.int64)
    e_flags = np.zeros(K, dtype=np.int64)
    nx = P0.shape[0]
    with_gps_err = ige >= 0
    with_scale = (nx - GPS_ERR_N if with_gps_err else nx) == EKF21_N
    e_x = np.zeros((K, nx))
    e_Pm = np.empty((K, nx, nx))
    e_Pp = np.empty((K, nx, nx))
    e_Phi = np.empty((K, nx, nx))
    e_bias = np.empty((K, 12))
    e_gerr = np.zeros((K, 3))
    # innovations
    J = 6 * K
    inn_t = np.empty(J)
    inn_kind = np.empty(J, dtype=np.int8)
    inn_z = np.full((J, 3), np.nan)
    inn_sig = np.full((J, 3), np.nan)
    inn_nis = np.empty(J)
    inn_thr = np.empty(J)
    inn_acc = np.empty(J, dtype=np.bool_)
    # events (code, time)
    ev_code = np.empty(4 * K + 1024, dtype=np.int64)
    ev_t = np.empty(ev_code.shape[0])
    ne = 0

    lat = lat0
    lon = lon0
    h = h0
    v = v0.copy()
    q = quat_normalize(q0.copy())
    bg = bg0.copy()
    ba = ba0.copy()
    sg = sg0.copy()
    sa = sa0.copy()
    P = P0.copy()
    yaw_idx = IA + 2
    # GPS position error states: running estimate of the error (GPS minus truth, NED, m)
    # and the variance of its correlated part (fraction gps_frac of the latest fix's)
    gerr = np.zeros(3)
    gerr_var = np.zeros(3)
    if with_gps_err:
        for i in range(3):
            gerr_var[i] = P0[ige + i, ige + i]

    t_start = t[0] - dts[0]
    n_lat[0] = lat
    n_lon[0] = lon
    n_h[0] = h
    n_v[0] = v
    n_q[0] = q
    sig_p = np.sqrt(np.diag(P)[IP : IP + 3])
    sig_v = np.sqrt(np.diag(P)[IV : IV + 3])
    sig_e = euler_sigma(P[IA : IA + 3, IA : IA + 3], euler_from_quat(q)[2])
    s_pos[0] = sig_p
    s_vel[0] = sig_v
    s_eul[0] = sig_e

    # Phi of the very first epoch maps the initial state (t_start) forward
    t_acc = 0.0
    next_epoch = t_start + period
    ke = 0
    jn = 0
    gi = 0
    M = gps_t.shape[0]
    last_fix_t = t_start
    prev_fix_t = -np.inf
    last_fix_h = np.nan
    last_fix_sh = 0.0
    have_fix = False
    in_outage = False
    heading_done = not heading_init_needed
    rest_all = True
    in_zupt = False
    gap_in_interval = False
    dth_prev = np.zeros(3)
    dv_prev = np.zeros(3)
    dthc = np.zeros(3)
    dvc = np.zeros(3)
    omega_b = np.zeros(3)
    f_mean = np.zeros(3)
    w_mean = np.zeros(3)
    f_dyn_n = np.zeros(3)
    x = np.zeros(nx)
    # interval sums of C_nb diag(dtheta_b) and C_nb diag(dv_b) (scale-factor columns of F)
    acc_Cw = np.zeros((3, 3))
    acc_Cf = np.zeros((3, 3))
    F = np.zeros((nx, nx))
    G = np.zeros((nx, NW))
    dist_outage = 0.0
    n_rej_pos = 0
    n_rej_vel = 0
    reacquire = 0  # fixes after an outage that are taken at once when the gate rejects them
    acc_q = np.zeros(4)
    acc_dvn = np.zeros(3)
    acc_dth = np.zeros(3)
    dvn_k = np.zeros(3)
    Qc = np.diag(qc)
    w_T = np.empty((nx, nx))
    w_Tt = np.empty((nx, nx))
    w_C = np.empty((nx, nx))
    # INS velocity history for the receiver's velocity latency
    rb_t = np.full(VEL_HISTORY, -np.inf)
    rb_v = np.zeros((VEL_HISTORY, 3))
    rb_i = 0
    v_use = np.zeros(3)

    for k in range(N):
        dt_nom = dts[k]
        dt_m = dt_nom
        scale = 1.0
        if k > 0:
            gap = t[k] - t[k - 1]
            if gap > 1.5 * dt_nom:
                # lost samples: the increment is stretched over the gap at constant rate
                dt_m = gap
                scale = gap / dt_nom
                gap_in_interval = True
                ne = _push_event(ev_code, ev_t, ne, _EV_IMU_GAP, t[k - 1])
        for i in range(3):
            dth_prev[i] = dthc[i]
            dv_prev[i] = dvc[i]
            dthc[i] = (dth[k, i] - bg[i] * dt_nom) * scale / (1.0 + sg[i])
            dvc[i] = (dvel[k, i] - ba[i] * dt_nom) * scale / (1.0 + sa[i])
        # NED velocity increment with the attitude at the start of the sample, and the
        # time-weighted attitude (trapezoid over the sample) for the interval means
        dvn_k[0], dvn_k[1], dvn_k[2] = quat_rotate_ss(q[0], q[1], q[2], q[3], dvc[0], dvc[1], dvc[2])
        for i in range(3):
            acc_dvn[i] += dvn_k[i]
            acc_dth[i] += dthc[i]
        for i in range(4):
            acc_q[i] += 0.5 * q[i] * dt_m
        if with_scale:
            C_k = dcm_from_quat(q)
            for i in range(3):
                for j in range(3):
                    acc_Cw[i, j] += C_k[i, j] * dthc[j]
                    acc_Cf[i, j] += C_k[i, j] * dvc[j]
        if in_outage:
            dist_outage += np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) * dt_m
        # scalars in and out: arrays passed to a call in this loop cost atomic reference
        # counting
        (lat, lon, h, v[0], v[1], v[2], q[0], q[1], q[2], q[3]) = mech_full_s(
            lat, lon, h, v[0], v[1], v[2], q[0], q[1], q[2], q[3],
            dth_prev[0], dth_prev[1], dth_prev[2], dv_prev[0], dv_prev[1], dv_prev[2],
            dthc[0], dthc[1], dthc[2], dvc[0], dvc[1], dvc[2], dt_m)
        for i in range(4):
            acc_q[i] += 0.5 * q[i] * dt_m
        t_acc += dt_m
        rb_t[rb_i] = t[k]
        for i in range(3):
            rb_v[rb_i, i] = v[i]
        rb_i = (rb_i + 1) % VEL_HISTORY
        if not at_rest[k]:
            rest_all = False

        # an epoch every period, and at the first sample at or after a fix (the fix is then
        # moved by at most one sample period to the epoch; at most one fix epoch per half
        # period); the period restarts at each epoch
        is_epoch = t[k] >= next_epoch - 1e-6 * period
        if not is_epoch and gi < M and gps_t[gi] <= t[k] + 1e-6 and t_acc >= 0.5 * period - 1e-9:
            is_epoch = True
        if is_epoch and ke < K:
            # --- time update over the interval: F at the interval's mean attitude and
            # specific force (F is linear in both) and the epoch's position and velocity,
            # truncated Taylor discretization ---
            for i in range(3):
                omega_b[i] = dthc[i] / dt_m
                f_mean[i] = acc_dvn[i] / t_acc
            C_mean = dcm_from_quat(quat_normalize(acc_q))
            F15 = error_model_F(lat, h, v, C_mean, f_mean, tau_g, tau_a)
            G15 = noise_input_G(C_mean)
            for i in range(NX):
                for j in range(NX):
                    F[i, j] = F15[i, j]
                for j in range(NW):
                    G[i, j] = G15[i, j]
            if with_scale:
                # psi' += C_nb diag(omega_b) ds_g, dv' += C_nb diag(f_b) ds_a (interval means)
                for i in range(3):
                    for j in range(3):
                        F[IA + i, ISG + j] = acc_Cw[i, j] / t_acc
                        F[IV + i, ISA + j] = acc_Cf[i, j] / t_acc
            Phi, Qd = discretize_series(F, G, Qc, t_acc, EKF15_SERIES_ORDER)
            if with_gps_err:
                # first-order Gauss-Markov GPS errors, decoupled from the INS errors: the
                # exact discrete model (phi = exp(-dt / tau), variance sigma^2 (1 - phi^2))
                # replaces the series' block (identity, no noise: F and G are zero there);
                # the running estimate decays with it
                phi_g = np.exp(-t_acc / gps_corr_s)
                for i in range(3):
                    Phi[ige + i, ige + i] = phi_g
                    Qd[ige + i, ige + i] = gerr_var[i] * (1.0 - phi_g * phi_g)
                    gerr[i] *= phi_g
            if maneuver_T > 0.0:
                # scale-factor / misalignment residuals: white noise on the attitude and
                # velocity error rates over this interval (sensor_error_noise)
                g_loc = normal_gravity(lat, h)
                for i in range(3):
                    w_mean[i] = acc_dth[i] / t_acc
                    f_dyn_n[i] = f_mean[i]
                f_dyn_n[2] += g_loc
                f_dyn_b = mat_vec(C_mean.T, f_dyn_n)
                Qa, Qv = sensor_error_noise(C_mean, w_mean, f_dyn_b, sensor_sig, maneuver_T)
                for i in range(3):
                    for j in range(3):
                        Qd[IA + i, IA + j] += Qa[i, j] * t_acc
                        Qd[IV + i, IV + j] += Qv[i, j] * t_acc
            P[:, :] = propagate_covariance(Phi, P, Qd, w_T, w_Tt, w_C)
            e_Phi[ke] = Phi
            e_Pm[ke] = P
            e_t[ke] = t[k]
            e_row[ke] = k + 1
            flags = 0
            if gap_in_interval:
                flags |= EPOCH_IMU_GAP
            x[:] = 0.0
            te = t[k]

            # --- GPS: latest fix of the interval, moved to the epoch with its velocity ---
            fix = -1
            while gi < M and gps_t[gi] <= te + 1e-6:
                if gps_t[gi] > te - period - 1e-6:
                    fix = gi
                gi += 1
            if fix >= 0 and not (np.isfinite(gps_lat[fix]) and np.isfinite(gps_lon[fix])
                                 and np.isfinite(gps_h[fix])):
                fix = -1
            if fix >= 0:
                flags |= EPOCH_GPS
                have_fix = True
                last_fix_t = gps_t[fix]
                last_fix_h = gps_h[fix]
                if in_outage:
                    in_outage = False
                    reacquire = REACQUIRE_FIXES
                    ne = _push_event(ev_code, ev_t, ne, _EV_OUTAGE_END, te)
                dtg = te - gps_t[fix]
                gv = gps_vel[fix]
                sp = gps_sp[fix].copy()
                for i in range(3):
                    if not np.isfinite(sp[i]):
                        sp[i] = def_pos_sig[i]
                sv = gps_sv[fix].copy()
                for i in range(3):
                    if not np.isfinite(sv[i]):
                        sv[i] = def_vel_sig[i]
                C_nb = dcm_from_quat(q)
                # in-motion heading initialization from the course over ground
                if not heading_done and np.isfinite(gv[0]) and np.isfinite(gv[1]):
                    cog, speed = course_over_ground(gv)
                    if speed > heading_thr:
                        dyaw = wrap_pi(vehicle_heading(C_nb, C_vb) - cog)
                        rv = np.zeros(3)
                        rv[2] = dyaw
                        # rotate the attitude about down; the velocity is left as the GPS
                        # velocity updates have kept it
                        q[:] = quat_normalize(quat_mult(quat_from_rotvec(-rv), q))
                        C_nb = dcm_from_quat(q)
                        sig_h = max(sv[0], sv[1]) / speed
                        for i in range(nx):
                            P[yaw_idx, i] = 0.0
                            P[i, yaw_idx] = 0.0
                        P[yaw_idx, yaw_idx] = sig_h * sig_h + (0.5 * np.pi / 180.0) ** 2
                        heading_done = True
                        flags |= EPOCH_HEADING_RESET
                        ne = _push_event(ev_code, ev_t, ne, _EV_HEADING_INIT, te)
                        jn = record_innovation(inn_t, inn_kind, inn_z, inn_sig, inn_nis, inn_thr, inn_acc,
                                     jn, te, MEAS_HEADING, np.array([dyaw]),
                                     np.array([[sig_h * sig_h]]), 0.0, np.inf, True)
                # the update uses the white-equivalent noise of the correlated GPS error;
                # the gate its marginal sigma (one fix against its own error distribution)
                # (with the GPS error states the white part alone, the correlated part
                # being in H P H^T: the gate is then on the marginal sigma too)
                R_gate = np.zeros((3, 3))
                for i in range(3):
                    R_gate[i, i] = sp[i] * sp[i]
                last_fix_sh = sp[2]
                if with_gps_err:
                    for i in range(3):
                        gerr_var[i] = gps_frac * sp[i] * sp[i]
                        R_gate[i, i] = (1.0 - gps_frac) * sp[i] * sp[i]
                    sp = sp * np.sqrt(1.0 - gps_frac)
                elif gps_corr_s > 0.0:
                    dtf = min(gps_t[fix] - prev_fix_t, gps_corr_s)
                    rho = np.exp(-max(dtf, period) / gps_corr_s)
                    sp = sp * np.sqrt((1.0 + rho) / (1.0 - rho))
                prev_fix_t = gps_t[fix]
                z, H, R = gps_position_meas(layout, lat, lon, h, C_nb, lever_b,
                                            gps_lat[fix], gps_lon[fix], gps_h[fix], sp)
                if with_gps_err:
                    # z = p_ins - p_gps + gerr = dp - (b - gerr) - w: the state is the
                    # residual b - gerr of the running estimate
                    for i in range(3):
                        H[i, ige + i] = -1.0
                        z[i] += gerr[i]
                # the fix moved to the epoch (dtg: at most one sample period, or the
                # interval when fixes come faster than half a period) with the INS velocity
                # (z = p_ins - p_gps, NED: the fix at the epoch is p_gps + v dtg)
                for i in range(3):
                    z[i] -= v[i] * dtg
                x_c, P_c, y, S, nis, acc = correct_gated_split(x, P, z, H, R, R_gate, gates[3])
                assign_state(x, P, (x_c, P_c))
                if acc:
                    n_rej_pos = 0
                else:
                    n_rej_pos += 1
                    if n_rej_pos >= GATE_RECOVERY_FIXES or reacquire > 0:
                        # the filter lost the GPS (an error beyond the model grew in an
                        # outage): inflate the position covariance by the innovation and
                        # take this fix
                        # (recorded in P- too: to the smoother the inflation is process
                        # noise of the interval)
                        for i in range(3):
                            P[IP + i, IP + i] += y[i] * y[i]
                            e_Pm[ke, IP + i, IP + i] += y[i] * y[i]
                        x_c, P_c, _y, _S, _n, _a = correct_gated(x, P, z, H, R, 0.0)
                        assign_state(x, P, (x_c, P_c))
                        acc = True
                        n_rej_pos = 0
                        ne = _push_event(ev_code, ev_t, ne, _EV_FILTER_RESET, te)
                jn = record_innovation(inn_t, inn_kind, inn_z, inn_sig, inn_nis, inn_thr, inn_acc, jn,
                             te, MEAS_GPS_POS, y, S, nis, gates[3], acc)
                if not acc:
                    ne = _push_event(ev_code, ev_t, ne, _EV_FIX_REJECTED, te)
                if np.isfinite(gv[0]) and np.isfinite(gv[1]):
                    # the INS velocity at the time the receiver's velocity refers to
                    _velocity_at(rb_t, rb_v, rb_i, gps_t[fix] - vel_lag, v, te, v_use)
                    z, H, R = gps_velocity_meas(layout, v_use, C_nb, omega_b, lever_b, gv, sv)
                    m = 3 if np.isfinite(gv[2]) else 2
                    z = z[:m].copy()
                    H = H[:m].copy()
                    R = R[:m, :m].copy()
                    x_c, P_c, y, S, nis, acc = correct_gated(x, P, z, H, R, gates[m])
                    assign_state(x, P, (x_c, P_c))
                    if acc:
                        n_rej_vel = 0
                    else:
                        n_rej_vel += 1
                        if n_rej_vel >= GATE_RECOVERY_FIXES or reacquire > 0:
                            for i in range(m):
                                P[IV + i, IV + i] += y[i] * y[i]
                                e_Pm[ke, IV + i, IV + i] += y[i] * y[i]
                            x_c, P_c, _y, _S, _n, _a = correct_gated(x, P, z, H, R, 0.0)
                            assign_state(x, P, (x_c, P_c))
                            acc = True
                            n_rej_vel = 0
                            ne = _push_event(ev_code, ev_t, ne, _EV_FILTER_RESET, te)
                    jn = record_innovation(inn_t, inn_kind, inn_z, inn_sig, inn_nis, inn_thr, inn_acc, jn,
                                 te, MEAS_GPS_VEL, y, S, nis, gates[m], acc)
                if reacquire > 0:
                    reacquire -= 1
            else:
                if have_fix and not in_outage and te - last_fix_t > outage_thr:
                    in_outage = True
                    dist_outage = 0.0
                    ne = _push_event(ev_code, ev_t, ne, _EV_OUTAGE_START, last_fix_t)
            if in_outage:
                flags |= EPOCH_OUTAGE
            C_nb = dcm_from_quat(q)
            if in_outage and use_constraints:
                z, H, R = nhc_meas(layout, v, C_nb, C_vb, nhc_sig)
                x_c, P_c, y, S, nis, acc = correct_gated(x, P, z, H, R, gates[2])
                assign_state(x, P, (x_c, P_c))
                jn = record_innovation(inn_t, inn_kind, inn_z, inn_sig, inn_nis, inn_thr, inn_acc, jn,
                             te, MEAS_NHC, y, S, nis, gates[2], acc)
                if np.isfinite(last_fix_h):
                    # the constraint's error (the reference fix's height error plus the
                    # road's rise) is the same every epoch: the vertical variance is held at
                    # its variance, never averaged below (correlated_constraint_variance)
                    s0 = np.sqrt(height_sig * height_sig + last_fix_sh * last_fix_sh)
                    s_c = height_constraint_sigma(s0, height_grade, dist_outage)
                    Rh = correlated_constraint_variance(P[IP + 2, IP + 2], s_c)
                    if np.isfinite(Rh):
                        z, H, R = height_meas(layout, h, last_fix_h, np.sqrt(Rh))
                        x_c, P_c, y, S, nis, acc = correct_gated(x, P, z, H, R, gates[1])
                        assign_state(x, P, (x_c, P_c))
                        jn = record_innovation(inn_t, inn_kind, inn_z, inn_sig, inn_nis, inn_thr, inn_acc, jn,
                                     te, MEAS_HEIGHT, y, S, nis, gates[1], acc)
            # rest: the detector sees an IMU as quiet in a cruise too (an IMU cannot tell
            # uniform motion from rest); the INS velocity can: rest is offered only when
            # the horizontal INS velocity is consistent with zero
            # and the INS speed is low: with a large velocity sigma (late in an outage) an
            # INS cruising at 8 m/s is "consistent" with rest at 2.4 sigma
            # and the test can tell rest from a cruise at heading_thr (the slowest speed
            # taken as moving): v_c / sigma_max above the gate's sigma, else an INS whose
            # velocity has drifted to zero while the vehicle cruises passes it
            at_rest_now = (rest_all and np.sqrt(v[0] * v[0] + v[1] * v[1]) < rest_speed
                           and _motion_nis(v, P, zupt_sig) <= motion_gate
                           and _velocity_sigma_max(P) * np.sqrt(motion_gate) < heading_thr)
            if at_rest_now:
                flags |= EPOCH_ZUPT
                if not in_zupt:
                    in_zupt = True
                    ne = _push_event(ev_code, ev_t, ne, _EV_ZUPT_START, te)
                z, H, R = zupt_meas(layout, v, zupt_sig)
                x_c, P_c, y, S, nis, acc = correct_gated(x, P, z, H, R, gates[3])
                assign_state(x, P, (x_c, P_c))
                jn = record_innovation(inn_t, inn_kind, inn_z, inn_sig, inn_nis, inn_thr, inn_acc, jn,
                             te, MEAS_ZUPT, y, S, nis, gates[3], acc)
                if use_zaru and acc:
                    for i in range(3):
                        omega_b[i] = acc_dth[i] / t_acc
                    z, H, R = zaru_meas(layout, omega_b, C_nb, lat, zaru_sig)
                    # (not in the innovation log: navcore.engine.nav_types has no ZARU kind)
                    x_c, P_c, _y, _S, _nis, _acc = correct_gated(x, P, z, H, R, gates[3])
                    assign_state(x, P, (x_c, P_c))
            elif in_zupt:
                in_zupt = False
                ne = _push_event(ev_code, ev_t, ne, _EV_ZUPT_END, te)
            if not heading_done:
                # yaw unobservable before the heading initialization: keep it decoupled
                # so that the (large, nonlinear) yaw error does not leak into the others
                for i in range(nx):
                    if i != yaw_idx:
                        P[yaw_idx, i] = 0.0
                        P[i, yaw_idx] = 0.0
                x[yaw_idx] = 0.0

            # --- feedback ---
            e_x[ke] = x
            e_Pp[ke] = P
            e_flags[ke] = flags
            lat, lon, h = apply_correction_into(lat, lon, h, v, q, x, v, q)
            for j in range(VEL_HISTORY):
                for i in range(3):
                    rb_v[j, i] -= x[IV + i]
            for _i in range(3):
                bg[_i] += x[IG + _i]
            for _i in range(3):
                ba[_i] += x[IB + _i]
            if with_scale:
                for _i in range(3):
                    sg[_i] += x[ISG + _i]
                for _i in range(3):
                    sa[_i] += x[ISA + _i]
            e_bias[ke, 0:3] = bg
            e_bias[ke, 3:6] = ba
            e_bias[ke, 6:9] = sg
            e_bias[ke, 9:12] = sa
            if with_gps_err:
                for i in range(3):
                    gerr[i] += x[ige + i]
                    e_gerr[ke, i] = gerr[i]
            sig_p[:] = np.sqrt(np.diag(P)[IP : IP + 3])
            sig_v[:] = np.sqrt(np.diag(P)[IV : IV + 3])
            sig_e[:] = euler_sigma(P[IA : IA + 3, IA : IA + 3], euler_from_quat(q)[2])
            ke += 1
            acc_q[:] = 0.0
            acc_dvn[:] = 0.0
            acc_dth[:] = 0.0
            acc_Cw[:, :] = 0.0
            acc_Cf[:, :] = 0.0
            t_acc = 0.0
            rest_all = True
            gap_in_interval = False
            next_epoch = t[k] + period
        n_lat[k + 1] = lat
        n_lon[k + 1] = lon
        n_h[k + 1] = h
        n_v[k + 1] = v
        n_q[k + 1] = q
        s_pos[k + 1] = sig_p
        s_vel[k + 1] = sig_v
        s_eul[k + 1] = sig_e
    return (n_lat, n_lon, n_h, n_v, n_q, s_pos, s_vel, s_eul,
            e_t[:ke], e_row[:ke], e_flags[:ke], e_x[:ke], e_Pm[:ke], e_Pp[:ke], e_Phi[:ke],
            e_bias[:ke], e_gerr[:ke],
            inn_t[:jn], inn_kind[:jn], inn_z[:jn], inn_sig[:jn], inn_nis[:jn], inn_thr[:jn],
            inn_acc[:jn], ev_code[:ne], ev_t[:ne])


# --- Python wrapper -------------------------------------------------------------------------
@dataclass
class Ekf15Run:
    """A 15-state EKF run with everything the smoother needs.

    nav : NavSolution (IMU rate, corrected nominal trajectory, N+1 rows).
    epoch_t_s (K,), epoch_row (K,) int: time and NavSolution row of each filter epoch.
    epoch_flags (K,) int: ``EPOCH_*`` bits.
    x_plus (K, n): correction applied at the epoch (``x-`` is zero in closed loop), n = 15,
        21 (scale-factor states), 18 or 24 (with the GPS position error states, the last
        three: :attr:`gps_error_index`).
    P_minus, P_plus, Phi (K, n, n): covariances before/after the update, transition from
        the previous epoch (row 0: from the initial state).
    bias (K, 12): running estimates after the epoch: gyro bias (rad/s), accelerometer bias
        (m/s^2), gyro scale factor, accelerometer scale factor (dimensionless; zero
        without scale-factor states).
    gps_error (K, 3): running estimate of the GPS position error (GPS minus truth, NED, m)
        after the epoch, zero without the GPS error states.
    gps_error_index: index of the first GPS error state in ``x_plus`` / ``P_*``, -1 without.
    """

    nav: NavSolution
    epoch_t_s: np.ndarray
    epoch_row: np.ndarray
    epoch_flags: np.ndarray
    x_plus: np.ndarray
    P_minus: np.ndarray
    P_plus: np.ndarray
    Phi: np.ndarray
    bias: np.ndarray
    innovations: Innovations
    events: list
    alignment: dict
    gps_error: np.ndarray | None = None
    gps_error_index: int = -1


def _attr(obj, *names, default=None):
    """First attribute (or dict key) of ``obj`` among ``names``."""
    for n in names:
        if isinstance(obj, dict) and n in obj:
            return obj[n]
        if hasattr(obj, n):
            return getattr(obj, n)
    return default


def sensor_error_sigmas(config) -> np.ndarray:
    """``[sigma_s gyro, sigma_m gyro, sigma_s accel, sigma_m accel]`` (4,) of
    :func:`sensor_error_noise` from the configuration (ppm to dimensionless); the scale
    terms are 0 when the scale factors are states (``scale_factor_states``)."""
    with_sf = bool(config.scale_factor_states)
    return np.array([
        0.0 if with_sf else float(config.gyro_scale_sigma_ppm) * 1e-6,
        float(config.gyro_misalignment_sigma_rad),
        0.0 if with_sf else float(config.accel_scale_sigma_ppm) * 1e-6,
        float(config.accel_misalignment_sigma_rad),
    ])


def state_layout(scale_factor_states: bool, gps_error_states: bool) -> tuple[np.ndarray, int]:
    """Layout (:mod:`navcore.filters.kalman`) of the EKF's state vector and the index of its first
    GPS position error state (-1 without).

    The 15 states of :data:`navcore.filters.kalman.LAYOUT_EKF15`, then the 6 scale factors
    (``scale_factor_states``), then the 3 GPS position errors N, E, D
    (``gps_error_states``): 15, 21, 18 or 24 states.
    """
    n = EKF21_N if scale_factor_states else EKF15_N
    if not gps_error_states:
        return (LAYOUT_EKF21 if scale_factor_states else LAYOUT_EKF15), -1
    lay = make_layout(n + GPS_ERR_N, pos=IP, vel=IV, att=IA, n_att=3, gyro=IG, accel=IB)
    return lay, n


def uses_gps_error_states(config, variant: str = "ekf15", gps_pos_correlation_s: float | None = None) -> bool:
    """Whether a run of ``variant`` (``"ekf15"`` or ``"smoother"``) carries the GPS
    position error states: ``config.gps_error_states`` is ``"all"`` (or ``"smoother"``
    for the smoother), with a correlated share (``gps_error_correlated_fraction > 0``) and
    a correlation time (``gps_pos_correlation_s``, default
    ``config.gps_error_correlation_time_s``) > 0."""
    if variant not in ("ekf15", "smoother"):
        raise ValueError(f"variant must be 'ekf15' or 'smoother', got {variant!r}")
    tau = config.gps_error_correlation_time_s if gps_pos_correlation_s is None else gps_pos_correlation_s
    wanted = config.gps_error_states == "all" or (variant == "smoother" and config.gps_error_states == "smoother")
    return wanted and config.gps_error_correlated_fraction > 0.0 and tau > 0.0


def initial_covariance(config, sigmas: dict | None = None, gps_error_states: bool | None = None) -> np.ndarray:
    """Initial covariance ``P0``: (15, 15), or (21, 21) with
    ``config.scale_factor_states``, plus 3 with the GPS position error states
    (``gps_error_states``, default :func:`uses_gps_error_states` for ``ekf15``).

    Defaults: position the GPS sigma; velocity 0.1 m/s; tilt ``max(1 deg, s_a / g)`` (a
    horizontal accelerometer bias ``s_a`` is levelled away as a tilt at rest), yaw 180 deg
    (no heading until the first initialization); gyro bias 20 deg/h (the residual of a
    static estimate: see :func:`navcore.engine.engine.gyro_bias_sigma` for the one the engine
    passes); accelerometer bias ``sqrt(s_a^2 + B_a^2)`` with ``s_a =
    config.accel_bias_sigma_m_per_s2`` (turn-on residual) and ``B_a`` the bias instability;
    scale factors ``config.gyro_scale_sigma_ppm``, ``config.accel_scale_sigma_ppm``.
    GPS position errors: the correlated part of the default fix sigma,
    ``sqrt(f) gps_pos_sigma_m`` (their steady state, ``f =
    gps_error_correlated_fraction``). Diagonal but for one block: the default position
    sigma says that the start position is a GPS fix, whose error then *is* the GPS error
    of that epoch, so position and GPS error states start correlated, coefficient
    ``sqrt(f)`` per axis (``f sigma^2`` with the defaults); not when ``pos_m`` is given.
    Overridden by ``sigmas`` keys ``pos_m (3)``, ``vel_m_per_s (3)``, ``att_rad (3)``,
    ``gyro_bias_rad_per_s (3)``, ``accel_bias_m_per_s2 (3)``, ``gyro_scale (3)``,
    ``accel_scale (3)`` (dimensionless), ``gps_error_m (3)``.
    """
    if gps_error_states is None:
        gps_error_states = uses_gps_error_states(config)
    s_a = float(config.accel_bias_sigma_m_per_s2)
    tilt = max(np.deg2rad(1.0), s_a / G0_M_PER_S2)
    d = {
        "pos_m": np.asarray(config.gps_pos_sigma_m, dtype=float),
        "vel_m_per_s": np.full(3, 0.1),
        "att_rad": np.array([tilt, tilt, np.pi]),
        "gyro_bias_rad_per_s": np.full(3, 20.0 * np.pi / 180.0 / 3600.0),
        "accel_bias_m_per_s2": np.sqrt(s_a**2 + np.asarray(config.accel_bias_instability_m_per_s2, dtype=float) ** 2),
        "gyro_scale": np.full(3, config.gyro_scale_sigma_ppm * 1e-6),
        "accel_scale": np.full(3, config.accel_scale_sigma_ppm * 1e-6),
        "gps_error_m": np.sqrt(float(config.gps_error_correlated_fraction))
        * np.asarray(config.gps_pos_sigma_m, dtype=float),
    }
    if sigmas:
        for k, val in sigmas.items():
            if k not in d:
                raise ValueError(f"unknown initial sigma {k!r} (known: {', '.join(d)})")
            d[k] = np.broadcast_to(np.asarray(val, dtype=float), (3,)).copy()
    keys = ["pos_m", "vel_m_per_s", "att_rad", "gyro_bias_rad_per_s", "accel_bias_m_per_s2"]
    if config.scale_factor_states:
        keys += ["gyro_scale", "accel_scale"]
    if gps_error_states:
        keys += ["gps_error_m"]
    s = np.concatenate([d[k] for k in keys])
    P0 = np.diag(s * s)
    if gps_error_states and not (sigmas and "pos_m" in sigmas):
        ige = s.shape[0] - GPS_ERR_N
        rho = np.sqrt(float(config.gps_error_correlated_fraction))
        for i in range(3):
            c = rho * s[IP + i] * s[ige + i]
            P0[IP + i, ige + i] = c
            P0[ige + i, IP + i] = c
    return P0


def process_noise_psd(config) -> np.ndarray:
    """PSDs of ``w = [w_g, w_a, w_bg, w_ba]`` (12,) from the configuration's Allan terms
    (:class:`~navcore.filters.config.FilterConfig` conventions)."""
    return np.concatenate(
        [config.gyro_arw_psd(), config.accel_vrw_psd(), config.gyro_drift_psd(), config.accel_bias_psd()]
    ).astype(float)


def run_ekf15_full(
    imu: ImuData,
    gps: GpsData | None,
    config,
    mounting: Mounting,
    initial,
    at_rest: np.ndarray | None = None,
    use_constraints: bool = True,
    initial_sigmas: dict | None = None,
    gps_pos_correlation_s: float | None = None,
    use_zaru: bool = True,
    bias_random_walk: bool = True,
    gps_error_states: bool | None = None,
    gps_velocity_lag_s: float | None = None,
) -> Ekf15Run:
    """Run the 15-state EKF and keep everything (see :class:`Ekf15Run`).

    Parameters
    ----------
    imu : ImuData
        Calibrated increments (the engine compensates the deterministic errors).
    gps : GpsData
    config : FilterConfig
    mounting : Mounting
        ``C_vb`` and ``lever_arm_b``.
    initial
        Initial state at ``imu.t_s[0] - imu.dt_s[0]``: attributes (or keys) ``lat``,
        ``lon``, ``h`` (rad, rad, m), ``v_n`` (3,) and ``q_nb`` (4,) or ``roll``, ``pitch``,
        ``yaw`` (rad); optional ``gyro_bias_rad_per_s``, ``accel_bias_m_per_s2`` (3,),
        ``heading_known`` (bool: skip the GPS-course heading initialization),
        ``heading_sigma_rad`` (1-sigma of a known heading), ``sigmas`` (dict, see
        :func:`initial_covariance`) -- the ``initial`` dict of
        :func:`navcore.engine.engine.prepare` has these keys.
    at_rest : (N,) bool, optional
        Rest detector output per IMU sample (ZUPT); default: never at rest.
    use_constraints : bool
        NHC and height constraint during GPS outages.
    initial_sigmas : dict, optional
        Overrides of :func:`initial_covariance`.
    gps_pos_correlation_s : float, optional
        Correlation time of the GPS position errors (s), default
        ``config.gps_error_correlation_time_s``; 0 treats them as white (no GPS error
        states, no inflation of the fixes' noise).
    gps_error_states : bool, optional
        Carry the GPS position error states (module doc); default
        :func:`uses_gps_error_states` of the configuration for ``ekf15``. Ignored
        (no states) when the correlation time is 0.
    gps_velocity_lag_s : float, optional
        Latency of the receiver's velocity behind its positions (s); default
        ``initial["gps_velocity_lag_s"]`` or 0 (:func:`navcore.engine.engine.gnss_velocity_lag`).
    use_zaru : bool
        Zero angular rate update with every accepted ZUPT.
    bias_random_walk : bool
        Bias states as random walks driven by the configuration's drift PSD (default, see
        the module doc); ``False``: first-order Gauss-Markov with
        ``bias_correlation_time_s``.

    Returns
    -------
    Ekf15Run
    """
    from navcore.ins.rotations import quat_from_euler

    t = np.ascontiguousarray(imu.t_s, dtype=float)
    N = t.shape[0]
    if N < 2:
        raise ValueError("need at least 2 IMU samples")
    q0 = _attr(initial, "q_nb")
    if q0 is None:
        q0 = quat_from_euler(float(_attr(initial, "roll")), float(_attr(initial, "pitch")),
                             float(_attr(initial, "yaw")))
    q0 = np.asarray(q0, dtype=float)
    v0 = np.asarray(_attr(initial, "v_n", "vel_n", default=np.zeros(3)), dtype=float)
    bg0 = np.asarray(_attr(initial, "gyro_bias_rad_per_s", "gyro_bias", default=np.zeros(3)), dtype=float)
    ba0 = np.asarray(_attr(initial, "accel_bias_m_per_s2", "accel_bias", default=np.zeros(3)), dtype=float)
    sg0 = np.asarray(_attr(initial, "gyro_scale", default=np.zeros(3)), dtype=float)
    sa0 = np.asarray(_attr(initial, "accel_scale", default=np.zeros(3)), dtype=float)
    heading_known = bool(_attr(initial, "heading_known", default=False))
    sig = dict(_attr(initial, "sigmas", default={}) or {})
    if initial_sigmas:
        sig.update(initial_sigmas)
    if heading_known and "att_rad" not in sig:
        hs = float(_attr(initial, "heading_sigma_rad", default=np.deg2rad(2.0)))
        tilt = np.sqrt(initial_covariance(config)[IA, IA])
        sig["att_rad"] = np.array([tilt, tilt, hs])
    if gps is None:
        z0 = np.zeros(0)
        gps = GpsData(t_s=z0, lat_rad=z0, lon_rad=z0, height_m=z0, vel_n=np.zeros((0, 3)),
                      sigma_pos_ned_m=np.zeros((0, 3)), sigma_vel_ned_m_per_s=np.zeros((0, 3)))
    if gps_velocity_lag_s is None:
        gps_velocity_lag_s = float(_attr(initial, "gps_velocity_lag_s", default=0.0))
    if gps_pos_correlation_s is None:
        gps_pos_correlation_s = float(config.gps_error_correlation_time_s)
    if gps_error_states is None:
        with_gerr = uses_gps_error_states(config, "ekf15", gps_pos_correlation_s)
    else:
        with_gerr = (bool(gps_error_states) and gps_pos_correlation_s > 0.0
                     and config.gps_error_correlated_fraction > 0.0)
    layout, ige = state_layout(bool(config.scale_factor_states), with_gerr)
    P0 = initial_covariance(config, sig, gps_error_states=with_gerr)
    # bias states: random walks driven by the Gauss-Markov PSD (module doc, "bias model")
    tau = np.inf if bias_random_walk else float(config.bias_correlation_time_s)
    gates = chi2_thresholds(float(config.gate_probability), 15)
    rest = np.zeros(N, dtype=np.bool_) if at_rest is None else np.asarray(at_rest, dtype=np.bool_)
    if rest.shape != (N,):
        raise ValueError(f"at_rest must have shape ({N},)")
    gv = np.ascontiguousarray(gps.vel_n, dtype=float).reshape(-1, 3)
    out = ekf15_kernel(
        t, np.ascontiguousarray(imu.dtheta_b, dtype=float), np.ascontiguousarray(imu.dv_b, dtype=float),
        np.ascontiguousarray(imu.dt_s, dtype=float),
        np.ascontiguousarray(gps.t_s, dtype=float), np.ascontiguousarray(gps.lat_rad, dtype=float),
        np.ascontiguousarray(gps.lon_rad, dtype=float), np.ascontiguousarray(gps.height_m, dtype=float),
        gv, np.ascontiguousarray(gps.sigma_pos_ned_m, dtype=float).reshape(-1, 3),
        np.ascontiguousarray(gps.sigma_vel_ned_m_per_s, dtype=float).reshape(-1, 3),
        float(_attr(initial, "lat")), float(_attr(initial, "lon")), float(_attr(initial, "h", "height_m")),
        v0, q0, bg0, ba0, P0,
        process_noise_psd(config), tau, tau, float(config.kf_period_s),
        np.ascontiguousarray(mounting.lever_arm_b, dtype=float), np.ascontiguousarray(mounting.C_vb, dtype=float),
        gates, np.asarray(config.gps_pos_sigma_m, dtype=float), np.asarray(config.gps_vel_sigma_m_per_s, dtype=float),
        nhc_white_equivalent_sigma(config), float(config.height_constraint_sigma_m),
        float(config.zupt_sigma_m_per_s), rest, float(config.outage_threshold_s),
        float(config.heading_speed_threshold_m_per_s), not heading_known, bool(use_constraints),
        float(gps_pos_correlation_s), layout,
        sg0, sa0, float(config.height_constraint_grade),
        chi2_threshold(2, ZUPT_MOTION_PROBABILITY),
        np.ascontiguousarray(config.zaru_sigma(float(config.kf_period_s)), dtype=float), bool(use_zaru),
        float(ZUPT_INS_SPEED_M_PER_S),
        sensor_error_sigmas(config), float(config.maneuver_correlation_time_s),
        int(ige), float(config.gps_error_correlated_fraction), float(gps_velocity_lag_s),
    )
    (n_lat, n_lon, n_h, n_v, n_q, s_pos, s_vel, s_eul, e_t, e_row, e_flags, e_x, e_Pm, e_Pp,
     e_Phi, e_bias, e_gerr, i_t, i_kind, i_z, i_sig, i_nis, i_thr, i_acc, ev_code, ev_t) = out
    from navcore.ins.rotations import euler_from_quat_batch

    t_nav = np.concatenate([[t[0] - imu.dt_s[0]], t])
    nav = NavSolution(
        t_s=t_nav, lat_rad=n_lat, lon_rad=n_lon, height_m=n_h, vel_n=n_v, q_nb=n_q,
        euler_rad=euler_from_quat_batch(n_q), sigma_pos_ned_m=s_pos, sigma_vel_ned_m_per_s=s_vel,
        sigma_euler_rad=s_eul, mode=np.full(N + 1, MODE_FEEDBACK, dtype=np.int8),
    )
    inn = Innovations(t_s=i_t, kind=i_kind, z=i_z, sigma=i_sig, nis=i_nis, threshold=i_thr,
                      accepted=i_acc)
    messages = {
        "outage_start": "GPS outage: NHC and height constraint" if use_constraints else "GPS outage",
        "outage_end": "GPS back",
        "fix_rejected": "GPS fix rejected by the innovation gate",
        "heading_init": "heading initialized from GPS course over ground",
        "zupt_start": "at rest: zero-velocity updates",
        "zupt_end": "moving",
        "imu_gap": "IMU samples missing",
        "filter_reset": f"{GATE_RECOVERY_FIXES} consecutive GPS fixes rejected: covariance inflated, GPS re-acquired",
    }
    events = [Event(float(tt), _EV_NAMES[c], messages[_EV_NAMES[c]]) for c, tt in zip(ev_code, ev_t)]
    events.sort(key=lambda e: e.t_s)
    align = {"gyro_bias_rad_per_s": bg0.tolist(), "accel_bias_m_per_s2": ba0.tolist()}
    if len(e_bias):
        align["final_gyro_bias_rad_per_s"] = e_bias[-1, 0:3].tolist()
        align["final_accel_bias_m_per_s2"] = e_bias[-1, 3:6].tolist()
        if config.scale_factor_states:
            align["final_gyro_scale_ppm"] = (e_bias[-1, 6:9] * 1e6).tolist()
            align["final_accel_scale_ppm"] = (e_bias[-1, 9:12] * 1e6).tolist()
    return Ekf15Run(nav=nav, epoch_t_s=e_t, epoch_row=e_row, epoch_flags=e_flags, x_plus=e_x,
                    P_minus=e_Pm, P_plus=e_Pp, Phi=e_Phi, bias=e_bias, innovations=inn,
                    events=events, alignment=align, gps_error=e_gerr, gps_error_index=int(ige))


def filter_log_from_run(run: Ekf15Run, x: np.ndarray | None = None, P: np.ndarray | None = None) -> FilterLog:
    """The :class:`FilterLog` of a run: ``ins_error`` = the correction at each epoch for
    position, velocity, attitude and the running bias estimates for the biases; sigmas from
    ``P+`` (or the given ``x``, ``P`` for a smoothed run)."""
    K = run.epoch_t_s.shape[0]
    xs = run.x_plus if x is None else x
    Ps = run.P_plus if P is None else P
    err = np.empty((K, NX))
    err[:, :9] = xs[:, :9]
    err[:, 9:] = run.bias[:, :6]
    sig = np.sqrt(np.maximum(np.diagonal(Ps, axis1=1, axis2=2), 0.0))[:, :NX]
    nan6 = np.full((K, 6), np.nan)
    nan8 = np.full((K, 8), np.nan)
    return FilterLog(
        t_s=run.epoch_t_s.copy(), mode=np.full(K, MODE_FEEDBACK, dtype=np.int8),
        gps_available=(run.epoch_flags & EPOCH_GPS) != 0, ins_error=err, ins_error_sigma=sig,
        kf1_x=nan6, kf1_sigma=nan6.copy(), kf2_x=nan8, kf2_sigma=nan8.copy(),
    )


def run_ekf15(imu: ImuData, gps: GpsData, config, mounting: Mounting, initial, **kw) -> VariantResult:
    """The ``ekf15`` variant: :func:`run_ekf15_full` packaged as a :class:`VariantResult`.

    Keyword arguments are passed to :func:`run_ekf15_full` (``at_rest``,
    ``use_constraints``, ``initial_sigmas``).
    """
    run = run_ekf15_full(imu, gps, config, mounting, initial, **kw)
    return VariantResult(name="ekf15", nav=run.nav, filt=filter_log_from_run(run),
                         innovations=run.innovations, events=run.events, alignment=run.alignment)
