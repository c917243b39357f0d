"""Text logs of public INS/GNSS datasets and generic IMU CSV files.

KF-GINS / awesome-gins-datasets formats (whitespace or comma separated, ``#``/``%`` comments)
    IMU: ``sow  dtheta_x dtheta_y dtheta_z [rad]  dv_x dv_y dv_z [m/s]`` (7 columns), the
    increments over the interval ending at ``sow``.
    GNSS: ``sow  lat lon [deg]  height [m]  std_n std_e std_d [m]`` (7 columns), optionally
    followed by ``vel_n vel_e vel_d  std_vn std_ve std_vd`` (13 columns).

Generic IMU CSV (:func:`parse_imu_csv`, options below): a header row, then numbers.

GPS time
    ``sow`` is GPS seconds of week; with the GPS week ``w`` the GPS time is
    ``(w * 604800 + sow)`` s after 1980-01-06T00:00:00 UTC, and UTC = GPS time - (GPS - UTC),
    the leap seconds since 1980 (18 s since 2017-01-01, IERS Bulletin C; table
    :data:`GPS_UTC_LEAPS`). The week comes from the GPS stream's dates when there is one,
    else from ``--gps-week``.
"""

from __future__ import annotations

import calendar
import re
from dataclasses import dataclass

import numpy as np

from navcore.ins.units import DEG_TO_RAD, G_TO_M_PER_S2

from pipeline.errors import ConfigError, InputFormatError

GPS_EPOCH_UNIX_S = calendar.timegm((1980, 1, 6, 0, 0, 0))
WEEK_S = 604_800
NS = 1_000_000_000
# (UTC date from which GPS - UTC = n s): IERS Bulletin C leap seconds since the GPS epoch
GPS_UTC_LEAPS = (
    ((1981, 7, 1), 1), ((1982, 7, 1), 2), ((1983, 7, 1), 3), ((1985, 7, 1), 4), ((1988, 1, 1), 5),
    ((1990, 1, 1), 6), ((1991, 1, 1), 7), ((1992, 7, 1), 8), ((1993, 7, 1), 9), ((1994, 7, 1), 10),
    ((1996, 1, 1), 11), ((1997, 7, 1), 12), ((1999, 1, 1), 13), ((2006, 1, 1), 14), ((2009, 1, 1), 15),
    ((2012, 7, 1), 16), ((2015, 7, 1), 17), ((2017, 1, 1), 18),
)
_LEAP_UTC_NS = np.array([calendar.timegm(d + (0, 0, 0)) * NS for d, _ in GPS_UTC_LEAPS], np.int64)
_LEAP_N = np.array([n for _, n in GPS_UTC_LEAPS], np.int64)


def leap_seconds_at_utc(t_utc_ns) -> np.ndarray:
    """GPS - UTC in seconds at UTC times (int64 ns)."""
    t = np.asarray(t_utc_ns, np.int64)
    idx = np.searchsorted(_LEAP_UTC_NS, t, side="right")
    return np.where(idx > 0, _LEAP_N[np.clip(idx - 1, 0, None)], 0)


def gps_to_utc_ns(week: int, sow) -> np.ndarray:
    """UTC int64 ns of GPS week ``week`` and seconds of week ``sow`` (float array)."""
    gps_ns = (GPS_EPOCH_UNIX_S + int(week) * WEEK_S) * NS + np.round(np.asarray(sow, np.float64) * 1e9).astype(np.int64)
    # the leap count at the GPS time minus the current count is the UTC time's count
    leap = leap_seconds_at_utc(gps_ns - 18 * NS)
    leap = leap_seconds_at_utc(gps_ns - leap * NS)
    return gps_ns - leap * NS


