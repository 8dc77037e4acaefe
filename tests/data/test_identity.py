"""Bags are identified by content: damaged bags are recorded incomplete and replaced; copies skipped."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from panos.cli import app
from panos.data.bagfiles import bag_fingerprint
from panos.data.ingest import ingest
from panos.data.ingest_report import IngestError
from panos.data.presets import get_preset
from panos.data.store import Dataset

from .bagfactory import ros1_chunk_offsets, write_bag

runner = CliRunner()


def _zero_middle(src: Path, dst: Path, nbytes: int = 4096) -> None:
    data = bytearray(src.read_bytes())
    mid = len(data) // 2
    data[mid : mid + nbytes] = b"\0" * nbytes
    dst.write_bytes(bytes(data))


@pytest.fixture
def good(tmp_path: Path) -> Path:
    truth = (
        write_bag(tmp_path / "good" / "walk.bag", "spot_ros1", 4.0, chunk_bytes=32 * 1024)
        if ((tmp_path / "good").mkdir() or True)
        else None
    )
    assert truth is not None and len(ros1_chunk_offsets(truth.path)) >= 6
    return truth.path


def test_damaged_bag_is_incomplete_then_replaced_by_its_repaired_copy(good: Path, tmp_path: Path) -> None:
    damaged_dir = tmp_path / "damaged"
    damaged_dir.mkdir()
    damaged = damaged_dir / "walk.bag"
    _zero_middle(good, damaged)
    out = tmp_path / "ds"
    first = ingest([damaged], get_preset("spot_ros1"), out)
    bag = first.bags[0]
    assert bag.error is None and not bag.complete
    record = Dataset(out).schema.bags[0]
    assert not record.complete and record.error and 0 < record.sequences < 60
    # what was lost: frames the index listed but were not read, or (index unusable) the bytes lost
    assert (record.frames_lost or 0) > 0 or "lost the last" in (record.error or "")
    assert record.frames_read < 60
    again = ingest([good], get_preset("spot_ros1"), out)  # same name, repaired
    assert again.bags[0].complete and again.bags[0].replaced == "walk"
    ds = Dataset(out)
    assert ds.bag_names() == ["walk"] and len(ds) == 60 and ds.schema.complete
    assert len(set(ds.arrays(["stamp_ns"])["stamp_ns"])) == 60  # the old rows are gone, none doubled


def test_identical_bag_under_another_name_is_skipped(good: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy_of_walk.bag"
    shutil.copy(good, copy)
    assert bag_fingerprint(copy) == bag_fingerprint(good)
    out = tmp_path / "ds"
    result = runner.invoke(app, ["ingest", str(good), str(copy), "--preset", "spot_ros1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "identical to" in result.output and "skipped" in result.output
    assert len(Dataset(out)) == 60 and Dataset(out).bag_names() == ["walk"]
    later = runner.invoke(app, ["ingest", str(copy), "--preset", "spot_ros1", "--out", str(out)])
    assert later.exit_code == 0 and "identical to bag 'walk'" in later.output
    assert len(Dataset(out)) == 60


def test_another_bag_with_the_same_name_is_kept_under_a_unique_name(good: Path, tmp_path: Path) -> None:
    other_dir = tmp_path / "other"
    other_dir.mkdir()
    other = write_bag(other_dir / "walk.bag", "spot_ros1", 1.0).path
    out = tmp_path / "ds"
    ingest([good, other], get_preset("spot_ros1"), out)
    assert Dataset(out).bag_names() == ["walk", "walk-2"]


def test_renamed_ros2_directory_has_the_same_fingerprint(tmp_path: Path) -> None:
    a = write_bag(tmp_path / "run_a", "sim", 1.0).path
    b = tmp_path / "run_b"
    shutil.copytree(a, b)
    assert bag_fingerprint(a) == bag_fingerprint(b)
    c = write_bag(tmp_path / "run_c", "sim", 1.2).path
    assert bag_fingerprint(c) != bag_fingerprint(a)


@pytest.mark.parametrize("payload", ["nan", "inf", "-5"])
def test_bad_payload_is_refused_before_anything_is_written(good: Path, tmp_path: Path, payload: str) -> None:
    out = tmp_path / "ds"
    result = runner.invoke(
        app, ["ingest", str(good), "--preset", "spot_ros1", "--out", str(out), "--payload-kg", payload]
    )
    assert result.exit_code == 2 and "--payload-kg" in result.output and "Traceback" not in result.output
    assert not out.exists()
    with pytest.raises(IngestError, match="finite"):
        ingest([good], get_preset("spot_ros1"), out, payload_kg=float(payload))


def test_failed_ingest_leaves_no_dataset_with_the_wrong_preset(good: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    wrong = runner.invoke(app, ["ingest", str(good), "--preset", "go2", "--out", str(out)])
    assert wrong.exit_code == 1 and "not in the bag" in wrong.output
    assert not out.exists()
    right = runner.invoke(app, ["ingest", str(good), "--preset", "spot_ros1", "--out", str(out)])
    assert right.exit_code == 0, right.output
    assert len(Dataset(out)) == 60


def test_empty_directory_and_non_dataset_say_what_was_expected(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(app, ["ingest", str(empty), "--preset", "sim", "--out", str(tmp_path / "ds")])
    assert result.exit_code == 1 and "not a bag" in result.output and "metadata.yaml" in result.output
    assert "Traceback" not in result.output
    shown = runner.invoke(app, ["inspect", str(empty)])
    assert shown.exit_code == 1 and "neither a PANOS dataset" in shown.output
    assert "schema.json" in shown.output


def test_inspect_prints_drop_reasons_verbatim(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "x.bag", "spot_ros1", 2.0, feet_hz=1.0).path
    out = tmp_path / "ds"
    ingest([bag], get_preset("spot_ros1"), out)
    result = runner.invoke(app, ["inspect", str(out)])
    assert result.exit_code == 0, result.output
    assert "\U0001f463" not in result.output  # the :feet: emoji
    dropped = Dataset(out).schema.dropped
    assert any(k.endswith(":feet") for k in dropped), dropped
    assert any(f"{k}: {v}" in result.output for k, v in dropped.items())
