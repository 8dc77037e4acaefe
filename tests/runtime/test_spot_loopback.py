"""Spot through the real bosdyn-client 5.2.0 against a fake Spot (gRPC over TLS on 127.0.0.1)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("bosdyn.client")
pytest.importorskip("cryptography")

from tests.runtime.fake_spot import PASSWORD, USER, FakeSpot, robot_state

from panos.data.msgs import make_typestore
from panos.data.online import OnlineSensors
from panos.runtime.factory import make_model_controller
from panos.runtime.loop import run_robot
from panos.runtime.safety import SafetyLimits
from panos.runtime.spot import SpotLink, joint_name, state_to_messages

LIM = SafetyLimits()
EPS = 1e-6


def _ts(t: Any) -> float:
    return t.seconds + t.nanos * 1e-9


def _velocity(req: Any) -> Any | None:
    mob = req.command.synchronized_command.mobility_command
    return mob.se2_velocity_request if mob.HasField("se2_velocity_request") else None


@pytest.fixture
def fake_spot(tmp_path: Path) -> Any:
    spot = FakeSpot(tmp_path).start()
    yield spot
    spot.stop()


def test_spot_over_grpc_tls(fake_spot: FakeSpot, run_factory: Callable[[str], Path]) -> None:
    rec = fake_spot.record
    controller = make_model_controller(run_factory("spot_ros1"), caution=0.0, async_encode=True)
    link = SpotLink(
        controller, "127.0.0.1", fake_spot.port, fake_spot.ca_path, username=USER, password=PASSWORD,
        keepalive_s=0.5,
    )  # fmt: skip
    marks: dict[str, float] = {}

    def faults() -> None:
        deadline = time.monotonic() + 30
        while not rec.commands and time.monotonic() < deadline:  # regulating from the first command on
            time.sleep(0.01)
        time.sleep(1.5)  # the ~0.8 m/s prediction needs ~0.5 s of slew from 0.3 m/s
        marks["state_off"] = time.time()
        rec.fail_state = True
        time.sleep(0.6)
        rec.fail_state = False
        marks["state_on"] = time.time()
        time.sleep(0.8)
        marks["image_off"] = time.time()
        rec.fail_image = True
        time.sleep(1.0)
        rec.fail_image = False
        marks["image_on"] = time.time()

    threading.Thread(target=faults, daemon=True).start()
    summary = run_robot(link, controller, duration_s=5.0, install_signals=False, startup_timeout_s=10.0)

    assert rec.auth == 1 and rec.takes == 1 and rec.retains >= 3 and rec.returns == 1
    assert summary["stop_sent"] and summary["send_errors"] == 0
    assert link.state_errors > 5 and link.image_errors >= 3
    cmds = list(rec.commands)
    last = cmds[-1][1]
    assert last.command.full_body_command.HasField("stop_request")  # stop command on exit
    vel = [(t, req, _velocity(req)) for t, req, _ in [(t, r, None) for t, r in cmds[:-1]]]
    assert all(v is not None for _, _, v in vel)
    t = np.array([t for t, _, _ in vel])
    x = np.array([v.velocity.linear.x for _, _, v in vel])
    ahead = np.array([_ts(v.end_time) - tt for tt, _, v in vel])
    assert np.all(ahead > 0.0) and np.all(ahead <= 0.5)  # Spot stops by itself if PANOS stalls
    assert all(req.lease.resource == "body" for _, req, _ in vel)  # commands carry the taken lease
    # 50 Hz control; the requirement is ≥ 20 Hz (a loaded machine does not always hold 50)
    assert len(x) / (t[-1] - t[0]) >= 20.0
    assert x.min() >= LIM.v_min_mps - EPS and x.max() <= LIM.v_max_mps + EPS
    d = np.diff(x)
    assert d.max() <= LIM.accel_step_mps + EPS
    assert np.all(x[1:][d < -(LIM.decel_step_mps + EPS)] <= LIM.fallback_mps + EPS)
    assert x[t < marks["state_off"]].max() > 0.5  # the model's ~0.8 m/s got through before the faults
    # State calls failing: proprio is stale after one tolerance (0.1 s) → fallback on that step.
    blind = (t > marks["state_off"] + 0.15) & (t < marks["state_on"])
    assert blind.sum() > 5 and np.all(x[blind] <= LIM.fallback_mps + EPS)
    # Camera failing: the last frame ages past the camera tolerance (0.5 s) → fallback.
    dark = (t > marks["image_off"] + 0.5 + 0.15) & (t < marks["image_on"])
    assert dark.sum() > 5 and np.all(x[dark] <= LIM.fallback_mps + EPS)
    assert summary["by_reason"]["proprio_stale"] > 0 and summary["by_reason"]["image_stale"] > 0


def test_estopped_spot_is_refused(fake_spot: FakeSpot, run_factory: Callable[[str], Path]) -> None:
    fake_spot.record.estopped = True
    controller = make_model_controller(run_factory("spot_ros1"), async_encode=True)
    link = SpotLink(
        controller, "127.0.0.1", fake_spot.port, fake_spot.ca_path, username=USER, password=PASSWORD
    )
    with pytest.raises(ConnectionError, match="E-stopped"):
        run_robot(link, controller, duration_s=1.0, install_signals=False)
    assert fake_spot.record.takes == 0 and not fake_spot.record.commands


def test_robot_state_features_equal_the_spot_ros1_driver_messages() -> None:
    """The adapter's features from a RobotState = the spot_ros1 extraction of what spot_ros publishes."""
    state = robot_state(1.25)
    now = 7_000_000_000
    yaw = (float(np.cos(np.pi / 4)), 0.0, 0.0, float(np.sin(np.pi / 4)))
    ours = OnlineSensors("spot_ros1")
    for topic, msg, stamp in state_to_messages(state, now):  # rotation read from the transforms
        ours.push(topic, msg, stamp)
    # The same state as heuristicus spot_ros' messages (rosbags types of the shipped definitions).
    ts = make_typestore(ros2=False, spot_flavour="ros1")
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3, P, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    header = Header(seq=0, stamp=Time(sec=7, nanosec=0), frame_id="body")
    ks = state.kinematic_state
    joints = T["sensor_msgs/msg/JointState"](
        header=header,
        name=[joint_name(j.name) for j in ks.joint_states],
        position=np.array([j.position.value for j in ks.joint_states]),
        velocity=np.array([j.velocity.value for j in ks.joint_states]),
        effort=np.array([j.load.value for j in ks.joint_states]),
    )
    feet = _feet_msg(ts, state)
    lin = ks.velocity_of_body_in_odom.linear
    odom = T["nav_msgs/msg/Odometry"](
        header=header,
        child_frame_id="body",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=P(x=0.0, y=0.0, z=0.0), orientation=Q(x=yaw[1], y=yaw[2], z=yaw[3], w=yaw[0])
            ),
            covariance=np.zeros(36),
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=V3(x=lin.x, y=lin.y, z=lin.z), angular=V3(x=0.0, y=0.0, z=0.0)
            ),
            covariance=np.zeros(36),
        ),
    )
    theirs = OnlineSensors("spot_ros1")
    for topic, msg in (("/spot/joint_states", joints), ("/spot/status/feet", feet), ("/spot/odometry", odom)):
        theirs.push(topic, msg, now)
    a, _ = ours.proprio(now)
    b, _ = theirs.proprio(now)
    assert a is not None and b is not None
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    np.testing.assert_allclose(
        ours.streams["odometry"].buffer.newest(), theirs.streams["odometry"].buffer.newest(), atol=1e-9
    )
    named = dict(zip(ours.feature_names, a.tolist(), strict=True))
    assert named["slip"] == pytest.approx(np.mean([0.03, 0.06, 0.09, 0.12]))
    # Body faces +y in odom and moves +y there: forward in the body frame.
    assert ours.streams["odometry"].buffer.newest()[0] == pytest.approx(0.6)


