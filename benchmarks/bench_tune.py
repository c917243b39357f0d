"""Time of ``insgps tune`` on a 10-minute recording (target: <= 60 s on 2 cores).

Builds the input once (``simulate paper-drive --duration 600`` -> captures -> ingest), then
times :func:`pipeline.imu.tune.tune_recording` ``--repeats`` times in this process (the first run
loads numba's cache and is not counted) and prints the median, the filter runs and the
per-run time.

Run: ``uv run python benchmarks/bench_tune.py [--repeats 3] [--duration 600]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TARGET_S = 60.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=600.0)
    a = ap.parse_args(argv)
    from pipeline.sim.demo import _ingest
    from pipeline.sim.simulate import simulate_capture, write_captures
    from pipeline.imu.tune import tune_recording

    with tempfile.TemporaryDirectory(prefix="insgps-bench-tune-") as tmp:
        work = Path(tmp)
        sim = simulate_capture("paper-drive", duration_s=a.duration, seed=0)
        files = write_captures(sim, work / "capture")
        rec = work / "run.mcap"
        _ingest(work / "capture", files, rec)
        tune_recording(rec)  # numba's cache
        times, runs = [], 0
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            res = tune_recording(rec)
            times.append(time.perf_counter() - t0)
            runs = res.runs
    med = statistics.median(times)
    print(f"tune of {a.duration:.0f} s of data: median {med:.2f} s over {a.repeats} runs "
          f"(min {min(times):.2f}, max {max(times):.2f}); {runs} filter runs, {med / max(runs, 1):.3f} s per run; "
          f"target <= {TARGET_S:.0f} s: {'met' if med <= TARGET_S else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
