"""The laboratory cases of the paper's section 5.2 as numbers, on the simulated ``static``
and ``rate-table`` scenarios (no GPS; the filters use zero-velocity updates).

* Figures 8-9: heading drift of the IMU at rest without and with the Kalman filter;
* Figure 10: heading error with the KF while the table turns at 10 deg/s;
* Figure 11: north velocity of the fixed IMU without and with the KF.

The paper shows these as plots: the unaided INS drifts (heading and north velocity grow),
with the KF the heading stays put and ``V_n`` stays around 0 m/s. Printed here beside that
qualitative description, in two set-ups:

* **calibration only** (what the paper's "without KF" is): the gyro bias compensation is
  the one of an earlier calibration, so the turn-on residual of the profile (``table2``:
  0.010, -0.008, 0.012 deg/s) is left in the increments. "Without KF" is ``ins_only``;
  "with KF" the paper's filters (``feedback``, ``combined_constrained``) and ``ekf15``
  estimating the drift in-run with zero-velocity updates, starting from the turn-on sigma
  (``gyro_bias_sigma_rad_per_s``).
* **static-start estimate** (this project's default processing): the biases are estimated
  from the rest period first (:mod:`navcore.ins.alignment`), for every variant.

At rest the yaw error is unobservable by ZUPT except through the Earth rate
(gyrocompassing: a yaw error ``psi_D`` tilts the platform east at ``Omega cos L psi_D``,
1.3e-6 rad/s per degree at 45 deg, the size of the residual horizontal gyro drift), so the
filters cannot remove a vertical gyro drift from the heading: their yaw sigma grows
and the estimate stays within it.

Run: ``uv run python benchmarks/lab_cases.py [--static-s 600] [--profile table2]``.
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
from navcore.metrics import wrap_angle  # noqa: E402
from navcore.sim.constants import RATE_TABLE_RATES_DEG_PER_S  # noqa: E402
from navcore.sim.simulate import simulate

VARS = ("ins_only", "feedback", "combined_constrained", "ekf15")


def _initial(sim, calibration_only: bool, cfg):
    # the lab IMU's position and heading are known (surveyed table, aligned mount)
    ini = dict(lat=float(sim.truth_lat[0]), lon=float(sim.truth_lon[0]), h=float(sim.truth_h[0]),
               yaw=float(sim.truth_yaw[0]), v_n=np.zeros(3))
    if calibration_only:
        # no bias estimate from this run: the calibration left the turn-on residual
        ini["gyro_bias_rad_per_s"] = np.zeros(3)
        ini["gyro_bias_sigma_rad_per_s"] = np.full(3, cfg.gyro_bias_sigma_rad_per_s)
    return ini


def _run(sim, cfg, calibration_only):
    out = {}
    for v in VARS:
        try:
            out[v] = run_variants([v], sim.imu_data(), None, cfg, initial=_initial(sim, calibration_only, cfg))[v]
        except Exception as e:  # a variant that cannot run without GPS is reported, not hidden
            out[v] = e
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--static-s", type=float, default=600.0)
    ap.add_argument("--rate-s", type=float, default=60.0, help="duration of each table rate (s)")
    ap.add_argument("--profile", default="table2")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cfg = FilterConfig.from_profile(args.profile)

    # --- static: Figures 8, 9, 11 ---
    sim = simulate("static", duration_s=args.static_s, seed=args.seed, imu_profile=args.profile)
    yaw_true = sim.truth_yaw
    for cal_only in (True, False):
        t0 = time.perf_counter()
        res = _run(sim, cfg, cal_only)
        setup = "calibration only, drift estimated in-run" if cal_only else "static-start bias estimate"
        print(f"== static IMU, {args.static_s:.0f} s, profile {args.profile}, {setup} "
              f"({time.perf_counter() - t0:.1f} s) ==")
        print("paper: Fig. 8 heading drifts without KF; Fig. 9 heading steady with KF; "
              "Fig. 11 V_n drifts without KF, ~0 m/s with KF")
        print(f"{'variant':<22}{'heading drift deg':>18}{'heading max deg':>16}{'yaw 1-sigma end':>16}"
              f"{'V_n end m/s':>13}{'|V_n| max m/s':>15}")
        for v, r in res.items():
            if isinstance(r, Exception):
                print(f"{v:<22} cannot run: {type(r).__name__}: {r}")
                continue
            ti = np.clip(np.round(r.nav.t_s / sim.dt).astype(int), 0, len(yaw_true) - 1)
            dy = np.rad2deg(wrap_angle(r.nav.euler_rad[:, 2] - yaw_true[ti]))
            vn = r.nav.vel_n[:, 0]
            sy = np.rad2deg(r.nav.sigma_euler_rad[-1, 2])
            print(f"{v:<22}{dy[-1]:>18.3f}{np.max(np.abs(dy)):>16.3f}{sy:>16.3f}{vn[-1]:>13.4f}"
                  f"{np.max(np.abs(vn)):>15.4f}")
        print("(combined_constrained has no GPS here: it is feed-forward from the start, the INS "
              "free-running and only the output corrected)")
        print()

    # --- rate table: Figure 10 ---
    n_rates = len(RATE_TABLE_RATES_DEG_PER_S)
    dur = 3 * 40.0 + 3 * n_rates * args.rate_s
    sim = simulate("rate-table", duration_s=dur, seed=args.seed, imu_profile=args.profile)
    t0 = time.perf_counter()
    res = _run(sim, cfg, False)
    # first segment after the z-axis mount (40 s): +10 deg/s about the vertical
    a, b = 40.0, 40.0 + args.rate_s
    print(f"\n== rate table, z axis at {RATE_TABLE_RATES_DEG_PER_S[0]:+.0f} deg/s for "
          f"{args.rate_s:.0f} s ({a:.0f}-{b:.0f} s), profile {args.profile} "
          f"({time.perf_counter() - t0:.1f} s) ==")
    print("paper: Fig. 10 with KF the heading follows the rotation exactly")
    print(f"{'variant':<22}{'heading err RMS deg':>20}{'heading err end deg':>20}{'|V_n| max m/s':>15}")
    yaw_true = sim.truth_yaw
    for v, r in res.items():
        if isinstance(r, Exception):
            print(f"{v:<22} cannot run: {type(r).__name__}: {r}")
            continue
        ti = np.clip(np.round(r.nav.t_s / sim.dt).astype(int), 0, len(yaw_true) - 1)
        m = (r.nav.t_s >= a) & (r.nav.t_s <= b)
        dy = np.rad2deg(wrap_angle(r.nav.euler_rad[m, 2] - yaw_true[ti[m]]))
        vn = r.nav.vel_n[m, 0]
        print(f"{v:<22}{np.sqrt(np.mean(dy**2)):>20.3f}{dy[-1]:>20.3f}{np.max(np.abs(vn)):>15.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
