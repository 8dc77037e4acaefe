"""Safe-speed targets: a context's fastest speed whose risk, and every slower speed's, is in budget."""

from __future__ import annotations

import numpy as np

from panos.model.losses import DefaultLossConfig
from panos.model.targets import risk_curves, safe_speed_targets


def _two_contexts(rng: np.random.Generator, n: int = 1200) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Easy ground (context 0) and rough ground (context 1), random speeds in [0.3, 1.2]."""
    which = rng.integers(0, 2, n)
    context = np.stack([which * 10.0 + rng.normal(0, 0.1, n), rng.normal(0, 0.1, n)], axis=1)
    speed = rng.uniform(0.3, 1.2, n)
    return context, speed, which


def test_target_is_the_speed_where_risk_crosses_the_budget() -> None:
    rng = np.random.default_rng(0)
    context, speed, which = _two_contexts(rng)
    safe = np.where(which == 0, 1.3, 0.65)  # rough ground turns risky above 0.65 m/s
    risk = np.where(speed > safe, 0.2, 0.005) + rng.uniform(0, 0.005, len(speed))
    config = DefaultLossConfig(neighbours=400, fall_risk_budget=0.02)
    target, weight = safe_speed_targets(context, speed, risk, config, risk_is_probability=True)
    assert target[which == 0].mean() > 1.1  # easy ground: the fastest bin driven
    rough = target[which == 1]
    # At most one bin (0.1 m/s) below the crossing: the bin that straddles it is over budget.
    assert 0.5 < rough.mean() < 0.65 and rough.std() < 0.05
    assert np.all(weight >= config.weight_floor) and np.all(weight <= 1.0)


def test_a_quiet_fast_bin_above_a_risky_one_is_not_admissible() -> None:
    """One lucky fast pass must not make a context that is risky at moderate speed look fast."""
    rng = np.random.default_rng(1)
    context, speed, which = _two_contexts(rng)
    risky_middle = (which == 1) & (speed > 0.6) & (speed < 0.9)
    risk = np.where(risky_middle, 0.3, 0.005)
    config = DefaultLossConfig(neighbours=400, fall_risk_budget=0.02)
    target, _ = safe_speed_targets(context, speed, risk, config, risk_is_probability=True)
    assert target[which == 1].max() < 0.65


def test_budget_scale_follows_the_kind_of_risk() -> None:
    rng = np.random.default_rng(2)
    context, speed, _ = _two_contexts(rng)
    risk = np.full(len(speed), 0.1)  # over the fall budget (0.02), under the sensed budget (0.3)
    config = DefaultLossConfig(neighbours=400)
    as_probability, _ = safe_speed_targets(context, speed, risk, config, risk_is_probability=True)
    as_sensed, _ = safe_speed_targets(context, speed, risk, config, risk_is_probability=False)
    # Nothing was safe as a probability: slow_factor × the slowest speed driven in the context.
    assert np.all(as_probability < 0.3)
    assert as_sensed.mean() > 1.1


def test_risk_curves_ignore_bins_without_evidence() -> None:
    speeds = np.array([[0.31, 0.32, 0.33, 0.95]])
    risks = np.array([[0.1, 0.2, 0.3, 0.9]])
    edges = np.array([0.3, 0.6, 0.9, 1.2])
    risk, speed = risk_curves(speeds, risks, edges, min_count=2)
    assert np.isclose(risk[0, 0], 0.2) and np.isclose(speed[0, 0], 0.32)
    assert np.isnan(risk[0, 1]) and np.isnan(risk[0, 2])  # empty, and a single sample
