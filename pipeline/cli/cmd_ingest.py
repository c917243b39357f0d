"""``insgps ingest --imu FILE --gps FILE [--gps FILE ...] -o run.mcap``: raw captures into an
MCAP recording, with the integrity report (:mod:`pipeline.formats.ingest`)."""

from __future__ import annotations

import json
import sys
from typing import List, Optional

import typer


def register(app: typer.Typer) -> None:
    app.command("ingest")(ingest)


def _csv_options(values: list[str] | None) -> dict | None:
    """``["gyro_unit=deg/s", "gyro=gx,gy,gz"]`` -> options of the generic CSV reader."""
    from pipeline.errors import ConfigError

    if not values:
        return None
    out: dict = {}
    for v in values:
        key, sep, val = v.partition("=")
        if not sep:
            raise ConfigError(f"--csv {v!r}: expected KEY=VALUE")
        key = key.strip()
        if key in ("gyro", "accel"):
            cols = [c.strip() for c in val.split(",")]
            out[key] = [int(c) if c.isdigit() else c for c in cols]
        elif key == "time":
            out[key] = int(val) if val.strip().isdigit() else val.strip()
        else:
            out[key] = val.strip()
    return out


def _fmt_time(t_ns) -> str:
    if t_ns is None:
        return "-"
    from pipeline.formats.bp3010 import format_utc_ns

    return format_utc_ns(int(t_ns))


def _summary(report: dict) -> str:
    from pipeline.errors import printable

    imu = report["imu"]
    lines = [f"wrote {printable(str(report['output']))}"]
    st = imu.get("stream", {})
    lines.append(f"IMU  {imu['format']}: {st.get('count', 0)} samples, "
                 f"{_fmt_time(st.get('time_start_ns'))} .. {_fmt_time(st.get('time_end_ns'))}, "
                 f"{st.get('span_s', 0.0):.1f} s, gaps {st.get('n_gaps', 0)}")
    lines += _dropped_rows(imu)
    if imu["format"] == "csv":
        # what the generic CSV reader took from the header and the values (columns, units, time)
        lines += [f"     {k.replace('_', ' ')}: {v}" for k, v in (imu.get("options_detected") or {}).items()]
    lines += _sample_clock_lines(imu)
    if imu["format"] == "bp3010":
        lines.append(
            "     bytes {bytes_read}, frames ok {frames_ok}, checksum failures {checksum_failures}, "
            "resyncs {resyncs}, bytes skipped {bytes_skipped}, dropped frames {dropped_frames} "
            "(+{dropped_before_first} before the first), duplicates {duplicates}, "
            "saturations gyro {gyro_saturations} accel {accel_saturations}, "
            "start time from {start_time_source}".format(**imu))
    elif imu["format"] == "ubx":
        lines.append("     frames ok {frames_ok}, checksum failures {checksum_failures}, "
                     "bytes skipped {bytes_skipped}, truncated {truncated}".format(**imu))
    for g in report["gps"]:
        if g["format"] == "nmea":
            rej = ", ".join(f"{k} {v}" for k, v in g["rejected_by_reason"].items()) or "none"
            lines.append(f"GPS  nmea {printable(str(g.get('path', '')))}: accepted {g['accepted']} "
                         f"({', '.join(f'{k} {v}' for k, v in g['accepted_by_type'].items())}), "
                         f"rejected {g['rejected']} ({rej}), bytes skipped {g['bytes_skipped']}, "
                         f"fixes {g['fixes']}, no-fix epochs {g['no_fix_epochs']}")
        elif g["format"] == "ubx":
            lines.append(f"GPS  ubx {printable(str(g.get('path', '')))}: frames ok {g['frames_ok']}, checksum failures "
                         f"{g['checksum_failures']}, NAV-PVT {g['nav_pvt']}")
        elif g["format"] == "rtklib-pos":
            qc = ", ".join(f"{k} {v}" for k, v in g["quality_counts"].items())
            lines.append(f"GPS  rtklib .pos {printable(str(g.get('path', '')))}: {g['solutions']} solutions ({qc}), "
                         f"time {g['time_system']}, position {g['position']}, heights {g['heights']}, "
                         f"velocity {'yes' if g['velocity'] else 'no'}, sigmas from the fix quality "
                         f"{g['sigmas_from_quality']}")
            lines += _dropped_rows(g)
        else:
            lines.append(f"GPS  {g['format']}: {g.get('rows', 0)} rows")
            lines += _dropped_rows(g)
    gs = report["gps_stream"]
    lines.append(f"GPS  {gs.get('count', 0)} epochs, {_fmt_time(gs.get('time_start_ns'))} .. "
                 f"{_fmt_time(gs.get('time_end_ns'))}, gaps {gs.get('n_gaps', 0)} "
                 f"(longest {gs.get('max_gap_s', 0.0):.1f} s)")
    lines += _clock_lines(report)
    if not report.get("overlap", True):
        lines.append("warning: the IMU and GPS time spans do not overlap")
    m = report["messages"]
    lines.append("channels: " + ", ".join(f"{k} {v}" for k, v in m.items()))
    return "\n".join(lines)


