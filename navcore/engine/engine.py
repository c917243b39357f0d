"""The processing engine: one recording's IMU and GPS through a variant.

:func:`run_variant` runs one of :data:`navcore.engine.nav_types.VARIANTS`; :func:`run_variants`
runs several sharing the preparation (calibration, mounting, alignment, rest detection);
:class:`StreamRun` does the same window by window, so that a recording of any duration is
processed in bounded memory (the pipeline feeds it the IMU chunk by chunk).
Preparation:

1. Calibration from the config compensated before mechanization,
   ``omega = (I + diag(scale 1e-6) + M)^-1 (omega_meas - bias)`` (same for the
   accelerometers), the inverse of the error model of :mod:`navcore.imu.profiles`.
2. Mounting: the config's ``[mounting]`` values override the recording's ``Mounting``
   when they are non-zero.
3. Static-start alignment (:func:`navcore.ins.alignment.align`) on the head of the recording
   (:data:`ALIGN_HEAD_S`): biases, roll, pitch, heading (given, or from the first reliable
   GPS course once moving), start position (first fix).
4. Rest detection per IMU sample for ZUPTs (:class:`RestDetector`: quiet windows of
   ``static_detect_window_s`` whose means equal those of the previous window; the kernel
   also requires a slow fix, or a slow INS when no fix).

The paper's variants run in :func:`navcore.filters.parallel_kf.run_window`, whose whole state is
carried from window to window (:func:`navcore.filters.parallel_kf_model.initial_state`): processing in
windows gives exactly the result of one pass. ``ekf15`` and ``smoother`` are dispatched to
:mod:`navcore.filters.ekf15` / :mod:`navcore.filters.smoother` once the whole recording has been fed (the
smoother needs the whole forward pass).
"""

from __future__ import annotations

import numpy as np

