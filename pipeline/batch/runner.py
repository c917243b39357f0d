"""Many recordings at once: ``insgps batch DIR_OR_GLOB --jobs N``.

Every recording found (a directory's ``*.mcap`` files, or a glob pattern) is processed by
:func:`pipeline.processing.process.process_recording` in its own worker process. Outputs are named
``<stem>.nav.mcap`` (beside the input, or in ``outdir``); files already ending in
``.nav.mcap`` are outputs and are never taken as inputs.

Isolation: one file that fails (corrupt, truncated, no IMU channel, ...) comes back as a
failed item carrying its reason; the other files finish. Skip: an output whose provenance
metadata records the same input SHA-256, the same configuration and the same variants is up
to date and is not recomputed (see :func:`pipeline.processing.process.up_to_date`).

Engines
-------
``local``
    ``jobs`` worker processes forked from a ``forkserver`` (``spawn`` where the platform has
    no fork server): the server is a fresh interpreter that imports the processing modules
    and processes a short synthetic recording once (:mod:`pipeline.batch.preload`), so a
    worker starts in milliseconds with numba's kernels loaded (the cache is loaded once per
    batch, not once per worker), and neither the caller's threads (a progress display, a
    notebook) nor its state are forked. The server boots with Python's garbage collector
    off and freezes what it built before forking; each worker turns the collector back on
    (:mod:`pipeline.runtime.gcpolicy`), and drops its outputs' pages from the page cache once they
    are on disk (:func:`pipeline.mcap.atomic.drop_written`; ``INSGPS_DROP_WRITTEN=0`` keeps
    them). The server is started first and boots while this process validates the
    arguments. Each worker takes one file at a time. ``jobs=1`` is a pool of one worker,
    so that one file costs the same start-up (paid once per worker, not per file) and has
    the same isolation whatever ``jobs`` is (:data:`IN_PROCESS_SINGLE` runs it in the
    calling process instead).

    Faults: a worker that dies (SIGKILL, out of memory) costs its file only: the file is
    reported failed ("worker died (signal 9, SIGKILL)"), the temporary file it left is
    removed, a new worker takes its place. The workers die with the batch process, even when
    it is SIGKILLed (parent-death signal, see :func:`_watch_parent`). SIGTERM or SIGHUP of
    the batch process stops the workers (SIGTERM: they unwind and remove their temporary
    files; SIGKILL after :data:`STOP_GRACE_S`), then the process ends by the same signal;
    Ctrl-C stops them the same way before ``KeyboardInterrupt`` goes on. Outputs are
    written through :mod:`pipeline.mcap.atomic`: a final name only ever holds a complete output,
    and the next run removes temporary files of dead writers.
``dask``
    ``dask.distributed`` (the optional extra ``insgps[cluster]``): connect to ``scheduler``
    (e.g. ``tcp://10.0.0.5:8786``) or, without one, start a ``LocalCluster`` with ``jobs``
    worker processes. Inputs and outputs must be on a filesystem every worker sees under the
    same paths. Workers return the small summary dictionaries of :func:`process_one`, never
    arrays or dataframes.

Pointing it at a real cluster::

    # on the scheduler host (in the project's environment: uv sync --extra cluster)
    dask scheduler                                  # listens on tcp://HOST:8786
    # on every worker node, same environment, recordings on a shared filesystem
    dask worker tcp://HOST:8786 --nworkers 4 --nthreads 1
    # anywhere that sees the same paths
    insgps batch /shared/drives --engine dask --scheduler tcp://HOST:8786 -o /shared/out

One thread per worker process: the numerical kernels are single-threaded numba code, so
processes, not threads, give the parallelism. Each worker compiles (or loads from numba's
cache, ``NUMBA_CACHE_DIR`` if the package directory is read-only) on its first file. The
workers of a ``LocalCluster`` started here are tuned as the local engine's
(:mod:`pipeline.runtime`); a cluster's own workers are not (they may run other code), so they
load kernels with numba as shipped and without the cache lock of
:mod:`pipeline.runtime.numba_cache_lock`: fill the cache once (one ``insgps process``) before a
cold cluster's first batch.

Library code does not print: progress is reported through the ``on_item`` callback.
"""

from __future__ import annotations

import contextlib
import glob
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

