"""``insgps tune``: the noise model identified from the recording itself.

Three stages, each a source a tuned value can come from (written beside it in the config):

1. **Static Allan** (``static Allan``): the longest stretch the rest detector calls quiet gives
   the floor: the white-noise term ``Q`` of each axis from the floor of its power spectral
   density (:func:`navcore.imu.allan.white_noise_floor`: an idling engine's vibration lines
   and the bias instability, which the Allan deviation mixes into ``Q``, stay out of it), the
   Allan fit's ``Q`` where the PSD does not resolve it (a coarse quantizer), and the bias
   instability ``B`` of the overlapping Allan deviation (:mod:`navcore.imu.allan`) where the
   stretch resolves it.
   Vibration and motion in a moving vehicle raise the noise above this floor; a starting
   white noise below half of it (a configuration, or the defaults of the IMU the file names,
   that does not fit the device) is raised to it before the next stages (:func:`static_floor`).
   A starting accelerometer bias instability below half of the rest's Allan floor is a
   candidate of stage 3, kept where it wins there (:func:`cv_search`).
2. **Likelihood** (``likelihood``): the full-state EKF is run over the recording with the
   gyro and accelerometer white noise and the GNSS sigmas scaled; the scales that maximize
   the GNSS innovations' log-likelihood ``-1/2 sum (y^T S^-1 y + log det S)`` (coordinate
   search in log2 space, golden sections) are the estimates (Mehra, "Approaches to adaptive
   filtering", IEEE TAC 1972: the maximum-likelihood identification of the noise covariances
   from the innovations). The curvature of the log-likelihood at the optimum gives each
   scale's uncertainty; a scale whose likelihood is flat (sigma above a factor of two) is
   reported as not resolved by the data and left at its prior. The IMU white-noise scales
   must also hold up on the held-out windows of stage 3 (beat the starting values there by
   the rule of :func:`_cv_better`); where they do not, the starting values stay and the
   likelihood's estimate is reported beside them.
   Where the starting configuration is not this device's (stage 1 raised its white noise: it
   came from another IMU's defaults), a bias instability the rest does not resolve (the
   gyros' always: their instability shows at hundreds of seconds, and a rest at power-on is
   their warm-up) is estimated the same way, on a grid of factors 1/8-128 refined by golden
   sections (:func:`bias_likelihood`): the likelihood is flat below what the data can see and
   falls steeply above the truth. It is a noisy estimator over a recording of minutes: on the
   simulator's ``table2`` drives, whose starting values are the truth, it moved them 2-4 x
   (log-likelihood gains of 5-22), so a starting configuration that fits the device stays.
   A flat likelihood, or one largest at an end of the grid, is reported as not resolved;
   the estimate is kept unless the held-out windows drift more than 10 % further with it,
   and stage 3 leaves it alone (the windows' drift barely depends on a bias term, and the
   factor that minimizes it over 20 s windows is the one that hedges every model error: on
   the simulated datasheet drive, 4.6 x the true gyro term and then 2.3 x the true
   accelerometer term, where the likelihood gave 0.57 x and the rest 1.14 x).
3. **Cross-validation** (``cross-validation``): GNSS is withheld in windows while moving, as a
   user's outages would; the bias-instability scales the likelihood did not resolve, and
   on a car the non-holonomic constraint's sigma (applied in outages only), that minimize the RMS of the maximum horizontal error inside the windows
   against the withheld fixes (a candidate replaces the current values only when it beats
   them by 10 % and in more than half of the windows, and only with at least three windows:
   a shorter recording keeps the starting values; the search goes past the largest factor
   while it wins, :func:`cv_search`), with the withheld fixes inside the filter's 3-sigma at least
   :data:`MIN_CONTAINMENT` of the time, are chosen. The held-out drift before and after is
   reported. The withheld fixes never reach the filter (:func:`withhold`).

The IMU-to-GNSS time offset, a car's residual mounting and the GNSS velocity latency are the
processing's own estimates (``navcore.engine.prepare``); the tune reports them. Beside the
tuned values it reports the configuration a static Allan analysis alone gives and that
configuration's held-out drift (:func:`static_allan_config`). A ROS 2 bag is tuned as
``insgps process`` reads it (:func:`tune_input`).

Default processing: ``insgps process`` without a configuration does not tune (a tune runs
the filter some 100-120 times: ~6 s for 10 minutes of 64 Hz data, ``benchmarks/bench_tune.py``); it takes the generic
consumer-MEMS defaults with the white noise measured at rest. ``insgps tune run.mcap -o
imu.toml`` once per IMU, then ``insgps process --config imu.toml`` on its recordings.
"""

from __future__ import annotations

import math
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from navcore.metrics import innovation_log_likelihood  # noqa: F401  (the tune's objective)

#: Cross-validation windows: length (s), gap after each (s), at most this many.
CV_WINDOW_S = 20.0
CV_GAP_S = 40.0
CV_MAX_WINDOWS = 8
#: Smallest fraction of withheld fixes inside the 3-sigma horizontal ellipse (per axis) for a
#: candidate to count as consistent.
MIN_CONTAINMENT = 0.9
#: Search range of the scales (log2) and the golden-section tolerance (log2). The GNSS sigma
#: scale is searched over a narrower range: with 1 Hz fixes the likelihood trades it against
#: the IMU noise, and a receiver's own sigmas are right within a few times.
LOG2_RANGE = (-3.0, 3.0)
LOG2_RANGE_GNSS = (-2.0, 2.0)
LOG2_TOL = 0.15
#: A scale whose 1-sigma exceeds this factor is not resolved by the data.
MAX_RESOLVED_FACTOR = 2.0

LIKELIHOOD_PARAMS = ("gyro_white", "accel_white", "gnss_sigma")
CV_PARAMS = ("gyro_bias", "accel_bias")
#: Cross-validated after the bias terms on a car (the platform whose constraint it is): the
#: non-holonomic constraint's sigma. The constraint acts in outages only, where the GNSS
#: innovations cannot see it and the held-out windows do.
CV_PARAMS_CAR = ("nhc_sigma",)
CV_FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
#: When the largest factor wins, up to CV_EXTENSIONS more candidates, each CV_EXTENSION_STEP
#: times the last (8x -> 32x -> 128x).
CV_EXTENSIONS = 2
CV_EXTENSION_STEP = 4.0
#: Fewest held-out windows with which cross-validation may change a value (with fewer, one
#: lucky window would choose the noise model: the starting values stay).
CV_MIN_WINDOWS = 3
#: Least relative gain of the held-out objective for a candidate to replace the current one
#: (:func:`_cv_better`).
CV_MIN_GAIN = 0.1

