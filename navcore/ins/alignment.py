"""Static-start alignment: rest detection, bias estimation, leveling and heading.

Steps (section 6 of the paper: "Initially the vehicle was at rest, with the engine on, for
about 60 seconds in order to estimate the deterministic errors")

1. Rest detection (:func:`rest_windows`, :func:`initial_rest_period`): the increments are cut
   into windows of ``static_detect_window_s``. A window is *quiet* when its mean rate and
   mean specific force agree with those of the running rest period to within
   ``k_sigma`` standard errors of the mean, the standard error taken from the larger of
   the measured scatter (engine vibration inflates it: the simulated idle vibration raises
   the velocity-increment variance ~10^3 times above the Allan model, so a variance
   threshold alone cannot tell idling from driving) and the noise model
   (``FilterConfig.gyro_increment_variance`` / ``accel_increment_variance``), plus an
   absolute floor. When GPS fixes fall in a window, their speed must also be below
   ``REST_GPS_SPEED_M_PER_S``. The initial rest period is the longest run of quiet windows
   starting within the first ``max_start_s``.
2. Biases over the rest period: gyro bias = mean rate minus the Earth rate projected into
   the body frame, ``b_g = mean(omega) - C_bn omega_ie_n`` (with the heading if known, else
   only the vertical component of the Earth rate, which needs no heading); accelerometer
   bias: only the component along gravity is observable at rest,
   ``b_a = (|mean f| - gamma) u``, ``u = mean f / |mean f|`` (the horizontal components
   are indistinguishable from tilt).
3. Leveling from the mean specific force ([Groves] eq. 5.101):
   ``roll = atan2(-f_y, -f_z)``, ``pitch = atan2(f_x, sqrt(f_y^2 + f_z^2))``.
4. Heading: given (``initial['yaw']``); or in-motion by acceleration matching
   (:func:`_heading_from_acceleration`): the specific force, levelled with the rest
   period's roll and pitch and turned by the gyros from there (yaw 0 at the rest period),
   plus gravity, is integrated with the kernel of a second difference of positions and
   compared with the second differences of the GNSS positions at the same fix times; the
   yaw that rotates the first onto the second (a 2-D Procrustes fit over a sliding window
   of fixes) is the heading at the rest period. It needs no velocity from the receiver
   (position-only receivers), no speed threshold, and gives the IMU's heading whatever the
   course does (a hand-held device, an aircraft's crab angle, a car's side slip). A window
   is taken when the GNSS accelerations it holds are well above the fit's residual. It is
   used when the receiver gives no reliable course over ground (position-only receivers,
   walking speeds); the course comes first: ``REQUIRED_COG_FIXES`` consecutive fixes above
   the speed threshold whose courses agree (after removing the gyro-measured turn between them) within
   ``COG_AGREEMENT_RAD``. The heading at the rest period is the course minus the heading
   change the gyros measured from the rest period to that fix (body rate integrated as a
   quaternion, Earth and transport rate neglected over those seconds), through the mounting
   ``C_vb`` (the vehicle's forward axis moves along the course; no sideslip). After a rest
   the course's heading is checked against the accelerations': where they differ by more
   than :data:`MOUNT_YAW_CHECK_RAD` (and 3 sigma), the IMU is turned in the vehicle beyond
   ``C_vb`` (mounted backwards or on its side) and the accelerations' heading, the IMU's
   own, is used; the difference is reported (``course_minus_imu_heading_rad``).

References
----------
.. [Groves] P. D. Groves, "Principles of GNSS, Inertial, and Multisensor Integrated
   Navigation Systems", 2nd ed., 2013, §5.6.2 (leveling, eq. 5.101-5.103), §14.4.1
   (in-motion heading from the GNSS trajectory).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from navcore.arrays import median
from navcore.ins.earth import normal_gravity, omega_ie_n
from navcore.filters.measurements import wrap_pi
from navcore.engine.nav_types import Event, GpsData, ImuData, Mounting
from navcore.ins.rotations import dcm_from_euler, dcm_from_quat, quat_from_euler, quat_from_rotvec, quat_mult, quat_normalize

#: GPS speed below which a window may be at rest (m/s).
REST_GPS_SPEED_M_PER_S = 0.3
#: Consecutive GPS fixes above the speed threshold needed for a reliable course.
REQUIRED_COG_FIXES = 3
#: Agreement of consecutive courses (gyro turn removed) for a reliable heading (rad).
COG_AGREEMENT_RAD = np.deg2rad(3.0)

__all__ = [
    "rest_windows",
    "rest_window_samples",
    "window_rest_stats",
    "window_gps_slow",
    "position_velocity",
    "initial_rest_period",
    "level",
    "align",
    "REST_GPS_SPEED_M_PER_S",
]


@njit(cache=True, nogil=True)
def _window_stats(dtheta, dv, dt, n_w):
    """Per window of ``n_w`` consecutive samples: mean rate and specific force (sums over
    the window's duration) and the population standard deviation of the increments (two
    passes: mean, then mean squared deviation, as ``numpy.std``)."""
    n_win = dtheta.shape[0] // n_w
    w_mean = np.empty((n_win, 3))
    f_mean = np.empty((n_win, 3))
    w_sd = np.empty((n_win, 3))
    f_sd = np.empty((n_win, 3))
    T = np.empty(n_win)
    for w in range(n_win):
        a = w * n_w
        Tw = 0.0
        for k in range(a, a + n_w):
            Tw += dt[k]
        T[w] = Tw
        for i in range(3):
            st = 0.0
            sv = 0.0
            for k in range(a, a + n_w):
                st += dtheta[k, i]
                sv += dv[k, i]
            mt = st / n_w
            mv = sv / n_w
            qt = 0.0
            qv = 0.0
            for k in range(a, a + n_w):
                et = dtheta[k, i] - mt
                ev = dv[k, i] - mv
                qt += et * et
                qv += ev * ev
            w_mean[w, i] = st / Tw
            f_mean[w, i] = sv / Tw
            w_sd[w, i] = np.sqrt(qt / n_w)
            f_sd[w, i] = np.sqrt(qv / n_w)
    return w_mean, f_mean, w_sd, f_sd, T


def rest_window_samples(config, dt0: float) -> int:
    """Samples per rest-detection window: ``static_detect_window_s`` at the period ``dt0``
    (at least 4)."""
    return max(int(round(config.static_detect_window_s / dt0)), 4)


def window_rest_stats(imu: ImuData, config, n_w: int, dt0: float, k_sigma: float = 6.0) -> dict:
    """Statistics of the consecutive windows of ``n_w`` samples of ``imu`` (a trailing
    incomplete window is left out).

    Returns
    -------
    dict
        ``w_mean`` (W, 3) rad/s, ``f_mean`` (W, 3) m/s^2, ``tol_w`` (W, 3) rad/s, ``tol_f``
        (W, 3) m/s^2 (agreement tolerance of a window mean: ``k_sigma`` standard errors of
        the mean, the scatter taken as the larger of the measured one and the noise model,
        plus floors of 1e-5 rad/s and 1e-3 m/s^2), ``T`` (W,) window durations (s).
    """
    dt = np.asarray(imu.dt_s, dtype=np.float64)
    w_mean, f_mean, w_sd, f_sd, T = _window_stats(np.ascontiguousarray(imu.dtheta_b, dtype=np.float64),
                                                  np.ascontiguousarray(imu.dv_b, dtype=np.float64),
                                                  np.ascontiguousarray(dt), int(n_w))
    sd_w = np.maximum(w_sd, np.sqrt(config.gyro_increment_variance(dt0))) / dt0
    sd_f = np.maximum(f_sd, np.sqrt(config.accel_increment_variance(dt0))) / dt0
    tol_w = k_sigma * sd_w / np.sqrt(n_w) + 1e-5
    tol_f = k_sigma * sd_f / np.sqrt(n_w) + 1e-3
    return dict(w_mean=w_mean, f_mean=f_mean, tol_w=tol_w, tol_f=tol_f, T=T)


#: Half-baseline (fixes) of the speed from positions where a receiver gives no velocity.
POSITION_SPEED_HALF_BASELINE = 2


def position_velocity(gps: GpsData, half_baseline: int, idx: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """North and east velocity (m/s) of fixes ``idx`` (default all) from the positions
    ``half_baseline`` fixes either side (fewer at the ends of the log, at least two fixes
    apart; NaN where not), and the time between those two fixes (s). A receiver that reports
    no velocity has this one; its noise is ``sqrt(2)`` times the position sigma over that time."""
    from navcore.ins.earth import meridian_radius, transverse_radius

    n_all = len(gps.t_s)
    idx = np.arange(n_all) if idx is None else np.asarray(idx)
    lo = np.clip(idx - half_baseline, 0, n_all - 1)
    hi = np.clip(idx + half_baseline, 0, n_all - 1)
    t = np.asarray(gps.t_s, dtype=np.float64)
    lat = np.asarray(gps.lat_rad, dtype=np.float64)
    lon = np.asarray(gps.lon_rad, dtype=np.float64)
    fin = np.isfinite(lat)
    lat0 = float(lat[fin][0]) if fin.any() else 0.0
    rn, re = float(meridian_radius(lat0)), float(transverse_radius(lat0)) * np.cos(lat0)
    T = t[hi] - t[lo]
    good = (hi - lo >= 2) & (T > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        vn = np.where(good, (lat[hi] - lat[lo]) * rn / T, np.nan)
        ve = np.where(good, (lon[hi] - lon[lo]) * re / T, np.nan)
    return np.stack([vn, ve], axis=1), np.where(good, T, np.nan)


def _position_speed(gps: GpsData, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal speed (m/s) of fixes ``a:b`` from their positions (:func:`position_velocity`,
    ``POSITION_SPEED_HALF_BASELINE``) and its 1-sigma noise (a fix without a sigma counts as
    2.5 m: the config's is unknown here); NaN where the neighbours are missing."""
    b = min(b, len(gps.t_s))
    v, T = position_velocity(gps, POSITION_SPEED_HALF_BASELINE, np.arange(a, b))
    sig = np.asarray(gps.sigma_pos_ned_m, dtype=np.float64)[a:b, :2]
    sh = np.where(np.all(np.isfinite(sig), axis=1), np.max(sig, axis=1), 2.5)
    with np.errstate(invalid="ignore", divide="ignore"):
        noise = np.where(np.isfinite(T), np.sqrt(2.0) * sh / T, np.inf)
    return np.hypot(v[:, 0], v[:, 1]), noise


