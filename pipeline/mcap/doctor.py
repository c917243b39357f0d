"""Check a recording and salvage a damaged one.

``diagnose(path)`` scans an MCAP file record by record with CRC validation (chunk CRCs and
the data-section CRC) and reports what it holds and every problem with its byte offset:
truncation, bad CRCs, malformed records, a missing summary, messages out of time order.

``recover(path, out)`` writes a new, valid recording holding everything readable: every
complete chunk before the damage and every chunk after it whose CRC holds, with the same
schemas, channels, metadata and message bytes, log/publish times and sequence numbers. The
input is never modified; the output appears only when complete. The report says what was
lost: the damaged chunks (by offset and size) and the unreadable tail.

Memory stays bounded on long files: both stream chunk by chunk.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.errors import ConfigError, RecordingError


@dataclass
class ChannelHealth:
    topic: str
    schema: str
    messages: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    out_of_order: int = 0  # log time lower than the previous message of the channel
    duplicate_times: int = 0

    def to_dict(self) -> dict:
        return {
            "topic": self.topic,
            "schema": self.schema,
            "messages": self.messages,
            "first_ns": self.first_ns,
            "last_ns": self.last_ns,
            "out_of_order": self.out_of_order,
            "duplicate_times": self.duplicate_times,
        }


@dataclass
class Diagnosis:
    path: str
    size_bytes: int
    complete: bool
    has_summary: bool
    chunks: int
    chunks_skipped: int
    messages: int
    bytes_read: int
    problems: list[tuple[int, str]] = field(default_factory=list)
    channels: list[ChannelHealth] = field(default_factory=list)
    metadata: list[str] = field(default_factory=list)

    @property
    def bytes_unread(self) -> int:
        # a complete scan stops before the trailing magic
        return 0 if self.complete else max(0, self.size_bytes - self.bytes_read)

    @property
    def healthy(self) -> bool:
        return self.complete and not self.problems and not any(c.out_of_order for c in self.channels)

    def to_dict(self) -> dict:
        return {
            "path": self.path,
            "size_bytes": self.size_bytes,
            "healthy": self.healthy,
            "complete": self.complete,
            "has_summary": self.has_summary,
            "chunks": self.chunks,
            "chunks_skipped": self.chunks_skipped,
            "messages": self.messages,
            "bytes_read": self.bytes_read,
            "bytes_unread": self.bytes_unread,
            "problems": [{"offset": o, "problem": p} for o, p in self.problems],
            "channels": [c.to_dict() for c in self.channels],
            "metadata": self.metadata,
        }


def _scan(path: Path, on_batch=None):
    """Salvaging scan; calls ``on_batch(batch)`` per chunk; returns (scanner, health)."""
    from pipeline.mcap.scanner import _Scanner

    if not path.exists():
        raise RecordingError("no such file", path=path)
    sc = _Scanner(path, None, None, None, True, True)
    health: dict[int, ChannelHealth] = {}
    last: dict[int, int] = {}
    for batch in sc.batches():
        for cid, m in batch.messages.items():
            ch = batch.channels.get(cid)
            if cid not in health:
                schema = batch.schemas.get(ch.schema_id) if ch is not None else None
                health[cid] = ChannelHealth(ch.topic if ch else f"<channel {cid}>", schema.name if schema else "")
            h = health[cid]
            t = np.asarray(m.log_time, dtype=np.int64)
            if len(t) == 0:
                continue
            prev = np.concatenate([[last.get(cid, t[0])], t[:-1]])
            h.out_of_order += int(np.count_nonzero(t < prev))
            h.duplicate_times += int(np.count_nonzero(t[1:] == t[:-1])) + int(cid in last and t[0] == last[cid])
            h.messages += len(t)
            h.first_ns = int(t.min()) if h.first_ns is None else min(h.first_ns, int(t.min()))
            h.last_ns = int(t.max()) if h.last_ns is None else max(h.last_ns, int(t.max()))
            last[cid] = int(t[-1])
        if on_batch is not None:
            on_batch(batch)
    for cid, ch in sc.channels.items():
        if cid not in health:
            schema = sc.schemas.get(ch.schema_id)
            health[cid] = ChannelHealth(ch.topic, schema.name if schema else "")
    return sc, [health[c] for c in sorted(health)]


def diagnose(path: str | Path) -> Diagnosis:
    """Scan ``path`` with CRC validation and report its contents and problems."""
    from pipeline.paths import regular_input

    path = Path(path)
    if path.exists():
        regular_input(path, "recording")
    try:
        sc, channels = _scan(path)
    except RecordingError:
        raise
    except Exception as e:  # anything the scanner did not anticipate is still damage
        raise RecordingError(f"unreadable: {type(e).__name__}: {e}", path=path) from None
    r = sc.report
    return Diagnosis(
        path=str(path),
        size_bytes=path.stat().st_size,
        complete=r.complete,
        has_summary=r.has_summary,
        chunks=r.chunks,
        chunks_skipped=r.chunks_skipped,
        messages=r.messages,
        bytes_read=r.bytes_read,
        problems=list(r.problems),
        channels=channels,
        metadata=[name for name, _ in sc.metadata_records],
    )


@dataclass
class Recovery:
    diagnosis: Diagnosis
    output: str
    messages_written: int

    def to_dict(self) -> dict:
        d = self.diagnosis.to_dict()
        d["output"] = self.output
        d["messages_written"] = self.messages_written
        return d


def recover(path: str | Path, out: str | Path) -> Recovery:
    """Write everything readable of ``path`` to a new recording ``out`` (atomically)."""
    from pipeline.mcap.atomic import _output_error
    from pipeline.errors import InsgpsError
    from pipeline.mcap.writer import McapBulkWriter
    from pipeline.paths import check_outputs, regular_input

    path, out = Path(path), Path(out)
    try:
        check_outputs({"the input": path}, {"the output": out})
    except ConfigError:
        raise RecordingError("the output must differ from the damaged input (inputs are never modified)",
                             path=out) from None
    if path.exists():
        regular_input(path, "recording")
    written = 0
    with McapBulkWriter(out) as w:
        id_map: dict[int, int] = {}

        def on_batch(batch):
            try:
                _copy(batch)
            except OSError as e:  # a write failed: the output's fault, not the input's
                raise _output_error(e, out) from None

        def _copy(batch):
            nonlocal written
            for cid, m in batch.messages.items():
                if cid not in batch.channels:
                    continue  # no channel record: cannot be written meaningfully
                if cid not in id_map:
                    ch = batch.channels[cid]
                    id_map[cid] = w.copy_channel_record(batch.schemas.get(ch.schema_id), ch)
                w.copy_messages(id_map[cid], m)
                written += len(m)
            w.flush()

        try:
            sc, channels = _scan(path, on_batch)
        except InsgpsError:
            raise
        except Exception as e:
            raise RecordingError(f"unreadable: {type(e).__name__}: {e}", path=path) from None
        for cid, ch in sc.channels.items():  # channels with no surviving message keep their record
            if cid not in id_map:
                id_map[cid] = w.copy_channel_record(sc.schemas.get(ch.schema_id), ch)
        for name, md in sc.metadata_records:
            w.add_metadata(name, md)
        recovered_from = {"source": path.name, "problems": str(len(sc.report.problems))}
        w.add_metadata("insgps.recovered_from", recovered_from)
    r = sc.report
    diag = Diagnosis(str(path), path.stat().st_size, r.complete, r.has_summary, r.chunks, r.chunks_skipped,
                     r.messages, r.bytes_read, list(r.problems), channels, [n for n, _ in sc.metadata_records])
    return Recovery(diag, str(out), written)


def format_diagnosis(d: Diagnosis) -> str:
    """The diagnosis as text; names and topics from the file with control characters
    escaped (:func:`pipeline.errors.printable`)."""
    from pipeline.errors import printable

    lines = [
        f"{printable(d.path)}: {'healthy' if d.healthy else 'DAMAGED'} ({d.size_bytes} bytes, {d.chunks} chunks, "
        f"{d.messages} messages, summary {'present' if d.has_summary else 'missing'})"
    ]
    for c in d.channels:
        span = ""
        if c.first_ns is not None:
            span = f", {(c.last_ns - c.first_ns) * 1e-9:.1f} s"
        extra = f", {c.out_of_order} out of order" if c.out_of_order else ""
        lines.append(f"  {printable(c.topic):32s} {printable(c.schema):24s} {c.messages:9d} msgs{span}{extra}")
    if d.chunks_skipped:
        lines.append(f"  chunks skipped (bad CRC or malformed): {d.chunks_skipped}")
    if d.bytes_unread:
        lines.append(f"  bytes not readable: {d.bytes_unread} (from offset {d.bytes_read})")
    for off, p in d.problems:
        lines.append(f"  problem at byte {off}: {printable(p)}")
    return "\n".join(lines)
