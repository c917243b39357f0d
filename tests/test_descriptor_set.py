"""Schemas read without the protobuf runtime (:mod:`schemas.descriptor_set`), checked against
the runtime itself: the fields of every message, Foxglove's schema data, ``foxglove.Log``
messages encoded by hand, and a whole run that never imports ``google.protobuf``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool

from pipeline.mcap.fixedcodec import FixedCodec
from pipeline.mcap.locationfix import LocationFixCodec
from pipeline.mcap.protocodec import MessageCodec, codec_for, codec_for_schema, encode_log
from schemas import build_descriptors
from schemas.descriptor_set import (
    file_set_for,
    message_fields,
    parse_file_descriptor_set,
)
from schemas.registry import (
    FOXGLOVE_SCHEMAS,
    SCHEMA_NAMES,
    field_specs,
    file_descriptor_set,
    foxglove_schema_data,
    get_schema,
)

ROOT = Path(__file__).resolve().parents[1]


def test_committed_foxglove_fds_matches_the_installed_package():
    committed = build_descriptors.FOXGLOVE_FDS.read_bytes()
    assert committed == build_descriptors.foxglove_file_set(), (
        "foxglove-schemas-protobuf changed: run `uv run python schemas/build_descriptors.py`")


@pytest.mark.parametrize("name", SCHEMA_NAMES)
def test_fields_read_from_the_bytes_equal_the_runtime_descriptor(name):
    s = get_schema(name)
    assert s.fields == field_specs(s.message_class.DESCRIPTOR)
    assert message_fields(s.schema_data, name) == s.fields


@pytest.mark.parametrize("name", FOXGLOVE_SCHEMAS)
def test_foxglove_schema_data_equals_the_runtime_build(name):
    assert get_schema(name).schema_data == foxglove_schema_data(name)


def _odd_file_set() -> bytes:
    """A set the project's schemas do not exercise: no package, nested and repeated
    fields, a oneof, proto3 optional, an enum, an import."""
    dep = descriptor_pb2.FileDescriptorProto(name="dep.proto", package="d", syntax="proto3")
    dep.message_type.add(name="Inner").field.add(name="x", number=1, type=1, label=1)
    f = descriptor_pb2.FileDescriptorProto(name="top.proto", syntax="proto3", dependency=["dep.proto"])
    f.enum_type.add(name="Color").value.add(name="RED", number=0)
    m = f.message_type.add(name="Outer")
    m.field.add(name="big", number=300, type=descriptor_pb2.FieldDescriptorProto.TYPE_SFIXED64, label=1)
    m.field.add(name="a", number=2, type=descriptor_pb2.FieldDescriptorProto.TYPE_FLOAT, label=1)
    m.field.add(name="rep", number=3, type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE, label=3)
    m.field.add(name="inner", number=4, type=descriptor_pb2.FieldDescriptorProto.TYPE_MESSAGE, label=1,
                type_name=".d.Inner")
    m.field.add(name="color", number=5, type=descriptor_pb2.FieldDescriptorProto.TYPE_ENUM, label=1,
                type_name=".Color")
    m.oneof_decl.add(name="choice")
    m.field.add(name="s", number=6, type=descriptor_pb2.FieldDescriptorProto.TYPE_STRING, label=1, oneof_index=0)
    m.oneof_decl.add(name="_opt")
    m.field.add(name="opt", number=7, type=descriptor_pb2.FieldDescriptorProto.TYPE_FIXED32, label=1,
                oneof_index=1, proto3_optional=True)
    n = m.nested_type.add(name="Deep")
    n.field.add(name="u", number=1, type=descriptor_pb2.FieldDescriptorProto.TYPE_UINT32, label=1)
    n.nested_type.add(name="Deeper").field.add(name="v", number=1, type=1, label=1)
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.extend([f, dep])  # the import after the file that needs it
    return fds.SerializeToString()


@pytest.mark.parametrize("name", ["Outer", "Outer.Deep", "Outer.Deep.Deeper", "d.Inner"])
def test_fields_of_unusual_messages_equal_the_runtime(name):
    data = _odd_file_set()
    pool = descriptor_pool.DescriptorPool()
    files = descriptor_pb2.FileDescriptorSet.FromString(data).file
    pool.Add(files[1])
    pool.Add(files[0])
    expected = field_specs(pool.FindMessageTypeByName(name))
    assert message_fields(data, name) == expected
    if name == "Outer":
        assert [f.name for f in expected] == ["a", "rep", "inner", "color", "s", "opt", "big"]
        assert [f.repeated for f in expected][:2] == [False, True]


def test_file_set_for_puts_imports_first_as_the_runtime_does():
    data = _odd_file_set()
    pool = descriptor_pool.DescriptorPool()
    files = descriptor_pb2.FileDescriptorSet.FromString(data).file
    pool.Add(files[1])
    pool.Add(files[0])
    expected = file_descriptor_set(pool.FindMessageTypeByName("Outer").file).SerializeToString()
    assert file_set_for(data, "Outer") == expected
    assert [f.name for f in parse_file_descriptor_set(file_set_for(data, "d.Inner"))] == ["dep.proto"]


def test_bad_sets_raise():
    data = _odd_file_set()
    with pytest.raises(KeyError):
        message_fields(data, "Nope")
    with pytest.raises(ValueError):
        message_fields(data[:-3], "Outer")  # truncated inside a length-delimited field
    with pytest.raises(ValueError):
        message_fields(b"\x0a\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff\x01", "Outer")  # an 11-byte varint
    with pytest.raises(ValueError):
        message_fields(b"\x0b", "Outer")  # wire type 3 (groups)
    only_top = descriptor_pb2.FileDescriptorSet()
    only_top.file.append(descriptor_pb2.FileDescriptorSet.FromString(data).file[0])
    with pytest.raises(KeyError, match="dep.proto"):
        file_set_for(only_top.SerializeToString(), "Outer")


@pytest.mark.parametrize("t_ns,level,message,name", [
    (0, 0, "", ""),
    (1_767_225_600_123_456_789, 2, "GPS outage: feed-forward", "combined/outage_start"),
    (999_999_999, 3, "höhe 12 m ± 3 — ok", "a" * 200),  # UTF-8, a name longer than 127 bytes
    (5_000_000_000, 4, "x" * 20000, ""),  # a three-byte length
    (-1_500_000_000, 1, "before the epoch", "n"),  # negative seconds: a ten-byte varint
])
def test_encode_log_equals_the_runtime(t_ns, level, message, name):
    Log = get_schema("foxglove.Log").message_class
    m = Log()
    m.timestamp.seconds, m.timestamp.nanos = divmod(t_ns, 1_000_000_000)
    m.level = level
    m.message = message
    m.name = name
    assert encode_log(t_ns, level, message, name) == m.SerializeToString()


def test_codecs_from_the_bytes_behave_as_from_the_runtime():
    nav = get_schema("insgps.NavState")
    a = FixedCodec(nav.message_class.DESCRIPTOR, nav.message_class)
    b = codec_for_schema(nav.name, nav.schema_data)
    assert isinstance(b, FixedCodec) and b.wire_dtype == a.wire_dtype and b.fields == a.fields
    rng = np.random.default_rng(3)
    n = 50
    cols = {f: (rng.integers(0, 4, n) if a.column_dtype[f].kind == "u" else
                rng.integers(-10**12, 10**12, n) if a.column_dtype[f].kind == "i" else rng.normal(size=n))
            for f in a.fields}
    buf_a, off_a = a.encode(cols)
    buf_b, off_b = b.encode(cols)
    assert np.array_equal(buf_a, buf_b) and np.array_equal(off_a, off_b)
    # a message written with zero fields omitted takes the fallback path (the class built then)
    m = nav.message_class(t_ns=7, lat_deg=0.5)
    odd = np.frombuffer(m.SerializeToString(), np.uint8)
    data = np.concatenate([buf_b[: off_b[1]], odd])
    dec = b.decode(data, np.array([0, off_b[1], off_b[1] + odd.size]))
    assert dec["t_ns"][1] == 7 and dec["lat_deg"][1] == 0.5 and dec["lon_deg"][1] == 0.0
    assert dec["t_ns"][0] == cols["t_ns"][0]
    assert isinstance(codec_for_schema("foxglove.LocationFix", get_schema("foxglove.LocationFix").schema_data),
                      LocationFixCodec)
    log = codec_for_schema("foxglove.Log", get_schema("foxglove.Log").schema_data)
    assert isinstance(log, MessageCodec) and log.name == "foxglove.Log"
    assert isinstance(codec_for("insgps.Mode"), FixedCodec)
    with pytest.raises(KeyError):
        codec_for_schema("insgps.Nope", nav.schema_data)


def test_schema_class_is_built_on_first_use_only():
    code = (
        "import sys\n"
        "from schemas.registry import SCHEMA_NAMES, get_schema\n"
        "infos = [get_schema(n) for n in SCHEMA_NAMES]\n"
        "before = 'google.protobuf' in sys.modules\n"
        "cls = get_schema('insgps.Mode').message_class\n"
        "print(before, 'google.protobuf' in sys.modules, cls.DESCRIPTOR.full_name)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT).stdout
    assert out.split() == ["False", "True", "insgps.Mode"]


def test_a_whole_run_never_imports_the_protobuf_runtime(tmp_path):
    """Writing a recording, processing it with every variant (events included) and reading
    the output's channels in bulk, in a fresh interpreter."""
    code = (
        "import json, sys\n"
        "from pipeline.batch.preload import write_warm_recording\n"
        "from pipeline.processing.process import process_recording\n"
        "from pipeline.mcap.reader import read_recording\n"
        "from pipeline.tables.frames import frame_of\n"
        f"rec = write_warm_recording({str(tmp_path / 'in.mcap')!r})\n"
        f"out = {str(tmp_path / 'out.nav.mcap')!r}\n"
        "process_recording(rec, out, variants='all', workers=2)\n"
        "r = read_recording(out)\n"
        "rows = {ch.topic: frame_of(r, ch.topic).height for ch in r.channels.values()\n"
        "        if not ch.topic.endswith('/events')}\n"
        "print(json.dumps({'protobuf': 'google.protobuf' in sys.modules, 'rows': rows}))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["rows"]["/nav/smoother/state"] > 0 and res["rows"]["/gps/fix"] > 0
    assert res["protobuf"] is False
    # the events, written by hand, read back through the runtime
    from pipeline.tables.frames import read_frames

    ev = read_frames(tmp_path / "out.nav.mcap", topics=["/nav/combined/events"])["/nav/combined/events"]
    assert ev.height > 0 and ev["name"].str.starts_with("combined/").all()

