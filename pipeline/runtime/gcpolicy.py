"""Python's cyclic garbage collector while an ``insgps`` process starts.

Starting is almost all importing (numpy, numba, llvmlite, the processing modules) and
loading numba's cached kernels: tens of thousands of objects created that live as long as
the process. The collector is generational; every object that survives a young collection is
looked at again by the older ones, and a full collection visits every object: 55-150 ms
each on this project's machines once numba is imported (51,000 objects tracked after
``import numba``, 60,000 with the processing modules; the time per object moves with the
machine's load). The fork server's boot of ``insgps batch`` (``pipeline.batch.preload``:
imports and the warm-up) ran 143 young, 13 middle and 2 full collections, 0.23 s of its
1.18 s, and then one more full collection before forking. What they found to free: 534
objects for the imports, 516 more for the first file's kernel loading, and none for every
later file (``process_recording`` of one hour of data creates no reference cycles).

:func:`pause` turns the collector off, and :func:`resume` moves every object alive at that
point into the collector's permanent generation (``gc.freeze``, which later collections
never visit) and turns it back on: the pattern Python's documentation gives for a process
that forks workers ("call gc.disable() early in the parent process, gc.freeze() right
before fork(), and gc.enable() early in child processes", ``gc.freeze``): the workers'
collections then do not write to the objects they share with the server either, which
would copy those pages into each of them.

:func:`paused_collection` turns it off for a block and back on after it, freezing nothing
(the process may go on: a notebook or a test calling :func:`pipeline.cli.app.main`). The
``insgps process`` and ``insgps ingest`` commands run in such a block, from the command
line's parsing to their end (:data:`pipeline.cli.app.NO_COLLECTION`): with the collector off,
what it would have freed is 1,146 objects for ``process`` of one hour of data (8,317 with
``--rrd``: Rerun's logging) and 1,319 for ``ingest`` of one hour of BP3010 + NMEA; the peak
memory of ``process --rrd`` of one hour was 543 MB against 539-542 MB with the collector on.

Only the batch fork server (:mod:`pipeline.batch.preload`, which pauses first and freezes
before it forks), its workers (:func:`pipeline.batch.runner._worker_main`, which resume at once) and
those two commands of the ``insgps`` command line use it; importing ``pipeline`` as a library never changes the collector.
``INSGPS_GC_PAUSE=0`` leaves the collector alone.
"""

from __future__ import annotations

import contextlib
import gc
import os
from typing import Iterator

_paused = False


def enabled() -> bool:
    """Whether :func:`pause` may turn the collector off (not with ``INSGPS_GC_PAUSE=0``)."""
    return os.environ.get("INSGPS_GC_PAUSE", "") != "0"


def pause() -> bool:
    """Turn the cyclic collector off for the start-up; True if this call did."""
    global _paused
    if not enabled() or not gc.isenabled():
        return False
    gc.disable()
    _paused = True
    return True


def resume() -> bool:
    """After :func:`pause` (in this process or the one it was forked from): freeze what is
    alive and turn the collector back on. True if it was paused."""
    global _paused
    if not _paused:
        return False
    gc.freeze()
    gc.enable()
    _paused = False
    return True


def paused() -> bool:
    """Whether :func:`pause` turned the collector off and :func:`resume` has not run yet."""
    return _paused


@contextlib.contextmanager
def paused_collection() -> Iterator[bool]:
    """The collector off inside the block and on again after it (an exception included),
    nothing frozen; yields whether it was turned off (not when it was off already, nor with
    ``INSGPS_GC_PAUSE=0``)."""
    if not enabled() or not gc.isenabled():
        yield False
        return
    gc.disable()
    try:
        yield True
    finally:
        gc.enable()
