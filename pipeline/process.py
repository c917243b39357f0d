"""One processing run: recording in, recording + ``/nav/<variant>/*`` channels out.

:func:`process_recording` streams the recording (:func:`read_engine_inputs`: chunk by chunk,
the IMU decoded straight into the engine's arrays, no message bytes kept), builds the engine
inputs (:class:`navcore.nav_types.ImuData`, :class:`~navcore.nav_types.GpsData`,
:class:`~navcore.nav_types.Mounting`), runs the requested variants
(:func:`navcore.engine.run_variants`) and writes a NEW recording holding

* every input channel unchanged, copied record for record (same data bytes, log time,
  publish time and sequence; an input chunk holding only such channels is copied as it is,
  see :func:`write_output`), except channels under a replaced prefix (``/nav/`` by
  default): processing an output again replaces its ``/nav`` channels, never duplicates them;
* per variant ``v``:

  ==========================  =======================  ====================================
  topic                       schema                   rate
  ==========================  =======================  ====================================
  ``/nav/v/state``            ``insgps.NavState``      IMU rate (every navigation state)
  ``/nav/v/fix``              ``foxglove.LocationFix`` :data:`FIX_RATE_HZ` (decimated state,
                                                       ENU covariance from the sigmas)
  ``/nav/v/ins_error``        ``insgps.InsError``      filter epochs (when the variant has)
  ``/nav/v/kf1``              ``insgps.Kf1State``      filter epochs, variants with KF1
  ``/nav/v/kf2``              ``insgps.Kf2State``      filter epochs, variants with KF2
  ``/nav/v/innovations``      ``insgps.Innovation``    every measurement offered
  ``/nav/v/mode``             ``insgps.Mode``          filter epochs (or mode changes)
  ``/nav/v/events``           ``foxglove.Log``         switches, outages, rejections, ...
  ==========================  =======================  ====================================

* metadata: the input's records (except an old ``insgps.provenance``) and a new
  ``insgps.provenance`` record: package ``version``, ``variants``, ``config_toml`` (the text
  of ``--config``, empty for defaults), ``config_sha256`` (SHA-256 of the *effective*
  configuration as canonical JSON, so comments and defaults spelled out do not matter),
  ``input_name`` and ``input_sha256``. No wall-clock time and no absolute path are stored,
  so the same input and configuration give byte-identical outputs on any machine.

The free-running INS ``ins_only`` is always run besides the requested variants: it costs
one mechanization pass and is the viewer's reference for heading drift. When it was not
asked for, its ``/nav/ins_only/state`` is written at :data:`REFERENCE_RATE_HZ` (16 Hz, the
viewer's rate), not at the IMU rate.

Writing streams too (:func:`write_output`): a second pass over the input copies its
messages chunk by chunk, the navigation messages of the same time window are encoded and
queued beside them, and chunks are written every :data:`FLUSH_BYTES`; so the memory of a run
is the engine's arrays plus a few chunks, whatever the duration. Output chunks are lz4
(:data:`OUTPUT_COMPRESSION`).

The output appears only when complete (:class:`pipeline.mcapio.McapBulkWriter` writes a
temporary file and renames it). ``in_place=True`` writes beside the input, re-reads the new
file with CRC checks, verifies every copied channel byte for byte (SHA-256 of its log times,
publish times, sequences, lengths and data, computed while copying) and every channel's
message count, and only then renames it over the input.

Times: ``t0_ns`` is the log time of the first IMU sample; navcore works in float seconds
from it and every output ``t_ns`` is ``t0_ns + round(t_s * 1e9)``.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from navcore.nav_types import (
    DEFAULT_VARIANT,
    MEAS_GPS_POS,
    MEAS_GPS_VEL,
    VARIANTS,
    GpsData,
    ImuData,
    Mounting,
    VariantResult,
)
from navcore.arrays import count_distinct, isin
from navcore.units import DEG_TO_RAD, RAD_TO_DEG

from .errors import ConfigError, InputFormatError, InsgpsError, MissingChannelError, RecordingError

IMU_TOPIC = "/imu/raw"
FIX_TOPIC = "/gps/fix"
VEL_TOPIC = "/gps/velocity"
QUALITY_TOPIC = "/gps/quality"
NAV_PREFIX = "/nav/"
PROVENANCE = "insgps.provenance"
MOUNTING = "insgps.mounting"
REFERENCE_VARIANT = "ins_only"
FIX_RATE_HZ = 8.0
"""Rate of ``/nav/<v>/fix`` (Hz): the IMU-rate state decimated to the first sample of each
1/8 s bin; a map needs no more, and the full rate is in ``/nav/<v>/state``."""

REFERENCE_RATE_HZ = 16.0
"""Rate of ``/nav/ins_only/state`` when ``ins_only`` was not asked for but added as the
heading-drift reference (Hz): the viewer's rate for IMU-rate series; asked for (``--variants
ins_only,...`` or ``all``) it is written at the IMU rate like every variant."""

GPS_VEL_MATCH_NS = 50_000_000
"""A /gps/velocity message belongs to the fix with the nearest time within 50 ms."""

# foxglove.Log levels (foxglove schema Log.Level)
_LOG_INFO, _LOG_WARNING = 2, 3
_WARNING_EVENTS = {"outage_start", "fix_rejected", "imu_gap", "bad_sample", "filter_reset"}


# ============================================================================================
# Configuration and variants


#: The default variant of a recording whose IMU the file names as the paper's BP3010 (and of
#: a recording that says nothing of its sources): the paper's structure, streamed in bounded
#: memory. Any other IMU gets :data:`navcore.nav_types.DEFAULT_VARIANT`, the full-state EKF
#: (the most accurate causal variant on the real recordings, README "Real recordings").
PAPER_DEFAULT_VARIANT = "combined_constrained"


def default_variant(metadata: dict[str, dict[str, str]] | None) -> str:
    """The default variant for a recording with this metadata (see
    :data:`PAPER_DEFAULT_VARIANT`)."""
    sources = (metadata or {}).get("insgps.sources")
    if not sources or sources.get("imu_format", "") in _NAMED_IMU_PROFILES:
        return PAPER_DEFAULT_VARIANT
    return DEFAULT_VARIANT


def resolve_variants(spec: str | Sequence[str] | None, metadata: dict | None = None) -> tuple[str, ...]:
    """The variant names to run.

    ``None`` -> ``(default_variant(metadata), "ins_only")``; ``"all"`` -> every name of
    :data:`navcore.nav_types.VARIANTS`; a comma list (or a sequence) -> those names in that
    order, duplicates removed, ``ins_only`` appended when absent (the heading-drift
    reference).

    Raises
    ------
    ConfigError
        Unknown variant name (the message lists the known ones).
    """
    if spec is None:
        names = [default_variant(metadata)]
    elif isinstance(spec, str):
        if spec.strip() == "all":
            return tuple(VARIANTS)
        names = [s.strip() for s in spec.split(",") if s.strip()]
    else:
        names = [str(s) for s in spec]
        if names == ["all"]:
            return tuple(VARIANTS)
    if not names:
        raise ConfigError("empty variant list")
    out: list[str] = []
    for n in names:
        if n not in VARIANTS:
            raise ConfigError(f"unknown variant {n!r} (known: {', '.join(VARIANTS)}, or 'all')")
        if n not in out:
            out.append(n)
    if REFERENCE_VARIANT not in out:
        out.append(REFERENCE_VARIANT)
    return tuple(out)


def reference_added(spec: str | Sequence[str] | None) -> bool:
    """True when :func:`resolve_variants` adds ``ins_only`` only as the heading-drift
    reference (it was not asked for): its state is then written at
    :data:`REFERENCE_RATE_HZ`."""
    if spec is None:
        return True
    if isinstance(spec, str):
        names = [s.strip() for s in spec.split(",") if s.strip()]
    else:
        names = [str(s) for s in spec]
    return names != ["all"] and REFERENCE_VARIANT not in names


def load_config(path: str | Path | None) -> tuple[dict, str]:
    """Parse a TOML configuration (``docs/config.md``) and check it.

    Returns
    -------
    (dict, str)
        The parsed document and its text (``({}, "")`` for ``None``).

    Raises
    ------
    ConfigError
        Unreadable file, TOML syntax error (with the line), or an unknown section / key or
        bad value (the message names the key), always naming the file.
    """
    if path is None:
        return {}, ""
    path = Path(path)
    if path.exists():
        from .paths import regular_input

        try:
            regular_input(path, "configuration")
        except InsgpsError as e:
            raise ConfigError(e.message, path=path) from None
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read configuration: {e.strerror or e}", path=path) from e
    except UnicodeDecodeError as e:
        raise ConfigError(f"configuration is not UTF-8 text: {e}", path=path) from e
    import tomllib  # (only with a configuration: 5-7 ms of every process's start otherwise)

    try:
        doc = tomllib.loads(text)
    except RecursionError:
        raise ConfigError("invalid TOML: nested too deeply", path=path) from None
    except tomllib.TOMLDecodeError as e:
        import re

        msg = str(e)
        m = re.search(r"\(at line (\d+), column \d+\)", msg)
        line = getattr(e, "lineno", None) or (int(m.group(1)) if m else None)
        raise ConfigError(f"invalid TOML: {msg}", path=path, line=line) from e
    _filter_config(doc, path)
    return doc, text


#: IMU formats whose part the file names: their profile is the default configuration's base.
_NAMED_IMU_PROFILES = {"bp3010": "table2"}


def base_config(metadata: dict[str, dict[str, str]] | None):
    """The configuration that missing keys take, from what the recording says of its IMU:
    a BP3010 capture (``insgps.sources`` ``imu_format``) the paper's ``table2`` profile;
    any other IMU the generic consumer-MEMS defaults with the white noise measured at rest
    and the platform from the GNSS track (:meth:`navcore.filter_config.FilterConfig.
    generic_mems`)."""
    from navcore.filter_config import FilterConfig

    fmt = ((metadata or {}).get("insgps.sources") or {}).get("imu_format", "")
    if fmt in _NAMED_IMU_PROFILES:
        return FilterConfig.from_profile(_NAMED_IMU_PROFILES[fmt])
    if not metadata or "insgps.sources" not in metadata:
        # not an insgps recording (a test's or another tool's): the library's default
        return FilterConfig.from_profile("table2")
    return FilterConfig.generic_mems()


def _filter_config(doc: dict, path: str | Path | None, metadata: dict | None = None):
    from navcore.filter_config import FilterConfig

    try:
        return FilterConfig.from_dict(doc, base=base_config(metadata))
    except (ValueError, TypeError) as e:
        raise ConfigError(f"configuration: {e}", path=path) from e


def _mounting_from(doc: dict, metadata: dict[str, dict[str, str]], path) -> tuple[np.ndarray, np.ndarray]:
    """(imu_rotation_deg (3,), lever_arm_m (3,)): config [mounting] keys override the
    recording's ``insgps.mounting`` metadata, which overrides zeros."""
    rot = np.zeros(3)
    lever = np.zeros(3)
    md = metadata.get(MOUNTING, {})
    for key, target in (("imu_rotation_deg", rot), ("lever_arm_m", lever)):
        if key in md:
            try:
                raw = md[key].strip()
                vals = json.loads(raw) if raw.startswith("[") else [float(x) for x in raw.split(",")]
                if not isinstance(vals, list) or any(isinstance(x, bool) for x in vals):
                    raise ValueError("not a list of numbers")  # JSON true is not 1.0
                v = np.asarray(vals, dtype=np.float64).reshape(3)
            except (ValueError, TypeError, RecursionError) as e:
                raise RecordingError(f"metadata {MOUNTING}.{key} is not a 3-vector: {md[key]!r}",
                                     path=path) from e
            target[:] = v
    cfg_m = doc.get("mounting", {}) if isinstance(doc.get("mounting", {}), dict) else {}
    for key, target in (("imu_rotation_deg", rot), ("lever_arm_m", lever)):
        if key in cfg_m:
            target[:] = np.asarray(cfg_m[key], dtype=np.float64).reshape(3)
    return rot, lever


