"""insgps process: record-for-record copy, new channels readable by mcap's own decoder,
/nav replacement on reprocessing, provenance, in-place replacement, atomicity, errors."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from navcore.engine.nav_types import DEFAULT_VARIANT

from navcore.ins.units import RAD_TO_DEG
from pipeline.errors import ConfigError, MissingChannelError

SIM_DURATION_S = 150.0
SEED = 7
FOREIGN_TOPIC = "/misc/notes"  # a channel this project does not know (JSON, no schema)


def write_sim_recording(path: Path, *, duration_s: float = SIM_DURATION_S, seed: int = SEED,
                        scenario: str = "long-drive", with_foreign: bool = True,
                        with_imu: bool = True, chunk_size: int | None = None,
                        imu_order: np.ndarray | None = None, imu_nan_rows=(), imu_dup_rows=()) -> Path:
    """A recording with the project's input channels, written straight from
    :func:`navcore.sim.simulate.simulate` (independent of the ingest parsers), plus a foreign JSON
    channel whose publish times and sequence numbers differ from the defaults.
    ``imu_order`` writes the IMU messages in that order (log times out of order);
    ``imu_nan_rows`` get NaN increments, ``imu_dup_rows`` the log time of the sample before."""
    from navcore.sim.simulate import simulate
    from pipeline.mcap.writer import McapBulkWriter

    sim = simulate(scenario, duration_s=duration_s, seed=seed)
    t_imu = sim.t0_ns + np.round(sim.t_s * 1e9).astype(np.int64)
    for i in imu_dup_rows:
        t_imu[i] = t_imu[i - 1]
    t_gps = sim.t0_ns + np.round(sim.gps_t_s * 1e9).astype(np.int64)
    ok = (sim.gps_fix_quality > 0) & np.isfinite(sim.gps_lat)
    kw = {} if chunk_size is None else {"chunk_size": chunk_size}
    with McapBulkWriter(path, **kw) as w:
        if with_imu:
            imu = w.add_channel("/imu/raw", "insgps.ImuIncrements")
            o = np.arange(t_imu.shape[0]) if imu_order is None else np.asarray(imu_order)
            # the writer sorts what is queued by log time: a flush at every backward step
            # keeps the given order in the file
            cuts = [0, *(np.flatnonzero(np.diff(t_imu[o]) < 0) + 1).tolist(), len(o)]
            for a, b in zip(cuts[:-1], cuts[1:]):
                oo = o[a:b]
                d, v = sim.dtheta_meas[oo].copy(), sim.dv_meas[oo]
                d[np.isin(oo, np.asarray(imu_nan_rows, dtype=np.int64))] = np.nan
                w.write(imu, t_imu[oo], {
                    "dtheta_x_rad": d[:, 0], "dtheta_y_rad": d[:, 1], "dtheta_z_rad": d[:, 2],
                    "dv_x_m_per_s": v[:, 0], "dv_y_m_per_s": v[:, 1], "dv_z_m_per_s": v[:, 2],
                    "dt_s": np.full(oo.shape, sim.dt), "counter": (oo % 256).astype(np.uint32),
                    "status": np.zeros(oo.shape, np.uint32)})
                if len(cuts) > 2:
                    w.flush()
        fix = w.add_channel("/gps/fix", "foxglove.LocationFix", metadata={"altitude": "ellipsoidal"})
        s = sim.gps_sigma_pos_ned_m[ok]
        cov = np.zeros((int(ok.sum()), 9))
        cov[:, 0], cov[:, 4], cov[:, 8] = s[:, 1] ** 2, s[:, 0] ** 2, s[:, 2] ** 2
        w.write(fix, t_gps[ok], {"latitude": sim.gps_lat[ok] * RAD_TO_DEG, "longitude": sim.gps_lon[ok] * RAD_TO_DEG,
                                 "altitude": sim.gps_h[ok], "position_covariance": cov,
                                 "position_covariance_type": 2, "frame_id": "gps"})
        vel = w.add_channel("/gps/velocity", "insgps.GpsVelocity")
        vn = sim.gps_vel_n[ok]
        w.write(vel, t_gps[ok], {"vel_n_m_per_s": vn[:, 0], "vel_e_m_per_s": vn[:, 1], "vel_d_m_per_s": vn[:, 2],
                                 "speed_m_per_s": sim.gps_speed[ok], "course_deg": sim.gps_course[ok] * RAD_TO_DEG,
                                 "sigma_speed_m_per_s": np.full(int(ok.sum()), np.nan)})
        q = w.add_channel("/gps/quality", "insgps.GpsQuality")
        w.write(q, t_gps, {"fix_type": np.where(ok, 3, 0).astype(np.uint32),
                           "num_satellites": sim.gps_num_sats.astype(np.uint32), "hdop": sim.gps_hdop,
                           "vdop": np.full(t_gps.shape, np.nan), "pdop": np.full(t_gps.shape, np.nan),
                           "sigma_lat_m": np.full(t_gps.shape, np.nan), "sigma_lon_m": np.full(t_gps.shape, np.nan),
                           "sigma_alt_m": np.full(t_gps.shape, np.nan)})
        if with_foreign:
            from pipeline.mcap.wire import messages_to_buffer

            note = w.add_channel(FOREIGN_TOPIC, schema_id=0, message_encoding="json", metadata={"origin": "test"})
            t = t_imu[::640]
            buf, off = messages_to_buffer([json.dumps({"k": i, "text": "é" * (i % 3)}).encode() for i in range(len(t))])
            w.write_encoded(note, t, buf, off, publish_time_ns=t + 12345, sequence=np.arange(len(t)) * 3 + 100)
        w.add_metadata("insgps.mounting", {"imu_rotation_deg": "[0.0, 0.0, 0.0]", "lever_arm_m": "[0.0, 0.0, 0.0]"})
        w.add_metadata("capture", {"operator": "test", "vehicle": "sim"})
    return path


def _mcap_messages(path: Path) -> dict[str, list[tuple[bytes, int, int, int]]]:
    """All messages per topic with mcap's own reader (CRCs validated)."""
    from mcap.reader import make_reader

    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(
                (bytes(message.data), message.log_time, message.publish_time, message.sequence))
    return out


