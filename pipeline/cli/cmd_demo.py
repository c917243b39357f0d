"""``insgps demo [OUTDIR]``: simulate the paper's drive, ingest, process with every variant,
evaluate against the truth, write the Rerun recording, print the comparison."""

from __future__ import annotations

import json
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)


def demo(
    outdir: str = typer.Argument("demo-out", help="Output directory (created)."),
    scenario: str = typer.Option("paper-drive", "--scenario", help="Simulated scenario (see `insgps simulate --help`)."),
    duration: Optional[float] = typer.Option(None, "--duration", help="Duration in seconds (not for paper-drive)."),
    seed: int = typer.Option(0, "--seed", help="Random seed of the simulation."),
    variants: str = typer.Option("all", "--variants", help="Variants to run: 'all' or a comma list."),
    no_rrd: bool = typer.Option(False, "--no-rrd", help="Do not write the Rerun recording."),
    as_json: bool = typer.Option(False, "--json", help="Print a machine-readable summary."),
) -> None:
    """The newcomer's first command: the whole chain on the paper's 12-minute drive with its
    100 s GPS outage, ending with the per-variant accuracy table."""
    from rich.console import Console

    from pipeline.sim.demo import run_demo

    err = Console(stderr=True)
    labels = {"simulate": "simulating the drive", "ingest": "ingesting the captures",
              "process": "running every variant", "evaluate": "evaluating against the truth",
              "view": "writing the Rerun recording"}
    with err.status("demo", spinner="dots") as status:
        def progress(step: str) -> None:
            status.update(labels.get(step, step))

        res = run_demo(outdir, scenario=scenario, duration_s=duration, seed=seed, variants=variants,
                       rrd=not no_rrd, progress=progress if err.is_terminal else None)
    if as_json:
        print(json.dumps(res.to_dict(), indent=2, default=str))
        return
    out = Console(highlight=False, soft_wrap=True)
    out.print(f"[bold]insgps demo[/bold]: {res.scenario}, {res.process['imu_samples']} IMU samples, "
              f"{res.process['gps_fixes']} GPS fixes, {res.timing['total_s']:.1f} s")
    out.print()
    from rich.markup import escape

    print(res.table)  # plain text, never wrapped to the console width
    out.print()
    out.print("[bold]files[/bold]")
    for role, p in res.files.items():
        out.print(f"  {role:<18} {escape(p)}")
    for n in res.notes:
        out.print(f"note: {escape(n)}")
    if "rerun" in res.files:
        out.print(f"\nopen the viewer:  uv run rerun {escape(res.files['rerun'])}")
    out.print(f"dataframes:       pipeline.read_frames({escape(repr(res.files['processed']))})")
    steps = ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in res.timing.items() if k != "total_s")
    out.print(f"time:             {steps}")
