"""A trained run's hazard at run time: the curve ``λ(v)`` of what the camera sees, and the fall
probability of a run along the path and speeds it drove.

``hazard.json`` (written by training: the k-means contexts and the fitted hazard per mode) and the
training report's price of a fall (``report.json: hazard.fall_cost_s``) are all it reads; nothing
from the run directory is executed. Contexts come from the pooled tokens exactly as in training
(:func:`panos.data.contexts.pool_tokens`), the payload is the robot's own estimate (the run mean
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

from panos.data.contexts import KMeans, pool_tokens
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
        step = 0.05
        try:
            saved = json.loads((run / "config.json").read_text(encoding="utf-8")).get("hazard") or {}
            step = float(saved.get("speed_step", step))
        except (OSError, ValueError, AttributeError, TypeError):
            pass
        return cls(
            kmeans=KMeans.model_validate(doc["kmeans"]),
            model=HazardModel.model_validate(models[mode]),
            mode=mode,
            fall_cost_s=run_fall_cost(run),
            ucb_z=float(z) if isinstance(z, int | float) else 0.0,
            speed_range=speed_range,
            speed_step=step,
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

    Counted per camera frame, as training counts its rows (:func:`panos.hazard.model.row_exposure`):
    each frame's interval to the next (at most ``max_dt_s``) adds the hazard per metre at the frame's
    context, commanded speed and payload estimate times the metres walked in it (odometry speed ×
    interval). The run's fall probability is ``1 − exp(−Σ λ·Δx)``; the run-up before the first frame
    is not counted.
    """

    hazard: RunHazard
    max_dt_s: float = 0.5
    expected_falls: float = 0.0
    metres: float = 0.0
    _last: tuple[int, float, float] | None = field(default=None, repr=False)
    """(stamp ns, λ per metre, odometry speed) of the previous frame."""

    def reset(self) -> None:
        """Start a run."""
        self.expected_falls = 0.0
        self.metres = 0.0
        self._last = None

    def frame(
        self,
        stamp_ns: int,
        tokens: np.ndarray,
        command_mps: float,
        v_applied_mps: float,
        payload_kg: float | None,
    ) -> None:
        """A new camera frame: close the previous frame's interval, open this one's."""
        if self._last is not None:
            t0, lam0, v0 = self._last
            dt = min(max((stamp_ns - t0) / 1e9, 0.0), self.max_dt_s)
            dx = max(v0, 0.0) * dt if math.isfinite(v0) else 0.0
            self.expected_falls += lam0 * dx
            self.metres += dx
        m = 0.0 if payload_kg is None or not math.isfinite(payload_kg) else float(payload_kg)
        v = max(command_mps, 0.0) if math.isfinite(command_mps) else 0.0
        self._last = (
            int(stamp_ns),
            self.hazard.rate(self.hazard.context(tokens), v, m),
            float(v_applied_mps),
        )

    @property
    def fall_probability(self) -> float:
        """``1 − exp(−Σ λ·Δx)``."""
        return float(-math.expm1(-self.expected_falls))
