"""ROS 2 bags (rosbag2, MCAP storage) in: the IMU and GNSS topics as this project's channels.

A bag is a folder holding ``metadata.yaml`` and its ``.mcap`` file(s) (``ros2 bag record``
writes MCAP by default since ROS 2 Iron), or a lone ``.mcap`` file (header profile
``ros2``). Its messages are CDR (:mod:`pipeline.ros2.cdr`, decoded a chunk at a time). What is
read:

``sensor_msgs/msg/Imu`` -> ``/imu/raw``
    ``angular_velocity`` (rad/s) and ``linear_acceleration`` (m/s^2, specific force) become
    increments by the rectangular rule, as for the other rate-reporting sensors
    (:mod:`pipeline.formats.ingest`): the rate of sample ``k`` is held over the interval that ends
    at its time, ``dtheta_k = omega_k * dt_k``, ``dv_k = f_k * dt_k`` with
    ``dt_k = t_k - t_{k-1}`` (the first sample: the median period). The axes are those of
    the message's ``frame_id`` (kept as the channel's ``frame_id`` metadata; no rotation is
    applied: a ROS body frame is x forward, y left, z up, so give ``--imu-rotation 180,0,0``
    for a forward-left-up IMU in this project's forward-right-down vehicle). The
    orientation is not used. Covariances, when set (not all zero, first element not -1),
    are reported and kept in the channel's metadata (``angular_velocity_covariance``,
    ``linear_acceleration_covariance``: the median of each element, rad^2/s^2 and m^2/s^4).
``sensor_msgs/msg/NavSatFix`` -> ``/gps/fix``, ``/gps/quality``
    Latitude, longitude, altitude (WGS84 ellipsoidal height, REP-145) and the covariance:
    NavSatFix and ``foxglove.LocationFix`` both give it in ENU, row-major, m^2, with the same
    type codes (0 unknown, 1 approximated, 2 diagonal known, 3 known), so it is copied as it
    is; the processing takes the GNSS sigmas from its diagonal. ``status.status`` -1
    (NO_FIX) gives ``fix_type`` 0 (the processing drops such fixes), 0-2 (fix, SBAS, GBAS)
    3D (3), or 2D (2) without an altitude; sigmas (``sigma_lat_m`` = north, ``sigma_lon_m``
    = east, ``sigma_alt_m`` = up) from the diagonal when the type is not 0.
``geometry_msgs/msg/TwistWithCovarianceStamped`` -> ``/gps/velocity``
    ``twist.linear`` in ENU (x east, y north, z up: what GNSS drivers such as
    ``nmea_navsat_driver`` and ``ublox`` publish), to NED; the horizontal sigma from the
    covariance's x and y variances. Each fix gets the velocity nearest in time within 50 ms
    (as the processing pairs them), NaN when none.
``nmea_msgs/msg/Sentence`` -> ``/gps/fix``, ``/gps/velocity``, ``/gps/quality``
    The receiver's own NMEA sentences as ``nmea_navsat_driver`` (``nmea_topic_driver``) and
    other serial GNSS drivers record them: read by the NMEA reader
    (:mod:`pipeline.formats.nmea`) exactly as a log file, so the fix quality (RTK fixed,
    float, DGPS, ...), HDOP, GST and RMC/VTG velocity give the sigmas as for a file
    (:func:`pipeline.formats.ingest.sigma_from_quality`). The fixes are timed by their own
    UTC time (the date from RMC, else from the messages' stamps); the offset
    ``header.stamp - fix time`` (the bag's clock against GNSS time plus the serial latency)
    is reported. Used when the bag has no NavSatFix topic, or when chosen with ``gps_topic``.
``nav_msgs/msg/Odometry`` -> ``/gps/velocity`` (only when chosen with ``velocity_topic``)
    ``twist.linear`` is in ``child_frame_id``: rotated by the pose orientation into the
    parent frame ``header.frame_id``, taken as ENU. Not chosen by type alone: the usual
    ``/odom`` is wheel odometry, whose parent frame is not aligned with east and north.

Topics are found by message type. With several topics of a type the caller chooses
(``imu_topic`` / ``gps_topic`` / ``velocity_topic``); a missing or ambiguous topic is one
error line listing what the bag holds (topic, type, message count).

Time: the samples' ``header.stamp`` (the sensor's time of the measurement) is used (an IMU
driver that stamps on reception leaves the stamps jittering: the instants are then taken
from their lower envelope, :func:`pipeline.formats.sampling.sample_clock`); the log
time is when the recorder received the message and includes the transport's latency. The
offset ``log_time - header.stamp`` (median, min, max per topic) is reported. A topic whose
stamps are all zero (never set) uses its log times, and the report says so. Messages out of
stamp order are sorted by stamp (stable) and counted in the report; repeated stamps are
kept and counted (the processing uses the first sample of a time). Nothing is dropped.

A truncated or damaged file is read up to the damage (every complete chunk); the report
lists each problem with its byte offset as a repair.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from pipeline.errors import ConfigError, InputFormatError, MissingChannelError, RecordingError
from pipeline.ros2.cdr import CdrError, decode, stamp_ns

IMU_TYPE = "sensor_msgs/msg/Imu"
FIX_TYPE = "sensor_msgs/msg/NavSatFix"
TWIST_TYPE = "geometry_msgs/msg/TwistWithCovarianceStamped"
ODOM_TYPE = "nav_msgs/msg/Odometry"
NMEA_TYPE = "nmea_msgs/msg/Sentence"
READ_TYPES = (IMU_TYPE, FIX_TYPE, TWIST_TYPE, ODOM_TYPE, NMEA_TYPE)
VEL_MATCH_NS = 50_000_000
"""A velocity belongs to the fix nearest in time within 50 ms (``pipeline.processing.process`` pairs
``/gps/velocity`` with ``/gps/fix`` the same way)."""

_MAGIC = b"\x89MCAP0\r\n"

# the fields kept of each type once a chunk is decoded (the rest is dropped at once)
_KEEP = {
    IMU_TYPE: ("angular_velocity", "linear_acceleration", "angular_velocity_covariance",
               "linear_acceleration_covariance", "orientation_covariance"),
    FIX_TYPE: ("status.status", "status.service", "latitude", "longitude", "altitude",
               "position_covariance", "position_covariance_type"),
    TWIST_TYPE: ("twist.twist.linear", "twist.covariance"),
    ODOM_TYPE: ("pose.pose.orientation", "twist.twist.linear", "twist.covariance"),
    NMEA_TYPE: ("sentence",),
}
_STRINGS = ("sentence",)  # string fields kept as text (each message's own)


_STAMP = ("header.stamp.sec", "header.stamp.nanosec")
_SUMMARIZED = ("angular_velocity_covariance", "linear_acceleration_covariance", "orientation_covariance")


# ---------------------------------------------------------------------------------- files
def _relative_file_paths(text: str) -> list[str]:
    """``relative_file_paths`` of a rosbag2 ``metadata.yaml`` (a YAML list of names)."""
    m = re.search(r"^(\s*)relative_file_paths:\s*\n((?:\1\s*-\s*.*\n?)+)", text, re.M)
    if not m:
        return []
    return [ln.split("-", 1)[1].strip().strip("'\"") for ln in m.group(2).splitlines() if ln.strip()]


def bag_files(path) -> list[Path]:
    """The MCAP files of a bag: the file itself, or a folder's files in the order its
    ``metadata.yaml`` lists them (``*.mcap`` sorted by name when it lists none).

    Raises
    ------
    InputFormatError
        No such file, a folder without ``metadata.yaml``, a listed file missing, or storage
        other than MCAP (e.g. sqlite3 ``.db3``: ``ros2 bag convert`` turns it into MCAP).
    """
    p = Path(path)
    if p.is_dir():
        meta = p / "metadata.yaml"
        if not meta.is_file():
            raise InputFormatError("not a rosbag2 folder (no metadata.yaml)", path=p)
        try:
            text = meta.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise InputFormatError(f"cannot read metadata.yaml: {e}", path=meta) from None
        names = _relative_file_paths(text) or sorted(x.name for x in p.glob("*.mcap"))
        if not names:
            raise InputFormatError("the bag lists no storage files", path=meta)
        files = [p / n for n in names]
        for f in files:
            if f.suffix != ".mcap":
                raise InputFormatError(f"storage {f.suffix or f.name} is not MCAP (convert the bag with "
                                       "'ros2 bag convert' to storage_id mcap)", path=f)
            if not f.is_file():
                raise InputFormatError("file listed in metadata.yaml is missing", path=f)
        return files
    if not p.is_file():
        raise InputFormatError("no such file or bag folder", path=p)
    return [p]


def mcap_profile(path) -> str | None:
    """The profile of an MCAP file's header record, or None (not MCAP, unreadable, or not a
    regular file: a FIFO with no writer would block the open, and the caller's own check,
    :func:`pipeline.paths.regular_input`, then says what it is)."""
    try:
        if not Path(path).is_file():
            return None
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return None
    if not head.startswith(_MAGIC) or len(head) < 22 or head[8] != 0x01:
        return None
    n = int.from_bytes(head[17:21], "little")
    return head[21:21 + n].decode("utf-8", errors="replace")


def is_ros2_bag(path) -> bool:
    """A rosbag2 folder (``metadata.yaml``) or an MCAP file with the ``ros2`` profile."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return mcap_profile(p) == "ros2"


