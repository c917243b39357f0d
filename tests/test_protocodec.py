"""Bulk protobuf codecs against the protobuf runtime (the independent oracle)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.Log_pb2 import Log

from pipeline.mcap.wire import CodecError, messages_to_buffer
from pipeline.mcap.fixedcodec import FixedCodec
from pipeline.mcap.locationfix import LocationFixCodec
from pipeline.mcap.protocodec import MessageCodec, codec_for
from schemas.registry import OWN_SCHEMAS, get_schema

SPECIAL_F64 = np.array([np.nan, np.inf, -np.inf, -0.0, 0.0, np.finfo(float).max, -np.finfo(float).max,
                        np.finfo(float).tiny, 5e-324, -5e-324, 1.0, -1e-300])


def _bits(x: float) -> int:
    return struct.unpack("<Q", struct.pack("<d", x))[0]


def _random_columns(codec: FixedCodec, n: int, rng, special: bool) -> dict[str, np.ndarray]:
    cols = {}
    for name in codec.fields:
        dt = codec.column_dtype[name]
        if dt.kind == "f":
            v = rng.normal(size=n) * 10.0 ** rng.integers(-12, 12, n)
            if special:
                v[: len(SPECIAL_F64)] = SPECIAL_F64[: min(n, len(SPECIAL_F64))]
        elif dt == np.int64:
            v = rng.integers(np.iinfo(np.int64).min, np.iinfo(np.int64).max, n, dtype=np.int64, endpoint=True)
            if special:
                v[:4] = [np.iinfo(np.int64).min, np.iinfo(np.int64).max, 0, -1]
        else:
            v = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
            if special:
                v[:3] = [0, 2**32 - 1, 1]
        cols[name] = v
    return cols


def _assert_message_equals(msg, cols, i, fields):
    for f in fields:
        got, want = getattr(msg, f), cols[f][i]
        if isinstance(got, float):
            assert _bits(got) == _bits(float(want)), (f, got, want)
        else:
            assert got == int(want), (f, got, want)


@pytest.mark.parametrize("name", OWN_SCHEMAS)
def test_fixed_codec_bytes_parse_with_protobuf(name):
    s = get_schema(name)
    codec = FixedCodec(s.descriptor, s.message_class)
    rng = np.random.default_rng(7)
    n = 40
    cols = _random_columns(codec, n, rng, special=True)
    buf, off = codec.encode(cols)
    assert buf.dtype == np.uint8 and off.dtype == np.int64 and off.shape == (n + 1,)
    assert buf.shape == (n * codec.message_size,) and (np.diff(off) == codec.message_size).all()
    for i in range(n):
        m = s.message_class.FromString(buf[off[i] : off[i + 1]].tobytes())
        _assert_message_equals(m, cols, i, codec.fields)
    dec = codec.decode(buf, off)
    for f in codec.fields:
        assert dec[f].dtype == codec.column_dtype[f]
        assert dec[f].tobytes() == np.asarray(cols[f], dtype=codec.column_dtype[f]).tobytes()


@pytest.mark.parametrize("name", OWN_SCHEMAS)
def test_fixed_codec_equals_canonical_serialization_when_no_field_is_zero(name):
    s = get_schema(name)
    codec = FixedCodec(s.descriptor, s.message_class)
    cols = _random_columns(codec, 25, np.random.default_rng(3), special=False)
    for f in codec.fields:  # proto3 omits zero-valued fields; make every value non-zero
        v = cols[f]
        v[v == 0] = 1
    buf, off = codec.encode(cols)
    for i in range(25):
        m = s.message_class()
        for f in codec.fields:
            setattr(m, f, cols[f][i].item())
        assert m.SerializeToString() == buf[off[i] : off[i + 1]].tobytes()


def test_fixed_codec_falls_back_for_python_serialized_messages():
    s = get_schema("insgps.ImuIncrements")
    codec = FixedCodec(s.descriptor, s.message_class)
    cls = s.message_class
    msgs = [
        cls(t_ns=5, dt_s=0.015625),  # zero fields omitted: shorter
        cls(t_ns=-1, dtheta_x_rad=-0.0, counter=255, status=3),
        cls(),  # empty message
    ]
    full = codec.encode({f: (np.arange(1, 3) if f != "dt_s" else 0.5) for f in codec.fields})
    extra = [full[0][full[1][i] : full[1][i + 1]].tobytes() for i in range(2)]
    # a message with the fields in another order (valid protobuf, not our layout)
    reordered = cls(t_ns=7, status=9).SerializeToString()
    reordered = reordered[9:] + reordered[:9]
    raw = [m.SerializeToString() for m in msgs] + extra + [reordered]
    buf, off = messages_to_buffer(raw)
    dec = codec.decode(buf, off)
    assert dec["t_ns"].tolist() == [5, -1, 0, 1, 2, 7]
    assert dec["dt_s"].tolist() == [0.015625, 0.0, 0.0, 0.5, 0.5, 0.0]
    assert math.copysign(1.0, dec["dtheta_x_rad"][1]) == -1.0
    assert dec["counter"].tolist() == [0, 255, 0, 1, 2, 0]
    assert dec["status"].tolist() == [0, 3, 0, 1, 2, 9]


def test_fixed_codec_non_contiguous_offsets_and_garbage():
    s = get_schema("insgps.Mode")
    codec = FixedCodec(s.descriptor, s.message_class)
    buf, off = codec.encode({"t_ns": np.array([10, 20, 30]), "mode": np.array([0, 1, 2]), "gps_available": 1})
    size = codec.message_size
    # messages inside a larger buffer (offsets need not start at 0)
    pad = np.concatenate([np.full(7, 0xEE, np.uint8), buf, np.full(5, 0xEE, np.uint8)])
    dec = codec.decode(pad, off + 7)
    assert dec["t_ns"].tolist() == [10, 20, 30] and dec["mode"].tolist() == [0, 1, 2]
    assert dec["gps_available"].tolist() == [1, 1, 1]
    assert size == 3 * 1 + 8 + 4 + 4
    # a length-delimited field where a fixed one is expected: not our layout, not protobuf-valid
    with pytest.raises(CodecError):
        codec.decode(np.frombuffer(b"\x0a\x05ab", np.uint8), np.array([0, 4]))
    with pytest.raises(CodecError):
        codec.decode(buf, np.array([0, off[-1] + 1]))
    empty = codec.decode(np.zeros(0, np.uint8), np.zeros(1, np.int64))
    assert all(v.shape == (0,) for v in empty.values())


def test_fixed_codec_rejects_bad_columns():
    s = get_schema("insgps.Mode")
    codec = FixedCodec(s.descriptor)
    with pytest.raises(KeyError):
        codec.encode({"t_ns": np.arange(3), "mode": 0})
    with pytest.raises(KeyError):
        codec.encode({"t_ns": np.arange(3), "mode": 0, "gps_available": 0, "oops": 1})
    with pytest.raises(ValueError):
        codec.encode({"t_ns": np.arange(3), "mode": np.arange(4), "gps_available": 0})
    with pytest.raises(TypeError):
        FixedCodec(get_schema("foxglove.LocationFix").descriptor)
    buf, off = codec.encode({"t_ns": 4, "mode": 1, "gps_available": 0}, n=2)
    assert codec.decode(buf, off)["t_ns"].tolist() == [4, 4]


def _location_fix(cols, i):
    m = LocationFix(
        latitude=float(cols["latitude"][i]),
        longitude=float(cols["longitude"][i]),
        altitude=float(cols["altitude"][i]),
        position_covariance=[float(x) for x in cols["position_covariance"][i]],
        position_covariance_type=int(cols["position_covariance_type"][i]),
        frame_id=cols["frame_id"][i],
    )
    t = int(cols["timestamp_ns"][i])
    m.timestamp.seconds, m.timestamp.nanos = divmod(t, 10**9)
    return m


def _random_fixes(n, rng):
    t = rng.integers(-(2**62), 2**62, n)
    t[: n // 4] = t[: n // 4] // 10**9 * 10**9  # zero nanos
    t[0] = 0  # empty Timestamp (present, no fields)
    t[1] = 999_999_999  # zero seconds
    t[2] = -1
    cols = {
        "timestamp_ns": t,
        "latitude": rng.uniform(-90, 90, n),
        "longitude": rng.uniform(-180, 180, n),
        "altitude": rng.normal(0, 1000, n),
        "position_covariance": rng.normal(size=(n, 9)),
        "position_covariance_type": rng.integers(0, 4, n),
        "frame_id": [["", "gps", "antenne_é", "x" * 200][k] for k in rng.integers(0, 4, n)],
    }
    cols["latitude"][3] = 0.0
    cols["longitude"][3] = -0.0
    cols["altitude"][4:7] = [np.nan, np.inf, 0.0]
    cols["position_covariance"][5] = 0.0
    return cols


def test_location_fix_encoder_is_byte_identical_to_protobuf():
    rng = np.random.default_rng(11)
    n = 300
    cols = _random_fixes(n, rng)
    buf, off = LocationFixCodec().encode(cols)
    for i in range(n):
        assert buf[off[i] : off[i + 1]].tobytes() == _location_fix(cols, i).SerializeToString(), i


def test_location_fix_round_trip_and_single_frame_id():
    rng = np.random.default_rng(12)
    cols = _random_fixes(120, rng)
    codec = LocationFixCodec()
    dec = codec.decode(*codec.encode(cols))
    for k in ("timestamp_ns", "position_covariance_type"):
        assert (dec[k] == cols[k]).all()
    for k in ("latitude", "longitude", "altitude", "position_covariance"):
        assert dec[k].tobytes() == np.asarray(cols[k], float).tobytes()
    assert dec["frame_id"] == cols["frame_id"]
    one = dict(cols, frame_id="gps")
    one.pop("position_covariance")
    buf, off = codec.encode(one)
    m = LocationFix.FromString(buf[off[7] : off[8]].tobytes())
    assert m.frame_id == "gps" and len(m.position_covariance) == 0
    assert np.isnan(codec.decode(buf, off)["position_covariance"]).all()


def test_location_fix_decoder_reads_other_writers():
    msgs = [
        LocationFix(latitude=1.0, longitude=2.0, heading=3.0, position_covariance=[1.0, 2.0]),
        LocationFix(altitude=-5.0, frame_id="f"),
    ]
    msgs[0].color.r = 0.5
    msgs[0].timestamp.seconds = 1_700_000_000
    msgs[1].timestamp.nanos = 5
    msgs[1].metadata.add(key="k", value="v")
    dec = LocationFixCodec().decode(*messages_to_buffer([m.SerializeToString() for m in msgs]))
    assert dec["timestamp_ns"].tolist() == [1_700_000_000 * 10**9, 5]
    assert dec["latitude"].tolist() == [1.0, 0.0] and dec["altitude"].tolist() == [0.0, -5.0]
    assert dec["position_covariance"][0, :2].tolist() == [1.0, 2.0]
    assert np.isnan(dec["position_covariance"][0, 2:]).all()
    assert dec["frame_id"] == ["", "f"]
    with pytest.raises(CodecError):
        LocationFixCodec().decode(np.frombuffer(b"\x09\x00\x00", np.uint8), np.array([0, 3]))


def test_message_codec_and_codec_for():
    logs = [Log(message="hello", level=Log.INFO, name="n", line=3), Log(message="", level=Log.ERROR)]
    logs[0].timestamp.seconds = 12
    codec = codec_for("foxglove.Log")
    assert isinstance(codec, MessageCodec)
    back = codec.decode(*codec.encode(logs))
    assert [m.SerializeToString() for m in back] == [m.SerializeToString() for m in logs]
    with pytest.raises(TypeError):
        codec.encode([LocationFix()])
    assert isinstance(codec_for("foxglove.LocationFix"), LocationFixCodec)
    assert isinstance(codec_for("insgps.NavState"), FixedCodec)


def test_memcpy_from_address_gathers_from_separate_buffers():
    import numba as nb

    from pipeline.mcap.byteops import memcpy_from_address

    @nb.njit
    def gather(out, addr, lengths):
        p = 0
        for i in range(addr.shape[0]):
            memcpy_from_address(out, p, addr[i], lengths[i])
            p += lengths[i]

    rng = np.random.default_rng(3)
    bufs = [rng.integers(0, 256, int(k), dtype=np.uint8) for k in rng.integers(0, 50, 20)]
    starts = [int(rng.integers(0, len(b) + 1)) for b in bufs]
    addr = np.array([b.ctypes.data + s for b, s in zip(bufs, starts)], np.int64)
    lengths = np.array([len(b) - s for b, s in zip(bufs, starts)], np.int64)
    out = np.zeros(int(lengths.sum()), np.uint8)
    gather(out, addr, lengths)
    assert out.tobytes() == b"".join(b[s:].tobytes() for b, s in zip(bufs, starts))


@pytest.mark.parametrize("name", OWN_SCHEMAS)
def test_fixed_codec_strided_scalar_and_cast_columns(name):
    # columns as the writer gets them: strided views of a 2-D array, scalars broadcast to
    # every message, and values of another dtype (cast as numpy's astype); each message must
    # parse to exactly the cast values
    s = get_schema(name)
    codec = FixedCodec(s.descriptor, s.message_class)
    n = 33
    rng = np.random.default_rng(11)
    block = rng.normal(size=(n, 2 * len(codec.fields) + 1)) * 100.0
    cols, want = {}, {}
    for j, f in enumerate(codec.fields):
        dt = codec.column_dtype[f]
        if j % 3 == 0:  # a scalar of another type
            v = 7 if dt.kind == "f" else 3.0
            cols[f] = v
            want[f] = np.full(n, v).astype(dt)
        elif dt.kind == "f":  # a strided view (every other column of the block)
            cols[f] = block[:, 2 * j]
            want[f] = block[:, 2 * j].astype(dt)
        else:  # booleans or small integers for an integer field
            v = block[:, 2 * j] > 0 if j % 2 else np.abs(block[:, 2 * j]).astype(np.int16)
            cols[f] = v
            want[f] = np.asarray(v).astype(dt)
    buf, off = codec.encode(cols, n=n)
    assert buf.shape == (n * codec.message_size,)
    for i in range(n):
        m = s.message_class.FromString(buf[off[i] : off[i + 1]].tobytes())
        _assert_message_equals(m, want, i, codec.fields)
