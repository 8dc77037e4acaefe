"""Collection plans: which teleop bags to record, recorded in parallel and resumably, and reported.

``panos sim collect --plan PLAN.yaml --out DIR --jobs N`` reads a :class:`CollectPlan`, expands it
into bags (:func:`plan_bags`, names ``teleop-<course>-<payload>kg-<k>``), records the missing ones
over ``N`` processes (a ``<bag>.done`` marker per finished bag, as the evaluation's collection does;
an unfinished bag is recorded again) and writes ``DIR/plan.json`` and ``DIR/plan.md``: per cell
terrain × payload × speed band, the crossings and falls, counted from each bag's own
``/sim/events`` (patch enter/exit and fall events) and ``/sim/cmd_vel`` (the mean command over
each crossing). The per-patch events serve this report only; the model never sees terrain names
or patch boundaries.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from panos.config import atomic_write_json, atomic_write_text, json_safe
from panos.hazard.crossings import HazardTable, band_of
from panos.hazard.intervals import wilson
from panos.sim.falls import FallConfig
from panos.workers import exit_with_parent


class CollectPlan(BaseModel):
    """A training collection: payloads × bags, each bag one course drive of ``duration_s``.

    Attributes:
        course: course driven (a training course; the benchmark courses stay unseen if it is not one).
        payloads_kg: payloads, one set of bags each.
        bags_per_payload: bags per payload.
        duration_s: simulated seconds per bag.
        operator: ``per-patch`` or ``random`` (see :mod:`panos.sim.collect`).
        speed_grid: ``per-patch``: one grid for all terrains, or grids per terrain (None: defaults).
        operator_options: ``per-patch``: further :class:`panos.sim.collect.PerPatchOperator` fields.
        speed_range_mps: ``random``: the speed range.
        seed: bag ``i`` of the plan (in :func:`plan_bags` order) uses ``seed + i``.
        camera: record the camera (training needs it).
        stall_recovery: the robot's own stall recovery (:mod:`panos.sim.recovery`) while recording.
        band_edges_mps: lower edges of the report's speed bands (midway between grid speeds, so
            that a crossing's mean command, a little off its set speed near the patch ends,
            stays in its band).
        hazard_terrains: terrains whose hazardous band the plan is sized for.
        hazard_band_mps: the band where the hazard changes (inclusive).
        target_crossings: crossings wanted per hazard terrain × payload × band inside the band (about
            100 tell a 2 % from an 8 % per-crossing hazard).
    """

    model_config = ConfigDict(extra="forbid")

    course: str = "teleop"
    payloads_kg: list[float] = Field(default_factory=lambda: [0.0, 1.0, 2.0, 3.0, 4.0])
    bags_per_payload: int = Field(default=4, ge=1)
    duration_s: float = Field(default=600.0, gt=0)
    operator: str = "per-patch"
    speed_grid: list[float] | dict[str, list[float]] | None = None
    operator_options: dict[str, Any] = Field(default_factory=dict)
    speed_range_mps: tuple[float, float] = (0.2, 1.2)
    seed: int = 5000
    camera: bool = True
    stall_recovery: bool = True
    band_edges_mps: list[float] = Field(default_factory=lambda: [0.0, 0.375, 0.625, 0.925, 1.15])
    hazard_terrains: list[str] = Field(default_factory=lambda: ["gravel", "pebble"])
    hazard_band_mps: tuple[float, float] = (0.375, 0.925)
    target_crossings: int = Field(default=100, ge=1)

    @field_validator("payloads_kg")
    @classmethod
    def _payloads(cls, v: list[float]) -> list[float]:
        if not v or any(not 0.0 <= p <= 5.0 for p in v):
            raise ValueError(f"payloads_kg must be non-empty, each within [0, 5] kg, got {v}")
        return v

    @field_validator("band_edges_mps")
    @classmethod
    def _edges(cls, v: list[float]) -> list[float]:
        if not v or any(b <= a for a, b in itertools.pairwise(v)):
            raise ValueError(f"band_edges_mps must be increasing, got {v}")
        return v


class BagSpec(BaseModel):
    """One bag of a plan."""

    model_config = ConfigDict(extra="forbid")

    name: str
    course: str
    payload_kg: float
    seed: int
    duration_s: float
    operator: str
    speed_grid: list[float] | dict[str, list[float]] | None = None
    operator_options: dict[str, Any] = Field(default_factory=dict)
    speed_range_mps: tuple[float, float] = (0.2, 1.2)
    camera: bool = True
    stall_recovery: bool = True


def plan_bags(plan: CollectPlan) -> list[BagSpec]:
    """The plan's bags in a fixed order (bag ``k`` of every payload, then ``k + 1``, ...).

    Interleaving payloads means a collection cut short still covers every payload evenly.
    """
    bags = []
    i = 0
    for k in range(plan.bags_per_payload):
        for payload in plan.payloads_kg:
            bags.append(
                BagSpec(
                    name=f"teleop-{plan.course}-{payload:g}kg-{k}",
                    course=plan.course,
                    payload_kg=payload,
                    seed=plan.seed + i,
                    duration_s=plan.duration_s,
                    operator=plan.operator,
                    speed_grid=plan.speed_grid,
                    operator_options=dict(plan.operator_options),
                    speed_range_mps=plan.speed_range_mps,
                    camera=plan.camera,
                    stall_recovery=plan.stall_recovery,
                )
            )
            i += 1
    return bags


def done_marker(bag_dir: Path) -> Path:
    """The marker written once a bag is complete."""
    return bag_dir.with_name(bag_dir.name + ".done")


def record_bag(spec: BagSpec, out_dir: str | Path) -> str:
    """Record one bag of a plan (skipped if done; an unfinished one is recorded again)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from panos.sim.collect import collect

    bag = Path(out_dir) / spec.name
    done = done_marker(bag)
    if done.exists():
        return str(bag)
    if bag.exists():
        shutil.rmtree(bag) if bag.is_dir() else bag.unlink()
    per_patch = spec.operator == "per-patch"
    summary = collect(
        spec.course,
        spec.payload_kg,
        spec.duration_s,
        spec.seed,
        bag,
        speed_range=spec.speed_range_mps,
        camera=spec.camera,
        progress=False,
        operator=spec.operator,
        speed_grid=spec.speed_grid if per_patch else None,
        operator_options=spec.operator_options if per_patch else None,
        stall_recovery=spec.stall_recovery,
    )
    atomic_write_text(done, json.dumps({"falls": summary["falls"], "laps": summary["laps"]}) + "\n")
    return str(bag)


