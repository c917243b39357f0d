"""Outputs appear only when complete: write to a temporary file beside the target, fsync,
then rename into place. Inputs are never opened for writing.

Temporary names
---------------
A temporary file of the final name ``NAME`` is ``.NAME.<host>.p<pid>.s<start>.<random>.tmp``
(:func:`atomic_path` adds the final suffix before ``.tmp``, e.g. ``.a.rrd.<...>.rrd.tmp``,
for writers that choose a format by extension). ``host`` is the host name (dots replaced),
(at most 32 characters), ``pid`` the writer's process id and ``start`` its start time (clock ticks since boot, field
22 of ``/proc/<pid>/stat``, see proc(5); 0 where ``/proc`` is missing), so that a reused
process id is not mistaken for the writer.

A temporary name never exceeds NAME_MAX (255 bytes): for a long ``NAME`` (or suffix), the
``NAME`` field is cut and ends in ``~`` and a hash of the whole name (:func:`_name_field`),
so that a legal 255-character output name still gets its temporary file.

A writer killed with SIGKILL (or a power loss) cannot remove its temporary file; it is never
under the final name, but it takes space. When :func:`atomic_output` or :func:`atomic_path`
starts writing ``NAME``, it first removes the temporary files of the same ``NAME`` whose
writer is on this host and no longer alive (no such process, a zombie, or a process of that
id started at another time): see :func:`stale_temporaries`. Files of a live writer (a
concurrent run), of another host (a shared filesystem) or of any other name are kept.
"""

from __future__ import annotations

import contextlib
import errno
import os
import platform
import re
import tempfile
from pathlib import Path
from typing import BinaryIO, Iterator

from pipeline.errors import OutputError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_MODE = 0o666 & ~_umask()  # what open() would give a new file (mkstemp makes 0600)
_TMP_END = ".tmp"


def _host() -> str:
    """This host's name as one temp-name field: no dots, only ``[A-Za-z0-9_-]``
    (``platform.node()``: ``uname(2)``'s node name, what ``socket.gethostname()`` returns on
    POSIX, without importing ``socket``)."""
    name = platform.node() or "localhost"
    return re.sub(r"[^A-Za-z0-9_-]", "_", name)[:32]


def _proc_start_ticks(pid: int) -> int | None:
    """Start time of process ``pid`` in clock ticks after boot (proc(5), ``/proc/pid/stat``
    field 22); None if there is no such process; 0 if ``/proc`` is not available."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except FileNotFoundError:
        return None if os.path.isdir("/proc/self") else _alive_by_signal(pid)
    except OSError:
        return 0
    # the command name (field 2) is in parentheses and may contain spaces or ')'
    rest = stat[stat.rfind(b")") + 2:].split()
    if not rest or rest[0] == b"Z":  # field 3, state: a zombie has finished writing
        return None
    try:
        return int(rest[19])  # field 22
    except (IndexError, ValueError):
        return 0


def _alive_by_signal(pid: int) -> int | None:
    """0 if a process ``pid`` exists (signal 0 test, kill(2)), None if not."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except OSError:  # EPERM: exists, owned by someone else
        return 0
    return 0


def _writer_tag() -> str:
    pid = os.getpid()
    return f"{_host()}.p{pid}.s{_proc_start_ticks(pid) or 0}"


#: room a temporary name needs beyond the NAME field: ".", the writer tag (host <= 32, pid,
#: start ticks), mkstemp's 8 random characters, the dots, the suffix and ".tmp"
_NAME_MAX = 255
_TAG_ROOM = 1 + 1 + 32 + 2 + 10 + 2 + 20 + 1 + 8 + 1 + len(_TMP_END)


def _temp_suffix(suffix: str) -> str:
    """The final suffix kept in a temporary name (none if it is long)."""
    return suffix if len(suffix.encode()) <= 16 else ""


def _name_field(final_name: str, suffix: str) -> str:
    """The ``NAME`` field of a temporary name: ``final_name``, or for a name too long to
    fit in NAME_MAX with the rest, its start, ``~`` and 16 hex digits of its SHA-256."""
    room = _NAME_MAX - _TAG_ROOM - 16  # the longest suffix kept: the same field either way
    if len(final_name.encode()) <= room:
        return final_name
    import hashlib

    digest = hashlib.sha256(final_name.encode("utf-8", "surrogateescape")).hexdigest()[:16]
    head = final_name.encode("utf-8", "surrogateescape")[: room - 17].decode("utf-8", "ignore")
    return f"{head}~{digest}"


def _temp_pattern(final_name: str, suffix: str) -> re.Pattern:
    sfx = _temp_suffix(suffix)
    sfx = f"(?:{re.escape(sfx)})?" if sfx else ""
    return re.compile(rf"\.{re.escape(_name_field(final_name, suffix))}\.(?P<host>[A-Za-z0-9_-]+)\.p(?P<pid>\d+)"
                      rf"\.s(?P<start>\d+)\.[A-Za-z0-9_]+{sfx}{re.escape(_TMP_END)}")


