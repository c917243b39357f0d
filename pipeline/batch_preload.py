"""Imported once by the fork server of ``insgps batch`` (the ``forkserver`` start method's
preload, :data:`pipeline.batch.PRELOAD`); not meant to be imported anywhere else.

* The fork server dies with the batch process: prctl(2) ``PR_SET_PDEATHSIG`` = SIGKILL
  (Linux; the batch process started the server). Every worker is forked from the server and
  sets the same signal for itself (:func:`pipeline.batch._watch_parent`), so killing the
  batch process, even with SIGKILL, ends the server and then the workers at once: none goes
  on writing outputs as an orphan.
* The processing modules (numpy, numba, the navcore kernels' dispatchers) are imported here
  once, so a worker forked from the server starts without paying the imports.
"""

from __future__ import annotations

import signal
import sys


def die_with_parent(sig: int = signal.SIGKILL) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent exits (Linux
    prctl(2) ``PR_SET_PDEATHSIG``, option 1). Returns False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl(1, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


# (if the batch process was gone before this, no worker can have been asked for and the
# server ends by itself: its "alive" pipe is at end of file)
die_with_parent()

import pipeline.process  # noqa: E402,F401  (the point of this module: import once, fork many)
