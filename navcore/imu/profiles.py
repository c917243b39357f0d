"""IMU error profiles: the five Allan-variance terms per sensor axis plus the deterministic
errors (bias, scale factor, axis misalignment).

Two profiles:

``table2``
    The stochastic coefficients identified by Allan variance for the BEC BP3010 in Tran
    Duc-Tan, Fortier, Huynh (REV Journal 2011), section 5.1, Table II, copied digit for digit
    (the paper writes decimal commas: "1,504 x 10^-6" is 1.504e-6). ``None`` where the table
    has the "x" mark ("the sensor lacks the error or this error is much smaller than the
    others").  The deterministic part is not in the paper: the paper removes it by a
    rate-table calibration (section 5.2) and by the 60 s static period at the start of the
    drive (section 6).  The values here are the *residuals* such a calibration plausibly
    leaves, chosen and justified below (:data:`TABLE2_RESIDUALS_NOTE`).

``datasheet``
    A profile built from the manufacturer's data sheets of the BP3010's sensors: Analog
    Devices ADXRS300 (yaw-rate gyro, data sheet Rev. B) and ADXL210E (dual-axis
    accelerometer, data sheet Rev. 0), converted to the five-term form; see
    :data:`DATASHEET_NOTE` for each number, its source and the conversion.

Units (Table II): gyro ``Qz`` rad, ``Q`` rad/sqrt(s), ``B`` rad/s, ``K`` rad/s/sqrt(s),
``R`` rad/s^2; accelerometer ``Qz`` m/s, ``Q`` m/s/sqrt(s), ``B`` m/s^2,
``K`` m/s^2/sqrt(s), ``R`` m/s^3.  The Allan variance of each term (IEEE Std 952-1997,
Annex C) is

.. math::

    \\sigma^2(\\tau) = \\frac{3 Q_z^2}{\\tau^2} + \\frac{Q^2}{\\tau}
        + \\frac{2\\ln 2}{\\pi} B^2 + \\frac{K^2 \\tau}{3} + \\frac{R^2 \\tau^2}{2}.

Deterministic error model convention (shared with :mod:`navcore.imu.model`): the measured
rate is ``omega_meas = (I + diag(scale_ppm * 1e-6) + M) @ omega_true + bias``, ``M`` the
misalignment matrix with a zero diagonal (element ``M[i, j]`` couples true axis ``j`` into
measured axis ``i``, in rad, small-angle).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from navcore.ins.units import DEG_TO_RAD, G0_M_PER_S2, MG_TO_M_PER_S2, UG_TO_M_PER_S2

__all__ = [
    "AllanCoeffs",
    "ImuProfile",
    "PROFILES",
    "get_profile",
    "TABLE2_GYRO",
    "TABLE2_ACCEL",
    "TABLE2_RESIDUALS_NOTE",
    "DATASHEET_NOTE",
]

TERM_NAMES: tuple[str, ...] = ("Qz", "Q", "B", "K", "R")


@dataclass(frozen=True)
class AllanCoeffs:
    """The five Allan-variance noise coefficients of one sensor axis (Table II).

    Each is a float (in the units of Table II, see the module docstring) or ``None`` for
    the paper's "x": the term is absent or not resolvable.

    Attributes
    ----------
    Qz : float or None
        Quantization noise (rad or m/s); Allan deviation ``sqrt(3) Qz / tau``.
    Q : float or None
        White noise on rate, i.e. angle / velocity random walk (rad/sqrt(s) or
        m/s/sqrt(s)); Allan deviation ``Q / sqrt(tau)``.
    B : float or None
        Flicker noise / bias instability (rad/s or m/s^2); flat Allan floor
        ``sqrt(2 ln 2 / pi) B = 0.664 B``.
    K : float or None
        Rate random walk (rad/s/sqrt(s) or m/s^2/sqrt(s)); ``K sqrt(tau / 3)``.
    R : float or None
        Rate ramp / trend (rad/s^2 or m/s^3); ``R tau / sqrt(2)``.
    """

    Qz: float | None = None
    Q: float | None = None
    B: float | None = None
    K: float | None = None
    R: float | None = None

    def __post_init__(self) -> None:
        for name in TERM_NAMES:
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"Allan coefficient {name} must be a finite value >= 0 or None, got {v!r}")

    def as_array(self) -> np.ndarray:
        """Coefficients as a ``(5,)`` float array in the order Qz, Q, B, K, R; NaN for None."""
        return np.array([np.nan if getattr(self, n) is None else float(getattr(self, n)) for n in TERM_NAMES])

    def values_or_zero(self) -> np.ndarray:
        """Coefficients as a ``(5,)`` float array, 0.0 where the term is absent (None)."""
        return np.nan_to_num(self.as_array(), nan=0.0)


def _ro(a) -> np.ndarray:
    arr = np.array(a, dtype=np.float64)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class ImuProfile:
    """Complete error description of a 3-gyro / 3-accelerometer IMU.

    Attributes
    ----------
    name : str
        Key in :data:`PROFILES`.
    gyro, accel : tuple of three AllanCoeffs
        Stochastic terms per body axis x, y, z (Table II units).
    gyro_bias_rad_per_s : (3,) ndarray
        Constant gyro bias, rad/s.
    accel_bias_m_per_s2 : (3,) ndarray
        Constant accelerometer bias, m/s^2.
    gyro_scale_ppm, accel_scale_ppm : (3,) ndarray
        Scale-factor errors, ppm (measured = (1 + ppm 1e-6) true on the diagonal).
    gyro_misalignment_rad, accel_misalignment_rad : (3, 3) ndarray
        Small-angle axis misalignment / cross-coupling, rad, zero diagonal.
    bias_instability_tau_s : float
        Longest correlation time (s) of the Gauss-Markov sum that synthesizes the flicker
        term ``B`` (:func:`navcore.imu.noise.flicker_components`): the synthesized Allan
        deviation floor is flat within 5 % from 30 sample periods to ``tau / 3``.
    description : str
        One line for humans (CLI ``--imu-profile`` help, reports).
    """

    name: str
    gyro: tuple[AllanCoeffs, AllanCoeffs, AllanCoeffs]
    accel: tuple[AllanCoeffs, AllanCoeffs, AllanCoeffs]
    gyro_bias_rad_per_s: np.ndarray
    accel_bias_m_per_s2: np.ndarray
    gyro_scale_ppm: np.ndarray
    accel_scale_ppm: np.ndarray
    gyro_misalignment_rad: np.ndarray
    accel_misalignment_rad: np.ndarray
    bias_instability_tau_s: float
    description: str = field(default="")

    def __post_init__(self) -> None:
        for name in ("gyro", "accel"):
            axes = getattr(self, name)
            if len(axes) != 3 or not all(isinstance(c, AllanCoeffs) for c in axes):
                raise ValueError(f"{name} must be three AllanCoeffs (x, y, z)")
        for name, shape in (
            ("gyro_bias_rad_per_s", (3,)),
            ("accel_bias_m_per_s2", (3,)),
            ("gyro_scale_ppm", (3,)),
            ("accel_scale_ppm", (3,)),
            ("gyro_misalignment_rad", (3, 3)),
            ("accel_misalignment_rad", (3, 3)),
        ):
            arr = _ro(getattr(self, name))
            if arr.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
            if shape == (3, 3) and np.any(np.diag(arr) != 0.0):
                raise ValueError(f"{name} must have a zero diagonal (scale factors are separate)")
            object.__setattr__(self, name, arr)
        if not (self.bias_instability_tau_s > 0.0):
            raise ValueError("bias_instability_tau_s must be > 0")


# --------------------------------------------------------------------------------------
# table2: the paper's Table II
# --------------------------------------------------------------------------------------

#: Table II, gyros X, Y, Z (rad, rad/sqrt(s), rad/s, rad/s/sqrt(s), rad/s^2).
TABLE2_GYRO: tuple[AllanCoeffs, AllanCoeffs, AllanCoeffs] = (
    AllanCoeffs(Qz=1.504e-6, Q=1.368e-5, B=None, K=5.617e-7, R=None),
    AllanCoeffs(Qz=1.655e-6, Q=1.517e-5, B=5.315e-6, K=None, R=None),
    AllanCoeffs(Qz=1.668e-6, Q=1.535e-5, B=5.556e-6, K=4.892e-7, R=None),
)

#: Table II, accelerometers x, y, z (m/s, m/s/sqrt(s), m/s^2, m/s^2/sqrt(s), m/s^3).
TABLE2_ACCEL: tuple[AllanCoeffs, AllanCoeffs, AllanCoeffs] = (
    AllanCoeffs(Qz=1.352e-5, Q=4.734e-5, B=4.155e-5, K=1.161e-5, R=None),
    AllanCoeffs(Qz=1.400e-5, Q=5.169e-5, B=4.713e-5, K=7.588e-6, R=5.0685e-7),
    AllanCoeffs(Qz=1.339e-5, Q=5.688e-5, B=4.025e-5, K=9.197e-6, R=7.4025e-7),
)

TABLE2_RESIDUALS_NOTE = """\
Deterministic residuals of the table2 profile (not given in the paper; chosen):
- gyro bias (0.010, -0.008, 0.012) deg/s = (1.75, -1.40, 2.09)e-4 rad/s.  A lab rate-table
  calibration cannot remove the turn-on to turn-on bias repeatability of a MEMS gyro; a
  residual of 0.01 deg/s (36 deg/h) is of the order of the in-run drift the paper's KF2
  models as gyro drift states, and large enough that the filter has something to estimate.
