"""Overlapping Allan deviation with confidence intervals, and the five-term noise fit of the
paper's Table II (quantization ``Qz``, white noise ``Q``, flicker / bias instability ``B``,
rate random walk ``K``, trend / rate ramp ``R``).

Allan variance from increments
------------------------------
The input is the per-sample increment ``d_k`` (rad or m/s) of one sensor axis at period
``dt``.  With the accumulated sum ``theta_j = sum_{k<j} d_k`` (``theta_0 = 0``, ``N + 1``
points for ``N`` samples) and ``tau = m dt``, the overlapping Allan variance of the rate
``d / dt`` is (IEEE Std 952-1997 eq. C.3; NIST SP 1065 eq. 14)

.. math::

    \\sigma^2(\\tau) = \\frac{1}{2 \\tau^2 (N + 1 - 2m)}
        \\sum_{j=0}^{N-2m} (\\theta_{j+2m} - 2\\theta_{j+m} + \\theta_j)^2 ,

O(N) per ``tau``, computed by a numba loop over the cumulative sum without temporaries, so
memory is the ``N + 1`` cumulative sum (44 MB for 24 h at 64 Hz).  The mean increment is
removed before summing (a constant rate does not change any second difference, and it keeps
the float64 sum small: no precision is lost on a 24 h accelerometer record that sees g).

Confidence intervals
--------------------
Per ``tau`` the estimate is treated as chi-square distributed with the equivalent degrees of
freedom ``edf`` of the dominant power-law noise (Howe, Allan & Barnes 1981; the formulas
tabulated in NIST SP 1065, Riley 2008, section 5.3, for the overlapping estimator; the
method of IEEE Std 1139-2008):

=================  =====================  ===========================================
noise (rate y)     Table II term          edf (``Np = N + 1`` phase points)
=================  =====================  ===========================================
white PM           ``Qz``                 ``(Np+1)(Np-2m) / (2(Np-m))``
white FM           ``Q``                  ``(3(Np-1)/(2m) - 2(Np-2)/Np) 4m^2/(4m^2+5)``
flicker FM         ``B``                  ``2(Np-2)/(2.3Np-4.9)`` (m = 1),
                                          ``5Np^2/(4m(Np+3m))`` (m >= 2)
random walk FM     ``K``, ``R``            ``(Np-2)/m ((Np-1)^2 - 3m(Np-1) + 4m^2)/(Np-3)^2``
=================  =====================  ===========================================

and the interval for the true variance at confidence ``c`` is
``[edf s^2 / chi2_{(1+c)/2}(edf), edf s^2 / chi2_{(1-c)/2}(edf)]``.  Before a fit the
dominant noise at each ``tau`` is identified from the local log-log slope of the Allan
variance (``tau^-2 -> Qz, tau^-1 -> Q, tau^0 -> B, tau^+1 -> K``); in the fit it is the term
of the fitted model that contributes most at that ``tau``.  Chi-square quantiles use the
regularized incomplete gamma function (series and continued fraction, Abramowitz & Stegun
6.5.29 / 6.5.31) inverted by bisection.

Five-term fit
-------------
The model (IEEE Std 952-1997 Annex C; the paper section 5.1)

.. math::

    \\sigma^2(\\tau) = \\frac{3 Q_z^2}{\\tau^2} + \\frac{Q^2}{\\tau}
        + \\frac{2\\ln 2}{\\pi} B^2 + \\frac{K^2 \\tau}{3} + \\frac{R^2 \\tau^2}{2}

is linear in the squared coefficients ``p = (Qz^2, Q^2, B^2, K^2, R^2) >= 0``.  It is fitted
by weighted non-negative least squares on the Allan variances, the weight of each ``tau``
the inverse of the chi-square variance of its estimate, ``edf / (2 model^2)``, evaluated at
the *model* (iteratively reweighted: weighting by the noisy estimate itself would bias the
fit low), times the local spacing of the averaging times in octaves when it is below one
(denser series than octaves carry strongly correlated estimates; without this a
10-per-decade series would count each octave three times).  With five unknowns the NNLS is solved exactly by trying every subset of terms.
The covariance of ``p`` is ``(F^T W F)^-1`` on the active set, scaled up by the reduced
chi-square when it exceeds 1; ``sigma(c) = sigma(p) / (2 c)``.  The Allan estimates at
neighbouring ``tau`` are correlated, which this covariance ignores, so the sigmas are
somewhat optimistic.

Resolvability rule (the paper's "x")
------------------------------------
A term is *resolved* when both

1. it **dominates somewhere**: at one or more of the fitted ``tau`` its contribution is the
   largest of the five (a term that is everywhere below another one is not identifiable
   from the curve's shape, only from a small residual), and
2. it is **significant**: ``p >= 3 sigma(p)`` (a 3-sigma detection of a positive
   variance), i.e. the coefficient's own relative uncertainty is at most 1/6.

Terms that fail are removed by backward elimination: of the failing terms, the one whose
removal raises the weighted chi-square least is dropped (a term fitted to zero costs
nothing), the model is refitted and the rule re-applied, until every remaining term passes.
Dropped terms are reported as ``None``.  Two terms that share the same range of ``tau``
(``K`` and ``R`` on a short record) can each fail while together they are significant; then
the one the data shape favours survives if it passes alone, otherwise neither is reported.

Measured on 16 simulated 6 h static records of the ``table2`` profile (``taus="decade"``):
every Table II term was resolved and every "x" term reported unresolvable; fitted/true
ratios 0.76 to 1.21 (Qz and Q within 2 %, B within 10 %); the pulls
``(fitted - true) / sigma`` have an rms of 0.2 to 1.7 depending on the term.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from navcore.filters import chi2 as _chi2
from navcore.imu.profiles import TERM_NAMES, AllanCoeffs

__all__ = [
    "AllanInputError",
    "AllanDeviation",
    "AllanFit",
    "MIN_SAMPLES",
    "MIN_FIT_TAUS",
    "allan_deviation",
    "fit_allan_terms",
    "allan_basis",
    "allan_variance_model",
    "edf_overlapping",
    "chi2_cdf",
    "chi2_ppf",
    "white_noise_floor",
]

#: Fewest samples :func:`allan_deviation` accepts.
MIN_SAMPLES = 16
#: Fewest averaging times, and fewest octaves they must span, that :func:`fit_allan_terms`
#: accepts (five unknowns plus slack; 8 octaves need 2**8 + 1 = 257 samples).
MIN_FIT_TAUS = 8

_FLICKER_FLOOR = 2.0 * math.log(2.0) / math.pi
#: power-law exponent alpha of the rate's PSD for each Table II term (R is drift: treated
#: with the random-walk-FM edf, the most conservative of the table).
_TERM_ALPHA = np.array([2, 0, -1, -2, -2])


class AllanInputError(ValueError):
    """The data cannot give an Allan analysis (too short, not finite, bad period)."""


# --------------------------------------------------------------------------------------
# model
# --------------------------------------------------------------------------------------


def allan_basis(tau) -> np.ndarray:
    """Allan variance per unit squared coefficient of each Table II term.

    Parameters
    ----------
    tau : array_like, shape (M,)
        Averaging times, s.

    Returns
    -------
    (M, 5) ndarray
        Columns ``3/tau^2, 1/tau, 2 ln2/pi, tau/3, tau^2/2`` for ``Qz, Q, B, K, R``
        (IEEE Std 952-1997, Annex C).
    """
    tau = np.atleast_1d(np.asarray(tau, dtype=np.float64))
    return np.stack(
        [3.0 / tau**2, 1.0 / tau, np.full_like(tau, _FLICKER_FLOOR), tau / 3.0, tau**2 / 2.0],
        axis=1,
    )


def allan_variance_model(tau, coeffs: AllanCoeffs) -> np.ndarray:
    """Five-term Allan variance ``sigma^2(tau)`` of ``coeffs`` (``None`` terms are zero).

    Parameters
    ----------
    tau : array_like, shape (M,)
        Averaging times, s.
    coeffs : AllanCoeffs
        Table II coefficients.

    Returns
    -------
    (M,) ndarray
        Allan variance, (rad/s)^2 or (m/s^2)^2.
    """
    return allan_basis(tau) @ (coeffs.values_or_zero() ** 2)


# --------------------------------------------------------------------------------------
# chi-square quantiles (navcore.filters.chi2: no scipy in navcore)
# --------------------------------------------------------------------------------------

# the names this module used before the functions moved to navcore.filters.chi2
_gammainc_lower = _chi2.gammainc_lower
_chi2_ppf_scalar = _chi2.chi2_ppf
_chi2_ppf_array = _chi2.chi2_ppf_array


def chi2_cdf(x: float, nu: float) -> float:
    """Chi-square distribution function ``P(nu/2, x/2)`` for real ``nu > 0``
    (:func:`navcore.filters.chi2.chi2_cdf`)."""
    return float(_chi2.chi2_cdf(float(x), float(nu)))


def chi2_ppf(p: float, nu) -> np.ndarray:
    """Chi-square quantile for probability ``p`` and (real) degrees of freedom ``nu``
    (:func:`navcore.filters.chi2.chi2_ppf_array`, with the arguments validated).

    Parameters
    ----------
    p : float
        Probability in (0, 1).
    nu : array_like, shape (M,)
        Degrees of freedom, > 0 (non-integer allowed, as equivalent dof are).

    Returns
    -------
    (M,) ndarray
        ``x`` with ``chi2_cdf(x, nu) = p``.
    """
    if not 0.0 < p < 1.0:
        raise ValueError("p must be in (0, 1)")
    nu = np.atleast_1d(np.asarray(nu, dtype=np.float64))
    if np.any(~(nu > 0.0)):
        raise ValueError("degrees of freedom must be > 0")
    return _chi2.chi2_ppf_array(float(p), nu)


# --------------------------------------------------------------------------------------
# overlapping Allan variance
# --------------------------------------------------------------------------------------


@nb.njit(cache=True)
def _cumsum_centered(d):
    """theta (N+1,) = cumulative sum of d - mean(d), theta[0] = 0."""
    n = d.shape[0]
    mean = 0.0
    for k in range(n):
        mean += d[k]
    mean /= n
    theta = np.empty(n + 1)
    theta[0] = 0.0
    acc = 0.0
    for k in range(n):
        acc += d[k] - mean
        theta[k + 1] = acc
    return theta


@nb.njit(cache=True)
def _oavar_sums(theta, ms):
    """sum_j (theta[j+2m] - 2 theta[j+m] + theta[j])^2 for each m."""
    npts = theta.shape[0]
    out = np.empty(ms.shape[0])
    for i in range(ms.shape[0]):
        m = ms[i]
        s = 0.0
        for j in range(npts - 2 * m):
            e = theta[j + 2 * m] - 2.0 * theta[j + m] + theta[j]
            s += e * e
        out[i] = s
    return out


def edf_overlapping(n_phase: int, m, alpha) -> np.ndarray:
    """Equivalent degrees of freedom of the overlapping Allan variance.

    Parameters
    ----------
    n_phase : int
        Number of phase points ``Np`` (samples + 1).
    m : array_like of int, shape (M,)
        Averaging factors.
    alpha : array_like of int, shape (M,)
        Power-law exponent of the rate PSD, ``S_y ~ f^alpha``: 2 white PM, 1 flicker PM,
        0 white FM, -1 flicker FM, -2 random-walk FM.

    Returns
    -------
    (M,) ndarray
        edf, at least 1 (Howe, Allan & Barnes 1981; NIST SP 1065 section 5.3).
    """
    N = float(n_phase)
    m = np.atleast_1d(np.asarray(m, dtype=np.float64))
    alpha = np.broadcast_to(np.asarray(alpha), m.shape)
    edf = np.empty_like(m)
    for i, (mi, a) in enumerate(zip(m, alpha)):
        if a >= 2:
            e = (N + 1.0) * (N - 2.0 * mi) / (2.0 * (N - mi))
        elif a == 1:
            l1 = max(math.log((N - 1.0) / (2.0 * mi)), 0.0)
            l2 = max(math.log((2.0 * mi + 1.0) * (N - 1.0) / 4.0), 0.0)
            e = math.exp(math.sqrt(l1 * l2))
        elif a == 0:
            e = (3.0 * (N - 1.0) / (2.0 * mi) - 2.0 * (N - 2.0) / N) * 4.0 * mi**2 / (4.0 * mi**2 + 5.0)
        elif a == -1:
            e = 2.0 * (N - 2.0) / (2.3 * N - 4.9) if mi == 1 else 5.0 * N**2 / (4.0 * mi * (N + 3.0 * mi))
        else:
            e = (N - 2.0) / mi * ((N - 1.0) ** 2 - 3.0 * mi * (N - 1.0) + 4.0 * mi**2) / (N - 3.0) ** 2
        edf[i] = max(e, 1.0)
    return edf


def _alpha_from_slope(tau: np.ndarray, avar: np.ndarray) -> np.ndarray:
    """Power-law alpha per tau from the local log-log slope mu of the Allan variance
    (mu = -2 -> white PM, -1 -> white FM, 0 -> flicker FM, >= 1 -> random-walk FM)."""
    if tau.size < 2:
        return np.zeros(tau.size, dtype=int)
    mu = np.gradient(np.log(np.maximum(avar, 1e-300)), np.log(tau))
    mu = np.clip(np.rint(mu), -2, 1).astype(int)
    return np.where(mu == -2, 2, -mu - 1)


@dataclass(frozen=True)
class AllanDeviation:
    """Overlapping Allan deviation of one sensor axis.

    Attributes
    ----------
    tau_s : (M,) ndarray
        Averaging times ``m dt``, s.
    m : (M,) ndarray of int
        Averaging factors.
    adev : (M,) ndarray
        Allan deviation of the rate, rad/s or m/s^2.
    n_terms : (M,) ndarray of int
        Number of overlapping second differences ``N + 1 - 2m``.
    edf : (M,) ndarray
        Equivalent degrees of freedom used for the interval.
    adev_lo, adev_hi : (M,) ndarray
        Confidence interval of the deviation.
    confidence : float
        Two-sided confidence level of the interval.
    n_samples : int
        Number of input samples ``N``.
    dt_s : float
        Sample period, s.
    """

    tau_s: np.ndarray
    m: np.ndarray
    adev: np.ndarray
    n_terms: np.ndarray
    edf: np.ndarray
    adev_lo: np.ndarray
    adev_hi: np.ndarray
    confidence: float
    n_samples: int
    dt_s: float

    @property
    def avar(self) -> np.ndarray:
        """Allan variance ``adev**2``, (M,)."""
        return self.adev**2


def _averaging_factors(n: int, taus, dt: float) -> np.ndarray:
    m_max = (n - 1) // 2  # at least two second differences
    if isinstance(taus, str):
        if taus == "octave":
            ms = 2 ** np.arange(0, int(math.floor(math.log2(m_max))) + 1)
        elif taus == "decade":  # ~10 per decade, unique integers
            ms = np.unique(np.rint(np.logspace(0, math.log10(m_max), int(10 * math.log10(m_max)) + 1)))
        elif taus == "all":
            ms = np.arange(1, m_max + 1)
        else:
            raise ValueError(f"taus must be 'octave', 'decade', 'all' or an array, got {taus!r}")
    else:
        ms = np.unique(np.rint(np.asarray(taus, dtype=np.float64) / dt))
        if ms.size == 0 or ms[0] < 1 or ms[-1] > m_max:
            raise AllanInputError(
                f"averaging times must lie in [{dt:g}, {m_max * dt:g}] s for {n} samples"
            )
    return ms.astype(np.int64)


def _intervals(avar, edf, confidence):
    lo_q = chi2_ppf(0.5 * (1.0 - confidence), edf)
    hi_q = chi2_ppf(0.5 * (1.0 + confidence), edf)
    return np.sqrt(edf * avar / hi_q), np.sqrt(edf * avar / lo_q)


def allan_deviation(
    increments, dt: float, taus="octave", confidence: float = 0.683
) -> AllanDeviation:
    """Overlapping Allan deviation of a rate sensor axis from its per-sample increments.

    Parameters
    ----------
    increments : array_like, shape (N,)
        Angle (rad) or velocity (m/s) increment per sample.
    dt : float
        Sample period, s.
    taus : {"octave", "decade", "all"} or array_like, optional
        Averaging times: ``m = 1, 2, 4, ...`` (default), ~10 per decade, every ``m``
        (O(N^2): short data only), or explicit times in s (rounded to multiples of ``dt``).
    confidence : float, optional
        Two-sided confidence level of the intervals (default 0.683, "1 sigma").

    Returns
    -------
    AllanDeviation

    Raises
    ------
    AllanInputError
        Fewer than :data:`MIN_SAMPLES` samples, non-finite values, or ``dt <= 0``.

    Notes
    -----
    Equation, edf and interval: module docstring.
    """
    d = np.ascontiguousarray(increments, dtype=np.float64)
    if d.ndim != 1:
        raise AllanInputError(f"increments must be one axis, shape (N,), got {d.shape}")
    if not (dt > 0.0 and math.isfinite(dt)):
        raise AllanInputError(f"sample period must be > 0, got {dt!r}")
    n = d.shape[0]
    if n < MIN_SAMPLES:
        raise AllanInputError(
            f"too short for an Allan deviation: {n} samples ({n * dt:.3g} s), need at least {MIN_SAMPLES}"
        )
    if not np.all(np.isfinite(d)):
        raise AllanInputError(f"increments contain {int(np.sum(~np.isfinite(d)))} non-finite values")
    if not 0.0 < confidence < 1.0:
        raise ValueError("confidence must be in (0, 1)")
    ms = _averaging_factors(n, taus, dt)
    theta = _cumsum_centered(d)
    sums = _oavar_sums(theta, ms)
    tau = ms * dt
    n_terms = (n + 1) - 2 * ms
    avar = sums / (2.0 * tau**2 * n_terms)
    alpha = _alpha_from_slope(tau, avar)
    edf = edf_overlapping(n + 1, ms, alpha)
    lo, hi = _intervals(avar, edf, confidence)
    return AllanDeviation(
        tau_s=tau,
        m=ms,
        adev=np.sqrt(avar),
        n_terms=n_terms,
        edf=edf,
        adev_lo=lo,
        adev_hi=hi,
        confidence=float(confidence),
        n_samples=int(n),
        dt_s=float(dt),
    )


# --------------------------------------------------------------------------------------
# five-term fit
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AllanFit:
    """Result of :func:`fit_allan_terms`.

    Attributes
    ----------
    coeffs : AllanCoeffs
        Resolved coefficients (Table II units), ``None`` where unresolvable.
    sigmas : AllanCoeffs
        One-sigma uncertainty of each resolved coefficient, ``None`` elsewhere.
    resolved : (5,) ndarray of bool
        Qz, Q, B, K, R resolved.
    p : (5,) ndarray
        Squared coefficients of the final model (0 for dropped terms).
    first_pass_p, first_pass_sigma_p : (5,) ndarray
        Squared coefficients and their sigmas of the fit with all five terms allowed.
    max_share : (5,) ndarray
        Largest fraction of the first-pass model variance each term takes at a fitted tau.
    dominates : (5,) ndarray of bool
        Whether the term is the largest contribution at one or more fitted tau.
    chi2, dof : float
        Weighted residual sum and degrees of freedom of the final fit.
    tau_s : (M,) ndarray
        Averaging times used.
    edf : (M,) ndarray
        Equivalent dof per tau from the final model's dominant terms.
    """

    coeffs: AllanCoeffs
    sigmas: AllanCoeffs
    resolved: np.ndarray
    p: np.ndarray
    first_pass_p: np.ndarray
    first_pass_sigma_p: np.ndarray
    max_share: np.ndarray
    dominates: np.ndarray
    chi2: float
    dof: float
    tau_s: np.ndarray
    edf: np.ndarray

    def model_avar(self, tau) -> np.ndarray:
        """Fitted Allan variance at ``tau`` (s), (M,)."""
        return allan_basis(tau) @ self.p

    def term_avar(self, tau) -> np.ndarray:
        """Each resolved term's Allan variance at ``tau``, (M, 5) (zeros for dropped)."""
        return allan_basis(tau) * self.p


