"""The explicit payload estimator: window means, a linear fit that extrapolates, the run-time window."""

from __future__ import annotations

import numpy as np
import pytest

from panos.model.payload import (
    FrozenPayloadTracker,
    PayloadEstimator,
    PayloadTracker,
    feature_masks,
    fit_payload_estimator,
    full_window,
    mae_by_payload,
    trailing_mean,
    window_features,
)

NAMES = [
    *(f"joint_pos/j{k}" for k in range(3)),
    *(f"joint_vel/j{k}" for k in range(3)),
    *(f"joint_effort/j{k}" for k in range(3)),
    "slip",
]


def _walk(payload: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Frames at 10 Hz: effort magnitude rises 0.4 N·m per kg and with speed; gait phase flips signs."""
    speed = rng.uniform(0.3, 1.1, n)
    phase = np.sign(np.sin(np.arange(n) * 1.3))
    pos = 0.8 + 0.05 * rng.standard_normal((n, 3))
    vel = phase[:, None] * speed[:, None] * 6.0 * (1 + 0.05 * rng.standard_normal((n, 3)))
    effort = phase[:, None] * (8.0 + 0.4 * payload + 2.5 * speed)[:, None] + rng.normal(0, 0.3, (n, 3))
    return np.concatenate([pos, vel, effort, rng.uniform(0, 0.2, (n, 1))], axis=1)


def test_trailing_mean_stays_inside_its_group_and_window() -> None:
    values = np.arange(6, dtype=float)[:, None]
    stamps = np.array([0, 100, 200, 1500, 0, 100]) * 1_000_000
    group = np.array(["a", "a", "a", "a", "b", "b"])
    out = trailing_mean(values, stamps, group, window_s=1.0)
    assert out[:, 0].tolist() == pytest.approx([0.0, 0.5, 1.0, 3.0, 4.0, 4.5])


def test_feature_masks_pick_leg_features() -> None:
    lin, mag = feature_masks(NAMES)
    assert lin.tolist() == [True] * 3 + [False] * 7
    assert mag.tolist() == [False] * 3 + [True] * 6 + [False]


def test_estimator_fits_and_extrapolates_to_an_unseen_payload() -> None:
    rng = np.random.default_rng(0)
    rows, tags, bags, stamps = [], [], [], []
    for b, payload in enumerate([0.0, 1.0, 2.0, 3.0, 4.0] * 2):
        x = _walk(payload, 300, rng)
        rows.append(x)
        tags += [payload] * len(x)
        bags += [f"bag{b}"] * len(x)
        stamps.append(np.arange(len(x)) * 100_000_000)
    p = np.concatenate(rows)
    mean_p, mean_abs = window_features(p, np.concatenate(stamps), np.asarray(bags))
    full = full_window(np.concatenate(stamps), np.asarray(bags))
    assert full.tolist() == (np.tile(np.arange(300), 10) >= 9).tolist()
    est = fit_payload_estimator(NAMES, mean_p[full], mean_abs[full], np.asarray(tags)[full])
    assert est is not None and est.train_mae_kg is not None and est.train_mae_kg < 0.4
    # effort magnitude carries the payload, and sign flips of the gait phase do not
    assert max(est.w_abs[6:9]) > 0 and est.w_lin[6:9] == [0.0, 0.0, 0.0]
    unseen = _walk(5.0, 300, rng)
    um, ua = window_features(unseen, np.arange(300) * 100_000_000, np.zeros(300))
    guess = est.estimate(um, ua)
    assert abs(guess[20:].mean() - 5.0) < 0.6  # linear in the efforts: no saturation at 4 kg
    mae = mae_by_payload(guess, np.full(300, 5.0))
    assert set(mae) == {"5"} and mae["5"] < 1.2


def test_estimator_needs_two_payloads() -> None:
    p = np.ones((20, len(NAMES)))
    assert fit_payload_estimator(NAMES, p, p, np.zeros(20)) is None


def test_tracker_reproduces_the_training_window() -> None:
    rng = np.random.default_rng(1)
    p = np.concatenate([_walk(0.0, 100, rng), _walk(4.0, 100, rng)])
    tags = np.repeat([0.0, 4.0], 100)
    stamps = np.concatenate([np.arange(100), np.arange(100)]) * 100_000_000
    bags = np.repeat(["a", "b"], 100)
    mean_p, mean_abs = window_features(p, stamps, bags)
    est = fit_payload_estimator(NAMES, mean_p, mean_abs, tags)
    assert est is not None
    offline = est.estimate(mean_p, mean_abs)
    tracker = PayloadTracker(est)
    online = [tracker.update(int(s), x) for s, x in zip(stamps[100:], p[100:], strict=True)]
    np.testing.assert_allclose(online, offline[100:], atol=1e-9)
    assert tracker.update(int(stamps[-1]), p[-1]) == online[-1]  # the same frame again: no change
    assert tracker.run_mean_kg == pytest.approx(np.mean(online))
    tracker.reset()
    assert tracker.run_mean_kg is None


def test_frozen_tracker_holds_the_estimate_of_its_first_second() -> None:
    """``panos-frozen``: the estimate follows the window for the first second, then stays put."""
    est = PayloadEstimator(w_lin=[1.0], w_abs=[0.0], bias=0.0, window_s=0.5)  # kg = mean of the input
    frozen = FrozenPayloadTracker(PayloadTracker(est), after_s=1.0)
    live = PayloadTracker(est)
    ms = 1_000_000
    out, ref = [], []
    for k in range(31):  # 10 Hz for 3 s; the load is 1 kg up to 2 s, then 4 kg
        kg = 1.0 if k < 20 else 4.0
        t0 = 0.2 * k  # the first 1 s: a rising input, so the value at 1 s is not the first frame's
        value = np.array([min(t0, 1.0) if k <= 10 else kg])
        out.append(frozen.update(5_000 * ms + k * 100 * ms, value))
        ref.append(live.update(5_000 * ms + k * 100 * ms, value))
    assert out[:11] == pytest.approx(ref[:11])  # passed through until 1 s after the first frame
    assert frozen.frozen_kg == pytest.approx(ref[10])
    assert out[11:] == pytest.approx([ref[10]] * 20)  # held, although the load changed
    assert ref[-1] == pytest.approx(4.0) and out[-1] != pytest.approx(4.0)
    assert frozen.run_mean_kg == pytest.approx(float(np.mean(out)))
    assert frozen.update(5_000 * ms, np.array([9.0])) == out[-1]  # an old frame changes nothing
    frozen.reset()
    assert frozen.run_mean_kg is None and frozen.frozen_kg is None
    assert frozen.update(0, np.array([2.0])) == pytest.approx(2.0)  # a new run follows again
    with pytest.raises(ValueError):
        FrozenPayloadTracker(PayloadTracker(est), after_s=-1.0)
