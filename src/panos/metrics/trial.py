"""``panos metrics trial``: the paper's Table I figures from recorded trial bags.

For every bag: the mean jerk of each IMU (``sensor_msgs/Imu`` ``linear_acceleration``, finite
differences over that IMU's own header stamps: :class:`panos.metrics.stability.JerkAccumulator`, the
same definition the simulator's reports use), their mean, the vibration cost from the preset's
joint states (:class:`~panos.metrics.stability.VibrationAccumulator`), and the trial's duration,
distance and mean speed from the preset's odometry when the bag has it.

The bag is streamed once; memory does not grow with its length. An interval between two samples of
one IMU longer than ``max_gap_s`` is a gap: it is left out of the mean (no derivative across missing
data) and reported as a warning naming the bag and the topic. A missing or mistyped IMU topic is an
error naming both.

``--out`` appends one row per trial to a CSV in the layout ``panos metrics compare`` reads
(``method,payload_kg,<IMU names>,vibration_cost_cm,jerk_mean,duration_s,distance_m,
mean_speed_m_s,bag``).
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from panos.metrics.stability import JerkAccumulator, VibrationAccumulator, mean_jerk

_NS = 1_000_000_000
IMU_MSGTYPE = "sensor_msgs/msg/Imu"
#: Samples buffered per IMU before they are folded into its accumulator.
_BLOCK = 4096

#: Keys of each ``--json`` entry (the issue's interface) and the extra ones that follow them.
JSON_KEYS: tuple[str, ...] = (
    "bag",
    "method",
    "payload_kg",
    "jerk",
    "jerk_mean",
    "vibration_cost_cm",
    "duration_s",
)


class TrialError(ValueError):
    """A trial bag that cannot be measured; the message names the bag, the topic and the fix."""


@dataclass
class TrialResult:
    """Table I figures of one trial bag."""

    bag: str
    method: str
    payload_kg: float
    jerk: dict[str, float]
    """IMU name → time-averaged jerk magnitude (m/s³)."""
    jerk_mean: float
    vibration_cost_cm: float
    duration_s: float
    distance_m: float = math.nan
    mean_speed_m_s: float = math.nan
    samples: dict[str, int] = field(default_factory=dict)
    """IMU name → samples read."""
    warnings: list[str] = field(default_factory=list)

    def as_json(self) -> dict[str, Any]:
        """The ``--json`` entry: :data:`JSON_KEYS` first, then distance, speed, samples, warnings."""
        return {
            "bag": self.bag,
            "method": self.method,
            "payload_kg": self.payload_kg,
            "jerk": dict(self.jerk),
            "jerk_mean": self.jerk_mean,
            "vibration_cost_cm": self.vibration_cost_cm,
            "duration_s": self.duration_s,
            "distance_m": self.distance_m,
            "mean_speed_m_s": self.mean_speed_m_s,
            "samples": dict(self.samples),
            "warnings": list(self.warnings),
        }


def parse_imu_specs(specs: Sequence[str]) -> dict[str, str]:
    """``NAME=TOPIC`` strings → ordered name → topic; names must be unique and non-empty."""
    out: dict[str, str] = {}
    for spec in specs:
        name, sep, topic = spec.partition("=")
        name, topic = name.strip(), topic.strip()
        if not sep or not name or not topic:
            raise TrialError(f"--imu {spec!r}: expected NAME=TOPIC, e.g. FR=/imu/front_right")
        if name in out:
            raise TrialError(f"--imu {spec!r}: IMU name {name!r} given twice")
        if name in ("method", "payload_kg", "vibration_cost_cm", "jerk_mean", "bag"):
            raise TrialError(f"--imu {spec!r}: {name!r} is a column name of the table; pick another")
        out[name] = topic
    if not out:
        raise TrialError("no --imu NAME=TOPIC given; the paper's table has five (FR, FL, HR, HL, HC)")
    return out


def _header_ns(msg: Any) -> int | None:
    header = getattr(msg, "header", None)
    if header is None:
        return None
    value = int(header.stamp.sec) * _NS + int(header.stamp.nanosec)
    return value if value > 0 else None


class _Imu:
    """One IMU's accumulator and its pending block of samples."""

    def __init__(self, name: str, topic: str, max_gap_s: float) -> None:
        self.name, self.topic = name, topic
        self.acc = JerkAccumulator(max_gap_s)
        self.t: list[float] = []
        self.a: list[tuple[float, float, float]] = []
        self.log_stamped = 0
        self.first: float | None = None
        self.last: float | None = None

    def push(self, t_s: float, a: tuple[float, float, float]) -> None:
        self.t.append(t_s)
        self.a.append(a)
        self.first = t_s if self.first is None else min(self.first, t_s)
        self.last = t_s if self.last is None else max(self.last, t_s)
        if len(self.t) >= _BLOCK:
            self.flush()

    def flush(self) -> None:
        if self.t:
            self.acc.add(np.asarray(self.t), np.asarray(self.a))
            self.t, self.a = [], []


