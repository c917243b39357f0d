"""pipeline.runtime.allocator: the insgps processes serve arrays under 32 MiB from the heap (reused
after free) instead of fresh mmaps; a library import leaves the allocator alone."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_CHILD = """
import ctypes, json, sys

class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd",
                                               "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL(None)
libc.mallinfo2.restype = MallInfo2
import pipeline  # a library import: nothing changes
if sys.argv[1] == "tune":
    from pipeline.runtime.allocator import tune
    tuned = tune()
    again = tune()
else:
    tuned = again = None
before = libc.mallinfo2()
buf = ctypes.create_string_buffer(16 << 20)  # a 16 MiB allocation
after = libc.mallinfo2()
# "heap": bytes in use from the arena (uordblks), not the arena's size, which grows by less
# than the request when the arena already had free space
print(json.dumps({"tuned": tuned, "again": again, "mmapped": after.hblkhd - before.hblkhd,
                  "heap": after.uordblks - before.uordblks}))
"""


def _has_mallinfo2() -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        ctypes.CDLL(None).mallinfo2  # noqa: B018  (glibc >= 2.33)
    except (OSError, AttributeError):
        return False
    return os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc")


needs_glibc = pytest.mark.skipif(not _has_mallinfo2(), reason="glibc >= 2.33 (mallinfo2) only")


#: the variables by which a user chooses the allocator's settings (the tuning then stays off).
#: The children start without them: a dask LocalCluster started by an earlier test leaves
#: MALLOC_TRIM_THRESHOLD_=65536 in this process's environment
USER_CHOICES = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_ARENA_MAX", "GLIBC_TUNABLES",
                "INSGPS_MALLOC_TUNING")


def _clean_env(**env) -> dict:
    e = {k: v for k, v in os.environ.items() if k not in USER_CHOICES}
    e.update(env)
    return e


def _run(mode: str, **env) -> dict:
    e = _clean_env(**env)
    out = subprocess.run([sys.executable, "-c", _CHILD, mode], cwd=ROOT, env=e, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@needs_glibc
def test_tuned_process_serves_large_arrays_from_the_heap():
    r = _run("tune")
    assert r["tuned"] is True and r["again"] is True
    assert r["mmapped"] == 0 and r["heap"] >= 16 << 20


@needs_glibc
def test_library_import_leaves_the_allocator_alone():
    r = _run("import")
    assert r["mmapped"] >= 16 << 20 and r["heap"] < 1 << 20  # glibc's default: a fresh mmap


@needs_glibc
@pytest.mark.parametrize("env", [{"INSGPS_MALLOC_TUNING": "0"}, {"MALLOC_MMAP_THRESHOLD_": "131072"},
                                 {"GLIBC_TUNABLES": "glibc.malloc.trim_threshold=131072"}],
                         ids=["opt-out", "user-threshold", "user-tunable"])
def test_users_choice_is_kept(env):
    r = _run("tune", **env)
    assert r["tuned"] is False
    assert r["mmapped"] >= 16 << 20  # still the default (or the user's) 128 KiB threshold


_ARENA_CHILD = """
import ctypes, os, sys, tempfile, threading
import pipeline
if sys.argv[1] == "tune":
    from pipeline.runtime.allocator import tune
    tune()
libc = ctypes.CDLL(None)
libc.malloc.restype = ctypes.c_void_p
libc.malloc.argtypes = (ctypes.c_size_t,)
libc.fopen.restype = ctypes.c_void_p
libc.fopen.argtypes = (ctypes.c_char_p, ctypes.c_char_p)
libc.malloc_info.argtypes = (ctypes.c_int, ctypes.c_void_p)
libc.fclose.argtypes = (ctypes.c_void_p,)
held = []
t = threading.Thread(target=lambda: held.append(libc.malloc(1 << 20)))  # 1 MiB: from an arena
t.start()
t.join()
fd, path = tempfile.mkstemp()
os.close(fd)
fp = libc.fopen(path.encode(), b"w")
libc.malloc_info(0, fp)  # malloc_info(3): an XML document with one <heap> per arena
libc.fclose(fp)
xml = open(path).read()
os.unlink(path)
print(xml.count("<heap nr="))
"""


def _arenas(mode: str, **env) -> int:
    e = _clean_env(**env)
    out = subprocess.run([sys.executable, "-c", _ARENA_CHILD, mode], cwd=ROOT, env=e, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return int(out.stdout.strip().splitlines()[-1])


@needs_glibc
def test_tuned_process_allocates_from_one_arena():
    """A thread of a tuned process allocates from the main arena (whose free memory the trim
    threshold bounds); without the tuning glibc gives it an arena of its own, and so does a
    user's MALLOC_ARENA_MAX."""
    assert _arenas("tune") == 1
    assert _arenas("import") == 2
    assert _arenas("tune", MALLOC_ARENA_MAX="4") == 2
    assert _arenas("tune", GLIBC_TUNABLES="glibc.malloc.arena_max=4") == 2


_REUSE_CHILD = """
import json, resource, sys
from pathlib import Path
sys.path.insert(0, sys.argv[2])
from pipeline.runtime.allocator import tune
tune()
import corpus
from pipeline.sim.simulate import simulate_capture
from pipeline.processing.process import process_recording
d = Path(sys.argv[1])
sim = simulate_capture("long-drive", duration_s=300.0, seed=3, outages=[])
rec = corpus.write_sim_recording(d / "r.mcap", sim)
faults = []
for k in range(3):
    a = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    process_recording(rec, d / f"o{k}.nav.mcap", variants="combined_constrained", workers=1)
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - a)
print(json.dumps(faults))
"""


@needs_glibc
def test_repeated_processing_reuses_the_heap(tmp_path):
    """A process that processes file after file (a batch worker) serves the later files
    from the heap the first one grew: the memory freed is kept, not handed back to the
    kernel to be faulted in again (on 5 min of data: ~5,000 minor page faults for the first
    file; the third one took ~4,700 when the streaming pass called malloc_trim, a few
    hundred at most without)."""
    out = subprocess.run([sys.executable, "-c", _REUSE_CHILD, str(tmp_path), str(ROOT / "tests")], cwd=ROOT,
                         env=_clean_env(), capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    first, _second, third = json.loads(out.stdout.strip().splitlines()[-1])
    assert first > 1000  # the first file grows the heap
    assert third < 0.25 * first
