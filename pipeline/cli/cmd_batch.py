"""``insgps batch DIR_OR_GLOB --jobs N``: process many recordings in parallel."""

from __future__ import annotations

import json
import sys
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    app.command("batch")(batch)


def batch(
    spec: str = typer.Argument(..., help="Directory of *.mcap recordings, or a glob pattern (quote it)."),
    jobs: int = typer.Option(1, "--jobs", "-j", help="Worker processes."),
    outdir: Optional[str] = typer.Option(None, "--output-dir", "-o", help="Directory for the <stem>.nav.mcap outputs (default: beside each input)."),
    variants: Optional[str] = typer.Option(None, "--variants", help="Comma list of variants, or 'all' (default: combined_constrained + ins_only)."),
    config: Optional[str] = typer.Option(None, "--config", help="Processing configuration (TOML)."),
    engine: str = typer.Option("local", "--engine", help="local (process pool) or dask (dask.distributed)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask scheduler address, e.g. tcp://host:8786 (default: start a LocalCluster)."),
    force: bool = typer.Option(False, "--force", help="Reprocess outputs that are up to date."),
    rrd: bool = typer.Option(False, "--rrd", help="Also write the Rerun recording (.rrd) beside each output."),
    as_json: bool = typer.Option(False, "--json", help="Print a machine-readable summary."),
) -> None:
    """Process every recording (skipping *.nav.mcap outputs and up-to-date outputs); one
    failing file is reported and skipped, the exit status is non-zero if any failed."""
    from pipeline.batch.runner import run_batch
    from pipeline.errors import printable

    progress = None
    task = None

    def on_start(n: int) -> None:
        # called while the fork server boots: rich is imported off the critical path (its
        # refresh thread is harmless: workers are forked from the server, not from here)
        nonlocal progress, task
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        err = Console(stderr=True)
        progress = Progress(TextColumn("[bold]batch"), BarColumn(), MofNCompleteColumn(),
                            TimeElapsedColumn(), TextColumn("{task.description}"),
                            console=err, transient=True, disable=not err.is_terminal)
        task = progress.add_task("", total=n)
        progress.start()

    def on_item(item) -> None:
        from pathlib import Path

        if progress is not None:
            from rich.markup import escape

            progress.update(task, advance=1, description=f"{escape(printable(Path(item.input).name))}: {item.status}")

    try:
        result = run_batch(spec, jobs=jobs, outdir=outdir, variants=variants, config_path=config,
                           engine=engine, scheduler=scheduler, force=force, rrd=rrd,
                           on_item=on_item, on_start=on_start)
    finally:
        if progress is not None:
            progress.stop()
    if as_json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        from rich.console import Console
        from rich.markup import escape
        from rich.table import Table

        out = Console()
        table = Table(title=f"insgps batch: {len(result.items)} file(s), engine {result.engine}, "
                            f"{result.jobs} job(s), {result.wall_s:.1f} s")
        table.add_column("input")
        table.add_column("status")
        table.add_column("time \\[s]", justify="right")
        table.add_column("output / reason", overflow="fold")
        for it in result.items:
            style = {"failed": "red", "skipped": "yellow", "processed": "green"}[it.status]
            table.add_row(escape(printable(it.input)), f"[{style}]{it.status}[/{style}]",
                          f"{it.seconds:.2f}",
                          escape(printable(it.reason if it.status == "failed" else it.output)))
        out.print(table)
        out.print(f"processed {result.n_processed}, skipped {result.n_skipped} (up to date), "
                  f"failed {result.n_failed}")
    if result.n_failed:
        for it in result.items:
            if it.status == "failed":
                print(f"insgps: error: {printable(it.reason)}", file=sys.stderr)
        raise typer.Exit(code=1)
