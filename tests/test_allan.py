"""Allan deviation and the five-term fit: independent oracle (allantools), analytic values,
confidence-interval coverage, known-truth recovery of the paper's Table II, bad input."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import allantools
import numpy as np
import pytest
from scipy import stats

from navcore.filters import chi2
from navcore.imu.allan import (
    MIN_SAMPLES,
    AllanInputError,
    allan_deviation,
    chi2_ppf,
    edf_overlapping,
    fit_allan_terms,
    white_noise_floor,
)
from navcore.imu.profiles import TERM_NAMES, AllanCoeffs, get_profile
from navcore.imu.noise import allan_noise, imu_noise

DT_S = 1.0 / 64.0
RATE_HZ = 64.0


@pytest.mark.parametrize("taus", ["octave", "decade"])
def test_matches_allantools_oadev_at_every_tau(taus):
    p = get_profile("table2")
    rng = np.random.default_rng(11)
    d = allan_noise(64 * 1200, DT_S, p.accel[2], rng, p.bias_instability_tau_s) + 0.3 * DT_S  # + a bias
    ours = allan_deviation(d, DT_S, taus=taus)
    tau_ref, adev_ref, _, n_ref = allantools.oadev(d / DT_S, rate=RATE_HZ, data_type="freq", taus=ours.tau_s)
    np.testing.assert_allclose(tau_ref, ours.tau_s, rtol=1e-12)
    rel = np.abs(ours.adev / adev_ref - 1.0)
    print(f"\n{taus}: {ours.tau_s.size} taus, max |ours/allantools - 1| = {rel.max():.2e}")
    assert np.all(rel < 0.01)  # the requirement
    assert rel.max() < 1e-6  # the same estimator: agreement to rounding
    np.testing.assert_array_equal(n_ref, ours.n_terms)


def test_chi2_quantiles_match_scipy():
    nu = np.array([0.7, 1.0, 2.0, 3.5, 10.0, 57.3, 1000.0, 2.5e5])
    for p in (0.0015, 0.1585, 0.5, 0.8415, 0.9985):
        np.testing.assert_allclose(chi2_ppf(p, nu), stats.chi2.ppf(p, nu), rtol=1e-8)


def test_chi2_quantiles_match_scipy_in_both_tails_dof_1_to_16():
    # the NIS gates: integer dof, probabilities up to 1 - 1e-9 (upper tail solved on Q)
    ps = [1e-9, 1e-6, 1e-3, 0.1, 0.5, 0.9, 0.99, 0.9973002039367398, 0.9999, 1 - 1e-6, 1 - 1e-9]
    for dof in range(1, 17):
        ours = np.array([chi2.chi2_ppf(p, float(dof)) for p in ps])
        np.testing.assert_allclose(ours, stats.chi2.ppf(ps, dof), rtol=1e-12)
        np.testing.assert_allclose(chi2.chi2_ppf_array(ps[-1], np.full(3, float(dof))),
                                   stats.chi2.isf(1.0 - ps[-1], dof), rtol=1e-12)  # 1 - p exact


def test_chi2_cdf_and_sf_match_scipy_with_relative_tail_accuracy():
    x = np.array([1e-6, 0.01, 0.5, 1.0, 3.0, 9.0, 20.0, 45.0, 90.0, 200.0])
    for nu in (0.5, 1.0, 2.0, 3.0, 7.5, 15.0):
        cdf = np.array([chi2.chi2_cdf(v, nu) for v in x])
        sf = np.array([chi2.chi2_sf(v, nu) for v in x])
        np.testing.assert_allclose(cdf, stats.chi2.cdf(x, nu), rtol=1e-13)
        np.testing.assert_allclose(sf, stats.chi2.sf(x, nu), rtol=1e-12)  # down to ~1e-40


def test_chi2_edge_cases_and_analytic_values():
    # dof 2 is the exponential distribution: F(x) = 1 - exp(-x / 2), x_p = -2 ln(1 - p)
    for p in (1e-12, 0.3, 0.9, 1 - 1e-12):
        assert chi2.chi2_ppf(p, 2.0) == pytest.approx(-2.0 * math.log1p(-p), rel=1e-13)
    # dof 1: x_p = (Phi^-1((1 + p) / 2))^2; 3 sigma
    assert chi2.chi2_ppf(math.erf(3.0 / math.sqrt(2.0)), 1.0) == pytest.approx(9.0, rel=1e-12)
    assert chi2.chi2_ppf(0.0, 3.0) == 0.0
    assert chi2.chi2_ppf(1.0, 3.0) == math.inf
    for p, nu in ((-0.1, 3.0), (1.5, 3.0), (0.5, 0.0), (0.5, -1.0), (math.nan, 2.0)):
        assert math.isnan(chi2.chi2_ppf(p, nu))
    P, Q = chi2.gamma_pq(1.0, 2.0)  # exponential: P(1, x) = 1 - e^-x
    assert Q == pytest.approx(math.exp(-2.0), rel=1e-15)
    assert P + Q == pytest.approx(1.0, rel=1e-15)
    with pytest.raises(ValueError):
        chi2_ppf(1.0, [2.0])
    with pytest.raises(ValueError):
        chi2_ppf(0.5, [0.0])


def test_navcore_imports_no_scipy():
    # navcore is numpy + numba only: scipy stays a test oracle
    root = Path(__file__).resolve().parents[1] / "navcore"
    for f in sorted(root.rglob("*.py")):
        tree = ast.parse(f.read_text(), str(f))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for n in names:
                assert n.split(".")[0] != "scipy", f"{f.name}:{node.lineno} imports {n}"


def test_edf_white_fm_short_tau_is_two_thirds_of_n():
    # Howe-Allan-Barnes white FM edf at m = 1: (3(N-1)/2 - 2(N-2)/N) 4/9 -> 2N/3
    n = 100_001
    assert edf_overlapping(n, [1], [0])[0] == pytest.approx(2 * n / 3, rel=1e-3)


def test_confidence_interval_coverage_white_fm():
    # 68.3 % intervals must contain the true deviation about 68 % of the time
    q = 1e-5
    rng = np.random.default_rng(12)
    taus = DT_S * np.array([1, 8, 64, 256])
    hits = np.zeros(taus.size)
    n_trials = 300
    for _ in range(n_trials):
        ad = allan_deviation(allan_noise(4096, DT_S, AllanCoeffs(Q=q), rng), DT_S, taus=taus)
        truth = q / np.sqrt(ad.tau_s)
        hits += (ad.adev_lo <= truth) & (truth <= ad.adev_hi)
    coverage = hits / n_trials
    print("\ncoverage of 68.3 % intervals:", np.round(coverage, 3))
    assert np.all(np.abs(coverage - 0.683) < 0.08), coverage


def test_deterministic_ramp_analytic():
    r = 3e-6
    d = r * DT_S * DT_S * (np.arange(10_000) + 0.5)
    ad = allan_deviation(d, DT_S, taus="all")
    np.testing.assert_allclose(ad.adev, r * ad.tau_s / math.sqrt(2.0), rtol=1e-7)


def test_white_noise_only_resolves_only_q():
    q = 2e-5
    d = allan_noise(64 * 3600, DT_S, AllanCoeffs(Q=q), np.random.default_rng(13))
    fit = fit_allan_terms(allan_deviation(d, DT_S, taus="decade"))
    assert fit.coeffs.Qz is None and fit.coeffs.B is None and fit.coeffs.K is None and fit.coeffs.R is None
    assert fit.coeffs.Q == pytest.approx(q, rel=0.01)
    assert abs(fit.coeffs.Q - q) < 4 * fit.sigmas.Q


def test_table2_static_recovery():
    """Six hours of static table2 noise: every resolvable coefficient within 20 %, the
    paper's x terms reported as unresolvable."""
    p = get_profile("table2")
    n = 6 * 3600 * 64
    dtheta, dv = imu_noise(n, DT_S, p, np.random.default_rng(2026))
    lines = []
    for sensor, data, truth in (("gyro", dtheta, p.gyro), ("accel", dv, p.accel)):
        for i, axis in enumerate("xyz"):
            fit = fit_allan_terms(allan_deviation(data[:, i], DT_S, taus="decade"))
            for name in TERM_NAMES:
                true_v = getattr(truth[i], name)
                got = getattr(fit.coeffs, name)
                if true_v is None:
                    assert got is None, f"{sensor} {axis} {name}: spurious {got}"
                    lines.append(f"{sensor} {axis} {name:2s}: x (unresolvable, as in Table II)")
                    continue
                assert got is not None, f"{sensor} {axis} {name}: not resolved"
                ratio = got / true_v
                lines.append(
                    f"{sensor} {axis} {name:2s}: fitted/true = {ratio:.3f} (sigma {getattr(fit.sigmas, name) / true_v:.3f})"
                )
                assert 0.8 <= ratio <= 1.2, lines[-1]
    print("\n" + "\n".join(lines))


