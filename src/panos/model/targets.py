"""Safe-speed targets of the ``default`` loss, from weak teleop labels.

Teleop speeds are random, so in one place the data holds slow and fast passes, some of which went
badly. What the regulator needs is the *fastest speed that stays safe* there, a property of the
context (terrain ahead × payload), not of the pass. Regressing each pass's own speed cannot give it:
raw proprioception reveals the current speed (joint velocities scale with it), so a head would
learn to echo it. Instead every sequence gets the safe speed of its context:

1. Context = the sequence's pooled visual tokens (mean and std over tokens, standardised, first
   ``context_dims`` principal components) plus, when the bags are tagged, the payload (training
   metadata only; at run time the head must read the payload from proprioception).
2. Its ``neighbours`` nearest sequences in that space are the context's evidence. There must be
   many more of them than one pass holds (a pass at 10 Hz is 20–60 sequences of one speed), or the
   "context" is a single pass and its curve has one point.
3. The context's risk-versus-speed curve: the neighbours' commanded speeds are binned
   ``speed_bin`` wide and each bin's risk is the mean risk of its passes (bins with fewer than
   ``min_bin_count`` sequences are no evidence either way).
4. A speed is admissible when its bin *and every slower bin* stay within the budget
   (``fall_risk_budget`` when the risk is a fall probability calibrated on recorded falls,
   ``risk_budget`` for the uncalibrated sensed risk: the two scales differ). Risk does not fall
   when the robot speeds up, so a slow bin over budget means the context is hard, and one quiet
   fast bin (a lucky pass) is not evidence that driving fast there is safe.
5. The target is the mean speed driven in the fastest admissible bin. When no bin is admissible,
   it is ``slow_factor`` × the slowest speed driven there.

On easy ground every bin is low risk and the target is near the fastest speed driven; on rough
ground under payload the curve crosses the budget early and the target drops to what was held
safely.
"""

from __future__ import annotations

import numpy as np
import torch

from panos.data.contexts import fit_pca_embedding
from panos.model.losses import DefaultLossConfig


def context_embedding(pooled: np.ndarray, payload_kg: np.ndarray, config: DefaultLossConfig) -> np.ndarray:
    """Coordinates of the visual–payload context of each sequence.

    Args:
        pooled: (N, D) pooled token statistics.
        payload_kg: (N,) payload tag (NaN where unknown: placed at the median payload).
        config: loss settings (``context_dims``, ``payload_scale_kg``).

    Returns:
        (N, ≤ context_dims + 1) float32.
    """
    # The hazard's context embedding (panos.data.contexts), fitted on these rows.
    z = fit_pca_embedding(pooled, config.context_dims).embed(pooled)
    payload = np.asarray(payload_kg, np.float64)
    if np.isfinite(payload).any():
        payload = np.where(np.isfinite(payload), payload, np.nanmedian(payload))
        z = np.concatenate([z, (payload / config.payload_scale_kg)[:, None]], axis=1)
    return z.astype(np.float32)


def knn_indices(points: np.ndarray, k: int, chunk: int = 2048) -> np.ndarray:
    """(N, k) indices of each point's k nearest points (itself included), computed in chunks."""
    x = torch.from_numpy(np.ascontiguousarray(points, np.float32))
    k = min(k, len(x))
    out = np.empty((len(x), k), np.int64)
    for lo in range(0, len(x), chunk):
        d = torch.cdist(x[lo : lo + chunk], x)
        out[lo : lo + chunk] = torch.topk(d, k, largest=False).indices.numpy()
    return out


def risk_curves(
    speeds: np.ndarray, risks: np.ndarray, edges: np.ndarray, min_count: int
) -> tuple[np.ndarray, np.ndarray]:
    """Mean risk and mean speed per speed bin, per row of neighbour samples.

    Args:
        speeds: (N, K) neighbour speeds.
        risks: (N, K) their risks.
        edges: (B + 1,) increasing bin edges.
        min_count: bins with fewer samples come out NaN.

    Returns:
        ``(risk, speed)``, each (N, B) float64, NaN where a bin holds too few samples.
    """
    n = speeds.shape[0]
    bins = len(edges) - 1
    which = np.clip(np.searchsorted(edges, speeds, side="right") - 1, 0, bins - 1)
    flat = (np.arange(n)[:, None] * bins + which).ravel()
    count = np.bincount(flat, minlength=n * bins).reshape(n, bins)
    risk_sum = np.bincount(flat, weights=risks.ravel(), minlength=n * bins).reshape(n, bins)
    speed_sum = np.bincount(flat, weights=speeds.ravel(), minlength=n * bins).reshape(n, bins)
    enough = count >= max(min_count, 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (
            np.where(enough, risk_sum / count, np.nan),
            np.where(enough, speed_sum / count, np.nan),
        )


def safe_speed_targets(
    context: np.ndarray,
    v_applied: np.ndarray,
    risk: np.ndarray,
    config: DefaultLossConfig,
    risk_is_probability: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-sequence safe-speed target and regression weight (see module docstring).

    Args:
        context: (N, D) from :func:`context_embedding`.
        v_applied: (N,) the speed each sequence was driven at, m/s (the held command by default).
        risk: (N,) stability risk in [0, 1].
        config: loss settings.
        risk_is_probability: the risk is calibrated on recorded falls (``fall_risk_budget``
            applies instead of ``risk_budget``).

    Returns:
        ``(target, weight)``, both float32 (N,).
    """
    v = np.asarray(v_applied, np.float64)
    r = np.clip(np.nan_to_num(np.asarray(risk, np.float64), nan=1.0), 0.0, 1.0)
    if len(v) == 0:
        return np.zeros(0, np.float32), np.zeros(0, np.float32)
    neighbours = knn_indices(context, config.neighbours)
    speeds = v[neighbours]  # (N, K)
    lo, hi = float(v.min()), float(v.max())
    edges = lo + config.speed_bin * np.arange(int(np.floor((hi - lo) / config.speed_bin)) + 2)
    # A context with fewer neighbours than bins still has a curve: scale the evidence threshold.
    min_count = min(config.min_bin_count, max(1, speeds.shape[1] // (2 * (len(edges) - 1))))
    bin_risk, bin_speed = risk_curves(speeds, r[neighbours], edges, min_count)
    budget = config.fall_risk_budget if risk_is_probability else config.risk_budget
    # Admissible = within budget, and so is every slower bin with evidence (empty bins are skipped).
    over = np.nan_to_num(bin_risk, nan=0.0) > budget
    admissible = np.isfinite(bin_risk) & (np.cumsum(over, axis=1) == 0)
    fastest = np.where(admissible, bin_speed, -np.inf).max(axis=1)
    fallback = config.slow_factor * speeds.min(axis=1)
    target = np.where(np.isfinite(fastest), fastest, fallback)
    weight = np.maximum(1.0 - r, config.weight_floor)
    return target.astype(np.float32), weight.astype(np.float32)
