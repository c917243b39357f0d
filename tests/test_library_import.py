"""Importing ``navcore`` and ``pipeline`` (a notebook, a user's program next to its own numba
code) changes nothing outside them: numba's cache loading (``Cache.load_overload``), its
typeof registry, the rest of the modules the runtime patches touch, llvmlite's functions,
``sys.meta_path`` and the environment are those of an interpreter that never imported
them. Only the insgps processes tune numba (:mod:`pipeline.runtime`), and the same check
sees it when they do. And navcore opens no files and prints nothing."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: numba's modules that the runtime's patches change (or whose import they hook)
NUMBA_MODULES = ("numba", "numba.core.caching", "numba.core.codegen", "numba.core.environment",
                 "numba.core.runtime.nrtdynmod", "numba.core.typing.typeof", "numba.core.config",
                 "numba.core.entrypoints", "numba.np.arraymath")

_SNAPSHOT = r"""
import gc, importlib, json, os, sys
mode = sys.argv[1]
meta_before = list(sys.meta_path)
env_before = dict(os.environ)
out = {}
if mode == "runtime":  # what an insgps process does first (the check must see it)
    from pipeline import runtime
    runtime.apply()
if mode in ("library", "runtime"):
    import navcore, pipeline
    out["meta_path_same_after_packages"] = sys.meta_path == meta_before
    out["env_same_after_packages"] = dict(os.environ) == env_before
    # the modules a user's code goes on to import, and a kernel loaded from numba's cache
    import navcore.engine.engine, navcore.ins.rotations, navcore.sim.simulate, pipeline.tables.frames, pipeline.processing.process
    import numpy as np
    navcore.ins.rotations.quat_mult(np.array([1.0, 0, 0, 0]), np.array([0.0, 1, 0, 0]))
import numpy as np
import numba

@numba.njit
def plus_one(a):  # numba's own code in the same process: compiled, typed, run
    return a + 1.0

out["plus_one"] = plus_one(np.arange(3.0)).tolist()
out["meta_path_same"] = sys.meta_path == meta_before
# (polars sets its allocator's variable when it is imported: the changes are listed)
out["env_changed"] = sorted(k for k in env_before.keys() | os.environ.keys() if env_before.get(k) != os.environ.get(k))
out["gc_enabled"] = gc.isenabled()


def fp(f):
    f = getattr(f, "__func__", f)
    code = getattr(f, "__code__", None)
    return [getattr(f, "__module__", None), getattr(f, "__qualname__", None),
            code.co_filename if code else None, code.co_firstlineno if code else None]


def has_code(v):
    return hasattr(getattr(v, "__func__", v), "__code__")


names = sys.argv[2].split(",")
for name in names:
    importlib.import_module(name)
names += sorted(m for m in sys.modules if m == "llvmlite" or m.startswith("llvmlite."))
funcs = {}
for name in names:
    mod = sys.modules[name]
    for attr, v in list(vars(mod).items()):
        if has_code(v):
            funcs[f"{name}.{attr}"] = fp(v)
        elif isinstance(v, type) and v.__module__ == name:
            for a2, w in list(vars(v).items()):
                if has_code(w):
                    funcs[f"{name}.{attr}.{a2}"] = fp(w)
out["funcs"] = funcs
import numba.core.typing.typeof as typeof_mod
registry = typeof_mod.typeof_impl.registry
out["typeof_registry"] = {f"{t.__module__}.{t.__qualname__}": fp(f) for t, f in registry.items()}
out["typeof_ndarray_is_numbas"] = registry[np.ndarray] is typeof_mod._typeof_ndarray
from numba.core import caching
out["load_overload"] = fp(caching.Cache.load_overload)
out["load_overload_in_numba"] = caching.Cache.load_overload.__code__.co_filename == caching.__file__
import numba.np.arraymath
out["have_blas"] = numba.np.arraymath._HAVE_BLAS
print(json.dumps(out))
"""


def _snapshot(mode: str) -> dict:
    # without the variables a user sets to choose the tuning (a dask LocalCluster started by an
    # earlier test leaves OMP_NUM_THREADS and MALLOC_TRIM_THRESHOLD_ in this process's)
    env = {k: v for k, v in os.environ.items() if not _tuning_variable(k) or k.startswith("NUMBA_")}
    p = subprocess.run([sys.executable, "-c", _SNAPSHOT, mode, ",".join(NUMBA_MODULES)], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def _foreign(snap: dict) -> list[str]:
    """The functions of the snapshot whose code is this project's (navcore's, pipeline's)."""
    dirs = tuple(str(ROOT / d) + os.sep for d in ("navcore", "pipeline", "schemas"))
    entries = list(snap["funcs"].items()) + [(f"typeof[{k}]", v) for k, v in snap["typeof_registry"].items()]
    return [k for k, (_mod, _qual, filename, _line) in entries if filename and filename.startswith(dirs)]


def _tuning_variable(name: str) -> bool:
    """A variable the runtime sets or reads (BLAS threads, glibc's allocator, insgps's own)."""
    return (name in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS", "GLIBC_TUNABLES")
            or name.startswith(("MALLOC_", "INSGPS_", "NUMBA_")))


