"""Benchmark of the strapdown mechanization (navcore.ins.strapdown).

Prints, for the ``full`` and ``paper`` methods:

- the compile cost: the first call in a fresh process with an empty numba cache, and the
  first call in a second process reusing that cache (shows that ``cache=True`` works);
- the cost per IMU step and per hour of 64 Hz data (230,400 steps), median of 7 runs;
- the paper-vs-full difference on the simulated paper drive with exact increments.

Run: ``uv run python benchmarks/bench_mechanization.py`` (``--json`` for one JSON object).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

STEPS_PER_HOUR = 3600 * 64
RUNS = 7


def _inputs(n):
    import numpy as np

    from navcore.ins import earth
    from navcore.ins import rotations

    lat0, lon0, h0 = np.deg2rad(45.0), np.deg2rad(7.0), 200.0
    q0 = rotations.quat_from_euler(0.02, -0.03, 1.0)
    rng = np.random.default_rng(0)
    C_bn = rotations.dcm_from_quat(q0).T
    dt = 1.0 / 64.0
    w_b = C_bn @ earth.omega_ie_n(lat0)
    f_b = -C_bn @ earth.gravity_n(lat0, h0)
    dth = w_b * dt + rng.normal(0.0, 1e-4, (n, 3))
    dv = f_b * dt + rng.normal(0.0, 1e-3, (n, 3))
    return lat0, lon0, h0, np.zeros(3), q0, dth, dv, np.full(n, dt)


def phase_first_call() -> dict:
    """First call of each method in this process (compile or cache load), seconds."""
    t = time.perf_counter()
    from navcore.ins import strapdown

    out = {"import_s": time.perf_counter() - t}
    args = _inputs(10)
    for method in strapdown.METHODS:
        t = time.perf_counter()
        strapdown.mechanize(*args, method=method)
        out[f"first_call_{method}_s"] = time.perf_counter() - t
    return out


def phase_throughput() -> dict:
    import numpy as np

    from navcore.ins import strapdown

    args = _inputs(STEPS_PER_HOUR)
    out = {}
    for method in strapdown.METHODS:
        strapdown.mechanize(*_inputs(10), method=method)
        wall, cpu = [], []
        for _ in range(RUNS):
            t, c = time.perf_counter(), time.process_time()
            strapdown.mechanize(*args, method=method)
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        for kind, times in (("wall", wall), ("cpu", cpu)):
            med = float(np.median(times))
            out[f"{method}_hour_{kind}_s"] = med
            out[f"{method}_step_{kind}_us"] = med / STEPS_PER_HOUR * 1e6
    out["load_average_1min"] = os.getloadavg()[0]
    out["cpu_count"] = os.cpu_count()
    return out


def phase_paper_vs_full() -> dict:
    import numpy as np

    from navcore.ins import earth
    from navcore.ins import rotations
    from navcore.ins import strapdown
    from navcore.sim.simulate import simulate

    sim = simulate("paper-drive", seed=0)
    dt = np.full(sim.t_s.shape[0], sim.dt)
    out = {"drive_duration_s": float(sim.t_s[-1])}
    lat0, lon0, h0 = sim.truth_lat[0], sim.truth_lon[0], sim.truth_h[0]
    truth_ned = earth.lla_to_ned(sim.truth_lat, sim.truth_lon, sim.truth_h, lat0, lon0, h0)
    trajs = {}
    for method in strapdown.METHODS:
        tr = strapdown.mechanize(
            lat0, lon0, h0, sim.truth_vel_n[0], sim.truth_q_nb[0],
            sim.dtheta_true, sim.dv_true, dt, method=method,
        )
        trajs[method] = tr
        ned = earth.lla_to_ned(tr.lat, tr.lon, tr.h, lat0, lon0, h0)
        d = ned - truth_ned
        dq = rotations.quat_mult_batch(rotations.quat_conj_batch(sim.truth_q_nb), tr.q_nb)
        att = np.linalg.norm(rotations.rotvec_from_quat_batch(dq), axis=1)
        out[f"{method}_end_horizontal_error_m"] = float(np.hypot(d[-1, 0], d[-1, 1]))
        out[f"{method}_end_vertical_error_m"] = float(abs(d[-1, 2]))
        out[f"{method}_max_horizontal_error_m"] = float(np.hypot(d[:, 0], d[:, 1]).max())
        out[f"{method}_end_velocity_error_m_per_s"] = float(
            np.linalg.norm(tr.v_n[-1] - sim.truth_vel_n[-1])
        )
        out[f"{method}_max_attitude_error_deg"] = float(np.rad2deg(att.max()))
    # the paper's model has no Earth rate: feed it gyro increments with the Earth rate
    # removed (using the true attitude at each sample start) to see what remains
    C_bn = np.transpose(rotations.dcm_from_quat_batch(sim.truth_q_nb[:-1]), (0, 2, 1))
    w_ie = np.stack([earth.omega_ie_n(la) for la in sim.truth_lat[:-1]])
    dth_no_earth = sim.dtheta_true - np.einsum("nij,nj->ni", C_bn, w_ie) * dt[:, None]
    tr = strapdown.mechanize(
        lat0, lon0, h0, sim.truth_vel_n[0], sim.truth_q_nb[0],
        dth_no_earth, sim.dv_true, dt, method="paper",
    )
    d = earth.lla_to_ned(tr.lat, tr.lon, tr.h, lat0, lon0, h0) - truth_ned
    out["paper_no_earth_rate_end_horizontal_error_m"] = float(np.hypot(d[-1, 0], d[-1, 1]))
    out["paper_no_earth_rate_max_horizontal_error_m"] = float(np.hypot(d[:, 0], d[:, 1]).max())
    out["paper_no_earth_rate_end_vertical_error_m"] = float(abs(d[-1, 2]))
    a = earth.lla_to_ned(trajs["paper"].lat, trajs["paper"].lon, trajs["paper"].h, lat0, lon0, h0)
    b = earth.lla_to_ned(trajs["full"].lat, trajs["full"].lon, trajs["full"].h, lat0, lon0, h0)
    out["paper_minus_full_end_horizontal_m"] = float(np.hypot(*(a[-1, :2] - b[-1, :2])))
    return out


def _child(phase: str, cache_dir: str) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    res = subprocess.run(
        [sys.executable, __file__, "--phase", phase],
        env=env, capture_output=True, text=True, check=True,
    )
    return json.loads(res.stdout)


def main() -> None:
    from pipeline import runtime

    runtime.apply()  # tuned as an insgps process is (pipeline.runtime), before numpy and numba
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--phase", choices=["first", "throughput", "compare"])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.phase:
        fn = {"first": phase_first_call, "throughput": phase_throughput,
              "compare": phase_paper_vs_full}[a.phase]
        print(json.dumps(fn()))
        return
    with tempfile.TemporaryDirectory(prefix="insgps-numba-") as cache:
        cold = _child("first", cache)
        warm = _child("first", cache)
        thr = _child("throughput", cache)
    cmp_ = _child("compare", tempfile.gettempdir() + "/insgps-numba-bench")
    result = {"cold": cold, "cached": warm, "throughput": thr, "paper_drive": cmp_}
    if a.json:
        print(json.dumps(result, indent=2))
        return
    print("strapdown mechanization benchmark (navcore.ins.strapdown)")
    for m in ("full", "paper"):
        print(
            f"  {m:5s}  compile (first call, empty cache) {cold[f'first_call_{m}_s']:7.2f} s"
            f"   first call from cache (2nd process) {warm[f'first_call_{m}_s']:6.3f} s"
        )
    print(f"  import navcore.ins.strapdown: cold {cold['import_s']:.2f} s, cached {warm['import_s']:.2f} s")
    print(
        f"  per step, median of {RUNS} runs of 1 h of 64 Hz data ({STEPS_PER_HOUR} steps);"
        f" load average {thr['load_average_1min']:.1f} on {thr['cpu_count']} CPUs"
        " (wall time includes waiting for the CPU, process time does not)"
    )
    for m in ("full", "paper"):
        hour = thr[f"{m}_hour_cpu_s"]
        print(
            f"  {m:5s}  process time {thr[f'{m}_step_cpu_us']:6.3f} us/step = {hour:6.3f} s per hour"
            f"   wall {thr[f'{m}_step_wall_us']:6.3f} us/step = {thr[f'{m}_hour_wall_s']:6.3f} s per hour"
            f"   target < 0.2 s per hour: {'met' if hour < 0.2 else 'NOT met'}"
        )
    c = cmp_
    print(f"  paper drive ({c['drive_duration_s']:.0f} s), exact increments, vs truth:")
    for m in ("full", "paper"):
        print(
            f"  {m:5s}  end horizontal {c[f'{m}_end_horizontal_error_m']:11.4f} m"
            f"  end vertical {c[f'{m}_end_vertical_error_m']:10.4f} m"
            f"  max horizontal {c[f'{m}_max_horizontal_error_m']:11.4f} m"
            f"  end velocity {c[f'{m}_end_velocity_error_m_per_s']:9.5f} m/s"
            f"  max attitude {c[f'{m}_max_attitude_error_deg']:9.5f} deg"
        )
    print(
        "  paper, Earth rate removed from the gyro increments (true attitude):"
        f" end horizontal {c['paper_no_earth_rate_end_horizontal_error_m']:.2f} m,"
        f" max horizontal {c['paper_no_earth_rate_max_horizontal_error_m']:.2f} m,"
        f" end vertical {c['paper_no_earth_rate_end_vertical_error_m']:.2f} m"
    )
    print(f"  paper - full at the end (horizontal): {c['paper_minus_full_end_horizontal_m']:.1f} m")


if __name__ == "__main__":
    main()
