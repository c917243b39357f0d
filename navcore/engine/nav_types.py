"""Typed inputs and results of the processing engine (the contract between the filters in
navcore and the pipeline that reads and writes recordings).

All arrays are time-first numpy arrays in SI units and radians (see ``navcore`` for the
conventions). Times are float seconds relative to ``t0_ns`` (int64 UTC nanoseconds), which
the pipeline chooses and carries; ``t_ns = t0_ns + round(t_s * 1e9)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Measurement kinds, as stored in the ``kind`` field of /nav/*/innovations.
MEAS_GPS_POS = 0
MEAS_GPS_VEL = 1
MEAS_NHC = 2
MEAS_HEIGHT = 3
MEAS_ZUPT = 4
MEAS_HEADING = 5
MEAS_ZARU = 6
MEAS_NAMES = ("gps_pos", "gps_vel", "nhc", "height", "zupt", "heading", "zaru")

# Integration modes, as stored in /nav/*/mode.
MODE_FEEDBACK = 0
MODE_FEEDFORWARD = 1
MODE_INS_ONLY = 2
MODE_NAMES = ("feedback", "feed-forward", "ins-only")

VARIANTS = (
    "ins_only",
    "feedback",
    "feedforward",
    "combined",
    "combined_constrained",
    "ekf15",
    "smoother",
)
DEFAULT_VARIANT = "ekf15"


@dataclass(frozen=True)
class ImuData:
    """IMU increments. Sample ``k`` covers ``(t_s[k] - dt_s[k], t_s[k]]``.

    t_s : (N,) end time of each increment, s from t0.
    dtheta_b : (N, 3) angle increments, rad.  dv_b : (N, 3) velocity increments, m/s.
    dt_s : (N,) sample period of each increment, s (gaps show as missing samples, never as
        a stretched dt: the engine treats ``t_s[k] - t_s[k-1] > 1.5 dt_s[k]`` as a gap).
    """

    t_s: np.ndarray
    dtheta_b: np.ndarray
    dv_b: np.ndarray
    dt_s: np.ndarray


@dataclass(frozen=True)
class GpsData:
    """GPS fixes (loosely coupled: position and velocity solutions).

    t_s : (M,) s from t0.  lat_rad, lon_rad, height_m : (M,) (ellipsoidal height).
    vel_n : (M, 3) NED velocity, m/s (NaN where the receiver gave none).
    sigma_pos_ned_m : (M, 3) 1-sigma position noise N, E, D (NaN -> config default).
    sigma_vel_ned_m_per_s : (M, 3) 1-sigma velocity noise (NaN -> config default).
    """

    t_s: np.ndarray
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    height_m: np.ndarray
    vel_n: np.ndarray
    sigma_pos_ned_m: np.ndarray
    sigma_vel_ned_m_per_s: np.ndarray


@dataclass(frozen=True)
class Mounting:
    """IMU mounting and antenna lever arm, from the recording's metadata.

    C_vb : (3, 3) rotation from the IMU body frame to the vehicle frame (v = forward-right-
        down of the vehicle), built from ``--imu-rotation ROLL,PITCH,YAW`` (ZYX).
    lever_arm_b : (3,) IMU-to-antenna lever arm in body axes, m.
    nhc_point_b : (3,) IMU to the point where the non-holonomic constraint holds (a car's
        rear axle centre), body axes, m (``[mounting] nhc_point_m``, or estimated).
    """

    C_vb: np.ndarray = field(default_factory=lambda: np.eye(3))
    lever_arm_b: np.ndarray = field(default_factory=lambda: np.zeros(3))
    nhc_point_b: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class NavSolution:
    """Navigation states at the IMU rate, N+1 rows (row 0 = initial state at ``t_s[0]``).

    t_s (N+1,), lat_rad, lon_rad, height_m (N+1,), vel_n (N+1, 3) m/s,
    q_nb (N+1, 4), euler_rad (N+1, 3) roll/pitch/yaw,
    sigma_pos_ned_m (N+1, 3), sigma_vel_ned_m_per_s (N+1, 3), sigma_euler_rad (N+1, 3)
    (1-sigma from the filter covariance, held between filter epochs; NaN when the variant
    has no covariance for that quantity), mode (N+1,) int8.
    """

    t_s: np.ndarray
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    height_m: np.ndarray
    vel_n: np.ndarray
    q_nb: np.ndarray
    euler_rad: np.ndarray
    sigma_pos_ned_m: np.ndarray
    sigma_vel_ned_m_per_s: np.ndarray
    sigma_euler_rad: np.ndarray
    mode: np.ndarray


@dataclass
class FilterLog:
    """Filter states at the filter epochs (every 0.5 s), K rows.

    t_s (K,); mode (K,) int8; gps_available (K,) bool.
    ins_error (K, 15) / ins_error_sigma (K, 15): estimated INS errors
        [dpos_ned m (3), dvel_ned m/s (3), tilt_ned rad (3), gyro_bias rad/s (3),
        accel_bias m/s^2 (3)] (NaN for components a variant does not estimate).
    kf1_x, kf1_sigma (K, 6): KF1 [dpos_ned, dvel_ned] (NaN rows if no KF1).
    kf2_x, kf2_sigma (K, 8): KF2 [Tn, Te, eVN, eVE, eVD, Gbx, Gby, Gbz] (NaN if no KF2).
    """

    t_s: np.ndarray
    mode: np.ndarray
    gps_available: np.ndarray
    ins_error: np.ndarray
    ins_error_sigma: np.ndarray
    kf1_x: np.ndarray
    kf1_sigma: np.ndarray
    kf2_x: np.ndarray
    kf2_sigma: np.ndarray


@dataclass
class Innovations:
    """Every measurement offered to a filter, J rows.

    t_s (J,); kind (J,) int8 (MEAS_*); z (J, 3) innovation (NaN-padded, units of the
    measurement: m, m/s or rad); sigma (J, 3) sqrt of the innovation covariance diagonal;
    nis (J,) normalized innovation squared; threshold (J,) chi-square gate;
    accepted (J,) bool.
    """

    t_s: np.ndarray
    kind: np.ndarray
    z: np.ndarray
    sigma: np.ndarray
    nis: np.ndarray
    threshold: np.ndarray
    accepted: np.ndarray


@dataclass(frozen=True)
class Event:
    """Something a user wants on a timeline, at ``t_s`` (s from t0), with a readable
    ``message``. ``kind`` is one of:

    ``mode_switch``   the integration mode changed (feedback <-> feed-forward);
    ``outage_start`` / ``outage_end``   no GPS fix for longer than ``outage_threshold_s`` /
                      the first fix after it;
    ``fix_rejected``  a GPS fix failed the chi-square innovation gate;
    ``filter_reset``  ``navcore.filters.kalman.GATE_RECOVERY_FIXES`` consecutive fixes were
                      rejected: the filter inflated its position (velocity) covariance by
                      the innovation and took the fix (GPS re-acquired after an error that
                      grew beyond the model, e.g. in a long outage or at a GPS jump);
    ``alignment``     end of the static-start alignment (biases, roll, pitch);
    ``heading_init``  heading initialized from the GPS course over ground;
    ``zupt_start`` / ``zupt_end``   zero-velocity updates begin / end;
    ``imu_gap``       IMU samples missing;
    ``bad_sample``    an IMU sample flagged by the reader (NaN, duplicate time).
    """

    t_s: float
    kind: str
    message: str


@dataclass
class VariantResult:
    """Everything one variant produced on one recording."""

    name: str
    nav: NavSolution
    filt: FilterLog
    innovations: Innovations
    events: list[Event]
    alignment: dict  # estimates from the static start: biases, roll, pitch, yaw, period
