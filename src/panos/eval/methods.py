"""Method names of the benchmark, parsed explicitly (nothing is looked up by reflection).

Accepted names: ``constant:V``, ``oracle``, ``oracle-terrain``, ``oracle-terrain-blind``, the trained
methods ``panos``, ``panos-nearmiss`` (``panos`` trained with the falls withheld from its hazard,
``--hazard-labels near-miss``), ``panos-paper``, ``extero-only``, ``pca-vision`` (each at the config's
``caution``), ``panos-careful`` (``careful_caution``), ``panos-frozen`` (``panos``, the same trained run,
with its payload estimate frozen at its value after the run's first second: the "no adaptation"
ablation of the load-change scenarios) and ``<trained>@C`` (that model at caution ``C``, e.g.
``panos@0.5`` or ``extero-only@0.75``: the points of a method's Pareto curve).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

#: Method names with a fixed meaning in the report.
ORACLE = "oracle"
ORACLE_TERRAIN = "oracle-terrain"
ORACLE_BLIND = "oracle-terrain-blind"
REFERENCES: tuple[str, ...] = (ORACLE, ORACLE_TERRAIN, ORACLE_BLIND)
NOMINAL = "constant:1.0"
PANOS = "panos"
PANOS_CAREFUL = "panos-careful"
PANOS_NEARMISS = "panos-nearmiss"
PANOS_FROZEN = "panos-frozen"
#: Seconds of a run after which ``panos-frozen``'s payload estimate is held.
FROZEN_PAYLOAD_AFTER_S = 1.0

#: Trained model methods → (model variant, loss) of the training run they use.
TRAININGS: dict[str, tuple[str, str]] = {
    "panos": ("panos", "default"),
    "panos-nearmiss": ("panos", "default"),
    "panos-paper": ("panos", "paper"),
    "extero-only": ("extero-only", "default"),
    "pca-vision": ("pca-vision", "default"),
}

#: Hazard settings of a trained method beyond its (variant, loss): ``panos-nearmiss`` is ``panos``
#: whose hazard never sees a recorded fall (a robot rarely falls; what withholding them costs).
TRAINING_HAZARD: dict[str, dict[str, str]] = {"panos-nearmiss": {"labels": "near-miss"}}

DEFAULT_METHODS: tuple[str, ...] = (
    ORACLE,
    ORACLE_TERRAIN,
    ORACLE_BLIND,
    "extero-only",
    "pca-vision",
    "panos-paper",
    PANOS,
    PANOS_CAREFUL,
)

MethodKind = Literal["constant", "oracle", "oracle-terrain", "oracle-terrain-blind", "model"]


@dataclass(frozen=True)
class Method:
    """A parsed method name.

    Attributes:
        name: as written in the report.
        kind: how it is run.
        speed_mps: for ``constant``.
        training: key of :data:`TRAININGS` for ``model``.
        caution: regulator caution for ``model``.
        freeze_payload_after_s: for ``model``: the payload estimate is held after this many seconds
            (``panos-frozen``); None: it follows the load.
    """

    name: str
    kind: MethodKind
    speed_mps: float | None = None
    training: str | None = None
    caution: float | None = None
    freeze_payload_after_s: float | None = None

    @property
    def family(self) -> str:
        """The curve a method belongs to: ``constant``, a reference, or its training (``panos@0.5`` →
        ``panos``; ``panos-careful`` → ``panos``; ``panos-frozen``, an ablation, its own)."""
        if self.kind == "model":
            assert self.training is not None
            # an ablation of its training's model, not one of its caution settings
            return self.name if self.freeze_payload_after_s is not None else self.training
        return "constant" if self.kind == "constant" else self.name


def constant_method(speed: float) -> str:
    """Canonical name of a constant-speed method: ``constant:1.0``, ``constant:0.45``."""
    text = f"{float(speed):.3f}".rstrip("0")
    return f"constant:{text}0" if text.endswith(".") else f"constant:{text}"


def constant_speed(method: str) -> float | None:
    """The speed of a ``constant:V`` method name, None for any other method."""
    if not method.startswith("constant:"):
        return None
    try:
        return float(method.split(":", 1)[1])
    except ValueError:
        return None


def schedule_spec(speeds: Sequence[float]) -> str:
    """The simulator's ``schedule:V1,V2,…`` controller string for per-patch speeds."""
    return "schedule:" + ",".join(f"{v:g}" for v in speeds)


def schedule_speeds(controller: str) -> list[float] | None:
    """The per-patch speeds of a ``schedule:…`` controller string (None for anything else)."""
    if not controller.startswith("schedule:"):
        return None
    try:
        return [float(v) for v in controller.split(":", 1)[1].split(",")]
    except ValueError:
        return None


def _caution(text: str, name: str) -> float:
    try:
        level = float(text)
    except ValueError:
        raise ValueError(f"bad caution in {name!r}") from None
    if not 0.0 <= level <= 1.0:
        raise ValueError(f"caution outside [0, 1] in {name!r}")
    return level


def parse_method(name: str, caution: float = 0.25, careful_caution: float = 1.0) -> Method:
    """Parse a method name.

    Args:
        name: the name (see the module docstring).
        caution: caution of the plain trained methods.
        careful_caution: caution of ``panos-careful``.

    Raises:
        ValueError: an unknown or malformed name (the message lists the known forms).
    """
    if name.startswith("constant:"):
        try:
            speed = float(name.split(":", 1)[1])
        except ValueError:
            raise ValueError(f"bad constant speed in {name!r}") from None
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"constant speed must be positive: {name!r}")
        return Method(constant_method(speed), "constant", speed_mps=speed)
    if name == ORACLE:
        return Method(name, "oracle")
    if name == ORACLE_TERRAIN:
        return Method(name, "oracle-terrain")
    if name == ORACLE_BLIND:
        return Method(name, "oracle-terrain-blind")
    if name == PANOS_CAREFUL:
        return Method(name, "model", training=PANOS, caution=careful_caution)
    if name == PANOS_FROZEN:
        return Method(
            name, "model", training=PANOS, caution=caution, freeze_payload_after_s=FROZEN_PAYLOAD_AFTER_S
        )
    if "@" in name:
        base, level = name.split("@", 1)
        if base in TRAININGS:
            c = _caution(level, name)
            return Method(f"{base}@{c:g}", "model", training=base, caution=c)
    if name in TRAININGS:
        return Method(name, "model", training=name, caution=caution)
    known = ["constant:V", *REFERENCES, *TRAININGS, PANOS_CAREFUL, PANOS_FROZEN, "<trained>@C"]
    raise ValueError(f"unknown method {name!r}; known: {', '.join(known)}")
