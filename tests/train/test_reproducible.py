"""Training is reproducible across processes: the same data and config give the same bytes.

A fresh clone's ``make demo`` trains in other processes, with another hash seed, another working
directory and the dataset at another absolute path than the committed run did. None of that may
change a weight, nor the bytes of ``model.safetensors`` (whose SHA-256 is part of every model run's
identity in ``panos evaluate``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import torch
from safetensors.torch import load_file

from panos.train.config import TrainConfig

ConfigFn = Callable[..., TrainConfig]

SRC = Path(__file__).resolve().parents[2] / "src"
LOSSES = ("paper", "default")
# One process trains both losses, as a benchmark worker trains one model after another.
TRAIN_BOTH = """
import sys
from pathlib import Path
from panos.train.config import TrainConfig
from panos.train.loop import train
dataset, out = sys.argv[1], Path(sys.argv[2])
for config in sys.argv[3:]:
    path = Path(config)
    train(TrainConfig.model_validate_json(path.read_text()), [dataset], out / path.stem, progress=False)
"""


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_two_processes_write_identical_weights(
    small_dataset: Path, tmp_path: Path, make_config: ConfigFn
) -> None:
    configs = []
    for loss in LOSSES:
        configs.append(tmp_path / f"{loss}.json")
        configs[-1].write_text(make_config(epochs=2, loss={"loss": loss}).model_dump_json())
    # the second process reads a copy of the dataset at another absolute path
    datasets = [small_dataset, tmp_path / "elsewhere" / "copy" / small_dataset.name]
    shutil.copytree(small_dataset, datasets[1])
    procs = []
    for i, dataset in enumerate(datasets):
        cwd = tmp_path / f"cwd{i}"
        cwd.mkdir()
        env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
            "PYTHONHASHSEED": str(i),
            "OMP_NUM_THREADS": "1",
        }
        cmd = [sys.executable, "-c", TRAIN_BOTH, str(dataset), str(tmp_path / f"out{i}"), *map(str, configs)]
        procs.append(subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    for p in procs:
        _, err = p.communicate(timeout=240)
        assert p.returncode == 0, err.decode()[-3000:]

    for loss in LOSSES:
        a, b = tmp_path / "out0" / loss, tmp_path / "out1" / loss
        wa, wb = load_file(str(a / "model.safetensors")), load_file(str(b / "model.safetensors"))
        differ = [k for k in wa if k not in wb or not torch.equal(wa[k], wb[k])]
        assert wa.keys() == wb.keys() and not differ, f"{loss}: tensors differ: {differ}"
        assert _digest(a / "model.safetensors") == _digest(b / "model.safetensors"), loss
        ckpt = "checkpoints/ckpt-00002.safetensors"  # optimizer state and the paper loss's α too
        assert _digest(a / ckpt) == _digest(b / ckpt), loss
