"""What the bulk protobuf codecs share: the wire types, the codec error, tag bytes, a
channel's messages as one buffer plus offsets.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from schemas.descriptor_set import varint as _varint


WIRE_VARINT, WIRE_I64, WIRE_LEN, WIRE_I32 = 0, 1, 2, 5
class CodecError(ValueError):
    """A buffer cannot be decoded as the codec's message type."""


def tag_bytes(number: int, wire_type: int) -> bytes:
    """The tag of a field: ``varint(number << 3 | wire_type)``."""
    return _varint((number << 3) | wire_type)


def messages_to_buffer(messages: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate serialized messages into ``(buffer uint8 (sum,), offsets int64 (N+1,))``."""
    lengths = np.fromiter((len(m) for m in messages), dtype=np.int64, count=len(messages))
    offsets = np.zeros(len(messages) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    buffer = np.frombuffer(b"".join(messages), dtype=np.uint8)
    return buffer, offsets


def buffer_to_messages(buffer: np.ndarray, offsets: np.ndarray) -> list[bytes]:
    """Split ``buffer`` at ``offsets`` into a list of ``bytes``."""
    raw = np.asarray(buffer, dtype=np.uint8).tobytes()
    o = np.asarray(offsets, dtype=np.int64).tolist()
    return [raw[o[i] : o[i + 1]] for i in range(len(o) - 1)]


def _as_u8(buffer) -> np.ndarray:
    if isinstance(buffer, np.ndarray):
        return buffer.view(np.uint8).reshape(-1) if buffer.dtype != np.uint8 else buffer.reshape(-1)
    return np.frombuffer(buffer, dtype=np.uint8)


def _column_count(columns: Mapping[str, Any]) -> int:
    n = None
    for v in columns.values():
        a = np.asarray(v)
        if a.ndim >= 1:
            if n is not None and a.shape[0] != n:
                raise ValueError(f"columns have different lengths ({n} and {a.shape[0]})")
            n = a.shape[0]
    if n is None:
        raise ValueError("at least one column must be an array (N,)")
    return n


__all__ = [
    "CodecError",
    "messages_to_buffer",
    "buffer_to_messages",
    "tag_bytes",
]