def _feet_msg(ts: Any, state: Any) -> Any:
    """``spot_msgs/FootStateArray`` of ``state`` with every field of the shipped definition."""
    T = ts.types

    def fill(msgtype: str, values: dict[str, Any]) -> Any:
        fields = ts.fielddefs[msgtype][1]
        out = {}
        for name, (kind, arg) in fields:
            if name in values:
                out[name] = values[name]
            elif getattr(kind, "name", "") == "NAME":
                out[name] = fill(arg, {})
            elif getattr(kind, "name", "") == "BASE":
                out[name] = "" if arg[0] == "string" else (False if arg[0] == "bool" else 0)
            else:
                out[name] = np.zeros(arg[1] or 0)
        return T[msgtype](**out)

    def vec(msgtype: str, v: Any) -> Any:
        return fill(msgtype, {"x": v.x, "y": v.y, "z": v.z})

    states = []
    for f in state.foot_state:
        terrain = fill(
            "spot_msgs/msg/TerrainState",
            {
                "ground_mu_est": f.terrain.ground_mu_est,
                "frame_name": f.terrain.frame_name,
                "foot_slip_distance_rt_frame": vec(
                    "geometry_msgs/msg/Vector3", f.terrain.foot_slip_distance_rt_frame
                ),
                "foot_slip_velocity_rt_frame": vec(
                    "geometry_msgs/msg/Vector3", f.terrain.foot_slip_velocity_rt_frame
                ),
            },
        )
        states.append(
            fill(
                "spot_msgs/msg/FootState",
                {
                    "foot_position_rt_body": vec("geometry_msgs/msg/Point", f.foot_position_rt_body),
                    "contact": f.contact,
                    "terrain": terrain,
                },
            )
        )
    return T["spot_msgs/msg/FootStateArray"](states=states)
