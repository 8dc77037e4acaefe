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

        self.types = types or DdsTypes()
        config = loopback_config(interface)
        # Cyclone allows one configured Domain per id and process; later nodes share it.
        if config and domain_id not in _DOMAINS:
            _DOMAINS[domain_id] = Domain(domain_id, config)
        self.participant = DomainParticipant(domain_id)
        self._topics: dict[str, Any] = {}
        self._readers: list[Any] = []
        self._writers: dict[str, Any] = {}
        self._queue: deque[Received] = deque(maxlen=10_000)
        self._lock = threading.Lock()
        self.received: dict[str, int] = {}
        self.arrived = threading.Event()
        """Set whenever a sample of a ``trigger`` subscription arrives."""

    def _topic(self, ros_topic: str, msgtype: str) -> Any:
        from cyclonedds.topic import Topic

        key = ros_topic
        if key not in self._topics:
            self._topics[key] = Topic(self.participant, dds_topic(ros_topic), self.types.get(msgtype))
        return self._topics[key]

    def subscribe(
        self,
        ros_topic: str,
        msgtype: str,
        qos: Any | None = None,
        callback: Callable[[Received], None] | None = None,
        trigger: bool = False,
    ) -> None:
        """Queue every sample of ``ros_topic`` with its receive time (or hand it to ``callback``);
        ``trigger``: set :attr:`arrived` on each sample."""
        from cyclonedds.core import Listener
        from cyclonedds.sub import DataReader, InvalidSample

        def on_data(reader: Any) -> None:
            now = time.time_ns()
            for sample in reader.take(N=64):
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
            self._topic(ros_topic, msgtype),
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
