"""Runtime speed: control-loop latency on a (loopback) robot link, and the model controller in the simulator.

Bundle latency (what runs on the robot's computer; run it on an otherwise idle machine)::

    .venv/bin/python -m benchmarks.runtime --bundles [--seconds 10] [--out FILE]

exports bundles of small runs with random heads (latency does not depend on the weights; nothing is
downloaded) for the ``patchstats`` backbone and for a randomly initialised ViT-S/14-sized DINOv2
(``--vit`` layers, default 12), and measures **newest sample → command on the wire** (p50/p99/max) for
the bundle on ROS 2 (DDS loopback, a ``panos replay --dds`` publisher process), the Go2 (the SDK
stand-in ``tests.runtime.fake_go2``, ``SportClient.Move``) and Spot (the gRPC stand-in
``tests.runtime.fake_spot``, ``robot_command``), once on the idle machine and once with one core kept
busy by a neighbour process. Writes ``benchmarks/results/runtime_bundle.json`` (or ``--out``) with
the machine's load average before and after each measurement.

Simulator and torch/ONNX head comparison (the older section)::

    MUJOCO_GL=egl .venv/bin/python -m benchmarks.runtime [--run RUN_DIR] [--seconds 10]

writes ``benchmarks/results/runtime.json``. Without ``--run`` a small run is made first (a 30 s
teleop collect on ``mixed``, ingest, patchstats tokens, 2 epochs).

1. **Latency, newest sensor sample → command on the wire** (target p99 ≤ 5 ms, ONNX head with cached
   tokens): a ``sim`` bag is replayed as ROS 2 DDS samples on loopback (``panos replay --dds``) into
   :class:`panos.runtime.ros2.DdsLink`; each control step the time from the receive stamp of the
   newest sample it consumed to the return of the ``cmd_vel`` write is recorded. Camera frames are
   encoded on the token worker thread (off the control path); the head runs on the cached tokens.
2. **Model controller in the simulator** (issue 10: ≥ 4× real time per core): ``sim run --course
   mixed --controller model:RUN`` with the torch head (before) and the ONNX head (after), one
   thread each: real-time factor (wall), CPU real-time factor (simulated s per CPU s of the
   process) and the controller's own CPU ms per step; ``constant:0.8`` with the camera on is the
   floor set by the simulator and its camera.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def _tiny_run(work: Path) -> Path:
    """Collect → ingest → tokens → train (2 epochs) with the project's own commands."""
    run = work / "run"
    if (run / "model.safetensors").is_file():
        return run
    py = [sys.executable, "-m", "panos.cli"]
    steps = [
        [
            "sim",
            "collect",
            "--course",
            "mixed",
            "--duration",
            "30",
            "--seed",
            "3",
            "--out",
            str(work / "bag"),
        ],
        ["ingest", str(work / "bag"), "--preset", "sim", "--out", str(work / "ds")],
        ["features", str(work / "ds")],
        ["train", str(work / "ds"), "--out", str(run), "--epochs", "2"],
    ]
    for step in steps:
        subprocess.run(py + step, check=True, stdout=subprocess.DEVNULL)
    return run


