"""pipeline.runtime: who tunes the process (the console script, not :func:`pipeline.cli.app.main`
called from Python), and the gate of the numba patches: only the numba and llvmlite versions
they were tested on (those of ``uv.lock``) get them; any other version runs plain numba."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.runtime import numba_versions

ROOT = Path(__file__).resolve().parents[1]


def _locked_versions() -> dict[str, str]:
    text = (ROOT / "uv.lock").read_text()
    out = {}
    for name in numba_versions.TESTED:
        m = re.search(r'^\[\[package\]\]\nname = "%s"\nversion = "([^"]+)"' % re.escape(name), text, re.M)
        assert m, name
        out[name] = m.group(1)
    return out


def test_tested_versions_are_the_locked_ones():
    # a new numba or llvmlite in the lock file must be tried with the patches before they are
    # allowed on it (until then, TESTED keeps them off there)
    assert numba_versions.TESTED == _locked_versions()


def test_installed_versions_are_read_without_importing():
    code = ("import json, sys\nfrom pipeline.runtime import numba_versions as v\n"
            "got = {n: v.installed_version(n) for n in ('numba', 'llvmlite')}\n"
            "print(json.dumps([got, v.tested(), 'numba' in sys.modules, 'llvmlite' in sys.modules]))")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    got, tested, numba_imported, llvmlite_imported = json.loads(p.stdout.strip().splitlines()[-1])
    import llvmlite
    import numba

    assert got == {"numba": numba.__version__, "llvmlite": llvmlite.__version__}
    assert tested is (got == numba_versions.TESTED)
    assert numba_imported is False and llvmlite_imported is False


def test_installed_version_from_the_dist_info(tmp_path, monkeypatch):
    site = tmp_path / "site"
    (site / "fakepkg").mkdir(parents=True)
    (site / "fakepkg" / "__init__.py").write_text("")
    monkeypatch.syspath_prepend(str(site))
    assert numba_versions.installed_version("fakepkg") is None  # no distribution metadata
    (site / "fakepkg-1.2.3.dist-info").mkdir()
    assert numba_versions.installed_version("fakepkg") == "1.2.3"
    (site / "fakepkg-1.2.4.dist-info").mkdir()
    assert numba_versions.installed_version("fakepkg") is None  # two: cannot tell
    assert numba_versions.installed_version("no_such_package_here") is None
    monkeypatch.setitem(sys.modules, "fakepkg", type(sys)("fakepkg"))
    sys.modules["fakepkg"].__version__ = "9.9"
    assert numba_versions.installed_version("fakepkg") == "9.9"  # imported: its own version


# ---- another numba or llvmlite: plain numba

_GATED = r"""
import json, sys
from pipeline.runtime import numba_versions
if sys.argv[1]:
    name, version = sys.argv[1].split("=")
    numba_versions.TESTED = dict(numba_versions.TESTED, **{name: version})  # as if installed != tested
