"""The load as the robot believes it: the mean of the 1-s payload estimates since the load last
changed, a change found by a two-sided CUSUM (:class:`PayloadLevel`; docs/model.md, "The level").

It reads only the 1-s estimates of :mod:`panos.model.payload` (no proprio, no estimator), so the
tracker at run time and :func:`panos.model.payload.causal_level` in training drive the same object.
"""

from __future__ import annotations

from collections import deque

import numpy as np

#: Averaging window of the payload estimate, s (the 1-s means it was measured with: docs/model.md).
PAYLOAD_WINDOW_S = 1.0
#: CUSUM threshold of :class:`PayloadLevel`, kg·s: on 1-s estimates that swing by 0.6 kg (sd, the
#: teaching bags' figure) a 3-kg step is found ~1.2 s after it and a 1.5-kg step ~2.2 s after, with
#: ~1 false change per hour of constant load (0.8 kg·s: 30 per hour; docs/model.md).
CHANGE_THRESHOLD_KG_S = 1.5
#: CUSUM drift, kg: deviations from the level below it never add up (half the smallest change that
#: matters for the speed, 1.5 kg).
CHANGE_DRIFT_KG = 0.75
#: A level is not tested for a change before it has averaged this long, s.
MIN_SEGMENT_S = 0.5

_NS = 1_000_000_000


class PayloadLevel:
    """The load as the robot believes it: the mean of the 1-s estimates since the load last changed.

    A two-sided CUSUM on the estimates' deviation from the level, ``g ← max(0, g + (|e − L| −
    drift)·dt)`` in each direction, finds a change when ``g`` passes ``threshold``. The new level
    then starts from the estimates whose windows lie wholly after the change began (where ``g`` last
    left 0), or from the newest estimate alone; a level is not tested before it has averaged
    ``min_segment_s``. Between changes the level is a growing mean, so it settles on the run mean of
    a constant load and does not swing with the 1-s window. The estimates of a run's first window
    (its first 0.9 ``window_s``, which average only a few gait phases: :func:`full_window`) are
    passed through and kept out of the level, so that where a run starts reading matters little.

    Args:
        threshold_kg_s: CUSUM threshold (kg·s).
        drift_kg: deviations below this never add up (kg).
        min_segment_s: averaging time of a level before it is tested (s).
        window_s: the window of the estimates (s): an estimate sees a change fully this long after it.
        history_s: how far back a restart may reach (s).
    """

    def __init__(
        self,
        threshold_kg_s: float = CHANGE_THRESHOLD_KG_S,
        drift_kg: float = CHANGE_DRIFT_KG,
        min_segment_s: float = MIN_SEGMENT_S,
        window_s: float = PAYLOAD_WINDOW_S,
        history_s: float = 30.0,
    ) -> None:
        if not (threshold_kg_s > 0 and drift_kg >= 0 and min_segment_s >= 0 and window_s > 0):
            raise ValueError(
                f"PayloadLevel needs threshold > 0, drift ≥ 0, min_segment ≥ 0 and window > 0, got "
                f"{threshold_kg_s}, {drift_kg}, {min_segment_s}, {window_s}"
            )
        self.threshold = float(threshold_kg_s)
        self.drift = float(drift_kg)
        self._min_segment_ns = int(min_segment_s * _NS)
        self._window_ns = int(window_s * _NS)
        self._history_ns = int(history_s * _NS)
        self.changes_ns: list[int] = []
        """Stamps at which a change of the load was found, since :meth:`reset`."""
        self.reset()

    def reset(self, forget_changes: bool = True) -> None:
        """Forget the level and its history (and the changes found, unless told not to: a gap in
        the frames starts a new level within the same run)."""
        self._recent: deque[tuple[int, float]] = deque()
        self._sum = 0.0
        self._count = 0
        self._segment_ns = 0
        self._up = self._down = 0.0
        self._up_from_ns = self._down_from_ns = 0
        self.level_kg = float("nan")
        if forget_changes:
            self.changes_ns = []
        self._first_ns: int | None = None

    def update(self, stamp_ns: int, estimate_kg: float) -> float:
        """Add one 1-s estimate (stamps increasing); returns the level (kg)."""
        stamp = int(stamp_ns)
        e = float(estimate_kg)
        if not np.isfinite(e) or (self._recent and stamp <= self._recent[-1][0]):
            return self.level_kg  # no estimate, or the same (or an older) frame again
        if self._first_ns is None:
            self._first_ns = stamp
        if stamp - self._first_ns < 0.9 * self._window_ns:
            self.level_kg = e  # not a full window yet
            return e
        if self._count == 0:
            self._restart([(stamp, e)], stamp)
            return self.level_kg
        prev_ns = self._recent[-1][0]
        self._recent.append((stamp, e))
        while self._recent and self._recent[0][0] < stamp - self._history_ns:
            self._recent.popleft()
        if stamp - self._segment_ns < self._min_segment_ns:
            self._add(e)
            return self.level_kg
        dt = min(stamp - prev_ns, _NS // 2) / _NS  # a long gap counts as half a second at most
        level = self.level_kg
        if self._up == 0.0:
            self._up_from_ns = prev_ns
        if self._down == 0.0:
            self._down_from_ns = prev_ns
        self._up = max(0.0, self._up + (e - level - self.drift) * dt)
        self._down = max(0.0, self._down + (level - e - self.drift) * dt)
        if self._up > self.threshold or self._down > self.threshold:
            onset = self._up_from_ns if self._up > self.threshold else self._down_from_ns
            after = [(t, v) for t, v in self._recent if t >= onset + self._window_ns]
            self._restart(after or [(stamp, e)], stamp)
            self.changes_ns.append(stamp)
        else:
            self._add(e)
        return self.level_kg

    def _add(self, e: float) -> None:
        self._sum += e
        self._count += 1
        self.level_kg = self._sum / self._count

    def _restart(self, samples: list[tuple[int, float]], stamp_ns: int) -> None:
        self._sum = float(sum(v for _, v in samples))
        self._count = len(samples)
        self.level_kg = self._sum / self._count
        self._segment_ns = samples[0][0] if len(samples) > 1 else stamp_ns
        self._up = self._down = 0.0
        if not self._recent or self._recent[-1][0] != stamp_ns:
            self._recent.append(samples[-1])
