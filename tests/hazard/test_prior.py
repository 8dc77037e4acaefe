"""The robot prior: falls per near miss by speed and the load's effect, fitted on teaching data with
falls, shipped per robot."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from panos.data.signals import NearMissThresholds
from panos.hazard import prior as prior_mod
from panos.hazard.model import HazardConfig, HazardInputs, fit_hazard
from panos.hazard.prior import RobotPrior, fit_fall_ratio, load_robot_prior, prior_path


def _teaching_rows(r_m: float, n: int = 400_000) -> tuple[HazardInputs, np.ndarray]:
    """Two contexts; near misses rise with speed, falls per near miss with speed and with the load."""
    rng = np.random.default_rng(3)
    k = rng.integers(0, 2, n)
    v = rng.uniform(0.3, 1.2, n)
    m = rng.choice([0.0, 2.0, 4.0], n)
    d = v * 0.1
    log_mu = np.where(k == 1, -1.0, -3.0) + 2.0 * v
    near = (rng.random(n) < -np.expm1(-np.exp(log_mu) * d)).astype(float)
    log_fall = log_mu - 5.0 + 1.5 * v + r_m * m
    falls = (rng.random(n) < -np.expm1(-np.exp(log_fall) * d)).astype(float)
    return HazardInputs(cluster=k, speed=v, payload=m, exposure_m=d, falls=falls, near_miss=near), near


@pytest.mark.parametrize("r_m", [0.0, 0.2])
def test_fit_fall_ratio_recovers_falls_per_near_miss_by_speed_and_load(r_m: float) -> None:
    data, near = _teaching_rows(r_m)
    near_only = fit_hazard(data, HazardConfig(clusters=2, labels="near-miss"))
    got_r0, sd, got_rv, got_rm = fit_fall_ratio(data, near_only)
    assert data.falls.sum() > 300
    assert got_rv == pytest.approx(1.5, abs=0.5)
    assert got_r0 == pytest.approx(-5.0, abs=0.5) and 0 < sd < 0.1
    assert got_rm == pytest.approx(r_m, abs=0.05)
    with pytest.raises(ValueError, match="no fall"):
        fit_fall_ratio(replace(data, falls=np.zeros(len(near))), near_only)


def test_the_priors_payload_slope_sets_the_load_effect_where_falls_are_withheld() -> None:
    data, _ = _teaching_rows(0.0, n=50_000)
    dips = np.zeros(len(data.speed))
    # trunk dips rise with the load in context 1 only: that is where the load acts
    rng = np.random.default_rng(5)
    dips[(data.cluster == 1) & (rng.random(len(dips)) < 0.002 * np.exp(0.5 * data.payload))] = 1.0
    data = replace(data, trunk_dip=dips)
    cfg = HazardConfig(clusters=2, labels="near-miss", shrinkage=0.0)
    from_dips = fit_hazard(data, cfg)
    from_prior = fit_hazard(data, cfg.model_copy(update={"near_miss_payload_slope": 0.1}))
    share = np.bincount(data.cluster, weights=data.exposure_m) / data.exposure_m.sum()
    slopes = np.asarray(from_prior.slope_m_k)
    assert float(share @ slopes) == pytest.approx(0.1)  # the level is the prior's
    # the shape is the dips': the context whose trunk dips under load takes the larger slope
    assert slopes[1] > slopes[0]
    assert slopes / slopes[1] == pytest.approx(np.asarray(from_dips.slope_m_k) / from_dips.slope_m_k[1])
    assert from_prior.slope_m_k != from_dips.slope_m_k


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
    assert prior.payload_slope is not None and prior.payload_slope >= 0
