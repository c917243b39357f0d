"""``insgps demo``: the whole chain on the paper's drive, in one command.

1. simulate the paper-drive scenario (12 min, 5 km, GPS outage 650-750 s) and write the raw
   captures a logger would produce (:mod:`pipeline.sim.simulate`): ``capture/imu.bp3010``
   (+ sidecar), ``capture/gps.nmea``, ``capture/truth.parquet``, ``capture/scenario.json``;
2. ingest them into ``<name>.mcap`` (:mod:`pipeline.formats.ingest`);
3. process it with every variant into ``<name>.nav.mcap``, with the truth added as
   ``/truth/state`` (:mod:`pipeline.processing.truth`) so the viewer shows it;
4. evaluate every variant against the truth (:mod:`pipeline.processing.evaluate`) into
   ``evaluation.json``;
5. write the Rerun recording ``<name>.rrd`` (:func:`pipeline.view.rerun_view.write_rrd`).

:func:`run_demo` returns a :class:`DemoResult` (files written, evaluation, timings); the
command prints the per-variant comparison table and the files.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

from pipeline.errors import ConfigError


@dataclass
class DemoResult:
    """files : role -> path; evaluation : the JSON form of :mod:`pipeline.processing.evaluate`;
    table : the printable comparison; timing : seconds per step; process : the run summary."""

    outdir: str
    scenario: str
    files: dict[str, str] = field(default_factory=dict)
    evaluation: dict = field(default_factory=dict)
    table: str = ""
    timing: dict[str, float] = field(default_factory=dict)
    process: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


def _ingest(capture_dir: Path, files: dict[str, Path], out: Path) -> None:
    from pipeline.formats.ingest import ingest_captures

    ingest_captures(imu=files["imu"], gps=files["nmea"], output=out)


def run_demo(
    outdir: str | Path = "demo-out",
    *,
    scenario: str = "paper-drive",
    duration_s: float | None = None,
    seed: int = 0,
    variants: str = "all",
    rrd: bool = True,
    progress: Callable[[str], None] | None = None,
) -> DemoResult:
    """Simulate, ingest, process, evaluate and view (see the module docstring).

    Parameters
    ----------
    outdir : output directory (created).
    scenario, duration_s, seed : the simulation (:func:`pipeline.sim.simulate.simulate_capture`);
        ``duration_s`` does not apply to ``paper-drive``.
    variants : variants to run (default all).
    rrd : write the Rerun recording.
    progress : called with the name of each step as it starts.

    Returns
    -------
    DemoResult
    """
    from pipeline.processing.evaluate import evaluate_recording, format_table
    from pipeline.processing.process import process_recording
    from pipeline.sim.simulate import simulate_capture, write_captures
    from pipeline.processing.truth import TRUTH_PREFIX, truth_writer

    say = progress or (lambda _s: None)
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise ConfigError("demo output exists and is not a directory", path=outdir)
    name = scenario
    res = DemoResult(str(outdir), scenario)
    t = time.perf_counter()

    def lap(step: str) -> None:
        nonlocal t
        now = time.perf_counter()
        res.timing[step] = now - t
        t = now

    say("simulate")
    sim = simulate_capture(scenario, duration_s=duration_s, seed=seed)
    captures = write_captures(sim, outdir / "capture")
    for role, p in captures.items():
        res.files[f"capture.{role}"] = str(p)
    lap("simulate_s")

    say("ingest")
    raw = outdir / f"{name}.mcap"
    _ingest(outdir / "capture", captures, raw)
    res.files["recording"] = str(raw)
    lap("ingest_s")

    say("process")
    processed = outdir / f"{name}.nav.mcap"
    pr = process_recording(raw, processed, variants=variants, extra=truth_writer(captures["truth"]),
                           replace_prefixes=("/nav/", TRUTH_PREFIX))
    res.process = pr.to_dict()
    res.files["processed"] = str(processed)
    lap("process_s")

    say("evaluate")
    ev = evaluate_recording(processed, captures["truth"])
    res.evaluation = ev
    res.table = format_table(ev)
    ev_path = outdir / "evaluation.json"
    from pipeline.mcap.atomic import atomic_output

    with atomic_output(ev_path, "w") as f:
        json.dump(ev, f, indent=2, default=str)
    res.files["evaluation"] = str(ev_path)
    lap("evaluate_s")

    if rrd:
        try:
            from pipeline.view.rerun_view import write_rrd
        except ModuleNotFoundError as e:
            if e.name != "pipeline.view.rerun_view":
                raise
            res.notes.append("pipeline.view.rerun_view is not available: no .rrd written")
        else:
            say("view")
            rrd_path = outdir / f"{name}.rrd"
            write_rrd(processed, rrd_path)
            res.files["rerun"] = str(rrd_path)
            lap("view_s")
    res.timing["total_s"] = sum(res.timing.values())
    return res
