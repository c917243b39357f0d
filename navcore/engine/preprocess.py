"""The inputs of a run made ready: the deterministic calibration applied, the vehicle frame of
the mounting, the noise of a rest period, the platform and the GNSS velocity lag the data
show, IMU slices.
"""

from __future__ import annotations

import numpy as np

from navcore.arrays import median
from navcore.engine.nav_types import GpsData, ImuData, Mounting


def calibrate_increments(imu: ImuData, config) -> ImuData:
    """Compensate the deterministic errors of ``config`` (bias, scale, misalignment).

    ``x = (I + diag(scale_ppm 1e-6) + M)^-1 (x_meas - bias dt)`` per sample, for the gyro
    increments and the velocity increments (element-wise products, so that a sample's
    result does not depend on the window it is processed in).

    Returns
    -------
    ImuData
        New arrays (the input is not modified).
    """
    dt = np.asarray(imu.dt_s, dtype=np.float64)
    out = []
    for inc, bias, scale, mis in (
        (imu.dtheta_b, config.gyro_bias_rad_per_s, config.gyro_scale_ppm, config.gyro_misalignment_rad),
        (imu.dv_b, config.accel_bias_m_per_s2, config.accel_scale_ppm, config.accel_misalignment_rad),
    ):
        x = np.asarray(inc, dtype=np.float64) - bias[None, :] * dt[:, None]
        Mx = np.eye(3) + np.diag(scale * 1e-6) + mis
        if not np.array_equal(Mx, np.eye(3)):
            A = np.linalg.inv(Mx)
            x = x[:, 0:1] * A[:, 0] + x[:, 1:2] * A[:, 1] + x[:, 2:3] * A[:, 2]
        out.append(np.ascontiguousarray(x))
    return ImuData(t_s=np.asarray(imu.t_s, dtype=np.float64), dtheta_b=out[0], dv_b=out[1], dt_s=dt)


def vehicle_mounting(config, mounting: Mounting) -> tuple[np.ndarray, np.ndarray]:
    """``(C_vb, lever_arm)`` in force: the config's ``[mounting]`` keys where set, else the
    recording's metadata (``mounting``)."""
    C_vb = config.C_vb() if np.any(config.imu_rotation_deg != 0.0) else np.asarray(mounting.C_vb, dtype=np.float64)
    lever = (np.array(config.lever_arm_m, dtype=np.float64) if np.any(config.lever_arm_m != 0.0)
             else np.asarray(mounting.lever_arm_b, dtype=np.float64))
    return np.ascontiguousarray(C_vb, dtype=np.float64), lever


def to_vehicle(imu_c: ImuData, C_vb: np.ndarray) -> ImuData:
    """Calibrated increments turned into the vehicle frame, ``x_v = C_vb x_b``.

    The navigation runs in the vehicle frame: the state's attitude is the vehicle's (its
    roll, pitch and heading, not the sensor case's), the lever arm is given in vehicle axes
    (forward, right, down) and the non-holonomic constraint holds along its axes. The
    deterministic calibration is applied before, in the sensor's own axes.
    """
    C = np.asarray(C_vb, dtype=np.float64)
    if np.array_equal(C, np.eye(3)):
        return imu_c
    rot = [np.ascontiguousarray(x[:, 0:1] * C[:, 0] + x[:, 1:2] * C[:, 1] + x[:, 2:3] * C[:, 2])
           for x in (np.asarray(imu_c.dtheta_b), np.asarray(imu_c.dv_b))]
    return ImuData(t_s=imu_c.t_s, dtheta_b=rot[0], dv_b=rot[1], dt_s=imu_c.dt_s)


def vehicle_config(config, C_vb: np.ndarray):
    """``config`` with its per-axis noise terms turned into the vehicle axes (the variance of
    axis i is ``sum_j C_ij^2 s_j^2``) and no mounting rotation left (the increments are
    turned by :func:`to_vehicle`)."""
    import dataclasses

    from navcore.filters.config import _NOISE_KEYS

    C = np.asarray(C_vb, dtype=np.float64)
    if np.array_equal(C, np.eye(3)):
        return config
    C2 = C * C
    kw = {k: np.sqrt(C2 @ (np.asarray(getattr(config, k), dtype=np.float64) ** 2)) for k in _NOISE_KEYS}
    return dataclasses.replace(config, imu_rotation_deg=np.zeros(3), **kw)


#: Floors of the white noise measured at rest (rad/sqrt(s), m/s/sqrt(s)): below them the
#: scatter is the sensor's quantization, not noise a moving vehicle will show.
REST_NOISE_MIN = (0.1 * np.pi / 180.0 / 60.0, 0.02 / 60.0)


