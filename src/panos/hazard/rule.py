"""The decision rule: the speed of least expected cost, seconds plus the price of a fall.

Every speed choice of the project is one question: *which option costs least in expected seconds*,
``time + C · falls``, with ``C`` the price of a fall in seconds (``fall_cost_s``):

* the learned targets: per context and payload, per metre, ``t(v) + C · λ(context, v, payload)``
  (the seconds a metre takes: ``1/v``, or at the ground speed command ``v`` makes,
  :mod:`panos.hazard.pace`; plus the price times the falls per metre) over a speed grid
  (:func:`panos.hazard.speeds.rule_speeds`);
* the references (:mod:`panos.eval.references`): per patch and speed, the patch's predicted time
  plus the price times its expected falls ``−ln(1 − p)``; their exact dynamic programme keeps a
  course budget, and the budget is that rule at the price that meets it (its Lagrangian dual,
  :func:`implied_fall_cost`), which the reference reports.

A course budget becomes a price through :func:`price_for_budget`: the smallest ``C`` (bisection on
``log C``) at which the options the rule picks meet the budget. Expected falls are monotone
non-increasing in ``C`` (for a cost ``t(v) + C·f(v)`` with ``f`` increasing in ``v`` the minimiser
cannot get faster as ``C`` grows), so bisection finds it. Why a price and not a certificate (the
fastest speed whose upper bound keeps a uniform per-metre share of the budget): a share per metre
cannot be certified from teleop (docs/model.md, "What a 2 % course budget can certify"); a price
spends the budget where it buys the most time, slow where falls are dear and fast where they are
cheap, which is what a good course schedule does.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: Search range of the price of a fall, seconds: 0.1 s (falls almost free) to 10⁹ s (never risk one).
FALL_COST_RANGE_S = (1e-1, 1e9)


def expected_cost_s(seconds: np.ndarray | float, falls: np.ndarray | float, fall_cost_s: float) -> np.ndarray:
    """Expected cost of options in seconds: ``seconds + fall_cost_s · falls`` (broadcast)."""
    return np.asarray(seconds, np.float64) + float(fall_cost_s) * np.asarray(falls, np.float64)


def cheapest(seconds: np.ndarray, falls: np.ndarray, fall_cost_s: float) -> np.ndarray:
    """Index of the option of least expected cost along the last axis (ties: the first, i.e. the
    slowest when options are sorted by speed). Options with a non-finite cost are never picked
    unless all are."""
    cost = expected_cost_s(seconds, falls, fall_cost_s)
    cost = np.where(np.isfinite(cost), cost, np.inf)
    return np.asarray(np.argmin(cost, axis=-1))


def speed_grid(v_lo: float, v_hi: float, step: float) -> np.ndarray:
    """Commanded speeds ``v_lo, v_lo + step, … ≤ v_hi`` (at least ``[v_lo]``)."""
    grid = np.arange(v_lo, v_hi + 1e-9, step)
    return grid if len(grid) else np.asarray([v_lo])


def metre_choice(
    grid: np.ndarray, lam: np.ndarray, fall_cost_s: float, seconds: np.ndarray | None = None
) -> np.ndarray:
    """Per row of ``lam`` (…, G) falls per metre at the speeds of ``grid`` (G,): the index of the
    speed of least ``t + C·λ``, with ``t`` the seconds per metre at each (``seconds``, broadcast
    against ``lam``; None: ``1/v``)."""
    t = 1.0 / np.asarray(grid, np.float64) if seconds is None else np.asarray(seconds, np.float64)
    return cheapest(np.broadcast_to(t, np.shape(lam)), lam, fall_cost_s)


@dataclass(frozen=True)
class Price:
    """A price of a fall derived from a budget, with how it was found.

    Attributes:
        fall_cost_s: the price, seconds per fall.
        expected_falls: the expected falls the rule's choices give at that price (over the course).
        status: ``met`` (the budget is met at this price), ``not-binding`` (even the fastest choices
            keep the budget: the lowest price of the range), ``infeasible`` (even the slowest choices
            break it: :func:`price_for_budget` returns the highest price of the range, and
            :func:`panos.hazard.speeds.derive_fall_cost` the price that keeps the expected falls
            within ``floor_slack`` × the budget of what the slowest choices cost, so that the edge
            of the range never decides), ``set``
            (given, not derived).
        floor_falls: ``infeasible`` only: the expected falls of the slowest choices, the least that
            any price can reach (a budget needs at least ``1 − exp(−floor_falls)`` to be met).
    """

    fall_cost_s: float
    expected_falls: float
    status: str
    floor_falls: float | None = None

    @property
    def floor_probability(self) -> float | None:
        """``1 − exp(−floor_falls)``: the smallest budget that could be met (``infeasible`` only)."""
        return None if self.floor_falls is None else float(-math.expm1(-self.floor_falls))

    @property
    def fall_probability(self) -> float:
        """``1 − exp(−expected falls)``."""
        return float(-math.expm1(-self.expected_falls))


def price_for_budget(
    falls_at: Callable[[float], float],
    budget_falls: float,
    cost_range_s: tuple[float, float] = FALL_COST_RANGE_S,
    iterations: int = 60,
) -> Price:
    """The smallest price whose choices keep ``falls_at(C) ≤ budget_falls`` (bisection on log C).

    Args:
        falls_at: expected falls of the rule's choices at price ``C`` (non-increasing in ``C``).
        budget_falls: the budget as expected falls (``−ln(1 − course budget)``).
        cost_range_s: the prices searched.
        iterations: bisection steps (60 halve a 23-decade range to 1e-16 of a decade).
    """
    lo, hi = (math.log(c) for c in cost_range_s)
    f_lo, f_hi = falls_at(math.exp(lo)), falls_at(math.exp(hi))
    if f_lo <= budget_falls:
        return Price(math.exp(lo), f_lo, "not-binding")
    if f_hi > budget_falls:
        return Price(math.exp(hi), f_hi, "infeasible", floor_falls=f_hi)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        f = falls_at(math.exp(mid))
        if f <= budget_falls:
            hi, f_hi = mid, f
        else:
            lo = mid
    return Price(math.exp(hi), f_hi, "met")


def implied_fall_cost(options: list[list[tuple[float, float]]], budget_falls: float) -> Price:
    """The price at which choosing each patch's cheapest option (``time + C·falls``) keeps
    ``budget_falls``: the Lagrangian form of a per-course budget over per-patch options.

    Args:
        options: per patch, per option ``(expected falls, time s)`` (what the references' dynamic
            programme chooses among).
        budget_falls: the course budget as expected falls.
    """
    falls = [np.asarray([c for c, _ in row], np.float64) for row in options]
    times = [np.asarray([t for _, t in row], np.float64) for row in options]

    def total(c: float) -> float:
        out = 0.0
        for f, t in zip(falls, times, strict=True):
            out += float(f[int(cheapest(t, f, c))])
        return out

    return price_for_budget(total, budget_falls)
