"""`insgps doctor` and `insgps recover`: check a recording, salvage a damaged one."""

from __future__ import annotations

from pathlib import Path

import typer


def doctor(
    recording: Path = typer.Argument(..., help="MCAP recording to check."),
    json_out: bool = typer.Option(False, "--json", help="Print the diagnosis as JSON."),
) -> None:
    """Scan a recording with CRC validation; list its channels and every problem with its byte
    offset. Exit status 1 when the recording is damaged."""
    import json

    from pipeline.mcap.doctor import diagnose, format_diagnosis
    from pipeline.paths import regular_input

    if recording.exists():
        regular_input(recording, "recording")
    d = diagnose(recording)
    print(json.dumps(d.to_dict(), indent=2) if json_out else format_diagnosis(d))
    if not d.healthy:
        raise typer.Exit(1)


def recover(
    recording: Path = typer.Argument(..., help="Damaged MCAP recording (never modified)."),
    output: Path = typer.Option(..., "-o", "--output", help="Where to write the salvaged recording."),
    json_out: bool = typer.Option(False, "--json", help="Print the report as JSON."),
) -> None:
    """Write everything readable of a damaged recording to a new valid one and report what
    was lost."""
    import json

    from pipeline.mcap.doctor import format_diagnosis, recover as do_recover

    r = do_recover(recording, output)
    if json_out:
        print(json.dumps(r.to_dict(), indent=2))
    else:
        print(format_diagnosis(r.diagnosis))
        from pipeline.errors import printable

        print(f"wrote {printable(r.output)}: {r.messages_written} messages recovered")


def register(app: typer.Typer) -> None:
    app.command("doctor")(doctor)
    app.command("recover")(recover)
