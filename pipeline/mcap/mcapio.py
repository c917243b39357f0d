"""MCAP recordings: a bulk writer and a fast reader built on numpy and numba.

Files follow the MCAP specification (https://mcap.dev/spec): profile ``""``, zstd chunks of
about 1 MiB, chunk CRCs and the data-section CRC (DataEnd) on, message indexes, chunk
indexes, statistics, schema / channel / metadata-index records in the summary and summary
offsets. mcap's own reader (``mcap.reader.make_reader(f, validate_crcs=True)``), Foxglove and
Rerun read them.

Writing
-------
::

    from pipeline.mcap.mcapio import McapBulkWriter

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
chunk, builds every MessageIndex record in one more kernel.

Reading
-------
``read_recording(path, topics=None, start_ns=None, end_ns=None, salvage=False) -> Recording``
    Everything in memory, grouped by channel: ``recording.messages_by_channel[channel_id]`` is
    a :class:`ChannelMessages` (``log_time``, ``publish_time``, ``sequence`` arrays, the data
    bytes of all messages back to back and their ``offsets`` (N+1,)). Peak memory is about
    twice the message bytes read (per-chunk pieces, then one array per channel): for long
    recordings use :func:`iter_batches`.
``iter_batches(path, topics=None, start_ns=None, end_ns=None, salvage=False, raw_chunks=False)``
    One :class:`RecordBatch` per chunk (or per block of unchunked messages): bounded memory on
    long files. Chunks entirely outside the time window are not decompressed. With
    ``raw_chunks`` a batch read from a chunk also carries that chunk as stored
    (``batch.chunk``, a :class:`RawChunk`).

The reader scans the records sequentially (no summary needed, so a truncated file reads up to
the damage), validates chunk CRCs and the data-section CRC, decompresses zstd / lz4 / none
chunks and parses the message records of a chunk into arrays in one numba kernel. It reads
files of mcap's Python Writer too, chunked or not. The time window is ``start_ns <= log_time <
end_ns`` (as mcap's ``iter_messages``). Damage raises :class:`~pipeline.errors.RecordingError`
with the byte offset; with ``salvage=True`` the reader returns what it read before the damage
(a chunk with a bad CRC is skipped and the scan goes on) and ``recording.report`` lists the
problems.
"""

from __future__ import annotations

import contextlib
import errno
import os
import functools
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import numba as nb
import numpy as np

from pipeline.errors import ConfigError, InsgpsError, OutputError, RecordingError

try:  # ISA-L's CRC-32 (carry-less multiply): zlib.crc32's checksum at ~3x its speed
    from isal.isal_zlib import crc32 as _crc32
except ImportError:  # pragma: no cover - isal is a dependency; zlib gives the same values
    from zlib import crc32 as _crc32
from pipeline.mcap.protocodec import load_u32, load_u64, memcpy_from_address, memcpy_u8, store_u32, store_u64

MAGIC = b"\x89MCAP0\r\n"
LIBRARY = "insgps-mcapio/0.1"

# Opcodes (MCAP specification, "Records").
OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8  # opcode, length, channel, sequence, log, publish
DEFAULT_CHUNK_SIZE = 1 << 20
_WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})
"""Errors of a write that a writer's ``with`` block reports as an OutputError of the file."""
DEFAULT_ZSTD_LEVEL = 1


# ============================================================================================
# Records (small ones, built with struct)


