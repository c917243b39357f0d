"""Rauch-Tung-Striebel smoother over the closed-loop full-state EKF (:mod:`navcore.filters.ekf15`).

The recursion runs over the whole state vector of the run: 15 states, plus the scale
factors and the GPS position error states when the run carries them (``n`` = 15 to 24).

Closed-loop form
----------------
The EKF resets its error state after every epoch: the nominal trajectory ``N`` (the INS
with the feedback applied) is corrected by ``x+_k`` at epoch ``k`` and propagated freely to
epoch ``k+1``. Write ``N-_k`` / ``N+_k`` for the nominal before / after the reset and let
``e_k`` be the error (nominal minus truth) *relative to* ``N+_k``. Then

* filtered: ``E[e_k | z_1..k] = 0`` with covariance ``P+_k`` (the reset moved the estimate
  into the nominal);
* predicted: the error relative to ``N-_{k+1}`` is ``Phi_k e_k + w_k``, estimate ``0``,
  covariance ``P-_{k+1}``;
* the error relative to ``N-_{k+1}`` equals the error relative to ``N+_{k+1}`` plus the
  applied correction ``x+_{k+1}`` (``N+ = N- (-) x+``, to first order).

The standard RTS recursion (Rauch, Tung, Striebel 1965; Gelb 1974 §5.2;
[Groves] §3.4.2) ``x^s_k = x+_k + A_k (x^s_{k+1} - x-_{k+1})``,
``A_k = P+_k Phi_k^T (P-_{k+1})^-1``, ``P^s_k = P+_k + A_k (P^s_{k+1} - P-_{k+1}) A_k^T``,
written for these errors gives, with ``s_k`` the smoothed error relative to ``N+_k``::

    s_K = 0,    s_k = A_k (x+_{k+1} + s_{k+1}),
    P^s_K = P+_K,   P^s_k = P+_k + A_k (P^s_{k+1} - P-_{k+1}) A_k^T,

and the smoothed state at epoch ``k`` is ``N+_k`` corrected by ``s_k``
(:func:`navcore.filters.ekf15_model.apply_correction`, the same function as the filter's reset).
Between epochs the nominal is propagated from ``N+_k``; its error goes from ``s_k`` at
``t_k`` to ``x+_{k+1} + s_{k+1}`` at ``t_{k+1}^-`` and is interpolated linearly in time
(the interval is 0.5 s: the error dynamics are far slower). Sigmas: the square roots of
``diag(P^s)``, interpolated linearly between epochs.

GPS position error states (:mod:`navcore.filters.ekf15`, "GPS position error states") are smoothed
with the others: their "nominal" is the filter's running estimate ``b_hat``, which
propagates with the same ``Phi`` block (``exp(-dt / tau)``) and takes each correction, so
the closed-loop form above holds for them unchanged (with ``b = b_hat + s``:
:func:`smoothed_gps_error`). Without them the fixes' white-equivalent noise makes the
backward pass take the correlated fixes after an outage as independent: the smoothed
solution at the end of the outage is pinned to the GPS error of those fixes. With them the
smoother sees that the fixes share one slowly varying error and weighs the INS
propagated through the outage against it ([Groves] ch. 3 and 14).

An epoch where the filter re-initialized its heading (``EPOCH_HEADING_RESET``: a hard
reset, not a Kalman update) breaks the chain: the recursion restarts there, and epochs
before it keep the filtered solution.

References
----------
.. [Groves] P. D. Groves, "Principles of GNSS, Inertial, and Multisensor Integrated
   Navigation Systems", 2nd ed., Artech House, 2013, ch. 3 (Kalman filter-based estimation:
   the RTS smoother, time-correlated measurement noise), ch. 14 (INS/GNSS integration).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from navcore.filters.ekf15_model import EPOCH_HEADING_RESET, IA, IP, IV, apply_correction_into, euler_sigma
from navcore.filters.ekf15 import Ekf15Run, filter_log_from_run, run_ekf15_full, uses_gps_error_states
from navcore.filters.linalg_small import cholesky, mat_mul_into, mat_vec, solve_rows
from navcore.engine.nav_types import GpsData, ImuData, Mounting, NavSolution, VariantResult
from navcore.ins.rotations import euler_from_quat, euler_from_quat_batch


@njit(cache=True, nogil=True)
def rts_closed_loop(x_plus, P_minus, P_plus, Phi, flags):
    """Backward pass of the closed-loop RTS smoother (module doc).

    Parameters
    ----------
    x_plus : (K, n) corrections applied at each epoch.
    P_minus, P_plus : (K, n, n) covariances before / after each epoch's update.
    Phi : (K, n, n) ``Phi[k]`` maps the error after epoch ``k-1`` to epoch ``k``.
    flags : (K,) int epoch flags (``EPOCH_HEADING_RESET`` breaks the chain).

    Returns
    -------
    s : (K, n) smoothed error relative to the post-reset nominal at each epoch.
    Ps : (K, n, n) smoothed covariance.
    """
    K = x_plus.shape[0]
    n = x_plus.shape[1]
    s = np.zeros((K, n))
    Ps = np.empty((K, n, n))
    if K == 0:
        return s, Ps
    Ps[K - 1] = P_plus[K - 1]
    # products with a contiguous inner loop (the transposes are copied); each element is
    # the same sum of the same products as P+ Phi^T and (A D) A^T term by term
    T = np.empty((n, n))
    B = np.empty((n, n))
    At = np.empty((n, n))
    D = np.empty((n, n))
    AD = np.empty((n, n))
    ADA = np.empty((n, n))
    w = np.empty(n)
    broken = False
    for k in range(K - 2, -1, -1):
        if broken or (flags[k + 1] & EPOCH_HEADING_RESET) != 0:
            broken = True
            Ps[k] = P_plus[k]
            continue
        Pm = P_minus[k + 1]
        Pp = P_plus[k]
        # A = P+ Phi^T Pm^-1: the rows of P+ Phi^T times Pm^-1 (Pm symmetric; Cholesky, or
        # Gaussian elimination if Pm is not numerically positive definite). P+ is
        # symmetric, so P+ Phi^T = (Phi P+)^T, and Phi's zeros are skipped.
        L, ok = cholesky(Pm)
        mat_mul_into(Phi[k + 1], Pp, T)
        for i in range(n):
            for j in range(n):
                B[i, j] = T[j, i]
        A = solve_rows(Pm, B, L, ok)
        for i in range(n):
            w[i] = x_plus[k + 1, i] + s[k + 1, i]
        s[k] = mat_vec(A, w)
        for i in range(n):
            for j in range(n):
                D[i, j] = Ps[k + 1, i, j] - Pm[i, j]
                At[i, j] = A[j, i]
        mat_mul_into(A, D, AD)
        mat_mul_into(AD, At, ADA)
        for i in range(n):
            for j in range(n):
                Ps[k, i, j] = 0.5 * ((Pp[i, j] + ADA[i, j]) + (Pp[j, i] + ADA[j, i]))
    return s, Ps


@njit(cache=True, nogil=True)
def _apply_smoothing(lat, lon, h, v, q, rows, e_t, t_nav, s, x_plus, sig_s, out_lat, out_lon,
                     out_h, out_v, out_q, out_sig):
    # rows[k]: nav row of epoch k (post-reset nominal); see the module doc
    n_rows = lat.shape[0]
    K = rows.shape[0]
    n = s.shape[1]
    corr = np.zeros(n)
    for r in range(n_rows):
        out_lat[r] = lat[r]
    k = 0
    for r in range(n_rows):
        while k < K and rows[k] < r:
            k += 1
        # epoch k is the first with rows[k] >= r
        if k < K and rows[k] == r:
            for i in range(n):
                corr[i] = s[k, i]
            sg = sig_s[k]
        elif k == 0:
            # before the first epoch: same nominal segment as the first epoch's pre-reset
            for i in range(n):
                corr[i] = x_plus[0, i] + s[0, i]
            sg = sig_s[0]
        elif k >= K:
            for i in range(n):
                corr[i] = s[K - 1, i]
            sg = sig_s[K - 1]
        else:
            # between epoch k-1 (post reset) and epoch k (pre reset)
            t0 = e_t[k - 1]
            t1 = e_t[k]
            a = (t_nav[r] - t0) / (t1 - t0)
            for i in range(n):
                corr[i] = (1.0 - a) * s[k - 1, i] + a * (x_plus[k, i] + s[k, i])
            sg = (1.0 - a) * sig_s[k - 1] + a * sig_s[k]
        la, lo, hh = apply_correction_into(lat[r], lon[r], h[r], v[r], q[r], corr, out_v[r], out_q[r])
        out_lat[r] = la
        out_lon[r] = lo
        out_h[r] = hh
        out_sig[r] = sg


@njit(cache=True, nogil=True)
def _epoch_sigmas(Ps, q_nb, rows):
    """Per-epoch sigmas ``[pos (3), vel (3), euler (3)]`` (K, 9) from the smoothed
    covariances ``Ps`` (K, n, n), the yaw of the nav row ``rows[k]`` of each epoch."""
    K = Ps.shape[0]
    sig = np.empty((K, 9))
    for k in range(K):
        for i in range(3):
            sig[k, i] = np.sqrt(max(Ps[k, IP + i, IP + i], 0.0))
            sig[k, 3 + i] = np.sqrt(max(Ps[k, IV + i, IV + i], 0.0))
        yaw = euler_from_quat(q_nb[rows[k]])[2]
        sig[k, 6:9] = euler_sigma(Ps[k, IA:IA + 3, IA:IA + 3], yaw)
    return sig


def smooth_run(run: Ekf15Run) -> tuple[NavSolution, np.ndarray, np.ndarray]:
    """Smoothed navigation solution of an EKF run.

    Returns
    -------
    nav : NavSolution
        At the IMU rate, smoothed states and sigmas.
    s : (K, n) smoothed errors (relative to the post-reset nominal) at the epochs, ``n``
        the run's state size (``run.x_plus.shape[1]``).
    Ps : (K, n, n) smoothed covariances.
    """
    s, Ps = rts_closed_loop(run.x_plus, run.P_minus, run.P_plus, run.Phi,
                            run.epoch_flags.astype(np.int64))
    nav = run.nav
    K = s.shape[0]
    rows = run.epoch_row.astype(np.int64)
    sig = _epoch_sigmas(Ps, np.ascontiguousarray(nav.q_nb), rows)
    n_rows = nav.t_s.shape[0]
    out_lat = np.empty(n_rows)
    out_lon = np.empty(n_rows)
    out_h = np.empty(n_rows)
    out_v = np.empty((n_rows, 3))
    out_q = np.empty((n_rows, 4))
    out_sig = np.empty((n_rows, 9))
    if K == 0:
        return nav, s, Ps
    _apply_smoothing(nav.lat_rad, nav.lon_rad, nav.height_m, nav.vel_n, nav.q_nb,
                     rows, run.epoch_t_s, nav.t_s, s, run.x_plus, sig,
                     out_lat, out_lon, out_h, out_v, out_q, out_sig)
    nav_s = NavSolution(
        t_s=nav.t_s.copy(), lat_rad=out_lat, lon_rad=out_lon, height_m=out_h, vel_n=out_v,
        q_nb=out_q, euler_rad=euler_from_quat_batch(out_q), sigma_pos_ned_m=out_sig[:, 0:3],
        sigma_vel_ned_m_per_s=out_sig[:, 3:6], sigma_euler_rad=out_sig[:, 6:9],
        mode=nav.mode.copy(),
    )
    return nav_s, s, Ps


def smoothed_gps_error(run: Ekf15Run, s: np.ndarray, Ps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed GPS position error (GPS minus truth, NED, m) at the filter epochs and its
    1-sigma: ``run.gps_error + s[:, i:i+3]``, ``sqrt(diag(Ps))[:, i:i+3]`` with ``i =
    run.gps_error_index`` (module doc).

    Returns
    -------
    b : (K, 3) m;  sigma : (K, 3) m

    Raises
    ------
    ValueError
        The run has no GPS error states.
    """
    i = run.gps_error_index
    if i < 0 or run.gps_error is None:
        raise ValueError("the run carries no GPS error states (FilterConfig.gps_error_states)")
    d = np.sqrt(np.maximum(np.diagonal(Ps, axis1=1, axis2=2), 0.0))
    return run.gps_error + s[:, i:i + 3], d[:, i:i + 3]


