"""Stall recovery: the simulated robot's own locomotion layer steps out of a stopped gait.

The Go2's walking policy has a standing attractor at low forward commands: when a foot wedges
against a stone at 0.3 m/s the gait stops and stays stopped, while 0.45 m/s from the same state
walks on at once (``docs/course.md``, "The slow end"). A real robot's built-in locomotion
controller sits below whatever sends it velocity commands, so the recovery lives here, between the
command a controller sends and the command the walking policy sees: every controller (constant
speeds, references and learned heads alike) gets it, and none of them can tell it is there except
through the counted events.

The manoeuvre is bounded: at most ``max_tries`` per walk, a gait command of at most
``boost_mps`` for ``boost_s``, ramped in and out at the robot's own slew limit. Each try restarts
the fall detector's stall window (the session does it), so a try gets its time to work; a stall
that survives the last try still trips the stall rule, as it would without the recovery, at most
``max_tries`` × (``window_s`` + ``boost_s`` + ``cooldown_s`` + ramps) later.
"""

from __future__ import annotations

from dataclasses import dataclass

from panos.sim.falls import ProgressWindow

#: Names this recovery's behaviour in run caches: a change that alters what it does gets a new one.
#: ``s1``: as now, but the fall detector's stall window ran on through a manoeuvre, so a robot freed
#: too slowly was declared stalled before its second try; ``s2`` restarts that window at each try.
RECOVERY_VERSION = "s2"

#: Hard caps of the manoeuvre (a configuration cannot ask for more).
MAX_BOOST_MPS = 0.6
MAX_BOOST_S = 2.0
MAX_TRIES = 5


@dataclass(frozen=True)
class StallRecoveryConfig:
    """Settings of :class:`StallRecovery`.

    Attributes:
        enabled: off reproduces runs without recovery exactly (the policy sees the sent command).
        window_s: progress is judged over this window; it is shorter than the fall detector's
            stall window (5 s) so that the recovery acts before the run is declared stalled.
        progress_fraction: stalled if the progress along the course over ``window_s`` is below this
            fraction of the commanded distance.
        min_command_mps: below this mean command over the window there is nothing to recover.
        boost_mps: forward gait command while stepping out (never below the sent command).
        boost_s: how long the boost is held once reached.
        slew_mps_per_tick: ramp of the gait command into and out of the boost.
        max_tries: manoeuvres allowed per walk (a reset starts a new walk).
        cooldown_s: after a manoeuvre, the window must refill before the next one.
    """

    enabled: bool = True
    window_s: float = 2.0
    progress_fraction: float = 0.25
    min_command_mps: float = 0.15
    boost_mps: float = 0.5
    boost_s: float = 1.0
    slew_mps_per_tick: float = 0.05
    max_tries: int = 3
    cooldown_s: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 < self.boost_mps <= MAX_BOOST_MPS:
            raise ValueError(
                f"stall recovery boost_mps must be in (0, {MAX_BOOST_MPS}], got {self.boost_mps}"
            )
        if not 0.0 < self.boost_s <= MAX_BOOST_S:
            raise ValueError(f"stall recovery boost_s must be in (0, {MAX_BOOST_S}], got {self.boost_s}")
        if not 0 <= self.max_tries <= MAX_TRIES:
            raise ValueError(f"stall recovery max_tries must be in [0, {MAX_TRIES}], got {self.max_tries}")
        if self.window_s <= 0 or self.slew_mps_per_tick <= 0 or self.cooldown_s < 0:
            raise ValueError("stall recovery window_s and slew_mps_per_tick must be > 0, cooldown_s ≥ 0")
        if not 0.0 < self.progress_fraction < 1.0:
            raise ValueError(
                f"stall recovery progress_fraction must be in (0, 1), got {self.progress_fraction}"
            )


@dataclass(frozen=True)
class RecoveryEvent:
    """One started manoeuvre: when, where, and which try of the walk it was."""

    t_s: float
    x_m: float
    attempt: int


class StallRecovery:
    """Turns the sent forward command into the gait command, tick by tick.

    Args:
        config: the settings.
        control_dt: control period (s).
    """

    def __init__(self, config: StallRecoveryConfig, control_dt: float) -> None:
        self.cfg = config
        self.dt = control_dt
        self._n_window = max(1, round(config.window_s / control_dt))
        self._n_hold = max(1, round(config.boost_s / control_dt))
        self._n_cooldown = round(config.cooldown_s / control_dt)
        self._window = ProgressWindow(control_dt, self._n_window)
        self.events: list[RecoveryEvent] = []
        """Manoeuvres started since the session began, in order."""
        self._reset_walk()

    def _reset_walk(self) -> None:
        self._window.clear()
        self.tries = 0
        self._gait = 0.0  # last gait command while a manoeuvre runs
        self._holding = 0  # ticks left at the boost
        self._active = False
        self._blocked = 0  # ticks before detection may fire again

    def reset(self) -> None:
        """A new walk (after a reset of the robot): the tries count starts again."""
        self._reset_walk()

    @property
    def total(self) -> int:
        """Manoeuvres started since the session began (all walks)."""
        return len(self.events)

    @property
    def active(self) -> bool:
        """A manoeuvre is under way."""
        return self._active

    def command(self, t_s: float, x_m: float, sent_vx: float) -> float:
        """The forward gait command for this tick, given the sent command and the trunk's x."""
        if not self.cfg.enabled:
            return sent_vx
        if self._active:
            return self._step_manoeuvre(sent_vx)
        self._window.push(x_m, sent_vx)
        if self._blocked > 0:
            self._blocked -= 1
            return sent_vx
        if self.tries >= self.cfg.max_tries or sent_vx >= self.cfg.boost_mps:
            return sent_vx  # no tries left; at or above the boost there is nothing to add
        cfg = self.cfg
        if self._window.stalled(self._n_window, cfg.progress_fraction, cfg.min_command_mps):
            self.tries += 1
            self.events.append(RecoveryEvent(t_s=t_s, x_m=x_m, attempt=self.tries))
            self._active = True
            self._holding = self._n_hold
            self._gait = sent_vx
            return self._step_manoeuvre(sent_vx)
        return sent_vx

    def _step_manoeuvre(self, sent_vx: float) -> float:
        slew = self.cfg.slew_mps_per_tick
        target = max(sent_vx, self.cfg.boost_mps) if self._holding > 0 else sent_vx
        self._gait += min(max(target - self._gait, -slew), slew)
        if self._holding > 0 and self._gait >= target - 1e-9:
            self._holding -= 1
        elif self._holding == 0 and abs(self._gait - sent_vx) <= 1e-9:
            # back on the sent command: judge progress afresh from here
            self._active = False
            self._window.clear()
            self._blocked = self._n_cooldown
            return sent_vx
        return self._gait
