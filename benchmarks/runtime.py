"""Runtime speed: control-loop latency on a (loopback) robot link, and the model controller in the simulator.

Run: ``MUJOCO_GL=egl .venv/bin/python -m benchmarks.runtime [--run RUN_DIR] [--seconds 10]``. Writes
``benchmarks/results/runtime.json``. Without ``--run`` a small run is made first (a 30 s teleop
collect on ``mixed``, ingest, patchstats tokens, 2 epochs).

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
    from panos.runtime.controller import make_model_controller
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
    from panos.runtime.controller import make_model_controller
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=None)
    parser.add_argument("--work", type=Path, default=Path("runs/bench-runtime"))
    parser.add_argument("--seconds", type=float, default=10.0, help="Latency measurement per head.")
    parser.add_argument("--sim-seconds", type=float, default=20.0, help="Simulated seconds per sim run.")
    args = parser.parse_args()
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
