"""insgps tune: cross-validation that never sees the withheld fixes, a configuration that
round-trips through process --config, and the command as a user runs it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from navcore.filters.config import FilterConfig
from navcore.engine.nav_types import GpsData

ROOT = Path(__file__).resolve().parents[1]


def _gps(n=300):
    t = np.arange(n, dtype=float)
    lat = np.radians(45.0) + 10.0 * t / 6.371e6
    return GpsData(t_s=t, lat_rad=lat, lon_rad=np.full(n, -1.6), height_m=np.full(n, 100.0),
                   vel_n=np.tile([10.0, 0.0, np.nan], (n, 1)), sigma_pos_ned_m=np.full((n, 3), 1.0),
                   sigma_vel_ned_m_per_s=np.full((n, 3), np.nan))


def test_cv_windows_move_and_are_apart():
    from pipeline.imu.tune import CV_GAP_S, CV_WINDOW_S, cv_windows

    w = cv_windows(_gps())
    assert len(w) >= 3
    assert all(b - a == pytest.approx(CV_WINDOW_S) for a, b in w)
    assert all(w[i + 1][0] - w[i][1] >= CV_GAP_S - 1e-9 for i in range(len(w) - 1))
    assert w[0][0] >= 30.0
    assert cv_windows(_gps(5)) == []


def test_cross_validation_never_gives_the_filter_a_withheld_fix(monkeypatch):
    import pipeline.imu.tune as tune

    g = _gps()
    windows = [(50.0, 70.0), (150.0, 170.0)]
    seen = []

    class _Nav:
        t_s = np.asarray(g.t_s)
        lat_rad = np.asarray(g.lat_rad)
        lon_rad = np.asarray(g.lon_rad)
        sigma_pos_ned_m = np.ones((g.t_s.size, 3))

    class _Res:
        nav = _Nav()

    def fake_run(name, prep, *, config=None, gps=None):
        seen.append(np.asarray(gps.t_s).copy())
        return _Res()

    monkeypatch.setattr("navcore.engine.prepare.run_prepared_with", fake_run)

    class _Prep:
        config = FilterConfig.generic_mems()
        gps = g

    h = tune._Runner(_Prep(), None, lambda *a: None).held_out({}, windows)
    assert seen, "the filter was not run"
    for t in seen:
        for a, b in windows:
            assert not np.any((t > a) & (t < b))
    # and the withheld ones are what it is scored on: the fake filter sits on them (0 m)
    assert h["cv_rms_max_h_m"] == pytest.approx(0.0, abs=1e-6)
    g2, mask = tune.withhold(g, windows)
    assert mask.sum() == 2 * 19 and g2.t_s.size == g.t_s.size - mask.sum()


def test_innovation_log_likelihood():
    from navcore.engine.nav_types import MEAS_GPS_POS, MEAS_ZUPT, Innovations
    from pipeline.imu.tune import innovation_log_likelihood

    inn = Innovations(t_s=np.array([1.0, 2.0, 3.0]), kind=np.array([MEAS_GPS_POS, MEAS_GPS_POS, MEAS_ZUPT], np.int8),
                      z=np.zeros((3, 3)), sigma=np.array([[1.0, 2.0, 0.5], [1.0, 1.0, 1.0], [9.0, 9.0, 9.0]]),
                      nis=np.array([3.0, 1.0, 100.0]), threshold=np.full(3, 20.0), accepted=np.ones(3, bool))
    L, n = innovation_log_likelihood(inn)
    assert n == 2  # the ZUPT is not a GNSS innovation
    assert L == pytest.approx(-0.5 * (3.0 + 2 * math.log(1.0 * 2.0 * 0.5) + 1.0 + 0.0))


@pytest.fixture(scope="module")
def sim_recording(tmp_path_factory):
    from test_process import write_sim_recording

    return write_sim_recording(tmp_path_factory.mktemp("tune") / "in.mcap", duration_s=400.0, seed=1,
                               with_foreign=False)


def test_tune_command_writes_a_config_that_round_trips(sim_recording, tmp_path, capsys):
    from pipeline.cli.app import main
    from pipeline.processing.config import load_config
    from pipeline.processing.process import process_recording, read_provenance

    cfg = tmp_path / "imu.toml"
    assert main(["tune", str(sim_recording), "-o", str(cfg), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    text = cfg.read_text()
    # every tuned value carries its source
    for key in ("gyro_white_noise_rad_per_sqrt_s", "accel_white_noise_m_per_s_per_sqrt_s",
                "gyro_bias_instability_rad_per_s", "accel_bias_instability_m_per_s2", "gps_sigma_scale"):
        line = next(x for x in text.splitlines() if x.startswith(key + " "))
        assert "#" in line and any(s in line for s in ("likelihood", "cross-validation", "default", "static Allan",
                                                        "not resolved by the data"))
    doc, _ = load_config(cfg)
    fc = FilterConfig.from_dict(doc)
    for key, v in out["config"]["noise"].items():
        if isinstance(v, list):
            np.testing.assert_allclose(getattr(fc, key), v, rtol=1e-5)
    assert out["runs"] > 10 and len(out["windows"]) >= 1
    # the start (Table II) is this device's: its white noise stands at rest, and the bias
    # terms are not moved by the likelihood (a noisy estimator over minutes)
    for key in ("gyro_bias_instability_rad_per_s", "accel_bias_instability_m_per_s2"):
        assert not out["sources"][key].startswith("likelihood"), out["sources"][key]
    assert np.isfinite(out["before"]["cv_rms_max_h_m"]) and np.isfinite(out["after"]["cv_rms_max_h_m"])
    # the search keeps a candidate only when it lowers the held-out drift
    assert out["after"]["cv_rms_max_h_m"] <= out["before"]["cv_rms_max_h_m"] * 1.05
    res = process_recording(sim_recording, tmp_path / "o.mcap", config_path=cfg, variants="ekf15")
    assert res.variants[0].states > 0
    assert read_provenance(tmp_path / "o.mcap")["config_toml"] == text


def test_tune_budget_and_refuses_its_input_as_output(sim_recording, tmp_path, capsys):
    from pipeline.cli.app import main

    assert main(["tune", str(sim_recording), "--budget-s", "0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["estimated"]["timed_out"] is True
    assert main(["tune", str(sim_recording), "-o", str(sim_recording)]) != 0
    assert "overwrite" in capsys.readouterr().err


def test_cross_validation_needs_a_paired_win():
    """One lucky window does not choose the noise model: a candidate replaces the current
    values only when it is 10 % better overall and better in more than half of the windows."""
    from pipeline.imu.tune import _cv_better

    ref = {"cv_rms_max_h_m": 10.0, "containment": 1.0, "max_h_per_window_m": [10.0, 10.0, 10.0]}
    one_lucky = {"cv_rms_max_h_m": 6.0, "containment": 1.0, "max_h_per_window_m": [1.0, 10.5, 10.5]}
    two_of_three = {"cv_rms_max_h_m": 8.5, "containment": 1.0, "max_h_per_window_m": [8.0, 8.0, 10.2]}
    marginal = {"cv_rms_max_h_m": 9.5, "containment": 1.0, "max_h_per_window_m": [9.5, 9.5, 9.5]}
    assert not _cv_better(one_lucky, ref)
    assert _cv_better(two_of_three, ref)
    assert not _cv_better(marginal, ref)
    # the 3-sigma containment counts: better drift with the withheld fixes outside 3 sigma is not better
    inconsistent = dict(two_of_three, containment=0.5)
    assert not _cv_better(inconsistent, ref)


def test_too_short_to_cross_validate_keeps_the_starting_values(sim_recording):
    """With fewer than three held-out windows nothing is cross-validated: the noise model stays
    the starting one, and the sources say why."""
    from pipeline.imu.tune import CV_MIN_WINDOWS, tune_recording

    res = tune_recording(sim_recording, windows=[(100.0, 120.0), (200.0, 220.0)])
    assert CV_MIN_WINDOWS == 3
    for p in ("gyro_white", "accel_white", "gyro_bias", "accel_bias"):
        assert res.scales[p] == 1.0
    srcs = " ".join(res.sources.values())
    assert "too short to cross-validate" in srcs


def test_likelihood_recovers_a_known_gnss_noise_scale(sim_recording, tmp_path):
    """The innovations' likelihood sees the GNSS sigmas: given the receiver's sigmas doubled
    (a known scale), it finds the factor that brings them back to what it finds from the
    recording's own sigmas, within 15 %."""
    from pipeline.imu.tune import tune_recording

    est = {}
    for sc in (1.0, 2.0):
        cfg = tmp_path / f"s{sc}.toml"
        cfg.write_text(f"[filter]\ngps_sigma_scale = {sc}\n")
        est[sc] = tune_recording(sim_recording, config_path=cfg).estimated["gnss_sigma_likelihood"]
    assert est[1.0] is not None and est[2.0] is not None
    assert est[2.0] / est[1.0] == pytest.approx(0.5, rel=0.15)


