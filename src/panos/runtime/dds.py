"""ROS 2 over DDS without a ROS install: ``cyclonedds`` types and QoS with the ROS 2 wire conventions.

``rmw_cyclonedds_cpp`` (the ROS 2 middleware over Cyclone DDS) maps a ROS topic ``/a/b`` to the DDS
topic ``rt/a/b`` and a message type ``pkg/msg/Name`` to the IDL struct ``pkg::msg::dds_::Name_``
with the message's fields in order, encoded as XCDR1 little endian. This module builds those IDL
structs at run time from the message definitions of a ``rosbags`` typestore (the one ingest already
uses, with the project's ``spot_msgs`` and ``unitree_go`` definitions), so every message a preset
reads can be received from, and published to, ROS 2 nodes with no generated code and no ROS.

QoS follows ROS 2's profiles: ``sensor_data`` (best effort, keep last 5, volatile) for sensor
inputs, the default profile (reliable, keep last 10, volatile) for ``cmd_vel``.

The DDS domain is created with an explicit configuration: ``interface`` pins the network interface
(``lo`` keeps all traffic on loopback, as the tests do); without one, ``CYCLONEDDS_URI`` or Cyclone's
own choice applies.
"""

from __future__ import annotations

import threading
import time
import types as pytypes
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from panos.runtime.extras import require

#: Configured DDS domains of this process, by id (kept alive while the process runs).
_DOMAINS: dict[int, Any] = {}

#: Sample as the runtime receives it: (ROS topic, message, receive time ns).
Received = tuple[str, Any, int]

_BASE = {
    "bool": "bool",
    "byte": "byte",
    "char": "uint8",
    "int8": "int8",
    "uint8": "uint8",
    "int16": "int16",
    "uint16": "uint16",
    "int32": "int32",
    "uint32": "uint32",
    "int64": "int64",
    "uint64": "uint64",
    "float32": "float32",
    "float64": "float64",
}


def dds_topic(ros_topic: str) -> str:
    """``/spot/odometry`` → ``rt/spot/odometry`` (rmw_cyclonedds_cpp's topic prefix)."""
    return "rt/" + ros_topic.lstrip("/")


def dds_typename(msgtype: str) -> str:
    """``geometry_msgs/msg/Twist`` → ``geometry_msgs::msg::dds_::Twist_``."""
    pkg, _, name = msgtype.partition("/msg/")
    if not name:
        pkg, _, name = msgtype.partition("/")
    return f"{pkg}::msg::dds_::{name}_"


def loopback_config(interface: str | None) -> str | None:
    """A Cyclone DDS configuration pinning ``interface`` (None: no explicit configuration)."""
    if not interface:
        return None
    return (
        '<CycloneDDS><Domain Id="any"><General><Interfaces>'
        f'<NetworkInterface name="{interface}"/>'
        "</Interfaces></General></Domain></CycloneDDS>"
    )


def network_interfaces() -> list[str]:
    """Names of this machine's network interfaces (``lo``, ``eth0``, …), sorted."""
    import socket

    try:
        return sorted(name for _, name in socket.if_nameindex())
    except OSError:  # no interface table on this platform: nothing to check against
        return []


def check_interface(interface: str | None) -> None:
    """Refuse an ``--interface`` this machine does not have, naming the ones it has.

    An IP address is passed through (Cyclone DDS also takes an interface by address).

    Raises:
        ValueError: the interface does not exist.
    """
    if not interface:
        return
    import ipaddress

    try:
        ipaddress.ip_address(interface)
        return
    except ValueError:
        pass
    names = network_interfaces()
    if names and interface not in names:
        raise ValueError(
            f"--interface {interface}: no such network interface on this machine; it has: "
            f"{', '.join(names)} (give the one connected to the robot; lo for loopback)"
        )


