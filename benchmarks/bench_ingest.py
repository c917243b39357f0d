"""Ingest rate: a one-hour BP3010 capture (230,400 frames at 64 Hz) plus its NMEA log into MCAP.

Builds the captures once (``simulate long-drive --duration 3600``), runs
:func:`pipeline.formats.ingest.ingest_captures` once to warm up (numba cache load, imports) and then
``--repeats`` times, and prints the median wall time of the whole ingest and of its parts
(BP3010 parse, NMEA parse, MCAP write = the rest), the frame rate and the byte rate.

Target (issue 3): < 1 s for the hour.

Run: ``uv run python benchmarks/bench_ingest.py [--repeats 5] [--duration 3600] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline import runtime  # noqa: E402

runtime.apply()  # tuned as an insgps process is (pipeline.runtime), before numpy and numba

TARGET_S = 1.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()

    from pipeline.formats.bp3010 import read_bp3010
    from pipeline.formats.ingest import ingest_captures
    from pipeline.formats.nmea import read_nmea
    from pipeline.sim.simulate import simulate_capture, write_captures

    with tempfile.TemporaryDirectory(prefix="insgps-bench-ingest-") as tmp:
        tmp = Path(tmp)
        sim = simulate_capture("long-drive", duration_s=a.duration, seed=0)
        files = write_captures(sim, tmp / "capture")
        out = tmp / "run.mcap"
        ingest_captures(imu=files["imu"], gps=files["nmea"], output=out)  # warm-up
        total, bp, nm = [], [], []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            read_bp3010(files["imu"])
            t1 = time.perf_counter()
            read_nmea(files["nmea"])
            t2 = time.perf_counter()
            ingest_captures(imu=files["imu"], gps=files["nmea"], output=out)
            t3 = time.perf_counter()
            bp.append(t1 - t0)
            nm.append(t2 - t1)
            total.append(t3 - t2)
        frames = sim.t_s.size
        imu_bytes = Path(files["imu"]).stat().st_size
        nmea_bytes = Path(files["nmea"]).stat().st_size
        med = statistics.median(total)
        res = {
            "frames": int(frames),
            "gps_epochs": int(sim.gps_t_s.size),
            "imu_bytes": imu_bytes,
            "nmea_bytes": nmea_bytes,
            "mcap_bytes": out.stat().st_size,
            "median_total_s": med,
            "median_bp3010_parse_s": statistics.median(bp),
            "median_nmea_parse_s": statistics.median(nm),
            "median_write_and_rest_s": med - statistics.median(bp) - statistics.median(nm),
            "runs_total_s": total,
            "frames_per_s": frames / med,
            "mb_per_s": (imu_bytes + nmea_bytes) / med / 1e6,
            "target_s": TARGET_S,
            "meets_target": med < TARGET_S,
        }
    if a.json:
        print(json.dumps(res))
        return
    print(f"ingest of {res['frames']} BP3010 frames ({imu_bytes / 1e6:.1f} MB) + {res['gps_epochs']} NMEA epochs "
          f"({nmea_bytes / 1e6:.2f} MB) -> {res['mcap_bytes'] / 1e6:.1f} MB MCAP")
    print(f"  median of {a.repeats}: {med:.3f} s  (BP3010 parse {res['median_bp3010_parse_s']:.3f} s, "
          f"NMEA parse {res['median_nmea_parse_s']:.3f} s, MCAP write + rest {res['median_write_and_rest_s']:.3f} s)")
    print(f"  {res['frames_per_s'] / 1e6:.2f} M frames/s, {res['mb_per_s']:.1f} MB/s; target < {TARGET_S} s: "
          f"{'met' if res['meets_target'] else 'NOT met'}")


if __name__ == "__main__":
    main()
