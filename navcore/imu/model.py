"""IMU measurement model: deterministic errors (bias, scale factor, axis misalignment),
the stochastic Allan terms, and the logger's int16 quantization with residual carry.

Measurement equation (the convention of :mod:`navcore.imu.profiles`), per sample of
period ``dt``:

.. math::

    \\Delta\\tilde\\theta = (I + \\mathrm{diag}(s_g 10^{-6}) + M_g)\\,\\Delta\\theta
        + b_g\\,dt + n_g, \\qquad
    \\Delta\\tilde v = (I + \\mathrm{diag}(s_a 10^{-6}) + M_a)\\,\\Delta v
        + b_a\\,dt + n_a

with ``s`` the scale-factor errors (ppm), ``M`` the small-angle misalignment matrices
(zero diagonal, ``M[i, j]`` couples true axis ``j`` into measured axis ``i``), ``b`` the
constant biases (rad/s, m/s^2) and ``n`` the five Allan terms of IEEE Std 952-1997
synthesized by :func:`navcore.imu.noise.imu_noise`.  This is the first-order (small error)
form of the usual ``(I + S)(I + M)`` model (Groves, "Principles of GNSS, Inertial, and
Multisensor Integrated Navigation Systems", 2nd ed., 2013, eq. 4.16-4.17): products of
ppm-level and mrad-level terms (below 1e-6 relative) are dropped.

The output stage (:func:`quantize`) models a logger that reports integer counts and keeps
the fractional remainder for the next sample, so the running sum of counts follows the
running sum of the input to within one LSB: the quantization error of the accumulated
angle is bounded and (for a busy signal) uniform, which is the quantization-noise Allan
term ``Qz = LSB / sqrt(12)`` (IEEE Std 952-1997, Annex C.2; Savage, "Strapdown Analytics",
2nd ed., 2007, §8.1).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from navcore.imu.profiles import ImuProfile
from navcore.imu.noise import imu_noise

__all__ = [
    "INT16_MIN",
    "INT16_MAX",
    "error_matrix",
    "apply_deterministic",
    "apply_imu_errors",
    "quantize",
]

INT16_MIN = -32768
INT16_MAX = 32767


def error_matrix(scale_ppm: np.ndarray, misalignment_rad: np.ndarray) -> np.ndarray:
    """Scale-factor and misalignment matrix ``I + diag(scale_ppm 1e-6) + M``.

    Parameters
    ----------
    scale_ppm : (3,) array
        Scale-factor errors, ppm.
    misalignment_rad : (3, 3) array
        Small-angle misalignment, rad, zero diagonal.

    Returns
    -------
    (3, 3) ndarray
        Matrix mapping true to measured increments (module docstring).
    """
    scale_ppm = np.asarray(scale_ppm, dtype=np.float64)
    misalignment_rad = np.asarray(misalignment_rad, dtype=np.float64)
    if scale_ppm.shape != (3,) or misalignment_rad.shape != (3, 3):
        raise ValueError("scale_ppm must be (3,) and misalignment_rad (3, 3)")
    return np.eye(3) + np.diag(scale_ppm * 1e-6) + misalignment_rad


def apply_deterministic(
    dtheta: np.ndarray, dv: np.ndarray, dt: float, profile: ImuProfile
) -> tuple[np.ndarray, np.ndarray]:
    """Apply bias, scale factor and misalignment to true increments.

    Parameters
    ----------
    dtheta : (N, 3) array
        True angle increments, rad.
    dv : (N, 3) array
        True velocity increments (specific force integrated over the sample), m/s.
    dt : float
        Sample period, s (the bias enters as ``bias * dt``).
    profile : ImuProfile
        ``gyro_bias_rad_per_s``, ``accel_bias_m_per_s2``, ``*_scale_ppm``,
        ``*_misalignment_rad``.

    Returns
    -------
    dtheta_meas : (N, 3) ndarray
        ``(I + S_g + M_g) dtheta + b_g dt``, rad.
    dv_meas : (N, 3) ndarray
        ``(I + S_a + M_a) dv + b_a dt``, m/s.
    """
    dtheta = np.asarray(dtheta, dtype=np.float64)
    dv = np.asarray(dv, dtype=np.float64)
    if dtheta.ndim != 2 or dtheta.shape[1] != 3 or dv.shape != dtheta.shape:
        raise ValueError("dtheta and dv must both have shape (N, 3)")
    if not dt > 0.0:
        raise ValueError("dt must be > 0")
    Tg = error_matrix(profile.gyro_scale_ppm, profile.gyro_misalignment_rad)
    Ta = error_matrix(profile.accel_scale_ppm, profile.accel_misalignment_rad)
    dtheta_meas = dtheta @ Tg.T + profile.gyro_bias_rad_per_s * dt
    dv_meas = dv @ Ta.T + profile.accel_bias_m_per_s2 * dt
    return dtheta_meas, dv_meas


def apply_imu_errors(
    dtheta_true: np.ndarray,
    dv_true: np.ndarray,
    dt: float,
    profile: ImuProfile,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic errors plus the five stochastic Allan terms (module docstring).

    Parameters
    ----------
    dtheta_true, dv_true : (N, 3) array
        Sensed increments (rad, m/s) before sensor errors.
    dt : float
        Sample period, s.
    profile : ImuProfile
        Error description.
    rng : numpy.random.Generator
        Source of the stochastic terms (:func:`navcore.imu.noise.imu_noise` draw order).

    Returns
    -------
    dtheta_meas, dv_meas : (N, 3) ndarray
        Measured increments before output quantization, rad and m/s.
    """
    dtheta_meas, dv_meas = apply_deterministic(dtheta_true, dv_true, dt, profile)
    n_g, n_a = imu_noise(dtheta_meas.shape[0], dt, profile, rng)
    return dtheta_meas + n_g, dv_meas + n_a