from pipeline.batch import server as batch_server
from pipeline.batch.server import start_server_early  # noqa: F401  (the command line's early start)
from pipeline.errors import ConfigError, InsgpsError

OUTPUT_SUFFIX = ".nav.mcap"
ENGINES = ("local", "dask")


@dataclass
class BatchItem:
    """Outcome for one recording.

    status : 'processed', 'skipped' (output up to date) or 'failed'.
    reason : why it failed or was skipped (None when processed).
    seconds : wall time spent on this file in its worker, s.
    summary : :meth:`pipeline.processing.results.ProcessResult.to_dict` of a processed file.
    worker : process id of the worker that handled it (0 if none did, e.g. it died first).
    started : when the worker started on it, s since the epoch (``time.time()``; 0 if none).
    cpu_s : processor time (user + system) of the worker on this file, s.
    """

    input: str
    output: str
    status: str
    reason: str | None = None
    seconds: float = 0.0
    summary: dict | None = None
    worker: int = 0
    started: float = 0.0
    cpu_s: float = 0.0


@dataclass
class BatchResult:
    """All items, in input order, and the totals."""

    items: list[BatchItem] = field(default_factory=list)
    engine: str = "local"
    jobs: int = 1
    wall_s: float = 0.0

    @property
    def n_failed(self) -> int:
        return sum(it.status == "failed" for it in self.items)

    @property
    def n_processed(self) -> int:
        return sum(it.status == "processed" for it in self.items)

    @property
    def n_skipped(self) -> int:
        return sum(it.status == "skipped" for it in self.items)

    def to_dict(self) -> dict:
        return {
            "engine": self.engine,
            "jobs": self.jobs,
            "wall_s": self.wall_s,
            "processed": self.n_processed,
            "skipped": self.n_skipped,
            "failed": self.n_failed,
            "items": [asdict(it) for it in self.items],
        }


def is_output_name(path: str | Path) -> bool:
    """True for files this project wrote as processing outputs (``*.nav.mcap``)."""
    return str(path).endswith(OUTPUT_SUFFIX)


def output_name(input_path: str | Path, outdir: str | Path | None = None) -> Path:
    """``<stem>.nav.mcap`` beside the input, or inside ``outdir``."""
    p = Path(input_path)
    name = p.name[: -len(".mcap")] if p.name.endswith(".mcap") else p.stem
    return (Path(outdir) if outdir is not None else p.parent) / (name + OUTPUT_SUFFIX)


def discover_inputs(spec: str | Path) -> list[Path]:
    """Recordings named by a directory (its ``*.mcap`` files, not recursive) or a glob
    pattern (``**`` allowed), sorted, outputs (``*.nav.mcap``) excluded.

    Raises
    ------
    ConfigError
        if nothing matches.
    """
    p = Path(spec)
    if p.is_dir():
        found = sorted(p.glob("*.mcap"))
    elif p.is_file():
        found = [p]
    else:
        found = sorted(Path(s) for s in glob.glob(str(spec), recursive=True))
    found = [f for f in found if f.is_file() and not is_output_name(f)]
    if not found:
        raise ConfigError("no recordings (*.mcap, excluding *.nav.mcap) found", path=str(spec))
    return found


