"""Every target of the performance issue, measured side by side in one run.

Targets (issue "an hour of recording in under a second"):

* ``process`` on 1 h of 64 Hz data (230,400 IMU messages, 3,600 fixes), default variant, MCAP
  read and write included: < 1.0 s; all variants < 2.5 s; breakdown read / mechanization /
  filters / write.
* the floor: read and rewrite the same messages with the fastest reader/writer installed
  (this project's ``pipeline.mcap.writer``); ``process`` / floor.
* ``ingest`` of a 1 h BP3010 capture + NMEA: < 1.0 s.
* linear cost: time per hour at 10 min, 1 h and 6 h; the marginal cost per hour of the two
  steps (10 min -> 1 h, 1 h -> 6 h) within 25 % of each other, judged on warm runs (a first
  call adds a constant, numba's set-up, whose spread is large beside the 10 min step).
* peak memory (``ru_maxrss`` of a child process) at 24 h: < 300 MB, and <= 1.5x the 1 h figure
  plus the result arrays.
* ``batch`` of 8 one-hour files: ``--jobs 2`` >= 1.7x faster than ``--jobs 1``.
* ``insgps --help`` start-up < 0.5 s.

Inputs are simulated long drives (``navcore.sim.simulate.simulate("long-drive")``) written as
recordings with the project's input channels (``/imu/raw``, ``/gps/fix``, ``/gps/velocity``,
``/gps/quality``), built once and cached in ``--workdir`` (the 24 h simulation takes a few
minutes); the ingest case writes the simulator's BP3010 + NMEA captures.

The ``process`` cases run interleaved, one child of each case per round (a burst of other
load then hits them alike), and so do the 10 min / 1 h / 6 h runs of the linear-cost case.
Every timed run is a fresh child process (``python benchmarks/perf.py --child ...``): the
figure for ``process`` is the first call of :func:`pipeline.processing.process.process_recording` in that
process (numba's set-up and cache loading are inside it, as in a CLI run; imports, those the
call makes lazily included, are not counted: they are printed apart, and the CLI wall time
beside), the median over ``--repeats`` children; the warm
second call is printed beside it. Medians, not means: the machine is shared. Each timed run
writes an output that does not exist yet; writing over an existing output (the OS then frees
the old file inside the rename) is timed apart and printed beside. Each child first sets the
C allocator's thresholds, numba's start-up) as the ``insgps`` command does (:mod:`pipeline.runtime`).

The rate at which fresh memory faults in is printed first (:mod:`machine`): on a virtual
machine booted minutes ago it is several times the usual and so are the figures;
``--prefault`` touches most of the free memory once before timing.

Run: ``uv run python benchmarks/perf.py [--workdir DIR] [--repeats 5] [--quick] [--prefault]
[--json]`` (``--quick`` skips 6 h and 24 h).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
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

from machine import describe, fresh_memory_ms_per_mb, prefault  # noqa: E402

BUILD_VERSION = 1  # bump when the recording layout changes (invalidates the cache)
DURATIONS_S = {"10min": 600.0, "1h": 3600.0, "6h": 21600.0, "24h": 86400.0}
TARGETS = {
    "process_default_s": 1.0,
    "process_all_s": 2.5,
    "ingest_s": 1.0,
    "peak_24h_mb": 300.0,
    "batch_speedup": 1.7,
    "help_s": 0.5,
}
INSGPS = ROOT / ".venv" / "bin" / "insgps"


# ============================================================================================
# Inputs


def build_recording(path: Path, duration_s: float, seed: int = 0) -> None:
    """Simulated long drive -> recording with the project's input channels (the same layout
    as ``insgps ingest`` writes, built straight from the simulator)."""
    import numpy as np

    from navcore.sim.simulate import simulate
    from navcore.ins.units import RAD_TO_DEG
    from pipeline.mcap.writer import McapBulkWriter

    sim = simulate("long-drive", duration_s=duration_s, seed=seed)
    t_imu = sim.t0_ns + np.round(sim.t_s * 1e9).astype(np.int64)
    t_gps = sim.t0_ns + np.round(sim.gps_t_s * 1e9).astype(np.int64)
    ok = (sim.gps_fix_quality > 0) & np.isfinite(sim.gps_lat)
    with McapBulkWriter(path) as w:
        imu = w.add_channel("/imu/raw", "insgps.ImuIncrements", metadata={"frame_id": "imu"})
        fix = w.add_channel("/gps/fix", "foxglove.LocationFix")
        vel = w.add_channel("/gps/velocity", "insgps.GpsVelocity")
        qual = w.add_channel("/gps/quality", "insgps.GpsQuality")
        d, v = sim.dtheta_meas, sim.dv_meas
        n = t_imu.shape[0]
        step = 64 * 600  # write in 10-minute windows (bounded memory, time-ordered chunks)
        s = sim.gps_sigma_pos_ned_m
        cov = np.zeros((t_gps.shape[0], 9))
        cov[:, 0], cov[:, 4], cov[:, 8] = s[:, 1] ** 2, s[:, 0] ** 2, s[:, 2] ** 2
        vn = sim.gps_vel_n
        for a in range(0, n, step):
            b = min(a + step, n)
            w.write(imu, t_imu[a:b], {
                "dtheta_x_rad": d[a:b, 0], "dtheta_y_rad": d[a:b, 1], "dtheta_z_rad": d[a:b, 2],
                "dv_x_m_per_s": v[a:b, 0], "dv_y_m_per_s": v[a:b, 1], "dv_z_m_per_s": v[a:b, 2],
                "dt_s": np.full(b - a, sim.dt), "counter": (np.arange(a, b) % 256).astype(np.uint32),
                "status": np.zeros(b - a, np.uint32)})
            lo = t_imu[a] if a else np.iinfo(np.int64).min
            hi = t_imu[b] if b < n else np.iinfo(np.int64).max
            g = np.flatnonzero((t_gps >= lo) & (t_gps < hi))
            gk = g[ok[g]]
            if gk.shape[0]:
                w.write(fix, t_gps[gk], {"latitude": sim.gps_lat[gk] * RAD_TO_DEG,
                                         "longitude": sim.gps_lon[gk] * RAD_TO_DEG,
                                         "altitude": sim.gps_h[gk], "position_covariance": cov[gk],
                                         "position_covariance_type": 2, "frame_id": "gps"})
                w.write(vel, t_gps[gk], {"vel_n_m_per_s": vn[gk, 0], "vel_e_m_per_s": vn[gk, 1],
                                         "vel_d_m_per_s": vn[gk, 2], "speed_m_per_s": sim.gps_speed[gk],
                                         "course_deg": sim.gps_course[gk] * RAD_TO_DEG,
                                         "sigma_speed_m_per_s": np.full(gk.shape[0], np.nan)})
            if g.shape[0]:
                w.write(qual, t_gps[g], {"fix_type": np.where(ok[g], 3, 0).astype(np.uint32),
                                         "num_satellites": sim.gps_num_sats[g].astype(np.uint32),
                                         "hdop": sim.gps_hdop[g], "vdop": np.full(g.shape[0], np.nan),
                                         "pdop": np.full(g.shape[0], np.nan),
                                         "sigma_lat_m": np.full(g.shape[0], np.nan),
                                         "sigma_lon_m": np.full(g.shape[0], np.nan),
                                         "sigma_alt_m": np.full(g.shape[0], np.nan)})
            w.flush()
        w.add_metadata("insgps.mounting", {"imu_rotation_deg": "[0.0, 0.0, 0.0]", "lever_arm_m": "[0.0, 0.0, 0.0]"})


def build_captures(outdir: Path, duration_s: float, seed: int = 0) -> dict[str, str]:
    """Simulator captures (BP3010 + sidecar, NMEA) for the ingest case."""
    from pipeline.sim.simulate import simulate_capture, write_captures

    files = write_captures(simulate_capture("long-drive", duration_s=duration_s, seed=seed), outdir)
    return {k: str(v) for k, v in files.items()}


def cached(workdir: Path, key: str) -> Path:
    """Recording ``key`` (``10min``, ``1h``, ...), built in a child process when missing."""
    path = workdir / f"long-drive-{key}-v{BUILD_VERSION}.mcap"
    if not path.is_file():
        t = time.perf_counter()
        child(["build", str(path), str(DURATIONS_S[key])])
        print(f"  built {path.name} in {time.perf_counter() - t:.0f} s", file=sys.stderr)
    return path


def cached_captures(workdir: Path) -> dict[str, str]:
    d = workdir / f"capture-1h-v{BUILD_VERSION}"
    done = d / "files.json"
    if not done.is_file():
        if d.exists():
            shutil.rmtree(d)
        files = json.loads(child(["captures", str(d), "3600"])["stdout"])
        done.write_text(json.dumps(files))
    return json.loads(done.read_text())


# ============================================================================================
# Child processes


def child(args: list[str], timeout: float = 3600) -> dict:
    """Run ``perf.py --child ARGS`` in a fresh interpreter; its JSON line plus wall time."""
    t = time.perf_counter()
    p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", *args],
                       capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"child {args[0]} failed: {p.stderr.strip()[-2000:]}")
    out = {"wall_s": wall, "stdout": p.stdout}
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if lines and args[0] != "captures":
        out.update(json.loads(lines[-1]))
    return out


def _maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def child_main(argv: list[str]) -> int:
    what = argv[0]
    # every child stands for an `insgps` command, which tunes its process first (one BLAS
    # thread, the allocator's thresholds, numba's start-up: pipeline.cli.app.run ->
    # pipeline.runtime.apply)
    from pipeline import runtime

    runtime.apply()
    if what == "build":
        build_recording(Path(argv[1]), float(argv[2]))
        return 0
    if what == "captures":
        print(json.dumps(build_captures(Path(argv[1]), float(argv[2]))))
        return 0
    if what == "process":
        rec, out, variants, compression = argv[1], argv[2], argv[3], argv[4]
        warm = "warm" in argv[5:]
        cores = next((int(a.split("=", 1)[1]) for a in argv[5:] if a.startswith("cores=")), None)
        if cores is not None:  # pinned to the first `cores` CPUs of the machine
            os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:cores])
        t = time.perf_counter()
        from pipeline.processing.process import process_recording

        # and the modules process_recording imports on its first call (lazily, to keep the
        # CLI's start fast): numba's import is counted with the imports, its set-up and
        # cache loading with the first call
        import navcore.engine.engine, navcore.filters.ekf15, navcore.filters.smoother, pipeline.mcap.writer, pipeline.mcap.reader, pipeline.mcap.protocodec  # noqa: E401,F401

        import_s = time.perf_counter() - t
        v = None if variants == "default" else variants
        # every timed run writes an output that does not exist yet (a new recording's); the
        # replacement of an existing output, which adds the time the OS takes to free the old
        # file, is timed on its own ("replace")
        Path(out).unlink(missing_ok=True)
        r1 = process_recording(rec, out, variants=v, compression=compression)
        res = {"import_s": import_s, "first": r1.timing, "rss_mb": _maxrss_mb(),
               "imu_samples": r1.imu_samples, "input_bytes": r1.input_bytes, "output_bytes": r1.output_bytes}
        if warm:
            res["replace"] = process_recording(rec, out, variants=v, compression=compression).timing
            Path(out).unlink()
            res["warm"] = process_recording(rec, out, variants=v, compression=compression).timing
        print(json.dumps(res))
        return 0
    if what == "engine":
        # mechanization alone (ins_only) and mechanization + filters (default variant)
        from navcore.engine.engine import run_prepared
        from navcore.engine.prepare import prepare
        from navcore.filters.config import FilterConfig
        from pipeline.processing.config import default_variant
        from pipeline.processing.inputs import read_engine_inputs

        inp, recording = read_engine_inputs(argv[1])
        DEFAULT_VARIANT = default_variant(recording.metadata)  # the recording's (a BP3010: the paper's)
        cfg = FilterConfig.from_dict({})
        res = {}
        for rep in range(2):  # first pass loads numba's cache; the second is reported
            t0 = time.perf_counter()
            prep = prepare(inp.imu, inp.gps, cfg, inp.mounting)
            t1 = time.perf_counter()
            r_ins = run_prepared("ins_only", prep)
            t2 = time.perf_counter()
            r_def = run_prepared(DEFAULT_VARIANT, prep)
            t3 = time.perf_counter()
            res = {"prepare_s": t1 - t0, "ins_only_s": t2 - t1, "default_s": t3 - t2}
        n = inp.imu.t_s.shape[0]
        arrays = _result_bytes([r_ins, r_def]) + sum(a.nbytes for a in (inp.imu.t_s, inp.imu.dtheta_b,
                                                                      inp.imu.dv_b, inp.imu.dt_s))
        res["array_bytes_per_sample"] = arrays / n
        print(json.dumps(res))
        return 0
    if what == "floor":
        from pipeline.mcap.writer import McapBulkWriter
        from pipeline.mcap.reader import read_recording

        rec, out, compression = argv[1], argv[2], argv[3]
        runs = []
        for _ in range(int(argv[4])):
            t = time.perf_counter()
            r = read_recording(rec)
            t1 = time.perf_counter()
            with McapBulkWriter(out, compression=compression) as w:
                for cid in sorted(r.channels):
                    ch = r.channels[cid]
                    new = w.copy_channel_record(r.schemas.get(ch.schema_id), ch)
                    m = r.messages_by_channel.get(cid)
                    if m is not None and len(m):
                        w.copy_messages(new, m)
            runs.append({"read_s": t1 - t, "write_s": time.perf_counter() - t1, "total_s": time.perf_counter() - t})
        print(json.dumps({"runs": runs[1:] if len(runs) > 1 else runs}))
        return 0
    if what == "ingest":
        files = json.loads(argv[1])
        out = argv[2]
        t = time.perf_counter()
        from pipeline.formats.ingest import ingest_captures

        import_s = time.perf_counter() - t
        # the modules ingest imports on its first call (it imports them lazily, to keep the
        # CLI's start fast), imported here so that "first" counts as process's does: the
        # call in a fresh process, numba's set-up and cache loading included, imports apart
        import pipeline.formats.bp3010, pipeline.mcap.writer, pipeline.mcap.reader, pipeline.formats.nmea, pipeline.formats.textlogs, pipeline.formats.ubx  # noqa: E401,F401

        lazy_import_s = time.perf_counter() - t - import_s
        walls = []
        for _ in range(2):
            t = time.perf_counter()
            ingest_captures(imu=files["imu"], gps=files["nmea"], output=out)
            walls.append(time.perf_counter() - t)
        print(json.dumps({"import_s": import_s + lazy_import_s, "first_s": walls[0], "warm_s": walls[1]}))
        return 0
    raise SystemExit(f"unknown child {what}")


def _result_bytes(results) -> int:
    import numpy as np

    total = 0
    for r in results:
        for part in (r.nav, r.filt, r.innovations):
            for v in vars(part).values():
                if isinstance(v, np.ndarray):
                    total += v.nbytes
    return total


# ============================================================================================
# Measurements


def med(xs):
    return statistics.median(xs)


def measure_processes(cases: dict[str, tuple], tmp: Path, repeats: int) -> dict[str, dict]:
    """Time ``process`` children for every case, the cases interleaved round by round.

    ``cases``: name -> (recording, variants, compression, cores or None). One round runs one
    child of each case in turn, ``repeats`` rounds in all: a burst of load from the machine's
    other tenants then hits every case alike instead of the one that happened to run during
    it, and the figures printed side by side are comparable.
    """
    # one untimed run per input and variant set first: if a source file changed since the
    # last run, numba recompiles and writes its cache here, not in a timed run
    for rec, variants, compression in dict.fromkeys((c[0], c[1], c[2]) for c in cases.values()):
        child(["process", str(rec), str(tmp / "p.nav.mcap"), variants, compression])
    runs: dict[str, list[dict]] = {name: [] for name in cases}
    for _ in range(repeats):
        for name, (rec, variants, compression, cores) in cases.items():
            pin = [f"cores={cores}"] if cores else []
            runs[name].append(child(["process", str(rec), str(tmp / "p.nav.mcap"), variants, compression, "warm", *pin]))
    return {name: _summary(r) for name, r in runs.items()}


def _summary(runs: list[dict]) -> dict:
    keys = ("read_s", "run_s", "write_s", "total_s")
    return {
        "first": {k: med([r["first"][k] for r in runs]) for k in keys},
        "warm": {k: med([r["warm"][k] for r in runs]) for k in keys},
        "replace": {k: med([r["replace"][k] for r in runs]) for k in keys},
        "import_s": med([r["import_s"] for r in runs]),
        "child_wall_s": med([r["wall_s"] for r in runs]),
        "first_totals_s": [r["first"]["total_s"] for r in runs],
        "output_bytes": runs[0]["output_bytes"],
        "input_bytes": runs[0]["input_bytes"],
        "imu_samples": runs[0]["imu_samples"],
        "rss_mb": med([r["rss_mb"] for r in runs]),
    }


def measure_cli(args: list[str], repeats: int) -> list[float]:
    walls = []
    for _ in range(repeats):
        t = time.perf_counter()
        p = subprocess.run([str(INSGPS), *args], capture_output=True, text=True)
        walls.append(time.perf_counter() - t)
        if p.returncode != 0:
            raise SystemExit(f"insgps {' '.join(args)} failed: {p.stderr.strip()}")
    return walls


def ok(met: bool) -> str:
    return "met" if met else "NOT MET"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "insgps-perf")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="skip the 6 h and 24 h cases")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--prefault", action="store_true",
                    help="touch 3/4 of the free memory once first (a machine booted minutes ago: see machine.py)")
    ap.add_argument("--child", nargs=argparse.REMAINDER)
    args = ap.parse_args()
    if args.child:
        return child_main(args.child)
    mem = {"fresh_ms_per_mb_before": fresh_memory_ms_per_mb()}
    if args.prefault:
        mem["prefault_mb"], mem["prefault_s"] = prefault()
    mem["fresh_ms_per_mb"] = fresh_memory_ms_per_mb()
    wd = args.workdir
    wd.mkdir(parents=True, exist_ok=True)
    keys = ["10min", "1h"] if args.quick else ["10min", "1h", "6h", "24h"]
    recs = {k: cached(wd, k) for k in keys}
    files = cached_captures(wd)
    R = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
                    f"Python {platform.python_version()}", "load_avg_start": os.getloadavg(), "memory": mem}
    with tempfile.TemporaryDirectory(prefix="perf-", dir=wd) as tmp:
        tmp = Path(tmp)
        h1 = recs["1h"]
        # start-up
        child(["engine", str(h1)])  # makes sure numba's cache is filled before any timing
        R["help_s"] = med(measure_cli(["--help"], max(args.repeats, 7)))
        # process 1 h
        R.update(measure_processes({"default_1core": (h1, "default", "lz4", 1),
                                    "default": (h1, "default", "lz4", None),
                                    "all": (h1, "all", "lz4", None),
                                    "all_1core": (h1, "all", "lz4", 1),
                                    "zstd": (h1, "default", "zstd", None)}, tmp, args.repeats))
        eng = [child(["engine", str(h1)]) for _ in range(max(3, args.repeats // 2))]
        R["engine"] = {k: med([e[k] for e in eng]) for k in ("prepare_s", "ins_only_s", "default_s",
                                                              "array_bytes_per_sample")}
        fl = child(["floor", str(h1), str(tmp / "floor.mcap"), "lz4", str(args.repeats + 1)])
        R["floor"] = {k: med([r[k] for r in fl["runs"]]) for k in ("read_s", "write_s", "total_s")}
        R["cli_process_s"] = med(measure_cli(["process", str(h1), "-o", str(tmp / "cli.nav.mcap")],
                                             max(3, args.repeats // 2)))
        # ingest
        ing = [child(["ingest", json.dumps(files), str(tmp / "ingest.mcap")]) for _ in range(max(3, args.repeats // 2))]
        R["ingest"] = {k: med([r[k] for r in ing]) for k in ("import_s", "first_s", "warm_s")}
        R["cli_ingest_s"] = med(measure_cli(["ingest", "--imu", files["imu"], "--gps", files["nmea"], "-o",
                                             str(tmp / "ingest-cli.mcap")], max(3, args.repeats // 2)))
        # linear cost
        # (its own rounds of the three durations, interleaved: the marginal cost of 10 min ->
        # 1 h is a difference of two short runs, which a burst of load in one of them spoils)
        if "6h" in recs:
            R["scaling"] = measure_processes({k: (recs[k], "default", "lz4", None) for k in ("10min", "1h", "6h")},
                                             tmp, max(3, args.repeats))
        else:
            R["scaling"] = {"1h": R["default"]}
        # memory at 24 h
        if "24h" in recs:
            m = child(["process", str(recs["24h"]), str(tmp / "p24.nav.mcap"), "default", "lz4"])
            R["mem_24h"] = {"rss_mb": m["rss_mb"], "total_s": m["first"]["total_s"], "timing": m["first"],
                            "imu_samples": m["imu_samples"]}
            (tmp / "p24.nav.mcap").unlink(missing_ok=True)
        # batch
        indir = tmp / "batch-in"
        indir.mkdir()
        for i in range(8):
            os.link(h1, indir / f"drive{i:02d}.mcap")
        R["batch"] = {}
        R["batch_file_s"] = {}
        child(["process", str(h1), str(tmp / "p.nav.mcap"), "default", "lz4"])  # cache warm
        for rep in range(max(2, args.repeats)):  # alternate the configurations: the load changes over time
            for jobs in ((1, 2) if rep % 2 == 0 else (2, 1)):  # (ABBA: neither always runs first)
                out = tmp / f"batch-out-{jobs}"
                shutil.rmtree(out, ignore_errors=True)
                t = time.perf_counter()
                p = subprocess.run([str(INSGPS), "batch", str(indir), "--jobs", str(jobs), "-o", str(out), "--json"],
                                   capture_output=True, text=True)
                wall = time.perf_counter() - t
                if p.returncode != 0:
                    raise SystemExit(f"insgps batch failed: {p.stderr.strip()}")
                items = json.loads(p.stdout)["items"]
                R["batch"].setdefault(jobs, []).append(wall)
                R["batch_file_s"].setdefault(jobs, []).extend(it["seconds"] for it in items)
        R["batch"] = {j: med(w) for j, w in R["batch"].items()}
        R["batch_file_s"] = {j: med(w) for j, w in R["batch_file_s"].items()}
    R["load_avg_end"] = os.getloadavg()
    if args.json:
        print(json.dumps(R, indent=2, default=str))
        return 0
    report(R)
    return 0


def report(R: dict) -> None:
    d, a, fl, e = R["default"], R["all"], R["floor"], R["engine"]
    n = d["imu_samples"]
    print(f"insgps performance ({R['machine']}; load average {R['load_avg_start'][0]:.1f} -> "
          f"{R['load_avg_end'][0]:.1f})")
    mem = R["memory"]
    pre = (f"; {mem['prefault_mb']} MB touched first in {mem['prefault_s']:.0f} s, {mem['fresh_ms_per_mb_before']:.2f} "
           "ms/MB before" if "prefault_mb" in mem else "")
    print(describe(mem["fresh_ms_per_mb"]) + pre)
    print(f"1 h recording: {n} IMU samples, {d['input_bytes'] / 1e6:.1f} MB; medians, each run a fresh process")
    print()
    print(f"{'':34}{'total s':>9}{'read s':>8}{'run s':>8}{'write s':>9}{'target':>9}")
    d1, a1 = R["default_1core"], R["all_1core"]
    for label, x, kind in (("process default, 1 core (first)", d1["first"], "default"),
                           ("process default, 1 core (warm)", d1["warm"], "default"),
                           ("process default, 2 CPUs (first)", d["first"], "info"),
                           ("process default, 2 CPUs (warm)", d["warm"], "info"),
                           ("process all variants (first)", a["first"], "all"),
                           ("process all variants (warm)", a["warm"], "all"),
                           ("process all, 1 core (first)", a1["first"], "info_all"),
                           ("process all, 1 core (warm)", a1["warm"], "info_all"),
                           ("process default, zstd output", R["zstd"]["first"], "info")):
        tgt = TARGETS["process_all_s"] if kind in ("all", "info_all") else TARGETS["process_default_s"]
        verdict = ok(x["total_s"] < tgt) if not kind.startswith("info") else "(info)"
        print(f"{label:34}{x['total_s']:>9.3f}{x['read_s']:>8.3f}{x['run_s']:>8.3f}{x['write_s']:>9.3f}"
              f"{'< ' + str(tgt):>9} {verdict}")
    print("  the target of the default variant is on one core (the process pinned to one CPU: the"
          " variants run in turn); with 2 CPUs the variants of each input chunk run on two threads and"
          " the engine runs one chunk ahead of the writer, so run and write overlap (run s = engine"
          " thread time)")
    print(f"  each timed run writes a new output; writing over an existing one (warm) takes "
          f"{d1['replace']['total_s']:.3f} s (default, 1 core), {a['replace']['total_s']:.3f} s (all "
          f"variants): the OS frees the old file when it is replaced")
    print(f"  engine alone: prepare/alignment {e['prepare_s']:.3f} s, mechanization (ins_only) "
          f"{e['ins_only_s']:.3f} s, mechanization + filters (default) {e['default_s']:.3f} s "
          f"-> filters ~{e['default_s'] - e['ins_only_s']:.3f} s")
    print(f"  output {d['output_bytes'] / 1e6:.1f} MB with lz4, {R['zstd']['output_bytes'] / 1e6:.1f} MB with zstd-1; "
          f"imports {d['import_s']:.2f} s; `insgps process` CLI wall {R['cli_process_s']:.2f} s")
    print(f"floor (read_recording + rewrite every message, lz4): {fl['total_s']:.3f} s "
          f"(read {fl['read_s']:.3f}, write {fl['write_s']:.3f}); process/floor = "
          f"{d['first']['total_s'] / fl['total_s']:.1f}x first, {d['warm']['total_s'] / fl['total_s']:.1f}x warm")
    ing = R["ingest"]
    print(f"ingest 1 h BP3010 + NMEA: first call {ing['first_s']:.3f} s, warm {ing['warm_s']:.3f} s "
          f"(< {TARGETS['ingest_s']}) {ok(ing['first_s'] < TARGETS['ingest_s'])}; imports apart, as for "
          f"process: {ing['import_s']:.2f} s (numba's among them); `insgps ingest` CLI wall "
          f"{R['cli_ingest_s']:.2f} s")
    sc = R["scaling"]
    per_h = {k: sc[k]["first"]["total_s"] * 3600.0 / (sc[k]["imu_samples"] / 64.0) for k in sc}
    per_h_warm = {k: sc[k]["warm"]["total_s"] * 3600.0 / (sc[k]["imu_samples"] / 64.0) for k in sc}
    print("linear cost, process default, s per hour of data (each run one process): first call "
          + ", ".join(f"{k} {per_h[k]:.3f}" for k in ("10min", "1h", "6h") if k in per_h)
          + "; warm " + ", ".join(f"{k} {per_h_warm[k]:.3f}" for k in ("10min", "1h", "6h") if k in per_h_warm))
    hours = {k: sc[k]["imu_samples"] / 64.0 / 3600.0 for k in sc}
    if "6h" in per_h and "10min" in per_h:
        # cost = fixed + slope x hours: the slopes of the two steps must agree. The verdict is
        # on the warm runs: a first call adds numba's set-up and cache loading, a constant
        # whose run-to-run spread (~0.05 s) is a large part of the 10 min -> 1 h difference
        slopes = {}
        for label, key in (("first call", "first"), ("warm", "warm")):
            tot = {k: sc[k][key]["total_s"] for k in sc}
            s1 = (tot["1h"] - tot["10min"]) / (hours["1h"] - hours["10min"])
            s2 = (tot["6h"] - tot["1h"]) / (hours["6h"] - hours["1h"])
            slopes[key] = (s1, s2, tot["1h"] - s2 * hours["1h"])
        s1, s2, a = slopes["warm"]
        f1, f2, fa = slopes["first"]
        ratio = s2 / s1
        print(f"  marginal cost per hour, warm: 10min->1h {s1:.3f} s, 1h->6h {s2:.3f} s (ratio {ratio:.2f}; "
              f"linear within 25 %: {ok(0.75 < ratio < 1.25)}); fixed cost per run ~{a:.2f} s")
        print(f"  first call: 10min->1h {f1:.3f} s, 1h->6h {f2:.3f} s (ratio {f2 / f1:.2f}); fixed cost per "
              f"run ~{fa:.2f} s (numba set-up and cache loading, alignment)")
    if "mem_24h" in R:
        m = R["mem_24h"]
        bound = 1.5 * d["rss_mb"]
        print(f"peak memory (ru_maxrss): 1 h {d['rss_mb']:.0f} MB, 24 h {m['rss_mb']:.0f} MB "
              f"({m['imu_samples']} IMU samples, process {m['total_s']:.1f} s); the IMU is processed "
              f"window by window, result arrays live for one input chunk")
        print(f"  24 h < {TARGETS['peak_24h_mb']:.0f} MB: {ok(m['rss_mb'] < TARGETS['peak_24h_mb'])}; "
              f"24 h <= 1.5 x 1 h ({bound:.0f} MB): {ok(m['rss_mb'] <= bound)}")
    b = R["batch"]
    sp = b[1] / b[2]
    bf = R["batch_file_s"]
    print(f"batch 8 x 1 h: --jobs 1 {b[1]:.2f} s, --jobs 2 {b[2]:.2f} s, speed-up {sp:.2f}x "
          f"(>= {TARGETS['batch_speedup']}) {ok(sp >= TARGETS['batch_speedup'])}; median s per file in "
          f"its worker: {bf[1]:.2f} (jobs 1), {bf[2]:.2f} (jobs 2)")
    print(f"`insgps --help`: {R['help_s']:.3f} s (< {TARGETS['help_s']}) {ok(R['help_s'] < TARGETS['help_s'])}")


if __name__ == "__main__":
    sys.exit(main())
