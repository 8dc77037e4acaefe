"""``panos evaluate``: the closed-loop benchmark, from nothing to the report, in one resumable command.

Stages (each skips what a previous, interrupted call already finished):

1. **Train** the model methods whose run is missing, inside the report directory: teleop bags in the
   simulator (``panos.sim.collect``) for the training payloads → ``panos.data.ingest`` → visual
   tokens (``panos.features``) → ``panos.train.train`` per variant (``train/models/<variant>``).
2. **Sweep and models**: every constant speed of the sweep and every model method on the same
   courses × evaluation payloads × seeds, in parallel (``ProcessPoolExecutor``, spawn context).
3. **Terrain oracle**: its per-patch schedule is derived from the sweep's per-patch results, then run
   on the same cells. (``oracle`` needs no runs: it is read off the sweep by the report.)
4. **Report**: ``results.json``, ``results.csv``, ``report.md``, ``targets.md``, ``pareto.png``,
   ``speed_profiles.png`` (:mod:`panos.eval.report`).

Each run writes ``runs/<method>/<course>/<payload>kg/seed<seed>/``: ``profile.json`` (command along
the course), ``controller.json`` (controller settings and, for the regulator, its interventions)
and last ``metrics.json``, atomically: a run whose ``metrics.json`` exists with the same controller
is done and never redone.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from importlib import resources
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from panos.config import atomic_write_json, atomic_write_text, json_safe, load_config, save_config
from panos.eval import report as rp
from panos.metrics.stability import mean_of

# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------

#: Trained model methods → (model variant, loss) of the training run they use.
TRAININGS: dict[str, tuple[str, str]] = {
    "panos": ("panos", "default"),
    "panos-paper": ("panos", "paper"),
    "extero-only": ("extero-only", "default"),
    "pca-vision": ("pca-vision", "default"),
}

DEFAULT_METHODS: tuple[str, ...] = (
    "oracle",
    "oracle-terrain",
    "extero-only",
    "pca-vision",
    "panos-paper",
    "panos",
    "panos-careful",
)


class CollectSettings(BaseModel):
    """Teleop-style data collection in the simulator for training.

    Attributes:
        courses: courses driven while collecting (their stone layouts are drawn from ``seed``,
            never from the evaluation seeds).
        payloads_kg: training payloads (every evaluation payload not listed here is *unseen*).
        bags_per_payload: bags per payload and course.
        duration_s: simulated seconds per bag.
        speed_range_mps: the random operator commands are drawn from this range.
        seed: first collection seed (bag k uses ``seed + k``).
    """

    model_config = ConfigDict(extra="forbid")

    courses: list[str] = Field(default_factory=lambda: ["mixed"])
    payloads_kg: list[float] = Field(default_factory=lambda: [0.0, 3.0])
    bags_per_payload: int = Field(default=2, ge=1)
    duration_s: float = Field(default=90.0, gt=0)
    speed_range_mps: tuple[float, float] = (0.3, 1.2)
    seed: int = 1000


class TrainSettings(BaseModel):
    """Training of the model methods (fields of ``panos.train.config.TrainConfig``).

    Attributes:
        epochs: training epochs.
        batch_size: sequences per batch.
        backbone: visual backbone (``patchstats``: offline, no download).
        backbone_image_size: side of the images fed to the backbone.
        extra: further ``TrainConfig`` fields, passed as they are.
    """

    model_config = ConfigDict(extra="forbid")

    epochs: int = Field(default=30, ge=1)
    batch_size: int = Field(default=256, ge=2)
    backbone: str = "patchstats"
    backbone_image_size: int = Field(default=224, ge=16)
    extra: dict[str, Any] = Field(default_factory=dict)


class EvaluateConfig(BaseModel):
    """The benchmark: what is run, where and how often (saved as ``REPORT_DIR/config.json``).

    Attributes:
        name: label of the benchmark in the report.
        courses: evaluation courses.
        payloads_kg: evaluation payloads (include ones absent from ``collect.payloads_kg``).
        seeds: evaluation seeds (every course × payload × method uses all of them).
        sweep_speeds_mps: constant speeds run as ``constant:V`` (always includes the nominal).
        nominal_speed_mps: the operator's nominal speed (``constant:1.0``, the paper's "inbuilt").
        methods: further methods (see :func:`parse_method`).
        caution: caution of every model method except ``panos-careful``.
        careful_caution: caution of ``panos-careful`` (the highest level).
        caution_levels: extra ``panos@C`` methods, one per level (a caution sweep).
        regulator: overrides of the regulator/safety settings for all model methods.
        sim: keyword overrides passed to the simulator's ``run_course``.
        collect: training data collection.
        train: training settings.
        jobs: parallel worker processes (None: every core).
    """

    model_config = ConfigDict(extra="forbid")

    name: str = "full"
    courses: list[str] = Field(default_factory=lambda: ["mixed"])
    payloads_kg: list[float] = Field(default_factory=lambda: [0.0, 3.0, 4.5])
    seeds: list[int] = Field(default_factory=lambda: list(range(8)))
    sweep_speeds_mps: list[float] = Field(default_factory=lambda: [0.3, 0.45, 0.6, 0.75, 0.9, 1.0, 1.2])
    nominal_speed_mps: float = Field(default=1.0, gt=0)
    methods: list[str] = Field(default_factory=lambda: list(DEFAULT_METHODS))
    caution: float = Field(default=0.25, ge=0.0, le=1.0)
    careful_caution: float = Field(default=1.0, ge=0.0, le=1.0)
    caution_levels: list[float] = Field(default_factory=list)
    regulator: dict[str, Any] = Field(default_factory=dict)
    sim: dict[str, Any] = Field(default_factory=dict)
    collect: CollectSettings = Field(default_factory=CollectSettings)
    train: TrainSettings = Field(default_factory=TrainSettings)
    jobs: int | None = Field(default=None, ge=1)

    @field_validator("courses", "seeds", "payloads_kg")
    @classmethod
    def _non_empty(cls, value: list[Any]) -> list[Any]:
        if not value:
            raise ValueError("must not be empty")
        return value

    @model_validator(mode="after")
    def _check(self) -> EvaluateConfig:
        for name in self.methods:
            parse_method(name, self)
        if self.nominal_speed_mps not in self.sweep_speeds_mps:
            self.sweep_speeds_mps = sorted({*self.sweep_speeds_mps, self.nominal_speed_mps})
        for level in self.caution_levels:
            if not 0.0 <= level <= 1.0:
                raise ValueError(f"caution level {level} outside [0, 1]")
        return self

    @property
    def unseen_payloads_kg(self) -> list[float]:
        """Evaluation payloads never seen in training."""
        return sorted(p for p in self.payloads_kg if p not in self.collect.payloads_kg)


def shipped_config_path(name: str) -> Path:
    """Path of a shipped config (``demo`` or ``full``) inside the installed package."""
    path = Path(str(resources.files("panos") / "configs" / f"{name}.yaml"))
    if not path.is_file():
        raise FileNotFoundError(f"no shipped config {name!r} at {path}")
    return path


def load_evaluate_config(path: str | Path | None = None, demo: bool = False) -> EvaluateConfig:
    """The config from ``path`` (YAML or JSON), else the shipped ``demo`` or ``full`` one."""
    if path is None:
        path = shipped_config_path("demo" if demo else "full")
    return load_config(EvaluateConfig, path)


# --------------------------------------------------------------------------------------------
# Methods
# --------------------------------------------------------------------------------------------

MethodKind = Literal["constant", "oracle", "oracle-terrain", "model"]


@dataclass(frozen=True)
class Method:
    """A parsed method name.

    Attributes:
        name: as written in the report.
        kind: how it is run.
        speed_mps: for ``constant``.
        training: key of :data:`TRAININGS` for ``model``.
        caution: regulator caution for ``model``.
    """

    name: str
    kind: MethodKind
    speed_mps: float | None = None
    training: str | None = None
    caution: float | None = None


def parse_method(name: str, config: EvaluateConfig | None = None) -> Method:
    """Parse a method name (explicitly; nothing is looked up by reflection).

    Accepted: ``constant:V``, ``oracle``, ``oracle-terrain``, ``panos``, ``panos-paper``,
    ``extero-only``, ``pca-vision`` (each at the config's ``caution``), ``panos-careful``
    (``careful_caution``) and ``panos@C`` (the default-loss model at caution ``C``).

    Raises:
        ValueError: an unknown or malformed name.
    """
    caution = config.caution if config is not None else 0.25
    careful = config.careful_caution if config is not None else 1.0
    if name.startswith("constant:"):
        try:
            speed = float(name.split(":", 1)[1])
        except ValueError:
            raise ValueError(f"bad constant speed in {name!r}") from None
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"constant speed must be positive: {name!r}")
        return Method(rp.constant_method(speed), "constant", speed_mps=speed)
    if name in (rp.ORACLE, rp.ORACLE_TERRAIN):
        return Method(name, "oracle" if name == rp.ORACLE else "oracle-terrain")
    if name == rp.PANOS_CAREFUL:
        return Method(name, "model", training="panos", caution=careful)
    if name.startswith("panos@"):
        try:
            level = float(name.split("@", 1)[1])
        except ValueError:
            raise ValueError(f"bad caution in {name!r}") from None
        if not 0.0 <= level <= 1.0:
            raise ValueError(f"caution outside [0, 1] in {name!r}")
        return Method(f"panos@{level:g}", "model", training="panos", caution=level)
    if name in TRAININGS:
        return Method(name, "model", training=name, caution=caution)
    known = ["constant:V", rp.ORACLE, rp.ORACLE_TERRAIN, *TRAININGS, rp.PANOS_CAREFUL, "panos@C"]
    raise ValueError(f"unknown method {name!r}; known: {', '.join(known)}")


def resolve_methods(config: EvaluateConfig) -> list[Method]:
    """Every method of the benchmark: the sweep, the configured methods and the caution levels."""
    seen: dict[str, Method] = {}
    names = [rp.constant_method(v) for v in config.sweep_speeds_mps]
    names += list(config.methods) + [f"panos@{c:g}" for c in config.caution_levels]
    for n in names:
        m = parse_method(n, config)
        seen.setdefault(m.name, m)
    return list(seen.values())


# --------------------------------------------------------------------------------------------
# Jobs (picklable; run in spawned worker processes)
# --------------------------------------------------------------------------------------------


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
        model_run: trained run directory for ``model``.
        caution: regulator caution for ``model``.
        regulator: regulator overrides for ``model``.
        sim: ``run_course`` keyword overrides.
        trained_payloads_kg: payloads of the model's training data.
    """

    method: str
    controller: str
    course: str
    payload_kg: float
    seed: int
    out_dir: str
    model_run: str | None = None
    caution: float | None = None
    regulator: dict[str, Any] = field(default_factory=dict)
    sim: dict[str, Any] = field(default_factory=dict)
    trained_payloads_kg: tuple[float, ...] | None = None

    @property
    def identity(self) -> dict[str, Any]:
        """What makes a finished run reusable: same controller, caution and settings.

        For model runs the *resolved* regulator settings count (defaults included), so changing a
        default limit in the code redoes the runs it affects.
        """
        regulator: dict[str, Any] = self.regulator
        if self.controller == "model":
            from panos.runtime.controller import regulator_config

            regulator = regulator_config(self.caution, **self.regulator).model_dump()
        return {
            "controller": self.controller,
            "model_run": self.model_run,
            "caution": self.caution,
            "regulator": regulator,
            "sim": self.sim,
        }


def run_dir_for(root: Path, method: str, course: str, payload_kg: float, seed: int) -> Path:
    """``runs/<method>/<course>/<payload>kg/seed<seed>`` (``:`` and ``@`` made path-safe)."""
    safe = method.replace(":", "_").replace("@", "_c")
    return root / "runs" / safe / course / f"{payload_kg:g}kg" / f"seed{seed}"


def finished_row(job: RunJob) -> dict[str, Any] | None:
    """The stored result of ``job`` if it ran to the end with the same identity, else None."""
    import json

    path = Path(job.out_dir) / "metrics.json"
    if not path.is_file():
        return None
    try:
        row = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if row.get("run_identity") != json_roundtrip(job.identity):
        return None
    return dict(row)


def json_roundtrip(obj: Any) -> Any:
    """``obj`` as it reads back from the atomic JSON writer (tuples → lists, non-finite → None)."""
    import json

    return json.loads(json.dumps(json_safe(obj), default=str))


class _ProfileRecorder:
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


def _build_controller(job: RunJob) -> Any:
    """The controller object of a job (model controllers through the runtime)."""
    if job.controller == "model":
        from panos.runtime import make_model_controller

        assert job.model_run is not None
        return make_model_controller(job.model_run, caution=job.caution, **job.regulator)
    from panos.sim.controllers import parse_controller

    return parse_controller(job.controller)


def execute_run(job: RunJob) -> dict[str, Any]:
    """Run one job in this process and store its files; returns the result row.

    Called in spawned workers (one thread each: the pool owns the cores).
    """
    _single_thread()
    from panos.sim.runner import run_course

    out = Path(job.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    controller = _build_controller(job)
    recorder = _ProfileRecorder(controller)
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
    atomic_write_json(out / "profile.json", recorder.profile())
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
        "controller": f"model:{job.model_run}" if job.controller == "model" else job.controller,
        "wall_s": wall,
        "run_dir": str(out),
        "run_identity": job.identity,
    }
    if job.controller == "model":
        row["trained_payloads_kg"] = list(job.trained_payloads_kg or ())
        row["caution"] = job.caution
        summary = ctrl_info
        row["interventions"] = summary.get("interventions", 0)
        row["intervention_fraction"] = summary.get("intervention_fraction", 0.0)
        for key in ("mean_predicted_mps", "mean_confidence", "mean_request_mps"):
            row[key] = summary.get(key)
    atomic_write_json(out / "metrics.json", row)  # last: its presence marks the run as done
    if hasattr(controller, "close"):
        controller.close()
    return json_roundtrip(row)  # type: ignore[no-any-return]


def _single_thread() -> None:
    """One compute thread per worker process (torch and BLAS would otherwise oversubscribe)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # torch is a dependency; tolerate its absence for constant-only runs
        pass


# --------------------------------------------------------------------------------------------
# Training pipeline (collect → ingest → features → train)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CollectJob:
    """One teleop bag."""

    bag_dir: str
    course: str
    payload_kg: float
    seed: int
    duration_s: float
    speed_range_mps: tuple[float, float]


def execute_collect(job: CollectJob) -> str:
    """Record one teleop bag with the simulator (``<bag>.done`` marks it complete)."""
    _single_thread()
    from panos.sim.collect import collect

    bag = Path(job.bag_dir)
    done = bag.with_name(bag.name + ".done")
    if done.exists():
        return str(bag)
    if bag.exists():  # an interrupted recording: start it again
        import shutil

        shutil.rmtree(bag) if bag.is_dir() else bag.unlink()
    collect(
        course=job.course,
        payload_kg=job.payload_kg,
        duration_s=job.duration_s,
        seed=job.seed,
        out=bag,
        speed_range=job.speed_range_mps,
        progress=False,
    )
    atomic_write_text(done, "ok\n")
    return str(bag)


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


def train_config_for(training: str, settings: TrainSettings) -> dict[str, Any]:
    """``TrainConfig`` fields of one model method."""
    variant, loss = TRAININGS[training]
    return {
        "variant": {"variant": variant},
        "loss": {"loss": loss},
        "backbone": {"name": settings.backbone, "image_size": settings.backbone_image_size},
        "epochs": settings.epochs,
        "batch_size": settings.batch_size,
        **settings.extra,
    }


def model_run_dir(root: Path, training: str) -> Path:
    """Where a model method's trained run lives in the report directory."""
    return root / "train" / "models" / training


def is_trained(run: Path) -> bool:
    """A finished training run (final weights and config present)."""
    return (run / "model.safetensors").is_file() and (run / "config.json").is_file()


# --------------------------------------------------------------------------------------------
# Orchestration
# --------------------------------------------------------------------------------------------


Progress = Callable[[str, int, int], None]


class _Pool:
    """A spawn-context process pool (or inline execution for ``jobs == 1``)."""

    def __init__(self, jobs: int) -> None:
        self.jobs = jobs
        self._ex: ProcessPoolExecutor | None = None
        self.failures: list[str] = []

    def __enter__(self) -> _Pool:
        if self.jobs > 1:
            self._ex = ProcessPoolExecutor(max_workers=self.jobs, mp_context=get_context("spawn"))
        return self

    def __exit__(self, *exc: object) -> None:
        if self._ex is not None:
            self._ex.shutdown(wait=True, cancel_futures=True)

    def map(
        self,
        fn: Callable[[Any], Any],
        items: Sequence[Any],
        label: str,
        progress: Progress | None,
        strict: bool = True,
    ) -> list[Any]:
        """``fn`` over ``items`` in completion order.

        Failures are collected; with ``strict`` they are raised once every item has finished, else
        they are kept in :attr:`failures` and the successful results returned.
        """
        results: list[Any] = []
        errors: list[str] = []
        total = len(items)
        if progress:
            progress(label, 0, total)
        if self._ex is None:
            for k, item in enumerate(items):
                try:
                    results.append(fn(item))
                except Exception as exc:
                    errors.append(f"{item}: {type(exc).__name__}: {exc}")
                if progress:
                    progress(label, k + 1, total)
        else:
            owner: dict[Future[Any], Any] = {self._ex.submit(fn, it): it for it in items}
            pending: set[Future[Any]] = set(owner)
            done = 0
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in finished:
                    done += 1
                    try:
                        results.append(f.result())
                    except Exception as exc:
                        errors.append(f"{owner.get(f)}: {type(exc).__name__}: {exc}")
                    if progress:
                        progress(label, done, total)
        if errors and strict:
            raise RuntimeError(f"{len(errors)} of {total} {label} failed:\n" + "\n".join(errors[:10]))
        self.failures += errors
        return results


def ensure_models(
    config: EvaluateConfig, root: Path, trainings: Iterable[str], pool: _Pool, progress: Progress | None
) -> dict[str, Path]:
    """Trained run directory per training key, producing the missing ones."""
    runs = {t: model_run_dir(root, t) for t in sorted(set(trainings))}
    missing = [t for t, run in runs.items() if not is_trained(run)]
    if not missing:
        return runs
    data_dir = root / "train"
    bags_dir = data_dir / "bags"
    c = config.collect
    collect_jobs = []
    k = 0
    for course in c.courses:
        for payload in c.payloads_kg:
            for b in range(c.bags_per_payload):
                seed = c.seed + k
                k += 1
                collect_jobs.append(
                    CollectJob(
                        bag_dir=str(bags_dir / f"teleop-{course}-{payload:g}kg-{b}"),
                        course=course,
                        payload_kg=payload,
                        seed=seed,
                        duration_s=c.duration_s,
                        speed_range_mps=c.speed_range_mps,
                    )
                )
    bags = pool.map(execute_collect, collect_jobs, "collect bags", progress)
    dataset = data_dir / "dataset"
    ingested = data_dir / "dataset.done"
    if not ingested.exists():
        from panos.data.ingest import ingest
        from panos.data.presets import get_preset

        if progress:
            progress("ingest", 0, 1)
        report = ingest(sorted(bags), get_preset("sim"), dataset)
        errors = [b.error for b in report.bags if b.error and "already in" not in b.error]
        if errors:
            raise RuntimeError("ingest failed:\n" + "\n".join(errors))
        atomic_write_text(ingested, "ok\n")
        if progress:
            progress("ingest", 1, 1)
    from panos.features.backbones import load_backbone
    from panos.features.cache import ensure_tokens

    if progress:
        progress("tokens", 0, 1)
    backbone = load_backbone(config.train.backbone, image_size=config.train.backbone_image_size)
    ensure_tokens(dataset, backbone)
    if progress:
        progress("tokens", 1, 1)
    threads = max(1, pool.jobs // max(1, len(missing)))
    train_jobs = [
        TrainJob(t, str(dataset), str(runs[t]), train_config_for(t, config.train), threads) for t in missing
    ]
    pool.map(execute_train, train_jobs, "train models", progress)
    return runs


def _trained_payloads(run: Path) -> tuple[float, ...]:
    import json

    try:
        data = json.loads((run / "config.json").read_text(encoding="utf-8")).get("data") or {}
        return tuple(float(p) for p in data.get("trained_payloads_kg", []))
    except (OSError, ValueError):
        return ()


def plan_runs(
    config: EvaluateConfig,
    root: Path,
    methods: Sequence[Method],
    model_runs: dict[str, Path],
    schedules: dict[tuple[str, float], list[float]] | None = None,
) -> list[RunJob]:
    """The jobs of the sweep and the model methods, or (``schedules`` given) of ``oracle-terrain``."""
    jobs = []
    for m in methods:
        if m.kind == "oracle" or (m.kind == "oracle-terrain") != (schedules is not None):
            continue
        for course in config.courses:
            for payload in config.payloads_kg:
                for seed in config.seeds:
                    out = str(run_dir_for(root, m.name, course, payload, seed))
                    if m.kind == "constant":
                        jobs.append(RunJob(m.name, m.name, course, payload, seed, out, sim=config.sim))
                    elif m.kind == "oracle-terrain":
                        assert schedules is not None
                        sched = schedules.get((course, payload))
                        if sched:
                            spec = rp.schedule_spec(sched)
                            jobs.append(RunJob(m.name, spec, course, payload, seed, out, sim=config.sim))
                    else:
                        assert m.training is not None
                        run = model_runs[m.training]
                        jobs.append(
                            RunJob(
                                m.name,
                                "model",
                                course,
                                payload,
                                seed,
                                out,
                                model_run=str(run),
                                caution=m.caution,
                                regulator=config.regulator,
                                sim=config.sim,
                                trained_payloads_kg=_trained_payloads(run),
                            )
                        )
    return jobs


def _run_jobs(
    jobs: Sequence[RunJob], pool: _Pool, label: str, progress: Progress | None
) -> list[dict[str, Any]]:
    """Rows of every job: stored ones reused, the others run (longest expected first)."""
    rows: list[dict[str, Any]] = []
    todo: list[RunJob] = []
    for job in jobs:
        row = finished_row(job)
        if row is None:
            todo.append(job)
        else:
            rows.append(row)
    # Model runs render camera frames and are the slowest; starting them first keeps cores busy.
    todo.sort(key=lambda j: (j.controller != "model", j.method))
    if progress and not todo:
        progress(label, len(jobs), len(jobs))
    # A failed run must not throw away the others: it is reported and redone by the next call.
    rows += pool.map(execute_run, todo, label, progress, strict=False) if todo else []
    return rows


def course_patches(courses: Iterable[str]) -> dict[str, list[tuple[str, str, float, float]]]:
    """(name, terrain, x_start, x_end) per patch of each course, from the simulator's layout."""
    from panos.sim.courses import get_course

    out = {}
    for name in courses:
        course = get_course(name)
        out[name] = [(p.name, p.terrain, p.x_start, p.x_end) for p in course.patches]
    return out


def load_profiles(rows: Iterable[dict[str, Any]]) -> dict[tuple[str, str, float], list[dict[str, Any]]]:
    """Speed profiles per (method, course, payload) from the runs' ``profile.json``."""
    import json

    out: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for r in rows:
        path = Path(str(r.get("run_dir", ""))) / "profile.json"
        if not path.is_file():
            continue
        try:
            prof = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        out.setdefault((str(r["method"]), str(r["course"]), float(r["payload_kg"])), []).append(prof)
    return out


@dataclass
class EvaluateResult:
    """What :func:`run_evaluation` produced."""

    out_dir: Path
    rows: list[dict[str, Any]]
    data: rp.ReportData
    files: dict[str, Path]
    seconds: float
    stage_seconds: dict[str, float]
    failures: list[str] = field(default_factory=list)


def run_evaluation(
    config: EvaluateConfig,
    out_dir: str | Path,
    jobs: int | None = None,
    progress: Progress | None = None,
) -> EvaluateResult:
    """Run the whole benchmark into ``out_dir`` (resumable) and write the report.

    Args:
        config: the benchmark.
        out_dir: the report directory.
        jobs: worker processes (overrides ``config.jobs``; default every core).
        progress: ``(stage label, done, total)`` callback.

    Returns:
        The rows, the report data, the files written and the timings.
    """
    t_start = time.perf_counter()
    root = Path(out_dir).resolve()
    root.mkdir(parents=True, exist_ok=True)
    n_jobs = jobs or config.jobs or os.cpu_count() or 1
    save_config(config, root / "config.json")
    methods = resolve_methods(config)
    stages: dict[str, float] = {}
    with _Pool(n_jobs) as pool:
        t = time.perf_counter()
        trainings = {m.training for m in methods if m.kind == "model" and m.training}
        model_runs = ensure_models(config, root, trainings, pool, progress) if trainings else {}
        stages["train"] = time.perf_counter() - t
        t = time.perf_counter()
        rows = _run_jobs(plan_runs(config, root, methods, model_runs), pool, "sweep + model runs", progress)
        stages["runs"] = time.perf_counter() - t
        if any(m.kind == "oracle-terrain" for m in methods):
            t = time.perf_counter()
            schedules = rp.derive_terrain_schedules(rows)
            terrain_jobs = plan_runs(config, root, methods, model_runs, schedules)
            rows += _run_jobs(terrain_jobs, pool, "oracle-terrain runs", progress)
            stages["oracle_terrain"] = time.perf_counter() - t
    failures = list(pool.failures)
    if failures:
        atomic_write_json(root / "failures.json", {"failures": failures})
    else:
        (root / "failures.json").unlink(missing_ok=True)
    for r in rows:
        r.pop("run_identity", None)
    t = time.perf_counter()
    keep_oracle = any(m.kind == "oracle" for m in methods)
    data = rp.build_report_data(rows, unseen_payloads=config.unseen_payloads_kg, add_oracle=keep_oracle)
    try:
        patches = course_patches(config.courses)
    except (ImportError, KeyError):
        patches = {}
    files = rp.write_report(
        root, data, load_profiles(data.rows), patches, title=f"PANOS benchmark ({config.name})"
    )
    stages["report"] = time.perf_counter() - t
    total = time.perf_counter() - t_start
    atomic_write_json(
        root / "timing.json",
        {
            "seconds": total,
            "stages": stages,
            "jobs": n_jobs,
            "runs": len(rows),
            "run_wall_s": {
                m: mean_of([float(r.get("wall_s") or math.nan) for r in rs])
                for m, rs in rp.group_by(rows, lambda r: str(r["method"])).items()
            },
        },
    )
    return EvaluateResult(root, data.rows, data, files, total, stages, failures)


def job_summary(job: RunJob) -> dict[str, Any]:
    """A job as plain data (for logs)."""
    return asdict(job)
