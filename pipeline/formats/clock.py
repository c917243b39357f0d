"""The IMU's clock put on the GNSS clock when a logger stamped them differently.

Loggers stamp an IMU with the time since boot, a phone's monotonic clock, or GPS time where
the receiver's log is in UTC (the 18 leap seconds of 2017 on); the fine IMU-to-GNSS time
offset of the processing (:mod:`navcore.engine.timing`) searches half a second only. This
module finds a clock offset of any size from the motion both sensors see: the vehicle's turn
rate. The GNSS course (from the receiver's velocity, or the fixes' position differences)
changes by what the gyros measure about the local vertical; the vertical is the direction of
the specific force averaged over a second, so no mounting is needed.

Method (:func:`align_imu_clock`):

1. IMU: the rate about the vertical ``w_d = -w . f_hat`` (``f_hat`` the unit specific force,
   averaged over :data:`VERTICAL_WINDOW_S`), in 1 s bins on the IMU's clock.
2. GNSS: the course change between consecutive fixes above :data:`MIN_SPEED_M_PER_S`, as a
   rate on a 1 s grid (other seconds masked).
3. Coarse: the normalized cross-correlation of the two over every relative placement that
   overlaps by :data:`MIN_OVERLAP_S` of usable GNSS seconds (FFT, masked), its peak ``rho``.
4. Fine: around the peak, the IMU's integrated vertical rate is compared with each GNSS
   interval's course change at shifts :data:`FINE_STEP_S` apart; the shift of least squared
   difference.

The shift is applied only when the motion says so beyond doubt: a peak ``rho`` of at least
:data:`MIN_RHO`, a second peak (more than :data:`PEAK_EXCLUSION_S` away) below it by
:data:`MIN_PEAK_MARGIN`, at least :data:`MIN_TURN_DEG` of turning in the overlap, a shift
beyond :data:`MIN_SHIFT_S` (smaller offsets are the fine estimator's), and, where the clocks
as stamped already overlap, a correlation at zero shift below :data:`MAX_RHO_AT_ZERO` (a
recording whose turns already match is never moved). Everything is reported.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["align_imu_clock", "gyro_in_degrees", "MIN_RHO", "MIN_SHIFT_S"]

#: Averaging window of the specific force that gives the vertical (s).
VERTICAL_WINDOW_S = 1.0
#: GNSS speed above which the course is used (m/s).
MIN_SPEED_M_PER_S = 1.0
#: Least overlap of usable GNSS seconds for a placement to count (s).
MIN_OVERLAP_S = 60.0
#: A shorter overlap, down to this many usable GNSS seconds, counts where it holds at least
#: TURN_RICH_DEG of turning (a walk's or a slalom's tight turns say more in 30 s than a
#: car's in 60 s); the correlation, margin and turning rules still apply.
MIN_OVERLAP_TURN_RICH_S = 30.0
TURN_RICH_DEG = 720.0
#: Least correlation of the turn rates at the chosen shift.
MIN_RHO = 0.7
#: Least margin of the peak over the best other peak.
MIN_PEAK_MARGIN = 0.2
#: A second peak must be this far from the first to count as another (s).
PEAK_EXCLUSION_S = 5.0
#: Least turning (sum of |course change|) in the overlap (deg).
MIN_TURN_DEG = 180.0
#: Shifts up to this are left to the processing's fine estimator (s).
MIN_SHIFT_S = 0.4
#: Where the stamps already overlap: the correlation at zero shift must be below this.
MAX_RHO_AT_ZERO = 0.5
#: Longest IMU or GNSS span matched (s): the 1 s grids stay small whatever the stamps say.
MAX_SPAN_S = 2 * 86400.0
#: Fine search: half-width (s) and step (s).
FINE_HALF_WIDTH_S = 1.5
FINE_STEP_S = 0.01

_NS = 1_000_000_000


def _imu_vertical_rate(dtheta: np.ndarray, dv: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Rate about the local down direction (rad/s) per sample."""
    dt = np.where(dt > 0, dt, np.median(dt[dt > 0]) if np.any(dt > 0) else 1.0)
    f = dv / dt[:, None]
    n = max(1, int(round(VERTICAL_WINDOW_S / float(np.median(dt)))))
    c = np.cumsum(np.vstack([np.zeros((1, 3)), f]), axis=0)
    k = np.arange(f.shape[0])
    lo = np.clip(k - n // 2, 0, f.shape[0])
    hi = np.clip(k + n // 2 + 1, 0, f.shape[0])
    fm = (c[hi] - c[lo]) / (hi - lo)[:, None]
    norm = np.linalg.norm(fm, axis=1)
    fh = fm / np.where(norm > 0, norm, 1.0)[:, None]
    return -np.einsum("ij,ij->i", dtheta / dt[:, None], fh)


#: Without the receiver's velocity, the course comes from position differences over
#: +-POSITION_HALF_BASELINE fixes and is compared over POSITION_SPAN fixes (the noise of a
#: course from two fixes 1 s apart is metres over the distance driven in a second).
POSITION_HALF_BASELINE = 3
POSITION_SPAN = 3


def _gnss_course_changes(t_s, lat_deg, lon_deg, vel_ned):
    """(t0, t1, course change rad) over intervals of usable fixes: consecutive fixes with the
    receiver's velocity, :data:`POSITION_SPAN` fixes apart with courses from the positions."""
    t_s = np.asarray(t_s, dtype=np.float64)
    h = POSITION_HALF_BASELINE
    if t_s.size < 2 * h + 2:
        return np.empty(0), np.empty(0), np.empty(0)
    vn = np.asarray(vel_ned[:, 0], dtype=np.float64)
    ve = np.asarray(vel_ned[:, 1], dtype=np.float64)
    have = np.isfinite(vn) & np.isfinite(ve)
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    ok = np.isfinite(lat) & np.isfinite(lon)
    pn, pe = np.full(t_s.size, np.nan), np.full(t_s.size, np.nan)
    if np.any(ok):
        lat0 = float(lat[ok][0])
        n = (lat - lat0) * 6_371_000.0
        e = (lon - float(lon[ok][0])) * 6_371_000.0 * math.cos(lat0)
        dtc = t_s[2 * h:] - t_s[:-2 * h]
        with np.errstate(invalid="ignore", divide="ignore"):
            pn[h:-h] = (n[2 * h:] - n[:-2 * h]) / dtc
            pe[h:-h] = (e[2 * h:] - e[:-2 * h]) / dtc
    # the receiver's velocity where it gives one while moving (a receiver may leave the
    # course out at a standstill), else the positions'
    moving = np.hypot(pn, pe) > MIN_SPEED_M_PER_S
    span = 1
    if not (np.any(moving) and np.count_nonzero(have & moving) >= 0.8 * np.count_nonzero(moving)):
        if not np.any(ok):
            return np.empty(0), np.empty(0), np.empty(0)
        vn, ve = pn, pe
        span = POSITION_SPAN
    sp = np.hypot(vn, ve)
    psi = np.arctan2(ve, vn)
    steps = np.diff(t_s)
    med = float(np.median(steps[steps > 0])) if np.any(steps > 0) else 1.0
    regular = (steps > 0) & (steps <= 1.5 * med)
    # every step inside the interval regular
    reg = np.concatenate([[0], np.cumsum(~regular)])
    i0 = np.arange(t_s.size - span)
    i1 = i0 + span
    good = (reg[i1] - reg[i0] == 0) & (sp[i0] > MIN_SPEED_M_PER_S) & (sp[i1] > MIN_SPEED_M_PER_S)
    good &= np.isfinite(psi[i0]) & np.isfinite(psi[i1])
    if span > 1:
        i0, i1, good = i0[::span], i1[::span], good[::span]
    d = np.angle(np.exp(1j * (psi[i1] - psi[i0])))
    return t_s[i0][good], t_s[i1][good], d[good]


def _xcorr_valid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """c[j] = sum_n a[n] b[n + j - (len(a) - 1)] for every j (full cross-correlation)."""
    n = a.size + b.size - 1
    m = 1 << int(math.ceil(math.log2(max(n, 1))))
    fa = np.fft.rfft(a[::-1], m)
    fb = np.fft.rfft(b, m)
    return np.fft.irfft(fa * fb, m)[:n]


def align_imu_clock(imu_t_ns, dtheta, dv, dt_s, gps_t_ns, lat_deg, lon_deg, vel_ned) -> tuple[int, dict]:
    """The offset (ns) to add to the IMU's stamps to put them on the GNSS clock, and the
    report; 0 when it is not applied (module docstring: the method and the rules).

    Returns ``(shift_ns, info)``; ``info`` has ``applied``, ``reason`` and, where found,
    ``shift_s``, ``rho``, ``rho_second``, ``rho_at_zero``, ``turn_deg``, ``gnss_intervals``."""
    info: dict = {"applied": False}
    it = np.asarray(imu_t_ns, dtype=np.int64)
    gt = np.asarray(gps_t_ns, dtype=np.int64)
    if it.size < 100 or gt.size < 10:
        info["reason"] = "too few samples"
        return 0, info
    t_ref = int(it[0])
    ti = (it - t_ref).astype(np.float64) / _NS
    g_ref = int(gt[0])
    tg = (gt - g_ref).astype(np.float64) / _NS
    if ti[-1] > MAX_SPAN_S or tg[-1] > MAX_SPAN_S:
        info["reason"] = f"a span longer than {MAX_SPAN_S / 86400:g} days (IMU {ti[-1]:.0f} s, GNSS {tg[-1]:.0f} s)"
        return 0, info
    w = _imu_vertical_rate(np.asarray(dtheta, float), np.asarray(dv, float), np.asarray(dt_s, float))
    g0, g1, dpsi = _gnss_course_changes(tg, lat_deg, lon_deg, np.asarray(vel_ned, float))
    turn_rich = float(np.degrees(np.sum(np.abs(dpsi)))) >= TURN_RICH_DEG
    need = MIN_OVERLAP_TURN_RICH_S if turn_rich else MIN_OVERLAP_S
    if dpsi.size < need:
        info["reason"] = f"{dpsi.size} GNSS intervals in motion (above {MIN_SPEED_M_PER_S:g} m/s), {need:g} needed"
        return 0, info
    # 1 s grids on each clock
    ni = int(math.floor(ti[-1])) + 1
    bi = np.clip(np.floor(ti).astype(np.int64), 0, ni - 1)
    wsum = np.bincount(bi, weights=w * np.asarray(dt_s, float), minlength=ni)
    ri = wsum  # rad turned in each IMU second
    ng = int(math.floor(g1[-1])) + 1
    rg = np.zeros(ng)
    mg = np.zeros(ng)
    for a, b, d in zip(g0, g1, dpsi):
        k0, k1 = int(math.floor(a)), max(int(math.floor(a)) + 1, int(math.floor(b)))
        rg[k0:k1] += d / (k1 - k0)
        mg[k0:k1] = 1.0
    rg *= mg
    num = _xcorr_valid(ri, rg)
    d1 = _xcorr_valid(ri * ri, mg)
    d2 = _xcorr_valid(np.ones(ni), rg * rg)
    cnt = _xcorr_valid(np.ones(ni), mg)
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = num / np.sqrt(d1 * d2)
    # the turning each placement overlaps (deg): a short overlap counts where it turns a lot
    turn_at = np.degrees(_xcorr_valid(np.ones(ni), np.abs(rg)))
    enough = (cnt >= MIN_OVERLAP_S) | ((cnt >= MIN_OVERLAP_TURN_RICH_S - 0.5) & (turn_at >= TURN_RICH_DEG))
    rho = np.where(enough & np.isfinite(rho), rho, -np.inf)
    if not np.isfinite(rho).any() or np.max(rho) == -np.inf:
        info["reason"] = f"no placement of the clocks overlaps by {need:g} s of motion"
        return 0, info
    # lag j: IMU second n meets GNSS second n + j - (ni - 1): shift (GNSS - IMU clock) in s
    lags = np.arange(rho.size) - (ni - 1)
    off = (g_ref - t_ref) / _NS  # shift = off + lag: GNSS second n + lag meets IMU second n
    j = int(np.argmax(rho))
    far = np.abs(lags - lags[j]) > PEAK_EXCLUSION_S
    second = float(np.max(rho[far])) if np.any(far & np.isfinite(rho)) else -1.0
    # fine: the integrated vertical rate over each GNSS interval, the interval put on the
    # IMU's time axis by the candidate lag
    yaw = np.concatenate([[0.0], np.cumsum(w * np.asarray(dt_s, float))])
    ty = np.concatenate([[ti[0] - float(dt_s[0])], ti])

    def fine(centre: float) -> tuple[float, float, int]:
        best = (np.inf, float(centre), 0)
        for lag in np.arange(centre - FINE_HALF_WIDTH_S, centre + FINE_HALF_WIDTH_S + 1e-9, FINE_STEP_S):
            a, b = g0 - lag, g1 - lag
            inside = (a >= ty[0]) & (b <= ty[-1])
            if np.count_nonzero(inside) < need:
                continue
            pred = np.interp(b[inside], ty, yaw) - np.interp(a[inside], ty, yaw)
            r = np.angle(np.exp(1j * (pred - dpsi[inside])))
            cost = float(np.mean(r * r))
            if cost < best[0]:
                best = (cost, float(lag), int(np.count_nonzero(inside)))
        return best

    cost, lag, used = fine(float(lags[j]))
    shift_ns = (g_ref - t_ref) + int(round(lag * _NS))
    shift = off + lag
    inside = (g0 - lag >= ty[0]) & (g1 - lag <= ty[-1])
    turn = float(np.degrees(np.sum(np.abs(dpsi[inside]))))
    zero_j = int(round(-off)) + (ni - 1) if abs(off) < 1e12 else -1
    rho0 = float(rho[zero_j]) if 0 <= zero_j < rho.size and np.isfinite(rho[zero_j]) else float("nan")
    # IMU turn against GNSS turn at the coarse peak: about 1 (scale factors, course against
    # heading); 1/57.3 for a gyro in deg/s read as rad/s
    o = np.arange(ni) + int(lags[j])
    inn = (o >= 0) & (o < ng)
    m_ = np.zeros(ni)
    r_ = np.zeros(ni)
    m_[inn], r_[inn] = mg[o[inn]], rg[o[inn]]
    den = float(np.sum((ri * m_) ** 2))
    info["turn_ratio_gnss_over_imu"] = float(np.sum(ri * m_ * r_) / den) if den > 0 else float("nan")
    info.update(shift_s=round(shift, 3), rho=float(rho[j]), rho_second=second, rho_at_zero=rho0,
                turn_deg=turn, gnss_intervals=used,
                rms_course_residual_deg=float(np.degrees(math.sqrt(cost))) if np.isfinite(cost) else float("nan"))
    reasons = []
    if rho[j] < MIN_RHO:
        reasons.append(f"turn-rate correlation {rho[j]:.2f} < {MIN_RHO:g}")
    if rho[j] - second < MIN_PEAK_MARGIN:
        reasons.append(f"a second placement correlates {second:.2f} (peak {rho[j]:.2f})")
    if turn < MIN_TURN_DEG:
        reasons.append(f"{turn:.0f} deg of turning < {MIN_TURN_DEG:g}")
    if abs(shift) <= MIN_SHIFT_S:
        reasons.append(f"|shift| {abs(shift):.3f} s <= {MIN_SHIFT_S:g} s (the processing's fine estimate)")
    if np.isfinite(rho0) and rho0 >= MAX_RHO_AT_ZERO:
        reasons.append(f"the turns already match as stamped (correlation {rho0:.2f})")
    if not np.isfinite(cost):
        reasons.append("no fine placement overlaps")
    as_stamped = np.isfinite(rho0) and rho0 >= MAX_RHO_AT_ZERO
    trusted = as_stamped or not any(r.startswith(("turn-rate correlation", "a second placement", "no fine"))
                                    or "turning <" in r for r in reasons)
    if trusted:
        # the turns say where the clocks meet (as stamped, where they already match: a
        # drive that repeats its turns correlates as well elsewhere); block by block they
        # also say whether the IMU's clock runs at another rate than the GNSS's
        base = fine(float(-off))[1] if as_stamped else lag
        rate, rinfo = _clock_rate(ty, yaw, g0, g1, dpsi, base)
        info["rate"] = rinfo
        if rate != 0.0:
            mid_ns = g_ref + int(round(rinfo["mid_s"] * _NS))
            info["rate_ppm"] = rate * 1e6
            info["rate_mid_ns"] = int(mid_ns)
            if reasons:  # the shift is the processing's to refine, the rate is not
                info["reason"] = "; ".join(reasons) + f"; the IMU clock's rate {rate * 1e6:+.1f} ppm applied"
                return 0, info
    if reasons:
        info["reason"] = "; ".join(reasons)
        return 0, info
    info["applied"] = True
    info["reason"] = (f"turn rates correlate {rho[j]:.2f} at {shift:+.3f} s (next best placement {second:.2f}), "
                      f"{turn:.0f} deg of turning over {used} GNSS intervals")
    return shift_ns, info


#: The IMU clock's rate against the GNSS's (:func:`_clock_rate`): blocks of this much GNSS
#: time (s), each with at least RATE_MIN_INTERVALS usable intervals and RATE_MIN_TURN_DEG of
#: turning, searched RATE_HALF_WIDTH_S about the whole log's placement at RATE_STEP_S; the
#: rate is applied when at least RATE_MIN_BLOCKS blocks give it, it is RATE_SIGMAS sigmas,
#: it moves the clocks by RATE_MIN_DRIFT_S over the log, and it is below RATE_MAX.
RATE_BLOCK_S = 120.0
RATE_MIN_INTERVALS = 30
RATE_MIN_TURN_DEG = 90.0
RATE_HALF_WIDTH_S = 0.3
RATE_STEP_S = 0.002
RATE_MIN_BLOCKS = 3
RATE_SIGMAS = 3.0
RATE_MIN_DRIFT_S = 0.005
RATE_MAX = 0.01
#: The joint refinement's least half width of the rate about the blocks' line (3 sigma of
#: the blocks' rate, at most 10 times this), in 20 steps.
RATE_JOINT_HALF = 40e-6


def _clock_rate(ty, yaw, g0, g1, dpsi, lag: float) -> tuple[float, dict]:
    """The IMU clock's rate against the GNSS clock (dimensionless, ``rate * (t - mid)`` to
    add to the stamps), from where the turns meet block by block.

    A logger that stamps an IMU with a microcontroller's counter runs its clock tens to
    hundreds of ppm off GPS time (the UAV kit's frame clock: 233 ppm slow, its README 4.3):
    over an hour 100 ppm are 0.36 s, metres along the track at road speed, which a constant
    offset does not take out. Each block of :data:`RATE_BLOCK_S` of GNSS time gives its own
    placement (the integrated vertical rate against each course change, as the fine
    placement of :func:`align_imu_clock`, refined by a parabola); a straight line through
    them is the rate, refined by a joint fit of every interval to ``lag0 + rate (g - mid)``
    about that line. It is applied when the two agree within a sigma (the larger of the
    blocks' scatter and the joint fit's curvature), it is :data:`RATE_SIGMAS` sigmas and it
    moves the clocks by :data:`RATE_MIN_DRIFT_S` over the log: on a simulated 30 min drive
    with 200 ppm, -181 +- 29 ppm; with none, +20 +- 30 (not applied); a 13 min drive's turns
    give sigmas of 170-180 ppm (never applied). Returns ``(rate or 0.0, report)``."""
    info: dict = {"applied": False}
    if g0.size == 0:
        return 0.0, info
    edges = np.arange(g0[0], g1[-1] + RATE_BLOCK_S, RATE_BLOCK_S)
    mids, lags = [], []

    def costs(grid, a0, b0, d0):
        cost = np.full(grid.size, np.inf)
        for i, L in enumerate(grid):
            a, b = a0 - L, b0 - L
            inside = (a >= ty[0]) & (b <= ty[-1])
            if np.count_nonzero(inside) < RATE_MIN_INTERVALS:
                continue
            r = np.angle(np.exp(1j * (np.interp(b[inside], ty, yaw) - np.interp(a[inside], ty, yaw) - d0[inside])))
            cost[i] = float(np.mean(r * r))
        return cost

    coarse = np.arange(lag - RATE_HALF_WIDTH_S, lag + RATE_HALF_WIDTH_S + 1e-9, 5.0 * RATE_STEP_S)
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (g0 >= lo) & (g1 < hi)
        if np.count_nonzero(sel) < RATE_MIN_INTERVALS or np.degrees(np.sum(np.abs(dpsi[sel]))) < RATE_MIN_TURN_DEG:
            continue
        a0, b0, d0 = g0[sel], g1[sel], dpsi[sel]
        c0 = costs(coarse, a0, b0, d0)  # every 10 ms, then every 2 ms about the least
        centre = float(coarse[int(np.argmin(c0))])
        grid = np.arange(centre - 5.0 * RATE_STEP_S, centre + 5.0 * RATE_STEP_S + 1e-9, RATE_STEP_S)
        cost = costs(grid, a0, b0, d0)
        j = int(np.argmin(cost))
        if not (0 < j < grid.size - 1 and np.all(np.isfinite(cost[j - 1:j + 2]))):
            continue
        den = cost[j - 1] - 2.0 * cost[j] + cost[j + 1]
        off = 0.5 * (cost[j - 1] - cost[j + 1]) / den if den > 0 else 0.0
        mids.append(0.5 * (lo + hi))
        lags.append(float(grid[j] + off * RATE_STEP_S))
    info["blocks"] = len(mids)
    if len(mids) < RATE_MIN_BLOCKS:
        info["reason"] = f"{len(mids)} blocks of {RATE_BLOCK_S:g} s with turns, {RATE_MIN_BLOCKS} needed"
        return 0.0, info
    x = np.asarray(mids) - float(np.mean(mids))
    y = np.asarray(lags)
    A = np.stack([np.ones_like(x), x], 1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    res = y - A @ coef
    dof = max(len(mids) - 2, 1)
    s2 = float(res @ res) / dof
    sigma = float(np.sqrt(s2 / float(x @ x))) if float(x @ x) > 0 else float("inf")
    # refined jointly over every interval: lag(g) = lag0 + slope (g - mid) on a local grid
    # about the blocks' line (the blocks' placements are each a few tens of ms; their line
    # seeds the fit of all the turns at once)
    mid = float(np.mean(mids))
    sel = np.ones(g0.size, bool)
    half = float(np.clip(3.0 * sigma, RATE_JOINT_HALF, 10.0 * RATE_JOINT_HALF))
    step = half / 10.0
    ds_grid = np.arange(-half, half + 0.5 * step, step)
    dl_grid = np.arange(-0.008, 0.008 + 1e-9, 0.002)
    C = np.full((ds_grid.size, dl_grid.size), np.inf)
    nint = 0
    for i, ds in enumerate(ds_grid):
        sl = float(coef[1]) + ds
        for jj, dl in enumerate(dl_grid):
            L = float(coef[0]) + dl + sl * (0.5 * (g0 + g1) - mid)
            a, b = g0 - L, g1 - L
            inside = (a >= ty[0]) & (b <= ty[-1]) & sel
            if np.count_nonzero(inside) < RATE_MIN_INTERVALS:
                continue
            r = np.angle(np.exp(1j * (np.interp(b[inside], ty, yaw) - np.interp(a[inside], ty, yaw) - dpsi[inside])))
            C[i, jj] = float(np.mean(r * r))
            nint = max(nint, int(np.count_nonzero(inside)))
    i, jj = np.unravel_index(int(np.argmin(C)), C.shape)
    best = (float(C[i, jj]), float(coef[0]) + float(dl_grid[jj]), float(coef[1]) + float(ds_grid[i]))
    joint_sigma = float("inf")  # the best rate at the grid's edge: not determined
    if 0 < i < ds_grid.size - 1 and np.all(np.isfinite(C[i - 1:i + 2, jj])):
        # the joint fit's sigma: least squares over the intervals, var(s) = 2 c / (N c'')
        c2 = (C[i - 1, jj] - 2.0 * C[i, jj] + C[i + 1, jj]) / step**2
        if c2 > 0:
            joint_sigma = float(np.sqrt(2.0 * C[i, jj] / (nint * c2)))
            # the parabola's vertex
            off = 0.5 * (C[i - 1, jj] - C[i + 1, jj]) / (C[i - 1, jj] - 2.0 * C[i, jj] + C[i + 1, jj])
            best = (best[0], best[1], best[2] + off * step)
    info.update(blocks_rate_ppm=float(coef[1]) * 1e6, blocks_sigma_ppm=sigma * 1e6)
    # the blocks' scatter holds what the turns' own lags vary by (a few tens of ppm on the
    # simulated drives), the joint fit's curvature what the intervals' noise allows: the
    # larger is the rate's sigma
    sigma = max(sigma, joint_sigma)
    # the placement lag(g) says the GNSS time g meets the IMU's g - lag(g): the stamps fall
    # behind by the slope per second
    slope = best[2]
    span = float(g1[-1] - g0[0])
    info.update(rate_ppm=slope * 1e6, sigma_ppm=sigma * 1e6, mid_s=float(np.mean(mids)),
                block_lags_s=[round(v, 4) for v in lags], drift_over_log_s=abs(slope) * span)
    if abs(slope - float(coef[1])) > sigma:
        # the blocks' line and the joint fit disagree: the turns' lags vary along the log by
        # more than a clock rate explains (an aircraft's course against its heading in wind)
        info["reason"] = (f"the blocks give {coef[1] * 1e6:+.1f} ppm, all the turns {slope * 1e6:+.1f} ppm "
                          f"(sigma {sigma * 1e6:.1f}): not applied")
        return 0.0, info
    if abs(slope) < RATE_SIGMAS * sigma or abs(slope) * span < RATE_MIN_DRIFT_S or abs(slope) > RATE_MAX:
        info["reason"] = (f"rate {slope * 1e6:+.1f} +- {sigma * 1e6:.1f} ppm, {abs(slope) * span * 1e3:.1f} ms over "
                          "the log: not applied")
        return 0.0, info
    info["applied"] = True
    return slope, info


#: A gyro read as rad/s whose turns are this factor (within DEG_RATIO_TOLERANCE) of the GNSS's
#: was in deg/s.
DEG_RATIO = math.pi / 180.0
DEG_RATIO_TOLERANCE = 0.25


def gyro_in_degrees(info: dict) -> bool:
    """Whether an alignment report (:func:`align_imu_clock`) shows a gyro read as rad/s that
    was in deg/s: the turns match clearly (correlation at least :data:`MIN_RHO`, above any
    other placement by :data:`MIN_PEAK_MARGIN`, :data:`MIN_TURN_DEG` of turning; the
    correlation does not see the scale) and the GNSS turns are ``pi / 180`` of the IMU's,
    within :data:`DEG_RATIO_TOLERANCE` (a consumer gyro's scale factor and the course's
    difference from the heading are percent)."""
    r = info.get("turn_ratio_gnss_over_imu", float("nan"))
    if not np.isfinite(r) or info.get("rho", 0.0) < MIN_RHO or info.get("turn_deg", 0.0) < MIN_TURN_DEG:
        return False
    if info.get("rho", 0.0) - info.get("rho_second", 1.0) < MIN_PEAK_MARGIN:
        return False
    return abs(r / DEG_RATIO - 1.0) <= DEG_RATIO_TOLERANCE
