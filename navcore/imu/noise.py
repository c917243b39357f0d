"""Synthesis of the five Allan-variance noise terms as per-sample increment errors.

Each term is generated so that its overlapping Allan variance is the IEEE Std 952-1997
(Annex C) expression, for averaging times ``tau = m dt`` (``m >= 1``):

=========  ==================================================  =========================
term       synthesis (per sample ``k``, increment over ``dt``)  Allan variance
=========  ==================================================  =========================
``Qz``     ``Qz (u_k - u_{k-1})``, ``u`` white N(0, 1):           ``3 Qz^2 / tau^2`` (exact)
           the accumulated angle error is white with std ``Qz``
``Q``      ``Q sqrt(dt) w_k``: white rate noise of (two-sided)   ``Q^2 / tau`` (exact)
           PSD ``Q^2``
``B``      ``dt sum_j x_j[k]``, ``x_j`` first-order Gauss-Markov   ``(2 ln 2 / pi) B^2``
           processes, time constants a factor 4 apart, equal     over ~30 dt .. tau_max/3
           variances ``(B^2 / pi) ln 4`` (a 1/f spectrum as       (deviation within 5 %;
           a sum of Lorentzians, see :func:`flicker_components`)  1.5 % over 100 dt .. tau_max/10)
``K``      ``dt b_k``, ``b_k = b_{k-1} + K sqrt(dt) w_k``          ``K^2 tau / 3`` (tau >> dt)
``R``      ``R dt^2 (k + 1/2)``: the integral of the rate ramp     ``R^2 tau^2 / 2`` (exact)
           ``R t`` over the sample
=========  ==================================================  =========================

Derivations
-----------
With ``theta`` the accumulated error (angle for a gyro), the overlapping Allan variance is
``sigma^2(tau) = E[(theta_{k+2m} - 2 theta_{k+m} + theta_k)^2] / (2 tau^2)``.

* White angle error of variance ``s^2``: the second difference has variance ``6 s^2``, so
  ``sigma^2 = 3 s^2 / tau^2``; matching IEEE 952's ``3 Qz^2 / tau^2`` gives ``s = Qz``
  (for uniform quantization of step ``Delta``, ``Qz = Delta / sqrt(12)``, the rms error).
* For any process whose increments are stationary with ``D(tau) = Var(theta(t + tau) -
  theta(t))``, ``sigma^2(tau) = (4 D(tau) - D(2 tau)) / (2 tau^2)``.  A Gauss-Markov rate
  of variance ``s^2`` and time constant ``T`` has ``D(tau) = 2 s^2 T^2 (tau/T - 1 +
  exp(-tau/T))``; flicker rate noise of one-sided PSD ``B^2 / (pi f)`` (IEEE 952's two-sided
  ``B^2 / (2 pi f)``) has equal power ``B^2 / pi`` per unit of ``ln f``, which a Lorentzian
  per ``ln 4`` of ``ln T`` reproduces with ``s^2 = (B^2 / pi) ln 4``
  (Keshner, "1/f noise", Proc. IEEE 70(3), 1982).

All generators are O(n); the recursions run in numba.  Slow flicker components are
updated every few samples and interpolated (:func:`_flicker_stride`).  The random draws come from the
``numpy.random.Generator`` passed in, in a fixed order, so a seed fixes the output.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from navcore.imu.profiles import AllanCoeffs, ImuProfile

__all__ = [
    "FLICKER_SPACING",
    "flicker_components",
    "allan_noise",
    "imu_noise",
    "gauss_markov_avar",
]

#: Ratio between successive Gauss-Markov time constants of the flicker synthesis.
#: With 4 the synthesized floor ripples by less than 0.2 % (a factor 10 gives ~2 %).
FLICKER_SPACING = 4.0

#: Default longest flicker correlation time (s) when a caller gives none.
DEFAULT_FLICKER_TAU_MAX_S = 1000.0


def flicker_components(B: float, dt: float, tau_max_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Time constants and standard deviations of the Gauss-Markov sum that synthesizes a
    flicker (bias instability) term.

    Parameters
    ----------
    B : float
        Bias-instability coefficient (rad/s or m/s^2); Allan floor ``sqrt(2 ln2 / pi) B``.
    dt : float
        Sample period, s.
    tau_max_s : float
        Longest correlation time, s (``ImuProfile.bias_instability_tau_s``).

    Returns
    -------
    T_s : (J,) ndarray
        Correlation times ``tau_max_s / 4**j`` down to the sample period (s), descending.
    sigma : (J,) ndarray
        Stationary standard deviation of each component, ``B sqrt(ln(4) / pi)``.

    Notes
    -----
    Equal variance per component spaced uniformly in ``ln T`` approximates a ``1/f``
    spectrum (Keshner 1982); the Allan deviation floor is flat within 5 % from 30 ``dt`` to
    ``tau_max_s / 3`` (within 1.5 % from 100 ``dt`` to ``tau_max_s / 10``) and tapers
    outside that range.
    """
    if not (dt > 0.0 and tau_max_s > 0.0):
        raise ValueError("dt and tau_max_s must be > 0")
    n_comp = max(1, int(math.floor(math.log(max(tau_max_s / dt, 1.0)) / math.log(FLICKER_SPACING))) + 1)
    T_s = tau_max_s / FLICKER_SPACING ** np.arange(n_comp)
    sigma = np.full(n_comp, B * math.sqrt(math.log(FLICKER_SPACING) / math.pi))
    return T_s, sigma


