"""Training runs: resume, DDP, bad input, schema refusal, paper loss, CLI end to end, ONNX parity."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import typer
from safetensors.torch import load_file
from tests.train.synthetic import PROPRIO_FEATURES, make_synthetic_dataset
from typer.testing import CliRunner

from panos.cli import guard
from panos.model.predictor import SpeedPredictor
from panos.runtime import cli as runtime_cli
from panos.train import cli as train_cli
from panos.train.checkpoint import clear_run_dir, list_checkpoints
from panos.train.config import TrainConfig
from panos.train.loop import train

ConfigFn = Callable[..., TrainConfig]


def _app() -> typer.Typer:
    app = typer.Typer()
    train_cli.register(app)
    runtime_cli.register(app)  # `panos export`
    return guard(app)  # the `panos` app's one error path


def test_resume_after_kill_is_identical(small_dataset: Path, tmp_path: Path, make_config: ConfigFn) -> None:
    config = make_config(epochs=4)
    straight = train(config, [small_dataset], tmp_path / "a", progress=False)
    train(config, [small_dataset], tmp_path / "b", progress=False, stop_after_epoch=2)  # killed
    assert [p.name for p in list_checkpoints(tmp_path / "b" / "checkpoints")] == [
        "ckpt-00001.safetensors",
        "ckpt-00002.safetensors",
    ]
    resumed = train(config, [small_dataset], tmp_path / "b", resume=True, progress=False)
    a = load_file(str(tmp_path / "a" / "model.safetensors"))
    b = load_file(str(tmp_path / "b" / "model.safetensors"))
    assert a.keys() == b.keys() and all(bool((a[k] == b[k]).all()) for k in a)
    assert [r["epoch"] for r in resumed.metrics] == [1.0, 2.0, 3.0, 4.0]
    assert resumed.metrics[-1]["val_loss"] == pytest.approx(straight.metrics[-1]["val_loss"], rel=1e-6)
    for name in ("config.json", "metrics.csv", "curves.png", "report.json", "tb"):
        assert (tmp_path / "b" / name).exists(), name


def test_ddp_two_ranks_end_identical(small_dataset: Path, tmp_path: Path, make_config: ConfigFn) -> None:
    config_file = tmp_path / "config.json"
    config_file.write_text(make_config(epochs=2).model_dump_json())
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_port",
        str(port),
        "-m",
        "panos.cli",
        "train",
        str(small_dataset),
        "--out",
        str(tmp_path / "run"),
        "--config",
        str(config_file),
    ]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["ddp"] == {"world_size": 2, "identical_weights": True}


def test_overwrite_clears_every_file_train_wrote(
    small_dataset: Path, tmp_path: Path, make_config: ConfigFn
) -> None:
    out = tmp_path / "run"
    train(make_config(epochs=1), [small_dataset], out, progress=False)
    written = sorted(p.name for p in out.iterdir())
    assert "hazard.json" in written  # the data let a hazard model be fitted
    clear_run_dir(out)
    assert not list(out.iterdir()), f"left behind of {written}"


def test_nan_rows_are_counted_and_excluded(tmp_path: Path, make_config: ConfigFn) -> None:
    ds = make_synthetic_dataset(tmp_path / "ds", bags_per_payload=1, sequences_per_bag=40, nan_rows=5)
    result = train(make_config(epochs=1), [ds], tmp_path / "run", progress=False)
    sequences = result.report["sequences"]
    assert sequences["excluded_non_finite"] == 5  # type: ignore[index]
    assert sequences["non_finite_by_column"]["proprio"] == 5  # type: ignore[index]
    assert sequences["train"] + sequences["val"] == 3 * 40 - 5  # type: ignore[index]
    assert np.isfinite(result.metrics[-1]["train_loss"])


def test_paper_loss_degenerates_into_the_clamp(
    small_dataset: Path, tmp_path: Path, make_config: ConfigFn
) -> None:
    config = make_config(epochs=5, lr=3e-3, loss={"loss": "paper", "alpha_init": 0.1})
    result = train(config, [small_dataset], tmp_path / "run", progress=False)
    first, last = result.metrics[0], result.metrics[-1]
    assert last["train_alpha"] >= first["train_alpha"] - 1e-4  # descent never lowers α (bar weight decay)
    # docs/model.md: α·L_slip overtakes L_velocity, the clamp zeroes the loss and every gradient,
    # while the velocity error is still there.
    assert last["train_loss"] == 0.0 and last["train_l_velocity"] > 0.0


def test_cli_train_predict_export(small_dataset: Path, tmp_path: Path, make_config: ConfigFn) -> None:
    config_file = tmp_path / "config.json"
    config_file.write_text(make_config(epochs=2).model_dump_json())
    run = tmp_path / "run"
    runner = CliRunner()
    result = runner.invoke(
        _app(),
        [
            "train",
            str(small_dataset),
            "--out",
            str(run),
            "--config",
            str(config_file),
            "--variant",
            "pca-vision",
            "--epochs",
            "2",
            "--fall-cost-s",
            "1500",
        ],
    )
    assert result.exit_code == 0, result.output
    saved = TrainConfig.model_validate_json((run / "config.json").read_text())
    assert saved.variant.variant == "pca-vision" and saved.data is not None
    assert saved.hazard.fall_cost_s == 1500.0 and saved.fall_cost_s == 1500.0  # the setting, the spec
    # the price is the one the targets used, reported as set (not derived)
    hazard = json.loads((run / "report.json").read_text())["hazard"]
    assert hazard["fall_cost_s"] == 1500.0 and hazard["fall_cost_source"] == "set"
    result = runner.invoke(_app(), ["predict", str(run), str(small_dataset), "--json"])
    assert result.exit_code == 0, result.output
    records = json.loads(result.stdout)
    keys = {"index", "bag", "stamp_ns", "speed", "confidence", "payload_kg", "fall_cost_s"}
    keys |= {"fall_cost_status", "fall_cost_source", "fall_cost_note"}
    assert len(records) == 240 and set(records[0]) == keys
    assert records[0]["fall_cost_s"] == 1500.0
    assert records[0]["fall_cost_status"] == "set" and records[0]["fall_cost_source"] == "set"
    assert "1500" in records[0]["fall_cost_note"]
    assert all(r["speed"] >= 0 and 0 <= r["confidence"] <= 1 for r in records)
    # payload_kg: the 1-s estimate of the linear estimator fitted on the 0 and 4 kg training bags
    truth = {r["bag"]: 0.0 if r["bag"].endswith("-0kg") else 4.0 for r in records}
    error = np.mean([abs(r["payload_kg"] - truth[r["bag"]]) for r in records])
    assert error < 0.8
    result = runner.invoke(_app(), ["export", str(run), "--onnx", str(tmp_path / "head.onnx")])
    assert result.exit_code == 0, result.output
    assert "max abs difference" in result.stdout
    diff = float(result.stdout.rsplit("=", 1)[1])
    assert diff <= 1e-4
    predictor = SpeedPredictor.from_run(run)
    speed, confidence = predictor.predict(
        np.zeros(predictor.token_shape, np.float32), np.zeros(10, np.float32)
    )
    assert speed.shape == confidence.shape == (1,)
    assert predictor.encode_images(np.zeros((32, 32, 3), np.uint8)).shape == (1, *predictor.token_shape)


def test_predict_refuses_other_schema(small_dataset: Path, tmp_path: Path, make_config: ConfigFn) -> None:
    run = tmp_path / "run"
    train(make_config(epochs=1), [small_dataset], run, progress=False)
    renamed = list(PROPRIO_FEATURES)
    renamed[4] = "FR_calf_joint.torque"
    other = make_synthetic_dataset(
        tmp_path / "other", bags_per_payload=1, sequences_per_bag=10, proprio_features=renamed
    )
    result = CliRunner().invoke(_app(), ["predict", str(run), str(other)])
    assert result.exit_code == 1
    assert "FR_calf_joint.effort" in result.output and "FR_calf_joint.torque" in result.output
