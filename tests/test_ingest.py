"""insgps ingest: simulated captures round-trip bit for bit, byte faults are counted, the
MCAP reads with mcap's CRC-validating reader and converts with rerun, bad input fails cleanly."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import shared_data
from navcore.sim.gps import latlon_minute_units
from pipeline.cli.app import main
from pipeline.formats.ingest import detect_format, ingest_captures
from pipeline.sim.simulate import simulate_capture, write_captures
from schemas.bp3010 import LAYOUT
from schemas.registry import get_schema

PERIOD_NS = 15_625_000


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    d = tmp_path_factory.mktemp("cap")
    res = simulate_capture("straight", duration_s=60, seed=3, outages=[(20.0, 25.0)])
    files = write_captures(res, d)
    return res, files, d


def _read(path):
    """Every message by topic with mcap's own reader, CRCs validated; decoded by class."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        for schema, channel, msg in r.iter_messages():
            cls = get_schema(schema.name).message_class
            m = cls()
            m.ParseFromString(msg.data)
            out.setdefault(channel.topic, []).append((msg.log_time, m))
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    return out, meta


def _nmea_degrees(angle_rad):
    """Degrees exactly as the NMEA text carries them (deg + minutes / 60)."""
    neg, deg, units = latlon_minute_units(angle_rad)
    return np.where(neg, -1.0, 1.0) * (deg + (units / 1e7) / 60.0)


def test_simulated_capture_round_trips_bit_for_bit(capture, tmp_path):
    res, files, d = capture
    before = {k: hashlib.sha256(Path(p).read_bytes()).hexdigest() for k, p in files.items()}
    out = tmp_path / "run.mcap"
    rep = ingest_captures(imu=files["imu"], gps=files["nmea"], output=out,
                          imu_rotation_deg="1,2,3", lever_arm_m=[0.5, 0, -1.2])
    assert {k: hashlib.sha256(Path(p).read_bytes()).hexdigest() for k, p in files.items()} == before
    msgs, meta = _read(out)

    imu = msgs["/imu/raw"]
    n = res.t_s.size
    assert len(imu) == n and rep["imu"]["frames_ok"] == n
    t = np.array([lt for lt, _ in imu], np.int64)
    np.testing.assert_array_equal(t, res.t0_ns + np.arange(1, n + 1) * PERIOD_NS)
    dth = np.array([[m.dtheta_x_rad, m.dtheta_y_rad, m.dtheta_z_rad] for _, m in imu])
    dv = np.array([[m.dv_x_m_per_s, m.dv_y_m_per_s, m.dv_z_m_per_s] for _, m in imu])
    np.testing.assert_array_equal(dth, res.dtheta_meas)  # bit for bit
    np.testing.assert_array_equal(dv, res.dv_meas)
    np.testing.assert_array_equal(dth, res.counts_gyro * LAYOUT.gyro_lsb_rad)
    assert all(m.dt_s == 1 / 64 and m.t_ns == lt for lt, m in imu)
    np.testing.assert_array_equal([m.counter for _, m in imu], np.arange(n) % 256)

    fix = msgs["/gps/fix"]
    ok = res.gps_fix_quality > 0
    assert 0 < len(fix) == int(ok.sum()) < res.gps_t_s.size  # the outage has no fixes
    t_fix = np.array([lt for lt, _ in fix], np.int64)
    gps_t_ns = res.t0_ns + np.round(res.gps_t_s * 1e9).astype(np.int64)
    np.testing.assert_array_equal(t_fix, gps_t_ns[ok])
    np.testing.assert_array_equal([m.latitude for _, m in fix], _nmea_degrees(res.gps_lat[ok]))
    np.testing.assert_array_equal([m.longitude for _, m in fix], _nmea_degrees(res.gps_lon[ok]))
    np.testing.assert_allclose([m.altitude for _, m in fix], res.gps_h[ok], rtol=0, atol=1e-9)
    # no GST in the simulated log: the sigmas of its fix quality (1 = GPS SPS: 1.5 m x HDOP per
    # horizontal axis), stored as APPROXIMATED
    assert all(m.position_covariance_type == 1 for _, m in fix)
    hd = np.clip(res.gps_hdop[ok], 0.5, 20.0)
    np.testing.assert_allclose([m.position_covariance[0] for _, m in fix], (1.5 * hd) ** 2, rtol=1e-12)
    vel = msgs["/gps/velocity"]
    np.testing.assert_allclose([m.speed_m_per_s for _, m in vel if np.isfinite(m.speed_m_per_s)],
                               res.gps_speed[ok], rtol=0, atol=1e-12)
    q = msgs["/gps/quality"]
    assert [m.num_satellites for _, m in q] == list(res.gps_num_sats[ok])

    src = json.loads(meta["insgps.sources"]["files"])
    assert src[0]["sha256"] == before["imu"] and src[1]["sha256"] == before["nmea"]
    assert meta["insgps.sources"]["start_time_source"] == "sidecar"
    assert json.loads(meta["insgps.mounting"]["imu_rotation_deg"]) == [1.0, 2.0, 3.0]
    assert json.loads(meta["insgps.mounting"]["lever_arm_m"]) == [0.5, 0.0, -1.2]
    stored = json.loads(meta["insgps.ingest_report"]["json"])
    assert stored["imu"]["frames_ok"] == n and stored["messages"]["/imu/raw"] == n


