"""Artefact writing shared by every package: atomic files and configs saved beside their outputs."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel

ModelT = TypeVar("ModelT", bound=BaseModel)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` so that readers see either the old file or the whole new one.

    The bytes go to a temporary file in the same directory (same filesystem, so the final
    ``os.replace`` is atomic), are fsynced, then renamed over the target. The file gets the mode a
    plain ``open(path, "w")`` would give (``0o666 & ~umask``), not ``mkstemp``'s private 0600: a
    lab's shared dataset stays readable to the colleagues the umask allows.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        os.fchmod(fd, 0o666 & ~current_umask())
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def current_umask() -> int:
    """The process's umask.

    Read from ``/proc/self/status`` where there is one (Linux): setting and restoring it, the only
    portable way, would change it for every thread for a moment.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Atomically write UTF-8 text (see :func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike[str], obj: Any, indent: int = 2) -> Path:
    """Atomically write ``obj`` as JSON; NaN and infinities are written as null."""
    return atomic_write_text(path, json.dumps(json_safe(obj), indent=indent, sort_keys=False) + "\n")


def json_safe(obj: Any) -> Any:
    """Replace non-finite floats by None and numpy scalars/arrays by Python values."""
    if isinstance(obj, float):
        return obj if obj == obj and obj not in (float("inf"), float("-inf")) else None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy scalars and arrays
        return json_safe(obj.tolist())
    if isinstance(obj, Path):
        return str(obj)
    return obj


def save_config(config: BaseModel, path: str | os.PathLike[str]) -> Path:
    """Save a pydantic config as JSON beside the artefact it produced."""
    return atomic_write_text(path, config.model_dump_json(indent=2) + "\n")


def load_config(cls: type[ModelT], path: str | os.PathLike[str]) -> ModelT:
    """Load and validate a config saved by :func:`save_config` (or hand-written JSON/YAML).

    Raises:
        OSError: the file cannot be read.
        panos.errors.ConfigError: malformed YAML/JSON or invalid fields (named, with the file).
    """
    from panos.errors import ConfigError, describe

    source = Path(path)
    text = source.read_text(encoding="utf-8")
    try:
        if source.suffix in {".yaml", ".yml"}:
            import yaml

            return cls.model_validate(yaml.safe_load(text) or {})
        return cls.model_validate_json(text)
    except Exception as exc:  # pydantic's ValidationError, yaml's YAMLError
        problem = describe(exc)
        if problem is None:
            raise
        raise ConfigError(problem.what, f"{source}: {problem.where}", problem.hint) from exc