def config_digest(config) -> str:
    """SHA-256 (hex) of a :class:`navcore.filter_config.FilterConfig` as canonical JSON."""
    return hashlib.sha256(json.dumps(config.to_dict(), sort_keys=True).encode()).hexdigest()


def file_sha256(path: str | Path, block: int = 1 << 22) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while b := f.read(block):
            h.update(b)
    return h.hexdigest()


def package_version() -> str:
    from navcore import __version__

    return __version__


# ============================================================================================
# Results


@dataclass
class VariantSummary:
    """Per-variant figures of one run.

    states : navigation states written (IMU rate); epochs : filter epochs;
    fixes_rejected : GPS epochs with a rejected position or velocity innovation;
    gps_pos_nis_mean : mean normalized innovation squared of the GPS positions per degree
        of freedom (1 for a filter whose covariance matches its errors; NaN without fixes),
        over ``gps_pos_nis_count`` fixes; ``nis_consistent``: the mean inside
        :data:`NIS_CONSISTENT_BAND` (a factor of two either way in variance), None without
        fixes;
    outages : GPS outages detected; mode_switches : feedback <-> feed-forward switches;
    events : events written.
    """

    name: str
    states: int
    epochs: int
    fixes_rejected: int
    outages: int
    mode_switches: int
    events: int
    gps_pos_nis_mean: float = float("nan")
    gps_pos_nis_count: int = 0
    nis_consistent: bool | None = None

    def add_nis(self, mean: float, count: int) -> None:
        """Merge the GPS-position NIS of ``count`` more fixes with mean ``mean``."""
        if count <= 0:
            return
        n = self.gps_pos_nis_count
        self.gps_pos_nis_mean = mean if n == 0 else (self.gps_pos_nis_mean * n + mean * count) / (n + count)
        self.gps_pos_nis_count = n + count
        lo, hi = NIS_CONSISTENT_BAND
        self.nis_consistent = bool(lo <= self.gps_pos_nis_mean <= hi)


#: Band of the mean GPS-position NIS per degree of freedom inside which a variant is called
#: consistent: its covariance within a factor of two of its innovations' scatter.
NIS_CONSISTENT_BAND = (0.5, 2.0)


@dataclass
class ProcessResult:
    """What :func:`process_recording` did.

    timing : seconds per phase, ``read_s`` (read + decode + engine inputs), ``run_s``
        (mechanization + filters), ``write_s`` (encode + write + rename), ``verify_s``
        (``in_place`` only), ``total_s``. With more than one thread the engine runs beside
        the writer: ``run_s`` is the engine thread's time and ``write_s`` the rest of the
        write pass's wall time, so that the phases still add up to ``total_s``.
    """

    input: str
    output: str
    input_sha256: str
    config_sha256: str
    variants: list[VariantSummary]
    imu_samples: int
    gps_fixes: int
    input_bytes: int
    output_bytes: int
    in_place: bool = False
    timing: dict[str, float] = field(default_factory=dict)
    ros2: dict | None = None  # a ROS 2 bag's conversion report (topics, time offsets, repairs)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["variants"] = {v.name: {k: x for k, x in asdict(v).items() if k != "name"} for v in self.variants}
        return d


# ============================================================================================
# Reading


@dataclass
class EngineInputs:
    """The recording turned into engine inputs (see :func:`engine_inputs`)."""

    t0_ns: int
    imu: ImuData
    gps: GpsData
    mounting: Mounting
    imu_rotation_deg: np.ndarray
    lever_arm_m: np.ndarray


def _decode(recording, topic: str) -> tuple[np.ndarray, dict]:
    """(log_time (N,), columns) of one channel with its bulk codec (schema from the file)."""
    from .protocodec import CodecError, codec_for_schema

    ch = recording.channel(topic)
    sch = recording.schemas.get(ch.schema_id)
    if sch is None or sch.encoding != "protobuf" or ch.message_encoding != "protobuf":
        raise RecordingError("channel is not protobuf-encoded", path=recording.path, topic=topic)
    msgs = recording.messages(ch.id)
    try:
        cols = codec_for_schema(sch.name, sch.data).decode(msgs.data, msgs.offsets)
    except (CodecError, KeyError, TypeError, ValueError) as e:
        raise RecordingError(f"cannot decode {sch.name}: {e}", path=recording.path, topic=topic) from e
    if not isinstance(cols, dict):
        raise RecordingError(f"schema {sch.name} has no bulk codec", path=recording.path, topic=topic)
    return msgs.log_time, cols


_IMU_FIELDS = ("dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_m_per_s", "dv_y_m_per_s",
               "dv_z_m_per_s", "dt_s")
_GPS_TOPICS = (FIX_TOPIC, VEL_TOPIC, QUALITY_TOPIC)


def _need(cols: dict, names: Sequence[str], recording, topic: str) -> None:
    missing = [n for n in names if n not in cols]
    if missing:
        raise RecordingError(f"missing fields {', '.join(missing)}", path=recording.path, topic=topic)


def sanitize_imu(t_ns, dtheta, dv, dt):
    """Order IMU samples by time and drop the ones the mechanization cannot use: non-finite
    increments or sample period, a period <= 0, and repeated timestamps (the first sample of
    a time is kept). A dropped sample becomes a gap on the time axis, which the engine
    reports as an ``imu_gap`` event; nothing is interpolated.

    Returns ``(t_ns, dtheta, dv, dt, n_dropped)``.
    """
    if (np.diff(t_ns) < 0).any():
        order = np.argsort(t_ns, kind="stable")
        t_ns, dtheta, dv, dt = t_ns[order], dtheta[order], dv[order], dt[order]
    # a row sum is finite when every term is; one that overflows (terms ~1e308, no physical
    # increment) drops its sample too
    ok = np.isfinite(dtheta.sum(axis=1) + dv.sum(axis=1) + dt) & (dt > 0)
    ok[1:] &= t_ns[1:] != t_ns[:-1]
    n_bad = int(ok.size - np.count_nonzero(ok))
    if n_bad:
        t_ns, dtheta, dv, dt = t_ns[ok], dtheta[ok], dv[ok], dt[ok]
    return t_ns, dtheta, dv, dt, n_bad


def engine_inputs(recording, doc: dict | None = None, *, imu: tuple[int, ImuData] | None = None) -> EngineInputs:
    """Build ImuData / GpsData / Mounting from a :class:`pipeline.mcapio.Recording`.

    * ``/imu/raw`` (``insgps.ImuIncrements``): increments and ``dt_s``; ``t0_ns`` = first log
      time; messages are taken in log-time order.
    * ``/gps/fix`` (``foxglove.LocationFix``): latitude/longitude (deg -> rad), altitude
      (ellipsoidal height, m); 1-sigma N, E, D from the ENU ``position_covariance`` diagonal
      (elements 4, 0, 8) when ``position_covariance_type`` > 0, NaN otherwise (the engine
      then uses ``filter.gps_pos_sigma_m``). Fixes whose ``/gps/quality`` at the same time
      says "no fix" (``fix_type`` 0) or "time only" (5) are dropped.
    * ``/gps/velocity`` (``insgps.GpsVelocity``): NED velocity of the fix within 50 ms, NaN
      if none; horizontal sigma from ``sigma_speed_m_per_s`` (NaN -> config default).

    ``imu=(t0_ns, ImuData)`` supplies the IMU already decoded (see :func:`read_engine_inputs`,
    which streams it); ``recording`` then needs no ``/imu/raw`` messages, only its channel.

    Raises
    ------
    MissingChannelError
        No ``/imu/raw`` or no ``/gps/fix`` channel, or no IMU message.
    RecordingError
        A channel does not decode or lacks fields.
    """
    doc = doc or {}
    topics = set(recording.topics)
    for t in (IMU_TOPIC, FIX_TOPIC):
        if t not in topics:
            raise MissingChannelError("required channel missing", path=recording.path, topic=t)
    if imu is None:
        t_imu, c = _decode(recording, IMU_TOPIC)
        _need(c, _IMU_FIELDS, recording, IMU_TOPIC)
        if t_imu.shape[0] < 2:
            raise MissingChannelError("fewer than 2 IMU samples", path=recording.path, topic=IMU_TOPIC)
        def col(name):
            return np.asarray(c[name], dtype=np.float64)

        t_imu, d, v, dt, _ = sanitize_imu(
            np.asarray(t_imu, dtype=np.int64),
            np.column_stack([col("dtheta_x_rad"), col("dtheta_y_rad"), col("dtheta_z_rad")]),
            np.column_stack([col("dv_x_m_per_s"), col("dv_y_m_per_s"), col("dv_z_m_per_s")]),
            col("dt_s"),
        )
        if t_imu.shape[0] < 2:
            raise MissingChannelError("fewer than 2 usable IMU samples", path=recording.path, topic=IMU_TOPIC)
        t0_ns = int(t_imu[0])
        imu = ImuData(t_s=(t_imu - t0_ns) * 1e-9, dtheta_b=d, dv_b=v, dt_s=dt)
    else:
        t0_ns, imu = imu

    t_fix, f = _decode(recording, FIX_TOPIC)
    _need(f, ("latitude", "longitude", "altitude"), recording, FIX_TOPIC)
    fo = np.argsort(t_fix, kind="stable")
    t_fix = t_fix[fo]
    lat = np.asarray(f["latitude"], dtype=np.float64)[fo]
    lon = np.asarray(f["longitude"], dtype=np.float64)[fo]
    alt = np.asarray(f["altitude"], dtype=np.float64)[fo]
    m = t_fix.shape[0]
    sig_pos = np.full((m, 3), np.nan)
    cov = f.get("position_covariance")
    ctype = f.get("position_covariance_type")
    # type 1 (APPROXIMATED: from the fix quality, pipeline.ingest.GGA_QUALITY_SIGMA_M) counts
    # when the configuration takes the quality sigmas (gps_quality_sigmas); so do the
    # velocity sigmas ingest derived from the same quality
    use_q = (doc.get("filter") or {}).get("gps_quality_sigmas", base_config(recording.metadata).gps_quality_sigmas)
    approx = np.zeros(m, dtype=bool)
    if cov is not None and ctype is not None:
        cov = np.asarray(cov, dtype=np.float64)[fo]
        approx = np.asarray(ctype)[fo] == 1
        known = np.asarray(ctype)[fo] >= (1 if use_q is True else 2)
        with np.errstate(invalid="ignore"):
            enu_diag = np.sqrt(np.where(cov[:, [4, 0, 8]] >= 0, cov[:, [4, 0, 8]], np.nan))
        sig_pos[known] = enu_diag[known]
    keep = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt)
    if QUALITY_TOPIC in topics:
        t_q, q = _decode(recording, QUALITY_TOPIC)
        if "fix_type" in q and t_q.shape[0]:
            bad_t = t_q[isin(np.asarray(q["fix_type"]), (0, 5))]
            keep &= ~isin(t_fix, bad_t)
    vel = np.full((m, 3), np.nan)
    sig_vel = np.full((m, 3), np.nan)
    if VEL_TOPIC in topics:
        t_v, v = _decode(recording, VEL_TOPIC)
        if t_v.shape[0] and m:
            _need(v, ("vel_n_m_per_s", "vel_e_m_per_s", "vel_d_m_per_s"), recording, VEL_TOPIC)
            vo = np.argsort(t_v, kind="stable")
            t_v = t_v[vo]
            j = np.clip(np.searchsorted(t_v, t_fix), 1, max(t_v.shape[0] - 1, 1))
            j0 = np.clip(j - 1, 0, t_v.shape[0] - 1)
            j1 = np.clip(j, 0, t_v.shape[0] - 1)
            nearest = np.where(np.abs(t_v[j0] - t_fix) <= np.abs(t_v[j1] - t_fix), j0, j1)
            ok = np.abs(t_v[nearest] - t_fix) <= GPS_VEL_MATCH_NS
            vv = np.column_stack([np.asarray(v[k], dtype=np.float64)[vo] for k in
                                  ("vel_n_m_per_s", "vel_e_m_per_s", "vel_d_m_per_s")])
            vel[ok] = vv[nearest[ok]]
            if "sigma_speed_m_per_s" in v:
                ss = np.asarray(v["sigma_speed_m_per_s"], dtype=np.float64)[vo][nearest]
                if use_q is not True:
                    ss = np.where(approx, np.nan, ss)
                sig_vel[ok, 0] = ss[ok]
                sig_vel[ok, 1] = ss[ok]
    gps = GpsData(
        t_s=(t_fix[keep] - t0_ns) * 1e-9,
        lat_rad=lat[keep] * DEG_TO_RAD,
        lon_rad=lon[keep] * DEG_TO_RAD,
        height_m=alt[keep],
        vel_n=vel[keep],
        sigma_pos_ned_m=sig_pos[keep],
        sigma_vel_ned_m_per_s=sig_vel[keep],
    )
    rot, lever = _mounting_from(doc, recording.metadata, recording.path)
    from navcore.rotations import dcm_from_euler

    r, p, y = rot * DEG_TO_RAD
    mounting = Mounting(C_vb=np.asarray(dcm_from_euler(r, p, y)), lever_arm_b=lever.copy())
    return EngineInputs(t0_ns, imu, gps, mounting, rot, lever)


