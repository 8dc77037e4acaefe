"""The fall logistic behind the calibrated risk, and the one definition of "a fall follows soon"."""

from __future__ import annotations

import numpy as np

from panos.model.signals import fell_within, fit_logistic


def test_fit_logistic_recovers_signs_and_keeps_monotone_weights_non_negative() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 1.0, (4000, 3))
    logit = -3.0 + 4.0 * x[:, 0] - 3.0 * x[:, 1] - 3.0 * x[:, 2]
    label = rng.random(4000) < 1.0 / (1.0 + np.exp(-logit))
    free, _ = fit_logistic(x, label, monotone=0)
    assert free[0] > 1.0 and free[1] < -1.0 and free[2] < -1.0
    constrained, _ = fit_logistic(x, label, monotone=2)
    assert constrained[0] > 1.0
    assert constrained[1] == 0.0  # a signal may never make a fall less likely
    assert constrained[2] < -1.0  # past the monotone columns, weights are free


def test_fell_within_counts_only_recorded_falls_inside_the_horizon() -> None:
    ttf = np.array([0.0, 1.5, 2.0, 2.5, np.inf, np.nan, -0.1])
    assert fell_within(ttf, 2.0).tolist() == [True, True, True, False, False, False, False]
