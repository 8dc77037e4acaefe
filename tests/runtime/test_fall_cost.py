"""A price of a fall given at run time: refused where there is no hazard to price."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from panos.runtime.factory import make_model_controller
from panos.sim.controllers import parse_controller


def test_a_run_without_a_hazard_model_refuses_a_price(run_factory: Callable[[str], Path]) -> None:
    run = run_factory("sim")
    assert not (run / "hazard.json").exists()
    with pytest.raises(ValueError, match="hazard"):
        make_model_controller(run, fall_cost_s=600.0)
    assert make_model_controller(run).fall_cost_s is None  # no price asked: the head as trained


def test_only_a_model_controller_takes_a_price() -> None:
    with pytest.raises(ValueError, match="model:RUN_DIR"):
        parse_controller("constant:0.5", fall_cost_s=600.0)
    assert parse_controller("constant:0.5").command  # unchanged without one
