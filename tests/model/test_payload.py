"""The explicit payload estimator: window means, a calibration fit that is unbiased and extrapolates,
the run-time window and the level that follows a change of the load."""

from __future__ import annotations

import numpy as np
import pytest

from panos.model.payload import (
    FrozenPayloadTracker,
    PayloadEstimator,
    PayloadTracker,
    causal_level,
    feature_masks,
    fit_payload_estimator,
    full_window,
    mae_by_payload,
    trailing_mean,
    window_features,
)
from panos.model.payload_level import PayloadLevel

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
    assert lin.tolist() == [True] * 9 + [False]
    assert mag.tolist() == [False] * 3 + [True] * 6 + [False]
    lin, _ = feature_masks(["foot_pos/FR/z", "foot_contact/FR", "FR_hip_joint.effort"])
    assert lin.tolist() == [True, False, True]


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
    assert est.method == "calibration"
    # effort magnitude carries the payload; the signed means of phase-flipping efforts barely do
    assert max(est.w_abs[6:9]) > 0 and max(abs(w) for w in est.w_lin[6:9]) < 0.1 * max(est.w_abs[6:9])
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
    online, levels = [], []
    for s, x in zip(stamps[100:], p[100:], strict=True):
        levels.append(tracker.update(int(s), x))
        online.append(tracker.window_kg)
    np.testing.assert_allclose(online, offline[100:], atol=1e-9)
    # the level the tracker returns is the one training feeds the head
    np.testing.assert_allclose(levels, causal_level(offline, stamps, bags, est)[100:], atol=1e-9)
    assert tracker.estimate_kg == levels[-1]
    assert tracker.update(int(stamps[-1]), p[-1]) == levels[-1]  # the same frame again: no change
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
    for k in range(41):  # 10 Hz for 4 s; the load is 1 kg up to 2 s, then 4 kg
        kg = 1.0 if k < 20 else 4.0
        t0 = 0.2 * k  # the first 1 s: a rising input, so the value at 1 s is not the first frame's
        value = np.array([min(t0, 1.0) if k <= 10 else kg])
        out.append(frozen.update(5_000 * ms + k * 100 * ms, value))
        ref.append(live.update(5_000 * ms + k * 100 * ms, value))
    assert out[:11] == pytest.approx(ref[:11])  # passed through until 1 s after the first frame
    assert frozen.frozen_kg == pytest.approx(ref[10])
    assert out[11:] == pytest.approx([ref[10]] * 30)  # held, although the load changed
    assert ref[-1] == pytest.approx(4.0) and out[-1] != pytest.approx(4.0)
    assert frozen.run_mean_kg == pytest.approx(float(np.mean(out)))
    assert frozen.update(5_000 * ms, np.array([9.0])) == out[-1]  # an old frame changes nothing
    frozen.reset()
    assert frozen.run_mean_kg is None and frozen.frozen_kg is None
    assert frozen.update(0, np.array([2.0])) == pytest.approx(2.0)  # a new run follows again
    with pytest.raises(ValueError):
        FrozenPayloadTracker(PayloadTracker(est), after_s=-1.0)


def test_calibration_fit_is_unbiased_where_a_regression_shrinks() -> None:
    """Noisy features: a regression of the tag on them pulls run means towards the middle payload;
    the calibration fit reads the load back without that bias (the run-mean MAE target)."""
    rng = np.random.default_rng(3)
    names = ["joint_effort/a", "joint_effort/b"]
    payloads = np.repeat([0.0, 2.0, 4.0], 2000)
    signal = 0.4 * payloads
    feats = np.stack(
        [signal + rng.normal(0, 1.0, len(payloads)), 0.5 * signal + rng.normal(0, 1.0, len(payloads))], 1
    )
    zeros = np.zeros_like(feats)
    est = fit_payload_estimator(names, feats, zeros, payloads)
    assert est is not None
    guess = est.estimate(feats, zeros)
    for kg in (0.0, 4.0):
        assert abs(guess[payloads == kg].mean() - kg) < 0.1
    # the regression of the tag on the same features shrinks its run means by > 0.5 kg at the ends
    x = np.concatenate([np.ones((len(feats), 1)), feats], 1)
    coef = np.linalg.lstsq(x, payloads, rcond=None)[0]
    assert (x @ coef)[payloads == 4.0].mean() < 3.5


def _window_noise(n: int, rng: np.random.Generator, sd: float) -> np.ndarray:
    """10 Hz frames of 1-s window estimates: a trailing mean of white noise, ``sd`` per window."""
    white = rng.normal(0.0, sd * np.sqrt(10), n + 9)
    return np.convolve(white, np.ones(10) / 10, mode="valid")[:n]


