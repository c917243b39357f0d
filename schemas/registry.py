"""Schema registry: the message class, MCAP schema bytes and field list of every channel.

Public API
----------
``get_schema(name) -> SchemaInfo``
    ``name`` is the full protobuf name (``"insgps.ImuIncrements"``, ``"foxglove.LocationFix"``).
``SCHEMA_NAMES``
    Every schema this registry knows.
``TOPIC_SCHEMAS``
    The project's standard topics and their schema names (``"/imu/raw" -> "insgps.ImuIncrements"``).
``TOPIC_METADATA``
    Channel metadata of standard topics (``/gps/fix`` altitude: ellipsoidal WGS84 height).
``message_class_from_fds(fds_bytes, name)``
    A message class for ``name`` built from arbitrary FileDescriptorSet bytes (the ``data`` of a
    schema record of any MCAP file), in a private descriptor pool.

Own messages (``insgps.*``) are built at run time from the committed FileDescriptorSet
``schemas/insgps.fds`` (compiled from ``schemas/insgps.proto`` by ``build_descriptors.py``)
with ``google.protobuf.descriptor_pool`` and ``message_factory.GetMessageClass``: no generated
code. Foxglove's well-known schemas come from ``foxglove-schemas-protobuf``; their MCAP schema
data is built as Foxglove's tooling does (the message's file preceded by its transitive
imports, depth first, each once), as specified by the MCAP well-known schema encoding
``protobuf`` (https://mcap.dev/spec/registry#protobuf). ``build_descriptors.py`` keeps
those files in the committed ``schemas/foxglove.fds``.

The schema data and the fields come from the committed sets read by
:mod:`schemas.descriptor_set`, without the protobuf runtime; ``SchemaInfo.message_class``
imports it and builds the class on first use. Writing and bulk-decoding a recording so never
imports ``google.protobuf``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from schemas.descriptor_set import FIXED_WIDTH_DTYPES, FieldSpec, file_set_for, fixed_layout, message_fields

if TYPE_CHECKING:  # the protobuf runtime is imported only where a message class is built
    from google.protobuf import descriptor_pb2
    from google.protobuf.descriptor import Descriptor, FileDescriptor

_FDS_PATH = Path(__file__).with_name("insgps.fds")
#: the files of :data:`FOXGLOVE_SCHEMAS` and their imports, taken from
#: ``foxglove-schemas-protobuf`` by ``build_descriptors.py`` (a test checks they match)
_FOXGLOVE_FDS_PATH = Path(__file__).with_name("foxglove.fds")

OWN_SCHEMAS = (
    "insgps.ImuIncrements",
    "insgps.GpsVelocity",
    "insgps.GpsQuality",
    "insgps.NavState",
    "insgps.InsError",
    "insgps.Kf1State",
    "insgps.Kf2State",
    "insgps.Innovation",
    "insgps.Mode",
)
FOXGLOVE_SCHEMAS = (
    "foxglove.LocationFix",
    "foxglove.Log",
    "foxglove.FrameTransform",
    "foxglove.PoseInFrame",
)
SCHEMA_NAMES = OWN_SCHEMAS + FOXGLOVE_SCHEMAS

TOPIC_SCHEMAS = {
    "/imu/raw": "insgps.ImuIncrements",
    "/gps/fix": "foxglove.LocationFix",
    "/gps/velocity": "insgps.GpsVelocity",
    "/gps/quality": "insgps.GpsQuality",
    "/nav/state": "insgps.NavState",
    "/nav/fix": "foxglove.LocationFix",
    "/nav/ins_error": "insgps.InsError",
    "/nav/kf1": "insgps.Kf1State",
    "/nav/kf2": "insgps.Kf2State",
    "/nav/innovations": "insgps.Innovation",
    "/nav/mode": "insgps.Mode",
    "/nav/events": "foxglove.Log",
}

_ALT = "ellipsoidal height above the WGS84 ellipsoid, metres (not MSL)"
# Channel metadata every writer of these topics records (McapBulkWriter.add_channel fills in
# keys the caller did not give).
TOPIC_METADATA = {
    "/gps/fix": {"altitude": _ALT, "position_covariance": "ENU, m^2, row-major 3x3"},
    "/nav/fix": {"altitude": _ALT, "position_covariance": "ENU, m^2, row-major 3x3"},
}

@dataclass(frozen=True)
class SchemaInfo:
    """Everything the writer and the readers need about one schema.

    Attributes
    ----------
    name : str
        Full protobuf message name, also the MCAP schema name.
    encoding : str
        MCAP schema encoding, ``"protobuf"``.
    message_class : type
        The protobuf message class (built on first use).
    schema_data : bytes
        Serialized ``FileDescriptorSet`` (file + transitive imports): the MCAP schema data.
    fields : tuple of FieldSpec
        Top-level fields in field-number order.
    """

    name: str
    encoding: str
    schema_data: bytes
    fields: tuple[FieldSpec, ...]

    @functools.cached_property
    def message_class(self) -> type:
        """The protobuf message class, built on first use (the protobuf runtime is imported
        then): ``foxglove-schemas-protobuf``'s class, or one built from ``insgps.fds``."""
        if self.name in OWN_SCHEMAS:
            from google.protobuf import message_factory

            return message_factory.GetMessageClass(_own_pool().FindMessageTypeByName(self.name))
        return _foxglove_class(self.name)

    @property
    def descriptor(self) -> Descriptor:
        return self.message_class.DESCRIPTOR

    @property
    def fixed_layout(self) -> bool:
        """True when every field is a non-repeated fixed-width scalar (bulk-codec capable)."""
        return fixed_layout(self.fields)

    @property
    def dtype(self) -> np.dtype:
        """Structured numpy dtype of the decoded columns (fixed-layout schemas only)."""
        if not self.fixed_layout:
            raise TypeError(f"{self.name} has no fixed layout")
        return np.dtype([(f.name, f.dtype) for f in self.fields])


