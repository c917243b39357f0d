"""numba without SciPy's import at start-up.

When numba sets up its CPU target (the first compilation or cache load in a process) it
imports ``numba.np.arraymath``, which probes for a BLAS by importing
``scipy.linalg.cython_blas`` (``_HAVE_BLAS = _check_blas()``, numba 0.61-0.68). That
import brings in all of ``scipy.linalg`` (and, through SciPy's array-API layer,
``numpy.f2py``): 0.22 s of every ``insgps`` process, measured on this project's machines,
spent for nothing: the project's kernels use no BLAS (``tests/test_no_blas.py`` keeps it so).

:func:`install` adds an import hook that, only while ``numba.np.arraymath`` itself is being
imported, makes ``import scipy.linalg.cython_blas`` fail (a ``None`` entry in
``sys.modules``, the documented way to stop an import), then removes that entry. numba then
records that it found no BLAS, which changes a single helper (an inner product it then
computes with a loop); a later ``np.dot`` or ``np.linalg`` call in any jitted code still
imports SciPy's BLAS normally when it is compiled. Nothing is done when SciPy's BLAS module is
already imported (someone in the process uses it: no time to save) or numba is already set up.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys

_TARGET = "numba.np.arraymath"
_PROBE = "scipy.linalg.cython_blas"


class _SkipBlasProbe(importlib.abc.MetaPathFinder):
    """Finds ``numba.np.arraymath`` with the normal path finder and wraps its loader."""

    def find_spec(self, fullname, path, target=None):
        if fullname != _TARGET:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return None
        loader = spec.loader
        exec_module = loader.exec_module

        def exec_without_probe(module):
            if _PROBE in sys.modules:
                return exec_module(module)
            sys.modules[_PROBE] = None
            try:
                return exec_module(module)
            finally:
                if _PROBE in sys.modules and sys.modules[_PROBE] is None:
                    del sys.modules[_PROBE]

        loader.exec_module = exec_without_probe  # this module's loader instance only
        return spec


def install() -> None:
    """Add the hook (once; nothing when numba's target is already set up)."""
    if _TARGET in sys.modules or any(isinstance(f, _SkipBlasProbe) for f in sys.meta_path):
        return
    sys.meta_path.insert(0, _SkipBlasProbe())
