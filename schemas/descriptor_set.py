"""Reading ``google.protobuf.FileDescriptorSet`` bytes without the protobuf runtime.

The bulk codecs (:mod:`pipeline.mcap.protocodec`) need of a schema only its top-level fields
(name, number, type, repeated), and the writer needs the schema's bytes. Both are read here
straight from the wire format, so that processing a recording never imports
``google.protobuf`` (0.03-0.04 s of every command's start on this project's machines, with
the 13 message classes it would build); the runtime is imported only where a message class
is really used (the per-message fallback of a message that is not laid out canonically, and
schemas with strings or nested messages other than ``foxglove.LocationFix``).

Wire format (https://protobuf.dev/programming-guides/encoding/): a message is a sequence of
``tag = varint(field_number << 3 | wire_type)`` followed by a varint (wire type 0), 8 bytes
(1), a varint length and that many bytes (2) or 4 bytes (5). The messages read, from
``google/protobuf/descriptor.proto``:

- ``FileDescriptorSet``: ``file`` = 1 (``FileDescriptorProto``, repeated);
- ``FileDescriptorProto``: ``name`` = 1, ``package`` = 2, ``dependency`` = 3 (repeated
  string), ``message_type`` = 4 (``DescriptorProto``, repeated);
- ``DescriptorProto``: ``name`` = 1, ``field`` = 2 (``FieldDescriptorProto``, repeated),
  ``nested_type`` = 3 (``DescriptorProto``, repeated);
- ``FieldDescriptorProto``: ``name`` = 1, ``number`` = 3, ``label`` = 4 (3 = repeated),
  ``type`` = 5 (the ``TYPE_*`` numbers below).

Anything else is skipped, as a protobuf parser skips unknown fields. Malformed bytes raise
``ValueError``; a message name the set does not define raises ``KeyError`` (as
:func:`schemas.registry.message_class_from_fds` does).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

# FieldDescriptorProto.Type (google/protobuf/descriptor.proto)
TYPE_DOUBLE, TYPE_FLOAT, TYPE_INT64, TYPE_UINT64, TYPE_INT32, TYPE_FIXED64, TYPE_FIXED32 = 1, 2, 3, 4, 5, 6, 7
TYPE_BOOL, TYPE_STRING, TYPE_GROUP, TYPE_MESSAGE, TYPE_BYTES, TYPE_UINT32, TYPE_ENUM = 8, 9, 10, 11, 12, 13, 14
TYPE_SFIXED32, TYPE_SFIXED64, TYPE_SINT32, TYPE_SINT64 = 15, 16, 17, 18
LABEL_REPEATED = 3

# Little-endian numpy dtypes of the fixed-width protobuf scalar types (protobuf encoding
# guide, "Non-varint numbers": fixed64/sfixed64/double wire type 1, fixed32/sfixed32/float 5).
FIXED_WIDTH_DTYPES = {
    TYPE_DOUBLE: np.dtype("<f8"),
    TYPE_FIXED64: np.dtype("<u8"),
    TYPE_SFIXED64: np.dtype("<i8"),
    TYPE_FLOAT: np.dtype("<f4"),
    TYPE_FIXED32: np.dtype("<u4"),
    TYPE_SFIXED32: np.dtype("<i4"),
}


@dataclass(frozen=True)
class FieldSpec:
    """One field of a message: name, protobuf field number and type, numpy dtype.

    ``dtype`` is the little-endian numpy dtype for fixed-width scalars, ``None`` otherwise.
    """

    name: str
    number: int
    type: int  # FieldDescriptorProto.Type: TYPE_DOUBLE, ...
    repeated: bool
    dtype: np.dtype | None


def fixed_layout(fields) -> bool:
    """True when a message has fields and all of them are non-repeated fixed-width scalars:
    what the bulk codec :class:`pipeline.mcap.fixedcodec.FixedCodec` handles."""
    return bool(fields) and all(f.dtype is not None and not f.repeated for f in fields)


@dataclass(frozen=True)
class FileEntry:
    """One ``FileDescriptorProto`` of a set: its name, package, imports, the full names of
    the messages it defines (nested ones included) with their fields, and its bytes."""

    name: str
    package: str
    dependencies: tuple[str, ...]
    messages: dict  # full name -> tuple of FieldSpec in field-number order
    raw: bytes


def _varint(buf: bytes, pos: int, end: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if pos >= end:
            raise ValueError("truncated varint")
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, pos
        shift += 7
        if shift > 63:
            raise ValueError("varint longer than 10 bytes")


def _fields(buf: bytes, start: int = 0, end: int | None = None):
    """``(field_number, wire_type, value)`` of each field of one message in ``buf[start:end]``:
    an int for wire types 0, 1 and 5, a ``(start, end)`` span for wire type 2."""
    pos = start
    end = len(buf) if end is None else end
    while pos < end:
        tag, pos = _varint(buf, pos, end)
        number, wire = tag >> 3, tag & 7
        if number == 0:
            raise ValueError("field number 0")
        if wire == 0:
            value, pos = _varint(buf, pos, end)
        elif wire == 1:
            if pos + 8 > end:
                raise ValueError("truncated 64-bit field")
            value = int.from_bytes(buf[pos : pos + 8], "little")
            pos += 8
        elif wire == 2:
            n, pos = _varint(buf, pos, end)
            if pos + n > end:
                raise ValueError("length-delimited field past the end of its message")
            value = (pos, pos + n)
            pos += n
        elif wire == 5:
            if pos + 4 > end:
                raise ValueError("truncated 32-bit field")
            value = int.from_bytes(buf[pos : pos + 4], "little")
            pos += 4
        else:
            raise ValueError(f"unsupported wire type {wire}")
        yield number, wire, value


def _text(buf: bytes, span: tuple[int, int]) -> str:
    try:
        return bytes(buf[span[0] : span[1]]).decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"a name is not UTF-8: {e}") from None


def _field(buf: bytes, span: tuple[int, int]) -> FieldSpec:
    name, number, label, ftype = "", 0, 1, 0
    for num, wire, v in _fields(buf, *span):
        if num == 1 and wire == 2:
            name = _text(buf, v)
        elif num == 3 and wire == 0:
            number = v
        elif num == 4 and wire == 0:
            label = v
        elif num == 5 and wire == 0:
            ftype = v
    return FieldSpec(name, number, ftype, label == LABEL_REPEATED, FIXED_WIDTH_DTYPES.get(ftype))


def _messages(buf: bytes, span: tuple[int, int], scope: str, out: dict) -> None:
    name, fields, nested = "", [], []
    for num, wire, v in _fields(buf, *span):
        if num == 1 and wire == 2:
            name = _text(buf, v)
        elif num == 2 and wire == 2:
            fields.append(_field(buf, v))
        elif num == 3 and wire == 2:
            nested.append(v)
    full = f"{scope}.{name}" if scope else name
    out[full] = tuple(sorted(fields, key=lambda f: f.number))
    for s in nested:
        _messages(buf, s, full, out)


def _file(buf: bytes, span: tuple[int, int]) -> FileEntry:
    name, package, deps, spans = "", "", [], []
    for num, wire, v in _fields(buf, *span):
        if num == 1 and wire == 2:
            name = _text(buf, v)
        elif num == 2 and wire == 2:
            package = _text(buf, v)
        elif num == 3 and wire == 2:
            deps.append(_text(buf, v))
        elif num == 4 and wire == 2:
            spans.append(v)
    messages: dict = {}
    for s in spans:
        _messages(buf, s, package, messages)
    return FileEntry(name, package, tuple(deps), messages, bytes(buf[span[0] : span[1]]))


@functools.lru_cache(maxsize=64)
def parse_file_descriptor_set(data: bytes) -> tuple[FileEntry, ...]:
    """The files of FileDescriptorSet ``data``, in the set's order."""
    data = bytes(data)
    return tuple(_file(data, v) for num, wire, v in _fields(data) if num == 1 and wire == 2)


