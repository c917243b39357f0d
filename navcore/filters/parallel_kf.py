"""The paper's parallel Kalman filters (KF1 ∥ KF2) and the processing loop, in one numba
kernel (:func:`run_window`, resumable window by window) that owns the strapdown loop, the IMU/GPS time alignment, the
filter calls, the integration mode (feedback / feed-forward) and the output.

Filters (Tran Duc-Tan, Fortier, Huynh 2011, section 3.3 and Figure 4)
---------------------------------------------------------------------
KF1, reduced model [dpos_ned (3), dvel_ned (3)] (m, m/s): ``dp' = dv``, ``dv' = w`` with
the white acceleration PSD of :meth:`FilterConfig.kf1_accel_psd`; measurements INS minus
GPS position (lever arm) and velocity; during outages (``combined_constrained``) the height
constraint (the last GPS height, with a sigma growing with the distance travelled,
:func:`navcore.filters.measurements.height_constraint_sigma`) and the non-holonomic constraint;
ZUPT at rest. (The white position noise ``w_p``, there to follow the time-correlated GPS
error, stays on in outages: switched off, the vertical error over the paper drive's 7 m
climb fell from 8.8 m to 2.6 m (table2, seed 0) but the datasheet profile's outage error
grew from 144 m to 608 m, seed 0.) It owns the INS position and
velocity: its estimates reset them (feedback) or are subtracted from the output
(feed-forward).

KF2, the paper's eight states ``x = [Tn, Te, eVN, eVE, eVD, Gbx, Gby, Gbz]``. The paper
prints its transition as the per-sample increment ``A`` (``Phi_step = I + A``) with
``h_N = 1/64 s``: tilt driven by ``h_N C_b^n G_b``, ``eVN`` by ``-D_vd Te``, ``eVE`` by
``+D_vd Tn``, ``G_b`` decaying at ``-h_N beta``. Here ``A / h_N`` is the continuous-time
matrix ``F`` (:func:`kf2_model`) with ``C_b^n`` the mean of ``C_nb`` over the filter interval
and ``D_vd / h_N`` the mean *gravity* velocity rate, ``-f_D`` (minus the mean down
specific force: ``D_vd ~ +g h_N`` at level). With that reading of ``D_vd`` the printed
matrix is exactly the standard psi-angle error model at level for errors defined as INS
minus truth ([Groves] eq. 14.64-14.65, Earth and transport rate neglected): with
``D_vd ~ -g h_N`` the tilt/velocity coupling would have the wrong sign and the tilt would
diverge. ``F`` is discretized over the 0.5 s interval with the noise by the truncated
Taylor series :func:`navcore.filters.kalman.discretize_series` (order :data:`KF2_SERIES_ORDER`,
equal to Van Loan's exact discretization to ~1e-8), which to first order is the product of
the 32 paper steps. Measurement: INS minus GPS velocity (position goes through KF1); virtual NHC and ZUPT.
KF2 owns the attitude (Tn, Te) and the gyro drift: feedback rotates ``q_nb`` by the
estimated tilt and adds the drift to the gyro compensation.

Heading: KF2 has no yaw state, so a one-state heading filter (yaw error, random walk of PSD
``Q_g^2 + 2 tau B_g^2``) takes GPS course over ground as a heading above the speed
threshold (in-motion alignment, [Groves] §14.4.1); it owns the INS yaw.

Modes
-----
``feedback`` (MODE_FEEDBACK): after each epoch's updates the estimates reset the INS
(position, velocity, attitude, gyro drift) and the states are zeroed. KF1's and KF2's
velocity states are two estimates of the same INS velocity error; the INS is reset by KF1's
(which also sees the position), and KF2's velocity states are zeroed with it, their
covariance kept: the residual error's best estimate is zero. (Shifting them by KF1's
estimate instead keeps the difference of the two estimates, which nothing measures: it
random-walks while KF2's covariance shrinks, and over a 2 h drive with GPS vertical
velocity the velocity NIS grew to 8 for 3 dof and 146 of 7,200 fixes were rejected; zeroed:
3.7 and 9.) ``feed-forward`` (MODE_FEEDFORWARD): the INS runs free; the filters
predict (and take whatever measurements exist) and their estimates are subtracted from the
output. ``combined`` (the paper): feedback while GPS is available, feed-forward once no fix
came for more than ``outage_threshold_s``, feedback again at the first fix (which first
resets the INS by everything accumulated in the outage). ``combined_constrained``: as
``combined`` plus the NHC and height constraint during outages. ``ins_only``: the
mechanization from the aligned initial state, no correction (filters not run).

Every filter epoch with no fix is prediction only. Chi-square gating on the NIS: a GPS fix
is rejected when its position NIS (KF1) or velocity NIS (KF2) exceeds the gate; after
``GATE_RECOVERY_FIXES`` consecutive rejections the filter re-acquires the GPS (covariance
inflated by the innovation, fix accepted, a ``filter_reset`` event).

References
----------
.. [Paper] T. Duc-Tan, P. Fortier, H.-T. Huynh, REV J. Electronics and Communications
   1(2), 2011, §3.3 (KF1, KF2 and the transition matrix), §6 (modes, outage 650-750 s).
.. [Groves] P. D. Groves, "Principles of GNSS, Inertial, and Multisensor Integrated
   Navigation Systems", 2nd ed., 2013, §14.2 (error models), §14.1.1 (closed- and
   open-loop correction), §14.4.1 (heading from the GNSS track).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from navcore.filters.kalman import (
    GATE_RECOVERY_FIXES,
    assign_state,
    KF1_N,
    KF2_N,
    LAYOUT_HEADING,
    LAYOUT_KF1,
    LAYOUT_KF2,
    correct_gated,
    predict,
    discretize_series,
    record_innovation,
)
from navcore.filters.measurements import (
    cog_heading_meas,
    course_over_ground,
    gps_position_meas,
    gps_velocity_meas,
    height_constraint_sigma,
    height_meas,
    nhc_meas,
    zaru_meas,
    zupt_meas,
)
from navcore.engine.nav_types import (
    MEAS_GPS_POS,
    MEAS_GPS_VEL,
    MEAS_HEADING,
    MEAS_HEIGHT,
    MEAS_NHC,
    MEAS_ZARU,
    MEAS_ZUPT,
    MODE_FEEDBACK,
    MODE_FEEDFORWARD,
)
from navcore.ins.rotations import (
    dcm_from_quat,
    euler_from_quat,
    quat_from_rotvec_into,
    quat_mult_into,
    quat_mult_s,
    quat_normalize,
    quat_normalize_into,
    quat_normalize_s,
    quat_rotate_ss,
)
from navcore.ins.strapdown import mech_full_s, mech_step_paper
from navcore.filters.parallel_kf_model import (
    EV_FILTER_RESET,
    EV_FIX_REJECTED,
    EV_IMU_GAP,
    EV_MODE_SWITCH,
    EV_OUTAGE_END,
    EV_OUTAGE_START,
    EV_ZUPT_END,
    EV_ZUPT_START,
    IS_IN_OUTAGE,
    IS_JG,
    IS_MODE,
    IS_N_CONSEC_REJ,
    IS_N_REJECTED,
    IS_ZUPT_ON,
    KF1_SERIES_ORDER,
    KF2_SERIES_ORDER,
    P_BETA,
    P_COG_SIGMA,
    P_HDG_PSD,
    P_HDG_SPEED,
    P_HEIGHT_GRADE,
    P_HEIGHT_SIGMA,
    P_KF_PERIOD,
    P_NHC_POINT,
    P_OUTAGE,
    P_ZARU_SIGMA,
    P_ZUPT_GPS_SPEED,
    P_ZUPT_INS_SPEED,
    P_ZUPT_SIGMA,
    S_ACC_DTH,
    S_ACC_DVN,
    S_ACC_Q,
    S_ACC_T,
    S_BA,
    S_BG,
    S_CORR_DLAT,
    S_CORR_DLON,
    S_CORR_DP,
    S_CORR_DV,
    S_CORR_Q,
    S_DIST,
    S_DTH,
    S_DV,
    S_H,
    S_H_REF,
    S_LAST_FIX_H,
    S_LAST_FIX_T,
    S_LAT,
    S_LON,
    S_NEXT_EPOCH,
    S_Q,
    S_SIG_E,
    S_SIG_P,
    S_SIG_V,
    S_T_LAST_EPOCH,
    S_T_PREV,
    S_V,
    V_COMBINED,
    V_COMBINED_CONSTRAINED,
    V_INS_ONLY,
    _diag_sqrt,
    _rotate_back,
    _rows,
    _shift_position,
    kf1_model,
    kf2_model,
)


@njit(cache=True, nogil=True)
def run_window(variant, method, t, dtheta, dv, dt, rest_flag,
               gps_t, gps_lat, gps_lon, gps_h, gps_vel, gps_sig_pos, gps_sig_vel,
               C_vb, lever_arm_b, params, kf1_psd, kf1_pos_psd, kf2_arw_psd, kf2_vel_psd, kf2_drift_psd,
               nhc_sigma, gate, ST, IST, x1_io, P1_io, x2_io, P2_io, xh_io, Ph_io):
    """The processing loop over one window of IMU samples (see the module docstring).

    The state (:func:`initial_state`) is read from and written back to ``S``, ``IS``,
    ``x1_io`` .. ``Ph_io``: consecutive windows give exactly the result of one call on their
    concatenation.

    Parameters
    ----------
    variant : int
        ``V_*`` code.
    method : int
        0 full mechanization, 1 the paper's.
    t : (N,) s; dtheta, dv : (N, 3) calibrated increments (rad, m/s); dt : (N,) s.
    rest_flag : (N,) bool
        IMU rest detector per sample (quiet window).
    gps_t : (M,) s; gps_lat, gps_lon, gps_h : (M,); gps_vel : (M, 3) (NaN = none);
    gps_sig_pos, gps_sig_vel : (M, 3) 1-sigma (defaults filled in). All fixes of the
        recording (the state keeps the index of the next one).
    C_vb : (3, 3); lever_arm_b : (3,)
    params : (P_SIZE,) float; kf1_psd, kf1_pos_psd, kf2_arw_psd, kf2_vel_psd : (3,); kf2_drift_psd : (6,)
        the gyro-drift PSD (3) then the accelerometer-bias PSD (3, zero: the paper's KF2)
    nhc_sigma : (2,); gate : (16,) chi-square gates by dimension.
    ST, IST, x1_io, P1_io, x2_io, P2_io, xh_io, Ph_io
        The carried state, updated in place.

    Returns
    -------
    tuple of arrays (unpacked by :mod:`navcore.engine.engine`): the navigation output with N + 1
    rows (row 0 = the state before the window's first sample), then the epochs, the
    innovations and the events of the window.
    """
    N = t.shape[0]
    kf_period = params[P_KF_PERIOD]
    beta = params[P_BETA]
    outage_thr = params[P_OUTAGE]
    M = gps_t.shape[0]
    run_filters = variant != V_INS_ONLY

    # outputs at the IMU rate (row 0 = state before the window)
    o_lat = np.empty(N + 1)
    o_lon = np.empty(N + 1)
    o_h = np.empty(N + 1)
    o_vel = np.empty((N + 1, 3))
    o_q = np.empty((N + 1, 4))
    o_sp = np.full((N + 1, 3), np.nan)
    o_sv = np.full((N + 1, 3), np.nan)
    o_se = np.full((N + 1, 3), np.nan)
    o_mode = np.empty(N + 1, dtype=np.int8)

    # filter epochs: at most one per sample, spaced by at least half a period
    span = t[N - 1] - (t[0] - dt[0]) if N > 0 else 0.0
    K_cap = min(N, int(span / (0.5 * kf_period)) + 2)
    f_t = np.empty(K_cap)
    f_mode = np.empty(K_cap, dtype=np.int8)
    f_gps = np.zeros(K_cap, dtype=np.bool_)
    f_err = np.full((K_cap, 15), np.nan)
    f_errs = np.full((K_cap, 15), np.nan)
    f_x1 = np.full((K_cap, KF1_N), np.nan)
    f_s1 = np.full((K_cap, KF1_N), np.nan)
    f_x2 = np.full((K_cap, KF2_N), np.nan)
    f_s2 = np.full((K_cap, KF2_N), np.nan)
    # innovations
    J_cap = K_cap * 8
    i_t = np.empty(J_cap)
    i_kind = np.empty(J_cap, dtype=np.int8)
    i_z = np.full((J_cap, 3), np.nan)
    i_sig = np.full((J_cap, 3), np.nan)
    i_nis = np.empty(J_cap)
    i_thr = np.empty(J_cap)
    i_acc = np.empty(J_cap, dtype=np.bool_)
    # events (an IMU gap can follow every sample)
    E_cap = K_cap * 4 + N + 64
    e_t = np.empty(E_cap)
    e_code = np.empty(E_cap, dtype=np.int64)
    e_val = np.empty(E_cap)
    n_ev = 0
    n_in = 0
    K = 0

    # ---- unpack the carried state
    lat = ST[S_LAT]
    lon = ST[S_LON]
    h = ST[S_H]
    v = ST[S_V:S_V + 3].copy()
    q = ST[S_Q:S_Q + 4].copy()
    bg = ST[S_BG:S_BG + 3].copy()
    ba = ST[S_BA:S_BA + 3].copy()
    dth_prev = np.zeros(3)
    dv_prev = np.zeros(3)
    dth_c = ST[S_DTH:S_DTH + 3].copy()
    dv_c = ST[S_DV:S_DV + 3].copy()
    t_last_epoch = ST[S_T_LAST_EPOCH]
    next_epoch = ST[S_NEXT_EPOCH]
    last_fix_t = ST[S_LAST_FIX_T]
    h_ref = ST[S_H_REF]
    dist_outage = ST[S_DIST]
    last_fix_h = ST[S_LAST_FIX_H]
    acc_q = ST[S_ACC_Q:S_ACC_Q + 4].copy()
    acc_dvn = ST[S_ACC_DVN:S_ACC_DVN + 3].copy()
    acc_T = ST[S_ACC_T]
    acc_dth = ST[S_ACC_DTH:S_ACC_DTH + 3].copy()
    omega_m = np.zeros(3)
    zaru_sig = params[P_ZARU_SIGMA:P_ZARU_SIGMA + 3].copy()
    corr_dp = ST[S_CORR_DP:S_CORR_DP + 3].copy()
    corr_dv = ST[S_CORR_DV:S_CORR_DV + 3].copy()
    corr_dlat = ST[S_CORR_DLAT]
    corr_dlon = ST[S_CORR_DLON]
    corr_q = ST[S_CORR_Q:S_CORR_Q + 4].copy()
    sig_p = ST[S_SIG_P:S_SIG_P + 3].copy()
    sig_v = ST[S_SIG_V:S_SIG_V + 3].copy()
    sig_e = ST[S_SIG_E:S_SIG_E + 3].copy()
    t_prev = ST[S_T_PREV]
    mode = IST[IS_MODE]
    in_outage = IST[IS_IN_OUTAGE] != 0
    zupt_on = IST[IS_ZUPT_ON] != 0
    jg = IST[IS_JG]
    n_rejected = IST[IS_N_REJECTED]
    n_consec_rej = IST[IS_N_CONSEC_REJ]
    x1 = x1_io.copy()
    P1 = P1_io.copy()
    x2 = x2_io.copy()
    P2 = P2_io.copy()
    xh = xh_io.copy()
    Ph = Ph_io.copy()

    F1, G1, Qc1 = kf1_model(kf1_psd, kf1_pos_psd)
    Phi1n, Qd1n = discretize_series(F1, G1, Qc1, kf_period, KF1_SERIES_ORDER)
    dvn_k = np.zeros(3)
    corr_psi = np.zeros(3)
    mpsi = np.zeros(3)
    q_out = np.empty(4)
    omega_b = np.zeros(3)
    C_nb = dcm_from_quat(q)

    # row 0: the state before the window (the held output correction applied)
    if run_filters and mode == MODE_FEEDFORWARD:
        o_lat[0] = lat - corr_dlat
        o_lon[0] = lon - corr_dlon
        o_h[0] = h + corr_dp[2]
        for i in range(3):
            o_vel[0, i] = v[i] - corr_dv[i]
        quat_mult_into(corr_q, q, q_out)
        quat_normalize_into(q_out, q_out)
        for i in range(4):
            o_q[0, i] = q_out[i]
    else:
        o_lat[0] = lat
        o_lon[0] = lon
        o_h[0] = h
        for i in range(3):
            o_vel[0, i] = v[i]
        for i in range(4):
            o_q[0, i] = q[i]
    o_mode[0] = mode
    if run_filters:
        for i in range(3):
            o_sp[0, i] = sig_p[i]
            o_sv[0, i] = sig_v[i]
            o_se[0, i] = sig_e[i]
    for k in range(N):
        dtk = dt[k]
        if t_prev == t_prev and t[k] - t_prev > 1.5 * dtk and n_ev < E_cap:
            e_t[n_ev] = t_prev
            e_code[n_ev] = EV_IMU_GAP
            e_val[n_ev] = t[k] - t_prev
            n_ev += 1
        t_prev = t[k]
        for i in range(3):
            dth_prev[i] = dth_c[i]
            dv_prev[i] = dv_c[i]
            dth_c[i] = dtheta[k, i] - bg[i] * dtk
            dv_c[i] = dv[k, i] - ba[i] * dtk
        if run_filters:
            # NED velocity increment with the attitude at the start of the sample
            dvn_k[0], dvn_k[1], dvn_k[2] = quat_rotate_ss(q[0], q[1], q[2], q[3], dv_c[0], dv_c[1], dv_c[2])
            for i in range(3):
                acc_dvn[i] += dvn_k[i]
                acc_dth[i] += dth_c[i]
            for i in range(4):
                acc_q[i] += 0.5 * q[i] * dtk
        if method == 0:
            # scalars in and out: arrays passed to a call in this loop cost atomic reference
            # counting
            (lat, lon, h, v[0], v[1], v[2], q[0], q[1], q[2], q[3]) = mech_full_s(
                lat, lon, h, v[0], v[1], v[2], q[0], q[1], q[2], q[3],
                dth_prev[0], dth_prev[1], dth_prev[2], dv_prev[0], dv_prev[1], dv_prev[2],
                dth_c[0], dth_c[1], dth_c[2], dv_c[0], dv_c[1], dv_c[2], dtk)
        else:
            lat, lon, h, v_new, q_new = mech_step_paper(lat, lon, h, v, q, dth_c, dv_c, dtk)
            v[:] = v_new
            q[:] = q_new
        if run_filters:
            for i in range(4):
                acc_q[i] += 0.5 * q[i] * dtk
            acc_T += dtk
            if in_outage:
                dist_outage += np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) * dtk

        if not run_filters and t[k] >= next_epoch - 0.5 * dtk:
            # ins_only: epochs are logged (time, GPS availability), nothing is estimated
            te = t[k]
            have = False
            while jg < M and gps_t[jg] <= te + 0.5 * dtk:
                if np.isfinite(gps_lat[jg]):
                    have = True
                jg += 1
            if K < K_cap:
                f_t[K] = te
                f_mode[K] = mode
                f_gps[K] = have
                K += 1
            t_last_epoch = te
            next_epoch = te + kf_period
        elif run_filters and t[k] >= next_epoch - 0.5 * dtk:
            te = t[k]
            for i in range(3):
                omega_b[i] = dth_c[i] / dtk
            T = te - t_last_epoch
            # ---- prediction
            if abs(T - kf_period) < 1e-9:
                assign_state(x1, P1, predict(x1, P1, Phi1n, Qd1n))
            else:
                Phi1, Qd1 = discretize_series(F1, G1, Qc1, T, KF1_SERIES_ORDER)
                assign_state(x1, P1, predict(x1, P1, Phi1, Qd1))
            # mean attitude over the interval: the normalized time-weighted mean quaternion
            # (differs from the mean DCM by (omega T)^2 / 24, 1e-3 at 20 deg/s)
            Cm = dcm_from_quat(quat_normalize(acc_q))
            C_nb[:, :] = dcm_from_quat(q)
            F2, G2, Qc2 = kf2_model(Cm, acc_dvn[2] / acc_T, beta, kf2_arw_psd, kf2_vel_psd, kf2_drift_psd[0:3],
                                    kf2_drift_psd[3:6])
            Phi2, Qd2 = discretize_series(F2, G2, Qc2, T, KF2_SERIES_ORDER)
            assign_state(x2, P2, predict(x2, P2, Phi2, Qd2))
            Ph[0, 0] = Ph[0, 0] + params[P_HDG_PSD] * T
            for i in range(3):
                omega_m[i] = acc_dth[i] / acc_T if acc_T > 0.0 else 0.0
            acc_q[:] = 0.0
            acc_dvn[:] = 0.0
            acc_dth[:] = 0.0
            acc_T = 0.0

            # ---- the fix of this epoch (latest in (t_last_epoch, te + dt/2])
            have_fix = False
            jf = -1
            while jg < M and gps_t[jg] <= te + 0.5 * dtk:
                if np.isfinite(gps_lat[jg]) and np.isfinite(gps_lon[jg]) and np.isfinite(gps_h[jg]):
                    jf = jg
                jg += 1
            if jf >= 0:
                have_fix = True

            # ---- mode and outage bookkeeping
            if have_fix:
                if in_outage and n_ev < E_cap:
                    e_t[n_ev] = gps_t[jf]
                    e_code[n_ev] = EV_OUTAGE_END
                    e_val[n_ev] = gps_t[jf] - last_fix_t
                    n_ev += 1
                in_outage = False
                last_fix_t = gps_t[jf]
                last_fix_h = gps_h[jf]
            elif not in_outage and te - last_fix_t > outage_thr:
                in_outage = True
                h_ref = last_fix_h
                dist_outage = 0.0
                if n_ev < E_cap:
                    e_t[n_ev] = last_fix_t + outage_thr
                    e_code[n_ev] = EV_OUTAGE_START
                    e_val[n_ev] = last_fix_t
                    n_ev += 1
            new_mode = mode
            if variant == V_COMBINED or variant == V_COMBINED_CONSTRAINED:
                new_mode = MODE_FEEDFORWARD if in_outage else MODE_FEEDBACK
            if new_mode != mode:
                if n_ev < E_cap:
                    e_t[n_ev] = te
                    e_code[n_ev] = EV_MODE_SWITCH
                    e_val[n_ev] = new_mode
                    n_ev += 1
                mode = new_mode

            # ---- GPS updates
            if have_fix:
                # position: GPS shifted to the epoch with the INS velocity
                dtf = te - gps_t[jf]
                z, H, R = gps_position_meas(LAYOUT_KF1, lat, lon, h, C_nb, lever_arm_b,
                                            gps_lat[jf], gps_lon[jf], gps_h[jf], gps_sig_pos[jf])
                for i in range(3):
                    z[i] -= v[i] * dtf
                x1n, P1n, y, S, nis, acc = correct_gated(x1, P1, z, H, R, gate[3])
                # velocity: the components the receiver gave (NMEA has no down velocity)
                vmask = np.isfinite(gps_vel[jf])
                n_v = 0
                for i in range(3):
                    if vmask[i]:
                        n_v += 1
                ok_vel = n_v > 0
                gv = np.where(vmask, gps_vel[jf], 0.0)
                if ok_vel:
                    zv, Hv2, Rv = _rows(gps_velocity_meas(LAYOUT_KF2, v, C_nb, omega_b, lever_arm_b,
                                                          gv, gps_sig_vel[jf]), vmask)
                    x2n, P2n, yv, Sv, nisv, accv = correct_gated(x2, P2, zv, Hv2, Rv, gate[n_v])
                else:
                    accv = True
                    nisv = 0.0
                    # defined on both paths, although never read without ok_vel: numba
                    # carries an array variable defined on one path only around the sample
                    # loop, with an atomic reference-count update per sample (7 arrays here:
                    # the default variant's engine took 0.145 s per hour instead of 0.131 s)
                    zv = np.empty(0)
                    Hv2 = np.empty((0, KF2_N))
                    Rv = np.empty((0, 0))
                    x2n = x2
                    P2n = P2
                    yv = np.empty(0)
                    Sv = np.empty((0, 0))
                accepted = acc and accv
                if not accepted and n_consec_rej + 1 >= GATE_RECOVERY_FIXES:
                    # the filter has lost the GPS (an unmodelled error grew during an
                    # outage): inflate KF1 by the innovation and accept this fix
                    for i in range(3):
                        P1[i, i] += y[i] * y[i]
                    if ok_vel:
                        # yv holds the components the receiver gave (vmask), in order
                        r = 0
                        for i in range(3):
                            if vmask[i]:
                                P1[3 + i, 3 + i] += yv[r] * yv[r]
                                P2[2 + i, 2 + i] += yv[r] * yv[r]
                                r += 1
                    x1n, P1n, y, S, nis, acc = correct_gated(x1, P1, z, H, R, 0.0)
                    if ok_vel:
                        x2n, P2n, yv, Sv, nisv, accv = correct_gated(x2, P2, zv, Hv2, Rv, 0.0)
                    accepted = True
                    n_consec_rej = 0
                    if n_ev < E_cap:
                        e_t[n_ev] = gps_t[jf]
                        e_code[n_ev] = EV_FILTER_RESET
                        e_val[n_ev] = GATE_RECOVERY_FIXES
                        n_ev += 1
                elif accepted:
                    n_consec_rej = 0
                else:
                    n_consec_rej += 1
                # log
                n_in = record_innovation(i_t, i_kind, i_z, i_sig, i_nis, i_thr, i_acc, n_in, gps_t[jf],
                                         MEAS_GPS_POS, y, S, nis, gate[3], accepted)
                if ok_vel and n_in < J_cap:
                    i_t[n_in] = gps_t[jf]
                    i_kind[n_in] = MEAS_GPS_VEL
                    r = 0
                    for i in range(3):
                        if vmask[i]:
                            i_z[n_in, i] = yv[r]
                            i_sig[n_in, i] = np.sqrt(Sv[r, r])
                            r += 1
                    i_nis[n_in] = nisv
                    i_thr[n_in] = gate[n_v]
                    i_acc[n_in] = accepted
                    n_in += 1
                if accepted:
                    x1[:] = x1n
                    P1[:, :] = P1n
                    if ok_vel:
                        x2[:] = x2n
                        P2[:, :] = P2n
                        zv1, Hv1, Rv1 = _rows(gps_velocity_meas(LAYOUT_KF1, v, C_nb, omega_b, lever_arm_b,
                                                                gv, gps_sig_vel[jf]), vmask)
                        assign_state(x1, P1, correct_gated(x1, P1, zv1, Hv1, Rv1, 0.0))
                        # heading from the course over ground
                        cog, sp = course_over_ground(gv)
                        if vmask[0] and vmask[1] and sp >= params[P_HDG_SPEED]:
                            zh, Hh, Rh = cog_heading_meas(LAYOUT_HEADING, C_nb, C_vb, gv,
                                                          params[P_COG_SIGMA])
                            xh_c, Ph_c, yh, Sh, nish, acch = correct_gated(xh, Ph, zh, Hh, Rh, gate[1])
                            assign_state(xh, Ph, (xh_c, Ph_c))
                            n_in = record_innovation(i_t, i_kind, i_z, i_sig, i_nis, i_thr, i_acc, n_in, gps_t[jf],
                                                     MEAS_HEADING, yh, Sh, nish, gate[1], acch)
                else:
                    n_rejected += 1
                    if n_ev < E_cap:
                        e_t[n_ev] = gps_t[jf]
                        e_code[n_ev] = EV_FIX_REJECTED
                        e_val[n_ev] = max(nis, nisv)
                        n_ev += 1

            # ---- ZUPT
            at_rest = rest_flag[k]
            if at_rest:
                if have_fix and np.isfinite(gps_vel[jf, 0]) and np.isfinite(gps_vel[jf, 1]):
                    at_rest = np.hypot(gps_vel[jf, 0], gps_vel[jf, 1]) < params[P_ZUPT_GPS_SPEED]
                elif have_fix:
                    at_rest = False
                else:
                    at_rest = np.hypot(v[0] - x1[3], v[1] - x1[4]) < params[P_ZUPT_INS_SPEED]
            if at_rest != zupt_on and n_ev < E_cap:
                e_t[n_ev] = te
                e_code[n_ev] = EV_ZUPT_START if at_rest else EV_ZUPT_END
                e_val[n_ev] = 0.0
                n_ev += 1
            zupt_on = at_rest
            if at_rest:
                zz, Hz1, Rz = zupt_meas(LAYOUT_KF1, v, params[P_ZUPT_SIGMA])
                x1_c, P1_c, yz, Sz, nisz, accz = correct_gated(x1, P1, zz, Hz1, Rz, gate[3])
                assign_state(x1, P1, (x1_c, P1_c))
                zz2, Hz2, Rz2 = zupt_meas(LAYOUT_KF2, v, params[P_ZUPT_SIGMA])
                x2_c, P2_c, yz2, Sz2, nisz2, accz2 = correct_gated(x2, P2, zz2, Hz2, Rz2, gate[3])
                assign_state(x2, P2, (x2_c, P2_c))
                n_in = record_innovation(i_t, i_kind, i_z, i_sig, i_nis, i_thr, i_acc, n_in, te,
                                         MEAS_ZUPT, yz, Sz, nisz, gate[3], accz)
                if accz2:
                    # zero angular rate update: the mean compensated rate over the interval
                    # is the residual gyro drift plus the Earth rate (KF2's Gb states)
                    za, Ha, Ra = zaru_meas(LAYOUT_KF2, omega_m, C_nb, lat, zaru_sig)
                    x2_c, P2_c, ya, Sa, nisa, acca = correct_gated(x2, P2, za, Ha, Ra, gate[3])
                    assign_state(x2, P2, (x2_c, P2_c))
                    n_in = record_innovation(i_t, i_kind, i_z, i_sig, i_nis, i_thr, i_acc, n_in, te,
                                             MEAS_ZARU, ya, Sa, nisa, gate[3], acca)

            # ---- virtual measurements during outages
            if variant == V_COMBINED_CONSTRAINED and in_outage and not at_rest:
                v_pt = np.cross(omega_m, params[P_NHC_POINT:P_NHC_POINT + 3])
                zn, Hn1, Rn = nhc_meas(LAYOUT_KF1, v, C_nb, C_vb, nhc_sigma, v_pt)
                x1_c, P1_c, yn, Sn, nisn, accn = correct_gated(x1, P1, zn, Hn1, Rn, gate[2])
                assign_state(x1, P1, (x1_c, P1_c))
                zn2, Hn2, Rn2 = nhc_meas(LAYOUT_KF2, v, C_nb, C_vb, nhc_sigma, v_pt)
                x2_c, P2_c, yn2, Sn2, nisn2, accn2 = correct_gated(x2, P2, zn2, Hn2, Rn2, gate[2])
                assign_state(x2, P2, (x2_c, P2_c))
                n_in = record_innovation(i_t, i_kind, i_z, i_sig, i_nis, i_thr, i_acc, n_in, te,
                                         MEAS_NHC, yn, Sn, nisn, gate[2], accn)
                if np.isfinite(h_ref):
                    sig_h = height_constraint_sigma(params[P_HEIGHT_SIGMA], params[P_HEIGHT_GRADE], dist_outage)
                    zh2, Hh1, Rh2 = height_meas(LAYOUT_KF1, h, h_ref, sig_h)
                    x1_c, P1_c, yh2, Sh2, nish2, acch2 = correct_gated(x1, P1, zh2, Hh1, Rh2, gate[1])
                    assign_state(x1, P1, (x1_c, P1_c))
                    n_in = record_innovation(i_t, i_kind, i_z, i_sig, i_nis, i_thr, i_acc, n_in, te,
                                             MEAS_HEIGHT, yh2, Sh2, nish2, gate[1], acch2)

            # ---- log the epoch (estimates before any reset; the resets leave P unchanged)
            s1 = _diag_sqrt(P1)
            s2 = _diag_sqrt(P2)
            if K < K_cap:
                f_t[K] = te
                f_mode[K] = mode
                f_gps[K] = have_fix
                for i in range(KF1_N):
                    f_x1[K, i] = x1[i]
                    f_s1[K, i] = s1[i]
                for i in range(KF2_N):
                    # the accelerometer-bias states of the extension, when off (the paper's
                    # KF2: no variance, kf2_accel_bias_states), are not estimated: NaN
                    if i < 8 or s2[i] > 0.0:
                        f_x2[K, i] = x2[i]
                        f_s2[K, i] = s2[i]
                for i in range(6):
                    f_err[K, i] = x1[i]
                    f_errs[K, i] = s1[i]
                f_err[K, 6] = x2[0]
                f_err[K, 7] = x2[1]
                f_err[K, 8] = xh[0]
                f_errs[K, 6] = s2[0]
                f_errs[K, 7] = s2[1]
                f_errs[K, 8] = np.sqrt(Ph[0, 0])
                for i in range(3):
                    f_err[K, 9 + i] = bg[i] + x2[5 + i]
                    f_errs[K, 9 + i] = s2[5 + i]
                    f_err[K, 12 + i] = ba[i] + x2[8 + i]
                    if s2[8 + i] > 0.0:
                        f_errs[K, 12 + i] = s2[8 + i]
                K += 1

            # ---- feedback: reset the INS by the estimates
            if mode == MODE_FEEDBACK:
                lat, lon, h = _shift_position(lat, lon, h, x1[0:3])
                for i in range(3):
                    v[i] -= x1[3 + i]
                    x2[2 + i] = 0.0
                    bg[i] += x2[5 + i]
                    ba[i] += x2[8 + i]
                mpsi[0] = x2[0]
                mpsi[1] = x2[1]
                mpsi[2] = xh[0]
                q[:] = _rotate_back(q, mpsi)
                C_nb[:, :] = dcm_from_quat(q)
                x1[:] = 0.0
                x2[0] = 0.0
                x2[1] = 0.0
                for i in range(5, KF2_N):
                    x2[i] = 0.0
                xh[0] = 0.0
            for i in range(3):
                corr_dp[i] = x1[i]
                corr_dv[i] = x1[3 + i]
            corr_psi[0] = x2[0]
            corr_psi[1] = x2[1]
            corr_psi[2] = xh[0]
            la_c, lo_c, _h_c = _shift_position(lat, lon, h, corr_dp)
            corr_dlat = lat - la_c
            corr_dlon = lon - lo_c
            for i in range(3):
                mpsi[i] = -corr_psi[i]
            quat_from_rotvec_into(mpsi, corr_q)
            sig_p[:] = s1[0:3]
            sig_v[:] = s1[3:6]
            # tilt (N, E) to roll / pitch: rotate by -yaw
            yaw_now = euler_from_quat(q)[2]
            cy = np.cos(yaw_now)
            sy = np.sin(yaw_now)
            vr = cy * cy * P2[0, 0] + 2 * cy * sy * P2[0, 1] + sy * sy * P2[1, 1]
            vp = sy * sy * P2[0, 0] - 2 * cy * sy * P2[0, 1] + cy * cy * P2[1, 1]
            sig_e[0] = np.sqrt(max(vr, 0.0))
            sig_e[1] = np.sqrt(max(vp, 0.0))
            sig_e[2] = np.sqrt(Ph[0, 0])
            t_last_epoch = te
            next_epoch = te + kf_period

        # ---- output row k + 1
        if run_filters and mode == MODE_FEEDFORWARD:
            # the held correction: position offsets converted to angles at the epoch (the
            # radii change by < 1e-9 over an interval), attitude rotation q(-psi) ⊗ q
            o_lat[k + 1] = lat - corr_dlat
            o_lon[k + 1] = lon - corr_dlon
            o_h[k + 1] = h + corr_dp[2]
            for i in range(3):
                o_vel[k + 1, i] = v[i] - corr_dv[i]
            # on scalars: arrays passed to a call in this loop cost atomic reference counting
            w0, w1, w2, w3 = quat_mult_s(corr_q[0], corr_q[1], corr_q[2], corr_q[3], q[0], q[1], q[2], q[3])
            o_q[k + 1, 0], o_q[k + 1, 1], o_q[k + 1, 2], o_q[k + 1, 3] = quat_normalize_s(w0, w1, w2, w3)
        else:
            o_lat[k + 1] = lat
            o_lon[k + 1] = lon
            o_h[k + 1] = h
            for i in range(3):
                o_vel[k + 1, i] = v[i]
            for i in range(4):
                o_q[k + 1, i] = q[i]
        o_mode[k + 1] = mode
        if run_filters:
            for i in range(3):
                o_sp[k + 1, i] = sig_p[i]
                o_sv[k + 1, i] = sig_v[i]
                o_se[k + 1, i] = sig_e[i]

    # ---- pack the carried state
    ST[S_LAT] = lat
    ST[S_LON] = lon
    ST[S_H] = h
    ST[S_V:S_V + 3] = v
    ST[S_Q:S_Q + 4] = q
    ST[S_BG:S_BG + 3] = bg
    ST[S_BA:S_BA + 3] = ba
    ST[S_DTH:S_DTH + 3] = dth_c
    ST[S_DV:S_DV + 3] = dv_c
    ST[S_T_LAST_EPOCH] = t_last_epoch
    ST[S_NEXT_EPOCH] = next_epoch
    ST[S_LAST_FIX_T] = last_fix_t
    ST[S_H_REF] = h_ref
    ST[S_DIST] = dist_outage
    ST[S_LAST_FIX_H] = last_fix_h
    ST[S_ACC_Q:S_ACC_Q + 4] = acc_q
    ST[S_ACC_DVN:S_ACC_DVN + 3] = acc_dvn
    ST[S_ACC_T] = acc_T
    ST[S_ACC_DTH:S_ACC_DTH + 3] = acc_dth
    ST[S_CORR_DP:S_CORR_DP + 3] = corr_dp
    ST[S_CORR_DV:S_CORR_DV + 3] = corr_dv
    ST[S_CORR_DLAT] = corr_dlat
    ST[S_CORR_DLON] = corr_dlon
    ST[S_CORR_Q:S_CORR_Q + 4] = corr_q
    ST[S_SIG_P:S_SIG_P + 3] = sig_p
    ST[S_SIG_V:S_SIG_V + 3] = sig_v
    ST[S_SIG_E:S_SIG_E + 3] = sig_e
    ST[S_T_PREV] = t_prev
    IST[IS_MODE] = mode
    IST[IS_IN_OUTAGE] = 1 if in_outage else 0
    IST[IS_ZUPT_ON] = 1 if zupt_on else 0
    IST[IS_JG] = jg
    IST[IS_N_REJECTED] = n_rejected
    IST[IS_N_CONSEC_REJ] = n_consec_rej
    x1_io[:] = x1
    P1_io[:, :] = P1
    x2_io[:] = x2
    P2_io[:, :] = P2
    xh_io[:] = xh
    Ph_io[:, :] = Ph

    return (o_lat, o_lon, o_h, o_vel, o_q, o_sp, o_sv, o_se, o_mode,
            f_t[:K], f_mode[:K], f_gps[:K], f_err[:K], f_errs[:K], f_x1[:K], f_s1[:K],
            f_x2[:K], f_s2[:K],
            i_t[:n_in], i_kind[:n_in], i_z[:n_in], i_sig[:n_in], i_nis[:n_in], i_thr[:n_in],
            i_acc[:n_in], e_t[:n_ev], e_code[:n_ev], e_val[:n_ev])
