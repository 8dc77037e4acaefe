"""CDR bytes of the simulator's fixed-layout messages, packed from arrays.

A recorded second is ~1,200 messages; building a rosbags object for each and running the generic
serializer over it was a third of a collection's CPU. Every stream but the camera and the events
has a fixed layout: its strings (frame ids, joint names) and sequence lengths never change, so its
CDR bytes are one template with the numbers written in at fixed offsets.

The offsets are not written down by hand: :class:`FixedLayout` finds them by serializing a probe
message from :class:`~panos.sim.messages.MessageFactory` (the one place that says what a message
holds) with a distinct marker in every number, and checks its own bytes against the generic
serializer on the first real message of every stream (:class:`TickPacker`); a mismatch raises.
The bag writer's messages are therefore byte for byte those of the generic path (tested).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np

from panos.data.topics import TOPIC_CAMERA, TOPIC_CMD, TOPIC_FEET, TOPIC_JOINTS, TOPIC_ODOM
from panos.sim.messages import (
    IMU_TOPICS,
    MessageFactory,
    StateSnapshot,
    stamp_ns,
)

#: (topic, CDR bytes, stamp_ns): what the bag writer receives.
RawMessage = tuple[str, bytes, int]

_CDR_HEADER = 4  # encapsulation header; CDR alignment counts from after it


def _same(msg: Any) -> Any:
    return msg


class LayoutError(RuntimeError):
    """A message's bytes from its template differ from the generic serializer's."""


class FixedLayout:
    """One message type's CDR template and the offsets of its numbers.

    Args:
        serialize: the generic serializer (rosbags ``serialize_cdr`` for this type).
        build: message object from ``(f64, f32, u8)``: every number the message varies in, in a
            fixed order per kind (float64 leaves, float32 leaves, uint8 leaves such as contact flags).
        n_f64: how many float64 numbers ``build`` places.
        n_f32: how many float32 numbers ``build`` places.
        n_u8: how many uint8 numbers ``build`` places (each takes the values 1 or 2 when probed).
        stamped: the message starts with a ``std_msgs/Header`` whose stamp is written in.
    """

    def __init__(
        self,
        serialize: Callable[[Any], bytes],
        build: Callable[[np.ndarray, np.ndarray, np.ndarray], Any],
        n_f64: int,
        n_f32: int = 0,
        n_u8: int = 0,
        *,
        stamped: bool = True,
    ) -> None:
        self.stamped = stamped
        # Markers: distinct, exact binary fractions, byte patterns no header or string has.
        m64 = -(2.0**990) * (1.0 + np.arange(n_f64) / 128.0)
        m32 = (-(2.0**100) * (1.0 + np.arange(n_f32) / 128.0)).astype(np.float32)
        ones = np.ones(n_u8, dtype=np.uint8)
        template = bytes(serialize(build(m64, m32.astype(np.float64), ones)))
        self.size = len(template)
        self._slots64 = self._find(template, m64, 8)
        self._slots32 = self._find(template, m32, 4)
        bytes_at = []
        for i in range(n_u8):
            flipped = ones.copy()
            flipped[i] = 2
            other = bytes(serialize(build(m64, m32.astype(np.float64), flipped)))
            diff = [j for j in range(self.size) if template[j] != other[j]]
            if len(diff) != 1:
                raise LayoutError(f"uint8 number {i} of the probe message changes {len(diff)} bytes")
            bytes_at.append(diff[0])
        self._bytes_at = np.array(bytes_at, dtype=np.intp)
        self._template = np.frombuffer(template, dtype=np.uint8).copy()
        self._split()

    @staticmethod
    def _find(template: bytes, markers: np.ndarray, width: int) -> np.ndarray:
        slots = []
        for i, m in enumerate(markers):
            pos = template.find(m.tobytes())
            if pos < 0 or (pos - _CDR_HEADER) % width or template.find(m.tobytes(), pos + 1) >= 0:
                raise LayoutError(f"number {i} of the probe message is not one aligned {8 * width}-bit float")
            slots.append((pos - _CDR_HEADER) // width)
        return np.array(slots, dtype=np.intp)

    def _split(self) -> None:
        # The message as head (the encapsulation header) + a float64 body + tail: every number,
        # the stamp included, lies in the body, which is written through typed views of one array.
        t = self._template.tobytes()
        n = (self.size - _CDR_HEADER) // 8
        self._head, self._tail = t[:_CDR_HEADER], t[_CDR_HEADER + 8 * n :]
        self._body = np.frombuffer(t[_CDR_HEADER : _CDR_HEADER + 8 * n], dtype="<f8").copy()
        if len(self._bytes_at) and self._bytes_at.max() >= _CDR_HEADER + 8 * n:
            raise LayoutError("a uint8 number lies in the message's tail")

    def pack(
        self,
        f64: np.ndarray,
        f32: np.ndarray | None = None,
        u8: np.ndarray | None = None,
        ns: int | None = None,
    ) -> bytes:
        """The bytes of one message."""
        return self.pack_many(
            f64[None],
            None if f32 is None else f32[None],
            None if u8 is None else u8[None],
            None if ns is None else [ns],
        )[0]

    def pack_many(
        self,
        f64: np.ndarray,
        f32: np.ndarray | None = None,
        u8: np.ndarray | None = None,
        stamps_ns: list[int] | None = None,
    ) -> list[bytes]:
        """The bytes of ``len(f64)`` messages: one row of numbers (and stamp) per message."""
        n = len(f64)
        body = np.empty((n, len(self._body)), dtype="<f8")
        body[:] = self._body
        body[:, self._slots64] = f64
        if f32 is not None and len(self._slots32):
            body.view("<f4")[:, self._slots32] = np.asarray(f32, dtype=np.float64).astype(np.float32)
        if u8 is not None and len(self._bytes_at):
            body.view(np.uint8)[:, self._bytes_at - _CDR_HEADER] = u8
        if self.stamped:
            if stamps_ns is None:
                raise ValueError("a stamped layout needs stamps_ns")
            sec, nsec = zip(*(divmod(ns, 1_000_000_000) for ns in stamps_ns), strict=True)
            body.view("<i4")[:, 0] = sec
            body.view("<u4")[:, 1] = nsec
        blob = body.tobytes()
        size, head, tail = 8 * len(self._body), self._head, self._tail
        return [head + blob[i * size : (i + 1) * size] + tail for i in range(n)]


def _snapshot(floats: np.ndarray, t_s: float = 0.0) -> StateSnapshot:
    return StateSnapshot(
        t_s=t_s,
        position=floats[0:3],
        quat_wxyz=floats[3:7],
        lin_vel_body=floats[7:10],
        ang_vel_body=floats[10:13],
        joint_pos=floats[13:25],
        joint_vel=floats[25:37],
        joint_effort=floats[37:49],
    )


def snapshot_floats(s: StateSnapshot) -> np.ndarray:
    """A snapshot's numbers in the order the joint and odometry layouts take them (49,)."""
    return np.concatenate(
        [s.position, s.quat_wxyz, s.lin_vel_body, s.ang_vel_body, s.joint_pos, s.joint_vel, s.joint_effort]
    )


