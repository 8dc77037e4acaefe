"""ROS 2 without ROS, over real DDS on loopback: `panos replay --dds` drives `panos run --robot ros2`.

A test bag of the ``sim`` preset is published sample by sample as ROS 2 DDS messages (``rt/<topic>``,
``pkg::msg::dds_::Name_``); `panos run` (a child process, the one command a user types) subscribes,
regulates and publishes ``geometry_msgs/Twist`` on ``rt/cmd_vel``, which this test receives.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("cyclonedds")

from tests.data.bagfactory import write_bag

from panos.data.bagio import BagSource
from panos.runtime.dds import DdsNode, DdsTypes, command_qos, dds_typename, sensor_qos
from panos.runtime.replay import replay
from panos.runtime.safety import SafetyLimits

LIM = SafetyLimits()
EPS = 1e-6


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    bag = tmp_path_factory.mktemp("bags") / "sim-bag"
    write_bag(bag, "sim", 5.0)
    return bag


def _drive(
    run_dir: Path,
    bag: Path,
    domain: int,
    env: dict[str, str],
    tmp: Path,
    *,
    rate: float = 1.0,
    drop: float = 0.0,
    after_s: float = 1.5,
    terminate: bool = False,
) -> dict[str, Any]:
    """Start `panos run`, replay the bag once it subscribed, collect cmd_vel; return what was seen."""
    with BagSource(bag) as source:
        types = DdsTypes(source.typestore)
    node = DdsNode(domain, "lo", types)
    twists: list[tuple[float, float]] = []
    node.subscribe(
        "/cmd_vel",
        "geometry_msgs/msg/Twist",
        command_qos(),
        callback=lambda item: twists.append((time.monotonic(), float(item[1].linear.x))),
    )
    joints = node.writer("/sim/joint_states", "sensor_msgs/msg/JointState", sensor_qos())
    record = tmp / "run.mcap"
    duration = 5.0 / rate + after_s
    cmd = [
        sys.executable, "-m", "panos.cli", "run", str(run_dir), "--robot", "ros2", "--interface", "lo",
        "--domain-id", str(domain), "--no-view", "--record", str(record), "--wait", "30", "--caution", "0",
    ]  # fmt: skip
    if not terminate:
        cmd += ["--duration", str(duration)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not joints.get_matched_subscriptions() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert joints.get_matched_subscriptions(), "panos run never subscribed"
        result = replay(bag, node=node, rate=rate, drop=drop, seed=domain)
        replay_end = time.monotonic()
        if terminate:
            time.sleep(after_s)
            proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    time.sleep(0.2)
    node.close()
    return {
        "rc": proc.returncode,
        "stdout": out,
        "stderr": err,
        "twists": list(twists),
        "replay_end": replay_end,
        "replay": result,
        "record": record,
    }


def _assert_safe(twists: list[tuple[float, float]]) -> None:
    """Every command inside the clamp and the slew limits (fallback entries may drop at once)."""
    xs = np.array([x for _, x in twists[:-1]])  # the last one is the stop command
    assert len(xs) > 20
    assert xs.min() >= LIM.v_min_mps - EPS and xs.max() <= LIM.v_max_mps + EPS
    d = np.diff(xs)
    assert d.max() <= LIM.accel_step_mps + EPS
    falls = d < -(LIM.decel_step_mps + EPS)
    assert np.all(xs[1:][falls] <= LIM.fallback_mps + EPS)


def test_type_names_follow_ros2_conventions() -> None:
    types = DdsTypes()
    assert dds_typename("geometry_msgs/msg/Twist") == "geometry_msgs::msg::dds_::Twist_"
    for name in ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/JointState", "nav_msgs/msg/Odometry"):
        cls = types.get(name)
        assert cls.__idl_typename__ == dds_typename(name)  # type: ignore[attr-defined]
    header = types.get("std_msgs/msg/Header")
    assert header.__idl_typename__ == "std_msgs::msg::dds_::Header_"  # type: ignore[attr-defined]
    assert list(header.__annotations__) == ["stamp", "frame_id"]


def test_replay_drives_panos_run(
    run_factory: Callable[[str], Path],
    sim_bag: Path,
    domain_id: int,
    loopback_env: dict[str, str],
    tmp_path: Path,
) -> None:
    got = _drive(run_factory("sim"), sim_bag, domain_id, loopback_env, tmp_path)
    assert got["rc"] == 0, got["stderr"]
    assert "stop command sent" in got["stderr"]
    twists = got["twists"]
    assert twists[-1][1] == 0.0  # the stop command
    _assert_safe(twists)
    t = np.array([s for s, _ in twists[:-1]])
    x = np.array([v for _, v in twists[:-1]])
    end = got["replay_end"]
    during = (t > t[0] + 0.5) & (t < end - 0.2)
    rate = (during.sum() - 1) / (t[during][-1] - t[during][0])
    assert 45.0 <= rate <= 55.0
    assert x[during].max() > 0.5  # the model's ~0.8 m/s came through
    # Proprio goes stale 50 ms (the joints' tolerance) after the last sample; fallback on that step.
    late = t > end + 0.05 + LIM.control_period_s + 0.03
    assert late.sum() > 10 and np.all(x[late] <= LIM.fallback_mps + EPS)
    # The flight recorder has every decision.
    from mcap.reader import make_reader

    with got["record"].open("rb") as f:
        topics = [ch.topic for _, ch, _ in make_reader(f).iter_messages()]
    assert topics.count("/panos/decision") >= len(x) - 5 and "/panos/camera" in topics


@pytest.mark.parametrize(("rate", "drop"), [(2.0, 0.0), (1.0, 0.2)])
def test_fast_or_lossy_replay_never_leaves_the_limits(
    run_factory: Callable[[str], Path],
    sim_bag: Path,
    domain_id: int,
    loopback_env: dict[str, str],
    tmp_path: Path,
    rate: float,
    drop: float,
) -> None:
    got = _drive(
        run_factory("sim"), sim_bag, domain_id, loopback_env, tmp_path, rate=rate, drop=drop, terminate=True
    )
    assert got["rc"] == 0, got["stderr"]  # SIGTERM: stop sent, exit 0
    assert "stop command sent (SIGTERM)" in got["stderr"]
    if drop:
        dropped = sum(got["replay"]["dropped"].values())
        total = dropped + sum(got["replay"]["published"].values())
        assert 0.12 < dropped / total < 0.28
    assert got["twists"][-1][1] == 0.0
    _assert_safe(got["twists"])


def test_run_refuses_when_the_topics_do_not_match(
    run_factory: Callable[[str], Path], domain_id: int, loopback_env: dict[str, str]
) -> None:
    node = DdsNode(domain_id, "lo")
    seen: list[float] = []
    node.subscribe("/cmd_vel", "geometry_msgs/msg/Twist", command_qos(), callback=lambda i: seen.append(1.0))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "panos.cli",
            "run",
            str(run_factory("sim")),
            "--robot",
            "ros2",
            "--interface",
            "lo",
            "--domain-id",
            str(domain_id),
            "--no-view",
            "--wait",
            "1",
        ],
        env=loopback_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert "/sim/joint_states" in proc.stderr and "/sim/camera/image_raw/compressed" in proc.stderr
    assert not seen  # refused before the first command
