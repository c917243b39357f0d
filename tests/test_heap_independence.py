"""The filters' results do not depend on what the heap held before.

A kernel that reads memory it does not own (past the end of an array, or a freed one; numba
does not check bounds) gives results that change with the heap's layout: the same in one
process, different in another (other threads, a longer test session). glibc fills newly
allocated and freed blocks with a byte pattern when ``MALLOC_PERTURB_`` is set; with its
per-thread cache off (``GLIBC_TUNABLES=glibc.malloc.tcache_count=0``) that covers every
block. A process so configured must give exactly the results of an ordinary one.

The drive has what once read past an array: after an outage the first fixes are rejected
until the gate recovery inflates the covariances by the innovations, and the receiver gives
no down velocity (the velocity innovation has two components, not three). The second test
runs the whole of ``process`` (every variant) the same way and compares the output files.
"""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import hashlib
import numpy as np
from navcore.engine.engine import run_variants
from navcore.filters.config import FilterConfig
from navcore.sim.simulate import simulate

drive = simulate("long-drive", seed=1, duration_s=1200)
imu, gps = drive.imu_data(), drive.gps_data()
names = ("feedback", "feedforward", "combined", "combined_constrained", "ekf15")
res = run_variants(names, imu, gps, FilterConfig.from_profile("table2"))
kinds = {e.kind for r in res.values() for e in r.events}
assert "filter_reset" in kinds, kinds  # the gate recovery ran
assert np.isnan(np.asarray(gps.vel_n)[:, 2]).all()  # no down velocity
h = hashlib.sha256()
for name in names:
    r = res[name]
    for part in (r.nav, r.filt, r.innovations):
        for f in part.__dataclass_fields__:
            h.update(np.ascontiguousarray(np.asarray(getattr(part, f))).tobytes())
print(h.hexdigest())
"""


PROCESS = r"""
import hashlib, sys
from pathlib import Path
from pipeline.processing.process import process_recording

res = process_recording(sys.argv[1], sys.argv[2], variants="all")
print(hashlib.sha256(Path(res.output).read_bytes()).hexdigest())
"""

PERTURBED = {"MALLOC_PERTURB_": "165", "GLIBC_TUNABLES": "glibc.malloc.tcache_count=0"}


def _digest(script: str, extra_env: dict, *args) -> str:
    env = dict(os.environ, **extra_env)
    out = subprocess.run([sys.executable, "-c", script, *map(str, args)], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip().splitlines()[-1]


def test_results_do_not_depend_on_heap_contents():
    assert _digest(SCRIPT, PERTURBED) == _digest(SCRIPT, {})


def test_processed_file_does_not_depend_on_heap_contents(tmp_path):
    # the whole pipeline: MCAP reading, every variant, the bulk encoders (which read the
    # columns by address) and the writer's threads; the output must be the same file
    from test_process import write_sim_recording

    rec = write_sim_recording(tmp_path / "in.mcap", chunk_size=64 << 10, with_foreign=False)
    plain = _digest(PROCESS, {}, rec, tmp_path / "a.nav.mcap")
    assert _digest(PROCESS, PERTURBED, rec, tmp_path / "b.nav.mcap") == plain
