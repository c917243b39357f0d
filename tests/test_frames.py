"""Dataframes from recordings written by an independent writer (mcap-protobuf-support)."""

from __future__ import annotations

import json

import numpy as np
import polars as pl
import pytest
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.Log_pb2 import Log

from pipeline.errors import MissingChannelError
from pipeline.tables.frames import frame_of, iter_frames, read_frame, read_frames
from pipeline.mcap.writer import McapBulkWriter
from pipeline.mcap.reader import read_recording
from schemas.registry import get_schema

T0 = 1_700_000_000_000_000_000
N_IMU = 2000


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """IMU, fixes, logs written message by message with mcap_protobuf's Writer."""
    from mcap_protobuf.writer import Writer

    rng = np.random.default_rng(2)
    Imu = get_schema("insgps.ImuIncrements").message_class
    path = tmp_path_factory.mktemp("frames") / "ref.mcap"
    imu, fixes, logs = [], [], []
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=8192)
        for i in range(N_IMU):
            t = T0 + (i + 1) * 15_625_000
            m = Imu(t_ns=t, dtheta_x_rad=float(rng.normal()), dv_z_m_per_s=-0.153 if i % 3 else 0.0,
                    dt_s=0.015625, counter=i % 256, status=16 if i % 50 == 0 else 0)
            imu.append(m)
            w.write_message("/imu/raw", m, log_time=t, publish_time=t, sequence=i)
            if i % 64 == 63:
                fx = LocationFix(latitude=45 + i * 1e-6, longitude=-73.0 - i * 1e-6, altitude=12.5,
                                 position_covariance=[float(k) for k in range(9)], position_covariance_type=3,
                                 frame_id="gps")
                fx.timestamp.seconds, fx.timestamp.nanos = divmod(t, 10**9)
                fixes.append((t, fx))
                w.write_message("/gps/fix", fx, log_time=t, publish_time=t)
            if i % 700 == 0:
                lg = Log(level=Log.WARNING, message=f"m{i}", name="test", file="f.py", line=i)
                lg.timestamp.seconds, lg.timestamp.nanos = divmod(t, 10**9)
                logs.append((t, lg))
                w.write_message("/nav/events", lg, log_time=t, publish_time=t)
        w.finish()
    return {"path": path, "imu": imu, "fixes": fixes, "logs": logs}


def test_imu_frame_columns_and_values(recording):
    df = read_frame(recording["path"], "/imu/raw")
    assert df.height == N_IMU
    assert df.schema["t_ns"] == pl.Int64
    assert df.schema["time"] == pl.Datetime("ns", "UTC")
    assert df.columns == ["t_ns", "time", "dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_m_per_s",
                          "dv_y_m_per_s", "dv_z_m_per_s", "dt_s", "counter", "status"]
    assert (df["time"].dt.epoch("ns") == df["t_ns"]).all()
    msgs = recording["imu"]
    assert df["t_ns"].to_list() == [m.t_ns for m in msgs]
    assert df["dtheta_x_rad"].to_list() == [m.dtheta_x_rad for m in msgs]
    assert df["dv_z_m_per_s"].to_list() == [m.dv_z_m_per_s for m in msgs]
    assert df["counter"].to_list() == [m.counter for m in msgs]
    assert df["status"].to_list() == [m.status for m in msgs]
    assert df.schema["counter"] == pl.UInt32


def test_location_fix_frame(recording):
    df = read_frame(recording["path"], "/gps/fix")
    assert df.columns == (["t_ns", "time", "latitude_deg", "longitude_deg", "altitude_m"]
                          + [f"position_covariance_{k}_m2" for k in range(9)]
                          + ["position_covariance_type", "frame_id", "timestamp_ns"])
    fixes = recording["fixes"]
    assert df["t_ns"].to_list() == [t for t, _ in fixes]
    assert df["latitude_deg"].to_list() == [m.latitude for _, m in fixes]
    assert df["longitude_deg"].to_list() == [m.longitude for _, m in fixes]
    assert df["altitude_m"].to_list() == [12.5] * len(fixes)
    assert df["position_covariance_4_m2"].to_list() == [4.0] * len(fixes)
    assert df["position_covariance_type"].to_list() == [3] * len(fixes)
    assert df["frame_id"].to_list() == ["gps"] * len(fixes)
    assert df["timestamp_ns"].to_list() == df["t_ns"].to_list()