def _record(args: tuple[dict[str, Any], str]) -> str:
    return record_bag(BagSpec.model_validate(args[0]), args[1])


_REPORT_FIELDS = {"band_edges_mps", "hazard_terrains", "hazard_band_mps", "target_crossings"}


def _bag_fields(plan: CollectPlan) -> Any:
    """The fields that decide which bags a plan records (not how its report is cut)."""
    return json_safe(plan.model_dump(exclude=_REPORT_FIELDS))


def collection_dir(plan: CollectPlan) -> Path:
    """The plan's folder in the content-addressed collection cache (see :mod:`panos.sim.provenance`)."""
    from panos.sim.provenance import cache_root, plan_key

    return cache_root() / "collect" / f"{plan.course}-{plan_key(_bag_fields(plan))}"


def prepare_plan_folder(plan: CollectPlan, out: Path) -> None:
    """Create or reopen ``out`` for ``plan``'s bags: the plan is saved as ``plan.yaml``.

    Raises:
        ValueError: ``out`` holds another plan (any bag field differs), or bags recorded by another
            simulator (:class:`panos.sim.provenance.StaleCollectionError`).
    """
    import yaml

    from panos.sim.provenance import check_provenance

    out.mkdir(parents=True, exist_ok=True)
    saved = out / "plan.yaml"
    if saved.exists():
        old = CollectPlan.model_validate(yaml.safe_load(saved.read_text()) or {})
        if _bag_fields(old) != _bag_fields(plan):
            raise ValueError(f"{out} holds another plan ({saved}); use a new directory")
    else:
        atomic_write_text(saved, yaml.safe_dump(json_safe(plan.model_dump()), sort_keys=False))
    check_provenance(out)


