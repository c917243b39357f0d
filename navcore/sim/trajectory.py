"""The reference trajectory of a list of segments: the channels (speed, roll, pitch, yaw,
table), the kinematics kernels that integrate them into exact IMU increments and truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from navcore.ins import earth
from navcore.ins import rotations
from navcore.sim.constants import (
    LEAN_RAD_PER_M_PER_S2,
    START_HEIGHT_M,
    START_LAT_RAD,
    START_LON_RAD,
    _CHANNELS,
    _CHUNK_INTERVALS,
    _GL_ORDER,
    _LEVEL,
    _RATE,
    _SUBSTEPS,
)


if TYPE_CHECKING:
    from navcore.sim.scenarios import Segment


class _Builder:
    """Turns segments into channel steps, the rate-table / multi-position schedule and the
    engine-on intervals.  All times are snapped to whole samples."""

    def __init__(self, dt: float):
        self.dt = dt
        self.t = 0.0
        self.steps = {c: [] for c in _CHANNELS}
        self.value = {c: 0.0 for c in _CHANNELS}  # current level of the level-stepped channels
        self.yaw_rate = 0.0
        self.schedule: list[dict] = []
        self.engine_intervals: list[tuple[float, float]] = []

    def snap(self, x: float) -> float:
        return round(x / self.dt) * self.dt

    def level(self, ch: str, t_a: float, T: float, target: float) -> None:
        delta = target - self.value[ch]
        if delta != 0.0 and T > 0.0:
            self.steps[ch].append((_LEVEL, t_a, T, delta))
            self.value[ch] = target

    def rate(self, ch: str, t_a: float, T: float, delta_rate: float) -> None:
        if delta_rate != 0.0:
            self.steps[ch].append((_RATE, t_a, T, delta_rate))

    def add(self, seg: Segment) -> None:
        p = seg.params
        t0 = self.t
        if seg.kind == "turn":
            ramp = self.snap(p["ramp"])
            hold_s = self.snap(abs(p["angle"]) / p["rate"] - ramp)
            if hold_s < 0.0:
                raise ValueError("turn: angle / rate must be at least the ramp time")
            rate = p["angle"] / (hold_s + ramp)  # exact angle after snapping
            self.rate("yaw", t0, ramp, rate)
            self.rate("yaw", t0 + ramp + hold_s, ramp, -rate)
            T = 2 * ramp + hold_s
        else:
            T = self.snap(seg.duration_s)
            if T <= 0.0:
                raise ValueError(f"{seg.kind}: duration must be at least one sample")
            if seg.kind == "rest":
                if self.value["speed"] != 0.0:
                    raise ValueError("rest: the vehicle must stop first (accelerate to 0)")
                if p.get("engine"):
                    self.engine_intervals.append((t0, t0 + T))
            elif seg.kind == "accelerate":
                self.level("speed", t0, T, p["to_speed"])
            elif seg.kind == "cruise":
                pass
            elif seg.kind == "hill":
                ramp = self.snap(p["ramp"])
                if 2 * ramp > T:
                    raise ValueError("hill: duration must cover both ramps")
                base = self.value["pitch"]
                self.level("pitch", t0, ramp, base + math.atan(p["grade"]))
                self.level("pitch", t0 + T - ramp, ramp, base)
            elif seg.kind == "rotate":
                ramp = self.snap(p["ramp"])
                if 2 * ramp >= T:
                    raise ValueError("rotate: duration must exceed both ramps")
                self.rate("table", t0, ramp, p["rate"])
                self.rate("table", t0 + T - ramp, ramp, -p["rate"])
                self.schedule.append({"t_start_s": t0 + ramp, "t_end_s": t0 + T - ramp,
                                      "axis": p["axis"], "rate_rad_per_s": p["rate"]})
            elif seg.kind == "hold":
                tr = self.snap(p["transition"])
                if tr >= T:
                    raise ValueError("hold: duration must exceed the transition")
                for ch in ("roll", "pitch", "yaw"):
                    self.level(ch, t0, tr, p[ch])
                if p.get("axis") is not None:
                    self.schedule.append({"t_start_s": t0 + tr, "t_end_s": t0 + T,
                                          "axis": p["axis"], "rate_rad_per_s": 0.0})
                else:
                    self.schedule.append({"t_start_s": t0 + tr, "t_end_s": t0 + T,
                                          "roll_rad": p["roll"], "pitch_rad": p["pitch"], "yaw_rad": p["yaw"]})
            else:
                raise ValueError(f"unknown segment kind {seg.kind!r}")
        self.t = t0 + T

    def arrays(self) -> dict:
        out = {}
        for ch in _CHANNELS:
            s = self.steps[ch]
            a = np.array(s, dtype=np.float64).reshape(-1, 4)
            out[ch] = a
        return out


def _eval_channel(steps: np.ndarray, t: np.ndarray):
    """Value, rate and acceleration of a channel (initial value 0) at sorted times ``t``.

    ``steps`` rows: (kind, t_a, T, D).  Module docstring for the step shapes.
    """
    n = t.shape[0]
    x = np.zeros(n)
    xd = np.zeros(n)
    xdd = np.zeros(n)
    # after a step: x += c0 + c1 t, xd += d0 (accumulated with difference arrays)
    c0 = np.zeros(n + 1)
    c1 = np.zeros(n + 1)
    d0 = np.zeros(n + 1)
    two_pi = 2.0 * math.pi
    for kind, ta, T, D in steps:
        i0 = np.searchsorted(t, ta, side="left")
        i1 = np.searchsorted(t, ta + T, side="left")
        if i0 < i1:
            tau = (t[i0:i1] - ta) / T
            s = np.sin(two_pi * tau)
            c = np.cos(two_pi * tau)
            if kind == _LEVEL:
                x[i0:i1] += D * (tau - s / two_pi)
                xd[i0:i1] += D / T * (1.0 - c)
                xdd[i0:i1] += D / (T * T) * two_pi * s
            else:
                x[i0:i1] += D * T * (0.5 * tau * tau + (c - 1.0) / (two_pi * two_pi))
                xd[i0:i1] += D * (tau - s / two_pi)
                xdd[i0:i1] += D / T * (1.0 - c)
        if kind == _LEVEL:
            c0[i1] += D
        else:
            c0[i1] -= D * (ta + 0.5 * T)
            c1[i1] += D
            d0[i1] += D
    x += np.cumsum(c0[:n]) + np.cumsum(c1[:n]) * t
    xd += np.cumsum(d0[:n])
    return x, xd, xdd


def _eval_kinematic_inputs(steps: dict, t: np.ndarray, lean: bool) -> tuple[np.ndarray, ...]:
    V, Vd, _ = _eval_channel(steps["speed"], t)
    roll, rolld, _ = _eval_channel(steps["roll"], t)
    pitch, pitchd, _ = _eval_channel(steps["pitch"], t)
    yaw, yawd, yawdd = _eval_channel(steps["yaw"], t)
    alpha, alphad, _ = _eval_channel(steps["table"], t)
    if lean:
        roll = roll - LEAN_RAD_PER_M_PER_S2 * V * yawd
        rolld = rolld - LEAN_RAD_PER_M_PER_S2 * (Vd * yawd + V * yawdd)
    return V, Vd, roll, rolld, pitch, pitchd, yaw, yawd, alpha, alphad


# ---------------------------------------------------------------------------------------
# kinematics kernels
# ---------------------------------------------------------------------------------------
@njit(cache=True)
def body_rate_from_euler_rates_into(roll, pitch, roll_dot, pitch_dot, yaw_dot, out):
    """Allocation-free :func:`body_rate_from_euler_rates`: writes ``out`` (3,)."""
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    out[0] = roll_dot - yaw_dot * sp
    out[1] = pitch_dot * cr + yaw_dot * sr * cp
    out[2] = -pitch_dot * sr + yaw_dot * cr * cp


@njit(cache=True)
def body_rate_from_euler_rates(roll, pitch, roll_dot, pitch_dot, yaw_dot):
    """Body rate ``omega_nb^b`` from Euler ZYX angle rates (Groves 2013, eq. 2.56).

    Parameters
    ----------
    roll, pitch : float
        Euler angles (rad).
    roll_dot, pitch_dot, yaw_dot : float
        Euler angle rates (rad/s).

    Returns
    -------
    ndarray, shape (3,)
        ``[phi' - psi' sin(theta), theta' cos(phi) + psi' sin(phi) cos(theta),
        -theta' sin(phi) + psi' cos(phi) cos(theta)]`` (rad/s).
    """
    w = np.empty(3)
    body_rate_from_euler_rates_into(roll, pitch, roll_dot, pitch_dot, yaw_dot, w)
    return w


@njit(cache=True)
def _kinematics_into(V, Vd, roll, rolld, pitch, pitchd, yaw, yawd, alpha, alphad, C_nb, w, v_n, vdot_n,
                     r_b, wdot):
    """C_nb (3, 3), omega_nb^b, v_n and dv_n/dt (3,) at one instant (module docstring) of the
    IMU at ``r_b`` (3,) from the vehicle's reference point in body axes, ``wdot`` (3,) the
    body's angular acceleration d(omega_nb^b)/dt there (zeros with ``r_b`` zero)."""
    C_tb = rotations.dcm_from_euler(roll, pitch, yaw)
    if alpha != 0.0:
        # C_nb = Rz(alpha) C_tb
        ca, sa = np.cos(alpha), np.sin(alpha)
        for c in range(3):
            C_nb[0, c] = ca * C_tb[0, c] - sa * C_tb[1, c]
            C_nb[1, c] = sa * C_tb[0, c] + ca * C_tb[1, c]
            C_nb[2, c] = C_tb[2, c]
    else:
        C_nb[:, :] = C_tb
    body_rate_from_euler_rates_into(roll, pitch, rolld, pitchd, yawd, w)
    if alphad != 0.0:
        # table rate about local down, resolved in the body: alpha' C_bn e_D = alpha' C_nb[2, :]
        for c in range(3):
            w[c] += alphad * C_nb[2, c]
    # the reference point moves along body x at V (no sideslip, no vertical body velocity);
    # the IMU at r_b from it: v_b = V e_x + w x r_b, and d(v_b)/dt seen in n is
    # C_nb (dV/dt e_x + wdot x r_b + w x v_b)
    vb0 = V + w[1] * r_b[2] - w[2] * r_b[1]
    vb1 = w[2] * r_b[0] - w[0] * r_b[2]
    vb2 = w[0] * r_b[1] - w[1] * r_b[0]
    a0 = Vd + wdot[1] * r_b[2] - wdot[2] * r_b[1] + w[1] * vb2 - w[2] * vb1
    a1 = wdot[2] * r_b[0] - wdot[0] * r_b[2] + w[2] * vb0 - w[0] * vb2
    a2 = wdot[0] * r_b[1] - wdot[1] * r_b[0] + w[0] * vb1 - w[1] * vb0
    for r in range(3):
        v_n[r] = C_nb[r, 0] * vb0 + C_nb[r, 1] * vb1 + C_nb[r, 2] * vb2
        vdot_n[r] = C_nb[r, 0] * a0 + C_nb[r, 1] * a1 + C_nb[r, 2] * a2


