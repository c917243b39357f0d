"""BP3010 serial captures: frame sync, checksum, counter unwrapping and time stamping.

A capture is the raw byte stream read from the IMU's serial port. It can start in the middle
of a frame, contain noise, and lose, insert or repeat bytes. The frame layout (sync byte,
field offsets, LSBs, checksum rule, rate codes) comes only from :data:`schemas.bp3010.LAYOUT`
(``schemas/bp3010_frame.toml``); nothing here hard-codes an offset.

Framing (numba kernel :func:`_scan_frames`)
    A candidate frame starts at a sync byte and must pass the checksum (sum of bytes
    ``checksum_first..checksum_last`` mod 256). An 8-bit sum lets a shifted window pass by
    chance (p = 1/256), so a window is also judged by its neighbours (:func:`_accept`):

    * followed by a valid frame: accepted (when hunting, i.e. at the start or after a
      failure, the next frame must also carry the next counter value, or be followed by a
      second valid frame);
    * a valid frame one byte earlier or later is followed by its successor: rejected (the
      window straddles a byte deleted from or inserted into it);
    * no complete frame after it (end of capture): its counter must continue from the
      previous frame or into the cut frame after it, or it is byte-identical to the last
      accepted frame with its counter (a repeat, see Counter and time);
    * the next frame is damaged: accepted when in sync; when hunting, only if no overlapping
      frame is better confirmed and a valid frame two frame lengths on (within a byte)
      confirms it.

    A failed window resumes the search at the byte after its sync, so one byte fault costs
    at most one frame. The last frame of a capture has no successor to check against: it
    rests on its checksum and counter alone (or on being a repeat of an accepted frame).

Counter and time
    The counter (uint8, +1 per frame) is unwrapped against the last *kept* frame: a step of
    ``d`` (mod 256, 1..255) means ``d - 1`` frames were dropped, a gap on the time axis (never
    compressed time); a step of 0 is a full counter cycle (256 frames).

    Repeats (:func:`_unwrap_counter`). A logger that re-sends part of its buffer (a serial
    retry, a reopened port) writes frames again byte for byte, so the counter steps *back*
    (a step in the upper half, or 0). From the 8-bit counter alone such a step is ambiguous
    with a forward gap of 128..255 dropped frames (2..4 s at 64 Hz); it is resolved by
    content: a frame byte-identical to the most recent kept frame with the same counter
    value, that frame being at most 127 frames back (half a counter cycle), is a repeat. It
    is dropped (counted in ``duplicates``) and never moves the time axis: the next frame is
    unwrapped against the last kept frame. Any other step, even a backward-looking one (e.g.
    a second capture appended, its counter restarting), is a forward jump; so is every step
    of at most 128 (a static sensor repeats its quantised output exactly, 256 frames on).
    The rule misreads a genuine gap of 128..255 frames after which a frame repeats the frame
    with its counter byte for byte (same counts and status), a re-sent frame whose original
    was never accepted, and a re-sent run longer than 127 frames (these are taken as forward
    jumps). Gaps of 256 frames or more alias modulo 256: the counter cannot tell them apart.

    Frame ``k`` is stamped ``t_k = start_time_ns + (u_k - first_counter) * 1e9 / rate_hz``,
    ``u_k`` the unwrapped counter. ``start_time_ns`` is the UTC time of the sample of the
    first frame the logger wrote and ``first_counter`` its counter, both from the logger's
    sidecar ``<capture>.json``::

        {"format": "bp3010-sidecar/1", "start_time_utc": "2026-01-01T00:00:00Z",
         "start_time_ns": 1767225600000000000, "first_counter": 0, "rate_hz": 64}

    or given by the user (``--start-time``: then the first *accepted* frame is at that time).
    The rate comes from each frame's status rate code; the LSBs of the table are those at
    64 Hz and scale by ``64 / rate`` (DESIGN.md, BP3010 frame layout).
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numba
import numpy as np

from schemas.bp3010 import LAYOUT, FrameLayout

from pipeline.errors import ConfigError, InputFormatError

SIDECAR_FORMAT = "bp3010-sidecar/1"
MAX_GAPS_LISTED = 100


# ---------------------------------------------------------------------------------- scanner
@numba.njit(cache=True)
def _frame_ok(buf, i, frame_length, sync, ck_first, ck_last, ck_offset):
    """True when a frame starting at ``i`` fits in ``buf``, starts with ``sync`` and passes
    the sum-mod-256 checksum."""
    n = buf.shape[0]
    if i < 0 or i + frame_length > n or buf[i] != sync:
        return False
    s = 0
    for j in range(i + ck_first, i + ck_last + 1):
        s += buf[j]
    return (s & 0xFF) == buf[i + ck_offset]


@numba.njit(cache=True)
def _frame_confirmed(buf, i, frame_length, sync, ck_first, ck_last, ck_offset, ctr_off, ctr_mod):
    """A valid frame at ``i`` followed by a valid frame with the next counter value (or by
    the end of the capture, or by a frame cut by it)."""
    if not _frame_ok(buf, i, frame_length, sync, ck_first, ck_last, ck_offset):
        return False
    nxt = i + frame_length
    if nxt + frame_length > buf.shape[0]:
        return True
    if not _frame_ok(buf, nxt, frame_length, sync, ck_first, ck_last, ck_offset):
        return False
    return (np.int64(buf[nxt + ctr_off]) - np.int64(buf[i + ctr_off])) % ctr_mod == 1


@numba.njit(cache=True)
def _accept(buf, i, hunting, prev_ctr, seen_at, L, sync, ck_first, ck_last, ck_offset, ctr_off, ctr_mod):
    """Decide on a checksum-valid window at ``i`` from its neighbours (module docstring).

    ``hunting``: the previous window was not accepted (or none yet); ``prev_ctr``: counter of
    the last accepted frame; ``seen_at[c]``: offset of the last accepted frame with counter
    ``c`` (-1: none).
    """
    n = buf.shape[0]
    nxt = i + L
    c_i = np.int64(buf[i + ctr_off])
    if nxt + L <= n and _frame_ok(buf, nxt, L, sync, ck_first, ck_last, ck_offset):
        if not hunting:
            return True  # in sync and followed by a valid frame
        if (np.int64(buf[nxt + ctr_off]) - c_i) % ctr_mod == 1:
            return True  # followed by the next counter value
        # a counter jump right after a resync: want a second valid frame
        return nxt + 2 * L > n or _frame_ok(buf, nxt + L, L, sync, ck_first, ck_last, ck_offset)
    # a valid frame one byte earlier or later, itself followed by the next counter: this
    # window straddles a byte deleted from or inserted into it
    if _frame_confirmed(buf, nxt - 1, L, sync, ck_first, ck_last, ck_offset, ctr_off, ctr_mod):
        return False
    if _frame_confirmed(buf, nxt + 1, L, sync, ck_first, ck_last, ck_offset, ctr_off, ctr_mod):
        return False
    if nxt + L > n:
        # no complete frame after this one: the counter must continue from the previous frame
        # or into the cut frame after it; when hunting, the frame may end the capture exactly
        if (not hunting) and (c_i - prev_ctr) % ctr_mod == 1:
            return True
        j = seen_at[c_i]
        if j >= 0:  # a repeat of an accepted frame (a re-sent buffer ending the capture)
            same = True
            for b in range(L):
                if buf[i + b] != buf[j + b]:
                    same = False
                    break
            if same:
                return True
        if nxt + ctr_off < n and buf[nxt] == sync and (np.int64(buf[nxt + ctr_off]) - c_i) % ctr_mod == 1:
            return True
        return hunting and nxt == n
    if not hunting:
        return True  # in sync; the next frame is the damaged one
    # hunting and the next frame is damaged (weak evidence): give way to any overlapping
    # frame followed by its successor, else want the frame after the next (within a byte)
    for q in range(i + 1, nxt + 2):
        if buf[q] == sync and _frame_confirmed(buf, q, L, sync, ck_first, ck_last, ck_offset, ctr_off, ctr_mod):
            return False
    return (
        _frame_ok(buf, nxt + L - 1, L, sync, ck_first, ck_last, ck_offset)
        or _frame_ok(buf, nxt + L, L, sync, ck_first, ck_last, ck_offset)
        or _frame_ok(buf, nxt + L + 1, L, sync, ck_first, ck_last, ck_offset)
    )


@numba.njit(cache=True)
def _scan_frames(buf, frame_length, sync, ck_first, ck_last, ck_offset, ctr_off, ctr_mod):
    """Find the frames of a byte stream.

    Parameters
    ----------
    buf : (n,) uint8
        The capture.
    frame_length, sync, ck_first, ck_last, ck_offset, ctr_off, ctr_mod : int
        From :data:`schemas.bp3010.LAYOUT` (``ctr_off``: byte offset of the counter).

    Returns
    -------
    offsets : (N,) int64
        Byte offset of each accepted frame, increasing.
    counters : (4,) int64
        ``[checksum_failures, resyncs, bytes_skipped, misaligned_rejects]``:
        sync bytes whose frame failed the checksum (or ran past the end), runs of skipped
        bytes (each a loss of sync), bytes not inside an accepted frame, and checksum-valid
        windows rejected as shifted by a deleted or inserted byte.
    """
    n = buf.shape[0]
    L = frame_length
    offsets = np.empty(n // L + 1, np.int64)
    n_ok = 0
    ck_fail = 0
    resyncs = 0
    skipped = 0
    misaligned = 0
    hunting = True  # no frame accepted yet, or the last candidate failed
    prev_ctr = np.int64(-1)
    seen_at = np.full(ctr_mod, -1, np.int64)
    in_skip_run = False
    i = 0
    while i < n:
        accept = False
        if buf[i] == sync:
            if _frame_ok(buf, i, L, sync, ck_first, ck_last, ck_offset):
                accept = _accept(buf, i, hunting, prev_ctr, seen_at, L, sync, ck_first, ck_last, ck_offset, ctr_off, ctr_mod)
                if not accept:
                    misaligned += 1
            else:
                ck_fail += 1
        if accept:
            prev_ctr = np.int64(buf[i + ctr_off])
            seen_at[prev_ctr] = i
            offsets[n_ok] = i
            n_ok += 1
            i += L
            hunting = False
            in_skip_run = False
        else:
            if not in_skip_run:
                resyncs += 1
                in_skip_run = True
            hunting = True
            skipped += 1
            i += 1
    counters = np.empty(4, np.int64)
    counters[0] = ck_fail
    counters[1] = resyncs
    counters[2] = skipped
    counters[3] = misaligned
    return offsets[:n_ok], counters


@numba.njit(cache=True)
def _unwrap_counter(raw, ctr, ctr_mod):
    """Unwrap the counter of accepted frames and mark repeats (module docstring).

    Parameters
    ----------
    raw : (N, L) uint8
        The accepted frames, in capture order.
    ctr : (N,) int64
        Their raw counter values, ``0 <= ctr < ctr_mod``.
    ctr_mod : int
        Counter modulo (256).

    Returns
    -------
    repeat : (N,) bool
        Frame ``k`` is byte-identical to the most recent kept frame with the same counter,
        less than ``ctr_mod / 2`` unwrapped steps before the last kept frame (so the forward
        reading would be a gap of more than ``ctr_mod / 2`` frames).
    u : (N,) int64
        Unwrapped counter of each frame (of the repeated frame for a repeat), stepping from
        the last kept frame by ``(ctr[k] - ctr[prev]) mod ctr_mod``, 0 counting as a cycle.
    """
    n, L = raw.shape
    repeat = np.zeros(n, np.bool_)
    u = np.empty(n, np.int64)
    last = np.full(ctr_mod, -1, np.int64)  # index of the most recent kept frame per counter
    prev = -1
    for k in range(n):
        c = ctr[k]
        if prev < 0:
            u[k] = c
            last[c] = k
            prev = k
            continue
        j = last[c]
        if j >= 0 and u[prev] - u[j] < ctr_mod // 2:
            same = True
            for b in range(L):
                if raw[k, b] != raw[j, b]:
                    same = False
                    break
            if same:
                repeat[k] = True
                u[k] = u[j]
                continue
        step = (c - ctr[prev]) % ctr_mod
        if step == 0:
            step = ctr_mod
        u[k] = u[prev] + step
        last[c] = k
        prev = k
    return repeat, u


# ---------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class Gap:
    """A run of frames missing according to the counter: ``dropped`` frames between the
    frames stamped ``t_before_ns`` and ``t_after_ns``; ``byte_offset`` of the frame after."""

    t_before_ns: int
    t_after_ns: int
    dropped: int
    byte_offset: int


@dataclass(frozen=True)
class Bp3010Report:
    """Integrity counters of one capture (all counts, times in int64 UTC ns).

    ``dropped_frames`` are counter gaps between accepted frames; ``dropped_before_first``
    frames the logger wrote (sidecar ``first_counter``) before the first accepted one;
    ``trailing_bytes`` follow the last accepted frame, a repeat included (a truncated or
    damaged tail); ``duplicates`` are repeated frames dropped (module docstring, Repeats).
    ``bytes_skipped`` counts every byte outside an accepted frame, duplicates included.
    """

    path: str | None
    bytes_read: int
    frames_ok: int
    checksum_failures: int
    misaligned_rejects: int
    resyncs: int
    bytes_skipped: int
    dropped_frames: int
    dropped_before_first: int
    trailing_bytes: int
    duplicates: int
    counter_cycles: int
    gyro_saturations: int
    accel_saturations: int
    rate_hz: tuple[int, ...]
    rate_changes: int
    start_time_source: str
    time_start_ns: int | None
    time_end_ns: int | None
    n_gaps: int
    gaps: tuple[Gap, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["rate_hz"] = list(self.rate_hz)
        d["gaps"] = [asdict(g) for g in self.gaps]
        return d


@dataclass(frozen=True)
class Bp3010Data:
    """Decoded frames of a capture, time first.

    Attributes
    ----------
    t_ns : (N,) int64
        UTC sample time of each frame (end of its increment interval), ns.
    counter : (N,) int64
        Unwrapped frame counter (first accepted frame = its raw counter value).
    counts : (N, 6) int16
        Raw increments as transmitted: dtheta x, y, z then dv x, y, z (LSB counts).
    dtheta_b : (N, 3) float64
        Angle increments, rad (counts x LSB x 64 / rate).
    dv_b : (N, 3) float64
        Velocity increments, m/s.
    status : (N,) uint8
        Raw status byte.
    rate_hz : (N,) int64
        Output rate of each frame from its rate code.
    gyro_saturated, accel_saturated : (N,) bool
        Status flags.
    offset : (N,) int64
        Byte offset of each frame in the capture.
    report : Bp3010Report
    """

    t_ns: np.ndarray
    counter: np.ndarray
    counts: np.ndarray
    dtheta_b: np.ndarray
    dv_b: np.ndarray
    status: np.ndarray
    rate_hz: np.ndarray
    gyro_saturated: np.ndarray
    accel_saturated: np.ndarray
    offset: np.ndarray
    report: Bp3010Report


# ---------------------------------------------------------------------------------- time
_ISO_RE = re.compile(
    r"^(\d{4})-(\d{2})-(\d{2})[T ](\d{2}):(\d{2}):(\d{2})(?:\.(\d{1,9}))?(Z|[+-]\d{2}:?\d{2})?$"
)


def parse_iso8601_ns(text: str) -> int:
    """UTC nanoseconds since 1970-01-01 of an ISO 8601 time (``2026-01-01T12:00:00.5Z``).

    Fractions keep all nine digits (no float rounding). A time without a zone is UTC.

    Raises
    ------
    ConfigError
        If ``text`` is not such a time.
    """
    m = _ISO_RE.match(text.strip())
    if not m:
        raise ConfigError(f"not an ISO 8601 time: {text!r} (expected e.g. 2026-01-01T12:00:00Z)")
    y, mo, d, h, mi, s, frac, zone = m.groups()
    try:
        dt = datetime(int(y), int(mo), int(d), int(h), int(mi), int(s), tzinfo=timezone.utc)
    except ValueError as e:
        raise ConfigError(f"invalid time {text!r}: {e}") from None
    offset_s = 0
    if zone and zone != "Z":
        sign = -1 if zone[0] == "-" else 1
        zz = zone[1:].replace(":", "")
        offset_s = sign * (int(zz[:2]) * 3600 + int(zz[2:]) * 60)
    days = (dt.date() - datetime(1970, 1, 1).date()).days
    secs = days * 86400 + int(h) * 3600 + int(mi) * 60 + int(s) - offset_s
    ns = int((frac or "").ljust(9, "0")) if frac else 0
    return secs * 1_000_000_000 + ns


def format_utc_ns(t_ns: int) -> str:
    """ISO 8601 UTC with nanoseconds, e.g. ``2011-06-01T03:00:00.015625000Z`` (the inverse
    of :func:`parse_iso8601_ns`)."""
    sec, ns = divmod(int(t_ns), 1_000_000_000)
    d = datetime.fromtimestamp(sec, tz=timezone.utc)
    return d.strftime("%Y-%m-%dT%H:%M:%S") + f".{ns:09d}Z"


def sidecar_path(capture: str | Path) -> Path:
    """``<capture>.json``, the logger's sidecar of a capture."""
    p = Path(capture)
    return p.with_name(p.name + ".json")


