"""Damaged and wrong input: truncated/unindexed ROS 1 bags, corrupt MCAP, missing topics, exit codes."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from panos.cli import app
from panos.data.bagio import BagSource
from panos.data.ingest import ingest
from panos.data.presets import get_preset
from panos.data.store import Dataset

from .bagfactory import (
    corrupt_middle,
    mcap_file,
    ros1_chunk_offsets,
    truncate_ros1_mid_chunk,
    unindex_ros1,
    write_bag,
)

runner = CliRunner()


def _no_traceback(result: object) -> None:
    text = getattr(result, "output", "") + str(getattr(result, "stderr", "") or "")
    assert "Traceback" not in text
    exc = getattr(result, "exception", None)
    assert exc is None or isinstance(exc, SystemExit)


@pytest.fixture
def ros1_bag(tmp_path: Path) -> Path:
    truth = write_bag(tmp_path / "walk.bag", "spot_ros1", 4.0, chunk_bytes=32 * 1024)
    assert len(ros1_chunk_offsets(truth.path)) >= 6
    return truth.path


def test_truncated_ros1_bag_yields_its_complete_chunks(ros1_bag: Path, tmp_path: Path) -> None:
    whole = BagSource(ros1_bag)
    n_whole = sum(1 for _ in whole.messages(list(whole.topics)))
    complete = truncate_ros1_mid_chunk(ros1_bag, chunk=-3)
    src = BagSource(ros1_bag)
    n = sum(1 for _ in src.messages(list(src.topics)))
    assert 0 < n < n_whole
    assert any("walk.bag" in w and f"recovered {complete} complete chunk" in w for w in src.warnings)

    result = runner.invoke(
        app, ["ingest", str(ros1_bag), "--preset", "spot_ros1", "--out", str(tmp_path / "ds")]
    )
    _no_traceback(result)
    assert result.exit_code == 0, result.output
    assert "walk.bag" in result.output and "lost the last" in result.output
    ds = Dataset(tmp_path / "ds")
    # read in part: recorded as incomplete, with what was lost
    assert 0 < len(ds) < 60 and not ds.schema.complete
    record = ds.schema.bags[0]
    assert record.error and "lost the last" in record.error and record.sequences == len(ds)
    assert any("index unusable" in w for w in ds.schema.bags[0].warnings)


def test_unindexed_ros1_bag_reads_like_the_indexed_one(ros1_bag: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy.bag"
    shutil.copy(ros1_bag, copy)
    full = ingest([ros1_bag], get_preset("spot_ros1"), tmp_path / "a")
    chunks = unindex_ros1(copy)
    src = BagSource(copy)
    assert any(f"recovered {chunks} complete chunk" in w for w in src.warnings)
    again = ingest([copy], get_preset("spot_ros1"), tmp_path / "b")
    assert again.sequences == full.sequences == 60
    a, b = Dataset(tmp_path / "a").arrays(), Dataset(tmp_path / "b").arrays()
    assert (a["proprio"] == b["proprio"]).all() and (a["stamp_ns"] == b["stamp_ns"]).all()


def test_corrupt_mcap_reads_until_the_corruption(tmp_path: Path) -> None:
    truth = write_bag(tmp_path / "sim", "sim", 6.0, imus=True)
    corrupt_middle(mcap_file(truth.path))
    report = ingest([truth.path], get_preset("sim"), tmp_path / "ds")
    bag = report.bags[0]
    assert bag.error is None and 0 < bag.sequences < len(truth.camera_stamps_ns)
    assert any("reading stopped" in w and "sim" in w for w in bag.warnings)


def test_truncated_mcap_without_footer_is_scanned(tmp_path: Path) -> None:
    truth = write_bag(tmp_path / "sim", "sim", 6.0, imus=True)
    f = mcap_file(truth.path)
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * 0.6)])
    src = BagSource(truth.path)
    assert any("summary unusable" in w for w in src.warnings)
    report = ingest([truth.path], get_preset("sim"), tmp_path / "ds")
    assert 0 < report.sequences < len(truth.camera_stamps_ns)


def test_missing_topic_names_it_and_lists_the_bag_topics(tmp_path: Path) -> None:
    truth = write_bag(tmp_path / "nofeet.bag", "spot_ros1", 1.0, drop_topics=("/spot/status/feet",))
    result = runner.invoke(
        app, ["ingest", str(truth.path), "--preset", "spot_ros1", "--out", str(tmp_path / "ds")]
    )
    _no_traceback(result)
    assert result.exit_code == 1
    assert "/spot/status/feet" in result.output and "/spot/joint_states" in result.output
    assert "--topics" in result.output


def test_topics_yaml_maps_a_renamed_topic(tmp_path: Path) -> None:
    truth = write_bag(tmp_path / "renamed.bag", "spot_ros1", 1.0)
    yaml_file = tmp_path / "topics.yaml"
    yaml_file.write_text("joints: /spot/joint_states\nfeet: {topic: /spot/status/feet, tolerance_s: 0.2}\n")
    cam = "/camera/color/image_raw"
    result = runner.invoke(
        app,
        ["ingest", str(truth.path), "--preset", "spot_ros1", "--out", str(tmp_path / "ds"),
         "--topics", str(yaml_file), "--camera-topic", cam, "--image-size", "32"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert Dataset(tmp_path / "ds").schema.image_size == 32
    bad = tmp_path / "bad.yaml"
    bad.write_text("wheels: /x\n")
    result = runner.invoke(
        app,
        [
            "ingest",
            str(truth.path),
            "--preset",
            "spot_ros1",
            "--out",
            str(tmp_path / "e"),
            "--topics",
            str(bad),
        ],
    )
    _no_traceback(result)
    assert result.exit_code == 1 and "wheels" in result.output


@pytest.mark.parametrize("content", [b"", b"not a bag at all" * 10, b"#ROSBAG V2.0\n\x01\x02"])
def test_garbage_files_fail_cleanly(tmp_path: Path, content: bytes) -> None:
    bad = tmp_path / "bad.bag"
    bad.write_bytes(content)
    result = runner.invoke(app, ["ingest", str(bad), "--preset", "spot_ros1", "--out", str(tmp_path / "ds")])
    _no_traceback(result)
    assert result.exit_code == 1
    assert "bad.bag" in result.output
    result = runner.invoke(app, ["inspect", str(bad)])
    _no_traceback(result)


def test_one_bad_bag_among_good_ones_exits_zero(tmp_path: Path) -> None:
    good = write_bag(tmp_path / "good.bag", "spot_ros1", 1.0)
    missing = tmp_path / "missing.bag"
    result = runner.invoke(
        app, ["ingest", str(good.path), str(missing), "--preset", "spot_ros1", "--out", str(tmp_path / "ds")]
    )
    _no_traceback(result)
    assert result.exit_code == 0
    assert "missing.bag" in result.output and "15 sequences" in result.output


def test_append_and_refuse_a_different_preset(tmp_path: Path) -> None:
    a = write_bag(tmp_path / "a.bag", "spot_ros1", 1.0)
    b = write_bag(tmp_path / "b.bag", "spot_ros1", 1.0, image_wh=(64, 48))  # other content
    out = tmp_path / "ds"
    ingest([a.path], get_preset("spot_ros1"), out)
    ingest([b.path], get_preset("spot_ros1"), out)
    ds = Dataset(out)
    assert ds.bag_names() == ["a", "b"] and len(ds) == 30
    again = ingest([a.path], get_preset("spot_ros1"), out)  # the same bag twice is skipped, not doubled
    assert again.bags[0].skipped and "already" in again.bags[0].skipped and len(Dataset(out)) == 30
    go2 = write_bag(tmp_path / "g", "go2", 1.0)
    result = runner.invoke(app, ["ingest", str(go2.path), "--preset", "go2", "--out", str(out)])
    _no_traceback(result)
    assert result.exit_code == 1 and "cannot append" in result.output
    assert len(Dataset(out)) == 30
