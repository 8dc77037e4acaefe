"""Each trained model's own hazard against the constant sweep (issue 23, "check it against what the
closed loop measures").

For every trained run with a hazard (``train/models/<training>/hazard.json`` under the report
directory) and every cell of the constant sweep (course × payload × constant speed, every run of
``constant:<v>``, calibration and evaluation seeds alike: none of them trained a model), the model
predicts the course's fall probability at that speed and payload,

    P = 1 − exp(−Σ_patches L_patch · Σ_k w_terrain(k) · λ(k, v, m)),

with ``w_terrain(k)`` the share of the metres its training rows on that terrain spent in visual
context ``k`` (the context of the ground under the feet, the hazard's ``context_lag_m`` back; the
terrain of a row from its bag's own ``/sim/events``: a simulator-only label, used
for this check and nowhere in training), and the sweep measures falls/runs with a Wilson 95 %
interval. A model is calibrated on the sweep when ≥ :data:`CALIBRATED_SHARE` of its cells have the
prediction inside the measured interval. ``sweep_calibration.png`` draws both against speed.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from panos.config import atomic_write_json
from panos.eval.records import RunRecord
from panos.hazard.intervals import wilson
from panos.hazard.online import RunHazard

#: Share of sweep cells whose measured interval must hold the prediction (issue 23's 80 %).
CALIBRATED_SHARE = 0.8
_CHUNK = 8192


@dataclass(frozen=True)
class SweepCell:
    """One model's prediction for one cell of the constant sweep, and what the sweep measured."""

    training: str
    """The trained run(s) whose hazard this is (names in backticks, comma-separated)."""
    course: str
    payload_kg: float
    speed_mps: float
    predicted: float
    falls: int
    runs: int

    @property
    def interval(self) -> tuple[float, float]:
        """Wilson 95 % interval of the measured fall rate."""
        return wilson(self.falls, self.runs)

    @property
    def inside(self) -> bool:
        """The prediction lies inside the measured interval."""
        lo, hi = self.interval
        return lo <= self.predicted <= hi


def sweep_cells(records: Sequence[RunRecord]) -> dict[tuple[str, float, float], tuple[int, int]]:
    """(course, payload, speed) → (falls, runs) over every ``constant:<v>`` run."""
    cells: dict[tuple[str, float, float], list[int]] = defaultdict(lambda: [0, 0])
    for r in records:
        if not r.method.startswith("constant:"):
            continue
        try:
            speed = float(r.method.split(":", 1)[1])
        except ValueError:
            continue
        cell = cells[(r.course, r.payload_kg, speed)]
        cell[0] += int(r.falls)
        cell[1] += 1
    return {k: (v[0], v[1]) for k, v in sorted(cells.items())}


def terrain_mix(
    run_dir: Path, hazard: RunHazard, cache: dict[str, dict[str, np.ndarray]] | None = None
) -> dict[str, np.ndarray]:
    """Terrain → share of metres per visual context (``hazard``'s) of the run's training rows (its
    datasets and token cache); empty when the datasets or their bags are gone."""
    from panos.data.contexts import pool_tokens, trailing_contexts
    from panos.data.store import Dataset, read_schema
    from panos.features.cache import load_tokens
    from panos.hazard.fit import row_exposure, row_groups
    from panos.model.payload import group_runs
    from panos.sim.plan import bag_crossings

    spec = json.loads((run_dir / "config.json").read_text(encoding="utf-8")).get("data") or {}
    if not spec.get("datasets") or not spec.get("token_key"):
        return {}
    k = len(hazard.kmeans.centroids)
    metres: dict[str, np.ndarray] = defaultdict(lambda: np.zeros(k))
    for ds in spec["datasets"]:
        try:
            arrays = Dataset(ds).arrays(["bag", "segment", "stamp_ns", "v_applied"])
            tokens = load_tokens(ds, spec["token_key"])
            bags = read_schema(ds).bags
        except (OSError, ValueError):
            return {}
        clusters = np.concatenate(
            [
                hazard.kmeans.assign(pool_tokens(tokens[lo : lo + _CHUNK]))
                for lo in range(0, len(tokens), _CHUNK)
            ]
        )
        names = np.asarray([str(b) for b in arrays["bag"]])
        stamps = np.asarray(arrays["stamp_ns"], np.int64)
        speed = np.clip(np.nan_to_num(np.asarray(arrays["v_applied"], np.float64)), 0.0, None)
        if hazard.model.context_lag_m > 0.0:
            # the ground a row walks on has the context of the frame that saw it (as fitted)
            # (a walk is one bag segment, as training groups its rows)
            walk = row_groups(arrays)
            walked = row_exposure(stamps, walk, speed)
            clusters = trailing_contexts(
                clusters, group_runs(walk, stamps), walked, hazard.model.context_lag_m
            )
        for bag in bags:
            key = f"{ds}::{bag.name}"
            if cache is not None and key in cache:
                per_row = cache[key]
            else:
                try:
                    crossings = bag_crossings(bag.path)["crossings"]
                except (OSError, ValueError, KeyError):
                    continue
                rows = np.flatnonzero(names == bag.name)
                parts: dict[str, list[np.ndarray]] = defaultdict(list)
                for cr in crossings:
                    parts[cr["terrain"]].append(
                        rows[(stamps[rows] >= cr["start_ns"]) & (stamps[rows] < cr["end_ns"])]
                    )
                per_row = {t: np.concatenate(chunks) for t, chunks in parts.items()}
                if cache is not None:
                    cache[key] = per_row
            for terrain, rows in per_row.items():
                # rows are camera frames at a fixed rate: a row's metres are its speed × the frame
                # interval, and the interval cancels in the shares
                np.add.at(metres[terrain], clusters[rows], speed[rows])
    return {t: w / w.sum() for t, w in metres.items() if w.sum() > 0}


