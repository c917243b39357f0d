"""Loading cached kernels without numba's full target set-up.

Before numba loads a compiled function from its on-disk cache (``Cache.load_overload``,
numba 0.61-0.68), it calls ``target_context.refresh()`` "to ensure it is initialized". The
first call in a process imports and registers every lowering implementation numba has
(``numba.cpython.*``, ``numba.np.*``, typed containers, random generators, jitclass, ...)
and refreshes the typing context: about 0.23 s per process on this project's machines
(0.39 s without :mod:`pipeline.runtime.numba_blas_probe`), paid by every ``insgps`` run although a cached
function never needs them: rebuilding one is unpickling its descriptor and environment,
handing its object code to the JIT engine, and fetching the wrapper's address. What loading
does need is set up here: numba's runtime (NRT: the allocator and reference counts used by
the compiled code) and the symbols that compiled code may reference and that a registry adds
to LLVM's symbol table when it is imported. In numba's sources that is one module,
``numba.cpython.hashing`` (the interpreter's hash secret, ``_numba_hashsecret_*``, for
``hash()`` of strings and bytes); the C helpers and math functions are added when the
target context is created, which still happens. That module is imported before the object
code of a kernel that names one of those symbols (``_numba_hashsecret_...``, then in its
string table) is handed to LLVM, and before any kernel numba loads itself (below: an object
code that is not ELF), not for the others; none of the processing kernels hashes a string.
Its import (with ``numba.cpython.randomimpl`` and ``numba.core.unsafe.bytes``) takes
0.005-0.009 s once the processing modules are loaded (0.03-0.05 s before, some of which they
pay later anyway); the fork server's boot, A/B, 30 rounds: pairwise 0.992, 0.006 s.

Loading a kernel also records the names its module defines (``JitEngine._load_defined_symbols``:
the engine answers "is this symbol defined?" from that set). numba walks the module's
functions and globals through llvmlite, three foreign calls per symbol, each taking and
releasing LLVM's lock and broadcasting two lock events: 0.087 s per process for the ~1,900
symbols of the default variant's kernels. :func:`defined_names` walks the same lists under one
acquisition of that lock, calling llvmlite's C functions directly: the same set of names,
0.01 s.

A loaded kernel also carries the LLVM bitcode of its module "for linking": numba parses it
on every load (``CPUCodeLibrary._unserialize``, 1.2 MB and 0.09 s per process for the
default variant's kernels), although it is only read when a new compilation links the kernel
in. :func:`_unserialize` keeps the bitcode and parses it on the first such request
(``_get_module_for_linking``); the names the module defines are then read from the symbol
table of the kernel's object code (ELF, :func:`elf_defined_names`), which names the same
definitions (``tests/test_numba_fast_load.py`` compares the two sets). An object code that is
not 64-bit little-endian ELF (another platform) is loaded as numba loads it.

Environments. Each function in a loaded kernel has an environment (``numba.core.environment``:
the constants its code boxes, and the globals of the module it was defined in), rebuilt on
load by importing that module for its ``__dict__``. For numba's own functions inlined into a
kernel (``np.empty`` from ``numba.np.arrayobj``, ``numba.np.npyimpl``, ``numba.np.arraymath``,
...) that imports modules the full set-up would have imported: 0.08 s per process for the
default variant. Compiled nopython code reads an environment's constants, never its globals
(only object-mode lowering does, ``PyLower.get_env_body().globals``), so the environment of a
function of a ``numba.*`` module not yet imported gets a stand-in dict holding its
``__name__`` (what pickling the environment again needs); the module's globals are copied in
once it is imported (checked at the next load and before a compilation links a kernel).

Runtime. numba compiles its runtime module (NRT's atomic reference counts, ``NRT_incref`` /
``NRT_decref``, ``nrt_unresolved_abort``: LLVM IR built in Python) in every process that
loads or compiles a kernel: 0.02-0.03 s (``nrtdynmod.compile_nrt_functions``). The module is
now compiled with object caching on, as numba compiles a cached kernel, and its object code
and linking bitcode are kept in a file (``nrt-<key>.nbo`` beside the kernels' cache, in
``navcore/__pycache__`` or ``NUMBA_CACHE_DIR``); the next processes load it as numba loads a
cached kernel (``unserialize_library``). The key covers the module's IR text, numba's and
llvmlite's versions, LLVM's, the target (triple, CPU, features) and the optimization level;
the file carries a SHA-256 of its contents, and one that is missing, short or does not match
is never handed to LLVM: the module is compiled as numba compiles it, and the file rewritten
(written to a temporary name and renamed).

Typing. A kernel's first call in a process types its arguments in Python
(``typeof``); numba's rule for ``np.ndarray`` first asks whether the array is a
``numpy.ma.MaskedArray``, which imports ``numpy.ma``: 0.03 s. The rule installed here answers
for an argument whose type is exactly ``np.ndarray`` (a masked array is a subclass) with
numba's own helpers (``from_dtype``, ``map_layout``, ``types.Array``), and hands every other
argument, and every dtype numba does not support, to numba's rule.

Everything that compiles still gets the full set-up: ``compile_extra`` (every compilation
path) refreshes both contexts itself, and the lowering lookup refreshes on its first miss, so
a cache miss, a new signature or a new function behaves exactly as in numba. Outputs are
unchanged: the loaded machine code is the same bytes either way.

:func:`install` applies the six changes (:func:`patch`) once ``numba.core.caching`` is
imported (or at once when it is). ``INSGPS_NUMBA_FULL_SETUP=1`` keeps numba's behaviour, and
so does a numba or llvmlite other than the versions this was tested on
(:mod:`pipeline.runtime.numba_versions`): nothing is installed.
"""