def window_gps_slow(edges: np.ndarray, gps: GpsData | None) -> np.ndarray:
    """Per window ``[edges[w], edges[w + 1])`` (s): 1 when it holds fixes and all are slower
    than :data:`REST_GPS_SPEED_M_PER_S`, 0 when one moves, -1 when none. A fix without a
    horizontal velocity counts through the speed of its positions (:func:`_position_speed`):
    as moving when that is above the threshold plus 3 sigma of its noise, never as slow (a
    position-only receiver's fixes could not tell the IMU's smooth straight driving at
    8 m/s from a rest). Returns (W,) int8, ``W = len(edges) - 1``."""
    W = len(edges) - 1
    out = np.full(max(W, 0), -1, dtype=np.int8)
    if gps is None or len(gps.t_s) == 0 or W <= 0:
        return out
    gt = np.asarray(gps.t_s)
    a, b = np.searchsorted(gt, [edges[0], edges[-1]], side="right")
    a = max(a - 1, 0)
    widx = np.searchsorted(edges, gt[a:b + 1], side="right") - 1
    v = np.asarray(gps.vel_n)[a:b + 1]
    sp = np.hypot(v[:, 0], v[:, 1])
    thr = np.full(sp.shape, REST_GPS_SPEED_M_PER_S)
    miss = ~np.isfinite(sp)
    if np.any(miss):
        # no receiver velocity (a position-only receiver): the speed over +-2 fixes, counted
        # as moving only above the threshold plus 3 sigma of its noise
        ps, noise = _position_speed(gps, a, b + 1)
        sp = np.where(miss, ps, sp)
        thr = np.where(miss, REST_GPS_SPEED_M_PER_S + 3.0 * noise, thr)
    ok = (widx >= 0) & (widx < W) & np.isfinite(sp)
    has = np.bincount(widx[ok & ~miss], minlength=W) > 0
    moving = np.bincount(widx[ok & (sp >= thr)], minlength=W) > 0
    out[has] = 1
    out[moving] = 0
    return out