def test_static_floor_raises_only_a_white_noise_the_rest_contradicts():
    """Stage 1: an axis whose starting white noise is below half of what the rest's Allan
    deviation shows is raised to it; an axis within the factor, an unresolved (NaN) floor
    and a recording without a rest change nothing."""
    from pipeline.imu.tune import STATIC_FLOOR_FACTOR, static_floor

    cfg = FilterConfig.from_profile("table2")
    g = np.broadcast_to(np.asarray(cfg.gyro_white_noise_rad_per_sqrt_s, dtype=float), (3,))
    a = np.broadcast_to(np.asarray(cfg.accel_white_noise_m_per_s_per_sqrt_s, dtype=float), (3,))
    static = {"gyro_white": [g[0] * 5.0, g[1] * 0.9 * STATIC_FLOOR_FACTOR, g[2] * 3.0],
              "accel_white": [float("nan"), a[1] * 10.0, a[2] * 10.0]}
    out = static_floor(cfg, static)
    assert set(out) == {"gyro_white"}
    new, factors = out["gyro_white"]
    np.testing.assert_allclose(new, [g[0] * 5.0, g[1], g[2] * 3.0])
    np.testing.assert_allclose(factors, [5.0, 1.0, 3.0])
    assert static_floor(cfg, {}) == {}
    assert static_floor(cfg, {"gyro_white": list(g), "accel_white": list(a)}) == {}


