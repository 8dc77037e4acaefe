"""Bad input never passes silently (issue 13): one table of bad command lines, run through the real
``panos`` app, each asserting the exit status, no traceback, the named file/topic/field in the
message, and nothing half-written left behind (no ``.tmp`` file, no new directory).

The cases of other areas (ingest/metrics validation, evaluate configs, deployment sanity) are in
:data:`OTHER_HELPERS_CASES`, skipped until those changes land.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from tests.train.synthetic import make_synthetic_dataset
from typer.testing import CliRunner

from panos.cli import app
from panos.config import atomic_write_bytes, atomic_write_json, atomic_write_text
from panos.train.checkpoint import list_checkpoints
from panos.train.config import TrainConfig
from panos.train.loop import train

SRC = Path(__file__).resolve().parents[1] / "src"

TABLE_NAN = """method,payload_kg,FR,FL,HR,HL,HC,vibration_cost_cm
Spot's Inbuilt,0,10,10,10,10,10,5
PANOS,0,nan,5,5,5,5,4
"""


def tiny_config(**update: object) -> TrainConfig:
    """The smallest config that trains (patchstats tokens on 32 px images)."""
    base: dict[str, object] = {
        "backbone": {"name": "patchstats", "image_size": 32, "grid": 4},
        "epochs": 1,
        "batch_size": 32,
        "val_fraction": 0.34,
        "variant": {"variant": "panos", "attention_dim": 8, "mlp_hidden": 16},
        "loss": {"loss": "default", "neighbours": 8},
    }
    base.update(update)
    return TrainConfig.model_validate(base)


@pytest.fixture(scope="module")
def ws(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A workspace with a tiny dataset, a trained run, damaged copies and bad files (built once)."""
    root = tmp_path_factory.mktemp("badinput")
    ds = make_synthetic_dataset(root / "ds", payloads_kg=(0.0, 4.0), bags_per_payload=1, sequences_per_bag=30)
    (root / "cfg.json").write_text(tiny_config().model_dump_json())
    train(tiny_config(), [ds], root / "run", progress=False)
    shutil.copytree(root / "run", root / "corrupt_model")
    (root / "corrupt_model" / "model.safetensors").write_bytes(os.urandom(256))
    shutil.copytree(root / "run", root / "corrupt_config")
    (root / "corrupt_config" / "config.json").write_text('{"variant": ')
    (root / "no_ckpt").mkdir()
    shutil.copy(root / "run" / "config.json", root / "no_ckpt" / "config.json")
    (root / "notds").mkdir()
    (root / "notds" / "readme.txt").write_text("not a dataset\n")
    (root / "afile").write_text("a file\n")
    (root / "existing_dir").mkdir()
    (root / "bad.yaml").write_text("epochs: [1\n")
    (root / "bad.json").write_text("{epochs: 1")
    (root / "invalid.json").write_text('{"epochs": 0, "nope": 1}')
    (root / "empty.yaml").write_text("")
    (root / "null.yaml").write_text("null\n")
    (root / "unknown_course.yaml").write_text("courses: [moon]\n")
    (root / "nan.csv").write_text(TABLE_NAN)
    (root / "emptydir").mkdir()
    return root


@dataclass(frozen=True)
class Case:
    """One bad command line and what it must give."""

    id: str
    args: tuple[str, ...]
    """Arguments after ``panos``; ``{ws}`` is the workspace."""
    exit_code: int
    names: tuple[str, ...]
    """What the message must name (file, topic, field), case-insensitive; ``{ws}`` expanded."""


def c(id: str, args: str, exit_code: int, *names: str) -> Case:
    """A case from a space-separated command line."""
    return Case(id, tuple(args.split()), exit_code, names)


