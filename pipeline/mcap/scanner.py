"""The sequential scan of an MCAP file: records framed and checked, chunks decompressed (their
size capped) and their message records parsed into arrays, damage reported or salvaged past.
"""

from __future__ import annotations

import os
import struct
from typing import TYPE_CHECKING, Iterator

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
    _Cursor,
    _parse_channel,
    _parse_metadata,
    _parse_schema,
)
from pipeline.mcap.recording import ChannelMessages, RawChunk, ReadReport, RecordBatch
from pipeline.mcap.summary import _summary_bytes, _summary_records

if TYPE_CHECKING:
    from pipeline.mcap.records import ChannelRecord, SchemaRecord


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