def test_static_floor_bias_instability_fills_unresolved_axes_with_the_smallest_resolved():
    """Stage 1 for the bias instability: the rest's Allan floor, resolved on some axes of a
    triad, is taken for the unresolved ones at the smallest resolved value; a term resolved
    on no axis, or not above the factor, changes nothing; a white-noise term resolved on
    only some axes is not used (spurious under a coarse quantizer)."""
    from pipeline.imu.tune import STATIC_FLOOR_FACTOR, static_floor

    cfg = FilterConfig.from_profile("table2")
    b = np.broadcast_to(np.asarray(cfg.accel_bias_instability_m_per_s2, dtype=float), (3,))
    a = np.broadcast_to(np.asarray(cfg.accel_white_noise_m_per_s_per_sqrt_s, dtype=float), (3,))
    nan = float("nan")
    out = static_floor(cfg, {"accel_bias": [b[0] * 40.0, b[1] * 20.0, nan],
                             "accel_white": [a[0] * 50.0, a[1] * 50.0, nan]})
    assert set(out) == {"accel_bias"}
    new, factors = out["accel_bias"]
    np.testing.assert_allclose(new, [b[0] * 40.0, b[1] * 20.0, b[1] * 20.0])
    np.testing.assert_allclose(factors, [40.0, 20.0, b[1] * 20.0 / b[2]])
    assert static_floor(cfg, {"accel_bias": [nan, nan, nan]}) == {}
    within = [x * 0.9 * STATIC_FLOOR_FACTOR for x in b]
    assert static_floor(cfg, {"accel_bias": within}) == {}


