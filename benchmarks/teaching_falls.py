"""Where a teaching collection's falls happened: by commanded speed band, near a patch edge or not.

Diagnosis only (the model never sees it): each fall's base position, patch and command come from
its bag's own ``/sim/events``; a fall is *near an edge* when its base lies within ``--edge-m`` of a
boundary between two patches of the bag's course. Beside the counts, the share of the course's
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


def bag_falls(bag: Path) -> tuple[str | None, list[dict[str, Any]]]:
    """The bag's course (from its metadata) and its fall events."""
    from rosbags.highlevel import AnyReader

    from panos.data.msgs import make_typestore
    from panos.data.topics import TOPIC_EVENTS, TOPIC_METADATA

    course = None
    falls = []
    with AnyReader([bag], default_typestore=make_typestore(ros2=True, spot_flavour="ros1")) as reader:
        conns = [c for c in reader.connections if c.topic in (TOPIC_EVENTS, TOPIC_METADATA)]
        for conn, _, raw in reader.messages(connections=conns):
            data = json.loads(reader.deserialize(raw, conn.msgtype).data)
            if conn.topic == TOPIC_METADATA:
                course = data.get("course", course)
            elif data.get("event") == "fall":
                falls.append(data)
    return course, falls


def internal_edges(course: str) -> list[float]:
    """Boundaries between two patches of ``course`` (its start and end are not edges)."""
    from panos.sim.courses import get_course

    return [p.x_start for p in get_course(course).patches[1:]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("collection", type=Path, help="a collection folder (one sub-folder per bag)")
    ap.add_argument("--edge-m", type=float, default=0.6, help="near an edge: within this of a boundary")
    ap.add_argument("--compare", nargs="*", default=["mixed", "mixed-b"], help="courses to compare")
    args = ap.parse_args()
    from panos.sim.courses import get_course

    bags = sorted(p for p in args.collection.iterdir() if p.is_dir())
    if not bags:
        raise SystemExit(f"{args.collection}: no bag folders")
    counts: Counter[tuple[str, bool]] = Counter()
    courses: Counter[str] = Counter()
    for bag in bags:
        course, falls = bag_falls(bag)
        if course is None:
            print(f"{bag.name}: no /sim/metadata course; skipped")
            continue
        courses[course] += 1
        edges = internal_edges(course)
        for fall in falls:
            near = any(abs(float(fall["x_m"]) - e) <= args.edge_m for e in edges)
            cmd = float(fall.get("command_mps", 0.0))
            band = next(name for name, lo, hi in BANDS if lo <= cmd < hi)
            counts[(band, near)] += 1
    print(
        f"{len(bags)} bags ({dict(courses)}), {sum(counts.values())} falls; "
        f"near an edge: within {args.edge_m} m\n"
    )
    print("| command at the fall | falls | near an edge |")
    print("|---|---:|---:|")
    for name, _, _ in BANDS:
        n_near, n_far = counts[(name, True)], counts[(name, False)]
        print(f"| {name} | {n_near + n_far} | {n_near} |")
    print("\n| course | edges | length m | edges per m | metres near an edge |")
    print("|---|---:|---:|---:|---:|")
    for name in [*sorted(courses), *args.compare]:
        crs = get_course(name)
        n = len(internal_edges(name))
        near_share = min(1.0, n * 2 * args.edge_m / crs.length_m)
        print(f"| {name} | {n} | {crs.length_m:g} | {n / crs.length_m:.3f} | {100 * near_share:.0f} % |")


if __name__ == "__main__":
    main()
