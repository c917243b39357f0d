"""Accuracy of every variant on the simulated paper drive (both IMU profiles, several seeds).

Prints, per profile and variant, the median over seeds of the figures of ``insgps
evaluate`` and checks the targets of the project:

* ``combined_constrained`` max horizontal error in the 100 s outage <= 1/2 of ``feedback``'s
  (the paper's Figure 14 claim made numeric);
* ``smoother`` <= 1/4 of ``feedback``'s;
* ``within_3sigma`` >= 0.95 for ``ekf15``;
* roll and pitch RMS < 0.5 deg with the ``table2`` profile (every variant).

Run: ``uv run python benchmarks/accuracy.py [--seeds 0,1,2,3,4] [--profiles table2,datasheet]
[--scale-factor-states]`` (the last adds the scale-factor states to ``ekf15`` / ``smoother``).
Figures are evaluated after the initial rest period (the alignment, 60 s). ``in 3sig`` is
the horizontal containment of ``insgps evaluate``; ``vert 3sig`` the fraction of 1 Hz
epochs with the vertical error within 3 sigma.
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
from navcore.engine.nav_types import VARIANTS  # noqa: E402
from navcore.sim.simulate import simulate  # noqa: E402
from pipeline.processing.evaluate import metrics_for_results  # noqa: E402

ALIGN_S = 60.0


def run_one(profile: str, seed: int, scale_states: bool = False):
    sim = simulate("paper-drive", seed=seed, imu_profile=profile)
    cfg = FilterConfig.from_profile(profile, scale_factor_states=scale_states)
    t0 = time.perf_counter()
    res = run_variants(list(VARIANTS), sim.imu_data(), sim.gps_data(), cfg)
    wall = time.perf_counter() - t0
    tr = TruthTrack(sim.truth_t_s, sim.truth_lat, sim.truth_lon, sim.truth_h, sim.truth_vel_n,
                    np.column_stack([sim.truth_roll, sim.truth_pitch, sim.truth_yaw]))
    ms = metrics_for_results(res, tr, outages=list(sim.outages), t_start_s=ALIGN_S)
    vert = {v: vertical_within_3sigma(r.nav, tr) for v, r in res.items()}
    return ms, wall, vert


def vertical_within_3sigma(nav, truth: TruthTrack) -> float:
    """Fraction of 1 Hz epochs after the alignment with ``|e_D| <= 3 sigma_D`` (NaN when the
    variant reports no vertical sigma)."""
    t1 = np.arange(np.ceil(max(ALIGN_S, nav.t_s[0])), nav.t_s[-1], 1.0)
    rows = np.searchsorted(nav.t_s, t1)
    s = nav.sigma_pos_ned_m[rows, 2]
    ok = np.isfinite(s) & (s > 0)
    if not ok.any():
        return float("nan")
    e = position_error_ned(nav.lat_rad[rows], nav.lon_rad[rows], nav.height_m[rows],
                           interpolate_truth(truth, nav.t_s[rows]))[:, 2]
    return float(np.mean(np.abs(e[ok]) <= 3.0 * s[ok]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--scale-factor-states", action="store_true")
    ap.add_argument("--profiles", default="table2,datasheet")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    profiles = args.profiles.split(",")
    all_ok = True
    for prof in profiles:
        rows = {v: [] for v in VARIANTS}
        walls = []
        for seed in seeds:
            ms, wall, vert = run_one(prof, seed, args.scale_factor_states)
            walls.append(wall)
            for v in VARIANTS:
                m = ms[v]
                o = m.outages[0] if m.outages else None
                rows[v].append([
                    m.horizontal_rms_m, m.vertical_rms_m, np.rad2deg(m.heading_rms_rad),
                    np.rad2deg(m.roll_rms_rad), np.rad2deg(m.pitch_rms_rad), m.within_3sigma,
                    o.max_horizontal_m if o else np.nan, o.end_horizontal_m if o else np.nan,
                    vert[v],
                ])
        print(f"\n== profile {prof}{' (EKF with scale-factor states)' if args.scale_factor_states else ''}, "
              f"seeds {seeds}: median over seeds "
              f"(all variants: median {np.median(walls):.1f} s per run) ==")
        print(f"{'variant':<22}{'horiz RMS m':>12}{'vert RMS m':>11}{'heading deg':>12}"
              f"{'roll deg':>9}{'pitch deg':>10}{'in 3sig':>8}{'outage max m':>13}{'outage end m':>13}"
              f"{'vert 3sig':>10}")
        med = {}
        for v in VARIANTS:
            a = np.array(rows[v], dtype=float)
            med[v] = np.nanmedian(a, axis=0)
            r = med[v]
            print(f"{v:<22}{r[0]:>12.2f}{r[1]:>11.2f}{r[2]:>12.3f}{r[3]:>9.3f}{r[4]:>10.3f}"
                  f"{r[5]:>8.3f}{r[6]:>13.2f}{r[7]:>13.2f}{r[8]:>10.3f}")
        # targets, checked on every seed (not only the median)
        per_seed = {v: np.array(rows[v], dtype=float) for v in VARIANTS}
        fb = per_seed["feedback"][:, 6]
        checks = [
            ("combined_constrained outage max <= 1/2 feedback",
             per_seed["combined_constrained"][:, 6] <= 0.5 * fb),
            ("smoother outage max <= 1/4 feedback", per_seed["smoother"][:, 6] <= 0.25 * fb),
            ("ekf15 within_3sigma >= 0.95", per_seed["ekf15"][:, 5] >= 0.95),
        ]
        if prof == "table2":
            rp = np.array([np.maximum(per_seed[v][:, 3], per_seed[v][:, 4]) for v in VARIANTS])
            checks.append(("roll/pitch RMS < 0.5 deg (all variants, table2)", np.all(rp < 0.5, axis=0)))
        for name, ok in checks:
            n_ok = int(np.sum(ok))
            status = "MET" if n_ok == len(ok) else "NOT MET"
            all_ok &= n_ok == len(ok)
            per = " ".join(f"s{sd}:{'met' if o else 'NOT'}" for sd, o in zip(seeds, ok))
            print(f"  target {name}: {status} ({n_ok}/{len(ok)} seeds: {per})")
        print(f"  ekf15 within_3sigma per seed: {np.array2string(per_seed['ekf15'][:, 5], precision=3)}")
        ratios = per_seed["combined_constrained"][:, 6] / fb
        print(f"  ratio combined_constrained/feedback outage max: {np.array2string(ratios, precision=3)}")
        print(f"  ratio smoother/feedback outage max: "
              f"{np.array2string(per_seed['smoother'][:, 6] / fb, precision=3)}")
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
