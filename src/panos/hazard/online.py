"""A trained run's hazard at run time: the curve ``λ(v)`` of what the camera sees, and the fall
probability of a run along the path and speeds it drove.

``hazard.json`` (written by training: the k-means contexts and the fitted hazard per mode) and the
run's price of a fall (the spec's ``fall_cost_s`` in ``config.json``; for runs trained before the
spec carried it, ``report.json: hazard.fall_cost_s``) are all it reads; nothing from the run
directory is executed, and nothing here imports torch. Contexts come from the pooled tokens exactly
as in training (:func:`panos.data.contexts.pool_tokens`), the payload is the robot's own estimate
(the level of :class:`panos.model.payload.PayloadTracker`: the mean of the 1-s estimates since the
load last changed, which for a constant load is the covariate the hazard was fitted on, the bag's
mean estimate).

:meth:`RunHazard.best_speed` is the decision rule on the live curve at any price, and
:class:`PricedHead` is that rule in the shape of a head (``predict(tokens, proprio, payload_kg)``):
a regulator fed by it chooses the speed online at a price given at run time, without retraining.
The head itself regresses the rule's targets at the training price (``RunHazard.fall_cost_s``).
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from panos.data.contexts import KMeans, pool_tokens
from panos.hazard.model import HazardModel
from panos.hazard.rule import metre_choice, speed_grid
from panos.hazard.speeds import price_at

HAZARD_FILE = "hazard.json"
REPORT_FILE = "report.json"
CONFIG_FILE = "config.json"


def _price(value: object) -> float | None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and value > 0
    return float(value) if ok else None  # type: ignore[arg-type]


def run_fall_cost(run_dir: str | Path) -> float | None:
    """The price of a fall (s) the run's targets used: the spec's ``fall_cost_s`` (``config.json``),
    else the report's ``hazard.fall_cost_s`` (runs trained before the spec carried it; None: not
    recorded, e.g. ``risk-curve``)."""
    run = Path(run_dir)
    try:
        spec = json.loads((run / CONFIG_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        spec = None
    if isinstance(spec, dict) and (price := _price(spec.get("fall_cost_s"))) is not None:
        return price
    try:
        report = json.loads((run / REPORT_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    hazard = report.get("hazard") if isinstance(report, dict) else None
    return _price(hazard.get("fall_cost_s")) if isinstance(hazard, dict) else None


def run_price(run_dir: str | Path) -> dict[str, object]:
    """The run's price of a fall and how it was set: ``fall_cost_s`` (:func:`run_fall_cost`),
    ``fall_cost_status`` (``met``, ``not-binding``, ``infeasible`` or ``set``), ``fall_cost_source``
    and ``fall_cost_note`` (in words) from its ``report.json`` (None where not recorded)."""
    out: dict[str, object] = {"fall_cost_s": run_fall_cost(run_dir)}
    try:
        report = json.loads((Path(run_dir) / REPORT_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        report = {}
    hazard = report.get("hazard") if isinstance(report, dict) else None
    hazard = hazard if isinstance(hazard, dict) else {}
    for key in ("fall_cost_status", "fall_cost_source", "fall_cost_note"):
        value = hazard.get(key)
        out[key] = value if isinstance(value, str) else None
    return out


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
        price_table: ``(payload kg, price s)`` the targets used per payload (``price_by_payload``;
            empty: one price, ``fall_cost_s``), unless a price was given at run time.
    """

    kmeans: KMeans
    model: HazardModel
    mode: str
    fall_cost_s: float | None = None
    ucb_z: float = 0.0
    speed_range: tuple[float, float] = (0.3, 1.2)
    speed_step: float = 0.05
    price_table: list[tuple[float, float]] = field(default_factory=list)

    @classmethod
    def from_run(cls, run_dir: str | Path, fall_cost_s: float | None = None) -> RunHazard | None:
        """Load ``run_dir``'s ``hazard.json`` (None when the run has none, or no contexts).

        Args:
            run_dir: a trained run.
            fall_cost_s: a price of a fall (s) given at run time, in force instead of the training
                price (None: the run's own, :func:`run_fall_cost`).

        Raises:
            ValueError: ``fall_cost_s`` is not a positive number of seconds.
        """
        if fall_cost_s is not None and _price(fall_cost_s) is None:
            raise ValueError(f"the price of a fall must be a positive number of seconds, got {fall_cost_s}")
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
            saved = json.loads((run / CONFIG_FILE).read_text(encoding="utf-8")).get("hazard") or {}
            step = float(saved.get("speed_step", step))
        except (OSError, ValueError, AttributeError, TypeError):
            pass
        table: list[tuple[float, float]] = []
        prices = doc.get("prices")
        saved_table = prices.get(mode) if isinstance(prices, dict) else None
        if fall_cost_s is None and isinstance(saved_table, list):
            table = [(float(m), float(c)) for m, c in saved_table if _price(c) is not None]
        return cls(
            price_table=table,
            kmeans=KMeans.model_validate(doc["kmeans"]),
            model=HazardModel.model_validate(models[mode]),
            mode=mode,
            fall_cost_s=run_fall_cost(run) if fall_cost_s is None else float(fall_cost_s),
            ucb_z=float(z) if isinstance(z, int | float) else 0.0,
            speed_range=speed_range,
            speed_step=step,
        )

    def to_json(self) -> dict[str, Any]:
        """Everything :meth:`from_json` needs, in one JSON-ready document (e.g. for a bundle)."""
        return {
            "kmeans": self.kmeans.model_dump(mode="json"),
            "model": self.model.model_dump(mode="json"),
            "mode": self.mode,
            "fall_cost_s": self.fall_cost_s,
            "ucb_z": self.ucb_z,
            "speed_range": list(self.speed_range),
            "speed_step": self.speed_step,
            "price_table": [list(row) for row in self.price_table],
        }

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> RunHazard:
        """The inverse of :meth:`to_json` (numpy and pydantic only)."""
        lo, hi = doc.get("speed_range") or (0.3, 1.2)
        return cls(
            kmeans=KMeans.model_validate(doc["kmeans"]),
            model=HazardModel.model_validate(doc["model"]),
            mode=str(doc.get("mode", "")),
            fall_cost_s=_price(doc.get("fall_cost_s")),
            ucb_z=float(doc.get("ucb_z") or 0.0),
            speed_range=(float(lo), float(hi)),
            speed_step=float(doc.get("speed_step") or 0.05),
            price_table=[(float(m), float(c)) for m, c in doc.get("price_table") or []],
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

    def price(self, payload_kg: float) -> float | None:
        """The price in force at ``payload_kg``: the training table's, else :attr:`fall_cost_s`."""
        return price_at(self.price_table, payload_kg) if self.price_table else self.fall_cost_s

    def best_speed(self, cluster: int, payload_kg: float, fall_cost_s: float | None = None) -> float:
        """The decision rule on the live curve: least ``t(v) + C·λ`` (``t``: seconds per metre at the
        ground speed the command makes, :attr:`HazardModel.pace`; ``C``: :meth:`price` at the payload
        unless given)."""
        c = self.price(payload_kg) if fall_cost_s is None else fall_cost_s
        if c is None:
            raise ValueError("no price of a fall recorded with the run: give fall_cost_s")
        grid, lam = self.curve(cluster, payload_kg)
        seconds = self.model.seconds_per_metre(np.asarray(cluster), grid, np.asarray(payload_kg))
        return float(grid[int(metre_choice(grid, lam, c, seconds))])

    def speed_for(self, tokens: np.ndarray, payload_kg: float, fall_cost_s: float | None = None) -> float:
        """:meth:`best_speed` in the context of one frame's tokens (n_v, d_v)."""
        return self.best_speed(self.context(tokens), payload_kg, fall_cost_s)


class PricedHead:
    """The decision rule on the live hazard curve, shaped like a head: the speed a regulator follows
    when the price of a fall is given at run time (no retraining).

    ``predict(tokens, proprio, payload_kg)`` returns, per frame, the speed of least ``t(v) + C·λ`` in
    the context of the frame's tokens at the payload level it was given (the tracker's mean since
    the load last changed: for a constant load, the bag's mean estimate the hazard was fitted on;
    without one, the run mean of the wrapped head's per-frame estimates), and the wrapped head's confidence
    (1 without a head). The wrapped head is still called on every frame, so that what it reports
    (its own speed, kept in :attr:`last_head_speed`, and its payload estimate) stays available; its
    per-frame estimate is used when no ``payload_kg`` is given.

    Args:
        hazard: the run's hazard (:meth:`RunHazard.from_run`).
        fall_cost_s: the price of a fall in force, seconds (None: the hazard's, i.e. the training price).
        head: the trained head (anything with ``predict(tokens, proprio[, payload_kg])``), or None.

    Raises:
        ValueError: no price given and none recorded with the run.
    """

    def __init__(
        self, hazard: RunHazard, fall_cost_s: float | None = None, head: object | None = None
    ) -> None:
        price = hazard.fall_cost_s if fall_cost_s is None else _price(fall_cost_s)
        if price is None and not (fall_cost_s is None and hazard.price_table):
            raise ValueError(f"the price of a fall must be a positive number of seconds, got {fall_cost_s}")
        self.hazard = hazard
        self.fall_cost_s = price
        """The price in force (no price given: the training price, per payload where the run has a
        table, :meth:`RunHazard.price`)."""
        self._given = fall_cost_s is not None
        self.head = head
        self.last_head_speed = math.nan
        self._payload_sum = 0.0
        self._payload_n = 0
        self._payload_used: float | None = None
        self._head_takes_payload = False
        if head is not None:
            import inspect

            try:
                self._head_takes_payload = "payload_kg" in inspect.signature(head.predict).parameters  # type: ignore[attr-defined]
            except (TypeError, ValueError, AttributeError):
                self._head_takes_payload = False

    def reset(self) -> None:
        """Start a run (the payload run mean restarts)."""
        self._payload_sum, self._payload_n = 0.0, 0
        self._payload_used = None
        self.last_head_speed = math.nan
        reset = getattr(self.head, "reset", None)
        if callable(reset):
            reset()

    @property
    def payload_estimate_kg(self) -> float | None:
        """The payload estimate (kg) behind the latest ``predict``: the wrapped head's (what the
        controller reports), else the payload the rule used (None before the first)."""
        est = self._head_payload()
        return est if est is not None else self._payload_used

    @property
    def payload_run_mean_kg(self) -> float | None:
        """The run mean of the payload estimates seen so far (None before the first)."""
        return self._payload_sum / self._payload_n if self._payload_n else None

    def _head_payload(self) -> float | None:
        value = getattr(self.head, "payload_estimate_kg", None)
        try:
            number = float(np.asarray(value).reshape(-1)[-1]) if value is not None else math.nan
        except (TypeError, ValueError, IndexError):
            return None
        return number if math.isfinite(number) else None

    def predict(
        self, tokens: np.ndarray, proprio: np.ndarray, payload_kg: np.ndarray | float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Args: tokens (B, n_v, d_v), proprio (B, d_P), the windowed payload estimate (scalar or (B,)).
        Returns the rule's speed (B,) and the head's confidence (B,)."""
        tokens = np.asarray(tokens)
        b = tokens.shape[0]
        confidence = np.ones(b)
        if self.head is not None:
            if self._head_takes_payload and payload_kg is not None:
                s, c = self.head.predict(tokens, proprio, payload_kg=payload_kg)  # type: ignore[attr-defined]
            else:
                s, c = self.head.predict(tokens, proprio)  # type: ignore[attr-defined]
            confidence = np.asarray(c, np.float64).reshape(-1)
            self.last_head_speed = float(np.asarray(s, np.float64).reshape(-1)[-1])
        given = None if payload_kg is None else np.asarray(payload_kg, np.float64).reshape(-1)
        level: float | None = None  # the tracker's level follows a change; a run mean would lag it
        if given is not None and np.isfinite(given).any():
            level = float(given[np.isfinite(given)].mean())
        if given is None and (est := self._head_payload()) is not None:
            given = np.asarray([est])
        if given is not None:
            finite = given[np.isfinite(given)]
            self._payload_sum += float(finite.mean()) if len(finite) else 0.0
            self._payload_n += 1 if len(finite) else 0
        m = level if level is not None else (self.payload_run_mean_kg or 0.0)
        self._payload_used = m
        clusters = self.hazard.kmeans.assign(pool_tokens(tokens))
        price = self.fall_cost_s if self._given else None  # None: the run's own, per payload
        speed = np.asarray([self.hazard.best_speed(int(k), m, price) for k in clusters])
        return speed, confidence


@dataclass
class FallOdometer:
    """``Σ λ·Δx`` along a run: the predicted probability of a fall over what was driven.

    Counted per camera frame, as training counts its rows (:func:`panos.hazard.fit.row_exposure`):
    each frame's interval to the next (at most ``max_dt_s``) adds the hazard per metre at the context
    of the ground under the feet, commanded speed and payload estimate times the metres walked in it
    (odometry speed × interval). The ground's context is that of the frame the hazard's
    ``context_lag_m`` back along the run (the first frame's until the run has walked that far), as
    the hazard was fitted (:func:`panos.data.contexts.trailing_contexts`). The run's fall
    probability is ``1 − exp(−Σ λ·Δx)``; the run-up before the first frame is not counted.
    """

    hazard: RunHazard
    max_dt_s: float = 0.5
    expected_falls: float = 0.0
    metres: float = 0.0
    _last: tuple[int, float, float] | None = field(default=None, repr=False)
    """(stamp ns, λ per metre, odometry speed) of the previous frame."""
    _trail: deque[tuple[float, int]] = field(default_factory=deque, repr=False)
    """(metres walked at the frame, its context) of the frames not yet the lag behind the robot, and
    the latest one that is (one per place: standing adds none)."""
    _first: int | None = field(default=None, repr=False)
    """The run's first frame's context: the ground's until the run has walked the lag."""

    def reset(self) -> None:
        """Start a run."""
        self.expected_falls = 0.0
        self.metres = 0.0
        self._last = None
        self._trail = deque()
        self._first = None

    def _ground_context(self, context: int) -> int:
        """The context of the ground under the feet, given the current frame's: the latest frame's
        at least the lag behind (:func:`panos.data.contexts.trailing_contexts`, as fitted)."""
        lag = self.hazard.model.context_lag_m
        if lag <= 0.0:
            return context
        if self._first is None:
            self._first = context
        trail = self._trail
        if trail and trail[-1][0] == self.metres:
            trail[-1] = (self.metres, context)  # the same place: the latest frame there stands for it
        else:
            trail.append((self.metres, context))
        behind = self.metres - lag
        while len(trail) > 1 and trail[1][0] <= behind:
            trail.popleft()
        return trail[0][1] if trail[0][0] <= behind else self._first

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
            self.hazard.rate(self._ground_context(self.hazard.context(tokens)), v, m),
            float(v_applied_mps),
        )

    @property
    def fall_probability(self) -> float:
        """``1 − exp(−Σ λ·Δx)``."""
        return float(-math.expm1(-self.expected_falls))
