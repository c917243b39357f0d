"""navcore.metrics against hand-computed values."""

import numpy as np
import pytest

from navcore.ins.earth import meridian_radius, transverse_radius
from navcore.metrics import (
    TruthTrack,
    evaluate_nav,
    interpolate_truth,
    nees_diag,
    outage_mask,
    position_error_ned,
    within_3sigma_fraction,
    wrap_angle,
)
from navcore.engine.nav_types import NavSolution

LAT0 = np.deg2rad(45.0)
LON0 = np.deg2rad(5.0)
H0 = 200.0
atol_m = 1e-6
atol_rad = 1e-12


def _nav(t, dn, de, dd, sig=(1.0, 1.0, 1.0), deul=(0.0, 0.0, 0.0), dvel=(0.0, 0.0, 0.0)):
    """A solution displaced from a fixed point by (dn, de, dd) metres (arrays over t)."""
    n = t.size
    rn = meridian_radius(LAT0) + H0
    re = (transverse_radius(LAT0) + H0) * np.cos(LAT0)
    eul = np.tile(np.array([0.1, -0.2, 3.1]) + np.array(deul), (n, 1))
    return NavSolution(
        t_s=t,
        lat_rad=LAT0 + dn / rn,
        lon_rad=LON0 + de / re,
        height_m=H0 - dd,
        vel_n=np.tile(np.array([1.0, 2.0, 0.0]) + np.array(dvel), (n, 1)),
        q_nb=np.tile([1.0, 0, 0, 0], (n, 1)),
        euler_rad=eul,
        sigma_pos_ned_m=np.tile(np.array(sig, dtype=float), (n, 1)),
        sigma_vel_ned_m_per_s=np.full((n, 3), 0.5),
        sigma_euler_rad=np.full((n, 3), np.nan),
        mode=np.zeros(n, dtype=np.int8),
    )


def _truth(t):
    n = t.size
    return TruthTrack(
        t_s=t,
        lat_rad=np.full(n, LAT0),
        lon_rad=np.full(n, LON0),
        height_m=np.full(n, H0),
        vel_n=np.tile([1.0, 2.0, 0.0], (n, 1)),
        euler_rad=np.tile([0.1, -0.2, 3.1], (n, 1)),
    )


def test_wrap_angle_range():
    a = np.array([np.pi, -np.pi, 3 * np.pi, 0.5, -0.5 - 2 * np.pi])
    w = wrap_angle(a)
    np.testing.assert_allclose(w, [np.pi, np.pi, np.pi, 0.5, -0.5], atol=1e-12)


def test_position_error_ned_hand_values():
    t = np.arange(3.0)
    nav = _nav(t, np.array([3.0, 0, -1]), np.array([4.0, 0, 2]), np.array([0.0, 5, 0]))
    e = position_error_ned(nav.lat_rad, nav.lon_rad, nav.height_m, _truth(t))
    np.testing.assert_allclose(e, [[3, 4, 0], [0, 0, 5], [-1, 2, 0]], atol=atol_m)


def test_interpolate_truth_yaw_across_pi_and_outside_nan():
    tt = np.array([0.0, 1.0])
    truth = TruthTrack(
        t_s=tt,
        lat_rad=np.array([0.0, 2e-6]),
        lon_rad=np.array([0.0, 0.0]),
        height_m=np.array([10.0, 20.0]),
        vel_n=None,
        euler_rad=np.array([[0.0, 0.0, np.pi - 0.1], [0.0, 0.0, -np.pi + 0.1]]),
    )
    s = interpolate_truth(truth, np.array([0.5, 2.0]))
    assert s.height_m[0] == pytest.approx(15.0)
    assert s.lat_rad[0] == pytest.approx(1e-6)
    # halfway between 179.x and -179.x deg is 180 deg, not 0
    assert abs(abs(s.euler_rad[0, 2]) - np.pi) < 1e-12
    assert np.isnan(s.height_m[1])


def test_outage_mask_inclusive():
    t = np.arange(10.0)
    m = outage_mask(t, [(2.0, 4.0), (8.0, 8.5)])
    assert m.tolist() == [False, False, True, True, True, False, False, False, True, False]


def test_nees_and_within_3sigma_hand_values():
    err = np.array([[1.0, 2.0, 0.0], [3.0, 0.0, 4.0]])
    sig = np.array([[1.0, 1.0, 1.0], [1.0, 2.0, 2.0]])
    np.testing.assert_allclose(nees_diag(err, sig), [5.0, 13.0])
    ene = np.array([[2.9, 0.0], [3.1, 0.0], [0.0, -2.0], [np.nan, 0.0]])
    sne = np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 0.5], [1.0, 1.0]])
    # row 0 inside, row 1 outside north, row 2 outside east (2 > 1.5), row 3 skipped
    assert within_3sigma_fraction(ene, sne) == pytest.approx(1.0 / 3.0)


def test_evaluate_nav_rms_outages_and_attitude():
    t = np.arange(0.0, 10.0)
    dn = np.zeros_like(t)
    de = np.zeros_like(t)
    dd = np.zeros_like(t)
    # outside the outage [4, 6]: horizontal error 3-4-5 -> 5 m on 4 epochs, 0 elsewhere
    dn[[0, 1, 8, 9]] = 3.0
    de[[0, 1, 8, 9]] = 4.0
    dd[[0, 1]] = 2.0
    # inside: 10, 20, 7 m north
    dn[4], dn[5], dn[6] = 10.0, 20.0, 7.0
    nav = _nav(t, dn, de, dd, sig=(2.0, 2.0, 1.0), deul=(0.01, -0.02, 2 * np.pi + 0.03))
    m = evaluate_nav(nav, _truth(t), outages=[(4.0, 6.0)])
    free = 7
    assert m.horizontal_rms_m == pytest.approx(np.sqrt(4 * 25.0 / free), abs=atol_m)
    assert m.vertical_rms_m == pytest.approx(np.sqrt(2 * 4.0 / free), abs=atol_m)
    assert m.outages[0].max_horizontal_m == pytest.approx(20.0, abs=atol_m)
    assert m.outages[0].end_horizontal_m == pytest.approx(7.0, abs=atol_m)
    assert m.roll_rms_rad == pytest.approx(0.01, abs=1e-9)
    assert m.pitch_rms_rad == pytest.approx(0.02, abs=1e-9)
    # yaw 3.1 + 0.03 (+2 pi) vs 3.1 wraps to 0.03
    assert m.heading_rms_rad == pytest.approx(0.03, abs=1e-9)
    assert m.velocity_rms_m_per_s == pytest.approx(0.0, abs=1e-12)
    # 3 sigma = 6 m: epochs 0,1,8,9 (N=3, E=4) inside; 4 (10), 5 (20), 6 (7) outside
    assert m.within_3sigma == pytest.approx(7.0 / 10.0)
    # epochs 8, 9 have dd = 0; epochs 0, 1 have dd = 2 (sigma 1)
    expected_nees = (4 * (9 / 4 + 16 / 4) + 2 * 4.0 + (100 + 400 + 49) / 4) / 10
    assert m.nees_pos == pytest.approx(expected_nees, rel=1e-6)
    assert m.n_epochs == 10


def test_evaluate_nav_t_start_excludes_alignment():
    t = np.arange(0.0, 10.0)
    dn = np.where(t < 3, 100.0, 1.0)
    nav = _nav(t, dn, np.zeros_like(t), np.zeros_like(t))
    m = evaluate_nav(nav, _truth(t), t_start_s=3.0)
    assert m.horizontal_rms_m == pytest.approx(1.0, abs=atol_m)
    assert m.n_epochs == 7
