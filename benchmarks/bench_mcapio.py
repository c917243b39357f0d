"""MCAP write/read speed.

    uv run python benchmarks/bench_mcapio.py [--repeat 5] [--hours 1] [--baseline REV]
        [--variants default|all] [--skip-synthetic] [--skip-process] [--skip-mcap]

Part 1, "process output" (the write path of ``insgps process``): one run of
``process_recording`` on the 1 h benchmark recording (``benchmarks/perf.py`` builds it in
``$TMPDIR/insgps-perf``; built here when missing) is recorded call by call at the writer's
public API (channel registrations, ``write`` of columns, ``write_messages``,
``copy_messages`` of the input's batches, ``flush``, metadata). The same call sequence is
then replayed into the writer of git revision ``--baseline`` (``pipeline/mcap/writer.py`` and
``pipeline/mcap/protocodec.py`` of that commit, loaded side by side) and into the current one,
alternately, ``--repeat`` times each: medians, MB/s of output file and of message records,
and whether the two files are byte-identical. Also timed: copying the input's chunks
(``copy_messages`` of every batch vs ``copy_chunk`` of the raw chunks), and lz4 frame
options on the output's uncompressed chunks (size and speed).

Part 2, "synthetic" (this project's bulk writer and reader vs mcap's Python Writer/reader
and Rerun's Rust McapReader) on one hour of 64 Hz /imu/raw (230,400 messages) + 3,600
fixes: the median of ``--repeat`` runs for each step (the first, warm-up call that loads
the numba cache is not counted). "read" includes decoding the IMU and fix channels into
numpy columns for this project's reader; mcap's reader is timed on iteration only.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline import runtime  # noqa: E402

runtime.apply()  # tuned as an insgps process is (pipeline.runtime), before numpy and numba

from pipeline.mcap.writer import McapBulkWriter  # noqa: E402
from pipeline.mcap.reader import read_recording
from pipeline.mcap.fixedcodec import FixedCodec  # noqa: E402
from pipeline.mcap.locationfix import LocationFixCodec
from schemas.registry import get_schema  # noqa: E402

T0 = 1_700_000_000_000_000_000
BASELINE = "86268c5"  # the writer before the chunk / message-index / copy work of this file's figures
LSB_RAD, LSB_M_PER_S = 2.5e-6, 5.0e-5


def make_data(hours: float, seed: int = 0):
    """Quantized BP3010-like increments (a slow manoeuvre plus noise) and 1 Hz fixes."""
    rng = np.random.default_rng(seed)
    n = int(round(hours * 3600 * 64))
    t = np.arange(n) / 64.0
    imu = {}
    for i, f in enumerate(("dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad")):
        rate = 0.05 * np.sin(2 * np.pi * t / (60 + 17 * i)) + 1e-3 * rng.normal(size=n)
        imu[f] = np.round(rate / 64 / LSB_RAD) * LSB_RAD
    for i, f in enumerate(("dv_x_m_per_s", "dv_y_m_per_s", "dv_z_m_per_s")):
        acc = (-9.80665 if i == 2 else 0.3 * np.cos(2 * np.pi * t / (45 + 11 * i))) + 0.02 * rng.normal(size=n)
        imu[f] = np.round(acc / 64 / LSB_M_PER_S) * LSB_M_PER_S
    imu["dt_s"] = np.full(n, 1 / 64)
    imu["counter"] = (np.arange(n) % 256).astype(np.uint32)
    imu["status"] = np.zeros(n, np.uint32)
    t_imu = T0 + (np.arange(n, dtype=np.int64) + 1) * 15_625_000
    nf = n // 64
    t_fix = T0 + (np.arange(nf, dtype=np.int64) + 1) * 1_000_000_000
    fix = {
        "latitude": 45.5 + np.cumsum(rng.normal(0, 1e-5, nf)),
        "longitude": -73.6 + np.cumsum(rng.normal(0, 1e-5, nf)),
        "altitude": 30 + rng.normal(0, 1, nf),
        "position_covariance": np.tile(np.diag([4.0, 4.0, 9.0]).ravel(), (nf, 1)),
        "position_covariance_type": 2,
        "frame_id": "gps",
    }
    return t_imu, imu, t_fix, fix


CPU_TIMES: dict[int, float] = {}


def median_time(fn, repeat: int, warmup: bool = True):
    """Median wall time of ``repeat`` calls; the median process CPU time is kept in CPU_TIMES
    (on a shared machine CPU time shows the cost without other processes' interference)."""
    if warmup:
        fn()
    ts, cs = [], []
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    wall = statistics.median(ts)
    CPU_TIMES[id(wall)] = statistics.median(cs)
    return wall


# ============================================================================================
# Part 1: the write path of ``insgps process``, before/after

WRITER_CALLS = ("register_schema", "add_channel", "copy_channel_record", "copy_channel", "write",
                "write_messages", "write_encoded", "copy_messages", "copy_chunk", "flush", "add_metadata")


def load_revision(rev: str):
    """The MCAP writer and reader of git revision ``rev`` (with the ``protocodec`` they use),
    imported beside the current modules under ``pipeline._rev_*`` names: a namespace with
    ``McapBulkWriter`` and ``open_batches``. Revisions before the ``pipeline/mcap/`` layout had
    them in one module, ``pipeline/mcapio.py``."""
    import importlib
    import importlib.util
    import subprocess
    import types

    def show(path: str) -> str | None:
        p = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{path}"], capture_output=True, text=True)
        return p.stdout if p.returncode == 0 else None

    tmp = Path(tempfile.mkdtemp(prefix="bench_mcapio_rev_"))
    if show("pipeline/mcapio.py") is not None:  # one module, beside its protocodec
        mods = {}
        for name in ("protocodec", "mcapio"):
            src = show(f"pipeline/{name}.py").replace(".protocodec", "._rev_protocodec")
            file = tmp / f"_rev_{name}.py"
            file.write_text(src)
            spec = importlib.util.spec_from_file_location(f"pipeline._rev_{name}", file)
            mod = importlib.util.module_from_spec(spec)
            sys.modules[spec.name] = mod
            spec.loader.exec_module(mod)
            mods[name] = mod
        return mods["mcapio"]
    # the pipeline/mcap/ package of the revision, as the package pipeline._rev_mcap
    names = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "--name-only", rev, "pipeline/mcap/"],
                           capture_output=True, text=True, check=True).stdout.split()
    pkg = tmp / "_rev_mcap"
    pkg.mkdir()
    for path in names:
        if path.endswith(".py"):
            (pkg / Path(path).name).write_text(show(path).replace("pipeline.mcap.", "pipeline._rev_mcap."))
    spec = importlib.util.spec_from_file_location("pipeline._rev_mcap", pkg / "__init__.py",
                                                  submodule_search_locations=[str(pkg)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    reader = importlib.import_module("pipeline._rev_mcap.reader")
    writer = importlib.import_module("pipeline._rev_mcap.writer")
    return types.SimpleNamespace(McapBulkWriter=writer.McapBulkWriter, open_batches=reader.open_batches)


def current():
    """The current writer and reader, as the namespace :func:`load_revision` gives."""
    import types

    from pipeline.mcap.reader import open_batches
    from pipeline.mcap.writer import McapBulkWriter

    return types.SimpleNamespace(McapBulkWriter=McapBulkWriter, open_batches=open_batches)


def record_process_calls(recording: Path, out: Path, variants: str):
    """Run ``process_recording`` once and record every call it makes on its writer."""
    import pipeline.mcap.writer as writer_module
    from pipeline.processing.process import process_recording

    calls: list = []
    base = writer_module.McapBulkWriter

    class Recorder(base):
        _depth = 0

        def __init__(self, path, **kw):
            calls.append(("__init__", (), dict(kw)))
            super().__init__(path, **kw)

    def wrap(name):
        f = getattr(base, name)

        def g(self, *a, **kw):
            if self._depth == 0:
                calls.append((name, tuple(dict(x) if isinstance(x, dict) else x for x in a), dict(kw)))
            self._depth += 1
            try:
                return f(self, *a, **kw)
            finally:
                self._depth -= 1

        return g

    for name in WRITER_CALLS:
        setattr(Recorder, name, wrap(name))
    writer_module.McapBulkWriter = Recorder
    try:
        process_recording(recording, out, variants=None if variants == "default" else variants)
    finally:
        writer_module.McapBulkWriter = base
    if sum(c[0] == "__init__" for c in calls) != 1:
        raise RuntimeError("expected one writer per processing run")
    return calls


def replay(mod, calls, path: Path) -> None:
    """Make the recorded calls on a writer of module ``mod`` writing ``path``."""
    w = None
    for name, a, kw in calls:
        if name == "__init__":
            w = mod.McapBulkWriter(path, **kw)
        else:
            getattr(w, name)(*a, **kw)
    w.close()


def benchmark_recording(workdir: Path) -> Path:
    path = workdir / "long-drive-1h-v1.mcap"
    if not path.is_file():
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        import perf

        path = perf.cached(workdir, "1h")
    return path


def timed(fn, repeat: int) -> tuple[float, float]:
    """(median, min) wall time of ``repeat`` calls after one warm-up call."""
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts)


def alternate(fns: dict, repeat: int) -> dict[str, tuple[float, float]]:
    """Median and min wall time of each function, runs interleaved A B A B ... (a shared
    machine's load then weighs on all alike); one warm-up call each."""
    for f in fns.values():
        f()
    ts = {k: [] for k in fns}
    for _ in range(repeat):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            ts[k].append(time.perf_counter() - t0)
    return {k: (statistics.median(v), min(v)) for k, v in ts.items()}


def same_messages(a: Path, b: Path) -> bool:
    """Every channel's messages equal (topic, log/publish time, sequence, bytes), CRCs checked."""
    ra, rb = read_recording(a), read_recording(b)
    if sorted(ra.topics) != sorted(rb.topics):
        return False
    for t in ra.topics:
        x, y = ra.messages(t), rb.messages(t)
        if not (np.array_equal(x.log_time, y.log_time) and np.array_equal(x.publish_time, y.publish_time)
                and np.array_equal(x.sequence, y.sequence) and np.array_equal(np.diff(x.offsets), np.diff(y.offsets))
                and np.array_equal(x.data[x.offsets[0]:x.offsets[-1]], y.data[y.offsets[0]:y.offsets[-1]])):
            return False
    return True


def mcap_validates(path: Path) -> int:
    """Messages read by mcap's reader with CRC validation (raises on damage)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False))


def record_bytes(path: Path) -> int:
    """Uncompressed bytes of the message records of a file (from its summary)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return sum(ci.uncompressed_size for ci in make_reader(f).get_summary().chunk_indexes)


def process_part(args) -> None:
    import lz4.frame

    mcapio = current()

    rec = benchmark_recording(args.workdir)
    tmp = Path(tempfile.mkdtemp(prefix="bench_mcapio_proc_"))
    base = load_revision(args.baseline)
    calls = record_process_calls(rec, tmp / "process.mcap", args.variants)
    out_b, out_n = tmp / "before.mcap", tmp / "after.mcap"
    res = alternate({"before": lambda: replay(base, calls, out_b), "after": lambda: replay(mcapio, calls, out_n)},
                    args.repeat)
    size = os.path.getsize(out_n)
    rbytes = record_bytes(out_n)
    n_flush = sum(c[0] == "flush" for c in calls)
    print(f"process output replay: {rec.name}, variants={args.variants}, {len(calls):,} writer calls "
          f"({n_flush} flushes), output {size / 1e6:.1f} MB ({rbytes / 1e6:.1f} MB of message records), "
          f"median of {args.repeat}, cpu count {os.cpu_count()}")
    print(f"{'':<34}{'median':>10}{'min':>10}{'file MB/s':>11}{'records MB/s':>14}")
    for label, key in ((f"before ({args.baseline})", "before"), ("after (working tree)", "after")):
        med, mn = res[key]
        print(f"{label:<34}{med * 1e3:8.0f} ms{mn * 1e3:8.0f} ms{size / med / 1e6:11.0f}{rbytes / med / 1e6:14.0f}")
    print(f"speed-up (median) {res['before'][0] / res['after'][0]:.2f}x; files byte-identical: "
          f"{out_b.read_bytes() == out_n.read_bytes()}; messages equal: {same_messages(out_b, out_n)}; "
          f"mcap reader (validate_crcs) reads {mcap_validates(out_n):,} messages")

    # verbatim chunk copy of the input vs message-by-message copy
    copy_b, copy_n = tmp / "copy_before.mcap", tmp / "copy_after.mcap"

    def copy_messages(mod, out):
        stream = mod.open_batches(rec)
        with mod.McapBulkWriter(out, compression="lz4", lz4_level=-4) as w:
            ids = {}
            for batch in stream:
                for cid, m in batch.messages.items():
                    if cid not in ids:
                        ch = stream.channels[cid]
                        ids[cid] = w.copy_channel_record(stream.schemas.get(ch.schema_id), ch)
                    w.copy_messages(ids[cid], m)
                if w.pending_bytes >= 8 << 20:
                    w.flush()
            for name, md in stream.metadata_records:
                w.add_metadata(name, md)

    def copy_chunks(out):
        stream = mcapio.open_batches(rec, raw_chunks=True)
        with mcapio.McapBulkWriter(out, compression="lz4", lz4_level=-4) as w:
            done = set()
            for batch in stream:
                for cid in np.unique(batch.chunk.channel).tolist():
                    if cid not in done:
                        ch = stream.channels[cid]
                        w.copy_channel_record(stream.schemas.get(ch.schema_id), ch, same_id=True)
                        done.add(cid)
                w.copy_chunk(batch)
            for name, md in stream.metadata_records:
                w.add_metadata(name, md)

    res = alternate({"before": lambda: copy_messages(base, copy_b), "messages": lambda: copy_messages(mcapio, copy_n),
                     "chunks": lambda: copy_chunks(copy_n)}, args.repeat)
    rb = record_bytes(rec)
    print(f"\ncopy every message of the input ({rec.name}, {os.path.getsize(rec) / 1e6:.1f} MB, "
          f"{rb / 1e6:.1f} MB of records): read + write")
    for label, key in ((f"copy_messages, before ({args.baseline})", "before"),
                       ("copy_messages, after", "messages"), ("copy_chunk (verbatim chunks)", "chunks")):
        med, mn = res[key]
        print(f"{label:<40}{med * 1e3:8.0f} ms{mn * 1e3:8.0f} ms{rb / med / 1e6:9.0f} MB/s of records")
    print(f"copy_chunk output: messages equal to the input: {same_messages(rec, copy_n)}, identical bytes: "
          f"{rec.read_bytes() == copy_n.read_bytes()}, mcap reader reads {mcap_validates(copy_n):,} messages")

    # lz4 frame options on the output's chunks
    raws = [lz4.frame.decompress(b.chunk.data) for b in mcapio.open_batches(out_n, raw_chunks=True)
            if b.chunk is not None and b.chunk.compression == "lz4"]
    total = sum(len(r) for r in raws)
    print(f"\nlz4 frame options on the output's {len(raws)} chunks ({total / 1e6:.1f} MB), median of {args.repeat}:")
    print(f"{'level':>6} {'block':>6} {'linked':>7} {'size %':>7} {'compress MB/s':>14} {'decompress MB/s':>16}")
    sizes = {lz4.frame.BLOCKSIZE_DEFAULT: "64K", lz4.frame.BLOCKSIZE_MAX256KB: "256K",
             lz4.frame.BLOCKSIZE_MAX1MB: "1M", lz4.frame.BLOCKSIZE_MAX4MB: "4M"}
    options = [(lvl, lz4.frame.BLOCKSIZE_DEFAULT, True) for lvl in (0, -1, -4, -8, -16)]
    options += [(-4, bs, True) for bs in (lz4.frame.BLOCKSIZE_MAX256KB, lz4.frame.BLOCKSIZE_MAX1MB,
                                          lz4.frame.BLOCKSIZE_MAX4MB)]
    options += [(-4, lz4.frame.BLOCKSIZE_DEFAULT, False)]
    for lvl, bs, linked in options:
        def comp():
            return [lz4.frame.compress(r, compression_level=lvl, block_size=bs, block_linked=linked) for r in raws]

        cs = comp()
        tc, _ = timed(comp, args.repeat)
        td, _ = timed(lambda: [lz4.frame.decompress(c) for c in cs], args.repeat)
        print(f"{lvl:>6} {sizes[bs]:>6} {str(linked):>7} {100 * sum(map(len, cs)) / total:7.1f} "
              f"{total / tc / 1e6:14.0f} {total / td / 1e6:16.0f}")
    import zlib

    tz, _ = timed(lambda: [zlib.crc32(r) for r in raws], args.repeat)
    print(f"zlib.crc32 on the same bytes: {total / tz / 1e6:.0f} MB/s")
    for p in tmp.iterdir():
        p.unlink()
    tmp.rmdir()


# ============================================================================================
# Part 2: synthetic IMU + fixes, against mcap's Python writer/reader and Rerun's reader


def synthetic(args) -> None:
    t_imu, imu, t_fix, fix = make_data(args.hours)
    n_msgs = len(t_imu) + len(t_fix)
    tmp = Path(tempfile.mkdtemp(prefix="bench_mcapio_"))
    ours = tmp / "ours.mcap"
    theirs = tmp / "mcap_writer.mcap"
    imu_codec = FixedCodec(get_schema("insgps.ImuIncrements").descriptor)
    fix_codec = LocationFixCodec()

    def write_ours(compression="zstd"):
        with McapBulkWriter(ours, compression=compression) as w:
            a = w.add_channel("/imu/raw", "insgps.ImuIncrements")
            b = w.add_channel("/gps/fix", "foxglove.LocationFix")
            w.write(a, t_imu, imu)
            w.write(b, t_fix, fix)

    def read_ours():
        rec = read_recording(ours)
        m = rec.messages("/imu/raw")
        cols = imu_codec.decode(m.data, m.offsets)
        f = rec.messages("/gps/fix")
        fcols = fix_codec.decode(f.data, f.offsets)
        return cols, fcols

    def read_ours_raw():
        return read_recording(ours)

    rows = []
    rows.append(("insgps McapBulkWriter: write (encode + chunks + zstd)", median_time(write_ours, args.repeat)))
    rows.append(("insgps reader: read_recording (records only)", median_time(read_ours_raw, args.repeat)))
    rows.append(("insgps reader: read + decode to numpy columns", median_time(read_ours, args.repeat)))
    size_ours = os.path.getsize(ours)
    rec = read_recording(ours)
    copy = tmp / "copy.mcap"

    def copy_ours():
        with McapBulkWriter(copy) as w:
            for ch in rec.channels.values():
                w.copy_channel(rec, ch.id)

    rows.append(("insgps: copy every record into a new file (zstd)", median_time(copy_ours, args.repeat)))
    copy.unlink()
    rows.append(("insgps McapBulkWriter: write, lz4 chunks", median_time(lambda: write_ours("lz4"), args.repeat)))
    size_lz4 = os.path.getsize(ours)
    rows.append(("insgps reader: read + decode, lz4 chunks", median_time(read_ours, args.repeat)))
    write_ours()

    # pre-serialized payloads so that mcap's writer is timed on writing only
    ib, io_ = imu_codec.encode(dict(imu, t_ns=t_imu))
    fb, fo = fix_codec.encode(dict(fix, timestamp_ns=t_fix))
    imu_bytes = [ib[io_[i] : io_[i + 1]].tobytes() for i in range(len(t_imu))]
    fix_bytes = [fb[fo[i] : fo[i + 1]].tobytes() for i in range(len(t_fix))]
    size_theirs = None
    if not args.skip_mcap:
        from mcap.reader import make_reader
        from mcap.writer import CompressionType, Writer

        def write_mcap():
            with open(theirs, "wb") as fh:
                w = Writer(fh, compression=CompressionType.ZSTD, enable_data_crcs=True)
                w.start(profile="", library="bench")
                si = w.register_schema("insgps.ImuIncrements", "protobuf", get_schema("insgps.ImuIncrements").schema_data)
                sf = w.register_schema("foxglove.LocationFix", "protobuf", get_schema("foxglove.LocationFix").schema_data)
                a = w.register_channel("/imu/raw", "protobuf", si)
                b = w.register_channel("/gps/fix", "protobuf", sf)
                k = 0
                tl_imu, tl_fix = t_imu.tolist(), t_fix.tolist()
                for i, t in enumerate(tl_imu):
                    while k < len(tl_fix) and tl_fix[k] <= t:
                        w.add_message(b, log_time=tl_fix[k], data=fix_bytes[k], publish_time=tl_fix[k], sequence=k)
                        k += 1
                    w.add_message(a, log_time=t, data=imu_bytes[i], publish_time=t, sequence=i)
                w.finish()

        def read_mcap():
            out = {}
            with open(ours, "rb") as fh:
                for _, ch, msg in make_reader(fh, validate_crcs=True).iter_messages(log_time_order=False):
                    out.setdefault(ch.id, []).append(msg.data)
            return out

        rows.append(("mcap Writer (Python): write pre-serialized messages", median_time(write_mcap, args.repeat, warmup=False)))
        size_theirs = os.path.getsize(theirs)
        rows.append(("mcap reader (Python): iter_messages, validate_crcs", median_time(read_mcap, args.repeat, warmup=False)))
    try:
        import rerun.chunk as rc

        def read_rerun():
            return sum(c.num_rows for c in rc.McapReader(ours).stream().to_chunks())

        rows.append(("rerun McapReader (Rust): stream().to_chunks()", median_time(read_rerun, args.repeat)))
    except Exception as e:  # rerun missing or API change: report, keep the rest
        rows.append((f"rerun McapReader unavailable: {type(e).__name__}: {e}", float("nan")))

    print(f"{n_msgs:,} messages ({len(t_imu):,} IMU + {len(t_fix):,} fixes), {args.hours:g} h, "
          f"median of {args.repeat}, cpu count {os.cpu_count()}")
    print(f"file size: insgps writer {size_ours / 1e6:.1f} MB (lz4 {size_lz4 / 1e6:.1f} MB)" + (f", mcap Writer {size_theirs / 1e6:.1f} MB" if size_theirs else ""))
    w = max(len(r[0]) for r in rows)
    print(f"{'':<{w}}  {'wall':>9}     {'cpu':>9}     {'rate (wall)':>12}")
    for name, sec in rows:
        rate = n_msgs / sec / 1e6 if sec == sec else float("nan")
        cpu = CPU_TIMES.get(id(sec), float("nan"))
        print(f"{name:<{w}}  {sec * 1e3:9.1f} ms  {cpu * 1e3:9.1f} ms  {rate:6.2f} M msg/s")
    print("(cpu = this process's CPU time; Rust readers' worker threads count there too)")
    total = rows[0][1] + rows[2][1]
    print(f"insgps write + read(+decode) total: {total * 1e3:.1f} ms (target < 300 ms)")
    print(f"insgps write + read(+decode) total with lz4 chunks: {(rows[4][1] + rows[5][1]) * 1e3:.1f} ms")
    for p in (ours, theirs):
        if p.exists():
            p.unlink()
    tmp.rmdir()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--hours", type=float, default=1.0, help="synthetic part: hours of data")
    ap.add_argument("--baseline", default=BASELINE, help="git revision of the 'before' writer")
    ap.add_argument("--variants", default="default", help="process part: variants of the run (default, all, ...)")
    ap.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "insgps-perf",
                    help="where benchmarks/perf.py keeps its recordings")
    ap.add_argument("--skip-process", action="store_true")
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument("--skip-mcap", action="store_true", help="skip mcap's (slow) Python writer/reader")
    args = ap.parse_args()
    if not args.skip_process:
        process_part(args)
    if not args.skip_synthetic:
        if not args.skip_process:
            print()
        synthetic(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
