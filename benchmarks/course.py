"""Course tuning evidence: the safe floor, the constant-speed sweep and per-crossing hazard tables.

Run: ``nice -n 5 .venv/bin/python -m benchmarks.course [--stages STAGE,...] [--jobs 2]``.
Writes ``benchmarks/results/course.{md,json,png}`` and a resumable ``course_runs.jsonl`` (one row
per run, tagged with the terrain tuning that made it; rows of another tuning are ignored).

Stages (no camera; all runs are independent and cached):

- ``floor``: ``constant:0.3`` on ``mixed`` at 0, 3, 4.5 kg × 64 seeds (192 runs) and 5 kg × 8
  seeds. Target (issue #10): at most 0.5 % of runs fall at every benchmark payload.
- ``sweep``: ``mixed``, 0.75 and 0.9 m/s × 0, 3, 4.5 kg × 12 seeds, 0.45, 0.6, 1.0 m/s × 6 seeds:
  the payload-dependent pebble
  hazard (safe-ish at 0 kg, dangerous at 3-4.5 kg from 0.75 m/s), gravel dangerous only fast,
  concrete and grass safe up to 1.0 m/s.
- ``second``: the hazard check on the second layout ``mixed-b`` (0.75, 0.9 m/s × 6 seeds);
  ``second-floor``: ``constant:0.3`` there (× 32 seeds).
- ``calibration``: 0.3 and 0.45 m/s on the full benchmark's calibration seeds 500–523 (``mixed``,
  0 / 3 / 4.5 kg), for ``benchmarks/floor_references.py``; their 0.3-m/s runs are floor runs too
  and count in the floor cells.
- ``calibration-rerun``: the full benchmark's calibration runs that ended ``trunk_low`` under
  the old fall rules (``f1``), re-run under the current ones.
- ``listed``: the slow failures named before the stall recovery that the other grids lack, re-run
  by seed (the report lists every named failure's outcome).
- ``tune``: per-crossing hazard on the short ``tune-pebble`` / ``tune-gravel`` courses (cheap).

Every fall figure carries its Wilson 95 % interval; the per-crossing table (terrain × commanded
speed × payload) pools every run of the stages that ran.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import Counter
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"
BENCH_PAYLOADS = (0.0, 3.0, 4.5)
FLOOR_SPEED = 0.3
#: Largest share of runs that may fall at the floor speed, at every benchmark payload.
FLOOR_MAX_RATE = 0.005

Job = tuple[str, float, float, int]

#: The full benchmark's calibration seeds (``calibration_seeds`` of ``configs/full.yaml``).
CALIBRATION_FIRST_SEED = 500
CALIBRATION_SEEDS = 24

#: Slow failures of the benchmark before the stall recovery that the floor grid does not contain.
LISTED_JOBS: tuple[Job, ...] = (
    ("mixed", 0.3, 4.5, 519),
    ("mixed", 0.45, 4.5, 6),
    ("mixed", 0.45, 4.5, 23),
)
#: Every slow failure named before the stall recovery: (course, speed, payload, seed) with its reason.
LISTED_FAILURES: tuple[tuple[Job, str], ...] = (
    (("mixed", 0.3, 3.0, 6), "stalled"),
    (("mixed", 0.3, 3.0, 53), "stalled"),
    (("mixed", 0.3, 0.0, 37), "stalled"),
    (("mixed", 0.3, 5.0, 0), "stalled"),
    (("mixed-b", 0.3, 3.0, 0), "stalled"),
    (("mixed", 0.3, 4.5, 519), "trunk_low"),
    (("mixed", 0.45, 4.5, 6), "trunk_low"),
    (("mixed", 0.45, 4.5, 23), "stalled"),
)


def stage_jobs(stage: str) -> list[tuple[float, Job]]:
    """The runs of one stage, each with its place (seed index / seeds of its grid) in the order.

    A stage's jobs sorted by that place interleave its grids, so a stage cut short by
    ``--budget-min`` (or by a busy machine) still covers every cell.
    """
    grids: list[tuple[str, tuple[float, ...], tuple[float, ...], int]] = []
    if stage == "floor":
        grids = [
            ("mixed", (FLOOR_SPEED,), BENCH_PAYLOADS, 64),
            ("mixed", (FLOOR_SPEED,), (5.0,), 8),
        ]
    elif stage == "sweep":
        grids = [
            ("mixed", (0.75, 0.9), BENCH_PAYLOADS, 12),
            ("mixed", (0.45, 0.6, 1.0), BENCH_PAYLOADS, 6),
        ]
    elif stage == "second":
        grids = [("mixed-b", (0.75, 0.9), BENCH_PAYLOADS, 6)]
    elif stage == "second-floor":
        grids = [("mixed-b", (FLOOR_SPEED,), BENCH_PAYLOADS, 32)]
    elif stage == "calibration":
        # the slow end of the full benchmark's calibration sweep (its seeds 500-523 on mixed), re-run
        # with the stall recovery; the faster speeds are the same runs with or without it
        return [
            ((s + 0.5) / CALIBRATION_SEEDS, (course, v, p, CALIBRATION_FIRST_SEED + s))
            for s in range(CALIBRATION_SEEDS)
            for course in ("mixed",)
            for v in (0.3, 0.45)
            for p in BENCH_PAYLOADS
        ]
    elif stage == "calibration-rerun":
        # the faster calibration runs of the full benchmark that its fall rules f1 ended at a dip
        # (trunk_low): under f2 they walk on, so they are re-run; the rest are the same runs
        full = json.loads((RESULTS / "full" / "results.json").read_text())["runs"]
        picked = sorted(
            {
                (r["course"], float(str(r["method"]).split(":")[1]), float(r["payload_kg"]), int(r["seed"]))
                for r in full
                if r.get("role") == "calibration" and r.get("fall_reason") == "trunk_low"
            }
        )
        return [(float(i), job) for i, job in enumerate(picked)]
    elif stage == "listed":
        # slow failures named in the issue that are not in the floor grid (calibration seed 519,
        # constant:0.45 evaluation seeds 6 and 23 at 4.5 kg), re-run by name
        return [(float(i), job) for i, job in enumerate(LISTED_JOBS)]
    elif stage == "tune":
        speeds = (0.3, 0.45, 0.6, 0.75, 0.9, 1.0)
        grids = [
            ("tune-pebble", speeds, BENCH_PAYLOADS, 16),
            ("tune-gravel", speeds, BENCH_PAYLOADS, 8),
        ]
    else:
        raise ValueError(f"unknown stage {stage!r}; use floor, sweep, second, second-floor or tune")
    jobs: list[tuple[float, Job]] = []
    for course, speeds, payloads, n_seeds in grids:
        jobs += [
            ((s + 0.5) / n_seeds, (course, v, p, s)) for s in range(n_seeds) for v in speeds for p in payloads
        ]
    return jobs


def robot_stack(recovery: bool) -> str | None:
    """The robot-stack tag of a run: the stall recovery's version, or None with it off."""
    from panos.sim.recovery import RECOVERY_VERSION

    return RECOVERY_VERSION if recovery else None


