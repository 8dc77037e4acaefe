"""The decision rule: least seconds plus the price of a fall times the falls, and the price of a budget."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panos.hazard.rule import cheapest, expected_cost_s, metre_choice, price_for_budget, speed_grid


def test_cheapest_trades_seconds_against_priced_falls() -> None:
    seconds = np.asarray([10.0, 6.0, 4.0])
    falls = np.asarray([0.0, 0.001, 0.01])
    assert expected_cost_s(seconds, falls, 1000.0).tolist() == pytest.approx([10.0, 7.0, 14.0])
    assert int(cheapest(seconds, falls, 0.0)) == 2  # falls free: the fastest
    assert int(cheapest(seconds, falls, 1000.0)) == 1
    assert int(cheapest(seconds, falls, 1e6)) == 0  # falls dear: the safest
    assert int(cheapest(seconds, np.asarray([math.inf, 0.001, 0.01]), 1e6)) == 1  # unknown never chosen


def test_metre_choice_is_the_calculus_optimum() -> None:
    # λ = exp(a + b·v): d/dv (1/v + C·λ) = 0 at C·b·λ(v) = 1/v²
    grid = speed_grid(0.2, 1.5, 0.001)
    a, b, c = -9.0, 4.0, 500.0
    v = grid[int(metre_choice(grid, np.exp(a + b * grid), c))]
    assert c * b * math.exp(a + b * v) == pytest.approx(1 / v**2, rel=0.02)


def test_price_for_budget_bisects_a_monotone_fall_count() -> None:
    falls = lambda c: 1.0 / c  # noqa: E731  (falls halve as the price doubles)
    price = price_for_budget(falls, 0.01)
    assert price.status == "met" and price.fall_cost_s == pytest.approx(100.0, rel=1e-9)
    assert price.expected_falls <= 0.01
    assert price_for_budget(lambda c: 0.0, 0.01).status == "not-binding"
    assert price_for_budget(lambda c: 1.0, 0.01).status == "infeasible"
