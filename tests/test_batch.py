"""insgps batch: parallel processing with per-file isolation, skip-if-up-to-date, and the
dask engine giving the same outputs as the local pool."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from test_process import write_sim_recording

N_GOOD = 3
DURATION_S = 60.0
VARIANTS = "combined_constrained"


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("fleet")
    for k in range(N_GOOD):
        write_sim_recording(d / f"run{k}.mcap", duration_s=DURATION_S, seed=10 + k, with_foreign=(k == 0))
    good = (d / "run0.mcap").read_bytes()
    (d / "broken.mcap").write_bytes(good[: len(good) * 6 // 10])  # truncated mid-file
    (d / "notes.txt").write_text("not a recording")
    return d


def _main(argv):
    from pipeline.cli.app import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def local_run(folder, tmp_path_factory):
    outdir = tmp_path_factory.mktemp("local-out")
    rc, out, err = _main(["batch", str(folder), "--jobs", "2", "-o", str(outdir), "--variants", VARIANTS, "--json"])
    return rc, json.loads(out), err, outdir


def test_discovery_skips_outputs(folder, tmp_path):
    from pipeline.batch.runner import discover_inputs, output_name

    (tmp_path / "a.mcap").write_bytes(b"x")
    (tmp_path / "a.nav.mcap").write_bytes(b"x")
    assert [p.name for p in discover_inputs(tmp_path)] == ["a.mcap"]
    assert [p.name for p in discover_inputs(str(folder / "run*.mcap"))] == ["run0.mcap", "run1.mcap", "run2.mcap"]
    assert output_name(tmp_path / "a.mcap") == tmp_path / "a.nav.mcap"
    assert output_name("x/a.mcap", "out") == Path("out/a.nav.mcap")


def test_one_corrupt_file_is_reported_others_finish(local_run, folder):
    rc, d, err, outdir = local_run
    assert rc == 1
    by_name = {Path(it["input"]).name: it for it in d["items"]}
    assert set(by_name) == {"run0.mcap", "run1.mcap", "run2.mcap", "broken.mcap"}
    assert by_name["broken.mcap"]["status"] == "failed"
    assert "broken.mcap" in by_name["broken.mcap"]["reason"] and "truncated" in by_name["broken.mcap"]["reason"]
    assert "broken.mcap" in err
    for k in range(N_GOOD):
        it = by_name[f"run{k}.mcap"]
        assert it["status"] == "processed", it
        assert Path(it["output"]) == outdir / f"run{k}.nav.mcap" and Path(it["output"]).is_file()
        assert it["summary"]["variants"]["combined_constrained"]["states"] > DURATION_S * 64
    assert (d["processed"], d["skipped"], d["failed"]) == (N_GOOD, 0, 1)
    assert sorted(p.name for p in outdir.iterdir()) == [f"run{k}.nav.mcap" for k in range(N_GOOD)]


def test_rerun_skips_up_to_date_and_config_change_reprocesses(local_run, folder, tmp_path):
    from pipeline.batch.runner import run_batch

    _rc, _d, _err, outdir = local_run
    before = {p.name: p.stat().st_mtime_ns for p in outdir.iterdir()}
    res = run_batch([folder / "run0.mcap", folder / "run1.mcap"], jobs=1, outdir=outdir, variants=VARIANTS)
    assert [it.status for it in res.items] == ["skipped", "skipped"]
    assert {p.name: p.stat().st_mtime_ns for p in outdir.iterdir()} == before
    cfg = tmp_path / "c.toml"
    cfg.write_text("[filter]\ngps_pos_sigma_m = [3.0, 3.0, 6.0]\n")
    res = run_batch([folder / "run1.mcap"], jobs=1, outdir=tmp_path / "o", variants=VARIANTS, config_path=cfg)
    assert res.items[0].status == "processed"
    res = run_batch([folder / "run1.mcap"], jobs=1, outdir=tmp_path / "o", variants=VARIANTS, config_path=cfg)
    assert res.items[0].status == "skipped"
    res = run_batch([folder / "run1.mcap"], jobs=1, outdir=tmp_path / "o", variants=VARIANTS)
    assert res.items[0].status == "processed"  # default config differs from c.toml


def test_dask_local_cluster_gives_identical_outputs(local_run, folder, tmp_path):
    from pipeline.batch.runner import run_batch

    _rc, _d, _err, local_out = local_run
    res = run_batch(folder, jobs=2, outdir=tmp_path, variants=VARIANTS, engine="dask")
    assert res.engine == "dask" and (res.n_processed, res.n_failed) == (N_GOOD, 1)
    failed = [it for it in res.items if it.status == "failed"]
    assert Path(failed[0].input).name == "broken.mcap" and "truncated" in failed[0].reason
    for k in range(N_GOOD):
        a = (local_out / f"run{k}.nav.mcap").read_bytes()
        b = (tmp_path / f"run{k}.nav.mcap").read_bytes()
        assert a == b, f"run{k}"


def test_bad_arguments_fail_fast(folder, tmp_path):
    from pipeline.batch.runner import run_batch
    from pipeline.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown variant"):
        run_batch(folder, variants="nope")
    with pytest.raises(ConfigError, match="engine"):
        run_batch(folder, engine="spark")
    with pytest.raises(ConfigError, match="no recordings"):
        run_batch(tmp_path / "empty*.mcap")
    rc, _out, err = _main(["batch", str(tmp_path / "none")])
    assert rc != 0 and "no recordings" in err


def test_sequential_and_pool_outputs_identical(local_run, folder, tmp_path):
    from pipeline.batch.runner import run_batch

    _rc, _d, _err, pool_out = local_run
    import pipeline.batch.runner as batch

    old = batch.IN_PROCESS_SINGLE
    batch.IN_PROCESS_SINGLE = True
    try:
        res = run_batch(folder, jobs=1, outdir=tmp_path, variants=VARIANTS)
    finally:
        batch.IN_PROCESS_SINGLE = old
    assert (res.n_processed, res.n_failed) == (N_GOOD, 1)
    assert {it.worker for it in res.items} == {__import__("os").getpid()}  # in this process
    for k in range(N_GOOD):
        assert (pool_out / f"run{k}.nav.mcap").read_bytes() == (tmp_path / f"run{k}.nav.mcap").read_bytes()


def test_pool_workers_forked_from_a_single_threaded_server(local_run):
    """The workers were forked from the fork server, which is one thread (fork is safe:
    neither the warm-up nor the imports left threads behind), not from this process."""
    import os
    from multiprocessing import forkserver

    _rc, d, _err, _out = local_run
    pid = forkserver._forkserver._forkserver_pid
    assert pid is not None and os.path.isdir(f"/proc/{pid}")
    assert len(os.listdir(f"/proc/{pid}/task")) == 1
    workers = {it["worker"] for it in d["items"]}
    assert len(workers) == 2 and os.getpid() not in workers
    assert "INSGPS_BATCH_VARIANTS" not in os.environ  # set for the server only


def test_warm_recording_processes(tmp_path):
    """The fork server's warm-up recording goes through the whole processing (else the
    warm-up would silently do nothing)."""
    from pipeline.batch.preload import warm, write_warm_recording
    from pipeline.processing.process import process_recording

    rec = write_warm_recording(tmp_path / "w.mcap", duration_s=40.0)
    res = process_recording(rec, tmp_path / "w.nav.mcap", variants=VARIANTS)
    assert (res.imu_samples, res.gps_fixes) == (40 * 64, 40)
    assert res.to_dict()["variants"][VARIANTS]["states"] >= 40 * 64
    assert warm(VARIANTS) and warm(None)


def _topic_counts(path) -> dict[str, int]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    return {s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()}


def test_batch_output_is_process_output(local_run, folder, tmp_path):
    # a batch writes what `insgps process` writes for the same variants: the same channels
    # with the same message counts (ins_only, the heading reference, at its reference rate)
    from pipeline.processing.channels import REFERENCE_RATE_HZ
    from pipeline.processing.process import process_recording

    _rc, _d, _err, pool_out = local_run
    res = process_recording(folder / "run1.mcap", tmp_path / "run1.nav.mcap", variants=VARIANTS)
    got, ref = _topic_counts(pool_out / "run1.nav.mcap"), _topic_counts(res.output)
    assert got == ref
    imu = ref["/imu/raw"]
    assert abs(got["/nav/ins_only/state"] - imu * REFERENCE_RATE_HZ / 64.0) <= 2  # decimated


def test_workers_do_not_run_the_parents_main_file_again(folder, tmp_path):
    """A batch started from a script (the ``insgps`` console script is one): multiprocessing
    would run that file again in every worker before the worker's target (the CLI's imports,
    0.06 s per worker); the workers start without it and still process their files."""
    import subprocess
    import sys

    marker = tmp_path / "runs.txt"
    script = tmp_path / "start_batch.py"
    script.write_text(
        "import os, sys\n"
        f"open({str(marker)!r}, 'a').write(f'{{__name__}} {{os.getpid()}}\\n')\n"
        "from pipeline.batch.runner import run_batch\n"
        "if __name__ == '__main__':\n"
        "    res = run_batch(sys.argv[1:3], jobs=2, outdir=sys.argv[3], variants='ins_only')\n"
        "    print(sorted(it.status for it in res.items), len({it.worker for it in res.items}))\n")
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, str(script), str(folder / "run0.mcap"), str(folder / "run1.mcap"),
                          str(tmp_path / "o")], cwd=root, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "['processed', 'processed'] 2"
    runs = marker.read_text().splitlines()
    assert len(runs) == 1 and runs[0].startswith("__main__ "), runs  # the parent only


def test_workers_outputs_leave_the_page_cache_a_process_output_stays(folder, tmp_path):
    # the batch's workers drop their outputs' pages once they are on disk
    # (pipeline.mcap.atomic.drop_written); `insgps process` leaves its output cached for its user
    from pagecache import resident_fraction

    # (a batch of its own: the other tests read local_run's outputs, back into the cache)
    outdir = tmp_path / "out"
    rc, out, err = _main(["batch", str(folder / "run[12].mcap"), "--jobs", "2",
                          "-o", str(outdir), "--variants", VARIANTS, "--json"])
    assert rc == 0, err
    outs = sorted(outdir.glob("run*.nav.mcap"))
    assert len(outs) == 2
    assert all(resident_fraction(o) < 0.1 for o in outs), [resident_fraction(o) for o in outs]
    single = tmp_path / "single.nav.mcap"
    rc1, _, err1 = _main(["process", str(folder / "run1.mcap"), "-o", str(single), "--variants", VARIANTS])
    assert rc1 == 0, err1
    assert resident_fraction(single) > 0.9
    # the same navigation channels either way
    from mcap.reader import make_reader

    def topics(p):
        with open(p, "rb") as f:
            s = make_reader(f).get_summary()
        return sorted((c.topic, s.statistics.channel_message_counts[cid]) for cid, c in s.channels.items())

    assert topics(single) == topics(outdir / "run1.nav.mcap")


def test_rrd_reads_the_output_from_the_cache_then_the_worker_drops_it(folder, tmp_path, monkeypatch):
    # with --rrd, the worker writes the Rerun recording from its output: those pages stay
    # cached until the recording is written, and are dropped after
    from pagecache import resident_fraction

    from pipeline.mcap import atomic
    from pipeline.batch import runner as batch
    from pipeline.view import rerun_view

    seen = {}

    def fake_write_rrd(nav, rrd_path):
        seen["resident"] = resident_fraction(nav)
        Path(rrd_path).write_bytes(b"rrd")

    monkeypatch.setattr(rerun_view, "write_rrd", fake_write_rrd)
    monkeypatch.delenv(atomic.DROP_ENV, raising=False)
    prev = atomic.drop_written(True)
    try:
        out = tmp_path / "run1.nav.mcap"
        item = batch.process_one(str(folder / "run1.mcap"), str(out), variants=VARIANTS, force=True, rrd=True)
        assert atomic._drop_written is True  # the worker's setting is back
    finally:
        atomic.drop_written(prev)
    assert item["status"] == "processed", item["reason"]
    assert seen == {"resident": 1.0}
    assert resident_fraction(out) < 0.1
    assert (tmp_path / "run1.nav.rrd").read_bytes() == b"rrd"