@njit(cache=True)
def _quantize_kernel(x, lsb, carry, counts, saturated):
    # r: remainder (in counts) carried into the next sample, per axis
    r = np.zeros(3)
    for k in range(x.shape[0]):
        for j in range(3):
            a = x[k, j] / lsb[j] + r[j]
            c = np.rint(a)
            if c > INT16_MAX:
                c = float(INT16_MAX)
                saturated[k] = True
                r[j] = 0.0  # the excess is lost: a saturated sample does not carry it
            elif c < INT16_MIN:
                c = float(INT16_MIN)
                saturated[k] = True
                r[j] = 0.0
            elif carry:
                r[j] = a - c
            counts[k, j] = np.int16(c)


def quantize(x: np.ndarray, lsb: np.ndarray, carry: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Quantize increments to int16 counts, with residual carry and saturation.

    For each axis ``a_k = x_k / lsb + r_{k-1}``, ``c_k = round(a_k)`` (half to even),
    ``r_k = a_k - c_k`` (``r = 0`` without carry).  Counts beyond the int16 range are
    clipped to ``[-32768, 32767]``, the sample is flagged saturated and that axis's
    remainder is reset to zero (the clipped excess is lost, as in a saturated sensor).

    Parameters
    ----------
    x : (N, 3) array
        Increments in physical units (rad or m/s).
    lsb : (3,) array
        Value of one count per axis (rad or m/s), > 0.
    carry : bool, optional
        Accumulate the fractional remainder into the next sample (default ``True``).

    Returns
    -------
    counts : (N, 3) ndarray of int16
        Integer counts; ``counts * lsb`` is what a reader of the frames decodes.
    saturated : (N,) ndarray of bool
        ``True`` where any axis of the sample was clipped.

    Raises
    ------
    ValueError
        Bad shapes, a non-positive LSB or a non-finite input.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    lsb = np.ascontiguousarray(lsb, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError("x must have shape (N, 3)")
    if lsb.shape != (3,) or not np.all(lsb > 0.0):
        raise ValueError("lsb must be (3,) and > 0")
    if not np.all(np.isfinite(x)):
        raise ValueError("x contains NaN or infinity")
    counts = np.empty(x.shape, dtype=np.int16)
    saturated = np.zeros(x.shape[0], dtype=np.bool_)
    _quantize_kernel(x, lsb, bool(carry), counts, saturated)
    return counts, saturated
