"""Teleop-style data collection into a ROS 2 MCAP bag (``panos sim collect``).

A simulated operator drives the robot down the course, slewed like the Go2 driver, with steering
that keeps the robot on the course. Two operators:

- ``random`` (default): a forward speed drawn at random from the speed range and held for a random
  span (2-6 s), whatever the ground.
- ``per-patch``: one speed for each whole patch crossing, drawn from a grid per terrain that
  oversamples the band where the hazard changes (:class:`PerPatchOperator`). The operator knows the
  course layout (it is the operator, not the model): it sets a patch's speed a little before the
  patch starts, so the robot enters and crosses it at that one command.

A fall is recorded as an event and the robot is reset a few metres back; at the course end it
restarts from the beginning (a new lap), so any duration works. Both operators record, for
reporting only, a ``patch`` event on ``/sim/events`` when the robot enters a patch at its start
(``phase: enter``, with the operator's command) and when it leaves it (``phase: exit``); the
training pipeline reads only the fall/reset/start events and the bag's payload tag, never these.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from panos.progress import Progress
from panos.sim.bag import BagSink
from panos.sim.courses import get_course
from panos.sim.recovery import RECOVERY_VERSION, StallRecoveryConfig
from panos.sim.session import CMD_SLEW_MPS_PER_TICK, SessionConfig, SimSession
from panos.sim.world import WorldConfig, world_for_run


@dataclass(frozen=True)
class TeleopConfig:
    """The simulated operator.

    Attributes:
        speed_range_mps: forward speeds are drawn uniformly from this range.
        hold_s: each speed is held for a span drawn uniformly from this range.
        reset_back_m: after a fall the robot restarts this far behind the fall (not before the
            course's start).
    """

    speed_range_mps: tuple[float, float] = (0.2, 1.2)
    hold_s: tuple[float, float] = (2.0, 6.0)
    reset_back_m: float = 3.0


#: The operators ``collect`` knows.
OPERATORS: tuple[str, ...] = ("random", "per-patch")


def _default_grids() -> dict[str, list[float]]:
    # Hard patches: every 0.05 m/s inside 0.4-0.9 (where benchmarks/course.py shows the per-crossing
    # hazard change with speed and payload), one step below and two above it. Easy patches: a wide
    # grid up to 1.2 m/s, so that "concrete is safe fast" is in the data too.
    hard = [0.3, *[round(0.4 + 0.05 * i, 2) for i in range(11)], 1.0, 1.1]
    easy = [0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2]
    return {"gravel": hard, "pebble": list(hard), "concrete": easy, "grass": list(easy)}


class PerPatchOperator(BaseModel):
    """The ``per-patch`` operator: one speed held over each whole patch crossing.

    Attributes:
        grids_mps: per terrain, the speeds a crossing's command is drawn from (uniformly over the
            list: a value listed twice is drawn twice as often, so a dense stretch oversamples).
        default_grid_mps: the grid of a terrain missing from ``grids_mps``.
        lead_m: a slower next patch's speed is commanded this far before the patch starts (the
            slew and the gait take ~0.3 m to settle), so the whole crossing runs at it; a faster
            one's only once the robot is on it.
    """

    model_config = ConfigDict(extra="forbid")

    grids_mps: dict[str, list[float]] = Field(default_factory=_default_grids)
    default_grid_mps: list[float] = Field(default_factory=lambda: [0.4, 0.6, 0.8, 1.0])
    lead_m: float = Field(default=0.4, ge=0.0, le=3.0)

    @field_validator("grids_mps")
    @classmethod
    def _grids_valid(cls, v: dict[str, list[float]]) -> dict[str, list[float]]:
        for terrain, grid in v.items():
            if not grid or any(not 0.0 < s <= 1.5 for s in grid):
                raise ValueError(f"grid of {terrain!r} must be non-empty speeds in (0, 1.5] m/s, got {grid}")
        return v

    @field_validator("default_grid_mps")
    @classmethod
    def _default_valid(cls, v: list[float]) -> list[float]:
        if not v or any(not 0.0 < s <= 1.5 for s in v):
            raise ValueError(f"default_grid_mps must be non-empty speeds in (0, 1.5] m/s, got {v}")
        return v

    def grid(self, terrain: str) -> list[float]:
        """The speeds a crossing of ``terrain`` is drawn from."""
        return self.grids_mps.get(terrain, self.default_grid_mps)


def make_operator(
    speed_grid: Sequence[float] | Mapping[str, Sequence[float]] | None = None,
    operator_options: Mapping[str, Any] | None = None,
) -> PerPatchOperator:
    """The ``per-patch`` operator from ``collect``'s keyword arguments.

    ``speed_grid`` is one grid for every terrain (a sequence) or grids per terrain (a mapping; the
    others keep their defaults); ``operator_options`` are :class:`PerPatchOperator` fields, and may
    carry the grid as ``speed_grid`` too (a benchmark config passes one options dict through).

    Raises:
        pydantic.ValidationError: an unknown option or an invalid grid.
    """
    options = dict(operator_options or {})
    if "speed_grid" in options:
        grid_option = options.pop("speed_grid")
        speed_grid = grid_option if speed_grid is None else speed_grid
    op = PerPatchOperator.model_validate(options)
    if speed_grid is None:
        return op
    if isinstance(speed_grid, Mapping):
        grids = {**op.grids_mps, **{str(k): [float(x) for x in g] for k, g in speed_grid.items()}}
        return PerPatchOperator.model_validate({**op.model_dump(), "grids_mps": grids})
    grid = [float(x) for x in speed_grid]
    return PerPatchOperator.model_validate(
        {**op.model_dump(), "grids_mps": dict.fromkeys(op.grids_mps, grid), "default_grid_mps": grid}
    )


@dataclass(frozen=True)
class CollectConfig:
    """One collection run."""

    course: str = "mixed"
    payload_kg: float = 0.0
    duration_s: float = 60.0
    seed: int = 0
    camera: bool = True
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    world: WorldConfig = field(default_factory=WorldConfig)


def collect(
    course: str,
    payload_kg: float,
    duration_s: float,
    seed: int,
    out: str | Path,
    speed_range: tuple[float, float] = (0.2, 1.2),
    camera: bool = True,
    progress: bool = True,
    world: WorldConfig | None = None,
    *,
    operator: str = "random",
    speed_grid: Sequence[float] | Mapping[str, Sequence[float]] | None = None,
    operator_options: Mapping[str, Any] | None = None,
    stall_recovery: bool = True,
    payload_schedule: Sequence[Sequence[float]] = (),
) -> dict[str, Any]:
    """Drive the course teleop-style for ``duration_s`` simulated seconds and write a bag at ``out``.

    Args:
        course: course name.
        payload_kg: payload on the trunk (0 to 5 kg).
        duration_s: simulated seconds.
        seed: stone layout, initial states and the operator's draws.
        out: bag directory to create.
        speed_range: the ``random`` operator's speed range (m/s).
        camera: render and record the front camera.
        progress: show a progress bar.
        world: extra world settings (``course``, ``payload_kg``, ``seed`` override its fields).
        operator: ``random`` (today's operator) or ``per-patch`` (see :class:`PerPatchOperator`).
        speed_grid: ``per-patch`` only: one grid for all terrains or a grid per terrain.
        operator_options: ``per-patch``: :class:`PerPatchOperator` fields (and ``speed_grid``);
            ``random``: ``hold_s`` and ``reset_back_m`` of :class:`TeleopConfig`.
        stall_recovery: the robot's own stall recovery (:mod:`panos.sim.recovery`; off: the bags
            recorded before it existed).
        payload_schedule: changes of the load, ``[(x_m, kg), …]`` (:mod:`panos.sim.payload`): each
            is a ``payload_change`` event on ``/sim/events``; a lap restarts at ``payload_kg``.

    Returns:
        A summary: metadata, message counts per topic, number of falls and laps, and the crossings
        (``crossings``: patch, terrain, command, fell) the operator drove.

    Raises:
        FileExistsError: ``out`` exists (bags are never overwritten).
        ValueError: a bad speed range or an unknown operator.
    """
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} exists; choose a new bag directory")
    lo, hi = float(speed_range[0]), float(speed_range[1])
    if not 0.0 <= lo <= hi:
        raise ValueError(f"speed range must satisfy 0 <= lo <= hi, got {speed_range}")
    if operator not in OPERATORS:
        raise ValueError(f"unknown operator {operator!r}; use one of {', '.join(OPERATORS)}")
    per_patch = make_operator(speed_grid, operator_options) if operator == "per-patch" else None
    teleop = TeleopConfig(speed_range_mps=(lo, hi))
    if per_patch is None:
        if speed_grid is not None:
            raise ValueError("speed_grid applies to operator='per-patch' only")
        options = dict(operator_options or {})
        unknown = sorted(set(options) - {"hold_s", "reset_back_m"})
        if unknown:
            raise ValueError(f"operator 'random' takes the options hold_s, reset_back_m; got {unknown}")
        hold = tuple(float(v) for v in options.get("hold_s", teleop.hold_s))
        if len(hold) != 2 or not 0.0 < hold[0] <= hold[1]:
            raise ValueError(f"hold_s must be (lo, hi) with 0 < lo <= hi, got {options.get('hold_s')}")
        teleop = replace(
            teleop,
            hold_s=(hold[0], hold[1]),
            reset_back_m=float(options.get("reset_back_m", teleop.reset_back_m)),
        )
    elif operator_options and "reset_back_m" in operator_options:
        raise ValueError("reset_back_m is an option of operator 'random'; per-patch restarts 3 m back")
    wcfg = world_for_run(world, course, payload_kg, seed, payload_schedule)
    recovery = StallRecoveryConfig(enabled=stall_recovery)
    session = SimSession(
        SessionConfig(world=wcfg, camera=camera, messages=True, recovery=recovery, reuse_world=False)
    )
    crs = get_course(course)
    rng = np.random.default_rng(seed)
    meta: dict[str, Any] = {
        "robot": "go2",
        "simulated": True,
        "course": course,
        "payload_kg": float(payload_kg),
        "seed": int(seed),
        "speed_range_mps": [lo, hi],
        "duration_s": float(duration_s),
        "camera": bool(camera),
        "camera_rate_hz": wcfg.camera.rate_hz if camera else None,
        "patches": [
            {"name": p.name, "terrain": p.terrain, "x_start": p.x_start, "x_end": p.x_end}
            for p in crs.patches
        ],
        "operator": operator,
        "stall_recovery": RECOVERY_VERSION if stall_recovery else None,
    }
    if wcfg.payload_schedule:  # only then: the metadata of constant-load bags stays as it was
        meta["payload_schedule"] = [[x, kg] for x, kg in wcfg.payload_schedule]
    if per_patch is not None:
        meta["operator_options"] = per_patch.model_dump()
    sink = BagSink(out, session.factory)
    sink.open({"panos_sim_metadata": json.dumps(meta, sort_keys=True)}, camera=camera)
    n_ticks = round(duration_s / session.control_dt)
    falls = laps = 0
    crossings: list[dict[str, Any]] = []
    # A rich bar on a terminal; off it (a log file) a plain line every ~10 s.
    bar = Progress(
        f"collect {course} {payload_kg:g} kg", n_ticks, unit="ticks", mode=None if progress else "off"
    )
    bar.__enter__()
    # per-patch operator state: the patch whose speed is set, its speed, the patch being crossed
    planned: dict[int, float] = {}
    on_patch: int | None = None  # index of the patch entered at its start and not yet left
    set_speed = 0.0  # the operator's speed for that patch (the command at entry for ``random``)
    last_x = crs.start_x_m

    def plan_speed(idx: int) -> float:
        assert per_patch is not None
        if idx not in planned:
            planned[idx] = float(rng.choice(per_patch.grid(crs.patches[idx].terrain)))
        return planned[idx]

    try:
        session.reset(crs.start_x_m, rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng)
        sink.write(
            [session.metadata(meta), session.event({"event": "start", "x_m": crs.start_x_m, "lap": 0})]
        )
        cmd, target, hold_until = 0.0, 0.0, -1.0
        for tick_index in range(n_ticks):
            x_now = float(session.robot.base_pos()[0])
            if per_patch is None:
                if session.t_s >= hold_until:
                    target = float(rng.uniform(lo, hi))
                    hold_until = session.t_s + float(rng.uniform(*teleop.hold_s))
            else:
                here = crs.patch_index(x_now)
                ahead = crs.patch_index(x_now + per_patch.lead_m)
                # like a careful operator (and the schedule oracle): slow down before a slower patch,
                # speed up only once on a faster one, so each patch is crossed at its own speed
                target = min(plan_speed(here), plan_speed(ahead))
            cmd += float(np.clip(target - cmd, -CMD_SLEW_MPS_PER_TICK, CMD_SLEW_MPS_PER_TICK))
            tick = session.tick(cmd, 0.0, session.steering())
            sink.write_tick(tick)
            x = float(tick.position[0])
            events: list[dict[str, Any]] = []
            if on_patch is not None and x >= crs.patches[on_patch].x_end:
                p = crs.patches[on_patch]
                events.append(
                    {"event": "patch", "phase": "exit", "patch": p.name, "terrain": p.terrain, "x_m": x}
                )
                crossings.append(
                    {"patch": p.name, "terrain": p.terrain, "command_mps": set_speed, "fell": False}
                )
                on_patch = None
            for idx, p in enumerate(crs.patches):
                if last_x < p.x_start <= x and x < p.x_end:
                    on_patch = idx
                    set_speed = cmd if per_patch is None else plan_speed(idx)
                    events.append(
                        {
                            "event": "patch",
                            "phase": "enter",
                            "patch": p.name,
                            "terrain": p.terrain,
                            "x_m": x,
                            "command_mps": set_speed,
                        }
                    )
            last_x = x
            if events:
                sink.write([session.event(e) for e in events])
            if tick.fall is not None:
                falls += 1
                x_reset = max(crs.start_x_m, x - teleop.reset_back_m)
                fell_on = crs.patch_at(x)
                if on_patch is not None and crs.patches[on_patch] is fell_on:
                    crossings.append(
                        {
                            "patch": fell_on.name,
                            "terrain": fell_on.terrain,
                            "command_mps": set_speed,
                            "fell": True,
                        }
                    )
                on_patch = None
                sink.write(
                    [
                        session.event(
                            {
                                "event": "fall",
                                "reason": tick.fall,
                                "x_m": x,
                                "patch": fell_on.name,
                                "command_mps": cmd,
                            }
                        )
                    ]
                )
                session.reset(x_reset, rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng)
                sink.write([session.event({"event": "reset", "reason": "fall", "x_m": x_reset})])
                cmd = 0.0
                planned.clear()  # a restart is a new approach: new speeds from here
                last_x = x_reset
            elif x >= crs.length_m:
                laps += 1
                if on_patch is not None:  # the last patch ends at the course end
                    p = crs.patches[on_patch]
                    crossings.append(
                        {"patch": p.name, "terrain": p.terrain, "command_mps": set_speed, "fell": False}
                    )
                    on_patch = None
                session.reset(crs.start_x_m, rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng)
                sink.write(
                    [session.event({"event": "reset", "reason": "lap", "x_m": crs.start_x_m, "lap": laps})]
                )
                cmd = 0.0
                planned.clear()
                last_x = crs.start_x_m
            if tick_index % 50 == 49:  # 1 s of simulation: cheap enough, frequent enough
                bar.update(tick_index + 1, note=f"{falls} fall(s)")
        bar.update(n_ticks, note=f"{falls} fall(s)")
    finally:
        bar.__exit__(*sys.exc_info())
        sink.close()
        session.close()
    return {
        "metadata": meta,
        "counts": dict(sink.counts),
        "falls": falls,
        "laps": laps,
        "crossings": crossings,
        "stall_recoveries": session.recovery.total,
        "near_misses": session.near_misses,
    }
