"""Deployment sanity: a model refuses sensors that do not match its preset, says when they go missing,
and every decision can be recorded (live view / flight recorder)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from tests.data.bagfactory import write_bag
from typer.testing import CliRunner

from panos.cli import app
from panos.runtime.controller import SensorMismatchError
from panos.runtime.extras import MissingExtraError, require
from panos.runtime.factory import make_model_controller
from panos.runtime.protocols import LiveObservation


def test_missing_extra_names_it() -> None:
    with pytest.raises(MissingExtraError, match=r"pip install 'panos\[spot\]'"):
        require("panos_no_such_module", "spot")


def test_sim_run_refuses_a_model_of_another_robot(run_factory: Callable[[str], Path], tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app,
        [
            "sim",
            "run",
            "--course",
            "test",
            "--controller",
            f"model:{run_factory('spot_ros1')}",
            "--out",
            str(tmp_path / "r"),
        ],
    )
    assert result.exit_code == 1
    assert result.exception is None or isinstance(result.exception, SystemExit)
    text = result.output + (result.stderr if result.stderr_bytes is not None else "")
    assert "Traceback" not in text
    assert "/spot/joint_states" in text and "/camera/color/image_raw" in text and "spot_ros1" in text
    assert not (tmp_path / "r" / "metrics.json").exists()


def _bag_messages(tmp_path: Path) -> list[tuple[str, object, int]]:
    from panos.data.bagio import BagSource

    bag = tmp_path / "bag"
    write_bag(bag, "sim", 1.0)
    with BagSource(bag) as src:
        return [(t, m, s) for t, s, m in src.messages(list(src.topics))]


def test_missing_sensors_are_said_on_the_console(run_factory: Callable[[str], Path], tmp_path: Path) -> None:
    msgs = _bag_messages(tmp_path)
    ctrl = make_model_controller(run_factory("sim"))
    said: list[str] = []
    ctrl.warn = said.append
    ctrl.reset(None)
    t0 = msgs[0][2]
    k = 0
    for step in range(300):  # 6 s at 50 Hz; the bag covers the first second only
        now = t0 + step * 20_000_000
        batch = []
        while k < len(msgs) and msgs[k][2] <= now:
            batch.append(msgs[k])
            k += 1
        ctrl.command(LiveObservation(step * 0.02, now, batch))
    warnings = [s for s in said if "sensors missing" in s]
    assert len(warnings) == 1  # once per outage, not every step
    assert "fallback 0.3 m/s" in warnings[0]
    summary = ctrl.summary()
    by = summary["by_reason"]
    assert by["image_stale"] + by["proprio_stale"] > 200  # every step after the bag fell back


def test_check_sensors_names_what_is_missing(run_factory: Callable[[str], Path], tmp_path: Path) -> None:
    msgs = [m for m in _bag_messages(tmp_path) if m[0] != "/sim/odometry"]
    ctrl = make_model_controller(run_factory("sim"))
    ctrl.reset(None)
    for topic, msg, stamp in msgs:
        ctrl.sensors.push(topic, msg, stamp)
    with pytest.raises(SensorMismatchError) as info:
        ctrl.check_sensors(msgs[-1][2], {t for t, _, _ in msgs})
    assert info.value.missing == ["/sim/odometry"]


def test_sim_decisions_are_recorded_to_mcap(run_factory: Callable[[str], Path], tmp_path: Path) -> None:
    pytest.importorskip("foxglove")
    from mcap.reader import make_reader

    from panos.runtime.view import DecisionView, RecordedController
    from panos.sim.runner import run_course

    path = tmp_path / "sim.mcap"
    model = make_model_controller(run_factory("sim"))
    model.head.payload_estimate_kg = 3.5  # a head that estimates the payload
    ctrl = RecordedController(model, DecisionView(path, live=False))
    run_course("test", 0.0, ctrl, 0, max_time_s=1.5, plot=False)  # type: ignore[arg-type]
    ctrl.close()
    decisions, frames = [], 0
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic == "/panos/decision":
                decisions.append(json.loads(message.data))
            elif channel.topic == "/panos/camera":
                assert schema is not None and schema.name == "foxglove.CompressedImage"
                frames += 1
    assert len(decisions) == 76  # 0 … 1.5 s at 50 Hz, every step
    assert frames >= 10  # 10 Hz camera, each frame with the attention over it
    keys = {"sent_mps", "predicted_mps", "confidence", "slip", "payload_kg", "intervention"}
    assert keys <= set(decisions[-1])
    late = decisions[-1]
    assert late["predicted_mps"] == pytest.approx(0.8, abs=0.1) and 0.3 <= late["sent_mps"] <= 1.2
    assert np.isfinite(late["slip"]) and late["payload_kg"] == pytest.approx(3.5)
    assert decisions[0]["intervention"] == "image_stale"  # no frame encoded yet: fallback
