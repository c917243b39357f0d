"""Compile ``schemas/*.proto`` into FileDescriptorSets (``schemas/<name>.fds``).

The compiled sets are committed: at run time :mod:`schemas.registry` builds the message
classes from them with ``google.protobuf.descriptor_pool`` and ``message_factory``, so no
generated ``_pb2.py`` code is needed and a protobuf runtime upgrade cannot break us. The same
bytes are the MCAP schema ``data`` of each channel (MCAP well-known schema encoding
``protobuf``: a ``google.protobuf.FileDescriptorSet`` holding the file and its imports).

``foxglove.fds`` holds the files of the Foxglove schemas the project writes, taken from
``foxglove-schemas-protobuf``, so that writing them needs no protobuf runtime.

Run after editing a ``.proto`` or upgrading ``foxglove-schemas-protobuf``::

    uv run python schemas/build_descriptors.py

``grpcio-tools`` (a development dependency) provides ``protoc``; the test suite rebuilds the
sets and checks the committed ``.fds`` files match.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

SCHEMA_DIR = Path(__file__).resolve().parent


def compile_proto(proto: Path) -> bytes:
    """Compile one ``.proto`` file (relative to :data:`SCHEMA_DIR`) into FileDescriptorSet bytes.

    Uses ``protoc --include_imports --descriptor_set_out`` (no source info, so the output
    depends only on the ``.proto`` content).
    """
    import importlib.resources

    from grpc_tools import protoc

    proto = Path(proto).resolve()
    well_known = importlib.resources.files("grpc_tools") / "_proto"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.fds"
        rc = protoc.main(
            [
                "protoc",
                f"--proto_path={proto.parent}",
                f"--proto_path={well_known}",
                "--include_imports",
                f"--descriptor_set_out={out}",
                str(proto),
            ]
        )
        if rc != 0:
            raise RuntimeError(f"protoc failed on {proto} (exit {rc})")
        return out.read_bytes()


def proto_files() -> list[Path]:
    """Every ``.proto`` file of this project, sorted by name."""
    return sorted(SCHEMA_DIR.glob("*.proto"))


FOXGLOVE_FDS = SCHEMA_DIR / "foxglove.fds"


def foxglove_file_set() -> bytes:
    """One FileDescriptorSet holding the file of every schema of
    :data:`schemas.registry.FOXGLOVE_SCHEMAS` and their imports, each once, in the order of
    those schemas' own sets, from the installed ``foxglove-schemas-protobuf`` (the
    registry takes each schema's data out of it: :func:`schemas.descriptor_set.file_set_for`)."""
    from schemas.descriptor_set import file_set, parse_file_descriptor_set
    from schemas.registry import FOXGLOVE_SCHEMAS, foxglove_schema_data

    entries, seen = [], set()
    for name in FOXGLOVE_SCHEMAS:
        for f in parse_file_descriptor_set(foxglove_schema_data(name)):
            if f.name not in seen:
                seen.add(f.name)
                entries.append(f)
    return file_set(entries)


def main() -> int:
    for proto in proto_files():
        target = proto.with_suffix(".fds")
        data = compile_proto(proto)
        target.write_bytes(data)
        sys.stdout.write(f"{target.name}: {len(data)} bytes\n")
    data = foxglove_file_set()
    FOXGLOVE_FDS.write_bytes(data)
    sys.stdout.write(f"{FOXGLOVE_FDS.name}: {len(data)} bytes\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
