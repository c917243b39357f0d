"""The ``insgps`` command line.

Each command lives in its own small module ``pipeline/cmd_<name>.py`` that defines
``register(app)``; those modules import only typer and the standard library at top level and
pull in numpy/numba/mcap/rerun inside the command body, so ``insgps --help`` stays fast.
Every :class:`~pipeline.errors.InsgpsError` becomes one line on stderr and a non-zero exit.
"""

from __future__ import annotations

import importlib
import sys

import typer

COMMAND_MODULES = (
    "demo",
    "simulate",
    "ingest",
    "process",
    "batch",
    "evaluate",
    "view",
    "export",
    "allan",
    "calibrate",
    "doctor",
)

app = typer.Typer(
    name="insgps",
    help="INS/GPS log processing: BP3010 strapdown + parallel Kalman filters over MCAP recordings.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # plain help: typer's rich help formatter imports rich + markdown-it (~1 s of start-up on
    # every `--help`); progress bars and tables still use rich, imported by the commands
    rich_markup_mode=None,
)


def _register_all() -> None:
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(f"pipeline.cmd_{name}")
        except ModuleNotFoundError as e:
            if e.name == f"pipeline.cmd_{name}":
                continue
            raise
        mod.register(app)


_register_all()


def main(argv: list[str] | None = None) -> int:
    from .allocator import tune
    from .errors import InsgpsError

    tune()  # the allocator's thresholds for processing runs (pipeline.allocator)

    try:
        rc = app(args=argv, standalone_mode=False)
        if isinstance(rc, int) and rc != 0:
            return rc
    except InsgpsError as e:
        print(f"insgps: error: {e.one_line()}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("insgps: interrupted", file=sys.stderr)
        return 130
    except SystemExit as e:  # typer/click exits (e.g. --help)
        return int(e.code or 0)
    except Exception as e:  # the parser's usage errors, Exit and Abort
        code = _parser_exit(e)
        if code is None:
            raise
        return code
    return 0


def _parser_exit(e: Exception) -> int | None:
    """The exit status for an exception of the command-line parser (typer's, which vendors
    click's, or click's), after showing it as they show it ("Usage: ..." and one line naming
    the problem); None for any other exception."""
    if not type(e).__module__.split(".")[0] in ("typer", "click"):
        return None
    show = getattr(e, "show", None)
    if callable(show):
        show()
    code = getattr(e, "exit_code", None)
    return code if isinstance(code, int) else 1  # Abort carries none


if __name__ == "__main__":
    sys.exit(main())
