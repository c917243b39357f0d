"""The C allocator's thresholds for the ``insgps`` processes (glibc only).

A processing run allocates and frees arrays of 0.1-30 MB window after window (decoded IMU
columns, navigation outputs, encoded messages, chunk buffers). glibc serves an allocation of
at least ``M_MMAP_THRESHOLD`` bytes (128 KiB at start) with a fresh ``mmap`` and unmaps it
when freed, so each such array costs its page faults again. glibc raises the threshold by
itself after the first large ``free`` (its dynamic threshold, up to 32 MiB), which is why a
second run in the same process is faster than the first; the first run of every ``insgps``
process paid the faults.

:func:`tune` sets what the dynamic threshold converges to from the start (``mallopt(3)``):
``M_MMAP_THRESHOLD`` 32 MiB and ``M_TRIM_THRESHOLD`` 64 MiB (glibc's own ratio of 2 between
the two). Measured on this project's machines (``benchmarks/perf.py --child process``, A/B
in one session, medians): the first ``process`` of a 1 h recording on one core 0.947 vs
0.975 s, a second one 0.837 vs 0.844 s; a 24 h recording 15.55 vs 15.97 s; peak memory
1 h 212 vs 203 MB, 24 h 231 vs 230 MB.

It also sets ``M_ARENA_MAX`` to 1: every thread allocates from the one (main) arena. With
more than one CPU, ``process`` runs the engine, the side run and the compression on threads
of their own, and glibc gives each thread that allocates an arena of its own, whose free
memory the main arena's trim threshold does not bound: a 24 h recording peaked at 271-272 MB
with per-thread arenas and 231 MB with one (1 h: 226-238 vs 202-205 MB; 2 CPUs, the same
code side by side), with the same time per hour (warm 0.70 vs 0.70 s, median of 5 runs
alternated). The threads allocate little (a few arrays and buffers per input chunk), so they
hardly ever wait for the arena's lock. (The streaming pass used to call ``malloc_trim(3)``
every 16 input chunks for the same peak; that handed the heap's free pages back to the
kernel, to be faulted in again at once: 20,000 page faults and 0.05 s of system time per
hour of data.)

Only the ``insgps`` command (:func:`pipeline.cli.app.run`), the batch fork server
(:mod:`pipeline.batch.preload`), its workers and the benchmarks that time them call it
(:func:`pipeline.runtime.apply`); importing
``pipeline`` as a library never changes the process's allocator. It does nothing when the
C library is not glibc, when ``INSGPS_MALLOC_TUNING=0``, or when the user has chosen either
threshold or the number of arenas (``MALLOC_MMAP_THRESHOLD_``, ``MALLOC_TRIM_THRESHOLD_``,
``MALLOC_ARENA_MAX``, or the matching ``glibc.malloc.*`` tunables in ``GLIBC_TUNABLES``).
"""

from __future__ import annotations

import os

MMAP_THRESHOLD_BYTES = 32 << 20
TRIM_THRESHOLD_BYTES = 64 << 20
ARENA_MAX = 1
_M_TRIM_THRESHOLD = -1  # <malloc.h>
_M_MMAP_THRESHOLD = -3
_M_ARENA_MAX = -8

_done: bool | None = None


def _user_chose() -> bool:
    if any(k in os.environ for k in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_ARENA_MAX")):
        return True
    tun = os.environ.get("GLIBC_TUNABLES", "")
    return any(f"malloc.{k}" in tun for k in ("mmap_threshold", "trim_threshold", "arena_max"))


def _is_glibc() -> bool:
    try:
        return os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc")
    except (AttributeError, ValueError, OSError):
        return False


def tune() -> bool:
    """Set the thresholds (once per process); True if they were set by this call or an
    earlier one."""
    global _done
    if _done is not None:
        return _done
    _done = False
    if os.environ.get("INSGPS_MALLOC_TUNING", "") == "0" or _user_chose() or not _is_glibc():
        return False
    try:
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt
        mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        mallopt.restype = ctypes.c_int
        _done = (bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES))
                 and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
                 and bool(mallopt(_M_ARENA_MAX, ARENA_MAX)))
    except (OSError, AttributeError):
        _done = False
    return _done