def _common(a: dict, b: dict) -> list[str]:
    return sorted(a.keys() & b.keys())


def test_importing_navcore_and_pipeline_leaves_numba_llvmlite_and_the_import_system_alone():
    plain = _snapshot("plain")  # a fresh interpreter that never imported navcore
    lib = _snapshot("library")
    assert lib["plus_one"] == plain["plus_one"] == [1.0, 2.0, 3.0]
    assert lib["meta_path_same_after_packages"] is True and lib["meta_path_same"] is True
    assert lib["env_same_after_packages"] is True and lib["gc_enabled"] is True
    assert [k for k in lib["env_changed"] if _tuning_variable(k)] == []
    # numba's cache loading, typing and the rest: the same functions, numba's and llvmlite's own
    assert lib["load_overload"] == plain["load_overload"] and lib["load_overload_in_numba"] is True
    assert lib["typeof_ndarray_is_numbas"] is True
    common = _common(lib["funcs"], plain["funcs"])
    assert "numba.core.caching.Cache.load_overload" in common and len(common) > 1000
    assert any(k.startswith("llvmlite.binding.") for k in common)
    assert [k for k in common if lib["funcs"][k] != plain["funcs"][k]] == []
    reg = _common(lib["typeof_registry"], plain["typeof_registry"])
    assert "numpy.ndarray" in reg
    assert [k for k in reg if lib["typeof_registry"][k] != plain["typeof_registry"][k]] == []
    assert _foreign(lib) == [] and _foreign(plain) == []
    assert lib["have_blas"] == plain["have_blas"]  # numba's own BLAS probe ran


def test_the_same_check_sees_the_runtime_of_an_insgps_process():
    # the insgps processes (pipeline.runtime.apply) do change these: the check above could fail
    plain = _snapshot("plain")
    tuned = _snapshot("runtime")
    assert tuned["plus_one"] == [1.0, 2.0, 3.0]
    assert tuned["meta_path_same"] is False and "OPENBLAS_NUM_THREADS" in tuned["env_changed"]
    assert tuned["load_overload"] != plain["load_overload"] and tuned["load_overload_in_numba"] is False
    assert tuned["typeof_ndarray_is_numbas"] is False
    changed = {k for k in _common(tuned["funcs"], plain["funcs"]) if tuned["funcs"][k] != plain["funcs"][k]}
    assert {"numba.core.caching.Cache.load_overload", "numba.core.codegen.JitEngine._load_defined_symbols",
            "numba.core.caching.IndexDataCacheFile.save"} <= changed
    assert "typeof[numpy.ndarray]" in _foreign(tuned)


# ---- navcore reads and writes no files and prints nothing

#: calls of a builtin that read, write or print
_BUILTINS = {"open", "print", "input", "breakpoint"}
#: methods that read or write files (pathlib, file objects; not ``replace``, which strings and
#: dataclasses have too: ``os.replace`` is in :data:`_OS`)
_METHODS = {"read_text", "write_text", "read_bytes", "write_bytes", "touch", "unlink", "mkdir", "rmdir",
            "rename", "symlink_to", "hardlink_to", "write", "writelines", "flush"}
#: modules whose import means files, output or logging
_MODULES = {"io", "pathlib", "shutil", "tempfile", "logging", "pickle", "builtins", "fileinput"}
#: functions of ``os`` that touch files or descriptors
_OS = {"open", "write", "read", "remove", "unlink", "rename", "replace", "mkdir", "makedirs", "rmdir",
       "removedirs", "fdopen", "system", "popen", "listdir", "scandir", "walk", "chdir", "symlink", "link",
       "truncate", "ftruncate", "utime", "chmod"}


def _io_in(tree: ast.AST) -> list[str]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id in _BUILTINS:
                found.append(f"{f.id}()")
            elif isinstance(f, ast.Attribute) and f.attr in _METHODS:
                found.append(f".{f.attr}()")
            elif (isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id == "os"
                  and f.attr in _OS):
                found.append(f"os.{f.attr}()")
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "sys" \
                and node.attr in ("stdout", "stderr", "stdin", "__stdout__", "__stderr__"):
            found.append(f"sys.{node.attr}")
        elif isinstance(node, ast.Import):
            found += [f"import {a.name}" for a in node.names if a.name.split(".")[0] in _MODULES]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                and node.module.split(".")[0] in _MODULES:
            found.append(f"from {node.module} import")
    return found


def test_navcore_reads_writes_and_prints_nothing():
    files = sorted((ROOT / "navcore").rglob("*.py"))
    assert len(files) > 20
    found = {str(f.relative_to(ROOT)): hits for f in files if (hits := _io_in(ast.parse(f.read_text())))}
    assert found == {}


def test_the_io_scan_finds_io():
    # the scan of the test above on code that does each thing it looks for
    code = ("import pathlib\nfrom io import StringIO\nimport os, sys\n"
            "def f(p):\n    print(1)\n    open(p).read()\n    pathlib.Path(p).write_text('x')\n"
            "    os.remove(p)\n    sys.stdout.write('y')\n")
    assert sorted(_io_in(ast.parse(code))) == sorted(
        ["import pathlib", "from io import", "print()", "open()", ".write_text()", "os.remove()",
         "sys.stdout", ".write()"])
