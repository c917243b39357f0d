"""The IMU's clock put on the GNSS clock by the turns both see (pipeline.formats.clock):
a logger's time-since-boot stamps and an 18 s leap-second mix-up are found to within tens of
milliseconds; stamps that already match, a drive without turns and ``--imu-clock keep`` are
left alone; the real kits are left alone."""

from __future__ import annotations

import json

import numpy as np
import pytest

import shared_data
from pipeline.formats.clock import MIN_SHIFT_S, align_imu_clock

NS = 1_000_000_000


@pytest.fixture(scope="module")
def car(tmp_path_factory):
    """A simulated consumer-MEMS drive: the ingested recording's IMU increments and GNSS."""
    from pipeline.formats.ingest import ingest_captures
    from pipeline.sim.simulate import simulate_capture, write_captures
    from pipeline.tables.frames import read_frame

    work = tmp_path_factory.mktemp("clock")
    sim = simulate_capture("paper-drive", duration_s=300.0, seed=1, imu_profile="consumer", outages=[])
    files = write_captures(sim, work / "cap")
    rec = work / "ref.mcap"
    ingest_captures(imu=files["imu"], gps=files["nmea"], output=rec, imu_clock="keep")
    imu = read_frame(str(rec), "/imu/raw")
    vel = read_frame(str(rec), "/gps/velocity")
    fix = read_frame(str(rec), "/gps/fix")
    k = np.clip(np.searchsorted(fix["t_ns"].to_numpy(), vel["t_ns"].to_numpy()), 0, fix.height - 1)
    return dict(
        work=work, nmea=files["nmea"],
        t_ns=imu["t_ns"].to_numpy(),
        dtheta=imu.select(["dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad"]).to_numpy(),
        dv=imu.select(["dv_x_m_per_s", "dv_y_m_per_s", "dv_z_m_per_s"]).to_numpy(),
        dt=imu["dt_s"].to_numpy(),
        g_t_ns=vel["t_ns"].to_numpy(),
        lat=fix["latitude_deg"].to_numpy()[k], lon=fix["longitude_deg"].to_numpy()[k],
        vel=vel.select(["vel_n_m_per_s", "vel_e_m_per_s", "vel_d_m_per_s"]).to_numpy(),
    )


def _align(c, late_s: float, velocity: bool = True):
    vel = c["vel"] if velocity else np.full_like(c["vel"], np.nan)
    t = c["t_ns"] + int(round(late_s * NS))
    return align_imu_clock(t, c["dtheta"], c["dv"], c["dt"], c["g_t_ns"], c["lat"], c["lon"], vel)


@pytest.mark.parametrize("late_s", [18.0, -37.25])
@pytest.mark.parametrize("velocity", [True, False])
def test_an_offset_clock_is_found_from_the_turns(car, late_s, velocity):
    """The IMU stamped ``late_s`` late (18 s: GPS time against a UTC receiver log): the shift
    is ``-late_s``, to 20 ms with the receiver's velocity, 100 ms from its positions alone."""
    shift_ns, info = _align(car, late_s, velocity)
    assert info["applied"], info
    assert shift_ns / NS == pytest.approx(-late_s, abs=0.02 if velocity else 0.1)
    assert info["rho"] > 0.8 and info["rho_at_zero"] < 0.3


