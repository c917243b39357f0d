"""ROS 2 messages in CDR, whole channels at once with numpy (no ROS installation needed).

A rosbag2 MCAP file stores each message as CDR (OMG DDS-XTypes, "XCDR1" plain CDR as ROS 2's
rmw implementations write it): a 4-byte encapsulation header, ``00 01 00 00`` for
little-endian (``CDR_LE``) or ``00 00 00 00`` for big-endian (``CDR_BE``), then the fields in
definition order, nested messages flattened, each primitive aligned to its own size (float64
to 8, uint32 to 4, uint16 to 2) counted from the first byte *after* the encapsulation
header. A ``string`` is a uint32 length (NUL included) and that many bytes; a fixed array
``T[n]`` is n primitives with no length. So a message whose only variable part is a few
strings (``sensor_msgs/msg/Imu``: ``header.frame_id``) has a fixed layout once those lengths
are known.

:func:`decode` walks a message type's flattened field list once for all N messages of a
batch: a position array (N,) per field, advanced and aligned vectorized, string lengths
read where they stand; every numeric field is then one gather. Any byte position ``p`` of a
float64 is element ``(p & 7, p >> 3)`` of an (8, M) strided view of the buffer (row ``k``
reads the float64s starting at byte ``k``, ``k + 8``, ...), so messages at arbitrary offsets
of a decompressed chunk are read in place, without copying them out first. The same holds
for the other widths. Little- and big-endian messages may be mixed in one batch.

:func:`encode` writes a batch of messages of one type whose strings are the same for every
message (one frame id per channel): one layout, one (N, size) byte matrix, each field
assigned through a strided view.

The message definitions (``ros2msg`` text, dependencies after ``=====`` separator lines as
rosbag2 stores them in its MCAP schema records) of the types written here are
:data:`MSGDEFS`; ``insgps_msgs/msg/InsError`` is this project's own message.

Wire format reference: the OMG "Extensible and Dynamic Topic Types for DDS" specification,
section 7.4.3 (CDR, XCDR version 1), and the ROS 2 design article "ROS 2 serialization"
(the 4-byte encapsulation header and alignment counted after it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from pipeline.errors import RecordingError

# ---------------------------------------------------------------------------------- types
_SIZE = {"i1": 1, "u1": 1, "u2": 2, "i4": 4, "u4": 4, "f8": 8, "string": 4}
CDR_LE, CDR_BE = 0x01, 0x00


@dataclass(frozen=True)
class Field:
    """One primitive field (or fixed array of ``count``) of a flattened message."""

    name: str
    kind: str  # i1 u1 u2 i4 u4 f8 string
    count: int = 1


def _header(prefix: str = "header") -> list[Field]:
    return [Field(f"{prefix}.stamp.sec", "i4"), Field(f"{prefix}.stamp.nanosec", "u4"),
            Field(f"{prefix}.frame_id", "string")]


def _vec(name: str, n: int = 3) -> Field:
    return Field(name, "f8", n)


LAYOUTS: dict[str, tuple[Field, ...]] = {
    "sensor_msgs/msg/Imu": (
        *_header(), _vec("orientation", 4), _vec("orientation_covariance", 9), _vec("angular_velocity"),
        _vec("angular_velocity_covariance", 9), _vec("linear_acceleration"),
        _vec("linear_acceleration_covariance", 9)),
    "sensor_msgs/msg/NavSatFix": (
        *_header(), Field("status.status", "i1"), Field("status.service", "u2"), Field("latitude", "f8"),
        Field("longitude", "f8"), Field("altitude", "f8"), _vec("position_covariance", 9),
        Field("position_covariance_type", "u1")),
    "geometry_msgs/msg/TwistWithCovarianceStamped": (
        *_header(), _vec("twist.twist.linear"), _vec("twist.twist.angular"), _vec("twist.covariance", 36)),
    "nav_msgs/msg/Odometry": (
        *_header(), Field("child_frame_id", "string"), _vec("pose.pose.position"),
        _vec("pose.pose.orientation", 4), _vec("pose.covariance", 36), _vec("twist.twist.linear"),
        _vec("twist.twist.angular"), _vec("twist.covariance", 36)),
    "nmea_msgs/msg/Sentence": (*_header(), Field("sentence", "string")),
    "insgps_msgs/msg/InsError": (
        *_header(), Field("variant", "string"), _vec("position_error_ned"), _vec("velocity_error_ned"),
        _vec("tilt_error_ned"), _vec("gyro_bias"), _vec("accel_bias"), _vec("position_error_sigma_ned"),
        _vec("velocity_error_sigma_ned"), _vec("tilt_error_sigma_ned"), _vec("gyro_bias_sigma"),
        _vec("accel_bias_sigma"), Field("mode", "u1")),
}
"""Flattened field lists (definition order) of the message types this module reads and writes."""

_SEP = "=" * 80 + "\n"
_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_VECTOR3 = "float64 x\nfloat64 y\nfloat64 z\n"
_POINT = _VECTOR3
_QUAT = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"


def _deps(*items: tuple[str, str]) -> str:
    return "".join(f"{_SEP}MSG: {name}\n{text}" for name, text in items)


MSGDEFS: dict[str, str] = {
    "nav_msgs/msg/Odometry": (
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist\n"
        + _deps(("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME),
                ("geometry_msgs/PoseWithCovariance", "Pose pose\nfloat64[36] covariance\n"),
                ("geometry_msgs/Pose", "Point position\nQuaternion orientation\n"),
                ("geometry_msgs/Point", _POINT), ("geometry_msgs/Quaternion", _QUAT),
                ("geometry_msgs/TwistWithCovariance", "Twist twist\nfloat64[36] covariance\n"),
                ("geometry_msgs/Twist", "Vector3 linear\nVector3 angular\n"),
                ("geometry_msgs/Vector3", _VECTOR3))),
    "sensor_msgs/msg/NavSatFix": (
        "uint8 COVARIANCE_TYPE_UNKNOWN=0\nuint8 COVARIANCE_TYPE_APPROXIMATED=1\n"
        "uint8 COVARIANCE_TYPE_DIAGONAL_KNOWN=2\nuint8 COVARIANCE_TYPE_KNOWN=3\n"
        "std_msgs/Header header\nNavSatStatus status\nfloat64 latitude\nfloat64 longitude\n"
        "float64 altitude\nfloat64[9] position_covariance\nuint8 position_covariance_type\n"
        + _deps(("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME),
                ("sensor_msgs/NavSatStatus",
                 "int8 STATUS_NO_FIX=-1\nint8 STATUS_FIX=0\nint8 STATUS_SBAS_FIX=1\nint8 STATUS_GBAS_FIX=2\n"
                 "int8 status\nuint16 SERVICE_GPS=1\nuint16 SERVICE_GLONASS=2\nuint16 SERVICE_COMPASS=4\n"
                 "uint16 SERVICE_GALILEO=8\nuint16 service\n"))),
    "insgps_msgs/msg/InsError": (
        "# INS errors estimated by one insgps variant at a filter epoch (SI units).\n"
        "# NED axes of the local-level frame at the position; biases in IMU body axes\n"
        "# (forward-right-down). NaN where the variant does not estimate the quantity.\n"
        "std_msgs/Header header\nstring variant\n"
        "geometry_msgs/Vector3 position_error_ned\ngeometry_msgs/Vector3 velocity_error_ned\n"
        "geometry_msgs/Vector3 tilt_error_ned\ngeometry_msgs/Vector3 gyro_bias\n"
        "geometry_msgs/Vector3 accel_bias\ngeometry_msgs/Vector3 position_error_sigma_ned\n"
        "geometry_msgs/Vector3 velocity_error_sigma_ned\ngeometry_msgs/Vector3 tilt_error_sigma_ned\n"
        "geometry_msgs/Vector3 gyro_bias_sigma\ngeometry_msgs/Vector3 accel_bias_sigma\n"
        "uint8 MODE_INS_ONLY=0\nuint8 MODE_FEEDBACK=1\nuint8 MODE_FEEDFORWARD=2\nuint8 mode\n"
        + _deps(("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME),
                ("geometry_msgs/Vector3", _VECTOR3))),
}
"""ros2msg schema data of the message types :func:`encode` writes (as rosbag2 stores them)."""


class CdrError(RecordingError):
    """A message is not the CDR encoding of its type (truncated, bad header, wrong type)."""


@dataclass
class Strings:
    """A string field of N messages: ``values[codes[i]]`` is message i's string."""

    values: list[str]
    codes: np.ndarray

    def __getitem__(self, i: int) -> str:
        return self.values[int(self.codes[i])]

    def tolist(self) -> list[str]:
        return [self.values[c] for c in self.codes.tolist()]


