"""The robot prior: falls per near miss by speed, fitted on teaching data with falls, shipped per robot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from panos.data.signals import NearMissThresholds
from panos.hazard import prior as prior_mod
from panos.hazard.model import HazardConfig, HazardInputs, fit_hazard
from panos.hazard.prior import RobotPrior, fit_fall_ratio, load_robot_prior, prior_path


def test_fit_fall_ratio_recovers_falls_per_near_miss_by_speed() -> None:
    rng = np.random.default_rng(3)
    n = 400_000
    k = rng.integers(0, 2, n)
    v = rng.uniform(0.3, 1.2, n)
    m = rng.choice([0.0, 2.0, 4.0], n)
    d = v * 0.1
    log_mu = np.where(k == 1, -1.0, -3.0) + 2.0 * v
    near = (rng.random(n) < -np.expm1(-np.exp(log_mu) * d)).astype(float)
    r0, rv = -5.0, 1.5
    falls = (rng.random(n) < -np.expm1(-np.exp(log_mu + r0 + rv * v) * d)).astype(float)
    data = HazardInputs(cluster=k, speed=v, payload=m, exposure_m=d, falls=falls, near_miss=near)
    near_only = fit_hazard(data, HazardConfig(clusters=2, labels="near-miss"))
    got_r0, sd, got_rv = fit_fall_ratio(data, near_only)
    assert falls.sum() > 300
    assert got_rv == pytest.approx(rv, abs=0.5)
    assert got_r0 == pytest.approx(r0, abs=0.5) and 0 < sd < 0.1
    with pytest.raises(ValueError, match="no fall"):
        fit_fall_ratio(HazardInputs(k, v, m, d, np.zeros(n), near), near_only)


def test_a_prior_is_found_by_preset_and_robot(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(prior_mod, "PRIOR_DIR", tmp_path)
    assert load_robot_prior("sim", "go2") is None
    prior = RobotPrior(
        preset="sim",
        robot="go2",
        thresholds=NearMissThresholds(slip=0.3, tracking=0.2, effort=1.0, trunk=0.22),
        log_falls_per_near_miss=-6.0,
        log_falls_per_near_miss_sd=0.3,
        speed_slope=1.0,
    )
    prior_path("sim", "go2").write_text(prior.model_dump_json())
    assert load_robot_prior("sim", "go2") == prior
    assert load_robot_prior("sim", "spot") is None
    assert "python -m panos.train.prior_fit" in prior.command


def test_the_shipped_prior_loads() -> None:
    prior = load_robot_prior("sim", "go2")
    assert prior is not None and prior.fitted_on["falls"] >= 1
    assert np.isfinite(prior.thresholds.trunk) and prior.speed_slope >= 0
    assert prior.payload_speed_scaled  # fitted beside the load term of today's hazards
    assert prior.rate_speed_shape == "piecewise"  # and beside the near-miss shape of today's
