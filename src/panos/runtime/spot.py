"""Spot adapter (optional extra ``spot``: ``bosdyn-client``): the regulator driving a real Spot.

:class:`SpotLink` is what ``panos run RUN_DIR --robot spot --hostname H`` uses: it authenticates with
``BOSDYN_CLIENT_USERNAME`` / ``BOSDYN_CLIENT_PASSWORD``, establishes time sync, refuses to start when
the robot is E-stopped or its motors are off, *takes* the body lease and keeps it alive
(``LeaseKeepAlive``, returned at exit), reads ``RobotStateClient.get_robot_state()`` every control
period and JPEG frames from ``ImageClient`` on a worker thread at camera rate, and commands
``RobotCommandBuilder.synchro_velocity_command(v, 0, 0)`` with an end time ``command_horizon_s``
(0.3 s) ahead, so Spot stops by itself if PANOS stalls; a stop command goes out at exit.

:class:`SpotSpeedRegulator` (below) is the older loop for a caller that brings its own robot.
Thin on purpose. The caller brings an authenticated, time-synced ``bosdyn.client.Robot`` that holds
the body lease and is standing (the SDK's own examples show those steps; e-stop stays the
operator's). Each control period this loop reads ``RobotStateClient.get_robot_state()`` and, at
camera rate, a JPEG from ``ImageClient``, turns them into the message shapes of the ``spot_ros1``
preset (the extractors ingest used on the training bags, so a model trained on heuristicus
spot_ros bags sees the same features), asks the :class:`ModelController` for a speed and sends
``RobotCommandBuilder.synchro_velocity_command(v_x, 0, 0)`` with an end time of a few periods: if
this process stalls, Spot stops on its own.

Lateral and yaw commands stay 0: PANOS regulates forward speed only (a planner or operator steering
would be merged by the caller).
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from panos.data.presets import SPOT_ROS1
from panos.runtime.controller import ModelController
from panos.runtime.protocols import LiveObservation

#: bosdyn joint names ("fl.hx") → spot_ros JointState names ("front_left_hip_x").
_LEG = {"fl": "front_left", "fr": "front_right", "hl": "rear_left", "hr": "rear_right"}
_JOINT = {"hx": "hip_x", "hy": "hip_y", "kn": "knee"}
#: The spot_ros1 preset's topics: the messages built here are read as a recorded spot_ros1 bag is.
JOINTS_TOPIC = SPOT_ROS1.streams["joints"].topic
FEET_TOPIC = SPOT_ROS1.streams["feet"].topic
ODOM_TOPIC = SPOT_ROS1.streams["odometry"].topic
CAMERA_TOPIC = SPOT_ROS1.streams["camera"].topic


def _require_bosdyn() -> Any:
    try:
        from bosdyn.client.robot_command import RobotCommandBuilder, RobotCommandClient
        from bosdyn.client.robot_state import RobotStateClient
    except ImportError as exc:
        from panos.runtime.extras import MissingExtraError

        raise MissingExtraError(
            "the Spot adapter needs the Boston Dynamics SDK: pip install 'panos[spot]' (bosdyn-client)"
        ) from exc
    return SimpleNamespace(
        RobotCommandBuilder=RobotCommandBuilder,
        RobotCommandClient=RobotCommandClient,
        RobotStateClient=RobotStateClient,
    )


def _stamp(t_ns: int) -> SimpleNamespace:
    return SimpleNamespace(stamp=SimpleNamespace(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000))


def _vec(v: Any) -> SimpleNamespace:
    return SimpleNamespace(x=float(v.x), y=float(v.y), z=float(v.z))


def joint_name(bosdyn_name: str) -> str:
    """``fl.hx`` → ``front_left_hip_x`` (names the spot_ros driver publishes)."""
    leg, _, joint = bosdyn_name.partition(".")
    return f"{_LEG.get(leg, leg)}_{_JOINT.get(joint, joint)}"


def odom_rotation_wxyz(state: Any) -> tuple[float, float, float, float]:
    """Orientation (w, x, y, z) of the body in the odom frame, from the state's transforms snapshot."""
    from bosdyn.client.frame_helpers import BODY_FRAME_NAME, ODOM_FRAME_NAME, get_a_tform_b

    pose = get_a_tform_b(state.kinematic_state.transforms_snapshot, ODOM_FRAME_NAME, BODY_FRAME_NAME)
    return (float(pose.rot.w), float(pose.rot.x), float(pose.rot.y), float(pose.rot.z))


