"""Same simulation, old code and new: run figures and bag messages compared bit for bit.

Run: ``MUJOCO_GL=egl .venv/bin/python -m benchmarks.sim_identity [--baseline REF] [--runs N]``.
Writes ``benchmarks/results/sim_identity.{json,md}``.

The baseline is a git revision (default ``HEAD~1``, or a source folder with ``--baseline-src``): its
``src/`` is extracted into a temporary folder and imported in a subprocess, the working tree's in
another, and both walk the same list of runs:

- ``runs``: constant speeds 0.3-1.2 m/s, payloads 0-4.5 kg, both benchmark courses, camera on and
  off (``panos.sim.runner.run_course``); every figure of ``metrics.json`` but the wall time is
  compared exactly.
- ``bag``: one per-patch teleop bag with the camera (``panos.sim.collect.collect``); the serialised
  messages are compared topic by topic (count, stamps and the SHA-256 of every message's bytes).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"
REPO = Path(__file__).resolve().parent.parent

#: keys of metrics.json that measure the machine, not the simulation
_MACHINE_KEYS = {"wall_time_s", "real_time_factor"}


def run_plan(n_runs: int) -> list[dict[str, Any]]:
    """The runs both trees walk: speeds × payloads × courses × camera, spread over ``n_runs``."""
    speeds = [0.3, 0.45, 0.6, 0.75, 0.9, 1.0, 1.2]
    payloads = [0.0, 1.5, 3.0, 4.5]
    courses = ["mixed", "mixed-b"]
    runs = []
    for i in range(n_runs):
        runs.append(
            {
                "course": courses[i % 2],
                "payload_kg": payloads[(i // 2) % len(payloads)],
                "speed": speeds[i % len(speeds)],
                "seed": 700 + i,
                "camera": i % 4 == 3,
            }
        )
    return runs


def _message_digests(bag: Path) -> dict[str, Any]:
    from rosbags.highlevel import AnyReader

    out: dict[str, dict[str, Any]] = {}
    with AnyReader([bag]) as reader:
        for conn, stamp, raw in reader.messages():
            entry = out.setdefault(conn.topic, {"count": 0, "digest": hashlib.sha256()})
            entry["count"] += 1
            entry["digest"].update(stamp.to_bytes(8, "little"))
            entry["digest"].update(hashlib.sha256(bytes(raw)).digest())
    return {t: {"count": e["count"], "sha256": e["digest"].hexdigest()} for t, e in sorted(out.items())}


def fingerprint(n_runs: int, bag_seconds: float, work: Path) -> dict[str, Any]:
    """What this interpreter's ``panos`` simulates: run metrics and one bag's messages."""
    from panos.sim.collect import collect
    from panos.sim.runner import run_course

    runs = []
    for spec in run_plan(n_runs):
        metrics = run_course(
            spec["course"],
            spec["payload_kg"],
            f"constant:{spec['speed']}",
            spec["seed"],
            camera=spec["camera"],
        )
        runs.append({"spec": spec, "metrics": {k: v for k, v in metrics.items() if k not in _MACHINE_KEYS}})
    bag = work / "bag"
    collect("teleop", 2.0, bag_seconds, 3, bag, operator="per-patch", progress=False)
    return {"runs": runs, "bag": _message_digests(bag)}


def source_tree(baseline: str, into: Path) -> Path:
    """The ``src/`` folder of git revision ``baseline``, extracted under ``into`` (the old code a
    benchmark runs beside the working tree's)."""
    archive = subprocess.run(
        ["git", "-C", str(REPO), "archive", baseline, "src"], check=True, capture_output=True
    )
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into / "src"


def _fingerprint_in(src: Path, n_runs: int, bag_seconds: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="panos-identity-") as work:
        code = (
            "import json, sys; from pathlib import Path; from benchmarks.sim_identity import fingerprint; "
            f"json.dump(fingerprint({n_runs}, {bag_seconds}, Path({work!r})), sys.stdout)"
        )
        env = {
            **os.environ,
            "PYTHONPATH": f"{src}{os.pathsep}{REPO}",
            "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        }
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True
        )
        return json.loads(out.stdout)


def _same(a: Any, b: Any) -> bool:
    # NaN figures (a run that never reached the course) are equal to themselves here
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def compare(old: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
    """Per run the metric keys that differ (and keys only one side has); per topic the bag's verdict."""
    runs = []
    for o, n in zip(old["runs"], new["runs"], strict=True):
        keys = sorted(set(o["metrics"]) | set(n["metrics"]))
        differ = [
            k
            for k in keys
            if k in o["metrics"] and k in n["metrics"] and not _same(o["metrics"][k], n["metrics"][k])
        ]
        runs.append(
            {
                "spec": o["spec"],
                "differ": differ,
                "only_new": [k for k in keys if k not in o["metrics"]],
                "only_old": [k for k in keys if k not in n["metrics"]],
                "fell": n["metrics"].get("fell"),
                "completion_time_s": n["metrics"].get("completion_time_s"),
            }
        )
    topics = sorted(set(old["bag"]) | set(new["bag"]))
    bag = {t: old["bag"].get(t) == new["bag"].get(t) for t in topics}
    return {
        "runs": runs,
        "bag_topics_identical": bag,
        "identical": all(not r["differ"] and not r["only_old"] for r in runs) and all(bag.values()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="HEAD~1", help="git revision of the old code")
    ap.add_argument("--baseline-src", type=Path, default=None, help="or: the old code's src/ folder")
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--bag-seconds", type=float, default=60.0)
    args = ap.parse_args()
    old_src = args.baseline_src or source_tree(
        args.baseline, Path(tempfile.mkdtemp(prefix="panos-baseline-"))
    )
    old = _fingerprint_in(old_src, args.runs, args.bag_seconds)
    new = _fingerprint_in(REPO / "src", args.runs, args.bag_seconds)
    verdict = compare(old, new)
    head = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    )
    verdict["baseline"] = str(args.baseline_src or args.baseline)
    verdict["head"] = head.stdout.strip()
    lines = [
        "# Same simulation: old code against new",
        "",
        f"baseline `{verdict['baseline']}`, new: working tree at `{verdict['head']}`; "
        f"**{'identical' if verdict['identical'] else 'DIFFERENT'}**",
        "",
        "| course | payload kg | speed | seed | camera | fell | time s | differing figures |",
        "|---|---:|---:|---:|---|---|---:|---|",
    ]
    for r in verdict["runs"]:
        s = r["spec"]
        time_s = "-" if r["completion_time_s"] is None else f"{r['completion_time_s']:.2f}"
        differ = ", ".join(r["differ"]) or "none"
        if r["only_new"]:
            differ += f" (new keys: {', '.join(r['only_new'])})"
        lines.append(
            f"| {s['course']} | {s['payload_kg']:g} | {s['speed']:g} | {s['seed']} | {s['camera']} "
            f"| {r['fell']} | {time_s} | {differ} |"
        )
    lines += ["", "| bag topic | messages identical |", "|---|---|"]
    lines += [f"| `{t}` | {ok} |" for t, ok in verdict["bag_topics_identical"].items()]
    text = "\n".join(lines) + "\n"
    from panos.config import atomic_write_json, atomic_write_text

    RESULTS.mkdir(parents=True, exist_ok=True)
    atomic_write_json(RESULTS / "sim_identity.json", verdict)
    atomic_write_text(RESULTS / "sim_identity.md", text)
    print(text)
    if not verdict["identical"]:
        sys.exit(1)


if __name__ == "__main__":
    main()
