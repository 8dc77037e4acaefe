"""Small, realistic robot bags with known contents, for the data tests and end-to-end tests.

``write_bag(path, preset, seconds, ...)`` writes a bag as the preset's robot driver would (topics,
message types, rates, header or log-time stamps) with values that make alignment checkable:

- joint ``k`` position = ``t + 0.01 k`` (the sample's own stamp in seconds from the bag start), so an
  aligned row reveals which sample it used; joint effort ``k`` = ``(k + 1) sin(2π·2 t)``
  (the std over 0.5 s is ``(k + 1)/√2``);
- forward speed ``v(t) = v0 + 0.1 t`` (odometry twist, or Go2 SportModeState velocity);
- feet: the first three in contact with slip speeds ``SLIP_SPEEDS`` (m/s, along x), the last in
  swing (its reported slip is large, to prove it is ignored), so the expected raw slip is
  ``mean(SLIP_SPEEDS)`` on every preset: reported directly (spot_ros1, sim), or through foot motion
  (spot_ros2: body-frame position drifting at ``s − v``; go2: ``foot_speed_body``);
- camera frame ``i`` is a solid colour ``(10 i mod 256, 128, 64)``.

Formats: ``ros1`` (``.bag``), ``mcap`` and ``sqlite3`` (ROS 2 directories). Helpers cut bags to make
truncated, unindexed and corrupt ones.
"""

from __future__ import annotations

import io
import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from PIL import Image
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

from panos.data.msgs import make_typestore

Fmt = Literal["ros1", "mcap", "sqlite3"]

T0_NS = 1_700_000_000 * 1_000_000_000
SLIP_SPEEDS = (0.05, 0.10, 0.15)
SWING_SLIP = 1.0
EXPECTED_SLIP = float(np.mean(SLIP_SPEEDS))
CAMERA_LATENCY_NS = 30_000_000
V0 = 0.5

SPOT_JOINTS = tuple(
    f"{leg}_{j}"
    for leg in ("front_left", "front_right", "rear_left", "rear_right")
    for j in ("hip_x", "hip_y", "knee")
)
GO2_JOINTS = tuple(f"{leg}_{j}_joint" for leg in ("FR", "FL", "RR", "RL") for j in ("hip", "thigh", "calf"))

DEFAULT_FMT: dict[str, Fmt] = {"spot_ros1": "ros1", "spot_ros2": "mcap", "go2": "mcap", "sim": "mcap"}


@dataclass
class BagTruth:
    """What was written, for assertions."""

    path: Path
    preset: str
    fmt: Fmt
    camera_stamps_ns: list[int] = field(default_factory=list)
    joint_stamps_ns: list[int] = field(default_factory=list)
    topics: dict[str, int] = field(default_factory=dict)
    falls_ns: list[int] = field(default_factory=list)
    payload_kg: float | None = None


def speed(t: float) -> float:
    """Forward speed written at time ``t`` (s from the bag start)."""
    return V0 + 0.1 * t


def joint_pos(k: int, t: float) -> float:
    """Position of joint ``k`` at ``t``."""
    return t + 0.01 * k


def joint_effort(k: int, t: float) -> float:
    """Effort of joint ``k`` at ``t``."""
    return (k + 1) * math.sin(2 * math.pi * 2 * t)


def frame_colour(i: int) -> tuple[int, int, int]:
    """Colour of camera frame ``i``."""
    return (10 * i) % 256, 128, 64


