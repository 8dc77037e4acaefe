"""Faults on the robot path, tried as a user would: each one exits non-zero with a line naming the thing.

An unreachable Spot names its address, a malformed ``--cert`` the file, an unknown ``--interface`` the
interfaces that exist, a ``--record`` path in a missing directory the directory (before any live view
starts), a dead Ray ``--address`` the address; a robot link lost mid-run ends the run (no more
commands, the lease returned where the robot still answers) with an error naming the link.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from panos.cli import app


def _err(args: list[str], env: dict[str, str] | None = None) -> str:
    """Run ``panos ARGS`` in-process; assert exit 1 without a traceback or "this is a bug"."""
    result = CliRunner().invoke(app, args, env=env)
    text = result.output + (result.stderr if result.stderr_bytes is not None else "")
    assert result.exit_code == 1, text
    assert "Traceback" not in text and "this is a bug" not in text, text
    return text


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


CREDS = {"BOSDYN_CLIENT_USERNAME": "someone", "BOSDYN_CLIENT_PASSWORD": "something"}


def test_unreachable_spot_names_its_address(run_factory: Callable[[str], Path]) -> None:
    pytest.importorskip("bosdyn.client")
    port = _free_port()  # nothing listens there
    text = _err(
        ["run", str(run_factory("spot_ros1")), "--robot", "spot", "--hostname", "127.0.0.1",
         "--port", str(port), "--no-view"],
        env=CREDS,
    )  # fmt: skip
    assert f"127.0.0.1:{port}" in text and "cannot reach Spot" in text


def test_malformed_or_missing_cert_names_the_file(run_factory: Callable[[str], Path], tmp_path: Path) -> None:
    pytest.importorskip("bosdyn.client")
    bad = tmp_path / "robot.pem"
    bad.write_text("this is not a certificate\n", encoding="utf-8")
    base = ["run", str(run_factory("spot_ros1")), "--robot", "spot", "--hostname", "127.0.0.1", "--no-view"]
    text = _err([*base, "--cert", str(bad)], env=CREDS)
    assert str(bad) in text and "not a PEM certificate" in text
    missing = tmp_path / "nowhere.pem"
    text = _err([*base, "--cert", str(missing)], env=CREDS)
    assert str(missing) in text and "no such file" in text


def test_a_certificate_the_robot_does_not_match_is_named(
    run_factory: Callable[[str], Path], tmp_path: Path
) -> None:
    pytest.importorskip("bosdyn.client")
    pytest.importorskip("cryptography")
    from tests.runtime.fake_spot import PASSWORD, USER, FakeSpot, make_tls

    (tmp_path / "robot").mkdir()
    (tmp_path / "other").mkdir()
    spot = FakeSpot(tmp_path / "robot").start()
    other_ca, _, _ = make_tls(tmp_path / "other")  # a well-formed CA that did not sign the robot's cert
    try:
        text = _err(
            ["run", str(run_factory("spot_ros1")), "--robot", "spot", "--hostname", "127.0.0.1",
             "--port", str(spot.port), "--cert", str(other_ca), "--no-view"],
            env={"BOSDYN_CLIENT_USERNAME": USER, "BOSDYN_CLIENT_PASSWORD": PASSWORD},
        )  # fmt: skip
    finally:
        spot.stop()
    assert f"127.0.0.1:{spot.port}" in text and str(other_ca) in text
    assert spot.record.auth == 0 and not spot.record.commands


@pytest.mark.parametrize(("robot", "preset"), [("go2", "go2"), ("ros2", "sim")])
def test_unknown_interface_lists_the_existing_ones(
    run_factory: Callable[[str], Path], robot: str, preset: str
) -> None:
    pytest.importorskip("cyclonedds")
    if robot == "go2":
        pytest.importorskip("unitree_sdk2py")
    text = _err(["run", str(run_factory(preset)), "--robot", robot, "--interface", "nosuchnic0", "--no-view"])
    assert "--interface nosuchnic0" in text
    existing = [name for _, name in socket.if_nameindex()]
    assert "lo" in existing and all(name in text for name in existing)


def test_record_in_a_missing_directory_is_refused_before_the_live_view(
    run_factory: Callable[[str], Path], tmp_path: Path
) -> None:
    target = tmp_path / "no" / "such" / "dir" / "run.mcap"
    text = _err(
        ["run", str(run_factory("sim")), "--robot", "ros2", "--interface", "lo", "--record", str(target)]
    )
    assert str(target.parent) in text and "does not exist" in text
    assert "live view" not in text and not target.parent.exists()
    log = target.with_suffix(".json")
    text = _err(["run", str(run_factory("sim")), "--robot", "ros2", "--log", str(log)])
    assert "--log" in text and str(target.parent) in text


def test_dead_ray_address_is_refused_naming_it() -> None:
    pytest.importorskip("ray")
    from panos.eval.executors import RayExecutor

    address = f"127.0.0.1:{_free_port()}"
    executor = RayExecutor(1, address)
    with pytest.raises(RuntimeError, match=f"no Ray cluster answers at --address {address}"):
        executor.__enter__()
    import ray

    assert not ray.is_initialized()  # refused before Ray was asked to connect (which waits minutes)


# --- the link lost mid-run -------------------------------------------------------------------------


def _velocity_times(rec: Any) -> list[float]:
    out = []
    for t, req in list(rec.commands):
        if req.command.synchronized_command.mobility_command.HasField("se2_velocity_request"):
            out.append(t)
    return out


@pytest.mark.parametrize("how", ["state service gone", "robot powered off"])
def test_spot_link_lost_ends_the_run(run_factory: Callable[[str], Path], tmp_path: Path, how: str) -> None:
    pytest.importorskip("bosdyn.client")
    pytest.importorskip("cryptography")
    from tests.runtime.fake_spot import PASSWORD, USER, FakeSpot

    from panos.runtime.factory import make_model_controller
    from panos.runtime.loop import LinkLostError, run_robot
    from panos.runtime.spot import SpotLink

    spot = FakeSpot(tmp_path).start()
    rec = spot.record
    controller = make_model_controller(run_factory("spot_ros1"), caution=0.0, async_encode=True)
    link = SpotLink(
        controller, "127.0.0.1", spot.port, spot.ca_path, username=USER, password=PASSWORD, keepalive_s=0.5
    )
    marks: dict[str, float] = {}

    def lose() -> None:
        deadline = time.monotonic() + 30
        while not rec.commands and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(1.0)
        marks["lost"] = time.time()
        if how == "robot powered off":
            spot.stop()
        else:
            rec.fail_state = True

    threading.Thread(target=lose, daemon=True).start()
    try:
        with pytest.raises(LinkLostError) as info:
            run_robot(link, controller, duration_s=60.0, install_signals=False, link_timeout_s=2.0)
        ended = time.time()
    finally:
        spot.stop()
    message = str(info.value)
    assert f"spot link (127.0.0.1:{spot.port}) lost: " in message
    # powered off, whichever the loop sees first: the state gone or every command refused
    assert "no robot state" in message or (how == "robot powered off" and "every command refused" in message)
    assert info.value.summary["stop_reason"] == "link_lost"
    assert ended - marks["lost"] < 15.0  # the run did not go on until its 60 s
    velocity = _velocity_times(rec)
    assert velocity and max(velocity) < ended  # no more commands once the run ended
    if how == "robot powered off":
        assert "lease not returned" in message and rec.returns == 0
    else:
        # the robot still answers: the stop goes out after the last velocity command, the lease back
        assert "stop command sent" in message and "lease returned" in message and rec.returns == 1
        last = rec.commands[-1][1]
        assert last.command.full_body_command.HasField("stop_request")


def test_go2_link_lost_ends_the_run(
    run_factory: Callable[[str], Path], domain_id: int, loopback_env: dict[str, str], tmp_path: Path
) -> None:
    pytest.importorskip("unitree_sdk2py")
    from panos.runtime.factory import make_model_controller
    from panos.runtime.go2 import Go2Link
    from panos.runtime.loop import LinkLostError, run_robot

    log = tmp_path / "fake_go2.json"
    state_until = 3.0  # the fake's states stop then (robot "powered off"); its services stay up
    fake = subprocess.Popen(
        [sys.executable, "-m", "tests.runtime.fake_go2", str(domain_id), "14", str(log), str(state_until)],
        env={**loopback_env, "PYTHONPATH": loopback_env["PYTHONPATH"] + ":" + str(Path(__file__).parents[2])},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        controller = make_model_controller(run_factory("go2"), caution=0.0, async_encode=True)
        link = Go2Link(controller, domain_id, "lo")
        with pytest.raises(LinkLostError) as info:
            run_robot(
                link, controller, duration_s=60.0, install_signals=False, startup_timeout_s=15.0,
                link_timeout_s=2.0,
            )  # fmt: skip
        ended = time.time()
        _, err = fake.communicate(timeout=30)
    finally:
        if fake.poll() is None:
            fake.kill()
    assert fake.returncode == 0, err
    assert f"go2 link (DDS domain {domain_id} on lo) lost: no robot state" in str(info.value)
    got = json.loads(log.read_text())
    moves = [t for t, *_ in got["moves"]]
    assert moves and got["stops"] and got["stops"][-1] >= max(moves)  # StopMove after the last Move
    assert max(moves) < ended


def test_ros2_run_ends_non_zero_when_the_robot_goes_silent(
    run_factory: Callable[[str], Path], domain_id: int, loopback_env: dict[str, str], tmp_path: Path
) -> None:
    pytest.importorskip("cyclonedds")
    from tests.data.bagfactory import write_bag

    from panos.data.bagio import BagSource
    from panos.runtime.dds import DdsNode, DdsTypes, sensor_qos
    from panos.runtime.replay import replay

    bag = tmp_path / "bag"
    write_bag(bag, "sim", 3.0)
    with BagSource(bag) as source:
        node = DdsNode(domain_id, "lo", DdsTypes(source.typestore))
    joints = node.writer("/sim/joint_states", "sensor_msgs/msg/JointState", sensor_qos())
    log_file = tmp_path / "log.json"
    cmd = [
        sys.executable, "-m", "panos.cli", "run", str(run_factory("sim")), "--robot", "ros2",
        "--interface", "lo", "--domain-id", str(domain_id), "--no-view", "--wait", "30",
        "--link-timeout", "2", "--log", str(log_file),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, env=loopback_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not joints.get_matched_subscriptions() and time.monotonic() < deadline:
            time.sleep(0.05)
        replay(bag, node=node, rate=1.0)
        silent = time.monotonic()
        _, err = proc.communicate(timeout=30)  # no --duration: only the lost link ends it
        ended = time.monotonic()
    finally:
        if proc.poll() is None:
            proc.kill()
        node.close()
    assert proc.returncode == 1, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("error: ros2: ros2-dds link (DDS domain") and "lost: no robot state" in last
    assert "Traceback" not in err and "this is a bug" not in err
    assert ended - silent < 15.0
    assert json.loads(log_file.read_text())["stop_reason"] == "link_lost"
