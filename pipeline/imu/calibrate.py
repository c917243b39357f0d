"""Deterministic IMU calibration from a rate-table or multi-position sequence (the numerics
are :mod:`navcore.imu.calibration`).

Schedules
---------
Times are seconds from the start of the recording, i.e. from the beginning of the first
sample's interval (the first frame's time minus one sample period).

``--rates FILE`` (CSV ``t_start_s,t_end_s,axis,rate_deg_per_s``): the rate table turns about
the local vertical (down) with body axis ``axis`` (x, y or z) along it, at a constant rate
(deg/s, positive = right-handed about the body axis) between ``t_start_s`` and
``t_end_s``. Rows with rate 0 are ignored (their Earth-rate input depends on the table angle,
which the schedule does not give). Each segment is trimmed to whole revolutions, so the
Earth-rate components perpendicular to the table axis average out exactly; the component
along it is ``omega_ie . e_D = -omega_ie sin(lat)``.

``--positions FILE`` (CSV ``t_start_s,t_end_s,roll_deg,pitch_deg,yaw_deg``): static
orientations of the IMU with respect to NED; the true specific force is ``-C_bn g_n``
with WGS84 normal gravity at the site.

The site (latitude, height) comes from ``--lat/--height`` or, for an MCAP recording, from
the median of its ``/gps/fix``.

Output: the ``[calibration]`` section of the processing configuration (docs/config.md),
merged into ``-o FILE`` when it exists (its other sections are kept), and a report with the
estimates, their 1-sigma uncertainties and the segment residuals.
"""

from __future__ import annotations

import csv
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navcore.imu.calibration import (
    CalibrationError,
    allan_bias_sigma,
    SensorCalibration,
    calibrate_segments,
    rate_table_true_rate_b,
    static_specific_force_b,
)
from navcore.ins.earth import gravity_n, omega_ie_n
from navcore.ins.rotations import dcm_from_euler
from navcore.ins.units import DEG_TO_RAD, RAD_TO_DEG

from pipeline.mcap.atomic import atomic_output
from pipeline.errors import AnalysisError, ConfigError, InputFormatError

TRIM_S = 1.0  # seconds dropped at each end of a scheduled segment (table settling)
AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


@dataclass
class CalibrationResult:
    kind: str  # "gyro" or "accel"
    cal: SensorCalibration
    segments: list[dict]
    lat_rad: float
    height_m: float
    source: str
    bias_sigma_allan: np.ndarray  # (3,) Allan-limited 1-sigma of the bias (noise model)
    noise_source: str

    def to_dict(self) -> dict:
        c = self.cal
        if self.kind == "gyro":
            bias_key, unit, to_unit = "gyro_bias_rad_per_s", "rad/s", 1.0
        else:
            bias_key, unit, to_unit = "accel_bias_m_per_s2", "m/s^2", 1.0
        return {
            "kind": self.kind,
            "source": self.source,
            "site": {"lat_deg": self.lat_rad * RAD_TO_DEG, "height_m": self.height_m},
            "bias": {"unit": unit, "value": (c.bias * to_unit).tolist(), "sigma": (c.bias_sigma * to_unit).tolist(),
                     "sigma_allan": (self.bias_sigma_allan * to_unit).tolist(), "noise_model": self.noise_source},
            "scale_ppm": {"value": (c.scale * 1e6).tolist(), "sigma": (c.scale_sigma * 1e6).tolist()},
            "misalignment_rad": {"value": c.misalignment.tolist(), "sigma": c.misalignment_sigma.tolist()},
            "residual_rms": np.sqrt(np.mean(c.residuals**2, axis=0)).tolist(),
            "segments": self.segments,
            "config_key": bias_key,
        }


def _read_csv(path: Path, required: tuple[str, ...]) -> list[dict]:
    if not path.exists():
        raise InputFormatError("no such file", path=path)
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise InputFormatError("empty schedule", path=path)
    missing = [c for c in required if c not in rows[0]]
    if missing:
        raise InputFormatError(f"schedule lacks column(s) {', '.join(missing)}", path=path, line=1)
    out = []
    for i, r in enumerate(rows, start=2):
        try:
            out.append({k: (r[k].strip() if k == "axis" else float(r[k])) for k in required})
        except (TypeError, ValueError):
            raise InputFormatError(f"bad value in {r}", path=path, line=i) from None
        if "axis" in r and out[-1]["axis"] not in AXIS_INDEX:
            raise InputFormatError(f"axis must be x, y or z, not {r['axis']!r}", path=path, line=i)
    return out


def _site(path: Path, lat_deg: float | None, height_m: float | None) -> tuple[float, float]:
    if lat_deg is not None:
        return lat_deg * DEG_TO_RAD, 0.0 if height_m is None else height_m
    if path.suffix.lower() == ".mcap":
        from pipeline.tables.frames import read_frame

        try:
            fix = read_frame(path, "/gps/fix")
        except Exception:  # no GPS channel: ask for the site explicitly below
            fix = None
        if fix is not None and fix.height > 0:
            lat = float(np.nanmedian(fix["latitude_deg"].to_numpy()))
            h = float(np.nanmedian(fix["altitude_m"].to_numpy()))
            if math.isfinite(lat):
                return lat * DEG_TO_RAD, h if height_m is None else height_m
    raise ConfigError("the site latitude is needed (Earth rate, gravity): give --lat DEG [--height M]", path=path)


