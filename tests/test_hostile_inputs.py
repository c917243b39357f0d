"""Hostile but realistic runs of the ``insgps`` command line, one class of defect per group:

1. an output path that names an input or another output (symlink, ``..``, hard link);
2. hangs: a thread pool on an error path, a full disk under a Rerun save, FIFOs, ``$`` * 20 MB;
3. unbounded memory: a chunk that declares (zstd) or expands to (lz4) gigabytes, NMEA
   without newlines;
4. paths: topics that climb out of the export folder, a 245-character output name, control
   characters in names;
5. tracebacks where one line belongs: export / recover on a full disk, nanosecond times
   beyond int64, a TOML nested 100,000 deep, concurrent in-place runs, a framing error in
   the middle of a recording, ``true`` where a number belongs.

Every case is generated here (in ``tmp_path``) and runs the console script as a subprocess
under an address-space limit (``RLIMIT_AS``, :data:`AS_LIMIT`: numba's and Rerun's threads
reserve address space: a normal ``process --rrd`` fails to start Rerun's threads under 2 GiB
and runs under 2.5 GiB, and shared libraries fail to map beside a full test suite at 2 GiB;
a 3 GiB allocation still cannot fit) and a timeout; a full disk is
``RLIMIT_FSIZE`` (writes past it fail with EFBIG). Each ends in a one-line error (non-zero
exit, no traceback) or a correct result, with every input byte-identical afterwards and no
temporary file left anywhere under ``tmp_path``.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INSGPS = Path(sys.executable).parent / "insgps"  # pipeline.cli.app:run, as users run it
AS_LIMIT = 3 << 30  # a normal `process --rrd` needs 2.0-2.5 GiB of address space
TIMEOUT_S = 120
MAGIC = b"\x89MCAP0\r\n"


# ------------------------------------------------------------------------------- harness
def run(args, cwd, *, fsize: int | None = None, timeout: float = TIMEOUT_S, env=None):
    """``insgps ARGS`` under the address-space limit (and a file-size limit: a full disk);
    a hang fails the test through the timeout."""

    def limits():
        resource.setrlimit(resource.RLIMIT_AS, (AS_LIMIT, AS_LIMIT))
        if fsize is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))

    return subprocess.run([str(INSGPS), *map(str, args)], cwd=cwd, capture_output=True, timeout=timeout,
                          preexec_fn=limits, env={**os.environ, **(env or {})})


def digest(p: Path) -> str:
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


def leftovers(top: Path) -> list[Path]:
    return sorted(p for p in top.rglob("*") if p.name.endswith(".tmp") or ".export." in p.name)


def check(tmp: Path, args, inputs, *, ok: bool | str, fsize=None, says: str | None = None, env=None,
          timeout: float = TIMEOUT_S, alone: bool = True):
    """Run a case and check the contract; returns the completed process. ``ok``: True (exit
    0), False (one error line), ``"damaged"`` (``doctor``'s report of damage: exit 1, the
    diagnosis on standard output, nothing on standard error). ``alone``: no other case runs
    in ``tmp`` now (else the caller checks for temporary files once they have all ended)."""
    before = {p: digest(p) for p in inputs}
    r = run(args, tmp, fsize=fsize, env=env, timeout=timeout)
    err = r.stderr.decode("utf-8", "replace")
    assert "Traceback" not in err, err[-3000:]
    assert {p: digest(p) for p in inputs} == before, "an input was modified"
    if alone:
        assert leftovers(tmp) == []
    if ok == "damaged":
        assert r.returncode == 1 and err == "" and b"DAMAGED" in r.stdout, err
    elif ok:
        assert r.returncode == 0, err
    else:
        lines = [x for x in err.splitlines() if x.strip()]
        assert r.returncode != 0 and len(lines) == 1 and lines[0].startswith("insgps: error: "), err
        assert "\x1b" not in err
    if says is not None:
        assert says in err, err
    return r


def check_all(tmp: Path, cases) -> list:
    """:func:`check` of independent cases ``[(args, inputs, {options})]``, run side by side
    (each is mostly interpreter start-up); the results in order."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(4) as pool:
        futures = [pool.submit(check, tmp, args, inputs, alone=False, **kw) for args, inputs, kw in cases]
        done = [f.result() for f in futures]
    assert leftovers(tmp) == []
    return done


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """A 30 s static capture, its recording and its processed recording (and the numba
    caches and Rerun path warmed up without limits)."""
    d = tmp_path_factory.mktemp("base")
    for args in (["simulate", d, "--scenario", "static", "--duration", "30"],
                 ["ingest", "--imu", d / "imu.bp3010", "--gps", d / "gps.nmea", "-o", d / "run.mcap"],
                 ["process", d / "run.mcap", "-o", d / "nav.mcap"],
                 ["view", d / "nav.mcap", "--save", d / "warm.rrd"],
                 ["export", d / "nav.mcap", "--parquet", d / "warm"]):
        r = subprocess.run([str(INSGPS), *map(str, args)], capture_output=True, timeout=600)
        assert r.returncode == 0, r.stderr.decode()
    return d


