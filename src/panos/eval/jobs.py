"""Jobs of the benchmark: picklable descriptions of one run, one bag, one training, and their workers.

Each run writes ``runs/<method>/<course>/<payload>kg/seed<seed>/`` (calibration runs under
``calibration/``): ``profile.json`` (command along the course), ``controller.json`` and last
``metrics.json``, atomically: a run whose ``metrics.json`` exists with the same identity is done and
never redone (the benchmark is resumable).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from panos.config import atomic_write_json, json_safe
from panos.eval.methods import TRAINING_HAZARD, TRAININGS, Method
from panos.sim.controllers import single_thread


@dataclass(frozen=True)
class RunJob:
    """One closed-loop simulator run.

    Attributes:
        method: method name.
        controller: the simulator controller spec (``constant:V``, ``schedule:…``) or ``model``.
        course: course name.
        payload_kg: payload.
        seed: seed.
        out_dir: the run directory.
        root: the report directory (the run identity names the model run relative to it).
        role: ``evaluation``, or ``calibration`` (a sweep run that feeds the references).
        model_run: trained run directory for ``model``.
        caution: regulator caution for ``model``.
        regulator: regulator overrides for ``model``.
        sim: ``run_course`` keyword overrides (a load-change scenario's ``payload_schedule`` too).
        trained_payloads_kg: payloads of the model's training data.
        freeze_payload_after_s: for ``model``: hold the payload estimate after this many seconds
            (``panos-frozen``).
        scenario: the load-change scenario the run belongs to (``pickup``, ``drop``; None: a
            constant-payload run); written into the row as ``scenario``.
    """

    method: str
    controller: str
    course: str
    payload_kg: float
    seed: int
    out_dir: str
    root: str = ""
    role: str = "evaluation"
    model_run: str | None = None
    caution: float | None = None
    regulator: dict[str, Any] = field(default_factory=dict)
    sim: dict[str, Any] = field(default_factory=dict)
    trained_payloads_kg: tuple[float, ...] | None = None
    freeze_payload_after_s: float | None = None
    scenario: str | None = None

    @property
    def identity(self) -> dict[str, Any]:
        """What makes a finished run reusable: same controller, caution and settings.

        For model runs the *resolved* regulator settings count (defaults included), so changing a
        default limit in the code redoes the runs it affects. The model run is named relative to the
        report directory, so a moved report stays resumable.
        """
        regulator: dict[str, Any] = self.regulator
        if self.controller == "model":
            from panos.runtime.regulator import regulator_config

            regulator = regulator_config(self.caution, **self.regulator).model_dump()
        identity = {
            "controller": self.controller,
            "model_run": _relative(self.model_run, self.root) if self.model_run else None,
            "caution": self.caution,
            "regulator": regulator,
            "sim": self.sim,
        }
        if self.freeze_payload_after_s is not None:  # only its runs carry the key: others stay valid
            identity["freeze_payload_after_s"] = self.freeze_payload_after_s
        from panos.sim.falls import FALL_RULES_VERSION

        # runs judged by other fall rules are other runs (a dip under f1 ended a run that f2 walks on)
        identity["fall_rules"] = FALL_RULES_VERSION
        if self.sim.get("stall_recovery", True) is not False:
            from panos.sim.recovery import RECOVERY_VERSION

            # runs made before the robot's stall recovery existed are not reusable with it on
            identity["stall_recovery"] = RECOVERY_VERSION
        if self.model_run:
            # the weights, not only their folder: a model retrained in place redoes its runs (a key
            # only model runs carry, so the other runs' stored identities stay valid)
            identity["model_sha256"] = weights_digest(self.model_run)
        return identity


def model_job(
    method: Method, model_runs: Mapping[str, Path], regulator: dict[str, Any], **base: Any
) -> RunJob:
    """The run of a trained method: its model run, caution, regulator settings and freeze option
    (``base``: course, payload, seed, out_dir and the other :class:`RunJob` fields)."""
    from panos.eval.training import trained_payloads

    assert method.training is not None
    run = model_runs[method.training]
    return RunJob(
        method.name,
        "model",
        model_run=str(run),
        caution=method.caution,
        regulator=regulator,
        trained_payloads_kg=trained_payloads(run),
        freeze_payload_after_s=method.freeze_payload_after_s,
        **base,
    )


def weights_digest(model_run: str) -> str | None:
    """SHA-256 of a trained run's ``model.safetensors`` (None before it exists)."""
    path = Path(model_run) / "model.safetensors"
    try:
        stat = path.stat()
    except OSError:
        return None
    return _digest(str(path), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=64)
def _digest(path: str, mtime_ns: int, size: int) -> str:
    # keyed on mtime and size too, so a file rewritten in place is hashed again
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _relative(path: str, root: str) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path(root).resolve())) if root else path
    except ValueError:
        return path