def _noise_coeffs(kind: str, noise_config: str | Path | None):
    """Per-axis (Q, B, K, R) of the noise model: the ``[noise]`` section of a configuration
    (``insgps allan --config-out``) or the ``table2`` profile."""
    from navcore.imu.profiles import get_profile

    if noise_config is None:
        prof = get_profile("table2")
        triad = prof.gyro if kind == "gyro" else prof.accel
        return [(c.Q, c.B, c.K, c.R) for c in triad], "table2 profile"
    from pipeline.imu.allan_report import NOISE_KEYS

    path = Path(noise_config)
    try:
        with open(path, "rb") as f:
            noise = tomllib.load(f).get("noise", {})
    except (OSError, tomllib.TOMLDecodeError, RecursionError) as e:
        raise ConfigError(f"cannot read the noise model: {e or 'TOML nested too deeply'}", path=path) from None
    out = []
    for i in range(3):
        vals = []
        for term in ("Q", "B", "K", "R"):
            v = noise.get(NOISE_KEYS[(kind, term)])
            vals.append(float(v[i]) if v is not None else None)
        out.append(tuple(vals))
    return out, str(path)


def _allan_sigmas(kind, noise_config, segs, dt_s) -> tuple[np.ndarray, str]:
    coeffs, src = _noise_coeffs(kind, noise_config)
    t_avg = sum(i1 - i0 for i0, i1 in segs) * dt_s
    t_span = (segs[-1][1] - segs[0][0]) * dt_s
    return np.array([allan_bias_sigma(*coeffs[i], t_avg, t_span) for i in range(3)]), src


def _segment_indices(t_rel_s: np.ndarray, t_start: float, t_end: float) -> tuple[int, int]:
    i0 = int(np.searchsorted(t_rel_s, t_start + TRIM_S, side="left"))
    i1 = int(np.searchsorted(t_rel_s, t_end - TRIM_S, side="right"))
    return i0, i1


def calibrate_gyro(path: str | Path, rates_path: str | Path, *, lat_deg=None, height_m=None,
                   noise_config: str | Path | None = None) -> CalibrationResult:
    """Gyro bias, scale factor and misalignment from a rate-table recording."""
    from pipeline.imu.allan_report import load_imu_series

    path, rates_path = Path(path), Path(rates_path)
    series = load_imu_series(path)
    if series.gyro_saturated.any():
        raise AnalysisError(f"{int(series.gyro_saturated.sum())} gyro samples saturated: rates above the range",
                            path=path)
    lat, h = _site(path, lat_deg, height_m)
    sched = _read_csv(rates_path, ("t_start_s", "t_end_s", "axis", "rate_deg_per_s"))
    t_rel = (series.t_ns - series.t_ns[0]) * 1e-9 + series.dt_s  # end of each sample interval
    segs, axes, rates, used = [], [], [], []
    for row in sched:
        rate = row["rate_deg_per_s"] * DEG_TO_RAD
        if rate == 0.0:
            continue
        i0, i1 = _segment_indices(t_rel, row["t_start_s"], row["t_end_s"])
        rev_samples = int(math.floor(2.0 * math.pi / abs(rate) / series.dt_s))
        n_rev = (i1 - i0) // max(rev_samples, 1)
        if n_rev < 1:
            raise AnalysisError(
                f"segment {row['t_start_s']:.0f}-{row['t_end_s']:.0f} s holds less than one revolution at "
                f"{row['rate_deg_per_s']} deg/s", path=rates_path)
        # whole revolutions: the exact sample count closest to n_rev turns
        n = int(round(n_rev * 2.0 * math.pi / abs(rate) / series.dt_s))
        i1 = min(i0 + n, len(t_rel))
        segs.append((i0, i1))
        ax = np.zeros(3)
        ax[AXIS_INDEX[row["axis"]]] = 1.0
        axes.append(ax)
        rates.append(rate)
        used.append({**row, "samples": i1 - i0, "revolutions": n_rev})
    if not segs:
        raise AnalysisError("the schedule has no rotating segment", path=rates_path)
    w_ie = np.asarray(omega_ie_n(lat))
    # axis along local down: C_nb axis_b = e_D for every segment
    C = []
    for ax in axes:
        # any C_nb mapping axis_b to e_D gives the same along-axis Earth rate
        C.append(_rotation_taking(ax, np.array([0.0, 0.0, 1.0])))
    y_true = rate_table_true_rate_b(np.array(C), np.array(axes), np.array(rates), w_ie)
    try:
        cal = calibrate_segments(series.dtheta_b, np.full(series.n, series.dt_s), segs, y_true)
    except CalibrationError as e:
        raise AnalysisError(str(e), path=rates_path) from None
    sig, src = _allan_sigmas("gyro", noise_config, segs, series.dt_s)
    return CalibrationResult("gyro", cal, used, lat, h, str(path), sig, src)


