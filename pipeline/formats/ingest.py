"""Captures -> MCAP recording: the raw IMU and GPS logs users have, as protobuf channels.

``ingest_captures(imu, gps, output, ...)`` reads an IMU capture (BP3010 serial bytes, u-blox
UBX with ESF-RAW/ESF-MEAS, KF-GINS IMU text, generic IMU CSV) and one or more GPS logs
(NMEA 0183, UBX NAV-PVT, KF-GINS GNSS text), each format detected from content unless given,
and writes (:class:`pipeline.mcap.writer.McapBulkWriter`: zstd chunks, CRCs, atomic rename):

``/imu/raw`` (``insgps.ImuIncrements``)
    Increments as measured, body axes of the IMU (no mounting rotation applied): ``dtheta``
    rad, ``dv`` m/s over ``dt_s``; BP3010 ``counter`` and ``status`` as transmitted. Sensors
    that report rates (ESF) are integrated over the sample period: ``dtheta = omega * dt``,
    ``dv = f * dt`` with ``dt`` the time to the previous sample (rectangular rule).
``/gps/fix`` (``foxglove.LocationFix``)
    Fixes with a position only; ``altitude`` is the ellipsoidal height. ENU covariance
    ``diag(sigma_e^2, sigma_n^2, sigma_u^2)`` with type 2 (DIAGONAL_KNOWN) when the receiver
    reports sigmas (NMEA GST, UBX hAcc/vAcc, KF-GINS std), else zeros with type 0 (UNKNOWN),
    so the processing uses its configured sigma.
``/gps/velocity`` (``insgps.GpsVelocity``), ``/gps/quality`` (``insgps.GpsQuality``)
    Velocity over ground and fix quality at the times of the fixes.

``log_time`` is the sample's own UTC time in int64 ns. MCAP metadata: ``insgps.sources``
(file names, sizes, SHA-256, formats, start-time source), ``insgps.ingest_report`` (the JSON
report) and ``insgps.mounting`` (``imu_rotation_deg``, ``lever_arm_m``: recording metadata,
never applied to the samples).

Fix types (``GpsQuality.fix_type``): NMEA GSA mode (1 -> 0, 2 -> 2D, 3 -> 3D) when the epoch
has one, else from the GGA quality (0 -> 0, 6 -> 1 dead reckoning, others -> 3); UBX
NAV-PVT ``fixType`` as is; KF-GINS text 3.
"""

from __future__ import annotations

import dataclasses

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from pipeline.errors import ConfigError, InputFormatError

IMU_FORMATS = ("bp3010", "ubx", "kfgins", "csv")
GPS_FORMATS = ("nmea", "ubx", "kfgins", "rtklib")
TOPICS = ("/imu/raw", "/gps/fix", "/gps/velocity", "/gps/quality")
_DETECT_BYTES = 1 << 16


# ---------------------------------------------------------------------------------- detect
def detect_format(data: bytes, role: str, path=None) -> str:
    """Format of a capture from its first bytes.

    Parameters
    ----------
    data : bytes
        The capture (only the first 64 KiB are looked at).
    role : {"imu", "gps"}
    path : path, optional
        For the error message.

    Returns
    -------
    str
        ``bp3010`` / ``ubx`` / ``kfgins`` / ``csv`` for the IMU, ``nmea`` / ``ubx`` /
        ``rtklib`` / ``kfgins`` for the GPS.

    Raises
    ------
    InputFormatError
        When no known format matches (names the file and offset 0).
    """
    head = bytes(data[:_DETECT_BYTES])
    if not head:
        raise InputFormatError("empty file", path=path, offset=0)
    from pipeline.formats.ubx import count_ubx_frames

    if count_ubx_frames(head) >= 2 or (count_ubx_frames(head) >= 1 and len(data) < 512):
        return "ubx"
    if role == "imu":
        from pipeline.formats.bp3010 import LAYOUT, _scan_frames

        buf = np.frombuffer(head, np.uint8)
        offs, _ = _scan_frames(buf, LAYOUT.frame_length, LAYOUT.sync, LAYOUT.checksum_first,
                               LAYOUT.checksum_last, LAYOUT.checksum_offset,
                               LAYOUT.dtype.fields["counter"][1], LAYOUT.counter_modulo)
        if offs.size >= 3 and offs.size * LAYOUT.frame_length >= 0.5 * len(head):
            return "bp3010"
    else:
        from pipeline.formats.nmea import frame_sentences

        sentences, _, _ = frame_sentences(head)
        if sentences:
            return "nmea"
        from pipeline.formats.rtklib import sniff_rtklib

        if sniff_rtklib(head):
            return "rtklib"
    from pipeline.formats.textlogs import sniff_text

    kind = sniff_text(head)
    if kind == "numeric":
        return "kfgins"
    if kind == "csv" and role == "imu":
        return "csv"
    want = "BP3010, UBX, KF-GINS text or CSV" if role == "imu" else "NMEA 0183, UBX, RTKLIB .pos or KF-GINS text"
    raise InputFormatError(f"unknown {role.upper()} format (expected {want}); give --{role}-format",
                           path=path, offset=0)


