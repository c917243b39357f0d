"""Loading cached kernels without numba's full target set-up.

Before numba loads a compiled function from its on-disk cache (``Cache.load_overload``,
numba 0.61-0.68), it calls ``target_context.refresh()`` "to ensure it is initialized". The
first call in a process imports and registers every lowering implementation numba has
(``numba.cpython.*``, ``numba.np.*``, typed containers, random generators, jitclass, ...)
and refreshes the typing context: about 0.23 s per process on this project's machines
(0.39 s without :mod:`navcore._blas_probe`), paid by every ``insgps`` run although a cached
function never needs them: rebuilding one is unpickling its descriptor and environment,
handing its object code to the JIT engine, and fetching the wrapper's address. The one piece
of set-up that loading does need is numba's runtime (NRT: the allocator and reference counts
used by the compiled code), and that is initialized here.

Loading a kernel also records the names its module defines (``JitEngine._load_defined_symbols``:
the engine answers "is this symbol defined?" from that set). numba walks the module's
functions and globals through llvmlite, three foreign calls per symbol, each taking and
releasing LLVM's lock and broadcasting two lock events: 0.087 s per process for the ~1,900
symbols of the default variant's kernels. :func:`defined_names` walks the same lists under one
acquisition of that lock, calling llvmlite's C functions directly: the same set of names,
0.01 s.

Everything that compiles still gets the full set-up: ``compile_extra`` (every compilation
path) refreshes both contexts itself, and the lowering lookup refreshes on its first miss, so
a cache miss, a new signature or a new function behaves exactly as in numba. Outputs are
unchanged: the loaded machine code is the same bytes either way.

:func:`install` patches ``numba.core.caching.Cache.load_overload`` once that module is
imported (or at once when it is). ``INSGPS_NUMBA_FULL_SETUP=1`` keeps numba's behaviour.
"""

from __future__ import annotations

import os
import sys

from navcore._import_hooks import install as _install_hook

_TARGET = "numba.core.caching"


def _walker():
    """The raw C functions of llvmlite that :func:`defined_names` calls, or None."""
    try:
        from llvmlite.binding import ffi

        lib = ffi.lib
        names = ("LLVMPY_ModuleFunctionsIter", "LLVMPY_FunctionsIterNext", "LLVMPY_DisposeFunctionsIter",
                 "LLVMPY_ModuleGlobalsIter", "LLVMPY_GlobalsIterNext", "LLVMPY_DisposeGlobalsIter",
                 "LLVMPY_IsDeclaration", "LLVMPY_GetValueName")
        fns = [getattr(lib, n)._cfn for n in names]
        lock = lib._lock
    except (ImportError, AttributeError):
        return None
    if not (hasattr(lock, "__enter__") and hasattr(lock, "__exit__")):
        return None
    return lock, fns


def defined_names(module) -> set[str]:
    """Names of the functions and global variables ``module`` (an llvmlite ModuleRef)
    defines, i.e. is not only declaring: the set numba's ``JitEngine._load_defined_symbols``
    builds, in one hold of LLVM's lock."""
    walker = _walker()
    if walker is None:
        return {v.name for vs in (module.functions, module.global_variables) for v in vs if not v.is_declaration}
    lock, (f_iter, f_next, f_dispose, g_iter, g_next, g_dispose, is_decl, get_name) = walker
    out: set[str] = set()
    with lock:
        for new, nxt, dispose in ((f_iter, f_next, f_dispose), (g_iter, g_next, g_dispose)):
            it = new(module)
            try:
                while True:
                    v = nxt(it)
                    if not v:
                        break
                    if not is_decl(v):
                        out.add(get_name(v).decode("utf-8"))
            finally:
                dispose(it)
    return out


def _patch_engine() -> bool:
    try:
        from numba.core import codegen
    except ImportError:  # pragma: no cover
        return False
    cls = getattr(codegen, "JitEngine", None)
    if cls is None or not hasattr(cls, "_load_defined_symbols") or _walker() is None:
        return False
    if getattr(cls, "_insgps_fast_symbols", False):
        return True

    def _load_defined_symbols(self, mod):
        self._defined_symbols |= defined_names(mod)

    _load_defined_symbols.__doc__ = cls._load_defined_symbols.__doc__
    cls._load_defined_symbols = _load_defined_symbols
    cls._insgps_fast_symbols = True
    return True


def patch(caching) -> bool:
    """Replace ``caching.Cache.load_overload`` and ``codegen.JitEngine._load_defined_symbols``
    (once); False if numba's layout differs."""
    cls = getattr(caching, "Cache", None)
    if cls is None or not all(hasattr(cls, a) for a in ("load_overload", "_load_overload", "_guard_against_spurious_io_errors")):
        return False
    if getattr(cls, "_insgps_fast_load", False):
        return True
    try:
        from numba.core.runtime import rtsys
    except ImportError:  # pragma: no cover - a numba without this layout
        return False
    if not hasattr(rtsys, "initialize"):  # pragma: no cover
        return False
    numba_load = cls.load_overload

    def load_overload(self, sig, target_context):
        rtsys.initialize(target_context)  # once per process; what loaded code needs
        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)
        # None when the guard swallows an I/O error: the caller compiles (as numba does)

    load_overload.__doc__ = numba_load.__doc__
    load_overload._insgps_numba = numba_load
    cls.load_overload = load_overload
    cls._insgps_fast_load = True
    _patch_engine()
    return True


def _exec_and_patch(exec_module, module):
    exec_module(module)
    patch(module)


def install() -> None:
    """Patch now if numba's caching module is loaded, else when it is imported."""
    if os.environ.get("INSGPS_NUMBA_FULL_SETUP", "") not in ("", "0"):
        return
    if not _install_hook(_TARGET, _exec_and_patch):
        patch(sys.modules[_TARGET])