def utc_ns_to_gps_week(t_utc_ns: int) -> int:
    """GPS week containing UTC time ``t_utc_ns``."""
    gps_s = t_utc_ns // NS + int(leap_seconds_at_utc(t_utc_ns)) - GPS_EPOCH_UNIX_S
    return int(gps_s // WEEK_S)


# ---------------------------------------------------------------------------------- parsing
def _lines(data: bytes, path):
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputFormatError(f"not a text file (byte {e.start} is not UTF-8)", path=path, offset=e.start) from None
    return text.splitlines()


_SPLIT = re.compile(r"[,\s;]+")


def sniff_text(head: bytes) -> str | None:
    """``"numeric"`` (rows of numbers), ``"csv"`` (header row then numbers) or None."""
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as e:
        text = head[: e.start].decode("utf-8")
        if len(text) < 64:
            return None
    lines = [x for x in text.splitlines()[:50] if x.strip() and x.lstrip()[0] not in "#%"]
    if len(lines) < 2:
        return None
    if len(lines) > 2:
        lines = lines[:-1]  # the last line of a 64 KiB head may be cut

    def numeric(s):
        try:
            [float(v) for v in _SPLIT.split(s.strip())]
            return True
        except ValueError:
            return False

    all_lines = text.splitlines()[:50]
    found = find_csv_header(all_lines)
    if found is not None and not _no_header(found[2]) and all_lines[found[0]].lstrip()[:1] in ("#", "%"):
        return "csv"  # a delimited header in a comment line (EuRoC, rostopic echo -p)
    if all(numeric(x) for x in lines):
        return "numeric"
    if all(numeric(x) for x in lines[1:]):
        names = _split_fields(lines[0].strip(), _header_sep(lines[0]))
        width = len(_split_fields(lines[1].strip(), _header_sep(lines[1])))
        if (_header_sep(lines[0]) is not None or len(names) == width) and len(names) >= 2:
            return "csv"
    return None


def _numeric_table(data: bytes, path, ncols: tuple[int, ...]) -> np.ndarray:
    """Rows of numbers with one of ``ncols`` columns; errors name the line."""
    rows = []
    width = None
    for k, line in enumerate(_lines(data, path), start=1):
        s = line.strip()
        if not s or s[0] in "#%":
            continue
        parts = _SPLIT.split(s)
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            raise InputFormatError(f"not a number in {s[:60]!r}", path=path, line=k) from None
        if width is None:
            if len(vals) not in ncols:
                raise InputFormatError(f"{len(vals)} columns, expected {' or '.join(map(str, ncols))}",
                                       path=path, line=k)
            width = len(vals)
        elif len(vals) != width:
            raise InputFormatError(f"{len(vals)} columns, expected {width} as above", path=path, line=k)
        rows.append(vals)
    if not rows:
        raise InputFormatError("no data rows", path=path)
    a = np.asarray(rows, np.float64)
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(a), axis=1))[0])
        raise InputFormatError("non-finite value", path=path, line=_data_line_number(data, bad))
    return a


def _data_line_number(data: bytes, row: int) -> int:
    n = -1
    for k, line in enumerate(data.decode("utf-8").splitlines(), start=1):
        s = line.strip()
        if s and s[0] not in "#%":
            n += 1
            if n == row:
                return k
    return 0


#: Largest share of an IMU log's rows that may repeat a time with other values or go back
#: in time (dropped, reported); more is not a logger's glitch but a mixed or unsorted file.
IMU_TIME_GLITCH_MAX_FRACTION = 0.01


def _longest_increasing(t: np.ndarray) -> np.ndarray:
    """Mask of a longest strictly increasing subsequence of ``t`` (patience sorting,
    O(n log n)): the fewest rows to drop for the times to increase."""
    import bisect

    n = t.size
    tails: list[int] = []      # tails[k]: the value ending the best run of length k + 1
    tail_idx: list[int] = []
    prev = np.full(n, -1, np.int64)
    for i in range(n):
        v = int(t[i])
        k = bisect.bisect_left(tails, v)
        if k == len(tails):
            tails.append(v)
            tail_idx.append(i)
        else:
            tails[k] = v
            tail_idx[k] = i
        prev[i] = tail_idx[k - 1] if k > 0 else -1
    keep = np.zeros(n, bool)
    i = tail_idx[-1] if tail_idx else -1
    while i >= 0:
        keep[i] = True
        i = int(prev[i])
    return keep


def _drop_repeated_rows(t_ns: np.ndarray, values: np.ndarray, path, data: bytes,
                        header_rows: int = 0) -> tuple[np.ndarray, dict]:
    """The rows of an IMU log to keep, and what was dropped.

    Loggers that poll a sensor faster than it samples write the same sample again (the
    walk kit's logger: 34 % of its lines), and a buffered or threaded logger can write a row
    out of order or stamp one wrongly. An exact repeat of the row before it (time and
    values) is dropped and counted. Where the times still do not increase, the fewest rows
    are dropped that make them increase (a longest increasing subsequence: one row stamped
    in the future costs that row, not the rows after it), counted as repeating a time with
    other values or out of order; more of those than :data:`IMU_TIME_GLITCH_MAX_FRACTION`
    of the rows is an error naming the first one's line (``header_rows``: lines before the
    first data row that count as data lines, the CSV header). Returns ``(keep mask,
    {"repeated_rows_dropped", "same_time_rows_dropped", "out_of_order_rows_dropped"})``,
    the dict empty when nothing was dropped."""
    t = np.asarray(t_ns, np.int64)
    n = t.size
    if n < 2 or np.all(np.diff(t) > 0):
        return np.ones(n, bool), {}
    v = np.asarray(values)
    rep = np.r_[False, (t[1:] == t[:-1]) & np.all(v[1:] == v[:-1], axis=1)]
    keep = ~rep
    idx = np.flatnonzero(keep)
    if not np.all(np.diff(t[idx]) > 0):
        inc = _longest_increasing(t[idx])
        keep[idx[~inc]] = False
    glitch = np.flatnonzero(~keep & ~rep)
    kept_t = t[keep]
    same = np.isin(t[glitch], kept_t)
    n_same = int(np.count_nonzero(same))
    n_back = int(glitch.size - n_same)
    if glitch.size > IMU_TIME_GLITCH_MAX_FRACTION * n:
        first = int(glitch[0])
        what = "repeats the time of another row with other values" if same[0] else "is out of time order"
        raise InputFormatError(f"time does not increase: this row {what} ({glitch.size} such rows of {n}, "
                               f"more than {100 * IMU_TIME_GLITCH_MAX_FRACTION:g} %)", path=path,
                               line=_data_line_number(data, first + header_rows))
    return keep, {"repeated_rows_dropped": int(np.count_nonzero(rep)), "same_time_rows_dropped": n_same,
                  "out_of_order_rows_dropped": n_back}


