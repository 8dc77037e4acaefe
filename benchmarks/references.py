"""Out-of-sample check of the privileged references' hazard model (issue #10, item 2).

Run: ``nice -n 10 .venv/bin/python -m benchmarks.references [--calibration DIR] [--runs FILE]``.
Reads only existing runs (it simulates nothing):

- the *calibration* evidence: the rows with ``role == "calibration"`` of a ``results.json``
  (default: the committed full benchmark, ``benchmarks/results/full/results.json``, seeds
  500–507), or the constant-speed ``metrics.json`` files of a report's ``calibration/`` folder;
  ``--seeds A-B`` keeps those seeds only;
- the *independent* evidence: ``benchmarks/results/course_runs.jsonl`` (constant speeds on
  ``mixed``, seeds 0–63, rows of the current terrain tuning only), disjoint from the calibration
  seeds. It is read, never written.

From the calibration hazard table each rule predicts every constant speed's course fall
probability on ``mixed``; the table compares it with the fall rate realised on the independent
runs (Wilson 95 % interval). A prediction under the realised interval is a rule that flatters
that speed. Then: the references each rule picks from the calibration seeds, and how many
calibration seeds the default rule needs before ``oracle-terrain`` can beat the slowest constant
(the calibration evidence scaled at its own rates — optimistic where a cell's true hazard is above
0 but no fall was seen). Writes ``benchmarks/results/references.{md,json}``.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from panos.eval.records import RunRecord, record_from_row
from panos.eval.references import derive_references
from panos.hazard.crossings import HazardCell, HazardKey, hazard_table
from panos.hazard.evidence import CrossingHazard, fit_crossing_hazard
from panos.hazard.intervals import wilson

RESULTS = Path(__file__).resolve().parent / "results"
GRID = (0.3, 0.45, 0.6, 0.75, 0.9, 1.0, 1.2)
PAYLOADS = (0.0, 3.0, 4.5)
BUDGET = 0.02
#: (label, rule, quantile) of the estimators compared.
RULES: tuple[tuple[str, str, float | None], ...] = (
    ("old: isotonic MLE (0/n = 0)", "isotonic-mle", None),
    ("new: Jeffreys mean (default)", "jeffreys", None),
    ("Jeffreys 75 % quantile", "jeffreys", 0.75),
    ("Jeffreys 90 % quantile", "jeffreys", 0.9),
)


def calibration_records(source: Path, seeds: range) -> list[RunRecord]:
    """Constant-speed calibration runs on ``seeds`` from a results.json or a ``calibration/`` folder."""
    if source.is_file():
        rows = json.loads(source.read_text())["runs"]
        rows = [r for r in rows if r.get("role") == "calibration"]
    else:
        # Each run folder holds metrics.json and the simulator's own sim/metrics.json: take the former.
        rows = [json.loads(p.read_text()) for p in sorted(source.glob("*/*/*/seed*/metrics.json"))]
    keep = [r for r in rows if int(r["seed"]) in seeds and str(r["method"]).startswith("constant:")]
    return [record_from_row(r) for r in keep]


def independent_records(path: Path, course: str = "mixed") -> list[RunRecord]:
    """Rows of ``course_runs.jsonl`` of the current tuning on ``course`` (a torn last line is skipped)."""
    from panos.sim.terrain import TUNING

    out = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # the file is appended to while we read it
        # the calibration seeds' own re-runs (course.py's ``calibration`` stage) are not independent
        if row.get("tuning") == TUNING and row.get("course") == course and int(row["seed"]) < 500:
            out.append(record_from_row({**row, "method": row["controller"]}))
    return out


def layout(course: str = "mixed") -> list[tuple[str, str, float]]:
    """(patch, terrain, length) of a course."""
    from panos.sim.courses import get_course

    return [(p.name, p.terrain, p.length_m) for p in get_course(course).patches]


def course_fall(
    model: CrossingHazard, lay: Sequence[tuple[str, str, float]], speed: float, payload: float
) -> float:
    """The model's course fall probability at a constant speed."""
    i, j = model.speeds.index(speed), model.payloads.index(payload)
    survive = 1.0
    for _, terrain, length in lay:
        p, _ = model.patch(terrain, length, i, j)
        survive *= 1.0 - p
    return 1.0 - survive


