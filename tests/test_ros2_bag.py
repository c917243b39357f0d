"""ROS 2 bags in, ROS-readable results out, with bags written by an independent writer
(``rosbags``' rosbag2 Writer, MCAP storage): the simulated drive goes through the BP3010
ingest once and, as Imu / NavSatFix / TwistWithCovarianceStamped messages, through a bag;
both give the same navigation. The bag's messages are copied unchanged into the output;
``--output-encoding ros2`` results read back with rosbags and mcap-ros2-support; bad bags
get one error line or a reported repair."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import InsgpsError, MissingChannelError
from ros2_bags import fix_msg, imu_msg, recording_arrays, typestore, write_bag

SIM_DURATION_S = 150.0
SEED = 11
LATENCY_NS = 3_000_000
VARIANT = "combined_constrained"
# tolerances of "the same navigation": the increments round-trip through rates in float64
# (dtheta / dt * dt), a relative 1e-16 per sample
ATOL_DEG = 1e-9  # ~0.1 mm of latitude
ATOL_M = 1e-4


@pytest.fixture(scope="module")
def config(tmp_path_factory) -> Path:
    """Every key of the processing configuration (the table2 profile): the BP3010 path and
    the ROS path then run the same filters (missing keys would take the defaults of the
    recording's IMU: table2 for a BP3010, the generic MEMS model for any other)."""
    from navcore.filters.config import FilterConfig
    from pipeline.imu.calibrate import dump_config

    p = tmp_path_factory.mktemp("cfg") / "table2.toml"
    p.write_text(dump_config(FilterConfig.from_profile("table2").to_dict()))
    return p


@pytest.fixture(scope="module")
def drive(tmp_path_factory, config):
    """(BP3010 recording, its bag folder, the BP3010 recording processed)."""
    from pipeline.formats.ingest import ingest_captures
    from pipeline.processing.process import process_recording
    from pipeline.sim.simulate import simulate_capture, write_captures

    d = tmp_path_factory.mktemp("ros2")
    files = write_captures(simulate_capture("long-drive", duration_s=SIM_DURATION_S, seed=SEED), d / "cap")
    rec = d / "bp3010.mcap"
    ingest_captures(files["imu"], [files["nmea"]], rec)
    bag = write_bag(d / "drive_bag", rec, latency_ns=LATENCY_NS)
    out = d / "bp3010.nav.mcap"
    process_recording(rec, out, workers=1, variants=VARIANT, config_path=config)
    return rec, bag, out


def _frame(path, topic):
    from pipeline.tables.frames import read_frame

    return read_frame(path, topic)


def _rosbag_messages(path: Path):
    """Every message of a bag as rosbags reads it: {topic: [(log time, raw bytes, msgtype)]}."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([path]) as r:
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((t, bytes(raw), c.msgtype))
    return out


def test_ingest_ros2_gives_the_bp3010_channels(drive, tmp_path, capsys):
    from pipeline.cli.app import main

    rec, bag, _ = drive
    out = tmp_path / "run.mcap"
    assert main(["ingest", "--ros2", str(bag), "-o", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    a, b = recording_arrays(rec), recording_arrays(out)
    t_a, ca = a["/imu/raw"]
    t_b, cb = b["/imu/raw"]
    np.testing.assert_array_equal(t_a, t_b)  # header.stamp, not the log time (3 ms later)
    for k in ("dt_s", "dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_m_per_s", "dv_y_m_per_s", "dv_z_m_per_s"):
        np.testing.assert_allclose(cb[k], ca[k], rtol=4e-16, atol=0, err_msg=k)
    for topic, keys in (("/gps/fix", ("latitude", "longitude", "altitude", "position_covariance")),
                        ("/gps/velocity", ("vel_n_m_per_s", "vel_e_m_per_s"))):
        np.testing.assert_array_equal(a[topic][0], b[topic][0])
        for k in keys:
            np.testing.assert_array_equal(np.asarray(b[topic][1][k]), np.asarray(a[topic][1][k]), err_msg=k)
    r = report["ros2"]
    assert (r["imu_topic"], r["gps_topic"], r["velocity_topic"]) == ("/imu/data", "/gnss/fix", "/gnss/vel")
    assert r["time"]["imu"]["time_source"] == "header.stamp"
    assert r["time"]["imu"]["log_minus_stamp_s"]["median"] == pytest.approx(LATENCY_NS * 1e-9, abs=1e-12)
    assert r["imu_covariance"]["angular_velocity"]["set"] is True
    assert r["imu_covariance"]["linear_acceleration"]["set"] is False
    assert r["repairs"] == []
    assert r["gps_status"] == {"0": r["time"]["gps"]["messages"]} and r["gps_service"] == {"1": r["time"]["gps"]["messages"]}
    from pipeline.mcap.reader import read_recording

    md = read_recording(out).channel("/imu/raw").metadata
    assert md["frame_id"] == "imu_link"
    assert json.loads(md["angular_velocity_covariance"])[0] == pytest.approx(1e-6)


def test_nmea_sentences_in_a_bag_read_as_the_nmea_log(drive, tmp_path, capsys):
    """A bag with the receiver's own sentences (``nmea_msgs/msg/Sentence``, as serial GNSS
    drivers record them) and no NavSatFix: the fixes, their fix-quality sigmas and the RMC
    velocity are those of the same NMEA log ingested as a file, timed by the sentences'
    UTC time (the stamps are 30 ms later: the reception), and the report says so."""
    from pipeline.cli.app import main
    from ros2_bags import nmea_file_messages

    rec, _bag, _ = drive
    nmea_file = next((rec.parent / "cap").glob("*.nmea"))
    ts = typestore()
    t_imu = recording_arrays(rec)["/imu/raw"][0]
    extra = nmea_file_messages(ts, nmea_file, int(t_imu[0]), latency_ns=30_000_000)
    bag = write_bag(tmp_path / "nmea_bag", rec, with_fix=False, with_twist=False, extra_topics=extra)
    out = tmp_path / "run.mcap"
    assert main(["ingest", "--ros2", str(bag), "-o", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    a, b = recording_arrays(rec), recording_arrays(out)
    for topic, keys in (("/gps/fix", ("latitude", "longitude", "altitude", "position_covariance",
                                      "position_covariance_type")),
                        ("/gps/velocity", ("vel_n_m_per_s", "vel_e_m_per_s", "sigma_speed_m_per_s"))):
        np.testing.assert_array_equal(a[topic][0], b[topic][0])
        for k in keys:
            np.testing.assert_array_equal(np.asarray(b[topic][1][k]), np.asarray(a[topic][1][k]), err_msg=k)
    r = report["ros2"]
    assert r["gps_topic"] == "/nmea_sentence" and r["velocity_topic"] is None
    assert r["time"]["gps"]["time_source"].startswith("the sentences' UTC time")
    assert r["time"]["gps"]["stamp_minus_fix_time_s"]["median"] == pytest.approx(0.030, abs=1e-6)
    assert r["gps_nmea"]["accepted"] > 0 and r["gps_nmea"]["rejected"] == 0
    assert main(["ingest", "--ros2", str(bag), "-o", str(tmp_path / "run2.mcap")]) == 0
    text = capsys.readouterr().out
    assert "NMEA sentences: accepted" in text and "velocity from RMC/VTG" in text
    assert "stamp - fix time median 30.0 ms" in text


def test_imu_stamped_on_a_device_clock_is_put_on_the_gnss_clock(tmp_path, capsys):
    """An IMU driver that stamps its messages with the device's time since boot (the
    NavSatFix on the ROS clock): the conversion puts the IMU back on the GNSS clock by the
    turns both see, to 20 ms, and says so; a bag with both topics on one clock is left as
    stamped; ``--imu-clock keep`` keeps the device stamps."""
    from pipeline.cli.app import main
    from pipeline.formats.ingest import ingest_captures
    from pipeline.ros2.bag import convert_bag
    from pipeline.sim.simulate import simulate_capture, write_captures

    files = write_captures(simulate_capture("paper-drive", duration_s=240.0, seed=3, imu_profile="consumer",
                                            outages=[]), tmp_path / "cap")
    rec = tmp_path / "drive.mcap"
    ingest_captures(files["imu"], [files["nmea"]], rec, imu_clock="keep")
    bag = write_bag(tmp_path / "drive_bag", rec, latency_ns=LATENCY_NS)
    t_ref = _frame(str(rec), "/imu/raw")["t_ns"].to_numpy()
    boot = 7_654_321_000 - int(t_ref[0])  # the first sample at 7.65 s after boot
    shifted = write_bag(tmp_path / "boot_bag", rec, latency_ns=LATENCY_NS, imu_stamp_shift_ns=boot)
    rep = convert_bag(shifted, tmp_path / "boot.mcap")
    clock = rep["imu_clock"]
    assert clock["applied"], clock
    assert clock["shift_ns"] / 1e9 == pytest.approx(-boot / 1e9, abs=0.02)
    t = _frame(str(tmp_path / "boot.mcap"), "/imu/raw")["t_ns"].to_numpy()
    assert np.max(np.abs(t - t_ref)) < 20_000_000
    same = convert_bag(bag, tmp_path / "same.mcap")["imu_clock"]
    assert not same["applied"] and "already match" in same["reason"], same
    assert main(["ingest", "--ros2", str(shifted), "-o", str(tmp_path / "kept.mcap"), "--imu-clock", "keep"]) == 0
    capsys.readouterr()
    kept = _frame(str(tmp_path / "kept.mcap"), "/imu/raw")["t_ns"].to_numpy()
    assert kept[0] == t_ref[0] + boot


def test_process_bag_same_navigation_as_bp3010_and_bag_copied(drive, config, tmp_path):
    from pipeline.processing.process import process_recording

    rec, bag, ref_out = drive
    out = tmp_path / "bag.nav.mcap"
    res = process_recording(bag, out, workers=1, variants=VARIANT, config_path=config)
    assert res.input == str(bag) and res.ros2["imu_topic"] == "/imu/data"
    a = _frame(ref_out, f"/nav/{VARIANT}/state")
    b = _frame(out, f"/nav/{VARIANT}/state")
    assert a.height == b.height > 9000
    np.testing.assert_array_equal(a["t_ns"].to_numpy(), b["t_ns"].to_numpy())
    for col, atol in (("lat_deg", ATOL_DEG), ("lon_deg", ATOL_DEG), ("height_m", ATOL_M),
                      ("vel_n_m_per_s", ATOL_M), ("yaw_deg", 1e-6), ("roll_deg", 1e-6)):
        np.testing.assert_allclose(b[col].to_numpy(), a[col].to_numpy(), rtol=0, atol=atol, err_msg=col)
    # the bag's messages are in the output unchanged (bytes, log times), read by rosbags
    src, got = _rosbag_messages(bag), {}
    from pipeline.mcap.reader import read_recording

    o = read_recording(out)
    for topic, msgs in src.items():
        m = o.messages(topic)
        got = [(int(t), m.message(i)) for i, t in enumerate(m.log_time)]
        assert got == [(t, raw) for t, raw, _ in msgs], topic
    assert o.metadata["insgps.provenance"]["input_name"] == bag.name


def test_output_encoding_ros2_reads_back_with_rosbags_and_mcap_ros2(drive, config, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from pipeline.cli.app import main

    _, bag, ref_out = drive
    lone = tmp_path / "drive.mcap"  # the bag's .mcap alone, without metadata.yaml
    shutil.copy(next(bag.glob("*.mcap")), lone)
    out = tmp_path / "drive.ros2.mcap"
    assert main(["process", str(lone), "-o", str(out), "--output-encoding", "ros2", "--variants", VARIANT,
                 "--config", str(config)]) == 0
    src = _rosbag_messages(lone)
    back = _rosbag_messages(out)
    for topic, msgs in src.items():  # every input message unchanged
        assert back[topic] == msgs, topic
    nav = {t for t in back if t.startswith("/nav/")}
    assert nav == {f"/nav/{v}/{s}" for v in (VARIANT, "ins_only") for s in ("odometry", "fix")} | {f"/nav/{VARIANT}/ins_error"}
    assert not any(t.startswith(("/imu/raw", "/gps/")) for t in back)  # the converted channels stay out
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_types_from_msg

    from pipeline.ros2.cdr import MSGDEFS

    decoded: dict[str, list] = {}
    with AnyReader([out]) as r:
        text = MSGDEFS["insgps_msgs/msg/InsError"].split("=" * 80)[0]
        if "insgps_msgs/msg/InsError" not in r.typestore.fielddefs:
            r.typestore.register(get_types_from_msg(text, "insgps_msgs/msg/InsError"))
        for c, t, raw in r.messages():
            if c.topic in nav:
                decoded.setdefault(c.topic, []).append((t, r.deserialize(raw, c.msgtype)))
    odo = decoded[f"/nav/{VARIANT}/odometry"]
    state = _frame(ref_out, f"/nav/{VARIANT}/state")
    assert len(odo) == state.height
    assert odo[0][1].header.frame_id == "map" and odo[0][1].child_frame_id == "base_link"
    # pose: ENU of the state's position at the first fix; orientation: the state's yaw
    from navcore.ins.earth import lla_to_ned
    from navcore.ins.units import DEG_TO_RAD

    from pipeline.mcap.reader import read_recording

    md = read_recording(out, topics=[f"/nav/{VARIANT}/odometry"]).channel(f"/nav/{VARIANT}/odometry").metadata
    assert md["frame_id"] == "map"
    fix0 = _frame(ref_out, "/gps/fix").row(0, named=True)  # the origin: the first fix
    assert float(md["origin_lat_deg"]) == fix0["latitude_deg"]
    assert float(md["origin_height_m"]) == fix0["altitude_m"]
    lat, lon, h = (state[c].to_numpy() for c in ("lat_deg", "lon_deg", "height_m"))
    ned = np.asarray(lla_to_ned(lat * DEG_TO_RAD, lon * DEG_TO_RAD, h, float(md["origin_lat_deg"]) * DEG_TO_RAD,
                                float(md["origin_lon_deg"]) * DEG_TO_RAD, float(md["origin_height_m"])))
    pos = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for _, m in odo])
    np.testing.assert_allclose(pos, ned[:, [1, 0, 2]] * [1, 1, -1], atol=1e-3)
    q = np.array([[m.pose.pose.orientation.w, m.pose.pose.orientation.z] for _, m in odo])
    yaw_enu = np.degrees(2 * np.arctan2(q[:, 1], q[:, 0]))  # level vehicle: rotation about up
    yaw_ned = np.mod(90.0 - yaw_enu, 360.0)
    d = np.mod(yaw_ned - state["yaw_deg"].to_numpy() + 180.0, 360.0) - 180.0
    assert np.abs(d).max() < 0.5  # roll and pitch are small on the drive
    assert odo[-1][1].pose.covariance[0] > 0 and odo[-1][1].twist.covariance[0] > 0
    assert [t for t, _ in odo] == state["t_ns"].to_list()
    ins = decoded[f"/nav/{VARIANT}/ins_error"]
    assert ins[0][1].variant == VARIANT and len(ins) == _frame(ref_out, f"/nav/{VARIANT}/ins_error").height
    # mcap-ros2-support decodes every message too
    n = 0
    with open(out, "rb") as f:
        for _s, ch, _m, dec in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            n += 1
    assert n == sum(len(v) for v in back.values())


# ---------------------------------------------------------------------------------- bad bags
def _bag_with(path: Path, topics: list[tuple[str, str, list[tuple[int, bytes]]]]) -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for topic, mt, msgs in topics:
            c = w.add_connection(topic, mt, typestore=ts)
            for t, raw in msgs:
                w.write(c, t, raw)
    return path


def _imu_raw(n, t0=10**18, step=5_000_000, order=None):
    ts = typestore()
    idx = range(n) if order is None else order
    return [(t0 + i * step + 1000, bytes(ts.serialize_cdr(imu_msg(ts, t0 + i * step, (0.01, 0.0, 0.0), (0.0, 0.0, 9.8)),
                                                         "sensor_msgs/msg/Imu"))) for i in idx]


def _fix_raw(n, t0=10**18, step=100_000_000):
    ts = typestore()
    return [(t0 + i * step, bytes(ts.serialize_cdr(fix_msg(ts, t0 + i * step, 45.0, 7.0, 200.0, np.zeros(9), 0),
                                                   "sensor_msgs/msg/NavSatFix"))) for i in range(n)]


def _error_line(args, capsys) -> str:
    from pipeline.cli.app import main

    assert main(args) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_no_imu_topic_lists_the_bag(tmp_path, capsys):
    bag = _bag_with(tmp_path / "b", [("/gnss/fix", "sensor_msgs/msg/NavSatFix", _fix_raw(5))])
    err = _error_line(["ingest", "--ros2", str(bag), "-o", str(tmp_path / "o.mcap")], capsys)
    assert "no sensor_msgs/msg/Imu topic" in err
    assert "the bag holds: /gnss/fix (sensor_msgs/msg/NavSatFix, 5)" in err
    assert not (tmp_path / "o.mcap").exists()


def test_several_imu_topics_need_a_choice(tmp_path, capsys):
    bag = _bag_with(tmp_path / "b", [("/imu/a", "sensor_msgs/msg/Imu", _imu_raw(40)),
                                     ("/imu/b", "sensor_msgs/msg/Imu", _imu_raw(40)),
                                     ("/gnss/fix", "sensor_msgs/msg/NavSatFix", _fix_raw(2))])
    err = _error_line(["ingest", "--ros2", str(bag), "-o", str(tmp_path / "o.mcap")], capsys)
    assert "several sensor_msgs/msg/Imu topics (/imu/a, /imu/b): choose one with --imu-topic" in err
    from pipeline.ros2.bag import convert_bag

    rep = convert_bag(bag, tmp_path / "o.mcap", imu_topic="/imu/b")
    assert rep["ros2"]["imu_topic"] == "/imu/b" and rep["messages"]["/imu/raw"] == 40
    assert "/imu/a (sensor_msgs/msg/Imu, 40)" in rep["ros2"]["unused_topics"]


def test_wrong_types(tmp_path, capsys):
    # a topic chosen for the IMU that is a NavSatFix
    bag = _bag_with(tmp_path / "b", [("/imu/a", "sensor_msgs/msg/Imu", _imu_raw(10)),
                                     ("/gnss/fix", "sensor_msgs/msg/NavSatFix", _fix_raw(2))])
    err = _error_line(["ingest", "--ros2", str(bag), "--imu-topic", "/gnss/fix", "-o", str(tmp_path / "o.mcap")], capsys)
    assert "--imu-topic /gnss/fix is sensor_msgs/msg/NavSatFix, not sensor_msgs/msg/Imu" in err
    # a topic declared Imu whose messages are NavSatFix bytes: file, byte offset, topic, message
    bag2 = _bag_with(tmp_path / "b2", [("/imu/a", "sensor_msgs/msg/Imu", _fix_raw(3)),
                                       ("/gnss/fix", "sensor_msgs/msg/NavSatFix", _fix_raw(2))])
    err = _error_line(["process", str(bag2), "-o", str(tmp_path / "o2.mcap")], capsys)
    assert "b2.mcap, byte" in err and "topic /imu/a" in err
    assert "message 0 is not a sensor_msgs/msg/Imu in CDR" in err
    assert not (tmp_path / "o2.mcap").exists()
    # a file that is not a bag
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file at all")
    err = _error_line(["ingest", "--ros2", str(tmp_path / "x.mcap"), "-o", str(tmp_path / "o3.mcap")], capsys)
    assert "x.mcap" in err


def test_non_monotonic_stamps_are_sorted_and_reported(tmp_path):
    from pipeline.ros2.bag import convert_bag

    order = list(range(200))
    order[50], order[51] = order[51], order[50]
    order[120:123] = [122, 120, 121]
    bag = _bag_with(tmp_path / "b", [("/imu/a", "sensor_msgs/msg/Imu", _imu_raw(200, order=order)),
                                     ("/gnss/fix", "sensor_msgs/msg/NavSatFix", _fix_raw(10))])
    rep = convert_bag(bag, tmp_path / "o.mcap")
    assert rep["ros2"]["time"]["imu"]["out_of_order"] == 3  # 50 after 51, 120 and 121 after 122
    assert any("3 messages out of header.stamp order, sorted (none dropped)" in r for r in rep["ros2"]["repairs"])
    t, c = recording_arrays(tmp_path / "o.mcap")["/imu/raw"]
    assert t.size == 200 and (np.diff(t) == 5_000_000).all()  # nothing lost, in order
    np.testing.assert_allclose(c["dt_s"], 0.005, rtol=1e-12)


def test_truncated_bag_is_read_to_the_cut_and_reported(drive, tmp_path):
    from pipeline.ros2.bag import convert_bag

    _, bag, _ = drive
    whole = next(bag.glob("*.mcap"))
    data = whole.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    rep = convert_bag(cut, tmp_path / "o.mcap")
    rp = rep["ros2"]["repairs"]
    assert rp and "cut.mcap" in rp[0] and "at byte" in rp[0]
    full = recording_arrays(drive[0])["/imu/raw"][0].size
    got = rep["messages"]["/imu/raw"]
    assert 0.4 * full < got < 0.7 * full
    # every message of every complete chunk: the same count mcap's own reader gets
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    n, imu_ids = 0, set()
    with open(cut, "rb") as f:
        try:
            for r in StreamReader(f).records:
                if isinstance(r, Channel) and r.topic == "/imu/data":
                    imu_ids.add(r.id)
                elif isinstance(r, Message) and r.channel_id in imu_ids:
                    n += 1
        except Exception:  # noqa: BLE001 - the truncation
            pass
    assert got == n > 0
    assert whole.read_bytes() == data  # the input is untouched


def test_folder_without_metadata_and_non_mcap_storage(tmp_path, capsys):
    d = tmp_path / "empty"
    d.mkdir()
    err = _error_line(["ingest", "--ros2", str(d), "-o", str(tmp_path / "o.mcap")], capsys)
    assert "no metadata.yaml" in err
    (d / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  relative_file_paths:\n  - rec_0.db3\n")
    err = _error_line(["ingest", "--ros2", str(d), "-o", str(tmp_path / "o.mcap")], capsys)
    assert "is not MCAP" in err and "ros2 bag convert" in err


def test_stamps_never_set_use_the_log_time(tmp_path):
    from pipeline.ros2.bag import convert_bag

    ts = typestore()
    imu = [(10**18 + i * 5_000_000, bytes(ts.serialize_cdr(imu_msg(ts, 0, (0, 0, 0), (0, 0, 9.8)), "sensor_msgs/msg/Imu")))
           for i in range(50)]
    bag = _bag_with(tmp_path / "b", [("/imu", "sensor_msgs/msg/Imu", imu),
                                     ("/fix", "sensor_msgs/msg/NavSatFix", _fix_raw(3))])
    rep = convert_bag(bag, tmp_path / "o.mcap")
    assert rep["ros2"]["time"]["imu"]["time_source"].startswith("log_time")
    assert any("header.stamp is zero" in r for r in rep["ros2"]["repairs"])
    t, _ = recording_arrays(tmp_path / "o.mcap")["/imu/raw"]
    assert t[0] == 10**18


def test_errors_are_insgps_errors_with_the_bag(tmp_path):
    from pipeline.ros2.bag import convert_bag

    bag = _bag_with(tmp_path / "b", [("/imu", "sensor_msgs/msg/Imu", _imu_raw(10))])
    with pytest.raises(MissingChannelError) as e:
        convert_bag(bag, tmp_path / "o.mcap")
    assert isinstance(e.value, InsgpsError) and str(bag) in e.value.one_line()
    assert "no sensor_msgs/msg/NavSatFix or nmea_msgs/msg/Sentence topic" in e.value.one_line()


def test_imu_covariance_reported_when_set(tmp_path):
    """A covariance that changes: the report says so and gives each element's median over
    the messages; orientation not provided (-1) is said too."""
    from pipeline.mcap.reader import read_recording
    from pipeline.ros2.bag import convert_bag

    ts = typestore()
    small, big = np.diag([1e-6, 2e-6, 3e-6]).reshape(9), np.diag([4e-6, 5e-6, 6e-6]).reshape(9)
    imu = [(10**18 + i * 5_000_000,
            bytes(ts.serialize_cdr(imu_msg(ts, 10**18 + i * 5_000_000, (0, 0, 0), (0, 0, 9.8),
                                           gyro_cov=small if i % 5 < 3 else big, acc_cov=np.full(9, 0.0)),
                                   "sensor_msgs/msg/Imu"))) for i in range(100)]
    bag = _bag_with(tmp_path / "b", [("/imu", "sensor_msgs/msg/Imu", imu),
                                     ("/fix", "sensor_msgs/msg/NavSatFix", _fix_raw(3))])
    rep = convert_bag(bag, tmp_path / "o.mcap")
    g = rep["ros2"]["imu_covariance"]["angular_velocity"]
    assert g == {"set": True, "messages": 100, "constant": False, "median_diagonal": [1e-6, 2e-6, 3e-6]}
    assert rep["ros2"]["imu_covariance"]["linear_acceleration"] == {"set": False, "state": "unknown (zeros)"}
    assert rep["ros2"]["imu_orientation_given"] is False
    md = read_recording(tmp_path / "o.mcap").channel("/imu/raw").metadata
    assert json.loads(md["angular_velocity_covariance"]) == small.tolist()
    assert "linear_acceleration_covariance" not in md


def test_ros2_results_beside_protobuf_channels(drive, config, tmp_path):
    """A recording of this project with --output-encoding ros2: its protobuf channels copied,
    the results in CDR; no ros2 profile (not every channel is CDR)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory as Ros2Factory
    from mcap_protobuf.decoder import DecoderFactory as ProtoFactory

    from pipeline.processing.process import process_recording

    rec, _, _ = drive
    out = tmp_path / "mixed.mcap"
    process_recording(rec, out, workers=1, variants=VARIANT, config_path=config, output_encoding="ros2")
    with open(out, "rb") as f:
        r = make_reader(f, decoder_factories=[Ros2Factory(), ProtoFactory()])
        assert r.get_header().profile == ""
        enc = {c.topic: c.message_encoding for c in r.get_summary().channels.values()}
        n = sum(1 for _ in r.iter_decoded_messages(topics=[f"/nav/{VARIANT}/fix", "/gps/fix"]))
    assert enc["/imu/raw"] == "protobuf" and enc[f"/nav/{VARIANT}/odometry"] == "cdr"
    assert n > 0