def _check_time(t_ns: np.ndarray, path) -> dict:
    dt = np.diff(t_ns)
    if dt.size and np.any(dt <= 0):
        j = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise InputFormatError(f"time does not increase (row {j + 1})", path=path)
    step = float(np.median(dt)) if dt.size else 0.0
    big = int(np.count_nonzero(dt > 1.5 * step)) if dt.size else 0
    return {"rows": int(t_ns.size), "time_start_ns": int(t_ns[0]), "time_end_ns": int(t_ns[-1]),
            "median_step_s": step * 1e-9, "n_gaps": big, "max_gap_s": float(dt.max() * 1e-9) if dt.size else 0.0}


def _need_week(gps_week, path) -> int:
    if gps_week is None:
        raise InputFormatError("times are GPS seconds of week: give --gps-week (or a GPS log with dates)",
                               path=path)
    return int(gps_week)


@dataclass(frozen=True)
class TextImu:
    """IMU samples from a text log: ``t_ns`` (N,) UTC, ``dtheta`` (N, 3) rad, ``dv`` (N, 3) m/s,
    ``dt_s`` (N,) (first sample: the median period), ``report`` dict."""

    t_ns: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray
    dt_s: np.ndarray
    report: dict


@dataclass(frozen=True)
class TextGnss:
    """GNSS fixes from a KF-GINS text log (lat/lon deg, height m, 1-sigma N/E/D m)."""

    t_ns: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    height_m: np.ndarray
    std_ned_m: np.ndarray
    vel_ned: np.ndarray
    std_vel_ned: np.ndarray
    report: dict

    def gps_columns(self) -> dict:
        """Columns of :class:`pipeline.formats.ingest.GpsStream` (fix type 3, DOPs unknown)."""
        n = self.t_ns.size
        speed = np.hypot(self.vel_ned[:, 0], self.vel_ned[:, 1])
        course = np.mod(np.degrees(np.arctan2(self.vel_ned[:, 1], self.vel_ned[:, 0])), 360.0)
        nan = np.full(n, np.nan)
        return dict(t_ns=self.t_ns, lat_deg=self.lat_deg, lon_deg=self.lon_deg, height_m=self.height_m,
                    sigma_enu_m=self.std_ned_m[:, [1, 0, 2]], vel_ned=self.vel_ned, speed_m_s=speed,
                    course_deg=course, sigma_speed_m_s=np.hypot(self.std_vel_ned[:, 0], self.std_vel_ned[:, 1]),
                    fix_type=np.full(n, 3, np.uint32), num_sv=np.zeros(n, np.uint32), hdop=nan, vdop=nan.copy(),
                    pdop=nan.copy(), sigma_llh_m=self.std_ned_m.copy())


def _with_dt(t_ns: np.ndarray) -> np.ndarray:
    dt = np.diff(t_ns) * 1e-9
    first = float(np.median(dt)) if dt.size else 0.0
    return np.r_[first, dt]


def parse_kfgins_imu(data: bytes, *, path=None, gps_week: int | None = None) -> TextImu:
    """KF-GINS IMU text (module docstring) -> increments with UTC times."""
    a = _numeric_table(data, path, (7,))
    t_ns = gps_to_utc_ns(_need_week(gps_week, path), a[:, 0])
    keep, dropped = _drop_repeated_rows(t_ns, a[:, 1:], path, data)
    if not keep.all():
        a, t_ns = a[keep], t_ns[keep]
    rep = _check_time(t_ns, path)
    rep.update(dropped)
    rep.update(format="kfgins-imu", gps_week=int(gps_week), gps_minus_utc_s=int(leap_seconds_at_utc(t_ns[0])))
    return TextImu(t_ns=t_ns, dtheta=a[:, 1:4].copy(), dv=a[:, 4:7].copy(), dt_s=_with_dt(t_ns), report=rep)


