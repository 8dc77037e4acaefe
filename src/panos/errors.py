"""The one error path of every ``panos`` command: errors that say what, where and what to do.

A :class:`PanosError` is raised for bad input the user can fix. Its text is
``<what> (<where>): <hint>``, and the CLI prints it as one line ``error: <what> (<where>): <hint>``
with exit status 1 (:class:`UsageError`: 2, like click's usage errors). :func:`describe` turns the
other expected failures (a missing file, a permission problem, a pydantic validation error, malformed
YAML/JSON, an unreadable safetensors or ONNX file, a ``ValueError`` raised by validation) into the
same shape, so no command ever shows a traceback unless ``panos --debug`` (or ``PANOS_DEBUG=1``) asks.

This module imports only the standard library: the CLI imports it before any command runs, and it
recognises third-party exceptions through :data:`sys.modules` (an exception of a library that was
never imported cannot have been raised).

:func:`check_out_dir` and :func:`check_out_file` check an ``--out`` path before any work starts.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

#: Exit status of a refused input (``error: …``).
EXIT_ERROR = 1
#: Exit status of a usage error (as click gives for a bad option).
EXIT_USAGE = 2


class PanosError(Exception):
    """Bad input the user can fix: what went wrong, where (file, topic or field), what to do.

    Args:
        what: what is wrong, e.g. ``"not a PANOS dataset"``.
        where: the file, topic or field it concerns, e.g. ``"runs/a/config.json"``.
        hint: what to do about it, e.g. ``"run `panos ingest` first"``.
    """

    exit_code = EXIT_ERROR
    """Exit status the CLI gives for this error."""

    def __init__(self, what: str, where: str | os.PathLike[str], hint: str) -> None:
        self.what = what
        """What is wrong."""
        self.where = str(where)
        """The file, topic or field concerned."""
        self.hint = hint
        """What to do about it."""
        super().__init__(what, self.where, hint)

    def __str__(self) -> str:
        return f"{self.what} ({self.where}): {self.hint}"


class UsageError(PanosError):
    """A command line that cannot work as given (conflicting or out-of-range options): exit 2."""

    exit_code = EXIT_USAGE


class ConfigError(PanosError, ValueError):
    """A config file that cannot be read or validated (also a ``ValueError``, as before)."""


class OutputExistsError(PanosError):
    """An ``--out`` path that would overwrite something the user did not ask to overwrite."""


def describe(exc: BaseException) -> PanosError | None:
    """The :class:`PanosError` an expected failure stands for; None for an unexpected one (a bug).

    Expected: :class:`PanosError`; ``OSError`` and its file errors; ``ValueError``/``KeyError``
    (raised by validation, including ``json.JSONDecodeError`` and ``UnicodeDecodeError``); pydantic
    ``ValidationError``; YAML errors; safetensors and ONNX/onnxruntime load errors; the project's
    own ``TokenCacheError``.
    """
    if isinstance(exc, PanosError):
        return exc
    if isinstance(exc, OSError):
        return _os_error(exc)
    pydantic = sys.modules.get("pydantic")
    if pydantic is not None and isinstance(exc, pydantic.ValidationError):
        return _validation_error(exc)
    yaml = sys.modules.get("yaml")
    if yaml is not None and isinstance(exc, yaml.YAMLError):
        return _yaml_error(exc)
    if isinstance(exc, UnicodeDecodeError):
        return PanosError(
            "not a text file", f"byte {exc.start}", "give a UTF-8 text file (YAML, JSON or CSV)"
        )
    if type(exc).__name__ == "JSONDecodeError" and isinstance(exc, ValueError):
        return PanosError(
            f"malformed JSON: {getattr(exc, 'msg', exc)}",
            f"line {getattr(exc, 'lineno', '?')}, column {getattr(exc, 'colno', '?')}",
            "fix the file (it must be valid JSON)",
        )
    module = type(exc).__module__
    if module.startswith("safetensors"):
        return PanosError(
            f"unreadable safetensors file: {exc}",
            "model or checkpoint",
            "retrain the run or restore the file",
        )
    if module.startswith(("onnx", "onnxruntime")):
        return PanosError(f"unreadable ONNX model: {exc}", "ONNX file", "export it again with `panos export`")
    cache = sys.modules.get("panos.features.cache")
    if cache is not None and isinstance(exc, cache.TokenCacheError):
        return PanosError(str(exc), "token cache", "run `panos features` on the dataset")
    hint = _project_hint(exc)
    if hint is not None:
        return PanosError(str(exc), "input", hint)
    if isinstance(exc, KeyError):
        message = exc.args[0] if exc.args else exc
        return PanosError(str(message), "name", "choose one of the names the message lists")
    if isinstance(exc, ValueError):
        return PanosError(str(exc), "input", "fix the value named in the message (see the command's --help)")
    return None


#: The project's own error classes (module, class name) and what to do about them.
_PROJECT_HINTS: tuple[tuple[str, str, str], ...] = (
    ("panos.data.store", "DatasetError", "give a dataset directory written by `panos ingest`"),
    ("panos.data.presets", "PresetError", "check --preset and the --topics file (`panos inspect BAG`)"),
    ("panos.data.bagio", "BagError", "check the bag with `panos inspect BAG`"),
    ("panos.model.spec", "SchemaMismatchError", "use a run trained on data of the same robot preset"),
    ("panos.metrics.compare", "CompareError", "fix the CSV named in the message"),
)


def _project_hint(exc: BaseException) -> str | None:
    for module_name, class_name, hint in _PROJECT_HINTS:
        module = sys.modules.get(module_name)
        cls = getattr(module, class_name, None) if module is not None else None
        if isinstance(cls, type) and isinstance(exc, cls):
            return hint
    return None


def _os_error(exc: OSError) -> PanosError:
    name = exc.filename
    if name is None:  # raised with a message of our own, which names the path
        return PanosError(str(exc), "path", "check the path")
    where = str(name) if exc.filename2 is None else f"{name} → {exc.filename2}"
    if isinstance(exc, FileNotFoundError):
        return PanosError("no such file or directory", where, "check the path")
    if isinstance(exc, NotADirectoryError):
        return PanosError("not a directory", where, "give a directory")
    if isinstance(exc, IsADirectoryError):
        return PanosError("is a directory, not a file", where, "give a file")
    if isinstance(exc, PermissionError):
        return PanosError("permission denied", where, "check the permissions or choose another path")
    if isinstance(exc, FileExistsError):
        return PanosError("already exists", where, "remove it or choose another path")
    return PanosError(exc.strerror or str(exc), where, "check the path and the disk")


def _validation_error(exc: BaseException) -> PanosError:
    errors = exc.errors()  # type: ignore[attr-defined]
    if errors and all(e.get("type") == "json_invalid" for e in errors):
        return PanosError(
            f"malformed JSON: {errors[0].get('msg', '')}", "JSON", "fix the file (it must be valid JSON)"
        )
    fields = [".".join(str(p) for p in e.get("loc", ())) or "(top level)" for e in errors]
    details = "; ".join(f"{f}: {e.get('msg', '')}" for f, e in zip(fields, errors, strict=True))
    title = getattr(exc, "title", "config")
    return PanosError(
        f"invalid {title} ({len(errors)} problem(s): {details})",
        ", ".join(fields),
        "fix the field(s) named (see docs or the shipped configs)",
    )


def _yaml_error(exc: BaseException) -> PanosError:
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    if mark is None:
        where = "YAML"
    elif str(mark.name).startswith("<"):  # parsed from a string: the caller names the file
        where = f"line {mark.line + 1}, column {mark.column + 1}"
    else:
        where = f"{mark.name}, line {mark.line + 1}, column {mark.column + 1}"
    return PanosError(f"malformed YAML: {problem}", where, "fix the file (it must be valid YAML)")


def check_device(device: str, option: str = "--device") -> None:
    """Refuse a device torch cannot use here (``cpu``, ``cuda``, ``cuda:N``), before any work.

    Raises:
        UsageError: not a device name.
        PanosError: CUDA asked for on a machine without it.
    """
    kind, _, index = device.partition(":")
    if kind not in {"cpu", "cuda"} or (index and not index.isdigit()) or (kind == "cpu" and index):
        raise UsageError(f"unknown device {device!r}", option, "give cpu, cuda or cuda:N")
    if kind == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise PanosError(
                "CUDA is not available on this machine", f"{option} {device}", "use --device cpu"
            )
        if index and int(index) >= torch.cuda.device_count():
            raise PanosError(
                f"no GPU {index} (this machine has {torch.cuda.device_count()})",
                f"{option} {device}",
                "use cuda:0",
            )


def check_model_path(model_path: str | None, option: str = "--model-path") -> None:
    """Refuse a local weights path that does not exist (a hub name, without a slash prefix, passes)."""
    if model_path is None:
        return
    looks_local = model_path.startswith((os.sep, ".", "~")) or os.sep + os.sep in model_path
    if looks_local and not Path(model_path).expanduser().is_dir():
        raise PanosError(
            "no such model directory",
            f"{option} {model_path}",
            "give a local `save_pretrained` directory or a hub name such as facebook/dinov2-small",
        )


def check_out_dir(
    path: str | os.PathLike[str], option: str = "--out", *, must_not_exist: bool = False
) -> Path:
    """Check, before any work, that a directory can be created or written at ``path``.

    Raises:
        OutputExistsError: ``path`` is a file (or exists at all, when ``must_not_exist``).
        PanosError: the nearest existing parent is not a writable directory.
    """
    target = Path(path)
    if target.exists() and not target.is_dir():
        raise OutputExistsError(
            "exists and is not a directory", f"{option} {target}", "give a new or existing directory"
        )
    if must_not_exist and target.exists():
        raise OutputExistsError("already exists", f"{option} {target}", "choose a new path or remove it")
    _check_writable(target if target.is_dir() else _nearest_existing(target), option, target)
    return target


def check_out_file(path: str | os.PathLike[str], option: str = "--out", *, overwrite: bool = False) -> Path:
    """Check, before any work, that a file can be written at ``path``.

    Raises:
        OutputExistsError: ``path`` is a directory, or an existing file and not ``overwrite``.
        PanosError: the nearest existing parent is not a writable directory.
    """
    target = Path(path)
    if target.is_dir():
        raise OutputExistsError("is a directory", f"{option} {target}", "give a file path")
    if target.exists() and not overwrite:
        raise OutputExistsError("already exists", f"{option} {target}", "choose a new path or remove it")
    _check_writable(_nearest_existing(target), option, target)
    return target


def _nearest_existing(path: Path) -> Path:
    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    return parent


def _check_writable(directory: Path, option: str, target: Path) -> None:
    if not directory.is_dir():
        raise PanosError(f"{directory} is not a directory", f"{option} {target}", "choose another path")
    # A real probe, not os.access: root passes every permission check, yet cannot write in /proc
    # or on a read-only mount.
    import tempfile

    try:
        probe = tempfile.mkdtemp(prefix=".panos-probe-", dir=directory)
    except OSError as exc:
        raise PanosError(
            f"cannot write in {directory} ({exc.strerror or exc})",
            f"{option} {target}",
            "choose a writable path",
        ) from None
    os.rmdir(probe)
