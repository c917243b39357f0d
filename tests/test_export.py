"""insgps export: one zstd Parquet per topic with exactly the columns of read_frames."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest

from test_process import FOREIGN_TOPIC, write_sim_recording


@pytest.fixture(scope="module")
def processed(tmp_path_factory) -> Path:
    from pipeline.processing.process import process_recording

    d = tmp_path_factory.mktemp("exp")
    rec = write_sim_recording(d / "trip.mcap", duration_s=60.0, seed=3)
    return Path(process_recording(rec, d / "trip.nav.mcap", variants="ins_only").output)


def test_topic_file_names():
    from pipeline.tables.export import recording_stem, topic_file_stem

    assert topic_file_stem("/nav/combined/state") == "nav__combined__state"
    assert topic_file_stem("/imu/raw") == "imu__raw"
    assert topic_file_stem("/weird topic/x:y") == "weird_topic__x_y"
    assert recording_stem("a/run7.nav.mcap") == "run7" and recording_stem("run7.mcap") == "run7"


def test_flat_export_equals_read_frames(processed, tmp_path):
    import pyarrow.parquet as pq

    from pipeline.tables.export import export_parquet
    from pipeline.tables.frames import read_frames

    frames = read_frames(processed)
    res = export_parquet(processed, tmp_path / "pq")
    assert set(res.files) == set(frames) and "/nav/ins_only/state" in frames and FOREIGN_TOPIC in frames
    for topic, df in frames.items():
        f = Path(res.files[topic])
        assert f.parent == tmp_path / "pq"
        back = pl.read_parquet(f)
        assert back.schema == df.schema, topic
        assert back.equals(df), topic
        assert res.rows[topic] == df.height
        if df.height:  # an empty channel has no row group, only the schema
            assert pq.ParquetFile(f).metadata.row_group(0).column(0).compression == "ZSTD"
    assert (tmp_path / "pq" / "nav__ins_only__state.parquet").is_file()
    man = json.loads((tmp_path / "pq" / "manifest.json").read_text())
    assert man["topics"]["/nav/ins_only/state"] == {"file": "nav__ins_only__state.parquet",
                                                     "rows": frames["/nav/ins_only/state"].height}
    assert not list((tmp_path / "pq").glob("*.tmp"))


def test_hive_layout_scans_as_a_fleet(processed, tmp_path):
    from pipeline.tables.export import export_parquet
    from pipeline.tables.frames import read_frame

    other = tmp_path / "other.nav.mcap"
    other.write_bytes(processed.read_bytes())
    out = tmp_path / "fleet"
    export_parquet(processed, out, hive=True, topics=["/nav/ins_only/state"])
    export_parquet(other, out, hive=True, topics=["/nav/ins_only/state"])
    lf = pl.scan_parquet(str(out / "nav__ins_only__state" / "**" / "*.parquet"), hive_partitioning=True)
    df = lf.collect()
    ref = read_frame(processed, "/nav/ins_only/state")
    assert sorted(df["run"].unique().to_list()) == ["other", "trip"]
    assert df.height == 2 * ref.height
    assert df.filter(pl.col("run") == "trip").drop("run").equals(ref)


def test_cli_export_and_missing_topic(processed, tmp_path):
    import contextlib
    import io

    from pipeline.cli.app import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["export", str(processed), "--parquet", str(tmp_path / "o"), "--topic", "/imu/raw", "--json"])
    assert rc == 0
    d = json.loads(buf.getvalue())
    assert list(d["files"]) == ["/imu/raw"] and Path(d["files"]["/imu/raw"]).is_file()
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = main(["export", str(processed), "--parquet", str(tmp_path / "o2"), "--topic", "/nope"])
    assert rc != 0 and "/nope" in err.getvalue()