def writer_alive(host: str, pid: int, start: int) -> bool:
    """Could the writer ``(host, pid, start)`` of a temporary file still be writing it?

    True for another host (it cannot be checked from here), for a live process ``pid`` whose
    start time is ``start`` (or unknown: 0), and when nothing can be decided; False when
    there is no such process on this host, it is a zombie, or it started at another time.
    """
    if host != _host():
        return True
    now = _proc_start_ticks(pid)
    if now is None:
        return False
    return now == 0 or start == 0 or now == start


def stale_temporaries(path: str | Path) -> list[Path]:
    """Temporary files of the final name ``path`` (module docstring) left by writers that are
    no longer alive on this host (:func:`writer_alive` False), sorted."""
    path = Path(path)
    pat = _temp_pattern(path.name, path.suffix)
    head = f".{_name_field(path.name, path.suffix)}."
    out = []
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return []
    for e in entries:
        if not (e.name.startswith(head) and e.name.endswith(_TMP_END)):
            continue
        m = pat.fullmatch(e.name)
        if m is None:
            continue
        if not writer_alive(m["host"], int(m["pid"]), int(m["start"])):
            out.append(Path(e.path))
    return sorted(out)


def remove_stale_temporaries(path: str | Path) -> list[Path]:
    """Remove :func:`stale_temporaries` of ``path``; return those removed (a file another
    run removed first is not an error)."""
    removed = []
    for p in stale_temporaries(path):
        with contextlib.suppress(FileNotFoundError):
            if p.is_dir() and not p.is_symlink():  # a staging folder (pipeline.tables.export)
                import shutil

                shutil.rmtree(p)
            else:
                os.unlink(p)
            removed.append(p)
    return removed


def _mkstemp(path: Path, suffix: str) -> tuple[int, str]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(OSError):  # cleaning is best effort; writing must still work
        remove_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{_name_field(path.name, suffix)}.{_writer_tag()}.",
                               suffix=_temp_suffix(suffix) + _TMP_END, dir=path.parent)
    os.chmod(tmp, _MODE)
    return fd, tmp


def reserve_temporary(path: str | Path) -> Path:
    """A new, empty, uniquely named temporary file beside ``path`` (the module's temporary
    naming: a killed run's file is removed by the next run of ``path``), for a caller that
    renames it into place itself (``process --in-place``: two concurrent runs never share
    a name). The caller removes it on failure."""
    path = Path(path)
    try:
        fd, tmp = _mkstemp(path, "")
    except OSError as e:
        raise _output_error(e, path) from e
    os.close(fd)
    return Path(tmp)


#: flush to disk in the background every this many bytes (0: leave it all to the final fsync)
WRITEBACK_BYTES = 8 << 20

_fdatasync = getattr(os, "fdatasync", os.fsync)

#: environment variable: ``0`` keeps written outputs in the page cache even where
#: :func:`drop_written` was asked for (the batch workers)
DROP_ENV = "INSGPS_DROP_WRITTEN"

_drop_written = False


def drop_written(on: bool = True) -> bool:
    """Whether the outputs this process writes from now on leave the page cache once they
    are on disk; returns the previous setting. ``on`` is ignored (the setting stays off)
    with ``INSGPS_DROP_WRITTEN=0`` or where ``posix_fadvise`` is missing.

    With it, every background ``fdatasync`` of :class:`_WritebackFile` is followed by
    ``posix_fadvise(POSIX_FADV_DONTNEED)`` over what it made durable, and the final ``fsync``
    by the same over the whole file (posix_fadvise(2): the kernel drops the clean pages of
    the range from the page cache). The pages return to the free lists, and the next
    megabytes written (of this output or the next) take them again instead of pages the
    page cache has not used yet.

    The local batch workers turn it on (:func:`pipeline.batch.runner._worker_main`): a batch
    writes 73 MB per hour of recording, more than the page cache keeps for long once a
    fleet's recordings go through it, and whoever reads an output later reads it from the
    disk. Measured on this project's 2-CPU virtual machines (one hour of data per file,
    ``process_recording`` as a worker runs it, into new outputs kept, medians of six files
    per process):

    * at some hours (three runs of each), two such processes side by side took 0.81-0.87 s per file with the
      outputs' pages kept and 0.70-0.76 s with them dropped, against 0.66-0.78 s for one
      alone either way. The kernel time per file beside a second writer was 0.10-0.11 s
      with the pages kept and 0.036-0.041 s dropped; alone, 0.03-0.06 s both ways. The
      pages the page cache had not used yet were what cost;
    * at other hours, two of them spent 0.04-0.06 s of kernel time per file either way and
      dropping changed nothing (the two processes of a run: 0.94 / 1.14 s per file dropped,
      0.90 / 1.17 s kept).

    ``insgps batch`` 8 x 1 h, default against ``INSGPS_DROP_WRITTEN=0``, 6 rounds
    alternated: ``--jobs 2`` 3.76 vs 4.00 s and ``--jobs 1`` 6.31 vs 6.48 s at the first
    kind of hour, 4.47 vs 4.54 s and 7.15 vs 7.14 s at the second. ``insgps process`` keeps
    the pages: a user often reads the output at once (``insgps view``, a dataframe).
    """
    global _drop_written
    prev = _drop_written
    _drop_written = bool(on) and hasattr(os, "posix_fadvise") and os.environ.get(DROP_ENV, "") != "0"
    return prev


