"""A training run's payload estimator, hazard report and shared safe-speed targets."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from panos.errors import UsageError
from panos.train.cli import build_config
from panos.train.config import TrainConfig
from panos.train.loop import train

ConfigFn = Callable[..., TrainConfig]


def test_report_has_payload_mae_and_hazard_calibration(
    small_dataset: Path, tmp_path: Path, make_config: ConfigFn
) -> None:
    result = train(
        make_config(epochs=1, hazard={"clusters": 4}), [small_dataset], tmp_path / "run", progress=False
    )
    report = result.report
    assert set(report["payload_mae_kg"]) == {"0", "4"}  # type: ignore[arg-type]
    assert all(0 <= v < 1.5 for v in report["payload_mae_kg"].values())  # type: ignore[union-attr]
    hazard = report["hazard"]
    assert isinstance(hazard, dict) and hazard["labels"] == "falls+near-miss"
    assert set(hazard["modes"]) == {"falls+near-miss", "near-miss"}
    for r in hazard["modes"].values():
        assert 0.0 <= r["brier"] <= 1.0 and 0.0 <= r["auc"] <= 1.0
        assert sum(t["n"] for t in r["reliability"]) == r["held_out_sequences"]
    assert "mean_target_change_mps" in hazard["falls_withheld_cost"]
    assert (tmp_path / "run" / "hazard_reliability.png").stat().st_size > 0
    saved = json.loads((tmp_path / "run" / "hazard.json").read_text())
    assert set(saved["models"]) == {"falls+near-miss", "near-miss"}
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["data"]["payload_estimator"]["window_s"] == 1.0


def test_every_variant_gets_the_same_targets(
    small_dataset: Path, tmp_path: Path, make_config: ConfigFn
) -> None:
    targets = {}
    for variant in ("panos", "extero-only", "pca-vision"):
        cfg = make_config(epochs=1, variant={"variant": variant}, hazard={"clusters": 4})
        result = train(cfg, [small_dataset], tmp_path / variant, progress=False)
        targets[variant] = result.report["val_target_mean"]
    assert len(set(targets.values())) == 1


def test_near_miss_labels_flag() -> None:
    cfg = build_config(None, None, None, None, None, None, None, "near-miss")
    assert cfg.hazard.labels == "near-miss"
    assert build_config(None, None, None, None, None, None, None, "falls").hazard.labels == "falls+near-miss"
    assert build_config(None, None, None, None, None, None, None).hazard.labels == "falls+near-miss"
    with pytest.raises(UsageError, match="--hazard-labels"):
        build_config(None, None, None, None, None, None, None, "none")


def test_near_miss_training_reports_its_mode(
    small_dataset: Path, tmp_path: Path, make_config: ConfigFn
) -> None:
    cfg = make_config(epochs=1, hazard={"clusters": 4, "labels": "near-miss"})
    report = train(cfg, [small_dataset], tmp_path / "run", progress=False).report
    assert report["hazard"]["labels"] == "near-miss"  # type: ignore[index]
    assert np.isfinite(report["val_target_mean"])  # type: ignore[arg-type]


def test_fall_cost_flag() -> None:
    cfg = build_config(None, None, None, None, None, None, None, "near-miss", 900.0)
    assert cfg.hazard.fall_cost_s == 900.0 and cfg.hazard.labels == "near-miss"
    assert build_config(None, None, None, None, None, None, None).hazard.fall_cost_s is None
    with pytest.raises(UsageError, match="--fall-cost-s"):
        build_config(None, None, None, None, None, None, None, None, -1.0)


def test_default_price_is_derived_from_the_budget_and_reported(
    small_dataset: Path, tmp_path: Path, make_config: ConfigFn
) -> None:
    # The synthetic bags fall often: on a 30 m course no price keeps any budget; on a 0.3 m one
    # the budget binds, so the derived price is the one that meets it.
    def run(budget: float, name: str, by_payload: bool = False) -> dict:
        hazard = {
            "clusters": 4,
            "fall_budget": budget,
            "course_length_m": 0.3,
            "price_by_payload": by_payload,
        }
        report = train(make_config(epochs=1, hazard=hazard), [small_dataset], tmp_path / name, progress=False)
        return report.report["hazard"]  # type: ignore[return-value]

    # the budget at each training payload (the default): one price per payload, each within it
    each = run(0.15, "each", by_payload=True)
    table = each["modes"][each["labels"]]["fall_cost_by_payload"]
    light, heavy = sorted(table, key=lambda t: t["payload_kg"])
    assert len(table) == 2 and heavy["status"] == "met" and light["status"] in ("met", "not-binding")
    assert 0.9 * 0.15 <= heavy["predicted_course_fall_prob"] <= 0.15
    assert light["predicted_course_fall_prob"] <= 0.15
    assert heavy["fall_cost_s"] > light["fall_cost_s"]  # the heavier load's fall is dearer here
    assert "at each training payload" in each["fall_cost_note"]
    # one price for the mix of payloads
    loose, tight = run(0.15, "loose"), run(0.08, "tight")
    assert loose["fall_cost_source"] == tight["fall_cost_source"] == "derived from fall_budget"
    assert loose["ucb_z"] == 0.0  # the posterior mean by default
    mode = loose["labels"]
    for report, budget in ((loose, 0.15), (tight, 0.08)):
        r = report["modes"][mode]
        assert r["fall_cost_s"] == report["fall_cost_s"] and r["fall_cost_status"] == "met"
        # the model's own course fall probability on the training mix meets the budget, within 2 %
        assert 0.98 * budget <= r["predicted_course_fall_prob"] <= budget
    # a tighter budget is a dearer fall and a slower target
    assert tight["fall_cost_s"] > loose["fall_cost_s"]
    assert tight["modes"][mode]["val_target_mean_mps"] < loose["modes"][mode]["val_target_mean_mps"]


@pytest.mark.parametrize("ground_speed", [False, True])
def test_a_trained_run_gives_its_hazard_curve_at_run_time(
    small_dataset: Path, tmp_path: Path, make_config: ConfigFn, ground_speed: bool
) -> None:
    from panos.hazard.online import RunHazard

    run = tmp_path / "run"
    # a budget that binds on this data (see above), so the targets differ by context
    cfg = make_config(
        epochs=1,
        hazard={
            "clusters": 4,
            "fall_budget": 0.15,
            "course_length_m": 0.3,
            "price_ground_speed": ground_speed,
        },
    )
    hazard = train(cfg, [small_dataset], run, progress=False).report["hazard"]
    assert isinstance(hazard, dict) and hazard["modes"][hazard["labels"]]["fall_cost_status"] == "met"
    # priced at the ground speed, the run's hazard carries the pace the robot side prices with
    assert (hazard["pace"] is not None) == ground_speed
    loaded = RunHazard.from_run(run)
    assert loaded is not None and (loaded.model.pace is not None) == ground_speed
    assert (
        loaded is not None and loaded.mode == hazard["labels"] and loaded.fall_cost_s == hazard["fall_cost_s"]
    )
    # the decision rule on the live curve at the training price is the training target
    table = hazard["modes"][hazard["labels"]]["safe_speed_by_cluster_and_payload"]
    for k, by_payload in table.items():
        for p, speed in by_payload.items():
            assert loaded.best_speed(int(k), float(p)) == pytest.approx(speed)
    assert len({s for by_payload in table.values() for s in by_payload.values()}) > 1
    # and a dearer fall at deployment is never faster
    assert all(
        loaded.best_speed(k, 4.0, 10 * (loaded.price(4.0) or 0.0)) <= loaded.best_speed(k, 4.0)
        for k in range(4)
    )


def test_the_price_is_on_the_spec_and_an_infeasible_budget_is_said(
    small_dataset: Path, tmp_path: Path, make_config: ConfigFn, capsys: pytest.CaptureFixture[str]
) -> None:
    from panos.hazard.online import run_fall_cost
    from panos.hazard.rule import FALL_COST_RANGE_S
    from panos.model.predictor import load_spec

    # The synthetic bags fall often: on a 30 m course even the slowest speeds break a 2 % budget.
    run = tmp_path / "run"
    result = train(make_config(epochs=1, hazard={"clusters": 4}), [small_dataset], run, progress=False)
    hazard = result.report["hazard"]
    assert isinstance(hazard, dict) and hazard["fall_cost_status"] == "infeasible"
    err = capsys.readouterr().err
    assert err.count("is infeasible") == 1 and "would be met" in err
    needed = hazard["fall_budget_needed"]
    assert (
        needed > hazard["fall_budget"] and f"{needed:.2%}" in err and "infeasible" in hazard["fall_cost_note"]
    )
    # the edge of the price range does not decide: the budget is spent above the slowest speeds' floor
    assert hazard["fall_cost_s"] < FALL_COST_RANGE_S[1] / 10
    mode = hazard["modes"][hazard["labels"]]
    assert mode["fall_budget_needed"] == needed
    infeasible = [t for t in mode["fall_cost_by_payload"] if t["status"] == "infeasible"]
    assert infeasible and max(t["fall_budget_needed"] for t in infeasible) == needed
    assert all(t["fall_budget_needed"] <= t["predicted_course_fall_prob"] + 1e-12 for t in infeasible)
    # the price in force is on the model's spec, saved in config.json, and what the run time reads
    spec, _ = load_spec(run)
    assert spec.fall_cost_s == pytest.approx(hazard["fall_cost_s"])
    assert json.loads((run / "config.json").read_text())["fall_cost_s"] == pytest.approx(
        hazard["fall_cost_s"]
    )
    assert run_fall_cost(run) == pytest.approx(hazard["fall_cost_s"])


def test_a_feasible_budget_says_nothing_and_the_paper_loss_has_no_price(
    small_dataset: Path, tmp_path: Path, make_config: ConfigFn, capsys: pytest.CaptureFixture[str]
) -> None:
    from panos.model.predictor import load_spec

    hazard = {"clusters": 4, "fall_budget": 0.15, "course_length_m": 0.3}
    train(make_config(epochs=1, hazard=hazard), [small_dataset], tmp_path / "met", progress=False)
    assert "infeasible" not in capsys.readouterr().err
    paper = make_config(epochs=1, hazard={"clusters": 4}, loss={"loss": "paper"})
    train(paper, [small_dataset], tmp_path / "paper", progress=False)
    assert "infeasible" not in capsys.readouterr().err  # its head does not regress the rule's targets
    assert load_spec(tmp_path / "paper")[0].fall_cost_s is None


def test_training_without_falls_takes_the_robot_prior(
    small_dataset: Path, tmp_path: Path, make_config: ConfigFn, monkeypatch: pytest.MonkeyPatch
) -> None:
    import panos.hazard.fit as fit_mod
    from panos.data.signals import NearMissThresholds
    from panos.hazard.prior import RobotPrior

    prior = RobotPrior(
        preset="synthetic",
        robot="go2",
        thresholds=NearMissThresholds(slip=0.05, tracking=0.1, effort=10.0),
        log_falls_per_near_miss=-7.0,
        log_falls_per_near_miss_sd=0.25,
        speed_slope=0.8,
    )
    monkeypatch.setattr(
        fit_mod, "load_robot_prior", lambda preset, robot: prior if preset == "synthetic" else None
    )
    cfg = make_config(epochs=1, hazard={"clusters": 4, "labels": "near-miss"})
    report = train(cfg, [small_dataset], tmp_path / "run", progress=False).report["hazard"]  # type: ignore[index]
    assert "robot prior" in report["falls_per_near_miss_from"]
    params = report["modes"]["near-miss"]["params"]
    assert params["log_falls_per_near_miss"] == pytest.approx(-7.0)
    assert params["slope_v"] == pytest.approx(0.8)

    def load_form(run: str) -> bool:
        hazard = json.loads((tmp_path / run / "hazard.json").read_text())
        return bool(hazard["models"]["near-miss"]["payload_speed_scaled"])

    # a prior fitted beside the load term constant in speed keeps the hazard in that form
    assert not prior.payload_speed_scaled and not load_form("run")
    off = make_config(epochs=1, hazard={"clusters": 4, "labels": "near-miss", "robot_prior": "off"})
    report = train(off, [small_dataset], tmp_path / "off", progress=False).report["hazard"]  # type: ignore[index]
    assert "robot prior off" in report["falls_per_near_miss_from"]
    assert report["modes"]["near-miss"]["params"]["log_falls_per_near_miss"] == pytest.approx(-4.0)
    assert load_form("off")  # today's form: the load matters more the faster
