"""Throughput of ``insgps batch``: 8 one-hour recordings, ``--jobs 1`` against ``--jobs 2``,
and where the wall time goes in each.

Builds one hour of 64 Hz data (``simulate long-drive --duration 3600`` -> ``ingest``) and
copies it under 8 names (the work per file is the same as 8 different drives). Every run is
a fresh ``insgps batch`` subprocess into an empty output directory, so each pays its own
start-up (interpreter, imports, numba cache load, pool start) as a user does. The
configurations run interleaved (one of each, then again, in the reverse order every other
repeat), so that a change of machine load hits them alike; figures are medians over
``--repeats`` runs.

Configurations
--------------
``jobs1``        ``insgps batch --jobs 1``: a pool of one worker.
``jobs2``        ``insgps batch --jobs 2``: two workers. Workers are forked from a fork
                 server that has imported the processing modules and processed a short
                 synthetic recording, so the numba kernels are loaded before the fork.
``jobs1-inproc`` ``--jobs 1`` in the batch process itself, no worker (``--compare``).
``jobs2-spawn``  the same pool with the ``spawn`` start method (each worker a new
                 interpreter importing everything itself), for comparison (``--compare``).
``jobs2-cold``   the same pool without the warm-up: each worker loads numba's cache on its
                 first file (``--compare``).
``dask2``        ``--engine dask --jobs 2`` (LocalCluster), with ``--dask``.

Breakdown (from the per-file ``worker``, ``started`` and ``seconds`` of ``--json``):
start-up = launch to the first file's start; first file = median over workers of each
worker's first file (it pays the numba cache load); other files = median of the rest, with
the read / run / write medians of :func:`pipeline.processing.process.process_recording`; busiest worker
= the largest sum of file times of one worker; tail = last file's end to process exit. The
machine's CPU time during each run (``/proc/stat`` before and after, all CPUs, the median
per configuration: user, system, idle, I/O wait, stolen by the host; see
:func:`machine.cpu_times`) says whether two workers did more work than one, how long a CPU
sat idle (the fork server's boot runs on one CPU) and what the host took. The
best (smallest) wall of each configuration is printed too: on a machine shared with other
work it is the run least disturbed.

The machine's own limit (each repeat, unless ``--no-ceiling``): one file's processing as a
batch worker does it (:func:`pipeline.batch.runner.process_one`), in a process that has already
loaded everything, timed alone, beside a second process doing the same (what each of two
workers sees), and beside a neighbour that only keeps the other CPU busy (an interpreter
loop touching no memory). On a virtual machine whose two CPUs share a physical core, or a
host that takes time from a guest whose CPUs are both busy, a file is slower beside any
busy CPU; that slowdown bounds what two workers can reach whatever the batch does:
2 x alone / paired with no start-up at all, and (S + files x alone) / (S + files / 2 x
paired) with ``--jobs 1``'s start-up S paid once by either. The batch's speed-up is
printed as a fraction of the latter. Where each case's file time went is printed beside:
the process's CPU time, the main thread's wait for a CPU (runnable, another task on it),
and the CPU time the host took from the machine meanwhile (``steal``): a file beside a
second worker that takes the same CPU time as alone, waits no longer for a CPU and is
slower by about what the host took, was slowed by the host, not by the other worker.

Target (performance issue): jobs 2 >= 1.7x jobs 1 on a 2-core machine.

Run: ``uv run python benchmarks/bench_batch.py [--files 8] [--duration 3600] [--repeats 3]
[--compare] [--dask] [--variants LIST] [--prefault] [--no-ceiling] [--json]`` (``--prefault``: see
``perf.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_process import build_input  # noqa: E402
from machine import CPU_FIELDS, cpu_times, describe, fresh_memory_ms_per_mb, prefault  # noqa: E402

# the console script's entry (pipeline.cli.app.run: main, then os._exit), as `insgps batch` runs
CLI = "from pipeline.cli.app import run; run()"
SPAWN = "import pipeline.batch.runner as b; b.START_METHOD = 'spawn'; from pipeline.cli.app import run; run()"
INPROC = "import pipeline.batch.runner as b; b.IN_PROCESS_SINGLE = True; from pipeline.cli.app import run; run()"
COLD = "import pipeline.batch.runner as b; b.WARM = False; from pipeline.cli.app import run; run()"
CONFIGS = {
    "jobs1": (CLI, ["--jobs", "1"]),
    "jobs2": (CLI, ["--jobs", "2"]),
    "jobs2-spawn": (SPAWN, ["--jobs", "2"]),
    "jobs2-cold": (COLD, ["--jobs", "2"]),
    "jobs1-inproc": (INPROC, ["--jobs", "1"]),
    "dask2": (CLI, ["--jobs", "2", "--engine", "dask"]),
}
TARGET = 1.7


# ------------------------------------------------------------------ the machine's own limit
#: files each looping process of the ceiling measurement times (after one untimed file)
CEILING_FILES = 3
#: a neighbour that keeps the other CPU busy without touching memory (the interpreter's loop)
SPIN = "import time, sys\nend = time.monotonic() + float(sys.argv[1])\nwhile time.monotonic() < end:\n    sum(range(1000))\n"


def loop_child(argv: list[str]) -> int:
    """``--child loop INPUT OUTDIR VARIANTS N READY GO``: process INPUT once untimed (imports,
    numba's cache), create READY, wait for GO to exist, then process it N more times as a
    batch worker does (:func:`pipeline.batch.runner.process_one`, ``force``: never skipped; each
    into a new output, kept until the end, as in a batch) and print, for each, its
    seconds and where they went (:func:`_where_time_goes`) as JSON. The process takes the
    workers' settings (pipeline.runtime: threads, allocator, numba; outputs' pages dropped once on disk)."""
    inp, outdir, variants, n, ready, go = argv[0], Path(argv[1]), argv[2], int(argv[3]), argv[4], argv[5]
    from pipeline import runtime

    runtime.apply()  # as pipeline.batch.runner._worker_main (and the fork server it is forked from)
    from pipeline.mcap.atomic import drop_written
    from pipeline.batch.runner import process_one

    drop_written()  # as pipeline.batch.runner._worker_main: outputs leave the page cache once on disk
    outdir.mkdir(parents=True, exist_ok=True)
    v = variants or None
    first = process_one(inp, str(outdir / "loop0.nav.mcap"), variants=v, force=True)
    if first["status"] != "processed":
        raise SystemExit(f"loop child: {first['reason']}")
    Path(ready).touch()
    while not os.path.exists(go):
        time.sleep(0.002)
    rows = []
    for k in range(1, n + 1):  # a new output each time, kept, as in a batch
        a = _where_time_goes()
        secs = process_one(inp, str(outdir / f"loop{k}.nav.mcap"), variants=v, force=True)["seconds"]
        b = _where_time_goes()
        rows.append({"wall_s": secs, **{key: b[key] - a[key] for key in a}})
    print(json.dumps(rows))
    return 0


def _where_time_goes() -> dict[str, float]:
    """Counters to subtract around one file (Linux; NaN elsewhere): this process's CPU time,
    all its threads, ended ones included (getrusage(2)); the main thread's time spent
    runnable but waiting for a CPU (``/proc/thread-self/schedstat``, second field, ns:
    sched_stats in the kernel's scheduler documentation); and the machine-wide time the
    hypervisor took from this guest's CPUs (``steal`` of ``/proc/stat``, all CPUs, clock
    ticks)."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_SELF)
    out = {"cpu_s": ru.ru_utime + ru.ru_stime, "runqueue_s": float("nan"), "steal_s": float("nan")}
    try:
        with open("/proc/thread-self/schedstat") as f:
            out["runqueue_s"] = int(f.read().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        pass
    c = cpu_times()
    if c is not None:
        out["steal_s"] = c["steal"]
    return out


def run_ceiling(rec: Path, tmp: Path, variants: str) -> dict:
    """One file's processing time (``process_one``, the batch worker's call, in a process
    that has loaded everything) alone, beside the same work in a second process (``pair``:
    what each of two batch workers sees), and beside a neighbour that only keeps the other
    CPU busy (``spin``: an interpreter loop, no memory traffic). Both processes of a pair
    start their timed files together. The median seconds per file of each."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    me = str(Path(__file__).resolve())

    def loops(k: int, spin: bool) -> list[list[dict]]:
        d = tmp / "ceiling"
        if d.exists():
            shutil.rmtree(d)
        d.mkdir()
        go = d / "go"
        procs = [subprocess.Popen([sys.executable, me, "--child", "loop", str(rec), str(d / f"out{i}"), variants,
                                   str(CEILING_FILES), str(d / f"ready{i}"), str(go)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
                 for i in range(k)]
        while not all((d / f"ready{i}").exists() for i in range(k)):
            if any(p.poll() not in (None, 0) for p in procs):
                break
            time.sleep(0.005)
        neighbour = None
        if spin:
            neighbour = subprocess.Popen([sys.executable, "-c", SPIN, "600"])
        go.touch()
        outs = [p.communicate() for p in procs]
        if neighbour is not None:
            neighbour.kill()
            neighbour.wait()
        for p, (_, err) in zip(procs, outs):
            if p.returncode != 0:
                raise SystemExit(f"ceiling child failed: {err.strip()[-800:]}")
        return [json.loads(o) for o, _ in outs]

    med = statistics.median
    solo = loops(1, spin=False)[0]
    pair = [r for p in loops(2, spin=False) for r in p]
    spin = loops(1, spin=True)[0]
    out = {}
    for name, rows in (("solo", solo), ("pair", pair), ("spin", spin)):
        out[f"{name}_file_s"] = med([r["wall_s"] for r in rows])
        for key in ("cpu_s", "runqueue_s", "steal_s"):
            out[f"{name}_{key}"] = med([r[key] for r in rows])
    return out


def ceiling_figures(m: dict, files: int) -> dict:
    """From the medians: how much slower a file is beside a second worker (``pair`` /
    ``solo``) or beside a busy CPU (``spin`` / ``solo``); the jobs-2 speed-up two
    workers could reach at that slowdown with no start-up at all (2 x solo / pair); and the
    speed-up of a batch of ``files`` files with ``--jobs 1``'s measured start-up S paid once
    by either: (S + files x solo) / (S + files / 2 x pair)."""
    s, p, sp = m["ceiling"]["solo_file_s"], m["ceiling"]["pair_file_s"], m["ceiling"]["spin_file_s"]
    start = m["jobs1"]["startup_s"]
    return {"pair_slowdown": p / s, "spin_slowdown": sp / s, "ceiling_no_startup": 2.0 * s / p,
            "ceiling_with_startup": (start + files * s) / (start + (files / 2) * p)}


def run_one(code: str, opts: list[str], indir: Path, outdir: Path, variants: str) -> dict:
    if outdir.exists():
        shutil.rmtree(outdir)
    vopt = ["--variants", variants] if variants else []
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    launch = time.time()
    c0 = cpu_times()
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", code, "batch", str(indir), *opts, "-o", str(outdir),
                        *vopt, "--json"], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t
    c1 = cpu_times()
    end = launch + wall
    if p.returncode != 0:
        raise SystemExit(f"batch failed ({' '.join(opts)}): {p.stderr.strip()[-800:]}")
    items = json.loads(p.stdout)["items"]
    by_worker: dict[int, list[dict]] = {}
    for it in sorted(items, key=lambda it: it["started"]):
        by_worker.setdefault(it["worker"], []).append(it)
    firsts = [w[0] for w in by_worker.values()]
    rest = [it for w in by_worker.values() for it in w[1:]]
    med = lambda xs: statistics.median(xs) if xs else float("nan")  # noqa: E731
    phase = lambda k: med([it["summary"]["timing"][k] for it in rest])  # noqa: E731
    return {
        "wall_s": wall,
        "startup_s": min(it["started"] for it in items) - launch,
        "first_file_s": med([it["seconds"] for it in firsts]),
        "file_s": med([it["seconds"] for it in rest]),
        "read_s": phase("read_s"), "run_s": phase("run_s"), "write_s": phase("write_s"),
        "busiest_worker_s": max(sum(it["seconds"] for it in w) for w in by_worker.values()),
        "tail_s": end - max(it["started"] + it["seconds"] for it in items),
        "workers": len(by_worker),
        **{f"cpu_{k}_s": (c1[k] - c0[k]) if c0 and c1 else float("nan") for k in CPU_FIELDS},
    }


ROWS = (("wall_s", "wall"), ("startup_s", "start-up to first file"), ("first_file_s", "first file per worker"),
        ("file_s", "other files, each"), ("read_s", "  read"), ("run_s", "  run"), ("write_s", "  write"),
        ("busiest_worker_s", "busiest worker, files"), ("tail_s", "tail (last file to exit)"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=8)
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--variants", default="", help="variant list for --variants (default: the default set)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--compare", action="store_true", help="also the spawn start method")
    ap.add_argument("--dask", action="store_true", help="also the dask engine (LocalCluster, 2 workers)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--prefault", action="store_true",
                    help="touch 3/4 of the free memory once first (a machine booted minutes ago: see machine.py)")
    ap.add_argument("--no-ceiling", action="store_true",
                    help="skip the measurement of the machine's own limit (one file alone, beside a "
                         "second worker, beside a busy CPU)")
    ap.add_argument("--child", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        if args.child[0] != "loop":
            raise SystemExit(f"unknown child {args.child[0]}")
        return loop_child(args.child[1:])
    if args.prefault:
        prefault()
    fresh = fresh_memory_ms_per_mb()
    names = ["jobs1", "jobs2"] + (["jobs1-inproc", "jobs2-cold", "jobs2-spawn"] if args.compare else []) + (["dask2"] if args.dask else [])
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        tmp = Path(tmp)
        rec = build_input(tmp / "build", args.duration)
        indir = tmp / "in"
        indir.mkdir()
        for k in range(args.files):
            shutil.copyfile(rec, indir / f"drive{k:02d}.mcap")
        # fill the numba cache once so that no configuration pays compilation
        run_one(CLI, ["--jobs", "1"], indir, tmp / "warm", args.variants)
        res = {"files": args.files, "duration_s": args.duration, "variants": args.variants or "default",
               "cpus": os.cpu_count(), "repeats": args.repeats, "load_avg_start": os.getloadavg(),
               "fresh_memory_ms_per_mb": fresh, "runs": {n: [] for n in names}}
        for rep in range(args.repeats):
            # ABBA order: a drift of the machine's speed within a repeat does not favour the
            # configuration that runs first
            for n in (names if rep % 2 == 0 else names[::-1]):
                code, opts = CONFIGS[n]
                res["runs"][n].append(run_one(code, opts, indir, tmp / f"out-{n}", args.variants))
            if not args.no_ceiling:
                res["runs"].setdefault("ceiling", []).append(run_ceiling(indir / "drive00.mcap", tmp, args.variants))
        res["load_avg_end"] = os.getloadavg()
    res["median"] = {n: {k: statistics.median(r[k] for r in runs) for k in runs[0]} for n, runs in res["runs"].items()}
    m = res["median"]
    if "ceiling" in m:
        res["ceiling"] = ceiling_figures(m, args.files)
    res["speedup_jobs2_vs_jobs1"] = m["jobs1"]["wall_s"] / m["jobs2"]["wall_s"]
    res["speedup_best_jobs2_vs_jobs1"] = (min(r["wall_s"] for r in res["runs"]["jobs1"])
                                          / min(r["wall_s"] for r in res["runs"]["jobs2"]))
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"insgps batch: {args.files} files x {args.duration:.0f} s at 64 Hz, variants {res['variants']}, "
          f"{res['cpus']} CPUs, medians of {args.repeats} interleaved runs (load average "
          f"{res['load_avg_start'][0]:.1f} -> {res['load_avg_end'][0]:.1f})")
    print(describe(fresh))
    W = 16
    print(f"{'[s]':<26}" + "".join(f"{n:>{W}}" for n in names))
    for key, label in ROWS:
        print(f"{label:<26}" + "".join(f"{m[n][key]:>{W}.2f}" for n in names))
    if all(m[n]["cpu_user_s"] == m[n]["cpu_user_s"] for n in names):  # (NaN without /proc/stat)
        print(f"machine-wide CPU time during the run, all {res['cpus']} CPUs (/proc/stat), CPU-s:")
        for k in CPU_FIELDS:
            print(f"{'  ' + k:<26}" + "".join(f"{m[n][f'cpu_{k}_s']:>{W}.2f}" for n in names))
        print(f"{'  = CPUs x wall':<26}" + "".join(f"{m[n]['wall_s'] * res['cpus']:>{W}.2f}" for n in names))
    best = {n: min(r["wall_s"] for r in res["runs"][n]) for n in names}
    print(f"{'best wall':<26}" + "".join(f"{best[n]:>{W}.2f}" for n in names))
    for n in names:
        print(f"walls {n:<20}" + " ".join(f"{r['wall_s']:.2f}" for r in res["runs"][n]))
    for n in names:
        if n.startswith("jobs2"):
            line = f"speed-up {n} vs jobs1: {m['jobs1']['wall_s'] / m[n]['wall_s']:.2f}x"
            if "jobs1-inproc" in m:
                line += f", vs jobs1-inproc: {m['jobs1-inproc']['wall_s'] / m[n]['wall_s']:.2f}x"
            print(line)
    print(f"best of {args.repeats} (least disturbed by other load): jobs1 {best['jobs1']:.2f} s, jobs2 "
          f"{best['jobs2']:.2f} s: {best['jobs1'] / best['jobs2']:.2f}x")
    if "ceiling" in res:
        c, mc = res["ceiling"], m["ceiling"]
        print(f"the machine's limit (one file in a process that has loaded everything, {CEILING_FILES} files "
              f"per run, medians):")
        print(f"  alone {mc['solo_file_s']:.3f} s; beside a second worker {mc['pair_file_s']:.3f} s "
              f"({c['pair_slowdown']:.2f}x); beside a busy CPU {mc['spin_file_s']:.3f} s ({c['spin_slowdown']:.2f}x)")
        print("  where a file's time went (medians per file; what the host took is machine-wide, both CPUs):")
        for name, label in (("solo", "alone"), ("pair", "beside a second worker"), ("spin", "beside a busy CPU")):
            print(f"    {label:<24} wall {mc[f'{name}_file_s']:.3f} s, on a CPU {mc[f'{name}_cpu_s']:.3f} CPU-s, "
                  f"main thread waiting for a CPU {mc[f'{name}_runqueue_s']:.3f} s, "
                  f"taken by the host {mc[f'{name}_steal_s']:.3f} CPU-s")
        print(f"  jobs2 vs jobs1 at that slowdown: {c['ceiling_no_startup']:.2f}x with no start-up, "
              f"{c['ceiling_with_startup']:.2f}x with jobs1's start-up ({m['jobs1']['startup_s']:.2f} s) paid once; "
              f"the batch reached {res['speedup_jobs2_vs_jobs1'] / c['ceiling_with_startup']:.0%} of the latter")
    ok = "met" if res["speedup_jobs2_vs_jobs1"] >= TARGET else "NOT MET"
    print(f"jobs1 {m['jobs1']['wall_s']:.2f} s, jobs2 {m['jobs2']['wall_s']:.2f} s: "
          f"{res['speedup_jobs2_vs_jobs1']:.2f}x (target >= {TARGET}x) {ok}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
