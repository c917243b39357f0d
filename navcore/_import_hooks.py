"""One import hook used by :mod:`navcore._blas_probe` and :mod:`navcore._numba_cache_lock`:
run code around the execution of one named module when it is first imported."""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys
from typing import Callable


class ModuleExecHook(importlib.abc.MetaPathFinder):
    """Finds module ``target`` with the normal path finder and has ``wrap(exec_module,
    module)`` execute it (``exec_module`` is the loader's own). Other imports are left alone."""

    def __init__(self, target: str, wrap: Callable) -> None:
        self.target = target
        self.wrap = wrap

    def find_spec(self, fullname, path, target=None):
        if fullname != self.target:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return None
        exec_module = spec.loader.exec_module
        wrap = self.wrap
        spec.loader.exec_module = lambda module: wrap(exec_module, module)  # this loader only
        return spec


def install(target: str, wrap: Callable) -> bool:
    """Add a :class:`ModuleExecHook` for ``target`` (once per target and wrapper); False when
    ``target`` is already imported (the caller acts on it directly)."""
    if target in sys.modules:
        return False
    if not any(isinstance(f, ModuleExecHook) and f.target == target and f.wrap is wrap for f in sys.meta_path):
        sys.meta_path.insert(0, ModuleExecHook(target, wrap))
    return True