def _rest_record(seed: int, seconds: float = 60.0, rate_hz: float = 100.0, line_hz: float = 25.0):
    """A minute at rest of the ``datasheet`` accelerometer's terms (white 1.96e-3 m/s/sqrt(s),
    bias instability 1 mg) plus an idling engine's 0.05 m/s^2 line, as velocity increments."""
    dt = 1.0 / rate_hz
    n = int(seconds * rate_hz)
    q = 1.961e-3
    d = allan_noise(n, dt, AllanCoeffs(Q=q, B=9.81e-3), np.random.default_rng(seed))
    t = np.arange(n) * dt
    d = d + 0.05 * dt * np.sin(2.0 * np.pi * line_hz * t + 0.3 * seed)
    return d, dt, q


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_white_noise_floor_sees_through_vibration_and_bias_instability(seed):
    """The PSD floor recovers the white noise that the Allan fit cannot separate here: a
    25 Hz line reads as quantization and the bias instability is reached by tau ~ 0.1 s."""
    d, dt, q = _rest_record(seed)
    got = white_noise_floor(d, dt)
    assert got is not None and 0.8 <= got / q <= 1.2, got / q if got else got
    fit = fit_allan_terms(allan_deviation(d - d.mean(), dt))
    assert fit.coeffs.Q is None or abs(fit.coeffs.Q / q - 1.0) > 0.3


