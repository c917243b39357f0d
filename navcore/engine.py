"""The processing engine: one recording's IMU and GPS through a variant.

:func:`run_variant` runs one of :data:`navcore.nav_types.VARIANTS`; :func:`run_variants`
runs several sharing the preparation (calibration, mounting, alignment, rest detection);
:class:`StreamRun` does the same window by window, so that a recording of any duration is
processed in bounded memory (the pipeline feeds it the IMU chunk by chunk).
Preparation:

1. Calibration from the config compensated before mechanization,
   ``omega = (I + diag(scale 1e-6) + M)^-1 (omega_meas - bias)`` (same for the
   accelerometers), the inverse of the error model of :mod:`navcore.imu_profiles`.
2. Mounting: the config's ``[mounting]`` values override the recording's ``Mounting``
   when they are non-zero.
3. Static-start alignment (:func:`navcore.alignment.align`) on the head of the recording
   (:data:`ALIGN_HEAD_S`): biases, roll, pitch, heading (given, or from the first reliable
   GPS course once moving), start position (first fix).
4. Rest detection per IMU sample for ZUPTs (:class:`RestDetector`: quiet windows of
   ``static_detect_window_s`` whose means equal those of the previous window; the kernel
   also requires a slow fix, or a slow INS when no fix).

The paper's variants run in :func:`navcore.parallel_kf.run_window`, whose whole state is
carried from window to window (:func:`navcore.parallel_kf.initial_state`): processing in
windows gives exactly the result of one pass. ``ekf15`` and ``smoother`` are dispatched to
:mod:`navcore.ekf15` / :mod:`navcore.smoother` once the whole recording has been fed (the
smoother needs the whole forward pass).
"""

from __future__ import annotations

import numpy as np

from navcore.arrays import median
from navcore.alignment import align, rest_window_samples, window_gps_slow, window_rest_stats
from navcore.earth import normal_gravity
from navcore.kalman import chi2_thresholds
from navcore.nav_types import (
    VARIANTS,
    Event,
    FilterLog,
    GpsData,
    ImuData,
    Innovations,
    Mounting,
    NavSolution,
    VariantResult,
    MODE_NAMES,
)
from navcore import parallel_kf as pk
from navcore.rotations import euler_from_quat_batch, quat_from_euler

__all__ = ["prepare", "run_variant", "run_variants", "Prepared", "StreamRun", "RestDetector",
           "calibrate_increments", "gyro_bias_sigma", "concat_results", "ALIGN_HEAD_S",
           "INITIAL_TILT_SIGMA_RAD", "INITIAL_VEL_SIGMA_M_PER_S", "UNKNOWN_GYRO_BIAS_SIGMA_RAD_PER_S"]

#: 1-sigma of the leveled tilt: a horizontal accelerometer bias of ~2 mg is indistinguishable
#: from tilt at rest (2e-3 rad).
INITIAL_TILT_SIGMA_RAD = 2.0e-3
#: 1-sigma of the initial velocity error at rest (m/s).
INITIAL_VEL_SIGMA_M_PER_S = 0.1
#: 1-sigma of the gyro bias when no rest period gave an estimate (0.03 deg/s).
UNKNOWN_GYRO_BIAS_SIGMA_RAD_PER_S = 5.0e-4
#: Smallest 1-sigma of the residual gyro bias after the static estimate (rad/s).
GYRO_BIAS_SIGMA_FLOOR_RAD_PER_S = 2.0e-6
#: Smallest initial gyro-bias sigma of the full-state EKF (20 deg/h): its bias states also
#: absorb the horizontal Earth rate when the heading was unknown at rest.
EKF_GYRO_BIAS_SIGMA_MIN_RAD_PER_S = 20.0 * np.pi / 180.0 / 3600.0
#: Heads of the recording the alignment looks at (s from the first sample): the first in
#: which a heading is found (or given) is used, else the longest. The initial rest period
#: and the first reliable GPS course lie in the first minutes of a drive; bounding the head
#: keeps the alignment independent of the recording's length (and lets it run before the
#: rest of the recording has been read).
ALIGN_HEAD_S = (600.0, 1800.0)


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

    from navcore.filter_config import _NOISE_KEYS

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


#: gnss_velocity_lag: lags searched (s), and the least relative gain of the best lag's
#: residual over the residual at zero for the lag to count.
VEL_LAG_SEARCH_S = 0.5
VEL_LAG_MIN_GAIN = 0.1


