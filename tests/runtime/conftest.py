"""Shared pieces of the runtime tests: tiny trained-looking runs per preset, loopback DDS settings."""

from __future__ import annotations

import itertools
import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from panos.data.online import OnlineSensors
from panos.features.backbones import PATCHSTATS_DIM, BackboneConfig
from panos.model.configuration import PanosConfig
from panos.model.payload import PayloadEstimator
from panos.model.predictor import build_model
from panos.model.spec import FittedData, ModelSpec

#: DDS domain ids handed out to tests (each test its own, so parallel tests never cross-talk).
_DOMAINS = itertools.count(40 + 20 * int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").lstrip("gw") or 0))


def make_run(
    root: Path, preset: str, speed_bias: float = 0.8, payload_estimator: PayloadEstimator | None = None
) -> Path:
    """A run directory whose head is random but predicts about ``speed_bias`` m/s (patchstats, 32 px).

    The run has the preset's exact proprio features, so the real ``OnlineSensors`` of the preset
    feeds it (what ``panos run`` does with a trained run).
    """
    features = OnlineSensors(preset).feature_names
    backbone = BackboneConfig(name="patchstats", image_size=32, grid=4)
    data = FittedData(
        proprio_features=features,
        proprio_units=["" for _ in features],
        preset=preset,
        robot="spot" if preset.startswith("spot") else "go2",
        n_tokens=16,
        token_dim=PATCHSTATS_DIM,
        token_key="test",
        payload_estimator=payload_estimator,
        trained_payloads_kg=[] if payload_estimator is None else [0.0, 3.0],
    )
    spec = ModelSpec(variant=PanosConfig(attention_dim=8, mlp_hidden=16), backbone=backbone, data=data)
    torch.manual_seed(0)
    model = build_model(spec, data)
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(0.1)  # small random variation around the speed set below
        model.speed_mean.fill_(speed_bias)
        model.speed_std.fill_(0.2)
        model.confidence_mlp[-1].bias.fill_(3.0)  # confidence ≈ 0.95
    run = root / (f"run-{preset}" if payload_estimator is None else f"run-{preset}-payload")
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.json").write_text(json.dumps(json.loads(spec.model_dump_json())), encoding="utf-8")
    save_file(
        {f"model.{k}": v.contiguous() for k, v in model.state_dict().items()}, str(run / "model.safetensors")
    )
    return run


def make_payload_run(
    root: Path,
    preset: str = "sim",
    backbone: BackboneConfig | None = None,
    n_tokens: int = 16,
    dim: int = PATCHSTATS_DIM,
) -> Path:
    """A run with a payload estimator (also in its head, as training puts it) and a head whose
    output varies with tokens, proprio and payload (not flattened as in :func:`make_run`).

    ``backbone``: default ``patchstats`` at 32 px, grid 4 (16 tokens of ``PATCHSTATS_DIM``).
    """
    backbone = backbone or BackboneConfig(name="patchstats", image_size=32, grid=4)
    features = OnlineSensors(preset).feature_names
    rng = np.random.default_rng(1)
    estimator = PayloadEstimator(
        w_lin=rng.normal(0, 0.05, len(features)).tolist(),
        w_abs=rng.normal(0, 0.05, len(features)).tolist(),
        bias=2.0,
    )
    data = FittedData(
        proprio_features=features,
        proprio_units=["" for _ in features],
        preset=preset,
        robot="go2" if preset == "go2" else "spot",
        n_tokens=n_tokens,
        token_dim=dim,
        token_key="test",
        trained_payloads_kg=[0.0, 3.0],
        payload_estimator=estimator,
    )
    spec = ModelSpec(variant=PanosConfig(attention_dim=8, mlp_hidden=16), backbone=backbone, data=data)
    torch.manual_seed(0)
    model = build_model(spec, data)
    model.set_payload_estimator(
        np.asarray(estimator.w_lin), np.asarray(estimator.w_abs), estimator.bias, mean=1.5, std=1.0
    )
    with torch.no_grad():
        model.speed_mean.fill_(0.7)
        model.speed_std.fill_(0.3)
    run = root / f"run-{preset}-{backbone.name}"
    run.mkdir(parents=True)
    (run / "config.json").write_text(spec.model_dump_json(), encoding="utf-8")
    state = {f"model.{k}": v.contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(run / "model.safetensors"))
    return run


@pytest.fixture(scope="session")
def run_factory(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], Path]:
    """``run_factory(preset)`` → a cached tiny run for that preset."""
    cache: dict[str, Path] = {}
    root = tmp_path_factory.mktemp("runs")

    def get(preset: str) -> Path:
        if preset not in cache:
            cache[preset] = make_run(root, preset)
        return cache[preset]

    return get


@pytest.fixture
def domain_id() -> int:
    """A DDS domain id no other test uses."""
    return next(_DOMAINS)


@pytest.fixture
def loopback_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Environment for child processes: Cyclone DDS on the loopback interface only."""
    cfg = (
        '<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface name="lo"/>'
        "</Interfaces></General></Domain></CycloneDDS>"
    )
    monkeypatch.setenv("CYCLONEDDS_URI", cfg)
    src = str(Path(__file__).resolve().parents[2] / "src")
    env = dict(os.environ)
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    return env
