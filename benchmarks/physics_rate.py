"""Would 200-Hz physics be the same simulated robot? The constant sweep on ``mixed`` at a coarser
physics step, paired seed by seed with a finished full benchmark's 400-Hz calibration runs (#24).

    python -m benchmarks.physics_rate --benchmark /work/cache/full --out /work/cache/hz200 \\
        --seeds 24 [--jobs 2] [--write TABLE.md]

``--write`` writes the table alone (``benchmarks/results/physics_rate.md`` quotes it under its verdict).

The coarse robot: ``WorldConfig.timestep_s`` 5 ms, 4 physics steps per 50-Hz control tick, the
accelerometers read every step (200 Hz, as before), the PD loop at the physics rate, and the torque
lag's per-5-ms decay kept (``alpha = 1 − (1 − alpha_400)²``, so a step response sampled every 5 ms
is the 400-Hz one). The benchmark's robot is not changed: the coarser settings are applied in this
script's worker processes only. Runs are resumed from ``OUT/sweep``; the figures are simulated and do
not depend on the load, the CPU figure does.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from panos.eval.jobs import run_dir_for
from panos.eval.statistics import mcnemar_exact
from panos.hazard.intervals import wilson

SPEEDS = (0.3, 0.45, 0.6, 0.75, 0.9, 1.0, 1.2)
PAYLOADS = (0.0, 3.0, 4.5)
COARSE_STEP_S = 0.005
COARSE_SUBSTEPS = 4


def _coarse_robot() -> None:
    """Make every Go2 built in this process step at 200 Hz (module docstring); the pool's
    initializer, so each worker patches once."""
    import panos.sim.robot as robot
    from panos.sim.world import WorldConfig

    fine = robot.ActuatorConfig()
    fine_step = WorldConfig().timestep_s
    fine_alpha = fine_step / (fine.torque_lag_s + fine_step)
    build = robot.Go2.__init__

    def coarse(self: Any, world: Any, actuator: Any = None, policy: Any = None) -> None:
        base = actuator or robot.ActuatorConfig()
        build(self, world, dataclasses.replace(base, substeps=COARSE_SUBSTEPS, imu_every=1), policy)
        if self.model.opt.timestep != COARSE_STEP_S:
            raise RuntimeError(f"expected a {COARSE_STEP_S} s physics step, got {self.model.opt.timestep}")
        self._alpha = 1.0 - (1.0 - fine_alpha) ** 2

    robot.Go2.__init__ = coarse  # type: ignore[method-assign]


def _run(job: tuple[float, float, int, str]) -> dict[str, Any]:
    speed, payload, seed, out = job
    path = Path(out) / "metrics.json"
    if path.is_file():
        return dict(json.loads(path.read_text()))
    from panos.sim.runner import run_course
    from panos.sim.world import WorldConfig

    cpu = time.process_time()
    metrics = run_course(
        "mixed",
        payload,
        f"constant:{speed}",
        seed,
        camera=False,
        plot=False,
        world=WorldConfig(timestep_s=COARSE_STEP_S),
    )
    metrics["cpu_s"] = time.process_time() - cpu
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(metrics))
    os.replace(tmp, path)
    return metrics


def _fine(benchmark: Path, speed: float, payload: float, seed: int) -> dict[str, Any] | None:
    name = f"constant:{speed}"
    f = run_dir_for(benchmark, name, "mixed", payload, seed, role="calibration") / "metrics.json"
    return dict(json.loads(f.read_text())) if f.is_file() else None


def compare(benchmark: Path, out: Path, seeds: list[int]) -> list[str]:
    """The report's lines: per cell falls at both rates, paired times and jerk; pooled McNemar."""
    lines = [
        "| payload | speed | falls 400 Hz [95 %] | falls 200 Hz | inside "
        "| time 200 − 400 Hz ± 1.96 s.e. (pairs, both finished) | jerk 200 / 400 Hz |",
        "|---|---|---|---|---|---|---|",
    ]
    inside = cells = only_fine = only_coarse = both = 0
    cpu = sim = 0.0
    for payload in PAYLOADS:
        for speed in SPEEDS:
            k_fine = k_coarse = n = 0
            dt: list[float] = []
            jerk: list[float] = []
            for seed in seeds:
                f = out / "sweep" / f"{speed:g}" / f"{payload:g}kg" / f"seed{seed}" / "metrics.json"
                old = _fine(benchmark, speed, payload, seed)
                if not f.is_file() or old is None:
                    continue
                new = json.loads(f.read_text())
                n += 1
                k_fine += bool(old["fell"])
                k_coarse += bool(new["fell"])
                only_fine += bool(old["fell"]) and not new["fell"]
                only_coarse += bool(new["fell"]) and not old["fell"]
                both += bool(new["fell"]) and bool(old["fell"])
                cpu += new["cpu_s"]
                sim += new["sim_time_s"]
                if not old["fell"] and not new["fell"]:
                    dt.append(new["completion_time_s"] - old["completion_time_s"])
                    jerk.append(new["jerk_mean"] / old["jerk_mean"])
            if n == 0:
                continue
            lo, hi = wilson(k_fine, n)
            ok = lo <= k_coarse / n <= hi
            cells += 1
            inside += ok
            # a normal ±1.96 s.e. is too narrow on a handful of pairs: none is given below 8
            t = (
                f"{np.mean(dt):+.2f} s ± {1.96 * np.std(dt, ddof=1) / math.sqrt(len(dt)):.2f} ({len(dt)})"
                if len(dt) >= 8
                else (f"{np.mean(dt):+.2f} s ({len(dt)})" if dt else "—")
            )
            j = f"{np.mean(jerk):.3f}" if jerk else "—"
            lines.append(
                f"| {payload:g} kg | {speed} | {k_fine}/{n} [{100 * lo:.0f}, {100 * hi:.0f} %] | "
                f"{k_coarse}/{n} | {'yes' if ok else 'no'} | {t} | {j} |"
            )
    p = mcnemar_exact(only_coarse, only_fine)
    lines += [
        "",
        f"Cells whose 200-Hz fall rate is inside the 400-Hz Wilson 95 % interval: {inside} of {cells}.",
        f"Paired runs: {only_fine} fell at 400 Hz only, {only_coarse} at 200 Hz only, {both} at both "
        f"(exact two-sided McNemar p = {p:.2g}).",
        f"200 Hz camera-less: {sim / max(cpu, 1e-9):.1f} simulated s per CPU-second (the machine's load "
        "is stated beside the figure).",
    ]
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--benchmark", type=Path, required=True, help="a full benchmark's report folder")
    ap.add_argument("--out", type=Path, required=True, help="where the 200-Hz runs go (resumed)")
    ap.add_argument("--seeds", type=int, default=24, help="calibration seeds per cell, from the first")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--write", type=Path, default=None, help="also write the table to this file")
    args = ap.parse_args()
    config = json.loads((args.benchmark / "config.json").read_text())
    seeds = list(config["calibration_seeds"])[: args.seeds]
    jobs = [
        (v, kg, s, str(args.out / "sweep" / f"{v:g}" / f"{kg:g}kg" / f"seed{s}"))
        for s in seeds
        for v in SPEEDS
        for kg in PAYLOADS
    ]
    with ProcessPoolExecutor(args.jobs, initializer=_coarse_robot) as pool:
        for i, _ in enumerate(pool.map(_run, jobs), 1):
            if i % 21 == 0:
                print(f"{i}/{len(jobs)} runs", flush=True)
    lines = compare(args.benchmark, args.out, seeds)
    print("\n".join(lines))
    if args.write:
        args.write.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
