"""Checkpoints as safetensors: weights, normalisation buffers and optimizer state, no pickles.

``checkpoints/ckpt-<epoch>.safetensors`` holds ``model.*`` and ``loss.*`` tensors (the paper loss's
α is a parameter), the optimizer's per-parameter state as ``optim.<i>.<name>`` tensors, and the
optimizer's hyper-parameters and the epoch as JSON metadata. Loading never unpickles anything.

:func:`prepare_run_dir` decides, before any work, what ``panos train --out RUN`` may do with an
existing run: refuse it, resume it (same settings) or clear it (``--overwrite``).
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, safe_open
from safetensors.torch import save as save_bytes
from torch import nn

from panos.config import atomic_write_bytes
from panos.errors import OutputExistsError, PanosError, UsageError, check_out_dir
from panos.hazard.model import RETIRED_HAZARD_SETTINGS
from panos.train.config import FILLED_BY_TRAINING

CHECKPOINT_DIR = "checkpoints"
FORMAT = "panos-checkpoint-1"
_NAME = re.compile(r"ckpt-(\d+)\.safetensors$")


def module_tensors(prefix: str, module: nn.Module) -> dict[str, torch.Tensor]:
    """``prefix.<name>`` → contiguous CPU copy, for parameters and buffers."""
    return {f"{prefix}.{k}": v.detach().cpu().contiguous().clone() for k, v in module.state_dict().items()}


def safetensors_bytes(tensors: dict[str, torch.Tensor], metadata: dict[str, str]) -> bytes:
    """The safetensors file of ``tensors`` and ``metadata``, the same bytes in every process.

    ``safetensors`` keeps the metadata in a Rust ``HashMap`` whose iteration order is seeded per
    process, so the same weights came out as different bytes (and a different SHA-256) from one
    run to the next. The header is therefore re-serialised with sorted keys; the tensor data, whose
    order the library already fixes (by dtype, then name), is kept as it is, and with it every
    ``data_offsets`` entry.
    """
    blob = save_bytes(tensors, metadata=metadata)
    size = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8 : 8 + size])
    text = json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()
    text += b" " * (-len(text) % 8)  # the format pads the header so that the data stays 8-byte aligned
    return len(text).to_bytes(8, "little") + text + blob[8 + size :]


def save_weights(path: Path, model: nn.Module, metadata: dict[str, str] | None = None) -> None:
    """Write ``model.safetensors``: the head's parameters and buffers under ``model.``."""
    meta = {"format": FORMAT, **(metadata or {})}
    atomic_write_bytes(path, safetensors_bytes(module_tensors("model", model), meta))


def save_checkpoint(
    directory: Path,
    epoch: int,
    model: nn.Module,
    loss: nn.Module,
    optimizer: torch.optim.Optimizer,
    keep: int,
) -> Path:
    """Write ``ckpt-<epoch>.safetensors`` atomically and prune all but the newest ``keep``."""
    tensors = {**module_tensors("model", model), **module_tensors("loss", loss)}
    state = optimizer.state_dict()
    for index, param_state in state["state"].items():
        for name, value in param_state.items():
            tensor = value if torch.is_tensor(value) else torch.tensor(value)
            tensors[f"optim.{index}.{name}"] = tensor.detach().cpu().contiguous().clone()
    meta = {"format": FORMAT, "epoch": str(epoch), "param_groups": json.dumps(state["param_groups"])}
    path = directory / f"ckpt-{epoch:05d}.safetensors"
    atomic_write_bytes(path, safetensors_bytes(tensors, meta))
    for old in list_checkpoints(directory)[:-keep]:
        old.unlink(missing_ok=True)
    return path


def list_checkpoints(directory: Path) -> list[Path]:
    """Periodic checkpoints, oldest first."""
    if not directory.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in directory.iterdir() if (m := _NAME.search(p.name))]
    return [p for _, p in sorted(found)]