#: The Unitree SDK's own IDL of the Go2's state (``unitree_sdk2py.idl.unitree_go.msg.dds_``, what
#: the robot and the SDK publish), as message definitions. Same type names as the ``unitree_go``
#: package of unitree_ros2 that ingest reads, but temperatures are ``uint8`` there (``int8`` here)
#: and ``SportModeState_`` ends in ``path_point[10]``. With XTypes type information on both sides
#: DDS refuses to pair a reader of one with a writer of the other, so the ROS 2 link reads these
#: topics with both (the fields the extractors read are the same in both).
UNITREE_SDK_MSGS: dict[str, str] = {
    "TimeSpec": "int32 sec\nuint32 nanosec\n",
    "IMUState": (
        "float32[4] quaternion\nfloat32[3] gyroscope\nfloat32[3] accelerometer\nfloat32[3] rpy\n"
        "uint8 temperature\n"
    ),
    "MotorState": (
        "uint8 mode\nfloat32 q\nfloat32 dq\nfloat32 ddq\nfloat32 tau_est\nfloat32 q_raw\n"
        "float32 dq_raw\nfloat32 ddq_raw\nuint8 temperature\nuint32 lost\nuint32[2] reserve\n"
    ),
    "BmsState": (
        "uint8 version_high\nuint8 version_low\nuint8 status\nuint8 soc\nint32 current\n"
        "uint16 cycle\nuint8[2] bq_ntc\nuint8[2] mcu_ntc\nuint16[15] cell_vol\n"
    ),
    "LowState": (
        "uint8[2] head\nuint8 level_flag\nuint8 frame_reserve\nuint32[2] sn\nuint32[2] version\n"
        "uint16 bandwidth\nIMUState imu_state\nMotorState[20] motor_state\nBmsState bms_state\n"
        "int16[4] foot_force\nint16[4] foot_force_est\nuint32 tick\nuint8[40] wireless_remote\n"
        "uint8 bit_flag\nfloat32 adc_reel\nuint8 temperature_ntc1\nuint8 temperature_ntc2\n"
        "float32 power_v\nfloat32 power_a\nuint16[4] fan_frequency\nuint32 reserve\nuint32 crc\n"
    ),
    "PathPoint": (
        "float32 t_from_start\nfloat32 x\nfloat32 y\nfloat32 yaw\nfloat32 vx\nfloat32 vy\nfloat32 vyaw\n"
    ),
    "SportModeState": (
        "TimeSpec stamp\nuint32 error_code\nIMUState imu_state\nuint8 mode\nfloat32 progress\n"
        "uint8 gait_type\nfloat32 foot_raise_height\nfloat32[3] position\nfloat32 body_height\n"
        "float32[3] velocity\nfloat32 yaw_speed\nfloat32[4] range_obstacle\nint16[4] foot_force\n"
        "float32[12] foot_position_body\nfloat32[12] foot_speed_body\nPathPoint[10] path_point\n"
    ),
}

#: Message types a ROS 2 link also reads with another wire definition (see :data:`UNITREE_SDK_MSGS`).
WIRE_VARIANTS: tuple[str, ...] = ("unitree_go/msg/LowState", "unitree_go/msg/SportModeState")


