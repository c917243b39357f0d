"""What a read of an MCAP recording gives: a channel's messages as arrays, the read report,
the batches of a stream, a chunk as stored, the whole recording.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:
    from pipeline.mcap.reader import ChunkCache
    from pipeline.mcap.records import ChannelRecord, SchemaRecord


@dataclass
class ChannelMessages:
    """The messages of one channel, as arrays.

    Attributes
    ----------
    log_time, publish_time : int64 (N,)
        Nanoseconds.
    sequence : int64 (N,)
    data : uint8 (sum of lengths,)
        Serialized messages back to back.
    offsets : int64 (N+1,)
        Message ``i`` is ``data[offsets[i]:offsets[i+1]]``.
    """

    log_time: np.ndarray
    publish_time: np.ndarray
    sequence: np.ndarray
    data: np.ndarray
    offsets: np.ndarray

    def __len__(self) -> int:
        return int(self.log_time.shape[0])

    def message(self, i: int) -> bytes:
        return self.data[self.offsets[i] : self.offsets[i + 1]].tobytes()

    def compact(self) -> "ChannelMessages":
        """A copy that holds only its own bytes (the messages of a batch are views into the
        whole decompressed chunk, which they would otherwise keep alive)."""
        a, b = int(self.offsets[0]), int(self.offsets[-1])
        return ChannelMessages(self.log_time.copy(), self.publish_time.copy(), self.sequence.copy(),
                               self.data[a:b].copy(), self.offsets - a)

    @staticmethod
    def empty() -> "ChannelMessages":
        z = np.zeros(0, dtype=np.int64)
        return ChannelMessages(z, z.copy(), z.copy(), np.zeros(0, np.uint8), np.zeros(1, np.int64))

    @staticmethod
    def concat(parts: Sequence["ChannelMessages"]) -> "ChannelMessages":
        parts = [p for p in parts if len(p)]
        if not parts:
            return ChannelMessages.empty()
        if len(parts) == 1:
            return parts[0]
        sizes = np.array([int(p.offsets[-1] - p.offsets[0]) for p in parts], dtype=np.int64)
        base = np.concatenate([[0], np.cumsum(sizes)])
        offsets = np.concatenate([p.offsets[:-1] - p.offsets[0] + b for p, b in zip(parts, base[:-1])] + [base[-1:]])
        return ChannelMessages(
            np.concatenate([p.log_time for p in parts]),
            np.concatenate([p.publish_time for p in parts]),
            np.concatenate([p.sequence for p in parts]),
            np.concatenate([p.data[p.offsets[0] : p.offsets[-1]] for p in parts]),
            offsets,
        )


@dataclass
class ReadReport:
    """What a read found: complete or not, and every problem with its byte offset."""

    complete: bool = True
    problems: list[tuple[int, str]] = field(default_factory=list)
    chunks: int = 0
    chunks_skipped: int = 0
    messages: int = 0
    has_summary: bool = False
    bytes_read: int = 0


@dataclass
class RecordBatch:
    """Messages of one chunk (or one block of unchunked messages), grouped by channel.

    ``schemas`` and ``channels`` are the records known when the batch was read (shared, growing
    dicts); ``offset`` is the file offset of the chunk.
    """

    offset: int
    schemas: dict[int, SchemaRecord]
    channels: dict[int, ChannelRecord]
    messages: dict[int, ChannelMessages]
    chunk: "RawChunk | None" = None


@dataclass(frozen=True)
class RawChunk:
    """A chunk record as it is in the file, for a verbatim copy (:meth:`McapBulkWriter.copy_chunk`).

    Given as ``RecordBatch.chunk`` by readers opened with ``raw_chunks=True``; it describes
    the whole chunk whatever the topic / time filter of the read (``batch.messages`` holds the
    filtered messages). Its CRC was checked when the chunk was read (unless the read had
    ``validate_crcs=False``, or the stored CRC is 0: none).

    Attributes
    ----------
    offset : int
        File offset of the Chunk record in the source.
    message_start_time, message_end_time : int
        The chunk header's log-time range, ns.
    uncompressed_size : int
        Bytes of the decompressed records.
    uncompressed_crc : int
        CRC-32 of the decompressed records as stored (0: none).
    compression : str
        ``"zstd"``, ``"lz4"`` or ``""``.
    data : bytes
        The compressed records, as in the file.
    channel, log_time, record_offset : int64 arrays (M,)
        Every message record of the chunk in chunk order: channel id, log time (ns) and
        offset of the record in the decompressed chunk (what its message indexes hold).
    messages_only : bool
        False when the chunk also holds other records (e.g. Schema / Channel records, as
        mcap's own Writer puts there), whose ids a copy could not keep consistent.
    """

    offset: int
    message_start_time: int
    message_end_time: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    data: bytes = field(repr=False)
    channel: np.ndarray = field(repr=False)
    log_time: np.ndarray = field(repr=False)
    record_offset: np.ndarray = field(repr=False)
    messages_only: bool = True

    def channel_ids(self) -> list[int]:
        """The ids of the channels the chunk's messages are on, ascending."""
        if self.channel.shape[0] == 0:
            return []
        return np.flatnonzero(np.bincount(self.channel)).tolist()


@dataclass
class Recording:
    """A whole recording in memory (see :func:`read_recording`).

    Attributes
    ----------
    path : str
    profile, library : str
    schemas : dict[int, SchemaRecord]
    channels : dict[int, ChannelRecord]
    metadata : dict[str, dict[str, str]]
        Metadata records by name (a later record of the same name wins; all are in
        ``metadata_records``).
    metadata_records : list of (name, dict)
    messages_by_channel : dict[int, ChannelMessages]
        Every channel id of ``channels`` (empty ChannelMessages when none were read).
    report : ReadReport
    """

    path: str
    profile: str
    library: str
    schemas: dict[int, SchemaRecord]
    channels: dict[int, ChannelRecord]
    metadata: dict[str, dict[str, str]]
    metadata_records: list[tuple[str, dict[str, str]]]
    messages_by_channel: dict[int, ChannelMessages]
    report: ReadReport
    #: decompressed chunks a first pass kept for the next (:class:`ChunkCache`), or None
    chunk_cache: "ChunkCache | None" = None

    @property
    def topics(self) -> list[str]:
        return [c.topic for c in self.channels.values()]

    def channel(self, topic_or_id: str | int) -> ChannelRecord:
        """The channel of a topic (first one if several) or id; ``MissingChannelError`` if absent."""
        from pipeline.errors import MissingChannelError

        if isinstance(topic_or_id, int):
            if topic_or_id in self.channels:
                return self.channels[topic_or_id]
        else:
            for c in self.channels.values():
                if c.topic == topic_or_id:
                    return c
        raise MissingChannelError("no such channel in the recording", path=self.path, topic=str(topic_or_id))

    def schema_of(self, topic_or_id: str | int) -> SchemaRecord | None:
        return self.schemas.get(self.channel(topic_or_id).schema_id)

    def messages(self, topic_or_id: str | int) -> ChannelMessages:
        return self.messages_by_channel.get(self.channel(topic_or_id).id, ChannelMessages.empty())


__all__ = [
    "Recording",
    "RecordBatch",
    "RawChunk",
    "ChannelMessages",
    "ReadReport",
]
