"""Run-directory rules of ``--resume``: a setting retired since the run was trained is no difference."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from panos.errors import PanosError
from panos.train.checkpoint import CHECKPOINT_DIR, FORMAT, prepare_run_dir, safetensors_bytes


def _run(tmp_path: Path, hazard: dict[str, object]) -> Path:
    out = tmp_path / "run"
    (out / CHECKPOINT_DIR).mkdir(parents=True)
    blob = safetensors_bytes({"x": torch.zeros(1)}, {"format": FORMAT, "epoch": "1"})
    (out / CHECKPOINT_DIR / "ckpt-00001.safetensors").write_bytes(blob)
    (out / "config.json").write_text(json.dumps({"epochs": 2, "hazard": hazard}), encoding="utf-8")
    return out


def test_resume_ignores_a_retired_setting_but_not_a_changed_one(tmp_path: Path) -> None:
    out = _run(tmp_path, {"clusters": 4, "slow_factor": 0.8})
    point = prepare_run_dir(out, {"epochs": 3, "hazard": {"clusters": 4}}, [], resume=True)
    assert point is not None and point.epoch == 1
    with pytest.raises(PanosError, match=r"hazard\.clusters"):
        prepare_run_dir(out, {"epochs": 3, "hazard": {"clusters": 8}}, [], resume=True)
