"""Reliability figures: bad inputs, byte faults, kills, GPS outliers, peak memory.

    uv run python benchmarks/reliability.py [--quick]

Prints, each with met / not met:

* bad inputs tried (the seeded corpus of ``tests/corpus.py`` through ``insgps ingest``,
  plus random mutations of valid streams fed to every parser), how many were handled
  (a result whose report counts the damage, or one clean :class:`InsgpsError` line),
  tracebacks (any other exception) and hangs (> 30 s);
* frames lost per single-byte fault (max over every corpus case and 2000 random faults)
  and silent corruptions (a decoded frame that differs from what was sent, or sits at a
  wrong time);
* ``insgps process`` runs killed with SIGKILL at seeded random points that left a damaged
  file under the final name;
* ``insgps batch --jobs 2`` runs with a worker SIGKILLed, or the batch process SIGKILLed or
  SIGTERMed, at seeded random points: damaged outputs, the killed worker's file reported
  failed with its reason, workers still running after the batch process, reruns differing;
* single 100 m GPS outliers rejected by the gate (%, every variant);
* peak memory (``ru_maxrss`` of the ``insgps process`` subprocess, from ``wait4``) on 1 h
  and 24 h simulated long drives (``--quick``: 1 h only);
* hostile runs of the command line, per class of the reliability issue (outputs naming
  inputs, hangs, unbounded memory, paths, tracebacks; the cases of
  ``tests/test_hostile_inputs.py`` at larger sizes): tried, handled (a one-line error or a
  correct result), hangs (> 120 s), tracebacks, overwritten inputs, temporary files left,
  and the peak memory of any run (``ru_maxrss``, each under a 3 GiB address-space limit).
  ``--hostile`` runs this section only.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from pipeline import runtime  # noqa: E402

runtime.apply()  # tuned as an insgps process is (pipeline.runtime), before numpy and numba

import corpus  # noqa: E402  (the seeded bad-input generator)

HANG_S = 30
SEED = 9
PEAK_MEMORY_TARGET_GB = 0.3  # the performance issue: a 24 h recording under 300 MB


class Hang(Exception):
    pass


@contextlib.contextmanager
def guard(seconds: int = HANG_S):
    def on_alarm(signum, frame):
        raise Hang()

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def verdict(ok: bool) -> str:
    return "met" if ok else "NOT MET"


# ------------------------------------------------------------------------- bad inputs
def corpus_through_ingest(work: Path) -> dict:
    from pipeline.cli.app import main

    stats = dict(tried=0, handled=0, tracebacks=0, hangs=0, unclear=0)
    companion_nmea = b"".join(corpus.nmea_log(60))
    companion_imu = corpus.truth_bytes(corpus.random_truth(np.random.default_rng(1), 64 * 60, false_sync=False))
    for k, case in enumerate(corpus.all_cases(SEED)):
        d = work / f"case{k}"
        files = corpus.write_case(case, d)
        if case.kind == "bp3010":
            files["gps"] = d / "gps.nmea"
            files["gps"].write_bytes(companion_nmea)
        else:
            files["imu"] = d / "imu.bp3010"
            files["imu"].write_bytes(companion_imu)
            (d / "imu.bp3010.json").write_text(__import__("json").dumps(corpus.SIDECAR))
        out = d / "out" / "run.mcap"
        err = io.StringIO()
        stats["tried"] += 1
        try:
            with guard(), contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
                rc = main(["ingest", "--imu", str(files["imu"]), "--gps", str(files["gps"]), "-o", str(out), "--json"])
        except Hang:
            stats["hangs"] += 1
            continue
        except Exception:  # noqa: BLE001  (what we count)
            stats["tracebacks"] += 1
            continue
        lines = [x for x in err.getvalue().splitlines() if x.strip()]
        if rc == 0 and out.exists():
            stats["handled"] += 1
        elif rc != 0 and len(lines) == 1 and not out.exists():
            stats["handled"] += 1
        else:
            stats["unclear"] += 1
        shutil.rmtree(d, ignore_errors=True)
    return stats


def mutate(data: bytes, rng: np.random.Generator, n_ops: int) -> bytes:
    b = bytearray(data)
    for _ in range(n_ops):
        if not b:
            break
        i = int(rng.integers(0, len(b)))
        op = int(rng.integers(0, 4))
        if op == 0:
            b[i] ^= 1 << int(rng.integers(0, 8))
        elif op == 1:
            b.insert(i, int(rng.integers(0, 256)))
        elif op == 2:
            del b[i]
        else:
            b[i:i] = b[i:i + int(rng.integers(1, 32))]
    return bytes(b)


def parser_fuzz(n_per_parser: int) -> dict:
    from pipeline.formats.bp3010 import parse_bp3010
    from pipeline.errors import InsgpsError
    from pipeline.formats.nmea import parse_nmea
    from pipeline.formats.textlogs import parse_imu_csv, parse_kfgins_gnss, parse_kfgins_imu
    from pipeline.formats.ubx import parse_ubx

    data_dir = ROOT.parent / "shared" / "data"
    nmea = [p.read_bytes() for p in sorted((data_dir / "gpsd-nmea").glob("*.log"))]
    ubx = [p.read_bytes() for p in sorted((data_dir / "gpsd-ublox-esf").glob("*.log"))]
    rng = np.random.default_rng(SEED)
    bp = corpus.truth_bytes(corpus.random_truth(rng, 400))
    kf = "".join(f"{356400 + k / 200:.6f} 1e-4 2e-4 3e-4 1e-3 2e-3 9.8e-2\n" for k in range(200)).encode()
    parsers = {
        "bp3010": (lambda b: parse_bp3010(b, sidecar=corpus.SIDECAR), [bp]),
        "nmea": (parse_nmea, nmea),
        "ubx": (parse_ubx, ubx),
        "kfgins": (lambda b: parse_kfgins_imu(b, gps_week=2400), [kf]),
        "kfgins-gnss": (lambda b: parse_kfgins_gnss(b, gps_week=2400), [kf]),
        "csv": (parse_imu_csv, [b"time,gx,gy,gz,ax,ay,az\n" + b"".join(
            b"%d.%02d,0.1,0.2,0.3,0.0,0.0,9.8\n" % (1767225600 + k // 100, k % 100) for k in range(200))]),
    }
    stats = dict(tried=0, handled=0, tracebacks=0, hangs=0)
    for name, (fn, sources) in parsers.items():
        for k in range(n_per_parser):
            src = sources[k % len(sources)]
            a = int(rng.integers(0, max(len(src) - 4000, 1)))
            blob = mutate(src[a:a + 4000], rng, int(rng.integers(1, 12))) if k % 5 else \
                rng.integers(0, 256, int(rng.integers(0, 3000))).astype(np.uint8).tobytes()
            stats["tried"] += 1
            try:
                with guard():
                    fn(blob)
                stats["handled"] += 1
            except InsgpsError:
                stats["handled"] += 1
            except Hang:
                stats["hangs"] += 1
            except Exception as e:  # noqa: BLE001
                stats["tracebacks"] += 1
                stats.setdefault("examples", []).append(f"{name}: {type(e).__name__}: {e}"[:160])
    return stats


def byte_faults(n_random: int) -> dict:
    from pipeline.formats.bp3010 import parse_bp3010
    from pipeline.errors import InsgpsError

    worst = 0
    silent = 0
    n = 0
    for case in corpus.bp3010_cases(SEED):
        if case.truth is None:
            continue
        try:
            d = parse_bp3010(case.data, sidecar=case.sidecar)
        except InsgpsError:
            continue
        a = corpus.audit_frames(d, case.truth, case.sidecar)
        silent += a.corrupted + a.misplaced
        if case.faults == 1 and "truncated" not in case.name:
            worst = max(worst, a.lost)
            n += 1
    rng = np.random.default_rng(SEED + 1)
    for k in range(n_random):
        truth = corpus.random_truth(rng, 50)
        clean = corpus.truth_bytes(truth)
        pos = int(rng.integers(corpus.FRAME, len(clean) - corpus.FRAME))
        data = corpus.single_byte_fault(clean, pos, corpus.BYTE_FAULTS[k % len(corpus.BYTE_FAULTS)], rng)
        d = parse_bp3010(data, sidecar=corpus.SIDECAR)
        a = corpus.audit_frames(d, truth, corpus.SIDECAR)
        worst = max(worst, a.lost)
        silent += a.corrupted + a.misplaced
        n += 1
    # the multi-byte repeat that aliases the counter (reported separately)
    return dict(single_faults=n, max_lost=worst, silent=silent)


# ------------------------------------------------------------------------- kills
def kill_runs(rec: Path, work: Path, n: int) -> dict:
    """Each kill run is framed by a clean run just before it (the reference: the code may be
    rebuilt between runs, e.g. in a working tree) and a rerun in the killed run's directory.
    Damaged: a file under the final name that is not byte-identical to the reference."""
    from test_faults import run_cli, sha

    rng = np.random.default_rng(SEED)
    args = lambda d: ["process", str(rec), "-o", str(d / "out" / "drive.nav.mcap"), "--variants", "combined_constrained"]
    damaged = killed_n = rerun_diff = leftovers = after_rerun = 0
    for k in range(n):
        ref_dir = work / f"ref{k}"
        (ref_dir / "out").mkdir(parents=True)
        rc, _, err = run_cli(args(ref_dir), ref_dir)
        if rc != 0:
            raise SystemExit(f"reference process run failed: {err[-600:]}")
        ref = sha(ref_dir / "out" / "drive.nav.mcap")
        d = work / f"kill{k}"
        (d / "out").mkdir(parents=True)
        plan = ("writing", float(rng.uniform(0, 0.1))) if k % 2 == 0 else ("after", float(rng.uniform(0.5, 5.0)))
        _, killed, _ = run_cli(args(d), d, kill=plan, watch=d / "out")
        killed_n += killed
        final = d / "out" / "drive.nav.mcap"
        if final.exists() and sha(final) != ref:
            damaged += 1
        leftovers += sum(1 for f in (d / "out").iterdir() if f.name.endswith(".tmp"))
        rc2, _, err2 = run_cli(args(d), d)
        after_rerun += sum(1 for f in (d / "out").iterdir() if f.name.endswith(".tmp"))
        if rc2 != 0 or sha(final) != ref:
            rerun_diff += 1
            print(f"    rerun {k} after kill {plan}: exit {rc2}, "
                  f"{'output differs' if rc2 == 0 else err2.strip()[-300:]}")
    return dict(runs=n, killed=killed_n, damaged=damaged, rerun_differs=rerun_diff, leftover_tmp=leftovers,
                tmp_after_rerun=after_rerun)


def pool_kill_runs(work: Path, n: int) -> tuple[dict, float]:
    """``insgps batch --jobs 2`` (4 recordings of 300 s) with, in turn: a worker SIGKILLed
    while it writes (that file must be reported failed with its one-line reason, the others
    complete), the batch process SIGKILLed, and the batch process SIGTERMed, each at a
    seeded random point (in the write phase or 0.5-4 s after the start). Afterwards: no
    worker running ``STOP_BOUND_S`` after the batch process, nothing under a final name but
    complete outputs, inputs unchanged, a rerun byte-identical to a sequential run."""
    import signal as sg

    from pipeline.batch.runner import run_batch
    from pipeline.sim.simulate import simulate_capture
    from test_batch_faults import (DURATION_S, RUN_TIMEOUT_S, STOP_BOUND_S, VARIANTS, copy_inputs,
                                   descendants, running, start_batch, wait_for_temp)
    from test_faults import sha

    fleet = work / "fleet"
    fleet.mkdir(parents=True)
    for seed in (2, 3):
        corpus.write_sim_recording(fleet / f"drive{seed - 2}.mcap",
                                   simulate_capture("long-drive", duration_s=DURATION_S, seed=seed, outages=[]))
    for k in (2, 3):
        shutil.copyfile(fleet / f"drive{k - 2}.mcap", fleet / f"drive{k}.mcap")
    res = run_batch(fleet, jobs=1, outdir=work / "ref", variants=VARIANTS)
    if res.n_processed != 4:
        raise SystemExit(f"sequential reference batch failed: {[it.reason for it in res.items]}")
    ref = {p.name: sha(p) for p in (work / "ref").iterdir()}
    rng = np.random.default_rng(SEED + 7)
    modes = ("worker-kill", "batch-SIGKILL", "batch-SIGTERM")
    st = {m: dict(runs=0, damaged=0, rerun_differs=0, inputs_changed=0, leftover_tmp=0, orphans=0,
                  stop_s=[], reported=0, others_ok=0) for m in modes}
    for k in range(n):
        mode = modes[k % len(modes)]
        s = st[mode]
        s["runs"] += 1
        indir, outdir, before = copy_inputs(fleet, work / f"pool{k}")
        p = start_batch(indir, outdir)
        family: set[int] = set()
        try:
            if mode == "worker-kill":
                victim, pid = wait_for_temp(outdir, p)
                time.sleep(float(rng.uniform(0.0, 0.05)))
                os.kill(pid, sg.SIGKILL)
                out, err = p.communicate(timeout=RUN_TIMEOUT_S)
                items = {Path(it["output"]).name: it for it in __import__("json").loads(out)["items"]}
                failed = [x for x, it in items.items() if it["status"] == "failed"]
                s["reported"] += (p.returncode == 1 and len(failed) == 1 and "worker died (signal 9"
                                  in items[failed[0]]["reason"] and len(err.decode().strip().splitlines()) == 1)
                s["others_ok"] += all(sha(outdir / x) == ref[x] for x in items if x not in failed)
            else:
                if k % 2 == 0:
                    wait_for_temp(outdir, p)
                    time.sleep(float(rng.uniform(0.0, 0.1)))
                else:
                    time.sleep(float(rng.uniform(0.5, 4.0)))
                family = descendants(p.pid)
                os.kill(p.pid, sg.SIGKILL if mode == "batch-SIGKILL" else sg.SIGTERM)
                p.communicate(timeout=RUN_TIMEOUT_S)
                t = time.monotonic()
                while running(family) and time.monotonic() - t < STOP_BOUND_S:
                    time.sleep(0.01)
                s["orphans"] += len(running(family))
                s["stop_s"].append(time.monotonic() - t)
        finally:
            if p.poll() is None:
                os.killpg(p.pid, sg.SIGKILL)
                p.wait()
            for q in running(family):
                os.kill(q, sg.SIGKILL)
        left = {f.name for f in outdir.iterdir()}
        s["leftover_tmp"] += sum(x.endswith(".tmp") for x in left)
        s["damaged"] += sum(sha(outdir / x) != ref[x] for x in left if not x.endswith(".tmp"))
        r = start_batch(indir, outdir)
        r.communicate(timeout=RUN_TIMEOUT_S)
        s["rerun_differs"] += r.returncode != 0 or {f.name: sha(f) for f in outdir.iterdir()} != ref
        s["inputs_changed"] += {f.name: sha(f) for f in indir.iterdir()} != before
        shutil.rmtree(work / f"pool{k}")
    return st, STOP_BOUND_S


# ------------------------------------------------------------------------- outliers
def outliers() -> dict:
    import dataclasses as dc

    from navcore.ins.earth import meridian_radius
    from navcore.engine.engine import run_variants
    from navcore.filters.config import FilterConfig
    from navcore.engine.nav_types import MEAS_GPS_POS
    from pipeline.sim.simulate import simulate_capture

    sim = simulate_capture("long-drive", duration_s=900.0, seed=5, outages=[])
    gps = sim.gps_data()
    idx = np.arange(120, len(gps.t_s) - 20, 25)
    lat = gps.lat_rad.copy()
    lat[idx] += 100.0 / meridian_radius(lat[idx])
    out = {}
    for name in ("feedback", "combined", "combined_constrained", "ekf15", "smoother"):
        r = run_variants([name], sim.imu_data(), dc.replace(gps, lat_rad=lat), FilterConfig.from_dict({}))[name]
        inn = r.innovations
        m = inn.kind == MEAS_GPS_POS
        at = np.isin(inn.t_s[m], gps.t_s[idx])
        out[name] = (int((~inn.accepted[m][at]).sum()), int(at.sum()))
    return out


# ------------------------------------------------------------------------- memory
def peak_memory(duration_s: float, work: Path) -> tuple[float, float, float]:
    """(peak RSS GB of `insgps process`, its wall time s, recording size MB)."""

    rec = work / f"drive_{int(duration_s)}s.mcap"
    # the recording is built in its own process: a child forked from this one would start
    # with this process's memory, and Linux keeps that high-water mark in the child's
    # ru_maxrss across exec (the 24 h simulation holds ~3.4 GB)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    build = ("import sys; sys.path.insert(0, sys.argv[1] + '/tests'); import corpus; "
             "from pipeline.sim.simulate import simulate_capture; "
             "corpus.write_sim_recording(sys.argv[2], simulate_capture('long-drive', duration_s=float(sys.argv[3]), seed=1))")
    subprocess.run([sys.executable, "-c", build, str(ROOT), str(rec), str(duration_s)], env=env, check=True)
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-c", "from pipeline.cli.app import run; run()",
                          "process", str(rec), "-o", str(work / "out.nav.mcap")],
                         env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"process failed on the {duration_s:.0f} s recording: {p.stderr.read().decode()[-400:]}")
    size_mb = rec.stat().st_size / 1e6
    rec.unlink()
    (work / "out.nav.mcap").unlink()
    return ru.ru_maxrss / 1024 ** 2, wall, size_mb  # ru_maxrss is in KiB on Linux


# ------------------------------------------------------------------- hostile command lines
HOSTILE_AS = 3 << 30  # a normal `process --rrd` needs 2.0-2.5 GiB of address space
HOSTILE_HANG_S = 120


def _hostile_run(args, cwd: Path, *, fsize=None, env=None) -> tuple[int | None, str, bytes, float]:
    """``insgps ARGS`` under the address-space (and file-size) limit: (exit status or None
    for a hang, stderr, stdout, ru_maxrss in MB)."""
    import resource

    insgps = Path(sys.executable).parent / "insgps"

    def limits():
        resource.setrlimit(resource.RLIMIT_AS, (HOSTILE_AS, HOSTILE_AS))
        if fsize is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))

    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        p = subprocess.Popen([str(insgps), *map(str, args)], cwd=cwd, stdout=out, stderr=err, preexec_fn=limits,
                             env={**os.environ, **(env or {})}, start_new_session=True)
        t0 = time.monotonic()
        rc = None
        while time.monotonic() - t0 < HOSTILE_HANG_S:
            pid, status, ru = os.wait4(p.pid, os.WNOHANG)
            if pid:
                rc = os.waitstatus_to_exitcode(status)
                break
            time.sleep(0.02)
        if rc is None:
            os.killpg(p.pid, signal.SIGKILL)
            _, _, ru = os.wait4(p.pid, 0)
        p.returncode = rc if rc is not None else -9  # reaped here: Popen must not wait again
        out.seek(0)
        err.seek(0)
        return rc, err.read().decode("utf-8", "replace"), out.read(), ru.ru_maxrss / 1024


def hostile_cases(work: Path, quick: bool) -> list[tuple[str, str, list, list, dict]]:
    """``(class, name, args, inputs, options)`` of the hostile runs, generated in ``work``."""
    import lz4.frame
    import zstandard

    import test_hostile_inputs as H

    d = work
    d.mkdir(parents=True, exist_ok=True)
    for args in (["simulate", d, "--scenario", "static", "--duration", "60"],
                 ["ingest", "--imu", d / "imu.bp3010", "--gps", d / "gps.nmea", "-o", d / "run.mcap"],
                 ["process", d / "run.mcap", "-o", d / "nav.mcap"],
                 ["view", d / "nav.mcap", "--save", d / "warm.rrd"],
                 ["export", d / "nav.mcap", "--parquet", d / "warm"]):
        subprocess.run([str(Path(sys.executable).parent / "insgps"), *map(str, args)], check=True,
                       capture_output=True)
    imu, gps, run, nav = d / "imu.bp3010", d / "gps.nmea", d / "run.mcap", d / "nav.mcap"
    cases = []

    def case(cls, name, args, inputs, **kw):
        cases.append((cls, name, args, inputs, kw))

    # 1. outputs naming inputs
    os.symlink(gps, d / "link.mcap")
    os.link(imu, d / "hard.mcap")
    os.link(nav, d / "hard-nav.mcap")
    ing = ["ingest", "--imu", imu, "--gps", gps, "-o"]
    for what, out in (("itself", gps), ("through ..", d / "x" / ".." / "imu.bp3010"), ("symlink", d / "link.mcap"),
                      ("hard link", d / "hard.mcap"), ("sidecar", d / "imu.bp3010.json")):
        case("outputs", f"ingest -o an input ({what})", ing + [out], [imu, gps, d / "imu.bp3010.json"])
    case("outputs", "view --save the recording", ["view", nav, "--save", nav], [nav])
    case("outputs", "process --rrd the input", ["process", run, "-o", d / "o.mcap", "--rrd", run], [run])
    case("outputs", "process --rrd the output", ["process", run, "-o", d / "o.mcap", "--rrd", d / "o.mcap"], [run])
    case("outputs", "recover -o a hard link", ["recover", nav, "-o", d / "hard-nav.mcap"], [nav])
    (d / "pq0").mkdir()
    shutil.copy(nav, d / "pq0" / "manifest.json")
    case("outputs", "export over the input (manifest.json)", ["export", d / "pq0" / "manifest.json", "--parquet",
                                                                d / "pq0"], [d / "pq0" / "manifest.json"])
    case("outputs", "allan --plot = --rrd", ["allan", imu, "--plot", d / "a.png", "--rrd", d / "a.png"], [imu])
    case("outputs", "allan --config-out the source", ["allan", imu, "--config-out", imu], [imu])
    # 2. hangs
    from pipeline.formats.nmea import read_nmea

    t0 = int(read_nmea(gps).fixes["t_ns"][0])
    for gyro in ("1e300", "1e150"):  # 1e150: finite noise figures, the filters fail in their threads
        (d / "imu.csv").write_text("time,gx,gy,gz,ax,ay,az\n" + "".join(
            f"{(t0 + k * 10_000_000) / 1e9:.3f},{gyro if k == 3000 else '0.0001'},0.0002,0.0003,0.01,0.02,-9.8\n"
            for k in range(5000)))
        rec = d / f"csv{gyro}.mcap"
        subprocess.run([str(Path(sys.executable).parent / "insgps"), "ingest", "--imu", str(d / "imu.csv"), "--gps",
                        str(gps), "-o", str(rec)], check=True, capture_output=True)
        for v in ("combined_constrained", "all"):
            case("hangs", f"gyro {gyro}, 2 threads, --variants {v}", ["process", rec, "-o", d / "o.mcap",
                                                                       "--variants", v], [rec])
    case("hangs", "view --save on a full disk", ["view", nav, "--save", d / "v.rrd"], [nav], fsize=200_000)
    case("hangs", "process --rrd on a full disk", ["process", run, "-o", d / "o.mcap", "--variants", "ins_only",
                                                   "--rrd", d / "o.rrd"], [run], fsize=400_000)
    os.mkfifo(d / "pipe.mcap")
    for cmd in (["doctor", d / "pipe.mcap"], ["recover", d / "pipe.mcap", "-o", d / "r.mcap"],
                ["export", d / "pipe.mcap", "--parquet", d / "pq"], ["process", d / "pipe.mcap", "-o", d / "o.mcap"]):
        case("hangs", f"{cmd[0]} on a FIFO", cmd, [])
    mb = 20 if quick else 200
    (d / "dollars.nmea").write_bytes(b"$" * (mb << 20))
    case("hangs", f"'$' * {mb} MB as NMEA", ["ingest", "--imu", imu, "--gps", d / "dollars.nmea", "--gps-format",
                                             "nmea", "-o", d / "o.mcap"], [imu, d / "dollars.nmea"])
    # 3. memory
    z = bytes(64 << 20)
    c = zstandard.ZstdCompressor(level=1).compressobj(size=3 << 30)
    comp = b"".join([c.compress(z) for _ in range(48)] + [c.flush()])
    big = H.one_chunk_mcap(d / "huge.mcap", "zstd", 3 << 30, comp)
    lying = H.one_chunk_mcap(d / "lying.mcap", "zstd", 1 << 20, comp)
    c = lz4.frame.LZ4FrameCompressor()
    n_lz4 = 48 if quick else 96  # 3 GiB / 6 GiB of zeros
    bomb = H.one_chunk_mcap(d / "bomb.mcap", "lz4", 1 << 20,
                            c.begin() + b"".join(c.compress(z) for _ in range(n_lz4)) + c.flush())
    for f, what in ((big, "zstd chunk of 3 GiB"), (lying, "zstd frame larger than its chunk"),
                    (bomb, f"lz4 chunk of 1 MiB expanding to {n_lz4 // 16} GiB")):
        case("memory", f"process, {what}", ["process", f, "-o", d / "o.mcap"], [f])
        case("memory", f"export, {what}", ["export", f, "--parquet", d / "pq"], [f])
    flat = gps.read_bytes().replace(b"\r", b"").replace(b"\n", b"")
    n_rep = (5 if quick else 50) * (1 << 20) // len(flat)
    (d / "flat.nmea").write_bytes(flat * n_rep)
    case("memory", f"NMEA without newlines, {len(flat) * n_rep >> 20} MB",
         ["ingest", "--imu", imu, "--gps", d / "flat.nmea", "-o", d / "o.mcap"], [imu, d / "flat.nmea"])
    # 4. paths
    evil = H.renamed_topics(nav, d / "evil.mcap", {"/gps/velocity": "/..", "/gps/quality": "/../../x"})
    case("paths", "export --hive of topics /.. and /../../x", ["export", evil, "--parquet", d / "h" / "pq", "--hive"],
         [evil], inside=d / "h" / "pq")
    case("paths", "245-character output name", ing + [d / ("r" * 240 + ".mcap")], [imu, gps])
    esc = d / "a\x1b[31mred\nline.mcap"
    shutil.copy(nav, esc)
    case("paths", "ESC and newline in a name", ["process", esc, "-o", d / "o.mcap", "--rrd", esc], [esc])
    ctl = H.renamed_topics(nav, d / "ctl.mcap", {"/gps/velocity": "/gps/\x1b[2Jclear\nfake"})
    case("paths", "ESC and newline in a topic (doctor)", ["doctor", ctl], [ctl])
    # 5. one-line errors
    case("tracebacks", "export on a full disk", ["export", nav, "--parquet", d / "full"], [nav], fsize=20_000,
         absent=d / "full")
    (d / "ns.csv").write_text("t,gx,gy,gz,ax,ay,az\n1,0,0,0,0,0,9.8\n99999999999999999999999,0,0,0,0,0,9.8\n")
    case("tracebacks", "CSV time_base=ns beyond int64", ["ingest", "--imu", d / "ns.csv", "--csv", "time_base=ns",
                                                         "--gps", gps, "-o", d / "o.mcap"], [d / "ns.csv", gps])
    (d / "deep.toml").write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    (d / "bool.toml").write_text("[noise]\nbias_correlation_time_s = true\n")
    for t in ("deep.toml", "bool.toml"):
        case("tracebacks", f"config {t}", ["process", run, "-o", d / "o.mcap", "--config", d / t], [run, d / t])
    case("tracebacks", "recover on a full disk", ["recover", nav, "-o", d / "rec.mcap"], [nav], fsize=100_000,
         blames="rec.mcap")
    f = d / "chunked.mcap"
    offs, counts = H._chunked(f)
    b = bytearray(f.read_bytes())
    b[offs[1] + 1: offs[1] + 9] = struct.pack("<Q", len(b) * 4)
    f.write_bytes(bytes(b))
    case("tracebacks", "recover past a framing error", ["recover", f, "-o", d / "rec2.mcap", "--json"], [f],
         recovered=sum(counts) - counts[1])
    return cases


def hostile(work: Path, quick: bool) -> dict:
    """Run :func:`hostile_cases`; per class: tried, handled, hangs, tracebacks, overwritten
    inputs, temporary files left; the peak memory of any run; the cases not handled."""
    import json

    import test_hostile_inputs as H

    stats: dict = {}
    peak = 0.0
    bad = []
    for cls, name, args, inputs, kw in hostile_cases(work, quick):
        st = stats.setdefault(cls, dict(tried=0, handled=0, hangs=0, tracebacks=0, overwritten=0, left=0))
        before = {p: H.digest(p) for p in inputs}
        parquet_before = set(work.rglob("*.parquet"))
        rc, err, out, rss = _hostile_run(args, work, fsize=kw.get("fsize"))
        peak = max(peak, rss)
        st["tried"] += 1
        lines = [x for x in err.splitlines() if x.strip()]
        changed = sum(H.digest(p) != h for p, h in before.items())
        left = len(H.leftovers(work))
        for p in H.leftovers(work):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink()
        st["overwritten"] += changed
        st["left"] += left
        if rc is None:
            st["hangs"] += 1
            bad.append(f"{cls}: {name}: hang")
            continue
        if "Traceback" in err:
            st["tracebacks"] += 1
            bad.append(f"{cls}: {name}: traceback {lines[-1][:100] if lines else ''}")
            continue
        ok = (rc == 0 and not changed and not left) or (rc != 0 and len(lines) == 1 and "\x1b" not in err
                                                         and lines[0].startswith("insgps: error: "))
        if "inside" in kw:
            new = set(work.rglob("*.parquet")) - parquet_before
            ok = ok and bool(new) and all(kw["inside"] in p.parents for p in new)
        if "absent" in kw:
            ok = ok and not kw["absent"].exists()
        if "blames" in kw:
            ok = ok and kw["blames"] in err and "unreadable" not in err
        if "recovered" in kw:
            ok = ok and rc == 0 and json.loads(out)["messages_written"] == kw["recovered"]
        if name.startswith("ESC") and rc == 0:
            ok = ok and b"\x1b" not in out
        st["handled"] += ok and not changed and not left
        if not ok:
            bad.append(f"{cls}: {name}: exit {rc}: {lines[-1][:120] if lines else ''}")
    return dict(classes=stats, peak_mb=peak, bad=bad)


def print_hostile(work: Path, quick: bool) -> None:
    h = hostile(work, quick)
    tot = {k: sum(s[k] for s in h["classes"].values()) for k in ("tried", "handled", "hangs", "tracebacks",
                                                                   "overwritten", "left")}
    print(f"hostile runs (insgps under a {HOSTILE_AS / (1 << 30):.1f} GiB address-space limit, hang = > {HOSTILE_HANG_S} s)")
    print(f"    {'class':<12} {'tried':>5} {'handled':>7} {'hangs':>5} {'tracebacks':>10} {'overwritten':>11} "
          f"{'tmp left':>8}")
    for cls, s in list(h["classes"].items()) + [("all", tot)]:
        print(f"    {cls:<12} {s['tried']:>5} {s['handled']:>7} {s['hangs']:>5} {s['tracebacks']:>10} "
              f"{s['overwritten']:>11} {s['left']:>8}")
    ok = tot["handled"] == tot["tried"] and not (tot["hangs"] or tot["tracebacks"] or tot["overwritten"] or tot["left"])
    print(f"hostile runs handled             {tot['handled']} of {tot['tried']}  {verdict(ok)}")
    print(f"peak memory of a hostile run     {h['peak_mb']:.0f} MB (ru_maxrss)")
    for b in h["bad"]:
        print(f"    {b}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the 24 h recording, fewer fuzz inputs")
    ap.add_argument("--hostile", action="store_true", help="only the hostile command lines")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="insgps-reliability-"))
    if args.hostile:
        try:
            t = time.perf_counter()
            print_hostile(work / "hostile", args.quick)
            print(f"(benchmark wall time {time.perf_counter() - t:.0f} s)")
        finally:
            shutil.rmtree(work, ignore_errors=True)
        return
    try:
        t = time.perf_counter()
        c = corpus_through_ingest(work / "corpus")
        f = parser_fuzz(100 if args.quick else 400)
        tried = c["tried"] + f["tried"]
        handled = c["handled"] + f["handled"]
        tb = c["tracebacks"] + f["tracebacks"]
        hangs = c["hangs"] + f["hangs"]
        print(f"bad inputs tried                 {tried}  (corpus through ingest {c['tried']}, parser fuzz {f['tried']})")
        print(f"handled (clear error or salvage) {handled}  {verdict(handled == tried)}"
              + (f"  (unclear outcomes: {c['unclear']})" if c["unclear"] else ""))
        print(f"tracebacks                       {tb}  {verdict(tb == 0)}")
        for e in f.get("examples", [])[:5]:
            print(f"    {e}")
        print(f"hangs (> {HANG_S} s)                   {hangs}  {verdict(hangs == 0)}")
        b = byte_faults(500 if args.quick else 2000)
        print(f"frames lost per byte fault       max {b['max_lost']} over {b['single_faults']} single-byte faults  "
              f"{verdict(b['max_lost'] <= 1)}")
        print(f"silent corruptions               {b['silent']}  {verdict(b['silent'] == 0)}")
        from pipeline.sim.simulate import simulate_capture

        rec = work / "drive.mcap"
        corpus.write_sim_recording(rec, simulate_capture("long-drive", duration_s=75.0, seed=2, outages=[]))
        k = kill_runs(rec, work / "kills", 6 if args.quick else 10)
        print(f"kill runs with damaged output    {k['damaged']} of {k['runs']} ({k['killed']} killed before finishing, "
              f"{k['leftover_tmp']} temporary files left beside the output, {k['tmp_after_rerun']} after the rerun, "
              f"reruns differing {k['rerun_differs']})  "
              f"{verdict(k['damaged'] == 0 and k['rerun_differs'] == 0 and k['tmp_after_rerun'] == 0)}")
        pk, bound = pool_kill_runs(work / "pool", 6 if args.quick else 12)
        for mode, x in pk.items():
            ok = x["damaged"] == 0 and x["rerun_differs"] == 0 and x["orphans"] == 0 and x["inputs_changed"] == 0
            extra = (f"reported failed with the reason {x['reported']}/{x['runs']}, other files complete {x['others_ok']}/{x['runs']}"
                     if mode == "worker-kill" else
                     f"workers running {bound:.0f} s after the batch process {x['orphans']}, stopped within max "
                     f"{max(x['stop_s'], default=0.0):.2f} s")
            if mode == "worker-kill":
                ok = ok and x["reported"] == x["runs"] and x["others_ok"] == x["runs"]
            print(f"batch --jobs 2, {mode:<14} damaged {x['damaged']} of {x['runs']} runs ({extra}, "
                  f"temporary files left before the rerun {x['leftover_tmp']}, reruns differing {x['rerun_differs']}, "
                  f"inputs changed {x['inputs_changed']})  {verdict(ok)}")
        o = outliers()
        rej = sum(a for a, _ in o.values())
        tot = sum(b_ for _, b_ in o.values())
        print(f"100 m outliers rejected          {100.0 * rej / tot:.1f} %  ({', '.join(f'{n} {a}/{b_}' for n, (a, b_) in o.items())})"
              f"  {verdict(rej == tot)}")
        for dur in ((3600.0,) if args.quick else (3600.0, 86400.0)):
            gb, wall, mb = peak_memory(dur, work)
            print(f"peak memory, {dur / 3600:.0f} h recording        {gb * 1024:.0f} MB  (insgps process {wall:.1f} s, "
                  f"recording {mb:.0f} MB)  {verdict(gb < PEAK_MEMORY_TARGET_GB)} "
                  f"(target < {PEAK_MEMORY_TARGET_GB * 1024:.0f} MB at 24 h)")
        print_hostile(work / "hostile", args.quick)
        print(f"(benchmark wall time {time.perf_counter() - t:.0f} s)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
