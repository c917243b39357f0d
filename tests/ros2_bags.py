"""rosbag2 MCAP bags written with ``rosbags`` (an independent writer: its rosbag2 Writer with
MCAP storage and its own CDR serializer), from a recording of this project or from arrays."""

from __future__ import annotations

from pathlib import Path

import numpy as np

HUMBLE = None


def typestore():
    global HUMBLE
    if HUMBLE is None:
        from rosbags.typesys import Stores, get_typestore

        HUMBLE = get_typestore(Stores.ROS2_HUMBLE)
    return HUMBLE


def _time(ts, t_ns: int):
    T = ts.types["builtin_interfaces/msg/Time"]
    return T(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def imu_msg(ts, t_ns, omega, acc, frame_id="imu_link", gyro_cov=None, acc_cov=None):
    H = ts.types["std_msgs/msg/Header"]
    Q = ts.types["geometry_msgs/msg/Quaternion"]
    V = ts.types["geometry_msgs/msg/Vector3"]
    Imu = ts.types["sensor_msgs/msg/Imu"]
    oc = np.zeros(9)
    oc[0] = -1.0
    return Imu(header=H(stamp=_time(ts, t_ns), frame_id=frame_id), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
               orientation_covariance=oc,
               angular_velocity=V(x=float(omega[0]), y=float(omega[1]), z=float(omega[2])),
               angular_velocity_covariance=np.zeros(9) if gyro_cov is None else np.asarray(gyro_cov, float),
               linear_acceleration=V(x=float(acc[0]), y=float(acc[1]), z=float(acc[2])),
               linear_acceleration_covariance=np.zeros(9) if acc_cov is None else np.asarray(acc_cov, float))


def fix_msg(ts, t_ns, lat, lon, alt, cov, cov_type, status=0, frame_id="gnss"):
    H = ts.types["std_msgs/msg/Header"]
    S = ts.types["sensor_msgs/msg/NavSatStatus"]
    F = ts.types["sensor_msgs/msg/NavSatFix"]
    return F(header=H(stamp=_time(ts, t_ns), frame_id=frame_id), status=S(status=int(status), service=1),
             latitude=float(lat), longitude=float(lon), altitude=float(alt),
             position_covariance=np.asarray(cov, float), position_covariance_type=int(cov_type))


def twist_msg(ts, t_ns, v_enu, cov, frame_id="gnss"):
    H = ts.types["std_msgs/msg/Header"]
    V = ts.types["geometry_msgs/msg/Vector3"]
    Tw = ts.types["geometry_msgs/msg/Twist"]
    TwC = ts.types["geometry_msgs/msg/TwistWithCovariance"]
    TwS = ts.types["geometry_msgs/msg/TwistWithCovarianceStamped"]
    lin = V(x=float(v_enu[0]), y=float(v_enu[1]), z=float(v_enu[2]))
    return TwS(header=H(stamp=_time(ts, t_ns), frame_id=frame_id),
               twist=TwC(twist=Tw(linear=lin, angular=V(x=0.0, y=0.0, z=0.0)), covariance=np.asarray(cov, float)))


NMEA_SENTENCE_MSG = "std_msgs/Header header\nstring sentence\n"


def nmea_msg(ts, t_ns, sentence: str, frame_id="gnss"):
    """An ``nmea_msgs/msg/Sentence`` (its definition registered in the typestore the first
    time: the ROS 2 Humble store of ``rosbags`` does not carry nmea_msgs)."""
    if "nmea_msgs/msg/Sentence" not in ts.types:
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg(NMEA_SENTENCE_MSG, "nmea_msgs/msg/Sentence"))
    H = ts.types["std_msgs/msg/Header"]
    return ts.types["nmea_msgs/msg/Sentence"](header=H(stamp=_time(ts, t_ns), frame_id=frame_id), sentence=sentence)


