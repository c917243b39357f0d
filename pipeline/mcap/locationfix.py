"""The bulk codec of ``foxglove.LocationFix``, byte-identical to the protobuf runtime's
``SerializeToString()``.
"""

from __future__ import annotations

from typing import Any, Mapping

import numba as nb
import numpy as np

from pipeline.mcap.wire import CodecError, _as_u8, _column_count, messages_to_buffer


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


__all__ = [
    "LocationFixCodec",
]
