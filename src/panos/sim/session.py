"""One simulation session: world + robot + sensors + message production, stepped tick by tick.

``sim collect`` and ``sim run`` both drive a :class:`SimSession`; every message either of them
emits comes from :meth:`SimSession.tick` (one message-producing path).
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any, Protocol

import numpy as np

from panos.data.topics import (
    TOPIC_CAMERA,
    TOPIC_CMD,
    TOPIC_EVENTS,
    TOPIC_FEET,
    TOPIC_JOINTS,
    TOPIC_METADATA,
    TOPIC_ODOM,
)
from panos.sim.camera import FrontCamera
from panos.sim.courses import Course
from panos.sim.falls import FallConfig, FallDetector
from panos.sim.messages import (
    IMU_TOPICS,
    Message,
    MessageFactory,
    StateSnapshot,
    stamp_ns,
)
from panos.sim.payload import PayloadSchedule
from panos.sim.recovery import StallRecovery, StallRecoveryConfig
from panos.sim.robot import ActuatorConfig, Go2, ImuBlock, yaw_of
from panos.sim.sensors import FeetReading, FeetSensor
from panos.sim.world import World, WorldConfig, build_world
from panos.sim.worldcache import world_for

#: Forward-command slew limit per 50 Hz tick (like the Go2 driver), for whoever drives a session.
CMD_SLEW_MPS_PER_TICK = 0.05


@dataclass(frozen=True)
class SessionConfig:
    """A session's settings.

    Attributes:
        world: what to build (``world.visual`` is forced on when ``camera`` is).
        camera: render the front camera (at ``world.camera.rate_hz``).
        messages: build ROS messages every tick (off for metrics-only runs: faster).
        falls: fall rules.
        actuator: PD/actuator model.
        recovery: the robot's own stall recovery (below every controller; off reproduces the runs
            made before it existed).
        reuse_world: take the compiled world from the world cache (:mod:`panos.sim.worldcache`)
            and keep it there; off for single-use worlds (a teaching bag's seed is never walked again).
    """

    world: WorldConfig = field(default_factory=WorldConfig)
    camera: bool = False
    messages: bool = True
    falls: FallConfig = field(default_factory=FallConfig)
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    recovery: StallRecoveryConfig = field(default_factory=StallRecoveryConfig)
    reuse_world: bool = True


class TickEmitter(Protocol):
    """What turns a tick into messages: :class:`MessageFactory` (objects) or a byte packer."""

    def command(self, vx: float, vy: float, wz: float, ns: int) -> Any: ...
    def string(self, topic: str, payload: dict[str, Any], ns: int) -> Any: ...
    def imu_block(self, t_s: np.ndarray, acc: np.ndarray) -> list[Any]: ...
    def joints(self, s: StateSnapshot) -> Any: ...
    def feet(
        self,
        t_s: float,
        contact: np.ndarray,
        pos_body: np.ndarray,
        slip_velocity: np.ndarray,
        slip_distance: np.ndarray,
        ground_mu: np.ndarray,
    ) -> Any: ...
    def odometry(self, s: StateSnapshot) -> Any: ...
    def image(self, jpeg: bytes, t_s: float) -> Any: ...


@dataclass(frozen=True)
class TickRecord:
    """Everything one tick publishes, before it becomes messages (objects or bytes).

    :meth:`emit` is the one place that says which messages a tick publishes and in what order.
    """

    t_cmd_s: float
    command: tuple[float, float, float]
    events: tuple[tuple[dict[str, Any], int], ...]  # (payload, stamp_ns), in time order
    imu: ImuBlock
    snapshot: StateSnapshot
    feet: FeetReading
    ground_mu: np.ndarray  # (4,) as published: a foot in the air reports its patch's friction
    jpeg: bytes | None

    def emit(self, to: TickEmitter, topics: Collection[str] | None = None) -> list[Any]:
        """The tick's messages from ``to``, in publishing order (only ``topics``' when given)."""

        def on(topic: str) -> bool:
            return topics is None or topic in topics

        out: list[Any] = []
        if on(TOPIC_CMD):
            out.append(to.command(*self.command, stamp_ns(self.t_cmd_s)))
        if on(TOPIC_EVENTS):
            out.extend(to.string(TOPIC_EVENTS, payload, ns) for payload, ns in self.events)
        if topics is None or any(t in topics for t in IMU_TOPICS.values()):
            out.extend(m for m in to.imu_block(self.imu.t_s, self.imu.acc) if on(m[0]))
        s, f = self.snapshot, self.feet
        if on(TOPIC_JOINTS):
            out.append(to.joints(s))
        if on(TOPIC_FEET):
            out.append(
                to.feet(s.t_s, f.contact, f.pos_body, f.slip_velocity, f.slip_distance, self.ground_mu)
            )
        if on(TOPIC_ODOM):
            out.append(to.odometry(s))
        if self.jpeg is not None and on(TOPIC_CAMERA):
            out.append(to.image(self.jpeg, s.t_s))
        return out


@dataclass(frozen=True)
class TickOutput:
    """What one control tick produced.

    ``messages`` (rosbags objects) are built on first use only: a bag writer packs ``record``
    into bytes directly, and metrics-only runs never look at them.
    """

    t_s: float  # simulation time at the end of the tick
    position: np.ndarray  # (3,) trunk, world frame
    yaw: float
    v_body: np.ndarray  # (3,) trunk velocity, body frame
    command: tuple[float, float, float]  # as sent to the robot
    gait_vx: float  # forward command the walking policy saw (differs during a stall recovery)
    imu: ImuBlock
    feet: FeetReading
    joint_pos: np.ndarray  # (12,)
    fall: str | None
    image: np.ndarray | None
    payload_kg: float = 0.0  # the true load during the tick
    record: TickRecord | None = None  # None when the session builds no messages
    factory: MessageFactory | None = None

    @cached_property
    def messages(self) -> list[Message]:
        """The tick's ROS messages as rosbags objects (empty when the session builds none)."""
        return self.messages_on(None)

    def messages_on(self, topics: Collection[str] | None) -> list[Message]:
        """The tick's messages on ``topics`` only (None: all), built now: a controller that reads a
        few topics does not pay for the 1,000 accelerometer messages per second it ignores."""
        if self.record is None or self.factory is None:
            return []
        return self.record.emit(self.factory, topics)


