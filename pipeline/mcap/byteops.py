"""Byte helpers for the numba kernels of the codecs and of the MCAP writer and reader: unaligned
little-endian loads and stores and memcpy on ``uint8`` arrays, emitted as LLVM instructions.
"""

from __future__ import annotations

import sys

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic


if sys.byteorder != "little":  # the unaligned loads/stores below are native-endian
    raise ImportError("pipeline.mcap.byteops requires a little-endian machine")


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
