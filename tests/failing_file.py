"""A file object whose ``write`` fails like a full disk, for the tests of what a failed write
leaves behind (the atomic writer: nothing, and one error naming the output)."""

from __future__ import annotations

import errno
import os
import threading


class FailingFile:
    """Wraps a binary file: a ``write`` that would pass ``limit`` bytes in all raises
    ``OSError(ENOSPC)`` instead. With ``once``, only that write fails and the next ones
    succeed (only the error tells that the file is incomplete). ``threads`` holds the names
    of the threads that wrote."""

    def __init__(self, f, limit: int, *, once: bool = False) -> None:
        self._f = f
        self._left = limit
        self._once = once
        self.threads: set[str] = set()

    def write(self, b):
        self.threads.add(threading.current_thread().name)
        n = len(b)
        if n > self._left:
            if self._once:
                self._left = float("inf")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._left -= n
        return self._f.write(b)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *a):
        return self._f.__exit__(*a)