CASES: tuple[Case, ...] = (
    # features
    c("features-not-a-dataset", "features {ws}/notds", 1, "notds", "schema.json"),
    c("features-missing", "features {ws}/nowhere", 1, "nowhere"),
    c("features-file", "features {ws}/afile", 1, "afile"),
    c("features-bad-backbone", "features {ws}/ds --backbone nope", 2, "--backbone", "nope"),
    c("features-bad-device", "features {ws}/ds --device tpu", 2, "--device", "tpu"),
    c(
        "features-missing-weights",
        "features {ws}/ds --backbone dinov2 --model-path {ws}/nowhere",
        1,
        "nowhere",
    ),
    # export
    c("export-missing-run", "export {ws}/nowhere --onnx {ws}/h.onnx", 1, "nowhere"),
    c("export-to-directory", "export {ws}/run --onnx {ws}/existing_dir", 1, "--onnx", "existing_dir"),
    c("export-corrupt-model", "export {ws}/corrupt_model --onnx {ws}/h.onnx", 1, "model.safetensors"),
    c("export-not-a-run", "export {ws}/notds --onnx {ws}/h.onnx", 1, "notds", "config.json"),
    c("export-nan-tolerance", "export {ws}/run --onnx {ws}/h.onnx --tolerance nan", 2, "--tolerance"),
    # predict
    c("predict-corrupt-model", "predict {ws}/corrupt_model {ws}/ds", 1, "model.safetensors"),
    c("predict-corrupt-config", "predict {ws}/corrupt_config {ws}/ds", 1, "config.json"),
    c("predict-missing-run", "predict {ws}/nowhere {ws}/ds", 1, "nowhere"),
    c("predict-not-a-dataset", "predict {ws}/run {ws}/notds", 1, "notds"),
    c("predict-dataset-missing", "predict {ws}/run {ws}/nowhere", 1, "nowhere"),
    # train: run directories
    c("train-existing-run", "train {ws}/ds --out {ws}/run --config {ws}/cfg.json", 1, "--out", "--resume"),
    c(
        "train-resume-other-settings",
        "train {ws}/ds --out {ws}/run --config {ws}/cfg.json --resume --variant pca-vision",
        1,
        "variant",
        "config.json",
    ),
    c(
        "train-resume-other-dataset",
        "train {ws}/notds --out {ws}/run --config {ws}/cfg.json --resume",
        1,
        "notds",
    ),
    c("train-resume-nothing", "train {ws}/ds --out {ws}/fresh --config {ws}/cfg.json --resume", 1, "resume"),
    c(
        "train-resume-no-checkpoint",
        "train {ws}/ds --out {ws}/no_ckpt --config {ws}/cfg.json --resume",
        1,
        "checkpoint",
    ),
    c(
        "train-resume-and-overwrite",
        "train {ws}/ds --out {ws}/run --config {ws}/cfg.json --resume --overwrite",
        2,
        "--overwrite",
    ),
    c("train-out-is-file", "train {ws}/ds --out {ws}/afile --config {ws}/cfg.json", 1, "afile"),
    c("train-out-under-file", "train {ws}/ds --out {ws}/afile/run --config {ws}/cfg.json", 1, "afile"),
    c("train-out-not-a-run", "train {ws}/ds --out {ws}/notds --config {ws}/cfg.json --overwrite", 1, "notds"),
    c("train-out-unwritable", "train {ws}/ds --out /proc/panos-run --config {ws}/cfg.json", 1, "/proc"),
    # train: inputs
    c("train-not-a-dataset", "train {ws}/notds --out {ws}/fresh --config {ws}/cfg.json", 1, "notds"),
    c("train-missing-dataset", "train {ws}/nowhere --out {ws}/fresh", 1, "nowhere"),
    c("train-malformed-yaml", "train {ws}/ds --out {ws}/fresh --config {ws}/bad.yaml", 1, "bad.yaml", "line"),
    c("train-malformed-json", "train {ws}/ds --out {ws}/fresh --config {ws}/bad.json", 1, "bad.json", "json"),
    c(
        "train-invalid-fields",
        "train {ws}/ds --out {ws}/fresh --config {ws}/invalid.json",
        1,
        "invalid.json",
        "epochs",
        "nope",
    ),
    c("train-missing-config", "train {ws}/ds --out {ws}/fresh --config {ws}/none.yaml", 1, "none.yaml"),
    c("train-unknown-loss", "train {ws}/ds --out {ws}/fresh --loss nope", 2, "--loss", "nope"),
    c("train-unknown-variant", "train {ws}/ds --out {ws}/fresh --variant nope", 2, "--variant", "nope"),
    c("train-unknown-device", "train {ws}/ds --out {ws}/fresh --device tpu", 2, "--device", "tpu"),
    c("train-zero-epochs", "train {ws}/ds --out {ws}/fresh --epochs 0", 2, "--epochs"),
    c("train-dataset-twice", "train {ws}/ds {ws}/ds --out {ws}/fresh --config {ws}/cfg.json", 2, "twice"),
    c("train-config-is-dir", "train {ws}/ds --out {ws}/fresh --config {ws}/notds", 1, "notds"),
    c(
        "train-missing-weights",
        "train {ws}/ds --out {ws}/fresh --backbone dinov2 --model-path {ws}/nowhere",
        1,
        "--model-path",
    ),
    # sim run / collect: checked before any simulation
    c("sim-run-unknown-course", "sim run --out {ws}/s --course moon --controller constant:0.5", 2, "moon"),
    c("sim-collect-unknown-course", "sim collect --out {ws}/b --course moon --duration 1", 2, "moon"),
    c(
        "sim-run-schedule-length",
        "sim run --out {ws}/s --course test --controller schedule:0.5,0.5",
        2,
        "schedule",
        "patches",
    ),
    c("sim-run-out-file", "sim run --out {ws}/afile --course test --controller constant:0.5", 1, "afile"),
    c(
        "sim-run-out-unwritable",
        "sim run --out /proc/panos-x --course test --controller constant:0.5",
        1,
        "/proc",
    ),
    c("sim-run-constant-inf", "sim run --out {ws}/s --course test --controller constant:inf", 2, "inf"),
    c("sim-run-constant-nan", "sim run --out {ws}/s --course test --controller constant:nan", 2, "nan"),
    c("sim-run-constant-negative", "sim run --out {ws}/s --course test --controller constant:-1", 2, "-1"),
    c("sim-run-constant-too-fast", "sim run --out {ws}/s --course test --controller constant:3", 2, "1.5"),
    c("sim-run-schedule-inf", "sim run --out {ws}/s --course test --controller schedule:1,1,inf,1", 2, "inf"),
    c("sim-run-bad-kind", "sim run --out {ws}/s --course test --controller fast:1", 2, "fast"),
    c("sim-run-bad-spec", "sim run --out {ws}/s --course test --controller constant", 2, "--controller"),
    c(
        "sim-run-model-missing",
        "sim run --out {ws}/s --course test --controller model:{ws}/nowhere",
        1,
        "nowhere",
    ),
    c(
        "sim-run-model-not-a-run",
        "sim run --out {ws}/s --course test --controller model:{ws}/ds",
        1,
        "config.json",
    ),
    c(
        "sim-run-model-corrupt",
        "sim run --out {ws}/s --course test --controller model:{ws}/corrupt_model",
        1,
        "model.safetensors",
    ),
    c(
        "sim-run-payload-nan",
        "sim run --out {ws}/s --course test --controller constant:0.5 --payload-kg nan",
        2,
    ),
    c("sim-collect-out-file", "sim collect --out {ws}/afile --course test --duration 1", 1, "afile"),
    c(
        "sim-collect-out-exists",
        "sim collect --out {ws}/existing_dir --course test --duration 1",
        1,
        "existing_dir",
    ),
    c(
        "sim-collect-speed-range",
        "sim collect --out {ws}/b --course test --speed-range 1 0.5",
        2,
        "--speed-range",
    ),
    c("sim-collect-duration-inf", "sim collect --out {ws}/b --course test --duration inf", 2, "--duration"),
    # data and metrics (their own checks; here through the common path)
    c("ingest-out-file", "ingest {ws}/notds --preset sim --out {ws}/afile", 1, "--out", "afile"),
    c("ingest-out-unwritable", "ingest {ws}/notds --preset sim --out /proc/panos-ds", 1, "/proc"),
    c("inspect-missing", "inspect {ws}/nowhere", 1, "nowhere"),
    c("inspect-file", "inspect {ws}/afile", 1, "afile"),
    c("metrics-compare-missing", "metrics compare {ws}/none.csv --method PANOS", 1, "none.csv"),
    c("metrics-compare-not-csv", "metrics compare {ws}/notds --method PANOS", 1, "notds"),
    # the command line itself
    c("unknown-command", "fly", 2, "fly"),
    c("unknown-option", "train {ws}/ds --out {ws}/fresh --colour", 2, "--colour"),
)

