"""MCAP recordings written in bulk (numpy + numba).

Files follow the MCAP specification (https://mcap.dev/spec): profile ``""``, zstd chunks of
about 1 MiB, chunk CRCs and the data-section CRC (DataEnd) on, message indexes, chunk
indexes, statistics, schema / channel / metadata-index records in the summary and summary
offsets. mcap's own reader (``mcap.reader.make_reader(f, validate_crcs=True)``), Foxglove and
Rerun read them.


Writing
-------
::

    from pipeline.mcap.writer import McapBulkWriter

    with McapBulkWriter("run.mcap") as w:          # temp file, renamed on success only
        imu = w.add_channel("/imu/raw", "insgps.ImuIncrements", metadata={"frame_id": "imu"})
        fix = w.add_channel("/gps/fix", "foxglove.LocationFix")
        log = w.add_channel("/nav/events", "foxglove.Log")
        w.write(imu, t_ns, {"dtheta_x_rad": ..., ...})   # columns, bulk codec (t_ns column
                                                         # defaults to the log time)
        w.write(fix, t_fix_ns, {"latitude": ..., "longitude": ..., "altitude": ...,
                                "position_covariance": cov_Nx9, "position_covariance_type": 2,
                                "frame_id": "gps"})      # timestamp_ns defaults to log time
        w.write_messages(log, t_ev_ns, [pb_message, ...])           # generic protobuf
        w.write_encoded(ch, log_time_ns, buffer, offsets)            # already-serialized
        w.add_metadata("provenance", {"version": "0.1.0"})

Messages given to ``write*`` are buffered and written at :meth:`McapBulkWriter.flush` (or at
close): all pending messages of all channels are merged by log time (stable: equal times keep
the order of the calls) and cut into chunks, so a file written in time order is time-ordered.
For long recordings call ``flush()`` after each time window to bound memory.

``register_schema(name)`` returns a schema id (idempotent; the registry in
:mod:`schemas.registry` supplies the data of known names, ``data=`` any other);
``add_channel(topic, schema_name)`` registers the schema as needed and returns a channel id.
``copy_channel(recording, topic)`` copies a channel of a :class:`Recording` (schema and channel
records, then every message with the same data bytes, log/publish times and sequence);
``copy_messages(channel_id, channel_messages)`` does the same for one batch of an
:func:`iter_batches` stream. ``copy_chunk(batch)`` writes the chunk a batch of
``iter_batches(..., raw_chunks=True)`` was read from as it is (compressed bytes, CRC, time
range; new message and chunk indexes): no decoding, re-encoding or compression; its
channels must be registered under the same ids (``copy_channel_record(schema, channel,
same_id=True)``).

Each flush builds the Message records of all queued messages in one numba kernel that
reads the callers' buffers in place (no concatenation), cuts them into chunks and, per
chunk, builds every MessageIndex record in one more kernel (:mod:`pipeline.mcap.kernels`).
"""

from __future__ import annotations

import contextlib
import functools
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np
try:  # ISA-L's CRC-32 (carry-less multiply): zlib.crc32's checksum at ~3x its speed
    from isal.isal_zlib import crc32 as _crc32
except ImportError:  # pragma: no cover - isal is a dependency; zlib gives the same values
    from zlib import crc32 as _crc32

from pipeline.errors import InsgpsError, OutputError
from pipeline.mcap.kernels import _build_records, _message_index_records, _message_sources, _record_layout
from pipeline.mcap.records import (
    ChannelRecord,
    DEFAULT_CHUNK_SIZE,
    DEFAULT_ZSTD_LEVEL,
    LIBRARY,
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_METADATA,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    OP_SUMMARY_OFFSET,
    SchemaRecord,
    _WRITE_ERRNOS,
    _channel_record,
    _map_str,
    _record,
    _schema_record,
    _str,
)


if TYPE_CHECKING:
    from pipeline.mcap.recording import ChannelMessages, RawChunk, RecordBatch, Recording



@dataclass
class _Pending:
    channel: int
    log_time: np.ndarray
    publish_time: np.ndarray
    sequence: np.ndarray
    data: np.ndarray
    offsets: np.ndarray


_INDEX_OFFSET = np.dtype([("c", "<u2"), ("o", "<u8")])  # ChunkIndex message_index_offsets entry


