"""pipeline.runtime.gcpolicy: the batch fork server boots with Python's garbage collector off and
freezes what it has built before it forks; its workers turn the collector back on. A library
import leaves the collector alone."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _child(code: str, **env) -> dict:
    e = {k: v for k, v in os.environ.items() if k not in ("INSGPS_GC_PAUSE", "INSGPS_BATCH_VARIANTS")}
    e.update(env)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_library_import_leaves_the_collector_alone():
    r = _child("import gc, json\nimport pipeline, pipeline.runtime.gcpolicy, pipeline.batch.runner, pipeline.batch.preload\n"
               "print(json.dumps({'enabled': gc.isenabled(), 'frozen': gc.get_freeze_count()}))")
    assert r == {"enabled": True, "frozen": 0}


_PAUSE = """
import gc, json
from pipeline.runtime import gcpolicy
out = {"paused_now": gcpolicy.pause(), "enabled_while_paused": gc.isenabled(), "paused": gcpolicy.paused()}
garbage = [[] for _ in range(100)]
for g in garbage:
    g.append(g)  # reference cycles, alive
out["resumed"] = gcpolicy.resume()
out["enabled_after"] = gc.isenabled()
out["frozen_at_least_the_lists"] = gc.get_freeze_count() >= len(garbage)
out["resumed_again"] = gcpolicy.resume()
print(json.dumps(out))
"""


def test_pause_then_resume_freezes_what_is_alive():
    r = _child(_PAUSE)
    assert r == {"paused_now": True, "enabled_while_paused": False, "paused": True, "resumed": True,
                 "enabled_after": True, "frozen_at_least_the_lists": True, "resumed_again": False}


def test_pause_can_be_turned_off():
    r = _child(_PAUSE, INSGPS_GC_PAUSE="0")
    assert r["paused_now"] is False and r["enabled_while_paused"] is True and r["resumed"] is False
    assert r["enabled_after"] is True


def test_pause_leaves_a_collector_the_user_turned_off():
    r = _child("import gc, json\ngc.disable()\nfrom pipeline.runtime import gcpolicy\n"
               "print(json.dumps({'paused': gcpolicy.pause(), 'resumed': gcpolicy.resume(), 'enabled': gc.isenabled()}))")
    assert r == {"paused": False, "resumed": False, "enabled": False}


_SERVER_THEN_WORKER = """
import gc, json, os
import pipeline.batch.preload  # the fork server's preload (INSGPS_BATCH_VARIANTS is set)
server = {"enabled": gc.isenabled(), "frozen": gc.get_freeze_count(), "tracked": len(gc.get_objects())}
from multiprocessing import Pipe
from pipeline.batch import runner as batch
ours, theirs = Pipe()
ours.send(None)  # stop at once
batch._worker_main(theirs, os.getpid())  # what a worker forked from the server runs
print(json.dumps({"server": server, "worker_enabled": gc.isenabled()}))
"""


def test_fork_server_boots_without_collecting_and_workers_collect():
    # no warm-up ("off"), the imports only: the server's state is what its workers inherit
    r = _child(_SERVER_THEN_WORKER, INSGPS_BATCH_VARIANTS="off")
    assert r["server"]["enabled"] is False
    # everything the imports built (numpy, the processing modules) is frozen: a worker's
    # collections never visit (and so never write to) the pages it shares with the server
    assert r["server"]["frozen"] > 10_000
    assert r["server"]["tracked"] < 100
    assert r["worker_enabled"] is True


def test_fork_server_collects_as_usual_when_turned_off():
    r = _child(_SERVER_THEN_WORKER, INSGPS_BATCH_VARIANTS="off", INSGPS_GC_PAUSE="0")
    assert r["server"]["enabled"] is True and r["server"]["frozen"] > 10_000
    assert r["worker_enabled"] is True


def test_paused_collection_turns_it_back_on_even_after_an_error():
    import gc

    from pipeline.runtime.gcpolicy import paused_collection

    assert gc.isenabled()
    with paused_collection() as did:
        assert did is True and not gc.isenabled()
    assert gc.isenabled()
    try:
        with paused_collection():
            raise ValueError("inside")
    except ValueError:
        pass
    assert gc.isenabled()
    gc.disable()  # a caller's choice is kept
    try:
        with paused_collection() as did:
            assert did is False and not gc.isenabled()
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_paused_collection_can_be_turned_off(monkeypatch):
    import gc

    from pipeline.runtime.gcpolicy import paused_collection

    monkeypatch.setenv("INSGPS_GC_PAUSE", "0")
    with paused_collection() as did:
        assert did is False and gc.isenabled()


def _seen_by(monkeypatch, module: str, name: str) -> list[bool]:
    """Replace ``module.name`` by a function that records whether the collector is on and
    fails as a bad input does."""
    import gc
    import importlib

    from pipeline.errors import RecordingError

    seen: list[bool] = []

    def fake(*args, **kwargs):
        seen.append(gc.isenabled())
        raise RecordingError("stop here", path="x.mcap")

    monkeypatch.setattr(importlib.import_module(module), name, fake)
    return seen


def test_process_command_runs_without_collection_and_turns_it_back_on(monkeypatch, tmp_path):
    import gc

    from pipeline.cli.app import main

    seen = _seen_by(monkeypatch, "pipeline.processing.process", "process_recording")
    rc = main(["process", str(tmp_path / "in.mcap"), "-o", str(tmp_path / "out.mcap")])
    assert rc != 0 and seen == [False]
    assert gc.isenabled()


def test_ingest_command_runs_without_collection_and_turns_it_back_on(monkeypatch, tmp_path):
    import gc

    from pipeline.cli.app import main

    seen = _seen_by(monkeypatch, "pipeline.formats.ingest", "ingest_captures")
    rc = main(["ingest", "--imu", str(tmp_path / "a.bp3010"), "--gps", str(tmp_path / "a.nmea"),
               "-o", str(tmp_path / "out.mcap")])
    assert rc != 0 and seen == [False]
    assert gc.isenabled()


_CONSOLE = """
import atexit, gc, sys
atexit.register(lambda: print("collector on at the end:", gc.isenabled()))
sys.argv = ["insgps"] + sys.argv[1:]
from pipeline.cli.app import run
run()
"""


def _console(*args: str, **env) -> str:
    e = {k: v for k, v in os.environ.items() if k != "INSGPS_GC_PAUSE"}
    e.update(env)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    p = subprocess.run([sys.executable, "-c", _CONSOLE, *args], capture_output=True, text=True, env=e, cwd=ROOT,
                       timeout=300)
    assert p.returncode != 0  # (a missing input)
    assert "x.mcap" in p.stderr
    return p.stdout.strip().splitlines()[-1]


def test_console_script_leaves_the_collector_off_to_the_end_of_process_and_ingest(tmp_path):
    missing = str(tmp_path / "x.mcap")
    assert _console("process", missing) == "collector on at the end: False"
    assert _console("ingest", "--imu", missing, "--gps", missing, "-o", str(tmp_path / "o.mcap")) == \
        "collector on at the end: False"
    # the other commands keep it; so does INSGPS_GC_PAUSE=0
    assert _console("doctor", missing) == "collector on at the end: True"
    assert _console("process", missing, INSGPS_GC_PAUSE="0") == "collector on at the end: True"