#: Bias instabilities the likelihood estimates where the rest does not resolve them
#: (:func:`bias_likelihood`): a coarse grid of factors 2**k, k in BIAS_LOG2_GRID (a start from
#: another device's defaults can be 30-100x off), then golden sections around the best.
BIAS_LIKELIHOOD_PARAMS = ("gyro_bias", "accel_bias")
BIAS_LOG2_GRID = (-3, 7)
#: Least rise of the log-likelihood over the grid for the term to count as resolved (a
#: 95 % likelihood-ratio interval is 1.92 wide for one parameter).
BIAS_LIK_MIN_RISE = 2.0

_KEYS = {
    "gyro_white": "gyro_white_noise_rad_per_sqrt_s",
    "accel_white": "accel_white_noise_m_per_s_per_sqrt_s",
    "gyro_bias": "gyro_bias_instability_rad_per_s",
    "accel_bias": "accel_bias_instability_m_per_s2",
    "gnss_sigma": "gps_sigma_scale",
    "nhc_sigma": "nhc_sigma_m_per_s",
}


@dataclass
class TuneResult:
    """What :func:`tune_recording` found.

    scales : {param: factor on the starting configuration}; sigmas : {param: 1-sigma of the
    factor as a factor (e.g. 1.3 = +-30 %), None where not resolved}; sources : {config key:
    where its value came from}; config : the tuned values ``{section: {key: value}}``;
    before / after : held-out figures (``cv_rms_max_h_m``, ``containment``, ``nis_mean``);
    windows : the cross-validation windows (s from the recording's start); estimated : the
    time offset, mounting and velocity latency of the processing; runs, seconds;
    static_config / static_sources / static_only : the configuration from the static Allan
    alone (:func:`static_allan_config`), where each of its values came from, and its
    held-out figures (the comparison a user of a static-log noise model makes).
    """

    scales: dict[str, float]
    sigmas: dict[str, float | None]
    sources: dict[str, str]
    config: dict[str, dict]
    before: dict[str, float]
    after: dict[str, float]
    windows: list[tuple[float, float]]
    static: dict = field(default_factory=dict)
    estimated: dict = field(default_factory=dict)
    runs: int = 0
    seconds: float = 0.0
    static_config: dict = field(default_factory=dict)
    static_sources: dict = field(default_factory=dict)
    static_only: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"scales": self.scales, "sigmas": self.sigmas, "sources": self.sources, "config": self.config,
                "before": self.before, "after": self.after, "windows": [list(w) for w in self.windows],
                "static": self.static, "estimated": self.estimated, "runs": self.runs, "seconds": self.seconds,
                "static_config": self.static_config, "static_only": self.static_only}


# ------------------------------------------------------------------------------- pieces
def cv_windows(gps, length_s: float = CV_WINDOW_S, gap_s: float = CV_GAP_S, max_windows: int = CV_MAX_WINDOWS):
    """Windows ``(start, end)`` (s) of ``length_s`` with fixes all through them, starting at a
    moving fix (GNSS speed above 1 m/s from the fixes' velocity or position differences), at
    least ``gap_s`` apart and 30 s after the first fix; at most ``max_windows``, spread over
    the recording."""
    t = np.asarray(gps.t_s, dtype=np.float64)
    if t.size < 10:
        return []
    v = np.asarray(gps.vel_n, dtype=np.float64)
    sp = np.hypot(v[:, 0], v[:, 1])
    pd = np.zeros(t.size)
    dn = np.diff(np.asarray(gps.lat_rad)) * 6.371e6
    de = np.diff(np.asarray(gps.lon_rad)) * 6.371e6 * np.cos(np.asarray(gps.lat_rad)[1:])
    pd[1:] = np.hypot(dn, de) / np.maximum(np.diff(t), 1e-3)
    sp = np.where(np.isfinite(sp), sp, pd)
    step = float(np.median(np.diff(t)))
    out = []
    t_next = t[0] + 30.0
    for i in range(t.size):
        if t[i] < t_next or sp[i] < 1.0:
            continue
        j = int(np.searchsorted(t, t[i] + length_s))
        if j >= t.size or np.any(np.diff(t[i:j + 1]) > 1.5 * step):
            continue
        out.append((float(t[i]), float(t[i] + length_s)))
        t_next = t[i] + length_s + gap_s
    if len(out) > max_windows:
        keep = np.linspace(0, len(out) - 1, max_windows).round().astype(int)
        out = [out[k] for k in keep]
    return out


def withhold(gps, windows):
    """``(gps without the fixes strictly inside the windows, mask of the withheld fixes)``."""
    from navcore.engine.nav_types import GpsData

    t = np.asarray(gps.t_s, dtype=np.float64)
    mask = np.zeros(t.size, dtype=bool)
    for a, b in windows:
        mask |= (t > a) & (t < b)
    k = ~mask
    g = GpsData(t_s=t[k], lat_rad=np.asarray(gps.lat_rad)[k], lon_rad=np.asarray(gps.lon_rad)[k],
                height_m=np.asarray(gps.height_m)[k], vel_n=np.asarray(gps.vel_n)[k],
                sigma_pos_ned_m=np.asarray(gps.sigma_pos_ned_m)[k],
                sigma_vel_ned_m_per_s=np.asarray(gps.sigma_vel_ned_m_per_s)[k])
    return g, mask


def _golden(f, lo, hi, tol):
    """Minimum of ``f`` on ``[lo, hi]`` by golden sections; ``(x, f(x), evaluations)``."""
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    cache = {c: fc, d: fd}
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = cache.setdefault(c, f(c))
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = cache.setdefault(d, f(d))
    x = (a + b) / 2.0
    fx = cache.setdefault(x, f(x))
    best = min(cache, key=cache.get)
    return best, cache[best], cache


