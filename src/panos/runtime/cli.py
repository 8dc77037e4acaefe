"""`panos run BUNDLE_DIR --robot {spot,ros2,go2}`, `panos replay BAG --dds` and `panos export`.

``run`` and ``replay`` with a bundle import neither torch nor the training stack (only what the
robot's install has: numpy, onnxruntime, pydantic, typer and the robot's SDK).
"""

from __future__ import annotations

import json
import logging
import os
import sys
from enum import StrEnum
from pathlib import Path
from typing import Any

import typer


class RobotKind(StrEnum):
    """Robots ``panos run`` drives."""

    spot = "spot"
    ros2 = "ros2"
    go2 = "go2"


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(1)


def run_cmd(
    run_dir: Path = typer.Argument(
        ..., help="Bundle from `panos export --bundle` (or a trained run directory, with the train extra)."
    ),
    robot: RobotKind = typer.Option(
        ..., "--robot", help="spot (bosdyn-client), ros2 (DDS), go2 (Unitree SDK)."
    ),
    caution: float | None = typer.Option(None, "--caution", min=0.0, max=1.0, help="Regulator caution 0..1."),
    duration: float | None = typer.Option(None, "--duration", min=0.0, help="Stop after S seconds."),
    record: Path | None = typer.Option(None, "--record", help="Write every decision to FILE.mcap."),
    view: bool = typer.Option(True, "--view/--no-view", help="Serve the live view (Foxglove WebSocket)."),
    view_port: int = typer.Option(8765, "--view-port", help="Live view port on 127.0.0.1 (0: any)."),
    interface: str | None = typer.Option(None, "--interface", help="DDS network interface (ros2, go2)."),
    domain_id: int = typer.Option(
        int(os.environ.get("ROS_DOMAIN_ID", "0")), "--domain-id", help="DDS domain (ROS_DOMAIN_ID)."
    ),
    cmd_topic: str = typer.Option("cmd_vel", "--cmd-topic", help="ros2: Twist topic."),
    use_rclpy: bool = typer.Option(False, "--rclpy", help="ros2: run as an rclpy node (needs ROS 2)."),
    hostname: str | None = typer.Option(None, "--hostname", help="spot: robot address."),
    port: int = typer.Option(443, "--port", help="spot: gRPC port."),
    cert: Path | None = typer.Option(None, "--cert", help="spot: robot root CA (default: the SDK's)."),
    image_source: str = typer.Option("frontleft_fisheye_image", "--image-source", help="spot: camera."),
    rate: float = typer.Option(50.0, "--rate", min=1.0, max=500.0, help="Control rate (Hz)."),
    wait: float = typer.Option(10.0, "--wait", min=0.0, help="Seconds to wait for the preset's topics."),
    log_file: Path | None = typer.Option(None, "--log", help="Summary + interventions JSON."),
    head: str = typer.Option("auto", "--head", help="auto (ONNX when exported), onnx or torch."),
    link_timeout: float = typer.Option(
        3.0, "--link-timeout", min=0.5, max=15.0, help="End the run when the robot is silent this long (s)."
    ),
    fall_cost_s: float | None = typer.Option(
        None,
        "--fall-cost-s",
        min=0.0,
        help="The price of a fall in seconds: follow the rule 1/v + C·λ on the live hazard curve at this "
        "price instead of the head trained at the training price (a run directory with hazard.json).",
    ),
) -> None:
    """Drive a robot with a trained run (same regulator and safety guard as the simulator)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    from panos.config import atomic_write_json
    from panos.runtime.controller import SensorMismatchError
    from panos.runtime.extras import MissingExtraError
    from panos.runtime.factory import make_model_controller
    from panos.runtime.loop import LinkLostError, run_robot
    from panos.runtime.ros2 import preset_topics

    if robot is RobotKind.spot and not hostname:
        _fail("--robot spot needs --hostname (the robot's address)")
    if record is not None and record.suffix != ".mcap":
        _fail(f"--record {record}: the flight recorder writes MCAP (FILE.mcap)")
    if log_file is not None and log_file.is_dir():
        _fail(f"--log {log_file}: is a directory, give a file name")
    for flag, path in (("--record", record), ("--log", log_file)):
        # checked before the robot link and the live view start, not when the first write fails
        if path is not None and not path.parent.resolve().is_dir():
            _fail(f"{flag} {path}: the directory {path.parent} does not exist (create it first)")
        if path is not None and not os.access(path.parent.resolve(), os.W_OK):
            _fail(f"{flag} {path}: the directory {path.parent} is not writable")
    from panos.runtime.bundle import is_bundle
    from panos.runtime.factory import make_bundle_controller

    try:
        # The guard's slew limit and the filters count control periods: give them this rate's.
        if is_bundle(run_dir) and fall_cost_s is not None:
            _fail(f"{run_dir}: --fall-cost-s needs a run directory (the bundle carries no hazard model yet)")
        if is_bundle(run_dir):  # the robot's install: onnxruntime and numpy, no torch
            controller = make_bundle_controller(
                run_dir, caution=caution, async_encode=True, control_period_s=1.0 / rate
            )
        else:
            controller = make_model_controller(
                run_dir,
                caution=caution,
                head=head,
                async_encode=True,
                fall_cost_s=fall_cost_s,
                control_period_s=1.0 / rate,
            )
    except (FileNotFoundError, ValueError) as exc:
        _fail(f"{run_dir}: {exc}")
    except ImportError as exc:  # a run directory on an install without the train extra
        _fail(
            f"{run_dir}: a run directory needs the training stack ({exc.name or exc}); export a bundle "
            "(`panos export RUN --bundle DIR`) and run that, or pip install 'panos[train]'"
        )
    link: Any
    try:
        if robot is RobotKind.ros2 and use_rclpy:
            from panos.runtime.ros2 import main as rclpy_main

            rclpy_main([str(run_dir), "--cmd-topic", cmd_topic, "--rate", str(rate)])
            return
        if robot is RobotKind.ros2:
            from panos.runtime.ros2 import DdsLink

            link = DdsLink(preset_topics(controller), cmd_topic, domain_id, interface)
        elif robot is RobotKind.go2:
            from panos.runtime.go2 import Go2Link

            link = Go2Link(controller, domain_id, interface)
        else:
            from panos.runtime.spot import SpotLink

            link = SpotLink(controller, str(hostname), port, cert, image_source)
        dview = None
        if record is not None or view:
            from panos.runtime.view import DecisionView

            try:
                dview = DecisionView(record, live=view, port=view_port)
            except MissingExtraError as exc:
                if record is not None:
                    raise  # asked for a recording: refuse rather than drive without it
                typer.echo(f"warning: no live view: {exc}", err=True)
            if dview is not None and dview.port is not None:
                typer.echo(f"live view: ws://127.0.0.1:{dview.port} (open it in Foxglove)", err=True)
        summary = run_robot(
            link,
            controller,
            duration_s=duration,
            control_hz=rate,
            startup_timeout_s=wait,
            view=dview,
            link_timeout_s=link_timeout,
        )
    except LinkLostError as exc:
        if log_file is not None and exc.summary:
            atomic_write_json(log_file, exc.summary)
        _fail(f"{robot.value}: {exc}")
    except SensorMismatchError as exc:
        _fail(str(exc))
    except MissingExtraError as exc:
        _fail(str(exc))
    except (ConnectionError, RuntimeError, OSError, ValueError) as exc:
        _fail(f"{robot.value}: {exc}")
    if log_file is not None:
        atomic_write_json(log_file, summary)
    brief = {k: summary[k] for k in ("link", "steps", "rate_hz", "stop_reason", "stop_sent", "interventions")}
    brief["by_reason"] = {k: v for k, v in summary["by_reason"].items() if v}
    typer.echo(json.dumps(brief, indent=2))


def export_cmd(
    run_dir: Path = typer.Argument(..., help="Trained run directory."),
    bundle: Path | None = typer.Option(
        None, "--bundle", help="Write the deployable bundle (ONNX graphs, config, manifest, parity) to DIR."
    ),
    onnx: Path | None = typer.Option(None, "--onnx", help="Write only the head as one .onnx file."),
    tolerance: float = typer.Option(1e-4, "--tolerance", help="Max allowed |Δ speed| (m/s) torch vs ONNX."),
    parity_bag: Path | None = typer.Option(
        None, "--parity-bag", help="--bundle: check parity on this recorded bag (default: synthetic frames)."
    ),
    frames: int = typer.Option(32, "--frames", min=1, help="--bundle: camera frames of the parity check."),
    caution: float | None = typer.Option(
        None, "--caution", min=0.0, max=1.0, help="--bundle: the bundle's default caution."
    ),
) -> None:
    """Export a run: the whole model path as a bundle (--bundle DIR) or the head alone (--onnx FILE)."""
    from panos.errors import UsageError

    if (bundle is None) == (onnx is None):
        raise UsageError("give --bundle DIR or --onnx FILE", "panos export", "one of the two")
    if onnx is not None:
        _export_head(run_dir, onnx, tolerance)
        return
    assert bundle is not None
    from panos.train.cli import check_run_dir

    check_run_dir(run_dir)
    if parity_bag is not None and not parity_bag.exists():
        _fail(f"--parity-bag {parity_bag}: no such file or directory")
    from panos.runtime.bundle import PARITY_FILE
    from panos.runtime.export import export_bundle

    report = export_bundle(run_dir, bundle, caution=caution, frames=frames, bag=parity_bag)
    typer.echo(
        f"{bundle}: max |Δ speed| {report['max_abs_speed_mps']:.3g} m/s, max |Δ payload| "
        f"{report['max_abs_payload_kg']:.3g} kg over {report['frames']} frames ({report['inputs']}); "
        f"report in {bundle / PARITY_FILE}"
    )
    if not report["max_abs_speed_mps"] <= tolerance or not report["max_abs_payload_kg"] <= 1e-3:
        typer.echo(f"parity check failed (> {tolerance:g} m/s or > 0.001 kg)", err=True)
        raise typer.Exit(1)


def _export_head(run_dir: Path, onnx: Path, tolerance: float) -> None:
    """``panos export RUN --onnx FILE``: the head alone (dynamic batch), parity checked with onnxruntime."""
    from panos.errors import UsageError, check_out_file
    from panos.train.cli import check_run_dir, run_file_error

    check_out_file(onnx, "--onnx", overwrite=True)  # an existing .onnx file is replaced atomically
    if not (tolerance >= 0.0):  # NaN too
        raise UsageError(f"tolerance must be >= 0, got {tolerance}", "--tolerance", "give e.g. 1e-4")
    check_run_dir(run_dir)
    from panos.runtime.export import export_onnx

    try:
        diff = export_onnx(run_dir, onnx)
    except Exception as exc:
        error = run_file_error(exc, run_dir)
        if error is exc:
            raise
        raise error from exc
    typer.echo(f"{onnx}: max abs difference torch vs onnxruntime = {diff:.3g}")
    if not diff <= tolerance:
        typer.echo(f"parity check failed (> {tolerance:g})", err=True)
        raise typer.Exit(1)


def replay_cmd(
    bag: Path = typer.Argument(..., help="ROS 1 .bag, ROS 2 bag directory, .mcap or .db3."),
    dds: bool = typer.Option(False, "--dds", help="Publish as ROS 2 DDS samples (rt/<topic>)."),
    rate: float = typer.Option(1.0, "--rate", help="Playback speed factor."),
    drop: float = typer.Option(0.0, "--drop", help="Fraction of messages to drop at random."),
    interface: str | None = typer.Option(None, "--interface", help="DDS network interface (lo: loopback)."),
    domain_id: int = typer.Option(
        int(os.environ.get("ROS_DOMAIN_ID", "0")), "--domain-id", help="DDS domain (ROS_DOMAIN_ID)."
    ),
    topic: list[str] = typer.Option([], "--topic", help="Only these topics (repeatable)."),
    keep_stamps: bool = typer.Option(False, "--keep-stamps", help="Publish header stamps as recorded."),
    seed: int = typer.Option(0, "--seed"),
) -> None:
    """Publish a bag's messages at the recorded rate, so PANOS can be tried offline."""
    from panos.data.bagfiles import BagError
    from panos.runtime.extras import MissingExtraError
    from panos.runtime.replay import replay

    if not dds:
        _fail("replay needs a transport: --dds (ROS 2 over DDS)")
    # the true load of a simulator bag, once a second, beside what `panos run` estimates
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        result = replay(
            bag,
            domain_id=domain_id,
            interface=interface,
            rate=rate,
            drop=drop,
            topics=topic or None,
            keep_stamps=keep_stamps,
            seed=seed,
        )
    except (BagError, ValueError, MissingExtraError) as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        raise typer.Exit(0) from None
    typer.echo(json.dumps(result, indent=2))


def register(app: typer.Typer) -> None:
    """Add ``run``, ``replay`` and ``export`` to the main app."""
    app.command("run")(run_cmd)
    app.command("replay")(replay_cmd)
    app.command("export")(export_cmd)
