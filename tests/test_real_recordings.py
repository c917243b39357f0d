"""What real recordings need: receiver sigmas from the fix quality, headers that say their
time base, position-only heading, the platform from the GNSS track, the defaults for an
IMU the file does not name, and the accuracy on the real kits in ../shared/data/real."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import shared_data
from navcore.ins.alignment import align
from navcore.engine.preprocess import detect_platform, rest_noise
from navcore.filters.config import FilterConfig
from navcore.engine.nav_types import GpsData, ImuData
from navcore.sim.simulate import simulate
from pipeline.formats.ingest import GGA_QUALITY_SIGMA_M, sigma_from_quality
from pipeline.formats.textlogs import gps_to_utc_ns, parse_imu_csv

ROOT = Path(__file__).resolve().parents[1]
KITS = shared_data.path("real")
#: the tests that read the walk kit
needs_walk = shared_data.needs("real/walk-0827")


# ------------------------------------------------------------------ fix quality -> sigma
@pytest.mark.parametrize("quality, hdop, h, v", [
    (1, 1.0, 1.5, 3.0),     # SPS at HDOP 1
    (1, 2.0, 3.0, 6.0),     # SPS scales with HDOP
    (2, 1.0, 0.7, 1.4),     # DGPS
    (9, 3.0, 2.1, 4.2),     # SBAS (NMEA 4.11) scales with HDOP
    (3, 1.0, 1.5, 3.0),     # PPS
    (4, 0.6, 0.02, 0.04),   # RTK fixed: centimetres, never below the table at HDOP < 1
    (4, 2.0, 0.04, 0.08),   # RTK fixed at a poor HDOP
    (5, 1.0, 0.30, 0.60),   # RTK float: decimetres
    (6, 1.0, 10.0, 20.0),   # dead reckoning
    (7, 1.0, 1.0, 2.0),     # manual input
    (8, 1.0, 1.5, 3.0),     # simulator
])
def test_every_gga_quality_has_a_sigma(quality, hdop, h, v):
    s = sigma_from_quality(np.array([quality]), np.array([hdop]))
    assert s.shape == (1, 3)
    assert s[0] == pytest.approx([h, h, v])


def test_unknown_quality_and_hdop():
    s = sigma_from_quality(np.array([0, 42, 1]), np.array([1.0, 1.0, np.nan]))
    assert np.all(np.isnan(s[:2]))
    assert s[2] == pytest.approx([1.5, 1.5, 3.0])  # an unknown HDOP counts as 1
    assert set(GGA_QUALITY_SIGMA_M) == set(range(1, 10))


def _nmea(body: str) -> bytes:
    c = 0
    for ch in body.encode():
        c ^= ch
    return f"${body}*{c:02X}\r\n".encode()


def test_ingest_rtk_fixed_gives_centimetre_covariance(tmp_path):
    from pipeline.tables.frames import read_frame
    from pipeline.formats.ingest import ingest_captures

    lines = []
    for k in range(20):
        hh, mm, ss = 12, 0, k
        q = 4 if k < 10 else 5
        lines.append(_nmea(f"GNGGA,{hh:02d}{mm:02d}{ss:02d}.00,4005.8014960,N,10508.8299900,W,{q},25,0.9,"
                           f"1601.435,M,-21.387,M,,"))
        lines.append(_nmea(f"GNRMC,{hh:02d}{mm:02d}{ss:02d}.00,A,4005.8014960,N,10508.8299900,W,0.010,,280825,,,R"))
    (tmp_path / "g.nmea").write_bytes(b"".join(lines))
    # GPS seconds of week of 2025-08-28 12:00:00 UTC (Thursday, week 2381) and 18 leap seconds
    sow0 = 4 * 86400 + 12 * 3600 + 18
    t = sow0 - 1.0 + 0.01 * np.arange(2300)
    rows = "\n".join(f"{x:.3f},0,0,0,0,0,-9.8" for x in t)
    (tmp_path / "imu.csv").write_text("t_gps_s,gx_radps,gy_radps,gz_radps,ax_mps2,ay_mps2,az_mps2\n" + rows + "\n")
    rep = ingest_captures(tmp_path / "imu.csv", tmp_path / "g.nmea", tmp_path / "r.mcap")
    assert rep["overlap"] is True  # t_gps_s read as GPS seconds of week, the week from the RMC date
    fix = read_frame(str(tmp_path / "r.mcap"), "/gps/fix")
    cov = np.stack([fix[f"position_covariance_{i}_m2"].to_numpy() for i in range(9)], axis=1)
    types = fix["position_covariance_type"].to_numpy()
    assert np.all(types == 1)  # APPROXIMATED: from the fix quality, not the receiver's own figure
    assert np.sqrt(cov[:10, 0]) == pytest.approx(0.02) and np.sqrt(cov[:10, 8]) == pytest.approx(0.04)
    assert np.sqrt(cov[10:, 0]) == pytest.approx(0.30) and np.sqrt(cov[10:, 8]) == pytest.approx(0.60)


# ------------------------------------------------------------------ CSV headers
def test_csv_t_gps_s_is_gps_seconds_of_week():
    text = b"t_gps_s,gx_radps,gy_radps,gz_radps,ax_mps2,ay_mps2,az_mps2\n408640.5,0,0,0,0,0,0\n408640.51,0,0,0,0,0,0\n"
    d = parse_imu_csv(text, gps_week=2381)
    assert d.t_ns[0] == gps_to_utc_ns(2381, np.array([408640.5]))[0]
    assert d.report["options"]["time_base"] == "sow"
    with pytest.raises(Exception, match="week"):
        parse_imu_csv(text)  # seconds of week without a week is an error, not 1970


def test_csv_units_from_column_names():
    text = b"time_ns,gx_dps,gy_dps,gz_dps,ax_g,ay_g,az_g\n1000000000,1,0,0,0,0,-1\n1010000000,1,0,0,0,0,-1\n"
    d = parse_imu_csv(text)
    assert d.report["options"]["gyro_unit"] == "deg/s" and d.report["options"]["accel_unit"] == "g"
    assert d.dtheta[1, 0] == pytest.approx(np.radians(1.0) * 0.01)
    assert d.dv[1, 2] == pytest.approx(-9.80665 * 0.01)
    assert d.t_ns[0] == 1_000_000_000


# ------------------------------------------------------------------ platform
def _track(speed, climb_rate=0.0, n=120, dt=1.0):
    t = np.arange(n) * dt
    lat0 = np.radians(45.0)
    north = speed * t
    return GpsData(t_s=t, lat_rad=lat0 + north / 6.371e6, lon_rad=np.full(n, -1.6), height_m=100.0 + climb_rate * t,
                   vel_n=np.full((n, 3), np.nan), sigma_pos_ned_m=np.full((n, 3), np.nan),
                   sigma_vel_ned_m_per_s=np.full((n, 3), np.nan))


def test_platform_from_the_gnss_track():
    assert detect_platform(_track(1.3)) == "pedestrian"
    assert detect_platform(_track(15.0)) == "car"
    assert detect_platform(_track(20.0, climb_rate=5.0)) == "aircraft"
    assert detect_platform(_track(90.0)) == "aircraft"
    assert detect_platform(None) == "car"


# ------------------------------------------------------------------ heading without velocity
@pytest.mark.parametrize("scenario", ["straight", "figure-eight"])
def test_position_only_receiver_heading_from_acceleration(scenario):
    s = simulate(scenario, duration_s=120.0, seed=1)
    g = s.gps_data()
    g = dataclasses.replace(g, vel_n=np.full_like(np.asarray(g.vel_n), np.nan))
    al, _ = align(s.imu_data(), g, FilterConfig.from_profile())
    assert al["heading_source"] == "acceleration_match"
    err = np.degrees(np.angle(np.exp(1j * (al["yaw_rad"] - s.truth_yaw[0]))))
    assert abs(err) < 3.0
    # the reported sigma covers the error
    assert abs(err) < 3.0 * np.degrees(al["heading_sigma_rad"])


def test_rest_noise_recovers_a_white_noise_density():
    rng = np.random.default_rng(3)
    n, dt = 20000, 0.01
    N_g, N_a = 2e-4, 3e-3  # rad/sqrt(s), m/s/sqrt(s)
    dth = rng.normal(0.0, N_g * np.sqrt(dt), (n, 3))
    dv = rng.normal(0.0, N_a * np.sqrt(dt), (n, 3)) + np.array([0.0, 0.0, -9.8 * dt])
    imu = ImuData(t_s=dt * (1 + np.arange(n)), dtheta_b=dth, dv_b=dv, dt_s=np.full(n, dt))
    g, a = rest_noise(imu, 0.0, n * dt)
    assert g == pytest.approx(np.full(3, N_g), rel=0.03)
    assert a == pytest.approx(np.full(3, N_a), rel=0.03)


def test_rest_mean_scatter_sees_a_rest_that_moves():
    """Batch means: for white noise the error of the mean rate is N / sqrt(T); a hand that
    sways at "rest" makes the mean (the gyro bias of the alignment) worse, and the scatter
    says by how much where the white-noise formula does not."""
    from navcore.engine.preprocess import rest_mean_scatter

    rng = np.random.default_rng(5)
    n, dt = 3000, 0.01  # 30 s at 100 Hz
    N_g = 2e-4
    t = dt * (1 + np.arange(n))
    dth = rng.normal(0.0, N_g * np.sqrt(dt), (n, 3))
    dv = np.tile([0.0, 0.0, -9.8 * dt], (n, 1))
    imu = ImuData(t_s=t, dtheta_b=dth, dv_b=dv, dt_s=np.full(n, dt))
    g, _ = rest_mean_scatter(imu, 0.0, n * dt)
    white = N_g / np.sqrt(n * dt)
    assert np.all(g > 0.5 * white) and np.all(g < 2.0 * white)
    # a sway of 0.02 rad/s at 0.13 Hz (a hand), white noise as before
    sway = 0.02 * np.sin(2 * np.pi * 0.13 * t)[:, None] * dt
    g2, _ = rest_mean_scatter(ImuData(t_s=t, dtheta_b=dth + sway, dv_b=dv, dt_s=np.full(n, dt)), 0.0, n * dt)
    assert np.all(g2 > 10.0 * white)
    # too short for three batches
    assert rest_mean_scatter(imu, 0.0, 2.0) is None


def test_generic_defaults_do_not_assume_a_bp3010():
    from pipeline.processing.config import base_config

    bp = base_config({"insgps.sources": {"imu_format": "bp3010"}})
    gen = base_config({"insgps.sources": {"imu_format": "csv"}})
    t2 = FilterConfig.from_profile("table2")
    assert np.array_equal(bp.gyro_white_noise_rad_per_sqrt_s, t2.gyro_white_noise_rad_per_sqrt_s)
    # the generic consumer-MEMS floor is an order of magnitude above the BP3010's Table II
    assert np.all(gen.gyro_white_noise_rad_per_sqrt_s > 5 * t2.gyro_white_noise_rad_per_sqrt_s)
    assert gen.noise_from_rest and gen.platform == "auto" and gen.gps_error_correlation_time_s == 0.0
    assert gen.gyro_bias_sigma_rad_per_s >= np.radians(1.0) and gen.accel_bias_sigma_m_per_s2 >= 0.3


# ------------------------------------------------------------------ the real kits
def _kit(name):
    return KITS / name  # (the tests that use it are marked: they skip without it)


@pytest.fixture(scope="module")
def walk_run(tmp_path_factory):
    """The walk kit with every fix, ingested and processed as a user would (the kit's
    mounting and lever arm only)."""
    kit = _kit("walk-0827")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import real_data

    from pipeline.formats.ingest import ingest_captures
    from pipeline.processing.process import process_recording

    meta = json.loads((kit / "meta.json").read_text())
    rpy, lever = real_data.kit_mounting(meta)
    tmp = tmp_path_factory.mktemp("walk")
    ingest_captures(kit / "imu.csv", kit / "gnss.nmea", tmp / "w.mcap", imu_rotation_deg=rpy, lever_arm_m=lever)
    res = process_recording(tmp / "w.mcap", tmp / "w.nav.mcap", variants="ekf15,smoother")
    scorer = real_data._scorer(KITS)
    truth = scorer.load_truth(str(kit / "reference.txt"))
    windows = json.loads((kit / "outages.json").read_text())["windows"]
    scores = {v: scorer.evaluate(truth, real_data.trajectory(tmp / "w.nav.mcap", v, int(meta["gps_week"])), windows,
                                 lever) for v in ("ekf15", "smoother")}
    return res, scores


@needs_walk
def test_walk_kit_rtk_fixes_are_followed_and_none_rejected(walk_run):
    res, scores = walk_run
    by = {v.name: v for v in res.variants}
    # RTK fixed at 1 Hz: centimetres (before the fix moved to the epoch with the right sign
    # and the RTK sigma from GGA quality 4, this was 1-2 m)
    assert scores["ekf15"]["outside_settled"]["h_rms"] < 0.06
    assert scores["smoother"]["outside_settled"]["h_rms"] < 0.03
    assert by["ekf15"].fixes_rejected <= 0.01 * res.gps_fixes
    assert by["ekf15"].gps_pos_nis_count > 100 and np.isfinite(by["ekf15"].gps_pos_nis_mean)


@needs_walk
def test_walk_kit_outages_bridged_by_the_default_processing(tmp_path):
    """The kit's two 20 s outages, default processing: the start "rest" is a hand holding
    the device, so the gyro bias it gives is only as good as its batch means; with the
    white-noise sigma alone (before) ekf15 drifted 4.3 and 4.0 m, now 1.0 and 2.3 m
    (KF-GINS, given the kit's initial state and noise: 0.58 and 2.95 m)."""
    kit = _kit("walk-0827")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import real_data

    from pipeline.formats.ingest import ingest_captures
    from pipeline.processing.process import process_recording

    meta = json.loads((kit / "meta.json").read_text())
    rpy, lever = real_data.kit_mounting(meta)
    ingest_captures(kit / "imu.csv", kit / "gnss_outage.nmea", tmp_path / "w.mcap", imu_rotation_deg=rpy,
                    lever_arm_m=lever)
    process_recording(tmp_path / "w.mcap", tmp_path / "w.nav.mcap", variants="ekf15")
    scorer = real_data._scorer(KITS)
    truth = scorer.load_truth(str(kit / "reference.txt"))
    windows = json.loads((kit / "outages.json").read_text())["windows"]
    e = scorer.evaluate(truth, real_data.trajectory(tmp_path / "w.nav.mcap", "ekf15", int(meta["gps_week"])),
                        windows, lever)
    assert e["outage_summary"]["rms_of_max_h"] < 2.5


@needs_walk
def test_walk_kit_heading_and_platform_from_the_data(tmp_path):
    kit = _kit("walk-0827")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import real_data

    from pipeline.tables.frames import read_frame
    from pipeline.formats.ingest import ingest_captures
    from pipeline.processing.process import process_recording

    meta = json.loads((kit / "meta.json").read_text())
    rpy, lever = real_data.kit_mounting(meta)
    ingest_captures(kit / "imu.csv", kit / "gnss_outage.nmea", tmp_path / "w.mcap", imu_rotation_deg=rpy,
                    lever_arm_m=lever)
    process_recording(tmp_path / "w.mcap", tmp_path / "w.nav.mcap", variants="ekf15")
    ev = read_frame(str(tmp_path / "w.nav.mcap"), "/nav/ekf15/events")
    msgs = dict(zip(ev["name"].to_list(), ev["message"].to_list()))
    assert msgs["ekf15/platform"].startswith("platform pedestrian")
    # the kit's acceleration-consistent device heading is 158.5 deg (its README, 4.11)
    import re

    yaw = float(re.search(r"(-?[\d.]+) deg at the start", msgs["ekf15/heading_init"]).group(1))
    assert abs(((yaw - 158.54) + 180) % 360 - 180) < 6.0


# ------------------------------------------------------------------ timing
def _rtk_gps(s, sigma_m=0.02, seed=0):
    """1 Hz fixes of the simulator's truth with a white error of ``sigma_m`` (an RTK receiver)."""
    rng = np.random.default_rng(seed)
    tg = np.arange(1.0, float(s.truth_t_s[-1]) - 1.0, 1.0)
    k = np.searchsorted(s.truth_t_s, tg)
    n = k.size
    return GpsData(t_s=tg, lat_rad=s.truth_lat[k] + rng.normal(0.0, sigma_m / 6.37e6, n),
                   lon_rad=s.truth_lon[k] + rng.normal(0.0, sigma_m / 6.37e6, n),
                   height_m=s.truth_h[k] + rng.normal(0.0, 2 * sigma_m, n), vel_n=np.full((n, 3), np.nan),
                   sigma_pos_ned_m=np.tile([sigma_m, sigma_m, 2 * sigma_m], (n, 1)),
                   sigma_vel_ned_m_per_s=np.full((n, 3), np.nan))


def test_time_offset_on_a_periodic_path_is_not_the_acceleration_consistencys_false_peak():
    """A figure eight repeats its accelerations: the acceleration consistency puts the IMU
    offset of a drive that has none at -0.35 s. The innovations' likelihood at the stamps as
    given beats every point around that estimate, so the search is made around zero and the
    offset applied is a few ms (before: -0.35 s applied, 62 of 900 RTK fixes rejected)."""
    from navcore.engine.engine import run_variant

    s = simulate("figure-eight", duration_s=300.0, seed=1, imu_profile="consumer", outages=[])
    res = run_variant("ekf15", s.imu_data(), _rtk_gps(s, 0.02), FilterConfig.generic_mems(platform="car"))
    info = res.alignment["imu_time_offset"]
    if abs(info["acceleration_consistency"]["estimate_s"]) > 0.1:  # the false peak (-0.35 s here)
        assert "acceleration_consistency_rejected" in info["likelihood"]
    assert abs(res.alignment["imu_time_offset_s"]) < 0.01


def test_time_offset_applied_is_the_estimate_shrunk_by_its_uncertainty():
    """A logger's offset is a few hundred ms at most: an estimate of 20 +- 22 ms is applied
    as its minimum-mean-square-error value (not dropped as "not significant"), one that the
    data do not determine (sigma above 50 ms), at the search edge or below 3 ms is not."""
    from navcore.engine.prepare import TIME_OFFSET_PRIOR_SIGMA_S, time_offset_to_apply

    p2 = TIME_OFFSET_PRIOR_SIGMA_S**2
    assert time_offset_to_apply(0.020, 0.022) == pytest.approx(0.020 * p2 / (p2 + 0.022**2))
    assert 0.018 < time_offset_to_apply(0.020, 0.022) < 0.020
    assert time_offset_to_apply(-0.25, 0.002) == pytest.approx(-0.25, abs=1e-4)
    assert time_offset_to_apply(0.020, 0.08) == 0.0
    assert time_offset_to_apply(0.2, 0.01, at_search_edge=True) == 0.0
    assert time_offset_to_apply(0.002, 0.001) == 0.0
    assert time_offset_to_apply(float("nan"), 0.01) == 0.0


@pytest.mark.parametrize("late_s", [0.25, -0.1])
def test_imu_time_offset_recovered(late_s):
    from navcore.engine.engine import StreamRun

    s = simulate("paper-drive", duration_s=300.0, seed=2)
    imu = s.imu_data()
    late = ImuData(t_s=np.asarray(imu.t_s) + late_s, dtheta_b=imu.dtheta_b, dv_b=imu.dv_b, dt_s=imu.dt_s)
    run = StreamRun(["ekf15"], late, _rtk_gps(s), FilterConfig.generic_mems(platform="car"))
    info = run.prep.alignment["imu_time_offset"]
    assert info["applied"]
    # the offset is what to add to the IMU's stamps: -late
    assert run.prep.time_offset_s == pytest.approx(-late_s, abs=0.010)
    assert info["sigma_s"] < 0.02


def test_time_offset_from_sps_fixes_stays_at_the_truth():
    """SPS-grade fixes (2 m) with the receiver's velocity: the acceleration consistency does
    not determine the offset (1-sigma above 50 ms), the innovations' likelihood does, and
    what is applied is within 10 ms of the truth (0): noise does not make an offset."""
    from navcore.engine.engine import StreamRun

    s = simulate("paper-drive", duration_s=300.0, seed=2)
    run = StreamRun(["ekf15"], s.imu_data(), s.gps_data(), FilterConfig.generic_mems(platform="car"))
    info = run.prep.alignment["imu_time_offset"]
    assert info["acceleration_consistency"]["sigma_s"] > 0.05
    assert info["method"] == "likelihood" and info["sigma_s"] < 0.02
    assert abs(run.prep.time_offset_s) < 0.010


def test_small_time_offset_found_by_the_likelihood():
    """An IMU 15 ms late under centimetre fixes (a size the acceleration consistency gets
    only to +-12 ms): the likelihood refinement puts it within 5 ms, with a 1-sigma under
    10 ms."""
    from navcore.engine.engine import StreamRun

    s = simulate("paper-drive", duration_s=300.0, seed=3)
    imu = s.imu_data()
    late = ImuData(t_s=np.asarray(imu.t_s) + 0.015, dtheta_b=imu.dtheta_b, dv_b=imu.dv_b, dt_s=imu.dt_s)
    run = StreamRun(["ekf15"], late, _rtk_gps(s), FilterConfig.generic_mems(platform="car"))
    info = run.prep.alignment["imu_time_offset"]
    assert info["method"] == "likelihood" and info["sigma_s"] < 0.010
    assert run.prep.time_offset_s == pytest.approx(-0.015, abs=0.005)


def test_time_offset_likelihood_leaves_out_the_settling_after_outages():
    """The innovations of the first 10 s after the first fix and after a gap are left out of
    the likelihood (they measure the outage's drift)."""
    from navcore.engine.prepare import TIME_OFFSET_LIK_SETTLE_S, _settled

    fixes = np.concatenate([np.arange(0.0, 60.0), np.arange(80.0, 140.0)])
    t = np.array([5.0, 9.99, 10.0, 59.0, 81.0, 89.9, 90.0, 139.0])
    assert TIME_OFFSET_LIK_SETTLE_S == 10.0
    assert _settled(t, fixes).tolist() == [False, False, True, True, False, False, True, True]
    assert not _settled(np.array([-1.0]), fixes).any()


def test_gnss_velocity_lag_recovered():
    from navcore.engine.preprocess import gnss_velocity_lag

    s = simulate("figure-eight", duration_s=300.0, seed=1)
    g = _rtk_gps(s, sigma_m=0.01)
    # the receiver's velocity 0.15 s behind its positions
    k = np.searchsorted(s.truth_t_s, g.t_s - 0.15)
    g = dataclasses.replace(g, vel_n=s.truth_vel_n[k])
    lag, info = gnss_velocity_lag(g)
    assert lag == pytest.approx(0.15, abs=0.01)
    g0 = dataclasses.replace(g, vel_n=s.truth_vel_n[np.searchsorted(s.truth_t_s, g.t_s)])
    assert abs(gnss_velocity_lag(g0)[0]) < 0.01


def test_gnss_velocity_lag_across_outages_and_only_when_significant():
    """Outages in the fixes (as a recording with GNSS withheld has): the lag is still found,
    from the fixes whose neighbourhood has no gap (before, the midpoint velocities were
    interpolated across the outages); a velocity with no lag and a noisy one give none."""
    from navcore.engine.preprocess import VEL_LAG_MIN_F, gnss_velocity_lag

    s = simulate("figure-eight", duration_s=300.0, seed=1)
    g = _rtk_gps(s, sigma_m=0.01)
    k = np.searchsorted(s.truth_t_s, g.t_s - 0.15)
    g = dataclasses.replace(g, vel_n=s.truth_vel_n[k])
    keep = ~(((g.t_s > 60) & (g.t_s < 90)) | ((g.t_s > 150) & (g.t_s < 170)) | ((g.t_s > 230) & (g.t_s < 250)))
    gw = dataclasses.replace(g, **{f.name: np.asarray(getattr(g, f.name))[keep] for f in dataclasses.fields(g)})
    lag, info = gnss_velocity_lag(gw)
    assert lag == pytest.approx(0.15, abs=0.015)
    assert info["f_statistic"] > VEL_LAG_MIN_F
    rng = np.random.default_rng(4)
    v0 = s.truth_vel_n[np.searchsorted(s.truth_t_s, gw.t_s)]
    noisy = dataclasses.replace(gw, vel_n=v0 + rng.normal(0.0, 0.5, v0.shape))
    lag0, info0 = gnss_velocity_lag(noisy)
    assert lag0 == 0.0 and info0["f_statistic"] < VEL_LAG_MIN_F


@pytest.mark.parametrize("yaw_deg, pitch_deg", [(2.0, 1.5), (-3.0, 0.0)])
def test_car_mounting_residual_recovered(yaw_deg, pitch_deg):
    """An IMU turned in the car by a yaw and pitch nobody told the pipeline: the vehicle
    frame of the non-holonomic constraint comes out of the data."""
    from navcore.engine.engine import StreamRun
    from navcore.ins.rotations import dcm_from_euler

    s = simulate("paper-drive", duration_s=400.0, seed=2)
    imu = s.imu_data()
    C_vb = dcm_from_euler(0.0, np.radians(pitch_deg), np.radians(yaw_deg))  # the IMU in the car
    C_bv = C_vb.T
    rot = ImuData(t_s=imu.t_s, dtheta_b=np.asarray(imu.dtheta_b) @ C_bv.T, dv_b=np.asarray(imu.dv_b) @ C_bv.T,
                  dt_s=imu.dt_s)
    run = StreamRun(["ekf15"], rot, s.gps_data(), FilterConfig.generic_mems(platform="car"))
    info = run.prep.alignment["mounting_residual"]
    assert info["applied"]
    # the vehicle's forward axis seen from the IMU: yaw -yaw_deg, pitch -pitch_deg
    assert info["yaw_deg"] == pytest.approx(-yaw_deg, abs=0.25)
    assert info["pitch_deg"] == pytest.approx(-pitch_deg, abs=0.25)
    # and the processing frame is the car's: its corrected mounting undoes the rotation
    np.testing.assert_allclose(run.prep.mounting_residual @ C_bv, np.eye(3), atol=np.radians(0.3))


def _outage_rms(s, res, outages):
    n = res.nav
    k = np.clip(np.searchsorted(s.truth_t_s, n.t_s), 0, len(s.truth_t_s) - 1)
    e = np.hypot((n.lat_rad - s.truth_lat[k]) * 6.371e6, (n.lon_rad - s.truth_lon[k]) * 6.371e6 * np.cos(s.truth_lat[k]))
    return float(np.sqrt(np.mean([e[(n.t_s > a) & (n.t_s < b)].max() ** 2 for a, b in outages])))


def test_nhc_point_of_an_imu_ahead_of_the_rear_axle():
    """A consumer-MEMS car whose IMU sits 1.5 m ahead of the rear axle, nobody said so: in
    every turn the IMU slides sideways at omega_z * 1.5 m, which a constraint at the IMU
    calls a violation. The point where the car does not slip comes out of the turns with
    GNSS (-1.5 m, the axle behind), and the outages drift as with the IMU on the axle;
    without it (estimate_mounting off) they drift more than twice as far. Given in the
    configuration, the point is used as is."""
    from navcore.engine.engine import run_variant

    outages = [(120.0, 150.0), (240.0, 270.0), (330.0, 360.0)]
    runs = {}
    for name, at, cfg in (
            ("axle", None, FilterConfig.generic_mems(platform="car")),
            ("found", [1.5, 0.0, 0.0], FilterConfig.generic_mems(platform="car")),
            ("none", [1.5, 0.0, 0.0], FilterConfig.generic_mems(platform="car", estimate_mounting=False)),
            ("given", [1.5, 0.0, 0.0], FilterConfig.generic_mems(platform="car", nhc_point_m=np.array([-1.5, 0.0, 0.0])))):
        s = simulate("figure-eight", duration_s=400.0, seed=2, imu_profile="consumer", outages=outages,
                     imu_from_point_m=at)
        res = run_variant("ekf15", s.imu_data(), s.gps_data(), cfg)
        runs[name] = (_outage_rms(s, res, outages), res.alignment.get("nhc_point"), res)
    axle, found, none, given = (runs[k][0] for k in ("axle", "found", "none", "given"))
    info = runs["found"][1]
    assert info["applied"] and info["source"] == "data"
    assert info["forward_m"] == pytest.approx(-1.5, abs=0.1)
    assert any(ev.kind == "nhc_point" and "applied" in ev.message for ev in runs["found"][2].events)
    assert not runs["axle"][1]["applied"]  # on the axle: no point found, none applied
    assert found <= 1.1 * axle
    assert none >= 2.0 * found
    assert runs["given"][1]["source"] == "configuration" and given <= 1.1 * axle


@pytest.fixture(scope="module")
def car_drive():
    from navcore.engine.engine import run_variant

    s = simulate("paper-drive", duration_s=400.0, seed=2)
    ref = run_variant("ekf15", s.imu_data(), s.gps_data(), FilterConfig.generic_mems(platform="car"))
    return s, _h_rms(s, ref)


def _h_rms(s, res):
    n = res.nav
    k = np.clip(np.searchsorted(s.truth_t_s, n.t_s), 0, len(s.truth_t_s) - 1)
    e = np.hypot((n.lat_rad - s.truth_lat[k]) * 6.371e6,
                 (n.lon_rad - s.truth_lon[k]) * 6.371e6 * np.cos(s.truth_lat[k]))
    return float(np.sqrt(np.mean(e**2)))


@pytest.mark.parametrize("roll_deg, yaw_deg", [(0.0, 180.0), (90.0, 180.0), (0.0, 90.0)])
def test_imu_turned_in_the_car_beyond_the_mounting_given(car_drive, roll_deg, yaw_deg):
    """A board mounted backwards, or on its side, and nobody said so: the course gives the
    car's heading, not the IMU's, so the heading comes from the accelerations and the
    constraint's frame from the data. Before the check, backwards was 137 m rms (980 m max)."""
    from navcore.engine.engine import run_variant
    from navcore.ins.alignment import align
    from navcore.ins.rotations import dcm_from_euler

    s, h_ref = car_drive
    imu = s.imu_data()
    C_bv = dcm_from_euler(np.radians(roll_deg), 0.0, np.radians(yaw_deg)).T
    rot = ImuData(t_s=imu.t_s, dtheta_b=np.asarray(imu.dtheta_b) @ C_bv.T, dv_b=np.asarray(imu.dv_b) @ C_bv.T,
                  dt_s=imu.dt_s)
    cfg = FilterConfig.generic_mems(platform="car")
    first, ev = align(rot, s.gps_data(), cfg)  # as the first pass sees it: the mounting given (none)
    assert first["heading_source"] == "acceleration_match"
    assert (np.degrees(first["course_minus_imu_heading_rad"]) + yaw_deg + 180.0) % 360.0 - 180.0 == \
        pytest.approx(0.0, abs=5.0)
    assert "the IMU is turned" in ev.message
    res = run_variant("ekf15", rot, s.gps_data(), cfg)
    info = res.alignment["mounting_residual"]
    assert info["applied"]
    assert (info["yaw_deg"] + yaw_deg + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=0.5)
    assert _h_rms(s, res) < 1.1 * h_ref


def test_mounting_check_leaves_an_imu_mounted_as_given_alone(car_drive):
    """A few degrees of mounting residual is the residual estimator's: the course's heading
    is kept (the accelerations' agrees within the check)."""
    from navcore.ins.alignment import align
    from navcore.ins.rotations import dcm_from_euler

    s, _h = car_drive
    imu = s.imu_data()
    C_bv = dcm_from_euler(0.0, 0.0, np.radians(3.0)).T
    rot = ImuData(t_s=imu.t_s, dtheta_b=np.asarray(imu.dtheta_b) @ C_bv.T, dv_b=np.asarray(imu.dv_b) @ C_bv.T,
                  dt_s=imu.dt_s)
    al, _ev = align(rot, s.gps_data(), FilterConfig.generic_mems(platform="car"))
    assert al["heading_source"] == "gps_course"
    assert not np.isfinite(al["course_minus_imu_heading_rad"])


@pytest.mark.parametrize("cut_s, position_only", [(70.0, False), (150.0, False), (70.0, True)])
def test_a_recording_that_starts_moving(cut_s, position_only):
    """A consumer-MEMS car whose recording begins at speed (no rest: the logger started
    mid-drive, the IMU a second before the first fix): the start position is backed up along
    the first fix's velocity with sigmas that cover the unknown acceleration. Before: 403 of
    610 fixes rejected and 1.2 km rms. A position-only receiver: the fixes' own speed keeps
    the straight drive from being taken for a rest, and the heading comes from the course of
    the positions (before: a false rest, then, without it, no heading and 201 m rms)."""
    from navcore.engine.engine import run_variant
    from navcore.engine.nav_types import MEAS_GPS_POS

    s = simulate("paper-drive", duration_s=500.0, seed=2, imu_profile="consumer")
    imu, g = s.imu_data(), s.gps_data()
    m = np.asarray(imu.t_s) > cut_s
    im = ImuData(t_s=np.asarray(imu.t_s)[m], dtheta_b=np.asarray(imu.dtheta_b)[m], dv_b=np.asarray(imu.dv_b)[m],
                 dt_s=np.asarray(imu.dt_s)[m])
    mg = np.asarray(g.t_s) > cut_s
    cols = {f.name: np.asarray(getattr(g, f.name))[mg] for f in dataclasses.fields(g)}
    if position_only:  # no velocity: straight at constant speed, no rest, no accelerations to match
        cols["vel_n"] = np.full_like(cols["vel_n"], np.nan)
    gg = GpsData(**cols)
    res = run_variant("ekf15", im, gg, FilterConfig.generic_mems(platform="car"))
    assert not res.alignment["rest_found"]  # 8 m/s in a straight line is no rest, velocity or not
    assert res.alignment["moving_start_backed_up"]
    if position_only:
        assert res.alignment["heading_source"] == "position_course"
    assert any(ev.kind == "moving_start" for ev in res.events)
    k = np.asarray(res.innovations.kind) == MEAS_GPS_POS
    assert np.count_nonzero(k & ~np.asarray(res.innovations.accepted)) <= 0.01 * np.count_nonzero(k)
    n = res.nav
    j = np.clip(np.searchsorted(s.truth_t_s, n.t_s), 0, len(s.truth_t_s) - 1)
    e = np.hypot((n.lat_rad - s.truth_lat[j]) * 6.371e6, (n.lon_rad - s.truth_lon[j]) * 6.371e6 * np.cos(s.truth_lat[j]))
    assert float(np.sqrt(np.mean(e**2))) < (10.0 if position_only else 5.0)  # with its rest: 6.7 / 2.1 m


def test_mounting_not_taken_from_a_first_pass_that_lost_the_gnss(car_drive, monkeypatch):
    """The mounting comes from a first pass that kept the fixes; one that rejected more than
    MOUNT_MAX_REJECTED shows no mounting, and the event says why."""
    import navcore.engine.prepare as prep_mod
    from navcore.engine.engine import run_variant
    from navcore.ins.rotations import dcm_from_euler

    s, _h = car_drive
    imu = s.imu_data()
    C_bv = dcm_from_euler(0.0, 0.0, np.radians(3.0)).T
    rot = ImuData(t_s=imu.t_s, dtheta_b=np.asarray(imu.dtheta_b) @ C_bv.T, dv_b=np.asarray(imu.dv_b) @ C_bv.T,
                  dt_s=imu.dt_s)
    monkeypatch.setattr(prep_mod, "MOUNT_MAX_REJECTED", -1.0)  # every pass counts as one that lost the GNSS
    res = run_variant("ekf15", rot, s.gps_data(), FilterConfig.generic_mems(platform="car"))
    info = res.alignment["mounting_residual"]
    assert not info["applied"] and "rejected" in info["not_estimated"]
    assert any(ev.kind == "mounting" and "not estimated" in ev.message for ev in res.events)


def test_no_cascade_of_rejections_on_a_consumer_mems_drive():
    """The paper's drive with a consumer-grade IMU at the limits (1 deg/s, 0.3 m/s^2 turn-on
    biases, 1 % scale factors; ``consumer`` profile) and engine vibration: the generic
    defaults keep every fix; the BP3010's Table II noise model loses the GPS in cascades."""
    from navcore.engine.engine import _run_buffered
    from navcore.engine.prepare import prepare
    from navcore.engine.nav_types import MEAS_GPS_POS, MEAS_GPS_VEL

    s = simulate("paper-drive", seed=3, imu_profile="consumer")

    def run(cfg):
        r = _run_buffered("ekf15", prepare(s.imu_data(), s.gps_data(), cfg))
        k = np.asarray(r.innovations.kind)
        gps = (k == MEAS_GPS_POS) | (k == MEAS_GPS_VEL)
        rej = np.unique(np.asarray(r.innovations.t_s)[~np.asarray(r.innovations.accepted) & gps]).size
        e = np.hypot((r.nav.lat_rad - s.truth_lat) * 6.371e6,
                     (r.nav.lon_rad - s.truth_lon) * 6.371e6 * np.cos(s.truth_lat))
        return rej / int(np.count_nonzero(k == MEAS_GPS_POS)), float(np.sqrt(np.mean(e**2)))

    rej, h_rms = run(FilterConfig.generic_mems())
    assert rej <= 0.01
    assert h_rms < 10.0  # 2 m fixes, a 100 s outage
    rej_t2, h_rms_t2 = run(FilterConfig.from_profile("table2"))
    assert rej_t2 > 0.2 and h_rms_t2 > 5 * h_rms


def test_process_platform_and_heading_options(tmp_path):
    from pipeline.cli.app import main
    from pipeline.tables.frames import read_frame
    from pipeline.processing.process import read_provenance
    from test_process import write_sim_recording

    rec = write_sim_recording(tmp_path / "in.mcap", duration_s=120.0, seed=1, with_foreign=False)
    out = tmp_path / "o.mcap"
    assert main(["process", str(rec), "-o", str(out), "--variants", "ekf15", "--platform", "aircraft",
                 "--heading", "12.5"]) == 0
    ev = read_frame(str(out), "/nav/ekf15/events")
    msgs = dict(zip(ev["name"].to_list(), ev["message"].to_list()))
    assert msgs["ekf15/platform"].startswith("platform aircraft (config)")
    assert "heading given 12.50 deg" in msgs["ekf15/alignment"]
    assert json.loads(read_provenance(out)["config_overrides"]) == {
        "filter": {"initial_heading_deg": 12.5, "platform": "aircraft"}}
    assert main(["process", str(rec), "-o", str(tmp_path / "bad.mcap"), "--platform", "boat"]) != 0


def test_gnss_reacquired_at_the_first_fix_after_an_outage():
    """An IMU far worse than its noise model (Table II noise on a consumer unit): after the
    paper drive's 100 s outage the first fixes are taken, not rejected until three in a row."""
    from navcore.engine.engine import _run_buffered
    from navcore.engine.prepare import prepare
    from navcore.engine.nav_types import MEAS_GPS_POS

    s = simulate("paper-drive", seed=3, imu_profile="consumer")
    r = _run_buffered("ekf15", prepare(s.imu_data(), s.gps_data(), FilterConfig.from_profile("table2")))
    ends = [e.t_s for e in r.events if e.kind == "outage_end"]
    assert ends
    inn = r.innovations
    t = np.asarray(inn.t_s)
    pos = np.asarray(inn.kind) == MEAS_GPS_POS
    for te in ends:
        first = np.flatnonzero(pos & (t >= te - 1e-6))[:2]
        assert np.all(np.asarray(inn.accepted)[first])


def test_nav_pvt_sigmas_from_hacc_vacc_and_carrier_solution(tmp_path):
    """NAV-PVT: hAcc / sqrt(2) per horizontal axis and vAcc, as the receiver's own figures
    (DIAGONAL_KNOWN), never below what its carrSoln can give (centimetres in float are not
    credible)."""
    from pyubx2 import UBXMessage

    from pipeline.formats.ingest import load_gps

    msgs = []
    for k, (carr, hacc, vacc) in enumerate([(2, 14, 20), (1, 14, 20), (0, 2500, 4000), (2, 50, 80)]):
        msgs.append(UBXMessage("NAV", "NAV-PVT", 0, iTOW=1000 * k, year=2025, month=8, day=28, hour=12, min=0,
                               second=k, validDate=1, validTime=1, fixType=3, gnssFixOk=1, carrSoln=carr,
                               numSV=20, lat=40.0, lon=-105.0, height=1600000, hMSL=1621000, hAcc=hacc,
                               vAcc=vacc, sAcc=30, pDOP=1.0).serialize())
    (tmp_path / "g.ubx").write_bytes(b"".join(msgs))
    g, rep, src = load_gps(tmp_path / "g.ubx")
    s = np.asarray(g.sigma_enu_m)
    np.testing.assert_allclose(s[:, 0], [0.01, 0.1, 2.5 / np.sqrt(2), 0.05 / np.sqrt(2)], rtol=1e-9)
    np.testing.assert_allclose(s[:, 2], [0.02, 0.2, 4.0, 0.08], rtol=1e-9)
    assert g.sigma_approximated is None or not np.any(g.sigma_approximated)  # the receiver's own
    np.testing.assert_allclose(np.asarray(g.sigma_speed_m_s), 0.03)


def test_kit_mounting_from_the_matrix_or_from_the_angles():
    """A kit's IMU-to-body rotation given as angles only, in the kits' convention
    ``v_body = Rx(roll) Ry(pitch) Rz(yaw) v_imu`` (passive rotations), gives the same
    --imu-rotation as its matrix: the walk's (180, 0, -90) deg is body x = -imu y,
    body y = -imu x, body z = -imu z; a yaw of 90 deg alone is body x = imu y."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import real_data

    cases = (([180.0, 0.0, -90.0], [[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
             ([0.0, 0.0, 90.0], [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    lever = [0.0, 0.05, 0.0]
    for rpy, M in cases:
        by_matrix, lev = real_data.kit_mounting({"imu_to_body_matrix": M, "antenna_lever_arm_body_frd_m": lever})
        assert lev == lever
        for meta in ({"imu_to_body_rotation_rpy_deg": rpy}, {"imu_to_body_rotation": rpy}):
            by_angles, lev = real_data.kit_mounting(meta)
            assert lev == [0.0, 0.0, 0.0]
            d = (np.asarray(by_angles) - np.asarray(by_matrix) + 180.0) % 360.0 - 180.0
            np.testing.assert_allclose(d, 0.0, atol=1e-9)
    assert real_data.kit_mounting({})[0] == [0.0, 0.0, 0.0]


def test_outage_copy_made_from_a_kit_without_one_matches_the_kits_own(tmp_path):
    """A kit with no ``gnss_outage.*``: the benchmark withholds the epochs strictly inside the
    kit's windows itself. From the walk's NMEA (UTC, two sentences an epoch) and its KF-GINS
    text, the copies keep exactly the epochs the kit's own outage files carry a fix at."""
    kit = _kit("walk-0827")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import real_data

    meta = json.loads((kit / "meta.json").read_text())
    windows = json.loads((kit / "outages.json").read_text())["windows"]
    week = int(meta["gps_week"])

    def gga_fix_times(path):
        out = []
        for line in path.read_text().splitlines():
            f = line.split(",")
            if f[0].endswith("GGA") and len(f) > 6 and f[6] not in ("", "0"):
                out.append(f[1])
        return out

    n = real_data.withhold_nmea(kit / "gnss.nmea", tmp_path / "o.nmea", windows, week, float(meta["start_sow"]))
    mine, theirs = gga_fix_times(tmp_path / "o.nmea"), gga_fix_times(kit / "gnss_outage.nmea")
    assert mine == theirs and n == len(gga_fix_times(kit / "gnss.nmea")) - len(theirs) > 0
    # no RMC of a withheld epoch is left either
    rmc = [ln.split(",")[1] for ln in (tmp_path / "o.nmea").read_text().splitlines() if ln.split(",")[0].endswith("RMC")]
    assert rmc == mine
    n = real_data.withhold_text(kit / "gnss_1hz.txt", tmp_path / "o.txt", windows)
    rows = lambda p: [ln for ln in p.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert rows(tmp_path / "o.txt") == rows(kit / "gnss_1hz_outage.txt") and n > 0


@pytest.mark.parametrize("gnss,outage", [("gnss.nmea", "gnss_outage.nmea"), ("gnss_1hz.txt", "gnss_1hz_outage.txt")])
def test_real_data_runs_a_kit_without_its_outage_copy(tmp_path, capsys, gnss, outage):
    """``benchmarks/real_data.py`` on a kit that has only its NMEA (or only its KF-GINS
    text: position-only) and the windows: the outage run withholds the fixes itself and
    drifts as with the kit's own outage file (the NMEA one has no-fix sentences there
    instead)."""
    import shutil

    kit = _kit("walk-0827")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import real_data

    kits = tmp_path / "kits"
    (kits / "tools").mkdir(parents=True)
    shutil.copy(KITS / "tools" / "eval_nav.py", kits / "tools" / "eval_nav.py")
    for name, drop in (("own", False), ("bare", True)):
        d = kits / name
        d.mkdir()
        for f in ("imu.csv", gnss, outage, "outages.json", "reference.txt", "meta.json"):
            if not (drop and f == outage):
                shutil.copy(kit / f, d / f)
    assert real_data.main(["--kits", str(kits), "--variants", "ekf15", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)["kits"]
    own, bare = doc["own"]["variants"]["ekf15"], doc["bare"]["variants"]["ekf15"]
    assert bare["rms_of_max_h_m"] == pytest.approx(own["rms_of_max_h_m"], rel=0.02)
    assert bare["h_rms_gnss_m"] == pytest.approx(own["h_rms_gnss_m"], rel=1e-6)


def test_outage_copy_of_a_mixed_ublox_stream(tmp_path):
    """The walk's original u-blox stream (NAV-PVT, RXM-RAWX/SFRBX and NMEA interleaved, 4 Hz):
    the copy keeps exactly the NAV-PVT epochs outside the windows (those at a window's start
    and end included) and the GGA of those epochs only; the frames of other classes pass
    untouched."""
    kit = _kit("walk-0827")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import real_data
    from pyubx2 import UBXReader

    src = kit / "orig" / "gnss_1730.ubx"
    meta = json.loads((kit / "meta.json").read_text())
    windows = json.loads((kit / "outages.json").read_text())["windows"]
    dst = tmp_path / "o.ubx"
    n = real_data.withhold_ubx(src, dst, windows, int(meta["gps_week"]), float(meta["start_sow"]))

    def epochs(path):
        pvt, other, gga = [], 0, []
        with open(path, "rb") as f:
            for raw, msg in UBXReader(f, protfilter=3, quitonerror=0):
                name = getattr(msg, "identity", "")
                if name == "NAV-PVT":
                    pvt.append(msg.iTOW * 1e-3)
                elif name.endswith("GGA"):
                    gga.append(msg.time)
                elif raw[:2] == b"\xb5\x62" and raw[2] != 0x01:
                    other += 1  # UBX frames of other classes (RXM, ...)
        return pvt, other, gga

    pvt0, other0, gga0 = epochs(src)
    pvt1, other1, gga1 = epochs(dst)
    inside = lambda t: any(w["start"] < t < w["end"] for w in windows)
    assert pvt1 == [t for t in pvt0 if not inside(t)] and n == len(pvt0) - len(pvt1) > 0
    assert other1 == other0
    assert len(gga0) - len(gga1) == n  # the receiver's GGA of the same epochs


def test_outage_copy_of_an_rtklib_solution_file(tmp_path):
    """The walk's original ``.pos`` (GPST calendar times, 4 Hz): the copy keeps the header and
    exactly the solutions outside the windows (those at a window's start and end included)."""
    kit = _kit("walk-0827")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import real_data
    from pipeline.formats.ingest import load_gps
    from pipeline.formats.textlogs import gps_to_utc_ns

    meta = json.loads((kit / "meta.json").read_text())
    windows = json.loads((kit / "outages.json").read_text())["windows"]
    src, dst = kit / "orig" / "gnss_1730_sf.pos", tmp_path / "o.pos"
    n = real_data.withhold_pos(src, dst, windows, int(meta["gps_week"]))
    head = [ln for ln in src.read_text().splitlines() if ln.startswith("%")]
    assert [ln for ln in dst.read_text().splitlines() if ln.startswith("%")] == head
    before, after = load_gps(src)[0].t_ns, load_gps(dst)[0].t_ns
    # the file's times are the reference's minus 1 ms (truncated to the ms)
    ref = np.loadtxt(kit / "reference.txt", comments="#")[:, 0]
    inside = np.zeros(ref.size, bool)
    for w in windows:
        inside |= (ref - 0.001 > w["start"]) & (ref - 0.001 < w["end"])
    np.testing.assert_array_equal(after, gps_to_utc_ns(int(meta["gps_week"]), ref[~inside] - 0.001))
    assert n == int(inside.sum()) == before.size - after.size > 0