def drop_cached(path: str | Path) -> None:
    """Drop the clean page-cache pages of the file at ``path`` (a finished output that this
    process read back once more, e.g. for its Rerun recording). Advice only: nothing happens
    where ``posix_fadvise`` is missing or the file cannot be opened."""
    if not hasattr(os, "posix_fadvise"):
        return
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        _drop_pages(fd)
    finally:
        os.close(fd)


def _drop_pages(fd: int, length: int = 0) -> None:
    """Drop the clean page-cache pages of ``fd``'s first ``length`` bytes (0: all).
    Advice only: a failure changes nothing else and is ignored."""
    try:
        os.posix_fadvise(fd, 0, length, os.POSIX_FADV_DONTNEED)
    except OSError:
        pass


class _WritebackFile:
    """A binary file flushed to disk in the background while it is written: every
    :data:`WRITEBACK_BYTES`, a thread of its own calls ``fdatasync(2)`` on it, so that the
    disk writes while the output is still being produced and the final ``fsync`` has only
    the tail left to wait for. The thread spends its time waiting on the disk, not on the
    CPU. (Measured on this project's machines, 74 MB written in 4 MB pieces with 16 ms of
    computing between them: the final fsync waited 0.11 s alone, 0.09 s after starting
    writeback with ``sync_file_range(2)`` every 16 MB, 0.02 s after background
    ``fdatasync``; the writing itself took as long in all three.)

    An error of a background flush is kept and raised when the file is closed
    (:meth:`stop`): after a failed flush, a later ``fsync`` may report success.
    """

    def __init__(self, f) -> None:
        import threading

        self._f = f
        self._drop = _drop_written
        self._done = 0
        self._kicked = 0
        self._cond = threading.Condition()
        self._pending = False
        self._stopping = False
        self._error: OSError | None = None
        self._thread = threading.Thread(target=self._run, name="insgps-writeback", daemon=True)
        self._thread.start()

    def write(self, b) -> int:
        n = self._f.write(b)
        self._done += len(b)
        if self._done - self._kicked >= WRITEBACK_BYTES:
            self._f.flush()
            self._kicked = self._done
            with self._cond:
                self._pending = True
                self._cond.notify()
        return n

    def _run(self) -> None:
        fd = self._f.fileno()
        while True:
            with self._cond:
                while not (self._pending or self._stopping):
                    self._cond.wait()
                if self._stopping:
                    return
                self._pending = False
                synced = self._kicked  # written and flushed to the OS before this kick
            try:
                _fdatasync(fd)
            except OSError as e:
                self._error = e
                return
            if self._drop:
                _drop_pages(fd, synced)

    def stop(self) -> OSError | None:
        """End the background flushes (waits for one in progress); the error of one, if any."""
        with self._cond:
            self._stopping = True
            self._cond.notify()
        self._thread.join()
        return self._error

    def __getattr__(self, name):
        return getattr(self._f, name)


def _output_error(e: OSError, path: Path) -> OutputError:
    reason = "disk full" if e.errno == errno.ENOSPC else (e.strerror or str(e))
    return OutputError(f"cannot write output: {reason}", path=path)


@contextlib.contextmanager
def atomic_output(path: str | Path, mode: str = "wb") -> Iterator[BinaryIO]:
    """Open a temporary file next to ``path``; on success rename it to ``path``.

    Stale temporary files of ``path`` are removed first (module docstring). On any exception
    the temporary file is removed and nothing appears under ``path``. ``OSError`` (e.g.
    ENOSPC) is re-raised as :class:`OutputError` naming the file.
    """
    path = Path(path)
    ok = False
    tmp = None
    try:
        fd, tmp = _mkstemp(path, "")
        with os.fdopen(fd, mode) as f:
            wf = _WritebackFile(f) if (WRITEBACK_BYTES and "b" in mode) else None
            try:
                yield f if wf is None else wf
                f.flush()
            finally:
                err = wf.stop() if wf is not None else None
            if err is not None:
                raise err
            os.fsync(f.fileno())
            if wf is not None and wf._drop:
                _drop_pages(f.fileno())
        os.replace(tmp, path)
        ok = True
    except OSError as e:
        raise _output_error(e, path) from e
    finally:
        if not ok and tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Like :func:`atomic_output` for writers that want a path (e.g. Rerun's ``save``); the
    temporary name ends in ``path``'s suffix + ``.tmp``."""
    path = Path(path)
    ok = False
    tmp = None
    try:
        fd, tmp = _mkstemp(path, path.suffix)
        os.close(fd)
        yield Path(tmp)
        os.replace(tmp, path)
        ok = True
    except OSError as e:
        raise _output_error(e, path) from e
    finally:
        if not ok and tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