def course_keeping_yaw_rate(y: float, yaw: float) -> float:
    """Operator-like steering: turn toward the course centre line (yaw rate command, rad/s).

    The desired heading points back to y = 0 (at most 0.3 rad off the course axis), and the yaw
    rate is proportional to the heading error, capped at 0.6 rad/s.
    """
    yaw_des = float(np.clip(-0.5 * y, -0.3, 0.3))
    err = (yaw_des - yaw + math.pi) % (2 * math.pi) - math.pi
    return float(np.clip(2.0 * err, -0.6, 0.6))


class SimSession:
    """World, robot, sensors and message factory for one course, payload and seed."""

    def __init__(self, config: SessionConfig) -> None:
        wcfg = config.world
        if config.camera and not wcfg.visual:
            wcfg = replace(wcfg, visual=True)
        self.config = config
        self.world: World = world_for(wcfg) if config.reuse_world else build_world(wcfg)
        self.robot = Go2(self.world, config.actuator)
        self.feet = FeetSensor(self.world)
        self.falls = FallDetector(config.falls, self.robot.control_dt)
        self.recovery = StallRecovery(config.recovery, self.robot.control_dt)
        self.payload = PayloadSchedule(self.world, self.robot.control_dt)
        self.factory = MessageFactory()
        self.camera = FrontCamera(self.world) if config.camera else None
        rate = wcfg.camera.rate_hz
        self._camera_every = max(1, round(1.0 / (rate * self.robot.control_dt)))
        self._tick = 0
        self.walk_start_t = 0.0
        self._dip_armed = True
        self.near_misses = 0
        """Trunk dips below ``falls.near_miss_height_m`` that were not falls, since the session began."""

    @property
    def course(self) -> Course:
        """The course being walked."""
        return self.world.course

    @property
    def t_s(self) -> float:
        """Simulation time (s)."""
        return self.robot.time_s

    @property
    def control_dt(self) -> float:
        """Control period (s)."""
        return self.robot.control_dt

    def reset(self, x: float, y: float, yaw: float, rng: np.random.Generator) -> None:
        """Place the robot for a new walk (fall detection and slip history restart)."""
        self.robot.reset(x, y, yaw, rng)
        self.feet.reset()
        self.falls.reset()
        self.recovery.reset()
        self.payload.reset_at(x)
        self._dip_armed = True
        self.walk_start_t = self.t_s

    def event(self, payload: dict[str, object]) -> Message:
        """A ``/sim/events`` message at the current time."""
        return self.factory.string(TOPIC_EVENTS, payload, stamp_ns(self.t_s))

    def metadata(self, payload: dict[str, object]) -> Message:
        """The ``/sim/metadata`` message (first in a bag)."""
        return self.factory.string(TOPIC_METADATA, payload, stamp_ns(self.t_s))

    def steering(self) -> float:
        """Course-keeping yaw rate for the current pose."""
        pos = self.robot.base_pos()
        return course_keeping_yaw_rate(float(pos[1]), yaw_of(self.robot.base_quat()))

    def tick(self, vx: float, vy: float, wz: float) -> TickOutput:
        """Step one control period at the given command and produce its sensor messages."""
        robot, world = self.robot, self.world
        t_cmd = self.t_s
        started = self.recovery.total
        x_cmd = float(robot.base_pos()[0])
        load_event = self.payload.update(x_cmd, t_cmd) if self.payload.changes else None
        gait_vx = self.recovery.command(t_cmd, x_cmd, vx)
        if self.recovery.total > started:
            # a try gets the whole stall window to work: judged afresh from here
            self.falls.restart_progress_window()
        imu = robot.step(gait_vx, vy, wz)
        self._tick += 1
        feet = self.feet.read(robot.data, robot.control_dt)
        pos = robot.base_pos().copy()
        quat = robot.base_quat().copy()
        v_body = robot.lin_vel_body()
        height = float(pos[2]) - world.ground_height(float(pos[0]), float(pos[1]))
        fall = self.falls.check(float(pos[0]), height, feet.trunk_on_ground, vx)
        near_miss = False
        if fall is None and self._dip_armed and height < self.config.falls.near_miss_height_m:
            near_miss, self._dip_armed = True, False
            self.near_misses += 1
        elif height > self.config.falls.near_miss_rearm_m:
            self._dip_armed = True
        joint_pos = robot.joint_pos().copy()
        image = None
        if self.camera is not None and self._tick % self._camera_every == 0:
            image = self.camera.render(robot.data)
        record = None
        if self.config.messages:
            events: list[tuple[dict[str, Any], int]] = []
            if load_event is not None:
                events.append((load_event, stamp_ns(t_cmd)))
            if self.recovery.total > started:
                ev = self.recovery.events[-1]
                events.append(
                    ({"event": "stall_recovery", "x_m": ev.x_m, "attempt": ev.attempt}, stamp_ns(t_cmd))
                )
            if near_miss:  # ground truth for reports only; ingest reads fall/reset/start events
                events.append(
                    (
                        {"event": "near_miss", "kind": "trunk_dip", "x_m": float(pos[0]), "height_m": height},
                        stamp_ns(self.t_s),
                    )
                )
            snap = StateSnapshot(
                t_s=self.t_s,
                position=pos,
                quat_wxyz=quat,
                lin_vel_body=v_body,
                ang_vel_body=robot.ang_vel_body().copy(),
                joint_pos=joint_pos,
                joint_vel=robot.joint_vel().copy(),
                joint_effort=robot.applied.copy(),
            )
            mu = feet.ground_mu.copy()
            air = ~feet.contact
            if air.any():  # a foot in the air reports the friction of the patch below it
                foot_x = pos[0] + (robot.base_rotation() @ feet.pos_body.T).T[:, 0]
                for i in np.nonzero(air)[0]:
                    mu[i] = self.course.patch_at(float(foot_x[i])).spec.friction
            jpeg = self.camera.encode(image) if image is not None and self.camera is not None else None
            record = TickRecord(
                t_cmd_s=t_cmd,
                command=(vx, vy, wz),
                events=tuple(events),
                imu=imu,
                snapshot=snap,
                feet=feet,
                ground_mu=mu,
                jpeg=jpeg,
            )
        return TickOutput(
            t_s=self.t_s,
            position=pos,
            yaw=yaw_of(quat),
            v_body=v_body,
            command=(vx, vy, wz),
            gait_vx=gait_vx,
            imu=imu,
            feet=feet,
            joint_pos=joint_pos,
            fall=fall,
            image=image,
            payload_kg=self.payload.mass_kg,
            record=record,
            factory=self.factory,
        )

    def close(self) -> None:
        """Release the renderer."""
        if self.camera is not None:
            self.camera.close()
