"""pipeline.processing.evaluate: truth readers, channel reading, JSON form and the CLI."""

import json
import math

import numpy as np
import polars as pl
import pytest

from navcore.ins.earth import meridian_radius, transverse_radius
from navcore.metrics import TruthTrack
from navcore.engine.nav_types import Event, NavSolution, VariantResult
from pipeline.errors import InputFormatError, MissingChannelError
from pipeline.processing.evaluate import (
    evaluate_frames,
    evaluate_results,
    load_truth,
    outages_from_events,
    outages_from_fix_gaps,
)

T0_NS = 1_700_000_000_000_000_000
LAT0_DEG, LON0_DEG, H0 = 45.0, 5.0, 100.0
N = 101  # 10 s at 10 Hz
atol_m = 1e-4


def _truth_df():
    t_ns = T0_NS + np.arange(N, dtype=np.int64) * 100_000_000
    return pl.DataFrame(
        {
            "t_ns": t_ns,
            "lat_deg": np.full(N, LAT0_DEG),
            "lon_deg": np.full(N, LON0_DEG),
            "height_m": np.full(N, H0),
            "vel_n_m_per_s": np.zeros(N),
            "vel_e_m_per_s": np.zeros(N),
            "vel_d_m_per_s": np.zeros(N),
            "roll_deg": np.zeros(N),
            "pitch_deg": np.zeros(N),
            "yaw_deg": np.full(N, 90.0),
        }
    )


def _state_df(dn_m, yaw_err_deg=0.0, sigma_m=1.0):
    lat = np.deg2rad(LAT0_DEG)
    dlat_deg = np.rad2deg(np.asarray(dn_m) / (meridian_radius(lat) + H0))
    t_ns = T0_NS + np.arange(N, dtype=np.int64) * 100_000_000
    return pl.DataFrame(
        {
            "t_ns": t_ns,
            "lat_deg": LAT0_DEG + dlat_deg,
            "lon_deg": np.full(N, LON0_DEG),
            "height_m": np.full(N, H0 + 1.0),
            "vel_n_m_per_s": np.zeros(N),
            "vel_e_m_per_s": np.zeros(N),
            "vel_d_m_per_s": np.zeros(N),
            "roll_deg": np.zeros(N),
            "pitch_deg": np.zeros(N),
            "yaw_deg": np.full(N, 90.0 + yaw_err_deg),
            "sigma_pos_n_m": np.full(N, sigma_m),
            "sigma_pos_e_m": np.full(N, sigma_m),
            "sigma_pos_d_m": np.full(N, sigma_m),
            "mode": np.zeros(N, dtype=np.uint32),
        }
    )


def test_load_truth_parquet_and_csv_aliases(tmp_path):
    df = _truth_df()
    p = tmp_path / "truth.parquet"
    df.write_parquet(p)
    t_ns, tr = load_truth(p)
    assert t_ns[0] == T0_NS and tr.t_s[-1] == pytest.approx(10.0)
    assert tr.euler_rad is not None and tr.euler_rad[0, 2] == pytest.approx(math.pi / 2)
    # CSV with other common names: seconds, latitude/longitude/altitude, heading
    csv = tmp_path / "truth.csv"
    pl.DataFrame(
        {
            "time": np.arange(N) * 0.1,
            "latitude": np.full(N, LAT0_DEG),
            "longitude": np.full(N, LON0_DEG),
            "altitude": np.full(N, H0),
        }
    ).write_csv(csv)
    t_ns2, tr2 = load_truth(csv)
    assert t_ns2[10] == 1_000_000_000
    assert tr2.lat_rad[0] == pytest.approx(math.radians(LAT0_DEG))
    assert tr2.vel_n is None and tr2.euler_rad is None


def test_load_truth_errors(tmp_path):
    bad = tmp_path / "bad.csv"
    pl.DataFrame({"time": [0.0, 1.0], "lat": [1.0, 1.0]}).write_csv(bad)
    with pytest.raises(InputFormatError, match="longitude, height"):
        load_truth(bad)
    with pytest.raises(InputFormatError, match="not found"):
        load_truth(tmp_path / "nope.parquet")
    other = tmp_path / "x.json"
    other.write_text("{}")
    with pytest.raises(InputFormatError, match="parquet or .csv"):
        load_truth(other)


def test_outage_pairing_and_fix_gaps():
    iv = outages_from_events(
        np.array([30, 10, 50]), np.array(["outage_end", "outage_start", "outage_start"], object), 99
    )
    assert iv == [(10, 30), (50, 99)]
    fixes = np.concatenate([np.arange(0, 10), np.arange(20, 25)]) * 1_000_000_000
    assert outages_from_fix_gaps(fixes) == [(9_000_000_000, 20_000_000_000)]


