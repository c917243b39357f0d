"""``insgps simulate OUTDIR``: simulate a scenario and write the raw captures a logger would
produce (BP3010 byte stream + sidecar, NMEA log) with the truth and the scenario file."""

from __future__ import annotations

import json
import sys
from typing import List, Optional

import typer

_SCENARIOS = ("paper-drive", "static", "rate-table", "multi-position", "straight", "figure-eight", "long-drive")


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate)


def parse_outages(values: list[str] | None) -> list[tuple[float, float]] | None:
    """``["650:750", ...]`` -> ``[(650.0, 750.0), ...]``; ``["none"]`` -> ``[]``;
    nothing -> ``None`` (the scenario's default outages)."""
    from pipeline.errors import ConfigError

    if not values:
        return None
    if [v.strip().lower() for v in values] == ["none"]:
        return []
    out = []
    for v in values:
        a, sep, b = v.partition(":")
        try:
            if not sep:
                raise ValueError
            s, e = float(a), float(b)
        except ValueError:
            raise ConfigError(f"--outage {v!r}: expected START:END in seconds, e.g. 650:750") from None
        if not (0.0 <= s < e):
            raise ConfigError(f"--outage {v!r}: need 0 <= START < END")
        out.append((s, e))
    return out


def simulate(
    outdir: str = typer.Argument(..., help="Output directory (created if needed)."),
    scenario: str = typer.Option("paper-drive", "--scenario", help=f"One of: {', '.join(_SCENARIOS)}."),
    duration: Optional[float] = typer.Option(None, "--duration", help="Duration in seconds (all scenarios but paper-drive)."),
    seed: int = typer.Option(0, "--seed", help="Random seed: the same seed gives the same bytes."),
    imu_profile: str = typer.Option("table2", "--imu-profile", help="IMU error profile: table2 (the paper's Table II) or datasheet."),
    outage: Optional[List[str]] = typer.Option(None, "--outage", help="GPS outage START:END in seconds (repeatable; 'none' for no outage). Default: the scenario's (650:750 for paper-drive)."),
    rate_hz: int = typer.Option(64, "--rate-hz", help="BP3010 output rate: 64, 32, 16 or 8 Hz."),
    as_json: bool = typer.Option(False, "--json", help="Print a machine-readable summary."),
) -> None:
    """Simulate a drive (or a lab experiment) and write imu.bp3010 (+ .json sidecar),
    gps.nmea, truth.parquet and scenario.json into OUTDIR."""
    from pipeline.errors import ConfigError

    if scenario not in _SCENARIOS:
        raise ConfigError(f"unknown scenario {scenario!r}; valid scenarios: {', '.join(_SCENARIOS)}")
    if duration is not None and scenario == "paper-drive":
        raise ConfigError("--duration does not apply to paper-drive (its length is fixed); pick another scenario")
    outages = parse_outages(outage)

    from rich.console import Console

    from pipeline.sim.simulate import simulate_capture, summary, write_captures

    err = Console(stderr=True)
    with err.status(f"simulating {scenario} ...", spinner="dots") if sys.stderr.isatty() else _null():
        res = simulate_capture(scenario, duration_s=duration, seed=seed, imu_profile=imu_profile,
                               outages=outages, rate_hz=rate_hz)
    with err.status("writing captures ...", spinner="dots") if sys.stderr.isatty() else _null():
        files = write_captures(res, outdir)
    s = summary(res, files)
    if as_json:
        print(json.dumps(s, indent=2, allow_nan=False))
        return
    from rich.markup import escape

    out = Console()
    outs = ", ".join(f"{a:g}-{b:g} s" for a, b in res.outages) or "none"
    out.print(f"insgps simulate: {escape(scenario)} (seed {seed}, IMU profile {escape(res.imu_profile)})", highlight=False)
    out.print(f"  duration {s['duration_s']:.1f} s, distance {s['distance_m'] / 1000:.2f} km", highlight=False)
    out.print(f"  IMU frames {s['frames']} at {int(res.rate_hz)} Hz ({s['saturated_frames']} saturated)", highlight=False)
    out.print(f"  GPS fixes {s['gps_fixes']} of {s['gps_epochs']} epochs, outages: {outs}", highlight=False)
    out.print("  wrote " + ", ".join(escape(str(p)) for p in files.values()), highlight=False)


class _null:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False
