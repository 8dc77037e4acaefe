"""The references' per-crossing hazard from evidence: a monotone hazard per terrain on a speed ×
payload grid, from a crossing table (:mod:`panos.hazard.crossings`) of constant-speed runs.

Per terrain and cell of the grid commanded speed × payload, the falls per crossing ``h`` are
estimated so that a cell without a fall is *not* safe (rule ``jeffreys``, the default): the Jeffreys
Beta(½, ½) posterior of ``h`` given the falls ``K`` and crossings ``N`` pooled over the cells at least
as hazardous (same or faster speed, same or heavier payload: ``h`` is assumed non-decreasing in
both), over the rectangle of them that gives the lowest estimate. Pooling only upwards can overstate
a cell's hazard but never understate it — which matters because a reference is the *fastest* speed
that looks safe, exactly where pooling with slower cells (the blocks of an isotonic fit) would
flatter it. The estimate is the posterior mean (the Bayes predictive probability of a fall on the
next crossing), or its ``quantile`` (an upper credible level); a running maximum keeps the surface
monotone. The old rule ``isotonic-mle`` (weighted pool-adjacent-violators, 0/n → 0) is kept for
comparison (``benchmarks/references.py``). Cells without a crossing are unknown and never chosen.

A patch of length ``L`` of a terrain whose calibration crossings averaged ``L_ref`` fails with
``1 − (1 − h)^(L / L_ref)``. What the schedules built on it do: :mod:`panos.eval.references`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from panos.hazard.crossings import HazardCell, HazardKey
from panos.hazard.intervals import beta_quantile

#: Hazard estimators: the Jeffreys posterior pooled upwards (default), the old isotonic MLE.
RULES = ("jeffreys", "isotonic-mle")


def pava(values: Sequence[float], weights: Sequence[float]) -> list[float]:
    """Weighted isotonic (non-decreasing) least-squares fit by pool-adjacent-violators.

    Entries with zero weight are unknown: they are skipped by the fit and come back as NaN.
    """
    keep = [i for i, w in enumerate(weights) if w > 0]
    blocks: list[list[float]] = []  # [weighted mean, weight, count]
    for i in keep:
        blocks.append([float(values[i]), float(weights[i]), 1.0])
        while len(blocks) > 1 and blocks[-2][0] > blocks[-1][0]:
            m2, w2, n2 = blocks.pop()
            m1, w1, n1 = blocks[-1]
            blocks[-1] = [(m1 * w1 + m2 * w2) / (w1 + w2), w1 + w2, n1 + n2]
    fitted: list[float] = []
    for m, _, n in blocks:
        fitted += [m] * int(n)
    out = [math.nan] * len(values)
    for i, v in zip(keep, fitted, strict=True):
        out[i] = v
    return out


def monotone_surface(rates: np.ndarray, weights: np.ndarray, sweeps: int = 50) -> np.ndarray:
    """A surface non-decreasing along both axes fitted to ``rates`` with ``weights`` (0 = unknown).

    Unknown cells stay NaN.
    """
    known = weights > 0
    fit = np.where(known, rates, 0.0).astype(float)
    w = weights.astype(float)
    for _ in range(sweeps):
        before = fit.copy()
        for j in range(fit.shape[1]):
            fit[:, j] = pava(list(fit[:, j]), list(w[:, j]))
        for i in range(fit.shape[0]):
            fit[i, :] = pava(list(fit[i, :]), list(w[i, :]))
        fit = np.where(np.isnan(fit), 0.0, fit)
        if np.allclose(fit, before, atol=1e-12):
            break
    fit = np.maximum.accumulate(np.maximum.accumulate(fit, axis=0), axis=1)
    return np.where(known, fit, np.nan)


def posterior_hazard(falls: float, crossings: float, quantile: float | None = None) -> float:
    """Jeffreys Beta(½ + falls, ½ + crossings − falls) posterior of a per-crossing hazard: its mean
    (``quantile`` None), else that quantile. 0 falls in ``n`` crossings gives ``0.5 / (n + 1)``."""
    a, b = falls + 0.5, crossings - falls + 0.5
    return a / (a + b) if quantile is None else beta_quantile(quantile, a, b)


def upward_pooled_surface(
    falls: np.ndarray, crossings: np.ndarray, quantile: float | None = None
) -> np.ndarray:
    """Per cell (speeds × payloads) the lowest posterior estimate over the rectangles of cells at
    least as hazardous (rows ≥ i, columns ≥ j, anchored at the cell), then a running maximum along
    both axes (which only raises estimates). Cells without a crossing stay NaN."""
    ns, nj = crossings.shape
    # Cumulative sums over the anchored rectangles, from the far corner.
    n_up = crossings[::-1, ::-1].cumsum(0).cumsum(1)[::-1, ::-1]
    k_up = falls[::-1, ::-1].cumsum(0).cumsum(1)[::-1, ::-1]
    est = np.zeros((ns, nj))
    for i in range(ns):
        for j in range(nj):
            if crossings[i, j] <= 0:
                continue
            best = math.inf
            for i2 in range(i, ns):
                for j2 in range(j, nj):
                    # Rectangle [i..i2] × [j..j2] by inclusion–exclusion of the upward sums.
                    n = n_up[i, j] - _at(n_up, i2 + 1, j) - _at(n_up, i, j2 + 1) + _at(n_up, i2 + 1, j2 + 1)
                    k = k_up[i, j] - _at(k_up, i2 + 1, j) - _at(k_up, i, j2 + 1) + _at(k_up, i2 + 1, j2 + 1)
                    best = min(best, posterior_hazard(k, n, quantile))
            est[i, j] = best
    est = np.maximum.accumulate(np.maximum.accumulate(est, axis=0), axis=1)
    return np.where(crossings > 0, est, np.nan)


def _at(a: np.ndarray, i: int, j: int) -> float:
    return float(a[i, j]) if i < a.shape[0] and j < a.shape[1] else 0.0


@dataclass
class CrossingHazard:
    """Monotone per-crossing hazard per terrain on a speed × payload grid.

    Attributes:
        speeds: sorted commanded speeds.
        payloads: sorted payloads.
        hazard: terrain → fitted falls per crossing (speeds × payloads; NaN unknown).
        seconds_per_metre: terrain → mean crossing time per metre (NaN unknown).
        ref_length_m: terrain → mean length of its calibration crossings.
        rule: the hazard estimator (one of :data:`RULES`).
        quantile: the posterior quantile of rule ``jeffreys`` (None: the posterior mean).
    """

    speeds: list[float]
    payloads: list[float]
    hazard: dict[str, np.ndarray]
    seconds_per_metre: dict[str, np.ndarray]
    ref_length_m: dict[str, float]
    rule: str = "jeffreys"
    quantile: float | None = None

    def patch(self, terrain: str, length_m: float, i_speed: int, i_payload: int) -> tuple[float, float]:
        """(fall probability, expected time s) of one patch at grid speed/payload indices."""
        h = self.hazard.get(terrain)
        if h is None or not math.isfinite(h[i_speed, i_payload]):
            return math.nan, math.nan
        ref = self.ref_length_m.get(terrain, length_m) or length_m
        p = 1.0 - (1.0 - float(h[i_speed, i_payload])) ** (length_m / ref)
        spm = float(self.seconds_per_metre[terrain][i_speed, i_payload])
        t = length_m * spm if math.isfinite(spm) else length_m / self.speeds[i_speed]
        return p, t


def fit_crossing_hazard(
    table: Mapping[HazardKey, HazardCell], rule: str = "jeffreys", quantile: float | None = None
) -> CrossingHazard:
    """The monotone hazard model of a hazard table.

    Args:
        table: the calibration hazard table.
        rule: ``jeffreys`` (0/n cells are not safe; the default) or ``isotonic-mle`` (the old rule).
        quantile: the posterior quantile used by ``jeffreys`` (None: the posterior mean).

    Raises:
        ValueError: an unknown rule.
    """
    if rule not in RULES:
        raise ValueError(f"unknown hazard rule {rule!r}; known: {', '.join(RULES)}")
    speeds = sorted({k[1] for k in table})
    payloads = sorted({k[2] for k in table})
    hazard: dict[str, np.ndarray] = {}
    spm: dict[str, np.ndarray] = {}
    ref: dict[str, float] = {}
    for terrain in sorted({k[0] for k in table}):
        n = np.zeros((len(speeds), len(payloads)))
        k = np.zeros_like(n)
        s = np.full_like(n, math.nan)
        metres = crossings = 0.0
        for i, v in enumerate(speeds):
            for j, p in enumerate(payloads):
                c = table.get((terrain, v, p))
                if c is None or c.crossings == 0:
                    continue
                n[i, j], k[i, j], s[i, j] = c.crossings, c.falls, c.seconds_per_metre
                metres += c.metres
                crossings += c.crossings
        if rule == "jeffreys":
            hazard[terrain] = upward_pooled_surface(k, n, quantile)
        else:
            rates = np.where(n > 0, k / np.maximum(n, 1), np.nan)
            hazard[terrain] = monotone_surface(rates, n)
        spm[terrain] = s
        ref[terrain] = metres / crossings if crossings else math.nan
    return CrossingHazard(speeds, payloads, hazard, spm, ref, rule, quantile if rule == "jeffreys" else None)
