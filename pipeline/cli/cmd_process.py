"""``insgps process run.mcap``: strapdown + filters, results written back as MCAP channels."""

from __future__ import annotations

import json
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    app.command("process")(process)


def process(
    recording: str = typer.Argument(..., help="Input recording (.mcap with /imu/raw and /gps/fix), or a ROS 2 bag (folder or .mcap)."),
    output: Optional[str] = typer.Option(None, "--output", "-o", help="Output recording (default: <stem>.nav.mcap beside the input)."),
    config: Optional[str] = typer.Option(None, "--config", help="Processing configuration (TOML, see docs/config.md)."),
    variants: Optional[str] = typer.Option(None, "--variants", help="Comma list of variants, or 'all' (default: combined_constrained for a BP3010 capture, ekf15 for any other IMU; ins_only is always added)."),
    platform: Optional[str] = typer.Option(None, "--platform", help="car | pedestrian | aircraft | other | auto (default: the config's, else auto: from the GNSS track)."),
    heading: Optional[float] = typer.Option(None, "--heading", help="Known initial heading of the vehicle, degrees from north."),
    in_place: bool = typer.Option(False, "--in-place", help="Replace the input after the new file has been verified."),
    rrd: Optional[str] = typer.Option(None, "--rrd", help="Also write the Rerun recording to this .rrd ('auto': beside the output)."),
    output_encoding: str = typer.Option("protobuf", "--output-encoding", help="protobuf (default) | ros2: the /nav results as ROS 2 messages (nav_msgs/Odometry, sensor_msgs/NavSatFix, insgps_msgs/InsError)."),
    imu_topic: Optional[str] = typer.Option(None, "--imu-topic", help="ROS 2 bag input: the sensor_msgs/msg/Imu topic (when there are several)."),
    gps_topic: Optional[str] = typer.Option(None, "--gps-topic", help="ROS 2 bag input: the sensor_msgs/msg/NavSatFix topic (when there are several)."),
    velocity_topic: Optional[str] = typer.Option(None, "--velocity-topic", help="ROS 2 bag input: the TwistWithCovarianceStamped or Odometry velocity topic."),
    as_json: bool = typer.Option(False, "--json", help="Print a machine-readable summary."),
) -> None:
    """Run the variants on a recording and write a new recording with every input channel
    unchanged plus /nav/<variant>/* channels (existing /nav channels are replaced)."""
    from pathlib import Path

    from pipeline.errors import ConfigError
    from pipeline.paths import check_outputs

    if in_place and output is not None:
        raise ConfigError("--in-place and --output exclude each other")
    # the outputs named on the command line, before the heavy imports (a refusal is quick)
    named = {"--output": None if in_place else output, "--rrd": rrd if rrd not in (None, "auto") else None}
    check_outputs({"the input": recording, "--config": config}, named)
    from rich.console import Console

    from pipeline.processing.process import default_output, process_recording

    out_path = Path(recording) if in_place else Path(output) if output is not None else default_output(Path(recording))
    if rrd is not None:
        rrd_path = out_path.with_suffix(".rrd") if rrd == "auto" else Path(rrd)
        outs = {"--rrd": rrd_path} if in_place else {"--output": out_path, "--rrd": rrd_path}
        check_outputs({"the input": recording, "--config": config}, outs)
    from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

    err = Console(stderr=True)
    labels = {"convert": "converting the ROS 2 bag", "read": "reading", "run": "preparing", "write": "mechanization + filters + writing",
              "verify": "verifying"}
    with Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(), TimeElapsedColumn(),
                  console=err, transient=True, disable=not err.is_terminal) as bar:
        from rich.markup import escape

        from pipeline.errors import printable

        shown = escape(printable(recording))
        task = bar.add_task(shown, total=1.0)

        def progress(phase: str) -> None:
            bar.update(task, description=f"{shown}: {labels.get(phase, phase)}")

        def fraction(f: float) -> None:
            bar.update(task, completed=f)

        flt = {}
        if platform is not None:
            flt["platform"] = platform
        if heading is not None:
            flt["initial_heading_deg"] = float(heading)
        res = process_recording(recording, output, config_path=config, variants=variants,
                                in_place=in_place, progress=progress, on_progress=fraction,
                                overrides={"filter": flt} if flt else None,
                                output_encoding=output_encoding, imu_topic=imu_topic, gps_topic=gps_topic,
                                velocity_topic=velocity_topic)
    rrd_summary = None
    if rrd is not None:
        from pathlib import Path

        from pipeline.view.rerun_view import write_rrd

        rrd_path = Path(res.output).with_suffix(".rrd") if rrd == "auto" else Path(rrd)
        rrd_summary = write_rrd(res.output, rrd_path)
    if as_json:
        d = res.to_dict()
        if rrd_summary is not None:
            d["rrd"] = {"path": rrd_summary.path, "size_bytes": rrd_summary.size_bytes}
        print(json.dumps(d, indent=2))
        return
    from rich.markup import escape
    from rich.table import Table

    from pipeline.errors import printable

    out = Console()
    t = res.timing
    table = Table(title=f"{escape(printable(res.output))}  ({res.imu_samples} IMU samples, {res.gps_fixes} GPS fixes, "
                        f"{t['total_s']:.2f} s)")
    for col in ("variant", "states", "filter epochs", "fixes rejected", "outages", "mode switches", "events",
                "GPS NIS/dof"):
        table.add_column(col, justify="left" if col == "variant" else "right")
    flagged = []
    for v in res.variants:
        nis = "-" if not v.gps_pos_nis_count else f"{v.gps_pos_nis_mean:.2f}" + ("" if v.nis_consistent else " !")
        if v.gps_pos_nis_count and not v.nis_consistent:
            flagged.append(v.name)
        table.add_row(v.name, str(v.states), str(v.epochs), str(v.fixes_rejected), str(v.outages),
                      str(v.mode_switches), str(v.events), nis)
    out.print(table)
    if flagged:
        out.print(f"inconsistent (mean GPS position NIS per degree of freedom outside 0.5-2; the noise model does "
                  f"not match these data): {', '.join(flagged)}")
    if res.ros2 is not None:
        r = res.ros2
        offs = ", ".join(f"{k} {t['topic']} {t['time_source']}"
                         + (f" (log time - stamp {t['log_minus_stamp_s']['median'] * 1e3:.3f} ms)"
                            if t.get("log_minus_stamp_s") else "") for k, t in r["time"].items())
        out.print(f"ROS 2 bag: {offs}", markup=False)
        if r["unused_topics"]:
            out.print("not used: " + ", ".join(r["unused_topics"]), markup=False)
        for rep in r["repairs"]:
            out.print(f"repair: {rep}", markup=False)
    out.print(f"time: read {t['read_s']:.2f} s, mechanization + filters {t['run_s']:.2f} s, "
              f"write {t['write_s']:.2f} s" + (f", verify {t['verify_s']:.2f} s" if "verify_s" in t else ""))
    if rrd_summary is not None:
        out.print(f"wrote the Rerun recording {escape(printable(str(rrd_summary.path)))} ({rrd_summary.size_bytes / 1e6:.1f} MB)")