def test_time_since_boot_stamps_are_put_on_the_gnss_clock(car, tmp_path):
    """An IMU CSV stamped in seconds since the logger booted: ingest moves it onto the GNSS
    clock (the report says so) and the spans overlap; the input is not modified."""
    from pipeline.cli.app import main
    from pipeline.tables.frames import read_frame

    t0 = int(car["t_ns"][0])
    boot = 12.5  # the first sample 12.5 s after boot
    rows = ["t_boot,gx,gy,gz,ax_mps2,ay_mps2,az_mps2"]
    dt = car["dt"]
    for t, w, f, d in zip(car["t_ns"], car["dtheta"], car["dv"], dt):
        tb = boot + (int(t) - t0) / NS
        rows.append(f"{tb:.6f},{w[0] / d:.9g},{w[1] / d:.9g},{w[2] / d:.9g},{f[0] / d:.9g},{f[1] / d:.9g},{f[2] / d:.9g}")
    csv = tmp_path / "imu.csv"
    csv.write_text("\n".join(rows) + "\n")
    before = csv.read_bytes()
    out = tmp_path / "run.mcap"
    assert main(["ingest", "--imu", str(csv), "--gps", str(car["nmea"]), "-o", str(out), "--json",
                 "--csv", "time_base=s"]) == 0
    assert csv.read_bytes() == before
    imu = read_frame(str(out), "/imu/raw")
    # the CSV's stamps are the ingested ones minus (t0 - boot): the shift undoes that
    got = imu["t_ns"].to_numpy()
    assert abs((int(got[0]) - t0) / NS) < 0.03
    kept = tmp_path / "kept.mcap"
    assert main(["ingest", "--imu", str(csv), "--gps", str(car["nmea"]), "-o", str(kept), "--csv", "time_base=s",
                 "--imu-clock", "keep"]) == 0
    assert read_frame(str(kept), "/imu/raw")["t_ns"].to_numpy()[0] == pytest.approx(boot * NS, abs=1e3)


def test_stamps_that_match_and_small_offsets_are_left_alone(car):
    for late_s in (0.0, 0.25):
        shift_ns, info = _align(car, late_s)
        assert shift_ns == 0 and not info["applied"]
        assert abs(info["shift_s"] + late_s) < MIN_SHIFT_S
        assert "fine estimate" in info["reason"] or "already match" in info["reason"]


def test_no_turns_no_alignment(car):
    """A drive whose GNSS shows no motion (all velocities and positions constant) gives no
    alignment, with the reason."""
    c = dict(car, vel=np.zeros_like(car["vel"]), lat=np.full_like(car["lat"], car["lat"][0]),
             lon=np.full_like(car["lon"], car["lon"][0]))
    shift_ns, info = _align(c, 30.0)
    assert shift_ns == 0 and not info["applied"]
    assert "in motion" in info["reason"]


@shared_data.needs("real/thor-flight75", "real/walk-0827")
@pytest.mark.parametrize("kit", ["thor-flight75", "walk-0827"])
def test_real_kits_are_left_as_stamped(kit, tmp_path):
    from pipeline.formats.ingest import ingest_captures

    k = shared_data.path("real") / kit
    rep = ingest_captures(imu=k / "imu.csv", gps=k / "gnss.nmea", output=tmp_path / "r.mcap")
    clock = rep["imu_clock"]
    assert not clock["applied"], json.dumps(clock)
    assert not clock.get("rate_applied"), json.dumps(clock.get("rate"))


def _write_csv(c, path, *, gyro_scale=1.0, names=("gx", "gy", "gz")):
    t0 = int(c["t_ns"][0])
    rows = ["t_unix_s," + ",".join(names) + ",ax_mps2,ay_mps2,az_mps2"]
    for t, w, f, d in zip(c["t_ns"], c["dtheta"], c["dv"], c["dt"]):
        rows.append(f"{int(t) / NS:.6f},{gyro_scale * w[0] / d:.9g},{gyro_scale * w[1] / d:.9g},"
                    f"{gyro_scale * w[2] / d:.9g},{f[0] / d:.9g},{f[1] / d:.9g},{f[2] / d:.9g}")
    path.write_text("\n".join(rows) + "\n")
    return t0


@pytest.mark.parametrize("imu_clock", ["auto", "keep"])
def test_a_gyro_in_degrees_under_names_that_say_no_unit(car, tmp_path, imu_clock):
    """``gx, gy, gz`` in deg/s: read as rad/s they turn 57.3 x the GNSS course, so ingest
    reads them as deg/s (the report says why); with rad/s values they stay."""
    from pipeline.formats.ingest import ingest_captures
    from pipeline.tables.frames import read_frame

    for scale, want in ((180.0 / np.pi, "deg/s"), (1.0, "rad/s")):
        csv = tmp_path / f"imu{scale:.0f}.csv"
        _write_csv(car, csv, gyro_scale=scale)
        out = tmp_path / f"r{scale:.0f}{imu_clock}.mcap"
        rep = ingest_captures(imu=csv, gps=car["nmea"], output=out, csv_options={"time_base": "s"},
                              imu_clock=imu_clock)
        assert rep["imu"]["options"]["gyro_unit"] == want
        got = read_frame(str(out), "/imu/raw").select(["dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad"]).to_numpy()
        np.testing.assert_allclose(got, car["dtheta"], rtol=1e-4, atol=1e-9)  # the CSV rounds the stamps to 1 us
        if want == "deg/s":
            assert "GNSS turns" in rep["imu"]["options_detected"]["gyro_unit"]


