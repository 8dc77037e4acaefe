"""The ``auto`` head of a run with a payload estimator: the head with its payload input on
onnxruntime (``RUN_DIR/head_payload.onnx``), computing what ``SpeedPredictor.predict`` does, and
torch whenever the export cannot be had."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from tests.runtime.conftest import make_payload_run

from panos.model.predictor import SpeedPredictor
from panos.runtime.factory import PAYLOAD_HEAD_FILE, make_model_controller
from panos.runtime.onnx_head import OnnxHead


def _inputs(predictor: SpeedPredictor, n: int, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Tokens and raw proprio around the head's normalisation."""
    rng = np.random.default_rng(seed)
    model = predictor.head.model
    n_tokens, dim = predictor.token_shape
    tokens = model.token_mean.numpy() + model.token_std.numpy() * rng.normal(size=(n, n_tokens, dim))
    pmean, pstd = model.proprio_mean.numpy(), model.proprio_std.numpy()
    proprio = pmean + pstd * rng.normal(size=(n, len(pmean)))
    return tokens.astype(np.float32), proprio.astype(np.float32)


def test_the_auto_head_of_a_payload_run_is_onnx_and_computes_what_torch_does(tmp_path: Path) -> None:
    run = make_payload_run(tmp_path)
    ctrl = make_model_controller(run)
    head = ctrl.head
    assert isinstance(head, OnnxHead) and head.takes_payload
    assert head.path == run / PAYLOAD_HEAD_FILE and not (run / "model.onnx").exists()
    summary = ctrl.summary()
    assert summary["head"] == "onnx" and summary["head_fallback"] is None
    assert not list(run.glob(".head_payload.*"))  # the per-process export was renamed into place

    torch_head = SpeedPredictor.from_run(run)
    assert torch_head.has_payload_estimator
    tokens, proprio = _inputs(torch_head, 8)
    payloads = np.linspace(-1.0, 7.0, 8).astype(np.float32)
    cases: list[tuple[np.ndarray, np.ndarray, np.ndarray | float | None]] = [
        (tokens, proprio, None),  # the per-frame estimate
        (tokens, proprio, payloads),  # one windowed estimate per sample
        (tokens, proprio, 2.5),  # one for the batch
        (tokens[0], proprio[0], None),  # one sample, unbatched
        (tokens[:1], proprio[:1], 4.0),  # what the controller passes every control step
    ]
    for t, p, m in cases:
        s_want, c_want = torch_head.predict(t, p, payload_kg=m)
        s_got, c_got = head.predict(t, p, payload_kg=m)
        assert s_got.shape == s_want.shape and c_got.shape == c_want.shape
        assert np.abs(s_got - s_want).max() <= 1e-5 and np.abs(c_got - c_want).max() <= 1e-5
        assert torch_head.payload_estimate_kg is not None and head.payload_estimate_kg is not None
        assert head.payload_estimate_kg == pytest.approx(torch_head.payload_estimate_kg, abs=1e-5)
    # the comparisons above can fail: the speed reacts to the payload, and the per-frame estimate
    # is neither a constant nor what a given payload reports
    light, _ = head.predict(tokens, proprio, payload_kg=0.0)
    heavy, _ = head.predict(tokens, proprio, payload_kg=6.0)
    assert np.abs(light - heavy).min() > 1e-3
    frame = head.frame_payload_kg(proprio)
    assert np.std(frame) > 1e-2
    head.predict(tokens, proprio)
    assert head.payload_estimate_kg == pytest.approx(float(frame.mean()), abs=1e-5)
    assert head.payload_estimate_kg != pytest.approx(6.0, abs=0.5)


def test_a_stale_payload_head_is_exported_again_and_a_fresh_one_is_reused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import panos.runtime.export as export

    run = make_payload_run(tmp_path)
    path, weights = run / PAYLOAD_HEAD_FILE, run / "model.safetensors"
    path.write_bytes(b"not an onnx graph")  # left over from older weights: loading it would fail
    before = weights.stat().st_mtime - 60
    os.utime(path, (before, before))
    ctrl = make_model_controller(run)
    assert isinstance(ctrl.head, OnnxHead) and ctrl.head.takes_payload
    assert path.stat().st_mtime >= weights.stat().st_mtime and path.read_bytes() != b"not an onnx graph"

    def no_export(*args: object, **kwargs: object) -> float:
        raise AssertionError("a fresh export was exported again")

    monkeypatch.setattr(export, "export_payload_head", no_export)
    stamp = path.stat().st_mtime_ns
    again = make_model_controller(run)
    assert isinstance(again.head, OnnxHead) and again.summary()["head"] == "onnx"
    assert path.stat().st_mtime_ns == stamp


@pytest.mark.parametrize("failure", ["parity", "nan", "export", "parity raises"])
def test_the_auto_head_falls_back_to_torch_and_says_why(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failure: str
) -> None:
    import panos.runtime.export as export

    run = make_payload_run(tmp_path)
    if failure == "export":

        def broken(*args: object, **kwargs: object) -> None:
            raise RuntimeError("no exporter here")

        monkeypatch.setattr(export, "export_graph", broken)
    elif failure == "parity raises":

        def unreadable(*args: object, **kwargs: object) -> float:
            raise RuntimeError("the written graph does not load")

        monkeypatch.setattr(export, "payload_head_parity", unreadable)
    else:
        diff = 1e-3 if failure == "parity" else math.nan
        monkeypatch.setattr(export, "payload_head_parity", lambda *args, **kwargs: diff)
    ctrl = make_model_controller(run)
    assert isinstance(ctrl.head, SpeedPredictor)
    summary = ctrl.summary()
    assert summary["head"] == "torch"
    assert PAYLOAD_HEAD_FILE in summary["head_fallback"]
    assert ("parity" if failure in ("parity", "nan") else "RuntimeError") in summary["head_fallback"]
    assert not _leftovers(run)  # nothing half-made is left for the next run to load


def _leftovers(run: Path) -> bool:
    """Any payload head file or per-process export left in the run."""
    return (run / PAYLOAD_HEAD_FILE).exists() or bool(list(run.glob(".head_payload*")))


def test_the_onnx_head_of_a_payload_run_uses_the_payload_graph_once_written(tmp_path: Path) -> None:
    from panos.runtime.export import export_onnx

    run = make_payload_run(tmp_path)
    export_onnx(run, run / "model.onnx")
    alone = make_model_controller(run, head="onnx").head
    assert isinstance(alone, OnnxHead) and not alone.takes_payload  # the head alone, as before
    make_model_controller(run)  # "auto" writes head_payload.onnx
    ctrl = make_model_controller(run, head="onnx")
    assert isinstance(ctrl.head, OnnxHead) and ctrl.head.path == run / PAYLOAD_HEAD_FILE
    assert ctrl.head.takes_payload and ctrl.summary()["head"] == "onnx"
    # a payload graph older than the weights is not taken: the head alone runs until "auto" redoes it
    old = (run / "model.safetensors").stat().st_mtime - 60
    os.utime(run / PAYLOAD_HEAD_FILE, (old, old))
    stale = make_model_controller(run, head="onnx").head
    assert isinstance(stale, OnnxHead) and stale.path == run / "model.onnx"