def reusable_rows(rows: list[dict[str, Any]], tuning: str, stack: str | None) -> list[dict[str, Any]]:
    """Rows of an earlier robot (stall recovery × fall rules) that are the same runs now.

    - Without the recovery, a constant command at or above its boost: the recovery never acts, so
      the walking policy sees the same command at every tick and the physics is bit for bit the same
      (``tests/sim/test_recovery.py``).
    - Recovery ``s1`` (the fall detector's stall window ran on through a try): every run but those
      that ended stalled after a try, the only runs ``s2``'s restarted window can change.
    - Fall rules ``f1`` (a one-tick dip under the trunk height was a fall): every run but those that
      ended ``trunk_low`` (a run that never dipped is judged the same; one that dipped ended there).

    Returned as rows of the current robot marked ``reused_from`` (the robot they were run on).
    """
    from panos.sim.falls import FALL_RULES_VERSION
    from panos.sim.recovery import RECOVERY_VERSION, StallRecoveryConfig

    if stack != RECOVERY_VERSION:
        return []
    boost = StallRecoveryConfig().boost_mps

    def same_run(r: dict[str, Any]) -> bool:
        rules = r.get("fall_rules", "f1")
        if rules != FALL_RULES_VERSION and not (rules == "f1" and r.get("fall_reason") != "trunk_low"):
            return False
        rec = r.get("stall_recovery")
        if rec == stack:
            return True
        if rec is None:
            return float(r["speed"]) >= boost
        if rec == "s1" and stack == "s2":
            return not (r.get("fall_reason") == "stalled" and int(r.get("stall_recoveries") or 0) >= 1)
        return False

    def key(r: dict[str, Any]) -> tuple[Any, ...]:
        return (r["course"], r["speed"], r["payload_kg"], r["seed"])

    have = {key(r) for r in rows if r.get("tuning") == tuning and is_current(r, stack)}
    out = []
    # the newest earlier robot first: an s2/s1 row is closer than a row without the recovery
    for r in sorted(
        rows, key=lambda r: (r.get("fall_rules") != FALL_RULES_VERSION, r.get("stall_recovery") is None)
    ):
        if r.get("tuning") == tuning and not is_current(r, stack) and key(r) not in have and same_run(r):
            out.append(
                {
                    **r,
                    "stall_recovery": stack,
                    "fall_rules": FALL_RULES_VERSION,
                    "reused_from": f"{r.get('stall_recovery')}/{r.get('fall_rules', 'f1')}",
                }
            )
            have.add(key(r))
    return out


