"""Allan analysis cost for a 6 h, 64 Hz static recording (1,382,400 samples x 6 axes).

Prints median wall times over repeats (after a warm-up that compiles / loads the numba
cache) and the peak traced memory (tracemalloc, numpy allocations included) of the analysis
step, plus the process's peak RSS.

    uv run python benchmarks/bench_allan.py [--hours 6] [--repeats 3]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import tempfile
import time
import tracemalloc
from pathlib import Path

from pipeline import runtime

runtime.apply()  # tuned as an insgps process is (pipeline.runtime), before numpy and numba

import numpy as np  # noqa: E402

from navcore.imu.allan import allan_deviation, fit_allan_terms  # noqa: E402
from navcore.imu.profiles import get_profile  # noqa: E402
from navcore.imu.noise import imu_noise  # noqa: E402

DT_S = 1.0 / 64.0


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=6.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--capture", action="store_true", help="also time the CLI path on a .bp3010 capture")
    a = ap.parse_args()
    n = int(a.hours * 3600 * 64)
    profile = get_profile("table2")

    imu_noise(1000, DT_S, profile, np.random.default_rng(0))  # warm-up
    t_gen = median_time(lambda: imu_noise(n, DT_S, profile, np.random.default_rng(1)), a.repeats)
    dth, dv = imu_noise(n, DT_S, profile, np.random.default_rng(1))
    print(f"{a.hours:g} h at 64 Hz: {n} samples x 6 axes")
    print(f"noise synthesis (table2, 6 axes): {t_gen:.3f} s median")

    def analysis(taus):
        for data in (dth, dv):
            for i in range(3):
                fit_allan_terms(allan_deviation(data[:, i], DT_S, taus=taus))

    analysis("octave")  # warm-up (numba cache)
    for taus in ("octave", "decade"):
        t = median_time(lambda: analysis(taus), a.repeats)
        tracemalloc.start()
        analysis(taus)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        print(f"Allan deviation + five-term fit, 6 axes, taus={taus}: {t:.3f} s median, "
              f"peak traced memory {peak / 2**20:.1f} MiB (input arrays {2 * dth.nbytes / 2**20:.0f} MiB not counted)")

    if a.capture:
        from pipeline.imu.allan_report import analyze, load_imu_series
        from pipeline.formats.bp3010 import encode_bp3010
        from schemas.bp3010 import LAYOUT

        lsb = np.concatenate([LAYOUT.gyro_lsb_rad, LAYOUT.accel_lsb_m_per_s])
        inc = np.column_stack([dth, dv])
        inc[:, 5] -= 9.80665 * DT_S
        counts = np.diff(np.vstack([np.zeros(6), np.rint(np.cumsum(inc, axis=0) / lsb)]), axis=0).astype(np.int16)
        with tempfile.TemporaryDirectory() as d:
            cap = Path(d) / "static.bp3010"
            cap.write_bytes(encode_bp3010(np.arange(n), counts, np.zeros(n, np.uint8)))
            t = median_time(lambda: analyze(load_imu_series(cap)), a.repeats)
            print(f"capture -> report (parse {cap.stat().st_size / 1e6:.0f} MB .bp3010, checks, decade fit): {t:.3f} s median")
    print(f"peak RSS of this process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
