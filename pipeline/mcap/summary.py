"""The summary section of an MCAP file read on its own: the chunk sizes and the message counts
per channel its statistics and indexes give, without scanning the data.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Iterator

try:  # ISA-L's CRC-32 (carry-less multiply): zlib.crc32's checksum at ~3x its speed
    from isal.isal_zlib import crc32 as _crc32
except ImportError:  # pragma: no cover - isal is a dependency; zlib gives the same values
    from zlib import crc32 as _crc32

from pipeline.mcap.records import MAGIC, OP_CHUNK_INDEX, OP_FOOTER, OP_STATISTICS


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


__all__ = [
    "summary_message_counts",
]
