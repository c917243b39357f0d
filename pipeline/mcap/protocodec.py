"""Bulk protobuf codecs: whole channels encoded and decoded as numpy arrays.

A channel's messages travel as one ``uint8`` buffer holding the serialized messages back to
back plus ``offsets`` (int64, shape ``(N+1,)``): message ``i`` is
``buffer[offsets[i]:offsets[i+1]]``. Columns are ``dict[str, np.ndarray]`` of shape ``(N,)``
(or ``(N, 9)`` for a covariance).

Public API
----------
``FixedCodec(descriptor)``
    For messages whose fields are all fixed-width scalars (every ``insgps.*`` schema).
    ``encode(columns) -> (buffer, offsets)`` writes every field, zero values included, in
    field-number order, so all messages have the same length and tag bytes; ``decode(buffer,
    offsets) -> columns`` views the bytes as a numpy structured dtype (tag bytes + little-endian
    values), verifies length and tag bytes of every message vectorized, and parses the messages
    that do not match (e.g. from writers that omit zero fields) one by one with the protobuf
    class.
``LocationFixCodec()``
    ``foxglove.LocationFix`` (timestamp, frame_id, latitude, longitude, altitude,
    position_covariance, position_covariance_type) in bulk; the output is byte-identical to
    ``SerializeToString()`` of the protobuf runtime (canonical: field-number order, zero-valued
    implicit-presence fields omitted, ``-0.0`` kept, packed covariance).
``MessageCodec(message_class)``
    The generic per-message Python path (``foxglove.Log``, ...): ``encode(messages)`` and
    ``decode(buffer, offsets) -> list of messages``.
``FixedCodec.from_fields(name, fields, message_class_factory)``
    The same from the fields read out of a schema's bytes, without the protobuf runtime.
``codec_for(schema_name, message_class=None)``
    The fastest codec for a schema name: FixedCodec, LocationFixCodec or MessageCodec.
``codec_for_schema(schema_name, schema_data)``
    The same for a channel of a file, with the layout read from the file's own schema record
    (:mod:`schemas.descriptor_set`): no protobuf runtime unless a MessageCodec is needed.
``encode_log(t_ns, level, message, name) -> bytes``
    One ``foxglove.Log`` message, byte-identical to ``SerializeToString()``.
``messages_to_buffer(list_of_bytes) -> (buffer, offsets)`` and ``buffer_to_messages``.

Wire format reference: Protocol Buffers encoding guide
(https://protobuf.dev/programming-guides/encoding/): tag = varint(field_number << 3 |
wire_type); wire type 0 varint, 1 64-bit little-endian, 2 length-delimited, 5 32-bit
little-endian.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from schemas.descriptor_set import fixed_layout, varint as _varint
from schemas.registry import field_specs
from pipeline.mcap.fixedcodec import FixedCodec
from pipeline.mcap.locationfix import LocationFixCodec
from pipeline.mcap.wire import CodecError, buffer_to_messages, messages_to_buffer


class MessageCodec:
    """Per-message codec through the protobuf runtime (any message type).

    ``encode(messages) -> (buffer, offsets)``; ``decode(buffer, offsets) -> list`` of message
    objects.
    """

    def __init__(self, message_class: type) -> None:
        self.message_class = message_class
        self.name = message_class.DESCRIPTOR.full_name

    def encode(self, messages: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
        for m in messages:
            if m.DESCRIPTOR.full_name != self.name:
                raise TypeError(f"expected {self.name}, got {m.DESCRIPTOR.full_name}")
        return messages_to_buffer([m.SerializeToString() for m in messages])

    def decode(self, buffer, offsets) -> list[Any]:
        cls = self.message_class
        out = []
        for i, b in enumerate(buffer_to_messages(buffer, offsets)):
            m = cls()
            try:
                m.ParseFromString(b)
            except Exception as e:
                raise CodecError(f"{self.name}: message {i} does not parse: {e}") from e
            out.append(m)
        return out


def codec_for(schema_name: str, message_class: type | None = None):
    """The fastest codec for ``schema_name``.

    ``foxglove.LocationFix`` -> :class:`LocationFixCodec`; a message whose fields are all
    fixed-width scalars -> :class:`FixedCodec`; anything else -> :class:`MessageCodec`.
    ``message_class`` is required for schemas unknown to :mod:`schemas.registry`; without it
    the registry's fields are used, and the protobuf runtime is imported only for a
    :class:`MessageCodec` (or a FixedCodec's fallback path).
    """
    if schema_name == LocationFixCodec.name:
        return LocationFixCodec()
    if message_class is None:
        from schemas.registry import get_schema

        info = get_schema(schema_name)
        if info.fixed_layout:
            return FixedCodec.from_fields(schema_name, info.fields, lambda: info.message_class)
        return MessageCodec(info.message_class)
    desc = message_class.DESCRIPTOR
    if fixed_layout(field_specs(desc)):
        return FixedCodec(desc, message_class)
    return MessageCodec(message_class)


def codec_for_schema(schema_name: str, schema_data: bytes):
    """The fastest codec for the messages of a channel whose schema record has name
    ``schema_name`` and FileDescriptorSet ``schema_data`` (encoding ``protobuf``): as
    :func:`codec_for`, with the layout read from the file's own schema
    (:func:`schemas.descriptor_set.message_fields`, no protobuf runtime). Raises ``KeyError``
    when the set does not define the message, ``ValueError`` when it does not parse."""
    from schemas.descriptor_set import message_fields

    data = bytes(schema_data)
    specs = message_fields(data, schema_name)
    if schema_name == LocationFixCodec.name:
        return LocationFixCodec()

    def build() -> type:
        from schemas.registry import message_class_from_fds

        return message_class_from_fds(data, schema_name)

    if fixed_layout(specs):
        return FixedCodec.from_fields(schema_name, specs, build)
    return MessageCodec(build())


def _len_field(tag: int, payload: bytes) -> bytes:
    return bytes((tag,)) + _varint(len(payload)) + payload


def encode_log(t_ns: int, level: int, message: str = "", name: str = "") -> bytes:
    """One ``foxglove.Log`` message (``timestamp`` from ``t_ns``, ``level``, ``message``,
    ``name``; no ``file`` / ``line``), byte-identical to protobuf's ``SerializeToString()``
    of the message with those fields set: field-number order, proto3 defaults (0, "")
    omitted, the timestamp always present (``seconds, nanos = divmod(t_ns, 10**9)``)."""
    seconds, nanos = divmod(int(t_ns), 1_000_000_000)
    ts = (b"\x08" + _varint(seconds) if seconds else b"") + (b"\x10" + _varint(nanos) if nanos else b"")
    out = [_len_field(0x0A, ts)]
    if level:
        out.append(b"\x10" + _varint(int(level)))
    if message:
        out.append(_len_field(0x1A, message.encode("utf-8")))
    if name:
        out.append(_len_field(0x22, name.encode("utf-8")))
    return b"".join(out)


__all__ = [
    "MessageCodec",
    "codec_for",
    "codec_for_schema",
    "encode_log",
]
