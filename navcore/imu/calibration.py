"""Deterministic IMU errors from a calibration sequence (the paper's section 5.1: "for the
deterministic errors, a precise rate table has been used as a calibration device").

Sensor model, for gyros and accelerometers alike (Titterton & Weston 2004, §8.4.2; Groves
2013, eq. 4.16)::

    y_meas = b + K @ y_true,     K = I + diag(s) + M

with ``b`` the bias (rad/s or m/s^2), ``s`` the scale-factor errors (ratio; reported in ppm)
and ``M`` the axis misalignment (small angles, zero diagonal, rad). Each calibration
segment (a rate held on the rate table, or a static orientation) gives the segment mean of
``y_meas`` and the known ``y_true``; three equations per segment, twelve unknowns, solved by
weighted linear least squares. The weight of a segment mean comes from the scatter of
1-second block means inside it (the noise the data itself shows), so parameter sigmas are
the Allan-limited uncertainty of this particular sequence.

Compensation (applied before mechanization)::

    y_true = K^-1 @ (y_meas - b)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class CalibrationError(ValueError):
    """The sequence cannot determine the parameters (too few or degenerate segments)."""


@dataclass(frozen=True)
class SensorCalibration:
    """Estimated deterministic errors of one sensor triad.

    bias : (3,) rad/s (gyro) or m/s^2 (accel).  scale : (3,) ratio (ppm = 1e6 * scale).
    misalignment : (3, 3) rad, zero diagonal.  K : (3, 3) = I + diag(scale) + misalignment.
    bias_sigma, scale_sigma : (3,); misalignment_sigma : (3, 3) (1-sigma).
    residuals : (S, 3) segment-mean residuals after the fit (same units as bias).
    segment_sigma : (S, 3) 1-sigma of each segment mean used as its weight.
    """

    bias: np.ndarray
    scale: np.ndarray
    misalignment: np.ndarray
    K: np.ndarray
    bias_sigma: np.ndarray
    scale_sigma: np.ndarray
    misalignment_sigma: np.ndarray
    residuals: np.ndarray
    segment_sigma: np.ndarray

    def compensate(self, y_meas: np.ndarray) -> np.ndarray:
        """Rates/specific forces (N, 3) with bias removed and K inverted."""
        return (np.linalg.solve(self.K, (np.asarray(y_meas) - self.bias).T)).T


def segment_means(rate: np.ndarray, segments: list[tuple[int, int]], block: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean of ``rate`` (N, 3) over each ``[i0, i1)`` segment and its 1-sigma.

    The sigma is the standard error of the mean of ``block``-sample block means (so
    correlated noise up to the block length is accounted for); at least 4 blocks needed.
    """
    means = np.empty((len(segments), 3))
    sig = np.empty((len(segments), 3))
    for j, (i0, i1) in enumerate(segments):
        x = rate[i0:i1]
        nb = len(x) // block
        if nb < 4:
            raise CalibrationError(f"segment {j} ({len(x)} samples) is shorter than 4 blocks of {block}")
        bm = x[: nb * block].reshape(nb, block, 3).mean(axis=1)
        means[j] = x.mean(axis=0)
        sig[j] = bm.std(axis=0, ddof=1) / np.sqrt(nb)
    return means, sig


def fit_triad(y_meas_mean: np.ndarray, y_true: np.ndarray, sigma: np.ndarray) -> SensorCalibration:
    """Weighted least squares of ``y_meas = b + K y_true`` over S segments.

    y_meas_mean, y_true, sigma : (S, 3). Row i of the measurement depends on b_i and row i of
    K only, so the three rows are three independent 4-parameter fits.
    """
    y_meas_mean = np.asarray(y_meas_mean, dtype=np.float64)
    y_true = np.asarray(y_true, dtype=np.float64)
    S = len(y_true)
    A = np.column_stack([np.ones(S), y_true])  # (S, 4): [1, wx, wy, wz]
    if S < 4 or np.linalg.matrix_rank(A) < 4:
        raise CalibrationError(
            f"{S} segments with true inputs of rank {np.linalg.matrix_rank(A)}: need at least 4 "
            "segments spanning all three axes (e.g. +/- rates about x, y and z)"
        )
    bias = np.empty(3)
    K = np.empty((3, 3))
    bias_sig = np.empty(3)
    K_sig = np.empty((3, 3))
    resid = np.empty((S, 3))
    floor = np.maximum(np.abs(y_meas_mean).max() * 1e-12, 1e-15)
    for i in range(3):
        w = 1.0 / np.maximum(sigma[:, i], floor)
        Aw = A * w[:, None]
        yw = y_meas_mean[:, i] * w
        coef, *_ = np.linalg.lstsq(Aw, yw, rcond=None)
        cov = np.linalg.inv(Aw.T @ Aw)
        r = y_meas_mean[:, i] - A @ coef
        dof = S - 4
        if dof > 0:
            # inflate by the reduced chi-square when the residuals exceed the noise model
            chi2_red = float(np.sum((r * w) ** 2) / dof)
            cov = cov * max(1.0, chi2_red)
        bias[i] = coef[0]
        K[i] = coef[1:]
        bias_sig[i] = np.sqrt(cov[0, 0])
        K_sig[i] = np.sqrt(np.diag(cov)[1:])
        resid[:, i] = r
    scale = np.diag(K) - 1.0
    mis = K - np.diag(np.diag(K))
    return SensorCalibration(
        bias=bias,
        scale=scale,
        misalignment=mis,
        K=K,
        bias_sigma=bias_sig,
        scale_sigma=np.diag(K_sig).copy(),
        misalignment_sigma=K_sig - np.diag(np.diag(K_sig)),
        residuals=resid,
        segment_sigma=np.asarray(sigma, dtype=np.float64),
    )