class _TimedLink:
    """A DdsLink that records, per step, newest-sample receive time → write returned."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.name = inner.name
        self.newest_ns: int | None = None
        self.poll_ns = 0
        self.latency_ms: list[float] = []
        self.step_ms: list[float] = []
        self.wait_for_sample = getattr(inner, "wait_for_sample", None)

    def open(self) -> None:
        self.inner.open()

    def poll(self) -> list[tuple[str, Any, int]]:
        self.poll_ns = time.time_ns()
        msgs = self.inner.poll()
        self.newest_ns = max((s for _, _, s in msgs), default=None)
        return msgs

    def send(self, v: float) -> None:
        self.inner.send(v)
        wire = time.time_ns()
        self.step_ms.append((wire - self.poll_ns) / 1e6)
        if self.newest_ns is not None:
            self.latency_ms.append((wire - self.newest_ns) / 1e6)

    def stop(self) -> None:
        self.inner.stop()

    def close(self) -> None:
        self.inner.close()


def latency(run: Path, bag: Path, head: str, seconds: float, domain: int) -> dict[str, Any]:
    """Sample → wire latency percentiles over DDS loopback."""
    from panos.runtime.factory import make_model_controller
    from panos.runtime.loop import run_robot
    from panos.runtime.ros2 import DdsLink, preset_topics

    controller = make_model_controller(run, head=head, async_encode=True)
    link = _TimedLink(DdsLink(preset_topics(controller), "cmd_vel", domain, "lo"))
    # The robot side is another process (as on a real network), publishing only the preset's topics.
    cmd = [sys.executable, "-m", "panos.cli", "replay", str(bag), "--dds", "--interface", "lo",
           "--domain-id", str(domain)]  # fmt: skip
    for topic in preset_topics(controller):
        cmd += ["--topic", topic]
    publisher = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        summary = run_robot(link, controller, duration_s=seconds, install_signals=False, startup_timeout_s=30)
    finally:
        publisher.kill()
        publisher.wait()
    lat = np.array(link.latency_ms)
    step = np.array(link.step_ms)
    return {
        "head": type(controller.head).__name__,
        "steps": summary["steps"],
        "rate_hz": round(summary["rate_hz"], 2),
        "samples": len(lat),
        "what": "receive time of the newest sample consumed → cmd_vel write returned (ticks on arrival)",
        "p50_ms": round(float(np.percentile(lat, 50)), 3),
        "p99_ms": round(float(np.percentile(lat, 99)), 3),
        "max_ms": round(float(lat.max()), 3),
        "step_p50_ms": round(float(np.percentile(step, 50)), 3),
        "step_p99_ms": round(float(np.percentile(step, 99)), 3),
        "frames_encoded": summary["frames_encoded"],
    }


class _Timed:
    """Wraps a controller and sums the CPU time of its command calls."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.needs_camera = True
        self.cpu_s = 0.0
        self.steps = 0

    def reset(self, course: Any) -> None:
        self.inner.reset(course)

    def command(self, obs: Any) -> float:
        t = time.thread_time()
        v = self.inner.command(obs)
        self.cpu_s += time.thread_time() - t
        self.steps += 1
        return float(v)

    def __repr__(self) -> str:
        return repr(self.inner)


def sim_speed(run: Path | None, head: str, seconds: float) -> dict[str, Any]:
    """One ``mixed`` run (capped at ``seconds`` simulated) with the model (or ``constant:0.8``)."""
    from panos.runtime.factory import make_model_controller
    from panos.sim.controllers import ConstantController
    from panos.sim.runner import run_course

    inner: Any = make_model_controller(run, head=head) if run is not None else ConstantController(0.8)
    ctrl = _Timed(inner)
    encode_s = [0.0, 0]
    if run is not None:  # time the backbone (frame → tokens, camera rate) apart from the rest
        encode = inner.encoder.encode_images

        def timed_encode(images: Any) -> Any:
            t = time.thread_time()
            out = encode(images)
            encode_s[0] += time.thread_time() - t
            encode_s[1] += 1
            return out

        inner.encoder.encode_images = timed_encode
    cpu0 = time.process_time()
    metrics = run_course("mixed", 0.0, ctrl, 0, camera=True, max_time_s=seconds, plot=False)
    cpu = time.process_time() - cpu0
    sim_s = ctrl.steps * 0.02
    return {
        "controller": "constant:0.8" if run is None else f"model ({type(inner.head).__name__})",
        "simulated_s": round(sim_s, 2),
        "real_time_factor": round(float(metrics["real_time_factor"]), 2),
        "cpu_real_time_factor": round(sim_s / cpu, 2),
        "controller_ms_per_step": round(1000 * ctrl.cpu_s / max(ctrl.steps, 1), 3),
        "of_which_backbone_ms_per_step": round(1000 * encode_s[0] / max(ctrl.steps, 1), 3),
        "backbone_ms_per_frame": round(1000 * encode_s[0] / encode_s[1], 3) if encode_s[1] else None,
    }