# ---------------------------------------------------------------------------------- decode
class _Views:
    """Strided views of one byte buffer: element ``(p % s, p // s)`` of the view of width
    ``s`` is the value that starts at byte ``p``."""

    def __init__(self, data: np.ndarray) -> None:
        self.data = data
        self._v: dict[str, np.ndarray] = {}

    def get(self, dt: str) -> np.ndarray:
        v = self._v.get(dt)
        if v is None:
            s = np.dtype(dt).itemsize
            m = max((self.data.shape[0] - (s - 1)) // s, 0)
            v = self._v[dt] = np.ndarray((s, m), dtype=dt, buffer=self.data, offset=0, strides=(1, s))
        return v

    def read(self, p: np.ndarray, kind: str, big: np.ndarray | None, count: int = 1) -> np.ndarray:
        """The values of ``kind`` at byte positions ``p`` (N,): (N,), or (N, count) for
        ``count`` consecutive values from each position."""
        s = _SIZE[kind]
        if s == 1:
            out = self.data[p if count == 1 else p[:, None] + np.arange(count)]
            return out.view(np.int8) if kind == "i1" else out
        le = self.get("<" + kind)
        m = le.shape[1]
        row, col = p % s, p // s
        if count > 1:
            row, col = row[:, None], col[:, None] + np.arange(count)
        tail = col >= m  # the last few bytes: not in every row of the views
        any_tail = bool(tail.any())
        if any_tail:
            col = np.where(tail, 0, col)
        out = le[row, col]
        if big is not None:
            out[big] = self.get(">" + kind)[row[big], col[big]]
        if any_tail:
            k = np.nonzero(tail)
            pk = (p[:, None] + s * np.arange(count))[k] if count > 1 else p[k]
            raw = np.ascontiguousarray(self.data[pk[:, None] + np.arange(s)])
            val = raw.view("<" + kind).reshape(-1)
            if big is not None:
                val = np.where(big[k[0]], raw.view(">" + kind).reshape(-1), val)
            out[k] = val
        return out


def _unique_strings(data: np.ndarray, start: np.ndarray, length: np.ndarray) -> Strings:
    """Strings of N messages (bytes ``data[start:start+length]``, a trailing NUL dropped)."""
    n = start.shape[0]
    if n == 0:
        return Strings([], np.zeros(0, np.int64))
    # messages of a channel almost always share one frame id: compare against the first
    l0 = int(length[0])
    first = data[int(start[0]):int(start[0]) + l0]
    same = length == l0
    if same.all() and l0 <= 256:
        if l0 == 0:
            same_all = True
        else:
            rows = data[start[:, None] + np.arange(l0)]
            same_all = bool((rows == first).all())
        if same_all:
            return Strings([_text(first)], np.zeros(n, np.int64))
    table: dict[bytes, int] = {}
    codes = np.empty(n, np.int64)
    raw = data.tobytes() if n > 64 else None
    for i, (a, ln) in enumerate(zip(start.tolist(), length.tolist())):
        b = raw[a:a + ln] if raw is not None else data[a:a + ln].tobytes()
        codes[i] = table.setdefault(b, len(table))
    return Strings([_text(np.frombuffer(b, np.uint8)) for b in table], codes)


def _text(b: np.ndarray) -> str:
    raw = bytes(b)
    if raw.endswith(b"\x00"):
        raw = raw[:-1]
    return raw.decode("utf-8", errors="replace")


def decode(msgtype: str, data, offsets, *, path=None, topic: str | None = None,
           first_index: int = 0, fields: Sequence[str] | None = None) -> dict:
    """Decode N CDR messages of ``msgtype`` (a key of :data:`LAYOUTS`) at once.

    Parameters
    ----------
    data : uint8 array or bytes
        Buffer holding the messages (e.g. a decompressed chunk).
    offsets : int64 (N+1,)
        Message ``i`` is ``data[offsets[i]:offsets[i+1]]`` (ascending, not necessarily
        contiguous: gaps between messages are ignored only if ``offsets`` says so; use
        :func:`decode_spans` for explicit starts and lengths).
    path, topic, first_index
        For error messages (message numbers count from ``first_index``).
    fields : names, optional
        Only these numeric fields are gathered (all are still checked; strings and
        ``big_endian`` are always returned).

    Returns
    -------
    dict
        ``name -> array``: (N,) for scalars, (N, count) for arrays (float64 little-endian
        native, integers as their CDR type), :class:`Strings` for strings; ``"big_endian"``
        (N,) bool.

    Raises
    ------
    CdrError
        Naming the topic and the first message that does not fit the type (too short, an
        unknown encapsulation, a string running past the end, bytes left over beyond the
        alignment padding).
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    return decode_spans(msgtype, data, offsets[:-1], np.diff(offsets), path=path, topic=topic,
                        first_index=first_index, fields=fields)


def decode_spans(msgtype: str, data, starts, lengths, *, path=None, topic: str | None = None,
                 first_index: int = 0, fields: Sequence[str] | None = None) -> dict:
    """:func:`decode` for messages at ``starts`` (N,) of ``lengths`` (N,) bytes."""
    fields_wanted = None if fields is None else set(fields)
    fields = LAYOUTS[msgtype]
    buf = data if isinstance(data, np.ndarray) else np.frombuffer(data, np.uint8)
    buf = buf.reshape(-1).view(np.uint8)
    if not buf.flags.c_contiguous:
        buf = np.ascontiguousarray(buf)
    starts = np.asarray(starts, dtype=np.int64)
    lengths = np.asarray(lengths, dtype=np.int64)
    n = starts.shape[0]

    def fail(i: int, why: str):
        raise CdrError(f"message {first_index + int(i)} is not a {msgtype} in CDR: {why}", path=path,
                       topic=topic)

    out: dict = {}
    if n == 0:
        for f in fields:
            if f.kind == "string":
                out[f.name] = Strings([], np.zeros(0, np.int64))
            else:
                dt = "<f8" if f.kind == "f8" else f.kind
                out[f.name] = np.zeros((0, f.count) if f.count > 1 else 0, dtype=np.dtype(dt).newbyteorder("="))
        out["big_endian"] = np.zeros(0, bool)
        return out
    short = np.flatnonzero(lengths < 4)
    if short.size:
        fail(short[0], f"{int(lengths[short[0]])} bytes, shorter than the CDR header")
    outside = np.flatnonzero((starts < 0) | (starts + lengths > buf.shape[0]))
    if outside.size:
        fail(outside[0], "runs past the end of the data")
    b0, b1 = buf[starts], buf[starts + 1]
    bad = np.flatnonzero((b0 != 0) | (b1 > 1))
    if bad.size:
        i = int(bad[0])
        fail(i, f"encapsulation {int(b0[i]):02x} {int(b1[i]):02x} (expected 00 01 CDR_LE or 00 00 CDR_BE)")
    big_mask = b1 == CDR_BE
    big = big_mask if big_mask.any() else None
    views = _Views(buf)
    base = starts + 4
    avail = lengths - 4
    pos = np.zeros(n, np.int64)  # relative to the byte after the encapsulation header
    for f in fields:
        a = _SIZE[f.kind] if f.kind != "string" else 4
        if a > 1:
            pos = (pos + (a - 1)) & ~np.int64(a - 1)
        if f.kind == "string":
            over = np.flatnonzero(pos + 4 > avail)
            if over.size:
                fail(over[0], f"ends inside {f.name}")
            ln = views.read(base + pos, "u4", big).astype(np.int64)
            over = np.flatnonzero(pos + 4 + ln > avail)
            if over.size:
                fail(over[0], f"{f.name} of {int(ln[over[0]])} bytes runs past the message end")
            s0 = base + pos + 4
            ln_text = ln.copy()
            if ln.size:
                nul = ln > 0
                ln_text[nul] -= (buf[(s0 + ln - 1)[nul]] == 0)  # the terminating NUL
            out[f.name] = _unique_strings(buf, s0, ln_text)
            pos = pos + 4 + ln
            continue
        size = _SIZE[f.kind] * f.count
        over = np.flatnonzero(pos + size > avail)
        if over.size:
            fail(over[0], f"ends inside {f.name}")
        if fields_wanted is None or f.name in fields_wanted:
            out[f.name] = views.read(base + pos, f.kind, big, f.count)
        pos = pos + size
    # what follows the last field can only be alignment padding (< 8 bytes)
    extra = np.flatnonzero(avail - pos >= 8)
    if extra.size:
        i = int(extra[0])
        fail(i, f"{int(avail[i] - pos[i])} bytes left after the last field (another type?)")
    out["big_endian"] = big_mask
    return out


def stamp_ns(cols: Mapping, prefix: str = "header") -> np.ndarray:
    """``header.stamp`` as int64 ns (sec * 1e9 + nanosec)."""
    return (np.asarray(cols[f"{prefix}.stamp.sec"], np.int64) * 1_000_000_000
            + np.asarray(cols[f"{prefix}.stamp.nanosec"], np.int64))


# ---------------------------------------------------------------------------------- encode
def _layout(fields: Sequence[Field], strings: Mapping[str, bytes]) -> tuple[dict[str, int], int]:
    """Byte offsets (after the encapsulation header) of every field and the body size, with
    the given string values (bytes, NUL included)."""
    pos = 0
    at: dict[str, int] = {}
    for f in fields:
        a = _SIZE[f.kind]
        pos = (pos + a - 1) & ~(a - 1)
        at[f.name] = pos
        if f.kind == "string":
            pos += 4 + len(strings[f.name])
        else:
            pos += _SIZE[f.kind] * f.count
    return at, pos


def encode(msgtype: str, n: int, columns: Mapping[str, object], *, big_endian: bool = False
           ) -> tuple[np.ndarray, np.ndarray]:
    """Encode ``n`` messages of ``msgtype`` to CDR, back to back.

    Parameters
    ----------
    columns : mapping
        Every field of :data:`LAYOUTS` ``[msgtype]`` by its flattened name: numbers as (n,)
        or (n, count) arrays (or scalars, broadcast), strings as one ``str`` for all
        messages. ``header.stamp.sec`` / ``nanosec`` may be given as ``header.stamp_ns``
        (int64 ns, split here).

    Returns
    -------
    (buffer uint8, offsets int64 (n+1,))
        Every message has the same length (a multiple of 4 bytes is not required by CDR;
        the body ends after its last field).
    """
    fields = LAYOUTS[msgtype]
    cols = dict(columns)
    for f in fields:
        if f.name.endswith(".stamp.sec"):
            pre = f.name[: -len(".stamp.sec")]
            if f"{pre}.stamp_ns" in cols:
                t = np.asarray(cols.pop(f"{pre}.stamp_ns"), np.int64)
                cols[f"{pre}.stamp.sec"] = t // 1_000_000_000
                cols[f"{pre}.stamp.nanosec"] = t % 1_000_000_000
    strings = {f.name: str(cols.get(f.name, "")).encode("utf-8") + b"\x00" for f in fields if f.kind == "string"}
    at, body = _layout(fields, strings)
    size = 4 + body
    mat = np.zeros((n, size), np.uint8)
    mat[:, 1] = CDR_BE if big_endian else CDR_LE
    order = ">" if big_endian else "<"
    for f in fields:
        off = 4 + at[f.name]
        if f.kind == "string":
            s = strings[f.name]
            ln = np.frombuffer(np.array(len(s), dtype=order + "u4").tobytes(), np.uint8)
            mat[:, off:off + 4] = ln
            mat[:, off + 4:off + 4 + len(s)] = np.frombuffer(s, np.uint8)
            continue
        if f.name not in cols:
            raise KeyError(f"{msgtype}: column {f.name!r} missing")
        step = _SIZE[f.kind]
        dt = np.dtype(f.kind if step == 1 else order + f.kind)
        view = np.ndarray((n, f.count), dtype=dt, buffer=mat, offset=off, strides=(size, step))
        v = np.asarray(cols[f.name])
        if v.ndim == 0:
            view[...] = v
        elif v.size == n * f.count:
            view[...] = v.reshape(n, f.count)
        elif v.size == f.count:
            view[...] = v.reshape(1, f.count)
        else:
            raise ValueError(f"{msgtype}: column {f.name!r} has shape {v.shape}, expected ({n}, {f.count})")
    return mat.reshape(-1), np.arange(n + 1, dtype=np.int64) * size
