"""BP3010 capture parser: framing, fault recovery, counter unwrapping, time stamping.

Frames are built here from the table (``schemas.bp3010.LAYOUT``) with ``struct``, independent
of the parser and of its encoder.
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipeline.formats.bp3010 import encode_bp3010, load_sidecar, parse_bp3010, parse_iso8601_ns, read_bp3010
from pipeline.errors import ConfigError, InputFormatError, InsgpsError
from schemas.bp3010 import LAYOUT

T0_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z
PERIOD_64HZ_NS = 15_625_000
SIDECAR = {"format": "bp3010-sidecar/1", "start_time_utc": "2026-01-01T00:00:00Z",
           "start_time_ns": T0_NS, "first_counter": 0, "rate_hz": 64}


def _struct_fmt() -> tuple[str, list[str]]:
    """A struct format for one frame from the table's field offsets and types."""
    codes = {"u1": "B", ">i2": "h", ">u2": "H"}
    fields = sorted(LAYOUT.dtype.fields.items(), key=lambda kv: kv[1][1])
    fmt, names, pos = ">", [], 0
    for name, (dt, off) in fields:
        assert off == pos
        fmt += codes[dt.str if dt.str in codes else ("u1" if dt.itemsize == 1 else ">" + dt.str[1:])]
        names.append(name)
        pos += dt.itemsize
    assert pos == LAYOUT.frame_length
    return fmt, names


FMT, NAMES = _struct_fmt()


def build_frames(counter, counts, status) -> bytes:
    """Independent encoder: struct.pack per frame, checksum = sum of bytes first..last mod 256."""
    out = bytearray()
    for c, v, s in zip(counter, counts, status):
        vals = {"sync": LAYOUT.sync, "counter": int(c) % 256, "status": int(s), "checksum": 0}
        for k, f in enumerate(LAYOUT.gyro_fields + LAYOUT.accel_fields):
            vals[f] = int(v[k])
        fr = bytearray(struct.pack(FMT, *[vals[n] for n in NAMES]))
        fr[LAYOUT.checksum_offset] = sum(fr[LAYOUT.checksum_first : LAYOUT.checksum_last + 1]) % 256
        out += fr
    return bytes(out)


def adversarial_counts(rng, n):
    """Increments whose bytes are often 0xA5 (false sync patterns inside the data)."""
    c = rng.integers(-32768, 32768, (n, 6))
    a5 = rng.random((n, 6)) < 0.3
    c[a5] = 0xA5A5 - 65536  # both bytes 0xA5
    hi = rng.random((n, 6)) < 0.2
    c[hi] = (0xA5 << 8 | rng.integers(0, 256, hi.sum())) - 65536
    return c


def test_struct_encoder_matches_module_encoder():
    rng = np.random.default_rng(1)
    counts = rng.integers(-32768, 32768, (50, 6))
    status = rng.integers(0, 256, 50) & 0x33
    ctr = np.arange(50) + 200
    assert build_frames(ctr, counts, status) == encode_bp3010(ctr, counts, status)


def test_clean_round_trip_exact_values_and_times():
    rng = np.random.default_rng(2)
    n = 600  # wraps the counter twice
    counts = rng.integers(-32768, 32768, (n, 6))
    data = build_frames(np.arange(n), counts, np.zeros(n, int))
    d = parse_bp3010(data, sidecar=SIDECAR)
    r = d.report
    assert r.frames_ok == n and r.checksum_failures == 0 and r.bytes_skipped == 0
    assert r.dropped_frames == 0 and r.duplicates == 0 and r.resyncs == 0
    np.testing.assert_array_equal(d.counts, counts)
    np.testing.assert_array_equal(d.counter, np.arange(n))
    np.testing.assert_array_equal(d.t_ns, T0_NS + np.arange(n, dtype=np.int64) * PERIOD_64HZ_NS)
    # scaling: counts x LSB (64 Hz table)
    np.testing.assert_array_equal(d.dtheta_b, counts[:, :3] * 2.5e-6)
    np.testing.assert_array_equal(d.dv_b, counts[:, 3:] * 5.0e-5)
    assert r.time_end_ns - r.time_start_ns == (n - 1) * PERIOD_64HZ_NS


