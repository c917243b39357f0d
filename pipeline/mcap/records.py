"""MCAP records: opcodes, the small records (built with struct) and their parsers.

Files follow the MCAP specification (https://mcap.dev/spec): profile ``""``, zstd chunks of
about 1 MiB, chunk CRCs and the data-section CRC (DataEnd) on, message indexes, chunk
indexes, statistics, schema / channel / metadata-index records in the summary and summary
offsets. mcap's own reader (``mcap.reader.make_reader(f, validate_crcs=True)``), Foxglove and
Rerun read them.
"""

from __future__ import annotations

import errno
import struct
from dataclasses import dataclass, field
from typing import Mapping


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


__all__ = [
    "SchemaRecord",
    "ChannelRecord",
]
