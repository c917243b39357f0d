"""pipeline.mcap.atomic: temp-then-rename outputs, and the removal of temporary files left by
writers that were killed (never those of a live writer, another host or another name)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from pipeline.mcap import atomic
from pipeline.mcap.atomic import atomic_output, atomic_path, remove_stale_temporaries, stale_temporaries

ROOT = Path(__file__).resolve().parents[1]
CHUNKS = 64
CHUNK = 4096

# A writer of a known content (CHUNKS blocks of CHUNK bytes, block k filled from a seeded
# digest chain) through atomic_output or atomic_path. argv: final path, api ('output' or
# 'path'), mode: 'pause' prints READY after the first half and blocks until a line arrives
# on stdin, 'run' writes straight through.
WRITER = r"""
import hashlib, sys
from pathlib import Path
from pipeline.mcap.atomic import atomic_output, atomic_path
final, api, mode = sys.argv[1], sys.argv[2], sys.argv[3]
def blocks():
    h = b"seed-7"
    for k in range(%d):
        h = hashlib.sha256(h).digest()
        yield (h * (%d // len(h) + 1))[:%d]
def body(f):
    for k, b in enumerate(blocks()):
        f.write(b)
        if mode == "pause" and k == %d // 2:
            f.flush()
            print("READY", flush=True)
            sys.stdin.readline()
if api == "output":
    with atomic_output(final) as f:
        body(f)
else:
    with atomic_path(final) as tmp:
        with open(tmp, "wb") as f:
            body(f)
print("DONE", flush=True)
""" % (CHUNKS, CHUNK, CHUNK, CHUNKS)


def expected_content() -> bytes:
    """The writer's content computed here independently of any file."""
    out, h = [], b"seed-7"
    for _ in range(CHUNKS):
        h = hashlib.sha256(h).digest()
        out.append((h * (CHUNK // len(h) + 1))[:CHUNK])
    return b"".join(out)


def start_writer(final: Path, api: str, mode: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-c", WRITER, str(final), api, mode], env=env,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def wait_ready(p: subprocess.Popen) -> None:
    line = p.stdout.readline()
    assert line.strip() == b"READY", (line, p.stderr.read() if p.poll() is not None else b"")


def temps(d: Path) -> list[str]:
    return sorted(f.name for f in d.iterdir() if f.name.endswith(".tmp"))


def dead_pid() -> int:
    """The id of a process that has exited and been reaped."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_success_and_failure(tmp_path):
    out = tmp_path / "sub" / "a.bin"
    with atomic_output(out) as f:
        f.write(b"abc")
        assert not out.exists()
        names = temps(out.parent)
        assert len(names) == 1 and names[0].startswith(".a.bin.") and names[0].endswith(".tmp")
    assert out.read_bytes() == b"abc" and temps(out.parent) == []
    with pytest.raises(RuntimeError):
        with atomic_output(out) as f:
            f.write(b"partial")
            raise RuntimeError("boom")
    assert out.read_bytes() == b"abc" and temps(out.parent) == []
    with atomic_path(tmp_path / "b.rrd") as p:
        assert p.name.endswith(".rrd.tmp")
        p.write_bytes(b"xyz")
    assert (tmp_path / "b.rrd").read_bytes() == b"xyz" and temps(tmp_path) == []


def test_temp_name_records_host_pid_and_start(tmp_path):
    with atomic_output(tmp_path / "x.mcap") as f:
        name = temps(tmp_path)[0]
        m = atomic._temp_pattern("x.mcap", ".mcap").fullmatch(name)
        assert m is not None, name
        assert int(m["pid"]) == os.getpid()
        assert m["host"] == atomic._host()
        # field 22 of /proc/self/stat, read here independently
        stat = Path(f"/proc/{os.getpid()}/stat").read_text()
        assert int(m["start"]) == int(stat[stat.rfind(")") + 2:].split()[19])
        assert not stale_temporaries(tmp_path / "x.mcap")  # our own, live
        f.write(b"1")


def test_which_temporaries_are_stale(tmp_path):
    host = atomic._host()
    me = os.getpid()
    my_start = atomic._proc_start_ticks(me)
    gone = dead_pid()
    zombie = subprocess.Popen([sys.executable, "-c", "pass"])
    deadline = time.monotonic() + 30
    while atomic._proc_start_ticks(zombie.pid) is not None and time.monotonic() < deadline:
        time.sleep(0.01)  # exited, not yet reaped: a zombie
    files = {
        f".a.mcap.{host}.p{gone}.s123.k3j_x.tmp": True,  # no such process
        f".a.mcap.{host}.p{zombie.pid}.s5.ab12.tmp": True,  # zombie
        f".a.mcap.{host}.p{me}.s{my_start + 1}.zz9.tmp": True,  # pid reused by another process
        f".a.mcap.{host}.p{gone}.s1.q.mcap.tmp": True,  # atomic_path form
        f".a.mcap.{host}.p{me}.s{my_start}.live1.tmp": False,  # this live process
        f".a.mcap.otherhost.p{gone}.s1.r.tmp": False,  # another host: cannot tell
        f".a.mcap.x.{host}.p{gone}.s1.r.tmp": False,  # temp of the final name a.mcap.x
        f".b.mcap.{host}.p{gone}.s1.r.tmp": False,  # another final name
        ".a.mcap.k2j3h4.tmp": False,  # no writer recorded
        f"a.mcap.{host}.p{gone}.s1.r.tmp": False,  # not hidden: not ours
    }
    for n in files:
        (tmp_path / n).write_bytes(b"x")
    (tmp_path / "a.mcap").write_bytes(b"final")
    stale = {p.name for p in stale_temporaries(tmp_path / "a.mcap")}
    assert stale == {n for n, s in files.items() if s}
    # a.mcap.x's own temp is stale from its point of view
    assert {p.name for p in stale_temporaries(tmp_path / "a.mcap.x")} == {f".a.mcap.x.{host}.p{gone}.s1.r.tmp"}
    removed = remove_stale_temporaries(tmp_path / "a.mcap")
    assert {p.name for p in removed} == stale
    assert sorted(f.name for f in tmp_path.iterdir()) == sorted(["a.mcap"] + [n for n, s in files.items() if not s])
    zombie.wait()


@pytest.mark.parametrize("api", ["output", "path"])
def test_killed_writer_temp_is_removed_by_rerun(tmp_path, api):
    ref_dir, run_dir = tmp_path / "ref", tmp_path / "run"
    ref_dir.mkdir(), run_dir.mkdir()
    final = run_dir / "out.mcap"
    p = start_writer(ref_dir / "out.mcap", api, "run")
    assert p.wait(60) == 0, p.stderr.read()
    reference = (ref_dir / "out.mcap").read_bytes()
    assert reference == expected_content()

    p = start_writer(final, api, "pause")
    wait_ready(p)
    left = temps(run_dir)
    assert len(left) == 1 and (run_dir / left[0]).stat().st_size >= CHUNK * (CHUNKS // 2)
    p.send_signal(signal.SIGKILL)
    assert p.wait(60) == -signal.SIGKILL
    assert not final.exists() and temps(run_dir) == left  # the stale temp is there, nothing final
    assert [x.name for x in stale_temporaries(final)] == left

    p = start_writer(final, api, "run")
    assert p.wait(60) == 0, p.stderr.read()
    assert temps(run_dir) == [] and sorted(f.name for f in run_dir.iterdir()) == ["out.mcap"]
    assert final.read_bytes() == reference


def test_live_writer_temp_survives_another_writers_cleanup(tmp_path):
    final = tmp_path / "out.mcap"
    (tmp_path / f".out.mcap.{atomic._host()}.p{dead_pid()}.s1.old.tmp").write_bytes(b"stale")
    live = start_writer(final, "output", "pause")
    try:
        wait_ready(live)
        live_tmp = [n for n in temps(tmp_path) if f".p{live.pid}." in n]
        assert len(live_tmp) == 1
        size = (tmp_path / live_tmp[0]).stat().st_size
        with atomic_output(final) as f:  # a concurrent writer of the same name
            f.write(b"second writer")
        assert final.read_bytes() == b"second writer"
        assert temps(tmp_path) == live_tmp  # the dead one's is gone, the live one's kept
        assert (tmp_path / live_tmp[0]).stat().st_size == size
        live.stdin.write(b"go\n")
        live.stdin.flush()
        assert live.wait(60) == 0, live.stderr.read()
    finally:
        if live.poll() is None:
            live.kill()
            live.wait()
    assert final.read_bytes() == expected_content()  # the last rename wins, complete
    assert temps(tmp_path) == []


def test_background_flushes_cover_the_file_and_the_final_fsync_still_runs(tmp_path, monkeypatch):
    calls = []
    flushed = threading.Event()

    def fake(fd):
        calls.append(os.fstat(fd).st_size)
        flushed.set()

    monkeypatch.setattr(atomic, "WRITEBACK_BYTES", 10_000)
    monkeypatch.setattr(atomic, "_fdatasync", fake)
    fsyncs = []
    real_fsync = os.fsync
    monkeypatch.setattr(atomic.os, "fsync", lambda fd: (fsyncs.append(fd), real_fsync(fd))[1])
    out = tmp_path / "o.bin"
    blocks = [hashlib.sha256(bytes([k])).digest() * 200 for k in range(20)]  # 6400 B each
    with atomic_output(out) as f:
        for k, b in enumerate(blocks):
            f.write(b)
            if k == 1:  # 12.8 kB written: a flush is due
                assert flushed.wait(10.0)
    assert out.read_bytes() == b"".join(blocks)
    assert len(fsyncs) == 1
    # the flush saw (at least) the bytes written before it was asked for
    assert calls[0] >= 2 * 6400 and calls == sorted(calls)


def test_a_failed_background_flush_fails_the_output(tmp_path, monkeypatch):
    import errno

    failed = threading.Event()
    monkeypatch.setattr(atomic, "WRITEBACK_BYTES", 1000)

    def broken(fd):
        failed.set()
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(atomic, "_fdatasync", broken)
    out = tmp_path / "o.bin"
    with pytest.raises(atomic.OutputError, match="Input/output error"):
        with atomic_output(out) as f:
            f.write(b"x" * 1500)
            assert failed.wait(10.0)
            f.write(b"y" * 500)
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


# ---- outputs' pages dropped from the page cache once on disk (atomic.drop_written)

def _write_blocks(path, n=64, size=64 << 10) -> bytes:
    blocks = [hashlib.sha256(k.to_bytes(4, "little")).digest() * (size // 32) for k in range(n)]
    with atomic_output(path) as f:
        for b in blocks:
            f.write(b)
    return b"".join(blocks)


@pytest.fixture
def restore_drop():
    prev = atomic._drop_written
    yield
    atomic._drop_written = prev


def test_dropped_output_leaves_the_page_cache_and_keeps_its_content(tmp_path, monkeypatch, restore_drop):
    from pagecache import resident_fraction

    monkeypatch.delenv(atomic.DROP_ENV, raising=False)
    monkeypatch.setattr(atomic, "WRITEBACK_BYTES", 256 << 10)
    atomic.drop_written(False)
    kept = _write_blocks(tmp_path / "kept.bin")  # 4 MiB
    assert atomic.drop_written(True) is False
    dropped = _write_blocks(tmp_path / "dropped.bin")
    # what was just written stays cached unless the writer asked for it to be dropped
    assert resident_fraction(tmp_path / "kept.bin") > 0.9
    assert resident_fraction(tmp_path / "dropped.bin") < 0.1
    # the content is on disk all the same (read back from it)
    assert (tmp_path / "dropped.bin").read_bytes() == dropped
    assert (tmp_path / "kept.bin").read_bytes() == kept
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_background_flushes_drop_only_what_they_made_durable(tmp_path, monkeypatch, restore_drop):
    monkeypatch.delenv(atomic.DROP_ENV, raising=False)
    monkeypatch.setattr(atomic, "WRITEBACK_BYTES", 256 << 10)
    synced, drops = [], []
    real_sync = atomic._fdatasync
    flushed = threading.Semaphore(0)

    def sync(fd):
        synced.append(os.fstat(fd).st_size)
        real_sync(fd)

    def drop(fd, length=0):
        drops.append(length)
        if length:
            flushed.release()

    monkeypatch.setattr(atomic, "_fdatasync", sync)
    monkeypatch.setattr(atomic, "_drop_pages", drop)
    atomic.drop_written(True)
    block = b"z" * (64 << 10)
    with atomic_output(tmp_path / "o.bin") as f:
        for k in range(3):  # three background flushes, each awaited before writing on
            for _ in range(4):  # 256 KiB: one kick
                f.write(block)
            assert flushed.acquire(timeout=10.0)
        f.write(block)  # a tail left for the final fsync
    assert len(synced) == 3
    # every drop after a background flush stays within the bytes that flush had on disk, in
    # order; the last one, after the final fsync, covers the whole file (length 0)
    assert drops[-1] == 0
    background = drops[:-1]
    assert len(background) == len(synced) and all(0 < d <= s for d, s in zip(background, synced))
    assert background == sorted(background)


def test_drop_written_is_off_by_default_and_can_be_refused(monkeypatch, restore_drop):
    code = ("import json\nfrom pipeline.mcap import atomic\nout = {'default': atomic._drop_written}\n"
            "out['prev'] = atomic.drop_written()\nout['now'] = atomic._drop_written\n"
            "out['prev2'] = atomic.drop_written(False)\nout['off'] = atomic._drop_written\nprint(json.dumps(out))")
    env = {k: v for k, v in os.environ.items() if k != atomic.DROP_ENV}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout) == {"default": False, "prev": False, "now": True, "prev2": True, "off": False}
    env[atomic.DROP_ENV] = "0"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout) == {"default": False, "prev": False, "now": False, "prev2": False, "off": False}