#: Cases whose fix belongs to another helper's branch: skipped until the lead merges it.
OTHER_HELPERS_CASES: tuple[tuple[Case, str], ...] = (
    (
        c(
            "ingest-payload-nan",
            "ingest {ws}/afile --preset sim --out {ws}/dsn --payload-kg nan",
            2,
            "--payload-kg",
        ),
        "fieldlogs",
    ),
    (
        c(
            "ingest-payload-negative",
            "ingest {ws}/afile --preset sim --out {ws}/dsn --payload-kg -5",
            2,
            "--payload-kg",
        ),
        "fieldlogs",
    ),
    (
        c(
            "ingest-missing-bag-leaves-nothing",
            "ingest {ws}/nowhere.bag --preset sim --out {ws}/dsn",
            1,
            "nowhere",
        ),
        "fieldlogs",
    ),
    (c("ingest-empty-dir", "ingest {ws}/emptydir --preset sim --out {ws}/dsn", 1, "emptydir"), "fieldlogs"),
    (c("inspect-not-a-dataset", "inspect {ws}/notds", 1, "notds", "dataset"), "fieldlogs"),
    (
        c("metrics-compare-nan-cell", "metrics compare {ws}/nan.csv --method PANOS", 1, "nan.csv", "FR"),
        "fieldlogs",
    ),
    (c("evaluate-empty-config", "evaluate --out {ws}/ev --config {ws}/empty.yaml", 1, "empty.yaml"), "eval"),
    (c("evaluate-null-config", "evaluate --out {ws}/ev --config {ws}/null.yaml", 1, "null.yaml"), "eval"),
    (c("evaluate-malformed-yaml", "evaluate --out {ws}/ev --config {ws}/bad.yaml", 1, "bad.yaml"), "eval"),
    (
        c("evaluate-unknown-course", "evaluate --out {ws}/ev --config {ws}/unknown_course.yaml", 1, "moon"),
        "eval",
    ),
    (c("evaluate-out-file", "evaluate --out {ws}/afile --demo", 1, "afile"), "eval"),
    (
        c("evaluate-report-nothing", "evaluate --out {ws}/never-run --demo --report-only", 1, "never-run"),
        "eval",
    ),
    (
        c(
            "evaluate-plan-and-report",
            "evaluate --out {ws}/ev --demo --plan --report-only",
            2,
            "--report-only",
        ),
        "eval",
    ),
    (
        c(
            "sim-run-spot-model",
            "sim run --out {ws}/s --course test --controller model:{ws}/spot_run",
            1,
            "spot",
        ),
        "robot",
    ),
)