def rest_windows(imu: ImuData, config, gps: GpsData | None = None, k_sigma: float = 6.0):
    """Per-window rest statistics (:func:`window_rest_stats`, windows of
    :func:`rest_window_samples` at the median period) and the GPS check of each window.

    Parameters
    ----------
    imu : ImuData
        Calibrated increments.
    config : FilterConfig
        ``static_detect_window_s`` and the noise model.
    gps : GpsData, optional
        Fixes; windows with a fix faster than ``REST_GPS_SPEED_M_PER_S`` are not at rest.
    k_sigma : float
        Agreement tolerance in standard errors of the window mean.

    Returns
    -------
    dict
        ``start_idx`` (W,) first sample of each window, ``n`` samples per window,
        ``w_mean`` (W, 3) rad/s, ``f_mean`` (W, 3) m/s^2, ``tol_w`` (W, 3) rad/s,
        ``tol_f`` (W, 3) m/s^2 (agreement tolerance of a window mean), ``gps_slow`` (W,)
        int8: 1 slow fix, 0 moving fix, -1 no fix in the window.
    """
    dt0 = median(np.asarray(imu.dt_s, dtype=np.float64))
    n_w = rest_window_samples(config, dt0)
    st = window_rest_stats(imu, config, n_w, dt0, k_sigma)
    W = st["w_mean"].shape[0]
    t_start = imu.t_s[0] - imu.dt_s[0]
    edges = t_start + np.concatenate([[0.0], np.cumsum(st["T"])])
    return dict(start_idx=np.arange(W) * n_w, n=n_w, w_mean=st["w_mean"], f_mean=st["f_mean"],
                tol_w=st["tol_w"], tol_f=st["tol_f"], gps_slow=window_gps_slow(edges, gps))


def initial_rest_period(imu: ImuData, config, gps: GpsData | None = None, max_start_s: float = 10.0,
                        k_sigma: float = 6.0):
    """The longest rest period starting within ``max_start_s`` of the first sample.

    A run of windows grows while each new window's mean rate and specific force agree with
    the run's mean (tolerances of :func:`rest_windows`, the run's own standard error
    added) and no fix in it moves.

    Returns
    -------
    (i0, i1) : tuple of int or None
        Sample range ``[i0, i1)`` of the rest period (``None`` if no run of at least two
        windows).
    """
    st = rest_windows(imu, config, gps, k_sigma)
    W = len(st["start_idx"])
    n = st["n"]
    dt0 = median(imu.dt_s)
    max_w0 = min(W, int(max_start_s / (n * dt0)) + 1)
    b0, b1 = _longest_rest_run(np.ascontiguousarray(st["w_mean"], dtype=np.float64),
                               np.ascontiguousarray(st["f_mean"], dtype=np.float64),
                               np.ascontiguousarray(st["tol_w"], dtype=np.float64),
                               np.ascontiguousarray(st["tol_f"], dtype=np.float64),
                               np.ascontiguousarray(st["gps_slow"], dtype=np.int8), max_w0)
    if b0 < 0:
        return None
    return int(b0 * n), int(b1 * n)