def _nnls_subsets(F, y, w, allowed):
    """Exact weighted NNLS over the columns in ``allowed`` by trying every subset."""
    idx_allowed = [i for i in range(F.shape[1]) if allowed[i]]
    best = None
    sw = np.sqrt(w)
    A_full = F * sw[:, None]
    b = y * sw
    for mask in range(1, 1 << len(idx_allowed)):
        cols = [idx_allowed[k] for k in range(len(idx_allowed)) if mask >> k & 1]
        A = A_full[:, cols]
        # column scaling: the basis spans many decades
        scale = np.sqrt(np.sum(A * A, axis=0))
        sol, *_ = np.linalg.lstsq(A / scale, b, rcond=None)
        sol = sol / scale
        if np.any(sol <= 0.0):
            continue
        r = b - A @ sol
        chi2 = float(r @ r)
        if best is None or chi2 < best[0]:
            best = (chi2, cols, sol)
    p = np.zeros(F.shape[1])
    cov = np.zeros((F.shape[1], F.shape[1]))
    if best is None:
        return p, cov, float(np.sum(w * y * y)), []
    chi2, cols, sol = best
    p[cols] = sol
    A = A_full[:, cols]
    scale = np.sqrt(np.sum(A * A, axis=0))
    As = A / scale
    c = np.linalg.pinv(As.T @ As) / np.outer(scale, scale)
    cov[np.ix_(cols, cols)] = c
    return p, cov, chi2, cols