def parse_kfgins_gnss(data: bytes, *, path=None, gps_week: int | None = None) -> TextGnss:
    """KF-GINS GNSS text (module docstring) -> fixes with UTC times."""
    a = _numeric_table(data, path, (7, 13))
    t_ns = gps_to_utc_ns(_need_week(gps_week, path), a[:, 0])
    keep, dropped = _drop_repeated_rows(t_ns, a[:, 1:], path, data)
    if not keep.all():
        a, t_ns = a[keep], t_ns[keep]
    rep = _check_time(t_ns, path)
    rep.update(dropped)
    rep.update(format="kfgins-gnss", gps_week=int(gps_week), gps_minus_utc_s=int(leap_seconds_at_utc(t_ns[0])))
    n = a.shape[0]
    if a.shape[1] == 13:
        vel, svel = a[:, 7:10].copy(), a[:, 10:13].copy()
    else:
        vel, svel = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
    bad = ~((np.abs(a[:, 1]) <= 90) & (np.abs(a[:, 2]) <= 360))
    if np.any(bad):
        raise InputFormatError("latitude/longitude out of range (degrees expected)", path=path,
                               line=_data_line_number(data, int(np.flatnonzero(bad)[0])))
    return TextGnss(t_ns=t_ns, lat_deg=a[:, 1].copy(), lon_deg=a[:, 2].copy(), height_m=a[:, 3].copy(),
                    std_ned_m=a[:, 4:7].copy(), vel_ned=vel, std_vel_ned=svel, report=rep)


CSV_DEFAULTS = {
    "time": 0,  # column name or index
    "gyro": (1, 2, 3),
    "accel": (4, 5, 6),
    "gyro_unit": "auto",  # auto | rad/s | deg/s  (for increments: rad | deg)
    "accel_unit": "auto",  # auto | m/s2 | g       (for increments: m/s | g*s)
    "kind": "rates",  # rates | increments
    "time_base": "auto",  # auto | s (Unix seconds) | ns (Unix ns) | sow (GPS seconds of week, needs a week)
}

# header names that say what a column holds (case-insensitive, matched on the name's words)
_SOW_NAME = re.compile(r"(^|_)(gps|gpst|sow|tow|gps_?s|gps_?time|seconds_of_week)(_|$)", re.I)
_NS_NAME = re.compile(r"(^|_)(ns|nsec|nanosec(ond)?s?)$", re.I)
_US_NAME = re.compile(r"(^|_)(us|usec|microsec(ond)?s?)$", re.I)
_MS_NAME = re.compile(r"(^|_)(ms|msec|millisec(ond)?s?)$", re.I)
_DEG_NAME = re.compile(r"(deg|dps|°)", re.I)
_RAD_NAME = re.compile(r"(rad|rps)", re.I)
_G_NAME = re.compile(r"(^|_|\()g\)?$", re.I)
_MPS2_NAME = re.compile(r"(mps2|m_?s2|m/s\^?2|m/s²|ms-2|m_s\^2|m\s*s\^?-2)", re.I)


# --- the header row of a generic IMU CSV: where it is, its delimiter, what its columns hold ---

_DELIMITERS = (",", ";", "\t")


def _header_sep(line: str) -> str | None:
    """The delimiter of a header line: comma, semicolon or tab, else whitespace (None)."""
    return next((d for d in _DELIMITERS if d in line), None)


def _split_fields(s: str, sep: str | None, comma_decimal: bool = False) -> list[str]:
    parts = s.split() if sep is None else [p.strip() for p in s.split(sep)]
    return [p.replace(",", ".") for p in parts] if comma_decimal else parts


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


#: The names given to the columns of a CSV without a header row (``column 0``, ...).
NO_HEADER_NAME = "column"


def _no_header(names: list[str]) -> bool:
    return all(n == f"{NO_HEADER_NAME} {i}" for i, n in enumerate(names))


