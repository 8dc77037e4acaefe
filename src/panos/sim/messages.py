"""ROS message production: the one place where simulator state becomes ROS 2 messages.

Both ``sim collect`` (into a bag) and ``sim run`` (into a controller) get their messages from
:class:`MessageFactory`, so a learned controller sees in closed loop exactly what it was trained on.
Messages are rosbags dataclasses from ``panos.data.msgs.make_typestore(ros2=True,
spot_flavour="ros1")``; topics and rates are the ``sim`` preset of docs/ARCHITECTURE.md.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from rosbags.typesys.store import Typestore

from panos.data.msgs import make_typestore
from panos.data.topics import (
    TOPIC_CAMERA,
    TOPIC_CMD,
    TOPIC_EVENTS,
    TOPIC_FEET,
    TOPIC_IMU_PREFIX,
    TOPIC_JOINTS,
    TOPIC_METADATA,
    TOPIC_ODOM,
)
from panos.sim import SIM_EPOCH_NS
from panos.sim.world import IMU_SITES, JOINT_NAMES, LEGS

IMU_TOPICS: dict[str, str] = {name: f"{TOPIC_IMU_PREFIX}{name}" for name in IMU_SITES}

#: topic -> message type of every stream the simulator writes.
TOPIC_TYPES: dict[str, str] = {
    TOPIC_METADATA: "std_msgs/msg/String",
    TOPIC_EVENTS: "std_msgs/msg/String",
    TOPIC_CMD: "geometry_msgs/msg/Twist",
    **{topic: "sensor_msgs/msg/Imu" for topic in IMU_TOPICS.values()},
    TOPIC_JOINTS: "sensor_msgs/msg/JointState",
    TOPIC_FEET: "spot_msgs/msg/FootStateArray",
    TOPIC_ODOM: "nav_msgs/msg/Odometry",
    TOPIC_CAMERA: "sensor_msgs/msg/CompressedImage",
}

#: (topic, message, stamp_ns): what a sink (bag writer, controller) receives.
Message = tuple[str, Any, int]


def stamp_ns(t_s: float) -> int:
    """Bag/header stamp of simulation time ``t_s``; rounded to the microsecond so that float
    steps (k × 2.5 ms) give exact, evenly spaced stamps."""
    return SIM_EPOCH_NS + round(t_s * 1e6) * 1000


@dataclass(frozen=True)
class StateSnapshot:
    """Robot state at one instant, in ROS conventions (policy joint order, body-frame twist)."""

    t_s: float
    position: np.ndarray  # (3,) odom frame
    quat_wxyz: np.ndarray  # (4,)
    lin_vel_body: np.ndarray  # (3,)
    ang_vel_body: np.ndarray  # (3,)
    joint_pos: np.ndarray  # (12,)
    joint_vel: np.ndarray  # (12,)
    joint_effort: np.ndarray  # (12,) applied torque, N·m


class MessageFactory:
    """Builds the simulator's messages (one instance per session; holds the message classes)."""

    def __init__(self, typestore: Typestore | None = None) -> None:
        self.typestore = typestore or make_typestore(ros2=True, spot_flavour="ros1")
        t = self.typestore.types
        self._Time = t["builtin_interfaces/msg/Time"]
        self._Header = t["std_msgs/msg/Header"]
        self._String = t["std_msgs/msg/String"]
        self._Vector3 = t["geometry_msgs/msg/Vector3"]
        self._Point = t["geometry_msgs/msg/Point"]
        self._Quaternion = t["geometry_msgs/msg/Quaternion"]
        self._Pose = t["geometry_msgs/msg/Pose"]
        self._PoseCov = t["geometry_msgs/msg/PoseWithCovariance"]
        self._Twist = t["geometry_msgs/msg/Twist"]
        self._TwistCov = t["geometry_msgs/msg/TwistWithCovariance"]
        self._Imu = t["sensor_msgs/msg/Imu"]
        self._JointState = t["sensor_msgs/msg/JointState"]
        self._Compressed = t["sensor_msgs/msg/CompressedImage"]
        self._Odometry = t["nav_msgs/msg/Odometry"]
        self._FootStateArray = t["spot_msgs/msg/FootStateArray"]
        self._FootState = t["spot_msgs/msg/FootState"]
        self._TerrainState = t["spot_msgs/msg/TerrainState"]
        # ROS convention: covariance[0] = -1 marks a field the sensor does not provide (these are
        # accelerometers only), zeros elsewhere mean "unknown".
        self._cov_absent = np.zeros(9)
        self._cov_absent[0] = -1.0
        self._cov9 = np.zeros(9)
        self._cov36 = np.zeros(36)
        self._no_quat = self._Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        self._zero3 = self._Vector3(x=0.0, y=0.0, z=0.0)
        self._up = self._Vector3(x=0.0, y=0.0, z=1.0)
        self._joint_names = list(JOINT_NAMES)

    def header(self, ns: int, frame_id: str) -> Any:
        """A std_msgs/Header."""
        sec, nsec = divmod(ns, 1_000_000_000)
        return self._Header(stamp=self._Time(sec=sec, nanosec=nsec), frame_id=frame_id)

    def string(self, topic: str, payload: dict[str, Any], ns: int) -> Message:
        """A JSON std_msgs/String (events, metadata)."""
        return (topic, self._String(data=json.dumps(payload, sort_keys=True)), ns)

    def command(self, vx: float, vy: float, wz: float, ns: int) -> Message:
        """The velocity command (geometry_msgs/Twist on /sim/cmd_vel)."""
        msg = self._Twist(
            linear=self._Vector3(x=float(vx), y=float(vy), z=0.0),
            angular=self._Vector3(x=0.0, y=0.0, z=float(wz)),
        )
        return (TOPIC_CMD, msg, ns)

    def imu_block(self, t_s: np.ndarray, acc: np.ndarray) -> list[Message]:
        """Accelerometer samples (n,) × (n, 5, 3) as sensor_msgs/Imu, in time order."""
        out: list[Message] = []
        names = list(IMU_TOPICS)
        for k in range(len(t_s)):
            ns = stamp_ns(float(t_s[k]))
            for i, name in enumerate(names):
                a = acc[k, i]
                msg = self._Imu(
                    header=self.header(ns, f"imu_{name}"),
                    orientation=self._no_quat,
                    orientation_covariance=self._cov_absent,
                    angular_velocity=self._zero3,
                    angular_velocity_covariance=self._cov_absent,
                    linear_acceleration=self._Vector3(x=float(a[0]), y=float(a[1]), z=float(a[2])),
                    linear_acceleration_covariance=self._cov9,
                )
                out.append((IMU_TOPICS[name], msg, ns))
        return out

    def joints(self, s: StateSnapshot) -> Message:
        """sensor_msgs/JointState in the policy's joint order (FR, FL, RR, RL × hip, thigh, calf)."""
        ns = stamp_ns(s.t_s)
        msg = self._JointState(
            header=self.header(ns, "base_link"),
            name=self._joint_names,
            position=np.array(s.joint_pos, dtype=np.float64),
            velocity=np.array(s.joint_vel, dtype=np.float64),
            effort=np.array(s.joint_effort, dtype=np.float64),
        )
        return (TOPIC_JOINTS, msg, ns)

    def odometry(self, s: StateSnapshot) -> Message:
        """nav_msgs/Odometry: pose in ``odom``, twist in the body frame (``base_link``)."""
        ns = stamp_ns(s.t_s)
        p, q, v, w = s.position, s.quat_wxyz, s.lin_vel_body, s.ang_vel_body
        pose = self._Pose(
            position=self._Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=self._Quaternion(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])),
        )
        twist = self._Twist(
            linear=self._Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2])),
            angular=self._Vector3(x=float(w[0]), y=float(w[1]), z=float(w[2])),
        )
        msg = self._Odometry(
            header=self.header(ns, "odom"),
            child_frame_id="base_link",
            pose=self._PoseCov(pose=pose, covariance=self._cov36),
            twist=self._TwistCov(twist=twist, covariance=self._cov36),
        )
        return (TOPIC_ODOM, msg, ns)

    def feet(
        self,
        t_s: float,
        contact: np.ndarray,
        pos_body: np.ndarray,
        slip_velocity: np.ndarray,
        slip_distance: np.ndarray,
        ground_mu: np.ndarray,
    ) -> Message:
        """spot_msgs/FootStateArray (ROS 1 flavour with TerrainState), feet FR, FL, RR, RL.

        ``contact`` is CONTACT_MADE (1) or CONTACT_LOST (2); slip is in the ``odom`` frame.
        """
        states = []
        for i in range(len(LEGS)):
            pb, sv, sd = pos_body[i], slip_velocity[i], slip_distance[i]
            terrain = self._TerrainState(
                ground_mu_est=float(ground_mu[i]),
                frame_name="odom",
                foot_slip_distance_rt_frame=self._Vector3(x=float(sd[0]), y=float(sd[1]), z=float(sd[2])),
                foot_slip_velocity_rt_frame=self._Vector3(x=float(sv[0]), y=float(sv[1]), z=float(sv[2])),
                ground_contact_normal_rt_frame=self._up,
                visual_surface_ground_penetration_mean=0.0,
                visual_surface_ground_penetration_std=0.0,
            )
            states.append(
                self._FootState(
                    foot_position_rt_body=self._Point(x=float(pb[0]), y=float(pb[1]), z=float(pb[2])),
                    contact=1 if contact[i] else 2,
                    terrain=terrain,
                )
            )
        return (TOPIC_FEET, self._FootStateArray(states=states), stamp_ns(t_s))

    def image(self, jpeg: bytes, t_s: float) -> Message:
        """sensor_msgs/CompressedImage (JPEG) from the front camera."""
        ns = stamp_ns(t_s)
        msg = self._Compressed(
            header=self.header(ns, "front_camera"),
            format="jpeg",
            data=np.frombuffer(jpeg, dtype=np.uint8),
        )
        return (TOPIC_CAMERA, msg, ns)
