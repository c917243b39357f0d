"""`insgps calibrate`: deterministic IMU errors from a rate-table / multi-position sequence."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def calibrate(
    recording: Path = typer.Argument(..., help="MCAP recording (/imu/raw) or BP3010 capture (.bp3010)."),
    rates: Optional[Path] = typer.Option(None, "--rates", help="Rate-table schedule CSV: t_start_s,t_end_s,axis,rate_deg_per_s."),
    positions: Optional[Path] = typer.Option(
        None, "--positions", help="Multi-position schedule CSV: t_start_s,t_end_s,roll_deg,pitch_deg,yaw_deg."
    ),
    accel_recording: Optional[Path] = typer.Option(
        None, "--accel-recording", help="Separate recording of the multi-position sequence (default: RECORDING)."
    ),
    lat: Optional[float] = typer.Option(None, "--lat", help="Site latitude, deg (default: median /gps/fix)."),
    height: Optional[float] = typer.Option(None, "--height", help="Site ellipsoidal height, m."),
    noise_config: Optional[Path] = typer.Option(
        None, "--noise-config", help="Configuration whose [noise] section (insgps allan) sets the Allan-limited bias sigma; default table2."
    ),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Configuration TOML to write/merge [calibration] into."),
    json_out: bool = typer.Option(False, "--json", help="Print the estimates as JSON."),
) -> None:
    """Estimate gyro biases, scale factors and misalignments from a rate-table sequence
    (--rates) and accelerometer biases, scale factors and misalignments from a multi-position
    static sequence (--positions); write them to the configuration `insgps process --config`
    reads."""
    import json

    from pipeline.imu.calibrate import calibrate_accel, calibrate_gyro, format_report, write_calibration
    from pipeline.errors import ConfigError

    if rates is None and positions is None:
        raise ConfigError("give --rates (gyro calibration) and/or --positions (accelerometer calibration)")
    from pipeline.paths import check_outputs

    from pipeline.paths import regular_input

    ins = {"the recording": recording, "--rates": rates, "--positions": positions,
           "--accel-recording": accel_recording, "--noise-config": noise_config}
    check_outputs(ins, {"-o": output})
    for role, p in ins.items():
        if p is not None and p.exists():
            regular_input(p, role.removeprefix("the ").lstrip("-"))
    results = []
    if rates is not None:
        results.append(calibrate_gyro(recording, rates, lat_deg=lat, height_m=height, noise_config=noise_config))
    if positions is not None:
        results.append(calibrate_accel(accel_recording or recording, positions, lat_deg=lat, height_m=height,
                                       noise_config=noise_config))
    if output is not None:
        write_calibration(results, output)
    if json_out:
        print(json.dumps({r.kind: r.to_dict() for r in results} | ({"config": str(output)} if output else {}), indent=2))
    else:
        for r in results:
            print(format_report(r))
        if output is not None:
            from pipeline.errors import printable

            print(f"wrote [calibration] to {printable(str(output))}")


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate)
