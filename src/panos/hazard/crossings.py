"""Per-crossing hazard tables: how often a patch crossing ends in a fall, by terrain × speed × payload.

A *crossing* is one entry of the robot onto a patch at its start; it ends in a fall on that patch
or in reaching the patch's end. One builder, :func:`hazard_table`, counts the crossings of closed-loop
runs: their typed records (what the benchmark's references are derived from) or their raw metrics
dicts read by :func:`runs_from_metrics`; teleop bags are counted from their ``/sim/events``
(:mod:`panos.sim.plan`). Every table is a :class:`HazardTable` of :class:`HazardCell`, keyed by
``(terrain, speed, payload)`` and read as a mapping in key order; intervals are Wilson 95 %
(:mod:`panos.hazard.intervals`).

These tables describe the simulator and the collection (evaluation and reporting only): no model
may learn from the terrain names or patch boundaries they are keyed by.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from panos.hazard.intervals import wilson

__all__ = [
    "HazardCell",
    "HazardKey",
    "HazardTable",
    "PatchCrossing",
    "RunCrossings",
    "band_of",
    "crossings",
    "hazard_json",
    "hazard_table",
    "runs_from_metrics",
    "snap",
]

#: (terrain, commanded speed or band, payload kg).
HazardKey = tuple[str, float, float]


@dataclass
class HazardCell:
    """Crossings and falls of one terrain × commanded speed (band) × payload cell.

    Attributes:
        terrain: the patch terrain ("" when the cell is keyed elsewhere).
        speed: commanded speed (or its band's lower edge), m/s.
        payload_kg: payload.
        crossings: patches attempted (crossed, or fallen on).
        falls: falls on them.
        metres: patch length attempted (for per-metre rates).
        time_s: summed crossing time of the crossings that finished.
        timed: how many crossings ``time_s`` sums.
    """

    terrain: str = ""
    speed: float = math.nan
    payload_kg: float = math.nan
    crossings: int = 0
    falls: int = 0
    metres: float = 0.0
    time_s: float = 0.0
    timed: int = 0

    @property
    def rate(self) -> float:
        """Falls per crossing (NaN without crossings)."""
        return self.falls / self.crossings if self.crossings else math.nan

    @property
    def ci95(self) -> tuple[float, float]:
        """Wilson 95 % interval of the falls per crossing."""
        return wilson(self.falls, self.crossings)

    @property
    def seconds_per_metre(self) -> float:
        """Mean crossing time per metre of the finished crossings (NaN when none)."""
        metres = self.metres * self.timed / self.crossings if self.crossings else 0.0
        return self.time_s / metres if self.timed and metres > 0 else math.nan

    def count(self, fell: bool, metres: float = 0.0, time_s: float | None = None) -> None:
        """Add one crossing (``time_s``: its duration when it finished)."""
        self.crossings += 1
        self.falls += int(fell)
        self.metres += float(metres) if math.isfinite(metres) else 0.0
        if not fell and time_s is not None and math.isfinite(time_s):
            self.time_s += float(time_s)
            self.timed += 1

    def as_dict(self) -> dict[str, Any]:
        """JSON form: counts, rate (None without crossings), Wilson 95 % interval, falls per 100 m."""
        lo, hi = self.ci95
        return {
            "terrain": self.terrain,
            "speed_mps": self.speed,
            "payload_kg": self.payload_kg,
            "crossings": self.crossings,
            "falls": self.falls,
            "rate": self.rate if self.crossings else None,
            "ci95": [lo, hi],
            "metres": self.metres,
            "falls_per_100m": 100.0 * self.falls / self.metres if self.metres > 0 else None,
        }


@dataclass
class HazardTable(Mapping[HazardKey, HazardCell]):
    """Cells keyed by (terrain, speed, payload); speeds are grid values or band labels' lower edges.

    A mapping of its cells in key order (terrain, speed, payload).
    """

    cells: dict[HazardKey, HazardCell] = field(default_factory=dict)

    def __getitem__(self, key: HazardKey) -> HazardCell:
        return self.cells[key]

    def __iter__(self) -> Iterator[HazardKey]:
        return iter(sorted(self.cells))

    def __len__(self) -> int:
        return len(self.cells)

    def cell(self, terrain: str, speed: float, payload_kg: float) -> HazardCell:
        """The cell of a key (created empty on first use; keys rounded to 0.1 mm/s and 0.1 g)."""
        key = (terrain, round(float(speed), 4), round(float(payload_kg), 4))
        found = self.cells.get(key)
        if found is None:
            found = self.cells[key] = HazardCell(terrain=key[0], speed=key[1], payload_kg=key[2])
        return found

    def add(
        self,
        terrain: str,
        speed: float,
        payload_kg: float,
        fell: bool,
        metres: float = 0.0,
        time_s: float | None = None,
    ) -> None:
        """Count one crossing."""
        self.cell(terrain, speed, payload_kg).count(fell, metres, time_s)

    def rows(self) -> list[dict[str, Any]]:
        """Cells as dicts, sorted by terrain, speed, payload."""
        return [self.cells[k].as_dict() for k in sorted(self.cells)]

    def markdown(self, terrains: Sequence[str] | None = None) -> str:
        """A markdown table: terrain, speed, payload, falls / crossings, rate, Wilson 95 % interval."""
        lines = [
            "| terrain | speed (m/s) | payload (kg) | falls / crossings | rate | 95 % interval |",
            "|---|---:|---:|---:|---:|---|",
        ]
        for row in self.rows():
            if terrains is not None and row["terrain"] not in terrains:
                continue
            lo, hi = row["ci95"]
            rate = "–" if row["rate"] is None else f"{100 * row['rate']:.1f} %"
            lines.append(
                f"| {row['terrain']} | {row['speed_mps']:g} | {row['payload_kg']:g} | "
                f"{row['falls']}/{row['crossings']} | {rate} | {100 * lo:.1f}–{100 * hi:.1f} % |"
            )
        return "\n".join(lines) + "\n"


def band_of(speed: float, edges: Sequence[float]) -> float:
    """Lower edge of the band ``[edges[i], edges[i+1])`` holding ``speed`` (clamped to the ends)."""
    if not edges:
        return float(speed)
    lower = edges[0]
    for edge in edges:
        if speed + 1e-9 >= edge:
            lower = edge
    return float(lower)


def snap(value: float, grid: Sequence[float]) -> float:
    """The grid value nearest to ``value`` (the value itself, to 1 mm/s, when the grid is empty)."""
    return min(grid, key=lambda g: abs(g - value)) if grid else round(value, 3)


class _Patch(Protocol):
    @property
    def terrain(self) -> str: ...

    @property
    def crossed(self) -> bool: ...

    @property
    def command_mps(self) -> float: ...

    @property
    def length_m(self) -> float: ...

    @property
    def time_s(self) -> float: ...


class _Run(Protocol):
    """What a typed run record (:class:`panos.eval.records.RunRecord`) gives a crossing count."""

    @property
    def patches(self) -> Sequence[_Patch]: ...

    @property
    def fell(self) -> bool: ...

    @property
    def payload_kg(self) -> float: ...


def crossings(run: _Run) -> list[tuple[int, bool]]:
    """(patch index, fell on it) of every patch the run attempted: each crossed patch and the patch
    it fell on (the first one it did not cross)."""
    out = []
    for k, p in enumerate(run.patches):
        if p.crossed:
            out.append((k, False))
        else:
            if run.fell:
                out.append((k, True))
            break
    return out


def hazard_table(
    runs: Iterable[_Run], speed_grid: Sequence[float] = (), edges: Sequence[float] = ()
) -> HazardTable:
    """Crossings and falls per (terrain, commanded speed, payload) of runs (:func:`crossings`).

    A crossing's speed is its patch's ``command_mps`` in the band of ``edges`` that holds it
    (:func:`band_of`) or, without edges, snapped to ``speed_grid`` (:func:`snap`); crossings without
    a known command (older model runs) are left out.
    """
    table = HazardTable()
    for r in runs:
        for k, fell in crossings(r):
            p = r.patches[k]
            if not math.isfinite(p.command_mps):
                continue
            speed = band_of(p.command_mps, edges) if edges else snap(p.command_mps, speed_grid)
            table.cell(p.terrain, speed, r.payload_kg).count(fell, p.length_m, p.time_s)
    return table


def hazard_json(table: Mapping[HazardKey, HazardCell]) -> list[dict[str, Any]]:
    """The table as rows for ``results.json`` (``hazard``)."""
    out = []
    for (terrain, speed, payload), c in table.items():
        lo, hi = c.ci95
        out.append(
            {
                "terrain": terrain,
                "command_mps": speed,
                "payload_kg": payload,
                "crossings": c.crossings,
                "falls": c.falls,
                "rate": c.rate,
                "ci_lo": lo,
                "ci_hi": hi,
            }
        )
    return out


@dataclass(frozen=True)
class PatchCrossing:
    """A patch of a run's raw metrics, as :func:`hazard_table` reads it."""

    terrain: str
    crossed: bool
    command_mps: float
    length_m: float
    time_s: float = math.nan


@dataclass(frozen=True)
class RunCrossings:
    """The patches a run's raw metrics say it entered (:func:`runs_from_metrics`)."""

    patches: tuple[PatchCrossing, ...]
    fell: bool
    payload_kg: float


def runs_from_metrics(runs: Iterable[Mapping[str, Any]], speed_of: str = "controller") -> list[RunCrossings]:
    """Closed-loop run metrics dicts as runs for :func:`hazard_table` (one crossing per patch entered).

    A patch a run fell on counts the metres up to the fall (``fall_x_m``); finished crossings carry
    no time.

    Args:
        runs: metrics dicts with ``per_patch``, ``fall_patch``, ``payload_kg`` and either a
            ``controller`` spec ``constant:V`` (``speed_of="controller"``; other runs are left out)
            or per-patch ``mean_command_mps`` (``speed_of="command"``).
        speed_of: where a crossing's speed comes from.
    """
    out = []
    for run in runs:
        const = None
        if speed_of == "controller":
            spec = str(run.get("controller", ""))
            if not spec.startswith("constant:"):
                continue
            const = float(spec.split(":", 1)[1])
        patches = []
        for patch in run["per_patch"]:
            fell_here = bool(run.get("fell")) and run.get("fall_patch") == patch["name"]
            if not (patch["crossed"] or fell_here):
                continue
            speed = const if const is not None else patch.get("mean_command_mps")
            x0, x1 = float(patch.get("x_start", 0.0)), float(patch.get("x_end", 0.0))
            if fell_here and run.get("fall_x_m") is not None:
                x1 = min(x1, float(run["fall_x_m"]))
            command = math.nan if speed is None else float(speed)
            patches.append(PatchCrossing(patch["terrain"], not fell_here, command, max(0.0, x1 - x0)))
        fell = any(not p.crossed for p in patches)
        out.append(RunCrossings(tuple(patches), fell, float(run["payload_kg"])))
    return out