def gnss_velocity_lag(gps: GpsData | None) -> tuple[float, dict]:
    """Latency (s) of the receiver's velocity behind its positions, from the fixes alone.

    A receiver's velocity (Doppler, often filtered) can refer to an earlier instant than its
    position: ``v_gnss(t) = v(t - L)``. The position differences of consecutive fixes give
    the velocity at the midpoints of the fix intervals; the lag ``L`` in
    ``[-VEL_LAG_SEARCH_S, VEL_LAG_SEARCH_S]`` (5 ms steps, parabolic refinement) that
    minimizes the RMS of ``v_gnss(t_j) - v_pd(t_j - L)`` over the moving fixes is the
    estimate. 0 when the fixes carry no velocity, are fewer than 30 moving ones, or the best
    lag improves the RMS at zero by less than :data:`VEL_LAG_MIN_GAIN`. Returns
    ``(lag, details)``.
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
    tm, vm = tm[good], vm[good]
    moving = np.all(np.isfinite(v), axis=1) & (np.hypot(v[:, 0], v[:, 1]) > 0.5)
    idx = np.flatnonzero(moving & (t > tm[0] + VEL_LAG_SEARCH_S) & (t < tm[-1] - VEL_LAG_SEARCH_S)) if tm.size else []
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
    info = {"lag_s": 0.0, "best_lag_s": L, "rms_at_best_m_per_s": float(cost[j]), "rms_at_zero_m_per_s": c_zero,
            "used": int(len(idx))}
    if c_zero <= 0 or (c_zero - cost[j]) / c_zero < VEL_LAG_MIN_GAIN:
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


class Prepared:
    """Everything the variants share (see the module docstring). Attributes: ``imu``
    (calibrated ImuData: the whole recording for :func:`prepare`, the alignment head for a
    :class:`StreamRun`), ``gps``, ``config``, ``C_vb``, ``lever_arm_b``, ``alignment``
    (dict), ``events`` (alignment and heading events), ``rest_flag`` (N,) bool (None in a
    StreamRun), ``initial`` (dict for the filters: lat, lon, h, v_n, q_nb, roll, pitch, yaw,
    biases, heading_known, heading_sigma_rad), ``dt0`` (nominal sample period, s)."""

    def __init__(self, imu, gps, config, C_vb, lever_arm_b, alignment, events, rest_flag, initial,
                 dt0=None):
        self.imu = imu
        self.gps = gps
        self.config = config
        self.C_vb = C_vb
        self.lever_arm_b = lever_arm_b
        self.alignment = alignment
        self.events = events
        self.rest_flag = rest_flag
        self.initial = initial
        self.time_offset_s = 0.0
        self.mounting_residual = None
        self.dt0 = median(imu.dt_s) if dt0 is None else float(dt0)
        self._gps_arrays = None

    @property
    def mounting(self) -> Mounting:
        return Mounting(C_vb=self.C_vb, lever_arm_b=self.lever_arm_b)


def _gps_until(gps: GpsData | None, t_end: float) -> GpsData | None:
    if gps is None or len(gps.t_s) == 0:
        return gps
    m = int(np.searchsorted(np.asarray(gps.t_s), t_end, side="right"))
    if m == len(gps.t_s):
        return gps
    return GpsData(t_s=gps.t_s[:m], lat_rad=gps.lat_rad[:m], lon_rad=gps.lon_rad[:m], height_m=gps.height_m[:m],
                   vel_n=gps.vel_n[:m], sigma_pos_ned_m=gps.sigma_pos_ned_m[:m],
                   sigma_vel_ned_m_per_s=gps.sigma_vel_ned_m_per_s[:m])


#: Time offset estimation: passes at most, the correction below which it stops (s), and
#: the largest 1-sigma (s) of an offset that is applied (navcore.timing).
TIME_OFFSET_PASSES = 3
TIME_OFFSET_TOL_S = 0.003
TIME_OFFSET_MAX_SIGMA_S = 0.05
#: 1-sigma (s) of the IMU-to-GNSS offsets loggers have (a few hundred ms is common): the
#: prior the estimate is shrunk toward zero with (the minimum-mean-square-error estimate
#: ``est p^2 / (p^2 + sigma^2)`` of a zero-mean Gaussian offset of sigma ``p`` measured with
#: sigma ``sigma``)
TIME_OFFSET_PRIOR_SIGMA_S = 0.1


def scale_gps_sigmas(gps: GpsData | None, config, factor: float | None = None) -> GpsData | None:
    """``gps`` with its position sigmas times ``factor`` (default ``config.gps_sigma_scale``);
    fixes without a sigma get ``config.gps_pos_sigma_m`` times the factor."""
    f = float(config.gps_sigma_scale if factor is None else factor)
    if gps is None or f == 1.0:
        return gps
    sp = np.asarray(gps.sigma_pos_ned_m, dtype=np.float64)
    sp = np.where(np.isfinite(sp), sp, np.asarray(config.gps_pos_sigma_m)[None, :]) * f
    return GpsData(t_s=gps.t_s, lat_rad=gps.lat_rad, lon_rad=gps.lon_rad, height_m=gps.height_m, vel_n=gps.vel_n,
                   sigma_pos_ned_m=sp, sigma_vel_ned_m_per_s=gps.sigma_vel_ned_m_per_s)


def run_prepared_with(name: str, prep: Prepared, *, config=None, gps: GpsData | None = None) -> VariantResult:
    """``ekf15`` or ``smoother`` over a prepared recording with another configuration's noise
    terms (``config``, same alignment) and/or other fixes (``gps``, e.g. some withheld):
    what :mod:`pipeline.tune` varies. The prepared object is not changed."""
    cfg = prep.config if config is None else config
    g = prep.gps if gps is None else gps
    if cfg.gps_sigma_scale != prep.config.gps_sigma_scale:
        g = scale_gps_sigmas(g, prep.config, cfg.gps_sigma_scale / prep.config.gps_sigma_scale)
    p2 = Prepared(prep.imu, g, cfg, prep.C_vb, prep.lever_arm_b, prep.alignment, prep.events, prep.rest_flag,
                  prep.initial, dt0=prep.dt0)
    return _run_buffered(name, p2)


def shift_imu(imu: ImuData, offset_s: float) -> ImuData:
    """``imu`` with ``offset_s`` added to its sample times (the IMU-to-GNSS time offset)."""
    if offset_s == 0.0:
        return imu
    return ImuData(t_s=np.asarray(imu.t_s, dtype=np.float64) + offset_s, dtheta_b=imu.dtheta_b, dv_b=imu.dv_b,
                   dt_s=imu.dt_s)


def time_offset_to_apply(est: float, sigma: float, at_search_edge: bool = False) -> float:
    """The IMU time offset (s) to apply for an estimate ``est`` of 1-sigma ``sigma``: the
    estimate shrunk toward zero by :data:`TIME_OFFSET_PRIOR_SIGMA_S` (minimum mean square
    error), or 0 when ``sigma`` is above :data:`TIME_OFFSET_MAX_SIGMA_S` (not determined),
    the estimate lies at the edge of the search, or the shrunk value is below
    :data:`TIME_OFFSET_TOL_S`."""
    if not (np.isfinite(est) and np.isfinite(sigma)) or sigma > TIME_OFFSET_MAX_SIGMA_S or at_search_edge:
        return 0.0
    p2 = TIME_OFFSET_PRIOR_SIGMA_S**2
    off = float(est) * p2 / (p2 + sigma**2)
    return off if abs(off) >= TIME_OFFSET_TOL_S else 0.0


def _setup(head_c: ImuData, gps: GpsData | None, config, mounting: Mounting, initial: dict | None) -> Prepared:
    """:func:`_setup_once` with the IMU-to-GNSS time offset: ``config.imu_time_offset_s``
    when set, else (``config.estimate_time_offset``) the offset a first ``ekf15`` pass over
    the head shows (:func:`navcore.timing.imu_time_offset`). The samples are shifted by it
    (``Prepared.time_offset_s``; every later window too)."""
    off = float(config.imu_time_offset_s)
    info = None
    if off == 0.0 and config.estimate_time_offset and gps is not None and len(gps.t_s) >= 30:
        # the first pass's attitude carries the offset's error: estimate again on the
        # shifted samples until the correction is below TIME_OFFSET_TOL_S
        est = 0.0
        for _ in range(TIME_OFFSET_PASSES):
            prep0 = _setup_once(shift_imu(head_c, est), gps, config, mounting, initial)
            d, info = _estimate_time_offset(prep0)
            if not np.isfinite(info.get("estimate_s", np.nan)):
                break
            est += float(info["estimate_s"])
            if abs(float(info["estimate_s"])) < TIME_OFFSET_TOL_S:
                break
        info = dict(info, estimate_s=est, passes=_ + 1)
        off = time_offset_to_apply(est, float(info.get("sigma_s", np.nan)), bool(info.get("at_search_edge", True)))
        info["applied"] = off != 0.0
        info["applied_s"] = off
    C_res, m_info = None, None
    if config.estimate_mounting and gps is not None and len(gps.t_s) >= 30:
        # the first pass's heading comes from the course through the mounting in force, so
        # it carries part of the residual: estimate again in the corrected frame
        total = np.eye(3)
        for n_pass in range(MOUNT_PASSES):
            prep0 = _setup_once(shift_imu(to_vehicle(head_c, total), off), gps, config, mounting, initial)
            if prep0.alignment.get("platform") != "car":
                break
            run = _first_pass(prep0)
            if run is None:
                break
            C_step, info_step = mounting_residual(run, prep0.imu)
            m_info = info_step if m_info is None else dict(info_step, applied=m_info["applied"] or info_step["applied"])
            if C_step is None:
                break
            total = C_step @ total
        if m_info is not None and not np.array_equal(total, np.eye(3)):
            C_res = total
            u = total[0]  # the vehicle's forward axis in the IMU's processing frame
            m_info.update(applied=True, passes=n_pass + 1, yaw_deg=float(np.degrees(np.arctan2(u[1], u[0]))),
                          pitch_deg=float(np.degrees(np.arctan2(-u[2], np.hypot(u[0], u[1])))))
    if C_res is not None:
        head_c = to_vehicle(head_c, C_res)
    prep = _setup_once(shift_imu(head_c, off), gps, config, mounting, initial)
    prep.time_offset_s = off
    prep.mounting_residual = C_res
    if m_info is not None:
        prep.alignment["mounting_residual"] = m_info
        prep.events.append(Event(
            t_s=float(head_c.t_s[0]), kind="mounting",
            message=(f"residual mounting yaw {m_info['yaw_deg']:+.2f} deg, pitch {m_info['pitch_deg']:+.2f} deg "
                     f"from {m_info['seconds']:.0f} s of straight driving: applied" if m_info["applied"] else
                     f"residual mounting: none applied ({m_info['seconds']:.0f} s of straight driving"
                     + (f", yaw {m_info['yaw_deg']:+.2f} deg, pitch {m_info['pitch_deg']:+.2f} deg)"
                        if "yaw_deg" in m_info else ")"))))
    prep.alignment["imu_time_offset_s"] = off
    if info is not None:
        prep.alignment["imu_time_offset"] = info
        est = info.get("estimate_s", float("nan"))
        msg = (f"IMU time offset {off * 1e3:+.1f} ms applied (estimate {est * 1e3:+.1f} +- "
               f"{info['sigma_s'] * 1e3:.1f} ms by acceleration consistency over {info['fixes']} fixes: "
               f"residual {info['residual_at_zero_m']:.3f} -> {info['residual_m']:.3f} m)" if info["applied"]
               else f"IMU time offset: none applied (estimate {est * 1e3:+.1f} ms, not significant)"
               if np.isfinite(est) else "IMU time offset: not observable (too few fixes or no dynamics)")
        prep.events.append(Event(t_s=float(head_c.t_s[0]), kind="time_offset", message=msg))
    elif off != 0.0:
        prep.events.append(Event(t_s=float(head_c.t_s[0]), kind="time_offset",
                                 message=f"IMU time offset {off * 1e3:+.1f} ms (configuration)"))
    return prep


def _first_pass(prep0: Prepared):
    """An ``ekf15`` pass over the prepared head (for the time offset and the mounting), or
    None when it cannot run."""
    from navcore.ekf15 import run_ekf15_full

    init = dict(prep0.initial)
    sig = dict(init.get("sigmas", {}) or {})
    sig.setdefault("gyro_bias_rad_per_s", np.maximum(gyro_bias_sigma(prep0), EKF_GYRO_BIAS_SIGMA_MIN_RAD_PER_S))
    init["sigmas"] = sig
    try:
        return run_ekf15_full(prep0.imu, prep0.gps, prep0.config, prep0.mounting, init,
                              use_constraints=prep0.alignment.get("platform", "car") == "car")
    except (ValueError, ZeroDivisionError):
        return None


#: Mounting residual (car): slowest speed (m/s) and largest yaw rate (rad/s) of the samples
#: used, least time of them (s), and the smallest residual angle applied (rad).
MOUNT_MIN_SPEED_M_PER_S = 5.0
MOUNT_MAX_YAW_RATE_RAD_PER_S = np.deg2rad(3.0)
MOUNT_MIN_TIME_S = 20.0
MOUNT_MIN_ANGLE_RAD = np.deg2rad(0.1)
MOUNT_PASSES = 3


def mounting_residual(run, imu: ImuData) -> tuple[np.ndarray | None, dict]:
    """The rotation ``C_res`` (3, 3) from the processing frame to the frame in which a car's
    velocity is along x (the non-holonomic constraint's frame), from a filter pass: the mean
    direction ``u`` of the body-frame velocity ``C_bn v_n`` while driving straight
    (speed above :data:`MOUNT_MIN_SPEED_M_PER_S`, yaw rate below
    :data:`MOUNT_MAX_YAW_RATE_RAD_PER_S`) is the vehicle's forward axis; its yaw
    ``atan2(u_y, u_x)`` and pitch ``atan2(-u_z, |u_xy|)`` are the residual mounting angles
    (roll does not move the velocity and stays). None when fewer than
    :data:`MOUNT_MIN_TIME_S` of such driving or both angles below
    :data:`MOUNT_MIN_ANGLE_RAD`."""
    from navcore.rotations import dcm_from_quat_batch

    info = {"applied": False, "seconds": 0.0}
    nav = run.nav
    v = np.asarray(nav.vel_n)[1:]
    q = np.asarray(nav.q_nb)[1:]
    dt = np.asarray(imu.dt_s)
    wz = np.asarray(imu.dtheta_b)[:, 2] / dt
    sp = np.hypot(v[:, 0], v[:, 1])
    use = (sp > MOUNT_MIN_SPEED_M_PER_S) & (np.abs(wz) < MOUNT_MAX_YAW_RATE_RAD_PER_S)
    info["seconds"] = float(dt[use].sum())
    if info["seconds"] < MOUNT_MIN_TIME_S:
        return None, info
    C = dcm_from_quat_batch(q[use])
    vb = np.einsum("nji,nj->ni", C, v[use])  # C_bn v_n = C_nb^T v_n
    u = (vb / np.linalg.norm(vb, axis=1)[:, None] * dt[use, None]).sum(axis=0)
    u /= np.linalg.norm(u)
    yaw = float(np.arctan2(u[1], u[0]))
    pitch = float(np.arctan2(-u[2], np.hypot(u[0], u[1])))
    info.update(yaw_deg=float(np.degrees(yaw)), pitch_deg=float(np.degrees(pitch)))
    if max(abs(yaw), abs(pitch)) < MOUNT_MIN_ANGLE_RAD:
        return None, info
    # vehicle axes in the processing frame: x along u, y horizontal-ish, z completing
    x = u
    y = np.cross(np.array([0.0, 0.0, 1.0]), x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    info["applied"] = True
    return np.stack([x, y, z]), info  # rows: C_res maps processing-frame vectors to vehicle axes


def _estimate_time_offset(prep0: Prepared) -> tuple[float, dict]:
    """The time offset from a first ``ekf15`` pass over the prepared head."""
    from navcore.timing import imu_time_offset

    run = _first_pass(prep0)
    if run is None:
        return 0.0, {"applied": False, "estimate_s": float("nan"), "fixes": 0}
    imu = prep0.imu
    g = prep0.gps
    return imu_time_offset(imu.t_s, imu.dt_s, imu.dv_b, run.nav.q_nb, g.t_s, g.lat_rad, g.lon_rad)


def _setup_once(head_c: ImuData, gps: GpsData | None, config, mounting: Mounting, initial: dict | None) -> Prepared:
    """Mounting, alignment on the head (:data:`ALIGN_HEAD_S`) and the filters' initial
    values from the calibrated head ``head_c``; ``rest_flag`` left None."""
    initial = {} if initial is None else dict(initial)
    if np.isfinite(config.initial_heading_deg) and "yaw" not in initial:
        # a known heading of the vehicle at the start (config / --heading)
        initial["yaw"] = float(np.radians(config.initial_heading_deg))
    # the increments are in the vehicle frame already (to_vehicle): no rotation is left
    _C, lever = vehicle_mounting(config, mounting)
    C_vb = np.eye(3)
    mnt = Mounting(C_vb=C_vb, lever_arm_b=lever)
    n0 = head_length(head_c, ALIGN_HEAD_S[0])
    dt0 = median(head_c.dt_s[:n0])
    for i, seconds in enumerate(ALIGN_HEAD_S):
        n = head_length(head_c, seconds)
        head = slice_imu(head_c, 0, n)
        al, ev = align(head, _gps_until(gps, float(head.t_s[-1]) + 0.5 * dt0), config, mnt, initial)
        if (np.isfinite(al["yaw_rad"]) or n == len(head_c.t_s) or i == len(ALIGN_HEAD_S) - 1):
            break
    events = [ev]
    platform = config.platform if config.platform != "auto" else detect_platform(gps)
    al["platform"] = platform
    al["platform_source"] = "config" if config.platform != "auto" else "GNSS track"
    if config.noise_from_rest and al["rest_found"]:
        est = rest_noise(head_c, al["rest_start_s"], al["rest_end_s"])
        if est is not None:
            g_w = np.maximum(config.gyro_white_noise_rad_per_sqrt_s, est[0])
            a_w = np.maximum(config.accel_white_noise_m_per_s_per_sqrt_s, est[1])
            config = config.replace(gyro_white_noise_rad_per_sqrt_s=g_w, accel_white_noise_m_per_s_per_sqrt_s=a_w)
            al["noise_estimated"] = {"gyro_white_noise_rad_per_sqrt_s": g_w.tolist(),
                                     "accel_white_noise_m_per_s_per_sqrt_s": a_w.tolist(),
                                     "source": f"rest period {al['rest_start_s']:.2f}-{al['rest_end_s']:.2f} s"}
            events.append(Event(t_s=float(al["rest_end_s"]), kind="noise_estimate",
                                message="white noise from the rest period: gyro "
                                        f"{np.array2string(g_w * 60.0 / np.pi * 180.0, precision=2)} deg/sqrt(h), "
                                        f"accel {np.array2string(a_w * 60.0, precision=3)} m/s/sqrt(h)"))
    vel_lag, lag_info = gnss_velocity_lag(gps)
    al["gps_velocity_lag_s"] = vel_lag
    al["gps_velocity_lag"] = lag_info
    if vel_lag != 0.0:
        events.append(Event(t_s=float(head_c.t_s[0]), kind="velocity_lag",
                            message=f"GNSS velocity {vel_lag * 1e3:.0f} ms behind its positions "
                                    f"(velocity residual {lag_info['rms_at_zero_m_per_s']:.3f} -> "
                                    f"{lag_info['rms_at_best_m_per_s']:.3f} m/s)"))
    events.append(Event(t_s=float(head_c.t_s[0]), kind="platform",
                        message=f"platform {platform} ({al['platform_source']}): "
                                + ("non-holonomic and height constraints in outages" if platform == "car"
                                   else "no vehicle constraints")))
    if al["heading_source"] == "acceleration_match":
        events.append(Event(t_s=float(al["heading_time_s"]), kind="heading_init",
                            message=f"heading from the GNSS accelerations: {np.degrees(al['yaw_rad']):.2f} deg at the start "
                                    f"(1-sigma {np.degrees(al['heading_sigma_rad']):.2f} deg)"))
    if al["heading_source"] == "gps_course":
        events.append(Event(t_s=float(al["heading_time_s"]), kind="heading_init",
                            message=f"heading from GPS course over ground: {np.degrees(al['yaw_rad']):.2f} deg at the start"))
    lat = al["lat_rad"]
    lon = al["lon_rad"]
    h = al["h_m"]
    if not (np.isfinite(lat) and np.isfinite(lon) and np.isfinite(h)):
        raise ValueError("no start position: no GPS fix and none given in `initial` (lat, lon, h)")
    yaw = al["yaw_rad"]
    heading_known = bool(np.isfinite(yaw))
    if al["heading_source"] == "given":
        hdg_sigma = config.heading_sigma_rad
    elif al["heading_source"] == "acceleration_match":
        hdg_sigma = float(al["heading_sigma_rad"])
    elif heading_known:
        hdg_sigma = float(np.max(config.gps_vel_sigma_m_per_s[:2])) / config.heading_speed_threshold_m_per_s
    else:
        hdg_sigma = np.pi
        yaw = 0.0
    if "v_n" in initial:
        v0 = np.asarray(initial["v_n"], dtype=np.float64)
    elif al["rest_found"] or gps is None or len(gps.t_s) == 0 or not np.all(np.isfinite(gps.vel_n[0])):
        v0 = np.zeros(3)
    else:
        v0 = np.asarray(gps.vel_n[0], dtype=np.float64)
    init = dict(
        lat=float(lat), lon=float(lon), h=float(h), v_n=v0,
        roll=float(al["roll_rad"]), pitch=float(al["pitch_rad"]), yaw=float(yaw),
        q_nb=quat_from_euler(al["roll_rad"], al["pitch_rad"], yaw),
        gyro_bias_rad_per_s=np.asarray(al["gyro_bias_rad_per_s"], dtype=np.float64),
        accel_bias_m_per_s2=np.asarray(al["accel_bias_m_per_s2"], dtype=np.float64),
        heading_known=heading_known, heading_sigma_rad=float(hdg_sigma),
        gps_velocity_lag_s=float(al.get("gps_velocity_lag_s", 0.0)),
    )
    if al["rest_found"] and "tilt_sigma_rad" not in initial:
        scatter = rest_mean_scatter(head_c, al["rest_start_s"], al["rest_end_s"])
        if scatter is not None:
            # the levelling is as good as the rest period's mean specific force: a rest
            # that moves (a hand) levels worse than INITIAL_TILT_SIGMA_RAD
            tilt = float(np.max(scatter[1][:2])) / normal_gravity(float(lat), float(h))
            if tilt > INITIAL_TILT_SIGMA_RAD:
                init["tilt_sigma_rad"] = tilt
    for key in ("gyro_bias_sigma_rad_per_s", "tilt_sigma_rad"):
        if key in initial:
            init[key] = initial[key]
    prep = Prepared(head_c, gps, config, C_vb, lever, al, events, None, init, dt0=dt0)
    if al["rest_found"]:
        sb = gyro_bias_sigma(prep)
        al["gyro_bias_sigma_rad_per_s"] = sb.tolist()
        events.append(Event(t_s=float(al["rest_end_s"]), kind="rest_quality",
                            message="gyro bias from the rest good to "
                                    f"{np.array2string(np.degrees(sb) * 3600.0, precision=1)} deg/h (1-sigma), "
                                    f"levelling to {np.degrees(init.get('tilt_sigma_rad', INITIAL_TILT_SIGMA_RAD)):.3f} deg"))
    return prep


class RestDetector:
    """Rest flags per IMU sample, window by window (step 4 of the module docstring).

    The samples are cut into windows of ``n`` samples (``static_detect_window_s`` at the
    nominal period ``dt0``) counted from the first sample; a window is quiet when its mean
    rate and specific force agree with the previous window's within the tolerances of
    :func:`navcore.alignment.window_rest_stats` and no fix in it moves
    (:func:`navcore.alignment.window_gps_slow`). The samples of a quiet window are at rest.
    :meth:`flags` takes whole windows; the statistics of the last window are carried, so
    any split of the samples gives the same flags.
    """

    def __init__(self, config, dt0: float, gps: GpsData | None, t_start: float, k_sigma: float = 6.0) -> None:
        self.config = config
        self.dt0 = float(dt0)
        self.n = rest_window_samples(config, self.dt0)
        self.gps = gps
        self.t_start = float(t_start)
        self.k_sigma = k_sigma
        self._cum = 0.0
        self._prev = None  # (w_mean, f_mean) of the last window

    def flags(self, imu_c: ImuData) -> np.ndarray:
        """(N,) bool for calibrated samples continuing the previous call (N a multiple of
        :attr:`n`)."""
        N = len(imu_c.t_s)
        n = self.n
        W = N // n
        if W * n != N:
            raise ValueError(f"RestDetector.flags needs whole windows of {n} samples, got {N}")
        out = np.zeros(N, dtype=bool)
        if W == 0:
            return out
        st = window_rest_stats(imu_c, self.config, n, self.dt0, self.k_sigma)
        edges = self.t_start + np.cumsum(np.concatenate([[self._cum], st["T"]]))
        self._cum = float(np.cumsum(np.concatenate([[self._cum], st["T"]]))[-1])
        slow = window_gps_slow(edges, self.gps)
        w_all = st["w_mean"]
        f_all = st["f_mean"]
        if self._prev is not None:
            w_prev = np.concatenate([self._prev[0][None, :], w_all[:-1]])
            f_prev = np.concatenate([self._prev[1][None, :], f_all[:-1]])
            first = 0
        else:
            w_prev = np.concatenate([w_all[:1], w_all[:-1]])
            f_prev = np.concatenate([f_all[:1], f_all[:-1]])
            first = 1  # the first window has no predecessor: never quiet
        dw = np.abs(w_all - w_prev) < st["tol_w"] * np.sqrt(2.0)
        df = np.abs(f_all - f_prev) < st["tol_f"] * np.sqrt(2.0)
        quiet = dw.all(axis=1) & df.all(axis=1) & (slow != 0)
        quiet[:first] = False
        self._prev = (w_all[-1].copy(), f_all[-1].copy())
        out[:] = np.repeat(quiet, n)
        return out


def prepare(imu: ImuData, gps: GpsData | None, config, mounting: Mounting = Mounting(),
            initial: dict | None = None) -> Prepared:
    """Calibration, mounting, alignment and rest detection of a whole recording (shared by
    all variants; :class:`StreamRun` does the same window by window).

    Parameters
    ----------
    imu : ImuData
        Raw increments.
    gps : GpsData or None
    config : FilterConfig
    mounting : Mounting
    initial : dict, optional
        Known initial values (see :func:`navcore.alignment.align`); also ``v_n`` (3,),
        and the 1-sigma of the initial estimates ``gyro_bias_sigma_rad_per_s`` (3,) and
        ``tilt_sigma_rad`` (default: from the rest period, :data:`INITIAL_TILT_SIGMA_RAD`).

    Returns
    -------
    Prepared
    """
    _check_inputs(imu, gps)
    gps = scale_gps_sigmas(gps, config)
    C_vb, _lever = vehicle_mounting(config, mounting)
    imu_c = to_vehicle(calibrate_increments(imu, config), C_vb)
    config = vehicle_config(config, C_vb)
    prep = _setup(imu_c, gps, config, mounting, initial)
    if prep.mounting_residual is not None:
        imu_c = to_vehicle(imu_c, prep.mounting_residual)
    imu_c = shift_imu(imu_c, prep.time_offset_s)
    det = RestDetector(prep.config, prep.dt0, gps, float(imu_c.t_s[0] - imu_c.dt_s[0]))
    m = (len(imu_c.t_s) // det.n) * det.n
    rest = np.zeros(len(imu_c.t_s), dtype=bool)
    rest[:m] = det.flags(slice_imu(imu_c, 0, m))
    prep.rest_flag = rest
    return prep


def _gps_arrays(gps: GpsData | None, config):
    if gps is None or len(gps.t_s) == 0:
        z = np.zeros(0)
        return z, z, z, z, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))
    sp = np.asarray(gps.sigma_pos_ned_m, dtype=np.float64)
    sv = np.asarray(gps.sigma_vel_ned_m_per_s, dtype=np.float64)
    sp = np.where(np.isfinite(sp), sp, config.gps_pos_sigma_m[None, :])
    sv = np.where(np.isfinite(sv), sv, config.gps_vel_sigma_m_per_s[None, :])
    return (np.asarray(gps.t_s, dtype=np.float64), np.asarray(gps.lat_rad, dtype=np.float64),
            np.asarray(gps.lon_rad, dtype=np.float64), np.asarray(gps.height_m, dtype=np.float64),
            np.ascontiguousarray(gps.vel_n, dtype=np.float64), np.ascontiguousarray(sp),
            np.ascontiguousarray(sv))


def _kernel_inputs(prep: Prepared):
    c = prep.config
    al = prep.alignment
    params = np.zeros(pk.P_SIZE)
    params[pk.P_KF_PERIOD] = c.kf_period_s
    params[pk.P_BETA] = c.beta_per_s
    params[pk.P_OUTAGE] = c.outage_threshold_s
    params[pk.P_HDG_SPEED] = c.heading_speed_threshold_m_per_s
    params[pk.P_HEIGHT_SIGMA] = c.height_constraint_sigma_m
    params[pk.P_ZUPT_SIGMA] = c.zupt_sigma_m_per_s
    params[pk.P_HDG_PSD] = float(np.max(c.gyro_arw_psd() + 2.0 * c.bias_correlation_time_s * c.gyro_drift_sigma() ** 2))
    params[pk.P_ZUPT_GPS_SPEED] = pk.ZUPT_GPS_SPEED_M_PER_S
    params[pk.P_ZUPT_INS_SPEED] = pk.ZUPT_INS_SPEED_M_PER_S
    params[pk.P_COG_SIGMA] = float(np.max(c.gps_vel_sigma_m_per_s[:2]))
    params[pk.P_HEIGHT_GRADE] = c.height_constraint_grade
    params[pk.P_ZARU_SIGMA:pk.P_ZARU_SIGMA + 3] = c.zaru_sigma(c.kf_period_s)
    P1 = np.diag(np.concatenate([c.gps_pos_sigma_m**2, np.full(3, INITIAL_VEL_SIGMA_M_PER_S**2)]))
    sb = gyro_bias_sigma(prep)
    tilt_sigma = float(prep.initial.get("tilt_sigma_rad", INITIAL_TILT_SIGMA_RAD))
    # the accelerometer-bias states (an extension of the paper's KF2) start at the turn-on
    # residual, or with no variance for the paper's eight-state KF2 (kf2_accel_bias_states)
    sa = np.full(3, float(c.accel_bias_sigma_m_per_s2) if c.kf2_accel_bias_states else 0.0)
    P2 = np.diag(np.concatenate([np.full(2, tilt_sigma**2),
                                 np.full(3, INITIAL_VEL_SIGMA_M_PER_S**2), sb**2, sa**2]))
    Ph = prep.initial["heading_sigma_rad"] ** 2
    gate = chi2_thresholds(c.gate_probability, 15)
    return params, P1, P2, Ph, gate


def gyro_bias_sigma(prep: Prepared) -> np.ndarray:
    """1-sigma of the gyro bias left after the alignment (3,) rad/s, for every filter.

    With a rest period of length ``T``: ``sqrt(B_g^2 + Q_g^2 / T)`` (the drift plus the
    white-noise error of the mean rate over the rest period), raised to the batch-means
    error of that mean (:func:`rest_mean_scatter`: a rest in a hand or on an idling engine
    moves), at least :data:`GYRO_BIAS_SIGMA_FLOOR_RAD_PER_S`. Without one: the turn-on residual
    ``config.gyro_bias_sigma_rad_per_s`` (the ``datasheet`` profile: 0.2 deg/s).
    ``initial["gyro_bias_sigma_rad_per_s"]`` overrides both.
    """
    c = prep.config
    al = prep.alignment
    if "gyro_bias_sigma_rad_per_s" in prep.initial:
        return np.broadcast_to(np.asarray(prep.initial["gyro_bias_sigma_rad_per_s"], dtype=np.float64), (3,)).copy()
    if al["rest_found"]:
        T_rest = max(al["rest_end_s"] - al["rest_start_s"], 1e-3)
        sb = np.sqrt(c.gyro_drift_sigma() ** 2 + c.gyro_arw_psd() / T_rest)
        scatter = rest_mean_scatter(prep.imu, al["rest_start_s"], al["rest_end_s"])
        if scatter is not None:
            # a "rest" in a hand or on a running engine moves: its mean rate is only as
            # good as the batch means say (rest_mean_scatter)
            sb = np.maximum(sb, scatter[0])
        return np.maximum(sb, GYRO_BIAS_SIGMA_FLOOR_RAD_PER_S)
    return np.full(3, max(c.gyro_bias_sigma_rad_per_s, UNKNOWN_GYRO_BIAS_SIGMA_RAD_PER_S))


class _PaperRun:
    """One of the paper's variants, window by window (:func:`navcore.parallel_kf.run_window`
    with its carried state)."""

    def __init__(self, name: str, prep: Prepared, t0: float, dt0: float) -> None:
        # the NHC with the white-equivalent sigma of its correlated violations, as in ekf15
        from navcore.measurements import nhc_white_equivalent_sigma

        c = prep.config
        init = prep.initial
        self.name = name
        self.prep = prep
        self.code = pk.KERNEL_VARIANTS[name]
        self.method = 0 if c.mechanization == "full" else 1
        params, P1, P2, Ph, gate = _kernel_inputs(prep)
        if prep._gps_arrays is None:
            prep._gps_arrays = _gps_arrays(prep.gps, c)  # shared by the variants
        self.gps_arrays = prep._gps_arrays
        self.const = (np.ascontiguousarray(prep.C_vb), np.ascontiguousarray(prep.lever_arm_b), params,
                      c.kf1_accel_psd(), c.kf1_position_psd(), c.gyro_arw_psd(), c.kf2_velocity_psd(),
                      np.concatenate([c.gyro_drift_psd(), c.kf2_accel_bias_psd()]),
                      nhc_white_equivalent_sigma(c), gate)
        self.state = pk.initial_state(
            self.code, t0, dt0, init["lat"], init["lon"], init["h"], np.asarray(init["v_n"], dtype=np.float64),
            np.asarray(init["q_nb"], dtype=np.float64), init["gyro_bias_rad_per_s"], init["accel_bias_m_per_s2"],
            self.gps_arrays[0], P1, P2, Ph, c.kf_period_s)
        self.first = True

    def step(self, imu_c: ImuData, rest_flag: np.ndarray) -> VariantResult:
        """Results for the samples of ``imu_c`` (the first window also has the initial
        state as its first navigation row, and the preparation's events)."""
        s = self.state
        C_vb, lever, params, p1, p2, p3, p4, p5, nhc, gate = self.const
        out = pk.run_window(
            self.code, self.method, imu_c.t_s, imu_c.dtheta_b, imu_c.dv_b, imu_c.dt_s,
            np.ascontiguousarray(rest_flag, dtype=np.bool_), *self.gps_arrays,
            C_vb, lever, params, p1, p2, p3, p4, p5, nhc, gate,
            s["S"], s["IS"], s["x1"], s["P1"], s["x2"], s["P2"], s["xh"], s["Ph"])
        (o_lat, o_lon, o_h, o_vel, o_q, o_sp, o_sv, o_se, o_mode,
         f_t, f_mode, f_gps, f_err, f_errs, f_x1, f_s1, f_x2, f_s2,
         i_t, i_kind, i_z, i_sig, i_nis, i_thr, i_acc, e_t, e_code, e_val) = out
        r0 = 0 if self.first else 1
        if r0:
            o_lat, o_lon, o_h, o_vel, o_q, o_sp, o_sv, o_se, o_mode = (
                a[1:] for a in (o_lat, o_lon, o_h, o_vel, o_q, o_sp, o_sv, o_se, o_mode))
            t_out = np.asarray(imu_c.t_s)
        else:
            t_out = np.concatenate([[imu_c.t_s[0] - imu_c.dt_s[0]], imu_c.t_s])
        nav = NavSolution(t_s=t_out, lat_rad=o_lat, lon_rad=o_lon, height_m=o_h, vel_n=o_vel, q_nb=o_q,
                          euler_rad=euler_from_quat_batch(o_q), sigma_pos_ned_m=o_sp, sigma_vel_ned_m_per_s=o_sv,
                          sigma_euler_rad=o_se, mode=o_mode)
        if self.name == "ins_only":
            nanx = np.full((len(f_t), 6), np.nan)
            f_x1 = f_s1 = nanx
            f_x2 = f_s2 = np.full((len(f_t), pk.KF2_N), np.nan)
        filt = FilterLog(t_s=f_t, mode=f_mode, gps_available=f_gps, ins_error=f_err, ins_error_sigma=f_errs,
                         kf1_x=f_x1, kf1_sigma=f_s1, kf2_x=f_x2, kf2_sigma=f_s2)
        inn = Innovations(t_s=i_t, kind=i_kind, z=i_z, sigma=i_sig, nis=i_nis, threshold=i_thr, accepted=i_acc)
        events = list(self.prep.events) if self.first else []
        for tt, code, val in zip(e_t.tolist(), e_code.tolist(), e_val.tolist()):
            events.append(_event(tt, code, val))
        events.sort(key=lambda e: e.t_s)
        al = dict(self.prep.alignment)
        al["n_fixes_rejected"] = int(s["IS"][pk.IS_N_REJECTED])
        self.first = False
        return VariantResult(name=self.name, nav=nav, filt=filt, innovations=inn, events=events, alignment=al)


def _run_paper(name: str, prep: Prepared) -> VariantResult:
    """A paper variant over the whole prepared recording (one window)."""
    run = _PaperRun(name, prep, float(prep.imu.t_s[0]), float(prep.imu.dt_s[0]))
    return run.step(prep.imu, prep.rest_flag)


def _event(t: float, code: int, val: float) -> Event:
    kind = pk.EVENT_KINDS[code]
    if code == pk.EV_MODE_SWITCH:
        msg = f"mode -> {MODE_NAMES[int(val)]}"
    elif code == pk.EV_OUTAGE_START:
        msg = f"GPS outage: no fix since {val:.2f} s"
    elif code == pk.EV_OUTAGE_END:
        msg = f"GPS back after {val:.2f} s without a fix"
    elif code == pk.EV_FIX_REJECTED:
        msg = f"GPS fix rejected by the chi-square gate (NIS {val:.1f})"
    elif code == pk.EV_FILTER_RESET:
        msg = f"{int(val)} consecutive fixes rejected: covariance inflated, GPS re-acquired"
    elif code == pk.EV_IMU_GAP:
        msg = f"IMU gap of {val:.3f} s"
    else:
        msg = kind.replace("_", " ")
    return Event(t_s=t, kind=kind, message=msg)


def _run_buffered(name: str, prep: Prepared) -> VariantResult:
    """``ekf15`` or ``smoother`` over the whole prepared recording."""
    init = dict(prep.initial)
    # initial sigmas of the full-state EKF consistent with the alignment and the profile:
    # the gyro bias as for KF1/KF2, never below the EKF's 20 deg/h default
    sig = dict(init.get("sigmas", {}) or {})
    if "gyro_bias_rad_per_s" not in sig:
        sig["gyro_bias_rad_per_s"] = np.maximum(gyro_bias_sigma(prep), EKF_GYRO_BIAS_SIGMA_MIN_RAD_PER_S)
    if "tilt_sigma_rad" in init and "att_rad" not in sig and not init.get("heading_known", False):
        ts = float(init["tilt_sigma_rad"])
        sig["att_rad"] = np.array([ts, ts, np.pi])
    init["sigmas"] = sig
    # the non-holonomic and height constraints hold for a car only (detect_platform)
    use_constraints = prep.alignment.get("platform", "car") == "car"
    if name == "ekf15":
        from navcore.ekf15 import run_ekf15

        res = run_ekf15(prep.imu, prep.gps, prep.config, prep.mounting, init, at_rest=prep.rest_flag,
                        use_constraints=use_constraints)
    else:
        from navcore.smoother import run_smoother

        res = run_smoother(prep.imu, prep.gps, prep.config, prep.mounting, init, at_rest=prep.rest_flag,
                           use_constraints=use_constraints)
    al = dict(prep.alignment)
    al.update(res.alignment or {})
    events = sorted(list(prep.events) + list(res.events), key=lambda e: e.t_s)
    return VariantResult(name=name, nav=res.nav, filt=res.filt, innovations=res.innovations,
                         events=events, alignment=al)


def run_prepared(name: str, prep: Prepared) -> VariantResult:
    """Run one variant on prepared inputs (see :func:`prepare`)."""
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; valid: {', '.join(VARIANTS)}")
    if name in pk.KERNEL_VARIANTS:
        return _run_paper(name, prep)
    return _run_buffered(name, prep)


def concat_results(parts) -> VariantResult:
    """One VariantResult from the window results of a variant (in order); events sorted by
    time, the alignment of the last window."""
    parts = list(parts)
    if len(parts) == 1:
        return parts[0]

    def cat(objs, cls):
        return cls(**{f: np.concatenate([np.asarray(getattr(o, f)) for o in objs])
                      for f in cls.__dataclass_fields__})

    events = sorted((e for p in parts for e in p.events), key=lambda e: e.t_s)
    return VariantResult(name=parts[0].name, nav=cat([p.nav for p in parts], NavSolution),
                         filt=cat([p.filt for p in parts], FilterLog),
                         innovations=cat([p.innovations for p in parts], Innovations),
                         events=events, alignment=parts[-1].alignment)


class StreamRun:
    """Several variants over a recording fed window by window, in bounded memory.

    ``StreamRun(names, head, gps, config, mounting, initial)`` aligns on ``head`` (raw
    increments of at least the first :data:`ALIGN_HEAD_S` ``[-1]`` seconds, or the whole
    recording if shorter; the head is not processed by itself); then :meth:`feed` takes the
    raw samples from the first one on, in windows of any length, and returns the results of
    the samples it could process (whole rest-detection windows; the rest waits for the next
    call), and :meth:`finish` processes what is left and returns the last results. The
    paper's variants return results at every call; ``ekf15`` and ``smoother`` keep the
    calibrated samples and run in :meth:`finish`. :func:`concat_results` of a variant's
    results equals :func:`run_variants` on the whole recording, whatever the windows.

    ``workers`` threads run the variants of a window side by side (their numba kernels
    release the GIL); default: the CPUs of the process's affinity mask
    (:func:`available_cpus`), at most one per variant; 1 runs them in turn. The results do
    not depend on it.

    Raises
    ------
    ValueError
        Unknown variant, bad samples (non-finite, non-increasing time, period <= 0) or no
        start position.
    """

    def __init__(self, names, head: ImuData, gps: GpsData | None, config, mounting: Mounting = Mounting(),
                 initial: dict | None = None, workers: int | None = None) -> None:
        names = list(names)
        for n in names:
            if n not in VARIANTS:
                raise ValueError(f"unknown variant {n!r}; valid: {', '.join(VARIANTS)}")
        _check_inputs(head, gps)
        gps = scale_gps_sigmas(gps, config)
        self.names = names
        self.config = config
        self._C_vb, _lever = vehicle_mounting(config, mounting)
        config = vehicle_config(config, self._C_vb)
        self.prep = _setup(to_vehicle(calibrate_increments(head, self.config), self._C_vb), gps, config, mounting,
                           initial)
        self.time_offset_s = self.prep.time_offset_s
        if self.prep.mounting_residual is not None:
            self._C_vb = self.prep.mounting_residual @ self._C_vb
        t0 = float(head.t_s[0]) + self.time_offset_s
        dt0 = float(head.dt_s[0])
        self.rest = RestDetector(self.prep.config, self.prep.dt0, gps, t0 - dt0)
        self.config_v = config
        self.paper = {n: _PaperRun(n, self.prep, t0, dt0) for n in names if n in pk.KERNEL_VARIANTS}
        self.prep.imu = None  # the head served the alignment; the samples come through feed()
        self.buffered = [n for n in names if n not in pk.KERNEL_VARIANTS]
        self._buf_imu: list[ImuData] = []
        self._buf_rest: list[np.ndarray] = []
        self._pending: ImuData | None = None
        self._t_last = -np.inf
        self.samples = 0
        self.workers = min(available_cpus() if workers is None else max(int(workers), 1),
                           max(len(self.paper), len(self.buffered), 1))
        self._pool = None

    def _map(self, fn, items):
        """``[fn(x) for x in items]``, on :attr:`workers` threads when there are several
        (the kernels release the GIL; results are independent of the thread count)."""
        items = list(items)
        if self.workers < 2 or len(items) < 2:
            return [fn(x) for x in items]
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(self.workers, thread_name_prefix="insgps-variant")
        return list(self._pool.map(fn, items))

    def close(self) -> None:
        """Stop the worker threads (also done by :meth:`finish`)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _run(self, imu_c: ImuData, rest: np.ndarray) -> dict[str, VariantResult]:
        if len(imu_c.t_s) == 0:
            return {}
        self.samples += len(imu_c.t_s)
        if self.buffered:
            self._buf_imu.append(imu_c)
            self._buf_rest.append(rest)
        runs = list(self.paper.items())
        res = self._map(lambda nr: nr[1].step(imu_c, rest), runs)
        return {n: r for (n, _), r in zip(runs, res)}

    def feed(self, imu: ImuData) -> dict[str, VariantResult]:
        """Process raw samples continuing the previous ones; ``{name: window result}`` for
        the paper's variants (empty when no whole rest window is complete yet)."""
        if len(imu.t_s) == 0:
            return {}
        _check_inputs(imu, None, min_samples=1)
        if float(imu.t_s[0]) <= self._t_last:
            raise ValueError("ImuData.t_s must be strictly increasing (across windows)")
        self._t_last = float(imu.t_s[-1])
        imu_c = concat_imu([self._pending, shift_imu(to_vehicle(calibrate_increments(imu, self.config), self._C_vb),
                                                     self.time_offset_s)])
        m = (len(imu_c.t_s) // self.rest.n) * self.rest.n
        self._pending = slice_imu(imu_c, m, len(imu_c.t_s)) if m < len(imu_c.t_s) else None
        if m == 0:
            return {}
        whole = slice_imu(imu_c, 0, m)
        return self._run(whole, self.rest.flags(whole))

    def finish(self) -> dict[str, VariantResult]:
        """Process the samples left (no rest flags: an incomplete window) and run the
        buffered variants; ``{name: result}`` (the whole result for ekf15 / smoother)."""
        out = {}
        if self._pending is not None:
            p = self._pending
            self._pending = None
            out = self._run(p, np.zeros(len(p.t_s), dtype=bool))
        if self.buffered:
            if self.samples < 2:
                raise ValueError("need at least 2 IMU samples")
            full = concat_imu(self._buf_imu)
            self._buf_imu = []
            rest = np.concatenate(self._buf_rest)
            self._buf_rest = []
            p = self.prep
            prep = Prepared(full, p.gps, p.config, p.C_vb, p.lever_arm_b, p.alignment, p.events, rest,
                            p.initial, dt0=p.dt0)
            for n, r in zip(self.buffered, self._map(lambda n: _run_buffered(n, prep), self.buffered)):
                out[n] = r
        self.close()
        return out


def available_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the platform has one)."""
    import os

    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except (AttributeError, OSError):
        return max(os.cpu_count() or 1, 1)


def run_variant(name: str, imu: ImuData, gps: GpsData | None, config, mounting: Mounting = Mounting(),
                initial: dict | None = None) -> VariantResult:
    """Run one variant of :data:`navcore.nav_types.VARIANTS` on a recording.

    Parameters
    ----------
    name : str
        ``ins_only``, ``feedback``, ``feedforward``, ``combined``, ``combined_constrained``,
        ``ekf15`` or ``smoother``.
    imu : ImuData
        Raw increments (the config's calibration is compensated here).
    gps : GpsData or None
    config : FilterConfig
    mounting : Mounting
    initial : dict, optional
        Known initial values (see :func:`navcore.alignment.align`).

    Returns
    -------
    VariantResult
        ``nav`` at the IMU rate (N + 1 rows), ``filt`` at the filter epochs, innovations,
        events (time-sorted), alignment estimates (plus ``n_fixes_rejected``).

    Raises
    ------
    ValueError
        Bad inputs or an unknown variant.
    """
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; valid: {', '.join(VARIANTS)}")
    return run_prepared(name, prepare(imu, gps, config, mounting, initial))


def run_variants(names, imu: ImuData, gps: GpsData | None, config, mounting: Mounting = Mounting(),
                 initial: dict | None = None) -> dict[str, VariantResult]:
    """Run several variants sharing calibration, alignment and rest detection.

    Returns
    -------
    dict
        ``{name: VariantResult}`` in the order of ``names``.
    """
    names = list(names)
    for n in names:
        if n not in VARIANTS:
            raise ValueError(f"unknown variant {n!r}; valid: {', '.join(VARIANTS)}")
    prep = prepare(imu, gps, config, mounting, initial)
    return {n: run_prepared(n, prep) for n in names}
