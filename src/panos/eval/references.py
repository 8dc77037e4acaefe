"""Privileged references derived from evidence: a monotone hazard model and the schedules it allows.

Input: the per-crossing hazard table (:func:`panos.eval.statistics.hazard_table`) of constant-speed
runs on *calibration* seeds, disjoint from the seeds the references are scored on.

1. Per terrain and cell of the grid commanded speed × payload, the falls per crossing ``h`` are
   estimated so that a cell without a fall is *not* safe (rule ``jeffreys``, the default): the
   Jeffreys Beta(½, ½) posterior of ``h`` given the falls ``K`` and crossings ``N`` pooled over the
   cells at least as hazardous (same or faster speed, same or heavier payload: ``h`` is assumed
   non-decreasing in both), over the rectangle of them that gives the lowest estimate. Pooling
   only upwards can overstate a cell's hazard but never understate it — which matters because a
   reference is the *fastest* speed that looks safe, exactly where pooling with slower cells (the
   blocks of an isotonic fit) would flatter it. The estimate is the posterior mean (the Bayes
   predictive probability of a fall on the next crossing), or its ``quantile`` (an upper credible
   level); a running maximum keeps the surface monotone. The old rule ``isotonic-mle`` (weighted
   pool-adjacent-violators, 0/n → 0) is kept for comparison (``benchmarks/references.py``).
   Cells without a crossing are unknown and never chosen.
2. A patch of length ``L`` of a terrain whose calibration crossings averaged ``L_ref`` fails with
   ``1 − (1 − h)^(L / L_ref)``; a course run falls with ``1 − Π (1 − p_patch)``.
3. ``oracle``: per course × payload the fastest constant speed whose course fall probability keeps
   the budget. ``oracle-terrain``: per course × payload the per-patch speeds of least expected time
   within the budget (Lagrangian search over the summed ``−ln(1 − p)``). ``oracle-terrain-blind``:
   one schedule per course that keeps the budget at every benchmark payload (the hazard taken at
   its worst payload). Their time gap is the most payload awareness can gain on the course.
Where no speed keeps the budget the slowest one is taken, flagged ``within_budget = False``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from panos.eval.statistics import HazardCell, HazardKey, beta_quantile

#: (patch name, terrain, length m) per patch of a course.
Layout = Sequence[tuple[str, str, float]]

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
class HazardModel:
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


def fit_hazard(
    table: Mapping[HazardKey, HazardCell], rule: str = "jeffreys", quantile: float | None = None
) -> HazardModel:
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
    return HazardModel(speeds, payloads, hazard, spm, ref, rule, quantile if rule == "jeffreys" else None)


@dataclass
class Plan:
    """A reference's per-patch speeds with the model's prediction.

    Attributes:
        speeds: commanded speed per patch.
        fall_prob: predicted course fall probability.
        time_s: predicted course time.
        within_budget: whether a schedule within the budget existed.
    """

    speeds: list[float]
    fall_prob: float
    time_s: float
    within_budget: bool


def _evaluate(model: HazardModel, layout: Layout, choice: Sequence[int], i_pay: int) -> tuple[float, float]:
    survive, time_s = 1.0, 0.0
    for (_, terrain, length), i in zip(layout, choice, strict=True):
        p, t = model.patch(terrain, length, i, i_pay)
        if not math.isfinite(p):
            return math.nan, math.nan
        survive *= 1.0 - p
        time_s += t
    return 1.0 - survive, time_s


def constant_plan(model: HazardModel, layout: Layout, i_pay: int, budget: float) -> Plan:
    """The fastest constant speed within the budget (the slowest speed when none is)."""
    best: Plan | None = None
    for i in range(len(model.speeds)):
        prob, t = _evaluate(model, layout, [i] * len(layout), i_pay)
        if math.isfinite(prob) and prob <= budget:
            best = Plan([model.speeds[i]] * len(layout), prob, t, True)
    if best is None:
        prob, t = _evaluate(model, layout, [0] * len(layout), i_pay)
        best = Plan([model.speeds[0]] * len(layout), prob, t, False)
    return best


def _least_time_within(options: Sequence[Sequence[tuple[float, float]]], cap: float) -> list[int] | None:
    """Choice per patch minimising the summed time with the summed cost ≤ ``cap`` (None: infeasible).

    Exact: the partial schedules kept after each patch are the non-dominated (cost, time) ones.
    """
    front: list[tuple[float, float, list[int]]] = [(0.0, 0.0, [])]
    for row in options:
        grown = [
            (c0 + c, t0 + t, [*choice, i])
            for c0, t0, choice in front
            for i, (c, t) in enumerate(row)
            if math.isfinite(c) and c0 + c <= cap + 1e-12
        ]
        grown.sort(key=lambda x: (x[0], x[1]))
        front = []
        for cand in grown:
            if not front or cand[1] < front[-1][1] - 1e-12:
                front.append(cand)
        if not front:
            return None
    return min(front, key=lambda x: x[1])[2]


def schedule_plan(model: HazardModel, layout: Layout, payload_indices: Sequence[int], budget: float) -> Plan:
    """Per-patch speeds of least predicted time keeping the budget at every payload of
    ``payload_indices`` (one payload: the payload-aware schedule; all of them: the blind one).

    Per patch and speed the cost is the worst ``−ln(1 − p)`` over the payloads and the time their
    mean. The schedule is the exact optimum of "least time, summed cost within the budget", found
    by dynamic programming over the patches on the Pareto front of (cost, time) — a Lagrange
    multiplier scan can miss it (the choices are discrete), and did: it once gave the payload-aware
    schedule at 0 kg a slower plan than the blind one, which is feasible at every payload.
    """
    cap = -math.log1p(-budget)
    options: list[list[tuple[float, float]]] = []  # per patch, per speed: (risk cost, time)
    for _, terrain, length in layout:
        row = []
        for i in range(len(model.speeds)):
            pts = [model.patch(terrain, length, i, j) for j in payload_indices]
            if not pts or any(not math.isfinite(p) for p, _ in pts):
                row.append((math.inf, math.inf))
                continue
            worst = max(p for p, _ in pts)
            cost = math.inf if worst >= 1.0 else -math.log1p(-worst)
            row.append((cost, float(np.mean([t for _, t in pts]))))
        options.append(row)
    best = _least_time_within(options, cap)
    within = best is not None
    choice = best if best is not None else [0] * len(layout)
    probs = [_evaluate(model, layout, choice, j)[0] for j in payload_indices]
    times = [_evaluate(model, layout, choice, j)[1] for j in payload_indices]
    return Plan([model.speeds[i] for i in choice], max(probs), float(np.mean(times)), within)


@dataclass
class References:
    """The three privileged references per course (× payload).

    Attributes:
        oracle: (course, payload) → constant plan.
        terrain: (course, payload) → payload-aware per-patch plan.
        blind: (course, payload) → the payload-blind plan (the same speeds at every payload).
        budget: the course-level fall budget they keep.
        model: the monotone hazard model they come from.
        calibrated: the hazard came from calibration seeds disjoint from the scored ones.
        rule: the hazard estimator (:data:`RULES`).
        quantile: the posterior quantile of rule ``jeffreys`` (None: the posterior mean).
    """

    oracle: dict[tuple[str, float], Plan] = field(default_factory=dict)
    terrain: dict[tuple[str, float], Plan] = field(default_factory=dict)
    blind: dict[tuple[str, float], Plan] = field(default_factory=dict)
    budget: float = 0.02
    model: HazardModel | None = None
    calibrated: bool = True
    rule: str = "jeffreys"
    quantile: float | None = None


def derive_references(
    table: Mapping[HazardKey, HazardCell],
    layouts: Mapping[str, Layout],
    payloads: Sequence[float],
    budget: float,
    calibrated: bool = True,
    quantile: float | None = None,
    rule: str = "jeffreys",
) -> References:
    """``oracle``, ``oracle-terrain`` and ``oracle-terrain-blind`` for each course and payload.

    Payloads without calibration evidence are left out; ``rule`` and ``quantile`` go to
    :func:`fit_hazard`.
    """
    model = fit_hazard(table, rule, quantile)
    refs = References(budget=budget, model=model, calibrated=calibrated, rule=rule, quantile=model.quantile)
    idx = [model.payloads.index(p) for p in payloads if p in model.payloads]
    if not model.speeds or not idx:
        return refs
    for course, layout in layouts.items():
        blind = schedule_plan(model, layout, idx, budget)
        for j in idx:
            payload = model.payloads[j]
            refs.oracle[(course, payload)] = constant_plan(model, layout, j, budget)
            refs.terrain[(course, payload)] = schedule_plan(model, layout, [j], budget)
            prob, t = _evaluate(model, layout, [model.speeds.index(v) for v in blind.speeds], j)
            refs.blind[(course, payload)] = Plan(list(blind.speeds), prob, t, blind.within_budget)
    return refs