def _flicker_stride(T_s: float, dt: float) -> int:
    """Update stride (samples) of a Gauss-Markov component of time constant ``T_s``.

    A component that varies slowly is computed exactly every ``m`` samples, with
    ``m dt <= T / 16`` (a power of two), and linearly interpolated in between: over one
    stride the process decorrelates by less than ``1 - exp(-1/16) = 6 %``, so the Allan
    variance at ``tau >= m dt`` is unchanged and below it the component is dominated by the
    faster ones.  This makes the flicker synthesis cost about three full-rate recursions
    whatever ``tau_max_s``.
    """
    ratio = T_s / (16.0 * dt)
    if ratio < 2.0:
        return 1
    return 1 << int(math.floor(math.log2(ratio)))


def gauss_markov_avar(tau, T_s: float, sigma: float):
    """Allan variance of a first-order Gauss-Markov rate process (continuous time).

    ``sigma^2(tau) = (4 D(tau) - D(2 tau)) / (2 tau^2)`` with
    ``D(tau) = 2 sigma^2 T^2 (tau/T - 1 + exp(-tau/T))`` the variance of the integrated
    process over ``tau`` (module docstring).

    Parameters
    ----------
    tau : float or ndarray
        Averaging time(s), s.
    T_s : float
        Correlation time, s.
    sigma : float
        Stationary standard deviation of the rate (rad/s or m/s^2).

    Returns
    -------
    float or ndarray
        Allan variance, (rad/s)^2 or (m/s^2)^2, same shape as ``tau``.
    """
    tau = np.asarray(tau, dtype=np.float64)

    def D(t):
        x = t / T_s
        return 2.0 * sigma**2 * T_s**2 * (x - 1.0 + np.exp(-x))

    return (4.0 * D(tau) - D(2.0 * tau)) / (2.0 * tau**2)


@nb.njit(cache=True)
def _gauss_markov_accumulate(out, w, x0, phi, drive_sigma, dt):
    """out[k] += dt * x_k with x_k = phi x_{k-1} + drive_sigma w_k, x_{-1} = x0."""
    x = x0
    for k in range(out.shape[0]):
        x = phi * x + drive_sigma * w[k]
        out[k] += dt * x


@nb.njit(cache=True)
def _gauss_markov_accumulate_strided(out, w, x0, phi_m, drive_sigma_m, dt, m):
    """Gauss-Markov process computed exactly every ``m`` samples (``w`` has
    ``len(out) // m + 1`` draws) and linearly interpolated in between; out[k] += dt * x_k."""
    x_a = x0
    x_b = phi_m * x_a + drive_sigma_m * w[0]
    i = 0
    inv_m = 1.0 / m
    for k in range(out.shape[0]):
        j = k // m
        if j > i:
            i = j
            x_a = x_b
            x_b = phi_m * x_a + drive_sigma_m * w[i]
        f = (k - i * m) * inv_m
        out[k] += dt * (x_a + f * (x_b - x_a))


