"""ROS 2 adapters: over DDS directly (``cyclonedds``, no ROS install), or as an ``rclpy`` node.

:class:`DdsLink` is what ``panos run RUN_DIR --robot ros2`` uses: it subscribes to the preset's topics
as ``rt/<topic>`` with the ROS 2 IDL types and the sensor-data QoS and publishes
``geometry_msgs/Twist`` on ``rt/cmd_vel`` (reliable), so it talks to ROS 2 nodes running on
``rmw_cyclonedds_cpp`` (:mod:`panos.runtime.dds`). When ``rclpy`` is importable, ``--rclpy`` runs
the same controller as a ROS node instead (any RMW).

rclpy path (needs a sourced ROS 2 install):

The node subscribes to every topic of the model's preset (camera, joints, feet, odometry, …) with the
message types the preset names, pushes each message into the controller's sensor view with its
receive time, and publishes ``geometry_msgs/Twist`` on ``cmd_vel`` at the control rate (forward
speed only; lateral and yaw 0). rclpy messages have the same fields as the rosbags ones the
extractors were written for, so the features are those of training.

Run: ``python -m panos.runtime.ros2 RUN_DIR [--caution C] [--cmd-topic cmd_vel]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from typing import Any

from panos.runtime.controller import ModelController
from panos.runtime.protocols import LiveObservation


def preset_topics(controller: ModelController) -> dict[str, str]:
    """``{topic: msgtype}`` the controller's sensor view consumes (camera and aligned streams)."""
    sensors: Any = controller.sensors
    preset = sensors.preset
    wanted = set(sensors.topics)
    out: dict[str, str] = {}
    for spec in preset.streams.values():
        if spec.topic in wanted:
            out.setdefault(spec.topic, spec.msgtype)
    return out


