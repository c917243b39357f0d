"""RTKLIB solution files (``.pos``): the output of RTKPOST / ``rnx2rtkp`` / RTKNAVI and their
demo5 forks, the usual form of a post-processed (PPK) or logged RTK trajectory.

Format (RTKLIB 2.4.x manual, appendix B "solution file format", and ``outsolhead`` /
``outsol`` of its ``solution.c``; read from the manual's description, no code carried over):

- header lines start with ``%``; the last one names the columns, e.g.
  ``%  GPST   latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m)   sde(m)   sdu(m)
  sdne(m)  sdeu(m)  sdun(m) age(s)  ratio`` and, where velocities are output (demo5
  ``out-outvel``), ``vn(m/s) ve(m/s) vu(m/s) sdvn sdve sdvu sdvne sdveu sdvun``;
- the time is ``yyyy/mm/dd hh:mm:ss.sss`` or ``week tow``, in GPST, UTC or JST as the
  header's first name says;
- the position is geodetic latitude / longitude in degrees (``latitude(deg)``) or in degrees,
  minutes and seconds (``latitude(d'")``: three fields each), or ECEF x / y / z (``x-ecef(m)``);
  a baseline (``e-baseline(m)``) has no absolute position and is refused;
- ``Q``: 1 fix, 2 float, 3 SBAS, 4 DGPS, 5 single, 6 PPP (7 dead reckoning in demo5);
  ``ns`` satellites;
- the standard deviations ``sdn sde sdu`` (or ``sdx sdy sdz``), and the covariances as
  ``sign(c) sqrt(|c|)`` (``sdne sdeu sdun`` / ``sdxy sdyz sdzx``);
- heights are ellipsoidal unless a header comment says ``height=geodetic`` (then above
  RTKLIB's geoid: read as they are and said so in the report).

The sigmas are the file's; where it gives none (zeros), the fix quality's
(:data:`pipeline.formats.ingest.GGA_QUALITY_SIGMA_M`, via :data:`Q_TO_GGA_QUALITY`).
"""

from __future__ import annotations

import calendar
import re

import numpy as np

from pipeline.errors import InputFormatError

#: RTKLIB solution quality Q -> the NMEA GGA fix quality of the same mode (for the default
#: sigmas and the quality channel): fix -> RTK fixed (4), float -> RTK float (5), SBAS -> 9,
#: DGPS -> 2, single -> 1, PPP -> 5 (decimetres, like a float solution), dead reckoning -> 6.
Q_TO_GGA_QUALITY = {1: 4, 2: 5, 3: 9, 4: 2, 5: 1, 6: 5, 7: 6}

_CAL = re.compile(r"^(\d{4})/(\d{1,2})/(\d{1,2})$")
_HMS = re.compile(r"^(\d{1,2}):(\d{2}):(\d{2}(?:\.\d*)?)$")
_TIME_SYSTEMS = ("GPST", "UTC", "JST")


def sniff_rtklib(head: bytes) -> bool:
    """Whether the first bytes of a file are an RTKLIB solution file: a ``%`` header naming
    a time system and a position, or rows starting ``yyyy/mm/dd hh:mm:ss``."""
    lines = head.decode("utf-8", errors="ignore").splitlines()[:200]
    for x in lines:
        s = x.strip()
        if s.startswith("%"):
            if any(w in s for w in _TIME_SYSTEMS) and any(w in s for w in ("latitude(", "x-ecef(", "e-baseline(")):
                return True
        elif s:
            f = s.split()
            return len(f) >= 6 and bool(_CAL.match(f[0])) and bool(_HMS.match(f[1]))
    return False


def columns_of_header(header: str) -> tuple[str, list[str]]:
    """(time system, column names after the time) of the column header line."""
    names = header.lstrip("%").split()
    if not names or names[0] not in _TIME_SYSTEMS:
        raise ValueError("the column header does not start with GPST, UTC or JST")
    return names[0], names[1:]


