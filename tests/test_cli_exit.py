"""The ``insgps`` console script (:func:`pipeline.cli.app.run`) ends the process without the
interpreter's module teardown, and loses nothing of what the teardown would have done."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUN = "from pipeline.cli.app import run; run()"
MAIN = "import sys; from pipeline.cli.app import main; sys.exit(main())"


def _py(code: str, *args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=120, **kw)


def test_console_script_is_run():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["insgps"] == "pipeline.cli.app:run"


def test_piped_output_and_status_are_those_of_main():
    # piped standard output is block-buffered: without the flush before os._exit it is lost
    fast, ref = _py(RUN, "--help"), _py(MAIN, "--help")
    assert fast.returncode == ref.returncode == 0
    assert fast.stdout == ref.stdout and "process" in fast.stdout


def test_error_status_and_message_are_those_of_main(tmp_path):
    missing = str(tmp_path / "none.mcap")
    fast, ref = _py(RUN, "process", missing), _py(MAIN, "process", missing)
    assert fast.returncode == ref.returncode != 0
    assert fast.stderr == ref.stderr and "none.mcap" in fast.stderr


def test_atexit_handlers_and_threads_finish_but_modules_are_not_torn_down(tmp_path):
    mark = tmp_path / "marks.txt"
    code = f"""
import atexit, threading, time
P = {str(mark)!r}
def note(s):
    with open(P, "a") as f:
        f.write(s + "\\n")
atexit.register(note, "atexit")
def late():
    time.sleep(0.3)
    note("thread")
threading.Thread(target=late).start()  # non-daemon: the exit waits for it
class Teardown:
    def __init__(self):
        self.open, self.path = open, P  # the teardown clears builtins and globals: keep them
    def __del__(self):
        with self.open(self.path, "a") as f:
            f.write("teardown\\n")
keep = Teardown()  # a module global: only the interpreter's teardown would collect it
{RUN}
"""
    p = _py(code, "--help")
    assert p.returncode == 0, p.stderr
    assert mark.read_text().split() == ["thread", "atexit"]


def test_an_escaping_exception_ends_the_usual_way():
    code = """
import pipeline.cli.app as cli
def boom(*a, **k):
    raise RuntimeError("not the parser's")
cli.app = boom
cli.run()
"""
    p = _py(code, "process", "x")
    assert p.returncode == 1
    assert "Traceback" in p.stderr and "not the parser's" in p.stderr
