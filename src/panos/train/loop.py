"""The training loop: ``train(config, datasets, out_dir)``, single-process or DDP under torchrun.

Determinism: parameters are initialised from ``config.seed``; each epoch's order comes from a
``DistributedSampler`` seeded by ``(seed, epoch)``; nothing else draws random numbers. A run resumed
from a checkpoint therefore continues exactly as the uninterrupted run would have.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import Dataset, DistributedSampler

from panos.config import atomic_write_json, save_config
from panos.data.signals import fall_auc, fit_risk_scales, normalised_slip, sensed_risk, tracking_error
from panos.features.backbones import backbone_from_config
from panos.hazard.fit import PayloadHazard, fit_payload_hazard
from panos.hazard.report import hazard_report, payload_report, write_reliability_plot
from panos.model.base import SpeedModel, SpeedOutput
from panos.model.losses import DefaultLossConfig, LossOutput, make_loss
from panos.model.modeling_pca import PcaVisionModel
from panos.model.predictor import CONFIG_FILE, WEIGHTS_FILE, build_model
from panos.model.spec import FittedData
from panos.progress import progress as progress_bar
from panos.train.checkpoint import (
    CHECKPOINT_DIR,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
    save_weights,
)
from panos.train.config import TrainConfig
from panos.train.data import SequenceData, load_sequences, split_rows
from panos.train.logging import CurveLog
from panos.train.prepare import PreparedSplit, fit_norm_stats, prepare_splits


class TrainModule(nn.Module):
    """Head + loss as one module, so DDP synchronises the loss's parameters (α) too."""

    def __init__(self, model: SpeedModel, loss: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.loss = loss

    def forward(self, batch: dict[str, torch.Tensor]) -> LossOutput:
        """The loss of one batch."""
        out: SpeedOutput = self.model(batch["tokens"], batch["proprio"], batch.get("payload_est"))
        result: LossOutput = self.loss(out, batch, self.model)
        return result


@dataclass
class TrainResult:
    """What :func:`train` returns."""

    out_dir: Path
    config: TrainConfig
    model: SpeedModel
    """The trained head (unwrapped, on the training device)."""
    report: dict[str, object] = field(default_factory=dict)
    metrics: list[dict[str, float]] = field(default_factory=list)


@dataclass(frozen=True)
class _Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def _init_distributed(device: str) -> _Dist:
    """``env://`` process group when launched by torchrun (WORLD_SIZE > 1)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return _Dist()
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo", init_method="env://")
    return _Dist(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def _barrier(d: _Dist) -> None:
    if d.world > 1:
        dist.barrier()


def _fitted_data(
    config: TrainConfig,
    data: SequenceData,
    key: str,
    train_bags: list[str],
    val_bags: list[str],
    train_rows: np.ndarray,
    payload_hazard: PayloadHazard | None = None,
) -> FittedData:
    payloads = data.arrays["payload_kg"][train_rows]
    sample = data.tokens.get(np.asarray([0]))
    return FittedData(
        proprio_features=data.proprio_features,
        proprio_units=data.proprio_units,
        preset=data.preset,
        robot=data.robot,
        n_tokens=int(sample.shape[1]),
        token_dim=int(sample.shape[2]),
        token_key=key,
        trained_payloads_kg=sorted({round(float(p), 3) for p in payloads if np.isfinite(p)}),
        risk_scales=fit_risk_scales({k: v[train_rows] for k, v in data.arrays.items()}, config.horizon_s),
        payload_estimator=None if payload_hazard is None else payload_hazard.estimator,
        datasets=data.datasets,
        train_bags=train_bags,
        val_bags=val_bags,
    )


def _evaluate(
    module: TrainModule, split: PreparedSplit, data: SequenceData, batch_size: int, device: torch.device
) -> dict[str, float]:
    """Mean loss terms over a split, batch-size weighted (no gradient)."""
    if len(split) == 0:
        return {}
    module.eval()
    sums: dict[str, float] = {}
    with torch.no_grad():
        for lo in range(0, len(split), batch_size):
            local = np.arange(lo, min(lo + batch_size, len(split)))
            out = module(split.batch(local, data.tokens, device))
            for k, v in out.terms.items():
                sums[k] = sums.get(k, 0.0) + float(v) * len(local)
    module.train()
    return {k: v / len(split) for k, v in sums.items()}


def _predict_split(
    model: SpeedModel, split: PreparedSplit, data: SequenceData, batch_size: int, device: torch.device
) -> np.ndarray:
    model.eval()
    speeds = []
    with torch.no_grad():
        for lo in range(0, len(split), batch_size):
            local = np.arange(lo, min(lo + batch_size, len(split)))
            batch = split.batch(local, data.tokens, device)
            out = model(batch["tokens"], batch["proprio"], batch.get("payload_est"))
            speeds.append(out.speed.clamp_min(0.0).cpu().numpy())
    model.train()
    return np.concatenate(speeds) if speeds else np.zeros(0)


def _risk_report(
    data: SequenceData, rows: np.ndarray, config: TrainConfig, fitted: FittedData
) -> dict[str, float]:
    """AUC against falls of the run-time-available signals (falls are not used to score)."""
    a = {k: v[rows] for k, v in data.arrays.items()}
    ttf = a["time_to_fall_s"]
    if not np.isfinite(ttf).any() and not np.isinf(ttf).any():
        return {}
    scales = fitted.risk_scales
    return {
        "stability_risk": fall_auc(sensed_risk(a, scales), ttf, config.horizon_s),
        "slip": fall_auc(normalised_slip(a["slip"], scales.slip), ttf, config.horizon_s),
        "tracking_error": fall_auc(tracking_error(a), ttf, config.horizon_s),
        "effort_std": fall_auc(a["effort_std"], ttf, config.horizon_s),
        "sequences_before_fall": float(np.sum((ttf >= 0) & (ttf <= config.horizon_s))),
    }


def train(
    config: TrainConfig,
    datasets: Sequence[str | Path],
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    stop_after_epoch: int | None = None,
) -> TrainResult:
    """Train a speed head on one or more datasets and write the run directory.

    Args:
        config: training settings (``config.data`` is filled here from the datasets).
        datasets: dataset roots (same proprio features).
        out_dir: run directory (``config.json``, ``model.safetensors``, ``checkpoints/``,
            ``metrics.csv``, ``curves.png``, ``tb/``, ``report.json``).
        resume: continue from the newest checkpoint in ``out_dir`` (identical result when seeded).
        progress: show progress (main rank only): a rich bar on a terminal, plain lines elsewhere.
        stop_after_epoch: return after this epoch without finishing (simulates a killed run).

    Returns:
        The trained model, the final config and the report.
    """
    out = Path(out_dir)
    d = _init_distributed(config.device)
    device = torch.device(f"cuda:{d.local_rank}" if config.device.startswith("cuda") else config.device)
    backbone = backbone_from_config(config.backbone, device=str(device))
    # Only the main rank extracts missing tokens; the others wait and then read the cache.
    if d.main:
        data = load_sequences(
            datasets, backbone, config.max_ram_tokens_gb, batch_size=config.backbone.batch_size
        )
        _barrier(d)
    else:
        _barrier(d)
        data = load_sequences(datasets, backbone, config.max_ram_tokens_gb, extract=False)
    split = split_rows(
        data.arrays["bag"], data.arrays["segment"], data.valid, config.val_fraction, config.seed
    )
    if len(split.train) == 0:
        raise ValueError(f"no finite sequences to train on (excluded: {data.non_finite})")
    payload_hazard = fit_payload_hazard(
        data, split.train, config.hazard, ridge=config.payload_ridge, seed=config.seed
    )
    fitted = _fitted_data(
        config, data, backbone.key, split.train_bags, split.val_bags, split.train, payload_hazard
    )
    # The price of a fall behind the targets goes on the spec (config.json), for the run time.
    hazard_targets = (
        isinstance(config.loss, DefaultLossConfig)
        and config.loss.targets == "hazard"
        and payload_hazard.target is not None
    )
    price = payload_hazard.fall_cost_s if hazard_targets else None
    config = config.model_copy(update={"data": fitted, "fall_cost_s": price})
    if d.main and hazard_targets and (line := payload_hazard.infeasible_line()) is not None:
        print(line, file=sys.stderr, flush=True)
    if d.main and hazard_targets and payload_hazard.lag_note is not None:
        # how far behind its frame the ground under the feet was taken (report.json: context_lag_*)
        note = payload_hazard.lag_note
        print(f"hazard context lag (frame to the ground under the feet): {note}", file=sys.stderr)
    prepared = prepare_splits(
        data,
        {"train": split.train, "val": split.val},
        config.loss,
        fitted.risk_scales,
        config.horizon_s,
        payload_hazard=payload_hazard,
    )

    torch.manual_seed(config.seed)
    model = build_model(config, fitted)
    model.set_normalisation(fit_norm_stats(data, split.train, fitted.risk_scales))
    if payload_hazard.estimator is not None:
        est = payload_hazard.estimator
        train_est = payload_hazard.payload_level[split.train]  # what the head reads
        model.set_payload_estimator(
            np.asarray(est.w_lin),
            np.asarray(est.w_abs),
            est.bias,
            float(np.nanmean(train_est)),
            float(np.nanstd(train_est)),
        )
    if isinstance(model, PcaVisionModel):
        model.fit_pca(model.normalise_proprio(prepared["train"].columns["proprio"]).numpy())
    loss = make_loss(config.loss)
    module = TrainModule(model, loss).to(device)
    optimizer = torch.optim.AdamW(module.parameters(), lr=config.lr, weight_decay=config.weight_decay)

    start_epoch = 0
    ckpt_dir = out / CHECKPOINT_DIR
    if resume and (found := list_checkpoints(ckpt_dir)):
        start_epoch = load_checkpoint(found[-1], model, loss, optimizer)
    if d.main:
        out.mkdir(parents=True, exist_ok=True)
        ckpt_dir.mkdir(exist_ok=True)
        save_config(config, out / CONFIG_FILE)
    wrapped: nn.Module = module
    if d.world > 1:
        wrapped = nn.parallel.DistributedDataParallel(
            module, device_ids=[device.index] if device.index is not None else None
        )

    train_split, val_split = prepared["train"], prepared["val"]
    sampler: DistributedSampler[int] = DistributedSampler(
        cast("Dataset[int]", range(len(train_split))),
        num_replicas=d.world,
        rank=d.rank,
        shuffle=True,
        seed=config.seed,  # type: ignore[arg-type]
    )
    per_rank = max(1, config.batch_size // d.world)
    log = (
        CurveLog(out, CurveLog.read(out / "metrics.csv", start_epoch), purge_step=start_epoch + 1)
        if d.main
        else None
    )
    # A rich bar on a terminal; off it (a log file) a plain line every ~10 s (panos.progress).
    with progress_bar(
        "train", total=config.epochs, unit="epochs", enabled=progress and d.main, start=start_epoch
    ) as bar:
        for epoch in range(start_epoch + 1, config.epochs + 1):
            t0 = time.perf_counter()
            sampler.set_epoch(epoch)
            order = np.fromiter(iter(sampler), dtype=np.int64)
            sums: dict[str, float] = {}
            for lo in range(0, len(order), per_rank):
                local = order[lo : lo + per_rank]
                result: LossOutput = wrapped(train_split.batch(local, data.tokens, device))
                optimizer.zero_grad(set_to_none=True)
                result.total.backward()
                nn.utils.clip_grad_norm_(module.parameters(), config.grad_clip)
                optimizer.step()
                for k, v in result.terms.items():
                    sums[k] = sums.get(k, 0.0) + float(v) * len(local)
            row: dict[str, float] = {"epoch": float(epoch)}
            row.update({f"train_{k}": v / max(len(order), 1) for k, v in sums.items()})
            row.update({f"val_{k}": v for k, v in _evaluate(module, val_split, data, 1024, device).items()})
            row["epoch_s"] = time.perf_counter() - t0
            if log is not None:
                log.append(row)
                if epoch % config.checkpoint_every == 0 or epoch == config.epochs:
                    save_checkpoint(ckpt_dir, epoch, model, loss, optimizer, config.keep_checkpoints)
            _barrier(d)
            bar.update(epoch, note=f"loss {row.get('train_loss', math.nan):.4f}")
            if stop_after_epoch is not None and epoch >= stop_after_epoch:
                if log is not None:
                    log.close()
                return TrainResult(out, config, model, {}, log.rows if log else [])

    ddp = _ranks_identical(model, d)
    report: dict[str, object] = {}
    if log is not None:
        log.close()
        log.plot(out / "curves.png")
        save_weights(out / WEIGHTS_FILE, model, {"variant": config.variant.variant, "loss": config.loss.loss})
        report = _report(config, data, split, log.rows, model, prepared, device)
        report.update(payload_report(payload_hazard, data, split.val if len(split.val) else split.train))
        hazard = hazard_report(
            payload_hazard, data, split.val if len(split.val) else split.train, config.horizon_s
        )
        report["hazard"] = hazard
        write_reliability_plot(hazard, out / "hazard_reliability.png")
        if payload_hazard.models:
            atomic_write_json(
                out / "hazard.json",
                {
                    "kmeans": None if payload_hazard.kmeans is None else payload_hazard.kmeans.model_dump(),
                    "thresholds": None
                    if payload_hazard.thresholds is None
                    else payload_hazard.thresholds.model_dump(),
                    "models": {k: v.model_dump() for k, v in payload_hazard.models.items()},
                    "prices": {k: payload_hazard.table(k) for k in payload_hazard.models},
                },
            )
        report["ddp"] = {"world_size": d.world, "identical_weights": ddp}
        atomic_write_json(out / "report.json", report)
    _barrier(d)
    return TrainResult(out, config, model, report, log.rows if log else [])


def _ranks_identical(model: SpeedModel, d: _Dist) -> bool:
    """True when every rank holds bit-identical parameters and buffers (checked with all_gather)."""
    if d.world <= 1:
        return True
    flat = torch.cat([v.detach().flatten().float() for v in model.state_dict().values()])
    gathered = [torch.empty_like(flat) for _ in range(d.world)]
    dist.all_gather(gathered, flat)
    return all(torch.equal(gathered[0], g) for g in gathered[1:])


def _report(
    config: TrainConfig,
    data: SequenceData,
    split: object,
    rows: list[dict[str, float]],
    model: SpeedModel,
    prepared: dict[str, PreparedSplit],
    device: torch.device,
) -> dict[str, object]:
    from panos.train.data import Split

    assert isinstance(split, Split) and config.data is not None
    final = rows[-1] if rows else {}
    val = prepared["val"] if len(prepared["val"]) else prepared["train"]
    speed = _predict_split(model, val, data, 1024, device)
    payload = data.arrays["payload_kg"][val.rows]
    by_payload = {
        f"{p:g}": float(speed[payload == p].mean())
        for p in sorted({float(x) for x in payload if np.isfinite(x)})
    }
    valid_rows = np.flatnonzero(data.valid)
    return {
        "variant": config.variant.variant,
        "loss": config.loss.loss,
        "epochs": len(rows),
        "final": {k: v for k, v in final.items() if k.startswith(("train_", "val_"))},
        "best_val_loss": min((r["val_loss"] for r in rows if "val_loss" in r), default=None),
        "sequences": {
            "total": len(data.valid),
            "train": len(split.train),
            "val": len(split.val),
            "excluded_non_finite": data.excluded,
            "non_finite_by_column": data.non_finite,
        },
        "split": {"method": split.method, "train_bags": split.train_bags, "val_bags": split.val_bags},
        "trained_payloads_kg": config.data.trained_payloads_kg,
        "risk_auc_vs_falls": _risk_report(data, valid_rows, config, config.data),
        "val_predicted_speed_by_payload": by_payload,
        "val_target_mean": float(val.columns["target"].mean()),
    }
