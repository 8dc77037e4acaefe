"""Per-stream extractors: one message in, one flat vector of named floats out.

The same extractor objects serve the offline ingest and the online runtime
(:class:`panos.data.online.OnlineSensors`), so a model never sees features computed two ways.
Extractors that estimate slip keep a little state (the previous foot positions, the slip distance
accumulated since touchdown); the state only depends on the order messages are pushed in, which is
log order in both cases.

Slip estimate (``spot_feet_contact``, ``go2_feet``): a foot's velocity over ground, in the body frame,
is ``v_body + ω × r + ṙ`` (rigid-body kinematics; ``r`` the foot position in the body frame,
``ṙ`` its rate of change, ``v_body`` / ``ω`` the body's linear and angular velocity). For a foot in
stance its horizontal part is the slip velocity; its norm the slip speed. Spot ROS 2 gives only ``r``,
so ``ṙ`` is a finite difference between consecutive messages and is only trusted when the foot was in
contact at both (the touchdown sample would otherwise carry the swing velocity). The Go2 reports
``ṙ`` directly (``foot_speed_body``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from panos.data.presets import Preset, StreamSpec

#: ``latest(stream_name)`` → the newest sample vector of another stream, or None.
LatestFn = Callable[[str], "np.ndarray | None"]

_NAN = float("nan")
#: spot_msgs/FootState.CONTACT_MADE
_CONTACT_MADE = 1
#: Longest interval over which a finite difference of foot positions is trusted.
_MAX_DIFF_DT_S = 0.25


class Extractor(Protocol):
    """Turns one message into a vector of ``len(names)`` floats (NaN where a value is missing)."""

    names: tuple[str, ...]
    units: tuple[str, ...]
    proprio: tuple[bool, ...]
    """Which entries belong to the proprioception vector (odometry and commands do not: they are
    the label and the operator's input, not the robot's sense of the ground)."""

    def __call__(self, msg: Any, stamp_ns: int, latest: LatestFn) -> np.ndarray: ...


def header_stamp_ns(msg: Any) -> int | None:
    """The message's ``header.stamp`` in ns, or None when it has no (or an unset) header."""
    header = getattr(msg, "header", None)
    if header is None:
        return None
    stamp = header.stamp
    value = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return value if value > 0 else None


def sample_stamp_ns(msg: Any, spec: StreamSpec, log_ns: int) -> int:
    """Time of the sample: its header stamp when the spec says so and it has one, else log time."""
    if spec.stamp == "header":
        stamp = header_stamp_ns(msg)
        if stamp is not None:
            return stamp
    return log_ns


def _xyz(vec: Any) -> tuple[float, float, float]:
    return float(vec.x), float(vec.y), float(vec.z)


def _slip_mean(speeds: np.ndarray, valid: np.ndarray, unknown: bool) -> float:
    """Mean slip speed over the valid feet; 0 with no foot on the ground; NaN if it cannot be told."""
    if valid.any():
        return float(speeds[valid].mean())
    return _NAN if unknown else 0.0


class JointStateExtractor:
    """``sensor_msgs/JointState`` → positions, velocities and efforts of the preset's joints.

    Joints are matched by name after the last ``/`` (spot_ros2 prefixes them with the robot name);
    a joint absent from the message, or an empty ``velocity``/``effort`` array, gives NaN.
    """

    def __init__(self, joints: tuple[str, ...]) -> None:
        self.joints = joints
        self.names = (
            *(f"joint_pos/{j}" for j in joints),
            *(f"joint_vel/{j}" for j in joints),
            *(f"joint_effort/{j}" for j in joints),
        )
        n = len(joints)
        self.units = ("rad",) * n + ("rad/s",) * n + ("N*m",) * n
        self.proprio = (True,) * (3 * n)
        self._maps: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray, bool]] = {}
        self._last_names: list[str] | None = None
        self._last_map: tuple[np.ndarray, np.ndarray, bool] | None = None

    def _mapping(self, names: list[str]) -> tuple[np.ndarray, np.ndarray, bool]:
        # Drivers publish the same name list every time: compared as a list (no tuple built per
        # message), the mapping is computed once per distinct list.
        if names == self._last_names and self._last_map is not None:
            return self._last_map
        key = tuple(names)
        got = self._maps.get(key)
        if got is None:
            where = {name.rsplit("/", 1)[-1]: i for i, name in enumerate(names)}
            pairs = [(where[j], k) for k, j in enumerate(self.joints) if j in where]
            src = np.array([p[0] for p in pairs], dtype=np.intp)
            dst = np.array([p[1] for p in pairs], dtype=np.intp)
            # every joint, in the preset's order: the blocks are copied whole, no index arrays
            identity = (
                len(pairs) == len(self.joints) and all(a == b for a, b in pairs) and len(names) == len(pairs)
            )
            got = self._maps[key] = (src, dst, identity)
        self._last_names, self._last_map = list(names), got
        return got

    def __call__(self, msg: Any, stamp_ns: int, latest: LatestFn) -> np.ndarray:
        src, dst, identity = self._mapping(msg.name)
        n = len(self.joints)
        blocks = [np.asarray(values, dtype=np.float64) for values in (msg.position, msg.velocity, msg.effort)]
        if identity and all(len(b) == n for b in blocks):
            return np.concatenate(blocks)
        out = np.full(3 * n, np.nan)
        for block, arr in enumerate(blocks):
            if len(arr) and len(src) and arr.shape[0] > src.max():
                out[block * n + dst] = arr[src]
        return out