def process_one(
    input_path: str,
    output_path: str,
    config_path: str | None = None,
    variants: Sequence[str] | str | None = None,
    force: bool = False,
    rrd: bool = False,
) -> dict:
    """Process one recording in a worker; never raises. With ``rrd`` the Rerun recording is
    written beside the output (``<output stem>.rrd``).

    Returns the :class:`BatchItem` fields as a dict (small, picklable): status 'skipped'
    when the output is up to date, 'processed' with the run summary, or 'failed' with a
    one-line reason (the :class:`~pipeline.errors.InsgpsError` message, or the exception
    type and text for anything unexpected).
    """
    from pipeline.processing import process

    t0 = time.perf_counter()
    c0 = os.times()
    item = {"input": str(input_path), "output": str(output_path), "status": "failed",
            "reason": None, "seconds": 0.0, "summary": None, "worker": os.getpid(),
            "started": time.time(), "cpu_s": 0.0}
    try:
        if not force:
            ok, why = process.up_to_date(input_path, output_path, config_path=config_path,
                                         variants=variants)
            if ok:
                item.update(status="skipped", reason=why)
                return item
        from pipeline.mcap import atomic

        # the Rerun recording reads the output back: its pages stay cached until then (and
        # are dropped after, where the worker drops what it writes)
        dropping = atomic.drop_written(False) if rrd else False
        try:
            # one thread per job: the files are the batch's unit of parallelism (--jobs cores)
            res = process.process_recording(input_path, output_path, config_path=config_path,
                                            variants=variants, workers=1)
        finally:
            if dropping:
                atomic.drop_written(True)
        if rrd:
            from pipeline.view.rerun_view import write_rrd

            write_rrd(output_path, Path(output_path).with_suffix(".rrd"))
            if dropping:
                atomic.drop_cached(output_path)
        item.update(status="processed", summary=res.to_dict())
    except InsgpsError as e:
        item["reason"] = e.one_line()
    except Exception as e:  # noqa: BLE001 - isolation: one bad file must not stop the batch
        item["reason"] = f"{Path(input_path).name}: {type(e).__name__}: {e}"
    finally:
        item["seconds"] = time.perf_counter() - t0
        c1 = os.times()
        item["cpu_s"] = (c1.user - c0.user) + (c1.system - c0.system)
    return item


def _check_outputs_unique(pairs: list[tuple[Path, Path]], config_path=None, rrd: bool = False) -> None:
    seen: dict[Path, Path] = {}
    for i, o in pairs:
        key = o.resolve()
        if key in seen:
            raise ConfigError(f"two inputs map to the same output {o} ({seen[key]} and {i})",
                              path=str(i))
        seen[key] = i
    from pipeline.paths import check_outputs

    ins = {f"input {i}": i for i, _ in pairs}
    if config_path is not None:
        ins["--config"] = Path(config_path)
    outs = {}
    for i, o in pairs:
        outs[f"the output of {i}"] = o
        if rrd:
            outs[f"the .rrd of {i}"] = o.with_suffix(".rrd")
    check_outputs(ins, outs)


def run_batch(
    spec: str | Path | Iterable[str | Path],
    *,
    jobs: int = 1,
    outdir: str | Path | None = None,
    variants: Sequence[str] | str | None = None,
    config_path: str | Path | None = None,
    engine: str = "local",
    scheduler: str | None = None,
    force: bool = False,
    rrd: bool = False,
    on_item: Callable[[BatchItem], None] | None = None,
    on_start: Callable[[int], None] | None = None,
    start_method: str | None = None,
) -> BatchResult:
    """Process every recording of ``spec`` in parallel.

    Parameters
    ----------
    spec : directory, glob pattern, or an explicit list of input paths.
    jobs : number of worker processes (local pool size, or LocalCluster workers).
    outdir : where outputs go (default: beside each input).
    variants, config_path : passed to :func:`pipeline.processing.process.process_recording`; the
        config is validated once here so a bad config fails fast instead of N times.
    engine : 'local' or 'dask'.  scheduler : dask scheduler address (dask engine only).
    force : reprocess even when the output is up to date.
    on_item : called in the parent with each finished :class:`BatchItem` (progress).
    on_start : called once with the number of files, before the first file starts (a
        thread it starts is not inherited by the workers: they are forked from the fork
        server or spawned, never forked from this process).
    start_method : multiprocessing start method of the local pool (default ``forkserver``
        where available, else ``spawn``).

    Returns
    -------
    BatchResult with items in input order. Never raises for a failing file; raises
    :class:`ConfigError` for a bad spec, engine, config or variant list.
    """
    if engine not in ENGINES:
        raise ConfigError(f"unknown engine {engine!r} (choose from {', '.join(ENGINES)})")
    if scheduler is not None and engine != "dask":
        raise ConfigError("--scheduler needs --engine dask")
    if jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {jobs}")
    if isinstance(spec, (str, Path)):
        inputs = discover_inputs(spec)
    else:
        inputs = [Path(s) for s in spec]
    t0 = time.perf_counter()
    with _terminate_on_signals():
        ctx = None
        if engine == "local" and not (IN_PROCESS_SINGLE and min(jobs, len(inputs)) == 1):
            ctx = _mp_context(start_method)
            if ctx.get_start_method() == "forkserver":
                # the server boots (interpreter start, imports) while this process
                # validates the arguments; the workers are forked from it afterwards
                _start_forkserver(variants)
        results = _run(inputs, ctx, jobs=jobs, outdir=outdir, variants=variants,
                       config_path=config_path, engine=engine, scheduler=scheduler,
                       force=force, rrd=rrd, on_item=on_item, on_start=on_start)
    items = [BatchItem(**results[k]) for k in range(len(inputs))]
    return BatchResult(items=items, engine=engine, jobs=jobs, wall_s=time.perf_counter() - t0)


