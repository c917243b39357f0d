"""End-to-end time of ``insgps process`` on one hour of 64 Hz data.

Builds the input once: ``simulate long-drive --duration 3600`` -> captures -> ``ingest`` ->
``long-drive.mcap`` (230,400 IMU samples, 3,600 GPS epochs). Then runs
:func:`pipeline.processing.process.process_recording` (one warm-up run first, so numba's cache is
loaded and not counted) ``--repeats`` times for the default variants
(``combined_constrained`` + ``ins_only``) and for ``--variants all``, and prints the median
of the total and of each phase (read + decode, mechanization + filters, encode + write)
and the output/input size ratio. Also one cold ``insgps process`` subprocess (import,
cache load and run, as a user sees it).

Targets (performance issue): default < 1.0 s, all variants < 2.5 s.

Run: ``uv run python benchmarks/bench_process.py [--repeats 5] [--duration 3600] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline import runtime  # noqa: E402

runtime.apply()  # tuned as an insgps process is (pipeline.runtime), before numpy and numba

TARGETS_S = {"default": 1.0, "all": 2.5}


def build_input(workdir: Path, duration_s: float, seed: int = 0) -> Path:
    """Simulate, write the captures and ingest them; return the recording path."""
    from pipeline.sim.demo import _ingest
    from pipeline.sim.simulate import simulate_capture, write_captures

    sim = simulate_capture("long-drive", duration_s=duration_s, seed=seed)
    files = write_captures(sim, workdir / "capture")
    rec = workdir / "long-drive.mcap"
    _ingest(workdir / "capture", files, rec)
    return rec


def bench(rec: Path, out: Path, variants: str | None, repeats: int) -> dict:
    from pipeline.processing.process import process_recording

    process_recording(rec, out, variants=variants)  # warm-up: numba cache load
    runs = [process_recording(rec, out, variants=variants) for _ in range(repeats)]
    med = {k: statistics.median(r.timing[k] for r in runs) for k in ("read_s", "run_s", "write_s", "total_s")}
    last = runs[-1]
    return {
        "variants": [v.name for v in last.variants],
        "median_s": med,
        "runs_total_s": [r.timing["total_s"] for r in runs],
        "input_bytes": last.input_bytes,
        "output_bytes": last.output_bytes,
        "size_ratio": last.output_bytes / last.input_bytes,
        "imu_samples": last.imu_samples,
    }


def cold_cli(rec: Path, out: Path) -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pipeline.cli.app", "process", str(rec), "-o", str(out), "--json"],
                   check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-process-") as tmp:
        tmp = Path(tmp)
        t = time.perf_counter()
        rec = build_input(tmp, args.duration)
        build_s = time.perf_counter() - t
        res = {"duration_s": args.duration, "build_input_s": build_s, "load_avg": os.getloadavg(),
               "cpus": os.cpu_count()}
        res["default"] = bench(rec, tmp / "default.nav.mcap", None, args.repeats)
        res["all"] = bench(rec, tmp / "all.nav.mcap", "all", args.repeats)
        res["cold_cli_default_s"] = cold_cli(rec, tmp / "cold.nav.mcap")
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"insgps process, {args.duration:.0f} s of 64 Hz data ({res['default']['imu_samples']} IMU samples), "
          f"median of {args.repeats} (load average {res['load_avg'][0]:.1f} on {res['cpus']} CPUs)")
    print(f"{'variants':<10}{'total s':>9}{'read s':>9}{'run s':>9}{'write s':>9}{'out/in':>8}{'target s':>10}")
    for key in ("default", "all"):
        r = res[key]
        m = r["median_s"]
        ok = "ok" if m["total_s"] < TARGETS_S[key] else "MISSED"
        print(f"{key:<10}{m['total_s']:>9.3f}{m['read_s']:>9.3f}{m['run_s']:>9.3f}{m['write_s']:>9.3f}"
              f"{r['size_ratio']:>8.2f}{TARGETS_S[key]:>8.1f} {ok}")
    print(f"default variants: {', '.join(res['default']['variants'])}")
    print(f"input {res['default']['input_bytes'] / 1e6:.1f} MB; output default "
          f"{res['default']['output_bytes'] / 1e6:.1f} MB, all {res['all']['output_bytes'] / 1e6:.1f} MB")
    print(f"cold `insgps process` subprocess (imports + cache load + run): {res['cold_cli_default_s']:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