class DdsLink:
    """ROS 2 topics over DDS (a :class:`panos.runtime.loop.RobotLink`).

    Args:
        topics: preset topic → message type to subscribe to. A camera topic ``X`` of type
            ``sensor_msgs/msg/Image`` is also read from ``X/compressed`` (CompressedImage).
        cmd_topic: where the ``Twist`` goes.
        domain_id: ``ROS_DOMAIN_ID``.
        interface: network interface (``lo``: loopback only).
        trigger_topic: the topic whose samples pace the ticks (default: the JointState/LowState one).
    """

    name = "ros2-dds"

    @property
    def address(self) -> str:
        """The DDS domain and interface, as errors name them."""
        return f"DDS domain {self.domain_id} on {self.interface or 'the default interface'}"

    def __init__(
        self,
        topics: dict[str, str],
        cmd_topic: str = "cmd_vel",
        domain_id: int = 0,
        interface: str | None = None,
        trigger_topic: str | None = None,
    ) -> None:
        from panos.runtime.dds import DdsNode, check_interface

        check_interface(interface)  # before any live view starts
        self.topics = dict(topics)
        #: The joints topic (the proprioceptive stream every preset has) paces the ticks.
        self.trigger_topic = trigger_topic or next(
            (t for t, m in self.topics.items() if m.endswith(("JointState", "LowState"))), ""
        )
        self.cmd_topic = "/" + cmd_topic.lstrip("/")
        self.domain_id = domain_id
        self.interface = interface
        self._node_cls = DdsNode
        self.node: Any = None
        self._alias: dict[str, str] = {}
        self._writer: Any = None

    def open(self) -> None:
        """Join the domain, subscribe to the inputs, create the ``cmd_vel`` writer."""
        from panos.runtime.dds import (
            WIRE_VARIANTS,
            DdsTypes,
            _normalise,
            command_qos,
            sensor_qos,
            unitree_sdk_typestore,
        )

        self.node = self._node_cls(self.domain_id, self.interface)
        variants = None
        for topic, msgtype in self.topics.items():
            self.node.subscribe(topic, msgtype, sensor_qos(), trigger=topic == self.trigger_topic)
            if _normalise(msgtype) in WIRE_VARIANTS:
                # the Go2 and its SDK publish these with their own IDL, unitree_ros2 nodes with ours
                variants = variants or DdsTypes(unitree_sdk_typestore())
                self.node.subscribe(
                    topic, msgtype, sensor_qos(), trigger=topic == self.trigger_topic, types=variants
                )
            if msgtype.endswith("/Image"):
                alt = topic.rstrip("/") + "/compressed"
                self._alias[alt] = topic
                self.node.subscribe(alt, "sensor_msgs/msg/CompressedImage", sensor_qos())
        self._writer = self.node.writer(self.cmd_topic, "geometry_msgs/msg/Twist", command_qos())

    def poll(self) -> list[tuple[str, Any, int]]:
        """Samples received since the last poll (DDS samples have the rosbags field names)."""
        alias = self._alias
        self.node.arrived.clear()  # the next joints sample from now on triggers the next tick
        return [(alias.get(t, t), m, s) for t, m, s in self.node.drain()]

    def wait_for_sample(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until a joints sample arrived since the last poll."""
        return bool(self.node.arrived.wait(timeout_s))

    def send(self, v_mps: float) -> None:
        """Publish ``Twist(linear.x = v)``."""
        from panos.runtime.dds import twist

        self._writer.write(twist(self.node.types, v_mps))

    def stop(self) -> None:
        """Publish a zero ``Twist``."""
        self.send(0.0)

    def close(self) -> None:
        """Leave the domain."""
        if self.node is not None:
            self.node.close()


def _require_rclpy() -> Any:
    try:
        import rclpy
    except ImportError as exc:
        raise RuntimeError(
            "the ROS 2 adapter needs rclpy: source a ROS 2 installation (e.g. /opt/ros/humble/setup.bash) "
            "in this shell; PANOS itself never needs ROS"
        ) from exc
    return rclpy


def ros_type(msgtype: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name``."""
    import importlib

    pkg, _, name = msgtype.partition("/msg/")
    if not name:
        pkg, _, name = msgtype.partition("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def make_node(
    controller: ModelController,
    topics: dict[str, str],
    cmd_topic: str = "cmd_vel",
    control_hz: float = 50.0,
    node_name: str = "panos_speed_regulator",
) -> Any:
    """A ``rclpy.node.Node`` that drives ``controller`` (rclpy must be initialised).

    Args:
        controller: the model controller (``async_encode=True`` recommended).
        topics: topic → message type (``pkg/msg/Name``) to subscribe to.
        cmd_topic: where the ``Twist`` goes.
        control_hz: publishing rate.
        node_name: ROS node name.
    """
    rclpy = _require_rclpy()
    from geometry_msgs.msg import Twist
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data

    class RegulatorNode(Node):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__(node_name)
            self._pending: list[tuple[str, Any, int]] = []
            self._t0 = time.monotonic()
            for topic, msgtype in topics.items():
                self.create_subscription(
                    ros_type(msgtype),
                    topic,
                    lambda msg, topic=topic: self._pending.append((topic, msg, time.time_ns())),
                    qos_profile_sensor_data,
                )
            self._pub = self.create_publisher(Twist, cmd_topic, 10)
            controller.reset(None)
            self.create_timer(1.0 / control_hz, self._tick)

        def _tick(self) -> None:
            msgs, self._pending = self._pending, []
            v = controller.command(LiveObservation(time.monotonic() - self._t0, time.time_ns(), msgs))
            twist = Twist()
            twist.linear.x = float(v)
            self._pub.publish(twist)

        def destroy_node(self) -> None:
            twist = Twist()  # leave the robot commanded to stand still
            self._pub.publish(twist)
            controller.close()
            super().destroy_node()

    del rclpy
    return RegulatorNode()


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point: spin the regulator node for a trained run."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--caution", type=float, default=None)
    parser.add_argument("--cmd-topic", default="cmd_vel")
    parser.add_argument("--rate", type=float, default=50.0)
    args = parser.parse_args(argv)
    rclpy = _require_rclpy()
    from panos.data.presets import get_preset
    from panos.runtime.factory import make_model_controller

    controller = make_model_controller(args.run_dir, caution=args.caution, async_encode=True)
    sensors: Any = controller.sensors
    preset = get_preset(sensors.preset.name)
    wanted = set(sensors.topics)  # only what the sensor view consumes (camera + aligned streams)
    topics = {spec.topic: spec.msgtype for spec in preset.streams.values() if spec.topic in wanted}
    rclpy.init()
    node = make_node(controller, topics, args.cmd_topic, args.rate)
    try:
        rclpy.spin(node)
    finally:
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main()
