"""The scenario plots: the payload estimate against the true mass over x, the command over x
(``scenario_payload.png``, ``scenario_command.png``), from the runs' ``timeseries.csv`` and
``profile.json``."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from panos.eval.records import RunRecord, num

if TYPE_CHECKING:
    from panos.eval.report import ReportData


from panos.eval.scenario_checks import constant_stand_in, course_layout, scenario_of

#: What a scenario run's ``timeseries.csv`` gives the payload plot.
SERIES_COLUMNS: tuple[str, ...] = ("x_m", "payload_kg", "payload_estimate_kg")


def read_series(path: Path) -> dict[str, np.ndarray] | None:
    """``x_m``, ``payload_kg`` and ``payload_estimate_kg`` (NaN where empty) of a run's
    ``timeseries.csv``; None when it is missing or lacks a column."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError:
        return None
    reader = csv.DictReader(io.StringIO(text))
    if reader.fieldnames is None or not set(SERIES_COLUMNS) <= set(reader.fieldnames):
        return None
    cols: dict[str, list[float]] = {c: [] for c in SERIES_COLUMNS}
    for row in reader:
        for c in SERIES_COLUMNS:
            cols[c].append(num(row.get(c) or None))
    return {c: np.asarray(v, dtype=float) for c, v in cols.items()}


def _run_dir(root: Path, record: RunRecord) -> Path:
    return Path(root) / str(record.raw.get("run_dir", ""))  # an absolute run_dir ignores root


def load_series(
    root: Path, records: Sequence[RunRecord]
) -> dict[tuple[str, str], list[dict[str, np.ndarray]]]:
    """(scenario, method) → each run's series from ``RUN_DIR/sim/timeseries.csv``."""
    out: dict[tuple[str, str], list[dict[str, np.ndarray]]] = {}
    for r in records:
        series = read_series(_run_dir(root, r) / "sim" / "timeseries.csv")
        if series is not None:
            out.setdefault((scenario_of(r), r.method), []).append(series)
    return out