class _FakeRunner:
    """Held-out figures as a function of the scale of one term: every window's drift is
    ``abs(log2(scale * base_factor / best))`` + 1 m (the best scale wins in every window)."""

    def __init__(self, best: float, n_windows: int = 5):
        self.best = best
        self.n = n_windows
        self.base = FilterConfig.from_profile("table2")
        self.tried = []

    def held_out(self, scales, windows):
        s = scales["gyro_bias"]
        self.tried.append(s)
        d = abs(np.log2(s / self.best)) + 1.0
        return {"cv_rms_max_h_m": d, "containment": 1.0, "max_h_per_window_m": [d] * self.n}


def test_cv_search_goes_on_past_the_largest_factor_while_it_wins():
    """Stage 3: a term 100x too small is found up to the last extension (128x), one 4x too
    small at 4x without an extension, and one already right stays."""
    from pipeline.imu.tune import CV_EXTENSION_STEP, CV_EXTENSIONS, CV_FACTORS, cv_search

    top = CV_FACTORS[-1] * CV_EXTENSION_STEP ** CV_EXTENSIONS
    r = _FakeRunner(best=100.0)
    best, kept = cv_search(r, {"gyro_bias": 1.0}, "gyro_bias", [(0, 1)] * 5)
    assert best == top and not kept
    r = _FakeRunner(best=4.0)
    best, _ = cv_search(r, {"gyro_bias": 1.0}, "gyro_bias", [(0, 1)] * 5)
    assert best == 4.0 and max(r.tried) == CV_FACTORS[-1]
    r = _FakeRunner(best=1.0)
    rep: dict = {}
    best, _ = cv_search(r, {"gyro_bias": 1.0}, "gyro_bias", [(0, 1)] * 5, report=rep)
    assert best == 1.0
    # the starting value is the best and the other factors drift further: resolved
    assert rep["resolved"] and rep["max_change"] == pytest.approx(3.0)  # factor 8: |log2 8| + 1 = 4 against 1


class _FlatRunner(_FakeRunner):
    """Held-out drift that no factor of the term changes by more than 3 %."""

    def held_out(self, scales, windows):
        d = 10.0 * (1.0 + 0.03 * np.sin(scales["gyro_bias"]))
        return {"cv_rms_max_h_m": d, "containment": 1.0, "max_h_per_window_m": [d] * self.n}


def test_cv_search_reports_a_term_the_windows_cannot_tell_apart():
    """Every factor within the 10 % gain of the starting value's drift: the starting value
    stays and the term is reported as not resolved by the data (and says by how much the
    drift moved); the tune's source for it says so."""
    from pipeline.imu.tune import CV_MIN_GAIN, cv_search

    rep: dict = {}
    best, _ = cv_search(_FlatRunner(best=1.0), {"gyro_bias": 1.0}, "gyro_bias", [(0, 1)] * 5, report=rep)
    assert best == 1.0
    assert not rep["resolved"] and rep["max_change"] < CV_MIN_GAIN
    assert len(rep["factors"]) == len(rep["objective_m"]) >= 5