def field_specs(descriptor: Descriptor) -> tuple[FieldSpec, ...]:
    """The top-level fields of ``descriptor`` in field-number order."""
    out = []
    for fd in sorted(descriptor.fields, key=lambda f: f.number):
        repeated = bool(fd.is_repeated)
        out.append(FieldSpec(fd.name, fd.number, fd.type, repeated, FIXED_WIDTH_DTYPES.get(fd.type)))
    return tuple(out)


def file_descriptor_set(file: FileDescriptor) -> descriptor_pb2.FileDescriptorSet:
    """``file`` and its transitive imports as a FileDescriptorSet, imports first, each once."""
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(f: FileDescriptor) -> None:
        for dep in f.dependencies:
            if dep.name not in seen:
                seen.add(dep.name)
                add(dep)
        f.CopyToProto(fds.file.add())

    seen.add(file.name)
    add(file)
    return fds


@functools.cache
def _own_pool():
    """A descriptor pool holding ``insgps.fds``."""
    from google.protobuf import descriptor_pb2, descriptor_pool

    fds = descriptor_pb2.FileDescriptorSet.FromString(_committed_set(_FDS_PATH))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return pool


def _foxglove_class(name: str) -> type:
    short = name.split(".", 1)[1]
    import importlib

    mod = importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2")
    return getattr(mod, short)


@functools.cache
def _committed_set(path: Path) -> bytes:
    """The bytes of a committed FileDescriptorSet, read once per process."""
    return path.read_bytes()


@functools.cache
def get_schema(name: str) -> SchemaInfo:
    """Schema information for a full protobuf message name.

    Raises
    ------
    KeyError
        If ``name`` is not one of :data:`SCHEMA_NAMES`.
    """
    if name in OWN_SCHEMAS:
        data = _committed_set(_FDS_PATH)
    elif name in FOXGLOVE_SCHEMAS:
        data = file_set_for(_committed_set(_FOXGLOVE_FDS_PATH), name)
    else:
        raise KeyError(f"unknown schema {name!r}; known: {', '.join(SCHEMA_NAMES)}")
    return SchemaInfo(name, "protobuf", data, message_fields(data, name))


def foxglove_schema_data(name: str) -> bytes:
    """The MCAP schema data of Foxglove schema ``name`` built from the installed
    ``foxglove-schemas-protobuf`` (its file and transitive imports), with the protobuf
    runtime: what ``build_descriptors.py`` keeps in ``foxglove.fds``."""
    return file_descriptor_set(_foxglove_class(name).DESCRIPTOR.file).SerializeToString()


def message_class_from_fds(fds_bytes: bytes, name: str) -> type:
    """Build the class of message ``name`` from FileDescriptorSet bytes in a private pool.

    Files are added dependencies first whatever their order in the set. Raises ``KeyError``
    if ``name`` is not defined in the set, ``TypeError``/``google.protobuf`` errors if the set
    is malformed.
    """
    return _class_from_fds_cached(bytes(fds_bytes), name)


@functools.lru_cache(maxsize=256)
def _class_from_fds_cached(fds_bytes: bytes, name: str) -> type:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(fds_bytes)
    by_name = {f.name: f for f in fds.file}
    pool = descriptor_pool.DescriptorPool()
    added: set[str] = set()

    def add(fname: str) -> None:
        if fname in added or fname not in by_name:
            return
        added.add(fname)
        for dep in by_name[fname].dependency:
            add(dep)
        pool.Add(by_name[fname])

    for fname in by_name:
        add(fname)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
