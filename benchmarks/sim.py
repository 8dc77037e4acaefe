"""Simulator speed: real-time factor per core, and what each sensor costs.

Run: ``MUJOCO_GL=egl .venv/bin/python -m benchmarks.sim [--seconds 20]``. Writes
``benchmarks/results/sim.{json,md}``.

- RTF (simulated / wall seconds, one process, one thread) of a session walking the ``mixed``
  course at 0.8 m/s with 2.5 kg: without camera and without messages (``sim run`` with a built-in
  controller), without camera with all ROS messages (``sim collect --no-camera`` minus the bag),
  and with the camera at 10 Hz plus messages (``sim collect``), plus the bag serialisation.
- Cost per stage of one per-patch teleop recording with the camera (``collect``, start-up
  included; ms per simulated second, ``process_time`` counters around the calls, nested stages
  taken out of the stage they run in, so that the rows add up; cProfile's per-call overhead had
  inflated the many small Python calls several-fold): physics step, policy, PD loop, feet, camera
  render, JPEG, the rest of the tick, the bag, start-up and the rest; accelerometers (a part of the
  physics step) by toggling MuJoCo's sensor stage.

Targets: RTF ≥ 10 without camera, ≥ 2 with the camera at 10 Hz.

With ``--baseline REV`` (a git revision, e.g. ``HEAD~3``) it also measures whole commands, start-up
included, with the baseline's ``src/`` and the working tree's in alternation on the same machine in
one run, and reports simulated seconds per CPU-second (this process's children, all threads) side
by side with the ratio: per-patch teleop with and without the camera (``sim collect``) and, with
``--model RUN``, a model run with the camera (``sim run --controller model:RUN``). Each figure is
the best of ``--repeats`` alternations (the load is recorded beside it).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def _session(camera: bool, messages: bool):
    from panos.sim.session import SessionConfig, SimSession
    from panos.sim.world import WorldConfig

    s = SimSession(
        SessionConfig(
            world=WorldConfig(course="mixed", payload_kg=2.5, seed=0), camera=camera, messages=messages
        )
    )
    s.reset(-2.0, 0.0, 0.0, np.random.default_rng(0))
    return s


def _walk(session: Any, seconds: float, serialize: bool = False) -> tuple[float, float]:
    """(wall, CPU) seconds to walk ``seconds`` of simulated time at 0.8 m/s (after a 1 s warm-up).

    CPU time is this process's, all threads (llvmpipe renders on its own threads): on a shared
    machine it is the per-core figure; wall time there also counts other users' load.
    """
    store = session.factory.typestore
    n = round(seconds / session.control_dt)
    for _ in range(50):
        session.tick(0.8, 0.0, session.steering())
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        out = session.tick(0.8, 0.0, session.steering())
        if serialize:
            for _topic, msg, _ns in out.messages:
                store.serialize_cdr(msg, msg.__msgtype__)
    return time.perf_counter() - t0, time.process_time() - c0


def _physics_split(seconds: float) -> dict[str, float]:
    """mj_step CPU cost with and without the sensor stage (the five accelerometers)."""
    import mujoco

    s = _session(camera=False, messages=False)
    for _ in range(50):
        s.tick(0.8, 0.0, s.steering())
    m, d = s.world.model, s.robot.data
    n = round(seconds / m.opt.timestep)
    out = {}
    for label, flag in (("with_sensors", 0), ("no_sensors", int(mujoco.mjtDisableBit.mjDSBL_SENSOR))):
        snap = mujoco.MjData(m)
        mujoco.mj_copyData(snap, m, d)
        m.opt.disableflags = flag
        t0 = time.process_time()
        for _ in range(n):
            mujoco.mj_step(m, snap)
        out[label] = (time.process_time() - t0) / seconds
    m.opt.disableflags = 0
    return out


#: Where a recording's CPU goes: (label, module, owner, method) timed by counters around the calls.
#: Nested stages are listed after the stage they sit in and subtracted from it, so that the rows
#: add up to the whole (``other``: what no counter covers: the operator, events, the loop itself).
_STAGES: tuple[tuple[str, str, str, str], ...] = (
    ("physics step (mj_step)", "mujoco", "", "mj_step"),
    ("policy (observation + ONNX)", "panos.sim.policy", "*", "act|observation"),
    ("PD loop and IMU reads (robot.step, rest)", "panos.sim.robot", "Go2", "step"),
    ("feet: contacts, slip", "panos.sim.sensors", "FeetSensor", "read"),
    ("camera render (incl. read-back)", "panos.sim.camera", "FrontCamera", "render"),
    ("JPEG encode", "panos.sim.camera", "FrontCamera", "encode"),
    ("session tick, rest (falls, snapshot, feet mu)", "panos.sim.session", "SimSession", "tick"),
    ("bag: packing + MCAP records", "panos.sim.bag", "BagSink", "write_tick|write|close"),
    ("start-up: world build or cache, renderer", "panos.sim.session", "SimSession", "__init__"),
)
#: Which stages run inside which (their time is taken out of the outer one's row).
_INSIDE = {
    "physics step (mj_step)": "PD loop and IMU reads (robot.step, rest)",
    "policy (observation + ONNX)": "PD loop and IMU reads (robot.step, rest)",
    "PD loop and IMU reads (robot.step, rest)": "session tick, rest (falls, snapshot, feet mu)",
    "feet: contacts, slip": "session tick, rest (falls, snapshot, feet mu)",
    "camera render (incl. read-back)": "session tick, rest (falls, snapshot, feet mu)",
    "JPEG encode": "session tick, rest (falls, snapshot, feet mu)",
}


def _stages(seconds: float, camera: bool = True) -> dict[str, float]:
    """CPU ms per simulated second of each stage of one per-patch teleop recording (``collect``, the
    teaching collection's code path, start-up included), timed by ``process_time`` counters around
    the calls (cProfile's per-call overhead inflated the many small Python calls several-fold)."""
    import importlib
    import tempfile

    from panos.sim.collect import collect

    spent: dict[str, int] = {label: 0 for label, *_ in _STAGES}
    undo: list[tuple[Any, str, Any]] = []

    def wrap(owner: Any, name: str, label: str) -> None:
        inner = getattr(owner, name)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t = time.process_time_ns()
            try:
                return inner(*args, **kwargs)
            finally:
                spent[label] += time.process_time_ns() - t

        undo.append((owner, name, inner))
        setattr(owner, name, timed)

    for label, module_name, owner_name, methods in _STAGES:
        module = importlib.import_module(module_name)
        if owner_name == "*":  # every class of the module that has the method
            owners = [o for o in vars(module).values() if isinstance(o, type) and o.__module__ == module_name]
        else:
            owners = [getattr(module, owner_name)] if owner_name else [module]
        for owner in owners:
            for method in methods.split("|"):
                if method in vars(owner) or not isinstance(owner, type):
                    wrap(owner, method, label)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.process_time_ns()
            collect(
                "teleop",
                2.0,
                seconds,
                3,
                Path(tmp) / "bag",
                camera=camera,
                progress=False,
                operator="per-patch",
            )
            total = time.process_time_ns() - t0
    finally:
        for owner, name, inner in reversed(undo):
            setattr(owner, name, inner)
    own = dict(spent)
    for inner_label, outer_label in _INSIDE.items():
        own[outer_label] -= spent[inner_label]
    own["other (operator, events, loop)"] = total - sum(
        spent[label] for label in spent if label not in _INSIDE
    )
    return {label: ns / 1e6 / seconds for label, ns in own.items()}


def _frame_cost(frames: int = 40) -> dict[str, float]:
    """CPU ms per front-camera frame (render, JPEG encode) with the stony patches in view."""
    s = _session(camera=True, messages=False)
    s.reset(10.0, 0.0, 0.0, np.random.default_rng(0))
    for _ in range(20):
        s.tick(0.6, 0.0, 0.0)
    cam, d = s.camera, s.robot.data
    assert cam is not None
    c0 = time.process_time()
    for _ in range(frames):
        img = cam.render(d)
    c1 = time.process_time()
    for _ in range(frames):
        cam.encode(img)
    c2 = time.process_time()
    s.close()
    return {"render": 1000 * (c1 - c0) / frames, "jpeg": 1000 * (c2 - c1) / frames}


def _command_cpu(src: Path, argv: list[str], sim_seconds: float | None, work: Path) -> tuple[float, float]:
    """(simulated s per CPU-s, CPU s) of ``python -m panos.cli ARGV`` with ``src`` first on the path."""
    import resource
    import subprocess
    import sys

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    # one compute thread for both (the benchmark's workers run so; old code's `sim run` did not)
    env = {
        **os.environ,
        "PYTHONPATH": str(src),
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        "OMP_NUM_THREADS": "1",
    }
    subprocess.run([sys.executable, "-m", "panos.cli", *argv], env=env, check=True, capture_output=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if sim_seconds is None:  # a run: its own simulated time
        import json

        sim_seconds = float(json.loads((work / "metrics.json").read_text())["sim_time_s"])
    return sim_seconds / cpu, cpu


def _end_to_end(baseline: str, model: str | None, repeats: int) -> dict[str, Any]:
    """Old and new code, whole commands, alternated; the best of ``repeats`` per figure."""
    import shutil
    import tempfile

    from benchmarks.sim_identity import REPO, source_tree

    tmp = Path(tempfile.mkdtemp(prefix="panos-simbench-"))
    trees = {"old": source_tree(baseline, tmp), "new": REPO / "src"}
    collect = ["sim", "collect", "--course", "teleop", "--payload-kg", "2", "--duration", "60", "--seed", "3"]
    collect += ["--operator", "per-patch"]
    cases: dict[str, tuple[list[str], float | None]] = {
        "per-patch teleop, camera (sim collect, 60 s)": (collect, 60.0),
        "per-patch teleop, no camera (sim collect --no-camera, 60 s)": ([*collect, "--no-camera"], 60.0),
    }
    if model:
        run = ["sim", "run", "--course", "mixed", "--payload-kg", "3", "--seed", "0", "--camera"]
        cases["model run, camera (sim run --controller model:RUN, mixed 3 kg)"] = (
            [*run, "--controller", f"model:{model}"],
            None,
        )
    out: dict[str, Any] = {}
    for label, (argv, sim_s) in cases.items():
        best: dict[str, float] = {}
        loads = []
        for _ in range(repeats):
            for name, src in trees.items():
                work = tmp / f"{name}-out"
                shutil.rmtree(work, ignore_errors=True)
                loads.append(os.getloadavg()[0])
                rate, _cpu = _command_cpu(src, [*argv, "--out", str(work)], sim_s, work)
                best[name] = max(best.get(name, 0.0), rate)
        out[label] = {**best, "ratio": best["new"] / best["old"], "load": [min(loads), max(loads)]}
    shutil.rmtree(tmp, ignore_errors=True)
    return out


def main() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument(
        "--tag", default="", help="write sim_TAG.{json,md} (e.g. 'before', run with another source tree)"
    )
    ap.add_argument(
        "--baseline", default=None, help="git revision of the old code for the side-by-side figures"
    )
    ap.add_argument("--model", default=None, help="a trained run directory for the model-run figure")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument(
        "--only-end-to-end", action="store_true", help="with --baseline: skip the component figures"
    )
    args = ap.parse_args()
    sec = args.seconds
    if args.baseline and args.only_end_to_end:
        _write_end_to_end(_end_to_end(args.baseline, args.model, args.repeats), args.baseline)
        return
    load = os.getloadavg()[0]
    rtf: dict[str, tuple[float, float]] = {}
    configs = (
        ("no camera, no messages (sim run)", False, False, False),
        ("no camera, ROS messages", False, True, False),
        ("no camera, messages + bag serialisation", False, True, True),
        ("camera 10 Hz, ROS messages", True, True, False),
        ("camera 10 Hz, messages + bag serialisation (sim collect)", True, True, True),
    )
    for label, camera, messages, serialize in configs:
        s = _session(camera=camera, messages=messages)
        wall, cpu = _walk(s, sec, serialize=serialize)
        rtf[label] = (sec / cpu, sec / wall)
        s.close()
    phys = _physics_split(min(sec, 10.0))
    costs = _stages(max(sec, 30.0))
    costs["accelerometers (sensor stage of mj_step)"] = 1000.0 * (phys["with_sensors"] - phys["no_sensors"])
    frame = _frame_cost()
    result = {
        "seconds": sec,
        "real_time_factor": rtf,
        "ms_per_sim_second": costs,
        "physics_ms_per_sim_second": {k: 1000 * v for k, v in phys.items()},
        "camera_frame_ms": frame,
        "lp_num_threads": os.environ.get("LP_NUM_THREADS"),
        "load_average": load,
        "cpu_count": os.cpu_count(),
    }
    lines = [
        "# Simulator speed (one process, one core for physics)",
        "",
        f"load average at start: {load:.1f} on {os.cpu_count()} cores (wall RTF counts other users' load)",
        "",
        "| configuration | RTF per CPU-second | RTF per wall-second |",
        "|---|---:|---:|",
    ]
    lines += [f"| {k} | {c:.1f}× | {w:.1f}× |" for k, (c, w) in rtf.items()]
    lines += [
        "",
        "Camera frame on `mixed` from the grass looking at gravel and pebble (CPU ms, all threads): "
        + ", ".join(f"{k} {v:.1f}" for k, v in frame.items()),
    ]
    lines += [
        "",
        "| stage of a camera recording (collect) | CPU ms per simulated second | share of 1 s budget |",
        "|---|---:|---:|",
    ]
    lines += [f"| {k} | {v:.1f} | {v / 10:.1f}% |" for k, v in costs.items()]
    if args.baseline:
        lines += ["", *_end_to_end_lines(_end_to_end(args.baseline, args.model, args.repeats), args.baseline)]
    text = "\n".join(lines) + "\n"
    from panos.config import atomic_write_json, atomic_write_text

    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = f"sim_{args.tag}" if args.tag else "sim"
    atomic_write_json(RESULTS / f"{stem}.json", result)
    atomic_write_text(RESULTS / f"{stem}.md", text)
    print(text)


def _end_to_end_lines(figures: dict[str, Any], baseline: str) -> list[str]:
    import platform
    import subprocess

    head = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    lines = [
        f"## Whole commands, start-up included: `{baseline}` against the working tree at `{head}`",
        "",
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; simulated s per CPU-s "
        "(all threads), best of the alternations",
        "",
        "| command | old | new | new / old | load (1 min) |",
        "|---|---:|---:|---:|---|",
    ]
    for label, f in figures.items():
        load = f"{f['load'][0]:.1f}–{f['load'][1]:.1f}"
        lines.append(f"| {label} | {f['old']:.2f} | {f['new']:.2f} | {f['ratio']:.2f}× | {load} |")
    return lines


def _write_end_to_end(figures: dict[str, Any], baseline: str) -> None:
    from panos.config import atomic_write_json, atomic_write_text

    RESULTS.mkdir(parents=True, exist_ok=True)
    text = (
        "# Simulator speed, old code against new\n\n" + "\n".join(_end_to_end_lines(figures, baseline)) + "\n"
    )
    atomic_write_json(RESULTS / "sim_end_to_end.json", {"baseline": baseline, "figures": figures})
    atomic_write_text(RESULTS / "sim_end_to_end.md", text)
    print(text)


if __name__ == "__main__":
    main()
