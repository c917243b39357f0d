"""Kalman filtering as pure functions, and the state layouts of the filters.

Every filter of the project (KF1, KF2, the one-state heading filter, the 15-state EKF) is a
configuration of the same few functions: :func:`predict`, :func:`correct` (Joseph form,
symmetrized covariance), :func:`correct_gated` (chi-square gate on the normalized innovation
squared), :func:`discretize_series` (truncated Taylor discretization of a continuous-time
linear model, what the filters use) and :func:`van_loan` (its exact reference).
All but :func:`chi2_threshold` / :func:`chi2_thresholds` are ``numba.njit(cache=True)`` and
can be called from other kernels.

State layouts
-------------
A layout says where each block of error states sits in a state vector, so that measurement
models (:mod:`navcore.filters.measurements`) build ``H`` for any filter. It is an int64 array of
:data:`LAYOUT_SIZE` entries indexed by the ``L_*`` constants; ``-1`` marks an absent block:

===============  ===========================================================
``L_N``          number of states
``L_POS``        first index of the NED position error (3 states, m)
``L_VEL``        first index of the NED velocity error (3 states, m/s)
``L_ATT``        first index of the tilt / attitude error (``L_NATT`` states, rad, N-E(-D))
``L_NATT``       number of attitude error states: 2 (Tn, Te) or 3 (with down / yaw)
``L_GYRO``       first index of the gyro bias / drift (3 states, rad/s, body axes)
``L_ACCEL``      first index of the accelerometer bias (3 states, m/s^2, body axes)
``L_YAW``        index of the yaw (heading) error state (rad)
===============  ===========================================================

Error convention (shared by every filter): errors are *INS minus truth*. Position and
velocity errors ``dp = p_ins - p``, ``dv = v_ins - v`` (NED); gyro bias ``b_g = omega_meas -
omega_true``; the attitude error ``psi`` is the small rotation of the computed frame,
``C_nb_ins = (I + [psi x]) C_nb`` ([Groves] eq. 5.109 / 14.6), so ``psi_D`` is the yaw
error. A correction subtracts the estimate: ``C_nb <- (I - [psi x]) C_nb_ins``.

References
----------
.. [Groves] P. D. Groves, "Principles of GNSS, Inertial, and Multisensor Integrated
   Navigation Systems", 2nd ed., Artech House, 2013, §3.2 (KF equations), §3.2.4 (Joseph
   form), §14.2 (INS error models).
.. [VanLoan] C. F. Van Loan, "Computing integrals involving the matrix exponential", IEEE
   Trans. Automatic Control 23(3), 1978, pp. 395-404.
.. [Moler] C. Moler, C. Van Loan, "Nineteen dubious ways to compute the exponential of a
   matrix, twenty-five years later", SIAM Review 45(1), 2003, §3 (scaling and squaring with
   diagonal Pade approximants).
.. [BarShalom] Y. Bar-Shalom, X. R. Li, T. Kirubarajan, "Estimation with Applications to
   Tracking and Navigation", Wiley, 2001, §5.4 (NIS, NEES and chi-square consistency tests).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from navcore.filters.chi2 import chi2_ppf
from navcore.filters.linalg_small import (  # noqa: F401 (mat_mul, mat_mul_t, mat_vec, lu_solve re-exported)
    chol_solve_rows,
    cholesky,
    lu_solve,
    mat_mul,
    mat_mul_into,
    mat_mul_t,
    mat_vec,
    solve_rows,
    symmetrize_inplace,
)

# --- state layouts ------------------------------------------------------------------------
L_N = 0
L_POS = 1
L_VEL = 2
L_ATT = 3
L_NATT = 4
L_GYRO = 5
L_ACCEL = 6
L_YAW = 7
LAYOUT_SIZE = 8


def make_layout(n, pos=-1, vel=-1, att=-1, n_att=0, gyro=-1, accel=-1, yaw=-1) -> np.ndarray:
    """Build a layout array (see the module docstring).

    Parameters
    ----------
    n : int
        Number of states.
    pos, vel, att, gyro, accel, yaw : int
        First index of each block, -1 when absent.
    n_att : int
        2 for a tilt-only attitude error (Tn, Te), 3 for a full attitude error.

    Returns
    -------
    ndarray, shape (LAYOUT_SIZE,), int64
    """
    lay = np.full(LAYOUT_SIZE, -1, dtype=np.int64)
    lay[L_N] = n
    lay[L_POS] = pos
    lay[L_VEL] = vel
    lay[L_ATT] = att
    lay[L_NATT] = n_att
    lay[L_GYRO] = gyro
    lay[L_ACCEL] = accel
    if yaw < 0 and att >= 0 and n_att == 3:
        yaw = att + 2
    lay[L_YAW] = yaw
    return lay


# KF1: the paper's reduced model [dpos_ned (3), dvel_ned (3)] (the paper estimates velocity
# errors; position errors are added here so that KF1 takes the GPS position too).
KF1_N = 6
KF1_POS = slice(0, 3)
KF1_VEL = slice(3, 6)
LAYOUT_KF1 = make_layout(KF1_N, pos=0, vel=3)

# KF2: the paper's eight states [Tn, Te, eVN, eVE, eVD, Gbx, Gby, Gbz] (section 3.3), and
# three accelerometer-bias states [Abx, Aby, Abz] (an extension of the paper: with
# ``kf2_accel_bias_states`` off they have no variance and no noise, and the filter is the
# paper's eight-state one to the last bit).
KF2_N = 11
KF2_PAPER_N = 8
KF2_TILT = slice(0, 2)
KF2_VEL = slice(2, 5)
KF2_GYRO = slice(5, 8)
KF2_ACCEL = slice(8, 11)
LAYOUT_KF2 = make_layout(KF2_N, vel=2, att=0, n_att=2, gyro=5, accel=8)

# One-state heading filter (yaw error), aided by GPS course over ground or a magnetometer
# (KF2 has no yaw state).
HDG_N = 1
LAYOUT_HEADING = make_layout(HDG_N, yaw=0)

# 15-state error-state EKF [dpos_ned, dvel_ned, psi_ned, gyro_bias_b, accel_bias_b].
EKF15_N = 15
EKF15_POS = slice(0, 3)
EKF15_VEL = slice(3, 6)
EKF15_ATT = slice(6, 9)
EKF15_GYRO = slice(9, 12)
EKF15_ACCEL = slice(12, 15)
LAYOUT_EKF15 = make_layout(EKF15_N, pos=0, vel=3, att=6, n_att=3, gyro=9, accel=12)

# The same EKF with scale-factor states: [EKF15 states, gyro scale_b (3), accel scale_b (3)]
# (dimensionless residual scale factors, measured / true - 1, per body axis).
EKF21_N = 21
EKF21_GYRO_SCALE = slice(15, 18)
EKF21_ACCEL_SCALE = slice(18, 21)
LAYOUT_EKF21 = make_layout(EKF21_N, pos=0, vel=3, att=6, n_att=3, gyro=9, accel=12)


#: After this many consecutive gated-out GPS fixes the next is accepted, with the filter's
#: position (velocity) covariance inflated by the innovation: the filter lost the GPS, e.g.
#: after an outage whose error grew beyond the model. Shared by every filter.
GATE_RECOVERY_FIXES = 3


# --- small dense kernels: navcore.filters.linalg_small (no BLAS / LAPACK call), under the names the
# filters use ------------------------------------------------------------------------------
_mat_mul_into = mat_mul_into
_symmetrize_inplace = symmetrize_inplace
_cholesky = cholesky
_chol_solve_rows = chol_solve_rows


# --- filter steps -------------------------------------------------------------------------
@njit(cache=True)
def record_innovation(inn_t, inn_kind, inn_z, inn_sig, inn_nis, inn_thr, inn_acc, j, t, kind, y, S, nis,
                      thr, acc):
    """Write one innovation into row ``j`` of the innovation log arrays and return the next
    row: time ``t``, measurement ``kind`` (``MEAS_*``), innovation ``y`` (m,), its sigmas
    ``sqrt(diag(S))``, NIS, gate threshold and accepted flag. A full log (``j`` at its
    capacity) is left unchanged."""
    if j >= inn_t.shape[0]:
        return j
    m = y.shape[0]
    inn_t[j] = t
    inn_kind[j] = kind
    for i in range(m):
        inn_z[j, i] = y[i]
        inn_sig[j, i] = np.sqrt(S[i, i])
    inn_nis[j] = nis
    inn_thr[j] = thr
    inn_acc[j] = acc
    return j + 1


@njit(cache=True)
def symmetrize(P):
    """``(P + P^T) / 2``.

    Parameters
    ----------
    P : ndarray, shape (n, n)

    Returns
    -------
    ndarray, shape (n, n)
    """
    return 0.5 * (P + P.T)


@njit(cache=True, inline="always")
def assign_state(x, P, xP):
    """``x[:], P[:, :] = xP[0], xP[1]``: kernels update their filter state in place. An
    array variable rebound inside a numba loop is reference-counted on every iteration,
    even where the rebinding branch is not taken (measured: 16 ns per array per sample)."""
    x[:] = xP[0]
    P[:, :] = xP[1]


@njit(cache=True)
def predict(x, P, Phi, Qd):
    """Time update ``x <- Phi x``, ``P <- Phi P Phi^T + Qd`` ([Groves] eq. 3.14-3.15).

    Parameters
    ----------
    x : ndarray, shape (n,)
        State estimate.
    P : ndarray, shape (n, n)
        Error covariance.
    Phi : ndarray, shape (n, n)
        State transition matrix over the interval.
    Qd : ndarray, shape (n, n)
        Discrete process noise covariance over the interval.

    Returns
    -------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n)
        Symmetrized.
    """
    n = x.shape[0]
    x_new = mat_vec(Phi, x)
    P_new = propagate_covariance(Phi, P, Qd, np.empty((n, n)), np.empty((n, n)), np.empty((n, n)))
    return x_new, P_new


@njit(cache=True)
def propagate_covariance(Phi, P, Qd, T, PhiT, C):
    """``Phi P Phi^T + Qd``, symmetrized (``0.5 (M + M^T)``), as a new array; ``T``,
    ``PhiT``, ``C`` (n, n) are scratch (kernels pass the same ones at every epoch).

    ``(Phi P) Phi^T`` is computed as ``(Phi P) (Phi^T)`` with the transpose copied, so both
    products have a contiguous inner loop (``Phi``'s zeros skipped in the first); each
    element is the same sum of the same products as ``mat_mul_t(mat_mul(Phi, P), Phi)``.
    """
    n = P.shape[0]
    mat_mul_into(Phi, P, T)
    for i in range(n):
        for j in range(n):
            PhiT[i, j] = Phi[j, i]
    mat_mul_into(T, PhiT, C)
    for i in range(n):
        for j in range(n):
            C[i, j] += Qd[i, j]
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (C[i, j] + C[j, i])
    return out


@njit(cache=True)
def _innovation(x, P, z, H, R):
    # y = z - H x, B = P H^T (n, m), S = H B + R (symmetrized)
    n = x.shape[0]
    m = z.shape[0]
    B = mat_mul_t(P, H)
    y = np.empty(m)
    for r in range(m):
        s = z[r]
        for j in range(n):
            s -= H[r, j] * x[j]
        y[r] = s
    S = mat_mul(H, B)
    for a in range(m):
        for b in range(m):
            S[a, b] += R[a, b]
    _symmetrize_inplace(S)
    return y, S, B


@njit(cache=True)
def _nis(S, y):
    L, ok = _cholesky(S)
    u = solve_rows(S, y.reshape(1, -1), L, ok)[0]
    nis = 0.0
    for i in range(y.shape[0]):
        nis += y[i] * u[i]
    return nis, L, ok


@njit(cache=True)
def innovation_stats(x, P, z, H, R):
    """Innovation ``y = z - H x``, its covariance ``S = H P H^T + R`` and ``NIS = y^T S^-1 y``.

    Parameters
    ----------
    x : (n,); P : (n, n); z : (m,); H : (m, n); R : (m, m)

    Returns
    -------
    y : ndarray, shape (m,)
    S : ndarray, shape (m, m)
    nis : float
        Normalized innovation squared, chi-square with m degrees of freedom for a
        consistent filter ([BarShalom] §5.4.2).
    """
    y, S, B = _innovation(x, P, z, H, R)
    nis, L, ok = _nis(S, y)
    return y, S, nis


@njit(cache=True)
def _joseph_update(x, P, y, S, B, L, ok, H, R):
    # K = B S^-1; x + K y; Joseph (I - K H) P (I - K H)^T + K R K^T evaluated by
    # distributing the products: A P = P - K B^T, then (A P) A^T = A P - (A P H^T) K^T,
    # which is the same function of K (first-order insensitive to errors in K) at O(n^2 m)
    n = x.shape[0]
    m = y.shape[0]
    K = solve_rows(S, B, L, ok)
    x_new = x.copy()
    for i in range(n):
        s = 0.0
        for r in range(m):
            s += K[i, r] * y[r]
        x_new[i] += s
    AP = P - mat_mul_t(K, B)
    APHt = mat_mul_t(AP, H)
    P_new = AP - mat_mul_t(APHt, K) + mat_mul_t(mat_mul(K, R), K)
    _symmetrize_inplace(P_new)
    return x_new, P_new


@njit(cache=True)
def correct(x, P, z, H, R):
    """Measurement update with the Joseph-form covariance ([Groves] eq. 3.17-3.19, 3.58).

    ``K = P H^T S^-1``, ``x <- x + K (z - H x)``,
    ``P <- (I - K H) P (I - K H)^T + K R K^T``, then symmetrized. ``S`` is factored by
    Cholesky (Gaussian elimination with partial pivoting if it is not numerically positive
    definite, :func:`navcore.filters.linalg_small.solve_rows`); the Joseph
    product is evaluated as ``A P - (A P H^T) K^T + K R K^T`` with ``A P = P - K (P H^T)^T``
    (the same expression, O(n^2 m) instead of O(n^3)).

    Parameters
    ----------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n)
    z : ndarray, shape (m,)
        Measurement (for an error-state filter: INS minus aiding sensor).
    H : ndarray, shape (m, n)
    R : ndarray, shape (m, m)
        Measurement noise covariance.

    Returns
    -------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n)
    innovation : ndarray, shape (m,)
        ``z - H x`` before the update.
    S : ndarray, shape (m, m)
        Innovation covariance.
    nis : float
        ``innovation^T S^-1 innovation``.
    """
    y, S, B = _innovation(x, P, z, H, R)
    nis, L, ok = _nis(S, y)
    x_new, P_new = _joseph_update(x, P, y, S, B, L, ok, H, R)
    return x_new, P_new, y, S, nis


@njit(cache=True)
def correct_gated(x, P, z, H, R, threshold):
    """:func:`correct` behind a chi-square gate on the NIS.

    The measurement is rejected (state and covariance unchanged) when
    ``NIS > threshold``; use :func:`chi2_threshold` to get the threshold for a gate
    probability. ``threshold <= 0`` or ``inf`` disables the gate.

    Parameters
    ----------
    x, P, z, H, R
        As in :func:`correct`.
    threshold : float
        Gate on the NIS (chi-square quantile with ``m`` degrees of freedom).

    Returns
    -------
    x, P, innovation, S, nis
        As in :func:`correct` (``x, P`` unchanged when rejected).
    accepted : bool
    """
    y, S, B = _innovation(x, P, z, H, R)
    nis, L, ok = _nis(S, y)
    if threshold > 0.0 and nis > threshold:
        return x.copy(), P.copy(), y, S, nis, False
    x_new, P_new = _joseph_update(x, P, y, S, B, L, ok, H, R)
    return x_new, P_new, y, S, nis, True


@njit(cache=True)
def correct_gated_split(x, P, z, H, R_update, R_gate, threshold):
    """:func:`correct` with ``R_update`` behind a chi-square gate computed with ``R_gate``.

    For a measurement with time-correlated errors that the filter does not carry as states,
    the update uses an inflated white-equivalent noise ``R_update`` (so that a run of fixes
    is not averaged as if independent), while the gate asks whether this one measurement is
    consistent with its *marginal* error distribution ``R_gate`` and the state
    uncertainty: ``NIS = y^T (H P H^T + R_gate)^-1 y``. Gating on the inflated ``R`` would
    let outliers of several marginal sigmas through.

    Parameters
    ----------
    x, P, z, H
        As in :func:`correct`.
    R_update : (m, m)
        Noise covariance of the update.
    R_gate : (m, m)
        Noise covariance of the gate test.
    threshold : float
        Gate on the NIS (``<= 0`` or ``inf`` disables it).

    Returns
    -------
    x, P : updated (unchanged when rejected)
    innovation : (m,)
    S : (m, m)
        ``H P H^T + R_gate`` (the covariance the NIS refers to).
    nis : float
    accepted : bool
    """
    y, S, B = _innovation(x, P, z, H, R_gate)
    nis, L, ok = _nis(S, y)
    if threshold > 0.0 and nis > threshold:
        return x.copy(), P.copy(), y, S, nis, False
    x_new, P_new, _y, _S, _nis2 = correct(x, P, z, H, R_update)
    return x_new, P_new, y, S, nis, True


# --- matrix exponential and Van Loan -------------------------------------------------------
# Pade (6, 6) coefficients c_k = (2q - k)! q! / ((2q)! k! (q - k)!), q = 6 [Moler] eq. 3.1.
_PADE6 = np.array(
    [1.0, 0.5, 5.0 / 44.0, 1.0 / 66.0, 1.0 / 792.0, 1.0 / 15840.0, 1.0 / 665280.0]
)


@njit(cache=True)
def expm(A):
    """Matrix exponential by scaling and squaring with the (6, 6) Pade approximant [Moler].

    ``A`` is scaled by ``2^-s`` so that its infinity norm is at most 0.5, where the (6, 6)
    Pade approximant is accurate to double precision, then squared ``s`` times.

    Parameters
    ----------
    A : ndarray, shape (n, n)

    Returns
    -------
    ndarray, shape (n, n)
        ``exp(A)``.
    """
    n = A.shape[0]
    norm = 0.0
    for i in range(n):
        r = 0.0
        for j in range(n):
            r += abs(A[i, j])
        if r > norm:
            norm = r
    s = 0
    if norm > 0.5:
        s = int(np.ceil(np.log2(norm / 0.5)))
    As = A / (2.0**s)
    I = np.eye(n)
    X = I.copy()
    Nm = I.copy()
    Dm = I.copy()
    sign = 1.0
    for k in range(1, 7):
        X = mat_mul(As, X)
        sign = -sign
        Nm = Nm + _PADE6[k] * X
        Dm = Dm + sign * _PADE6[k] * X
    E = lu_solve(Dm, Nm)
    for _ in range(s):
        E = mat_mul(E, E)
    return E


@njit(cache=True)
def van_loan(F, G, Qc, dt):
    """Exact discretization of ``x' = F x + G w``, ``E[w w^T] = Qc delta(t)`` over ``dt``.

    Van Loan's method [VanLoan]: with
    ``M = [[-F, G Qc G^T], [0, F^T]] dt`` and ``exp(M) = [[., E12], [0, E22]]``,
    ``Phi = E22^T`` and ``Qd = Phi E12`` (``F`` constant over the interval).

    Parameters
    ----------
    F : ndarray, shape (n, n)
        Continuous-time system matrix (1/s).
    G : ndarray, shape (n, r)
        Noise input matrix.
    Qc : ndarray, shape (r, r)
        Power spectral density of the white noise ``w`` (units^2 / s per unit of state rate).
    dt : float
        Interval (s).

    Returns
    -------
    Phi : ndarray, shape (n, n)
        ``exp(F dt)``.
    Qd : ndarray, shape (n, n)
        ``int_0^dt Phi(s) G Qc G^T Phi(s)^T ds``, symmetrized.
    """
    n = F.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -F * dt
    M[:n, n:] = mat_mul_t(mat_mul(G, Qc), G) * dt
    M[n:, n:] = F.T * dt
    E = expm(M)
    Phi = E[n:, n:].T.copy()
    Qd = mat_mul(Phi, E[:n, n:])
    return Phi, symmetrize(Qd)


@njit(cache=True)
def discretize_series(F, G, Qc, dt, order):
    """Discretization of ``x' = F x + G w`` by the truncated Taylor series (the filters' default).

    ``Phi = sum_{k=0..order} (F dt)^k / k!`` and, with ``Q = G Qc G^T``,
    ``Qd = sum_{k=1..order} M_k dt^k / k!``, ``M_1 = Q``, ``M_{k+1} = F M_k + M_k F^T``:
    the Taylor series of the solution of the Lyapunov equation ``Qd' = F Qd + Qd F^T + Q``,
    ``Qd(0) = 0``, i.e. of ``int_0^dt Phi(s) Q Phi(s)^T ds``. Order 2 is
    ``Phi = I + F dt + F^2 dt^2 / 2`` and ``Qd = Q dt + (F Q + Q F^T) dt^2 / 2``
    ([Groves] eq. 3.34 and 3.46-3.47 carried one order further).

    Truncation error. The remainder of each series is bounded by
    ``(|F| dt)^(order+1) / (order+1)! exp(|F| dt)`` relative to ``|Phi|``, which is useless
    for the INS error models (``|F| dt ~ g dt ~ 5`` at ``dt = 0.5 s``); their large
    couplings, however, form chains without loops (KF2: drift -> tilt -> velocity; EKF15:
    gyro bias -> attitude -> velocity -> position, accelerometer bias -> velocity ->
    position), so ``F^k`` for ``k >= 4`` (KF2: ``k >= 3``) holds only products with the slow
    rates that close loops: ``beta`` (<= 1e-3 /s), the Earth rate (7.3e-5 rad/s), the
    Schuler frequency squared ``g / R`` (1.5e-6 /s^2) and ``v / R``. Measured at
    ``dt = 0.5 s`` against :func:`van_loan` (largest difference of ``Phi`` relative to the
    largest element of its row; of ``Qd`` relative to ``sqrt(Qd_ii Qd_jj)``), both IMU
    profiles:

    ==========================  =============  =============  =============  =============
    model                       order 2        order 3        order 4        order 5
    ==========================  =============  =============  =============  =============
    KF2 (8 states), Phi / Qd    1e-4 / 4e-4    5e-8 / 1e-6    2e-11 / 2e-8   5e-15 / 2e-11
    EKF15 (20 m/s), Phi / Qd    0.14 / 1       6e-5 / 0.8     2e-8 / 0.7     5e-12 / 2e-5
    ==========================  =============  =============  =============  =============

    (the EKF15 position noise enters only through the gyro noise -> attitude -> velocity ->
    position chain, whose leading term is ``dt^5``: order 5 is the first to carry it). The
    filters use order 4 (KF2), 3 (KF1, exact since ``F^2 = 0``) and 5 (EKF15); the bounds
    are checked in ``tests/test_kalman.py``.

    Parameters
    ----------
    F : ndarray, shape (n, n)
        Continuous-time system matrix (1/s), constant over the interval.
    G : ndarray, shape (n, r)
    Qc : ndarray, shape (r, r)
        PSD of the white noise ``w``.
    dt : float
        Interval (s).
    order : int
        Highest power of ``dt`` kept (>= 1).

    Returns
    -------
    Phi : ndarray, shape (n, n)
    Qd : ndarray, shape (n, n)
        Symmetrized.
    """
    n = F.shape[0]
    Phi = np.eye(n)
    term = np.eye(n)
    tmp = np.empty((n, n))
    Mk = mat_mul_t(mat_mul(G, Qc), G)
    _symmetrize_inplace(Mk)
    Qd = Mk * dt
    c = dt
    for k in range(1, order + 1):
        # Phi term (F dt)^k / k!
        _mat_mul_into(F, term, tmp)
        f = dt / k
        for i in range(n):
            for j in range(n):
                term[i, j] = tmp[i, j] * f
                Phi[i, j] += term[i, j]
        if k < order:
            # M_{k+1} = F M_k + (F M_k)^T, term dt^(k+1) / (k+1)!
            _mat_mul_into(F, Mk, tmp)
            c = c * dt / (k + 1)
            for i in range(n):
                for j in range(n):
                    Mk[i, j] = tmp[i, j] + tmp[j, i]
                    Qd[i, j] += Mk[i, j] * c
    _symmetrize_inplace(Qd)
    return Phi, Qd


# --- chi-square gate (setup time, not njit) -----------------------------------------------
def chi2_threshold(dof: int, probability: float) -> float:
    """Chi-square quantile: the NIS gate for ``dof`` degrees of freedom.

    A measurement from a consistent filter passes with ``probability``
    ([BarShalom] §5.4.2). Computed at setup time by :func:`navcore.filters.chi2.chi2_ppf`
    (bisection on the regularized incomplete gamma function, no SciPy; within 1e-14
    relative of ``scipy.stats.chi2.ppf`` for ``dof`` 1..16 up to ``probability = 1 -
    1e-9``); pass the number to the kernels.

    Parameters
    ----------
    dof : int
        Measurement dimension (>= 1).
    probability : float
        Gate probability in (0, 1), e.g. 0.9999.

    Returns
    -------
    float
        ``F^-1_{chi2(dof)}(probability)``.
    """
    if dof < 1:
        raise ValueError(f"dof must be >= 1, got {dof}")
    if not (0.0 < probability < 1.0):
        raise ValueError(f"probability must be in (0, 1), got {probability}")
    return float(chi2_ppf(float(probability), float(dof)))


def chi2_thresholds(probability: float, max_dof: int = 15) -> np.ndarray:
    """Table of :func:`chi2_threshold` for ``dof = 0..max_dof`` (entry 0 is ``inf``).

    Parameters
    ----------
    probability : float
        Gate probability in (0, 1).
    max_dof : int
        Largest measurement dimension needed.

    Returns
    -------
    ndarray, shape (max_dof + 1,)
        ``table[m]`` is the gate for an ``m``-dimensional measurement.
    """
    out = np.full(max_dof + 1, np.inf)
    for m in range(1, max_dof + 1):
        out[m] = chi2_threshold(m, probability)
    return out


def nees(err: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Normalized estimation error squared ``e^T P^-1 e`` per epoch ([BarShalom] §5.4.2).

    Parameters
    ----------
    err : ndarray, shape (K, m)
        Estimation errors.
    P : ndarray, shape (K, m, m)
        Covariances claimed by the filter.

    Returns
    -------
    ndarray, shape (K,)
        chi-square with m degrees of freedom for a consistent filter.
    """
    sol = np.linalg.solve(P, err[..., None])[..., 0]
    return np.einsum("ki,ki->k", err, sol)
