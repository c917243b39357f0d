"""MCAP writer and reader against mcap's own reader/writer, Rerun's reader and raw bytes."""

from __future__ import annotations

import io
import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from pipeline.errors import RecordingError
from pipeline.mcap.recording import ChannelMessages, ReadReport
from pipeline.mcap.reader import iter_batches, read_recording
from pipeline.mcap.writer import McapBulkWriter

T0 = 1_700_000_000_000_000_000
IMU_FIELDS = ("dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_m_per_s", "dv_y_m_per_s", "dv_z_m_per_s")


def _imu_columns(n, rng):
    cols = {f: np.round(rng.normal(0, 1e-3, n) / 2.5e-6) * 2.5e-6 for f in IMU_FIELDS}
    cols["dt_s"] = np.full(n, 1 / 64)
    cols["counter"] = (np.arange(n) % 256).astype(np.uint32)
    cols["status"] = np.where(np.arange(n) % 97 == 0, 1, 0).astype(np.uint32)
    return cols


def _fix_columns(n, rng):
    return {
        "latitude": 45.5 + np.cumsum(rng.normal(0, 1e-5, n)),
        "longitude": -73.6 + np.cumsum(rng.normal(0, 1e-5, n)),
        "altitude": 30 + rng.normal(0, 1, n),
        "position_covariance": np.tile(np.diag([4.0, 4.0, 9.0]).ravel(), (n, 1)),
        "position_covariance_type": 2,
        "frame_id": "gps",
    }


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    """A small recording: 3000 IMU messages, 47 fixes, 3 log events, metadata, 16 KiB chunks."""
    rng = np.random.default_rng(0)
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    n = 3000
    t_imu = T0 + np.arange(1, n + 1, dtype=np.int64) * 15_625_000
    t_fix = T0 + np.arange(1, 48, dtype=np.int64) * 1_000_000_000
    imu, fix = _imu_columns(n, rng), _fix_columns(47, rng)
    logs = [Log(message=f"event {i}", level=Log.INFO, name="insgps") for i in range(3)]
    t_log = T0 + np.array([1_500_000_000, 20_000_000_000, 40_000_000_001])
    for m, t in zip(logs, t_log):
        m.timestamp.seconds, m.timestamp.nanos = divmod(int(t), 10**9)
    with McapBulkWriter(path, chunk_size=16 * 1024) as w:
        ci = w.add_channel("/imu/raw", "insgps.ImuIncrements", metadata={"frame_id": "imu"})
        cf = w.add_channel("/gps/fix", "foxglove.LocationFix", metadata={"altitude": "ellipsoidal height WGS84, m"})
        cl = w.add_channel("/nav/events", "foxglove.Log")
        w.write(ci, t_imu, imu)
        w.write(cf, t_fix, fix)
        w.write_messages(cl, t_log, logs)
        w.add_metadata("provenance", {"version": "0.1.0", "input_sha256": "ab" * 32})
    return {"path": path, "t_imu": t_imu, "t_fix": t_fix, "t_log": t_log, "imu": imu, "fix": fix, "logs": logs}


