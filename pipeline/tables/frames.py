"""Recordings as polars DataFrames: one row per message, one column per field.

Public API
----------
``read_frames(path, topics=None, start_ns=None, end_ns=None) -> dict[str, pl.DataFrame]``
    Every channel (or the given topics) of a recording.
``read_frame(path, topic, start_ns=None, end_ns=None) -> pl.DataFrame``
    One topic; :class:`~pipeline.errors.MissingChannelError` if the recording lacks it.
``iter_frames(path, topic, batch_rows=262_144, start_ns=None, end_ns=None)``
    The same frame in pieces of about ``batch_rows`` rows, read chunk by chunk (bounded memory
    on long files).
``frame_of(recording, topic_or_id) -> pl.DataFrame``
    A frame from a :class:`pipeline.mcap.recording.Recording` already in memory.
``messages_frame(schema, channel, messages) -> pl.DataFrame``
    A frame from the records and arrays of :mod:`pipeline.mcap.writer`.

Columns
-------
Every frame starts with ``t_ns`` (Int64, the MCAP log time in ns since the epoch) and
``time`` (``Datetime("ns", "UTC")``, the same instant). The time window is ``start_ns <= t_ns <
end_ns``.

- ``insgps.*`` messages: one column per field, named as in ``schemas/insgps.proto`` (units are
  in the names). Their ``t_ns`` field equals the log time by the schema contract (the writer
  sets it so) and is represented by the frame's ``t_ns`` column.
- ``foxglove.LocationFix``: ``latitude_deg``, ``longitude_deg``, ``altitude_m`` (as written by
  the producer; this project writes ellipsoidal WGS84 height, stated in the channel metadata),
  ``position_covariance_0_m2`` ... ``position_covariance_8_m2`` (row-major 3x3 ENU covariance,
  NaN where a message has fewer than 9 values), ``position_covariance_type`` (0 unknown,
  1 approximated, 2 diagonal known, 3 known), ``frame_id``, ``timestamp_ns`` (the message's
  own stamp).
- Other protobuf messages (``foxglove.Log``, ...): fields flattened with ``_`` between nested
  names; ``google.protobuf.Timestamp`` / ``Duration`` fields become Int64 ``<name>_ns``; enums
  their integer value; repeated fields list columns.
- JSON-encoded channels: the keys of the objects; other encodings: a ``data`` Binary column.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np
import polars as pl

from pipeline.errors import MissingChannelError, RecordingError
from pipeline.mcap.recording import ChannelMessages, Recording
from pipeline.mcap.reader import iter_batches, read_recording
from pipeline.mcap.records import ChannelRecord, SchemaRecord

LOCATION_FIX_COLUMNS = {
    "latitude": "latitude_deg",
    "longitude": "longitude_deg",
    "altitude": "altitude_m",
}


def _time_columns(log_time: np.ndarray) -> dict[str, pl.Series]:
    t = pl.Series("t_ns", np.ascontiguousarray(log_time, dtype=np.int64), dtype=pl.Int64)
    return {"t_ns": t, "time": t.cast(pl.Datetime("ns", "UTC")).alias("time")}


def _flatten_message(msg, prefix: str, out: dict[str, Any]) -> None:
    from google.protobuf.descriptor import FieldDescriptor

    for fd in msg.DESCRIPTOR.fields:
        name = prefix + fd.name
        value = getattr(msg, fd.name)
        if fd.type == FieldDescriptor.TYPE_MESSAGE and not fd.is_repeated:
            full = fd.message_type.full_name
            if full in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
                out[name + "_ns"] = value.seconds * 1_000_000_000 + value.nanos
            else:
                _flatten_message(value, name + "_", out)
        elif fd.is_repeated:
            if fd.type == FieldDescriptor.TYPE_MESSAGE:
                items = []
                for v in value:
                    d: dict[str, Any] = {}
                    _flatten_message(v, "", d)
                    items.append(d)
                out[name] = items
            else:
                out[name] = list(value)
        else:
            out[name] = value


def _generic_protobuf(cls, messages: ChannelMessages) -> dict[str, Any]:
    from pipeline.mcap.protocodec import MessageCodec

    decoded = MessageCodec(cls).decode(messages.data, messages.offsets)
    rows = []
    for m in decoded:
        d: dict[str, Any] = {}
        _flatten_message(m, "", d)
        rows.append(d)
    if not rows:
        proto: dict[str, Any] = {}
        _flatten_message(cls(), "", proto)
        return {k: pl.Series(k, [], dtype=pl.Null) for k in proto}
    return {k: pl.Series(k, [r[k] for r in rows], strict=False) for k in rows[0]}


def messages_frame(schema: SchemaRecord | None, channel: ChannelRecord, messages: ChannelMessages) -> pl.DataFrame:
    """Decode one channel's messages into a DataFrame (columns in the module docstring).

    Raises
    ------
    RecordingError
        If the schema or a message cannot be decoded (topic named).
    """
    from pipeline.mcap.wire import CodecError
    from pipeline.mcap.fixedcodec import FixedCodec
    from pipeline.mcap.locationfix import LocationFixCodec
    from pipeline.mcap.protocodec import MessageCodec, codec_for_schema

    cols: dict[str, Any] = _time_columns(messages.log_time)
    try:
        if channel.message_encoding == "protobuf" and schema is not None and schema.encoding == "protobuf":
            codec = codec_for_schema(schema.name, schema.data)
            if isinstance(codec, FixedCodec):
                dec = codec.decode(messages.data, messages.offsets)
                for f in codec.fields:
                    if f != "t_ns":
                        cols[f] = dec[f]
            elif isinstance(codec, LocationFixCodec):
                dec = codec.decode(messages.data, messages.offsets)
                for k, v in LOCATION_FIX_COLUMNS.items():
                    cols[v] = dec[k]
                cov = dec["position_covariance"]
                for j in range(9):
                    cols[f"position_covariance_{j}_m2"] = np.ascontiguousarray(cov[:, j])
                cols["position_covariance_type"] = dec["position_covariance_type"]
                cols["frame_id"] = pl.Series("frame_id", dec["frame_id"], dtype=pl.Utf8)
                cols["timestamp_ns"] = dec["timestamp_ns"]
            elif isinstance(codec, MessageCodec):
                cols.update(_generic_protobuf(codec.message_class, messages))
        elif channel.message_encoding == "json":
            import json

            from pipeline.mcap.wire import buffer_to_messages

            rows = [json.loads(b) for b in buffer_to_messages(messages.data, messages.offsets)]
            if rows:
                keys = list(dict.fromkeys(k for r in rows for k in r))
                for k in keys:
                    cols[k] = pl.Series(k, [r.get(k) for r in rows], strict=False)
        else:
            from pipeline.mcap.wire import buffer_to_messages

            cols["data"] = pl.Series("data", buffer_to_messages(messages.data, messages.offsets), dtype=pl.Binary)
    except (CodecError, ValueError, KeyError, TypeError) as e:
        raise RecordingError(f"cannot decode messages: {e}", topic=channel.topic) from e
    return pl.DataFrame(cols)


def frame_of(recording: Recording, topic_or_id: str | int) -> pl.DataFrame:
    """The DataFrame of one channel of a recording read with :func:`pipeline.mcap.reader.read_recording`."""
    ch = recording.channel(topic_or_id)
    try:
        return messages_frame(recording.schemas.get(ch.schema_id), ch, recording.messages_by_channel.get(ch.id, ChannelMessages.empty()))
    except RecordingError as e:
        e.path = recording.path
        raise RecordingError(e.message, path=recording.path, topic=ch.topic) from e


def read_frames(
    path: str | Path,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> dict[str, pl.DataFrame]:
    """Read every channel (or ``topics``) of a recording as DataFrames keyed by topic.

    A requested topic that the recording lacks raises
    :class:`~pipeline.errors.MissingChannelError`. If two channels share a topic the first
    channel id wins.
    """
    topics = None if topics is None else list(topics)
    rec = read_recording(path, topics=topics, start_ns=start_ns, end_ns=end_ns)
    if topics is not None:
        have = set(rec.topics)
        for t in topics:
            if t not in have:
                raise MissingChannelError("no such channel in the recording", path=path, topic=t)
    out: dict[str, pl.DataFrame] = {}
    for ch in rec.channels.values():
        if topics is not None and ch.topic not in topics:
            continue
        if ch.topic not in out:
            out[ch.topic] = frame_of(rec, ch.id)
    return out


def read_frame(path: str | Path, topic: str, start_ns: int | None = None, end_ns: int | None = None) -> pl.DataFrame:
    """Read one topic of a recording as a DataFrame (see the module docstring)."""
    return read_frames(path, [topic], start_ns, end_ns)[topic]


def iter_frames(
    path: str | Path,
    topic: str,
    batch_rows: int = 262_144,
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> Iterator[pl.DataFrame]:
    """Yield the frame of ``topic`` in pieces of at least ``batch_rows`` rows (the last may be
    shorter), decoding chunk by chunk; concatenated they equal :func:`read_frame`.
    """
    pending: list[ChannelMessages] = []
    rows = 0
    channel = None
    schemas = None
    seen_any = False
    for batch in iter_batches(path, topics=[topic], start_ns=start_ns, end_ns=end_ns):
        if channel is None:
            for c in batch.channels.values():
                if c.topic == topic:
                    channel = c
                    schemas = batch.schemas
                    break
        for cid, m in batch.messages.items():
            if channel is not None and cid == channel.id:
                pending.append(m)
                rows += len(m)
        if rows >= batch_rows:
            seen_any = True
            yield messages_frame(schemas.get(channel.schema_id), channel, ChannelMessages.concat(pending))
            pending, rows = [], 0
    if channel is None:
        # the channel record may sit after the last chunk in unusual files: check via a full read
        rec = read_recording(path, topics=[topic], start_ns=start_ns, end_ns=end_ns)
        ch = rec.channel(topic)
        yield frame_of(rec, ch.id)
        return
    if pending or not seen_any:
        yield messages_frame(schemas.get(channel.schema_id), channel, ChannelMessages.concat(pending))


__all__ = ["read_frames", "read_frame", "iter_frames", "frame_of", "messages_frame"]
