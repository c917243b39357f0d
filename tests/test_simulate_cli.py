"""``insgps simulate`` and pipeline.sim.simulate: the raw captures decode back to the simulation
(frames with numpy on LAYOUT.dtype, NMEA with pynmea2), same seed -> same bytes."""

import csv
import datetime as dt
import json
from functools import reduce
from pathlib import Path

import numpy as np
import polars as pl
import pynmea2
import pytest

from navcore.ins.units import DEG_TO_RAD, KNOT_TO_M_PER_S
from pipeline.sim import simulate as psim
from pipeline.cli.app import main
from schemas.bp3010 import LAYOUT

ARGS = ["--scenario", "straight", "--duration", "90", "--seed", "4", "--outage", "20:30"]
FILES = ("imu.bp3010", "imu.bp3010.json", "gps.nmea", "truth.parquet", "scenario.json")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "a"
    assert main(["simulate", str(out), *ARGS]) == 0
    res = psim.simulate_capture("straight", duration_s=90.0, seed=4, outages=[(20.0, 30.0)])
    return out, res


def test_same_seed_same_bytes(run, tmp_path, capsys):
    out, _ = run
    other = tmp_path / "b"
    assert main(["simulate", str(other), *ARGS, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 90 * 64 and summary["gps_fixes"] == 91 - 10
    for name in FILES:
        assert (out / name).read_bytes() == (other / name).read_bytes(), name
    third = tmp_path / "c"
    assert main(["simulate", str(third), *ARGS[:-3], "5", "--outage", "20:30"]) == 0
    assert (third / "imu.bp3010").read_bytes() != (out / "imu.bp3010").read_bytes()


def test_frames_checksums_counters_and_counts(run):
    out, res = run
    raw = np.frombuffer((out / "imu.bp3010").read_bytes(), dtype=np.uint8)
    assert raw.size == res.n_samples * 16
    rows = raw.reshape(-1, 16)
    assert np.all(rows[:, 0] == 0xA5)
    # checksum: sum of bytes 1..14 mod 256, computed here independently of LAYOUT.checksum
    assert np.array_equal(rows[:, 15], (rows[:, 1:15].astype(np.int64).sum(axis=1) % 256).astype(np.uint8))
    fr = np.frombuffer(raw.tobytes(), dtype=LAYOUT.dtype)
    assert np.array_equal(fr["counter"], np.arange(res.n_samples) % 256)
    got_g = np.column_stack([fr[n] for n in LAYOUT.gyro_fields])
    got_a = np.column_stack([fr[n] for n in LAYOUT.accel_fields])
    np.testing.assert_array_equal(got_g, res.counts_gyro)
    np.testing.assert_array_equal(got_a, res.counts_accel)
    # big-endian int16 on the wire: bytes 2-3 are dtheta_x
    be = (rows[:, 2].astype(np.int32) << 8 | rows[:, 3]).astype(np.uint16).view(np.int16)
    np.testing.assert_array_equal(be, res.counts_gyro[:, 0])
    # status: rate code 0 (64 Hz) in bits 4-5, no saturation in a gentle drive
    assert np.all(fr["status"] == 0)
    np.testing.assert_array_equal(got_g * LAYOUT.gyro_lsb_rad, res.dtheta_meas)


def test_sidecar_time_of_first_frame(run):
    out, res = run
    doc = json.loads((out / "imu.bp3010.json").read_text())
    assert doc["format"] == "bp3010-sidecar/1" and doc["rate_hz"] == 64 and doc["first_counter"] == 0
    assert doc["start_time_ns"] == res.t0_ns + 15_625_000
    t = dt.datetime(2011, 6, 1, 3, 0, 0, tzinfo=dt.timezone.utc)
    assert int(t.timestamp()) * 10**9 == res.t0_ns
    assert doc["start_time_utc"] == "2011-06-01T03:00:00.015625000Z"


def test_bp3010_parser_reads_the_capture(run):
    from pipeline.formats.bp3010 import read_bp3010

    out, res = run
    d = read_bp3010(out / "imu.bp3010")
    np.testing.assert_array_equal(d.t_ns, res.t0_ns + np.rint(res.t_s * 1e9).astype(np.int64))
    np.testing.assert_array_equal(d.dtheta_b, res.dtheta_meas)
    np.testing.assert_array_equal(d.dv_b, res.dv_meas)


def _nmea_lines(out):
    data = (out / "gps.nmea").read_bytes()
    assert data.endswith(b"\r\n")
    lines = data.decode("ascii").split("\r\n")[:-1]
    assert all("\n" not in ln and "\r" not in ln for ln in lines)
    return lines


def test_nmea_checksums_and_fields_decode_to_the_gps_values(run):
    out, res = run
    lines = _nmea_lines(out)
    m = res.gps_t_s.shape[0]
    assert len(lines) == 3 * m
    for ln in lines:
        body, star, cs = ln[1:].partition("*")
        assert ln[0] == "$" and star == "*"
        assert int(cs, 16) == reduce(lambda a, c: a ^ c, body.encode(), 0)
    t0 = dt.datetime.fromtimestamp(res.t0_ns // 10**9, tz=dt.timezone.utc)
    for k in range(m):
        gga, rmc, vtg = (pynmea2.parse(lines[3 * k + i]) for i in range(3))
        assert (gga.sentence_type, rmc.sentence_type, vtg.sentence_type) == ("GGA", "RMC", "VTG")
        assert gga.talker == "GP"
        t = t0 + dt.timedelta(seconds=float(res.gps_t_s[k]))
        assert gga.timestamp == t.time().replace(tzinfo=gga.timestamp.tzinfo)
        assert rmc.datestamp == t.date()
        if res.gps_fix_quality[k] > 0:
            assert gga.gps_qual == 1 and rmc.status == "A"
            assert gga.latitude * DEG_TO_RAD == pytest.approx(res.gps_lat[k], abs=1e-15)
            assert gga.longitude * DEG_TO_RAD == pytest.approx(res.gps_lon[k], abs=1e-15)
            assert float(gga.altitude) + float(gga.geo_sep) == pytest.approx(res.gps_h[k], abs=1e-9)
            assert float(gga.geo_sep) == res.geoid_separation_m
            assert int(gga.num_sats) == res.gps_num_sats[k]
            assert float(gga.horizontal_dil) == res.gps_hdop[k]
            assert float(rmc.spd_over_grnd) * KNOT_TO_M_PER_S == pytest.approx(res.gps_speed[k], abs=1e-12)
            assert float(rmc.true_course) * DEG_TO_RAD == pytest.approx(res.gps_course[k], abs=1e-12)
            assert float(vtg.spd_over_grnd_kts) == float(rmc.spd_over_grnd)
            assert float(vtg.true_track) == float(rmc.true_course)
        else:
            assert gga.gps_qual == 0 and gga.lat == "" and rmc.status == "V"
            assert int(gga.num_sats) == 0 and vtg.faa_mode == "N"
            assert 20.0 <= res.gps_t_s[k] < 30.0


def test_truth_parquet_columns_and_units(run):
    out, res = run
    df = pl.read_parquet(out / "truth.parquet")
    assert df.columns == ["t_ns", "time", "lat_deg", "lon_deg", "height_m", "vel_n_m_per_s", "vel_e_m_per_s",
                          "vel_d_m_per_s", "roll_deg", "pitch_deg", "yaw_deg"]
    assert df.schema["t_ns"] == pl.Int64 and df.schema["time"] == pl.Datetime("ns", "UTC")
    assert df.height == res.n_samples + 1
    t_ns = df["t_ns"].to_numpy()
    assert t_ns[0] == res.t0_ns and np.all(np.diff(t_ns) == 15_625_000)
    assert np.array_equal(df["time"].cast(pl.Int64).to_numpy(), t_ns)
    np.testing.assert_allclose(df["lat_deg"].to_numpy() * DEG_TO_RAD, res.truth_lat, rtol=1e-15)
    assert 21.0 < df["lat_deg"][0] < 21.1 and 105.7 < df["lon_deg"][0] < 105.9  # degrees, not rad
    np.testing.assert_allclose(df["yaw_deg"].to_numpy() * DEG_TO_RAD, res.truth_yaw, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(df["vel_d_m_per_s"].to_numpy(), res.truth_vel_n[:, 2])


def test_scenario_json(run):
    out, res = run
    doc = json.loads((out / "scenario.json").read_text())
    assert doc["scenario"] == "straight" and doc["seed"] == 4 and doc["imu_profile"] == "table2"
    assert doc["outages_s"] == [[20.0, 30.0]]
    assert doc["initial_state"]["lat_deg"] == pytest.approx(res.initial.lat / DEG_TO_RAD)
    assert sorted(doc["files"]) == sorted(FILES)


def test_rate_table_and_multi_position_schedules_written(tmp_path):
    out = tmp_path / "rt"
    assert main(["simulate", str(out), "--scenario", "rate-table", "--duration", "300"]) == 0
    rows = list(csv.DictReader((out / "rates.csv").open()))
    assert [r["axis"] for r in rows[:5]] == ["z"] * 5
    assert [float(r["rate_deg_per_s"]) for r in rows[:5]] == pytest.approx([0.0, 10.0, -10.0, 50.0, -50.0])
    assert all(float(r["t_end_s"]) > float(r["t_start_s"]) for r in rows)
    assert "rates.csv" in json.loads((out / "scenario.json").read_text())["files"]
    out = tmp_path / "mp"
    assert main(["simulate", str(out), "--scenario", "multi-position", "--duration", "180"]) == 0
    rows = list(csv.DictReader((out / "positions.csv").open()))
    assert len(rows) == 6
    assert [float(r["roll_deg"]) for r in rows] == pytest.approx([0, 180, 90, -90, 0, 0])
    assert [float(r["pitch_deg"]) for r in rows] == pytest.approx([0, 0, 0, 0, 90, -90])


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--scenario", "moon"], "unknown scenario"),
        (["--outage", "700"], "START:END"),
        (["--outage", "750:650"], "START < END"),
        (["--duration", "100"], "paper-drive"),
        (["--scenario", "static", "--imu-profile", "bogus"], "valid profiles"),
        (["--scenario", "static", "--duration", "-5"], "duration"),
    ],
)
def test_bad_input_is_one_line_error_and_nonzero_exit(tmp_path, capsys, argv, needle):
    out = tmp_path / "x"
    assert main(["simulate", str(out), *argv]) != 0
    err = capsys.readouterr().err.strip()
    assert err.startswith("insgps: error:") and needle in err and "\n" not in err
    assert not out.exists() or not any(out.iterdir())


def test_outage_none_disables_the_default(tmp_path):
    res = psim.simulate_capture("long-drive", duration_s=200.0, outages=[])
    assert res.outages == () and np.all(res.gps_fix_quality == 1)
    from pipeline.cli.cmd_simulate import parse_outages

    assert parse_outages(["none"]) == [] and parse_outages(None) is None
    assert parse_outages(["1:2", "3.5:4"]) == [(1.0, 2.0), (3.5, 4.0)]
