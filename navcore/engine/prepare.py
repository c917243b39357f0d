"""What the variants share, prepared once (:func:`prepare`): alignment on the head of the
recording, the IMU-to-GNSS time offset and the mounting estimated from the data, the rest
detector, the initial sigmas.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from navcore.arrays import median
from navcore.ins.alignment import align, rest_window_samples, window_gps_slow, window_rest_stats
from navcore.engine.nav_types import Event, GpsData, ImuData, Mounting, VariantResult
from navcore.ins.earth import normal_gravity
from navcore.ins.rotations import quat_from_euler
from navcore.engine.preprocess import (
    _check_inputs,
    calibrate_increments,
    detect_platform,
    gnss_velocity_lag,
    head_length,
    rest_mean_scatter,
    rest_noise,
    slice_imu,
    to_vehicle,
    vehicle_config,
    vehicle_mounting,
)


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


class Prepared:
    """Everything the variants share (see the module docstring). Attributes: ``imu``
    (calibrated ImuData: the whole recording for :func:`prepare`, the alignment head for a
    :class:`StreamRun`), ``gps``, ``config``, ``C_vb``, ``lever_arm_b``, ``alignment``
    (dict), ``events`` (alignment and heading events), ``rest_flag`` (N,) bool (None in a
    StreamRun), ``initial`` (dict for the filters: lat, lon, h, v_n, q_nb, roll, pitch, yaw,
    biases, heading_known, heading_sigma_rad), ``dt0`` (nominal sample period, s)."""

    def __init__(self, imu, gps, config, C_vb, lever_arm_b, alignment, events, rest_flag, initial,
                 dt0=None, nhc_point_b=None):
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
        # IMU to the point where the non-holonomic constraint holds (body axes, m)
        self.nhc_point_b = np.zeros(3) if nhc_point_b is None else np.asarray(nhc_point_b, dtype=np.float64)
        self.dt0 = median(imu.dt_s) if dt0 is None else float(dt0)
        self._gps_arrays = None

    @property
    def mounting(self) -> Mounting:
        return Mounting(C_vb=self.C_vb, lever_arm_b=self.lever_arm_b, nhc_point_b=self.nhc_point_b)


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
#: the largest 1-sigma (s) of an offset that is applied (navcore.engine.timing).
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
    what :mod:`pipeline.imu.tune` varies. The prepared object is not changed."""
    from navcore.engine.engine import _run_buffered  # the runs need what is prepared here

    cfg = prep.config if config is None else config
    g = prep.gps if gps is None else gps
    if cfg.gps_sigma_scale != prep.config.gps_sigma_scale:
        g = scale_gps_sigmas(g, prep.config, cfg.gps_sigma_scale / prep.config.gps_sigma_scale)
    p2 = Prepared(prep.imu, g, cfg, prep.C_vb, prep.lever_arm_b, prep.alignment, prep.events, prep.rest_flag,
                  prep.initial, dt0=prep.dt0, nhc_point_b=prep.nhc_point_b)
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
    the head shows (:func:`navcore.engine.timing.imu_time_offset`). The samples are shifted by it
    (``Prepared.time_offset_s``; every later window too)."""
    off = float(config.imu_time_offset_s)
    info = None
    if off == 0.0 and config.estimate_time_offset and gps is not None and len(gps.t_s) >= 30:
        # the first pass's attitude carries the offset's error: estimate again on the
        # shifted samples until the correction is below TIME_OFFSET_TOL_S
        est = 0.0
        found = False
        for _ in range(TIME_OFFSET_PASSES):
            prep0 = _setup_once(shift_imu(head_c, est), gps, config, mounting, initial)
            d, info = _estimate_time_offset(prep0)
            if not np.isfinite(info.get("estimate_s", np.nan)):
                break
            found = True
            est += float(info["estimate_s"])
            if abs(float(info["estimate_s"])) < TIME_OFFSET_TOL_S:
                break
        info = dict(info, estimate_s=est if found else float("nan"), passes=_ + 1)
        accel = {k: info.get(k) for k in ("estimate_s", "sigma_s", "at_search_edge", "residual_m",
                                          "residual_at_zero_m", "fixes", "baseline_s")}
        lik = _likelihood_time_offset(head_c, gps, config, mounting, initial, float(info["estimate_s"]),
                                      float(info.get("sigma_s", np.nan)), bool(info.get("at_search_edge", True)))
        info["acceleration_consistency"] = accel
        info["likelihood"] = lik
        if lik.get("usable"):
            info.update(estimate_s=lik["estimate_s"], sigma_s=lik["sigma_s"], at_search_edge=False,
                        method="likelihood")
        else:
            info["method"] = "acceleration consistency"
        off = time_offset_to_apply(float(info["estimate_s"]), float(info.get("sigma_s", np.nan)),
                                   bool(info.get("at_search_edge", True))) if np.isfinite(info["estimate_s"]) else 0.0
        info["applied"] = off != 0.0
        info["applied_s"] = off
    C_res, m_info = None, None
    d_nhc, n_info = None, None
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
            rejected = _rejected_fraction(run)
            if rejected > MOUNT_MAX_REJECTED:
                # a pass that lost the GNSS shows no mounting, only its own failure
                m_info = dict(m_info or {"applied": False, "seconds": 0.0},
                              not_estimated=f"the first pass rejected {rejected:.0%} of the fixes")
                break
            smoothed = _smoothed(run)
            C_step, info_step = mounting_residual(smoothed, prep0.imu)
            m_info = info_step if m_info is None else dict(info_step, applied=m_info["applied"] or info_step["applied"])
            if not np.any(config.nhc_point_m != 0.0):
                # the point, in this pass's frame (the next step turns it by C_step)
                d_nhc, n_info = nhc_point(smoothed, prep0.imu, np.asarray(gps.t_s))
                if d_nhc is not None and C_step is not None:
                    d_nhc = C_step @ d_nhc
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
    if np.any(config.nhc_point_m != 0.0):
        # given in the vehicle frame: into the processing frame (the residual mounting)
        prep.nhc_point_b = (np.eye(3) if C_res is None else C_res) @ np.asarray(config.nhc_point_m, dtype=np.float64)
        prep.alignment["nhc_point"] = {"applied": True, "source": "configuration",
                                       "point_m": prep.nhc_point_b.tolist()}
    elif d_nhc is not None or n_info is not None:
        if d_nhc is not None:
            prep.nhc_point_b = d_nhc
        prep.alignment["nhc_point"] = dict(n_info, source="data", point_m=prep.nhc_point_b.tolist())
        prep.events.append(Event(
            t_s=float(head_c.t_s[0]), kind="nhc_point",
            message=(f"non-holonomic constraint at {n_info['forward_m']:+.2f} +- {n_info['sigma_m']:.2f} m forward of "
                     f"the IMU (its sideways velocity in {n_info['turning_s']:.0f} s of turns): applied"
                     if d_nhc is not None else
                     "non-holonomic constraint at the IMU: "
                     + (f"the point from the turns, {n_info['forward_m']:+.2f} +- {n_info['sigma_m']:.2f} m "
                        "forward, is not significant" if "forward_m" in n_info
                        else f"too few turns with GNSS ({n_info['turning_s']:.0f} s)"))))
    if m_info is not None:
        prep.alignment["mounting_residual"] = m_info
        prep.events.append(Event(
            t_s=float(head_c.t_s[0]), kind="mounting",
            message=(f"residual mounting yaw {m_info['yaw_deg']:+.2f} deg, pitch {m_info['pitch_deg']:+.2f} deg "
                     f"from {m_info['seconds']:.0f} s of straight driving: applied" if m_info["applied"] else
                     f"residual mounting: not estimated ({m_info['not_estimated']})" if "not_estimated" in m_info else
                     f"residual mounting: none applied ({m_info['seconds']:.0f} s of straight driving"
                     + (f", yaw {m_info['yaw_deg']:+.2f} deg, pitch {m_info['pitch_deg']:+.2f} deg)"
                        if "yaw_deg" in m_info else ")"))))
    prep.alignment["imu_time_offset_s"] = off
    if info is not None:
        prep.alignment["imu_time_offset"] = info
        est = info.get("estimate_s", float("nan"))
        msg = (f"IMU time offset {off * 1e3:+.1f} ms applied (estimate {est * 1e3:+.1f} +- "
               f"{info['sigma_s'] * 1e3:.1f} ms by {_time_offset_method(info)})" if info["applied"]
               else f"IMU time offset: none applied (estimate {est * 1e3:+.1f} ms, not significant)"
               if np.isfinite(est) else "IMU time offset: not observable (too few fixes or no dynamics)")
        prep.events.append(Event(t_s=float(head_c.t_s[0]), kind="time_offset", message=msg))
    elif off != 0.0:
        prep.events.append(Event(t_s=float(head_c.t_s[0]), kind="time_offset",
                                 message=f"IMU time offset {off * 1e3:+.1f} ms (configuration)"))
    return prep


def _time_offset_method(info: dict) -> str:
    """How an applied time offset was estimated, for its event."""
    a = info.get("acceleration_consistency") or {}
    if info.get("method") == "likelihood":
        ae, asg = a.get("estimate_s"), a.get("sigma_s")
        acc = (f"acceleration consistency {ae * 1e3:+.1f} +- {asg * 1e3:.1f} ms"
               if ae is not None and asg is not None and np.isfinite(ae) and np.isfinite(asg)
               else "acceleration consistency: none")
        return f"the GNSS innovations' likelihood over {info['likelihood'].get('fixes', 0)} fixes ({acc})"
    return (f"acceleration consistency over {info.get('fixes', 0)} fixes: residual "
            f"{info.get('residual_at_zero_m', float('nan')):.3f} -> {info.get('residual_m', float('nan')):.3f} m")


def _first_pass(prep0: Prepared):
    """An ``ekf15`` pass over the prepared head (for the time offset and the mounting), or
    None when it cannot run."""
    from navcore.filters.ekf15 import run_ekf15_full

    init = dict(prep0.initial)
    sig = dict(init.get("sigmas", {}) or {})
    sig.setdefault("gyro_bias_rad_per_s", np.maximum(gyro_bias_sigma(prep0), EKF_GYRO_BIAS_SIGMA_MIN_RAD_PER_S))
    init["sigmas"] = sig
    try:
        return run_ekf15_full(prep0.imu, prep0.gps, prep0.config, prep0.mounting, init,
                              use_constraints=prep0.alignment.get("platform", "car") == "car")
    except (ValueError, ZeroDivisionError):
        return None


#: Likelihood refinement of the IMU time offset (:func:`_likelihood_time_offset`): the head
#: it is computed over (s), the half width of its first grid (s, 3 sigma of the acceleration
#: consistency's estimate, within these bounds; the largest without one), the grid's points,
#: how many times it may be moved on when its best point is at an end, and the finest
#: spacing it is refined to (s).
TIME_OFFSET_LIK_HEAD_S = 600.0
TIME_OFFSET_LIK_HALF_S = (0.02, 0.1)
TIME_OFFSET_LIK_POINTS = 5
TIME_OFFSET_LIK_MOVES = 3
TIME_OFFSET_LIK_FINEST_S = 0.01
#: Innovations within this time (s) after the first fix or after a gap in the fixes (an
#: outage) are left out of the likelihood: they measure the drift of the outage, which the
#: offset changes in no systematic way.
TIME_OFFSET_LIK_SETTLE_S = 10.0
#: The likelihood's 1-sigma from its curvature is doubled: innovations 1 s apart are
#: correlated through the filter's state, so the curvature overstates the information.
TIME_OFFSET_LIK_SIGMA_FACTOR = 2.0


def _settled(t_s: np.ndarray, fix_t: np.ndarray) -> np.ndarray:
    """Innovation times at least :data:`TIME_OFFSET_LIK_SETTLE_S` after the first fix and
    after the end of every gap in ``fix_t`` longer than twice its median interval."""
    ft = np.asarray(fix_t, dtype=np.float64)
    steps = np.diff(ft)
    med = float(np.median(steps)) if steps.size else 1.0
    ends = np.concatenate([ft[:1], ft[1:][steps > 2.0 * med]])
    k = np.searchsorted(ends, t_s, side="right") - 1
    last = np.where(k >= 0, ends[np.clip(k, 0, None)], -np.inf)
    return (k >= 0) & (t_s - last >= TIME_OFFSET_LIK_SETTLE_S)


def _likelihood_time_offset(head_c: ImuData, gps: GpsData, config, mounting: Mounting, initial: dict | None,
                            est: float, sigma: float, at_edge: bool) -> dict:
    """The IMU time offset that maximizes the GNSS innovations' log-likelihood
    (:func:`navcore.metrics.innovation_log_likelihood`) of a first ``ekf15`` pass over the
    head (at most :data:`TIME_OFFSET_LIK_HEAD_S`; innovations in the settling time after the
    first fix and after outages left out, :data:`TIME_OFFSET_LIK_SETTLE_S`), searched around
    the acceleration consistency's estimate ``est`` (1-sigma ``sigma``).

    The acceleration consistency (:mod:`navcore.engine.timing`) compares second differences
    of positions 2 s apart with the integrated accelerations: it finds offsets of hundreds of
    milliseconds anywhere in +-0.5 s, but to +-15-25 ms only on the real kits (a walk, a UAV),
    and 10-20 ms matter there: with centimetre fixes a 20 ms offset at 1.3 m/s is a 2.6 cm
    innovation in every fix. The innovations' likelihood gives the maximum-likelihood
    estimate of the offset as a parameter of the filter (Mehra, IEEE TAC 1972); on the walk
    it peaks at -17 ms, the offset the kit's own analysis of its 4 Hz positions gives, where
    the acceleration consistency gave -1 +- 14 ms.

    A grid of :data:`TIME_OFFSET_LIK_POINTS` over +-3 sigma (within
    :data:`TIME_OFFSET_LIK_HALF_S`); where zero (the stamps as given) lies outside it and is
    more likely than every point of it, the acceleration consistency found a false peak (a
    periodic path repeats its accelerations: a simulated figure eight gave -447 ms for a
    drive with no offset) and the grid is laid around zero instead. The grid is moved on
    while its best point is at an end; then a
    parabola through the best point and its neighbours, and again three points around its
    peak at half the spacing, down to :data:`TIME_OFFSET_LIK_FINEST_S`. The 1-sigma is from
    the last parabola's curvature (times :data:`TIME_OFFSET_LIK_SIGMA_FACTOR`). ``usable``
    False (the acceleration consistency's estimate is kept) when the likelihood has no
    interior maximum."""
    from navcore.metrics import innovation_log_likelihood

    out: dict = {"usable": False}
    t_end = float(head_c.t_s[0]) + TIME_OFFSET_LIK_HEAD_S
    n = int(np.searchsorted(np.asarray(head_c.t_s), t_end))
    head = slice_imu(head_c, 0, max(n, 2))
    g = _gps_until(gps, float(head.t_s[-1]))
    if g is None or len(g.t_s) < 30:
        out["reason"] = "fewer than 30 fixes in the head"
        return out
    cache: dict[float, float] = {}
    fixes = 0

    def L(d: float) -> float:
        nonlocal fixes
        d = round(float(d), 6)
        if d not in cache:
            prep0 = _setup_once(shift_imu(head, d), g, config, mounting, initial)
            run = _first_pass(prep0)
            if run is None:
                cache[d] = -np.inf
            else:
                inn = run.innovations
                keep = _settled(np.asarray(inn.t_s, dtype=np.float64), g.t_s)
                sub = dataclasses.replace(inn, **{f.name: np.asarray(getattr(inn, f.name))[keep]
                                                  for f in dataclasses.fields(inn)})
                val, cnt = innovation_log_likelihood(sub)
                cache[d] = val if cnt >= 30 else -np.inf
                fixes = max(fixes, cnt)
        return cache[d]

    def parabola(x: list[float], y: list[float]):
        """(peak, second derivative) through three equally spaced points, or None."""
        den = y[2] - 2.0 * y[1] + y[0]
        h_ = x[1] - x[0]
        if not (np.all(np.isfinite(y)) and den < 0):
            return None
        return x[1] + 0.5 * h_ * (y[0] - y[2]) / den, den / (h_ * h_)

    lo, hi = TIME_OFFSET_LIK_HALF_S
    usable_est = bool(np.isfinite(est) and np.isfinite(sigma) and not at_edge)
    c = float(est) if usable_est else 0.0
    h = float(np.clip(3.0 * sigma, lo, hi)) if usable_est else hi
    step = 2.0 * h / (TIME_OFFSET_LIK_POINTS - 1)
    grid = list(c + step * (np.arange(TIME_OFFSET_LIK_POINTS) - (TIME_OFFSET_LIK_POINTS - 1) / 2))
    vals = [L(d) for d in grid]
    if c - h > 0.0 or c + h < 0.0:
        # the stamps as they are lie outside the grid: where they are more likely than every
        # point around the acceleration consistency's estimate, that estimate is a false
        # peak (a periodic path, e.g. a figure eight or circling flight, repeats its
        # accelerations), and the search is made around zero instead
        l0 = L(0.0)
        if l0 > max(vals):
            out["acceleration_consistency_rejected"] = (
                f"the likelihood at 0 ({l0:.1f}) is above every point around {c * 1e3:+.0f} ms ({max(vals):.1f})")
            h = hi
            step = 2.0 * h / (TIME_OFFSET_LIK_POINTS - 1)
            grid = list(step * (np.arange(TIME_OFFSET_LIK_POINTS) - (TIME_OFFSET_LIK_POINTS - 1) / 2))
            vals = [L(d) for d in grid]
    for _ in range(TIME_OFFSET_LIK_MOVES):
        j = int(np.argmax(vals))
        if 0 < j < len(grid) - 1:
            break
        if j == 0:
            grid.insert(0, grid[0] - step)
            vals.insert(0, L(grid[0]))
        else:
            grid.append(grid[-1] + step)
            vals.append(L(grid[-1]))
    j = int(np.argmax(vals))
    if not (0 < j < len(grid) - 1):
        out.update(reason="no interior maximum of the likelihood", grid_s=grid, log_likelihood=vals)
        return out
    x3 = grid[j - 1:j + 2]
    fit = parabola(x3, vals[j - 1:j + 2])
    while fit is not None and step > TIME_OFFSET_LIK_FINEST_S + 1e-12:
        step *= 0.5
        centre = float(np.clip(fit[0], x3[0], x3[2]))
        x3 = [centre - step, centre, centre + step]
        y3 = [L(x) for x in x3]
        k = int(np.argmax(y3))
        if k != 1:  # the best of the three at an end: centre on it
            x3 = [x3[k] - step, x3[k], x3[k] + step]
            y3 = [L(x) for x in x3]
        fit = parabola(x3, y3)
    out.update(grid_s=sorted(cache), log_likelihood=[cache[k] for k in sorted(cache)], fixes=int(fixes))
    if fit is None:
        out["reason"] = "the likelihood is flat at its maximum"
        return out
    peak, curv = fit
    out.update(usable=bool(x3[0] - step <= peak <= x3[2] + step), estimate_s=float(peak),
               sigma_s=float(TIME_OFFSET_LIK_SIGMA_FACTOR / np.sqrt(-curv)))
    if not out["usable"]:
        out["reason"] = "the parabola's peak is outside its points"
    return out


#: Mounting residual (car): slowest speed (m/s) and largest yaw rate (rad/s) of the samples
#: used, least time of them (s), and the smallest residual angle applied (rad).
MOUNT_MIN_SPEED_M_PER_S = 5.0
MOUNT_MAX_YAW_RATE_RAD_PER_S = np.deg2rad(3.0)
MOUNT_MIN_TIME_S = 20.0
MOUNT_MIN_ANGLE_RAD = np.deg2rad(0.1)
MOUNT_PASSES = 3


def mounting_residual(run, imu: ImuData) -> tuple[np.ndarray | None, dict]:
    """The rotation ``C_res`` (3, 3) from the processing frame to the frame in which a car's
    velocity is along x (the non-holonomic constraint's frame), from a filter pass (smoothed,
    :func:`_smoothed`; anything with a ``nav``): the mean
    direction ``u`` of the body-frame velocity ``C_bn v_n`` while driving straight
    (speed above :data:`MOUNT_MIN_SPEED_M_PER_S`, yaw rate below
    :data:`MOUNT_MAX_YAW_RATE_RAD_PER_S`) is the vehicle's forward axis; its yaw
    ``atan2(u_y, u_x)`` and pitch ``atan2(-u_z, |u_xy|)`` are the residual mounting angles
    (roll does not move the velocity and stays). None when fewer than
    :data:`MOUNT_MIN_TIME_S` of such driving or both angles below
    :data:`MOUNT_MIN_ANGLE_RAD`."""
    from navcore.ins.rotations import dcm_from_quat_batch

    info = {"applied": False, "seconds": 0.0}
    nav = run.nav
    v = np.asarray(nav.vel_n)[1:]
    q = np.asarray(nav.q_nb)[1:]
    dt = np.asarray(imu.dt_s)
    C_all = dcm_from_quat_batch(q)
    # the yaw rate about the local vertical (the IMU's z need not be vertical: a board on its side)
    wz = np.einsum("nj,nj->n", C_all[:, 2, :], np.asarray(imu.dtheta_b)) / dt
    sp = np.hypot(v[:, 0], v[:, 1])
    use = (sp > MOUNT_MIN_SPEED_M_PER_S) & (np.abs(wz) < MOUNT_MAX_YAW_RATE_RAD_PER_S)
    info["seconds"] = float(dt[use].sum())
    if info["seconds"] < MOUNT_MIN_TIME_S:
        return None, info
    C = C_all[use]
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


#: NHC point (car, :func:`nhc_point`): the slowest speed (m/s) of the samples used, how far
#: from a fix they may lie (s), the yaw rate above which a sample counts as turning (rad/s)
#: and the least turning time (s); the point is applied when its forward offset is at least
#: NHC_POINT_MIN_M and NHC_POINT_SIGMAS sigmas, and at most NHC_POINT_MAX_M.
NHC_POINT_MIN_SPEED_M_PER_S = 3.0
NHC_POINT_FIX_GAP_S = 1.0
NHC_POINT_TURN_RATE_RAD_PER_S = np.deg2rad(3.0)
NHC_POINT_MIN_TURN_S = 20.0
NHC_POINT_MIN_M = 0.2
NHC_POINT_SIGMAS = 3.0
NHC_POINT_MAX_M = 10.0


def nhc_point(run, imu: ImuData, gps_t: np.ndarray) -> tuple[np.ndarray | None, dict]:
    """Where a car's non-holonomic constraint holds, from a GNSS-aided pass (smoothed,
    :func:`_smoothed`): the point ``d`` (body axes, from the IMU) whose velocity
    ``v_b + omega x d`` has no sideways component.

    An IMU ahead of or behind the rear axle moves sideways in every turn:
    ``v_y = -omega_z d_x`` (plus ``omega_x d_z`` of the roll rate, small in a car, not
    estimated). With the GNSS-aided body velocity ``v_b = C_bn v_n`` while driving (speed
    above :data:`NHC_POINT_MIN_SPEED_M_PER_S`, within :data:`NHC_POINT_FIX_GAP_S` of a fix,
    so that no outage's constraint feeds its own estimate), ``v_y = a v_x - d_x omega_z`` is
    fitted by least squares (``a``: what is left of the mounting yaw). The sigma of ``d_x``
    counts one independent sample per second (the filter's velocity errors are correlated
    over seconds). Side slip, which grows with the lateral acceleration, is folded into the
    point: the constraint then holds where it holds best for this drive. Returns ``(d or
    None, info)``; None when the drive turns for less than :data:`NHC_POINT_MIN_TURN_S`, or
    ``d_x`` is below :data:`NHC_POINT_MIN_M` or :data:`NHC_POINT_SIGMAS` sigmas, or beyond
    :data:`NHC_POINT_MAX_M`."""
    from navcore.ins.rotations import dcm_from_quat_batch

    info = {"applied": False, "turning_s": 0.0}
    nav = run.nav
    v = np.asarray(nav.vel_n)[1:]
    t = np.asarray(imu.t_s)
    dt = np.asarray(imu.dt_s)
    gt = np.asarray(gps_t, dtype=np.float64)
    if gt.size == 0:
        return None, info
    j = np.clip(np.searchsorted(gt, t), 1, gt.size - 1) if gt.size > 1 else np.zeros(t.size, int)
    gap = np.minimum(np.abs(t - gt[j]), np.abs(t - gt[np.maximum(j - 1, 0)]))
    C = dcm_from_quat_batch(np.asarray(nav.q_nb)[1:])
    vb = np.einsum("nji,nj->ni", C, v)
    wz = np.asarray(imu.dtheta_b)[:, 2] / dt
    use = (np.hypot(v[:, 0], v[:, 1]) > NHC_POINT_MIN_SPEED_M_PER_S) & (gap <= NHC_POINT_FIX_GAP_S)
    info["turning_s"] = float(dt[use & (np.abs(wz) > NHC_POINT_TURN_RATE_RAD_PER_S)].sum())
    if info["turning_s"] < NHC_POINT_MIN_TURN_S:
        return None, info
    X = np.stack([vb[use, 0], wz[use]], axis=1)
    y = vb[use, 1]
    wts = dt[use]
    A = X * wts[:, None]
    N = X.T @ A
    try:
        coef = np.linalg.solve(N, A.T @ y)
        Ninv = np.linalg.inv(N)
    except np.linalg.LinAlgError:
        return None, info
    res = y - X @ coef
    seconds = float(wts.sum())
    var = float(np.sum(wts * res * res) / seconds)
    # weights in seconds: N / seconds is the per-second normal matrix, one sample a second
    sigma = float(np.sqrt(var * Ninv[1, 1]))
    d_x = -float(coef[1])
    info.update(forward_m=d_x, sigma_m=sigma, residual_m_per_s=float(np.sqrt(var)), seconds=seconds)
    if not (abs(d_x) >= NHC_POINT_MIN_M and abs(d_x) >= NHC_POINT_SIGMAS * sigma and abs(d_x) <= NHC_POINT_MAX_M):
        return None, info
    info["applied"] = True
    return np.array([d_x, 0.0, 0.0]), info


#: The mounting is estimated from a first pass that kept at least this share of the fixes.
MOUNT_MAX_REJECTED = 0.1


def _rejected_fraction(run) -> float:
    """Share of the GNSS position updates a filter pass rejected."""
    from navcore.engine.nav_types import MEAS_GPS_POS

    k = np.asarray(run.innovations.kind)
    pos = k == MEAS_GPS_POS
    if not np.any(pos):
        return 0.0
    return float(np.count_nonzero(pos & ~np.asarray(run.innovations.accepted, dtype=bool)) / np.count_nonzero(pos))


class _SmoothedPass:
    """A first pass with its navigation replaced by the RTS-smoothed one (``nav``)."""

    def __init__(self, nav) -> None:
        self.nav = nav


def _smoothed(run):
    """The first pass, its attitude smoothed (:func:`navcore.filters.smoother.smooth_run`):
    the mounting is a constant of the installation, so it is estimated from the whole
    recording's best attitude. The filter's heading wanders by its own uncertainty (a few
    tenths of a degree under a consumer gyro's bias instability), and the straight stretches
    do not average that out; the smoothed heading has a fraction of it. Falls back to the
    filter's attitude where the smoother cannot run."""
    from navcore.filters.smoother import smooth_run

    try:
        nav_s, _s, _P = smooth_run(run)
    except (ValueError, ZeroDivisionError, np.linalg.LinAlgError):
        return run
    return _SmoothedPass(nav_s)


def _estimate_time_offset(prep0: Prepared) -> tuple[float, dict]:
    """The time offset from a first ``ekf15`` pass over the prepared head."""
    from navcore.engine.timing import imu_time_offset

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
    elif al["heading_source"] in ("acceleration_match", "position_course"):
        hdg_sigma = float(al["heading_sigma_rad"])
    elif heading_known:
        hdg_sigma = float(np.max(config.gps_vel_sigma_m_per_s[:2])) / config.heading_speed_threshold_m_per_s
    else:
        hdg_sigma = np.pi
        yaw = 0.0
    if heading_known and not al["rest_found"] and al["heading_source"] != "given" and np.isfinite(al["heading_time_s"]):
        # without a rest the gyros that carried the heading back to the start have their
        # turn-on bias in it
        back = max(float(al["heading_time_s"]) - float(head_c.t_s[0] - head_c.dt_s[0]), 0.0)
        hdg_sigma = float(np.hypot(hdg_sigma, max(config.gyro_bias_sigma_rad_per_s, UNKNOWN_GYRO_BIAS_SIGMA_RAD_PER_S)
                                   * back))
    if "v_n" in initial:
        v0 = np.asarray(initial["v_n"], dtype=np.float64)
    elif al["rest_found"] or gps is None or len(gps.t_s) == 0 or not np.all(np.isfinite(gps.vel_n[0])):
        v0 = np.zeros(3)
    else:
        v0 = np.asarray(gps.vel_n[0], dtype=np.float64)
    moving = _moving_start(head_c, gps, al, initial, config)
    if moving is not None:
        lat, lon, h, v0, start_sigmas = moving
    init = dict(
        lat=float(lat), lon=float(lon), h=float(h), v_n=v0,
        roll=float(al["roll_rad"]), pitch=float(al["pitch_rad"]), yaw=float(yaw),
        q_nb=quat_from_euler(al["roll_rad"], al["pitch_rad"], yaw),
        gyro_bias_rad_per_s=np.asarray(al["gyro_bias_rad_per_s"], dtype=np.float64),
        accel_bias_m_per_s2=np.asarray(al["accel_bias_m_per_s2"], dtype=np.float64),
        heading_known=heading_known, heading_sigma_rad=float(hdg_sigma),
        gps_velocity_lag_s=float(al.get("gps_velocity_lag_s", 0.0)),
        # levelled on a rest: the tilt errors are the accelerometer biases over g
        levelled_at_rest=bool(al["rest_found"]) and moving is None,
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
    if moving is not None:
        sig = dict(init.get("sigmas", {}) or {})
        for k, v in start_sigmas.items():
            sig.setdefault(k, v)
        init["sigmas"] = sig
        events.append(Event(t_s=float(head_c.t_s[0]), kind="moving_start",
                            message=f"moving at the start ({np.hypot(v0[0], v0[1]):.1f} m/s at the first fix, "
                                    f"{al['moving_start_lag_s']:.2f} s after the first IMU sample): the start "
                                    f"position {'backed up along its velocity' if al['moving_start_backed_up'] else 'given its sigma'}"
                                    f", 1-sigma {np.max(start_sigmas['pos_m']):.1f} m and "
                                    f"{np.max(start_sigmas['vel_m_per_s']):.1f} m/s"))
    prep = Prepared(head_c, gps, config, C_vb, lever, al, events, None, init, dt0=dt0)
    if al["rest_found"]:
        sb = gyro_bias_sigma(prep)
        al["gyro_bias_sigma_rad_per_s"] = sb.tolist()
        events.append(Event(t_s=float(al["rest_end_s"]), kind="rest_quality",
                            message="gyro bias from the rest good to "
                                    f"{np.array2string(np.degrees(sb) * 3600.0, precision=1)} deg/h (1-sigma), "
                                    f"levelling to {np.degrees(init.get('tilt_sigma_rad', INITIAL_TILT_SIGMA_RAD)):.3f} deg"))
    return prep


#: A start in motion: the acceleration the first fix's velocity may be off by over the time
#: from the first IMU sample to that fix (m/s^2; a car's hard braking is ~8, its driving ~2),
#: and the longest such time over which the position is backed up along that velocity (s).
MOVING_START_ACCEL_M_PER_S2 = 3.0
MOVING_START_BACKUP_MAX_S = 5.0
#: A position-only receiver's start velocity: from the first fix to this many fixes later.
MOVING_START_POSITION_FIXES = 2


def _moving_start(head_c: ImuData, gps: GpsData | None, al: dict, initial: dict, config):
    """``(lat, lon, h, v0, sigmas)`` for a recording that starts moving (no rest, a first fix
    with a velocity above the heading speed threshold), or None.

    The navigation starts at the first IMU sample; the start position is the first fix's,
    which a vehicle reached ``dt`` later. Up to :data:`MOVING_START_BACKUP_MAX_S` it is
    backed up along the fix's velocity; beyond, it stays and its sigma covers the distance.
    The position and velocity sigmas cover an acceleration of
    :data:`MOVING_START_ACCEL_M_PER_S2` over ``dt`` (else the first fixes fall outside the
    gates: a simulated consumer-MEMS car whose recording began at 10 m/s lost 403 of 610
    fixes and diverged by kilometres)."""
    from navcore.ins.earth import meridian_radius, transverse_radius

    if al["rest_found"] or gps is None or len(gps.t_s) == 0 or "lat" in initial or "v_n" in initial:
        return None
    v = np.asarray(gps.vel_n[0], dtype=np.float64)
    lat, lon, h = float(al["lat_rad"]), float(al["lon_rad"]), float(al["h_m"])
    gp = np.asarray(gps.sigma_pos_ned_m[0], dtype=np.float64)
    gp = np.where(np.isfinite(gp), gp, np.asarray(config.gps_pos_sigma_m, dtype=np.float64))
    v_noise = 0.0
    if not np.all(np.isfinite(v[:2])):
        # a position-only receiver: the velocity of the first fixes' positions
        from navcore.ins.alignment import position_velocity

        pv, Ts = position_velocity(gps, MOVING_START_POSITION_FIXES, np.array([0]))
        T = float(Ts[0])
        if not (T > 0) or not np.all(np.isfinite(pv[0])):
            return None
        v = np.array([pv[0, 0], pv[0, 1], np.nan])
        v_noise = float(np.sqrt(2.0) * np.max(gp[:2]) / T)
    if np.hypot(v[0], v[1]) < config.heading_speed_threshold_m_per_s + 3.0 * v_noise:
        return None
    lag = max(float(gps.t_s[0]) - float(head_c.t_s[0] - head_c.dt_s[0]), 0.0)
    vd = float(v[2]) if np.isfinite(v[2]) else 0.0
    a = MOVING_START_ACCEL_M_PER_S2
    backed = lag <= MOVING_START_BACKUP_MAX_S
    if backed:
        lat -= float(v[0]) * lag / (float(meridian_radius(lat)) + h)
        lon -= float(v[1]) * lag / ((float(transverse_radius(lat)) + h) * np.cos(lat))
        h += vd * lag
        d = 0.5 * a * lag * lag
    else:
        d = np.hypot(v[0], v[1]) * lag
    if v_noise > 0.0:  # and the positions' velocity is a mean over the first fixes
        d = np.hypot(d, v_noise * lag)
    sig = {"pos_m": np.hypot(gp, d), "vel_m_per_s": np.full(3, max(0.1, a * lag, np.hypot(v_noise, a * 0.5 * T)
                                                                   if v_noise > 0.0 else 0.0))}
    al["moving_start_lag_s"] = lag
    al["moving_start_backed_up"] = backed
    return lat, lon, h, np.array([v[0], v[1], vd]), sig


class RestDetector:
    """Rest flags per IMU sample, window by window (step 4 of the module docstring).

    The samples are cut into windows of ``n`` samples (``static_detect_window_s`` at the
    nominal period ``dt0``) counted from the first sample; a window is quiet when its mean
    rate and specific force agree with the previous window's within the tolerances of
    :func:`navcore.ins.alignment.window_rest_stats` and no fix in it moves
    (:func:`navcore.ins.alignment.window_gps_slow`). The samples of a quiet window are at rest.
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
        Known initial values (see :func:`navcore.ins.alignment.align`); also ``v_n`` (3,),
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


__all__ = [
    "prepare",
    "Prepared",
    "RestDetector",
    "gyro_bias_sigma",
    "ALIGN_HEAD_S",
    "INITIAL_TILT_SIGMA_RAD",
    "INITIAL_VEL_SIGMA_M_PER_S",
    "UNKNOWN_GYRO_BIAS_SIGMA_RAD_PER_S",
]