def run_dir_for(
    root: Path, method: str, course: str, payload_kg: float, seed: int, role: str = "evaluation"
) -> Path:
    """``runs/<method>/<course>/<payload>kg/seed<seed>`` (``:`` and ``@`` made path-safe);
    calibration runs under ``calibration/<method>/…``."""
    safe = method.replace(":", "_").replace("@", "_c")
    top = root / ("calibration" if role == "calibration" else "runs")
    return top / safe / course / f"{payload_kg:g}kg" / f"seed{seed}"


def json_roundtrip(obj: Any) -> Any:
    """``obj`` as it reads back from the atomic JSON writer (tuples → lists, non-finite → None)."""
    return json.loads(json.dumps(json_safe(obj), default=str))


def finished_row(job: RunJob) -> dict[str, Any] | None:
    """The stored result of ``job`` if it ran to the end with the same identity, else None."""
    path = Path(job.out_dir) / "metrics.json"
    if not path.is_file():
        return None
    try:
        row = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(row, dict) or row.get("run_identity") != json_roundtrip(job.identity):
        return None
    return row


class ProfileRecorder:
    """Wraps a controller and keeps (t, x, command) at 10 Hz for the speed-profile plot."""

    def __init__(self, inner: Any, every: int = 5) -> None:
        self.inner = inner
        self.needs_camera = bool(getattr(inner, "needs_camera", False))
        # The simulator's optional extension: built-in controllers need no ROS messages.
        self.needs_messages = bool(getattr(inner, "needs_messages", True))
        self.every = every
        self.t: list[float] = []
        self.x: list[float] = []
        self.v: list[float] = []
        self._k = 0

    @property
    def payload_estimate_kg(self) -> float | None:
        """The inner controller's latest payload estimate (the simulator logs it per tick)."""
        return getattr(self.inner, "payload_estimate_kg", None)

    #: What the simulator asks a controller for beyond ``command``, passed through when the inner
    #: controller has it (and absent when it has not: the runner tests with ``hasattr``).
    _PASSED_THROUGH = frozenset(
        {"topics", "payload_estimate_run_mean_kg", "predicted_fall_prob", "fall_cost_s"}
    )

    def __getattr__(self, name: str) -> Any:
        if name in ProfileRecorder._PASSED_THROUGH:
            return getattr(self.inner, name)
        raise AttributeError(name)

    def reset(self, course: Any) -> None:
        self.inner.reset(course)
        self.t, self.x, self.v, self._k = [], [], [], 0

    def command(self, obs: Any) -> float:
        v = float(self.inner.command(obs))
        if self._k % self.every == 0:
            self.t.append(round(float(obs.t_s), 3))
            self.x.append(round(float(obs.x_m), 3))
            self.v.append(round(v, 4))
        self._k += 1
        return v

    def profile(self) -> dict[str, list[float]]:
        return {"t_s": self.t, "x_m": self.x, "command_mps": self.v}

    def __repr__(self) -> str:  # the simulator records repr(controller) as the run's spec
        return repr(self.inner)


def add_patch_commands(per_patch: Any, profile: dict[str, list[float]]) -> None:
    """Give each ``per_patch`` entry without one a ``mean_command_mps`` from the recorded profile."""
    if not isinstance(per_patch, list):
        return
    xs, vs = profile["x_m"], profile["command_mps"]
    for p in per_patch:
        if not isinstance(p, dict) or p.get("mean_command_mps") is not None:
            continue
        lo, hi = p.get("x_start"), p.get("x_end")
        if lo is None or hi is None:
            continue
        inside = [v for x, v in zip(xs, vs, strict=False) if lo <= x < hi and math.isfinite(v)]
        p["mean_command_mps"] = round(sum(inside) / len(inside), 4) if inside else None


def _build_controller(job: RunJob) -> Any:
    if job.controller == "model":
        from panos.runtime import make_model_controller

        assert job.model_run is not None
        return make_model_controller(
            job.model_run,
            caution=job.caution,
            freeze_payload_after_s=job.freeze_payload_after_s,
            **job.regulator,
        )
    from panos.sim.controllers import parse_controller

    return parse_controller(job.controller)


