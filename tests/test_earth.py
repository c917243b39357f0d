"""WGS84 earth model against published values (NIMA TR8350.2) and pymap3d as an oracle."""

import numpy as np
import pymap3d
import pytest

from navcore.ins import earth

ATOL_GRAVITY_M_PER_S2 = 1e-9
ATOL_RADIUS_M = 1e-3
ATOL_POSITION_M = 1e-6  # geodetic conversions: micrometre agreement with pymap3d
ATOL_HEIGHT_M = 1e-6

rng = np.random.default_rng(20240502)


def test_defining_and_derived_constants():
    # TR8350.2 Tables 3.1, 3.3, 3.4
    assert earth.WGS84_A_M == 6378137.0
    assert earth.WGS84_F == pytest.approx(1.0 / 298.257223563, rel=1e-15)
    assert earth.WGS84_B_M == pytest.approx(6356752.3142, abs=1e-4)
    assert earth.WGS84_E2 == pytest.approx(6.69437999014e-3, abs=1e-14)
    assert earth.WGS84_EP2 == pytest.approx(6.73949674228e-3, abs=1e-14)
    assert earth.OMEGA_IE_RAD_PER_S == 7.292115e-5
    assert earth.SOMIGLIANA_K == pytest.approx(0.00193185265241, abs=1e-11)
    assert earth.GRAVITY_M == pytest.approx(0.00344978650684, abs=1e-13)


def test_normal_gravity_equator_and_pole():
    assert earth.normal_gravity(0.0, 0.0) == pytest.approx(9.7803253359, abs=ATOL_GRAVITY_M_PER_S2)
    assert earth.normal_gravity(np.pi / 2, 0.0) == pytest.approx(
        9.8321849378, abs=ATOL_GRAVITY_M_PER_S2
    )
    assert earth.normal_gravity(-np.pi / 2, 0.0) == pytest.approx(
        9.8321849378, abs=ATOL_GRAVITY_M_PER_S2
    )


def test_normal_gravity_mid_latitude_and_height():
    # Somigliana at 45 deg, written out independently from the TR8350.2 constants
    s2 = 0.5
    g45 = 9.7803253359 * (1 + 0.00193185265241 * s2) / np.sqrt(1 - 6.69437999014e-3 * s2)
    assert earth.normal_gravity(np.pi / 4, 0.0) == pytest.approx(g45, abs=1e-9)
    # free-air gradient ~ -3.086e-6 s^-2 (TR8350.2 eq. 4-3 first-order term at 45 deg)
    dg = earth.normal_gravity(np.pi / 4, 1000.0) - earth.normal_gravity(np.pi / 4, 0.0)
    assert dg == pytest.approx(-3.0862e-3, abs=2e-6)
    # arrays broadcast
    lat = np.array([0.0, np.pi / 4, np.pi / 2])
    g = earth.normal_gravity(lat, np.zeros(3))
    assert g.shape == (3,)
    assert g[0] == pytest.approx(9.7803253359, abs=ATOL_GRAVITY_M_PER_S2)
    gv = earth.gravity_n(np.pi / 4, 0.0)
    np.testing.assert_allclose(gv, [0.0, 0.0, g45], atol=1e-9)


def test_radii_of_curvature():
    a, b = 6378137.0, 6356752.314245
    # equator: R_N = b^2/a, R_E = a; pole: R_N = R_E = a^2/b
    assert earth.meridian_radius(0.0) == pytest.approx(b * b / a, abs=ATOL_RADIUS_M)
    assert earth.meridian_radius(0.0) == pytest.approx(6335439.327, abs=ATOL_RADIUS_M)
    assert earth.transverse_radius(0.0) == pytest.approx(a, abs=ATOL_RADIUS_M)
    assert earth.meridian_radius(np.pi / 2) == pytest.approx(a * a / b, abs=ATOL_RADIUS_M)
    assert earth.transverse_radius(np.pi / 2) == pytest.approx(a * a / b, abs=ATOL_RADIUS_M)
    assert earth.meridian_radius(np.pi / 2) == pytest.approx(6399593.626, abs=ATOL_RADIUS_M)
    # 45 deg: R_E = a / sqrt(1 - e2/2), R_N = R_E^3 (1 - e2) / a^2
    re45 = a / np.sqrt(1 - 6.69437999014e-3 / 2)
    assert earth.transverse_radius(np.pi / 4) == pytest.approx(re45, abs=ATOL_RADIUS_M)
    assert earth.transverse_radius(np.pi / 4) == pytest.approx(6388838.290, abs=ATOL_RADIUS_M)
    assert earth.meridian_radius(np.pi / 4) == pytest.approx(6367381.816, abs=ATOL_RADIUS_M)


