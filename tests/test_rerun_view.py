"""The Rerun recording of a processed run, read back with rerun-sdk's own readers: the
entities exist with the right row counts and value ranges, the filtered heading follows the
truth, and the default blueprint is stored in the file."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_process import write_sim_recording  # noqa: E402  (shared recording builder)

from pipeline.cli.app import main  # noqa: E402

DURATION_S = 240.0
SEED = 5
SCENARIO = "figure-eight"  # turns all the way: heading sweeps every direction
ATOL_HEADING_DEG = 1.0
SERIES_HZ = 16.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from navcore.sim.simulate import simulate
    from pipeline.processing.process import process_recording
    from pipeline.sim.simulate import truth_frame
    from pipeline.processing.truth import truth_writer

    root = tmp_path_factory.mktemp("rr")
    rec = write_sim_recording(root / "run.mcap", duration_s=DURATION_S, seed=SEED, scenario=SCENARIO,
                              with_foreign=False)
    sim = simulate(SCENARIO, duration_s=DURATION_S, seed=SEED)
    truth_path = root / "truth.parquet"
    truth_frame(sim).write_parquet(truth_path)
    out = root / "run.nav.mcap"
    process_recording(rec, out, variants="ins_only,combined_constrained,ekf15", extra=truth_writer(truth_path))
    rrd = root / "run.rrd"
    assert main(["view", str(out), "--save", str(rrd)]) == 0
    return out, rrd, sim


def _entity_frame(rrd: Path, entity: str) -> pl.DataFrame:
    from rerun.chunk import RrdReader

    store = RrdReader(str(rrd)).store().stream().collect()
    table = store.reader(index="time", contents=entity).to_arrow_table()
    return pl.from_arrow(table)


def _scalars(rrd: Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    df = _entity_frame(rrd, entity)
    col = next(c for c in df.columns if c.endswith("Scalars:scalars"))
    df = df.filter(pl.col(col).is_not_null())
    t = df["time"].cast(pl.Int64).to_numpy()
    v = np.array([x[0] for x in df[col].to_list()], dtype=np.float64)
    return t, v


def test_entities_and_row_counts(run):
    out, rrd, sim = run
    from rerun.chunk import RrdReader

    store = RrdReader(str(rrd)).store().stream().collect()
    paths = set()
    for chunk in RrdReader(str(rrd)).stream().to_chunks():
        paths.add(str(chunk.entity_path))
    for must in ("/map/gps", "/map/combined_constrained/track", "/map/ins_only/track", "/map/truth/track",
                 "/local/vehicle", "/heading/combined_constrained", "/heading/ins_only", "/heading/truth",
                 "/heading/gps_course", "/heading_drift/combined_constrained", "/attitude/roll/ekf15",
                 "/attitude/pitch/truth", "/health/tilt/estimate", "/health/gyro_drift/plus_3sigma",
                 "/health/mode", "/events"):
        assert must in paths, must
    n_imu = len(sim.t_s) + 1
    # IMU-rate series decimated to 16 Hz: one row per 1/16 s of the run (4 samples at 64 Hz)
    t, _ = _scalars(rrd, "/heading/combined_constrained")
    assert len(t) == pytest.approx(n_imu / 4, abs=2)
    assert np.all(np.diff(t) > 0)
    # filter-rate health at 2 Hz
    err = _entity_frame(rrd, "/health/tilt/estimate")
    assert err.height == pytest.approx(DURATION_S * 2, abs=3)
    assert store is not None


def test_heading_follows_truth_outside_outages(run):
    out, rrd, sim = run
    t_f, h_f = _scalars(rrd, "/heading/combined_constrained")
    t_t, h_t = _scalars(rrd, "/heading/truth")
    common, i_f, i_t = np.intersect1d(t_f, t_t, return_indices=True)
    assert len(common) > 0.9 * len(t_f)
    err = (h_f[i_f] - h_t[i_t] + 180.0) % 360.0 - 180.0
    t_rel = (common - common[0]) * 1e-9
    outside = np.ones(len(common), dtype=bool)
    for a, b in sim.outages:
        outside &= ~((t_rel >= a) & (t_rel <= b + 30.0))
    moving_after_alignment = t_rel > 40.0
    sel = outside & moving_after_alignment
    assert sel.sum() > 100
    assert np.max(np.abs(err[sel])) < ATOL_HEADING_DEG
    # values are degrees in (-180, 180]
    assert np.all(np.abs(h_f) <= 180.0)


def test_heading_drift_is_ins_only_minus_filtered(run):
    out, rrd, sim = run
    t_d, drift = _scalars(rrd, "/heading_drift/combined_constrained")
    t_i, h_i = _scalars(rrd, "/heading/ins_only")
    t_f, h_f = _scalars(rrd, "/heading/combined_constrained")
    np.testing.assert_array_equal(t_d, t_i)
    np.testing.assert_allclose(drift, (h_i - h_f + 180.0) % 360.0 - 180.0, atol=1e-9)


def test_blueprint_is_saved_and_view_rejects_unprocessed(run, tmp_path, capsys):
    out, rrd, sim = run
    from rerun.chunk import RrdReader

    assert len(RrdReader(str(rrd)).blueprints()) >= 1
    raw = write_sim_recording(tmp_path / "raw.mcap", duration_s=60.0, seed=1, with_foreign=False)
    rc = main(["view", str(raw), "--save", str(tmp_path / "raw.rrd")])
    err = capsys.readouterr().err
    assert rc != 0 and "raw.mcap" in err and "process" in err
    assert not (tmp_path / "raw.rrd").exists()


def test_process_and_batch_write_rrd_beside_outputs(tmp_path):
    from rerun.chunk import RrdReader

    rec = write_sim_recording(tmp_path / "in" / "a.mcap", duration_s=60.0, seed=2, scenario=SCENARIO,
                              with_foreign=False)
    assert main(["process", str(rec), "-o", str(tmp_path / "p.nav.mcap"), "--rrd", "auto"]) == 0
    paths = {str(c.entity_path) for c in RrdReader(str(tmp_path / "p.nav.rrd")).stream().to_chunks()}
    assert "/heading/combined_constrained" in paths  # the default variant of a simulated BP3010
    assert main(["batch", str(tmp_path / "in"), "-o", str(tmp_path / "out"), "--rrd"]) == 0
    assert (tmp_path / "out" / "a.nav.rrd").stat().st_size > 0