def test_level_holds_a_constant_load_without_false_changes() -> None:
    rng = np.random.default_rng(4)
    level = PayloadLevel()
    est = 2.0 + _window_noise(6000, rng, 0.6)  # ten minutes at 10 Hz
    out = [level.update(k * 100_000_000, float(e)) for k, e in enumerate(est)]
    assert len(level.changes_ns) <= 1  # ~1 false change per hour at this noise
    assert abs(out[-1] - 2.0) < 0.2
    off = np.abs(np.asarray(out[100:]) - 2.0) > 0.5
    assert off.mean() < 0.01 and (np.abs(est[100:] - 2.0) > 0.5).mean() > 0.3  # the window swings


@pytest.mark.parametrize(("before", "after"), [(0.0, 3.0), (4.5, 0.0)])
def test_level_follows_a_change_of_the_load_within_seconds(before: float, after: float) -> None:
    rng = np.random.default_rng(5)
    n0, n1 = 300, 400
    truth = np.r_[np.full(n0, before), np.full(n1, after)]
    est = np.convolve(np.r_[np.full(9, before), truth], np.ones(10) / 10, mode="valid") + _window_noise(
        n0 + n1, rng, 0.6
    )
    level = PayloadLevel()
    out = np.asarray([level.update(k * 100_000_000, float(e)) for k, e in enumerate(est)])
    assert len(level.changes_ns) == 1
    found_s = level.changes_ns[0] / 1e9 - n0 / 10
    assert 0.0 < found_s < 2.0
    bad = np.flatnonzero(np.abs(out[n0:] - after) > 0.5)
    follow_s = 0.0 if len(bad) == 0 else (bad[-1] + 1) / 10
    assert follow_s < 3.5
    assert abs(out[-1] - after) < 0.15


def test_level_passes_over_nan_and_refuses_bad_settings() -> None:
    level = PayloadLevel()
    assert np.isnan(level.update(0, float("nan")))
    assert level.update(100_000_000, 1.0) == pytest.approx(1.0)
    assert level.update(200_000_000, float("nan")) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="threshold"):
        PayloadLevel(threshold_kg_s=0.0)


def test_tracker_feeds_a_ridge_run_the_window_and_starts_afresh_after_a_gap() -> None:
    ms = 1_000_000
    old = PayloadEstimator(w_lin=[1.0], w_abs=[0.0], bias=0.0, window_s=0.5)  # a run from before the level
    new = old.model_copy(update={"method": "calibration"})
    old_tracker, new_tracker = PayloadTracker(old), PayloadTracker(new)
    values = np.r_[np.full(20, 1.0), np.full(20, 1.4)]  # a step too small to be a change of the load
    for k, v in enumerate(values):
        got_old = old_tracker.update(k * 100 * ms, np.array([v]))
        got_new = new_tracker.update(k * 100 * ms, np.array([v]))
    assert got_old == pytest.approx(1.4) and got_old == old_tracker.window_kg  # what its head read
    assert 1.0 < got_new < 1.3  # the level: a growing mean
    # a 2-s gap (ingest cuts a segment there): the window and the level start again
    before = new_tracker.run_mean_kg
    assert before is not None
    after_gap = new_tracker.update(len(values) * 100 * ms + 2_000 * ms, np.array([3.0]))
    assert after_gap == pytest.approx(3.0) and new_tracker.window_kg == pytest.approx(3.0)
    assert new_tracker.run_mean_kg == pytest.approx((before * 40 + 3.0) / 41)  # the run mean goes on


def test_level_ignores_a_repeated_frame() -> None:
    level = PayloadLevel(window_s=0.1)
    level.update(0, 1.0)
    level.update(100_000_000, 1.0)
    assert level.update(100_000_000, 9.0) == pytest.approx(1.0)


def test_payload_ridge_must_load_the_covariance() -> None:
    from pydantic import ValidationError

    from panos.train.config import TrainConfig

    with pytest.raises(ValidationError):
        TrainConfig(payload_ridge=0.0)


def test_calibration_fit_on_few_rows_stays_finite() -> None:
    rng = np.random.default_rng(6)
    names = [f"joint_effort/j{k}" for k in range(12)] + ["foot_pos/FR/z"]
    tags = np.repeat([0.0, 3.0], 5)
    feats = rng.normal(size=(10, 13)) + tags[:, None] * 0.3
    feats[:, -1] = 0.2  # a constant column
    est = fit_payload_estimator(names, feats, np.abs(feats), tags)
    assert est is not None and np.isfinite(est.w_lin).all() and np.isfinite(est.bias)
