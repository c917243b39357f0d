"""``insgps batch`` starts its fork server before the command-line parser is imported
(:func:`pipeline.batch.server.start_server_early`): which command lines do, which do not, that the
batch then uses that server (one fork server, its variants warmed), and that a command that
fails after the early start leaves no server process behind."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INSGPS = [sys.executable, "-c", "from pipeline.cli.app import run; run()"]


_HEAD = (
    "import json, os, sys\n"
    "from multiprocessing import forkserver\n"
    "import pipeline.batch.runner as b\n"
)


def _child(body: str, timeout: float = 120) -> dict:
    """Run ``body`` after :data:`_HEAD` in a fresh interpreter; its printed JSON."""
    p = subprocess.run([sys.executable, "-c", _HEAD + body], capture_output=True, text=True, cwd=ROOT,
                       timeout=timeout)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def _probe(argv: list[str]) -> dict:
    """In a fresh interpreter: the result of start_server_early(argv), whether typer was
    imported by then, and whether a fork server runs afterwards."""
    return _child(
        f"started = b.start_server_early({argv!r})\n"
        "pid = forkserver._forkserver._forkserver_pid\n"
        "print(json.dumps({'started': started, 'server': pid is not None,\n"
        "                  'typer': 'typer' in sys.modules,\n"
        "                  'env_left': 'INSGPS_BATCH_VARIANTS' in os.environ}))\n"
    )


@pytest.mark.parametrize("argv", [
    ["batch", "drives/"],
    ["batch", "drives/", "--jobs", "2", "--variants", "combined_constrained"],
    ["batch", "drives/", "--variants=all", "--engine", "local"],
    ["batch", "drives/", "--engine=local"],
])
def test_batch_command_lines_start_the_server(argv):
    d = _probe(argv)
    assert d == {"started": True, "server": True, "typer": False, "env_left": False}


@pytest.mark.parametrize("argv", [
    [],
    ["process", "a.mcap", "-o", "b.nav.mcap"],
    ["batch", "--help"],
    ["batch", "drives/", "-h"],
    ["batch", "drives/", "--engine", "dask"],
    ["batch", "drives/", "--engine=dask"],
    ["batch", "drives/", "--engine"],
    ["batch", "--", "drives/"],
    ["--help"],
])
def test_other_command_lines_start_nothing(argv):
    d = _probe(argv)
    assert d == {"started": False, "server": False, "typer": False, "env_left": False}


def _server_processes(tag: str) -> list[int]:
    """Processes (other than zombies) whose environment carries ``INSGPS_TEST_TAG=tag``."""
    found = []
    needle = f"INSGPS_TEST_TAG={tag}".encode()
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            env = Path(f"/proc/{entry}/environ").read_bytes()
            state = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if needle in env.split(b"\0") and state != "Z":
            found.append(int(entry))
    return found


@pytest.mark.parametrize("args, code", [
    (["batch", "/nonexistent/drives-{tag}"], 2),      # no recordings: a ConfigError
    (["batch", "somewhere", "--no-such-option"], 2),  # the parser refuses it
])
def test_failing_command_leaves_no_server_behind(args, code, tmp_path):
    tag = uuid.uuid4().hex
    env = dict(os.environ, INSGPS_TEST_TAG=tag)
    p = subprocess.run(INSGPS + [a.format(tag=tag) for a in args], capture_output=True, text=True,
                       cwd=ROOT, env=env, timeout=120)
    assert p.returncode == code, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert lines and ("error" in lines[-1].lower() or "no such option" in lines[-1].lower())
    deadline = time.monotonic() + 15.0
    while _server_processes(tag) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _server_processes(tag) == []


def test_batch_uses_the_early_server(tmp_path):
    """The batch's own start finds the early server running and forks its workers from it
    (the same server process before and after), and the outputs are complete."""
    import corpus
    from pipeline.sim.simulate import simulate_capture

    d = tmp_path / "in"
    d.mkdir()
    sim = simulate_capture("long-drive", duration_s=60.0, seed=4, outages=[])
    corpus.write_sim_recording(d / "a.mcap", sim)
    corpus.write_sim_recording(d / "b.mcap", sim)
    out = tmp_path / "out"
    argv = ["batch", str(d), "--jobs", "2", "--variants", "combined_constrained"]
    r = _child(
        f"assert b.start_server_early({argv!r})\n"
        "before = forkserver._forkserver._forkserver_pid\n"
        f"res = b.run_batch({str(d)!r}, jobs=2, outdir={str(out)!r}, variants='combined_constrained')\n"
        "after = forkserver._forkserver._forkserver_pid\n"
        "print(json.dumps({'before': before, 'after': after, 'processed': res.n_processed,\n"
        "                  'workers': sorted({it.worker for it in res.items})}))\n",
        timeout=300,
    )
    assert r["before"] is not None and r["before"] == r["after"]
    assert r["processed"] == 2 and len(r["workers"]) == 2 and r["before"] not in r["workers"]
    assert sorted(x.name for x in out.iterdir()) == ["a.nav.mcap", "b.nav.mcap"]


def test_the_command_line_starts_the_server_before_the_batch_module():
    """``pipeline.cli.app.main`` starts the server first: when the early start runs, neither the
    batch module (with its imports) nor the parser is loaded, and the server is up after it."""
    p = subprocess.run([sys.executable, "-c", (
        "import json, sys\n"
        "from multiprocessing import forkserver\n"
        "import pipeline.batch.server as s, pipeline.cli.app as c\n"
        "seen = {}\n"
        "orig = s.start_server_early\n"
        "def probe(argv):\n"
        "    seen['loaded'] = sorted(m for m in ('pipeline.batch.runner', 'typer', 'numpy') if m in sys.modules)\n"
        "    seen['started'] = orig(argv)\n"
        "    seen['server'] = forkserver._forkserver._forkserver_pid is not None\n"
        "    return seen['started']\n"
        "s.start_server_early = probe\n"
        "rc = c.main(['batch', '/nonexistent/drives', '--jobs', '2'])\n"
        "print(json.dumps({**seen, 'rc': rc}))\n")],
        capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.strip().splitlines()[-1])
    assert d == {"loaded": [], "started": True, "server": True, "rc": 2}


def test_the_early_start_module_alone_starts_the_server():
    d = json.loads(subprocess.run([sys.executable, "-c", (
        "import json, sys\n"
        "from multiprocessing import forkserver\n"
        "import pipeline.batch.server as s\n"
        "started = s.start_server_early(['batch', 'drives/'])\n"
        "print(json.dumps({'started': started, 'server': forkserver._forkserver._forkserver_pid is not None,\n"
        "                  'batch': 'pipeline.batch.runner' in sys.modules}))\n")],
        capture_output=True, text=True, cwd=ROOT, timeout=120, check=True).stdout)
    assert d == {"started": True, "server": True, "batch": False}


def test_the_early_start_defaults_are_the_batch_settings():
    """Without ``pipeline.batch.runner`` loaded, the early start takes ``BATCH_DEFAULTS``: they must be
    the module's own settings as it defines them."""
    d = json.loads(subprocess.run([sys.executable, "-c", (
        "import json\n"
        "import pipeline.batch.server as s, pipeline.batch.runner as b\n"
        "print(json.dumps({'defaults': s.BATCH_DEFAULTS, 'batch': {k: getattr(b, k) for k in s.BATCH_DEFAULTS}}))\n")],
        capture_output=True, text=True, cwd=ROOT, timeout=120, check=True).stdout)
    assert d["defaults"] == d["batch"]
    assert set(d["defaults"]) == {"START_METHOD", "IN_PROCESS_SINGLE", "WARM"}


@pytest.mark.parametrize("setting", ["b.START_METHOD = 'spawn'", "b.IN_PROCESS_SINGLE = True"])
def test_the_early_start_follows_changed_batch_settings(setting):
    """Settings changed on ``pipeline.batch.runner`` before the command line runs (as the benchmarks'
    configurations do) hold for the early start too: no fork server for a spawn pool or an
    in-process batch."""
    d = _child(f"{setting}\n" + (
        "started = b.start_server_early(['batch', 'drives/'])\n"
        "print(json.dumps({'started': started, 'server': forkserver._forkserver._forkserver_pid is not None}))\n"))
    assert d == {"started": False, "server": False}
