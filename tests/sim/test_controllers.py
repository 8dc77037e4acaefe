"""Controller specs and the schedule's lookahead."""

from __future__ import annotations

import pytest

from panos.sim.controllers import (
    ConstantController,
    ControlObservation,
    ScheduleController,
    SpeedController,
    parse_controller,
)
from panos.sim.courses import get_course
from panos.sim.falls import FallConfig, FallDetector


def test_parse_constant_and_schedule() -> None:
    c = parse_controller("constant:0.6")
    assert isinstance(c, ConstantController) and isinstance(c, SpeedController)
    assert c.command(ControlObservation(t_s=0.0, x_m=3.0)) == 0.6
    assert repr(c) == "constant:0.6"
    s = parse_controller("schedule:0.9,0.9,0.45,0.3,0.9")
    assert isinstance(s, ScheduleController) and not s.needs_camera


def test_schedule_switches_before_rougher_patch() -> None:
    s = ScheduleController([0.9, 0.9, 0.45, 0.3, 0.9], lookahead_m=0.5)
    s.reset(get_course("mixed"))

    def at(x: float) -> float:
        return s.command(ControlObservation(t_s=0.0, x_m=x))

    assert at(11.0) == 0.9
    assert at(11.6) == 0.45  # within the lookahead of gravel
    assert at(17.7) == 0.3
    assert at(23.7) == 0.3  # speeds up only once on the easier patch
    assert at(24.1) == 0.9
    with pytest.raises(ValueError, match="patches"):
        ScheduleController([1.0, 1.0]).reset(get_course("mixed"))


@pytest.mark.parametrize("spec", ["constant", "constant:x", "schedule:", "warp:1", "constant:-1"])
def test_bad_specs(spec: str) -> None:
    with pytest.raises(ValueError):
        parse_controller(spec)


def test_model_spec_missing_run_dir(tmp_path) -> None:
    with pytest.raises((FileNotFoundError, RuntimeError)):
        parse_controller(f"model:{tmp_path / 'missing'}")


def test_fall_rules() -> None:
    det = FallDetector(FallConfig(), control_dt=0.02)
    # low for a moment is a near miss; low for low_hold_s (1 s = 50 ticks) is down
    assert [det.check(0.0, 0.10, False, 1.0) for _ in range(50)][-2:] == [None, "trunk_low"]
    assert det.check(0.0, 0.30, True, 1.0) == "trunk_contact"
    det.reset()
    reason = None
    for _ in range(400):  # 8 s commanded at 1 m/s without moving
        reason = det.check(0.0, 0.30, False, 1.0) or reason
    assert reason == "stalled"
    det.reset()
    for k in range(400):  # walking as commanded is fine, tilt does not matter here
        assert det.check(0.02 * k, 0.30, False, 1.0) is None
