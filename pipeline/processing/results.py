"""The results of a processing run: per-variant figures and the run's summary."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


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
