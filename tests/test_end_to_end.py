"""The whole chain through the real CLI: sim collect → ingest → tokens → train → closed-loop runs →
report, on the short test course with one payload, a constant baseline and PANOS (1 epoch)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from panos.cli import app

TINY = """
name: tiny
courses: [test]
payloads_kg: [0.0]
seeds: [0]
sweep_speeds_mps: [1.0]
methods: [panos]
targets:
  - {kind: fall_rate_max, method: "constant:1.0", threshold: 1.0}
  - {kind: paired_time_faster, method: panos, reference: "constant:1.0"}
sim:
  max_time_s: 25.0
collect:
  courses: [test]
  payloads_kg: [0.0]
  bags_per_payload: 1
  duration_s: 6.0
train:
  epochs: 1
  batch_size: 16
"""


@pytest.mark.slow
def test_evaluate_cli_end_to_end(tmp_path: Path) -> None:
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY)
    out = tmp_path / "report"
    result = CliRunner().invoke(app, ["evaluate", "--config", str(config), "--out", str(out), "--jobs", "1"])
    assert result.exit_code == 0, result.output + repr(result.exception)

    for name in (
        "config.json",
        "results.json",
        "results.csv",
        "report.md",
        "targets.md",
        "pareto.png",
        "speed_profiles.png",
    ):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert (out / "train" / "models" / "panos" / "model.safetensors").is_file()

    runs = json.loads((out / "results.json").read_text())["runs"]
    by_method = {r["method"]: r for r in runs}
    assert {"constant:1.0", "panos"} <= set(by_method)
    for row in runs:
        for key in (
            "method",
            "course",
            "payload_kg",
            "seed",
            "fell",
            "completion_time_s",
            "jerk",
            "jerk_mean",
            "vibration_cost_cm",
            "mean_slip",
            "per_patch",
            "mean_speed_mps",
        ):
            assert key in row, key
    panos = by_method["panos"]
    assert panos["trained_payloads_kg"] == [0.0]
    assert 0.0 <= panos["caution"] <= 1.0
    # The regulator's settings and interventions are saved with the run.
    controller = json.loads((Path(panos["run_dir"]) / "controller.json").read_text())
    assert controller["regulator"]["caution"] == panos["caution"] and controller["steps"] > 0
    profile = json.loads((Path(panos["run_dir"]) / "profile.json").read_text())
    limits = controller["regulator"]["limits"]
    assert profile["command_mps"] and max(profile["command_mps"]) <= limits["v_max_mps"] + 1e-9

    with (out / "results.csv").open() as f:
        header = next(csv.reader(f))
    assert {"method", "jerk_FR", "jerk_HC", "payload_kg"} <= set(header)
    report = (out / "report.md").read_text()
    assert "Table I" in report and "| panos |" in report
    assert "PASS" in (out / "targets.md").read_text() or "FAIL" in (out / "targets.md").read_text()

    # Resumable: a second call finds every run done and rewrites the same report.
    again = CliRunner().invoke(app, ["evaluate", "--config", str(config), "--out", str(out), "--jobs", "1"])
    assert again.exit_code == 0, again.output
    assert len(json.loads((out / "results.json").read_text())["runs"]) == len(runs)