def _sample_clock_lines(rep: dict) -> list[str]:
    """A polling logger's repeats and the samples' instants taken back from jittery stamps
    (``pipeline.formats.sampling``)."""
    out = []
    if rep.get("polled_repeats_dropped"):
        out.append(f"     polled repeats dropped: {rep['polled_repeats_dropped']} (the same sample read again)")
    c = rep.get("sample_clock") or {}
    if c.get("applied"):
        lat = c["latency_above_least_s"]
        out.append(f"     sample clock: the stamps jitter (steps spread {c['step_spread']:.0%} of the period); "
                   f"instants from their lower envelope, period {c['period_s'] * 1e3:.4f} ms, "
                   f"{c['missing_samples']} samples missing, reads late by {lat['median'] * 1e3:.1f} ms "
                   f"(p99 {lat['p99'] * 1e3:.1f} ms)")
    return out


def _dropped_rows(rep: dict) -> list[str]:
    """The text log rows the parser dropped (``pipeline.formats.textlogs._drop_repeated_rows``)."""
    dropped = [(rep.get(k, 0), what) for k, what in (("repeated_rows_dropped", "repeats of the row before"),
                                                     ("same_time_rows_dropped", "at a time already seen"),
                                                     ("out_of_order_rows_dropped", "out of time order"))]
    if not any(n for n, _w in dropped):
        return []
    return ["     rows dropped: " + ", ".join(f"{n} {w}" for n, w in dropped if n)]


def _clock_lines(report: dict) -> list[str]:
    clock = report.get("imu_clock")
    if clock is not None and clock.get("applied"):
        return [f"IMU clock: {clock['shift_s']:+.3f} s added to the IMU's stamps ({clock['reason']})"]
    if clock is not None and "shift_s" in clock and not report.get("overlap", True):
        return [f"IMU clock: not matched to the GNSS's ({clock['reason']})"]
    return []


def _ros2_summary(report: dict) -> str:
    r = report["ros2"]
    lines = [f"wrote {report['output']}"]
    st = report["imu"]["stream"]
    lines.append(f"IMU  ros2 {r['imu_topic']}: {st.get('count', 0)} samples, "
                 f"{_fmt_time(st.get('time_start_ns'))} .. {_fmt_time(st.get('time_end_ns'))}, "
                 f"{st.get('span_s', 0.0):.1f} s, gaps {st.get('n_gaps', 0)}")
    gs = report["gps_stream"]
    nmea = r.get("gps_nmea")
    lines.append(f"GPS  ros2 {r['gps_topic']}: {gs.get('count', 0)} fixes ({report['gps'][0]['no_fix']} without a fix)"
                 + (f", NMEA sentences: accepted {nmea['accepted']}, rejected {nmea['rejected']}, velocity from RMC/VTG"
                    if nmea else f", velocity from {r['velocity_topic']}" if r["velocity_topic"] else
                    ", no velocity topic"))
    for role, t in r["time"].items():
        off = t.get("log_minus_stamp_s")
        fix = t.get("stamp_minus_fix_time_s")
        lines.append(f"time {role} {t['topic']}: {t['time_source']}"
                     + (f", log time - stamp median {off['median'] * 1e3:.3f} ms "
                        f"(min {off['min'] * 1e3:.3f}, max {off['max'] * 1e3:.3f})" if off else "")
                     + (f", stamp - fix time median {fix['median'] * 1e3:.1f} ms" if fix else ""))
    if r["unused_topics"]:
        lines.append("not used: " + ", ".join(r["unused_topics"]))
    for rep in r["repairs"]:
        lines.append(f"repair: {rep}")
    lines += _clock_lines(report)
    if not report.get("overlap", True):
        lines.append("warning: the IMU and GPS time spans do not overlap")
    m = report["messages"]
    lines.append("channels: " + ", ".join(f"{k} {v}" for k, v in m.items()))
    return "\n".join(lines)


