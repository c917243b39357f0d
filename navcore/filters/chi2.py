"""Chi-square distribution function and quantiles (numpy + numba, no SciPy).

The chi-square distribution with ``nu`` degrees of freedom has the distribution function
``F(x; nu) = P(nu / 2, x / 2)`` ([AS] 26.4.19), ``P`` the regularized lower incomplete
gamma function, and the survival function ``1 - F = Q(nu / 2, x / 2)``. Both are computed
with *relative* accuracy where they are small: ``P`` by its power series ([AS] 6.5.29)
for ``x < a + 1`` and ``Q`` by its continued fraction ([AS] 6.5.31, evaluated by the
modified Lentz method [Thompson]) otherwise, the other one as the complement. The quantile
(:func:`chi2_ppf`) solves ``P = p`` in the lower half (``p <= 1/2``) and ``Q = 1 - p`` in
the upper half (``1 - p`` is exact in floating point there), by bisection to a relative
width of 1e-15: near ``p = 1 - 1e-9`` a solve on ``P`` would lose seven digits to the
rounding of ``1 - Q``.

Accuracy, measured against ``scipy.stats.chi2.ppf`` for ``nu = 1..16`` and ``p`` from 1e-9
to ``1 - 1e-9``: relative difference below 1e-12 (``tests/test_allan.py``).

All functions are ``numba.njit(cache=True)`` (they run at setup time in Python and may be
called from kernels); invalid arguments give NaN rather than an exception, so callers that
need a message validate first (:func:`navcore.filters.kalman.chi2_threshold`,
:func:`navcore.imu.allan.chi2_ppf`).

References
----------
.. [AS] M. Abramowitz, I. A. Stegun, "Handbook of Mathematical Functions", NBS Applied
   Mathematics Series 55, 1964, 6.5.29 (series of the incomplete gamma function), 6.5.31
   (its continued fraction), 26.4.19 (chi-square distribution in terms of it).
.. [Thompson] I. J. Thompson, A. R. Barnett, "Coulomb and Bessel functions of complex
   arguments and order", J. Computational Physics 64, 1986, pp. 490-509 (modified Lentz
   evaluation of continued fractions).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["gamma_pq", "gammainc_lower", "gammainc_upper", "chi2_cdf", "chi2_sf", "chi2_ppf",
           "chi2_ppf_array"]

_EPS = 1e-16
_TINY = 1e-300
_MAX_TERMS = 100000


@njit(cache=True)
def gamma_pq(a, x):
    """Regularized incomplete gamma functions ``P(a, x)`` and ``Q(a, x) = 1 - P(a, x)``.

    ``P(a, x) = gamma(a, x) / Gamma(a)`` with
    ``P = x^a e^-x / Gamma(a) sum_n x^n / (a (a+1) ... (a+n))`` ([AS] 6.5.29) for
    ``x < a + 1``, and ``Q = x^a e^-x / Gamma(a) * 1 / (x + 1 - a - 1 (1 - a) / (x + 3 - a
    - ...))`` ([AS] 6.5.31, modified Lentz [Thompson]) otherwise: the function computed
    directly is the smaller one, accurate to about 1e-15 relative (the prefactor's exponent
    ``-x + a ln x - ln Gamma(a)`` loses ``~1e-16 x`` absolute for large ``x``).

    Parameters
    ----------
    a : float
        Shape, > 0.
    x : float
        Argument, >= 0.

    Returns
    -------
    P, Q : float
        NaN for ``a <= 0``, ``x < 0`` or NaN arguments.
    """
    if not (a > 0.0) or not (x >= 0.0):
        return np.nan, np.nan
    if x == 0.0:
        return 0.0, 1.0
    if x == np.inf:
        return 1.0, 0.0
    log_pref = -x + a * math.log(x) - math.lgamma(a)
    if x < a + 1.0:
        term = 1.0 / a
        total = term
        for n in range(1, _MAX_TERMS):
            term *= x / (a + n)
            total += term
            if abs(term) < abs(total) * _EPS:
                break
        p = min(1.0, total * math.exp(log_pref))
        return p, 1.0 - p
    b = x + 1.0 - a
    c = 1.0 / _TINY
    d = 1.0 / b
    h = d
    for i in range(1, _MAX_TERMS):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        if abs(d) < _TINY:
            d = _TINY
        c = b + an / c
        if abs(c) < _TINY:
            c = _TINY
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < _EPS:
            break
    q = min(1.0, math.exp(log_pref) * h)
    return 1.0 - q, q


@njit(cache=True)
def gammainc_lower(a, x):
    """Regularized lower incomplete gamma function ``P(a, x)`` (:func:`gamma_pq`)."""
    return gamma_pq(a, x)[0]


@njit(cache=True)
def gammainc_upper(a, x):
    """Regularized upper incomplete gamma function ``Q(a, x) = 1 - P(a, x)`` (:func:`gamma_pq`)."""
    return gamma_pq(a, x)[1]


@njit(cache=True)
def chi2_cdf(x, nu):
    """Chi-square distribution function ``F(x; nu) = P(nu / 2, x / 2)`` ([AS] 26.4.19).

    Parameters
    ----------
    x : float
        Argument (>= 0; 0 below).
    nu : float
        Degrees of freedom, > 0 (non-integer allowed).

    Returns
    -------
    float
    """
    if x <= 0.0 and nu > 0.0:
        return 0.0
    return gamma_pq(0.5 * nu, 0.5 * x)[0]


@njit(cache=True)
def chi2_sf(x, nu):
    """Chi-square survival function ``1 - F(x; nu) = Q(nu / 2, x / 2)``, with relative
    accuracy in the upper tail (parameters as :func:`chi2_cdf`)."""
    if x <= 0.0 and nu > 0.0:
        return 1.0
    return gamma_pq(0.5 * nu, 0.5 * x)[1]


@njit(cache=True)
def chi2_ppf(p, nu):
    """Chi-square quantile: ``x`` with ``F(x; nu) = p`` (module doc for the method).

    Parameters
    ----------
    p : float
        Probability in [0, 1].
    nu : float
        Degrees of freedom, > 0 (non-integer allowed, as equivalent dof are).

    Returns
    -------
    float
        The quantile, relative accuracy ~1e-14 (bisection to a relative width of 1e-15
        on a function accurate to ~1e-15); 0 for ``p = 0``, ``inf`` for ``p = 1``, NaN for
        ``p`` outside [0, 1] or ``nu <= 0``.
    """
    if not (nu > 0.0) or not (0.0 <= p <= 1.0):
        return np.nan
    if p == 0.0:
        return 0.0
    if p == 1.0:
        return np.inf
    a = 0.5 * nu
    upper = p > 0.5
    q = 1.0 - p  # exact for p > 1/2 (Sterbenz)
    # bracket [lo, hi] with F(lo) < p <= F(hi); in the upper half F(x) < p <=> Q(x) > q
    lo = 0.0
    hi = max(1.0, nu)
    while True:
        P, Q = gamma_pq(a, 0.5 * hi)
        below = Q > q if upper else P < p
        if not below:
            break
        lo = hi
        hi *= 2.0
    for _ in range(2000):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        P, Q = gamma_pq(a, 0.5 * mid)
        below = Q > q if upper else P < p
        if below:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-15 * hi:
            break
    return 0.5 * (lo + hi)


@njit(cache=True)
def chi2_ppf_array(p, nu):
    """:func:`chi2_ppf` for one probability and several degrees of freedom.

    Parameters
    ----------
    p : float
    nu : ndarray, shape (M,)

    Returns
    -------
    ndarray, shape (M,)
    """
    out = np.empty(nu.shape[0])
    for i in range(nu.shape[0]):
        out[i] = chi2_ppf(p, nu[i])
    return out