def unitree_sdk_typestore() -> Any:
    """A ROS 2 typestore whose ``unitree_go`` types are the Unitree SDK's definitions."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in UNITREE_SDK_MSGS.items():
        types.update(get_types_from_msg(text, f"unitree_go/msg/{name}"))
    store.register(types)
    return store


class DdsTypes:
    """IDL structs for ROS 2 message types, built from a ``rosbags`` typestore.

    Args:
        typestore: where the message definitions come from (default: the project's ROS 2 store
            with the ROS 1 ``spot_msgs`` layout, the one the ``sim`` and ``spot_ros1`` presets use).
    """

    def __init__(self, typestore: Any | None = None) -> None:
        require("cyclonedds", "ros2")
        if typestore is None:
            from panos.data.msgs import make_typestore

            typestore = make_typestore(ros2=True, spot_flavour="ros1")
        self.typestore = typestore
        self._classes: dict[str, type] = {}

    def get(self, msgtype: str) -> type:
        """The IDL struct of ``msgtype`` (``pkg/msg/Name``), built once."""
        msgtype = _normalise(msgtype)
        cls = self._classes.get(msgtype)
        if cls is not None:
            return cls
        from cyclonedds.idl import IdlStruct

        try:
            _, fields = self.typestore.fielddefs[msgtype]
        except KeyError:
            raise KeyError(f"no message definition for {msgtype!r} (known to the typestore: none)") from None
        annotations = {name: self._field_type(desc) for name, desc in fields}
        name = msgtype.rsplit("/", 1)[-1] + "_"
        body: dict[str, Any] = {"__annotations__": annotations, "__module__": __name__}
        created = pytypes.new_class(
            name, (IdlStruct,), {"typename": dds_typename(msgtype)}, lambda ns: ns.update(body)
        )
        cls = dataclass(created)
        self._classes[msgtype] = cls
        return cls

    def _field_type(self, desc: tuple[Any, Any]) -> Any:
        import cyclonedds.idl.types as t

        kind, arg = desc
        kind_name = getattr(kind, "name", str(kind))
        if kind_name == "BASE":
            base, bound = arg
            if base == "string":
                return t.bounded_str[bound] if bound else str  # type: ignore[misc]
            return getattr(t, _BASE[base]) if _BASE[base] != "bool" else bool
        if kind_name == "NAME":
            return self.get(arg)
        sub, size = arg
        inner = self._field_type(sub)
        if kind_name == "ARRAY":
            return t.array[inner, size]  # type: ignore[misc]
        return t.sequence[inner, size] if size else t.sequence[inner]  # type: ignore[misc]

    def to_dds(self, msg: Any, msgtype: str) -> Any:
        """A rosbags message → the DDS sample of the same type (numpy arrays become lists)."""
        msgtype = _normalise(msgtype)
        cls = self.get(msgtype)
        _, fields = self.typestore.fielddefs[msgtype]
        values = {}
        for name, desc in fields:
            values[name] = self._value(getattr(msg, name), desc)
        return cls(**values)

    def _value(self, value: Any, desc: tuple[Any, Any]) -> Any:
        kind, arg = desc
        kind_name = getattr(kind, "name", str(kind))
        if kind_name == "BASE":
            return value
        if kind_name == "NAME":
            return self.to_dds(value, arg)
        sub = arg[0]
        if getattr(sub[0], "name", "") == "NAME":
            return [self.to_dds(v, sub[1]) for v in value]
        if kind_name == "SEQUENCE" and sub[1][0] in ("uint8", "byte", "char"):
            return np.asarray(value, dtype=np.uint8).tobytes()  # image data: bytes serialise fastest
        return np.asarray(value).tolist()


def _normalise(msgtype: str) -> str:
    if "/msg/" in msgtype:
        return msgtype
    pkg, _, name = msgtype.partition("/")
    return f"{pkg}/msg/{name}"


def sensor_qos() -> Any:
    """ROS 2 ``qos_profile_sensor_data``: best effort, keep last 5, volatile."""
    from cyclonedds.core import Policy, Qos

    return Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5), Policy.Durability.Volatile)


def command_qos() -> Any:
    """ROS 2's default profile, used for ``cmd_vel``: reliable, keep last 10, volatile."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.util import duration

    return Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.History.KeepLast(10),
        Policy.Durability.Volatile,
    )


