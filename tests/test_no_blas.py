"""No numba kernel of the project calls BLAS / LAPACK, and the loop replacements
(:mod:`navcore.filters.linalg_small`) agree with numpy.

In numba, ``@``, ``np.dot``, ``np.vdot``, ``np.inner``, ``np.matmul`` and ``np.linalg.*``
call SciPy's BLAS / LAPACK bindings. :mod:`pipeline.runtime.numba_blas_probe` lets numba start without
importing SciPy (0.22 s per process); a kernel using BLAS would bring that import back when
it is compiled or first run, and its results would depend on the BLAS build. The scan below is
the guard; the oracle for the helpers is numpy itself, outside numba.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from navcore.filters import linalg_small as la

ROOT = Path(__file__).resolve().parents[1]
JIT_NAMES = {"njit", "jit", "vectorize", "guvectorize", "cfunc", "generated_jit", "stencil"}
BLAS_CALLS = {"dot", "vdot", "inner", "matmul"}


def _is_jit_decorator(dec: ast.expr) -> bool:
    target = dec.func if isinstance(dec, ast.Call) else dec
    if isinstance(target, ast.Attribute):
        return target.attr in JIT_NAMES
    return isinstance(target, ast.Name) and target.id in JIT_NAMES


def _jitted_by_call(tree: ast.Module) -> set[str]:
    # f_nb = njit(f) / njit(cache=True)(f): names of functions compiled without a decorator
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Name):
            if _is_jit_decorator(node.func) or (isinstance(node.func, ast.Call) and _is_jit_decorator(node.func)):
                names.add(node.args[0].id)
    return names


def _numpy_imports(tree: ast.Module) -> set[str]:
    # names bound by ``from numpy import dot`` / ``from numpy.linalg import solve`` / ...
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "numpy":
            for a in node.names:
                name = a.asname or a.name
                if a.name in BLAS_CALLS or a.name == "linalg" or "linalg" in node.module.split("."):
                    names.add(name)
    return names - ALLOWED


#: numpy.linalg names that do not call LAPACK
ALLOWED = {"LinAlgError"}


def _blas_uses(fn: ast.FunctionDef, np_names: set[str]) -> list[tuple[str, int]]:
    hits = []
    for sub in ast.walk(fn):
        if isinstance(sub, (ast.BinOp, ast.AugAssign)) and isinstance(sub.op, ast.MatMult):
            hits.append(("@", sub.lineno))
        elif isinstance(sub, ast.Attribute):
            text = ast.unparse(sub)
            parts = text.split(".")
            if sub.attr in ALLOWED:
                continue
            if "linalg" in parts[:-1]:  # np.linalg.solve, numpy.linalg.norm, ...
                hits.append((text, sub.lineno))
            elif sub.attr in BLAS_CALLS:  # np.dot, numpy.vdot, a.dot, ...
                hits.append((text, sub.lineno))
        elif isinstance(sub, ast.Name) and sub.id in np_names:
            hits.append((sub.id, sub.lineno))
    return hits


def _scan(paths, root: Path = ROOT) -> tuple[list[str], int]:
    found = []
    n_jit = 0
    for f in paths:
        tree = ast.parse(f.read_text(), str(f))
        by_call = _jitted_by_call(tree)
        np_names = _numpy_imports(tree)
        for node in ast.walk(tree):
            if not isinstance(node, ast.FunctionDef):
                continue
            if not (any(_is_jit_decorator(d) for d in node.decorator_list) or node.name in by_call):
                continue
            n_jit += 1
            for what, line in _blas_uses(node, np_names):
                found.append(f"{f.relative_to(root)}:{node.name}:{line}: {what}")
    return found, n_jit


def test_no_njit_function_calls_blas_or_lapack():
    files = sorted((ROOT / "navcore").rglob("*.py")) + sorted((ROOT / "pipeline").rglob("*.py"))
    found, n_jit = _scan(files)
    assert n_jit > 100  # the scan sees the kernels (about 150 njit functions)
    assert not found, "BLAS / LAPACK use inside numba code (use navcore.filters.linalg_small):\n" + "\n".join(found)


def test_scan_catches_every_form(tmp_path):
    # the guard itself: each forbidden form is reported with file:function:line
    src = '''
import numba as nb
import numpy as np
from numba import njit
from numpy.linalg import inv, LinAlgError

@njit(cache=True)
def a(x, y):
    return x @ y

@nb.njit
def b(x, y):
    z = np.dot(x, y) + np.vdot(x, y) + np.inner(x, y) + np.matmul(x, y) + x.dot(y)
    z @= y
    if z[0, 0] == 0.0:
        raise LinAlgError("allowed: an exception class")
    return np.linalg.solve(x, y), np.linalg.norm(x), inv(x)

def c(x, y):
    return x @ y  # plain Python: allowed

def d(x, y):
    return x @ y

d_nb = njit(cache=True)(d)
'''
    f = tmp_path / "mod.py"
    f.write_text(src)
    found, n_jit = _scan([f], tmp_path)
    assert n_jit == 3
    funcs = sorted({h.split(":")[1] for h in found})
    assert funcs == ["a", "b", "d"]
    b_hits = [h for h in found if h.startswith("mod.py:b:")]
    assert len(b_hits) == 9  # dot, vdot, inner, matmul, x.dot, @=, linalg.solve, linalg.norm, inv
    assert "mod.py:a:9: @" in found
    assert not any("LinAlgError" in h for h in found)


# --- the helpers against numpy ---------------------------------------------------------------
SIZES = [1, 2, 3, 5, 8, 15, 21]


def _well_conditioned(rng, n):
    return rng.normal(size=(n, n)) + n * np.eye(n)


@pytest.mark.parametrize("n", SIZES)
def test_products_match_numpy(n):
    rng = np.random.default_rng(100 + n)
    A = rng.normal(size=(n, n + 2))
    A[rng.random(A.shape) < 0.3] = 0.0  # zeros are skipped: must not change the result
    B = rng.normal(size=(n + 2, 4))
    Bt = rng.normal(size=(4, n + 2))
    v = rng.normal(size=n + 2)
    np.testing.assert_allclose(la.mat_mul(A, B), A @ B, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(la.mat_mul_t(A, Bt), A @ Bt.T, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(la.mat_vec(A, v), A @ v, rtol=1e-13, atol=1e-14)
    out = np.full((n, 4), np.nan)
    la.mat_mul_into(A, B, out)
    np.testing.assert_allclose(out, A @ B, rtol=1e-13, atol=1e-14)
    # transposed (non-contiguous) operands
    np.testing.assert_allclose(la.mat_mul(A.T, A), A.T @ A, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(la.mat_vec(A.T, rng.normal(size=n) * 0 + 1.0), A.T @ np.ones(n), rtol=1e-13,
                               atol=1e-14)


@pytest.mark.parametrize("n", SIZES)
def test_lu_solve_matches_numpy_on_general_and_spd_systems(n):
    rng = np.random.default_rng(200 + n)
    A = _well_conditioned(rng, n)  # not symmetric
    M = rng.normal(size=(n, n))
    S = M @ M.T + np.eye(n)  # SPD
    B = rng.normal(size=(n, 3))
    for mat in (A, S):
        A0, B0 = mat.copy(), B.copy()
        X = la.lu_solve(mat, B)
        np.testing.assert_allclose(X, np.linalg.solve(mat, B), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(mat @ X, B, atol=1e-11 * np.abs(mat).max() * np.abs(X).max())
        np.testing.assert_array_equal(mat, A0)  # inputs untouched
        np.testing.assert_array_equal(B, B0)


def test_lu_solve_pivots_on_a_zero_diagonal_and_raises_when_singular():
    # a zero leading entry needs the row exchange: [[0, 1], [1, 0]] x = b swaps b
    X = la.lu_solve(np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([[3.0], [5.0]]))
    np.testing.assert_array_equal(X, [[5.0], [3.0]])
    # symmetric indefinite (where the Cholesky fallback is used)
    S = np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 1.0], [0.0, 1.0, -3.0]])
    b = np.array([[1.0], [2.0], [3.0]])
    np.testing.assert_allclose(la.lu_solve(S, b), np.linalg.solve(S, b), rtol=1e-13)
    with pytest.raises(np.linalg.LinAlgError):
        la.lu_solve(np.array([[1.0, 2.0], [2.0, 4.0]]), np.ones((2, 1)))


@pytest.mark.parametrize("n", SIZES)
def test_cholesky_and_solve_rows_match_numpy(n):
    rng = np.random.default_rng(300 + n)
    M = rng.normal(size=(n, n))
    S = M @ M.T + 0.5 * np.eye(n)
    L, ok = la.cholesky(S)
    assert ok
    np.testing.assert_allclose(L, np.linalg.cholesky(S), rtol=1e-11, atol=1e-13)
    B = rng.normal(size=(4, n))
    ref = np.linalg.solve(S, B.T).T  # B S^-1
    np.testing.assert_allclose(la.chol_solve_rows(L, B), ref, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(la.solve_rows(S, B, L, ok), ref, rtol=1e-9, atol=1e-11)
    if n >= 2:
        # symmetric indefinite: Cholesky fails, Gaussian elimination takes over
        Si = S.copy()
        Si[0, 0] = -abs(Si[0, 0]) - 1.0
        Li, oki = la.cholesky(Si)
        assert not oki
        np.testing.assert_allclose(la.solve_rows(Si, B, Li, oki), np.linalg.solve(Si, B.T).T, rtol=1e-9,
                                   atol=1e-11)


def test_symmetrize_inplace():
    P = np.array([[1.0, 2.0], [4.0, 3.0]])
    la.symmetrize_inplace(P)
    np.testing.assert_array_equal(P, [[1.0, 3.0], [3.0, 3.0]])


def test_kernels_run_with_scipy_blas_blocked():
    # a fresh process with SciPy's BLAS / LAPACK modules blocked runs the filter functions
    # and the discretizations: a kernel that still calls BLAS fails to compile there (numba
    # raises at typing) or, loaded from numba's cache, crashes the process
    code = """
import sys
sys.modules['scipy.linalg.cython_blas'] = None
sys.modules['scipy.linalg.cython_lapack'] = None
import numpy as np
from numba import njit
from navcore.filters import kalman as kf
from navcore.filters import linalg_small as la
rng = np.random.default_rng(0)
n, m = 6, 2
A = rng.normal(size=(n, n)); P = A @ A.T + np.eye(n)
H = rng.normal(size=(m, n)); R = np.eye(m)
x, P1, y, S, nis = kf.correct(np.zeros(n), P, rng.normal(size=m), H, R)
Phi, Qd = kf.van_loan(-np.eye(2) * 0.1, np.eye(2), np.eye(2), 0.5)
X = la.lu_solve(A, np.eye(n))
assert np.allclose(A @ X, np.eye(n))
# the same functions called from a new (uncached) kernel
@njit
def k(P, H, R, z):
    return kf.correct_gated(np.zeros(P.shape[0]), P, z, H, R, 100.0)[4]
print(nis, k(P, H, R, rng.normal(size=m)), Phi[0, 0])
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    vals = [float(v) for v in r.stdout.split()]
    assert len(vals) == 3 and all(np.isfinite(vals))
    assert vals[2] == pytest.approx(np.exp(-0.05), rel=1e-13)
