"""The outputs of a processing run: the ``/nav/<variant>/*`` channels (protobuf or ROS 2), the
input channels copied beside them, and the checks of the written file.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from navcore.engine.nav_types import MEAS_GPS_POS, MEAS_GPS_VEL, VariantResult
from navcore.arrays import count_distinct, isin
from navcore.ins.units import RAD_TO_DEG

from pipeline.errors import ConfigError, RecordingError
from pipeline.processing.channels import (
    FIX_RATE_HZ,
    NAV_PREFIX,
    PROVENANCE,
    REFERENCE_VARIANT,
    _LOG_INFO,
    _LOG_WARNING,
    _WARNING_EVENTS,
)
from pipeline.processing.results import VariantSummary


if TYPE_CHECKING:
    from pipeline.processing.inputs import _ImuFeed


def _t_ns(t0_ns: int, t_s: np.ndarray) -> np.ndarray:
    return t0_ns + np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)


def _state_columns(res: VariantResult, rows=slice(None)) -> dict[str, np.ndarray]:
    """NavState columns of the navigation states ``rows`` (a slice or an index array)."""
    nav = res.nav
    e = np.asarray(nav.euler_rad)[rows] * RAD_TO_DEG
    se = np.asarray(nav.sigma_euler_rad)[rows] * RAD_TO_DEG
    q = np.asarray(nav.q_nb)[rows]
    v = np.asarray(nav.vel_n)[rows]
    sp = np.asarray(nav.sigma_pos_ned_m)[rows]
    sv = np.asarray(nav.sigma_vel_ned_m_per_s)[rows]
    return {
        "lat_deg": np.asarray(nav.lat_rad)[rows] * RAD_TO_DEG,
        "lon_deg": np.asarray(nav.lon_rad)[rows] * RAD_TO_DEG,
        "height_m": np.asarray(nav.height_m, dtype=np.float64)[rows],
        "vel_n_m_per_s": v[:, 0], "vel_e_m_per_s": v[:, 1], "vel_d_m_per_s": v[:, 2],
        "roll_deg": e[:, 0], "pitch_deg": e[:, 1], "yaw_deg": e[:, 2],
        "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
        "sigma_pos_n_m": sp[:, 0], "sigma_pos_e_m": sp[:, 1], "sigma_pos_d_m": sp[:, 2],
        "sigma_vel_n_m_per_s": sv[:, 0], "sigma_vel_e_m_per_s": sv[:, 1], "sigma_vel_d_m_per_s": sv[:, 2],
        "sigma_roll_deg": se[:, 0], "sigma_pitch_deg": se[:, 1], "sigma_yaw_deg": se[:, 2],
        "mode": np.asarray(nav.mode)[rows].astype(np.uint32),
    }


class _BinDecimator:
    """Indices of the first sample in each ``1/rate_hz`` bin, the bins counted from the
    first time ever given; successive calls continue the same bins (window by window)."""

    def __init__(self, rate_hz: float) -> None:
        self.period_ns = int(round(1e9 / rate_hz))
        self.ref = None
        self.last = None

    def __call__(self, t_ns: np.ndarray) -> np.ndarray:
        if not t_ns.shape[0]:
            return np.zeros(0, dtype=np.int64)
        if self.ref is None:
            self.ref = int(t_ns[0])
        bins = (t_ns - self.ref) // self.period_ns
        keep = np.ones(bins.shape[0], dtype=bool)
        keep[1:] = bins[1:] != bins[:-1]
        if self.last is not None:
            keep[0] = bins[0] != self.last
        self.last = int(bins[-1])
        return np.flatnonzero(keep)


def _decimate(t_ns: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of the first sample in each ``1/rate_hz`` bin of ``t_ns`` (one call of a
    fresh :class:`_BinDecimator`)."""
    return _BinDecimator(rate_hz)(np.asarray(t_ns, dtype=np.int64))


def _fix_columns(res: VariantResult, idx: np.ndarray) -> dict:
    nav = res.nav
    sp = np.asarray(nav.sigma_pos_ned_m)[idx]
    n = idx.shape[0]
    known = np.isfinite(sp).all(axis=1)
    cov = np.zeros((n, 9))
    cov[:, 0] = np.where(known, sp[:, 1] ** 2, 0.0)  # E
    cov[:, 4] = np.where(known, sp[:, 0] ** 2, 0.0)  # N
    cov[:, 8] = np.where(known, sp[:, 2] ** 2, 0.0)  # Up (variance of Down)
    return {
        "latitude": np.asarray(nav.lat_rad)[idx] * RAD_TO_DEG,
        "longitude": np.asarray(nav.lon_rad)[idx] * RAD_TO_DEG,
        "altitude": np.asarray(nav.height_m, dtype=np.float64)[idx],
        "position_covariance": cov,
        "position_covariance_type": np.where(known, 2, 0).astype(np.int64),  # DIAGONAL_KNOWN
        "frame_id": "",
    }