class TickPacker:
    """The :class:`~panos.sim.messages.MessageFactory` interface, giving CDR bytes instead of objects.

    :meth:`panos.sim.session.TickRecord.emit` drives either one, so the bag's bytes and the
    controller's objects come from one description of a tick. The first message of every stream
    is also serialized the generic way and compared (:class:`LayoutError` on a difference).
    """

    def __init__(self, factory: MessageFactory) -> None:
        self.factory = factory
        store = factory.typestore

        def serializer(msgtype: str) -> Callable[[Any], bytes]:
            return lambda msg: bytes(store.serialize_cdr(msg, msgtype))

        self._serialize = {
            "sensor_msgs/msg/Imu": serializer("sensor_msgs/msg/Imu"),
            "sensor_msgs/msg/JointState": serializer("sensor_msgs/msg/JointState"),
            "spot_msgs/msg/FootStateArray": serializer("spot_msgs/msg/FootStateArray"),
            "nav_msgs/msg/Odometry": serializer("nav_msgs/msg/Odometry"),
            "geometry_msgs/msg/Twist": serializer("geometry_msgs/msg/Twist"),
        }
        f = factory

        def imu_probe(index: int) -> Callable[[np.ndarray, np.ndarray, np.ndarray], Any]:
            def build(v: np.ndarray, _f32: np.ndarray, _u8: np.ndarray) -> Any:
                return f.imu_block(np.zeros(1), v.reshape(1, 1, 3).repeat(len(IMU_TOPICS), 1))[index][1]

            return build

        self._imu = {
            topic: FixedLayout(self._serialize["sensor_msgs/msg/Imu"], imu_probe(i), 3)
            for i, topic in enumerate(IMU_TOPICS.values())
        }
        self._joints = FixedLayout(
            self._serialize["sensor_msgs/msg/JointState"],
            lambda v, _f, _b: f.joints(_snapshot(np.concatenate([np.zeros(13), v])))[1],
            36,
        )
        self._odom = FixedLayout(
            self._serialize["nav_msgs/msg/Odometry"],
            lambda v, _f, _b: f.odometry(_snapshot(np.concatenate([v, np.zeros(36)])))[1],
            13,
        )
        self._feet = FixedLayout(
            self._serialize["spot_msgs/msg/FootStateArray"],
            lambda v, mu, b: f.feet(
                0.0, b == 1, v[0:12].reshape(4, 3), v[12:24].reshape(4, 3), v[24:36].reshape(4, 3), mu
            )[1],
            36,
            4,
            4,
            stamped=False,
        )
        self._cmd = FixedLayout(
            self._serialize["geometry_msgs/msg/Twist"],
            lambda v, _f, _b: f.command(v[0], v[1], v[2], 0)[1],
            3,
            stamped=False,
        )
        self._checked: set[str] = set()

    def _check(self, topic: str, data: bytes, message: Callable[[], Any]) -> bytes:
        if topic not in self._checked:
            msg = message()
            ref = self._serialize[msg.__msgtype__](msg) if msg.__msgtype__ in self._serialize else b""
            if ref != data:
                raise LayoutError(f"{topic}: template bytes differ from the generic serializer's")
            self._checked.add(topic)
        return data

    # --- the MessageFactory interface ----------------------------------------------------
    def string(self, topic: str, payload: dict[str, Any], ns: int) -> RawMessage:
        """A JSON std_msgs/String (rare: the generic serializer)."""
        t, msg, ns = self.factory.string(topic, payload, ns)
        return (t, bytes(self.factory.typestore.serialize_cdr(msg, msg.__msgtype__)), ns)

    def command(self, vx: float, vy: float, wz: float, ns: int) -> RawMessage:
        """The velocity command."""
        data = self._cmd.pack(np.array([vx, vy, wz], dtype=np.float64))
        return (TOPIC_CMD, self._check(TOPIC_CMD, data, lambda: self.factory.command(vx, vy, wz, ns)[1]), ns)

    def imu_block(self, t_s: np.ndarray, acc: np.ndarray) -> list[RawMessage]:
        """Accelerometer samples (n,) × (n, 5, 3), in the factory's order (time, then IMU)."""
        stamps = [stamp_ns(float(t)) for t in t_s]
        names = list(IMU_TOPICS)
        per_imu = [
            self._imu[IMU_TOPICS[name]].pack_many(acc[:, i, :], None, None, stamps)
            for i, name in enumerate(names)
        ]
        out: list[RawMessage] = []
        for k, ns in enumerate(stamps):
            for i, name in enumerate(names):
                out.append((IMU_TOPICS[name], per_imu[i][k], ns))
        topic0 = IMU_TOPICS[names[0]]
        if topic0 not in self._checked and out:
            ref = self.factory.imu_block(t_s[:1], acc[:1])
            for (topic, data, _), (_, ref_msg, _) in zip(out, ref, strict=False):
                self._check(topic, data, functools.partial(_same, ref_msg))
        return out

    def joints(self, s: StateSnapshot) -> RawMessage:
        """sensor_msgs/JointState."""
        ns = stamp_ns(s.t_s)
        data = self._joints.pack(np.concatenate([s.joint_pos, s.joint_vel, s.joint_effort]), ns=ns)
        return (TOPIC_JOINTS, self._check(TOPIC_JOINTS, data, lambda: self.factory.joints(s)[1]), ns)

    def odometry(self, s: StateSnapshot) -> RawMessage:
        """nav_msgs/Odometry."""
        ns = stamp_ns(s.t_s)
        data = self._odom.pack(
            np.concatenate([s.position, s.quat_wxyz, s.lin_vel_body, s.ang_vel_body]), ns=ns
        )
        return (TOPIC_ODOM, self._check(TOPIC_ODOM, data, lambda: self.factory.odometry(s)[1]), ns)

    def feet(
        self,
        t_s: float,
        contact: np.ndarray,
        pos_body: np.ndarray,
        slip_velocity: np.ndarray,
        slip_distance: np.ndarray,
        ground_mu: np.ndarray,
    ) -> RawMessage:
        """spot_msgs/FootStateArray."""
        floats = np.concatenate([pos_body.reshape(-1), slip_velocity.reshape(-1), slip_distance.reshape(-1)])
        flags = np.where(contact, 1, 2).astype(np.uint8)
        data = self._feet.pack(floats, np.asarray(ground_mu, dtype=np.float64), flags)
        return (
            TOPIC_FEET,
            self._check(
                TOPIC_FEET,
                data,
                lambda: self.factory.feet(t_s, contact, pos_body, slip_velocity, slip_distance, ground_mu)[1],
            ),
            stamp_ns(t_s),
        )

    def image(self, jpeg: bytes, t_s: float) -> RawMessage:
        """sensor_msgs/CompressedImage (variable length: the generic serializer)."""
        _, msg, ns = self.factory.image(jpeg, t_s)
        return (TOPIC_CAMERA, bytes(self.factory.typestore.serialize_cdr(msg, msg.__msgtype__)), ns)