def rest_noise(imu: ImuData, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray] | None:
    """White-noise densities (gyro rad/sqrt(s), accel m/s/sqrt(s)) per axis from the
    scatter of the increments over a rest period ``[t0, t1]``: the standard deviation of the
    first differences of the rate samples over sqrt(2), times the square root of the sample
    period (for a white process the Allan deviation at one sample; [IEEE Std 952-1997] annex
    C). Differencing removes the bias and what moves slowly at "rest" (a hand holding the
    device); vibration stays in, which is the safe side for the filter. None when fewer than
    50 samples."""
    t = np.asarray(imu.t_s)
    i0, i1 = int(np.searchsorted(t, t0)), int(np.searchsorted(t, t1, side="right"))
    if i1 - i0 < 50:
        return None
    dt = np.asarray(imu.dt_s)[i0:i1]
    out = []
    for x, floor in ((np.asarray(imu.dtheta_b)[i0:i1], REST_NOISE_MIN[0]),
                     (np.asarray(imu.dv_b)[i0:i1], REST_NOISE_MIN[1])):
        # the first differences of the rate samples: a white process's variance doubled, a
        # slow motion at rest (a hand holding the device) left out. An absurd sample (1e300)
        # overflows to inf here without a warning on the terminal: the configuration built
        # from it then refuses the non-finite density
        with np.errstate(over="ignore", invalid="ignore"):
            rate = x / dt[:, None]
            d = np.diff(rate, axis=0)
            out.append(np.maximum(d.std(axis=0) / np.sqrt(2.0) * np.sqrt(median(dt)), floor))
    return out[0], out[1]


#: rest_mean_scatter: length of a batch (s) and the fewest batches it uses.
REST_BATCH_S = 1.0
REST_MIN_BATCHES = 3


def rest_mean_scatter(imu: ImuData, t0: float, t1: float,
                      batch_s: float = REST_BATCH_S) -> tuple[np.ndarray, np.ndarray] | None:
    """Standard error (gyro rad/s, accel m/s^2, per axis) of the mean rate and specific force
    over a rest period ``[t0, t1]`` by the method of batch means: the period cut into
    ``m`` batches of ``batch_s``, the scatter of the batch means over ``sqrt(m)``. For a
    white process it equals the white-noise error of the mean; a device held in a hand, or on
    an idling engine, moves slowly at "rest", and its batch means show how far the rest
    period's mean (the gyro bias and the levelling) can be off, which the white-noise formula
    does not (batch means for the variance of a mean of a correlated series: Law & Kelton,
    *Simulation Modeling and Analysis*, ch. 9). None with fewer than
    :data:`REST_MIN_BATCHES` batches."""
    t = np.asarray(imu.t_s)
    i0, i1 = int(np.searchsorted(t, t0)), int(np.searchsorted(t, t1, side="right"))
    dt = np.asarray(imu.dt_s)[i0:i1]
    if i1 - i0 < 10 or not np.all(dt > 0.0):
        return None
    n = max(int(round(batch_s / median(dt))), 1)
    m = (i1 - i0) // n
    if m < REST_MIN_BATCHES:
        return None
    out = []
    for x in (np.asarray(imu.dtheta_b)[i0:i1], np.asarray(imu.dv_b)[i0:i1]):
        with np.errstate(over="ignore", invalid="ignore"):
            xs = x[: m * n].reshape(m, n, 3).sum(axis=1)
            ts = dt[: m * n].reshape(m, n).sum(axis=1)
            means = xs / ts[:, None]
            out.append(means.std(axis=0, ddof=1) / np.sqrt(m))
    if not (np.all(np.isfinite(out[0])) and np.all(np.isfinite(out[1]))):
        return None
    return out[0], out[1]


#: detect_platform: sustained GNSS speeds (m/s, 90th percentile of the moving fixes) below
#: which the platform walks, and the climb (m over 10 s) or speed above which it flies.
PEDESTRIAN_SPEED_P90_M_PER_S = 2.5
AIRCRAFT_CLIMB_10S_M = 30.0
AIRCRAFT_SPEED_M_PER_S = 70.0


