"""Accuracy of processed recordings against a truth trajectory.

Reads the variant channels of a processed recording (``/nav/<variant>/state`` as
``insgps.NavState``; outages from ``/nav/<variant>/events`` or, failing that, from the gaps
in ``/gps/fix``), a truth from the simulator's Parquet or any Parquet/CSV with time,
latitude, longitude and height (velocity and attitude optional), and computes the figures
of :mod:`navcore.metrics` per variant.

The JSON form (``insgps evaluate --json``) is::

    {"variants": {NAME: {"horizontal_rms_m", "vertical_rms_m", "heading_rms_deg",
      "roll_rms_deg", "pitch_rms_deg", "within_3sigma",
      "outages": [{"start_s", "end_s", "max_horizontal_m", "end_horizontal_m"}]}}}

with NaN written as ``null``. Times in ``outages`` are seconds from the first sample of the
recording's solution (``t0_ns``, also reported).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from navcore.metrics import NavMetrics, TruthTrack, evaluate_nav
from navcore.engine.nav_types import NavSolution, VariantResult
from navcore.ins.units import DEG_TO_RAD, RAD_TO_DEG

from pipeline.errors import AnalysisError, InputFormatError, MissingChannelError

# Accepted truth column names, most specific first. Angles without a unit suffix are
# degrees (lat/lon/roll/pitch/yaw/heading as usually written in CSV logs).
_TIME_NS = ("t_ns", "time_ns", "timestamp_ns", "log_time_ns", "stamp_ns")
_TIME_S = ("t_s", "time_s", "timestamp_s", "time", "timestamp", "t", "gps_time_s")
_LAT_DEG = ("lat_deg", "latitude_deg", "lat", "latitude")
_LAT_RAD = ("lat_rad", "latitude_rad")
_LON_DEG = ("lon_deg", "longitude_deg", "lon", "lng", "long", "longitude")
_LON_RAD = ("lon_rad", "longitude_rad")
_HEIGHT = ("height_m", "h_m", "alt_m", "altitude_m", "hae_m", "height", "alt", "altitude", "h")
_VEL = (
    ("vel_n_m_per_s", "vel_e_m_per_s", "vel_d_m_per_s"),
    ("v_n_m_per_s", "v_e_m_per_s", "v_d_m_per_s"),
    ("vn_m_per_s", "ve_m_per_s", "vd_m_per_s"),
    ("vel_n", "vel_e", "vel_d"),
    ("vn", "ve", "vd"),
    ("v_north", "v_east", "v_down"),
)
_ROLL = (("roll_deg", DEG_TO_RAD), ("roll_rad", 1.0), ("roll", DEG_TO_RAD))
_PITCH = (("pitch_deg", DEG_TO_RAD), ("pitch_rad", 1.0), ("pitch", DEG_TO_RAD))
_YAW = (
    ("yaw_deg", DEG_TO_RAD),
    ("heading_deg", DEG_TO_RAD),
    ("yaw_rad", 1.0),
    ("heading_rad", 1.0),
    ("yaw", DEG_TO_RAD),
    ("heading", DEG_TO_RAD),
)

STATE_SUFFIX = "/state"
EVENTS_SUFFIX = "/events"
GPS_FIX_TOPIC = "/gps/fix"


def _pick(cols: dict[str, str], names) -> str | None:
    for n in names:
        if n in cols:
            return cols[n]
    return None


def _time_ns_column(df, path) -> np.ndarray:
    """Times of a frame as int64 ns (from an integer-ns column, a datetime column or
    float seconds)."""
    import polars as pl

    cols = {c.lower(): c for c in df.columns}
    c = _pick(cols, _TIME_NS)
    if c is not None:
        return df[c].cast(pl.Int64).to_numpy()
    c = _pick(cols, _TIME_S)
    if c is None:
        raise InputFormatError(
            f"no time column (one of {', '.join(_TIME_NS + _TIME_S)})", path=path
        )
    s = df[c]
    if s.dtype.is_temporal():
        return s.cast(pl.Datetime("ns")).cast(pl.Int64).to_numpy()
    if not s.dtype.is_numeric():
        raise InputFormatError(f"time column {c!r} is neither numeric nor a datetime", path=path)
    return np.round(s.cast(pl.Float64).to_numpy() * 1e9).astype(np.int64)


def load_truth(path: str | Path) -> tuple[np.ndarray, TruthTrack]:
    """Read a truth trajectory from Parquet or CSV.

    Columns (case-insensitive): a time (``t_ns`` int64 ns, or ``t_s``/``time`` in s or as a
    datetime), latitude and longitude (``lat_deg``/``lat``/``latitude`` in degrees or
    ``lat_rad``), height (``height_m``/``alt_m``/``altitude``... in m, ellipsoidal), and
    optionally NED velocity (``vel_n_m_per_s``/``vn``/...) and attitude (``roll_deg``,
    ``pitch_deg``, ``yaw_deg``/``heading_deg``, or ``*_rad``; bare names are degrees).

    Parameters
    ----------
    path : str or Path
        ``.parquet`` or ``.csv`` file.

    Returns
    -------
    t_ns : ndarray, shape (N,) int64
        Truth times (ns), sorted, duplicates removed.
    truth : TruthTrack
        With ``t_s`` relative to ``t_ns[0]`` (re-base it with :func:`rebase_truth`).

    Raises
    ------
    InputFormatError
        Unreadable file, unknown extension, missing required columns.
    """
    import polars as pl

    path = Path(path)
    if not path.exists():
        raise InputFormatError("truth file not found", path=path)
    suffix = path.suffix.lower()
    try:
        if suffix in (".parquet", ".pq"):
            df = pl.read_parquet(path)
        elif suffix in (".csv", ".txt"):
            df = pl.read_csv(path, infer_schema_length=10000)
        else:
            raise InputFormatError(
                f"truth must be .parquet or .csv, not {suffix or 'no extension'}", path=path
            )
    except InputFormatError:
        raise
    except Exception as e:  # polars raises a variety of compute/IO errors
        raise InputFormatError(f"cannot read truth: {type(e).__name__}: {e}", path=path) from e
    if df.height < 2:
        raise InputFormatError("truth has fewer than 2 rows", path=path)
    cols = {c.lower(): c for c in df.columns}

    def f64(c):
        return df[c].cast(pl.Float64).to_numpy()

    t_ns = _time_ns_column(df, path)
    c = _pick(cols, _LAT_RAD)
    lat = f64(c) if c else None
    if lat is None:
        c = _pick(cols, _LAT_DEG)
        lat = f64(c) * DEG_TO_RAD if c else None
    c = _pick(cols, _LON_RAD)
    lon = f64(c) if c else None
    if lon is None:
        c = _pick(cols, _LON_DEG)
        lon = f64(c) * DEG_TO_RAD if c else None
    c = _pick(cols, _HEIGHT)
    h = f64(c) if c else None
    missing = [n for n, v in (("latitude", lat), ("longitude", lon), ("height", h)) if v is None]
    if missing:
        raise InputFormatError(
            f"truth lacks {', '.join(missing)} (columns: {', '.join(df.columns)})", path=path
        )
    vel = None
    for triple in _VEL:
        if all(n in cols for n in triple):
            vel = np.stack([f64(cols[n]) for n in triple], axis=1)
            break
    eul = None
    parts = []
    for group in (_ROLL, _PITCH, _YAW):
        found = None
        for name, scale in group:
            if name in cols:
                found = f64(cols[name]) * scale
                break
        parts.append(found)
    if all(p is not None for p in parts):
        eul = np.stack(parts, axis=1)

    order = np.argsort(t_ns, kind="stable")
    t_sorted = t_ns[order]
    keep = np.concatenate([[True], np.diff(t_sorted) > 0])
    idx = order[keep]
    t_ns = t_ns[idx]
    truth = TruthTrack(
        t_s=(t_ns - t_ns[0]) * 1e-9,
        lat_rad=lat[idx],
        lon_rad=lon[idx],
        height_m=h[idx],
        vel_n=None if vel is None else vel[idx],
        euler_rad=None if eul is None else eul[idx],
    )
    return t_ns, truth


def rebase_truth(truth_t_ns: np.ndarray, truth: TruthTrack, t0_ns: int) -> TruthTrack:
    """The same truth with ``t_s`` counted from ``t0_ns``."""
    return TruthTrack(
        t_s=(np.asarray(truth_t_ns, dtype=np.int64) - np.int64(t0_ns)) * 1e-9,
        lat_rad=truth.lat_rad,
        lon_rad=truth.lon_rad,
        height_m=truth.height_m,
        vel_n=truth.vel_n,
        euler_rad=truth.euler_rad,
    )


def nav_from_state_frame(df, t0_ns: int) -> NavSolution:
    """A :class:`NavSolution` from a ``/nav/<variant>/state`` frame (``insgps.NavState``
    columns; sigma columns optional, NaN when absent)."""
    import polars as pl

    n = df.height
    cols = set(df.columns)

    def col(name, scale=1.0):
        if name in cols:
            return df[name].cast(pl.Float64).to_numpy() * scale
        return np.full(n, np.nan)

    t_ns = df["t_ns"].cast(pl.Int64).to_numpy()
    q = (
        np.stack([col("qw"), col("qx"), col("qy"), col("qz")], axis=1)
        if {"qw", "qx", "qy", "qz"} <= cols
        else np.full((n, 4), np.nan)
    )
    mode = df["mode"].to_numpy().astype(np.int8) if "mode" in cols else np.zeros(n, np.int8)
    return NavSolution(
        t_s=(t_ns - np.int64(t0_ns)) * 1e-9,
        lat_rad=col("lat_deg", DEG_TO_RAD),
        lon_rad=col("lon_deg", DEG_TO_RAD),
        height_m=col("height_m"),
        vel_n=np.stack([col("vel_n_m_per_s"), col("vel_e_m_per_s"), col("vel_d_m_per_s")], 1),
        q_nb=q,
        euler_rad=np.stack(
            [col("roll_deg", DEG_TO_RAD), col("pitch_deg", DEG_TO_RAD), col("yaw_deg", DEG_TO_RAD)],
            1,
        ),
        sigma_pos_ned_m=np.stack([col("sigma_pos_n_m"), col("sigma_pos_e_m"), col("sigma_pos_d_m")], 1),
        sigma_vel_ned_m_per_s=np.stack(
            [col("sigma_vel_n_m_per_s"), col("sigma_vel_e_m_per_s"), col("sigma_vel_d_m_per_s")], 1
        ),
        sigma_euler_rad=np.stack(
            [
                col("sigma_roll_deg", DEG_TO_RAD),
                col("sigma_pitch_deg", DEG_TO_RAD),
                col("sigma_yaw_deg", DEG_TO_RAD),
            ],
            1,
        ),
        mode=mode,
    )


def _event_kind_and_time(df) -> tuple[np.ndarray, np.ndarray] | None:
    """(t_ns, kind) of an events frame. The kind is read from a ``kind`` column, or from a
    ``name`` column (``foxglove.Log`` as written by ``insgps process``: ``"<variant>/<kind>"``),
    or as the first word of ``message`` (``"outage_start: ..."``)."""
    import polars as pl

    if df.height == 0:
        return np.zeros(0, np.int64), np.zeros(0, dtype=object)
    cols = {c.lower(): c for c in df.columns}
    if "t_ns" in cols:
        t = df[cols["t_ns"]].cast(pl.Int64).to_numpy()
    elif "timestamp" in cols and df[cols["timestamp"]].dtype.is_temporal():
        t = df[cols["timestamp"]].cast(pl.Datetime("ns")).cast(pl.Int64).to_numpy()
    else:
        return None
    for name in ("kind", "name"):
        if name in cols and df[cols[name]].dtype == pl.Utf8:
            # foxglove.Log events are named "<variant>/<kind>"
            kinds = [(k or "").rsplit("/", 1)[-1] for k in df[cols[name]].to_list()]
            return t, np.asarray(kinds, dtype=object)
    if "message" in cols:
        msgs = df[cols["message"]].cast(pl.Utf8).to_list()
        kinds = [
            (m or "").replace(":", " ").split(" ", 1)[0].strip().lower() for m in msgs
        ]
        return t, np.asarray(kinds, dtype=object)
    return None


def outages_from_events(t_ns: np.ndarray, kinds: np.ndarray, t_end_ns: int) -> list[tuple[int, int]]:
    """Pair ``outage_start``/``outage_end`` events into ``(start_ns, end_ns)`` intervals; an
    outage still open at the end closes at ``t_end_ns``."""
    out = []
    start = None
    for t, k in sorted(zip(t_ns.tolist(), list(kinds)), key=lambda p: p[0]):
        if k == "outage_start" and start is None:
            start = int(t)
        elif k == "outage_end" and start is not None:
            out.append((start, int(t)))
            start = None
    if start is not None:
        out.append((start, int(t_end_ns)))
    return out


def outages_from_fix_gaps(fix_t_ns: np.ndarray, factor: float = 1.5) -> list[tuple[int, int]]:
    """Outages as the gaps in the GPS fix times longer than ``factor`` times the median
    fix interval (1.5: at least one fix missing, the rule the engine applies to IMU gaps):
    ``(last fix before, first fix after)``."""
    t = np.sort(np.asarray(fix_t_ns, dtype=np.int64))
    if t.size < 3:
        return []
    d = np.diff(t)
    med = float(np.median(d))
    idx = np.flatnonzero(d > factor * med)
    return [(int(t[i]), int(t[i + 1])) for i in idx]


def metrics_to_json(m: NavMetrics) -> dict:
    """One variant's figures in the JSON form of the module doc (degrees for angles)."""

    def num(x, scale=1.0):
        return None if x is None or not math.isfinite(x) else float(x) * scale

    return {
        "horizontal_rms_m": num(m.horizontal_rms_m),
        "vertical_rms_m": num(m.vertical_rms_m),
        "heading_rms_deg": num(m.heading_rms_rad, RAD_TO_DEG),
        "roll_rms_deg": num(m.roll_rms_rad, RAD_TO_DEG),
        "pitch_rms_deg": num(m.pitch_rms_rad, RAD_TO_DEG),
        "within_3sigma": num(m.within_3sigma),
        "outages": [
            {
                "start_s": num(o.start_s),
                "end_s": num(o.end_s),
                "max_horizontal_m": num(o.max_horizontal_m),
                "end_horizontal_m": num(o.end_horizontal_m),
            }
            for o in m.outages
        ],
    }


