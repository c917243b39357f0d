"""WGS84 Earth model: constants, radii of curvature, normal gravity, Earth and transport
rates in NED, and geodetic / ECEF / local-NED conversions.

References
----------
.. [TR8350] NIMA TR8350.2, "Department of Defense World Geodetic System 1984", 3rd ed.,
   amendment 1, 2000: defining parameters (Table 3.1), derived constants (Tables 3.3, 3.4),
   normal gravity (eq. 4-1 Somigliana, eq. 4-3 height correction).
.. [Groves] P. D. Groves, "Principles of GNSS, Inertial, and Multisensor Integrated
   Navigation Systems", 2nd ed., Artech House, 2013: radii of curvature eq. 2.105-2.106,
   curvilinear <-> Cartesian position eq. 2.112, Earth rate and transport rate in NED and
   the NED/ECEF rotation (§2.4, §5.4).
.. [Bowring] B. R. Bowring, "Transformation from spatial to geographical coordinates",
   Survey Review 23(181), 1976, pp. 323-327.

All functions are ``numba.njit(cache=True)`` and written with numpy ufuncs, so the scalar
ones accept floats and arrays (broadcasting) alike; they can be called from other njit
kernels. Angles in radians, lengths in metres, heights ellipsoidal.
"""

import numpy as np
from numba import njit

from navcore.filters.linalg_small import mat_mul, mat_mul_t

# --- defining parameters [TR8350] Table 3.1 ---------------------------------------------
WGS84_A_M = 6378137.0
"""Semi-major axis a (m)."""
WGS84_F = 1.0 / 298.257223563
"""Flattening f (dimensionless)."""
WGS84_GM_M3_PER_S2 = 3.986004418e14
"""Earth's gravitational constant GM, atmosphere included (m^3/s^2)."""
OMEGA_IE_RAD_PER_S = 7.292115e-5
"""Earth's angular velocity omega_ie (rad/s), [TR8350] Table 3.1."""

# --- derived geometric constants [TR8350] Table 3.3 --------------------------------------
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
"""Semi-minor axis b = a (1 - f) (m) = 6356752.3142."""
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
"""First eccentricity squared e^2 = f (2 - f) = 6.69437999014e-3."""
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)
"""Second eccentricity squared e'^2 = e^2 / (1 - e^2) = 6.73949674228e-3."""

# --- normal gravity constants [TR8350] Table 3.4 -----------------------------------------
GAMMA_E_M_PER_S2 = 9.7803253359
"""Normal gravity at the equator gamma_e (m/s^2)."""
GAMMA_P_M_PER_S2 = 9.8321849378
"""Normal gravity at the poles gamma_p (m/s^2)."""
SOMIGLIANA_K = (WGS84_B_M * GAMMA_P_M_PER_S2) / (WGS84_A_M * GAMMA_E_M_PER_S2) - 1.0
"""Somigliana constant k = b gamma_p / (a gamma_e) - 1 = 0.00193185265241."""
GRAVITY_M = OMEGA_IE_RAD_PER_S**2 * WGS84_A_M**2 * WGS84_B_M / WGS84_GM_M3_PER_S2
"""m = omega^2 a^2 b / GM = 0.00344978650684 (dimensionless)."""


@njit(cache=True)
def meridian_radius(lat):
    """Meridian radius of curvature R_N (north-south), [Groves] eq. 2.105.

    ``R_N = a (1 - e^2) / (1 - e^2 sin^2 lat)^(3/2)``

    Parameters
    ----------
    lat : float or ndarray
        Geodetic latitude (rad).

    Returns
    -------
    float or ndarray
        R_N (m), same shape as ``lat``.
    """
    s = np.sin(lat)
    return radii_from(s * s)[0]


@njit(cache=True)
def transverse_radius(lat):
    """Transverse (prime-vertical) radius of curvature R_E (east-west), [Groves] eq. 2.106.

    ``R_E = a / sqrt(1 - e^2 sin^2 lat)``

    Parameters
    ----------
    lat : float or ndarray
        Geodetic latitude (rad).

    Returns
    -------
    float or ndarray
        R_E (m), same shape as ``lat``.
    """
    s = np.sin(lat)
    return radii_from(s * s)[1]


