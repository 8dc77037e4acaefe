"""The online view of a robot's sensors, and the alignment that ingest shares with it.

:class:`OnlineSensors` takes messages as they arrive (``push``), runs the preset's extractors on them
and keeps a short history per stream. ``proprio(now)`` and ``image(now)`` give the newest data at or
before ``now`` (never a later sample: the runtime cannot see the future, and training data must not
either), or None when a stream is missing or older than its tolerance. Ingest drives the very same
object with the messages of a bag and calls :meth:`OnlineSensors.row` at each camera frame's stamp,
so a dataset row and the runtime's view of the same messages are identical by construction.

No value is ever interpolated or held across a clock jump: a stream whose stamps jump relative to the
clock it arrives on loses its history and counts as missing until new samples come.

Proprioception is averaged over the frame interval (:func:`window_mean`): the proprio vector at
``now`` is the mean of each stream's samples in ``(now − w, now]``, ``w`` the interval between the
two newest camera frames at or before ``now`` (clipped to [:data:`MIN_WINDOW_S`,
:data:`MAX_WINDOW_S`]; :data:`DEFAULT_WINDOW_S` before two frames were seen). A single joint-state
sample carries the gait phase (a stance leg's torque is several times a swing leg's); a head that
reads it feeds the phase back into the command. Ingest (``row``) and the runtime (``proprio``) go
through the same code, so training rows and run-time inputs are averaged identically.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from typing import Any, NamedTuple

import numpy as np

from panos.data.extractors import Extractor, make_extractor, sample_stamp_ns
from panos.data.images import decode_jpeg, frame_to_jpeg
from panos.data.presets import Preset, StreamSpec, get_preset

_NS = 1_000_000_000
#: Averaging window before the camera's frame interval is known (a 10 Hz camera), s.
DEFAULT_WINDOW_S = 0.1
#: Bounds of the averaging window: a frame burst or a gap never shrinks it to one sample or
#: stretches it over a stale stretch.
MIN_WINDOW_S = 0.02
MAX_WINDOW_S = 0.25


def window_mean(samples: list[np.ndarray]) -> np.ndarray:
    """Mean of a stream's samples (NaN-aware per entry; an all-NaN entry stays NaN).

    The one averaging rule of the proprio vector, used by ingest and at run time alike.
    """
    if len(samples) == 1:
        return np.asarray(samples[0], np.float64)
    stacked = np.stack(samples).astype(np.float64, copy=False)
    finite = np.isfinite(stacked)
    if finite.all():  # the usual case; the same sum and division as below, without the masking
        return stacked.sum(axis=0) / len(samples)
    count = finite.sum(axis=0)
    total = np.where(finite, stacked, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


class StreamBuffer:
    """Time-ordered samples of one stream, pruned to a history window."""

    def __init__(self, history_ns: int) -> None:
        self.history_ns = history_ns
        self.stamps: list[int] = []
        self.values: list[np.ndarray] = []
        self._head = 0  # entries before it are pruned; compacted in bulk to keep push O(1)

    def __len__(self) -> int:
        return len(self.stamps) - self._head

    def clear(self) -> None:
        """Forget everything (after a clock jump)."""
        self.stamps, self.values, self._head = [], [], 0

    def push(self, stamp_ns: int, values: np.ndarray) -> None:
        """Add a sample; a slightly out-of-order one is inserted in place."""
        if not self.stamps or stamp_ns >= self.stamps[-1]:
            self.stamps.append(stamp_ns)
            self.values.append(values)
        else:
            i = bisect.bisect_right(self.stamps, stamp_ns, lo=self._head)
            self.stamps.insert(i, stamp_ns)
            self.values.insert(i, values)
        limit = self.stamps[-1] - self.history_ns
        head = self._head
        while head < len(self.stamps) - 1 and self.stamps[head] < limit:
            head += 1
        self._head = head
        if head > 512 and head * 2 > len(self.stamps):
            del self.stamps[:head], self.values[:head]
            self._head = 0

    def newest(self) -> np.ndarray | None:
        """The most recently stamped sample."""
        return self.values[-1] if len(self) else None

    def at_or_before(self, t_ns: int) -> tuple[int, np.ndarray] | None:
        """The latest sample with stamp ≤ ``t_ns``."""
        i = bisect.bisect_right(self.stamps, t_ns, lo=self._head) - 1
        if i < self._head:
            return None
        return self.stamps[i], self.values[i]

    def window(self, t0_ns: int, t1_ns: int) -> list[np.ndarray]:
        """Samples with ``t0 < stamp ≤ t1``."""
        lo = bisect.bisect_right(self.stamps, t0_ns, lo=self._head)
        hi = bisect.bisect_right(self.stamps, t1_ns, lo=self._head)
        return self.values[lo:hi]


class FrameRow(NamedTuple):
    """Everything aligned to one camera frame (the dataset columns besides image and provenance)."""

    proprio: np.ndarray
    v_applied: float
    v_command: float
    slip: float
    effort_std: float


class _Stream:
    """A stream's spec, extractor, history and clock bookkeeping."""

    def __init__(self, name: str, spec: StreamSpec, extractor: Extractor, history_ns: int) -> None:
        self.name = name
        self.spec = spec
        self.extractor = extractor
        self.buffer = StreamBuffer(history_ns)
        self.tolerance_ns = int(spec.tolerance_s * _NS)
        self.last_offset: int | None = None
        self.proprio_idx = np.flatnonzero(np.array(extractor.proprio, dtype=bool))
        self.count = 0