def row_time_utc_ns(fields: list[str], system: str) -> tuple[int, int]:
    """(UTC ns, fields used) of a row's time."""
    from pipeline.formats.textlogs import GPS_EPOCH_UNIX_S, WEEK_S, gps_to_utc_ns

    m, h = _CAL.match(fields[0]), _HMS.match(fields[1])
    if m and h:
        sec = float(h.group(3))
        whole = calendar.timegm((int(m.group(1)), int(m.group(2)), int(m.group(3)), int(h.group(1)),
                                 int(h.group(2)), 0))
        if system == "UTC":
            return int(round((whole + sec) * 1e9)), 2
        if system == "JST":
            return int(round((whole - 9 * 3600 + sec) * 1e9)), 2
        since = whole - GPS_EPOCH_UNIX_S
        return int(gps_to_utc_ns(since // WEEK_S, since % WEEK_S + sec)), 2
    week, tow = int(fields[0]), float(fields[1])
    if not (0 <= week < 10000 and 0 <= tow < WEEK_S):
        raise ValueError("time is neither yyyy/mm/dd hh:mm:ss nor week tow")
    if system != "GPST":
        raise ValueError(f"week / tow in {system}")
    return int(gps_to_utc_ns(week, tow)), 2


def _dms(d: str, m: str, s: str) -> float:
    sign = -1.0 if d.strip().startswith("-") else 1.0
    return sign * (abs(float(d)) + float(m) / 60.0 + float(s) / 3600.0)


def _signed_sq(v: np.ndarray) -> np.ndarray:
    """RTKLIB writes a covariance c as sign(c) sqrt(|c|)."""
    return np.sign(v) * v * v


def parse_rtklib_pos(data: bytes, *, path=None) -> tuple[dict, dict]:
    """An RTKLIB ``.pos`` file -> (columns of :class:`pipeline.formats.ingest.GpsStream`,
    report). Errors name the line."""
    from navcore.ins.earth import dcm_en, ecef_to_lla

    from pipeline.formats.ingest import GGA_QUALITY_SIGMA_M, sigma_from_quality
    from pipeline.formats.textlogs import _drop_repeated_rows, _lines

    lines = _lines(data, path)
    header, header_line, geodetic = None, 0, False
    system, names = "GPST", []
    rows, line_no = [], []
    for k, x in enumerate(lines, start=1):
        s = x.strip()
        if not s:
            continue
        if s.startswith("%"):
            if "height=geodetic" in s.replace(" ", "") or "/geodetic" in s:
                geodetic = True
            if any(s.lstrip("%").split()[:1] == [w] for w in _TIME_SYSTEMS):
                header, header_line = s, k
                try:
                    system, names = columns_of_header(s)
                except ValueError as e:
                    raise InputFormatError(str(e), path=path, line=k) from None
            continue
        if header is None:
            raise InputFormatError("a solution row before the column header (% GPST|UTC|JST ...)", path=path, line=k)
        rows.append(s.split())
        line_no.append(k)
    if header is None:
        raise InputFormatError("no RTKLIB column header (% GPST|UTC|JST latitude(deg) ...)", path=path)
    if not rows:
        raise InputFormatError("no solution rows", path=path)
    low = [n.lower() for n in names]
    if any(n.startswith("e-baseline") for n in low):
        raise InputFormatError("a baseline (e/n/u) solution has no absolute position: output lat/lon/height "
                               "or x/y/z-ecef", path=path, line=header_line)
    if low[:1] == ["latitude(deg)"]:
        pos_kind, pos_fields = "llh", 3
    elif low[:1] and low[0].startswith("latitude(d"):
        pos_kind, pos_fields = "dms", 7
    elif low[:1] == ["x-ecef(m)"]:
        pos_kind, pos_fields = "xyz", 3
    else:
        raise InputFormatError(f"unknown position columns {names[:3]} (expected latitude(deg), latitude(d'\") "
                               "or x-ecef(m))", path=path, line=header_line)
    rest = names[3:]  # Q ns sd.. [age ratio] [velocities]
    col = {n.lower(): i for i, n in enumerate(rest)}
    need = ("q", "ns")
    if any(n not in col for n in need):
        raise InputFormatError(f"no Q / ns columns in {names}", path=path, line=header_line)
    n = len(rows)
    t_ns = np.zeros(n, np.int64)
    pos = np.zeros((n, 3))
    other = np.full((n, len(rest)), np.nan)
    for r, (f, k) in enumerate(zip(rows, line_no)):
        try:
            t_ns[r], used = row_time_utc_ns(f, system)
            p = f[used:used + pos_fields]
            if len(p) < pos_fields:
                raise ValueError("too few fields")
            if pos_kind == "dms":
                pos[r] = (_dms(*p[0:3]), _dms(*p[3:6]), float(p[6]))
            else:
                pos[r] = [float(v) for v in p]
            vals = f[used + pos_fields:]
            if len(vals) < 2:
                raise ValueError("no Q / ns")
            other[r, :len(vals[:len(rest)])] = [float(v) for v in vals[:len(rest)]]
        except (ValueError, IndexError, OverflowError) as e:
            raise InputFormatError(f"bad solution row ({e})", path=path, line=k) from None
    if not np.all(np.isfinite(pos)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(pos), 1))[0])
        raise InputFormatError("non-finite position", path=path, line=line_no[bad])
    q = other[:, col["q"]].astype(np.int64)
    ns = other[:, col["ns"]]

    def c(name):
        return other[:, col[name]] if name in col else np.full(n, np.nan)

    if pos_kind == "xyz":
        lat, lon, h = ecef_to_lla(pos)
        lat_deg, lon_deg = np.degrees(lat), np.degrees(lon)
        # ECEF covariance (sdx.., sdxy..) into the local north / east / down frame: C_ne
        R = np.stack([dcm_en(float(a), float(b)).T for a, b in zip(lat, lon)])
        sx, sy, sz = c("sdx(m)"), c("sdy(m)"), c("sdz(m)")
        cxy, cyz, czx = (_signed_sq(np.nan_to_num(c(k))) for k in ("sdxy(m)", "sdyz(m)", "sdzx(m)"))
        S = np.stack([np.stack([sx**2, cxy, czx], -1), np.stack([cxy, sy**2, cyz], -1),
                      np.stack([czx, cyz, sz**2], -1)], 1)
        sig_ned = np.sqrt(np.abs(np.einsum("nij,njk,nlk->nil", R, S, R).diagonal(axis1=1, axis2=2)))
        v_e = np.stack([c("vx(m/s)"), c("vy(m/s)"), c("vz(m/s)")], -1)
        vel = np.einsum("nij,nj->ni", R, v_e)
        sv = np.stack([c("sdvx"), c("sdvy"), c("sdvz")], -1)
        sig_vel = np.sqrt(np.abs(np.einsum("nij,nj->ni", R * R, sv**2)))
    else:
        lat_deg, lon_deg, h = pos[:, 0], pos[:, 1], pos[:, 2]
        sig_ned = np.stack([c("sdn(m)"), c("sde(m)"), c("sdu(m)")], -1)
        vel = np.stack([c("vn(m/s)"), c("ve(m/s)"), -c("vu(m/s)")], -1)
        sig_vel = np.stack([c("sdvn"), c("sdve"), c("sdvu")], -1)
    if np.any(np.abs(lat_deg) > 90) or np.any(np.abs(lon_deg) > 360):
        bad = int(np.flatnonzero((np.abs(lat_deg) > 90) | (np.abs(lon_deg) > 360))[0])
        raise InputFormatError("latitude/longitude out of range", path=path, line=line_no[bad])
    gga_q = np.array([Q_TO_GGA_QUALITY.get(int(v), 0) for v in q], np.int64)
    approx = ~np.all(np.isfinite(sig_ned) & (sig_ned > 0), axis=1)
    sig_ned = np.where(approx[:, None], sigma_from_quality(gga_q, np.full(n, np.nan))[:, [1, 0, 2]], sig_ned)
    known_q = np.isin(gga_q, list(GGA_QUALITY_SIGMA_M))
    has_vel = np.all(np.isfinite(vel[:, :2]), axis=1)
    speed = np.where(has_vel, np.hypot(vel[:, 0], vel[:, 1]), np.nan)
    course = np.where(has_vel, np.mod(np.degrees(np.arctan2(vel[:, 1], vel[:, 0])), 360.0), np.nan)
    sig_speed = np.where(np.all(np.isfinite(sig_vel[:, :2]) & (sig_vel[:, :2] > 0), axis=1),
                         np.hypot(sig_vel[:, 0], sig_vel[:, 1]) / np.sqrt(2.0), np.nan)
    keep, dropped = _drop_repeated_rows(t_ns, np.c_[pos, other], path, data)
    fix_type = np.where(q == 7, 1, 3)
    cols = dict(t_ns=t_ns, lat_deg=lat_deg, lon_deg=lon_deg, height_m=h, sigma_enu_m=sig_ned[:, [1, 0, 2]],
                vel_ned=vel, speed_m_s=speed, course_deg=course, sigma_speed_m_s=sig_speed,
                fix_type=fix_type.astype(np.uint32), num_sv=np.clip(np.nan_to_num(ns), 0, None).astype(np.uint32),
                hdop=np.full(n, np.nan), vdop=np.full(n, np.nan), pdop=np.full(n, np.nan),
                sigma_llh_m=sig_ned.copy(), sigma_approximated=approx & known_q)
    if not keep.all():
        cols = {k: v[keep] for k, v in cols.items()}
        q = q[keep]
    from pipeline.formats.textlogs import _check_time

    rep = _check_time(cols["t_ns"], path)
    rep.update(dropped)
    counts = {int(v): int(np.count_nonzero(q == v)) for v in np.unique(q)}
    rep.update(format="rtklib-pos", path=str(path) if path is not None else "", time_system=system,
               position=pos_kind, solutions=int(q.size),
               quality_counts={{1: "fix", 2: "float", 3: "sbas", 4: "dgps", 5: "single", 6: "ppp",
                                7: "dead_reckoning"}.get(k, str(k)): v for k, v in counts.items()},
               velocity=bool(np.any(has_vel)), sigmas_from_quality=int(np.count_nonzero(cols["sigma_approximated"])),
               heights="geodetic (above the geoid, read as they are)" if geodetic else "ellipsoidal")
    return cols, rep