def find_csv_header(lines: list[str]) -> tuple[int, str | None, list[str]] | None:
    """``(line index, delimiter, names)`` of a CSV's header row, or None for no rows.

    The header is the first line that is not blank or a comment; but where the last comment
    line before the first row is delimited (comma, semicolon or tab) and names that row's
    columns, it is the header (EuRoC's
    ``#timestamp [ns],w_RS_S_x [rad s^-1],...``, ``rostopic echo -p``'s ``%time,field....``):
    as many fields as that row, no field a number, and the row mostly numbers.
    A whitespace comment line (``# sow gx gy gz ...`` of a KF-GINS file) stays a comment.
    The leading ``#`` / ``%`` of such a header is not part of the first name. A first line
    of numbers is data: there is no header (the index returned is the line before it, the
    names ``column 0``, ``column 1``, ...; the options give the columns by number)."""
    k0 = next((k for k, x in enumerate(lines) if x.strip() and x.lstrip()[0] not in "#%"), None)
    if k0 is None:
        return None
    first = lines[k0].strip()
    prev = k0 - 1
    while prev >= 0 and not lines[prev].strip():
        prev -= 1
    if prev >= 0:
        c = lines[prev].strip().lstrip("#%").strip()
        sep = _header_sep(c)
        if sep is not None:
            names = _split_fields(c, sep)
            row = _split_fields(first, _header_sep(first))
            if (len(names) == len(row) >= 2 and 2 * sum(_is_number(v) for v in row) >= len(row)
                    and not any(_is_number(n) for n in names)):
                return prev, sep, names
    sep = _header_sep(first)
    fields = _split_fields(first, sep)
    if len(fields) >= 2 and all(_is_number(v) for v in fields):
        # no header row: the columns by number (the options name them), the data from here
        return k0 - 1, sep, [f"{NO_HEADER_NAME} {i}" for i in range(len(fields))]
    return k0, sep, fields


def _comma_decimal(lines: list[str], k0: int) -> bool:
    """Whether a semicolon-delimited file writes decimal commas (``0,12;9,81``): some of its
    first rows' fields hold a comma and none a point."""
    rows = [x.strip() for x in lines[k0 + 1:k0 + 21] if x.strip() and x.lstrip()[0] not in "#%"]
    fields = [f for r in rows for f in r.split(";")]
    return any("," in f for f in fields) and not any("." in f for f in fields)


_CAMEL = re.compile(r"([a-z0-9])([A-Z])")
_UNIT_BRACKETS = re.compile(r"[\[(][^\])]*[\])]")
_NOT_IMU = {"mag", "magnetometer", "magnetic", "orientation", "quat", "quaternion", "cov", "covariance",
            "temp", "temperature", "euler", "roll", "pitch", "yaw", "heading", "std", "sigma", "var", "bias",
            "pressure", "baro", "lat", "lon", "alt", "height", "seq", "frame", "id", "status", "counter"}
_GYRO_WORDS = {"gyro", "gyr", "gyroscope", "angular", "omega", "w", "rot", "rotation"}
_ACCEL_WORDS = {"acc", "accel", "accelerometer", "acceleration", "linear", "a", "f", "sf", "specific"}
_COMBINED = re.compile(r"^(g|w|gyro|gyr|omega|a|f|acc|accel)([xyz])$")
_TIME_WORDS = {"t", "time", "timestamp", "stamp", "sow", "tow", "ts", "sec", "secs", "seconds", "utc", "gps",
               "gpst", "epoch"}


def _name_tokens(name: str) -> list[str]:
    n = _UNIT_BRACKETS.sub(" ", _CAMEL.sub(r"\1_\2", name)).lower()
    return [t for t in re.split(r"[^a-z0-9]+", n) if t]


def _column_role(name: str) -> tuple[str, str] | None:
    """``("gyro" | "accel", axis)``, ``("time", "")`` or None from a column name."""
    tok = _name_tokens(name)
    if not tok or any(t in _NOT_IMU for t in tok):
        return None
    kind, axis = set(), None
    for t in tok:
        m = _COMBINED.match(t)
        if m:
            kind.add("gyro" if m.group(1) in ("g", "w", "gyro", "gyr", "omega") else "accel")
            axis = m.group(2)
        elif t in ("x", "y", "z"):
            axis = t
        elif t in _GYRO_WORDS:
            kind.add("gyro")
        elif t in _ACCEL_WORDS:
            kind.add("accel")
    if len(kind) == 1 and axis is not None:
        return kind.pop(), axis
    if not kind and any(t in _TIME_WORDS for t in tok):
        return "time", ""
    return None