@njit(cache=True)
def _increments_kernel(V, Vd, roll, rolld, pitch, pitchd, yaw, yawd, alpha, alphad, r_b, wdot,
                       tau, wts, lat, lon, h, dtheta, dv, lat_out, lon_out, h_out):
    """Integrate omega_ib^b, f^b and the position over consecutive intervals.

    Node arrays are (n_int * G,), node ``j`` of interval ``k`` at index ``k * G + j``;
    ``tau`` (G,) node offsets from the interval start (s), ``wts`` (G,) weights (s).
    Inside an interval the radii, gravity and rates use the position predicted from the
    rate at the first node.  Returns the position at the end of the last interval.
    """
    G = tau.shape[0]
    n_int = dtheta.shape[0]
    C = np.empty((3, 3))
    w = np.empty(3)
    v = np.empty(3)
    vd = np.empty(3)
    wie = np.empty(3)
    wen = np.empty(3)
    for k in range(n_int):
        s0 = s1 = s2 = 0.0
        f0 = f1 = f2 = 0.0
        dlat = dlon = dh = 0.0
        lat_rate0 = h_rate0 = 0.0
        for j in range(G):
            i = k * G + j
            _kinematics_into(V[i], Vd[i], roll[i], rolld[i], pitch[i], pitchd[i],
                             yaw[i], yawd[i], alpha[i], alphad[i], C, w, v, vd, r_b, wdot[i])
            if j == 0:
                earth.omega_en_n_into(lat, h, v, wen)
                lat_rate0 = -wen[1]
                h_rate0 = -v[2]
            lat_j = lat + tau[j] * lat_rate0
            h_j = h + tau[j] * h_rate0
            earth.omega_ie_n_into(lat_j, wie)
            earth.omega_en_n_into(lat_j, h_j, v, wen)
            g = earth.normal_gravity(lat_j, h_j)
            # f_n = dv_n/dt + (2 w_ie + w_en) x v_n - g_n
            c0 = 2.0 * wie[0] + wen[0]
            c1 = 2.0 * wie[1] + wen[1]
            c2 = 2.0 * wie[2] + wen[2]
            fn0 = vd[0] + c1 * v[2] - c2 * v[1]
            fn1 = vd[1] + c2 * v[0] - c0 * v[2]
            fn2 = vd[2] + c0 * v[1] - c1 * v[0] - g
            r0 = wie[0] + wen[0]
            r1 = wie[1] + wen[1]
            r2 = wie[2] + wen[2]
            wt = wts[j]
            # f_b = C_bn f_n, w_ib_b = w_nb_b + C_bn (w_ie + w_en)
            f0 += wt * (C[0, 0] * fn0 + C[1, 0] * fn1 + C[2, 0] * fn2)
            f1 += wt * (C[0, 1] * fn0 + C[1, 1] * fn1 + C[2, 1] * fn2)
            f2 += wt * (C[0, 2] * fn0 + C[1, 2] * fn1 + C[2, 2] * fn2)
            s0 += wt * (w[0] + C[0, 0] * r0 + C[1, 0] * r1 + C[2, 0] * r2)
            s1 += wt * (w[1] + C[0, 1] * r0 + C[1, 1] * r1 + C[2, 1] * r2)
            s2 += wt * (w[2] + C[0, 2] * r0 + C[1, 2] * r1 + C[2, 2] * r2)
            # position rates, through the transport rate: lat' = -w_en,E, lon' = w_en,N / cos lat
            dlat += wt * (-wen[1])
            dlon += wt * (wen[0] / np.cos(lat_j))
            dh += wt * (-v[2])
        dtheta[k, 0] = s0
        dtheta[k, 1] = s1
        dtheta[k, 2] = s2
        dv[k, 0] = f0
        dv[k, 1] = f1
        dv[k, 2] = f2
        lat += dlat
        lon += dlon
        h += dh
        lat_out[k] = lat
        lon_out[k] = lon
        h_out[k] = h
    return lat, lon, h


