"""pipeline.runtime.blas_threads: the insgps processes (and the processes they start) run numpy's OpenBLAS
with one thread; a library import, or a thread count the user chose, is left alone."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# the thread count of the OpenBLAS that numpy loaded, read through its own API
_COUNT = """
import ctypes, json, sys
def blas_threads():
    for line in open("/proc/self/maps"):
        path = line.split()[-1]
        if "openblas" in path.rsplit("/", 1)[-1]:
            lib = ctypes.CDLL(path)
            for name in ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
                         "openblas_get_num_threads64_", "openblas_get_num_threads"):
                f = getattr(lib, name, None)
                if f is not None:
                    f.restype = ctypes.c_int
                    return f()
    return None
"""

_CHILD = _COUNT + """
mode = sys.argv[1]
set_here = None
if mode == "limit":
    from pipeline.runtime.blas_threads import limit_threads
    set_here = limit_threads()
elif mode == "import":
    import pipeline, pipeline.processing.process  # a library import: nothing changes
import numpy
out = {"set": set_here, "threads": blas_threads(), "env": __import__("os").environ.get("OPENBLAS_NUM_THREADS")}
if mode == "limit":
    # a process started from this one inherits the setting
    import subprocess
    r = subprocess.run([sys.executable, "-c", %r + "import numpy; print(blas_threads())"],
                       capture_output=True, text=True, check=True)
    out["child_threads"] = int(r.stdout.strip())
print(json.dumps(out))
""" % _COUNT


def _clean_env(**extra) -> dict:
    e = {k: v for k, v in os.environ.items()
         if k not in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS", "INSGPS_BLAS_THREADS")}
    e.update(extra)
    return e


def _run(mode: str, **env) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD, mode], cwd=ROOT, env=_clean_env(**env),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_limit_gives_one_thread_here_and_in_child_processes():
    r = _run("limit")
    assert r["set"] is True
    assert r["threads"] == 1 and r["child_threads"] == 1


def test_library_import_keeps_numpys_default():
    plain = _run("plain")  # numpy alone, as it starts without insgps
    lib = _run("import")
    assert lib["threads"] == plain["threads"] and lib["env"] is None


def test_users_thread_count_is_kept():
    r = _run("limit", OPENBLAS_NUM_THREADS="2")
    assert r["set"] is False and r["threads"] == 2 and r["child_threads"] == 2
    r = _run("limit", OMP_NUM_THREADS="2")
    assert r["set"] is False and r["env"] is None and r["threads"] == 2


def test_opt_out_leaves_the_default():
    plain = _run("plain")
    r = _run("limit", INSGPS_BLAS_THREADS="0")
    assert r["set"] is False and r["env"] is None and r["threads"] == plain["threads"]