def test_generic_log_frame(recording):
    df = read_frame(recording["path"], "/nav/events")
    assert df.columns == ["t_ns", "time", "timestamp_ns", "level", "message", "name", "file", "line"]
    logs = recording["logs"]
    assert df["message"].to_list() == [m.message for _, m in logs]
    assert df["level"].to_list() == [Log.WARNING] * len(logs)
    assert df["timestamp_ns"].to_list() == [t for t, _ in logs]
    assert df["line"].to_list() == [m.line for _, m in logs]


def test_read_frames_window_and_missing(recording):
    path = recording["path"]
    frames = read_frames(path)
    assert set(frames) == {"/imu/raw", "/gps/fix", "/nav/events"}
    start, end = T0 + 5_000_000_000, T0 + 12_000_000_000
    win = read_frames(path, topics=["/imu/raw", "/gps/fix"], start_ns=start, end_ns=end)
    assert set(win) == {"/imu/raw", "/gps/fix"}
    for topic, df in win.items():
        ref = frames[topic].filter((pl.col("t_ns") >= start) & (pl.col("t_ns") < end))
        assert df.equals(ref)
        assert df.height > 0
    with pytest.raises(MissingChannelError) as e:
        read_frame(path, "/nope")
    assert e.value.topic == "/nope"


def test_iter_frames_equals_read_frame(recording):
    path = recording["path"]
    parts = list(iter_frames(path, "/imu/raw", batch_rows=300))
    assert len(parts) > 3 and all(p.height >= 300 for p in parts[:-1])
    assert pl.concat(parts).equals(read_frame(path, "/imu/raw"))
    win = list(iter_frames(path, "/gps/fix", batch_rows=10**6, start_ns=T0 + 10**10))
    assert len(win) == 1 and win[0].equals(read_frame(path, "/gps/fix", start_ns=T0 + 10**10))


def test_frames_of_bulk_written_and_json_channels(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "bulk.mcap"
    t = T0 + np.arange(5, dtype=np.int64) * 500_000_000
    with McapBulkWriter(path) as w:
        ch = w.add_channel("/nav/innovations", "insgps.Innovation")
        w.write(ch, t, {"kind": np.array([0, 1, 2, 3, 4]), "z0": np.arange(5.0), "z1": np.nan, "z2": np.nan,
                        "sigma0": 1.0, "sigma1": np.nan, "sigma2": np.nan, "nis": np.arange(5.0) ** 2,
                        "threshold": 9.21, "accepted": np.array([1, 1, 0, 1, 1])})
    df = read_frame(path, "/nav/innovations")
    assert df["kind"].to_list() == [0, 1, 2, 3, 4]
    assert df["accepted"].to_list() == [1, 1, 0, 1, 1]
    assert df["nis"].to_list() == [0.0, 1.0, 4.0, 9.0, 16.0]
    assert df["z1"].is_nan().all() and "t_ns" in df.columns and df["t_ns"].to_list() == t.tolist()
    assert frame_of(read_recording(path), "/nav/innovations").equals(df)

    jpath = tmp_path / "json.mcap"
    with open(jpath, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/j", "json", sid)
        for i in range(3):
            w.add_message(cid, log_time=T0 + i, publish_time=T0 + i, data=json.dumps({"a": i, "b": "s"}).encode())
        w.finish()
    dj = read_frame(jpath, "/j")
    assert dj["a"].to_list() == [0, 1, 2] and dj["b"].to_list() == ["s"] * 3