def run_smoother(imu: ImuData, gps: GpsData | None, config, mounting: Mounting, initial,
                 **kw) -> VariantResult:
    """The ``smoother`` variant: the full-state EKF forward, RTS backward.

    Same arguments as :func:`navcore.filters.ekf15.run_ekf15` (keywords go to
    :func:`navcore.filters.ekf15.run_ekf15_full`); the forward pass carries the GPS position error
    states unless ``config.gps_error_states`` is ``"none"``
    (:func:`navcore.filters.ekf15.uses_gps_error_states`). The FilterLog's ``ins_error`` holds, per epoch,
    the smoothed error ``s`` of the filter's corrected solution (what the smoother removes
    from it) and ``ins_error_sigma`` the smoothed sigmas; the bias columns are the filter's
    running bias estimates.
    """
    kw.setdefault("gps_error_states", uses_gps_error_states(config, "smoother", kw.get("gps_pos_correlation_s")))
    run = run_ekf15_full(imu, gps, config, mounting, initial, **kw)
    nav_s, s, Ps = smooth_run(run)
    filt = filter_log_from_run(run, x=s, P=Ps)
    return VariantResult(name="smoother", nav=nav_s, filt=filt, innovations=run.innovations,
                         events=list(run.events), alignment=dict(run.alignment))

