"""A consumer-MEMS car whose IMU is not on the rear axle: does the default processing find
where the non-holonomic constraint holds?

A car does not slip sideways at its rear axle; an IMU ahead of it (under the dashboard) or
behind it (in the boot) slides sideways at ``omega_z * d`` in every turn, which a constraint
at the IMU reads as a violation. For each seed a simulated ``long-drive`` and a
``figure-eight`` (``consumer`` IMU profile) are written as a user's files (IMU CSV in GPS
seconds of week, RTK NMEA at 1 Hz with five 30 s outages, :mod:`logger_timing`'s writer),
with the IMU on the axle, 1.5 m ahead of it, and 1.0 m behind and 0.4 m above it; each is
ingested and processed with no configuration and no option, and scored against the
simulator's truth: the RMS over the outages of the maximum horizontal error, and the point
the processing found (event ``nhc_point``). ``--no-estimate`` processes the same files with
``estimate_mounting = false`` (the constraint at the IMU) for comparison.

Run: ``uv run python benchmarks/car_nhc_point.py [--seeds 1,2,3] [--no-estimate]``.
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import logger_timing as lt  # noqa: E402

from pipeline import runtime  # noqa: E402

#: (name, IMU position from the rear axle centre in body axes, m)
PLACES = [("on the axle", None), ("1.5 m ahead", (1.5, 0.0, 0.0)), ("1.0 m behind, 0.4 m up", (-1.0, 0.0, -0.4))]
DRIVES = [("long-drive", 900.0), ("figure-eight", 900.0)]


def one(scenario: str, duration_s: float, seed: int, at, work: Path, estimate: bool) -> dict:
    from navcore.sim.simulate import simulate
    from pipeline.formats.ingest import ingest_captures
    from pipeline.processing.process import process_recording
    from pipeline.tables.frames import read_frame

    sim = simulate(scenario, duration_s=duration_s, seed=seed, imu_profile="consumer", outages=[],
                   imu_from_point_m=at)
    csv, nmea = lt.write_files(sim, 0.0, 0.0, work, seed)
    rec, nav = work / "r.mcap", work / "n.mcap"
    ingest_captures(imu=csv, gps=nmea, output=rec)
    cfg = None
    if not estimate:
        cfg = work / "c.toml"
        cfg.write_text("[filter]\nestimate_mounting = false\n")
    res = process_recording(rec, nav, config_path=cfg)
    name = res.variants[0].name
    _tn, _e, mx = lt.horizontal_errors(sim, nav, name)
    ev = read_frame(str(nav), f"/nav/{name}/events")
    msg = dict(zip(ev["name"].to_list(), ev["message"].to_list())).get(f"{name}/nhc_point", "")
    m = re.search(r"at ([-+][\d.]+) \+- ([\d.]+) m forward of the IMU .*: applied", msg)
    return {"rms_max_h_m": float(np.sqrt(np.mean(np.square(mx)))), "rejected": int(res.variants[0].fixes_rejected),
            "forward_m": float(m.group(1)) if m else 0.0, "variant": name}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--no-estimate", action="store_true", help="Process with estimate_mounting = false as well.")
    a = ap.parse_args(argv)
    runtime.apply()
    seeds = [int(s) for s in a.seeds.split(",")]
    modes = [True, False] if a.no_estimate else [True]
    rows = {}
    with tempfile.TemporaryDirectory(prefix="insgps-nhc-point-") as tmp:
        for sc, dur in DRIVES:
            for place, at in PLACES:
                for est in modes:
                    for s in seeds:
                        print(f"{sc} seed {s}: IMU {place}{'' if est else ', not estimated'} ...", file=sys.stderr)
                        w = Path(tmp) / f"{sc}_{s}_{place.replace(' ', '_')}_{est}"
                        w.mkdir()
                        rows[(sc, place, est, s)] = one(sc, dur, s, at, w, est)
    print(f"\nconsumer-MEMS car, RTK NMEA 1 Hz, 5 x 30 s outages, seeds {seeds}; default processing "
          f"({next(iter(rows.values()))['variant']}); medians over the seeds")
    print(f"{'drive':>13} {'IMU':>24} {'point':>10} | {'rms max H m':>11} {'x on axle':>9} {'rejected':>8} | "
          f"{'forward found (truth)':>24}")
    for sc, _dur in DRIVES:
        base = statistics.median([rows[(sc, PLACES[0][0], True, s)]["rms_max_h_m"] for s in seeds])
        for place, at in PLACES:
            for est in modes:
                r = [rows[(sc, place, est, s)] for s in seeds]
                med = statistics.median([x["rms_max_h_m"] for x in r])
                found = ", ".join(f"{x['forward_m']:+.2f}" for x in r)
                truth = -at[0] if at else 0.0
                print(f"{sc:>13} {place:>24} {'estimated' if est else 'at IMU':>10} | {med:11.2f} {med / base:9.2f} "
                      f"{sum(x['rejected'] for x in r):8d} | {found} ({truth:+.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
