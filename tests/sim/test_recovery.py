"""The robot's own stall recovery: the manoeuvre's shape and bounds, and its effect in a run."""

from __future__ import annotations

import itertools

import pytest

from panos.sim.recovery import MAX_BOOST_MPS, StallRecovery, StallRecoveryConfig
from panos.sim.runner import run_course

DT = 0.02


def _drive(rec: StallRecovery, ticks: int, sent: float, x_of_tick: object = None) -> list[float]:
    """Gait commands for ``ticks`` ticks of a robot that stays at x = 0 (or follows ``x_of_tick``)."""
    out = []
    for k in range(ticks):
        x = x_of_tick(k) if callable(x_of_tick) else 0.0
        out.append(rec.command(k * DT, x, sent))
    return out


def test_a_stopped_gait_gets_a_ramped_bounded_boost_then_the_sent_command() -> None:
    cfg = StallRecoveryConfig(window_s=2.0, boost_mps=0.5, boost_s=1.0, max_tries=1)
    rec = StallRecovery(cfg, DT)
    gait = _drive(rec, 400, 0.3)
    window = round(cfg.window_s / DT)
    assert gait[:window] == [0.3] * window  # nothing before the window has filled
    assert rec.total == 1 and rec.events[0].attempt == 1
    boosted = [g for g in gait if g > 0.3 + 1e-9]
    assert max(boosted) == pytest.approx(0.5)
    steps = [abs(b - a) for a, b in itertools.pairwise(gait)]
    assert max(steps) <= cfg.slew_mps_per_tick + 1e-9  # ramped in and out
    held = sum(1 for g in gait if abs(g - 0.5) < 1e-9)
    assert held == round(cfg.boost_s / DT)
    assert gait[-1] == 0.3  # back on the sent command, and no second try (max_tries = 1)


def test_tries_are_limited_per_walk_and_a_reset_starts_a_new_walk() -> None:
    rec = StallRecovery(StallRecoveryConfig(max_tries=2, cooldown_s=0.0), DT)
    _drive(rec, 3000, 0.3)
    assert rec.tries == 2 and rec.total == 2
    rec.reset()
    _drive(rec, 200, 0.3)  # one window and one manoeuvre
    assert rec.tries == 1 and rec.total == 3


def test_progress_or_a_fast_command_triggers_nothing() -> None:
    walking = StallRecovery(StallRecoveryConfig(), DT)
    gait = _drive(walking, 1000, 0.3, x_of_tick=lambda k: 0.3 * k * DT)
    assert walking.total == 0 and set(gait) == {0.3}
    fast = StallRecovery(StallRecoveryConfig(boost_mps=0.5), DT)
    _drive(fast, 1000, 0.8)  # at or above the boost there is nothing to add
    assert fast.total == 0
    off = StallRecovery(StallRecoveryConfig(enabled=False), DT)
    assert set(_drive(off, 1000, 0.3)) == {0.3} and off.total == 0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"boost_mps": MAX_BOOST_MPS + 0.1},
        {"boost_s": 0.0},
        {"max_tries": 99},
        {"progress_fraction": 1.5},
        {"window_s": 0.0},
    ],
)
def test_a_manoeuvre_beyond_its_caps_is_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="stall recovery"):
        StallRecoveryConfig(**kwargs)  # type: ignore[arg-type]


def test_a_run_that_never_stalls_is_bit_for_bit_the_run_without_recovery() -> None:
    on = run_course("test", 0.0, "constant:0.6", 1, camera=False, plot=False)
    off = run_course("test", 0.0, "constant:0.6", 1, camera=False, plot=False, stall_recovery=False)
    assert on["stall_recoveries"] == 0 and off["stall_recoveries"] == 0
    assert on["stall_recovery"] is True and off["stall_recovery"] is False
    for key in ("completion_time_s", "jerk_mean", "mean_slip", "sim_time_s", "fall_reason"):
        assert on[key] == off[key]


@pytest.mark.slow
def test_the_named_pebble_stall_walks_on_with_recovery() -> None:
    # mixed-b, 3 kg, seed 0 at 0.3 m/s: the walking policy's standing attractor on pebble at
    # x ~ 11 m (a stall at t ~ 60 s without the recovery)
    off = run_course(
        "mixed-b", 3.0, "constant:0.3", 0, camera=False, plot=False, max_time_s=70.0, stall_recovery=False
    )
    on = run_course("mixed-b", 3.0, "constant:0.3", 0, camera=False, plot=False, max_time_s=70.0)
    assert off["fall_reason"] == "stalled" and off["stall_recoveries"] == 0
    assert on["fall_reason"] == "timeout"  # still walking when the test's time ran out
    assert on["stall_recoveries"] == 1 and 10.0 < on["stall_recovery_x_m"][0] < 12.0


@pytest.mark.slow
def test_a_first_try_that_fails_gets_a_second_before_the_run_is_declared_stalled() -> None:
    # mixed, 5 kg, seed 0 at 0.3 m/s: a gravel stall at x ~ 14.15 m that one boost does not lift;
    # the fall detector's window restarts at each try, so the second try gets its time
    m = run_course("mixed", 5.0, "constant:0.3", 0, camera=False, plot=False, max_time_s=85.0)
    assert m["fall_reason"] == "timeout"  # walking on when the test's time ran out
    assert m["stall_recoveries"] == 2 and all(14.0 < x < 14.3 for x in m["stall_recovery_x_m"])