def checkpoint_epoch(path: Path) -> int:
    """The epoch a checkpoint was written after (from its metadata, without loading the tensors).

    Raises:
        PanosError: the file is not a readable PANOS checkpoint.
    """
    try:
        with safe_open(str(path), framework="pt") as handle:
            meta = handle.metadata() or {}
        if meta.get("format") != FORMAT:
            raise ValueError(f"format {meta.get('format')!r}")
        return int(meta["epoch"])
    except Exception as exc:  # OSError, ValueError, KeyError, or safetensors' own error type
        raise PanosError(
            f"not a readable PANOS checkpoint ({exc})",
            path,
            "delete it to resume from the one before, or use --overwrite to start again",
        ) from exc


def load_checkpoint(path: Path, model: nn.Module, loss: nn.Module, optimizer: torch.optim.Optimizer) -> int:
    """Restore a checkpoint into the given objects; returns its epoch.

    Raises:
        PanosError: not a PANOS checkpoint, or one of another model (other shapes or names).
    """
    epoch = checkpoint_epoch(path)
    with safe_open(str(path), framework="pt") as handle:
        meta = handle.metadata() or {}
    tensors = load_file(str(path))
    try:
        model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
        loss.load_state_dict({k[5:]: v for k, v in tensors.items() if k.startswith("loss.")})
    except RuntimeError as exc:  # size mismatch / missing keys: another run's checkpoint
        first = str(exc).strip().splitlines()
        detail = first[1].strip() if len(first) > 1 else first[0] if first else ""
        raise PanosError(
            f"checkpoint does not fit this model ({detail})",
            path,
            "resume with the settings the run was started with, or use --overwrite to start again",
        ) from exc
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith("optim."):
            _, index, name = key.split(".", 2)
            state.setdefault(int(index), {})[name] = value
    optimizer.load_state_dict({"state": state, "param_groups": json.loads(meta["param_groups"])})
    return epoch


#: Files and directories :func:`train` writes into a run directory (what ``--overwrite`` clears).
RUN_FILES = (
    "config.json",
    "model.safetensors",
    "metrics.csv",
    "curves.png",
    "report.json",
    "hazard.json",
    "hazard_reliability.png",
)
RUN_DIRS = (CHECKPOINT_DIR, "tb")
#: Settings that may change when a run is resumed: they do not change what is learned (and what
#: training fills in itself, :data:`~panos.train.config.FILLED_BY_TRAINING`).
RESUMABLE_CHANGES = ("epochs", "device", "max_ram_tokens_gb", *sorted(FILLED_BY_TRAINING))
#: Settings an older run's ``config.json`` may still hold that no longer exist (they changed nothing).
RETIRED_SETTINGS = tuple(f"hazard.{name}" for name in RETIRED_HAZARD_SETTINGS)


@dataclass(frozen=True)
class ResumePoint:
    """The checkpoint a resumed run continues from."""

    path: Path
    """The checkpoint file."""
    epoch: int
    """The last epoch it holds."""


def is_run_dir(path: Path) -> bool:
    """True when ``path`` holds anything :func:`train` writes."""
    return path.is_dir() and any((path / name).exists() for name in (*RUN_FILES, *RUN_DIRS))


