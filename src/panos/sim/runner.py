"""Closed-loop course runs: a controller walks a course start to end (or falls), scored.

:func:`run_course` is the API the evaluation harness calls in worker processes.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from panos.config import atomic_write_json
from panos.sim.controllers import ControlObservation, SpeedController, parse_controller
from panos.sim.courses import get_course
from panos.sim.falls import FALL_RULES_VERSION
from panos.sim.messages import Message, stamp_ns
from panos.sim.recovery import StallRecoveryConfig
from panos.sim.report import RunTrace, compute_metrics, payload_follow_s, write_plot, write_timeseries
from panos.sim.session import CMD_SLEW_MPS_PER_TICK, SessionConfig, SimSession
from panos.sim.world import WorldConfig, world_for_run

#: Commands are clamped to this range (m/s); NaN becomes 0.
CMD_MAX_MPS = 1.5


def run_course(
    course: str,
    payload_kg: float,
    controller: SpeedController | str,
    seed: int,
    out_dir: str | Path | None = None,
    camera: bool | None = None,
    *,
    max_time_s: float | None = None,
    world: WorldConfig | None = None,
    plot: bool = True,
    stall_recovery: bool | StallRecoveryConfig = True,
    payload_schedule: Sequence[Sequence[float]] = (),
) -> dict[str, Any]:
    """Walk ``course`` from its run-up to its end under ``controller``; return the metrics.

    Args:
        course: course name.
        payload_kg: payload on the trunk (0 to 5 kg).
        controller: a :class:`SpeedController` or a spec string for :func:`parse_controller`.
        seed: world and initial-state seed (same seed, same run, bit for bit).
        out_dir: if given, ``metrics.json``, ``timeseries.csv`` and ``run.png`` are written there.
        camera: render the camera; None = ``controller.needs_camera``.
        max_time_s: give up (a fall, reason ``timeout``) after this much simulated time; default
            generous for a 0.1 m/s walk.
        world: extra world settings (payload position, camera, dynamics); ``course``,
            ``payload_kg`` and ``seed`` override its fields.
        plot: write ``run.png`` (when ``out_dir`` is given).
        stall_recovery: the robot's own stall recovery (:mod:`panos.sim.recovery`): on (default),
            off (``False``: the runs made before it existed, bit for bit) or explicit settings.
        payload_schedule: changes of the load along the walk, ``[(x_m, kg), …]`` (a pick-up or a
            drop; :mod:`panos.sim.payload`); ``payload_kg`` is the load at the start.

    Returns:
        The metrics dict (keys documented in :func:`panos.sim.report.compute_metrics`).
    """
    spec = controller if isinstance(controller, str) else repr(controller)
    ctrl = parse_controller(controller) if isinstance(controller, str) else controller
    use_camera = bool(ctrl.needs_camera) if camera is None else bool(camera)
    wcfg = world_for_run(world, course, payload_kg, seed, payload_schedule)
    # Built-in controllers read no messages; skipping them is what makes metrics-only runs fast. A
    # camera run builds them anyway, so its cost is that of a run that uses the camera.
    needs_messages = bool(getattr(ctrl, "needs_messages", True)) or use_camera
    recovery = (
        stall_recovery
        if isinstance(stall_recovery, StallRecoveryConfig)
        else StallRecoveryConfig(enabled=bool(stall_recovery))
    )
    session = SimSession(
        SessionConfig(world=wcfg, camera=use_camera, messages=needs_messages, recovery=recovery)
    )
    crs = get_course(course)
    if max_time_s is None:
        max_time_s = (crs.length_m - crs.start_x_m) / 0.1 + 30.0
    rng = np.random.default_rng(seed)
    wall0 = time.perf_counter()
    session.reset(crs.start_x_m, rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng)
    ctrl.reset(crs)
    trace = RunTrace.empty()
    pending: list[Message] = []
    if needs_messages:
        pending.append(
            session.metadata(
                {"robot": "go2", "course": course, "payload_kg": payload_kg, "seed": seed, "controller": spec}
            )
        )
        pending.append(session.event({"event": "start", "x_m": float(crs.start_x_m)}))
    # A controller that names the topics it reads gets only those (``SpeedController.topics``).
    wanted = getattr(ctrl, "topics", None)
    topics = None if wanted is None else frozenset(wanted)
    cmd = 0.0
    fall: str | None = None
    try:
        while True:
            x = float(session.robot.base_pos()[0])
            obs = ControlObservation(t_s=session.t_s, x_m=x, messages=pending, stamp_ns=stamp_ns(session.t_s))
            target = float(ctrl.command(obs))
            if not np.isfinite(target):
                target = 0.0
            target = float(np.clip(target, 0.0, CMD_MAX_MPS))
            cmd += float(np.clip(target - cmd, -CMD_SLEW_MPS_PER_TICK, CMD_SLEW_MPS_PER_TICK))
            out = session.tick(cmd, 0.0, session.steering())
            pending = out.messages if topics is None else out.messages_on(topics)
            trace.add(out, target, getattr(ctrl, "payload_estimate_kg", None))
            if out.fall is not None:
                fall = out.fall
                break
            if out.position[0] >= crs.length_m:
                break
            if session.t_s >= max_time_s:
                fall = "timeout"
                break
    finally:
        session.close()
    wall = time.perf_counter() - wall0
    metrics = compute_metrics(trace, crs, fall, wall_time_s=wall)
    metrics.update(
        {
            "course": course,
            "payload_kg": float(payload_kg),
            "seed": int(seed),
            "controller": spec,
            "camera": use_camera,
            "stall_recovery": recovery.enabled,
            "fall_rules": FALL_RULES_VERSION,
            # counted, never hidden: each one is a manoeuvre the robot's own layer made
            "stall_recoveries": session.recovery.total,
            "stall_recovery_x_m": [round(ev.x_m, 3) for ev in session.recovery.events],
            # stumbles: the trunk dipped under the near-miss height and the robot walked on
            "near_misses": session.near_misses,
        }
    )
    if wcfg.payload_schedule:
        metrics.update(_payload_figures(trace, wcfg.payload_schedule, session.payload.applied))
    if hasattr(ctrl, "payload_estimate_run_mean_kg"):
        # A model controller's payload estimate, mean over the run (None: the head has no estimator).
        metrics["payload_estimate_kg"] = ctrl.payload_estimate_run_mean_kg
    for key in ("predicted_fall_prob", "fall_cost_s"):
        if hasattr(ctrl, key):  # a model controller's own hazard along the run, its price of a fall
            metrics[key] = getattr(ctrl, key)
    if out_dir is not None:
        run_dir = Path(out_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(run_dir / "metrics.json", metrics)
        write_timeseries(trace, run_dir / "timeseries.csv")
        if plot:
            write_plot(trace, crs, metrics, run_dir / "run.png")
    return metrics


def _payload_figures(
    trace: RunTrace, schedule: Sequence[tuple[float, float]], applied: list[dict[str, float]]
) -> dict[str, Any]:
    """``payload_schedule``, each change as it happened, and the time the estimate took to follow."""
    changes = []
    for i, ch in enumerate(applied):
        until = applied[i + 1]["t_s"] if i + 1 < len(applied) else None
        changes.append({**ch, "follow_s": payload_follow_s(trace, ch["t_s"], ch["to_kg"], until)})
    return {
        "payload_schedule": [[x, kg] for x, kg in schedule],
        "payload_changes": changes,
        # the first change's (a pick-up or drop scenario has one); None: never followed or not reached
        "payload_follow_s": changes[0]["follow_s"] if changes else None,
    }