# ---------------------------------------------------------------------------------- sources
def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as e:
        raise InputFormatError(f"cannot read: {e.strerror or e}", path=path) from None


def _source_entry(path: Path, data: bytes, role: str, fmt: str, **extra) -> dict:
    return {"role": role, "file": path.name, "path": str(path), "size_bytes": len(data),
            "sha256": hashlib.sha256(data).hexdigest(), "format": fmt, **extra}


@dataclass
class ImuStream:
    """IMU samples ready for ``/imu/raw`` (all (N,) or (N, 3), time first)."""

    t_ns: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray
    dt_s: np.ndarray
    counter: np.ndarray
    status: np.ndarray


@dataclass
class GpsStream:
    """GPS epochs ready for ``/gps/fix``, ``/gps/velocity``, ``/gps/quality``."""

    t_ns: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    height_m: np.ndarray
    sigma_enu_m: np.ndarray  # (N, 3) 1-sigma E, N, U; NaN when unknown
    vel_ned: np.ndarray  # (N, 3) m/s, NaN when unknown
    speed_m_s: np.ndarray
    course_deg: np.ndarray
    sigma_speed_m_s: np.ndarray
    fix_type: np.ndarray
    num_sv: np.ndarray
    hdop: np.ndarray
    vdop: np.ndarray
    pdop: np.ndarray
    sigma_llh_m: np.ndarray  # (N, 3) lat, lon, alt sigmas for /gps/quality
    # (N,) bool: sigma_enu_m derived from the fix quality (covariance type APPROXIMATED)
    sigma_approximated: np.ndarray | None = None

    @staticmethod
    def concat(parts: Sequence["GpsStream"]) -> "GpsStream":
        names = GpsStream.__dataclass_fields__.keys()
        for p in parts:
            if p.sigma_approximated is None:
                p.sigma_approximated = np.zeros(p.t_ns.size, dtype=bool)
        cat = {k: np.concatenate([getattr(p, k) for p in parts]) for k in names}
        order = np.argsort(cat["t_ns"], kind="stable")
        return GpsStream(**{k: v[order] for k, v in cat.items()})


def _imu_from_bp3010(d) -> ImuStream:
    return ImuStream(t_ns=d.t_ns, dtheta=d.dtheta_b, dv=d.dv_b, dt_s=1.0 / d.rate_hz.astype(np.float64),
                     counter=(d.counter % 256).astype(np.uint32), status=d.status.astype(np.uint32))


#: 1-sigma position error per GGA fix quality when the receiver reports none (no GST):
#: (horizontal per axis, vertical) in metres, and whether they scale with the HDOP. Typical
#: figures of each positioning mode: autonomous code positioning about 1.5 m per horizontal
#: axis at HDOP 1 (a user range error of ~1.5 m; Kaplan & Hegarty, *Understanding GPS/GNSS*,
#: 3rd ed., ch. 7), SBAS / code differential a few decimetres to a metre, RTK fixed
#: centimetres, RTK float decimetres (the ambiguities not resolved), dead reckoning metres
#: and growing. Vertical twice the horizontal (VDOP is typically 1.5-2 x HDOP).
GGA_QUALITY_SIGMA_M = {
    1: (1.5, 3.0, True),     # autonomous GNSS (SPS)
    2: (0.7, 1.4, True),     # differential (DGPS, SBAS)
    3: (1.5, 3.0, True),     # PPS
    4: (0.02, 0.04, False),  # RTK fixed
    5: (0.30, 0.60, False),  # RTK float
    6: (10.0, 20.0, False),  # dead reckoning
    7: (1.0, 2.0, False),    # manual input
    8: (1.5, 3.0, True),     # simulator
    9: (0.7, 1.4, True),     # SBAS (NMEA 4.11)
}


