"""The paper's parallel Kalman filters (:mod:`navcore.filters.parallel_kf`) apart from their loop:
the kernel's variant, event and parameter codes, the KF1 and KF2 models, the layout of the
state carried from sample to sample and its initial value.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from navcore.ins.earth import meridian_radius, transverse_radius
from navcore.filters.kalman import HDG_N, KF1_N, KF2_N
from navcore.engine.nav_types import MODE_FEEDBACK, MODE_FEEDFORWARD, MODE_INS_ONLY
from navcore.ins.rotations import quat_from_rotvec, quat_mult, quat_normalize


# variant codes of the kernel
V_INS_ONLY = 0
V_FEEDBACK = 1
V_FEEDFORWARD = 2
V_COMBINED = 3
V_COMBINED_CONSTRAINED = 4
KERNEL_VARIANTS = {
    "ins_only": V_INS_ONLY,
    "feedback": V_FEEDBACK,
    "feedforward": V_FEEDFORWARD,
    "combined": V_COMBINED,
    "combined_constrained": V_COMBINED_CONSTRAINED,
}

# event codes of the kernel
EV_MODE_SWITCH = 0
EV_OUTAGE_START = 1
EV_OUTAGE_END = 2
EV_FIX_REJECTED = 3
EV_ZUPT_START = 4
EV_ZUPT_END = 5
EV_IMU_GAP = 6
EV_HEADING_INIT = 7
EV_FILTER_RESET = 8
EVENT_KINDS = ("mode_switch", "outage_start", "outage_end", "fix_rejected", "zupt_start",
               "zupt_end", "imu_gap", "heading_init", "filter_reset")


# indices of the float parameter vector handed to the kernel
P_KF_PERIOD = 0
P_BETA = 1
P_OUTAGE = 2
P_HDG_SPEED = 3
P_HEIGHT_SIGMA = 4
P_ZUPT_SIGMA = 5
P_HDG_PSD = 6
P_ZUPT_GPS_SPEED = 7
P_ZUPT_INS_SPEED = 8
P_COG_SIGMA = 9
P_HEIGHT_GRADE = 10
P_ZARU_SIGMA = 11  # (3) 1-sigma of the mean rate over one interval at rest
P_NHC_POINT = 14  # (3) IMU to the point where the NHC holds, body axes (m)
P_SIZE = 17

#: Order of the Taylor discretization of KF1 (:func:`navcore.filters.kalman.discretize_series`):
#: ``F1^2 = 0``, so order 3 is exact (``Phi = I + F T``, ``Qd = Q T + (F Q + Q F^T) T^2 / 2
#: + F Q F^T T^3 / 3``).
KF1_SERIES_ORDER = 3
#: Order for KF2: the drift -> tilt -> velocity chain ends at ``F^2``; higher powers only
#: carry ``beta``. At ``T = 0.5 s`` order 4 matches Van Loan to 2e-11 (Phi, relative to the
#: row) and 2e-8 (Qd, relative to ``sqrt(Qd_ii Qd_jj)``) for both profiles.
KF2_SERIES_ORDER = 4

# ZUPT allowed when the epoch's fix is slower than ZUPT_GPS_SPEED_M_PER_S or, with no fix,
# when the INS speed is below ZUPT_INS_SPEED_M_PER_S (navcore.filters.measurements, shared with ekf15)


@njit(cache=True)
def kf2_model(C_nb_mean, f_down_mean, beta, gyro_arw_psd, vel_psd, drift_psd, accel_bias_psd=None):
    """Continuous-time model of KF2: ``x' = F x + G w``, ``E[w w^T] = Qc delta``.

    ``F = A / h_N`` of the paper's transition (see the module docstring):
    ``Tn' = C_1. G_b``, ``Te' = C_2. G_b``, ``eVN' = -(D_vd/h_N) Te = f_D Te``,
    ``eVE' = f_D ... = -f_D Tn``, ``G_b' = -beta G_b``. Noise: gyro white noise through
    ``C_nb`` rows 1-2 into the tilt, white acceleration into the velocity, the drift
    driving noise into ``G_b``.

    Extension of the paper (states 9-11, the accelerometer bias ``A_b`` in body axes): the
    residual bias enters the velocity error as ``eV' += C_nb A_b`` and decays as
    ``A_b' = -beta A_b``, driven by ``accel_bias_psd`` (m^2/s^5; [Groves] eq. 14.65 with the
    accelerometer-bias block of §14.2.4). With ``accel_bias_psd`` zero (or None) and no
    initial variance the three states stay zero and the eight-state filter is unchanged.

    Parameters
    ----------
    C_nb_mean : (3, 3)
        Mean body-to-NED rotation over the interval.
    f_down_mean : float
        Mean down specific force (m/s^2), ``~ -g`` (so ``D_vd / h_N = -f_down_mean``).
    beta : float
        Gauss-Markov parameter (1/s).
    gyro_arw_psd, vel_psd, drift_psd : (3,)
        PSDs: rad^2/s, m^2/s^3, rad^2/s^3.

    Returns
    -------
    F : (11, 11);  G : (11, 12);  Qc : (12, 12)
    """
    F = np.zeros((KF2_N, KF2_N))
    for j in range(3):
        F[0, 5 + j] = C_nb_mean[0, j]
        F[1, 5 + j] = C_nb_mean[1, j]
        F[5 + j, 5 + j] = -beta
        F[8 + j, 8 + j] = -beta
        for i in range(3):
            F[2 + i, 8 + j] = C_nb_mean[i, j]
    d_vd_rate = -f_down_mean
    F[2, 1] = -d_vd_rate
    F[3, 0] = d_vd_rate
    G = np.zeros((KF2_N, 12))
    Qc = np.zeros((12, 12))
    for j in range(3):
        G[0, j] = C_nb_mean[0, j]
        G[1, j] = C_nb_mean[1, j]
        G[2 + j, 3 + j] = 1.0
        G[5 + j, 6 + j] = 1.0
        G[8 + j, 9 + j] = 1.0
        Qc[j, j] = gyro_arw_psd[j]
        Qc[3 + j, 3 + j] = vel_psd[j]
        Qc[6 + j, 6 + j] = drift_psd[j]
        if accel_bias_psd is not None:
            Qc[9 + j, 9 + j] = accel_bias_psd[j]
    return F, G, Qc


@njit(cache=True)
def kf1_model(accel_psd, pos_psd):
    """Continuous-time model of KF1: ``dp' = dv + w_p``, ``dv' = w_a``.

    ``w_a`` (PSD ``accel_psd``) is the unmodelled acceleration error; ``w_p`` (PSD
    ``pos_psd``) lets the position estimate follow the time-correlated GPS error instead of
    averaging it as if it were white (:meth:`FilterConfig.kf1_position_psd`).

    Returns
    -------
    F : (6, 6);  G : (6, 6);  Qc : (6, 6)
    """
    F = np.zeros((KF1_N, KF1_N))
    G = np.eye(KF1_N)
    Qc = np.zeros((KF1_N, KF1_N))
    for i in range(3):
        F[i, 3 + i] = 1.0
        Qc[i, i] = pos_psd[i]
        Qc[3 + i, 3 + i] = accel_psd[i]
    return F, G, Qc


@njit(cache=True)
def _shift_position(lat, lon, h, d_ned):
    # subtract a NED position error (m) from a geodetic position
    lat_n = lat - d_ned[0] / (meridian_radius(lat) + h)
    lon_n = lon - d_ned[1] / ((transverse_radius(lat) + h) * np.cos(lat))
    h_n = h + d_ned[2]
    return lat_n, lon_n, h_n


@njit(cache=True)
def _rotate_back(q_nb, psi):
    # C_nb <- (I - [psi x]) C_nb, as a rotation: q(-psi) ⊗ q_nb
    return quat_normalize(quat_mult(quat_from_rotvec(-psi), q_nb))


@njit(cache=True)
def _rows(zHR, mask):
    # keep the rows of a measurement (z, H, R) where mask is True
    z, H, R = zHR
    m = 0
    for i in range(mask.shape[0]):
        if mask[i]:
            m += 1
    if m == mask.shape[0]:
        return z, H, R
    idx = np.empty(m, dtype=np.int64)
    r = 0
    for i in range(mask.shape[0]):
        if mask[i]:
            idx[r] = i
            r += 1
    zs = np.empty(m)
    Hs = np.empty((m, H.shape[1]))
    Rs = np.empty((m, m))
    for a in range(m):
        zs[a] = z[idx[a]]
        Hs[a] = H[idx[a]]
        for b in range(m):
            Rs[a, b] = R[idx[a], idx[b]]
    return zs, Hs, Rs


@njit(cache=True)
def _diag_sqrt(P):
    n = P.shape[0]
    out = np.empty(n)
    for i in range(n):
        out[i] = np.sqrt(max(P[i, i], 0.0))
    return out


# ---- the kernel's carried state: every value one IMU sample hands to the next, so that a
# recording can be processed window by window with exactly the result of one pass.
# Float state S (S_SIZE,):
S_LAT, S_LON, S_H = 0, 1, 2
S_V = 3            # (3) NED velocity of the INS
S_Q = 6            # (4) q_nb of the INS
S_BG = 10          # (3) gyro bias compensation
S_BA = 13          # (3) accelerometer bias compensation
S_DTH = 16         # (3) last compensated angle increment (two-sample corrections)
S_DV = 19          # (3) last compensated velocity increment
S_T_LAST_EPOCH = 22
S_NEXT_EPOCH = 23
S_LAST_FIX_T = 24
S_H_REF = 25       # height held during an outage
S_DIST = 26        # distance travelled in the outage
S_LAST_FIX_H = 27
S_ACC_Q = 28       # (4) time-weighted quaternion sum of the interval
S_ACC_DVN = 32     # (3) NED velocity increment of the interval
S_ACC_T = 35
S_CORR_DP = 36     # (3) held feed-forward corrections
S_CORR_DV = 39     # (3)
S_CORR_DLAT = 42
S_CORR_DLON = 43
S_CORR_Q = 44      # (4)
S_SIG_P = 48       # (3) output sigmas held between epochs
S_SIG_V = 51       # (3)
S_SIG_E = 54       # (3)
S_T_PREV = 57      # time of the previous sample (NaN before the first)
S_ACC_DTH = 58     # (3) compensated angle increments of the interval (ZARU)
S_SIZE = 61
# Integer state IS (IS_SIZE,):
IS_MODE, IS_IN_OUTAGE, IS_ZUPT_ON, IS_JG, IS_N_REJECTED, IS_N_CONSEC_REJ = 0, 1, 2, 3, 4, 5
IS_SIZE = 6


def initial_state(variant, t0, dt0, lat0, lon0, h0, v0, q0, gyro_bias0, accel_bias0, gps_t,
                  P1_0, P2_0, Ph_0, kf_period):
    """The kernel state before the first sample (see :func:`run_window`).

    Parameters
    ----------
    variant : int
        ``V_*`` code.
    t0, dt0 : float
        Time (s) and period of the first IMU sample; the initial state is at ``t0 - dt0``.
    lat0, lon0, h0 : float; v0 : (3,); q0 : (4,)
    gyro_bias0 : (3,) rad/s; accel_bias0 : (3,) m/s^2
    gps_t : (M,) s
        Fix times (the fixes before the start are skipped).
    P1_0 : (6, 6); P2_0 : (8, 8); Ph_0 : float
    kf_period : float (s)

    Returns
    -------
    dict
        ``S`` (S_SIZE,), ``IS`` (IS_SIZE,), ``x1``, ``P1``, ``x2``, ``P2``, ``xh``, ``Ph``:
        the arrays :func:`run_window` reads and updates in place.
    """
    S = np.zeros(S_SIZE)
    IS = np.zeros(IS_SIZE, dtype=np.int64)
    t_start = float(t0) - float(dt0)
    S[S_LAT], S[S_LON], S[S_H] = lat0, lon0, h0
    S[S_V:S_V + 3] = v0
    S[S_Q:S_Q + 4] = q0
    S[S_BG:S_BG + 3] = gyro_bias0
    S[S_BA:S_BA + 3] = accel_bias0
    S[S_T_LAST_EPOCH] = t_start
    S[S_NEXT_EPOCH] = t_start + kf_period
    S[S_LAST_FIX_T] = t_start
    S[S_H_REF] = np.nan
    S[S_LAST_FIX_H] = np.nan
    S[S_CORR_Q] = 1.0
    S[S_SIG_P:S_SIG_E + 3] = np.nan
    S[S_T_PREV] = np.nan
    if variant == V_FEEDFORWARD:
        IS[IS_MODE] = MODE_FEEDFORWARD
    elif variant == V_INS_ONLY:
        IS[IS_MODE] = MODE_INS_ONLY
    else:
        IS[IS_MODE] = MODE_FEEDBACK
    gps_t = np.asarray(gps_t, dtype=np.float64)
    # skip the fixes before the start
    IS[IS_JG] = int(np.count_nonzero(np.cumprod(gps_t <= t_start - 0.5 * float(dt0)))) if gps_t.size else 0
    P1 = np.array(P1_0, dtype=np.float64)
    P2 = np.array(P2_0, dtype=np.float64)
    Ph = np.full((1, 1), float(Ph_0))
    if variant != V_INS_ONLY:
        S[S_SIG_P:S_SIG_P + 3] = np.sqrt(np.maximum(np.diag(P1)[0:3], 0.0))
        S[S_SIG_V:S_SIG_V + 3] = np.sqrt(np.maximum(np.diag(P1)[3:6], 0.0))
        S[S_SIG_E] = np.sqrt(max(P2[0, 0], 0.0))
        S[S_SIG_E + 1] = np.sqrt(max(P2[1, 1], 0.0))
        S[S_SIG_E + 2] = np.sqrt(Ph[0, 0])
    return dict(S=S, IS=IS, x1=np.zeros(KF1_N), P1=P1, x2=np.zeros(KF2_N), P2=P2,
                xh=np.zeros(HDG_N), Ph=Ph)
