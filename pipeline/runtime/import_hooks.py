"""One import hook used by the numba patches of :mod:`pipeline.runtime`
(:mod:`~pipeline.runtime.numba_blas_probe`, :mod:`~pipeline.runtime.numba_lean_start`,
:mod:`~pipeline.runtime.numba_cache_lock`, :mod:`~pipeline.runtime.numba_fast_load`): run
code around the execution of one named module when it is first imported. Several wrappers of
one module nest (the first installed is outermost)."""

from __future__ import annotations

import importlib.machinery
import sys
from collections.abc import Callable


class ModuleExecHook:
    """Finds module ``target`` with the normal path finder and has ``wrap(exec_module,
    module)`` execute it (``exec_module`` is the loader's own; with several wrappers, the
    next one in). Other imports are left alone.

    A meta path finder by protocol (``find_spec`` is all the import system asks of one,
    Python's ``importlib`` documentation), not a subclass of ``importlib.abc.MetaPathFinder``:
    ``importlib.abc`` and ``typing`` would add ~0.02 s of imports to every ``insgps``
    command before its first line runs (the console script installs it first)."""

    def __init__(self, target: str, wrap: Callable) -> None:
        self.target = target
        self.wraps = [wrap]

    def find_spec(self, fullname, path, target=None):
        if fullname != self.target:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return None
        exec_module = spec.loader.exec_module
        for wrap in reversed(self.wraps):
            exec_module = _nested(wrap, exec_module)
        spec.loader.exec_module = exec_module  # this loader only
        return spec


def _nested(wrap: Callable, inner: Callable) -> Callable:
    return lambda module: wrap(inner, module)


def install(target: str, wrap: Callable) -> bool:
    """Add a :class:`ModuleExecHook` for ``target`` (once per target and wrapper); False when
    ``target`` is already imported (the caller acts on it directly)."""
    if target in sys.modules:
        return False
    for finder in sys.meta_path:
        if isinstance(finder, ModuleExecHook) and finder.target == target:
            if wrap not in finder.wraps:
                finder.wraps.append(wrap)
            return True
    sys.meta_path.insert(0, ModuleExecHook(target, wrap))
    return True
