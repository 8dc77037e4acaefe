"""`panos sim ...`: list courses, collect teleop bags, run a controller over a course.

Every option is checked before the simulation starts (course, controller speeds, schedule length,
``--out``): a bad one is refused at once, not after minutes of simulation.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from panos.errors import PanosError, UsageError, check_out_dir

if TYPE_CHECKING:
    from panos.sim.courses import Course

#: Highest speed a ``constant:``/``schedule:`` controller may ask for (m/s): the runner clamps
#: commands to ``panos.sim.runner.CMD_MAX_MPS`` (1.5), so a higher one would be silently lower.
MAX_SPEED_MPS = 1.5


def _course(name: str) -> Course:
    """The course, or a usage error listing the known ones."""
    from panos.sim.courses import COURSES, get_course

    if name not in COURSES:
        raise UsageError(
            f"unknown course {name!r}",
            "--course",
            f"choose one of {', '.join(sorted(COURSES))} (`panos sim courses` shows them)",
        )
    return get_course(name)


def _finite(value: float, option: str, low: float | None = None) -> None:
    if not math.isfinite(value) or (low is not None and value < low):
        bound = f" and >= {low:g}" if low is not None else ""
        raise UsageError(f"{option} must be finite{bound}, got {value}", option, "give a number")


def _payload_schedule(specs: list[str] | None) -> tuple[tuple[float, float], ...]:
    """``--payload-change X_M:KG`` options as a schedule (a usage error names the bad one)."""
    from panos.sim.payload import parse_payload_change, schedule_of

    try:
        return schedule_of([parse_payload_change(spec) for spec in specs or ()])
    except ValueError as exc:
        raise UsageError(str(exc), "--payload-change", "give X_M:KG, e.g. 9:3") from None


def _check_speeds(spec: str, course: Course) -> None:
    """Refuse non-finite, negative or too-high speeds and a schedule that does not fit the course."""
    kind, _, arg = spec.partition(":")
    if kind not in {"constant", "schedule"} or not arg:
        return  # model:RUN and malformed specs are checked by parse_controller
    try:
        speeds = [float(v) for v in arg.split(",")]
    except ValueError:
        return  # parse_controller names the bad number
    bad = [v for v in speeds if not (math.isfinite(v) and 0.0 <= v <= MAX_SPEED_MPS)]
    if bad:
        raise UsageError(
            f"speed {bad[0]} in {spec!r} is not in [0, {MAX_SPEED_MPS:g}] m/s",
            "--controller",
            f"give finite speeds from 0 to {MAX_SPEED_MPS:g} m/s",
        )
    if kind == "constant" and len(speeds) != 1:
        raise UsageError(f"constant takes one speed, got {len(speeds)}", "--controller", "give constant:V")
    if kind == "schedule" and len(speeds) != len(course.patches):
        names = ", ".join(p.name for p in course.patches)
        raise UsageError(
            f"schedule has {len(speeds)} speeds but course {course.name!r} has {len(course.patches)} patches",
            "--controller",
            f"give one speed per patch, in order: {names}",
        )


sim_app = typer.Typer(
    help="Simulated Go2: courses, teleop data collection, closed-loop runs.", no_args_is_help=True
)


@sim_app.command("courses")
def courses_cmd(as_json: bool = typer.Option(False, "--json", help="Print the layout as JSON.")) -> None:
    """List the courses and their patch layout."""
    from panos.sim.courses import list_courses

    courses = list_courses()
    if as_json:
        typer.echo(
            json.dumps(
                [
                    {
                        "name": c.name,
                        "description": c.description,
                        "length_m": c.length_m,
                        "patches": [
                            {
                                "name": p.name,
                                "terrain": p.terrain,
                                "x_start": p.x_start,
                                "x_end": p.x_end,
                                "length_m": p.length_m,
                                "friction": p.spec.friction,
                            }
                            for p in c.patches
                        ],
                    }
                    for c in courses
                ],
                indent=2,
            )
        )
        return
    from rich.console import Console
    from rich.table import Table

    console = Console()
    for c in courses:
        table = Table(title=f"{c.name} ({c.length_m:g} m): {c.description}", title_justify="left")
        for col in ("patch", "terrain", "x start (m)", "x end (m)", "friction", "stone caps (cm)"):
            table.add_column(col)
        for p in c.patches:
            st = p.spec.stones
            caps = f"{100 * st.height_m[0]:.1f}-{100 * st.height_m[1]:.1f}" if st else "flat"
            if st and st.max_height_ratio is not None:
                caps += f", h <= {st.max_height_ratio:g} x footprint"
            table.add_row(p.name, p.terrain, f"{p.x_start:g}", f"{p.x_end:g}", f"{p.spec.friction:g}", caps)
        console.print(table)


@sim_app.command("collect")
def collect_cmd(
    out: Path | None = typer.Option(
        None, "--out", help="Bag directory to create (ROS 2, MCAP); with --plan, the plan's folder."
    ),
    course: str = typer.Option("mixed", "--course"),
    payload_kg: float = typer.Option(0.0, "--payload-kg", min=0.0, max=5.0),
    duration: float = typer.Option(60.0, "--duration", help="Simulated seconds.", min=0.1),
    seed: int = typer.Option(0, "--seed"),
    speed_range: tuple[float, float] = typer.Option(
        (0.2, 1.2), "--speed-range", help="Forward speeds LO HI (m/s)."
    ),
    camera: bool = typer.Option(True, "--camera/--no-camera"),
    operator: str = typer.Option(
        "random", "--operator", help="random (held random speeds) | per-patch (one speed per patch crossing)."
    ),
    speed_grid: str | None = typer.Option(
        None,
        "--speed-grid",
        help="per-patch: speeds V1,V2,... for all terrains (default: a grid per terrain).",
    ),
    plan: Path | None = typer.Option(
        None, "--plan", help="Collection plan (YAML/JSON CollectPlan): record its bags into the --out folder."
    ),
    jobs: int = typer.Option(1, "--jobs", min=1, help="--plan: bags recorded in parallel."),
    report_only: bool = typer.Option(
        False,
        "--report-only",
        help="--plan: record nothing, (re)write plan.json / plan.md from the done bags.",
    ),
    cache: bool = typer.Option(
        False,
        "--cache",
        help="--plan: record into the content-addressed collection cache ($PANOS_CACHE, default "
        "~/.cache/panos), where `panos evaluate` finds the bags (instead of --out).",
    ),
    stall_recovery: bool = typer.Option(
        True,
        "--stall-recovery/--no-stall-recovery",
        help="The robot's own stall recovery (off: bags as recorded before it existed). With --plan, "
        "the plan's stall_recovery field decides.",
    ),
    payload_change: list[str] | None = typer.Option(
        None,
        "--payload-change",
        help="X_M:KG: the load becomes KG once the trunk passes x = X_M (repeatable: 9:3 picks up 3 kg "
        "at 9 m, 9:0 drops it; ramped over 0.5 s).",
    ),
) -> None:
    """Teleop-style driving (random held speeds, or one speed per patch), written as ROS 2 MCAP bags."""
    if plan is not None:
        if (out is None) == (not cache):
            raise UsageError("--plan needs --out DIR or --cache (one of them)", "--out", "give one")
        _collect_plan(plan, out, jobs, report_only)  # a plan's folder is resumed, so it may exist
        return
    if out is None or cache:
        raise UsageError("--out DIR is required (--cache is for --plan)", "--out", "give --out DIR")
    check_out_dir(out, must_not_exist=True)  # bags are never overwritten
    schedule = _payload_schedule(payload_change)
    _course(course)
    _finite(payload_kg, "--payload-kg", 0.0)
    _finite(duration, "--duration", 0.0)
    lo, hi = speed_range
    _finite(lo, "--speed-range", 0.0)
    _finite(hi, "--speed-range", 0.0)
    if lo > hi:
        raise UsageError(
            f"--speed-range LO HI needs LO <= HI, got {lo:g} {hi:g}", "--speed-range", "swap them"
        )
    from panos.sim.collect import collect

    grid = None
    if speed_grid is not None:
        try:
            grid = [float(v) for v in speed_grid.split(",")]
        except ValueError as exc:
            raise typer.BadParameter(f"not a comma-separated list of speeds: {speed_grid!r}") from exc
    try:
        summary = collect(
            course,
            payload_kg,
            duration,
            seed,
            out,
            speed_range=speed_range,
            camera=camera,
            operator=operator,
            speed_grid=grid,
            stall_recovery=stall_recovery,
            payload_schedule=schedule,
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    typer.echo(
        json.dumps(
            {
                "bag": str(out),
                "falls": summary["falls"],
                "laps": summary["laps"],
                "stall_recoveries": summary["stall_recoveries"],
                "counts": summary["counts"],
            },
            indent=2,
        )
    )


def _collect_plan(plan_path: Path, out: Path | None, jobs: int, report_only: bool = False) -> None:
    """Record a plan's missing bags into ``out`` (None: the collection cache) and write its report."""
    from pydantic import ValidationError

    from panos.config import load_config
    from panos.sim.plan import CollectPlan, collection_dir, plan_report, run_plan

    if not plan_path.exists():
        raise typer.BadParameter(f"plan file not found: {plan_path}", param_hint="--plan")
    try:
        plan = load_config(CollectPlan, plan_path)
    except (ValidationError, ValueError) as exc:
        raise typer.BadParameter(f"{plan_path}: {exc}", param_hint="--plan") from exc
    if out is None:
        out = collection_dir(plan)
        typer.echo(f"collection cache folder: {out}", err=True)

    def progress(done: int, total: int, name: str) -> None:
        typer.echo(f"[{done}/{total}] {name or 'resuming'}", err=True)

    if not report_only:
        try:
            run_plan(plan, out, jobs=jobs, progress=progress)
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="--out") from exc
    elif not out.is_dir():
        raise typer.BadParameter(f"no collection folder {out}", param_hint="--out")
    report = plan_report(plan, out)
    typer.echo(
        json.dumps(
            {
                "out": str(out),
                "bags_done": report["bags_done"],
                "bags_planned": report["bags_planned"],
                "recorded_hours": round(report["recorded_hours"], 3),
                "falls": report["falls"],
                "cells_reached": sum(c["reached"] for c in report["coverage"]),
                "cells": len(report["coverage"]),
            },
            indent=2,
        )
    )