def _metadata(path: Path) -> dict[str, dict[str, str]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f, validate_crcs=True).iter_metadata()}


def _channel_topics(path: Path) -> list[str]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        s = make_reader(f, validate_crcs=True).get_summary()
    return sorted(c.topic for c in s.channels.values())


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    return write_sim_recording(tmp_path_factory.mktemp("rec") / "drive.mcap")


@pytest.fixture(scope="module")
def processed(recording, tmp_path_factory):
    from pipeline.processing.process import process_recording

    out = tmp_path_factory.mktemp("out") / "drive.nav.mcap"
    res = process_recording(recording, out, variants="combined_constrained,ekf15")
    return res, out


def test_every_input_message_copied_record_for_record(recording, processed):
    _res, out = processed
    a = _mcap_messages(recording)
    b = _mcap_messages(out)
    for topic, msgs in a.items():
        assert b[topic] == msgs, topic  # same bytes, log time, publish time, sequence, order
    assert FOREIGN_TOPIC in b and len(b[FOREIGN_TOPIC]) > 5
    assert b[FOREIGN_TOPIC][1][2] == b[FOREIGN_TOPIC][1][1] + 12345  # publish time kept
    md = _metadata(out)
    assert md["capture"] == {"operator": "test", "vehicle": "sim"}