def _outages_from_result_events(res: VariantResult, t_end_s: float) -> list[tuple[float, float]]:
    ts = np.array([e.t_s for e in res.events], dtype=float)
    kinds = np.array([e.kind for e in res.events], dtype=object)
    iv = outages_from_events(np.round(ts * 1e9).astype(np.int64), kinds, int(round(t_end_s * 1e9)))
    return [(a * 1e-9, b * 1e-9) for a, b in iv]


def metrics_for_results(
    results: dict[str, VariantResult],
    truth: TruthTrack,
    outages=None,
    t_start_s: float | None = None,
) -> dict[str, NavMetrics]:
    """:class:`~navcore.metrics.NavMetrics` per variant for in-memory engine results.

    Parameters
    ----------
    results : dict[str, VariantResult]
        Variant name -> result.
    truth : TruthTrack
        Reference trajectory, ``t_s`` from the same ``t0_ns`` as the results.
    outages : sequence of (start_s, end_s), optional
        GPS outages; if None, taken per variant from its ``outage_start``/``outage_end``
        events, and, for a variant without any, from the first variant that has some.
    t_start_s : float, optional
        Ignore epochs before this time (e.g. the alignment period).
    """
    per_var = {}
    if outages is None:
        common = []
        for name, res in results.items():
            iv = _outages_from_result_events(res, float(res.nav.t_s[-1]))
            per_var[name] = iv
            if iv and not common:
                common = iv
        for k in per_var:
            if not per_var[k]:
                per_var[k] = common
    return {
        name: evaluate_nav(
            res.nav, truth, outages if outages is not None else per_var[name], t_start_s=t_start_s
        )
        for name, res in results.items()
    }