class _ImuColumns:
    """IMU samples decoded batch by batch into preallocated arrays (capacity from the
    summary's message count when there is one, doubled when exceeded)."""

    def __init__(self, capacity: int) -> None:
        self.n = 0
        self._alloc(max(int(capacity), 1024))

    def _alloc(self, cap: int) -> None:
        old = getattr(self, "t_ns", None)
        t, d, v, dt = np.empty(cap, np.int64), np.empty((cap, 3)), np.empty((cap, 3)), np.empty(cap)
        if old is not None:
            n = self.n
            t[:n], d[:n], v[:n], dt[:n] = self.t_ns[:n], self.dtheta[:n], self.dv[:n], self.dt[:n]
        self.t_ns, self.dtheta, self.dv, self.dt = t, d, v, dt

    def add(self, t_ns: np.ndarray, cols: dict) -> None:
        k = t_ns.shape[0]
        a, b = self.n, self.n + k
        if b > self.t_ns.shape[0]:
            self._alloc(max(2 * self.t_ns.shape[0], b))
        self.t_ns[a:b] = t_ns
        for j, name in enumerate(_IMU_FIELDS[:3]):
            self.dtheta[a:b, j] = cols[name]
        for j, name in enumerate(_IMU_FIELDS[3:6]):
            self.dv[a:b, j] = cols[name]
        self.dt[a:b] = cols["dt_s"]
        self.n = b

    def finish(self, path) -> tuple[int, ImuData]:
        n = self.n
        if n < 2:
            raise MissingChannelError("fewer than 2 IMU samples", path=path, topic=IMU_TOPIC)
        t, d, v, dt = self.t_ns[:n], self.dtheta[:n], self.dv[:n], self.dt[:n]
        if n < 0.8 * self.t_ns.shape[0]:  # do not keep a mostly empty allocation alive
            t, d, v, dt = t.copy(), d.copy(), v.copy(), dt.copy()
        t, d, v, dt, _ = sanitize_imu(t, d, v, dt)
        if t.shape[0] < 2:
            raise MissingChannelError("fewer than 2 usable IMU samples", path=path, topic=IMU_TOPIC)
        del self.t_ns, self.dtheta, self.dv, self.dt
        t0_ns = int(t[0])
        t_s = (t - t0_ns).astype(np.float64)  # int64 difference first: exact
        t_s *= 1e-9
        return t0_ns, ImuData(t_s=t_s, dtheta_b=d, dv_b=v, dt_s=dt)


def read_engine_inputs(path: str | Path, doc: dict | None = None):
    """Stream a recording once and build the engine inputs without holding its messages.

    The IMU channel is decoded chunk by chunk (:func:`pipeline.mcapio.iter_batches`) straight
    into the arrays of :class:`navcore.nav_types.ImuData` (64 bytes per sample, no message
    bytes kept); the GPS channels (small) are gathered and decoded as in
    :func:`engine_inputs`, which gives the same result as ``engine_inputs(read_recording(path),
    doc)``.

    Returns
    -------
    (EngineInputs, Recording)
        The inputs, and the recording's header: schemas, channels and metadata of every
        channel, messages of the GPS channels only (what :func:`write_output` needs to copy
        the input in a second streaming pass).

    Raises
    ------
    MissingChannelError, RecordingError
    """
    from .mcapio import ChannelMessages, Recording, open_batches, summary_message_counts

    path = Path(path)
    stream = open_batches(path, topics=(IMU_TOPIC, *_GPS_TOPICS))
    counts = summary_message_counts(path) or {}
    imu_cid = None
    decode = _ImuDecoder(stream, path)
    cols: _ImuColumns | None = None
    parts: dict[int, list] = {}
    for batch in stream:
        if imu_cid is None:
            imu_cid = next((c.id for c in stream.channels.values() if c.topic == IMU_TOPIC), None)
        for cid, msgs in batch.messages.items():
            if cid != imu_cid:
                parts.setdefault(cid, []).append(msgs.compact())
                continue
            c = decode(cid, msgs)
            if cols is None:
                cols = _ImuColumns(counts.get(cid, 1 << 16))
            cols.add(msgs.log_time, c)
    header = Recording(str(path), stream.profile, stream.library, dict(stream.schemas), dict(stream.channels),
                       {name: md for name, md in stream.metadata_records}, list(stream.metadata_records),
                       {cid: ChannelMessages.concat(parts.get(cid, [])) for cid in stream.channels
                        if cid != imu_cid},
                       stream.report)
    if IMU_TOPIC not in header.topics or FIX_TOPIC not in header.topics:
        return engine_inputs(header, doc), header  # raises MissingChannelError
    if cols is None:
        raise MissingChannelError("fewer than 2 IMU samples", path=path, topic=IMU_TOPIC)
    return engine_inputs(header, doc, imu=cols.finish(path)), header


@dataclass
class ImuScan:
    """What the first pass saw of ``/imu/raw``: ``messages`` read, ``ordered`` (log times
    non-decreasing through the file: the IMU can then be processed as it is read) and the
    file's ``sha256`` (hex), computed from the bytes the pass read."""

    messages: int = 0
    ordered: bool = True
    t_first_ns: int | None = None
    t_last_ns: int | None = None
    sha256: str | None = None


class _ImuDecoder:
    """Decodes ``/imu/raw`` batches (bulk codec, schema from the file) into columns."""

    def __init__(self, stream, path) -> None:
        self.stream = stream
        self.path = path
        self.codec = None

    def __call__(self, cid: int, msgs) -> dict:
        from .protocodec import CodecError, codec_for_schema

        path = self.path
        if self.codec is None:
            ch = self.stream.channels[cid]
            sch = self.stream.schemas.get(ch.schema_id)
            if sch is None or sch.encoding != "protobuf" or ch.message_encoding != "protobuf":
                raise RecordingError("channel is not protobuf-encoded", path=path, topic=IMU_TOPIC)
            try:
                self.codec = codec_for_schema(sch.name, sch.data)
            except (KeyError, TypeError, ValueError) as e:
                raise RecordingError(f"cannot decode {sch.name}: {e}", path=path, topic=IMU_TOPIC) from e
        codec = self.codec
        try:
            c = codec.decode(msgs.data, msgs.offsets)
        except (CodecError, KeyError, TypeError, ValueError) as e:
            raise RecordingError(f"cannot decode {codec.name}: {e}", path=path, topic=IMU_TOPIC) from e
        if not isinstance(c, dict):
            raise RecordingError(f"schema {codec.name} has no bulk codec", path=path, topic=IMU_TOPIC)
        missing = [n for n in _IMU_FIELDS if n not in c]
        if missing:
            raise RecordingError(f"missing fields {', '.join(missing)}", path=path, topic=IMU_TOPIC)
        return c


def read_stream_inputs(path: str | Path, doc: dict | None = None, head_s: float | None = None):
    """First pass of a streaming run: the GPS channels and the header, the IMU only for its
    head (the first ``head_s`` seconds, default the longest alignment head
    :data:`navcore.engine.ALIGN_HEAD_S`), and whether the IMU log times are in order.

    Returns
    -------
    (EngineInputs, Recording, ImuScan)
        ``EngineInputs.imu`` holds the head only (sanitized as :func:`sanitize_imu`; its first
        sample gives ``t0_ns``). The Recording is as from :func:`read_engine_inputs`.

    Raises
    ------
    MissingChannelError, RecordingError
    """
    from navcore.engine import ALIGN_HEAD_S

    from .mcapio import ChannelMessages, ChunkCache, Recording, open_batches

    path = Path(path)
    head_ns = int(round((ALIGN_HEAD_S[-1] if head_s is None else head_s) * 1e9))
    # a short recording's chunks are kept decompressed for the second pass
    cache = ChunkCache(path)
    stream = open_batches(path, topics=(IMU_TOPIC, *_GPS_TOPICS), hash_file=True, chunk_cache=cache)
    imu_cid = None
    decode = _ImuDecoder(stream, path)
    cols: _ImuColumns | None = None
    parts: dict[int, list] = {}
    scan = ImuScan()
    t_first = None
    t_max = None
    for batch in stream:
        if imu_cid is None:
            imu_cid = next((c.id for c in stream.channels.values() if c.topic == IMU_TOPIC), None)
        for cid, msgs in batch.messages.items():
            if cid != imu_cid:
                parts.setdefault(cid, []).append(msgs.compact())
                continue
            lt = msgs.log_time
            if not len(lt):
                continue
            scan.messages += len(lt)
            if (t_max is not None and int(lt[0]) < t_max) or (len(lt) > 1 and bool((np.diff(lt) < 0).any())):
                scan.ordered = False
            t_max = int(lt.max()) if t_max is None else max(t_max, int(lt.max()))
            if t_first is None:
                t_first = int(lt[0])
            scan.t_first_ns = t_first if scan.t_first_ns is None else min(scan.t_first_ns, int(lt.min()))
            scan.t_last_ns = t_max
            if cols is None or int(lt[0]) - t_first <= head_ns:
                c = decode(cid, msgs)
                if cols is None:
                    cols = _ImuColumns(max(len(lt), 1 << 14))
                cols.add(lt, c)
    scan.sha256 = stream.sha256
    # each channel's parts are dropped as soon as they are joined (peak memory)
    header = Recording(str(path), stream.profile, stream.library, dict(stream.schemas), dict(stream.channels),
                       {name: md for name, md in stream.metadata_records}, list(stream.metadata_records),
                       {cid: ChannelMessages.concat(parts.pop(cid, [])) for cid in stream.channels
                        if cid != imu_cid},
                       stream.report, chunk_cache=cache)
    del parts
    if IMU_TOPIC not in header.topics or FIX_TOPIC not in header.topics:
        return engine_inputs(header, doc), header, scan  # raises MissingChannelError
    if cols is None:
        raise MissingChannelError("fewer than 2 IMU samples", path=path, topic=IMU_TOPIC)
    inputs = engine_inputs(header, doc, imu=cols.finish(path))
    # the second pass copies the input from the file: the GPS messages are not needed again
    header.messages_by_channel = {cid: ChannelMessages.empty() for cid in header.messages_by_channel}
    return inputs, header, scan