def test_new_channels_decode_with_mcap_protobuf(processed):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    res, out = processed
    n_state = {}
    with open(out, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        nav_topics = [c.topic for c in reader.get_summary().channels.values() if c.topic.startswith("/nav/")]
        for _s, ch, msg, dec in reader.iter_decoded_messages(topics=nav_topics, log_time_order=False):
            n_state[ch.topic] = n_state.get(ch.topic, 0) + 1
            if ch.topic.endswith("/state"):
                assert dec.t_ns == msg.log_time
                assert -90.0 <= dec.lat_deg <= 90.0
                assert abs(dec.qw ** 2 + dec.qx ** 2 + dec.qy ** 2 + dec.qz ** 2 - 1.0) < 1e-9
            elif ch.topic.endswith("/fix"):
                assert dec.timestamp.seconds * 10**9 + dec.timestamp.nanos == msg.log_time
            elif ch.topic.endswith("/events"):
                assert dec.message
    names = [v.name for v in res.variants]
    assert names == ["combined_constrained", "ekf15", "ins_only"]
    for v in res.variants:
        if v.name == "ins_only":
            # added as the heading-drift reference (not asked for): 16 Hz
            assert n_state["/nav/ins_only/state"] == v.states
            assert abs(v.states - 16 * SIM_DURATION_S) <= 2
        else:
            assert n_state[f"/nav/{v.name}/state"] == v.states == res.imu_samples + 1
        # fix decimated to FIX_RATE_HZ = 8 Hz: one per 1/8 s bin of the states
        duration_s = SIM_DURATION_S
        assert abs(n_state[f"/nav/{v.name}/fix"] - 8 * duration_s) <= 2
    assert n_state["/nav/combined_constrained/kf1"] == n_state["/nav/combined_constrained/kf2"] > 0
    assert "/nav/ekf15/ins_error" in n_state


def test_state_channel_matches_engine_output(recording, processed):
    """The written state equals the engine's solution converted to degrees (engine run
    independently here on the same inputs)."""
    from navcore.engine.engine import run_variants
    from navcore.filters.config import FilterConfig
    from pipeline.tables.frames import read_frame
    from pipeline.mcap.reader import read_recording
    from pipeline.processing.inputs import engine_inputs

    _res, out = processed
    inp = engine_inputs(read_recording(recording))
    ref = run_variants(["ekf15"], inp.imu, inp.gps, FilterConfig.from_profile("table2"), inp.mounting)["ekf15"]
    df = read_frame(out, "/nav/ekf15/state")
    np.testing.assert_array_equal(df["t_ns"].to_numpy(), inp.t0_ns + np.round(ref.nav.t_s * 1e9).astype(np.int64))
    np.testing.assert_allclose(df["lat_deg"].to_numpy(), np.degrees(ref.nav.lat_rad), rtol=0, atol=1e-12)
    np.testing.assert_allclose(df["yaw_deg"].to_numpy(), np.degrees(ref.nav.euler_rad[:, 2]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(df["sigma_pos_n_m"].to_numpy(), ref.nav.sigma_pos_ned_m[:, 0], rtol=0, atol=0)


def _nav_frames(path, variant):
    from pipeline.tables.frames import read_frames

    topics = [f"/nav/{variant}/{s}" for s in ("state", "fix", "kf1", "kf2", "ins_error", "innovations", "mode", "events")]
    return read_frames(path, topics=topics)


def test_streamed_paper_variant_equals_one_pass(tmp_path):
    """A recording of many small chunks is processed window by window while it is copied;
    every /nav channel equals what the engine computes on the whole recording in memory
    (written through the whole-result path of the fallback)."""
    from navcore.engine.engine import run_variants
    from navcore.filters.config import FilterConfig
    from pipeline.mcap.reader import read_recording
    from pipeline.processing.inputs import engine_inputs
    from pipeline.processing.process import process_recording

    rec = write_sim_recording(tmp_path / "small_chunks.mcap", chunk_size=64 << 10, with_foreign=False)
    assert read_recording(rec).report.chunks >= 10  # many windows
    res = process_recording(rec, tmp_path / "out.nav.mcap", variants="feedback")
    inp = engine_inputs(read_recording(rec))
    ref = run_variants(["feedback"], inp.imu, inp.gps, FilterConfig.from_profile("table2"), inp.mounting)["feedback"]
    st = _nav_frames(res.output, "feedback")
    df = st["/nav/feedback/state"]
    np.testing.assert_array_equal(df["t_ns"].to_numpy(), inp.t0_ns + np.round(ref.nav.t_s * 1e9).astype(np.int64))
    np.testing.assert_array_equal(df["lat_deg"].to_numpy(), ref.nav.lat_rad * RAD_TO_DEG)
    np.testing.assert_array_equal(df["vel_e_m_per_s"].to_numpy(), ref.nav.vel_n[:, 1])
    np.testing.assert_array_equal(df["sigma_pos_n_m"].to_numpy(), ref.nav.sigma_pos_ned_m[:, 0])
    np.testing.assert_array_equal(st["/nav/feedback/kf2"]["t_ns"].to_numpy(),
                                  inp.t0_ns + np.round(ref.filt.t_s * 1e9).astype(np.int64))
    np.testing.assert_array_equal(st["/nav/feedback/kf2"]["gyro_drift_z_rad_per_s"].to_numpy(), ref.filt.kf2_x[:, 7])
    assert st["/nav/feedback/innovations"].height == len(ref.innovations.t_s)
    ev = st["/nav/feedback/events"]
    assert ev.height == len(ref.events)
    assert (np.diff(ev["t_ns"].to_numpy()) >= 0).all()  # events in time order across windows
    fix = st["/nav/feedback/fix"]["t_ns"].to_numpy()
    assert np.all(np.diff(fix) >= 125_000_000 - 20_000_000)  # 8 Hz across window boundaries
    assert abs(len(fix) - 8 * SIM_DURATION_S) <= 2
    s = next(v for v in res.variants if v.name == "feedback")
    assert s.states == len(ref.nav.t_s) and s.epochs == len(ref.filt.t_s) and s.events == len(ref.events)
    # the reference ins_only at 16 Hz: the first state of each 1/16 s bin, across windows
    from pipeline.tables.frames import read_frame

    st_ins = read_frame(res.output, "/nav/ins_only/state")["t_ns"].to_numpy()
    t_all = df["t_ns"].to_numpy()
    bins = (t_all - t_all[0]) // 62_500_000
    first = np.concatenate([[True], bins[1:] != bins[:-1]])
    np.testing.assert_array_equal(st_ins, t_all[first])
    # asked for, ins_only is written at the IMU rate
    res2 = process_recording(rec, tmp_path / "out2.nav.mcap", variants="feedback,ins_only")
    assert read_frame(res2.output, "/nav/ins_only/state").height == len(ref.nav.t_s)


def test_threads_write_the_same_file(tmp_path):
    """With more than one thread the engine runs one input chunk ahead of the writer, the
    variants side by side, and the chunks compress while the next messages are queued: the
    file must be byte for byte the one-thread file."""
    from pipeline.processing.process import process_recording

    rec = write_sim_recording(tmp_path / "small_chunks.mcap", chunk_size=64 << 10, with_foreign=False)
    out = {}
    for workers in (1, 2):
        res = process_recording(rec, tmp_path / f"out{workers}.nav.mcap",
                                variants="feedback,combined_constrained,ekf15,smoother", workers=workers)
        out[workers] = Path(res.output).read_bytes()
    assert len(out[1]) > 100_000 and out[1] == out[2]


def test_imu_out_of_order_is_sorted_first(tmp_path):
    """IMU messages written out of log-time order (blocks swapped) give the same navigation
    as the ordered recording (the whole channel is sorted before processing)."""
    from pipeline.processing.process import process_recording

    order = np.arange(int(round(SIM_DURATION_S * 64)))
    order[1000:3000] = np.concatenate([np.arange(2000, 3000), np.arange(1000, 2000)])
    a = process_recording(write_sim_recording(tmp_path / "ordered.mcap", with_foreign=False),
                          tmp_path / "a.nav.mcap", variants="feedback")
    b = process_recording(write_sim_recording(tmp_path / "shuffled.mcap", with_foreign=False, imu_order=order),
                          tmp_path / "b.nav.mcap", variants="feedback")
    from pipeline.processing.inputs import read_stream_inputs

    assert not read_stream_inputs(tmp_path / "shuffled.mcap")[2].ordered
    fa, fb = _nav_frames(a.output, "feedback"), _nav_frames(b.output, "feedback")
    for topic in fa:
        assert fa[topic].equals(fb[topic]), topic


def test_engine_inputs_from_recording(recording):
    from navcore.sim.simulate import simulate
    from pipeline.mcap.reader import read_recording
    from pipeline.processing.inputs import engine_inputs

    sim = simulate("long-drive", duration_s=SIM_DURATION_S, seed=SEED)
    inp = engine_inputs(read_recording(recording))
    assert inp.t0_ns == sim.t0_ns + round(sim.t_s[0] * 1e9)
    np.testing.assert_allclose(inp.imu.t_s, sim.t_s - sim.t_s[0], atol=1e-9)
    np.testing.assert_array_equal(inp.imu.dtheta_b, sim.dtheta_meas)
    ok = (sim.gps_fix_quality > 0) & np.isfinite(sim.gps_lat)
    assert inp.gps.t_s.shape[0] == ok.sum()
    np.testing.assert_allclose(inp.gps.lat_rad, sim.gps_lat[ok], rtol=0, atol=1e-15)
    # sigma N, E, D from the ENU covariance diagonal
    np.testing.assert_allclose(inp.gps.sigma_pos_ned_m, sim.gps_sigma_pos_ned_m[ok], rtol=1e-12)
    np.testing.assert_allclose(inp.gps.vel_n, sim.gps_vel_n[ok], rtol=0, atol=1e-12)
    assert np.isnan(inp.gps.sigma_vel_ned_m_per_s).all()  # the receiver gave none


def test_provenance(recording, processed):
    _res, out = processed
    prov = _metadata(out)["insgps.provenance"]
    assert prov["input_sha256"] == hashlib.sha256(recording.read_bytes()).hexdigest()
    assert prov["input_name"] == "drive.mcap"
    assert prov["variants"] == "combined_constrained,ekf15,ins_only"
    assert prov["config_toml"] == ""
    import navcore

    assert prov["version"] == navcore.__version__


def _chunks(path: Path) -> list[tuple[str, bytes, int, int, int, frozenset]]:
    """Every chunk of ``path`` from its bytes, located by mcap's chunk index: (compression,
    compressed bytes, uncompressed CRC, start, end time, topics of its message indexes)."""
    import struct

    from mcap.reader import make_reader

    data = path.read_bytes()
    with open(path, "rb") as f:
        s = make_reader(f, validate_crcs=True).get_summary()
    out = []
    for ci in s.chunk_indexes:
        p = ci.chunk_start_offset + 9
        t0, t1, _usize, crc, n = struct.unpack("<QQQII", data[p : p + 32])
        comp = data[p + 32 : p + 32 + n].decode()
        (clen,) = struct.unpack("<Q", data[p + 32 + n : p + 40 + n])
        body = data[p + 40 + n : p + 40 + n + clen]
        out.append((comp, body, crc, t0, t1, frozenset(s.channels[c].topic for c in ci.message_index_offsets)))
    return out


def test_input_chunks_copied_verbatim(recording, processed):
    """The input's chunks (zstd) are in the output as they are in the input, compressed
    bytes, CRC and time range; the navigation channels are in chunks of their own (lz4)."""
    _res, out = processed
    src, got = _chunks(recording), _chunks(out)
    assert len(src) >= 2 and {c[0] for c in src} == {"zstd"}
    assert [c for c in got if c[0] == "zstd"] == src  # in the input's order
    inputs = set().union(*(c[5] for c in src))
    for comp, *_rest, topics in got:
        if comp != "zstd":
            assert comp == "lz4" and topics and all(t.startswith("/nav/") for t in topics), topics
    assert not inputs & set().union(*(c[5] for c in got if c[0] == "lz4"))


def _rewrite(src: Path, out: Path, compression: str, extra_topic: str | None = None) -> Path:
    """``src``'s channels and messages in new chunks (queued together, so each chunk mixes
    the channels), plus ``extra_topic`` (insgps.Mode, one message per 0.5 s) mixed in."""
    from pipeline.mcap.writer import McapBulkWriter
    from pipeline.mcap.reader import read_recording

    rec = read_recording(src)
    with McapBulkWriter(out, compression=compression) as w:
        for cid in sorted(rec.channels):
            ch = rec.channels[cid]
            new = w.copy_channel_record(rec.schemas.get(ch.schema_id), ch)
            w.copy_messages(new, rec.messages_by_channel[cid])
        if extra_topic is not None:
            imu = rec.messages(IMU)
            t = imu.log_time[::32]
            w.write(w.add_channel(extra_topic, "insgps.Mode"), t, {"mode": 1, "gps_available": 1})
        for name, md in rec.metadata_records:
            w.add_metadata(name, md)
    return out


IMU = "/imu/raw"


@pytest.mark.parametrize("case", ["uncompressed", "mixed_with_nav"])
def test_chunks_that_cannot_be_copied_are_rewritten(recording, tmp_path, case):
    """An uncompressed input chunk is compressed in the output (not copied as it is), and a
    chunk that also holds /nav/ messages of an earlier run is rewritten without them: the
    input channels' messages are the same either way."""
    from pipeline.processing.process import process_recording

    if case == "uncompressed":
        src = _rewrite(recording, tmp_path / "plain.mcap", "")
    else:
        src = _rewrite(recording, tmp_path / "mixed.mcap", "zstd", extra_topic="/nav/old/mode")
    src_chunks = _chunks(src)
    assert {c[0] for c in src_chunks} == ({""} if case == "uncompressed" else {"zstd"})
    if case == "mixed_with_nav":
        assert all(IMU in c[5] and "/nav/old/mode" in c[5] for c in src_chunks[:-1])
    out = tmp_path / "out.nav.mcap"
    process_recording(src, out, variants="feedback")
    got = _chunks(out)
    assert {c[0] for c in got} == {"lz4"}
    a, b = _mcap_messages(src), _mcap_messages(out)
    assert "/nav/old/mode" not in b
    for topic in (IMU, "/gps/fix", "/gps/quality", FOREIGN_TOPIC):
        assert b[topic] == a[topic], topic


def test_reprocessing_replaces_nav_channels(processed, tmp_path):
    from pipeline.processing.process import process_recording

    res1, out1 = processed
    out2 = tmp_path / "again.nav.mcap"
    process_recording(out1, out2, variants="feedback")
    topics = _channel_topics(out2)
    assert len(topics) == len(set(topics))  # no duplicates
    assert not any(t.startswith("/nav/ekf15/") or t.startswith("/nav/combined_constrained/") for t in topics)
    assert "/nav/feedback/state" in topics and "/nav/ins_only/state" in topics
    a, b = _mcap_messages(out1), _mcap_messages(out2)
    for t in ("/imu/raw", "/gps/fix", FOREIGN_TOPIC):
        assert a[t] == b[t]
    assert len(b["/nav/ins_only/state"]) == len(a["/nav/ins_only/state"])
    assert sum(name == "insgps.provenance" for name in _metadata(out2)) == 1
    assert _metadata(out2)["insgps.provenance"]["input_name"] == "drive.nav.mcap"


def test_in_place_replaces_input_after_verification(recording, tmp_path):
    from pipeline.processing.process import process_recording

    p = tmp_path / "inplace.mcap"
    p.write_bytes(recording.read_bytes())
    before = _mcap_messages(p)
    res = process_recording(p, in_place=True)
    assert res.output == str(p) and "verify_s" in res.timing
    after = _mcap_messages(p)
    for t, msgs in before.items():
        assert after[t] == msgs
    assert "/nav/combined_constrained/state" in after  # no IMU source named: the paper's default
    assert sorted(x.name for x in tmp_path.iterdir()) == ["inplace.mcap"]  # no temporary left


def test_failure_leaves_no_output(tmp_path):
    from pipeline.processing.process import process_recording

    p = write_sim_recording(tmp_path / "noimu.mcap", duration_s=60.0, with_imu=False, with_foreign=False)
    with pytest.raises(MissingChannelError) as e:
        process_recording(p, tmp_path / "out.nav.mcap")
    assert e.value.topic == "/imu/raw" and e.value.path == str(p)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["noimu.mcap"]


def test_config_errors_name_file_and_key(tmp_path):
    from pipeline.processing.config import load_config

    bad_key = tmp_path / "bad_key.toml"
    bad_key.write_text("[filter]\nkf_period_s = 0.5\ngps_pos_sigma = [1, 1, 1]\n")
    with pytest.raises(ConfigError) as e:
        load_config(bad_key)
    assert "filter.gps_pos_sigma" in e.value.one_line() and str(bad_key) in e.value.one_line()
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("[filter]\nkf_period_s = 0.5\nx = = 1\n")
    with pytest.raises(ConfigError) as e:
        load_config(bad_toml)
    assert e.value.line == 3
    good = tmp_path / "good.toml"
    good.write_text("[filter]\nkf_period_s = 1.0\n")
    doc, text = load_config(good)
    assert doc == {"filter": {"kf_period_s": 1.0}} and text.startswith("[filter]")


def test_variant_resolution():
    from navcore.engine.nav_types import VARIANTS
    from pipeline.processing.config import resolve_variants

    # the default follows what the recording says of its IMU: the paper's structure for a
    # BP3010 (or nothing said), the full-state EKF for any other IMU
    assert resolve_variants(None) == ("combined_constrained", "ins_only")
    assert resolve_variants(None, {"insgps.sources": {"imu_format": "bp3010"}}) == ("combined_constrained", "ins_only")
    assert resolve_variants(None, {"insgps.sources": {"imu_format": "csv"}}) == (DEFAULT_VARIANT, "ins_only")
    assert DEFAULT_VARIANT == "ekf15"
    assert resolve_variants("all") == tuple(VARIANTS)
    assert resolve_variants("ekf15, feedback,ekf15") == ("ekf15", "feedback", "ins_only")
    with pytest.raises(ConfigError, match="unknown variant 'kf3'"):
        resolve_variants("ekf15,kf3")


def test_up_to_date_follows_input_and_config(recording, processed, tmp_path):
    from pipeline.processing.process import up_to_date

    _res, out = processed
    v = "combined_constrained,ekf15"
    assert up_to_date(recording, out, variants=v)[0]
    assert not up_to_date(recording, out, variants="ekf15")[0]
    cfg = tmp_path / "c.toml"
    cfg.write_text("[filter]\nkf_period_s = 1.0\n")
    assert up_to_date(recording, out, config_path=cfg, variants=v) == (False, "configuration differs")
    cfg.write_text("# same as the defaults\n[filter]\nkf_period_s = 0.5\n")
    assert up_to_date(recording, out, config_path=cfg, variants=v)[0]


def test_cli_process_json(recording, tmp_path):
    from pipeline.cli.app import main

    out = tmp_path / "cli.nav.mcap"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["process", str(recording), "-o", str(out), "--variants", "feedback", "--json"])
    assert rc == 0
    d = json.loads(buf.getvalue())
    assert d["output"] == str(out) and set(d["variants"]) == {"feedback", "ins_only"}
    assert d["variants"]["feedback"]["states"] == d["imu_samples"] + 1
    assert set(d["timing"]) >= {"read_s", "run_s", "write_s", "total_s"}
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = main(["process", str(tmp_path / "missing.mcap")])
    assert rc != 0 and "missing.mcap" in err.getvalue() and len(err.getvalue().strip().splitlines()) == 1


def test_new_channels_in_rerun_mcap_import(processed):
    """Rerun's own MCAP importer decodes the new channels: LocationFix as GeoPoints, Log as
    TextLog, NavState as a protobuf struct, one row per message."""
    import rerun.chunk as rc
    from mcap.reader import make_reader

    _res, out = processed
    v = "combined_constrained"
    with open(out, "rb") as f:
        stats = make_reader(f).get_summary()
    n_msgs = {stats.channels[cid].topic: n for cid, n in stats.statistics.channel_message_counts.items()}
    rows: dict[str, int] = {}
    cols: dict[str, set] = {}
    reader = rc.McapReader(out, include_topic_regex=[f"^/nav/{v}/(fix|state|events)$"])
    for c in reader.stream().to_chunks():
        if c.is_static:
            continue
        rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
        cols.setdefault(c.entity_path, set()).update(c.to_record_batch().schema.names)
    for suffix, column in (("fix", "GeoPoints:positions"), ("events", "TextLog:text"),
                           ("state", "insgps.NavState:message")):
        topic = f"/nav/{v}/{suffix}"
        assert rows[topic] == n_msgs[topic], topic
        assert column in cols[topic], (topic, sorted(cols[topic]))


def test_sanitize_imu_drops_unusable_samples_into_gaps():
    from pipeline.processing.inputs import sanitize_imu

    n = 10
    t = (np.arange(n, dtype=np.int64) * 15_625_000)[[0, 1, 2, 3, 5, 4, 6, 7, 8, 9]]  # one swap
    d = np.zeros((n, 3))
    v = np.zeros((n, 3))
    dt = np.full(n, 1 / 64)
    d[2, 1] = np.nan                 # time index 2
    v[7, 0] = np.inf                 # time index 7
    dt[8] = 0.0                      # time index 8
    t = np.concatenate([t, t[[3]]])  # a repeated timestamp (index 3 again)
    d = np.vstack([d, np.ones((1, 3))])
    v = np.vstack([v, np.zeros((1, 3))])
    dt = np.concatenate([dt, [1 / 64]])
    t2, d2, v2, dt2, bad = sanitize_imu(t, d, v, dt)
    assert bad == 4
    assert list(t2 // 15_625_000) == [0, 1, 3, 4, 5, 6, 9]
    assert np.isfinite(d2).all() and np.isfinite(v2).all() and (dt2 > 0).all()
    assert not np.any(d2 == 1.0)  # the first sample of a repeated time is the one kept


def test_progress_reports_the_fraction_processed(recording, tmp_path):
    from pipeline.processing.process import process_recording

    seen = []
    process_recording(recording, tmp_path / "p.nav.mcap", on_progress=seen.append)
    assert seen and all(0.0 <= f <= 1.0 for f in seen)
    assert seen == sorted(seen) and seen[-1] == pytest.approx(1.0, abs=1e-6)


def test_streamed_bad_samples_become_gaps(tmp_path):
    """NaN samples and repeated timestamps inside a streamed recording (several chunks, one
    repeat on a chunk boundary region) are dropped into gaps with imu_gap events; the result
    equals the engine on the sanitized samples."""
    from navcore.engine.engine import run_variants
    from navcore.filters.config import FilterConfig
    from pipeline.mcap.reader import read_recording
    from pipeline.processing.inputs import engine_inputs
    from pipeline.processing.process import process_recording

    nan_rows, dup_rows = (3000, 3001, 7000), (5000, 8000)
    rec = write_sim_recording(tmp_path / "bad.mcap", chunk_size=64 << 10, with_foreign=False,
                              imu_nan_rows=nan_rows, imu_dup_rows=dup_rows)
    res = process_recording(rec, tmp_path / "bad.nav.mcap", variants="feedback")
    n = int(round(SIM_DURATION_S * 64))
    assert res.imu_samples == n - len(nan_rows) - len(dup_rows)
    inp = engine_inputs(read_recording(rec))  # whole-channel path: sanitize_imu
    assert inp.imu.t_s.shape[0] == res.imu_samples
    ref = run_variants(["feedback"], inp.imu, inp.gps, FilterConfig.from_profile("table2"), inp.mounting)["feedback"]
    fr = _nav_frames(res.output, "feedback")
    np.testing.assert_array_equal(fr["/nav/feedback/state"]["lat_deg"].to_numpy(), ref.nav.lat_rad * RAD_TO_DEG)
    gaps = [m for m in fr["/nav/feedback/events"]["message"].to_list() if "IMU gap" in m]
    assert len(gaps) == 4  # 3000-3001 together, 7000, and the two repeated times


def test_tomllib_is_imported_only_for_a_configuration(tmp_path):
    """``pipeline.processing.process`` parses TOML only when given a configuration file: a process
    without one does not import tomllib (5-7 ms of every start); with one, the file is
    parsed and checked as before."""
    import subprocess
    import sys

    cfg = tmp_path / "c.toml"
    cfg.write_text("[filter]\nkf_period_s = 0.5\n")
    code = ("import sys; from pipeline.processing.config import load_config; "
            "a = load_config(None); before = 'tomllib' in sys.modules; "
            "doc, text = load_config(sys.argv[1]); "
            "print(a == ({}, ''), before, 'tomllib' in sys.modules, doc == {'filter': {'kf_period_s': 0.5}})")
    out = subprocess.run([sys.executable, "-c", code, str(cfg)], cwd=Path(__file__).resolve().parents[1],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["True", "False", "True", "True"]
