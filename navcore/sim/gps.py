"""Simulated GPS: fixes at 1 Hz on whole UTC seconds with Gauss-Markov plus white position
errors, stored as representable in an NMEA log.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from navcore.ins import earth
from navcore.ins.units import DEG_TO_RAD, KNOT_TO_M_PER_S, RAD_TO_DEG, S_TO_NS
from navcore.sim.constants import (
    GEOID_SEPARATION_M,
    GPS_POS_CORRELATION_S,
    GPS_POS_GM_SIGMA_NED_M,
    GPS_POS_SIGMA_NED_M,
    GPS_POS_WHITE_SIGMA_NED_M,
    GPS_RATE_HZ,
    GPS_VEL_SIGMA_NED_M_PER_S,
    NMEA_ALT_DECIMALS,
    NMEA_COURSE_DEG_DECIMALS,
    NMEA_HDOP_DECIMALS,
    NMEA_LATLON_MINUTE_DECIMALS,
    NMEA_NO_FIX_HDOP,
    NMEA_SPEED_KNOT_DECIMALS,
)


if TYPE_CHECKING:
    from navcore.sim.trajectory import ReferenceTrajectory


def latlon_minute_units(angle_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split angles into sign, whole degrees and integer units of 1e-7 arc-minute.

    ``|angle| = deg + units / 1e7 / 60`` degrees after rounding to the nearest unit (the
    precision of ``ddmm.mmmmmmm`` NMEA fields).

    Returns
    -------
    negative : (M,) bool, deg : (M,) int64, units : (M,) int64 (0 <= units < 60e7)
    """
    a = np.asarray(angle_rad, dtype=np.float64) * RAD_TO_DEG
    scale = 60 * 10**NMEA_LATLON_MINUTE_DECIMALS
    total = np.rint(np.abs(a) * scale).astype(np.int64)
    return a < 0, total // scale, total % scale


def nmea_representable(lat, lon, h, speed, course, hdop, geoid_separation_m=GEOID_SEPARATION_M):
    """Round GPS values to what the NMEA log can carry.

    latitude / longitude: ``sign * (deg + round(minutes, 7) / 60)`` degrees, times
    ``DEG_TO_RAD``; altitude above MSL ``round(h - N, 3)`` and ``h = alt + N``;
    speed ``round(speed / kn, 3) * kn``; course ``round(deg, 2) mod 360`` in rad;
    HDOP ``round(hdop, 1)``.  NaN stays NaN.

    Parameters
    ----------
    lat, lon : (M,) rad; h : (M,) m; speed : (M,) m/s; course : (M,) rad; hdop : (M,)
    geoid_separation_m : float

    Returns
    -------
    lat, lon, h, alt_msl, speed, course, hdop : (M,) ndarrays
    """
    def ll(a):
        a = np.asarray(a, dtype=np.float64)
        out = np.full(a.shape, np.nan)
        ok = np.isfinite(a)
        neg, deg, units = latlon_minute_units(a[ok])
        minutes = units / 10.0**NMEA_LATLON_MINUTE_DECIMALS
        out[ok] = np.where(neg, -1.0, 1.0) * (deg + minutes / 60.0) * DEG_TO_RAD
        return out

    alt = np.round(np.asarray(h, dtype=np.float64) - geoid_separation_m, NMEA_ALT_DECIMALS)
    kn = np.round(np.asarray(speed, dtype=np.float64) / KNOT_TO_M_PER_S, NMEA_SPEED_KNOT_DECIMALS)
    cdeg = np.round(np.mod(np.asarray(course, dtype=np.float64) * RAD_TO_DEG, 360.0), NMEA_COURSE_DEG_DECIMALS)
    cdeg = np.where(cdeg >= 360.0, cdeg - 360.0, cdeg)
    return (ll(lat), ll(lon), alt + geoid_separation_m, alt, kn * KNOT_TO_M_PER_S,
            cdeg * DEG_TO_RAD, np.round(np.asarray(hdop, dtype=np.float64), NMEA_HDOP_DECIMALS))