def evaluate_results(
    results: dict[str, VariantResult],
    truth: TruthTrack,
    outages=None,
    t_start_s: float | None = None,
) -> dict:
    """The JSON form ``{"variants": {name: {...}}}`` for in-memory engine results (same
    arguments as :func:`metrics_for_results`)."""
    ms = metrics_for_results(results, truth, outages, t_start_s)
    return {"variants": {name: metrics_to_json(m) for name, m in ms.items()}}


def evaluate_frames(
    frames: dict,
    truth_t_ns: np.ndarray,
    truth: TruthTrack,
    variants: list[str] | None = None,
    t_start_s: float | None = None,
    path: str | Path | None = None,
) -> dict:
    """Figures for the variant channels of a processed recording already read as frames.

    Parameters
    ----------
    frames : dict[str, polars.DataFrame]
        Topic -> frame (as :func:`pipeline.tables.frames.read_frames` returns).
    truth_t_ns, truth : from :func:`load_truth`.
    variants : list of str, optional
        Variant names to evaluate (default: every ``/nav/<name>/state`` topic, and the
        plain ``/nav/state`` as ``"nav"`` if present and no variant topic is).
    t_start_s : float, optional
        Ignore epochs earlier than this many seconds after ``t0_ns``.

    Returns
    -------
    dict
        ``{"t0_ns": int, "variants": {name: {...}}}`` (JSON form).

    Raises
    ------
    MissingChannelError
        No variant state channel, or a requested variant is absent.
    AnalysisError
        The truth does not overlap the solution in time.
    """
    states = {}
    for topic in frames:
        if topic.startswith("/nav/") and topic.endswith(STATE_SUFFIX):
            name = topic[len("/nav/") : -len(STATE_SUFFIX)]
            states[name if name else "nav"] = topic
    if "nav" in states and len(states) > 1:
        del states["nav"]
    if variants:
        missing = [v for v in variants if v not in states]
        if missing:
            raise MissingChannelError(
                f"no channel for variant(s) {', '.join(missing)} "
                f"(have: {', '.join(sorted(states)) or 'none'})",
                path=path,
                topic=f"/nav/{missing[0]}/state",
            )
        states = {v: states[v] for v in variants}
    if not states:
        raise MissingChannelError(
            "recording has no /nav/<variant>/state channel (was it processed?)",
            path=path,
            topic="/nav/<variant>/state",
        )
    t0_ns = min(int(frames[t]["t_ns"].min()) for t in states.values() if frames[t].height)
    truth_r = rebase_truth(truth_t_ns, truth, t0_ns)

    fix_outages = []
    if GPS_FIX_TOPIC in frames and "t_ns" in frames[GPS_FIX_TOPIC].columns:
        fix_outages = outages_from_fix_gaps(frames[GPS_FIX_TOPIC]["t_ns"].to_numpy())

    result = {"t0_ns": t0_ns, "variants": {}}
    for name, topic in sorted(states.items()):
        df = frames[topic].sort("t_ns")
        if df.height == 0:
            raise AnalysisError("variant channel is empty", path=path, topic=topic)
        nav = nav_from_state_frame(df, t0_ns)
        t_end_ns = int(df["t_ns"][-1])
        iv_ns = None
        ev_topic = f"/nav/{name}{EVENTS_SUFFIX}"
        if ev_topic in frames:
            tk = _event_kind_and_time(frames[ev_topic])
            if tk is not None and np.any(tk[1] == "outage_start"):
                iv_ns = outages_from_events(tk[0], tk[1], t_end_ns)
        if iv_ns is None:
            iv_ns = fix_outages
        iv = [((a - t0_ns) * 1e-9, (b - t0_ns) * 1e-9) for a, b in iv_ns]
        m = evaluate_nav(nav, truth_r, iv, t_start_s=t_start_s)
        if m.n_epochs == 0:
            raise AnalysisError(
                "truth does not overlap the solution in time", path=path, topic=topic
            )
        result["variants"][name] = metrics_to_json(m)
    return result