def _spacing_factor(tau: np.ndarray) -> np.ndarray:
    """Local spacing of the averaging times in octaves, capped at 1: estimates closer than
    an octave apart are strongly correlated, so each counts for that fraction of a point."""
    if tau.size < 2:
        return np.ones_like(tau)
    return np.minimum(np.abs(np.gradient(np.log2(tau))), 1.0)


def _irls(F, y, ms, n_phase, alpha0, allowed, model_rel_error, n_iter=8):
    model = y.copy()
    spacing = _spacing_factor(ms.astype(np.float64))
    alpha = alpha0
    p = np.zeros(F.shape[1])
    cov = np.zeros((F.shape[1], F.shape[1]))
    chi2 = 0.0
    cols: list[int] = []
    for _ in range(n_iter):
        edf = edf_overlapping(n_phase, ms, alpha)
        var = (2.0 / edf + model_rel_error**2) * np.maximum(model, 1e-300) ** 2
        w = spacing / var
        p_new, cov, chi2, cols = _nnls_subsets(F, y, w, allowed)
        new_model = F @ p_new
        if not np.any(new_model > 0.0):
            break
        model = np.maximum(new_model, 1e-300)
        contrib = F * p_new
        alpha = _TERM_ALPHA[np.argmax(contrib, axis=1)]
        converged = np.allclose(p_new, p, rtol=1e-6, atol=0.0)
        p = p_new
        if converged:
            break
    edf = edf_overlapping(n_phase, ms, alpha)
    return p, cov, chi2, cols, edf


