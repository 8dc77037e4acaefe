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


class ProgressWindow:
    """Progress along the course against the commanded distance, over the last ticks.

    One ring of (x, cumulative forward command) per tick: any window's sums in O(1). The fall
    detector's stall rule and the stall recovery both judge progress with it.

    Args:
        control_dt: control period (s).
        longest: the longest window (ticks) that will be asked for.
    """

    def __init__(self, control_dt: float, longest: int) -> None:
        self.dt = control_dt
        self._hist: deque[tuple[float, float]] = deque(maxlen=longest + 1)
        self._cum = 0.0

    def clear(self) -> None:
        """Forget the history (a new walk, or a fresh judgement from this tick)."""
        self._hist.clear()
        self._cum = 0.0

    def push(self, x_m: float, command_mps: float) -> None:
        """Record this tick's trunk x and forward command."""
        self._cum += command_mps
        self._hist.append((x_m, self._cum))

    def over(self, ticks: int) -> tuple[float, float, float] | None:
        """(progress m, mean command m/s, commanded distance m) over the last ``ticks`` ticks;
        None until that much history exists."""
        hist = self._hist
        n = len(hist)
        if n <= ticks:
            return None
        x_now, cum_now = hist[-1]
        x_then, cum_then = hist[n - 1 - ticks]
        mean_cmd = (cum_now - cum_then) / ticks
        return x_now - x_then, mean_cmd, mean_cmd * (ticks * self.dt)

    def stalled(self, ticks: int, fraction: float, min_command_mps: float) -> bool:
        """Over the last ``ticks`` ticks the mean command was at least ``min_command_mps`` and the
        progress below ``fraction`` of the commanded distance."""
        got = self.over(ticks)
        if got is None:
            return False
        progress, mean_cmd, expected = got
        return mean_cmd >= min_command_mps and progress < fraction * expected


class FallDetector:
    """Applies :class:`FallConfig` tick by tick."""

    def __init__(self, config: FallConfig, control_dt: float) -> None:
        self.cfg = config
        self.dt = control_dt
        self._n_stall = max(1, round(config.stall_window_s / control_dt))
        self._n_idle = max(self._n_stall, round(config.idle_window_s / control_dt))
        self._n_low = max(1, round(config.low_hold_s / control_dt))
        self._low_ticks = 0
        self._window = ProgressWindow(control_dt, self._n_idle)

    def reset(self) -> None:
        """Start a new walk (after a reset of the robot)."""
        self.restart_progress_window()
        self._low_ticks = 0

    def restart_progress_window(self) -> None:
        """Judge progress afresh from this tick (the stall recovery's try gets the whole window)."""
        self._window.clear()

    def check(
        self, x: float, height_above_ground: float, trunk_on_ground: bool, command: float
    ) -> str | None:
        """The fall reason at this tick, or None."""
        self._low_ticks = self._low_ticks + 1 if height_above_ground < self.cfg.min_height_m else 0
        if self._low_ticks >= self._n_low:
            return "trunk_low"
        if trunk_on_ground:
            return "trunk_contact"
        window = self._window
        window.push(x, command)
        cfg = self.cfg
        if window.stalled(self._n_stall, cfg.stall_fraction, cfg.stall_min_command_mps):
            return "stalled"
        idle = window.over(self._n_idle)
        if idle is not None and idle[0] < cfg.idle_min_progress_m:
            return "stalled"
        return None
