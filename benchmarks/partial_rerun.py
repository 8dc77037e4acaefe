"""Retrain learned methods with the working tree's code and run them on a finished full benchmark's
own jobs (same seeds, regulator and course) for its first N seeds per payload, paired against that
benchmark's runs: what a model change does in closed loop, in minutes instead of the benchmark's hours.

    python -m benchmarks.partial_rerun --benchmark /work/cache/full --out /work/cache/rerun \\
        --methods panos --seeds 12 [--write benchmarks/results/partial_rerun.md]

The dataset is the benchmark's own (``BENCHMARK/train/dataset``); models go to ``OUT/train/models``
and runs to ``OUT/runs`` (both resumed when present). Times are paired on seeds where neither run
fell; falls by exact McNemar. The benchmark's runs of a method are its *previous* model's.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from panos.eval.config import load_evaluate_config
from panos.eval.environment import environment
from panos.eval.evaluate import stage_jobs, trainings_of
from panos.eval.jobs import TrainJob, execute_run, execute_train, run_dir_for, train_config_for
from panos.eval.statistics import bootstrap_mean_ci, mcnemar_exact
from panos.hazard.intervals import wilson


def run_metrics(root: Path, method: str, course: str, payload_kg: float, seed: int) -> dict[str, Any] | None:
    """The figures of one finished run in the report folder ``root`` (None: not run)."""
    f = run_dir_for(root, method, course, payload_kg, seed) / "metrics.json"
    if not f.is_file():
        return None
    m = json.loads(f.read_text())
    command = {p["terrain"]: p.get("mean_command_mps") for p in m["per_patch"] if p.get("crossed")}
    return {
        "fell": m["fell"],
        "time": m["completion_time_s"],
        "command": command,
        "pred": m.get("predicted_fall_prob"),
    }


def paired_time(rows: list[tuple[dict[str, Any], dict[str, Any] | None]]) -> str:
    """Mean time difference (new − other) on pairs where neither fell, with a bootstrap interval."""
    d = [a["time"] - b["time"] for a, b in rows if b is not None and not a["fell"] and not b["fell"]]
    if not d:
        return "n/a"
    mean, lo, hi = bootstrap_mean_ci(d)
    return f"{mean:+.1f} s [{lo:+.1f}, {hi:+.1f}] ({len(d)} pairs)"


def mean_command(runs: list[dict[str, Any] | None], terrain: str) -> str:
    values = [r["command"][terrain] for r in runs if r and r["command"].get(terrain) is not None]
    return f"{np.mean(values):.3f}" if values else "-"


def summarise(benchmark: Path, out: Path, methods: list[str], payloads: list[float], seeds: int) -> str:
    """A markdown table per method: falls, times paired against ``constant:0.45`` and the old model."""
    lines = []
    for method in methods:
        lines += [
            f"### `{method}`",
            "",
            "| payload kg | runs | falls [95 % CI] | mean time s | − `constant:0.45` | − previous model "
            "| pebble command new / previous | concrete command new / previous | mean predicted_fall_prob "
            "| McNemar vs `constant:0.45` |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for group in [[p] for p in payloads] + [payloads]:
            new, old, const = [], [], []
            for kg in group:
                for s in range(seeds):
                    r = run_metrics(out, method, "mixed", kg, s)
                    if r is None:
                        continue
                    new.append(r)
                    old.append(run_metrics(benchmark, method, "mixed", kg, s))
                    const.append(run_metrics(benchmark, "constant:0.45", "mixed", kg, s))
            if not new:
                continue
            falls = sum(r["fell"] for r in new)
            lo, hi = wilson(falls, len(new))
            only_new = sum(a["fell"] and not b["fell"] for a, b in zip(new, const, strict=True) if b)
            only_const = sum(b["fell"] and not a["fell"] for a, b in zip(new, const, strict=True) if b)
            preds = [r["pred"] for r in new if r["pred"] is not None]
            finished = [r["time"] for r in new if not r["fell"]]
            label = "pooled " + " / ".join(f"{k:g}" for k in group) if len(group) > 1 else f"{group[0]:g}"
            lines.append(
                f"| {label} | {len(new)} | {falls} [{100 * lo:.1f}, {100 * hi:.1f} %] "
                f"| {np.mean(finished):.1f} | {paired_time(list(zip(new, const, strict=True)))} "
                f"| {paired_time(list(zip(new, old, strict=True)))} "
                f"| {mean_command(new, 'pebble')} / {mean_command(old, 'pebble')} "
                f"| {mean_command(new, 'concrete')} / {mean_command(old, 'concrete')} "
                f"| {100 * np.mean(preds):.2f} % | p = {mcnemar_exact(only_new, only_const):.2f} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--benchmark", type=Path, required=True, help="a finished panos evaluate folder")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--config", default="src/panos/configs/full.yaml")
    parser.add_argument("--methods", default="panos", help="comma-separated learned methods")
    parser.add_argument("--seeds", type=int, default=12, help="first N scored seeds per payload")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--write", type=Path, help="also write the tables (markdown) here")
    args = parser.parse_args(argv)
    config = load_evaluate_config(args.config)
    methods = args.methods.split(",")
    models = {t: args.out / "train" / "models" / t for t in trainings_of(config)}
    for method in methods:
        if not (models[method] / "model.safetensors").is_file():
            t0 = time.perf_counter()
            wanted = train_config_for(method, config.train, config.fall_budget)
            execute_train(
                TrainJob(
                    method, str(args.benchmark / "train" / "dataset"), str(models[method]), wanted, args.jobs
                )
            )
            print(f"trained {method} in {time.perf_counter() - t0:.0f} s", flush=True)
    jobs = [
        j
        for j in stage_jobs(config, args.out, models)
        if j.controller == "model"
        and j.method in methods
        and j.course == "mixed"
        and j.scenario is None
        and j.seed < args.seeds
        and not (Path(j.out_dir) / "metrics.json").is_file()
    ]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        for i, row in enumerate(pool.map(execute_run, jobs)):
            print(
                f"{i + 1}/{len(jobs)} {row['method']} {row['payload_kg']:g} kg seed {row['seed']}: "
                f"fell={row['fell']} ({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
    text = summarise(args.benchmark, args.out, methods, list(config.payloads_kg), args.seeds)
    print(text)
    if args.write:
        env = environment()
        head = (
            f"# Partial re-run against `{args.benchmark}`\n\n`python -m benchmarks.partial_rerun --methods "
            f"{args.methods} --seeds {args.seeds}`; commit {env.get('git_commit', '?')}, {env.get('cpu')}, "
            f"{env.get('cpu_count')} cores, torch {env['packages'].get('torch')}, "
            f"mujoco {env['packages'].get('mujoco')}.\n\n"
        )
        args.write.write_text(head + text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