class DdsNode:
    """One DDS participant speaking ROS 2 topics: listeners that queue samples, writers.

    Args:
        domain_id: ``ROS_DOMAIN_ID``.
        interface: network interface to pin (``lo`` for loopback only).
        types: the IDL structs (shared between nodes of a process).
    """

    def __init__(
        self, domain_id: int = 0, interface: str | None = None, types: DdsTypes | None = None
    ) -> None:
        require("cyclonedds", "ros2")
        from cyclonedds.domain import Domain, DomainParticipant

        check_interface(interface)
        self.types = types or DdsTypes()
        config = loopback_config(interface)
        # Cyclone allows one configured Domain per id and process; later nodes share it.
        try:
            if config and domain_id not in _DOMAINS:
                _DOMAINS[domain_id] = Domain(domain_id, config)
            self.participant = DomainParticipant(domain_id)
        except Exception as exc:  # cyclonedds raises DDSException "Non specific error"
            where = f"interface {interface}" if interface else "CYCLONEDDS_URI or the default interface"
            raise ConnectionError(
                f"cannot join DDS domain {domain_id} on {where}: {exc}; check --interface, "
                "--domain-id and CYCLONEDDS_URI"
            ) from None
        self._topics: dict[tuple[str, int], Any] = {}
        self._readers: list[Any] = []
        self._writers: dict[str, Any] = {}
        self._queue: deque[Received] = deque(maxlen=10_000)
        self._lock = threading.Lock()
        self.received: dict[str, int] = {}
        self._source: dict[str, tuple[str, int]] = {}
        """Per topic, the (type, definitions) whose reader delivered first and is read from."""
        self.arrived = threading.Event()
        """Set whenever a sample of a ``trigger`` subscription arrives."""

    def _topic(self, ros_topic: str, msgtype: str, types: DdsTypes | None = None) -> Any:
        from cyclonedds.topic import Topic

        types = types or self.types
        key = (ros_topic, id(types))
        if key not in self._topics:
            self._topics[key] = Topic(self.participant, dds_topic(ros_topic), types.get(msgtype))
        return self._topics[key]

    def subscribe(
        self,
        ros_topic: str,
        msgtype: str,
        qos: Any | None = None,
        callback: Callable[[Received], None] | None = None,
        trigger: bool = False,
        types: DdsTypes | None = None,
    ) -> None:
        """Queue every sample of ``ros_topic`` with its receive time (or hand it to ``callback``).

        Args:
            ros_topic: the ROS topic (``rt/`` is prepended on the wire).
            msgtype: its message type, ``pkg/msg/Name``.
            qos: reader QoS (default: sensor data).
            callback: receives each sample instead of the queue.
            trigger: set :attr:`arrived` on each sample.
            types: where ``msgtype``'s definition comes from (default: the node's). Subscribing to
                one topic with two definitions reads from writers of either; the topic's samples
                then come from the first reader that delivers (a writer without type information,
                matched by type name by both, is not read twice).
        """
        from cyclonedds.core import Listener
        from cyclonedds.sub import DataReader, InvalidSample

        source = (msgtype, id(types or self.types))

        def on_data(reader: Any) -> None:
            now = time.time_ns()
            try:
                samples = reader.take(N=64)
            except Exception:  # bytes of another definition that do not decode: not this reader's
                return
            owner = self._source.setdefault(ros_topic, source)
            if owner != source:
                return
            for sample in samples:
                if isinstance(sample, InvalidSample):
                    continue  # a writer went away (dispose/unregister), not data
                item = (ros_topic, sample, now)
                with self._lock:
                    self.received[ros_topic] = self.received.get(ros_topic, 0) + 1
                if callback is not None:
                    callback(item)
                else:
                    self._queue.append(item)
                if trigger:
                    self.arrived.set()

        reader = DataReader(
            self.participant,
            self._topic(ros_topic, msgtype, types),
            qos=qos or sensor_qos(),
            listener=Listener(on_data_available=on_data),
        )
        self._readers.append(reader)

    def writer(self, ros_topic: str, msgtype: str, qos: Any | None = None) -> Any:
        """A DataWriter for ``ros_topic`` (created once)."""
        from cyclonedds.pub import DataWriter

        if ros_topic not in self._writers:
            self._writers[ros_topic] = DataWriter(
                self.participant, self._topic(ros_topic, msgtype), qos=qos or sensor_qos()
            )
        return self._writers[ros_topic]

    def drain(self) -> list[Received]:
        """Every queued sample since the last call, in arrival order."""
        out: list[Received] = []
        while True:
            try:
                out.append(self._queue.popleft())
            except IndexError:
                return out

    def close(self) -> None:
        """Delete readers and writers (the participant goes with the object)."""
        self._readers.clear()
        self._writers.clear()


def twist(types: DdsTypes, vx: float) -> Any:
    """A ``geometry_msgs/Twist`` sample: forward speed ``vx``, everything else 0."""
    vec = types.get("geometry_msgs/msg/Vector3")
    return types.get("geometry_msgs/msg/Twist")(
        linear=vec(x=float(vx), y=0.0, z=0.0), angular=vec(0.0, 0.0, 0.0)
    )


def topics_for(pairs: Iterable[tuple[str, str]]) -> dict[str, str]:
    """``{topic: msgtype}`` from pairs, first type wins (a preset may list a topic twice)."""
    out: dict[str, str] = {}
    for topic, msgtype in pairs:
        out.setdefault(topic, msgtype)
    return out