from navcore.filters.kalman import KF2_N, chi2_thresholds
from navcore.engine.nav_types import (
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
from navcore.filters.measurements import ZUPT_GPS_SPEED_M_PER_S, ZUPT_INS_SPEED_M_PER_S
from navcore.filters.parallel_kf import run_window
from navcore.filters.parallel_kf_model import (
    EVENT_KINDS,
    EV_FILTER_RESET,
    EV_FIX_REJECTED,
    EV_IMU_GAP,
    EV_MODE_SWITCH,
    EV_OUTAGE_END,
    EV_OUTAGE_START,
    IS_N_REJECTED,
    KERNEL_VARIANTS,
    P_BETA,
    P_COG_SIGMA,
    P_HDG_PSD,
    P_HDG_SPEED,
    P_HEIGHT_GRADE,
    P_HEIGHT_SIGMA,
    P_KF_PERIOD,
    P_NHC_POINT,
    P_OUTAGE,
    P_SIZE,
    P_ZARU_SIGMA,
    P_ZUPT_GPS_SPEED,
    P_ZUPT_INS_SPEED,
    P_ZUPT_SIGMA,
    initial_state,
)
from navcore.ins.rotations import euler_from_quat_batch
from navcore.engine.prepare import (
    EKF_GYRO_BIAS_SIGMA_MIN_RAD_PER_S,
    INITIAL_TILT_SIGMA_RAD,
    INITIAL_VEL_SIGMA_M_PER_S,
    Prepared,
    RestDetector,
    _setup,
    gyro_bias_sigma,
    prepare,
    scale_gps_sigmas,
    shift_imu,
)
from navcore.engine.preprocess import (
    _check_inputs,
    calibrate_increments,
    concat_imu,
    slice_imu,
    to_vehicle,
    vehicle_config,
    vehicle_mounting,
)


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
    params = np.zeros(P_SIZE)
    params[P_KF_PERIOD] = c.kf_period_s
    params[P_BETA] = c.beta_per_s
    params[P_OUTAGE] = c.outage_threshold_s
    params[P_HDG_SPEED] = c.heading_speed_threshold_m_per_s
    params[P_HEIGHT_SIGMA] = c.height_constraint_sigma_m
    params[P_ZUPT_SIGMA] = c.zupt_sigma_m_per_s
    params[P_HDG_PSD] = float(np.max(c.gyro_arw_psd() + 2.0 * c.bias_correlation_time_s * c.gyro_drift_sigma() ** 2))
    params[P_ZUPT_GPS_SPEED] = ZUPT_GPS_SPEED_M_PER_S
    params[P_ZUPT_INS_SPEED] = ZUPT_INS_SPEED_M_PER_S
    params[P_COG_SIGMA] = float(np.max(c.gps_vel_sigma_m_per_s[:2]))
    params[P_HEIGHT_GRADE] = c.height_constraint_grade
    params[P_ZARU_SIGMA:P_ZARU_SIGMA + 3] = c.zaru_sigma(c.kf_period_s)
    params[P_NHC_POINT:P_NHC_POINT + 3] = prep.nhc_point_b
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


class _PaperRun:
    """One of the paper's variants, window by window (:func:`navcore.filters.parallel_kf.run_window`
    with its carried state)."""

    def __init__(self, name: str, prep: Prepared, t0: float, dt0: float) -> None:
        # the NHC with the white-equivalent sigma of its correlated violations, as in ekf15
        from navcore.filters.measurements import nhc_white_equivalent_sigma

        c = prep.config
        init = prep.initial
        self.name = name
        self.prep = prep
        self.code = KERNEL_VARIANTS[name]
        self.method = 0 if c.mechanization == "full" else 1
        params, P1, P2, Ph, gate = _kernel_inputs(prep)
        if prep._gps_arrays is None:
            prep._gps_arrays = _gps_arrays(prep.gps, c)  # shared by the variants
        self.gps_arrays = prep._gps_arrays
        self.const = (np.ascontiguousarray(prep.C_vb), np.ascontiguousarray(prep.lever_arm_b), params,
                      c.kf1_accel_psd(), c.kf1_position_psd(), c.gyro_arw_psd(), c.kf2_velocity_psd(),
                      np.concatenate([c.gyro_drift_psd(), c.kf2_accel_bias_psd()]),
                      nhc_white_equivalent_sigma(c), gate)
        self.state = initial_state(
            self.code, t0, dt0, init["lat"], init["lon"], init["h"], np.asarray(init["v_n"], dtype=np.float64),
            np.asarray(init["q_nb"], dtype=np.float64), init["gyro_bias_rad_per_s"], init["accel_bias_m_per_s2"],
            self.gps_arrays[0], P1, P2, Ph, c.kf_period_s)
        self.first = True

    def step(self, imu_c: ImuData, rest_flag: np.ndarray) -> VariantResult:
        """Results for the samples of ``imu_c`` (the first window also has the initial
        state as its first navigation row, and the preparation's events)."""
        s = self.state
        C_vb, lever, params, p1, p2, p3, p4, p5, nhc, gate = self.const
        out = run_window(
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
            f_x2 = f_s2 = np.full((len(f_t), KF2_N), np.nan)
        filt = FilterLog(t_s=f_t, mode=f_mode, gps_available=f_gps, ins_error=f_err, ins_error_sigma=f_errs,
                         kf1_x=f_x1, kf1_sigma=f_s1, kf2_x=f_x2, kf2_sigma=f_s2)
        inn = Innovations(t_s=i_t, kind=i_kind, z=i_z, sigma=i_sig, nis=i_nis, threshold=i_thr, accepted=i_acc)
        events = list(self.prep.events) if self.first else []
        for tt, code, val in zip(e_t.tolist(), e_code.tolist(), e_val.tolist()):
            events.append(_event(tt, code, val))
        events.sort(key=lambda e: e.t_s)
        al = dict(self.prep.alignment)
        al["n_fixes_rejected"] = int(s["IS"][IS_N_REJECTED])
        self.first = False
        return VariantResult(name=self.name, nav=nav, filt=filt, innovations=inn, events=events, alignment=al)


def _run_paper(name: str, prep: Prepared) -> VariantResult:
    """A paper variant over the whole prepared recording (one window)."""
    run = _PaperRun(name, prep, float(prep.imu.t_s[0]), float(prep.imu.dt_s[0]))
    return run.step(prep.imu, prep.rest_flag)


def _event(t: float, code: int, val: float) -> Event:
    kind = EVENT_KINDS[code]
    if code == EV_MODE_SWITCH:
        msg = f"mode -> {MODE_NAMES[int(val)]}"
    elif code == EV_OUTAGE_START:
        msg = f"GPS outage: no fix since {val:.2f} s"
    elif code == EV_OUTAGE_END:
        msg = f"GPS back after {val:.2f} s without a fix"
    elif code == EV_FIX_REJECTED:
        msg = f"GPS fix rejected by the chi-square gate (NIS {val:.1f})"
    elif code == EV_FILTER_RESET:
        msg = f"{int(val)} consecutive fixes rejected: covariance inflated, GPS re-acquired"
    elif code == EV_IMU_GAP:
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
        from navcore.filters.ekf15 import run_ekf15

        res = run_ekf15(prep.imu, prep.gps, prep.config, prep.mounting, init, at_rest=prep.rest_flag,
                        use_constraints=use_constraints)
    else:
        from navcore.filters.smoother import run_smoother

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
    if name in KERNEL_VARIANTS:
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
        self.paper = {n: _PaperRun(n, self.prep, t0, dt0) for n in names if n in KERNEL_VARIANTS}
        self.prep.imu = None  # the head served the alignment; the samples come through feed()
        self.buffered = [n for n in names if n not in KERNEL_VARIANTS]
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
                            p.initial, dt0=p.dt0, nhc_point_b=p.nhc_point_b)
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
    """Run one variant of :data:`navcore.engine.nav_types.VARIANTS` on a recording.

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
        Known initial values (see :func:`navcore.ins.alignment.align`).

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


__all__ = [
    "run_variant",
    "run_variants",
    "StreamRun",
    "concat_results",
]