def ingest(
    imu: Optional[str] = typer.Option(None, "--imu", help="IMU capture (BP3010, UBX, KF-GINS text or CSV)."),
    gps: Optional[List[str]] = typer.Option(None, "--gps", help="GPS log (NMEA, UBX or KF-GINS text); repeatable."),
    output: str = typer.Option(..., "-o", "--output", help="Output MCAP recording."),
    imu_format: Optional[str] = typer.Option(None, "--imu-format", help="bp3010 | ubx | kfgins | csv (default: detected)."),
    gps_format: Optional[str] = typer.Option(None, "--gps-format", help="nmea | ubx | rtklib | kfgins (default: detected)."),
    start_time: Optional[str] = typer.Option(None, "--start-time", help="ISO 8601 UTC time of the first BP3010 frame (instead of the sidecar)."),
    gps_week: Optional[int] = typer.Option(None, "--gps-week", help="GPS week for logs in seconds of week."),
    date: Optional[str] = typer.Option(None, "--date", help="UTC date YYYY-MM-DD for NMEA logs without RMC."),
    imu_rotation: Optional[str] = typer.Option(None, "--imu-rotation", help="IMU mounting ROLL,PITCH,YAW in degrees (metadata)."),
    lever_arm: Optional[str] = typer.Option(None, "--lever-arm", help="IMU-to-antenna lever arm X,Y,Z in metres, body axes (metadata)."),
    csv: Optional[List[str]] = typer.Option(None, "--csv", help="Generic CSV option KEY=VALUE (time, gyro, accel, gyro_unit, accel_unit, kind, time_base); repeatable."),
    ros2: Optional[str] = typer.Option(None, "--ros2", help="A ROS 2 bag (rosbag2 folder or its .mcap) instead of --imu/--gps."),
    imu_topic: Optional[str] = typer.Option(None, "--imu-topic", help="ROS 2 bag: the sensor_msgs/msg/Imu topic (when there are several)."),
    gps_topic: Optional[str] = typer.Option(None, "--gps-topic", help="ROS 2 bag: the sensor_msgs/msg/NavSatFix topic (when there are several)."),
    velocity_topic: Optional[str] = typer.Option(None, "--velocity-topic", help="ROS 2 bag: the TwistWithCovarianceStamped or Odometry velocity topic."),
    imu_clock: str = typer.Option("auto", "--imu-clock", help="auto: an IMU stamped on another clock than the GNSS is put on the GNSS clock by the turns both see; keep: the stamps as read."),
    as_json: bool = typer.Option(False, "--json", help="Print the integrity report as JSON."),
) -> None:
    """Turn raw IMU and GPS captures (or a ROS 2 bag) into an MCAP recording and print the
    integrity report."""
    from pathlib import Path

    from pipeline.errors import ConfigError
    from pipeline.paths import check_outputs

    # before the heavy imports: a refused output costs no start-up (ingest_captures checks too)
    if ros2 is not None:
        check_outputs({"--ros2": ros2}, {"-o": output})
    elif imu is not None:
        check_outputs({"--imu": imu, **{f"--gps {g}": g for g in gps}, "the IMU sidecar": Path(imu + ".json")},
                      {"-o": output})
    from pipeline.formats.ingest import _json_default, ingest_captures

    from rich.console import Console

    err = Console(stderr=True)
    if ros2 is not None:
        if imu is not None or gps:
            raise ConfigError("--ros2 excludes --imu and --gps (the bag holds both)")
        from pipeline.ros2.bag import convert_bag

        with err.status("ingesting") as status:
            report = convert_bag(ros2, output, imu_topic=imu_topic, gps_topic=gps_topic,
                                 velocity_topic=velocity_topic, imu_rotation_deg=imu_rotation,
                                 lever_arm_m=lever_arm, imu_clock=imu_clock,
                                 progress=lambda s: status.update(s))
        sys.stdout.write((json.dumps(report, default=_json_default) if as_json else _ros2_summary(report)) + "\n")
        return
    if imu is None or not gps:
        raise ConfigError("give --imu FILE and --gps FILE (or --ros2 BAG)")
    if imu_topic or gps_topic or velocity_topic:
        raise ConfigError("--imu-topic, --gps-topic and --velocity-topic apply to --ros2 bags")
    with err.status("ingesting") as status:
        report = ingest_captures(
            imu=imu, gps=gps, output=output, imu_format=imu_format, gps_format=gps_format,
            start_time=start_time, gps_week=gps_week, date=date, imu_rotation_deg=imu_rotation,
            lever_arm_m=lever_arm, csv_options=_csv_options(csv), imu_clock=imu_clock,
            progress=lambda s: status.update(s),
        )
    if as_json:
        sys.stdout.write(json.dumps(report, default=_json_default) + "\n")
    else:
        sys.stdout.write(_summary(report) + "\n")