def run_plan(
    plan: CollectPlan,
    out_dir: str | Path,
    jobs: int = 1,
    progress: Callable[[int, int, str], None] | None = None,
) -> list[Path]:
    """Record every missing bag of ``plan`` into ``out_dir`` over ``jobs`` processes; return all bags.

    Resumable: finished bags (their ``.done`` marker) are skipped. The plan is saved as
    ``out_dir/plan.yaml`` beside the bags; a plan whose bags differ (any field but the report's
    ``band_edges_mps``, ``hazard_terrains``, ``hazard_band_mps``, ``target_crossings``) is refused,
    and so are bags recorded by another simulator (``provenance.json``).

    Raises:
        ValueError: ``out_dir`` holds another plan or stale bags.
    """
    out = Path(out_dir)
    prepare_plan_folder(plan, out)
    specs = plan_bags(plan)
    todo = [s for s in specs if not done_marker(out / s.name).exists()]
    finished = len(specs) - len(todo)
    if progress:
        progress(finished, len(specs), "")
    if jobs <= 1:
        for spec in todo:
            record_bag(spec, out)
            finished += 1
            if progress:
                progress(finished, len(specs), spec.name)
    elif todo:
        os.environ.setdefault("LP_NUM_THREADS", "1")  # llvmpipe: one render thread per process
        with ProcessPoolExecutor(
            max_workers=jobs, initializer=exit_with_parent, initargs=(os.getpid(),)
        ) as pool:
            futures = {pool.submit(_record, (s.model_dump(), str(out))): s.name for s in todo}
            for fut in as_completed(futures):
                fut.result()
                finished += 1
                if progress:
                    progress(finished, len(specs), futures[fut])
    return [out / s.name for s in specs]


# --------------------------------------------------------------------------------------------
# The plan report: crossings and falls counted from the bags
# --------------------------------------------------------------------------------------------


def bag_crossings(bag: str | Path) -> dict[str, Any]:
    """Crossings of one bag from its own ``/sim/events`` and ``/sim/cmd_vel``.

    A crossing starts at a ``patch``/``enter`` event and ends at the matching ``exit`` event (or at
    a ``reset`` at the course end) or at a fall on that patch; its speed is the mean forward command
    over it. Returns the metadata, ``crossings`` (terrain, patch, command_mps, fell, metres),
    falls, the recorded seconds and the number of random-operator falls outside a crossing.
    """
    from rosbags.highlevel import AnyReader

    from panos.data.msgs import make_typestore
    from panos.data.topics import TOPIC_CMD, TOPIC_EVENTS, TOPIC_METADATA

    events: list[tuple[int, dict[str, Any]]] = []
    cmd_t: list[int] = []
    cmd_v: list[float] = []
    meta: dict[str, Any] = {}
    with AnyReader([Path(bag)], default_typestore=make_typestore(ros2=True, spot_flavour="ros1")) as reader:
        conns = [c for c in reader.connections if c.topic in (TOPIC_EVENTS, TOPIC_CMD, TOPIC_METADATA)]
        for conn, ns, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic == TOPIC_CMD:
                cmd_t.append(ns)
                cmd_v.append(float(msg.linear.x))
            else:
                data = json.loads(msg.data)
                if conn.topic == TOPIC_METADATA:
                    meta.update(data)
                else:
                    events.append((ns, data))
    import numpy as np

    t = np.asarray(cmd_t, dtype=np.int64)
    v = np.asarray(cmd_v, dtype=float)

    def mean_cmd(t0: int, t1: int) -> float | None:
        sel = (t >= t0) & (t <= t1)
        return float(v[sel].mean()) if sel.any() else None

    crossings: list[dict[str, Any]] = []
    open_: tuple[int, dict[str, Any]] | None = None
    falls = 0
    marks = {
        kind: sorted(ns for ns, ev in events if ev.get("event") == kind)
        for kind in ("near_miss", "stall_recovery")
    }
    for ns, ev in sorted(events, key=lambda e: e[0]):
        kind = ev.get("event")
        if kind == "patch" and ev.get("phase") == "enter":
            open_ = (ns, ev)
        elif kind == "patch" and ev.get("phase") == "exit" and open_ is not None:
            if open_[1].get("patch") == ev.get("patch"):
                crossings.append(_crossing(open_, ns, ev, False, mean_cmd))
            open_ = None
        elif kind == "fall":
            falls += 1
            if open_ is not None and open_[1].get("patch") == ev.get("patch"):
                crossings.append(_crossing(open_, ns, ev, True, mean_cmd))
            open_ = None
        elif kind == "reset":
            if open_ is not None and ev.get("reason") == "lap":  # the last patch ends at the course end
                crossings.append(_crossing(open_, ns, open_[1], False, mean_cmd))
            open_ = None
    for c in crossings:  # stumbles and step-outs during each crossing
        c["near_misses"] = sum(1 for ns in marks["near_miss"] if c["start_ns"] <= ns <= c["end_ns"])
        c["stall_recoveries"] = sum(1 for ns in marks["stall_recovery"] if c["start_ns"] <= ns <= c["end_ns"])
    seconds = (int(t[-1]) - int(t[0])) / 1e9 if len(t) > 1 else 0.0
    return {
        "bag": str(bag),
        "metadata": meta,
        "crossings": crossings,
        "falls": falls,
        "seconds": seconds,
        "near_misses": len(marks["near_miss"]),
        "stall_recoveries": len(marks["stall_recovery"]),
    }


