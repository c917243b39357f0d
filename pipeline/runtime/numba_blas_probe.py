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
already imported (someone in the process uses it: no time to save), when numba is already set
up, or when the installed numba is not the version this was tested on
(:mod:`pipeline.runtime.numba_versions`).
"""

from __future__ import annotations

import sys

from pipeline.runtime.import_hooks import install as _install_hook
from pipeline.runtime.numba_versions import tested as _tested

_TARGET = "numba.np.arraymath"
_PROBE = "scipy.linalg.cython_blas"


def _exec_without_probe(exec_module, module):
    if _PROBE in sys.modules:
        return exec_module(module)
    sys.modules[_PROBE] = None
    try:
        return exec_module(module)
    finally:
        if _PROBE in sys.modules and sys.modules[_PROBE] is None:
            del sys.modules[_PROBE]


#: the distributions whose tested versions this patch needs (pipeline.runtime.numba_versions)
REQUIRES = ("numba",)


def install() -> bool:
    """Add the hook (once; nothing when numba's target is already set up or numba is not the
    version tested); True if the hook is in place."""
    if not _tested(REQUIRES):
        return False
    return _install_hook(_TARGET, _exec_without_probe)