def test_mcap_reader_decodes_our_file(sample):
    with open(sample["path"], "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary.statistics.message_count == 3000 + 47 + 3
        assert summary.statistics.channel_message_counts == {1: 3000, 2: 47, 3: 3}
        assert summary.statistics.chunk_count == len(summary.chunk_indexes) > 10
        assert summary.statistics.message_start_time == sample["t_imu"][0]
        assert {c.topic: c.metadata for c in summary.channels.values()}["/imu/raw"] == {"frame_id": "imu"}
        got = {"/imu/raw": [], "/gps/fix": [], "/nav/events": []}
        times = []
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            got[channel.topic].append((message.log_time, message.publish_time, message.sequence, decoded))
            times.append(message.log_time)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta == {"provenance": {"version": "0.1.0", "input_sha256": "ab" * 32}}
    assert (np.diff(times) >= 0).all()  # merged by log time across channels
    imu = got["/imu/raw"]
    assert [x[0] for x in imu] == sample["t_imu"].tolist()
    assert [x[1] for x in imu] == sample["t_imu"].tolist()
    assert [x[2] for x in imu] == list(range(3000))
    for f in IMU_FIELDS + ("dt_s", "counter", "status"):
        assert [getattr(x[3], f) for x in imu] == sample["imu"][f].tolist()
    assert [x[3].t_ns for x in imu] == sample["t_imu"].tolist()
    fixes = [x[3] for x in got["/gps/fix"]]
    assert [m.latitude for m in fixes] == sample["fix"]["latitude"].tolist()
    assert [m.timestamp.seconds * 10**9 + m.timestamp.nanos for m in fixes] == sample["t_fix"].tolist()
    assert all(list(m.position_covariance) == [4.0, 0, 0, 0, 4.0, 0, 0, 0, 9.0] for m in fixes)
    assert [x[3].SerializeToString() for x in got["/nav/events"]] == [m.SerializeToString() for m in sample["logs"]]
    assert [x[3].message for x in got["/nav/events"]] == ["event 0", "event 1", "event 2"]


def test_crcs_and_indexes_checked_from_raw_bytes(sample):
    data = Path(sample["path"]).read_bytes()
    assert data[:8] == data[-8:] == b"\x89MCAP0\r\n"
    op, ln, summary_start, summary_offset_start, summary_crc = struct.unpack("<BQQQI", data[-8 - 29 : -8])
    assert (op, ln) == (0x02, 20)
    # DataEnd immediately precedes the summary: its CRC covers every byte before it
    de_op, de_len, data_crc = struct.unpack("<BQI", data[summary_start - 13 : summary_start])
    assert (de_op, de_len) == (0x0F, 4)
    assert data_crc == zlib.crc32(data[: summary_start - 13]) != 0
    assert summary_crc == zlib.crc32(data[summary_start : len(data) - 8 - 4])
    # summary offsets point at groups of the right opcode
    pos, groups = summary_offset_start, {}
    while data[pos] == 0x0E:
        body_len = struct.unpack("<Q", data[pos + 1 : pos + 9])[0]
        g_op, g_start, g_len = struct.unpack("<BQQ", data[pos + 9 : pos + 9 + 17])
        assert data[g_start] == g_op
        groups[g_op] = g_len
        pos += 9 + body_len
    assert set(groups) == {0x03, 0x04, 0x0B, 0x08, 0x0D}
    # every message index entry points at a message record with that channel and log time
    import zstandard

    checked = 0
    chunk = None
    for rec in StreamReader(io.BytesIO(data), skip_magic=False, emit_chunks=True).records:
        name = type(rec).__name__
        if name == "Chunk":
            assert rec.compression == "zstd"
            chunk = zstandard.ZstdDecompressor().decompress(rec.data, max_output_size=rec.uncompressed_size)
            assert zlib.crc32(chunk) == rec.uncompressed_crc
        elif name == "MessageIndex":
            for ts, off in rec.records:
                op, _, ch, _, log = struct.unpack("<BQHIQ", chunk[off : off + 23])
                assert (op, ch, log) == (0x05, rec.channel_id, ts)
                checked += 1
    assert checked == 3050


def _mcap_reference(path):
    """Per topic: (log_time, publish_time, sequence, data) in file order, by mcap's reader."""
    out = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, message.publish_time, message.sequence, message.data))
    return out


def _ours(rec):
    out = {}
    for cid, m in rec.messages_by_channel.items():
        if len(m):
            out[rec.channels[cid].topic] = [
                (int(m.log_time[i]), int(m.publish_time[i]), int(m.sequence[i]), m.message(i)) for i in range(len(m))
            ]
    return out


def test_our_reader_equals_mcap_reader_on_our_file(sample):
    rec = read_recording(sample["path"])
    assert rec.report.complete and rec.report.problems == [] and rec.report.has_summary
    assert _ours(rec) == _mcap_reference(sample["path"])
    assert rec.metadata["provenance"]["version"] == "0.1.0"
    # the caller's value is kept, the standard keys it did not give are added
    assert rec.channel("/gps/fix").metadata == {"altitude": "ellipsoidal height WGS84, m",
                                                "position_covariance": "ENU, m^2, row-major 3x3"}
    assert rec.schema_of("/imu/raw").name == "insgps.ImuIncrements"


@pytest.mark.parametrize("compression,chunked", [("zstd", True), ("lz4", True), ("none", True), ("none", False)])
def test_our_reader_reads_mcap_writer_files(tmp_path, compression, chunked):
    from mcap.writer import CompressionType, Writer

    path = tmp_path / f"ref_{compression}_{chunked}.mcap"
    rng = np.random.default_rng(5)
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=4096, compression=getattr(CompressionType, compression.upper()), use_chunking=chunked)
        w.start(profile="", library="test")
        sid = w.register_schema("demo.Json", "jsonschema", b"{}")
        a = w.register_channel("/a", "json", sid, metadata={"k": "v"})
        b = w.register_channel("/b", "raw-bytes", 0)
        for i in range(700):
            ch = a if rng.random() < 0.6 else b
            data = json.dumps({"i": i}).encode() if ch == a else rng.bytes(int(rng.integers(0, 40)))
            w.add_message(ch, log_time=T0 + int(rng.integers(0, 10**9)), data=data,
                          publish_time=T0 + i, sequence=int(rng.integers(0, 2**32)))
        w.add_metadata("m", {"x": "y"})
        w.finish()
    rec = read_recording(path)
    assert rec.report.complete, rec.report.problems
    assert _ours(rec) == _mcap_reference(path)
    assert rec.metadata == {"m": {"x": "y"}}
    assert rec.channel("/a").metadata == {"k": "v"}
    assert rec.schemas[rec.channel("/a").schema_id].encoding == "jsonschema"