#: Areas whose fixes have not landed on this branch yet (their cases are skipped, not dropped).
PENDING_OWNERS: frozenset[str] = frozenset()

runner = CliRunner()


def _snapshot(root: Path) -> tuple[set[Path], set[Path]]:
    """Directories and files under ``root``."""
    paths = list(root.rglob("*"))
    return {p for p in paths if p.is_dir()}, {p for p in paths if p.is_file()}


def _check(case: Case, ws: Path) -> None:
    args = [a.replace("{ws}", str(ws)) for a in case.args]
    dirs, files = _snapshot(ws)
    result = runner.invoke(app, args)
    output = result.output
    assert result.exit_code == case.exit_code, f"{case.id}: exit {result.exit_code}\n{output}"
    assert "Traceback" not in output, output
    assert not isinstance(result.exception, Exception) or isinstance(result.exception, SystemExit), repr(
        result.exception
    )
    for name in case.names:
        assert name.replace("{ws}", str(ws)).lower() in output.lower(), (
            f"{case.id}: {name!r} not in\n{output}"
        )
    if case.exit_code == 1:  # our own refusals: one `error:` line on stderr
        lines = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
        assert len(lines) == 1, result.stderr
    new_dirs, new_files = _snapshot(ws)
    assert new_dirs <= dirs, f"{case.id} left new directories: {sorted(new_dirs - dirs)}"
    assert not {p for p in new_files - files if p.name.endswith(".tmp")}, f"{case.id} left .tmp files"
    assert not (new_files - files), f"{case.id} left new files: {sorted(new_files - files)}"