#: 1-sigma horizontal velocity error per axis (m/s) of a receiver that reports none, by GGA
#: fix quality: Doppler velocity is good to a few cm/s at RTK-grade receivers, about 0.1 m/s
#: for modern autonomous receivers and 0.2-0.5 m/s for older ones and in dynamics; the
#: larger value is taken for autonomous fixes (an unknown receiver), 0.1 m/s where the fix
#: quality says the receiver tracks carrier phase (the antenna's own sway on a hand-held or
#: vibrating mount, and the velocity's filtering, stay in the error).
GGA_QUALITY_VELOCITY_SIGMA_M_PER_S = {1: 0.3, 2: 0.2, 3: 0.3, 4: 0.1, 5: 0.15, 6: 1.0, 7: 1.0, 8: 0.3, 9: 0.2}


def sigma_from_quality(quality: np.ndarray, hdop: np.ndarray) -> np.ndarray:
    """(N, 3) 1-sigma E, N, U (m) from the GGA fix quality and HDOP
    (:data:`GGA_QUALITY_SIGMA_M`); NaN for an unknown quality. An unknown HDOP counts as 1,
    and HDOP is clipped to [0.5, 20]; RTK sigmas are scaled by max(1, HDOP)."""
    q = np.asarray(quality, dtype=np.int64)
    hd = np.asarray(hdop, dtype=np.float64)
    hd = np.clip(np.where(np.isfinite(hd), hd, 1.0), 0.5, 20.0)
    out = np.full((q.size, 3), np.nan)
    for code, (sh, sv, by_dop) in GGA_QUALITY_SIGMA_M.items():
        m = q == code
        k = hd[m] if by_dop else np.maximum(hd[m], 1.0)
        out[m, 0] = out[m, 1] = sh * k
        out[m, 2] = sv * k
    return out


def _gps_from_nmea(d) -> GpsStream:
    f = d.fixes
    n = f["t_ns"].size
    fix_type = np.where(f["fix_type"] >= 2, f["fix_type"], np.where(f["fix_type"] == 1, 0, -1))
    from_q = np.where(f["quality"] == 0, 0, np.where(f["quality"] == 6, 1, 3))
    fix_type = np.where(fix_type < 0, from_q, fix_type)
    sig_llh = np.stack([f["sigma_lat_m"], f["sigma_lon_m"], f["sigma_alt_m"]], axis=1)
    sig_enu = sig_llh[:, [1, 0, 2]]
    # no GST: the sigmas of the fix quality (RTK fixed, float, DGPS, SPS ...) and HDOP
    approx = ~np.all(np.isfinite(sig_enu), axis=1)
    sig_enu = np.where(approx[:, None], sigma_from_quality(f["quality"], f["hdop"]), sig_enu)
    approx &= np.all(np.isfinite(sig_enu), axis=1)
    q = np.asarray(f["quality"], dtype=np.int64)
    sig_speed = np.full(n, np.nan)
    for code, sv in GGA_QUALITY_VELOCITY_SIGMA_M_PER_S.items():
        sig_speed[approx & (q == code)] = sv
    vel = np.stack([f["vel_n_m_s"], f["vel_e_m_s"], np.full(n, np.nan)], axis=1)
    height = np.where(np.isfinite(f["height_m"]), f["height_m"], np.nan)
    return GpsStream(t_ns=f["t_ns"], lat_deg=f["lat_deg"], lon_deg=f["lon_deg"], height_m=height,
                     sigma_enu_m=sig_enu, vel_ned=vel, speed_m_s=f["speed_m_s"], course_deg=f["track_deg"],
                     sigma_speed_m_s=sig_speed, fix_type=fix_type.astype(np.uint32),
                     num_sv=np.clip(f["num_sv"], 0, None).astype(np.uint32), hdop=f["hdop"], vdop=f["vdop"],
                     pdop=f["pdop"], sigma_llh_m=sig_llh, sigma_approximated=approx)