def test_static_allan_config_takes_the_rest_where_it_resolves_a_term():
    """The configuration from the static Allan alone: each noise term of the rest's Allan fit
    on the axes that resolve it, the starting value on the others (and says so); none without
    a rest."""
    from pipeline.imu.tune import static_allan_config

    cfg = FilterConfig.generic_mems()
    start_g = np.broadcast_to(np.asarray(cfg.gyro_bias_instability_rad_per_s, dtype=float), (3,))
    static = {"gyro_white": [1e-4, 2e-4, 3e-4], "accel_white": [1e-3, float("nan"), 3e-3],
              "gyro_bias": [float("nan")] * 3, "accel_bias": [0.01, 0.02, 0.03]}
    doc, src = static_allan_config(cfg, static)
    noise = doc["noise"]
    np.testing.assert_allclose(noise["gyro_white_noise_rad_per_sqrt_s"], [1e-4, 2e-4, 3e-4])
    a_start = np.broadcast_to(np.asarray(cfg.accel_white_noise_m_per_s_per_sqrt_s, dtype=float), (3,))
    np.testing.assert_allclose(noise["accel_white_noise_m_per_s_per_sqrt_s"], [1e-3, a_start[1], 3e-3])
    np.testing.assert_allclose(noise["gyro_bias_instability_rad_per_s"], start_g)
    np.testing.assert_allclose(noise["accel_bias_instability_m_per_s2"], [0.01, 0.02, 0.03])
    assert noise["noise_from_rest"] is False
    assert src["gyro_white_noise_rad_per_sqrt_s"] == "static Allan"
    assert "on xz" in src["accel_white_noise_m_per_s_per_sqrt_s"]
    assert src["gyro_bias_instability_rad_per_s"].startswith("default")
    # the document is a valid configuration with those values
    fc = FilterConfig.from_dict(doc, base=cfg)
    np.testing.assert_allclose(fc.accel_bias_instability_m_per_s2, [0.01, 0.02, 0.03])
    assert static_allan_config(cfg, {}) == ({}, {})