@njit(cache=True)
def _longest_rest_run(w_mean, f_mean, tol_w, tol_f, gps_slow, max_w0):
    """Window range ``[b0, b1)`` of the longest run (``(-1, -1)`` if none of two windows or
    more) starting at a window before ``max_w0`` (see :func:`initial_rest_period`)."""
    W = w_mean.shape[0]
    b0 = -1
    b1 = -1
    sw = np.empty(3)
    sf = np.empty(3)
    for w0 in range(max_w0):
        if gps_slow[w0] == 0:
            continue
        for i in range(3):
            sw[i] = w_mean[w0, i]
            sf[i] = f_mean[w0, i]
        k = 1
        w = w0 + 1
        while w < W:
            grow = gps_slow[w] != 0
            c = np.sqrt(1.0 + 1.0 / k)
            for i in range(3):
                if not (abs(w_mean[w, i] - sw[i] / k) < tol_w[w, i] * c):
                    grow = False
                if not (abs(f_mean[w, i] - sf[i] / k) < tol_f[w, i] * c):
                    grow = False
            if not grow:
                break
            for i in range(3):
                sw[i] += w_mean[w, i]
                sf[i] += f_mean[w, i]
            k += 1
            w += 1
        if k >= 2 and (b0 < 0 or k > b1 - b0):
            b0 = w0
            b1 = w0 + k
        if b0 >= 0 and b1 >= W:
            break
    return b0, b1


def level(f_mean_b: np.ndarray) -> tuple[float, float]:
    """Roll and pitch from the mean specific force at rest, [Groves] eq. 5.101.

    Parameters
    ----------
    f_mean_b : (3,) m/s^2
        Mean specific force in body axes (``~ [0, 0, -g]`` when level).

    Returns
    -------
    roll, pitch : float (rad)
    """
    fx, fy, fz = f_mean_b
    return float(np.arctan2(-fy, -fz)), float(np.arctan2(fx, np.hypot(fy, fz)))


@njit(cache=True)
def _relative_attitude(q0, dtheta, gyro_bias, dt, i0, idx):
    # attitude at the end of samples idx[j] (idx increasing) from q0 at the end of sample
    # i0 - 1, integrating bias-compensated increments (Earth/transport rate neglected)
    out = np.empty((idx.shape[0], 4))
    q = q0.copy()
    k = i0
    for j in range(idx.shape[0]):
        while k <= idx[j]:
            phi = dtheta[k] - gyro_bias * dt[k]
            q = quat_normalize(quat_mult(q, quat_from_rotvec(phi)))
            k += 1
        out[j] = q
    return out


