"""A consumer-MEMS car with an RTK receiver, logged the way real loggers log it: does the
default processing recover the logger's timing errors?

For each seed, a simulated ``long-drive`` (900 s, ``consumer`` IMU profile: engine vibration,
turn-on biases, 1 % scale factors) is written as a user's files:

* the IMU as a generic CSV (``t_gps_s`` in GPS seconds of week, rates in rad/s and m/s^2),
  its stamps ``late`` seconds after the instant each sample describes (a logger that stamps
  the IMU on reception, or a driver's buffering);
* the receiver as NMEA GGA + RMC at 1 Hz, RTK fixed (GGA quality 4, 2 cm horizontal noise),
  the RMC velocity ``lag`` seconds behind its positions (a receiver's filtered Doppler
  velocity), five 30 s outages removed.

Each is ingested and processed with no configuration and no option (``insgps ingest`` +
``insgps process``, default variant) and scored against the simulator's truth: the RMS over
the outages of the maximum horizontal error, the horizontal RMS with GNSS (10 s after each
outage left out), the fixes rejected, and the offset and lag the processing estimated
(events ``time_offset`` and ``velocity_lag``) against the truth.

The case ``late = 0, lag = 0`` is the same drive perfectly timed; the targets: with the
logger's errors, the outage figure within 1.2 x and the fit with GNSS within 1.5 x of the
perfectly timed drive's (the medians over the seeds), no fix rejected, and the IMU offset
recovered to 10 ms.

Run: ``uv run python benchmarks/logger_timing.py [--seeds 1,2,3]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline import runtime  # noqa: E402

OUTAGES = [(150.0, 180.0), (300.0, 330.0), (450.0, 480.0), (600.0, 630.0), (750.0, 780.0)]
#: (IMU stamps late by, s; receiver velocity behind its positions, s)
CASES = [(0.0, 0.0), (0.08, 0.15), (-0.05, 0.1)]
RTK_SIGMA_M = 0.02
VEL_NOISE_M_PER_S = 0.03
SETTLE_S = 10.0


def write_files(sim, late_s: float, lag_s: float, work: Path, seed: int) -> tuple[Path, Path]:
    """The IMU CSV and the NMEA log of a simulated drive (module docstring)."""
    from pipeline.formats.textlogs import GPS_EPOCH_UNIX_S, WEEK_S, leap_seconds_at_utc
    from pipeline.sim.simulate import nmea_sentences

    imu = sim.imu_data()
    t = np.asarray(imu.t_s)
    dt = np.asarray(imu.dt_s)[:, None]
    w = np.asarray(imu.dtheta_b) / dt
    f = np.asarray(imu.dv_b) / dt
    t0 = int(sim.t0_ns)
    gps_s = t0 * 1e-9 + float(np.asarray(leap_seconds_at_utc(np.array([t0])))[0]) - GPS_EPOCH_UNIX_S
    sow = gps_s - math.floor(gps_s / WEEK_S) * WEEK_S + t + late_s
    csv = work / "imu.csv"
    data = np.column_stack([sow, w, f])
    np.savetxt(csv, data, delimiter=",", fmt=["%.6f"] + ["%.9f"] * 3 + ["%.7f"] * 3,
               header="t_gps_s,gx_radps,gy_radps,gz_radps,ax_mps2,ay_mps2,az_mps2", comments="")
    rng = np.random.default_rng(1000 + seed)
    tg = np.asarray(sim.gps_t_s)
    keep = ~np.any([(tg > a) & (tg < b) for a, b in OUTAGES], axis=0)
    tt = np.asarray(sim.truth_t_s)
    k = np.clip(np.searchsorted(tt, tg), 0, tt.size - 1)
    kl = np.clip(np.searchsorted(tt, tg - lag_s), 0, tt.size - 1)
    lat = np.asarray(sim.truth_lat)[k] + rng.normal(0.0, RTK_SIGMA_M / 6.371e6, tg.size)
    lon = np.asarray(sim.truth_lon)[k] + rng.normal(0.0, RTK_SIGMA_M / 6.371e6, tg.size) / np.cos(lat)
    v = np.asarray(sim.truth_vel_n)[kl, :2] + rng.normal(0.0, VEL_NOISE_M_PER_S, (tg.size, 2))
    alt_msl = np.asarray(sim.truth_h)[k] - sim.geoid_separation_m + rng.normal(0.0, 2 * RTK_SIGMA_M, tg.size)
    rtk = dataclasses.replace(
        sim, gps_lat=lat, gps_lon=lon, gps_alt_msl=alt_msl,
        gps_speed=np.hypot(v[:, 0], v[:, 1]), gps_course=np.mod(np.arctan2(v[:, 1], v[:, 0]), 2 * np.pi),
        gps_fix_quality=np.where(keep, 4, 0), gps_hdop=np.full(tg.size, 0.8))
    nmea = work / "gnss.nmea"
    lines = [s for s in nmea_sentences(rtk) if not s.startswith("$GPVTG")]
    nmea.write_text("\r\n".join(lines) + "\r\n")
    return csv, nmea


def horizontal_errors(sim, nav: Path, name: str) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """``(t since the simulation's start (s), horizontal error (m), max error per outage of
    OUTAGES (m))`` of a variant's ``/nav/<name>/state`` against the simulator's truth."""
    from pipeline.tables.frames import read_frame

    st = read_frame(str(nav), f"/nav/{name}/state")
    tn = (st["t_ns"].to_numpy() - int(sim.t0_ns)) * 1e-9
    tt = np.asarray(sim.truth_t_s)
    lat_t = np.interp(tn, tt, sim.truth_lat)
    lon_t = np.interp(tn, tt, sim.truth_lon)
    e = np.hypot((np.radians(st["lat_deg"].to_numpy()) - lat_t) * 6.371e6,
                 (np.radians(st["lon_deg"].to_numpy()) - lon_t) * 6.371e6 * np.cos(lat_t))
    return tn, e, [float(e[(tn > a) & (tn < b)].max()) for a, b in OUTAGES]


def one(seed: int, late_s: float, lag_s: float, work: Path) -> dict:
    from navcore.sim.simulate import simulate
    from pipeline.formats.ingest import ingest_captures
    from pipeline.processing.process import process_recording
    from pipeline.tables.frames import read_frame

    sim = simulate("long-drive", duration_s=900.0, seed=seed, imu_profile="consumer", outages=[])
    csv, nmea = write_files(sim, late_s, lag_s, work, seed)
    rec, nav = work / "r.mcap", work / "n.mcap"
    ingest_captures(imu=csv, gps=nmea, output=rec)
    res = process_recording(rec, nav)
    name = res.variants[0].name
    tn, e, mx = horizontal_errors(sim, nav, name)
    out = np.any([(tn > a) & (tn < b + SETTLE_S) for a, b in OUTAGES], axis=0) | (tn < 30.0)
    ev = read_frame(str(nav), f"/nav/{name}/events")
    msg = dict(zip(ev["name"].to_list(), ev["message"].to_list()))
    off = re.search(r"IMU time offset ([-+][\d.]+) ms applied", msg.get(f"{name}/time_offset", ""))
    lag = re.search(r"GNSS velocity (\d+) ms behind", msg.get(f"{name}/velocity_lag", ""))
    return {"rms_max_h_m": float(np.sqrt(np.mean(np.square(mx)))), "h_rms_gnss_m": float(np.sqrt(np.mean(e[~out] ** 2))),
            "rejected": int(res.variants[0].fixes_rejected), "variant": name,
            "offset_s": float(off.group(1)) * 1e-3 if off else 0.0, "lag_s": float(lag.group(1)) * 1e-3 if lag else 0.0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="1,2,3")
    a = ap.parse_args(argv)
    runtime.apply()
    seeds = [int(s) for s in a.seeds.split(",")]
    rows = {}
    with tempfile.TemporaryDirectory(prefix="insgps-logger-timing-") as tmp:
        for late, lag in CASES:
            for s in seeds:
                print(f"seed {s}: IMU {late * 1e3:+.0f} ms, velocity lag {lag * 1e3:.0f} ms ...", file=sys.stderr)
                w = Path(tmp) / f"{s}_{late}_{lag}"
                w.mkdir()
                rows[(late, lag, s)] = one(s, late, lag, w)
    print(f"\nconsumer-MEMS car, RTK NMEA 1 Hz, 5 x 30 s outages, seeds {seeds}; default processing "
          f"({rows[(0.0, 0.0, seeds[0])]['variant']})")
    print(f"{'IMU late':>9} {'vel lag':>8} | {'rms max H m':>11} {'H rms GNSS m':>12} {'rejected':>8} | "
          f"{'offset found (truth)':>21} {'lag found (truth)':>18}")
    base = {k: statistics.median([rows[(0.0, 0.0, s)][k] for s in seeds]) for k in ("rms_max_h_m", "h_rms_gnss_m")}
    verdicts = []
    for late, lag in CASES:
        r = [rows[(late, lag, s)] for s in seeds]
        med = {k: statistics.median([x[k] for x in r]) for k in ("rms_max_h_m", "h_rms_gnss_m")}
        offs = ", ".join(f"{x['offset_s'] * 1e3:+.1f}" for x in r)
        lags = ", ".join(f"{x['lag_s'] * 1e3:.0f}" for x in r)
        print(f"{late * 1e3:+7.0f}ms {lag * 1e3:6.0f}ms | {med['rms_max_h_m']:11.2f} {med['h_rms_gnss_m']:12.3f} "
              f"{sum(x['rejected'] for x in r):8d} | {offs} ({-late * 1e3:+.0f}) ms; {lags} ({lag * 1e3:.0f}) ms")
        if (late, lag) != (0.0, 0.0):
            ok_h = med["rms_max_h_m"] <= 1.2 * base["rms_max_h_m"]
            ok_g = med["h_rms_gnss_m"] <= 1.5 * base["h_rms_gnss_m"]
            ok_r = all(x["rejected"] == 0 for x in r)
            ok_o = all(abs(x["offset_s"] + late) <= 0.010 for x in r)
            verdicts.append(f"IMU {late * 1e3:+.0f} ms / lag {lag * 1e3:.0f} ms: outages "
                            f"{med['rms_max_h_m'] / base['rms_max_h_m']:.2f} x the timed drive "
                            f"({'met' if ok_h else 'NOT met'}, <= 1.2), with GNSS "
                            f"{med['h_rms_gnss_m'] / base['h_rms_gnss_m']:.2f} x ({'met' if ok_g else 'NOT met'}, <= 1.5), "
                            f"no rejection {'met' if ok_r else 'NOT met'}, offset to 10 ms {'met' if ok_o else 'NOT met'}")
    for v in verdicts:
        print("  " + v)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