class ClockEvent(NamedTuple):
    """A clock jump seen on a stream."""

    stream: str
    log_ns: int
    jump_s: float


class OnlineSensors:
    """The preset's streams as the runtime sees them: push messages in, read aligned values out.

    Args:
        preset: a :class:`Preset` or the name of one.
        image_size: side of the returned images; the preset's by default.
        proprio_window_s: averaging window of the proprio vector; None (default): the camera's
            frame interval (module docstring); 0: the newest sample only (no averaging).

    Attributes:
        feature_names: names of the proprio vector's entries, in order.
        feature_units: their units.
    """

    def __init__(
        self, preset: Preset | str, image_size: int | None = None, proprio_window_s: float | None = None
    ) -> None:
        self.preset = get_preset(preset) if isinstance(preset, str) else preset
        self.proprio_window_s = proprio_window_s
        self.image_size = image_size or self.preset.image_size
        history_ns = int(self.preset.history_s * _NS)
        self.streams: dict[str, _Stream] = {}
        self.by_topic: dict[str, list[_Stream]] = {}
        for name, spec in self.preset.aligned_streams().items():
            stream = _Stream(name, spec, make_extractor(spec, self.preset), history_ns)
            self.streams[name] = stream
            self.by_topic.setdefault(spec.topic, []).append(stream)
        self.camera_spec = self.preset.streams["camera"]
        self._frames: deque[tuple[int, Any]] = deque(maxlen=8)
        self._decoded: tuple[int, np.ndarray] | None = None
        self.clock_events: list[ClockEvent] = []
        self._camera_offset: int | None = None

        # The proprio vector: the proprio entries of each stream that has any, in preset order.
        self._proprio_streams = [s for s in self.streams.values() if len(s.proprio_idx)]
        names: list[str] = []
        units: list[str] = []
        for s in self._proprio_streams:
            names += [s.extractor.names[i] for i in s.proprio_idx]
            units += [s.extractor.units[i] for i in s.proprio_idx]
        self.feature_names: list[str] = names
        self.feature_units: list[str] = units
        self._width = len(names)
        self._odometry = self.streams.get("odometry")
        self._command = self.streams.get("command")
        self._joints = self.streams.get("joints")
        self._effort_idx = (
            np.array([i for i, n in enumerate(self._joints.extractor.names) if n.startswith("joint_effort/")])
            if self._joints is not None
            else np.zeros(0, dtype=np.intp)
        )
        self._slip_src: tuple[_Stream, int] | None = None
        for s in self._proprio_streams:
            if "slip" in s.extractor.names:
                self._slip_src = (s, s.extractor.names.index("slip"))

    # ------------------------------------------------------------------ input

    @property
    def topics(self) -> list[str]:
        """Every topic this view consumes (camera included)."""
        return [self.camera_spec.topic, *self.by_topic]

    def _latest(self, stream: str) -> np.ndarray | None:
        s = self.streams.get(stream)
        return None if s is None else s.buffer.newest()

    def _check_clock(self, name: str, offset: int, log_ns: int, last: int | None) -> bool:
        """True when the stamp-to-arrival offset jumped by more than the preset allows."""
        if last is not None and abs(offset - last) > self.preset.clock_jump_s * _NS:
            self.clock_events.append(ClockEvent(name, log_ns, (offset - last) / _NS))
            return True
        return False

    def push(self, topic: str, msg: Any, stamp_ns: int) -> None:
        """Feed one message.

        Args:
            topic: the topic it came on (others are ignored).
            msg: the deserialised rosbags message object.
            stamp_ns: its arrival time (bag log time offline, receive time online); the sample is
                placed at its header stamp where the stream has one.
        """
        if topic == self.camera_spec.topic:
            stamp = sample_stamp_ns(msg, self.camera_spec, stamp_ns)
            offset = stamp_ns - stamp
            if self._check_clock("camera", offset, stamp_ns, self._camera_offset):
                self._frames.clear()
            self._camera_offset = offset
            self._frames.append((stamp, msg))
        for s in self.by_topic.get(topic, ()):
            stamp = sample_stamp_ns(msg, s.spec, stamp_ns)
            offset = stamp_ns - stamp
            if self._check_clock(s.name, offset, stamp_ns, s.last_offset):
                s.buffer.clear()  # never align across a jump
            s.last_offset = offset
            s.buffer.push(stamp, s.extractor(msg, stamp, self._latest))
            s.count += 1

    # ----------------------------------------------------------------- output

    def _lookup(self, s: _Stream, now_ns: int) -> tuple[int, np.ndarray] | str:
        got = s.buffer.at_or_before(now_ns)
        if got is None:
            return f"missing:{s.name}"
        if now_ns - got[0] > s.tolerance_ns:
            return f"stale:{s.name}"
        return got

    def window_ns(self, now_ns: int) -> int:
        """Length of the proprio averaging window at ``now_ns`` (see the module docstring)."""
        if self.proprio_window_s is not None:
            return int(self.proprio_window_s * _NS)
        newest: int | None = None
        for stamp, _ in reversed(self._frames):
            if stamp > now_ns:
                continue
            if newest is None:
                newest = stamp
            elif stamp < newest:
                return int(min(max(newest - stamp, MIN_WINDOW_S * _NS), MAX_WINDOW_S * _NS))
        return int(DEFAULT_WINDOW_S * _NS)

    def _averaged(self, s: _Stream, got: tuple[int, np.ndarray], now_ns: int, window_ns: int) -> np.ndarray:
        """The stream's full extractor vector averaged over ``(now − window, now]``."""
        if window_ns <= 0:
            return got[1]
        samples = s.buffer.window(now_ns - window_ns, now_ns)
        return window_mean(samples) if samples else got[1]

    def _proprio(self, now_ns: int) -> tuple[np.ndarray | None, float, str | None]:
        vector, age, reason, _ = self._proprio_and_slip(now_ns)
        return vector, age, reason

    def _proprio_and_slip(self, now_ns: int) -> tuple[np.ndarray | None, float, str | None, float]:
        parts: list[np.ndarray] = []
        age = 0.0
        slip = math.nan
        window = self.window_ns(now_ns)
        for s in self._proprio_streams:
            got = self._lookup(s, now_ns)
            if isinstance(got, str):
                if s.spec.required:
                    return None, math.inf, got, math.nan
                parts.append(np.full(len(s.proprio_idx), np.nan))
                continue
            age = max(age, (now_ns - got[0]) / _NS)
            values = self._averaged(s, got, now_ns, window)
            parts.append(values[s.proprio_idx])
            if self._slip_src is not None and self._slip_src[0] is s:
                slip = float(values[self._slip_src[1]])
        vector = np.concatenate(parts).astype(np.float32) if parts else np.zeros(0, np.float32)
        return vector, age, None, slip

    def proprio_complete(self, t_ns: int) -> bool:
        """Every proprio stream holds a sample stamped at or after ``t_ns``: on a transport that
        delivers each topic in order, nothing stamped up to ``t_ns`` is still on its way, so the
        proprio vector at ``t_ns`` is the one ingest computes from the bag."""
        for s in self._proprio_streams:
            buf = s.buffer
            if not len(buf) or buf.stamps[-1] < t_ns:
                return False
        return True

    def proprio(self, now_ns: int) -> tuple[np.ndarray | None, float]:
        """The proprio vector at ``now_ns`` and the age (s) of its oldest part.

        Returns ``(None, inf)`` while a required stream is missing or older than its tolerance.
        """
        vector, age, _ = self._proprio(now_ns)
        return vector, age

    def image(self, now_ns: int) -> tuple[np.ndarray | None, float]:
        """The newest frame at or before ``now_ns`` as uint8 (S, S, 3), exactly as the dataset stores
        it, and its age (s); ``(None, inf)`` when there is none within the camera's tolerance."""
        for stamp, msg in reversed(self._frames):
            if stamp <= now_ns:
                age = (now_ns - stamp) / _NS
                if age > self.camera_spec.tolerance_s:
                    break
                if self._decoded is None or self._decoded[0] != stamp:
                    self._decoded = (stamp, decode_jpeg(frame_to_jpeg(msg, self.image_size)))
                return self._decoded[1], age
        return None, math.inf

    def row(self, t_ns: int) -> FrameRow | str:
        """All aligned values at frame stamp ``t_ns``, or the reason the frame must be dropped."""
        vector, _, reason, slip_mean = self._proprio_and_slip(t_ns)
        if vector is None:
            return reason or "missing:proprio"
        if self._odometry is None:
            return "missing:odometry"
        odom = self._lookup(self._odometry, t_ns)
        if isinstance(odom, str):
            return odom
        v_applied = float(odom[1][0])
        v_command = math.nan
        if self._command is not None:
            cmd = self._lookup(self._command, t_ns)
            if not isinstance(cmd, str):
                v_command = float(cmd[1][0])
        slip = slip_mean
        if self._slip_src is not None and not math.isfinite(slip):
            # the slip stream is stale but not required: its newest value, as before averaging
            got = self._slip_src[0].buffer.at_or_before(t_ns)
            if got is not None:
                slip = float(got[1][self._slip_src[1]])
        return FrameRow(vector, v_applied, v_command, slip, self._effort_std(t_ns))

    def _effort_std(self, t_ns: int) -> float:
        """Mean over joints of the std of effort over the effort window before ``t_ns``."""
        if self._joints is None or not len(self._effort_idx):
            return math.nan
        window = self._joints.buffer.window(t_ns - int(self.preset.effort_window_s * _NS), t_ns)
        if len(window) < 2:
            return math.nan
        efforts = np.stack(window)[:, self._effort_idx]
        std = efforts.std(axis=0)
        std = std[np.isfinite(std)]
        return float(std.mean()) if std.size else math.nan

    def stream_counts(self) -> dict[str, int]:
        """Messages pushed per aligned stream."""
        return {name: s.count for name, s in self.streams.items()}