def _crossing(
    start: tuple[int, dict[str, Any]],
    end_ns: int,
    end: dict[str, Any],
    fell: bool,
    mean_cmd: Callable[[int, int], float | None],
) -> dict[str, Any]:
    ns0, ev0 = start
    x_end = end.get("x_m", ev0.get("x_m", 0.0))
    return {
        "patch": ev0.get("patch"),
        "terrain": ev0.get("terrain"),
        "start_ns": ns0,
        "end_ns": end_ns,
        "command_mps": mean_cmd(ns0, end_ns),
        "set_mps": ev0.get("command_mps"),
        "fell": fell,
        "metres": max(0.0, float(x_end) - float(ev0.get("x_m", 0.0))),
    }


def plan_report(plan: CollectPlan, out_dir: str | Path) -> dict[str, Any]:
    """Count the finished bags of ``plan`` in ``out_dir``; write ``plan.json`` and ``plan.md``.

    Returns the report: totals, per-bag summaries, the hazard cells (terrain × payload × band) and,
    per hazard terrain × payload × band inside ``hazard_band_mps``, whether ``target_crossings``
    were reached and how many are missing.
    """
    out = Path(out_dir)
    specs = plan_bags(plan)
    table = HazardTable()
    per_bag = []
    total_s = 0.0
    total_falls = 0
    near: dict[tuple[str, float, float], list[int]] = {}  # cell -> [near misses, stall recoveries]
    for spec in specs:
        bag = out / spec.name
        if not done_marker(bag).exists():
            per_bag.append({"name": spec.name, "done": False})
            continue
        info = bag_crossings(bag)
        total_s += info["seconds"]
        total_falls += info["falls"]
        for c in info["crossings"]:
            if c["command_mps"] is None or c["terrain"] is None:
                continue
            band = band_of(c["command_mps"], plan.band_edges_mps)
            table.add(c["terrain"], band, spec.payload_kg, c["fell"], c["metres"])
            counts = near.setdefault((c["terrain"], round(band, 4), round(spec.payload_kg, 4)), [0, 0])
            counts[0] += int(c.get("near_misses", 0))
            counts[1] += int(c.get("stall_recoveries", 0))
        per_bag.append(
            {
                "name": spec.name,
                "done": True,
                "payload_kg": spec.payload_kg,
                "seconds": info["seconds"],
                "falls": info["falls"],
                "crossings": len(info["crossings"]),
                "near_misses": info["near_misses"],
                "stall_recoveries": info["stall_recoveries"],
            }
        )
    lo, hi = plan.hazard_band_mps
    bands = [b for b in plan.band_edges_mps if lo - 1e-9 <= b <= hi + 1e-9 and b < hi]
    coverage = []
    for terrain in plan.hazard_terrains:
        for payload in plan.payloads_kg:
            for band in bands:
                key = (terrain, round(band, 4), round(payload, 4))
                cell = table.cells.get(key)
                n = cell.crossings if cell else 0
                k = cell.falls if cell else 0
                nm, sr = near.get(key, [0, 0])
                coverage.append(
                    {
                        "terrain": terrain,
                        "payload_kg": payload,
                        "band_mps": band,
                        "crossings": n,
                        "falls": k,
                        "ci95": list(wilson(k, n)),
                        "near_misses": nm,
                        "stall_recoveries": sr,
                        "reached": n >= plan.target_crossings,
                        "missing": max(0, plan.target_crossings - n),
                    }
                )
    report = {
        "plan": json_safe(plan.model_dump()),
        "bags_planned": len(specs),
        "bags_done": sum(1 for b in per_bag if b["done"]),
        "recorded_hours": total_s / 3600.0,
        "falls": total_falls,
        "near_misses": sum(c[0] for c in near.values()),
        "stall_recoveries": sum(c[1] for c in near.values()),
        "cells": [
            {
                **row,
                **dict(
                    zip(("near_misses", "stall_recoveries"), near.get(_cell_key(row), [0, 0]), strict=True)
                ),
            }
            for row in table.rows()
        ],
        "coverage": coverage,
        "bags": per_bag,
    }
    atomic_write_json(out / "plan.json", report)
    atomic_write_text(out / "plan.md", plan_markdown(report, table))
    return report


