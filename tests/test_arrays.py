"""navcore.arrays: numpy's isin / unique count / median without numpy.ma, compared with
numpy's own results."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from navcore.arrays import count_distinct, isin, median

RNG = np.random.default_rng(20261214)

CASES = [
    np.array([]),
    np.array([1.0]),
    np.array([2.0, 1.0]),
    np.array([np.nan, 1.0, 2.0]),
    np.array([np.nan, np.nan]),
    np.array([-0.0, 0.0, 0.0]),
    np.array([np.inf, -np.inf, 1.0, np.inf]),
    np.array([3, 1, 3, 7, 1], dtype=np.int8),
    np.array([True, False, True]),
    RNG.integers(0, 7, 101).astype(np.float64),
    RNG.normal(size=1000),
    RNG.integers(-5, 5, 64),
    np.full(9, 0.015625),
    RNG.normal(size=(6, 5)),
]


@pytest.mark.parametrize("a", CASES, ids=lambda a: f"{a.dtype}{a.shape}")
def test_count_distinct_is_numpys(a):
    assert count_distinct(a) == np.unique(a).shape[0]


@pytest.mark.parametrize("a", CASES, ids=lambda a: f"{a.dtype}{a.shape}")
@pytest.mark.parametrize("values", [(), (0, 5), (np.nan, 1.0), (3.0, -np.inf, 2.0), tuple(range(-3, 8))],
                         ids=["empty", "small", "nan", "inf", "range"])
def test_isin_is_numpys(a, values):
    got = isin(a, values)
    want = np.isin(a, np.asarray(values, dtype=np.float64) if values else np.zeros(0))
    assert got.shape == want.shape and got.dtype == bool
    assert np.array_equal(got, want)


@pytest.mark.parametrize("a", [c for c in CASES if c.size], ids=lambda a: f"{a.dtype}{a.shape}")
def test_median_is_numpys(a):
    want = float(np.median(a))
    got = median(a)
    assert (math.isnan(got) and math.isnan(want)) or got == want


def test_median_of_empty_warns_as_numpy():
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert math.isnan(median(np.zeros(0)))
    assert any(issubclass(x.category, RuntimeWarning) for x in w)


def test_median_of_even_length_averages_the_middle_pair():
    assert median(np.array([4.0, 1.0, 3.0, 2.0])) == 2.5
    assert median(np.array([1, 2], dtype=np.int64)) == 1.5