class _Stamped:
    """A robot link that records newest-sample receive time → command returned, per step.

    ``stamp_of`` picks, from what ``poll`` returned, the samples that count as state (not frames).
    """

    def __init__(self, inner: Any, state_topics: set[str]) -> None:
        self.inner = inner
        self.name = inner.name
        self.state_topics = state_topics
        self.newest_ns: int | None = None
        self.latency_ms: list[float] = []
        if hasattr(inner, "wait_for_sample"):
            self.wait_for_sample = inner.wait_for_sample

    def open(self) -> None:
        self.inner.open()

    def poll(self) -> list[tuple[str, Any, int]]:
        msgs = self.inner.poll()
        stamps = [s for t, _, s in msgs if t in self.state_topics]
        self.newest_ns = max(stamps) if stamps else None
        return msgs

    def send(self, v: float) -> None:
        self.inner.send(v)
        if self.newest_ns is not None:  # steps without a new sample measure nothing
            self.latency_ms.append((time.time_ns() - self.newest_ns) / 1e6)

    def stop(self) -> None:
        self.inner.stop()

    def close(self) -> None:
        self.inner.close()


def _percentiles(values: list[float]) -> dict[str, Any]:
    lat = np.asarray(values)
    if not len(lat):
        return {"samples": 0}
    return {
        "samples": len(lat),
        "p50_ms": round(float(np.percentile(lat, 50)), 3),
        "p99_ms": round(float(np.percentile(lat, 99)), 3),
        "max_ms": round(float(lat.max()), 3),
    }


def _random_run(root: Path, preset: str, backbone: Any, n_tokens: int, dim: int) -> Path:
    """A run directory with the preset's features and a random head of the given token shape."""
    import torch
    from safetensors.torch import save_file

    from panos.data.online import OnlineSensors
    from panos.model.configuration import PanosConfig
    from panos.model.predictor import build_model
    from panos.model.spec import FittedData, ModelSpec

    features = OnlineSensors(preset).feature_names
    data = FittedData(
        proprio_features=features, proprio_units=["" for _ in features], preset=preset,
        robot="go2" if preset == "go2" else "spot", n_tokens=n_tokens, token_dim=dim, token_key="bench",
    )  # fmt: skip
    spec = ModelSpec(variant=PanosConfig(), backbone=backbone, data=data)
    torch.manual_seed(0)
    model = build_model(spec, data)
    with torch.no_grad():
        model.speed_mean.fill_(0.8)
    run = root / f"run-{preset}-{backbone.name}"
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.json").write_text(spec.model_dump_json(), encoding="utf-8")
    save_file(
        {f"model.{k}": v.contiguous() for k, v in model.state_dict().items()}, str(run / "model.safetensors")
    )
    return run


def _bundles(work: Path, vit_layers: int) -> dict[tuple[str, str], Path]:
    """(preset, backbone) → exported bundle, for ros2 (sim), go2 and spot_ros1 × patchstats / ViT."""
    from panos.features.backbones import PATCHSTATS_DIM, BackboneConfig
    from panos.runtime.bundle import is_bundle
    from panos.runtime.export import export_bundle

    out: dict[tuple[str, str], Path] = {}
    vit = work / "vit-s14-random"
    if not (vit / "config.json").is_file():
        from transformers import Dinov2Config, Dinov2Model

        config = Dinov2Config(hidden_size=384, num_hidden_layers=vit_layers, num_attention_heads=6,
                              intermediate_size=1536, patch_size=14, image_size=224)  # fmt: skip
        Dinov2Model(config).save_pretrained(vit)  # ViT-S/14 shape, random weights: no download
    for preset in ("sim", "go2", "spot_ros1"):
        for name in ("patchstats", "vit"):
            if name == "patchstats":
                backbone, n, d = BackboneConfig(name="patchstats", image_size=224, grid=8), 64, PATCHSTATS_DIM
            else:
                backbone, n, d = BackboneConfig(name="dinov2", model_path=str(vit), image_size=224), 64, 384
            bundle = work / f"bundle-{preset}-{name}"
            if not is_bundle(bundle):
                export_bundle(_random_run(work, preset, backbone, n, d), bundle, frames=2)
            out[(preset, name)] = bundle
    return out