def state_to_messages(
    state: Any,
    now_ns: int,
    body_rot_in_odom: tuple[float, float, float, float] | None = None,
    topics: tuple[str, str, str] = (JOINTS_TOPIC, FEET_TOPIC, ODOM_TOPIC),
) -> list[tuple[str, Any, int]]:
    """A ``bosdyn.api.RobotState`` as (topic, message, stamp) in the ``spot_ros1`` preset's shapes.

    Joint states (position, velocity, load as effort), foot states with their ``TerrainState``
    (slip distance/velocity, friction estimate) and odometry as the spot_ros driver publishes it:
    twist in the odom frame plus the body's orientation in odom, which the preset's extractor uses
    to rotate the twist into the body frame.

    Args:
        state: the robot state.
        now_ns: stamp for every message.
        body_rot_in_odom: (w, x, y, z); None reads it from the state's transforms snapshot.
        topics: the (joints, feet, odometry) topics of the run's preset.
    """
    rot = body_rot_in_odom if body_rot_in_odom is not None else odom_rotation_wxyz(state)
    ks = state.kinematic_state
    joints = list(ks.joint_states)
    joint_msg = SimpleNamespace(
        header=_stamp(now_ns),
        name=[joint_name(j.name) for j in joints],
        position=[float(j.position.value) for j in joints],
        velocity=[float(j.velocity.value) for j in joints],
        effort=[float(j.load.value) for j in joints],
    )
    feet = SimpleNamespace(
        states=[
            SimpleNamespace(
                foot_position_rt_body=_vec(f.foot_position_rt_body),
                contact=int(f.contact),
                terrain=SimpleNamespace(
                    ground_mu_est=float(f.terrain.ground_mu_est),
                    frame_name=str(f.terrain.frame_name),
                    foot_slip_distance_rt_frame=_vec(f.terrain.foot_slip_distance_rt_frame),
                    foot_slip_velocity_rt_frame=_vec(f.terrain.foot_slip_velocity_rt_frame),
                ),
            )
            for f in state.foot_state
        ]
    )
    vel = ks.velocity_of_body_in_odom
    odom = SimpleNamespace(
        header=_stamp(now_ns),
        pose=SimpleNamespace(
            pose=SimpleNamespace(orientation=SimpleNamespace(w=rot[0], x=rot[1], y=rot[2], z=rot[3]))
        ),
        twist=SimpleNamespace(twist=SimpleNamespace(linear=_vec(vel.linear), angular=_vec(vel.angular))),
    )
    return [(topics[0], joint_msg, now_ns), (topics[1], feet, now_ns), (topics[2], odom, now_ns)]


def image_to_message(image_response: Any, now_ns: int, topic: str = CAMERA_TOPIC) -> tuple[str, Any, int]:
    """An ``ImageResponse`` (JPEG) as a CompressedImage-shaped camera message."""
    data = np.frombuffer(bytes(image_response.shot.image.data), dtype=np.uint8)
    msg = SimpleNamespace(header=_stamp(now_ns), format="jpeg", data=data)
    return (topic, msg, now_ns)