@sim_app.command("run")
def run_cmd(
    out: Path = typer.Option(..., "--out", help="Run directory (metrics.json, timeseries.csv, run.png)."),
    course: str = typer.Option("mixed", "--course"),
    payload_kg: float = typer.Option(0.0, "--payload-kg", min=0.0, max=5.0),
    controller: str = typer.Option(
        ..., "--controller", help="constant:V | schedule:V1,V2,... | model:RUN_DIR"
    ),
    seed: int = typer.Option(0, "--seed"),
    camera: bool | None = typer.Option(
        None, "--camera/--no-camera", help="Default: as the controller needs."
    ),
    record: Path | None = typer.Option(None, "--record", help="Write every decision to FILE.mcap."),
    view: bool = typer.Option(False, "--view", help="Serve the live view (Foxglove, ws://127.0.0.1:8765)."),
    stall_recovery: bool = typer.Option(
        True,
        "--stall-recovery/--no-stall-recovery",
        help="The robot's own stall recovery, counted in metrics.json (off: runs as before it existed).",
    ),
    payload_change: list[str] | None = typer.Option(
        None,
        "--payload-change",
        help="X_M:KG: the load becomes KG once the trunk passes x = X_M (repeatable: 9:3 picks up 3 kg "
        "at 9 m, 9:0 drops it; ramped over 0.5 s).",
    ),
    fall_cost_s: float | None = typer.Option(
        None,
        "--fall-cost-s",
        min=0.0,
        help="model: the price of a fall in seconds: follow the rule 1/v + C·λ on the live hazard curve at "
        "this price instead of the head trained at the training price.",
    ),
) -> None:
    """Walk a course under a speed controller and score it."""
    check_out_dir(out)  # before the simulation: its results must have somewhere to go
    schedule = _payload_schedule(payload_change)
    crs = _course(course)
    _finite(payload_kg, "--payload-kg", 0.0)
    _check_speeds(controller, crs)
    from panos.sim.controllers import parse_controller
    from panos.sim.runner import run_course

    if controller.startswith("model:"):
        from panos.train.cli import check_run_dir

        check_run_dir(Path(controller.removeprefix("model:")))
    from panos.runtime.controller import SensorMismatchError

    try:
        ctrl = parse_controller(controller, fall_cost_s=fall_cost_s)
    except PanosError:
        raise
    except SensorMismatchError as exc:  # a model for another robot: a refusal, not a usage error
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    except Exception as exc:
        if controller.startswith("model:"):
            from panos.train.cli import run_file_error

            error = run_file_error(exc, Path(controller.removeprefix("model:")))
            if error is not exc:
                raise error from exc
        if not isinstance(exc, (ValueError, RuntimeError, FileNotFoundError)):
            raise
        raise UsageError(
            str(exc), "--controller", "give constant:V, schedule:V1,V2,... or model:RUN_DIR"
        ) from exc
    from panos.runtime.extras import MissingExtraError

    try:
        if record is not None or view:  # the live view / flight recorder (panos.runtime.view)
            from panos.runtime.view import DecisionView, RecordedController

            ctrl = RecordedController(ctrl, DecisionView(record, live=view))  # type: ignore[assignment]
        metrics = run_course(
            course,
            payload_kg,
            ctrl,
            seed,
            out_dir=out,
            camera=camera,
            stall_recovery=stall_recovery,
            payload_schedule=schedule,
        )
    except (SensorMismatchError, MissingExtraError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    finally:
        getattr(ctrl, "close", lambda: None)()
    keys = (
        "fell",
        "fall_reason",
        "fall_x_m",
        "completion_time_s",
        "mean_speed_mps",
        "jerk_mean",
        "mean_slip",
        "vibration_cost_cm",
        "stall_recoveries",
        "real_time_factor",
    )
    shown = {k: metrics[k] for k in keys}
    for key in ("payload_schedule", "payload_follow_s", "payload_estimate_kg"):
        if key in metrics:
            shown[key] = metrics[key]
    typer.echo(json.dumps(shown, indent=2))


def register(app: typer.Typer) -> None:
    """Add the `sim` sub-group to the main `panos` app."""
    app.add_typer(sim_app, name="sim")