def _curvature_factor(cache: dict) -> float | None:
    """1-sigma of a log2 scale as a factor, from the curvature of ``-L`` (``cache``: log2
    scale -> -log-likelihood) at its minimum: a parabola through the nearest points; None
    where the curvature is not positive (flat)."""
    xs = np.array(sorted(x for x in cache if np.isfinite(cache[x])))
    if xs.size < 3:
        return None
    k = int(np.argmin([cache[x] for x in xs]))
    k = min(max(k, 1), xs.size - 2)
    x3, y3 = xs[k - 1:k + 2], np.array([cache[x] for x in xs[k - 1:k + 2]])
    a = np.polyfit(x3, y3, 2)[0]
    return float(2.0 ** (1.0 / math.sqrt(2.0 * a))) if a > 0 else None


def bias_likelihood(runner, scales: dict, p: str, windows) -> dict:
    """Stage 2b for a bias instability ``p`` that the rest does not resolve: its maximum-
    likelihood factor over the GNSS innovations (as for the white noise, Mehra 1972),
    cross-checked on the held-out windows.

    The log-likelihood is evaluated on the factors ``2**k`` of :data:`BIAS_LOG2_GRID` (it is
    flat below what the data can see and falls steeply above the truth: on a simulated
    datasheet drive with every other term true, the gyro term's log-likelihood is within 1.9
    of its maximum from 1/8 to 1x the truth and 23 below it at 4x), then refined by golden
    sections within one step of the best. Not resolved: a rise over the grid below
    :data:`BIAS_LIK_MIN_RISE`, or the best at either end of the grid. An axis the starting
    configuration leaves at 0 (the paper's Table II names no x-gyro term) takes the largest
    of the others first: the axes of one triad share their process. The estimate is kept
    only when the held-out drift with it is no more than :data:`CV_MIN_GAIN` worse than
    without it (the windows barely see a bias term; they guard against a likelihood that a
    model error has pulled off), which needs :data:`CV_MIN_WINDOWS` windows.

    When kept, ``scales[p]`` and ``runner.base`` (the filled axes) are updated. Returns a
    report: the grid's ``factors`` and ``log_likelihood``, ``resolved``, ``kept``, ``factor``
    (of the starting value, axes filled), ``sigma_factor``, ``filled_axes`` and ``reason``
    (why not kept).
    """
    base0 = runner.base
    cur = np.broadcast_to(np.asarray(getattr(base0, _KEYS[p]), dtype=float), (3,)).copy()
    rep: dict = {"resolved": False, "kept": False, "filled_axes": ""}
    if not np.any(cur > 0):
        rep["reason"] = "the starting value is 0 on every axis"
        return rep
    if np.any(cur <= 0):
        rep["filled_axes"] = "".join(a for a, c in zip("xyz", cur) if c <= 0)
        cur = np.where(cur > 0, cur, cur.max())
    base1 = base0.replace(**{_KEYS[p]: cur})

    def loglik(l2: float) -> float:
        s = dict(scales)
        s[p] = scales[p] * 2.0 ** l2
        return runner.likelihood(s)

    runner.base = base1
    try:
        grid = [float(k) for k in range(BIAS_LOG2_GRID[0], BIAS_LOG2_GRID[1] + 1)]
        vals = {g: loglik(g) for g in grid}
        rep["factors"] = [2.0 ** g for g in grid]
        rep["log_likelihood"] = [vals[g] for g in grid]
        fin = [v for v in vals.values() if np.isfinite(v)]
        rise = (max(fin) - min(fin)) if fin else 0.0
        if rise < BIAS_LIK_MIN_RISE:
            rep["reason"] = (f"flat (it changes by {rise:.2g} over factors "
                             f"{2.0 ** grid[0]:g}-{2.0 ** grid[-1]:g})")
            return rep
        best = max((g for g in grid if np.isfinite(vals[g])), key=lambda g: vals[g])
        if best in (grid[0], grid[-1]):
            rep["reason"] = f"largest at the end of the range (factor {2.0 ** best:g})"
            return rep
        l2, _f, cache = _golden(lambda x: -loglik(x), best - 1.0, best + 1.0, LOG2_TOL)
        cache.update({g: -vals[g] for g in grid if abs(g - best) <= 1.0 and np.isfinite(vals[g])})
        l2 = min(cache, key=cache.get)
        rep.update(resolved=True, factor=float(2.0 ** l2), sigma_factor=_curvature_factor(cache))
        if len(windows) < CV_MIN_WINDOWS:
            rep["reason"] = (f"its factor {2.0 ** l2:.3g} could not be cross-checked ({len(windows)} held-out "
                             f"window(s), {CV_MIN_WINDOWS} needed)")
            return rep
        s_new = dict(scales)
        s_new[p] = scales[p] * 2.0 ** l2
        h_new = runner.held_out(s_new, windows)
        runner.base = base0
        h_old = runner.held_out(scales, windows)
        o_new, o_old = _cv_objective(h_new), _cv_objective(h_old)
        rep.update(held_out_m=float(o_new), held_out_before_m=float(o_old))
        if not o_new <= (1.0 + CV_MIN_GAIN) * o_old:
            rep["reason"] = (f"its factor {2.0 ** l2:.3g} did not hold up on the held-out windows "
                             f"({o_new:.3g} m against {o_old:.3g} m without it)")
            return rep
        rep["kept"] = True
        scales[p] = s_new[p]
        base0 = base1
        return rep
    finally:
        runner.base = base0


