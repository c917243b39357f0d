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
from pathlib import Path
from typing import TYPE_CHECKING, Iterable, Iterator

from pipeline.errors import RecordingError
from pipeline.mcap.recording import ChannelMessages, Recording
from pipeline.mcap.scanner import _Scanner
from pipeline.mcap.summary import summary_chunk_bytes

if TYPE_CHECKING:
    from pipeline.mcap.recording import ReadReport, RecordBatch
    from pipeline.mcap.records import ChannelRecord, SchemaRecord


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
]
