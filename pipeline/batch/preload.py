"""Imported once by the fork server of ``insgps batch`` (the ``forkserver`` start method's
preload, :data:`pipeline.batch.runner.PRELOAD`). What follows happens at import only in that
server (the batch process sets :data:`VARIANTS_ENV` in the server's environment); anywhere
else importing it just defines the functions.

* The fork server dies with the batch process: prctl(2) ``PR_SET_PDEATHSIG`` = SIGKILL
  (Linux; the batch process started the server). Every worker is forked from the server and
  sets the same signal for itself (:func:`pipeline.batch.runner._watch_parent`), so killing the
  batch process, even with SIGKILL, ends the server and then the workers at once: none goes
  on writing outputs as an orphan.
* The processing modules are imported here once, and :func:`warm` processes a short
  synthetic recording in a temporary directory, so that numba has loaded the cached
  machine code of the processing kernels before any worker is forked: a worker starts with
  them loaded (its first file costs what the others cost) and the cache is loaded once per
  batch instead of once per worker. The variants warmed are those of the batch
  (:data:`VARIANTS_ENV`, set by the batch process when it starts the server).
"""

from __future__ import annotations

import os
import signal
import sys

#: environment variable carrying the batch's ``--variants`` to the fork server ('' = default,
#: :data:`NO_WARM` = no warm-up)
VARIANTS_ENV = "INSGPS_BATCH_VARIANTS"
NO_WARM = "off"
WARM_DURATION_S = 40.0
WARM_RATE_HZ = 64


