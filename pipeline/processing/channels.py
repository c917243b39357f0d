"""The channels of a processing run: the input topics, the ``/nav/`` prefix of the outputs, the
names of the metadata records, the output rates.
"""

from __future__ import annotations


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