def _run(inputs: list[Path], ctx, *, jobs, outdir, variants, config_path, engine,
         scheduler, force, rrd, on_item, on_start) -> dict[int, dict]:
    from pipeline.processing import config

    # validate once, in the parent: fail fast with one clear message
    config.resolve_variants(variants)  # raises on an unknown name
    if config_path is not None:
        config.load_config(config_path)
    pairs = [(i, output_name(i, outdir)) for i in inputs]
    _check_outputs_unique(pairs, config_path, rrd)
    if outdir is not None:
        Path(outdir).mkdir(parents=True, exist_ok=True)
    # the variants as asked for, not as resolved: resolving adds ``ins_only`` as the heading
    # reference, which process_recording writes at the reference rate only when it added it
    spec = variants if variants is None or isinstance(variants, str) else list(variants)
    args = [(str(i), str(o), None if config_path is None else str(config_path),
             spec, force, rrd) for i, o in pairs]
    results: dict[int, dict] = {}

    def _done(k: int, d: dict) -> None:
        results[k] = d
        if on_item is not None:
            on_item(BatchItem(**d))

    if on_start is not None:
        # (while the fork server boots; threads it starts, e.g. a progress display, are not
        # inherited: workers are forked from the server, or spawned)
        on_start(len(args))
    if ctx is not None:
        pool = _Pool(ctx, min(jobs, len(args)))
        try:
            pool.run(args, _done)
        finally:
            pool.close(args)
        return results
    if engine == "local":
        for k, a in enumerate(args):  # IN_PROCESS_SINGLE: this process, no pool
            _done(k, process_one(*a))
    else:
        _run_dask(args, jobs, scheduler, _done)
    return results


def _failed(a: tuple, reason: str) -> dict:
    return {"input": a[0], "output": a[1], "status": "failed", "reason": reason,
            "seconds": 0.0, "summary": None, "worker": 0, "started": 0.0, "cpu_s": 0.0}


# ------------------------------------------------------------------------- local pool
#: modules the fork server imports once (:data:`pipeline.batch.server.PRELOAD`)
PRELOAD = batch_server.PRELOAD
#: start method of the local pool; None: ``forkserver`` where available, else ``spawn``
START_METHOD: str | None = None
#: with one worker (``jobs=1`` or one file), process in the calling process instead of a
#: worker (no fork server to start, but a killed or crashing file ends the whole batch)
IN_PROCESS_SINGLE = False
#: the fork server processes a short synthetic recording before forking workers
#: (:func:`pipeline.batch.preload.warm`)
WARM = True
#: seconds the workers get to stop after SIGTERM (then SIGKILL)
STOP_GRACE_S = 5.0
#: how often a worker checks that the batch process is still alive, s
WATCH_PERIOD_S = 0.25


