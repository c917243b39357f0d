"""Engine: calibration compensation against the IMU error model, the VariantResult contract
(shapes, no NaN, positive covariances, sorted events), shared preparation, bad inputs."""

from dataclasses import replace

import numpy as np
import pytest

from navcore import engine
from navcore.filter_config import FilterConfig
from navcore.nav_types import MODE_NAMES, ImuData
from navcore.sim import simulate

CONFIG = FilterConfig.from_profile("table2")
PAPER = ("ins_only", "feedback", "feedforward", "combined", "combined_constrained")


@pytest.fixture(scope="module")
def drive():
    return simulate("straight", duration_s=120.0, seed=6, outages=[(70.0, 90.0)])


def test_calibration_inverts_the_imu_error_model():
    rng = np.random.default_rng(0)
    n = 50
    w = rng.normal(size=(n, 3)) * 0.1
    f = rng.normal(size=(n, 3)) + np.array([0, 0, -9.8])
    dt = np.full(n, 1 / 64)
    bg, sg = np.array([1e-3, -2e-3, 5e-4]), np.array([800.0, -600.0, 500.0])
    Mg = np.array([[0, 5e-4, -3e-4], [-4e-4, 0, 8e-4], [6e-4, -1e-3, 0]])
    ba, sa = np.array([0.01, -0.02, 0.03]), np.array([1000.0, -700.0, 600.0])
    Ma = np.array([[0, -6e-4, 4e-4], [3e-4, 0, -5e-4], [-8e-4, 7e-4, 0]])
    # measured = (I + diag(scale 1e-6) + M) true + bias   (navcore.imu_profiles convention)
    meas_w = w @ (np.eye(3) + np.diag(sg * 1e-6) + Mg).T + bg
    meas_f = f @ (np.eye(3) + np.diag(sa * 1e-6) + Ma).T + ba
    imu = ImuData(t_s=np.cumsum(dt), dtheta_b=meas_w * dt[:, None], dv_b=meas_f * dt[:, None], dt_s=dt)
    c = CONFIG.replace(gyro_bias_rad_per_s=bg, gyro_scale_ppm=sg, gyro_misalignment_rad=Mg,
                       accel_bias_m_per_s2=ba, accel_scale_ppm=sa, accel_misalignment_rad=Ma)
    out = engine.calibrate_increments(imu, c)
    np.testing.assert_allclose(out.dtheta_b, w * dt[:, None], atol=1e-15)
    np.testing.assert_allclose(out.dv_b, f * dt[:, None], atol=1e-13)
    assert not np.shares_memory(out.dtheta_b, imu.dtheta_b)


def test_variant_results_follow_the_contract(drive):
    s = drive
    res = engine.run_variants(PAPER, s.imu_data(), s.gps_data(), CONFIG)
    n = len(s.t_s)
    assert list(res) == list(PAPER)
    for name, r in res.items():
        nav = r.nav
        assert r.name == name
        assert nav.lat_rad.shape == (n + 1,) and nav.q_nb.shape == (n + 1, 4) and nav.mode.shape == (n + 1,)
        assert nav.t_s[0] == pytest.approx(s.t_s[0] - s.dt) and np.array_equal(nav.t_s[1:], s.t_s)
        for a in (nav.lat_rad, nav.lon_rad, nav.height_m, nav.vel_n, nav.q_nb, nav.euler_rad):
            assert np.all(np.isfinite(a))
        np.testing.assert_allclose(np.linalg.norm(nav.q_nb, axis=1), 1.0, atol=1e-12)
        assert set(np.unique(nav.mode)) <= set(range(len(MODE_NAMES)))
        K = len(r.filt.t_s)
        assert K == pytest.approx((s.t_s[-1] - s.t_s[0] + s.dt) / CONFIG.kf_period_s, abs=1)
        assert r.filt.kf2_x.shape == (K, 11) and r.filt.ins_error.shape == (K, 15)
        ts = [e.t_s for e in r.events]
        assert ts == sorted(ts) and "alignment" in [e.kind for e in r.events]
        if name == "ins_only":
            assert np.all(np.isnan(nav.sigma_pos_ned_m)) and np.all(np.isnan(r.filt.kf1_x))
            continue
        # filter states finite, sigmas positive
        assert np.all(np.isfinite(r.filt.kf1_x)) and np.all(np.isfinite(r.filt.kf2_x[:, :8]))
        assert np.all(r.filt.kf1_sigma > 0) and np.all(r.filt.kf2_sigma[:, :8] > 0)
        if not CONFIG.kf2_accel_bias_states:
            # the paper's KF2: the accelerometer-bias states of the extension are not
            # estimated (NaN), nor is their share of the INS error's sigma
            assert np.all(np.isnan(r.filt.kf2_x[:, 8:])) and np.all(np.isnan(r.filt.kf2_sigma[:, 8:]))
            assert np.all(np.isnan(r.filt.ins_error_sigma[:, 12:15]))
        assert np.all(nav.sigma_pos_ned_m > 0) and np.all(np.isfinite(nav.sigma_euler_rad))
        assert np.all(r.innovations.nis >= 0)
    # sharing: the same alignment for all
    assert all(r.alignment["rest_end_s"] == res["feedback"].alignment["rest_end_s"] for r in res.values())


def test_final_covariances_symmetric_positive_definite(drive):
    s = drive
    prep = engine.prepare(s.imu_data(), s.gps_data(), CONFIG)
    from navcore import parallel_kf as pk

    out = engine._run_paper("combined_constrained", prep)
    assert out.alignment["n_fixes_rejected"] == 0
    # rerun the kernel for its final covariances (the carried state after the last sample)
    run = engine._PaperRun("combined_constrained", prep, float(prep.imu.t_s[0]), float(prep.imu.dt_s[0]))
    run.step(prep.imu, prep.rest_flag)
    # (the paper's KF2: its accelerometer-bias block of the extension is exactly zero)
    P2 = run.state["P2"]
    assert np.all(P2[8:, :] == 0.0) and np.all(P2[:, 8:] == 0.0)
    for P in (run.state["P1"], P2[:8, :8]):
        assert np.array_equal(P, P.T)
        assert np.all(np.linalg.eigvalsh(P) > 0)
    # with the extension on, the whole eleven-state covariance
    prep_ab = engine.prepare(s.imu_data(), s.gps_data(), CONFIG.replace(kf2_accel_bias_states=True))
    run = engine._PaperRun("combined_constrained", prep_ab, float(prep_ab.imu.t_s[0]), float(prep_ab.imu.dt_s[0]))
    run.step(prep_ab.imu, prep_ab.rest_flag)
    P2 = run.state["P2"]
    assert np.array_equal(P2, P2.T) and np.all(np.linalg.eigvalsh(P2) > 0)


def test_bad_inputs_raise(drive):
    s = drive
    imu = s.imu_data()
    with pytest.raises(ValueError, match="unknown variant"):
        engine.run_variant("kalman", imu, s.gps_data(), CONFIG)
    dth = imu.dtheta_b.copy()
    dth[5, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        engine.run_variant("feedback", replace(imu, dtheta_b=dth), s.gps_data(), CONFIG)
    with pytest.raises(ValueError, match="start position"):
        engine.run_variant("feedback", imu, None, CONFIG)