meta_before = list(sys.meta_path)
from pipeline import runtime
applied = runtime.patch_numba()
import numpy as np
import navcore.ins.rotations as rot
q = rot.quat_mult(np.array([0.9, 0.1, -0.3, 0.2]), np.array([0.5, -0.5, 0.5, 0.5]))
from numba.core import caching, codegen
from numba.core.typing import typeof
import numba.np.arraymath as am
print(json.dumps({
    "applied": applied,
    "hooks": [type(f).__name__ for f in sys.meta_path if f not in meta_before],
    "load_overload_numbas": caching.Cache.load_overload.__code__.co_filename == caching.__file__,
    "save_numbas": caching.IndexDataCacheFile.save.__code__.co_filename == caching.__file__,
    "symbols_numbas": codegen.JitEngine._load_defined_symbols.__code__.co_filename == codegen.__file__,
    "typeof_numbas": typeof.typeof_impl.registry[np.ndarray] is typeof._typeof_ndarray,
    "scipy_imported": "scipy" in sys.modules,
    "quat": q.tolist(),
}))
"""


def _gated(override: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "INSGPS_NUMBA_FULL_SETUP"}
    p = subprocess.run([sys.executable, "-c", _GATED, override], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_the_tested_versions_get_every_patch():
    assert numba_versions.tested()  # this environment is the locked one: the patches are on here
    r = _gated("")
    assert r["applied"] == {"lean_start": True, "blas_probe": True, "cache_lock": True, "fast_load": True}
    assert r["hooks"] and not r["load_overload_numbas"] and not r["save_numbas"] and not r["typeof_numbas"]


@pytest.mark.parametrize("version", ["0.69.0", "0.68.0"])
def test_another_numba_runs_plain_numba(version):
    r = _gated(f"numba={version}")
    assert r["applied"] == {"lean_start": False, "blas_probe": False, "cache_lock": False, "fast_load": False}
    assert r["hooks"] == []
    assert r["load_overload_numbas"] and r["save_numbas"] and r["symbols_numbas"] and r["typeof_numbas"]
    assert r["scipy_imported"] is True  # numba's own start-up (its SciPy check and BLAS probe)
    assert r["quat"] == _gated("")["quat"]


def test_another_llvmlite_leaves_out_the_patch_that_calls_it():
    r = _gated("llvmlite=0.51.0")
    # the patch of cache loading calls llvmlite's C functions: off; the others touch numba only
    assert r["applied"] == {"lean_start": True, "blas_probe": True, "cache_lock": True, "fast_load": False}
    assert r["load_overload_numbas"] and r["symbols_numbas"] and r["typeof_numbas"]
    assert not r["save_numbas"]  # the cache lock is on


# ---- who applies it

_CONSOLE = r"""
import atexit, json, os, sys
meta_before = list(sys.meta_path)
def report():
    print(json.dumps({"hooks": sorted({f.target for f in sys.meta_path if f not in meta_before
                                       and type(f).__name__ == "ModuleExecHook"}),
                      "blas": os.environ.get("OPENBLAS_NUM_THREADS")}))
atexit.register(report)
sys.argv = ["insgps"] + sys.argv[2:]
import pipeline.cli.app as cli
if sys.argv[1:2] == ["main"]:
    del sys.argv[1]
    rc = cli.main()
    report()
    sys.exit(0)
cli.run()
"""


def _console(*args: str) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("INSGPS_NUMBA_FULL_SETUP", "OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS",
                        "INSGPS_BLAS_THREADS")}
    p = subprocess.run([sys.executable, "-c", _CONSOLE, "x", *args], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_console_script_tunes_its_process():
    r = _console("--help")
    assert r["blas"] == "1"
    assert {"numba", "numba.core.caching", "numba.np.arraymath"} <= set(r["hooks"])


def test_main_called_from_python_does_not():
    r = _console("main", "--help")  # pipeline.cli.app.main, as a test or a notebook calls it
    assert r == {"hooks": [], "blas": None}


_BATCH = r"""
import json, os, sys
from multiprocessing import Pipe
what = sys.argv[1]
if what == "server":
    import pipeline.batch.preload  # the fork server's preload (INSGPS_BATCH_VARIANTS is set)
elif what == "worker":
    from pipeline.batch import runner as batch
    ours, theirs = Pipe()
    ours.send(None)  # stop at once
    batch._worker_main(theirs, os.getpid())  # what a spawned worker runs
elif what == "dask-task":
    from pipeline.batch import runner as batch
    d = batch._process_one_tuned(sys.argv[2], sys.argv[2] + ".nav.mcap")  # a missing input: fails
    assert d["status"] == "failed", d
from numba.core import caching
print(json.dumps({"fast_load": getattr(caching.Cache, "_insgps_fast_load", False),
                  "blas": os.environ.get("OPENBLAS_NUM_THREADS")}))
"""


@pytest.mark.parametrize("what", ["server", "worker", "dask-task"])
def test_batch_processes_are_tuned(what, tmp_path):
    env = {k: v for k, v in os.environ.items()
           if k not in ("INSGPS_NUMBA_FULL_SETUP", "OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS",
                        "INSGPS_BLAS_THREADS", "INSGPS_BATCH_VARIANTS")}
    if what == "server":
        env["INSGPS_BATCH_VARIANTS"] = "off"  # the server's imports, no warm-up
    p = subprocess.run([sys.executable, "-c", _BATCH, what, str(tmp_path / "missing.mcap")], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads(p.stdout.strip().splitlines()[-1]) == {"fast_load": True, "blas": "1"}
