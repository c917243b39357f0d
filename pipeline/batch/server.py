"""The fork server of ``insgps batch`` (the ``local`` engine): its multiprocessing context,
its start, and its early start from the command line.

Kept apart from :mod:`pipeline.batch.runner` so that the console script can start the server
before anything else: this module imports only ``os`` and ``sys`` at top level, and
``multiprocessing`` when a server is started. From the console script's launch to the
server's start is then the interpreter's start, ``pipeline``'s package import and
``multiprocessing.forkserver``'s import (about 0.03 s on this project's machines, against
0.05-0.08 s through :mod:`pipeline.batch.runner` and its imports). The server boots (an interpreter,
the processing modules, the warm-up of :mod:`pipeline.batch.preload`: about 0.4 s on one
CPU) while the batch process imports the command-line parser and checks its arguments.

The batch's settings stay in :mod:`pipeline.batch.runner` (``START_METHOD``, ``IN_PROCESS_SINGLE``,
``WARM``), where callers change them after importing it; :func:`start_server_early` reads
them there when that module is loaded, and takes their defaults (:data:`BATCH_DEFAULTS`)
when it is not, since nothing can have changed them then.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

#: modules the fork server imports once; every worker is forked from it with them loaded
PRELOAD = ("pipeline.batch.preload",)
#: the defaults of :mod:`pipeline.batch.runner`'s settings, for a command line that starts the server
#: before that module is imported (a test checks they are the module's own)
BATCH_DEFAULTS = {"START_METHOD": None, "IN_PROCESS_SINGLE": False, "WARM": True}


def mp_context(start_method: str | None = None):
    """The ``forkserver`` context where the platform has it (a clean single-threaded server
    process, started by exec, that imports :data:`PRELOAD` once; workers are forked from it,
    so neither the caller's threads nor its imports leak into them), else ``spawn``; or the
    ``start_method`` asked for."""
    import multiprocessing

    methods = multiprocessing.get_all_start_methods()
    method = start_method or ("forkserver" if "forkserver" in methods else "spawn")
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(list(PRELOAD))
    return ctx


def start_forkserver(variants: Sequence[str] | str | None, warm: bool = True) -> None:
    """Start the fork server now (it boots while the caller goes on) with the batch's
    variants in its environment only, for :func:`pipeline.batch.preload.warm` (no warm-up
    when ``warm`` is False). Nothing happens when it is already running."""
    from multiprocessing import forkserver

    from pipeline.batch.preload import NO_WARM, VARIANTS_ENV

    spec = "" if variants is None else (variants if isinstance(variants, str) else ",".join(variants))
    if not warm:
        spec = NO_WARM
    old = os.environ.get(VARIANTS_ENV)
    os.environ[VARIANTS_ENV] = spec
    try:
        forkserver.ensure_running()
    finally:
        if old is None:
            os.environ.pop(VARIANTS_ENV, None)
        else:
            os.environ[VARIANTS_ENV] = old


def _batch_setting(name: str):
    batch = sys.modules.get("pipeline.batch.runner")
    return BATCH_DEFAULTS[name] if batch is None else getattr(batch, name)


def start_server_early(argv: Sequence[str]) -> bool:
    """For the command line: start the fork server of an ``insgps batch ...`` command line
    (``argv`` without the program name) before the command-line parser is even imported,
    so that the server's boot (an interpreter, numpy, numba, the warm-up: about 0.4 s on one
    CPU) also overlaps the parser's import and the command's set-up (about 0.05 s).

    Only the ``local`` engine's fork server, and only what the command line states plainly:
    ``batch`` first, no ``--help``, an ``--engine`` of ``local`` (or none); the variants of
    ``--variants X`` / ``--variants=X`` are warmed. Whatever the parser then decides, the
    batch stays correct: :func:`pipeline.batch.runner.run_batch` uses the running server (a warm-up
    of other variants only means a worker loads the rest itself), and a command that fails
    before using it leaves it to end with this process (its ``alive`` pipe, and the
    parent-death signal of :mod:`pipeline.batch.preload`). Returns True when a server was
    started."""
    args = list(argv)
    if not args or args[0] != "batch" or _batch_setting("IN_PROCESS_SINGLE"):
        return False
    variants = None
    for k, a in enumerate(args[1:], 1):
        if a in ("--help", "-h") or a == "--":
            return False
        if a == "--engine" or a.startswith("--engine="):
            value = a.partition("=")[2] if "=" in a else (args[k + 1] if k + 1 < len(args) else "")
            if value != "local":
                return False
        if a == "--variants" or a.startswith("--variants="):
            variants = a.partition("=")[2] if "=" in a else (args[k + 1] if k + 1 < len(args) else None)
    try:
        if mp_context(_batch_setting("START_METHOD")).get_start_method() != "forkserver":
            return False
        start_forkserver(variants, warm=_batch_setting("WARM"))
    except Exception:  # noqa: BLE001 - an optimization only: run_batch starts it (and reports)
        return False
    return True
