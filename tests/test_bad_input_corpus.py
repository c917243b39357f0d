"""The generated bad-input corpus (:mod:`corpus`) through ``insgps ingest``.

Every case either

* succeeds: exit 0, a recording whose ``/imu/raw`` / ``/gps/fix`` hold exactly the frames /
  fixes the report counts, and a report that shows the damage (the counters named by the
  case, and for BP3010 byte faults the audit of every decoded frame against the clean
  frames: nothing corrupted, at most one frame lost per fault, every loss counted); or
* fails: exit != 0, one line on stderr naming the damaged file, no output file (nor a
  temporary one) left behind.

In both cases the inputs are byte-identical afterwards. The MCAP side of the corpus
(truncations, flipped bits in chunks, missing summary, huge lengths, out-of-order times) is
``tests/test_doctor.py``'s.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

import corpus
from corpus import SIDECAR, Case
from pipeline.errors import InsgpsError

BP_CASES = corpus.bp3010_cases()
NMEA_CASES = corpus.nmea_cases()
COMPANION_NMEA = b"".join(corpus.nmea_log(60))  # 60 s of clean fixes from T0
_companion_truth = corpus.random_truth(np.random.default_rng(1), 64 * 60, false_sync=False)
COMPANION_BP3010 = corpus.truth_bytes(_companion_truth)  # 60 s of clean frames from T0


def _digest(paths) -> dict[str, str]:
    return {str(p): hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths}


def run_ingest(case: Case, tmp_path: Path, capsys):
    from pipeline.cli.app import main

    files = corpus.write_case(case, tmp_path / "in")
    if case.kind == "bp3010":
        gps = tmp_path / "in" / "gps.nmea"
        gps.write_bytes(COMPANION_NMEA)
        files["gps"] = gps
    else:
        imu = tmp_path / "in" / "imu.bp3010"
        imu.write_bytes(COMPANION_BP3010)
        (tmp_path / "in" / "imu.bp3010.json").write_text(json.dumps(SIDECAR))
        files["imu"] = imu
        files["sidecar"] = tmp_path / "in" / "imu.bp3010.json"
    before = _digest(files.values())
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    out = out_dir / "run.mcap"
    capsys.readouterr()
    rc = main(["ingest", "--imu", str(files["imu"]), "--gps", str(files["gps"]), "-o", str(out), "--json"])
    cap = capsys.readouterr()
    assert _digest(files.values()) == before, "an input was modified"
    return rc, cap, out, files


def check_failure(case: Case, rc: int, cap, out: Path, files: dict) -> None:
    assert rc != 0
    lines = [x for x in cap.err.splitlines() if x.strip()]
    assert len(lines) == 1, cap.err
    line = lines[0]
    assert line.startswith("insgps: error: ")
    damaged = files["imu"] if case.kind == "bp3010" else files["gps"]
    named = [str(damaged), str(files.get("sidecar", damaged))]
    assert any(n in line for n in named), line
    assert "Traceback" not in cap.err
    assert not out.exists()
    assert list(out.parent.iterdir()) == [], "a temporary file was left behind"


def read_topics(out: Path) -> dict[str, int]:
    from pipeline.mcap.reader import read_recording

    rec = read_recording(out)  # CRCs validated
    assert rec.report.complete
    return {t: len(rec.messages(t)) for t in rec.topics}


@pytest.mark.parametrize("case", BP_CASES, ids=[c.name for c in BP_CASES])
def test_bp3010_case(case: Case, tmp_path, capsys):
    from pipeline.formats.bp3010 import parse_bp3010

    rc, cap, out, files = run_ingest(case, tmp_path, capsys)
    if rc != 0:
        check_failure(case, rc, cap, out, files)
        # a failure is right only when there is nothing to salvage
        with pytest.raises(InsgpsError):
            parse_bp3010(case.data, sidecar=case.sidecar)
        return
    rep = json.loads(cap.out)
    r = rep["imu"]
    counts = read_topics(out)
    assert counts["/imu/raw"] == r["frames_ok"] == rep["messages"]["/imu/raw"]
    for k, v in case.expect.items():
        assert r[k] == v, (k, r[k], v)
    for k, v in case.expect_min.items():
        assert r[k] >= v, (k, r[k], v)
    if case.truth is not None:
        d = parse_bp3010(case.data, sidecar=case.sidecar)
        a = corpus.audit_frames(d, case.truth, case.sidecar)
        assert a.corrupted == 0 and a.misplaced == 0, a
        dropped_by_design = case.expect.get("dropped_frames", 0)
        assert a.lost <= case.faults + dropped_by_design, a
        # every frame lost is in the report: a counter gap, before the first, or cut at the end
        assert a.lost == r["dropped_frames"] + r["dropped_before_first"] + a.tail_lost, (a, r)
        if a.tail_lost and len(case.data) % corpus.FRAME:
            assert r["trailing_bytes"] > 0
        damaged = case.data != corpus.truth_bytes(case.truth)
        if damaged and case.name.split("/")[1].split("-")[0] in ("flip", "insert", "delete", "sync", "leading",
                                                               "mid", "noise", "five"):
            assert r["bytes_skipped"] + r["dropped_frames"] + r["duplicates"] > 0, r


def _gga_times(data: bytes) -> np.ndarray:
    from pipeline.formats.nmea import parse_nmea

    return np.asarray(parse_nmea(data).gga["t_ns"], np.int64)


@pytest.mark.parametrize("case", NMEA_CASES, ids=[c.name for c in NMEA_CASES])
def test_nmea_case(case: Case, tmp_path, capsys):
    rc, cap, out, files = run_ingest(case, tmp_path, capsys)
    if rc != 0:
        check_failure(case, rc, cap, out, files)
        return
    rep = json.loads(cap.out)
    g = rep["gps"][0]
    counts = read_topics(out)
    assert counts["/gps/fix"] == rep["messages"]["/gps/fix"]
    assert g["accepted"] + g["rejected"] <= g["sentences_seen"]
    if "rejected" in case.expect_min:
        assert g["rejected"] >= case.expect_min["rejected"], g
    if "fixes" in case.expect:
        assert g["fixes"] == case.expect["fixes"] == counts["/gps/fix"], g
    if "unknown" in case.expect_min:
        assert sum(g["ignored_by_type"].values()) >= case.expect_min["unknown"], g
    if case.name == "nmea/clean":
        assert g["rejected"] == 0 and g["fixes"] == 60 and counts["/gps/fix"] == 60


@pytest.mark.parametrize("name,epochs", [("nmea/midnight-rollover", 60), ("nmea/year-rollover", 40),
                                         ("nmea/week-rollover", 30), ("nmea/gn-talker", 20)])
def test_nmea_rollovers_keep_time_increasing(name, epochs):
    """Across midnight, the year end and a GPS week boundary every GGA is exactly 1 s after
    the previous one (the date comes from RMC; the time of day wraps)."""
    case = next(c for c in NMEA_CASES if c.name == name)
    t = _gga_times(case.data)
    assert len(t) == epochs
    assert np.all(np.diff(t) == 1_000_000_000)


def test_nmea_damaged_sentence_costs_one_fix():
    """One damaged GGA (bad, missing or short checksum, a control byte, truncated): that
    epoch's GGA is rejected, the 59 others are decoded."""
    for name in ("nmea/bad-checksum", "nmea/missing-checksum", "nmea/short-checksum",
                 "nmea/control-char-inside", "nmea/truncated-sentence"):
        case = next(c for c in NMEA_CASES if c.name == name)
        assert len(_gga_times(case.data)) == 59, name


def test_corpus_is_deterministic():
    a = corpus.all_cases(9)
    b = corpus.all_cases(9)
    assert [c.name for c in a] == [c.name for c in b]
    assert all(x.data == y.data for x, y in zip(a, b))
    assert len({c.name for c in a}) == len(a)
