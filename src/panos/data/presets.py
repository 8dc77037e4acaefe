"""Robot presets: which topics carry which streams, with which message types and tolerances.

A preset names every stream the ingest and the runtime read (``camera``, ``joints``, ``feet``,
``odometry``, optional ``command``, ``events``, ``metadata``) and how each one is turned into numbers
(its ``kind``, see :mod:`panos.data.extractors`). The defaults are what the robots' usual drivers
publish; ``--camera-topic`` and a YAML file (stream name → topic, or → a partial stream spec) override
any of them without editing code.

The presets are written out below one by one (no generated table) so that a reader sees every default.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from panos.data.topics import (
    TOPIC_CAMERA,
    TOPIC_CMD,
    TOPIC_EVENTS,
    TOPIC_FEET,
    TOPIC_JOINTS,
    TOPIC_METADATA,
    TOPIC_ODOM,
)

StreamKind = Literal[
    "camera",
    "joint_state",
    "spot_feet_terrain",
    "spot_feet_contact",
    "odometry",
    "twist",
    "go2_lowstate",
    "go2_feet",
    "go2_odometry",
    "events",
    "metadata",
]

#: Stream names whose samples make the proprioception vector or the frame's labels; a frame is kept
#: only when every *required* one of them has a sample inside its tolerance.
ALIGNED_KINDS: frozenset[str] = frozenset(
    {
        "joint_state",
        "spot_feet_terrain",
        "spot_feet_contact",
        "odometry",
        "twist",
        "go2_lowstate",
        "go2_feet",
        "go2_odometry",
    }
)


class PresetError(ValueError):
    """A preset name, override file or stream spec that cannot be used."""


class StreamSpec(BaseModel):
    """One stream: the topic it is read from and how to interpret it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    topic: str
    msgtype: str
    """Expected message type (``pkg/msg/Name``); the camera also accepts the other image type."""
    kind: StreamKind
    tolerance_s: float = Field(default=0.1, gt=0)
    """A sample older than this at the frame's stamp is stale (the frame is dropped if required)."""
    required: bool = True
    """Missing from the bag: error if required, else the stream's columns are NaN."""
    stamp: Literal["header", "log"] = "header"
    """Where the sample time comes from; ``log`` for messages without a header (bag log time)."""


class Preset(BaseModel):
    """Everything ingest and the online view need to know about one robot's logs."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    robot: Literal["spot", "go2"]
    ros2: bool
    """Generation of the driver's message definitions (for the shipped fallback typestore)."""
    spot_flavour: Literal["ros1", "ros2"]
    """``spot_msgs`` FootState layout to register when a bag carries no definitions."""
    streams: dict[str, StreamSpec]
    joint_names: tuple[str, ...]
    """Leg joints in proprio order; JointState names are matched after their last ``/``."""
    foot_names: tuple[str, ...]
    """Feet in the order the driver publishes them."""
    contact_force_threshold: float = 20.0
    """Go2: ``foot_force`` (raw sensor units) above which a foot counts as in contact."""
    velocity_frame: Literal["body", "world"] = "body"
    """Go2: frame of ``SportModeState.velocity`` (rotated into the body frame by the IMU yaw)."""
    odometry_twist_frame: Literal["child", "parent"] = "child"
    """Frame ``nav_msgs/Odometry.twist`` is expressed in. ROS says ``child_frame_id`` (body), but
    both Spot drivers fill it with the API's ``velocity_of_body_in_odom`` (the odom frame), so the
    Spot presets rotate it into the body frame by the pose's orientation."""
    image_size: int = Field(default=224, ge=16, le=2048)
    gap_s: float = Field(default=0.5, gt=0)
    """Consecutive kept frames further apart than this start a new segment (and are reported)."""
    clock_jump_s: float = Field(default=1.0, gt=0)
    """A stream whose stamp-to-log-time offset changes by more than this had a clock jump."""
    max_latency_s: float = Field(default=0.25, ge=0)
    """Ingest waits this long in log time after a frame's stamp before aligning it, so that samples
    stamped before the frame but logged after it are seen (they would have arrived online too)."""
    effort_window_s: float = Field(default=0.5, gt=0)
    history_s: float = Field(default=2.0, gt=0)
    """Samples kept per stream (must cover tolerance, effort window and latency)."""

    def aligned_streams(self) -> dict[str, StreamSpec]:
        """Streams aligned to the camera clock (proprioception, odometry, command)."""
        return {k: s for k, s in self.streams.items() if s.kind in ALIGNED_KINDS}


