"""Each trained model's fall hazard per terrain against the constant sweep's falls per crossing.

    python -m benchmarks.terrain_calibration --benchmark /work/cache/full --method panos \\
        [--write benchmarks/results/full/terrain_calibration.md]

The benchmark's sweep-calibration check (``panos.eval.sweep_calibration``) compares each model's
predicted *course* fall probability with the sweep's course fall rate; a course mixes four terrains,
so a hazard too high on one and too low on another can still pass. This splits it: per terrain ×
speed × payload, the model's probability of a fall while crossing one 6-m patch (its contexts
weighted by the terrain's training metres, :func:`stored_terrain_mix`) against the sweep runs that
crossed or fell on such a patch, with the Wilson 95 % interval of that rate.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np

from panos.eval.sweep_calibration import stored_terrain_mix
from panos.hazard.intervals import wilson
from panos.hazard.online import RunHazard
from panos.sim.courses import get_course

TERRAINS = ("concrete", "grass", "gravel", "pebble")


def sweep_crossings(benchmark: Path, course: str = "mixed") -> tuple[Counter, Counter]:
    """(falls, crossings) per (payload, speed, terrain) of the benchmark's calibration runs: a patch
    counts as crossed when the run crossed it or fell on it."""
    terrain_of = {p.name: p.terrain for p in get_course(course).patches}
    falls: Counter = Counter()
    crossings: Counter = Counter()
    for f in (benchmark / "calibration").glob(f"constant_*/{course}/*kg/seed*/metrics.json"):
        m = json.loads(f.read_text())
        speed = float(f.parts[-5].removeprefix("constant_"))
        payload = float(f.parts[-3].removesuffix("kg"))
        for p in m["per_patch"]:
            fell_here = bool(m["fell"]) and m.get("fall_patch") == p["name"]
            if p.get("crossed") or fell_here:
                crossings[(payload, speed, p["terrain"])] += 1
        if m["fell"] and m.get("fall_patch") in terrain_of:
            falls[(payload, speed, terrain_of[m["fall_patch"]])] += 1
    return falls, crossings


def table(benchmark: Path, method: str, patch_m: float = 6.0) -> list[str]:
    """The markdown lines for one trained method."""
    run = benchmark / "train" / "models" / method
    hazard = RunHazard.from_run(run)
    if hazard is None:
        raise SystemExit(f"{run}: no hazard model (hazard.json)")
    mix = stored_terrain_mix(run, hazard)
    falls, crossings = sweep_crossings(benchmark)
    speeds = sorted({k[1] for k in crossings})
    payloads = sorted({k[0] for k in crossings})
    lines = [
        f"### `{method}`: predicted % per {patch_m:g}-m crossing / sweep falls of crossings [95 %]",
        "",
        "| payload | speed | " + " | ".join(TERRAINS) + " |",
        "|---|---|" + "---|" * len(TERRAINS),
    ]
    inside = total = high = 0
    for kg in payloads:
        for v in speeds:
            cells = []
            for t in TERRAINS:
                n = crossings[(kg, v, t)]
                if t not in mix or n == 0:
                    cells.append("—")
                    continue
                w = mix[t]
                k = np.arange(len(w))
                lam = hazard.model.hazard(k, np.full(len(k), v), np.full(len(k), kg))
                pred = -math.expm1(-patch_m * float(w @ lam))
                lo, hi = wilson(falls[(kg, v, t)], n)
                total += 1
                inside += lo <= pred <= hi
                high += pred > hi
                mark = "" if lo <= pred <= hi else (" **high**" if pred > hi else " **low**")
                cells.append(
                    f"{100 * pred:.1f} / {falls[(kg, v, t)]}/{n} [{100 * lo:.0f}, {100 * hi:.0f}]{mark}"
                )
            lines.append(f"| {kg:g} kg | {v:g} | " + " | ".join(cells) + " |")
    lines += ["", f"{inside} of {total} cells inside, {high} above, {total - inside - high} below.", ""]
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
