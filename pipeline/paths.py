"""The files a command reads and writes: one guard that every command uses.

* :func:`check_outputs` refuses an output path that is, or resolves to (a symbolic link,
  ``..``, a hard link: the same ``st_dev``/``st_ino``), one of the command's inputs or
  another of its outputs. Every command calls it
  with all its inputs and all its outputs (main output, ``--rrd``, ``--plot``,
  ``--config-out``, each file of a Parquet folder, batch outputs) before it writes anything.
* :func:`regular_input` refuses an input that is not a regular file (a FIFO, a device, a
  folder) with one line, without opening it: a FIFO with no writer would block an
  ``open``, and a pipe cannot be read twice or seeked.
* :func:`safe_component` turns an untrusted name (a topic, a recording stem, metadata) into
  one path component that stays inside the folder it is joined to; :func:`inside` checks it.
* :func:`pipeline.errors.printable` escapes control characters (ESC, newline, ...) of a name before it is
  printed to a terminal.
"""

from __future__ import annotations

import hashlib
import os
import re
import stat
from pathlib import Path
from typing import Iterable, Mapping

from pipeline.errors import ConfigError, InputFormatError, printable

#: longest file name the common Linux file systems accept (NAME_MAX)
NAME_MAX = 255


def _identity(p: Path) -> tuple[str, tuple[int, int] | None]:
    """The resolved absolute path of ``p`` and, if it exists, its (st_dev, st_ino)."""
    real = os.path.realpath(os.path.abspath(p))
    try:
        st = os.stat(real)
        return real, (st.st_dev, st.st_ino)
    except OSError:
        return real, None


def _named(items, role: str) -> list[tuple[str, Path]]:
    if isinstance(items, Mapping):
        return [(str(k), Path(v)) for k, v in items.items() if v is not None]
    return [(role, Path(v)) for v in items if v is not None]


def check_outputs(inputs: Iterable | Mapping, outputs: Iterable | Mapping) -> None:
    """Refuse outputs that would overwrite an input or another output.

    Parameters
    ----------
    inputs, outputs : paths, or ``{role: path}`` (the role names the option in the error,
        e.g. ``"--rrd"``); None entries are ignored. A command that writes a folder
        passes every file it writes there.

    Raises
    ------
    ConfigError
        Naming the output and what it would overwrite.
    """
    def index(named):
        by = {}
        for role, p in named:
            real, ident = _identity(p)
            for key in (real, ident):
                if key is not None:
                    by.setdefault(key, (role, p))
        return by

    ins = index(_named(inputs, "an input"))
    seen: dict = {}
    for role, p in _named(outputs, "the output"):
        real, ident = _identity(p)
        keys = [k for k in (real, ident) if k is not None]
        hit = next((ins[k] for k in keys if k in ins), None)
        if hit is not None:
            raise ConfigError(f"{role} would overwrite the input {printable(str(hit[1]))} "
                              "(inputs are never modified)", path=str(p))
        hit = next((seen[k] for k in keys if k in seen), None)
        if hit is not None:
            raise ConfigError(f"{role} and {hit[0]} name the same file", path=str(p))
        for k in keys:
            seen[k] = (role, p)


def regular_input(path: str | Path, what: str = "input") -> Path:
    """``path`` if it is a regular file (after symbolic links); else an
    :class:`InputFormatError` in one line. Never opens the file."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise InputFormatError(f"no such {what} file", path=printable(str(p))) from None
    except OSError as e:
        raise InputFormatError(f"cannot read: {e.strerror or e}", path=printable(str(p))) from None
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO (pipe)" if stat.S_ISFIFO(st.st_mode) else "a folder" if stat.S_ISDIR(st.st_mode)
                else "a socket" if stat.S_ISSOCK(st.st_mode) else "a device")
        raise InputFormatError(f"{what} is {kind}, not a regular file; save it to a file first",
                               path=printable(str(p)))
    return p


_UNSAFE = re.compile(r"[^A-Za-z0-9_.\-=]")


def safe_component(name: str, *, limit: int = 200) -> str:
    """One path component made of an untrusted ``name``: characters other than letters,
    digits, ``_ . - =`` become ``_``; a name of dots only (``.``, ``..``) or empty gets a
    leading ``_``; a name longer than ``limit`` is cut and ends in a hash of the whole
    name (two long names stay apart)."""
    s = _UNSAFE.sub("_", name)
    if not s.strip("."):
        s = "_" + s
    if len(s) > limit:
        s = f"{s[:limit - 17]}~{hashlib.sha256(name.encode('utf-8', 'surrogatepass')).hexdigest()[:16]}"
    return s


def inside(folder: str | Path, path: str | Path) -> Path:
    """``path`` if it lies inside ``folder`` (lexically, after ``..``); else ConfigError."""
    f = os.path.normpath(os.path.abspath(folder))
    p = os.path.normpath(os.path.abspath(path))
    if not (p + os.sep).startswith(f.rstrip(os.sep) + os.sep) or p == f:
        raise ConfigError("an output path built from a name in the recording leaves the output folder",
                          path=printable(str(path)))
    return Path(path)
