"""`insgps allan`: IMU noise characterization by overlapping Allan variance (paper section
5.1, Table II) from a static recording or capture."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def allan(
    source: Path = typer.Argument(..., help="Static recording (.mcap with /imu/raw) or BP3010 capture (.bp3010)."),
    json_out: bool = typer.Option(False, "--json", help="Print the coefficients (Table II units) as JSON."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Write the log-log Allan deviation plot (PNG)."),
    rrd: Optional[Path] = typer.Option(None, "--rrd", help="Write the Allan curves as a Rerun recording."),
    config_out: Optional[Path] = typer.Option(
        None, "--config-out", help="Write the [noise] configuration for `insgps process --config`."
    ),
    taus: str = typer.Option("decade", "--taus", help="Averaging times: decade (~10 per decade), octave or all."),
    confidence: float = typer.Option(0.683, "--confidence", help="Confidence level of the intervals."),
    curves: bool = typer.Option(False, "--curves", help="Include the Allan deviation curves in --json."),
) -> None:
    """Overlapping Allan deviation of every gyro and accelerometer axis with confidence
    intervals, the five-term fit (Qz, Q, B, K, R) with uncertainties, unresolvable terms
    marked; optionally the noise configuration, a PNG plot and a Rerun recording."""
    import json
    import sys

    from pipeline.paths import check_outputs, regular_input

    check_outputs({"the source": source}, {"--config-out": config_out, "--plot": plot, "--rrd": rrd})
    if source.exists():
        regular_input(source, "source")
    from rich.progress import Progress

    from pipeline.imu.allan_report import (
        TERM_NAMES,
        UNITS,
        analyze,
        load_imu_series,
        report_dict,
        write_noise_config,
        write_plot,
        write_rrd,
    )
    from pipeline.errors import ConfigError

    if taus not in ("decade", "octave", "all"):
        raise ConfigError(f"--taus must be decade, octave or all, got {taus!r}")
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"--confidence must be in (0, 1), got {confidence}")
    series = load_imu_series(source)
    with Progress(transient=True, console=None, redirect_stdout=False, disable=not sys.stderr.isatty()) as prog:
        task = prog.add_task("Allan variance", total=6)
        report = analyze(series, taus=taus, confidence=confidence, progress=lambda: prog.advance(task))
    written = []
    if config_out is not None:
        written.append(str(write_noise_config(report, config_out)))
    if plot is not None:
        written.append(str(write_plot(report, plot)))
    if rrd is not None:
        written.append(str(write_rrd(report, rrd)))
    if json_out:
        doc = report_dict(report, curves=curves)
        doc["meta"]["written"] = written
        print(json.dumps(doc, indent=2))
        return
    from pipeline.errors import printable

    s = report.series
    print(f"{printable(str(s.source))}: {s.n} samples at {1.0 / s.dt_s:g} Hz ({s.n * s.dt_s / 3600:.2f} h)"
          + ("" if s.n == s.n_total else f", longest contiguous run {s.segment[0]}..{s.segment[1]} of {s.n_total}"))
    for sensor in ("gyro", "accel"):
        units = UNITS[sensor]
        print(f"{sensor}  " + "  ".join(f"{n} [{units[n]}]".rjust(22) for n in TERM_NAMES))
        for axis in ("x", "y", "z"):
            fit = report.get(sensor, axis).fit
            cells = []
            for n in TERM_NAMES:
                v = getattr(fit.coeffs, n)
                cells.append(("x" if v is None else f"{v:.3e}±{getattr(fit.sigmas, n):.1e}").rjust(22))
            print(f"   {axis}  " + "  ".join(cells))
    print("x = unresolvable (never dominant or not significant at 3 sigma)")
    for sensor in ("gyro", "accel"):
        fl = [report.get(sensor, axis).q_psd_floor for axis in ("x", "y", "z")]
        print(f"{sensor} white noise from the PSD floor [{UNITS[sensor]['Q']}]: "
              + "  ".join(f"{a} {'x' if f is None else f'{f:.3e}'}" for a, f in zip("xyz", fl)))
    for w in written:
        print(f"wrote {printable(w)}")


def register(app: typer.Typer) -> None:
    app.command("allan")(allan)