@njit(cache=True)
def radii_from(s2):
    """Radii of curvature from ``s2 = sin^2 lat`` (float or ndarray), [Groves] eq.
    2.105-2.106: ``(R_N, R_E, w)`` with ``w = sqrt(1 - e^2 sin^2 lat)``, ``R_E = a / w``,
    ``R_N = a (1 - e^2) / w^3`` (m, m, dimensionless)."""
    w2 = 1.0 - WGS84_E2 * s2
    w = np.sqrt(w2)
    re = WGS84_A_M / w
    return re * (1.0 - WGS84_E2) / w2, re, w


@njit(cache=True)
def normal_gravity(lat, h):
    """WGS84 normal gravity magnitude at geodetic latitude and ellipsoidal height.

    Somigliana's closed formula on the ellipsoid, [TR8350] eq. 4-1,
    ``gamma = gamma_e (1 + k sin^2 lat) / sqrt(1 - e^2 sin^2 lat)``,
    with the second-order height correction of [TR8350] eq. 4-3,
    ``gamma_h = gamma [1 - 2/a (1 + f + m - 2 f sin^2 lat) h + 3 h^2 / a^2]``.

    Parameters
    ----------
    lat : float or ndarray
        Geodetic latitude (rad).
    h : float or ndarray
        Ellipsoidal height (m); valid for the near-Earth range (|h| up to ~20 km).

    Returns
    -------
    float or ndarray
        Normal gravity (m/s^2), positive (pointing down along the ellipsoid normal).
    """
    s = np.sin(lat)
    s2 = s * s
    return normal_gravity_from(s2, radii_from(s2)[2], h)


@njit(cache=True)
def normal_gravity_from(s2, w, h):
    """:func:`normal_gravity` from ``s2 = sin^2 lat`` and ``w = sqrt(1 - e^2 sin^2 lat)``
    (the same formulas, [TR8350] eq. 4-1 and 4-3, for kernels that already have them)."""
    g0 = GAMMA_E_M_PER_S2 * (1.0 + SOMIGLIANA_K * s2) / w
    return g0 * (
        1.0
        - 2.0 / WGS84_A_M * (1.0 + WGS84_F + GRAVITY_M - 2.0 * WGS84_F * s2) * h
        + 3.0 * h * h / (WGS84_A_M * WGS84_A_M)
    )


@njit(cache=True)
def earth_terms(lat, h):
    """The latitude-dependent terms of one mechanization point, with one ``sin``, one
    ``cos`` and one ``sqrt``: ``(sin lat, cos lat, R_N, R_E, gamma(lat, h))``.

    ``R_E = a / w``, ``R_N = a (1 - e^2) / w^3`` with ``w = sqrt(1 - e^2 sin^2 lat)``
    ([Groves] eq. 2.105-2.106) and the normal gravity of :func:`normal_gravity_from`;
    equal to :func:`meridian_radius`, :func:`transverse_radius` and
    :func:`normal_gravity` to rounding.

    Parameters
    ----------
    lat : float
        Geodetic latitude (rad).
    h : float
        Ellipsoidal height (m).

    Returns
    -------
    tuple of float
        ``(s, c, rn_m, re_m, g_m_per_s2)``.
    """
    s = np.sin(lat)
    c = np.cos(lat)
    s2 = s * s
    rn, re, w = radii_from(s2)
    return s, c, rn, re, normal_gravity_from(s2, w, h)


@njit(cache=True)
def gravity_n(lat, h):
    """Normal gravity vector in NED, ``g_n = [0, 0, gamma(lat, h)]``.

    The small north component of normal gravity above the ellipsoid (order 1e-6 g per km
    of height) is neglected.

    Parameters
    ----------
    lat : float
        Geodetic latitude (rad).
    h : float
        Ellipsoidal height (m).

    Returns
    -------
    ndarray, shape (3,)
        Gravity (m/s^2) in NED (down positive).
    """
    g = np.zeros(3)
    g[2] = normal_gravity(lat, h)
    return g