_INS_ERR = ("dpos_n_m", "dpos_e_m", "dpos_d_m", "dvel_n_m_per_s", "dvel_e_m_per_s", "dvel_d_m_per_s",
            "tilt_n_rad", "tilt_e_rad", "tilt_d_rad", "gyro_bias_x_rad_per_s", "gyro_bias_y_rad_per_s",
            "gyro_bias_z_rad_per_s", "accel_bias_x_m_per_s2", "accel_bias_y_m_per_s2", "accel_bias_z_m_per_s2")
_KF1 = _INS_ERR[:6]
_KF2 = ("tilt_n_rad", "tilt_e_rad", "dvel_n_m_per_s", "dvel_e_m_per_s", "dvel_d_m_per_s",
        "gyro_drift_x_rad_per_s", "gyro_drift_y_rad_per_s", "gyro_drift_z_rad_per_s",
        "accel_bias_x_m_per_s2", "accel_bias_y_m_per_s2", "accel_bias_z_m_per_s2")


def _block_columns(names: Sequence[str], x: np.ndarray, sigma: np.ndarray) -> dict:
    x = np.asarray(x, dtype=np.float64)
    s = np.asarray(sigma, dtype=np.float64)
    out = {n: x[:, i] for i, n in enumerate(names)}
    out.update({"sigma_" + n: s[:, i] for i, n in enumerate(names)})
    return out


def _has_values(x: np.ndarray) -> bool:
    x = np.asarray(x)
    return x.size > 0 and bool(np.isfinite(x).any())


def _log_messages(res: VariantResult, t0_ns: int) -> tuple[np.ndarray, list[bytes]]:
    """Log times and serialized ``foxglove.Log`` messages of a variant's events."""
    from pipeline.mcap.protocodec import encode_log

    t = np.array([t0_ns + int(round(ev.t_s * 1e9)) for ev in res.events], dtype=np.int64)
    msgs = [encode_log(tn, _LOG_WARNING if ev.kind in _WARNING_EVENTS else _LOG_INFO, ev.message,
                       f"{res.name}/{ev.kind}")
            for ev, tn in zip(res.events, t.tolist())]
    return t, msgs


