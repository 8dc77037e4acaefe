"""The paper's stability metrics (``panos.metrics.stability``)."""

from __future__ import annotations

import numpy as np
import pytest

from panos.metrics import stability as metrics


def test_jerk_of_a_linear_ramp_and_uneven_sampling() -> None:
    t = np.array([0.0, 0.1, 0.15, 0.4, 1.0])
    acc = np.stack([3.0 * t, 0 * t, 4.0 * t], axis=1)  # da/dt = (3, 0, 4): |jerk| = 5
    assert metrics.imu_jerk(t, acc) == pytest.approx(5.0)
    t_mid, j = metrics.jerk_series(t, acc)
    np.testing.assert_allclose(j, 5.0)
    np.testing.assert_allclose(t_mid, (t[1:] + t[:-1]) / 2)


def test_jerk_ignores_duplicate_stamps_and_nan() -> None:
    t = np.array([0.0, 0.1, 0.1, 0.2, 0.3])
    acc = np.array([[0, 0, 0], [1, 0, 0], [5, 0, 0], [2, 0, 0], [np.nan, 0, 0]], dtype=float)
    # valid intervals: 0→0.1 (Δa 1), 0.1→0.2 (Δa from the duplicate's second sample: 3)
    assert metrics.imu_jerk(t, acc) == pytest.approx((1 + 3) / 0.2)
    assert np.isnan(metrics.imu_jerk([0.0], [[1, 2, 3]]))


def test_mean_jerk_and_improvement() -> None:
    per = metrics.five_imu_jerk({n: (np.arange(3.0), np.zeros((3, 3))) for n in metrics.IMU_NAMES})
    assert set(per) == set(metrics.IMU_NAMES) and metrics.mean_jerk(per) == 0.0
    assert metrics.mean_jerk({"FR": 2.0, "FL": float("nan"), "HR": 4.0}) == 3.0
    assert metrics.improvement(10.0, 4.0) == pytest.approx(0.6)
    assert np.isnan(metrics.improvement(0.0, 1.0))


def test_vibration_cost_of_a_bobbing_leg() -> None:
    t = np.linspace(0, 2, 401)
    q = np.zeros((len(t), 4, 3))
    q[:, :, 1] = 0.8
    q[:, :, 2] = -1.5
    assert metrics.vibration_cost_cm(q, "go2") == pytest.approx(0.0, abs=1e-9)
    q[:, 0, 2] = -1.5 + 0.1 * np.sin(2 * np.pi * t)  # one leg bends and stretches
    ext = metrics.leg_extension_m(q, "go2")
    assert metrics.vibration_cost_cm(q, "go2") == pytest.approx(100 * ext[:, 0].std() / 4)
    with pytest.raises(ValueError, match="unknown robot"):
        metrics.vibration_cost_cm(q, "cheetah")
    with pytest.raises(ValueError):
        metrics.leg_extension_m(np.zeros((3, 4)), "go2")


def test_accumulators_equal_the_batch_definitions() -> None:
    from panos.metrics.stability import JerkAccumulator, VibrationAccumulator, imu_jerk, vibration_cost_cm

    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.002, 0.01, 1000))
    acc = rng.normal(size=(1000, 3))
    jerk = JerkAccumulator()
    for lo in range(0, 1000, 137):
        jerk.add(t[lo : lo + 137], acc[lo : lo + 137])
    assert jerk.value == pytest.approx(imu_jerk(t, acc))
    q = rng.normal(0.8, 0.1, (500, 4, 3))
    vib = VibrationAccumulator("spot")
    for lo in range(0, 500, 77):
        vib.add(q[lo : lo + 77])
    assert vib.value == pytest.approx(vibration_cost_cm(q, "spot"))
    gappy = JerkAccumulator(max_dt_s=0.05)
    gappy.add(np.array([0.0, 0.01, 0.5, 0.51]), np.array([[0, 0, 0], [1, 0, 0], [5, 0, 0], [6, 0, 0]]))
    assert gappy.value == pytest.approx(100.0) and len(gappy.gaps) == 1
