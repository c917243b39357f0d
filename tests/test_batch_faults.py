"""The batch worker pool under faults: a worker killed with SIGKILL costs exactly its file
(reported failed with a one-line reason, the other files finish, exit status 1, nothing
under its final name); the batch process killed (SIGKILL) or terminated (SIGTERM) takes its
worker processes with it within a bounded time, leaves nothing partial under a final name,
and a rerun completes with outputs byte-identical to a sequential run. Both start methods of
the local pool: the fork server (the default on Linux) and spawn (the fallback elsewhere)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import corpus
from pipeline.mcap import atomic

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = "combined_constrained"
N_FILES = 4
DURATION_S = 300.0  # the write phase lasts ~0.1 s: time to see a temporary file and act
STOP_BOUND_S = 10.0  # workers must be gone this long after the batch process
RUN_TIMEOUT_S = 300.0
INSGPS = [sys.executable, "-c", "import sys; from pipeline.cli.app import main; sys.exit(main())"]
#: the same command line with the local pool's spawn start method (the fallback where the
#: platform has no fork server): its workers are fresh interpreters, children of the batch
SPAWN = [sys.executable, "-c", "import sys; import pipeline.batch.runner as b; b.START_METHOD = 'spawn'; "
                               "from pipeline.cli.app import main; sys.exit(main())"]
METHODS = {"forkserver": INSGPS, "spawn": SPAWN}


def sha(p: Path) -> str:
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Path:
    from pipeline.sim.simulate import simulate_capture

    d = tmp_path_factory.mktemp("fleet")
    for seed in (2, 3):
        sim = simulate_capture("long-drive", duration_s=DURATION_S, seed=seed, outages=[])
        corpus.write_sim_recording(d / f"drive{seed - 2}.mcap", sim)
    for k in (2, 3):  # same content under other names: same work per file
        shutil.copyfile(d / f"drive{k - 2}.mcap", d / f"drive{k}.mcap")
    return d


@pytest.fixture(scope="module")
def reference(fleet, tmp_path_factory) -> dict[str, str]:
    """SHA-256 of every output of a sequential run in this process (no pool)."""
    import pipeline.batch.runner as batch

    out = tmp_path_factory.mktemp("ref")
    old, batch.IN_PROCESS_SINGLE = batch.IN_PROCESS_SINGLE, True
    try:
        res = batch.run_batch(fleet, jobs=1, outdir=out, variants=VARIANTS)
    finally:
        batch.IN_PROCESS_SINGLE = old
    assert res.n_processed == N_FILES, [it.reason for it in res.items]
    return {p.name: sha(p) for p in out.iterdir()}


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def start_batch(indir: Path, outdir: Path, jobs: int = 2, method: str = "forkserver") -> subprocess.Popen:
    return subprocess.Popen(METHODS[method] + ["batch", str(indir), "-o", str(outdir), "--jobs", str(jobs),
                                      "--variants", VARIANTS, "--json"],
                            env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)


def wait_for_temp(outdir: Path, p: subprocess.Popen) -> tuple[str, int]:
    """First temporary output file to appear: (its final name, the writer's pid)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < RUN_TIMEOUT_S:
        for e in os.scandir(outdir):
            if e.name.endswith(".tmp"):
                final = e.name[1:e.name.index(".nav.mcap.") + len(".nav.mcap")]
                m = atomic._temp_pattern(final, ".mcap").fullmatch(e.name)
                assert m is not None, e.name
                return final, int(m["pid"])
        assert p.poll() is None, p.communicate()
        time.sleep(0.001)
    raise AssertionError("no temporary output appeared")


def descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for e in os.scandir("/proc"):
        if not e.name.isdigit():
            continue
        try:
            stat = Path(e.path, "stat").read_bytes()
        except OSError:
            continue
        ppid = int(stat[stat.rfind(b")") + 2:].split()[1])
        children.setdefault(ppid, []).append(int(e.name))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            if c not in out:
                out.add(c)
                todo.append(c)
    return out


def running(pids: set[int]) -> set[int]:
    """Those of ``pids`` still running (not exited; a zombie has stopped)."""
    return {p for p in pids if atomic._proc_start_ticks(p) is not None}


def copy_inputs(fleet: Path, d: Path) -> tuple[Path, Path, dict]:
    (d / "in").mkdir(parents=True)
    for f in fleet.iterdir():
        shutil.copyfile(f, d / "in" / f.name)
    (d / "out").mkdir()
    return d / "in", d / "out", {f.name: sha(f) for f in (d / "in").iterdir()}


def spawned_workers(pid: int) -> set[int]:
    """Children of ``pid`` started by multiprocessing's spawn (``... spawn_main ...``)."""
    out = set()
    for c in descendants(pid):
        try:
            if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes():
                out.add(c)
        except OSError:
            pass
    return out


@pytest.mark.parametrize("method", ["forkserver", "spawn"])
def test_killed_worker_fails_its_file_only(fleet, reference, tmp_path, method):
    indir, outdir, before = copy_inputs(fleet, tmp_path)
    p = start_batch(indir, outdir, method=method)
    try:
        victim, pid = wait_for_temp(outdir, p)
        if method == "spawn":
            assert pid in spawned_workers(p.pid), "the writer is not a spawned worker"
        os.kill(pid, signal.SIGKILL)
        out, err = p.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == 1, err
    d = json.loads(out)
    by_name = {Path(it["output"]).name: it for it in d["items"]}
    failed = [n for n, it in by_name.items() if it["status"] == "failed"]
    assert failed == [victim], (victim, d)
    reason = by_name[victim]["reason"]
    assert reason == f"{victim.replace('.nav.mcap', '.mcap')}: worker died (signal 9, SIGKILL)"
    assert [x for x in err.decode().splitlines() if x.strip()] == [f"insgps: error: {reason}"]
    assert (d["processed"], d["failed"]) == (N_FILES - 1, 1)
    # the others are complete and identical to the sequential run; nothing else is left
    assert {f.name: sha(f) for f in outdir.iterdir()} == {n: h for n, h in reference.items() if n != victim}
    assert {f.name: sha(f) for f in indir.iterdir()} == before


@pytest.mark.parametrize("sig,method", [(signal.SIGKILL, "forkserver"), (signal.SIGTERM, "forkserver"),
                                        (signal.SIGKILL, "spawn"), (signal.SIGTERM, "spawn")],
                         ids=["SIGKILL", "SIGTERM", "spawn-SIGKILL", "spawn-SIGTERM"])
def test_killed_batch_process_takes_its_workers(fleet, reference, tmp_path, sig, method):
    indir, outdir, before = copy_inputs(fleet, tmp_path)
    p = start_batch(indir, outdir, method=method)
    family: set[int] = set()
    try:
        wait_for_temp(outdir, p)  # the workers are busy, one of them writing
        family = descendants(p.pid)
        assert len(family) >= 3, family  # fork server (or spawned workers) + 2 workers
        if method == "spawn":
            assert len(spawned_workers(p.pid)) >= 2, family
        os.kill(p.pid, sig)  # the batch process only, not its process group
        p.communicate(timeout=RUN_TIMEOUT_S)
        t_dead = time.monotonic()
        while running(family) and time.monotonic() - t_dead < STOP_BOUND_S:
            time.sleep(0.01)
        left = running(family)
        stopped_in = time.monotonic() - t_dead
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        for q in running(family):  # whatever happens, the test leaves nothing running
            os.kill(q, signal.SIGKILL)
    assert p.returncode == -sig
    assert not left, f"workers {sorted(left)} still running {STOP_BOUND_S} s after the batch process"
    snapshot = {f.name: (f.stat().st_size, f.stat().st_mtime_ns) for f in outdir.iterdir()}
    time.sleep(0.3)
    assert {f.name: (f.stat().st_size, f.stat().st_mtime_ns) for f in outdir.iterdir()} == snapshot, \
        "files still changing after the batch process and its workers ended"
    for name in snapshot:
        if name.endswith(".tmp"):
            assert sig == signal.SIGKILL, f"{name}: SIGTERM must remove the temporary files"
        else:
            assert sha(outdir / name) == reference[name], f"{name}: partial output under a final name"
    print(f"{signal.Signals(sig).name}: {len(family)} processes stopped {stopped_in:.2f} s after "
          f"the batch process; left {sorted(snapshot)}")

    r = start_batch(indir, outdir, method=method)
    out, err = r.communicate(timeout=RUN_TIMEOUT_S)
    assert r.returncode == 0, err
    assert {f.name: sha(f) for f in outdir.iterdir()} == reference  # and no temporary file left
    assert {f.name: sha(f) for f in indir.iterdir()} == before
