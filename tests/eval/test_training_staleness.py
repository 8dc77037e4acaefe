"""A model trained with other settings is set aside and its runs are redone."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from panos.eval.jobs import RunJob, weights_digest
from panos.eval.training import set_aside, stored_settings_differ
from panos.train.config import TrainConfig


def _trained_run(path: Path, config: dict) -> Path:
    path.mkdir(parents=True)
    (path / "config.json").write_text(json.dumps(TrainConfig.model_validate(config).model_dump(mode="json")))
    (path / "model.safetensors").write_bytes(b"weights-1")
    return path


def test_a_changed_setting_or_default_is_detected(tmp_path: Path) -> None:
    wanted = {"epochs": 3, "hazard": {"ucb_z": 0.0}}
    run = _trained_run(tmp_path / "panos", wanted)
    assert not stored_settings_differ(run, wanted)
    assert stored_settings_differ(run, {"epochs": 4, "hazard": {"ucb_z": 0.0}})
    # a default that moved in the code: the stored run says clusters 8, today's default is not 8
    stored = json.loads((run / "config.json").read_text())
    stored["hazard"]["clusters"] = TrainConfig().hazard.clusters + 1
    (run / "config.json").write_text(json.dumps(stored))
    assert stored_settings_differ(run, wanted)
    assert not stored_settings_differ(tmp_path / "never-trained", wanted)


def test_a_setting_newer_than_the_run_is_a_change(tmp_path: Path) -> None:
    """A run saved before a setting existed reads back with today's default, which is not what it
    was trained with (a hazard fitted before ``context_lag_m`` has its frames' own contexts)."""
    wanted = {"epochs": 3}
    run = _trained_run(tmp_path / "panos", wanted)
    assert not stored_settings_differ(run, wanted)
    stored = json.loads((run / "config.json").read_text())
    del stored["hazard"]["context_lag_m"]
    (run / "config.json").write_text(json.dumps(stored))
    assert stored_settings_differ(run, wanted)


def test_what_training_fills_in_is_not_a_changed_setting(tmp_path: Path) -> None:
    """A finished run records the price it derived from the budget (and its fitted data): resuming
    the benchmark must not set it aside for that (it did, and retrained every hazard head)."""
    wanted = {"epochs": 3}
    run = _trained_run(tmp_path / "panos", {**wanted, "fall_cost_s": 650.0})
    assert not stored_settings_differ(run, wanted)
    # a price that was *asked for* is a setting
    assert stored_settings_differ(run, {**wanted, "hazard": {"fall_cost_s": 650.0}})


def test_set_aside_keeps_the_old_run(tmp_path: Path) -> None:
    run = _trained_run(tmp_path / "panos", {"epochs": 1})
    moved = set_aside(run)
    assert not run.exists()
    assert (moved / "model.safetensors").read_bytes() == b"weights-1"
    assert moved.name.startswith("panos.stale-")


def test_run_identity_follows_the_weights(tmp_path: Path) -> None:
    run = _trained_run(tmp_path / "train" / "panos", {"epochs": 1})
    job = RunJob(
        method="panos",
        controller="model",
        course="mixed",
        payload_kg=0.0,
        seed=0,
        out_dir=str(tmp_path / "runs" / "x"),
        root=str(tmp_path),
        model_run=str(run),
    )
    before = job.identity
    assert before["model_sha256"] == weights_digest(str(run))
    (run / "model.safetensors").write_bytes(b"weights-2, retrained")
    assert job.identity["model_sha256"] != before["model_sha256"]
    assert job.identity["model_run"] == before["model_run"]
    constant = RunJob(
        method="constant:0.3", controller="constant", course="mixed", payload_kg=0.0, seed=0, out_dir="x"
    )
    assert "model_sha256" not in constant.identity  # runs stored before the digest existed stay valid


class _RecordingPool:
    """Stands in for an executor: records which stages were mapped, runs none of them."""

    jobs = 2

    def __init__(self) -> None:
        self.labels: list[str] = []

    def map(self, fn: Any, items: Any, label: str, progress: Any = None) -> list[Any]:
        self.labels.append(label)
        return []


def test_an_ingested_dataset_is_trained_on_without_recording_the_collection_again(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Retraining one model (its settings moved) must not record the teaching collection again: the
    models train on the ingested dataset, and a collection cache keyed anew (the recorder's code
    moved) has no bags — it began recording 72 min of them beside a finished dataset."""
    import panos.features.backbones as backbones
    import panos.features.cache as cache
    from panos.eval.config import load_evaluate_config
    from panos.eval.training import ensure_models

    monkeypatch.setattr(backbones, "load_backbone", lambda *a, **k: None)
    monkeypatch.setattr(cache, "ensure_tokens", lambda *a, **k: None)
    config = load_evaluate_config(demo=True)
    train = tmp_path / "train"
    (train / "dataset").mkdir(parents=True)
    (train / "dataset.done").write_text("ok\n")
    pool = _RecordingPool()
    ensure_models(config, tmp_path, ["panos"], pool, None)  # type: ignore[arg-type]
    assert pool.labels == ["train models"]
    assert "training on the ingested dataset" in capsys.readouterr().err
    # without a finished dataset the collection is recorded first
    (train / "dataset.done").unlink()
    monkeypatch.setattr("panos.eval.training.collect_plans", lambda config: [])
    monkeypatch.setattr("panos.data.ingest.ingest", lambda *a, **k: type("R", (), {"bags": []})())
    pool = _RecordingPool()
    ensure_models(config, tmp_path, ["panos"], pool, None)  # type: ignore[arg-type]
    assert pool.labels == ["collect bags", "train models"]
