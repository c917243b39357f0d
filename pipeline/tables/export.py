"""Recordings to Parquet: ``insgps export run.nav.mcap --parquet DIR``.

One zstd-compressed Parquet file per topic, with exactly the columns of
:func:`pipeline.tables.frames.read_frames` (``t_ns`` Int64, ``time`` Datetime("ns", "UTC"), then the
message fields).

Layouts
-------
flat (default)
    ``DIR/<name>.parquet`` where ``<name>`` is the topic without its leading ``/`` and with
    ``/`` replaced by ``__``: ``/nav/combined/state`` -> ``nav__combined__state.parquet``,
    ``/imu/raw`` -> ``imu__raw.parquet``. Characters other than letters, digits, ``_``,
    ``-`` and ``.`` become ``_``.
hive (``hive=True``)
    ``DIR/<name>/run=<recording stem>/part-0.parquet``: export many recordings into the same
    ``DIR`` and scan a topic of the whole fleet lazily, with a ``run`` column, e.g.
    ``pl.scan_parquet("DIR/nav__combined__state/**/*.parquet", hive_partitioning=True)``.

Beside the data, ``DIR/manifest.json`` (flat) or ``DIR/_manifests/<stem>.json`` (hive) lists
topic -> file and row count. The input is only read.

All or nothing: every file is first written into a temporary folder inside ``DIR``
(``DIR/.<stem>.<host>.p<pid>...export.tmp``, see :mod:`pipeline.mcap.atomic`), then renamed into
place, the manifest last; a failure (a full disk) leaves ``DIR`` as it was. Names built from
the recording (topics, its stem) go through :func:`pipeline.paths.safe_component`: a topic
``/..`` cannot write outside ``DIR``.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable

from pipeline.errors import ConfigError

_UNSAFE = re.compile(r"[^A-Za-z0-9_.\-]")


def topic_file_stem(topic: str) -> str:
    """File-name stem of a topic: ``/nav/x/state`` -> ``nav__x__state``; always one path
    component that is not ``.`` or ``..`` (:func:`pipeline.paths.safe_component`)."""
    from pipeline.paths import safe_component

    name = "__".join(p for p in topic.split("/") if p)
    name = _UNSAFE.sub("_", name)
    return safe_component(name) if name else "_root"


def recording_stem(path: str | Path) -> str:
    """``run.nav.mcap`` -> ``run``, ``run.mcap`` -> ``run``."""
    name = Path(path).name
    for suf in (".nav.mcap", ".mcap"):
        if name.endswith(suf):
            return name[: -len(suf)]
    return Path(path).stem


@dataclass
class ExportResult:
    """files: topic -> written Parquet path; rows: topic -> row count."""

    input: str
    outdir: str
    layout: str
    files: dict[str, str] = field(default_factory=dict)
    rows: dict[str, int] = field(default_factory=dict)
    manifest: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


def export_parquet(
    recording: str | Path,
    outdir: str | Path,
    *,
    topics: Iterable[str] | None = None,
    hive: bool = False,
    compression: str = "zstd",
) -> ExportResult:
    """Write one Parquet file per topic of ``recording`` (see the module docstring).

    Parameters
    ----------
    recording : MCAP file.
    outdir : output directory (created).
    topics : only these topics (default: all).
    hive : hive layout instead of flat files.
    compression : Parquet codec (zstd by default).

    Returns
    -------
    ExportResult

    Raises
    ------
    RecordingError, MissingChannelError (a requested topic absent), ConfigError (two topics
    map to the same file name), OutputError.
    """
    from pipeline.paths import check_outputs, inside, regular_input, safe_component

    recording = Path(recording)
    outdir = Path(outdir)
    check_outputs({"the recording": recording}, {"--parquet": outdir})
    if recording.exists():
        regular_input(recording, "recording")
    from pipeline.tables.frames import read_frames

    frames = read_frames(recording, topics=None if topics is None else list(topics))
    if topics is not None:
        from pipeline.errors import MissingChannelError

        for t in topics:
            if t not in frames:
                raise MissingChannelError("no such channel in the recording", path=recording, topic=t)
    stems: dict[str, str] = {}
    for t in frames:
        s = topic_file_stem(t)
        if s in stems:
            raise ConfigError(f"topics {stems[s]!r} and {t!r} map to the same file name {s}", path=recording)
        stems[s] = t
    run = safe_component(recording_stem(recording))
    res = ExportResult(str(recording), str(outdir), "hive" if hive else "flat")
    rel: dict[str, Path] = {}
    for topic in frames:
        stem = topic_file_stem(topic)
        r = Path(stem) / f"run={run}" / "part-0.parquet" if hive else Path(f"{stem}.parquet")
        inside(outdir, outdir / r)
        rel[topic] = r
    manifest_rel = Path("_manifests") / f"{run}.json" if hive else Path("manifest.json")
    # every file it writes: none may be (or resolve to) the recording
    check_outputs({"the recording": recording},
                  {f"--parquet {r}": outdir / r for r in [*rel.values(), manifest_rel]})
    body = {"recording": recording.name, "layout": res.layout,
            "topics": {t: {"file": str(rel[t]), "rows": frames[t].height} for t in frames}}
    _write_all(outdir, recording_stem(recording), [
        *((rel[t], lambda p, df=frames[t]: df.write_parquet(p, compression=compression)) for t in frames),
        (manifest_rel, lambda p: p.write_text(json.dumps(body, indent=2))),
    ])
    for t in frames:
        res.files[t] = str(outdir / rel[t])
        res.rows[t] = frames[t].height
    res.manifest = str(outdir / manifest_rel)
    return res


def _write_all(outdir: Path, name: str, files) -> None:
    """Write ``files`` (``[(relative path, write(path))]``) into ``outdir``, all or nothing:
    into a temporary folder inside ``outdir`` first (fsynced), then renamed into place in
    order (the last one, the manifest, last). ``OSError`` becomes :class:`OutputError`
    naming ``outdir``; the temporary folder never stays."""
    import os
    import shutil

    from pipeline.mcap.atomic import _output_error, reserve_temporary
    from pipeline.errors import OutputError

    created = not outdir.exists()
    try:
        outdir.mkdir(parents=True, exist_ok=True)
        stage = reserve_temporary(outdir / f"{name}.export")
        stage.unlink()
        stage.mkdir()
    except OSError as e:
        raise _output_error(e, outdir) from e
    try:
        try:
            for r, write in files:
                p = stage / r
                p.parent.mkdir(parents=True, exist_ok=True)
                write(p)
                with open(p, "rb") as f:
                    os.fsync(f.fileno())
        except OSError as e:
            raise _output_error(e, outdir) from e
        except Exception as e:  # noqa: BLE001 - polars reports a full disk as ComputeError
            raise OutputError(f"cannot write output: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}",
                              path=outdir) from e
        try:
            for r, _ in files:
                (outdir / r).parent.mkdir(parents=True, exist_ok=True)
                os.replace(stage / r, outdir / r)
        except OSError as e:
            raise _output_error(e, outdir) from e
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        if created:
            shutil.rmtree(outdir, ignore_errors=True)
        raise
    shutil.rmtree(stage, ignore_errors=True)
