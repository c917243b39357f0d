"""``insgps export run.nav.mcap --parquet DIR``: one Parquet file per topic."""

from __future__ import annotations

import json
from typing import List, Optional

import typer


def register(app: typer.Typer) -> None:
    app.command("export")(export)


def export(
    recording: str = typer.Argument(..., help="Recording (.mcap) to export."),
    parquet: str = typer.Option(..., "--parquet", help="Output directory for the Parquet files."),
    topic: Optional[List[str]] = typer.Option(None, "--topic", help="Only this topic (repeatable)."),
    hive: bool = typer.Option(False, "--hive", help="Hive layout DIR/<topic>/run=<stem>/part-0.parquet (many recordings in one DIR)."),
    as_json: bool = typer.Option(False, "--json", help="Print a machine-readable summary."),
) -> None:
    """Write every channel as a zstd Parquet file with the columns of read_frames
    (/nav/x/state -> nav__x__state.parquet)."""
    from pipeline.tables.export import export_parquet

    res = export_parquet(recording, parquet, topics=topic or None, hive=hive)
    if as_json:
        print(json.dumps(res.to_dict(), indent=2))
        return
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from pipeline.errors import printable

    def safe(s) -> str:
        return escape(printable(str(s)))

    table = Table(title=f"{safe(res.input)} -> {safe(res.outdir)} ({res.layout} layout)")
    table.add_column("topic")
    table.add_column("rows", justify="right")
    table.add_column("file", overflow="fold")
    for t, f in res.files.items():
        table.add_row(safe(t), str(res.rows[t]), safe(f))
    Console().print(table)
    Console().print(f"manifest: {safe(res.manifest)}")