class _Terminated(BaseException):
    """SIGTERM/SIGHUP in the batch process (not an Exception: nothing may swallow it)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _mp_context(start_method: str | None = None):
    """:func:`pipeline.batch.server.mp_context` with :data:`START_METHOD` as the default."""
    return batch_server.mp_context(start_method or START_METHOD)


def _start_forkserver(variants: Sequence[str] | str | None) -> None:
    """:func:`pipeline.batch.server.start_forkserver`, warmed unless :data:`WARM` is off."""
    batch_server.start_forkserver(variants, warm=WARM)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def _watch_parent(parent_pid: int) -> None:
    """Make this worker die with the batch process: the kernel's parent-death signal
    (:func:`pipeline.batch.preload.die_with_parent`, Linux; the parent is the fork server,
    which has the same signal set on the batch process) and, everywhere, a thread that polls
    the batch process every :data:`WATCH_PERIOD_S` and kills this worker when it has gone
    (it needs the interpreter lock: it acts between two compiled calls)."""
    import threading

    from pipeline.batch.preload import die_with_parent

    die_with_parent()

    def watch() -> None:
        while _pid_alive(parent_pid):
            time.sleep(WATCH_PERIOD_S)
        os.kill(os.getpid(), signal.SIGKILL)

    if not _pid_alive(parent_pid):  # gone before the signal was set
        os._exit(1)
    threading.Thread(target=watch, name="insgps-parent-watch", daemon=True).start()


def _on_sigterm_in_worker(signum, frame):
    raise SystemExit(128 + signum)  # unwinds: the atomic writer removes its temporary file


def _worker_main(conn, parent_pid: int) -> None:
    """Worker loop: receive ``(k, args)``, send back ``(k, process_one(*args))``; stop on
    ``None``, on a closed pipe, on SIGTERM (after unwinding) or when the batch process dies.
    Ctrl-C is the batch process's to handle (it stops the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm_in_worker)
    _watch_parent(parent_pid)
    from pipeline import runtime
    from pipeline.mcap.atomic import drop_written
    from pipeline.runtime.gcpolicy import resume

    runtime.apply()  # inherited from the fork server; a spawned worker sets it itself
    resume()  # the fork server paused the garbage collector for its boot (pipeline.runtime.gcpolicy)
    drop_written()  # outputs leave the page cache once on disk (pipeline.mcap.atomic.drop_written)
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        k, a = task
        d = process_one(*a)
        try:
            conn.send((k, d))
        except OSError:
            return


def _death_reason(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "unknown"
        return f"worker died (signal {-exitcode}, {name})"
    return f"worker exited unexpectedly (status {exitcode})"


@contextlib.contextmanager
def _main_file_hidden():
    """Start workers without ``__main__.__file__``. A ``forkserver`` or ``spawn`` child
    runs the parent's main file again before its target (multiprocessing's
    ``init_main_from_path``); for ``insgps`` that is the console script, which imports the
    CLI (typer and every command module: 0.06 s) in each worker, on the way to its first
    file, for nothing: the target, :func:`_worker_main`, is imported by name, and its
    arguments are paths and plain values. (A main run as ``python -m`` has a module name
    instead, which multiprocessing imports by name, or skips for a ``__main__`` module.)"""
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if path is None or getattr(main, "__spec__", None) is not None:
        yield
        return
    del main.__file__
    try:
        yield
    finally:
        main.__file__ = path


class _Worker:
    def __init__(self, ctx) -> None:
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child, os.getpid()), daemon=True,
                                name="insgps-batch-worker")
        with _main_file_hidden():  # the process's start-up data is taken inside start()
            self.proc.start()
        child.close()
        self.task: int | None = None


def _clean_after(a: tuple) -> None:
    """Remove the temporary files a dead worker left for the outputs of ``a``."""
    from pipeline.mcap.atomic import remove_stale_temporaries

    out = Path(a[1])
    for p in (out, out.with_suffix(".rrd")):
        with contextlib.suppress(OSError):
            remove_stale_temporaries(p)