def align(imu: ImuData, gps: GpsData | None, config, mounting: Mounting = Mounting(),
          initial: dict | None = None) -> tuple[dict, Event]:
    """Static-start alignment (see the module docstring).

    Parameters
    ----------
    imu : ImuData
        Increments, calibration already compensated.
    gps : GpsData or None
        Fixes (for latitude, the rest check and the in-motion heading).
    config : FilterConfig
    mounting : Mounting
        ``C_vb`` for the course-to-heading conversion.
    initial : dict, optional
        Known values overriding the estimates: ``lat``, ``lon``, ``h`` (rad, rad, m),
        ``roll``, ``pitch``, ``yaw`` (rad), ``gyro_bias_rad_per_s`` (3,),
        ``accel_bias_m_per_s2`` (3,), ``rest_period_s`` (t_start, t_end).

    Returns
    -------
    alignment : dict
        ``gyro_bias_rad_per_s`` (3,), ``accel_bias_m_per_s2`` (3,), ``roll_rad``,
        ``pitch_rad``, ``yaw_rad`` (at the start of the data), ``rest_start_s``,
        ``rest_end_s`` (NaN if none), ``rest_found`` (bool), ``heading_source``
        ("given", "gps_course", "none"), ``heading_time_s`` (time of the fix used, NaN),
        ``lat_rad``, ``lon_rad``, ``h_m`` (start position: given or first fix, NaN if
        unknown), ``accel_bias_note``.
    event : Event
        ``kind='alignment'`` at the end of the rest period (or the first sample).
    """
    initial = {} if initial is None else dict(initial)
    t = np.asarray(imu.t_s, dtype=np.float64)
    dt = np.asarray(imu.dt_s, dtype=np.float64)
    dth = np.asarray(imu.dtheta_b, dtype=np.float64)
    dv = np.asarray(imu.dv_b, dtype=np.float64)
    has_gps = gps is not None and len(gps.t_s) > 0
    lat = initial.get("lat", float(gps.lat_rad[0]) if has_gps else np.nan)
    lon = initial.get("lon", float(gps.lon_rad[0]) if has_gps else np.nan)
    h = initial.get("h", float(gps.height_m[0]) if has_gps else np.nan)
    lat_e = 0.0 if not np.isfinite(lat) else lat
    h_e = 0.0 if not np.isfinite(h) else h

    if "rest_period_s" in initial:
        ts, te = initial["rest_period_s"]
        i0 = int(np.searchsorted(t - dt, ts - 1e-9))
        i1 = int(np.searchsorted(t, te + 1e-9))
        rest = (i0, i1) if i1 > i0 else None
    else:
        rest = initial_rest_period(imu, config, gps if has_gps else None)

    if rest is not None:
        i0, i1 = rest
        T = dt[i0:i1].sum()
        w_mean = dth[i0:i1].sum(axis=0) / T
        f_mean = dv[i0:i1].sum(axis=0) / T
        roll, pitch = level(f_mean)
        g = float(normal_gravity(lat_e, h_e))
        fn = np.linalg.norm(f_mean)
        b_a = (fn - g) * f_mean / fn
        rest_start, rest_end = float(t[i0] - dt[i0]), float(t[i1 - 1])
    else:
        i0 = i1 = 0
        w_mean = np.zeros(3)
        # no rest: level on the mean specific force of the first MOVING_LEVEL_S (a vehicle's
        # accelerations average out; an IMU mounted tilted is not taken as level)
        n_l = int(np.searchsorted(t - t[0], MOVING_LEVEL_S))
        roll = pitch = 0.0
        if n_l >= 2:
            f_mean = dv[:n_l].sum(axis=0) / dt[:n_l].sum()
            if np.linalg.norm(f_mean) > 0.5 * float(normal_gravity(lat_e, h_e)):
                roll, pitch = level(f_mean)
        b_a = np.zeros(3)
        rest_start = rest_end = np.nan
    roll = float(initial.get("roll", roll))
    pitch = float(initial.get("pitch", pitch))

    w_ie = omega_ie_n(lat_e)
    C_lev = dcm_from_euler(roll, pitch, 0.0)
    # vertical Earth-rate part only (heading-free): w_ie_D along the body down direction
    b_g = w_mean - (C_lev.T @ np.array([0.0, 0.0, w_ie[2]])) if rest is not None else np.zeros(3)

    yaw = np.nan
    yaw_sigma = np.nan
    mount_check = np.nan
    source = "none"
    t_hdg = np.nan
    C_vb = np.asarray(mounting.C_vb, dtype=np.float64)
    if "yaw" in initial:
        yaw = float(initial["yaw"])
        source = "given"
    elif has_gps:
        yaw, t_hdg = _heading_from_course(t, dt, dth, b_g, gps, config, C_vb, roll, pitch,
                                          i1 if rest is not None else 0)
        if np.isfinite(yaw):
            source = "gps_course"
        if rest is not None or not np.isfinite(yaw):
            ya, ta, sa = _heading_from_acceleration(t, dt, dth, dv, b_g, gps, roll, pitch, i1, lat_e, h_e)
            if not np.isfinite(yaw):
                yaw, t_hdg, yaw_sigma = ya, ta, sa
                if np.isfinite(yaw):
                    source = "acceleration_match"
            elif np.isfinite(ya) and abs(wrap_pi(ya - yaw)) > max(MOUNT_YAW_CHECK_RAD, 3.0 * sa):
                # the course gives the vehicle's heading through C_vb, the accelerations the
                # IMU's own: an IMU turned in the vehicle beyond what C_vb says (mounted
                # backwards, on its side) makes them disagree, and only the second is the
                # attitude the strapdown needs
                mount_check = float(wrap_pi(yaw - ya))
                yaw, t_hdg, yaw_sigma = ya, ta, sa
                source = "acceleration_match"
        if not np.isfinite(yaw):
            # a position-only receiver without a rest or the accelerations to match: the
            # course of its positions (a car's heading; a first guess for others)
            gp, sig_c = _position_course_gps(gps)
            if gp is not None:
                yaw, t_hdg = _heading_from_course(t, dt, dth, b_g, gp, config, C_vb, roll, pitch,
                                                  i1 if rest is not None else 0,
                                                  agreement_rad=max(COG_AGREEMENT_RAD, 3.0 * sig_c))
                if np.isfinite(yaw):
                    source = "position_course"
                    yaw_sigma = sig_c
    if rest is not None and np.isfinite(yaw):
        C_nb = dcm_from_euler(roll, pitch, yaw)
        b_g = w_mean - C_nb.T @ w_ie
    b_g = np.asarray(initial.get("gyro_bias_rad_per_s", b_g), dtype=np.float64)
    b_a = np.asarray(initial.get("accel_bias_m_per_s2", b_a), dtype=np.float64)

    out = dict(
        gyro_bias_rad_per_s=b_g,
        accel_bias_m_per_s2=b_a,
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        rest_start_s=rest_start,
        rest_end_s=rest_end,
        rest_found=rest is not None,
        heading_source=source,
        heading_time_s=t_hdg,
        heading_sigma_rad=float(yaw_sigma) if source in ("acceleration_match", "position_course") else np.nan,
        course_minus_imu_heading_rad=mount_check,
        lat_rad=lat,
        lon_rad=lon,
        h_m=h,
        accel_bias_note="along gravity only (horizontal components are indistinguishable from tilt at rest)",
    )
    t_ev = rest_end if rest is not None else float(t[0] - dt[0])
    if rest is not None:
        msg = (f"rest {rest_start:.2f}-{rest_end:.2f} s; roll {np.degrees(roll):.3f} deg, pitch "
               f"{np.degrees(pitch):.3f} deg; gyro bias "
               f"{np.array2string(np.degrees(b_g) * 3600.0, precision=1)} deg/h; "
               f"heading {source}")
    else:
        msg = f"no initial rest period found; heading {source}"
    if np.isfinite(yaw):
        msg += f" {np.degrees(yaw):.2f} deg"
    if np.isfinite(mount_check):
        msg += (f" (the course says {np.degrees(wrap_pi(yaw + mount_check)):.1f} deg: the IMU is turned "
                f"{np.degrees(mount_check):.1f} deg in yaw from the mounting given)")
    return out, Event(t_s=t_ev, kind="alignment", message=msg)