def _str(s: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack("<I", len(b)) + b


def _bytes(b: bytes) -> bytes:
    return struct.pack("<I", len(b)) + b


def _map_str(m: Mapping[str, str]) -> bytes:
    body = b"".join(_str(str(k)) + _str(str(v)) for k, v in m.items())
    return struct.pack("<I", len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _schema_record(sid: int, name: str, encoding: str, data: bytes) -> bytes:
    return _record(OP_SCHEMA, struct.pack("<H", sid) + _str(name) + _str(encoding) + _bytes(data))


def _channel_record(cid: int, sid: int, topic: str, encoding: str, metadata: Mapping[str, str]) -> bytes:
    return _record(OP_CHANNEL, struct.pack("<HH", cid, sid) + _str(topic) + _str(encoding) + _map_str(metadata))


class _Cursor:
    """Little-endian field reader over one record body (raises on overrun)."""

    __slots__ = ("b", "p", "end")

    def __init__(self, b, p: int = 0, end: int | None = None) -> None:
        self.b = b
        self.p = p
        self.end = len(b) if end is None else end

    def take(self, n: int):
        if n < 0 or self.p + n > self.end:
            raise ValueError("field runs past the end of its record")
        v = self.b[self.p : self.p + n]
        self.p += n
        return v

    def u8(self) -> int:
        return self.take(1)[0]

    def u16(self) -> int:
        return struct.unpack("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack("<Q", self.take(8))[0]

    def string(self) -> str:
        return bytes(self.take(self.u32())).decode("utf-8")

    def blob(self) -> bytes:
        return bytes(self.take(self.u32()))

    def str_map(self) -> dict[str, str]:
        n = self.u32()
        end = self.p + n
        if end > self.end:
            raise ValueError("map runs past the end of its record")
        out = {}
        while self.p < end:
            k = self.string()
            out[k] = self.string()
        return out


@dataclass(frozen=True)
class SchemaRecord:
    """An MCAP Schema record."""

    id: int
    name: str
    encoding: str
    data: bytes = field(repr=False)


@dataclass(frozen=True)
class ChannelRecord:
    """An MCAP Channel record."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


def _parse_schema(body) -> SchemaRecord:
    c = _Cursor(body)
    return SchemaRecord(c.u16(), c.string(), c.string(), c.blob())


def _parse_channel(body) -> ChannelRecord:
    c = _Cursor(body)
    return ChannelRecord(c.u16(), c.u16(), c.string(), c.string(), c.str_map())


def _parse_metadata(body) -> tuple[str, dict[str, str]]:
    c = _Cursor(body)
    return c.string(), c.str_map()


# ============================================================================================
# numba kernels


@nb.njit(cache=True, nogil=True)
def _message_sources(counts, offsets, base_address, src, dlen):
    """Address and length of every queued message, block after block.

    Block ``j`` holds ``counts[j]`` messages whose bounds are ``counts[j] + 1`` consecutive
    entries of ``offsets`` (relative to the block's buffer at ``base_address[j]``).
    Writes ``src (N,)`` (absolute addresses) and ``dlen (N,)``.
    """
    i = 0
    q = 0
    for j in range(counts.shape[0]):
        a = base_address[j]
        for k in range(counts[j]):
            o = offsets[q + k]
            src[i] = a + o
            dlen[i] = offsets[q + k + 1] - o
            i += 1
        q += counts[j] + 1


@nb.njit(cache=True, nogil=True)
def _record_layout(order, chan, logt, dlen, rec_off, s_chan, s_log):
    """Where the message records of messages ``order[0], order[1], ...`` go, back to back:
    fills ``rec_off (N+1,)`` (record ``i`` is ``[rec_off[i], rec_off[i+1])``; a record is
    :data:`MESSAGE_HEADER` bytes + the data) and the channel and log time of every record in
    file order (``s_chan``, ``s_log``)."""
    n = order.shape[0]
    total = 0
    rec_off[0] = 0
    for i in range(n):
        j = order[i]
        total += MESSAGE_HEADER + dlen[j]
        rec_off[i + 1] = total
        s_chan[i] = chan[j]
        s_log[i] = logt[j]


@nb.njit(cache=True, nogil=True)
def _build_records(order, chan, seq, logt, pubt, src, dlen, rec_off, a, b):
    """Message records (opcode 0x05) ``a`` to ``b - 1`` of the layout of
    :func:`_record_layout`, in a new buffer (uint8, from ``rec_off[a]`` to ``rec_off[b]``).

    Record: opcode u8, length u64 (= 22 + data), channel_id u16, sequence u32, log_time u64,
    publish_time u64, data (MCAP specification, "Message"). The data of message ``j`` is read
    from address ``src[j]`` (``dlen[j]`` bytes).
    """
    base = rec_off[a]
    out = np.empty(rec_off[b] - base, np.uint8)
    for i in range(a, b):
        j = order[i]
        p = rec_off[i] - base
        ln = dlen[j]
        out[p] = 5
        store_u64(out, p + 1, np.uint64(22 + ln))
        c = chan[j]
        out[p + 9] = c & 0xFF
        out[p + 10] = (c >> 8) & 0xFF
        store_u32(out, p + 11, np.uint32(seq[j] & 0xFFFFFFFF))
        store_u64(out, p + 15, np.uint64(logt[j]))
        store_u64(out, p + 23, np.uint64(pubt[j]))
        memcpy_from_address(out, p + MESSAGE_HEADER, src[j], ln)
    return out


@nb.njit(cache=True, nogil=True)
def _message_index_records(chan, logt, rec_off, n_ids):
    """The MessageIndex records of one chunk, one per channel in ascending channel id.

    ``chan``, ``logt``, ``rec_off`` (M,): channel, log time and offset in the uncompressed
    chunk of every message record, in chunk order (kept within each index). Record: opcode
    0x07, length u64, channel_id u16, records array (u32 byte length, then (log_time u64,
    offset u64) pairs) (MCAP specification, "Message Index"). Channel ids are below
    ``n_ids``. Returns ``(buf uint8, ids (K,), record positions in buf (K,), counts (K,))``.
    """
    cnt = np.zeros(n_ids, np.int64)
    m = chan.shape[0]
    for i in range(m):
        cnt[chan[i]] += 1
    k = 0
    size = 0
    for c in range(n_ids):
        if cnt[c]:
            k += 1
            size += 15 + 16 * cnt[c]
    buf = np.empty(size, np.uint8)
    ids = np.empty(k, np.int64)
    pos = np.empty(k, np.int64)
    counts = np.empty(k, np.int64)
    fill = np.empty(n_ids, np.int64)
    p = 0
    j = 0
    for c in range(n_ids):
        mc = cnt[c]
        if mc:
            buf[p] = 7
            store_u64(buf, p + 1, np.uint64(6 + 16 * mc))
            buf[p + 9] = c & 0xFF
            buf[p + 10] = (c >> 8) & 0xFF
            store_u32(buf, p + 11, np.uint32(16 * mc))
            ids[j] = c
            pos[j] = p
            counts[j] = mc
            fill[c] = p + 15
            j += 1
            p += 15 + 16 * mc
    for i in range(m):
        c = chan[i]
        q = fill[c]
        store_u64(buf, q, np.uint64(logt[i]))
        store_u64(buf, q + 8, np.uint64(rec_off[i]))
        fill[c] = q + 16
    return buf, ids, pos, counts


@nb.njit(cache=True, nogil=True)
def _scan_messages(buf, pos, end, chan, seq, logt, pubt, doff, dlen, n):
    """Parse consecutive Message records of ``buf[pos:end]`` into the output arrays from ``n``.

    Stops at the first record that is not a message, is incomplete or is malformed. Returns
    ``(n, pos, status)``: status 0 reached ``end``, 1 incomplete record at ``pos`` (needs more
    bytes), 2 other record at ``pos``, 3 malformed message record at ``pos``.
    """
    while True:
        if pos == end:
            return n, pos, 0
        if end - pos < 9:
            return n, pos, 1
        op = buf[pos]
        ln = load_u64(buf, pos + 1)
        if ln > np.uint64(end - pos - 9):
            return n, pos, 1
        if op != 5:
            return n, pos, 2
        if ln < np.uint64(22):
            return n, pos, 3
        L = np.int64(ln)
        chan[n] = np.int64(buf[pos + 9]) | (np.int64(buf[pos + 10]) << 8)
        seq[n] = np.int64(load_u32(buf, pos + 11))
        logt[n] = np.int64(load_u64(buf, pos + 15))
        pubt[n] = np.int64(load_u64(buf, pos + 23))
        doff[n] = pos + MESSAGE_HEADER
        dlen[n] = L - 22
        n += 1
        pos += 9 + L


@nb.njit(cache=True, nogil=True)
def _gather(buf, starts, lengths, out, out_off):
    """Copy ``buf[starts[i]:starts[i]+lengths[i]]`` to ``out[out_off[i]:]`` for every ``i``."""
    for i in range(starts.shape[0]):
        memcpy_u8(out, out_off[i], buf, starts[i], lengths[i])


# ============================================================================================
# Writer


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
            ``foxglove.LocationFix``: see :class:`pipeline.mcap.protocodec.LocationFixCodec`;
            ``timestamp_ns`` defaults to ``log_time_ns``.
        """
        self._check_channel(channel_id)
        t = np.asarray(log_time_ns)
        n = t.shape[0] if t.ndim else None
        codec = self._codec(channel_id)
        cols = dict(columns)
        from pipeline.mcap.protocodec import FixedCodec, LocationFixCodec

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
        from pipeline.mcap.protocodec import messages_to_buffer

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


# ============================================================================================
# Reader


@dataclass
class ChannelMessages:
    """The messages of one channel, as arrays.

    Attributes
    ----------
    log_time, publish_time : int64 (N,)
        Nanoseconds.
    sequence : int64 (N,)
    data : uint8 (sum of lengths,)
        Serialized messages back to back.
    offsets : int64 (N+1,)
        Message ``i`` is ``data[offsets[i]:offsets[i+1]]``.
    """

    log_time: np.ndarray
    publish_time: np.ndarray
    sequence: np.ndarray
    data: np.ndarray
    offsets: np.ndarray

    def __len__(self) -> int:
        return int(self.log_time.shape[0])

    def message(self, i: int) -> bytes:
        return self.data[self.offsets[i] : self.offsets[i + 1]].tobytes()

    def compact(self) -> "ChannelMessages":
        """A copy that holds only its own bytes (the messages of a batch are views into the
        whole decompressed chunk, which they would otherwise keep alive)."""
        a, b = int(self.offsets[0]), int(self.offsets[-1])
        return ChannelMessages(self.log_time.copy(), self.publish_time.copy(), self.sequence.copy(),
                               self.data[a:b].copy(), self.offsets - a)

    @staticmethod
    def empty() -> "ChannelMessages":
        z = np.zeros(0, dtype=np.int64)
        return ChannelMessages(z, z.copy(), z.copy(), np.zeros(0, np.uint8), np.zeros(1, np.int64))

    @staticmethod
    def concat(parts: Sequence["ChannelMessages"]) -> "ChannelMessages":
        parts = [p for p in parts if len(p)]
        if not parts:
            return ChannelMessages.empty()
        if len(parts) == 1:
            return parts[0]
        sizes = np.array([int(p.offsets[-1] - p.offsets[0]) for p in parts], dtype=np.int64)
        base = np.concatenate([[0], np.cumsum(sizes)])
        offsets = np.concatenate([p.offsets[:-1] - p.offsets[0] + b for p, b in zip(parts, base[:-1])] + [base[-1:]])
        return ChannelMessages(
            np.concatenate([p.log_time for p in parts]),
            np.concatenate([p.publish_time for p in parts]),
            np.concatenate([p.sequence for p in parts]),
            np.concatenate([p.data[p.offsets[0] : p.offsets[-1]] for p in parts]),
            offsets,
        )


@dataclass
class ReadReport:
    """What a read found: complete or not, and every problem with its byte offset."""

    complete: bool = True
    problems: list[tuple[int, str]] = field(default_factory=list)
    chunks: int = 0
    chunks_skipped: int = 0
    messages: int = 0
    has_summary: bool = False
    bytes_read: int = 0


@dataclass
class RecordBatch:
    """Messages of one chunk (or one block of unchunked messages), grouped by channel.

    ``schemas`` and ``channels`` are the records known when the batch was read (shared, growing
    dicts); ``offset`` is the file offset of the chunk.
    """

    offset: int
    schemas: dict[int, SchemaRecord]
    channels: dict[int, ChannelRecord]
    messages: dict[int, ChannelMessages]
    chunk: "RawChunk | None" = None


@dataclass(frozen=True)
class RawChunk:
    """A chunk record as it is in the file, for a verbatim copy (:meth:`McapBulkWriter.copy_chunk`).

    Given as ``RecordBatch.chunk`` by readers opened with ``raw_chunks=True``; it describes
    the whole chunk whatever the topic / time filter of the read (``batch.messages`` holds the
    filtered messages). Its CRC was checked when the chunk was read (unless the read had
    ``validate_crcs=False``, or the stored CRC is 0: none).

    Attributes
    ----------
    offset : int
        File offset of the Chunk record in the source.
    message_start_time, message_end_time : int
        The chunk header's log-time range, ns.
    uncompressed_size : int
        Bytes of the decompressed records.
    uncompressed_crc : int
        CRC-32 of the decompressed records as stored (0: none).
    compression : str
        ``"zstd"``, ``"lz4"`` or ``""``.
    data : bytes
        The compressed records, as in the file.
    channel, log_time, record_offset : int64 arrays (M,)
        Every message record of the chunk in chunk order: channel id, log time (ns) and
        offset of the record in the decompressed chunk (what its message indexes hold).
    messages_only : bool
        False when the chunk also holds other records (e.g. Schema / Channel records, as
        mcap's own Writer puts there), whose ids a copy could not keep consistent.
    """

    offset: int
    message_start_time: int
    message_end_time: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    data: bytes = field(repr=False)
    channel: np.ndarray = field(repr=False)
    log_time: np.ndarray = field(repr=False)
    record_offset: np.ndarray = field(repr=False)
    messages_only: bool = True

    def channel_ids(self) -> list[int]:
        """The ids of the channels the chunk's messages are on, ascending."""
        if self.channel.shape[0] == 0:
            return []
        return np.flatnonzero(np.bincount(self.channel)).tolist()


@dataclass
class Recording:
    """A whole recording in memory (see :func:`read_recording`).

    Attributes
    ----------
    path : str
    profile, library : str
    schemas : dict[int, SchemaRecord]
    channels : dict[int, ChannelRecord]
    metadata : dict[str, dict[str, str]]
        Metadata records by name (a later record of the same name wins; all are in
        ``metadata_records``).
    metadata_records : list of (name, dict)
    messages_by_channel : dict[int, ChannelMessages]
        Every channel id of ``channels`` (empty ChannelMessages when none were read).
    report : ReadReport
    """

    path: str
    profile: str
    library: str
    schemas: dict[int, SchemaRecord]
    channels: dict[int, ChannelRecord]
    metadata: dict[str, dict[str, str]]
    metadata_records: list[tuple[str, dict[str, str]]]
    messages_by_channel: dict[int, ChannelMessages]
    report: ReadReport
    #: decompressed chunks a first pass kept for the next (:class:`ChunkCache`), or None
    chunk_cache: "ChunkCache | None" = None

    @property
    def topics(self) -> list[str]:
        return [c.topic for c in self.channels.values()]

    def channel(self, topic_or_id: str | int) -> ChannelRecord:
        """The channel of a topic (first one if several) or id; ``MissingChannelError`` if absent."""
        from pipeline.errors import MissingChannelError

        if isinstance(topic_or_id, int):
            if topic_or_id in self.channels:
                return self.channels[topic_or_id]
        else:
            for c in self.channels.values():
                if c.topic == topic_or_id:
                    return c
        raise MissingChannelError("no such channel in the recording", path=self.path, topic=str(topic_or_id))

    def schema_of(self, topic_or_id: str | int) -> SchemaRecord | None:
        return self.schemas.get(self.channel(topic_or_id).schema_id)

    def messages(self, topic_or_id: str | int) -> ChannelMessages:
        return self.messages_by_channel.get(self.channel(topic_or_id).id, ChannelMessages.empty())


class _Source:
    """Buffered sequential reader over a file with a running CRC of consumed bytes."""

    def __init__(self, f, size: int, block: int = 1 << 22, hasher=None) -> None:
        self.f = f
        self.size = size
        self.block = block
        self.hasher = hasher  # hashlib object fed every byte read, in file order
        self.buf = b""
        self.base = 0  # file offset of buf[0]
        self.pos = 0  # index in buf
        self.crc = 0
        self.crc_from = 0  # index in buf up to which crc is computed
        self.crc_on = True

    @property
    def offset(self) -> int:
        return self.base + self.pos

    def avail(self) -> int:
        return len(self.buf) - self.pos

    def fill(self, n: int) -> bool:
        """Make ``n`` bytes available from the cursor; False if the file ends first."""
        if self.avail() >= n:
            return True
        if self.crc_on:
            self.crc = _crc32(memoryview(self.buf)[self.crc_from : self.pos], self.crc)
        want = max(n - self.avail(), self.block)
        more = self.f.read(want)
        while len(more) < n - self.avail() and True:
            extra = self.f.read(n - self.avail() - len(more))
            if not extra:
                break
            more += extra
        if self.hasher is not None:
            self.hasher.update(more)
        self.buf = self.buf[self.pos :] + more
        self.base += self.pos
        self.pos = 0
        self.crc_from = 0
        return self.avail() >= n

    def crc_upto_cursor(self) -> int:
        return _crc32(memoryview(self.buf)[self.crc_from : self.pos], self.crc)


#: environment variable: the largest decompressed chunk a reader accepts, in bytes
MAX_CHUNK_ENV = "INSGPS_MAX_CHUNK_BYTES"
#: default of :func:`max_chunk_bytes`: 512 MiB. This project writes chunks of a few MB
#: (:data:`FLUSH_BYTES`); other writers' defaults are about 1-8 MB.
DEFAULT_MAX_CHUNK_BYTES = 512 << 20


def max_chunk_bytes() -> int:
    """The decompressed size above which a chunk is refused as damage (never allocated):
    ``INSGPS_MAX_CHUNK_BYTES`` if set (bytes, > 0), else :data:`DEFAULT_MAX_CHUNK_BYTES`.
    A chunk's declared size is trusted no further than this: the decompressors stop at
    the declared size, so a chunk that expands beyond it is damage too."""
    v = os.environ.get(MAX_CHUNK_ENV, "").strip()
    if v:
        try:
            n = int(v)
        except ValueError:
            raise ConfigError(f"{MAX_CHUNK_ENV}={v!r}: expected a number of bytes") from None
        if n > 0:
            return n
        raise ConfigError(f"{MAX_CHUNK_ENV}={v!r}: expected a number of bytes > 0")
    return DEFAULT_MAX_CHUNK_BYTES


def _decompress(compression: str, data, size: int):
    """The records of a chunk, at most ``size`` bytes (the declared size, already checked
    against :func:`max_chunk_bytes`): neither decompressor allocates more than that, and
    data that would expand further raises ValueError."""
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        # a frame that declares its content size is allocated at that size: check it first
        declared = zstandard.frame_content_size(data)
        if declared >= 0 and declared != size:
            raise ValueError(f"zstd frame declares {declared} bytes, the chunk {size}")
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        d = lz4.frame.LZ4FrameDecompressor()
        out = d.decompress(data, max_length=size)
        if not d.eof:
            raise ValueError(f"lz4 data expands beyond the chunk's declared {size} bytes"
                             if not d.needs_input else "lz4 frame is incomplete")
        return out
    raise ValueError(f"unsupported chunk compression {compression!r}")


class _Scanner:
    def __init__(self, path, topics, start_ns, end_ns, salvage, validate_crcs, raw_chunks=False,
                 hash_file=False, chunk_cache=None):
        self.raw_chunks = raw_chunks
        self.chunk_cache = chunk_cache
        self.hash_file = hash_file
        self.sha256: str | None = None
        self._chunk_small = False
        self.path = str(path)
        self.topics = None if topics is None else set(topics)
        self.start_ns = start_ns
        self.end_ns = end_ns
        self.salvage = salvage
        self.validate = validate_crcs
        self.schemas: dict[int, SchemaRecord] = {}
        self.channels: dict[int, ChannelRecord] = {}
        self.metadata_records: list[tuple[str, dict[str, str]]] = []
        self.profile = ""
        self.library = ""
        self.report = ReadReport()
        self.can_skip = False

    # --- errors
    def _damage(self, offset: int, reason: str, fatal: bool = True) -> None:
        """Record damage; raise unless salvaging. ``fatal`` damage ends the scan."""
        self.report.complete = False
        self.report.problems.append((offset, reason))
        if not self.salvage:
            raise RecordingError(reason, path=self.path, offset=offset)

    def _wanted_channels(self) -> np.ndarray | None:
        if self.topics is None:
            return None
        return np.array([c.id for c in self.channels.values() if c.topic in self.topics], dtype=np.int64)

    def _handle_small(self, op: int, body, offset: int, in_chunk: bool) -> None:
        try:
            if op == OP_SCHEMA:
                s = _parse_schema(body)
                if s.id != 0:
                    self.schemas.setdefault(s.id, s)
            elif op == OP_CHANNEL:
                c = _parse_channel(body)
                self.channels.setdefault(c.id, c)
            elif op == OP_METADATA and not in_chunk:
                self.metadata_records.append(_parse_metadata(body))
            elif op == OP_HEADER:
                c = _Cursor(body)
                self.profile, self.library = c.string(), c.string()
        except (ValueError, UnicodeDecodeError, struct.error) as e:
            raise _Malformed(offset, f"malformed record 0x{op:02x}: {e}") from e

    def _messages_of(self, buf: np.ndarray, pos: int, end: int, offset0: int, in_chunk: bool):
        """Scan ``buf[pos:end]`` (complete records) -> arrays; handles small records in between."""
        cap = (end - pos) // 31 + 1
        chan = np.empty(cap, np.int64)
        seq = np.empty(cap, np.int64)
        logt = np.empty(cap, np.int64)
        pubt = np.empty(cap, np.int64)
        doff = np.empty(cap, np.int64)
        dlen = np.empty(cap, np.int64)
        n = 0
        while True:
            n, pos, status = _scan_messages(buf, pos, end, chan, seq, logt, pubt, doff, dlen, n)
            if status == 0:
                break
            if status == 2:
                self._chunk_small = True
                op = int(buf[pos])
                ln = int.from_bytes(buf[pos + 1 : pos + 9].tobytes(), "little")
                body = buf[pos + 9 : pos + 9 + ln].tobytes()
                try:
                    self._handle_small(op, body, offset0, in_chunk)
                except _Malformed as e:
                    raise _Malformed(offset0, f"{e.reason} at byte {pos} of the decompressed chunk", fatal=False) from e
                pos += 9 + ln
                continue
            reason = "truncated record" if status == 1 else "malformed message record"
            raise _Malformed(offset0, f"{reason} at byte {pos} of the decompressed chunk", fatal=False)
        return chan[:n], seq[:n], logt[:n], pubt[:n], doff[:n], dlen[:n]

    def _group(self, buf: np.ndarray, arrays) -> dict[int, ChannelMessages]:
        chan, seq, logt, pubt, doff, dlen = arrays
        keep = None
        wanted = self._wanted_channels()
        if wanted is not None and chan.shape[0]:
            # a table by channel id (ids are uint16): one gather instead of np.isin's sort
            table = np.zeros(max(int(chan.max()), int(wanted.max()) if wanted.shape[0] else 0) + 1, np.bool_)
            table[wanted] = True
            keep = table[chan]
        if self.start_ns is not None:
            k = logt >= self.start_ns
            keep = k if keep is None else keep & k
        if self.end_ns is not None:
            k = logt < self.end_ns
            keep = k if keep is None else keep & k
        if keep is not None and not keep.all():
            chan, seq, logt, pubt, doff, dlen = (a[keep] for a in (chan, seq, logt, pubt, doff, dlen))
        n = chan.shape[0]
        if n == 0:
            return {}
        self.report.messages += n
        if n > 1 and (chan[1:] != chan[:-1]).any():
            order = np.argsort(chan, kind="stable")
            chan, seq, logt, pubt, doff, dlen = (a[order] for a in (chan, seq, logt, pubt, doff, dlen))
        out_off = np.zeros(n + 1, np.int64)
        np.cumsum(dlen, out=out_off[1:])
        data = np.empty(int(out_off[-1]), np.uint8)
        _gather(buf, doff, dlen, data, out_off)
        cuts = np.flatnonzero(chan[1:] != chan[:-1]) + 1
        bounds = [0, *cuts.tolist(), n]
        res = {}
        for a, b in zip(bounds[:-1], bounds[1:]):
            c = int(chan[a])
            res[c] = ChannelMessages(logt[a:b], pubt[a:b], seq[a:b], data, out_off[a : b + 1])
        return res

    def batches(self) -> Iterator[RecordBatch]:
        path = self.path
        try:
            f = open(path, "rb")
        except OSError as e:
            raise RecordingError(f"cannot open recording: {e.strerror or e}", path=path) from e
        with f:
            size = os.fstat(f.fileno()).st_size
            if self.start_ns is not None or self.end_ns is not None:
                # chunks outside the window are skipped undecoded; channel records inside them
                # (mcap's Writer puts them there) must come from the summary instead
                self.can_skip = self._read_summary_channels(f, size)
                f.seek(0)
            cache = self.chunk_cache
            if cache is not None:
                cache.begin_pass(f)
            hasher = None
            if self.hash_file:
                import hashlib

                hasher = hashlib.sha256()
            src = _Source(f, size, hasher=hasher)
            if not src.fill(8) or src.buf[:8] != MAGIC:
                raise RecordingError("not an MCAP file (bad magic)", path=path, offset=0)
            src.pos = 8
            n_problems = len(self.report.problems)
            try:
                yield from self._scan(src, size)
            except _Malformed as e:
                self._damage(e.offset, e.reason)
            self.report.bytes_read = src.offset
            if self.salvage and len(self.report.problems) > n_problems and hasher is None:
                # the linear scan stopped at a framing error: the chunks after it
                after = max(src.offset, self.report.problems[-1][0] + 1)
                yield from self._resync(f, size, after)
            if hasher is not None:
                # the bytes after the last record read (none for an intact file)
                while True:
                    rest = f.read(1 << 22)
                    if not rest:
                        break
                    hasher.update(rest)
                self.sha256 = hasher.hexdigest()

    def _resync(self, f, size: int, after: int) -> Iterator[RecordBatch]:
        """The chunks that start at or after byte ``after`` and whose CRC holds, once a
        framing error has ended the linear scan: at the offsets of the summary's chunk
        indexes when the summary is intact, else found by scanning for the next chunk
        record whose header is consistent and whose records decompress to its CRC.
        Memory: one chunk and one 4 MB window at a time."""
        offsets = None
        summary = _summary_bytes(f, size)
        if summary is not None:
            try:
                offsets = sorted(struct.unpack_from("<Q", body, 16)[0]
                                 for op, body in _summary_records(summary) if op == OP_CHUNK_INDEX)
                self._read_summary_channels(f, size)
            except (ValueError, struct.error):
                offsets = None
        if offsets is not None:
            for off in offsets:
                if off >= after:
                    batch = self._chunk_at(f, size, off)
                    if batch is not None:
                        yield batch
            return
        pos = after
        window = 1 << 22
        while pos < size - 9:
            f.seek(pos)
            block = f.read(window)
            k = block.find(bytes([OP_CHUNK]))
            if k < 0:
                pos += max(len(block) - 8, 1)
                continue
            off = pos + k
            batch = self._chunk_at(f, size, off, require_crc=True)
            if batch is None:
                pos = off + 1
                continue
            yield batch
            f.seek(off + 1)
            pos = off + 9 + int.from_bytes(f.read(8), "little")

    def _chunk_at(self, f, size: int, off: int, require_crc: bool = False) -> RecordBatch | None:
        """The chunk record at byte ``off`` if it is one and it is intact (None otherwise;
        the damage of an indexed chunk is reported)."""
        f.seek(off)
        head = f.read(9 + 8 + 8 + 8 + 4 + 4)
        if len(head) < 41 or head[0] != OP_CHUNK:
            return None
        ln = int.from_bytes(head[1:9], "little")
        usize = int.from_bytes(head[25:33], "little")
        crc = int.from_bytes(head[33:37], "little")
        slen = int.from_bytes(head[37:41], "little")
        if ln > size - off - 9 or ln < 40 + slen or slen > 64 or (require_crc and crc == 0):
            return None
        f.seek(off + 41 + slen)
        clen_b = f.read(8)
        if len(clen_b) < 8 or 32 + slen + 8 + int.from_bytes(clen_b, "little") != ln:
            return None
        if usize > max_chunk_bytes():
            if not require_crc:
                self._damage(off, f"chunk declares {usize} bytes decompressed, over the limit", fatal=False)
            return None
        f.seek(off + 9)
        body = f.read(ln)
        try:
            return self._chunk(body, off)
        except _Malformed as e:
            if not require_crc:
                self._damage(e.offset, e.reason, fatal=False)
            else:
                self.report.chunks -= 1
            return None

    def _read_summary_channels(self, f, size: int) -> bool:
        """Load Schema and Channel records from an intact summary; False if there is none."""
        summary = _summary_bytes(f, size)
        if summary is None:
            return False
        schemas, channels = {}, {}
        try:
            for op, body in _summary_records(summary):
                if op == OP_SCHEMA:
                    sch = _parse_schema(body)
                    schemas[sch.id] = sch
                elif op == OP_CHANNEL:
                    ch = _parse_channel(body)
                    channels[ch.id] = ch
        except (ValueError, UnicodeDecodeError, struct.error):
            return False
        for k, v in schemas.items():
            self.schemas.setdefault(k, v)
        for k, v in channels.items():
            self.channels.setdefault(k, v)
        return True

    def _scan(self, src: _Source, size: int) -> Iterator[RecordBatch]:
        in_summary = False
        while True:
            if not src.fill(9):
                if src.avail() == 0:
                    self._damage(src.offset, "file ends without a footer (truncated recording)")
                else:
                    self._damage(src.offset, "truncated record header")
                return
            p = src.pos
            op = src.buf[p]
            ln = int.from_bytes(src.buf[p + 1 : p + 9], "little")
            rec_off = src.offset
            if ln > size - rec_off - 9:
                self._damage(rec_off, f"record 0x{op:02x} of {ln} bytes runs past the end of the file "
                                      "(truncated recording)")
                return
            if op == OP_MESSAGE:
                # unchunked messages: scan everything complete in the buffer at once
                if not src.fill(9 + ln):
                    self._damage(rec_off, "truncated message record")
                    return
                buf = np.frombuffer(src.buf, dtype=np.uint8)
                end = len(src.buf)
                n0 = src.pos
                cap = (end - n0) // 31 + 1
                arrs = [np.empty(cap, np.int64) for _ in range(6)]
                n, pos, status = _scan_messages(buf, n0, end, *arrs, 0)
                src.pos = pos
                if status == 3:
                    self._damage(src.offset, "malformed message record")
                    return
                grouped = self._group(buf, tuple(a[:n] for a in arrs))
                if grouped:
                    yield RecordBatch(rec_off, self.schemas, self.channels, grouped)
                continue
            if not src.fill(9 + ln):
                self._damage(rec_off, "truncated record")
                return
            p = src.pos  # fill() may have moved the buffer
            body = memoryview(src.buf)[p + 9 : p + 9 + ln]
            if op == OP_DATA_END:
                crc_computed = src.crc_upto_cursor()
                src.pos = p + 9 + ln
                try:
                    crc_stored = _Cursor(body).u32()
                except ValueError:
                    crc_stored = 0
                if self.validate and src.crc_on and crc_stored != 0 and crc_stored != crc_computed:
                    self._damage(rec_off, f"data section CRC mismatch (stored {crc_stored:08x}, "
                                          f"computed {crc_computed:08x})", fatal=False)
                src.crc_on = False
                in_summary = True
                continue
            src.pos = p + 9 + ln
            if op == OP_FOOTER:
                if not src.fill(8) or src.buf[src.pos : src.pos + 8] != MAGIC:
                    self._damage(src.offset, "missing closing magic after the footer")
                self.report.has_summary = in_summary
                return
            if op == OP_CHUNK:
                try:
                    batch = self._chunk(body, rec_off)
                except _Malformed as e:
                    self._damage(e.offset, e.reason)
                    if e.fatal:
                        return
                    continue
                if batch is not None:
                    yield batch
                continue
            try:
                self._handle_small(op, body, rec_off, in_chunk=False)
            except _Malformed as e:
                self._damage(e.offset, e.reason)
                return

    def _chunk(self, body, offset: int) -> RecordBatch | None:
        c = _Cursor(body)
        try:
            t0, t1, usize, crc = c.u64(), c.u64(), c.u64(), c.u32()
            compression = c.string()
            clen = c.u64()
            comp = c.take(clen)
        except (ValueError, UnicodeDecodeError) as e:
            raise _Malformed(offset, f"malformed chunk header: {e}") from e
        self.report.chunks += 1
        if self.can_skip and ((self.start_ns is not None and t1 < self.start_ns)
                              or (self.end_ns is not None and t0 >= self.end_ns)):
            self.report.chunks_skipped += 1
            return None
        cache = self.chunk_cache
        raw = cache.take(offset, usize, crc) if cache is not None else None
        if raw is None:
            cap = max_chunk_bytes()
            if usize > cap:
                raise _Malformed(offset, f"chunk declares {usize} bytes decompressed, over the limit of "
                                         f"{cap} (raise it with {MAX_CHUNK_ENV})", fatal=False)
            try:
                raw = _decompress(compression, comp, usize)
            except Exception as e:
                raise _Malformed(offset, f"chunk does not decompress ({compression}): {e}", fatal=False) from e
            if len(raw) != usize:
                raise _Malformed(offset, f"chunk decompressed to {len(raw)} bytes, header says {usize}",
                                 fatal=False)
            if self.validate and crc != 0:
                got = _crc32(raw)
                if got != crc:
                    raise _Malformed(offset, f"chunk CRC mismatch (stored {crc:08x}, computed {got:08x})",
                                     fatal=False)
            if cache is not None:
                cache.put(offset, usize, crc, raw)
        buf = np.frombuffer(raw, dtype=np.uint8)
        self._chunk_small = False
        arrays = self._messages_of(buf, 0, buf.shape[0], offset, in_chunk=True)
        raw_chunk = None
        if self.raw_chunks:
            chan, _, logt, _, doff, _ = arrays
            raw_chunk = RawChunk(offset, t0, t1, usize, crc, compression, bytes(comp), chan, logt,
                                 doff - MESSAGE_HEADER, not self._chunk_small)
        grouped = self._group(buf, arrays)
        return RecordBatch(offset, self.schemas, self.channels, grouped, raw_chunk)


class _Malformed(Exception):
    def __init__(self, offset: int, reason: str, fatal: bool = True) -> None:
        self.offset = offset
        self.reason = reason
        self.fatal = fatal
        super().__init__(reason)


#: a recording whose chunks decompress to at most this many bytes is decompressed once by
#: a two-pass reader (:class:`ChunkCache`); a larger one twice, in bounded memory
CHUNK_CACHE_BYTES = 32 << 20


class ChunkCache:
    """Decompressed, CRC-checked chunks of one file, kept by a first pass for a second.

    It fills only when the file's summary says that all its chunks decompress to at most
    ``budget`` bytes (``summary_chunk_bytes``), so that holding them does not grow with the
    recording; otherwise (or without a summary) it stays empty and both passes decompress.
    A later pass takes each chunk out (:meth:`take`: the memory is freed as it goes) when
    the file is still the one it was filled from (size, modification time, inode: checked
    when the pass starts) and the chunk's record offset, size and CRC agree. Passes
    started with the same cache run one after the other, not at the same time; a pass with a
    :meth:`peeking` view of it may run beside one of them (it only reads what is held).
    """

    def __init__(self, path: str | Path, budget: int | None = None) -> None:
        self.path = str(path)
        budget = CHUNK_CACHE_BYTES if budget is None else budget
        total = summary_chunk_bytes(path)
        self.filling = total is not None and total <= budget
        self._chunks: dict[int, tuple[int, int, bytes]] = {}
        self._key = None
        self._passes = 0

    def _file_key(self, f) -> tuple:
        st = os.fstat(f.fileno())
        return (st.st_size, st.st_mtime_ns, st.st_ino, st.st_dev)

    def begin_pass(self, f) -> None:
        """Called by a pass when it opens the file: the second and later passes stop filling,
        and drop what was kept if the file has changed."""
        key = self._file_key(f)
        if self._passes == 0:
            self._key = key
        else:
            self.filling = False
            if key != self._key:
                self._chunks.clear()
        self._passes += 1

    def put(self, offset: int, usize: int, crc: int, raw: bytes) -> None:
        if self.filling:
            self._chunks[offset] = (usize, crc, raw)

    def take(self, offset: int, usize: int, crc: int) -> bytes | None:
        got = self._chunks.pop(offset, None)
        if got is None or got[0] != usize or got[1] != crc:
            return None
        return got[2]

    def peeking(self) -> "_PeekingChunkCache":
        """A view for a pass beside the one that takes the chunks (e.g. on another thread): it
        reads the chunks still held without taking them out, and keeps none of its own."""
        return _PeekingChunkCache(self)

    @property
    def bytes_held(self) -> int:
        return sum(v[0] for v in self._chunks.values())


class _PeekingChunkCache:
    """:meth:`ChunkCache.peeking`: the pass interface of a cache (``begin_pass``, ``take``,
    ``put``) that only reads it."""

    def __init__(self, cache: ChunkCache) -> None:
        self._cache = cache
        self._same_file = False

    def begin_pass(self, f) -> None:
        c = self._cache
        self._same_file = c._key is not None and c._file_key(f) == c._key

    def put(self, offset: int, usize: int, crc: int, raw: bytes) -> None:
        pass

    def take(self, offset: int, usize: int, crc: int) -> bytes | None:
        got = self._cache._chunks.get(offset) if self._same_file else None
        if got is None or got[0] != usize or got[1] != crc:
            return None
        return got[2]


def summary_chunk_bytes(path: str | Path) -> int | None:
    """Sum of the uncompressed sizes of the chunks listed in the file's summary (Chunk Index
    records); ``None`` without an intact summary or without chunk indexes. (MCAP
    specification, "Chunk Index": message_start_time u64, message_end_time u64,
    chunk_start_offset u64, chunk_length u64, message_index_offsets map<u16, u64>,
    message_index_length u64, compression string, compressed_size u64, uncompressed_size
    u64.)"""
    try:
        with open(path, "rb") as f:
            summary = _summary_bytes(f, f.seek(0, 2))
    except OSError:
        return None
    if summary is None:
        return None
    total = 0
    n = 0
    try:
        for op, body in _summary_records(summary):
            if op != OP_CHUNK_INDEX:
                continue
            p = 32
            (map_len,) = struct.unpack_from("<I", body, p)
            p += 4 + map_len + 8
            (clen,) = struct.unpack_from("<I", body, p)
            p += 4 + clen + 8
            (usize,) = struct.unpack_from("<Q", body, p)
            total += usize
            n += 1
    except (ValueError, struct.error):
        return None
    return total if n else None


def _summary_bytes(f, size: int) -> bytes | None:
    """The summary section of an open file, if the footer is intact and its CRC matches."""
    tail = 8 + 9 + 20
    if size < 8 + tail:
        return None
    f.seek(size - tail)
    t = f.read(tail)
    if t[-8:] != MAGIC or t[0] != OP_FOOTER:
        return None
    summary_start, _, summary_crc = struct.unpack("<QQI", t[9:29])
    if summary_start == 0 or summary_start >= size - tail:
        return None
    f.seek(summary_start)
    summary = f.read(size - tail - summary_start)
    if summary_crc != 0 and _crc32(t[:25], _crc32(summary)) != summary_crc:
        return None
    return summary


def _summary_records(summary: bytes) -> Iterator[tuple[int, bytes]]:
    p = 0
    while p + 9 <= len(summary):
        op = summary[p]
        ln = struct.unpack("<Q", summary[p + 1 : p + 9])[0]
        body = summary[p + 9 : p + 9 + ln]
        if len(body) != ln:
            raise ValueError("summary record runs past the summary")
        yield op, body
        p += 9 + ln


def summary_message_counts(path: str | Path) -> dict[int, int] | None:
    """Message count per channel id from the Statistics record of an intact summary.

    Reads only the footer and the summary (no chunk is decompressed); ``None`` when the file
    has no summary, no Statistics record, or a summary whose CRC does not match. The counts
    are the writer's claim: a reader must still cope with more or fewer messages.
    (MCAP specification, "Statistics": message_count u64, schema_count u16, channel_count
    u32, attachment_count u32, metadata_count u32, chunk_count u32, start u64, end u64,
    channel_message_counts map<u16, u64>.)
    """
    try:
        with open(path, "rb") as f:
            summary = _summary_bytes(f, f.seek(0, 2))
        if summary is None:
            return None
        for op, body in _summary_records(summary):
            if op == OP_STATISTICS:
                (map_len,) = struct.unpack("<I", body[42:46])
                entries = body[46 : 46 + map_len]
                if len(entries) != map_len or map_len % 10:
                    return None
                return {c: k for c, k in struct.iter_unpack("<HQ", entries)}
    except (OSError, ValueError, struct.error):
        return None
    return None


def iter_batches(
    path: str | Path,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    *,
    salvage: bool = False,
    validate_crcs: bool = True,
    report: ReadReport | None = None,
    raw_chunks: bool = False,
) -> Iterator[RecordBatch]:
    """Stream a recording chunk by chunk (bounded memory); see the module docstring.

    Pass a :class:`ReadReport` as ``report`` to receive the scan's findings (filled in as the
    iteration proceeds). With ``raw_chunks`` every batch read from a chunk also carries the
    chunk as stored (``batch.chunk``, a :class:`RawChunk`, for :meth:`McapBulkWriter.copy_chunk`).
    """
    sc = _Scanner(path, topics, start_ns, end_ns, salvage, validate_crcs, raw_chunks)
    if report is not None:
        sc.report = report
    yield from sc.batches()


class BatchStream:
    """One pass over a recording, chunk by chunk (see :func:`open_batches`).

    Iterating yields :class:`RecordBatch` objects (bounded memory). The records met so far
    are attributes, complete once the iteration has ended: ``schemas``, ``channels``
    (dicts by id), ``metadata_records`` (list of (name, dict)), ``profile``, ``library`` and
    ``report`` (:class:`ReadReport`).
    """

    def __init__(self, scanner: "_Scanner") -> None:
        self._sc = scanner

    def __iter__(self) -> Iterator[RecordBatch]:
        return self._sc.batches()

    @property
    def schemas(self) -> dict[int, SchemaRecord]:
        return self._sc.schemas

    @property
    def sha256(self) -> str | None:
        """Hex SHA-256 of the whole file when opened with ``hash_file`` and the pass has
        ended (None before)."""
        return self._sc.sha256

    @property
    def channels(self) -> dict[int, ChannelRecord]:
        return self._sc.channels

    @property
    def metadata_records(self) -> list[tuple[str, dict[str, str]]]:
        return self._sc.metadata_records

    @property
    def profile(self) -> str:
        return self._sc.profile

    @property
    def library(self) -> str:
        return self._sc.library

    @property
    def report(self) -> ReadReport:
        return self._sc.report


def open_batches(
    path: str | Path,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    *,
    salvage: bool = False,
    validate_crcs: bool = True,
    raw_chunks: bool = False,
    hash_file: bool = False,
    chunk_cache: "ChunkCache | None" = None,
) -> BatchStream:
    """Like :func:`iter_batches`, and the schemas, channels and metadata records of the file
    stay readable on the returned :class:`BatchStream` (for a later pass or a copy).

    ``hash_file``: the pass also computes the SHA-256 of the whole file from the bytes it
    reads (:attr:`BatchStream.sha256` once the iteration has ended), so that a caller
    needing both does not read the file twice.

    ``chunk_cache`` (a :class:`ChunkCache` of this file): the pass takes the decompressed
    chunks an earlier pass left in it instead of decompressing them again, and leaves in it
    those it decompresses while the cache is filling."""
    return BatchStream(_Scanner(path, topics, start_ns, end_ns, salvage, validate_crcs, raw_chunks, hash_file,
                                chunk_cache))


def read_recording(
    path: str | Path,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    *,
    salvage: bool = False,
    validate_crcs: bool = True,
) -> Recording:
    """Read a recording into memory, grouped by channel (see the module docstring).

    Raises
    ------
    RecordingError
        The file is missing, not MCAP, truncated or damaged (``offset`` says where), unless
        ``salvage`` is true.
    """
    sc = _Scanner(path, topics, start_ns, end_ns, salvage, validate_crcs)
    parts: dict[int, list[ChannelMessages]] = {}
    for batch in sc.batches():
        for cid, m in batch.messages.items():
            parts.setdefault(cid, []).append(m)
    msgs = {cid: ChannelMessages.concat(parts.get(cid, [])) for cid in sc.channels}
    for cid in parts:
        if cid not in msgs:  # messages on a channel without a channel record
            sc.report.complete = False
            sc.report.problems.append((-1, f"messages on unknown channel id {cid}"))
            if not salvage:
                raise RecordingError(f"messages on unknown channel id {cid}", path=path)
    metadata: dict[str, dict[str, str]] = {}
    for name, md in sc.metadata_records:
        metadata[name] = md
    return Recording(str(path), sc.profile, sc.library, dict(sc.schemas), dict(sc.channels), metadata,
                     list(sc.metadata_records), msgs, sc.report)


__all__ = [
    "McapBulkWriter",
    "read_recording",
    "iter_batches",
    "open_batches",
    "BatchStream",
    "summary_message_counts",
    "Recording",
    "RecordBatch",
    "RawChunk",
    "ChannelMessages",
    "ReadReport",
    "SchemaRecord",
    "ChannelRecord",
]
