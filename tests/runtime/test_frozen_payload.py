"""``make_model_controller(..., freeze_payload_after_s=…)``: the ``panos-frozen`` ablation's controller."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from panos.model.payload import FrozenPayloadTracker, PayloadEstimator, PayloadTracker


@pytest.mark.parametrize("freeze", [None, 1.0])
def test_the_model_controller_can_freeze_its_payload_estimate(
    run_factory: Callable[[str], Path], monkeypatch: pytest.MonkeyPatch, freeze: float | None
) -> None:
    from panos.model.predictor import SpeedPredictor
    from panos.runtime.factory import make_model_controller

    estimator = PayloadEstimator(w_lin=[0.0], w_abs=[0.0], bias=1.0)
    monkeypatch.setattr(SpeedPredictor, "payload_tracker", lambda self: PayloadTracker(estimator))
    ctrl = make_model_controller(run_factory("sim"), head="torch", freeze_payload_after_s=freeze)
    if freeze is None:
        assert type(ctrl.payload_tracker) is PayloadTracker
    else:
        assert isinstance(ctrl.payload_tracker, FrozenPayloadTracker)
        assert ctrl.payload_tracker.after_s == freeze


def test_freezing_without_an_estimator_changes_nothing(run_factory: Callable[[str], Path]) -> None:
    from panos.runtime.factory import make_model_controller

    ctrl = make_model_controller(run_factory("sim"), head="torch", freeze_payload_after_s=1.0)
    assert ctrl.payload_tracker is None  # the tiny run has no payload estimator