def detect_platform(gps: GpsData | None) -> str:
    """The platform the GNSS track shows: ``"aircraft"`` (a climb of more than
    :data:`AIRCRAFT_CLIMB_10S_M` within 10 s, or a speed above :data:`AIRCRAFT_SPEED_M_PER_S`),
    ``"pedestrian"`` (moving, with 90 % of the moving fixes below
    :data:`PEDESTRIAN_SPEED_P90_M_PER_S` and none above twice that), ``"car"`` otherwise
    (also with no or too few fixes). Speeds are the fixes' own velocity where given, else
    position differences."""
    if gps is None or len(gps.t_s) < 10:
        return "car"
    t = np.asarray(gps.t_s, dtype=np.float64)
    lat = np.asarray(gps.lat_rad, dtype=np.float64)
    lon = np.asarray(gps.lon_rad, dtype=np.float64)
    h = np.asarray(gps.height_m, dtype=np.float64)
    ok = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(h)
    t, lat, lon, h = t[ok], lat[ok], lon[ok], h[ok]
    if t.size < 10:
        return "car"
    r = 6.371e6
    dn = np.diff(lat) * r
    de = np.diff(lon) * r * np.cos(lat[1:])
    dt = np.maximum(np.diff(t), 1e-3)
    sp = np.hypot(dn, de) / dt
    j = np.searchsorted(t, t + 10.0)
    climb = np.max(np.abs(h[np.clip(j, 0, t.size - 1)] - h)) if t.size else 0.0
    if climb > AIRCRAFT_CLIMB_10S_M or np.any((sp > AIRCRAFT_SPEED_M_PER_S) & (dt < 5.0)):
        return "aircraft"
    moving = sp[sp > 0.5]
    if moving.size >= 10 and np.sort(moving)[int(0.9 * (moving.size - 1))] < PEDESTRIAN_SPEED_P90_M_PER_S \
            and np.max(moving) < 2.0 * PEDESTRIAN_SPEED_P90_M_PER_S:
        return "pedestrian"
    return "car"


#: gnss_velocity_lag: lags searched (s); the least relative gain of the best lag's residual
#: over the residual at zero, and the least F statistic of that gain, for the lag to count.
VEL_LAG_SEARCH_S = 0.5
VEL_LAG_MIN_GAIN = 0.02
#: F(1, n) at 99 %: the best lag's sum of squares against zero's, one parameter fitted.
VEL_LAG_MIN_F = 6.63


def gnss_velocity_lag(gps: GpsData | None) -> tuple[float, dict]:
    """Latency (s) of the receiver's velocity behind its positions, from the fixes alone.

    A receiver's velocity (Doppler, often filtered) can refer to an earlier instant than its
    position: ``v_gnss(t) = v(t - L)``. The position differences of consecutive fixes give
    the velocity at the midpoints of the fix intervals; the lag ``L`` in
    ``[-VEL_LAG_SEARCH_S, VEL_LAG_SEARCH_S]`` (5 ms steps, parabolic refinement) that
    minimizes the RMS of ``v_gnss(t_j) - v_pd(t_j - L)`` over the moving fixes is the
    estimate. Only fixes whose neighbourhood (the search range and one fix interval either
    side) holds no gap are used: a midpoint velocity is not interpolated across an outage.
    0 when the fixes carry no velocity, are fewer than 30 moving ones, or the best lag's
    gain over zero is not significant: the F statistic ``n (c0^2 - c^2) / c^2`` of the mean
    squares at zero (``c0^2``) and at the best lag (``c^2``) over ``n`` fixes below
    :data:`VEL_LAG_MIN_F` (F(1, n) at 99 %), or the RMS lower by less than
    :data:`VEL_LAG_MIN_GAIN`. (A fixed 10 % gain decided by chance on the walk kit: 12 % with
    every fix, 9 % with its outages withheld, while F is 30 and 13; the UAV's best lag,
    -17 ms, has F 1.9.) Returns ``(lag, details)``.
    """
    info = {"lag_s": 0.0, "used": 0}
    if gps is None or len(gps.t_s) < 32:
        return 0.0, info
    t = np.asarray(gps.t_s, dtype=np.float64)
    lat = np.asarray(gps.lat_rad, dtype=np.float64)
    lon = np.asarray(gps.lon_rad, dtype=np.float64)
    v = np.asarray(gps.vel_n, dtype=np.float64)[:, :2]
    ok = np.isfinite(lat) & np.isfinite(lon)
    t, lat, lon, v = t[ok], lat[ok], lon[ok], v[ok]
    if t.size < 32:
        return 0.0, info
    r = 6.371e6
    dt = np.diff(t)
    T = float(median(dt))
    good = np.abs(dt - T) <= 0.05 * T
    vm = np.stack([np.diff(lat) * r, np.diff(lon) * r * np.cos(lat[1:])], axis=1) / dt[:, None]
    tm = 0.5 * (t[1:] + t[:-1])
    # no gap (an interval off the regular one) within the search range and one interval of a fix
    tb = tm[~good]
    reach = VEL_LAG_SEARCH_S + T
    clear = np.searchsorted(tb, t + reach, side="right") - np.searchsorted(tb, t - reach, side="left") == 0
    tm, vm = tm[good], vm[good]
    moving = np.all(np.isfinite(v), axis=1) & (np.hypot(v[:, 0], v[:, 1]) > 0.5)
    idx = np.flatnonzero(moving & clear & (t > tm[0] + VEL_LAG_SEARCH_S) & (t < tm[-1] - VEL_LAG_SEARCH_S)) \
        if tm.size else []
    if len(idx) < 30:
        return 0.0, info
    lags = np.arange(-VEL_LAG_SEARCH_S, VEL_LAG_SEARCH_S + 1e-9, 0.005)
    # the midpoint velocities interpolated at t - L, only between adjacent good intervals
    cost = np.empty(lags.size)
    for i, L in enumerate(lags):
        tt = t[idx] - L
        e0 = np.interp(tt, tm, vm[:, 0]) - v[idx, 0]
        e1 = np.interp(tt, tm, vm[:, 1]) - v[idx, 1]
        cost[i] = np.sqrt(np.mean(e0 * e0 + e1 * e1))
    j = int(np.argmin(cost))
    L = float(lags[j])
    if 0 < j < lags.size - 1:
        c0, c1, c2 = cost[j - 1], cost[j], cost[j + 1]
        den = c0 - 2.0 * c1 + c2
        if den > 0:
            L += 0.005 * 0.5 * (c0 - c2) / den
    c_zero = float(cost[int(np.argmin(np.abs(lags)))])
    c_best = float(cost[j])
    f_stat = float(len(idx) * (c_zero**2 - c_best**2) / c_best**2) if c_best > 0 else float("inf")
    info = {"lag_s": 0.0, "best_lag_s": L, "rms_at_best_m_per_s": c_best, "rms_at_zero_m_per_s": c_zero,
            "used": int(len(idx)), "f_statistic": f_stat}
    if c_zero <= 0 or (c_zero - c_best) / c_zero < VEL_LAG_MIN_GAIN or f_stat < VEL_LAG_MIN_F:
        return 0.0, info
    info["lag_s"] = L
    return L, info


