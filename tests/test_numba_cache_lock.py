"""pipeline.runtime.numba_cache_lock: saves to numba's cache index are atomic with respect to
each other, so two writers of one function's cache cannot lose or mix up entries.

The patch is applied here to a subclass of numba's ``IndexDataCacheFile`` in a stand-in for
``numba.core.caching`` (:func:`_locked`): numba's own class in the test process stays as it
is, as in any process that is not an insgps one."""

from __future__ import annotations

import threading
import types

import pytest
from numba.core import caching

from pipeline.runtime import numba_cache_lock


@pytest.fixture
def locked():
    """numba's ``IndexDataCacheFile`` with the patch, on a subclass (module doc)."""
    cls = type("IndexDataCacheFile", (caching.IndexDataCacheFile,), {})
    stand_in = types.SimpleNamespace(IndexDataCacheFile=cls)
    assert numba_cache_lock.patch(stand_in) is True
    assert cls.save is not caching.IndexDataCacheFile.save  # the subclass's own, numba's untouched
    assert not getattr(caching.IndexDataCacheFile, "_insgps_locked", False)
    return cls


def _file(d, cls):
    return cls(str(d), "mod.fn-10.py311", ("stamp", 1))


def test_concurrent_saves_keep_both_entries(tmp_path, monkeypatch, locked):
    assert getattr(locked, "_insgps_locked", False)
    in_save = threading.Event()
    release = threading.Event()
    orig = locked._save_index

    def paused_save_index(self, overloads):
        if "key-A" in overloads:  # writer A stops between reading and writing the index
            in_save.set()
            assert release.wait(10.0)
        return orig(self, overloads)

    monkeypatch.setattr(locked, "_save_index", paused_save_index)
    a = threading.Thread(target=lambda: _file(tmp_path, locked).save("key-A", "data of A"))
    b_done = threading.Event()

    def writer_b():
        _file(tmp_path, locked).save("key-B", "data of B")
        b_done.set()

    a.start()
    assert in_save.wait(10.0)
    b = threading.Thread(target=writer_b)
    b.start()
    # B waits for A's save to end (without the lock it would read the index A has not
    # written yet, take the same data file name and one of the entries would be lost)
    assert not b_done.wait(0.5)
    release.set()
    a.join(10.0)
    b.join(10.0)
    assert b_done.is_set()
    f = _file(tmp_path, locked)
    assert f.load("key-A") == "data of A"
    assert f.load("key-B") == "data of B"
    assert sorted(f._load_index().values()) == ["mod.fn-10.py311.1.nbc", "mod.fn-10.py311.2.nbc"]


def test_no_lock_file_possible_still_loads_and_saves(tmp_path, monkeypatch, locked):
    import os

    real_open = os.open

    def refuse(path, *a, **k):
        if str(path).endswith(numba_cache_lock.LOCK_NAME):
            raise PermissionError(13, "Permission denied", path)
        return real_open(path, *a, **k)

    monkeypatch.setattr(numba_cache_lock.os, "open", refuse)
    _file(tmp_path, locked).save("k", "v")  # a read-only lock location: numba's behaviour, no lock
    assert _file(tmp_path, locked).load("k") == "v"
    assert not (tmp_path / numba_cache_lock.LOCK_NAME).exists()
