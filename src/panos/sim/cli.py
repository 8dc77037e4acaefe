"""`panos sim ...`: list courses, collect teleop bags, run a controller over a course."""

from __future__ import annotations

import json
from pathlib import Path

import typer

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
            table.add_row(p.name, p.terrain, f"{p.x_start:g}", f"{p.x_end:g}", f"{p.spec.friction:g}", caps)
        console.print(table)


@sim_app.command("collect")
def collect_cmd(
    out: Path = typer.Option(..., "--out", help="Bag directory to create (ROS 2, MCAP)."),
    course: str = typer.Option("mixed", "--course"),
    payload_kg: float = typer.Option(0.0, "--payload-kg", min=0.0, max=5.0),
    duration: float = typer.Option(60.0, "--duration", help="Simulated seconds.", min=0.1),
    seed: int = typer.Option(0, "--seed"),
    speed_range: tuple[float, float] = typer.Option(
        (0.2, 1.2), "--speed-range", help="Forward speeds LO HI (m/s)."
    ),
    camera: bool = typer.Option(True, "--camera/--no-camera"),
) -> None:
    """Teleop-style driving with random held speeds, written as a ROS 2 MCAP bag."""
    from panos.sim.collect import collect

    summary = collect(course, payload_kg, duration, seed, out, speed_range=speed_range, camera=camera)
    typer.echo(
        json.dumps(
            {
                "bag": str(out),
                "falls": summary["falls"],
                "laps": summary["laps"],
                "counts": summary["counts"],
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
) -> None:
    """Walk a course under a speed controller and score it."""
    from panos.sim.controllers import parse_controller
    from panos.sim.runner import run_course

    try:
        ctrl = parse_controller(controller)
    except (ValueError, RuntimeError, FileNotFoundError) as exc:
        raise typer.BadParameter(str(exc), param_hint="--controller") from exc
    from panos.runtime.controller import SensorMismatchError
    from panos.runtime.extras import MissingExtraError

    try:
        if record is not None or view:  # the live view / flight recorder (panos.runtime.view)
            from panos.runtime.view import DecisionView, RecordedController

            ctrl = RecordedController(ctrl, DecisionView(record, live=view))  # type: ignore[assignment]
        metrics = run_course(course, payload_kg, ctrl, seed, out_dir=out, camera=camera)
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
        "real_time_factor",
    )
    typer.echo(json.dumps({k: metrics[k] for k in keys}, indent=2))


def register(app: typer.Typer) -> None:
    """Add the `sim` sub-group to the main `panos` app."""
    app.add_typer(sim_app, name="sim")
