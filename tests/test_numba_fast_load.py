"""pipeline.runtime.numba_fast_load: cached kernels load without numba's full target set-up,
give the same results, and compiling afterwards still works. Each check runs in a fresh
process (the set-up happens once per process) that installs the numba patches as the insgps
processes do (:func:`pipeline.runtime.patch_numba`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# A module that numba's full set-up imports (CPUContext.load_additional_registries) and that
# nothing in a cache load needs.
REGISTRY_MODULE = "numba.typed.typeddict"
# The module of numba's array allocation (np.empty, ...) that quat_mult's environments name.
ENV_MODULE = "numba.np.arrayobj"

#: the first lines of every child: the numba patches, as an insgps process installs them
PATCH = "from pipeline import runtime; runtime.patch_numba()\n"

_CHILD = PATCH + textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import navcore.ins.rotations as rot
    from numba.core import caching, codegen
    p = np.array([0.9, 0.1, -0.3, 0.2]); q = np.array([0.5, -0.5, 0.5, 0.5])
    r = rot.quat_mult(p, q)
    out = {"quat": r.tolist(),
           "hits": sum(rot.quat_mult.stats.cache_hits.values()),
           "registries_loaded": %r in sys.modules,
           "hashing_imported": "numba.cpython.hashing" in sys.modules,
           "fast": bool(getattr(caching.Cache, "_insgps_fast_load", False)),
           "symbols": bool(getattr(codegen.JitEngine, "_insgps_fast_symbols", False)),
           "lazy": bool(getattr(codegen.CPUCodeLibrary, "_insgps_lazy_linking", False)),
           "locked": bool(getattr(caching.IndexDataCacheFile, "_insgps_locked", False))}
    lib = rot.quat_mult.overloads[rot.quat_mult.signatures[0]].library
    out["pending_bitcode"] = "_insgps_shared_bitcode" in lib.__dict__
    from numba.core.environment import Environment
    from pipeline.runtime import numba_fast_load as fl

    def envs(mod):  # the loaded environments of numba's functions in ``mod``
        return [e for e in list(Environment._memo.values()) if e.globals.get("__name__") == mod]

    out["arrayobj_imported"] = %r in sys.modules
    out["arrayobj_envs"] = len(envs(%r))
    out["arrayobj_env_filled"] = all("np" in e.globals for e in envs(%r))
    if "compile" in sys.argv:
        from numba import njit
        from numba.typed import List

        @njit
        def fresh(a, p, q):  # lowering only the full set-up registers; links quat_mult in
            lst = List()
            for x in a:
                lst.append(np.sin(x))
            s = 0.0
            for x in lst:
                s += x
            return s, np.sum(np.cos(a)), rot.quat_mult(p, q)

        a = np.linspace(0.0, 1.0, 7)
        s, c, pq = fresh(a, p, q)
        out["fresh"] = [s, c]
        out["fresh_quat"] = pq.tolist()
        out["fresh_ref"] = [float(np.sin(a).sum()), float(np.cos(a).sum())]
        out["pending_after"] = "_insgps_shared_bitcode" in lib.__dict__
        out["arrayobj_env_filled_after"] = all(e.globals is not None and "np" in e.globals
                                               for e in envs(%r))
        out["pending_envs_after"] = sorted(fl._PENDING)
    print(json.dumps(out))
    """
    % ((REGISTRY_MODULE,) + (ENV_MODULE,) * 4)
)