def csv_columns_from_names(header: list[str]) -> tuple[int, tuple[int, int, int], tuple[int, int, int]] | None:
    """``(time, (gx, gy, gz), (ax, ay, az))`` column indices from the header names, or None
    when they do not name each of the six axes exactly once and a time.

    Names are read by their words (``gx_radps``, ``gyro_x``, ``GyroX``, ``w_RS_S_x [rad s^-1]``,
    ``field.angular_velocity.x``; ``ax_mps2``, ``acc_z``, ``AccZ``, ``a_RS_S_z [m s^-2]``,
    ``field.linear_acceleration.z``); magnetometer, orientation, covariance, temperature and
    bias columns are not IMU rates. Of several time columns, one naming GPS time of week comes
    first, then a stamp (a message's ``header.stamp`` rather than the logger's ``%time``),
    then the leftmost."""
    roles = [_column_role(h) for h in header]
    axes: dict[tuple[str, str], list[int]] = {}
    times = []
    for i, r in enumerate(roles):
        if r is None:
            continue
        if r[0] == "time":
            times.append(i)
        else:
            axes.setdefault(r, []).append(i)
    want = [(k, a) for k in ("gyro", "accel") for a in "xyz"]
    if not times or any(len(axes.get(w, [])) != 1 for w in want):
        return None

    def rank(i):
        tok = _name_tokens(header[i])
        if _SOW_NAME.search(header[i]) or any(t in ("sow", "tow", "gps", "gpst") for t in tok):
            return 0
        return 1 if "stamp" in tok else 2

    ti = min(times, key=lambda i: (rank(i), i))
    g = tuple(axes[("gyro", a)][0] for a in "xyz")
    f = tuple(axes[("accel", a)][0] for a in "xyz")
    return ti, g, f


def _check_positional_roles(header: list[str], path) -> None:
    """The header does not name the six axes and a time: the columns are read by position
    (time, gyro x y z, accel x y z). An error where the names say that is wrong (an
    accelerometer name where a gyro is read, or the reverse)."""
    for i, kind in ((1, "gyro"), (2, "gyro"), (3, "gyro"), (4, "accel"), (5, "accel"), (6, "accel")):
        r = _column_role(header[i]) if i < len(header) else None
        if r is not None and r[0] in ("gyro", "accel") and r[0] != kind:
            raise ConfigError(f"CSV column {header[i]!r} (column {i}) looks like {r[0]} but would be read as "
                              f"{kind}: the header does not name one time and each gyro and accel axis once; "
                              "give the columns with --csv time=NAME --csv gyro=X,Y,Z --csv accel=X,Y,Z")


def _time_base_from(name: str, t: np.ndarray, gps_week: int | None) -> tuple[str, str]:
    """The time base of a CSV time column, from its header name and then its values.

    Returns ``(base, why)``. ``t_gps_s``, ``sow``, ``gps_tow``, ``gps_time`` ... are GPS
    seconds of week; names ending ``_ns`` / ``_us`` / ``_ms`` are Unix nano/micro/milliseconds;
    otherwise values above 1e8 are Unix seconds, and values inside one week (0 <= t < 604800)
    are seconds of week when a GPS week is known (from ``--gps-week`` or the GPS log's dates).
    """
    if _SOW_NAME.search(name):
        return "sow", f"column {name!r} names GPS time of week"
    if _NS_NAME.search(name):
        return "ns", f"column {name!r} names nanoseconds"
    if _US_NAME.search(name):
        return "us", f"column {name!r} names microseconds"
    if _MS_NAME.search(name):
        return "ms", f"column {name!r} names milliseconds"
    lo, hi = float(np.min(t)), float(np.max(t))
    if lo > 1e17:
        return "ns", "values look like Unix nanoseconds"
    if lo > 1e8:
        return "s", "values look like Unix seconds"
    if lo >= 0 and hi < WEEK_S and gps_week is not None:
        return "sow", "values inside one GPS week, week known"
    return "s", "default (Unix seconds)"


def _unit_from(names: list[str], kind: str) -> str:
    if kind == "gyro":
        if all(_DEG_NAME.search(n) and not _RAD_NAME.search(n) for n in names):
            return "deg/s"
        return "rad/s"
    if all(_G_NAME.search(n) and not _MPS2_NAME.search(n) for n in names):
        return "g"
    return "m/s2"


def _names_say_accel_unit(names: list[str]) -> bool:
    return all(_G_NAME.search(n) and not _MPS2_NAME.search(n) for n in names) or \
        all(_MPS2_NAME.search(n) for n in names)


#: The median specific-force magnitude of a recording is gravity's (a vehicle's accelerations
#: average out): within these bounds it says g (about 1) or m/s^2 (about 9.8).
ACCEL_G_RANGE = (0.5, 2.0)
ACCEL_MPS2_RANGE = (4.9, 19.6)


def _accel_unit_from_values(f: np.ndarray, kind: str, t: np.ndarray, names: list[str]) -> tuple[str, str]:
    """The accelerometer unit of columns whose names do not say it, from the median magnitude
    of the specific force (gravity's: about 1 in g, 9.8 in m/s^2). Increments are divided by
    the median sample period first (``t`` in s). Neither: m/s^2, and the reason says so."""
    mag = np.linalg.norm(f, axis=1)
    if kind == "increments":
        steps = np.diff(t)
        steps = steps[steps > 0]
        period = float(np.median(steps)) if steps.size else float("nan")
        mag = mag / period if period > 0 else np.full_like(mag, np.nan)
    med = float(np.median(mag)) if mag.size else float("nan")
    if ACCEL_G_RANGE[0] <= med <= ACCEL_G_RANGE[1]:
        return "g", f"from the values: the columns {names} do not name a unit, their median |f| is {med:.3g} (g)"
    if ACCEL_MPS2_RANGE[0] <= med <= ACCEL_MPS2_RANGE[1]:
        return "m/s2", (f"from the values: the columns {names} do not name a unit, their median |f| is "
                        f"{med:.3g} (m/s^2)")
    return "m/s2", (f"default: the columns {names} do not name a unit and their median |f| {med:.3g} is gravity in "
                    "neither g nor m/s^2 (read as m/s^2; set the csv option accel_unit)")