def _stream_report(t_ns: np.ndarray, nominal_ns: int | None = None) -> dict:
    """Time span and gaps (steps above 1.5 x the median step) of a stream."""
    if t_ns.size == 0:
        return {"count": 0}
    dt = np.diff(t_ns)
    step = int(np.median(dt)) if dt.size else 0
    if nominal_ns:
        step = nominal_ns
    big = np.flatnonzero(dt > 1.5 * step) if dt.size else np.zeros(0, int)
    return {"count": int(t_ns.size), "time_start_ns": int(t_ns[0]), "time_end_ns": int(t_ns[-1]),
            "span_s": float((t_ns[-1] - t_ns[0]) * 1e-9), "median_step_s": step * 1e-9,
            "n_gaps": int(big.size), "max_gap_s": float(dt.max() * 1e-9) if dt.size else 0.0,
            "non_increasing": int(np.count_nonzero(dt <= 0)) if dt.size else 0}


def _parse_vector(value, name: str) -> np.ndarray:
    if value is None:
        return np.zeros(3)
    if isinstance(value, str):
        try:
            v = [float(x) for x in value.split(",")]
        except ValueError:
            raise ConfigError(f"--{name} {value!r}: expected three numbers X,Y,Z") from None
    else:
        v = [float(x) for x in value]
    if len(v) != 3 or not np.all(np.isfinite(v)):
        raise ConfigError(f"--{name}: expected three finite numbers, got {value!r}")
    return np.asarray(v, np.float64)


# ---------------------------------------------------------------------------------- ingest
def load_imu(path, fmt: str | None = None, *, start_time=None, gps_week=None, csv_options=None,
             week_hint: int | None = None):
    """Parse an IMU capture. Returns ``(ImuStream, report dict, source dict)``."""
    p = Path(path)
    data = _read(p)
    # CSV options say the file is a CSV (a headerless one sniffs as KF-GINS numbers)
    fmt = fmt or ("csv" if csv_options else detect_format(data, "imu", p))
    if fmt not in IMU_FORMATS:
        raise ConfigError(f"--imu-format {fmt!r}: expected one of {', '.join(IMU_FORMATS)}")
    extra = {}
    if fmt == "bp3010":
        from pipeline.formats.bp3010 import load_sidecar, parse_bp3010, parse_iso8601_ns

        t0 = parse_iso8601_ns(start_time) if isinstance(start_time, str) else start_time
        sidecar = None if t0 is not None else load_sidecar(p)
        d = parse_bp3010(data, path=p, start_time_ns=t0, sidecar=sidecar)
        extra["start_time_source"] = d.report.start_time_source
        if sidecar is not None:
            from pipeline.formats.bp3010 import sidecar_path

            sp = sidecar_path(p)
            extra["sidecar"] = {"file": sp.name, "sha256": hashlib.sha256(sp.read_bytes()).hexdigest()}
        return _imu_from_bp3010(d), d.report.to_dict(), _source_entry(p, data, "imu", fmt, **extra)
    if fmt == "ubx":
        from pipeline.formats.ubx import parse_ubx

        d = parse_ubx(data, path=p)
        imu = d.imu_stream()
        if imu is None:
            raise InputFormatError("UBX log has no ESF-RAW/ESF-MEAS IMU samples with time", path=p)
        return (ImuStream(**imu), d.report.to_dict(),
                _source_entry(p, data, "imu", fmt, start_time_source="ubx time tags + NAV-PVT"))
    from pipeline.formats.textlogs import parse_imu_csv, parse_kfgins_imu

    week = gps_week if gps_week is not None else week_hint
    if fmt == "kfgins":
        d = parse_kfgins_imu(data, path=p, gps_week=week)
    else:
        d = parse_imu_csv(data, path=p, options=csv_options or {}, gps_week=week)
    src = "--gps-week" if gps_week is not None else ("GPS dates" if week_hint is not None else "file")
    return (ImuStream(t_ns=d.t_ns, dtheta=d.dtheta, dv=d.dv, dt_s=d.dt_s,
                      counter=np.zeros(d.t_ns.size, np.uint32), status=np.zeros(d.t_ns.size, np.uint32)),
            d.report, _source_entry(p, data, "imu", fmt, start_time_source=src))


