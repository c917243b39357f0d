"""Allan-variance characterization of a static IMU recording: input loading and checks, the
JSON report, the noise configuration for ``insgps process --config``, the log-log plot and
the Rerun recording.  The numerics are :mod:`navcore.imu.allan`.

Inputs
------
An MCAP recording with ``/imu/raw`` (``insgps.ImuIncrements``: ``dtheta_*_rad``,
``dv_*_m_per_s``, ``dt_s``, ``status``) or a BP3010 capture (``.bp3010``).  The analysis
needs one contiguous run at one sample rate: samples more than 1.5 periods apart are a gap
and only the longest gap-free run is analysed (reported as ``segment``).

Checks (each an :class:`~pipeline.errors.AnalysisError`, never a silent fit)
-----------------------------------------------------------------------------
- too short: :data:`navcore.imu.allan.MIN_FIT_TAUS` octaves of averaging time are needed
  (257 samples, 4 s at 64 Hz); hours are needed to resolve ``K`` and ``R``.
- saturated: any sample flagged saturated (status bits 0/1) in the analysed run.
- not static: the 1 s mean angular rate exceeds :data:`STATIC_MAX_RATE_RAD_PER_S`
  (2 deg/s) on an axis, or the 1 s mean specific force departs from its median by more
  than :data:`STATIC_MAX_DF_M_PER_S2` (0.5 m/s^2) anywhere: a vehicle or rate table moving.

JSON (``--json``)
-----------------
``{"gyro": {"x": {"Qz": {"value": V, "sigma": S} | null, "Q": ..., "B": ..., "K": ...,
"R": ...}, "y": ..., "z": ...}, "accel": {...}, "meta": {...}}`` in the units of Table II
(gyro rad, rad/sqrt(s), rad/s, rad/s/sqrt(s), rad/s^2; accel m/s, m/s/sqrt(s), m/s^2,
m/s^2/sqrt(s), m/s^3), ``null`` where the term is unresolvable (the paper's "x").
``meta`` holds the source, sample period, duration, segment, per axis the Allan
deviation curve (``tau_s``, ``adev``, ``adev_lo``, ``adev_hi``, ``edf``), and
``white_noise_psd_floor`` (``{sensor: {axis: Q | null}}``): the white noise from the floor of
the power spectral density (:func:`navcore.imu.allan.white_noise_floor`), a cross-check of
the fit's ``Q`` that an idling engine's or a fan's vibration lines do not bias.

Noise configuration (``--config-out``)
--------------------------------------
The ``[noise]`` section of ``docs/config.md`` (the keys the filters read, units in the
names, per-axis arrays ``[x, y, z]``, ``0.0`` = absent / unresolved)::

    [noise]
    gyro_quantization_rad = [..]                      # Qz
    gyro_white_noise_rad_per_sqrt_s = [..]            # Q
    gyro_bias_instability_rad_per_s = [..]            # B
    gyro_rate_random_walk_rad_per_s_per_sqrt_s = [..] # K
    gyro_rate_ramp_rad_per_s2 = [..]                  # R
    accel_quantization_m_per_s = [..]
    accel_white_noise_m_per_s_per_sqrt_s = [..]
    accel_bias_instability_m_per_s2 = [..]
    accel_random_walk_m_per_s2_per_sqrt_s = [..]
    accel_rate_ramp_m_per_s3 = [..]

The one-sigma uncertainties are written as comments (the configuration takes no extra keys).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navcore.imu.allan import (
    AllanDeviation,
    AllanFit,
    AllanInputError,
    allan_deviation,
    fit_allan_terms,
    white_noise_floor,
)
from navcore.imu.profiles import TERM_NAMES
from navcore.ins.units import DEG_TO_RAD

from pipeline.mcap.atomic import atomic_output, atomic_path
from pipeline.errors import AnalysisError, InputFormatError

__all__ = [
    "ImuSeries",
    "AxisResult",
    "AllanReport",
    "load_imu_series",
    "check_static",
    "analyze",
    "report_dict",
    "noise_config_toml",
    "write_noise_config",
    "write_plot",
    "write_rrd",
    "NOISE_KEYS",
]

STATIC_MAX_RATE_RAD_PER_S = 2.0 * DEG_TO_RAD
STATIC_MAX_DF_M_PER_S2 = 0.5
IMU_TOPIC = "/imu/raw"
SENSORS = ("gyro", "accel")
AXES = ("x", "y", "z")

#: config key per (sensor, term), docs/config.md [noise]
NOISE_KEYS: dict[tuple[str, str], str] = {
    ("gyro", "Qz"): "gyro_quantization_rad",
    ("gyro", "Q"): "gyro_white_noise_rad_per_sqrt_s",
    ("gyro", "B"): "gyro_bias_instability_rad_per_s",
    ("gyro", "K"): "gyro_rate_random_walk_rad_per_s_per_sqrt_s",
    ("gyro", "R"): "gyro_rate_ramp_rad_per_s2",
    ("accel", "Qz"): "accel_quantization_m_per_s",
    ("accel", "Q"): "accel_white_noise_m_per_s_per_sqrt_s",
    ("accel", "B"): "accel_bias_instability_m_per_s2",
    ("accel", "K"): "accel_random_walk_m_per_s2_per_sqrt_s",
    ("accel", "R"): "accel_rate_ramp_m_per_s3",
}
UNITS = {
    "gyro": {"Qz": "rad", "Q": "rad/√s", "B": "rad/s", "K": "rad/s/√s", "R": "rad/s²", "adev": "rad/s"},
    "accel": {"Qz": "m/s", "Q": "m/s/√s", "B": "m/s²", "K": "m/s²/√s", "R": "m/s³", "adev": "m/s²"},
}


@dataclass(frozen=True)
class ImuSeries:
    """Increments of one contiguous, single-rate run.

    Attributes
    ----------
    t_ns : (N,) int64
        Sample times, UTC ns.
    dtheta_b : (N, 3) float64
        Angle increments, rad.
    dv_b : (N, 3) float64
        Velocity increments, m/s.
    dt_s : float
        Sample period, s.
    gyro_saturated, accel_saturated : (N,) bool
    source : str
        Input path.
    n_total : int
        Samples in the input before selecting the run.
    segment : (int, int)
        Index range ``[start, stop)`` of the run in the input.
    """

    t_ns: np.ndarray
    dtheta_b: np.ndarray
    dv_b: np.ndarray
    dt_s: float
    gyro_saturated: np.ndarray
    accel_saturated: np.ndarray
    source: str
    n_total: int
    segment: tuple[int, int]

    @property
    def n(self) -> int:
        return int(self.t_ns.shape[0])


def _longest_run(t_ns: np.ndarray, dt_ns: np.ndarray) -> tuple[int, int]:
    if t_ns.size < 2:
        return 0, int(t_ns.size)
    step = np.diff(t_ns)
    ref = np.median(dt_ns)
    breaks = np.flatnonzero((step > 1.5 * ref) | (step < 0.5 * ref) | (np.abs(np.diff(dt_ns)) > 0.01 * ref))
    edges = np.concatenate([[0], breaks + 1, [t_ns.size]])
    lengths = np.diff(edges)
    k = int(np.argmax(lengths))
    return int(edges[k]), int(edges[k + 1])


def load_imu_series(path: str | Path) -> ImuSeries:
    """Read the increments of an MCAP ``/imu/raw`` channel or a ``.bp3010`` capture and keep
    the longest contiguous single-rate run.

    Raises
    ------
    InputFormatError
        Missing file or unknown extension (decoder errors propagate from the readers).
    """
    p = Path(path)
    if not p.exists():
        raise InputFormatError("no such file", path=p)
    suffix = p.suffix.lower()
    if suffix == ".bp3010":
        from pipeline.formats.bp3010 import read_bp3010

        data = read_bp3010(p, start_time=0)  # absolute time is irrelevant to Allan variance
        t_ns = np.asarray(data.t_ns, dtype=np.int64)
        dtheta = np.asarray(data.dtheta_b, dtype=np.float64)
        dv = np.asarray(data.dv_b, dtype=np.float64)
        dt_ns = np.round(1e9 / np.asarray(data.rate_hz, dtype=np.float64)).astype(np.int64)
        gsat = np.asarray(data.gyro_saturated, dtype=bool)
        asat = np.asarray(data.accel_saturated, dtype=bool)
    elif suffix == ".mcap":
        from pipeline.tables.frames import read_frame

        df = read_frame(p, IMU_TOPIC)
        t_ns = df["t_ns"].to_numpy().astype(np.int64)
        order = np.argsort(t_ns, kind="stable")
        t_ns = t_ns[order]

        def col(name):
            if name not in df.columns:
                raise InputFormatError(f"column {name!r} missing", path=p, topic=IMU_TOPIC)
            return df[name].to_numpy().astype(np.float64)[order]

        dtheta = np.column_stack([col(f"dtheta_{a}_rad") for a in AXES])
        dv = np.column_stack([col(f"dv_{a}_m_per_s") for a in AXES])
        dt_ns = np.round(col("dt_s") * 1e9).astype(np.int64)
        status = df["status"].to_numpy().astype(np.int64)[order] if "status" in df.columns else np.zeros(t_ns.size, np.int64)
        gsat = (status & 1).astype(bool)
        asat = (status & 2).astype(bool)
    else:
        raise InputFormatError("expected an MCAP recording (.mcap) or a BP3010 capture (.bp3010)", path=p)
    n_total = int(t_ns.size)
    if n_total == 0:
        raise AnalysisError("no IMU samples", path=p, topic=IMU_TOPIC if suffix == ".mcap" else None)
    a, b = _longest_run(t_ns, dt_ns)
    return ImuSeries(
        t_ns=t_ns[a:b],
        dtheta_b=dtheta[a:b],
        dv_b=dv[a:b],
        dt_s=float(np.median(dt_ns[a:b])) * 1e-9,
        gyro_saturated=gsat[a:b],
        accel_saturated=asat[a:b],
        source=str(p),
        n_total=n_total,
        segment=(a, b),
    )


def check_static(series: ImuSeries) -> None:
    """Refuse saturated or moving data (module docstring); returns None when it is usable.

    Raises
    ------
    AnalysisError
    """
    n_sat = int(np.sum(series.gyro_saturated | series.accel_saturated))
    if n_sat:
        first = int(np.flatnonzero(series.gyro_saturated | series.accel_saturated)[0])
        raise AnalysisError(
            f"saturated: {n_sat} samples flagged saturated (first at {first * series.dt_s:.2f} s); "
            "an Allan analysis needs an unsaturated static recording",
            path=series.source,
        )
    w = max(1, int(round(1.0 / series.dt_s)))
    nb = series.n // w
    if nb < 1:
        return
    rate = series.dtheta_b[: nb * w].reshape(nb, w, 3).sum(axis=1) / (w * series.dt_s)
    force = series.dv_b[: nb * w].reshape(nb, w, 3).sum(axis=1) / (w * series.dt_s)
    worst_rate = float(np.max(np.abs(rate)))
    if worst_rate > STATIC_MAX_RATE_RAD_PER_S:
        k = int(np.argmax(np.max(np.abs(rate), axis=1)))
        raise AnalysisError(
            f"not static: 1 s mean angular rate reaches {worst_rate / DEG_TO_RAD:.2f} deg/s at {k * w * series.dt_s:.0f} s "
            f"(limit {STATIC_MAX_RATE_RAD_PER_S / DEG_TO_RAD:.1f} deg/s)",
            path=series.source,
        )
    dev = np.linalg.norm(force - np.median(force, axis=0), axis=1)
    if float(dev.max()) > STATIC_MAX_DF_M_PER_S2:
        k = int(np.argmax(dev))
        raise AnalysisError(
            f"not static: 1 s mean specific force changes by {dev.max():.2f} m/s^2 at {k * w * series.dt_s:.0f} s "
            f"(limit {STATIC_MAX_DF_M_PER_S2} m/s^2)",
            path=series.source,
        )


@dataclass(frozen=True)
class AxisResult:
    sensor: str
    axis: str
    adev: AllanDeviation
    fit: AllanFit
    #: white noise from the PSD floor (:func:`navcore.imu.allan.white_noise_floor`), None where
    #: not resolved: a cross-check of the fit's ``Q`` that vibration lines do not bias
    q_psd_floor: float | None = None


@dataclass(frozen=True)
class AllanReport:
    series: ImuSeries
    axes: tuple[AxisResult, ...]

    def get(self, sensor: str, axis: str) -> AxisResult:
        for r in self.axes:
            if r.sensor == sensor and r.axis == axis:
                return r
        raise KeyError((sensor, axis))


def analyze(series: ImuSeries, taus="decade", confidence: float = 0.683, check: bool = True, progress=None) -> AllanReport:
    """Allan deviation and five-term fit of each of the six axes.

    Parameters
    ----------
    series : ImuSeries
    taus : str or array_like
        Averaging times for :func:`navcore.imu.allan.allan_deviation` (default ``"decade"``).
    confidence : float
        Confidence level of the intervals.
    check : bool
        Run :func:`check_static` first.
    progress : callable, optional
        Called with no argument after each axis.

    Raises
    ------
    AnalysisError
        Too short, saturated or not static.
    """
    if check:
        check_static(series)
    out = []
    for sensor, data in (("gyro", series.dtheta_b), ("accel", series.dv_b)):
        for i, axis in enumerate(AXES):
            try:
                ad = allan_deviation(data[:, i], series.dt_s, taus=taus, confidence=confidence)
                fit = fit_allan_terms(ad)
            except AllanInputError as e:
                raise AnalysisError(str(e), path=series.source) from None
            out.append(AxisResult(sensor, axis, ad, fit, white_noise_floor(data[:, i], series.dt_s)))
            if progress is not None:
                progress()
    return AllanReport(series=series, axes=tuple(out))


def _finite_list(a) -> list:
    return [float(x) for x in np.asarray(a, dtype=np.float64)]


def report_dict(report: AllanReport, curves: bool = True) -> dict:
    """The JSON document of the module docstring."""
    doc: dict = {}
    for sensor in SENSORS:
        doc[sensor] = {}
        for axis in AXES:
            r = report.get(sensor, axis)
            terms = {}
            for name in TERM_NAMES:
                v = getattr(r.fit.coeffs, name)
                terms[name] = None if v is None else {"value": float(v), "sigma": float(getattr(r.fit.sigmas, name))}
            doc[sensor][axis] = terms
    s = report.series
    meta = {
        "source": s.source,
        "dt_s": s.dt_s,
        "n_samples": s.n,
        "duration_s": s.n * s.dt_s,
        "n_samples_input": s.n_total,
        "segment": list(s.segment),
        "units": {k: {t: u for t, u in v.items() if t != "adev"} for k, v in UNITS.items()},
        "confidence": report.axes[0].adev.confidence if report.axes else None,
        "white_noise_psd_floor": {sensor: {axis: report.get(sensor, axis).q_psd_floor for axis in AXES}
                                  for sensor in SENSORS},
    }
    if curves:
        meta["curves"] = {
            sensor: {
                axis: {
                    "tau_s": _finite_list(r.adev.tau_s),
                    "adev": _finite_list(r.adev.adev),
                    "adev_lo": _finite_list(r.adev.adev_lo),
                    "adev_hi": _finite_list(r.adev.adev_hi),
                    "edf": _finite_list(r.adev.edf),
                }
                for axis in AXES
                for r in [report.get(sensor, axis)]
            }
            for sensor in SENSORS
        }
    doc["meta"] = meta
    return doc


def noise_config_toml(report: AllanReport) -> str:
    """``[noise]`` section (docs/config.md) with the fitted coefficients, 0.0 = unresolved."""
    lines = [
        "# Noise model identified by `insgps allan` (overlapping Allan variance, five-term fit).",
        f"# source: {report.series.source}  ({report.series.n} samples, {report.series.n * report.series.dt_s:.1f} s)",
        "# 0.0 = absent / unresolvable (the paper's 'x'); one-sigma uncertainties in comments.",
        "[noise]",
    ]
    for sensor in SENSORS:
        for name in TERM_NAMES:
            vals, sigs = [], []
            for axis in AXES:
                fit = report.get(sensor, axis).fit
                v = getattr(fit.coeffs, name)
                vals.append(0.0 if v is None else float(v))
                s = getattr(fit.sigmas, name)
                sigs.append("x" if s is None else f"{s:.3e}")
            key = NOISE_KEYS[(sensor, name)]
            note = ""
            if name == "Q":
                fl = [report.get(sensor, axis).q_psd_floor for axis in AXES]
                note = "; PSD floor [" + ", ".join("x" if f is None else f"{f:.3e}" for f in fl) + "]"
            lines.append(f"{key} = [{', '.join(f'{v:.6e}' for v in vals)}]  # sigma [{', '.join(sigs)}]{note}")
    return "\n".join(lines) + "\n"


def write_noise_config(report: AllanReport, path: str | Path) -> Path:
    """Write :func:`noise_config_toml` atomically to ``path``."""
    with atomic_output(path, "w") as f:
        f.write(noise_config_toml(report))
    return Path(path)


def write_plot(report: AllanReport, path: str | Path) -> Path:
    """Log-log Allan deviation plot, one panel per sensor type: each axis' data with its
    confidence band, the fitted terms (dashed) and the total fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"x": "tab:red", "y": "tab:green", "z": "tab:blue"}
    fig, axs = plt.subplots(1, 2, figsize=(13, 5.2), constrained_layout=True)
    for ax, sensor in zip(axs, SENSORS):
        for axis in AXES:
            r = report.get(sensor, axis)
            tau = r.adev.tau_s
            c = colors[axis]
            ax.fill_between(tau, r.adev.adev_lo, r.adev.adev_hi, color=c, alpha=0.18, lw=0)
            ax.loglog(tau, r.adev.adev, "o", ms=3, color=c, label=f"{axis} data")
            tt = np.logspace(math.log10(tau[0]), math.log10(tau[-1]), 200)
            ax.loglog(tt, np.sqrt(r.fit.model_avar(tt)), "-", color=c, lw=1.5, label=f"{axis} fit")
            terms = r.fit.term_avar(tt)
            for j, name in enumerate(TERM_NAMES):
                if r.fit.resolved[j]:
                    ax.loglog(tt, np.sqrt(terms[:, j]), "--", color=c, lw=0.8, alpha=0.7)
        ax.set_title(f"{sensor}: overlapping Allan deviation ({report.axes[0].adev.confidence:.1%} CI)")
        ax.set_xlabel("averaging time τ [s]")
        ax.set_ylabel(f"σ(τ) [{UNITS[sensor]['adev']}]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, ncol=2)
    fig.suptitle(f"{Path(report.series.source).name}: {report.series.n * report.series.dt_s / 3600:.2f} h, dashed = fitted terms")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return Path(path)


def write_rrd(report: AllanReport, path: str | Path) -> Path:
    """Rerun recording of the Allan curves: entities ``/allan/<sensor>/<axis>/{data,lo,hi,fit}``
    holding ``log10`` of the deviation on a sequence timeline ``log10_tau_milli``
    (``round(1000 log10(tau / 1 s))``), since Rerun plots have no logarithmic axis."""
    import rerun as rr

    rec = rr.RecordingStream("insgps_allan", recording_id=Path(report.series.source).stem)
    for r in report.axes:
        seq = np.rint(1000.0 * np.log10(r.adev.tau_s)).astype(np.int64)
        base = f"/allan/{r.sensor}/{r.axis}"
        series = {
            "data": r.adev.adev,
            "lo": r.adev.adev_lo,
            "hi": r.adev.adev_hi,
            "fit": np.sqrt(r.fit.model_avar(r.adev.tau_s)),
        }
        for name, vals in series.items():
            rec.send_columns(
                f"{base}/{name}",
                indexes=[rr.TimeColumn("log10_tau_milli", sequence=seq)],
                columns=rr.Scalars.columns(scalars=np.log10(np.maximum(vals, 1e-300))),
            )
    from pipeline.view.rerun_view import save_recording

    save_recording(rec, path)  # buffered data logged so far goes to the file
    return Path(path)