def is_current(row: dict[str, Any], stack: str | None, rules: str | None = None) -> bool:
    """A row run on this robot: the stall recovery ``stack`` and the fall rules (default: current)."""
    from panos.sim.falls import FALL_RULES_VERSION

    return row.get("stall_recovery") == stack and row.get("fall_rules", "f1") == (rules or FALL_RULES_VERSION)


def _one(job: Job, recovery: bool = True) -> dict[str, Any]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from panos.sim.runner import run_course
    from panos.sim.terrain import TUNING

    course, speed, payload, seed = job
    m = run_course(
        course, payload, f"constant:{speed:g}", seed, camera=False, plot=False, stall_recovery=recovery
    )
    keep = (
        "fell",
        "fall_reason",
        "fall_x_m",
        "fall_patch",
        "completion_time_s",
        "jerk_mean",
        "mean_slip",
        "mean_speed_mps",
        "sim_time_s",
        "wall_time_s",
        "controller",
        "stall_recoveries",
    )
    row = {k: m[k] for k in keep}
    patch_keys = ("name", "terrain", "x_start", "x_end", "crossed", "time_s", "jerk_mean", "mean_slip")
    from panos.sim.falls import FALL_RULES_VERSION

    row.update(
        tuning=TUNING,
        stall_recovery=robot_stack(recovery),
        fall_rules=FALL_RULES_VERSION,
        course=course,
        speed=speed,
        payload_kg=payload,
        seed=seed,
        per_patch=[{k: p[k] for k in (*patch_keys, "mean_command_mps")} for p in m["per_patch"]],
    )
    return row


def _fmt(v: float | None, spec: str = ".1f") -> str:
    return "–" if v is None else format(v, spec)