# ---------------------------------------------------------------------------------- reading
@dataclass
class TopicInfo:
    topic: str
    msgtype: str
    encoding: str
    count: int = 0

    def label(self) -> str:
        return f"{self.topic} ({self.msgtype}, {self.count})"


@dataclass
class _Decoded:
    log_ns: list = field(default_factory=list)
    stamp_ns: list = field(default_factory=list)
    cols: dict = field(default_factory=dict)
    frame_ids: dict = field(default_factory=dict)  # frame id -> message count
    child_frame_ids: dict = field(default_factory=dict)
    summaries: dict = field(default_factory=dict)  # name -> [(distinct rows, counts)] per batch

    def add(self, msgtype: str, log_ns: np.ndarray, c: dict) -> None:
        self.log_ns.append(np.asarray(log_ns, np.int64).copy())
        self.stamp_ns.append(stamp_ns(c))
        for k in _KEEP[msgtype]:
            v = np.asarray(c[k])
            if k in _STRINGS:
                strings = c[k]
                self.cols.setdefault(k, []).append(np.array([strings.values[i] for i in strings.codes], dtype=object))
                continue
            if k in _SUMMARIZED:
                # a driver's covariance rarely changes: its distinct rows and their counts
                rows, counts = np.unique(v, axis=0, return_counts=True)
                self.summaries.setdefault(k, []).append((rows, counts))
            else:
                self.cols.setdefault(k, []).append(v.copy())
        for key, store in (("header.frame_id", self.frame_ids), ("child_frame_id", self.child_frame_ids)):
            s = c.get(key)
            if s is not None:
                cnt = np.bincount(s.codes, minlength=len(s.values))
                for v, k in zip(s.values, cnt.tolist()):
                    store[v] = store.get(v, 0) + k

    def arrays(self) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        cat = {k: np.concatenate(v) for k, v in self.cols.items()}
        return np.concatenate(self.log_ns), np.concatenate(self.stamp_ns), cat

    def distinct(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(distinct rows (K, m), message counts (K,)) of a summarized field."""
        parts = self.summaries.get(name, [])
        if not parts:
            return np.zeros((0, 9)), np.zeros(0, np.int64)
        rows = np.concatenate([r for r, _ in parts])
        counts = np.concatenate([c for _, c in parts])
        u, inv = np.unique(rows, axis=0, return_inverse=True)
        return u, np.bincount(inv.reshape(-1), weights=counts, minlength=u.shape[0]).astype(np.int64)


@dataclass
class BagContents:
    """What one pass over a bag found."""

    path: Path
    files: list[Path]
    topics: dict[str, TopicInfo]
    decoded: dict[str, _Decoded]
    repairs: list[str]
    metadata_records: list

    def holds(self) -> str:
        """One line: every topic with its type and message count."""
        if not self.topics:
            return "the bag holds no topics"
        return "the bag holds: " + ", ".join(t.label() for t in self.topics.values())

    def of_type(self, msgtype: str) -> list[str]:
        return [t.topic for t in self.topics.values() if t.msgtype == msgtype]


def scan_bag(path, *, want: Sequence[str] | None = None) -> BagContents:
    """One pass over every file of a bag: each topic's type and count, and the messages of
    every CDR topic of a type in :data:`READ_TYPES` decoded (only the topics ``want`` when
    given).

    Raises
    ------
    InputFormatError
        Not a bag (see :func:`bag_files`), or a file that is not MCAP.
    CdrError
        A message of a decoded topic is not its type's CDR (file, byte offset of the chunk,
        topic and message number).
    """
    from pipeline.mcap.reader import open_batches

    files = bag_files(path)
    topics: dict[str, TopicInfo] = {}
    decoded: dict[str, _Decoded] = {}
    repairs: list[str] = []
    metadata: list = []
    for f in files:
        stream = open_batches(f, salvage=True)
        try:
            for batch in stream:
                for cid, msgs in batch.messages.items():
                    ch = stream.channels.get(cid)
                    if ch is None or not len(msgs):
                        continue
                    sch = stream.schemas.get(ch.schema_id)
                    msgtype = sch.name if sch is not None else "(no schema)"
                    info = topics.get(ch.topic)
                    if info is None:
                        info = topics[ch.topic] = TopicInfo(ch.topic, msgtype, ch.message_encoding)
                    first = info.count
                    info.count += len(msgs)
                    if (msgtype not in READ_TYPES or ch.message_encoding != "cdr"
                            or (want is not None and ch.topic not in want)):
                        continue
                    try:
                        c = decode(msgtype, msgs.data, msgs.offsets, path=f, topic=ch.topic, first_index=first,
                                   fields=_KEEP[msgtype] + _STAMP)
                    except CdrError as e:
                        raise CdrError(e.message, path=f, offset=batch.offset, topic=ch.topic) from None
                    decoded.setdefault(ch.topic, _Decoded()).add(msgtype, msgs.log_time, c)
        except RecordingError as e:
            if "not an MCAP file" in e.message or e.offset in (None, 0):
                raise InputFormatError(f"not a rosbag2 MCAP file: {e.message}", path=f) from None
            raise
        for ch in stream.channels.values():  # channels without messages
            if ch.topic not in topics:
                sch = stream.schemas.get(ch.schema_id)
                topics[ch.topic] = TopicInfo(ch.topic, sch.name if sch else "(no schema)", ch.message_encoding)
        rep = stream.report
        for off, why in rep.problems:
            repairs.append(f"{f.name}: {why} at byte {off}; every complete chunk before it was read")
        metadata.extend(stream.metadata_records)
    return BagContents(Path(path), files, topics, decoded, repairs, metadata)


def choose_topic(bag: BagContents, msgtype: str, given: str | None, option: str, *, required: bool = True
                 ) -> str | None:
    """The topic of ``msgtype`` to use: ``given`` (checked), or the only one of that type.

    Raises
    ------
    MissingChannelError
        ``given`` is absent or of another type, none of the type (when ``required``), or
        several and none given; the message lists what the bag holds.
    """
    if given is not None:
        info = bag.topics.get(given)
        if info is None:
            raise MissingChannelError(f"{option} {given}: no such topic; {bag.holds()}", path=bag.path)
        if info.msgtype != msgtype and not (option == "--velocity-topic" and info.msgtype in (TWIST_TYPE, ODOM_TYPE)) \
                and not (option == "--gps-topic" and info.msgtype in (FIX_TYPE, NMEA_TYPE)):
            raise MissingChannelError(f"{option} {given} is {info.msgtype}, not {msgtype}; {bag.holds()}",
                                      path=bag.path, topic=given)
        if info.encoding != "cdr":
            raise MissingChannelError(f"{option} {given} is {info.encoding}-encoded, not CDR", path=bag.path,
                                      topic=given)
        return given
    cands = [t for t in bag.of_type(msgtype) if bag.topics[t].encoding == "cdr"]
    if not cands:
        if required:
            raise MissingChannelError(f"no {msgtype} topic; {bag.holds()}", path=bag.path)
        return None
    if len(cands) > 1:
        raise MissingChannelError(f"several {msgtype} topics ({', '.join(cands)}): choose one with {option}; "
                                  f"{bag.holds()}", path=bag.path)
    return cands[0]


# ---------------------------------------------------------------------------------- conversion
def _time_axis(log_ns: np.ndarray, stamp: np.ndarray, topic: str) -> tuple[np.ndarray, np.ndarray, dict, list[str]]:
    """(sample times, order that sorts them, time report, repairs) of one topic."""
    rep: dict = {"topic": topic, "messages": int(log_ns.size)}
    repairs: list[str] = []
    if stamp.size and not stamp.any():
        t = log_ns
        rep["time_source"] = "log_time (header.stamp never set)"
        repairs.append(f"{topic}: header.stamp is zero in every message; the log time is used")
    else:
        t = stamp
        rep["time_source"] = "header.stamp"
        off = (log_ns - stamp).astype(np.float64) * 1e-9
        rep["log_minus_stamp_s"] = {"median": float(np.median(off)), "min": float(off.min()),
                                    "max": float(off.max())} if off.size else {}
    dt = np.diff(t)
    late = int(np.count_nonzero(t[1:] < np.maximum.accumulate(t)[:-1])) if dt.size else 0
    order = np.argsort(t, kind="stable") if late else np.arange(t.size)
    ts = t[order]
    dup = int(np.count_nonzero(ts[1:] == ts[:-1])) if ts.size > 1 else 0
    rep["out_of_order"] = late
    rep["repeated_stamps"] = dup
    if late:
        repairs.append(f"{topic}: {late} messages out of {rep['time_source'].split()[0]} order, sorted "
                       "(none dropped)")
    if dup:
        repairs.append(f"{topic}: {dup} messages repeat the time of the one before (kept; the processing "
                       "uses the first of a time)")
    return ts, order, rep, repairs


def _periods_s(t_ns: np.ndarray) -> np.ndarray:
    """``dt_k = t_k - t_{k-1}`` in s (the first: the median period); int64 differences
    divided by 1e9, so whole periods such as 1/64 s come out exact."""
    d = np.diff(t_ns) / 1e9
    first = float(np.median(d)) if d.size else 0.0
    return np.r_[first, d]


def _covariance_report(rows: np.ndarray, counts: np.ndarray) -> tuple[dict, list[float] | None]:
    """A ROS covariance field from its distinct rows (K, 9) and their message counts (K,):
    set or not (all zeros = unknown, first element -1 = not provided), and the median of
    each element over the messages where it is set."""
    if not rows.shape[0]:
        return {"set": False}, None
    provided = rows[:, 0] != -1
    known = provided & np.any(rows != 0, axis=1)
    if not known.any():
        why = "not provided (-1)" if not provided.any() else "unknown (zeros)"
        return {"set": False, "state": why}, None
    r, w = rows[known], counts[known]
    med = np.empty(r.shape[1])
    for j in range(r.shape[1]):  # weighted median: the value at half the messages
        o = np.argsort(r[:, j], kind="stable")
        cw = np.cumsum(w[o])
        med[j] = r[o[np.searchsorted(cw, 0.5 * cw[-1])], j]
    return {"set": True, "messages": int(w.sum()), "constant": bool(r.shape[0] == 1),
            "median_diagonal": [float(med[0]), float(med[4]), float(med[8])]}, [float(x) for x in med]


def _quat_rotate(q_xyzw: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (N, 3) by unit quaternions (x, y, z, w) (N, 4): ``q v q*``."""
    u = q_xyzw[:, :3]
    w = q_xyzw[:, 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _velocity(bag: BagContents, topic: str, g_t: np.ndarray) -> tuple[dict, dict, list[str]]:
    """Velocity columns at the fix times ``g_t`` from a Twist or Odometry topic."""
    info = bag.topics[topic]
    log_ns, stamp, c = bag.decoded[topic].arrays()
    t, order, trep, repairs = _time_axis(log_ns, stamp, topic)
    v = np.asarray(c["twist.twist.linear"], np.float64)[order]
    cov = np.asarray(c["twist.covariance"], np.float64)[order]
    rep = {"topic": topic, "type": info.msgtype, **trep}
    if info.msgtype == ODOM_TYPE:
        q = np.asarray(c["pose.pose.orientation"], np.float64)[order]
        child = bag.decoded[topic].child_frame_ids
        parent = bag.decoded[topic].frame_ids
        same = set(child) <= {""} or set(child) == set(parent)
        if not same:
            nrm = np.linalg.norm(q, axis=1, keepdims=True)
            q = np.where(nrm > 0, q / np.where(nrm > 0, nrm, 1.0), np.array([0.0, 0.0, 0.0, 1.0]))
            v = _quat_rotate(q, v)
        rep["frame"] = ("twist in the parent frame" if same else
                        "twist rotated from child_frame_id into header.frame_id by the pose orientation")
    vel_ned = np.column_stack([v[:, 1], v[:, 0], -v[:, 2]])
    var_h = 0.5 * (cov[:, 0] + cov[:, 7])
    sig_h = np.where(var_h > 0, np.sqrt(np.abs(var_h)), np.nan)
    m = g_t.size
    out_v = np.full((m, 3), np.nan)
    out_s = np.full(m, np.nan)
    matched = 0
    if t.size and m:
        j = np.clip(np.searchsorted(t, g_t), 1, max(t.size - 1, 1))
        j0 = np.clip(j - 1, 0, t.size - 1)
        j1 = np.clip(j, 0, t.size - 1)
        near = np.where(np.abs(t[j0] - g_t) <= np.abs(t[j1] - g_t), j0, j1)
        ok = np.abs(t[near] - g_t) <= VEL_MATCH_NS
        out_v[ok] = vel_ned[near[ok]]
        out_s[ok] = sig_h[near[ok]]
        matched = int(ok.sum())
    rep["fixes_with_velocity"] = matched
    return {"vel_ned": out_v, "sigma_speed_m_s": out_s}, rep, repairs


@dataclass
class BagInput:
    """A bag's IMU and GNSS as the streams of :mod:`pipeline.formats.ingest`."""

    imu: object  # ImuStream
    gps: object  # GpsStream (with covariance_enu / covariance_type)
    report: dict
    sources: list[dict]
    imu_metadata: dict[str, str]
    gps_metadata: dict[str, str]
    bag: BagContents


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def load_bag(path, *, imu_topic: str | None = None, gps_topic: str | None = None,
             velocity_topic: str | None = None) -> BagInput:
    """Read a ROS 2 bag's IMU, NavSatFix and (optional) velocity topics (module docstring).

    Raises
    ------
    InputFormatError, MissingChannelError, CdrError
        One line each, naming the bag (and the topic / byte offset where it applies).
    """
    from pipeline.formats.ingest import GpsStream, ImuStream, _stream_report

    bag = scan_bag(path)
    it = choose_topic(bag, IMU_TYPE, imu_topic, "--imu-topic")
    gt = choose_topic(bag, FIX_TYPE, gps_topic, "--gps-topic", required=False)
    if gt is None:  # no NavSatFix: the receiver's own sentences
        gt = choose_topic(bag, NMEA_TYPE, None, "--gps-topic", required=False)
    if gt is None:
        raise MissingChannelError(f"no {FIX_TYPE} or {NMEA_TYPE} topic; {bag.holds()}", path=bag.path)
    nmea = bag.topics[gt].msgtype == NMEA_TYPE
    if velocity_topic is not None:
        vt = choose_topic(bag, TWIST_TYPE, velocity_topic, "--velocity-topic")
    else:
        vt = choose_topic(bag, TWIST_TYPE, None, "--velocity-topic", required=False)
    for t in (it, gt):
        if t not in bag.decoded:
            raise MissingChannelError("topic has no messages", path=bag.path, topic=t)
    repairs = list(bag.repairs)

    # IMU
    log_ns, stamp, c = bag.decoded[it].arrays()
    t_imu, order, imu_time, rep_imu = _time_axis(log_ns, stamp, it)
    repairs += rep_imu
    if not imu_time.get("repeated_stamps"):
        # a driver that stamps each sample on reception: the instants from the stamps'
        # lower envelope (pipeline.formats.sampling)
        from pipeline.formats.sampling import sample_clock

        t_clock, clock = sample_clock(t_imu)
        imu_time["sample_clock"] = clock
        if t_clock is not None:
            t_imu = t_clock
            repairs.append(f"{it}: the stamps jitter ({clock['step_spread']:.0%} of the period): the samples' instants "
                           f"from their lower envelope, reads late by {clock['latency_above_least_s']['median'] * 1e3:.1f} "
                           "ms (median) above the least")
    omega = np.asarray(c["angular_velocity"], np.float64)[order]
    acc = np.asarray(c["linear_acceleration"], np.float64)[order]
    dt = _periods_s(t_imu)
    n = t_imu.size
    imu = ImuStream(t_ns=t_imu, dtheta=omega * dt[:, None], dv=acc * dt[:, None], dt_s=dt,
                    counter=np.zeros(n, np.uint32), status=np.zeros(n, np.uint32))
    dec = bag.decoded[it]
    gyro_cov, gyro_cov_med = _covariance_report(*dec.distinct("angular_velocity_covariance"))
    acc_cov, acc_cov_med = _covariance_report(*dec.distinct("linear_acceleration_covariance"))
    frames = bag.decoded[it].frame_ids
    imu_frame = max(frames, key=frames.get) if frames else ""
    imu_md = {"frame_id": imu_frame or "imu", "ros2_topic": it, "ros2_type": IMU_TYPE,
              "integration": "rectangular: dtheta = angular_velocity * dt, dv = linear_acceleration * dt, "
                             "dt = time since the previous sample"}
    if gyro_cov_med is not None:
        imu_md["angular_velocity_covariance"] = json.dumps(gyro_cov_med)
    if acc_cov_med is not None:
        imu_md["linear_acceleration_covariance"] = json.dumps(acc_cov_med)
    orient, _ = dec.distinct("orientation_covariance")
    orientation_given = bool(orient.shape[0] and np.any(orient[:, 0] != -1))

    # GNSS
    log_ns, stamp, f = bag.decoded[gt].arrays()
    g_t, order, gps_time, rep_gps = _time_axis(log_ns, stamp, gt)
    repairs += rep_gps
    if nmea:
        if velocity_topic is not None:
            raise ConfigError(f"--velocity-topic: the GNSS topic {gt} is NMEA, whose RMC / VTG give the velocity")
        g, nmea_rep, gps_time = _nmea_gnss(bag, gt, g_t, np.asarray(f["sentence"], dtype=object)[order], gps_time)
        return _bag_input(bag, it, gt, None, imu, g, imu_md, frames, gyro_cov, acc_cov, orientation_given,
                          imu_time, gps_time, repairs, t_imu,
                          {"gps_nmea": nmea_rep}, [{"format": "ros2-nmea", "topic": gt, "fixes": int(g.t_ns.size),
                                                    "no_fix": int(nmea_rep.get("no_fix_epochs", 0))}])
    lat = np.asarray(f["latitude"], np.float64)[order]
    lon = np.asarray(f["longitude"], np.float64)[order]
    alt = np.asarray(f["altitude"], np.float64)[order]
    status = np.asarray(f["status.status"], np.int64)[order]
    cov = np.asarray(f["position_covariance"], np.float64)[order]
    ctype = np.asarray(f["position_covariance_type"], np.int64)[order]
    m = g_t.size
    known = ctype > 0
    with np.errstate(invalid="ignore"):
        diag = np.sqrt(np.where(cov[:, [0, 4, 8]] >= 0, cov[:, [0, 4, 8]], np.nan))  # E, N, U
    sig_enu = np.where(known[:, None], diag, np.nan)
    fix_type = np.where(status < 0, 0, np.where(np.isfinite(alt), 3, 2)).astype(np.uint32)
    vel = {"vel_ned": np.full((m, 3), np.nan), "sigma_speed_m_s": np.full(m, np.nan)}
    vel_rep = None
    if vt is not None:
        if vt not in bag.decoded:
            raise MissingChannelError("topic has no messages", path=bag.path, topic=vt)
        vel, vel_rep, rep_v = _velocity(bag, vt, g_t)
        repairs += rep_v
    v = vel["vel_ned"]
    speed = np.hypot(v[:, 0], v[:, 1])
    course = np.mod(np.degrees(np.arctan2(v[:, 1], v[:, 0])), 360.0)
    nan = np.full(m, np.nan)
    g = RosGpsStream(t_ns=g_t, lat_deg=lat, lon_deg=lon, height_m=alt, sigma_enu_m=sig_enu, vel_ned=v,
                     speed_m_s=speed, course_deg=course, sigma_speed_m_s=vel["sigma_speed_m_s"],
                     fix_type=fix_type, num_sv=np.zeros(m, np.uint32), hdop=nan, vdop=nan.copy(),
                     pdop=nan.copy(), sigma_llh_m=sig_enu[:, [1, 0, 2]],
                     covariance_enu=cov, covariance_type=ctype.astype(np.uint32))
    extra = {
        "gps_status": {str(k): int(v) for k, v in zip(*np.unique(status, return_counts=True))},
        "gps_service": {str(k): int(v) for k, v in
                        zip(*np.unique(np.asarray(f["status.service"], np.int64), return_counts=True))},
        "gps_covariance_types": {str(k): int(v) for k, v in zip(*np.unique(ctype, return_counts=True))},
    }
    if vel_rep:
        gps_time = dict(gps_time, velocity={k: vel_rep[k] for k in vel_rep if k not in ("type",)})
    return _bag_input(bag, it, gt, vt, imu, g, imu_md, frames, gyro_cov, acc_cov, orientation_given, imu_time,
                      gps_time, repairs, t_imu, extra,
                      [{"format": "ros2", "topic": gt, "fixes": int(m), "no_fix": int(np.count_nonzero(status < 0))}])


def _nmea_gnss(bag: BagContents, topic: str, stamps: np.ndarray, sentences: np.ndarray, gps_time: dict):
    """The GNSS stream of an ``nmea_msgs/msg/Sentence`` topic (module docstring): the
    sentences in stamp order through the NMEA reader, the date (when no RMC gives it) from
    the stamps. Returns ``(GpsStream, NMEA report, time report)``."""
    import datetime as _dt

    from pipeline.formats.ingest import _gps_from_nmea
    from pipeline.formats.nmea import parse_nmea

    text = "".join(str(x).strip() + "\r\n" for x in sentences if str(x).strip())
    date = None
    if stamps.size:
        date = _dt.datetime.fromtimestamp(int(stamps[0]) // 1_000_000_000, tz=_dt.timezone.utc).date()
    d = parse_nmea(text.encode("ascii", errors="replace"), path=f"{bag.path} topic {topic}", date=date)
    g = _gps_from_nmea(d)
    rep = d.report.to_dict()
    rep.pop("path", None)
    tr = dict(gps_time, time_source="the sentences' UTC time (GGA / RMC)", messages=int(stamps.size))
    if g.t_ns.size and stamps.size:
        # each fix against the stamp of the first message at or after its time
        j = np.clip(np.searchsorted(stamps, g.t_ns), 0, stamps.size - 1)
        off = (stamps[j] - g.t_ns).astype(np.float64) * 1e-9
        tr["stamp_minus_fix_time_s"] = {"median": float(np.median(off)), "min": float(off.min()),
                                        "max": float(off.max())}
    return g, rep, tr


def _bag_input(bag, it, gt, vt, imu, g, imu_md, frames, gyro_cov, acc_cov, orientation_given, imu_time, gps_time,
               repairs, t_imu, extra: dict, gps_entries: list) -> "BagInput":
    """The :class:`BagInput` of the chosen topics, its report and sources."""
    from pipeline.formats.ingest import _stream_report

    gframes = bag.decoded[gt].frame_ids
    gps_frame = max(gframes, key=gframes.get) if gframes else ""
    gps_md = {"frame_id": gps_frame or "gps", "ros2_topic": gt, "ros2_type": bag.topics[gt].msgtype}
    if vt is not None:
        gps_md["ros2_velocity_topic"] = vt
    unused = [t.label() for t in bag.topics.values() if t.topic not in (it, gt, vt)]
    velocity_candidates = [t for t in bag.of_type(ODOM_TYPE) if t != vt]
    ros = {
        "bag": str(bag.path),
        "files": [str(p) for p in bag.files],
        "topics": {t.topic: {"type": t.msgtype, "encoding": t.encoding, "messages": t.count}
                   for t in bag.topics.values()},
        "imu_topic": it, "gps_topic": gt, "velocity_topic": vt,
        "unused_topics": unused,
        "odometry_not_used": velocity_candidates if vt is None else [],
        "time": {"imu": imu_time, "gps": {k: v for k, v in gps_time.items() if k != "velocity"},
                 **({"velocity": gps_time["velocity"]} if "velocity" in gps_time else {})},
        "imu_frame_ids": frames,
        "imu_covariance": {"angular_velocity": gyro_cov, "linear_acceleration": acc_cov},
        "imu_orientation_given": orientation_given,
        **extra,
        "integration": imu_md["integration"],
        "repairs": repairs,
    }
    report = {
        "imu": {"format": "ros2", "topic": it, "stream": _stream_report(t_imu)},
        "gps": gps_entries,
        "gps_stream": _stream_report(g.t_ns),
        "ros2": ros,
    }
    files = [{"file": p.name, "path": str(p), "size_bytes": p.stat().st_size, "sha256": _file_sha256(p)}
             for p in bag.files]
    sources = [{"role": "imu", "format": "ros2", "topic": it, "bag": str(bag.path), "files": files},
               {"role": "gps", "format": "ros2", "topic": gt, "velocity_topic": vt}]
    return BagInput(imu, g, report, sources, imu_md, gps_md, bag)


def RosGpsStream(**kw):
    """A :class:`pipeline.formats.ingest.GpsStream` that also carries the full ENU covariance and its
    type as the bag gave them (``covariance_enu`` (N, 9), ``covariance_type`` (N,): written
    to ``/gps/fix`` as they are)."""
    from pipeline.formats.ingest import GpsStream

    cov, ctype = kw.pop("covariance_enu"), kw.pop("covariance_type")
    g = GpsStream(**kw)
    g.covariance_enu = cov
    g.covariance_type = ctype
    return g


def convert_bag(path, output, *, imu_topic: str | None = None, gps_topic: str | None = None,
                velocity_topic: str | None = None, imu_rotation_deg=None, lever_arm_m=None,
                copy_bag: bool = False, imu_clock: str = "auto", progress=None) -> dict:
    """Write a bag's IMU and GNSS as a recording (:func:`pipeline.formats.ingest.write_recording`).

    ``imu_clock`` ``auto``: an IMU topic stamped on another clock than the NavSatFix topic (a
    driver that stamps with the device's time since boot, or with GPS time against a
    receiver's UTC) is put on the GNSS clock by the turns both see
    (:func:`pipeline.formats.ingest.match_imu_clock`, report ``imu_clock``); topics that
    share the ROS clock already match and are left as stamped. ``keep``: the stamps as read.

    ``copy_bag`` also copies every message of the bag unchanged (its own topics, schemas,
    CDR bytes, log and publish times, sequence numbers, and its metadata records), as
    :func:`pipeline.processing.process.process_recording` does for a bag given to ``insgps process``.

    Returns the report (also stored as ``insgps.ingest_report``; ``report["ros2"]`` holds the
    topics, the chosen ones, the time offsets and the repairs).
    """
    from pipeline.formats.ingest import _parse_vector, _stream_report, match_imu_clock, write_recording
    from pipeline.mcap.reader import open_batches

    say = progress or (lambda s: None)
    rot = _parse_vector(imu_rotation_deg, "imu-rotation")
    lever = _parse_vector(lever_arm_m, "lever-arm")
    say("reading the bag")
    b = load_bag(path, imu_topic=imu_topic, gps_topic=gps_topic, velocity_topic=velocity_topic)
    from pipeline.paths import check_outputs

    # every file of the bag is an input (a bag folder's .mcap files, its metadata.yaml)
    check_outputs({f"the bag's {Path(f).name}": f for f in b.bag.files}, {"-o": output})
    if b.imu.t_ns.size == 0:
        raise MissingChannelError("no IMU samples", path=path, topic=b.report["imu"]["topic"])
    imu, clock = match_imu_clock(b.imu, b.gps, imu_clock, progress=say)
    report = {**b.report, "output": str(output)}
    if clock is not None:
        report["imu_clock"] = clock
        if clock.get("applied"):
            b.sources[0]["clock_shift_ns"] = int(clock["shift_ns"])
            report["imu"]["stream"] = _stream_report(imu.t_ns)
    say("writing MCAP")
    copy_from = [open_batches(f, salvage=True) for f in b.bag.files] if copy_bag else None
    extra = [(name, md) for name, md in b.bag.metadata_records] if copy_bag else []
    write_recording(output, imu, b.gps, report, b.sources, rot=rot, lever=lever,
                    start_time_source="ros2 header.stamp", imu_metadata=b.imu_metadata,
                    gps_metadata=b.gps_metadata, extra_metadata=extra, copy_from=copy_from)
    report["sources"] = b.sources
    return report
