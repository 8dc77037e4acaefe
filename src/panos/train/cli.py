"""`panos train` and `panos predict`, and the run-directory checks (``check_run_dir``, ``run_file_error``)
every command that reads a trained run uses (``panos export`` is :mod:`panos.runtime.cli`'s).

Heavy modules (torch, the model, the dataset store) are imported inside each command so that
``import panos.cli`` stays cheap. Errors are raised, not printed: the ``panos`` app turns them into
one ``error:`` line (see :mod:`panos.cli`).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from panos.errors import PanosError, UsageError, check_device, check_model_path

if TYPE_CHECKING:
    import numpy as np

    from panos.model.predictor import SpeedPredictor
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
    fall_cost_s: float | None = None,
) -> TrainConfig:
    """A :class:`TrainConfig` from an optional file, with command-line overrides on top."""
    from panos.config import load_config
    from panos.hazard.model import HazardConfig
    from panos.model.configuration import variant_config
    from panos.model.losses import DefaultLossConfig, PaperLossConfig
    from panos.train.config import TrainConfig

    config = load_config(TrainConfig, config_file) if config_file else TrainConfig()
    update: dict[str, object] = {}
    if variant is not None and variant != config.variant.variant:
        try:
            update["variant"] = variant_config(variant)
        except ValueError as exc:
            raise UsageError(str(exc), "--variant", "see `panos train --help`") from exc
    if loss is not None and loss != config.loss.loss:
        match loss:
            case "default":
                update["loss"] = DefaultLossConfig()
            case "paper":
                update["loss"] = PaperLossConfig()
            case _:
                raise UsageError(f"unknown loss {loss!r}", "--loss", "choose default or paper")
    if hazard_labels is not None:
        if hazard_labels not in ("falls+near-miss", "near-miss", "falls"):
            raise UsageError(
                f"unknown hazard labels {hazard_labels!r}",
                "--hazard-labels",
                "choose falls+near-miss (alias falls) or near-miss",
            )
        labels = "falls+near-miss" if hazard_labels == "falls" else hazard_labels
        update["hazard"] = config.hazard.model_copy(update={"labels": labels})
    if fall_cost_s is not None:
        if not (math.isfinite(fall_cost_s) and fall_cost_s > 0):
            raise UsageError(
                f"the price of a fall must be a positive number of seconds, got {fall_cost_s}",
                "--fall-cost-s",
                "give e.g. 2000, or leave it out to derive it from the fall budget",
            )
        hazard = update.get("hazard", config.hazard)
        assert isinstance(hazard, HazardConfig)
        update["hazard"] = hazard.model_copy(update={"fall_cost_s": fall_cost_s})
    if epochs is not None:
        update["epochs"] = epochs
    if device is not None:
        update["device"] = device
    if backbone is not None or model_path is not None:
        update["backbone"] = config.backbone.model_copy(
            update={k: v for k, v in {"name": backbone, "model_path": model_path}.items() if v is not None}
        )
    built = TrainConfig.model_validate(config.model_copy(update=update).model_dump())
    check_device(built.device)
    check_model_path(built.backbone.model_path)
    return built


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
    resume: bool = typer.Option(
        False, "--resume", help="Continue the run in --out from its last checkpoint (same settings)."
    ),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace the run in --out (its checkpoints and metrics are deleted)."
    ),
    resume_or_start: bool = typer.Option(
        False, "--resume-or-start", help="Continue the run in --out if it has a checkpoint, else start it."
    ),
    hazard_labels: str | None = typer.Option(
        None,
        "--hazard-labels",
        help="falls+near-miss (default) | near-miss: fit the fall hazard with the recorded falls withheld.",
    ),
    fall_cost_s: float | None = typer.Option(
        None,
        "--fall-cost-s",
        help="The price of a fall in seconds: targets minimise 1/v + C·falls per metre. "
        "Default: derived from the fall budget (hazard.fall_budget).",
    ),
) -> None:
    """Train a speed head; writes config.json, model.safetensors, metrics, curves and report.json.

    An existing run in --out is never mixed with a new one: give --resume to continue it (the
    settings must match its config.json, except --epochs and --device) or --overwrite to replace it.
    """
    from panos.data.store import SCHEMA_FILE
    from panos.train.checkpoint import prepare_run_dir

    cfg = build_config(
        config, variant, loss, epochs, backbone, model_path, device, hazard_labels, fall_cost_s
    )
    seen: set[str] = set()
    for dataset in datasets:
        if os.path.realpath(dataset) in seen:  # the same rows twice would weigh them double, silently
            raise UsageError("dataset given twice", dataset, "give each dataset once")
        seen.add(os.path.realpath(dataset))
        if not (dataset / SCHEMA_FILE).is_file():
            raise PanosError(
                "not a PANOS dataset" if dataset.exists() else "no such dataset",
                dataset,
                "give dataset directories written by `panos ingest`",
            )
    main_rank = int(os.environ.get("RANK", "0")) == 0
    point = prepare_run_dir(
        out,
        cfg.model_dump(mode="json"),
        datasets,
        resume=resume,
        overwrite=overwrite,
        resume_or_start=resume_or_start,
        main_rank=main_rank,
    )
    if main_rank:
        if point is not None and point.epoch >= cfg.epochs:
            typer.echo(
                f"{out} is already trained to epoch {point.epoch} ({point.path}); rewriting its model and "
                f"report (give --epochs above {point.epoch} to train longer)",
                err=True,
            )
        elif point is not None:
            typer.echo(f"resuming {out} from epoch {point.epoch} of {cfg.epochs}: {point.path}", err=True)
        elif resume_or_start:
            typer.echo(f"no checkpoint in {out}: starting a new run", err=True)

    from panos.train.loop import train

    result = train(cfg, datasets, out, resume=point is not None)
    report = result.report
    final = report.get("final", {})
    hazard = report.get("hazard")
    modes: dict[str, Any] = hazard.get("modes", {}) if isinstance(hazard, dict) else {}
    typer.echo(f"trained {cfg.variant.variant}/{cfg.loss.loss} → {out}", err=True)
    typer.echo(
        json.dumps(
            {
                "final": final,
                "sequences": report.get("sequences"),
                "risk_auc_vs_falls": report.get("risk_auc_vs_falls"),
                "payload_mae_kg": report.get("payload_mae_kg"),
                "fall_cost_s": hazard.get("fall_cost_s") if isinstance(hazard, dict) else None,
                "ucb_z": hazard.get("ucb_z") if isinstance(hazard, dict) else None,
                "hazard": {
                    mode: {k: r.get(k) for k in ("brier", "auc", "val_target_mean_mps", "fall_cost_s")}
                    for mode, r in modes.items()
                },
            },
            indent=1,
        ),
        err=True,
    )


def _dataset_tokens(predictor: SpeedPredictor, dataset: Path) -> np.ndarray:
    import numpy as np

    from panos.features.backbones import BackboneConfig, backbone_from_config
    from panos.features.cache import ensure_tokens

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
    import numpy as np

    from panos.data.store import Dataset
    from panos.hazard.online import run_price

    predictor = _load_predictor(run_dir)
    price = run_price(run_dir)
    data = Dataset(dataset)
    predictor.data.check_features(data.proprio_features, where=str(dataset))
    tokens = _dataset_tokens(predictor, dataset)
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
            **price,
        }
        for i in range(len(data))
    ]
    if as_json:
        typer.echo(json.dumps(records))
        return
    from rich.console import Console
    from rich.table import Table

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
    """The payload level of each row (what the head was trained on and reads at run time: the 1-s
    window estimates' :func:`~panos.model.payload.causal_level` along the row's sequence), NaN where
    proprio is not finite."""
    import numpy as np

    from panos.hazard.fit import row_groups
    from panos.model.payload import causal_level, window_features

    est = predictor.data.payload_estimator
    if est is None:
        return None
    out = np.full(len(finite), np.nan)
    rows = np.flatnonzero(finite)
    if len(rows):
        group = row_groups({"bag": arrays["bag"][rows], "segment": arrays["segment"][rows]})
        mean_p, mean_abs = window_features(
            arrays["proprio"][rows], arrays["stamp_ns"][rows], group, est.window_s
        )
        out[rows] = causal_level(est.estimate(mean_p, mean_abs), arrays["stamp_ns"][rows], group, est)
    return out


def check_run_dir(run_dir: Path) -> None:
    """Refuse, naming the file, a path that is not a trained run."""
    from panos.model.predictor import CONFIG_FILE, WEIGHTS_FILE

    if not run_dir.is_dir():
        raise PanosError(
            "no such run directory" if not run_dir.exists() else "not a run directory",
            run_dir,
            "give a directory written by `panos train --out`",
        )
    for name in (CONFIG_FILE, WEIGHTS_FILE):
        if not (run_dir / name).is_file():
            raise PanosError(
                f"not a trained run (no {name})",
                run_dir,
                "give a finished `panos train` run (or finish it with `panos train --resume`)",
            )


def _load_predictor(run_dir: Path) -> SpeedPredictor:
    """The run's predictor; a damaged model or config file is an error naming it."""
    from panos.model.predictor import SpeedPredictor

    check_run_dir(run_dir)
    try:
        return SpeedPredictor.from_run(run_dir)
    except Exception as exc:
        raise run_file_error(exc, run_dir) from exc


def run_file_error(exc: Exception, run_dir: Path) -> Exception:
    """A damaged ``model.safetensors`` or ``config.json`` as an error naming the file (else ``exc``)."""
    from panos.model.predictor import CONFIG_FILE, WEIGHTS_FILE

    if isinstance(exc, PanosError) or type(exc).__name__ == "SchemaMismatchError":
        return exc
    module = type(exc).__module__
    torch_load = isinstance(exc, RuntimeError) and ("state_dict" in str(exc) or "size mismatch" in str(exc))
    if module.startswith("safetensors") or torch_load:
        return PanosError(
            f"unreadable model file ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})",
            run_dir / WEIGHTS_FILE,
            "retrain the run (`panos train --overwrite`) or restore the file",
        )
    if module.startswith("pydantic") or type(exc).__name__ == "JSONDecodeError":
        return PanosError(
            f"unreadable run config ({' '.join(str(exc).split())[:300]})",
            run_dir / CONFIG_FILE,
            "retrain the run or restore the file",
        )
    return exc


def register(app: typer.Typer) -> None:
    """Add this package's sub-commands to the main `panos` app."""
    app.command("train")(train_command)
    app.command("predict")(predict_command)