# ------------------------------------------------------------------------------- the tune
class _Runner:
    """Runs the full-state EKF on the prepared recording with scaled noise terms."""

    def __init__(self, prep, deadline: float | None, say: Callable[[str], None]):
        self.prep = prep
        self.base = prep.config
        self.gps = prep.gps
        self.deadline = deadline
        self.say = say
        self.runs = 0

    def config(self, scales: dict[str, float]):
        c = self.base
        kw = {}
        for p in ("gyro_white", "accel_white", "gyro_bias", "accel_bias", "nhc_sigma"):
            if scales.get(p, 1.0) != 1.0:
                kw[_KEYS[p]] = np.asarray(getattr(c, _KEYS[p])) * scales[p]
        if scales.get("gnss_sigma", 1.0) != 1.0:
            kw["gps_sigma_scale"] = c.gps_sigma_scale * scales["gnss_sigma"]
        return c.replace(**kw) if kw else c

    def run(self, scales: dict[str, float], gps=None, config=None):
        """``ekf15`` with the scaled base (or ``config`` when given) over ``gps`` (default all fixes)."""
        from navcore.engine.prepare import run_prepared_with

        if self.deadline is not None and time.monotonic() > self.deadline:
            raise TimeoutError
        self.runs += 1
        return run_prepared_with("ekf15", self.prep, config=self.config(scales) if config is None else config,
                                 gps=self.gps if gps is None else gps)

    def likelihood(self, scales) -> float:
        try:
            r = self.run(scales)
        except (ValueError, ZeroDivisionError):
            return -np.inf
        return innovation_log_likelihood(r.innovations)[0]

    def held_out(self, scales, windows, config=None) -> dict:
        """Drift and containment in the ``windows`` with GNSS withheld there (``config``
        instead of the scaled base when given)."""
        g, mask = withhold(self.gps, windows)
        try:
            r = self.run(scales, gps=g, config=config)
        except (ValueError, ZeroDivisionError):
            return {"cv_rms_max_h_m": float("inf"), "containment": 0.0}
        nav = r.nav
        t_all = np.asarray(self.gps.t_s)[mask]
        t = np.asarray(nav.t_s)
        lat = np.interp(t_all, t, nav.lat_rad)
        lon = np.interp(t_all, t, nav.lon_rad)
        en = (lat - np.asarray(self.gps.lat_rad)[mask]) * 6.371e6
        ee = (lon - np.asarray(self.gps.lon_rad)[mask]) * 6.371e6 * np.cos(lat)
        sp = np.asarray(nav.sigma_pos_ned_m)
        sn = np.interp(t_all, t, sp[:, 0])
        se = np.interp(t_all, t, sp[:, 1])
        fix_sig = np.asarray(self.gps.sigma_pos_ned_m)[mask][:, :2]
        fix_sig = np.where(np.isfinite(fix_sig), fix_sig, self.base.gps_pos_sigma_m[:2]) * self.base.gps_sigma_scale
        inside = (np.abs(en) <= 3.0 * np.hypot(sn, fix_sig[:, 0])) & (np.abs(ee) <= 3.0 * np.hypot(se, fix_sig[:, 1]))
        eh = np.hypot(en, ee)
        mx = [float(eh[(t_all > a) & (t_all < b)].max()) for a, b in windows if np.any((t_all > a) & (t_all < b))]
        return {"cv_rms_max_h_m": float(np.sqrt(np.mean(np.square(mx)))) if mx else float("nan"),
                "containment": float(inside.mean()) if inside.size else float("nan"),
                "max_h_per_window_m": mx}


def _cv_better(cand: dict, ref: dict) -> bool:
    """True when the held-out figures ``cand`` beat ``ref`` by more than the windows' own
    scatter can give: the objective lower by :data:`CV_MIN_GAIN` and the maximum error lower
    in more than half of the windows (a paired comparison; with a handful of 20 s windows one
    lucky window must not choose the noise model)."""
    a, b = _cv_objective(cand), _cv_objective(ref)
    if not (a < (1.0 - CV_MIN_GAIN) * b):
        return False
    xa, xb = cand.get("max_h_per_window_m") or [], ref.get("max_h_per_window_m") or []
    if len(xa) != len(xb) or not xa:
        return True
    wins = sum(1 for x, y in zip(xa, xb) if x < y)
    return wins > len(xa) / 2.0


def _cv_objective(h: dict) -> float:
    v = h["cv_rms_max_h_m"]
    if not np.isfinite(v):
        return float("inf")
    c = h["containment"]
    return v * (1.0 + 4.0 * max(0.0, MIN_CONTAINMENT - c)) if np.isfinite(c) else v


#: Shortest rest stretch the static Allan stage uses (s): the white noise at tau = 1 s from
#: 15 s of data has ~15 independent clusters, good to ~20 % (IEEE Std 952-1997 Annex C).
STATIC_MIN_REST_S = 15.0