#: Position-only courses: the velocity from positions +-POSITION_COURSE_HALF_BASELINE fixes
#: apart, used at fixes faster than POSITION_COURSE_MIN_SPEED_M_PER_S.
POSITION_COURSE_HALF_BASELINE = 3
POSITION_COURSE_MIN_SPEED_M_PER_S = 5.0


def _position_course_gps(gps: GpsData | None):
    """``(gps with the velocity of its positions, 1-sigma of that course at the speed floor)``
    for a receiver that reports no velocity, or ``(None, nan)``. The positions' velocity is
    only used for the heading (it is not a measurement: the positions are)."""
    import dataclasses

    if gps is None or len(gps.t_s) < 2 * POSITION_COURSE_HALF_BASELINE + 1:
        return None, np.nan
    v = np.asarray(gps.vel_n, dtype=np.float64)
    if np.any(np.isfinite(v[:, 0]) & np.isfinite(v[:, 1])):
        return None, np.nan
    pv, T = position_velocity(gps, POSITION_COURSE_HALF_BASELINE)
    vn, ve = pv[:, 0].copy(), pv[:, 1].copy()
    sp = np.hypot(vn, ve)
    slow = ~(sp >= POSITION_COURSE_MIN_SPEED_M_PER_S)
    vn[slow] = ve[slow] = np.nan
    t = np.asarray(gps.t_s, dtype=np.float64)
    sig = np.asarray(gps.sigma_pos_ned_m, dtype=np.float64)[:, :2]
    s_pos = float(np.nanmedian(sig)) if np.isfinite(sig).any() else 2.5
    T0 = float(np.nanmedian(T)) if np.isfinite(T).any() else 1.0
    sig_c = float(np.sqrt(2.0) * s_pos / (T0 * POSITION_COURSE_MIN_SPEED_M_PER_S))
    out = dataclasses.replace(gps, vel_n=np.stack([vn, ve, np.full(t.size, np.nan)], axis=1))
    return out, sig_c


def _heading_from_course(t, dt, dth, b_g, gps: GpsData, config, C_vb, roll, pitch, i_from,
                         agreement_rad: float = COG_AGREEMENT_RAD):
    """Heading (rad) at the rest period from the first reliable course; ``(nan, nan)`` if
    none. See the module docstring, step 4."""
    v = np.asarray(gps.vel_n, dtype=np.float64)
    sp = np.hypot(v[:, 0], v[:, 1])
    t_from = t[i_from - 1] if i_from > 0 else t[0] - dt[0]
    cand = np.nonzero((np.asarray(gps.t_s) > t_from) & (sp >= config.heading_speed_threshold_m_per_s)
                      & np.isfinite(sp))[0]
    if cand.size < REQUIRED_COG_FIXES:
        return np.nan, np.nan
    fix_idx = np.clip(np.searchsorted(t, np.asarray(gps.t_s)[cand]), 0, len(t) - 1)
    q0 = quat_from_euler(roll, pitch, 0.0)
    q_rel = _relative_attitude(q0, dth, b_g, dt, i_from, fix_idx.astype(np.int64))
    # yaw0 candidates: course minus the heading of the vehicle axis with yaw0 = 0
    y0 = np.empty(cand.size)
    for j in range(cand.size):
        u = dcm_from_quat(q_rel[j]) @ C_vb[0, :]
        cog = np.arctan2(v[cand[j], 1], v[cand[j], 0])
        y0[j] = wrap_pi(cog - np.arctan2(u[1], u[0]))
    for j in range(cand.size - REQUIRED_COG_FIXES + 1):
        seg = cand[j:j + REQUIRED_COG_FIXES]
        if np.any(np.diff(seg) != 1):
            continue
        ref = y0[j]
        d = np.array([wrap_pi(y0[j + k] - ref) for k in range(REQUIRED_COG_FIXES)])
        if np.all(np.abs(d) < agreement_rad):
            return float(wrap_pi(ref + d.mean())), float(gps.t_s[cand[j]])
    return np.nan, np.nan


#: Without a rest, the levelling's mean specific force is taken over this much of the start (s).
MOVING_LEVEL_S = 30.0

