"""Consistency of the filters' position sigma through long GPS outages.

For each IMU profile and outage length, a simulated ``long-drive`` (known truth, fixed
seeds) loses GPS from 150 s for ``L`` s and keeps it 150 s after. Over the outage (the
solution sampled at 1 Hz, truth interpolated) and per axis N, E, D it prints:

* ``in3s``: fraction of epochs with ``|e| <= 3 sigma`` (a consistent Gaussian filter: 0.997);
* ``med|e|/s``, ``max|e|/s``: median and maximum of the normalized error ``|e| / sigma``
  (consistent: about 0.67 and rarely above 3-4);
* ``end e``, ``end s``: error and sigma at the end of the outage (m).

Each figure is the median over the seeds. The variants are the ones with a full
covariance through the outage: ``combined_constrained`` (the paper's filters with the
virtual measurements), ``ekf15`` and ``smoother``.

Run: ``uv run python benchmarks/outage_consistency.py [--lengths 60,400,3600]
[--profiles table2,datasheet] [--seeds 11,12] [--variants combined_constrained,ekf15,smoother]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline import runtime  # noqa: E402

runtime.apply()  # tuned as an insgps process is (pipeline.runtime), before numpy and numba

from navcore.engine.engine import run_variants  # noqa: E402
from navcore.filters.config import FilterConfig  # noqa: E402
from navcore.metrics import TruthTrack, interpolate_truth, position_error_ned  # noqa: E402
from navcore.sim.simulate import simulate  # noqa: E402

START_S = 150.0
AFTER_S = 150.0
AXES = "NED"


def outage_figures(nav, truth: TruthTrack, a: float, b: float) -> np.ndarray:
    """(3 axes, 5) figures of one solution over the outage ``[a, b]`` (module doc order:
    in3s, median |e|/s, max |e|/s, end error, end sigma)."""
    t1 = np.arange(np.ceil(a), np.floor(b) + 1e-9, 1.0)
    rows = np.clip(np.searchsorted(nav.t_s, t1), 0, len(nav.t_s) - 1)
    tr = interpolate_truth(truth, nav.t_s[rows])
    e = position_error_ned(nav.lat_rad[rows], nav.lon_rad[rows], nav.height_m[rows], tr)
    s = nav.sigma_pos_ned_m[rows]
    r = np.abs(e) / s
    out = np.empty((3, 5))
    out[:, 0] = np.mean(r <= 3.0, axis=0)
    out[:, 1] = np.median(r, axis=0)
    out[:, 2] = np.max(r, axis=0)
    out[:, 3] = np.abs(e[-1])
    out[:, 4] = s[-1]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lengths", default="60,400,3600")
    ap.add_argument("--profiles", default="table2,datasheet")
    ap.add_argument("--seeds", default="11,12")
    ap.add_argument("--variants", default="combined_constrained,ekf15,smoother")
    args = ap.parse_args()
    lengths = [float(x) for x in args.lengths.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    variants = args.variants.split(",")
    for prof in args.profiles.split(","):
        cfg = FilterConfig.from_profile(prof)
        for L in lengths:
            a, b = START_S, START_S + L
            figs = {v: [] for v in variants}
            t0 = time.perf_counter()
            for seed in seeds:
                sim = simulate("long-drive", duration_s=b + AFTER_S, seed=seed, imu_profile=prof,
                               outages=[(a, b)])
                res = run_variants(variants, sim.imu_data(), sim.gps_data(), cfg)
                truth = TruthTrack(sim.truth_t_s, sim.truth_lat, sim.truth_lon, sim.truth_h)
                for v in variants:
                    figs[v].append(outage_figures(res[v].nav, truth, a, b))
            wall = time.perf_counter() - t0
            print(f"\n== profile {prof}, {L:.0f} s outage, seeds {seeds} (median over seeds; "
                  f"{wall:.0f} s) ==")
            print(f"{'variant':<22}{'axis':>5}{'in3s':>7}{'med|e|/s':>10}{'max|e|/s':>10}"
                  f"{'end e m':>10}{'end s m':>10}")
            for v in variants:
                m = np.median(np.array(figs[v]), axis=0)
                for i, ax in enumerate(AXES):
                    f = m[i]
                    print(f"{v if i == 0 else '':<22}{ax:>5}{f[0]:>7.3f}{f[1]:>10.2f}{f[2]:>10.2f}"
                          f"{f[3]:>10.1f}{f[4]:>10.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