def _feet_names(feet: tuple[str, ...], extra: tuple[tuple[str, str], ...]) -> tuple[list[str], list[str]]:
    names: list[str] = []
    units: list[str] = []
    for foot in feet:
        for axis in "xyz":
            names.append(f"foot_pos/{foot}/{axis}")
            units.append("m")
        names.append(f"foot_contact/{foot}")
        units.append("1")
        for field, unit in extra:
            names.append(f"{field}/{foot}")
            units.append(unit)
        for axis in "xyz":
            names.append(f"foot_slip_dist/{foot}/{axis}")
            units.append("m")
        for axis in "xyz":
            names.append(f"foot_slip_vel/{foot}/{axis}")
            units.append("m/s")
    names.append("slip")
    units.append("m/s")
    return names, units


class SpotFeetTerrainExtractor:
    """``spot_msgs/FootStateArray`` with ``TerrainState`` (heuristicus spot_ros, and the simulator).

    Per foot: position in the body frame, contact, ground friction estimate, slip distance and slip
    velocity as the robot reports them; then ``slip``, the mean over feet in contact of
    ‖foot_slip_velocity_rt_frame‖ (the paper's slip: docs/model.md).
    """

    def __init__(self, feet: tuple[str, ...]) -> None:
        self.feet = feet
        names, units = _feet_names(feet, (("foot_mu", "1"),))
        self.names, self.units = tuple(names), tuple(units)
        self.proprio = (True,) * len(names)

    def __call__(self, msg: Any, stamp_ns: int, latest: LatestFn) -> np.ndarray:
        n = len(self.feet)
        states = msg.states[:n]
        per = np.full((n, 11), np.nan)
        if states:  # one array from plain floats: a numpy assignment per foot costs more than the maths
            per[: len(states)] = [
                (
                    *_xyz(state.foot_position_rt_body),
                    1.0 if state.contact == _CONTACT_MADE else 0.0,
                    float(state.terrain.ground_mu_est),
                    *_xyz(state.terrain.foot_slip_distance_rt_frame),
                    *_xyz(state.terrain.foot_slip_velocity_rt_frame),
                )
                for state in states
            ]
        speeds = np.sqrt(np.square(per[:, 8:11]).sum(axis=1))
        valid = per[:, 3] == 1.0
        slip = _slip_mean(speeds, valid, unknown=len(states) == 0)
        return np.append(per.reshape(-1), slip)