def _ci(falls: int, n: int) -> str:
    from panos.hazard.intervals import wilson

    lo, hi = wilson(falls, n)
    return f"{100 * lo:.1f}–{100 * hi:.1f} %"


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per course × speed × payload: falls (with interval), where, completion time and jerk."""
    from panos.hazard.intervals import wilson

    cells = []
    keys = sorted({(r["course"], r["speed"], r["payload_kg"]) for r in rows})
    for course, v, p in keys:
        rs = [r for r in rows if (r["course"], r["speed"], r["payload_kg"]) == (course, v, p)]
        done = [r for r in rs if not r["fell"]]
        where = Counter(r["fall_patch"] for r in rs if r["fell"])
        falls = len(rs) - len(done)
        cells.append(
            {
                "course": course,
                "speed": v,
                "payload_kg": p,
                "runs": len(rs),
                "falls": falls,
                "fall_rate": falls / len(rs),
                "ci95": list(wilson(falls, len(rs))),
                "fall_patches": dict(where),
                "fall_reasons": dict(Counter(r["fall_reason"] for r in rs if r["fell"])),
                "completion_time_s": sum(r["completion_time_s"] for r in done) / len(done) if done else None,
                "jerk_mean": sum(r["jerk_mean"] for r in done) / len(done) if done else None,
                "stall_recoveries": sum(int(r.get("stall_recoveries") or 0) for r in rs),
                "runs_recovered": sum(1 for r in rs if r.get("stall_recoveries")),
            }
        )
    return {"cells": cells}


def hazard(rows: Iterable[dict[str, Any]]) -> Any:
    """Per-crossing table (terrain × constant speed × payload) over every run."""
    from panos.hazard.crossings import hazard_table, runs_from_metrics

    return hazard_table(runs_from_metrics(rows, speed_of="controller"))


def _kinds(cells: list[dict[str, Any]]) -> str:
    """Tip-overs and stalls apart: a stall is a robot stopped upright (the walking policy's standing
    attractor at a slow command with a wedged foot), a tip-over is the ground winning."""
    reasons: Counter[str] = Counter()
    for c in cells:
        reasons.update(c["fall_reasons"])
    n = sum(c["runs"] for c in cells)
    stalls = reasons.get("stalled", 0)
    tips = sum(reasons.values()) - stalls
    return f"tip-overs {tips}/{n} ({_ci(tips, n)}), stalls {stalls}/{n}"


def _floor_evidence(counted: list[dict[str, Any]], listed: list[dict[str, Any]]) -> tuple[int, int, str]:
    """Falls and runs of the ``counted`` floor cells, and the evidence line (per payload of ``listed``)."""
    n = sum(c["runs"] for c in counted)
    k = sum(c["falls"] for c in counted)
    per = ", ".join(f"{c['payload_kg']:g} kg {c['falls']}/{c['runs']}" for c in listed)
    return k, n, f"{k}/{n} ({per}; 95 % interval {_ci(k, n)}); {_kinds(counted)}"


def listed_outcomes(rows: list[dict[str, Any]]) -> list[str]:
    """Each slow failure named before the stall recovery: what the same seed does now."""
    by_job = {(r["course"], r["speed"], r["payload_kg"], r["seed"]): r for r in rows}
    lines = []
    for job, before in LISTED_FAILURES:
        course, speed, payload, seed = job
        name = f"`constant:{speed:g}` {course} {payload:g} kg seed {seed} (was {before})"
        r = by_job.get(job)
        if r is None:
            lines.append(f"- {name}: not run")
        elif r["fell"]:
            lines.append(
                f"- {name}: **{r['fall_reason']}** at x = {r['fall_x_m']:.1f} m ({r['fall_patch']}), "
                f"{r.get('stall_recoveries', 0)} stall recoveries"
            )
        else:
            lines.append(
                f"- {name}: finished in {r['completion_time_s']:.1f} s, "
                f"{r.get('stall_recoveries', 0)} stall recoveries"
            )
    return lines


def checks(summary: dict[str, Any], table: Any) -> dict[str, str]:
    """The tuning claims, each PASS/FAIL/PENDING with its evidence."""
    cells = summary["cells"]
    out: dict[str, str] = {}
    for course, need in (("mixed", 64), ("mixed-b", 32)):
        floor = [c for c in cells if c["course"] == course and c["speed"] == FLOOR_SPEED]
        bench = [c for c in floor if c["payload_kg"] in BENCH_PAYLOADS]
        if not bench:
            continue
        _, _, evidence = _floor_evidence(bench, floor)
        powered = len(bench) == len(BENCH_PAYLOADS) and all(c["runs"] >= need for c in bench)
        ok = all(c["falls"] / c["runs"] <= FLOOR_MAX_RATE for c in bench)
        stalls = sum(c["fall_reasons"].get("stalled", 0) for c in bench)
        verdict = ("PASS" if ok and stalls == 0 else "FAIL") if powered else "PENDING"
        out[
            f"constant:{FLOOR_SPEED:g} fails in <= 0.5 % of runs on {course} at each of 0/3/4.5 kg "
            f"(>= {need} runs each), 0 stalls"
        ] = f"{verdict}: {evidence}"

    def pooled(terrain: str, lo: float, hi: float, payloads: tuple[float, ...]) -> tuple[int, int]:
        fk = fn = 0
        for c in table.cells.values():
            if c.terrain == terrain and lo <= c.speed <= hi and c.payload_kg in payloads:
                fk += c.falls
                fn += c.crossings
        return fk, fn

    light = pooled("pebble", 0.75, 0.9, (0.0,))
    heavy = pooled("pebble", 0.75, 0.9, (3.0, 4.5))
    if light[1] and heavy[1]:
        ok = heavy[0] / heavy[1] >= 2 * max(light[0] / light[1], 0.02) and heavy[0] / heavy[1] >= 0.15
        out["pebble hazard grows with payload at 0.75-0.9 m/s"] = (
            f"{'PASS' if ok else 'FAIL'}: 0 kg {light[0]}/{light[1]}, "
            f"3-4.5 kg {heavy[0]}/{heavy[1]} per crossing"
        )
    light10, heavy10 = pooled("pebble", 0.75, 1.0, (0.0,)), pooled("pebble", 0.75, 1.0, (4.5,))
    if light10[1] and heavy10[1]:
        from panos.eval.statistics import fisher_greater

        p = fisher_greater(heavy10[0], heavy10[1], light10[0], light10[1])
        powered = min(light10[1], heavy10[1]) >= 36
        verdict = ("PASS" if p < 0.05 else "FAIL") if powered else "PENDING"
        out["pebble 0.75-1.0 m/s falls more at 4.5 than at 0 kg (one-sided Fisher p < 0.05, >= 36 each)"] = (
            f"{verdict}: 4.5 kg {heavy10[0]}/{heavy10[1]}, 0 kg {light10[0]}/{light10[1]} per crossing, "
            f"p = {p:.2g}"
        )
    easy = [pooled(t, 0.0, 1.0, BENCH_PAYLOADS) for t in ("concrete", "grass")]
    out["concrete and grass safe up to 1.0 m/s"] = (
        f"{'PASS' if all(f == 0 for f, _ in easy) else 'FAIL'}: concrete {easy[0][0]}/{easy[0][1]}, "
        f"grass {easy[1][0]}/{easy[1][1]} per crossing"
    )
    easy9 = [pooled(t, 0.0, 0.9, BENCH_PAYLOADS) for t in ("concrete", "grass")]
    out["concrete and grass safe up to 0.9 m/s"] = (
        f"{'PASS' if all(f == 0 for f, _ in easy9) else 'FAIL'}: concrete {easy9[0][0]}/{easy9[0][1]}, "
        f"grass {easy9[1][0]}/{easy9[1][1]} per crossing"
    )
    slow_gravel = pooled("gravel", 0.0, 0.6, BENCH_PAYLOADS)
    out["gravel safe up to 0.6 m/s"] = (
        f"{'PASS' if slow_gravel[0] == 0 else 'FAIL'}: {slow_gravel[0]}/{slow_gravel[1]} per crossing"
    )
    return out


#: Speed bands of the pooled per-crossing table (inclusive ranges, m/s).
BANDS = ((0.3, 0.45), (0.6, 0.6), (0.75, 0.9), (1.0, 1.0))


def pooled_markdown(table: Any) -> str:
    """Falls / crossings per terrain × speed band × benchmark payload (pooled over the courses)."""
    payloads = sorted({c.payload_kg for c in table.cells.values()})
    head = " | ".join(f"{lo:g}–{hi:g} m/s" if lo != hi else f"{lo:g} m/s" for lo, hi in BANDS)
    lines = [f"| terrain | payload (kg) | {head} |", "|---|---:|" + "---:|" * len(BANDS)]
    for terrain in ("concrete", "grass", "gravel", "pebble"):
        for p in payloads:
            cells = []
            for lo, hi in BANDS:
                k = n = 0
                for c in table.cells.values():
                    if c.terrain == terrain and c.payload_kg == p and lo <= c.speed <= hi:
                        k, n = k + c.falls, n + c.crossings
                cells.append(f"{k}/{n}" if n else "–")
            lines.append(f"| {terrain} | {p:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def markdown(
    summary: dict[str, Any],
    table: Any,
    chk: dict[str, str],
    tuning: str,
    stack: str | None,
    listed: list[str],
) -> str:
    robot = f"stall recovery `{stack}`" if stack else "no stall recovery"
    lines = [
        f"# Course tuning evidence (terrain tuning `{tuning}`, {robot}, no camera)",
        "",
        "Generated by `benchmarks/course.py`. Fall intervals are Wilson 95 %.",
        "",
        "## Checks",
        "",
        *[f"- {k}: {v}" for k, v in chk.items()],
        "",
        "## The slow failures named before the stall recovery, re-run by seed",
        "",
        *listed,
        "",
        "## Runs per course × constant speed × payload",
        "",
        "| course | speed (m/s) | payload (kg) | falls / runs | 95 % interval | fall patches (reason) "
        "| completion (s) | jerk mean (m/s³) | stall recoveries (runs) |",
        "|---|---:|---:|---:|---|---|---:|---:|---:|",
    ]
    for c in summary["cells"]:
        fp = ", ".join(f"{k} {n}" for k, n in sorted(c["fall_patches"].items())) or "–"
        fr = ", ".join(f"{k} {n}" for k, n in sorted(c["fall_reasons"].items()))
        lines.append(
            f"| {c['course']} | {c['speed']:g} | {c['payload_kg']:g} | {c['falls']}/{c['runs']} | "
            f"{_ci(c['falls'], c['runs'])} | {fp}{f' ({fr})' if fr else ''} | "
            f"{_fmt(c['completion_time_s'])} | {_fmt(c['jerk_mean'], '.0f')} | "
            f"{c.get('stall_recoveries', 0)} ({c.get('runs_recovered', 0)}) |"
        )
    lines += [
        "",
        "## Per-crossing falls pooled by speed band (all courses)",
        "",
        pooled_markdown(table),
        "## Per-crossing hazard (every run above, all courses)",
        "",
        table.markdown(),
    ]
    return "\n".join(lines) + "\n"


def plot(table: Any, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    terrains = ("concrete", "grass", "gravel", "pebble")
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.6), sharey=True)
    for ax, terrain in zip(axes, terrains, strict=True):
        for p in sorted({c.payload_kg for c in table.cells.values()}):
            cs = sorted(
                (c for c in table.cells.values() if c.terrain == terrain and c.payload_kg == p),
                key=lambda c: c.speed,
            )
            if not cs:
                continue
            from panos.hazard.intervals import wilson

            ci = [wilson(c.falls, c.crossings) for c in cs]
            rate = [c.falls / c.crossings for c in cs]
            ax.errorbar(
                [c.speed for c in cs],
                rate,
                yerr=[
                    [max(0.0, r - lo) for r, (lo, _) in zip(rate, ci, strict=True)],
                    [max(0.0, hi - r) for r, (_, hi) in zip(rate, ci, strict=True)],
                ],
                fmt="o-",
                capsize=2,
                label=f"{p:g} kg",
            )
        ax.set_title(terrain)
        ax.set_xlabel("constant command (m/s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("falls per crossing (Wilson 95 %)")
    axes[-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--stages",
        default="floor,second-floor,listed,sweep,second",
        help="comma-separated, run in this order: floor, second-floor, listed, sweep, second, "
        "calibration, calibration-rerun, tune",
    )
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--budget-min", type=float, default=0.0, help="stop after this many minutes (0: none)")
    ap.add_argument("--report-only", action="store_true", help="summarise the cached runs, run nothing")
    ap.add_argument(
        "--no-stall-recovery",
        action="store_true",
        help="the robot without its stall recovery (the runs before it; report in course-norecovery.*)",
    )
    ap.add_argument(
        "--fall-rules",
        default=None,
        help="report the rows judged by these fall rules (f1: before a dip needed 1 s; default: current)",
    )
    args = ap.parse_args()
    from panos.sim.terrain import TUNING

    RESULTS.mkdir(parents=True, exist_ok=True)
    cache = RESULTS / "course_runs.jsonl"
    rows: list[dict[str, Any]] = []
    if cache.exists():
        rows = [json.loads(line) for line in cache.read_text().splitlines() if line.strip()]
    recovery = not args.no_stall_recovery
    stack = robot_stack(recovery)
    if recovery:
        rows = [*rows, *reusable_rows(rows, TUNING, stack)]
    rows = [r for r in rows if r.get("tuning") == TUNING and is_current(r, stack, args.fall_rules)]
    stem = "course" if recovery else "course-norecovery"
    if args.fall_rules:
        stem += f"-{args.fall_rules}"
    have = {(r["course"], r["speed"], r["payload_kg"], r["seed"]) for r in rows}
    todo: list[Job] = []
    if not args.report_only:
        # stages in the order given (the most urgent evidence first); inside a stage, by seed
        ranked = [
            (k, place, job)
            for k, stage in enumerate(args.stages.split(","))
            for place, job in stage_jobs(stage.strip())
        ]
        for _, _, job in sorted(ranked, key=lambda r: (r[0], r[1])):
            if job not in have and job not in todo:
                todo.append(job)
    deadline = time.monotonic() + 60.0 * args.budget_min if args.budget_min else float("inf")
    if todo:
        from tqdm import tqdm

        with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            for row in tqdm(pool.map(partial(_one, recovery=recovery), todo), total=len(todo), desc="course"):
                rows.append(row)
                # opened per row: a handle held for the whole run keeps writing into a file that a
                # checkout or a copy has replaced, and those rows are lost
                with cache.open("a") as fh:
                    fh.write(json.dumps(row) + "\n")
                if time.monotonic() > deadline:
                    print(f"time budget reached after {len(rows)} runs; re-run to resume")
                    pool.shutdown(cancel_futures=True)
                    break
    # the calibration-rerun rows are the calibration runs that fell under f1, a subset chosen by its
    # outcome: they serve benchmarks/floor_references.py, never these tables
    rows = [r for r in rows if not (int(r["seed"]) >= CALIBRATION_FIRST_SEED and float(r["speed"]) >= 0.5)]
    summary = summarise(rows)
    table = hazard(rows)
    chk = checks(summary, table)
    from panos.config import atomic_write_json, atomic_write_text

    atomic_write_json(
        RESULTS / f"{stem}.json",
        {"tuning": TUNING, "stall_recovery": stack, "checks": chk, **summary, "hazard": table.rows()},
    )
    md = markdown(summary, table, chk, TUNING, stack, listed_outcomes(rows))
    atomic_write_text(RESULTS / f"{stem}.md", md)
    plot(table, RESULTS / f"{stem}.png")
    print("\n".join(f"{k}: {v}" for k, v in chk.items()))


if __name__ == "__main__":
    main()
