"""Shared test set-up: the ``shared_data`` marker (:mod:`shared_data`) and, under CI, no
skipped tests.

CI (the ``CI`` environment variable set to anything but ``""``, ``0``, ``false`` or ``no``;
``.ci/run`` sets ``CI=true``) has every dependency and ``../shared``: a test that skips
there would hide a test that never runs, so every skip is reported as a failure, with the
skip's reason (for the tests of :mod:`shared_data`, the missing folder). Elsewhere (a bare
clone) skips stay skips and the summary names them (``-rs``; ``-ra`` is in the project's
pytest options).
"""

from __future__ import annotations

import os

import pytest

import shared_data


def ci() -> bool:
    """Whether this run is CI's (module doc)."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def pytest_configure(config):
    config.addinivalue_line("markers", f"{shared_data.MARKER}(*folders): reads these folders of "
                                       f"{shared_data.DATA} (skips without them, fails under CI)")


def pytest_report_header(config):
    gone = shared_data.missing()
    where = f"{shared_data.DATA} missing" if gone else str(shared_data.DATA)
    return f"insgps: shared captures: {where}; CI: {'yes (no test may skip)' if ci() else 'no'}"


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    report = yield
    if report.skipped and ci() and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = (f"skipped under CI, where every test must run: {reason}\n"
                           f"(CI has every dependency and {shared_data.DATA}; see tests/conftest.py)")
    return report
