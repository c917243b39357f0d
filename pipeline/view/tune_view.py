"""The Rerun view of a tune: the GNSS innovations and their NIS with the starting and the
tuned configuration, side by side (``insgps tune --rrd``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_tune_rrd(recording: str | Path, res, rrd_path: str | Path, *, config_path=None) -> Path:
    """Run ``ekf15`` with the starting and the tuned scales of ``res`` (a
    :class:`pipeline.imu.tune.TuneResult`) and write their GNSS position innovations (N, E, D),
    NIS per degree of freedom and the chi-square gate to ``rrd_path`` (atomically)."""
    import rerun as rr

    from navcore.engine.prepare import prepare
    from navcore.engine.nav_types import MEAS_GPS_POS

    from pipeline.mcap.atomic import atomic_path
    from pipeline.processing.config import _filter_config, load_config
    from pipeline.processing.inputs import read_engine_inputs
    from pipeline.imu.tune import _Runner

    doc, _ = load_config(config_path)
    inputs, recording_hdr = read_engine_inputs(recording, doc)
    prep = prepare(inputs.imu, inputs.gps, _filter_config(doc, config_path, recording_hdr.metadata), inputs.mounting)
    runner = _Runner(prep, None, lambda *a: None)
    rec = rr.RecordingStream("insgps-tune", recording_id=Path(recording).stem)
    for name, scales in (("before", {}), ("after", res.scales)):
        inn = runner.run(scales).innovations
        k = np.asarray(inn.kind) == MEAS_GPS_POS
        t_ns = inputs.t0_ns + np.round(np.asarray(inn.t_s)[k] * 1e9).astype(np.int64)
        z = np.asarray(inn.z, dtype=np.float64).reshape(-1, 3)[k]
        dof = np.maximum(np.count_nonzero(np.isfinite(z), axis=1), 1)
        nis = np.asarray(inn.nis, dtype=np.float64)[k] / dof
        times = [rr.TimeColumn("time", timestamp=t_ns.astype("datetime64[ns]"))]
        rec.log(f"/nis/{name}", rr.SeriesPoints(names=[f"NIS/dof {name}"]), static=True)
        rr.send_columns(f"/nis/{name}", indexes=times, columns=rr.Scalars.columns(scalars=nis), recording=rec)
        rec.log(f"/innovation/{name}", rr.SeriesLines(names=["N", "E", "D"]), static=True)
        rr.send_columns(f"/innovation/{name}", indexes=times, columns=rr.Scalars.columns(scalars=z), recording=rec)
    with atomic_path(rrd_path) as tmp:
        rec.save(str(tmp))
        rec.flush()
        rec.disconnect()
    return Path(rrd_path)