@njit(cache=True)
def omega_ie_n_into(lat, out):
    """:func:`omega_ie_n` written into ``out`` (shape (3,)); allocation-free for kernels."""
    out[0], out[1], out[2] = omega_ie_n_from(np.sin(lat), np.cos(lat))


@njit(cache=True)
def omega_ie_n_from(s, c):
    """:func:`omega_ie_n` from ``s = sin lat``, ``c = cos lat``, as a tuple (N, E, D)."""
    return OMEGA_IE_RAD_PER_S * c, 0.0, -OMEGA_IE_RAD_PER_S * s


@njit(cache=True)
def omega_ie_n(lat):
    """Earth rotation rate resolved in NED ([Groves] §5.4).

    ``omega_ie_n = omega_ie [cos lat, 0, -sin lat]``

    Parameters
    ----------
    lat : float
        Geodetic latitude (rad).

    Returns
    -------
    ndarray, shape (3,)
        Angular rate (rad/s).
    """
    w = np.empty(3)
    omega_ie_n_into(lat, w)
    return w


@njit(cache=True)
def omega_en_n_into(lat, h, v_n, out):
    """:func:`omega_en_n` written into ``out`` (shape (3,)); allocation-free for kernels."""
    out[0], out[1], out[2] = omega_en_n_from(np.tan(lat), meridian_radius(lat), transverse_radius(lat),
                                             h, v_n[0], v_n[1])


@njit(cache=True)
def omega_en_n_from(tan_lat, rn, re, h, v_north, v_east):
    """:func:`omega_en_n` from ``tan lat``, the radii ``R_N``, ``R_E`` (m) and the north
    and east velocity (m/s), as a tuple (N, E, D)."""
    re_h = re + h
    return v_east / re_h, -v_north / (rn + h), -v_east * tan_lat / re_h


@njit(cache=True)
def omega_en_n(lat, h, v_n):
    """Transport rate (rotation of NED with respect to ECEF) in NED ([Groves] §5.4).

    ``omega_en_n = [v_E / (R_E + h), -v_N / (R_N + h), -v_E tan(lat) / (R_E + h)]``

    Parameters
    ----------
    lat : float
        Geodetic latitude (rad).
    h : float
        Ellipsoidal height (m).
    v_n : ndarray, shape (3,)
        Velocity with respect to the Earth in NED (m/s).

    Returns
    -------
    ndarray, shape (3,)
        Angular rate (rad/s).
    """
    w = np.empty(3)
    omega_en_n_into(lat, h, v_n, w)
    return w


@njit(cache=True)
def dcm_en(lat, lon):
    """Rotation from NED to ECEF, ``C_en`` ([Groves] §2.4; transpose of ``C_ne``).

    Columns are the north, east and down unit vectors expressed in ECEF.

    Parameters
    ----------
    lat, lon : float
        Geodetic latitude and longitude (rad).

    Returns
    -------
    ndarray, shape (3, 3)
        ``C_en`` with ``r_e = C_en @ r_n``.
    """
    sl = np.sin(lat)
    cl = np.cos(lat)
    so = np.sin(lon)
    co = np.cos(lon)
    C = np.empty((3, 3))
    C[0, 0] = -sl * co
    C[1, 0] = -sl * so
    C[2, 0] = cl
    C[0, 1] = -so
    C[1, 1] = co
    C[2, 1] = 0.0
    C[0, 2] = -cl * co
    C[1, 2] = -cl * so
    C[2, 2] = -sl
    return C


