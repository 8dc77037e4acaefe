"""Ingest at the scale of real logs: throughput against a plain ``rosbags`` read, memory against bag
length, and ``--jobs`` on two bags.

Run: ``.venv/bin/python -m benchmarks.ingest [--seconds 20]``. Writes ``benchmarks/results/ingest.json``.

The bags imitate a Spot with a RealSense (``spot_ros1`` preset, ROS 1 ``.bag``): 640×480 JPEG
frames of ~140 kB at 15 Hz on ``/camera/color/image_raw/compressed``, joint states at 100 Hz, feet
and odometry at 50 Hz, commands at 20 Hz. Three lengths: 1×, 4× and 16× ``--seconds``.

Each measurement runs in its own subprocess (imports are not timed; peak memory is that run's own):

- ``plain``: ``rosbags``' ``AnyReader`` over the bag, deserialising every message: the floor any
  reader pays;
- ``ingest``: ``panos.data.ingest.ingest`` of the same bag, as ``panos ingest`` runs it (frames
  decoded at reduced scale on worker processes); peak RSS of the ingest process itself
  (``VmHWM``) and, sampled every 0.1 s, the memory of the ingest process plus its decode workers
  together (summed PSS, so pages the workers share are counted once);
- ``ingest_threads``: the same with the frames decoded on threads of the ingest process (how ingest
  ran before), for the 1× bag;
- ``jobs``: two 4× bags into one dataset with ``--jobs 1`` and ``--jobs 2``.

CPU seconds are recorded too (the ingest process, its decode workers, the plain read), and from them
the ratio two idle cores would give (``ratio_vs_plain_cpu_2cores``: plain CPU over max(ingest main
CPU, total ingest CPU / 2)), since on a shared machine wall times mostly measure the neighbours.

Targets (issue 12): ingest ≥ 0.2 × the plain read's speed (same bag, same run); peak RSS of the 16×
bag ≤ 1.1 × that of the 1× bag and ≤ 200 MB; ``--jobs 2`` ≥ 1.7 × faster than one bag after the
other on 2 cores. The machine's load average is recorded with every run: on a shared machine the
timings are only comparable within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results" / "ingest.json"
HEAVY_MODULES = ("torch", "transformers", "matplotlib")


def _bag_bytes(path: Path) -> int:
    return (
        sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
        if path.is_dir()
        else path.stat().st_size
    )


def _status_kb(pid: int | str, key: str) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return 0


def _descendants(root: int) -> list[int]:
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            ppid = _status_kb(entry.name, "PPid")
            parents.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        for child in parents.get(pid, []):
            out.append(child)
            todo.append(child)
    return out


def _pss_kb(pid: int | str) -> int:
    """Proportional set size: shared pages (a forkserver's preloaded modules) counted once overall."""
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return _status_kb(pid, "VmRSS")


def _cpu_s(pid: int | str) -> float:
    """User + system CPU seconds of a process so far."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return 0.0


class _TreeRss:
    """Peak of (this process + its descendants)' summed PSS, and each descendant's CPU seconds,
    sampled in a thread (decode workers are children of the forkserver, not of this process)."""

    def __init__(self, period_s: float = 0.1) -> None:
        self.peak_kb = 0
        self.child_cpu: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(period_s,), daemon=True)

    def _run(self, period_s: float) -> None:
        me = os.getpid()
        while not self._stop.is_set():
            kids = _descendants(me)
            total = _pss_kb(me) + sum(_pss_kb(p) for p in kids)
            for p in kids:
                self.child_cpu[p] = max(self.child_cpu.get(p, 0.0), _cpu_s(p))
            self.peak_kb = max(self.peak_kb, total)
            self._stop.wait(period_s)

    def __enter__(self) -> _TreeRss:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def _worker(mode: str, bags: list[Path], out: Path, jobs: int) -> dict[str, Any]:
    # Imports happen before the clock starts: the comparison is of reading, not of start-up.
    t_import = time.perf_counter()
    from panos.data.ingest import ingest
    from panos.data.presets import get_preset

    import_s = time.perf_counter() - t_import
    heavy = sorted(m for m in HEAVY_MODULES if m in sys.modules)
    if mode == "plain":
        from rosbags.highlevel import AnyReader

        from panos.data.msgs import make_typestore

        typestore = make_typestore(False, "ros1")
    t0 = time.perf_counter()
    cpu0 = _cpu_s("self")
    with _TreeRss() as tree:
        if mode == "plain":
            n = 0
            with AnyReader(bags, default_typestore=typestore) as reader:
                for conn, _t, raw in reader.messages():
                    reader.deserialize(raw, conn.msgtype)
                    n += 1
            result: dict[str, Any] = {"messages": n}
        else:
            decode = "threads" if mode == "ingest_threads" else "auto"
            report = ingest(bags, get_preset("spot_ros1"), out, jobs=jobs, decode=decode)
            result = {
                "sequences": report.sequences,
                "errors": [b.error for b in report.bags if b.error],
                "complete": all(b.complete for b in report.bags),
            }
    result["seconds"] = time.perf_counter() - t0
    result["cpu_self_s"] = _cpu_s("self") - cpu0
    result["cpu_workers_s"] = sum(tree.child_cpu.values())
    result["maxrss_mb"] = _status_kb("self", "VmHWM") / 1024
    result["tree_peak_rss_mb"] = tree.peak_kb / 1024
    result["import_s"] = import_s
    result["heavy_modules_imported"] = heavy
    return result


def _run(mode: str, bags: list[Path], out: Path, jobs: int = 1) -> dict[str, Any]:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "benchmarks.ingest",
            "--worker",
            mode,
            ",".join(map(str, bags)),
            str(out),
            str(jobs),
        ],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    shutil.rmtree(out, ignore_errors=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def _write(path: Path, seconds: float) -> tuple[float, int]:
    from tests.data.bagfactory import write_bag

    truth = write_bag(
        path,
        "spot_ros1",
        seconds,
        image_wh=(640, 480),
        compressed=True,
        textured_images=True,
        grain=16,
        image_pool=30,
        chunk_bytes=1 << 20,
    )
    return _bag_bytes(path) / 1e6, len(truth.camera_stamps_ns)


def main() -> None:
    """Write the bags, time each mode, print the table and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=20.0, help="length of the 1x bag")
    parser.add_argument("--worker", nargs=4, metavar=("MODE", "BAGS", "OUT", "JOBS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        mode, bags, out, jobs = args.worker
        print(json.dumps(_worker(mode, [Path(b) for b in bags.split(",")], Path(out), int(jobs))))
        return

    tmp = Path(tempfile.mkdtemp(prefix="panos-bench-"))
    loads: list[float] = [os.getloadavg()[0]]
    try:
        rows: dict[str, Any] = {}
        for label, factor in (("1x", 1), ("4x", 4), ("16x", 16)):
            bag = tmp / f"rs_{label}.bag"
            size_mb, frames = _write(bag, factor * args.seconds)
            plain = _run("plain", [bag], tmp / "unused")
            ing = _run("ingest", [bag], tmp / f"ds_{label}")
            row = {
                "bag_seconds": factor * args.seconds,
                "bag_mb": size_mb,
                "frames": frames,
                "plain_s": plain["seconds"],
                "plain_mb_s": size_mb / plain["seconds"],
                "plain_maxrss_mb": plain["maxrss_mb"],
                "ingest_s": ing["seconds"],
                "ingest_mb_s": size_mb / ing["seconds"],
                "ingest_frames_s": ing["sequences"] / ing["seconds"],
                "ingest_sequences": ing["sequences"],
                "ingest_complete": ing["complete"],
                "ingest_errors": ing["errors"],
                "ingest_maxrss_mb": ing["maxrss_mb"],
                "ingest_tree_peak_rss_mb": ing["tree_peak_rss_mb"],
                "ratio_vs_plain": plain["seconds"] / ing["seconds"],
                "plain_cpu_s": plain["cpu_self_s"],
                "ingest_cpu_main_s": ing["cpu_self_s"],
                "ingest_cpu_workers_s": ing["cpu_workers_s"],
                # What 2 idle cores would take: the main process cannot go faster than its own CPU
                # time, and all the work shares two cores. Comparable across loads, unlike wall time.
                "ratio_vs_plain_cpu_2cores": plain["cpu_self_s"]
                / max(ing["cpu_self_s"], (ing["cpu_self_s"] + ing["cpu_workers_s"]) / 2),
                "import_s": ing["import_s"],
                "heavy_modules_imported": ing["heavy_modules_imported"],
            }
            if label == "1x":
                old = _run("ingest_threads", [bag], tmp / "ds_threads")
                row["ingest_threads_s"] = old["seconds"]
                row["ratio_vs_plain_threads"] = plain["seconds"] / old["seconds"]
            rows[label] = row
            loads.append(os.getloadavg()[0])
            if label != "4x":
                bag.unlink()
            print(f"{label}: {json.dumps(row)}", flush=True)
        # --jobs: two 4x bags (the second one different content: another image pool seed)
        first = tmp / "rs_4x.bag"
        second = tmp / "rs_4x_b"
        from tests.data.bagfactory import write_bag

        write_bag(
            second.with_suffix(".bag"),
            "spot_ros1",
            4 * args.seconds,
            image_wh=(640, 480),
            compressed=True,
            textured_images=True,
            grain=15,
            image_pool=30,
            chunk_bytes=1 << 20,
        )
        pair = [first, second.with_suffix(".bag")]
        jobs1 = _run("ingest", pair, tmp / "ds_jobs1", jobs=1)
        threads1 = _run("ingest_threads", pair, tmp / "ds_jobs1t", jobs=1)
        jobs2 = _run("ingest", pair, tmp / "ds_jobs2", jobs=2)
        loads.append(os.getloadavg()[0])
        jobs = {
            "bags": 2,
            "bag_seconds": 4 * args.seconds,
            "jobs1_s": jobs1["seconds"],
            "jobs1_threads_s": threads1["seconds"],
            "jobs2_s": jobs2["seconds"],
            "speedup_jobs2_vs_jobs1": jobs1["seconds"] / jobs2["seconds"],
            "speedup_jobs2_vs_threads_serial": threads1["seconds"] / jobs2["seconds"],
            "sequences": [jobs1["sequences"], jobs2["sequences"]],
            "jobs2_tree_peak_rss_mb": jobs2["tree_peak_rss_mb"],
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    growth = rows["16x"]["ingest_maxrss_mb"] / rows["1x"]["ingest_maxrss_mb"]
    tree_growth = rows["16x"]["ingest_tree_peak_rss_mb"] / rows["1x"]["ingest_tree_peak_rss_mb"]
    ratio = rows["16x"]["ratio_vs_plain"]
    summary = {
        "throughput_ratio_vs_plain": {k: r["ratio_vs_plain"] for k, r in rows.items()},
        "throughput_ratio_vs_plain_threads_1x": rows["1x"]["ratio_vs_plain_threads"],
        "throughput_ratio_vs_plain_cpu_2cores": {k: r["ratio_vs_plain_cpu_2cores"] for k, r in rows.items()},
        "throughput_target": 0.2,
        "throughput_ok": min(r["ratio_vs_plain"] for r in rows.values()) >= 0.2,
        "rss_growth_16x": growth,
        "rss_growth_16x_with_workers": tree_growth,
        "rss_16x_mb": rows["16x"]["ingest_maxrss_mb"],
        "rss_16x_with_workers_mb": rows["16x"]["ingest_tree_peak_rss_mb"],
        "memory_ok": growth <= 1.1 and rows["16x"]["ingest_maxrss_mb"] <= 200,
        "jobs": jobs,
        "jobs_ok": jobs["speedup_jobs2_vs_jobs1"] >= 1.7,
        "heavy_modules_imported": sorted({m for r in rows.values() for m in r["heavy_modules_imported"]}),
        "load_average_1min": loads,
        "machine_loaded": max(loads) > 0.75 * (os.cpu_count() or 1),
        "python": sys.version.split()[0],
        "cpu_count": os.cpu_count(),
    }
    result = {"runs": rows, "summary": summary}
    head = ("bag", "s", "MB", "plain s", "ingest s", "ratio", "RSS MB", "+workers")
    print(" ".join(f"{h:>9}" for h in head))
    for label, r in rows.items():
        cells = (r["bag_seconds"], r["bag_mb"], r["plain_s"], r["ingest_s"], r["ratio_vs_plain"])
        mem = (r["ingest_maxrss_mb"], r["ingest_tree_peak_rss_mb"])
        print(
            f"{label:>9} " + " ".join(f"{v:>9.2f}" for v in cells) + " " + " ".join(f"{v:>9.0f}" for v in mem)
        )
    print(
        f"ingest / plain read: {ratio:.2f}x on 16x (target >= 0.2); peak RSS 16x / 1x: {growth:.2f}; "
        f"--jobs 2 vs 1 on two bags: {jobs['speedup_jobs2_vs_jobs1']:.2f}x; load {loads}"
    )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    from panos.config import atomic_write_json

    atomic_write_json(RESULTS, result)


if __name__ == "__main__":
    main()
