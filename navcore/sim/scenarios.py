"""Scenarios as segments: rest, accelerate, cruise, turn, hill, rotate, hold; the paper's drive
and the other named scenarios with their default outages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from navcore.ins.units import DEG_TO_RAD
from navcore.sim.constants import (
    DEFAULT_DURATION_S,
    MULTI_POSITION_ORIENTATIONS_DEG,
    RATE_TABLE_MOUNTS_DEG,
    RATE_TABLE_RATES_DEG_PER_S,
    SCENARIOS,
)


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


__all__ = [
    "Segment",
    "scenario_segments",
    "default_outages",
]