def _bundle_latency(robot: str, bundle: Path, work: Path, seconds: float, domain: int) -> dict[str, Any]:
    """One measurement: the bundle's controller over ``robot``'s link against its stand-in."""
    from panos.runtime.factory import make_bundle_controller
    from panos.runtime.loop import run_robot

    controller = make_bundle_controller(bundle, async_encode=True)
    root = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    helper: Any = None
    spot: Any = None
    if robot == "ros2":
        from tests.data.bagfactory import write_bag

        from panos.runtime.ros2 import DdsLink, preset_topics

        bag = work / "latency-bag-sim"
        if not bag.exists():
            write_bag(bag, "sim", seconds + 20.0, textured_images=True)
        topics = preset_topics(controller)
        link: Any = _Stamped(
            DdsLink(topics, "cmd_vel", domain, "lo"), {t for t in topics if "camera" not in t}
        )
        cmd = [sys.executable, "-m", "panos.cli", "replay", str(bag), "--dds", "--interface", "lo",
               "--domain-id", str(domain)]  # fmt: skip
        helper = subprocess.Popen(
            cmd, env=env, stdout=subprocess.DEVNULL, stderr=(work / f"{robot}-helper.log").open("w")
        )
    elif robot == "go2":
        from panos.runtime.go2 import Go2Link

        inner = Go2Link(controller, domain, "lo")
        link = _Stamped(inner, {inner.lowstate_topic, inner.sport_topic})
        cmd = [sys.executable, "-m", "tests.runtime.fake_go2", str(domain), str(seconds + 30.0),
               str(work / "fake_go2.json")]  # fmt: skip
        helper = subprocess.Popen(
            cmd, env=env, stdout=subprocess.DEVNULL, stderr=(work / f"{robot}-helper.log").open("w")
        )
    else:
        from tests.runtime.fake_spot import PASSWORD, USER, FakeSpot

        from panos.runtime.spot import SpotLink

        (work / "spot").mkdir(exist_ok=True)
        spot = FakeSpot(work / "spot").start()
        inner = SpotLink(controller, "127.0.0.1", spot.port, spot.ca_path, username=USER, password=PASSWORD)
        link = _Stamped(inner, set(inner.topics))
    load_before = [round(x, 2) for x in os.getloadavg()]
    try:
        summary = run_robot(link, controller, duration_s=seconds, install_signals=False, startup_timeout_s=60)
    finally:
        if helper is not None:
            helper.kill()
            helper.wait()
        if spot is not None:
            spot.stop()
    return {
        **_percentiles(link.latency_ms),
        "steps": summary["steps"],
        "rate_hz": round(summary["rate_hz"], 2),
        "frames_encoded": summary["frames_encoded"],
        "load_average_before": load_before,
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
    }


