"""The model controller with fake sensors, encoder and head that follow the documented contracts."""

from __future__ import annotations

import math
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from panos.runtime.controller import ModelController, SensorMismatchError
from panos.runtime.protocols import LiveObservation
from panos.runtime.regulator import Regulator, RegulatorConfig, regulator_config

NS = 1_000_000_000
CAMERA, JOINTS = "/cam", "/joints"


class FakeSensors:
    """OnlineSensors-shaped: camera frames and a 2-feature proprio stream, with the same staleness
    rule (None once older than the tolerance)."""

    def __init__(self, image_tol_s: float = 0.5, proprio_tol_s: float = 0.1) -> None:
        self.feature_names = ["b", "a"]
        self.frames: list[tuple[int, np.ndarray]] = []
        self.proprio_samples: list[tuple[int, np.ndarray]] = []
        self.image_tol_s, self.proprio_tol_s = image_tol_s, proprio_tol_s

    def push(self, topic: str, msg: Any, stamp_ns: int) -> None:
        if topic == CAMERA:
            self.frames.append((stamp_ns, msg))
        elif topic == JOINTS:
            self.proprio_samples.append((stamp_ns, np.asarray(msg, dtype=np.float32)))

    def proprio(self, now_ns: int) -> tuple[np.ndarray | None, float]:
        past = [(s, v) for s, v in self.proprio_samples if s <= now_ns]
        if not past or (now_ns - past[-1][0]) / NS > self.proprio_tol_s:
            return None, math.inf
        return past[-1][1], (now_ns - past[-1][0]) / NS

    def image(self, now_ns: int) -> tuple[np.ndarray | None, float]:
        past = [(s, v) for s, v in self.frames if s <= now_ns]
        if not past or (now_ns - past[-1][0]) / NS > self.image_tol_s:
            return None, math.inf
        return past[-1][1], (now_ns - past[-1][0]) / NS