@pytest.mark.parametrize("case", CASES, ids=[case.id for case in CASES])
def test_bad_input_is_refused(case: Case, ws: Path) -> None:
    _check(case, ws)


@pytest.mark.parametrize(
    "case",
    [
        pytest.param(case, marks=pytest.mark.skip(reason=f"lands with {owner}"))
        if owner in PENDING_OWNERS
        else case
        for case, owner in OTHER_HELPERS_CASES
    ],
    ids=[case.id for case, _ in OTHER_HELPERS_CASES],
)
def test_bad_input_of_other_areas(case: Case, ws: Path) -> None:
    if case.id == "sim-run-spot-model" and not (ws / "spot_run").exists():
        _spot_run(ws)
    _check(case, ws)


def _spot_run(ws: Path) -> None:
    """A run whose dataset says it comes from a Spot (preset ``spot_ros1``)."""
    spot = make_synthetic_dataset(ws / "spot_ds", bags_per_payload=1, sequences_per_bag=20)
    schema = json.loads((spot / "schema.json").read_text())
    schema.update(preset="spot_ros1", robot="spot")
    (spot / "schema.json").write_text(json.dumps(schema))
    train(tiny_config(), [spot], ws / "spot_run", progress=False)


# -- runs: --resume / --overwrite / --resume-or-start ---------------------------------------------


def _train(ws: Path, out: Path, *extra: str) -> tuple[int, str]:
    result = runner.invoke(
        app, ["train", str(ws / "ds"), "--out", str(out), "--config", str(ws / "cfg.json"), *extra]
    )
    return result.exit_code, result.output


