"""A seeded generator of bad inputs, built at test time (no binary corpus is committed).

Every case is a :class:`Case`: the bytes a logger might have written, the sidecar of a BP3010
capture, and what is known about the damage (the clean frames it came from, how many byte
faults were injected, which integrity counters must show it). The same seed gives the same
corpus on every machine (``numpy.random.default_rng``).

BP3010 frames are built here from :data:`schemas.bp3010.LAYOUT` with numpy (sync, counter,
int16 big-endian increments, status, checksum = sum of bytes ``checksum_first..checksum_last``
mod 256, DESIGN.md "BP3010 frame layout"), independently of the parser and its encoder.
NMEA sentences are built here too (``$body*hh``, ``hh`` = XOR of the body characters, NMEA
0183 section 5.2.1).
"""

from __future__ import annotations

import datetime as _dt
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from schemas.bp3010 import LAYOUT

T0_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z
SIDECAR = {"format": "bp3010-sidecar/1", "start_time_utc": "2026-01-01T00:00:00Z",
           "start_time_ns": T0_NS, "first_counter": 0, "rate_hz": 64}
FRAME = LAYOUT.frame_length
GYRO_FULL_SCALE_COUNTS = 32767


# ============================================================================ BP3010
@dataclass(frozen=True)
class Bp3010Truth:
    """The clean frames a damaged capture came from (frame ``k`` has counter
    ``counter[k] % 256`` and sits at byte ``k * 16`` of the clean stream)."""

    counter: np.ndarray  # (N,) int64, unwrapped counter the logger sent
    counts: np.ndarray  # (N, 6) int16
    status: np.ndarray  # (N,) uint8


@dataclass(frozen=True)
class Case:
    """One bad input.

    kind : 'bp3010' or 'nmea'.
    data : the bytes of the capture.
    sidecar : the BP3010 sidecar document (None: no sidecar file, e.g. NMEA).
    truth : the clean frames (BP3010 byte-fault cases), else None.
    faults : number of byte-level faults injected (each may cost at most one frame).
    expect : report fields that must hold exactly, e.g. ``{"duplicates": 3}``.
    expect_min : report fields that must be at least this, e.g. ``{"checksum_failures": 1}``.
    """

    name: str
    kind: str
    data: bytes
    sidecar: dict | None = None
    truth: Bp3010Truth | None = None
    faults: int = 0
    expect: dict = field(default_factory=dict)
    expect_min: dict = field(default_factory=dict)


def rate_status(rate_hz: int) -> int:
    """Status byte carrying the rate code of ``rate_hz`` (no saturation flags)."""
    code = LAYOUT.rate_codes_hz.index(int(rate_hz))
    return (code << LAYOUT.status_rate_shift) & LAYOUT.status_rate_mask


def frames_bytes(counter: np.ndarray, counts: np.ndarray, status: np.ndarray) -> bytes:
    """BP3010 frames from the table (field offsets and big-endian int16 from ``LAYOUT.dtype``)."""
    n = len(counter)
    rec = np.zeros(n, LAYOUT.dtype)
    rec["sync"] = LAYOUT.sync
    rec["counter"] = np.asarray(counter, np.int64) % LAYOUT.counter_modulo
    for k, f in enumerate(LAYOUT.gyro_fields + LAYOUT.accel_fields):
        rec[f] = np.asarray(counts)[:, k]
    rec["status"] = np.asarray(status, np.uint8)
    raw = rec.view(np.uint8).reshape(n, FRAME).copy()
    body = raw[:, LAYOUT.checksum_first:LAYOUT.checksum_last + 1].astype(np.int64)
    raw[:, LAYOUT.checksum_offset] = body.sum(axis=1) % 256
    return raw.tobytes()


def random_truth(rng: np.random.Generator, n: int, *, false_sync: bool = True,
                 first_counter: int = 0, rate_hz: int = 64) -> Bp3010Truth:
    """``n`` frames of random increments; with ``false_sync`` a third of the int16 fields
    carry 0xA5 bytes (false sync patterns inside the data)."""
    c = rng.integers(-3000, 3000, (n, 6))
    if false_sync:
        a5 = rng.random((n, 6)) < 0.2
        c[a5] = 0xA5A5 - 65536
        hi = rng.random((n, 6)) < 0.15
        c[hi] = (0xA5 << 8 | rng.integers(0, 256, int(hi.sum()))) - 65536
    return Bp3010Truth(counter=np.arange(n, dtype=np.int64) + first_counter,
                       counts=c.astype(np.int16),
                       status=np.full(n, rate_status(rate_hz), np.uint8))


