"""Simulator: reference trajectories (scenarios), exact IMU increments, GPS fixes and truth.

One generator, many scenarios
-----------------------------
A scenario is a list of motion segments (:class:`Segment`: rest, accelerate, cruise, turn,
hill, rotate on a rate table, hold an orientation).  Segments drive five smooth
*channels* of time:

``speed``   along-track speed ``V`` (m/s); the body velocity is ``[V, 0, 0]`` (a land
            vehicle: no sideslip, no vertical body velocity).
``roll``, ``pitch``, ``yaw``
            Euler ZYX angles (rad) of the body with respect to the table frame ``t``
            (for a vehicle ``t`` is NED).  Road grade sets the pitch
            (``pitch = atan(grade)``); a vehicle also leans out of turns,
            ``roll += -LEAN_RAD_PER_M_PER_S2 * V * yaw_rate``.
``table``   rate-table angle ``alpha`` (rad) about the local down axis:
            ``C_nb = Rz(alpha) @ C(roll, pitch, yaw)``.

Each channel is its initial value plus a sum of *smooth steps* of the value itself
("level" steps) or of its rate ("rate" steps).  A step of size ``D`` over ``[t_a, t_a+T]``
uses the raised-cosine shape (``tau = (t - t_a) / T``)

.. math::  S(\\tau) = D\\,(\\tau - \\sin(2\\pi\\tau) / (2\\pi)),

whose derivative ``D/T (1 - cos 2 pi tau)`` and second derivative are continuous and zero at
both ends: speed profiles are jerk-limited, yaw-rate and table-rate profiles have continuous
angular acceleration.  Rate steps integrate in closed form,
``int S = D T (tau^2/2 + (cos 2 pi tau - 1)/(4 pi^2))``.  All segment and ramp boundaries
fall on IMU sample times, so the quadrature below never straddles a kink.

Exact increments
----------------
From the channels at time ``t`` (closed form) the body rate with respect to NED follows
from the Euler rates (Groves 2013, eq. 2.56, written here for ``C_nb``):

.. math::  \\omega_{nb}^b = [\\dot\\phi - \\dot\\psi \\sin\\theta,\\;
    \\dot\\theta\\cos\\phi + \\dot\\psi \\sin\\phi\\cos\\theta,\\;
    -\\dot\\theta\\sin\\phi + \\dot\\psi\\cos\\phi\\cos\\theta]
    + \\dot\\alpha\\, C_{bn} e_D,

``v^n = V C_nb e_x`` and ``dv^n/dt = C_nb [dV/dt, V w_z, -V w_y]`` (``w = omega_nb^b``,
from ``dC_nb/dt = C_nb [w x]``). An IMU mounted at ``r`` from the vehicle's reference point
(``imu_from_point_m``: a car's rear axle centre, where it does not slip sideways) moves at
``v^n = C_nb (V e_x + w x r)``, ``dv^n/dt = C_nb (dV/dt e_x + dw/dt x r + w x v^b)``, the
angular acceleration by a central difference of the exact rates.  The sensed quantities are (Groves 2013, eq. 5.54 and
§5.4)

.. math::  \\omega_{ib}^b = \\omega_{nb}^b + C_{bn}(\\omega_{ie}^n + \\omega_{en}^n), \\qquad
    f^b = C_{bn}(\\dot v^n + (2\\omega_{ie}^n + \\omega_{en}^n) \\times v^n - g^n),

with WGS84 Earth rate, transport rate and normal gravity from :mod:`navcore.ins.earth`.  Each
IMU interval is split into 4 sub-steps with 4 Gauss-Legendre nodes each (16 evaluations,
degree-7 exact per sub-step), and ``dtheta_k = int omega_ib^b dt``,
``dv_k = int f^b dt`` are the raw body-frame integrals (coning and sculling are left to the
mechanization).  Position is integrated with the same nodes from
``dlat/dt = v_N / (R_N + h)``, ``dlon/dt = v_E / ((R_E + h) cos lat)``,
``dh/dt = -v_D`` (written through :func:`navcore.ins.earth.omega_en_n`); inside an interval
the radii use a first-order position prediction, whose error (below 1e-12 relative)
is far beneath any figure the tests check.

IMU errors, GPS
---------------
Measured increments = true increments + engine vibration (a sensor-level disturbance
while the vehicle rests with the engine on) passed through
:func:`navcore.imu.model.apply_imu_errors`, then (when LSBs are given) int16 quantization
with residual carry (:func:`navcore.imu.model.quantize`): ``dtheta_meas = counts * lsb``.

GPS at 1 Hz on whole UTC seconds: position error = first-order Gauss-Markov (60 s) plus
white noise, per axis N, E, D, totalling 1.5 m horizontal per axis and 3 m vertical
(:data:`GPS_POS_SIGMA_NED_M`); velocity white 0.05 m/s per axis.  No fix inside an
outage ``start <= t < end``.  GPS values are stored *as representable in the NMEA log*
(:func:`nmea_representable`): latitude/longitude rounded to 1e-7 arc-minute, altitude above
MSL to 1 mm (``h = alt + GEOID_SEPARATION_M``), speed to 0.001 knot, course to 0.01 deg,
HDOP to 0.1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navcore.imu.model import apply_imu_errors, quantize
from navcore.imu.profiles import get_profile
from navcore.engine.nav_types import GpsData, ImuData
from navcore.ins.units import S_TO_NS
from navcore.sim.constants import (
    DEFAULT_T0_NS,
    GEOID_SEPARATION_M,
    VIBRATION_ACCEL_M_PER_S2,
    VIBRATION_FREQ_RANGE_HZ,
    VIBRATION_GYRO_RAD_PER_S,
)
from navcore.sim.gps import _gps
from navcore.sim.scenarios import default_outages, scenario_segments
from navcore.sim.trajectory import InitialState, reference_trajectory


@dataclass(frozen=True)
class SimResult:
    """Everything a simulation produced.  Arrays are time-first, SI units, radians.

    IMU (N samples, sample ``k`` covers ``(t_s[k] - dt, t_s[k]]``)
        ``t_s`` (N,) end times (s from ``t0_ns``); ``dtheta_true``, ``dv_true`` (N, 3) exact
        increments; ``dtheta_vibration``, ``dv_vibration`` (N, 3) engine vibration;
        ``dtheta_meas``, ``dv_meas`` (N, 3) measured (``counts * lsb`` when quantized);
        ``counts_gyro``, ``counts_accel`` (N, 3) int16 and ``gyro_saturated``,
        ``accel_saturated`` (N,) bool, or ``None`` without LSBs; ``gyro_lsb_rad``,
        ``accel_lsb_m_per_s`` (3,) or ``None``.
    Truth (N+1 rows, row 0 at ``t = 0``)
        ``truth_t_s``, ``truth_lat``, ``truth_lon`` (rad), ``truth_h`` (m, ellipsoidal),
        ``truth_vel_n`` (N+1, 3), ``truth_q_nb`` (N+1, 4), ``truth_roll``, ``truth_pitch``,
        ``truth_yaw`` (rad), ``truth_speed`` (m/s).
    GPS (M epochs at whole UTC seconds; values as representable in NMEA, see
        :func:`nmea_representable`; NaN and ``fix_quality = 0`` inside outages)
        ``gps_t_s``, ``gps_lat``, ``gps_lon`` (rad), ``gps_h`` (m, ellipsoidal = MSL
        altitude + ``geoid_separation_m``), ``gps_alt_msl`` (m), ``gps_vel_n`` (M, 3) the
        receiver's NED velocity before NMEA rounding (not all of it reaches the log),
        ``gps_speed`` (m/s, horizontal, rounded to 0.001 kn), ``gps_course`` (rad from true
        north in [0, 2 pi), rounded to 0.01 deg), ``gps_sigma_pos_ned_m``,
        ``gps_sigma_vel_ned_m_per_s`` (M, 3), ``gps_num_sats`` (M,) int (0 without fix), ``gps_hdop`` (M,) (99.99 without fix),
        ``gps_fix_quality`` (M,) int (1 = GPS fix, 0 = none).
    """

    scenario: str
    seed: int
    imu_profile: str
    t0_ns: int
    rate_hz: float
    dt: float
    t_s: np.ndarray
    dtheta_true: np.ndarray
    dv_true: np.ndarray
    dtheta_vibration: np.ndarray
    dv_vibration: np.ndarray
    dtheta_meas: np.ndarray
    dv_meas: np.ndarray
    counts_gyro: np.ndarray | None
    counts_accel: np.ndarray | None
    gyro_saturated: np.ndarray | None
    accel_saturated: np.ndarray | None
    gyro_lsb_rad: np.ndarray | None
    accel_lsb_m_per_s: np.ndarray | None
    truth_t_s: np.ndarray
    truth_lat: np.ndarray
    truth_lon: np.ndarray
    truth_h: np.ndarray
    truth_vel_n: np.ndarray
    truth_q_nb: np.ndarray
    truth_roll: np.ndarray
    truth_pitch: np.ndarray
    truth_yaw: np.ndarray
    truth_speed: np.ndarray
    gps_t_s: np.ndarray
    gps_lat: np.ndarray
    gps_lon: np.ndarray
    gps_h: np.ndarray
    gps_alt_msl: np.ndarray
    gps_vel_n: np.ndarray
    gps_speed: np.ndarray
    gps_course: np.ndarray
    gps_sigma_pos_ned_m: np.ndarray
    gps_sigma_vel_ned_m_per_s: np.ndarray
    gps_num_sats: np.ndarray
    gps_hdop: np.ndarray
    gps_fix_quality: np.ndarray
    geoid_separation_m: float
    outages: tuple
    schedule: tuple
    engine_intervals: tuple
    initial: InitialState

    @property
    def n_samples(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.truth_t_s[-1])

    @property
    def distance_m(self) -> float:
        """Path length (m): trapezoid of the along-track speed over the samples."""
        v = self.truth_speed
        return float(0.5 * self.dt * np.sum(v[1:] + v[:-1]))

    def imu_data(self) -> ImuData:
        """Measured increments as :class:`navcore.engine.nav_types.ImuData`."""
        return ImuData(t_s=self.t_s.copy(), dtheta_b=self.dtheta_meas.copy(), dv_b=self.dv_meas.copy(),
                       dt_s=np.full(self.n_samples, self.dt))

    def gps_data(self) -> GpsData:
        """The epochs with a fix as :class:`navcore.engine.nav_types.GpsData`; the velocity is
        the one NMEA carries: north/east from speed and course, down unknown (NaN)."""
        m = self.gps_fix_quality > 0
        vel = np.column_stack([self.gps_speed * np.cos(self.gps_course),
                               self.gps_speed * np.sin(self.gps_course),
                               np.full(self.gps_speed.shape, np.nan)])[m]
        return GpsData(t_s=self.gps_t_s[m], lat_rad=self.gps_lat[m], lon_rad=self.gps_lon[m],
                       height_m=self.gps_h[m], vel_n=vel,
                       sigma_pos_ned_m=self.gps_sigma_pos_ned_m[m],
                       sigma_vel_ned_m_per_s=self.gps_sigma_vel_ned_m_per_s[m])


def _vibration(t_s: np.ndarray, dt: float, intervals, rng: np.random.Generator):
    """Exact increments of two sinusoids per axis (firing frequency and its 2nd harmonic)
    inside each engine-on rest interval, tapered over 0.5 s at both ends."""
    n = t_s.shape[0] - 1
    dth = np.zeros((n, 3))
    dvv = np.zeros((n, 3))
    t_a, t_b = t_s[:-1], t_s[1:]
    mid = 0.5 * (t_a + t_b)
    for s0, s1 in intervals:
        f1 = rng.uniform(*VIBRATION_FREQ_RANGE_HZ)
        phases = rng.uniform(0.0, 2.0 * math.pi, size=(2, 2, 3))  # harmonic, sensor, axis
        sel = (mid > s0) & (mid < s1)
        if not np.any(sel):
            continue
        taper = np.clip(np.minimum(mid[sel] - s0, s1 - mid[sel]) / 0.5, 0.0, 1.0)
        env = 0.5 * (1.0 - np.cos(math.pi * taper))
        for hi, (f, scale) in enumerate(((f1, 1.0), (2.0 * f1, 0.5))):
            w = 2.0 * math.pi * f
            for si, (amp, out) in enumerate(((VIBRATION_GYRO_RAD_PER_S, dth), (VIBRATION_ACCEL_M_PER_S2, dvv))):
                ph = phases[hi, si]
                # int_{t_a}^{t_b} A sin(w t + ph) dt
                inc = (np.cos(w * t_a[sel, None] + ph) - np.cos(w * t_b[sel, None] + ph)) / w
                out[sel] += scale * amp * inc * env[:, None]
    return dth, dvv


# ---------------------------------------------------------------------------------------
# the simulator
# ---------------------------------------------------------------------------------------
def simulate(
    scenario: str = "paper-drive",
    duration_s: float | None = None,
    seed: int = 0,
    imu_profile: str = "table2",
    outages: list[tuple[float, float]] | None = None,
    t0_ns: int | None = None,
    rate_hz: float = 64,
    *,
    gyro_lsb_rad: np.ndarray | None = None,
    accel_lsb_m_per_s: np.ndarray | None = None,
    imu_from_point_m=None,
) -> SimResult:
    """Simulate a scenario: truth, exact and measured IMU increments, GPS.

    Parameters
    ----------
    scenario : str
        One of :data:`SCENARIOS`.
    duration_s : float, optional
        Duration for all but ``paper-drive`` (default :data:`DEFAULT_DURATION_S`).
    seed : int
        Seed of ``numpy.random.default_rng``; the same seed gives identical arrays.
    imu_profile : str
        :func:`navcore.imu.profiles.get_profile` name (``"table2"``, ``"datasheet"``).
    outages : list of (start_s, end_s), optional
        GPS outages, no fix for ``start <= t < end``; default :func:`default_outages`
        (``[]`` for none).
    t0_ns : int, optional
        UTC time (ns) of ``t = 0`` (default :data:`DEFAULT_T0_NS`).  Must put the IMU
        sample grid on whole UTC seconds (``t0_ns % 1e9`` a multiple of the sample period)
        so that every 1 Hz GPS epoch is an IMU sample time.
    rate_hz : {64, 32, 16, 8}
        IMU output rate, Hz.
    gyro_lsb_rad, accel_lsb_m_per_s : (3,) array, optional
        Count values at ``rate_hz`` (the logger's frame layout); when given the measured
        increments are int16-quantized with residual carry and ``dtheta_meas = counts *
        lsb``; otherwise they are left continuous and the count fields are ``None``.
    imu_from_point_m : (3,), optional
        The IMU's position from the vehicle's reference point (its rear axle centre) in body
        axes (m), :func:`navcore.sim.trajectory.reference_trajectory`; default at the point.

    Returns
    -------
    SimResult
    """
    if rate_hz not in (64, 32, 16, 8):
        raise ValueError(f"rate_hz must be one of 64, 32, 16, 8, got {rate_hz!r}")
    profile = get_profile(imu_profile)
    t0_ns = DEFAULT_T0_NS if t0_ns is None else int(t0_ns)
    dt_ns = S_TO_NS // int(rate_hz)
    if (t0_ns % S_TO_NS) % dt_ns != 0:
        raise ValueError(f"t0_ns must lie on the {dt_ns} ns sample grid of whole UTC seconds")
    segs = scenario_segments(scenario, duration_s)
    lean = scenario not in ("rate-table", "multi-position", "static")
    ref = reference_trajectory(segs, rate_hz, lean=lean, imu_from_point_m=imu_from_point_m)
    T = float(ref.t_s[-1])
    if outages is None:
        outages = default_outages(scenario, T)
    outages = tuple((float(a), float(b)) for a, b in outages)
    for a, b in outages:
        if not (0.0 <= a < b):
            raise ValueError(f"outage ({a}, {b}): need 0 <= start < end")

    ss = np.random.SeedSequence(int(seed))
    rng_imu, rng_vib, rng_gps = (np.random.default_rng(s) for s in ss.spawn(3))
    dt = ref.dt
    dth_vib, dv_vib = _vibration(ref.t_s, dt, ref.engine_intervals, rng_vib)
    dth_m, dv_m = apply_imu_errors(ref.dtheta + dth_vib, ref.dv + dv_vib, dt, profile, rng_imu)
    counts_g = counts_a = sat_g = sat_a = None
    lsb_g = lsb_a = None
    if (gyro_lsb_rad is None) != (accel_lsb_m_per_s is None):
        raise ValueError("give both gyro_lsb_rad and accel_lsb_m_per_s, or neither")
    if gyro_lsb_rad is not None:
        lsb_g = np.asarray(gyro_lsb_rad, dtype=np.float64).copy()
        lsb_a = np.asarray(accel_lsb_m_per_s, dtype=np.float64).copy()
        counts_g, sat_g = quantize(dth_m, lsb_g)
        counts_a, sat_a = quantize(dv_m, lsb_a)
        dth_m = counts_g * lsb_g
        dv_m = counts_a * lsb_a
    gps = _gps(ref, t0_ns, outages, rng_gps)
    init = InitialState(lat=float(ref.lat[0]), lon=float(ref.lon[0]), h=float(ref.h[0]),
                        v_n=ref.vel_n[0].copy(), q_nb=ref.q_nb[0].copy(),
                        roll=float(ref.roll[0]), pitch=float(ref.pitch[0]), yaw=float(ref.yaw[0]))
    return SimResult(
        scenario=scenario, seed=int(seed), imu_profile=profile.name, t0_ns=t0_ns, rate_hz=float(rate_hz), dt=dt,
        t_s=ref.t_s[1:].copy(), dtheta_true=ref.dtheta, dv_true=ref.dv,
        dtheta_vibration=dth_vib, dv_vibration=dv_vib, dtheta_meas=dth_m, dv_meas=dv_m,
        counts_gyro=counts_g, counts_accel=counts_a, gyro_saturated=sat_g, accel_saturated=sat_a,
        gyro_lsb_rad=lsb_g, accel_lsb_m_per_s=lsb_a,
        truth_t_s=ref.t_s, truth_lat=ref.lat, truth_lon=ref.lon, truth_h=ref.h, truth_vel_n=ref.vel_n,
        truth_q_nb=ref.q_nb, truth_roll=ref.roll, truth_pitch=ref.pitch, truth_yaw=ref.yaw,
        truth_speed=ref.speed,
        geoid_separation_m=GEOID_SEPARATION_M, outages=outages, schedule=ref.schedule,
        engine_intervals=ref.engine_intervals, initial=init, **gps,
    )


__all__ = [
    "SimResult",
    "simulate",
]
