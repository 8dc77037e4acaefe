"""Ingest at the scale of real logs, side by side in one run: throughput against a plain ``rosbags``
read, peak memory against bag length, and ``--jobs`` on two bags.

Run: ``.venv/bin/python -m benchmarks.ingest [--seconds 20] [--factors 1,4,16] [--out FILE]``.
Writes ``benchmarks/results/ingest.json``, unless the machine was busy (1-min load average above
:data:`BUSY_LOAD` at any start or end of a measurement): then ``results/ingest-loaded.json``, so a
measurement on a busy machine never replaces one taken on an idle machine (``--out`` writes where
told, whatever the load).

The bags imitate a Spot with a RealSense (``spot_ros1`` preset, ROS 1 ``.bag``): 640×480 JPEG
frames of ~140 kB at 15 Hz on ``/camera/color/image_raw/compressed``, joint states at 100 Hz, feet
and odometry at 50 Hz, commands at 20 Hz. Three lengths: 1×, 4× and 16× ``--seconds``.

Each measurement runs in its own subprocess (imports are not timed; peak memory is that run's own),
and records the 1-min load average at its start and end (``load_start``, ``load_end``):

- ``plain``: ``rosbags``' ``AnyReader`` over the bag, deserialising every message: the floor any
  reader pays;
- ``ingest`` (per bag length): ``panos.data.ingest.ingest`` of the bag as ``panos ingest`` runs it
  by default, ``--jobs`` = the cores available (``cpu_count`` in the summary): the main process
  reads and aligns, the frames are decoded at reduced scale on that many worker processes; peak RSS
  of the ingest process itself (``VmHWM``) and, sampled every 0.1 s, of the ingest process plus its
  workers together (summed PSS, pages they share counted once);
- ``ingest_jobs1`` (per bag length): the same with ``--jobs 1``: one process, frames decoded inline;
- ``jobs``: two 4× bags into one dataset with ``--jobs 1`` (one after the other, one process) and
  ``--jobs 2`` (one process per bag).

CPU seconds are recorded too (the ingest process, its workers, the plain read), and from them what two
idle cores would give (``*_cpu_2cores``: the work cannot go faster than its busiest process, nor than
all its CPU shared by two cores), since on a shared machine wall times mostly measure the neighbours.

Targets (issue 12): ingest ≥ 0.2 × the plain read's speed (same bag, same run, default ``--jobs``);
peak RSS of the 16× bag ≤ 1.1 × that of the 1× bag and ≤ 200 MB; ``--jobs 2`` ≥ 1.7 × faster than
``--jobs 1`` on two bags on 2 cores.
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
#: Above this 1-min load average the machine counts as busy (the figures are then not comparable to
#: an idle machine's, and not written to :data:`RESULTS`).
BUSY_LOAD = 1.5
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
            report = ingest(bags, get_preset("spot_ros1"), out, jobs=jobs or None)
            result = {
                "sequences": report.sequences,
                "errors": [b.error for b in report.bags if b.error],
                "complete": all(b.complete for b in report.bags),
            }
    result["seconds"] = time.perf_counter() - t0
    result["cpu_self_s"] = _cpu_s("self") - cpu0
    result["cpu_workers_s"] = sum(tree.child_cpu.values())
    result["cpu_busiest_worker_s"] = max(tree.child_cpu.values(), default=0.0)
    result["maxrss_mb"] = _status_kb("self", "VmHWM") / 1024
    result["tree_peak_rss_mb"] = tree.peak_kb / 1024
    result["import_s"] = import_s
    result["heavy_modules_imported"] = heavy
    return result


def _run(mode: str, bags: list[Path], out: Path, jobs: int = 0) -> dict[str, Any]:
    """One measurement in a subprocess (``jobs`` 0: ingest's default); the load around it included."""
    load_start = os.getloadavg()[0]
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
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    result["load_start"], result["load_end"] = load_start, os.getloadavg()[0]
    return result


def _write(path: Path, seconds: float, grain: int = 16) -> tuple[float, int]:
    """A RealSense-like bag; another ``grain`` gives other content (not skipped as a duplicate)."""
    from tests.data.bagfactory import write_bag

    truth = write_bag(
        path,
        "spot_ros1",
        seconds,
        image_wh=(640, 480),
        compressed=True,
        textured_images=True,
        grain=grain,
        image_pool=30,
        chunk_bytes=1 << 20,
    )
    return _bag_bytes(path) / 1e6, len(truth.camera_stamps_ns)


def _cpu_2cores(run: dict[str, Any]) -> float:
    """Seconds two idle cores would take: neither less than the busiest process's CPU nor than all
    the CPU shared by two."""
    total = run["cpu_self_s"] + run["cpu_workers_s"]
    return max(run["cpu_self_s"], run["cpu_busiest_worker_s"], total / 2)


def _ingest_row(plain: dict[str, Any], ing: dict[str, Any], size_mb: float) -> dict[str, Any]:
    return {
        "seconds": ing["seconds"],
        "mb_s": size_mb / ing["seconds"],
        "frames_s": ing["sequences"] / ing["seconds"],
        "sequences": ing["sequences"],
        "complete": ing["complete"],
        "errors": ing["errors"],
        "maxrss_mb": ing["maxrss_mb"],
        "tree_peak_rss_mb": ing["tree_peak_rss_mb"],
        "ratio_vs_plain": plain["seconds"] / ing["seconds"],
        "cpu_main_s": ing["cpu_self_s"],
        "cpu_workers_s": ing["cpu_workers_s"],
        "ratio_vs_plain_cpu_2cores": plain["cpu_self_s"] / _cpu_2cores(ing),
        "import_s": ing["import_s"],
        "heavy_modules_imported": ing["heavy_modules_imported"],
        "load_start": ing["load_start"],
        "load_end": ing["load_end"],
    }


def main() -> None:
    """Write the bags, time each mode, print the table and write the JSON."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=20.0, help="length of the 1x bag")
    parser.add_argument("--out", type=Path, default=None, help="where to write the JSON (any load)")
    parser.add_argument(
        "--factors",
        default="1,4,16",
        help="bag lengths, in multiples of --seconds (1 and the largest compared)",
    )
    parser.add_argument("--pair-factor", type=int, default=4, help="length of the two --jobs bags")
    parser.add_argument("--worker", nargs=4, metavar=("MODE", "BAGS", "OUT", "JOBS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        mode, bags, out, jobs = args.worker
        print(json.dumps(_worker(mode, [Path(b) for b in bags.split(",")], Path(out), int(jobs))))
        return

    from panos.data.ingest import available_cores

    cores = available_cores()
    tmp = Path(tempfile.mkdtemp(prefix="panos-bench-"))
    try:
        rows: dict[str, Any] = {}
        factors = [int(f) for f in args.factors.split(",")]
        for factor in factors:
            label = f"{factor}x"
            bag = tmp / f"rs_{label}.bag"
            size_mb, frames = _write(bag, factor * args.seconds)
            plain = _run("plain", [bag], tmp / "unused")
            default = _run("ingest", [bag], tmp / f"ds_{label}")
            jobs1 = _run("ingest", [bag], tmp / f"ds_{label}_1", jobs=1)
            row = {
                "bag_seconds": factor * args.seconds,
                "bag_mb": size_mb,
                "frames": frames,
                "plain_s": plain["seconds"],
                "plain_mb_s": size_mb / plain["seconds"],
                "plain_maxrss_mb": plain["maxrss_mb"],
                "plain_cpu_s": plain["cpu_self_s"],
                "plain_load": [plain["load_start"], plain["load_end"]],
                # as panos ingest runs by default: --jobs = the available cores
                "ingest_default_jobs": {"jobs": cores, **_ingest_row(plain, default, size_mb)},
                "ingest_jobs1": {"jobs": 1, **_ingest_row(plain, jobs1, size_mb)},
            }
            rows[label] = row
            if factor != args.pair_factor:
                bag.unlink()
            print(f"{label}: {json.dumps(row)}", flush=True)
        pair = [tmp / f"rs_{args.pair_factor}x.bag", tmp / f"rs_{args.pair_factor}x_b.bag"]
        if not pair[0].exists():
            _write(pair[0], args.pair_factor * args.seconds)
        _write(pair[1], args.pair_factor * args.seconds, grain=15)
        jobs1 = _run("ingest", pair, tmp / "ds_jobs1", jobs=1)
        jobs2 = _run("ingest", pair, tmp / "ds_jobs2", jobs=2)
        jobs = {
            "bags": 2,
            "bag_seconds": args.pair_factor * args.seconds,
            "jobs1_s": jobs1["seconds"],
            "jobs2_s": jobs2["seconds"],
            "speedup_jobs2_vs_jobs1": jobs1["seconds"] / jobs2["seconds"],
            "speedup_jobs2_vs_jobs1_cpu_2cores": _cpu_2cores(jobs1) / _cpu_2cores(jobs2),
            "jobs1_cpu_s": jobs1["cpu_self_s"] + jobs1["cpu_workers_s"],
            "jobs2_cpu_s": jobs2["cpu_self_s"] + jobs2["cpu_workers_s"],
            "sequences": [jobs1["sequences"], jobs2["sequences"]],
            "jobs2_tree_peak_rss_mb": jobs2["tree_peak_rss_mb"],
            "jobs1_load": [jobs1["load_start"], jobs1["load_end"]],
            "jobs2_load": [jobs2["load_start"], jobs2["load_end"]],
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    shortest, longest = f"{min(factors)}x", f"{max(factors)}x"
    ingest_1x, ingest_16x = rows[shortest]["ingest_default_jobs"], rows[longest]["ingest_default_jobs"]
    growth = ingest_16x["maxrss_mb"] / ingest_1x["maxrss_mb"]
    tree_growth = ingest_16x["tree_peak_rss_mb"] / ingest_1x["tree_peak_rss_mb"]
    loads = [
        load
        for r in rows.values()
        for load in (
            *r["plain_load"],
            *(r[k][e] for k in ("ingest_default_jobs", "ingest_jobs1") for e in ("load_start", "load_end")),
        )
    ] + [*jobs["jobs1_load"], *jobs["jobs2_load"]]
    ratios = {k: r["ingest_default_jobs"]["ratio_vs_plain"] for k, r in rows.items()}
    summary = {
        "jobs_default": cores,
        "throughput_ratio_vs_plain": ratios,
        "throughput_ratio_vs_plain_jobs1": {k: r["ingest_jobs1"]["ratio_vs_plain"] for k, r in rows.items()},
        "throughput_ratio_vs_plain_cpu_2cores": {
            k: r["ingest_default_jobs"]["ratio_vs_plain_cpu_2cores"] for k, r in rows.items()
        },
        "throughput_target": 0.2,
        "throughput_ok": min(ratios.values()) >= 0.2,
        "rss_growth_16x": growth,  # longest over shortest bag (the keys name the default lengths)
        "rss_growth_16x_with_workers": tree_growth,
        "rss_growth_bags": [shortest, longest],
        "rss_mb": {k: r["ingest_default_jobs"]["maxrss_mb"] for k, r in rows.items()},
        "rss_with_workers_mb": {k: r["ingest_default_jobs"]["tree_peak_rss_mb"] for k, r in rows.items()},
        "rss_jobs1_mb": {k: r["ingest_jobs1"]["maxrss_mb"] for k, r in rows.items()},
        "memory_ok": growth <= 1.1 and ingest_16x["maxrss_mb"] <= 200,
        "jobs": jobs,
        "jobs_ok": jobs["speedup_jobs2_vs_jobs1"] >= 1.7,
        "heavy_modules_imported": sorted(
            {
                m
                for r in rows.values()
                for k in ("ingest_default_jobs", "ingest_jobs1")
                for m in r[k]["heavy_modules_imported"]
            }
        ),
        "load_average_1min": loads,
        "max_load": max(loads),
        "machine_loaded": max(loads) > BUSY_LOAD,
        "python": sys.version.split()[0],
        "cpu_count": os.cpu_count(),
        "cores_available": cores,
    }
    result = {"runs": rows, "summary": summary}
    head = ("bag", "s", "MB", "plain s", "ingest s", "ratio", "jobs1 s", "ratio", "RSS MB", "+workers")
    print(" ".join(f"{h:>9}" for h in head))
    for label, r in rows.items():
        d, one = r["ingest_default_jobs"], r["ingest_jobs1"]
        cells = (
            r["bag_seconds"],
            r["bag_mb"],
            r["plain_s"],
            d["seconds"],
            d["ratio_vs_plain"],
            one["seconds"],
            one["ratio_vs_plain"],
        )
        mem = (d["maxrss_mb"], d["tree_peak_rss_mb"])
        print(
            f"{label:>9} " + " ".join(f"{v:>9.2f}" for v in cells) + " " + " ".join(f"{v:>9.0f}" for v in mem)
        )
    print(
        f"ingest (--jobs {cores}) / plain read: {ratios} (target >= 0.2); peak RSS {longest} / {shortest}: "
        f"{growth:.2f}; "
        f"--jobs 2 vs 1 on two bags: {jobs['speedup_jobs2_vs_jobs1']:.2f}x "
        f"(from CPU time, on 2 idle cores: {jobs['speedup_jobs2_vs_jobs1_cpu_2cores']:.2f}x); "
        f"load {min(loads):.1f}-{max(loads):.1f}"
    )
    target = args.out or RESULTS
    if args.out is None and summary["machine_loaded"]:
        target = RESULTS.with_name("ingest-loaded.json")
        print(f"busy machine (load up to {max(loads):.1f} > {BUSY_LOAD}): not replacing {RESULTS.name}")
    target.parent.mkdir(parents=True, exist_ok=True)
    from panos.config import atomic_write_json

    atomic_write_json(target, result)
    print(f"wrote {target}")


if __name__ == "__main__":
    main()