def die_with_parent(sig: int = signal.SIGKILL) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent exits (Linux
    prctl(2) ``PR_SET_PDEATHSIG``, option 1). Returns False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl(1, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def write_warm_recording(path, duration_s: float = WARM_DURATION_S, rate_hz: int = WARM_RATE_HZ):
    """A recording with the channels and field types of ``insgps ingest``'s output, for a
    level vehicle heading north: at rest for 10 s, then 1 m/s^2 forward for 10 s, then
    10 m/s; GPS fixes and velocities at 1 Hz.

    The IMU increments are those of this motion on a flat, non-rotating Earth: dtheta = 0,
    dv = (a_x dt, 0, -g dt) (specific force f_b = a - g_n, NED, g = 9.80665 m/s^2); the
    fixes follow the same motion. It is only meant to run every step of the processing (its
    accuracy is not looked at).
    """
    import numpy as np

    from navcore.ins.units import RAD_TO_DEG
    from pipeline.mcap.writer import McapBulkWriter

    g = 9.80665
    dt = 1.0 / rate_hz
    n = int(duration_s * rate_hz)
    t_s = np.arange(1, n + 1) * dt
    acc = np.where((t_s > 10.0) & (t_s <= 20.0), 1.0, 0.0)
    t0_ns = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z
    t_imu = t0_ns + np.round(t_s * 1e9).astype(np.int64)
    dv = np.zeros((n, 3))
    dv[:, 0] = acc * dt
    dv[:, 2] = -g * dt
    tg = np.arange(1.0, duration_s + 0.5, 1.0)
    v = np.clip(tg - 10.0, 0.0, 10.0)
    north = np.where(tg <= 10.0, 0.0, np.where(tg <= 20.0, 0.5 * (tg - 10.0) ** 2, 50.0 + 10.0 * (tg - 20.0)))
    lat0, lon0, h0 = 0.8, 0.2, 100.0  # rad, rad, m
    lat = lat0 + north / 6_378_137.0
    m = tg.size
    t_gps = t0_ns + np.round(tg * 1e9).astype(np.int64)
    cov = np.zeros((m, 9))
    cov[:, 0] = cov[:, 4] = 2.0 ** 2
    cov[:, 8] = 4.0 ** 2
    nan = np.full(m, np.nan)
    with McapBulkWriter(path) as w:
        ch_imu = w.add_channel("/imu/raw", "insgps.ImuIncrements", metadata={"frame_id": "imu"})
        ch_fix = w.add_channel("/gps/fix", "foxglove.LocationFix", metadata={"frame_id": "gps"})
        ch_vel = w.add_channel("/gps/velocity", "insgps.GpsVelocity")
        ch_q = w.add_channel("/gps/quality", "insgps.GpsQuality")
        w.write(ch_imu, t_imu, {
            "dtheta_x_rad": np.zeros(n), "dtheta_y_rad": np.zeros(n), "dtheta_z_rad": np.zeros(n),
            "dv_x_m_per_s": dv[:, 0], "dv_y_m_per_s": dv[:, 1], "dv_z_m_per_s": dv[:, 2],
            "dt_s": np.full(n, dt), "counter": (np.arange(n) % 256).astype(np.uint8),
            "status": np.zeros(n, np.uint8)})
        w.write(ch_fix, t_gps, {
            "latitude": lat * RAD_TO_DEG, "longitude": np.full(m, lon0 * RAD_TO_DEG),
            "altitude": np.full(m, h0), "position_covariance": cov,
            "position_covariance_type": np.full(m, 2, np.uint32), "frame_id": "gps"})
        w.write(ch_vel, t_gps, {
            "vel_n_m_per_s": v, "vel_e_m_per_s": np.zeros(m), "vel_d_m_per_s": np.zeros(m),
            "speed_m_per_s": v, "course_deg": np.zeros(m), "sigma_speed_m_per_s": nan})
        w.write(ch_q, t_gps, {
            "fix_type": np.full(m, 3, np.uint32), "num_satellites": np.full(m, 9, np.uint32),
            "hdop": np.full(m, 0.9), "vdop": np.full(m, 1.4), "pdop": np.full(m, 1.7),
            "sigma_lat_m": np.full(m, 2.0), "sigma_lon_m": np.full(m, 2.0), "sigma_alt_m": np.full(m, 4.0)})
        w.add_metadata("insgps.mounting", {"imu_rotation_deg": "[0.0, 0.0, 0.0]", "lever_arm_m": "[0.0, 0.0, 0.0]"})
    return path


def warm(variants: str | None = None) -> bool:
    """Process :func:`write_warm_recording` with ``variants`` in a temporary directory
    (removed afterwards). Best effort: False (and nothing else) if anything fails; a worker
    then loads what it needs itself."""
    import shutil
    import tempfile
    from pathlib import Path

    from pipeline.processing.process import process_recording

    d = Path(tempfile.mkdtemp(prefix="insgps-warm-"))
    try:
        rec = write_warm_recording(d / "warm.mcap")
        process_recording(rec, d / "warm.nav.mcap", variants=variants or None, workers=1)  # no threads before fork
        return True
    except Exception:  # noqa: BLE001 - warming must never stop a batch
        return False
    finally:
        shutil.rmtree(d, ignore_errors=True)


if VARIANTS_ENV in os.environ:  # in the fork server (the batch process sets it for the server only)
    # no garbage collection during the boot: it creates only long-lived objects, which the
    # collector would visit again and again (pipeline.runtime.gcpolicy); the workers turn it
    # back on
    import gc  # noqa: E402

    from pipeline.runtime.gcpolicy import pause as _pause  # noqa: E402

    _pause()
    # (if the batch process was gone before this, no worker can have been asked for and the
    # server ends by itself: its "alive" pipe is at end of file)
    die_with_parent()
    from pipeline import runtime  # noqa: E402

    # the fork server is an insgps process (started by exec: the batch command's settings are
    # not inherited, bar the environment): one BLAS thread, the allocator, numba's fast
    # start-up, before numpy and numba are imported; its workers are forked with them
    runtime.apply()
    import pipeline.processing.process  # noqa: E402,F401  (import once, fork many)

    _spec = os.environ.pop(VARIANTS_ENV)
    if _spec != NO_WARM:
        warm(_spec)
    # what is alive now lives on in every worker: leave it out of the garbage collector's
    # passes, which would otherwise write to (and so copy) those pages in each worker
    # (gc.freeze, Python documentation of the gc module, "before a POSIX fork() call"). No
    # collection first: the boot leaves ~1,000 objects of garbage, and a full pass over the
    # ~100,000 alive costs 0.06-0.15 s (pipeline.runtime.gcpolicy)
    gc.freeze()
