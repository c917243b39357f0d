"""IMU-to-GNSS time offset from the data: acceleration consistency.

A logger that stamps the IMU and the GNSS on different clocks, or the IMU with its
reception time, leaves the two streams offset by tens to hundreds of milliseconds. The
offset ``delta`` (s) is the time to *add* to the IMU's stamps: the IMU sample stamped
``t`` was taken at ``t + delta`` on the GNSS's clock.

Method (the acceleration-consistency test of the real-data kits' READMEs, done with the
filter's own attitude): with the attitude of a first filter pass, the IMU specific force is
turned into the navigation frame and gravity added, which gives the acceleration at the IMU
rate. Integrated against the kernel of a second difference over a baseline ``T`` (``T -
|s - t|`` for ``|s - t| < T``), it predicts the second difference of positions
``p(t + T) - 2 p(t) + p(t - T)`` that the GNSS fixes give. The predictions evaluated at the
IMU-clock times ``t_j - delta`` are compared with the GNSS second differences at the fix
times ``t_j``; per segment of :data:`SEGMENT_S` a rotation about the vertical (the first pass's
heading error) and a constant (what a small tilt or bias error leaks into the acceleration)
are fitted and removed, and the ``delta`` of least residual over
``[-SEARCH_S, SEARCH_S]`` (a grid of :data:`COARSE_STEP_S`, then :data:`STEP_S` around its
minimum, parabolic refinement) is the estimate.
The attitude errors of the first pass are small against the offset's effect as long as the
vehicle turns or changes speed; a recording without such dynamics shows no minimum and
gives no estimate.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from navcore.arrays import median
from navcore.ins.earth import meridian_radius, normal_gravity, transverse_radius
from navcore.ins.rotations import dcm_from_quat

#: Largest offset searched (s), grid step (s), segment of the per-segment constant (s).
SEARCH_S = 0.5
COARSE_STEP_S = 0.025
STEP_S = 0.0025
SEGMENT_S = 60.0
#: Baseline of the second differences (s, rounded to whole fix intervals, at least one).
BASELINE_S = 2.0
#: An estimate is applied only when its 1-sigma (from the residual's curvature) is at most
#: MAX_SIGMA_S, it lies inside the search range, and it is at least MIN_APPLY_S and one
#: sigma away from 0.
MAX_SIGMA_S = 0.02
MIN_APPLY_S = 0.003

__all__ = ["imu_time_offset", "accel_kernel_sums", "nav_accelerations"]


@njit(cache=True, nogil=True)
def nav_accelerations(t, dt, dv, q, g):
    """Sample mid times (N,) and navigation-frame velocity increments plus gravity (N, 3):
    ``C_nb dv_b + [0, 0, g] dt`` with the attitude at mid-sample (the normalized mean of
    ``q[k]`` and ``q[k + 1]``; ``q`` (N + 1, 4), row 0 at the start of the first sample)."""
    N = t.shape[0]
    an = np.empty((N, 3))
    tm = np.empty(N)
    qm = np.empty(4)
    for k in range(N):
        sgn = 1.0 if (q[k, 0] * q[k + 1, 0] + q[k, 1] * q[k + 1, 1] + q[k, 2] * q[k + 1, 2]
                      + q[k, 3] * q[k + 1, 3]) >= 0.0 else -1.0
        nq = 0.0
        for i in range(4):
            qm[i] = q[k, i] + sgn * q[k + 1, i]
            nq += qm[i] * qm[i]
        nq = np.sqrt(nq)
        for i in range(4):
            qm[i] /= nq
        C = dcm_from_quat(qm)
        for i in range(3):
            an[k, i] = C[i, 0] * dv[k, 0] + C[i, 1] * dv[k, 1] + C[i, 2] * dv[k, 2]
        an[k, 2] += g * dt[k]
        tm[k] = t[k] - 0.5 * dt[k]
    return tm, an


@njit(cache=True, nogil=True)
def accel_kernel_sums(tm, an, t_eval, T):
    """(M, 3) integrals of the navigation-frame accelerations ``an`` (increments at the mid
    times ``tm``, :func:`nav_accelerations`) against the second-difference kernel of
    baseline ``T`` centred on ``t_eval`` (NaN where the samples do not cover it)."""
    N = tm.shape[0]
    M = t_eval.shape[0]
    out = np.full((M, 3), np.nan)
    j0 = 0
    for j in range(M):
        a = t_eval[j] - T
        b = t_eval[j] + T
        if a < tm[0] or b > tm[N - 1]:
            continue
        while j0 < N and tm[j0] < a:
            j0 += 1
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        k = j0
        while k < N and tm[k] < b:
            w = T - abs(tm[k] - t_eval[j])
            s0 += w * an[k, 0]
            s1 += w * an[k, 1]
            s2 += w * an[k, 2]
            k += 1
        out[j, 0] = s0
        out[j, 1] = s1
        out[j, 2] = s2
    return out


def imu_time_offset(t, dt, dv_b, q_nb, gps_t, gps_lat, gps_lon) -> tuple[float, dict]:
    """The IMU time offset (s, to add to the IMU stamps) by acceleration consistency
    (module docstring).

    Parameters
    ----------
    t, dt : (N,) IMU sample end times and periods (s, the IMU's clock);  dv_b : (N, 3)
        velocity increments (vehicle frame, calibrated);  q_nb : (N + 1, 4) attitude of a
        first filter pass (row 0 at the start of the first sample, row k + 1 at the end of
        sample k).
    gps_t, gps_lat, gps_lon : (M,) fixes (s on the GNSS clock, rad).

    Returns
    -------
    (delta, details) : delta 0.0 when there is no clear minimum (``details['applied']``
        False); details holds the estimate, the residuals at it and at 0, and the fixes used.
    """
    info = {"applied": False, "estimate_s": float("nan"), "fixes": 0}
    t = np.ascontiguousarray(t, dtype=np.float64)
    gt = np.asarray(gps_t, dtype=np.float64)
    lat = np.asarray(gps_lat, dtype=np.float64)
    lon = np.asarray(gps_lon, dtype=np.float64)
    ok = np.isfinite(lat) & np.isfinite(lon) & (gt > t[0] + SEARCH_S + 10.0) & (gt < t[-1] - SEARCH_S - 10.0)
    gt, lat, lon = gt[ok], lat[ok], lon[ok]
    if gt.size < 30:
        return 0.0, info
    lat0 = float(lat[0])
    rn = float(meridian_radius(lat0))
    re = float(transverse_radius(lat0)) * np.cos(lat0)
    pn = np.stack([(lat - lat0) * rn, (lon - lon[0]) * re], axis=1)
    T0 = float(median(np.diff(gt)))
    if not T0 > 0:
        return 0.0, info
    s = max(1, int(round(BASELINE_S / T0)))
    T = s * T0
    steps = np.diff(gt)
    bad = np.concatenate([[0], np.cumsum(np.abs(steps - T0) > 0.02 * T0)])
    idx = np.arange(s, gt.size - s)
    idx = idx[bad[idx + s] - bad[idx - s] == 0]
    if idx.size < 30:
        return 0.0, info
    d2g = pn[idx + s] - 2.0 * pn[idx] + pn[idx - s]
    tj = gt[idx]
    seg = np.floor((tj - tj[0]) / SEGMENT_S).astype(np.int64)
    g = float(normal_gravity(lat0, 0.0))
    tm, an = nav_accelerations(t, np.ascontiguousarray(dt, dtype=np.float64),
                               np.ascontiguousarray(dv_b, dtype=np.float64), np.ascontiguousarray(q_nb, dtype=np.float64), g)

    def cost(delta):
        d2i = accel_kernel_sums(tm, an, np.ascontiguousarray(tj - delta), T)[:, :2]
        m = np.all(np.isfinite(d2i), axis=1)
        if m.sum() < 30:
            return np.inf
        a, b, sg = d2i[m], d2g[m], seg[m]
        # per segment, the rotation about the vertical and the constant that best map the
        # IMU's onto the GNSS's (a heading error of the first pass; tilt and bias leakage)
        ss = 0.0
        for k in range(int(sg[-1]) + 1):
            w = sg == k
            if not np.any(w):
                continue
            ac = a[w] - a[w].mean(axis=0)
            bc = b[w] - b[w].mean(axis=0)
            psi = np.arctan2(np.sum(ac[:, 0] * bc[:, 1] - ac[:, 1] * bc[:, 0]), np.sum(ac[:, 0] * bc[:, 0] + ac[:, 1] * bc[:, 1]))
            c_, s_ = np.cos(psi), np.sin(psi)
            e0 = c_ * ac[:, 0] - s_ * ac[:, 1] - bc[:, 0]
            e1 = s_ * ac[:, 0] + c_ * ac[:, 1] - bc[:, 1]
            ss += float(np.sum(e0 * e0 + e1 * e1))
        return float(np.sqrt(ss / a.shape[0]))

    # coarse grid, then a fine one around its minimum, then a parabola through the best three
    coarse = np.arange(-SEARCH_S, SEARCH_S + 1e-9, COARSE_STEP_S)
    cc = np.array([cost(d) for d in coarse])
    if not np.any(np.isfinite(cc)):
        return 0.0, info
    jc = int(np.nanargmin(cc))
    grid = np.arange(coarse[jc] - COARSE_STEP_S, coarse[jc] + COARSE_STEP_S + 1e-9, STEP_S)
    c = np.array([cost(d) for d in grid])
    j = int(np.nanargmin(c))
    est = float(grid[j])
    if 0 < j < grid.size - 1 and np.all(np.isfinite(c[j - 1:j + 2])):
        den = c[j - 1] - 2.0 * c[j] + c[j + 1]
        if den > 0:
            est += STEP_S * 0.5 * (c[j - 1] - c[j + 1]) / den
    c0 = cost(0.0)
    c_best = cost(est)
    # 1-sigma of the estimate from the curvature of the sum of squares J = n c^2 at its
    # minimum: var = 2 s^2 / J'', s^2 = J_min / n (least squares); doubled for the overlap of
    # neighbouring second differences (correlated residuals)
    sigma = float("nan")
    if 0 < j < grid.size - 1:
        c2 = c[j - 1:j + 2] ** 2
        curv = (c2[0] - 2.0 * c2[1] + c2[2]) / STEP_S**2  # (c^2)''
        if curv > 0:
            n = int(idx.size)
            sigma = 2.0 * float(np.sqrt(2.0 * c_best**2 / (n * curv)))
    info.update(estimate_s=est, sigma_s=sigma, residual_m=c_best, residual_at_zero_m=c0, fixes=int(idx.size),
                baseline_s=T, at_search_edge=bool(jc in (0, coarse.size - 1)))
    if (np.isfinite(sigma) and sigma <= MAX_SIGMA_S and abs(est) >= max(MIN_APPLY_S, sigma)
            and not info["at_search_edge"]):
        info["applied"] = True
        return est, info
    return 0.0, info
