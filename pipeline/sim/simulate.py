"""Write a simulation as the raw captures a real logger would produce.

Files written into the output directory (each atomically, :mod:`pipeline.mcap.atomic`):

``imu.bp3010``
    The BP3010 serial byte stream: one 16-byte frame per sample built from
    :data:`schemas.bp3010.LAYOUT` (sync, counter +1 per frame wrapping at 256, int16
    big-endian counts, status, checksum = sum of bytes 1..14 mod 256).
``imu.bp3010.json``
    Start-time sidecar ``{"format": "bp3010-sidecar/1", "start_time_utc",
    "start_time_ns", "first_counter", "rate_hz"}``; ``start_time_ns`` is the UTC time of the
    first frame's sample (the end of its increment interval), so frame ``k`` is at
    ``start_time_ns + k * 1e9 / rate_hz``.
``gps.nmea``
    GGA, RMC and VTG at 1 Hz (GP talker, CRLF, checksums), with the precision the
    simulator rounds to (:func:`navcore.sim.gps.nmea_representable`): latitude/longitude
    ``ddmm.mmmmmmm``, GGA altitude above MSL with 3 decimals and the constant geoid
    separation (``h = alt + sep``), speed in knots with 3 decimals, course with 2.  During
    an outage: GGA with fix quality 0, no position, 0 satellites and HDOP 99.99; RMC
    status ``V``; VTG empty with mode ``N``.
``truth.parquet``
    The truth at the IMU rate (zstd): ``t_ns`` Int64, ``time`` Datetime(ns, UTC),
    ``lat_deg``, ``lon_deg``, ``height_m``, ``vel_n_m_per_s``, ``vel_e_m_per_s``,
    ``vel_d_m_per_s``, ``roll_deg``, ``pitch_deg``, ``yaw_deg``.
``scenario.json``
    Scenario, seed, profile, outages, schedule, initial state and figures; for
    ``rate-table`` also ``rates.csv`` (``t_start_s,t_end_s,axis,rate_deg_per_s``), for
    ``multi-position`` ``positions.csv`` (``t_start_s,t_end_s,roll_deg,pitch_deg,yaw_deg``):
    the constant-rate / static intervals the calibration reads.
"""

from __future__ import annotations

import datetime as _dt
import json
from functools import reduce
from pathlib import Path

import numpy as np

from navcore.sim.constants import (
    GPS_POS_CORRELATION_S,
    GPS_POS_SIGMA_NED_M,
    GPS_VEL_SIGMA_NED_M_PER_S,
    NMEA_ALT_DECIMALS,
    NMEA_COURSE_DEG_DECIMALS,
    NMEA_HDOP_DECIMALS,
    NMEA_LATLON_MINUTE_DECIMALS,
    NMEA_NO_FIX_HDOP,
    NMEA_SPEED_KNOT_DECIMALS,
)
from navcore.sim.gps import latlon_minute_units
from navcore.sim.simulate import SimResult, simulate
from navcore.ins.units import KNOT_TO_M_PER_S, RAD_TO_DEG, S_TO_NS
from schemas.bp3010 import LAYOUT

from pipeline.mcap.atomic import atomic_output, atomic_path
from pipeline.formats.bp3010 import format_utc_ns  # re-exported: the sidecar's time format
from pipeline.errors import ConfigError

__all__ = [
    "NO_FIX_HDOP_TEXT",
    "simulate_capture",
    "status_bytes",
    "build_frames",
    "sidecar_doc",
    "nmea_checksum",
    "nmea_sentences",
    "truth_frame",
    "scenario_doc",
    "write_captures",
    "summary",
    "format_utc_ns",
]

IMU_FILE = "imu.bp3010"
SIDECAR_FILE = "imu.bp3010.json"
NMEA_FILE = "gps.nmea"
TRUTH_FILE = "truth.parquet"
SCENARIO_FILE = "scenario.json"
RATES_FILE = "rates.csv"
POSITIONS_FILE = "positions.csv"
SCENARIO_FORMAT = "insgps-scenario/1"

#: HDOP written in a GGA sentence without a fix (as u-blox receivers do).
NO_FIX_HDOP_TEXT = f"{NMEA_NO_FIX_HDOP:.2f}"


