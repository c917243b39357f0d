"""``insgps tune run.mcap``: the noise model identified from the recording itself."""

from __future__ import annotations

import json
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    app.command("tune")(tune)


def tune(
    recording: str = typer.Argument(..., help="Ingested recording (.mcap with /imu/raw and /gps/fix), or a ROS 2 bag (folder or .mcap)."),
    output: Optional[str] = typer.Option(None, "--output", "-o", help="Write the tuned configuration (TOML) here."),
    config: Optional[str] = typer.Option(None, "--config", help="Starting configuration (TOML; default: the recording's defaults)."),
    budget_s: Optional[float] = typer.Option(None, "--budget-s", help="Stop searching after this many seconds (the best so far is kept)."),
    rrd: Optional[str] = typer.Option(None, "--rrd", help="Write the innovations and NIS before/after as a Rerun recording."),
    as_json: bool = typer.Option(False, "--json", help="Print a machine-readable summary."),
    static_config: Optional[str] = typer.Option(
        None, "--static-config", help="Also write the configuration from the static Allan alone (TOML), for comparison."),
    imu_topic: Optional[str] = typer.Option(None, "--imu-topic", help="ROS 2 bag input: the sensor_msgs/msg/Imu topic (when there are several)."),
    gps_topic: Optional[str] = typer.Option(None, "--gps-topic", help="ROS 2 bag input: the sensor_msgs/msg/NavSatFix topic (when there are several)."),
    velocity_topic: Optional[str] = typer.Option(None, "--velocity-topic", help="ROS 2 bag input: the TwistWithCovarianceStamped or Odometry velocity topic."),
) -> None:
    """Identify the IMU noise, bias instability and GNSS sigma scale from the recording:
    static Allan floor, innovation likelihood, cross-validation with GNSS withheld in windows."""
    from pathlib import Path

    from rich.console import Console
    from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

    from pipeline.mcap.atomic import atomic_output
    from pipeline.errors import ConfigError
    from pipeline.imu.tune import config_toml, tune_input, tune_recording

    from pipeline.ros2.bag import bag_files, is_ros2_bag

    inputs = [Path(recording).resolve()]
    if is_ros2_bag(recording):
        inputs += [f.resolve() for f in bag_files(recording)]
        if Path(recording).is_dir():
            inputs.append((Path(recording) / "metadata.yaml").resolve())
    for opt, path in (("--output", output), ("--static-config", static_config)):
        if path is not None and Path(path).resolve() in inputs:
            raise ConfigError(f"{opt}: the configuration would overwrite the recording", path=path)
        if path is not None and config is not None and Path(path).resolve() == Path(config).resolve():
            raise ConfigError(f"{opt}: the configuration would overwrite the starting configuration", path=path)
    if output is not None and static_config is not None and Path(output).resolve() == Path(static_config).resolve():
        raise ConfigError("--output and --static-config name the same file", path=output)
    err = Console(stderr=True)
    import contextlib

    with contextlib.ExitStack() as stack:
        bar = stack.enter_context(Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                                           TimeElapsedColumn(), console=err, transient=True,
                                           disable=not err.is_terminal))
        task = bar.add_task(recording, total=1.0)

        def progress(stage: str, frac: float) -> None:
            bar.update(task, description=f"{recording}: {stage}", completed=frac)

        # a ROS 2 bag is converted once, for the tune and its Rerun view
        progress("reading", 0.0)
        rec, _report = stack.enter_context(tune_input(recording, imu_topic=imu_topic, gps_topic=gps_topic,
                                                      velocity_topic=velocity_topic))
        res = tune_recording(rec, config_path=config, budget_s=budget_s, progress=progress)
        if rrd is not None:
            from pipeline.view.tune_view import write_tune_rrd

            write_tune_rrd(rec, res, rrd, config_path=config)
    text = config_toml(res)
    if static_config is not None:
        try:
            static_text = config_toml(res, static_only=True)
        except ValueError as e:
            raise ConfigError(f"--static-config: {e}", path=recording) from e
    if output is not None:
        with atomic_output(output) as f:
            f.write(text.encode())
    if static_config is not None:
        with atomic_output(static_config) as f:
            f.write(static_text.encode())
    if as_json:
        d = res.to_dict()
        d["output"] = output
        print(json.dumps(d, indent=2, default=float))
        return
    out = Console()
    from rich.table import Table

    t = Table(title=f"{recording}: tuned in {res.seconds:.1f} s ({res.runs} filter runs)")
    for col in ("term", "scale", "1-sigma factor", "source"):
        t.add_column(col)
    from pipeline.imu.tune import _KEYS

    for p, key in _KEYS.items():
        s = res.sigmas.get(p)
        t.add_row(key, f"{res.scales[p]:.3g}", "-" if s is None else f"x/{s:.2f}", res.sources.get(key, ""))
    out.print(t)
    b, a = res.before, res.after
    tb = Table(title=f"held-out drift, ekf15 ({len(res.windows)} windows of GNSS withheld)")
    for col in ("", "RMS of max H (m)", "3-sigma containment", "log-likelihood"):
        tb.add_column(col)
    rows = [("before", b)] + ([("static Allan alone", res.static_only)] if res.static_only else []) + [("after", a)]
    for name, d in rows:
        tb.add_row(name, f"{d.get('cv_rms_max_h_m', float('nan')):.3f}", f"{d.get('containment', float('nan')):.3f}",
                   f"{d.get('log_likelihood', float('nan')):.1f}")
    out.print(tb)
    est = res.estimated
    out.print(f"platform {est.get('platform')}, IMU time offset {1e3 * (est.get('imu_time_offset_s') or 0.0):+.1f} ms, "
              f"GNSS velocity lag {1e3 * (est.get('gps_velocity_lag_s') or 0.0):.0f} ms"
              + (" (budget reached: the best so far)" if est.get("timed_out") else ""))
    if static_config is not None:
        out.print(f"wrote {static_config}: the configuration from the static Allan alone")
    if output is not None:
        out.print(f"wrote {output}: insgps process {recording} --config {output}")
    else:
        out.print(text)
