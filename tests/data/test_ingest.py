"""Ingest of every preset and bag format: counts, alignment, feature values, labels."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from panos.data.ingest import ingest
from panos.data.online import DEFAULT_WINDOW_S, MAX_WINDOW_S, MIN_WINDOW_S
from panos.data.presets import get_preset, with_overrides
from panos.data.store import Dataset

from .bagfactory import (
    EXPECTED_SLIP,
    T0_NS,
    BagTruth,
    frame_colour,
    joint_effort,
    speed,
    write_bag,
)
from .conftest import CASES, bag_path


def _ingest(truth: BagTruth, out: Path, **kw: object) -> Dataset:
    report = ingest([truth.path], get_preset(truth.preset), out, **kw)  # type: ignore[arg-type]
    assert report.anything_read, report.bags[0].error
    return Dataset(out)


@pytest.mark.parametrize(("preset", "fmt"), CASES)
def test_every_frame_aligned_to_the_latest_samples(
    bags: dict[tuple[str, str], BagTruth], tmp_path: Path, preset: str, fmt: str
) -> None:
    truth = bags[(preset, fmt)]
    ds = _ingest(truth, tmp_path / "ds")
    a = ds.arrays()
    names = ds.proprio_features
    fallen = 10 if preset == "sim" else 0  # fall at 2 s, reset after the end: 2.0 … 2.9 s dropped
    assert len(ds) == len(truth.camera_stamps_ns) - fallen
    assert ds.schema.complete
    assert ds.schema.bags[0].dropped == ({"fallen": 10} if preset == "sim" else {})
    stamps = a["stamp_ns"]
    assert list(stamps) == truth.camera_stamps_ns[: len(stamps)]

    # joint 0 position is the stamp (s) of the sample: the proprio vector is the mean of the
    # samples over the frame interval before the frame (never a later sample)
    j0 = names.index(next(n for n in names if n.startswith("joint_pos/")))
    joints = np.asarray(truth.joint_stamps_ns)
    frames = truth.camera_stamps_ns
    expected = []
    for s in stamps:
        k = frames.index(int(s))
        w = frames[k] - frames[k - 1] if k > 0 else int(DEFAULT_WINDOW_S * 1e9)
        w = min(max(w, int(MIN_WINDOW_S * 1e9)), int(MAX_WINDOW_S * 1e9))
        inside = joints[(joints > s - w) & (joints <= s)]
        used = inside if len(inside) else joints[joints <= s][-1:]
        expected.append(float(np.mean((used - T0_NS) / 1e9)))
    np.testing.assert_allclose(a["proprio"][:, j0], expected, atol=1e-5)
    assert np.all(np.asarray(expected) <= (stamps - T0_NS) / 1e9 + 1e-9)  # never a later sample

    # v_applied from the latest odometry at or before the frame (odometry ticks at 50 or 100 Hz)
    odom_hz = 100.0 if preset == "go2" else 50.0
    t_odom = np.floor((stamps - T0_NS) / 1e9 * odom_hz + 1e-6) / odom_hz
    np.testing.assert_allclose(a["v_applied"], [speed(t) for t in t_odom], atol=2e-3)
    np.testing.assert_allclose(a["v_command"], 1.0)

    # raw slip = mean over the three feet in contact (the swing foot's large slip is ignored);
    # spot_ros2 estimates it from foot motion with a one-sample lag on odometry
    slip = a["slip"][np.isfinite(a["slip"])]
    assert len(slip) >= len(a["slip"]) - 1
    np.testing.assert_allclose(slip, EXPECTED_SLIP, atol=2.5e-3)
    assert "slip" in names and np.allclose(a["proprio"][:, names.index("slip")], a["slip"], equal_nan=True)

    # effort std over the 0.5 s before the frame: one full period of a 2 Hz sine per joint
    steady = (stamps - T0_NS) / 1e9 >= 0.55
    amp = [np.std([joint_effort(k, t) for t in np.arange(0, 0.5, 0.01)]) for k in range(12)]
    np.testing.assert_allclose(a["effort_std"][steady], np.mean(amp), rtol=0.05)

    # the label is not an input: no odometry or command in the proprio vector
    assert not any(n.startswith(("odom/", "cmd/")) for n in names)
    assert len(ds.schema.proprio_units) == len(names)


def test_sim_labels_payload_and_time_to_fall(bags: dict[tuple[str, str], BagTruth], tmp_path: Path) -> None:
    truth = bags[("sim", "mcap")]
    a = _ingest(truth, tmp_path / "ds").arrays()
    np.testing.assert_allclose(a["payload_kg"], 4.0)
    t = (a["stamp_ns"] - T0_NS) / 1e9
    np.testing.assert_allclose(a["time_to_fall_s"], 2.0 - t, atol=1e-6)
    assert t.max() < 2.0  # frames while fallen were dropped


def test_payload_flag_overrides_and_bags_without_events_have_nan_time_to_fall(
    bags: dict[tuple[str, str], BagTruth], tmp_path: Path
) -> None:
    sim = _ingest(bags[("sim", "mcap")], tmp_path / "a", payload_kg=6.8).arrays()
    np.testing.assert_allclose(sim["payload_kg"], 6.8, rtol=1e-6)
    spot = _ingest(bags[("spot_ros1", "ros1")], tmp_path / "b").arrays()
    assert np.isnan(spot["payload_kg"]).all() and np.isnan(spot["time_to_fall_s"]).all()


def test_stored_images_are_resized_frames(bags: dict[tuple[str, str], BagTruth], tmp_path: Path) -> None:
    ds = _ingest(bags[("go2", "mcap")], tmp_path / "ds")  # bgr8 raw frames
    rows, images = next(ds.iter_images(batch_size=4))
    for row, data in zip(rows, images, strict=True):
        img = ds.decode_image(data)
        assert img.shape == (224, 224, 3)
        np.testing.assert_allclose(img.reshape(-1, 3).mean(0), frame_colour(int(row)), atol=3)


@pytest.mark.parametrize("encoding", ["mono8", "rgba8"])
def test_other_raw_encodings_and_compressed_camera_fallback(tmp_path: Path, encoding: str) -> None:
    truth = write_bag(tmp_path / "b.bag", "spot_ros1", 1.0, encoding=encoding)
    report = ingest([truth.path], with_overrides(get_preset("spot_ros1"), image_size=64), tmp_path / "ds")
    assert report.sequences == len(truth.camera_stamps_ns)
    img = Dataset(tmp_path / "ds").decode_image(next(Dataset(tmp_path / "ds").iter_images(1))[1][0])
    assert img.shape == (64, 64, 3)
    if encoding == "mono8":  # grey: every channel equal to the red one written
        np.testing.assert_allclose(img.mean((0, 1)), frame_colour(0)[0], atol=3)
    # X/compressed is found when the preset names X and only the compressed topic is in the bag
    comp = write_bag(tmp_path / "c.bag", "spot_ros1", 1.0, compressed=True)
    rep = ingest([comp.path], get_preset("spot_ros1"), tmp_path / "ds2")
    assert rep.sequences == len(comp.camera_stamps_ns)
    assert Dataset(tmp_path / "ds2").schema.bags[0].topics["camera"] == "/camera/color/image_raw/compressed"


def test_go2_world_frame_velocity_is_rotated_into_the_body(tmp_path: Path) -> None:
    truth = write_bag(tmp_path / "g", "go2", 1.0, go2_yaw=0.8)
    a = _ingest(truth, tmp_path / "ds").arrays()
    t = np.floor((a["stamp_ns"] - T0_NS) / 1e7 + 1e-6) / 100
    np.testing.assert_allclose(a["v_applied"], [speed(x) for x in t], atol=2e-3)
    np.testing.assert_allclose(a["slip"], EXPECTED_SLIP, atol=1e-3)


def test_gap_starts_a_new_segment_and_stale_streams_are_dropped_and_counted(tmp_path: Path) -> None:
    truth = write_bag(tmp_path / "g.bag", "spot_ros1", 3.0, camera_gap_s=(1.0, 1.8), odom_hz=4.0)
    report = ingest([truth.path], get_preset("spot_ros1"), tmp_path / "ds")
    a = Dataset(tmp_path / "ds").arrays()
    t = np.array([(s - T0_NS) / 1e9 for s in truth.camera_stamps_ns])
    stale = (t - np.floor(t * 4 + 1e-9) / 4) > 0.1 + 1e-9  # odometry every 0.25 s, tolerance 0.1 s
    assert report.bags[0].dropped == {"stale:odometry": int(stale.sum())}
    assert len(a["stamp_ns"]) == int((~stale).sum())
    kept_t = (a["stamp_ns"] - T0_NS) / 1e9
    assert set(np.unique(a["segment"][kept_t < 1.0])) == {0}
    assert set(np.unique(a["segment"][kept_t > 1.8])) == {1}
    assert any("gap" in w for w in report.bags[0].warnings)


def test_missing_optional_command_gives_nan(tmp_path: Path) -> None:
    truth = write_bag(tmp_path / "n.bag", "spot_ros1", 1.0, command=False)
    report = ingest([truth.path], get_preset("spot_ros1"), tmp_path / "ds")
    assert np.isnan(Dataset(tmp_path / "ds").arrays()["v_command"]).all()
    assert any("command" in w for w in report.bags[0].warnings)


def test_memory_bounded_shards(tmp_path: Path) -> None:
    truth = write_bag(bag_path(tmp_path, "sim", "mcap"), "sim", 3.0)
    report = ingest([truth.path], get_preset("sim"), tmp_path / "ds", shard_rows=7)
    ds = Dataset(tmp_path / "ds")
    assert [s.rows for s in ds.schema.shards] == [7, 7, 7, 7, 2]
    assert report.sequences == 30 and len(ds) == 30
    assert math.isinf(ds.arrays()["time_to_fall_s"][0])  # events recorded, no fall: +inf