def test_white_noise_floor_fifteen_seconds_and_a_second_line():
    d, dt, q = _rest_record(4, seconds=15.0)
    d = d + 0.03 * dt * np.sin(2.0 * np.pi * 12.5 * np.arange(d.size) * dt)
    got = white_noise_floor(d, dt)
    assert got is not None and 0.7 <= got / q <= 1.3, got / q


def test_white_noise_floor_ignores_an_anti_alias_roll_off_near_nyquist():
    """An output filter that halves the amplitude above 0.3 x the sample rate must not read as
    a lower white noise: the search stops at half the Nyquist frequency."""
    d, dt, q = _rest_record(5, line_hz=10.0)
    spec = np.fft.rfft(d)
    f = np.fft.rfftfreq(d.size, dt)
    spec[f > 0.3 / dt] *= 0.5
    got = white_noise_floor(np.fft.irfft(spec, d.size), dt)
    assert got is not None and 0.8 <= got / q <= 1.2, got / q


def test_white_noise_floor_not_resolved_under_a_coarse_quantizer_or_short_record():
    d, dt, _q = _rest_record(6)
    lsb = 20.0 * float(np.std(d))  # mostly one value: the output shows the quantizer
    assert white_noise_floor(np.round(d / lsb) * lsb, dt) is None
    assert white_noise_floor(d[:200], dt) is None  # fewer than 8 segments of 64 samples
    assert white_noise_floor(np.zeros(6000), dt) is None
    assert white_noise_floor(np.full(6000, np.nan), dt) is None


def test_too_short_input_is_a_clear_value_error():
    with pytest.raises(AllanInputError, match="too short"):
        allan_deviation(np.zeros(MIN_SAMPLES - 1), DT_S)
    assert issubclass(AllanInputError, ValueError)
    short = allan_deviation(np.random.default_rng(0).standard_normal(200), DT_S)
    with pytest.raises(AllanInputError, match="too short for the five-term fit"):
        fit_allan_terms(short)
    with pytest.raises(AllanInputError, match="non-finite"):
        allan_deviation(np.array([0.0] * 20 + [np.nan]), DT_S)
    with pytest.raises(AllanInputError, match="sample period"):
        allan_deviation(np.zeros(100), 0.0)


