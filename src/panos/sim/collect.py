"""Teleop-style data collection into a ROS 2 MCAP bag (``panos sim collect``).

A simulated operator drives the robot down the course: a forward speed drawn at random from the
speed range and held for a random span (2-6 s), slewed like the Go2 driver, with steering that keeps
the robot on the course. A fall is recorded as an event and the robot is reset a few metres back; at
the course end it restarts from the beginning (a new lap), so any duration works.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from panos.progress import Progress
from panos.sim.courses import get_course
from panos.sim.messages import TOPIC_CAMERA, TOPIC_TYPES, Message
from panos.sim.runner import CMD_SLEW_MPS_PER_TICK
from panos.sim.session import SessionConfig, SimSession
from panos.sim.world import WorldConfig


@dataclass(frozen=True)
class TeleopConfig:
    """The simulated operator.

    Attributes:
        speed_range_mps: forward speeds are drawn uniformly from this range.
        hold_s: each speed is held for a span drawn uniformly from this range.
        reset_back_m: after a fall the robot restarts this far behind the fall (not before the
            course's start).
    """

    speed_range_mps: tuple[float, float] = (0.2, 1.2)
    hold_s: tuple[float, float] = (2.0, 6.0)
    reset_back_m: float = 3.0


@dataclass(frozen=True)
class CollectConfig:
    """One collection run."""

    course: str = "mixed"
    payload_kg: float = 0.0
    duration_s: float = 60.0
    seed: int = 0
    camera: bool = True
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    world: WorldConfig = field(default_factory=WorldConfig)


class _BagSink:
    """Serialises messages into an MCAP bag, one connection per topic."""

    def __init__(self, path: Path, session: SimSession) -> None:
        self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.typestore = session.factory.typestore
        self.connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def open(self, custom: dict[str, str], camera: bool) -> None:
        for key, value in custom.items():
            self.writer.set_custom_data(key, value)
        self.writer.open()
        for topic, msgtype in TOPIC_TYPES.items():
            if topic == TOPIC_CAMERA and not camera:
                continue
            self.connections[topic] = self.writer.add_connection(topic, msgtype, typestore=self.typestore)
            self.counts[topic] = 0

    def write(self, messages: list[Message]) -> None:
        for topic, msg, ns in messages:
            data = self.typestore.serialize_cdr(msg, msg.__msgtype__)
            self.writer.write(self.connections[topic], ns, data)
            self.counts[topic] += 1

    def close(self) -> None:
        self.writer.close()


def collect(
    course: str,
    payload_kg: float,
    duration_s: float,
    seed: int,
    out: str | Path,
    speed_range: tuple[float, float] = (0.2, 1.2),
    camera: bool = True,
    progress: bool = True,
    world: WorldConfig | None = None,
) -> dict[str, Any]:
    """Drive the course teleop-style for ``duration_s`` simulated seconds and write a bag at ``out``.

    Returns:
        A summary: metadata, message counts per topic, number of falls and laps.

    Raises:
        FileExistsError: ``out`` exists (bags are never overwritten).
    """
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} exists; choose a new bag directory")
    lo, hi = float(speed_range[0]), float(speed_range[1])
    if not 0.0 <= lo <= hi:
        raise ValueError(f"speed range must satisfy 0 <= lo <= hi, got {speed_range}")
    teleop = TeleopConfig(speed_range_mps=(lo, hi))
    wcfg = replace(world or WorldConfig(), course=course, payload_kg=float(payload_kg), seed=int(seed))
    session = SimSession(SessionConfig(world=wcfg, camera=camera, messages=True))
    crs = get_course(course)
    rng = np.random.default_rng(seed)
    meta: dict[str, Any] = {
        "robot": "go2",
        "simulated": True,
        "course": course,
        "payload_kg": float(payload_kg),
        "seed": int(seed),
        "speed_range_mps": [lo, hi],
        "duration_s": float(duration_s),
        "camera": bool(camera),
        "camera_rate_hz": wcfg.camera.rate_hz if camera else None,
        "patches": [
            {"name": p.name, "terrain": p.terrain, "x_start": p.x_start, "x_end": p.x_end}
            for p in crs.patches
        ],
    }
    sink = _BagSink(out, session)
    sink.open({"panos_sim_metadata": json.dumps(meta, sort_keys=True)}, camera=camera)
    n_ticks = round(duration_s / session.control_dt)
    falls = laps = 0
    # A rich bar on a terminal; off it (a log file) a plain line every ~10 s.
    bar = Progress(
        f"collect {course} {payload_kg:g} kg", n_ticks, unit="ticks", mode=None if progress else "off"
    )
    bar.__enter__()
    try:
        session.reset(crs.start_x_m, rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng)
        sink.write(
            [session.metadata(meta), session.event({"event": "start", "x_m": crs.start_x_m, "lap": 0})]
        )
        cmd, target, hold_until = 0.0, 0.0, -1.0
        for tick_index in range(n_ticks):
            if session.t_s >= hold_until:
                target = float(rng.uniform(lo, hi))
                hold_until = session.t_s + float(rng.uniform(*teleop.hold_s))
            cmd += float(np.clip(target - cmd, -CMD_SLEW_MPS_PER_TICK, CMD_SLEW_MPS_PER_TICK))
            tick = session.tick(cmd, 0.0, session.steering())
            sink.write(tick.messages)
            x = float(tick.position[0])
            if tick.fall is not None:
                falls += 1
                x_reset = max(crs.start_x_m, x - teleop.reset_back_m)
                sink.write(
                    [
                        session.event(
                            {
                                "event": "fall",
                                "reason": tick.fall,
                                "x_m": x,
                                "patch": crs.patch_at(x).name,
                                "command_mps": cmd,
                            }
                        )
                    ]
                )
                session.reset(x_reset, rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng)
                sink.write([session.event({"event": "reset", "reason": "fall", "x_m": x_reset})])
                cmd = 0.0
            elif x >= crs.length_m:
                laps += 1
                session.reset(crs.start_x_m, rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng)
                sink.write(
                    [session.event({"event": "reset", "reason": "lap", "x_m": crs.start_x_m, "lap": laps})]
                )
                cmd = 0.0
            if tick_index % 50 == 49:  # 1 s of simulation: cheap enough, frequent enough
                bar.update(tick_index + 1, note=f"{falls} fall(s)")
        bar.update(n_ticks, note=f"{falls} fall(s)")
    finally:
        bar.__exit__(*sys.exc_info())
        sink.close()
        session.close()
    return {"metadata": meta, "counts": dict(sink.counts), "falls": falls, "laps": laps}
