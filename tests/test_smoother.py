"""navcore.filters.smoother: closed-loop RTS against an independent open-loop RTS, and the smoother
beating the filter in a GPS outage."""

import numpy as np
import pytest

from navcore.filters.ekf15_model import EPOCH_HEADING_RESET
from navcore.filters.ekf15 import run_ekf15_full
from navcore.filters.config import FilterConfig
from navcore.filters.kalman import correct, predict
from navcore.metrics import TruthTrack, evaluate_nav
from navcore.engine.nav_types import Mounting
from navcore.sim.simulate import simulate
from navcore.filters.smoother import rts_closed_loop, smooth_run


def test_closed_loop_rts_equals_open_loop_rts_on_linear_model():
    """On a linear model the closed-loop recursion (resets after each update) must give the
    same smoothed *total* estimate as the textbook open-loop RTS (no resets)."""
    rng = np.random.default_rng(7)
    n, K = 4, 60
    dt = 0.5
    Phi = np.eye(n) + dt * np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, -0.1, 0], [0, 0, 0, -0.05]])
    Q = np.diag([1e-4, 1e-3, 1e-4, 1e-5])
    H = np.array([[1.0, 0, 0, 0], [0, 0, 0, 1.0]])
    R = np.diag([0.5, 0.2])
    P0 = np.diag([1.0, 0.5, 0.1, 0.1])
    x_true = rng.multivariate_normal(np.zeros(n), P0)
    zs = []
    for k in range(K):
        x_true = Phi @ x_true + rng.multivariate_normal(np.zeros(n), Q)
        zs.append(H @ x_true + rng.multivariate_normal(np.zeros(2), R))
    has_z = np.ones(K, bool)
    has_z[20:40] = False  # an outage

    # open loop: classical RTS
    xf, Pf, xp, Pp = [], [], [], []
    x, P = np.zeros(n), P0.copy()
    for k in range(K):
        x, P = predict(x, P, Phi, Q)
        xp.append(x.copy()); Pp.append(P.copy())
        if has_z[k]:
            x, P, *_ = correct(x, P, zs[k], H, R)
        xf.append(x.copy()); Pf.append(P.copy())
    xs = [None] * K
    Pss = [None] * K
    xs[-1], Pss[-1] = xf[-1], Pf[-1]
    for k in range(K - 2, -1, -1):
        A = Pf[k] @ Phi.T @ np.linalg.inv(Pp[k + 1])
        xs[k] = xf[k] + A @ (xs[k + 1] - xp[k + 1])
        Pss[k] = Pf[k] + A @ (Pss[k + 1] - Pp[k + 1]) @ A.T

    # closed loop: the estimate is moved into a "nominal" after every epoch
    nominal = np.zeros(n)
    x_plus, P_minus, P_plus, Phis, nom_after = [], [], [], [], []
    P = P0.copy()
    for k in range(K):
        nominal = Phi @ nominal  # the nominal propagates with the same linear dynamics
        x, P = predict(np.zeros(n), P, Phi, Q)
        P_minus.append(P.copy()); Phis.append(Phi)
        if has_z[k]:
            # measurement of the error of the nominal: z_err = H nominal - z (nominal minus truth)
            x, P, *_ = correct(x, P, H @ nominal - zs[k], H, R)
        x_plus.append(x.copy()); P_plus.append(P.copy())
        nominal = nominal - x
        nom_after.append(nominal.copy())
    s, Ps = rts_closed_loop(np.array(x_plus), np.array(P_minus), np.array(P_plus),
                            np.array(Phis), np.zeros(K, dtype=np.int64))
    for k in range(K):
        np.testing.assert_allclose(nom_after[k] - s[k], xs[k], atol=1e-9)
        np.testing.assert_allclose(Ps[k], Pss[k], atol=1e-9)


def test_heading_reset_breaks_the_chain():
    K, n = 5, 2
    x_plus = np.ones((K, n))
    P = np.tile(np.eye(n), (K, 1, 1))
    Phi = np.tile(np.eye(n), (K, 1, 1))
    flags = np.zeros(K, dtype=np.int64)
    flags[2] = EPOCH_HEADING_RESET
    s, _ = rts_closed_loop(x_plus, 2 * P, P, Phi, flags)
    assert np.all(s[:2] == 0.0)  # before the reset: filtered solution kept
    assert np.all(s[2:4] != 0.0)


def _outage_drive(**kw):
    """The paper drive, seed 5, through the forward EKF without virtual measurements (the
    filter drifts freely in the 100 s outage); ``kw`` go to ``run_ekf15_full``."""
    sim = simulate("paper-drive", seed=5, imu_profile="table2")
    cfg = FilterConfig.from_profile("table2")
    ini = dict(lat=sim.gps_lat[0], lon=sim.gps_lon[0], h=sim.gps_h[0], v_n=np.zeros(3),
               roll=sim.truth_roll[0], pitch=sim.truth_pitch[0], yaw=sim.truth_yaw[0] + 0.01,
               heading_known=True, heading_sigma_rad=np.deg2rad(2.0))
    run = run_ekf15_full(sim.imu_data(), sim.gps_data(), cfg, Mounting(), ini,
                         at_rest=sim.truth_speed[1:] < 1e-6, use_constraints=False, **kw)
    return sim, run


