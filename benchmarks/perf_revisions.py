"""The command-line figures of two or more git revisions, measured side by side in one run.

For a change that moves code around (a new layout, a runtime patch moved out of the library),
the question is whether the commands a user runs got slower. This script extracts each
revision's tree (``git archive``, nothing of the checkout is touched) into a temporary folder,
and times, in the same interpreter and virtual environment, with the revision's own console
entry point (``[project.scripts] insgps`` of its ``pyproject.toml``):

* ``insgps --help`` (the start-up of the command line);
* ``python -c "import navcore, pipeline"`` (the library's import);
* ``insgps process`` of a simulated one-hour drive (64 Hz BP3010 + 1 Hz NMEA, ingested once
  by the first revision), default variant, the whole command's wall time.

Each revision first runs every case once untimed (numba compiles into the revision's own
cache). Then the cases run in rounds, one child of each revision per round, so a burst of
other load hits them alike; the figure is the median over ``--repeats`` rounds, printed with
min and max and the ratio to the first revision. Medians, not means: the machine is shared.

Run: ``uv run python benchmarks/perf_revisions.py REV [REV ...] [--worktree] [--repeats 7]``
(``--worktree`` adds the working tree as the last revision; ``--json`` prints the figures).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def extract(rev: str, dest: Path) -> Path:
    """The tree of ``rev`` (or the working tree for ``rev == "worktree"``) under ``dest``."""
    dest.mkdir(parents=True)
    if rev == "worktree":
        files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, check=True,
                               capture_output=True).stdout.split(b"\0")
        for f in filter(None, files):
            src = REPO / f.decode()
            if src.is_file():
                (dest / f.decode()).parent.mkdir(parents=True, exist_ok=True)
                (dest / f.decode()).write_bytes(src.read_bytes())
        return dest
    archive = subprocess.run(["git", "archive", "--format=tar", rev], cwd=REPO, check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def entry_point(tree: Path) -> str:
    """Python source that runs the revision's ``insgps`` console entry point."""
    spec = tomllib.loads((tree / "pyproject.toml").read_text())["project"]["scripts"]["insgps"]
    mod, fn = spec.split(":")
    return f"import sys; sys.argv[0] = 'insgps'; from {mod} import {fn}; sys.exit({fn}())"


def run(tree: Path, argv: list[str], timeout: float = 600.0) -> float:
    """Wall time (s) of one child running ``argv`` in ``tree``; raises on a non-zero exit."""
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(tree / ".numba-cache"))
    t0 = time.perf_counter()
    r = subprocess.run(argv, cwd=tree, env=env, capture_output=True, timeout=timeout)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{tree.name}: {' '.join(argv[:3])} ... exited {r.returncode}: "
                         f"{r.stderr.decode(errors='replace').strip().splitlines()[-1:]}")
    return dt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("revs", nargs="*", help="git revisions (the first is the reference)")
    ap.add_argument("--worktree", action="store_true", help="add the working tree as the last revision")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    revs = list(args.revs) + (["worktree"] if args.worktree else [])
    if len(revs) < 2:
        ap.error("give two revisions or more (or one and --worktree)")
    py = sys.executable
    with tempfile.TemporaryDirectory(prefix="insgps-perf-revs-") as tmp:
        tmp = Path(tmp)
        trees = {rev: extract(rev, tmp / f"rev{k}") for k, rev in enumerate(revs)}
        first = trees[revs[0]]
        sim, rec = tmp / "sim", tmp / "drive.mcap"
        cli0 = [py, "-c", entry_point(first)]
        print(f"simulating and ingesting a one-hour drive with {revs[0]} ...", file=sys.stderr)
        run(first, cli0 + ["simulate", str(sim), "--scenario", "long-drive", "--duration", "3600"], timeout=1800)
        run(first, cli0 + ["ingest", "--imu", str(sim / "imu.bp3010"), "--gps", str(sim / "gps.nmea"),
                           "-o", str(rec)], timeout=1800)
        cases = {
            "insgps --help": lambda tree, k: [py, "-c", entry_point(tree), "--help"],
            "import navcore, pipeline": lambda tree, k: [py, "-c", "import navcore, pipeline"],
            "insgps process (1 h)": lambda tree, k: [py, "-c", entry_point(tree), "process", str(rec),
                                                    "-o", str(tmp / f"out-{tree.name}-{k}.mcap")],
        }
        for rev, tree in trees.items():  # warm-up: compile into each revision's cache
            for name, make in cases.items():
                run(tree, make(tree, "warm"))
        times = {name: {rev: [] for rev in revs} for name in cases}
        for k in range(args.repeats):
            print(f"round {k + 1}/{args.repeats}", file=sys.stderr)
            for name, make in cases.items():
                for rev, tree in trees.items():
                    times[name][rev].append(run(tree, make(tree, k)))
                for rev, tree in trees.items():
                    for f in tmp.glob(f"out-{tree.name}-*.mcap"):
                        f.unlink()
    out = {}
    for name, per_rev in times.items():
        ref = statistics.median(per_rev[revs[0]])
        print(f"\n{name}")
        for rev in revs:
            xs = per_rev[rev]
            med = statistics.median(xs)
            out.setdefault(name, {})[rev] = {"median_s": med, "min_s": min(xs), "max_s": max(xs), "ratio": med / ref}
            print(f"  {rev:>24}: median {med:7.3f} s  (min {min(xs):.3f}, max {max(xs):.3f})  x{med / ref:.3f}")
    if args.json:
        print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