def _cell_key(row: dict[str, Any]) -> tuple[str, float, float]:
    return (str(row["terrain"]), round(float(row["speed_mps"]), 4), round(float(row["payload_kg"]), 4))


def plan_markdown(report: dict[str, Any], table: HazardTable) -> str:
    """``plan.md``: totals, the target coverage and the full hazard table."""
    plan = report["plan"]
    lo, hi = plan["hazard_band_mps"]
    lines = [
        f"# Collection plan on `{plan['course']}` ({plan['operator']} operator)",
        "",
        f"- bags: {report['bags_done']} of {report['bags_planned']} done "
        f"({plan['bags_per_payload']} per payload × {', '.join(f'{p:g}' for p in plan['payloads_kg'])} kg, "
        f"{plan['duration_s']:g} s each)",
        f"- recorded: {report['recorded_hours']:.2f} h of simulated teleop, {report['falls']} falls, "
        f"{report.get('near_misses', 0)} near misses during crossings (trunk dips under "
        f"{FallConfig().near_miss_height_m:g} m that walked on), "
        f"{report.get('stall_recoveries', 0)} stall recoveries",
        f"- target: {plan['target_crossings']} crossings per {', '.join(plan['hazard_terrains'])} × payload "
        f"× band in {lo:g}-{hi:g} m/s; reached in "
        f"{sum(c['reached'] for c in report['coverage'])} of {len(report['coverage'])} cells",
        "",
        "## Coverage of the hazardous band",
        "",
        "| terrain | payload (kg) | band from (m/s) | falls / crossings | 95 % interval | near misses "
        "| stall recoveries | missing |",
        "|---|---:|---:|---:|---|---:|---:|---:|",
    ]
    for c in report["coverage"]:
        lo_ci, hi_ci = c["ci95"]
        lines.append(
            f"| {c['terrain']} | {c['payload_kg']:g} | {c['band_mps']:g} | {c['falls']}/{c['crossings']} | "
            f"{100 * lo_ci:.1f}–{100 * hi_ci:.1f} % | {c.get('near_misses', 0)} | "
            f"{c.get('stall_recoveries', 0)} | {c['missing']} |"
        )
    lines += [
        "",
        "## Every cell (terrain × band × payload; band = lower edge of the mean command's band)",
        "",
        table.markdown(),
    ]
    return "\n".join(lines) + "\n"