- accel bias (1.5, -1.0, 2.0) mg = (0.0147, -0.0098, 0.0196) m/s^2: the residual of a multi-position calibration repeated at another power-on
  and temperature (the ADXL210E 0 g level drifts by mg per degree).
- gyro scale (800, -600, 500) ppm, accel scale (1000, -700, 600) ppm: rate-table scale
  calibration of an analog MEMS gyro is limited by temperature (sensitivity drifts with
  temperature); a few hundred ppm is what remains.  Kept above 200 ppm so that a
  calibration test (recover within 200 ppm) is not trivially passed by doing nothing.
- misalignment 0.3 to 1.0 mrad off-diagonal: the residual of mounting three single-axis
  sensor boards in a housing after a calibration with a fixture flat to ~0.05 deg.
- bias_instability_tau_s = 10000 s: the paper gives no upper corner of the flicker floor;
  the synthesized floor stays flat (within 5 %) up to ~3300 s averaging time, longer than the averaging
  times a few-hour static test resolves.
"""

_TABLE2 = ImuProfile(
    name="table2",
    gyro=TABLE2_GYRO,
    accel=TABLE2_ACCEL,
    gyro_bias_rad_per_s=np.array([0.010, -0.008, 0.012]) * DEG_TO_RAD,
    accel_bias_m_per_s2=np.array([1.5, -1.0, 2.0]) * MG_TO_M_PER_S2,
    gyro_scale_ppm=np.array([800.0, -600.0, 500.0]),
    accel_scale_ppm=np.array([1000.0, -700.0, 600.0]),
    gyro_misalignment_rad=np.array(
        [[0.0, 0.5e-3, -0.3e-3], [-0.4e-3, 0.0, 0.8e-3], [0.6e-3, -1.0e-3, 0.0]]
    ),
    accel_misalignment_rad=np.array(
        [[0.0, -0.6e-3, 0.4e-3], [0.3e-3, 0.0, -0.5e-3], [-0.8e-3, 0.7e-3, 0.0]]
    ),
    bias_instability_tau_s=10_000.0,
    description="BP3010 noise of the paper's Table II, calibration residuals as deterministic errors",
)


# --------------------------------------------------------------------------------------
# datasheet: ADXRS300 + ADXL210E
# --------------------------------------------------------------------------------------

# Rate noise density of the ADXRS300 (data sheet Rev. B, "Rate Noise Density", 25 C):
# 0.1 deg/s/sqrt(Hz).  The white-noise coefficient Q of IEEE 952 (sigma^2 = Q^2/tau) is taken
# equal to the density, the conversion Analog Devices itself uses between "rate noise
# density" and "angle random walk" (0.1 deg/s/sqrt(Hz) = 6 deg/sqrt(h)).
_ADXRS300_NOISE_DENSITY_DEG_PER_S_PER_SQRT_HZ = 0.1
# ADXL210E (data sheet Rev. 0): "The typical noise floor is 200 ug/sqrt(Hz)".
_ADXL210E_NOISE_DENSITY_UG_PER_SQRT_HZ = 200.0

DATASHEET_NOTE = """\
datasheet profile, number by number:
- gyro Q = 0.1 deg/s/sqrt(Hz) (ADXRS300 rate noise density, 25 C) = 1.745e-3 rad/sqrt(s),
  Q taken equal to the density (Analog Devices' density <-> angle random walk convention).
- accel Q = 200 ug/sqrt(Hz) (ADXL210E typical noise floor) = 1.961e-3 m/s/sqrt(s).
- Qz None: both sensors are analog (voltage / duty-cycle output); the quantization that
  exists is the BP3010's own int16 LSB, applied by navcore.imu.model, not a sensor term.
- B, K, R: the data sheets specify no in-run bias stability, rate random walk or trend.
  B is set to an assumed 50 deg/h (gyro) and 1 mg (accel), the order of magnitude of
  published Allan floors of this sensor generation; K and R None.  These two B values are
  assumptions, not data-sheet figures.
- deterministic: the data-sheet tolerances are large (ADXRS300 sensitivity 5 mV/deg/s with
  an initial tolerance of +-8 %; ADXL210E 4 %/g duty-cycle sensitivity, 0 g at 50 % duty
  cycle, with offsets of a sizeable fraction of a g and alignment/transverse errors of the
  order of 1 deg / 2 %).  A navigation module ships with them trimmed, so the profile uses
  a residual of a fraction of each tolerance: gyro bias (0.2, -0.15, 0.25) deg/s, gyro scale
  (0.5, -0.4, 0.3) %, accel bias (20, -15, 25) mg, accel scale (0.6, -0.5, 0.4) %,
  misalignment up to ~5 mrad (0.3 deg).
- bias_instability_tau_s = 1000 s.
"""

_DATASHEET = ImuProfile(
    name="datasheet",
    gyro=tuple(
        AllanCoeffs(
            Qz=None,
            Q=_ADXRS300_NOISE_DENSITY_DEG_PER_S_PER_SQRT_HZ * DEG_TO_RAD,
            B=50.0 * DEG_TO_RAD / 3600.0,
            K=None,
            R=None,
        )
        for _ in range(3)
    ),
    accel=tuple(
        AllanCoeffs(
            Qz=None,
            Q=_ADXL210E_NOISE_DENSITY_UG_PER_SQRT_HZ * UG_TO_M_PER_S2,
            B=1.0 * MG_TO_M_PER_S2,
            K=None,
            R=None,
        )
        for _ in range(3)
    ),
    gyro_bias_rad_per_s=np.array([0.2, -0.15, 0.25]) * DEG_TO_RAD,
    accel_bias_m_per_s2=np.array([20.0, -15.0, 25.0]) * MG_TO_M_PER_S2,
    gyro_scale_ppm=np.array([5000.0, -4000.0, 3000.0]),
    accel_scale_ppm=np.array([6000.0, -5000.0, 4000.0]),
    gyro_misalignment_rad=np.array(
        [[0.0, 3.0e-3, -2.0e-3], [-2.5e-3, 0.0, 4.0e-3], [3.5e-3, -5.0e-3, 0.0]]
    ),
    accel_misalignment_rad=np.array(
        [[0.0, -4.0e-3, 2.5e-3], [3.0e-3, 0.0, -3.5e-3], [-5.0e-3, 4.5e-3, 0.0]]
    ),
    bias_instability_tau_s=1000.0,
    description="ADXRS300 / ADXL210E data-sheet noise densities, trimmed-module deterministic errors",
)

assert abs(_DATASHEET.accel[0].Q - 200e-6 * G0_M_PER_S2) < 1e-15

#: The ``consumer`` profile: a consumer-grade MEMS unit (phone, hobby or automotive board)
#: at the limits the real-data work names: turn-on biases up to ~1 deg/s and ~0.3 m/s^2,
#: scale factors up to ~1 %, misalignments ~1 mrad; white noise 0.3 deg/sqrt(h) and
#: 0.1 m/s/sqrt(h) (MPU/ICM/BMI-class data sheets: 0.005-0.01 deg/s/sqrt(Hz), 100-300
#: ug/sqrt(Hz)), bias instability 20 deg/h and 0.5 mg over 300 s. The simulator adds the
#: engine vibration of its scenarios on top.
_CONSUMER = ImuProfile(
    name="consumer",
    gyro=tuple(AllanCoeffs(Qz=None, Q=0.3 * DEG_TO_RAD / 60.0, B=20.0 * DEG_TO_RAD / 3600.0, K=None, R=None)
               for _ in range(3)),
    accel=tuple(AllanCoeffs(Qz=None, Q=0.1 / 60.0, B=0.5 * MG_TO_M_PER_S2, K=None, R=None) for _ in range(3)),
    gyro_bias_rad_per_s=np.array([0.8, -1.0, 0.6]) * DEG_TO_RAD,
    accel_bias_m_per_s2=np.array([0.25, -0.3, 0.2]),
    gyro_scale_ppm=np.array([8000.0, -10000.0, 6000.0]),
    accel_scale_ppm=np.array([7000.0, -9000.0, 10000.0]),
    gyro_misalignment_rad=np.array([[0.0, 1.0e-3, -0.8e-3], [-0.9e-3, 0.0, 1.0e-3], [0.7e-3, -1.0e-3, 0.0]]),
    accel_misalignment_rad=np.array([[0.0, -1.0e-3, 0.6e-3], [0.8e-3, 0.0, -0.9e-3], [-1.0e-3, 0.9e-3, 0.0]]),
    bias_instability_tau_s=300.0,
    description="consumer MEMS at the real-data limits: 1 deg/s and 0.3 m/s^2 turn-on biases, 1 % scale factors",
)

PROFILES: dict[str, ImuProfile] = {p.name: p for p in (_TABLE2, _DATASHEET, _CONSUMER)}


def get_profile(name: str) -> ImuProfile:
    """Return the IMU profile called ``name``.

    Parameters
    ----------
    name : str
        One of the keys of :data:`PROFILES` (``"table2"``, ``"datasheet"``, ``"consumer"``).

    Raises
    ------
    ValueError
        If ``name`` is not a known profile; the message lists the valid names.
    """
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(
            f"unknown IMU profile {name!r}; valid profiles: {', '.join(sorted(PROFILES))}"
        ) from None
