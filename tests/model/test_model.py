"""Heads, pointer attention, selection, losses and stability signals on tiny random tensors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from panos.data.signals import fall_auc, fit_risk_scales, roc_auc, stability_risk
from panos.model.base import InferenceHead, ModelDims, NormStats
from panos.model.configuration import variant_config
from panos.model.factory import make_model
from panos.model.losses import DefaultLoss, DefaultLossConfig, PaperLoss, PaperLossConfig, select_confident

DIMS = ModelDims(n_tokens=6, token_dim=5, proprio_dim=4)


@pytest.mark.parametrize("variant", ["panos", "extero-only", "pca-vision"])
def test_shapes_and_attention_sums_to_one(variant: str) -> None:
    torch.manual_seed(0)
    model = make_model(variant_config(variant), DIMS)
    out = model(torch.randn(3, 6, 5), torch.randn(3, 4))
    assert out.speed.shape == out.confidence.shape == (3,)
    assert out.context.shape == (3, 5) and out.attention.shape == (3, 6)
    torch.testing.assert_close(out.attention.sum(dim=1), torch.ones(3))
    assert ((out.confidence >= 0) & (out.confidence <= 1)).all()


def test_proprio_changes_attention_only_when_used() -> None:
    torch.manual_seed(0)
    tokens = torch.randn(1, 6, 5).expand(2, -1, -1)
    proprio = torch.randn(2, 4)
    panos = make_model(variant_config("panos"), DIMS)(tokens, proprio)
    extero = make_model(variant_config("extero-only"), DIMS)(tokens, proprio)
    assert not torch.allclose(panos.attention[0], panos.attention[1])
    torch.testing.assert_close(extero.attention[0], extero.attention[1])
    torch.testing.assert_close(extero.speed[0], extero.speed[1])


def test_normalisation_buffers_are_saved() -> None:
    model = make_model(variant_config("panos"), DIMS)
    stats = NormStats(np.ones(5), 2 * np.ones(5), np.zeros(4), np.ones(4), 0.7, 0.3, 0.0, 0.5)
    model.set_normalisation(stats)
    state = model.state_dict()
    assert float(state["speed_mean"]) == pytest.approx(0.7) and float(state["slip_hi"]) == 0.5
    assert torch.equal(state["token_std"], torch.full((5,), 2.0))
    conf = model.confidence_from_slip(torch.tensor([0.0, 0.25, 1.0]))
    torch.testing.assert_close(conf, torch.tensor([1.0, 0.5, 0.0]))


def test_selection_picks_confident_sequences() -> None:
    context = torch.ones(8, 3)
    confidence = torch.tensor([0.1, 0.9, 0.2, 0.8, 0.3, 0.05, 0.95, 0.4])
    chosen = set(select_confident(context, confidence, 0.375).tolist())
    assert chosen == {1, 3, 6}
    context[0] *= 100  # a dominating context wins even with low confidence: ‖c‖·Confidence
    assert 0 in set(select_confident(context, confidence, 0.125).tolist())


def _batch(n: int = 16) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {
        "tokens": torch.randn(n, 6, 5, generator=g),
        "proprio": torch.randn(n, 4, generator=g),
        "v_applied": torch.rand(n, generator=g),
        "slip": torch.rand(n, generator=g),
        "target": torch.rand(n, generator=g),
        "weight": torch.rand(n, generator=g),
        "confidence_target": torch.rand(n, generator=g),
    }


def test_paper_loss_alpha_gradient_always_raises_alpha() -> None:
    model = make_model(variant_config("panos"), DIMS)
    loss = PaperLoss(PaperLossConfig(alpha_init=0.0))
    batch = _batch()
    out = loss(model(batch["tokens"], batch["proprio"]), batch, model)
    out.total.backward()
    assert loss.alpha.grad is not None and float(loss.alpha.grad) < 0  # descent increases α
    assert float(loss.alpha.grad) == pytest.approx(-float(out.terms["l_slip"]))
    loss.alpha.data.fill_(1e3)  # α large: clamp active, no gradient reaches the head
    model.zero_grad()
    out = loss(model(batch["tokens"], batch["proprio"]), batch, model)
    assert float(out.terms["loss"]) == 0.0
    (out.total - loss.config.confidence_weight * out.terms["confidence"]).backward()
    head_grads = [p.grad for p in model.velocity_mlp.parameters()]
    assert all(g is None or float(g.abs().max()) == 0.0 for g in head_grads)


def test_default_loss_is_bounded_and_minimised_at_target() -> None:
    model = make_model(variant_config("panos"), DIMS)
    batch = _batch()
    loss = DefaultLoss(DefaultLossConfig(confidence_weight=0.0))
    out = model(batch["tokens"], batch["proprio"])
    value = loss(out, batch, model).total
    assert float(value) >= 0
    perfect = out._replace(speed=batch["target"])
    assert float(loss(perfect, batch, model).total) == 0.0


def test_onnx_signature_keeps_proprio_for_extero_only(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import onnxruntime as ort

    head = InferenceHead(make_model(variant_config("extero-only"), DIMS)).eval()
    path = tmp_path / "h.onnx"
    torch.onnx.export(
        head,
        (torch.zeros(2, 6, 5), torch.zeros(2, 4)),
        str(path),
        input_names=["tokens", "proprio"],
        output_names=["speed", "confidence"],
        dynamic_axes={"tokens": {0: "b"}, "proprio": {0: "b"}},
        dynamo=False,
    )
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["tokens", "proprio"]


def _signal_arrays(
    payload: float, speed: np.ndarray, rough: float, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    n = len(speed)
    return {
        "slip": (0.03 + (0.26 + 0.35 * rough) * speed) * (1 - 0.0275 * payload) + rng.normal(0, 0.01, n),
        "v_applied": speed - 0.04 * payload * speed,
        "v_command": speed,
        "effort_std": 2 + 0.6 * payload + speed + rng.normal(0, 0.05, n),
        "time_to_fall_s": np.full(n, np.nan),
    }


def test_stability_risk_carries_payload_where_slip_does_not() -> None:
    rng = np.random.default_rng(0)
    speed = np.full(200, 0.8)
    light = _signal_arrays(0.0, speed, 1.0, rng)
    heavy = _signal_arrays(4.0, speed, 1.0, rng)
    both = {k: np.concatenate([light[k], heavy[k]]) for k in light}
    risk = stability_risk(both)
    assert ((risk >= 0) & (risk <= 1)).all()
    assert both["slip"][200:].mean() < both["slip"][:200].mean()  # slip drops with payload …
    assert risk[200:].mean() > risk[:200].mean() + 0.1  # … the risk rises with it


def test_falls_raise_risk_and_auc() -> None:
    arrays = {
        "slip": np.array([0.05, 0.1, 0.1, 0.2]),
        "v_applied": np.ones(4),
        "v_command": np.ones(4),
        "effort_std": np.ones(4),
        "time_to_fall_s": np.array([np.inf, 3.0, 1.0, 0.0]),
    }
    risk = stability_risk(arrays, fit_risk_scales(arrays))
    assert risk[3] == pytest.approx(1.0) and risk[2] == pytest.approx(0.75) and risk[1] < 0.5
    assert fall_auc(risk, arrays["time_to_fall_s"]) == 1.0
    assert np.isnan(fall_auc(risk, np.full(4, np.nan)))  # no falls recorded: no AUC
    assert roc_auc(np.zeros(4), np.array([0, 1, 0, 1], bool)) == 0.5


def test_panos_reads_the_payload_estimate_and_the_blind_heads_do_not() -> None:
    torch.manual_seed(0)
    dims = ModelDims(n_tokens=6, token_dim=5, proprio_dim=4, payload=True)
    tokens = torch.randn(2, 6, 5)
    proprio = torch.randn(2, 4)
    heavy, light = torch.full((2,), 4.0), torch.zeros(2)
    for variant in ("panos", "extero-only", "pca-vision"):
        model = make_model(variant_config(variant), dims)
        model.set_payload_estimator(
            np.array([0.0, 0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]), 0.5, 2.0, 1.5
        )
        # the per-frame estimate (the ONNX path) is the linear estimator on |proprio|
        per_frame = model(tokens, proprio).payload
        assert per_frame is not None
        torch.testing.assert_close(per_frame, 0.5 + proprio[:, 0].abs())
        changed = not torch.allclose(model(tokens, proprio, heavy).speed, model(tokens, proprio, light).speed)
        assert changed == (variant == "panos"), variant
    assert "payload_w_abs" in make_model(variant_config("panos"), dims).state_dict()
    assert "payload_w_abs" not in make_model(variant_config("panos"), DIMS).state_dict()  # old runs load


def test_onnx_export_of_a_payload_aware_head(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import onnxruntime as ort

    torch.manual_seed(0)
    dims = ModelDims(n_tokens=6, token_dim=5, proprio_dim=4, payload=True)
    model = make_model(variant_config("panos"), dims).eval()
    model.set_payload_estimator(np.zeros(4), np.array([0.5, 0.5, 0.0, 0.0]), 1.0, 2.0, 1.0)
    head = InferenceHead(model)
    path = tmp_path / "h.onnx"
    torch.onnx.export(
        head,
        (torch.zeros(2, 6, 5), torch.zeros(2, 4)),
        str(path),
        input_names=["tokens", "proprio"],
        output_names=["speed", "confidence"],
        dynamic_axes={"tokens": {0: "b"}, "proprio": {0: "b"}},
        dynamo=False,
    )
    t, p = np.random.default_rng(0).normal(size=(3, 6, 5)).astype(np.float32), np.ones((3, 4), np.float32)
    got = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(
        None, {"tokens": t, "proprio": p}
    )
    with torch.no_grad():
        want = head(torch.from_numpy(t), torch.from_numpy(p))
    np.testing.assert_allclose(got[0], want[0].numpy(), atol=1e-5)