@pytest.fixture(scope="module")
def outage_run():
    return _outage_drive()


def test_smoother_beats_filter_in_outage(outage_run):
    sim, run = outage_run
    tr = TruthTrack(sim.truth_t_s, sim.truth_lat, sim.truth_lon, sim.truth_h, sim.truth_vel_n,
                    np.column_stack([sim.truth_roll, sim.truth_pitch, sim.truth_yaw]))
    nav_s, s, Ps = smooth_run(run)
    mf = evaluate_nav(run.nav, tr, sim.outages)
    ms = evaluate_nav(nav_s, tr, sim.outages)
    assert ms.outages[0].max_horizontal_m <= mf.outages[0].max_horizontal_m
    assert ms.outages[0].max_horizontal_m < 0.5 * mf.outages[0].max_horizontal_m
    # outside the outage both follow the GPS, whose error is correlated over a minute (the
    # filter inflates R, the smoother sees the inflated fixes as white): no gain to expect
    # there, only no loss beyond a few percent (1.4 % on this seed)
    assert ms.horizontal_rms_m <= 1.05 * mf.horizontal_rms_m
    assert ms.heading_rms_rad <= mf.heading_rms_rad
    # smoothed sigmas never exceed the filtered ones at the epochs
    df = np.sqrt(np.diagonal(run.P_plus, axis1=1, axis2=2))
    ds = np.sqrt(np.diagonal(Ps, axis1=1, axis2=2))
    assert np.all(ds <= df * (1 + 1e-9) + 1e-12)
    # and stay consistent with the smoothed errors
    assert ms.within_3sigma >= 0.9


@pytest.fixture(scope="module")
def outage_run_gps_states():
    """The drive of ``outage_run`` with the GPS position error states."""
    return _outage_drive(gps_error_states=True)


def test_smoother_over_the_gps_error_states(outage_run_gps_states):
    """RTS over the augmented state (18): the smoothed solution beats the filter in the
    100 s outage, its covariance never exceeds the filter's (the GPS error states
    included), and the smoothed GPS error follows the simulator's (GPS minus truth) within
    3 sigma (with the fixes' white part) at >= 95 % of the fixes and explains part of it."""
    from navcore.filters.measurements import ned_difference
    from navcore.filters.smoother import smoothed_gps_error

    sim, run = outage_run_gps_states
    assert run.gps_error_index == 15 and run.x_plus.shape[1] == 18
    tr = TruthTrack(sim.truth_t_s, sim.truth_lat, sim.truth_lon, sim.truth_h, sim.truth_vel_n,
                    np.column_stack([sim.truth_roll, sim.truth_pitch, sim.truth_yaw]))
    nav_s, s, Ps = smooth_run(run)
    assert s.shape == run.x_plus.shape and Ps.shape == run.P_plus.shape
    mf = evaluate_nav(run.nav, tr, sim.outages)
    ms = evaluate_nav(nav_s, tr, sim.outages)
    assert ms.outages[0].max_horizontal_m < 0.5 * mf.outages[0].max_horizontal_m
    assert ms.within_3sigma >= 0.9
    df = np.sqrt(np.diagonal(run.P_plus, axis1=1, axis2=2))
    ds = np.sqrt(np.diagonal(Ps, axis1=1, axis2=2))
    assert np.all(ds <= df * (1 + 1e-9) + 1e-12)
    # the GPS error itself (the simulator's fixes against the truth at the fix times)
    g = sim.gps_data()
    j = np.searchsorted(sim.truth_t_s, g.t_s)
    b_true = np.array([ned_difference(g.lat_rad[i], g.lon_rad[i], g.height_m[i],
                                      sim.truth_lat[k], sim.truth_lon[k], sim.truth_h[k])
                       for i, k in enumerate(j)])
    ke = np.searchsorted(run.epoch_t_s, g.t_s)
    ok = (ke < run.epoch_t_s.size) & (g.t_s > 60.0)
    b_s, sig_s = smoothed_gps_error(run, s, Ps)
    err_s = b_s[ke[ok]] - b_true[ok]
    # the states hold the correlated part: each fix adds its white part, (1 - f) sigma^2
    f = FilterConfig.from_profile("table2").gps_error_correlated_fraction
    sig_tot = np.sqrt(sig_s[ke[ok]] ** 2 + (1.0 - f) * g.sigma_pos_ned_m[ok] ** 2)
    assert np.mean(np.all(np.abs(err_s) <= 3.0 * sig_tot, axis=1)) >= 0.95
    # and explains part of it: the residual is smaller than the GPS error itself
    assert np.sqrt(np.mean(err_s[:, :2] ** 2)) < 0.85 * np.sqrt(np.mean(b_true[ok, :2] ** 2))
    with pytest.raises(ValueError):
        smoothed_gps_error(run.__class__(**{**run.__dict__, "gps_error_index": -1}), s, Ps)
