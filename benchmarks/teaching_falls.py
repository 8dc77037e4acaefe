"""Where a teaching collection's falls happened: by commanded speed band, near a patch edge or not.

Diagnosis only (the model never sees it): each fall's base position, patch and command come from
its bag's own ``/sim/events`` and its course's patches from its ``/sim/metadata``; a fall is *near an
edge* when its base lies within ``--edge-m`` of a boundary between two patches, and *while slowing*
when the command at the fall was below the speed planned for the patch it was on (the ``per-patch``
operator slows for a slower patch ahead before its edge, so the robot is still faster than the
command says). Beside the counts, the share of the course's
metres that lie that near an edge, and the edges per metre of the course and of the courses the
benchmark scores on: a hazard per metre fitted on one layout carries that layout's edge density.

Run: ``python -m benchmarks.teaching_falls COLLECTION_DIR [--edge-m 0.6]`` (e.g.
``~/.cache/panos/collect/teleop-<key>``: the folder of a ``panos sim collect --plan ... --cache``).
Reads only ``/sim/events`` and ``/sim/metadata`` (about a second per 500-s bag).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path
from typing import Any

BANDS: tuple[tuple[str, float, float], ...] = (
    ("< 0.6 m/s", 0.0, 0.6),
    ("0.6-0.9 m/s", 0.6, 0.9),
    (">= 0.9 m/s", 0.9, float("inf")),
)


def bag_falls(bag: Path) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """The bag's metadata and its fall events, each with ``patch_command_mps``: the speed planned
    for the patch it was on (None after a restart inside a patch)."""
    from rosbags.highlevel import AnyReader

    from panos.data.msgs import make_typestore
    from panos.data.topics import TOPIC_EVENTS, TOPIC_METADATA

    meta = None
    falls = []
    planned: float | None = None
    with AnyReader([bag], default_typestore=make_typestore(ros2=True, spot_flavour="ros1")) as reader:
        conns = [c for c in reader.connections if c.topic in (TOPIC_EVENTS, TOPIC_METADATA)]
        for conn, _, raw in reader.messages(connections=conns):
            data = json.loads(reader.deserialize(raw, conn.msgtype).data)
            if conn.topic == TOPIC_METADATA:
                meta = data
            elif data.get("event") == "patch":
                planned = data.get("command_mps") if data.get("phase") == "enter" else None
            elif data.get("event") == "fall":
                falls.append({**data, "patch_command_mps": planned})
                planned = None
            elif data.get("event") == "reset":
                planned = None
    return meta, falls


def internal_edges(patches: list[dict[str, Any]]) -> list[float]:
    """Boundaries between two patches (a course's start and end are not edges)."""
    return [float(p["x_start"]) for p in patches[1:]]


def near_edge_share(edges: list[float], length_m: float, edge_m: float) -> float:
    """Share of ``[0, length_m]`` within ``edge_m`` of an edge (overlaps counted once)."""
    spans = sorted((max(0.0, e - edge_m), min(length_m, e + edge_m)) for e in edges)
    covered, end = 0.0, 0.0
    for lo, hi in spans:
        lo = max(lo, end)
        if hi > lo:
            covered += hi - lo
            end = hi
    return covered / length_m


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("collection", type=Path, help="a collection folder (one sub-folder per bag)")
    ap.add_argument("--edge-m", type=float, default=0.6, help="near an edge: within this of a boundary")
    ap.add_argument("--compare", nargs="*", default=["mixed", "mixed-b"], help="courses to compare")
    args = ap.parse_args()
    from panos.sim.courses import get_course

    bags = sorted(p for p in args.collection.iterdir() if p.is_dir() and p.with_suffix(".done").exists())
    if not bags:
        raise SystemExit(f"{args.collection}: no finished bag folders (BAG/ beside BAG.done)")
    counts: Counter[tuple[str, str]] = Counter()
    layouts: dict[str, list[dict[str, Any]]] = {}
    read = 0
    for bag in bags:
        meta, falls = bag_falls(bag)
        if not meta or not meta.get("patches"):
            print(f"{bag.name}: no course patches in /sim/metadata; skipped")
            continue
        read += 1
        layouts.setdefault(str(meta.get("course")), meta["patches"])
        edges = internal_edges(meta["patches"])
        for fall in falls:
            if "command_mps" not in fall:
                counts[("unknown", "all")] += 1
                continue
            cmd = float(fall["command_mps"])
            band = next(name for name, lo, hi in BANDS if lo <= cmd < hi)
            counts[(band, "all")] += 1
            if any(abs(float(fall["x_m"]) - e) <= args.edge_m for e in edges):
                counts[(band, "near")] += 1
                planned = fall["patch_command_mps"]
                if planned is not None and cmd < float(planned) - 0.02:
                    counts[(band, "near, slowing")] += 1
    total = sum(n for (_, kind), n in counts.items() if kind == "all")
    print(
        f"{read} bags ({', '.join(sorted(layouts))}), {total} falls; near an edge: within {args.edge_m} m\n"
    )
    print("| command at the fall | falls | near an edge | of which while slowing for the next patch |")
    print("|---|---:|---:|---:|")
    for name in [b[0] for b in BANDS] + (["unknown"] if counts[("unknown", "all")] else []):
        near, slowing = counts[(name, "near")], counts[(name, "near, slowing")]
        print(f"| {name} | {counts[(name, 'all')]} | {near} | {slowing} |")
    print("\n| course | edges | length m | edges per m | metres near an edge |")
    print("|---|---:|---:|---:|---:|")
    compare = {
        c: [{"x_start": p.x_start, "x_end": p.x_end} for p in get_course(c).patches] for c in args.compare
    }
    compare = {c: patches for c, patches in compare.items() if c not in layouts}
    for name, patches in {**layouts, **compare}.items():
        length = float(patches[-1]["x_end"])
        edges = internal_edges(patches)
        share = near_edge_share(edges, length, args.edge_m)
        print(f"| {name} | {len(edges)} | {length:g} | {len(edges) / length:.3f} | {100 * share:.0f} % |")


if __name__ == "__main__":
    main()