#: Beside a trained run: its :func:`terrain_mix`, kept so that a report can be remade (or a
#: benchmark resumed elsewhere) once the training bags and datasets are gone.
TERRAIN_MIX_FILE = "terrain_mix.json"


def stored_terrain_mix(
    run_dir: Path, hazard: RunHazard, cache: dict[str, dict[str, np.ndarray]] | None = None
) -> dict[str, np.ndarray]:
    """:func:`terrain_mix`, computed once and kept in :data:`TERRAIN_MIX_FILE` beside the run (read
    back when it holds as many contexts as ``hazard`` has, at its contexts' lag)."""
    path = run_dir / TERRAIN_MIX_FILE
    k = len(hazard.kmeans.centroids)
    lag = hazard.model.context_lag_m
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))
        mix = {str(t): np.asarray(w, np.float64) for t, w in stored["shares"].items()}
        same_lag = float(stored.get("context_lag_m", 0.0)) == lag
        if mix and same_lag and all(len(w) == k for w in mix.values()):
            return mix
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        pass
    mix = terrain_mix(run_dir, hazard, cache)
    if mix:
        doc = {
            "what": "share of each terrain's training metres per visual context (sweep calibration)",
            "shares": {t: w.tolist() for t, w in mix.items()},
            "context_lag_m": lag,
        }
        atomic_write_json(path, doc)
    return mix


def course_fall_probability(
    hazard: RunHazard, mix: Mapping[str, np.ndarray], course: str, speed_mps: float, payload_kg: float
) -> float:
    """The predicted probability of a fall over ``course`` at a constant speed and payload (NaN
    when a terrain of the course has no training rows)."""
    from panos.sim.courses import get_course

    total = 0.0
    for patch in get_course(course).patches:
        if patch.terrain not in mix:
            return math.nan
        total += patch.length_m * terrain_hazard(hazard, mix[patch.terrain], speed_mps, payload_kg)
    return -math.expm1(-total)


def terrain_hazard(hazard: RunHazard, weights: np.ndarray, speed_mps: float, payload_kg: float) -> float:
    """The predicted falls per metre on a terrain whose metres fall in the hazard's visual contexts
    with ``weights`` (its row of :func:`terrain_mix`), at a constant speed and payload."""
    k = np.arange(len(weights))
    lam = hazard.model.hazard(k, np.full(len(k), speed_mps), np.full(len(k), payload_kg))
    return float(weights @ lam)


def sweep_calibration(root: Path, records: Sequence[RunRecord]) -> list[SweepCell]:
    """Every trained run's prediction for every sweep cell (none without trained hazards)."""
    models = root / "train" / "models"
    cells = sweep_cells(records)
    if not models.is_dir() or not cells:
        return []
    cache: dict[str, dict[str, np.ndarray]] = {}
    out = []
    # runs trained on the same rows with the same settings share one hazard: listed once, by all names
    shared: dict[bytes, list[Path]] = defaultdict(list)
    for run_dir in sorted(p for p in models.iterdir() if p.is_dir() and ".stale-" not in p.name):
        if (run_dir / "hazard.json").is_file():
            shared[(run_dir / "hazard.json").read_bytes()].append(run_dir)
    for runs_of_hazard in shared.values():
        run_dir = runs_of_hazard[0]
        name = ", ".join(f"`{p.name}`" for p in runs_of_hazard)
        hazard = RunHazard.from_run(run_dir)
        if hazard is None:
            continue
        mix = stored_terrain_mix(run_dir, hazard, cache)
        if not mix:
            continue
        for (course, payload, speed), (falls, runs) in cells.items():
            predicted = course_fall_probability(hazard, mix, course, speed, payload)
            if math.isfinite(predicted):
                out.append(SweepCell(name, course, payload, speed, predicted, falls, runs))
    return out


