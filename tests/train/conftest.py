"""Tiny synthetic datasets shared by the training tests (patchstats tokens, 32 px images)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from tests.train.synthetic import make_synthetic_dataset

from panos.features.backbones import BackboneConfig
from panos.train.config import TrainConfig

BACKBONE = BackboneConfig(name="patchstats", image_size=32, grid=4)


def small_config(**update: object) -> TrainConfig:
    """A fast config for tests."""
    base: dict[str, object] = {
        "backbone": BACKBONE.model_dump(),
        "epochs": 3,
        "batch_size": 64,
        "val_fraction": 0.34,
        "variant": {"variant": "panos", "attention_dim": 16, "mlp_hidden": 32},
        "loss": {"loss": "default", "neighbours": 32},
    }
    base.update(update)
    return TrainConfig.model_validate(base)


@pytest.fixture(scope="session")
def make_config() -> Callable[..., TrainConfig]:
    """:func:`small_config` as a fixture (the test directories are not packages)."""
    return small_config


@pytest.fixture(scope="session")
def task_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Light and heavy bags over four terrains: the right speed depends on image and payload."""
    return make_synthetic_dataset(
        tmp_path_factory.mktemp("task") / "ds",
        payloads_kg=(0.0, 4.0),
        bags_per_payload=3,
        sequences_per_bag=160,
    )


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_synthetic_dataset(
        tmp_path_factory.mktemp("small") / "ds",
        payloads_kg=(0.0, 4.0),
        bags_per_payload=2,
        sequences_per_bag=60,
        seed=1,
    )