def _gps(ref: ReferenceTrajectory, t0_ns: int, outages, rng: np.random.Generator) -> dict:
    dt_ns = int(round(ref.dt * S_TO_NS))
    t_end_ns = t0_ns + (ref.t_s.shape[0] - 1) * dt_ns
    first = -(-t0_ns // S_TO_NS) * S_TO_NS  # first whole second >= t0
    epochs_ns = np.arange(first, t_end_ns + 1, S_TO_NS, dtype=np.int64)
    idx = (epochs_ns - t0_ns) // dt_ns
    m = epochs_ns.shape[0]
    t_s = idx * ref.dt
    lat, lon, h, vel = ref.lat[idx], ref.lon[idx], ref.h[idx], ref.vel_n[idx]
    # position error: Gauss-Markov (discrete, exact for the 1 s step) + white, N E D metres
    phi = math.exp(-1.0 / (GPS_RATE_HZ * GPS_POS_CORRELATION_S))
    gm = np.empty((m, 3))
    drive = rng.standard_normal((m, 3))
    x = GPS_POS_GM_SIGMA_NED_M * drive[0]
    gm[0] = x
    q = GPS_POS_GM_SIGMA_NED_M * math.sqrt(1.0 - phi * phi)
    for k in range(1, m):
        x = phi * x + q * drive[k]
        gm[k] = x
    err = gm + GPS_POS_WHITE_SIGMA_NED_M * rng.standard_normal((m, 3))
    verr = GPS_VEL_SIGMA_NED_M_PER_S * rng.standard_normal((m, 3))
    # satellites: a slow random walk in [6, 12]; HDOP from the count plus a little noise
    sats = np.empty(m, dtype=np.int64)
    s = 9
    moves = rng.random(m)
    ups = rng.random(m)
    for k in range(m):
        if moves[k] < 0.02:
            s = min(12, s + 1) if ups[k] < 0.5 else max(6, s - 1)
        sats[k] = s
    hdop = 0.7 + 3.0 / sats + 0.02 * rng.standard_normal(m)
    lat_n = lat + err[:, 0] / (earth.meridian_radius(lat) + h)
    lon_n = lon + err[:, 1] / ((earth.transverse_radius(lat) + h) * np.cos(lat))
    h_n = h - err[:, 2]
    v_meas = vel + verr
    speed = np.hypot(v_meas[:, 0], v_meas[:, 1])
    course = np.mod(np.arctan2(v_meas[:, 1], v_meas[:, 0]), 2.0 * math.pi)
    fix = np.ones(m, dtype=np.int64)
    for s0, s1 in outages:
        fix[(t_s >= s0) & (t_s < s1)] = 0
    nofix = fix == 0
    for a in (lat_n, lon_n, h_n, speed, course, hdop):
        a[nofix] = np.nan
    v_meas[nofix] = np.nan
    sats[nofix] = 0
    lat_r, lon_r, h_r, alt_r, spd_r, crs_r, hdop_r = nmea_representable(lat_n, lon_n, h_n, speed, course, hdop)
    hdop_r[nofix] = NMEA_NO_FIX_HDOP
    sig_p = np.tile(GPS_POS_SIGMA_NED_M, (m, 1))
    sig_v = np.tile(GPS_VEL_SIGMA_NED_M_PER_S, (m, 1))
    sig_p[nofix] = np.nan
    sig_v[nofix] = np.nan
    return dict(gps_t_s=t_s, gps_lat=lat_r, gps_lon=lon_r, gps_h=h_r, gps_alt_msl=alt_r, gps_vel_n=v_meas,
                gps_speed=spd_r, gps_course=crs_r, gps_sigma_pos_ned_m=sig_p, gps_sigma_vel_ned_m_per_s=sig_v,
                gps_num_sats=sats, gps_hdop=hdop_r, gps_fix_quality=fix)


__all__ = [
    "nmea_representable",
]