@njit(cache=True)
def _truth_kernel(V, Vd, roll, rolld, pitch, pitchd, yaw, yawd, alpha, alphad, r_b, vel_n, q_nb, euler):
    C = np.empty((3, 3))
    w = np.empty(3)
    v = np.empty(3)
    vd = np.empty(3)
    wd = np.zeros(3)  # the velocity needs no angular acceleration
    for i in range(V.shape[0]):
        _kinematics_into(V[i], Vd[i], roll[i], rolld[i], pitch[i], pitchd[i],
                         yaw[i], yawd[i], alpha[i], alphad[i], C, w, v, vd, r_b, wd)
        vel_n[i, :] = v
        q_nb[i, :] = rotations.quat_from_dcm(C)
        euler[i, :] = rotations.euler_from_dcm(C)


@njit(cache=True)
def _body_rates(V, Vd, roll, rolld, pitch, pitchd, yaw, yawd, alpha, alphad, out):
    """omega_nb^b (N, 3) at each node into ``out``."""
    C = np.empty((3, 3))
    w = np.empty(3)
    v = np.empty(3)
    vd = np.empty(3)
    z = np.zeros(3)
    for i in range(V.shape[0]):
        _kinematics_into(V[i], Vd[i], roll[i], rolld[i], pitch[i], pitchd[i],
                         yaw[i], yawd[i], alpha[i], alphad[i], C, w, v, vd, z, z)
        out[i, :] = w