@nb.njit(cache=True)
def _random_walk_accumulate(out, w, step_sigma, dt):
    """out[k] += dt * b_k with b_k = b_{k-1} + step_sigma w_k, b_{-1} = 0."""
    b = 0.0
    for k in range(out.shape[0]):
        b += step_sigma * w[k]
        out[k] += dt * b


def allan_noise(
    n: int,
    dt: float,
    coeffs: AllanCoeffs,
    rng: np.random.Generator,
    flicker_tau_max_s: float = DEFAULT_FLICKER_TAU_MAX_S,
) -> np.ndarray:
    """Per-sample increment errors of one sensor axis with the given Allan coefficients.

    Parameters
    ----------
    n : int
        Number of samples.
    dt : float
        Sample period, s (1/64 s for the BP3010).
    coeffs : AllanCoeffs
        Table II coefficients; ``None`` terms are not generated.
    rng : numpy.random.Generator
        Source of randomness (drawn in a fixed order: Qz, Q, B components, K).
    flicker_tau_max_s : float, optional
        Longest Gauss-Markov correlation time of the flicker synthesis, s.

    Returns
    -------
    (n,) ndarray
        Increment error per sample: rad (gyro) or m/s (accelerometer).  The rate error is
        this divided by ``dt``.

    Notes
    -----
    Term by term construction and its Allan variance: module docstring (IEEE Std 952-1997,
    Annex C).  The flicker components start from their stationary distribution, the rate
    random walk from zero and the ramp from zero rate at the first sample.
    """
    n = int(n)
    if n < 0:
        raise ValueError("n must be >= 0")
    if not dt > 0.0:
        raise ValueError("dt must be > 0")
    out = np.zeros(n)
    if n == 0:
        return out
    if coeffs.Qz:
        u = rng.standard_normal(n + 1)
        out += coeffs.Qz * np.diff(u)
    if coeffs.Q:
        out += coeffs.Q * math.sqrt(dt) * rng.standard_normal(n)
    if coeffs.B:
        T_s, sigma = flicker_components(coeffs.B, dt, flicker_tau_max_s)
        for T, s in zip(T_s, sigma):
            x0 = s * rng.standard_normal()
            m = _flicker_stride(T, dt)
            phi = math.exp(-m * dt / T)
            drive = s * math.sqrt(1.0 - phi * phi)
            if m == 1:
                _gauss_markov_accumulate(out, rng.standard_normal(n), x0, phi, drive, dt)
            else:
                w = rng.standard_normal(n // m + 1)
                _gauss_markov_accumulate_strided(out, w, x0, phi, drive, dt, m)
    if coeffs.K:
        _random_walk_accumulate(out, rng.standard_normal(n), coeffs.K * math.sqrt(dt), dt)
    if coeffs.R:
        out += coeffs.R * dt * dt * (np.arange(n) + 0.5)
    return out


def imu_noise(
    n: int, dt: float, profile: ImuProfile, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Stochastic increment errors of a whole IMU from its profile.

    Parameters
    ----------
    n : int
        Number of samples.
    dt : float
        Sample period, s.
    profile : ImuProfile
        Per-axis Allan coefficients and ``bias_instability_tau_s``.
    rng : numpy.random.Generator
        Drawn axis by axis: gyro x, y, z then accelerometer x, y, z.

    Returns
    -------
    dtheta_err : (n, 3) ndarray
        Angle-increment errors, rad.
    dv_err : (n, 3) ndarray
        Velocity-increment errors, m/s.

    Notes
    -----
    Deterministic errors (bias, scale, misalignment) and the int16 output quantization are
    applied by :mod:`navcore.imu.model`, not here.
    """
    tau_max = profile.bias_instability_tau_s
    dtheta = np.empty((int(n), 3))
    dv = np.empty((int(n), 3))
    for i in range(3):
        dtheta[:, i] = allan_noise(n, dt, profile.gyro[i], rng, tau_max)
    for i in range(3):
        dv[:, i] = allan_noise(n, dt, profile.accel[i], rng, tau_max)
    return dtheta, dv