def test_byte_faults_lose_at_most_one_frame_each_and_are_counted(capture, tmp_path):
    res, files, d = capture
    data = bytearray(Path(files["imu"]).read_bytes())
    rng = np.random.default_rng(11)
    L = LAYOUT.frame_length
    n = len(data) // L
    frames = rng.choice(np.arange(5, n - 5, 4), size=40, replace=False)  # faults >= 4 frames apart
    kinds = np.arange(40) % 3
    for f, k in sorted(zip(frames, kinds), reverse=True):  # from the end: offsets stay valid
        pos = int(f) * L + int(rng.integers(0, L))
        if k == 0:
            data[pos] ^= int(rng.integers(1, 256))
        elif k == 1:
            del data[pos]
        else:
            data.insert(pos, int(rng.integers(0, 256)))
    bad = tmp_path / "imu.bp3010"
    bad.write_bytes(bytes(data))
    shutil.copy(Path(str(files["imu"]) + ".json"), tmp_path / "imu.bp3010.json")
    out = tmp_path / "run.mcap"
    rep = ingest_captures(imu=bad, gps=files["nmea"], output=out)
    msgs, _ = _read(out)
    imu = msgs["/imu/raw"]
    lost = n - len(imu)
    assert 1 <= lost <= 40
    assert rep["imu"]["dropped_frames"] == lost  # every lost frame counted
    t = np.array([lt for lt, _ in imu], np.int64)
    k = (t - res.t0_ns) // PERIOD_NS - 1  # sample index from the time axis (gaps kept)
    dth = np.array([[m.dtheta_x_rad, m.dtheta_y_rad, m.dtheta_z_rad] for _, m in imu])
    np.testing.assert_array_equal(dth, res.dtheta_meas[k])  # no silent corruption
    assert rep["imu"]["checksum_failures"] >= 1 and rep["imu"]["resyncs"] >= 1


def test_rerun_converts_gps_fix_to_map_points(capture, tmp_path):
    res, files, d = capture
    out = tmp_path / "run.mcap"
    ingest_captures(imu=files["imu"], gps=files["nmea"], output=out)
    rerun = Path(sys.executable).with_name("rerun")
    rrd = tmp_path / "run.rrd"
    subprocess.run([str(rerun), "mcap", "convert", str(out), "-o", str(rrd)], check=True,
                   capture_output=True, timeout=120)
    printed = subprocess.run([str(rerun), "rrd", "print", str(rrd)], check=True, capture_output=True,
                             text=True, timeout=120).stdout
    geo = [x for x in printed.splitlines() if "/gps/fix" in x and "GeoPoints:positions" in x]
    assert geo, printed[:2000]


