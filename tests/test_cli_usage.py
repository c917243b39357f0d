"""Usage errors of the command line: the parser's message, exit status 2, no traceback."""

from __future__ import annotations

import pytest

from pipeline.cli.app import main


@pytest.mark.parametrize("argv, message", [
    (["process"], "Missing argument 'recording'"),
    (["process", "x.mcap", "--bogus"], "No such option: --bogus"),
    (["batch", "somewhere", "--jobs", "x"], "'x' is not a valid int"),
    (["nosuchcommand"], "No such command 'nosuchcommand'"),
])
def test_usage_error_is_reported_not_raised(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Usage: " in err
    assert "Traceback" not in err


def test_help_exits_zero(capsys):
    assert main(["process", "--help"]) == 0
    assert "--variants" in capsys.readouterr().out


def test_other_exceptions_propagate(monkeypatch):
    import pipeline.cli.app as cli

    def boom(*a, **k):
        raise RuntimeError("not the parser's")

    monkeypatch.setattr(cli, "app", boom)
    with pytest.raises(RuntimeError, match="not the parser's"):
        main(["process", "x"])