def calibration_check(
    table: dict[HazardKey, HazardCell], indep: Sequence[RunRecord], lay: Sequence[tuple[str, str, float]]
) -> list[dict[str, Any]]:
    """Per rule: predicted vs realised course fall rate per constant speed × payload, and scores."""
    realised: dict[tuple[float, float], list[int]] = {}
    for r in indep:
        cell = realised.setdefault((float(r.method.split(":")[1]), r.payload_kg), [0, 0])
        cell[0] += int(r.fell)
        cell[1] += 1
    out = []
    for label, rule, q in RULES:
        model = fit_crossing_hazard(table, rule, q)
        cells, log_score, under, over, expected, seen = [], 0.0, 0, 0, 0.0, 0
        for (v, p), (k, n) in sorted(realised.items()):
            if v not in model.speeds or p not in model.payloads:
                continue
            pred = course_fall(model, lay, v, p)
            lo, hi = wilson(k, n)
            under += pred < lo
            over += pred > hi
            clipped = min(max(pred, 1e-6), 1 - 1e-6)  # a 0 prediction that falls scores ln 1e-6
            log_score += k * math.log(clipped) + (n - k) * math.log1p(-clipped)
            expected += n * pred
            seen += k
            cells.append(
                {"speed": v, "payload_kg": p, "predicted": pred, "falls": k, "runs": n, "ci": [lo, hi]}
            )
        out.append(
            {
                "rule": label,
                "cells": cells,
                "under": under,
                "over": over,
                "log_score": log_score,
                "expected_falls": expected,
                "falls": seen,
            }
        )
    return out


def scaled(table: dict[HazardKey, HazardCell], factor: float) -> dict[HazardKey, HazardCell]:
    """The table with ``factor`` times the evidence at the same rates (counts rounded)."""
    return {
        k: replace(
            c,
            crossings=round(c.crossings * factor),
            falls=round(c.falls * factor),
            metres=c.metres * factor,
            time_s=c.time_s * factor,
            timed=round(c.timed * factor),
        )
        for k, c in table.items()
    }


def seeds_needed(
    table: dict[HazardKey, HazardCell], n_seeds: int, lay: Sequence[tuple[str, str, float]]
) -> list[dict[str, Any]]:
    """Per calibration seed count (evidence scaled at the calibration rates): the default rule's
    references on ``mixed`` (speeds, predicted fall, within budget, time vs the slowest constant)."""
    rows = []
    for seeds in (8, 16, 24, 32, 48, 64, 96, 128):
        refs = derive_references(scaled(table, seeds / n_seeds), {"mixed": lay}, PAYLOADS, BUDGET)
        for p in PAYLOADS:
            o, t, b = refs.oracle[("mixed", p)], refs.terrain[("mixed", p)], refs.blind[("mixed", p)]
            rows.append(
                {
                    "seeds": seeds,
                    "payload_kg": p,
                    "oracle": o.speeds[0],
                    "oracle_within": o.within_budget,
                    "terrain": t.speeds,
                    "terrain_fall": t.fall_prob,
                    "terrain_within": t.within_budget,
                    "blind": b.speeds,
                    "blind_within": b.within_budget,
                    "slowest_fall": course_fall(refs.model, lay, GRID[0], p) if refs.model else math.nan,
                    "terrain_faster": t.within_budget and t.speeds != [GRID[0]] * len(lay),
                }
            )
    return rows


def calibration_core_s() -> dict[int, float]:
    """Core-seconds of the shipped full benchmark's calibration stage per calibration seed count,
    from the benchmark's own cost model (:func:`panos.eval.evaluate.estimate_cost`)."""
    from panos.eval.config import load_evaluate_config
    from panos.eval.evaluate import estimate_cost

    config = load_evaluate_config()
    out = {}
    for n in (8, 16, 24, 32, 48, 64, 96, 128):
        cfg = config.model_copy(update={"calibration_seeds": list(range(500, 500 + n))})
        out[n] = float(estimate_cost(cfg)["core_s"]["calibration"])
    return out


def pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def markdown(
    check: list[dict[str, Any]], refs: dict[str, Any], need: list[dict[str, Any]], meta: dict[str, Any]
) -> str:
    lines = [
        "# Out-of-sample check of the references' hazard model",
        "",
        f"Calibration: {meta['calibration_runs']} constant runs on `mixed`, seeds "
        f"{meta['calibration_seeds']}. Independent: {meta['independent_runs']} constant runs of "
        f"`course_runs.jsonl` (tuning `{meta['tuning']}`, seeds {meta['independent_seeds']}).",
        "Predicted = the rule's course fall probability from the calibration seeds; realised = falls / runs "
        "on the independent seeds [Wilson 95 %]. *under*: predictions below the realised interval (the rule "
        "flatters that speed); *over*: above it.",
        "",
        "| rule | under | over | log score | expected falls | realised falls |",
        "|---|---|---|---|---|---|",
    ]
    for c in check:
        lines.append(
            f"| {c['rule']} | {c['under']}/{len(c['cells'])} | {c['over']}/{len(c['cells'])} | "
            f"{c['log_score']:.1f} | {c['expected_falls']:.1f} | {c['falls']} |"
        )
    lines += ["", "| speed m/s | payload kg | realised | " + " | ".join(c["rule"] for c in check) + " |"]
    lines.append("|---|---|---|" + "---|" * len(check))
    for k, cell in enumerate(check[0]["cells"]):
        lo, hi = cell["ci"]
        real = f"{cell['falls']}/{cell['runs']} [{pct(lo)}, {pct(hi)}]"
        preds = []
        for c in check:
            x = c["cells"][k]
            mark = " ↓" if x["predicted"] < lo else (" ↑" if x["predicted"] > hi else "")
            preds.append(pct(x["predicted"]) + mark)
        lines.append(f"| {cell['speed']:g} | {cell['payload_kg']:g} | {real} | " + " | ".join(preds) + " |")
    lines += [
        "",
        "## References from the 8 calibration seeds (`mixed`, budget 2 %)",
        "",
        "| rule | reference | payload kg | speeds m/s | predicted fall | within budget |",
        "|---|---|---|---|---|---|",
    ]
    for label, plans in refs.items():
        for name, rows in plans.items():
            for r in rows:
                speeds = ", ".join(f"{v:g}" for v in r["speeds"])
                lines.append(
                    f"| {label} | {name} | {r['payload_kg']:g} | {speeds} | {pct(r['fall_prob'])} | "
                    f"{'yes' if r['within_budget'] else 'no (slowest)'} |"
                )
    lines += [
        "",
        "## Calibration seeds the default rule needs (evidence scaled at the calibration rates)",
        "",
        f"Cost (the benchmark's cost model, `panos evaluate --plan`): {meta['runs_per_seed']} constant runs "
        f"per calibration seed ≈ {meta['core_s_per_seed']:.0f} core-s "
        f"(≈ {meta['core_s_per_seed'] / 120:.1f} min on 2 cores).",
        "",
        "| seeds | calibration min on 2 cores | payload kg | all-0.3 predicted | oracle m/s "
        "| oracle-terrain m/s (predicted) | blind m/s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in need:
        t = ", ".join(f"{v:g}" for v in r["terrain"]) + f" ({pct(r['terrain_fall'])})"
        t += "" if r["terrain_within"] else " over budget"
        minutes = meta["core_s_by_seeds"][r["seeds"]] / 120
        lines.append(
            f"| {r['seeds']} | {minutes:.1f} | {r['payload_kg']:g} | {pct(r['slowest_fall'])} "
            f"| {r['oracle']:g}"
            f"{'' if r['oracle_within'] else ' (over)'} | {t} | {', '.join(f'{v:g}' for v in r['blind'])}"
            f"{'' if r['blind_within'] else ' (over)'} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calibration", type=Path, default=RESULTS / "full" / "results.json")
    ap.add_argument("--seeds", default="500-507", help="calibration seeds kept, A-B inclusive")
    ap.add_argument("--runs", type=Path, default=RESULTS / "course_runs.jsonl")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()
    from panos.sim.terrain import TUNING

    first, last = (int(x) for x in args.seeds.split("-"))
    cal = calibration_records(args.calibration, range(first, last + 1))
    indep = independent_records(args.runs)
    lay = layout("mixed")
    table = hazard_table(cal, GRID)
    check = calibration_check(table, indep, lay)
    refs: dict[str, Any] = {}
    for label, rule, q in RULES[:2]:
        r = derive_references(table, {"mixed": lay}, PAYLOADS, BUDGET, quantile=q, rule=rule)
        refs[label] = {
            name: [{"payload_kg": p, **vars(plan)} for (_, p), plan in sorted(plans.items())]
            for name, plans in (
                ("oracle", r.oracle),
                ("oracle-terrain", r.terrain),
                ("oracle-terrain-blind", r.blind),
            )
        }
    n_seeds = len({r.seed for r in cal})
    need = seeds_needed(table, n_seeds, lay)
    runs_per_seed = len(GRID) * len(PAYLOADS)
    core_s = calibration_core_s()
    seeds = sorted({r.seed for r in cal})
    iseeds = sorted({r.seed for r in indep})
    meta = {
        "calibration_runs": len(cal),
        "calibration_seeds": f"{seeds[0]}–{seeds[-1]}" if seeds else "none",
        "core_s_by_seeds": core_s,
        "independent_runs": len(indep),
        "independent_seeds": f"{iseeds[0]}–{iseeds[-1]}" if iseeds else "none",
        "tuning": TUNING,
        "runs_per_seed": runs_per_seed,
        "core_s_per_seed": (core_s[16] - core_s[8]) / 8,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "references.json").write_text(
        json.dumps({"meta": meta, "check": check, "references": refs, "seeds_needed": need}, indent=1) + "\n"
    )
    (args.out / "references.md").write_text(markdown(check, refs, need, meta))
    print((args.out / "references.md").read_text())


if __name__ == "__main__":
    main()