def fit_allan_terms(
    adev: AllanDeviation,
    significance: float = 3.0,
    tau_range_s: tuple[float, float] | None = None,
    model_rel_error: float = 0.01,
) -> AllanFit:
    """Fit the five Table II terms to an Allan deviation and decide which are resolved.

    Parameters
    ----------
    adev : AllanDeviation
        From :func:`allan_deviation`.
    significance : float, optional
        Required ``p / sigma(p)`` of a resolved squared coefficient (default 3).
    tau_range_s : (float, float), optional
        Only fit averaging times within this range, s.
    model_rel_error : float, optional
        Relative error of the five-term model itself, added in quadrature to the
        statistical relative error ``sqrt(2 / edf)`` of each Allan variance (default 1 %):
        at short ``tau`` the edf reach 10^5 and the idealized terms (e.g. a real
        quantizer, a band-limited flicker) are not that exact.

    Returns
    -------
    AllanFit

    Raises
    ------
    AllanInputError
        Fewer than :data:`MIN_FIT_TAUS` averaging times, or spanning fewer octaves.

    Notes
    -----
    Model, weighting, NNLS and the resolvability rule: module docstring.
    """
    sel = np.ones(adev.tau_s.shape, dtype=bool)
    if tau_range_s is not None:
        sel = (adev.tau_s >= tau_range_s[0]) & (adev.tau_s <= tau_range_s[1])
    sel &= adev.adev > 0.0
    n_sel = int(sel.sum())
    octaves = 1.0 + math.log2(adev.tau_s[sel][-1] / adev.tau_s[sel][0]) if n_sel else 0.0
    if n_sel < MIN_FIT_TAUS or octaves < MIN_FIT_TAUS - 1e-9:
        raise AllanInputError(
            f"too short for the five-term fit: averaging times span {octaves:.2f} octaves "
            f"({adev.n_samples} samples, {adev.n_samples * adev.dt_s:.3g} s), need {MIN_FIT_TAUS} "
            f"({2 ** MIN_FIT_TAUS + 1} samples or more)"
        )
    tau = adev.tau_s[sel]
    y = adev.avar[sel]
    ms = adev.m[sel]
    n_phase = adev.n_samples + 1
    F = allan_basis(tau)
    alpha0 = _alpha_from_slope(tau, y)

    def run(allowed):
        p, cov, chi2, cols, edf = _irls(F, y, ms, n_phase, alpha0, allowed, model_rel_error)
        dof = max(len(tau) - len(cols), 1)
        sig_p = np.sqrt(np.maximum(np.diag(cov), 0.0) * max(1.0, chi2 / dof))
        contrib = F * p
        winners = np.argmax(contrib, axis=1)
        dom = np.array([np.any(winners == i) for i in range(5)]) & (p > 0.0)
        ok = allowed & dom & (p >= significance * np.where(sig_p > 0, sig_p, np.inf))
        return p, sig_p, chi2, dof, edf, contrib, dom, ok

    allowed = np.ones(5, dtype=bool)
    p1, sig_p1, chi2, dof, edf, contrib, dominates, ok = run(allowed)
    total = np.maximum(contrib.sum(axis=1, keepdims=True), 1e-300)
    max_share = (contrib / total).max(axis=0)
    p, sig_p = p1, sig_p1
    # backward elimination: of the terms failing the rule, drop the one whose removal
    # raises chi-square least (a term fitted to zero costs nothing), refit, repeat
    while np.any(allowed & ~ok):
        failing = np.flatnonzero(allowed & ~ok)
        best = None
        for i in failing:
            trial = allowed.copy()
            trial[i] = False
            if not np.any(trial):
                res = (np.zeros(5), np.zeros(5), float(np.sum(y * y)), float(len(tau)), edf, F * 0.0, np.zeros(5, bool), trial)
            else:
                res = run(trial)
            if best is None or res[2] < best[1][2]:
                best = (trial, res)
        allowed = best[0]
        p, sig_p, chi2, dof, edf, contrib, _, ok = best[1]
    resolved = allowed.copy()
    p = np.where(resolved, p, 0.0)

    values = {}
    sigmas = {}
    for i, name in enumerate(TERM_NAMES):
        if resolved[i]:
            c = math.sqrt(p[i])
            values[name] = c
            sigmas[name] = float(sig_p[i] / (2.0 * c))
        else:
            values[name] = None
            sigmas[name] = None
    return AllanFit(
        coeffs=AllanCoeffs(**values),
        sigmas=AllanCoeffs(**sigmas),
        resolved=resolved,
        p=p,
        first_pass_p=p1,
        first_pass_sigma_p=sig_p1,
        max_share=max_share,
        dominates=dominates,
        chi2=float(chi2),
        dof=float(dof),
        tau_s=tau,
        edf=edf,
    )