@pytest.fixture
def d(base, tmp_path) -> Path:
    for name in ("imu.bp3010", "imu.bp3010.json", "gps.nmea", "run.mcap", "nav.mcap"):
        shutil.copy(base / name, tmp_path / name)
    return tmp_path


def record(op: int, body: bytes) -> bytes:
    return bytes([op]) + struct.pack("<Q", len(body)) + body


def mstr(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def one_chunk_mcap(path: Path, compression: str, declared: int, comp: bytes) -> Path:
    """A minimal MCAP whose only chunk declares ``declared`` decompressed bytes."""
    body = struct.pack("<QQQI", 0, 1, declared, 0) + mstr(compression) + struct.pack("<Q", len(comp)) + comp
    path.write_bytes(MAGIC + record(0x01, mstr("") + mstr("hostile")) + record(0x06, body)
                     + record(0x0F, struct.pack("<I", 0)) + record(0x02, struct.pack("<QQI", 0, 0, 0)) + MAGIC)
    return path


def renamed_topics(src: Path, dst: Path, rename: dict[str, str]) -> Path:
    """A copy of the recording ``src`` with some topics renamed (names from a hostile source)."""
    sys.path.insert(0, str(ROOT))
    from pipeline.mcap.records import ChannelRecord
    from pipeline.mcap.writer import McapBulkWriter
    from pipeline.mcap.reader import open_batches

    ids: dict[int, int] = {}
    with McapBulkWriter(dst) as w:
        for batch in open_batches(src):
            for cid, m in batch.messages.items():
                if cid not in ids:
                    ch = batch.channels[cid]
                    new = ChannelRecord(ch.id, ch.schema_id, rename.get(ch.topic, ch.topic), ch.message_encoding,
                                        ch.metadata)
                    ids[cid] = w.copy_channel_record(batch.schemas.get(ch.schema_id), new)
                w.copy_messages(ids[cid], m)
    return dst


# ------------------------------------------------------------------ 1. outputs vs inputs
def test_ingest_output_naming_an_input_is_refused(d):
    ins = [d / "imu.bp3010", d / "gps.nmea", d / "imu.bp3010.json"]
    base = ["ingest", "--imu", d / "imu.bp3010", "--gps", d / "gps.nmea", "-o"]
    os.symlink(d / "gps.nmea", d / "link.mcap")
    os.link(d / "imu.bp3010", d / "hard.mcap")
    refused = dict(ok=False, says="overwrite the input")
    check_all(d, [(base + [out], ins, refused) for out in (
        d / "gps.nmea", d / "sub" / ".." / "imu.bp3010", d / "link.mcap", d / "hard.mcap", d / "imu.bp3010.json")])


def test_rerun_outputs_naming_an_input_or_the_output_are_refused(d):
    ins = [d / "run.mcap", d / "nav.mcap"]
    check_all(d, [
        (["view", d / "nav.mcap", "--save", d / "nav.mcap"], ins, dict(ok=False, says="overwrite the input")),
        (["process", d / "run.mcap", "-o", d / "o.mcap", "--rrd", d / "run.mcap"], ins,
         dict(ok=False, says="overwrite the input")),
        (["process", d / "run.mcap", "-o", d / "o.mcap", "--rrd", d / "o.mcap"], ins,
         dict(ok=False, says="name the same file"))])
    assert not (d / "o.mcap").exists()


def test_recover_export_allan_calibrate_batch_outputs_are_guarded(d):
    ins = [d / "run.mcap", d / "nav.mcap", d / "imu.bp3010"]
    os.link(d / "nav.mcap", d / "hard.mcap")
    (d / "pq").mkdir()
    shutil.copy(d / "nav.mcap", d / "pq" / "manifest.json")  # a recording under the name of an output
    (d / "rates.csv").write_text("t_start_s,t_end_s,axis,rate_deg_per_s\n0,10,x,10\n")
    b = d / "batch"
    b.mkdir()
    shutil.copy(d / "run.mcap", b / "a.mcap")
    os.symlink(b / "a.mcap", b / "a.nav.rrd")  # the .rrd of a.nav.mcap would replace the input
    check_all(d, [
        (["recover", d / "nav.mcap", "-o", d / "hard.mcap"], ins, dict(ok=False, says="must differ")),
        (["export", d / "pq" / "manifest.json", "--parquet", d / "pq"], ins + [d / "pq" / "manifest.json"],
         dict(ok=False, says="overwrite the input")),
        (["allan", d / "imu.bp3010", "--plot", d / "a.png", "--rrd", d / "a.png"], ins,
         dict(ok=False, says="name the same file")),
        (["allan", d / "imu.bp3010", "--config-out", d / "imu.bp3010"], ins, dict(ok=False, says="overwrite the input")),
        (["calibrate", d / "run.mcap", "--rates", d / "rates.csv", "-o", d / "rates.csv"], ins + [d / "rates.csv"],
         dict(ok=False, says="overwrite the input")),
        (["batch", b, "--rrd"], ins + [b / "a.mcap"], dict(ok=False, says="overwrite the input"))])


# --------------------------------------------------------------------------------- 2. hangs
@pytest.mark.parametrize("gyro", ["1e300", "1e150"])  # 1e150: finite noise figures, the filters fail
def test_an_engine_error_on_two_threads_ends_the_process(d, gyro):
    sys.path.insert(0, str(ROOT))
    from pipeline.formats.nmea import read_nmea

    t0 = int(read_nmea(d / "gps.nmea").fixes["t_ns"][0])
    rows = ["time,gx,gy,gz,ax,ay,az"] + [
        f"{(t0 + k * 10_000_000) / 1e9:.3f},{gyro if k == 3000 else '0.0001'},0.0002,0.0003,0.01,0.02,-9.8"
        for k in range(5000)]
    (d / "imu.csv").write_text("\n".join(rows) + "\n")
    check(d, ["ingest", "--imu", d / "imu.csv", "--gps", d / "gps.nmea", "-o", d / "csv.mcap"],
          [d / "imu.csv", d / "gps.nmea"], ok=True)
    # the variants run on two threads (the machine's CPUs, at least two here)
    check_all(d, [(["process", d / "csv.mcap", "-o", d / f"out-{v}.mcap", "--variants", v], [d / "csv.mcap"],
                   dict(ok=False, says="cannot process")) for v in ("combined_constrained", "all")])
    assert not list(d.glob("out-*"))


def test_full_disk_under_the_rerun_save_is_one_line(d):
    check(d, ["view", d / "nav.mcap", "--save", d / "v.rrd"], [d / "nav.mcap"], ok=False, fsize=200_000,
          says="v.rrd: cannot write output")
    assert not (d / "v.rrd").exists()


def test_a_fifo_is_refused_without_blocking(d):
    fifo = d / "pipe.mcap"
    os.mkfifo(fifo)  # no writer: opening it would block
    check_all(d, [(args, [], dict(ok=False, says="FIFO", timeout=60)) for args in (
        ["doctor", fifo], ["recover", fifo, "-o", d / "r.mcap"], ["export", fifo, "--parquet", d / "pq"],
        ["process", fifo, "-o", d / "o.mcap"], ["view", fifo, "--save", d / "v.rrd"],
        ["ingest", "--imu", d / "imu.bp3010", "--gps", fifo, "-o", d / "o.mcap"],
        ["process", d / "run.mcap", "-o", d / "o.mcap", "--config", fifo], ["evaluate", d / "nav.mcap", "--truth", fifo],
        ["calibrate", fifo, "--rates", fifo], ["allan", fifo])])


def test_nmea_of_start_characters_only_ends(d):
    (d / "dollars.nmea").write_bytes(b"$" * (20 << 20))
    ins = [d / "imu.bp3010", d / "dollars.nmea"]
    r = run(["ingest", "--imu", d / "imu.bp3010", "--gps", d / "dollars.nmea", "--gps-format", "nmea",
             "-o", d / "o.mcap", "--json"], d, timeout=90)
    assert b"Traceback" not in r.stderr
    if r.returncode == 0:
        rep = json.loads(r.stdout)
        assert rep["gps"][0]["rejected_by_reason"] == {"truncated": 20 << 20}
    else:
        assert len(r.stderr.decode().strip().splitlines()) == 1
    assert leftovers(d) == [] and all(p.exists() for p in ins)


# ---------------------------------------------------------------------- 3. bounded memory
def test_a_chunk_declaring_3_gib_is_refused_not_allocated(d):
    import zstandard

    z = bytes(64 << 20)
    c = zstandard.ZstdCompressor(level=1).compressobj(size=3 << 30)
    comp = b"".join([c.compress(z) for _ in range(48)] + [c.flush()])
    f = one_chunk_mcap(d / "huge.mcap", "zstd", 3 << 30, comp)
    # a zstd frame that declares more than its chunk is refused before any allocation too
    lying = one_chunk_mcap(d / "lying.mcap", "zstd", 1 << 20, comp)
    _, _, r, _, _ = check_all(d, [
        (["process", f, "-o", d / "o.mcap"], [f], dict(ok=False, says="over the limit")),
        (["export", f, "--parquet", d / "pq"], [f], dict(ok=False, says="over the limit")),
        (["doctor", f], [f], dict(ok="damaged")),
        (["export", lying, "--parquet", d / "pq"], [lying], dict(ok=False, says="does not decompress")),
        (["doctor", f], [f], dict(ok=False, says="INSGPS_MAX_CHUNK_BYTES",
                                  env={"INSGPS_MAX_CHUNK_BYTES": "nonsense"}))])
    assert "over the limit" in r.stdout.decode()


def test_an_lz4_chunk_expanding_beyond_its_declared_size_is_stopped(d):
    import lz4.frame

    z = bytes(64 << 20)
    c = lz4.frame.LZ4FrameCompressor()
    comp = c.begin() + b"".join(c.compress(z) for _ in range(48)) + c.flush()  # 3 GiB of zeros
    f = one_chunk_mcap(d / "bomb.mcap", "lz4", 1 << 20, comp)
    check_all(d, [(["process", f, "-o", d / "o.mcap"], [f], dict(ok=False, says="expands beyond")),
                  (["export", f, "--parquet", d / "pq"], [f], dict(ok=False, says="expands beyond"))])


def test_nmea_without_newlines_is_read(d):
    text = (d / "gps.nmea").read_bytes().replace(b"\r", b"").replace(b"\n", b"")
    (d / "flat.nmea").write_bytes(text * 300)  # ~3.5 MB, one line
    ins = [d / "imu.bp3010", d / "flat.nmea"]
    r = check(d, ["ingest", "--imu", d / "imu.bp3010", "--gps", d / "flat.nmea", "-o", d / "o.mcap", "--json"],
              ins, ok=True)
    rep = json.loads(r.stdout)
    assert rep["gps"][0]["accepted"] == 300 * json.loads(
        run(["ingest", "--imu", d / "imu.bp3010", "--gps", d / "gps.nmea", "-o", d / "p.mcap", "--json"], d).stdout
    )["gps"][0]["accepted"]


# ----------------------------------------------------------------------------------- 4. paths
def test_hive_folders_from_topics_stay_inside_the_output_folder(d):
    f = renamed_topics(d / "nav.mcap", d / "evil.mcap", {"/gps/velocity": "/..", "/gps/quality": "/../../x"})
    out = d / "a" / "pq"
    check(d, ["export", f, "--parquet", out, "--hive", "--json"], [f], ok=True)
    written = sorted(p for p in d.rglob("*.parquet"))
    assert written and all(out in p.parents for p in written)
    man = json.loads((out / "_manifests" / "evil.json").read_text())
    assert all(".." not in Path(v["file"]).parts for v in man["topics"].values())
    assert sorted(p.name for p in (d / "a").iterdir()) == ["pq"]


def test_a_245_character_output_name_works(d):
    long = d / ("r" * 240 + ".mcap")
    check(d, ["ingest", "--imu", d / "imu.bp3010", "--gps", d / "gps.nmea", "-o", long],
          [d / "imu.bp3010", d / "gps.nmea"], ok=True)
    nav, rrd = d / ("n" * 241 + ".mcap"), d / ("v" * 241 + ".rrd")
    check(d, ["process", long, "-o", nav, "--variants", "ins_only", "--rrd", rrd], [long], ok=True)
    assert long.exists() and nav.exists() and rrd.exists()


def test_control_characters_in_names_are_escaped(d):
    name = d / "a\x1b[31mred\nline.mcap"
    shutil.copy(d / "nav.mcap", name)
    r = check(d, ["process", name, "-o", d / "x\x1b]0;title\x07.mcap", "--rrd", name], [name], ok=False,
              says="\\x1b")
    f = renamed_topics(d / "nav.mcap", d / "t.mcap", {"/gps/velocity": "/gps/\x1b[2Jclear\nfake line"})
    r = check(d, ["doctor", f], [f], ok=True)
    assert b"\x1b" not in r.stdout and b"\\x1b[2Jclear\\x0afake line" in r.stdout
    r = check(d, ["export", f, "--parquet", d / "pq"], [f], ok=True)
    assert b"\x1b" not in r.stdout


# ------------------------------------------------------------------- 5. one-line errors
def test_export_on_a_full_disk_is_all_or_nothing(d):
    new, old = d / "pq", d / "old"
    old.mkdir()
    (old / "keep.txt").write_text("x")
    full = dict(ok=False, fsize=20_000, says="cannot write output")
    check_all(d, [(["export", d / "nav.mcap", "--parquet", new], [d / "nav.mcap"], full),
                  (["export", d / "nav.mcap", "--parquet", old, "--hive"], [d / "nav.mcap"], full)])
    assert not new.exists()
    assert sorted(p.name for p in old.iterdir()) == ["keep.txt"]


def test_csv_nanoseconds_beyond_int64_is_one_line(d):
    (d / "imu.csv").write_text("t,gx,gy,gz,ax,ay,az\n1,0,0,0,0,0,9.8\n99999999999999999999999,0,0,0,0,0,9.8\n")
    check(d, ["ingest", "--imu", d / "imu.csv", "--csv", "time_base=ns", "--gps", d / "gps.nmea", "-o",
              d / "o.mcap"], [d / "imu.csv", d / "gps.nmea"], ok=False, says="line 3")


def test_config_and_sidecar_nested_100000_deep_and_booleans_are_refused(d):
    (d / "deep.toml").write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    (d / "bool.toml").write_text("[noise]\nbias_correlation_time_s = true\n")
    (d / "bools.toml").write_text("[calibration]\ngyro_scale_ppm = [1.0, false, 2.0]\n")
    (d / "imu.bp3010.json").write_text("[" * 100_000 + "]" * 100_000)  # the capture's sidecar
    check_all(d, [(["process", d / "run.mcap", "-o", d / "o.mcap", "--config", d / name], [d / "run.mcap", d / name],
                   dict(ok=False, says=says)) for name, says in (
        ("deep.toml", "nested too deeply"), ("bool.toml", "expected a number"), ("bools.toml", "expected a number"))]
        + [(["ingest", "--imu", d / "imu.bp3010", "--gps", d / "gps.nmea", "-o", d / "o.mcap"],
            [d / "imu.bp3010", d / "imu.bp3010.json"], dict(ok=False, says="nested too deeply"))])
    assert not (d / "o.mcap").exists()


def test_concurrent_in_place_runs_do_not_collide(d):
    def start():
        return subprocess.Popen([str(INSGPS), "process", str(d / "run.mcap"), "--in-place"], cwd=d,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (AS_LIMIT, AS_LIMIT)))

    procs = [start(), start()]
    for p in procs:
        err = p.communicate(timeout=TIMEOUT_S)[1].decode()
        assert "Traceback" not in err
        assert p.returncode == 0 or len(err.strip().splitlines()) == 1, err
    assert any(p.returncode == 0 for p in procs)
    assert leftovers(d) == []
    check(d, ["doctor", d / "run.mcap"], [d / "run.mcap"], ok=True)