class FakeModel:
    """Encoder: image mean → one token. Head: speed = token + proprio['a'], confidence 1."""

    payload_estimate_kg: float | None = None  # no payload estimate (the Head protocol's attribute)

    def __init__(self, nan: bool = False) -> None:
        self.encoded = 0
        self.nan = nan
        self.seen_proprio: list[np.ndarray] = []

    def encode_images(self, images: np.ndarray) -> np.ndarray:
        self.encoded += 1
        batch = images[None] if images.ndim == 3 else images
        return batch.reshape(len(batch), 1, -1).mean(axis=2, keepdims=True).astype(np.float32) / 255.0

    def predict(self, tokens: np.ndarray, proprio: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.seen_proprio.append(proprio[0].copy())
        speed = tokens[:, 0, 0] + proprio[:, 0]
        if self.nan:
            speed = speed * np.nan
        return speed, np.ones(len(speed))


Obs = LiveObservation


def _drive(ctrl: ModelController, seconds: float, camera_until_s: float = 1e9) -> list[float]:
    """50 Hz control, 10 Hz camera (image value 102 → token 0.4), 50 Hz proprio (a = 0.5, b = 9)."""
    out = []
    image = np.full((4, 4, 3), 102, np.uint8)
    for k in range(int(seconds * 50)):
        t = k * 0.02
        stamp = int(t * NS)
        msgs: list[tuple[str, Any, int]] = [(JOINTS, [9.0, 0.5], stamp)]
        if k % 5 == 0 and t < camera_until_s:
            msgs.append((CAMERA, image, stamp))
        out.append(ctrl.command(Obs(t, stamp, msgs)))
    return out


def _controller(model: FakeModel, caution: float = 0.0, async_encode: bool = False) -> ModelController:
    return ModelController(
        encoder=model,
        head=model,
        proprio_features=["a", "b"],
        sensors_factory=FakeSensors,
        regulator=Regulator(RegulatorConfig(caution=caution)),
        async_encode=async_encode,
    )


def test_tracks_prediction_encodes_once_per_frame_and_reorders_proprio() -> None:
    model = FakeModel()
    ctrl = _controller(model)
    ctrl.reset(None)
    out = _drive(ctrl, 4.0)
    assert out[-1] == pytest.approx(0.9, abs=1e-3)  # 0.4 (token) + 0.5 (feature 'a')
    assert model.encoded == 40  # 10 Hz × 4 s: once per frame, not per control step (200 calls)
    assert np.allclose(model.seen_proprio[-1], [0.5, 9.0])  # reordered to the head's order
    summary = ctrl.summary()
    assert summary["mean_predicted_mps"] == pytest.approx(0.9) and summary["mean_confidence"] == 1.0


def test_camera_loss_falls_back_within_one_period() -> None:
    model = FakeModel()
    ctrl = _controller(model)
    ctrl.reset(None)
    out = _drive(ctrl, 4.0, camera_until_s=2.0)
    limits = ctrl.regulator.config.limits
    last_frame = 1.9  # frames at 0, 0.1, …, 1.9
    t = np.arange(len(out)) * 0.02
    late = np.array(out)[t >= last_frame + limits.image_timeout_s + limits.control_period_s]
    assert late.size and late.max() <= limits.fallback_mps + 1e-12
    assert ctrl.summary()["by_reason"]["image_stale"] >= late.size


def test_nan_head_output_is_guarded() -> None:
    ctrl = _controller(FakeModel(nan=True))
    ctrl.reset(None)
    out = _drive(ctrl, 1.0)
    assert max(out) <= ctrl.regulator.config.limits.fallback_mps
    assert ctrl.summary()["by_reason"]["nonfinite"] > 40


def test_missing_feature_is_refused() -> None:
    model = FakeModel()
    with pytest.raises(SensorMismatchError, match="proprio feature") as refused:
        ModelController(model, model, ["a", "zzz"], FakeSensors, Regulator())
    assert refused.value.missing == ["zzz"]


def test_async_worker_encodes_off_the_control_path() -> None:
    model = FakeModel()
    ctrl = _controller(model, async_encode=True)
    ctrl.reset(None)
    try:
        out: list[float] = []
        for _ in range(3):
            out += _drive(ctrl, 1.0)
            time.sleep(0.05)
        assert model.encoded >= 1
        assert max(out) > ctrl.regulator.config.limits.fallback_mps  # tokens arrived and were used
    finally:
        ctrl.close()


def test_regulator_config_overrides() -> None:
    cfg = regulator_config(0.7, v_max_mps=1.0, smoothing_tau_s=0.1)
    assert cfg.caution == 0.7 and cfg.limits.v_max_mps == 1.0 and cfg.smoothing_tau_s == 0.1
    with pytest.raises(ValueError):
        regulator_config(None, not_a_setting=1)


def test_onnx_head_matches_torch(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from panos.runtime.onnx_head import OnnxHead

    class Head(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.lin = torch.nn.Linear(8 + 3, 2)

        def forward(self, tokens: Any, proprio: Any) -> tuple[Any, Any]:
            z = self.lin(torch.cat([tokens.mean(1), proprio], -1))
            return torch.relu(z[:, 0]), torch.sigmoid(z[:, 1])

    head = Head().eval()
    path = tmp_path / "model.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            head,
            (torch.zeros(1, 4, 8), torch.zeros(1, 3)),
            str(path),
            input_names=["tokens", "proprio"],
            output_names=["speed", "confidence"],
            dynamic_axes={"tokens": {0: "b"}, "proprio": {0: "b"}},
            dynamo=False,
        )
    rng = np.random.default_rng(0)
    tokens = rng.standard_normal((5, 4, 8)).astype(np.float32)
    proprio = rng.standard_normal((5, 3)).astype(np.float32)
    speed, conf = OnnxHead(path).predict(tokens, proprio)
    with torch.no_grad():
        ts, tc = head(torch.from_numpy(tokens), torch.from_numpy(proprio))
    assert np.allclose(speed, ts.numpy(), atol=1e-5) and np.allclose(conf, tc.numpy(), atol=1e-5)
    one_speed, _ = OnnxHead(path).predict(tokens[0], proprio[0])
    assert one_speed.shape == (1,)
    with pytest.raises(FileNotFoundError):
        OnnxHead(tmp_path / "missing.onnx")


class PayloadAwareModel(FakeModel):
    """A head whose ``predict`` takes the windowed payload estimate: speed = token − 0.1·payload."""

    def __init__(self) -> None:
        super().__init__()
        self.seen_payload: list[float | None] = []

    def predict(
        self, tokens: np.ndarray, proprio: np.ndarray, payload_kg: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        self.seen_payload.append(payload_kg)
        speed = tokens[:, 0, 0] + 1.0 - 0.1 * (0.0 if payload_kg is None else payload_kg)
        return speed, np.ones(len(speed))


def test_payload_estimate_is_tracked_per_frame_and_fed_to_the_head() -> None:
    from panos.model.payload import PayloadEstimator, PayloadTracker

    # kg = 1 + 2·|a|: with a = 0.5 (see _drive) the estimate is 2 kg
    estimator = PayloadEstimator(w_lin=[0.0, 0.0], w_abs=[2.0, 0.0], bias=1.0)
    model = PayloadAwareModel()
    ctrl = ModelController(
        encoder=model,
        head=model,
        proprio_features=["a", "b"],
        sensors_factory=FakeSensors,
        regulator=Regulator(RegulatorConfig(caution=0.0)),
        payload_tracker=PayloadTracker(estimator),
    )
    ctrl.reset(None)
    out = _drive(ctrl, 3.0)
    assert ctrl.payload_estimate_kg == pytest.approx(2.0)
    assert model.seen_payload[-1] == pytest.approx(2.0)
    assert out[-1] == pytest.approx(0.4 + 1.0 - 0.2, abs=1e-3)
    assert ctrl.summary()["payload_estimate_kg"] == pytest.approx(2.0)
    assert ctrl.payload_estimate_run_mean_kg == pytest.approx(2.0)
    ctrl.reset(None)
    assert ctrl.payload_estimate_kg is None and ctrl.payload_estimate_run_mean_kg is None


@pytest.mark.parametrize("estimator", [True, False])
@pytest.mark.parametrize("head", ["auto", "torch", "onnx"])
def test_every_head_choice_builds_a_controller_for_a_trained_run(
    run_factory, tmp_path: Path, head: str, estimator: bool
) -> None:
    """ "auto" is ONNX with or without a payload estimator (the graph with the payload input for a run
    with one), "onnx" the exported graph, "torch" torch; the summary says which ran."""
    from tests.runtime.conftest import make_payload_run

    from panos.runtime.export import export_onnx
    from panos.runtime.factory import make_model_controller
    from panos.runtime.onnx_head import OnnxHead

    run = make_payload_run(tmp_path) if estimator else run_factory("sim")
    if head == "onnx":
        export_onnx(run, run / "model.onnx")
    ctrl = make_model_controller(run, head=head)
    assert isinstance(ctrl.head, OnnxHead) == (head != "torch")
    assert ctrl.summary()["head"] == ("torch" if head == "torch" else "onnx")
    if head == "auto":
        assert ctrl.head.takes_payload == estimator  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="head must be"):
        make_model_controller(run, head="tensorrt")