def load_gps(path, fmt: str | None = None, *, gps_week=None, date=None):
    """Parse one GPS log. Returns ``(GpsStream, report dict, source dict)``."""
    p = Path(path)
    data = _read(p)
    fmt = fmt or detect_format(data, "gps", p)
    if fmt not in GPS_FORMATS:
        raise ConfigError(f"--gps-format {fmt!r}: expected one of {', '.join(GPS_FORMATS)}")
    if fmt == "nmea":
        from pipeline.formats.nmea import parse_nmea

        d = parse_nmea(data, path=p, date=date)
        return _gps_from_nmea(d), d.report.to_dict(), _source_entry(p, data, "gps", fmt,
                                                                     date_source=d.report.date_source)
    if fmt == "ubx":
        from pipeline.formats.ubx import parse_ubx

        d = parse_ubx(data, path=p)
        g = d.gps_stream()
        return GpsStream(**g), d.report.to_dict(), _source_entry(p, data, "gps", fmt)
    if fmt == "rtklib":
        from pipeline.formats.rtklib import parse_rtklib_pos

        cols, rep = parse_rtklib_pos(data, path=p)
        return GpsStream(**cols), rep, _source_entry(p, data, "gps", fmt)
    from pipeline.formats.textlogs import parse_kfgins_gnss

    d = parse_kfgins_gnss(data, path=p, gps_week=gps_week)
    return GpsStream(**d.gps_columns()), d.report, _source_entry(p, data, "gps", fmt)


def gps_week_of(t_ns: np.ndarray) -> int | None:
    """GPS week of the first time in ``t_ns`` (UTC ns), for text logs in seconds of week."""
    if t_ns.size == 0:
        return None
    from pipeline.formats.textlogs import utc_ns_to_gps_week

    return utc_ns_to_gps_week(int(t_ns[0]))


def _cpus() -> int:
    """CPUs this process may run on (its affinity mask where the platform has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def ingest_captures(
    imu,
    gps,
    output,
    *,
    imu_format: str | None = None,
    gps_format: str | None = None,
    start_time: str | int | None = None,
    gps_week: int | None = None,
    date: str | None = None,
    imu_rotation_deg=None,
    lever_arm_m=None,
    csv_options: dict | None = None,
    imu_clock: str = "auto",
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Ingest an IMU capture and GPS logs into an MCAP recording.

    Parameters
    ----------
    imu : path
        IMU capture.
    gps : path or sequence of paths
        GPS logs (merged by time).
    output : path
        The recording to write (temp file, renamed when complete; inputs are only read).
    imu_format, gps_format : str, optional
        Override detection (``bp3010|ubx|kfgins|csv``, ``nmea|ubx|kfgins``).
    start_time : ISO 8601 str or UTC ns, optional
        BP3010 time of the first accepted frame (instead of the sidecar).
    gps_week : int, optional
        GPS week for logs stamped in seconds of week (else from the GPS dates).
    date : ``YYYY-MM-DD``, optional
        UTC date for NMEA logs without RMC.
    imu_rotation_deg : (3,) or ``"R,P,Y"``
        Mounting rotation roll, pitch, yaw of the IMU in the vehicle, deg (metadata only).
    lever_arm_m : (3,) or ``"X,Y,Z"``
        IMU-to-antenna lever arm in body axes, m (metadata only).
    csv_options : dict, optional
        Options of the generic CSV reader (:func:`pipeline.formats.textlogs.parse_imu_csv`).
    imu_clock : ``auto`` | ``keep``
        ``auto``: an IMU stamped on another clock than the GNSS (time since boot, GPS time
        against UTC ...) is put on the GNSS clock by the turns both see
        (:func:`pipeline.formats.clock.align_imu_clock`; report ``imu_clock``); ``keep``: the
        stamps as read.
    progress : callable, optional
        Called with a short stage name.

    Returns
    -------
    dict
        The integrity report (also stored as ``insgps.ingest_report``).
    """
    say = progress or (lambda s: None)
    rot = _parse_vector(imu_rotation_deg, "imu-rotation")
    lever = _parse_vector(lever_arm_m, "lever-arm")
    gps_paths = [gps] if isinstance(gps, (str, Path)) else list(gps or [])
    if not gps_paths:
        raise ConfigError("at least one --gps file is needed")
    from pipeline.paths import check_outputs, regular_input

    ins = {"--imu": Path(imu)}
    ins.update({f"--gps {gp}": Path(gp) for gp in gps_paths})
    ins["the IMU sidecar"] = Path(str(imu) + ".json")
    check_outputs(ins, {"-o": Path(output)})
    for role, p in ins.items():
        if role != "the IMU sidecar":
            regular_input(p)
    say("reading GPS")
    gps_parts, gps_reports, sources = [], [], []
    for gp in gps_paths:
        try:
            g, rep, src = load_gps(gp, gps_format, gps_week=gps_week, date=date)
        except MemoryError:
            raise InputFormatError("too large to read into this process's memory", path=gp) from None
        gps_parts.append(g)
        gps_reports.append(rep)
        sources.append(src)
    g = GpsStream.concat(gps_parts)
    say("reading IMU")
    try:
        imu_s, imu_rep, imu_src = load_imu(imu, imu_format, start_time=start_time, gps_week=gps_week,
                                           csv_options=csv_options, week_hint=gps_week_of(g.t_ns))
    except MemoryError:
        raise InputFormatError("too large to read into this process's memory", path=imu) from None
    sources.insert(0, imu_src)
    if imu_s.t_ns.size == 0:
        raise InputFormatError("no IMU samples", path=imu)
    imu_s, clock = match_imu_clock(imu_s, g, imu_clock, imu_rep=imu_rep, progress=say)
    if clock is not None and clock.get("applied"):
        imu_src["clock_shift_ns"] = int(clock["shift_ns"])

    report = {
        "imu": {"format": imu_src["format"], **imu_rep, "stream": _stream_report(imu_s.t_ns)},
        "gps": [{"format": s["format"], **r} for s, r in zip(sources[1:], gps_reports)],
        "gps_stream": _stream_report(g.t_ns),
        "output": str(output),
    }
    if clock is not None:
        report["imu_clock"] = clock
    say("writing MCAP")
    write_recording(output, imu_s, g, report, sources, rot=rot, lever=lever,
                    start_time_source=str(imu_src.get("start_time_source", "")))
    report["sources"] = sources
    return report


