"""ROS 2 bag decoding: one hour of 200 Hz sensor_msgs/Imu + 10 Hz sensor_msgs/NavSatFix.

Writes the bag once with ``rosbags`` (its rosbag2 Writer, MCAP storage, its own CDR
serializer; 720,000 Imu and 36,000 NavSatFix messages), then times on the same file

* this project's bulk decoder (:func:`pipeline.ros2.cdr.decode` on each chunk's messages:
  read, decompress and decode every field of every message of both topics into arrays,
  frame ids included), the median of ``--repeats`` runs after
  one warm-up; and
* ``mcap-ros2-support``'s per-message decoder (``mcap.reader.make_reader`` with
  ``mcap_ros2.decoder.DecoderFactory``, ``iter_decoded_messages``), once,

and, once, the whole ``insgps ingest --ros2`` of the bag (:func:`pipeline.ros2.bag.convert_bag`),
and checks that both decoders give the same values for every field of every message (bit for bit:
stamps, frame ids, orientation, the three covariances, rates, accelerations; status,
service, position, covariance and type of the fixes).

Target (issue 35): <= 2 s for the hour.

Run: ``uv run python benchmarks/bench_ros2_decode.py [--duration 3600] [--repeats 5] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TARGET_S = 2.0
IMU_HZ = 200
FIX_HZ = 10


def write_bag(path: Path, duration_s: float) -> tuple[int, int]:
    """The bag: Imu at 200 Hz with a slowly varying rate and acceleration (deterministic),
    NavSatFix at 10 Hz, log time = stamp + 2 ms."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types["builtin_interfaces/msg/Time"]
    H = ts.types["std_msgs/msg/Header"]
    Q = ts.types["geometry_msgs/msg/Quaternion"]
    V = ts.types["geometry_msgs/msg/Vector3"]
    Imu = ts.types["sensor_msgs/msg/Imu"]
    S = ts.types["sensor_msgs/msg/NavSatStatus"]
    F = ts.types["sensor_msgs/msg/NavSatFix"]
    t0 = 1_700_000_000_000_000_000
    n_imu = int(duration_s * IMU_HZ)
    n_fix = int(duration_s * FIX_HZ)
    rng = np.random.default_rng(35)
    w = rng.normal(0.0, 0.01, (n_imu, 3))
    a = rng.normal(0.0, 0.05, (n_imu, 3)) + [0.0, 0.0, 9.81]
    oc = np.zeros(9)
    oc[0] = -1.0
    gc = np.diag([1e-6, 1e-6, 1e-6]).reshape(9)
    ac = np.diag([1e-3, 1e-3, 1e-3]).reshape(9)
    step_imu = 1_000_000_000 // IMU_HZ
    step_fix = 1_000_000_000 // FIX_HZ
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as wr:
        ci = wr.add_connection("/imu/data", "sensor_msgs/msg/Imu", typestore=ts)
        cf = wr.add_connection("/gnss/fix", "sensor_msgs/msg/NavSatFix", typestore=ts)
        per = IMU_HZ // FIX_HZ
        for i in range(n_imu):
            t = t0 + i * step_imu
            m = Imu(header=H(stamp=T(sec=t // 10**9, nanosec=t % 10**9), frame_id="imu_link"),
                    orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=oc,
                    angular_velocity=V(x=w[i, 0], y=w[i, 1], z=w[i, 2]), angular_velocity_covariance=gc,
                    linear_acceleration=V(x=a[i, 0], y=a[i, 1], z=a[i, 2]), linear_acceleration_covariance=ac)
            wr.write(ci, t + 2_000_000, ts.serialize_cdr(m, "sensor_msgs/msg/Imu"))
            if i % per == 0 and i // per < n_fix:
                k = i // per
                tf = t0 + k * step_fix
                cov = np.diag([0.25, 0.25, 1.0]).reshape(9) * (1.0 + 0.001 * (k % 7))
                f = F(header=H(stamp=T(sec=tf // 10**9, nanosec=tf % 10**9), frame_id="gnss"),
                      status=S(status=0, service=1), latitude=45.0 + 1e-6 * k, longitude=7.0 + 2e-6 * k,
                      altitude=250.0 + 0.01 * (k % 100), position_covariance=cov, position_covariance_type=2)
                wr.write(cf, tf + 2_000_000, ts.serialize_cdr(f, "sensor_msgs/msg/NavSatFix"))
    return n_imu, n_fix


def ours(bag: Path) -> dict:
    """Every field of every message of the bag, decoded chunk by chunk in bulk
    (:func:`pipeline.ros2.cdr.decode` on the batches of :func:`pipeline.mcap.reader.open_batches`),
    concatenated per topic."""
    from pipeline.mcap.reader import open_batches
    from pipeline.ros2.bag import bag_files
    from pipeline.ros2.cdr import decode, stamp_ns

    parts: dict[str, dict[str, list]] = {}
    for f in bag_files(bag):
        stream = open_batches(f)
        for batch in stream:
            for cid, msgs in batch.messages.items():
                ch = stream.channels[cid]
                c = decode(stream.schemas[ch.schema_id].name, msgs.data, msgs.offsets, path=f, topic=ch.topic)
                c["stamp"] = stamp_ns(c)
                d = parts.setdefault(ch.topic, {})
                for k, v in c.items():
                    d.setdefault(k, []).append(v)
    out = {}
    for topic, d in parts.items():
        out[topic] = {k: (sum((s.tolist() for s in v), []) if hasattr(v[0], "codes") else np.concatenate(v))
                      for k, v in d.items()}
    return out


def reference(mcap_file: Path) -> dict:
    """Every message decoded by mcap-ros2-support, as arrays."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    imu: dict[str, list] = {k: [] for k in ("stamp", "frame_id", "orientation", "orientation_covariance",
                                            "angular_velocity", "angular_velocity_covariance",
                                            "linear_acceleration", "linear_acceleration_covariance")}
    fix: dict[str, list] = {k: [] for k in ("stamp", "frame_id", "status", "service", "lat", "lon", "alt",
                                            "position_covariance", "position_covariance_type")}
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _sch, ch, _msg, m in reader.iter_decoded_messages(log_time_order=False):
            st = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            if ch.topic == "/imu/data":
                imu["stamp"].append(st)
                imu["frame_id"].append(m.header.frame_id)
                o = m.orientation
                imu["orientation"].append((o.x, o.y, o.z, o.w))
                imu["orientation_covariance"].append(m.orientation_covariance)
                v = m.angular_velocity
                imu["angular_velocity"].append((v.x, v.y, v.z))
                imu["angular_velocity_covariance"].append(m.angular_velocity_covariance)
                v = m.linear_acceleration
                imu["linear_acceleration"].append((v.x, v.y, v.z))
                imu["linear_acceleration_covariance"].append(m.linear_acceleration_covariance)
            else:
                fix["stamp"].append(st)
                fix["frame_id"].append(m.header.frame_id)
                fix["status"].append(m.status.status)
                fix["service"].append(m.status.service)
                fix["lat"].append(m.latitude)
                fix["lon"].append(m.longitude)
                fix["alt"].append(m.altitude)
                fix["position_covariance"].append(m.position_covariance)
                fix["position_covariance_type"].append(m.position_covariance_type)
    return {"imu": imu, "fix": fix}


def compare(bag_contents, ref: dict) -> list[str]:
    """Fields that differ (empty: identical)."""
    cat = bag_contents
    bad = []
    pairs = {"imu": ("/imu/data", {"stamp": "stamp", "frame_id": "header.frame_id", "orientation": "orientation",
                                   "orientation_covariance": "orientation_covariance",
                                   "angular_velocity": "angular_velocity",
                                   "angular_velocity_covariance": "angular_velocity_covariance",
                                   "linear_acceleration": "linear_acceleration",
                                   "linear_acceleration_covariance": "linear_acceleration_covariance"}),
             "fix": ("/gnss/fix", {"stamp": "stamp", "frame_id": "header.frame_id", "status": "status.status",
                                   "service": "status.service", "lat": "latitude", "lon": "longitude",
                                   "alt": "altitude", "position_covariance": "position_covariance",
                                   "position_covariance_type": "position_covariance_type"})}
    for kind, (topic, names) in pairs.items():
        for rk, ok in names.items():
            a, b = ref[kind][rk], cat[topic][ok]
            if rk == "frame_id":
                same = list(a) == list(b)
            else:
                x, y = np.asarray(a), np.asarray(b)
                same = x.shape == y.shape and (x.view(np.uint64) == y.view(np.uint64)).all() \
                    if x.dtype == np.float64 and y.dtype == np.float64 else np.array_equal(x, y)
            if not same:
                bad.append(f"{topic} {ok}")
    return bad


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="insgps-bench-ros2-") as tmp:
        bag = Path(tmp) / "bag"
        t = time.perf_counter()
        n_imu, n_fix = write_bag(bag, a.duration)
        t_write = time.perf_counter() - t
        mcap_file = next(bag.glob("*.mcap"))
        size = mcap_file.stat().st_size
        ours(bag)  # warm-up: imports, page cache
        walls = []
        for _ in range(a.repeats):
            t = time.perf_counter()
            got = ours(bag)
            walls.append(time.perf_counter() - t)
        from pipeline.ros2.bag import convert_bag

        t = time.perf_counter()
        convert_bag(bag, Path(tmp) / "run.mcap")
        t_convert = time.perf_counter() - t
        t = time.perf_counter()
        ref = reference(mcap_file)
        t_ref = time.perf_counter() - t
        counts_ok = (got["/imu/data"]["stamp"].size == n_imu == len(ref["imu"]["stamp"])
                     and got["/gnss/fix"]["stamp"].size == n_fix == len(ref["fix"]["stamp"]))
        differ = compare(got, ref)
    med = statistics.median(walls)
    res = {"duration_s": a.duration, "imu_messages": n_imu, "fix_messages": n_fix, "file_bytes": size,
           "bag_write_s (rosbags)": round(t_write, 2),
           "insgps_bulk_s": {"median": round(med, 3), "min": round(min(walls), 3), "runs": [round(x, 3) for x in walls]},
           "ingest_ros2_s": round(t_convert, 3),
           "mcap_ros2_support_s": round(t_ref, 2), "speedup": round(t_ref / med, 1),
           "counts_equal": counts_ok, "fields_differing": differ, "target_s": TARGET_S,
           "met": med <= TARGET_S and counts_ok and not differ}
    if a.json:
        print(json.dumps(res, indent=2))
        return
    print(f"bag: {n_imu} Imu + {n_fix} NavSatFix messages ({a.duration:.0f} s), {size / 1e6:.1f} MB "
          f"(written by rosbags in {t_write:.1f} s)")
    print(f"insgps bulk decoder (pipeline.ros2.cdr.decode, every field): median {med:.3f} s of {a.repeats} "
          f"(min {min(walls):.3f} s), {(n_imu + n_fix) / med / 1e6:.2f} M msg/s")
    print(f"mcap-ros2-support per message (iter_decoded_messages): {t_ref:.2f} s, "
          f"{(n_imu + n_fix) / t_ref / 1e3:.0f} k msg/s ({t_ref / med:.0f}x slower)")
    print(f"whole ingest --ros2 (pipeline.ros2.bag.convert_bag: read, decode, increments, write run.mcap): "
          f"{t_convert:.3f} s")
    print(f"results identical: {'yes, every field of every message' if counts_ok and not differ else 'NO: ' + ', '.join(differ)}")
    print(f"target <= {TARGET_S:.1f} s: {'met' if res['met'] else 'NOT met'}")


if __name__ == "__main__":
    main()
