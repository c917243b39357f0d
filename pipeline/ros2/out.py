"""Navigation results as ROS 2 messages (``insgps process --output-encoding ros2``).

The sibling of the protobuf channels of :mod:`pipeline.processing.process`: per variant ``v``

=============================  =================================  ============================
topic                          type (ros2msg schema, CDR)         rate
=============================  =================================  ============================
``/nav/v/odometry``            ``nav_msgs/msg/Odometry``          the rows of ``/nav/v/state``
``/nav/v/fix``                 ``sensor_msgs/msg/NavSatFix``      :data:`~pipeline.processing.channels.FIX_RATE_HZ`
``/nav/v/ins_error``           ``insgps_msgs/msg/InsError``       filter epochs
=============================  =================================  ============================

``nav_msgs/msg/Odometry``
    ``header.frame_id`` :data:`MAP_FRAME`: the local east-north-up tangent plane (REP-103
    axes, REP-105 name) at the *origin* (the recording's first GPS fix; its latitude,
    longitude and height are in the channel metadata ``origin_lat_deg``, ``origin_lon_deg``,
    ``origin_height_m``), exact ellipsoidal geometry (:func:`navcore.ins.earth.lla_to_ned`).
    ``child_frame_id`` :data:`BODY_FRAME`, the vehicle body in ROS axes (x forward, y left,
    z up: this project's forward-right-down body turned 180 deg about x). The pose is the
    body in the map: position (m) and orientation ``q_map_body`` (x, y, z, w). Its 6x6
    covariance (x, y, z, rotation about x, y, z) holds on the diagonal the position
    variances (east, north, up) and the attitude variances: rotation about z = the yaw
    variance, about x and y the larger of the roll and pitch variances (the tilt, whose
    split between the map's axes depends on the heading). The twist is the velocity in the
    body frame (REP: in ``child_frame_id``), with its 3x3 covariance ``C diag(sigma_ned^2)
    C^T`` rotated likewise; the angular rate is not estimated (zeros, zero covariance).
    Where a variant has no sigma (``ins_only``) the covariance is zero.
``sensor_msgs/msg/NavSatFix``
    The corrected position: ``status`` STATUS_FIX, service GPS; WGS84 ellipsoidal height;
    ENU covariance ``diag(sigma_e^2, sigma_n^2, sigma_d^2)``, type DIAGONAL_KNOWN (2), or
    zeros and UNKNOWN (0) without sigmas. ``header.frame_id`` :data:`BODY_FRAME`.
``insgps_msgs/msg/InsError`` (this project's message, :data:`pipeline.ros2.cdr.MSGDEFS`)
    The estimated INS errors of ``/nav/v/ins_error`` with their sigmas, as Vector3 triples:
    position and velocity errors and tilts in NED (m, m/s, rad), gyro and accelerometer
    biases in body axes (forward-right-down; rad/s, m/s^2); NaN where not estimated;
    ``mode`` 0 feedback, 1 feed-forward, 2 INS only.

Every ``header.stamp`` is the message's log time.
"""

from __future__ import annotations

import numpy as np

from navcore.ins.units import RAD_TO_DEG

from pipeline.ros2.cdr import MSGDEFS, encode

MAP_FRAME = "map"
BODY_FRAME = "base_link"
ODOMETRY = "nav_msgs/msg/Odometry"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
INS_ERROR = "insgps_msgs/msg/InsError"