def evaluate_recording(
    path: str | Path,
    truth_path: str | Path,
    variants: list[str] | None = None,
    t_start_s: float | None = None,
) -> dict:
    """Read a processed recording and a truth file and compute the figures per variant
    (see :func:`evaluate_frames`)."""
    path = Path(path)
    if not path.exists():
        raise InputFormatError("recording not found", path=path)
    truth_t_ns, truth = load_truth(truth_path)
    from pipeline.tables.frames import read_frames

    frames = read_frames(path)
    return evaluate_frames(frames, truth_t_ns, truth, variants, t_start_s, path=path)


def format_table(result: dict) -> str:
    """The human-readable per-variant table (plain text)."""

    def f(x, fmt="{:.2f}"):
        return "-" if x is None else fmt.format(x)

    head = (
        f"{'variant':<22}{'horiz RMS m':>12}{'vert RMS m':>11}{'heading deg':>12}"
        f"{'roll deg':>9}{'pitch deg':>10}{'in 3-sigma':>11}"
    )
    lines = [head, "-" * len(head)]
    for name, v in result["variants"].items():
        lines.append(
            f"{name:<22}{f(v['horizontal_rms_m']):>12}{f(v['vertical_rms_m']):>11}"
            f"{f(v['heading_rms_deg'], '{:.3f}'):>12}{f(v['roll_rms_deg'], '{:.3f}'):>9}"
            f"{f(v['pitch_rms_deg'], '{:.3f}'):>10}{f(v['within_3sigma'], '{:.3f}'):>11}"
        )
    for name, v in result["variants"].items():
        for o in v["outages"]:
            lines.append(
                f"  {name}: outage {f(o['start_s'], '{:.1f}')}-{f(o['end_s'], '{:.1f}')} s: "
                f"max horizontal {f(o['max_horizontal_m'])} m, end {f(o['end_horizontal_m'])} m"
            )
    return "\n".join(lines)
