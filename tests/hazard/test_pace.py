"""The ground speed a command buys, and the rule that prices it."""

from __future__ import annotations

import numpy as np
import pytest

from panos.hazard.model import HazardModel
from panos.hazard.pace import FLOOR_RATIO, Pace, fit_pace
from panos.hazard.rule import metre_choice, speed_grid


def _rows(n: int = 4000, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    k = rng.integers(0, 3, n)
    v = rng.uniform(0.3, 1.0, n)
    m = rng.choice([0.0, 3.0], n)
    alpha = np.asarray([-0.02, -0.08, -0.10])[k]
    beta = np.asarray([1.0, 0.95, 0.9])[k]
    u = alpha + beta * v - 0.01 * m + rng.normal(0.0, 0.02, n)
    return k, v, u, m


def test_fit_recovers_each_context_and_the_shared_load_slope() -> None:
    k, v, u, m = _rows()
    pace = fit_pace(k, v, u, m, clusters=3)
    assert pace is not None and pace.rows == len(k)
    assert pace.payload_slope == pytest.approx(-0.01, abs=0.003)
    assert np.allclose(pace.intercept, [-0.02, -0.08, -0.10], atol=0.02)
    assert np.allclose(pace.slope, [1.0, 0.95, 0.9], atol=0.03)
    assert pace.rmse_mps == pytest.approx(0.02, abs=0.003)
    # a context with no rows borrows the pooled line instead of failing
    sparse = fit_pace(np.where(k == 2, 1, k), v, u, m, clusters=4)
    assert sparse is not None and 0.9 < sparse.slope[3] < 1.0


def test_too_few_rows_or_only_standing_rows_give_no_pace() -> None:
    k, v, u, m = _rows(40)
    assert fit_pace(k, v, u, m, clusters=3) is None
    k, v, u, m = _rows()
    assert fit_pace(k, np.full_like(v, 0.05), u, m, clusters=3) is None


def test_time_per_metre_always_falls_with_the_command() -> None:
    # a context whose line would say "faster is slower": the floors keep the rule sane
    pace = Pace(intercept=[0.5], slope=[-0.2], payload_slope=-0.05)
    pace_fit = fit_pace(np.zeros(200, int), np.linspace(0.3, 1.0, 200), np.full(200, 0.4), np.zeros(200), 1)
    assert pace_fit is not None and pace_fit.slope[0] == FLOOR_RATIO
    grid = speed_grid(0.1, 1.5, 0.05)
    for p in (pace, pace_fit):
        t = p.seconds_per_metre(np.zeros(len(grid), int), grid, np.full(len(grid), 4.5))
        assert np.all(np.isfinite(t)) and np.all(t <= 1.0 / (FLOOR_RATIO * grid) + 1e-12)
        assert np.all(np.diff(t) < 0)
    standing = Pace(intercept=[0.0], slope=[1.0]).seconds_per_metre(
        np.asarray([0]), np.asarray([0.0]), np.asarray([0.0])
    )
    assert np.isinf(standing[0])


def test_a_lagging_robot_is_told_to_walk_faster() -> None:
    grid = speed_grid(0.3, 1.2, 0.05)
    lam = np.exp(-9.0 + 6.0 * grid)[None, :]
    price = 2e3
    told = grid[int(metre_choice(grid, lam, price)[0])]
    lag = Pace(intercept=[-0.07], slope=[1.0])
    seconds = lag.seconds_per_metre(np.zeros(len(grid), int), grid, np.zeros(len(grid)))
    priced = grid[int(metre_choice(grid, lam, price, seconds)[0])]
    assert priced > told
    # a robot that makes exactly its command prices 1/v
    exact = Pace(intercept=[0.0], slope=[1.0]).seconds_per_metre(
        np.zeros(len(grid), int), grid, np.zeros(len(grid))
    )
    assert grid[int(metre_choice(grid, lam, price, exact)[0])] == told


def test_hazard_json_without_a_pace_prices_one_over_v() -> None:
    doc = {
        "labels": "near-miss",
        "clusters": 1,
        "near_a": [0.0],
        "near_b": [0.5],
        "near_c": [0.0],
        "ell_mean": 0.0,
        "gamma0": -6.0,
        "gamma1": 1.0,
        "delta": [0.0],
        "slope_v": 0.0,
        "slope_m": 0.0,
        "slope_m_k": [0.0],
        "cov": [[0.0] * 5 for _ in range(5)],
        "falls_fitted": 0.0,
        "near_misses_fitted": 0.0,
        "exposure_m": 1.0,
    }
    old = HazardModel.model_validate(doc)
    v = np.asarray([0.3, 0.6])
    assert np.allclose(old.seconds_per_metre(np.zeros(2, int), v, np.zeros(2)), 1.0 / v)
    new = old.model_copy(update={"pace": Pace(intercept=[-0.06], slope=[1.0])})
    back = HazardModel.model_validate_json(new.model_dump_json())
    assert back.pace == new.pace
    assert np.allclose(back.seconds_per_metre(np.zeros(2, int), v, np.zeros(2)), 1.0 / (v - 0.06))
