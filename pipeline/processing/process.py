"""One processing run: recording in, recording + ``/nav/<variant>/*`` channels out.

:func:`process_recording` streams the recording (:func:`read_engine_inputs`: chunk by chunk,
the IMU decoded straight into the engine's arrays, no message bytes kept), builds the engine
inputs (:class:`navcore.engine.nav_types.ImuData`, :class:`~navcore.engine.nav_types.GpsData`,
:class:`~navcore.engine.nav_types.Mounting`), runs the requested variants
(:func:`navcore.engine.engine.run_variants`) and writes a NEW recording holding

* every input channel unchanged, copied record for record (same data bytes, log time,
  publish time and sequence; an input chunk holding only such channels is copied as it is,
  see :func:`write_output`), except channels under a replaced prefix (``/nav/`` by
  default): processing an output again replaces its ``/nav`` channels, never duplicates them;
* per variant ``v``:

  ==========================  =======================  ====================================
  topic                       schema                   rate
  ==========================  =======================  ====================================
  ``/nav/v/state``            ``insgps.NavState``      IMU rate (every navigation state)
  ``/nav/v/fix``              ``foxglove.LocationFix`` :data:`FIX_RATE_HZ` (decimated state,
                                                       ENU covariance from the sigmas)
  ``/nav/v/ins_error``        ``insgps.InsError``      filter epochs (when the variant has)
  ``/nav/v/kf1``              ``insgps.Kf1State``      filter epochs, variants with KF1
  ``/nav/v/kf2``              ``insgps.Kf2State``      filter epochs, variants with KF2
  ``/nav/v/innovations``      ``insgps.Innovation``    every measurement offered
  ``/nav/v/mode``             ``insgps.Mode``          filter epochs (or mode changes)
  ``/nav/v/events``           ``foxglove.Log``         switches, outages, rejections, ...
  ==========================  =======================  ====================================

* metadata: the input's records (except an old ``insgps.provenance``) and a new
  ``insgps.provenance`` record: package ``version``, ``variants``, ``config_toml`` (the text
  of ``--config``, empty for defaults), ``config_sha256`` (SHA-256 of the *effective*
  configuration as canonical JSON, so comments and defaults spelled out do not matter),
  ``input_name`` and ``input_sha256``. No wall-clock time and no absolute path are stored,
  so the same input and configuration give byte-identical outputs on any machine.

The free-running INS ``ins_only`` is always run besides the requested variants: it costs
one mechanization pass and is the viewer's reference for heading drift. When it was not
asked for, its ``/nav/ins_only/state`` is written at :data:`REFERENCE_RATE_HZ` (16 Hz, the
viewer's rate), not at the IMU rate.

Writing streams too (:func:`write_output`): a second pass over the input copies its
messages chunk by chunk, the navigation messages of the same time window are encoded and
queued beside them, and chunks are written every :data:`FLUSH_BYTES`; so the memory of a run
is the engine's arrays plus a few chunks, whatever the duration. Output chunks are lz4
(:data:`OUTPUT_COMPRESSION`).

The output appears only when complete (:class:`pipeline.mcap.writer.McapBulkWriter` writes a
temporary file and renames it). ``in_place=True`` writes beside the input, re-reads the new
file with CRC checks, verifies every copied channel byte for byte (SHA-256 of its log times,
publish times, sequences, lengths and data, computed while copying) and every channel's
message count, and only then renames it over the input.

Times: ``t0_ns`` is the log time of the first IMU sample; navcore works in float seconds
from it and every output ``t_ns`` is ``t0_ns + round(t_s * 1e9)``.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

from navcore.engine.nav_types import VariantResult

from pipeline.errors import ConfigError, InputFormatError, MissingChannelError, RecordingError
from pipeline.processing.channels import (
    FIX_TOPIC,
    IMU_TOPIC,
    NAV_PREFIX,
    PROVENANCE,
    QUALITY_TOPIC,
    REFERENCE_RATE_HZ,
    REFERENCE_VARIANT,
    VEL_TOPIC,
)
from pipeline.processing.config import (
    _filter_config,
    config_digest,
    file_sha256,
    load_config,
    package_version,
    reference_added,
    resolve_variants,
)
from pipeline.processing.inputs import _ImuDecoder, _ImuFeed, _SideRun, read_engine_inputs, read_stream_inputs
from pipeline.processing.outputs import OUTPUT_COMPRESSION, OUTPUT_ENCODINGS, verify_streamed, write_output
from pipeline.processing.results import ProcessResult


if TYPE_CHECKING:
    from pipeline.processing.results import VariantSummary


def default_output(input_path: str | Path) -> Path:
    """``<stem>.nav.mcap`` beside the input (``run.nav.mcap`` stays ``run.nav.mcap``)."""
    p = Path(input_path)
    if p.name.endswith(".nav.mcap"):
        return p
    stem = p.name[: -len(".mcap")] if p.name.endswith(".mcap") else p.stem
    return p.with_name(stem + ".nav.mcap")


def read_provenance(path: str | Path) -> dict[str, str] | None:
    """The ``insgps.provenance`` metadata of a recording, or None (missing, unreadable or
    damaged file, or no such record)."""
    return read_metadata_record(path, PROVENANCE)


def read_metadata_record(path: str | Path, name: str) -> dict[str, str] | None:
    """The last metadata record ``name`` of a recording, or None (missing, unreadable or
    damaged file, or no such record)."""
    # the metadata index in the summary gives the record without decompressing any chunk
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            found = None
            for m in make_reader(f, validate_crcs=True).iter_metadata():
                if m.name == name:
                    found = dict(m.metadata)
            return found
    except Exception:  # noqa: BLE001 - any damage means "not a usable output"
        return None


def up_to_date(input_path: str | Path, output_path: str | Path, *, config_path: str | Path | None = None,
               variants: str | Sequence[str] | None = None) -> tuple[bool, str]:
    """Is ``output_path`` a complete output of ``input_path`` with this configuration?

    True when the output's provenance records the input's SHA-256, the SHA-256 of the same
    effective configuration and the same variants. Returns ``(ok, reason)``.
    """
    if not Path(output_path).is_file():
        return False, "no output"
    prov = read_provenance(output_path)
    if prov is None:
        return False, "output unreadable or without provenance"
    doc, _ = load_config(config_path)
    sources = read_metadata_record(input_path, "insgps.sources")
    md = {"insgps.sources": sources} if sources is not None else {}
    if prov.get("variants") != ",".join(resolve_variants(variants, md)):
        return False, "variants differ"
    if prov.get("config_sha256") != config_digest(_filter_config(doc, config_path, md)):
        return False, "configuration differs"
    if prov.get("input_sha256") != file_sha256(input_path):
        return False, "input changed"
    return True, "up to date (same input SHA-256, configuration and variants)"


def _parallel(workers: int | None) -> bool:
    """Whether ``process_recording(workers=...)`` may use more than one thread."""
    if workers is None:
        from navcore.engine.engine import available_cpus

        return available_cpus() > 1
    return int(workers) > 1


def process_recording(
    input_path: str | Path,
    output_path: str | Path | None = None,
    *,
    config_path: str | Path | None = None,
    variants: str | Sequence[str] | None = None,
    in_place: bool = False,
    progress: Callable[[str], None] | None = None,
    replace_prefixes: Sequence[str] = (NAV_PREFIX,),
    extra: Callable[[object], dict[str, int] | None] | None = None,
    provenance_extra: dict[str, str] | None = None,
    compression: str = OUTPUT_COMPRESSION,
    on_progress: Callable[[float], None] | None = None,
    workers: int | None = None,
    overrides: dict[str, dict] | None = None,
    output_encoding: str = "protobuf",
    imu_topic: str | None = None,
    gps_topic: str | None = None,
    velocity_topic: str | None = None,
    read_only_topics: Sequence[str] = (),
) -> ProcessResult:
    """Process one recording (see the module docstring).

    Parameters
    ----------
    input_path : recording with ``/imu/raw`` and ``/gps/fix`` (``/gps/velocity``,
        ``/gps/quality`` optional).
    output_path : default :func:`default_output`; ignored with ``in_place``.
    config_path : TOML configuration (``docs/config.md``); None = defaults.
    variants : see :func:`resolve_variants`.
    in_place : replace the input after the new file has been verified.
    progress : called with the name of each phase as it starts ('read', 'run', 'write',
        'verify').
    replace_prefixes : input topics under these prefixes are not copied.
    extra : ``extra(writer) -> {topic: count}`` adds channels (e.g. the truth).
    provenance_extra : more ``insgps.provenance`` entries.
    compression : chunk compression of the output (``"lz4"``, ``"zstd"`` or ``""``; see
        :data:`OUTPUT_COMPRESSION`).
    on_progress : called with the fraction of the recording processed (0..1) after each
        input chunk.
    overrides : ``{section: {key: value}}`` set over the configuration file's keys (the
        command line's ``--platform`` and ``--heading``); checked like the file's.
    workers : threads running the variants side by side (see
        :class:`navcore.engine.engine.StreamRun`); None = the CPUs available to the process, 1 = in
        turn. The output does not depend on it.
    output_encoding : ``"protobuf"`` (default) or ``"ros2"``: the ``/nav`` channels as ROS 2
        messages (:mod:`pipeline.ros2.out`); see :data:`OUTPUT_ENCODINGS`.
    imu_topic, gps_topic, velocity_topic : for a ROS 2 bag (:func:`process_ros2_bag`), the
        topics to use when the bag has several of a type.
    read_only_topics : input topics that feed the run but are not copied.

    Returns
    -------
    ProcessResult

    Raises
    ------
    ConfigError, RecordingError, MissingChannelError, OutputError
    """
    t_start = time.perf_counter()
    say = progress or (lambda _phase: None)
    input_path = Path(input_path)
    resolve_variants(variants)  # an unknown name fails before any reading
    if output_encoding not in OUTPUT_ENCODINGS:
        raise ConfigError(f"--output-encoding {output_encoding!r}: expected one of {', '.join(OUTPUT_ENCODINGS)}")
    from pipeline.ros2.bag import is_ros2_bag

    if is_ros2_bag(input_path):
        return process_ros2_bag(input_path, output_path, config_path=config_path, variants=variants,
                                in_place=in_place, progress=progress, compression=compression,
                                on_progress=on_progress, workers=workers, output_encoding=output_encoding,
                                imu_topic=imu_topic, gps_topic=gps_topic, velocity_topic=velocity_topic,
                                provenance_extra=provenance_extra, overrides=overrides)
    doc, text = load_config(config_path)
    if overrides:
        doc = {k: dict(v) for k, v in doc.items()}
        for section, body in overrides.items():
            doc.setdefault(section, {}).update(body)
        _filter_config(doc, config_path)
    from pipeline.paths import check_outputs, regular_input

    if in_place:
        if config_path is not None:
            check_outputs({"--config": config_path}, {"--in-place": input_path})
    else:
        output_path = Path(output_path) if output_path is not None else default_output(input_path)
        try:
            check_outputs({"the input": input_path, "--config": config_path}, {"the output": output_path})
        except ConfigError as e:
            if "the input" in e.message:
                raise ConfigError("output would overwrite the input (use --in-place)", path=output_path) from None
            raise

    say("read")
    try:
        regular_input(input_path, "recording")
    except InputFormatError as e:
        raise RecordingError("no such recording" if "no such" in e.message else e.message,
                             path=input_path) from None
    input_bytes = int(input_path.stat().st_size)
    inputs, recording, scan = read_stream_inputs(input_path, doc)
    sha = scan.sha256 or file_sha256(input_path)  # the first pass hashed what it read
    # the mounting of the recording's metadata, overridden by [mounting], is in inputs.mounting
    config = _filter_config(doc, config_path, recording.metadata)
    names = resolve_variants(variants, recording.metadata)
    t_read = time.perf_counter()

    say("run")
    from navcore.engine.engine import StreamRun, concat_results

    whole: list[VariantResult] = []
    feed = None
    side = run = None
    try:
        if scan.ordered:
            # the IMU is processed as the second pass reads it (bounded memory)
            imu_cid = next((c.id for c in recording.channels.values() if c.topic == IMU_TOPIC), None)
            streamed, side = names, None
            from navcore.filters.parallel_kf_model import KERNEL_VARIANTS

            later = [n for n in names if n not in KERNEL_VARIANTS]
            if later and len(later) < len(names) and _parallel(workers):
                # ekf15 / smoother need the whole recording: they run on a thread of their own
                # from the start, beside the streaming pass of the paper's variants
                streamed = [n for n in names if n in KERNEL_VARIANTS]
                side = _SideRun(later, inputs, config, recording, input_path, imu_cid, workers)
            run = StreamRun(streamed, inputs.imu, inputs.gps, config, inputs.mounting, workers=workers)
            inputs.imu = None  # the head was only needed for the alignment
            feed = _ImuFeed(run, inputs.t0_ns, _ImuDecoder(recording, input_path), imu_cid,
                            t_end_ns=scan.t_last_ns, on_progress=on_progress, side=side)
        else:
            # IMU log times out of order: decode and sort the whole channel, then process
            inputs, recording = read_engine_inputs(input_path, doc)
            run = StreamRun(names, inputs.imu, inputs.gps, config, inputs.mounting, workers=workers)
            parts = {n: [] for n in names}
            for n, r in run.feed(inputs.imu).items():
                parts[n].append(r)
            for n, r in run.finish().items():
                parts[n].append(r)
            whole = [concat_results(parts[n]) for n in names]
            inputs.imu = None
    except BaseException as e:
        # the engine's and the side run's threads end here: a pool left running would keep
        # the process from exiting
        if side is not None:
            side.cancel()
        if run is not None:
            run.close()
        if isinstance(e, ValueError):
            raise RecordingError(f"cannot process: {e}", path=input_path) from e
        raise
    t_run = time.perf_counter()

    say("write")
    prov = {
        "version": package_version(),
        "variants": ",".join(names),
        "config_toml": text,
        "config_overrides": json.dumps(overrides or {}, sort_keys=True),
        "config_sha256": config_digest(config),
        "input_name": input_path.name,
        "input_sha256": sha,
        "t0_ns": str(inputs.t0_ns),
    }
    prov.update(provenance_extra or {})
    # per-topic digests of the copied channels: only to verify an in-place run's output
    digests: dict[str, str] | None = {} if in_place else None
    sums: dict[str, VariantSummary] = {}
    if in_place:
        # a unique name beside the input: concurrent in-place runs never share a file, and a
        # killed run's file is removed by the next run (pipeline.mcap.atomic)
        from pipeline.mcap.atomic import reserve_temporary

        output_path = reserve_temporary(input_path)
    try:
        origin = None
        if output_encoding == "ros2":
            if not inputs.gps.t_s.shape[0]:
                raise MissingChannelError("the ros2 output encoding needs a GPS fix (the map frame's origin)",
                                          path=input_path, topic=FIX_TOPIC)
            origin = (float(inputs.gps.lat_rad[0]), float(inputs.gps.lon_rad[0]), float(inputs.gps.height_m[0]))
        counts = write_output(output_path, recording, whole, inputs.t0_ns, inputs.gps.t_s, prov,
                              outage_s=config.outage_threshold_s, replace_prefixes=replace_prefixes,
                              extra=extra, compression=compression, stream_input=True, digests=digests,
                              feed=feed, summaries=sums, overlap=_parallel(workers),
                              state_rates={REFERENCE_VARIANT: REFERENCE_RATE_HZ} if reference_added(variants) else None,
                              encoding=output_encoding, origin=origin, read_only_topics=read_only_topics)
    except BaseException as e:
        if in_place:
            with _suppress():
                os.unlink(output_path)
        if isinstance(e, ValueError):
            raise RecordingError(f"cannot process: {e}", path=input_path) from e
        raise
    finally:
        if feed is not None:
            feed.close()
    summaries = [sums[n] for n in names]
    n_imu = feed.run.samples if feed is not None else run.samples
    engine_s = feed.engine_s if feed is not None else 0.0
    del whole, feed, run
    t_write = time.perf_counter()
    # with streaming the engine runs inside the write pass: its time is counted as run_s
    timing = {"read_s": t_read - t_start, "run_s": t_run - t_read + engine_s,
              "write_s": t_write - t_run - engine_s}
    final = output_path
    if in_place:
        say("verify")
        try:
            verify_streamed(output_path, digests, counts)
            os.replace(output_path, input_path)
        except BaseException:
            with _suppress():
                os.unlink(output_path)
            raise
        final = input_path
        timing["verify_s"] = time.perf_counter() - t_write
    timing["total_s"] = time.perf_counter() - t_start
    return ProcessResult(
        input=str(input_path),
        output=str(final),
        input_sha256=sha,
        config_sha256=prov["config_sha256"],
        variants=summaries,
        imu_samples=n_imu,
        gps_fixes=int(inputs.gps.t_s.shape[0]),
        input_bytes=input_bytes,
        output_bytes=int(Path(final).stat().st_size),
        in_place=in_place,
        timing=timing,
    )


def process_ros2_bag(
    bag_path: str | Path,
    output_path: str | Path | None = None,
    *,
    output_encoding: str = "protobuf",
    imu_topic: str | None = None,
    gps_topic: str | None = None,
    velocity_topic: str | None = None,
    in_place: bool = False,
    provenance_extra: dict[str, str] | None = None,
    **kw,
) -> ProcessResult:
    """Process a ROS 2 bag (a rosbag2 folder or its lone ``.mcap``), converting it on the fly.

    The bag is converted (:func:`pipeline.ros2.bag.convert_bag`, every message of the bag
    copied as well) into a temporary recording beside the output, which is processed as
    any recording and removed. The output holds the bag's messages unchanged (topics,
    schemas, CDR bytes, log and publish times, sequence numbers, metadata records), the
    ``/nav/<variant>/*`` results in ``output_encoding``, and, with the protobuf encoding,
    the converted ``/imu/raw`` and ``/gps/*`` channels (what ``insgps view`` and
    ``evaluate`` read); with ``ros2`` only CDR channels, so every reader of ROS 2 bags
    reads the whole file. The provenance records the bag (name and SHA-256 of its files) and
    the conversion report (``ros2_conversion``: topics, time offsets, repairs).
    """
    import tempfile

    from pipeline.ros2.bag import bag_files, convert_bag

    if in_place:
        raise ConfigError("--in-place is not available for a ROS 2 bag (the bag is never modified)",
                          path=bag_path)
    bag_path = Path(bag_path)
    files = bag_files(bag_path)
    output_path = Path(output_path) if output_path is not None else default_output(bag_path)
    if any(output_path.resolve() == f.resolve() for f in files):
        raise ConfigError("output would overwrite the bag", path=output_path)
    say = kw.get("progress") or (lambda _phase: None)
    say("convert")
    with tempfile.TemporaryDirectory(prefix=".insgps-ros2-", dir=output_path.parent) as tmp:
        conv = Path(tmp) / "converted.mcap"
        report = convert_bag(bag_path, conv, imu_topic=imu_topic, gps_topic=gps_topic,
                             velocity_topic=velocity_topic, copy_bag=True)
        sha = hashlib.sha256("".join(s["sha256"] for s in report["sources"][0]["files"]).encode()).hexdigest() \
            if len(files) > 1 else report["sources"][0]["files"][0]["sha256"]
        prov = {"input_name": bag_path.name, "input_sha256": sha,
                "ros2_conversion": json.dumps(report["ros2"], default=str), **(provenance_extra or {})}
        read_only = (IMU_TOPIC, FIX_TOPIC, VEL_TOPIC, QUALITY_TOPIC) if output_encoding == "ros2" else ()
        res = process_recording(conv, output_path, output_encoding=output_encoding, provenance_extra=prov,
                                read_only_topics=read_only, **kw)
    res.input = str(bag_path)
    res.input_sha256 = sha
    res.ros2 = report["ros2"]
    return res


def _suppress():
    import contextlib

    return contextlib.suppress(OSError)