#: The heading from the course is checked against the acceleration-matching heading: beyond
#: this (and 3 sigma of the latter) the IMU is turned in the vehicle from the mounting given
#: (a board mounted backwards or on its side), the course does not give the IMU's heading
#: and the accelerations' is used (the mounting itself then comes from the data,
#: :func:`navcore.engine.prepare.mounting_residual`). Far above a car's side slip (a few deg)
#: and an aircraft's crab on the ground run.
MOUNT_YAW_CHECK_RAD = np.deg2rad(30.0)

#: Acceleration-matching heading: fixes per window, step between windows (fixes), and the
#: largest ratio of the fit's residual to the GNSS acceleration signal for a window to count.
ACCEL_MATCH_FIXES = 15
ACCEL_MATCH_STEP = 3
ACCEL_MATCH_STRIDES = (1, 2, 4, 8)
ACCEL_MATCH_MAX_RESIDUAL_RATIO = 0.35
#: Signal floor: the RMS of the GNSS second differences must exceed this (m) in a window.
ACCEL_MATCH_MIN_SIGNAL_M = 0.05


@njit(cache=True, nogil=True)
def _accel_second_differences(t, dt, dth, dv, b_g, q0, i0, g, t_fix, T):
    # For each fix time tj: the integral of the levelled acceleration (yaw 0 at sample i0)
    # against the triangle kernel T - |s - tj| over |s - tj| < T, i.e. the second difference
    # p(tj + T) - 2 p(tj) + p(tj - T) the IMU predicts (N, E); NaN where not covered.
    n_fix = t_fix.shape[0]
    out = np.full((n_fix, 2), np.nan)
    q = q0.copy()
    N = t.shape[0]
    an = np.empty((N - i0, 2))
    tm = np.empty(N - i0)
    for k in range(i0, N):
        phi = np.empty(3)
        for i in range(3):
            phi[i] = dth[k, i] - b_g[i] * dt[k]
        q_mid = quat_normalize(quat_mult(q, quat_from_rotvec(0.5 * phi)))
        C = dcm_from_quat(q_mid)
        for i in range(2):
            an[k - i0, i] = (C[i, 0] * dv[k, 0] + C[i, 1] * dv[k, 1] + C[i, 2] * dv[k, 2])
        tm[k - i0] = t[k] - 0.5 * dt[k]
        q = quat_normalize(quat_mult(q, quat_from_rotvec(phi)))
    if N - i0 < 2:
        return out
    j0 = 0
    for j in range(n_fix):
        a = t_fix[j] - T
        b = t_fix[j] + T
        if a < tm[0] or b > tm[tm.shape[0] - 1]:
            continue
        while j0 < tm.shape[0] and tm[j0] < a:
            j0 += 1
        s0 = 0.0
        s1 = 0.0
        k = j0
        while k < tm.shape[0] and tm[k] < b:
            w = T - abs(tm[k] - t_fix[j])
            s0 += w * an[k, 0]
            s1 += w * an[k, 1]
            k += 1
        out[j, 0] = s0
        out[j, 1] = s1
    return out