def load_scenario_profiles(
    root: Path, records: Sequence[RunRecord]
) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """(scenario, method) → each run's ``profile.json`` (command along the course)."""
    out: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in records:
        try:
            prof = json.loads((_run_dir(root, r) / "profile.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        out.setdefault((scenario_of(r), r.method), []).append(prof)
    return out


def _edges(course: str) -> np.ndarray:
    from panos.sim.courses import get_course

    crs = get_course(course)
    return np.linspace(crs.start_x_m, crs.length_m, int((crs.length_m - crs.start_x_m) / 0.25) + 1)


def band(runs: Sequence[tuple[np.ndarray, np.ndarray]], edges: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per x bin over runs: the mean and the 10–90 % band of each run's bin mean (NaN where no run
    has a sample)."""
    from panos.eval.plots import _binned_profile

    per_run = np.array(
        [_binned_profile([{"x_m": cast(Any, x), "command_mps": cast(Any, v)}], edges) for x, v in runs]
    )
    if per_run.size == 0:
        nan = np.full(len(edges) - 1, np.nan)
        return nan, nan, nan
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # bins no run reached
        return (
            np.nanmean(per_run, axis=0),
            np.nanpercentile(per_run, 10, axis=0),
            np.nanpercentile(per_run, 90, axis=0),
        )


def _shade(ax: Any, course: str, x_c: Sequence[float]) -> None:
    from panos.eval.plots import TERRAIN_COLOURS

    for x0, terrain, x1 in course_layout(course):
        ax.axvspan(x0, x1, color=TERRAIN_COLOURS.get(terrain, "#eeeeee"), alpha=0.5, lw=0)
    for x in x_c:
        ax.axvline(x, color="k", lw=0.8, ls=":")
    ax.grid(alpha=0.3)


def plot_scenario_payload(
    data: ReportData, series: Mapping[tuple[str, str], Sequence[Mapping[str, np.ndarray]]], path: Path
) -> None:
    """Per scenario the payload estimate over x (mean and 10–90 % band over seeds) of every method
    with an estimate, and the true mass (mean over seeds: the ramp shows)."""
    from panos.eval.plots import _pyplot, _save

    plt = _pyplot()
    scs = data.config.scenarios
    fig, axes = plt.subplots(1, max(1, len(scs)), figsize=(7 * max(1, len(scs)), 3.6), squeeze=False)
    for ax, sc in zip(axes[0], scs, strict=False):
        edges = _edges(sc.course)
        centres = (edges[1:] + edges[:-1]) / 2
        _shade(ax, sc.course, [x for x, _ in sc.changes])
        truth: list[tuple[np.ndarray, np.ndarray]] = []
        drawn = 0
        for j, m in enumerate(sc.methods):
            runs = series.get((sc.name, m), [])
            truth += [(s["x_m"], s["payload_kg"]) for s in runs]
            est = [
                (s["x_m"], s["payload_estimate_kg"])
                for s in runs
                if np.isfinite(s["payload_estimate_kg"]).any()
            ]
            if not est:
                continue
            mean, lo, hi = band(est, edges)
            ax.plot(centres, mean, color=f"C{j}", lw=1.3, label=f"{m} ({len(est)} runs)")
            ax.fill_between(centres, lo, hi, color=f"C{j}", alpha=0.2, lw=0)
            drawn += 1
        if truth:
            ax.plot(centres, band(truth, edges)[0], color="k", lw=1.5, ls="--", label="true mass")
        if not drawn:
            ax.text(0.5, 0.5, "no payload estimate recorded", transform=ax.transAxes, ha="center")
        ax.axhspan(sc.new_kg - 0.5, sc.new_kg + 0.5, color="k", alpha=0.06, lw=0)
        ax.set_title(
            f"{sc.name}: {sc.start_kg:g} → {sc.new_kg:g} kg at x = {sc.change_x_m:g} m ({sc.course})"
        )
        ax.set_xlabel("x along the course (m)")
        ax.set_ylabel("payload (kg)")
        if truth or drawn:
            ax.legend(fontsize=7, loc="best")
    fig.suptitle(
        "Payload estimate against the true mass (band: 10–90 % of seeds; grey: ±0.5 kg of the new mass)"
    )
    fig.tight_layout()
    _save(fig, path)


#: Panels per row of ``scenario_command.png``.
PLOT_COLUMNS = 4


def plot_scenario_commands(
    data: ReportData,
    scenario_profiles: Mapping[tuple[str, str], Sequence[Mapping[str, Any]]],
    profiles: Mapping[tuple[str, str, float], Sequence[Mapping[str, Any]]],
    path: Path,
) -> None:
    """Per scenario (row) and method (column): the command over x in the scenario (mean and 10–90 %
    band over seeds) against the same method's constant-payload runs at the start and the new mass."""
    from panos.eval.plots import _binned_profile, _pyplot, _save

    plt = _pyplot()
    # one row of at most PLOT_COLUMNS panels per scenario and group of methods
    rows = [
        (sc, sc.methods[k : k + PLOT_COLUMNS])
        for sc in data.config.scenarios
        for k in range(0, len(sc.methods), PLOT_COLUMNS)
    ]
    n_cols = max([len(ms) for _, ms in rows] or [1])
    fig, axes = plt.subplots(
        max(1, len(rows)), n_cols, figsize=(4.2 * n_cols, 3.2 * max(1, len(rows))), squeeze=False, sharey=True
    )
    for i, (sc, names) in enumerate(rows):
        edges = _edges(sc.course)
        centres = (edges[1:] + edges[:-1]) / 2
        for j in range(n_cols):
            ax = axes[i][j]
            if j >= len(names):
                ax.set_visible(False)
                continue
            m = names[j]
            _shade(ax, sc.course, [x for x, _ in sc.changes])
            runs = [
                (np.asarray(p.get("x_m", []), float), np.asarray(p.get("command_mps", []), float))
                for p in scenario_profiles.get((sc.name, m), [])
            ]
            if runs:
                mean, lo, hi = band(runs, edges)
                ax.plot(centres, mean, color="k", lw=1.4, label=f"{sc.name} ({len(runs)} runs)")
                ax.fill_between(centres, lo, hi, color="k", alpha=0.15, lw=0)
            stand_in = constant_stand_in(m, data.records)
            for kg, colour in ((sc.start_kg, "C0"), (sc.new_kg, "C3")):
                const = profiles.get((stand_in, sc.course, kg))
                if const:
                    who = "" if stand_in == m else f"{stand_in} "
                    ax.plot(
                        centres,
                        _binned_profile(const, edges),
                        color=colour,
                        lw=1.0,
                        ls="--",
                        label=f"{who}constant {kg:g} kg",
                    )
            ax.set_title(f"{sc.name}: {m}", fontsize=9)
            ax.set_xlabel("x (m)")
            if j == 0:
                ax.set_ylabel("command (m/s)")
            if ax.get_legend_handles_labels()[1]:
                ax.legend(fontsize=6, loc="lower right")
    fig.suptitle("Command along the course with a load change (dotted: the change)")
    fig.tight_layout()
    _save(fig, path)