class SpotLink:
    """Spot over the SDK's gRPC API (a :class:`panos.runtime.loop.RobotLink`).

    Args:
        controller: the model controller (its preset names the topics the state is turned into).
        hostname: robot address.
        port: gRPC port (443 on a robot).
        cert: the robot's root CA (PEM, as ``Sdk.load_robot_cert`` takes it; None: the SDK's own).
        image_source: ``ImageClient`` source.
        username: default ``BOSDYN_CLIENT_USERNAME``.
        password: default ``BOSDYN_CLIENT_PASSWORD``.
        camera_hz: image requests per second (worker thread).
        command_horizon_s: end time of each velocity command (≤ 0.5 s).
        rpc_timeout_s: timeout of the state and command calls.
        keepalive_s: lease retain interval.
        connect_timeout_s: timeout of each connection step (login, time sync, status, lease).
    """

    name = "spot"

    def __init__(
        self,
        controller: ModelController,
        hostname: str,
        port: int = 443,
        cert: str | Path | None = None,
        image_source: str = "frontleft_fisheye_image",
        username: str | None = None,
        password: str | None = None,
        camera_hz: float = 10.0,
        command_horizon_s: float = 0.3,
        rpc_timeout_s: float = 0.1,
        keepalive_s: float = 1.0,
        connect_timeout_s: float = 5.0,
    ) -> None:
        self._sdk = _require_bosdyn()
        preset: Any = getattr(controller.sensors, "preset", None)
        streams = preset.streams if preset is not None else {}

        def topic(stream: str, default: str) -> str:
            return streams[stream].topic if stream in streams else default

        self.topics: tuple[str, str, str] = (
            topic("joints", JOINTS_TOPIC),
            topic("feet", FEET_TOPIC),
            topic("odometry", ODOM_TOPIC),
        )
        self.camera_topic = streams["camera"].topic if "camera" in streams else CAMERA_TOPIC
        self.hostname, self.port, self.cert = hostname, int(port), cert
        self.image_source = image_source
        self.username = username if username is not None else os.environ.get("BOSDYN_CLIENT_USERNAME")
        self.password = password if password is not None else os.environ.get("BOSDYN_CLIENT_PASSWORD")
        self.camera_period_s = 1.0 / camera_hz
        if not 0.0 < command_horizon_s <= 0.5:
            raise ValueError(f"command horizon must be in (0, 0.5] s, got {command_horizon_s}")
        self.command_horizon_s = command_horizon_s
        self.rpc_timeout_s = rpc_timeout_s
        self.keepalive_s = keepalive_s
        self.connect_timeout_s = connect_timeout_s
        self.robot: Any = None
        self.keepalive: Any = None
        self.lease_client: Any = None
        self.lease_returned = False
        self.close_note = ""
        """What :meth:`close` did with the lease, for the last line of a failed run."""
        self.state_client: Any = None
        self.command_client: Any = None
        self.image_client: Any = None
        self.state_errors = 0
        self.image_errors = 0
        self._images: list[tuple[str, Any, int]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rot: tuple[float, float, float, float] | None = None

    @property
    def address(self) -> str:
        """``host:port`` of the robot, as errors name it."""
        return f"{self.hostname}:{self.port}"

    def check_cert(self) -> None:
        """Refuse a ``--cert`` that is missing or is not a PEM certificate, before any connection.

        Raises:
            ConnectionError: naming the file and what is wrong with it.
        """
        if self.cert is None:
            return
        import ssl

        path = Path(self.cert)
        if not path.is_file():
            raise ConnectionError(f"--cert {path}: no such file (give the robot's root CA, a PEM file)")
        try:
            # OpenSSL parses it exactly as the gRPC channel will: garbage fails here, not mid-handshake
            ssl.create_default_context(cadata=path.read_text(encoding="ascii"))
        except (ssl.SSLError, ValueError, UnicodeDecodeError, OSError) as exc:
            raise ConnectionError(
                f"--cert {path}: not a PEM certificate ({exc}); give the robot's root CA "
                "(-----BEGIN CERTIFICATE----- …)"
            ) from None

    def open(self) -> None:
        """Authenticate, time-sync, check E-stop and power, take the lease, start the camera thread.

        Raises:
            ConnectionError: no credentials, a bad ``--cert``, the robot unreachable or refusing the
                login (naming its address), or E-stopped / powered off.
        """
        from bosdyn.client import create_standard_sdk
        from bosdyn.client.exceptions import Error as BosdynError
        from bosdyn.client.image import ImageClient
        from bosdyn.client.lease import LeaseClient, LeaseKeepAlive

        if not self.username or not self.password:
            raise ConnectionError(
                "set BOSDYN_CLIENT_USERNAME and BOSDYN_CLIENT_PASSWORD to the robot's credentials"
            )
        self.check_cert()
        sdk = create_standard_sdk("panos")
        if self.cert is not None:
            sdk.load_robot_cert(str(self.cert))
        robot = sdk.create_robot(self.hostname)
        robot.update_secure_channel_port(self.port)
        self.robot = robot
        step = "authenticate"
        try:
            robot.authenticate(self.username, self.password, timeout=self.connect_timeout_s)
            step = "time sync"
            robot.time_sync.wait_for_sync(timeout_sec=self.connect_timeout_s)
            step = "E-stop status"
            estopped = robot.is_estopped(timeout=self.connect_timeout_s)
            step = "power status"
            powered = robot.is_powered_on(timeout=self.connect_timeout_s)
        except BosdynError as exc:
            raise ConnectionError(self._connect_error(step, exc)) from None
        if estopped:
            raise ConnectionError(
                f"Spot at {self.address} is E-stopped: release the E-stop (the operator's) first"
            )
        if not powered:
            raise ConnectionError(
                f"Spot at {self.address}: motors are off; power on and stand the robot first"
            )
        try:
            step = "take the body lease"
            self.lease_client = robot.ensure_client(LeaseClient.default_service_name)
            self.lease_client.take(timeout=self.connect_timeout_s)
            self.keepalive = LeaseKeepAlive(
                self.lease_client,
                must_acquire=False,
                return_at_exit=False,  # returned in close(), which reports whether the robot took it
                rpc_interval_seconds=self.keepalive_s,
            )
            step = "connect the state, command and image clients"
            self.state_client = robot.ensure_client(self._sdk.RobotStateClient.default_service_name)
            self.command_client = robot.ensure_client(self._sdk.RobotCommandClient.default_service_name)
            self.image_client = (
                robot.ensure_client(ImageClient.default_service_name) if self.image_source else None
            )
        except BosdynError as exc:
            raise ConnectionError(self._connect_error(step, exc)) from None
        if self.image_client is not None:
            self._thread = threading.Thread(target=self._camera_loop, name="panos-spot-camera", daemon=True)
            self._thread.start()

    def _connect_error(self, step: str, exc: Exception) -> str:
        """One line for a failed connection step, naming the address (and the certificate)."""
        kind = type(exc).__name__
        detail = " ".join(str(exc).split()).removeprefix(f"{kind}: ") or kind
        if kind == "InvalidLoginError":
            return (
                f"Spot at {self.address} refused the login of {self.username!r} "
                "(check BOSDYN_CLIENT_USERNAME and BOSDYN_CLIENT_PASSWORD)"
            )
        cert = f"the certificate {self.cert}" if self.cert is not None else "the SDK's robot certificate"
        return (
            f"cannot reach Spot at {self.address} ({step}: {kind}: {detail}); check --hostname and "
            f"--port, the network, and that {cert} is the robot's root CA"
        )

    def _camera_loop(self) -> None:
        while not self._stop.is_set():
            t = time.monotonic()
            try:
                responses = self.image_client.get_image_from_sources([self.image_source], timeout=0.5)
                if responses:
                    item = image_to_message(responses[0], time.time_ns(), self.camera_topic)
                    with self._lock:
                        self._images.append(item)
            except Exception:  # a failed frame ages out; the guard falls back on a stale image
                self.image_errors += 1
            self._stop.wait(max(0.0, self.camera_period_s - (time.monotonic() - t)))

    def poll(self) -> list[tuple[str, Any, int]]:
        """The robot state (and the frames fetched since the last poll) in the preset's shapes."""
        with self._lock:
            msgs, self._images = self._images, []
        try:
            state = self.state_client.get_robot_state(timeout=self.rpc_timeout_s)
        except Exception:  # no state: proprio goes stale and the guard falls back
            self.state_errors += 1
            return msgs
        now = time.time_ns()
        with contextlib.suppress(Exception):  # keep the last orientation if the snapshot lacks it
            self._rot = odom_rotation_wxyz(state)
        rot = self._rot or (1.0, 0.0, 0.0, 0.0)
        return state_to_messages(state, now, rot, self.topics) + msgs

    def send(self, v_mps: float) -> None:
        """A synchro velocity command ``(v, 0, 0)`` that expires ``command_horizon_s`` from now."""
        cmd = self._sdk.RobotCommandBuilder.synchro_velocity_command(v_x=float(v_mps), v_y=0.0, v_rot=0.0)
        self.command_client.robot_command(
            cmd, end_time_secs=time.time() + self.command_horizon_s, timeout=self.rpc_timeout_s
        )

    def stop(self) -> None:
        """The SDK's stop command (the robot stops walking and stands)."""
        self.command_client.robot_command(self._sdk.RobotCommandBuilder.stop_command(), timeout=1.0)

    def close(self) -> None:
        """Stop the camera thread, return the lease (:attr:`close_note` says whether it was), stop
        time sync. Never raises: it runs after errors, and must not hide them."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.keepalive is not None:
            self.keepalive.shutdown()  # no more retains
            try:
                lease = self.keepalive.lease_wallet.get_lease("body")
                self.lease_client.return_lease(lease, timeout=2.0)
                self.lease_returned = True
                self.close_note = "lease returned"
            except Exception as exc:  # the robot away: its lease lapses without retains
                self.close_note = (
                    f"lease not returned ({type(exc).__name__}); it lapses on the robot without keep-alives"
                )
            self.keepalive = None
        # the SDK's stop_time_sync fails when time sync never started (an unreachable robot)
        if self.robot is not None and getattr(self.robot, "_time_sync_thread", None) is not None:
            with contextlib.suppress(Exception):
                self.robot.stop_time_sync()


class SpotSpeedRegulator:
    """Runs a :class:`ModelController` on a Spot at control rate.

    Args:
        robot: authenticated, time-synced ``bosdyn.client.Robot`` holding the lease, standing.
        controller: from ``make_model_controller(run_dir, async_encode=True)`` (the backbone must
            not block the control loop on a robot).
        image_source: ``ImageClient`` source name (None: no camera → the guard keeps the robot at
            the fallback speed, by design).
        control_hz: control rate.
        camera_hz: image request rate.
        command_horizon_s: each velocity command expires after this long.
    """

    def __init__(
        self,
        robot: Any,
        controller: ModelController,
        image_source: str | None = "frontleft_fisheye_image",
        control_hz: float = 50.0,
        camera_hz: float = 10.0,
        command_horizon_s: float = 0.3,
    ) -> None:
        sdk = _require_bosdyn()
        from bosdyn.client.image import ImageClient

        self._sdk = sdk
        self.robot = robot
        self.controller = controller
        self.state_client = robot.ensure_client(sdk.RobotStateClient.default_service_name)
        self.command_client = robot.ensure_client(sdk.RobotCommandClient.default_service_name)
        self.image_client = robot.ensure_client(ImageClient.default_service_name) if image_source else None
        self.image_source = image_source
        self.period_s = 1.0 / control_hz
        self.camera_period_s = 1.0 / camera_hz
        self.command_horizon_s = command_horizon_s
        self._t0 = time.monotonic()
        self._last_image = -1e9

    def step(self) -> float:
        """Read, regulate and command once; returns the forward speed sent."""
        now = time.monotonic()
        now_ns = time.time_ns()
        msgs = state_to_messages(self.state_client.get_robot_state(), now_ns)
        if self.image_client is not None and now - self._last_image >= self.camera_period_s:
            self._last_image = now
            responses = self.image_client.get_image_from_sources([self.image_source])
            if responses:
                msgs.append(image_to_message(responses[0], now_ns))
        v = self.controller.command(LiveObservation(now - self._t0, now_ns, msgs))
        cmd = self._sdk.RobotCommandBuilder.synchro_velocity_command(v_x=v, v_y=0.0, v_rot=0.0)
        self.command_client.robot_command(cmd, end_time_secs=time.time() + self.command_horizon_s)
        return v

    def run(self, duration_s: float) -> dict[str, Any]:
        """Regulate for ``duration_s`` seconds at the control rate; returns the intervention summary."""
        self.controller.reset(None)
        end = time.monotonic() + duration_s
        next_tick = time.monotonic()
        try:
            while time.monotonic() < end:
                self.step()
                next_tick += self.period_s
                time.sleep(max(0.0, next_tick - time.monotonic()))
        finally:
            stop = self._sdk.RobotCommandBuilder.synchro_velocity_command(v_x=0.0, v_y=0.0, v_rot=0.0)
            self.command_client.robot_command(stop, end_time_secs=time.time() + 1.0)
            self.controller.close()
        return self.controller.summary()
