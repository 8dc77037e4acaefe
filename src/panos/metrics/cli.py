"""`panos metrics` sub-commands: ``compare`` (Table I improvements) and ``trial`` (from trial bags)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import typer


def trial_command(
    bags: Annotated[
        list[Path], typer.Argument(help="Trial bags: ROS 1 .bag, ROS 2 directories, .mcap/.db3.")
    ],
    preset: Annotated[str, typer.Option(help="Robot preset: joint-state and odometry topics.")],
    imu: Annotated[
        list[str], typer.Option("--imu", help="NAME=TOPIC of a sensor_msgs/Imu topic; repeat per IMU.")
    ],
    method: Annotated[str, typer.Option(help="Name of the controller the trials ran (the table's method).")],
    payload_kg: Annotated[float, typer.Option(help="Payload carried in these trials, kg (finite, >= 0).")],
    out: Annotated[
        Path | None, typer.Option("--out", help="CSV to append one row per trial to (read by `compare`).")
    ] = None,
    max_gap_s: Annotated[
        float, typer.Option(help="An IMU or odometry interval longer than this is a gap (left out, warned).")
    ] = 0.25,
    json_out: Annotated[bool, typer.Option("--json", help="Print a JSON list, one entry per bag.")] = False,
) -> None:
    """Table I from recorded trials: per-IMU mean jerk, vibration cost, duration, distance, speed."""
    from panos.data.bagfiles import BagError
    from panos.data.presets import PresetError, get_preset
    from panos.metrics.trial import TrialError, append_rows, measure_trials, parse_imu_specs

    def err(line: str) -> None:
        typer.echo(line, err=True)

    try:
        if not math.isfinite(payload_kg) or payload_kg < 0:
            raise TrialError(f"--payload-kg {payload_kg}: must be a finite number >= 0 (kg)")
        if not math.isfinite(max_gap_s) or max_gap_s <= 0:
            raise TrialError(f"--max-gap-s {max_gap_s}: must be a finite number > 0 (s)")
        if not method.strip():
            raise TrialError("--method: empty; name the controller the trials ran")
        if out is not None and out.is_dir():
            raise TrialError(f"--out {out}: is a directory; give a CSV file")
        imus = parse_imu_specs(imu)
        robot = get_preset(preset)
        results = measure_trials(bags, robot, imus, method.strip(), payload_kg, max_gap_s, log=err)
        if out is not None:
            append_rows(out, results, list(imus))
    except (TrialError, PresetError, BagError, OSError) as exc:
        err(f"error: {exc}")
        raise typer.Exit(1) from None
    if json_out:
        from panos.config import json_safe

        typer.echo(json.dumps(json_safe([r.as_json() for r in results])))
        return
    for r in results:
        jerks = ", ".join(f"{k} {v:.2f}" for k, v in r.jerk.items())
        typer.echo(
            f"{r.bag}: jerk (m/s^3) {jerks}; mean {r.jerk_mean:.2f}; vibration {r.vibration_cost_cm:.3f} cm; "
            f"{r.duration_s:.1f} s, {r.distance_m:.2f} m, {r.mean_speed_m_s:.2f} m/s"
        )
    if out is not None:
        typer.echo(f"{len(results)} row(s) appended to {out}")


def register(app: typer.Typer) -> None:
    """Add the ``metrics`` sub-group to the main `panos` app."""
    from panos.metrics.compare import compare_command

    metrics = typer.Typer(
        help="The paper's stability metrics: jerk per IMU, vibration cost, Table I.", no_args_is_help=True
    )
    metrics.command("compare")(compare_command)
    metrics.command("trial")(trial_command)
    app.add_typer(metrics, name="metrics")