def simulate_capture(
    scenario: str = "paper-drive",
    duration_s: float | None = None,
    seed: int = 0,
    imu_profile: str = "table2",
    outages: list[tuple[float, float]] | None = None,
    t0_ns: int | None = None,
    rate_hz: int = 64,
) -> SimResult:
    """:func:`navcore.sim.simulate.simulate` with the BP3010 LSBs of :data:`LAYOUT` (scaled to
    ``rate_hz``), so that the result carries the int16 counts the frames hold.

    Raises
    ------
    ConfigError
        Unknown scenario or profile, bad duration, outage, rate or start time.
    """
    if rate_hz not in LAYOUT.rate_codes_hz:
        raise ConfigError(f"rate {rate_hz} Hz not one of {LAYOUT.rate_codes_hz}")
    scale = LAYOUT.lsb_scale(rate_hz)
    try:
        return simulate(
            scenario, duration_s=duration_s, seed=seed, imu_profile=imu_profile, outages=outages,
            t0_ns=t0_ns, rate_hz=rate_hz,
            gyro_lsb_rad=LAYOUT.gyro_lsb_rad * scale, accel_lsb_m_per_s=LAYOUT.accel_lsb_m_per_s * scale,
        )
    except ValueError as e:
        raise ConfigError(str(e)) from None


def _require_counts(res: SimResult) -> None:
    if res.counts_gyro is None:
        raise ConfigError("the simulation has no int16 counts: run it with the frame LSBs (simulate_capture)")


def status_bytes(res: SimResult) -> np.ndarray:
    """Status byte of every frame: saturation bits and the rate code. (N,) uint8."""
    _require_counts(res)
    code = LAYOUT.rate_codes_hz.index(int(res.rate_hz))
    st = np.full(res.n_samples, (code << LAYOUT.status_rate_shift) & LAYOUT.status_rate_mask, dtype=np.uint8)
    st[res.gyro_saturated] |= LAYOUT.status_gyro_saturated
    st[res.accel_saturated] |= LAYOUT.status_accel_saturated
    return st


def build_frames(res: SimResult, first_counter: int = 0) -> bytes:
    """The BP3010 byte stream of a simulation (``N * LAYOUT.frame_length`` bytes)."""
    _require_counts(res)
    n = res.n_samples
    fr = np.zeros(n, dtype=LAYOUT.dtype)
    fr["sync"] = LAYOUT.sync
    fr["counter"] = (first_counter + np.arange(n)) % LAYOUT.counter_modulo
    for i, name in enumerate(LAYOUT.gyro_fields):
        fr[name] = res.counts_gyro[:, i]
    for i, name in enumerate(LAYOUT.accel_fields):
        fr[name] = res.counts_accel[:, i]
    fr["status"] = status_bytes(res)
    raw = fr.view(np.uint8).reshape(n, LAYOUT.frame_length)
    fr["checksum"] = LAYOUT.checksum(raw)
    return fr.tobytes()


def sidecar_doc(res: SimResult, first_counter: int = 0) -> dict:
    """The logger's sidecar: UTC time of the first frame's sample (end of its interval)."""
    dt_ns = S_TO_NS // int(res.rate_hz)
    start = int(res.t0_ns) + dt_ns
    return {
        "format": "bp3010-sidecar/1",
        "start_time_utc": format_utc_ns(start),
        "start_time_ns": start,
        "first_counter": int(first_counter),
        "rate_hz": int(res.rate_hz),
    }


def nmea_checksum(body: str) -> str:
    """XOR of the characters between ``$`` and ``*``, two upper-case hex digits."""
    return f"{reduce(lambda a, c: a ^ c, body.encode('ascii'), 0):02X}"


def _latlon_text(angle_rad: float, deg_digits: int, pos: str, neg: str) -> tuple[str, str]:
    negative, deg, units = latlon_minute_units(np.array([angle_rad]))
    d = NMEA_LATLON_MINUTE_DECIMALS
    whole, frac = divmod(int(units[0]), 10**d)
    return f"{int(deg[0]):0{deg_digits}d}{whole:02d}.{frac:0{d}d}", (neg if negative[0] else pos)