@pytest.mark.parametrize("code,rate", [(1, 32), (2, 16), (3, 8)])
def test_slow_rates_scale_lsb_and_period(code, rate):
    counts = np.tile([[100, -200, 300, 1000, -2000, 3000]], (10, 1))
    status = np.full(10, code << 4)
    sc = dict(SIDECAR, rate_hz=rate)
    d = parse_bp3010(build_frames(np.arange(10), counts, status), sidecar=sc)
    assert np.all(d.rate_hz == rate)
    np.testing.assert_allclose(d.dtheta_b[0], np.array([100, -200, 300]) * 2.5e-6 * 64 / rate, rtol=0, atol=0)
    np.testing.assert_array_equal(np.diff(d.t_ns), 1_000_000_000 // rate)


def test_sidecar_rate_disagreeing_with_frames_is_an_error():
    data = build_frames(np.arange(4), np.zeros((4, 6)), np.full(4, 1 << 4))
    with pytest.raises(InputFormatError, match="rate"):
        parse_bp3010(data, sidecar=SIDECAR)


def _fault(data: bytes, kind: str, pos: int, value: int) -> bytes:
    b = bytearray(data)
    if kind == "flip":
        b[pos] ^= value or 1
    elif kind == "delete":
        del b[pos]
    else:
        b.insert(pos, value)
    return bytes(b)


@pytest.mark.parametrize("kind", ["flip", "delete", "insert"])
def test_every_single_byte_fault_loses_at_most_one_frame_and_is_counted(kind):
    rng = np.random.default_rng({"flip": 3, "delete": 4, "insert": 5}[kind])
    n = 24
    counts = adversarial_counts(rng, n)
    status = rng.integers(0, 4, n)  # saturation bits, 64 Hz
    data = build_frames(np.arange(n), counts, status)
    L = LAYOUT.frame_length
    worst = 0
    for pos in range(len(data)):
        for value in (0xA5, int(rng.integers(0, 256))):
            d = parse_bp3010(_fault(data, kind, pos, value), sidecar=SIDECAR)
            r = d.report
            # no silent corruption: every accepted frame is a frame that was sent
            np.testing.assert_array_equal(d.counts, counts[d.counter])
            np.testing.assert_array_equal(d.status, status[d.counter])
            np.testing.assert_array_equal(d.t_ns, T0_NS + d.counter * PERIOD_64HZ_NS)
            lost = n - r.frames_ok
            worst = max(worst, lost)
            assert lost <= 1, (kind, pos, value)
            tail_lost = round(r.trailing_bytes / L)
            assert r.dropped_frames + r.dropped_before_first + tail_lost == lost, (kind, pos)
            if lost:
                assert r.bytes_skipped > 0 and r.resyncs >= 1
    assert worst == 1


def test_leading_garbage_and_mid_frame_start():
    rng = np.random.default_rng(6)
    n = 40
    counts = adversarial_counts(rng, n)
    data = build_frames(np.arange(n), counts, np.zeros(n, int))
    garbage = bytes(rng.integers(0, 256, 333).astype(np.uint8)) + b"\xa5" * 20 + b"\x5a"  # not a frame prefix
    for cut in range(0, 16):
        d = parse_bp3010(garbage + data[cut:], sidecar=SIDECAR)
        first = 0 if cut == 0 else 1
        np.testing.assert_array_equal(d.counter, np.arange(first, n))
        np.testing.assert_array_equal(d.counts, counts[first:])
        assert d.report.dropped_before_first == first
        assert d.report.bytes_skipped == len(garbage) + (16 - cut if cut else 0)
        # time from the sidecar's first counter, not from the first accepted frame
        assert d.t_ns[0] == T0_NS + first * PERIOD_64HZ_NS


def test_truncation_at_every_offset_of_the_last_frames():
    rng = np.random.default_rng(7)
    n = 10
    counts = adversarial_counts(rng, n)
    data = build_frames(np.arange(n), counts, np.zeros(n, int))
    L = LAYOUT.frame_length
    for end in range(len(data) - 3 * L, len(data) + 1):
        d = parse_bp3010(data[:end], sidecar=SIDECAR)
        full = end // L
        np.testing.assert_array_equal(d.counter, np.arange(full))
        assert d.report.trailing_bytes == end - full * L


def test_counter_gap_is_a_time_gap_and_wraps():
    counter = np.r_[np.arange(250, 256), np.arange(0, 5), np.arange(9, 12)]  # drop 5..8
    n = len(counter)
    counts = np.arange(n * 6).reshape(n, 6)
    sc = dict(SIDECAR, first_counter=250)
    d = parse_bp3010(build_frames(counter, counts, np.zeros(n, int)), sidecar=sc)
    np.testing.assert_array_equal(d.counter - 250, np.r_[0:11, 15:18])
    np.testing.assert_array_equal(d.t_ns, T0_NS + (d.counter - 250) * PERIOD_64HZ_NS)
    r = d.report
    assert r.dropped_frames == 4 and r.n_gaps == 1
    g = r.gaps[0]
    assert g.dropped == 4 and g.t_after_ns - g.t_before_ns == 5 * PERIOD_64HZ_NS
    assert g.byte_offset == 11 * LAYOUT.frame_length


def test_repeated_frames_are_duplicates_and_concatenated_captures():
    rng = np.random.default_rng(8)
    counts = rng.integers(-1000, 1000, (20, 6))
    fr = [build_frames([k], counts[k : k + 1], [0]) for k in range(20)]
    data = b"".join(fr[:5]) + fr[4] + fr[4] + b"".join(fr[5:])
    d = parse_bp3010(data, sidecar=SIDECAR)
    assert d.report.duplicates == 2 and d.report.frames_ok == 20
    np.testing.assert_array_equal(d.counter, np.arange(20))
    # same counter, different content: a full counter cycle, never compressed time
    other = build_frames([4], counts[7:8] + 1, [0])
    d2 = parse_bp3010(b"".join(fr[:5]) + other + b"".join(fr[5:8]), sidecar=SIDECAR)
    assert d2.report.counter_cycles == 1 and d2.report.frames_ok == 9
    assert d2.t_ns[5] - d2.t_ns[4] == 256 * PERIOD_64HZ_NS
    # two captures back to back: the second starts at counter 0 again with new data -> a gap,
    # not an overlap (the same bytes again would be a re-sent buffer: see the repeat tests)
    second = build_frames(np.arange(10), counts[:10] + 1, np.zeros(10, int))
    d3 = parse_bp3010(b"".join(fr[:10]) + second, sidecar=SIDECAR)
    assert d3.report.frames_ok == 20 and np.all(np.diff(d3.t_ns) > 0)
    assert d3.report.dropped_frames == 256 - 10 and d3.report.duplicates == 0


def _frames(n, seed, first=0):
    rng = np.random.default_rng(seed)
    counts = rng.integers(-2000, 2000, (n, 6))
    return [build_frames([first + k], counts[k : k + 1], [0]) for k in range(n)], counts


def test_repeated_run_steps_back_and_never_moves_the_time_axis():
    """A re-sent run of frames (counter steps back) is dropped as duplicates: the frames after
    it keep their times t_k = T0 + k / 64 Hz (not shifted by a ~256-frame forward gap)."""
    fr, _ = _frames(10, 11)
    b = b"".join(fr)
    d = parse_bp3010(b[:32] + b[:32] + b[32:], sidecar=SIDECAR)
    r = d.report
    assert (r.duplicates, r.frames_ok, r.dropped_frames, r.n_gaps, r.counter_cycles) == (2, 10, 0, 0, 0)
    np.testing.assert_array_equal(d.counter, np.arange(10))
    np.testing.assert_array_equal(d.t_ns, T0_NS + np.arange(10) * PERIOD_64HZ_NS)
    assert r.time_end_ns - T0_NS == 9 * PERIOD_64HZ_NS  # 0.140625 s
    # a long re-sent buffer: 300 frames (counter wraps), frames 180..279 written again after 279
    fr, _ = _frames(300, 12)
    data = b"".join(fr[:280]) + b"".join(fr[180:280]) + b"".join(fr[280:])
    d = parse_bp3010(data, sidecar=SIDECAR)
    assert (d.report.duplicates, d.report.frames_ok, d.report.dropped_frames) == (100, 300, 0)
    np.testing.assert_array_equal(d.t_ns, T0_NS + np.arange(300) * PERIOD_64HZ_NS)
    assert d.report.bytes_skipped == 100 * LAYOUT.frame_length


def test_long_gap_with_new_content_is_a_forward_jump():
    """A genuine gap of more than 128 frames (> 2 s at 64 Hz) looks like a backward step of
    the 8-bit counter; with new content it is a forward jump of the time axis."""
    fr, counts = _frames(20, 13)
    # 241 frames lost after counter 19: the next frame carries counter (20 + 241) % 256 = 5,
    # the counter of an accepted frame, but other data
    after = build_frames(np.arange(261, 266), counts[:5] + 7, np.zeros(5, int))
    d = parse_bp3010(b"".join(fr) + after, sidecar=SIDECAR)
    r = d.report
    assert (r.duplicates, r.frames_ok, r.dropped_frames, r.n_gaps) == (0, 25, 241, 1)
    np.testing.assert_array_equal(d.counter, np.r_[0:20, 261:266])
    np.testing.assert_array_equal(d.t_ns, T0_NS + d.counter * PERIOD_64HZ_NS)
    assert r.gaps[0].t_after_ns - r.gaps[0].t_before_ns == 242 * PERIOD_64HZ_NS
    # a gap of 200 frames to a counter not seen within the cycle: a forward jump too
    later = build_frames(np.arange(220, 224), counts[:4], np.zeros(4, int))
    d = parse_bp3010(b"".join(fr) + later, sidecar=SIDECAR)
    assert (d.report.dropped_frames, d.report.duplicates, d.report.frames_ok) == (200, 0, 24)
    assert d.t_ns[-1] - T0_NS == 223 * PERIOD_64HZ_NS


def test_identical_frames_one_cycle_apart_are_not_repeats():
    """A static sensor repeats its quantised output: frame k + 256 is byte-identical to
    frame k and follows its predecessor with counter step 1 -> kept, no duplicate."""
    n = 600
    d = parse_bp3010(build_frames(np.arange(n), np.tile([0, 0, 0, 0, 0, -9], (n, 1)), np.zeros(n, int)),
                     sidecar=SIDECAR)
    assert (d.report.frames_ok, d.report.duplicates, d.report.dropped_frames) == (n, 0, 0)
    np.testing.assert_array_equal(d.t_ns, T0_NS + np.arange(n) * PERIOD_64HZ_NS)
    # the documented ambiguity: after a genuine gap of 241 frames, a frame byte-identical to
    # the accepted frame with its counter (15 frames back) is read as a repeat
    fr, _ = _frames(20, 15)
    d = parse_bp3010(b"".join(fr) + fr[5], sidecar=SIDECAR)
    assert (d.report.frames_ok, d.report.duplicates, d.report.dropped_frames) == (20, 1, 0)


def test_repeated_last_frames_are_duplicates_not_trailing_bytes():
    fr, _ = _frames(3, 14)
    d = parse_bp3010(b"".join(fr) + fr[2] + fr[2], sidecar=SIDECAR)  # frames 0,1,2,2,2
    r = d.report
    assert (r.frames_ok, r.duplicates, r.trailing_bytes, r.bytes_read) == (3, 2, 0, 80)
    # the repeat ending the capture may also be of an earlier frame (0,1,2,1); a half frame
    # after it is the trailing part
    d = parse_bp3010(b"".join(fr) + fr[1] + fr[2][:8], sidecar=SIDECAR)
    assert (d.report.frames_ok, d.report.duplicates, d.report.trailing_bytes) == (3, 1, 8)
    np.testing.assert_array_equal(d.t_ns, T0_NS + np.arange(3) * PERIOD_64HZ_NS)


def test_saturation_flags_counted():
    status = np.array([0, 1, 2, 3, 0, 1])
    d = parse_bp3010(build_frames(np.arange(6), np.zeros((6, 6)), status), sidecar=SIDECAR)
    assert d.report.gyro_saturations == 3 and d.report.accel_saturations == 2
    np.testing.assert_array_equal(d.gyro_saturated, [0, 1, 0, 1, 0, 1])


def test_errors_no_frames_and_no_start_time():
    with pytest.raises(InputFormatError) as e:
        parse_bp3010(b"$GPGGA,hello*00\r\n" * 10, path="x.bin", sidecar=SIDECAR)
    assert "x.bin" in str(e.value) and "byte 0" in str(e.value)
    with pytest.raises(InputFormatError, match="start-time"):
        parse_bp3010(build_frames([0, 1], np.zeros((2, 6)), [0, 0]))


def test_start_time_option_and_iso_parsing():
    assert parse_iso8601_ns("1970-01-01T00:00:00Z") == 0
    assert parse_iso8601_ns("2026-01-01T00:00:00Z") == T0_NS
    assert parse_iso8601_ns("2026-01-01T01:00:00.000000001+01:00") == T0_NS + 1
    assert parse_iso8601_ns("2000-03-01 00:00:00.5") == 951868800_500_000_000
    with pytest.raises(ConfigError):
        parse_iso8601_ns("yesterday")
    with pytest.raises(ConfigError):
        parse_iso8601_ns("2026-02-30T00:00:00Z")
    data = build_frames([7, 8, 9], np.zeros((3, 6)), [0, 0, 0])
    d = parse_bp3010(data, start_time_ns=5)
    np.testing.assert_array_equal(d.t_ns, 5 + np.arange(3) * PERIOD_64HZ_NS)
    assert d.report.start_time_source == "option"


def test_read_file_with_sidecar(tmp_path):
    p = tmp_path / "imu.bp3010"
    counts = np.ones((5, 6), int)
    p.write_bytes(build_frames(np.arange(3, 8), counts, np.zeros(5, int)))
    (tmp_path / "imu.bp3010.json").write_text(json.dumps(dict(SIDECAR, first_counter=1)))
    before = p.read_bytes()
    d = read_bp3010(p)
    assert d.t_ns[0] == T0_NS + 2 * PERIOD_64HZ_NS and d.report.dropped_before_first == 2
    assert p.read_bytes() == before
    d2 = read_bp3010(p, start_time="2026-01-01T00:00:01Z")
    assert d2.t_ns[0] == T0_NS + 1_000_000_000
    (tmp_path / "imu.bp3010.json").write_text('{"format": "other"}')
    with pytest.raises(InputFormatError, match="sidecar"):
        load_sidecar(p)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_any_bytes_give_a_result_or_our_error(blob):
    try:
        d = parse_bp3010(blob, sidecar=SIDECAR)
    except InsgpsError:
        return
    assert d.report.frames_ok == len(d.t_ns) >= 1
    assert np.all(np.diff(d.t_ns) > 0)
