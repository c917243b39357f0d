"""Sensor faults inside valid recordings, through the engine (``navcore.engine.engine.run_variants``).

A simulated drive (:func:`pipeline.sim.simulate.simulate_capture`, known truth, fixed seed) is
damaged the way real loggers and receivers damage data: GPS outliers of 100 m, a GPS step
of 30 m, dropped IMU samples, an IMU clock jumping forward or back, duplicate timestamps,
NaN/Inf samples, GPS outages from 10 s to 1 h. For every filter variant: no NaN in the
navigation output, every reported 1-sigma finite and positive, and each fault on the event
timeline (:class:`navcore.engine.nav_types.Event`).

Bounds stated here (and where they come from)
---------------------------------------------
* a single 100 m outlier is rejected by the chi-square gate: 100 % of them, each with a
  ``fix_rejected`` event at the outlier's time;
* after a 30 m step (or the end of an outage) the paper's filters accept GPS again within
  :data:`navcore.filters.kalman.GATE_RECOVERY_FIXES` fixes (1 Hz GPS: 3 s), with a
  ``filter_reset`` event; so does the EKF (its gate uses the marginal GPS sigma, see
  :func:`navcore.filters.kalman.correct_gated_split`), and it rejects single 50 m outliers too.

Known limit (not asserted): ``ekf15``/``smoother`` have no gate recovery; when the INS
error after an IMU gap exceeds the gate they can reject GPS for a long time (30 s of IMU
samples lost while the vehicle starts moving: every fix rejected for 20 s and more).
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
import pytest

from navcore.ins.earth import meridian_radius, transverse_radius
from navcore.engine.nav_types import MEAS_GPS_POS, VariantResult

SEED = 5
DURATION_S = 600.0
GPS_PERIOD_S = 1.0
PAPER_VARIANTS = ("feedback", "combined", "combined_constrained")
ALL_VARIANTS = PAPER_VARIANTS + ("ekf15", "smoother")
OUTLIER_M = 100.0
STEP_M = 30.0
STEP_T_S = 300.0


@pytest.fixture(scope="module")
def drive():
    from navcore.filters.config import FilterConfig
    from pipeline.sim.simulate import simulate_capture

    sim = simulate_capture("long-drive", duration_s=DURATION_S, seed=SEED, outages=[])
    return sim, sim.imu_data(), sim.gps_data(), FilterConfig.from_dict({})


def run(drive, imu=None, gps=None, variants=ALL_VARIANTS) -> dict[str, VariantResult]:
    from navcore.engine.engine import run_variants

    sim, imu0, gps0, cfg = drive
    return run_variants(list(variants), imu0 if imu is None else imu, gps0 if gps is None else gps, cfg)


def imu_subset(imu, keep=None, t_s=None, dtheta=None):
    keep = np.ones(len(imu.t_s), bool) if keep is None else keep
    return dc.replace(imu, t_s=(imu.t_s if t_s is None else t_s)[keep],
                      dtheta_b=(imu.dtheta_b if dtheta is None else dtheta)[keep],
                      dv_b=imu.dv_b[keep], dt_s=imu.dt_s[keep])


def gps_subset(gps, keep):
    return dc.replace(gps, **{f.name: getattr(gps, f.name)[keep] for f in dc.fields(gps)})


def assert_healthy(results: dict[str, VariantResult]) -> None:
    """No NaN/Inf in any navigation state; every 1-sigma finite and > 0; filter-epoch
    sigmas finite and > 0 wherever the variant estimates the component."""
    for name, r in results.items():
        nav = r.nav
        for field in ("lat_rad", "lon_rad", "height_m", "vel_n", "q_nb", "euler_rad"):
            a = getattr(nav, field)
            assert np.isfinite(a).all(), f"{name}: non-finite {field}"
        assert np.allclose(np.linalg.norm(nav.q_nb, axis=1), 1.0, atol=1e-9), name
        for field in ("sigma_pos_ned_m", "sigma_vel_ned_m_per_s", "sigma_euler_rad"):
            s = getattr(nav, field)
            assert np.isfinite(s).all() and (s > 0).all(), f"{name}: {field} not finite and positive"
        for field in ("ins_error_sigma", "kf1_sigma", "kf2_sigma"):
            s = getattr(r.filt, field)
            known = ~np.isnan(s)
            assert np.isfinite(s[known]).all() and (s[known] > 0).all(), f"{name}: {field}"
        inn = r.innovations
        assert np.isfinite(inn.nis).all() and (inn.nis >= 0).all(), name


def kinds(r: VariantResult) -> dict[str, int]:
    out: dict[str, int] = {}
    for e in r.events:
        out[e.kind] = out.get(e.kind, 0) + 1
    return out


def pos_innovations(r: VariantResult):
    inn = r.innovations
    m = inn.kind == MEAS_GPS_POS
    return inn.t_s[m], inn.accepted[m]


def test_clean_drive_is_healthy_and_quiet(drive):
    res = run(drive)
    assert_healthy(res)
    for name, r in res.items():
        k = kinds(r)
        assert k.get("fix_rejected", 0) <= 2, (name, k)  # p = 1e-4 per fix at the 0.9999 gate
        assert "imu_gap" not in k and "filter_reset" not in k, (name, k)


def test_single_100m_outliers_all_rejected_with_events(drive):
    sim, imu, gps, cfg = drive
    idx = np.arange(120, len(gps.t_s) - 20, 40)  # 12 isolated outliers, 40 s apart
    lat = gps.lat_rad.copy()
    lat[idx] += OUTLIER_M / meridian_radius(lat[idx])
    res = run(drive, gps=dc.replace(gps, lat_rad=lat))
    assert_healthy(res)
    t_out = gps.t_s[idx]
    for name, r in res.items():
        t, acc = pos_innovations(r)
        at_outlier = np.isin(t, t_out)
        assert at_outlier.sum() == len(idx), name
        assert not acc[at_outlier].any(), f"{name}: {int(acc[at_outlier].sum())} outliers accepted"
        ev_t = np.array([e.t_s for e in r.events if e.kind == "fix_rejected"])
        assert all(np.any(np.abs(ev_t - tt) < 1e-6) for tt in t_out), name
        # the good fixes keep being used
        assert acc[~at_outlier].mean() > 0.99, name


@pytest.mark.parametrize("size_m", [50.0])
def test_single_50m_outliers_rejected_by_the_ekf(drive, size_m):
    """The EKF updates with the white-equivalent noise of the correlated GPS error (about
    11x the marginal sigma) but gates each fix on its marginal sigma: single 50 m outliers
    (seeded directions, 12 of them) are all rejected while the good fixes pass at about the
    gate probability (0.9999: at most 2 false rejections of ~580 good fixes)."""
    sim, imu, gps, cfg = drive
    rng = np.random.default_rng(50)
    idx = np.arange(120, len(gps.t_s) - 20, 40)
    ang = rng.uniform(0.0, 2.0 * np.pi, idx.size)
    lat = gps.lat_rad.copy()
    lon = gps.lon_rad.copy()
    lat[idx] += size_m * np.cos(ang) / meridian_radius(lat[idx])
    lon[idx] += size_m * np.sin(ang) / (transverse_radius(lat[idx]) * np.cos(lat[idx]))
    res = run(drive, gps=dc.replace(gps, lat_rad=lat, lon_rad=lon), variants=("ekf15", "smoother"))
    assert_healthy(res)
    t_out = gps.t_s[idx]
    for name, r in res.items():
        t, acc = pos_innovations(r)
        at_outlier = np.isin(t, t_out)
        assert at_outlier.sum() == len(idx), name
        assert not acc[at_outlier].any(), f"{name}: {int(acc[at_outlier].sum())} outliers accepted"
        assert np.sum(~acc[~at_outlier]) <= 2, name


def test_30m_step_accepted_again_within_bound(drive):
    from navcore.filters.kalman import GATE_RECOVERY_FIXES

    sim, imu, gps, cfg = drive
    st = int(np.searchsorted(gps.t_s, STEP_T_S))
    lon = gps.lon_rad.copy()
    lon[st:] += STEP_M / (transverse_radius(gps.lat_rad[st:]) * np.cos(gps.lat_rad[st:]))
    res = run(drive, gps=dc.replace(gps, lon_rad=lon))
    assert_healthy(res)
    bound_s = GATE_RECOVERY_FIXES * GPS_PERIOD_S
    for name, r in res.items():
        t, acc = pos_innovations(r)
        after = t >= gps.t_s[st]
        first = t[after][acc[after]][0] - gps.t_s[st]
        assert first < bound_s, (name, first)
        settled = t >= gps.t_s[st] + 30.0
        assert acc[settled].mean() > 0.98, name
        # the navigation solution follows the step: its east position ends ~30 m from truth
        if name in PAPER_VARIANTS:
            k = kinds(r)
            assert k.get("filter_reset", 0) >= 1 and k.get("fix_rejected", 0) >= 1, (name, k)
            resets = [e.t_s for e in r.events if e.kind == "filter_reset"]
            assert gps.t_s[st] <= resets[0] < gps.t_s[st] + bound_s, name


def test_dropped_imu_samples_are_gaps_with_events(drive):
    sim, imu, gps, cfg = drive
    n = len(imu.t_s)
    keep = np.ones(n, bool)
    blocks = [(12_000, 1), (15_000, 3), (20_000, 64), (25_000, 64 * 30)]  # 1, 3 samples, 1 s, 30 s
    for start, length in blocks:
        keep[start:start + length] = False
    res = run(drive, imu=imu_subset(imu, keep))
    assert_healthy(res)
    for name, r in res.items():
        gaps = [e for e in r.events if e.kind == "imu_gap"]
        assert len(gaps) == len(blocks), (name, [e.message for e in gaps])
        for (start, length), e in zip(blocks, gaps):
            assert abs(e.t_s - imu.t_s[start - 1]) < 1e-9, name
        if name not in PAPER_VARIANTS:
            continue  # the EKF has no gate recovery: see the module docstring
        # position after the 30 s gap: back within a few metres of the truth 20 s after it
        t_back = imu.t_s[25_000 + 64 * 30] + 20.0
        j = int(np.searchsorted(r.nav.t_s, t_back))
        jt = int(np.searchsorted(sim.truth_t_s, r.nav.t_s[j]))
        dn = (r.nav.lat_rad[j] - sim.truth_lat[jt]) * meridian_radius(sim.truth_lat[jt])
        de = (r.nav.lon_rad[j] - sim.truth_lon[jt]) * transverse_radius(sim.truth_lat[jt]) * math.cos(sim.truth_lat[jt])
        assert math.hypot(dn, de) < 10.0, (name, dn, de)


def test_imu_clock_jump_forward_is_a_gap_event(drive):
    sim, imu, gps, cfg = drive
    t = imu.t_s.copy()
    t[20_000:] += 5.0
    res = run(drive, imu=imu_subset(imu, t_s=t))
    assert_healthy(res)
    for name, r in res.items():
        gaps = [e for e in r.events if e.kind == "imu_gap"]
        assert len(gaps) == 1 and abs(gaps[0].t_s - t[19_999]) < 1e-9, name


@pytest.mark.parametrize("fault", ["clock_back", "duplicate_time", "nan", "inf"])
def test_invalid_imu_samples_are_refused_or_flagged(drive, fault):
    """Samples that cannot be integrated: the engine either refuses them with a ValueError
    naming the problem, or skips them with a ``bad_sample``/``imu_gap`` event — never NaN."""
    sim, imu, gps, cfg = drive
    t = imu.t_s.copy()
    d = imu.dtheta_b.copy()
    if fault == "clock_back":
        t[20_000:] -= 2.0
    elif fault == "duplicate_time":
        t[20_001] = t[20_000]
    elif fault == "nan":
        d[20_000, 1] = np.nan
    else:
        d[20_000, 2] = np.inf
    try:
        res = run(drive, imu=imu_subset(imu, t_s=t, dtheta=d), variants=("combined_constrained", "ekf15"))
    except ValueError as e:
        msg = str(e)
        assert ("t_s" in msg and "increasing" in msg) if fault in ("clock_back", "duplicate_time") \
            else ("dtheta_b" in msg and "non-finite" in msg), msg
        return
    assert_healthy(res)
    for name, r in res.items():
        assert {"bad_sample", "imu_gap"} & set(kinds(r)), name


@pytest.mark.parametrize("length_s", [10.0, 60.0, 400.0])
def test_gps_outages_are_events_and_recover(drive, length_s):
    from navcore.filters.kalman import GATE_RECOVERY_FIXES

    sim, imu, gps, cfg = drive
    a = 150.0
    b = a + length_s
    res = run(drive, gps=gps_subset(gps, (gps.t_s < a) | (gps.t_s >= b)))
    assert_healthy(res)
    for name, r in res.items():
        k = kinds(r)
        assert k.get("outage_start", 0) == 1 and k.get("outage_end", 0) == 1, (name, k)
        start = next(e for e in r.events if e.kind == "outage_start")
        end = next(e for e in r.events if e.kind == "outage_end")
        assert a - 1.0 - 1e-9 <= start.t_s <= a + cfg.outage_threshold_s, (name, start)
        assert abs(end.t_s - b) < 1e-9, (name, end)
        # a forward filter's position sigma grows during the outage (the smoother's, bounded
        # by the fixes at both ends, need not)
        i0 = int(np.searchsorted(r.nav.t_s, a))
        i1 = int(np.searchsorted(r.nav.t_s, b)) - 1
        if name != "smoother":
            assert r.nav.sigma_pos_ned_m[i1, 0] > r.nav.sigma_pos_ned_m[i0, 0], name
        t, acc = pos_innovations(r)
        first = t[(t >= b) & acc][0] - b
        if name in PAPER_VARIANTS:
            assert first < GATE_RECOVERY_FIXES * GPS_PERIOD_S, (name, first)


def test_one_hour_outage_long_drive():
    """A 1 h GPS outage inside a 65 min drive: the filters stay finite and consistent in
    form (sigmas grow, events at both ends) and take GPS back; the paper's filters within
    GATE_RECOVERY_FIXES fixes."""
    from navcore.filters.config import FilterConfig
    from navcore.filters.kalman import GATE_RECOVERY_FIXES
    from pipeline.sim.simulate import simulate_capture

    a, b = 150.0, 150.0 + 3600.0
    sim = simulate_capture("long-drive", duration_s=3900.0, seed=11, outages=[(a, b)])
    drive1 = (sim, sim.imu_data(), sim.gps_data(), FilterConfig.from_dict({}))
    res = run(drive1, variants=("combined_constrained", "ekf15"))
    assert_healthy(res)
    for name, r in res.items():
        k = kinds(r)
        assert k.get("outage_start", 0) == 1 and k.get("outage_end", 0) == 1, (name, k)
        i0 = int(np.searchsorted(r.nav.t_s, a))
        i1 = int(np.searchsorted(r.nav.t_s, b)) - 1
        assert r.nav.sigma_pos_ned_m[i1, 0] > 10.0 * r.nav.sigma_pos_ned_m[i0, 0], name
        t, acc = pos_innovations(r)
        assert acc[t >= b].any(), f"{name}: GPS never accepted again after the outage"
        if name in PAPER_VARIANTS:
            assert t[(t >= b) & acc][0] - b < GATE_RECOVERY_FIXES * GPS_PERIOD_S, name