from __future__ import annotations

import functools
import os
import sys

from pipeline.runtime.import_hooks import install as _install_hook
from pipeline.runtime.numba_versions import tested as _tested

_TARGET = "numba.core.caching"


@functools.cache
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


@functools.cache
def _elf_dtypes():
    """numpy layouts of an ELF64 section header and symbol table entry (ELF specification)."""
    import numpy as np

    shdr = np.dtype([("name", "<u4"), ("type", "<u4"), ("flags", "<u8"), ("addr", "<u8"), ("offset", "<u8"),
                     ("size", "<u8"), ("link", "<u4"), ("info", "<u4"), ("addralign", "<u8"), ("entsize", "<u8")])
    sym = np.dtype([("name", "<u4"), ("info", "u1"), ("other", "u1"), ("shndx", "<u2"), ("value", "<u8"),
                    ("size", "<u8")])
    return shdr, sym


def elf_defined_names(obj: bytes) -> set[str] | None:
    """Names of the symbols an ELF64 little-endian relocatable object defines (symbol table
    entries of type NOTYPE, OBJECT or FUNC with a section index other than ``SHN_UNDEF``;
    ELF specification, "Symbol Table"), or None if ``obj`` is not such an object."""
    import numpy as np

    if len(obj) < 64 or obj[:4] != b"\x7fELF" or obj[4] != 2 or obj[5] != 1:
        return None
    shdr_t, sym_t = _elf_dtypes()
    shoff = int.from_bytes(obj[0x28:0x30], "little")
    shentsize = int.from_bytes(obj[0x3A:0x3C], "little")
    shnum = int.from_bytes(obj[0x3C:0x3E], "little")
    if shentsize != shdr_t.itemsize or shnum == 0 or shoff + shnum * shentsize > len(obj):
        return None
    sh = np.frombuffer(obj, shdr_t, shnum, shoff)
    tables = np.flatnonzero(sh["type"] == 2)  # SHT_SYMTAB
    if tables.size != 1:
        return None
    st = sh[int(tables[0])]
    if int(st["entsize"]) != sym_t.itemsize or int(st["link"]) >= shnum:
        return None
    off, size = int(st["offset"]), int(st["size"])
    if off + size > len(obj):
        return None
    syms = np.frombuffer(obj, sym_t, size // sym_t.itemsize, off)
    strs = sh[int(st["link"])]
    s0, s1 = int(strs["offset"]), int(strs["offset"]) + int(strs["size"])
    if s1 > len(obj):
        return None
    strtab = bytes(obj[s0:s1])
    keep = syms["name"][(syms["shndx"] != 0) & ((syms["info"] & 0xF) <= 2) & (syms["name"] != 0)]
    out = set()
    for k in keep.tolist():
        end = strtab.find(b"\0", k)
        if end < 0:
            return None
        out.add(strtab[k:end].decode("utf-8"))
    return out


#: prefix of the LLVM symbols of the interpreter's hash secret, which ``numba.cpython.hashing``
#: adds to LLVM's symbol table when it is imported
_HASH_SECRET_PREFIX = b"_numba_hashsecret_"


def _add_hash_secret() -> None:
    """Import ``numba.cpython.hashing`` (once): it adds the hash-secret symbols (module doc)."""
    import numba.cpython.hashing  # noqa: F401


def _patch_library(codegen) -> bool:
    """Load cached kernels with their linking module parsed on first use (module doc)."""
    cls = getattr(codegen, "CPUCodeLibrary", None)
    if cls is None or not all(hasattr(cls, a) for a in ("_unserialize", "_get_module_for_linking",
                                                         "enable_object_caching", "_set_compiled_object",
                                                         "_finalize_final_module")):
        return False
    if getattr(cls, "_insgps_lazy_linking", False):
        return True
    import llvmlite.binding as ll

    numba_unserialize = cls.__dict__["_unserialize"].__func__
    numba_for_linking = cls._get_module_for_linking

    def _unserialize(klass, cg, state):
        name, kind, data = state
        names = elf_defined_names(data[0]) if kind == "object" else None
        if not names:
            _add_hash_secret()
            return numba_unserialize(klass, cg, state)
        if _HASH_SECRET_PREFIX in data[0]:  # the code reads the hash secret (module doc)
            _add_hash_secret()
        object_code, shared_bitcode = data
        self = cg.create_library(name)
        assert isinstance(self, klass)
        self.enable_object_caching()
        self._set_compiled_object(object_code)
        self._insgps_shared_bitcode = shared_bitcode  # parsed by _get_module_for_linking
        self._finalize_final_module()
        self._codegen._engine._defined_symbols |= names  # numba: the parsed module's names
        return self

    def _get_module_for_linking(self):
        if _PENDING:
            _fill_pending()
        bitcode = self.__dict__.pop("_insgps_shared_bitcode", None)
        if bitcode is not None:
            self._shared_module = ll.parse_bitcode(bitcode)
        return numba_for_linking(self)

    _get_module_for_linking.__doc__ = numba_for_linking.__doc__
    cls._unserialize = classmethod(_unserialize)
    cls._get_module_for_linking = _get_module_for_linking
    cls._insgps_lazy_linking = True
    return True


def _patch_engine(codegen) -> bool:
    """Collect a module's defined names in one hold of LLVM's lock (module doc)."""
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


_PENDING: dict[str, list[dict]] = {}
"""Environments' globals stood in for (module doc, "Environments"), by module name."""


def _fill_pending() -> None:
    """Give the stand-ins of the modules imported since their globals (a copy)."""
    for name in [n for n in _PENDING if n in sys.modules]:
        mod_globals = vars(sys.modules[name])
        for g in _PENDING.pop(name):
            g.update(mod_globals)


def _patch_environment() -> bool:
    """Rebuild the environments of numba's own functions without importing their modules
    (module doc, "Environments")."""
    try:
        from numba.core import environment
    except ImportError:  # pragma: no cover
        return False
    if getattr(environment, "_insgps_lazy_env", False):
        return True
    env_cls = getattr(environment, "Environment", None)
    numba_rebuild = getattr(environment, "_rebuild_env", None)
    lookup = getattr(environment, "lookup_environment", None)
    if env_cls is None or numba_rebuild is None or lookup is None or not hasattr(env_cls, "_memo"):
        return False

    def _rebuild_env(modname, consts, env_name):
        if not (isinstance(modname, str) and modname.startswith("numba.") and modname not in sys.modules):
            return numba_rebuild(modname, consts, env_name)
        env = lookup(env_name)
        if env is not None:
            return env
        g = {"__name__": modname}
        _PENDING.setdefault(modname, []).append(g)
        env = env_cls(g)
        env.consts[:] = consts
        env.env_name = env_name
        env_cls._memo[env_name] = env
        return env

    _rebuild_env.__doc__ = numba_rebuild.__doc__
    _rebuild_env._insgps_numba = numba_rebuild
    # an environment pickled into a cache entry names its rebuild function: this one must be
    # pickled by reference as numba's (loaded by name, whichever is installed then), never
    # by value with this closure (what cloudpickle does with a local function)
    _rebuild_env.__module__ = numba_rebuild.__module__
    _rebuild_env.__qualname__ = numba_rebuild.__qualname__
    environment._rebuild_env = _rebuild_env
    environment._insgps_lazy_env = True
    return True


def _patch_typeof() -> bool:
    """Type a plain ``np.ndarray`` argument without importing ``numpy.ma`` (module doc,
    "Typing")."""
    try:
        import numpy as np
        from numba.core import errors, types
        from numba.core.typing import typeof as typeof_mod
        from numba.np import numpy_support
    except ImportError:  # pragma: no cover
        return False
    numba_typeof = getattr(typeof_mod, "_typeof_ndarray", None)
    registry = getattr(getattr(typeof_mod, "typeof_impl", None), "registry", None)
    if numba_typeof is None or registry is None or registry.get(np.ndarray) is not numba_typeof:
        return registry is not None and getattr(registry.get(np.ndarray), "_insgps_numba", None) is not None

    def _typeof_ndarray(val, c):
        if type(val) is not np.ndarray:  # a subclass: maybe a masked array, numba decides
            return numba_typeof(val, c)
        try:
            dtype = numpy_support.from_dtype(val.dtype)
        except errors.NumbaNotImplementedError:  # an unsupported dtype: numba's error
            return numba_typeof(val, c)
        return types.Array(dtype, val.ndim, numpy_support.map_layout(val), readonly=not val.flags.writeable)

    _typeof_ndarray.__doc__ = numba_typeof.__doc__
    _typeof_ndarray._insgps_numba = numba_typeof
    typeof_mod.typeof_impl.register(np.ndarray)(_typeof_ndarray)
    return True


_NRT_MAGIC = b"insgps-nrt-object-1\n"


def _navcore_pycache():
    """``navcore/__pycache__``: where numba keeps the cache of navcore's kernels (beside their
    source), or None when navcore cannot be found."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.find_spec("navcore")
    if spec is None or not spec.origin:
        return None
    return Path(spec.origin).resolve().parent / "__pycache__"


def _nrt_cache_path(codegen, ir_text: str):
    """Where the runtime module compiled for this IR and target is kept, or None."""
    import hashlib
    from pathlib import Path

    try:
        import llvmlite
        import llvmlite.binding as ll
        import numba
        from numba.core import config

        key = repr((numba.__version__, llvmlite.__version__, ll.llvm_version_info, codegen.magic_tuple(),
                    config.OPT, sys.version_info[:2], ir_text))
        root = Path(config.CACHE_DIR) if config.CACHE_DIR else _navcore_pycache()
    except Exception:  # pragma: no cover - a numba without this layout
        return None
    if root is None:
        return None
    return root / f"nrt-{hashlib.sha256(key.encode()).hexdigest()[:24]}.nbo"


def _read_nrt(path):
    """``(object code, bitcode)`` of a runtime module file, or None (missing, short, or a
    checksum that does not match: never handed to LLVM)."""
    import hashlib
    import struct

    try:
        data = path.read_bytes()
    except OSError:
        return None
    head = len(_NRT_MAGIC) + 32 + 16
    if len(data) < head or not data.startswith(_NRT_MAGIC):
        return None
    digest = data[len(_NRT_MAGIC):len(_NRT_MAGIC) + 32]
    n_obj, n_bc = struct.unpack_from("<QQ", data, len(_NRT_MAGIC) + 32)
    body = data[head:]
    if len(body) != n_obj + n_bc or hashlib.sha256(body).digest() != digest:
        return None
    return body[:n_obj], body[n_obj:]


def _write_nrt(path, object_code: bytes, bitcode: bytes) -> None:
    """Keep the runtime module's object code for the next processes (written to a temporary
    file and renamed: a reader sees a whole file or none; failures are ignored)."""
    import hashlib
    import secrets
    import struct

    body = bytes(object_code) + bytes(bitcode)
    data = _NRT_MAGIC + hashlib.sha256(body).digest() + struct.pack("<QQ", len(object_code), len(bitcode)) + body
    tmp = path.with_name(f"{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask's mode, as numba's files
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    except OSError:
        pass


def _patch_nrt() -> bool:
    """Load numba's runtime module from object code kept on disk (module doc, "Runtime")."""
    try:
        from numba.core.runtime import nrtdynmod
    except ImportError:  # pragma: no cover
        return False
    if getattr(nrtdynmod, "_insgps_nrt_cache", False):
        return True
    numba_compile = getattr(nrtdynmod, "compile_nrt_functions", None)
    create = getattr(nrtdynmod, "create_nrt_module", None)
    if numba_compile is None or create is None:  # pragma: no cover
        return False

    def compile_nrt_functions(ctx):
        ir_mod, library = create(ctx)
        codegen = ctx.codegen()
        path = _nrt_cache_path(codegen, str(ir_mod))
        kept = _read_nrt(path) if path is not None else None
        if kept is not None:
            return codegen.unserialize_library((library.name, "object", kept))
        library.enable_object_caching()
        library.add_ir_module(ir_mod)
        library.finalize()
        if path is not None:
            _name, _kind, (object_code, bitcode) = library.serialize_using_object_code()
            _write_nrt(path, object_code, bitcode)
        return library

    compile_nrt_functions.__doc__ = numba_compile.__doc__
    compile_nrt_functions._insgps_numba = numba_compile
    nrtdynmod.compile_nrt_functions = compile_nrt_functions
    nrtdynmod._insgps_nrt_cache = True
    return True


