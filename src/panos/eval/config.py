"""The benchmark's configuration (``panos evaluate --config FILE``), validated at the door.

A config names courses, payloads, seeds, methods, the training pipeline, the fall budget shared by
the references and the learned methods, and the targets (:mod:`panos.eval.targets`) — nothing of
this is hard-coded in the evaluation. Seeds: ``seeds`` is the default of every method; a
``seed_groups`` rule (first match wins) gives chosen methods/courses other seeds, so that the fall
comparisons a target names get many paired runs while Pareto points stay cheap. The constant sweep
also runs on ``calibration_seeds`` (disjoint from every evaluation seed): the hazard table behind the
privileged references is measured there, never on the seeds they are scored on.
"""

from __future__ import annotations

import fnmatch
import math
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import (
    AliasChoices,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from panos.eval.methods import DEFAULT_METHODS, TRAININGS, Method, constant_method, parse_method
from panos.eval.targets import TargetSpec


class ConfigError(ValueError):
    """A benchmark config that cannot be used; the message names the file and the field."""


def _seed_list(value: Any) -> Any:
    """``{first: A, count: N}`` → ``[A, …, A+N-1]``; lists pass through (validated as ints)."""
    if isinstance(value, dict) and set(value) <= {"first", "count"} and "count" in value:
        first, count = int(value.get("first", 0)), int(value["count"])
        if count < 0:
            raise ValueError("seed count must be ≥ 0")
        return list(range(first, first + count))
    return value


def _unique(value: list[Any], what: str) -> list[Any]:
    if len(set(value)) != len(value):
        raise ValueError(f"duplicate {what} in {value}")
    return value


class SeedGroup(BaseModel):
    """Seeds for the methods/courses it matches (the first matching group of the config wins).

    Attributes:
        methods: method names or shell patterns (``constant:*``, ``*@*``); empty = every method.
        courses: course names; empty = every course.
        seeds: the seeds (a list, or ``{first: A, count: N}``); empty: the matched methods are not
            run on the matched courses.
    """

    model_config = ConfigDict(extra="forbid")

    methods: list[str] = Field(default_factory=list)
    courses: list[str] = Field(default_factory=list)
    seeds: list[int]

    @field_validator("seeds", mode="before")
    @classmethod
    def _expand(cls, value: Any) -> Any:
        return _seed_list(value)

    @field_validator("seeds")
    @classmethod
    def _check(cls, value: list[int]) -> list[int]:
        return _unique(value, "seeds")

    def matches(self, method: str, course: str) -> bool:
        """Whether this group decides the seeds of ``method`` on ``course``."""
        ok_m = not self.methods or any(fnmatch.fnmatchcase(method, p) for p in self.methods)
        return ok_m and (not self.courses or course in self.courses)


#: The load-change scenarios with a fixed meaning (issue 25): start mass and ``[(x_m, kg), …]``. On
#: ``mixed`` x = 8 m is on the grass patch (6–12 m), before gravel and pebble.
SCENARIO_PRESETS: dict[str, tuple[float, tuple[tuple[float, float], ...]]] = {
    "pickup": (0.0, ((8.0, 3.0),)),
    "drop": (4.5, ((8.0, 0.0),)),
}


class ScenarioSpec(BaseModel):
    """A load that changes on the way: methods run with a payload schedule (``panos.sim.payload``).

    Attributes:
        name: ``pickup`` or ``drop`` (presets: 0 → 3 kg and 4.5 → 0 kg at x = 8 m), or another name
            with ``payload_kg`` and ``payload_schedule`` given.
        course: the course it is driven on.
        payload_kg: the mass at the start (default: the preset's).
        payload_schedule: ``[[x_m, kg], …]``, the changes along the walk (default: the preset's).
        seeds: the seeds (a list, or ``{first: A, count: N}``); pair with the same methods' constant
            runs on these seeds.
        methods: the methods run (``panos-frozen`` is the "no adaptation" ablation; the references
            get the schedule optimal for the mass carried on each patch).
        min_pairs: fewer paired runs than this make the fall checks of the report ``n/a``.
    """

    model_config = ConfigDict(extra="forbid")

    name: str
    course: str = "mixed"
    payload_kg: float | None = None
    payload_schedule: list[tuple[float, float]] | None = None
    seeds: list[int]
    methods: list[str]
    min_pairs: int = Field(default=32, ge=1)

    @field_validator("seeds", mode="before")
    @classmethod
    def _expand(cls, value: Any) -> Any:
        return _seed_list(value)

    @field_validator("seeds", "methods")
    @classmethod
    def _check_lists(cls, value: list[Any]) -> list[Any]:
        if not value:
            raise ValueError("must not be empty")
        return _unique(value, "entries")

    @model_validator(mode="after")
    def _fill(self) -> ScenarioSpec:
        preset = SCENARIO_PRESETS.get(self.name)
        if preset is None and (self.payload_kg is None or self.payload_schedule is None):
            raise ValueError(
                f"scenario {self.name!r}: not a preset ({', '.join(SCENARIO_PRESETS)}); give payload_kg "
                "and payload_schedule"
            )
        if preset is not None:
            if self.payload_kg is None:
                self.payload_kg = preset[0]
            if self.payload_schedule is None:
                self.payload_schedule = list(preset[1])
        assert self.payload_schedule is not None
        if not self.payload_schedule:
            raise ValueError(f"scenario {self.name!r}: payload_schedule must not be empty")
        self.payload_schedule = sorted((float(x), float(kg)) for x, kg in self.payload_schedule)
        for kg in (self.start_kg, *(kg for _, kg in self.payload_schedule)):
            if not (math.isfinite(kg) and 0.0 <= kg <= 5.0):
                raise ValueError(f"scenario {self.name!r}: mass {kg} kg outside [0, 5]")
        if not all(math.isfinite(x) for x, _ in self.payload_schedule):
            raise ValueError(f"scenario {self.name!r}: a change needs a finite x")
        if self.new_kg == self.start_kg:
            raise ValueError(f"scenario {self.name!r}: the first change keeps the mass ({self.new_kg:g} kg)")
        return self

    @property
    def start_kg(self) -> float:
        """The mass at the start."""
        assert self.payload_kg is not None
        return float(self.payload_kg)

    @property
    def changes(self) -> list[tuple[float, float]]:
        """``[(x_m, kg), …]`` sorted by x."""
        assert self.payload_schedule is not None
        return [(float(x), float(kg)) for x, kg in self.payload_schedule]

    @property
    def change_x_m(self) -> float:
        """Where the (first) change happens."""
        return self.changes[0][0]

    @property
    def new_kg(self) -> float:
        """The mass after the (first) change."""
        return self.changes[0][1]

    def mass_at(self, x_m: float) -> float:
        """The mass carried at ``x_m`` (a change applies from its x on)."""
        kg = self.start_kg
        for x, after in self.changes:
            if x_m >= x:
                kg = after
        return kg


class CollectSettings(BaseModel):
    """Teleop-style data collection in the simulator for training.

    Attributes:
        courses: courses driven while collecting (their layouts are drawn from ``seed``, never from
            the evaluation seeds).
        payloads_kg: training payloads (every evaluation payload not listed here is *unseen*).
        bags_per_payload: bags per payload and course.
        duration_s: simulated seconds per bag.
        speed_range_mps: the operator's commands are drawn from this range.
        seed: first collection seed (bag k uses ``seed + k``).
        operator: the simulated operator (``random``; ``per-patch`` holds one speed per crossing).
        operator_options: keyword arguments passed as they are to ``panos.sim.collect.collect``.
    """

    model_config = ConfigDict(extra="forbid")

    courses: list[str] = Field(default_factory=lambda: ["mixed"])
    payloads_kg: list[float] = Field(default_factory=lambda: [0.0, 3.0])
    bags_per_payload: int = Field(default=2, ge=1)
    duration_s: float = Field(default=90.0, gt=0)
    speed_range_mps: tuple[float, float] = (0.3, 1.2)
    seed: int = 1000
    operator: str = "random"
    operator_options: dict[str, Any] = Field(default_factory=dict)


class TrainSettings(BaseModel):
    """Training of the model methods (fields of ``panos.train.config.TrainConfig``).

    Attributes:
        epochs: training epochs.
        batch_size: sequences per batch.
        backbone: visual backbone (``patchstats``: offline, no download).
        backbone_image_size: side of the images fed to the backbone.
        extra: further ``TrainConfig`` fields, passed as they are (the benchmark's ``fall_budget``
            becomes ``hazard.fall_budget``; setting that here to another value is refused).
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
        seeds: default evaluation seeds (a list, or ``{first: A, count: N}``).
        seed_groups: per-method/per-course seed overrides (first match wins).
        calibration_seeds: seeds of the constant sweep whose hazard table gives the references;
            disjoint from every evaluation seed. Empty: the references come from the evaluation
            sweep itself (scored on the seeds they were picked from; the report says so).
        calibration_courses: courses of the calibration sweep (default: the evaluation courses).
        sweep_speeds_mps: constant speeds run as ``constant:V`` (always includes the nominal).
        nominal_speed_mps: the operator's nominal speed (``constant:1.0``, the paper's "inbuilt").
        methods: further methods (see :mod:`panos.eval.methods`).
        caution: caution of every model method except ``panos-careful`` and ``<trained>@C``.
        careful_caution: caution of ``panos-careful``.
        caution_levels: caution levels of the Pareto curves: ``<m>@C`` for each of ``pareto_methods``.
        pareto_methods: trained methods swept over ``caution_levels``.
        fall_budget: the tolerated fall probability per course run, one setting shared by the
            references, the learned methods' training (``hazard.fall_budget``: it sets their default
            price of a fall) and the targets. ``fall_budget_per_course``, its earlier name, is
            accepted in files.
        reference_quantile: the references' per-crossing hazard is the Jeffreys posterior of the
            calibration evidence (:mod:`panos.eval.references`); None takes its mean (the
            predictive fall probability, calibrated out of sample: ``docs/evaluation.md``), a
            level in (0, 1) that upper credible quantile instead (more conservative references).
        targets: the targets evaluated in ``targets.md``.
        scenarios: load-change scenarios (``pickup``, ``drop``): their runs are apart from the
            constant-payload runs (own folders, rows with ``scenario``, own report section and
            checks) and never enter the per-payload tables, the hazard table or the targets.
        regulator: overrides of the regulator/safety settings for all model methods.
        sim: keyword overrides passed to the simulator's ``run_course``.
        collect: training data collection.
        train: training settings.
        jobs: parallel worker processes (None: every core).
        bootstrap_samples: resamples of the paired bootstrap intervals.
        bootstrap_seed: RNG seed of the bootstrap (fixed: the same runs give the same intervals).
    """

    model_config = ConfigDict(extra="forbid")

    name: str = "full"
    courses: list[str] = Field(default_factory=lambda: ["mixed"])
    payloads_kg: list[float] = Field(default_factory=lambda: [0.0, 3.0, 4.5])
    seeds: list[int] = Field(default_factory=lambda: list(range(8)))
    seed_groups: list[SeedGroup] = Field(default_factory=list)
    calibration_seeds: list[int] = Field(default_factory=list)
    calibration_courses: list[str] = Field(default_factory=list)
    sweep_speeds_mps: list[float] = Field(default_factory=lambda: [0.3, 0.45, 0.6, 0.75, 0.9, 1.0, 1.2])
    nominal_speed_mps: float = Field(default=1.0, gt=0)
    methods: list[str] = Field(default_factory=lambda: list(DEFAULT_METHODS))
    caution: float = Field(default=0.25, ge=0.0, le=1.0)
    careful_caution: float = Field(default=1.0, ge=0.0, le=1.0)
    caution_levels: list[float] = Field(default_factory=list)
    pareto_methods: list[str] = Field(default_factory=lambda: ["panos"])
    fall_budget: float = Field(
        default=0.02, gt=0.0, lt=1.0, validation_alias=AliasChoices("fall_budget", "fall_budget_per_course")
    )
    reference_quantile: float | None = Field(default=None, gt=0.0, lt=1.0)
    targets: list[TargetSpec] = Field(default_factory=list)
    scenarios: list[ScenarioSpec] = Field(default_factory=list)
    regulator: dict[str, Any] = Field(default_factory=dict)
    sim: dict[str, Any] = Field(default_factory=dict)
    collect: CollectSettings = Field(default_factory=CollectSettings)
    train: TrainSettings = Field(default_factory=TrainSettings)
    jobs: int | None = Field(default=None, ge=1)
    bootstrap_samples: int = Field(default=2000, ge=100)
    bootstrap_seed: int = 0

    @field_validator("seeds", "calibration_seeds", mode="before")
    @classmethod
    def _expand(cls, value: Any) -> Any:
        return _seed_list(value)

    @field_validator("courses", "seeds", "payloads_kg")
    @classmethod
    def _non_empty(cls, value: list[Any]) -> list[Any]:
        if not value:
            raise ValueError("must not be empty")
        return _unique(value, "entries")

    @field_validator("payloads_kg")
    @classmethod
    def _payloads(cls, value: list[float]) -> list[float]:
        for p in value:
            if not (math.isfinite(p) and 0.0 <= p <= 10.0):
                raise ValueError(f"payload {p} kg outside [0, 10]")
        return value

    @model_validator(mode="after")
    def _check(self) -> EvaluateConfig:
        from panos.sim.courses import COURSES

        for field, names in (
            ("courses", self.courses),
            ("calibration_courses", self.calibration_courses),
            ("collect.courses", self.collect.courses),
        ):
            unknown = [c for c in names if c not in COURSES]
            if unknown:
                raise ValueError(
                    f"{field}: unknown course {unknown[0]!r}; known: {', '.join(sorted(COURSES))}"
                )
        for name in self.methods:
            self.method(name)
        for name in self.pareto_methods:
            if name not in TRAININGS:
                raise ValueError(f"pareto_methods: {name!r} is not a trained method ({', '.join(TRAININGS)})")
        budget = (self.train.extra.get("hazard") or {}).get("fall_budget")
        if budget is not None and budget != self.fall_budget:
            raise ValueError(
                f"train.extra.hazard.fall_budget ({budget}) differs from fall_budget ({self.fall_budget}): "
                "set the budget once, as fall_budget"
            )
        for level in self.caution_levels:
            if not 0.0 <= level <= 1.0:
                raise ValueError(f"caution level {level} outside [0, 1]")
        if self.nominal_speed_mps not in self.sweep_speeds_mps:
            self.sweep_speeds_mps = sorted({*self.sweep_speeds_mps, self.nominal_speed_mps})
        evaluation = set(self.seeds).union(
            *(g.seeds for g in self.seed_groups), *(c.seeds for c in self.scenarios)
        )
        shared = sorted(evaluation & set(self.calibration_seeds))
        if shared:
            raise ValueError(
                f"calibration_seeds must be disjoint from the evaluation seeds; shared: {shared}"
            )
        known = {m.name for m in self.resolve_methods()}
        for k, group in enumerate(self.seed_groups):
            unknown = [c for c in group.courses if c not in COURSES]
            if unknown:
                raise ValueError(f"seed_groups[{k}]: unknown course {unknown[0]!r}")
            for pattern in group.methods:
                if not any(fnmatch.fnmatchcase(m, pattern) for m in known):
                    raise ValueError(f"seed_groups[{k}]: {pattern!r} matches no method of this config")
        _unique([c.name for c in self.scenarios], "scenario names")
        for sc in self.scenarios:
            if sc.course not in COURSES:
                raise ValueError(f"scenario {sc.name!r}: unknown course {sc.course!r}")
            for name in sc.methods:
                try:
                    self.method(name)
                except ValueError as exc:
                    raise ValueError(f"scenario {sc.name!r}: {exc}") from None
        from panos.sim.terrain import TERRAINS

        for t in self.targets:
            if isinstance(t.payloads, list):
                absent = [p for p in t.payloads if p not in self.payloads_kg]
                if absent:
                    raise ValueError(
                        f"target {t.label!r}: payload {absent[0]:g} kg is not an evaluation payload"
                    )
            if t.terrain is not None and t.terrain not in TERRAINS:
                raise ValueError(
                    f"target {t.label!r}: unknown terrain {t.terrain!r}; known: {', '.join(TERRAINS)}"
                )
            named: list[str | None] = [t.method, t.reference, t.baseline]
            for used in named:
                if used is not None and used not in known:
                    raise ValueError(f"target {t.label!r}: method {used!r} is not run by this config")
        return self

    def method(self, name: str) -> Method:
        """Parse one method name with this config's caution settings."""
        return parse_method(name, self.caution, self.careful_caution)

    def resolve_methods(self) -> list[Method]:
        """Every method of the benchmark: the sweep, the configured methods and the Pareto points."""
        seen: dict[str, Method] = {}
        names = [constant_method(v) for v in self.sweep_speeds_mps] + list(self.methods)
        names += [f"{m}@{c:g}" for m in self.pareto_methods for c in self.caution_levels]
        for n in names:
            m = self.method(n)
            seen.setdefault(m.name, m)
        return list(seen.values())

    def seeds_for(self, method: str, course: str) -> list[int]:
        """Evaluation seeds of ``method`` on ``course`` (first matching group, else ``seeds``)."""
        for group in self.seed_groups:
            if group.matches(method, course):
                return list(group.seeds)
        return list(self.seeds)

    @property
    def reference_courses(self) -> list[str]:
        """Courses of the calibration sweep."""
        return list(self.calibration_courses or self.courses)

    @property
    def unseen_payloads_kg(self) -> list[float]:
        """Evaluation payloads never seen in training."""
        return sorted(p for p in self.payloads_kg if p not in self.collect.payloads_kg)


def shipped_config_path(name: str) -> Path:
    """Path of a shipped config (``demo``, ``full``, ``full-powered``) inside the installed package."""
    path = Path(str(resources.files("panos") / "configs" / f"{name}.yaml"))
    if not path.is_file():
        raise FileNotFoundError(f"no shipped config {name!r} at {path}")
    return path


#: Keys a report's ``config.json`` adds beside the config (dropped when it is read back as a config).
RECORD_KEYS: tuple[str, ...] = ("environment",)


def load_evaluate_config(path: str | Path | None = None, demo: bool = False) -> EvaluateConfig:
    """The config from ``path`` (YAML or JSON), else the shipped ``demo`` or ``full`` one.

    Raises:
        ConfigError: unreadable file, malformed YAML/JSON, an empty or ``null`` document, a document
            that is not a mapping, or a field that does not validate — the message names the file
            and the field.
    """
    import json

    import yaml

    if path is None:
        path = shipped_config_path("demo" if demo else "full")
    source = Path(path)
    if source.is_dir():
        raise ConfigError(f"{source}: is a directory, not a config file")
    try:
        text = source.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{source}: cannot read the config ({exc})") from exc
    try:
        doc = json.loads(text) if source.suffix == ".json" else yaml.safe_load(text)
    except (yaml.YAMLError, ValueError) as exc:
        detail = " ".join(str(exc).split())
        raise ConfigError(
            f"{source}: malformed {'YAML' if source.suffix != '.json' else 'JSON'}: {detail}"
        ) from exc
    if doc is None or doc == {}:
        raise ConfigError(
            f"{source}: the config is empty; give at least a name (every other field has a default) or "
            "use the shipped configs (--demo, or no --config for the full benchmark)"
        )
    if not isinstance(doc, dict):
        raise ConfigError(f"{source}: a config is a mapping of fields, got {type(doc).__name__}")
    for key in RECORD_KEYS:
        doc.pop(key, None)
    try:
        return EvaluateConfig.model_validate(doc)
    except ValidationError as exc:
        problems = "; ".join(
            (f"{'.'.join(str(p) for p in e['loc'])}: " if e["loc"] else "")
            + e["msg"].removeprefix("Value error, ")
            for e in exc.errors()
        )
        raise ConfigError(f"{source}: {problems}") from exc
