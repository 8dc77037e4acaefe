"""Fall rules: trunk down, trunk or payload touching the terrain, or stalled progress.

Tilt alone is not a fall (the policy recovers from large rolls on stones), and neither is a
momentary dip: the trunk must stay low for ``low_hold_s`` (rules ``f2``; ``docs/course.md``, "Slow
tip-overs": under ``f1`` a one-tick dip over a stone cap was a fall, and half of those robots
walked on to finish the course).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

#: Names the fall rules in run caches and run identities (``f1``: trunk low for one tick was a fall).
FALL_RULES_VERSION = "f2"


@dataclass(frozen=True)
class FallConfig:
    """Thresholds of the fall rules.

    Attributes:
        min_height_m: trunk height above the local ground below which the robot is down.
        low_hold_s: the trunk must stay under ``min_height_m`` this long to be down (a shorter dip is
            a near miss, not a fall).
        stall_window_s: window over which progress is checked.
        stall_fraction: stalled if progress < this fraction of the commanded distance in the window.
        stall_min_command_mps: below this mean command the commanded-progress rule is off.
        idle_window_s: a robot that moves less than ``idle_min_progress_m`` in this window is stalled
            whatever it was commanded (a run must end).
        idle_min_progress_m: see ``idle_window_s``.
        near_miss_height_m: a trunk dipping below this height above the local ground without
            falling is a near miss (a stumble: ``docs/course.md``); reported, never a fall.
        near_miss_rearm_m: the next near miss counts once the trunk is back above this height.
    """

    min_height_m: float = 0.15
    low_hold_s: float = 1.0
    stall_window_s: float = 5.0
    stall_fraction: float = 0.25
    stall_min_command_mps: float = 0.1
    idle_window_s: float = 30.0
    idle_min_progress_m: float = 0.1
    near_miss_height_m: float = 0.20
    near_miss_rearm_m: float = 0.24


class FallDetector:
    """Applies :class:`FallConfig` tick by tick."""

    def __init__(self, config: FallConfig, control_dt: float) -> None:
        self.cfg = config
        self.dt = control_dt
        self._hist: deque[tuple[float, float]] = deque()  # (x, cumulative command) per tick
        self._cum = 0.0
        self._n_stall = max(1, round(config.stall_window_s / control_dt))
        self._n_idle = max(self._n_stall, round(config.idle_window_s / control_dt))
        self._n_low = max(1, round(config.low_hold_s / control_dt))
        self._low_ticks = 0

    def reset(self) -> None:
        """Start a new walk (after a reset of the robot)."""
        self.restart_progress_window()
        self._low_ticks = 0

    def restart_progress_window(self) -> None:
        """Judge progress afresh from this tick (the stall recovery's try gets the whole window)."""
        self._hist.clear()
        self._cum = 0.0

    def check(
        self, x: float, height_above_ground: float, trunk_on_ground: bool, command: float
    ) -> str | None:
        """The fall reason at this tick, or None."""
        self._low_ticks = self._low_ticks + 1 if height_above_ground < self.cfg.min_height_m else 0
        if self._low_ticks >= self._n_low:
            return "trunk_low"
        if trunk_on_ground:
            return "trunk_contact"
        # ring of (x, cumulative command) per tick: window sums in O(1)
        self._cum += command
        hist = self._hist
        hist.append((x, self._cum))
        if len(hist) > self._n_idle + 1:
            hist.popleft()
        n = len(hist)
        if n > self._n_stall:
            x_then, cum_then = hist[n - 1 - self._n_stall]
            mean_cmd = (self._cum - cum_then) / self._n_stall
            expected = mean_cmd * self.cfg.stall_window_s
            if mean_cmd >= self.cfg.stall_min_command_mps and x - x_then < self.cfg.stall_fraction * expected:
                return "stalled"
        if n > self._n_idle and x - hist[0][0] < self.cfg.idle_min_progress_m:
            return "stalled"
        return None