def _run(*args: str, full_setup: bool = False) -> dict:
    env = dict(os.environ)
    env.pop("INSGPS_NUMBA_FULL_SETUP", None)
    if full_setup:
        env["INSGPS_NUMBA_FULL_SETUP"] = "1"
    out = subprocess.run([sys.executable, "-c", _CHILD, *args], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _hamilton(p, q):
    w1, x1, y1, z1 = p
    w2, x2, y2, z2 = q
    return [w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2]


def test_cached_kernel_loads_without_the_registries():
    _run()  # the kernel is in the cache from here on (compiled now if the cache was cold)
    r = _run()
    assert r["fast"] and r["locked"] and r["symbols"] and r["lazy"]  # all patches are installed
    assert r["pending_bitcode"]  # the linking module was not parsed: nothing needed it
    assert r["hits"] == 1  # loaded from the cache, not compiled
    assert not r["registries_loaded"]
    assert not r["hashing_imported"]  # quat_mult does not read the hash secret
    expect = _hamilton([0.9, 0.1, -0.3, 0.2], [0.5, -0.5, 0.5, 0.5])
    assert max(abs(a - b) for a, b in zip(r["quat"], expect)) < 1e-15
    # numba's own behaviour, for comparison: the same machine code, the registries loaded
    full = _run(full_setup=True)
    assert full["registries_loaded"] and full["hashing_imported"] and not full["fast"] and not full["symbols"] and full["hits"] == 1
    assert not full["pending_bitcode"]
    assert full["quat"] == r["quat"]


def test_compiling_after_a_fast_load():
    _run()
    r = _run("compile")
    assert r["hits"] == 1  # quat_mult came from the cache before anything was compiled
    assert r["pending_bitcode"] and not r["pending_after"]  # linking fresh parsed it
    assert r["fresh_quat"] == r["quat"]
    assert abs(r["fresh"][0] - r["fresh_ref"][0]) < 1e-12
    assert abs(r["fresh"][1] - r["fresh_ref"][1]) < 1e-12


def test_environments_of_numbas_functions_without_their_modules():
    """A loaded kernel's environments of numba's own functions (np.empty's, from
    numba.np.arrayobj) are rebuilt without importing that module; once something compiles
    (and imports it), they get its globals."""
    _run()
    r = _run()
    assert r["hits"] == 1 and not r["arrayobj_imported"]
    assert r["arrayobj_envs"] >= 1 and not r["arrayobj_env_filled"]
    full = _run(full_setup=True)
    assert full["arrayobj_imported"] and full["arrayobj_envs"] >= 1 and full["arrayobj_env_filled"]
    assert full["quat"] == r["quat"]
    c = _run("compile")
    assert c["arrayobj_envs"] >= 1 and c["arrayobj_env_filled_after"] and c["pending_envs_after"] == []
    assert c["fresh_quat"] == c["quat"]


def _child(code: str, *, full_setup: bool = False) -> str:
    env = dict(os.environ)
    env.pop("INSGPS_NUMBA_FULL_SETUP", None)
    if full_setup:
        env["INSGPS_NUMBA_FULL_SETUP"] = "1"
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip().splitlines()[-1]


def test_stand_in_environment_pickles_as_numbas():
    """A cache entry written in a process with the stand-ins names numba's rebuild function
    (by reference), not a copy of this project's: numba's own loading reads it."""
    data = _child("""
        from pipeline import runtime; runtime.patch_numba()
        import numba.core.environment as E
        from numba.core import serialize
        env = E._rebuild_env(%r, [], "insgps_test_env")
        assert env.globals == {"__name__": %r}, env.globals  # a stand-in: not imported
        print(serialize.dumps(env).hex())
        """ % (ENV_MODULE, ENV_MODULE))
    raw = bytes.fromhex(data)
    assert b"numba.core.environment" in raw and b"_rebuild_env" in raw
    assert b"pipeline" not in raw and b"_PENDING" not in raw
    got = _child("""
        import json, sys
        from numba.core import serialize
        env = serialize.loads(bytes.fromhex(%r))
        print(json.dumps([type(env).__name__, "np" in env.globals, %r in sys.modules]))
        """ % (data, ENV_MODULE), full_setup=True)
    assert json.loads(got) == ["Environment", True, True]


def test_processed_file_same_as_with_numbas_full_setup(tmp_path):
    # every variant of the whole pipeline, kernels loaded either way: the same output file
    from test_heap_independence import PROCESS, _digest
    from test_process import write_sim_recording

    rec = write_sim_recording(tmp_path / "in.mcap", chunk_size=64 << 10, with_foreign=False)
    tuned = PATCH + PROCESS
    _digest(tuned, {}, rec, tmp_path / "warm.nav.mcap")  # every kernel in the cache
    fast = _digest(tuned, {"INSGPS_NUMBA_FULL_SETUP": ""}, rec, tmp_path / "a.nav.mcap")
    assert _digest(tuned, {"INSGPS_NUMBA_FULL_SETUP": "1"}, rec, tmp_path / "b.nav.mcap") == fast
    assert _digest(PROCESS, {}, rec, tmp_path / "c.nav.mcap") == fast  # and without the patches


def test_defined_names_are_numbas_set():
    # the walk under one lock gives exactly the set numba's own walk gives, on a module with
    # definitions, declarations and globals (the library of a kernel that calls others)
    import numpy as np
    from numba import njit

    from pipeline.runtime.numba_fast_load import defined_names
    from navcore.ins.rotations import quat_mult

    @njit
    def uses_others(p, q):
        return quat_mult(p, q) * np.sin(p[0])

    uses_others(np.ones(4), np.ones(4))
    lib = uses_others.overloads[uses_others.signatures[0]].library
    checked = 0
    for mod in (lib._final_module, lib._get_module_for_linking()):
        ref = {v.name for vs in (mod.functions, mod.global_variables) for v in vs if not v.is_declaration}
        declared = {v.name for vs in (mod.functions, mod.global_variables) for v in vs if v.is_declaration}
        assert ref and declared  # both kinds are there to be told apart
        assert defined_names(mod) == ref
        checked += 1
    assert checked == 2


def _cached_libdata(dispatcher):
    """The serialized libraries of a dispatcher's entries in numba's on-disk cache: the
    ``(name, kind, data)`` that a cache load hands to ``CPUCodeLibrary._unserialize``."""
    cache_file = dispatcher._cache._cache_file
    return [cache_file._load_data(name)[0] for name in cache_file._load_index().values()]


def test_object_code_names_are_the_linking_modules():
    # what the lazy load reads from the object code's symbol table is the set numba reads
    # from the parsed linking module, for a small kernel and one that links ~240 functions in
    import llvmlite.binding as ll
    import numpy as np

    from pipeline.runtime.numba_fast_load import defined_names, elf_defined_names
    from navcore.ins.rotations import quat_mult
    from navcore.filters.smoother import rts_closed_loop

    quat_mult(np.ones(4), np.ones(4))  # in the cache from here on
    K, n = 3, 15
    eye = np.broadcast_to(np.eye(n), (K, n, n)).copy()
    rts_closed_loop(np.zeros((K, n)), eye.copy(), eye.copy(), eye.copy(), np.zeros(K, np.int64))
    sizes = []
    for disp in (quat_mult, rts_closed_loop):
        entries = _cached_libdata(disp)
        assert entries
        for _name, kind, (obj, bitcode) in entries:
            assert kind == "object"
            names = elf_defined_names(obj)
            assert names and names == defined_names(ll.parse_bitcode(bitcode))
            sizes.append(len(names))
    assert max(sizes) > 100
    assert elf_defined_names(b"not an object") is None
    assert elf_defined_names(b"\x7fELF\x02\x01" + bytes(58)) is None  # no section headers


_HASH_MODULE = '''
from numba import njit


@njit(cache=True)
def str_hash(s):
    return hash(s)
'''

_HASH_CHILD = PATCH + """
import json, sys
sys.path.insert(0, sys.argv[1])
import hashmod
s = "heading drift"
print(json.dumps({"numba": hashmod.str_hash(s), "python": hash(s),
                  "hits": sum(hashmod.str_hash.stats.cache_hits.values())}))
"""


def test_cached_kernel_with_string_hash(tmp_path):
    # hash() of a string reads the interpreter's hash secret through symbols a registry adds
    # to LLVM's table when it is imported: a cache load must find them
    (tmp_path / "hashmod.py").write_text(_HASH_MODULE)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("INSGPS_NUMBA_FULL_SETUP", None)
    runs = []
    for _ in range(2):  # compile and save, then load
        out = subprocess.run([sys.executable, "-c", _HASH_CHILD, str(tmp_path)], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr[-3000:]
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    assert runs[0]["hits"] == 0 and runs[1]["hits"] == 1
    # the interpreter's hash secret differs from process to process: the loaded code reads
    # this process's
    assert runs[0]["numba"] == runs[0]["python"] and runs[1]["numba"] == runs[1]["python"]


# ---- the runtime module kept as object code (module doc, "Runtime")

_NRT_CHILD = PATCH + textwrap.dedent(
    """
    import json, sys
    from pathlib import Path
    import numpy as np
    import navcore.ins.rotations as rot
    from numba import njit
    from numba.core.runtime import nrtdynmod, rtsys
    p = np.array([0.9, 0.1, -0.3, 0.2]); q = np.array([0.5, -0.5, 0.5, 0.5])
    r = rot.quat_mult(p, q)  # initializes the runtime (loading or compiling quat_mult)
    lib = rtsys.library
    out = {"quat": r.tolist(), "patched": bool(getattr(nrtdynmod, "_insgps_nrt_cache", False)),
           "from_file": "_insgps_shared_bitcode" in lib.__dict__,  # unserialized, not compiled
           "abort": lib.get_pointer_to_function("nrt_unresolved_abort") != 0}

    @njit
    def fresh(n):  # compiled now: allocates and frees arrays (the runtime's reference counts)
        a = np.arange(n)
        b = a * 2
        return (a + b).sum()

    out["fresh"] = int(fresh(5))
    out["files"] = sorted(x.name for x in Path(sys.argv[1]).glob("nrt-*.nbo"))
    print(json.dumps(out))
    """
)


def _nrt_run(cache_dir: Path) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir))
    env.pop("INSGPS_NUMBA_FULL_SETUP", None)
    out = subprocess.run([sys.executable, "-c", _NRT_CHILD, str(cache_dir)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_runtime_module_loads_from_kept_object_code(tmp_path):
    from pipeline.runtime.numba_fast_load import _read_nrt

    first = _nrt_run(tmp_path)  # compiles the runtime module and keeps it
    assert first["patched"] and not first["from_file"] and len(first["files"]) == 1
    second = _nrt_run(tmp_path)
    assert second["from_file"] and second["files"] == first["files"]
    assert second["abort"]  # the module's functions are found by name, as after compiling
    assert second["fresh"] == 30 == first["fresh"]  # code compiled afterwards links it and runs
    expect = _hamilton([0.9, 0.1, -0.3, 0.2], [0.5, -0.5, 0.5, 0.5])
    assert max(abs(a - b) for a, b in zip(second["quat"], expect)) < 1e-15
    assert _read_nrt(tmp_path / first["files"][0]) is not None


@pytest.mark.parametrize("damage", ["flipped", "truncated", "empty", "foreign"])
def test_damaged_runtime_file_is_compiled_again(tmp_path, damage):
    from pipeline.runtime.numba_fast_load import _read_nrt

    first = _nrt_run(tmp_path)
    path = tmp_path / first["files"][0]
    good = path.read_bytes()
    bad = {"flipped": good[:-40] + bytes([good[-40] ^ 0x55]) + good[-39:], "truncated": good[: len(good) // 2],
           "empty": b"", "foreign": b"\x7fELF" + good[4:]}[damage]
    path.write_bytes(bad)
    assert _read_nrt(path) is None  # never handed to LLVM
    r = _nrt_run(tmp_path)
    assert not r["from_file"] and r["fresh"] == 30 and r["quat"] == first["quat"]
    assert _read_nrt(path) is not None  # written again, whole


# ---- typing without numpy.ma (module doc, "Typing")

_TYPEOF_CHILD = PATCH + textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import navcore.ins.rotations as rot
    p = np.array([0.9, 0.1, -0.3, 0.2]); q = np.array([0.5, -0.5, 0.5, 0.5])
    rot.quat_mult(p, q)  # the first call types its arguments in Python
    out = {"ma_after_call": "numpy.ma" in sys.modules}
    from numba.core import errors
    from numba.core.typing.typeof import Purpose, typeof_impl
    ours = typeof_impl.registry[np.ndarray]
    numbas = ours._insgps_numba
    base = np.arange(24.0).reshape(4, 6)
    ro = np.zeros(3); ro.flags.writeable = False
    arrays = [base, base.T, base[:, ::2], base[1], np.float32(1) * np.ones((2, 2, 2)), np.zeros(0),
              np.zeros((0, 3)), np.array(3.0), ro, np.zeros(4, np.int8), np.zeros(4, np.uint64),
              np.zeros(4, bool), np.zeros(2, np.complex128), np.zeros(2, "M8[ns]"), np.zeros(2, "m8[s]"),
              np.zeros(3, dtype=[("a", "<f8"), ("b", "<i4")]), np.asfortranarray(base), base[::-1],
              np.zeros(2, object), np.zeros(2, "U3"), np.zeros(2, np.float16)]
    out["same"] = [repr(ours(a, Purpose.argument)) == repr(numbas(a, Purpose.argument)) for a in arrays]

    def error(f, a):
        try:
            f(a, Purpose.argument)
        except Exception as e:
            return [type(e).__name__, str(e)]
        return None

    out["unsupported"] = [[error(ours, a), error(numbas, a)] for a in (np.zeros(2, "V3"), np.zeros(2, "g"))]
    out["masked"] = error(ours, np.ma.masked_array([1.0, 2.0], mask=[0, 1]))
    print(json.dumps(out))
    """
)


def test_array_typing_without_numpy_ma():
    out = subprocess.run([sys.executable, "-c", _TYPEOF_CHILD], cwd=ROOT, capture_output=True, text=True,
                         timeout=300, env={k: v for k, v in os.environ.items() if k != "INSGPS_NUMBA_FULL_SETUP"})
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["ma_after_call"] is False
    assert all(r["same"]) and len(r["same"]) == 21  # numba's types, layouts and read-only flags
    for ours, numbas in r["unsupported"]:  # numba's error for a dtype it does not support
        assert ours is not None and ours == numbas and ours[0] == "NumbaValueError"
    assert r["masked"] is not None and r["masked"][0] == "NumbaTypeError" and "MaskedArray" in r["masked"][1]


def test_processing_does_not_import_numpy_ma(tmp_path):
    """The default and every variant: none of the reductions numpy 2 does through numpy.ma
    (np.unique, np.isin, np.median) runs in a process (0.03 s of every run)."""
    from test_process import write_sim_recording

    rec = write_sim_recording(tmp_path / "in.mcap", chunk_size=64 << 10, with_foreign=False)
    code = (PATCH + "import sys; from pipeline.processing.process import process_recording; "
            "process_recording(sys.argv[1], sys.argv[2], variants=sys.argv[3] or None); "
            "print('numpy.ma' in sys.modules)")
    for variants in ("", "all"):
        out = subprocess.run([sys.executable, "-c", code, str(rec), str(tmp_path / f"o{variants}.mcap"), variants],
                             cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr[-3000:]
        assert out.stdout.strip().splitlines()[-1] == "False", variants
