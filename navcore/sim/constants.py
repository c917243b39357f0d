"""The constants of the simulated experiment: the starting point, the GPS error model and the
NMEA rounding, the engine vibration, the scenarios and the lab sequences.
"""

from __future__ import annotations

import numpy as np

from navcore.ins.units import DEG_TO_RAD, S_TO_NS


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


__all__ = [
    "SCENARIOS",
    "DEFAULT_DURATION_S",
    "DEFAULT_T0_NS",
    "GEOID_SEPARATION_M",
]
