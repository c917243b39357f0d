"""StreamRun: window-by-window processing gives exactly the whole-recording result.

The paper kernel carries its whole state between windows (navcore.filters.parallel_kf_model.initial_state /
run_window) and the rest detector carries its last window, so any split of the samples must
give bit-identical navigation states, filter epochs, innovations and events. A state that is
not carried (a forgotten accumulator, the gap detector's previous time, the held feed-forward
correction) breaks the equality at the first window boundary after it matters.
"""

from dataclasses import replace

import numpy as np
import pytest

from navcore.engine.engine import StreamRun, concat_results, run_variant, run_variants
from navcore.engine.preprocess import slice_imu
from navcore.filters.config import FilterConfig
from navcore.sim.simulate import simulate

CONFIG = FilterConfig.from_profile("table2")
PAPER = ("ins_only", "feedback", "feedforward", "combined", "combined_constrained")


@pytest.fixture(scope="module")
def drive():
    # rest at the start, an outage (feed-forward, constraints), a turn
    return simulate("paper-drive", seed=3)


def _windows(n, sizes, seed):
    rng = np.random.default_rng(seed)
    cuts = [0]
    while cuts[-1] < n:
        cuts.append(min(n, cuts[-1] + int(rng.choice(sizes))))
    return list(zip(cuts[:-1], cuts[1:]))


def _assert_same(a, b):
    for part in ("nav", "filt", "innovations"):
        pa, pb = getattr(a, part), getattr(b, part)
        for f in pa.__dataclass_fields__:
            xa, xb = np.asarray(getattr(pa, f)), np.asarray(getattr(pb, f))
            assert xa.shape == xb.shape, (part, f)
            assert np.array_equal(xa, xb, equal_nan=True), (part, f)
    assert [(e.t_s, e.kind, e.message) for e in a.events] == [(e.t_s, e.kind, e.message) for e in b.events]
    assert a.alignment.get("n_fixes_rejected") == b.alignment.get("n_fixes_rejected")


@pytest.mark.parametrize("sizes,seed", [((1,), 0), ((7, 33, 64, 1000), 1), ((20000,), 2)])
def test_windows_equal_one_pass(drive, sizes, seed):
    imu, gps = drive.imu_data(), drive.gps_data()
    whole = run_variants(PAPER, imu, gps, CONFIG)
    n = len(imu.t_s)
    if sizes == (1,):  # every sample its own window: only the first 3000 samples
        imu = slice_imu(imu, 0, 3000)
        whole = run_variants(PAPER, imu, gps, CONFIG)
        n = 3000
    sr = StreamRun(PAPER, imu, gps, CONFIG)
    parts = {name: [] for name in PAPER}
    for a, b in _windows(n, sizes, seed):
        for name, r in sr.feed(slice_imu(imu, a, b)).items():
            parts[name].append(r)
    for name, r in sr.finish().items():
        parts[name].append(r)
    for name in PAPER:
        _assert_same(concat_results(parts[name]), whole[name])
    # the drive has what makes windows hard: rest (ZUPT), an outage (mode switches)
    kinds = {e.kind for e in whole["combined_constrained"].events}
    if sizes != (1,):
        assert {"zupt_start", "outage_start", "outage_end", "mode_switch"} <= kinds


def test_gap_between_windows_is_an_event(drive):
    imu, gps = drive.imu_data(), drive.gps_data()
    n = len(imu.t_s)
    cut = n // 2
    sr = StreamRun(["feedback"], imu, gps, CONFIG)
    ev = []
    for a, b in ((0, cut), (cut + 64, n)):  # one second missing at the boundary
        for r in sr.feed(slice_imu(imu, a, b)).values():
            ev += r.events
    for r in sr.finish().values():
        ev += r.events
    gaps = [e for e in ev if e.kind == "imu_gap"]
    assert len(gaps) == 1 and gaps[0].t_s == pytest.approx(imu.t_s[cut - 1])


def test_buffered_variants_and_bad_windows(drive):
    imu, gps = drive.imu_data(), drive.gps_data()
    imu = slice_imu(imu, 0, 64 * 200)
    sr = StreamRun(["ekf15", "feedback"], imu, gps, CONFIG)
    out = sr.feed(imu)
    assert set(out) == {"feedback"}  # the EKF waits for the whole recording
    fin = sr.finish()
    assert "ekf15" in fin
    whole = run_variant("ekf15", imu, gps, CONFIG)
    assert np.array_equal(fin["ekf15"].nav.lat_rad, whole.nav.lat_rad)
    sr = StreamRun(["feedback"], imu, gps, CONFIG)
    sr.feed(slice_imu(imu, 0, 100))
    with pytest.raises(ValueError, match="increasing"):
        sr.feed(slice_imu(imu, 50, 200))
    bad = replace(slice_imu(imu, 100, 200), dv_b=np.full((100, 3), np.nan))
    with pytest.raises(ValueError, match="non-finite"):
        sr.feed(bad)


def test_threads_give_the_same_results(drive):
    # the variants of a window run on worker threads (their kernels release the GIL):
    # shared inputs must not be modified and every result must equal the one-thread run
    imu, gps = drive.imu_data(), drive.gps_data()
    imu = slice_imu(imu, 0, 64 * 400)
    names = list(PAPER) + ["ekf15", "smoother"]
    dth0 = imu.dtheta_b.copy()
    out = {}
    for workers in (1, 2):
        sr = StreamRun(names, imu, gps, CONFIG, workers=workers)
        assert sr.workers == workers
        parts = {name: [] for name in names}
        for a, b in _windows(len(imu.t_s), (500, 3000), 4):
            for name, r in sr.feed(slice_imu(imu, a, b)).items():
                parts[name].append(r)
        for name, r in sr.finish().items():
            parts[name].append(r)
        out[workers] = {name: concat_results(parts[name]) for name in names}
    assert np.array_equal(imu.dtheta_b, dth0)
    for name in names:
        _assert_same(out[2][name], out[1][name])
