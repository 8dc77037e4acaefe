"""Collected bags: topics, types, rates and counts (read back with rosbags), and ingest."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from panos.data.msgs import make_typestore
from panos.sim import SIM_EPOCH_NS
from panos.sim.messages import IMU_TOPICS, TOPIC_TYPES

pytestmark = pytest.mark.xdist_group("sim_bag")


def _read(bag: Path) -> dict[str, list[tuple[int, object]]]:
    out: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([bag], default_typestore=make_typestore(ros2=True, spot_flavour="ros1")) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == TOPIC_TYPES
        for conn, ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((ns, reader.deserialize(raw, conn.msgtype)))
    return out


def test_bag_topics_rates_and_counts(sim_bag: tuple[Path, dict]) -> None:
    bag, summary = sim_bag
    assert any(bag.glob("*.mcap"))
    msgs = _read(bag)
    counts = {t: len(v) for t, v in msgs.items()}
    assert counts == summary["counts"]
    assert counts["/sim/joint_states"] == 150 and counts["/sim/odometry"] == 150
    assert counts["/sim/status/feet"] == 150 and counts["/sim/cmd_vel"] == 150
    for topic in IMU_TOPICS.values():
        assert counts[topic] == 600
        stamps = np.array([ns for ns, _ in msgs[topic]])
        assert np.allclose(np.diff(stamps), 5_000_000)  # 200 Hz
    assert counts["/sim/camera/image_raw/compressed"] == 30
    cam = np.array([ns for ns, _ in msgs["/sim/camera/image_raw/compressed"]])
    assert np.allclose(np.diff(cam), 100_000_000)  # 10 Hz
    first_ns, meta_msg = msgs["/sim/metadata"][0]
    all_ns = min(ns for v in msgs.values() for ns, _ in v)
    assert first_ns == all_ns >= SIM_EPOCH_NS
    meta = json.loads(meta_msg.data)  # type: ignore[attr-defined]
    assert meta["robot"] == "go2" and meta["course"] == "test" and meta["payload_kg"] == 2.0
    assert meta["seed"] == 7 and meta["speed_range_mps"] == [0.4, 0.8]
    events = [json.loads(m.data)["event"] for _, m in msgs["/sim/events"]]  # type: ignore[attr-defined]
    assert events[0] == "start"
    # message contents
    _, joints = msgs["/sim/joint_states"][10]
    assert list(joints.name)[:3] == ["FR_hip_joint", "FR_thigh_joint", "FR_calf_joint"]  # type: ignore[attr-defined]
    _, feet = msgs["/sim/status/feet"][100]
    states = feet.states  # type: ignore[attr-defined]
    assert len(states) == 4 and {s.contact for s in states} <= {1, 2}
    assert all(s.terrain.frame_name == "odom" for s in states)
    assert any(s.contact == 1 for s in states)
    _, odom = msgs["/sim/odometry"][-1]
    assert odom.header.frame_id == "odom" and odom.pose.pose.position.x > -1.0  # type: ignore[attr-defined]
    az = [m.linear_acceleration.z for _, m in msgs["/sim/imu/HC"][100:]]  # type: ignore[attr-defined]
    assert 8.5 < float(np.mean(az)) < 11.0  # accelerometers read gravity (proper acceleration)
    _, img = msgs["/sim/camera/image_raw/compressed"][0]
    assert img.format == "jpeg" and bytes(img.data[:2]) == b"\xff\xd8"  # type: ignore[attr-defined]
    custom = (bag / "metadata.yaml").read_text()
    assert "panos_sim_metadata" in custom


def test_ingest_round_trip(sim_bag: tuple[Path, dict], tmp_path: Path) -> None:
    ingest_mod = pytest.importorskip("panos.data.ingest")
    presets = pytest.importorskip("panos.data.presets")
    store = pytest.importorskip("panos.data.store")
    bag, _ = sim_bag
    report = ingest_mod.ingest([bag], presets.PRESETS["sim"], tmp_path / "ds")
    assert all(b.error is None for b in report.bags), [b.error for b in report.bags]
    ds = store.Dataset(tmp_path / "ds")
    assert 20 <= len(ds) <= 30  # one sequence per camera frame (a few dropped at the start)
    arr = ds.arrays()
    assert np.all(np.isfinite(arr["v_applied"])) and np.nanmax(arr["v_applied"]) > 0.2
    assert np.all(arr["payload_kg"] == pytest.approx(2.0))
    assert np.all(np.isfinite(arr["slip"]))