def message_fields(data: bytes, full_name: str) -> tuple[FieldSpec, ...]:
    """The top-level fields of message ``full_name`` (``"insgps.NavState"``) defined in
    FileDescriptorSet ``data``, in field-number order."""
    for f in parse_file_descriptor_set(bytes(data)):
        fields = f.messages.get(full_name)
        if fields is not None:
            return fields
    raise KeyError(f"message {full_name!r} is not defined in the schema's descriptor set")


def varint(value: int) -> bytes:
    """Protobuf base-128 varint of ``value`` (encoding guide, "Base 128 Varints"); a negative
    value (``int32`` / ``int64``) as its 64-bit two's complement, ten bytes."""
    value &= (1 << 64) - 1
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _entry(raw: bytes) -> bytes:
    """``raw`` as field 1 of a FileDescriptorSet (tag 0x0a, varint length)."""
    return b"\x0a" + varint(len(raw)) + raw


def file_set_for(data: bytes, full_name: str) -> bytes:
    """The FileDescriptorSet of the file in ``data`` that defines message ``full_name``,
    preceded by its transitive imports (depth first, each once): the MCAP schema data of that
    message as Foxglove's tooling builds it (MCAP well-known schema encodings, ``protobuf``).
    The files' bytes are copied as they are in ``data``."""
    files = parse_file_descriptor_set(bytes(data))
    by_name = {f.name: f for f in files}
    top = next((f for f in files if full_name in f.messages), None)
    if top is None:
        raise KeyError(f"message {full_name!r} is not defined in the descriptor set")
    out: list[bytes] = []
    seen = {top.name}

    def add(f: FileEntry) -> None:
        for dep in f.dependencies:
            if dep not in seen:
                seen.add(dep)
                if dep not in by_name:
                    raise KeyError(f"{f.name} imports {dep}, which the descriptor set does not hold")
                add(by_name[dep])
        out.append(_entry(f.raw))

    add(top)
    return b"".join(out)


def file_set(entries) -> bytes:
    """A FileDescriptorSet of the given files (:class:`FileEntry`), in that order."""
    return b"".join(_entry(f.raw) for f in entries)
