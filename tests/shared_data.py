"""Where the tests find the shared third-party captures (``../shared/data`` beside the project
root: gpsd's NMEA and UBX logs, pyubx2's, real recordings), and what a test that needs them
does without them.

A clone with no ``../shared`` passes its tests: those that need a folder of it are marked
with :func:`needs` and skip, the reason naming the missing folder. Under CI (the ``CI``
environment variable set, ``tests/conftest.py``) no test may skip: CI has ``../shared``, and
a skip there fails the run.
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def shared_data() -> Path:
    """The shared data folder: beside this checkout, or, in a git worktree placed elsewhere,
    beside the main checkout the worktree belongs to (its ``.git`` file names it)."""
    usual = ROOT.parent / "shared" / "data"
    if usual.is_dir():
        return usual
    git = ROOT / ".git"
    if git.is_file():  # a worktree: "gitdir: <main>/.git/worktrees/<name>"
        text = git.read_text(encoding="utf-8", errors="replace").strip()
        if text.startswith("gitdir:"):
            main = Path(text.split(":", 1)[1].strip()).resolve().parents[2]
            cand = main.parent / "shared" / "data"
            if cand.is_dir():
                return cand
    return usual


#: the shared captures (read in place, never written)
DATA = shared_data()
#: the marker every test needing :data:`DATA` carries (registered in ``tests/conftest.py``)
MARKER = "shared_data"


def path(*parts: str) -> Path:
    """``DATA / parts`` (a folder or file of the shared captures; it may be missing)."""
    return DATA.joinpath(*parts)


def missing(*folders: str) -> list[Path]:
    """The folders of ``folders`` (all of :data:`DATA` when none is given) that are not there."""
    wanted = [path(f) for f in folders] or [DATA]
    return [p for p in wanted if not p.is_dir()]


class Needs(list):
    """The marks of :func:`needs`: a list (a module's ``pytestmark``) that also decorates a
    test function."""

    def __call__(self, func):
        for mark in self:
            func = mark(func)
        return func


def needs(*folders: str) -> Needs:
    """Marks for a test (as a decorator) or a module (as ``pytestmark``) that reads
    ``folders`` of :data:`DATA`: the :data:`MARKER` marker, and a skip whose reason names the
    missing folder when one of them is missing."""
    gone = missing(*folders)
    marks = Needs([getattr(pytest.mark, MARKER)(*folders)])
    if gone:
        marks.append(pytest.mark.skip(reason="needs the shared captures " + ", ".join(str(p) for p in gone)
                                      + " (missing in this clone)"))
    return marks


def files(folder: str, pattern: str) -> list[Path]:
    """The files of ``DATA/folder`` matching ``pattern``, sorted; none when it is missing."""
    d = path(folder)
    return sorted(d.glob(pattern)) if d.is_dir() else []


def read(folder: str, *names: str) -> list[bytes]:
    """The bytes of ``DATA/folder/name`` for each name (nothing when the folder is missing:
    the tests that use them skip)."""
    if missing(folder):
        return []
    return [path(folder, n).read_bytes() for n in names]


#: the one parameter of a test parametrized over a missing folder's files (:func:`names`)
MISSING = "missing"


def names(folder: str, pattern: str) -> list[str]:
    """The names of :func:`files`, to parametrize a test over; ``[MISSING]`` when the folder is
    missing, so that the test is collected once and skips with :func:`needs`'s reason (an
    empty parameter set would skip with pytest's, which names no folder)."""
    found = [p.name for p in files(folder, pattern)]
    return found if found or not missing(folder) else [MISSING]
