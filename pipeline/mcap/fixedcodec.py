"""The bulk codec of messages whose fields are all fixed-width scalars (every ``insgps.*``
schema): one numpy structured view, tag bytes checked vectorized.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numba as nb
import numpy as np

from schemas.registry import FieldSpec, field_specs
from pipeline.mcap.byteops import load_u32, load_u32_at, load_u64, load_u64_at, store_u32, store_u64
from pipeline.mcap.wire import CodecError, WIRE_I32, WIRE_I64, _as_u8, _column_count, tag_bytes


@nb.njit(cache=True, nogil=True)
def _fixed_encode(out, n, size, src, stride, width, val_off, template):
    """Write N fixed-layout messages of ``size`` bytes into ``out`` (uint8, at least
    N * size + 8 bytes), row by row: the message's template (its tag bytes, zeros between
    them; ``template`` as uint64 words, ``ceil(size / 8)`` of them, so the last word may run
    into the next message, which overwrites it, or into the 8 bytes of padding), then field
    ``j``'s value (``width[j]`` = 4 or 8 bytes) read at address ``src[j] + i * stride[j]``
    to ``val_off[j]``. The tag bytes and values cover every byte of a message. The caller
    keeps the column buffers alive (at least N values each, or stride 0)."""
    k = src.shape[0]
    w = template.shape[0]
    for i in range(n):
        base = i * size
        for b in range(w):
            store_u64(out, base + 8 * b, template[b])
        for j in range(k):
            a = src[j] + i * stride[j]
            if width[j] == 8:
                store_u64(out, base + val_off[j], load_u64_at(a))
            else:
                store_u32(out, base + val_off[j], load_u32_at(a))


@nb.njit(cache=True, nogil=True)
def _fixed_decode(buf, starts, lengths, vals, ok, tag_off, val_off, width, tags, tag_len, size):
    """Read N fixed-layout messages into ``vals (k, N)``; ``ok[i]`` False when message ``i``
    has another length or other tag bytes (left for the protobuf fallback)."""
    k = vals.shape[0]
    n = starts.shape[0]
    nb_ = buf.shape[0]
    for i in range(n):
        s = starts[i]
        if lengths[i] != size or s < 0 or s + size > nb_:
            ok[i] = False
            continue
        good = True
        for j in range(k):
            p = s + tag_off[j]
            for t in range(tag_len[j]):
                if buf[p + t] != tags[j, t]:
                    good = False
            q = s + val_off[j]
            if width[j] == 8:
                vals[j, i] = load_u64(buf, q)
            else:
                vals[j, i] = np.uint64(load_u32(buf, q))
        ok[i] = good


class FixedCodec:
    """Bulk codec for a message whose fields are all non-repeated fixed-width scalars.

    Parameters
    ----------
    descriptor : google.protobuf.descriptor.Descriptor
        The message descriptor (``SchemaInfo.descriptor``).
    message_class : type, optional
        Protobuf class for the fallback path; built from ``descriptor`` if omitted.

    Attributes
    ----------
    fields : tuple of str
        Column names in field-number order.
    column_dtype : numpy.dtype
        Structured dtype of the decoded columns (field name -> little-endian dtype).
    wire_dtype : numpy.dtype
        Packed structured dtype of one serialized message: for each field in field-number
        order a tag (``u1`` array of the varint tag's length) then the value.
    message_size : int
        Bytes per message with every field written (``wire_dtype.itemsize``).
    """

    def __init__(self, descriptor, message_class: type | None = None) -> None:
        def build() -> type:
            from google.protobuf import message_factory

            return message_factory.GetMessageClass(descriptor)

        self._layout(descriptor.full_name, field_specs(descriptor))
        self._message_class = message_class
        self._class_factory = build

    @classmethod
    def from_fields(cls, name: str, fields: Sequence[FieldSpec], message_class_factory) -> "FixedCodec":
        """The codec of message ``name`` from its fields (:class:`schemas.registry.FieldSpec`,
        as :func:`schemas.descriptor_set.message_fields` reads them), without the protobuf
        runtime; ``message_class_factory()`` gives the protobuf class when the fallback path
        first needs it."""
        self = cls.__new__(cls)
        self._layout(name, tuple(fields))
        self._message_class = None
        self._class_factory = message_class_factory
        return self

    @property
    def message_class(self) -> type:
        """The protobuf class of the fallback path (built on first use)."""
        if self._message_class is None:
            self._message_class = self._class_factory()
        return self._message_class

    def _layout(self, name: str, specs: tuple[FieldSpec, ...]) -> None:
        bad = [f.name for f in specs if f.dtype is None or f.repeated]
        if bad:
            raise TypeError(f"{name}: fields without fixed layout: {', '.join(bad)}")
        self.name = name
        self.fields = tuple(f.name for f in specs)
        self.column_dtype = np.dtype([(f.name, f.dtype) for f in specs])
        wire, tags = [], []
        for f in specs:
            wt = WIRE_I64 if f.dtype.itemsize == 8 else WIRE_I32
            t = tag_bytes(f.number, wt)
            wire.append((f"_tag_{f.name}", np.uint8, (len(t),)))
            wire.append((f.name, f.dtype))
            tags.append(t)
        self.wire_dtype = np.dtype(wire)  # packed (no alignment)
        self.message_size = self.wire_dtype.itemsize
        template = np.zeros(1, dtype=self.wire_dtype)
        for f, t in zip(specs, tags):
            template[f"_tag_{f.name}"] = np.frombuffer(t, np.uint8)
        # positions of every tag byte within a message
        tmpl_bytes = template.view(np.uint8)
        pos = []
        for f in specs:
            off = self.wire_dtype.fields[f"_tag_{f.name}"][1]
            pos.extend(range(off, off + self.wire_dtype.fields[f"_tag_{f.name}"][0].itemsize))
        # the template as whole words for the encoder (a word store per 8 bytes instead of a
        # store per tag byte: 2.1x faster on insgps.NavState)
        words = np.zeros(-(-self.message_size // 8) * 8, np.uint8)
        words[: self.message_size] = tmpl_bytes
        self._template_words = words.view(np.uint64).copy()
        # kernel tables: per field tag offset, value offset, width, tag bytes
        k = len(specs)
        self._k_tag_off = np.array([self.wire_dtype.fields[f"_tag_{f.name}"][1] for f in specs], np.int64)
        self._k_val_off = np.array([self.wire_dtype.fields[f.name][1] for f in specs], np.int64)
        self._k_width = np.array([f.dtype.itemsize for f in specs], np.int64)
        self._k_tag_len = np.array([len(t) for t in tags], np.int64)
        self._k_tags = np.zeros((k, max(len(t) for t in tags)), np.uint8)
        for j, t in enumerate(tags):
            self._k_tags[j, : len(t)] = np.frombuffer(t, np.uint8)
        self._dtypes = tuple(f.dtype for f in specs)
        if len(pos) + int(self._k_width.sum()) != self.message_size or not set(self._k_width.tolist()) <= {4, 8}:
            raise TypeError(f"{name}: unexpected fixed layout")  # (the encoder's premise)

    @staticmethod
    def _from_bits(bits: np.ndarray, dt: np.dtype) -> np.ndarray:
        if dt.itemsize == 8:
            return bits.view(dt)
        return bits.astype(np.uint32).view(dt)

    def encode(self, columns: Mapping[str, Any], n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Serialize ``N`` messages from columns.

        Parameters
        ----------
        columns : mapping of str to array_like
            One entry per field (shape ``(N,)`` or a scalar broadcast to ``N``); values are cast
            to the field's dtype (``float64``, ``uint32``, ``int64``, ...) with numpy's
            ``astype`` (a float given for an integer field is truncated: pass integers). A
            missing field or an unknown column raises ``KeyError``.
        n : int, optional
            Number of messages when every column is a scalar.

        Returns
        -------
        buffer : numpy.ndarray of uint8, shape (N * message_size,)
            Field-number order, every field written, equal to ``SerializeToString()`` of a
            message whose fields are all non-zero.
        offsets : numpy.ndarray of int64, shape (N + 1,)
        """
        missing = [f for f in self.fields if f not in columns]
        if missing:
            raise KeyError(f"{self.name}: missing columns {', '.join(missing)}")
        extra = [k for k in columns if k not in self.column_dtype.names]
        if extra:
            raise KeyError(f"{self.name}: unknown columns {', '.join(extra)}")
        if n is None:
            n = _column_count(columns)
        # each column cast to its field's dtype (numpy's ``astype``; a scalar stays 0-d and is
        # read with stride 0), then one kernel writes the messages row by row (tag bytes and
        # values; ~2x the numpy field-by-field assignment into the packed layout, which
        # passes over the whole buffer once per field)
        cols = []
        for name, dt in zip(self.fields, self._dtypes):
            v = np.asarray(columns[name])
            if v.ndim > 1:
                raise ValueError(f"{self.name}.{name}: expected shape (N,), got {v.shape}")
            if v.ndim == 1 and v.shape[0] != n:
                raise ValueError(f"{self.name}.{name}: expected {n} values, got {v.shape[0]}")
            cols.append(v.astype(dt, copy=False))
        src = np.array([c.ctypes.data for c in cols], dtype=np.int64)
        stride = np.array([c.strides[0] if c.ndim else 0 for c in cols], dtype=np.int64)
        padded = np.empty(n * self.message_size + 8, dtype=np.uint8)  # (the template's last word)
        _fixed_encode(padded, n, self.message_size, src, stride, self._k_width, self._k_val_off,
                      self._template_words)
        buffer = padded[: n * self.message_size]
        del cols  # (alive until here: the kernel read them by address)
        offsets = np.arange(n + 1, dtype=np.int64) * self.message_size
        return buffer, offsets

    def decode(self, buffer, offsets) -> dict[str, np.ndarray]:
        """Decode ``N`` messages into columns (contiguous arrays of shape ``(N,)``).

        Messages of the expected length whose tag bytes all match are read at the offsets of
        :attr:`wire_dtype`; any other message is parsed with the protobuf class (absent fields
        take the proto3 default 0, unknown fields are ignored). Raises :class:`CodecError` if
        such a message does not parse.
        """
        buf = np.ascontiguousarray(_as_u8(buffer))
        offsets = np.ascontiguousarray(offsets, dtype=np.int64)
        n = offsets.shape[0] - 1
        if n <= 0:
            return {f: np.zeros(0, dtype=self.column_dtype[f]) for f in self.fields}
        starts = offsets[:-1]
        lengths = np.diff(offsets)
        if (lengths < 0).any() or offsets[0] < 0 or offsets[-1] > buf.shape[0]:
            raise CodecError(f"{self.name}: offsets outside the buffer")
        vals = np.zeros((len(self.fields), n), dtype=np.uint64)
        ok = np.empty(n, dtype=np.bool_)
        _fixed_decode(buf, starts, lengths, vals, ok, self._k_tag_off, self._k_val_off, self._k_width,
                      self._k_tags, self._k_tag_len, self.message_size)
        out = {f: self._from_bits(vals[j], dt) for j, (f, dt) in enumerate(zip(self.fields, self._dtypes))}
        if not ok.all():
            cls = self.message_class
            for i in np.flatnonzero(~ok).tolist():
                m = cls()
                try:
                    m.ParseFromString(buf[int(offsets[i]) : int(offsets[i + 1])].tobytes())
                except Exception as e:  # protobuf's DecodeError
                    raise CodecError(f"{self.name}: message {i} does not parse: {e}") from e
                for f in self.fields:
                    out[f][i] = getattr(m, f)
        return out


__all__ = [
    "FixedCodec",
]
