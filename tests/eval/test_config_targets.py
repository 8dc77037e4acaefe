"""Config validation at the door and declarative target evaluation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError
from typer.testing import CliRunner

from panos.cli import app
from panos.eval.config import ConfigError, EvaluateConfig, load_evaluate_config
from panos.eval.records import record_from_row
from panos.eval.targets import TargetSpec, evaluate_target


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("", "empty"),
        ("null\n", "empty"),
        ("{}\n", "empty"),
        ("- a\n- b\n", "mapping"),
        ("name: x\ncourses: [mars]\n", "unknown course 'mars'"),
        ("name: x\nmethods: [vern]\n", "unknown method 'vern'"),
        ("name: x\nbogus: 1\n", "bogus"),
        ("name: [unclosed\n", "malformed YAML"),
        ("name: x\npayloads_kg: [.nan]\n", "payloads_kg"),
        ("name: x\ntargets: [{kind: time_ratio, method: panos}]\n", "needs a reference"),
        ("name: x\ntargets: [{kind: fall_rate_max, method: nope}]\n", "not run by this config"),
        ("name: x\nseed_groups: [{methods: [panso], seeds: [1]}]\n", "'panso' matches no method"),
        ("name: x\nseed_groups: [{courses: [mixd], seeds: [1]}]\n", "unknown course 'mixd'"),
        ("name: x\ncalibration_seeds: [3]\n", "disjoint"),
        ("name: x\nreference_quantile: 1.0\n", "reference_quantile"),
        (
            "name: x\ntargets: [{kind: fall_rate_max, method: panos, payloads: [2.0]}]\n",
            "not an evaluation payload",
        ),
        ("name: x\ntargets: [{kind: per_patch_command, method: panos, terrain: lava}]\n", "unknown terrain"),
    ],
)
def test_bad_configs_are_refused_naming_the_problem(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"bad\.yaml") as info:
        load_evaluate_config(path)
    assert needle in str(info.value)


def test_cli_refuses_bad_config_and_file_out_before_any_work(tmp_path: Path) -> None:
    runner = CliRunner()
    bad = tmp_path / "bad.yaml"
    bad.write_text("null\n")
    res = runner.invoke(app, ["evaluate", "--config", str(bad), "--out", str(tmp_path / "r")])
    assert res.exit_code == 1 and "empty" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "r").exists()
    out_file = tmp_path / "report.txt"
    out_file.write_text("x")
    res = runner.invoke(app, ["evaluate", "--demo", "--out", str(out_file)])
    assert res.exit_code == 1 and "is a file" in res.output
    # A stage that fails (here: an operator this simulator lacks, or a bad option) is one error line.
    cfg = tmp_path / "op.yaml"
    cfg.write_text(
        "name: op\ncourses: [test]\nseeds: [0]\nmethods: [panos]\nsweep_speeds_mps: [1.0]\n"
        "collect: {courses: [test], payloads_kg: [0.0], bags_per_payload: 1, duration_s: 1.0,"
        " operator: per-patch, operator_options: {no_such_option: 1}}\n"
    )
    res = runner.invoke(app, ["evaluate", "--config", str(cfg), "--out", str(tmp_path / "op"), "--jobs", "1"])
    assert res.exit_code == 1 and "collect" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["evaluate", "--demo", "--out", str(tmp_path / "p"), "--plan"])
    assert res.exit_code == 0 and "estimated wall time" in res.output and not (tmp_path / "p").exists()


def _run(method: str, payload: float, seed: int, fell: bool, t: float, **extra: Any) -> Any:
    return record_from_row(
        {
            "method": method,
            "course": "c",
            "payload_kg": payload,
            "seed": seed,
            "fell": fell,
            "completion_time_s": None if fell else t,
            **extra,
        }
    )


def test_targets_evaluate_with_intervals_and_missing_keys() -> None:
    runs = {
        "a": [
            _run("a", p, s, s == 0 and p == 3.0, 10.0 + 0.1 * s, payload_estimate_kg=p + 0.2)
            for p in (0.0, 3.0)
            for s in range(20)
        ],
        "b": [_run("b", p, s, s < 6 and p == 3.0, 12.0 + 0.1 * s) for p in (0.0, 3.0) for s in range(20)],
    }
    seen = [0.0]

    def check(**kw: Any) -> Any:
        return evaluate_target(TargetSpec.model_validate(kw), runs, [0.0, 3.0], seen, 500, 0)

    ratio = check(kind="time_ratio", method="a", reference="b", threshold=0.9)
    assert [r.passed for r in ratio] == [True, True] and "[" in ratio[0].measured
    assert check(kind="paired_time_faster", method="a", reference="b", pooled=True)[0].passed is True
    worse = check(kind="fall_not_worse", method="b", reference="a", pooled=True)
    assert worse[0].passed is False and "p = 0.031" in worse[0].measured  # 5 vs 0 discordant: 1/32
    assert check(kind="fall_not_worse", method="a", reference="b", pooled=True)[0].passed is True
    # A rate check passes only when its whole Wilson interval keeps the threshold: 0/20 and 1/20
    # (intervals 0–16 % and 0.9–24 %) cannot show 6 %, they are underpowered, never PASS ...
    floor = check(kind="fall_rate_max", method="a", threshold=0.06)
    assert [r.verdict.startswith("n/a (underpowered") for r in floor] == [True, True]
    assert "1/20 = 5.00%" in floor[1].measured and floor[0].passed is None
    # ... they do show 25 %; 6/20 (interval 14.5–52 %) shows that 10 % is broken
    assert [r.passed for r in check(kind="fall_rate_max", method="a", threshold=0.25)] == [True, True]
    assert check(kind="fall_rate_max", method="b", threshold=0.1)[1].passed is False
    # the demo's "safe floor": 0/5 runs (interval 0–43 %) against 0.5 % is not a PASS
    demo = {"c": [_run("c", 0.0, s, False, 10.0) for s in range(5)]}
    spec = TargetSpec(kind="fall_rate_max", method="c", threshold=0.005)
    (hollow,) = evaluate_target(spec, demo, [0.0], [0.0])
    assert hollow.passed is None and hollow.verdict.startswith("n/a (underpowered")
    assert "0/5 = 0.00% [0.00, 43.45]" in hollow.measured
    assert check(kind="fall_rate_max", method="a", threshold=0.06, bound="upper")[1].passed is False
    mae = check(kind="payload_mae", method="a", payloads="unseen", threshold=0.25)
    assert len(mae) == 1 and mae[0].passed is True and mae[0].scope == "3 kg (unseen)"
    missing = check(kind="per_patch_command", method="a", terrain="pebble", threshold=0.6)
    assert missing[0].verdict == "n/a (missing key: per_patch mean_command_mps)"
    assert check(kind="time_ratio", method="a", reference="zzz", threshold=1)[0].note == "not run: zzz"
    assert check(kind="fall_rate_max", method="a", min_pairs=50)[0].note.startswith("underpowered")
    # A check against a reference flagged not within budget at a payload in scope is n/a there.
    flagged = evaluate_target(
        TargetSpec(kind="time_ratio", method="a", reference="b", threshold=0.9),
        runs,
        [0.0, 3.0],
        seen,
        500,
        0,
        over_budget={"b": {3.0}},
    )
    assert flagged[0].passed is True
    assert flagged[1].passed is None and flagged[1].verdict == "n/a (reference not within budget: b at 3 kg)"


def test_interval_checks_read_underpowered_when_they_straddle() -> None:
    # payload MAE 0.2 ± spread against 0.21: the bootstrap interval straddles it
    runs = {
        "a": [
            _run("a", 0.0, s, False, 10.0, payload_estimate_kg=0.2 + (0.1 if s % 2 else -0.1))
            for s in range(6)
        ]
    }
    spec = TargetSpec(kind="payload_mae", method="a", threshold=0.2)
    (res,) = evaluate_target(spec, runs, [0.0], [0.0], 500, 0)
    assert res.passed is None and "straddles" in res.note
    (clear,) = evaluate_target(spec.model_copy(update={"threshold": 0.35}), runs, [0.0], [0.0], 500, 0)
    assert clear.passed is True


def test_fall_calibrated_compares_predicted_with_measured_falls() -> None:
    runs = {
        "a": [_run("a", 0.0, s, s < 2, 10.0, predicted_fall_prob=0.08) for s in range(20)],
        "b": [_run("b", 0.0, s, s < 2, 10.0, predicted_fall_prob=0.6) for s in range(20)],
        "c": [_run("c", 0.0, s, False, 10.0) for s in range(20)],
    }
    spec = TargetSpec(kind="fall_calibrated", method="a")
    (ok,) = evaluate_target(spec, runs, [0.0], [0.0])
    assert ok.passed is True and "predicted 8.00%" in ok.measured and "2/20" in ok.measured
    (over,) = evaluate_target(spec.model_copy(update={"method": "b"}), runs, [0.0], [0.0])
    assert over.passed is False  # 60 % predicted, 2/20 measured (interval 2.8–30 %)
    (none,) = evaluate_target(spec.model_copy(update={"method": "c"}), runs, [0.0], [0.0])
    assert none.verdict == "n/a (missing key: predicted_fall_prob)"


def test_gap_closed() -> None:
    runs = {
        "m": [_run("m", 0.0, s, False, 11.0) for s in range(10)],
        "aware": [_run("aware", 0.0, s, False, 10.0) for s in range(10)],
        "blind": [_run("blind", 0.0, s, False, 13.0) for s in range(10)],
    }
    spec = TargetSpec(kind="gap_closed", method="m", reference="aware", baseline="blind", threshold=0.6)
    (res,) = evaluate_target(spec, runs, [0.0], [0.0])
    assert res.passed is True and res.measured.startswith("67%")
    spec = TargetSpec(kind="gap_closed", method="m", reference="aware", baseline="blind", threshold=0.7)
    assert evaluate_target(spec, runs, [0.0], [0.0])[0].passed is False


def test_config_seed_shorthand_and_defaults() -> None:
    cfg = EvaluateConfig.model_validate({"name": "x", "courses": ["test"], "seeds": {"first": 3, "count": 2}})
    assert cfg.seeds == [3, 4] and cfg.fall_budget == 0.02
    # the earlier name is still read, and the budget is set once
    old = EvaluateConfig.model_validate({"courses": ["test"], "fall_budget_per_course": 0.05})
    assert old.fall_budget == 0.05
    with pytest.raises(ValidationError, match="set the budget once"):
        EvaluateConfig.model_validate(
            {"courses": ["test"], "fall_budget": 0.05, "train": {"extra": {"hazard": {"fall_budget": 0.1}}}}
        )
    assert cfg.reference_quantile is None  # the Jeffreys posterior mean (docs/evaluation.md)
    assert load_evaluate_config().reference_quantile is None
    assert cfg.collect.operator == "random" and cfg.collect.operator_options == {}


def _patches(pebble: float, concrete: float) -> list[dict[str, Any]]:
    return [
        {"name": "concrete", "terrain": "concrete", "mean_command_mps": concrete},
        {"name": "pebble", "terrain": "pebble", "mean_command_mps": pebble},
    ]


def test_command_drop_and_ratio_follow_the_load_and_the_reference() -> None:
    rng = np.random.default_rng(0)
    runs = {
        "a": [
            _run(
                "a", p, s, False, 10.0, per_patch=_patches(0.5 - 0.03 * p + 0.01 * rng.standard_normal(), 0.9)
            )
            for p in (0.0, 4.5)
            for s in range(8)
        ],
        "blind": [
            _run("blind", p, s, False, 10.0, per_patch=_patches(0.45, 0.9))
            for p in (0.0, 4.5)
            for s in range(8)
        ],
        "ref": [
            _run("ref", p, s, False, 10.0, per_patch=_patches(0.4, 1.0)) for p in (0.0, 4.5) for s in range(8)
        ],
    }
    drop = TargetSpec(
        kind="command_drop", method="a", terrain="pebble", payloads=[0.0, 4.5], pooled=True, threshold=0.1
    )
    (aware,) = evaluate_target(drop, runs, [0.0, 4.5], [0.0])
    assert aware.passed is True and aware.measured.startswith("+0.14") and "8 paired seeds" in aware.measured
    (blind,) = evaluate_target(drop.model_copy(update={"method": "blind"}), runs, [0.0, 4.5], [0.0])
    assert blind.passed is False  # its command does not move with the load
    ratio = TargetSpec(kind="command_ratio", method="a", reference="ref", terrain="concrete", threshold=0.9)
    assert [r.passed for r in evaluate_target(ratio, runs, [0.0, 4.5], [0.0])] == [True, True]
    strict = ratio.model_copy(update={"threshold": 0.95})
    assert [r.passed for r in evaluate_target(strict, runs, [0.0, 4.5], [0.0])] == [False, False]
    with pytest.raises(ValueError, match="two payloads"):
        TargetSpec(kind="command_drop", method="a", terrain="pebble", payloads=[0.0], pooled=True)
    with pytest.raises(ValueError, match="needs a reference"):
        TargetSpec(kind="command_ratio", method="a", terrain="pebble")
