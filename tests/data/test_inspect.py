"""``panos inspect`` on bags and datasets (JSON keys, values, fall AUCs, human tables)."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from panos.cli import app
from panos.data.ingest import ingest
from panos.data.presets import get_preset

from .bagfactory import EXPECTED_SLIP, BagTruth

runner = CliRunner()


def test_inspect_bag_lists_topics_types_counts_rates(bags: dict[tuple[str, str], BagTruth]) -> None:
    truth = bags[("spot_ros1", "ros1")]
    result = runner.invoke(app, ["inspect", str(truth.path), "--json"])
    assert result.exit_code == 0, result.output
    info = json.loads(result.output)
    topics = {t["topic"]: t for t in info["topics"]}
    assert {k: v["count"] for k, v in topics.items()} == truth.topics
    assert topics["/spot/status/feet"]["msgtype"] == "spot_msgs/msg/FootStateArray"
    assert abs(topics["/spot/joint_states"]["rate_hz"] - 100) < 5
    human = runner.invoke(app, ["inspect", str(truth.path)])
    assert human.exit_code == 0 and "/spot/joint_states" in human.output


def test_inspect_dataset_json(bags: dict[tuple[str, str], BagTruth], tmp_path: Path) -> None:
    ingest([bags[("sim", "mcap")].path], get_preset("sim"), tmp_path / "ds")
    result = runner.invoke(app, ["inspect", str(tmp_path / "ds"), "--json"])
    assert result.exit_code == 0, result.output
    info = json.loads(result.output)
    assert info["sequences"] == 20
    assert "slip" in info["proprio_features"] and "joint_pos/FR_hip_joint" in info["proprio_features"]
    for key in ("v_applied", "slip"):
        assert set(info["stats"][key]) >= {"mean", "std", "min", "max"}
    assert abs(info["stats"]["slip"]["mean"] - EXPECTED_SLIP) < 1e-3
    assert abs(info["stats"]["v_applied"]["min"] - 0.5) < 1e-6
    assert info["dropped"] == {"fallen": 10}
    falls = info["falls"]  # the sim bag falls at 2 s: rows from 0 s on are within 2 s of it
    assert falls["positives"] == 20
    human = runner.invoke(app, ["inspect", str(tmp_path / "ds")])
    assert human.exit_code == 0 and "v_applied" in human.output and "fallen" in human.output
