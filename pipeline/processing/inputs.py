"""The inputs of a processing run read from a recording: the IMU and GPS channels as the
engine's arrays, streamed chunk by chunk.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from navcore.engine.nav_types import GpsData, ImuData, Mounting
from navcore.arrays import isin
from navcore.ins.units import DEG_TO_RAD

from pipeline.errors import MissingChannelError, RecordingError
from pipeline.processing.channels import FIX_TOPIC, GPS_VEL_MATCH_NS, IMU_TOPIC, QUALITY_TOPIC, VEL_TOPIC
from pipeline.processing.config import _mounting_from, base_config


@dataclass
class EngineInputs:
    """The recording turned into engine inputs (see :func:`engine_inputs`)."""

    t0_ns: int
    imu: ImuData
    gps: GpsData
    mounting: Mounting
    imu_rotation_deg: np.ndarray
    lever_arm_m: np.ndarray


def _decode(recording, topic: str) -> tuple[np.ndarray, dict]:
    """(log_time (N,), columns) of one channel with its bulk codec (schema from the file)."""
    from pipeline.mcap.wire import CodecError
    from pipeline.mcap.protocodec import codec_for_schema

    ch = recording.channel(topic)
    sch = recording.schemas.get(ch.schema_id)
    if sch is None or sch.encoding != "protobuf" or ch.message_encoding != "protobuf":
        raise RecordingError("channel is not protobuf-encoded", path=recording.path, topic=topic)
    msgs = recording.messages(ch.id)
    try:
        cols = codec_for_schema(sch.name, sch.data).decode(msgs.data, msgs.offsets)
    except (CodecError, KeyError, TypeError, ValueError) as e:
        raise RecordingError(f"cannot decode {sch.name}: {e}", path=recording.path, topic=topic) from e
    if not isinstance(cols, dict):
        raise RecordingError(f"schema {sch.name} has no bulk codec", path=recording.path, topic=topic)
    return msgs.log_time, cols


_IMU_FIELDS = ("dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_m_per_s", "dv_y_m_per_s",
               "dv_z_m_per_s", "dt_s")
_GPS_TOPICS = (FIX_TOPIC, VEL_TOPIC, QUALITY_TOPIC)


def _need(cols: dict, names: Sequence[str], recording, topic: str) -> None:
    missing = [n for n in names if n not in cols]
    if missing:
        raise RecordingError(f"missing fields {', '.join(missing)}", path=recording.path, topic=topic)


def sanitize_imu(t_ns, dtheta, dv, dt):
    """Order IMU samples by time and drop the ones the mechanization cannot use: non-finite
    increments or sample period, a period <= 0, and repeated timestamps (the first sample of
    a time is kept). A dropped sample becomes a gap on the time axis, which the engine
    reports as an ``imu_gap`` event; nothing is interpolated.

    Returns ``(t_ns, dtheta, dv, dt, n_dropped)``.
    """
    if (np.diff(t_ns) < 0).any():
        order = np.argsort(t_ns, kind="stable")
        t_ns, dtheta, dv, dt = t_ns[order], dtheta[order], dv[order], dt[order]
    # a row sum is finite when every term is; one that overflows (terms ~1e308, no physical
    # increment) drops its sample too
    ok = np.isfinite(dtheta.sum(axis=1) + dv.sum(axis=1) + dt) & (dt > 0)
    ok[1:] &= t_ns[1:] != t_ns[:-1]
    n_bad = int(ok.size - np.count_nonzero(ok))
    if n_bad:
        t_ns, dtheta, dv, dt = t_ns[ok], dtheta[ok], dv[ok], dt[ok]
    return t_ns, dtheta, dv, dt, n_bad


def engine_inputs(recording, doc: dict | None = None, *, imu: tuple[int, ImuData] | None = None) -> EngineInputs:
    """Build ImuData / GpsData / Mounting from a :class:`pipeline.mcap.recording.Recording`.

    * ``/imu/raw`` (``insgps.ImuIncrements``): increments and ``dt_s``; ``t0_ns`` = first log
      time; messages are taken in log-time order.
    * ``/gps/fix`` (``foxglove.LocationFix``): latitude/longitude (deg -> rad), altitude
      (ellipsoidal height, m); 1-sigma N, E, D from the ENU ``position_covariance`` diagonal
      (elements 4, 0, 8) when ``position_covariance_type`` > 0, NaN otherwise (the engine
      then uses ``filter.gps_pos_sigma_m``). Fixes whose ``/gps/quality`` at the same time
      says "no fix" (``fix_type`` 0) or "time only" (5) are dropped.
    * ``/gps/velocity`` (``insgps.GpsVelocity``): NED velocity of the fix within 50 ms, NaN
      if none; horizontal sigma from ``sigma_speed_m_per_s`` (NaN -> config default).

    ``imu=(t0_ns, ImuData)`` supplies the IMU already decoded (see :func:`read_engine_inputs`,
    which streams it); ``recording`` then needs no ``/imu/raw`` messages, only its channel.

    Raises
    ------
    MissingChannelError
        No ``/imu/raw`` or no ``/gps/fix`` channel, or no IMU message.
    RecordingError
        A channel does not decode or lacks fields.
    """
    doc = doc or {}
    topics = set(recording.topics)
    for t in (IMU_TOPIC, FIX_TOPIC):
        if t not in topics:
            raise MissingChannelError("required channel missing", path=recording.path, topic=t)
    if imu is None:
        t_imu, c = _decode(recording, IMU_TOPIC)
        _need(c, _IMU_FIELDS, recording, IMU_TOPIC)
        if t_imu.shape[0] < 2:
            raise MissingChannelError("fewer than 2 IMU samples", path=recording.path, topic=IMU_TOPIC)
        def col(name):
            return np.asarray(c[name], dtype=np.float64)

        t_imu, d, v, dt, _ = sanitize_imu(
            np.asarray(t_imu, dtype=np.int64),
            np.column_stack([col("dtheta_x_rad"), col("dtheta_y_rad"), col("dtheta_z_rad")]),
            np.column_stack([col("dv_x_m_per_s"), col("dv_y_m_per_s"), col("dv_z_m_per_s")]),
            col("dt_s"),
        )
        if t_imu.shape[0] < 2:
            raise MissingChannelError("fewer than 2 usable IMU samples", path=recording.path, topic=IMU_TOPIC)
        t0_ns = int(t_imu[0])
        imu = ImuData(t_s=(t_imu - t0_ns) * 1e-9, dtheta_b=d, dv_b=v, dt_s=dt)
    else:
        t0_ns, imu = imu

    t_fix, f = _decode(recording, FIX_TOPIC)
    _need(f, ("latitude", "longitude", "altitude"), recording, FIX_TOPIC)
    fo = np.argsort(t_fix, kind="stable")
    t_fix = t_fix[fo]
    lat = np.asarray(f["latitude"], dtype=np.float64)[fo]
    lon = np.asarray(f["longitude"], dtype=np.float64)[fo]
    alt = np.asarray(f["altitude"], dtype=np.float64)[fo]
    m = t_fix.shape[0]
    sig_pos = np.full((m, 3), np.nan)
    cov = f.get("position_covariance")
    ctype = f.get("position_covariance_type")
    # type 1 (APPROXIMATED: from the fix quality, pipeline.formats.ingest.GGA_QUALITY_SIGMA_M) counts
    # when the configuration takes the quality sigmas (gps_quality_sigmas); so do the
    # velocity sigmas ingest derived from the same quality
    use_q = (doc.get("filter") or {}).get("gps_quality_sigmas", base_config(recording.metadata).gps_quality_sigmas)
    approx = np.zeros(m, dtype=bool)
    if cov is not None and ctype is not None:
        cov = np.asarray(cov, dtype=np.float64)[fo]
        approx = np.asarray(ctype)[fo] == 1
        known = np.asarray(ctype)[fo] >= (1 if use_q is True else 2)
        with np.errstate(invalid="ignore"):
            enu_diag = np.sqrt(np.where(cov[:, [4, 0, 8]] >= 0, cov[:, [4, 0, 8]], np.nan))
        sig_pos[known] = enu_diag[known]
    keep = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt)
    if QUALITY_TOPIC in topics:
        t_q, q = _decode(recording, QUALITY_TOPIC)
        if "fix_type" in q and t_q.shape[0]:
            bad_t = t_q[isin(np.asarray(q["fix_type"]), (0, 5))]
            keep &= ~isin(t_fix, bad_t)
    vel = np.full((m, 3), np.nan)
    sig_vel = np.full((m, 3), np.nan)
    if VEL_TOPIC in topics:
        t_v, v = _decode(recording, VEL_TOPIC)
        if t_v.shape[0] and m:
            _need(v, ("vel_n_m_per_s", "vel_e_m_per_s", "vel_d_m_per_s"), recording, VEL_TOPIC)
            vo = np.argsort(t_v, kind="stable")
            t_v = t_v[vo]
            j = np.clip(np.searchsorted(t_v, t_fix), 1, max(t_v.shape[0] - 1, 1))
            j0 = np.clip(j - 1, 0, t_v.shape[0] - 1)
            j1 = np.clip(j, 0, t_v.shape[0] - 1)
            nearest = np.where(np.abs(t_v[j0] - t_fix) <= np.abs(t_v[j1] - t_fix), j0, j1)
            ok = np.abs(t_v[nearest] - t_fix) <= GPS_VEL_MATCH_NS
            vv = np.column_stack([np.asarray(v[k], dtype=np.float64)[vo] for k in
                                  ("vel_n_m_per_s", "vel_e_m_per_s", "vel_d_m_per_s")])
            vel[ok] = vv[nearest[ok]]
            if "sigma_speed_m_per_s" in v:
                ss = np.asarray(v["sigma_speed_m_per_s"], dtype=np.float64)[vo][nearest]
                if use_q is not True:
                    ss = np.where(approx, np.nan, ss)
                sig_vel[ok, 0] = ss[ok]
                sig_vel[ok, 1] = ss[ok]
    gps = GpsData(
        t_s=(t_fix[keep] - t0_ns) * 1e-9,
        lat_rad=lat[keep] * DEG_TO_RAD,
        lon_rad=lon[keep] * DEG_TO_RAD,
        height_m=alt[keep],
        vel_n=vel[keep],
        sigma_pos_ned_m=sig_pos[keep],
        sigma_vel_ned_m_per_s=sig_vel[keep],
    )
    rot, lever = _mounting_from(doc, recording.metadata, recording.path)
    from navcore.ins.rotations import dcm_from_euler

    r, p, y = rot * DEG_TO_RAD
    mounting = Mounting(C_vb=np.asarray(dcm_from_euler(r, p, y)), lever_arm_b=lever.copy())
    return EngineInputs(t0_ns, imu, gps, mounting, rot, lever)


class _ImuColumns:
    """IMU samples decoded batch by batch into preallocated arrays (capacity from the
    summary's message count when there is one, doubled when exceeded)."""

    def __init__(self, capacity: int) -> None:
        self.n = 0
        self._alloc(max(int(capacity), 1024))

    def _alloc(self, cap: int) -> None:
        old = getattr(self, "t_ns", None)
        t, d, v, dt = np.empty(cap, np.int64), np.empty((cap, 3)), np.empty((cap, 3)), np.empty(cap)
        if old is not None:
            n = self.n
            t[:n], d[:n], v[:n], dt[:n] = self.t_ns[:n], self.dtheta[:n], self.dv[:n], self.dt[:n]
        self.t_ns, self.dtheta, self.dv, self.dt = t, d, v, dt

    def add(self, t_ns: np.ndarray, cols: dict) -> None:
        k = t_ns.shape[0]
        a, b = self.n, self.n + k
        if b > self.t_ns.shape[0]:
            self._alloc(max(2 * self.t_ns.shape[0], b))
        self.t_ns[a:b] = t_ns
        for j, name in enumerate(_IMU_FIELDS[:3]):
            self.dtheta[a:b, j] = cols[name]
        for j, name in enumerate(_IMU_FIELDS[3:6]):
            self.dv[a:b, j] = cols[name]
        self.dt[a:b] = cols["dt_s"]
        self.n = b

    def finish(self, path) -> tuple[int, ImuData]:
        n = self.n
        if n < 2:
            raise MissingChannelError("fewer than 2 IMU samples", path=path, topic=IMU_TOPIC)
        t, d, v, dt = self.t_ns[:n], self.dtheta[:n], self.dv[:n], self.dt[:n]
        if n < 0.8 * self.t_ns.shape[0]:  # do not keep a mostly empty allocation alive
            t, d, v, dt = t.copy(), d.copy(), v.copy(), dt.copy()
        t, d, v, dt, _ = sanitize_imu(t, d, v, dt)
        if t.shape[0] < 2:
            raise MissingChannelError("fewer than 2 usable IMU samples", path=path, topic=IMU_TOPIC)
        del self.t_ns, self.dtheta, self.dv, self.dt
        t0_ns = int(t[0])
        t_s = (t - t0_ns).astype(np.float64)  # int64 difference first: exact
        t_s *= 1e-9
        return t0_ns, ImuData(t_s=t_s, dtheta_b=d, dv_b=v, dt_s=dt)


def read_engine_inputs(path: str | Path, doc: dict | None = None):
    """Stream a recording once and build the engine inputs without holding its messages.

    The IMU channel is decoded chunk by chunk (:func:`pipeline.mcap.reader.iter_batches`) straight
    into the arrays of :class:`navcore.engine.nav_types.ImuData` (64 bytes per sample, no message
    bytes kept); the GPS channels (small) are gathered and decoded as in
    :func:`engine_inputs`, which gives the same result as ``engine_inputs(read_recording(path),
    doc)``.

    Returns
    -------
    (EngineInputs, Recording)
        The inputs, and the recording's header: schemas, channels and metadata of every
        channel, messages of the GPS channels only (what :func:`write_output` needs to copy
        the input in a second streaming pass).

    Raises
    ------
    MissingChannelError, RecordingError
    """
    from pipeline.mcap.recording import ChannelMessages, Recording
    from pipeline.mcap.reader import open_batches
    from pipeline.mcap.summary import summary_message_counts

    path = Path(path)
    stream = open_batches(path, topics=(IMU_TOPIC, *_GPS_TOPICS))
    counts = summary_message_counts(path) or {}
    imu_cid = None
    decode = _ImuDecoder(stream, path)
    cols: _ImuColumns | None = None
    parts: dict[int, list] = {}
    for batch in stream:
        if imu_cid is None:
            imu_cid = next((c.id for c in stream.channels.values() if c.topic == IMU_TOPIC), None)
        for cid, msgs in batch.messages.items():
            if cid != imu_cid:
                parts.setdefault(cid, []).append(msgs.compact())
                continue
            c = decode(cid, msgs)
            if cols is None:
                cols = _ImuColumns(counts.get(cid, 1 << 16))
            cols.add(msgs.log_time, c)
    header = Recording(str(path), stream.profile, stream.library, dict(stream.schemas), dict(stream.channels),
                       {name: md for name, md in stream.metadata_records}, list(stream.metadata_records),
                       {cid: ChannelMessages.concat(parts.get(cid, [])) for cid in stream.channels
                        if cid != imu_cid},
                       stream.report)
    if IMU_TOPIC not in header.topics or FIX_TOPIC not in header.topics:
        return engine_inputs(header, doc), header  # raises MissingChannelError
    if cols is None:
        raise MissingChannelError("fewer than 2 IMU samples", path=path, topic=IMU_TOPIC)
    return engine_inputs(header, doc, imu=cols.finish(path)), header


@dataclass
class ImuScan:
    """What the first pass saw of ``/imu/raw``: ``messages`` read, ``ordered`` (log times
    non-decreasing through the file: the IMU can then be processed as it is read) and the
    file's ``sha256`` (hex), computed from the bytes the pass read."""

    messages: int = 0
    ordered: bool = True
    t_first_ns: int | None = None
    t_last_ns: int | None = None
    sha256: str | None = None


class _ImuDecoder:
    """Decodes ``/imu/raw`` batches (bulk codec, schema from the file) into columns."""

    def __init__(self, stream, path) -> None:
        self.stream = stream
        self.path = path
        self.codec = None

    def __call__(self, cid: int, msgs) -> dict:
        from pipeline.mcap.wire import CodecError
        from pipeline.mcap.protocodec import codec_for_schema

        path = self.path
        if self.codec is None:
            ch = self.stream.channels[cid]
            sch = self.stream.schemas.get(ch.schema_id)
            if sch is None or sch.encoding != "protobuf" or ch.message_encoding != "protobuf":
                raise RecordingError("channel is not protobuf-encoded", path=path, topic=IMU_TOPIC)
            try:
                self.codec = codec_for_schema(sch.name, sch.data)
            except (KeyError, TypeError, ValueError) as e:
                raise RecordingError(f"cannot decode {sch.name}: {e}", path=path, topic=IMU_TOPIC) from e
        codec = self.codec
        try:
            c = codec.decode(msgs.data, msgs.offsets)
        except (CodecError, KeyError, TypeError, ValueError) as e:
            raise RecordingError(f"cannot decode {codec.name}: {e}", path=path, topic=IMU_TOPIC) from e
        if not isinstance(c, dict):
            raise RecordingError(f"schema {codec.name} has no bulk codec", path=path, topic=IMU_TOPIC)
        missing = [n for n in _IMU_FIELDS if n not in c]
        if missing:
            raise RecordingError(f"missing fields {', '.join(missing)}", path=path, topic=IMU_TOPIC)
        return c


def read_stream_inputs(path: str | Path, doc: dict | None = None, head_s: float | None = None):
    """First pass of a streaming run: the GPS channels and the header, the IMU only for its
    head (the first ``head_s`` seconds, default the longest alignment head
    :data:`navcore.engine.prepare.ALIGN_HEAD_S`), and whether the IMU log times are in order.

    Returns
    -------
    (EngineInputs, Recording, ImuScan)
        ``EngineInputs.imu`` holds the head only (sanitized as :func:`sanitize_imu`; its first
        sample gives ``t0_ns``). The Recording is as from :func:`read_engine_inputs`.

    Raises
    ------
    MissingChannelError, RecordingError
    """
    from navcore.engine.prepare import ALIGN_HEAD_S

    from pipeline.mcap.recording import ChannelMessages, Recording
    from pipeline.mcap.reader import ChunkCache, open_batches

    path = Path(path)
    head_ns = int(round((ALIGN_HEAD_S[-1] if head_s is None else head_s) * 1e9))
    # a short recording's chunks are kept decompressed for the second pass
    cache = ChunkCache(path)
    stream = open_batches(path, topics=(IMU_TOPIC, *_GPS_TOPICS), hash_file=True, chunk_cache=cache)
    imu_cid = None
    decode = _ImuDecoder(stream, path)
    cols: _ImuColumns | None = None
    parts: dict[int, list] = {}
    scan = ImuScan()
    t_first = None
    t_max = None
    for batch in stream:
        if imu_cid is None:
            imu_cid = next((c.id for c in stream.channels.values() if c.topic == IMU_TOPIC), None)
        for cid, msgs in batch.messages.items():
            if cid != imu_cid:
                parts.setdefault(cid, []).append(msgs.compact())
                continue
            lt = msgs.log_time
            if not len(lt):
                continue
            scan.messages += len(lt)
            if (t_max is not None and int(lt[0]) < t_max) or (len(lt) > 1 and bool((np.diff(lt) < 0).any())):
                scan.ordered = False
            t_max = int(lt.max()) if t_max is None else max(t_max, int(lt.max()))
            if t_first is None:
                t_first = int(lt[0])
            scan.t_first_ns = t_first if scan.t_first_ns is None else min(scan.t_first_ns, int(lt.min()))
            scan.t_last_ns = t_max
            if cols is None or int(lt[0]) - t_first <= head_ns:
                c = decode(cid, msgs)
                if cols is None:
                    cols = _ImuColumns(max(len(lt), 1 << 14))
                cols.add(lt, c)
    scan.sha256 = stream.sha256
    # each channel's parts are dropped as soon as they are joined (peak memory)
    header = Recording(str(path), stream.profile, stream.library, dict(stream.schemas), dict(stream.channels),
                       {name: md for name, md in stream.metadata_records}, list(stream.metadata_records),
                       {cid: ChannelMessages.concat(parts.pop(cid, [])) for cid in stream.channels
                        if cid != imu_cid},
                       stream.report, chunk_cache=cache)
    del parts
    if IMU_TOPIC not in header.topics or FIX_TOPIC not in header.topics:
        return engine_inputs(header, doc), header, scan  # raises MissingChannelError
    if cols is None:
        raise MissingChannelError("fewer than 2 IMU samples", path=path, topic=IMU_TOPIC)
    inputs = engine_inputs(header, doc, imu=cols.finish(path))
    # the second pass copies the input from the file: the GPS messages are not needed again
    header.messages_by_channel = {cid: ChannelMessages.empty() for cid in header.messages_by_channel}
    return inputs, header, scan


class _ImuFeed:
    """Second pass: the IMU messages of each copied batch, decoded, sanitized (as
    :func:`sanitize_imu`, plus samples not after the last one fed) and fed to a
    :class:`navcore.engine.engine.StreamRun`."""

    def __init__(self, run, t0_ns: int, decode, imu_cid: int | None, t_end_ns: int | None = None,
                 on_progress: Callable[[float], None] | None = None, side: "_SideRun | None" = None) -> None:
        self.run = run
        self.side = side
        self.t_end_ns = t_end_ns
        self.on_progress = on_progress
        self.t0_ns = t0_ns
        self.decode = decode
        self.imu_cid = imu_cid
        self.last_ns = t0_ns - 1
        self.dropped = 0
        self.engine_s = 0.0  # time spent in the engine (mechanization + filters)

    def finish(self) -> dict:
        """The StreamRun's last results, then those of the side run (waited for): the order
        of one StreamRun of every variant."""
        t = time.perf_counter()
        out = self.run.finish()
        if self.side is not None:
            out.update(self.side.result())
        self.engine_s += time.perf_counter() - t
        return out

    def close(self) -> None:
        """Stop the side run and the engine's threads (when the pass ends early; after
        :meth:`finish` nothing is left to stop)."""
        try:
            if self.side is not None:
                self.side.cancel()
        finally:
            self.run.close()

    def __call__(self, messages: dict) -> dict:
        msgs = messages.get(self.imu_cid)
        if msgs is None or not len(msgs):
            return {}
        c = self.decode(self.imu_cid, msgs)
        t = np.asarray(msgs.log_time, dtype=np.int64)
        d = np.column_stack([np.asarray(c[n], dtype=np.float64) for n in _IMU_FIELDS[:3]])
        v = np.column_stack([np.asarray(c[n], dtype=np.float64) for n in _IMU_FIELDS[3:6]])
        dt = np.asarray(c["dt_s"], dtype=np.float64)
        keep = t > self.last_ns
        if not keep.all():
            t, d, v, dt = t[keep], d[keep], v[keep], dt[keep]
        t, d, v, dt, n_bad = sanitize_imu(t, d, v, dt)
        self.dropped += n_bad + int(keep.size - np.count_nonzero(keep))
        if not t.shape[0]:
            return {}
        self.last_ns = int(t[-1])
        t_s = (t - self.t0_ns).astype(np.float64)
        t_s *= 1e-9
        t_e = time.perf_counter()
        out = self.run.feed(ImuData(t_s=t_s, dtheta_b=d, dv_b=v, dt_s=dt))
        self.engine_s += time.perf_counter() - t_e
        if self.on_progress is not None and self.t_end_ns is not None and self.t_end_ns > self.t0_ns:
            self.on_progress(min(1.0, (self.last_ns - self.t0_ns) / (self.t_end_ns - self.t0_ns)))
        return out


class _SideRun:
    """The variants that need the whole recording (``ekf15``, ``smoother``) computed on a
    thread of their own while the streaming pass runs the paper's variants: the thread reads
    the IMU channel once more and feeds it, decoded and sanitized as :class:`_ImuFeed` does,
    to a :class:`navcore.engine.engine.StreamRun` of those variants, whose :meth:`finish` runs them.
    The result is what one StreamRun of every variant gives (it buffers the same samples)."""

    def __init__(self, names, inputs, config, recording, path, imu_cid, workers) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self._stop = False
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="insgps-whole")
        self._future = self._pool.submit(self._work, list(names), inputs.imu, inputs.gps, config,
                                         inputs.mounting, inputs.t0_ns, recording, Path(path), imu_cid, workers)

    def _work(self, names, head, gps, config, mounting, t0_ns, recording, path, imu_cid, workers) -> dict:
        from navcore.engine.engine import StreamRun

        from pipeline.mcap.reader import open_batches

        run = StreamRun(names, head, gps, config, mounting, workers=workers)
        try:
            feed = _ImuFeed(run, t0_ns, _ImuDecoder(recording, path), imu_cid)
            cache = getattr(recording, "chunk_cache", None)
            # the chunks the first pass kept, read beside the streaming pass that takes them
            for batch in open_batches(path, topics=(IMU_TOPIC,),
                                      chunk_cache=None if cache is None else cache.peeking()):
                if self._stop:
                    return {}
                feed(batch.messages)
            return feed.finish()
        finally:
            run.close()  # the variant threads end on every path (an error, a cancel)

    def result(self) -> dict:
        try:
            return self._future.result()
        finally:
            self._pool.shutdown(wait=True)

    def cancel(self) -> None:
        self._stop = True
        self._pool.shutdown(wait=True, cancel_futures=True)
