"""The ``insgps`` command line.

Each command lives in its own small module ``pipeline/cli/cmd_<name>.py`` that defines
``register(app)``; those modules import only typer and the standard library at top level and
pull in numpy/numba/mcap/rerun inside the command body, so ``insgps --help`` stays fast.
Every :class:`~pipeline.errors.InsgpsError` becomes one line on stderr and a non-zero exit.

The console script (:func:`run`) tunes its process first (:func:`pipeline.runtime.apply`:
numba's start-up, one BLAS thread, the allocator); :func:`main`, which tests and notebooks
call in their own process, changes only the garbage collector for the duration of a
``process`` or ``ingest`` command.
"""

from __future__ import annotations

import functools
import importlib
import sys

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
    "tune",
)


@functools.cache
def _app():
    """The typer application, built on first use: typer and the command modules are
    imported then, so that :func:`main` can start a batch's fork server before them."""
    import typer

    app = typer.Typer(
        name="insgps",
        help="INS/GPS log processing: BP3010 strapdown + parallel Kalman filters over MCAP recordings.",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
        # plain help: typer's rich help formatter imports rich + markdown-it (~1 s of start-up
        # on every `--help`); progress bars and tables still use rich, imported by the commands
        rich_markup_mode=None,
    )
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(f"pipeline.cli.cmd_{name}")
        except ModuleNotFoundError as e:
            if e.name == f"pipeline.cli.cmd_{name}":
                continue
            raise
        mod.register(app)
    return app


def __getattr__(name: str):
    if name == "app":  # the typer application (:func:`_app`)
        return _app()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if args[:1] == ["batch"]:  # first of all: its fork server boots while typer is imported
        from pipeline.batch.server import start_server_early

        start_server_early(args)  # (the server tunes its own process: pipeline.runtime)
    from pipeline.errors import InsgpsError

    try:
        with _collection_for(args):
            app = sys.modules[__name__].app  # the module's attribute: a caller may have replaced it
            rc = app(args=argv, standalone_mode=False)
        if isinstance(rc, int) and rc != 0:
            return rc
    except InsgpsError as e:
        print(f"insgps: error: {e.one_line()}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("insgps: interrupted", file=sys.stderr)
        return 130
    except MemoryError:  # the last resort: the readers bound what they allocate
        print("insgps: error: out of memory", file=sys.stderr)
        return 2
    except SystemExit as e:  # typer/click exits (e.g. --help)
        return int(e.code or 0)
    except Exception as e:  # the parser's usage errors, Exit and Abort
        code = _parser_exit(e)
        if code is None:
            raise
        return code
    return 0


#: commands that run with Python's garbage collector off, from the command line's parsing to
#: their end (they create no reference cycles to speak of; see pipeline.runtime.gcpolicy)
NO_COLLECTION = ("process", "ingest")


def _collection_for(args: list[str]):
    """The garbage collector off for the commands of :data:`NO_COLLECTION` (and on again when
    the command ends), unchanged for the others."""
    import contextlib

    if args[:1] and args[0] in NO_COLLECTION:
        from pipeline.runtime.gcpolicy import paused_collection

        return paused_collection()
    return contextlib.nullcontext()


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


def run() -> None:
    """The ``insgps`` console script: the process's tuning (:func:`pipeline.runtime.apply`,
    before numpy and numba are imported: one OpenBLAS thread, the allocator's thresholds,
    numba's fast start-up and cache loading), :func:`main`, then the process ends without the
    interpreter's teardown of its modules.

    Clearing the modules of a process that has loaded numba, llvmlite, polars and the rest
    costs 0.17 s of every ``insgps process`` (CLI wall 1.585 vs 1.758 s, median of 6 each,
    side by side) for nothing: the outputs are closed and renamed into place before the
    command returns. What the teardown would do that matters is done here first, in the
    order the interpreter does it: non-daemon threads are joined, the ``atexit`` handlers run
    (Rerun's flush of its recordings, multiprocessing's clean-up, ``logging.shutdown``), and
    standard output and error are flushed; then ``os._exit`` with the command's status. An
    exception that escapes :func:`main` ends the process the usual way (traceback, status
    1). :func:`main` itself returns, for callers in Python (the tests, notebooks).

    For the commands of :data:`NO_COLLECTION` the garbage collector stays off to the end of
    the process: turned back on, its first pass would visit every object the command created
    (0.06 s, for ~1,000 objects to free) just before the process ends."""
    import atexit
    import os
    import threading

    from pipeline.runtime import apply

    apply()
    if sys.argv[1:2] and sys.argv[1] in NO_COLLECTION:
        from pipeline.runtime.gcpolicy import enabled

        if enabled():
            import gc

            gc.disable()  # (pipeline.runtime.gcpolicy; main's pause then leaves it off)
    rc = main()
    shutdown = getattr(threading, "_shutdown", None)
    if callable(shutdown):
        # what the interpreter calls first when it ends: the exit hooks of the thread pools
        # (concurrent.futures stops their idle workers), then a join of every non-daemon
        # thread. A pool an error path left open then cannot keep the process alive.
        shutdown()
    for t in threading.enumerate():
        if t is not threading.main_thread() and not t.daemon:
            t.join()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None:
                stream.flush()
        except (BrokenPipeError, ValueError):  # the reader has gone / the stream was closed
            rc = rc or 1
    os._exit(rc)


if __name__ == "__main__":  # python -m pipeline.cli.app: the console script's process
    run()