class _StanceSlip:
    """Shared state of the slip estimators: slip distance accumulated since each foot's touchdown."""

    def __init__(self, n: int) -> None:
        self.prev_t: int | None = None
        self.prev_pos = np.full((n, 3), np.nan)
        self.prev_contact = np.zeros(n, dtype=bool)
        self.dist = np.zeros((n, 3))

    def step(
        self,
        stamp_ns: int,
        pos: np.ndarray,
        contact: np.ndarray,
        foot_vel_body: np.ndarray | None,
        body: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """Advance by one message.

        Args:
            stamp_ns: sample time.
            pos: (n, 3) foot positions in the body frame.
            contact: (n,) bool.
            foot_vel_body: (n, 3) ``ṙ`` if the driver reports it, else None (finite difference).
            body: ``[vx, vy, vz, wx, wy, wz]`` body velocity in the body frame, or None if unknown.

        Returns:
            ``(slip_vel (n, 3), slip_dist (n, 3), slip)``.
        """
        n = len(contact)
        dt = None if self.prev_t is None else (stamp_ns - self.prev_t) / 1e9
        slip_vel = np.zeros((n, 3))
        valid = np.zeros(n, dtype=bool)
        unknown = body is None
        if foot_vel_body is None:
            if dt is not None and 0 < dt <= _MAX_DIFF_DT_S:
                rdot = (pos - self.prev_pos) / dt
                stance = contact & self.prev_contact
            else:
                rdot, stance = np.zeros((n, 3)), np.zeros(n, dtype=bool)
                unknown = unknown or bool(contact.any())
        else:
            rdot, stance = foot_vel_body, contact.copy()
        if body is not None and stance.any():
            v, w = body[:3], body[3:6]
            ground = v[None, :] + np.cross(w[None, :], pos) + rdot
            slip_vel[:, :2] = ground[:, :2]
            slip_vel[~stance] = 0.0
            valid = stance & np.isfinite(slip_vel).all(axis=1)
        step_dt = dt if dt is not None and 0 < dt <= _MAX_DIFF_DT_S else 0.0
        self.dist[valid] += slip_vel[valid] * step_dt
        self.dist[~contact] = 0.0  # a new stance starts counting from zero
        speeds = np.linalg.norm(slip_vel[:, :2], axis=1)
        slip = _slip_mean(speeds, valid, unknown=unknown and not valid.any())
        self.prev_t, self.prev_pos, self.prev_contact = stamp_ns, pos.copy(), contact.copy()
        return slip_vel, self.dist.copy(), slip


def _pack(
    pos: np.ndarray, contact: np.ndarray, extra: np.ndarray, dist: np.ndarray, vel: np.ndarray, slip: float
) -> np.ndarray:
    per = np.concatenate([pos, contact[:, None].astype(np.float64), extra, dist, vel], axis=1)
    return np.append(per.reshape(-1), slip)


class SpotFeetContactExtractor:
    """``spot_msgs/FootStateArray`` of spot_ros2 (position and contact only) with estimated slip.

    Uses the newest ``odometry`` sample for the body velocity (module doc).
    """

    def __init__(self, feet: tuple[str, ...], odometry_stream: str = "odometry") -> None:
        self.feet = feet
        self.odometry_stream = odometry_stream
        names, units = _feet_names(feet, ())
        self.names, self.units = tuple(names), tuple(units)
        self.proprio = (True,) * len(names)
        self._slip = _StanceSlip(len(feet))

    def __call__(self, msg: Any, stamp_ns: int, latest: LatestFn) -> np.ndarray:
        n = len(self.feet)
        pos = np.full((n, 3), np.nan)
        contact = np.zeros(n, dtype=bool)
        for i, state in enumerate(msg.states[:n]):
            pos[i] = _xyz(state.foot_position_rt_body)
            contact[i] = state.contact == _CONTACT_MADE
        body = latest(self.odometry_stream)
        vel, dist, slip = self._slip.step(stamp_ns, pos, contact, None, body)
        return _pack(pos, contact, np.zeros((n, 0)), dist, vel, slip)


def _go2_body_velocity(msg: Any, frame: str) -> np.ndarray:
    """``[vx, vy, vz, wx, wy, wz]`` in the body frame from a ``SportModeState``."""
    vx, vy, vz = (float(v) for v in msg.velocity[:3])
    if frame == "world":  # rotate the horizontal part by −yaw; pitch/roll are small when walking
        yaw = float(msg.imu_state.rpy[2])
        c, s = math.cos(yaw), math.sin(yaw)
        vx, vy = c * vx + s * vy, -s * vx + c * vy
    gyro = [float(g) for g in msg.imu_state.gyroscope[:3]]
    return np.array([vx, vy, vz, *gyro])


class Go2LowStateExtractor:
    """``unitree_go/LowState`` → the 12 leg motors' q, dq, tau_est and the IMU's gyro and accel."""

    def __init__(self, joints: tuple[str, ...]) -> None:
        self.joints = joints
        n = len(joints)
        imu = tuple(f"imu/gyro_{a}" for a in "xyz") + tuple(f"imu/acc_{a}" for a in "xyz")
        self.names = (
            *(f"joint_pos/{j}" for j in joints),
            *(f"joint_vel/{j}" for j in joints),
            *(f"joint_effort/{j}" for j in joints),
            *imu,
        )
        self.units = ("rad",) * n + ("rad/s",) * n + ("N*m",) * n + ("rad/s",) * 3 + ("m/s^2",) * 3
        self.proprio = (True,) * len(self.names)

    def __call__(self, msg: Any, stamp_ns: int, latest: LatestFn) -> np.ndarray:
        motors = msg.motor_state[: len(self.joints)]
        q = [m.q for m in motors]
        dq = [m.dq for m in motors]
        tau = [m.tau_est for m in motors]
        imu = msg.imu_state
        return np.array([*q, *dq, *tau, *imu.gyroscope[:3], *imu.accelerometer[:3]], dtype=np.float64)


class Go2FeetExtractor:
    """``unitree_go/SportModeState`` → feet positions, contact (``foot_force``), force and slip."""

    def __init__(self, feet: tuple[str, ...], threshold: float, velocity_frame: str) -> None:
        self.feet = feet
        self.threshold = threshold
        self.velocity_frame = velocity_frame
        names, units = _feet_names(feet, (("foot_force", "1"),))
        self.names, self.units = tuple(names), tuple(units)
        self.proprio = (True,) * len(names)
        self._slip = _StanceSlip(len(feet))

    def __call__(self, msg: Any, stamp_ns: int, latest: LatestFn) -> np.ndarray:
        n = len(self.feet)
        pos = np.asarray(msg.foot_position_body, dtype=np.float64)[: 3 * n].reshape(n, 3)
        rdot = np.asarray(msg.foot_speed_body, dtype=np.float64)[: 3 * n].reshape(n, 3)
        force = np.asarray(msg.foot_force, dtype=np.float64)[:n]
        contact = force > self.threshold
        body = _go2_body_velocity(msg, self.velocity_frame)
        vel, dist, slip = self._slip.step(stamp_ns, pos, contact, rdot, body)
        return _pack(pos, contact, force[:, None], dist, vel, slip)


_BODY_NAMES = tuple(f"odom/{k}" for k in ("vx", "vy", "vz", "wx", "wy", "wz"))
_BODY_UNITS = ("m/s",) * 3 + ("rad/s",) * 3


class OdometryExtractor:
    """``nav_msgs/Odometry`` → body-frame twist.

    Args:
        twist_frame: ``child`` when the twist is already in the body frame (ROS convention),
            ``parent`` when it is in the odom frame (the Spot drivers) and must be rotated.
    """

    names: tuple[str, ...] = _BODY_NAMES
    units: tuple[str, ...] = _BODY_UNITS
    proprio: tuple[bool, ...] = (False,) * 6

    def __init__(self, twist_frame: str = "child") -> None:
        self.twist_frame = twist_frame

    def __call__(self, msg: Any, stamp_ns: int, latest: LatestFn) -> np.ndarray:
        twist = msg.twist.twist
        linear, angular = np.array(_xyz(twist.linear)), np.array(_xyz(twist.angular))
        if self.twist_frame == "parent":
            q = msg.pose.pose.orientation
            to_body = _rotation_matrix(float(q.w), float(q.x), float(q.y), float(q.z)).T
            linear, angular = to_body @ linear, to_body @ angular
        return np.concatenate([linear, angular])


def _rotation_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Rotation matrix of a quaternion (normalised first; identity for a zero quaternion)."""
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if norm == 0 or not math.isfinite(norm):
        return np.eye(3)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


class Go2OdometryExtractor:
    """``unitree_go/SportModeState`` → body-frame velocity and the IMU's angular rate."""

    names: tuple[str, ...] = _BODY_NAMES
    units: tuple[str, ...] = _BODY_UNITS
    proprio: tuple[bool, ...] = (False,) * 6

    def __init__(self, velocity_frame: str) -> None:
        self.velocity_frame = velocity_frame

    def __call__(self, msg: Any, stamp_ns: int, latest: LatestFn) -> np.ndarray:
        return _go2_body_velocity(msg, self.velocity_frame)


class TwistExtractor:
    """``geometry_msgs/Twist`` or ``TwistStamped`` (an operator command) → forward and yaw rate."""

    names: tuple[str, ...] = ("cmd/vx", "cmd/wz")
    units: tuple[str, ...] = ("m/s", "rad/s")
    proprio: tuple[bool, ...] = (False, False)

    def __call__(self, msg: Any, stamp_ns: int, latest: LatestFn) -> np.ndarray:
        twist = getattr(msg, "twist", msg)
        return np.array([float(twist.linear.x), float(twist.angular.z)])


def make_extractor(spec: StreamSpec, preset: Preset) -> Extractor:
    """A fresh extractor (with its own state) for one aligned stream of ``preset``."""
    kind = spec.kind
    if kind == "joint_state":
        return JointStateExtractor(preset.joint_names)
    if kind == "spot_feet_terrain":
        return SpotFeetTerrainExtractor(preset.foot_names)
    if kind == "spot_feet_contact":
        return SpotFeetContactExtractor(preset.foot_names)
    if kind == "odometry":
        return OdometryExtractor(preset.odometry_twist_frame)
    if kind == "twist":
        return TwistExtractor()
    if kind == "go2_lowstate":
        return Go2LowStateExtractor(preset.joint_names)
    if kind == "go2_feet":
        return Go2FeetExtractor(preset.foot_names, preset.contact_force_threshold, preset.velocity_frame)
    if kind == "go2_odometry":
        return Go2OdometryExtractor(preset.velocity_frame)
    raise ValueError(f"stream kind {kind!r} has no extractor")


def parse_json_string(msg: Any) -> dict[str, Any] | None:
    """``std_msgs/String`` carrying a JSON object → the object, None if it is not one."""
    try:
        value = json.loads(msg.data)
    except (TypeError, ValueError):
        return None
    return value if isinstance(value, dict) else None
