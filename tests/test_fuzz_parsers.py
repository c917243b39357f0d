"""Property tests: any bytes given to any parser end in a valid result or in this project's
own error (:class:`pipeline.errors.InsgpsError`), never another exception, never a hang.

Each property runs under hypothesis with ``derandomize=True`` (the same examples on every
run), a bounded ``max_examples`` and a ``deadline``. A guard turns a parser that runs longer
than :data:`HANG_S` into a failure (``SIGALRM``), and ``faulthandler`` kills the process
with a traceback if a native (numba) loop never returns to Python.

Inputs: unstructured bytes, and valid streams with mutations (bit flips, inserted, deleted
and repeated bytes): simulated BP3010 frames, the real NMEA and UBX captures of
``../shared/data`` (third-party logs, read in place), and an MCAP recording written by
:class:`pipeline.mcap.writer.McapBulkWriter`. For BP3010 the mutated stream is also audited
against the clean frames: each single-byte fault costs at most one frame, the loss shows in
the report's counters, and no decoded frame differs from its clean original.
"""

from __future__ import annotations

import contextlib
import faulthandler
import signal
import tempfile
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import shared_data
from corpus import SIDECAR, FRAME, audit_frames, random_truth, truth_bytes
from pipeline.errors import InsgpsError

HANG_S = 10.0  # a parser call on a few kB taking longer than this is a hang
HARD_KILL_S = 120.0

FUZZ = settings(derandomize=True, max_examples=150, deadline=timedelta(seconds=3),
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
                database=None)
FUZZ_FEW = settings(FUZZ, max_examples=60)


class Hang(Exception):
    pass


