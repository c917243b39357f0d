"""A reference trajectory as the channel ``/truth/state`` (``insgps.NavState``), so that the
viewer and the dataframe API show it beside the solutions.

The truth is read with :func:`pipeline.processing.evaluate.load_truth` (the simulator's
``truth.parquet`` or any Parquet/CSV with time, latitude, longitude, height and optionally
NED velocity and roll/pitch/yaw). Fields the truth does not have are NaN; the quaternion
``q_nb`` is built from the Euler angles (ZYX, :func:`navcore.ins.rotations.quat_from_euler_batch`);
every ``sigma_*`` is 0 (the reference is exact by definition) and ``mode`` is 0 (not
meaningful for a truth).

Use :func:`truth_writer` as the ``extra`` hook of :func:`pipeline.processing.process.process_recording`
to add the channel in the same pass that writes the processed recording (the ``/truth/``
prefix should then be among ``replace_prefixes`` so that reprocessing replaces it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from navcore.metrics import TruthTrack
from navcore.ins.units import RAD_TO_DEG

TRUTH_TOPIC = "/truth/state"
TRUTH_PREFIX = "/truth/"


def truth_state_columns(truth: TruthTrack) -> dict[str, np.ndarray]:
    """``insgps.NavState`` columns (degrees, m, m/s) of a truth trajectory.

    Parameters
    ----------
    truth : TruthTrack with N rows.

    Returns
    -------
    dict of (N,) arrays keyed by NavState field name (without ``t_ns``).
    """
    from navcore.ins.rotations import quat_from_euler_batch

    n = truth.t_s.shape[0]
    nan = np.full(n, np.nan)
    vel = truth.vel_n if truth.vel_n is not None else np.full((n, 3), np.nan)
    if truth.euler_rad is not None:
        e = np.asarray(truth.euler_rad, dtype=np.float64)
        q = np.asarray(quat_from_euler_batch(np.ascontiguousarray(e[:, 0]), np.ascontiguousarray(e[:, 1]),
                                             np.ascontiguousarray(e[:, 2])))
        e_deg = e * RAD_TO_DEG
    else:
        q = np.full((n, 4), np.nan)
        e_deg = np.full((n, 3), np.nan)
    zero = np.zeros(n)
    cols = {
        "lat_deg": truth.lat_rad * RAD_TO_DEG,
        "lon_deg": truth.lon_rad * RAD_TO_DEG,
        "height_m": np.asarray(truth.height_m, dtype=np.float64),
        "vel_n_m_per_s": vel[:, 0], "vel_e_m_per_s": vel[:, 1], "vel_d_m_per_s": vel[:, 2],
        "roll_deg": e_deg[:, 0], "pitch_deg": e_deg[:, 1], "yaw_deg": e_deg[:, 2],
        "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
        "mode": np.zeros(n, np.uint32),
    }
    for k in ("sigma_pos_n_m", "sigma_pos_e_m", "sigma_pos_d_m", "sigma_vel_n_m_per_s",
              "sigma_vel_e_m_per_s", "sigma_vel_d_m_per_s"):
        cols[k] = zero
    for k in ("sigma_roll_deg", "sigma_pitch_deg", "sigma_yaw_deg"):
        cols[k] = zero if truth.euler_rad is not None else nan
    return cols


def write_truth(writer, t_ns: np.ndarray, truth: TruthTrack, source: str = "") -> dict[str, int]:
    """Add ``/truth/state`` to an open :class:`pipeline.mcap.writer.McapBulkWriter`.

    Returns ``{"/truth/state": N}``.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    cid = writer.add_channel(TRUTH_TOPIC, "insgps.NavState", metadata={"source": source})
    writer.write(cid, t_ns, truth_state_columns(truth))
    return {TRUTH_TOPIC: int(t_ns.shape[0])}


def truth_writer(truth_path: str | Path) -> Callable[[object], dict[str, int]]:
    """An ``extra`` hook for :func:`pipeline.processing.process.process_recording` that adds the truth
    read from ``truth_path`` (read now, so a bad file fails before processing)."""
    from pipeline.processing.evaluate import load_truth

    truth_path = Path(truth_path)
    t_ns, truth = load_truth(truth_path)

    def hook(writer) -> dict[str, int]:
        return write_truth(writer, t_ns, truth, source=truth_path.name)

    return hook