def _mode_rows(res: VariantResult, gps_t_s: np.ndarray, outage_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_s, mode, gps_available) at the filter epochs, or at the mode changes of the
    navigation solution for a variant without filter epochs."""
    filt = res.filt
    if np.asarray(filt.t_s).shape[0]:
        return (np.asarray(filt.t_s), np.asarray(filt.mode).astype(np.uint32),
                np.asarray(filt.gps_available).astype(np.uint32))
    mode = np.asarray(res.nav.mode)
    t = np.asarray(res.nav.t_s)
    if mode.shape[0] == 0:
        return t[:0], mode[:0].astype(np.uint32), mode[:0].astype(np.uint32)
    idx = np.flatnonzero(np.concatenate([[True], mode[1:] != mode[:-1]]))
    ts = t[idx]
    if gps_t_s.shape[0]:
        j = np.clip(np.searchsorted(gps_t_s, ts), 1, max(gps_t_s.shape[0] - 1, 1))
        d = np.minimum(np.abs(gps_t_s[np.clip(j - 1, 0, None)] - ts),
                       np.abs(gps_t_s[np.clip(j, None, gps_t_s.shape[0] - 1)] - ts))
        avail = (d <= outage_s).astype(np.uint32)
    else:
        avail = np.zeros(ts.shape[0], np.uint32)
    return ts, mode[idx].astype(np.uint32), avail


class _Stream:
    """One output channel written window by window: rows in log-time order, columns built
    (and encoded) only for the rows of the window, so that no encoded copy of a whole channel
    exists at any time."""

    def __init__(self, cid: int, t_ns: np.ndarray, columns=None, messages=None, encoded=None) -> None:
        t_ns = np.asarray(t_ns, dtype=np.int64)
        self.order = None
        if t_ns.shape[0] > 1 and (np.diff(t_ns) < 0).any():
            self.order = np.argsort(t_ns, kind="stable")
            t_ns = t_ns[self.order]
        self.cid = cid
        self.t_ns = t_ns
        self.columns = columns  # rows (slice or index array) -> bulk-codec columns
        self.messages = messages  # or: list of serialized messages (bytes)
        self.encoded = encoded  # or: (rows, log times) -> (buffer, offsets), e.g. ROS 2 CDR
        self.pos = 0

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def emit(self, writer, t_end: int | None) -> None:
        """Queue the rows with log time < ``t_end`` (all remaining rows for None)."""
        n = self.t_ns.shape[0]
        j = n if t_end is None else int(np.searchsorted(self.t_ns, t_end, side="left"))
        if j <= self.pos:
            return
        rows = slice(self.pos, j) if self.order is None else self.order[self.pos : j]
        t = self.t_ns[self.pos : j]
        if self.messages is not None:
            from pipeline.mcap.wire import messages_to_buffer

            buf, off = messages_to_buffer([self.messages[i] for i in np.arange(n)[rows].tolist()])
            writer.write_encoded(self.cid, t, buf, off)
        elif self.encoded is not None:
            buf, off = self.encoded(rows, t)
            writer.write_encoded(self.cid, t, buf, off)
        else:
            writer.write(self.cid, t, self.columns(rows))
        self.pos = j


def variant_streams(writer, res: VariantResult, t0_ns: int, gps_t_s: np.ndarray,
                    outage_s: float, state_rate_hz: float | None = None) -> list[_Stream]:
    """Register the ``/nav/<name>/*`` channels of one variant on an open McapBulkWriter and
    return their streams (nothing queued yet; see :func:`write_output`). ``state_rate_hz``
    decimates ``/nav/<name>/state`` (None: every state)."""
    name = res.name
    base = f"{NAV_PREFIX}{name}"
    streams: list[_Stream] = []

    def put(suffix: str, schema: str, t_ns: np.ndarray, columns=None, messages=None) -> None:
        cid = writer.add_channel(f"{base}/{suffix}", schema, metadata={"variant": name})
        streams.append(_Stream(cid, t_ns, columns, messages))

    t_state = _t_ns(t0_ns, res.nav.t_s)
    if state_rate_hz is None:
        put("state", "insgps.NavState", t_state, lambda rows: _state_columns(res, rows))
    else:
        sidx = _decimate(t_state, state_rate_hz)
        put("state", "insgps.NavState", t_state[sidx], lambda rows: _state_columns(res, sidx[rows]))
    idx = _decimate(t_state, FIX_RATE_HZ)
    put("fix", "foxglove.LocationFix", t_state[idx], lambda rows: _fix_columns(res, idx[rows]))
    filt = res.filt
    t_f = _t_ns(t0_ns, filt.t_s)
    if t_f.shape[0] and _has_values(filt.ins_error):
        put("ins_error", "insgps.InsError", t_f,
            lambda rows: _block_columns(_INS_ERR, np.asarray(filt.ins_error)[rows],
                                        np.asarray(filt.ins_error_sigma)[rows]))
    if t_f.shape[0] and _has_values(filt.kf1_x):
        put("kf1", "insgps.Kf1State", t_f,
            lambda rows: _block_columns(_KF1, np.asarray(filt.kf1_x)[rows], np.asarray(filt.kf1_sigma)[rows]))
    if t_f.shape[0] and _has_values(filt.kf2_x):
        put("kf2", "insgps.Kf2State", t_f,
            lambda rows: _block_columns(_KF2, np.asarray(filt.kf2_x)[rows], np.asarray(filt.kf2_sigma)[rows]))
    inn = res.innovations
    put("innovations", "insgps.Innovation", _t_ns(t0_ns, inn.t_s), lambda rows: _innovation_columns(inn, rows))
    mt, mm, ma = _mode_rows(res, gps_t_s, outage_s)
    put("mode", "insgps.Mode", _t_ns(t0_ns, mt), lambda rows: {"mode": mm[rows], "gps_available": ma[rows]})
    t_ev, msgs = _log_messages(res, t0_ns)
    put("events", "foxglove.Log", t_ev, messages=msgs)
    return streams


class _VariantOut:
    """The ``/nav/<name>/*`` channels of one of the paper's variants, written window by
    window as :class:`navcore.engine.engine.StreamRun` returns results (same messages as
    :func:`variant_streams` on the concatenated result); counts for the summary."""

    def __init__(self, writer, name: str, t0_ns: int, state_rate_hz: float | None = None) -> None:
        self.w = writer
        self.name = name
        self.t0_ns = t0_ns
        self.state_dec = _BinDecimator(state_rate_hz) if state_rate_hz is not None else None
        self.fix_dec = _BinDecimator(FIX_RATE_HZ)
        base = f"{NAV_PREFIX}{name}"
        md = {"variant": name}
        filters = name != REFERENCE_VARIANT
        self.cid = {}
        for suffix, schema, on in (("state", "insgps.NavState", True), ("fix", "foxglove.LocationFix", True),
                                   ("ins_error", "insgps.InsError", filters), ("kf1", "insgps.Kf1State", filters),
                                   ("kf2", "insgps.Kf2State", filters), ("innovations", "insgps.Innovation", True),
                                   ("mode", "insgps.Mode", True), ("events", "foxglove.Log", True)):
            if on:
                self.cid[suffix] = writer.add_channel(f"{base}/{suffix}", schema, metadata=md)
        self.counts = {f"{base}/{s}": 0 for s in self.cid}
        self.events: list = []
        self.summary = VariantSummary(name, 0, 0, 0, 0, 0, 0)

    def _put(self, suffix: str, t_ns, columns=None, messages=None) -> None:
        n = int(np.asarray(t_ns).shape[0])
        if not n:
            return
        if messages is not None:
            from pipeline.mcap.wire import messages_to_buffer

            buf, off = messages_to_buffer(messages)
            self.w.write_encoded(self.cid[suffix], t_ns, buf, off)
        else:
            self.w.write(self.cid[suffix], t_ns, columns)
        self.counts[f"{NAV_PREFIX}{self.name}/{suffix}"] += n

    def window(self, res: VariantResult) -> None:
        t_state = _t_ns(self.t0_ns, res.nav.t_s)
        if not t_state.shape[0] and not res.events:
            return
        if self.state_dec is None:
            self._put("state", t_state, _state_columns(res))
        else:
            sidx = self.state_dec(t_state)
            self._put("state", t_state[sidx], _state_columns(res, sidx))
        idx = self.fix_dec(t_state)
        self._put("fix", t_state[idx], _fix_columns(res, idx))
        filt = res.filt
        t_f = _t_ns(self.t0_ns, filt.t_s)
        if "ins_error" in self.cid:
            self._put("ins_error", t_f, _block_columns(_INS_ERR, filt.ins_error, filt.ins_error_sigma))
            self._put("kf1", t_f, _block_columns(_KF1, filt.kf1_x, filt.kf1_sigma))
            self._put("kf2", t_f, _block_columns(_KF2, filt.kf2_x, filt.kf2_sigma))
        self._put("innovations", _t_ns(self.t0_ns, res.innovations.t_s), _innovation_columns(res.innovations))
        self._put("mode", t_f, {"mode": np.asarray(filt.mode).astype(np.uint32),
                                "gps_available": np.asarray(filt.gps_available).astype(np.uint32)})
        # events in time order: those after the window's last state wait for a later window
        self.events = sorted(self.events + list(res.events), key=lambda e: e.t_s)
        t_last = float(res.nav.t_s[-1]) if t_state.shape[0] else -np.inf
        j = 0
        while j < len(self.events) and self.events[j].t_s <= t_last:
            j += 1
        self._events(self.events[:j])
        self.events = self.events[j:]
        s = summarize_variant(res)
        acc = self.summary
        acc.states = self.counts[f"{NAV_PREFIX}{self.name}/state"]
        acc.epochs += s.epochs
        acc.fixes_rejected += s.fixes_rejected
        acc.add_nis(s.gps_pos_nis_mean, s.gps_pos_nis_count)

    def _events(self, events) -> None:
        if not events:
            return
        t, msgs = _log_messages(VariantResult(self.name, None, None, None, list(events), {}), self.t0_ns)
        self._put("events", t, messages=msgs)
        kinds = [e.kind for e in events]
        self.summary.outages += kinds.count("outage_start")
        self.summary.mode_switches += kinds.count("mode_switch")
        self.summary.events += len(kinds)

    def close(self) -> None:
        self._events(self.events)
        self.events = []


OUTPUT_ENCODINGS = ("protobuf", "ros2")
"""``--output-encoding``: the ``/nav`` channels as protobuf (the default: Foxglove schemas and
``insgps.*``) or as ROS 2 messages in CDR (:mod:`pipeline.ros2.out`)."""


def _ros2_metadata(name: str, origin) -> dict[str, str]:
    from pipeline.ros2.out import MAP_FRAME

    return {"variant": name, "frame_id": MAP_FRAME, "origin_lat_deg": repr(origin[0] * RAD_TO_DEG),
            "origin_lon_deg": repr(origin[1] * RAD_TO_DEG), "origin_height_m": repr(float(origin[2]))}


def ros2_variant_streams(writer, res: VariantResult, t0_ns: int, origin, state_rate_hz: float | None = None
                         ) -> list[_Stream]:
    """:func:`variant_streams` in ROS 2 messages (:mod:`pipeline.ros2.out`): ``odometry``,
    ``fix`` and ``ins_error`` of one variant; ``origin`` (lat rad, lon rad, h m) of the map
    frame."""
    from pipeline.ros2 import out as ros2out

    name = res.name
    base = f"{NAV_PREFIX}{name}"
    md = _ros2_metadata(name, origin)
    nav = res.nav
    t_state = _t_ns(t0_ns, nav.t_s)
    sidx = np.arange(t_state.shape[0]) if state_rate_hz is None else _decimate(t_state, state_rate_hz)
    idx = _decimate(t_state, FIX_RATE_HZ)
    streams = [
        _Stream(ros2out.register(writer, f"{base}/odometry", ros2out.ODOMETRY, md), t_state[sidx],
                encoded=lambda rows, t: ros2out.odometry(nav, sidx[rows], t, origin)),
        _Stream(ros2out.register(writer, f"{base}/fix", ros2out.NAVSATFIX, {"variant": name}), t_state[idx],
                encoded=lambda rows, t: ros2out.navsatfix(nav, idx[rows], t)),
    ]
    filt = res.filt
    t_f = _t_ns(t0_ns, filt.t_s)
    if t_f.shape[0] and _has_values(filt.ins_error):
        streams.append(_Stream(ros2out.register(writer, f"{base}/ins_error", ros2out.INS_ERROR, {"variant": name}),
                               t_f, encoded=lambda rows, t: ros2out.ins_error(name, filt, rows, t)))
    return streams


class _Ros2VariantOut(_VariantOut):
    """:class:`_VariantOut` in ROS 2 messages (the channels of :func:`ros2_variant_streams`);
    events are counted for the summary, not written."""

    def __init__(self, writer, name: str, t0_ns: int, origin, state_rate_hz: float | None = None) -> None:
        from pipeline.ros2 import out as ros2out

        self.w = writer
        self.name = name
        self.t0_ns = t0_ns
        self.origin = origin
        self.state_dec = _BinDecimator(state_rate_hz) if state_rate_hz is not None else None
        self.fix_dec = _BinDecimator(FIX_RATE_HZ)
        base = f"{NAV_PREFIX}{name}"
        self.cid = {"odometry": ros2out.register(writer, f"{base}/odometry", ros2out.ODOMETRY,
                                                 _ros2_metadata(name, origin)),
                    "fix": ros2out.register(writer, f"{base}/fix", ros2out.NAVSATFIX, {"variant": name})}
        if name != REFERENCE_VARIANT:
            self.cid["ins_error"] = ros2out.register(writer, f"{base}/ins_error", ros2out.INS_ERROR,
                                                     {"variant": name})
        self.counts = {f"{base}/{s}": 0 for s in self.cid}
        self.events: list = []
        self.summary = VariantSummary(name, 0, 0, 0, 0, 0, 0)

    def _put_encoded(self, suffix: str, t_ns: np.ndarray, build) -> None:
        n = int(t_ns.shape[0])
        if not n:
            return
        buf, off = build()
        self.w.write_encoded(self.cid[suffix], t_ns, buf, off)
        self.counts[f"{NAV_PREFIX}{self.name}/{suffix}"] += n

    def window(self, res: VariantResult) -> None:
        from pipeline.ros2 import out as ros2out

        nav = res.nav
        t_state = _t_ns(self.t0_ns, nav.t_s)
        if not t_state.shape[0] and not res.events:
            return
        sidx = np.arange(t_state.shape[0]) if self.state_dec is None else self.state_dec(t_state)
        self._put_encoded("odometry", t_state[sidx], lambda: ros2out.odometry(nav, sidx, t_state[sidx], self.origin))
        idx = self.fix_dec(t_state)
        self._put_encoded("fix", t_state[idx], lambda: ros2out.navsatfix(nav, idx, t_state[idx]))
        filt = res.filt
        t_f = _t_ns(self.t0_ns, filt.t_s)
        if "ins_error" in self.cid:
            self._put_encoded("ins_error", t_f, lambda: ros2out.ins_error(self.name, filt, slice(None), t_f))
        self.events = sorted(self.events + list(res.events), key=lambda e: e.t_s)
        t_last = float(nav.t_s[-1]) if t_state.shape[0] else -np.inf
        j = 0
        while j < len(self.events) and self.events[j].t_s <= t_last:
            j += 1
        self._events(self.events[:j])
        self.events = self.events[j:]
        s = summarize_variant(res)
        acc = self.summary
        acc.states = self.counts[f"{NAV_PREFIX}{self.name}/odometry"]
        acc.epochs += s.epochs
        acc.fixes_rejected += s.fixes_rejected
        acc.add_nis(s.gps_pos_nis_mean, s.gps_pos_nis_count)

    def _events(self, events) -> None:
        kinds = [e.kind for e in events]
        self.summary.outages += kinds.count("outage_start")
        self.summary.mode_switches += kinds.count("mode_switch")
        self.summary.events += len(kinds)


def _innovation_columns(inn, rows=slice(None)) -> dict:
    z = np.asarray(inn.z, dtype=np.float64).reshape(-1, 3)[rows]
    s = np.asarray(inn.sigma, dtype=np.float64).reshape(-1, 3)[rows]
    return {
        "kind": np.asarray(inn.kind)[rows].astype(np.uint32),
        "z0": z[:, 0], "z1": z[:, 1], "z2": z[:, 2],
        "sigma0": s[:, 0], "sigma1": s[:, 1], "sigma2": s[:, 2],
        "nis": np.asarray(inn.nis, dtype=np.float64)[rows],
        "threshold": np.asarray(inn.threshold, dtype=np.float64)[rows],
        "accepted": np.asarray(inn.accepted)[rows].astype(np.uint32),
    }


def _stream_counts(writer, streams: Sequence[_Stream]) -> dict[str, int]:
    return {writer.channel_topic(s.cid): len(s) for s in streams}


def summarize_variant(res: VariantResult, state_rate_hz: float | None = None) -> VariantSummary:
    """Counts for the run summary (see :class:`VariantSummary`); ``state_rate_hz`` as the
    state channel was decimated."""
    inn = res.innovations
    kind = np.asarray(inn.kind)
    rej = ~np.asarray(inn.accepted, dtype=bool) & isin(kind, (MEAS_GPS_POS, MEAS_GPS_VEL))
    kinds = [e.kind for e in res.events]
    pos = kind == MEAS_GPS_POS
    z = np.asarray(inn.z, dtype=np.float64).reshape(-1, 3)[pos]
    dof = np.maximum(np.count_nonzero(np.isfinite(z), axis=1), 1)
    nis = np.asarray(inn.nis, dtype=np.float64)[pos] / dof
    nis = nis[np.isfinite(nis)]
    out = VariantSummary(
        name=res.name,
        states=int(np.asarray(res.nav.t_s).shape[0]) if state_rate_hz is None
        else int(_decimate(_t_ns(0, res.nav.t_s), state_rate_hz).shape[0]),
        epochs=int(np.asarray(res.filt.t_s).shape[0]),
        fixes_rejected=count_distinct(np.asarray(inn.t_s)[rej]),
        outages=kinds.count("outage_start"),
        mode_switches=kinds.count("mode_switch"),
        events=len(kinds),
    )
    out.add_nis(float(nis.mean()) if nis.size else float("nan"), int(nis.size))
    return out


def _replaced(topic: str, prefixes: Sequence[str]) -> bool:
    return any(topic.startswith(p) for p in prefixes)


OUTPUT_COMPRESSION = "lz4"
"""Chunk compression of processing outputs. Measured on one hour of output (``benchmarks/
perf.py``): lz4 compresses the navigation states at ~650 MB/s to 54 % of their size, zstd
level 1 at ~155 MB/s to 46 %; lz4 also decompresses ~4x faster for every later reader.
Foxglove, Rerun and mcap's Python reader all read lz4 chunks (MCAP specification,
"Chunk" compression ``lz4``: LZ4 frame format)."""

OUTPUT_LZ4_LEVEL = -4
"""LZ4 "fast acceleration" 4: on 1 MiB of navigation states 1.24 GB/s at 56 % of the size
against 0.80 GB/s at 54 % for the default level (measured with lz4 4.x on this machine)."""

FLUSH_BYTES = 8 << 20
"""Queued message bytes after which :func:`write_output` writes chunks (bounds memory)."""


def write_output(
    path: str | Path,
    recording,
    results: Sequence[VariantResult],
    t0_ns: int,
    gps_t_s: np.ndarray,
    provenance: dict[str, str],
    *,
    outage_s: float = 1.5,
    replace_prefixes: Sequence[str] = (NAV_PREFIX,),
    extra: Callable[[object], dict[str, int] | None] | None = None,
    compression: str = OUTPUT_COMPRESSION,
    stream_input: bool = False,
    digests: dict | None = None,
    feed: "_ImuFeed | None" = None,
    summaries: dict | None = None,
    state_rates: dict[str, float] | None = None,
    overlap: bool = False,
    encoding: str = "protobuf",
    origin: tuple[float, float, float] | None = None,
    read_only_topics: Sequence[str] = (),
) -> dict[str, int]:
    """Write the output recording atomically; return the message count of every topic.

    Input channels (except those under ``replace_prefixes``) are copied record for record,
    then every variant's channels, then whatever ``extra(writer)`` adds (e.g. the truth);
    the input's metadata records (except an old provenance) and ``provenance`` last.
    Streamed (``stream_input``), an input chunk that holds only copied channels' messages
    is copied as it is in the input (compressed bytes, compression, CRC; not when it is
    uncompressed and the output is compressed), its messages under the input's channel
    ids; the others are rewritten message by message.

    With ``stream_input`` the messages of ``recording`` (a header from
    :func:`read_engine_inputs`) are not in memory: the input file is read again chunk by
    chunk, and after each input chunk the navigation messages up to its last log time are
    added; queued messages are written as chunks whenever they exceed :data:`FLUSH_BYTES`.
    Memory then stays at a few chunks besides the engine's result arrays, and the output is
    in log-time order when the input is. ``digests`` (a dict) receives a SHA-256 per copied
    topic of its messages (see :func:`channel_digests`).

    With ``feed`` (an :class:`_ImuFeed`, needs ``stream_input``) the navigation is computed
    while writing: the IMU messages of each input chunk go to the feed's
    :class:`navcore.engine.engine.StreamRun`, whose window results are written at once (the paper's
    variants); what :meth:`~navcore.engine.engine.StreamRun.finish` returns last (the rest, and
    ``ekf15`` / ``smoother``) is written at the end. ``summaries`` (a dict) receives a
    :class:`VariantSummary` per variant. ``state_rates`` decimates ``/nav/<name>/state`` of
    the named variants to that rate (Hz).

    With ``overlap`` (and ``feed``) the feed runs one input chunk ahead on a worker thread:
    the engine (whose kernels release the GIL) computes chunk ``k + 1`` while chunk ``k``
    and its results are encoded, compressed and written. The calls and their order are
    those of the sequential run, so the file is byte for byte the same.

    ``encoding`` ``"ros2"`` writes the variants' results as ROS 2 messages
    (:func:`ros2_variant_streams`, :class:`_Ros2VariantOut`; ``origin`` = lat, lon (rad),
    height (m) of their map frame) instead of protobuf; the file has the ``ros2`` profile
    when every channel it copies is CDR too (a ROS 2 bag's). ``read_only_topics`` are read (the
    IMU still feeds the engine) but not copied into the output.
    """
    from pipeline.mcap.writer import McapBulkWriter
    from pipeline.mcap.reader import open_batches

    if encoding not in OUTPUT_ENCODINGS:
        raise ConfigError(f"--output-encoding {encoding!r}: expected one of {', '.join(OUTPUT_ENCODINGS)}")
    ros2 = encoding == "ros2"
    if ros2 and origin is None:
        raise ConfigError("the ros2 output encoding needs the map frame's origin (a GPS fix)")

    rates = dict(state_rates or {})

    counts: dict[str, int] = {}
    # a ROS 2 bag's profile (MCAP specification, "Well-known profiles") when every channel is
    # CDR: rosbags and rosbag2 read only files that declare it, and only CDR channels
    bag = ros2 and all(recording.channels[c].message_encoding == "cdr" for c in recording.channels
                       if not _replaced(recording.channels[c].topic, replace_prefixes)
                       and recording.channels[c].topic not in read_only_topics)
    with McapBulkWriter(path, compression=compression, lz4_level=OUTPUT_LZ4_LEVEL,
                        threads=2 if overlap else 1, profile="ros2" if bag else "") as w:
        new_ids: dict[int, int] = {}
        read_only = [recording.channels[c].topic for c in sorted(recording.channels)
                     if recording.channels[c].topic in read_only_topics]
        for cid in sorted(recording.channels):
            ch = recording.channels[cid]
            if _replaced(ch.topic, replace_prefixes) or ch.topic in read_only_topics:
                continue
            # under the input's ids: the input's chunks can then be copied verbatim
            new_ids[cid] = w.copy_channel_record(recording.schemas.get(ch.schema_id), ch, same_id=True)
            counts[ch.topic] = 0
        streams: list[_Stream] = []
        def streams_of(res):
            if ros2:
                return ros2_variant_streams(w, res, t0_ns, origin, rates.get(res.name))
            return variant_streams(w, res, t0_ns, gps_t_s, outage_s, rates.get(res.name))

        for res in results:
            streams.extend(streams_of(res))
            if summaries is not None:
                summaries[res.name] = summarize_variant(res, rates.get(res.name))
        if feed is None:
            outs = {}
        elif ros2:
            outs = {n: _Ros2VariantOut(w, n, t0_ns, origin, rates.get(n)) for n in feed.run.paper}
        else:
            outs = {n: _VariantOut(w, n, t0_ns, rates.get(n)) for n in feed.run.paper}
        hashers = _Digests(recording.channels) if digests is not None else None

        t_ends: list[int] = []  # the log-time boundaries of the copied input chunks

        def verbatim(batch) -> bool:
            """The input chunk of ``batch`` holds only copied channels' messages, compressed
            (or the output is not): it is copied as it is in the input."""
            ch = batch.chunk
            if ch is None or (not ch.compression and compression):
                return False
            if not set(ch.channel_ids()) <= new_ids.keys():
                return False
            return w.chunk_copy_problem(batch) is None

        def copy(messages: dict, t_end: int | None, results: dict | None = None, batch=None) -> None:
            if t_end is not None:
                t_ends.append(t_end)
            whole = batch is not None and verbatim(batch)
            if whole:
                # the queued navigation messages stay queued (chunks of FLUSH_BYTES)
                w.copy_chunk(batch, after_queued=False)
            for cid, msgs in messages.items():
                new = new_ids.get(cid)
                if new is None or not len(msgs):
                    continue
                if not whole:
                    w.copy_messages(new, msgs)
                counts[recording.channels[cid].topic] += len(msgs)
                if hashers is not None:
                    hashers.update(cid, msgs)
            if feed is not None:
                for name, r in (feed(messages) if results is None else results).items():
                    outs[name].window(r)
            for st in streams:
                st.emit(w, t_end)
            if w.pending_bytes >= FLUSH_BYTES:
                w.flush()

        if stream_input:
            copied = [recording.channels[c].topic for c in new_ids] + read_only
            t_end = None
            ahead = None
            if overlap and feed is not None:
                from concurrent.futures import ThreadPoolExecutor

                ahead = ThreadPoolExecutor(1, thread_name_prefix="insgps-engine")
            try:
                prev = None
                for batch in open_batches(recording.path, topics=copied, raw_chunks=True,
                                          chunk_cache=recording.chunk_cache):
                    if not batch.messages:
                        continue
                    t_max = max(int(m.log_time.max()) for m in batch.messages.values() if len(m))
                    t_end = t_max + 1 if t_end is None else max(t_end, t_max + 1)
                    if ahead is None:
                        copy(batch.messages, t_end, batch=batch)
                        continue
                    job = (batch, t_end, ahead.submit(feed, batch.messages))
                    if prev is not None:
                        copy(prev[0].messages, prev[1], prev[2].result(), prev[0])
                    prev = job
                if prev is not None:
                    copy(prev[0].messages, prev[1], prev[2].result(), prev[0])
            finally:
                if ahead is not None:
                    ahead.shutdown(wait=True, cancel_futures=True)
        else:
            copy(recording.messages_by_channel, None)
        if feed is not None:
            late: list[_Stream] = []
            for name, r in feed.finish().items():
                if name in outs:
                    outs[name].window(r)
                else:
                    late.extend(streams_of(r))
                    if summaries is not None:
                        summaries[name] = summarize_variant(r, rates.get(name))
            # the whole-recording results (ekf15, smoother) are written piece by piece, at the
            # input chunks' time boundaries: bounded memory, and the disk writes while the
            # rest is encoded
            for te in t_ends:
                for st in late:
                    st.emit(w, te)
                if w.pending_bytes >= FLUSH_BYTES:
                    w.flush()
            streams.extend(late)
            for o in outs.values():
                o.close()
                counts.update(o.counts)
                if summaries is not None:
                    summaries[o.name] = o.summary
        for st in streams:
            st.emit(w, None)
        counts.update(_stream_counts(w, streams))
        if extra is not None:
            counts.update(extra(w) or {})
        for name, md in recording.metadata_records:
            if name != PROVENANCE:
                w.add_metadata(name, md)
        w.add_metadata(PROVENANCE, provenance)
    if digests is not None:
        digests.update(hashers.result())
    return counts


class _Digests:
    """SHA-256 per topic of its messages: log times, publish times, sequences, lengths and
    data, each hashed as one stream, so the split into chunks does not matter."""

    def __init__(self, channels) -> None:
        self.channels = channels
        self.h: dict[str, list] = {}

    def update(self, cid: int, msgs) -> None:
        topic = self.channels[cid].topic
        hs = self.h.get(topic)
        if hs is None:
            hs = self.h[topic] = [hashlib.sha256() for _ in range(5)]
        hs[0].update(np.ascontiguousarray(msgs.log_time, dtype="<i8").tobytes())
        hs[1].update(np.ascontiguousarray(msgs.publish_time, dtype="<i8").tobytes())
        hs[2].update(np.ascontiguousarray(msgs.sequence, dtype="<i8").tobytes())
        hs[3].update(np.diff(msgs.offsets).astype("<i8").tobytes())
        hs[4].update(memoryview(np.ascontiguousarray(msgs.data[msgs.offsets[0]:msgs.offsets[-1]])))

    def result(self) -> dict[str, str]:
        return {t: "".join(h.hexdigest() for h in hs) for t, hs in self.h.items()}


def channel_digests(path: str | Path, topics: Sequence[str] | None = None) -> tuple[dict[str, str], dict[str, int]]:
    """Stream a recording (CRCs checked) and return ``(digest per topic, count per topic)``
    for ``topics`` (all when None); a topic without messages has no digest."""
    from pipeline.mcap.reader import open_batches

    stream = open_batches(path, topics=topics)
    h = _Digests(stream.channels)
    n: dict[str, int] = {}
    for batch in stream:
        for cid, msgs in batch.messages.items():
            if len(msgs):
                h.update(cid, msgs)
                t = stream.channels[cid].topic
                n[t] = n.get(t, 0) + len(msgs)
    for c in stream.channels.values():
        n.setdefault(c.topic, 0)
    return h.result(), n


def verify_streamed(path: str | Path, digests: dict[str, str], counts: dict[str, int]) -> None:
    """Re-read ``path`` and check every topic's message count and every copied topic's
    digest (as recorded by :func:`write_output` with ``digests``).

    Raises
    ------
    RecordingError
        Naming the first topic that differs.
    """
    got, n = channel_digests(path)
    for topic, k in counts.items():
        if n.get(topic) != k:
            raise RecordingError("verification failed: message count differs", path=path, topic=topic)
    for topic, d in digests.items():
        if got.get(topic) != d:
            raise RecordingError("verification failed: copied channel differs", path=path, topic=topic)


def verify_output(path: str | Path, source, counts: dict[str, int],
                  replace_prefixes: Sequence[str] = (NAV_PREFIX,)) -> None:
    """Re-read ``path`` (CRCs checked) and check it: every copied channel of ``source`` has
    the same messages (bytes, log/publish times, sequence), every topic of ``counts`` its
    message count.

    Raises
    ------
    RecordingError
        Naming the first topic that differs.
    """
    from pipeline.mcap.reader import read_recording

    out = read_recording(path)
    by_topic = {c.topic: c.id for c in out.channels.values()}
    for topic, n in counts.items():
        if topic not in by_topic or len(out.messages(by_topic[topic])) != n:
            raise RecordingError("verification failed: message count differs", path=path, topic=topic)
    for cid, ch in source.channels.items():
        if _replaced(ch.topic, replace_prefixes):
            continue
        a = source.messages(cid)
        b = out.messages(by_topic[ch.topic])
        same = (
            len(a) == len(b)
            and np.array_equal(a.log_time, b.log_time)
            and np.array_equal(a.publish_time, b.publish_time)
            and np.array_equal(a.sequence, b.sequence)
            and np.array_equal(np.diff(a.offsets), np.diff(b.offsets))
            and np.array_equal(a.data[a.offsets[0]:a.offsets[-1]], b.data[b.offsets[0]:b.offsets[-1]])
        )
        if not same:
            raise RecordingError("verification failed: copied channel differs", path=path, topic=ch.topic)
