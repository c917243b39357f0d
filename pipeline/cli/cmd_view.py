"""`insgps view`: a processed recording in the Rerun viewer (or saved as .rrd)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Optional

import typer


def _can_spawn() -> bool:
    has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return has_display and shutil.which("rerun") is not None


def view(
    recording: Path = typer.Argument(..., help="Processed MCAP (output of `insgps process`)."),
    save: Optional[Path] = typer.Option(None, "--save", help="Write the Rerun recording to this .rrd file."),
    spawn: bool = typer.Option(False, "--spawn", help="Open the Rerun viewer (needs a display)."),
    serve: bool = typer.Option(False, "--serve", help="Serve the recording to a web viewer."),
    truth: Optional[Path] = typer.Option(None, "--truth", help="Truth Parquet/CSV to show beside the solution."),
    variant: Optional[str] = typer.Option(None, "--variant", help="Variant whose filter health is shown."),
    full_rate: bool = typer.Option(False, "--full-rate", help="Log every IMU sample (default: 16 Hz series)."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Turn a processed recording into a Rerun recording: map, local trajectory, heading and
    heading drift, roll/pitch, filter health and events, with a saved default layout."""
    import json
    import sys

    from pipeline.errors import InputFormatError
    from pipeline.paths import check_outputs, regular_input

    if not recording.exists():
        raise InputFormatError("no such file", path=recording)
    regular_input(recording, "recording")
    if truth is not None:
        regular_input(truth, "truth")
    if save is not None:
        check_outputs({"the recording": recording, "--truth": truth}, {"--save": save})
    from pipeline.view.rerun_view import write_rrd

    truth_df = None
    if truth is not None:
        import polars as pl

        from pipeline.processing.evaluate import load_truth
        from pipeline.processing.truth import truth_state_columns

        t_ns, track = load_truth(truth)
        truth_df = pl.DataFrame({"t_ns": t_ns, **truth_state_columns(track)})
    rate = None if full_rate else 16.0
    if spawn and not _can_spawn():
        print("insgps: no display for the viewer; saving an .rrd instead", file=sys.stderr)
        spawn = False
    if save is None and not spawn and not serve:
        save = recording.with_suffix(".rrd")
    if save is not None:
        check_outputs({"the recording": recording, "--truth": truth}, {"--save": save})
        summary = write_rrd(recording, save, truth=truth_df, main_variant=variant, series_rate_hz=rate)
        if json_out:
            print(json.dumps(summary.to_dict(), indent=2))
        else:
            from pipeline.errors import printable

            print(f"wrote {printable(str(summary.path))} ({summary.size_bytes / 1e6:.1f} MB): variants {', '.join(summary.variants)}; "
                  f"filter health of {summary.main_variant}")
            print(f"open it with: rerun {printable(str(summary.path))}")
    if spawn or serve:
        import rerun as rr

        from pipeline.tables.frames import read_frames
        from pipeline.view.rerun_blueprint import build_blueprint
        from pipeline.view.rerun_view import APPLICATION_ID, log_frames, time_range

        rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording.stem)
        frames = read_frames(recording)
        _, main, _ = log_frames(rec, frames, truth=truth_df, main_variant=variant, series_rate_hz=rate)
        bp = build_blueprint(main or "filter", time_range(frames))
        if spawn:
            rec.spawn(default_blueprint=bp)
        else:
            uri = rec.serve_grpc(default_blueprint=bp)
            rr.serve_web_viewer(connect_to=uri, open_browser=False)
            print(f"serving {uri}; press Ctrl-C to stop", file=sys.stderr)
            import time

            while True:
                time.sleep(1)


def register(app: typer.Typer) -> None:
    app.command("view")(view)