def static_allan(prep) -> dict:
    """White noise (and bias instability where resolved) per axis from the longest rest
    stretch of the prepared recording; {} when the recording has no stretch of at least
    :data:`STATIC_MIN_REST_S`.

    The white noise is the PSD floor (:func:`navcore.imu.allan.white_noise_floor`) where it
    is resolved, else the Allan fit's ``Q`` (``{sensor}_white_method``: "psd", "allan" or
    "none" per axis); the bias instability is the Allan fit's ``B`` (:mod:`navcore.imu.allan`).
    On the simulator's ``datasheet`` and ``consumer`` drives (an idling engine's 25 Hz line
    at rest) the Allan fit resolved no accelerometer white noise; the PSD floor was 0.74-1.10
    of the truth on every axis (seeds 0 and 1, the first 15, 20, 30 s and all 60 s of the
    rest)."""
    from navcore.imu.allan import AllanInputError, allan_deviation, fit_allan_terms, white_noise_floor

    rest = np.asarray(prep.rest_flag, dtype=bool)
    if rest.size == 0 or not rest.any():
        return {}
    d = np.diff(np.concatenate([[0], rest.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    j = int(np.argmax(ends - starts))
    i0, i1 = int(starts[j]), int(ends[j])
    dt = float(np.median(np.asarray(prep.imu.dt_s)[i0:i1]))
    if (i1 - i0) * dt < STATIC_MIN_REST_S:
        return {}
    out = {"stretch_s": [float(prep.imu.t_s[i0] - dt), float(prep.imu.t_s[i1 - 1])]}
    for sensor, arr in (("gyro", prep.imu.dtheta_b), ("accel", prep.imu.dv_b)):
        q, b, qsrc = [], [], []
        for axis in range(3):
            x = np.asarray(arr)[i0:i1, axis]
            floor = white_noise_floor(x, dt)
            try:
                fit = fit_allan_terms(allan_deviation(x - x.mean(), dt))
                q_allan = fit.coeffs.Q if fit.coeffs.Q is not None else float("nan")
                b.append(fit.coeffs.B if fit.coeffs.B is not None else float("nan"))
            except AllanInputError:
                q_allan = float("nan")
                b.append(float("nan"))
            q.append(floor if floor is not None else q_allan)
            qsrc.append("psd" if floor is not None else ("allan" if np.isfinite(q_allan) else "none"))
        out[f"{sensor}_white"] = q
        out[f"{sensor}_white_method"] = qsrc
        out[f"{sensor}_bias"] = b
    return out


#: stage 1: a starting white-noise value below 1/STATIC_FLOOR_FACTOR of the static Allan
#: estimate is raised to it (the Allan white-noise term of a 20 s rest at 50-200 Hz is good to
#: some 10-20 %, IEEE Std 952-1997 Annex C: a factor of two is no estimation error)
STATIC_FLOOR_FACTOR = 2.0
#: the terms the rest's Allan deviation may raise: the white noise (stage 1) and the
#: accelerometers' bias instability (a candidate of stage 3). Not the gyros' bias
#: instability: a rest at power-on is the gyros' warm-up, whose drift the device does not
#: show later (the UAV kit: a rest floor of 3590 deg/h on x, 72x the start, while the
#: filter's in-flight estimate of that bias stays within 13 deg/h over 270 s).
FLOOR_TERMS = ("gyro_white", "accel_white", "accel_bias")


def _floor_values(static: dict, p: str) -> np.ndarray | None:
    """The per-axis floor of term ``p`` from the rest's Allan fit, or None.

    A white-noise term must be resolved on all three axes: under a coarse quantizer a
    white-noise term found on some axes only has been spurious (the BP3010 accelerometers
    of the ``table2`` drives: 46-63x the true value on two axes, none on the third). A bias
    instability floor resolved on some axes is taken for the others at the smallest resolved
    value (the axes of one triad share their process; the smallest is the conservative
    floor): the gravity axis often shows none in a short rest."""
    fl = np.asarray(static.get(p, []), dtype=float)
    if fl.shape != (3,):
        return None
    ok = np.isfinite(fl) & (fl > 0)
    if p.endswith("_white"):
        return fl if ok.all() else None
    if not ok.any():
        return None
    return np.where(ok, fl, float(np.min(fl[ok])))


def static_floor(config, static: dict) -> dict:
    """``{param: (raised per-axis values, factors)}`` for the white-noise and bias-instability
    terms of ``config`` that the rest stretch's Allan deviation (:func:`static_allan`) shows to
    be too small: on an axis below ``1 / STATIC_FLOOR_FACTOR`` of the rest's value
    (:func:`_floor_values`), the value is raised to it (the floor: motion, vibration and
    temperature only add noise). {} when nothing is raised."""
    out = {}
    for p in FLOOR_TERMS:
        fl = _floor_values(static, p)
        if fl is None:
            continue
        cur = np.broadcast_to(np.asarray(getattr(config, _KEYS[p]), dtype=float), (3,))
        low = fl > STATIC_FLOOR_FACTOR * cur
        if np.any(low):
            new = np.where(low, fl, cur)
            out[p] = (new, (new / np.where(cur > 0, cur, np.nan)).tolist())
    return out


def static_allan_config(config, static: dict) -> tuple[dict, dict]:
    """The configuration a static Allan analysis alone gives (what users of INS/GNSS filters
    are told to do: ARW / VRW and bias instability from the Allan deviation of a static
    log, e.g. IEEE Std 952-1997 Annex C; KF-GINS's examples): the four noise terms of the
    rest's Allan fit (:func:`static_allan`) on every axis that resolves them, the starting
    ``config``'s value on the others; nothing else changes.

    Returns ``({"noise": {key: [x, y, z], "noise_from_rest": False}}, {key: source})``;
    ``({}, {})`` when the recording has no rest long enough.
    """
    if not static:
        return {}, {}
    noise: dict = {}
    sources: dict = {}
    for p in ("gyro_white", "accel_white", "gyro_bias", "accel_bias"):
        start = np.asarray(getattr(config, _KEYS[p]), dtype=float).reshape(3)
        fl = np.asarray(static.get(p, [np.nan] * 3), dtype=float).reshape(3)
        ok = np.isfinite(fl) & (fl > 0.0)
        noise[_KEYS[p]] = np.where(ok, fl, start).tolist()
        axes = "".join(a for a, k in zip("xyz", ok) if k)
        sources[_KEYS[p]] = ("static Allan" + ("" if ok.all() else f" on {axes}, default on the others")
                             if ok.any() else "default (not resolved by the rest's Allan deviation)")
    noise["noise_from_rest"] = False
    sources["noise_from_rest"] = "the white noise is given explicitly"
    noise["bias_correlation_time_s"] = float(config.bias_correlation_time_s)
    return {"noise": noise}, sources


def cv_search(runner, scales: dict, p: str, windows, floor=None, report: dict | None = None) -> tuple[float, bool]:
    """Stage 3 for one bias term ``p``: ``(best scale, floor kept)``.

    ``floor`` (per-axis values or None) is the rest's Allan floor, tried first against the
    current values and, when it wins (:func:`_cv_better`), made the runner's base. Then the
    factors :data:`CV_FACTORS` of the current scale; while the largest one wins, up to
    :data:`CV_EXTENSIONS` more, each :data:`CV_EXTENSION_STEP` times the last (a start from
    another device's datasheet can be 30-100x too small). A candidate replaces the best only
    when it beats it (:func:`_cv_better`).

    ``report`` (a dict, filled when given): ``factors`` tried and their ``objective_m``
    (:func:`_cv_objective`), and ``resolved``: False when no factor changed the held-out
    objective by :data:`CV_MIN_GAIN` of the starting one's either way (the windows cannot
    tell the values apart: the term is not resolved by the data)."""
    best_h, best_s = runner.held_out(scales, windows), scales[p]
    start_obj = _cv_objective(best_h)
    tried: list[tuple[float, float]] = []
    kept = False
    if floor is not None:
        base0 = runner.base
        runner.base = base0.replace(**{_KEYS[p]: np.asarray(floor, dtype=float) / scales[p]})
        h = runner.held_out(scales, windows)
        kept = _cv_better(h, best_h)
        if kept:
            best_h = h
        else:
            runner.base = base0

    def trial(f):
        nonlocal best_h, best_s
        s = dict(scales)
        s[p] = scales[p] * f
        h = runner.held_out(s, windows)
        tried.append((float(f), _cv_objective(h)))
        if _cv_better(h, best_h):
            best_h, best_s = h, s[p]

    for f in CV_FACTORS:
        if f != 1.0:
            trial(f)
    f = CV_FACTORS[-1]
    for _ext in range(CV_EXTENSIONS):
        if best_s != scales[p] * f:
            break
        f *= CV_EXTENSION_STEP
        trial(f)
    if report is not None:
        rel = [abs(o - start_obj) / start_obj for _f, o in tried if np.isfinite(o)] if start_obj > 0 else []
        report.update(factors=[f_ for f_, _o in tried], objective_m=[o for _f, o in tried],
                      start_objective_m=start_obj, max_change=float(max(rel)) if rel else float("nan"),
                      resolved=bool(kept or best_s != scales[p] or (rel and max(rel) > CV_MIN_GAIN)))
    return best_s, kept


@contextmanager
def tune_input(path: str | Path, *, imu_topic: str | None = None, gps_topic: str | None = None,
               velocity_topic: str | None = None):
    """The recording to tune, as a context: ``(path, None)`` for an ingested recording; for a
    ROS 2 bag (a rosbag2 folder or its lone ``.mcap``, :func:`pipeline.ros2.bag.is_ros2_bag`)
    its IMU and GNSS converted into a temporary recording (the system's temporary folder,
    removed on exit; the bag is only read) and the conversion report, as ``insgps process``
    converts a bag."""
    from pipeline.ros2.bag import bag_files, convert_bag, is_ros2_bag

    if Path(path).is_dir():
        bag_files(path)  # a folder is a bag or an error naming it (no metadata.yaml)
    if not is_ros2_bag(path):
        yield Path(path), None
        return
    with tempfile.TemporaryDirectory(prefix="insgps-tune-") as tmp:
        conv = Path(tmp) / "converted.mcap"
        report = convert_bag(path, conv, imu_topic=imu_topic, gps_topic=gps_topic, velocity_topic=velocity_topic)
        yield conv, report


def tune_recording(path: str | Path, *, config_path: str | Path | None = None, budget_s: float | None = None,
                   progress: Callable[[str, float], None] | None = None, windows=None,
                   imu_topic: str | None = None, gps_topic: str | None = None,
                   velocity_topic: str | None = None) -> TuneResult:
    """Tune the noise model of a recording (module docstring).

    Parameters
    ----------
    path : recording (ingested MCAP) or ROS 2 bag (:func:`tune_input`).
    config_path : a starting configuration (default: the recording's defaults).
    budget_s : stop searching after this many seconds (the best so far is kept).
    progress : ``progress(stage, fraction)``.
    windows : cross-validation windows (s from the start), default :func:`cv_windows`.
    imu_topic, gps_topic, velocity_topic : a ROS 2 bag's topics, when it has several.
    """
    t_start = time.monotonic()
    with tune_input(path, imu_topic=imu_topic, gps_topic=gps_topic, velocity_topic=velocity_topic) as (rec, _r):
        return _tune_mcap(rec, t_start, config_path=config_path, budget_s=budget_s, progress=progress,
                          windows=windows)


def _tune_mcap(path: Path, t_start: float, *, config_path, budget_s, progress, windows) -> TuneResult:
    from navcore.engine.prepare import prepare

    from pipeline.errors import RecordingError
    from pipeline.processing.config import _filter_config, load_config
    from pipeline.processing.inputs import read_engine_inputs

    doc, _text = load_config(config_path)
    inputs, recording = read_engine_inputs(path, doc)
    config = _filter_config(doc, config_path, recording.metadata)
    try:
        prep = prepare(inputs.imu, inputs.gps, config, inputs.mounting)
    except ValueError as e:
        raise RecordingError(f"cannot tune: {e}", path=path) from e
    left = None if budget_s is None else max(float(budget_s) - (time.monotonic() - t_start), 0.0)
    res = tune_prepared(prep, budget_s=left, progress=progress, windows=windows)
    res.seconds = time.monotonic() - t_start
    return res


def tune_prepared(prep, *, budget_s: float | None = None, progress: Callable[[str, float], None] | None = None,
                  windows=None) -> TuneResult:
    """:func:`tune_recording` on inputs already prepared (:func:`navcore.engine.prepare.prepare`)."""
    t_start = time.monotonic()
    say = progress or (lambda stage, frac: None)
    deadline = None if budget_s is None else t_start + float(budget_s)
    runner = _Runner(prep, None, say)  # the budget bounds the search, not the before/after runs
    is_car = prep.alignment.get("platform", "car") == "car"
    cv_params = CV_PARAMS + (CV_PARAMS_CAR if is_car else ())
    scales = {p: 1.0 for p in LIKELIHOOD_PARAMS + CV_PARAMS + CV_PARAMS_CAR}
    sigmas: dict[str, float | None] = {p: None for p in scales}
    static = static_allan(prep)
    windows = cv_windows(prep.gps) if windows is None else list(windows)
    say("cross-validation (before)", 0.0)
    before = runner.held_out(scales, windows) if windows else {}
    before["log_likelihood"] = runner.likelihood(scales)
    floor_all = static_floor(prep.config, static)
    # stage 1: a starting white noise the device exceeds at rest cannot be right; a bias
    # instability floor is only a candidate of stage 3 (a rest with small motions or a
    # temperature transient shows a floor the device does not have in motion)
    floor = {p: v for p, v in floor_all.items() if p.endswith("_white")}
    bias_floor = {p: v for p, v in floor_all.items() if p in CV_PARAMS}
    floor_kept: dict[str, bool] = {}
    if floor:
        runner.base = prep.config.replace(**{_KEYS[p]: v for p, (v, _r) in floor.items()})
    timed_out = False
    at_edge: dict[str, bool] = {}
    gnss_estimate = None
    rejected: dict[str, float] = {}
    cv_reports: dict[str, dict] = {}
    bias_lik: dict[str, dict] = {}
    runner.deadline = deadline
    try:
        # stage 1b: a bias-instability floor of the rest is tried before the likelihood too,
        # on the raised white noise: the likelihood scales the white noise with the bias terms
        # held, and a white noise inflated to stand in for a too small bias instability would
        # hide the floor's gain in stage 3 (the datasheet drives: accelerometer white noise
        # x24 with the starting bias instability, x1 with the rest's)
        if len(windows) >= CV_MIN_WINDOWS:
            for p in list(bias_floor):
                say(f"static floor: {p}", 0.0)
                h_cur = runner.held_out(scales, windows)
                base0 = runner.base
                runner.base = base0.replace(**{_KEYS[p]: np.asarray(bias_floor[p][0], dtype=float)})
                if _cv_better(runner.held_out(scales, windows), h_cur):
                    floor_kept[p] = True
                    del bias_floor[p]
                else:
                    runner.base = base0
        # stage 2: likelihood, coordinate search in log2 space, two sweeps
        n_steps = 2 * len(LIKELIHOOD_PARAMS)
        step = 0
        for _sweep in range(2):
            for p in LIKELIHOOD_PARAMS:
                say(f"likelihood: {p}", step / (n_steps + len(cv_params)))
                step += 1

                def neg(l2, p=p):
                    s = dict(scales)
                    s[p] = scales[p] * 2.0**l2
                    return -runner.likelihood(s)

                rng = LOG2_RANGE_GNSS if p == "gnss_sigma" else LOG2_RANGE
                l2, _f, cache = _golden(neg, *rng, LOG2_TOL)
                if abs(l2) > 1e-9:
                    scales[p] *= 2.0**l2
                at_edge[p] = min(l2 - rng[0], rng[1] - l2) < 2 * LOG2_TOL
                # curvature of -L at the optimum (log2 units)
                sigmas[p] = _curvature_factor(cache)
        # the GNSS sigmas are never scaled below the receiver's own (or the fix quality's):
        # at 1 Hz the likelihood trades them against the IMU noise, and sigmas below the
        # fixes' real scatter turn clean fixes into rejections; the estimate is reported
        gnss_estimate = scales["gnss_sigma"]
        scales["gnss_sigma"] = max(1.0, scales["gnss_sigma"])
        for p in LIKELIHOOD_PARAMS:
            if (sigmas[p] is not None and sigmas[p] > MAX_RESOLVED_FACTOR) or at_edge.get(p):
                # flat, or the optimum at the edge of the range: not resolved; the prior stays
                sigmas[p] = None
                if at_edge.get(p):
                    scales[p] = 1.0
        # the likelihood's IMU white noise must hold up on the held-out windows: where it
        # drifts further there than the starting values (or beats them only by chance,
        # _cv_better), the starting values stay and the estimate is reported
        if any(scales[p] != 1.0 for p in ("gyro_white", "accel_white")):
            start = {p: (scales[p] if p not in ("gyro_white", "accel_white") else 1.0) for p in scales}
            keep = False
            if len(windows) >= CV_MIN_WINDOWS:
                h_lik, h_start = runner.held_out(scales, windows), runner.held_out(start, windows)
                keep = _cv_objective(h_lik) <= _cv_objective(h_start) and _cv_better(h_lik, h_start)
            if not keep:
                for p in ("gyro_white", "accel_white"):
                    if scales[p] != 1.0:
                        rejected[p] = scales[p]
                        scales[p] = 1.0
        # stage 2b: the bias instabilities the rest does not resolve, by their likelihood, where
        # the starting configuration is not this device's (stage 1 raised its white noise)
        for p in BIAS_LIKELIHOOD_PARAMS if floor else ():
            if p in FLOOR_TERMS and _floor_values(static, p) is not None:
                continue  # the rest's Allan floor gives it (stage 1), the windows check it (stage 3)
            say(f"likelihood: {p}", n_steps / (n_steps + len(cv_params)))
            bias_lik[p] = bias_likelihood(runner, scales, p, windows)
            if bias_lik[p].get("kept"):
                sigmas[p] = bias_lik[p].get("sigma_factor")
        # stage 3: cross-validation of the bias terms on the held-out windows
        if len(windows) >= CV_MIN_WINDOWS:
            for i, p in enumerate(cv_params):
                if bias_lik.get(p, {}).get("kept"):
                    continue  # estimated by the likelihood, which the windows have checked
                say(f"cross-validation: {p}", (n_steps + i) / (n_steps + len(cv_params)))
                cv_reports[p] = {}
                best_s, kept = cv_search(runner, scales, p, windows, bias_floor[p][0] if p in bias_floor else None,
                                         report=cv_reports[p])
                if p in bias_floor:
                    floor_kept[p] = kept or floor_kept.get(p, False)
                scales[p] = best_s
    except TimeoutError:
        timed_out = True
    runner.deadline = None
    if gnss_estimate is None:
        scales["gnss_sigma"] = max(1.0, scales["gnss_sigma"])
    say("cross-validation (after)", 1.0)
    after = runner.held_out(scales, windows) if windows else {}
    after["log_likelihood"] = runner.likelihood(scales)
    static_cfg, static_src = static_allan_config(prep.config, static)
    static_only: dict = {}
    if static_cfg and windows:
        sc = prep.config.replace(**{k: np.asarray(v, dtype=float) for k, v in static_cfg["noise"].items()
                                    if isinstance(v, list)})
        static_only = runner.held_out({}, windows, config=sc)
    tuned = runner.config(scales)
    sources = {}
    for p in LIKELIHOOD_PARAMS:
        sources[_KEYS[p]] = "likelihood" if sigmas[p] is not None else "default (not resolved by the likelihood)"
        if p in rejected:
            sources[_KEYS[p]] = (f"default: the likelihood's factor {rejected[p]:.3g} did not hold up on the "
                                 "held-out windows" if len(windows) >= CV_MIN_WINDOWS else
                                 f"default: the likelihood's factor {rejected[p]:.3g} could not be cross-checked "
                                 f"({len(windows)} held-out window(s), {CV_MIN_WINDOWS} needed)")
            sigmas[p] = None
    if gnss_estimate is not None and gnss_estimate < 1.0:
        sources[_KEYS["gnss_sigma"]] = (f"default: the likelihood's {gnss_estimate:.3g} is below the receiver's own "
                                        "sigmas, which are kept")
    for p in cv_params:
        rep = cv_reports.get(p)
        lik = bias_lik.get(p)
        if lik is not None and lik.get("kept"):
            fill = f"; {lik['filled_axes']} first set to the largest axis" if lik["filled_axes"] else ""
            sig = f" (1-sigma x{lik['sigma_factor']:.3g})" if lik.get("sigma_factor") else ""
            sources[_KEYS[p]] = (f"likelihood: factor {lik['factor']:.3g} of the start{sig}{fill}; the held-out "
                                 f"drift {lik['held_out_m']:.3g} m against {lik['held_out_before_m']:.3g} m without it")
            continue
        if lik is not None and lik.get("reason"):
            note = f"; the likelihood: {lik['reason']}"
        else:
            note = ""
        if len(windows) < CV_MIN_WINDOWS:
            sources[_KEYS[p]] = (f"default ({len(windows)} window(s) to withhold GNSS in while moving, "
                                 f"{CV_MIN_WINDOWS} needed: the recording is too short to cross-validate)")
        elif rep and not rep.get("resolved", True):
            fs = rep.get("factors") or [1.0]
            sources[_KEYS[p]] = (f"left as it was: not resolved by the data (factors {min(fs):g}-{max(fs):g} of it "
                                 f"changed the held-out drift by at most {100 * rep['max_change']:.0f} %)")
            sigmas[p] = None
        else:
            sources[_KEYS[p]] = "cross-validation"
        sources[_KEYS[p]] += note
    if not is_car:
        sources[_KEYS["nhc_sigma"]] = (f"not used: platform {prep.alignment.get('platform')} (the non-holonomic "
                                       "constraint holds for a car only)")
    if static:
        for p in FLOOR_TERMS:
            what = "white noise" if p.endswith("_white") else "bias instability"
            if p in floor_all:
                f = np.asarray(floor_all[p][1], dtype=float)
                fac = float(np.max(f[np.isfinite(f)])) if np.isfinite(f).any() else float("inf")
                if p in floor or floor_kept.get(p):
                    sources[_KEYS[p]] = (f"static Allan: the starting value was below 1/{STATIC_FLOOR_FACTOR:g} of "
                                         f"the rest's {what} (x{fac:.3g}); " + sources[_KEYS[p]])
                else:
                    sources[_KEYS[p]] += (f"; the rest's {what} (x{fac:.3g} the start) did not hold up on the "
                                          "held-out windows" if p in floor_kept else
                                          f"; the rest's {what} (x{fac:.3g} the start) not cross-checked")
            how = ""
            if p.endswith("_white"):
                m = static.get(p + "_method", [])
                how = " (" + ", ".join(f"{a}: {'PSD floor' if k == 'psd' else 'Allan fit' if k == 'allan' else 'none'}"
                                       for a, k in zip("xyz", m)) + ")" if m else ""
            sources[_KEYS[p]] += f"; static Allan {what}{how} " + ", ".join(
                f"{x:.3g}" for x in static.get(p, []))
    cfg = {"noise": {_KEYS[p]: np.asarray(getattr(tuned, _KEYS[p])).tolist() for p in
                     ("gyro_white", "accel_white", "gyro_bias", "accel_bias")},
           "filter": {"gps_sigma_scale": float(tuned.gps_sigma_scale)}}
    if is_car:
        cfg["filter"]["nhc_sigma_m_per_s"] = np.asarray(tuned.nhc_sigma_m_per_s, dtype=float).tolist()
    if all(scales[p] == 1.0 for p in ("gyro_white", "accel_white")) and prep.config.noise_from_rest and not floor:
        # the white noise stays what process measures at rest on each recording: written as
        # values, the rest detector would take them as its tolerances and find other rests
        for p in ("gyro_white", "accel_white"):
            del cfg["noise"][_KEYS[p]]
        cfg["noise"]["noise_from_rest"] = True
        sources["noise_from_rest"] = ("default: the white noise measured at rest by insgps process on each "
                                      "recording; " + "; ".join(sources[_KEYS[p]] for p in ("gyro_white", "accel_white")))
    else:
        cfg["noise"]["noise_from_rest"] = False  # the white noise is explicit now
        sources["noise_from_rest"] = "the white noise is given explicitly"
    cfg["noise"]["bias_correlation_time_s"] = float(tuned.bias_correlation_time_s)
    al = prep.alignment
    estimated = {"platform": al.get("platform"), "imu_time_offset_s": al.get("imu_time_offset_s"),
                 "imu_time_offset": al.get("imu_time_offset"), "mounting_residual": al.get("mounting_residual"),
                 "gps_velocity_lag_s": al.get("gps_velocity_lag_s"), "timed_out": timed_out,
                 "gnss_sigma_likelihood": gnss_estimate, "likelihood_not_kept": dict(rejected)}
    return TuneResult(scales=scales, sigmas=sigmas, sources=sources, config=cfg, before=before, after=after,
                      windows=[(float(a), float(b)) for a, b in windows], static=static, estimated=estimated,
                      runs=runner.runs, seconds=time.monotonic() - t_start, static_config=static_cfg,
                      static_sources=static_src, static_only=static_only)


def config_toml(res: TuneResult, static_only: bool = False) -> str:
    """The tuned configuration as TOML, each value with a comment saying where it came from
    (``static_only``: the configuration from the static Allan alone, :func:`static_allan_config`)."""
    if static_only and not res.static_config:
        raise ValueError(f"the recording has no rest of {STATIC_MIN_REST_S:g} s or more: no static Allan "
                         "configuration")
    config, sources = (res.static_config, res.static_sources) if static_only else (res.config, res.sources)
    lines = ["# insgps tune: " + ("noise model from the static Allan deviation of the recording's longest rest"
                                  if static_only else "noise model identified from the recording"), ""]
    for section, body in config.items():
        lines.append(f"[{section}]")
        for key, v in body.items():
            val = ("[" + ", ".join(f"{x:.6g}" for x in v) + "]") if isinstance(v, list) else (
                ("true" if v else "false") if isinstance(v, bool) else f"{v:.6g}")
            src = sources.get(key)
            if key == "bias_correlation_time_s":
                src = "default"
            lines.append(f"{key} = {val}" + (f"  # {src}" if src else ""))
        lines.append("")
    return "\n".join(lines)