def test_unknown_input_one_line_error_no_output(capture, tmp_path, capsys):
    res, files, d = capture
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(256)) * 20)
    out = tmp_path / "out.mcap"
    rc = main(["ingest", "--imu", str(junk), "--gps", str(files["nmea"]), "-o", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and "junk.bin" in err[0] and "byte 0" in err[0]
    assert not out.exists() and list(tmp_path.glob(".out.mcap*")) == []
    # an IMU capture given as GPS
    rc = main(["ingest", "--imu", str(files["imu"]), "--gps", str(files["imu"]), "-o", str(out)])
    assert rc != 0 and not out.exists()
    # a failure after parsing (no start time) leaves nothing either
    lone = tmp_path / "lone.bp3010"
    lone.write_bytes(Path(files["imu"]).read_bytes())
    rc = main(["ingest", "--imu", str(lone), "--gps", str(files["nmea"]), "-o", str(out)])
    assert rc != 0 and "start-time" in capsys.readouterr().err and not out.exists()


def test_cli_json_report_and_start_time(capture, tmp_path, capsys):
    res, files, d = capture
    lone = tmp_path / "lone.bp3010"
    lone.write_bytes(Path(files["imu"]).read_bytes())
    out = tmp_path / "run.mcap"
    rc = main(["ingest", "--imu", str(lone), "--gps", str(files["nmea"]), "-o", str(out),
               "--start-time", "2011-06-01T03:00:00.015625Z", "--json"])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["imu"]["start_time_source"] == "option"
    assert rep["imu"]["time_start_ns"] == 1306897200_015625000


@shared_data.needs("gpsd-ublox-esf")
def test_ubx_sensor_fusion_log_ingests_as_imu_and_gps(tmp_path):
    log = shared_data.path("gpsd-ublox-esf", "ublox-neo-m8u.log")
    assert detect_format(log.read_bytes(), "imu") == "ubx" == detect_format(log.read_bytes(), "gps")
    out = tmp_path / "ubx.mcap"
    rep = ingest_captures(imu=log, gps=log, output=out)
    msgs, meta = _read(out)
    assert len(msgs["/imu/raw"]) == 290 and len(msgs["/gps/fix"]) == 3
    lt, fix = msgs["/gps/fix"][1]  # gpsd's first TPV: 2021-05-26T16:52:45.000Z, lat 51.591017200
    assert round(lt / 1e6) == 1622047965000 and abs(fix.latitude - 51.5910172) < 1e-9
    assert fix.position_covariance_type == 2
    assert rep["imu"]["format"] == "ubx"


def test_kfgins_text_ingest_with_gps_week(tmp_path):
    week = 2200  # starts 2022-03-05T23:59:42Z (GPS - UTC = 18 s)
    sow = 100.0 + np.arange(200) * 0.01
    imu_rows = [f"{s:.3f} {1e-4:.9f} {-2e-4:.9f} {3e-4:.9f} 0.001 -0.002 0.098" for s in sow]
    (tmp_path / "imu.txt").write_text("\n".join(imu_rows) + "\n")
    gnss = [f"{s:.3f} 30.5 114.3 20.0 0.1 0.2 0.3" for s in (100.0, 101.0)]
    (tmp_path / "gnss.txt").write_text("\n".join(gnss) + "\n")
    out = tmp_path / "t.mcap"
    rc = main(["ingest", "--imu", str(tmp_path / "imu.txt"), "--gps", str(tmp_path / "gnss.txt"),
               "-o", str(out), "--gps-week", str(week)])
    assert rc == 0
    msgs, _ = _read(out)
    t0 = 1646524782 * 10**9  # 2022-03-05T23:59:42Z
    assert msgs["/gps/fix"][0][0] == t0 + 100 * 10**9
    assert msgs["/imu/raw"][0][0] == t0 + 100 * 10**9
    m = msgs["/imu/raw"][5][1]
    assert (m.dtheta_y_rad, m.dv_z_m_per_s) == (-2e-4, 0.098)
    f = msgs["/gps/fix"][0][1]
    assert list(f.position_covariance)[:1] == [pytest.approx(0.2**2)] and f.position_covariance_type == 2
    # no week anywhere: a clear error
    rc = main(["ingest", "--imu", str(tmp_path / "imu.txt"), "--gps", str(tmp_path / "gnss.txt"),
               "-o", str(tmp_path / "u.mcap")])
    assert rc != 0 and not (tmp_path / "u.mcap").exists()
