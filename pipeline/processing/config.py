"""The configuration of a processing run: the variants, the ``--config`` TOML file, the
mounting, the digests that make a run reproducible.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Sequence

import numpy as np

from navcore.engine.nav_types import DEFAULT_VARIANT, VARIANTS

from pipeline.errors import ConfigError, InsgpsError, RecordingError
from pipeline.processing.channels import MOUNTING, REFERENCE_VARIANT


#: The default variant of a recording whose IMU the file names as the paper's BP3010 (and of
#: a recording that says nothing of its sources): the paper's structure, streamed in bounded
#: memory. Any other IMU gets :data:`navcore.engine.nav_types.DEFAULT_VARIANT`, the full-state EKF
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
    :data:`navcore.engine.nav_types.VARIANTS`; a comma list (or a sequence) -> those names in that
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
        from pipeline.paths import regular_input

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
    and the platform from the GNSS track (:meth:`navcore.filters.config.FilterConfig.
    generic_mems`)."""
    from navcore.filters.config import FilterConfig

    fmt = ((metadata or {}).get("insgps.sources") or {}).get("imu_format", "")
    if fmt in _NAMED_IMU_PROFILES:
        return FilterConfig.from_profile(_NAMED_IMU_PROFILES[fmt])
    if not metadata or "insgps.sources" not in metadata:
        # not an insgps recording (a test's or another tool's): the library's default
        return FilterConfig.from_profile("table2")
    return FilterConfig.generic_mems()


def _filter_config(doc: dict, path: str | Path | None, metadata: dict | None = None):
    from navcore.filters.config import FilterConfig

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
    """SHA-256 (hex) of a :class:`navcore.filters.config.FilterConfig` as canonical JSON."""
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
