"""The ground speed a command buys, and the rule that prices it."""

from __future__ import annotations

import numpy as np
import pytest

from panos.hazard.model import HazardModel
from panos.hazard.pace import FLOOR_RATIO, Pace, PaceConfig, fit_pace
from panos.hazard.rule import metre_choice, speed_grid


def _line(a: float, b: float) -> Pace:
    """A one-context pace that is the line ``a + b·v``."""
    return Pace(knots_mps=[0.0, 1.0], slopes=[b], base_mps=a, offset=[0.0], slope_shift=[0.0])


def _rows(n: int = 6000, seed: int = 0) -> tuple[np.ndarray, ...]:
    """Rows of a robot that lags most at slow commands (a bent curve) and more in context 2."""
    rng = np.random.default_rng(seed)
    k = rng.integers(0, 3, n)
    v = rng.uniform(0.3, 1.2, n)
    m = rng.choice([0.0, 3.0], n)
    u = np.where(v < 0.6, 0.23 + 1.07 * (v - 0.3), 0.55 + 0.85 * (v - 0.6))
    u = u + np.asarray([0.0, 0.0, -0.05])[k] - 0.01 * m + rng.normal(0.0, 0.05, n)
    return k, v, u, m


def test_fit_follows_the_bend_each_context_and_the_shared_load_slope() -> None:
    k, v, u, m = _rows()
    pace = fit_pace(k, v, u, m, clusters=3)
    assert pace is not None and pace.rows == len(k)
    assert pace.payload_slope == pytest.approx(-0.01, abs=0.004)
    probe = np.asarray([0.3, 0.45, 0.6, 0.9, 1.2])
    truth = np.where(probe < 0.6, 0.23 + 1.07 * (probe - 0.3), 0.55 + 0.85 * (probe - 0.6))
    for ctx, shift in ((0, 0.0), (2, -0.05)):
        got = pace.ground_speed(np.full(5, ctx), probe, np.zeros(5))
        assert np.allclose(got, truth + shift, atol=0.02), (ctx, got)
    assert pace.rmse_mps == pytest.approx(0.05, abs=0.005)
    # a straight line through the same rows misses the slow end by more than the bend's fit
    straight = fit_pace(k, v, u, m, clusters=3, config=PaceConfig(knot_step_mps=5.0))
    assert straight is not None and len(straight.slopes) == 1
    slow = np.asarray([0.3])
    line_err = abs(straight.ground_speed(np.zeros(1, int), slow, np.zeros(1))[0] - 0.23)
    bent_err = abs(pace.ground_speed(np.zeros(1, int), slow, np.zeros(1))[0] - 0.23)
    assert line_err > 0.02 and bent_err < line_err / 2
    # a context with no rows borrows the pooled curve instead of failing
    sparse = fit_pace(np.where(k == 2, 1, k), v, u, m, clusters=4)
    assert sparse is not None and sparse.offset[3] == pytest.approx(0.0, abs=1e-6)


def test_too_few_rows_or_only_standing_rows_give_no_pace() -> None:
    k, v, u, m = _rows(40)
    assert fit_pace(k, v, u, m, clusters=3) is None
    k, v, u, m = _rows()
    assert fit_pace(k, np.full_like(v, 0.05), u, m, clusters=3) is None


def test_time_per_metre_always_falls_with_the_command() -> None:
    # a robot whose fit would say "faster is slower": the slope floor keeps the rule sane
    flat = fit_pace(
        np.zeros(400, int), np.linspace(0.3, 1.0, 400), np.linspace(0.5, 0.3, 400), np.zeros(400), 1
    )
    assert flat is not None
    grid = speed_grid(0.1, 1.5, 0.05)
    for p in (_line(0.5, -0.2), flat):
        t = p.seconds_per_metre(np.zeros(len(grid), int), grid, np.full(len(grid), 4.5))
        assert np.all(np.isfinite(t)) and np.all(t <= 1.0 / (FLOOR_RATIO * grid) + 1e-12)
        assert np.all(np.diff(t) < 0)
    assert np.isinf(
        _line(0.0, 1.0).seconds_per_metre(np.asarray([0]), np.asarray([0.0]), np.asarray([0.0]))[0]
    )


def test_a_lagging_robot_is_told_to_walk_faster() -> None:
    grid = speed_grid(0.3, 1.2, 0.05)
    lam = np.exp(-9.0 + 6.0 * grid)[None, :]
    price = 2e3
    told = grid[int(metre_choice(grid, lam, price)[0])]
    zeros = np.zeros(len(grid))
    seconds = _line(-0.07, 1.0).seconds_per_metre(zeros.astype(int), grid, zeros)
    assert grid[int(metre_choice(grid, lam, price, seconds)[0])] > told
    # a robot that makes exactly its command prices 1/v
    exact = _line(0.0, 1.0).seconds_per_metre(zeros.astype(int), grid, zeros)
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
    new = old.model_copy(update={"pace": _line(-0.06, 1.0)})
    back = HazardModel.model_validate_json(new.model_dump_json())
    assert back.pace == new.pace
    assert np.allclose(back.seconds_per_metre(np.zeros(2, int), v, np.zeros(2)), 1.0 / (v - 0.06))