def test_gyro_names_that_say_rad_are_not_second_guessed(car, tmp_path):
    from pipeline.formats.ingest import ingest_captures

    csv = tmp_path / "imu.csv"
    _write_csv(car, csv, gyro_scale=180.0 / np.pi, names=("gx_radps", "gy_radps", "gz_radps"))
    rep = ingest_captures(imu=csv, gps=car["nmea"], output=tmp_path / "r.mcap", csv_options={"time_base": "s"})
    assert rep["imu"]["options"]["gyro_unit"] == "rad/s"
    assert not rep["imu"]["gyro_unit_silent"]


def test_a_stray_stamp_a_year_later_is_not_a_span_to_grid(car):
    """One IMU stamp a year after the rest: no 1 s grid of a year is built; the reason says so."""
    c = dict(car, t_ns=car["t_ns"].copy())
    c["t_ns"][-1] += 365 * 86400 * NS
    shift_ns, info = _align(c, 0.0)
    assert shift_ns == 0 and "days" in info["reason"]


@pytest.fixture(scope="module")
def long_drive_files(tmp_path_factory):
    """A 30 min consumer-MEMS drive as a user's files (IMU CSV in GPS seconds of week, RTK
    NMEA with five 30 s outages: ``benchmarks/logger_timing.py``'s writer)."""
    import sys

    sys.path.insert(0, str(shared_data.ROOT / "benchmarks"))
    import logger_timing
    from navcore.sim.simulate import simulate

    work = tmp_path_factory.mktemp("rate")
    sim = simulate("long-drive", duration_s=1800.0, seed=1, imu_profile="consumer", outages=[])
    csv, nmea = logger_timing.write_files(sim, 0.0, 0.0, work, 1)
    return csv, nmea, np.loadtxt(csv, delimiter=",", skiprows=1)


def _stretched(rows, ppm, path):
    d = rows.copy()
    d[:, 0] = d[0, 0] + (d[:, 0] - d[0, 0]) * (1.0 + ppm * 1e-6)
    np.savetxt(path, d, delimiter=",", fmt=["%.6f"] + ["%.9f"] * 3 + ["%.7f"] * 3,
               header="t_gps_s,gx_radps,gy_radps,gz_radps,ax_mps2,ay_mps2,az_mps2", comments="")
    return path


def test_an_imu_clock_that_runs_fast_is_put_on_the_gnss_rate(long_drive_files, tmp_path):
    """An IMU stamped by a clock 200 ppm fast (a microcontroller's counter): over 30 min its
    stamps run 0.36 s ahead, and as stamped the processing rejected 104 RTK fixes (7.6 m in the
    outages against 5.0 m).
    The turns, block by block, give the rate (-200 ppm to add, to 50 ppm); applied, no fix is
    rejected. The same drive on a true clock gets no rate."""
    from pipeline.formats.ingest import ingest_captures
    from pipeline.processing.process import process_recording

    csv, nmea, rows = long_drive_files
    rec = tmp_path / "fast.mcap"
    rep = ingest_captures(_stretched(rows, 200.0, tmp_path / "fast.csv"), [nmea], rec)
    clock = rep["imu_clock"]
    assert clock.get("rate_applied"), json.dumps(clock.get("rate"))
    assert clock["rate_ppm"] == pytest.approx(-200.0, abs=50.0)
    res = process_recording(rec, tmp_path / "fast.nav.mcap", variants="ekf15")
    assert res.variants[0].fixes_rejected == 0
    rep0 = ingest_captures(csv, [nmea], tmp_path / "true.mcap")
    assert not rep0["imu_clock"].get("rate_applied"), json.dumps(rep0["imu_clock"].get("rate"))