def execute_run(job: RunJob) -> dict[str, Any]:
    """Run one job in this process and store its files; returns the result row."""
    single_thread()
    from panos.sim.runner import run_course

    out = Path(job.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    controller = _build_controller(job)
    recorder = ProfileRecorder(controller)
    t0 = time.perf_counter()
    sim_kwargs = {"plot": False, **job.sim}  # a plot per run costs more than a short run
    metrics = run_course(
        course=job.course,
        controller=recorder,
        payload_kg=job.payload_kg,
        seed=job.seed,
        out_dir=out / "sim",
        **sim_kwargs,
    )
    wall = time.perf_counter() - t0
    profile = recorder.profile()
    atomic_write_json(out / "profile.json", profile)
    ctrl_info: dict[str, Any] = {"controller": job.controller, "method": job.method}
    if hasattr(controller, "summary"):
        ctrl_info.update(controller.summary())
    atomic_write_json(out / "controller.json", ctrl_info)
    row: dict[str, Any] = {
        **dict(metrics),
        "method": job.method,
        "course": job.course,
        "payload_kg": job.payload_kg,
        "seed": job.seed,
        "role": job.role,
        "controller": f"model:{job.model_run}" if job.model_run else job.controller,
        "wall_s": wall,
        "run_dir": str(out),
        "run_identity": job.identity,
    }
    if job.scenario is not None:
        row["scenario"] = job.scenario
        # the simulator writes both for a scheduled run; kept for a stand-in that does not
        row.setdefault("payload_schedule", [list(c) for c in job.sim.get("payload_schedule", ())])
        row.setdefault("payload_follow_s", None)
    add_patch_commands(row.get("per_patch"), profile)
    if job.controller == "model":
        row["trained_payloads_kg"] = list(job.trained_payloads_kg or ())
        row["caution"] = job.caution
        row["interventions"] = ctrl_info.get("interventions", 0)
        row["intervention_fraction"] = ctrl_info.get("intervention_fraction", 0.0)
        for key in ("mean_predicted_mps", "mean_confidence", "mean_request_mps", "payload_estimate_kg"):
            if key in ctrl_info or key != "payload_estimate_kg":
                row.setdefault(key, ctrl_info.get(key))
    atomic_write_json(out / "metrics.json", row)  # last: its presence marks the run as done
    if hasattr(controller, "close"):
        controller.close()
    return json_roundtrip(row)  # type: ignore[no-any-return]


# --------------------------------------------------------------------------------------------
# Training pipeline jobs (collect → ingest → features → train)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CollectJob:
    """One teleop bag of a simulator collection plan.

    Attributes:
        bag_dir: where the bag goes (its name is the plan's bag name).
        spec: the bag's ``panos.sim.plan.BagSpec`` as JSON (course, payload, seed, operator, ...).
    """

    bag_dir: str
    spec: dict[str, Any] = field(default_factory=dict)


def execute_collect(job: CollectJob) -> str:
    """Record one teleop bag with the simulator (``<bag>.done`` marks it complete; done bags are kept)."""
    single_thread()
    from panos.sim.plan import BagSpec, record_bag

    bag = Path(job.bag_dir)
    return record_bag(BagSpec.model_validate(job.spec), bag.parent)


@dataclass(frozen=True)
class TrainJob:
    """One training run of a model method."""

    training: str
    dataset: str
    out_dir: str
    config: dict[str, Any]
    threads: int = 1


def execute_train(job: TrainJob) -> str:
    """Train one variant into ``out_dir`` (resuming a checkpointed run)."""
    os.environ.setdefault("OMP_NUM_THREADS", str(job.threads))
    import torch

    from panos.train.config import TrainConfig
    from panos.train.loop import train

    torch.set_num_threads(job.threads)
    config = TrainConfig.model_validate(job.config)
    out = Path(job.out_dir)
    resume = (out / "checkpoints").is_dir() and any((out / "checkpoints").iterdir())
    train(config, [job.dataset], out, resume=resume, progress=False)
    return str(out)


def train_config_for(training: str, settings: Any, fall_budget: float | None = None) -> dict[str, Any]:
    """``TrainConfig`` fields of one model method.

    Args:
        training: key of :data:`TRAININGS`.
        settings: the config's ``TrainSettings``.
        fall_budget: the benchmark's course fall budget: the training's ``hazard.fall_budget`` (one
            setting from the benchmark config to the fit; it sets the default price of a fall).
    """
    variant, loss = TRAININGS[training]
    cfg: dict[str, Any] = {
        "variant": {"variant": variant},
        "loss": {"loss": loss},
        "backbone": {"name": settings.backbone, "image_size": settings.backbone_image_size},
        "epochs": settings.epochs,
        "batch_size": settings.batch_size,
        **settings.extra,
    }
    hazard = {**dict(cfg.get("hazard") or {}), **TRAINING_HAZARD.get(training, {})}
    if fall_budget is not None:
        hazard["fall_budget"] = fall_budget
    if hazard:
        cfg["hazard"] = hazard
    return cfg