def slice_imu(imu: ImuData, a: int, b: int) -> ImuData:
    """Samples ``[a, b)`` of ``imu`` (views)."""
    return ImuData(t_s=imu.t_s[a:b], dtheta_b=imu.dtheta_b[a:b], dv_b=imu.dv_b[a:b], dt_s=imu.dt_s[a:b])


def concat_imu(parts) -> ImuData:
    """The samples of several ImuData one after the other."""
    parts = [p for p in parts if p is not None and len(p.t_s)]
    if len(parts) == 1:
        return parts[0]
    if not parts:
        z = np.zeros(0)
        return ImuData(t_s=z, dtheta_b=np.zeros((0, 3)), dv_b=np.zeros((0, 3)), dt_s=z.copy())
    return ImuData(t_s=np.concatenate([p.t_s for p in parts]),
                   dtheta_b=np.concatenate([p.dtheta_b for p in parts]),
                   dv_b=np.concatenate([p.dv_b for p in parts]),
                   dt_s=np.concatenate([p.dt_s for p in parts]))


def head_length(imu: ImuData, seconds: float) -> int:
    """Number of samples of ``imu`` within ``seconds`` of its start (at least 2)."""
    t = np.asarray(imu.t_s)
    if t.shape[0] == 0:
        return 0
    t_start = t[0] - float(imu.dt_s[0])
    return int(min(max(np.searchsorted(t, t_start + seconds, side="right"), 2), t.shape[0]))


def _check_inputs(imu: ImuData, gps: GpsData | None, min_samples: int = 2) -> None:
    n = len(imu.t_s)
    if n < min_samples:
        raise ValueError("need at least 2 IMU samples")
    for name, a, shape in (("dtheta_b", imu.dtheta_b, (n, 3)), ("dv_b", imu.dv_b, (n, 3)), ("dt_s", imu.dt_s, (n,))):
        a = np.asarray(a)
        if a.shape != shape:
            raise ValueError(f"ImuData.{name} has shape {a.shape}, expected {shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"ImuData.{name} contains non-finite values")
    if np.any(np.asarray(imu.dt_s) <= 0.0):
        raise ValueError("ImuData.dt_s must be > 0")
    if np.any(np.diff(imu.t_s) <= 0.0):
        raise ValueError("ImuData.t_s must be strictly increasing")
    if gps is not None and len(gps.t_s) > 1 and np.any(np.diff(gps.t_s) < 0.0):
        raise ValueError("GpsData.t_s must be non-decreasing")


__all__ = [
    "calibrate_increments",
]
