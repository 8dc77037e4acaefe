"""``panos metrics trial`` on generated trial bags whose jerk and vibration are known in closed form."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from data.bagfactory import TRIAL_IMUS, TrialTruth, write_trial_bag
from panos.cli import app
from panos.data.presets import get_preset
from panos.metrics.compare import compare_file
from panos.metrics.trial import TrialError, measure_trial, parse_imu_specs

runner = CliRunner()


@pytest.fixture(scope="module")
def trials(tmp_path_factory: pytest.TempPathFactory) -> dict[str, TrialTruth]:
    root = tmp_path_factory.mktemp("trials")
    return {
        "ros1": write_trial_bag(root / "a.bag", "spot_ros1", fmt="ros1"),
        "mcap": write_trial_bag(root / "b", "sim", fmt="mcap", leg_amplitudes_m=(0.03, 0.01, 0.02, 0.02)),
        "spot2": write_trial_bag(
            root / "c", "spot_ros2", fmt="mcap", imus={"FR": (4.0, 6.0), "HC": (1.0, 20.0)}, seed=3
        ),
    }


def _imu_args(truth: TrialTruth) -> list[str]:
    return [a for name, topic in truth.imu_topics.items() for a in ("--imu", f"{name}={topic}")]


@pytest.mark.parametrize(("case", "preset"), [("ros1", "spot_ros1"), ("mcap", "sim"), ("spot2", "spot_ros2")])
def test_jerk_and_vibration_match_the_closed_form(
    trials: dict[str, TrialTruth], case: str, preset: str
) -> None:
    truth = trials[case]
    result = measure_trial(truth.path, get_preset(preset), truth.imu_topics, "PANOS", 0.0)
    assert set(result.jerk) == set(truth.jerk)
    for name, value in truth.jerk.items():
        assert result.jerk[name] == pytest.approx(value, rel=0.01), name
    assert result.vibration_cost_cm == pytest.approx(truth.vibration_cost_cm, rel=0.03)
    assert result.duration_s == pytest.approx(truth.duration_s, rel=0.01)
    assert result.mean_speed_m_s == pytest.approx(truth.speed_m_s, rel=0.01)
    assert result.distance_m == pytest.approx(truth.speed_m_s * truth.duration_s, rel=0.01)
    assert not result.warnings


def test_cli_json_keys_and_csv_read_back_by_compare(trials: dict[str, TrialTruth], tmp_path: Path) -> None:
    table = tmp_path / "table.csv"
    truth = trials["ros1"]
    args = ["metrics", "trial", str(truth.path), "--preset", "spot_ros1", *_imu_args(truth)]
    first = runner.invoke(
        app, [*args, "--method", "PANOS", "--payload-kg", "0", "--out", str(table), "--json"]
    )
    assert first.exit_code == 0, first.output
    rows = json.loads(first.output)
    assert len(rows) == 1
    for key in ("bag", "method", "payload_kg", "jerk", "jerk_mean", "vibration_cost_cm", "duration_s"):
        assert key in rows[0]
    assert rows[0]["jerk"]["HL"] == pytest.approx(truth.jerk["HL"], rel=0.01)
    # a baseline with twice the jerk: write a louder bag, two trials of it
    loud = write_trial_bag(
        tmp_path / "loud.bag",
        "spot_ros1",
        fmt="ros1",
        imus={k: (2 * a, w) for k, (a, w) in TRIAL_IMUS.items()},
    )
    loud2 = write_trial_bag(
        tmp_path / "loud2.bag",
        "spot_ros1",
        fmt="ros1",
        imus={k: (2 * a, w) for k, (a, w) in TRIAL_IMUS.items()},
        seed=5,
    )
    second = runner.invoke(
        app,
        [
            "metrics",
            "trial",
            str(loud.path),
            str(loud2.path),
            "--preset",
            "spot_ros1",
            *_imu_args(loud),
            "--method",
            "inbuilt",
            "--payload-kg",
            "0",
            "--out",
            str(table),
        ],
    )
    assert second.exit_code == 0, second.output
    with table.open() as fh:
        assert len(list(csv.DictReader(fh))) == 3
    result = compare_file(table, "PANOS")
    assert len(result) == 1 and result[0]["baseline"] == "inbuilt"
    assert result[0]["jerk_improvement"] == pytest.approx(0.5, abs=0.005)
    assert result[0]["baseline_trials"] == 2 and result[0]["method_trials"] == 1
    shown = runner.invoke(app, ["metrics", "compare", str(table), "--method", "PANOS"])
    assert shown.exit_code == 0 and "50.0%" in shown.output and "1 / 2" in shown.output
    # the same bag appended again is a duplicate trial: compare refuses it, naming both lines
    again = runner.invoke(app, [*args, "--method", "PANOS", "--payload-kg", "0", "--out", str(table)])
    assert again.exit_code == 0
    refused = runner.invoke(app, ["metrics", "compare", str(table), "--method", "PANOS"])
    assert refused.exit_code == 1 and "duplicate" in refused.output and "line 2" in refused.output


def test_gap_is_left_out_and_warned_with_bag_and_topic(tmp_path: Path) -> None:
    truth = write_trial_bag(tmp_path / "gap.bag", "spot_ros1", fmt="ros1", imu_gap_s=("FL", 1.0, 1.6))
    result = measure_trial(truth.path, get_preset("spot_ros1"), truth.imu_topics, "m", 0.0)
    assert result.jerk["FL"] == pytest.approx(truth.jerk["FL"], rel=0.01)  # the gap is not a derivative
    assert any("gap.bag" in w and "/spot/imu/fl" in w and "gap" in w for w in result.warnings)


def test_missing_or_mistyped_imu_topic_names_bag_and_topic(trials: dict[str, TrialTruth]) -> None:
    truth = trials["ros1"]
    with pytest.raises(TrialError, match=r"a\.bag.*/spot/imu/nope.*/spot/imu/fr"):
        measure_trial(truth.path, get_preset("spot_ros1"), {"FR": "/spot/imu/nope"}, "m", 0.0)
    with pytest.raises(TrialError, match="JointState, not sensor_msgs/msg/Imu"):
        measure_trial(truth.path, get_preset("spot_ros1"), {"FR": "/spot/joint_states"}, "m", 0.0)
    result = runner.invoke(
        app,
        [
            "metrics",
            "trial",
            str(truth.path),
            "--preset",
            "spot_ros1",
            "--imu",
            "FR=/x",
            "--method",
            "m",
            "--payload-kg",
            "0",
        ],
    )
    assert result.exit_code == 1 and "/x" in result.output and "Traceback" not in result.output


@pytest.mark.parametrize("payload", ["nan", "inf", "-5"])
def test_bad_payload_is_refused(trials: dict[str, TrialTruth], payload: str) -> None:
    truth = trials["ros1"]
    result = runner.invoke(
        app,
        [
            "metrics",
            "trial",
            str(truth.path),
            "--preset",
            "spot_ros1",
            *_imu_args(truth),
            "--method",
            "m",
            "--payload-kg",
            payload,
        ],
    )
    assert result.exit_code == 1 and "--payload-kg" in result.output


def test_imu_specs_are_validated() -> None:
    assert parse_imu_specs(["A=/a", "B=/b"]) == {"A": "/a", "B": "/b"}
    for bad in (["A"], ["=/a"], ["A=/a", "A=/b"], ["bag=/a"], []):
        with pytest.raises(TrialError):
            parse_imu_specs(bad)
