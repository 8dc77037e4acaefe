"""A trained run's hazard at run time: the curve ``λ(v)`` of what the camera sees, and the fall
probability of a run along the path and speeds it drove.

``hazard.json`` (written by training: the k-means contexts and the fitted hazard per mode) and the
training report's price of a fall (``report.json: hazard.fall_cost_s``) are all it reads; nothing
from the run directory is executed. Contexts come from the pooled tokens exactly as in training
(:func:`panos.hazard.contexts.pool_tokens`), the payload is the robot's own estimate (the run mean
of the payload window, the covariate the hazard was fitted on: the bag's mean estimate).

:meth:`RunHazard.best_speed` is the decision rule on the live curve at any price: what a regulator
would call to pick the speed online, so that the price can change at deployment without retraining.
The shipped regulator still follows the head (which regresses the rule's targets at the training
price); wiring :meth:`RunHazard.best_speed` into it is left open (docs/model.md).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from panos.hazard.contexts import KMeans, pool_tokens
from panos.hazard.model import HazardModel
from panos.hazard.rule import metre_choice, speed_grid

HAZARD_FILE = "hazard.json"
REPORT_FILE = "report.json"


def run_fall_cost(run_dir: str | Path) -> float | None:
    """The price of a fall (s) the run's targets used (None: not recorded, e.g. ``risk-curve``)."""
    try:
        report = json.loads((Path(run_dir) / REPORT_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    hazard = report.get("hazard") if isinstance(report, dict) else None
    value = hazard.get("fall_cost_s") if isinstance(hazard, dict) else None
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else None


@dataclass
class RunHazard:
    """The hazard of one trained run, ready for run-time queries.

    Attributes:
        kmeans: the visual contexts.
        model: the hazard of the mode the targets came from.
        mode: that mode (``falls+near-miss`` or ``near-miss``).
        fall_cost_s: the price of a fall its targets used (None when not recorded).
        ucb_z: the bound its targets used.
        speed_range: the target speed range (m/s).
        speed_step: the grid step of the rule (m/s).
    """

    kmeans: KMeans
    model: HazardModel
    mode: str
    fall_cost_s: float | None = None
    ucb_z: float = 0.0
    speed_range: tuple[float, float] = (0.3, 1.2)
    speed_step: float = 0.05

    @classmethod
    def from_run(cls, run_dir: str | Path) -> RunHazard | None:
        """Load ``run_dir``'s ``hazard.json`` (None when the run has none, or no contexts)."""
        run = Path(run_dir)
        try:
            doc = json.loads((run / HAZARD_FILE).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict) or not doc.get("kmeans") or not doc.get("models"):
            return None
        report: dict[str, object] = {}
        try:
            loaded = json.loads((run / REPORT_FILE).read_text(encoding="utf-8")).get("hazard")
            report = loaded if isinstance(loaded, dict) else {}
        except (OSError, ValueError, AttributeError):
            report = {}
        models = doc["models"]
        mode = str(report.get("labels") or "")
        if mode not in models:
            mode = "falls+near-miss" if "falls+near-miss" in models else next(iter(models))
        lo_hi = report.get("speed_range_mps")
        speed_range = (
            (float(lo_hi[0]), float(lo_hi[1])) if isinstance(lo_hi, list) and len(lo_hi) == 2 else (0.3, 1.2)
        )
        z = report.get("ucb_z")
        return cls(
            kmeans=KMeans.model_validate(doc["kmeans"]),
            model=HazardModel.model_validate(models[mode]),
            mode=mode,
            fall_cost_s=run_fall_cost(run),
            ucb_z=float(z) if isinstance(z, int | float) else 0.0,
            speed_range=speed_range,
        )

    def context(self, tokens: np.ndarray) -> int:
        """The context cluster of one frame's tokens (n_v, d_v)."""
        return int(self.kmeans.assign(pool_tokens(tokens))[0])

    def rate(self, cluster: int, speed_mps: float, payload_kg: float) -> float:
        """Falls per metre (posterior mean) in ``cluster`` at commanded ``speed_mps``, ``payload_kg``."""
        return float(
            self.model.hazard(np.asarray([cluster]), np.asarray([speed_mps]), np.asarray([payload_kg]))[0]
        )

    def curve(self, cluster: int, payload_kg: float) -> tuple[np.ndarray, np.ndarray]:
        """(grid speeds, falls per metre at each, with the targets' bound) of one context."""
        grid = speed_grid(*self.speed_range, self.speed_step)
        lam = self.model.hazard(
            np.full(len(grid), cluster), grid, np.full(len(grid), payload_kg), z=self.ucb_z
        )
        return grid, np.asarray(lam)

    def best_speed(self, cluster: int, payload_kg: float, fall_cost_s: float | None = None) -> float:
        """The decision rule on the live curve: least ``1/v + C·λ`` (``C``: the training price)."""
        c = self.fall_cost_s if fall_cost_s is None else fall_cost_s
        if c is None:
            raise ValueError("no price of a fall recorded with the run: give fall_cost_s")
        grid, lam = self.curve(cluster, payload_kg)
        return float(grid[int(metre_choice(grid, lam, c))])


@dataclass
class FallOdometer:
    """``Σ λ·Δx`` along a run: the predicted probability of a fall over what was driven.

    Each control step adds the hazard per metre at the step's context, commanded speed and payload
    times the metres walked in it; the run's fall probability is ``1 − exp(−Σ λ·Δx)``.
    """

    hazard: RunHazard
    expected_falls: float = 0.0
    metres: float = 0.0
    _cluster: int | None = field(default=None, repr=False)

    def reset(self) -> None:
        """Start a run."""
        self.expected_falls = 0.0
        self.metres = 0.0
        self._cluster = None

    def see(self, tokens: np.ndarray) -> None:
        """A new frame's tokens set the context of the steps that follow."""
        self._cluster = self.hazard.context(tokens)

    def step(self, speed_mps: float, payload_kg: float | None, metres: float) -> None:
        """Count ``metres`` walked at commanded ``speed_mps`` (nothing before the first frame)."""
        if self._cluster is None or not (math.isfinite(metres) and metres > 0 and math.isfinite(speed_mps)):
            return
        m = 0.0 if payload_kg is None or not math.isfinite(payload_kg) else float(payload_kg)
        self.expected_falls += self.hazard.rate(self._cluster, max(speed_mps, 0.0), m) * metres
        self.metres += metres

    @property
    def fall_probability(self) -> float:
        """``1 − exp(−Σ λ·Δx)``."""
        return float(-math.expm1(-self.expected_falls))
