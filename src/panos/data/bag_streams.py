"""What a bag offers before its frames are read: its streams matched to the preset's, and the
falls, resets and metadata of its event streams (they label the frames before them)."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Any

from panos.data.bagio import BagSource
from panos.data.extractors import parse_json_string
from panos.data.ingest_report import IngestError
from panos.data.presets import Preset

_NS = 1_000_000_000


def resolve_streams(preset: Preset, source: BagSource) -> tuple[Preset, list[str]]:
    """Match the preset's topics to the bag's.

    A camera topic ``X`` also matches ``X/compressed`` when only that is in the bag. A missing
    required topic is an :class:`IngestError` that lists the bag's topics; a missing optional one is
    left out (its columns become NaN) with a warning.

    Returns:
        the preset restricted to what the bag has, and the warnings.
    """
    topics = source.topics
    streams = dict(preset.streams)
    notes: list[str] = []
    cam = streams["camera"]
    if cam.topic not in topics and f"{cam.topic}/compressed" in topics:
        streams["camera"] = cam.model_copy(
            update={"topic": f"{cam.topic}/compressed", "msgtype": "sensor_msgs/msg/CompressedImage"}
        )
    listing = ", ".join(f"{t} ({s.msgtype})" for t, s in sorted(topics.items())) or "none"
    for name, spec in list(streams.items()):
        if spec.topic not in topics:
            if spec.required:
                raise IngestError(
                    f"{source.path}: topic {spec.topic} (stream {name!r} of preset {preset.name!r}) is "
                    f"not in the bag; the bag has: {listing}. "
                    "Use --camera-topic or --topics FILE.yaml to map it."
                )
            notes.append(f"optional stream {name!r} ({spec.topic}) not in the bag")
            del streams[name]
            continue
        have = topics[spec.topic].msgtype
        if name == "camera":
            if have not in {"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"}:
                raise IngestError(f"{source.path}: camera topic {spec.topic} carries {have}, not an image")
        elif have != spec.msgtype and not (spec.kind == "twist" and have == "geometry_msgs/msg/TwistStamped"):
            raise IngestError(
                f"{source.path}: topic {spec.topic} (stream {name!r}) carries {have}, preset {preset.name!r} "
                f"expects {spec.msgtype}"
            )
    return preset.model_copy(update={"streams": streams}), notes


@dataclass
class BagEvents:
    """Falls, resets and metadata read before the main pass (they label frames before them)."""

    recorded: bool = False
    falls_ns: list[int] = field(default_factory=list)
    resets_ns: list[int] = field(default_factory=list)
    metadata: dict[str, Any] = field(default_factory=dict)

    def time_to_fall(self, t_ns: int) -> float:
        if not self.recorded:
            return math.nan
        i = bisect.bisect_left(self.falls_ns, t_ns)
        return (self.falls_ns[i] - t_ns) / _NS if i < len(self.falls_ns) else math.inf

    def fallen(self, t_ns: int) -> bool:
        """True between a fall and the next reset: the robot is down, not walking."""
        i = bisect.bisect_right(self.falls_ns, t_ns) - 1
        if i < 0:
            return False
        j = bisect.bisect_right(self.resets_ns, self.falls_ns[i])
        return j >= len(self.resets_ns) or self.resets_ns[j] > t_ns

    def resets_between(self, t0_ns: int, t1_ns: int) -> bool:
        return bisect.bisect_right(self.resets_ns, t1_ns) > bisect.bisect_right(self.resets_ns, t0_ns)


def read_events(source: BagSource, preset: Preset) -> BagEvents:
    out = BagEvents()
    topics = {s.topic: n for n, s in preset.streams.items() if s.kind in ("events", "metadata")}
    if not topics:
        return out
    out.recorded = any(preset.streams[n].kind == "events" for n in topics.values())
    for topic, t, msg in source.messages(list(topics)):
        data = parse_json_string(msg)
        if data is None:
            continue
        if preset.streams[topics[topic]].kind == "metadata":
            out.metadata.update(data)
        elif data.get("event") == "fall":
            out.falls_ns.append(t)
        elif data.get("event") in ("reset", "start"):
            out.resets_ns.append(t)
    out.falls_ns.sort()
    out.resets_ns.sort()
    return out
