"""Scores of predicted fall probabilities against what happened: Brier score, reliability table."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the fit needs torch; evaluating a fitted hazard (the run time) does not
    pass

_NS = 1_000_000_000


def brier_score(prob: np.ndarray, label: np.ndarray) -> float:
    """Mean squared error of probabilities against 0/1 outcomes."""
    p = np.asarray(prob, np.float64)
    y = np.asarray(label, np.float64)
    return float(np.mean((p - y) ** 2)) if len(p) else float("nan")


def reliability_table(prob: np.ndarray, label: np.ndarray, bins: int = 10) -> list[dict[str, float]]:
    """Rows of equal count sorted by predicted probability: mean prediction vs observed frequency."""
    p = np.asarray(prob, np.float64)
    y = np.asarray(label, np.float64)
    if len(p) == 0:
        return []
    order = np.argsort(p, kind="mergesort")
    out = []
    for part in np.array_split(order, min(bins, len(p))):
        if len(part):
            out.append(
                {
                    "p_lo": float(p[part].min()),
                    "p_hi": float(p[part].max()),
                    "predicted": float(p[part].mean()),
                    "observed": float(y[part].mean()),
                    "n": len(part),
                    "falls": float(y[part].sum()),
                }
            )
    return out