def _by_hazard(cells: Sequence[SweepCell]) -> list[tuple[str, list[SweepCell], int, str]]:
    """Per hazard: its cells, how many are inside, and PASS/FAIL at :data:`CALIBRATED_SHARE`."""
    out = []
    for training in sorted({c.training for c in cells}):
        own = [c for c in cells if c.training == training]
        inside = sum(c.inside for c in own)
        out.append((training, own, inside, "PASS" if inside >= CALIBRATED_SHARE * len(own) else "FAIL"))
    return out


def sweep_calibration_markdown(cells: Sequence[SweepCell]) -> str:
    """The section of ``report.md``: per model, each cell and the share inside."""
    if not cells:
        return ""
    lines = [
        "\n## Each model's hazard against the constant sweep (`sweep_calibration.png`)\n",
        "Predicted course fall probability of each trained run's own hazard at the sweep's constant speeds "
        "(its training rows' visual contexts per terrain), against the sweep's falls with their Wilson "
        f"95 % interval. Calibrated: ≥ {100 * CALIBRATED_SHARE:.0f} % of cells inside.\n",
    ]
    for training, own, inside, verdict in _by_hazard(cells):
        lines += [
            f"\n### {training}: {inside}/{len(own)} cells inside ({verdict})\n",
            "| course | payload kg | speed m/s | predicted | measured [95 % CI] | inside |",
            "|---|---|---|---|---|---|",
        ]
        for c in own:
            lo, hi = c.interval
            lines.append(
                f"| {c.course} | {c.payload_kg:g} | {c.speed_mps:g} | {100 * c.predicted:.2f}% | "
                f"{c.falls}/{c.runs} [{100 * lo:.1f}, {100 * hi:.1f}]% | {'yes' if c.inside else 'no'} |"
            )
    return "\n".join(lines) + "\n"


def plot_sweep_calibration(cells: Sequence[SweepCell], path: Path) -> None:
    """Predicted (lines) against measured (points with intervals) fall rate per speed, a panel per
    payload, a line per trained run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    payloads = sorted({c.payload_kg for c in cells})
    fig, axes = plt.subplots(
        1, max(len(payloads), 1), figsize=(4.2 * max(len(payloads), 1), 3.6), squeeze=False
    )
    for ax, payload in zip(axes[0], payloads, strict=False):
        here = [c for c in cells if c.payload_kg == payload]
        measured = {(c.course, c.speed_mps): c for c in here}
        for (_course, speed), c in sorted(measured.items()):
            lo, hi = c.interval
            rate = c.falls / c.runs
            ax.errorbar(speed, rate, yerr=[[rate - lo], [hi - rate]], fmt="ko", ms=4, capsize=3)
        for training in sorted({c.training for c in here}):
            own = sorted((c.speed_mps, c.predicted) for c in here if c.training == training)
            ax.plot([s for s, _ in own], [p for _, p in own], "-", label=training.replace("`", ""))
        ax.set_title(f"{payload:g} kg")
        ax.set_xlabel("constant speed (m/s)")
        ax.set_ylabel("falls per course")
        ax.set_ylim(0, 1)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sweep_calibration_summary(cells: Sequence[SweepCell]) -> str:
    """One line per hazard for ``targets.md``: the share of sweep cells inside, PASS at ≥ 80 %."""
    lines = ["| trained run(s) | cells inside | result |", "|---|---|---|"]
    for training, own, inside, verdict in _by_hazard(cells):
        lines.append(
            f"| {training} | {inside}/{len(own)} (needs {100 * CALIBRATED_SHARE:.0f} %) | {verdict} |"
        )
    return "\n".join(lines) + "\n"


def sweep_calibration_json(cells: Sequence[SweepCell]) -> list[dict[str, object]]:
    """The cells for ``results.json``."""
    return [
        {
            "training": c.training.replace("`", ""),
            "course": c.course,
            "payload_kg": c.payload_kg,
            "speed_mps": c.speed_mps,
            "predicted": c.predicted,
            "falls": c.falls,
            "runs": c.runs,
            "interval": list(c.interval),
            "inside": c.inside,
        }
        for c in cells
    ]
