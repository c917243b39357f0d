"""Small dense linear algebra by loops, for the numba kernels (no BLAS / LAPACK call).

Inside numba, ``A @ B``, ``np.dot``, ``np.vdot`` and every ``np.linalg`` function go through
SciPy's BLAS / LAPACK bindings (``scipy.linalg.cython_blas`` / ``cython_lapack``): each
process that runs such a kernel must import them, and a cached kernel calling them without
SciPy loaded crashes. The matrices of the project's filters are 1x1 to 24x24, where the
call overhead of BLAS exceeds the arithmetic and the loops below are as fast; their result
does not depend on threads or memory alignment. Every njit function of ``navcore`` and
``pipeline`` uses these instead (checked by ``tests/test_no_blas.py``).

The products skip zero entries of the left operand, which makes the sparse ``F``, ``H``
and ``Phi`` of the error models cheap. Operands may have any memory layout (transposed
views included); results are new C-contiguous arrays.

References
----------
.. [GVL] G. H. Golub, C. F. Van Loan, "Matrix Computations", 4th ed., Johns Hopkins
   University Press, 2013, §3.1 (triangular systems: forward and back substitution),
   §3.4 (Gaussian elimination with partial pivoting, Algorithm 3.4.1), §4.2 (Cholesky
   factorization, Algorithm 4.2.1).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.linalg import LinAlgError

__all__ = ["mat_mul", "mat_mul_into", "mat_mul_t", "mat_vec", "symmetrize_inplace",
           "cholesky", "chol_solve_rows", "lu_solve", "solve_rows"]


@njit(cache=True)
def mat_mul(A, B):
    """``A @ B`` by loops, skipping zero entries of ``A``.

    Parameters
    ----------
    A : ndarray, shape (n, k)
    B : ndarray, shape (k, m)

    Returns
    -------
    ndarray, shape (n, m)
    """
    C = np.empty((A.shape[0], B.shape[1]))
    mat_mul_into(A, B, C)
    return C


@njit(cache=True)
def mat_mul_into(A, B, out):
    """``out[:, :] = A @ B`` (as :func:`mat_mul`; ``out`` (n, m) must not alias ``A`` or ``B``)."""
    n, k = A.shape
    m = B.shape[1]
    out[:, :] = 0.0
    for i in range(n):
        for l in range(k):
            a = A[i, l]
            if a != 0.0:
                for j in range(m):
                    out[i, j] += a * B[l, j]


@njit(cache=True)
def mat_mul_t(A, B):
    """``A @ B.T`` by loops, skipping zero entries of ``A``.

    Parameters
    ----------
    A : ndarray, shape (n, k)
    B : ndarray, shape (m, k)

    Returns
    -------
    ndarray, shape (n, m)
    """
    n, k = A.shape
    m = B.shape[0]
    C = np.zeros((n, m))
    for i in range(n):
        for l in range(k):
            a = A[i, l]
            if a != 0.0:
                for j in range(m):
                    C[i, j] += a * B[j, l]
    return C


@njit(cache=True)
def mat_vec(A, v):
    """``A @ v`` by loops (sum in column order).

    Parameters
    ----------
    A : ndarray, shape (n, k)
    v : ndarray, shape (k,)

    Returns
    -------
    ndarray, shape (n,)
    """
    n, k = A.shape
    out = np.empty(n)
    for i in range(n):
        s = 0.0
        for l in range(k):
            s += A[i, l] * v[l]
        out[i] = s
    return out


@njit(cache=True)
def symmetrize_inplace(P):
    """``P <- (P + P^T) / 2`` in place (``P`` (n, n))."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            a = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = a
            P[j, i] = a


@njit(cache=True)
def cholesky(S):
    """Cholesky factor ``L`` (lower triangular, ``S = L L^T``), [GVL] Algorithm 4.2.1.

    Parameters
    ----------
    S : ndarray, shape (m, m)
        Symmetric; only the lower triangle is read.

    Returns
    -------
    L : ndarray, shape (m, m)
        Zero above the diagonal; incomplete when ``ok`` is False.
    ok : bool
        False when ``S`` is not numerically positive definite (a pivot ``<= 0`` or NaN).
    """
    m = S.shape[0]
    L = np.zeros((m, m))
    for j in range(m):
        d = S[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return L, False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, m):
            a = S[i, j]
            for k in range(j):
                a -= L[i, k] * L[j, k]
            L[i, j] = a / L[j, j]
    return L, True


