"""insgps demo end to end on a shortened drive: every step's file exists and is what it
claims, the table names every variant, the truth is in the processed recording."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

DURATION_S = 90.0


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    from pipeline.cli.app import main

    out = tmp_path_factory.mktemp("demo") / "out"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["demo", str(out), "--scenario", "long-drive", "--duration", str(DURATION_S), "--seed", "2"])
    return rc, buf.getvalue(), out


def test_demo_prints_table_and_files(demo_run):
    from navcore.engine.nav_types import VARIANTS

    rc, text, out = demo_run
    assert rc == 0, text
    for v in VARIANTS:
        assert v in text
    assert "horiz RMS m" in text
    listed = [line.split()[-1] for line in text.splitlines() if line.startswith("  ") and str(out) in line]
    assert len(listed) >= 6
    for p in listed:
        assert Path(p).is_file(), p
    for name in ("long-drive.mcap", "long-drive.nav.mcap", "evaluation.json", "capture/truth.parquet",
                 "capture/imu.bp3010", "capture/gps.nmea"):
        assert (out / name).is_file(), name


def test_demo_evaluation_and_truth_channel(demo_run):
    from navcore.engine.nav_types import VARIANTS
    from pipeline.tables.frames import read_frames

    _rc, _text, out = demo_run
    ev = json.loads((out / "evaluation.json").read_text())
    assert set(ev["variants"]) == set(VARIANTS)
    for v in ev["variants"].values():
        assert v["horizontal_rms_m"] is not None and 0.0 <= v["horizontal_rms_m"] < 1e4
    frames = read_frames(out / "long-drive.nav.mcap")
    truth = pl.read_parquet(out / "capture" / "truth.parquet")
    ts = frames["/truth/state"]
    np.testing.assert_array_equal(ts["t_ns"].to_numpy(), truth["t_ns"].to_numpy())
    np.testing.assert_allclose(ts["lat_deg"].to_numpy(), truth["lat_deg"].to_numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ts["yaw_deg"].to_numpy(), truth["yaw_deg"].to_numpy(), rtol=0, atol=1e-9)
    for v in VARIANTS:
        assert frames[f"/nav/{v}/state"].height > DURATION_S * 64
    assert frames["/imu/raw"].height == pytest.approx(DURATION_S * 64, abs=2)


def test_demo_rerun_recording(demo_run):
    _rc, _text, out = demo_run
    try:
        import pipeline.view.rerun_view  # noqa: F401
    except ModuleNotFoundError:
        assert not (out / "long-drive.rrd").exists()
        return
    rrd = out / "long-drive.rrd"
    assert rrd.is_file() and rrd.stat().st_size > 10_000
    assert rrd.read_bytes()[:4] == b"RRF2"