class _Out:
    """A bag writer of either generation behind one interface."""

    def __init__(self, path: Path, fmt: Fmt, ts: Any, chunk_bytes: int, compress: bool = True) -> None:
        self.fmt, self.ts = fmt, ts
        self.conns: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        if fmt == "ros1":
            self.w: Any = Writer1(path)
            self.w.chunk_threshold = chunk_bytes
        else:
            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer2(path, version=9, storage_plugin=plugin)
            if fmt == "mcap" and compress:  # chunk compression, the ros2 MCAP plugin's default
                self.w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self.w.open()
        self.buffer: list[tuple[int, int, str, str, Any]] = []
        self.seq = 0

    def add(self, topic: str, msgtype: str, log_ns: int, msg: Any) -> None:
        # Buffered and sorted by log time on close: a recorder writes in arrival order.
        self.buffer.append((log_ns, self.seq, topic, msgtype, msg))
        self.seq += 1

    def close(self) -> None:
        self.buffer.sort(key=lambda x: (x[0], x[1]))
        for log_ns, _, topic, msgtype, msg in self.buffer:
            if topic not in self.conns:
                self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts)
            raw = (
                self.ts.serialize_ros1(msg, msgtype)
                if self.fmt == "ros1"
                else self.ts.serialize_cdr(msg, msgtype)
            )
            self.w.write(self.conns[topic], log_ns, raw)
            self.counts[topic] = self.counts.get(topic, 0) + 1
        self.w.close()


