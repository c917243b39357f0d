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
from ``dC_nb/dt = C_nb [w x]``).  The sensed quantities are (Groves 2013, eq. 5.54 and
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
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from navcore.ins import earth
from navcore.ins import rotations
from navcore.imu.model import apply_imu_errors, quantize
from navcore.imu.profiles import get_profile
from navcore.engine.nav_types import GpsData, ImuData
from navcore.ins.units import DEG_TO_RAD, KNOT_TO_M_PER_S, RAD_TO_DEG, S_TO_NS

__all__ = [
    "SCENARIOS",
    "DEFAULT_DURATION_S",
    "DEFAULT_T0_NS",
    "GEOID_SEPARATION_M",
    "Segment",
    "InitialState",
    "SimResult",
    "scenario_segments",
    "default_outages",
    "simulate",
    "reference_trajectory",
    "nmea_representable",
]

# ---------------------------------------------------------------------------------------
# constants of the simulated experiment
# ---------------------------------------------------------------------------------------

#: Starting point of every scenario: Hanoi, Vietnam (the paper's authors' city), rad.
START_LAT_RAD = 21.0381 * DEG_TO_RAD
START_LON_RAD = 105.7826 * DEG_TO_RAD
#: Starting altitude above mean sea level, m.
START_ALT_MSL_M = 12.0
#: Constant geoid separation N (ellipsoid height = MSL altitude + N) written in the GGA
#: sentence.  An illustrative value for the simulated site, not a geoid-model lookup:
#: ingest must use the sentence's own field, so its exact value does not matter.
GEOID_SEPARATION_M = -22.0
#: Starting ellipsoidal height, m.
START_HEIGHT_M = START_ALT_MSL_M + GEOID_SEPARATION_M

#: Default start time (UTC, int64 ns): 2011-06-01T03:00:00Z (10:00 in Hanoi).
DEFAULT_T0_NS = 1306897200 * S_TO_NS

#: Vehicle body lean out of turns, rad of roll per m/s^2 of lateral acceleration.
LEAN_RAD_PER_M_PER_S2 = 0.008

#: GPS position noise, per axis N, E, D (m, 1 sigma): Gauss-Markov and white parts.
GPS_POS_GM_SIGMA_NED_M = np.array([1.2, 1.2, 2.4])
GPS_POS_WHITE_SIGMA_NED_M = np.array([0.9, 0.9, 1.8])
GPS_POS_SIGMA_NED_M = np.sqrt(GPS_POS_GM_SIGMA_NED_M**2 + GPS_POS_WHITE_SIGMA_NED_M**2)
GPS_POS_CORRELATION_S = 60.0
GPS_VEL_SIGMA_NED_M_PER_S = np.array([0.05, 0.05, 0.05])
GPS_RATE_HZ = 1.0

#: NMEA precision (decimals) that the stored GPS values are rounded to.
NMEA_LATLON_MINUTE_DECIMALS = 7
NMEA_ALT_DECIMALS = 3
NMEA_SPEED_KNOT_DECIMALS = 3
NMEA_COURSE_DEG_DECIMALS = 2
NMEA_HDOP_DECIMALS = 1
#: HDOP reported without a fix (u-blox receivers write 99.99).
NMEA_NO_FIX_HDOP = 99.99

#: Engine vibration at idle (sensor-level disturbance; illustrative amplitudes, rad/s and
#: m/s^2 per axis, at the firing frequency of a four-stroke four-cylinder engine at
#: 720-780 rpm, 24-26 Hz, and its second harmonic at half the amplitude).
VIBRATION_GYRO_RAD_PER_S = np.array([1.0e-3, 1.5e-3, 0.5e-3])
VIBRATION_ACCEL_M_PER_S2 = np.array([0.05, 0.04, 0.10])
VIBRATION_FREQ_RANGE_HZ = (24.0, 26.0)

# Quadrature: SUBSTEPS sub-intervals of GL_ORDER Gauss-Legendre nodes per IMU interval.
_SUBSTEPS = 4
_GL_ORDER = 4
_CHUNK_INTERVALS = 4096

SCENARIOS = (
    "paper-drive",
    "static",
    "rate-table",
    "multi-position",
    "straight",
    "figure-eight",
    "long-drive",
)

#: Default duration (s) per scenario (paper-drive's is fixed by its segment list).
DEFAULT_DURATION_S = {
    "paper-drive": 780.0,
    "static": 3600.0,
    "rate-table": 3 * 4 * 600.0 + 3 * 40.0,
    "multi-position": 6 * 130.0,
    "straight": 300.0,
    "figure-eight": 300.0,
    "long-drive": 3600.0,
}

#: Rate-table sequence per axis (deg/s), each held ~10 min by default (paper §5.2).
RATE_TABLE_RATES_DEG_PER_S = (10.0, -10.0, 50.0, -50.0)
#: Mount orientation (roll, pitch, yaw) in deg that puts body axis x, y, z along the
#: table axis (local down): ``C_tb e_axis = e_D``.
RATE_TABLE_MOUNTS_DEG = {"z": (0.0, 0.0, 0.0), "x": (0.0, -90.0, 0.0), "y": (90.0, 0.0, 0.0)}
#: Multi-position orientations (roll, pitch, yaw) deg: z down/up, y down/up, x up/down.
MULTI_POSITION_ORIENTATIONS_DEG = (
    (0.0, 0.0, 0.0),
    (180.0, 0.0, 0.0),
    (90.0, 0.0, 0.0),
    (-90.0, 0.0, 0.0),
    (0.0, 90.0, 0.0),
    (0.0, -90.0, 0.0),
)

_CHANNELS = ("speed", "roll", "pitch", "yaw", "table")
_LEVEL, _RATE = 0, 1


# ---------------------------------------------------------------------------------------
# segments
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Segment:
    """One piece of motion.

    kind : ``"rest"``, ``"accelerate"``, ``"cruise"``, ``"turn"``, ``"hill"``,
        ``"rotate"``, ``"hold"``.
    duration_s : length, s (rounded to whole IMU samples when built; ``turn`` derives it
        from ``angle / rate + ramp``).
    params : kind-specific values in SI (see :func:`rest`, :func:`accelerate`, ...).
    """

    kind: str
    duration_s: float
    params: dict = field(default_factory=dict)


def rest(duration_s: float, engine: bool = True) -> Segment:
    """Stand still; ``engine=True`` adds engine vibration to the measured increments."""
    return Segment("rest", duration_s, {"engine": bool(engine)})


def accelerate(to_speed_m_per_s: float, duration_s: float) -> Segment:
    """Smooth (jerk-limited) speed change to ``to_speed``; peak acceleration 2 dV / T."""
    return Segment("accelerate", duration_s, {"to_speed": float(to_speed_m_per_s)})


def cruise(duration_s: float) -> Segment:
    """Constant speed and attitude."""
    return Segment("cruise", duration_s, {})


def turn(angle_rad: float, rate_rad_per_s: float, ramp_s: float = 2.0) -> Segment:
    """Heading change ``angle`` (positive right) at a yaw rate of about ``rate``: the rate
    ramps up over ``ramp_s``, holds, ramps down; duration ``angle / rate + ramp_s``."""
    return Segment("turn", abs(angle_rad / rate_rad_per_s) + ramp_s,
                   {"angle": float(angle_rad), "rate": abs(float(rate_rad_per_s)), "ramp": float(ramp_s)})


def hill(grade: float, duration_s: float, ramp_s: float = 5.0) -> Segment:
    """A stretch of road of constant ``grade`` (rise / run; positive uphill) entered and
    left over ``ramp_s`` each (pitch = atan(grade))."""
    return Segment("hill", duration_s, {"grade": float(grade), "ramp": float(ramp_s)})


def rotate(axis: str, rate_rad_per_s: float, duration_s: float, ramp_s: float = 2.0) -> Segment:
    """Rate table: spin at ``rate`` (positive right-handed about the body ``axis`` mounted
    along local down) for ``duration_s`` including a ramp up and down of ``ramp_s``."""
    return Segment("rotate", duration_s, {"axis": axis, "rate": float(rate_rad_per_s), "ramp": float(ramp_s)})


def hold(roll: float, pitch: float, yaw: float, duration_s: float, transition_s: float = 10.0,
         axis: str | None = None) -> Segment:
    """Move smoothly to the orientation (roll, pitch, yaw) of the body in the table frame
    (rad) during ``transition_s``, then hold it for the rest of ``duration_s``.  With
    ``axis`` (a rate-table mount) the hold is scheduled as a zero rate about that axis."""
    return Segment("hold", duration_s, {"roll": float(roll), "pitch": float(pitch), "yaw": float(yaw),
                                        "transition": float(transition_s), "axis": axis})


def _paper_drive() -> list[Segment]:
    # ~13 min, ~5 km: 60 s at rest with the engine on, turns, a hill, one stop; the default
    # GPS outage 650-750 s covers a turn and a climb.  (The paper gives "12 minutes, 5 km"
    # and an outage from 650 to 750 s; the drive runs 30 s past the outage so that the
    # filters can be seen to re-acquire GPS.)
    d = DEG_TO_RAD
    return [
        rest(60.0, engine=True),
        accelerate(8.0, 10.0),
        cruise(30.0),
        turn(90 * d, 10 * d),
        accelerate(9.0, 6.0),
        cruise(30.0),
        hill(0.05, 50.0),
        hill(-0.05, 50.0),
        accelerate(6.0, 6.0),
        turn(-90 * d, 12 * d),
        accelerate(9.0, 6.0),
        cruise(40.0),
        accelerate(0.0, 10.0),
        rest(20.0, engine=True),
        accelerate(8.0, 10.0),
        cruise(20.0),
        turn(45 * d, 6 * d),
        cruise(25.0),
        turn(-135 * d, 9 * d),
        cruise(35.0),
        accelerate(0.0, 8.0),
        rest(30.0, engine=True),
        accelerate(8.0, 10.0),
        cruise(35.0),
        turn(60 * d, 5 * d),
        cruise(34.0),
        turn(-90 * d, 6 * d),
        cruise(40.0),
        hill(0.03, 40.0),
        turn(30 * d, 3 * d),
        accelerate(6.0, 8.0),
        turn(-60 * d, 6 * d),
        cruise(24.0),
        accelerate(8.0, 6.0),
        cruise(20.0),
        accelerate(0.0, 8.0),
        rest(7.0, engine=True),
    ]


def _fill_pattern(pattern: list[Segment], head: list[Segment], duration_s: float,
                  tail_s: float) -> list[Segment]:
    segs = list(head)
    total = sum(s.duration_s for s in segs)
    i = 0
    while True:
        s = pattern[i % len(pattern)]
        if total + s.duration_s > duration_s - tail_s:
            break
        segs.append(s)
        total += s.duration_s
        i += 1
    return segs


def scenario_segments(scenario: str, duration_s: float | None = None) -> list[Segment]:
    """The segment list of a scenario.

    Parameters
    ----------
    scenario : str
        One of :data:`SCENARIOS`.
    duration_s : float, optional
        Total duration (s) for every scenario but ``paper-drive`` (whose length is fixed);
        default :data:`DEFAULT_DURATION_S`.

    Returns
    -------
    list of Segment
        For moving scenarios the list ends at rest; its durations sum to ``duration_s``
        up to the rounding of segment boundaries to whole IMU samples.
    """
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; valid scenarios: {', '.join(SCENARIOS)}")
    d = DEG_TO_RAD
    if scenario == "paper-drive":
        return _paper_drive()
    D = float(DEFAULT_DURATION_S[scenario] if duration_s is None else duration_s)
    if not (D > 0.0 and math.isfinite(D)):
        raise ValueError("duration_s must be > 0")
    if scenario == "static":
        return [rest(D, engine=False)]
    if scenario == "rate-table":
        n_rates = len(RATE_TABLE_RATES_DEG_PER_S)
        mount_s = 40.0  # 10 s remount + 30 s at rest per axis
        per_rate = (D - 3 * mount_s) / (3 * n_rates)
        if per_rate < 10.0:
            raise ValueError(f"rate-table needs duration_s >= {3 * mount_s + 3 * n_rates * 10.0:.0f} s")
        segs = []
        for axis in ("z", "x", "y"):
            r, p, y = (a * d for a in RATE_TABLE_MOUNTS_DEG[axis])
            segs.append(hold(r, p, y, mount_s, transition_s=10.0, axis=axis))
            for rate in RATE_TABLE_RATES_DEG_PER_S:
                segs.append(rotate(axis, rate * d, per_rate))
        return segs
    if scenario == "multi-position":
        n = len(MULTI_POSITION_ORIENTATIONS_DEG)
        per = D / n
        if per < 20.0:
            raise ValueError(f"multi-position needs duration_s >= {20.0 * n:.0f} s")
        return [hold(r * d, p * d, y * d, per, transition_s=10.0) for r, p, y in MULTI_POSITION_ORIENTATIONS_DEG]
    # moving scenarios: head, repeated pattern, tail (stop + rest filling the remainder)
    if D < 60.0:
        raise ValueError(f"{scenario} needs duration_s >= 60 s")
    if scenario == "straight":
        v = 15.0
        segs = [rest(10.0, engine=False), accelerate(v, 15.0), cruise(max(D - 10.0 - 15.0 - 15.0 - 10.0, 1.0))]
        segs += [accelerate(0.0, 15.0)]
    elif scenario == "figure-eight":
        v = 8.0
        pattern = [turn(360 * d, 12 * d), turn(-360 * d, 12 * d)]
        segs = _fill_pattern(pattern, [rest(10.0, engine=False), accelerate(v, 10.0)], D, tail_s=20.0)
        segs += [accelerate(0.0, 10.0)]
    else:  # long-drive
        pattern = [
            accelerate(12.0, 10.0), cruise(60.0), turn(90 * d, 8 * d), cruise(40.0),
            hill(0.04, 40.0), turn(-90 * d, 8 * d), accelerate(6.0, 8.0), turn(-90 * d, 10 * d),
            accelerate(12.0, 8.0), hill(-0.04, 40.0), cruise(60.0), turn(90 * d, 8 * d),
            accelerate(0.0, 12.0), rest(15.0, engine=True),
        ]
        segs = _fill_pattern(pattern, [rest(60.0, engine=True)], D, tail_s=30.0)
        if segs[-1].kind != "rest":
            segs += [accelerate(0.0, 12.0)]
    used = sum(s.duration_s for s in segs)
    if D - used > 0.0:
        segs.append(rest(D - used, engine=False))
    return segs


def default_outages(scenario: str, duration_s: float) -> list[tuple[float, float]]:
    """Default GPS outages (start_s, end_s): 650-750 s for ``paper-drive``; three
    (60, 120 and 30 s) at 25 %, 50 % and 75 % of a ``long-drive``; none otherwise."""
    if scenario == "paper-drive":
        return [(650.0, 750.0)]
    if scenario == "long-drive":
        out = []
        for frac, length in ((0.25, 60.0), (0.5, 120.0), (0.75, 30.0)):
            s = float(round(frac * duration_s))
            e = min(s + length, float(math.floor(duration_s)))
            if e > s:
                out.append((s, e))
        return out
    return []


# ---------------------------------------------------------------------------------------
# channels
# ---------------------------------------------------------------------------------------
class _Builder:
    """Turns segments into channel steps, the rate-table / multi-position schedule and the
    engine-on intervals.  All times are snapped to whole samples."""

    def __init__(self, dt: float):
        self.dt = dt
        self.t = 0.0
        self.steps = {c: [] for c in _CHANNELS}
        self.value = {c: 0.0 for c in _CHANNELS}  # current level of the level-stepped channels
        self.yaw_rate = 0.0
        self.schedule: list[dict] = []
        self.engine_intervals: list[tuple[float, float]] = []

    def snap(self, x: float) -> float:
        return round(x / self.dt) * self.dt

    def level(self, ch: str, t_a: float, T: float, target: float) -> None:
        delta = target - self.value[ch]
        if delta != 0.0 and T > 0.0:
            self.steps[ch].append((_LEVEL, t_a, T, delta))
            self.value[ch] = target

    def rate(self, ch: str, t_a: float, T: float, delta_rate: float) -> None:
        if delta_rate != 0.0:
            self.steps[ch].append((_RATE, t_a, T, delta_rate))

    def add(self, seg: Segment) -> None:
        p = seg.params
        t0 = self.t
        if seg.kind == "turn":
            ramp = self.snap(p["ramp"])
            hold_s = self.snap(abs(p["angle"]) / p["rate"] - ramp)
            if hold_s < 0.0:
                raise ValueError("turn: angle / rate must be at least the ramp time")
            rate = p["angle"] / (hold_s + ramp)  # exact angle after snapping
            self.rate("yaw", t0, ramp, rate)
            self.rate("yaw", t0 + ramp + hold_s, ramp, -rate)
            T = 2 * ramp + hold_s
        else:
            T = self.snap(seg.duration_s)
            if T <= 0.0:
                raise ValueError(f"{seg.kind}: duration must be at least one sample")
            if seg.kind == "rest":
                if self.value["speed"] != 0.0:
                    raise ValueError("rest: the vehicle must stop first (accelerate to 0)")
                if p.get("engine"):
                    self.engine_intervals.append((t0, t0 + T))
            elif seg.kind == "accelerate":
                self.level("speed", t0, T, p["to_speed"])
            elif seg.kind == "cruise":
                pass
            elif seg.kind == "hill":
                ramp = self.snap(p["ramp"])
                if 2 * ramp > T:
                    raise ValueError("hill: duration must cover both ramps")
                base = self.value["pitch"]
                self.level("pitch", t0, ramp, base + math.atan(p["grade"]))
                self.level("pitch", t0 + T - ramp, ramp, base)
            elif seg.kind == "rotate":
                ramp = self.snap(p["ramp"])
                if 2 * ramp >= T:
                    raise ValueError("rotate: duration must exceed both ramps")
                self.rate("table", t0, ramp, p["rate"])
                self.rate("table", t0 + T - ramp, ramp, -p["rate"])
                self.schedule.append({"t_start_s": t0 + ramp, "t_end_s": t0 + T - ramp,
                                      "axis": p["axis"], "rate_rad_per_s": p["rate"]})
            elif seg.kind == "hold":
                tr = self.snap(p["transition"])
                if tr >= T:
                    raise ValueError("hold: duration must exceed the transition")
                for ch in ("roll", "pitch", "yaw"):
                    self.level(ch, t0, tr, p[ch])
                if p.get("axis") is not None:
                    self.schedule.append({"t_start_s": t0 + tr, "t_end_s": t0 + T,
                                          "axis": p["axis"], "rate_rad_per_s": 0.0})
                else:
                    self.schedule.append({"t_start_s": t0 + tr, "t_end_s": t0 + T,
                                          "roll_rad": p["roll"], "pitch_rad": p["pitch"], "yaw_rad": p["yaw"]})
            else:
                raise ValueError(f"unknown segment kind {seg.kind!r}")
        self.t = t0 + T

    def arrays(self) -> dict:
        out = {}
        for ch in _CHANNELS:
            s = self.steps[ch]
            a = np.array(s, dtype=np.float64).reshape(-1, 4)
            out[ch] = a
        return out


def _eval_channel(steps: np.ndarray, t: np.ndarray):
    """Value, rate and acceleration of a channel (initial value 0) at sorted times ``t``.

    ``steps`` rows: (kind, t_a, T, D).  Module docstring for the step shapes.
    """
    n = t.shape[0]
    x = np.zeros(n)
    xd = np.zeros(n)
    xdd = np.zeros(n)
    # after a step: x += c0 + c1 t, xd += d0 (accumulated with difference arrays)
    c0 = np.zeros(n + 1)
    c1 = np.zeros(n + 1)
    d0 = np.zeros(n + 1)
    two_pi = 2.0 * math.pi
    for kind, ta, T, D in steps:
        i0 = np.searchsorted(t, ta, side="left")
        i1 = np.searchsorted(t, ta + T, side="left")
        if i0 < i1:
            tau = (t[i0:i1] - ta) / T
            s = np.sin(two_pi * tau)
            c = np.cos(two_pi * tau)
            if kind == _LEVEL:
                x[i0:i1] += D * (tau - s / two_pi)
                xd[i0:i1] += D / T * (1.0 - c)
                xdd[i0:i1] += D / (T * T) * two_pi * s
            else:
                x[i0:i1] += D * T * (0.5 * tau * tau + (c - 1.0) / (two_pi * two_pi))
                xd[i0:i1] += D * (tau - s / two_pi)
                xdd[i0:i1] += D / T * (1.0 - c)
        if kind == _LEVEL:
            c0[i1] += D
        else:
            c0[i1] -= D * (ta + 0.5 * T)
            c1[i1] += D
            d0[i1] += D
    x += np.cumsum(c0[:n]) + np.cumsum(c1[:n]) * t
    xd += np.cumsum(d0[:n])
    return x, xd, xdd


def _eval_kinematic_inputs(steps: dict, t: np.ndarray, lean: bool) -> tuple[np.ndarray, ...]:
    V, Vd, _ = _eval_channel(steps["speed"], t)
    roll, rolld, _ = _eval_channel(steps["roll"], t)
    pitch, pitchd, _ = _eval_channel(steps["pitch"], t)
    yaw, yawd, yawdd = _eval_channel(steps["yaw"], t)
    alpha, alphad, _ = _eval_channel(steps["table"], t)
    if lean:
        roll = roll - LEAN_RAD_PER_M_PER_S2 * V * yawd
        rolld = rolld - LEAN_RAD_PER_M_PER_S2 * (Vd * yawd + V * yawdd)
    return V, Vd, roll, rolld, pitch, pitchd, yaw, yawd, alpha, alphad


# ---------------------------------------------------------------------------------------
# kinematics kernels
# ---------------------------------------------------------------------------------------
@njit(cache=True)
def body_rate_from_euler_rates_into(roll, pitch, roll_dot, pitch_dot, yaw_dot, out):
    """Allocation-free :func:`body_rate_from_euler_rates`: writes ``out`` (3,)."""
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    out[0] = roll_dot - yaw_dot * sp
    out[1] = pitch_dot * cr + yaw_dot * sr * cp
    out[2] = -pitch_dot * sr + yaw_dot * cr * cp


@njit(cache=True)
def body_rate_from_euler_rates(roll, pitch, roll_dot, pitch_dot, yaw_dot):
    """Body rate ``omega_nb^b`` from Euler ZYX angle rates (Groves 2013, eq. 2.56).

    Parameters
    ----------
    roll, pitch : float
        Euler angles (rad).
    roll_dot, pitch_dot, yaw_dot : float
        Euler angle rates (rad/s).

    Returns
    -------
    ndarray, shape (3,)
        ``[phi' - psi' sin(theta), theta' cos(phi) + psi' sin(phi) cos(theta),
        -theta' sin(phi) + psi' cos(phi) cos(theta)]`` (rad/s).
    """
    w = np.empty(3)
    body_rate_from_euler_rates_into(roll, pitch, roll_dot, pitch_dot, yaw_dot, w)
    return w


@njit(cache=True)
def _kinematics_into(V, Vd, roll, rolld, pitch, pitchd, yaw, yawd, alpha, alphad, C_nb, w, v_n, vdot_n):
    """C_nb (3, 3), omega_nb^b, v_n and dv_n/dt (3,) at one instant (module docstring)."""
    C_tb = rotations.dcm_from_euler(roll, pitch, yaw)
    if alpha != 0.0:
        # C_nb = Rz(alpha) C_tb
        ca, sa = np.cos(alpha), np.sin(alpha)
        for c in range(3):
            C_nb[0, c] = ca * C_tb[0, c] - sa * C_tb[1, c]
            C_nb[1, c] = sa * C_tb[0, c] + ca * C_tb[1, c]
            C_nb[2, c] = C_tb[2, c]
    else:
        C_nb[:, :] = C_tb
    body_rate_from_euler_rates_into(roll, pitch, rolld, pitchd, yawd, w)
    if alphad != 0.0:
        # table rate about local down, resolved in the body: alpha' C_bn e_D = alpha' C_nb[2, :]
        for c in range(3):
            w[c] += alphad * C_nb[2, c]
    # v_b = [V, 0, 0]; d(v_b)/dt seen in n: C_nb (dV/dt e_x + w x V e_x)
    a0, a1, a2 = Vd, V * w[2], -V * w[1]
    for r in range(3):
        v_n[r] = C_nb[r, 0] * V
        vdot_n[r] = C_nb[r, 0] * a0 + C_nb[r, 1] * a1 + C_nb[r, 2] * a2


@njit(cache=True)
def _increments_kernel(V, Vd, roll, rolld, pitch, pitchd, yaw, yawd, alpha, alphad,
                       tau, wts, lat, lon, h, dtheta, dv, lat_out, lon_out, h_out):
    """Integrate omega_ib^b, f^b and the position over consecutive intervals.

    Node arrays are (n_int * G,), node ``j`` of interval ``k`` at index ``k * G + j``;
    ``tau`` (G,) node offsets from the interval start (s), ``wts`` (G,) weights (s).
    Inside an interval the radii, gravity and rates use the position predicted from the
    rate at the first node.  Returns the position at the end of the last interval.
    """
    G = tau.shape[0]
    n_int = dtheta.shape[0]
    C = np.empty((3, 3))
    w = np.empty(3)
    v = np.empty(3)
    vd = np.empty(3)
    wie = np.empty(3)
    wen = np.empty(3)
    for k in range(n_int):
        s0 = s1 = s2 = 0.0
        f0 = f1 = f2 = 0.0
        dlat = dlon = dh = 0.0
        lat_rate0 = h_rate0 = 0.0
        for j in range(G):
            i = k * G + j
            _kinematics_into(V[i], Vd[i], roll[i], rolld[i], pitch[i], pitchd[i],
                             yaw[i], yawd[i], alpha[i], alphad[i], C, w, v, vd)
            if j == 0:
                earth.omega_en_n_into(lat, h, v, wen)
                lat_rate0 = -wen[1]
                h_rate0 = -v[2]
            lat_j = lat + tau[j] * lat_rate0
            h_j = h + tau[j] * h_rate0
            earth.omega_ie_n_into(lat_j, wie)
            earth.omega_en_n_into(lat_j, h_j, v, wen)
            g = earth.normal_gravity(lat_j, h_j)
            # f_n = dv_n/dt + (2 w_ie + w_en) x v_n - g_n
            c0 = 2.0 * wie[0] + wen[0]
            c1 = 2.0 * wie[1] + wen[1]
            c2 = 2.0 * wie[2] + wen[2]
            fn0 = vd[0] + c1 * v[2] - c2 * v[1]
            fn1 = vd[1] + c2 * v[0] - c0 * v[2]
            fn2 = vd[2] + c0 * v[1] - c1 * v[0] - g
            r0 = wie[0] + wen[0]
            r1 = wie[1] + wen[1]
            r2 = wie[2] + wen[2]
            wt = wts[j]
            # f_b = C_bn f_n, w_ib_b = w_nb_b + C_bn (w_ie + w_en)
            f0 += wt * (C[0, 0] * fn0 + C[1, 0] * fn1 + C[2, 0] * fn2)
            f1 += wt * (C[0, 1] * fn0 + C[1, 1] * fn1 + C[2, 1] * fn2)
            f2 += wt * (C[0, 2] * fn0 + C[1, 2] * fn1 + C[2, 2] * fn2)
            s0 += wt * (w[0] + C[0, 0] * r0 + C[1, 0] * r1 + C[2, 0] * r2)
            s1 += wt * (w[1] + C[0, 1] * r0 + C[1, 1] * r1 + C[2, 1] * r2)
            s2 += wt * (w[2] + C[0, 2] * r0 + C[1, 2] * r1 + C[2, 2] * r2)
            # position rates, through the transport rate: lat' = -w_en,E, lon' = w_en,N / cos lat
            dlat += wt * (-wen[1])
            dlon += wt * (wen[0] / np.cos(lat_j))
            dh += wt * (-v[2])
        dtheta[k, 0] = s0
        dtheta[k, 1] = s1
        dtheta[k, 2] = s2
        dv[k, 0] = f0
        dv[k, 1] = f1
        dv[k, 2] = f2
        lat += dlat
        lon += dlon
        h += dh
        lat_out[k] = lat
        lon_out[k] = lon
        h_out[k] = h
    return lat, lon, h


@njit(cache=True)
def _truth_kernel(V, Vd, roll, rolld, pitch, pitchd, yaw, yawd, alpha, alphad, vel_n, q_nb, euler):
    C = np.empty((3, 3))
    w = np.empty(3)
    v = np.empty(3)
    vd = np.empty(3)
    for i in range(V.shape[0]):
        _kinematics_into(V[i], Vd[i], roll[i], rolld[i], pitch[i], pitchd[i],
                         yaw[i], yawd[i], alpha[i], alphad[i], C, w, v, vd)
        vel_n[i, :] = v
        q_nb[i, :] = rotations.quat_from_dcm(C)
        euler[i, :] = rotations.euler_from_dcm(C)


def _quadrature_nodes(dt: float) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(_GL_ORDER)
    h = dt / _SUBSTEPS
    tau = np.concatenate([(s + 0.5 * (x + 1.0)) * h for s in range(_SUBSTEPS)])
    wts = np.concatenate([0.5 * w * h for _ in range(_SUBSTEPS)])
    return tau, wts


# ---------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class InitialState:
    """True navigation state at ``t = 0``: position (rad, rad, m ellipsoidal), NED velocity
    (m/s), attitude ``q_nb`` (scalar first) and its Euler angles (rad)."""

    lat: float
    lon: float
    h: float
    v_n: np.ndarray
    q_nb: np.ndarray
    roll: float
    pitch: float
    yaw: float


@dataclass(frozen=True)
class ReferenceTrajectory:
    """Truth and exact increments of a scenario (no sensor errors).

    t_s (N+1,) sample times from t0, s (``t_s[0] = 0``); lat, lon (N+1,) rad; h (N+1,) m;
    vel_n (N+1, 3) m/s; q_nb (N+1, 4); roll, pitch, yaw (N+1,) rad;
    dtheta, dv (N, 3): exact increments over ``(t_s[k], t_s[k+1]]``, rad and m/s;
    speed (N+1,) along-track speed m/s; schedule, engine_intervals as built.
    """

    dt: float
    t_s: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    vel_n: np.ndarray
    q_nb: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray
    schedule: tuple
    engine_intervals: tuple


def reference_trajectory(segments: list[Segment], rate_hz: float = 64.0, *,
                         lat0: float = START_LAT_RAD, lon0: float = START_LON_RAD,
                         h0: float = START_HEIGHT_M, lean: bool = True) -> ReferenceTrajectory:
    """Truth at every sample and the exact increments of a segment list.

    Parameters
    ----------
    segments : list of Segment
        Motion, from rest at ``t = 0``.
    rate_hz : float
        IMU sample rate, Hz.
    lat0, lon0, h0 : float
        Starting position (rad, rad, m).
    lean : bool
        Apply the vehicle's lean out of turns (:data:`LEAN_RAD_PER_M_PER_S2`).

    Returns
    -------
    ReferenceTrajectory
    """
    dt = 1.0 / float(rate_hz)
    b = _Builder(dt)
    for s in segments:
        b.add(s)
    n = int(round(b.t / dt))
    steps = b.arrays()
    tau, wts = _quadrature_nodes(dt)
    G = tau.shape[0]
    dtheta = np.empty((n, 3))
    dv = np.empty((n, 3))
    lat = np.empty(n + 1)
    lon = np.empty(n + 1)
    h = np.empty(n + 1)
    lat[0], lon[0], h[0] = lat0, lon0, h0
    st = (float(lat0), float(lon0), float(h0))
    frac = tau / dt
    for k0 in range(0, n, _CHUNK_INTERVALS):
        k1 = min(n, k0 + _CHUNK_INTERVALS)
        t_nodes = ((np.arange(k0, k1)[:, None] + frac[None, :]) * dt).ravel()
        ins = _eval_kinematic_inputs(steps, t_nodes, lean)
        st = _increments_kernel(*ins, tau, wts, st[0], st[1], st[2],
                                dtheta[k0:k1], dv[k0:k1], lat[k0 + 1:k1 + 1], lon[k0 + 1:k1 + 1], h[k0 + 1:k1 + 1])
    t_s = np.arange(n + 1) * dt
    ins = _eval_kinematic_inputs(steps, t_s, lean)
    vel_n = np.empty((n + 1, 3))
    q_nb = np.empty((n + 1, 4))
    euler = np.empty((n + 1, 3))
    _truth_kernel(*ins, vel_n, q_nb, euler)
    return ReferenceTrajectory(
        dt=dt, t_s=t_s, lat=lat, lon=lon, h=h, vel_n=vel_n, q_nb=q_nb,
        roll=euler[:, 0].copy(), pitch=euler[:, 1].copy(), yaw=euler[:, 2].copy(),
        speed=ins[0].copy(), dtheta=dtheta, dv=dv,
        schedule=tuple(b.schedule), engine_intervals=tuple(b.engine_intervals),
    )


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


# ---------------------------------------------------------------------------------------
# GPS
# ---------------------------------------------------------------------------------------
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


# ---------------------------------------------------------------------------------------
# engine vibration
# ---------------------------------------------------------------------------------------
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
    ref = reference_trajectory(segs, rate_hz, lean=lean)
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
