"""MCAP recordings read fast (numpy + numba).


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

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Iterable, Iterator, Sequence

import numpy as np
try:  # ISA-L's CRC-32 (carry-less multiply): zlib.crc32's checksum at ~3x its speed
    from isal.isal_zlib import crc32 as _crc32
except ImportError:  # pragma: no cover - isal is a dependency; zlib gives the same values
    from zlib import crc32 as _crc32

from pipeline.errors import ConfigError, RecordingError
from pipeline.mcap.kernels import _gather, _scan_messages
from pipeline.mcap.records import (
    MAGIC,
    MESSAGE_HEADER,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_METADATA,
    OP_SCHEMA,
    OP_STATISTICS,
    _Cursor,
    _parse_channel,
    _parse_metadata,
    _parse_schema,
)


if TYPE_CHECKING:
    from pipeline.mcap.records import ChannelRecord, SchemaRecord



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
]
