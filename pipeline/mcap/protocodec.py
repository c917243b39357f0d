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

from typing import Any, Mapping, Sequence

import numba as nb
import numpy as np

import sys

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

from schemas.descriptor_set import fixed_layout, varint as _varint
from schemas.registry import FIXED_WIDTH_DTYPES, FieldSpec, field_specs

WIRE_VARINT, WIRE_I64, WIRE_LEN, WIRE_I32 = 0, 1, 2, 5

if sys.byteorder != "little":  # the unaligned loads/stores below are native-endian
    raise ImportError("pipeline.mcap.protocodec requires a little-endian machine")


# --------------------------------------------------------------------------------------------
# Byte helpers for numba kernels (also used by pipeline.mcap.writer): unaligned native (= little-
# endian) loads and stores and memcpy on uint8 arrays, emitted as LLVM instructions so that
# the calling kernels stay cacheable. Offsets are byte offsets; no bounds checks.


def _byte_ptr(context, builder, arrty, arr, off, width):
    a = context.make_array(arrty)(context, builder, arr)
    p = builder.gep(a.data, [off])
    return builder.bitcast(p, context.get_value_type(types.uint64 if width == 8 else types.uint32).as_pointer())


@intrinsic
def load_u64(typingctx, arr, off):
    """``uint64`` from ``arr[off:off+8]`` (uint8 array, unaligned, little-endian)."""
    sig = types.uint64(arr, types.int64)

    def codegen(context, builder, signature, args):
        ptr = _byte_ptr(context, builder, signature.args[0], args[0], args[1], 8)
        return builder.load(ptr, align=1)

    return sig, codegen


@intrinsic
def load_u32(typingctx, arr, off):
    """``uint32`` from ``arr[off:off+4]`` (unaligned, little-endian)."""
    sig = types.uint32(arr, types.int64)

    def codegen(context, builder, signature, args):
        ptr = _byte_ptr(context, builder, signature.args[0], args[0], args[1], 4)
        return builder.load(ptr, align=1)

    return sig, codegen


