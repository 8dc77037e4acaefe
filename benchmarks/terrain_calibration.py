"""Each trained model's fall hazard per terrain against the constant sweep's falls per crossing.

    python -m benchmarks.terrain_calibration --benchmark /work/cache/full --method panos \\
        [--write benchmarks/results/full/terrain_calibration.md]

The benchmark's sweep-calibration check (``panos.eval.sweep_calibration``) compares each model's
predicted *course* fall probability with the sweep's course fall rate; a course mixes four terrains,
so a hazard too high on one and too low on another can still pass. This splits it: per terrain ×
speed × payload, the model's probability of a fall while crossing one 6-m patch (its contexts
weighted by the terrain's training metres, :func:`stored_terrain_mix`) against the sweep runs that
crossed or fell on such a patch, with the Wilson 95 % interval of that rate
(:func:`panos.hazard.crossings.hazard_table`).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from panos.eval.sweep_calibration import stored_terrain_mix, terrain_hazard
from panos.hazard.crossings import HazardTable, hazard_table, runs_from_metrics
from panos.hazard.online import RunHazard
from panos.sim.courses import get_course

TERRAINS = ("concrete", "grass", "gravel", "pebble")


def sweep_table(benchmark: Path, course: str = "mixed") -> HazardTable:
    """Falls and crossings per (terrain, speed, payload) of the benchmark's calibration runs on
    ``course`` (a patch fallen on counts as a crossing, :func:`runs_from_metrics`)."""
    runs = [
        json.loads(f.read_text())
        for f in (benchmark / "calibration").glob(f"constant_*/{course}/*kg/seed*/metrics.json")
    ]
    return hazard_table(
        runs_from_metrics(runs), speed_grid=sorted({float(r["controller"][9:]) for r in runs})
    )


def table(benchmark: Path, method: str, course: str = "mixed") -> list[str]:
    """The markdown lines for one trained method."""
    run = benchmark / "train" / "models" / method
    hazard = RunHazard.from_run(run)
    if hazard is None:
        raise SystemExit(f"{run}: no hazard model (hazard.json)")
    mix = stored_terrain_mix(run, hazard)
    sweep = sweep_table(benchmark, course)
    length = {p.terrain: p.length_m for p in get_course(course).patches}
    speeds = sorted({c.speed for c in sweep.values()})
    payloads = sorted({c.payload_kg for c in sweep.values()})
    lines = [
        f"### `{method}`: predicted % per crossing / sweep falls of crossings [Wilson 95 %], `{course}`",
        "",
        "| payload | speed | " + " | ".join(f"{t} ({length[t]:g} m)" for t in TERRAINS) + " |",
        "|---|---|" + "---|" * len(TERRAINS),
    ]
    inside = total = high = 0
    expected = dict.fromkeys(TERRAINS, 0.0)
    measured = dict.fromkeys(TERRAINS, 0)
    crossed = dict.fromkeys(TERRAINS, 0)
    for kg in payloads:
        for v in speeds:
            cells = []
            for t in TERRAINS:
                cell = sweep.get((t, round(v, 4), round(kg, 4)))
                if t not in mix or cell is None or not cell.crossings:
                    cells.append("—")
                    continue
                pred = -math.expm1(-length[t] * terrain_hazard(hazard, mix[t], v, kg))
                lo, hi = cell.ci95
                expected[t] += pred * cell.crossings
                measured[t] += cell.falls
                crossed[t] += cell.crossings
                total += 1
                inside += lo <= pred <= hi
                high += pred > hi
                mark = "" if lo <= pred <= hi else (" **high**" if pred > hi else " **low**")
                cells.append(
                    f"{100 * pred:.1f} / {cell.falls}/{cell.crossings} [{100 * lo:.0f}, {100 * hi:.0f}]{mark}"
                )
            lines.append(f"| {kg:g} kg | {v:g} | " + " | ".join(cells) + " |")
    lines += ["", f"{inside} of {total} cells inside, {high} above, {total - inside - high} below.", ""]
    # one cell's interval is wide; over every cell a terrain's hazard too high or too low shows
    lines += [
        "| terrain | sweep crossings | falls the model expects | falls measured | expected / measured |",
        "|---|---:|---:|---:|---:|",
    ]
    for t in TERRAINS:
        ratio = f"{expected[t] / measured[t]:.2f}" if measured[t] else "—"
        lines.append(f"| {t} | {crossed[t]} | {expected[t]:.1f} | {measured[t]} | {ratio} |")
    lines.append("")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--benchmark", type=Path, required=True)
    ap.add_argument("--method", action="append", default=None, help="trained method (repeatable)")
    ap.add_argument("--write", type=Path, default=None)
    args = ap.parse_args()
    lines: list[str] = []
    for method in args.method or ["panos"]:
        lines += table(args.benchmark, method)
    print("\n".join(lines))
    if args.write:
        args.write.write_text("\n".join(lines))


if __name__ == "__main__":
    main()
