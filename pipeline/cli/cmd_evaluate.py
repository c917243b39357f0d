"""``insgps evaluate OUT.mcap --truth TRUTH.parquet|csv``: accuracy of each processed variant
against a truth trajectory."""

from __future__ import annotations

import json
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)


def evaluate(
    recording: str = typer.Argument(..., help="Processed recording (.mcap with /nav/<variant>/state channels)."),
    truth: str = typer.Option(..., "--truth", help="Truth trajectory: the simulator's Parquet, or any Parquet/CSV with time, lat, lon, height (+ optional velocity, attitude)."),
    variants: Optional[str] = typer.Option(None, "--variants", help="Comma list of variants to evaluate (default: all in the recording)."),
    skip_s: Optional[float] = typer.Option(None, "--skip-s", help="Ignore the first SKIP_S seconds (e.g. the alignment period)."),
    as_json: bool = typer.Option(False, "--json", help="Print the figures as JSON."),
) -> None:
    """Per variant: horizontal and vertical RMS outside outages, max and end horizontal
    error of each outage, heading/roll/pitch RMS, and the fraction of epochs inside the
    filter's 3-sigma."""
    from pathlib import Path

    from pipeline.paths import regular_input

    for p, what in ((Path(recording), "recording"), (Path(truth), "truth")):
        if p.exists():
            regular_input(p, what)
    from pipeline.processing.evaluate import evaluate_recording, format_table

    names = [v.strip() for v in variants.split(",") if v.strip()] if variants else None
    result = evaluate_recording(recording, truth, variants=names, t_start_s=skip_s)
    if as_json:
        print(json.dumps({"variants": result["variants"]}, indent=2, allow_nan=False))
    else:
        from rich.console import Console
        from rich.markup import escape

        out = Console()
        from pipeline.errors import printable

        out.print(f"insgps evaluate: {escape(printable(recording))} against {escape(printable(truth))}")
        out.print(escape(format_table(result)), highlight=False)