class _Msgs:
    """Message constructors for one typestore."""

    def __init__(self, ts: Any) -> None:
        self.ts = ts
        self.T = ts.types
        self.ros1 = "seq" in self.T["std_msgs/msg/Header"].__dataclass_fields__

    def time(self, ns: int) -> Any:
        return self.T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def header(self, ns: int, frame: str = "base_link") -> Any:
        H = self.T["std_msgs/msg/Header"]
        if self.ros1:
            return H(seq=0, stamp=self.time(ns), frame_id=frame)
        return H(stamp=self.time(ns), frame_id=frame)

    def vec(self, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
        return self.T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def point(self, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
        return self.T["geometry_msgs/msg/Point"](x=x, y=y, z=z)

    def joint_state(self, ns: int, names: tuple[str, ...], t: float) -> Any:
        n = len(names)
        return self.T["sensor_msgs/msg/JointState"](
            header=self.header(ns),
            name=list(names),
            position=np.array([joint_pos(k, t) for k in range(n)]),
            velocity=np.array([0.1 * k for k in range(n)], dtype=np.float64),
            effort=np.array([joint_effort(k, t) for k in range(n)]),
        )

    def odometry(self, ns: int, vx: float) -> Any:
        T = self.T
        pose = T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=self.point(),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            covariance=np.zeros(36),
        )
        twist = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=self.vec(vx), angular=self.vec()),
            covariance=np.zeros(36),
        )
        return T["nav_msgs/msg/Odometry"](
            header=self.header(ns, "odom"), child_frame_id="body", pose=pose, twist=twist
        )

    def twist(self, vx: float) -> Any:
        return self.T["geometry_msgs/msg/Twist"](linear=self.vec(vx), angular=self.vec())

    def string(self, text: str) -> Any:
        return self.T["std_msgs/msg/String"](data=text)

    def imu(self, ns: int, acc: tuple[float, float, float]) -> Any:
        T = self.T
        return T["sensor_msgs/msg/Imu"](
            header=self.header(ns, "imu"),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9),
            angular_velocity=self.vec(),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=self.vec(*acc),
            linear_acceleration_covariance=np.zeros(9),
        )

    def raw_image(self, ns: int, rgb: np.ndarray, encoding: str) -> Any:
        h, w = rgb.shape[:2]
        if encoding == "bgr8":
            pixels = rgb[..., ::-1]
        elif encoding == "mono8":
            pixels = rgb[..., :1]
        elif encoding == "rgba8":
            pixels = np.concatenate([rgb, np.full((h, w, 1), 255, np.uint8)], axis=2)
        else:
            pixels = rgb
        ch = pixels.shape[2]
        return self.T["sensor_msgs/msg/Image"](
            header=self.header(ns, "camera"),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=w * ch,
            data=np.ascontiguousarray(pixels).reshape(-1),
        )

    def compressed_image(self, ns: int, rgb: np.ndarray, fmt: str = "jpeg") -> Any:
        sink = io.BytesIO()
        Image.fromarray(rgb).save(sink, format="PNG" if fmt == "png" else "JPEG", quality=90)
        return self.T["sensor_msgs/msg/CompressedImage"](
            header=self.header(ns, "camera"),
            format=fmt,
            data=np.frombuffer(sink.getvalue(), dtype=np.uint8),
        )

    def feet_terrain(self, contact: list[bool], slip: list[float]) -> Any:
        T = self.T
        states = []
        for i, (c, s) in enumerate(zip(contact, slip, strict=True)):
            terrain = T["spot_msgs/msg/TerrainState"](
                ground_mu_est=0.6,
                frame_name="odom",
                foot_slip_distance_rt_frame=self.vec(0.01 * s),
                foot_slip_velocity_rt_frame=self.vec(s),
                ground_contact_normal_rt_frame=self.vec(0.0, 0.0, 1.0),
                visual_surface_ground_penetration_mean=0.0,
                visual_surface_ground_penetration_std=0.0,
            )
            states.append(
                T["spot_msgs/msg/FootState"](
                    foot_position_rt_body=self.point(0.3 - 0.2 * (i // 2), 0.15 - 0.3 * (i % 2), -0.5),
                    contact=1 if c else 2,
                    terrain=terrain,
                )
            )
        return T["spot_msgs/msg/FootStateArray"](states=states)

    def feet_contact(self, positions: list[tuple[float, float, float]], contact: list[bool]) -> Any:
        T = self.T
        states = [
            T["spot_msgs/msg/FootState"](foot_position_rt_body=self.point(*p), contact=1 if c else 2)
            for p, c in zip(positions, contact, strict=True)
        ]
        return T["spot_msgs/msg/FootStateArray"](states=states)

    def go2_imu(self, yaw: float = 0.0) -> Any:
        return self.T["unitree_go/msg/IMUState"](
            quaternion=np.array([1, 0, 0, 0], np.float32),
            gyroscope=np.zeros(3, np.float32),
            accelerometer=np.array([0, 0, 9.81], np.float32),
            rpy=np.array([0, 0, yaw], np.float32),
            temperature=30,
        )

    def go2_lowstate(self, t: float) -> Any:
        T = self.T
        motors = [
            T["unitree_go/msg/MotorState"](
                mode=1,
                q=joint_pos(k, t) if k < 12 else 0.0,
                dq=0.1 * k,
                ddq=0.0,
                tau_est=joint_effort(k, t) if k < 12 else 0.0,
                q_raw=0.0,
                dq_raw=0.0,
                ddq_raw=0.0,
                temperature=40,
                lost=0,
                reserve=np.zeros(2, np.uint32),
            )
            for k in range(20)
        ]
        bms = T["unitree_go/msg/BmsState"](
            version_high=1,
            version_low=0,
            status=0,
            soc=90,
            current=1000,
            cycle=3,
            bq_ntc=np.zeros(2, np.int8),
            mcu_ntc=np.zeros(2, np.int8),
            cell_vol=np.full(15, 3700, np.uint16),
        )
        return T["unitree_go/msg/LowState"](
            head=np.array([0xFE, 0xEF], np.uint8),
            level_flag=0xFF,
            frame_reserve=0,
            sn=np.zeros(2, np.uint32),
            version=np.zeros(2, np.uint32),
            bandwidth=0,
            imu_state=self.go2_imu(),
            motor_state=motors,
            bms_state=bms,
            foot_force=np.zeros(4, np.int16),
            foot_force_est=np.zeros(4, np.int16),
            tick=int(t * 1000),
            wireless_remote=np.zeros(40, np.uint8),
            bit_flag=0,
            adc_reel=0.0,
            temperature_ntc1=30,
            temperature_ntc2=30,
            power_v=28.0,
            power_a=2.0,
            fan_frequency=np.zeros(4, np.uint16),
            reserve=0,
            crc=0,
        )

    def go2_sport(self, ns: int, t: float, yaw: float) -> Any:
        v = speed(t)
        pos = np.array([[0.19, -0.13, -0.3], [0.19, 0.13, -0.3], [-0.19, -0.13, -0.3], [-0.19, 0.13, -0.3]])
        fspeed = np.zeros((4, 3))
        for i, s in enumerate(SLIP_SPEEDS):
            fspeed[i, 0] = s - v  # foot over ground moves at s: body-relative speed s − v
        fspeed[3, 0] = SWING_SLIP
        force = np.array([120, 110, 100, 0], np.int16)
        return self.T["unitree_go/msg/SportModeState"](
            stamp=self.T["unitree_go/msg/TimeSpec"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
            error_code=0,
            imu_state=self.go2_imu(yaw),
            mode=1,
            progress=0.0,
            gait_type=1,
            foot_raise_height=0.08,
            position=np.zeros(3, np.float32),
            body_height=0.3,
            velocity=np.array([v * math.cos(yaw), v * math.sin(yaw), 0.0], np.float32),
            yaw_speed=0.0,
            range_obstacle=np.zeros(4, np.float32),
            foot_force=force,
            foot_position_body=pos.reshape(-1).astype(np.float32),
            foot_speed_body=fspeed.reshape(-1).astype(np.float32),
        )


def _image(i: int, wh: tuple[int, int]) -> np.ndarray:
    w, h = wh
    img = np.empty((h, w, 3), np.uint8)
    img[:] = frame_colour(i)
    return img


def _texture(rng: np.random.Generator, wh: tuple[int, int], grain: int = 4) -> np.ndarray:
    """Terrain-like frame: coarse random texture upsampled, plus fine grain (JPEG ~5–8% of raw with
    the default grain; a grain of 14 gives RealSense-like ~150 kB frames at 640×480)."""
    w, h = wh
    coarse = rng.integers(0, 255, (h // 8 + 1, w // 8 + 1, 3), dtype=np.uint8)
    img = np.repeat(np.repeat(coarse, 8, axis=0), 8, axis=1)[:h, :w].astype(np.int16)
    img += rng.integers(-grain, grain, img.shape, dtype=np.int16)
    return np.clip(img, 0, 255).astype(np.uint8)


def write_bag(
    path: str | Path,
    preset: str,
    seconds: float = 3.0,
    *,
    fmt: Fmt | None = None,
    camera_hz: float | None = None,
    joint_hz: float | None = None,
    feet_hz: float | None = None,
    odom_hz: float | None = None,
    image_wh: tuple[int, int] = (96, 72),
    encoding: str | None = None,
    compressed: bool | None = None,
    command: bool = True,
    imus: bool = False,
    falls_s: tuple[float, ...] = (),
    payload_kg: float | None = None,
    go2_yaw: float = 0.0,
    drop_topics: tuple[str, ...] = (),
    camera_gap_s: tuple[float, float] | None = None,
    chunk_bytes: int = 64 * 1024,
    noise_images: bool = False,
    textured_images: bool = False,
    compress: bool = True,
    grain: int = 4,
    image_pool: int | None = None,
) -> BagTruth:
    """Write a bag for ``preset`` (``spot_ros1``, ``spot_ros2``, ``go2``, ``sim``); see the module doc.

    Args:
        path: ``.bag`` file (ros1) or directory to create (mcap, sqlite3).
        preset: the robot preset whose driver is imitated.
        seconds: length of the recording.
        fmt: bag format; the preset's usual one by default.
        camera_hz / joint_hz / feet_hz / odom_hz: rates (realistic defaults per preset).
        image_wh: camera frame size.
        encoding: raw image encoding (``rgb8``, ``bgr8``, ``mono8``, ``rgba8``); default per preset.
        compressed: write ``<camera>/compressed`` JPEG frames instead of raw ones.
        command: also write the operator's cmd_vel.
        imus: sim only: the five 200 Hz accelerometers.
        falls_s: sim only: times of fall events (each followed by a reset 1 s later).
        payload_kg: sim only: written in ``/sim/metadata``.
        go2_yaw: go2 only: body yaw (world-frame velocity is rotated by it).
        drop_topics: topics not to write (to test missing streams).
        camera_gap_s: ``(start, end)`` seconds without camera frames.
        chunk_bytes: ROS 1 chunk size threshold.
        noise_images: random pixels instead of solid colours (incompressible).
        textured_images: smooth random texture, compressing like a real camera frame (benchmarks).
        compress: zstd chunk compression of MCAP bags (the plugin's default).
        grain: amplitude of the fine grain of textured images (bigger: larger JPEGs).
        image_pool: reuse this many distinct frames in turn (long benchmark bags write fast).
    """
    fmt = fmt or DEFAULT_FMT[preset]
    path = Path(path)
    ros2 = fmt != "ros1"
    flavour = "ros2" if preset == "spot_ros2" else "ros1"
    ts = make_typestore(ros2, flavour)  # type: ignore[arg-type]
    m = _Msgs(ts)
    out = _Out(path, fmt, ts, chunk_bytes, compress)
    truth = BagTruth(path, preset, fmt, payload_kg=payload_kg)
    rng = np.random.default_rng(0)

    rates = {
        "spot_ros1": (15.0, 100.0, 50.0, 50.0),
        "spot_ros2": (15.0, 100.0, 50.0, 50.0),
        "go2": (15.0, 500.0, 100.0, 100.0),
        "sim": (10.0, 50.0, 50.0, 50.0),
    }[preset]
    cam_hz = camera_hz or rates[0]
    j_hz = joint_hz or rates[1]
    f_hz = feet_hz or rates[2]
    o_hz = odom_hz or rates[3]
    if preset == "sim":
        cam_topic = "/sim/camera/image_raw/compressed"
        compressed = True
    else:
        cam_topic = {
            "spot_ros1": "/camera/color/image_raw",
            "spot_ros2": "/spot/camera/frontleft/image",
            "go2": "/camera/image_raw",
        }[preset]
        if compressed:
            cam_topic += "/compressed"
    enc = encoding or {"spot_ros1": "rgb8", "spot_ros2": "rgb8", "go2": "bgr8", "sim": "rgb8"}[preset]

    def add(topic: str, msgtype: str, log_ns: int, msg: Any) -> None:
        if topic not in drop_topics:
            out.add(topic, msgtype, log_ns, msg)

    def ticks(hz: float) -> list[tuple[int, float]]:
        n = int(seconds * hz)
        return [(T0_NS + round(k * 1e9 / hz), k / hz) for k in range(n)]

    # camera
    pool: dict[int, Any] = {}
    for i, (ns, t) in enumerate(ticks(cam_hz)):
        if camera_gap_s and camera_gap_s[0] <= t < camera_gap_s[1]:
            continue
        if image_pool and i % image_pool in pool:
            msg = pool[i % image_pool]
            msg = type(msg)(**{**msg.__dict__, "header": m.header(ns, "camera")})
        else:
            if noise_images:
                img = rng.integers(0, 255, (image_wh[1], image_wh[0], 3), dtype=np.uint8)
            elif textured_images:
                img = _texture(rng, image_wh, grain)
            else:
                img = _image(i, image_wh)
            msg = m.compressed_image(ns, img) if compressed else m.raw_image(ns, img, enc)
            if image_pool:
                pool[i % image_pool] = msg
        add(
            cam_topic,
            "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image",
            ns + CAMERA_LATENCY_NS,
            msg,
        )
        if cam_topic not in drop_topics:
            truth.camera_stamps_ns.append(ns)

    if preset in ("spot_ros1", "spot_ros2", "sim"):
        joints = GO2_JOINTS if preset == "sim" else SPOT_JOINTS
        names = tuple(f"spot/{j}" for j in joints) if preset == "spot_ros2" else joints
        jt = "/sim/joint_states" if preset == "sim" else "/spot/joint_states"
        for ns, t in ticks(j_hz):
            add(jt, "sensor_msgs/msg/JointState", ns + 2_000_000, m.joint_state(ns, names, t))
            truth.joint_stamps_ns.append(ns)
        ot = "/sim/odometry" if preset == "sim" else "/spot/odometry"
        for ns, t in ticks(o_hz):
            add(ot, "nav_msgs/msg/Odometry", ns + 1_000_000, m.odometry(ns, speed(t)))
        ft = "/sim/status/feet" if preset == "sim" else "/spot/status/feet"
        contact = [True, True, True, False]
        for ns, t in ticks(f_hz):
            if preset == "spot_ros2":
                # body-frame x drifts at s − v(t): integrate v(t) = V0 + 0.1 t exactly
                positions = []
                for i in range(4):
                    s = SLIP_SPEEDS[i] if i < 3 else 0.0
                    x = 0.3 - 0.6 * (i // 2) + s * t - (V0 * t + 0.05 * t * t) if i < 3 else 0.1
                    positions.append((x, 0.15 - 0.3 * (i % 2), -0.5))
                msg = m.feet_contact(positions, contact)
            else:
                msg = m.feet_terrain(contact, [*SLIP_SPEEDS, SWING_SLIP])
            add(ft, "spot_msgs/msg/FootStateArray", ns, msg)
        if command:
            ct = "/sim/cmd_vel" if preset == "sim" else "/spot/cmd_vel"
            for ns, _t in ticks(50.0 if preset == "sim" else 20.0):
                add(ct, "geometry_msgs/msg/Twist", ns, m.twist(1.0))
    else:  # go2
        for ns, t in ticks(j_hz):
            add("/lowstate", "unitree_go/msg/LowState", ns, m.go2_lowstate(t))
            truth.joint_stamps_ns.append(ns)
        for ns, t in ticks(f_hz):
            add("/sportmodestate", "unitree_go/msg/SportModeState", ns, m.go2_sport(ns, t, go2_yaw))
        if command:
            for ns, _t in ticks(20.0):
                add("/cmd_vel", "geometry_msgs/msg/Twist", ns, m.twist(1.0))

    if preset == "sim":
        meta = {"robot": "go2", "course": "test", "seed": 0}
        if payload_kg is not None:
            meta["payload_kg"] = payload_kg
        add("/sim/metadata", "std_msgs/msg/String", T0_NS, m.string(json.dumps(meta)))
        add("/sim/events", "std_msgs/msg/String", T0_NS, m.string(json.dumps({"event": "start"})))
        for f in falls_s:
            fall_ns = T0_NS + round(f * 1e9)
            add("/sim/events", "std_msgs/msg/String", fall_ns, m.string(json.dumps({"event": "fall"})))
            add(
                "/sim/events",
                "std_msgs/msg/String",
                fall_ns + 1_000_000_000,
                m.string(json.dumps({"event": "reset"})),
            )
            truth.falls_ns.append(fall_ns)
        if imus:
            for name in ("FR", "FL", "HR", "HL", "HC"):
                for ns, t in ticks(200.0):
                    add(
                        f"/sim/imu/{name}",
                        "sensor_msgs/msg/Imu",
                        ns,
                        m.imu(ns, (math.sin(7 * t), 0.1 * math.cos(3 * t), 9.81)),
                    )
    out.close()
    truth.topics = dict(out.counts)
    return truth


def write_spot_ros1_bag(path: str | Path, seconds: float = 3.0, **kw: Any) -> BagTruth:
    """:func:`write_bag` for ``spot_ros1`` (ROS 1 ``.bag``)."""
    return write_bag(path, "spot_ros1", seconds, **kw)


def write_spot_ros2_bag(path: str | Path, seconds: float = 3.0, **kw: Any) -> BagTruth:
    """:func:`write_bag` for ``spot_ros2`` (ROS 2 MCAP by default)."""
    return write_bag(path, "spot_ros2", seconds, **kw)


def write_go2_bag(path: str | Path, seconds: float = 3.0, **kw: Any) -> BagTruth:
    """:func:`write_bag` for ``go2`` (ROS 2 MCAP by default)."""
    return write_bag(path, "go2", seconds, **kw)


def write_sim_bag(path: str | Path, seconds: float = 3.0, **kw: Any) -> BagTruth:
    """:func:`write_bag` for ``sim`` (ROS 2 MCAP)."""
    return write_bag(path, "sim", seconds, **kw)


# --------------------------------------------------------------------------- damaging bags


def ros1_chunk_offsets(path: str | Path) -> list[tuple[int, int]]:
    """``(start, end)`` byte offsets of every chunk record of a ROS 1 bag."""
    data = Path(path).read_bytes()
    pos = 13
    out = []
    while pos + 4 <= len(data):
        (hlen,) = struct.unpack_from("<I", data, pos)
        header = data[pos + 4 : pos + 4 + hlen]
        (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
        end = pos + 8 + hlen + dlen
        if b"op=\x05" in header:
            out.append((pos, end))
        pos = end
    return out


def truncate_ros1_mid_chunk(path: str | Path, chunk: int = -1) -> int:
    """Cut a ROS 1 bag in the middle of chunk ``chunk``; returns the number of complete chunks left."""
    offsets = ros1_chunk_offsets(path)
    start, end = offsets[chunk]
    data = Path(path).read_bytes()
    Path(path).write_bytes(data[: (start + end) // 2])
    return len([o for o in offsets if o[1] <= (start + end) // 2])


def unindex_ros1(path: str | Path) -> int:
    """Make a bag look like a recording killed after its last chunk: no index, ``index_pos`` 0."""
    offsets = ros1_chunk_offsets(path)
    data = bytearray(Path(path).read_bytes()[: offsets[-1][1]])
    i = data.index(b"index_pos=") + len("index_pos=")
    data[i : i + 8] = b"\0" * 8
    Path(path).write_bytes(bytes(data))
    return len(offsets)


def mcap_file(path: str | Path) -> Path:
    """The ``.mcap`` file of a ROS 2 bag directory written by :func:`write_bag`."""
    p = Path(path)
    return p if p.suffix == ".mcap" else next(p.glob("*.mcap"))


def corrupt_middle(path: str | Path, nbytes: int = 64) -> None:
    """Overwrite ``nbytes`` in the middle of the file with 0xFF."""
    p = Path(path)
    data = bytearray(p.read_bytes())
    mid = len(data) // 2
    data[mid : mid + nbytes] = b"\xff" * nbytes
    p.write_bytes(bytes(data))


# --------------------------------------------------------------------------- trial bags (Table I)


@dataclass
class TrialTruth:
    """Closed-form figures of a trial bag written by :func:`write_trial_bag`."""

    path: Path
    jerk: dict[str, float]
    """IMU name → exact mean jerk magnitude ``A·ω`` (m/s³)."""
    imu_topics: dict[str, str]
    vibration_cost_cm: float
    """Exact vibration cost: mean over legs of ``c_leg / √2`` (cm)."""
    duration_s: float
    speed_m_s: float


#: Default IMUs of a trial bag: name → (amplitude m/s², angular frequency rad/s).
TRIAL_IMUS: dict[str, tuple[float, float]] = {
    "FR": (2.0, 2 * math.pi * 2.0),
    "FL": (1.5, 2 * math.pi * 3.0),
    "HR": (3.0, 2 * math.pi * 1.0),
    "HL": (0.5, 2 * math.pi * 5.0),
    "HC": (1.0, 2 * math.pi * 2.5),
}


def write_trial_bag(
    path: str | Path,
    preset: str = "spot_ros1",
    seconds: float = 4.0,
    *,
    fmt: Fmt | None = None,
    imus: dict[str, tuple[float, float]] | None = None,
    imu_hz: float = 200.0,
    joint_hz: float = 100.0,
    speed_m_s: float = 0.8,
    leg_amplitudes_m: tuple[float, float, float, float] = (0.01, 0.02, 0.015, 0.005),
    imu_gap_s: tuple[str, float, float] | None = None,
    seed: int = 0,
) -> TrialTruth:
    """Write a trial bag whose jerk and vibration cost are known in closed form.

    IMU ``i`` reads ``a(t) = (A cos ωt, A sin ωt, 9.81)``, so ``‖da/dt‖ = A·ω`` at every instant;
    its header stamps are exact while its log times jitter by up to 3 ms (the metric must use the
    stamps). Each leg holds its thigh at a fixed angle and moves its knee so that its hip-to-foot
    extension is exactly ``h0 + c·sin(2π t)``: over whole seconds its std is ``c/√2``. Odometry
    reports a constant forward speed.

    Args:
        path: ``.bag`` (ros1) or a directory (mcap, sqlite3).
        preset: ``spot_ros1``, ``spot_ros2`` or ``sim`` (joint-state robots).
        seconds: length (whole seconds keep the vibration cost exact).
        fmt: bag format; the preset's usual one by default.
        imus: name → (amplitude, angular frequency); :data:`TRIAL_IMUS` by default.
        imu_hz: IMU rate.
        joint_hz: joint-state rate.
        speed_m_s: odometry forward speed.
        leg_amplitudes_m: extension amplitude ``c`` of each leg (m).
        imu_gap_s: ``(imu name, start, end)``: that IMU writes nothing in the interval.
        seed: log-time jitter.
    """
    path = Path(path)
    fmt = fmt or DEFAULT_FMT[preset]
    ros2 = fmt != "ros1"
    flavour = "ros2" if preset == "spot_ros2" else "ros1"
    ts = make_typestore(ros2, flavour)  # type: ignore[arg-type]
    m = _Msgs(ts)
    out = _Out(path, fmt, ts, 64 * 1024)
    rng = np.random.default_rng(seed)
    spec = imus or TRIAL_IMUS
    prefix = "/sim" if preset == "sim" else "/spot"
    topics = {name: f"{prefix}/imu/{name.lower()}" for name in spec}

    def ticks(hz: float) -> list[tuple[int, float]]:
        return [(T0_NS + round(k * 1e9 / hz), k / hz) for k in range(int(seconds * hz) + 1)]

    for name, (amp, omega) in spec.items():
        for ns, t in ticks(imu_hz):
            if imu_gap_s and imu_gap_s[0] == name and imu_gap_s[1] <= t < imu_gap_s[2]:
                continue
            acc = (amp * math.cos(omega * t), amp * math.sin(omega * t), 9.81)
            out.add(topics[name], "sensor_msgs/msg/Imu", ns + int(rng.integers(0, 3_000_000)), m.imu(ns, acc))

    robot = "go2" if preset == "sim" else "spot"
    l1, l2 = (0.213, 0.213) if robot == "go2" else (0.3205, 0.37)
    thigh = 0.8
    joints = GO2_JOINTS if preset == "sim" else SPOT_JOINTS
    names = tuple(f"spot/{j}" for j in joints) if preset == "spot_ros2" else joints
    h0 = l1 * math.cos(thigh) + l2 * math.cos(thigh - 1.5)
    jt = f"{prefix}/joint_states"
    for ns, t in ticks(joint_hz):
        if t >= seconds:  # whole periods only
            continue
        pos = []
        for leg in range(4):
            h = h0 + leg_amplitudes_m[leg] * math.sin(2 * math.pi * t)
            knee = -math.acos((h - l1 * math.cos(thigh)) / l2) - thigh
            pos += [0.0, thigh, knee]
        msg = ts.types["sensor_msgs/msg/JointState"](
            header=m.header(ns),
            name=list(names),
            position=np.array(pos),
            velocity=np.zeros(12),
            effort=np.zeros(12),
        )
        out.add(jt, "sensor_msgs/msg/JointState", ns + 1_000_000, msg)
    for ns, _t in ticks(50.0):
        out.add(f"{prefix}/odometry", "nav_msgs/msg/Odometry", ns + 1_000_000, m.odometry(ns, speed_m_s))
    out.close()
    return TrialTruth(
        path=path,
        jerk={name: amp * omega for name, (amp, omega) in spec.items()},
        imu_topics=topics,
        vibration_cost_cm=100 * float(np.mean(leg_amplitudes_m)) / math.sqrt(2),
        duration_s=seconds,
        speed_m_s=speed_m_s,
    )
