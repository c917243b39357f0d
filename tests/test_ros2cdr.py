"""pipeline.ros2.cdr against an independent CDR implementation (rosbags' serializer and
deserializer): every field of every supported type, both byte orders, strings of every
length mod 8 (the alignment after them), messages at odd offsets; the encoder's output read
back by rosbags; damaged messages named."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.mcap.wire import messages_to_buffer
from pipeline.ros2.cdr import LAYOUTS, MSGDEFS, CdrError, decode, decode_spans, encode, stamp_ns
from ros2_bags import fix_msg, imu_msg, twist_msg, typestore

FRAME_IDS = ["", "a", "ab", "abc", "imu_link", "x" * 7, "y" * 8, "z" * 13]


def _rng():
    return np.random.default_rng(35)


def _imu_msgs(ts, rng, n=40):
    out = []
    for i in range(n):
        m = imu_msg(ts, 1_700_000_000_000_000_000 + i * 5_000_000, rng.normal(size=3), rng.normal(size=3),
                    frame_id=FRAME_IDS[i % len(FRAME_IDS)], gyro_cov=rng.normal(size=9), acc_cov=rng.normal(size=9))
        m.orientation.x, m.orientation.w = float(rng.normal()), float(rng.normal())
        out.append(m)
    return out


def _field(m, name):
    for part in name.split("."):
        m = getattr(m, part)
    return m


def _as_array(v):
    if hasattr(v, "x") and hasattr(v, "w"):
        return np.array([v.x, v.y, v.z, v.w])
    if hasattr(v, "x"):
        return np.array([v.x, v.y, v.z])
    return np.asarray(v)


@pytest.mark.parametrize("little", [True, False])
def test_imu_decode_matches_rosbags(little):
    ts = typestore()
    msgs = _imu_msgs(ts, _rng())
    raw = [bytes(ts.serialize_cdr(m, "sensor_msgs/msg/Imu", little_endian=little)) for m in msgs]
    buf, off = messages_to_buffer(raw)
    c = decode("sensor_msgs/msg/Imu", buf, off)
    assert c["big_endian"].tolist() == [not little] * len(msgs)
    assert c["header.frame_id"].tolist() == [m.header.frame_id for m in msgs]
    np.testing.assert_array_equal(stamp_ns(c), [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs])
    for f in LAYOUTS["sensor_msgs/msg/Imu"]:
        if f.kind == "string" or f.name.startswith("header.stamp"):
            continue
        want = np.array([_as_array(_field(m, f.name)) for m in msgs])
        # bit for bit (not within a tolerance)
        np.testing.assert_array_equal(c[f.name].view(np.uint64), want.view(np.uint64), err_msg=f.name)


def test_mixed_byte_orders_and_odd_offsets():
    """Little- and big-endian messages in one batch, each starting at an odd byte of a buffer
    with junk between them (as in a decompressed chunk)."""
    ts = typestore()
    rng = _rng()
    msgs = _imu_msgs(ts, rng, 24)
    raw = [bytes(ts.serialize_cdr(m, "sensor_msgs/msg/Imu", little_endian=i % 3 != 0)) for i, m in enumerate(msgs)]
    pieces, starts, pos = [], [], 0
    for i, r in enumerate(raw):
        junk = bytes(rng.integers(0, 256, 1 + i % 5, dtype=np.uint8))
        pieces += [junk, r]
        pos += len(junk)
        starts.append(pos)
        pos += len(r)
    buf = np.frombuffer(b"".join(pieces), np.uint8)
    c = decode_spans("sensor_msgs/msg/Imu", buf, starts, [len(r) for r in raw])
    want = np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z] for m in msgs])
    np.testing.assert_array_equal(c["linear_acceleration"], want)
    want = np.array([m.angular_velocity_covariance for m in msgs])
    np.testing.assert_array_equal(c["angular_velocity_covariance"], want)
    assert c["big_endian"].tolist() == [i % 3 == 0 for i in range(len(msgs))]


def test_navsatfix_twist_odometry_decode_match_rosbags():
    ts = typestore()
    rng = _rng()
    fixes = [fix_msg(ts, 10**18 + i, *rng.normal(size=3), rng.normal(size=9), i % 4, status=(i % 4) - 1,
                     frame_id=FRAME_IDS[i % len(FRAME_IDS)]) for i in range(32)]
    raw = [bytes(ts.serialize_cdr(m, "sensor_msgs/msg/NavSatFix", little_endian=i % 2 == 0))
           for i, m in enumerate(fixes)]
    c = decode("sensor_msgs/msg/NavSatFix", *messages_to_buffer(raw))
    assert c["status.status"].tolist() == [m.status.status for m in fixes]
    assert c["status.service"].tolist() == [m.status.service for m in fixes]
    assert c["position_covariance_type"].tolist() == [m.position_covariance_type for m in fixes]
    np.testing.assert_array_equal(c["latitude"], [m.latitude for m in fixes])
    np.testing.assert_array_equal(c["altitude"], [m.altitude for m in fixes])
    np.testing.assert_array_equal(c["position_covariance"], [m.position_covariance for m in fixes])
    assert c["header.frame_id"].tolist() == [m.header.frame_id for m in fixes]

    tw = [twist_msg(ts, 10**18 + i, rng.normal(size=3), rng.normal(size=36), frame_id=FRAME_IDS[i % 8])
          for i in range(16)]
    raw = [bytes(ts.serialize_cdr(m, "geometry_msgs/msg/TwistWithCovarianceStamped")) for m in tw]
    c = decode("geometry_msgs/msg/TwistWithCovarianceStamped", *messages_to_buffer(raw))
    np.testing.assert_array_equal(c["twist.twist.linear"], [_as_array(m.twist.twist.linear) for m in tw])
    np.testing.assert_array_equal(c["twist.covariance"], [m.twist.covariance for m in tw])

    # Odometry: two strings (frame_id, child_frame_id) of varying lengths
    n = 16
    b, o = encode("nav_msgs/msg/Odometry", n, {
        "header.stamp_ns": np.arange(n) * 7 + 10**18, "header.frame_id": "map", "child_frame_id": "base",
        "pose.pose.position": rng.normal(size=(n, 3)), "pose.pose.orientation": rng.normal(size=(n, 4)),
        "pose.covariance": rng.normal(size=(n, 36)), "twist.twist.linear": rng.normal(size=(n, 3)),
        "twist.twist.angular": 0.0, "twist.covariance": rng.normal(size=(n, 36))})
    odo = [ts.deserialize_cdr(b[o[i]:o[i + 1]].tobytes(), "nav_msgs/msg/Odometry") for i in range(n)]
    for i, m in enumerate(odo):
        m.header.frame_id = FRAME_IDS[i % 8]
        m.child_frame_id = FRAME_IDS[(i + 3) % 8]
    raw = [bytes(ts.serialize_cdr(m, "nav_msgs/msg/Odometry")) for m in odo]
    c = decode("nav_msgs/msg/Odometry", *messages_to_buffer(raw))
    assert c["child_frame_id"].tolist() == [m.child_frame_id for m in odo]
    np.testing.assert_array_equal(c["pose.covariance"], [m.pose.covariance for m in odo])
    np.testing.assert_array_equal(c["twist.twist.linear"], [_as_array(m.twist.twist.linear) for m in odo])


def test_encoded_messages_read_back_by_rosbags():
    """The encoder's Odometry, NavSatFix and the project's InsError (its ros2msg definition
    registered in rosbags' type store from MSGDEFS), both byte orders."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    text = MSGDEFS["insgps_msgs/msg/InsError"].split("=" * 80)[0]
    ts.register(get_types_from_msg(text, "insgps_msgs/msg/InsError"))
    rng = _rng()
    n = 5
    t = 1_700_000_000_123_456_789 + np.arange(n) * 500_000_000
    for big in (False, True):
        cols = {"header.stamp_ns": t, "header.frame_id": "", "variant": "combined", "mode": np.arange(n) % 3}
        vecs = {}
        for f in LAYOUTS["insgps_msgs/msg/InsError"]:
            if f.kind == "f8":
                vecs[f.name] = cols[f.name] = rng.normal(size=(n, 3))
        b, o = encode("insgps_msgs/msg/InsError", n, cols, big_endian=big)
        for i in range(n):
            m = ts.deserialize_cdr(b[o[i]:o[i + 1]].tobytes(), "insgps_msgs/msg/InsError")
            assert m.variant == "combined" and m.mode == i % 3
            assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t[i]
            for name, v in vecs.items():
                np.testing.assert_array_equal(_as_array(getattr(m, name)), v[i])
        b, o = encode("sensor_msgs/msg/NavSatFix", n, {
            "header.stamp_ns": t, "header.frame_id": "base_link", "status.status": -1, "status.service": 1,
            "latitude": rng.normal(size=n), "longitude": rng.normal(size=n), "altitude": rng.normal(size=n),
            "position_covariance": rng.normal(size=(n, 9)), "position_covariance_type": 2}, big_endian=big)
        m = ts.deserialize_cdr(b[o[2]:o[3]].tobytes(), "sensor_msgs/msg/NavSatFix")
        assert m.status.status == -1 and m.position_covariance_type == 2 and m.header.frame_id == "base_link"
        # and our decoder reads what it wrote
        c = decode("sensor_msgs/msg/NavSatFix", b, o)
        assert c["big_endian"].all() == big and c["status.status"].tolist() == [-1] * n


def test_damaged_messages_are_named():
    ts = typestore()
    msgs = _imu_msgs(ts, _rng(), 6)
    raw = [bytes(ts.serialize_cdr(m, "sensor_msgs/msg/Imu")) for m in msgs]
    cut = raw[:3] + [raw[3][:100]] + raw[4:]
    with pytest.raises(CdrError, match=r"topic /imu.*message 13 is not a sensor_msgs/msg/Imu in CDR: ends inside"):
        decode("sensor_msgs/msg/Imu", *messages_to_buffer(cut), topic="/imu", first_index=10)
    fix = bytes(ts.serialize_cdr(fix_msg(ts, 1, 1.0, 2.0, 3.0, np.zeros(9), 0), "sensor_msgs/msg/NavSatFix"))
    with pytest.raises(CdrError, match="message 0 is not a sensor_msgs/msg/Imu"):
        decode("sensor_msgs/msg/Imu", *messages_to_buffer([fix]))
    # an Imu read as a NavSatFix leaves bytes over
    with pytest.raises(CdrError, match="bytes left after the last field"):
        decode("sensor_msgs/msg/NavSatFix", *messages_to_buffer(raw[:1]))
    bad = b"\x00\x07\x00\x00" + raw[0][4:]
    with pytest.raises(CdrError, match="encapsulation 00 07"):
        decode("sensor_msgs/msg/Imu", *messages_to_buffer([bad]))
    # a string length running past the end
    huge = bytearray(raw[0])
    huge[12:16] = (10**6).to_bytes(4, "little")
    with pytest.raises(CdrError, match="header.frame_id of 1000000 bytes runs past"):
        decode("sensor_msgs/msg/Imu", *messages_to_buffer([bytes(huge)]))


def test_odometry_frames():
    """The map is ENU and the body FLU (REP-103): a level vehicle facing north has its body x
    along the map's y (a +90 deg turn about up); facing east, the identity. The quaternion's
    matrix is C_enu_ned C_nb C_frd_flu for any attitude."""
    from navcore.ins.rotations import dcm_from_quat, quat_from_euler
    from pipeline.ros2.out import _dcm_batch, q_map_body

    q = q_map_body(np.array([[1.0, 0.0, 0.0, 0.0]]))[0]
    np.testing.assert_allclose(np.abs(q), [np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)], atol=1e-15)
    assert np.sign(q[0]) == np.sign(q[3])  # +90 deg, not -90
    east = q_map_body(np.asarray(quat_from_euler(0.0, 0.0, np.pi / 2))[None])[0]
    np.testing.assert_allclose(np.abs(east), [1.0, 0.0, 0.0, 0.0], atol=1e-15)
    rng = _rng()
    qs = rng.normal(size=(20, 4))
    qs /= np.linalg.norm(qs, axis=1, keepdims=True)
    C_nb = np.stack([np.asarray(dcm_from_quat(x)) for x in qs])
    np.testing.assert_allclose(_dcm_batch(qs), C_nb, atol=1e-15)
    enu_ned = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    frd_flu = np.diag([1.0, -1.0, -1.0])
    np.testing.assert_allclose(_dcm_batch(q_map_body(qs)), enu_ned @ C_nb @ frd_flu, atol=1e-15)
