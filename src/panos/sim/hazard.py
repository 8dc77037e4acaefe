"""Per-crossing hazard tables: how often a patch crossing ends in a fall, by terrain × speed × payload.

A *crossing* is one entry of the robot onto a patch at its start; it ends in a fall on that patch
or in reaching the patch's end. Counts come either from closed-loop run metrics (``per_patch`` and
``fall_patch`` of :func:`panos.sim.report.compute_metrics`) or from teleop bags (their
``/sim/events``, see :mod:`panos.sim.plan`). Intervals are Wilson 95 % score intervals.

These tables describe the simulator and the collection (reporting only): no model may learn from
the terrain names or patch boundaries they are keyed by.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

#: Two-sided 95 % normal quantile.
Z95 = 1.959963984540054


def wilson_interval(falls: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``falls / n`` (``(0, 1)`` when ``n == 0``).

    Raises:
        ValueError: ``falls`` outside ``[0, n]``.
    """
    if not 0 <= falls <= n:
        raise ValueError(f"falls must be within [0, n], got {falls} of {n}")
    if n == 0:
        return 0.0, 1.0
    p = falls / n
    z2 = z * z
    den = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass
class HazardCell:
    """Crossings and falls of one terrain × speed (band) × payload cell."""

    terrain: str
    speed: float
    payload_kg: float
    crossings: int = 0
    falls: int = 0
    metres: float = 0.0

    @property
    def rate(self) -> float | None:
        """Falls per crossing (None without crossings)."""
        return self.falls / self.crossings if self.crossings else None

    def as_dict(self) -> dict[str, Any]:
        """JSON form: counts, rate, Wilson 95 % interval and falls per 100 m."""
        lo, hi = wilson_interval(self.falls, self.crossings)
        return {
            "terrain": self.terrain,
            "speed_mps": self.speed,
            "payload_kg": self.payload_kg,
            "crossings": self.crossings,
            "falls": self.falls,
            "rate": self.rate,
            "ci95": [lo, hi],
            "metres": self.metres,
            "falls_per_100m": 100.0 * self.falls / self.metres if self.metres > 0 else None,
        }


@dataclass
class HazardTable:
    """Cells keyed by (terrain, speed, payload); speeds are grid values or band labels' lower edges."""

    cells: dict[tuple[str, float, float], HazardCell] = field(default_factory=dict)

    def add(self, terrain: str, speed: float, payload_kg: float, fell: bool, metres: float = 0.0) -> None:
        """Count one crossing."""
        key = (terrain, round(float(speed), 4), round(float(payload_kg), 4))
        cell = self.cells.get(key)
        if cell is None:
            cell = self.cells[key] = HazardCell(terrain=key[0], speed=key[1], payload_kg=key[2])
        cell.crossings += 1
        cell.falls += int(fell)
        cell.metres += float(metres)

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


def crossings_from_runs(
    runs: Iterable[Mapping[str, Any]],
    speed_of: str = "controller",
    edges: Sequence[float] = (),
) -> HazardTable:
    """Hazard table from closed-loop run metrics (one crossing per patch a run entered).

    Args:
        runs: metrics dicts with ``per_patch``, ``fall_patch``, ``payload_kg`` and either a
            ``controller`` spec ``constant:V`` (``speed_of="controller"``) or per-patch
            ``mean_command_mps`` (``speed_of="command"``).
        speed_of: where a crossing's speed comes from.
        edges: band edges for the speed (empty: the exact value).
    """
    table = HazardTable()
    for run in runs:
        const = None
        if speed_of == "controller":
            spec = str(run.get("controller", ""))
            if not spec.startswith("constant:"):
                continue
            const = float(spec.split(":", 1)[1])
        for patch in run["per_patch"]:
            fell_here = bool(run.get("fell")) and run.get("fall_patch") == patch["name"]
            if not (patch["crossed"] or fell_here):
                continue
            speed = const if const is not None else patch.get("mean_command_mps")
            if speed is None:
                continue
            x0, x1 = float(patch.get("x_start", 0.0)), float(patch.get("x_end", 0.0))
            if fell_here and run.get("fall_x_m") is not None:
                x1 = min(x1, float(run["fall_x_m"]))
            length = max(0.0, x1 - x0)
            table.add(
                patch["terrain"], band_of(float(speed), edges), float(run["payload_kg"]), fell_here, length
            )
    return table