@intrinsic
def store_u64(typingctx, arr, off, val):
    """Store ``val`` as 8 little-endian bytes at ``arr[off]`` (unaligned)."""
    sig = types.void(arr, types.int64, types.uint64)

    def codegen(context, builder, signature, args):
        ptr = _byte_ptr(context, builder, signature.args[0], args[0], args[1], 8)
        builder.store(args[2], ptr, align=1)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def store_u32(typingctx, arr, off, val):
    """Store ``val`` as 4 little-endian bytes at ``arr[off]`` (unaligned)."""
    sig = types.void(arr, types.int64, types.uint32)

    def codegen(context, builder, signature, args):
        ptr = _byte_ptr(context, builder, signature.args[0], args[0], args[1], 4)
        builder.store(args[2], ptr, align=1)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def memcpy_u8(typingctx, dst, dst_off, src, src_off, n):
    """``dst[dst_off:dst_off+n] = src[src_off:src_off+n]`` (uint8 arrays, non-overlapping)."""
    sig = types.void(dst, types.int64, src, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        d, doff, s, soff, cnt = args
        da = context.make_array(signature.args[0])(context, builder, d)
        sa = context.make_array(signature.args[2])(context, builder, s)
        cgutils.raw_memcpy(builder, builder.gep(da.data, [doff]), builder.gep(sa.data, [soff]), cnt, 1)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def memcpy_from_address(typingctx, dst, dst_off, src_address, n):
    """``dst[dst_off:dst_off+n] = `` the ``n`` bytes at memory address ``src_address``.

    For kernels that gather from many separate numpy buffers without concatenating them
    first: pass ``buffer.ctypes.data`` (+ a byte offset) as an int64; the caller keeps the
    buffers alive and contiguous for the duration of the call. No bounds checks.
    """
    sig = types.void(dst, types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        d, doff, addr, cnt = args
        da = context.make_array(signature.args[0])(context, builder, d)
        src = builder.inttoptr(addr, ir.IntType(8).as_pointer())
        cgutils.raw_memcpy(builder, builder.gep(da.data, [doff]), src, cnt, 1)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def load_u64_at(typingctx, addr):
    """``uint64`` from the 8 bytes at memory address ``addr`` (int64; unaligned)."""
    sig = types.uint64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.load(builder.inttoptr(args[0], ir.IntType(64).as_pointer()), align=1)

    return sig, codegen


@intrinsic
def load_u32_at(typingctx, addr):
    """``uint32`` from the 4 bytes at memory address ``addr`` (int64; unaligned)."""
    sig = types.uint32(types.int64)

    def codegen(context, builder, signature, args):
        return builder.load(builder.inttoptr(args[0], ir.IntType(32).as_pointer()), align=1)

    return sig, codegen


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


# --------------------------------------------------------------------------------------------
# Fixed layout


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


# --------------------------------------------------------------------------------------------
# foxglove.LocationFix

# Field numbers of foxglove.LocationFix (foxglove-schemas-protobuf, LocationFix.proto).
_LF_LAT, _LF_LON, _LF_ALT, _LF_COV, _LF_COVTYPE, _LF_TS, _LF_FRAME = 1, 2, 3, 4, 5, 6, 7


@nb.njit(cache=True, inline="always")
def _put_varint(out, p, v):
    """Write ``v`` (uint64) as a varint at ``out[p]``; return the new position."""
    while v >= 0x80:
        out[p] = (v & 0x7F) | 0x80
        v >>= 7
        p += 1
    out[p] = v
    return p + 1


@nb.njit(cache=True, inline="always")
def _varint_len(v):
    n = 1
    while v >= 0x80:
        v >>= 7
        n += 1
    return n


@nb.njit(cache=True, inline="always")
def _put_f64(out, p, bits):
    for k in range(8):
        out[p + k] = (bits >> np.uint64(8 * k)) & np.uint64(0xFF)
    return p + 8


@nb.njit(cache=True, nogil=True)
def _location_fix_sizes(sec, nanos, lat_bits, lon_bits, alt_bits, has_cov, covtype, frame_len):
    n = sec.shape[0]
    sizes = np.empty(n, dtype=np.int64)
    for i in range(n):
        s = 0
        if lat_bits[i] != 0:
            s += 9
        if lon_bits[i] != 0:
            s += 9
        if alt_bits[i] != 0:
            s += 9
        if has_cov:
            s += 2 + 72
        if covtype[i] != 0:
            s += 1 + _varint_len(np.uint64(covtype[i]))
        ts = 0
        if sec[i] != 0:
            ts += 1 + _varint_len(np.uint64(sec[i]))
        if nanos[i] != 0:
            ts += 1 + _varint_len(np.uint64(nanos[i]))
        s += 1 + _varint_len(np.uint64(ts)) + ts
        fl = frame_len[i]
        if fl != 0:
            s += 1 + _varint_len(np.uint64(fl)) + fl
        sizes[i] = s
    return sizes


@nb.njit(cache=True, nogil=True)
def _location_fix_encode(out, offsets, sec, nanos, lat_bits, lon_bits, alt_bits, has_cov, cov_bits,
                         covtype, frame_blob, frame_off):
    n = sec.shape[0]
    for i in range(n):
        p = offsets[i]
        if lat_bits[i] != 0:
            out[p] = 0x09
            p = _put_f64(out, p + 1, lat_bits[i])
        if lon_bits[i] != 0:
            out[p] = 0x11
            p = _put_f64(out, p + 1, lon_bits[i])
        if alt_bits[i] != 0:
            out[p] = 0x19
            p = _put_f64(out, p + 1, alt_bits[i])
        if has_cov:
            out[p] = 0x22
            out[p + 1] = 72
            p += 2
            for k in range(9):
                p = _put_f64(out, p, cov_bits[i, k])
        if covtype[i] != 0:
            out[p] = 0x28
            p = _put_varint(out, p + 1, np.uint64(covtype[i]))
        ts = 0
        if sec[i] != 0:
            ts += 1 + _varint_len(np.uint64(sec[i]))
        if nanos[i] != 0:
            ts += 1 + _varint_len(np.uint64(nanos[i]))
        out[p] = 0x32
        p = _put_varint(out, p + 1, np.uint64(ts))
        if sec[i] != 0:
            out[p] = 0x08
            p = _put_varint(out, p + 1, np.uint64(sec[i]))
        if nanos[i] != 0:
            out[p] = 0x10
            p = _put_varint(out, p + 1, np.uint64(nanos[i]))
        a, b = frame_off[i], frame_off[i + 1]
        if b > a:
            out[p] = 0x3A
            p = _put_varint(out, p + 1, np.uint64(b - a))
            for k in range(a, b):
                out[p] = frame_blob[k]
                p += 1
        if p != offsets[i + 1]:
            return i  # size mismatch: a bug, reported by the caller
    return -1


@nb.njit(cache=True, inline="always")
def _get_varint(buf, p, end):
    """Read a varint at ``buf[p]``; return (value uint64, new position) or (0, -1) on error."""
    v = np.uint64(0)
    shift = np.uint64(0)
    while p < end:
        b = np.uint64(buf[p])
        p += 1
        if shift < 64:
            v |= (b & np.uint64(0x7F)) << shift
        if b < 0x80:
            return v, p
        shift += np.uint64(7)
        if shift >= 70:
            return np.uint64(0), -1
    return np.uint64(0), -1


@nb.njit(cache=True, inline="always")
def _get_u64(buf, p):
    v = np.uint64(0)
    for k in range(8):
        v |= np.uint64(buf[p + k]) << np.uint64(8 * k)
    return v


@nb.njit(cache=True, nogil=True)
def _skip_field(buf, p, end, wt):
    if wt == 0:
        _, p = _get_varint(buf, p, end)
        return p
    if wt == 1:
        return p + 8 if p + 8 <= end else -1
    if wt == 5:
        return p + 4 if p + 4 <= end else -1
    if wt == 2:
        ln, p = _get_varint(buf, p, end)
        if p < 0 or ln > np.uint64(end - p):
            return -1
        return p + np.int64(ln)
    return -1


@nb.njit(cache=True, nogil=True)
def _location_fix_decode(buf, offsets, sec, nanos, lat_bits, lon_bits, alt_bits, cov_bits, cov_n,
                         covtype, frame_start, frame_len):
    """Parse LocationFix messages; returns the index of the first malformed message or -1.

    Latest value wins for singular fields and repeated covariance values accumulate (packed or
    not), as in the protobuf specification ("Last One Wins", "Packed Repeated Fields").
    """
    n = offsets.shape[0] - 1
    for i in range(n):
        p = offsets[i]
        end = offsets[i + 1]
        while p < end:
            key, p = _get_varint(buf, p, end)
            if p < 0:
                return i
            fn = key >> np.uint64(3)
            wt = np.int64(key & np.uint64(7))
            if (fn == 1 or fn == 2 or fn == 3) and wt == 1:
                if p + 8 > end:
                    return i
                v = _get_u64(buf, p)
                if fn == 1:
                    lat_bits[i] = v
                elif fn == 2:
                    lon_bits[i] = v
                else:
                    alt_bits[i] = v
                p += 8
            elif fn == 4 and wt == 2:
                ln, p = _get_varint(buf, p, end)
                if p < 0 or ln > np.uint64(end - p) or ln % np.uint64(8) != 0:
                    return i
                q = p + np.int64(ln)
                while p < q:
                    if cov_n[i] < 9:
                        cov_bits[i, cov_n[i]] = _get_u64(buf, p)
                    cov_n[i] += 1
                    p += 8
            elif fn == 4 and wt == 1:
                if p + 8 > end:
                    return i
                if cov_n[i] < 9:
                    cov_bits[i, cov_n[i]] = _get_u64(buf, p)
                cov_n[i] += 1
                p += 8
            elif fn == 5 and wt == 0:
                v, p = _get_varint(buf, p, end)
                if p < 0:
                    return i
                covtype[i] = np.int64(v)
            elif fn == 6 and wt == 2:
                ln, p = _get_varint(buf, p, end)
                if p < 0 or ln > np.uint64(end - p):
                    return i
                q = p + np.int64(ln)
                while p < q:
                    k2, p = _get_varint(buf, p, q)
                    if p < 0:
                        return i
                    f2 = k2 >> np.uint64(3)
                    w2 = np.int64(k2 & np.uint64(7))
                    if (f2 == 1 or f2 == 2) and w2 == 0:
                        v, p = _get_varint(buf, p, q)
                        if p < 0:
                            return i
                        if f2 == 1:
                            sec[i] = np.int64(v)
                        else:
                            nanos[i] = np.int64(np.int32(np.uint32(v & np.uint64(0xFFFFFFFF))))
                    else:
                        p = _skip_field(buf, p, q, w2)
                        if p < 0:
                            return i
            elif fn == 7 and wt == 2:
                ln, p = _get_varint(buf, p, end)
                if p < 0 or ln > np.uint64(end - p):
                    return i
                frame_start[i] = p
                frame_len[i] = np.int64(ln)
                p += np.int64(ln)
            else:
                p = _skip_field(buf, p, end, wt)
                if p < 0:
                    return i
        if p != end:
            return i
    return -1


class LocationFixCodec:
    """Bulk codec for ``foxglove.LocationFix``.

    Columns (``encode`` input, ``decode`` output):

    ``timestamp_ns`` int64 (N,)
        ``timestamp`` as nanoseconds since the epoch (``seconds * 10**9 + nanos``; nanos are
        ``timestamp_ns mod 10**9`` so negative times keep ``0 <= nanos < 10**9``).
    ``frame_id`` str or sequence of str
        One id for all messages or one per message (``decode`` returns a list of str).
    ``latitude``, ``longitude`` (degrees), ``altitude`` (metres) float64 (N,)
    ``position_covariance`` float64 (N, 9)
        Row-major 3x3 ENU covariance in m^2, as the schema defines; ``None`` (encode) writes
        no covariance. ``decode`` fills NaN where a message has fewer than 9 values.
    ``position_covariance_type`` int (N,) or scalar
        0 UNKNOWN, 1 APPROXIMATED, 2 DIAGONAL_KNOWN, 3 KNOWN.

    Other LocationFix fields (heading, velocity, color, metadata) are skipped when decoding
    and never written.
    """

    name = "foxglove.LocationFix"
    fields = ("timestamp_ns", "frame_id", "latitude", "longitude", "altitude",
              "position_covariance", "position_covariance_type")

    def encode(self, columns: Mapping[str, Any], n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Serialize ``N`` LocationFix messages; byte-identical to ``SerializeToString()``."""
        unknown = [k for k in columns if k not in self.fields]
        if unknown:
            raise KeyError(f"{self.name}: unknown columns {', '.join(unknown)}")
        for req in ("timestamp_ns", "latitude", "longitude", "altitude"):
            if req not in columns:
                raise KeyError(f"{self.name}: missing column {req}")
        if n is None:
            n = _column_count({k: v for k, v in columns.items() if k not in ("frame_id", "position_covariance")})
        t = np.broadcast_to(np.asarray(columns["timestamp_ns"], dtype=np.int64), (n,))
        sec = np.floor_divide(t, 1_000_000_000)
        nanos = t - sec * 1_000_000_000

        def bits(name):
            return np.ascontiguousarray(np.broadcast_to(np.asarray(columns[name], dtype=np.float64), (n,))).view(np.uint64)

        lat, lon, alt = bits("latitude"), bits("longitude"), bits("altitude")
        cov = columns.get("position_covariance")
        has_cov = cov is not None
        if has_cov:
            cov = np.asarray(cov, dtype=np.float64)
            if cov.shape != (n, 9):
                cov = np.broadcast_to(cov.reshape(-1, 9) if cov.size % 9 == 0 else cov, (n, 9))
            cov_bits = np.ascontiguousarray(cov).view(np.uint64)
        else:
            cov_bits = np.zeros((n, 9), dtype=np.uint64)
        covtype = np.ascontiguousarray(
            np.broadcast_to(np.asarray(columns.get("position_covariance_type", 0), dtype=np.int64), (n,))
        )
        if (covtype < 0).any():
            raise ValueError(f"{self.name}: negative position_covariance_type")
        frame = columns.get("frame_id", "")
        if isinstance(frame, str):
            fb = frame.encode()
            frame_blob = np.frombuffer(fb * n, dtype=np.uint8) if fb else np.zeros(0, np.uint8)
            frame_off = np.arange(n + 1, dtype=np.int64) * len(fb)
        else:
            enc = [str(s).encode() for s in frame]
            if len(enc) != n:
                raise ValueError(f"{self.name}: {len(enc)} frame ids for {n} messages")
            frame_blob, frame_off = messages_to_buffer(enc)
            frame_blob = np.ascontiguousarray(frame_blob)
        frame_len = np.diff(frame_off)
        sizes = _location_fix_sizes(sec.astype(np.uint64), nanos.astype(np.uint64), lat, lon, alt,
                                    has_cov, covtype, frame_len)
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(sizes, out=offsets[1:])
        out = np.empty(int(offsets[-1]), dtype=np.uint8)
        bad = _location_fix_encode(out, offsets, sec.astype(np.uint64), nanos.astype(np.uint64), lat, lon,
                                   alt, has_cov, cov_bits, covtype, frame_blob, frame_off)
        if bad >= 0:  # pragma: no cover - internal consistency
            raise AssertionError(f"LocationFix size mismatch at message {bad}")
        return out, offsets

    def decode(self, buffer, offsets) -> dict[str, Any]:
        """Decode ``N`` LocationFix messages into the columns listed in the class docstring."""
        buf = _as_u8(buffer)
        offsets = np.ascontiguousarray(offsets, dtype=np.int64)
        n = offsets.shape[0] - 1
        if n > 0 and (offsets[0] < 0 or offsets[-1] > buf.shape[0] or (np.diff(offsets) < 0).any()):
            raise CodecError(f"{self.name}: offsets outside the buffer")
        sec = np.zeros(n, np.int64)
        nanos = np.zeros(n, np.int64)
        lat = np.zeros(n, np.uint64)
        lon = np.zeros(n, np.uint64)
        alt = np.zeros(n, np.uint64)
        cov = np.zeros((n, 9), np.uint64)
        cov_n = np.zeros(n, np.int64)
        covtype = np.zeros(n, np.int64)
        fstart = np.zeros(n, np.int64)
        flen = np.zeros(n, np.int64)
        bad = _location_fix_decode(buf, offsets, sec, nanos, lat, lon, alt, cov, cov_n, covtype, fstart, flen)
        if bad >= 0:
            raise CodecError(f"{self.name}: message {bad} is malformed")
        covf = cov.view(np.float64)
        covf[np.arange(9)[None, :] >= cov_n[:, None]] = np.nan
        if (flen == 0).all():
            frame_ids = [""] * n
        else:
            raw = buf.tobytes()
            fs, fl = fstart.tolist(), flen.tolist()
            cache: dict[bytes, str] = {}
            frame_ids = []
            for a, ln in zip(fs, fl):
                b = raw[a : a + ln]
                s = cache.get(b)
                if s is None:
                    s = cache[b] = b.decode("utf-8", errors="replace")
                frame_ids.append(s)
        return {
            "timestamp_ns": sec * 1_000_000_000 + nanos,
            "frame_id": frame_ids,
            "latitude": lat.view(np.float64),
            "longitude": lon.view(np.float64),
            "altitude": alt.view(np.float64),
            "position_covariance": covf,
            "position_covariance_type": covtype,
        }


# --------------------------------------------------------------------------------------------
# Generic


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
    "CodecError",
    "FixedCodec",
    "LocationFixCodec",
    "MessageCodec",
    "codec_for",
    "codec_for_schema",
    "encode_log",
    "messages_to_buffer",
    "buffer_to_messages",
    "tag_bytes",
    "FIXED_WIDTH_DTYPES",
]