def patch(caching) -> bool:
    """Replace ``caching.Cache.load_overload``, ``codegen.JitEngine._load_defined_symbols``,
    ``codegen.CPUCodeLibrary._unserialize`` / ``_get_module_for_linking`` and
    ``environment._rebuild_env`` (once, each where numba's layout is the one expected); False
    if the first is not possible."""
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
        if _PENDING:
            _fill_pending()

        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)
        # None when the guard swallows an I/O error: the caller compiles (as numba does)

    load_overload.__doc__ = numba_load.__doc__
    load_overload._insgps_numba = numba_load
    cls.load_overload = load_overload
    cls._insgps_fast_load = True
    from numba.core import codegen

    _patch_engine(codegen)
    _patch_library(codegen)
    _patch_environment()
    _patch_typeof()
    _patch_nrt()
    return True


def _exec_and_patch(exec_module, module):
    exec_module(module)
    patch(module)


#: the distributions whose tested versions this patch needs (pipeline.runtime.numba_versions)
REQUIRES = ("numba", "llvmlite")


def install() -> bool:
    """Patch now if numba's caching module is loaded, else when it is imported; nothing (False)
    with ``INSGPS_NUMBA_FULL_SETUP`` set or a numba or llvmlite other than the versions
    tested."""
    if os.environ.get("INSGPS_NUMBA_FULL_SETUP", "") not in ("", "0"):
        return False
    if not _tested(REQUIRES):
        return False
    if not _install_hook(_TARGET, _exec_and_patch):
        return patch(sys.modules[_TARGET])
    return True