class _Pool:
    """``n`` worker processes, one task at a time each, so that a worker that dies (killed,
    out of memory) costs exactly the file it had: that file is reported failed, a new worker
    takes its place, the others go on (unlike ``ProcessPoolExecutor``, which fails every
    pending task once one worker dies)."""

    def __init__(self, ctx, n: int) -> None:
        self.ctx = ctx
        self.n = n
        self.workers: list[_Worker] = []

    def run(self, args: list[tuple], done: Callable[[int, dict], None]) -> None:
        """Start the workers, each given its first file as soon as it is started (the
        first starts as soon as the fork server is ready, not after the others have been
        forked too), then give each the next file when it reports one done."""
        from multiprocessing.connection import wait

        queue = list(range(len(args)))[::-1]

        def assign(w: _Worker) -> None:
            if queue:
                w.task = queue.pop()
                with contextlib.suppress(OSError):  # died meanwhile: its sentinel reports it
                    w.conn.send((w.task, args[w.task]))

        start_error = "no worker process left"
        for _ in range(self.n):
            self.workers.append(_Worker(self.ctx))
            assign(self.workers[-1])
        while any(w.task is not None for w in self.workers):
            busy = [w for w in self.workers if w.task is not None]
            ready = set(wait([w.conn for w in busy] + [w.proc.sentinel for w in busy]))
            for i, w in enumerate(self.workers):
                if w.task is None:
                    continue
                if w.conn in ready:
                    try:
                        k, d = w.conn.recv()
                    except (EOFError, OSError):
                        pass  # died: the sentinel tells how
                    else:
                        w.task = None
                        done(k, d)
                        assign(w)
                        continue
                if w.proc.sentinel in ready or not w.proc.is_alive():
                    w.proc.join()
                    k, a = w.task, args[w.task]
                    w.task = None
                    w.conn.close()
                    _clean_after(a)
                    done(k, _failed(a, f"{Path(a[0]).name}: {_death_reason(w.proc.exitcode)}"))
                    if queue:  # a new worker takes the dead one's place
                        try:
                            self.workers[i] = _Worker(self.ctx)
                        except Exception as e:  # noqa: BLE001 - the others may go on
                            start_error = f"no worker process could be started: {type(e).__name__}: {e}"
                        else:
                            assign(self.workers[i])
            if queue and not any(w.task is not None for w in self.workers):
                while queue:  # every worker is gone and none can be started
                    k = queue.pop()
                    done(k, _failed(args[k], f"{Path(args[k][0]).name}: {start_error}"))

    def close(self, args: list[tuple] | None = None) -> None:
        """Stop every worker: ``None`` to the idle ones, SIGTERM to busy ones (they unwind
        and remove their temporary files), SIGKILL after :data:`STOP_GRACE_S`; then remove
        temporary files left for the outputs that were in progress."""
        busy = [w.task for w in self.workers if w.task is not None]
        for w in self.workers:
            if not w.proc.is_alive():
                continue
            if w.task is None:
                with contextlib.suppress(OSError):
                    w.conn.send(None)
            else:
                with contextlib.suppress(OSError):
                    w.proc.terminate()
        deadline = time.monotonic() + STOP_GRACE_S
        for w in self.workers:
            w.proc.join(max(0.0, deadline - time.monotonic()))
        for w in self.workers:
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join()
            w.conn.close()
        if args is not None:
            for k in busy:
                _clean_after(args[k])


@contextlib.contextmanager
def _terminate_on_signals():
    """In the main thread: SIGTERM and SIGHUP raise :class:`_Terminated` so that the pool is
    stopped and temporary files removed; then the signal is delivered again with the
    previous handler (the process ends as it would have)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    hit = []

    def handler(signum, frame):
        if not hit:  # a second signal must not interrupt the clean-up of the first
            hit.append(signum)
            raise _Terminated(signum)

    sigs = [s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s is not None]
    old = {s: signal.signal(s, handler) for s in sigs}
    try:
        yield
    except _Terminated as t:
        for s, h in old.items():
            signal.signal(s, h)
        old = {}
        os.kill(os.getpid(), t.signum)
        raise SystemExit(128 + t.signum)  # the previous handler did not end the process
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _process_one_tuned(*args) -> dict:
    """:func:`process_one` in a worker process that ``insgps batch`` started itself (a dask
    ``LocalCluster``'s): the process is tuned first, as the local engine's workers are
    (:func:`pipeline.runtime.apply`; once per process, nothing after the first file)."""
    from pipeline import runtime

    runtime.apply()
    return process_one(*args)


def _run_dask(args: list[tuple], jobs: int, scheduler: str | None,
              done: Callable[[int, dict], None]) -> None:
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ConfigError("--engine dask needs the optional extra: pip install 'insgps[cluster]'") from e

    cluster = None
    try:
        if scheduler is None:
            cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout="20s")
            except OSError as e:
                raise ConfigError(f"cannot connect to dask scheduler {scheduler}: {e}") from e
        try:
            # the workers of a LocalCluster started here are this batch's own processes and are
            # tuned as the local engine's are (pipeline.runtime); a cluster's workers are not
            task = process_one if cluster is None else _process_one_tuned
            futs = [client.submit(task, *a, pure=False, key=f"insgps-process-{k}-{Path(a[0]).name}")
                    for k, a in enumerate(args)]
            index = {f.key: k for k, f in enumerate(futs)}
            for fut in as_completed(futs):
                k = index[fut.key]
                try:
                    d = fut.result()
                except Exception as e:  # noqa: BLE001 - worker lost; report, continue
                    d = _failed(args[k], f"dask worker failed: {type(e).__name__}: {e}")
                done(k, d)
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()