def test_tune_writes_the_static_allan_config_beside_the_tuned_one(sim_recording, tmp_path, capsys):
    from pipeline.cli.app import main
    from pipeline.processing.config import load_config
    from pipeline.processing.process import process_recording

    cfg, st = tmp_path / "imu.toml", tmp_path / "static.toml"
    assert main(["tune", str(sim_recording), "-o", str(cfg), "--static-config", str(st), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["static"], "the simulated drive starts at rest"
    doc, _ = load_config(st)
    fc = FilterConfig.from_dict(doc)
    for key, v in out["static_config"]["noise"].items():
        if isinstance(v, list):
            np.testing.assert_allclose(getattr(fc, key), v, rtol=1e-5)
    # where the rest resolves a term, the static config holds the rest's value
    for p, key in (("gyro_white", "gyro_white_noise_rad_per_sqrt_s"), ("accel_white", "accel_white_noise_m_per_s_per_sqrt_s"),
                   ("gyro_bias", "gyro_bias_instability_rad_per_s"), ("accel_bias", "accel_bias_instability_m_per_s2")):
        rest = np.asarray(out["static"][p], dtype=float)
        ok = np.isfinite(rest)
        np.testing.assert_allclose(np.asarray(out["static_config"]["noise"][key])[ok], rest[ok], rtol=1e-5)
    assert np.isfinite(out["static_only"]["cv_rms_max_h_m"])
    res = process_recording(sim_recording, tmp_path / "o.mcap", config_path=st, variants="ekf15")
    assert res.variants[0].states > 0
    assert main(["tune", str(sim_recording), "--static-config", str(sim_recording)]) != 0
    assert "overwrite" in capsys.readouterr().err


def test_tune_reads_a_ros2_bag_as_process_does(sim_recording, tmp_path, capsys):
    """A ROS 2 bag (written by rosbags) of the simulated drive tunes to the same values as the
    ingested recording; the bag is only read."""
    from ros2_bags import write_bag

    from navcore.filters.config import FilterConfig
    from pipeline.cli.app import main
    from pipeline.imu.calibrate import dump_config

    cfg = tmp_path / "table2.toml"  # every key given: the BP3010 and the bag path run the same filters
    cfg.write_text(dump_config(FilterConfig.from_profile("table2").to_dict()))
    bag = write_bag(tmp_path / "bag", sim_recording, latency_ns=0)
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    assert main(["tune", str(sim_recording), "--config", str(cfg), "--json"]) == 0
    ref = json.loads(capsys.readouterr().out)
    assert main(["tune", str(bag), "--config", str(cfg), "--json", "-o", str(tmp_path / "bag.toml")]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["scales"] == pytest.approx(ref["scales"], rel=1e-6)
    for key, v in ref["config"]["noise"].items():
        if isinstance(v, list):
            np.testing.assert_allclose(got["config"]["noise"][key], v, rtol=1e-6)
    assert got["before"]["cv_rms_max_h_m"] == pytest.approx(ref["before"]["cv_rms_max_h_m"], rel=1e-3)
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before
    # the bag's own files are never overwritten by the configuration
    assert main(["tune", str(bag), "-o", str(bag / "metadata.yaml")]) != 0
    assert "overwrite" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before


def test_nhc_sigma_is_cross_validated_on_a_car_only(sim_recording, tmp_path, capsys):
    """The non-holonomic constraint acts in outages only: on a car its sigma is a
    cross-validation term and is written to the config (round-tripping through process
    --config); on another platform it is reported as not used and not written."""
    from pipeline.cli.app import main
    from pipeline.processing.config import load_config

    cfg = tmp_path / "imu.toml"
    assert main(["tune", str(sim_recording), "-o", str(cfg), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["estimated"]["platform"] == "car"
    assert len(out["windows"]) >= 3
    # cross-validated: chosen there, or left where the held-out windows cannot tell it apart
    src = out["sources"]["nhc_sigma_m_per_s"]
    assert src == "cross-validation" or src.startswith("left as it was: not resolved by the data"), src
    doc, _ = load_config(cfg)
    start = np.asarray(FilterConfig.from_profile("table2").nhc_sigma_m_per_s, dtype=float)
    np.testing.assert_allclose(doc["filter"]["nhc_sigma_m_per_s"], start * out["scales"]["nhc_sigma"], rtol=1e-5)
    np.testing.assert_allclose(FilterConfig.from_dict(doc).nhc_sigma_m_per_s, doc["filter"]["nhc_sigma_m_per_s"])
    walker = tmp_path / "walker.toml"
    walker.write_text('[filter]\nplatform = "pedestrian"\n')
    assert main(["tune", str(sim_recording), "--config", str(walker), "--json", "-o", str(tmp_path / "w.toml")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["estimated"]["platform"] == "pedestrian"
    assert out["sources"]["nhc_sigma_m_per_s"].startswith("not used")
    assert out["scales"]["nhc_sigma"] == 1.0
    assert "nhc_sigma_m_per_s" not in out["config"]["filter"]


def test_tune_identifies_a_vibrating_accelerometer_from_its_rest(tmp_path):
    """The simulator's ``datasheet`` drive (an idling engine's 25 Hz line at rest, the
    accelerometers' bias instability reached by tau = 0.07 s): the rest's PSD floor gives
    the white noise that its Allan fit does not resolve, and the rest's bias-instability
    floor, tried before the likelihood, keeps the likelihood from inflating the white noise
    in its place (before: 0.026 x, then 24.6 x the true white noise); the gyro bias
    instability comes from the likelihood, within a factor of 2 of the truth."""
    from navcore.engine.prepare import prepare
    from pipeline.formats.ingest import ingest_captures
    from pipeline.imu import tune
    from pipeline.processing.config import _filter_config, load_config
    from pipeline.processing.inputs import read_engine_inputs
    from pipeline.sim.simulate import simulate_capture, write_captures

    sim = simulate_capture("paper-drive", duration_s=600.0, seed=0, imu_profile="datasheet", outages=[])
    files = write_captures(sim, tmp_path / "cap")
    rec = tmp_path / "ds.mcap"
    ingest_captures(imu=files["imu"], gps=files["nmea"], output=rec)
    doc, _ = load_config(None)
    inputs, recording = read_engine_inputs(rec, doc)
    prep = prepare(inputs.imu, inputs.gps, _filter_config(doc, None, recording.metadata), inputs.mounting)
    static = tune.static_allan(prep)
    assert static["accel_white_method"] == ["psd"] * 3
    res = tune.tune_prepared(prep)
    true = FilterConfig.from_profile("datasheet")
    for p in ("gyro_white", "accel_white", "accel_bias"):
        got = np.asarray(res.config["noise"][tune._KEYS[p]], dtype=float)
        want = np.broadcast_to(np.asarray(getattr(true, tune._KEYS[p]), dtype=float), (3,))
        ratio = got / want
        assert np.all((ratio > 0.7) & (ratio < 1.3)), (p, ratio, res.sources[tune._KEYS[p]])
    assert "PSD floor" in res.sources[tune._KEYS["accel_white"]]
    # the start (Table II) is another device's: the gyro bias instability, which neither the
    # rest nor the held-out windows resolve, comes from the likelihood (start: 0.015 x the truth)
    got = np.asarray(res.config["noise"][tune._KEYS["gyro_bias"]], dtype=float)
    ratio = got / np.asarray(true.gyro_bias_instability_rad_per_s, dtype=float)
    assert res.sources[tune._KEYS["gyro_bias"]].startswith("likelihood")
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio


class _LikRunner:
    """A runner whose log-likelihood of the gyro bias instability (mean over its axes) is
    flat below ``seen`` and falls steeply above ``truth``, peaking at ``truth``; held-out drift
    ``drift(value)``."""

    def __init__(self, truth: float, seen: float | None = None, drift=lambda v: 5.0, start=None):
        self.truth = truth
        self.seen = truth / 8.0 if seen is None else seen
        self.drift = drift
        b = FilterConfig.from_profile("table2")
        self.base = b.replace(gyro_bias_instability_rad_per_s=np.asarray(start if start is not None else [1e-5] * 3))

    def _value(self, scales):
        v = np.asarray(self.base.gyro_bias_instability_rad_per_s, dtype=float) * scales["gyro_bias"]
        return float(np.mean(v)), v

    def likelihood(self, scales):
        m, _v = self._value(scales)
        x = math.log2(max(m, self.seen) / self.truth)
        return -(30.0 * x * x if x > 0 else 3.0 * x * x)

    def held_out(self, scales, windows):
        m, _v = self._value(scales)
        d = self.drift(m)
        return {"cv_rms_max_h_m": d, "containment": 1.0, "max_h_per_window_m": [d] * len(windows)}


def test_bias_likelihood_finds_a_gyro_term_the_rest_cannot_resolve():
    """Stage 2b: a gyro bias instability 40x below its truth is found within 10 % by the
    likelihood's grid and golden sections, kept when the held-out drift allows it, with its
    1-sigma; an axis the start leaves at 0 takes the largest of the others first."""
    from pipeline.imu.tune import bias_likelihood

    truth = 4e-4
    r = _LikRunner(truth, start=[0.0, 1e-5, 1e-5])
    scales = {"gyro_bias": 1.0}
    rep = bias_likelihood(r, scales, "gyro_bias", [(0, 1)] * 5)
    assert rep["resolved"] and rep["kept"] and rep["filled_axes"] == "x"
    got = np.asarray(r.base.gyro_bias_instability_rad_per_s) * scales["gyro_bias"]
    np.testing.assert_allclose(got, truth, rtol=0.1)
    assert rep["sigma_factor"] is not None and 1.0 < rep["sigma_factor"] < 2.0


def test_bias_likelihood_flat_at_an_end_or_contradicted_by_the_windows_keeps_the_start():
    """A likelihood that does not rise over the grid, one largest at the end of the grid, and
    an estimate the held-out windows contradict (drift 50 % worse) or cannot check (two
    windows) all leave the term and the runner's base as they were, and say why."""
    from pipeline.imu.tune import bias_likelihood

    cases = (
        (_LikRunner(4e-4, seen=1.0), [(0, 1)] * 5, "flat"),                       # flat everywhere
        (_LikRunner(2e-3), [(0, 1)] * 5, "end of the range"),                      # truth above the grid (128x)
        (_LikRunner(4e-4, drift=lambda v: 5.0 if v < 1e-4 else 7.5), [(0, 1)] * 5, "did not hold up"),
        (_LikRunner(4e-4), [(0, 1)] * 2, "could not be cross-checked"),
    )
    for r, windows, why in cases:
        base0 = r.base
        scales = {"gyro_bias": 1.0}
        rep = bias_likelihood(r, scales, "gyro_bias", windows)
        assert not rep["kept"] and why in rep["reason"], (why, rep)
        assert scales["gyro_bias"] == 1.0 and r.base is base0