class _ImuFeed:
    """Second pass: the IMU messages of each copied batch, decoded, sanitized (as
    :func:`sanitize_imu`, plus samples not after the last one fed) and fed to a
    :class:`navcore.engine.StreamRun`."""

    def __init__(self, run, t0_ns: int, decode, imu_cid: int | None, t_end_ns: int | None = None,
                 on_progress: Callable[[float], None] | None = None, side: "_SideRun | None" = None) -> None:
        self.run = run
        self.side = side
        self.t_end_ns = t_end_ns
        self.on_progress = on_progress
        self.t0_ns = t0_ns
        self.decode = decode
        self.imu_cid = imu_cid
        self.last_ns = t0_ns - 1
        self.dropped = 0
        self.engine_s = 0.0  # time spent in the engine (mechanization + filters)

    def finish(self) -> dict:
        """The StreamRun's last results, then those of the side run (waited for): the order
        of one StreamRun of every variant."""
        t = time.perf_counter()
        out = self.run.finish()
        if self.side is not None:
            out.update(self.side.result())
        self.engine_s += time.perf_counter() - t
        return out

    def close(self) -> None:
        """Stop the side run and the engine's threads (when the pass ends early; after
        :meth:`finish` nothing is left to stop)."""
        try:
            if self.side is not None:
                self.side.cancel()
        finally:
            self.run.close()

    def __call__(self, messages: dict) -> dict:
        msgs = messages.get(self.imu_cid)
        if msgs is None or not len(msgs):
            return {}
        c = self.decode(self.imu_cid, msgs)
        t = np.asarray(msgs.log_time, dtype=np.int64)
        d = np.column_stack([np.asarray(c[n], dtype=np.float64) for n in _IMU_FIELDS[:3]])
        v = np.column_stack([np.asarray(c[n], dtype=np.float64) for n in _IMU_FIELDS[3:6]])
        dt = np.asarray(c["dt_s"], dtype=np.float64)
        keep = t > self.last_ns
        if not keep.all():
            t, d, v, dt = t[keep], d[keep], v[keep], dt[keep]
        t, d, v, dt, n_bad = sanitize_imu(t, d, v, dt)
        self.dropped += n_bad + int(keep.size - np.count_nonzero(keep))
        if not t.shape[0]:
            return {}
        self.last_ns = int(t[-1])
        t_s = (t - self.t0_ns).astype(np.float64)
        t_s *= 1e-9
        t_e = time.perf_counter()
        out = self.run.feed(ImuData(t_s=t_s, dtheta_b=d, dv_b=v, dt_s=dt))
        self.engine_s += time.perf_counter() - t_e
        if self.on_progress is not None and self.t_end_ns is not None and self.t_end_ns > self.t0_ns:
            self.on_progress(min(1.0, (self.last_ns - self.t0_ns) / (self.t_end_ns - self.t0_ns)))
        return out


class _SideRun:
    """The variants that need the whole recording (``ekf15``, ``smoother``) computed on a
    thread of their own while the streaming pass runs the paper's variants: the thread reads
    the IMU channel once more and feeds it, decoded and sanitized as :class:`_ImuFeed` does,
    to a :class:`navcore.engine.StreamRun` of those variants, whose :meth:`finish` runs them.
    The result is what one StreamRun of every variant gives (it buffers the same samples)."""

    def __init__(self, names, inputs, config, recording, path, imu_cid, workers) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self._stop = False
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="insgps-whole")
        self._future = self._pool.submit(self._work, list(names), inputs.imu, inputs.gps, config,
                                         inputs.mounting, inputs.t0_ns, recording, Path(path), imu_cid, workers)

    def _work(self, names, head, gps, config, mounting, t0_ns, recording, path, imu_cid, workers) -> dict:
        from navcore.engine import StreamRun

        from .mcapio import open_batches

        run = StreamRun(names, head, gps, config, mounting, workers=workers)
        try:
            feed = _ImuFeed(run, t0_ns, _ImuDecoder(recording, path), imu_cid)
            cache = getattr(recording, "chunk_cache", None)
            # the chunks the first pass kept, read beside the streaming pass that takes them
            for batch in open_batches(path, topics=(IMU_TOPIC,),
                                      chunk_cache=None if cache is None else cache.peeking()):
                if self._stop:
                    return {}
                feed(batch.messages)
            return feed.finish()
        finally:
            run.close()  # the variant threads end on every path (an error, a cancel)

    def result(self) -> dict:
        try:
            return self._future.result()
        finally:
            self._pool.shutdown(wait=True)

    def cancel(self) -> None:
        self._stop = True
        self._pool.shutdown(wait=True, cancel_futures=True)


# ============================================================================================
# Writing


def _t_ns(t0_ns: int, t_s: np.ndarray) -> np.ndarray:
    return t0_ns + np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)


def _state_columns(res: VariantResult, rows=slice(None)) -> dict[str, np.ndarray]:
    """NavState columns of the navigation states ``rows`` (a slice or an index array)."""
    nav = res.nav
    e = np.asarray(nav.euler_rad)[rows] * RAD_TO_DEG
    se = np.asarray(nav.sigma_euler_rad)[rows] * RAD_TO_DEG
    q = np.asarray(nav.q_nb)[rows]
    v = np.asarray(nav.vel_n)[rows]
    sp = np.asarray(nav.sigma_pos_ned_m)[rows]
    sv = np.asarray(nav.sigma_vel_ned_m_per_s)[rows]
    return {
        "lat_deg": np.asarray(nav.lat_rad)[rows] * RAD_TO_DEG,
        "lon_deg": np.asarray(nav.lon_rad)[rows] * RAD_TO_DEG,
        "height_m": np.asarray(nav.height_m, dtype=np.float64)[rows],
        "vel_n_m_per_s": v[:, 0], "vel_e_m_per_s": v[:, 1], "vel_d_m_per_s": v[:, 2],
        "roll_deg": e[:, 0], "pitch_deg": e[:, 1], "yaw_deg": e[:, 2],
        "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
        "sigma_pos_n_m": sp[:, 0], "sigma_pos_e_m": sp[:, 1], "sigma_pos_d_m": sp[:, 2],
        "sigma_vel_n_m_per_s": sv[:, 0], "sigma_vel_e_m_per_s": sv[:, 1], "sigma_vel_d_m_per_s": sv[:, 2],
        "sigma_roll_deg": se[:, 0], "sigma_pitch_deg": se[:, 1], "sigma_yaw_deg": se[:, 2],
        "mode": np.asarray(nav.mode)[rows].astype(np.uint32),
    }


class _BinDecimator:
    """Indices of the first sample in each ``1/rate_hz`` bin, the bins counted from the
    first time ever given; successive calls continue the same bins (window by window)."""

    def __init__(self, rate_hz: float) -> None:
        self.period_ns = int(round(1e9 / rate_hz))
        self.ref = None
        self.last = None

    def __call__(self, t_ns: np.ndarray) -> np.ndarray:
        if not t_ns.shape[0]:
            return np.zeros(0, dtype=np.int64)
        if self.ref is None:
            self.ref = int(t_ns[0])
        bins = (t_ns - self.ref) // self.period_ns
        keep = np.ones(bins.shape[0], dtype=bool)
        keep[1:] = bins[1:] != bins[:-1]
        if self.last is not None:
            keep[0] = bins[0] != self.last
        self.last = int(bins[-1])
        return np.flatnonzero(keep)


