"""Process-wide tuning of the ``insgps`` processes: numba's and llvmlite's start-up and cache,
glibc's allocator, the BLAS threads and Python's garbage collector.

Everything here changes the whole process (third-party packages, the C library, the
interpreter), so only insgps's own processes apply it: the ``insgps`` console script
(:func:`pipeline.cli.app.run`), the batch fork server (:mod:`pipeline.batch.preload`) and its
workers (:func:`pipeline.batch.runner._worker_main`, and the tasks of a dask ``LocalCluster`` that
``insgps batch`` starts), and the benchmarks that time them. Importing ``navcore`` or
``pipeline`` (a notebook, a user's program, the tests' own process) changes nothing: numba,
llvmlite, ``sys.meta_path``, the allocator, the collector and the environment stay as they
were (``tests/test_library_import.py``).

=============================  ===========================================================
module                         what it changes
=============================  ===========================================================
:mod:`.numba_lean_start`       numba's import without ``scipy``, ``yaml``, ``importlib.metadata``
:mod:`.numba_blas_probe`       numba's CPU target set up without importing SciPy's BLAS
:mod:`.numba_cache_lock`       numba's cache index saved and loaded under ``flock``
:mod:`.numba_fast_load`        cached kernels loaded without numba's whole target set-up
:mod:`.blas_threads`           one OpenBLAS thread (``OPENBLAS_NUM_THREADS=1``)
:mod:`.allocator`              glibc's mmap / trim thresholds and one malloc arena
:mod:`.gcpolicy`               the cyclic collector off while starting (and frozen before fork)
=============================  ===========================================================

The numba patches are gated to the numba and llvmlite versions they were tested on
(:mod:`.numba_versions`): with any other version they install nothing and numba runs as
shipped. ``INSGPS_NUMBA_FULL_SETUP=1`` turns the numba patches off, ``INSGPS_BLAS_THREADS=0``,
``INSGPS_MALLOC_TUNING=0`` and ``INSGPS_GC_PAUSE=0`` the others.

Importing this package costs nothing: its modules are imported by :func:`apply`.
"""

from __future__ import annotations

__all__ = ["apply", "patch_numba"]


def patch_numba() -> dict[str, bool]:
    """Install the numba patches (each once, each only for the numba / llvmlite versions it
    was tested on); what each one did. Call it before numba is imported: the hooks of
    numba's import (lean start, BLAS probe) do nothing once it is."""
    from . import numba_blas_probe, numba_cache_lock, numba_fast_load, numba_lean_start

    return {
        "lean_start": numba_lean_start.install(),  # numba's import without scipy, yaml, importlib.metadata
        "blas_probe": numba_blas_probe.install(),  # numba without SciPy's BLAS import at start-up
        "cache_lock": numba_cache_lock.install(),  # numba's cache safe for processes compiling at once
        "fast_load": numba_fast_load.install(),  # cached kernels load without numba's whole set-up
    }


def apply() -> dict[str, bool]:
    """Everything an ``insgps`` process sets at its start, before numpy and numba are
    imported: one BLAS thread, the allocator's thresholds, the numba patches. The garbage
    collector's policy depends on the process (a command, the fork server, a worker) and is
    set by each of them (:mod:`.gcpolicy`). What was applied, by name."""
    from .allocator import tune
    from .blas_threads import limit_threads

    done = {"blas_threads": limit_threads(), "allocator": tune()}
    done.update(patch_numba())
    return done