def test_earth_rate_and_transport_rate():
    lat = np.deg2rad(48.0)
    w = earth.omega_ie_n(lat)
    np.testing.assert_allclose(
        w, 7.292115e-5 * np.array([np.cos(lat), 0.0, -np.sin(lat)]), atol=1e-18
    )
    # transport rate of a vehicle driving east on a parallel: its rotation about the
    # Earth's axis is v_E / ((R_E + h) cos lat), resolved in NED
    h, v_e = 250.0, 20.0
    we = earth.omega_en_n(lat, h, np.array([0.0, v_e, 0.0]))
    rate = v_e / ((earth.transverse_radius(lat) + h) * np.cos(lat))
    np.testing.assert_allclose(we, rate * np.array([np.cos(lat), 0.0, -np.sin(lat)]), atol=1e-17)
    # driving north: rotation about the local west axis, i.e. -east, by v_N / (R_N + h)
    wn = earth.omega_en_n(lat, h, np.array([15.0, 0.0, 3.0]))
    np.testing.assert_allclose(
        wn, [0.0, -15.0 / (earth.meridian_radius(lat) + h), 0.0], atol=1e-18
    )


def _random_lla(n):
    lat = rng.uniform(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, n)
    lon = rng.uniform(-np.pi, np.pi, n)
    h = rng.uniform(-500.0, 20000.0, n)
    return lat, lon, h


def test_lla_to_ecef_against_pymap3d():
    lat, lon, h = _random_lla(200)
    r = earth.lla_to_ecef(lat, lon, h)
    assert r.shape == (200, 3)
    ref = np.column_stack(pymap3d.geodetic2ecef(lat, lon, h, deg=False))
    np.testing.assert_allclose(r, ref, rtol=0, atol=ATOL_POSITION_M)
    r1 = earth.lla_to_ecef(lat[0], lon[0], h[0])
    assert r1.shape == (3,)
    np.testing.assert_allclose(r1, ref[0], rtol=0, atol=ATOL_POSITION_M)


def test_ecef_to_lla_round_trip_and_pymap3d():
    lat, lon, h = _random_lla(200)
    # include the exact poles and the equator
    lat = np.concatenate([lat, [np.pi / 2, -np.pi / 2, 0.0]])
    lon = np.concatenate([lon, [0.3, -1.0, 2.0]])
    h = np.concatenate([h, [10.0, -20.0, 0.0]])
    r = earth.lla_to_ecef(lat, lon, h)
    lat2, lon2, h2 = earth.ecef_to_lla(r)
    R = earth.WGS84_A_M
    np.testing.assert_allclose((lat2 - lat) * R, 0.0, atol=ATOL_POSITION_M)
    np.testing.assert_allclose(h2, h, atol=ATOL_HEIGHT_M)
    not_pole = np.abs(lat) < np.pi / 2 - 1e-6
    dlon = np.angle(np.exp(1j * (lon2 - lon)))[not_pole]
    np.testing.assert_allclose(dlon * R * np.cos(lat[not_pole]), 0.0, atol=ATOL_POSITION_M)
    rlat, rlon, rh = pymap3d.ecef2geodetic(r[:-3, 0], r[:-3, 1], r[:-3, 2], deg=False)
    np.testing.assert_allclose((lat2[:-3] - rlat) * R, 0.0, atol=1e-4)
    np.testing.assert_allclose(h2[:-3], rh, atol=1e-4)
    la, lo, hh = earth.ecef_to_lla(r[0])
    assert float(la) == pytest.approx(lat[0], abs=1e-12)


def test_lla_to_ned_against_pymap3d_and_inverse():
    lat0, lon0, h0 = np.deg2rad(45.5), np.deg2rad(-73.6), 50.0
    n = 100
    # points within ~20 km of the reference
    lat = lat0 + rng.uniform(-2e-3, 2e-3, n)
    lon = lon0 + rng.uniform(-3e-3, 3e-3, n)
    h = h0 + rng.uniform(-100.0, 300.0, n)
    ned = earth.lla_to_ned(lat, lon, h, lat0, lon0, h0)
    assert ned.shape == (n, 3)
    ref = np.column_stack(pymap3d.geodetic2ned(lat, lon, h, lat0, lon0, h0, deg=False))
    np.testing.assert_allclose(ned, ref, rtol=0, atol=ATOL_POSITION_M)
    lat2, lon2, h2 = earth.ned_to_lla(ned, lat0, lon0, h0)
    np.testing.assert_allclose((lat2 - lat) * earth.WGS84_A_M, 0.0, atol=ATOL_POSITION_M)
    np.testing.assert_allclose((lon2 - lon) * earth.WGS84_A_M, 0.0, atol=ATOL_POSITION_M)
    np.testing.assert_allclose(h2, h, atol=ATOL_HEIGHT_M)
    # a point straight "up" 100 m is -100 m down
    up = earth.lla_to_ned(np.array([lat0]), np.array([lon0]), np.array([h0 + 100.0]), lat0, lon0, h0)
    np.testing.assert_allclose(up[0], [0.0, 0.0, -100.0], atol=1e-7)


def test_dcm_en_orthonormal_and_down_is_minus_normal():
    lat, lon = 0.7, -2.1
    C = earth.dcm_en(lat, lon)
    np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(C) == pytest.approx(1.0, abs=1e-15)
    # moving along "down" by 1 m lowers the height by 1 m
    r0 = earth.lla_to_ecef(lat, lon, 100.0)
    _, _, h = earth.ecef_to_lla(r0 + C[:, 2])
    assert float(h) == pytest.approx(99.0, abs=1e-9)