#: The white-noise floor is searched at frequencies up to this fraction of the Nyquist
#: frequency: an IMU's anti-alias or decimation filter rolls its output off towards Nyquist
#: (a PSD attenuated there would read as a lower white noise), and below half of it most
#: do not yet (e.g. the Bartlett/decimation filters of MEMS IMUs with an output rate at or
#: below their bandwidth).
PSD_FLOOR_MAX_NYQUIST_FRACTION = 0.5
#: Fewest Welch segments (50 % overlap) and fewest frequency bins per band of the floor search.
PSD_FLOOR_MIN_SEGMENTS = 8
PSD_FLOOR_MIN_BINS = 8
#: Width ratio of successive bands (log spacing above the narrowest bands).
PSD_FLOOR_BAND_RATIO = 1.7


def white_noise_floor(x, dt: float) -> float | None:
    """White-noise coefficient ``Q`` (IEEE Std 952-1997: ``sigma^2(tau) = Q^2 / tau``) of a
    static record of increments, from the floor of their power spectral density; None when
    the record does not resolve it.

    A rate white noise of coefficient ``Q`` has the flat one-sided PSD ``2 Q^2`` (IEEE Std
    952-1997, Annex C: the rate PSD ``S(f) = N^2`` two-sided, with ``N = Q``). The other
    terms raise the PSD in their own band only: bias instability and random walks at low
    frequencies (``1/f``, ``1/f^2``), quantization at high ones (``f^2``), and a vehicle's
    vibration (an idling engine, a fan) in narrow lines. The Allan deviation mixes them all
    at each ``tau`` (a 25 Hz line shows as a ``1/tau`` slope, read as quantization, and hides
    the white noise of a sensor whose bias instability is reached by ``tau = 0.1 s``); the
    PSD separates them. So the floor is taken as the smallest band median of a Welch PSD
    (Hann window, 50 % overlap; P. D. Welch, IEEE Trans. Audio Electroacoust. 15(2), 1967)
    over log-spaced bands up to :data:`PSD_FLOOR_MAX_NYQUIST_FRACTION` of the Nyquist
    frequency: a median ignores lines that fill less than half of a band, and motion or
    vibration only ever add power, so the floor is an upper bound of ``Q`` that is reached
    wherever the white noise dominates one band. The band medians are scaled to means by
    the median of the chi-squared law of the Welch estimate.

    Not resolved (None): fewer than :data:`PSD_FLOOR_MIN_SEGMENTS` segments of 64 samples;
    fewer than two bands of :data:`PSD_FLOOR_MIN_BINS` bins below the search limit; or a record whose scatter is
    below one step of its quantizer (the smallest difference between its distinct values):
    there the output is mostly constant and its PSD shows the quantizer, not the noise.

    Parameters
    ----------
    x : (N,) array
        Per-sample increments of one axis at rest (rad or m/s); the mean is removed.
    dt : float
        Sample period, s.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1 or not np.all(np.isfinite(x)) or not (dt > 0.0):
        return None
    n = x.size
    seg = 1 << int(math.floor(math.log2(max(2.0 * n / (PSD_FLOOR_MIN_SEGMENTS + 1), 1.0))))
    if seg < 64:
        return None
    u = np.unique(x)
    if u.size < 2:
        return None
    steps = np.diff(u)
    steps = steps[steps > 1e-9 * max(float(np.max(np.abs(u))), 1e-300)]
    if steps.size == 0 or float(np.std(x)) < float(np.min(steps)):
        return None
    rate = (x - x.mean()) / dt
    w = np.hanning(seg)
    starts = np.arange(0, n - seg + 1, seg // 2)
    acc = np.zeros(seg // 2 + 1)
    for s0 in starts:
        y = rate[s0:s0 + seg]
        acc += np.abs(np.fft.rfft((y - y.mean()) * w)) ** 2
    psd = acc / starts.size * (2.0 * dt / float(np.sum(w * w)))  # one-sided, units^2 / Hz
    top = int(math.floor(PSD_FLOOR_MAX_NYQUIST_FRACTION * (seg // 2)))
    # bands of >= PSD_FLOOR_MIN_BINS bins, each about PSD_FLOOR_BAND_RATIO times the last
    edges = [1]
    while edges[-1] < top + 1:
        edges.append(min(top + 1, max(edges[-1] + PSD_FLOOR_MIN_BINS,
                                      int(round(edges[-1] * PSD_FLOOR_BAND_RATIO)))))
    if len(edges) > 2 and edges[-1] - edges[-2] < PSD_FLOOR_MIN_BINS:
        del edges[-2]  # the last band is too narrow: merged into the one before
    meds = [float(np.median(psd[a:b])) for a, b in zip(edges[:-1], edges[1:])]
    if len(meds) < 2:
        return None
    # Welch's equivalent degrees of freedom (Hann, 50 % overlap: 2 K / (1 + 2 c^2), c = 0.167)
    nu = 2.0 * starts.size / (1.0 + 2.0 * 0.167 ** 2)
    median_over_mean = (1.0 - 2.0 / (9.0 * nu)) ** 3  # Wilson-Hilferty
    floor = min(meds) / median_over_mean
    if not (floor > 0.0):
        return None
    return math.sqrt(floor / 2.0)