def measure_trial(
    bag: str | Path,
    preset: Any,
    imus: dict[str, str],
    method: str,
    payload_kg: float,
    max_gap_s: float = 0.25,
) -> TrialResult:
    """Table I figures of one trial bag.

    Args:
        bag: a ROS 1 ``.bag``, a ROS 2 bag directory, or a ``.mcap``/``.db3`` file.
        preset: the robot's :class:`panos.data.presets.Preset` (joint and odometry streams).
        imus: IMU name → ``sensor_msgs/Imu`` topic, in table order.
        method: the controller the trial ran.
        payload_kg: payload carried in the trial.
        max_gap_s: an IMU interval longer than this is a gap (left out of the jerk, reported).

    Raises:
        TrialError: an IMU topic missing, mistyped or without a usable sample.
        panos.data.bagfiles.BagError: the bag cannot be read at all.
    """
    from panos.data.bagio import BagSource
    from panos.data.extractors import make_extractor, sample_stamp_ns

    path = Path(bag)
    with BagSource(path, preset.spot_flavour) as source:
        topics = source.topics
        imu_listing = ", ".join(t for t, s in sorted(topics.items()) if s.msgtype == IMU_MSGTYPE) or "none"
        for name, topic in imus.items():
            if topic not in topics:
                raise TrialError(
                    f"{path}: IMU {name!r} topic {topic} is not in the bag (its Imu topics: {imu_listing}); "
                    "fix the --imu NAME=TOPIC"
                )
            if topics[topic].msgtype != IMU_MSGTYPE:
                raise TrialError(
                    f"{path}: IMU {name!r} topic {topic} carries {topics[topic].msgtype}, not {IMU_MSGTYPE}"
                )
        warnings: list[str] = []
        joints = preset.streams.get("joints")
        odom = preset.streams.get("odometry")
        if joints is not None and joints.topic not in topics:
            warnings.append(f"{path}: joint topic {joints.topic} not in the bag: no vibration cost")
            joints = None
        if odom is not None and odom.topic not in topics:
            warnings.append(f"{path}: odometry topic {odom.topic} not in the bag: no distance or speed")
            odom = None
        by_topic: dict[str, list[_Imu]] = {}
        states = []
        for name, topic in imus.items():
            state = _Imu(name, topic, max_gap_s)
            states.append(state)
            by_topic.setdefault(topic, []).append(state)
        vib = VibrationAccumulator(preset.robot)
        joint_x = make_extractor(joints, preset) if joints is not None else None
        n_joints = len(preset.joint_names)
        joint_block: list[np.ndarray] = []
        odom_x = make_extractor(odom, preset) if odom is not None else None
        odom_prev: tuple[int, float] | None = None
        odom_span: list[int] = []
        distance = 0.0
        odom_gaps = 0
        wanted = [*by_topic, *([joints.topic] if joints else []), *([odom.topic] if odom else [])]
        for topic, log_ns, msg in source.messages(sorted(set(wanted))):
            for state in by_topic.get(topic, ()):
                stamp = _header_ns(msg)
                if stamp is None:
                    state.log_stamped += 1
                    stamp = log_ns
                a = msg.linear_acceleration
                state.push(stamp / _NS, (float(a.x), float(a.y), float(a.z)))
            if joints is not None and joint_x is not None and topic == joints.topic:
                values = joint_x(msg, log_ns, lambda _s: None)
                joint_block.append(np.asarray(values[:n_joints], np.float64))
                if len(joint_block) >= _BLOCK:
                    vib.add(np.stack(joint_block).reshape(-1, n_joints // 3, 3))
                    joint_block = []
            if odom is not None and odom_x is not None and topic == odom.topic:
                stamp = sample_stamp_ns(msg, odom, log_ns)
                values = odom_x(msg, stamp, lambda _s: None)
                planar = float(math.hypot(values[0], values[1]))
                if not odom_span:
                    odom_span = [stamp, stamp]
                odom_span = [min(odom_span[0], stamp), max(odom_span[1], stamp)]
                if odom_prev is not None and math.isfinite(planar):
                    dt = (stamp - odom_prev[0]) / _NS
                    if 0 < dt <= max_gap_s:
                        distance += 0.5 * (planar + odom_prev[1]) * dt  # trapezoid
                    elif dt > max_gap_s:
                        odom_gaps += 1
                if math.isfinite(planar):
                    odom_prev = (stamp, planar)
        if joint_block:
            vib.add(np.stack(joint_block).reshape(-1, n_joints // 3, 3))
        warnings += [f"{path}: {w}" if str(path.name) not in w else w for w in source.warnings]

    jerk: dict[str, float] = {}
    for state in states:
        state.flush()
        if state.acc.samples < 2 or not math.isfinite(state.acc.value):
            raise TrialError(
                f"{path}: IMU {state.name!r} topic {state.topic} has {state.acc.samples} usable sample(s); "
                "at least two stamped samples are needed for a jerk"
            )
        jerk[state.name] = state.acc.value
        if state.log_stamped:
            warnings.append(
                f"{path}: topic {state.topic}: {state.log_stamped} sample(s) without a header stamp, "
                "placed at log time"
            )
        if state.acc.gaps:
            longest = max(g[1] for g in state.acc.gaps)
            warnings.append(
                f"{path}: topic {state.topic} (IMU {state.name!r}): {len(state.acc.gaps)} gap(s) longer "
                f"than {max_gap_s:g} s (longest {longest:.3f} s), left out of the jerk"
            )
    if odom_gaps:
        warnings.append(
            f"{path}: odometry {odom.topic if odom else ''}: {odom_gaps} gap(s) left out of the distance"
        )
    firsts = [s.first for s in states if s.first is not None]
    lasts = [s.last for s in states if s.last is not None]
    if len(odom_span) == 2 and odom_span[1] > odom_span[0]:
        duration = (odom_span[1] - odom_span[0]) / _NS
    else:
        duration = max(lasts) - min(firsts) if firsts and lasts else math.nan
    has_odom = odom is not None and len(odom_span) == 2 and odom_span[1] > odom_span[0]
    vibration = vib.value
    if joints is not None and not math.isfinite(vibration):
        warnings.append(f"{path}: joint topic {joints.topic}: too few joint positions for a vibration cost")
    return TrialResult(
        bag=str(path),
        method=method,
        payload_kg=float(payload_kg),
        jerk=jerk,
        jerk_mean=mean_jerk(jerk),
        vibration_cost_cm=vibration,
        duration_s=float(duration),
        distance_m=distance if has_odom else math.nan,
        mean_speed_m_s=distance / duration if has_odom and duration > 0 else math.nan,
        samples={s.name: s.acc.samples for s in states},
        warnings=warnings,
    )


def csv_columns(imu_names: Sequence[str]) -> list[str]:
    """Header of the trial table for these IMU names (``compare`` reads it as it is)."""
    return [
        "method",
        "payload_kg",
        *imu_names,
        "vibration_cost_cm",
        "jerk_mean",
        "duration_s",
        "distance_m",
        "mean_speed_m_s",
        "bag",
    ]


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "" if not math.isfinite(value) else repr(value)
    return str(value)


def append_rows(path: str | Path, results: Sequence[TrialResult], imu_names: Sequence[str]) -> None:
    """Append one row per trial to the CSV at ``path`` (created with its header when missing).

    The file is rewritten atomically (old rows plus the new ones), so an interrupted append never
    leaves half a row.

    Raises:
        TrialError: the existing file has another header, or a figure ``compare`` needs is unknown.
    """
    from panos.config import atomic_write_text

    out = Path(path)
    columns = csv_columns(imu_names)
    old = ""
    if out.exists():
        try:
            old = out.read_text(encoding="utf-8")
        except OSError as exc:
            raise TrialError(f"{out}: cannot read the table to append to: {exc.strerror or exc}") from None
        first = next(csv.reader(io.StringIO(old)), None)
        if first is not None and [c.strip() for c in first] != columns:
            raise TrialError(
                f"{out}: its columns ({','.join(first)}) differ from this call's ({','.join(columns)}); "
                "use the same --imu names, or another --out file"
            )
    for r in results:
        unknown = [
            k
            for k, v in (*r.jerk.items(), ("vibration_cost_cm", r.vibration_cost_cm))
            if not math.isfinite(v)
        ]
        if unknown:
            raise TrialError(
                f"{r.bag}: {', '.join(unknown)} unknown (see the warnings); no row written to {out}, "
                "which `panos metrics compare` could not average"
            )
    sink = io.StringIO()
    writer = csv.writer(sink, lineterminator="\n")
    if not old.strip():
        writer.writerow(columns)
    for r in results:
        writer.writerow(
            [
                r.method,
                _cell(r.payload_kg),
                *(_cell(r.jerk[n]) for n in imu_names),
                _cell(r.vibration_cost_cm),
                _cell(r.jerk_mean),
                _cell(r.duration_s),
                _cell(r.distance_m),
                _cell(r.mean_speed_m_s),
                r.bag,
            ]
        )
    prefix = old if not old or old.endswith("\n") else old + "\n"
    if out.parent and not out.parent.exists():
        os.makedirs(out.parent, exist_ok=True)
    atomic_write_text(out, prefix + sink.getvalue())


def measure_trials(
    bags: Sequence[str | Path],
    preset: Any,
    imus: dict[str, str],
    method: str,
    payload_kg: float,
    max_gap_s: float = 0.25,
    log: Callable[[str], None] | None = None,
) -> list[TrialResult]:
    """:func:`measure_trial` for every bag; the first bag that fails stops the call."""
    results = []
    for bag in bags:
        result = measure_trial(bag, preset, imus, method, payload_kg, max_gap_s)
        for warning in result.warnings:
            if log:
                log(f"warning: {warning}")
        results.append(result)
    return results
