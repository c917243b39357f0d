"""Faults while writing: ``insgps process`` / ``insgps batch`` killed with SIGKILL at seeded
random points, and a full disk.

Kill runs: each run is a real ``insgps`` subprocess in its own session, killed (the whole
process group) either after a seeded random delay or a seeded random
moment after its output's temporary file appears (the write phase, where a partial file
could be left). Afterwards: nothing under the final name unless it is the complete output
(byte-identical to an uninterrupted run), the inputs byte-identical, and a rerun in the same
directory completes with byte-identical output and removes the temporary files the SIGKILL
left behind (``.<name>.<host>.p<pid>...tmp``, never under the final name; see
:mod:`pipeline.mcap.atomic`). Runs go four at a time to keep the test short.

Disk full: a 256 KiB tmpfs when ``mount -t tmpfs`` is allowed (root), else and always also
an injected ``ENOSPC`` in the atomic writer: non-zero exit, one line naming the output and
saying "disk full", nothing left in the output directory.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import corpus
from failing_file import FailingFile

SEED = 2024
N_PROCESS_KILLS = 4
N_BATCH_KILLS = 3
PARALLEL_RUNS = 4
RUN_TIMEOUT_S = 600.0
VARIANTS = "combined_constrained"
INSGPS = [sys.executable, "-c", "import sys; from pipeline.cli.app import main; sys.exit(main())"]


def sha(p: Path) -> str:
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> list[Path]:
    from pipeline.sim.simulate import simulate_capture

    d = tmp_path_factory.mktemp("recordings")
    out = []
    for k, seed in enumerate((2, 3)):
        sim = simulate_capture("long-drive", duration_s=75.0, seed=seed, outages=[])
        out.append(corpus.write_sim_recording(d / f"drive{k}.mcap", sim))
    return out


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1]) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def run_cli(args: list[str], cwd: Path, *, kill: tuple[str, float] | None = None, watch: Path | None = None):
    """Run ``insgps ARGS``; ``kill=('after', s)`` SIGKILLs it ``s`` seconds after start,
    ``kill=('writing', s)`` ``s`` seconds after a temporary output appears in ``watch``.
    Returns (returncode, killed, stderr)."""
    p = subprocess.Popen(INSGPS + args, cwd=cwd, env=_env(), stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, start_new_session=True)
    killed = False
    try:
        if kill is not None:
            mode, delay = kill
            t0 = time.monotonic()
            if mode == "writing":
                while p.poll() is None and time.monotonic() - t0 < RUN_TIMEOUT_S:
                    if any(f.name.endswith(".tmp") for f in watch.iterdir()):
                        break
                    time.sleep(0.002)
            else:
                while p.poll() is None and time.monotonic() - t0 < delay:
                    time.sleep(0.01)
                delay = 0.0
            time.sleep(delay)
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                killed = True
        _, err = p.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return p.returncode, killed, err.decode(errors="replace")


def kill_plan(n: int, rng: np.random.Generator) -> list[tuple[str, float]]:
    """Half the kills in the write phase (0-100 ms after the temporary file appears), half
    at a uniform time in the first 5 s (start-up, reading, filtering)."""
    return [("writing", float(rng.uniform(0.0, 0.1))) if k % 2 == 0 else ("after", float(rng.uniform(0.5, 5.0)))
            for k in range(n)]


def test_process_killed_at_random_points(recordings, tmp_path):
    rng = np.random.default_rng(SEED)
    src = recordings[0]
    plan = kill_plan(N_PROCESS_KILLS, rng)

    def one(k: int):
        d = tmp_path / f"run{k}"
        d.mkdir()
        inp = d / "drive.mcap"
        shutil.copyfile(src, inp)
        before = sha(inp)
        out = d / "out"
        out.mkdir()
        final = out / "drive.nav.mcap"
        args = ["process", str(inp), "-o", str(final), "--variants", VARIANTS]
        if k < 0:
            rc, killed, err = run_cli(args, d)
            return d, rc, killed, err, None, before
        rc, killed, err = run_cli(args, d, kill=plan[k], watch=out)
        state = (final.exists(), sha(final) if final.exists() else None,
                 sorted(f.name for f in out.iterdir() if f.name != final.name))
        rc2, _, err2 = run_cli(args, d)  # rerun in place
        return d, rc, killed, (err, err2, rc2), state, before

    with ThreadPoolExecutor(PARALLEL_RUNS) as ex:
        results = list(ex.map(one, [-1] + list(range(N_PROCESS_KILLS))))
    ref_dir, rc, _, err, _, _ = results[0]
    assert rc == 0, err
    ref = sha(ref_dir / "out" / "drive.nav.mcap")
    damaged = leftovers = kills = 0
    for d, rc, killed, (err, err2, rc2), (existed, h, others), before in results[1:]:
        kills += killed
        if existed and h != ref:
            damaged += 1
        leftovers += len(others)
        assert all(o.startswith(".") and o.endswith(".tmp") for o in others), others
        assert sha(d / "drive.mcap") == before, "input modified"
        assert rc2 == 0, err2
        assert sha(d / "out" / "drive.nav.mcap") == ref, "rerun output differs from an uninterrupted run"
        assert sorted(f.name for f in (d / "out").iterdir()) == ["drive.nav.mcap"], \
            "the rerun left the killed run's temporary files"
        if not killed:
            assert rc == 0 and h == ref
    assert damaged == 0, f"{damaged} runs left a damaged file under the final name"
    assert kills >= N_PROCESS_KILLS // 2, f"only {kills} of {N_PROCESS_KILLS} runs were killed before finishing"
    print(f"process kills: {kills}, damaged outputs: {damaged}, leftover temporary files: {leftovers}")


def test_batch_killed_at_random_points(recordings, tmp_path):
    rng = np.random.default_rng(SEED + 1)
    plan = kill_plan(N_BATCH_KILLS, rng)

    def one(k: int):
        d = tmp_path / f"batch{k}"
        (d / "in").mkdir(parents=True)
        for r in recordings:
            shutil.copyfile(r, d / "in" / r.name)
        before = {r.name: sha(d / "in" / r.name) for r in recordings}
        out = d / "out"
        out.mkdir()
        args = ["batch", str(d / "in"), "-o", str(out), "--jobs", "1", "--variants", VARIANTS]
        if k < 0:
            rc, killed, err = run_cli(args, d)
            return d, rc, killed, err, None, before
        rc, killed, err = run_cli(args, d, kill=plan[k], watch=out)
        state = {f.name: sha(f) for f in out.iterdir()}
        rc2, _, err2 = run_cli(args, d)
        return d, rc, killed, (err, err2, rc2), state, before

    with ThreadPoolExecutor(PARALLEL_RUNS) as ex:
        results = list(ex.map(one, [-1] + list(range(N_BATCH_KILLS))))
    ref_dir, rc, _, err, _, _ = results[0]
    assert rc == 0, err
    names = [r.name.replace(".mcap", ".nav.mcap") for r in recordings]
    ref = {n: sha(ref_dir / "out" / n) for n in names}
    damaged = kills = 0
    for d, rc, killed, (err, err2, rc2), state, before in results[1:]:
        kills += killed
        for name, h in state.items():
            if name in ref:
                damaged += h != ref[name]
            else:
                assert name.startswith(".") and name.endswith(".tmp"), name
        assert {n: sha(d / "in" / n) for n in before} == before, "input modified"
        assert rc2 == 0, err2
        assert {n: sha(d / "out" / n) for n in names} == ref, "rerun outputs differ from an uninterrupted run"
        assert sorted(f.name for f in (d / "out").iterdir()) == sorted(names), \
            "the rerun left the killed run's temporary files"
    assert damaged == 0
    assert kills >= N_BATCH_KILLS // 2


# ----------------------------------------------------------------------------- disk full
@contextlib.contextmanager
def tiny_tmpfs(size: str = "256k"):
    """A tmpfs of ``size`` (root only); yields its path, or None when mounting is refused."""
    d = Path(tempfile.mkdtemp(prefix="insgps-full-"))
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)],
                       capture_output=True)
    if r.returncode != 0:
        d.rmdir()
        yield None
        return
    try:
        yield d
    finally:
        subprocess.run(["umount", str(d)], check=False)
        d.rmdir()


@pytest.fixture
def injected_enospc(monkeypatch):
    import pipeline.mcap.atomic as atomic

    real = os.fdopen
    monkeypatch.setattr(atomic.os, "fdopen", lambda fd, mode="r", *a, **k: FailingFile(real(fd, mode, *a, **k), 64 * 1024))


def _check_disk_full(rc: int, err: str, out: Path) -> None:
    lines = [x for x in err.splitlines() if x.strip()]
    assert rc != 0
    assert len(lines) == 1 and lines[0].startswith("insgps: error: "), err
    assert "disk full" in lines[0] and str(out) in lines[0], lines[0]
    assert not out.exists()
    assert list(out.parent.iterdir()) == [], "partial output left behind"


@pytest.mark.parametrize("how", ["tmpfs", "injected"])
def test_process_disk_full(recordings, tmp_path, capsys, request, how):
    from pipeline.cli.app import main

    inp = recordings[0]
    before = sha(inp)
    with tiny_tmpfs() as fs:
        if fs is None or how == "injected":
            request.getfixturevalue("injected_enospc")
            fs = tmp_path / "full"
            fs.mkdir()
        out = fs / "drive.nav.mcap"
        capsys.readouterr()
        rc = main(["process", str(inp), "-o", str(out), "--variants", VARIANTS])
        _check_disk_full(rc, capsys.readouterr().err, out)
    assert sha(inp) == before


@pytest.mark.parametrize("how", ["tmpfs", "injected"])
def test_ingest_disk_full(tmp_path, capsys, request, how):
    from pipeline.cli.app import main

    (tmp_path / "in").mkdir()
    truth = corpus.random_truth(np.random.default_rng(4), 64 * 60, false_sync=False)
    imu = tmp_path / "in" / "imu.bp3010"
    imu.write_bytes(corpus.truth_bytes(truth))
    (tmp_path / "in" / "imu.bp3010.json").write_text(__import__("json").dumps(corpus.SIDECAR))
    gps = tmp_path / "in" / "gps.nmea"
    gps.write_bytes(b"".join(corpus.nmea_log(60)))
    before = {p: sha(p) for p in (imu, gps)}
    with tiny_tmpfs("64k") as fs:
        if fs is None or how == "injected":
            request.getfixturevalue("injected_enospc")
            fs = tmp_path / "full"
            fs.mkdir()
        out = fs / "run.mcap"
        capsys.readouterr()
        rc = main(["ingest", "--imu", str(imu), "--gps", str(gps), "-o", str(out)])
        _check_disk_full(rc, capsys.readouterr().err, out)
    assert {p: sha(p) for p in before} == before