@njit(cache=True)
def lla_to_ecef(lat, lon, h):
    """Geodetic latitude, longitude, height to ECEF position, [Groves] eq. 2.112.

    ``x = (R_E + h) cos lat cos lon``, ``y = (R_E + h) cos lat sin lon``,
    ``z = ((1 - e^2) R_E + h) sin lat``.

    Parameters
    ----------
    lat, lon : float or ndarray
        Geodetic latitude and longitude (rad); arrays broadcast together.
    h : float or ndarray
        Ellipsoidal height (m).

    Returns
    -------
    ndarray, shape (..., 3)
        ECEF position (m); ``(3,)`` for scalar inputs, ``(N, 3)`` for ``(N,)`` inputs.
    """
    re = transverse_radius(lat)
    cl = np.cos(lat)
    x = np.asarray((re + h) * cl * np.cos(lon))
    y = np.asarray((re + h) * cl * np.sin(lon))
    z = np.asarray(((1.0 - WGS84_E2) * re + h) * np.sin(lat))
    out = np.empty(x.shape + (3,))
    flat = out.reshape((x.size, 3))
    flat[:, 0] = x.ravel()
    flat[:, 1] = y.ravel()
    flat[:, 2] = z.ravel()
    return out


@njit(cache=True)
def _ecef_to_lla_xyz(x, y, z):
    # Bowring's iteration on the parametric latitude [Bowring]: each pass gains about
    # three orders of magnitude; four passes reach < 1e-9 m for |h| < 1e4 km.
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    beta = np.arctan2(z, (1.0 - WGS84_F) * p)
    lat = beta
    for _ in range(4):
        sb = np.sin(beta)
        cb = np.cos(beta)
        lat = np.arctan2(
            z + WGS84_EP2 * WGS84_B_M * sb * sb * sb,
            p - WGS84_E2 * WGS84_A_M * cb * cb * cb,
        )
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
    sl = np.sin(lat)
    # height formula valid at the poles as well as the equator
    h = p * np.cos(lat) + z * sl - WGS84_A_M * np.sqrt(1.0 - WGS84_E2 * sl * sl)
    return lat, lon, h


@njit(cache=True)
def ecef_to_lla(r_e):
    """ECEF position to geodetic latitude, longitude and ellipsoidal height.

    Bowring's iterative method [Bowring] (4 iterations) with the pole-safe height
    ``h = p cos lat + z sin lat - a sqrt(1 - e^2 sin^2 lat)``.

    Parameters
    ----------
    r_e : ndarray, shape (3,) or (N, 3)
        ECEF position (m).

    Returns
    -------
    lat, lon, h : float or ndarray, shape () or (N,)
        Latitude and longitude (rad), height (m).
    """
    return _ecef_to_lla_xyz(r_e[..., 0], r_e[..., 1], r_e[..., 2])


@njit(cache=True)
def lla_to_ned(lat, lon, h, lat0, lon0, h0):
    """Geodetic positions to the local NED tangent plane at a reference point.

    ``r_n = C_en(lat0, lon0)^T (r_e(lat, lon, h) - r_e(lat0, lon0, h0))`` (exact, not a
    flat-earth approximation).

    Parameters
    ----------
    lat, lon, h : ndarray, shape (N,)
        Geodetic positions (rad, rad, m).
    lat0, lon0, h0 : float
        Reference point (origin of the tangent plane).

    Returns
    -------
    ndarray, shape (N, 3)
        North, east, down offsets (m).
    """
    lat_a = np.asarray(lat).ravel()
    lon_a = np.asarray(lon).ravel()
    h_a = np.asarray(h).ravel()
    d = lla_to_ecef(lat_a, lon_a, h_a) - lla_to_ecef(lat0, lon0, h0)
    # d C_ne^T = d C_en (rows are the ECEF offsets)
    return mat_mul(d, dcm_en(lat0, lon0))


@njit(cache=True)
def ned_to_lla(ned, lat0, lon0, h0):
    """Local NED tangent-plane offsets at a reference point to geodetic positions.

    Inverse of :func:`lla_to_ned`: ``r_e = r_e0 + C_en(lat0, lon0) r_n`` then
    :func:`ecef_to_lla`.

    Parameters
    ----------
    ned : ndarray, shape (N, 3)
        North, east, down offsets (m).
    lat0, lon0, h0 : float
        Reference point.

    Returns
    -------
    lat, lon, h : ndarray, shape (N,)
        Geodetic positions (rad, rad, m).
    """
    C = dcm_en(lat0, lon0)
    r = mat_mul_t(np.ascontiguousarray(ned), C) + lla_to_ecef(lat0, lon0, h0)
    return ecef_to_lla(r)