def test_copy_channels_keeps_records_unchanged(sample, tmp_path):
    rec = read_recording(sample["path"])
    out = tmp_path / "copy.mcap"
    with McapBulkWriter(out) as w:
        for ch in rec.channels.values():
            w.copy_channel(rec, ch.topic)
        extra = w.add_channel("/nav/mode", "insgps.Mode")
        w.write(extra, sample["t_fix"], {"mode": 0, "gps_available": 1})
    back = read_recording(out)
    ref = _ours(rec)
    new = _ours(back)
    assert {k: new[k] for k in ref} == ref
    assert len(new["/nav/mode"]) == 47
    for topic in ref:
        assert back.schema_of(topic).data == rec.schema_of(topic).data
        assert back.channel(topic).metadata == rec.channel(topic).metadata
    assert _mcap_reference(out) == new


def test_merge_by_log_time_is_stable(tmp_path):
    path = tmp_path / "order.mcap"
    with McapBulkWriter(path) as w:
        a = w.add_channel("/a", "insgps.Mode")
        b = w.add_channel("/b", "insgps.Mode")
        w.write(a, np.array([10, 20, 30]), {"mode": np.array([0, 1, 2]), "gps_available": 0})
        w.write(b, np.array([5, 20, 40]), {"mode": np.array([3, 4, 5]), "gps_available": 0})
        w.write(a, np.array([20]), {"mode": 6, "gps_available": 0})
    order = []
    for rec in StreamReader(open(path, "rb")).records:
        if type(rec).__name__ == "Message":
            order.append((rec.log_time, rec.channel_id, rec.sequence))
    # sequences count per channel in call order; equal log times keep the order of the calls
    assert order == [(5, 2, 0), (10, 1, 0), (20, 1, 1), (20, 2, 1), (20, 1, 3), (30, 1, 2), (40, 2, 2)]


def _chunk_spans(path):
    with open(path, "rb") as f:
        return sorted((c.chunk_start_offset, c.chunk_start_offset + c.chunk_length) for c in make_reader(f).get_summary().chunk_indexes)


def _messages_before(data: bytes):
    """mcap's StreamReader on damaged bytes: the messages it yields before failing."""
    got = []
    try:
        for rec in StreamReader(io.BytesIO(data), skip_magic=False).records:
            if type(rec).__name__ == "Message":
                got.append((rec.channel_id, rec.log_time, rec.sequence, rec.data))
    except Exception:
        pass
    return got


def _flat(rec):
    out = []
    for cid, m in rec.messages_by_channel.items():
        out += [(cid, int(m.log_time[i]), int(m.sequence[i]), m.message(i)) for i in range(len(m))]
    return sorted(out)


def test_truncated_file_error_and_salvage(sample, tmp_path):
    data = Path(sample["path"]).read_bytes()
    spans = _chunk_spans(sample["path"])
    cuts = [spans[3][0] + 100, spans[5][1], len(data) - 20, 30]
    for cut in cuts:
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        with pytest.raises(RecordingError) as e:
            read_recording(p)
        assert e.value.offset is not None and 0 <= e.value.offset <= cut
        assert str(p) in str(e.value)
        rec = read_recording(p, salvage=True)
        assert not rec.report.complete and rec.report.problems
        expected = sorted(_messages_before(data[:cut]))
        assert _flat(rec) == expected
        complete_chunks = sum(1 for a, b in spans if b <= cut)
        assert rec.report.chunks == complete_chunks
    assert len(_flat(read_recording(tmp_path / f"cut{cuts[2]}.mcap", salvage=True))) == 3050


