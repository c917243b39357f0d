"""numpy reductions of 1-D arrays without numpy's lazy ``numpy.ma`` import.

numpy 2 imports ``numpy.ma`` (0.03 s) the first time ``np.unique``, ``np.isin`` or
``np.median`` runs in a process: ``_unique1d`` asks ``np.ma.is_masked`` and
``_median_nancheck`` asks ``np.ma.isMaskedArray``. ``insgps process`` needs a handful of such
reductions on small arrays, so every run paid the import for them. These give the same
results (the tests compare them with numpy's on random and edge-case inputs). They take
plain arrays: a masked array's mask is ignored, as ``np.asarray`` drops it.
"""

from __future__ import annotations

import numpy as np


def isin(a, values) -> np.ndarray:
    """``np.isin(a, values)``, by a binary search in the sorted values (NaN is a member of
    nothing, as in numpy)."""
    a = np.asarray(a)
    v = np.sort(np.asarray(values).ravel())
    if v.shape[0] == 0:
        return np.zeros(a.shape, dtype=bool)
    i = np.minimum(np.searchsorted(v, a), v.shape[0] - 1)
    return v[i] == a


def count_distinct(a) -> int:
    """``np.unique(a).shape[0]``; all NaNs count as one, as in ``np.unique``
    (``equal_nan=True``)."""
    s = np.sort(np.asarray(a).ravel())  # NaNs sort last
    nan = s.shape[0] > 0 and s.dtype.kind in "fc" and bool(np.isnan(s[-1]))
    if nan:
        s = s[: np.searchsorted(np.isnan(s), True)]
    n = int(1 + np.count_nonzero(s[1:] != s[:-1])) if s.shape[0] else 0
    return n + int(nan)


def median(a) -> float:
    """``float(np.median(a))`` of all elements: NaN when any is NaN, and numpy's NaN with a
    "Mean of empty slice" warning for an empty array."""
    x = np.asarray(a)
    if x.size == 0 or x.dtype.kind not in "biuf":
        return float(np.median(x))
    x = x.ravel()
    n = x.shape[0]
    k = n // 2
    if x.dtype.kind == "f" and np.isnan(x).any():
        return float("nan")
    if n % 2:
        return float(np.partition(x, k)[k])
    p = np.partition(x, (k - 1, k))
    return (float(p[k - 1]) + float(p[k])) / 2.0