def nmea_sentences(res: SimResult) -> list[str]:
    """GGA, RMC, VTG per GPS epoch, each ``$...*hh`` without line end."""
    out = []
    sep = res.geoid_separation_m
    for k in range(res.gps_t_s.shape[0]):
        t_ns = int(res.t0_ns) + int(round(res.gps_t_s[k] * S_TO_NS))
        sec, ns = divmod(t_ns, S_TO_NS)
        d = _dt.datetime.fromtimestamp(sec, tz=_dt.timezone.utc)
        hms = d.strftime("%H%M%S") + f".{ns // 10_000_000:02d}"
        date = d.strftime("%d%m%y")
        if res.gps_fix_quality[k] > 0:
            lat, ns_ = _latlon_text(res.gps_lat[k], 2, "N", "S")
            lon, ew = _latlon_text(res.gps_lon[k], 3, "E", "W")
            alt = f"{res.gps_alt_msl[k]:.{NMEA_ALT_DECIMALS}f}"
            kn_val = res.gps_speed[k] / KNOT_TO_M_PER_S
            kn = f"{kn_val:.{NMEA_SPEED_KNOT_DECIMALS}f}"
            kmh = f"{res.gps_speed[k] * 3.6:.3f}"
            crs = f"{res.gps_course[k] * RAD_TO_DEG:.{NMEA_COURSE_DEG_DECIMALS}f}"
            hdop = f"{res.gps_hdop[k]:.{NMEA_HDOP_DECIMALS}f}"
            gga = ["GPGGA", hms, lat, ns_, lon, ew, str(int(res.gps_fix_quality[k])),
                   f"{int(res.gps_num_sats[k]):02d}", hdop, alt, "M", f"{sep:.1f}", "M", "", ""]
            rmc = ["GPRMC", hms, "A", lat, ns_, lon, ew, kn, crs, date, "", "", "A"]
            vtg = ["GPVTG", crs, "T", "", "M", kn, "N", kmh, "K", "A"]
        else:
            gga = ["GPGGA", hms, "", "", "", "", "0", "00", NO_FIX_HDOP_TEXT, "", "", "", "", "", ""]
            rmc = ["GPRMC", hms, "V", "", "", "", "", "", "", date, "", "", "N"]
            vtg = ["GPVTG", "", "T", "", "M", "", "N", "", "K", "N"]
        for fields in (gga, rmc, vtg):
            body = ",".join(fields)
            out.append(f"${body}*{nmea_checksum(body)}")
    return out


def truth_frame(res: SimResult):
    """The truth as a polars DataFrame at the IMU rate (columns: module docstring)."""
    import polars as pl

    dt_ns = S_TO_NS // int(res.rate_hz)
    t_ns = int(res.t0_ns) + np.arange(res.truth_t_s.shape[0], dtype=np.int64) * dt_ns
    return pl.DataFrame(
        {
            "t_ns": pl.Series(t_ns, dtype=pl.Int64),
            "time": pl.Series(t_ns, dtype=pl.Int64).cast(pl.Datetime("ns", "UTC")),
            "lat_deg": res.truth_lat * RAD_TO_DEG,
            "lon_deg": res.truth_lon * RAD_TO_DEG,
            "height_m": res.truth_h,
            "vel_n_m_per_s": res.truth_vel_n[:, 0],
            "vel_e_m_per_s": res.truth_vel_n[:, 1],
            "vel_d_m_per_s": res.truth_vel_n[:, 2],
            "roll_deg": res.truth_roll * RAD_TO_DEG,
            "pitch_deg": res.truth_pitch * RAD_TO_DEG,
            "yaw_deg": res.truth_yaw * RAD_TO_DEG,
        }
    )


def _schedule_rows(res: SimResult) -> tuple[str | None, list[dict]]:
    rows = []
    kind = None
    for e in res.schedule:
        if "rate_rad_per_s" in e:
            kind = "rates"
            rows.append({"t_start_s": e["t_start_s"], "t_end_s": e["t_end_s"], "axis": e["axis"],
                         "rate_deg_per_s": e["rate_rad_per_s"] * RAD_TO_DEG})
        else:
            kind = "positions"
            rows.append({"t_start_s": e["t_start_s"], "t_end_s": e["t_end_s"],
                         "roll_deg": e["roll_rad"] * RAD_TO_DEG, "pitch_deg": e["pitch_rad"] * RAD_TO_DEG,
                         "yaw_deg": e["yaw_rad"] * RAD_TO_DEG})
    return kind, rows