_SPOT_JOINTS: tuple[str, ...] = tuple(
    f"{leg}_{j}"
    for leg in ("front_left", "front_right", "rear_left", "rear_right")
    for j in ("hip_x", "hip_y", "knee")
)
_GO2_JOINTS: tuple[str, ...] = tuple(
    f"{leg}_{j}_joint" for leg in ("FR", "FL", "RR", "RL") for j in ("hip", "thigh", "calf")
)

SPOT_ROS1 = Preset(
    name="spot_ros1",
    robot="spot",
    ros2=False,
    spot_flavour="ros1",
    streams={
        "camera": StreamSpec(
            topic="/camera/color/image_raw", msgtype="sensor_msgs/msg/Image", kind="camera", tolerance_s=0.5
        ),
        "joints": StreamSpec(
            topic="/spot/joint_states", msgtype="sensor_msgs/msg/JointState", kind="joint_state"
        ),
        # heuristicus spot_ros' FootStateArray has no header: its samples are placed at log time.
        "feet": StreamSpec(
            topic="/spot/status/feet",
            msgtype="spot_msgs/msg/FootStateArray",
            kind="spot_feet_terrain",
            stamp="log",
        ),
        "odometry": StreamSpec(topic="/spot/odometry", msgtype="nav_msgs/msg/Odometry", kind="odometry"),
        "command": StreamSpec(
            topic="/spot/cmd_vel",
            msgtype="geometry_msgs/msg/Twist",
            kind="twist",
            tolerance_s=0.5,
            required=False,
            stamp="log",
        ),
    },
    joint_names=_SPOT_JOINTS,
    odometry_twist_frame="parent",
    foot_names=("FL", "FR", "HL", "HR"),
)

# bdaiinstitute spot_ros2 publishes the same topics under the robot's name, but its FootState has
# only position and contact (slip is estimated) and its camera is the front-left fisheye.
SPOT_ROS2 = SPOT_ROS1.model_copy(
    update={
        "name": "spot_ros2",
        "ros2": True,
        "spot_flavour": "ros2",
        "streams": {
            **SPOT_ROS1.streams,
            "camera": StreamSpec(
                topic="/spot/camera/frontleft/image",
                msgtype="sensor_msgs/msg/Image",
                kind="camera",
                tolerance_s=0.5,
            ),
            "feet": StreamSpec(
                topic="/spot/status/feet",
                msgtype="spot_msgs/msg/FootStateArray",
                kind="spot_feet_contact",
                stamp="log",
            ),
        },
    }
)

GO2 = Preset(
    name="go2",
    robot="go2",
    ros2=True,
    spot_flavour="ros2",
    streams={
        "camera": StreamSpec(
            topic="/camera/image_raw", msgtype="sensor_msgs/msg/Image", kind="camera", tolerance_s=0.5
        ),
        # unitree_go messages carry no std_msgs/Header: every sample is placed at log time.
        "joints": StreamSpec(
            topic="/lowstate",
            msgtype="unitree_go/msg/LowState",
            kind="go2_lowstate",
            tolerance_s=0.05,
            stamp="log",
        ),
        "feet": StreamSpec(
            topic="/sportmodestate",
            msgtype="unitree_go/msg/SportModeState",
            kind="go2_feet",
            tolerance_s=0.1,
            stamp="log",
        ),
        "odometry": StreamSpec(
            topic="/sportmodestate",
            msgtype="unitree_go/msg/SportModeState",
            kind="go2_odometry",
            tolerance_s=0.1,
            stamp="log",
        ),
        "command": StreamSpec(
            topic="/cmd_vel",
            msgtype="geometry_msgs/msg/Twist",
            kind="twist",
            tolerance_s=0.5,
            required=False,
            stamp="log",
        ),
    },
    joint_names=_GO2_JOINTS,
    foot_names=("FR", "FL", "RR", "RL"),
    # Unitree documents SportModeState.position/velocity in the odometry (world) frame.
    velocity_frame="world",
)

