"""Median wall and CPU time of every filter variant through the engine on one hour of 64 Hz
data (simulated long drive, 230,400 IMU samples), after compilation (the first call, which
loads or compiles the numba kernels, is timed apart). CPU time is the figure to compare on a
shared machine.

    uv run python benchmarks/bench_engine.py [--repeat 5]
"""

import argparse
import time

from pipeline import runtime

runtime.apply()  # tuned as an insgps process is (pipeline.runtime), before numpy and numba

import numpy as np  # noqa: E402

from navcore.engine.engine import run_prepared  # noqa: E402
from navcore.engine.prepare import prepare  # noqa: E402
from navcore.filters.config import FilterConfig  # noqa: E402
from navcore.sim.simulate import simulate  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--duration", type=float, default=3600.0)
    args = ap.parse_args()
    s = simulate("long-drive", duration_s=args.duration, seed=0)
    c = FilterConfig.from_profile()
    t0 = time.perf_counter()
    prep = prepare(s.imu_data(), s.gps_data(), c)
    t_prep = time.perf_counter() - t0
    print(f"{len(s.t_s)} IMU samples; prepare (calibration, alignment, rest detection): {t_prep:.3f} s")
    for name in ("ins_only", "feedback", "combined", "combined_constrained", "ekf15", "smoother"):
        t0 = time.perf_counter()
        run_prepared(name, prep)  # compile / load the cache
        t_first = time.perf_counter() - t0
        times, cpu = [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            c0 = time.process_time()
            run_prepared(name, prep)
            cpu.append(time.process_time() - c0)
            times.append(time.perf_counter() - t0)
        med = float(np.median(times))
        print(f"{name:22s} wall median {med:.3f} s, CPU median {np.median(cpu):.3f} s "
              f"({med / len(s.t_s) * 1e6:.2f} us/sample); first call {t_first:.2f} s")


if __name__ == "__main__":
    main()