# map (ENU) <- NED and body FRD <- FLU, as rotations: q = (w, x, y, z)
_R2 = np.sqrt(0.5)
_Q_ENU_NED = np.array([0.0, _R2, _R2, 0.0])  # 180 deg about (1, 1, 0)/sqrt(2): x<->y, z -> -z
_Q_FRD_FLU = np.array([0.0, 1.0, 0.0, 0.0])  # 180 deg about x
_C_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_C_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def _qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product of (N, 4) or (4,) quaternions, scalar first."""
    pw, px, py, pz = np.moveaxis(np.asarray(p, np.float64), -1, 0)
    qw, qx, qy, qz = np.moveaxis(np.asarray(q, np.float64), -1, 0)
    return np.stack([pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw], axis=-1)


def q_map_body(q_nb: np.ndarray) -> np.ndarray:
    """``q_enu_flu = q_enu_ned ⊗ q_nb ⊗ q_frd_flu`` (N, 4), scalar first."""
    return _qmul(_qmul(_Q_ENU_NED, q_nb), _Q_FRD_FLU)


def schema_data(msgtype: str) -> bytes:
    return MSGDEFS[msgtype].encode("utf-8")


def register(writer, topic: str, msgtype: str, metadata: dict | None = None) -> int:
    """A CDR channel with the ros2msg schema of ``msgtype`` on a McapBulkWriter."""
    sid = writer.register_schema(msgtype, schema_data(msgtype), encoding="ros2msg")
    return writer.add_channel(topic, schema_id=sid, message_encoding="cdr", metadata=metadata or {})


def _zero_nan(x: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(x), x, 0.0)


def odometry(nav, rows, t_ns: np.ndarray, origin: tuple[float, float, float]):
    """CDR ``nav_msgs/msg/Odometry`` of the navigation states ``rows`` -> (buffer, offsets)."""
    from navcore.ins.earth import lla_to_ned

    lat = np.asarray(nav.lat_rad)[rows]
    lon = np.asarray(nav.lon_rad)[rows]
    h = np.asarray(nav.height_m, np.float64)[rows]
    n = lat.shape[0]
    ned = np.asarray(lla_to_ned(lat, lon, h, *origin)).reshape(n, 3)
    enu = ned @ _C_ENU_NED.T
    q_nb = np.asarray(nav.q_nb)[rows]
    q = q_map_body(q_nb)
    v_n = np.asarray(nav.vel_n)[rows]
    C_nb = _dcm_batch(q_nb)
    C_bodyros_n = _C_FLU_FRD @ np.transpose(C_nb, (0, 2, 1))  # FLU <- NED
    v_b = np.einsum("nij,nj->ni", C_bodyros_n, v_n)
    sp = _zero_nan(np.asarray(nav.sigma_pos_ned_m)[rows])
    sv = _zero_nan(np.asarray(nav.sigma_vel_ned_m_per_s)[rows])
    se = _zero_nan(np.asarray(nav.sigma_euler_rad)[rows])
    pose_cov = np.zeros((n, 36))
    pose_cov[:, 0] = sp[:, 1] ** 2
    pose_cov[:, 7] = sp[:, 0] ** 2
    pose_cov[:, 14] = sp[:, 2] ** 2
    tilt = np.maximum(se[:, 0], se[:, 1]) ** 2
    pose_cov[:, 21] = tilt
    pose_cov[:, 28] = tilt
    pose_cov[:, 35] = se[:, 2] ** 2
    vc = np.einsum("nij,nj,nkj->nik", C_bodyros_n, sv ** 2, C_bodyros_n)
    twist_cov = np.zeros((n, 6, 6))
    twist_cov[:, :3, :3] = vc
    return encode(ODOMETRY, n, {
        "header.stamp_ns": t_ns, "header.frame_id": MAP_FRAME, "child_frame_id": BODY_FRAME,
        "pose.pose.position": enu, "pose.pose.orientation": q[:, [1, 2, 3, 0]],
        "pose.covariance": pose_cov, "twist.twist.linear": v_b, "twist.twist.angular": 0.0,
        "twist.covariance": twist_cov.reshape(n, 36)})


def _dcm_batch(q: np.ndarray) -> np.ndarray:
    """C_nb (N, 3, 3) of unit quaternions (N, 4), scalar first."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    C = np.empty((q.shape[0], 3, 3))
    C[:, 0, 0] = w * w + x * x - y * y - z * z
    C[:, 0, 1] = 2 * (x * y - w * z)
    C[:, 0, 2] = 2 * (x * z + w * y)
    C[:, 1, 0] = 2 * (x * y + w * z)
    C[:, 1, 1] = w * w - x * x + y * y - z * z
    C[:, 1, 2] = 2 * (y * z - w * x)
    C[:, 2, 0] = 2 * (x * z - w * y)
    C[:, 2, 1] = 2 * (y * z + w * x)
    C[:, 2, 2] = w * w - x * x - y * y + z * z
    return C


def navsatfix(nav, idx, t_ns: np.ndarray):
    """CDR ``sensor_msgs/msg/NavSatFix`` of the states ``idx`` -> (buffer, offsets)."""
    sp = np.asarray(nav.sigma_pos_ned_m)[idx]
    n = sp.shape[0]
    known = np.isfinite(sp).all(axis=1)
    cov = np.zeros((n, 9))
    cov[:, 0] = np.where(known, sp[:, 1] ** 2, 0.0)
    cov[:, 4] = np.where(known, sp[:, 0] ** 2, 0.0)
    cov[:, 8] = np.where(known, sp[:, 2] ** 2, 0.0)
    return encode(NAVSATFIX, n, {
        "header.stamp_ns": t_ns, "header.frame_id": BODY_FRAME, "status.status": 0, "status.service": 1,
        "latitude": np.asarray(nav.lat_rad)[idx] * RAD_TO_DEG, "longitude": np.asarray(nav.lon_rad)[idx] * RAD_TO_DEG,
        "altitude": np.asarray(nav.height_m, np.float64)[idx], "position_covariance": cov,
        "position_covariance_type": np.where(known, 2, 0).astype(np.uint8)})


def ins_error(variant: str, filt, rows, t_ns: np.ndarray):
    """CDR ``insgps_msgs/msg/InsError`` of the filter epochs ``rows`` -> (buffer, offsets)."""
    x = np.asarray(filt.ins_error, np.float64)[rows]
    s = np.asarray(filt.ins_error_sigma, np.float64)[rows]
    n = x.shape[0]
    names = ("position_error_ned", "velocity_error_ned", "tilt_error_ned", "gyro_bias", "accel_bias")
    cols = {"header.stamp_ns": t_ns, "header.frame_id": "", "variant": variant,
            "mode": np.asarray(filt.mode)[rows].astype(np.uint8)}
    for k, name in enumerate(names):
        cols[name] = x[:, 3 * k:3 * k + 3]
        cols[name.replace("_ned", "") + "_sigma" + ("_ned" if name.endswith("_ned") else "")] = s[:, 3 * k:3 * k + 3]
    return encode(INS_ERROR, n, cols)