def _heading_from_acceleration(t, dt, dth, dv, b_g, gps: GpsData, roll, pitch, i_from, lat0, h0):
    """Heading (rad) at the rest period by acceleration matching (module docstring, step 4).

    Returns ``(yaw, time of the window's first fix, 1-sigma)``; NaNs when no window of
    :data:`ACCEL_MATCH_FIXES` uniformly spaced fixes after the rest period holds enough
    acceleration (residual / signal <= :data:`ACCEL_MATCH_MAX_RESIDUAL_RATIO`).
    """
    from navcore.ins.earth import meridian_radius, transverse_radius

    gt = np.asarray(gps.t_s, dtype=np.float64)
    lat = np.asarray(gps.lat_rad, dtype=np.float64)
    lon = np.asarray(gps.lon_rad, dtype=np.float64)
    ok = np.isfinite(lat) & np.isfinite(lon)
    t_rest = t[i_from - 1] if i_from > 0 else t[0] - dt[0]
    sel = np.flatnonzero(ok & (gt > t_rest))
    if sel.size < ACCEL_MATCH_FIXES + 2 or i_from >= len(t) - 2:
        return np.nan, np.nan, np.nan
    gt, lat, lon = gt[sel], lat[sel], lon[sel]
    rn = float(meridian_radius(lat0)) + h0
    re = (float(transverse_radius(lat0)) + h0) * np.cos(lat0)
    pn = np.stack([(lat - lat[0]) * rn, (lon - lon[0]) * re], axis=1)
    steps = np.diff(gt)
    T0 = float(median(steps))
    if not T0 > 0:
        return np.nan, np.nan, np.nan
    uni = np.abs(steps - T0) <= 0.02 * T0
    cum_bad = np.concatenate([[0], np.cumsum(~uni)])  # non-uniform steps before each fix
    q0 = quat_from_euler(roll, pitch, 0.0)
    g = float(normal_gravity(lat0, h0))
    # strides of 1, 2, 4, 8 fix intervals: the signal of a second difference grows with the
    # square of its baseline, its noise (sqrt(6) sigma of a white fix error) does not
    for stride in ACCEL_MATCH_STRIDES:
        T = stride * T0
        idx = np.arange(stride, pn.shape[0] - stride)
        if idx.size < ACCEL_MATCH_FIXES:
            break
        # uniform spacing over [idx - stride, idx + stride]
        idx = idx[cum_bad[idx + stride] - cum_bad[idx - stride] == 0]
        if idx.size < ACCEL_MATCH_FIXES:
            continue
        d2_gnss = pn[idx + stride] - 2.0 * pn[idx] + pn[idx - stride]
        tm = gt[idx]
        d2_imu = _accel_second_differences(np.ascontiguousarray(t), np.ascontiguousarray(dt), np.ascontiguousarray(dth),
                                           np.ascontiguousarray(dv), np.asarray(b_g, dtype=np.float64), q0,
                                           int(i_from), g, np.ascontiguousarray(tm), T)
        have = np.all(np.isfinite(d2_imu), axis=1)
        for w0 in range(0, idx.size - ACCEL_MATCH_FIXES + 1, ACCEL_MATCH_STEP):
            w = slice(w0, w0 + ACCEL_MATCH_FIXES)
            if not np.all(have[w]) or tm[w0 + ACCEL_MATCH_FIXES - 1] - tm[w0] > 1.5 * T0 * (ACCEL_MATCH_FIXES - 1):
                continue
            a = d2_imu[w]
            b = d2_gnss[w]
            sig = float(np.sqrt(np.mean(np.sum(b * b, axis=1))))
            if sig < ACCEL_MATCH_MIN_SIGNAL_M:
                continue
            # R(psi) a ~ b: psi = atan2(sum a x b, sum a . b)
            psi = float(np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]),
                                   np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])))
            c, s_ = np.cos(psi), np.sin(psi)
            ra = np.stack([c * a[:, 0] - s_ * a[:, 1], s_ * a[:, 0] + c * a[:, 1]], axis=1)
            res = float(np.sqrt(np.mean(np.sum((ra - b) ** 2, axis=1))))
            if res > ACCEL_MATCH_MAX_RESIDUAL_RATIO * sig:
                continue
            # the fit's angle sigma (residual over the signal, per independent difference)
            # and the gyro drift since the rest period (1 deg plus 0.01 deg/s: a consumer
            # gyro's bias left after the rest)
            n_ind = max(ACCEL_MATCH_FIXES / stride, 1.0)
            sig_fit = res / (sig * np.sqrt(n_ind))
            drift = np.deg2rad(1.0 + 0.01 * max(float(tm[w0] - t_rest), 0.0))
            return float(wrap_pi(psi)), float(tm[w0]), float(np.hypot(sig_fit, drift))
    return np.nan, np.nan, np.nan
    # second differences of the positions at interior fixes with uniform spacing
    uni = np.abs(steps - T) <= 0.02 * T
    mid = np.flatnonzero(uni[:-1] & uni[1:]) + 1
    if mid.size < ACCEL_MATCH_FIXES:
        return np.nan, np.nan, np.nan
    d2_gnss = pn[mid + 1] - 2.0 * pn[mid] + pn[mid - 1]
    q0 = quat_from_euler(roll, pitch, 0.0)
    g = float(normal_gravity(lat0, h0))
    d2_imu = _accel_second_differences(np.ascontiguousarray(t), np.ascontiguousarray(dt), np.ascontiguousarray(dth),
                                       np.ascontiguousarray(dv), np.asarray(b_g, dtype=np.float64), q0,
                                       int(i_from), g, np.ascontiguousarray(gt[mid]), T)
    have = np.all(np.isfinite(d2_imu), axis=1)
    tm = gt[mid]
    for w0 in range(0, mid.size - ACCEL_MATCH_FIXES + 1, ACCEL_MATCH_STEP):
        w = slice(w0, w0 + ACCEL_MATCH_FIXES)
        if not np.all(have[w]) or tm[w0 + ACCEL_MATCH_FIXES - 1] - tm[w0] > 1.5 * T * (ACCEL_MATCH_FIXES - 1):
            continue
        a = d2_imu[w]
        b = d2_gnss[w]
        sig = float(np.sqrt(np.mean(np.sum(b * b, axis=1))))
        if sig < ACCEL_MATCH_MIN_SIGNAL_M:
            continue
        # R(psi) a ~ b: psi = atan2(sum a x b, sum a . b)
        psi = float(np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]),
                               np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])))
        c, s = np.cos(psi), np.sin(psi)
        ra = np.stack([c * a[:, 0] - s * a[:, 1], s * a[:, 0] + c * a[:, 1]], axis=1)
        res = float(np.sqrt(np.mean(np.sum((ra - b) ** 2, axis=1))))
        if res > ACCEL_MATCH_MAX_RESIDUAL_RATIO * sig:
            continue
        # the fit's angle sigma (residual over the signal, per fix) and the gyro drift since
        # the rest period (1 deg plus 0.01 deg/s: a consumer gyro's bias left after the rest)
        sig_fit = res / (sig * np.sqrt(ACCEL_MATCH_FIXES))
        drift = np.deg2rad(1.0 + 0.01 * max(float(tm[w0] - t_rest), 0.0))
        return float(wrap_pi(psi)), float(tm[w0]), float(np.hypot(sig_fit, drift))
    return np.nan, np.nan, np.nan