def calibrate_accel(path: str | Path, positions_path: str | Path, *, lat_deg=None, height_m=None,
                    noise_config: str | Path | None = None) -> CalibrationResult:
    """Accelerometer bias, scale factor (and misalignment) from a multi-position recording."""
    from pipeline.imu.allan_report import load_imu_series

    path, positions_path = Path(path), Path(positions_path)
    series = load_imu_series(path)
    if series.accel_saturated.any():
        raise AnalysisError(f"{int(series.accel_saturated.sum())} accelerometer samples saturated", path=path)
    lat, h = _site(path, lat_deg, height_m)
    sched = _read_csv(positions_path, ("t_start_s", "t_end_s", "roll_deg", "pitch_deg", "yaw_deg"))
    t_rel = (series.t_ns - series.t_ns[0]) * 1e-9 + series.dt_s
    segs, Cs, used = [], [], []
    for row in sched:
        i0, i1 = _segment_indices(t_rel, row["t_start_s"], row["t_end_s"])
        segs.append((i0, i1))
        Cs.append(np.asarray(dcm_from_euler(row["roll_deg"] * DEG_TO_RAD, row["pitch_deg"] * DEG_TO_RAD,
                                            row["yaw_deg"] * DEG_TO_RAD)))
        used.append({**row, "samples": i1 - i0})
    g_n = np.asarray(gravity_n(lat, h))
    y_true = static_specific_force_b(np.array(Cs), g_n)
    try:
        cal = calibrate_segments(series.dv_b, np.full(series.n, series.dt_s), segs, y_true)
    except CalibrationError as e:
        raise AnalysisError(str(e), path=positions_path) from None
    sig, src = _allan_sigmas("accel", noise_config, segs, series.dt_s)
    return CalibrationResult("accel", cal, used, lat, h, str(path), sig, src)


def _rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A rotation matrix R with R a = b (unit vectors), by Rodrigues' formula."""
    v = np.cross(a, b)
    c = float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        if c > 0:
            return np.eye(3)
        # 180 deg about any axis perpendicular to a
        p = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        p = p - a * (p @ a)
        p /= np.linalg.norm(p)
        return 2.0 * np.outer(p, p) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


# ---------------------------------------------------------------------------------------
# configuration file
# ---------------------------------------------------------------------------------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_config(doc: dict) -> str:
    """A processing configuration (sections of scalars and arrays) as TOML text."""
    lines = []
    for section, table in doc.items():
        lines.append(f"[{section}]")
        for k, v in table.items():
            lines.append(f"{k} = {_toml_value(v)}")
        lines.append("")
    return "\n".join(lines)


def calibration_section(results: list[CalibrationResult]) -> dict:
    out = {}
    for r in results:
        p = r.kind
        out[f"{p}_bias_{'rad_per_s' if p == 'gyro' else 'm_per_s2'}"] = r.cal.bias.tolist()
        out[f"{p}_scale_ppm"] = (r.cal.scale * 1e6).tolist()
        out[f"{p}_misalignment_rad"] = r.cal.misalignment.tolist()
    return out


def write_calibration(results: list[CalibrationResult], path: str | Path) -> Path:
    """Merge the ``[calibration]`` keys of ``results`` into the configuration at ``path``
    (created when missing), atomically."""
    path = Path(path)
    doc: dict = {}
    if path.exists():
        try:
            with open(path, "rb") as f:
                doc = tomllib.load(f)
        except (tomllib.TOMLDecodeError, RecursionError) as e:
            raise ConfigError(f"not valid TOML: {e or 'nested too deeply'}", path=path) from None
    section = dict(doc.get("calibration", {}))
    section.update(calibration_section(results))
    doc["calibration"] = section
    header = "# Processing configuration (docs/config.md); [calibration] written by `insgps calibrate`.\n"
    with atomic_output(path, "w") as f:
        f.write(header + dump_config(doc))
    return path


def format_report(r: CalibrationResult) -> str:
    c = r.cal
    if r.kind == "gyro":
        bunit, bscale = "deg/h", RAD_TO_DEG * 3600.0
    else:
        bunit, bscale = "mg", 1e3 / 9.80665
    lines = [f"{r.kind} calibration of {r.source} ({len(r.segments)} segments, site lat "
             f"{r.lat_rad * RAD_TO_DEG:.5f} deg)"]
    for i, a in enumerate("xyz"):
        lines.append(
            f"  {a}: bias {c.bias[i] * bscale:+10.4f} ± {c.bias_sigma[i] * bscale:.4f} (fit) "
            f"± {r.bias_sigma_allan[i] * bscale:.4f} (Allan) {bunit}   "
            f"scale {c.scale[i] * 1e6:+9.1f} ± {c.scale_sigma[i] * 1e6:.1f} ppm   "
            f"misalignment [{', '.join(f'{m * 1e3:+.3f}' for m in c.misalignment[i])}] mrad"
        )
    rms = np.sqrt(np.mean(c.residuals**2, axis=0))
    lines.append(f"  residual rms of the segment means: [{', '.join(f'{x:.2e}' for x in rms)}]")
    return "\n".join(lines)