@contextlib.contextmanager
def no_hang(seconds: float = HANG_S):
    """Fail (raise :class:`Hang`) if the block runs longer than ``seconds``."""

    def on_alarm(signum, frame):
        raise Hang(f"parser did not return within {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    faulthandler.dump_traceback_later(HARD_KILL_S, exit=True)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        faulthandler.cancel_dump_traceback_later()


def outcome(fn, *args, **kw):
    """``('ok', result)`` or ``('error', InsgpsError)``; any other exception propagates
    (and fails the property)."""
    with no_hang():
        try:
            return "ok", fn(*args, **kw)
        except InsgpsError as e:
            assert e.one_line() and "\n" not in e.one_line()
            return "error", e


# ----------------------------------------------------------------------------- mutations
MUTATION = st.tuples(st.sampled_from(["flip", "insert", "delete", "repeat", "truncate"]),
                     st.floats(0.0, 1.0, allow_nan=False), st.integers(0, 255))


def mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for kind, where, value in ops:
        if not b:
            b.append(value)
            continue
        i = min(int(where * len(b)), len(b) - 1)
        if kind == "flip":
            b[i] ^= 1 << (value % 8)
        elif kind == "insert":
            b.insert(i, value)
        elif kind == "delete":
            del b[i]
        elif kind == "repeat":
            b[i:i] = b[i:i + 1 + value % 32]
        else:
            del b[i:]
    return bytes(b)


def real_files(folder: str, suffix: str = ".log") -> list[bytes]:
    return [p.read_bytes() for p in shared_data.files(folder, "*" + suffix)]


# (empty without ../shared: the tests that use them skip, shared_data.needs)
NMEA_LOGS = real_files("gpsd-nmea") + shared_data.read("pyubx2", "pygpsdata-NMEA.log", "pygpsdata-NMEABADEND.log")
UBX_LOGS = real_files("gpsd-ublox-esf") + shared_data.read("pyubx2", "pygpsdata-NAV.log", "pygpsdata-ESF.log",
                                                           "pygpsdata-MIXED3BADCK.log")


def snippet(logs: list[bytes], k: int, start: float, length: int = 3000) -> bytes:
    d = logs[k % len(logs)]
    a = int(start * max(len(d) - length, 0))
    return d[a:a + length]


# ----------------------------------------------------------------------------- BP3010
def parse_bp(data: bytes):
    from pipeline.formats.bp3010 import parse_bp3010

    return parse_bp3010(data, sidecar=SIDECAR, path="fuzz.bp3010")


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    """Compile the numba kernels before the timed examples."""
    with contextlib.suppress(InsgpsError):
        parse_bp(truth_bytes(random_truth(np.random.default_rng(0), 8)))


@FUZZ
@given(st.binary(max_size=3000))
def test_bp3010_any_bytes(blob):
    kind, res = outcome(parse_bp, blob)
    if kind == "ok":
        r = res.report
        assert r.frames_ok == len(res.t_ns) >= 1
        assert r.bytes_skipped <= r.bytes_read == len(blob)
        assert np.all(np.diff(res.t_ns) > 0)


@FUZZ
@given(st.integers(0, 2**32 - 1), st.sampled_from(["flip", "insert", "delete", "repeat", "sync"]),
       st.floats(0.0, 1.0, allow_nan=False))
def test_bp3010_single_byte_fault_costs_at_most_one_frame(seed, kind, where):
    from corpus import single_byte_fault

    rng = np.random.default_rng(seed)
    truth = random_truth(rng, 40)
    clean = truth_bytes(truth)
    pos = FRAME + int(where * (len(clean) - 2 * FRAME - 1))  # not in the first or last frame
    data = single_byte_fault(clean, pos, kind, rng)
    k, res = outcome(parse_bp, data)
    assert k == "ok", res
    a = audit_frames(res, truth, SIDECAR)
    r = res.report
    assert a.corrupted == 0
    assert a.lost <= 1
    # every lost frame is counted: a counter gap (inside), or trailing/leading bytes
    assert a.lost == r.dropped_frames + r.dropped_before_first + a.tail_lost


@FUZZ_FEW
@given(st.integers(0, 2**32 - 1), st.lists(MUTATION, min_size=1, max_size=8))
def test_bp3010_mutated_stream_never_silently_corrupt(seed, ops):
    truth = random_truth(np.random.default_rng(seed), 60)
    data = mutate(truth_bytes(truth), ops)
    k, res = outcome(parse_bp, data)
    if k == "ok":
        a = audit_frames(res, truth, SIDECAR)
        r = res.report
        # no decoded frame has content that was never sent
        assert a.corrupted == 0
        if a.misplaced:
            # frames put at a wrong time only behind a counted (apparent) counter gap
            assert r.dropped_frames > 0 and r.n_gaps > 0
            return
        # a truncation cuts the tail; any other fault costs a frame or two (a repeated run
        # of up to 32 bytes spans three frames), and every loss inside is a counted gap
        assert a.lost - a.tail_lost <= 2 * len(ops)
        assert a.lost - a.tail_lost == r.dropped_frames + r.dropped_before_first


# ----------------------------------------------------------------------------- NMEA
def parse_nm(data: bytes):
    from pipeline.formats.nmea import parse_nmea

    return parse_nmea(data, path="fuzz.nmea")


def check_nmea(res) -> None:
    r = res.report
    assert r.accepted + r.rejected <= r.sentences_seen
    assert 0 <= r.bytes_skipped <= r.bytes_read
    for tab in (res.gga, res.rmc):
        t = np.asarray(tab["t_ns"])
        assert t.dtype == np.int64
    lat = np.asarray(res.gga["lat_deg"], float)
    lat = lat[np.isfinite(lat)]
    assert np.all(np.abs(lat) <= 90.0)


@FUZZ
@given(st.binary(max_size=3000))
def test_nmea_any_bytes(blob):
    k, res = outcome(parse_nm, blob)
    if k == "ok":
        check_nmea(res)


@FUZZ
@given(st.text(alphabet=st.sampled_from(list("$GPGGARMCVTG,*0123456789ABCDEF.NSEWM\r\n")), max_size=600))
def test_nmea_any_text_from_nmea_alphabet(text):
    k, res = outcome(parse_nm, text.encode())
    if k == "ok":
        check_nmea(res)


@shared_data.needs("gpsd-nmea", "pyubx2")
@FUZZ_FEW
@given(st.integers(0, 100), st.floats(0.0, 1.0, allow_nan=False), st.lists(MUTATION, max_size=10))
def test_nmea_mutated_real_logs(k, start, ops):
    k2, res = outcome(parse_nm, mutate(snippet(NMEA_LOGS, k, start), ops))
    if k2 == "ok":
        check_nmea(res)


# ----------------------------------------------------------------------------- UBX
def parse_ub(data: bytes):
    from pipeline.formats.ubx import parse_ubx

    return parse_ubx(data, path="fuzz.ubx")


@FUZZ
@given(st.binary(max_size=3000))
def test_ubx_any_bytes(blob):
    outcome(parse_ub, blob)


@FUZZ
@given(st.binary(max_size=600))
def test_ubx_framed_random_payloads(payload):
    """A syntactically valid UBX frame (good Fletcher checksum) around random payloads of
    the classes this project decodes, so pyubx2 sees odd payloads, not just bad framing."""
    out = b""
    for cls, ident in ((0x01, 0x07), (0x10, 0x03), (0x10, 0x02), (0x28, 0x00)):
        body = bytes([cls, ident]) + len(payload).to_bytes(2, "little") + payload
        a = b_ = 0
        for ch in body:
            a = (a + ch) & 0xFF
            b_ = (b_ + a) & 0xFF
        out += b"\xb5\x62" + body + bytes([a, b_])
    outcome(parse_ub, out)


@shared_data.needs("gpsd-ublox-esf", "pyubx2")
@FUZZ_FEW
@given(st.integers(0, 100), st.floats(0.0, 1.0, allow_nan=False), st.lists(MUTATION, max_size=10))
def test_ubx_mutated_real_logs(k, start, ops):
    outcome(parse_ub, mutate(snippet(UBX_LOGS, k, start, 4000), ops))


# ----------------------------------------------------------------------------- text logs
GPS_WEEK = 2400
NUMERIC_ALPHABET = st.sampled_from(list("0123456789.-+eE, \t\n#nanif"))


def kfgins_imu_text(rows: int, seed: int) -> bytes:
    """KF-GINS IMU text: seconds of week then dtheta x y z (rad), dv x y z (m/s)."""
    rng = np.random.default_rng(seed)
    sow = 356_400.0 + np.arange(rows) / 200.0
    vals = rng.normal(0, 1e-3, (rows, 6))
    return "".join(f"{t:.6f} " + " ".join(f"{v:.9f}" for v in row) + "\n" for t, row in zip(sow, vals)).encode()


def kfgins_gnss_text(rows: int) -> bytes:
    """KF-GINS GNSS text: seconds of week, lat deg, lon deg, height m, std N E D m."""
    return "".join(f"{356_400.0 + k:.3f} 30.{k:07d} 114.{k:07d} 20.{k:03d} 0.5 0.5 1.0\n"
                   for k in range(rows)).encode()


def csv_text(rows: int) -> bytes:
    lines = ["time,gx,gy,gz,ax,ay,az"]
    lines += [f"{1_767_225_600 + k / 100:.2f},0.01,-0.02,0.003,0.1,0.2,9.8" for k in range(rows)]
    return ("\n".join(lines) + "\n").encode()


def text_parsers():
    import pipeline.formats.textlogs as tl

    return [lambda b: tl.parse_kfgins_imu(b, path="fuzz.txt", gps_week=GPS_WEEK),
            lambda b: tl.parse_kfgins_gnss(b, path="fuzz.txt", gps_week=GPS_WEEK),
            lambda b: tl.parse_imu_csv(b, path="fuzz.csv", gps_week=GPS_WEEK),
            lambda b: tl.parse_kfgins_imu(b, path="fuzz.txt")]  # no week: must say so


@FUZZ
@given(st.binary(max_size=2000) | st.text(alphabet=NUMERIC_ALPHABET, max_size=800).map(str.encode))
def test_text_logs_any_bytes(blob):
    for fn in text_parsers():
        k, res = outcome(fn, blob)
        if k == "ok":
            assert np.all(np.diff(np.asarray(res.t_ns)) > 0) or len(res.t_ns) <= 1


@FUZZ_FEW
@given(st.integers(0, 2), st.lists(MUTATION, min_size=1, max_size=6))
def test_text_logs_mutated(which, ops):
    src = (kfgins_imu_text(50, which), kfgins_gnss_text(50), csv_text(50))[which]
    for fn in text_parsers():
        outcome(fn, mutate(src, ops))


def test_text_log_generators_are_valid_inputs():
    """The mutation sources above are accepted by their parsers (so the mutations test
    damage, not garbage)."""
    import pipeline.formats.textlogs as tl

    assert len(tl.parse_kfgins_imu(kfgins_imu_text(50, 0), gps_week=GPS_WEEK).t_ns) == 50
    assert len(tl.parse_kfgins_gnss(kfgins_gnss_text(50), gps_week=GPS_WEEK).t_ns) == 50
    assert len(tl.parse_imu_csv(csv_text(50)).t_ns) == 50


# ----------------------------------------------------------------------------- format detection
@FUZZ
@given(st.binary(max_size=2000), st.sampled_from(["imu", "gps"]))
def test_format_detection_any_bytes(blob, role):
    from pipeline.formats.ingest import detect_format

    k, res = outcome(detect_format, blob, role, path="fuzz")
    if k == "ok":
        assert res in (("bp3010", "ubx", "kfgins", "csv") if role == "imu" else ("nmea", "ubx", "kfgins"))


# ----------------------------------------------------------------------------- MCAP reader
@pytest.fixture(scope="module")
def mcap_bytes() -> bytes:
    from pipeline.mcap.writer import McapBulkWriter

    d = Path(tempfile.mkdtemp(prefix="insgps-fuzz-"))
    p = d / "small.mcap"
    n = 300
    t = 1_767_225_600_000_000_000 + np.arange(n, dtype=np.int64) * 15_625_000
    rng = np.random.default_rng(3)
    with McapBulkWriter(p, chunk_size=2048) as w:
        c = w.add_channel("/imu/raw", "insgps.ImuIncrements")
        cols = {k: rng.normal(0, 1e-3, n) for k in ("dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad",
                                                    "dv_x_m_per_s", "dv_y_m_per_s", "dv_z_m_per_s")}
        cols.update(dt_s=np.full(n, 1 / 64), counter=(np.arange(n) % 256).astype(np.uint32),
                    status=np.zeros(n, np.uint32))
        w.write(c, t, cols)
        w.add_metadata("capture", {"k": "v"})
    return p.read_bytes()


@pytest.fixture(scope="module")
def scratch() -> Path:
    return Path(tempfile.mkdtemp(prefix="insgps-fuzz-"))


def read_mcap(data: bytes, scratch: Path, salvage: bool):
    from pipeline.mcap.reader import read_recording

    p = scratch / "case.mcap"
    p.write_bytes(data)
    return read_recording(p, salvage=salvage)


@FUZZ_FEW
@given(st.binary(max_size=3000), st.booleans())
def test_mcap_reader_any_bytes(mcap_bytes, scratch, blob, salvage):
    outcome(read_mcap, blob, scratch, salvage)
    outcome(read_mcap, mcap_bytes[:8] + blob, scratch, salvage)  # valid magic, garbage after


@FUZZ
@given(st.lists(MUTATION, min_size=1, max_size=6), st.booleans())
def test_mcap_reader_mutated_recording(mcap_bytes, scratch, ops, salvage):
    """Damage never reads back as wrong data: with CRC validation a damaged recording is
    refused (or salvaged with an incomplete report); what is returned is a prefix-exact
    subset of the clean messages."""
    from pipeline.mcap.reader import read_recording

    p = scratch / "clean.mcap"
    if not p.exists():
        p.write_bytes(mcap_bytes)
    clean = read_recording(p).messages("/imu/raw")
    data = mutate(mcap_bytes, ops)
    k, rec = outcome(read_mcap, data, scratch, salvage)
    if k != "ok":
        return
    if "/imu/raw" not in rec.topics:
        return
    m = rec.messages("/imu/raw")
    assert len(m) <= len(clean)
    # every message read back exists, byte for byte, in the clean recording at its log time
    clean_by_time = {int(t): clean.message(i) for i, t in enumerate(clean.log_time)}
    wrong = [int(m.log_time[i]) for i in range(len(m)) if clean_by_time.get(int(m.log_time[i])) != m.message(i)]
    assert not wrong, f"{len(wrong)} messages read back with wrong content or time"
