"""Rate-table and multi-position calibration on the simulator's sequences: the injected
deterministic errors of the ``table2`` profile are recovered (scale factors within 200 ppm,
biases within three Allan-limited sigmas), written to a configuration the filters read, and
bad sequences are refused with a one-line error."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from navcore.imu.calibration import CalibrationError, allan_bias_sigma, fit_triad
from navcore.filters.config import FilterConfig
from navcore.imu.profiles import get_profile
from pipeline.cli.app import main
from pipeline.sim.simulate import simulate_capture, write_captures

SITE = ["--lat", "21.0381", "--height", "-10"]
ATOL_SCALE_PPM = 200.0
ATOL_MISALIGNMENT_RAD = 5e-5


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    root = tmp_path_factory.mktemp("cal")
    rt = simulate_capture("rate-table", duration_s=1200.0, seed=3)
    write_captures(rt, root / "rt")
    mp = simulate_capture("multi-position", seed=4)
    write_captures(mp, root / "mp")
    return root


def test_fit_triad_exact_on_noise_free_segments():
    rng = np.random.default_rng(0)
    K = np.eye(3) + np.diag([3e-4, -2e-4, 1e-4]) + np.array([[0, 1e-3, -2e-3], [5e-4, 0, 1e-3], [-1e-3, 2e-3, 0]])
    b = np.array([1e-3, -2e-3, 5e-4])
    y_true = np.vstack([np.eye(3) * r for r in (1.0, -1.0, 0.5)])
    y_meas = b + y_true @ K.T
    cal = fit_triad(y_meas, y_true, np.full_like(y_meas, 1e-9))
    np.testing.assert_allclose(cal.K, K, atol=1e-12)
    np.testing.assert_allclose(cal.bias, b, atol=1e-12)
    np.testing.assert_allclose(cal.compensate(y_meas), y_true, atol=1e-12)
    with pytest.raises(CalibrationError):
        fit_triad(y_meas[:3], y_true[:3], np.ones((3, 3)))  # rank-deficient


def test_allan_bias_sigma_terms():
    # white noise alone averages as 1/sqrt(T); random walk grows as sqrt(T/3)
    assert allan_bias_sigma(1e-5, None, None, None, 100.0, 100.0) == pytest.approx(1e-6)
    assert allan_bias_sigma(None, None, 1e-6, None, 100.0, 300.0) == pytest.approx(1e-5)
    assert allan_bias_sigma(None, 1e-6, None, None, 1.0, 1.0) == pytest.approx(1e-6 * np.sqrt(2 * np.log(2) / np.pi))


def test_calibration_recovers_injected_errors(captures, tmp_path, capsys):
    import json

    cfg = tmp_path / "cal.toml"
    cfg.write_text("[filter]\nkf_period_s = 0.5\n")  # an existing section must be kept
    rc = main(["calibrate", str(captures / "rt" / "imu.bp3010"), "--rates", str(captures / "rt" / "rates.csv"),
               "--positions", str(captures / "mp" / "positions.csv"),
               "--accel-recording", str(captures / "mp" / "imu.bp3010"), *SITE, "-o", str(cfg), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    prof = get_profile("table2")
    for kind, bias, scale, mis in (
        ("gyro", prof.gyro_bias_rad_per_s, prof.gyro_scale_ppm, prof.gyro_misalignment_rad),
        ("accel", prof.accel_bias_m_per_s2, prof.accel_scale_ppm, prof.accel_misalignment_rad),
    ):
        r = out[kind]
        np.testing.assert_allclose(r["scale_ppm"]["value"], scale, atol=ATOL_SCALE_PPM)
        # far tighter than the target in practice: the fit sigma is a few ppm
        assert np.all(np.abs(np.array(r["scale_ppm"]["value"]) - scale) < 30.0)
        np.testing.assert_allclose(r["misalignment_rad"]["value"], mis, atol=ATOL_MISALIGNMENT_RAD)
        err = np.abs(np.array(r["bias"]["value"]) - bias)
        assert np.all(err < 3.0 * np.array(r["bias"]["sigma_allan"])), (kind, err, r["bias"]["sigma_allan"])
    doc = tomllib.loads(cfg.read_text())
    assert doc["filter"]["kf_period_s"] == 0.5
    np.testing.assert_allclose(doc["calibration"]["gyro_scale_ppm"], out["gyro"]["scale_ppm"]["value"])
    fc = FilterConfig.from_dict(doc)  # the filters read what calibrate wrote
    assert fc is not None


def test_short_segments_are_refused(captures, tmp_path, capsys):
    rates = tmp_path / "short.csv"
    rates.write_text("t_start_s,t_end_s,axis,rate_deg_per_s\n42,50,z,10\n")
    rc = main(["calibrate", str(captures / "rt" / "imu.bp3010"), "--rates", str(rates), *SITE])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and err.count("\n") == 0
    assert "short.csv" in err and "revolution" in err


def test_missing_site_and_bad_schedule(captures, tmp_path, capsys):
    rc = main(["calibrate", str(captures / "rt" / "imu.bp3010"), "--rates", str(captures / "rt" / "rates.csv")])
    assert rc != 0 and "--lat" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("t_start_s,t_end_s,axis,rate_deg_per_s\n42,80,w,10\n")
    rc = main(["calibrate", str(captures / "rt" / "imu.bp3010"), "--rates", str(bad), *SITE])
    err = capsys.readouterr().err
    assert rc != 0 and "line 2" in err
