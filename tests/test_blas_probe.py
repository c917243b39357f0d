"""pipeline.runtime.numba_blas_probe: numba starts without importing SciPy's BLAS, and BLAS
still works later in the same process."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys
pre = sys.argv[1] == "pre"
if pre:
    import scipy.linalg.cython_blas  # someone in the process uses SciPy's BLAS first
if sys.argv[1] != "library":
    from pipeline import runtime
    runtime.patch_numba()  # as an insgps process does
import numpy as np
from navcore.ins.rotations import dcm_from_euler
C = dcm_from_euler(0.1, 0.2, 0.3)  # numba sets up its CPU target here (cache load or compile)
after_init = "scipy.linalg" in sys.modules
import numba
import numba.np.arraymath as am

@numba.njit(cache=False)
def mm(a, b):
    return a @ b

a = np.arange(6.0).reshape(2, 3)
b = np.arange(12.0).reshape(3, 4)
ok = bool(np.allclose(mm(a, b), a @ b))
print(json.dumps({"scipy_linalg_after_init": after_init, "have_blas": am._HAVE_BLAS, "matmul_ok": ok,
                  "probe_entry_left": "scipy.linalg.cython_blas" in sys.modules and sys.modules["scipy.linalg.cython_blas"] is None,
                  "det": float(np.linalg.det(C))}))
"""


def _run(mode):
    p = subprocess.run([sys.executable, "-c", CHILD, mode], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_numba_starts_without_scipy_and_blas_works_afterwards():
    r = _run("plain")
    assert r["scipy_linalg_after_init"] is False
    assert r["have_blas"] is False
    assert r["probe_entry_left"] is False
    assert r["matmul_ok"] is True  # a @ b compiled later imports SciPy's BLAS normally
    assert abs(r["det"] - 1.0) < 1e-12


def test_nothing_changes_when_scipy_blas_is_already_imported():
    r = _run("pre")
    assert r["have_blas"] is True
    assert r["matmul_ok"] is True


def test_library_process_keeps_numbas_probe():
    # without the runtime's patches (a process that only imports navcore): numba's own probe
    r = _run("library")
    assert r["scipy_linalg_after_init"] is True and r["have_blas"] is True
    assert r["matmul_ok"] is True