def test_evaluate_frames_hand_values():
    dn = np.full(N, 2.0)
    dn[40:61] = np.linspace(0.0, 20.0, 21)  # outage 4 s .. 6 s: grows to 20 m
    frames = {
        "/nav/feedback/state": _state_df(dn, yaw_err_deg=1.0, sigma_m=1.1),
        "/nav/feedback/events": pl.DataFrame(
            {
                "t_ns": [T0_NS + 4_000_000_000, T0_NS + 6_000_000_000],
                "name": ["feedback/outage_start", "feedback/outage_end"],
                "message": ["gps lost", "gps back"],
            }
        ),
        "/nav/ekf15/state": _state_df(np.zeros(N), sigma_m=0.1),
        "/gps/fix": pl.DataFrame(
            {"t_ns": T0_NS + np.array([0, 1, 2, 3, 4, 6, 7, 8, 9, 10]) * 1_000_000_000}
        ),
    }
    t_ns, tr = load_truth_from_df(_truth_df())
    res = evaluate_frames(frames, t_ns, tr)
    fb = res["variants"]["feedback"]
    assert fb["horizontal_rms_m"] == pytest.approx(2.0, abs=atol_m)
    assert fb["vertical_rms_m"] == pytest.approx(1.0, abs=atol_m)
    assert fb["heading_rms_deg"] == pytest.approx(1.0, abs=1e-9)
    assert fb["roll_rms_deg"] == pytest.approx(0.0, abs=1e-9)
    assert len(fb["outages"]) == 1
    o = fb["outages"][0]
    assert (o["start_s"], o["end_s"]) == pytest.approx((4.0, 6.0))
    assert o["max_horizontal_m"] == pytest.approx(20.0, abs=atol_m)
    assert o["end_horizontal_m"] == pytest.approx(20.0, abs=atol_m)
    # within 3.3 m north: the 80 epochs outside the outage + outage epochs with dn <= 3 (0..3)
    assert fb["within_3sigma"] == pytest.approx((80 + 4) / N)
    # ekf15 has no events channel: the outage comes from the gap in /gps/fix (4 s .. 6 s)
    ek = res["variants"]["ekf15"]
    assert [(o["start_s"], o["end_s"]) for o in ek["outages"]] == [(4.0, 6.0)]
    assert ek["horizontal_rms_m"] == pytest.approx(0.0, abs=atol_m)
    # vertical error 1 m against 3 sigma = 0.3 m does not matter: containment is horizontal
    assert ek["within_3sigma"] == pytest.approx(1.0)
    json.dumps(res)  # JSON-serializable as is


def load_truth_from_df(df):
    t_ns = df["t_ns"].to_numpy()
    return t_ns, TruthTrack(
        t_s=(t_ns - t_ns[0]) * 1e-9,
        lat_rad=np.deg2rad(df["lat_deg"].to_numpy()),
        lon_rad=np.deg2rad(df["lon_deg"].to_numpy()),
        height_m=df["height_m"].to_numpy(),
        vel_n=None,
        euler_rad=np.deg2rad(df.select(["roll_deg", "pitch_deg", "yaw_deg"]).to_numpy()),
    )


def test_evaluate_frames_missing_variant():
    t_ns, tr = load_truth_from_df(_truth_df())
    with pytest.raises(MissingChannelError, match="was it processed"):
        evaluate_frames({"/gps/fix": pl.DataFrame({"t_ns": [1, 2]})}, t_ns, tr)
    frames = {"/nav/feedback/state": _state_df(np.zeros(N))}
    with pytest.raises(MissingChannelError, match="smoother"):
        evaluate_frames(frames, t_ns, tr, variants=["smoother"])


def test_evaluate_results_in_memory_outages_from_events():
    t = np.arange(N) * 0.1
    lat0 = math.radians(LAT0_DEG)
    de = np.where((t >= 4.0) & (t <= 6.0), 5.0, 0.0)
    nav = NavSolution(
        t_s=t,
        lat_rad=np.full(N, lat0),
        lon_rad=math.radians(LON0_DEG) + de / ((transverse_radius(lat0) + H0) * math.cos(lat0)),
        height_m=np.full(N, H0),
        vel_n=np.zeros((N, 3)),
        q_nb=np.tile([1.0, 0, 0, 0], (N, 1)),
        euler_rad=np.tile([0.0, 0.0, math.pi / 2], (N, 1)),
        sigma_pos_ned_m=np.full((N, 3), 1.0),
        sigma_vel_ned_m_per_s=np.full((N, 3), np.nan),
        sigma_euler_rad=np.full((N, 3), np.nan),
        mode=np.zeros(N, np.int8),
    )
    res = VariantResult(
        name="combined",
        nav=nav,
        filt=None,
        innovations=None,
        events=[Event(4.0, "outage_start", ""), Event(6.0, "outage_end", "")],
        alignment={},
    )
    _, tr = load_truth_from_df(_truth_df())
    out = evaluate_results({"combined": res}, tr)
    v = out["variants"]["combined"]
    assert v["horizontal_rms_m"] == pytest.approx(0.0, abs=atol_m)
    assert v["outages"][0]["max_horizontal_m"] == pytest.approx(5.0, abs=atol_m)
    assert v["within_3sigma"] == pytest.approx((N - 21) / N)


def test_cli_evaluate_bad_truth_one_line_error(tmp_path, capsys):
    from pipeline.cli.app import main

    rec = tmp_path / "out.mcap"
    rec.write_bytes(b"")
    rc = main(["evaluate", str(rec), "--truth", str(tmp_path / "missing.parquet")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0
    assert len(err) == 1 and "truth file not found" in err[0]