#: Step (s) of the central difference that gives the body's angular acceleration: the
#: channels are smooth over seconds, so its O(h^2) error is below 1e-9 of the rates'.
WDOT_STEP_S = 1.0e-4


def _angular_acceleration(steps: dict, t: np.ndarray, lean: bool) -> np.ndarray:
    """d(omega_nb^b)/dt (N, 3) at ``t`` by a central difference of the exact body rates."""
    wp = np.empty((t.shape[0], 3))
    wm = np.empty((t.shape[0], 3))
    _body_rates(*_eval_kinematic_inputs(steps, t + WDOT_STEP_S, lean), wp)
    _body_rates(*_eval_kinematic_inputs(steps, t - WDOT_STEP_S, lean), wm)
    return (wp - wm) / (2.0 * WDOT_STEP_S)


def _quadrature_nodes(dt: float) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(_GL_ORDER)
    h = dt / _SUBSTEPS
    tau = np.concatenate([(s + 0.5 * (x + 1.0)) * h for s in range(_SUBSTEPS)])
    wts = np.concatenate([0.5 * w * h for _ in range(_SUBSTEPS)])
    return tau, wts


# ---------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class InitialState:
    """True navigation state at ``t = 0``: position (rad, rad, m ellipsoidal), NED velocity
    (m/s), attitude ``q_nb`` (scalar first) and its Euler angles (rad)."""

    lat: float
    lon: float
    h: float
    v_n: np.ndarray
    q_nb: np.ndarray
    roll: float
    pitch: float
    yaw: float