def _i64(a, n: int, what: str) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim == 0:
        a = np.broadcast_to(a, (n,))
    if a.shape != (n,):
        raise ValueError(f"{what}: expected shape ({n},), got {a.shape}")
    if a.dtype.kind not in "iu":
        raise TypeError(f"{what}: integer nanoseconds expected, got dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.int64)


class McapBulkWriter:
    """Bulk MCAP writer (see the module docstring for the API and an example).

    Parameters
    ----------
    path : str or Path
        Output file.
    atomic : bool
        Write to a temporary file beside ``path`` and rename it on successful close; on an
        exception inside the ``with`` block nothing appears under ``path``.
    compression : {"zstd", "lz4", ""}
        Chunk compression.
    chunk_size : int
        Target uncompressed chunk size in bytes (a chunk closes after the message that
        crosses it).
    zstd_level : int
        zstd compression level.
    lz4_level : int
        LZ4 frame compression level: 0 the default fast mode, negative values LZ4's "fast
        acceleration" (faster, larger), positive ones LZ4 HC.
    profile, library : str
        Header fields.
    threads : int
        Threads building, checksumming and compressing the chunks of a :meth:`flush` side
        by side; with 2 or more, one more thread writes them to the file as they are ready,
        while the caller goes on. The chunks are written in order, so the file does not
        depend on it. (All variants of a 1 h recording, 2 CPUs, against the caller's thread
        building and writing every chunk, 10 rounds alternated: warm pairwise 0.952, the
        write phase 0.749, the first call unchanged, 0.999.)
    """

    def __init__(
        self,
        path: str | Path,
        *,
        atomic: bool = True,
        compression: str = "zstd",
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        zstd_level: int = DEFAULT_ZSTD_LEVEL,
        lz4_level: int = 0,
        profile: str = "",
        library: str = LIBRARY,
        threads: int = 1,
    ) -> None:
        if compression not in ("zstd", "lz4", ""):
            raise ValueError(f"compression must be 'zstd', 'lz4' or '', not {compression!r}")
        self.path = Path(path)
        self._compression = compression
        self._chunk_size = int(chunk_size)
        if compression == "zstd":
            import zstandard

            self._compress = zstandard.ZstdCompressor(level=zstd_level).compress
            # a ZstdCompressor must not be used by two threads at once: one per thread
            self._zstd_level = zstd_level
        elif compression == "lz4":
            import lz4.frame

            # independent 64 KiB blocks (LZ4 frame descriptor flag "block independence"): on
            # the 88 MB of one hour's navigation chunks, level -4, 0.084 vs 0.104 s to
            # compress (median of 9, alternated) and 54.3 vs 55.0 % of the size; the same
            # speed to decompress. Every LZ4 frame decoder reads both.
            self._compress = functools.partial(lz4.frame.compress, compression_level=int(lz4_level),
                                               block_linked=False)
        else:
            self._compress = None
        self._stack = contextlib.ExitStack()
        try:
            if atomic:
                from pipeline.mcap.atomic import atomic_output

                self._f = self._stack.enter_context(atomic_output(self.path))
            else:
                self._f = self._stack.enter_context(open(self.path, "wb"))
        except OSError as e:
            raise OutputError(f"cannot open output: {e.strerror or e}", path=self.path) from e
        self._pos = 0
        self._crc = 0
        self._closed = False
        self._schemas: dict[int, SchemaRecord] = {}
        self._schema_ids: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[int, ChannelRecord] = {}
        self._codecs: dict[int, Any] = {}
        self._next_seq: dict[int, int] = {}
        self._pending: list[_Pending] = []
        self._pending_bytes = 0
        self._n_ids = 1  # 1 + the largest channel id registered
        self._threads = max(int(threads), 1)
        self._pool = None
        # threaded: the writes of the last flush's chunks (compressing on the pool) and of
        # chunks copied after them, queued in order on the writer thread (:meth:`_later`);
        # the next flush, and any other record (``_emit``), waits for them first, so the
        # file is the same as when written at once
        self._inflight: list = []
        self._writer = None
        self._write_error: BaseException | None = None
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._message_count = 0
        self._channel_counts: dict[int, int] = {}
        self._t_min: int | None = None
        self._t_max: int | None = None
        self._chunk_count = 0
        self._metadata_count = 0
        self._emit(MAGIC)
        self._emit(_record(OP_HEADER, _str(profile) + _str(library)))

    # ---- low level
    def _emit(self, b) -> None:
        if self._inflight:
            self._drain()
        self._emit_raw(b)

    def _emit_raw(self, b) -> None:
        self._f.write(b)
        self._crc = _crc32(b, self._crc)
        self._pos += len(b)

    # ---- registration
    def register_schema(self, name: str, data: bytes | None = None, encoding: str = "protobuf") -> int:
        """Register a schema and return its id (same name, encoding and data -> same id).

        ``data`` defaults to the registry's FileDescriptorSet for ``name``.
        """
        if data is None:
            from schemas.registry import get_schema

            data = get_schema(name).schema_data
        key = (name, encoding, bytes(data))
        sid = self._schema_ids.get(key)
        if sid is not None:
            return sid
        sid = len(self._schemas) + 1
        if sid > 0xFFFF:
            raise OutputError("too many schemas", path=self.path)
        rec = SchemaRecord(sid, name, encoding, bytes(data))
        self._schemas[sid] = rec
        self._schema_ids[key] = sid
        self._emit(_schema_record(sid, name, encoding, rec.data))
        return sid

    def add_channel(
        self,
        topic: str,
        schema_name: str | None = None,
        *,
        schema_id: int | None = None,
        message_encoding: str = "protobuf",
        metadata: Mapping[str, str] | None = None,
        channel_id: int | None = None,
    ) -> int:
        """Register a channel and return its id.

        Give ``schema_name`` (registered as needed) or a ``schema_id`` from
        :meth:`register_schema`. ``metadata`` values are converted to ``str``; for the
        standard topics of ``schemas.registry.TOPIC_METADATA`` (``/gps/fix``, ``/nav/fix``:
        altitude is ellipsoidal WGS84 height) its keys are added where the caller gave none.
        ``channel_id`` asks for that id (0..65535, ``ValueError`` if taken); by default the id
        is 1 + the largest id registered so far (1, 2, 3, ...).
        """
        if schema_id is None:
            if schema_name is None:
                raise ValueError("add_channel needs schema_name or schema_id")
            schema_id = self.register_schema(schema_name)
        elif schema_id not in self._schemas and schema_id != 0:
            raise ValueError(f"unknown schema id {schema_id}")
        for ch in self._channels.values():
            if ch.topic == topic:
                raise ValueError(f"topic {topic!r} already has channel {ch.id}")
        if channel_id is None:
            cid = self._n_ids
            if cid > 0xFFFF:
                raise OutputError("too many channels", path=self.path)
        else:
            cid = int(channel_id)
            if not 0 <= cid <= 0xFFFF:
                raise ValueError(f"channel id {cid} outside 0..65535")
            if cid in self._channels:
                raise ValueError(f"channel id {cid} already registered ({self._channels[cid].topic!r})")
        md = {str(k): str(v) for k, v in (metadata or {}).items()}
        if schema_name is not None:
            from schemas.registry import TOPIC_METADATA

            for k, v in TOPIC_METADATA.get(topic, {}).items():
                md.setdefault(k, v)
        self._channels[cid] = ChannelRecord(cid, schema_id, topic, message_encoding, md)
        self._next_seq[cid] = 0
        self._channel_counts[cid] = 0
        self._n_ids = max(self._n_ids, cid + 1)
        self._emit(_channel_record(cid, schema_id, topic, message_encoding, md))
        return cid

    def _codec(self, channel_id: int):
        c = self._codecs.get(channel_id)
        if c is None:
            from pipeline.mcap.protocodec import codec_for_schema

            ch = self._channels[channel_id]
            sch = self._schemas[ch.schema_id]
            c = self._codecs[channel_id] = codec_for_schema(sch.name, sch.data)
        return c

    def _check_channel(self, channel_id: int) -> None:
        if self._closed:
            raise OutputError("writer is closed", path=self.path)
        if channel_id not in self._channels:
            raise ValueError(f"unknown channel id {channel_id}")

    # ---- messages
    def write(self, channel_id: int, log_time_ns, columns: Mapping[str, Any], *,
              publish_time_ns=None, sequence=None) -> None:
        """Encode columns with the channel's bulk codec and queue the messages.

        Parameters
        ----------
        channel_id : int
        log_time_ns : int64 array (N,)
            Log time of each message (the sample's time, ns since the epoch).
        columns : mapping of str to array
            Fixed-layout schemas: one column per field; ``t_ns`` defaults to ``log_time_ns``.
            ``foxglove.LocationFix``: see :class:`pipeline.mcap.locationfix.LocationFixCodec`;
            ``timestamp_ns`` defaults to ``log_time_ns``.
        """
        self._check_channel(channel_id)
        t = np.asarray(log_time_ns)
        n = t.shape[0] if t.ndim else None
        codec = self._codec(channel_id)
        cols = dict(columns)
        from pipeline.mcap.fixedcodec import FixedCodec
        from pipeline.mcap.locationfix import LocationFixCodec

        if isinstance(codec, FixedCodec):
            if "t_ns" in codec.fields and "t_ns" not in cols:
                cols["t_ns"] = t
        elif isinstance(codec, LocationFixCodec):
            cols.setdefault("timestamp_ns", t)
        else:
            raise TypeError(
                f"channel {self._channels[channel_id].topic}: schema {codec.name} has no bulk codec; "
                "use write_messages"
            )
        buf, off = codec.encode(cols, n=n)
        # the codec's buffer is contiguous uint8 with non-decreasing offsets inside it: not
        # checked again (write_encoded checks what callers pass)
        self.write_encoded(channel_id, t, buf, off, publish_time_ns=publish_time_ns, sequence=sequence,
                           _own_buffer=True)

    def write_messages(self, channel_id: int, log_time_ns, messages: Sequence[Any], *,
                       publish_time_ns=None, sequence=None) -> None:
        """Queue protobuf message objects (serialized with ``SerializeToString``)."""
        self._check_channel(channel_id)
        from pipeline.mcap.wire import messages_to_buffer

        buf, off = messages_to_buffer([m.SerializeToString() for m in messages])
        self.write_encoded(channel_id, log_time_ns, buf, off, publish_time_ns=publish_time_ns, sequence=sequence)

    def write_encoded(self, channel_id: int, log_time_ns, data, offsets, *,
                      publish_time_ns=None, sequence=None, _own_buffer: bool = False) -> None:
        """Queue already-serialized messages.

        Parameters
        ----------
        channel_id : int
        log_time_ns : int64 array (N,)
        data : uint8 array or bytes
            The messages back to back.
        offsets : int64 array (N+1,)
            Message ``i`` is ``data[offsets[i]:offsets[i+1]]``.
        publish_time_ns : int64 array (N,), optional
            Defaults to ``log_time_ns``.
        sequence : array (N,) of uint32, optional
            Defaults to a per-channel counter 0, 1, 2, ... continuing across calls.
        """
        self._check_channel(channel_id)
        offsets = np.ascontiguousarray(offsets, dtype=np.int64)
        n = offsets.shape[0] - 1
        if n < 0:
            raise ValueError("offsets must have N+1 entries")
        t = _i64(log_time_ns, n, "log_time_ns")
        if (t < 0).any():
            raise ValueError("log times must be >= 0 (MCAP timestamps are unsigned)")
        pub = t if publish_time_ns is None else _i64(publish_time_ns, n, "publish_time_ns")
        if sequence is None:
            s0 = self._next_seq[channel_id]
            seq = (np.arange(s0, s0 + n, dtype=np.int64)) & 0xFFFFFFFF
            self._next_seq[channel_id] = (s0 + n) & 0xFFFFFFFF
        else:
            seq = _i64(sequence, n, "sequence")
        if not _own_buffer:
            data = data if isinstance(data, np.ndarray) else np.frombuffer(data, dtype=np.uint8)
            data = np.ascontiguousarray(data.reshape(-1).view(np.uint8))
            if n and (offsets[0] < 0 or offsets[-1] > data.shape[0] or (np.diff(offsets) < 0).any()):
                raise ValueError("offsets outside the data buffer")
        if n == 0:
            return
        self._pending.append(_Pending(channel_id, t, pub, seq, data, offsets))
        self._pending_bytes += int(offsets[-1] - offsets[0])

    def copy_messages(self, channel_id: int, messages: "ChannelMessages") -> None:
        """Queue messages read by this module unchanged (data, log/publish time, sequence)."""
        self.write_encoded(channel_id, messages.log_time, messages.data, messages.offsets,
                           publish_time_ns=messages.publish_time, sequence=messages.sequence)

    def copy_channel_record(self, schema: SchemaRecord | None, channel: ChannelRecord, *,
                            same_id: bool = False) -> int:
        """Register a schema + channel identical to records read from another file.

        ``same_id`` registers the channel under its id in the source (``ValueError`` if this
        writer already has it), as :meth:`copy_chunk` requires.
        """
        sid = 0 if schema is None else self.register_schema(schema.name, schema.data, schema.encoding)
        return self.add_channel(channel.topic, schema_id=sid, message_encoding=channel.message_encoding,
                                metadata=channel.metadata, channel_id=channel.id if same_id else None)

    def copy_chunk(self, batch: "RecordBatch", *, after_queued: bool = True) -> None:
        """Write the chunk ``batch`` was read from unchanged (its compressed bytes, compression,
        uncompressed size and CRC, time range), with new message indexes and chunk index.

        ``batch`` comes from :func:`iter_batches` / :func:`open_batches` with
        ``raw_chunks=True``. Every channel the chunk references must be registered here under
        the same id with the same topic, encoding, metadata and schema (see
        ``copy_channel_record(..., same_id=True)``), and the chunk must hold only message
        records; otherwise ``ValueError`` (copy ``batch.messages`` with :meth:`copy_messages`
        instead; :meth:`chunk_copy_problem` tells beforehand). The chunk's messages keep their
        sequence numbers (the channel's automatic counter does not advance).

        ``after_queued``: queued messages are written first, so the file holds the chunks in
        call order. With ``False`` they stay queued (they go into the chunks of a later
        :meth:`flush`): the copy goes after the chunks already flushed, without waiting for
        those still compressing on the threads.
        """
        if self._closed:
            raise OutputError("writer is closed", path=self.path)
        problem = self.chunk_copy_problem(batch)
        if problem is not None:
            raise ValueError(problem)
        ch = batch.chunk
        if ch.channel.shape[0] == 0:
            return
        if after_queued:
            self.flush()
        if self._inflight:
            self._later(functools.partial(self._write_raw_chunk, ch))
            return
        self._write_raw_chunk(ch)

    def chunk_copy_problem(self, batch: "RecordBatch") -> str | None:
        """Why :meth:`copy_chunk` cannot copy ``batch``'s chunk (a one-line reason), or None."""
        ch = batch.chunk
        if ch is None:
            return ("the batch carries no raw chunk (read it with raw_chunks=True; unchunked messages "
                    "have none)")
        if not ch.messages_only:
            return f"chunk at offset {ch.offset} holds records other than messages"
        for c in ch.channel_ids():
            src = batch.channels.get(c)
            mine = self._channels.get(c)
            if src is None or mine is None:
                return (f"chunk at offset {ch.offset}: channel id {c} is not registered "
                        f"{'in the source' if src is None else 'in this writer'}")
            s_sch, m_sch = batch.schemas.get(src.schema_id), self._schemas.get(mine.schema_id)
            same_schema = ((s_sch is None and m_sch is None) or
                           (s_sch is not None and m_sch is not None and (s_sch.name, s_sch.encoding, s_sch.data)
                            == (m_sch.name, m_sch.encoding, m_sch.data)))
            if ((src.topic, src.message_encoding, src.metadata) != (mine.topic, mine.message_encoding, mine.metadata)
                    or not same_schema):
                return (f"chunk at offset {ch.offset}: channel id {c} is {src.topic!r} in the source, "
                        f"{mine.topic!r} (or another schema/encoding/metadata) here")
        return None

    def _write_raw_chunk(self, ch: "RawChunk") -> None:
        self._write_chunk(ch.message_start_time, ch.message_end_time, ch.uncompressed_size, ch.uncompressed_crc,
                          ch.compression, ch.data, ch.channel, ch.log_time, ch.record_offset)

    def copy_channel(self, recording: "Recording", topic_or_id: str | int, *, topic: str | None = None) -> int:
        """Copy one channel of ``recording`` (records and all messages); return the new id.

        ``topic`` renames the channel (default: the same topic).
        """
        ch = recording.channel(topic_or_id)
        sch = recording.schemas.get(ch.schema_id)
        if topic is not None:
            ch = ChannelRecord(ch.id, ch.schema_id, topic, ch.message_encoding, ch.metadata)
        cid = self.copy_channel_record(sch, ch)
        msgs = recording.messages_by_channel.get(recording.channel(topic_or_id).id)
        if msgs is not None and len(msgs):
            self.copy_messages(cid, msgs)
        return cid

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a Metadata record (values converted to ``str``), indexed in the summary."""
        if self._closed:
            raise OutputError("writer is closed", path=self.path)
        rec = _record(OP_METADATA, _str(name) + _map_str({str(k): str(v) for k, v in data.items()}))
        self._drain()  # (its offset is where the chunks in flight end)
        start = self._pos
        self._emit(rec)
        self._metadata_indexes.append(
            _record(OP_METADATA_INDEX, struct.pack("<QQ", start, len(rec)) + _str(name))
        )
        self._metadata_count += 1

    def channel_topic(self, channel_id: int) -> str:
        """The topic of a registered channel."""
        return self._channels[channel_id].topic

    @property
    def pending_bytes(self) -> int:
        """Serialized bytes queued and not yet flushed (to decide when to :meth:`flush`)."""
        return self._pending_bytes

    # ---- chunks
    def flush(self) -> None:
        """Merge all queued messages by log time (stable) and write them as chunks."""
        if not self._pending:
            return
        pend, self._pending = self._pending, []
        self._pending_bytes = 0
        counts = np.array([p.log_time.shape[0] for p in pend], dtype=np.int64)
        n = int(counts.sum())
        chan = np.repeat(np.array([p.channel for p in pend], dtype=np.int64), counts)
        if len(pend) == 1:
            p0 = pend[0]
            logt, pubt, seq, offs = p0.log_time, p0.publish_time, p0.sequence, p0.offsets
        else:
            logt = np.concatenate([p.log_time for p in pend])
            pubt = np.concatenate([p.publish_time for p in pend])
            seq = np.concatenate([p.sequence for p in pend])
            offs = np.concatenate([p.offsets for p in pend])
        # the message data stays in the callers' buffers: the record kernel reads it by address
        base = np.array([p.data.ctypes.data for p in pend], dtype=np.int64)
        src = np.empty(n, np.int64)
        dlen = np.empty(n, np.int64)
        _message_sources(counts, offs, base, src, dlen)
        if n > 1 and (logt[1:] < logt[:-1]).any():
            order = np.argsort(logt, kind="stable")
        else:
            order = np.arange(n, dtype=np.int64)
        rec_off = np.empty(n + 1, np.int64)
        s_chan = np.empty(n, np.int64)
        s_log = np.empty(n, np.int64)
        _record_layout(order, chan, logt, dlen, rec_off, s_chan, s_log)
        # chunk boundaries: a chunk closes after the record that crosses k * chunk_size
        cs = self._chunk_size
        rec_end = rec_off[1:]
        spans = []
        a = 0
        start_bytes = 0
        while a < n:
            i = int(np.searchsorted(rec_end, start_bytes + cs, side="left"))
            b = min(max(i + 1, a + 1), n)
            spans.append((a, b, int(rec_off[a]), int(rec_off[b])))
            start_bytes = spans[-1][3]
            a = b
        records = (order, chan, seq, logt, pubt, src, dlen, rec_off)
        if self._threads < 2 or len(spans) < 2:
            # chunk by chunk: each chunk's records are built, checksummed, compressed and
            # written while they are in the CPU's cache (``pend`` keeps the buffers that
            # ``src`` points into alive until then)
            self._drain()
            self._write_spans(spans, (self._pack(_build_records(*records, a, b)) for a, b, _r0, _r1 in spans),
                              s_chan, s_log, rec_off)
            return
        # threaded: each chunk's records are built, checksummed and compressed on the pool
        # (the jobs keep the queued buffers alive: ``pend``), and written by the writer
        # thread as they are ready, while the caller goes on (queuing the next messages); at
        # most one flush's chunks are in flight (memory), so the previous one's are waited
        # for first
        futures = self._submit_packs([(pend, records, a, b) for a, b, _r0, _r1 in spans])
        del pend, records, src
        self._drain()
        self._later(lambda: self._write_spans(spans, [f.result() for f in futures], s_chan, s_log, rec_off))

    def _later(self, write: Callable[[], None]) -> None:
        """Queue ``write`` (it writes records) on the writer thread, after the writes queued
        before it. The thread (one, so the order is kept) spends its time in the file's
        ``write`` calls, which release the interpreter lock, and in the checksums; a write
        that fails skips the ones after it, and :meth:`_drain` raises its error."""
        if self._writer is None:
            from concurrent.futures import ThreadPoolExecutor

            self._writer = ThreadPoolExecutor(1, thread_name_prefix="insgps-write")
            self._stack.callback(self._stop_writer)  # (runs before the file is closed)
        self._inflight.append(self._writer.submit(self._run_write, write))

    def _run_write(self, write: Callable[[], None]) -> None:
        if self._write_error is not None:
            return
        try:
            write()
        except BaseException as e:  # noqa: BLE001 - raised in the caller's thread by _drain
            self._write_error = e

    def _stop_writer(self) -> None:
        """End the writer thread; the writes still queued are skipped (abort, error)."""
        if self._write_error is None and self._inflight:
            self._write_error = InsgpsError("aborted")
        self._inflight = []
        self._writer.shutdown(wait=True, cancel_futures=True)

    def _drain(self) -> None:
        """Wait for the writes queued on the writer thread (the chunks of the flushes still
        compressing, in order); raise the error of one that failed."""
        while self._inflight:
            self._inflight.pop(0).result()
        if self._write_error is not None:
            e, self._write_error = self._write_error, InsgpsError("an earlier write failed")
            raise e

    def _write_spans(self, spans, packed, s_chan, s_log, rec_off) -> None:
        for (a, b, r0, r1), (crc, comp) in zip(spans, packed):
            self._write_chunk(int(s_log[a:b].min()), int(s_log[a:b].max()), r1 - r0, crc,
                              self._compression, comp, s_chan[a:b], s_log[a:b], rec_off[a:b] - r0)

    def _pack(self, raw, compress=None):
        compress = compress or self._compress
        return _crc32(raw), (compress(raw) if compress is not None else raw)

    def _pack_threaded(self, job):
        _pend, records, a, b = job
        raw = _build_records(*records, a, b)
        compress = self._compress
        if self._compression == "zstd":
            local = self._local
            compress = getattr(local, "compress", None)
            if compress is None:
                import zstandard

                compress = local.compress = zstandard.ZstdCompressor(level=self._zstd_level).compress
        return self._pack(raw, compress)

    def _submit_packs(self, jobs: list) -> list:
        """Futures of ``(crc, compressed)`` of every chunk (``(pend, records, a, b)``: its
        records ``a`` to ``b - 1``, built by :func:`_build_records`), computed on
        :attr:`_threads` threads (the record kernel and the lz4 / zstd compressors release
        the GIL; ISA-L's CRC holds it, briefly)."""
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor

            import threading

            self._local = threading.local()
            self._pool = ThreadPoolExecutor(self._threads, thread_name_prefix="insgps-chunk")
            self._stack.callback(self._pool.shutdown)
        return [self._pool.submit(self._pack_threaded, j) for j in jobs]

    def _write_chunk(self, t0: int, t1: int, usize: int, crc: int, compression: str, comp,
                     chan: np.ndarray, logt: np.ndarray, rec_off: np.ndarray) -> None:
        """Emit a Chunk record holding ``comp``, its message indexes and its chunk index entry.

        ``chan``, ``logt``, ``rec_off``: channel, log time and offset in the uncompressed
        chunk of every message record of the chunk, in chunk order.
        """
        comp_len = len(comp) if not isinstance(comp, np.ndarray) else comp.shape[0]
        body_head = struct.pack("<QQQI", t0, t1, usize, crc) + _str(compression) + struct.pack("<Q", comp_len)
        chunk_start = self._pos
        self._emit_raw(struct.pack("<BQ", OP_CHUNK, len(body_head) + comp_len) + body_head)
        self._emit_raw(comp)
        chunk_len = self._pos - chunk_start
        # message indexes, one per channel in the chunk, entries (log_time, offset in chunk)
        buf, ids, pos, counts = _message_index_records(chan, logt, rec_off, self._n_ids)
        mi_start = self._pos
        self._emit_raw(buf)
        offs = np.empty(ids.shape[0], dtype=_INDEX_OFFSET)
        offs["c"] = ids
        offs["o"] = pos + mi_start
        offs = offs.tobytes()
        self._chunk_indexes.append(
            _record(
                OP_CHUNK_INDEX,
                struct.pack("<QQQQ", t0, t1, chunk_start, chunk_len)
                + struct.pack("<I", len(offs)) + offs
                + struct.pack("<Q", buf.shape[0])
                + _str(compression)
                + struct.pack("<QQ", comp_len, usize),
            )
        )
        self._chunk_count += 1
        self._message_count += int(chan.shape[0])
        cc = self._channel_counts
        for c, k in zip(ids.tolist(), counts.tolist()):
            cc[c] = cc.get(c, 0) + k
        lo, hi = int(logt.min()), int(logt.max())
        self._t_min = lo if self._t_min is None else min(self._t_min, lo)
        self._t_max = hi if self._t_max is None else max(self._t_max, hi)

    # ---- finish
    def close(self) -> None:
        """Flush, write DataEnd, the summary and the footer, and (atomic) rename into place."""
        if self._closed:
            return
        try:
            self.flush()
            self._drain()  # (the data section's CRC covers the chunks in flight)
            self._emit(_record(OP_DATA_END, struct.pack("<I", self._crc)))
            summary_start = self._pos
            groups: list[tuple[int, bytes]] = []
            groups.append((OP_SCHEMA, b"".join(_schema_record(s.id, s.name, s.encoding, s.data)
                                                for s in self._schemas.values())))
            groups.append((OP_CHANNEL, b"".join(_channel_record(c.id, c.schema_id, c.topic, c.message_encoding,
                                                                 c.metadata) for c in self._channels.values())))
            counts = b"".join(struct.pack("<HQ", c, k) for c, k in self._channel_counts.items())
            stats = _record(
                OP_STATISTICS,
                struct.pack("<QHIIII", self._message_count, len(self._schemas), len(self._channels), 0,
                            self._metadata_count, self._chunk_count)
                + struct.pack("<QQ", self._t_min or 0, self._t_max or 0)
                + struct.pack("<I", len(counts)) + counts,
            )
            groups.append((OP_STATISTICS, stats))
            groups.append((OP_CHUNK_INDEX, b"".join(self._chunk_indexes)))
            groups.append((OP_METADATA_INDEX, b"".join(self._metadata_indexes)))
            summary = bytearray()
            offsets = bytearray()
            for op, body in groups:
                if not body:
                    continue
                offsets += _record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, summary_start + len(summary), len(body)))
                summary += body
            summary_offset_start = summary_start + len(summary)
            summary += offsets
            footer_head = struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_offset_start)
            summary_crc = _crc32(footer_head, _crc32(summary))
            self._emit(bytes(summary))
            self._emit(footer_head + struct.pack("<I", summary_crc))
            self._emit(MAGIC)
        except BaseException as e:
            self._closed = True
            self._stack.__exit__(type(e), e, e.__traceback__)
            raise
        self._closed = True
        self._stack.close()

    def abort(self) -> None:
        """Discard the output (atomic mode: nothing appears under ``path``)."""
        if self._closed:
            return
        self._closed = True
        err = InsgpsError("aborted")
        with contextlib.suppress(InsgpsError):
            self._stack.__exit__(InsgpsError, err, None)

    def __enter__(self) -> "McapBulkWriter":
        return self

    def __exit__(self, et, ev, tb) -> None:
        if et is None:
            self.close()
        elif isinstance(ev, OSError) and ev.errno in _WRITE_ERRNOS and not self._closed:
            # a write failed (e.g. disk full): discarded like an abort, and the output's
            # context raises it as an OutputError naming the file
            self._closed = True
            self._stack.__exit__(et, ev, tb)
        else:
            self.abort()


__all__ = [
    "McapBulkWriter",
]
