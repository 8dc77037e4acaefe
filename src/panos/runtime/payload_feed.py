"""The payload tracker fed at camera frames: what :class:`~panos.runtime.controller.ModelController`
believes the load to be, and its once-a-second log.

A frame is queued when it arrives and fed to the tracker once every proprio stream holds a sample
stamped at or after it (``OnlineSensors.proprio_complete``), or after :data:`PAYLOAD_WAIT_S`: a
joint sample still on its way over the network would otherwise be missing from the frame's window,
which ingest computes from the whole bag. In the simulator every sample of a tick arrives with it,
so nothing waits.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from panos.runtime.protocols import PayloadWindow

_NS = 1_000_000_000
#: Longest a camera frame waits for its proprio samples before the tracker takes it as it is (a
#: stream that stopped must not hold the estimate back), s.
PAYLOAD_WAIT_S = 0.25


class PayloadFeed:
    """Feeds ``tracker`` the proprio vector (entries ``index`` of the sensors' vector) at each frame.

    Args:
        tracker: the run-time payload tracker (None: the run has no estimator; nothing is fed).
        index: the entries of the sensors' proprio vector the estimator was fitted on.
    """

    def __init__(self, tracker: PayloadWindow | None, index: np.ndarray) -> None:
        self.tracker = tracker
        self.index = index
        self.estimate_kg: float | None = None
        """The latest level (kg; None before the first frame or without an estimator)."""
        self.trace: list[tuple[float, float]] = []
        """The level once per second of sensor time: (frame stamp s, kg)."""
        self.window_trace: list[tuple[float, float]] = []
        """The 1-s window estimate the level is built from, at the same frames."""
        self._pending: deque[int] = deque()

    def reset(self) -> None:
        """Start a run."""
        self.estimate_kg = None
        self.trace, self.window_trace = [], []
        self._pending.clear()
        if self.tracker is not None:
            self.tracker.reset()

    def queue(self, frame_ns: int) -> None:
        """A camera frame arrived."""
        if self.tracker is not None:
            self._pending.append(frame_ns)

    def drain(self, sensors: Any, now_ns: int) -> None:
        """Feed the queued frames whose proprio samples have all arrived (or waited long enough)."""
        complete = getattr(sensors, "proprio_complete", None)
        pending = self._pending
        while pending:
            frame_ns = pending[0]
            if callable(complete) and not complete(frame_ns) and now_ns - frame_ns < PAYLOAD_WAIT_S * _NS:
                return
            pending.popleft()
            self._feed(sensors, frame_ns)

    def _feed(self, sensors: Any, frame_ns: int) -> None:
        assert self.tracker is not None
        at_frame, _ = sensors.proprio(frame_ns)
        if at_frame is None:
            return
        x = np.asarray(at_frame, dtype=np.float64)[self.index]
        if not np.isfinite(x).all():
            return
        self.estimate_kg = self.tracker.update(frame_ns, x)
        t = frame_ns / _NS
        if self.estimate_kg is not None and (not self.trace or t - self.trace[-1][0] >= 1.0 - 1e-6):
            self.trace.append((t, float(self.estimate_kg)))
            self.window_trace.append((t, float(getattr(self.tracker, "window_kg", math.nan))))

    @property
    def changes_s(self) -> list[float]:
        """Sensor-time stamps (s) at which the tracker found a change of the load this run."""
        level = getattr(self.tracker, "level", None)
        return [round(ns / _NS, 3) for ns in getattr(level, "changes_ns", [])]

    @property
    def run_mean_kg(self) -> float | None:
        """Mean of the 1-s window estimates of the run (None without an estimator)."""
        return None if self.tracker is None else self.tracker.run_mean_kg

    def summary(self) -> dict[str, Any]:
        """The run log's payload entries."""
        return {
            "payload_estimate_kg": self.run_mean_kg,
            "payload_estimate_trace": [[round(t, 3), kg] for t, kg in self.trace],
            "payload_window_trace": [[round(t, 3), kg] for t, kg in self.window_trace],
            "payload_changes_s": self.changes_s,
        }
