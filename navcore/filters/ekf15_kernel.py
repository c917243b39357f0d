"""The numba kernel of the 15-state EKF (:mod:`navcore.filters.ekf15`): the whole recording,
sample by sample: mechanization, covariance propagation, the gated measurements, events.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from navcore.ins.earth import normal_gravity
from navcore.filters.kalman import (
    propagate_covariance,
    record_innovation,
    assign_state,
    EKF21_N,
    GATE_RECOVERY_FIXES,
    correct_gated,
    correct_gated_split,
    discretize_series,
    mat_vec,
)
from navcore.filters.measurements import (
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
)
from navcore.ins.rotations import (
    dcm_from_quat,
    euler_from_quat,
    quat_from_rotvec,
    quat_mult,
    quat_normalize,
    quat_rotate_ss,
)
from navcore.ins.strapdown import mech_full_s
from navcore.filters.ekf15_model import (
    EKF15_SERIES_ORDER,
    EPOCH_GPS,
    EPOCH_HEADING_RESET,
    EPOCH_IMU_GAP,
    EPOCH_OUTAGE,
    EPOCH_ZUPT,
    GPS_ERR_N,
    IA,
    IB,
    IG,
    IP,
    ISA,
    ISG,
    IV,
    NW,
    NX,
    _EV_FILTER_RESET,
    _EV_FIX_REJECTED,
    _EV_HEADING_INIT,
    _EV_IMU_GAP,
    _EV_OUTAGE_END,
    _EV_OUTAGE_START,
    _EV_ZUPT_END,
    _EV_ZUPT_START,
    _motion_nis,
    _velocity_sigma_max,
    apply_correction_into,
    error_model_F,
    euler_sigma,
    noise_input_G,
    sensor_error_noise,
)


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
                 qc, tau_g, tau_a, period, lever_b, C_vb, nhc_point_b, gates,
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
    period : filter interval (s);  lever_b : (3,);  C_vb : (3, 3);  nhc_point_b : (3,) the
    point where the non-holonomic constraint holds, from the IMU in body axes (m).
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
                        # the tilt errors are tied to the body (the levelling's to the
                        # accelerometer biases): their N, E components turn with the attitude,
                        # psi_h <- R(-dyaw) psi_h
                        cz, sz = np.cos(dyaw), np.sin(dyaw)
                        for j in range(nx):
                            a0, a1 = P[IA, j], P[IA + 1, j]
                            P[IA, j] = cz * a0 + sz * a1
                            P[IA + 1, j] = -sz * a0 + cz * a1
                        for i in range(nx):
                            a0, a1 = P[i, IA], P[i, IA + 1]
                            P[i, IA] = cz * a0 + sz * a1
                            P[i, IA + 1] = -sz * a0 + cz * a1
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
                z, H, R = nhc_meas(layout, v, C_nb, C_vb, nhc_sig, np.cross(omega_b, nhc_point_b))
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
