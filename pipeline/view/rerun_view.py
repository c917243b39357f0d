"""A processed recording as a Rerun recording: trajectories, heading drift, roll/pitch and
filter health, on one ``time`` timeline (UTC, ``datetime64[ns]``).

Every time series goes through ``rr.send_columns`` (never a per-sample ``rr.log``) on an
explicit :class:`rerun.RecordingStream`; the layout is :func:`pipeline.view.rerun_blueprint.build_blueprint`
and is saved into the ``.rrd`` as its default blueprint. The entity hierarchy is documented
in :mod:`pipeline.view.rerun_blueprint`.

IMU-rate series (64 Hz) are logged at ``series_rate_hz`` (16 Hz by default) and map / local
trajectories at ``track_rate_hz`` (4 Hz): the viewer is for inspection; the MCAP keeps the
full rate. Pass ``series_rate_hz=None`` for every sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

from pipeline.errors import MissingChannelError, RecordingError

APPLICATION_ID = "insgps"

# Colours (RGBA) per variant / source; anything else gets a grey.
COLOURS = {
    "gps": (255, 255, 255, 255),
    "truth": (0, 200, 0, 255),
    "ins_only": (220, 60, 60, 255),
    "feedback": (255, 160, 0, 255),
    "feedforward": (190, 120, 255, 255),
    "combined": (0, 170, 255, 255),
    "combined_constrained": (0, 110, 255, 255),
    "ekf15": (255, 0, 200, 255),
    "smoother": (0, 230, 200, 255),
    "gps_course": (255, 255, 255, 255),
}
OUTAGE_COLOUR = (255, 40, 40, 255)
DEFAULT_MAIN_VARIANTS = ("combined_constrained", "combined", "ekf15", "feedback", "smoother", "feedforward")


@dataclass
class RrdSummary:
    path: str
    variants: list[str]
    main_variant: str | None
    entities: dict[str, int] = field(default_factory=dict)  # entity path -> rows logged
    size_bytes: int = 0

    def to_dict(self) -> dict:
        return {
            "path": self.path,
            "variants": self.variants,
            "main_variant": self.main_variant,
            "entities": self.entities,
            "size_bytes": self.size_bytes,
        }


def _colour(name: str) -> tuple[int, int, int, int]:
    return COLOURS.get(name, (160, 160, 160, 255))


def _ts(t_ns: np.ndarray) -> np.ndarray:
    return np.asarray(t_ns, dtype=np.int64).astype("datetime64[ns]")


def _decimate_index(t_ns: np.ndarray, rate_hz: float | None) -> np.ndarray:
    """Indices keeping at most ``rate_hz`` samples per second (first sample of each bin)."""
    n = len(t_ns)
    if rate_hz is None or n < 2:
        return np.arange(n)
    period_ns = int(round(1e9 / rate_hz))
    bins = (np.asarray(t_ns, dtype=np.int64) - int(t_ns[0])) // period_ns
    keep = np.ones(n, dtype=bool)
    keep[1:] = bins[1:] != bins[:-1]
    return np.flatnonzero(keep)


def _wrap_deg(x: np.ndarray) -> np.ndarray:
    return (np.asarray(x) + 180.0) % 360.0 - 180.0


def _unwrap_deg(x: np.ndarray) -> np.ndarray:
    return np.rad2deg(np.unwrap(np.deg2rad(np.asarray(x, dtype=np.float64))))


def time_range(frames: dict[str, pl.DataFrame]) -> tuple[int, int] | None:
    """(first, last) log time over the navigation states, ns."""
    lo, hi = None, None
    for topic, df in frames.items():
        if topic.startswith("/nav/") and topic.endswith("/state") and df.height:
            a, b = int(df["t_ns"].min()), int(df["t_ns"].max())
            lo = a if lo is None else min(lo, a)
            hi = b if hi is None else max(hi, b)
    return None if lo is None else (lo, hi)


def variants_in(frames: dict[str, pl.DataFrame]) -> list[str]:
    """Variant names present as ``/nav/<variant>/state`` topics, in a stable order."""
    names = sorted({t.split("/")[2] for t in frames if t.startswith("/nav/") and t.endswith("/state")})
    return names


class _Logger:
    def __init__(self, rec, series_rate_hz, track_rate_hz):
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.series_rate_hz = series_rate_hz
        self.track_rate_hz = track_rate_hz
        self.entities: dict[str, int] = {}

    def scalars(self, path: str, t_ns: np.ndarray, values: np.ndarray, names, colours=None, rate="series"):
        rr = self.rr
        values = np.asarray(values, dtype=np.float64)
        if values.ndim == 1:
            values = values[:, None]
        idx = _decimate_index(t_ns, self.series_rate_hz if rate == "series" else None)
        if len(idx) == 0:
            return
        names = [names] if isinstance(names, str) else list(names)
        style = dict(names=names)
        if colours is not None:
            style["colors"] = colours
        self.rec.log(path, rr.SeriesLines(**style), static=True)
        rr.send_columns(
            path,
            indexes=[rr.TimeColumn("time", timestamp=_ts(np.asarray(t_ns)[idx]))],
            columns=rr.Scalars.columns(scalars=values[idx]),
            recording=self.rec,
        )
        self.entities[path] = len(idx)

    def geo_track(self, path: str, t_ns, lat_deg, lon_deg, colour, mode=None):
        """The whole track as static geo line strips (split where the mode changes, feed-
        forward stretches in the outage colour) plus the position at the cursor time."""
        rr = self.rr
        idx = _decimate_index(t_ns, self.track_rate_hz)
        if len(idx) == 0:
            return
        lat = np.asarray(lat_deg, dtype=np.float64)[idx]
        lon = np.asarray(lon_deg, dtype=np.float64)[idx]
        ff = np.zeros(len(idx), dtype=bool) if mode is None else (np.asarray(mode)[idx] == 1)
        cuts = np.flatnonzero(ff[1:] != ff[:-1]) + 1
        strips, colours = [], []
        for a, b in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(idx)]])):
            b_ext = min(b + 1, len(idx))  # overlap one point so the strips join
            strips.append(np.column_stack([lat[a:b_ext], lon[a:b_ext]]))
            colours.append(OUTAGE_COLOUR if ff[a] else colour)
        self.rec.log(path + "/track", rr.GeoLineStrings(lat_lon=strips, colors=colours, radii=[-2.0]), static=True)
        self.entities[path + "/track"] = len(strips)
        rr.send_columns(
            path + "/position",
            indexes=[rr.TimeColumn("time", timestamp=_ts(np.asarray(t_ns)[idx]))],
            columns=rr.GeoPoints.columns(positions=np.column_stack([lat, lon]),
                                         colors=np.tile(np.array(colour, np.uint8), (len(idx), 1)),
                                         radii=np.full(len(idx), -6.0, dtype=np.float32)),
            recording=self.rec,
        )
        self.entities[path + "/position"] = len(idx)

    def local_track(self, path: str, t_ns, lat_deg, lon_deg, h_m, ref, colour):
        """Static line strip of the whole track in local NED metres (decimated first, so
        only the kept samples are converted)."""
        rr = self.rr
        idx = _decimate_index(t_ns, self.track_rate_hz)
        if len(idx) == 0:
            return
        ned = _geodetic_to_ned(np.asarray(lat_deg)[idx], np.asarray(lon_deg)[idx], np.asarray(h_m)[idx], *ref)
        self.rec.log(path + "/track", rr.LineStrips3D([ned], colors=[colour], radii=[-1.0]), static=True)
        self.entities[path + "/track"] = 1

    def text_log(self, path: str, t_ns, text, level):
        rr = self.rr
        if len(t_ns) == 0:
            return
        order = np.argsort(np.asarray(t_ns), kind="stable")
        rr.send_columns(
            path,
            indexes=[rr.TimeColumn("time", timestamp=_ts(np.asarray(t_ns)[order]))],
            columns=rr.TextLog.columns(text=[text[i] for i in order], level=[level[i] for i in order]),
            recording=self.rec,
        )
        self.entities[path] = len(order)


def _geodetic_to_ned(lat_deg, lon_deg, h_m, lat0_deg, lon0_deg, h0_m) -> np.ndarray:
    from navcore.ins.earth import lla_to_ned

    return np.asarray(
        lla_to_ned(
            np.deg2rad(np.asarray(lat_deg, dtype=np.float64)),
            np.deg2rad(np.asarray(lon_deg, dtype=np.float64)),
            np.asarray(h_m, dtype=np.float64),
            float(np.deg2rad(lat0_deg)),
            float(np.deg2rad(lon0_deg)),
            float(h0_m),
        )
    )


_LOG_LEVELS = {0: "TRACE", 1: "DEBUG", 2: "INFO", 3: "WARN", 4: "ERROR", 5: "CRITICAL"}


def log_frames(
    rec,
    frames: dict[str, pl.DataFrame],
    *,
    truth: pl.DataFrame | None = None,
    main_variant: str | None = None,
    series_rate_hz: float | None = 16.0,
    track_rate_hz: float | None = 4.0,
) -> tuple[list[str], str | None, dict[str, int]]:
    """Log a processed recording's frames (``pipeline.tables.frames.read_frames`` output) into
    ``rec``. Returns (variants, main variant, rows logged per entity)."""
    import rerun as rr

    lg = _Logger(rec, series_rate_hz, track_rate_hz)
    variants = variants_in(frames)
    if truth is None and "/truth/state" in frames:
        truth = frames["/truth/state"]
    if main_variant is None:
        main_variant = next((v for v in DEFAULT_MAIN_VARIANTS if v in variants), None)
        if main_variant is None:
            main_variant = next((v for v in variants if v != "ins_only"), variants[0] if variants else None)
    elif main_variant not in variants:
        raise MissingChannelError(f"variant {main_variant!r} not in the recording", topic=f"/nav/{main_variant}/state")

    # Reference point of the local frame: the first GPS fix, else the first state.
    gps = frames.get("/gps/fix")
    ref = None
    if gps is not None and gps.height > 0:
        ok = gps.filter(pl.col("latitude_deg").is_finite() & pl.col("longitude_deg").is_finite())
        if ok.height:
            ref = (ok["latitude_deg"][0], ok["longitude_deg"][0], ok["altitude_m"][0])
    if ref is None and variants:
        s = frames[f"/nav/{variants[0]}/state"]
        ref = (s["lat_deg"][0], s["lon_deg"][0], s["height_m"][0])

    rec.log("/local", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)  # x north, y east, z down

    # --- map and local trajectories ---
    if gps is not None and gps.height > 0:
        ok = gps.filter(pl.col("latitude_deg").is_finite() & pl.col("longitude_deg").is_finite())
        rec.log("/map/gps", rr.GeoPoints(lat_lon=np.column_stack([ok["latitude_deg"], ok["longitude_deg"]]),
                                         colors=[_colour("gps")], radii=[-3.0]), static=True)
        lg.entities["/map/gps"] = ok.height
        if ref is not None and ok.height:
            ned = _geodetic_to_ned(ok["latitude_deg"], ok["longitude_deg"], ok["altitude_m"], *ref)
            rec.log("/local/gps", rr.Points3D(ned, colors=[_colour("gps")], radii=[-2.0]), static=True)
            lg.entities["/local/gps"] = len(ned)
    tracks = [(v, frames[f"/nav/{v}/state"]) for v in variants]
    if truth is not None:
        tracks.append(("truth", truth))
    for name, s in tracks:
        t = s["t_ns"].to_numpy()
        mode = s["mode"].to_numpy() if ("mode" in s.columns and name != "truth") else None
        lg.geo_track(f"/map/{name}", t, s["lat_deg"], s["lon_deg"], _colour(name), mode)
        if ref is not None:
            lg.local_track(f"/local/{name}", t, s["lat_deg"].to_numpy(), s["lon_deg"].to_numpy(),
                           s["height_m"].to_numpy(), ref, _colour(name))

    if main_variant is not None:
        s = frames[f"/nav/{main_variant}/state"]
        idx = _decimate_index(s["t_ns"].to_numpy(), series_rate_hz)
        ned = _geodetic_to_ned(s["lat_deg"].to_numpy()[idx], s["lon_deg"].to_numpy()[idx],
                               s["height_m"].to_numpy()[idx], *ref)
        q = np.column_stack([s["qx"], s["qy"], s["qz"], s["qw"]])[idx]  # Rerun wants x, y, z, w
        rr.send_columns(
            "/local/vehicle",
            indexes=[rr.TimeColumn("time", timestamp=_ts(s["t_ns"].to_numpy()[idx]))],
            columns=rr.Transform3D.columns(translation=ned, quaternion=q),
            recording=rec,
        )
        rec.log("/local/vehicle", rr.TransformAxes3D(axis_length=20.0), static=True)
        rec.log(
            "/local/vehicle/body",
            rr.Boxes3D(half_sizes=[[2.3, 0.9, 0.7]], colors=[_colour(main_variant)]),
            static=True,
        )
        lg.entities["/local/vehicle"] = len(idx)

    # --- heading, heading drift, roll and pitch ---
    for name, s in tracks:
        t = s["t_ns"].to_numpy()
        lg.scalars(f"/heading/{name}", t, _wrap_deg(s["yaw_deg"].to_numpy()), name, [_colour(name)])
        lg.scalars(f"/attitude/roll/{name}", t, s["roll_deg"].to_numpy(), name, [_colour(name)])
        lg.scalars(f"/attitude/pitch/{name}", t, s["pitch_deg"].to_numpy(), name, [_colour(name)])
    vel = frames.get("/gps/velocity")
    if vel is not None and vel.height > 0 and "course_deg" in vel.columns:
        v = vel.filter(pl.col("course_deg").is_finite())
        if "speed_m_per_s" in v.columns:
            v = v.filter(pl.col("speed_m_per_s") > 1.0)  # course is noise when standing still
        lg.scalars("/heading/gps_course", v["t_ns"].to_numpy(), _wrap_deg(v["course_deg"].to_numpy()),
                   "GPS course over ground", [_colour("gps_course")], rate="all")
    if "ins_only" in variants:
        free = frames["/nav/ins_only/state"]
        for v in variants:
            if v == "ins_only":
                continue
            s = frames[f"/nav/{v}/state"]
            # same state times (ins_only may be the 16 Hz reference: a subset of them)
            tf, ts = free["t_ns"].to_numpy(), s["t_ns"].to_numpy()
            j = np.searchsorted(ts, tf)
            ok = (j < ts.shape[0]) & (ts[np.minimum(j, ts.shape[0] - 1)] == tf)
            if not ok.any():
                continue
            drift = _wrap_deg(free["yaw_deg"].to_numpy()[ok] - s["yaw_deg"].to_numpy()[j[ok]])
            lg.scalars(f"/heading_drift/{v}", tf[ok], drift, f"ins_only − {v}", [_colour(v)])

    # --- filter health of the main variant ---
    if main_variant is not None:
        err = frames.get(f"/nav/{main_variant}/ins_error")
        if err is not None and err.height > 0:
            t = err["t_ns"].to_numpy()
            for group, cols, scale, unit_names in (
                ("tilt", ("tilt_n_rad", "tilt_e_rad", "tilt_d_rad"), np.rad2deg(1.0), ("N", "E", "D")),
                ("velocity_error", ("dvel_n_m_per_s", "dvel_e_m_per_s", "dvel_d_m_per_s"), 1.0, ("N", "E", "D")),
                (
                    "gyro_drift",
                    ("gyro_bias_x_rad_per_s", "gyro_bias_y_rad_per_s", "gyro_bias_z_rad_per_s"),
                    np.rad2deg(1.0) * 3600.0,
                    ("x", "y", "z"),
                ),
            ):
                x = np.column_stack([err[c].to_numpy() for c in cols]) * scale
                sig = np.column_stack([err["sigma_" + c].to_numpy() for c in cols]) * scale
                rgb = [(230, 80, 80, 255), (80, 200, 80, 255), (80, 140, 255, 255)]
                lg.scalars(f"/health/{group}/estimate", t, x, list(unit_names), rgb, rate="all")
                lg.scalars(
                    f"/health/{group}/plus_3sigma", t, 3.0 * sig, [f"+3σ {u}" for u in unit_names],
                    [(c[0], c[1], c[2], 110) for c in rgb], rate="all",
                )
                lg.scalars(
                    f"/health/{group}/minus_3sigma", t, -3.0 * sig, [f"−3σ {u}" for u in unit_names],
                    [(c[0], c[1], c[2], 110) for c in rgb], rate="all",
                )
        inn = frames.get(f"/nav/{main_variant}/innovations")
        if inn is not None and inn.height > 0:
            from navcore.engine.nav_types import MEAS_NAMES

            for kind in sorted(set(inn["kind"].to_list())):
                sub = inn.filter(pl.col("kind") == kind)
                name = MEAS_NAMES[kind] if 0 <= kind < len(MEAS_NAMES) else f"kind{kind}"
                t = sub["t_ns"].to_numpy()
                lg.scalars(f"/health/innovations/{name}/nis", t, sub["nis"].to_numpy(), f"{name} NIS", rate="all")
                lg.scalars(
                    f"/health/innovations/{name}/gate", t, sub["threshold"].to_numpy(), f"{name} gate",
                    [(255, 60, 60, 255)], rate="all",
                )
        mode = frames.get(f"/nav/{main_variant}/mode")
        if mode is not None and mode.height > 0:
            lg.scalars("/health/mode", mode["t_ns"].to_numpy(), mode["mode"].to_numpy().astype(np.float64),
                       "mode", [(255, 200, 0, 255)], rate="all")

    # --- events of every variant ---
    texts, levels, times = [], [], []
    for v in variants:
        ev = frames.get(f"/nav/{v}/events")
        if ev is None or ev.height == 0:
            continue
        lvl = ev["level"].to_list() if "level" in ev.columns else [2] * ev.height
        for t, msg, lv in zip(ev["t_ns"].to_list(), ev["message"].to_list(), lvl):
            times.append(t)
            texts.append(f"[{v}] {msg}")
            levels.append(_LOG_LEVELS.get(int(lv) if lv is not None else 2, "INFO"))
    lg.text_log("/events", np.asarray(times, dtype=np.int64), texts, levels)
    return variants, main_variant, lg.entities


def write_rrd(
    processed_mcap: str | Path,
    rrd_path: str | Path,
    *,
    truth: pl.DataFrame | None = None,
    main_variant: str | None = None,
    series_rate_hz: float | None = 16.0,
    track_rate_hz: float | None = 4.0,
    frames: dict[str, pl.DataFrame] | None = None,
) -> RrdSummary:
    """Write the Rerun recording of a processed MCAP to ``rrd_path`` (atomically), with the
    default blueprint stored in it."""
    import rerun as rr

    from pipeline.view.rerun_blueprint import build_blueprint

    processed_mcap = Path(processed_mcap)
    if frames is None:
        from pipeline.tables.frames import read_frames

        frames = read_frames(processed_mcap)
    if not variants_in(frames):
        raise RecordingError(
            "no /nav/<variant>/state channel: run `insgps process` on it first", path=processed_mcap
        )
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=processed_mcap.stem)
    variants, main, entities = log_frames(
        rec, frames, truth=truth, main_variant=main_variant,
        series_rate_hz=series_rate_hz, track_rate_hz=track_rate_hz,
    )
    # the encoded bytes come back to this process and are written by pipeline.mcap.atomic: a
    # write error (a full disk) is an OutputError here. (Rerun's own file sink logs a failed
    # write and its flush then waits forever.)
    save_recording(rec, rrd_path, build_blueprint(main or "filter", time_range(frames)))
    size = Path(rrd_path).stat().st_size
    return RrdSummary(str(rrd_path), variants, main, entities, size)


def save_recording(rec, path: str | Path, default_blueprint=None) -> None:
    """Write what ``rec`` (a ``rerun.RecordingStream``) has logged, and its default
    blueprint, to the ``.rrd`` file ``path`` (atomically, :mod:`pipeline.mcap.atomic`).

    The encoded bytes come back to this process (``binary_stream``) and are written here: a
    write error (a full disk) is an :class:`~pipeline.errors.OutputError` naming ``path``.
    (Rerun's own file sink only logs a failed write, and its flush then waits forever.)"""
    from pipeline.mcap.atomic import atomic_output

    stream = rec.binary_stream()
    if default_blueprint is not None:
        rec.send_blueprint(default_blueprint, make_active=False, make_default=True)
    with atomic_output(path) as f:
        while True:
            data = stream.read(flush=True)
            if not data:
                break
            f.write(data)
    rec.disconnect()
