"""Executors give identical results; committed simulator runs re-run to identical metrics."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from panos.eval import evaluate as ev
from panos.eval.config import EvaluateConfig
from panos.eval.records import WALL_CLOCK_KEYS

DATA = Path(__file__).parent / "data" / "rerun"


def _strip(obj: Any) -> Any:
    """The results without the wall-clock keys (the only ones that depend on the machine's load)."""
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in WALL_CLOCK_KEYS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def test_ray_and_local_executors_give_identical_results(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    cfg = EvaluateConfig.model_validate(
        {
            "name": "tiny",
            "courses": ["test"],
            "payloads_kg": [0.0],
            "seeds": [0],
            "calibration_seeds": [100],
            "sweep_speeds_mps": [1.0],
            "methods": ["oracle"],
            "targets": [{"kind": "fall_rate_max", "method": "constant:1.0", "threshold": 0.5}],
        }
    )
    # The same report directory (rows name their run directories), one executor after the other.
    local = ev.run_evaluation(cfg, tmp_path / "report", jobs=2)
    (tmp_path / "report").rename(tmp_path / "local")
    ray_run = ev.run_evaluation(cfg, tmp_path / "report", jobs=2, executor="ray")
    assert not local.failures and not ray_run.failures
    a = json.loads((tmp_path / "local" / "results.json").read_text())
    b = json.loads((tmp_path / "report" / "results.json").read_text())
    assert len(a["runs"]) == 3 and {r["role"] for r in a["runs"]} == {"evaluation", "calibration"}
    assert _strip(a) == _strip(b)
    import ray

    assert not ray.is_initialized()  # the executor shut its local instance down


@pytest.mark.parametrize("path", sorted(DATA.glob("*.json")), ids=lambda p: p.stem)
def test_committed_runs_rerun_to_identical_metrics(path: Path) -> None:
    """Runs of the committed benchmark results re-run bit for bit under the locked stack."""
    from panos.sim.runner import run_course

    stored = json.loads(path.read_text())
    metrics = run_course(
        stored["course"], stored["payload_kg"], stored["controller"], stored["seed"], plot=False
    )
    fresh = json.loads(json.dumps(_strip(metrics)))
    committed = _strip(stored["metrics"])
    # keys added since the run was committed (the stall recovery's counts, near misses, the fall
    # rules' version) may be new; every committed figure must come back bit for bit, and these runs
    # never needed the robot's stall recovery nor dipped under the fall height
    assert {k: fresh[k] for k in committed} == committed, (
        f"{path.name}: metrics differ from the committed run"
    )
    assert fresh["stall_recoveries"] == 0 and fresh["fall_rules"] == "f2"
