"""A polling logger's repeated reads and jittery stamps: the samples' own instants back
(pipeline.formats.sampling), on a simulated logger and on the walk kit's raw logger file."""

from __future__ import annotations

import json

import numpy as np
import pytest

import shared_data
from pipeline.formats.sampling import POLLED_MIN_FRACTION, polled_repeats, sample_clock

MS = 1_000_000
T_NS = 9_947_000  # the sensor's period (100.53 Hz)


def _polled_log(seconds=60.0, poll_ms=6.5, missing=(), seed=0):
    """A sensor sampling every T_NS (sample k ready at k T), read by a logger every ``poll_ms``
    with a reception latency of 0-1 ms: rows (stamp, values) of every read; the samples of
    ``missing`` are never read (lost). Returns (stamps, values, true instants of the rows)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 1e9 / T_NS)
    values = rng.normal(0.0, 1.0, (n, 6)).round(3)
    polls = np.arange(5 * MS, int(n * T_NS), int(poll_ms * MS))
    k = polls // T_NS
    keep = ~np.isin(k, np.asarray(missing, dtype=np.int64))
    stamps = polls[keep] + rng.integers(0, MS, keep.sum())
    return stamps.astype(np.int64), values[k[keep]], (k[keep] * T_NS).astype(np.int64)


def test_polled_repeats_keep_the_first_read_of_each_sample():
    t, v, true = _polled_log()
    keep, n = polled_repeats(t, v)
    first = np.r_[True, true[1:] != true[:-1]]
    np.testing.assert_array_equal(keep, first)
    assert n == int((~first).sum()) > 0.3 * t.size
    # a sensor whose consecutive samples seldom read the same: nothing dropped
    rng = np.random.default_rng(1)
    tq = np.arange(2000, dtype=np.int64) * T_NS
    vq = rng.normal(0.0, 1.0, (2000, 6)).round(3)
    idx = rng.choice(np.arange(1, 2000), int(POLLED_MIN_FRACTION * 2000) - 5, replace=False)
    vq[idx] = vq[idx - 1]
    assert polled_repeats(tq, vq)[1] == 0


@pytest.mark.parametrize("missing", [(), (1500, 1501, 1502, 4000)])
def test_sample_clock_from_jittery_stamps(missing):
    """Reads 0-7.5 ms after the sample is ready (a 6.5 ms poll plus reception): the instants
    come back on the sample grid to well under a millisecond (plus one constant, the least
    latency), lost samples counted where they were lost."""
    t, v, true = _polled_log(missing=missing)
    keep, _n = polled_repeats(t, v)
    tk, truth = t[keep], true[keep]
    t_new, rep = sample_clock(tk)
    assert rep["applied"] and rep["missing_samples"] == len(missing)
    err = (t_new - truth).astype(np.float64) * 1e-9
    assert np.ptp(err) < 1.0e-3  # the stamps jitter by 7.5 ms
    assert np.ptp((tk - truth).astype(np.float64) * 1e-9) > 6e-3
    assert rep["period_s"] == pytest.approx(T_NS * 1e-9, rel=1e-5)
    assert np.all(t_new <= tk)


def test_sample_clock_leaves_clean_stamps_alone():
    t = np.arange(5000, dtype=np.int64) * T_NS + 10**18
    t_new, rep = sample_clock(t + np.random.default_rng(2).integers(0, 1000, t.size))  # 1 us jitter
    assert t_new is None and not rep["applied"]
    # a rate that changes mid-log (100 Hz, then 200 Hz): no one sample clock, stamps kept
    t2 = np.r_[np.arange(3000) * 10 * MS, 30_000 * MS + np.arange(6000) * 5 * MS].astype(np.int64)
    t_new, rep = sample_clock(t2)
    assert t_new is None and "not one sample clock" in rep["reason"]


@shared_data.needs("real/walk-0827")
def test_the_walk_kits_raw_logger_file(tmp_path):
    """The walk kit's raw IMU log (``orig/imu_1730.csv``: no header, g and deg/s, the logger's
    ms counter; 34 % of its lines the same sample read again, each read 0-9 ms after the
    sample was ready): the kit's own 13,497 samples come out, on the kit's sample instants to
    a millisecond (its converter's lower-envelope timeline), and the walk navigates with the
    kit's NMEA as with the kit's converted file (0.022 m RMS with GNSS). Read as stamped,
    it was 3.9 m."""
    from pipeline.formats.ingest import ingest_captures
    from pipeline.processing.process import process_recording

    kit = shared_data.path("real", "walk-0827")
    raw = (kit / "orig" / "imu_1730.csv").read_text().split("\n")
    src = tmp_path / "imu_1730.csv"
    src.write_text("\n".join(x.strip() for x in raw[1:-1] if x.strip()) + "\n")  # its first and last lines are cut
    opts = {"time": 6, "accel": [0, 1, 2], "gyro": [3, 4, 5], "accel_unit": "g", "gyro_unit": "deg/s",
            "time_base": "ms"}
    rec = tmp_path / "walk.mcap"
    rep = ingest_captures(src, [kit / "gnss.nmea"], rec, csv_options=opts, imu_rotation_deg="180,0,-90",
                          lever_arm_m="0,0.05,0")
    imu = rep["imu"]
    assert imu["polled_repeats_dropped"] == 6958 and imu["rows"] == 13497
    c = imu["sample_clock"]
    assert c["applied"] and c["missing_samples"] == 0
    assert c["latency_above_least_s"]["median"] == pytest.approx(0.0044, abs=0.0005)  # the kit: 4.4 ms p50
    assert rep["imu_clock"]["applied"]  # the ms counter since boot, put on the GNSS clock by the turns
    from ros2_bags import recording_arrays

    t_ours = recording_arrays(rec)["/imu/raw"][0].astype(np.float64) * 1e-9
    t_kit = np.loadtxt(kit / "imu.csv", delimiter=",", skiprows=1)[:, 0]
    d = (t_ours - t_ours[0]) - (t_kit - t_kit[0])
    resid = d - np.polyval(np.polyfit(t_kit - t_kit[0], d, 1), t_kit - t_kit[0])  # the MCU clock's 11.5 ppm
    assert np.std(resid) < 1e-3 and np.abs(resid).max() < 2e-3
    nav = tmp_path / "walk.nav.mcap"
    process_recording(rec, nav, variants="ekf15")
    import sys

    sys.path.insert(0, str(shared_data.ROOT / "benchmarks"))
    import real_data

    meta = json.loads((kit / "meta.json").read_text())
    scorer = real_data._scorer(kit.parent)
    e = scorer.evaluate(scorer.load_truth(str(kit / "reference.txt")), real_data.trajectory(nav, "ekf15", 2381),
                        json.loads((kit / "outages.json").read_text())["windows"], real_data.kit_mounting(meta)[1])
    assert e["outside_settled"]["h_rms"] < 0.04
    # with the kit's outage log alone: its 50 moving GNSS seconds hold 1,500 deg of turns,
    # enough to put the counter on GNSS time; the two windows drift as with the kit's
    # converted file (2.15 m; read as stamped 225 m)
    rec_o = tmp_path / "walk_outage.mcap"
    rep_o = ingest_captures(src, [kit / "gnss_outage.nmea"], rec_o, csv_options=opts, imu_rotation_deg="180,0,-90",
                            lever_arm_m="0,0.05,0")
    assert rep_o["imu_clock"]["applied"]
    assert rep_o["imu_clock"]["shift_ns"] == pytest.approx(rep["imu_clock"]["shift_ns"], abs=10_000_000)
    nav_o = tmp_path / "walk_outage.nav.mcap"
    process_recording(rec_o, nav_o, variants="ekf15")
    e_o = scorer.evaluate(scorer.load_truth(str(kit / "reference.txt")), real_data.trajectory(nav_o, "ekf15", 2381),
                          json.loads((kit / "outages.json").read_text())["windows"], real_data.kit_mounting(meta)[1])
    assert e_o["outage_summary"]["rms_of_max_h"] < 3.5
