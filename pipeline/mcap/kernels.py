"""The numba kernels of the MCAP writer and reader: Message and MessageIndex records built in
bulk, message records scanned into arrays, bytes gathered.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from pipeline.mcap.byteops import load_u32, load_u64, memcpy_from_address, memcpy_u8, store_u32, store_u64
from pipeline.mcap.records import MESSAGE_HEADER


@nb.njit(cache=True, nogil=True)
def _message_sources(counts, offsets, base_address, src, dlen):
    """Address and length of every queued message, block after block.

    Block ``j`` holds ``counts[j]`` messages whose bounds are ``counts[j] + 1`` consecutive
    entries of ``offsets`` (relative to the block's buffer at ``base_address[j]``).
    Writes ``src (N,)`` (absolute addresses) and ``dlen (N,)``.
    """
    i = 0
    q = 0
    for j in range(counts.shape[0]):
        a = base_address[j]
        for k in range(counts[j]):
            o = offsets[q + k]
            src[i] = a + o
            dlen[i] = offsets[q + k + 1] - o
            i += 1
        q += counts[j] + 1


@nb.njit(cache=True, nogil=True)
def _record_layout(order, chan, logt, dlen, rec_off, s_chan, s_log):
    """Where the message records of messages ``order[0], order[1], ...`` go, back to back:
    fills ``rec_off (N+1,)`` (record ``i`` is ``[rec_off[i], rec_off[i+1])``; a record is
    :data:`MESSAGE_HEADER` bytes + the data) and the channel and log time of every record in
    file order (``s_chan``, ``s_log``)."""
    n = order.shape[0]
    total = 0
    rec_off[0] = 0
    for i in range(n):
        j = order[i]
        total += MESSAGE_HEADER + dlen[j]
        rec_off[i + 1] = total
        s_chan[i] = chan[j]
        s_log[i] = logt[j]


@nb.njit(cache=True, nogil=True)
def _build_records(order, chan, seq, logt, pubt, src, dlen, rec_off, a, b):
    """Message records (opcode 0x05) ``a`` to ``b - 1`` of the layout of
    :func:`_record_layout`, in a new buffer (uint8, from ``rec_off[a]`` to ``rec_off[b]``).

    Record: opcode u8, length u64 (= 22 + data), channel_id u16, sequence u32, log_time u64,
    publish_time u64, data (MCAP specification, "Message"). The data of message ``j`` is read
    from address ``src[j]`` (``dlen[j]`` bytes).
    """
    base = rec_off[a]
    out = np.empty(rec_off[b] - base, np.uint8)
    for i in range(a, b):
        j = order[i]
        p = rec_off[i] - base
        ln = dlen[j]
        out[p] = 5
        store_u64(out, p + 1, np.uint64(22 + ln))
        c = chan[j]
        out[p + 9] = c & 0xFF
        out[p + 10] = (c >> 8) & 0xFF
        store_u32(out, p + 11, np.uint32(seq[j] & 0xFFFFFFFF))
        store_u64(out, p + 15, np.uint64(logt[j]))
        store_u64(out, p + 23, np.uint64(pubt[j]))
        memcpy_from_address(out, p + MESSAGE_HEADER, src[j], ln)
    return out


@nb.njit(cache=True, nogil=True)
def _message_index_records(chan, logt, rec_off, n_ids):
    """The MessageIndex records of one chunk, one per channel in ascending channel id.

    ``chan``, ``logt``, ``rec_off`` (M,): channel, log time and offset in the uncompressed
    chunk of every message record, in chunk order (kept within each index). Record: opcode
    0x07, length u64, channel_id u16, records array (u32 byte length, then (log_time u64,
    offset u64) pairs) (MCAP specification, "Message Index"). Channel ids are below
    ``n_ids``. Returns ``(buf uint8, ids (K,), record positions in buf (K,), counts (K,))``.
    """
    cnt = np.zeros(n_ids, np.int64)
    m = chan.shape[0]
    for i in range(m):
        cnt[chan[i]] += 1
    k = 0
    size = 0
    for c in range(n_ids):
        if cnt[c]:
            k += 1
            size += 15 + 16 * cnt[c]
    buf = np.empty(size, np.uint8)
    ids = np.empty(k, np.int64)
    pos = np.empty(k, np.int64)
    counts = np.empty(k, np.int64)
    fill = np.empty(n_ids, np.int64)
    p = 0
    j = 0
    for c in range(n_ids):
        mc = cnt[c]
        if mc:
            buf[p] = 7
            store_u64(buf, p + 1, np.uint64(6 + 16 * mc))
            buf[p + 9] = c & 0xFF
            buf[p + 10] = (c >> 8) & 0xFF
            store_u32(buf, p + 11, np.uint32(16 * mc))
            ids[j] = c
            pos[j] = p
            counts[j] = mc
            fill[c] = p + 15
            j += 1
            p += 15 + 16 * mc
    for i in range(m):
        c = chan[i]
        q = fill[c]
        store_u64(buf, q, np.uint64(logt[i]))
        store_u64(buf, q + 8, np.uint64(rec_off[i]))
        fill[c] = q + 16
    return buf, ids, pos, counts


@nb.njit(cache=True, nogil=True)
def _scan_messages(buf, pos, end, chan, seq, logt, pubt, doff, dlen, n):
    """Parse consecutive Message records of ``buf[pos:end]`` into the output arrays from ``n``.

    Stops at the first record that is not a message, is incomplete or is malformed. Returns
    ``(n, pos, status)``: status 0 reached ``end``, 1 incomplete record at ``pos`` (needs more
    bytes), 2 other record at ``pos``, 3 malformed message record at ``pos``.
    """
    while True:
        if pos == end:
            return n, pos, 0
        if end - pos < 9:
            return n, pos, 1
        op = buf[pos]
        ln = load_u64(buf, pos + 1)
        if ln > np.uint64(end - pos - 9):
            return n, pos, 1
        if op != 5:
            return n, pos, 2
        if ln < np.uint64(22):
            return n, pos, 3
        L = np.int64(ln)
        chan[n] = np.int64(buf[pos + 9]) | (np.int64(buf[pos + 10]) << 8)
        seq[n] = np.int64(load_u32(buf, pos + 11))
        logt[n] = np.int64(load_u64(buf, pos + 15))
        pubt[n] = np.int64(load_u64(buf, pos + 23))
        doff[n] = pos + MESSAGE_HEADER
        dlen[n] = L - 22
        n += 1
        pos += 9 + L


@nb.njit(cache=True, nogil=True)
def _gather(buf, starts, lengths, out, out_off):
    """Copy ``buf[starts[i]:starts[i]+lengths[i]]`` to ``out[out_off[i]:]`` for every ``i``."""
    for i in range(starts.shape[0]):
        memcpy_u8(out, out_off[i], buf, starts[i], lengths[i])
