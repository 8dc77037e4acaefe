"""`panos run --robot ros2` with a go2 model hears a Go2 that speaks the Unitree SDK's own IDL types.

The stand-in Go2 (``tests.runtime.fake_go2``) publishes ``rt/lowstate`` and ``rt/sportmodestate``
with the SDK's ``ChannelPublisher`` and its ``LowState_`` / ``SportModeState_`` (temperatures
``uint8``, ``path_point[10]``), which differ from the project's ``unitree_go`` definitions
(unitree_ros2: ``int8``, no ``path_point``). The camera comes as ``sensor_msgs/CompressedImage`` from
this test, as a ROS 2 camera driver would publish it.
"""

from __future__ import annotations

import io
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("unitree_sdk2py")

from PIL import Image

from panos.runtime.dds import DdsNode, sensor_qos
from panos.runtime.factory import make_model_controller
from panos.runtime.loop import run_robot
from panos.runtime.ros2 import DdsLink, preset_topics


def _camera(node: DdsNode, stop: threading.Event) -> None:
    sink = io.BytesIO()
    Image.fromarray(np.full((48, 64, 3), 90, dtype=np.uint8)).save(sink, "JPEG")
    types = node.types
    writer = node.writer("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", sensor_qos())
    cls = types.get("sensor_msgs/msg/CompressedImage")
    header = types.get("std_msgs/msg/Header")
    stamp = types.get("builtin_interfaces/msg/Time")
    while not stop.is_set():
        now = time.time_ns()
        sample = cls(
            header=header(stamp=stamp(sec=now // 10**9, nanosec=now % 10**9), frame_id="camera"),
            format="jpeg",
            data=sink.getvalue(),
        )
        writer.write(sample)
        stop.wait(0.1)


def test_ros2_run_receives_the_sdk_types(
    run_factory: Callable[[str], Path], domain_id: int, loopback_env: dict[str, str], tmp_path: Path
) -> None:
    fake = subprocess.Popen(
        [sys.executable, "-m", "tests.runtime.fake_go2", str(domain_id), "12", str(tmp_path / "go2.json")],
        env={**loopback_env, "PYTHONPATH": loopback_env["PYTHONPATH"] + ":" + str(Path(__file__).parents[2])},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    stop = threading.Event()
    publisher = DdsNode(domain_id, "lo")
    threading.Thread(target=_camera, args=(publisher, stop), daemon=True).start()
    try:
        controller = make_model_controller(run_factory("go2"), caution=0.0, async_encode=True)
        link = DdsLink(preset_topics(controller), "cmd_vel", domain_id, "lo")
        summary: dict[str, Any] = run_robot(
            link, controller, duration_s=2.0, install_signals=False, startup_timeout_s=15.0
        )
    finally:
        stop.set()
        fake.kill()
        fake.communicate(timeout=30)
        publisher.close()
    assert summary["stop_reason"] == "duration" and summary["steps"] > 20
    assert link.node.received.get("/lowstate", 0) > 50 and link.node.received.get("/sportmodestate", 0) > 25
    # the go2 preset's features came out of the SDK's samples (values the stand-in publishes)
    sensors = controller.sensors
    joints = sensors.streams["joints"]
    named = dict(zip(joints.extractor.names, joints.buffer.newest().tolist(), strict=True))
    assert named["joint_effort/RL_calf_joint"] == pytest.approx(12.0)
    assert named["joint_vel/FL_hip_joint"] == pytest.approx(0.06)
    feet = sensors.streams["feet"]
    fnamed = dict(zip(feet.extractor.names, feet.buffer.newest().tolist(), strict=True))
    assert fnamed["slip"] == pytest.approx(0.05, abs=1e-6)
    assert summary["by_reason"]["nonfinite"] == 0
