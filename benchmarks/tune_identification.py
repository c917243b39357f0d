"""How well ``insgps tune`` identifies a noise model it is not told: simulated drives of IMUs
whose noise is known.

For each IMU profile of the simulator (``table2``: the paper's Table II; ``datasheet``;
``consumer``: consumer MEMS with engine vibration, 1 deg/s and 0.3 m/s^2 turn-on biases and
1 % scale factors) and each seed, a drive (``--scenario``: ``paper-drive``, whose length is
fixed at 780 s by its segment list, or ``long-drive`` of ``--duration`` s) is
written as raw captures, ingested as a user would, and tuned (:func:`pipeline.imu.tune.tune_recording`,
starting from the defaults the recording gets). Printed per profile, the median over seeds:

* tuned / true of each noise term the tune sets (gyro and accelerometer white noise,
  gyro and accelerometer bias instability; the mean over the axes where the profile has the
  term), against the target
  "within 30 %" (a ratio in 0.7-1.3); the true value is the profile's
  (:meth:`navcore.filters.config.FilterConfig.from_profile`), and where the tune left a term
  at its starting value the row says so (its source);
* rest/true: the same ratio for the rest's own figure (:func:`pipeline.imu.tune.static_allan`:
  the white noise from the PSD floor, the bias instability from the Allan fit; "n/r" where
  the rest resolves the term on no axis): what the static stage identifies, before the
  in-motion stages scale it;
* the held-out drift (RMS over the tune's own cross-validation windows of the maximum
  horizontal error, GNSS withheld) with the starting, the tuned and the true configuration,
  and tuned / true against the target 1.2: the ratio of the medians over the seeds, and the
  ratio on each drive (the tuned and the true configuration on the same recording) with
  its median.

Run: ``uv run python benchmarks/tune_identification.py [--profiles table2,datasheet,consumer]
[--seeds 0,1,2] [--scenario paper-drive|long-drive] [--duration S] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline import runtime  # noqa: E402

TERMS = ("gyro_white", "accel_white", "gyro_bias", "accel_bias")
RATIO_TARGET = (0.7, 1.3)
DRIFT_TARGET = 1.2


def one(profile: str, seed: int, scenario: str, duration: float | None, work: Path) -> dict:
    from navcore.engine.prepare import prepare
    from navcore.filters.config import FilterConfig
    from pipeline.formats.ingest import ingest_captures
    from pipeline.imu import tune
    from pipeline.processing.config import _filter_config, load_config
    from pipeline.processing.inputs import read_engine_inputs
    from pipeline.sim.simulate import simulate_capture, write_captures

    sim = simulate_capture(scenario, duration_s=duration, seed=seed, imu_profile=profile, outages=[])
    files = write_captures(sim, work / f"{profile}-{seed}")
    rec = work / f"{profile}-{seed}.mcap"
    ingest_captures(imu=files["imu"], gps=files["nmea"], output=rec)
    doc, _ = load_config(None)
    inputs, recording = read_engine_inputs(rec, doc)
    start = _filter_config(doc, None, recording.metadata)
    prep = prepare(inputs.imu, inputs.gps, start, inputs.mounting)
    res = tune.tune_prepared(prep)
    # the tuned configuration as a user gets it: the written config read back by process --config
    cfg_path = work / f"{profile}-{seed}.toml"
    cfg_path.write_text(tune.config_toml(res))
    tdoc, _ = load_config(cfg_path)
    tuned = _filter_config(tdoc, cfg_path, recording.metadata)
    true = FilterConfig.from_profile(profile)
    out = {"sources": {p: res.sources.get(tune._KEYS[p], "?") for p in TERMS}}
    for p in TERMS:
        key = tune._KEYS[p]
        # over the axes where the profile has the term (the paper's Table II leaves some out)
        t = np.broadcast_to(np.asarray(getattr(true, key), dtype=float), (3,))
        has = t > 0
        for label, cfg in (("", tuned), ("_start", start)):
            v = np.broadcast_to(np.asarray(getattr(cfg, key), dtype=float), (3,))
            out[p + label] = float(np.mean(v[has] / t[has])) if has.any() else float("nan")
    static = tune.static_allan(prep)
    for p in TERMS:
        t = np.broadcast_to(np.asarray(getattr(true, tune._KEYS[p]), dtype=float), (3,))
        v = np.asarray(static.get(p, [np.nan] * 3), dtype=float)
        ok = (t > 0) & np.isfinite(v)
        out[p + "_rest"] = float(np.mean(v[ok] / t[ok])) if ok.any() else float("nan")
    runner = tune._Runner(prep, None, lambda *a: None)
    for label, cfg in (("start", start), ("tuned", tuned), ("true", true)):
        runner.base = cfg
        out["drift_" + label] = runner.held_out({}, res.windows)["cv_rms_max_h_m"] if res.windows else float("nan")
    out["windows"] = len(res.windows)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profiles", default="table2,datasheet,consumer")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--scenario", default="paper-drive", choices=("paper-drive", "long-drive"))
    ap.add_argument("--duration", type=float, default=None,
                    help="long-drive only (s; default 3600); the paper-drive's length is fixed (780 s)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.scenario == "paper-drive" and a.duration is not None:
        ap.error("--duration applies to --scenario long-drive (the paper-drive is 780 s)")
    from navcore.sim.scenarios import scenario_segments

    length = sum(s.duration_s for s in scenario_segments(a.scenario, a.duration))
    runtime.apply()
    seeds = [int(s) for s in a.seeds.split(",")]
    report = {}
    with tempfile.TemporaryDirectory(prefix="insgps-tune-ident-") as tmp:
        for profile in a.profiles.split(","):
            rows = []
            for s in seeds:
                print(f"{profile} seed {s} ...", file=sys.stderr)
                rows.append(one(profile, s, a.scenario, a.duration, Path(tmp)))
            med = {k: statistics.median([r[k] for r in rows]) for k in rows[0]
                   if k != "sources" and not k.endswith("_rest")}
            report[profile] = {"median": med, "runs": rows}
            print(f"\n{profile} ({len(seeds)} seeds, {a.scenario} {length:.0f} s, median; {med['windows']:.0f} held-out windows)")
            for p in TERMS:
                ok = RATIO_TARGET[0] <= med[p] <= RATIO_TARGET[1]
                srcs = sorted({r["sources"][p] for r in rows})
                rest = [r[p + "_rest"] for r in rows if np.isfinite(r[p + "_rest"])]
                rest_s = f"{statistics.median(rest):6.3f}" if rest else "   n/r"
                print(f"  {p:12s} tuned/true {med[p]:6.3f}  (start/true {med[p + '_start']:6.3f}, rest/true {rest_s})  "
                      f"{'met' if ok else 'NOT met'}  [{'; '.join(s[:60] for s in srcs)}]")
            ratio = med["drift_tuned"] / med["drift_true"] if med["drift_true"] > 0 else float("nan")
            paired = [r["drift_tuned"] / r["drift_true"] for r in rows if r["drift_true"] > 0]
            pr = statistics.median(paired) if paired else float("nan")
            report[profile]["paired_drift_ratios"] = paired
            print(f"  held-out drift: start {med['drift_start']:.2f} m, tuned {med['drift_tuned']:.2f} m, "
                  f"true {med['drift_true']:.2f} m; tuned/true of the medians {ratio:.2f} "
                  f"({'met' if ratio <= DRIFT_TARGET else 'NOT met'}, target <= {DRIFT_TARGET}); "
                  f"per drive {', '.join(f'{x:.2f}' for x in paired)}, median {pr:.2f} "
                  f"({'met' if pr <= DRIFT_TARGET else 'NOT met'})")
    if a.json:
        print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
