"""Caution and smoothing of the regulator (the guard's invariants are in test_safety.py)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from panos.runtime.regulator import LOWER_QUANTILE_Z, Regulator, RegulatorConfig


def _run(reg: Regulator, speeds: np.ndarray, conf: float | np.ndarray) -> np.ndarray:
    confs = np.broadcast_to(np.asarray(conf, dtype=float), speeds.shape)
    return np.array(
        [
            reg.step(0.02 * k, float(v), float(c), 0.0, 0.0)
            for k, (v, c) in enumerate(zip(speeds, confs, strict=True))
        ]
    )


def test_zero_caution_tracks_the_prediction() -> None:
    reg = Regulator(RegulatorConfig(caution=0.0))
    out = _run(reg, np.full(500, 0.9), 0.3)
    assert out[-1] == pytest.approx(0.9, abs=1e-6)


def test_full_caution_discounts_by_confidence() -> None:
    """A steady prediction with κ = 0.5 at c = 1: half the speed (σ = 0 for a constant input)."""
    reg = Regulator(RegulatorConfig(caution=1.0))
    out = _run(reg, np.full(600, 1.0), 0.5)
    assert out[-1] == pytest.approx(0.5, abs=1e-3)


def test_caution_lowers_speed_monotonically_on_noisy_predictions() -> None:
    rng = np.random.default_rng(0)
    speeds = 0.9 + 0.15 * rng.standard_normal(1500)
    conf = np.clip(0.8 + 0.05 * rng.standard_normal(1500), 0, 1)
    means = []
    for c in (0.0, 0.25, 0.5, 1.0):
        out = _run(Regulator(RegulatorConfig(caution=c)), speeds, conf)
        means.append(out[500:].mean())
    assert all(a > b for a, b in itertools.pairwise(means))
    # Full caution ≈ m·κ − z·σ: well below the point estimate.
    assert means[-1] == pytest.approx(0.9 * 0.8 - LOWER_QUANTILE_Z * 0.15, abs=0.08)


def test_smoothing_damps_a_single_bad_frame() -> None:
    """One frame predicting 0.3 amid 1.0s moves the command far less than 0.7 m/s."""
    speeds = np.full(300, 1.0)
    speeds[200] = 0.3
    out = _run(Regulator(RegulatorConfig(caution=0.0)), speeds, 1.0)
    assert out[199] == pytest.approx(1.0, abs=1e-6)
    assert out[200] > 0.95


def test_caution_softens_acceleration() -> None:
    fast = _run(Regulator(RegulatorConfig(caution=0.0)), np.full(100, 1.2), 1.0)
    gentle = _run(Regulator(RegulatorConfig(caution=1.0)), np.full(100, 1.2), 1.0)
    assert np.diff(gentle).max() < np.diff(fast).max()


def test_nonfinite_prediction_falls_back_and_does_not_poison_filters() -> None:
    reg = Regulator(RegulatorConfig(caution=0.0))
    _run(reg, np.full(300, 0.8), 1.0)
    sent = reg.step(6.0, math.nan, 1.0, 0.0, 0.0)
    assert sent <= reg.config.limits.fallback_mps
    assert reg.guard.log[-1].reason == "nonfinite"
    # Filters untouched: the next good prediction continues from 0.8, ramping up from the fallback.
    assert reg.request(0.8, 1.0) == pytest.approx(0.8)


def test_no_prediction_yet_is_fallback() -> None:
    reg = Regulator()
    assert reg.step(0.0, None, None, 0.0, 0.0) <= reg.config.limits.fallback_mps
    assert reg.guard.log[-1].reason == "no_prediction"


def test_config_rejects_out_of_range_caution() -> None:
    with pytest.raises(ValueError):
        RegulatorConfig(caution=1.5)
    with pytest.raises(ValueError):
        RegulatorConfig(caution=-0.1)


def test_summary_carries_settings() -> None:
    reg = Regulator(RegulatorConfig(caution=0.5))
    reg.step(0.0, 0.5, 1.0, 0.0, 0.0)
    s = reg.summary()
    assert s["regulator"]["caution"] == 0.5
    assert s["steps"] == 1


def test_slows_at_once_and_speeds_up_slowly() -> None:
    """Look-ahead: a drop in the prediction (rough ground seen ahead) is followed as fast as the
    smoothing allows; a rise is approached with the slower ``increase_tau_s``."""
    speeds = np.concatenate([np.full(300, 1.0), np.full(100, 0.5), np.full(300, 1.0)])
    limits = {"max_accel_mps2": 10.0, "max_decel_mps2": 10.0}
    base = RegulatorConfig(caution=0.0).limits.model_copy(update=limits)
    asym = _run(Regulator(RegulatorConfig(caution=0.0, limits=base)), speeds, 1.0)
    sym = _run(Regulator(RegulatorConfig(caution=0.0, increase_tau_s=0.0, limits=base)), speeds, 1.0)
    np.testing.assert_allclose(asym[:400], sym[:400], atol=1e-9)  # decreases: identical, immediate
    assert asym[399] == pytest.approx(0.5, abs=0.01)
    # 0.5 s after the prediction rises, the symmetric filter is nearly back, the regulator is not
    assert sym[425] > 0.9 and asym[425] < 0.8
    assert asym[-1] == pytest.approx(1.0, abs=0.01)  # but it gets there
