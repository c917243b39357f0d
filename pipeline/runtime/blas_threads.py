"""One BLAS thread for the ``insgps`` processes.

numpy's OpenBLAS starts one thread per CPU when it is loaded. After a call that it splits
over them, the extra threads busy-wait for a while before they sleep, so a call made by one
``insgps`` worker keeps a CPU busy that the other worker (or the other variant thread, or
the chunk compressor) needed. insgps spreads its own work over the CPUs (variants on
threads, ``batch --jobs N`` as processes) and its matrix products are small. Measured on
this project's 2-CPU machines: in a 2-CPU ``process`` of the default variants, 2.0 % of the
process's CPU samples were OpenBLAS's waiting loop (``blas_thread_server``), none with one
thread; ``batch`` of 8 one-hour files with ``--jobs 2`` (median of 8 runs, alternated with
``INSGPS_BLAS_THREADS=0``) kept the machine's CPUs busy for 5.74 instead of 5.92 CPU-s
(/proc/stat) and the batch process itself for 0.21 instead of 0.29 s; its wall time, 3.22
vs 3.23 s, did not change beyond the spread of the machine.

:func:`limit_threads` sets ``OPENBLAS_NUM_THREADS=1`` in the environment: it takes effect
when numpy is imported afterwards in this process, and in every process started from it
(the batch fork server and its workers, spawned workers). Only the ``insgps`` command
(:func:`pipeline.cli.app.run`), the batch fork server (:mod:`pipeline.batch.preload`), a spawned
worker and the benchmarks that time them call it (:func:`pipeline.runtime.apply`); importing
``pipeline`` as a library never changes it. A
thread count the user has chosen (``OPENBLAS_NUM_THREADS``, ``GOTO_NUM_THREADS`` or
``OMP_NUM_THREADS``, the variables OpenBLAS reads) is kept, and ``INSGPS_BLAS_THREADS=0``
leaves the default.
"""

from __future__ import annotations

import os
import sys

#: the environment variables OpenBLAS reads for its thread count, in its order
USER_VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def limit_threads() -> bool:
    """Ask for one OpenBLAS thread (see the module docstring). True if this call set it (numpy
    was not imported yet, the user had chosen nothing); False otherwise."""
    if os.environ.get("INSGPS_BLAS_THREADS", "") == "0":
        return False
    if any(v in os.environ for v in USER_VARIABLES):
        return False
    os.environ["OPENBLAS_NUM_THREADS"] = "1"  # for the processes started from this one, too
    return "numpy" not in sys.modules
