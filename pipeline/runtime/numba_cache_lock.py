"""numba's on-disk cache made safe for processes that compile at the same time.

numba's cache (``cache=True``) keeps, per function, an index file mapping each compiled
signature to a data file ``<name>.<k>.nbc``; saving a new signature reads the index, picks
the first unused ``k``, writes the index, then the data (``IndexDataCacheFile.save``, numba
0.61-0.68). Two processes saving two signatures of one function at the same moment can
both pick the same ``k``: the index then names one signature and the data file holds the
other's machine code, which a later process loads and runs on arguments of the other type
(wrong results or a crash, without an error). A cold cache compiled by ``insgps batch
--jobs 2`` workers, or by dask workers, is exactly that situation.

:func:`install` adds an import hook that, once ``numba.core.caching`` is imported, wraps
``IndexDataCacheFile.save`` in an exclusive and ``load`` in a shared ``flock(2)`` on a lock
file in the cache directory, so that saving a signature (index and data) is atomic with
respect to every other save and load of the same directory. Where the lock file cannot be
created (a read-only directory) or ``fcntl`` is missing (Windows), numba's behaviour is
unchanged; so it is with a numba other than the version this was tested on
(:mod:`pipeline.runtime.numba_versions`): nothing is installed.
"""

from __future__ import annotations

import contextlib
import os
import sys

from pipeline.runtime.import_hooks import install as _install_hook
from pipeline.runtime.numba_versions import tested as _tested

_TARGET = "numba.core.caching"
LOCK_NAME = ".insgps-numba-cache.lock"

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None


@contextlib.contextmanager
def _flock(directory: str, exclusive: bool):
    fd = None
    try:
        fd = os.open(os.path.join(directory, LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        fd = None
    try:
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        yield
    finally:
        if fd is not None:
            os.close(fd)  # releases the lock


def patch(caching) -> bool:
    """Wrap ``caching.IndexDataCacheFile.save`` / ``load`` (once); False if not possible."""
    cls = getattr(caching, "IndexDataCacheFile", None)
    if fcntl is None or cls is None or not hasattr(cls, "save") or not hasattr(cls, "load"):
        return False
    if getattr(cls, "_insgps_locked", False):
        return True
    save, load = cls.save, cls.load

    def locked_save(self, key, data):
        with _flock(self._cache_path, True):
            return save(self, key, data)

    def locked_load(self, key):
        with _flock(self._cache_path, False):
            return load(self, key)

    locked_save.__doc__, locked_load.__doc__ = save.__doc__, load.__doc__
    cls.save, cls.load = locked_save, locked_load
    cls._insgps_locked = True
    return True


def _exec_and_patch(exec_module, module):
    exec_module(module)
    patch(module)


#: the distributions whose tested versions this patch needs (pipeline.runtime.numba_versions)
REQUIRES = ("numba",)


def install() -> bool:
    """Patch now if numba's caching module is loaded, else when it is imported; nothing (False)
    when numba is not the version tested."""
    if not _tested(REQUIRES):
        return False
    if not _install_hook(_TARGET, _exec_and_patch):
        return patch(sys.modules[_TARGET])
    return True
