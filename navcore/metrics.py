"""Accuracy and consistency figures of a navigation solution against a truth trajectory.

Every function takes the solution and the truth already sampled at the same times (use
:func:`interpolate_truth` first) and returns plain numbers in SI units and radians; the
pipeline converts to degrees for display.

Definitions
-----------
Position error
    ``e_n = [dN, dE, dD]`` with ``dN = (lat - lat_t)(R_N + h_t)``,
    ``dE = (lon - lon_t)(R_E + h_t) cos(lat_t)``, ``dD = -(h - h_t)`` (curvilinear to
    local NED, first order, Groves 2013 eq. 2.119; the neglected terms are below 1 mm for
    errors under 1 km). Horizontal error ``sqrt(dN^2 + dE^2)``, vertical error ``|dD|``.
Attitude error
    Difference of Euler angles, wrapped to (-pi, pi] (heading = yaw).
3-sigma containment
    An epoch counts as *within 3 sigma* when ``|dN| <= 3 sigma_N`` and ``|dE| <= 3 sigma_E``
    (the filter's 1-sigma from ``sigma_pos_ned_m``). For a consistent filter with
    independent Gaussian N and E errors the expected fraction is ``0.9973^2 = 0.9946``.
NEES
    Normalized estimation error squared with the diagonal covariance the solution carries,
    ``eps = sum_i e_i^2 / sigma_i^2`` (Bar-Shalom, Li, Kirubarajan 2001, §5.4.2); for a
    consistent filter ``E[eps] = dof``. Cross-covariances are not in a
    :class:`~navcore.engine.nav_types.NavSolution`, so this is the diagonal NEES.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from navcore.ins.earth import meridian_radius, transverse_radius
from navcore.engine.nav_types import MEAS_GPS_POS, MEAS_GPS_VEL, NavSolution


@dataclass
class TruthTrack:
    """A reference trajectory (s from the same ``t0_ns`` as the solution).

    t_s (N,) increasing; lat_rad, lon_rad, height_m (N,);
    vel_n (N, 3) m/s or None; euler_rad (N, 3) roll/pitch/yaw rad or None.
    """

    t_s: np.ndarray
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    height_m: np.ndarray
    vel_n: np.ndarray | None = None
    euler_rad: np.ndarray | None = None


@dataclass
class OutageMetrics:
    """Errors during one GPS outage ``[start_s, end_s]``: the maximum horizontal error and
    the horizontal error at the last solution epoch not after ``end_s`` (m)."""

    start_s: float
    end_s: float
    max_horizontal_m: float
    end_horizontal_m: float


@dataclass
class NavMetrics:
    """Accuracy figures of one solution (NaN where the inputs cannot give the figure).

    horizontal_rms_m, vertical_rms_m : RMS outside outages (m).
    velocity_rms_m_per_s : RMS of the 3-D velocity error outside outages (NaN without truth
        velocity).
    heading_rms_rad, roll_rms_rad, pitch_rms_rad : RMS of the wrapped angle errors over all
        evaluated epochs (NaN without truth attitude).
    within_3sigma : fraction of epochs (with finite sigmas) inside 3 sigma, see module doc.
    nees_pos, nees_vel : mean diagonal NEES of position (dof 3) and velocity (dof 3).
    n_epochs : number of epochs evaluated.
    outages : list of :class:`OutageMetrics`.
    """

    horizontal_rms_m: float
    vertical_rms_m: float
    velocity_rms_m_per_s: float
    heading_rms_rad: float
    roll_rms_rad: float
    pitch_rms_rad: float
    within_3sigma: float
    nees_pos: float
    nees_vel: float
    n_epochs: int
    outages: list[OutageMetrics] = field(default_factory=list)


def wrap_angle(a):
    """Wrap angles to (-pi, pi].

    Parameters
    ----------
    a : float or ndarray
        Angles (rad).

    Returns
    -------
    ndarray
        Same shape, in (-pi, pi].
    """
    w = np.mod(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w <= -np.pi, w + 2.0 * np.pi, w)


def interpolate_truth(truth: TruthTrack, t_s: np.ndarray) -> TruthTrack:
    """Sample a truth trajectory at the times ``t_s`` by linear interpolation.

    Yaw and roll are unwrapped before interpolation and wrapped after, so a crossing of
    +-180 deg does not interpolate through 0. Times outside the truth's span give NaN.

    Parameters
    ----------
    truth : TruthTrack
        Reference with increasing ``t_s``.
    t_s : ndarray, shape (N,)
        Times to sample (s).

    Returns
    -------
    TruthTrack
        With ``t_s`` equal to the argument.
    """
    t_s = np.asarray(t_s, dtype=float)
    tt = np.asarray(truth.t_s, dtype=float)
    if tt.ndim != 1 or tt.size < 2 or np.any(np.diff(tt) <= 0):
        raise ValueError("truth t_s must be strictly increasing with at least 2 samples")
    outside = (t_s < tt[0]) | (t_s > tt[-1])

    def lin(y):
        out = np.interp(t_s, tt, np.asarray(y, dtype=float))
        out[outside] = np.nan
        return out

    vel = None
    if truth.vel_n is not None:
        vel = np.stack([lin(truth.vel_n[:, i]) for i in range(3)], axis=1)
    eul = None
    if truth.euler_rad is not None:
        e = np.asarray(truth.euler_rad, dtype=float)
        eul = np.stack(
            [
                wrap_angle(lin(np.unwrap(e[:, 0]))),
                lin(e[:, 1]),
                wrap_angle(lin(np.unwrap(e[:, 2]))),
            ],
            axis=1,
        )
    return TruthTrack(
        t_s=t_s,
        lat_rad=lin(truth.lat_rad),
        lon_rad=lin(np.unwrap(truth.lon_rad)),
        height_m=lin(truth.height_m),
        vel_n=vel,
        euler_rad=eul,
    )


def position_error_ned(lat_rad, lon_rad, height_m, truth: TruthTrack) -> np.ndarray:
    """Solution-minus-truth position error in local NED (m), see module doc.

    Parameters
    ----------
    lat_rad, lon_rad, height_m : ndarray, shape (N,)
        Solution positions.
    truth : TruthTrack
        Truth at the same N times.

    Returns
    -------
    ndarray, shape (N, 3)
        ``[dN, dE, dD]`` (m).
    """
    lat_t = np.asarray(truth.lat_rad, dtype=float)
    h_t = np.asarray(truth.height_m, dtype=float)
    e = np.empty((lat_t.size, 3))
    e[:, 0] = (np.asarray(lat_rad) - lat_t) * (meridian_radius(lat_t) + h_t)
    e[:, 1] = wrap_angle(np.asarray(lon_rad) - truth.lon_rad) * (
        (transverse_radius(lat_t) + h_t) * np.cos(lat_t)
    )
    e[:, 2] = -(np.asarray(height_m) - h_t)
    return e


def outage_mask(t_s: np.ndarray, outages) -> np.ndarray:
    """Boolean mask of the epochs inside any outage ``[start_s, end_s]`` (inclusive).

    Parameters
    ----------
    t_s : ndarray, shape (N,)
    outages : sequence of (start_s, end_s)

    Returns
    -------
    ndarray, shape (N,), bool
    """
    t_s = np.asarray(t_s, dtype=float)
    m = np.zeros(t_s.shape, dtype=bool)
    for a, b in outages:
        m |= (t_s >= a) & (t_s <= b)
    return m


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def nees_diag(err: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Diagonal NEES per epoch, ``sum_i err_i^2 / sigma_i^2``.

    Parameters
    ----------
    err, sigma : ndarray, shape (N, n)
        Errors and 1-sigma in the same units.

    Returns
    -------
    ndarray, shape (N,)
        NaN where any component of the row is non-finite or sigma is not positive.
    """
    err = np.asarray(err, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.sum((err / sigma) ** 2, axis=1)
    bad = ~np.all(np.isfinite(err) & np.isfinite(sigma) & (sigma > 0), axis=1)
    r[bad] = np.nan
    return r


def within_3sigma_fraction(err_ne: np.ndarray, sigma_ne: np.ndarray) -> float:
    """Fraction of epochs with ``|dN| <= 3 sigma_N`` and ``|dE| <= 3 sigma_E``.

    Parameters
    ----------
    err_ne, sigma_ne : ndarray, shape (N, 2)
        North and east errors and 1-sigma (m). Epochs with a non-finite value are skipped.

    Returns
    -------
    float
        In [0, 1]; NaN if no epoch has finite values.
    """
    ok = np.all(np.isfinite(err_ne) & np.isfinite(sigma_ne), axis=1)
    if not np.any(ok):
        return float("nan")
    inside = np.all(np.abs(err_ne[ok]) <= 3.0 * sigma_ne[ok], axis=1)
    return float(np.mean(inside))


def evaluate_nav(
    nav: NavSolution,
    truth: TruthTrack,
    outages=(),
    t_start_s: float | None = None,
) -> NavMetrics:
    """All accuracy figures of a solution against a truth.

    Parameters
    ----------
    nav : NavSolution
        The solution (any rate).
    truth : TruthTrack
        Reference trajectory (any rate, same time origin); interpolated to ``nav.t_s``.
    outages : sequence of (start_s, end_s)
        GPS outage intervals (s). Position RMS is taken outside them; each gets an
        :class:`OutageMetrics`.
    t_start_s : float, optional
        Ignore solution epochs before this time (e.g. the initial alignment).

    Returns
    -------
    NavMetrics
    """
    t = np.asarray(nav.t_s, dtype=float)
    tr = interpolate_truth(truth, t)
    keep = np.isfinite(tr.lat_rad)
    if t_start_s is not None:
        keep &= t >= t_start_s
    e_pos = position_error_ned(nav.lat_rad, nav.lon_rad, nav.height_m, tr)
    e_h = np.hypot(e_pos[:, 0], e_pos[:, 1])
    e_v = np.abs(e_pos[:, 2])
    in_out = outage_mask(t, outages)
    free = keep & ~in_out

    vel_rms = float("nan")
    nees_vel = float("nan")
    if tr.vel_n is not None:
        e_vel = np.asarray(nav.vel_n) - tr.vel_n
        vel_rms = _rms(np.linalg.norm(e_vel[free], axis=1))
        nv = nees_diag(e_vel[keep], np.asarray(nav.sigma_vel_ned_m_per_s)[keep])
        nees_vel = float(np.nanmean(nv)) if np.any(np.isfinite(nv)) else float("nan")

    att = [float("nan")] * 3
    if tr.euler_rad is not None:
        d = wrap_angle(np.asarray(nav.euler_rad) - tr.euler_rad)
        att = [_rms(d[keep, i]) for i in range(3)]

    sig = np.asarray(nav.sigma_pos_ned_m, dtype=float)
    w3 = within_3sigma_fraction(e_pos[keep, :2], sig[keep, :2])
    npos = nees_diag(e_pos[keep], sig[keep])
    nees_pos = float(np.nanmean(npos)) if np.any(np.isfinite(npos)) else float("nan")

    outs = []
    for a, b in outages:
        m = keep & (t >= a) & (t <= b) & np.isfinite(e_h)
        if not np.any(m):
            outs.append(OutageMetrics(float(a), float(b), float("nan"), float("nan")))
            continue
        idx = np.flatnonzero(m)
        outs.append(
            OutageMetrics(
                start_s=float(a),
                end_s=float(b),
                max_horizontal_m=float(np.max(e_h[idx])),
                end_horizontal_m=float(e_h[idx[-1]]),
            )
        )
    return NavMetrics(
        horizontal_rms_m=_rms(e_h[free]),
        vertical_rms_m=_rms(e_v[free]),
        velocity_rms_m_per_s=vel_rms,
        heading_rms_rad=att[2],
        roll_rms_rad=att[0],
        pitch_rms_rad=att[1],
        within_3sigma=w3,
        nees_pos=nees_pos,
        nees_vel=nees_vel,
        n_epochs=int(np.count_nonzero(keep)),
        outages=outs,
    )


def innovation_log_likelihood(innovations) -> tuple[float, int]:
    """``(sum over the GNSS position and velocity innovations of -1/2 (NIS + log det S), count)``
    with ``log det S`` from the innovations' per-axis sigmas (the diagonal of S): the
    log-likelihood of the innovations of a filter run (up to a constant), the objective of
    the maximum-likelihood identification from the innovations (Mehra, IEEE TAC 1972)."""
    k = np.asarray(innovations.kind)
    m = (k == MEAS_GPS_POS) | (k == MEAS_GPS_VEL)
    nis = np.asarray(innovations.nis, dtype=np.float64)[m]
    s = np.asarray(innovations.sigma, dtype=np.float64).reshape(-1, 3)[m]
    logdet = np.nansum(2.0 * np.log(np.where(s > 0, s, np.nan)), axis=1)
    ok = np.isfinite(nis) & np.isfinite(logdet)
    return float(-0.5 * np.sum(nis[ok] + logdet[ok])), int(ok.sum())