@dataclass(frozen=True)
class ReferenceTrajectory:
    """Truth and exact increments of a scenario (no sensor errors).

    t_s (N+1,) sample times from t0, s (``t_s[0] = 0``); lat, lon (N+1,) rad; h (N+1,) m;
    vel_n (N+1, 3) m/s; q_nb (N+1, 4); roll, pitch, yaw (N+1,) rad;
    dtheta, dv (N, 3): exact increments over ``(t_s[k], t_s[k+1]]``, rad and m/s;
    speed (N+1,) along-track speed m/s; schedule, engine_intervals as built.
    """

    dt: float
    t_s: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    vel_n: np.ndarray
    q_nb: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray
    schedule: tuple
    engine_intervals: tuple


def reference_trajectory(segments: list[Segment], rate_hz: float = 64.0, *,
                         lat0: float = START_LAT_RAD, lon0: float = START_LON_RAD,
                         h0: float = START_HEIGHT_M, lean: bool = True,
                         imu_from_point_m=None) -> ReferenceTrajectory:
    """Truth at every sample and the exact increments of a segment list.

    Parameters
    ----------
    segments : list of Segment
        Motion, from rest at ``t = 0``.
    rate_hz : float
        IMU sample rate, Hz.
    lat0, lon0, h0 : float
        Starting position (rad, rad, m).
    lean : bool
        Apply the vehicle's lean out of turns (:data:`LEAN_RAD_PER_M_PER_S2`).
    imu_from_point_m : (3,), optional
        Where the IMU sits from the vehicle's reference point, the point that moves along
        the body's x axis (a car's rear axle centre: no sideslip there), in body axes (m);
        default the IMU is that point. The truth, increments and fixes are the IMU's: in a
        turn it moves sideways at ``omega_z r_x`` (module docstring, "Exact increments").

    Returns
    -------
    ReferenceTrajectory
    """
    dt = 1.0 / float(rate_hz)
    b = _Builder(dt)
    for s in segments:
        b.add(s)
    n = int(round(b.t / dt))
    steps = b.arrays()
    tau, wts = _quadrature_nodes(dt)
    G = tau.shape[0]
    dtheta = np.empty((n, 3))
    dv = np.empty((n, 3))
    lat = np.empty(n + 1)
    lon = np.empty(n + 1)
    h = np.empty(n + 1)
    lat[0], lon[0], h[0] = lat0, lon0, h0
    st = (float(lat0), float(lon0), float(h0))
    frac = tau / dt
    r_b = np.zeros(3) if imu_from_point_m is None else np.asarray(imu_from_point_m, dtype=np.float64).reshape(3)
    lever = bool(np.any(r_b != 0.0))
    for k0 in range(0, n, _CHUNK_INTERVALS):
        k1 = min(n, k0 + _CHUNK_INTERVALS)
        t_nodes = ((np.arange(k0, k1)[:, None] + frac[None, :]) * dt).ravel()
        ins = _eval_kinematic_inputs(steps, t_nodes, lean)
        wdot = _angular_acceleration(steps, t_nodes, lean) if lever else np.zeros((t_nodes.shape[0], 3))
        st = _increments_kernel(*ins, r_b, wdot, tau, wts, st[0], st[1], st[2],
                                dtheta[k0:k1], dv[k0:k1], lat[k0 + 1:k1 + 1], lon[k0 + 1:k1 + 1], h[k0 + 1:k1 + 1])
    t_s = np.arange(n + 1) * dt
    ins = _eval_kinematic_inputs(steps, t_s, lean)
    vel_n = np.empty((n + 1, 3))
    q_nb = np.empty((n + 1, 4))
    euler = np.empty((n + 1, 3))
    _truth_kernel(*ins, r_b, vel_n, q_nb, euler)
    return ReferenceTrajectory(
        dt=dt, t_s=t_s, lat=lat, lon=lon, h=h, vel_n=vel_n, q_nb=q_nb,
        roll=euler[:, 0].copy(), pitch=euler[:, 1].copy(), yaw=euler[:, 2].copy(),
        speed=ins[0].copy(), dtheta=dtheta, dv=dv,
        schedule=tuple(b.schedule), engine_intervals=tuple(b.engine_intervals),
    )


__all__ = [
    "InitialState",
    "reference_trajectory",
]