def test_recover_on_a_full_disk_blames_the_output(d):
    r = check(d, ["recover", d / "nav.mcap", "-o", d / "rec.mcap"], [d / "nav.mcap"], ok=False, fsize=100_000)
    line = r.stderr.decode()
    assert "rec.mcap" in line and "cannot write output" in line and "unreadable" not in line


def _chunked(path: Path) -> tuple[list[int], list[int]]:
    """A recording of about six CRC'd chunks with a summary (the mcap package's writer):
    the chunks' start offsets and message counts, in file order."""
    sys.path.insert(0, str(ROOT))
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from pipeline.mcap.reader import open_batches

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=16_000, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("t", "jsonschema", b"{}")
        cid = w.register_channel("/t", "json", sid)
        for k in range(3000):
            w.add_message(cid, log_time=k, data=b'{"k": %08d}' % k, publish_time=k)
        w.finish()
    with open(path, "rb") as f:
        offs = sorted(ci.chunk_start_offset for ci in make_reader(f).get_summary().chunk_indexes)
    counts = [sum(len(m) for m in b.messages.values()) for b in open_batches(path)]
    assert len(offs) == len(counts) >= 4
    return offs, counts


@pytest.mark.parametrize("summary", [True, False])
def test_recover_continues_past_a_framing_error(d, summary):
    f = d / "chunked.mcap"
    offs, counts = _chunked(f)
    b = bytearray(f.read_bytes())
    b[offs[1] + 1: offs[1] + 9] = struct.pack("<Q", len(b) * 4)  # the 2nd chunk runs past the end
    if not summary:
        b[-8:] = b"\0" * 8  # no closing magic: no summary to use; the chunks are found by scanning
    f.write_bytes(bytes(b))
    r = check(d, ["recover", f, "-o", d / "rec.mcap", "--json"], [f], ok=True)
    kept = sum(counts) - counts[1]  # every chunk but the damaged one
    assert json.loads(r.stdout)["messages_written"] == kept
    r = check(d, ["doctor", d / "rec.mcap", "--json"], [d / "rec.mcap"], ok=True)
    assert json.loads(r.stdout)["messages"] == kept


def test_a_killed_exports_staging_folder_is_removed_by_the_next_export(d):
    sys.path.insert(0, str(ROOT))
    from pipeline.mcap import atomic

    dead = subprocess.Popen(["true"])
    dead.wait()  # a process id that no longer runs
    out = d / "pq"
    out.mkdir()
    stale = out / f".nav.export.{atomic._host()}.p{dead.pid}.s1.abcdefgh.tmp"
    (stale / "imu__raw.parquet").parent.mkdir()
    (stale / "imu__raw.parquet").write_bytes(b"partial")
    live = out / f".nav.export.{atomic._host()}.p{os.getpid()}.s0.abcdefgh.tmp"  # this process: alive
    live.mkdir()
    r = run(["export", d / "nav.mcap", "--parquet", out], d)
    assert r.returncode == 0, r.stderr
    assert not stale.exists() and live.is_dir()
    live.rmdir()
    assert leftovers(d) == []
