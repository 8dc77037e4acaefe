"""The load on the trunk: a box on the top plate, and its changes along a walk.

A constant payload is a body welded to the trunk (mass, box inertia, a box that touches the ground
only in a fall). A payload *schedule* (``WorldConfig.payload_schedule``: pick-ups and drops at
given x) builds the same body and changes its mass and inertia while the robot walks: the change
is ramped linearly over :data:`PAYLOAD_RAMP_S` (a 3 kg load that appeared within one 2.5 ms step
would be an impulse no field robot meets: an operator sets a load down over a fraction of a
second), and the model's derived constants are recomputed after each step of the ramp
(``mj_setConst`` on a scratch ``MjData``, so the walking state is untouched). The box collides
with the ground whenever it has mass. A world without a schedule is built exactly as before.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import mujoco

if TYPE_CHECKING:  # the world imports this module to build the body
    from panos.sim.world import World, WorldConfig

#: Seconds over which a scheduled change of the load is ramped.
PAYLOAD_RAMP_S = 0.5
#: Mass limits of the simulated load (kg).
PAYLOAD_MAX_KG = 5.0
#: Height of the trunk's top plate above the trunk frame (m).
TRUNK_TOP_Z = 0.057
PAYLOAD_BODY = "payload"
PAYLOAD_GEOM = "payload_geom"


@dataclass(frozen=True)
class PayloadChange:
    """The load becomes ``kg`` once the trunk passes ``x_m`` (a pick-up or a drop)."""

    x_m: float
    kg: float


def parse_payload_change(spec: str) -> PayloadChange:
    """``X_M:KG`` (e.g. ``9:3``: 3 kg from x = 9 m on) as a :class:`PayloadChange`.

    Raises:
        ValueError: not two finite numbers, or a mass outside [0, 5] kg.
    """
    x_s, sep, kg_s = spec.partition(":")
    try:
        if not sep:
            raise ValueError
        change = PayloadChange(float(x_s), float(kg_s))
    except ValueError:
        raise ValueError(f"a payload change is X_M:KG (e.g. 9:3), got {spec!r}") from None
    if not (math.isfinite(change.x_m) and math.isfinite(change.kg)):
        raise ValueError(f"a payload change needs finite numbers, got {spec!r}")
    if not 0.0 <= change.kg <= PAYLOAD_MAX_KG:
        raise ValueError(f"payload change {spec!r}: the mass must be within [0, {PAYLOAD_MAX_KG:g}] kg")
    return change


def schedule_of(changes: Sequence[PayloadChange | Sequence[float]]) -> tuple[tuple[float, float], ...]:
    """Changes as ``((x_m, kg), …)`` sorted by x (the form ``WorldConfig`` and ``metrics.json`` keep)."""
    pairs = [(c.x_m, c.kg) if isinstance(c, PayloadChange) else (float(c[0]), float(c[1])) for c in changes]
    for x, kg in pairs:
        if not (math.isfinite(x) and 0.0 <= kg <= PAYLOAD_MAX_KG):
            raise ValueError(
                f"payload change ({x}, {kg}): x finite and mass within [0, {PAYLOAD_MAX_KG:g}] kg"
            )
    return tuple(sorted(pairs, key=lambda p: p[0]))


def box_inertia(mass: float, half_size: Sequence[float]) -> list[float]:
    """Principal inertia of a solid box of ``mass`` and half extents ``half_size``."""
    hx, hy, hz = half_size
    return [mass / 3 * (hy * hy + hz * hz), mass / 3 * (hx * hx + hz * hz), mass / 3 * (hx * hx + hy * hy)]


def add_payload(spec: mujoco.MjSpec, cfg: WorldConfig) -> None:
    """Weld the payload box to the trunk (none when the load is 0 kg throughout the walk)."""
    if not 0.0 <= cfg.payload_kg <= PAYLOAD_MAX_KG:
        raise ValueError(f"payload_kg must be within [0, {PAYLOAD_MAX_KG:g}], got {cfg.payload_kg}")
    schedule = schedule_of(cfg.payload_schedule)
    if cfg.payload_kg <= 0.0 and not any(kg > 0 for _, kg in schedule):
        return
    hx, hy, hz = cfg.payload_half_size_m
    m = cfg.payload_kg
    body = spec.body("base").add_body(
        name=PAYLOAD_BODY, pos=[cfg.payload_xy_m[0], cfg.payload_xy_m[1], TRUNK_TOP_Z + hz]
    )
    body.explicitinertial = True
    body.mass = m
    body.inertia = box_inertia(m, cfg.payload_half_size_m)
    body.add_geom(
        name=PAYLOAD_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx, hy, hz],
        mass=0.0,
        rgba=[0.85, 0.25, 0.15, 1.0],
        contype=1 if m > 0 else 0,
        conaffinity=0,
    )


class PayloadSchedule:
    """Carries out a world's payload schedule while the robot walks.

    Args:
        world: a world built with ``payload_schedule`` (its payload body exists).
        control_dt: the control period; :meth:`update` is called once per tick.
        ramp_s: how long each change takes.
    """

    def __init__(self, world: World, control_dt: float, ramp_s: float = PAYLOAD_RAMP_S) -> None:
        cfg = world.config
        self.changes = [PayloadChange(x, kg) for x, kg in schedule_of(cfg.payload_schedule)]
        self.start_kg = float(cfg.payload_kg)
        self.mass_kg = self.start_kg
        self.ramp_ticks = max(1, round(ramp_s / control_dt))
        self.ramp_s = self.ramp_ticks * control_dt
        self._model = world.model
        self._half = cfg.payload_half_size_m
        self._body = world.model.body(PAYLOAD_BODY).id if self.changes else -1
        self._geom = world.model.geom(PAYLOAD_GEOM).id if self.changes else -1
        self._scratch = mujoco.MjData(world.model) if self.changes else None
        self._next = 0
        self._ramp: tuple[float, float, int] | None = None  # from, to, ticks done
        self.applied: list[dict[str, float]] = []
        """The changes begun so far: x where each began, its masses and time (s)."""

    def reset_at(self, x_m: float) -> None:
        """A walk (re)starts at ``x_m``: the load is at once what the schedule says there."""
        self._ramp = None
        self._next = sum(1 for c in self.changes if c.x_m <= x_m)
        if self.changes:
            self._set(self.changes[self._next - 1].kg if self._next else self.start_kg)

    def update(self, x_m: float, t_s: float) -> dict[str, Any] | None:
        """Advance the schedule at trunk position ``x_m``; a ``payload_change`` event when one begins."""
        event = None
        if self._ramp is None and self._next < len(self.changes) and x_m >= self.changes[self._next].x_m:
            change = self.changes[self._next]
            self._next += 1
            self._ramp = (self.mass_kg, change.kg, 0)
            event = {
                "event": "payload_change",
                "x_m": x_m,
                "from_kg": self.mass_kg,
                "to_kg": change.kg,
                "ramp_s": self.ramp_s,
            }
            self.applied.append({"x_m": x_m, "from_kg": self.mass_kg, "to_kg": change.kg, "t_s": t_s})
        if self._ramp is not None:
            lo, hi, done = self._ramp
            done += 1
            self._set(lo + (hi - lo) * done / self.ramp_ticks)
            self._ramp = None if done >= self.ramp_ticks else (lo, hi, done)
        return event

    def _set(self, kg: float) -> None:
        m = self._model
        self.mass_kg = float(kg)
        m.body_mass[self._body] = kg
        m.body_inertia[self._body] = box_inertia(kg, self._half)
        # the box is a contact shape only while it is there
        m.geom_contype[self._geom] = 1 if kg > 0 else 0
        assert self._scratch is not None
        mujoco.mj_setConst(m, self._scratch)