@njit(cache=True)
def chol_solve_rows(L, B):
    """``B S^-1`` for ``S = L L^T`` (symmetric): each row ``b`` of ``B`` replaced by the
    solution ``u`` of ``S u = b``, by forward then back substitution ([GVL] §3.1).

    Parameters
    ----------
    L : ndarray, shape (m, m)
        Cholesky factor (:func:`cholesky`).
    B : ndarray, shape (r, m)

    Returns
    -------
    ndarray, shape (r, m)
    """
    r, m = B.shape
    out = np.empty((r, m))
    w = np.empty(m)
    for a in range(r):
        for i in range(m):
            s = B[a, i]
            for k in range(i):
                s -= L[i, k] * w[k]
            w[i] = s / L[i, i]
        for i in range(m - 1, -1, -1):
            s = w[i]
            for k in range(i + 1, m):
                s -= L[k, i] * out[a, k]
            out[a, i] = s / L[i, i]
    return out


@njit(cache=True)
def lu_solve(A, B):
    """Solution ``X`` of ``A X = B`` by Gaussian elimination with partial pivoting
    ([GVL] Algorithm 3.4.1, then triangular solves §3.1): the algorithm of LAPACK's
    ``dgesv``, which ``np.linalg.solve`` calls.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        Any non-singular matrix (not modified).
    B : ndarray, shape (n, m)
        Right-hand sides (not modified).

    Returns
    -------
    ndarray, shape (n, m)

    Raises
    ------
    numpy.linalg.LinAlgError
        When a pivot is exactly zero (``A`` singular to working precision), as
        ``np.linalg.solve``.
    """
    n = A.shape[0]
    m = B.shape[1]
    U = np.empty((n, n))
    X = np.empty((n, m))
    for i in range(n):
        for j in range(n):
            U[i, j] = A[i, j]
        for j in range(m):
            X[i, j] = B[i, j]
    # forward elimination, the multipliers applied to the right-hand sides as they go
    for k in range(n):
        p = k
        big = abs(U[k, k])
        for i in range(k + 1, n):
            a = abs(U[i, k])
            if a > big:
                big = a
                p = i
        if not big > 0.0:
            raise LinAlgError("Matrix is singular to machine precision.")
        if p != k:
            for j in range(k, n):
                t = U[k, j]
                U[k, j] = U[p, j]
                U[p, j] = t
            for j in range(m):
                t = X[k, j]
                X[k, j] = X[p, j]
                X[p, j] = t
        piv = U[k, k]
        for i in range(k + 1, n):
            f = U[i, k] / piv
            if f != 0.0:
                for j in range(k + 1, n):
                    U[i, j] -= f * U[k, j]
                for j in range(m):
                    X[i, j] -= f * X[k, j]
            U[i, k] = 0.0
    # back substitution U X = (L^-1 P B)
    for j in range(m):
        for i in range(n - 1, -1, -1):
            s = X[i, j]
            for l in range(i + 1, n):
                s -= U[i, l] * X[l, j]
            X[i, j] = s / U[i, i]
    return X


@njit(cache=True)
def solve_rows(S, B, L, ok):
    """``B S^-1`` for a symmetric ``S``: by its Cholesky factor ``L`` when ``ok``
    (:func:`cholesky`), else by :func:`lu_solve` (``S`` indefinite or semi-definite to
    working precision).

    Parameters
    ----------
    S : ndarray, shape (m, m)
        Symmetric.
    B : ndarray, shape (r, m)
    L : ndarray, shape (m, m)
    ok : bool
        Both as returned by ``cholesky(S)``.

    Returns
    -------
    ndarray, shape (r, m)
    """
    if ok:
        return chol_solve_rows(L, B)
    return lu_solve(S, B.T).T.copy()
