"""The fall logistic behind the calibrated risk, and the one definition of "a fall follows soon"."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panos.data.signals import fell_within, fit_non_negative_logistic, roc_auc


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


def test_steady_command_waits_for_a_held_command() -> None:
    from panos.data.signals import steady_command

    stamps = np.arange(40) * 100_000_000  # 10 Hz
    command = np.where(np.arange(40) < 20, 0.5, 0.9)
    steady = steady_command(command, stamps, [np.arange(40)], hold_s=1.0)
    assert not steady[:10].any() and steady[10:20].all()  # 1 s after the start
    assert not steady[20:30].any() and steady[30:].all()  # 1 s after the change


def test_near_misses_ignore_transients_where_not_steady() -> None:
    from panos.data.signals import NearMissThresholds, near_miss_events

    arrays = {
        "slip": np.array([0.0, 0.0, 0.5]),
        "v_applied": np.array([0.1, 0.1, 0.5]),
        "v_command": np.array([0.9, 0.9, 0.5]),
        "effort_std": np.zeros(3),
    }
    th = NearMissThresholds(slip=0.3, tracking=0.5, effort=1.0)
    got = near_miss_events(arrays, np.zeros(3), th, steady=np.array([False, True, False]))
    assert got.tolist() == [0.0, 1.0, 1.0]  # transient tracking error ignored; a slip burst always counts


def test_roc_auc() -> None:
    assert roc_auc(np.array([0.1, 0.2, 0.8, 0.9]), np.array([0, 0, 1, 1])) == 1.0
    assert roc_auc(np.array([0.5, 0.5, 0.5]), np.array([0, 1, 1])) == 0.5
    assert np.isnan(roc_auc(np.array([0.1, 0.2]), np.array([1, 1])))


def test_trunk_height_over_the_stance_feet_and_its_dips() -> None:
    from panos.data.signals import fit_near_miss_thresholds, trunk_dip_events, trunk_height

    names = ["joint_pos/x"]
    for foot in ("FR", "FL", "RR", "RL"):
        names += [f"foot_pos/{foot}/x", f"foot_pos/{foot}/z", f"foot_contact/{foot}"]
    row = [0.0]
    for z, c in ((-0.30, 1.0), (-0.28, 1.0), (-0.10, 0.0), (-0.26, 1.0)):  # a swing foot is ignored
        row += [0.1, z, c]
    lowered = list(row)
    lowered[2], lowered[5], lowered[11] = -0.18, -0.18, -0.18
    airborne = [0.0] + [0.1, -0.3, 0.0] * 4
    h = trunk_height(np.asarray([row, lowered, airborne]), names)
    assert h[0] == pytest.approx(0.28) and h[1] == pytest.approx(0.18) and np.isnan(h[2])
    assert np.isnan(trunk_height(np.zeros((2, 1)), ["joint_pos/x"])).all()  # no foot features
    heights = np.concatenate([np.full(99, 0.28), [0.18]])
    n = len(heights)
    arrays = {"slip": np.zeros(n), "v_applied": np.ones(n), "v_command": np.ones(n)}
    th = fit_near_miss_thresholds(arrays, np.zeros(n), height=heights, trunk_quantile=0.02)
    assert 0.18 < th.trunk <= 0.28
    assert trunk_dip_events(h, th).tolist() == [0.0, 1.0, 0.0]
    assert fit_near_miss_thresholds(arrays, np.zeros(n)).trunk == -math.inf  # not sensed: no dips
