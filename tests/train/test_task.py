"""The default loss learns "safe speed" where it depends on both image and payload; extero-only cannot."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from tests.train.synthetic import SAFE_FALL_PROBABILITY, load_truth

from panos.data.store import Dataset
from panos.features.cache import load_tokens
from panos.model.predictor import SpeedPredictor
from panos.train.config import TrainConfig
from panos.train.loop import train


def _val_predictions(run: Path, dataset: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    predictor = SpeedPredictor.from_run(run)
    arrays = Dataset(dataset).arrays()
    val = np.isin(arrays["bag"], predictor.data.val_bags)
    tokens = np.asarray(load_tokens(dataset, predictor.data.token_key))[val]
    speed, _ = predictor.predict(tokens, arrays["proprio"][val])
    truth = load_truth(dataset)
    return speed, {
        "payload": arrays["payload_kg"][val],
        "terrain": truth["terrain"][val],
        "safe": truth["safe_speed"][val],
    }


@pytest.fixture(scope="module")
def runs(
    task_dataset: Path, tmp_path_factory: pytest.TempPathFactory, make_config: Callable[..., TrainConfig]
) -> dict[str, object]:
    out = {}
    for variant in ("panos", "extero-only"):
        config = make_config(
            epochs=25,
            val_fraction=0.3,
            variant={"variant": variant, "attention_dim": 16, "mlp_hidden": 32},
            # The synthetic world defines its safe speed at this fall probability; the learner is
            # asked to recover that definition, so it uses the same budget. Its rows are independent
            # draws (no passes), ~80 per terrain x payload cell in training: 48 neighbours stay in one.
            # Its falls are per row, not per metre, so the per-2-s risk-curve targets are the ones
            # that match it (the hazard targets are tested on a per-metre world in tests/model).
            loss={
                "loss": "default",
                "targets": "risk-curve",
                "fall_risk_budget": SAFE_FALL_PROBABILITY,
                "neighbours": 48,
            },
        )
        out[variant] = train(config, [task_dataset], tmp_path_factory.mktemp(variant), progress=False)
    return out


def test_default_training_lowers_validation_loss(runs: dict[str, object]) -> None:
    result = runs["panos"]
    rows = result.metrics  # type: ignore[attr-defined]
    assert {float(p) for p in result.report["val_predicted_speed_by_payload"]} == {0.0, 4.0}  # type: ignore[attr-defined]
    assert rows[-1]["val_loss"] < 0.5 * rows[0]["val_loss"]


def test_panos_speed_follows_terrain_and_payload(runs: dict[str, object], task_dataset: Path) -> None:
    speed, truth = _val_predictions(runs["panos"].out_dir, task_dataset)  # type: ignore[attr-defined]

    def cell(terrain: str, payload: float) -> float:
        return float(speed[(truth["terrain"] == terrain) & (truth["payload"] == payload)].mean())

    assert cell("concrete", 0.0) > 0.85  # easy ground: fast
    assert cell("pebble", 4.0) < 0.4  # rough ground under payload: slow
    assert cell("pebble", 0.0) - cell("pebble", 4.0) > 0.2  # payload read from proprioception
    assert cell("concrete", 0.0) > cell("gravel", 0.0) > cell("pebble", 0.0)  # terrain read from the image
    assert np.corrcoef(speed, truth["safe"])[0, 1] > 0.8


def test_extero_only_cannot_see_payload(runs: dict[str, object], task_dataset: Path) -> None:
    speed, truth = _val_predictions(runs["extero-only"].out_dir, task_dataset)  # type: ignore[attr-defined]
    pebble = truth["terrain"] == "pebble"
    gap = speed[pebble & (truth["payload"] == 0.0)].mean() - speed[pebble & (truth["payload"] == 4.0)].mean()
    assert abs(gap) < 0.05
    panos_val = runs["panos"].metrics[-1]["val_loss"]  # type: ignore[attr-defined]
    extero_val = runs["extero-only"].metrics[-1]["val_loss"]  # type: ignore[attr-defined]
    assert extero_val > 2.0 * panos_val