def _neighbour() -> subprocess.Popen[bytes]:
    """A process that keeps one core busy (a robot computer runs other software)."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def bundle_main(args: argparse.Namespace) -> None:
    """The ``--bundles`` section: bundle latency on ROS 2, Go2 and Spot, idle and with a neighbour."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault(
        "CYCLONEDDS_URI",
        '<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface name="lo"/>'
        "</Interfaces></General></Domain></CycloneDDS>",
    )
    work = args.work / "bundles"
    work.mkdir(parents=True, exist_ok=True)
    bundles = _bundles(work, args.vit)
    robots = {"ros2": "sim", "go2": "go2", "spot": "spot_ros1"}
    results: dict[str, Any] = {}
    domain = 70
    wanted = set(args.robots.split(","))
    robots = {r: p for r, p in robots.items() if r in wanted}
    for busy in (False, True) if not args.idle_only else (False,):
        neighbour = _neighbour() if busy else None
        try:
            for robot, preset in robots.items():
                for backbone in ("patchstats", "vit"):
                    domain += 1
                    key = f"{robot}/{backbone}/{'busy_neighbour' if busy else 'idle'}"
                    try:
                        results[key] = _bundle_latency(
                            robot, bundles[(preset, backbone)], work, args.seconds, domain
                        )
                    except Exception as exc:  # one link failing must not lose the others' figures
                        results[key] = {"error": f"{type(exc).__name__}: {exc}"}
                    print(key, results[key], flush=True)
        finally:
            if neighbour is not None:
                neighbour.kill()
                neighbour.wait()
    result = {
        "machine": f"{os.cpu_count()} CPUs, {platform.processor() or platform.machine()}",
        "what": "receive time of the newest state sample a step consumed → the command call returned "
        "(ROS 2: cmd_vel write; Go2: SportClient.Move; Spot: robot_command RPC), bundle on onnxruntime",
        "seconds_per_measurement": args.seconds,
        "vit": f"DINOv2 ViT-S/14 shape ({args.vit} layers, random weights), 224 px, 64 tokens",
        "targets": {"ros2_go2_patchstats_idle_p99_ms": 5.0, "ros2_go2_patchstats_busy_p99_ms": 10.0},
        "results": results,
    }
    from panos.config import atomic_write_json

    out = args.out or RESULTS / "runtime_bundle.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out, result)
    print(f"wrote {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundles", action="store_true", help="Bundle latency on ROS 2, Go2, Spot.")
    parser.add_argument("--vit", type=int, default=12, help="--bundles: layers of the random ViT-S/14.")
    parser.add_argument("--out", type=Path, default=None, help="--bundles: result file.")
    parser.add_argument("--robots", default="ros2,go2,spot", help="--bundles: which links to measure.")
    parser.add_argument("--idle-only", action="store_true", help="--bundles: skip the busy-neighbour half.")
    parser.add_argument("--run", type=Path, default=None)
    parser.add_argument("--work", type=Path, default=Path("runs/bench-runtime"))
    parser.add_argument("--seconds", type=float, default=10.0, help="Latency measurement per head.")
    parser.add_argument("--sim-seconds", type=float, default=20.0, help="Simulated seconds per sim run.")
    args = parser.parse_args()
    if args.bundles:
        bundle_main(args)
        return
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    args.work.mkdir(parents=True, exist_ok=True)
    run = args.run or _tiny_run(args.work)
    bag = args.work / "latency-bag"
    if not bag.exists():
        subprocess.run(
            [sys.executable, "-m", "panos.cli", "sim", "collect", "--course", "mixed", "--duration", "40",
             "--seed", "1", "--out", str(bag)],
            check=True, stdout=subprocess.DEVNULL,
        )  # fmt: skip
    result: dict[str, Any] = {
        "machine": f"{os.cpu_count()} CPUs (shared with other jobs while measuring)",
        "load_average_1_5_15": [round(x, 2) for x in os.getloadavg()],
        "run": str(run),
        "latency": {h: latency(run, bag, h, args.seconds, 90 + i) for i, h in enumerate(("auto", "torch"))},
        "sim": {
            "constant_camera": sim_speed(None, "auto", args.sim_seconds),
            "model_torch_before": sim_speed(run, "torch", args.sim_seconds),
            "model_onnx_after": sim_speed(run, "auto", args.sim_seconds),
        },
        "targets": {"latency_p99_ms": 5.0, "sim_model_real_time_factor": 4.0},
        "notes": (
            "latency: p50/p99 of (cmd_vel write returned − receive time of the newest sample the step "
            "consumed), ticks locked to sample arrival; step_*: poll → write (the loop's own work). "
            "sim: *_real_time_factor is simulated/wall s (depends on the machine's load), "
            "cpu_real_time_factor simulated s per CPU s of this process; controller_ms_per_step is the "
            "controller's CPU per 50 Hz step, of which the backbone (camera rate) is listed apart."
        ),
    }
    from panos.config import atomic_write_json

    RESULTS.mkdir(exist_ok=True)
    atomic_write_json(RESULTS / "runtime.json", result)
    import json

    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