def prepare_run_dir(
    out: Path,
    settings: dict[str, Any],
    datasets: list[Path],
    *,
    resume: bool = False,
    overwrite: bool = False,
    resume_or_start: bool = False,
    main_rank: bool = True,
) -> ResumePoint | None:
    """Check ``--out`` before training and return the checkpoint to resume from (None: start afresh).

    * a new or empty directory: start (``--resume`` alone is refused: there is nothing to resume);
    * an existing run: refused unless ``--resume``/``--resume-or-start`` (same settings as the run's
      ``config.json`` except :data:`RESUMABLE_CHANGES`, same datasets; else the differing fields are
      named) or ``--overwrite`` (its :data:`RUN_FILES` and :data:`RUN_DIRS` are deleted, here on the
      main rank);
    * a non-empty directory that is not a run: always refused (nothing of the user's is deleted).

    Args:
        out: the run directory.
        settings: the requested :class:`~panos.train.config.TrainConfig` as ``model_dump(mode="json")``.
        datasets: the datasets given on the command line.
        resume: continue the run; refuse when there is nothing to continue.
        overwrite: clear an existing run and start again.
        resume_or_start: continue the run if there is a checkpoint, else start afresh.
        main_rank: False on the other DDP ranks (they never delete anything).

    Raises:
        UsageError: conflicting flags.
        OutputExistsError: an existing run (or other content) and no flag that allows using it.
        PanosError: nothing to resume, or settings that differ from the run's.
    """
    if overwrite and (resume or resume_or_start):
        raise UsageError("--overwrite and --resume exclude each other", "--overwrite", "give one of them")
    check_out_dir(out)
    wants_resume = resume or resume_or_start
    if not is_run_dir(out):
        if out.is_dir() and any(out.iterdir()):
            raise OutputExistsError(
                "exists and is not a PANOS run (no config.json or checkpoints/)",
                f"--out {out}",
                "choose a new or empty directory (nothing in it is deleted)",
            )
        if resume and not resume_or_start:
            raise PanosError(
                "nothing to resume: no run here",
                f"--out {out}",
                "drop --resume to start a new run (or use --resume-or-start)",
            )
        return None
    if overwrite:
        if main_rank:
            clear_run_dir(out)
        return None
    if not wants_resume:
        raise OutputExistsError(
            "already holds a training run",
            f"--out {out}",
            "add --resume to continue it, --overwrite to replace it, or choose a new --out",
        )
    config_file = out / "config.json"
    if config_file.is_file():
        saved = json.loads(config_file.read_text(encoding="utf-8"))
        differing = _differing_fields(saved, settings, RESUMABLE_CHANGES)
        saved_sets = ((saved.get("data") or {}).get("datasets")) or []
        if saved_sets and not _same_datasets(saved_sets, datasets):
            differing.append(f"datasets: {saved_sets} → {[str(d) for d in datasets]}")
        if differing:
            raise PanosError(
                f"settings differ from the run's ({'; '.join(differing)})",
                config_file,
                "resume with the run's settings, use --overwrite to start again, or choose a new --out",
            )
    found = list_checkpoints(out / CHECKPOINT_DIR)
    if not found:
        if resume_or_start:
            if main_rank:
                clear_run_dir(out)  # a run killed before its first checkpoint: nothing to keep
            return None
        raise PanosError(
            "nothing to resume: the run has no checkpoint",
            out / CHECKPOINT_DIR,
            "use --overwrite to start again (or --resume-or-start)",
        )
    point = ResumePoint(found[-1], checkpoint_epoch(found[-1]))
    wanted_epochs = settings.get("epochs")
    if isinstance(wanted_epochs, int) and wanted_epochs < point.epoch:
        raise PanosError(
            f"the run is already at epoch {point.epoch}, past --epochs {wanted_epochs}",
            point.path,
            f"give --epochs {point.epoch} or more to continue it, or --overwrite to start again",
        )
    return point


def clear_run_dir(out: Path) -> None:
    """Delete what :func:`train` wrote into ``out`` (:data:`RUN_FILES`, :data:`RUN_DIRS`)."""
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
    for name in RUN_DIRS:
        shutil.rmtree(out / name, ignore_errors=True)


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, dict):
        flat: dict[str, Any] = {}
        for key, sub in value.items():
            flat.update(_flatten(sub, f"{prefix}{key}."))
        return flat
    return {prefix.rstrip("."): value}


def _differing_fields(saved: dict[str, Any], wanted: dict[str, Any], ignore: tuple[str, ...]) -> list[str]:
    a = _flatten({k: v for k, v in saved.items() if k not in ignore})
    b = _flatten({k: v for k, v in wanted.items() if k not in ignore})
    for retired in RETIRED_SETTINGS:
        a.pop(retired, None)
    return [
        f"{k}: {a.get(k, '(unset)')} → {b.get(k, '(unset)')}"
        for k in sorted(a.keys() | b.keys())
        if a.get(k) != b.get(k)
    ]


def _same_datasets(saved: list[str], given: list[Path]) -> bool:
    if len(saved) != len(given):
        return False
    for old, new in zip(saved, given, strict=True):
        old_path = Path(old)
        if old_path.exists():
            if os.path.realpath(old_path) != os.path.realpath(new):
                return False
        elif old_path.name != Path(new).name:  # saved relative to another working directory
            return False
    return True