def match_imu_clock(imu_s: ImuStream, g: GpsStream, imu_clock: str = "auto", *, imu_rep: dict | None = None,
                    progress: Callable[[str], None] | None = None) -> tuple[ImuStream, dict | None]:
    """Put an IMU stamped on another clock than the GNSS on the GNSS clock (``imu_clock``
    ``auto``; ``keep``: report only) by the turns both see
    (:func:`pipeline.formats.clock.align_imu_clock`).

    ``imu_rep`` (a reader's report, changed in place) with ``gyro_unit_silent`` also has the
    gyro unit decided from the GNSS turns: columns that name no unit and turned 57.3 x the
    course as rad/s are deg/s.

    Returns the (possibly re-stamped / re-scaled) stream and the report (None: no GNSS fix
    or nothing asked); the report's ``shift_ns`` is the offset added to the stamps."""
    if imu_clock not in ("auto", "keep"):
        raise ConfigError(f"--imu-clock {imu_clock!r}: expected auto or keep")
    silent_gyro = bool(imu_rep and imu_rep.get("gyro_unit_silent"))
    if not ((imu_clock == "auto" or silent_gyro) and g.t_ns.size and imu_s.t_ns.size):
        return imu_s, None
    if progress:
        progress("matching the IMU's turns to the GNSS's")
    from pipeline.formats.clock import align_imu_clock, gyro_in_degrees

    def match():
        return align_imu_clock(imu_s.t_ns, imu_s.dtheta, imu_s.dv, imu_s.dt_s, g.t_ns, g.lat_deg, g.lon_deg,
                               g.vel_ned)

    shift_ns, clock = match()
    if silent_gyro and gyro_in_degrees(clock):
        # CSV gyro columns that name no unit, read as rad/s, turned 57.3 x the GNSS course
        ratio = clock["turn_ratio_gnss_over_imu"]
        imu_s = dataclasses.replace(imu_s, dtheta=imu_s.dtheta * (np.pi / 180.0))
        imu_rep["options"]["gyro_unit"] = "deg/s"
        imu_rep["options_detected"]["gyro_unit"] = (
            f"from the GNSS turns: the gyro columns name no unit, and read as rad/s they turned "
            f"{1.0 / ratio:.1f} x the GNSS course (deg/s: 57.3)")
        shift_ns, clock = match()
    clock["stamps_as_read"] = {"time_start_ns": int(imu_s.t_ns[0]), "time_end_ns": int(imu_s.t_ns[-1])}
    if imu_clock == "keep":
        clock.update(applied=False, reason="--imu-clock keep: the stamps as read")
        clock.pop("rate_ppm", None)
    else:
        t = imu_s.t_ns + np.int64(shift_ns)
        if shift_ns:
            clock["shift_ns"] = int(shift_ns)
        if clock.get("rate_ppm"):
            # the IMU clock's rate: t + rate (t - mid), mid the GNSS time the blocks centre on
            rel = (t - np.int64(clock["rate_mid_ns"])).astype(np.float64)
            t = t + np.round(rel * (clock["rate_ppm"] * 1e-6)).astype(np.int64)
            clock["rate_applied"] = True
        if shift_ns or clock.get("rate_ppm"):
            imu_s = dataclasses.replace(imu_s, t_ns=t)
    return imu_s, clock