def parse_imu_csv(data: bytes, *, path=None, options: dict | None = None, gps_week: int | None = None) -> TextImu:
    """Generic IMU CSV with a header row.

    Parameters
    ----------
    options : dict
        ``time`` (column name or 0-based index), ``gyro`` and ``accel`` (three names or
        indices, x y z), ``gyro_unit`` (``rad/s`` or ``deg/s``), ``accel_unit`` (``m/s2`` or
        ``g``, 1 g = 9.80665 m/s^2), ``kind`` (``rates``: multiplied by the time since the
        previous sample, the first by the median period; ``increments``: taken as is, with the
        units read as rad/deg and m/s/g*s), ``time_base`` (``s``, ``ns`` since 1970 UTC, or
        ``sow`` GPS seconds of week; ``auto``, the default, reads the header name and the values:
        a column ``t_gps_s``, ``sow``, ``gps_tow`` ... holds GPS seconds of week, whose week comes
        from ``--gps-week`` or the GPS log's dates). ``gyro_unit`` / ``accel_unit`` ``auto``
        read the units from the column names (``gx_dps``, ``gyro_x_deg_s`` -> deg/s; ``ax_g`` ->
        g, ``ax_mps2`` -> m/s^2; otherwise rad/s, and for the accelerometer the values decide:
        a median specific-force magnitude near 1 is g, near 9.8 m/s^2, anything else m/s^2
        with a note). The report says what was chosen and why. See
        :data:`CSV_DEFAULTS`.
    """
    opt = dict(CSV_DEFAULTS)
    unknown = set(options or {}) - set(CSV_DEFAULTS)
    if unknown:
        raise ConfigError(f"unknown CSV options: {', '.join(sorted(unknown))}")
    opt.update(options or {})
    for key, allowed in (("gyro_unit", ("auto", "rad/s", "deg/s")), ("accel_unit", ("auto", "m/s2", "g")),
                         ("kind", ("rates", "increments")), ("time_base", ("auto", "s", "ns", "us", "ms", "sow"))):
        if opt[key] not in allowed:
            raise ConfigError(f"CSV option {key}={opt[key]!r}: expected one of {', '.join(allowed)}")
    lines = _lines(data, path)
    found = find_csv_header(lines)
    if found is None:
        raise InputFormatError("empty CSV", path=path)
    k0, sep, header = found
    comma_decimal = sep == ";" and _comma_decimal(lines, k0)
    chosen = {}
    if sep != ",":
        chosen["delimiter"] = {";": "semicolon", "\t": "tab", None: "whitespace"}[sep] + (
            " (decimal comma)" if comma_decimal else "")
    roles = None
    if all(opt[k] == CSV_DEFAULTS[k] for k in ("time", "gyro", "accel")):
        roles = csv_columns_from_names(header)
        if roles is not None:
            opt["time"], opt["gyro"], opt["accel"] = header[roles[0]], [header[i] for i in roles[1]], \
                [header[i] for i in roles[2]]
            if roles != (0, (1, 2, 3), (4, 5, 6)):
                chosen["columns"] = (f"from the header names: time {opt['time']!r}, gyro {opt['gyro']}, "
                                     f"accel {opt['accel']}")
        else:
            _check_positional_roles(header, path)

    def col(c):
        if isinstance(c, int) or (isinstance(c, str) and c.isdigit()):
            i = int(c)
            if not 0 <= i < len(header):
                raise ConfigError(f"CSV column index {i} out of range (header has {len(header)})")
            return i
        if c not in header:
            raise ConfigError(f"CSV column {c!r} not in header {header}")
        return header.index(c)

    ti = col(opt["time"])
    gi = [col(c) for c in opt["gyro"]]
    ai = [col(c) for c in opt["accel"]]
    if len(gi) != 3 or len(ai) != 3:
        raise ConfigError("CSV options gyro and accel need three columns each")
    t_raw, rows = [], []
    for k in range(k0 + 1, len(lines)):
        s = lines[k].strip()
        if not s or s[0] in "#%":
            continue
        parts = _split_fields(s, sep, comma_decimal)
        try:
            t_raw.append(parts[ti])
            rows.append([float(parts[i]) for i in gi + ai])
            float(parts[ti])
        except (ValueError, IndexError):
            raise InputFormatError(f"bad row {s[:60]!r}", path=path, line=k + 1) from None
    if not rows:
        raise InputFormatError("no data rows", path=path)
    a = np.asarray(rows, np.float64)
    t_f = np.array(t_raw, np.float64)
    bad = ~(np.all(np.isfinite(a), axis=1) & np.isfinite(t_f))
    if np.any(bad):
        raise InputFormatError("non-finite value", path=path, line=_data_line_number(data, int(np.flatnonzero(bad)[0]) + 1))
    if opt["time_base"] == "auto":
        opt["time_base"], chosen["time_base"] = _time_base_from(header[ti], t_f, gps_week)
    gyro_silent = False
    if opt["gyro_unit"] == "auto":
        names = [header[i] for i in gi]
        opt["gyro_unit"] = _unit_from(names, "gyro")
        gyro_silent = not (all(_DEG_NAME.search(n) for n in names) or all(_RAD_NAME.search(n) for n in names))
        chosen["gyro_unit"] = (f"default rad/s: the column names {names} do not name a unit (ingest checks it "
                               "against the GNSS turns)" if gyro_silent else f"from the column names {names}")
    if opt["accel_unit"] == "auto":
        names = [header[i] for i in ai]
        if _names_say_accel_unit(names):
            opt["accel_unit"] = _unit_from(names, "accel")
            chosen["accel_unit"] = f"from the column names {names}"
        else:
            opt["accel_unit"], chosen["accel_unit"] = _accel_unit_from_values(
                a[:, 3:], opt["kind"], t_f * {"ns": 1e-9, "us": 1e-6, "ms": 1e-3}.get(opt["time_base"], 1.0), names)
    if opt["time_base"] == "ns":
        ints = [int(float(x)) if ("." in x or "e" in x.lower()) else int(x) for x in t_raw]
        big = next((k for k, v in enumerate(ints) if not -(1 << 63) <= v < (1 << 63)), None)
        if big is not None:
            raise InputFormatError("time in nanoseconds out of range (beyond int64)", path=path,
                                   line=_data_line_number(data, big + 1))
        t_ns = np.array(ints, np.int64)
    elif opt["time_base"] in ("us", "ms"):
        scale = 1e3 if opt["time_base"] == "us" else 1e6
        if np.any(np.abs(t_f) * scale > 9.2e18):
            raise InputFormatError(f"time in {opt['time_base']} out of range", path=path)
        t_ns = np.round(t_f * scale).astype(np.int64)
    elif opt["time_base"] == "s":
        if np.any(np.abs(t_f) > 9.2e9):
            raise InputFormatError("time in seconds out of range (use time_base=ns?)", path=path)
        t_ns = np.round(t_f * 1e9).astype(np.int64)
    else:
        t_ns = gps_to_utc_ns(_need_week(gps_week, path), np.array(t_raw, np.float64))
    header_rows = 0 if _no_header(header) or lines[k0].lstrip()[:1] in ("#", "%") else 1
    keep, dropped = _drop_repeated_rows(t_ns, a, path, data, header_rows=header_rows)
    if not keep.all():
        a, t_ns = a[keep], t_ns[keep]
    rep = _check_time(t_ns, path)
    rep.update(dropped)
    if opt["kind"] == "rates":
        # a logger that polls the sensor and stamps its reads: the samples' own instants
        # (pipeline.formats.sampling)
        from pipeline.formats.sampling import polled_repeats, sample_clock

        keep, n_polled = polled_repeats(t_ns, a)
        if n_polled:
            a, t_ns = a[keep], t_ns[keep]
            rep["polled_repeats_dropped"] = n_polled
        t_clock, clock = sample_clock(t_ns)
        rep["sample_clock"] = clock
        if t_clock is not None:
            t_ns = t_clock
        rep.update({k: v for k, v in _check_time(t_ns, path).items() if k != "rows"}, rows=int(t_ns.size))
    g = a[:, :3] * (DEG_TO_RAD if opt["gyro_unit"] == "deg/s" else 1.0)
    f = a[:, 3:] * (G_TO_M_PER_S2 if opt["accel_unit"] == "g" else 1.0)
    dt = _with_dt(t_ns)
    if opt["kind"] == "rates":
        g, f = g * dt[:, None], f * dt[:, None]
    rep.update(format="csv", options={k: (list(v) if isinstance(v, tuple) else v) for k, v in opt.items()},
               options_detected=chosen, gyro_unit_silent=gyro_silent)
    return TextImu(t_ns=t_ns, dtheta=g, dv=f, dt_s=dt, report=rep)
