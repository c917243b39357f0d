"""Rerun logging cost and .rrd size per hour of recording.

Builds (once, in --workdir) a simulated long drive of --hours hours, ingests and processes it
with the default variants, then times :func:`pipeline.view.rerun_view.write_rrd` on the processed
recording in this (warm) process: the frames are read once beforehand, so the figure is the
logging + saving cost alone. Prints the median of --repeat runs, the .rrd size and both per
hour of data, and whether the target (1 h logged in under 0.5 s) is met.

    uv run python benchmarks/bench_rerun.py [--hours 1] [--repeat 5] [--variants all]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

TARGET_S_PER_HOUR = 0.5


def build(workdir: Path, hours: float, variants: str) -> Path:
    from pipeline.formats.ingest import ingest_captures
    from pipeline.processing.process import process_recording
    from pipeline.sim.simulate import simulate_capture, write_captures

    tag = f"{hours:g}h-{variants.replace(',', '+')}"
    out = workdir / f"drive-{tag}.nav.mcap"
    if out.exists():
        return out
    cap = workdir / f"capture-{hours:g}h"
    if not (cap / "imu.bp3010").exists():
        res = simulate_capture("long-drive", duration_s=hours * 3600.0, seed=1)
        write_captures(res, cap)
    rec = workdir / f"drive-{hours:g}h.mcap"
    if not rec.exists():
        ingest_captures(cap / "imu.bp3010", [cap / "gps.nmea"], rec)
    process_recording(rec, out, variants=variants)
    return out


def main() -> None:
    from pipeline import runtime

    runtime.apply()  # tuned as an insgps process is (pipeline.runtime), before numpy and numba
    ap = argparse.ArgumentParser(description="Rerun logging cost per hour of recording")
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--variants", default="combined_constrained,ins_only")
    ap.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "insgps-bench")
    args = ap.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)

    from pipeline.tables.frames import read_frames
    from pipeline.view.rerun_view import write_rrd

    processed = build(args.workdir, args.hours, args.variants)
    frames = read_frames(processed)
    rrd = args.workdir / "bench.rrd"
    write_rrd(processed, rrd, frames=frames)  # warm-up: imports, first-call costs
    times, size = [], 0
    for _ in range(args.repeat):
        t = time.perf_counter()
        s = write_rrd(processed, rrd, frames=frames)
        times.append(time.perf_counter() - t)
        size = s.size_bytes
    med = statistics.median(times)
    per_h = med / args.hours
    print(f"recording: {processed.name} ({args.hours:g} h, variants {args.variants})")
    print(f"write_rrd: median {med:.3f} s of {args.repeat} (min {min(times):.3f}, max {max(times):.3f})")
    print(f"per hour of data: {per_h:.3f} s   target < {TARGET_S_PER_HOUR} s: {'met' if per_h < TARGET_S_PER_HOUR else 'NOT met'}")
    print(f".rrd size: {size / 1e6:.1f} MB, {size / 1e6 / args.hours:.1f} MB per hour")


if __name__ == "__main__":
    main()