def nmea_file_messages(ts, path: Path, date_utc_ns: int, topic="/nmea_sentence", latency_ns: int = 30_000_000):
    """``(log time, topic, type, message)`` of every sentence of an NMEA log: stamped with its
    epoch's UTC time (the hhmmss of the last GGA / RMC, on the day of ``date_utc_ns``) plus
    ``latency_ns`` (a serial driver's reception time)."""
    day = date_utc_ns - date_utc_ns % (86_400 * 1_000_000_000)
    out, epoch = [], None
    for line in Path(path).read_text().splitlines():
        s = line.strip()
        if not s:
            continue
        f = s.split(",")
        if f[0][3:6] in ("GGA", "RMC") and len(f) > 1 and f[1]:
            hh, mm, ss = int(f[1][0:2]), int(f[1][2:4]), float(f[1][4:])
            epoch = day + round(((hh * 60 + mm) * 60 + ss) * 1e9)
        if epoch is None:
            continue
        out.append((epoch + latency_ns, topic, "nmea_msgs/msg/Sentence", nmea_msg(ts, epoch + latency_ns, s)))
    return out


def recording_arrays(path) -> dict:
    """The decoded input channels of a recording of this project."""
    from pipeline.mcap.reader import read_recording
    from pipeline.mcap.protocodec import codec_for_schema

    rec = read_recording(path)
    out = {}
    for topic in ("/imu/raw", "/gps/fix", "/gps/velocity", "/gps/quality"):
        ch = rec.channel(topic)
        sch = rec.schemas[ch.schema_id]
        m = rec.messages(ch.id)
        out[topic] = (m.log_time, codec_for_schema(sch.name, sch.data).decode(m.data, m.offsets))
    return out


def write_bag(bag: Path, recording, *, latency_ns: int = 3_000_000, imu_topics=("/imu/data",),
              gps_topic="/gnss/fix", vel_topic="/gnss/vel", imu_order=None, extra_topics=(),
              with_twist=True, gyro_cov=(1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-6), imu_stamp_shift_ns: int = 0,
              with_fix=True) -> Path:
    """A rosbag2 bag (folder, MCAP storage) holding a recording's IMU as Imu messages (rates =
    increments / dt_s), its fixes as NavSatFix and its velocities as
    TwistWithCovarianceStamped (ENU), log time = stamp + ``latency_ns``. ``imu_order`` writes
    the IMU messages in that order; ``imu_stamp_shift_ns`` is added to the IMU's header stamps
    only (a driver stamping with its device's clock; the log times stay on the ROS clock)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    a = recording_arrays(recording)
    t_imu, c = a["/imu/raw"]
    dt = np.asarray(c["dt_s"])
    omega = np.column_stack([c["dtheta_x_rad"], c["dtheta_y_rad"], c["dtheta_z_rad"]]) / dt[:, None]
    acc = np.column_stack([c["dv_x_m_per_s"], c["dv_y_m_per_s"], c["dv_z_m_per_s"]]) / dt[:, None]
    t_fix, f = a["/gps/fix"]
    t_vel, v = a["/gps/velocity"]
    msgs = []  # (log time, topic, type, message)
    order = np.arange(t_imu.size) if imu_order is None else np.asarray(imu_order)
    for topic in imu_topics:
        for i in order.tolist():
            msgs.append((int(t_imu[i]) + latency_ns, topic, "sensor_msgs/msg/Imu",
                         imu_msg(ts, int(t_imu[i]) + imu_stamp_shift_ns, omega[i], acc[i], gyro_cov=gyro_cov)))
    cov = np.asarray(f["position_covariance"]).reshape(-1, 9)
    for i in range(t_fix.size if with_fix else 0):
        msgs.append((int(t_fix[i]) + latency_ns, gps_topic, "sensor_msgs/msg/NavSatFix",
                     fix_msg(ts, int(t_fix[i]), f["latitude"][i], f["longitude"][i], f["altitude"][i], cov[i],
                             int(np.asarray(f["position_covariance_type"])[i]))))
    if with_twist:
        for i in range(t_vel.size):
            venu = (v["vel_e_m_per_s"][i], v["vel_n_m_per_s"][i], -v["vel_d_m_per_s"][i])
            s2 = float(v["sigma_speed_m_per_s"][i]) ** 2
            tc = np.zeros(36)
            if np.isfinite(s2):
                tc[0] = tc[7] = s2
            msgs.append((int(t_vel[i]) + latency_ns, vel_topic, "geometry_msgs/msg/TwistWithCovarianceStamped",
                         twist_msg(ts, int(t_vel[i]), venu, tc)))
    msgs.extend(extra_topics)
    if imu_order is None:
        msgs.sort(key=lambda m: m[0])
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for _, topic, mt, _ in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mt, typestore=ts)
        for t, topic, mt, m in msgs:
            w.write(conns[topic], t, ts.serialize_cdr(m, mt))
    return bag
