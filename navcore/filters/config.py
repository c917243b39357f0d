"""Processing configuration: the noise model, calibration, filter settings and mounting of
``docs/config.md``, and the continuous-time noise densities the filters derive from it.

:class:`FilterConfig` is a frozen dataclass; build it with :meth:`FilterConfig.from_profile`
(Allan terms of an IMU profile, ``table2`` by default), :meth:`FilterConfig.from_dict` (the
parsed TOML, keys carrying their units, unknown keys rejected) and write it back with
:meth:`FilterConfig.to_dict`.

From Allan terms to filter noise (IEEE Std 952-1997 Annex C; [Groves] §14.2.6)
------------------------------------------------------------------------------
========================  =================================================================
Allan term                filter model
========================  =================================================================
``Qz`` quantization       white noise on the *angle* (velocity), it does not accumulate
                          into an attitude (velocity) error over a filter interval; not in
                          the continuous-time PSD (it only sets the per-sample increment
                          variance used by the static detector, ``3 Qz^2``).
``Q`` ARW / VRW           white rate (acceleration) noise, PSD ``Q^2`` (rad^2/s, m^2/s^3)
                          driving the attitude (velocity) error.
``B`` bias instability    first-order Gauss-Markov drift, steady-state sigma ``B``, time
                          constant ``tau = bias_correlation_time_s`` (``beta = 1/tau``),
                          driving PSD ``2 beta B^2``.
``K`` rate random walk    random walk of the same drift state, PSD ``K^2`` (added).
``R`` rate ramp           a trend, not a stationary noise: not modelled.
========================  =================================================================

Filters without accelerometer-bias states (KF1, KF2) absorb the accelerometer bias
instability ``B_a`` (Gauss-Markov with ``tau``) as extra white acceleration noise of
equivalent long-term PSD ``2 tau B_a^2`` (the low-frequency limit of the Gauss-Markov
spectrum); KF1, which has no attitude states, also absorbs the acceleration error of the
tilt that the gyro drift builds over one correlation time, ``g0 (B_g tau)``, the same way
(:meth:`FilterConfig.kf1_accel_psd`).

References
----------
.. [IEEE952] IEEE Std 952-1997, "IEEE Standard Specification Format Guide and Test
   Procedure for Single-Axis Interferometric Fiber Optic Gyros", Annex C (Allan variance).
.. [Groves] P. D. Groves, "Principles of GNSS, Inertial, and Multisensor Integrated
   Navigation Systems", 2nd ed., 2013, §14.2.6 (system noise from sensor noise), §3.2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from navcore.ins.units import DEG_TO_RAD, G0_M_PER_S2

__all__ = ["FilterConfig", "SECTIONS", "GPS_ERROR_STATES_CHOICES"]

#: Values of ``FilterConfig.gps_error_states``: which full-state EKF runs carry the GPS
#: position error states.
GPS_ERROR_STATES_CHOICES = ("none", "smoother", "all")
#: ``platform``: the vehicle, for the constraints that hold for it ("auto": from the GNSS track).
PLATFORMS = ("auto", "car", "pedestrian", "aircraft", "other")
#: Generic consumer-MEMS bias instabilities (:meth:`FilterConfig.generic_mems`): KF-GINS's
#: example 50 deg/h and 0.02 m/s^2 times sqrt(12) (their random walk over 5 min, not 1 h),
#: the gyros' 2.5 times more again. A consumer board's gyro bias moves in motion far more than
#: its Allan floor says (temperature, g-sensitivity, vibration, warm-up); on both real kits
#: of ``benchmarks/real_data.py`` the outage drift fell as the gyro term rose from 0.25 to 2-3
#: times the sqrt(12) value (the UAV: 34.5 -> 27.7 m, worse again from 4 times; the walk:
#: 1.65 -> 0.96 m, still falling beyond). The simulator's IMUs, whose bias instability is
#: what they are told (20 and 50 deg/h), drift further with it: the consumer car 9.55 ->
#: 12.71 m, the datasheet car 31.3 -> 33.6 m (RMS of max H, 5 x 30 s outages, 3 seeds).
GENERIC_GYRO_BIAS_INSTABILITY_DEG_PER_H = 2.5 * 50.0 * math.sqrt(12.0)
GENERIC_ACCEL_BIAS_INSTABILITY_M_PER_S2 = 0.02 * math.sqrt(12.0)


def _has_bool(v) -> bool:
    """Whether ``v`` is a boolean or a list holding one (at any depth)."""
    if isinstance(v, (bool, np.bool_)):
        return True
    return isinstance(v, (list, tuple)) and any(_has_bool(x) for x in v)


@dataclass(frozen=True, eq=False)
class FilterConfig:
    """Everything the engine needs besides the data (see ``docs/config.md``).

    All attributes carry their unit in the name; per-axis values are ``(3,)`` arrays in body
    axes (x, y, z). ``0`` for a noise term means absent / unresolved (the paper's "x").

    Attributes
    ----------
    gyro_quantization_rad, gyro_white_noise_rad_per_sqrt_s, gyro_bias_instability_rad_per_s,
    gyro_rate_random_walk_rad_per_s_per_sqrt_s, gyro_rate_ramp_rad_per_s2 : (3,) ndarray
        Gyro Allan terms Qz, Q, B, K, R (Table II).
    accel_quantization_m_per_s, accel_white_noise_m_per_s_per_sqrt_s,
    accel_bias_instability_m_per_s2, accel_random_walk_m_per_s2_per_sqrt_s,
    accel_rate_ramp_m_per_s3 : (3,) ndarray
        Accelerometer Allan terms.
    bias_correlation_time_s : float
        Gauss-Markov time constant of the drift states, ``1 / beta`` (s).
    gyro_bias_rad_per_s, gyro_scale_ppm, accel_bias_m_per_s2, accel_scale_ppm : (3,) ndarray
    gyro_misalignment_rad, accel_misalignment_rad : (3, 3) ndarray
        Calibration, compensated before mechanization:
        ``omega = (I + diag(scale 1e-6) + M)^-1 (omega_meas - bias)``.
    gyro_bias_sigma_rad_per_s, accel_bias_sigma_m_per_s2 : float
        1-sigma of the bias left after calibration at a new power-on (turn-on residual).
        The gyro value is the initial sigma when no rest period gives an estimate; the
        accelerometer value is the initial sigma of the EKF's bias states (only the
        component along gravity is estimated at rest).
    gyro_scale_sigma_ppm, accel_scale_sigma_ppm : float
        1-sigma of the scale factors left after calibration (initial sigma of the EKF's
        scale-factor states).
    gyro_misalignment_sigma_rad, accel_misalignment_sigma_rad : float
        1-sigma of each off-diagonal misalignment element left after calibration (rad).
        With the scale-factor sigmas they set the full-state EKF's noise of the
        rate- and acceleration-proportional sensor errors it has no states for
        (:func:`navcore.filters.ekf15_model.sensor_error_noise`); 0 leaves them out.
    kf_period_s : float
        Filter epoch interval (the paper: 0.5 s).
    gps_pos_sigma_m : (3,) ; gps_vel_sigma_m_per_s : (3,)
        GPS 1-sigma N, E, D when the receiver reports none.
    nhc_sigma_m_per_s : (2,)
        Non-holonomic constraint noise, lateral and vertical (vehicle frame).
    nhc_correlation_time_s : float
        Correlation time of the constraint's violations (s); the full-state EKF and the
        paper's filters apply the constraint every ``kf_period_s`` with the white-equivalent
        sigma
        (:func:`navcore.filters.measurements.nhc_white_equivalent_sigma`); 0 treats them as white.
    height_constraint_sigma_m, zupt_sigma_m_per_s : float
    maneuver_correlation_time_s : float
        Duration over which a scale-factor or misalignment error acts coherently (a turn, a
        braking: ~10 s); the EKF turns these errors into white noise of PSD
        ``sigma^2 |rate|^2 T`` with this ``T`` (:func:`navcore.filters.ekf15_model.sensor_error_noise`).
        0 leaves them out.
    zaru_sigma_rad_per_s : float
        1-sigma of the mean angular rate over one filter interval at rest beyond the white
        rate noise and quantization (rad/s): the angular vibration of an idling engine or a
        rocking platform not averaged out in ``kf_period_s``. The zero angular rate update
        adds it (root sum square) to ``sqrt(Q^2 / T + 3 Qz^2 / T^2)``
        (:meth:`zaru_sigma`). Default 2.5e-5 rad/s (5 deg/h).
    gate_probability : float
        Chi-square innovation gate probability.
    heading_speed_threshold_m_per_s : float
        GPS course over ground is used as a heading above this speed.
    static_detect_window_s : float
        Window of the rest detector (s).
    outage_threshold_s : float
        No fix for longer than this is a GPS outage (switch to feed-forward in ``combined``).
    gps_error_correlation_time_s : float
        Correlation time of the GPS position error (s): KF1's position noise
        (:meth:`kf1_position_psd`), the full-state EKF's inflation of the fixes' noise or
        the time constant of its GPS error states.
    gps_error_states : str
        Where the full-state EKF carries three GPS position error states (N, E, D;
        first-order Gauss-Markov with ``gps_error_correlation_time_s``; 18 or 24 states;
        [Groves] ch. 3 and 14, time-correlated measurement errors as additional
        states, the augmentation of Bryson and Henrikson 1968; :mod:`navcore.filters.ekf15`):
        ``"none"``; ``"smoother"`` (default: the forward pass of the ``smoother`` variant
        only); ``"all"`` (the ``ekf15`` variant too). Without them the fixes' noise is
        inflated to a white equivalent: right for a filter (conservative), wrong for the
        smoother, which then takes the inflated fixes as independent and, after an
        outage, pins the solution to the GPS error of the first fixes. The default keeps
        the white equivalent in ``ekf15`` because with the states its position sigma in
        GPS periods is ~20 % smaller (normalized errors closer to 1, but 3-sigma
        containment 0.949 instead of 1.0 on a simulated drive whose GPS error stays
        near 2.5 sigma for a minute: ``benchmarks/accuracy.py``).
    gps_error_correlated_fraction : float
        Fraction (0 to 1, dimensionless) of each fix's position variance that is
        time-correlated (atmosphere, orbit and clock, multipath: [Groves] §9.4) and
        carried by the GPS error states; the rest, ``1 - fraction``, is the white noise
        of each update (receiver tracking noise). Default 0.64: a correlated sigma of 0.8
        of the reported one (the built-in simulator's receiver: 1.2 m of 1.5 m).
    heading_sigma_rad : float
        1-sigma of a magnetometer heading measurement (COG heading sigma is derived from the
        GPS velocity noise and the speed).
    mechanization : str
        ``"full"`` or ``"paper"`` (:mod:`navcore.ins.strapdown`).
    height_constraint_grade : float
        1-sigma road grade (rise over run): the outage height constraint's sigma grows as
        ``sqrt(height_constraint_sigma_m^2 + (grade d)^2)`` with the distance ``d``
        travelled since the last fix (:func:`navcore.filters.measurements.height_constraint_sigma`);
        0 holds the last GPS height with a fixed sigma. Default 0.03: main roads are built
        with grades up to 5-6 %, and a held grade of 3 % over a 1.5 km outage is 45 m.
    scale_factor_states : bool
        Add gyro and accelerometer scale-factor states to the full-state EKF (``ekf15``,
        ``smoother``: 21 states instead of 15).
    kf2_accel_bias_states : bool
        An extension of the paper: give KF2 three accelerometer-bias states (11 states
        instead of the paper's 8; initial sigma ``accel_bias_sigma_m_per_s2``, driven by
        :meth:`accel_bias_psd`), fed back into the accelerometer compensation like the gyro
        drift. Off (the paper's KF2, the ``table2`` default) the accelerometer bias is
        folded into KF2's velocity noise (:meth:`kf2_velocity_psd`); on for an IMU the
        recording does not name (:meth:`generic_mems`), whose turn-on bias of up to
        0.3 m/s^2 the rest period sees only along gravity.
    imu_rotation_deg : (3,)
        Roll, pitch, yaw of the IMU in the vehicle frame (ZYX, deg).
    lever_arm_m : (3,)
        IMU to GPS antenna, body axes (m).
    nhc_point_m : (3,)
        IMU to the point where the non-holonomic constraint holds (a car's rear axle
        centre), vehicle axes (m). Zeros (the default): the IMU's own point, or, with
        ``estimate_mounting`` on a car, the point the data show
        (:func:`navcore.engine.prepare.nhc_point`).
    """

    # [noise]
    gyro_quantization_rad: np.ndarray
    gyro_white_noise_rad_per_sqrt_s: np.ndarray
    gyro_bias_instability_rad_per_s: np.ndarray
    gyro_rate_random_walk_rad_per_s_per_sqrt_s: np.ndarray
    gyro_rate_ramp_rad_per_s2: np.ndarray
    accel_quantization_m_per_s: np.ndarray
    accel_white_noise_m_per_s_per_sqrt_s: np.ndarray
    accel_bias_instability_m_per_s2: np.ndarray
    accel_random_walk_m_per_s2_per_sqrt_s: np.ndarray
    accel_rate_ramp_m_per_s3: np.ndarray
    bias_correlation_time_s: float = 300.0
    # [calibration]
    gyro_bias_rad_per_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_scale_ppm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_misalignment_rad: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    accel_bias_m_per_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_scale_ppm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_misalignment_rad: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    gyro_bias_sigma_rad_per_s: float = 5.0e-4
    accel_bias_sigma_m_per_s2: float = 2.0e-3 * G0_M_PER_S2
    gyro_scale_sigma_ppm: float = 1000.0
    accel_scale_sigma_ppm: float = 1000.0
    gyro_misalignment_sigma_rad: float = 1.0e-3
    accel_misalignment_sigma_rad: float = 1.0e-3
    # [filter]
    kf_period_s: float = 0.5
    gps_pos_sigma_m: np.ndarray = field(default_factory=lambda: np.array([2.0, 2.0, 4.0]))
    gps_vel_sigma_m_per_s: np.ndarray = field(default_factory=lambda: np.array([0.1, 0.1, 0.2]))
    nhc_sigma_m_per_s: np.ndarray = field(default_factory=lambda: np.array([0.1, 0.1]))
    nhc_correlation_time_s: float = 2.0
    height_constraint_sigma_m: float = 1.0
    zupt_sigma_m_per_s: float = 0.02
    maneuver_correlation_time_s: float = 10.0
    zaru_sigma_rad_per_s: float = 2.5e-5
    gate_probability: float = 0.9999
    heading_speed_threshold_m_per_s: float = 3.0
    static_detect_window_s: float = 1.0
    outage_threshold_s: float = 1.5
    gps_error_correlation_time_s: float = 60.0
    gps_error_states: str = "smoother"
    gps_error_correlated_fraction: float = 0.64
    heading_sigma_rad: float = 2.0 * DEG_TO_RAD
    mechanization: str = "full"
    height_constraint_grade: float = 0.03
    scale_factor_states: bool = False
    kf2_accel_bias_states: bool = False
    platform: str = "auto"
    noise_from_rest: bool = False
    gps_quality_sigmas: bool = False
    imu_time_offset_s: float = 0.0
    estimate_time_offset: bool = False
    estimate_mounting: bool = False
    initial_heading_deg: float = float("nan")
    gps_sigma_scale: float = 1.0
    # [mounting]
    imu_rotation_deg: np.ndarray = field(default_factory=lambda: np.zeros(3))
    lever_arm_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    nhc_point_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            shape = _SHAPES.get(f.name)
            if shape is not None:
                arr = np.array(v, dtype=np.float64)
                if arr.shape != shape:
                    raise ValueError(f"{f.name} must have shape {shape}, got {arr.shape}")
                if not np.all(np.isfinite(arr)):
                    raise ValueError(f"{f.name} must be finite")
                arr.setflags(write=False)
                object.__setattr__(self, f.name, arr)
            elif f.name == "mechanization":
                if v not in ("full", "paper"):
                    raise ValueError(f"mechanization must be 'full' or 'paper', got {v!r}")
            elif f.name == "gps_error_states":
                if v not in GPS_ERROR_STATES_CHOICES:
                    raise ValueError(f"gps_error_states must be one of "
                                     f"{', '.join(repr(c) for c in GPS_ERROR_STATES_CHOICES)}, got {v!r}")
            elif f.name == "platform":
                if v not in PLATFORMS:
                    raise ValueError(f"platform must be one of {', '.join(repr(c) for c in PLATFORMS)}, got {v!r}")
            elif f.name in ("scale_factor_states", "noise_from_rest", "gps_quality_sigmas", "estimate_time_offset",
                            "estimate_mounting", "kf2_accel_bias_states"):
                if not isinstance(v, (bool, np.bool_)):
                    raise ValueError(f"{f.name} must be true or false, got {v!r}")
                object.__setattr__(self, f.name, bool(v))
            elif f.name == "initial_heading_deg":
                if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                    raise ValueError(f"initial_heading_deg must be a number of degrees, got {v!r}")
                fv = float(v)
                if not (math.isnan(fv) or -360.0 <= fv <= 360.0):
                    raise ValueError("initial_heading_deg must be within [-360, 360] (or nan: unknown)")
                object.__setattr__(self, f.name, fv)
            else:
                fv = float(v)
                if not math.isfinite(fv):
                    raise ValueError(f"{f.name} must be finite")
                object.__setattr__(self, f.name, fv)
        for name in _NOISE_KEYS:
            if np.any(getattr(self, name) < 0.0):
                raise ValueError(f"{name} must be >= 0")
        for name in ("kf_period_s", "bias_correlation_time_s", "height_constraint_sigma_m",
                     "zupt_sigma_m_per_s", "zaru_sigma_rad_per_s", "static_detect_window_s", "outage_threshold_s",
                     "heading_sigma_rad", "gyro_bias_sigma_rad_per_s", "accel_bias_sigma_m_per_s2",
                     "gyro_scale_sigma_ppm", "accel_scale_sigma_ppm"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0")
        if self.gps_error_correlation_time_s < 0.0:
            raise ValueError("gps_error_correlation_time_s must be >= 0 (0: white GPS errors)")
        if not self.gps_sigma_scale > 0.0:
            raise ValueError("gps_sigma_scale must be > 0")
        if abs(self.imu_time_offset_s) > 10.0:
            raise ValueError("imu_time_offset_s must be within +-10 s")
        if self.nhc_correlation_time_s < 0.0:
            raise ValueError("nhc_correlation_time_s must be >= 0")
        if self.height_constraint_grade < 0.0:
            raise ValueError("height_constraint_grade must be >= 0")
        for name in ("gyro_misalignment_sigma_rad", "accel_misalignment_sigma_rad",
                     "maneuver_correlation_time_s"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0")
        if not 0.0 <= self.gps_error_correlated_fraction < 1.0:
            raise ValueError("gps_error_correlated_fraction must be in [0, 1)")
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError("gate_probability must be in (0, 1)")
        for name in ("gps_pos_sigma_m", "gps_vel_sigma_m_per_s", "nhc_sigma_m_per_s"):
            if np.any(getattr(self, name) <= 0.0):
                raise ValueError(f"{name} must be > 0")

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def from_profile(cls, profile="table2", **overrides) -> "FilterConfig":
        """Noise model from the Allan terms of an IMU profile, filter defaults otherwise.

        The profile's deterministic errors are *not* copied into ``[calibration]``: they are
        the unknown residuals the simulator applies; calibration is what a user measured.
        Their *size* sets the 1-sigma of the residuals the filters start with
        (``gyro_bias_sigma_rad_per_s``, ``accel_bias_sigma_m_per_s2``,
        ``gyro_scale_sigma_ppm``, ``accel_scale_sigma_ppm``): the root mean square over the
        three axes of the profile's bias and scale residuals (the level a user reads from
        the data sheet or a calibration report; the values and signs stay unknown).

        Parameters
        ----------
        profile : str or navcore.imu.profiles.ImuProfile
            Profile or its name (``"table2"``, ``"datasheet"``).
        **overrides
            Attribute values replacing the defaults.

        Returns
        -------
        FilterConfig
        """
        if isinstance(profile, str):
            from navcore.imu.profiles import get_profile

            profile = get_profile(profile)
        vals = {}
        for sensor in ("gyro", "accel"):
            coeffs = np.array([c.values_or_zero() for c in getattr(profile, sensor)])  # (3, 5)
            names = _GYRO_TERMS if sensor == "gyro" else _ACCEL_TERMS
            for j, name in enumerate(names):
                vals[name] = coeffs[:, j]

        def rms(a):
            return float(np.sqrt(np.mean(np.square(a))))

        vals["gyro_bias_sigma_rad_per_s"] = rms(profile.gyro_bias_rad_per_s)
        vals["accel_bias_sigma_m_per_s2"] = rms(profile.accel_bias_m_per_s2)
        vals["gyro_scale_sigma_ppm"] = rms(profile.gyro_scale_ppm)
        vals["accel_scale_sigma_ppm"] = rms(profile.accel_scale_ppm)
        off = ~np.eye(3, dtype=bool)
        vals["gyro_misalignment_sigma_rad"] = rms(np.asarray(profile.gyro_misalignment_rad)[off])
        vals["accel_misalignment_sigma_rad"] = rms(np.asarray(profile.accel_misalignment_rad)[off])
        vals.update(overrides)
        return cls(**vals)

    @classmethod
    def generic_mems(cls, **overrides) -> "FilterConfig":
        """The defaults for an IMU the recording does not name: a consumer-grade MEMS unit.

        What a recording from an unknown logger needs, sized for the consumer MEMS parts
        people carry (phones, hobby and automotive boards, the ADIS/BMI/ICM/MPU classes):

        - white noise 0.5 deg/sqrt(h) (gyro) and 0.1 m/s/sqrt(h) (accelerometer) as a floor,
          raised per axis to what the recording's own initial rest period shows
          (``noise_from_rest``: the scatter of its increments, :func:`navcore.engine.engine.
          rest_noise`);
        - bias instability 173 deg/h and 69 mm/s^2 (7.1 mg) over one hour: the generic
          consumer-MEMS values of KF-GINS's example configurations (i2Nav-WHU), 50 deg/h and
          20 mm/s^2, raised by ``sqrt(12)``, the bias random walk that these give over
          5 minutes (the ``datasheet`` and ``consumer`` profiles' correlation time) rather
          than over an hour. The filter's bias states are random walks of PSD
          ``2 B^2 / tau``; a consumer part in motion (temperature, vibration,
          g-sensitivity) moves its biases more than at rest. Measured with
          ``benchmarks/real_data.py`` on both real kits (KF-GINS's values -> these): the
          UAV's outage drift 36.3 -> 29.4 m, the walk's 1.79 -> 1.32 m. (Shortening ``tau`` to
          5 min instead gives the full-state EKF the same random walk, but the paper's KF1/KF2
          absorb the accelerometer bias as white noise of PSD ``2 tau B^2`` and then reject
          7 % of the UAV's fixes.)
        - turn-on biases up to 1 deg/s and 0.3 m/s^2, scale factors to 1 %,
          misalignments to 1 mrad (initial sigmas; the rest period measures the gyro bias);
          the scale factors carried as states by ``ekf15`` / ``smoother`` (21 states: a 1 %
          gyro scale error is 3.6 deg of heading per full turn);
        - GNSS errors white at the receiver's own sigma (no correlation time): a fix's
          reported or quality-derived sigma (``/gps/fix`` covariance, set by ingest from the
          receiver's accuracy fields or fix quality) already holds its error, and an
          averaging model of correlated errors deweights RTK fixes by an order of magnitude;
        - the fix-quality sigmas of ingest (RTK fixed centimetres ...; ``gps_quality_sigmas``)
          where the receiver reports none;
        - the IMU-to-GNSS time offset estimated from the data (``estimate_time_offset``,
          :mod:`navcore.engine.timing`) and applied;
        - a car's residual mounting yaw and pitch estimated from the data
          (``estimate_mounting``, :func:`navcore.engine.prepare.mounting_residual`) and applied;
        - ``platform = "auto"``: the constraints that hold for the platform the GNSS track
          shows (:func:`navcore.engine.preprocess.detect_platform`).

        ``insgps process`` uses these when neither a configuration nor the recording names
        the IMU (a BP3010 capture takes the paper's ``table2`` profile).
        """
        deg = DEG_TO_RAD
        vals = cls.from_profile("table2")._values()
        vals.update(
            gyro_quantization_rad=np.zeros(3),
            gyro_white_noise_rad_per_sqrt_s=np.full(3, 0.5 * deg / 60.0),
            gyro_bias_instability_rad_per_s=np.full(3, GENERIC_GYRO_BIAS_INSTABILITY_DEG_PER_H * deg / 3600.0),
            gyro_rate_random_walk_rad_per_s_per_sqrt_s=np.zeros(3),
            gyro_rate_ramp_rad_per_s2=np.zeros(3),
            accel_quantization_m_per_s=np.zeros(3),
            accel_white_noise_m_per_s_per_sqrt_s=np.full(3, 0.1 / 60.0),
            accel_bias_instability_m_per_s2=np.full(3, GENERIC_ACCEL_BIAS_INSTABILITY_M_PER_S2),
            accel_random_walk_m_per_s2_per_sqrt_s=np.zeros(3),
            accel_rate_ramp_m_per_s3=np.zeros(3),
            bias_correlation_time_s=3600.0,
            noise_from_rest=True,
            gyro_bias_sigma_rad_per_s=1.0 * deg,
            accel_bias_sigma_m_per_s2=0.3,
            gyro_scale_sigma_ppm=10000.0,
            accel_scale_sigma_ppm=10000.0,
            gyro_misalignment_sigma_rad=1.0e-3,
            accel_misalignment_sigma_rad=1.0e-3,
            gps_pos_sigma_m=np.array([2.5, 2.5, 5.0]),
            gps_vel_sigma_m_per_s=np.array([0.1, 0.1, 0.2]),
            gps_error_correlation_time_s=0.0,
            gps_error_states="none",
            platform="auto",
            gps_quality_sigmas=True,
            scale_factor_states=True,
            kf2_accel_bias_states=True,
            estimate_time_offset=True,
            estimate_mounting=True,
        )
        vals.update(overrides)
        return cls(**vals)

    @classmethod
    def from_dict(cls, d: dict, base: "FilterConfig | None" = None) -> "FilterConfig":
        """Configuration from a parsed TOML document (sections of ``docs/config.md``).

        Parameters
        ----------
        d : dict
            ``{"noise": {...}, "calibration": {...}, "filter": {...}, "mounting": {...}}``;
            any section may be missing.
        base : FilterConfig, optional
            Values for the missing keys (default :meth:`from_profile` ``("table2")``).

        Returns
        -------
        FilterConfig

        Raises
        ------
        ValueError
            Unknown section or key (the message names it), or a bad value.
        """
        base = cls.from_profile("table2") if base is None else base
        vals = base._values()
        for section, body in d.items():
            if section not in SECTIONS:
                raise ValueError(f"unknown config section [{section}] (known: {', '.join(SECTIONS)})")
            if not isinstance(body, dict):
                raise ValueError(f"config section [{section}] must be a table")
            for key, v in body.items():
                if key not in SECTIONS[section]:
                    raise ValueError(f"unknown config key {section}.{key}")
                if _has_bool(v) and not isinstance(vals[key], (bool, np.bool_)):
                    # TOML's true/false are not numbers (Python would take true as 1.0)
                    raise ValueError(f"config key {section}.{key}: expected a number, got {v!r}")
                vals[key] = v
        return cls(**vals)

    def to_dict(self) -> dict:
        """The configuration as TOML-ready nested dicts (inverse of :meth:`from_dict`).

        Returns
        -------
        dict
            ``{section: {key: float | str | list}}``.
        """
        out: dict = {}
        for section, keys in SECTIONS.items():
            body = {}
            for k in keys:
                v = getattr(self, k)
                body[k] = v.tolist() if isinstance(v, np.ndarray) else v
            out[section] = body
        return out

    def replace(self, **changes) -> "FilterConfig":
        """A copy with some attributes changed."""
        vals = self._values()
        vals.update(changes)
        return type(self)(**vals)

    def _values(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    # --- derived quantities ---------------------------------------------------------------
    @property
    def beta_per_s(self) -> float:
        """Gauss-Markov parameter ``beta = 1 / bias_correlation_time_s`` (1/s)."""
        return 1.0 / self.bias_correlation_time_s

    def gyro_arw_psd(self) -> np.ndarray:
        """PSD of the white rate noise driving the attitude error, ``Q_g^2`` (rad^2/s), (3,)."""
        return self.gyro_white_noise_rad_per_sqrt_s**2

    def accel_vrw_psd(self) -> np.ndarray:
        """PSD of the white acceleration noise, ``Q_a^2`` (m^2/s^3), (3,)."""
        return self.accel_white_noise_m_per_s_per_sqrt_s**2

    def gyro_drift_sigma(self) -> np.ndarray:
        """Steady-state sigma of the Gauss-Markov gyro drift, ``B_g`` (rad/s), (3,)."""
        return self.gyro_bias_instability_rad_per_s.copy()

    def gyro_drift_psd(self) -> np.ndarray:
        """PSD driving the gyro drift states, ``2 beta B_g^2 + K_g^2`` (rad^2/s^3), (3,).

        An axis with neither B nor K gets a floor of ``(1e-3 Q_g)^2 beta`` so that its drift
        stays (weakly) observable instead of frozen.
        """
        q = 2.0 * self.beta_per_s * self.gyro_bias_instability_rad_per_s**2
        q = q + self.gyro_rate_random_walk_rad_per_s_per_sqrt_s**2
        floor = (1e-3 * self.gyro_white_noise_rad_per_sqrt_s) ** 2 * self.beta_per_s
        return np.maximum(q, floor)

    def accel_bias_sigma(self) -> np.ndarray:
        """Steady-state sigma of the Gauss-Markov accelerometer bias, ``B_a`` (m/s^2), (3,)."""
        return self.accel_bias_instability_m_per_s2.copy()

    def accel_bias_psd(self) -> np.ndarray:
        """PSD driving accelerometer-bias states, ``2 beta B_a^2 + K_a^2`` (m^2/s^5), (3,)."""
        q = 2.0 * self.beta_per_s * self.accel_bias_instability_m_per_s2**2
        return q + self.accel_random_walk_m_per_s2_per_sqrt_s**2

    def kf2_accel_bias_psd(self) -> np.ndarray:
        """PSD driving KF2's accelerometer-bias states (:attr:`kf2_accel_bias_states`):
        :meth:`accel_bias_psd`, or zero for the paper's eight-state KF2, (3,) m^2/s^5."""
        return self.accel_bias_psd() if self.kf2_accel_bias_states else np.zeros(3)

    def kf2_velocity_psd(self) -> np.ndarray:
        """PSD of the velocity-error noise of KF2, (3,) m^2/s^3.

        ``Q_a^2 + 2 tau B_a^2 + K_a^2 tau^2 / 3``: white noise plus the low-frequency
        equivalent of the Gauss-Markov accelerometer bias, ``2 tau B_a^2``, and of the random
        walk over one correlation time (the paper's KF2 has no accelerometer-bias states).
        The same with :attr:`kf2_accel_bias_states`: KF2's velocity states are zeroed at every
        feedback while KF1 owns the velocity, and with the white noise alone the extended KF2
        turned overconfident on the real kits (78 of 670 fixes rejected on the UAV flight, 13
        of 134 on the walk, against 0 with this noise). Body axes are not NED axes, so the
        maximum over the three body axes is used for N, E and D.
        """
        tau = self.bias_correlation_time_s
        ba = self.accel_bias_instability_m_per_s2
        ka = self.accel_random_walk_m_per_s2_per_sqrt_s
        q = self.accel_vrw_psd() + 2.0 * tau * ba**2 + ka**2 * tau**2 / 3.0
        return np.full(3, q.max())

    def kf1_accel_psd(self) -> np.ndarray:
        """PSD of the white acceleration driving KF1's velocity error, (3,) m^2/s^3.

        KF1 (``dp' = dv``, ``dv' = w``) has neither attitude nor bias states, so ``w``
        absorbs the accelerometer errors (:meth:`kf2_velocity_psd`) plus the acceleration
        error ``g0 psi`` of the tilt that the gyro drift builds over one correlation time,
        ``psi = sqrt(B_g^2 + K_g^2 tau / 3) tau``, as a white sequence over one filter
        interval: ``(g0 psi)^2 kf_period_s``.
        """
        tau = self.bias_correlation_time_s
        bg = np.sqrt(self.gyro_bias_instability_rad_per_s**2
                     + self.gyro_rate_random_walk_rad_per_s_per_sqrt_s**2 * tau / 3.0).max()
        tilt = bg * tau
        return self.kf2_velocity_psd() + (G0_M_PER_S2 * tilt) ** 2 * self.kf_period_s

    def kf1_position_psd(self) -> np.ndarray:
        """PSD of KF1's position noise, ``2 sigma_gps^2 / tau_gps`` (m^2/s), (3,).

        GPS position errors are time-correlated (multipath, atmosphere: first-order
        Gauss-Markov of ``gps_error_correlation_time_s``); a filter that averages the fixes
        as white noise becomes overconfident. This white position noise keeps the position
        covariance at the level of the correlated error: ``2 sigma^2 / tau`` is the driving
        PSD of a Gauss-Markov process of sigma ``sigma`` and time constant ``tau``.
        """
        if self.gps_error_correlation_time_s <= 0.0:
            return np.zeros(3)
        return 2.0 * self.gps_pos_sigma_m**2 / self.gps_error_correlation_time_s

    def gyro_increment_variance(self, dt: float) -> np.ndarray:
        """Variance of one gyro angle increment at rest over ``dt`` (rad^2), (3,).

        ``Q^2 dt + 3 Qz^2`` (white rate plus white-angle quantization, IEEE 952 Annex C).
        """
        return self.gyro_white_noise_rad_per_sqrt_s**2 * dt + 3.0 * self.gyro_quantization_rad**2

    def zaru_sigma(self, interval_s: float) -> np.ndarray:
        """1-sigma of the mean gyro rate over ``interval_s`` at rest (rad/s), (3,).

        ``sqrt(gyro_increment_variance(T) / T^2 + zaru_sigma_rad_per_s^2)``: the white rate
        noise and the quantization of the summed increment (IEEE 952 Annex C) plus the
        vibration allowance; the noise of the zero angular rate update.
        """
        T = float(interval_s)
        return np.sqrt(self.gyro_increment_variance(T) / (T * T) + self.zaru_sigma_rad_per_s**2)

    def accel_increment_variance(self, dt: float) -> np.ndarray:
        """Variance of one velocity increment at rest over ``dt`` ((m/s)^2), (3,)."""
        return self.accel_white_noise_m_per_s_per_sqrt_s**2 * dt + 3.0 * self.accel_quantization_m_per_s**2

    def C_vb(self) -> np.ndarray:
        """Mounting rotation body -> vehicle from ``imu_rotation_deg`` (3, 3).

        ``imu_rotation_deg`` is the IMU's (roll, pitch, yaw) in the vehicle frame, i.e.
        ``C_vb = Rz(yaw) Ry(pitch) Rx(roll)``.
        """
        from navcore.ins.rotations import dcm_from_euler

        r, p, y = self.imu_rotation_deg * DEG_TO_RAD
        return dcm_from_euler(r, p, y)


_GYRO_TERMS = (
    "gyro_quantization_rad",
    "gyro_white_noise_rad_per_sqrt_s",
    "gyro_bias_instability_rad_per_s",
    "gyro_rate_random_walk_rad_per_s_per_sqrt_s",
    "gyro_rate_ramp_rad_per_s2",
)
_ACCEL_TERMS = (
    "accel_quantization_m_per_s",
    "accel_white_noise_m_per_s_per_sqrt_s",
    "accel_bias_instability_m_per_s2",
    "accel_random_walk_m_per_s2_per_sqrt_s",
    "accel_rate_ramp_m_per_s3",
)
_NOISE_KEYS = _GYRO_TERMS + _ACCEL_TERMS

#: TOML sections and their keys (``docs/config.md``).
SECTIONS: dict[str, tuple[str, ...]] = {
    "noise": _NOISE_KEYS + ("bias_correlation_time_s", "noise_from_rest"),
    "calibration": (
        "gyro_bias_rad_per_s",
        "gyro_scale_ppm",
        "gyro_misalignment_rad",
        "accel_bias_m_per_s2",
        "accel_scale_ppm",
        "accel_misalignment_rad",
        "gyro_bias_sigma_rad_per_s",
        "accel_bias_sigma_m_per_s2",
        "gyro_scale_sigma_ppm",
        "accel_scale_sigma_ppm",
        "gyro_misalignment_sigma_rad",
        "accel_misalignment_sigma_rad",
    ),
    "filter": (
        "kf_period_s",
        "gps_pos_sigma_m",
        "gps_vel_sigma_m_per_s",
        "nhc_sigma_m_per_s",
        "nhc_correlation_time_s",
        "height_constraint_sigma_m",
        "zupt_sigma_m_per_s",
        "maneuver_correlation_time_s",
        "zaru_sigma_rad_per_s",
        "gate_probability",
        "heading_speed_threshold_m_per_s",
        "static_detect_window_s",
        "outage_threshold_s",
        "gps_error_correlation_time_s",
        "gps_error_states",
        "gps_error_correlated_fraction",
        "heading_sigma_rad",
        "mechanization",
        "height_constraint_grade",
        "scale_factor_states",
        "kf2_accel_bias_states",
        "platform",
        "gps_quality_sigmas",
        "imu_time_offset_s",
        "estimate_time_offset",
        "estimate_mounting",
        "initial_heading_deg",
        "gps_sigma_scale",
    ),
    "mounting": ("imu_rotation_deg", "lever_arm_m", "nhc_point_m"),
}

_SHAPES: dict[str, tuple[int, ...]] = {name: (3,) for name in _NOISE_KEYS}
_SHAPES.update(
    gyro_bias_rad_per_s=(3,),
    gyro_scale_ppm=(3,),
    gyro_misalignment_rad=(3, 3),
    accel_bias_m_per_s2=(3,),
    accel_scale_ppm=(3,),
    accel_misalignment_rad=(3, 3),
    gps_pos_sigma_m=(3,),
    gps_vel_sigma_m_per_s=(3,),
    nhc_sigma_m_per_s=(2,),
    imu_rotation_deg=(3,),
    lever_arm_m=(3,),
    nhc_point_m=(3,),
)