# ----------------------------------------------------------------------------- insgps allan
def _write_capture(path, n, rng, rate_rad_per_s=(0.0, 0.0, 0.0), saturate_at=None):
    """A static BP3010 capture: table2 noise on gravity (z down: f_z = -g), quantized to the
    frame LSBs with the residual carried over (the accumulated error stays within one LSB)."""
    from pipeline.formats.bp3010 import encode_bp3010
    from schemas.bp3010 import LAYOUT

    p = get_profile("table2")
    dth, dv = imu_noise(n, DT_S, p, rng)
    dth += np.asarray(rate_rad_per_s) * DT_S
    dv[:, 2] += -9.80665 * DT_S
    lsb = np.concatenate([LAYOUT.gyro_lsb_rad, LAYOUT.accel_lsb_m_per_s])
    acc = np.cumsum(np.column_stack([dth, dv]), axis=0) / lsb
    counts = np.diff(np.vstack([np.zeros(6), np.rint(acc)]), axis=0).astype(np.int16)
    status = np.zeros(n, np.uint8)
    if saturate_at is not None:
        status[saturate_at] |= 1
    path.write_bytes(encode_bp3010(np.arange(n), counts, status))
    return lsb


def _run(args):
    from pipeline.cli.app import main

    return main(args)


def test_cli_allan_json_config_plot(tmp_path, capsys):
    import json
    import tomllib

    from pipeline.processing.config import load_config

    cap = tmp_path / "static.bp3010"
    lsb = _write_capture(cap, 64 * 1800, np.random.default_rng(21))
    cfg, png = tmp_path / "noise.toml", tmp_path / "allan.png"
    assert _run([
        "allan", str(cap), "--json", "--config-out", str(cfg), "--plot", str(png)
    ]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == {"gyro", "accel", "meta"}
    for sensor in ("gyro", "accel"):
        assert set(doc[sensor]) == {"x", "y", "z"}
        for axis in "xyz":
            assert set(doc[sensor][axis]) == set(TERM_NAMES)
    p = get_profile("table2")
    # the frame quantization (rms LSB/sqrt(12)) adds to Table II's Qz in quadrature
    for sensor, coeffs, lsbs in (("gyro", p.gyro, lsb[:3]), ("accel", p.accel, lsb[3:])):
        for i, axis in enumerate("xyz"):
            expected = math.hypot(coeffs[i].Qz, lsbs[i] / math.sqrt(12.0))
            got = doc[sensor][axis]["Qz"]["value"]
            assert got == pytest.approx(expected, rel=0.05), (sensor, axis)
            assert doc[sensor][axis]["Q"]["value"] == pytest.approx(coeffs[i].Q, rel=0.05)
    # gyro x has no flicker term in Table II
    assert doc["gyro"]["x"]["B"] is None
    # the PSD floor cross-check agrees with the fit where the white noise dominates a band
    # (gyros); the BP3010 accelerometers' scatter at rest is below one LSB: not resolved
    for i, axis in enumerate("xyz"):
        fl = doc["meta"]["white_noise_psd_floor"]["gyro"][axis]
        assert fl is not None and fl == pytest.approx(p.gyro[i].Q, rel=0.2), (axis, fl)
        assert doc["meta"]["white_noise_psd_floor"]["accel"][axis] is None
    assert "PSD floor [" in cfg.read_text()
    # the noise config is what `insgps process --config` reads
    toml_doc = tomllib.loads(cfg.read_text())
    assert toml_doc["noise"]["gyro_white_noise_rad_per_sqrt_s"][0] == pytest.approx(doc["gyro"]["x"]["Q"]["value"], rel=1e-6)
    assert toml_doc["noise"]["gyro_bias_instability_rad_per_s"][0] == 0.0
    load_config(cfg)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "kind, message",
    [("short", "too short"), ("moving", "not static"), ("saturated", "saturated")],
)
def test_cli_allan_bad_input_is_one_line_error(tmp_path, capsys, kind, message):
    cap = tmp_path / f"{kind}.bp3010"
    rng = np.random.default_rng(22)
    if kind == "short":
        _write_capture(cap, 200, rng)
    elif kind == "moving":
        _write_capture(cap, 64 * 60, rng, rate_rad_per_s=(0.0, 0.0, 0.2))
    else:
        _write_capture(cap, 64 * 60, rng, saturate_at=1000)
    assert _run(["allan", str(cap)]) != 0
    err = capsys.readouterr().err.strip()
    assert message in err and err.count("\n") == 0, err