SIM = Preset(
    name="sim",
    robot="go2",
    ros2=True,
    # The simulator writes the ROS 1 FootState layout (with TerrainState) into ROS 2 bags.
    spot_flavour="ros1",
    streams={
        "camera": StreamSpec(
            topic=TOPIC_CAMERA,
            msgtype="sensor_msgs/msg/CompressedImage",
            kind="camera",
            tolerance_s=0.5,
        ),
        "joints": StreamSpec(
            topic=TOPIC_JOINTS,
            msgtype="sensor_msgs/msg/JointState",
            kind="joint_state",
            tolerance_s=0.05,
        ),
        "feet": StreamSpec(
            topic=TOPIC_FEET,
            msgtype="spot_msgs/msg/FootStateArray",
            kind="spot_feet_terrain",
            tolerance_s=0.05,
            stamp="log",
        ),
        "odometry": StreamSpec(
            topic=TOPIC_ODOM, msgtype="nav_msgs/msg/Odometry", kind="odometry", tolerance_s=0.05
        ),
        "command": StreamSpec(
            topic=TOPIC_CMD,
            msgtype="geometry_msgs/msg/Twist",
            kind="twist",
            tolerance_s=0.25,
            required=False,
            stamp="log",
        ),
        "events": StreamSpec(
            topic=TOPIC_EVENTS, msgtype="std_msgs/msg/String", kind="events", required=False, stamp="log"
        ),
        "metadata": StreamSpec(
            topic=TOPIC_METADATA, msgtype="std_msgs/msg/String", kind="metadata", required=False, stamp="log"
        ),
    },
    joint_names=_GO2_JOINTS,
    foot_names=("FR", "FL", "RR", "RL"),
    max_latency_s=0.1,
)

#: Every preset by name.
PRESETS: dict[str, Preset] = {
    "spot_ros1": SPOT_ROS1,
    "spot_ros2": SPOT_ROS2,
    "go2": GO2,
    "sim": SIM,
}

#: Defaults for streams an override file may add to a preset that lacks them.
_ADDABLE: dict[str, StreamSpec] = {
    "command": StreamSpec(
        topic="/cmd_vel",
        msgtype="geometry_msgs/msg/Twist",
        kind="twist",
        tolerance_s=0.5,
        required=False,
        stamp="log",
    ),
    "events": StreamSpec(
        topic="/events", msgtype="std_msgs/msg/String", kind="events", required=False, stamp="log"
    ),
    "metadata": StreamSpec(
        topic="/metadata", msgtype="std_msgs/msg/String", kind="metadata", required=False, stamp="log"
    ),
}


def get_preset(name: str) -> Preset:
    """The preset called ``name``."""
    try:
        return PRESETS[name]
    except KeyError:
        raise PresetError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}") from None


def with_overrides(
    preset: Preset,
    camera_topic: str | None = None,
    overrides: dict[str, Any] | None = None,
    image_size: int | None = None,
) -> Preset:
    """A copy of ``preset`` with topics (or whole stream fields) replaced.

    Args:
        preset: the base preset.
        camera_topic: replaces the camera topic.
        overrides: stream name → topic string, or → mapping of :class:`StreamSpec` fields to change.
            Streams the preset lacks may be added if they are ``command``, ``events`` or ``metadata``.
        image_size: replaces the stored image size.
    """
    streams = dict(preset.streams)
    for name, value in (overrides or {}).items():
        base = streams.get(name) or _ADDABLE.get(name)
        if base is None:
            raise PresetError(
                f"stream {name!r} is not in preset {preset.name!r} (streams: {', '.join(streams)}; "
                f"addable: {', '.join(_ADDABLE)})"
            )
        fields = {"topic": value} if isinstance(value, str) else dict(value or {})
        try:
            streams[name] = StreamSpec.model_validate({**base.model_dump(), **fields})
        except ValidationError as exc:
            raise PresetError(f"stream {name!r}: {exc}") from None
    if camera_topic:
        streams["camera"] = streams["camera"].model_copy(update={"topic": camera_topic})
    update: dict[str, Any] = {"streams": streams}
    if image_size is not None:
        update["image_size"] = image_size
    try:
        return Preset.model_validate({**preset.model_dump(), **update})
    except ValidationError as exc:
        raise PresetError(str(exc)) from None


def load_topics_yaml(path: str | Path) -> dict[str, Any]:
    """Read a topics override file: a mapping stream name → topic (or → partial stream spec)."""
    source = Path(path)
    try:
        data = yaml.safe_load(source.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise PresetError(f"{source}: cannot read topics file: {exc}") from None
    if not isinstance(data, dict) or not all(isinstance(k, str) for k in data):
        raise PresetError(f"{source}: expected a mapping stream name -> topic, got {type(data).__name__}")
    return data
