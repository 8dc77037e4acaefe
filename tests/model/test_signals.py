"""The fall logistic behind the calibrated risk, and the one definition of "a fall follows soon"."""

from __future__ import annotations

import numpy as np

from panos.model.signals import fell_within, fit_non_negative_logistic


def test_fit_non_negative_logistic_recovers_risky_signals_and_never_rewards_one() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 1.0, (4000, 3))
    logit = -3.0 + 4.0 * x[:, 0] + 2.0 * x[:, 1] - 3.0 * x[:, 2]
    label = rng.random(4000) < 1.0 / (1.0 + np.exp(-logit))
    w, b = fit_non_negative_logistic(x, label)
    assert w[0] > w[1] > 0.5  # the stronger signal weighs more
    assert w[2] == 0.0  # a signal may never make a fall less likely
    assert b < -1.0


def test_fell_within_counts_only_recorded_falls_inside_the_horizon() -> None:
    ttf = np.array([0.0, 1.5, 2.0, 2.5, np.inf, np.nan, -0.1])
    assert fell_within(ttf, 2.0).tolist() == [True, True, True, False, False, False, False]