def calibrate_segments(
    increments: np.ndarray,
    dt: np.ndarray,
    segments: list[tuple[int, int]],
    y_true: np.ndarray,
    block_s: float = 1.0,
) -> SensorCalibration:
    """Calibrate a triad from per-sample increments.

    increments : (N, 3) angle (rad) or velocity (m/s) increments.  dt : (N,) s.
    segments : S index ranges ``[i0, i1)`` during which the true input is constant.
    y_true : (S, 3) the true body-frame rate (rad/s) or specific force (m/s^2) per segment.
    block_s : length of the blocks whose scatter sets each segment's weight.
    """
    dt = np.asarray(dt, dtype=np.float64)
    rate = np.asarray(increments, dtype=np.float64) / dt[:, None]
    block = max(1, int(round(block_s / float(np.median(dt)))))
    means, sig = segment_means(rate, segments, block)
    return fit_triad(means, y_true, sig)


def static_specific_force_b(C_nb: np.ndarray, g_n: np.ndarray) -> np.ndarray:
    """Specific force sensed at rest: f_b = -C_bn g_n (the accelerometers read the reaction to
    gravity; Earth-rate centripetal terms are in the normal gravity).

    C_nb : (S, 3, 3); g_n : (3,) or (S, 3). Returns (S, 3).
    """
    g_n = np.broadcast_to(np.asarray(g_n, dtype=np.float64), (len(C_nb), 3))
    return -np.einsum("sji,sj->si", C_nb, g_n)


def rate_table_true_rate_b(
    C_nb_start: np.ndarray, axis_b: np.ndarray, rate_rad_per_s: np.ndarray, omega_ie_n: np.ndarray
) -> np.ndarray:
    """Mean body-frame angular rate over a rate-table segment of whole revolutions.

    While the table turns about ``axis_b`` (unit vector, body axes) at ``rate``, the Earth
    rate components perpendicular to the axis average to zero over whole revolutions, so the
    mean true rate is ``axis_b * (rate + axis_n . omega_ie_n)`` with ``axis_n = C_nb axis_b``
    (the axis is fixed in space). For a non-rotating segment (rate 0) it is the full Earth
    rate in body axes, ``C_bn omega_ie_n``.

    C_nb_start : (S, 3, 3) attitude at the segment start; axis_b : (S, 3);
    rate_rad_per_s : (S,); omega_ie_n : (3,). Returns (S, 3).
    """
    C_nb_start = np.asarray(C_nb_start, dtype=np.float64)
    axis_b = np.asarray(axis_b, dtype=np.float64)
    rate = np.asarray(rate_rad_per_s, dtype=np.float64)
    out = np.empty((len(rate), 3))
    for j in range(len(rate)):
        if rate[j] == 0.0:
            out[j] = C_nb_start[j].T @ omega_ie_n
        else:
            axis_n = C_nb_start[j] @ axis_b[j]
            out[j] = axis_b[j] * (rate[j] + float(axis_n @ omega_ie_n))
    return out


def allan_bias_sigma(Q: float | None, B: float | None, K: float | None, R: float | None,
                     t_avg_s: float, t_span_s: float) -> float:
    """Allan-limited 1-sigma of a bias estimated by averaging ``t_avg_s`` seconds of data
    spread over a run of ``t_span_s`` seconds (IEEE Std 952-1997, Annex C terms):

    ``sigma^2 = Q^2 / t_avg + (2 ln 2 / pi) B^2 + K^2 t_span / 3 + R^2 t_span^2 / 2``

    White noise averages down with the time actually averaged; bias instability sets a floor;
    rate random walk and ramp grow with the span over which the bias is assumed constant.
    ``None`` terms are absent.
    """
    v = 0.0
    if Q:
        v += Q * Q / t_avg_s
    if B:
        v += 2.0 * np.log(2.0) / np.pi * B * B
    if K:
        v += K * K * t_span_s / 3.0
    if R:
        v += R * R * t_span_s * t_span_s / 2.0
    return float(np.sqrt(v))