def truth_bytes(t: Bp3010Truth) -> bytes:
    return frames_bytes(t.counter, t.counts, t.status)


def single_byte_fault(data: bytes, pos: int, kind: str, rng: np.random.Generator) -> bytes:
    """One byte fault at ``pos``: 'flip' (one bit), 'insert' (a random byte), 'delete',
    'repeat' (the byte doubled), 'sync' (the byte replaced by the sync byte)."""
    b = bytearray(data)
    if kind == "flip":
        b[pos] ^= 1 << int(rng.integers(0, 8))
    elif kind == "insert":
        b.insert(pos, int(rng.integers(0, 256)))
    elif kind == "delete":
        del b[pos]
    elif kind == "repeat":
        b.insert(pos, b[pos])
    elif kind == "sync":
        b[pos] = LAYOUT.sync if b[pos] != LAYOUT.sync else 0x00
    else:
        raise ValueError(kind)
    return bytes(b)


BYTE_FAULTS = ("flip", "insert", "delete", "repeat", "sync")


def bp3010_cases(seed: int = 9, n_frames: int = 300) -> list[Case]:
    """The BP3010 corpus (see the module docstring); about 180 cases."""
    rng = np.random.default_rng(seed)
    cases: list[Case] = []
    base = random_truth(rng, n_frames)
    clean = truth_bytes(base)
    cases.append(Case("bp3010/clean", "bp3010", clean, SIDECAR, base))

    # truncation at every offset of the last three frames
    for cut in range(len(clean) - 3 * FRAME, len(clean)):
        cut_frames = -(-(len(clean) - cut) // FRAME)
        cases.append(Case(f"bp3010/truncated-at-{cut}", "bp3010", clean[:cut], SIDECAR, base, faults=cut_frames,
                          expect_min={"trailing_bytes": 1} if cut % FRAME else {}))
    # leading garbage, with sync bytes and a complete fake frame inside it
    for k in range(8):
        g = bytearray(rng.integers(0, 256, int(rng.integers(1, 200))).astype(np.uint8).tobytes())
        for p in rng.integers(0, len(g), 6):
            g[p] = LAYOUT.sync
        if k % 2:
            fake = frames_bytes(np.array([77]), rng.integers(-500, 500, (1, 6)), np.array([0]))
            g[len(g) // 2:len(g) // 2] = fake
        cases.append(Case(f"bp3010/leading-garbage-{k}", "bp3010", bytes(g) + clean, SIDECAR, base, faults=1,
                          expect_min={"bytes_skipped": 1}))
    # a capture that starts mid-frame
    for start in (1, 5, 15):
        cases.append(Case(f"bp3010/mid-frame-start-{start}", "bp3010", clean[start:], SIDECAR, base, faults=1,
                          expect_min={"bytes_skipped": 1}))
    # single-byte faults at random positions, every kind
    for kind in BYTE_FAULTS:
        for j, pos in enumerate(rng.integers(FRAME, len(clean) - FRAME, 20)):
            cases.append(Case(f"bp3010/{kind}-{j}-at-{int(pos)}", "bp3010",
                              single_byte_fault(clean, int(pos), kind, rng), SIDECAR, base, faults=1))
    # several faults far apart (each costs at most one frame)
    for k in range(10):
        data = clean
        positions = sorted(rng.choice(np.arange(2, n_frames - 2) * FRAME, 5, replace=False), reverse=True)
        for p in positions:
            data = single_byte_fault(data, int(p + rng.integers(0, FRAME)), str(rng.choice(BYTE_FAULTS)), rng)
        cases.append(Case(f"bp3010/five-faults-{k}", "bp3010", data, SIDECAR, base, faults=5))
    # a burst of noise in the middle
    mid = (n_frames // 2) * FRAME + 3
    noise = rng.integers(0, 256, 57).astype(np.uint8).tobytes()
    cases.append(Case("bp3010/noise-burst", "bp3010", clean[:mid] + noise + clean[mid:], SIDECAR, base,
                      faults=4, expect_min={"bytes_skipped": 57}))

    # valid-checksum frames with impossible values: saturated counts with the flags set
    sat = random_truth(rng, 200, false_sync=False)
    counts = sat.counts.copy()
    status = sat.status.copy()
    counts[50:60, 0] = GYRO_FULL_SCALE_COUNTS
    counts[50:60, 4] = -GYRO_FULL_SCALE_COUNTS - 1
    status[50:60] |= LAYOUT.status_gyro_saturated | LAYOUT.status_accel_saturated
    sat = Bp3010Truth(sat.counter, counts, status)
    cases.append(Case("bp3010/saturated", "bp3010", truth_bytes(sat), SIDECAR, sat,
                      expect={"gyro_saturations": 10, "accel_saturations": 10}))
    # rate code changes mid-stream: 64 Hz -> 16 Hz -> 64 Hz
    rc = random_truth(rng, 200, false_sync=False)
    status = rc.status.copy()
    status[80:120] = rate_status(16)
    rc = Bp3010Truth(rc.counter, rc.counts, status)
    cases.append(Case("bp3010/rate-change", "bp3010", truth_bytes(rc), SIDECAR, rc,
                      expect={"rate_changes": 2}))
    # every byte 0xA5 except the checksum: valid frames made only of sync bytes
    a5 = Bp3010Truth(np.full(40, 0xA5), np.full((40, 6), 0xA5A5 - 65536, np.int16), np.full(40, 0xA5, np.uint8))
    cases.append(Case("bp3010/all-sync-bytes", "bp3010", frames_bytes(a5.counter, a5.counts, a5.status),
                      {**SIDECAR, "first_counter": 0xA5, "rate_hz": 16}, expect={"frames_ok": 1}))

    # counter gaps: 3 frames and 100 frames missing
    g = random_truth(rng, 300, false_sync=False)
    keep = np.ones(300, bool)
    keep[100:103] = False
    keep[200:250] = False
    sel = Bp3010Truth(g.counter[keep], g.counts[keep], g.status[keep])
    cases.append(Case("bp3010/counter-gaps", "bp3010", truth_bytes(sel), SIDECAR, g,
                      expect={"dropped_frames": int((~keep).sum()), "n_gaps": 2}))
    # repeated frames (the logger wrote some frames twice)
    rp = random_truth(rng, 200, false_sync=False)
    idx = np.sort(np.concatenate([np.arange(200), [20, 21, 150]]))
    rps = Bp3010Truth(rp.counter[idx], rp.counts[idx], rp.status[idx])
    cases.append(Case("bp3010/repeated-frames", "bp3010", truth_bytes(rps), SIDECAR, rp,
                      expect={"duplicates": 3, "dropped_frames": 0}))
    # two captures concatenated: the second restarts its counter at 0
    a = random_truth(rng, 300, false_sync=False)
    b = random_truth(rng, 120, false_sync=False)
    cases.append(Case("bp3010/two-captures", "bp3010", truth_bytes(a) + truth_bytes(b), SIDECAR, None,
                      expect={"frames_ok": 420}, expect_min={"n_gaps": 1}))

    # nothing usable
    cases.append(Case("bp3010/empty", "bp3010", b"", SIDECAR))
    cases.append(Case("bp3010/zeros", "bp3010", bytes(4096), SIDECAR))
    cases.append(Case("bp3010/random", "bp3010", rng.integers(0, 256, 5000).astype(np.uint8).tobytes(), SIDECAR))
    cases.append(Case("bp3010/only-sync", "bp3010", bytes([LAYOUT.sync]) * 1000, SIDECAR))
    cases.append(Case("bp3010/one-partial-frame", "bp3010", clean[:FRAME - 1], SIDECAR))
    cases.append(Case("bp3010/no-sidecar", "bp3010", clean, None))
    return cases


# ---------------------------------------------------------------------- decoded vs clean
@dataclass(frozen=True)
class FrameAudit:
    """How a decoded capture compares with the clean frames it came from.

    lost : clean frames not decoded at their position.  corrupted : decoded frames whose
    content (counter, counts, status) is not a clean frame at all ("silent corruption").
    misplaced : decoded frames equal to a clean frame but put at another position (a wrong
    time: the counter was unwrapped across an apparent gap).  tail_lost / head_lost : of
    ``lost``, those after the last / before the first decoded frame.
    """

    lost: int
    corrupted: int
    misplaced: int
    tail_lost: int
    head_lost: int


def audit_frames(decoded, truth: Bp3010Truth, sidecar: dict) -> FrameAudit:
    """Compare a :class:`pipeline.formats.bp3010.Bp3010Data` with the clean frames.

    A decoded frame's position in the clean stream is ``dropped_before_first + u - u0``
    (``u`` the unwrapped counter; the sidecar's first counter is the clean stream's first),
    which the parser derives from counters only.
    """
    u = np.asarray(decoded.counter, np.int64)
    lead = int(decoded.report.dropped_before_first)
    pos = lead + (u - u[0])
    n = len(truth.counter)
    counts = np.asarray(decoded.counts)
    status = np.asarray(decoded.status)
    key = {(int(c) % 256, tuple(int(x) for x in v), int(s_))
           for c, v, s_ in zip(truth.counter, truth.counts, truth.status)}
    ok = np.zeros(len(u), bool)
    inside = (pos >= 0) & (pos < n)
    p = pos[inside]
    ok[inside] = np.all(counts[inside] == truth.counts[p], axis=1) & (status[inside] == truth.status[p]) \
        & ((u[inside] - truth.counter[p]) % 256 == 0)
    corrupted = misplaced = 0
    for k in np.flatnonzero(~ok):
        if (int(u[k]) % 256, tuple(int(x) for x in counts[k]), int(status[k])) in key:
            misplaced += 1
        else:
            corrupted += 1
    got = np.zeros(n, bool)
    got[pos[ok]] = True
    lost = int((~got).sum())
    placed = pos[ok]
    last = int(placed.max()) if placed.size else -1
    first = int(placed.min()) if placed.size else n
    return FrameAudit(lost=lost, corrupted=corrupted, misplaced=misplaced, tail_lost=n - 1 - last, head_lost=first)


# ============================================================================ NMEA
def nmea_checksum(body: str) -> str:
    """XOR of the characters between ``$`` and ``*``, two upper-case hex digits."""
    x = 0
    for ch in body.encode("latin-1"):
        x ^= ch
    return f"{x:02X}"


def sentence(body: str) -> bytes:
    return f"${body}*{nmea_checksum(body)}\r\n".encode("latin-1")


def _ddmm(angle_deg: float, deg_digits: int, pos: str, neg: str) -> tuple[str, str]:
    a = abs(angle_deg)
    d = int(a)
    m = (a - d) * 60.0
    return f"{d:0{deg_digits}d}{m:010.7f}", pos if angle_deg >= 0 else neg


def epoch_sentences(t: _dt.datetime, lat_deg: float, lon_deg: float, alt_m: float,
                    speed_kn: float, course_deg: float, fix: bool = True, talker: str = "GP") -> list[str]:
    """Bodies of GGA, RMC, VTG for one epoch (without ``$``/``*hh``)."""
    hms = t.strftime("%H%M%S") + f".{t.microsecond // 10000:02d}"
    date = t.strftime("%d%m%y")
    if not fix:
        return [f"{talker}GGA,{hms},,,,,0,00,99.99,,,,,,",
                f"{talker}RMC,{hms},V,,,,,,,{date},,,N",
                f"{talker}VTG,,T,,M,,N,,K,N"]
    la, ns = _ddmm(lat_deg, 2, "N", "S")
    lo, ew = _ddmm(lon_deg, 3, "E", "W")
    return [f"{talker}GGA,{hms},{la},{ns},{lo},{ew},1,08,0.90,{alt_m:.3f},M,47.0,M,,",
            f"{talker}RMC,{hms},A,{la},{ns},{lo},{ew},{speed_kn:.3f},{course_deg:.2f},{date},,,A",
            f"{talker}VTG,{course_deg:.2f},T,,M,{speed_kn:.3f},N,{speed_kn * 1.852:.3f},K,A"]


NMEA_START = _dt.datetime(2026, 1, 1, 0, 0, 0, tzinfo=_dt.timezone.utc)  # = T0_NS


def nmea_log(n: int = 60, start: _dt.datetime = NMEA_START, fix=None, talker: str = "GP") -> list[bytes]:
    """``n`` epochs at 1 Hz of a vehicle going north-east at 10 knots; one list item per
    sentence (CRLF included). ``fix`` (n,) bool marks the epochs with a fix."""
    out = []
    for k in range(n):
        t = start + _dt.timedelta(seconds=k)
        ok = True if fix is None else bool(fix[k])
        for b in epoch_sentences(t, 45.5 + 1e-5 * k, -73.6 + 1.4e-5 * k, 30.0 + 0.01 * k, 10.0, 45.0,
                                 fix=ok, talker=talker):
            out.append(sentence(b))
    return out


def nmea_cases(seed: int = 9) -> list[Case]:
    """The NMEA corpus: each case is a log with one kind of damage (see the module
    docstring). ``expect_min`` names integrity counters by meaning, resolved against the
    ingest report by the test: 'rejected' (sentences rejected for any reason),
    'unknown' (well-formed sentences of types not decoded); ``expect`` 'fixes' is the
    number of epochs with a position (a GGA with damaged fields is no fix)."""
    rng = np.random.default_rng(seed)
    base = nmea_log(60)
    cases = [Case("nmea/clean", "nmea", b"".join(base))]

    def mutate(name: str, k: int, new: bytes | list[bytes], **kw) -> None:
        lines = list(base)
        lines[k:k + 1] = new if isinstance(new, list) else [new]
        cases.append(Case(name, "nmea", b"".join(lines), **kw))

    gga = base[30]
    # checksums: wrong, missing, short, lower-case hex (legal), no '*'
    body = gga[1:gga.index(b"*")]
    ck = gga[gga.index(b"*") + 1:gga.index(b"*") + 3]
    wrong = b"%02X" % ((int(ck, 16) + 1) % 256)
    mutate("nmea/bad-checksum", 30, b"$" + body + b"*" + wrong + b"\r\n", expect_min={"rejected": 1})
    mutate("nmea/missing-checksum", 30, b"$" + body + b"\r\n", expect_min={"rejected": 1})
    mutate("nmea/short-checksum", 30, b"$" + body + b"*" + ck[:1] + b"\r\n", expect_min={"rejected": 1})
    mutate("nmea/star-no-checksum", 30, b"$" + body + b"*\r\n", expect_min={"rejected": 1})
    mutate("nmea/lowercase-checksum", 30, b"$" + body + b"*" + ck.lower() + b"\r\n")
    # every sentence of the log with a wrong checksum
    cases.append(Case("nmea/all-bad-checksums", "nmea",
                      b"".join(s[:-4] + b"%02X" % ((int(s[-4:-2], 16) ^ 0x5A)) + b"\r\n" for s in base)))
    # non-printable bytes inside a sentence and between sentences
    bad = bytearray(gga)
    bad[12] = 0x07
    mutate("nmea/control-char-inside", 30, bytes(bad), expect_min={"rejected": 1})
    bad = bytearray(gga)
    bad[20] = 0xE9
    mutate("nmea/high-byte-inside", 30, bytes(bad), expect_min={"rejected": 1})
    mutate("nmea/binary-between", 30, [rng.integers(0, 256, 40).astype(np.uint8).tobytes(), gga])
    mutate("nmea/nul-bytes-between", 30, [bytes(16), gga])
    # run-together sentences (line end lost) and truncated sentences
    mutate("nmea/run-together", 30, [gga[:-2] + base[31]], expect={})
    base_rt = list(base)
    cases.append(Case("nmea/no-line-ends-at-all", "nmea", b"".join(s[:-2] for s in base_rt)))
    mutate("nmea/truncated-sentence", 30, gga[:25] + b"\r\n", expect_min={"rejected": 1})
    mutate("nmea/truncated-before-next", 30, gga[:25] + base[31][:0], expect_min={"rejected": 1})
    cases.append(Case("nmea/truncated-file", "nmea", b"".join(base)[:-17]))
    mutate("nmea/cr-only-line-ends", 30, gga[:-2] + b"\r")
    mutate("nmea/lf-only-line-ends", 30, gga[:-2] + b"\n")
    # fields: too few, empty, garbage values, all with a valid checksum
    parts = body.decode().split(",")
    mutate("nmea/too-few-fields", 30, sentence(",".join(parts[:5])), expect={"fixes": 59})
    mutate("nmea/empty-fields", 30, sentence(",".join([parts[0]] + [""] * (len(parts) - 1))),
           expect={"fixes": 59})
    mutate("nmea/only-talker", 30, sentence(parts[0]), expect={"fixes": 59})
    mutate("nmea/letters-in-numbers", 30,
           sentence(",".join(parts[:2] + ["45AB.1234", parts[3], "07336.x", parts[5]] + parts[6:])),
           expect={"fixes": 59})
    mutate("nmea/latitude-out-of-range", 30, sentence(",".join(parts[:2] + ["9930.0000000"] + parts[3:])))
    mutate("nmea/huge-number", 30, sentence(",".join(parts[:9] + ["1" * 400] + parts[10:])),
           expect_min={"rejected": 1})
    mutate("nmea/very-long-line", 30, [b"$GPGGA," + b"1," * 5000 + b"\r\n", gga])
    # no fix at all, and a fix lost in the middle
    cases.append(Case("nmea/no-fix", "nmea", b"".join(nmea_log(30, fix=np.zeros(30, bool)))))
    fx = np.ones(60, bool)
    fx[20:35] = False
    cases.append(Case("nmea/fix-lost", "nmea", b"".join(nmea_log(60, fix=fx))))
    # midnight rollover, year end, and a GPS week boundary (Saturday -> Sunday, UTC)
    mid = _dt.datetime(2026, 3, 14, 23, 59, 30, tzinfo=_dt.timezone.utc)
    cases.append(Case("nmea/midnight-rollover", "nmea", b"".join(nmea_log(60, start=mid))))
    ye = _dt.datetime(2026, 12, 31, 23, 59, 40, tzinfo=_dt.timezone.utc)
    cases.append(Case("nmea/year-rollover", "nmea", b"".join(nmea_log(40, start=ye))))
    wk = _dt.datetime(2026, 3, 14, 23, 59, 50, tzinfo=_dt.timezone.utc)  # a Saturday
    assert wk.weekday() == 5
    cases.append(Case("nmea/week-rollover", "nmea", b"".join(nmea_log(30, start=wk))))
    # a receiver with the GPS week-number rollover bug: dates 1024 weeks in the past
    old = NMEA_START - _dt.timedelta(weeks=1024)
    cases.append(Case("nmea/week-number-rollover-bug", "nmea", b"".join(nmea_log(30, start=old))))
    # GGA only (no date anywhere): needs a date from the user
    cases.append(Case("nmea/gga-only-no-date", "nmea", b"".join(base[0::3])))
    # time going backwards in the middle (a receiver reset)
    back = list(base)
    back[90:] = nmea_log(30, start=NMEA_START - _dt.timedelta(seconds=600))
    cases.append(Case("nmea/time-goes-back", "nmea", b"".join(back)))
    # duplicated epoch
    mutate("nmea/duplicate-epoch", 30, [base[30], base[31], base[32], base[30], base[31], base[32]])
    # unknown sentences and proprietary ones
    mutate("nmea/unknown-sentences", 30, [sentence("GPXYZ,1,2,3"), sentence("PUBX,00,123519.00"),
                                          sentence("GPGSV,3,1,11,03,03,111,00,04,15,270,00"),
                                          sentence("GPTXT,01,01,02,ANTSTATUS=OK"), gga],
           expect_min={"unknown": 1})
    mutate("nmea/ais-sentence", 30, [b"!AIVDM,1,1,,B,15M67FC000G?ufbE`FepT@3n00Sa,0*5C\r\n", gga])
    # other talkers (GN, GL)
    cases.append(Case("nmea/gn-talker", "nmea", b"".join(nmea_log(20, talker="GN"))))
    # nothing usable
    cases.append(Case("nmea/empty", "nmea", b""))
    cases.append(Case("nmea/random-binary", "nmea", rng.integers(0, 256, 3000).astype(np.uint8).tobytes()))
    cases.append(Case("nmea/only-dollars", "nmea", b"$" * 500))
    cases.append(Case("nmea/utf16", "nmea", b"".join(base[:30]).decode().encode("utf-16")))
    return cases


def all_cases(seed: int = 9) -> list[Case]:
    return bp3010_cases(seed) + nmea_cases(seed)


# ============================================================================ files
def write_case(case: Case, directory: Path) -> dict[str, Path]:
    """Write a case's capture (and sidecar) into ``directory``; return role -> path."""
    directory.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    if case.kind == "bp3010":
        p = directory / "imu.bp3010"
        p.write_bytes(case.data)
        files["imu"] = p
        if case.sidecar is not None:
            sp = directory / "imu.bp3010.json"
            sp.write_text(json.dumps(case.sidecar))
            files["sidecar"] = sp
    else:
        p = directory / "gps.nmea"
        p.write_bytes(case.data)
        files["gps"] = p
    return files


def write_sim_recording(path: Path, sim, *, imu_keep=None, imu_t_ns=None, gps_lat=None) -> Path:
    """A recording with the project's input channels written straight from a
    :class:`navcore.sim.simulate.SimResult` (no ingest parser involved).

    ``imu_keep`` (N,) bool keeps a subset of IMU samples; ``imu_t_ns`` replaces their log
    times; ``gps_lat`` (M,) rad replaces the fixes' latitudes.
    """
    from navcore.ins.units import RAD_TO_DEG
    from pipeline.mcap.writer import McapBulkWriter

    t_imu = sim.t0_ns + np.round(sim.t_s * 1e9).astype(np.int64)
    d, v = sim.dtheta_meas, sim.dv_meas
    keep = np.ones(len(t_imu), bool) if imu_keep is None else np.asarray(imu_keep)
    if imu_t_ns is not None:
        t_imu = np.asarray(imu_t_ns, np.int64)
    t_gps = sim.t0_ns + np.round(sim.gps_t_s * 1e9).astype(np.int64)
    ok = (sim.gps_fix_quality > 0) & np.isfinite(sim.gps_lat)
    lat = sim.gps_lat if gps_lat is None else gps_lat
    with McapBulkWriter(path) as w:
        imu = w.add_channel("/imu/raw", "insgps.ImuIncrements")
        n = int(keep.sum())
        w.write(imu, t_imu[keep], {
            "dtheta_x_rad": d[keep, 0], "dtheta_y_rad": d[keep, 1], "dtheta_z_rad": d[keep, 2],
            "dv_x_m_per_s": v[keep, 0], "dv_y_m_per_s": v[keep, 1], "dv_z_m_per_s": v[keep, 2],
            "dt_s": np.full(n, sim.dt), "counter": (np.arange(len(keep))[keep] % 256).astype(np.uint32),
            "status": np.zeros(n, np.uint32)})
        fix = w.add_channel("/gps/fix", "foxglove.LocationFix", metadata={"altitude": "ellipsoidal"})
        s = sim.gps_sigma_pos_ned_m[ok]
        cov = np.zeros((int(ok.sum()), 9))
        cov[:, 0], cov[:, 4], cov[:, 8] = s[:, 1] ** 2, s[:, 0] ** 2, s[:, 2] ** 2
        w.write(fix, t_gps[ok], {"latitude": lat[ok] * RAD_TO_DEG, "longitude": sim.gps_lon[ok] * RAD_TO_DEG,
                                 "altitude": sim.gps_h[ok], "position_covariance": cov,
                                 "position_covariance_type": 2, "frame_id": "gps"})
        vel = w.add_channel("/gps/velocity", "insgps.GpsVelocity")
        vn = sim.gps_vel_n[ok]
        w.write(vel, t_gps[ok], {"vel_n_m_per_s": vn[:, 0], "vel_e_m_per_s": vn[:, 1], "vel_d_m_per_s": vn[:, 2],
                                 "speed_m_per_s": sim.gps_speed[ok], "course_deg": sim.gps_course[ok] * RAD_TO_DEG,
                                 "sigma_speed_m_per_s": np.full(int(ok.sum()), np.nan)})
        w.add_metadata("insgps.mounting", {"imu_rotation_deg": "[0.0, 0.0, 0.0]", "lever_arm_m": "[0.0, 0.0, 0.0]"})
    return path
