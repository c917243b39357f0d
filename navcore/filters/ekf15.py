"""15-state error-state extended Kalman filter (closed loop) for loosely coupled INS/GPS.

State (layout declared once in :mod:`navcore.filters.kalman`: ``EKF15_POS``, ``EKF15_VEL``,
``EKF15_ATT``, ``EKF15_GYRO``, ``EKF15_ACCEL``)::

    x = [dp_ned (3) m, dv_ned (3) m/s, psi_ned (3) rad, b_g (3) rad/s, b_a (3) m/s^2]

optionally followed by the gyro and accelerometer scale factors (6, ``EKF21_*``) and the
GPS position errors (3, m, "GPS position error states" below; :func:`state_layout`).

errors are *INS minus truth* (see :mod:`navcore.filters.kalman`): ``C_nb_ins = (I + [psi x]) C_nb``,
``b_g`` / ``b_a`` the residual gyro / accelerometer biases (measured minus true) left after
the running bias estimates are subtracted from the increments.

Error model (psi-angle form in NED; Groves 2013 §14.2.4 eq. 14.63-14.71 without the
simplifications, Shin 2005 §2.4). With ``R_N' = R_N + h``, ``R_E' = R_E + h``, ``L`` the
latitude, ``omega_in = omega_ie + omega_en``, ``f_n = C_nb f_b``:

* position (NED metres ``dN = R_N' dL``, ``dE = R_E' cos L dlambda``, ``dD = -dh``),
  derived from ``dL' = dv_N / R_N' + ...``::

      dN' = dv_N - v_D dN / R_N' + v_N dD / R_N'
      dE' = dv_E + v_E tan L dN / R_N' - (v_D / R_E' + v_N tan L / R_N') dE + v_E dD / R_E'
      dD' = dv_D

* velocity: ``dv' = -[f_n x] psi + C_nb b_a - [(2 omega_ie + omega_en) x] dv
  + [v x] (2 d omega_ie + d omega_en) + dg``, with ``dg_D = 2 g dD / (sqrt(R_N R_E) + h)``;
* attitude: ``psi' = -[omega_in x] psi - d omega_in + C_nb b_g``, where the rate errors
  ``d omega_ie = Omega [-sin L, 0, -cos L] dL`` and
  ``d omega_en = [dv_E / R_E' + v_E dD / R_E'^2, -dv_N / R_N' - v_N dD / R_N'^2,
  -tan L dv_E / R_E' - v_E dN / (R_N' R_E' cos^2 L) - v_E tan L dD / R_E'^2]``;
* biases: random walks ``b' = w`` driven by the PSDs ``2 B^2 / tau + K^2`` of
  :class:`~navcore.filters.config.FilterConfig` (``tau`` = ``bias_correlation_time_s``).
  A first-order Gauss-Markov state ``b' = -b / tau + w`` with the same PSD (the paper's
  drift model, still available: ``bias_random_walk=False``) reverts to the steady-state
  sigma ``sqrt(B^2 + K^2 tau / 2)`` after a few ``tau``: it forgets the turn-on residual,
  the rate random walk ``K`` (unbounded) and the flicker floor's long correlation times,
  and after a 1 h GPS outage it claimed a z-gyro bias known to 1.7 deg/h when the
  simulated one was off by 4-14 deg/h. The random walk has the same short-term growth
  (``2 B^2 t / tau`` against ``2 B^2 t / tau`` for ``t << tau``) and keeps growing.

System noise ``G w`` with ``w = [w_g, w_a, w_bg, w_ba]``: ``psi' += C_nb w_g`` (ARW PSD
``Q_g^2``), ``dv' += C_nb w_a`` (VRW PSD ``Q_a^2``), identity on the bias states.
The scale-factor and misalignment residuals (no states with 15; misalignment only with
the 21-state option) add white noise on ``psi'`` and ``dv'`` proportional to the interval's
mean rate and specific force less gravity, :func:`sensor_error_noise`: without it the
filter read the vertical velocity error a braking leaves through the accelerometer
misalignment (0.8 mrad of 1 m/s^2 over 12 s: 1 cm/s) as the drift of a whole outage, and
each stop's ZUPT moved the height by metres (a 1 h outage, ``table2``: 60 m vertical error
against a 5.5 m sigma; 8 m against 4 m with it).

Processing loop (one numba kernel, :func:`ekf15_kernel`)
-------------------------------------------------------
1. Every IMU sample: subtract the running bias estimates from the increments, one
   full mechanization step (:mod:`navcore.ins.strapdown`), and accumulate the time-weighted
   attitude quaternion and the NED velocity increment ``C_nb dv``.
2. Every ``kf_period_s`` and at the first IMU sample at or after each GPS fix (filter
   epoch, on an IMU sample time; at most one fix epoch per half period, the period restarts
   at each epoch): ``F`` at the interval's
   mean attitude (normalized mean quaternion) and mean specific force (``F`` is linear in
   both, so this equals the mean of ``F`` over the interval to second order in the turn
   within it) with the epoch's position and velocity; ``Phi, Qd`` by the truncated Taylor
   series of :func:`navcore.filters.kalman.discretize_series` (order :data:`EKF15_SERIES_ORDER`)
   and ``P- = Phi P+ Phi^T + Qd`` (``x- = Phi x+ = 0`` in closed loop).
3. Measurements, each gated by a chi-square test on its NIS (:func:`navcore.filters.kalman.
   correct_gated`): GPS position and velocity with lever arm (the latest fix of the
   interval, moved to the epoch, at most one sample period later, with the INS velocity); vehicle heading from GPS course
   once at start (in-motion heading initialization, a hard reset of yaw); during a GPS
   outage the non-holonomic constraint (white-equivalent sigma of a constraint error
   correlated over ``nhc_correlation_time_s``, :func:`nhc_white_equivalent_sigma`) and a
   height constraint at the last GPS height (sigma: ``height_constraint_sigma_m`` and the
   fix's vertical sigma, growing with the distance travelled; its error is the same every
   epoch, so the vertical variance is held at the constraint's and not averaged below,
   :func:`navcore.filters.measurements.correlated_constraint_variance`); a zero-velocity update and a zero angular
   rate update (ZARU, :func:`navcore.filters.measurements.zaru_meas`, [Groves] §15.3.3) while at
   rest. Rest is an interval the detector (``at_rest``) calls quiet *and* whose horizontal
   INS velocity is consistent with zero (:func:`_motion_nis`, gate
   :data:`ZUPT_MOTION_PROBABILITY`) *and* slower than
   :data:`navcore.filters.measurements.ZUPT_INS_SPEED_M_PER_S`: an IMU cannot tell a cruise at
   constant velocity from rest, the INS velocity can (the test alone has no power once the
   velocity sigma is large: late in a 100 s outage an INS at 8 m/s with a 2.8 m/s
   along-track sigma passed it, and the ZUPT threw the position 150 m off) *and* with a
   velocity sigma small enough for the test to tell rest from a cruise at
   ``heading_speed_threshold_m_per_s`` (largest horizontal velocity sigma times the gate's
   sigma below it): an INS whose velocity drifted to zero during a cruise (``datasheet``,
   40 s into a long outage) otherwise took ZUPTs at 12 m/s. GPS positions are updated (without the GPS error states)
   with the white-equivalent noise of their correlated error but gated on their marginal
   sigma
   (:func:`navcore.filters.kalman.correct_gated_split`), so that single outliers of a few tens of
   metres are rejected. After
   :data:`navcore.filters.kalman.GATE_RECOVERY_FIXES` consecutive rejected GPS positions
   (velocities) the position (velocity) covariance is inflated by the innovation and the
   fix is taken (a ``filter_reset`` event): the filter re-acquires the GPS after an outage
   whose error grew beyond the model; the first :data:`REACQUIRE_FIXES` fixes after an
   outage are taken that way at once.
4. Feedback: position, velocity and attitude corrected with ``x+``, ``x+`` of the biases
   added to the running bias estimates, ``x <- 0``.

GPS position error states
-------------------------
A receiver's position error is mostly correlated over minutes (atmosphere, orbit and
clock, multipath; [Groves] §9.4): with ``FilterConfig.gps_error_states`` the GPS error
``b = p_gps - p`` (NED, m) is carried as three more states, the last of the vector
(:func:`state_layout`), first-order Gauss-Markov ``b' = -b / tau + w`` with ``tau =
gps_error_correlation_time_s`` and the steady-state variance ``f sigma_fix^2`` (``f =
gps_error_correlated_fraction``, ``sigma_fix`` the latest fix's reported sigma): the
augmentation of the state with the time-correlated part of the measurement noise
([Groves] ch. 3 and 14: time-correlated measurement errors as states; [Bryson]). The position measurement becomes

    z = p_ins - p_gps = dp - b + w,   R = (1 - f) sigma_fix^2 (the white part),

gated on its marginal sigma (``H P H^T`` holds the correlated part). In closed loop the
state is the residual of a running estimate ``b_hat`` (``z`` is formed with ``p_gps -
b_hat``; ``b_hat`` decays by ``exp(-dt / tau)`` each interval and takes the state at each
feedback, like the bias estimates). During an outage the states only propagate (not
observable); the smoother smooths them with the others, which lets it tell the GPS error
at the end of an outage from the INS error. Without the states the fixes' noise is
inflated to a white equivalent instead (:func:`ekf15_kernel`, ``gps_corr_s``).

Everything the RTS smoother (:mod:`navcore.filters.smoother`) needs is stored: at each epoch
``x+`` (the correction applied), ``P-``, ``P+``, ``Phi`` (from the previous epoch), and the
nominal (corrected) trajectory at the IMU rate.

References
----------
.. [Groves] P. D. Groves, "Principles of GNSS, Inertial, and Multisensor Integrated
   Navigation Systems", 2nd ed., Artech House, 2013, ch. 14 (INS error models, system
   noise), §14.3 and ch. 16 (loosely coupled integration, closed-loop correction).
.. [Bryson] A. E. Bryson, L. J. Henrikson, "Estimation using sampled data containing
   sequentially correlated noise", Journal of Spacecraft and Rockets 5(6), 1968,
   pp. 662-665.
.. [Shin] E.-H. Shin, "Estimation techniques for low-cost inertial navigation", PhD thesis,
   University of Calgary, UCGE 20219, 2005, §2.4 (psi-angle error model), §5.3 (NHC).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navcore.ins.units import G0_M_PER_S2
from navcore.filters.kalman import (
    EKF15_N,
    EKF21_N,
    GATE_RECOVERY_FIXES,
    LAYOUT_EKF15,
    LAYOUT_EKF21,
    make_layout,
    chi2_threshold,
    chi2_thresholds,
)
from navcore.filters.measurements import ZUPT_INS_SPEED_M_PER_S, nhc_white_equivalent_sigma
from navcore.engine.nav_types import (
    MODE_FEEDBACK,
    Event,
    FilterLog,
    GpsData,
    ImuData,
    Innovations,
    Mounting,
    NavSolution,
    VariantResult,
)
from navcore.filters.ekf15_kernel import ekf15_kernel
from navcore.filters.ekf15_model import (
    EPOCH_GPS,
    GPS_ERR_N,
    IA,
    IB,
    IG,
    IP,
    IV,
    NX,
    ZUPT_MOTION_PROBABILITY,
    _EV_NAMES,
)


@dataclass
class Ekf15Run:
    """A 15-state EKF run with everything the smoother needs.

    nav : NavSolution (IMU rate, corrected nominal trajectory, N+1 rows).
    epoch_t_s (K,), epoch_row (K,) int: time and NavSolution row of each filter epoch.
    epoch_flags (K,) int: ``EPOCH_*`` bits.
    x_plus (K, n): correction applied at the epoch (``x-`` is zero in closed loop), n = 15,
        21 (scale-factor states), 18 or 24 (with the GPS position error states, the last
        three: :attr:`gps_error_index`).
    P_minus, P_plus, Phi (K, n, n): covariances before/after the update, transition from
        the previous epoch (row 0: from the initial state).
    bias (K, 12): running estimates after the epoch: gyro bias (rad/s), accelerometer bias
        (m/s^2), gyro scale factor, accelerometer scale factor (dimensionless; zero
        without scale-factor states).
    gps_error (K, 3): running estimate of the GPS position error (GPS minus truth, NED, m)
        after the epoch, zero without the GPS error states.
    gps_error_index: index of the first GPS error state in ``x_plus`` / ``P_*``, -1 without.
    """

    nav: NavSolution
    epoch_t_s: np.ndarray
    epoch_row: np.ndarray
    epoch_flags: np.ndarray
    x_plus: np.ndarray
    P_minus: np.ndarray
    P_plus: np.ndarray
    Phi: np.ndarray
    bias: np.ndarray
    innovations: Innovations
    events: list
    alignment: dict
    gps_error: np.ndarray | None = None
    gps_error_index: int = -1


def _attr(obj, *names, default=None):
    """First attribute (or dict key) of ``obj`` among ``names``."""
    for n in names:
        if isinstance(obj, dict) and n in obj:
            return obj[n]
        if hasattr(obj, n):
            return getattr(obj, n)
    return default


def sensor_error_sigmas(config) -> np.ndarray:
    """``[sigma_s gyro, sigma_m gyro, sigma_s accel, sigma_m accel]`` (4,) of
    :func:`sensor_error_noise` from the configuration (ppm to dimensionless); the scale
    terms are 0 when the scale factors are states (``scale_factor_states``)."""
    with_sf = bool(config.scale_factor_states)
    return np.array([
        0.0 if with_sf else float(config.gyro_scale_sigma_ppm) * 1e-6,
        float(config.gyro_misalignment_sigma_rad),
        0.0 if with_sf else float(config.accel_scale_sigma_ppm) * 1e-6,
        float(config.accel_misalignment_sigma_rad),
    ])


def state_layout(scale_factor_states: bool, gps_error_states: bool) -> tuple[np.ndarray, int]:
    """Layout (:mod:`navcore.filters.kalman`) of the EKF's state vector and the index of its first
    GPS position error state (-1 without).

    The 15 states of :data:`navcore.filters.kalman.LAYOUT_EKF15`, then the 6 scale factors
    (``scale_factor_states``), then the 3 GPS position errors N, E, D
    (``gps_error_states``): 15, 21, 18 or 24 states.
    """
    n = EKF21_N if scale_factor_states else EKF15_N
    if not gps_error_states:
        return (LAYOUT_EKF21 if scale_factor_states else LAYOUT_EKF15), -1
    lay = make_layout(n + GPS_ERR_N, pos=IP, vel=IV, att=IA, n_att=3, gyro=IG, accel=IB)
    return lay, n


def uses_gps_error_states(config, variant: str = "ekf15", gps_pos_correlation_s: float | None = None) -> bool:
    """Whether a run of ``variant`` (``"ekf15"`` or ``"smoother"``) carries the GPS
    position error states: ``config.gps_error_states`` is ``"all"`` (or ``"smoother"``
    for the smoother), with a correlated share (``gps_error_correlated_fraction > 0``) and
    a correlation time (``gps_pos_correlation_s``, default
    ``config.gps_error_correlation_time_s``) > 0."""
    if variant not in ("ekf15", "smoother"):
        raise ValueError(f"variant must be 'ekf15' or 'smoother', got {variant!r}")
    tau = config.gps_error_correlation_time_s if gps_pos_correlation_s is None else gps_pos_correlation_s
    wanted = config.gps_error_states == "all" or (variant == "smoother" and config.gps_error_states == "smoother")
    return wanted and config.gps_error_correlated_fraction > 0.0 and tau > 0.0


def initial_covariance(config, sigmas: dict | None = None, gps_error_states: bool | None = None) -> np.ndarray:
    """Initial covariance ``P0``: (15, 15), or (21, 21) with
    ``config.scale_factor_states``, plus 3 with the GPS position error states
    (``gps_error_states``, default :func:`uses_gps_error_states` for ``ekf15``).

    Defaults: position the GPS sigma; velocity 0.1 m/s; tilt ``max(1 deg, s_a / g)`` (a
    horizontal accelerometer bias ``s_a`` is levelled away as a tilt at rest), yaw 180 deg
    (no heading until the first initialization); gyro bias 20 deg/h (the residual of a
    static estimate: see :func:`navcore.engine.prepare.gyro_bias_sigma` for the one the engine
    passes); accelerometer bias ``sqrt(s_a^2 + B_a^2)`` with ``s_a =
    config.accel_bias_sigma_m_per_s2`` (turn-on residual) and ``B_a`` the bias instability;
    scale factors ``config.gyro_scale_sigma_ppm``, ``config.accel_scale_sigma_ppm``.
    GPS position errors: the correlated part of the default fix sigma,
    ``sqrt(f) gps_pos_sigma_m`` (their steady state, ``f =
    gps_error_correlated_fraction``). Diagonal but for one block: the default position
    sigma says that the start position is a GPS fix, whose error then *is* the GPS error
    of that epoch, so position and GPS error states start correlated, coefficient
    ``sqrt(f)`` per axis (``f sigma^2`` with the defaults); not when ``pos_m`` is given.
    Overridden by ``sigmas`` keys ``pos_m (3)``, ``vel_m_per_s (3)``, ``att_rad (3)``,
    ``gyro_bias_rad_per_s (3)``, ``accel_bias_m_per_s2 (3)``, ``gyro_scale (3)``,
    ``accel_scale (3)`` (dimensionless), ``gps_error_m (3)``.
    """
    if gps_error_states is None:
        gps_error_states = uses_gps_error_states(config)
    s_a = float(config.accel_bias_sigma_m_per_s2)
    tilt = max(np.deg2rad(1.0), s_a / G0_M_PER_S2)
    d = {
        "pos_m": np.asarray(config.gps_pos_sigma_m, dtype=float),
        "vel_m_per_s": np.full(3, 0.1),
        "att_rad": np.array([tilt, tilt, np.pi]),
        "gyro_bias_rad_per_s": np.full(3, 20.0 * np.pi / 180.0 / 3600.0),
        "accel_bias_m_per_s2": np.sqrt(s_a**2 + np.asarray(config.accel_bias_instability_m_per_s2, dtype=float) ** 2),
        "gyro_scale": np.full(3, config.gyro_scale_sigma_ppm * 1e-6),
        "accel_scale": np.full(3, config.accel_scale_sigma_ppm * 1e-6),
        "gps_error_m": np.sqrt(float(config.gps_error_correlated_fraction))
        * np.asarray(config.gps_pos_sigma_m, dtype=float),
    }
    if sigmas:
        for k, val in sigmas.items():
            if k not in d:
                raise ValueError(f"unknown initial sigma {k!r} (known: {', '.join(d)})")
            d[k] = np.broadcast_to(np.asarray(val, dtype=float), (3,)).copy()
    keys = ["pos_m", "vel_m_per_s", "att_rad", "gyro_bias_rad_per_s", "accel_bias_m_per_s2"]
    if config.scale_factor_states:
        keys += ["gyro_scale", "accel_scale"]
    if gps_error_states:
        keys += ["gps_error_m"]
    s = np.concatenate([d[k] for k in keys])
    P0 = np.diag(s * s)
    if gps_error_states and not (sigmas and "pos_m" in sigmas):
        ige = s.shape[0] - GPS_ERR_N
        rho = np.sqrt(float(config.gps_error_correlated_fraction))
        for i in range(3):
            c = rho * s[IP + i] * s[ige + i]
            P0[IP + i, ige + i] = c
            P0[ige + i, IP + i] = c
    return P0


def levelling_coupled_covariance(P0: np.ndarray, layout: np.ndarray, C_nb: np.ndarray, g: float) -> np.ndarray:
    """``P0`` with the tilt errors of a levelling at rest tied to the accelerometer biases.

    Levelling on a rest makes the INS specific force match the measured one: the horizontal
    velocity error rate ``-[f_n x] psi + C_nb b_a`` (module doc) is zero at the start, with
    ``f_n = (0, 0, -g)``: ``psi_N = -(C_nb b_a)_E / g``, ``psi_E = (C_nb b_a)_N / g``. A
    bias the levelling cannot see is a tilt error of the same size (0.3 m/s^2: 1.75 deg),
    and the two cancel until the vehicle turns (Groves 2013, §14.2.1: the levelling's
    attitude error is the accelerometer bias over g). Independent initial sigmas claim the
    levelling's own scatter for the tilt; this adds ``A P_bb A^T`` to the tilt block and the
    cross terms ``A P_bb``, ``A`` the map above. Unchanged without tilt or accelerometer-bias
    states."""
    from navcore.filters.kalman import L_ACCEL, L_ATT, L_NATT

    ia, ib = int(layout[L_ATT]), int(layout[L_ACCEL])
    if ia < 0 or ib < 0 or int(layout[L_NATT]) < 2:
        return P0
    A = np.zeros((2, 3))
    A[0] = -np.asarray(C_nb, dtype=float)[1] / g
    A[1] = np.asarray(C_nb, dtype=float)[0] / g
    P = np.array(P0, dtype=float, copy=True)
    Pbb = P[ib:ib + 3, ib:ib + 3]
    Pab = A @ Pbb
    P[ia:ia + 2, ia:ia + 2] += Pab @ A.T
    P[ia:ia + 2, ib:ib + 3] = Pab
    P[ib:ib + 3, ia:ia + 2] = Pab.T
    return P


def process_noise_psd(config) -> np.ndarray:
    """PSDs of ``w = [w_g, w_a, w_bg, w_ba]`` (12,) from the configuration's Allan terms
    (:class:`~navcore.filters.config.FilterConfig` conventions)."""
    return np.concatenate(
        [config.gyro_arw_psd(), config.accel_vrw_psd(), config.gyro_drift_psd(), config.accel_bias_psd()]
    ).astype(float)


def run_ekf15_full(
    imu: ImuData,
    gps: GpsData | None,
    config,
    mounting: Mounting,
    initial,
    at_rest: np.ndarray | None = None,
    use_constraints: bool = True,
    initial_sigmas: dict | None = None,
    gps_pos_correlation_s: float | None = None,
    use_zaru: bool = True,
    bias_random_walk: bool = True,
    gps_error_states: bool | None = None,
    gps_velocity_lag_s: float | None = None,
) -> Ekf15Run:
    """Run the 15-state EKF and keep everything (see :class:`Ekf15Run`).

    Parameters
    ----------
    imu : ImuData
        Calibrated increments (the engine compensates the deterministic errors).
    gps : GpsData
    config : FilterConfig
    mounting : Mounting
        ``C_vb`` and ``lever_arm_b``.
    initial
        Initial state at ``imu.t_s[0] - imu.dt_s[0]``: attributes (or keys) ``lat``,
        ``lon``, ``h`` (rad, rad, m), ``v_n`` (3,) and ``q_nb`` (4,) or ``roll``, ``pitch``,
        ``yaw`` (rad); optional ``gyro_bias_rad_per_s``, ``accel_bias_m_per_s2`` (3,),
        ``heading_known`` (bool: skip the GPS-course heading initialization),
        ``heading_sigma_rad`` (1-sigma of a known heading), ``sigmas`` (dict, see
        :func:`initial_covariance`) -- the ``initial`` dict of
        :func:`navcore.engine.prepare.prepare` has these keys.
    at_rest : (N,) bool, optional
        Rest detector output per IMU sample (ZUPT); default: never at rest.
    use_constraints : bool
        NHC and height constraint during GPS outages.
    initial_sigmas : dict, optional
        Overrides of :func:`initial_covariance`.
    gps_pos_correlation_s : float, optional
        Correlation time of the GPS position errors (s), default
        ``config.gps_error_correlation_time_s``; 0 treats them as white (no GPS error
        states, no inflation of the fixes' noise).
    gps_error_states : bool, optional
        Carry the GPS position error states (module doc); default
        :func:`uses_gps_error_states` of the configuration for ``ekf15``. Ignored
        (no states) when the correlation time is 0.
    gps_velocity_lag_s : float, optional
        Latency of the receiver's velocity behind its positions (s); default
        ``initial["gps_velocity_lag_s"]`` or 0 (:func:`navcore.engine.preprocess.gnss_velocity_lag`).
    use_zaru : bool
        Zero angular rate update with every accepted ZUPT.
    bias_random_walk : bool
        Bias states as random walks driven by the configuration's drift PSD (default, see
        the module doc); ``False``: first-order Gauss-Markov with
        ``bias_correlation_time_s``.

    Returns
    -------
    Ekf15Run
    """
    from navcore.ins.rotations import quat_from_euler

    t = np.ascontiguousarray(imu.t_s, dtype=float)
    N = t.shape[0]
    if N < 2:
        raise ValueError("need at least 2 IMU samples")
    q0 = _attr(initial, "q_nb")
    if q0 is None:
        q0 = quat_from_euler(float(_attr(initial, "roll")), float(_attr(initial, "pitch")),
                             float(_attr(initial, "yaw")))
    q0 = np.asarray(q0, dtype=float)
    v0 = np.asarray(_attr(initial, "v_n", "vel_n", default=np.zeros(3)), dtype=float)
    bg0 = np.asarray(_attr(initial, "gyro_bias_rad_per_s", "gyro_bias", default=np.zeros(3)), dtype=float)
    ba0 = np.asarray(_attr(initial, "accel_bias_m_per_s2", "accel_bias", default=np.zeros(3)), dtype=float)
    sg0 = np.asarray(_attr(initial, "gyro_scale", default=np.zeros(3)), dtype=float)
    sa0 = np.asarray(_attr(initial, "accel_scale", default=np.zeros(3)), dtype=float)
    heading_known = bool(_attr(initial, "heading_known", default=False))
    sig = dict(_attr(initial, "sigmas", default={}) or {})
    if initial_sigmas:
        sig.update(initial_sigmas)
    if heading_known and "att_rad" not in sig:
        hs = float(_attr(initial, "heading_sigma_rad", default=np.deg2rad(2.0)))
        tilt = np.sqrt(initial_covariance(config)[IA, IA])
        sig["att_rad"] = np.array([tilt, tilt, hs])
    if gps is None:
        z0 = np.zeros(0)
        gps = GpsData(t_s=z0, lat_rad=z0, lon_rad=z0, height_m=z0, vel_n=np.zeros((0, 3)),
                      sigma_pos_ned_m=np.zeros((0, 3)), sigma_vel_ned_m_per_s=np.zeros((0, 3)))
    if gps_velocity_lag_s is None:
        gps_velocity_lag_s = float(_attr(initial, "gps_velocity_lag_s", default=0.0))
    if gps_pos_correlation_s is None:
        gps_pos_correlation_s = float(config.gps_error_correlation_time_s)
    if gps_error_states is None:
        with_gerr = uses_gps_error_states(config, "ekf15", gps_pos_correlation_s)
    else:
        with_gerr = (bool(gps_error_states) and gps_pos_correlation_s > 0.0
                     and config.gps_error_correlated_fraction > 0.0)
    layout, ige = state_layout(bool(config.scale_factor_states), with_gerr)
    P0 = initial_covariance(config, sig, gps_error_states=with_gerr)
    if bool(_attr(initial, "levelled_at_rest", default=False)):
        from navcore.ins.earth import normal_gravity
        from navcore.ins.rotations import dcm_from_quat

        g = float(normal_gravity(float(_attr(initial, "lat")), float(_attr(initial, "h", "height_m"))))
        P0 = levelling_coupled_covariance(P0, layout, dcm_from_quat(q0 / np.linalg.norm(q0)), g)
    # bias states: random walks driven by the Gauss-Markov PSD (module doc, "bias model")
    tau = np.inf if bias_random_walk else float(config.bias_correlation_time_s)
    gates = chi2_thresholds(float(config.gate_probability), 15)
    rest = np.zeros(N, dtype=np.bool_) if at_rest is None else np.asarray(at_rest, dtype=np.bool_)
    if rest.shape != (N,):
        raise ValueError(f"at_rest must have shape ({N},)")
    gv = np.ascontiguousarray(gps.vel_n, dtype=float).reshape(-1, 3)
    out = ekf15_kernel(
        t, np.ascontiguousarray(imu.dtheta_b, dtype=float), np.ascontiguousarray(imu.dv_b, dtype=float),
        np.ascontiguousarray(imu.dt_s, dtype=float),
        np.ascontiguousarray(gps.t_s, dtype=float), np.ascontiguousarray(gps.lat_rad, dtype=float),
        np.ascontiguousarray(gps.lon_rad, dtype=float), np.ascontiguousarray(gps.height_m, dtype=float),
        gv, np.ascontiguousarray(gps.sigma_pos_ned_m, dtype=float).reshape(-1, 3),
        np.ascontiguousarray(gps.sigma_vel_ned_m_per_s, dtype=float).reshape(-1, 3),
        float(_attr(initial, "lat")), float(_attr(initial, "lon")), float(_attr(initial, "h", "height_m")),
        v0, q0, bg0, ba0, P0,
        process_noise_psd(config), tau, tau, float(config.kf_period_s),
        np.ascontiguousarray(mounting.lever_arm_b, dtype=float), np.ascontiguousarray(mounting.C_vb, dtype=float),
        np.ascontiguousarray(mounting.nhc_point_b, dtype=float), gates,
        np.asarray(config.gps_pos_sigma_m, dtype=float), np.asarray(config.gps_vel_sigma_m_per_s, dtype=float),
        nhc_white_equivalent_sigma(config), float(config.height_constraint_sigma_m),
        float(config.zupt_sigma_m_per_s), rest, float(config.outage_threshold_s),
        float(config.heading_speed_threshold_m_per_s), not heading_known, bool(use_constraints),
        float(gps_pos_correlation_s), layout,
        sg0, sa0, float(config.height_constraint_grade),
        chi2_threshold(2, ZUPT_MOTION_PROBABILITY),
        np.ascontiguousarray(config.zaru_sigma(float(config.kf_period_s)), dtype=float), bool(use_zaru),
        float(ZUPT_INS_SPEED_M_PER_S),
        sensor_error_sigmas(config), float(config.maneuver_correlation_time_s),
        int(ige), float(config.gps_error_correlated_fraction), float(gps_velocity_lag_s),
    )
    (n_lat, n_lon, n_h, n_v, n_q, s_pos, s_vel, s_eul, e_t, e_row, e_flags, e_x, e_Pm, e_Pp,
     e_Phi, e_bias, e_gerr, i_t, i_kind, i_z, i_sig, i_nis, i_thr, i_acc, ev_code, ev_t) = out
    from navcore.ins.rotations import euler_from_quat_batch

    t_nav = np.concatenate([[t[0] - imu.dt_s[0]], t])
    nav = NavSolution(
        t_s=t_nav, lat_rad=n_lat, lon_rad=n_lon, height_m=n_h, vel_n=n_v, q_nb=n_q,
        euler_rad=euler_from_quat_batch(n_q), sigma_pos_ned_m=s_pos, sigma_vel_ned_m_per_s=s_vel,
        sigma_euler_rad=s_eul, mode=np.full(N + 1, MODE_FEEDBACK, dtype=np.int8),
    )
    inn = Innovations(t_s=i_t, kind=i_kind, z=i_z, sigma=i_sig, nis=i_nis, threshold=i_thr,
                      accepted=i_acc)
    messages = {
        "outage_start": "GPS outage: NHC and height constraint" if use_constraints else "GPS outage",
        "outage_end": "GPS back",
        "fix_rejected": "GPS fix rejected by the innovation gate",
        "heading_init": "heading initialized from GPS course over ground",
        "zupt_start": "at rest: zero-velocity updates",
        "zupt_end": "moving",
        "imu_gap": "IMU samples missing",
        "filter_reset": f"{GATE_RECOVERY_FIXES} consecutive GPS fixes rejected: covariance inflated, GPS re-acquired",
    }
    events = [Event(float(tt), _EV_NAMES[c], messages[_EV_NAMES[c]]) for c, tt in zip(ev_code, ev_t)]
    events.sort(key=lambda e: e.t_s)
    align = {"gyro_bias_rad_per_s": bg0.tolist(), "accel_bias_m_per_s2": ba0.tolist()}
    if len(e_bias):
        align["final_gyro_bias_rad_per_s"] = e_bias[-1, 0:3].tolist()
        align["final_accel_bias_m_per_s2"] = e_bias[-1, 3:6].tolist()
        if config.scale_factor_states:
            align["final_gyro_scale_ppm"] = (e_bias[-1, 6:9] * 1e6).tolist()
            align["final_accel_scale_ppm"] = (e_bias[-1, 9:12] * 1e6).tolist()
    return Ekf15Run(nav=nav, epoch_t_s=e_t, epoch_row=e_row, epoch_flags=e_flags, x_plus=e_x,
                    P_minus=e_Pm, P_plus=e_Pp, Phi=e_Phi, bias=e_bias, innovations=inn,
                    events=events, alignment=align, gps_error=e_gerr, gps_error_index=int(ige))


def filter_log_from_run(run: Ekf15Run, x: np.ndarray | None = None, P: np.ndarray | None = None) -> FilterLog:
    """The :class:`FilterLog` of a run: ``ins_error`` = the correction at each epoch for
    position, velocity, attitude and the running bias estimates for the biases; sigmas from
    ``P+`` (or the given ``x``, ``P`` for a smoothed run)."""
    K = run.epoch_t_s.shape[0]
    xs = run.x_plus if x is None else x
    Ps = run.P_plus if P is None else P
    err = np.empty((K, NX))
    err[:, :9] = xs[:, :9]
    err[:, 9:] = run.bias[:, :6]
    sig = np.sqrt(np.maximum(np.diagonal(Ps, axis1=1, axis2=2), 0.0))[:, :NX]
    nan6 = np.full((K, 6), np.nan)
    nan8 = np.full((K, 8), np.nan)
    return FilterLog(
        t_s=run.epoch_t_s.copy(), mode=np.full(K, MODE_FEEDBACK, dtype=np.int8),
        gps_available=(run.epoch_flags & EPOCH_GPS) != 0, ins_error=err, ins_error_sigma=sig,
        kf1_x=nan6, kf1_sigma=nan6.copy(), kf2_x=nan8, kf2_sigma=nan8.copy(),
    )


def run_ekf15(imu: ImuData, gps: GpsData, config, mounting: Mounting, initial, **kw) -> VariantResult:
    """The ``ekf15`` variant: :func:`run_ekf15_full` packaged as a :class:`VariantResult`.

    Keyword arguments are passed to :func:`run_ekf15_full` (``at_rest``,
    ``use_constraints``, ``initial_sigmas``).
    """
    run = run_ekf15_full(imu, gps, config, mounting, initial, **kw)
    return VariantResult(name="ekf15", nav=run.nav, filt=filter_log_from_run(run),
                         innovations=run.innovations, events=run.events, alignment=run.alignment)