def _decimate(t_ns: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of the first sample in each ``1/rate_hz`` bin of ``t_ns`` (one call of a
    fresh :class:`_BinDecimator`)."""
    return _BinDecimator(rate_hz)(np.asarray(t_ns, dtype=np.int64))


def _fix_columns(res: VariantResult, idx: np.ndarray) -> dict:
    nav = res.nav
    sp = np.asarray(nav.sigma_pos_ned_m)[idx]
    n = idx.shape[0]
    known = np.isfinite(sp).all(axis=1)
    cov = np.zeros((n, 9))
    cov[:, 0] = np.where(known, sp[:, 1] ** 2, 0.0)  # E
    cov[:, 4] = np.where(known, sp[:, 0] ** 2, 0.0)  # N
    cov[:, 8] = np.where(known, sp[:, 2] ** 2, 0.0)  # Up (variance of Down)
    return {
        "latitude": np.asarray(nav.lat_rad)[idx] * RAD_TO_DEG,
        "longitude": np.asarray(nav.lon_rad)[idx] * RAD_TO_DEG,
        "altitude": np.asarray(nav.height_m, dtype=np.float64)[idx],
        "position_covariance": cov,
        "position_covariance_type": np.where(known, 2, 0).astype(np.int64),  # DIAGONAL_KNOWN
        "frame_id": "",
    }


_INS_ERR = ("dpos_n_m", "dpos_e_m", "dpos_d_m", "dvel_n_m_per_s", "dvel_e_m_per_s", "dvel_d_m_per_s",
            "tilt_n_rad", "tilt_e_rad", "tilt_d_rad", "gyro_bias_x_rad_per_s", "gyro_bias_y_rad_per_s",
            "gyro_bias_z_rad_per_s", "accel_bias_x_m_per_s2", "accel_bias_y_m_per_s2", "accel_bias_z_m_per_s2")
_KF1 = _INS_ERR[:6]
_KF2 = ("tilt_n_rad", "tilt_e_rad", "dvel_n_m_per_s", "dvel_e_m_per_s", "dvel_d_m_per_s",
        "gyro_drift_x_rad_per_s", "gyro_drift_y_rad_per_s", "gyro_drift_z_rad_per_s",
        "accel_bias_x_m_per_s2", "accel_bias_y_m_per_s2", "accel_bias_z_m_per_s2")


def _block_columns(names: Sequence[str], x: np.ndarray, sigma: np.ndarray) -> dict:
    x = np.asarray(x, dtype=np.float64)
    s = np.asarray(sigma, dtype=np.float64)
    out = {n: x[:, i] for i, n in enumerate(names)}
    out.update({"sigma_" + n: s[:, i] for i, n in enumerate(names)})
    return out


def _has_values(x: np.ndarray) -> bool:
    x = np.asarray(x)
    return x.size > 0 and bool(np.isfinite(x).any())


def _log_messages(res: VariantResult, t0_ns: int) -> tuple[np.ndarray, list[bytes]]:
    """Log times and serialized ``foxglove.Log`` messages of a variant's events."""
    from .protocodec import encode_log

    t = np.array([t0_ns + int(round(ev.t_s * 1e9)) for ev in res.events], dtype=np.int64)
    msgs = [encode_log(tn, _LOG_WARNING if ev.kind in _WARNING_EVENTS else _LOG_INFO, ev.message,
                       f"{res.name}/{ev.kind}")
            for ev, tn in zip(res.events, t.tolist())]
    return t, msgs


def _mode_rows(res: VariantResult, gps_t_s: np.ndarray, outage_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_s, mode, gps_available) at the filter epochs, or at the mode changes of the
    navigation solution for a variant without filter epochs."""
    filt = res.filt
    if np.asarray(filt.t_s).shape[0]:
        return (np.asarray(filt.t_s), np.asarray(filt.mode).astype(np.uint32),
                np.asarray(filt.gps_available).astype(np.uint32))
    mode = np.asarray(res.nav.mode)
    t = np.asarray(res.nav.t_s)
    if mode.shape[0] == 0:
        return t[:0], mode[:0].astype(np.uint32), mode[:0].astype(np.uint32)
    idx = np.flatnonzero(np.concatenate([[True], mode[1:] != mode[:-1]]))
    ts = t[idx]
    if gps_t_s.shape[0]:
        j = np.clip(np.searchsorted(gps_t_s, ts), 1, max(gps_t_s.shape[0] - 1, 1))
        d = np.minimum(np.abs(gps_t_s[np.clip(j - 1, 0, None)] - ts),
                       np.abs(gps_t_s[np.clip(j, None, gps_t_s.shape[0] - 1)] - ts))
        avail = (d <= outage_s).astype(np.uint32)
    else:
        avail = np.zeros(ts.shape[0], np.uint32)
    return ts, mode[idx].astype(np.uint32), avail


class _Stream:
    """One output channel written window by window: rows in log-time order, columns built
    (and encoded) only for the rows of the window, so that no encoded copy of a whole channel
    exists at any time."""

    def __init__(self, cid: int, t_ns: np.ndarray, columns=None, messages=None, encoded=None) -> None:
        t_ns = np.asarray(t_ns, dtype=np.int64)
        self.order = None
        if t_ns.shape[0] > 1 and (np.diff(t_ns) < 0).any():
            self.order = np.argsort(t_ns, kind="stable")
            t_ns = t_ns[self.order]
        self.cid = cid
        self.t_ns = t_ns
        self.columns = columns  # rows (slice or index array) -> bulk-codec columns
        self.messages = messages  # or: list of serialized messages (bytes)
        self.encoded = encoded  # or: (rows, log times) -> (buffer, offsets), e.g. ROS 2 CDR
        self.pos = 0

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def emit(self, writer, t_end: int | None) -> None:
        """Queue the rows with log time < ``t_end`` (all remaining rows for None)."""
        n = self.t_ns.shape[0]
        j = n if t_end is None else int(np.searchsorted(self.t_ns, t_end, side="left"))
        if j <= self.pos:
            return
        rows = slice(self.pos, j) if self.order is None else self.order[self.pos : j]
        t = self.t_ns[self.pos : j]
        if self.messages is not None:
            from .protocodec import messages_to_buffer

            buf, off = messages_to_buffer([self.messages[i] for i in np.arange(n)[rows].tolist()])
            writer.write_encoded(self.cid, t, buf, off)
        elif self.encoded is not None:
            buf, off = self.encoded(rows, t)
            writer.write_encoded(self.cid, t, buf, off)
        else:
            writer.write(self.cid, t, self.columns(rows))
        self.pos = j


def variant_streams(writer, res: VariantResult, t0_ns: int, gps_t_s: np.ndarray,
                    outage_s: float, state_rate_hz: float | None = None) -> list[_Stream]:
    """Register the ``/nav/<name>/*`` channels of one variant on an open McapBulkWriter and
    return their streams (nothing queued yet; see :func:`write_output`). ``state_rate_hz``
    decimates ``/nav/<name>/state`` (None: every state)."""
    name = res.name
    base = f"{NAV_PREFIX}{name}"
    streams: list[_Stream] = []

    def put(suffix: str, schema: str, t_ns: np.ndarray, columns=None, messages=None) -> None:
        cid = writer.add_channel(f"{base}/{suffix}", schema, metadata={"variant": name})
        streams.append(_Stream(cid, t_ns, columns, messages))

    t_state = _t_ns(t0_ns, res.nav.t_s)
    if state_rate_hz is None:
        put("state", "insgps.NavState", t_state, lambda rows: _state_columns(res, rows))
    else:
        sidx = _decimate(t_state, state_rate_hz)
        put("state", "insgps.NavState", t_state[sidx], lambda rows: _state_columns(res, sidx[rows]))
    idx = _decimate(t_state, FIX_RATE_HZ)
    put("fix", "foxglove.LocationFix", t_state[idx], lambda rows: _fix_columns(res, idx[rows]))
    filt = res.filt
    t_f = _t_ns(t0_ns, filt.t_s)
    if t_f.shape[0] and _has_values(filt.ins_error):
        put("ins_error", "insgps.InsError", t_f,
            lambda rows: _block_columns(_INS_ERR, np.asarray(filt.ins_error)[rows],
                                        np.asarray(filt.ins_error_sigma)[rows]))
    if t_f.shape[0] and _has_values(filt.kf1_x):
        put("kf1", "insgps.Kf1State", t_f,
            lambda rows: _block_columns(_KF1, np.asarray(filt.kf1_x)[rows], np.asarray(filt.kf1_sigma)[rows]))
    if t_f.shape[0] and _has_values(filt.kf2_x):
        put("kf2", "insgps.Kf2State", t_f,
            lambda rows: _block_columns(_KF2, np.asarray(filt.kf2_x)[rows], np.asarray(filt.kf2_sigma)[rows]))
    inn = res.innovations
    put("innovations", "insgps.Innovation", _t_ns(t0_ns, inn.t_s), lambda rows: _innovation_columns(inn, rows))
    mt, mm, ma = _mode_rows(res, gps_t_s, outage_s)
    put("mode", "insgps.Mode", _t_ns(t0_ns, mt), lambda rows: {"mode": mm[rows], "gps_available": ma[rows]})
    t_ev, msgs = _log_messages(res, t0_ns)
    put("events", "foxglove.Log", t_ev, messages=msgs)
    return streams


class _VariantOut:
    """The ``/nav/<name>/*`` channels of one of the paper's variants, written window by
    window as :class:`navcore.engine.StreamRun` returns results (same messages as
    :func:`variant_streams` on the concatenated result); counts for the summary."""

    def __init__(self, writer, name: str, t0_ns: int, state_rate_hz: float | None = None) -> None:
        self.w = writer
        self.name = name
        self.t0_ns = t0_ns
        self.state_dec = _BinDecimator(state_rate_hz) if state_rate_hz is not None else None
        self.fix_dec = _BinDecimator(FIX_RATE_HZ)
        base = f"{NAV_PREFIX}{name}"
        md = {"variant": name}
        filters = name != REFERENCE_VARIANT
        self.cid = {}
        for suffix, schema, on in (("state", "insgps.NavState", True), ("fix", "foxglove.LocationFix", True),
                                   ("ins_error", "insgps.InsError", filters), ("kf1", "insgps.Kf1State", filters),
                                   ("kf2", "insgps.Kf2State", filters), ("innovations", "insgps.Innovation", True),
                                   ("mode", "insgps.Mode", True), ("events", "foxglove.Log", True)):
            if on:
                self.cid[suffix] = writer.add_channel(f"{base}/{suffix}", schema, metadata=md)
        self.counts = {f"{base}/{s}": 0 for s in self.cid}
        self.events: list = []
        self.summary = VariantSummary(name, 0, 0, 0, 0, 0, 0)

    def _put(self, suffix: str, t_ns, columns=None, messages=None) -> None:
        n = int(np.asarray(t_ns).shape[0])
        if not n:
            return
        if messages is not None:
            from .protocodec import messages_to_buffer

            buf, off = messages_to_buffer(messages)
            self.w.write_encoded(self.cid[suffix], t_ns, buf, off)
        else:
            self.w.write(self.cid[suffix], t_ns, columns)
        self.counts[f"{NAV_PREFIX}{self.name}/{suffix}"] += n

    def window(self, res: VariantResult) -> None:
        t_state = _t_ns(self.t0_ns, res.nav.t_s)
        if not t_state.shape[0] and not res.events:
            return
        if self.state_dec is None:
            self._put("state", t_state, _state_columns(res))
        else:
            sidx = self.state_dec(t_state)
            self._put("state", t_state[sidx], _state_columns(res, sidx))
        idx = self.fix_dec(t_state)
        self._put("fix", t_state[idx], _fix_columns(res, idx))
        filt = res.filt
        t_f = _t_ns(self.t0_ns, filt.t_s)
        if "ins_error" in self.cid:
            self._put("ins_error", t_f, _block_columns(_INS_ERR, filt.ins_error, filt.ins_error_sigma))
            self._put("kf1", t_f, _block_columns(_KF1, filt.kf1_x, filt.kf1_sigma))
            self._put("kf2", t_f, _block_columns(_KF2, filt.kf2_x, filt.kf2_sigma))
        self._put("innovations", _t_ns(self.t0_ns, res.innovations.t_s), _innovation_columns(res.innovations))
        self._put("mode", t_f, {"mode": np.asarray(filt.mode).astype(np.uint32),
                                "gps_available": np.asarray(filt.gps_available).astype(np.uint32)})
        # events in time order: those after the window's last state wait for a later window
        self.events = sorted(self.events + list(res.events), key=lambda e: e.t_s)
        t_last = float(res.nav.t_s[-1]) if t_state.shape[0] else -np.inf
        j = 0
        while j < len(self.events) and self.events[j].t_s <= t_last:
            j += 1
        self._events(self.events[:j])
        self.events = self.events[j:]
        s = summarize_variant(res)
        acc = self.summary
        acc.states = self.counts[f"{NAV_PREFIX}{self.name}/state"]
        acc.epochs += s.epochs
        acc.fixes_rejected += s.fixes_rejected
        acc.add_nis(s.gps_pos_nis_mean, s.gps_pos_nis_count)

    def _events(self, events) -> None:
        if not events:
            return
        t, msgs = _log_messages(VariantResult(self.name, None, None, None, list(events), {}), self.t0_ns)
        self._put("events", t, messages=msgs)
        kinds = [e.kind for e in events]
        self.summary.outages += kinds.count("outage_start")
        self.summary.mode_switches += kinds.count("mode_switch")
        self.summary.events += len(kinds)

    def close(self) -> None:
        self._events(self.events)
        self.events = []


OUTPUT_ENCODINGS = ("protobuf", "ros2")
"""``--output-encoding``: the ``/nav`` channels as protobuf (the default: Foxglove schemas and
``insgps.*``) or as ROS 2 messages in CDR (:mod:`pipeline.ros2out`)."""


def _ros2_metadata(name: str, origin) -> dict[str, str]:
    from .ros2out import MAP_FRAME

    return {"variant": name, "frame_id": MAP_FRAME, "origin_lat_deg": repr(origin[0] * RAD_TO_DEG),
            "origin_lon_deg": repr(origin[1] * RAD_TO_DEG), "origin_height_m": repr(float(origin[2]))}


def ros2_variant_streams(writer, res: VariantResult, t0_ns: int, origin, state_rate_hz: float | None = None
                         ) -> list[_Stream]:
    """:func:`variant_streams` in ROS 2 messages (:mod:`pipeline.ros2out`): ``odometry``,
    ``fix`` and ``ins_error`` of one variant; ``origin`` (lat rad, lon rad, h m) of the map
    frame."""
    from . import ros2out

    name = res.name
    base = f"{NAV_PREFIX}{name}"
    md = _ros2_metadata(name, origin)
    nav = res.nav
    t_state = _t_ns(t0_ns, nav.t_s)
    sidx = np.arange(t_state.shape[0]) if state_rate_hz is None else _decimate(t_state, state_rate_hz)
    idx = _decimate(t_state, FIX_RATE_HZ)
    streams = [
        _Stream(ros2out.register(writer, f"{base}/odometry", ros2out.ODOMETRY, md), t_state[sidx],
                encoded=lambda rows, t: ros2out.odometry(nav, sidx[rows], t, origin)),
        _Stream(ros2out.register(writer, f"{base}/fix", ros2out.NAVSATFIX, {"variant": name}), t_state[idx],
                encoded=lambda rows, t: ros2out.navsatfix(nav, idx[rows], t)),
    ]
    filt = res.filt
    t_f = _t_ns(t0_ns, filt.t_s)
    if t_f.shape[0] and _has_values(filt.ins_error):
        streams.append(_Stream(ros2out.register(writer, f"{base}/ins_error", ros2out.INS_ERROR, {"variant": name}),
                               t_f, encoded=lambda rows, t: ros2out.ins_error(name, filt, rows, t)))
    return streams


class _Ros2VariantOut(_VariantOut):
    """:class:`_VariantOut` in ROS 2 messages (the channels of :func:`ros2_variant_streams`);
    events are counted for the summary, not written."""

    def __init__(self, writer, name: str, t0_ns: int, origin, state_rate_hz: float | None = None) -> None:
        from . import ros2out

        self.w = writer
        self.name = name
        self.t0_ns = t0_ns
        self.origin = origin
        self.state_dec = _BinDecimator(state_rate_hz) if state_rate_hz is not None else None
        self.fix_dec = _BinDecimator(FIX_RATE_HZ)
        base = f"{NAV_PREFIX}{name}"
        self.cid = {"odometry": ros2out.register(writer, f"{base}/odometry", ros2out.ODOMETRY,
                                                 _ros2_metadata(name, origin)),
                    "fix": ros2out.register(writer, f"{base}/fix", ros2out.NAVSATFIX, {"variant": name})}
        if name != REFERENCE_VARIANT:
            self.cid["ins_error"] = ros2out.register(writer, f"{base}/ins_error", ros2out.INS_ERROR,
                                                     {"variant": name})
        self.counts = {f"{base}/{s}": 0 for s in self.cid}
        self.events: list = []
        self.summary = VariantSummary(name, 0, 0, 0, 0, 0, 0)

    def _put_encoded(self, suffix: str, t_ns: np.ndarray, build) -> None:
        n = int(t_ns.shape[0])
        if not n:
            return
        buf, off = build()
        self.w.write_encoded(self.cid[suffix], t_ns, buf, off)
        self.counts[f"{NAV_PREFIX}{self.name}/{suffix}"] += n

    def window(self, res: VariantResult) -> None:
        from . import ros2out

        nav = res.nav
        t_state = _t_ns(self.t0_ns, nav.t_s)
        if not t_state.shape[0] and not res.events:
            return
        sidx = np.arange(t_state.shape[0]) if self.state_dec is None else self.state_dec(t_state)
        self._put_encoded("odometry", t_state[sidx], lambda: ros2out.odometry(nav, sidx, t_state[sidx], self.origin))
        idx = self.fix_dec(t_state)
        self._put_encoded("fix", t_state[idx], lambda: ros2out.navsatfix(nav, idx, t_state[idx]))
        filt = res.filt
        t_f = _t_ns(self.t0_ns, filt.t_s)
        if "ins_error" in self.cid:
            self._put_encoded("ins_error", t_f, lambda: ros2out.ins_error(self.name, filt, slice(None), t_f))
        self.events = sorted(self.events + list(res.events), key=lambda e: e.t_s)
        t_last = float(nav.t_s[-1]) if t_state.shape[0] else -np.inf
        j = 0
        while j < len(self.events) and self.events[j].t_s <= t_last:
            j += 1
        self._events(self.events[:j])
        self.events = self.events[j:]
        s = summarize_variant(res)
        acc = self.summary
        acc.states = self.counts[f"{NAV_PREFIX}{self.name}/odometry"]
        acc.epochs += s.epochs
        acc.fixes_rejected += s.fixes_rejected
        acc.add_nis(s.gps_pos_nis_mean, s.gps_pos_nis_count)

    def _events(self, events) -> None:
        kinds = [e.kind for e in events]
        self.summary.outages += kinds.count("outage_start")
        self.summary.mode_switches += kinds.count("mode_switch")
        self.summary.events += len(kinds)


def _innovation_columns(inn, rows=slice(None)) -> dict:
    z = np.asarray(inn.z, dtype=np.float64).reshape(-1, 3)[rows]
    s = np.asarray(inn.sigma, dtype=np.float64).reshape(-1, 3)[rows]
    return {
        "kind": np.asarray(inn.kind)[rows].astype(np.uint32),
        "z0": z[:, 0], "z1": z[:, 1], "z2": z[:, 2],
        "sigma0": s[:, 0], "sigma1": s[:, 1], "sigma2": s[:, 2],
        "nis": np.asarray(inn.nis, dtype=np.float64)[rows],
        "threshold": np.asarray(inn.threshold, dtype=np.float64)[rows],
        "accepted": np.asarray(inn.accepted)[rows].astype(np.uint32),
    }


def _stream_counts(writer, streams: Sequence[_Stream]) -> dict[str, int]:
    return {writer.channel_topic(s.cid): len(s) for s in streams}


def summarize_variant(res: VariantResult, state_rate_hz: float | None = None) -> VariantSummary:
    """Counts for the run summary (see :class:`VariantSummary`); ``state_rate_hz`` as the
    state channel was decimated."""
    inn = res.innovations
    kind = np.asarray(inn.kind)
    rej = ~np.asarray(inn.accepted, dtype=bool) & isin(kind, (MEAS_GPS_POS, MEAS_GPS_VEL))
    kinds = [e.kind for e in res.events]
    pos = kind == MEAS_GPS_POS
    z = np.asarray(inn.z, dtype=np.float64).reshape(-1, 3)[pos]
    dof = np.maximum(np.count_nonzero(np.isfinite(z), axis=1), 1)
    nis = np.asarray(inn.nis, dtype=np.float64)[pos] / dof
    nis = nis[np.isfinite(nis)]
    out = VariantSummary(
        name=res.name,
        states=int(np.asarray(res.nav.t_s).shape[0]) if state_rate_hz is None
        else int(_decimate(_t_ns(0, res.nav.t_s), state_rate_hz).shape[0]),
        epochs=int(np.asarray(res.filt.t_s).shape[0]),
        fixes_rejected=count_distinct(np.asarray(inn.t_s)[rej]),
        outages=kinds.count("outage_start"),
        mode_switches=kinds.count("mode_switch"),
        events=len(kinds),
    )
    out.add_nis(float(nis.mean()) if nis.size else float("nan"), int(nis.size))
    return out


def _replaced(topic: str, prefixes: Sequence[str]) -> bool:
    return any(topic.startswith(p) for p in prefixes)


OUTPUT_COMPRESSION = "lz4"
"""Chunk compression of processing outputs. Measured on one hour of output (``benchmarks/
perf.py``): lz4 compresses the navigation states at ~650 MB/s to 54 % of their size, zstd
level 1 at ~155 MB/s to 46 %; lz4 also decompresses ~4x faster for every later reader.
Foxglove, Rerun and mcap's Python reader all read lz4 chunks (MCAP specification,
"Chunk" compression ``lz4``: LZ4 frame format)."""

OUTPUT_LZ4_LEVEL = -4
"""LZ4 "fast acceleration" 4: on 1 MiB of navigation states 1.24 GB/s at 56 % of the size
against 0.80 GB/s at 54 % for the default level (measured with lz4 4.x on this machine)."""

FLUSH_BYTES = 8 << 20
"""Queued message bytes after which :func:`write_output` writes chunks (bounds memory)."""


def write_output(
    path: str | Path,
    recording,
    results: Sequence[VariantResult],
    t0_ns: int,
    gps_t_s: np.ndarray,
    provenance: dict[str, str],
    *,
    outage_s: float = 1.5,
    replace_prefixes: Sequence[str] = (NAV_PREFIX,),
    extra: Callable[[object], dict[str, int] | None] | None = None,
    compression: str = OUTPUT_COMPRESSION,
    stream_input: bool = False,
    digests: dict | None = None,
    feed: "_ImuFeed | None" = None,
    summaries: dict | None = None,
    state_rates: dict[str, float] | None = None,
    overlap: bool = False,
    encoding: str = "protobuf",
    origin: tuple[float, float, float] | None = None,
    read_only_topics: Sequence[str] = (),
) -> dict[str, int]:
    """Write the output recording atomically; return the message count of every topic.

    Input channels (except those under ``replace_prefixes``) are copied record for record,
    then every variant's channels, then whatever ``extra(writer)`` adds (e.g. the truth);
    the input's metadata records (except an old provenance) and ``provenance`` last.
    Streamed (``stream_input``), an input chunk that holds only copied channels' messages
    is copied as it is in the input (compressed bytes, compression, CRC; not when it is
    uncompressed and the output is compressed), its messages under the input's channel
    ids; the others are rewritten message by message.

    With ``stream_input`` the messages of ``recording`` (a header from
    :func:`read_engine_inputs`) are not in memory: the input file is read again chunk by
    chunk, and after each input chunk the navigation messages up to its last log time are
    added; queued messages are written as chunks whenever they exceed :data:`FLUSH_BYTES`.
    Memory then stays at a few chunks besides the engine's result arrays, and the output is
    in log-time order when the input is. ``digests`` (a dict) receives a SHA-256 per copied
    topic of its messages (see :func:`channel_digests`).

    With ``feed`` (an :class:`_ImuFeed`, needs ``stream_input``) the navigation is computed
    while writing: the IMU messages of each input chunk go to the feed's
    :class:`navcore.engine.StreamRun`, whose window results are written at once (the paper's
    variants); what :meth:`~navcore.engine.StreamRun.finish` returns last (the rest, and
    ``ekf15`` / ``smoother``) is written at the end. ``summaries`` (a dict) receives a
    :class:`VariantSummary` per variant. ``state_rates`` decimates ``/nav/<name>/state`` of
    the named variants to that rate (Hz).

    With ``overlap`` (and ``feed``) the feed runs one input chunk ahead on a worker thread:
    the engine (whose kernels release the GIL) computes chunk ``k + 1`` while chunk ``k``
    and its results are encoded, compressed and written. The calls and their order are
    those of the sequential run, so the file is byte for byte the same.

    ``encoding`` ``"ros2"`` writes the variants' results as ROS 2 messages
    (:func:`ros2_variant_streams`, :class:`_Ros2VariantOut`; ``origin`` = lat, lon (rad),
    height (m) of their map frame) instead of protobuf; the file has the ``ros2`` profile
    when every channel it copies is CDR too (a ROS 2 bag's). ``read_only_topics`` are read (the
    IMU still feeds the engine) but not copied into the output.
    """
    from .mcapio import McapBulkWriter, open_batches

    if encoding not in OUTPUT_ENCODINGS:
        raise ConfigError(f"--output-encoding {encoding!r}: expected one of {', '.join(OUTPUT_ENCODINGS)}")
    ros2 = encoding == "ros2"
    if ros2 and origin is None:
        raise ConfigError("the ros2 output encoding needs the map frame's origin (a GPS fix)")

    rates = dict(state_rates or {})

    counts: dict[str, int] = {}
    # a ROS 2 bag's profile (MCAP specification, "Well-known profiles") when every channel is
    # CDR: rosbags and rosbag2 read only files that declare it, and only CDR channels
    bag = ros2 and all(recording.channels[c].message_encoding == "cdr" for c in recording.channels
                       if not _replaced(recording.channels[c].topic, replace_prefixes)
                       and recording.channels[c].topic not in read_only_topics)
    with McapBulkWriter(path, compression=compression, lz4_level=OUTPUT_LZ4_LEVEL,
                        threads=2 if overlap else 1, profile="ros2" if bag else "") as w:
        new_ids: dict[int, int] = {}
        read_only = [recording.channels[c].topic for c in sorted(recording.channels)
                     if recording.channels[c].topic in read_only_topics]
        for cid in sorted(recording.channels):
            ch = recording.channels[cid]
            if _replaced(ch.topic, replace_prefixes) or ch.topic in read_only_topics:
                continue
            # under the input's ids: the input's chunks can then be copied verbatim
            new_ids[cid] = w.copy_channel_record(recording.schemas.get(ch.schema_id), ch, same_id=True)
            counts[ch.topic] = 0
        streams: list[_Stream] = []
        def streams_of(res):
            if ros2:
                return ros2_variant_streams(w, res, t0_ns, origin, rates.get(res.name))
            return variant_streams(w, res, t0_ns, gps_t_s, outage_s, rates.get(res.name))

        for res in results:
            streams.extend(streams_of(res))
            if summaries is not None:
                summaries[res.name] = summarize_variant(res, rates.get(res.name))
        if feed is None:
            outs = {}
        elif ros2:
            outs = {n: _Ros2VariantOut(w, n, t0_ns, origin, rates.get(n)) for n in feed.run.paper}
        else:
            outs = {n: _VariantOut(w, n, t0_ns, rates.get(n)) for n in feed.run.paper}
        hashers = _Digests(recording.channels) if digests is not None else None

        t_ends: list[int] = []  # the log-time boundaries of the copied input chunks

        def verbatim(batch) -> bool:
            """The input chunk of ``batch`` holds only copied channels' messages, compressed
            (or the output is not): it is copied as it is in the input."""
            ch = batch.chunk
            if ch is None or (not ch.compression and compression):
                return False
            if not set(ch.channel_ids()) <= new_ids.keys():
                return False
            return w.chunk_copy_problem(batch) is None

        def copy(messages: dict, t_end: int | None, results: dict | None = None, batch=None) -> None:
            if t_end is not None:
                t_ends.append(t_end)
            whole = batch is not None and verbatim(batch)
            if whole:
                # the queued navigation messages stay queued (chunks of FLUSH_BYTES)
                w.copy_chunk(batch, after_queued=False)
            for cid, msgs in messages.items():
                new = new_ids.get(cid)
                if new is None or not len(msgs):
                    continue
                if not whole:
                    w.copy_messages(new, msgs)
                counts[recording.channels[cid].topic] += len(msgs)
                if hashers is not None:
                    hashers.update(cid, msgs)
            if feed is not None:
                for name, r in (feed(messages) if results is None else results).items():
                    outs[name].window(r)
            for st in streams:
                st.emit(w, t_end)
            if w.pending_bytes >= FLUSH_BYTES:
                w.flush()

        if stream_input:
            copied = [recording.channels[c].topic for c in new_ids] + read_only
            t_end = None
            ahead = None
            if overlap and feed is not None:
                from concurrent.futures import ThreadPoolExecutor

                ahead = ThreadPoolExecutor(1, thread_name_prefix="insgps-engine")
            try:
                prev = None
                for batch in open_batches(recording.path, topics=copied, raw_chunks=True,
                                          chunk_cache=recording.chunk_cache):
                    if not batch.messages:
                        continue
                    t_max = max(int(m.log_time.max()) for m in batch.messages.values() if len(m))
                    t_end = t_max + 1 if t_end is None else max(t_end, t_max + 1)
                    if ahead is None:
                        copy(batch.messages, t_end, batch=batch)
                        continue
                    job = (batch, t_end, ahead.submit(feed, batch.messages))
                    if prev is not None:
                        copy(prev[0].messages, prev[1], prev[2].result(), prev[0])
                    prev = job
                if prev is not None:
                    copy(prev[0].messages, prev[1], prev[2].result(), prev[0])
            finally:
                if ahead is not None:
                    ahead.shutdown(wait=True, cancel_futures=True)
        else:
            copy(recording.messages_by_channel, None)
        if feed is not None:
            late: list[_Stream] = []
            for name, r in feed.finish().items():
                if name in outs:
                    outs[name].window(r)
                else:
                    late.extend(streams_of(r))
                    if summaries is not None:
                        summaries[name] = summarize_variant(r, rates.get(name))
            # the whole-recording results (ekf15, smoother) are written piece by piece, at the
            # input chunks' time boundaries: bounded memory, and the disk writes while the
            # rest is encoded
            for te in t_ends:
                for st in late:
                    st.emit(w, te)
                if w.pending_bytes >= FLUSH_BYTES:
                    w.flush()
            streams.extend(late)
            for o in outs.values():
                o.close()
                counts.update(o.counts)
                if summaries is not None:
                    summaries[o.name] = o.summary
        for st in streams:
            st.emit(w, None)
        counts.update(_stream_counts(w, streams))
        if extra is not None:
            counts.update(extra(w) or {})
        for name, md in recording.metadata_records:
            if name != PROVENANCE:
                w.add_metadata(name, md)
        w.add_metadata(PROVENANCE, provenance)
    if digests is not None:
        digests.update(hashers.result())
    return counts


class _Digests:
    """SHA-256 per topic of its messages: log times, publish times, sequences, lengths and
    data, each hashed as one stream, so the split into chunks does not matter."""

    def __init__(self, channels) -> None:
        self.channels = channels
        self.h: dict[str, list] = {}

    def update(self, cid: int, msgs) -> None:
        topic = self.channels[cid].topic
        hs = self.h.get(topic)
        if hs is None:
            hs = self.h[topic] = [hashlib.sha256() for _ in range(5)]
        hs[0].update(np.ascontiguousarray(msgs.log_time, dtype="<i8").tobytes())
        hs[1].update(np.ascontiguousarray(msgs.publish_time, dtype="<i8").tobytes())
        hs[2].update(np.ascontiguousarray(msgs.sequence, dtype="<i8").tobytes())
        hs[3].update(np.diff(msgs.offsets).astype("<i8").tobytes())
        hs[4].update(memoryview(np.ascontiguousarray(msgs.data[msgs.offsets[0]:msgs.offsets[-1]])))

    def result(self) -> dict[str, str]:
        return {t: "".join(h.hexdigest() for h in hs) for t, hs in self.h.items()}


def channel_digests(path: str | Path, topics: Sequence[str] | None = None) -> tuple[dict[str, str], dict[str, int]]:
    """Stream a recording (CRCs checked) and return ``(digest per topic, count per topic)``
    for ``topics`` (all when None); a topic without messages has no digest."""
    from .mcapio import open_batches

    stream = open_batches(path, topics=topics)
    h = _Digests(stream.channels)
    n: dict[str, int] = {}
    for batch in stream:
        for cid, msgs in batch.messages.items():
            if len(msgs):
                h.update(cid, msgs)
                t = stream.channels[cid].topic
                n[t] = n.get(t, 0) + len(msgs)
    for c in stream.channels.values():
        n.setdefault(c.topic, 0)
    return h.result(), n


def verify_streamed(path: str | Path, digests: dict[str, str], counts: dict[str, int]) -> None:
    """Re-read ``path`` and check every topic's message count and every copied topic's
    digest (as recorded by :func:`write_output` with ``digests``).

    Raises
    ------
    RecordingError
        Naming the first topic that differs.
    """
    got, n = channel_digests(path)
    for topic, k in counts.items():
        if n.get(topic) != k:
            raise RecordingError("verification failed: message count differs", path=path, topic=topic)
    for topic, d in digests.items():
        if got.get(topic) != d:
            raise RecordingError("verification failed: copied channel differs", path=path, topic=topic)


def verify_output(path: str | Path, source, counts: dict[str, int],
                  replace_prefixes: Sequence[str] = (NAV_PREFIX,)) -> None:
    """Re-read ``path`` (CRCs checked) and check it: every copied channel of ``source`` has
    the same messages (bytes, log/publish times, sequence), every topic of ``counts`` its
    message count.

    Raises
    ------
    RecordingError
        Naming the first topic that differs.
    """
    from .mcapio import read_recording

    out = read_recording(path)
    by_topic = {c.topic: c.id for c in out.channels.values()}
    for topic, n in counts.items():
        if topic not in by_topic or len(out.messages(by_topic[topic])) != n:
            raise RecordingError("verification failed: message count differs", path=path, topic=topic)
    for cid, ch in source.channels.items():
        if _replaced(ch.topic, replace_prefixes):
            continue
        a = source.messages(cid)
        b = out.messages(by_topic[ch.topic])
        same = (
            len(a) == len(b)
            and np.array_equal(a.log_time, b.log_time)
            and np.array_equal(a.publish_time, b.publish_time)
            and np.array_equal(a.sequence, b.sequence)
            and np.array_equal(np.diff(a.offsets), np.diff(b.offsets))
            and np.array_equal(a.data[a.offsets[0]:a.offsets[-1]], b.data[b.offsets[0]:b.offsets[-1]])
        )
        if not same:
            raise RecordingError("verification failed: copied channel differs", path=path, topic=ch.topic)


# ============================================================================================
# The run


def default_output(input_path: str | Path) -> Path:
    """``<stem>.nav.mcap`` beside the input (``run.nav.mcap`` stays ``run.nav.mcap``)."""
    p = Path(input_path)
    if p.name.endswith(".nav.mcap"):
        return p
    stem = p.name[: -len(".mcap")] if p.name.endswith(".mcap") else p.stem
    return p.with_name(stem + ".nav.mcap")


def read_provenance(path: str | Path) -> dict[str, str] | None:
    """The ``insgps.provenance`` metadata of a recording, or None (missing, unreadable or
    damaged file, or no such record)."""
    return read_metadata_record(path, PROVENANCE)


def read_metadata_record(path: str | Path, name: str) -> dict[str, str] | None:
    """The last metadata record ``name`` of a recording, or None (missing, unreadable or
    damaged file, or no such record)."""
    # the metadata index in the summary gives the record without decompressing any chunk
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            found = None
            for m in make_reader(f, validate_crcs=True).iter_metadata():
                if m.name == name:
                    found = dict(m.metadata)
            return found
    except Exception:  # noqa: BLE001 - any damage means "not a usable output"
        return None


def up_to_date(input_path: str | Path, output_path: str | Path, *, config_path: str | Path | None = None,
               variants: str | Sequence[str] | None = None) -> tuple[bool, str]:
    """Is ``output_path`` a complete output of ``input_path`` with this configuration?

    True when the output's provenance records the input's SHA-256, the SHA-256 of the same
    effective configuration and the same variants. Returns ``(ok, reason)``.
    """
    if not Path(output_path).is_file():
        return False, "no output"
    prov = read_provenance(output_path)
    if prov is None:
        return False, "output unreadable or without provenance"
    doc, _ = load_config(config_path)
    sources = read_metadata_record(input_path, "insgps.sources")
    md = {"insgps.sources": sources} if sources is not None else {}
    if prov.get("variants") != ",".join(resolve_variants(variants, md)):
        return False, "variants differ"
    if prov.get("config_sha256") != config_digest(_filter_config(doc, config_path, md)):
        return False, "configuration differs"
    if prov.get("input_sha256") != file_sha256(input_path):
        return False, "input changed"
    return True, "up to date (same input SHA-256, configuration and variants)"


def _parallel(workers: int | None) -> bool:
    """Whether ``process_recording(workers=...)`` may use more than one thread."""
    if workers is None:
        from navcore.engine import available_cpus

        return available_cpus() > 1
    return int(workers) > 1


def process_recording(
    input_path: str | Path,
    output_path: str | Path | None = None,
    *,
    config_path: str | Path | None = None,
    variants: str | Sequence[str] | None = None,
    in_place: bool = False,
    progress: Callable[[str], None] | None = None,
    replace_prefixes: Sequence[str] = (NAV_PREFIX,),
    extra: Callable[[object], dict[str, int] | None] | None = None,
    provenance_extra: dict[str, str] | None = None,
    compression: str = OUTPUT_COMPRESSION,
    on_progress: Callable[[float], None] | None = None,
    workers: int | None = None,
    overrides: dict[str, dict] | None = None,
    output_encoding: str = "protobuf",
    imu_topic: str | None = None,
    gps_topic: str | None = None,
    velocity_topic: str | None = None,
    read_only_topics: Sequence[str] = (),
) -> ProcessResult:
    """Process one recording (see the module docstring).

    Parameters
    ----------
    input_path : recording with ``/imu/raw`` and ``/gps/fix`` (``/gps/velocity``,
        ``/gps/quality`` optional).
    output_path : default :func:`default_output`; ignored with ``in_place``.
    config_path : TOML configuration (``docs/config.md``); None = defaults.
    variants : see :func:`resolve_variants`.
    in_place : replace the input after the new file has been verified.
    progress : called with the name of each phase as it starts ('read', 'run', 'write',
        'verify').
    replace_prefixes : input topics under these prefixes are not copied.
    extra : ``extra(writer) -> {topic: count}`` adds channels (e.g. the truth).
    provenance_extra : more ``insgps.provenance`` entries.
    compression : chunk compression of the output (``"lz4"``, ``"zstd"`` or ``""``; see
        :data:`OUTPUT_COMPRESSION`).
    on_progress : called with the fraction of the recording processed (0..1) after each
        input chunk.
    overrides : ``{section: {key: value}}`` set over the configuration file's keys (the
        command line's ``--platform`` and ``--heading``); checked like the file's.
    workers : threads running the variants side by side (see
        :class:`navcore.engine.StreamRun`); None = the CPUs available to the process, 1 = in
        turn. The output does not depend on it.
    output_encoding : ``"protobuf"`` (default) or ``"ros2"``: the ``/nav`` channels as ROS 2
        messages (:mod:`pipeline.ros2out`); see :data:`OUTPUT_ENCODINGS`.
    imu_topic, gps_topic, velocity_topic : for a ROS 2 bag (:func:`process_ros2_bag`), the
        topics to use when the bag has several of a type.
    read_only_topics : input topics that feed the run but are not copied.

    Returns
    -------
    ProcessResult

    Raises
    ------
    ConfigError, RecordingError, MissingChannelError, OutputError
    """
    t_start = time.perf_counter()
    say = progress or (lambda _phase: None)
    input_path = Path(input_path)
    resolve_variants(variants)  # an unknown name fails before any reading
    if output_encoding not in OUTPUT_ENCODINGS:
        raise ConfigError(f"--output-encoding {output_encoding!r}: expected one of {', '.join(OUTPUT_ENCODINGS)}")
    from .ros2bag import is_ros2_bag

    if is_ros2_bag(input_path):
        return process_ros2_bag(input_path, output_path, config_path=config_path, variants=variants,
                                in_place=in_place, progress=progress, compression=compression,
                                on_progress=on_progress, workers=workers, output_encoding=output_encoding,
                                imu_topic=imu_topic, gps_topic=gps_topic, velocity_topic=velocity_topic,
                                provenance_extra=provenance_extra, overrides=overrides)
    doc, text = load_config(config_path)
    if overrides:
        doc = {k: dict(v) for k, v in doc.items()}
        for section, body in overrides.items():
            doc.setdefault(section, {}).update(body)
        _filter_config(doc, config_path)
    from .paths import check_outputs, regular_input

    if in_place:
        if config_path is not None:
            check_outputs({"--config": config_path}, {"--in-place": input_path})
    else:
        output_path = Path(output_path) if output_path is not None else default_output(input_path)
        try:
            check_outputs({"the input": input_path, "--config": config_path}, {"the output": output_path})
        except ConfigError as e:
            if "the input" in e.message:
                raise ConfigError("output would overwrite the input (use --in-place)", path=output_path) from None
            raise

    say("read")
    try:
        regular_input(input_path, "recording")
    except InputFormatError as e:
        raise RecordingError("no such recording" if "no such" in e.message else e.message,
                             path=input_path) from None
    input_bytes = int(input_path.stat().st_size)
    inputs, recording, scan = read_stream_inputs(input_path, doc)
    sha = scan.sha256 or file_sha256(input_path)  # the first pass hashed what it read
    # the mounting of the recording's metadata, overridden by [mounting], is in inputs.mounting
    config = _filter_config(doc, config_path, recording.metadata)
    names = resolve_variants(variants, recording.metadata)
    t_read = time.perf_counter()

    say("run")
    from navcore.engine import StreamRun, concat_results

    whole: list[VariantResult] = []
    feed = None
    side = run = None
    try:
        if scan.ordered:
            # the IMU is processed as the second pass reads it (bounded memory)
            imu_cid = next((c.id for c in recording.channels.values() if c.topic == IMU_TOPIC), None)
            streamed, side = names, None
            from navcore.parallel_kf import KERNEL_VARIANTS

            later = [n for n in names if n not in KERNEL_VARIANTS]
            if later and len(later) < len(names) and _parallel(workers):
                # ekf15 / smoother need the whole recording: they run on a thread of their own
                # from the start, beside the streaming pass of the paper's variants
                streamed = [n for n in names if n in KERNEL_VARIANTS]
                side = _SideRun(later, inputs, config, recording, input_path, imu_cid, workers)
            run = StreamRun(streamed, inputs.imu, inputs.gps, config, inputs.mounting, workers=workers)
            inputs.imu = None  # the head was only needed for the alignment
            feed = _ImuFeed(run, inputs.t0_ns, _ImuDecoder(recording, input_path), imu_cid,
                            t_end_ns=scan.t_last_ns, on_progress=on_progress, side=side)
        else:
            # IMU log times out of order: decode and sort the whole channel, then process
            inputs, recording = read_engine_inputs(input_path, doc)
            run = StreamRun(names, inputs.imu, inputs.gps, config, inputs.mounting, workers=workers)
            parts = {n: [] for n in names}
            for n, r in run.feed(inputs.imu).items():
                parts[n].append(r)
            for n, r in run.finish().items():
                parts[n].append(r)
            whole = [concat_results(parts[n]) for n in names]
            inputs.imu = None
    except BaseException as e:
        # the engine's and the side run's threads end here: a pool left running would keep
        # the process from exiting
        if side is not None:
            side.cancel()
        if run is not None:
            run.close()
        if isinstance(e, ValueError):
            raise RecordingError(f"cannot process: {e}", path=input_path) from e
        raise
    t_run = time.perf_counter()

    say("write")
    prov = {
        "version": package_version(),
        "variants": ",".join(names),
        "config_toml": text,
        "config_overrides": json.dumps(overrides or {}, sort_keys=True),
        "config_sha256": config_digest(config),
        "input_name": input_path.name,
        "input_sha256": sha,
        "t0_ns": str(inputs.t0_ns),
    }
    prov.update(provenance_extra or {})
    # per-topic digests of the copied channels: only to verify an in-place run's output
    digests: dict[str, str] | None = {} if in_place else None
    sums: dict[str, VariantSummary] = {}
    if in_place:
        # a unique name beside the input: concurrent in-place runs never share a file, and a
        # killed run's file is removed by the next run (pipeline.atomic)
        from .atomic import reserve_temporary

        output_path = reserve_temporary(input_path)
    try:
        origin = None
        if output_encoding == "ros2":
            if not inputs.gps.t_s.shape[0]:
                raise MissingChannelError("the ros2 output encoding needs a GPS fix (the map frame's origin)",
                                          path=input_path, topic=FIX_TOPIC)
            origin = (float(inputs.gps.lat_rad[0]), float(inputs.gps.lon_rad[0]), float(inputs.gps.height_m[0]))
        counts = write_output(output_path, recording, whole, inputs.t0_ns, inputs.gps.t_s, prov,
                              outage_s=config.outage_threshold_s, replace_prefixes=replace_prefixes,
                              extra=extra, compression=compression, stream_input=True, digests=digests,
                              feed=feed, summaries=sums, overlap=_parallel(workers),
                              state_rates={REFERENCE_VARIANT: REFERENCE_RATE_HZ} if reference_added(variants) else None,
                              encoding=output_encoding, origin=origin, read_only_topics=read_only_topics)
    except BaseException as e:
        if in_place:
            with _suppress():
                os.unlink(output_path)
        if isinstance(e, ValueError):
            raise RecordingError(f"cannot process: {e}", path=input_path) from e
        raise
    finally:
        if feed is not None:
            feed.close()
    summaries = [sums[n] for n in names]
    n_imu = feed.run.samples if feed is not None else run.samples
    engine_s = feed.engine_s if feed is not None else 0.0
    del whole, feed, run
    t_write = time.perf_counter()
    # with streaming the engine runs inside the write pass: its time is counted as run_s
    timing = {"read_s": t_read - t_start, "run_s": t_run - t_read + engine_s,
              "write_s": t_write - t_run - engine_s}
    final = output_path
    if in_place:
        say("verify")
        try:
            verify_streamed(output_path, digests, counts)
            os.replace(output_path, input_path)
        except BaseException:
            with _suppress():
                os.unlink(output_path)
            raise
        final = input_path
        timing["verify_s"] = time.perf_counter() - t_write
    timing["total_s"] = time.perf_counter() - t_start
    return ProcessResult(
        input=str(input_path),
        output=str(final),
        input_sha256=sha,
        config_sha256=prov["config_sha256"],
        variants=summaries,
        imu_samples=n_imu,
        gps_fixes=int(inputs.gps.t_s.shape[0]),
        input_bytes=input_bytes,
        output_bytes=int(Path(final).stat().st_size),
        in_place=in_place,
        timing=timing,
    )


def process_ros2_bag(
    bag_path: str | Path,
    output_path: str | Path | None = None,
    *,
    output_encoding: str = "protobuf",
    imu_topic: str | None = None,
    gps_topic: str | None = None,
    velocity_topic: str | None = None,
    in_place: bool = False,
    provenance_extra: dict[str, str] | None = None,
    **kw,
) -> ProcessResult:
    """Process a ROS 2 bag (a rosbag2 folder or its lone ``.mcap``), converting it on the fly.

    The bag is converted (:func:`pipeline.ros2bag.convert_bag`, every message of the bag
    copied as well) into a temporary recording beside the output, which is processed as
    any recording and removed. The output holds the bag's messages unchanged (topics,
    schemas, CDR bytes, log and publish times, sequence numbers, metadata records), the
    ``/nav/<variant>/*`` results in ``output_encoding``, and, with the protobuf encoding,
    the converted ``/imu/raw`` and ``/gps/*`` channels (what ``insgps view`` and
    ``evaluate`` read); with ``ros2`` only CDR channels, so every reader of ROS 2 bags
    reads the whole file. The provenance records the bag (name and SHA-256 of its files) and
    the conversion report (``ros2_conversion``: topics, time offsets, repairs).
    """
    import tempfile

    from .ros2bag import bag_files, convert_bag

    if in_place:
        raise ConfigError("--in-place is not available for a ROS 2 bag (the bag is never modified)",
                          path=bag_path)
    bag_path = Path(bag_path)
    files = bag_files(bag_path)
    output_path = Path(output_path) if output_path is not None else default_output(bag_path)
    if any(output_path.resolve() == f.resolve() for f in files):
        raise ConfigError("output would overwrite the bag", path=output_path)
    say = kw.get("progress") or (lambda _phase: None)
    say("convert")
    with tempfile.TemporaryDirectory(prefix=".insgps-ros2-", dir=output_path.parent) as tmp:
        conv = Path(tmp) / "converted.mcap"
        report = convert_bag(bag_path, conv, imu_topic=imu_topic, gps_topic=gps_topic,
                             velocity_topic=velocity_topic, copy_bag=True)
        sha = hashlib.sha256("".join(s["sha256"] for s in report["sources"][0]["files"]).encode()).hexdigest() \
            if len(files) > 1 else report["sources"][0]["files"][0]["sha256"]
        prov = {"input_name": bag_path.name, "input_sha256": sha,
                "ros2_conversion": json.dumps(report["ros2"], default=str), **(provenance_extra or {})}
        read_only = (IMU_TOPIC, FIX_TOPIC, VEL_TOPIC, QUALITY_TOPIC) if output_encoding == "ros2" else ()
        res = process_recording(conv, output_path, output_encoding=output_encoding, provenance_extra=prov,
                                read_only_topics=read_only, **kw)
    res.input = str(bag_path)
    res.input_sha256 = sha
    res.ros2 = report["ros2"]
    return res


def _suppress():
    import contextlib

    return contextlib.suppress(OSError)
