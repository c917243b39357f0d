"""A damaged recording is diagnosed and salvaged up to the damage, never with a traceback and
never with a silently wrong message: truncation at many offsets and at every chunk boundary,
bit flips inside compressed chunks, a huge declared record length, a missing summary, and
messages out of time order."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from mcap.reader import make_reader

from pipeline.cli.app import main
from pipeline.mcap.doctor import diagnose, recover
from pipeline.errors import InsgpsError
from pipeline.mcap.records import OP_CHUNK
from pipeline.mcap.writer import McapBulkWriter
from pipeline.mcap.reader import iter_batches, read_recording

IMU_FIELDS = ("dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_m_per_s", "dv_y_m_per_s", "dv_z_m_per_s", "dt_s")


def _write(path, n=3000, chunk_size=16_384):
    rng = np.random.default_rng(7)
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 15_625_000
    with McapBulkWriter(path, chunk_size=chunk_size) as w:
        imu = w.add_channel("/imu/raw", "insgps.ImuIncrements")
        fix = w.add_channel("/gps/fix", "foxglove.LocationFix")
        cols = {k: rng.normal(size=n) for k in IMU_FIELDS}
        cols |= {"counter": np.arange(n) % 256, "status": np.zeros(n)}
        w.write(imu, t, cols)
        tf = t[::64]
        w.write(fix, tf, {"latitude": 21.0 + rng.normal(size=len(tf)) * 1e-5,
                          "longitude": 105.7 + rng.normal(size=len(tf)) * 1e-5,
                          "altitude": np.full(len(tf), 10.0),
                          "position_covariance": np.zeros((len(tf), 9)), "position_covariance_type": 0,
                          "frame_id": "gps"})
        w.add_metadata("insgps.sources", {"imu": "x.bp3010"})
    return path


def _messages(path) -> dict[tuple[str, int, int], bytes]:
    """(topic, log_time, sequence) -> data, read by mcap's own reader with CRC validation."""
    out = {}
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False):
            out[(channel.topic, msg.log_time, msg.sequence)] = msg.data
    return out


def _chunk_offsets(data: bytes) -> list[int]:
    """File offsets of the chunk records (walking the top-level records)."""
    pos, out = 8, []
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == OP_CHUNK:
            out.append(pos)
        pos += 9 + length
    return out


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    p = _write(tmp_path_factory.mktemp("doc") / "good.mcap")
    return p, p.read_bytes(), _messages(p)


def test_healthy_file(original, capsys):
    path, data, msgs = original
    d = diagnose(path)
    assert d.healthy and d.has_summary and d.messages == len(msgs)
    assert {c.topic: c.messages for c in d.channels} == {"/imu/raw": 3000, "/gps/fix": 47}
    assert main(["doctor", str(path)]) == 0


def test_truncation_everywhere_salvages_the_prefix(original, tmp_path):
    path, data, msgs = original
    chunks = _chunk_offsets(data)
    assert len(chunks) > 8
    per_chunk = []
    for b in iter_batches(path):
        length = struct.unpack_from("<Q", data, b.offset + 1)[0]
        per_chunk.append((b.offset, b.offset + 9 + length, sum(len(m) for m in b.messages.values())))
    cuts = sorted(set([c + d for c in chunks for d in (-1, 0, 9)] +
                      list(np.linspace(9, len(data) - 1, 20).astype(int))))
    for cut in cuts:
        bad = tmp_path / "cut.mcap"
        bad.write_bytes(data[:cut])
        d = diagnose(bad)  # must not raise: a truncated file is a diagnosis, not a crash
        assert not d.healthy
        out = tmp_path / "rec.mcap"
        r = recover(bad, out)
        got = _messages(out)  # the salvaged file is valid MCAP (CRCs checked by mcap)
        assert r.messages_written == len(got)
        for k, v in got.items():  # nothing silently changed
            assert msgs[k] == v
        # exactly the messages of the chunks that end before the cut are recovered
        expected = sum(n for off, end, n in per_chunk if end <= cut)
        assert r.messages_written == expected, (cut, r.messages_written, expected)
        assert bad.read_bytes() == data[:cut]  # the input is never modified


def test_bit_flips_in_compressed_chunks_are_never_silent(original, tmp_path):
    path, data, msgs = original
    rng = np.random.default_rng(11)
    chunks = _chunk_offsets(data)
    lost_total = 0
    for _ in range(20):
        c = int(rng.choice(chunks))
        length = struct.unpack_from("<Q", data, c + 1)[0]
        pos = c + 9 + int(rng.integers(40, length))  # inside the chunk body (compressed records)
        flipped = bytearray(data)
        flipped[pos] ^= 1 << int(rng.integers(0, 8))
        bad = tmp_path / "flip.mcap"
        bad.write_bytes(bytes(flipped))
        d = diagnose(bad)
        assert not d.healthy, f"flip at {pos} not detected"
        r = recover(bad, tmp_path / "rec.mcap")
        got = _messages(tmp_path / "rec.mcap")
        for k, v in got.items():
            assert msgs[k] == v, f"silent corruption after a flip at byte {pos}"
        lost_total += len(msgs) - len(got)
        assert r.messages_written == len(got) < len(msgs)
    assert lost_total > 0


def test_huge_record_length_and_garbage(original, tmp_path, capsys):
    path, data, msgs = original
    c = _chunk_offsets(data)[3]
    bad = bytearray(data)
    bad[c + 1 : c + 9] = struct.pack("<Q", 1 << 62)
    p = tmp_path / "huge.mcap"
    p.write_bytes(bytes(bad))
    d = diagnose(p)
    assert not d.healthy and any("past the end" in why or "length" in why for _, why in d.problems)
    rc = main(["doctor", str(p)])
    assert rc == 1
    p2 = tmp_path / "garbage.mcap"
    p2.write_bytes(b"not an mcap file at all" * 10)
    rc = main(["doctor", str(p2)])
    err = capsys.readouterr().err
    assert rc != 0 and "garbage.mcap" in err


def test_missing_summary_is_rebuilt(original, tmp_path):
    path, data, msgs = original
    rec = read_recording(path)
    assert rec.report.has_summary
    # cut right after the last chunk's message indexes: no DataEnd, no summary, no footer
    last = _chunk_offsets(data)[-1]
    pos = last
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        if op not in (OP_CHUNK, 0x07):
            break
        pos += 9 + length
    p = tmp_path / "nosummary.mcap"
    p.write_bytes(data[:pos])
    out = tmp_path / "rebuilt.mcap"
    recover(p, out)
    assert _messages(out) == msgs
    assert diagnose(out).healthy and diagnose(out).has_summary


def test_out_of_order_times_are_reported(tmp_path):
    from mcap.writer import Writer

    p = tmp_path / "ooo.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("raw", "", b"")
        cid = w.register_channel("/x", "", sid)
        for t in (3, 1, 2, 5, 4):
            w.add_message(cid, log_time=t, data=b"x", publish_time=t)
        w.finish()
    d = diagnose(p)
    assert not d.healthy and d.channels[0].out_of_order == 2


def test_recover_refuses_to_overwrite_its_input(original):
    path, _, _ = original
    with pytest.raises(InsgpsError):
        recover(path, path)
