"""tests/conftest.py: a test that needs a missing folder of ``../shared/data`` skips, its
reason naming the folder; under CI (``CI`` set) every skip fails the run instead. Checked by
running pytest on a small test file beside copies of this project's ``conftest.py`` and
``shared_data.py``."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent

_TESTS = '''
import pytest
import shared_data


@shared_data.needs("no-such-folder")
def test_needs_a_missing_folder():
    pass


@pytest.mark.parametrize("name", shared_data.names("no-such-folder", "*.log"))
@shared_data.needs("no-such-folder")
def test_over_a_missing_folders_files(name):
    pass


@pytest.mark.skip(reason="an ordinary skip")
def test_skipped():
    pass


@pytest.mark.xfail(reason="a known failure", strict=True)
def test_expected_to_fail():
    assert False


def test_plain():
    pass
'''


def _run(tmp_path: Path, ci: str | None) -> subprocess.CompletedProcess:
    d = tmp_path / "proj" / "tests"
    d.mkdir(parents=True, exist_ok=True)
    for name in ("conftest.py", "shared_data.py"):
        shutil.copy(HERE / name, d / name)
    (d / "test_sample.py").write_text(_TESTS)
    (d.parent / "pytest.ini").write_text("[pytest]\n")
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    if ci is not None:
        env["CI"] = ci
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "tests"],
                          cwd=d.parent, env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("ci", [None, "", "0", "false"])
def test_outside_ci_a_missing_folder_is_a_named_skip(tmp_path, ci):
    p = _run(tmp_path, ci)
    assert p.returncode == 0, p.stdout[-3000:]
    assert "1 passed, 3 skipped, 1 xfailed" in p.stdout
    missing = str(tmp_path / "shared" / "data" / "no-such-folder")
    assert p.stdout.count(f"needs the shared captures {missing} (missing in this clone)") == 2
    assert "an ordinary skip" in p.stdout


@pytest.mark.parametrize("ci", ["true", "1"])
def test_under_ci_every_skip_fails_the_run(tmp_path, ci):
    p = _run(tmp_path, ci)
    assert p.returncode == 1, p.stdout[-3000:]
    # (a skip happens while a test is set up: pytest reports the failures as errors)
    assert "1 passed, 1 xfailed, 3 errors" in p.stdout and "skipped" not in p.stdout.splitlines()[-1]
    assert p.stdout.count("skipped under CI, where every test must run") == 3
    assert str(tmp_path / "shared" / "data" / "no-such-folder") in p.stdout
    assert "an ordinary skip" in p.stdout
