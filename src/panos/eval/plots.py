"""Plots of the report: hazard per crossing, time against fall rate (Pareto), speed profiles."""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from panos.config import atomic_write_bytes
from panos.eval.methods import NOMINAL, constant_speed
from panos.hazard.intervals import wilson

if TYPE_CHECKING:
    from panos.eval.report import ReportData

#: Shading per terrain in the speed-profile plot.
TERRAIN_COLOURS: dict[str, str] = {
    "concrete": "#d9d9d9",
    "grass": "#b7e1a1",
    "gravel": "#e6d3a3",
    "pebble": "#c9b79c",
}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())
    _pyplot().close(fig)


def plot_hazard(data: ReportData, path: Path) -> None:
    """Falls per crossing against commanded speed, one panel per terrain, one line per payload,
    Wilson intervals as bars; the monotone calibration fit dashed."""
    plt = _pyplot()
    terrains = sorted({k[0] for k in data.hazard}) or ["—"]
    fig, axes = plt.subplots(1, len(terrains), figsize=(4.2 * len(terrains), 3.6), squeeze=False, sharey=True)
    model = data.references.model
    for ax, terrain in zip(axes[0], terrains, strict=True):
        payloads = sorted({k[2] for k in data.hazard if k[0] == terrain})
        for j, payload in enumerate(payloads):
            cells = sorted((k[1], c) for k, c in data.hazard.items() if k[0] == terrain and k[2] == payload)
            v = np.array([s for s, _ in cells])
            rate = np.array([c.rate for _, c in cells])
            ci = np.array([wilson(c.falls, c.crossings) for _, c in cells]).reshape(-1, 2)
            colour = f"C{j}"
            ax.errorbar(
                v + 0.01 * (j - len(payloads) / 2),
                rate,
                yerr=[np.maximum(0, rate - ci[:, 0]), np.maximum(0, ci[:, 1] - rate)],
                fmt="-o",
                ms=3,
                capsize=2,
                color=colour,
                label=f"{payload:g} kg",
            )
            if model is not None and terrain in model.hazard and payload in model.payloads:
                fit = model.hazard[terrain][:, model.payloads.index(payload)]
                ax.plot(model.speeds, fit, "--", color=colour, lw=1)
        ax.set_title(terrain)
        ax.set_xlabel("commanded speed (m/s)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("falls per crossing")
    axes[0][-1].legend(fontsize=7)
    fig.suptitle("Hazard per crossing (bars: Wilson 95 %; dashed: monotone calibration fit)")
    _save(fig, path)


def plot_pareto(data: ReportData, path: Path) -> None:
    """Mean completion time against fall rate per method with intervals; one curve per family (the
    constant sweep, each trained model over its caution settings), the references as stars; one
    panel per payload and one pooled. The fall budget is a vertical line."""
    plt = _pyplot()
    panels: list[float | None] = [*data.payloads, None]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.8 * len(panels), 4.2), squeeze=False)
    families = sorted({p.family for p in data.pareto})
    # The constant sweep is grey; every other family gets a colour of the default cycle but its grey
    # (C7), so no method is mistaken for the sweep.
    palette = [f"C{i}" for i in range(10) if i != 7]
    others = [f for f in families if f != "constant"]
    colours = {f: palette[i % len(palette)] for i, f in enumerate(others)} | {"constant": "0.45"}
    for ax, payload in zip(axes[0], panels, strict=True):
        for family in families:
            pts = sorted(
                (p for p in data.pareto if p.family == family and p.payload_kg == payload),
                key=lambda p: p.order,
            )
            pts = [p for p in pts if math.isfinite(p.time_s)]
            if not pts:
                continue
            x = np.array([p.fall_rate for p in pts])
            y = np.array([p.time_s for p in pts])
            lo_x, hi_x = np.array([p.fall_lo for p in pts]), np.array([p.fall_hi for p in pts])
            xerr = [np.maximum(0, x - lo_x), np.maximum(0, hi_x - x)]
            y_lo = np.array([p.time_lo_s if math.isfinite(p.time_lo_s) else p.time_s for p in pts])
            y_hi = np.array([p.time_hi_s if math.isfinite(p.time_hi_s) else p.time_s for p in pts])
            marker = "*" if family.startswith("oracle") else "o"
            ax.errorbar(
                x,
                y,
                xerr=xerr,
                yerr=[np.maximum(0, y - y_lo), np.maximum(0, y_hi - y)],
                fmt=("-" if len(pts) > 1 else "") + marker,
                ms=8 if marker == "*" else 4,
                capsize=2,
                lw=1,
                color=colours[family],
                label=family,
            )
            if family == "constant":
                for p in pts:
                    ax.annotate(
                        f"{constant_speed(p.method) or 0:g}",
                        (p.fall_rate, p.time_s),
                        fontsize=6,
                        color="0.35",
                    )
        ax.axvline(data.config.fall_budget, color="r", lw=0.8, ls=":", label="fall budget")
        unseen = " (unseen)" if payload in data.unseen_payloads else ""
        ax.set_title("pooled" if payload is None else f"payload {payload:g} kg{unseen}")
        ax.set_xlabel("fall rate per run")
        ax.set_ylabel("mean completion time (s)")
        ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=7, loc="best")
    fig.suptitle("Time against falls (lower-left is better; bars: 95 % intervals)")
    _save(fig, path)


