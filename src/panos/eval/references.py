"""Privileged references derived from evidence: a monotone hazard model and the schedules it allows.

Input: the per-crossing hazard table (:func:`panos.eval.statistics.hazard_table`) of constant-speed
runs on *calibration* seeds, disjoint from the seeds the references are scored on.

1. Per terrain and cell of the grid commanded speed × payload, the falls per crossing ``h``
   (:mod:`panos.hazard.evidence`: the Jeffreys posterior pooled upwards, so a cell without a fall
   is *not* safe; the old isotonic MLE for comparison). Cells without a crossing are never chosen.
2. A patch of length ``L`` of a terrain whose calibration crossings averaged ``L_ref`` fails with
   ``1 − (1 − h)^(L / L_ref)``; a course run falls with ``1 − Π (1 − p_patch)``.
3. ``oracle``: per course × payload the fastest constant speed whose course fall probability keeps
   the budget. ``oracle-terrain``: per course × payload the per-patch speeds of least expected time
   within the budget (exact dynamic programme over the summed expected falls ``−ln(1 − p)``; each
   patch's options are the decision rule's ``(falls, seconds)`` of :mod:`panos.hazard.rule`, and the
   plan reports the price of a fall at which that rule alone keeps the budget, ``fall_cost_s``: the
   same question the learned targets answer per metre). ``oracle-terrain-blind``:
   one schedule per course that keeps the budget at every benchmark payload (the hazard taken at
   its worst payload). Their time gap is the most payload awareness can gain on the course.
Where no speed keeps the budget the slowest one is taken, flagged ``within_budget = False``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from panos.hazard.crossings import HazardCell, HazardKey
from panos.hazard.evidence import CrossingHazard, fit_crossing_hazard
from panos.hazard.rule import Price, implied_fall_cost

#: (patch name, terrain, length m) per patch of a course.
Layout = Sequence[tuple[str, str, float]]


@dataclass
class Plan:
    """A reference's per-patch speeds with the model's prediction.

    Attributes:
        speeds: commanded speed per patch.
        fall_prob: predicted course fall probability.
        time_s: predicted course time.
        within_budget: whether a schedule within the budget existed.
        fall_cost_s: the price of a fall (s) at which the decision rule alone, per patch, keeps the
            budget (None for the constant plan, which has one speed to choose).
        price_status: how that price was found (:class:`panos.hazard.rule.Price`).
    """

    speeds: list[float]
    fall_prob: float
    time_s: float
    within_budget: bool
    fall_cost_s: float | None = None
    price_status: str | None = None


def _evaluate(
    model: CrossingHazard, layout: Layout, choice: Sequence[int], i_pay: int
) -> tuple[float, float]:
    survive, time_s = 1.0, 0.0
    for (_, terrain, length), i in zip(layout, choice, strict=True):
        p, t = model.patch(terrain, length, i, i_pay)
        if not math.isfinite(p):
            return math.nan, math.nan
        survive *= 1.0 - p
        time_s += t
    return 1.0 - survive, time_s


def constant_plan(model: CrossingHazard, layout: Layout, i_pay: int, budget: float) -> Plan:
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


def patch_option(
    model: CrossingHazard, terrain: str, length_m: float, i_speed: int, payload_indices: Sequence[int]
) -> tuple[float, float]:
    """One patch at one grid speed as an option of the decision rule: ``(expected falls, seconds)``.

    Expected falls are ``−ln(1 − p)`` (additive over patches: a course's survival is the product of
    its patches'), taken at the worst of ``payload_indices`` (a blind schedule must keep the budget
    at each); seconds are the mean over them. An unknown cell is ``(inf, inf)``: never chosen.
    """
    pts = [model.patch(terrain, length_m, i_speed, j) for j in payload_indices]
    if not pts or any(not math.isfinite(p) for p, _ in pts):
        return math.inf, math.inf
    worst = max(p for p, _ in pts)
    falls = math.inf if worst >= 1.0 else -math.log1p(-worst)
    return falls, float(np.mean([t for _, t in pts]))


def schedule_plan(
    model: CrossingHazard, layout: Layout, payload_indices: Sequence[int], budget: float
) -> Plan:
    """Per-patch speeds of least predicted time keeping the budget at every payload of
    ``payload_indices`` (one payload: the payload-aware schedule; all of them: the blind one).

    Per patch and speed the option is :func:`patch_option` (the worst expected falls over the
    payloads, the mean time), the rule's ``time + C·falls`` at the price that keeps the budget
    being reported as ``fall_cost_s``. The schedule is the exact optimum of "least time, summed
    cost within the budget", found
    by dynamic programming over the patches on the Pareto front of (cost, time) — a Lagrange
    multiplier scan can miss it (the choices are discrete), and did: it once gave the payload-aware
    schedule at 0 kg a slower plan than the blind one, which is feasible at every payload.
    """
    cap = -math.log1p(-budget)
    options = [
        [patch_option(model, terrain, length, i, payload_indices) for i in range(len(model.speeds))]
        for _, terrain, length in layout
    ]
    best = _least_time_within(options, cap)
    within = best is not None
    choice = best if best is not None else [0] * len(layout)
    probs = [_evaluate(model, layout, choice, j)[0] for j in payload_indices]
    times = [_evaluate(model, layout, choice, j)[1] for j in payload_indices]
    price: Price = implied_fall_cost(options, cap)
    return Plan(
        [model.speeds[i] for i in choice],
        max(probs),
        float(np.mean(times)),
        within,
        price.fall_cost_s,
        price.status,
    )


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
        rule: the hazard estimator (:data:`panos.hazard.evidence.RULES`).
        quantile: the posterior quantile of rule ``jeffreys`` (None: the posterior mean).
    """

    oracle: dict[tuple[str, float], Plan] = field(default_factory=dict)
    terrain: dict[tuple[str, float], Plan] = field(default_factory=dict)
    blind: dict[tuple[str, float], Plan] = field(default_factory=dict)
    budget: float = 0.02
    model: CrossingHazard | None = None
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
    :func:`~panos.hazard.evidence.fit_crossing_hazard`.
    """
    model = fit_crossing_hazard(table, rule, quantile)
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