def test_resume_says_where_it_continues_and_overwrite_clears(ws: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    code, output = _train(ws, out, "--epochs", "2")
    assert code == 0, output
    assert [p.name for p in list_checkpoints(out / "checkpoints")] == [
        "ckpt-00001.safetensors",
        "ckpt-00002.safetensors",
    ]

    code, output = _train(ws, out, "--epochs", "3", "--resume")  # more epochs: allowed on resume
    assert code == 0, output
    assert "from epoch 2 of 3" in output and "ckpt-00002.safetensors" in output
    rows = (out / "metrics.csv").read_text().splitlines()[1:]
    assert [float(r.split(",")[0]) for r in rows] == [1.0, 2.0, 3.0]

    code, output = _train(ws, out, "--epochs", "2", "--resume")  # would not undo epoch 3
    assert code == 1 and "epoch 3" in output and "--epochs 2" in output, output

    code, output = _train(ws, out, "--overwrite")  # 1 epoch: the old checkpoints and rows go
    assert code == 0, output
    assert [p.name for p in list_checkpoints(out / "checkpoints")] == ["ckpt-00001.safetensors"]
    rows = (out / "metrics.csv").read_text().splitlines()[1:]
    assert [float(r.split(",")[0]) for r in rows] == [1.0]


def test_resume_or_start_starts_a_new_run(ws: Path, tmp_path: Path) -> None:
    code, output = _train(ws, tmp_path / "new", "--resume-or-start")
    assert code == 0, output
    assert "starting a new run" in output and (tmp_path / "new" / "model.safetensors").is_file()


# -- the error path itself ---------------------------------------------------------------------------


def _panos(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    full_env = {**os.environ, "PYTHONPATH": str(SRC), **(env or {})}
    if env is None:
        full_env.pop("PANOS_DEBUG", None)
    return subprocess.run(
        [sys.executable, "-m", "panos.cli", *args], capture_output=True, text=True, env=full_env, timeout=120
    )


def test_real_exit_codes_and_one_stderr_line(ws: Path) -> None:
    done = _panos("features", str(ws / "notds"))
    assert done.returncode == 1 and done.stdout == ""
    hint = "give a dataset written by `panos ingest`"
    assert done.stderr.strip().splitlines() == [
        f"error: not a PANOS dataset (no schema.json) ({ws / 'notds'}): {hint}"
    ]
    done = _panos("sim", "run", "--out", str(ws / "s"), "--course", "test", "--controller", "constant:inf")
    assert done.returncode == 2 and "Traceback" not in done.stderr and "--controller" in done.stderr
    assert not (ws / "s").exists()


def test_debug_shows_the_traceback(ws: Path) -> None:
    done = _panos("--debug", "features", str(ws / "notds"))
    assert done.returncode == 1 and "Traceback" in done.stderr and "PanosError" in done.stderr
    done = _panos("features", str(ws / "notds"), env={"PANOS_DEBUG": "1"})
    assert done.returncode == 1 and "Traceback" in done.stderr


def test_unexpected_errors_are_one_line_too(monkeypatch: pytest.MonkeyPatch, ws: Path) -> None:
    import panos.features.backbones as backbones

    def broken(*args: object, **kwargs: object) -> None:
        raise AttributeError("a bug")

    monkeypatch.delenv("PANOS_DEBUG", raising=False)
    monkeypatch.setattr(backbones, "load_backbone", broken)
    result = runner.invoke(app, ["features", str(ws / "ds")])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert "unexpected AttributeError: a bug" in result.stderr and "--debug" in result.stderr


def test_import_is_cheap() -> None:
    code = (
        "import sys, panos.cli; heavy = [m for m in ('torch', 'transformers', 'mujoco', 'matplotlib', "
        "'onnxruntime', 'pyarrow', 'rosbags') if m in sys.modules]; print(heavy)"
    )
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(SRC)},
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


# -- files keep the user's umask ----------------------------------------------------------------------


@pytest.mark.parametrize("umask", [0o002, 0o022, 0o027, 0o077])
def test_atomic_writes_keep_the_umask(tmp_path: Path, umask: int) -> None:
    old = os.umask(umask)
    try:
        paths = [
            atomic_write_bytes(tmp_path / "a.bin", b"x"),
            atomic_write_text(tmp_path / "sub" / "b.txt", "x"),
            atomic_write_json(tmp_path / "c.json", {"a": 1}),
        ]
        plain = tmp_path / "plain.txt"
        plain.write_text("x")
    finally:
        os.umask(old)
    want = 0o666 & ~umask
    assert (plain.stat().st_mode & 0o777) == want
    for path in paths:
        assert (path.stat().st_mode & 0o777) == want, (path, oct(path.stat().st_mode))
    assert not list(tmp_path.rglob("*.tmp"))