def _binned_profile(profiles: Sequence[Mapping[str, Sequence[float]]], edges: np.ndarray) -> np.ndarray:
    """Mean command per x bin over several runs' profiles (NaN where no run has samples)."""
    sums = np.zeros(len(edges) - 1)
    counts = np.zeros(len(edges) - 1)
    for prof in profiles:
        x = np.asarray(prof.get("x_m", []), dtype=float)
        v = np.asarray(prof.get("command_mps", []), dtype=float)
        if x.size == 0 or x.size != v.size:
            continue
        idx = np.digitize(x, edges) - 1
        ok = (idx >= 0) & (idx < len(sums)) & np.isfinite(v)
        np.add.at(sums, idx[ok], v[ok])
        np.add.at(counts, idx[ok], 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def plot_speed_profiles(
    data: ReportData,
    profiles: Mapping[tuple[str, str, float], Sequence[Mapping[str, Sequence[float]]]],
    patches: Mapping[str, Sequence[tuple[str, str, float, float]]],
    path: Path,
    skip_sweep: bool = True,
) -> None:
    """Command against x per method, one panel per payload and course, patches shaded.

    Args:
        data: the report data (methods and payloads).
        profiles: (method, course, payload) -> list of ``{"x_m": [...], "command_mps": [...]}``.
        patches: course -> (name, terrain, x_start, x_end) per patch.
        path: the PNG to write.
        skip_sweep: draw only ``constant:1.0`` of the sweep (the others are flat lines).
    """
    plt = _pyplot()
    courses = sorted({c for _, c, _ in profiles}) or sorted(patches)
    n_rows, n_cols = max(1, len(data.payloads)), max(1, len(courses))
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(8 * n_cols, 3.2 * n_rows), squeeze=False)
    for i, payload in enumerate(data.payloads):
        for j, course in enumerate(courses):
            ax = axes[i][j]
            segs = list(patches.get(course, ()))
            x_hi = max((s[3] for s in segs), default=30.0)
            for name, terrain, x0, x1 in segs:
                ax.axvspan(x0, x1, color=TERRAIN_COLOURS.get(terrain, "#eeeeee"), alpha=0.6, lw=0)
                ax.text(
                    (x0 + x1) / 2,
                    1.0,
                    name,
                    transform=ax.get_xaxis_transform(),
                    ha="center",
                    va="bottom",
                    fontsize=7,
                )
            edges = np.linspace(-2.0, x_hi, int((x_hi + 2.0) / 0.25) + 1)
            centres = (edges[1:] + edges[:-1]) / 2
            for m in data.methods:
                if skip_sweep and constant_speed(m) is not None and m != NOMINAL:
                    continue
                runs = profiles.get((m, course, payload))
                if runs:
                    ax.plot(centres, _binned_profile(runs, edges), label=m, lw=1.3)
            unseen = " (unseen)" if payload in data.unseen_payloads else ""
            ax.set_title(f"{course}, payload {payload:g} kg{unseen}", pad=12)
            ax.set_xlabel("x along the course (m)")
            ax.set_ylabel("command (m/s)")
            ax.set_xlim(edges[0], x_hi)
            ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    _save(fig, path)