#: queued message bytes after which :func:`write_recording` writes chunks while copying
COPY_FLUSH_BYTES = 8 << 20


def write_recording(output, imu_s: ImuStream, g: GpsStream, report: dict, sources: list[dict], *,
                    rot: np.ndarray, lever: np.ndarray, start_time_source: str = "",
                    imu_metadata: dict[str, str] | None = None, gps_metadata: dict[str, str] | None = None,
                    extra_metadata: Sequence[tuple[str, dict[str, str]]] = (),
                    copy_from: Sequence | None = None) -> None:
    """Write the recording's channels (see the module docstring) from parsed streams.

    Every ingest path ends here (BP3010/UBX/text captures and ROS 2 bags): ``/imu/raw``,
    ``/gps/fix`` (fixes with a position), ``/gps/velocity`` and ``/gps/quality``, then the
    metadata ``insgps.sources``, ``insgps.ingest_report`` (``report`` as JSON, which gets
    ``gps_fixes_without_height``, ``overlap`` and ``messages`` here) and ``insgps.mounting``.

    ``imu_metadata`` / ``gps_metadata`` are added to the channel metadata of ``/imu/raw`` and
    ``/gps/fix`` (default frame ids ``imu`` and ``gps``); ``extra_metadata`` records go after
    the project's own. ``copy_from`` (a sequence of :class:`pipeline.mcap.reader.BatchStream`, read
    in turn) copies every message of those streams unchanged (data, log time, publish time,
    sequence) onto channels of the same topic, schema and metadata, interleaved by log time
    with the recording's own messages (bounded memory).
    """
    from pipeline.mcap.writer import McapBulkWriter
    from pipeline.formats.bp3010 import format_utc_ns

    t_imu = imu_s.t_ns
    n = g.t_ns.size
    cov = np.zeros((n, 9))
    known = np.all(np.isfinite(g.sigma_enu_m), axis=1)
    cov[known, 0] = g.sigma_enu_m[known, 0] ** 2
    cov[known, 4] = g.sigma_enu_m[known, 1] ** 2
    cov[known, 8] = g.sigma_enu_m[known, 2] ** 2
    approx = g.sigma_approximated if g.sigma_approximated is not None else np.zeros(n, dtype=bool)
    # LocationFix covariance type: 2 DIAGONAL_KNOWN (the receiver's own figures), 1
    # APPROXIMATED (from the fix quality, GGA_QUALITY_SIGMA_M), 0 UNKNOWN
    cov_type = np.where(known, np.where(approx, 1, 2), 0).astype(np.uint32)
    cov_full = getattr(g, "covariance_enu", None)  # (N, 9) with its own type, when the source has one
    if cov_full is not None:
        cov = np.asarray(cov_full, np.float64)
        cov_type = np.asarray(g.covariance_type, np.uint32)
    overlap = (n > 0 and t_imu.size > 0 and g.t_ns[-1] >= t_imu[0] and g.t_ns[0] <= t_imu[-1])
    report["overlap"] = bool(overlap)
    has_pos = np.isfinite(g.lat_deg) & np.isfinite(g.lon_deg) & np.isfinite(g.height_m)
    report["gps_fixes_without_height"] = int(np.count_nonzero(np.isfinite(g.lat_deg) & ~np.isfinite(g.height_m)))
    imu_md = {"frame_id": "imu", **(imu_metadata or {})}
    fix_md = {"frame_id": "gps", **(gps_metadata or {})}
    # chunks compressed on two threads where there are two CPUs (the file is the same)
    with McapBulkWriter(output, threads=2 if _cpus() > 1 else 1) as w:
        ch_imu = w.add_channel("/imu/raw", "insgps.ImuIncrements", metadata=imu_md)
        ch_fix = w.add_channel("/gps/fix", "foxglove.LocationFix", metadata=fix_md)
        ch_vel = w.add_channel("/gps/velocity", "insgps.GpsVelocity")
        ch_q = w.add_channel("/gps/quality", "insgps.GpsQuality")
        sel = np.flatnonzero(has_pos)
        rows = [(ch_imu, t_imu, {
            "dtheta_x_rad": imu_s.dtheta[:, 0], "dtheta_y_rad": imu_s.dtheta[:, 1],
            "dtheta_z_rad": imu_s.dtheta[:, 2], "dv_x_m_per_s": imu_s.dv[:, 0],
            "dv_y_m_per_s": imu_s.dv[:, 1], "dv_z_m_per_s": imu_s.dv[:, 2],
            "dt_s": imu_s.dt_s, "counter": imu_s.counter, "status": imu_s.status})]
        if sel.size:
            rows.append((ch_fix, g.t_ns[sel], {
                "latitude": g.lat_deg[sel], "longitude": g.lon_deg[sel], "altitude": g.height_m[sel],
                "position_covariance": cov[sel], "position_covariance_type": cov_type[sel],
                "frame_id": fix_md["frame_id"]}))
        if n:
            rows.append((ch_vel, g.t_ns, {
                "vel_n_m_per_s": g.vel_ned[:, 0], "vel_e_m_per_s": g.vel_ned[:, 1],
                "vel_d_m_per_s": g.vel_ned[:, 2], "speed_m_per_s": g.speed_m_s,
                "course_deg": g.course_deg, "sigma_speed_m_per_s": g.sigma_speed_m_s}))
            rows.append((ch_q, g.t_ns, {
                "fix_type": g.fix_type, "num_satellites": g.num_sv, "hdop": g.hdop, "vdop": g.vdop,
                "pdop": g.pdop, "sigma_lat_m": g.sigma_llh_m[:, 0], "sigma_lon_m": g.sigma_llh_m[:, 1],
                "sigma_alt_m": g.sigma_llh_m[:, 2]}))
        pos = [0] * len(rows)

        def emit(t_end: int | None) -> None:
            for k, (cid, t, cols) in enumerate(rows):
                a = pos[k]
                b = t.size if t_end is None else int(np.searchsorted(t, t_end, side="left"))
                if b > a:
                    w.write(cid, t[a:b], {c: (v[a:b] if isinstance(v, np.ndarray) else v) for c, v in cols.items()})
                    pos[k] = b

        if copy_from:
            out_ids: dict[tuple, int] = {}
            for stream in copy_from:
                for batch in stream:
                    t_end = None
                    for cid, msgs in batch.messages.items():
                        if not len(msgs):
                            continue
                        ch = stream.channels[cid]
                        sch = stream.schemas.get(ch.schema_id)
                        key = (ch.topic, ch.message_encoding, None if sch is None else (sch.name, sch.data))
                        new = out_ids.get(key)
                        if new is None:
                            new = out_ids[key] = w.copy_channel_record(sch, ch)
                        w.copy_messages(new, msgs)
                        t_max = int(msgs.log_time.max()) + 1
                        t_end = t_max if t_end is None else max(t_end, t_max)
                    if t_end is not None:
                        emit(t_end)
                    if w.pending_bytes >= COPY_FLUSH_BYTES:
                        w.flush()
        emit(None)
        report["messages"] = {"/imu/raw": int(t_imu.size), "/gps/fix": int(sel.size),
                              "/gps/velocity": int(n), "/gps/quality": int(n)}
        w.add_metadata("insgps.sources", {
            "files": json.dumps(sources),
            "imu_format": sources[0]["format"],
            "gps_formats": ",".join(s["format"] for s in sources[1:]),
            "start_time_source": start_time_source,
            "imu_time_start_utc": format_utc_ns(int(t_imu[0])),
        })
        w.add_metadata("insgps.ingest_report", {"json": json.dumps(report, default=_json_default)})
        w.add_metadata("insgps.mounting", {
            "imu_rotation_deg": json.dumps(rot.tolist()), "lever_arm_m": json.dumps(lever.tolist()),
            "imu_rotation_convention": "roll, pitch, yaw of C_vb (ZYX), degrees",
            "lever_arm_frame": "body (forward-right-down), IMU to antenna, metres"})
        for name, md in extra_metadata:
            w.add_metadata(name, md)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)
