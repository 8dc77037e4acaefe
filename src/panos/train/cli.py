"""`panos train`, `panos predict` and `panos export`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from panos.config import load_config
from panos.data.store import Dataset, DatasetError
from panos.features.backbones import BackboneConfig, backbone_from_config
from panos.features.cache import ensure_tokens
from panos.model.configuration import variant_config
from panos.model.losses import DefaultLossConfig, PaperLossConfig
from panos.model.predictor import SpeedPredictor
from panos.model.spec import SchemaMismatchError
from panos.train.config import TrainConfig


def build_config(
    config_file: Path | None,
    variant: str | None,
    loss: str | None,
    epochs: int | None,
    backbone: str | None,
    model_path: str | None,
    device: str | None,
    hazard_labels: str | None = None,
) -> TrainConfig:
    """A :class:`TrainConfig` from an optional file, with command-line overrides on top."""
    config = load_config(TrainConfig, config_file) if config_file else TrainConfig()
    update: dict[str, object] = {}
    if variant is not None and variant != config.variant.variant:
        update["variant"] = variant_config(variant)
    if loss is not None and loss != config.loss.loss:
        match loss:
            case "default":
                update["loss"] = DefaultLossConfig()
            case "paper":
                update["loss"] = PaperLossConfig()
            case _:
                raise typer.BadParameter(f"unknown loss {loss!r}; choose default or paper")
    if hazard_labels is not None:
        if hazard_labels not in ("falls+near-miss", "near-miss", "falls"):
            raise typer.BadParameter(
                f"unknown hazard labels {hazard_labels!r}; choose falls+near-miss (alias falls) or near-miss"
            )
        labels = "falls+near-miss" if hazard_labels == "falls" else hazard_labels
        update["hazard"] = config.hazard.model_copy(update={"labels": labels})
    if epochs is not None:
        update["epochs"] = epochs
    if device is not None:
        update["device"] = device
    if backbone is not None or model_path is not None:
        update["backbone"] = config.backbone.model_copy(
            update={k: v for k, v in {"name": backbone, "model_path": model_path}.items() if v is not None}
        )
    return TrainConfig.model_validate(config.model_copy(update=update).model_dump())


def train_command(
    datasets: list[Path] = typer.Argument(..., help="Dataset directories (same proprio features)."),
    out: Path = typer.Option(..., "--out", help="Run directory to write."),
    config: Path | None = typer.Option(None, "--config", help="TrainConfig JSON/YAML."),
    variant: str | None = typer.Option(None, "--variant", help="panos | extero-only | pca-vision"),
    loss: str | None = typer.Option(None, "--loss", help="default | paper"),
    epochs: int | None = typer.Option(None, "--epochs", min=1),
    backbone: str | None = typer.Option(None, "--backbone", help="patchstats (default) | dinov2"),
    model_path: str | None = typer.Option(None, "--model-path", help="dinov2 weights directory or hub name."),
    device: str | None = typer.Option(None, "--device", help="cpu | cuda"),
    resume: bool = typer.Option(False, "--resume", help="Continue from the last checkpoint in --out."),
    hazard_labels: str | None = typer.Option(
        None,
        "--hazard-labels",
        help="falls+near-miss (default) | near-miss: fit the fall hazard with the recorded falls withheld.",
    ),
) -> None:
    """Train a speed head; writes config.json, model.safetensors, metrics, curves and report.json."""
    from panos.train.loop import train

    console = Console(stderr=True)
    try:
        cfg = build_config(config, variant, loss, epochs, backbone, model_path, device, hazard_labels)
        result = train(cfg, datasets, out, resume=resume)
    except (ValueError, DatasetError, OSError) as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from exc
    report = result.report
    final = report.get("final", {})
    hazard = report.get("hazard")
    modes: dict[str, Any] = hazard.get("modes", {}) if isinstance(hazard, dict) else {}
    console.print(f"trained {cfg.variant.variant}/{cfg.loss.loss} → {out}")
    console.print(
        json.dumps(
            {
                "final": final,
                "sequences": report.get("sequences"),
                "risk_auc_vs_falls": report.get("risk_auc_vs_falls"),
                "payload_mae_kg": report.get("payload_mae_kg"),
                "hazard": {
                    mode: {k: r.get(k) for k in ("brier", "auc", "val_target_mean_mps")}
                    for mode, r in modes.items()
                },
            },
            indent=1,
        )
    )


def _dataset_tokens(predictor: SpeedPredictor, dataset: Path) -> np.ndarray:
    config: BackboneConfig = predictor.backbone
    backbone = backbone_from_config(config)
    if backbone.key != predictor.data.token_key:
        raise ValueError(f"backbone key {backbone.key} differs from the trained {predictor.data.token_key}")
    return np.asarray(ensure_tokens(dataset, backbone, batch_size=config.batch_size))


def predict_command(
    run_dir: Path = typer.Argument(..., help="Trained run directory."),
    dataset: Path = typer.Argument(..., help="Dataset to predict on."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON list instead of a table."),
    batch_size: int = typer.Option(1024, "--batch-size", min=1),
) -> None:
    """Predicted speed and confidence per sequence."""
    console = Console(stderr=True)
    try:
        predictor = SpeedPredictor.from_run(run_dir)
        data = Dataset(dataset)
        predictor.data.check_features(data.proprio_features, where=str(dataset))
        tokens = _dataset_tokens(predictor, dataset)
    except (SchemaMismatchError, DatasetError, ValueError, OSError) as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from exc
    arrays = data.arrays(["bag", "segment", "stamp_ns", "proprio"])
    speed = np.full(len(data), np.nan)
    confidence = np.full(len(data), np.nan)
    finite = np.isfinite(arrays["proprio"]).all(axis=1)
    payload = _payload_estimates(predictor, arrays, finite)
    for lo in range(0, len(data), batch_size):
        rows = np.arange(lo, min(lo + batch_size, len(data)))
        rows = rows[finite[rows]]  # a NaN input gets no prediction rather than a made-up one
        if len(rows):
            speed[rows], confidence[rows] = predictor.predict(
                tokens[rows], arrays["proprio"][rows], None if payload is None else payload[rows]
            )
    records = [
        {
            "index": i,
            "bag": str(arrays["bag"][i]),
            "stamp_ns": int(arrays["stamp_ns"][i]),
            "speed": None if not np.isfinite(speed[i]) else round(float(speed[i]), 5),
            "confidence": None if not np.isfinite(confidence[i]) else round(float(confidence[i]), 5),
            "payload_kg": None
            if payload is None or not np.isfinite(payload[i])
            else round(float(payload[i]), 4),
        }
        for i in range(len(data))
    ]
    if as_json:
        typer.echo(json.dumps(records))
        return
    table = Table("index", "bag", "stamp_ns", "speed m/s", "confidence", "payload kg")
    for r in records:
        table.add_row(
            str(r["index"]),
            str(r["bag"]),
            str(r["stamp_ns"]),
            f"{r['speed']}",
            f"{r['confidence']}",
            f"{r['payload_kg']}",
        )
    Console().print(table)


def _payload_estimates(
    predictor: SpeedPredictor, arrays: dict[str, np.ndarray], finite: np.ndarray
) -> np.ndarray | None:
    """The 1-s payload estimate of each row (the window training used), NaN where proprio is not finite."""
    from panos.model.payload import window_features

    est = predictor.data.payload_estimator
    if est is None:
        return None
    out = np.full(len(finite), np.nan)
    rows = np.flatnonzero(finite)
    if len(rows):
        group = np.asarray(
            [f"{b}#{s}" for b, s in zip(arrays["bag"][rows], arrays["segment"][rows], strict=True)]
        )
        mean_p, mean_abs = window_features(
            arrays["proprio"][rows], arrays["stamp_ns"][rows], group, est.window_s
        )
        out[rows] = est.estimate(mean_p, mean_abs)
    return out


def export_command(
    run_dir: Path = typer.Argument(..., help="Trained run directory."),
    onnx: Path = typer.Option(..., "--onnx", help="Output .onnx file."),
    tolerance: float = typer.Option(1e-4, "--tolerance", help="Max allowed |torch − onnxruntime|."),
) -> None:
    """Export the head to ONNX (dynamic batch) and check parity with onnxruntime."""
    from panos.train.export import export_onnx

    diff = export_onnx(run_dir, onnx)
    typer.echo(f"{onnx}: max abs difference torch vs onnxruntime = {diff:.3g}")
    if not diff <= tolerance:
        typer.echo(f"parity check failed (> {tolerance:g})", err=True)
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Add this package's sub-commands to the main `panos` app."""
    app.command("train")(train_command)
    app.command("predict")(predict_command)
    app.command("export")(export_command)
