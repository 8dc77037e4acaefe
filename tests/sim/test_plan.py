"""The per-patch operator and collection plans: bags, resumable runs, the plan report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pydantic import ValidationError
from rosbags.highlevel import AnyReader

from panos.data.msgs import make_typestore
from panos.sim.collect import PerPatchOperator, collect, make_operator
from panos.sim.plan import CollectPlan, bag_crossings, done_marker, plan_bags, plan_report, run_plan


def _events(bag: Path) -> list[dict]:
    with AnyReader([bag], default_typestore=make_typestore(ros2=True, spot_flavour="ros1")) as reader:
        conns = [c for c in reader.connections if c.topic == "/sim/events"]
        return [json.loads(reader.deserialize(raw, c.msgtype).data) for c, _, raw in reader.messages(conns)]


def test_make_operator_grids_and_validation() -> None:
    default = make_operator()
    assert default.grid("pebble") == PerPatchOperator().grid("pebble")
    band = [v for v in default.grid("pebble") if 0.4 <= v <= 0.9]
    assert len(band) > len(default.grid("pebble")) - len(band)  # the hazard band is oversampled
    assert max(default.grid("concrete")) == 1.2
    one = make_operator([0.5, 0.7])
    assert one.grid("gravel") == [0.5, 0.7] and one.grid("anything") == [0.5, 0.7]
    per = make_operator({"pebble": [0.4]}, {"lead_m": 0.2})
    assert per.grid("pebble") == [0.4] and per.grid("gravel") == default.grid("gravel") and per.lead_m == 0.2
    with pytest.raises(ValidationError):
        make_operator([2.0])
    with pytest.raises(ValidationError):
        make_operator(None, {"nope": 1})


def test_collect_rejects_bad_operator_arguments(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="operator"):
        collect("test", 0.0, 1.0, 0, tmp_path / "a", operator="drunk", camera=False, progress=False)
    with pytest.raises(ValueError, match="per-patch"):
        collect("test", 0.0, 1.0, 0, tmp_path / "b", speed_grid=[0.5], camera=False, progress=False)
    with pytest.raises(ValueError, match="hold_s"):
        collect(
            "test", 0.0, 1.0, 0, tmp_path / "c", operator_options={"grid": 1}, camera=False, progress=False
        )
    assert make_operator(None, {"speed_grid": [0.6]}).grid("pebble") == [0.6]


def test_per_patch_operator_holds_one_speed_per_crossing(tmp_path: Path) -> None:
    grid = {"concrete": [0.9], "grass": [0.8], "gravel": [0.5, 0.6], "pebble": [0.45]}
    bag = tmp_path / "bag"
    summary = collect(
        "test", 1.0, 9.0, 3, bag, camera=False, progress=False, operator="per-patch", speed_grid=grid
    )
    assert summary["metadata"]["operator"] == "per-patch"
    crossings = summary["crossings"]
    assert [c["terrain"] for c in crossings][:2] == ["concrete", "grass"]
    for c in crossings:
        assert c["command_mps"] in grid[c["terrain"]]
    enters = [e for e in _events(bag) if e.get("event") == "patch" and e["phase"] == "enter"]
    assert [e["terrain"] for e in enters][: len(crossings)] == [c["terrain"] for c in crossings]
    counted = bag_crossings(bag)
    assert len(counted["crossings"]) == len(crossings)
    for mine, theirs in zip(counted["crossings"], crossings, strict=True):
        assert mine["terrain"] == theirs["terrain"] and mine["fell"] == theirs["fell"]
        # the recorded commands over the crossing: the held speed, give or take the slew at its ends
        assert mine["command_mps"] == pytest.approx(theirs["command_mps"], abs=0.1)
    assert counted["seconds"] == pytest.approx(9.0, abs=0.05)


def test_plan_bags_are_deterministic_and_interleaved() -> None:
    plan = CollectPlan(course="test", payloads_kg=[0.0, 2.5], bags_per_payload=2, seed=10)
    bags = plan_bags(plan)
    assert [b.name for b in bags] == [
        "teleop-test-0kg-0",
        "teleop-test-2.5kg-0",
        "teleop-test-0kg-1",
        "teleop-test-2.5kg-1",
    ]
    assert [b.seed for b in bags] == [10, 11, 12, 13]
    assert plan_bags(plan) == bags
    with pytest.raises(ValidationError):
        CollectPlan(payloads_kg=[6.0])
    with pytest.raises(ValidationError):
        CollectPlan(band_edges_mps=[0.5, 0.4])


def test_run_plan_resumes_and_reports(tmp_path: Path) -> None:
    plan = CollectPlan(
        course="test",
        payloads_kg=[0.0, 3.0],
        bags_per_payload=1,
        duration_s=6.0,
        camera=False,
        target_crossings=1,
        speed_grid={"gravel": [0.5], "pebble": [0.7]},
    )
    out = tmp_path / "plan"
    bags = run_plan(plan, out, jobs=1)
    assert all(done_marker(b).exists() for b in bags)
    stamp = {b: done_marker(b).stat().st_mtime_ns for b in bags}
    # an interrupted bag (no marker) is recorded again; finished ones are left alone
    done_marker(bags[1]).unlink()
    run_plan(plan, out, jobs=1)
    assert done_marker(bags[0]).stat().st_mtime_ns == stamp[bags[0]] and done_marker(bags[1]).exists()
    with pytest.raises(ValueError, match="another plan"):
        run_plan(plan.model_copy(update={"duration_s": 7.0}), out)
    run_plan(plan.model_copy(update={"target_crossings": 5}), out)  # a report setting: same bags
    report = plan_report(plan, out)
    assert report["bags_done"] == 2 and report["recorded_hours"] == pytest.approx(12.0 / 3600, rel=0.02)
    assert (out / "plan.json").exists() and "Coverage" in (out / "plan.md").read_text()
    cells = {(c["terrain"], c["payload_kg"]) for c in report["cells"]}
    assert ("concrete", 0.0) in cells and ("concrete", 3.0) in cells
    assert {c["terrain"] for c in report["coverage"]} == {"gravel", "pebble"}
    assert all(c["crossings"] >= 0 and c["missing"] == max(0, 1 - c["crossings"]) for c in report["coverage"])


def test_cli_collect_plan_and_report_only(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from panos.cli import app

    plan = tmp_path / "plan.yaml"
    plan.write_text("course: test\npayloads_kg: [1.0]\nbags_per_payload: 1\nduration_s: 2.0\ncamera: false\n")
    out = tmp_path / "bags"
    runner = CliRunner()
    res = runner.invoke(app, ["sim", "collect", "--plan", str(plan), "--out", str(out), "--jobs", "1"])
    assert res.exit_code == 0, res.output
    assert (out / "teleop-test-1kg-0.done").exists() and (out / "plan.md").exists()
    (out / "plan.json").unlink()
    res = runner.invoke(app, ["sim", "collect", "--plan", str(plan), "--out", str(out), "--report-only"])
    assert res.exit_code == 0 and json.loads((out / "plan.json").read_text())["bags_done"] == 1
    bad = tmp_path / "bad.yaml"
    bad.write_text("course: test\npayloads_kg: [9.0]\n")
    res = runner.invoke(app, ["sim", "collect", "--plan", str(bad), "--out", str(tmp_path / "x")])
    assert res.exit_code != 0 and "payloads_kg" in res.output