def scenario_doc(res: SimResult, files: list[str] | None = None) -> dict:
    """``scenario.json``: what was simulated, with units in the key names."""
    i = res.initial
    _, rows = _schedule_rows(res)
    return {
        "format": SCENARIO_FORMAT,
        "scenario": res.scenario,
        "seed": res.seed,
        "imu_profile": res.imu_profile,
        "rate_hz": int(res.rate_hz),
        "t0_ns": int(res.t0_ns),
        "t0_utc": format_utc_ns(res.t0_ns),
        "duration_s": res.duration_s,
        "distance_m": res.distance_m,
        "n_frames": res.n_samples,
        "n_gps_epochs": int(res.gps_t_s.shape[0]),
        "n_gps_fixes": int(np.sum(res.gps_fix_quality > 0)),
        "outages_s": [[a, b] for a, b in res.outages],
        "engine_on_s": [[a, b] for a, b in res.engine_intervals],
        "schedule": rows,
        "geoid_separation_m": res.geoid_separation_m,
        "gps_sigma_pos_ned_m": GPS_POS_SIGMA_NED_M.tolist(),
        "gps_sigma_vel_ned_m_per_s": GPS_VEL_SIGMA_NED_M_PER_S.tolist(),
        "gps_pos_correlation_s": GPS_POS_CORRELATION_S,
        "initial_state": {
            "lat_deg": i.lat * RAD_TO_DEG,
            "lon_deg": i.lon * RAD_TO_DEG,
            "height_m": i.h,
            "vel_n_m_per_s": i.v_n.tolist(),
            "q_nb": i.q_nb.tolist(),
            "roll_deg": i.roll * RAD_TO_DEG,
            "pitch_deg": i.pitch * RAD_TO_DEG,
            "yaw_deg": i.yaw * RAD_TO_DEG,
        },
        "files": files or [],
    }


def _csv(rows: list[dict]) -> bytes:
    keys = list(rows[0])
    lines = [",".join(keys)]
    for r in rows:
        lines.append(",".join(str(r[k]) if isinstance(r[k], str) else repr(float(r[k])) for k in keys))
    return ("\n".join(lines) + "\n").encode("ascii")


def write_captures(res: SimResult, outdir: str | Path, first_counter: int = 0) -> dict[str, Path]:
    """Write every capture of a simulation into ``outdir`` (created if needed).

    Returns
    -------
    dict
        File role (``imu``, ``sidecar``, ``nmea``, ``truth``, ``scenario``, and ``rates``
        or ``positions``) to path.
    """
    _require_counts(res)
    if not 0 <= first_counter < LAYOUT.counter_modulo:
        raise ConfigError(f"first_counter must be in [0, {LAYOUT.counter_modulo})")
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise ConfigError("output exists and is not a directory", path=outdir)
    files: dict[str, Path] = {}

    p = outdir / IMU_FILE
    with atomic_output(p) as f:
        f.write(build_frames(res, first_counter))
    files["imu"] = p
    p = outdir / SIDECAR_FILE
    with atomic_output(p) as f:
        f.write((json.dumps(sidecar_doc(res, first_counter), indent=2) + "\n").encode())
    files["sidecar"] = p
    p = outdir / NMEA_FILE
    with atomic_output(p) as f:
        f.write("".join(s + "\r\n" for s in nmea_sentences(res)).encode("ascii"))
    files["nmea"] = p
    p = outdir / TRUTH_FILE
    with atomic_path(p) as tmp:
        truth_frame(res).write_parquet(tmp, compression="zstd")
    files["truth"] = p
    kind, rows = _schedule_rows(res)
    if kind is not None:
        p = outdir / (RATES_FILE if kind == "rates" else POSITIONS_FILE)
        with atomic_output(p) as f:
            f.write(_csv(rows))
        files[kind] = p
    p = outdir / SCENARIO_FILE
    names = sorted([q.name for q in files.values()] + [SCENARIO_FILE])
    with atomic_output(p) as f:
        f.write((json.dumps(scenario_doc(res, names), indent=2) + "\n").encode())
    files["scenario"] = p
    return files


def summary(res: SimResult, files: dict[str, Path]) -> dict:
    """Machine-readable summary of a run of ``insgps simulate``."""
    return {
        "scenario": res.scenario,
        "seed": res.seed,
        "imu_profile": res.imu_profile,
        "duration_s": res.duration_s,
        "distance_m": res.distance_m,
        "frames": res.n_samples,
        "gps_epochs": int(res.gps_t_s.shape[0]),
        "gps_fixes": int(np.sum(res.gps_fix_quality > 0)),
        "outages_s": [[a, b] for a, b in res.outages],
        "saturated_frames": int(np.sum(res.gyro_saturated | res.accel_saturated)),
        "files": {k: str(v) for k, v in files.items()},
    }
