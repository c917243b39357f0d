"""Benchmark of the simulator (navcore.sim.simulate) and of writing the captures (pipeline.sim.simulate).

Prints the compile cost (first call in a fresh process with an empty numba cache, then in a
second process reusing the cache), the median of 5 runs of ``simulate("paper-drive")``, the
cost per IMU sample and per hour of 64 Hz data (from a 1 h ``static`` run, which costs the
same per sample as a drive), and the time to write the paper drive's captures.

Run: ``uv run python benchmarks/bench_sim.py`` (``--json`` for one JSON object).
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

RUNS = 5

_FIRST_CALL = (
    "from pipeline import runtime; runtime.apply(); "  # tuned as an insgps process is
    "import time; t = time.perf_counter(); from navcore.sim.simulate import simulate; "
    "simulate('straight', duration_s=60.0); print(time.perf_counter() - t)"
)


def _first_call_s(cache_dir: str) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    out = subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env, check=True, capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def _median(f, runs=RUNS) -> float:
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from pipeline import runtime

    runtime.apply()  # tuned as an insgps process is (pipeline.runtime), before numpy and numba
    from navcore.sim.simulate import simulate
    from pipeline.sim.simulate import simulate_capture, write_captures

    with tempfile.TemporaryDirectory() as cache:
        cold = _first_call_s(cache)
        warm = _first_call_s(cache)
    simulate("straight", duration_s=60.0)
    paper = _median(lambda: simulate("paper-drive"))
    hour = _median(lambda: simulate("static", duration_s=3600.0), runs=3)
    res = simulate_capture("paper-drive")
    with tempfile.TemporaryDirectory() as d:
        write = _median(lambda: write_captures(res, d))
    n_hour = 3600 * 64
    fig = {
        "first_call_empty_cache_s": cold,
        "first_call_warm_cache_s": warm,
        "paper_drive_simulate_s": paper,
        "paper_drive_samples": res.n_samples,
        "us_per_sample": hour / n_hour * 1e6,
        "s_per_hour_64hz": hour,
        "paper_drive_write_captures_s": write,
    }
    if args.json:
        print(json.dumps(fig, indent=2))
        return
    print(f"compile: first call {cold:.2f} s with an empty numba cache, {warm:.2f} s with the cache")
    print(f"simulate('paper-drive'): median {paper:.3f} s for {res.n_samples} samples (780 s at 64 Hz)")
    print(f"per IMU sample: {fig['us_per_sample']:.2f} us (16 quadrature nodes); 1 h of 64 Hz data: {hour:.2f} s")
    print(f"write_captures(paper drive): median {write:.3f} s")


if __name__ == "__main__":
    main()
