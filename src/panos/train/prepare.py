"""Per-split training tensors: normalisation statistics, risk, confidence and safe-speed targets."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from panos.data.signals import RiskScales, normalised_slip, stability_risk
from panos.hazard.fit import PayloadHazard
from panos.model.base import NormStats
from panos.model.losses import DefaultLossConfig, PaperLossConfig
from panos.model.targets import context_embedding, safe_speed_targets
from panos.train.data import SequenceData, TokenStore


def fit_norm_stats(data: SequenceData, rows: np.ndarray, scales: RiskScales) -> NormStats:
    """Normalisation of tokens, proprio, speed and slip, fitted on ``rows`` (the training split)."""
    total = torch.zeros(0, dtype=torch.float64)
    total_sq = total
    count = 0
    for lo in range(0, len(rows), 2048):
        t = data.tokens.get(rows[lo : lo + 2048]).double().flatten(0, 1)  # (rows·n_v, d_v)
        total = t.sum(0) if count == 0 else total + t.sum(0)
        total_sq = (t * t).sum(0) if count == 0 else total_sq + (t * t).sum(0)
        count += t.shape[0]
    mean = total / max(count, 1)
    std = (total_sq / max(count, 1) - mean * mean).clamp_min(0.0).sqrt()
    proprio = data.arrays["proprio"][rows].astype(np.float64)
    speed = data.arrays["v_applied"][rows].astype(np.float64)
    return NormStats(
        token_mean=mean.numpy(),
        token_std=std.numpy(),
        proprio_mean=proprio.mean(axis=0),
        proprio_std=proprio.std(axis=0),
        speed_mean=float(speed.mean()),
        speed_std=float(speed.std()),
        slip_lo=scales.slip.lo,
        slip_hi=scales.slip.hi,
    )


@dataclass
class PreparedSplit:
    """The tensors one split trains or validates on (tokens are gathered per batch)."""

    rows: np.ndarray
    """Global row numbers."""
    columns: dict[str, torch.Tensor]
    """``proprio`` (n, d_P) and per-sequence ``v_applied``, ``slip``, ``risk``, ``target``,
    ``weight``, ``confidence_target``."""

    def __len__(self) -> int:
        return len(self.rows)

    def batch(self, local: np.ndarray, tokens: TokenStore, device: torch.device) -> dict[str, torch.Tensor]:
        """The batch of local indices ``local`` on ``device``."""
        index = torch.from_numpy(np.asarray(local, np.int64))
        out = {k: v[index].to(device, non_blocking=True) for k, v in self.columns.items()}
        out["tokens"] = tokens.get(self.rows[local]).to(device, non_blocking=True)
        return out


def command_space_speed(arrays: dict[str, np.ndarray], rows: np.ndarray) -> np.ndarray:
    """The speed each sequence was *commanded* at where the bag records it, else odometry's.

    The regulator's output is a command, and a legged robot delivers less than it is asked for
    (the simulated Go2 walks ~0.9 m/s for 1.0, less on rough ground and under load). Safe speeds
    learned in odometry space and sent as commands would under-drive every patch by that gap, so the
    ``default`` loss labels with the operator's command that was held (still only operator-applied
    velocities, never a planner's). The ``paper`` loss keeps odometry, as written.
    """
    applied = arrays["v_applied"][rows].astype(np.float64)
    command = arrays.get("v_command")
    if command is None:
        return applied
    held = command[rows].astype(np.float64)
    return np.where(np.isfinite(held), held, applied)


def prepare_splits(
    data: SequenceData,
    splits: dict[str, np.ndarray],
    loss: PaperLossConfig | DefaultLossConfig,
    scales: RiskScales,
    horizon_s: float,
    payload_hazard: PayloadHazard | None = None,
) -> dict[str, PreparedSplit]:
    """Risk, confidence targets and (``default`` loss) safe-speed targets for each split.

    With ``targets: hazard`` (default) the targets are ``payload_hazard``'s (fitted on the training
    bags, see :mod:`panos.hazard.fit`). With ``risk-curve``, the context embedding is fitted on
    all given rows together (it is unsupervised) and safe-speed neighbours are searched within each
    split, so validation targets never borrow training labels. ``payload_est`` (the payload level a
    payload-aware head reads: :func:`panos.model.payload.causal_level` of the 1-s estimates along
    each sequence, as the run-time tracker gives it) is a column whenever an estimator was fitted.
    """
    arrays = data.arrays
    risk_all = stability_risk(arrays, scales, use_falls=True, horizon_s=horizon_s)
    slip_n = normalised_slip(arrays["slip"], scales.slip)
    all_rows = np.concatenate([r for r in splits.values()]) if splits else np.zeros(0, np.int64)
    context: np.ndarray | None = None
    use_hazard = (
        isinstance(loss, DefaultLossConfig)
        and loss.targets == "hazard"
        and payload_hazard is not None
        and payload_hazard.target is not None
    )
    if isinstance(loss, DefaultLossConfig) and len(all_rows) and not use_hazard:
        context = context_embedding(data.tokens.pooled(all_rows), arrays["payload_kg"][all_rows], loss)
    out: dict[str, PreparedSplit] = {}
    offset = 0
    for name, rows in splits.items():
        risk = np.nan_to_num(risk_all[rows], nan=0.0)
        v = arrays["v_applied"][rows].astype(np.float64)
        if use_hazard and isinstance(loss, DefaultLossConfig) and payload_hazard is not None:
            hazard_target = payload_hazard.target
            assert hazard_target is not None
            target = hazard_target[rows]
            weight = np.maximum(1.0 - risk, loss.weight_floor)
            confidence_target = 1.0 - risk
        elif isinstance(loss, DefaultLossConfig) and context is not None and len(rows):
            held = command_space_speed(arrays, rows) if loss.label == "command" else v
            target, weight = safe_speed_targets(
                context[offset : offset + len(rows)],
                held,
                risk,
                loss,
                risk_is_probability=scales.calibration is not None,
            )
            confidence_target = 1.0 - risk
        else:
            target, weight = v, np.ones(len(rows))
            confidence_target = 1.0 - slip_n[rows]
        offset += len(rows)

        def f32(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))

        columns = {
            "proprio": f32(arrays["proprio"][rows]),
            "v_applied": f32(v),
            "slip": f32(arrays["slip"][rows]),
            "risk": f32(risk),
            "target": f32(target),
            "weight": f32(weight),
            "confidence_target": f32(confidence_target),
        }
        if payload_hazard is not None and payload_hazard.estimator is not None:
            columns["payload_est"] = f32(np.nan_to_num(payload_hazard.payload_level[rows]))
        out[name] = PreparedSplit(rows=rows, columns=columns)
    return out