def load_sidecar(capture: str | Path) -> dict | None:
    """Read and check the sidecar of ``capture``; ``None`` when there is none.

    Raises
    ------
    InputFormatError
        If the sidecar exists but is not a ``bp3010-sidecar/1`` document.
    """
    sp = sidecar_path(capture)
    if not sp.exists():
        return None
    try:
        doc = json.loads(sp.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputFormatError(f"unreadable BP3010 sidecar: {e}", path=sp) from None
    except RecursionError:
        raise InputFormatError("unreadable BP3010 sidecar: nested too deeply", path=sp) from None
    return check_sidecar(doc, path=sp)


def check_sidecar(doc, *, path=None) -> dict:
    """Validate a sidecar document (see module docstring) and return it."""
    if not isinstance(doc, dict) or doc.get("format") != SIDECAR_FORMAT:
        raise InputFormatError(f"not a {SIDECAR_FORMAT} sidecar", path=path)
    for key in ("start_time_ns", "first_counter", "rate_hz"):
        if not isinstance(doc.get(key), int) or isinstance(doc.get(key), bool):
            raise InputFormatError(f"sidecar field {key!r} must be an integer", path=path)
    if not 0 <= doc["first_counter"] < LAYOUT.counter_modulo:
        raise InputFormatError("sidecar first_counter out of range", path=path)
    if doc["rate_hz"] not in LAYOUT.rate_codes_hz:
        raise InputFormatError(f"sidecar rate_hz {doc['rate_hz']} not one of {LAYOUT.rate_codes_hz}", path=path)
    return doc


# ---------------------------------------------------------------------------------- parser
def parse_bp3010(
    data: bytes | bytearray | memoryview | np.ndarray,
    *,
    path: str | Path | None = None,
    start_time_ns: int | None = None,
    sidecar: dict | None = None,
    layout: FrameLayout = LAYOUT,
) -> Bp3010Data:
    """Decode a BP3010 capture.

    Parameters
    ----------
    data : bytes-like
        The raw serial capture.
    path : path, optional
        Used in error messages and the report only.
    start_time_ns : int, optional
        UTC ns of the first accepted frame (``--start-time``); overrides the sidecar.
    sidecar : dict, optional
        The logger's sidecar (:func:`load_sidecar`).
    layout : FrameLayout
        Frame table (default :data:`schemas.bp3010.LAYOUT`).

    Returns
    -------
    Bp3010Data

    Raises
    ------
    InputFormatError
        No valid frame at all, or no start time (neither sidecar nor ``start_time_ns``).
    """
    buf = np.frombuffer(bytes(data) if not isinstance(data, np.ndarray) else data.tobytes(), np.uint8)
    L = layout.frame_length
    offsets, ctr = _scan_frames(
        buf,
        L,
        layout.sync,
        layout.checksum_first,
        layout.checksum_last,
        layout.checksum_offset,
        layout.dtype.fields["counter"][1],
        layout.counter_modulo,
    )
    if offsets.size == 0:
        raise InputFormatError(
            f"no valid BP3010 frame in {buf.size} bytes (sync 0x{layout.sync:02X}, checksum)",
            path=path,
            offset=0,
        )
    if start_time_ns is None and sidecar is None:
        raise InputFormatError(
            "no start time for the BP3010 capture: no sidecar <capture>.json; give --start-time",
            path=path,
        )

    raw = buf[offsets[:, None] + np.arange(L)]  # (N, L)
    rec = raw.view(layout.dtype).reshape(-1)

    # repeats (re-sent frames) dropped; the counter unwrapped against the kept frames
    last_end = int(offsets[-1]) + L  # the last accepted frame, repeat or not
    mod = layout.counter_modulo
    dup, u_all = _unwrap_counter(np.ascontiguousarray(raw), rec["counter"].astype(np.int64), mod)
    keep = ~dup
    raw, rec, offsets, u = raw[keep], rec[keep], offsets[keep], u_all[keep]
    n_dup = int(dup.sum())
    c = rec["counter"].astype(np.int64)
    n_cycles = int(np.count_nonzero(np.diff(u) == mod))

    status = rec["status"].astype(np.uint8)
    code = (status & layout.status_rate_mask) >> layout.status_rate_shift
    codes_hz = np.asarray(layout.rate_codes_hz, np.int64)
    rate = codes_hz[code]
    period_ns = 1_000_000_000 // rate  # exact for 64/32/16/8 Hz
    if np.any(period_ns * rate != 1_000_000_000):
        raise InputFormatError("rate code gives a non-integer period in ns", path=path)

    if start_time_ns is not None:
        t0 = int(start_time_ns)
        source = "option"
        dropped_before_first = 0
    else:
        if int(sidecar["rate_hz"]) != int(rate[0]):
            raise InputFormatError(
                f"sidecar rate_hz {sidecar['rate_hz']} disagrees with the frames' rate code ({rate[0]} Hz)",
                path=path,
                offset=int(offsets[0]),
            )
        lead = (int(c[0]) - int(sidecar["first_counter"])) % mod
        dropped_before_first = lead
        t0 = int(sidecar["start_time_ns"]) + lead * int(period_ns[0])
        source = "sidecar"
    # t_k = t_{k-1} + (u_k - u_{k-1}) * period_k : the sidecar formula, also across rate changes
    t = np.empty(len(u), np.int64)
    t[0] = t0
    if len(u) > 1:
        t[1:] = t0 + np.cumsum(np.diff(u) * period_ns[1:])

    counts = np.stack([rec[f].astype(np.int16) for f in layout.gyro_fields + layout.accel_fields], axis=1)
    scale = (64.0 / rate.astype(np.float64))[:, None]
    dtheta = counts[:, :3].astype(np.float64) * layout.gyro_lsb_rad[None, :] * scale
    dv = counts[:, 3:].astype(np.float64) * layout.accel_lsb_m_per_s[None, :] * scale
    gsat = (status & layout.status_gyro_saturated) != 0
    asat = (status & layout.status_accel_saturated) != 0

    jumps = np.flatnonzero(np.diff(u) > 1)
    gaps = tuple(
        Gap(int(t[j]), int(t[j + 1]), int(u[j + 1] - u[j] - 1), int(offsets[j + 1]))
        for j in jumps[:MAX_GAPS_LISTED]
    )
    rates_seen = tuple(int(r) for r in np.unique(rate))
    report = Bp3010Report(
        path=None if path is None else str(path),
        bytes_read=int(buf.size),
        frames_ok=int(len(u)),
        checksum_failures=int(ctr[0]),
        misaligned_rejects=int(ctr[3]),
        resyncs=int(ctr[1]),
        bytes_skipped=int(ctr[2]) + n_dup * L,
        dropped_frames=int(np.sum(np.diff(u) - 1)) if len(u) > 1 else 0,
        dropped_before_first=int(dropped_before_first),
        trailing_bytes=int(buf.size - last_end),
        duplicates=n_dup,
        counter_cycles=n_cycles,
        gyro_saturations=int(gsat.sum()),
        accel_saturations=int(asat.sum()),
        rate_hz=rates_seen,
        rate_changes=int(np.count_nonzero(np.diff(rate))),
        start_time_source=source,
        time_start_ns=int(t[0]),
        time_end_ns=int(t[-1]),
        n_gaps=int(jumps.size),
        gaps=gaps,
    )
    return Bp3010Data(
        t_ns=t,
        counter=u,
        counts=counts,
        dtheta_b=dtheta,
        dv_b=dv,
        status=status,
        rate_hz=rate,
        gyro_saturated=gsat,
        accel_saturated=asat,
        offset=offsets.astype(np.int64),
        report=report,
    )


def read_bp3010(path: str | Path, *, start_time: str | int | None = None) -> Bp3010Data:
    """Read a capture file and its sidecar; ``start_time`` (ISO 8601 text or UTC ns)
    overrides the sidecar. The input file is only read."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise InputFormatError(f"cannot read: {e.strerror or e}", path=p) from None
    t0 = None
    if start_time is not None:
        t0 = parse_iso8601_ns(start_time) if isinstance(start_time, str) else int(start_time)
    sidecar = load_sidecar(p) if t0 is None else None
    return parse_bp3010(data, path=p, start_time_ns=t0, sidecar=sidecar)


def encode_bp3010(
    counter: np.ndarray, counts: np.ndarray, status: np.ndarray, layout: FrameLayout = LAYOUT
) -> bytes:
    """Frames as the IMU sends them, from the table: the inverse of the decoder.

    Parameters
    ----------
    counter : (N,) int
        Frame counter (taken mod ``counter_modulo``).
    counts : (N, 6) int
        dtheta x, y, z and dv x, y, z in LSB counts (int16 range).
    status : (N,) int
        Status byte.
    """
    counts = np.asarray(counts)
    n = counts.shape[0]
    rec = np.zeros(n, layout.dtype)
    rec["sync"] = layout.sync
    rec["counter"] = np.asarray(counter) % layout.counter_modulo
    for k, f in enumerate(layout.gyro_fields + layout.accel_fields):
        rec[f] = counts[:, k]
    rec["status"] = status
    raw = rec.view(np.uint8).reshape(n, layout.frame_length).copy()
    raw[:, layout.checksum_offset] = layout.checksum(raw)
    return raw.tobytes()