def test_corrupt_chunk_is_reported_and_skipped_in_salvage(sample, tmp_path):
    data = bytearray(Path(sample["path"]).read_bytes())
    spans = _chunk_spans(sample["path"])
    a, b = spans[2]
    data[(a + b) // 2] ^= 0x10
    p = tmp_path / "flip.mcap"
    p.write_bytes(bytes(data))
    with pytest.raises(RecordingError) as e:
        read_recording(p)
    assert e.value.offset == a
    rec = read_recording(p, salvage=True)
    full = _flat(read_recording(sample["path"]))
    got = _flat(rec)
    assert set(got) < set(full)
    with open(sample["path"], "rb") as f:
        lost_chunk = [c for c in make_reader(f).get_summary().chunk_indexes if c.chunk_start_offset == a][0]
    lost = {x for x in full if lost_chunk.message_start_time <= x[1] <= lost_chunk.message_end_time}
    assert set(got) == set(full) - lost
    assert any(off == a for off, _ in rec.report.problems)


def test_not_mcap_and_missing(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not an mcap file")
    with pytest.raises(RecordingError) as e:
        read_recording(p)
    assert e.value.offset == 0
    with pytest.raises(RecordingError):
        read_recording(tmp_path / "missing.mcap")


def test_time_window_topics_and_batches(sample):
    full = read_recording(sample["path"])
    start, end = T0 + 10_000_000_000, T0 + 20_000_000_000
    win = read_recording(sample["path"], start_ns=start, end_ns=end)
    assert win.report.chunks_skipped > 0
    for cid, m in full.messages_by_channel.items():
        keep = (m.log_time >= start) & (m.log_time < end)
        w = win.messages_by_channel[cid]
        assert w.log_time.tolist() == m.log_time[keep].tolist()
        assert [w.message(i) for i in range(len(w))] == [m.message(i) for i in np.flatnonzero(keep)]
    only = read_recording(sample["path"], topics=["/gps/fix"])
    assert {only.channels[c].topic for c, m in only.messages_by_channel.items() if len(m)} == {"/gps/fix"}
    report = ReadReport()
    parts = {}
    for batch in iter_batches(sample["path"], report=report):
        for cid, m in batch.messages.items():
            parts.setdefault(cid, []).append(m)
    assert report.complete and report.chunks == len(_chunk_spans(sample["path"]))
    for cid, m in full.messages_by_channel.items():
        c = ChannelMessages.concat(parts[cid])
        assert c.data.tobytes() == m.data[m.offsets[0] : m.offsets[-1]].tobytes()
        assert (c.offsets - c.offsets[0]).tolist() == (m.offsets - m.offsets[0]).tolist()
        assert c.sequence.tolist() == m.sequence.tolist()


def test_atomic_writer_leaves_nothing_on_error(tmp_path):
    out = tmp_path / "never.mcap"
    with pytest.raises(RuntimeError):
        with McapBulkWriter(out) as w:
            ch = w.add_channel("/nav/mode", "insgps.Mode")
            w.write(ch, np.array([1, 2]), {"mode": 0, "gps_available": 0})
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_bad_input(tmp_path):
    with McapBulkWriter(tmp_path / "x.mcap") as w:
        ch = w.add_channel("/m", "insgps.Mode")
        with pytest.raises(ValueError):
            w.write(ch, np.array([-1]), {"mode": 0, "gps_available": 0})
        with pytest.raises(TypeError):
            w.write(ch, np.array([1.5]), {"mode": 0, "gps_available": 0})
        with pytest.raises(ValueError):
            w.write_encoded(ch, np.array([1, 2]), np.zeros(4, np.uint8), np.array([0, 2, 9]))
        with pytest.raises(ValueError):
            w.write(99, np.array([1]), {})
        with pytest.raises(ValueError):
            w.add_channel("/m", "insgps.Mode")
        log = w.add_channel("/log", "foxglove.Log")
        with pytest.raises(TypeError):
            w.write(log, np.array([1]), {"message": ["x"]})
    assert read_recording(tmp_path / "x.mcap").report.complete


def test_rerun_reads_our_file_with_fixes_as_geopoints(sample):
    import pyarrow as pa
    import rerun.chunk as rc

    rows, lat_lon = {}, []
    for chunk in rc.McapReader(sample["path"]).stream().to_chunks():
        entity = str(chunk.entity_path)
        rows[entity] = rows.get(entity, 0) + chunk.num_rows
        rb = chunk.to_record_batch()
        if entity == "/gps/fix" and "GeoPoints:positions" in rb.schema.names:
            for cell in rb.column("GeoPoints:positions").to_pylist():
                if cell:
                    lat_lon.extend(cell)
    assert isinstance(pa.__version__, str)
    want = list(zip(sample["fix"]["latitude"], sample["fix"]["longitude"]))
    assert len(lat_lon) == 47
    assert np.allclose(np.array(lat_lon, dtype=float), np.array(want), rtol=0, atol=1e-12)
    assert rows["/imu/raw"] >= 3000


# --------------------------------------------------------------------------------------------
# message indexes, explicit channel ids, verbatim chunk copies


def _check_indexes(path):
    """From the raw bytes: every message record of every chunk is listed exactly once in the
    message index of its channel (right log time and offset, in chunk order), the chunk index
    points at the chunk and at those index records, and the Statistics count every message.
    Returns the number of messages found."""
    import lz4.frame
    import zstandard

    data = Path(path).read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    total, per_channel = 0, {}
    for ci in summary.chunk_indexes:
        p = ci.chunk_start_offset
        assert data[p] == 0x06 and ci.chunk_length == 9 + struct.unpack("<Q", data[p + 1 : p + 9])[0]
        t0, t1, usize, crc, n = struct.unpack("<QQQII", data[p + 9 : p + 9 + 32])
        comp_name = data[p + 41 : p + 41 + n].decode()
        (clen,) = struct.unpack("<Q", data[p + 41 + n : p + 49 + n])
        comp = data[p + 49 + n : p + 49 + n + clen]
        raw = {"lz4": lambda b: lz4.frame.decompress(b), "zstd": lambda b: zstandard.ZstdDecompressor().decompress(
            b, max_output_size=usize), "": lambda b: b}[comp_name](comp)
        assert len(raw) == usize and zlib.crc32(raw) == crc
        assert (ci.message_start_time, ci.message_end_time, ci.compression) == (t0, t1, comp_name)
        # all message records of the chunk, walked from the start
        recs, q = [], 0
        while q < len(raw):
            op, ln = struct.unpack("<BQ", raw[q : q + 9])
            if op == 0x05:
                ch, _, log = struct.unpack("<HIQ", raw[q + 9 : q + 23])
                recs.append((ch, log, q))
            q += 9 + ln
        assert q == len(raw)
        want = {}
        for ch, log, q in recs:
            want.setdefault(ch, []).append((log, q))
        got = {}
        for ch, off in ci.message_index_offsets.items():
            op, ln, cid, alen = struct.unpack("<BQHI", data[off : off + 15])
            assert (op, cid, ln, alen % 16) == (0x07, ch, 6 + alen, 0)
            got[ch] = list(struct.iter_unpack("<QQ", data[off + 15 : off + 15 + alen]))
        assert got == want
        assert ci.message_index_length == sum(15 + 16 * len(v) for v in want.values())
        if recs:
            assert t0 <= min(r[1] for r in recs) and max(r[1] for r in recs) <= t1
        total += len(recs)
        for ch, v in want.items():
            per_channel[ch] = per_channel.get(ch, 0) + len(v)
    st = summary.statistics
    assert st.message_count == total and st.chunk_count == len(summary.chunk_indexes)
    assert {c: k for c, k in st.channel_message_counts.items() if k} == per_channel
    return total


@pytest.mark.parametrize("compression", ["lz4", "zstd", ""])
def test_message_indexes_of_interleaved_channels_with_explicit_ids(tmp_path, compression):
    rng = np.random.default_rng(11)
    path = tmp_path / f"many_{compression or 'none'}.mcap"
    sent = {}
    with McapBulkWriter(path, compression=compression, chunk_size=8 * 1024) as w:
        ids = [w.add_channel("/c300", "insgps.Mode", channel_id=300), w.add_channel("/c0", "insgps.Mode", channel_id=0),
               w.add_channel("/auto", "insgps.Mode"), w.add_channel("/c7", "insgps.Mode", channel_id=7)]
        assert ids == [300, 0, 301, 7]
        with pytest.raises(ValueError):
            w.add_channel("/again", "insgps.Mode", channel_id=7)
        for flush in range(3):
            for cid in ids:
                n = int(rng.integers(1, 400))
                t = T0 + np.sort(rng.integers(0, 10**10, n))
                mode = rng.integers(0, 5, n).astype(np.uint32)
                w.write(cid, t, {"mode": mode, "gps_available": 1})
                sent.setdefault(cid, []).append((t, mode))
            w.flush()
    assert _check_indexes(path) == sum(len(t) for v in sent.values() for t, _ in v)
    rec = read_recording(path)
    assert _ours(rec) == _mcap_reference(path)
    from pipeline.mcap.protocodec import codec_for

    codec = codec_for("insgps.Mode")
    for cid, parts in sent.items():
        m = rec.messages_by_channel[cid]
        assert m.log_time.tolist() == np.concatenate([t for t, _ in parts]).tolist()
        assert codec.decode(m.data, m.offsets)["mode"].tolist() == np.concatenate([v for _, v in parts]).tolist()


def _copy_by_chunks(src, out, between=None):
    """Copy ``src`` chunk by chunk (channels under their ids, then its metadata);
    ``between(writer, batch)`` runs after each chunk."""
    from pipeline.mcap.reader import open_batches

    stream = open_batches(src, raw_chunks=True)
    with McapBulkWriter(out) as w:
        done = set()
        for batch in stream:
            for cid in sorted(set(batch.chunk.channel.tolist()) - done):
                ch = stream.channels[cid]
                assert w.copy_channel_record(stream.schemas.get(ch.schema_id), ch, same_id=True) == cid
                done.add(cid)
            w.copy_chunk(batch)
            if between is not None:
                between(w, batch)
        for name, md in stream.metadata_records:
            w.add_metadata(name, md)


def test_copy_chunk_reproduces_our_file_byte_for_byte(sample, tmp_path):
    # the sample: three channels, the metadata record, then the chunks (written at close)
    from pipeline.mcap.reader import open_batches

    head = read_recording(sample["path"], topics=[])
    out = tmp_path / "copy.mcap"
    with McapBulkWriter(out) as w:
        for cid in sorted(head.channels):
            ch = head.channels[cid]
            w.copy_channel_record(head.schemas.get(ch.schema_id), ch, same_id=True)
        for name, md in head.metadata_records:
            w.add_metadata(name, md)
        for batch in open_batches(sample["path"], raw_chunks=True):
            w.copy_chunk(batch)
    assert out.read_bytes() == Path(sample["path"]).read_bytes()


def test_copy_chunk_beside_new_messages(sample, tmp_path):
    out = tmp_path / "mixed.mcap"
    state = {}
    t_new = []

    def between(w, batch):
        if "cid" not in state:
            state["cid"] = w.add_channel("/nav/mode", "insgps.Mode")
        t = np.array([batch.chunk.message_end_time + 1], dtype=np.int64)
        t_new.append(int(t[0]))
        w.write(state["cid"], t, {"mode": 2, "gps_available": 1})

    _copy_by_chunks(sample["path"], out, between)
    src, back = read_recording(sample["path"]), read_recording(out)
    ref, got = _ours(src), _ours(back)
    assert {k: got[k] for k in ref} == ref
    assert [x[0] for x in got["/nav/mode"]] == t_new and [x[2] for x in got["/nav/mode"]] == list(range(len(t_new)))
    assert _mcap_reference(out) == got  # mcap's reader, CRCs validated
    assert _check_indexes(out) == 3000 + 47 + 3 + len(t_new)
    rs = read_recording(out).report
    assert rs.complete and rs.chunks == 2 * src.report.chunks


@pytest.mark.parametrize("threads", [1, 2])
def test_copy_chunk_after_flushed_chunks_keeps_the_queue(sample, tmp_path, threads):
    """``after_queued=False``: queued messages stay queued (their chunks come with the next
    flush); a chunk copied while flushed chunks still compress on the threads goes after
    them. One file whatever the threads."""
    from pipeline.mcap.reader import open_batches

    def write(out, threads):
        stream = open_batches(sample["path"], raw_chunks=True)
        t_new = []
        with McapBulkWriter(out, compression="lz4", threads=threads, chunk_size=200) as w:
            head = read_recording(sample["path"], topics=[])
            for cid in sorted(head.channels):
                ch = head.channels[cid]
                w.copy_channel_record(head.schemas.get(ch.schema_id), ch, same_id=True)
            nav = w.add_channel("/nav/mode", "insgps.Mode")
            for k, batch in enumerate(stream):
                t = np.arange(batch.chunk.message_start_time, batch.chunk.message_end_time, 10**8, dtype=np.int64)
                w.write(nav, t, {"mode": k % 3, "gps_available": 1})
                t_new.extend(t.tolist())
                if k % 2 == 0:
                    w.flush()  # these chunks compress (threads) while the copy is queued
                pending = w.pending_bytes
                w.copy_chunk(batch, after_queued=False)
                assert w.pending_bytes == pending
        return t_new

    out = tmp_path / f"t{threads}.mcap"
    t_new = write(out, threads)
    src, back = read_recording(sample["path"]), read_recording(out)
    got = _ours(back)
    assert {k: got[k] for k in _ours(src)} == _ours(src)
    assert [x[0] for x in got["/nav/mode"]] == t_new
    assert _mcap_reference(out) == got
    assert _check_indexes(out) == 3000 + 47 + 3 + len(t_new)
    if threads == 2:
        write(tmp_path / "t1.mcap", 1)
        assert out.read_bytes() == (tmp_path / "t1.mcap").read_bytes()


def test_copy_chunk_refuses_what_it_cannot_copy(sample, tmp_path):
    from mcap.writer import Writer

    from pipeline.mcap.reader import open_batches

    ref = tmp_path / "ref.mcap"
    with open(ref, "wb") as f:  # mcap's Writer puts Schema / Channel records inside its chunks
        mw = Writer(f)
        mw.start(profile="", library="test")
        c = mw.register_channel("/a", "raw-bytes", 0)
        for i in range(10):
            mw.add_message(c, log_time=T0 + i, data=b"x", publish_time=T0 + i)
        mw.finish()
    with McapBulkWriter(tmp_path / "x.mcap") as w:
        stream = open_batches(ref, raw_chunks=True)
        batch = next(iter(stream))
        assert batch.chunk is not None and not batch.chunk.messages_only
        w.copy_channel_record(None, stream.channels[c], same_id=True)
        with pytest.raises(ValueError, match="other than messages"):
            w.copy_chunk(batch)
        ours = list(iter_batches(sample["path"], raw_chunks=True))
        with pytest.raises(ValueError, match="'/imu/raw' in the source, '/a'"):
            w.copy_chunk(ours[0])  # channel 1 is /a here
        assert next(iter(iter_batches(sample["path"]))).chunk is None
        with pytest.raises(ValueError, match="no raw chunk"):
            w.copy_chunk(next(iter(iter_batches(sample["path"]))))
    with McapBulkWriter(tmp_path / "y.mcap") as w:
        with pytest.raises(ValueError, match="not registered in this writer"):
            w.copy_chunk(ours[0])
        w.add_channel("/imu/raw", "insgps.Mode", metadata={"frame_id": "imu"})  # same id and topic, another schema
        with pytest.raises(ValueError, match="schema"):
            w.copy_chunk(ours[0])


@pytest.mark.parametrize("compression", ["lz4", "zstd", ""])
def test_threaded_chunk_compression_writes_the_same_bytes(sample, tmp_path, compression):
    # several chunks per flush, compressed on two threads while the caller goes on (and
    # written by the writer thread, waited for by the next flush or the next other record):
    # the file is the one-thread file
    # byte for byte (and valid for mcap's reader), offsets and data-section CRC included
    outs = []
    for threads in (1, 2):
        rng = np.random.default_rng(5)
        out = tmp_path / f"t{threads}.mcap"
        with McapBulkWriter(out, compression=compression, chunk_size=8 * 1024, threads=threads) as w:
            ci = w.add_channel("/imu/raw", "insgps.ImuIncrements")
            cf = w.add_channel("/gps/fix", "foxglove.LocationFix")
            w.write(ci, sample["t_imu"], sample["imu"])
            w.write(cf, sample["t_fix"], sample["fix"])
            w.flush()
            w.add_metadata("between", {"k": "v"})  # after chunks still compressing
            w.write(cf, sample["t_fix"] + 10**11, sample["fix"])
            w.flush()
            # the last flush (by close) leaves its chunks in flight before DataEnd
            w.write(ci, sample["t_imu"] + 10**11, _imu_columns(len(sample["t_imu"]), rng))
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]
    with open(tmp_path / "t2.mcap", "rb") as f:
        n = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
    assert n == 2 * len(sample["t_imu"]) + 2 * len(sample["t_fix"])
    assert read_recording(tmp_path / "t2.mcap").report.chunks > 10
    with open(tmp_path / "t2.mcap", "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["between"] == {"k": "v"}


@pytest.mark.parametrize("threads", [1, 2])
def test_write_failure_on_the_writer_thread(sample, tmp_path, monkeypatch, threads):
    # with threads the chunks are written by the writer thread: its ENOSPC reaches the
    # caller as the output's error (naming the file), and nothing is left behind
    import os

    from failing_file import FailingFile

    import pipeline.mcap.atomic as atomic
    from pipeline.errors import OutputError

    files = []
    real = os.fdopen

    def fdopen(fd, mode="r", *a, **k):
        files.append(FailingFile(real(fd, mode, *a, **k), 200_000, once=True))
        return files[-1]

    monkeypatch.setattr(atomic.os, "fdopen", fdopen)
    out = tmp_path / "full.mcap"
    with pytest.raises(OutputError, match="disk full") as ei:
        with McapBulkWriter(out, compression="lz4", chunk_size=8 * 1024, threads=threads) as w:
            ci = w.add_channel("/imu/raw", "insgps.ImuIncrements")
            for k in range(40):
                w.write(ci, sample["t_imu"] + k * 10**11, sample["imu"])
                w.flush()
    assert str(out) in str(ei.value)
    assert list(tmp_path.iterdir()) == []
    writers = files[0].threads
    assert writers == ({"MainThread"} if threads == 1 else {"MainThread", "insgps-write_0"})


def test_abort_with_writes_queued_leaves_nothing(sample, tmp_path):
    # an exception in the caller while chunks are still compressing / queued for the writer
    # thread: the thread stops before the file is removed, nothing appears, and the error is
    # the caller's
    out = tmp_path / "never.mcap"
    with pytest.raises(RuntimeError, match="boom"):
        with McapBulkWriter(out, compression="zstd", chunk_size=8 * 1024, threads=2) as w:
            ci = w.add_channel("/imu/raw", "insgps.ImuIncrements")
            for k in range(3):
                w.write(ci, sample["t_imu"] + k * 10**11, sample["imu"])
                w.flush()
            assert w._inflight  # the last flush's chunks are in flight
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_a_pass_hashes_the_whole_file(sample, tmp_path):
    import hashlib

    from pipeline.mcap.reader import open_batches

    data = Path(sample["path"]).read_bytes()
    cases = {"intact": data, "trailing bytes": data + b"\0" * 12345}
    spans = _chunk_spans(sample["path"])
    cases["truncated (salvage)"] = data[: spans[5][1] + 7]
    for name, blob in cases.items():
        p = tmp_path / "h.mcap"
        p.write_bytes(blob)
        salvage = name.endswith("(salvage)")
        for topics in (None, ["/gps/fix"]):
            stream = open_batches(p, topics=topics, hash_file=True, salvage=salvage)
            assert stream.sha256 is None
            n = sum(len(m) for b in stream for m in b.messages.values())
            assert n > 0
            assert stream.sha256 == hashlib.sha256(blob).hexdigest(), name
    assert open_batches(p).sha256 is None


def _batches_flat(stream):
    out = []
    for b in stream:
        for cid, m in sorted(b.messages.items()):
            out.append((b.offset, cid, m.log_time.tolist(), bytes(m.data[m.offsets[0]:m.offsets[-1]])))
    return out


def test_chunk_cache_second_pass_decompresses_nothing(sample, tmp_path, monkeypatch):
    import shutil

    from pipeline.mcap import scanner
    from pipeline.mcap.reader import ChunkCache, open_batches
    from pipeline.mcap.summary import summary_chunk_bytes

    p = tmp_path / "c.mcap"
    shutil.copy(sample["path"], p)
    with open(p, "rb") as f:
        idx = make_reader(f).get_summary().chunk_indexes
    assert summary_chunk_bytes(p) == sum(c.uncompressed_size for c in idx) and len(idx) > 3
    calls = []
    real = scanner._decompress
    monkeypatch.setattr(scanner, "_decompress", lambda *a: (calls.append(1), real(*a))[1])
    plain = _batches_flat(open_batches(p))
    n_chunks = len(calls)
    assert n_chunks == len(idx)
    calls.clear()

    cache = ChunkCache(p)
    assert cache.filling
    first = _batches_flat(open_batches(p, topics=["/gps/fix"], chunk_cache=cache))
    assert len(calls) == n_chunks and cache.bytes_held == summary_chunk_bytes(p)
    calls.clear()
    second = _batches_flat(open_batches(p, chunk_cache=cache))
    assert calls == [] and second == plain and cache.bytes_held == 0
    assert first == [x for x in plain if x[1] == 2]  # /gps/fix is channel 2

    # a peeking pass beside the one that takes: reads the kept chunks, takes none out
    calls.clear()
    cache = ChunkCache(p)
    _batches_flat(open_batches(p, topics=["/gps/fix"], chunk_cache=cache))
    calls.clear()
    peeked = _batches_flat(open_batches(p, topics=["/imu/raw"], chunk_cache=cache.peeking()))
    assert calls == [] and cache.bytes_held == summary_chunk_bytes(p)
    assert peeked == [x for x in plain if x[1] == 1]
    assert _batches_flat(open_batches(p, chunk_cache=cache)) == plain and calls == [] and cache.bytes_held == 0
    # once taken, a peeking pass decompresses for itself
    assert _batches_flat(open_batches(p, chunk_cache=cache.peeking())) == plain and len(calls) == n_chunks

    # too small a budget: nothing kept, both passes decompress
    calls.clear()
    small = ChunkCache(p, budget=summary_chunk_bytes(p) - 1)
    assert not small.filling
    _batches_flat(open_batches(p, chunk_cache=small))
    assert _batches_flat(open_batches(p, chunk_cache=small)) == plain
    assert len(calls) == 2 * n_chunks


def test_chunk_cache_dropped_when_the_file_changes(sample, tmp_path, monkeypatch):
    import os
    import shutil

    from pipeline.mcap import scanner
    from pipeline.mcap.reader import ChunkCache, open_batches

    p = tmp_path / "c.mcap"
    shutil.copy(sample["path"], p)
    cache = ChunkCache(p)
    _batches_flat(open_batches(p, chunk_cache=cache))
    assert cache.bytes_held > 0
    # the file replaced between the passes by another recording of the same size
    other = tmp_path / "other.mcap"
    data = bytearray(p.read_bytes())
    other.write_bytes(bytes(data))
    os.replace(other, p)
    calls = []
    real = scanner._decompress
    monkeypatch.setattr(scanner, "_decompress", lambda *a: (calls.append(1), real(*a))[1])
    held = cache.bytes_held
    _batches_flat(open_batches(p, chunk_cache=cache.peeking()))  # reads none of the old file's
    assert calls and cache.bytes_held == held
    calls.clear()
    _batches_flat(open_batches(p, chunk_cache=cache))
    assert calls and cache.bytes_held == 0


def test_lz4_chunks_are_frames_of_independent_blocks(sample, tmp_path):
    # LZ4 frame format: magic 04 22 4D 18, then the FLG byte, whose bit 5 is "block
    # independence" (each block decodes without the previous one); the blocks of 64 KiB
    # (BD byte bits 4-6 = 4) and the chunk decompresses to its records
    import lz4.frame

    from pipeline.mcap.reader import open_batches

    out = tmp_path / "lz4.mcap"
    with McapBulkWriter(out, compression="lz4", lz4_level=-4) as w:
        ci = w.add_channel("/imu/raw", "insgps.ImuIncrements")
        w.write(ci, sample["t_imu"], sample["imu"])
    chunks = [b.chunk for b in open_batches(out, raw_chunks=True) if b.chunk is not None]
    assert chunks and all(c.compression == "lz4" for c in chunks)
    for c in chunks:
        frame = bytes(c.data)
        assert frame[:4] == b"\x04\x22\x4d\x18"
        flg, bd = frame[4], frame[5]
        assert flg >> 6 == 1  # version 01
        assert flg & 0x20, "blocks linked"
        assert (bd >> 4) & 0x7 == 4
        raw = lz4.frame.decompress(frame)
        assert len(raw) == c.uncompressed_size and zlib.crc32(raw) == c.uncompressed_crc
    with open(out, "rb") as f:
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == len(sample["t_imu"])
