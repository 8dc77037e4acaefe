"""The content-addressed collection cache: keys, stale folders, and the CLI's --cache."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from panos.sim import provenance
from panos.sim.plan import CollectPlan, collection_dir, prepare_plan_folder


def test_recording_imports_only_modules_the_digest_covers() -> None:
    modules = provenance.recording_modules()
    # the recorder's own modules are in, the benchmark's scoring and reports are not
    assert {"panos.sim.collect", "panos.sim.robot", "panos.sim.recovery", "panos.sim.terrain"} <= set(modules)
    assert "panos.sim.report" not in modules and "panos.sim.runner" not in modules
    assert len(provenance.simulator_digest()) == 64


def test_the_key_follows_the_plan_and_the_simulator(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(provenance.CACHE_ENV, str(tmp_path))
    plan = CollectPlan(course="test", payloads_kg=[1.0], bags_per_payload=1, duration_s=2.0)
    same = collection_dir(plan.model_copy(update={"target_crossings": 7}))  # a report field only
    assert collection_dir(plan) == same and collection_dir(plan).parent == tmp_path / "collect"
    assert collection_dir(plan.model_copy(update={"stall_recovery": False})) != collection_dir(plan)
    monkeypatch.setattr(provenance, "simulator_digest", lambda: "0" * 64)
    assert collection_dir(plan) != same  # other simulator code: another folder, the stale one unseen


def test_a_folder_of_another_simulator_is_refused(tmp_path: Path) -> None:
    plan = CollectPlan(course="test", payloads_kg=[1.0], bags_per_payload=1, duration_s=2.0)
    folder = tmp_path / "bags"
    prepare_plan_folder(plan, folder)
    stamp = json.loads((folder / provenance.PROVENANCE_FILE).read_text())
    assert stamp["simulator_sha256"] == provenance.simulator_digest()
    prepare_plan_folder(plan, folder)  # the same simulator reopens it
    stamp["simulator_sha256"] = "f" * 64
    (folder / provenance.PROVENANCE_FILE).write_text(json.dumps(stamp))
    with pytest.raises(provenance.StaleCollectionError, match="another simulator"):
        prepare_plan_folder(plan, folder)
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    (legacy / "teleop-test-1kg-0.done").write_text("{}")
    with pytest.raises(provenance.StaleCollectionError, match="simulator is unknown"):
        provenance.check_provenance(legacy)


def test_cli_collect_plan_into_the_cache(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from panos.cli import app

    monkeypatch.setenv(provenance.CACHE_ENV, str(tmp_path / "cache"))
    plan_file = tmp_path / "plan.yaml"
    plan_file.write_text(
        "course: test\npayloads_kg: [1.0]\nbags_per_payload: 1\nduration_s: 2.0\ncamera: false\n"
    )
    runner = CliRunner()
    res = runner.invoke(app, ["sim", "collect", "--plan", str(plan_file), "--cache"])
    assert res.exit_code == 0, res.output
    folder = collection_dir(
        CollectPlan(course="test", payloads_kg=[1.0], bags_per_payload=1, duration_s=2.0, camera=False)
    )
    assert (folder / "teleop-test-1kg-0.done").exists() and (folder / "plan.md").exists()
    report = json.loads((folder / "plan.json").read_text())
    assert report["near_misses"] >= 0 and all("near_misses" in c for c in report["coverage"])
    meta = json.loads((folder / provenance.PROVENANCE_FILE).read_text())
    assert meta["simulator_sha256"] == provenance.simulator_digest()
    both = runner.invoke(
        app, ["sim", "collect", "--plan", str(plan_file), "--cache", "--out", str(tmp_path / "o")]
    )
    assert both.exit_code != 0 and "--cache" in both.output


def test_comments_and_docstrings_do_not_change_the_fingerprint_code_does() -> None:
    base = 'def f(x):\n    """Double."""\n    return 2 * x\n'
    same = '# why: doubling\ndef f(x):\n    """Twice x, documented better."""\n\n    return 2 * x  # twice\n'
    other = 'def f(x):\n    """Double."""\n    return 3 * x\n'
    assert provenance.code_fingerprint(base) == provenance.code_fingerprint(same)
    assert provenance.code_fingerprint(base) != provenance.code_fingerprint(other)
