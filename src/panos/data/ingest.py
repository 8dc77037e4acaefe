"""``panos ingest``: robot bags → a PANOS dataset (one sequence per camera frame).

Every message of the needed topics goes, in log order, through the same
:class:`~panos.data.online.OnlineSensors` the runtime uses; each camera frame is aligned once the
bag's log time has passed its stamp by the preset's ``max_latency_s`` (so samples stamped before the
frame but logged a little after it are seen, as they would be online). A frame whose required
streams have no sample at or before its stamp within tolerance is dropped and counted by reason.
Consecutive kept frames further apart than ``gap_s``, a clock jump, or a reset after a fall start a
new ``segment``; nothing is interpolated across one.

Rows are written in shards of ``shard_rows`` (memory stays flat however long the bag), each shard and
the schema atomically (:class:`~panos.data.store.DatasetWriter`); a bag is marked complete only after
its last shard, so a killed ingest never leaves a dataset that looks whole.

``jobs`` is the number of cores ingest may use (:func:`ingest`; by default all this process may run
on). Decoding, resizing and re-encoding the camera frames is most of the work; several bags are read
in parallel, one process each, and a single bag's frames are decoded on worker processes while the
main process reads and aligns. Which of these runs never changes the rows or their order.
"""

from __future__ import annotations

import bisect
import functools
import math
import multiprocessing
import multiprocessing.context
import os
import threading
from collections import Counter, deque
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import popen_forkserver, spawn
from pathlib import Path
from typing import Any

import numpy as np

from panos.data.bagfiles import BagError
from panos.data.bagio import BagSource
from panos.data.extractors import parse_json_string, sample_stamp_ns
from panos.data.images import ImageDecodeError, frame_payload, frame_to_jpeg, payloads_to_jpeg
from panos.data.online import FrameRow, OnlineSensors
from panos.data.presets import Preset
from panos.data.store import (
    COLUMNS,
    BagRecord,
    DatasetError,
    DatasetSchema,
    DatasetWriter,
    ShardRecord,
    write_shard_file,
)

_NS = 1_000_000_000
#: Rows per Parquet shard: ~128 × (JPEG ~10–20 kB + proprio) keeps a shard a few MB, and what is
#: held in memory while one is written small (and the same for a short bag as for a long one).
DEFAULT_SHARD_ROWS = 128


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity mask, which a container or ``taskset``
    narrows), at least 1: the default of ``--jobs``."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(1, cores)


class IngestError(ValueError):
    """A bag that cannot be ingested (missing topic, wrong type); the message says which and why."""


def core_layout(jobs: int, bags: int) -> tuple[int, int]:
    """How ``jobs`` cores are spread over ``bags`` bags: ``(bags read at once, cores per bag)``.

    Bags go in parallel, one process each, up to ``jobs`` at once; cores left over when there are
    fewer bags than cores go to the bags' frame decoding (a lone bag gets them all).
    """
    if jobs < 1:
        raise IngestError(f"--jobs {jobs}: must be at least 1")
    procs = max(1, min(jobs, bags))
    return procs, jobs // procs


@dataclass
class BagResult:
    """What happened to one bag."""

    path: str
    name: str
    sequences: int = 0
    segments: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    error: str | None = None
    skipped: str | None = None
    """Why the bag was not ingested although nothing is wrong with it (already in the dataset)."""
    complete: bool = False
    """Every message of the bag was read (False for a damaged bag read in part)."""
    frames_expected: int | None = None
    frames_read: int = 0
    frames_lost: int | None = None
    replaced: str | None = None
    """Name of the incomplete record this ingest replaced."""
    fingerprint: str | None = None


@dataclass
class IngestReport:
    """What happened to every bag of one ``ingest`` call."""

    dataset: str
    bags: list[BagResult] = field(default_factory=list)

    @property
    def sequences(self) -> int:
        """Sequences written in this call."""
        return sum(b.sequences for b in self.bags)

    @property
    def anything_read(self) -> bool:
        """True when at least one bag could be read or was already in (the command then exits 0)."""
        return any(b.error is None for b in self.bags)


def check_payload(payload_kg: float | None, where: str = "--payload-kg") -> float | None:
    """``payload_kg`` when it is a finite number >= 0 (or None: unknown).

    Raises:
        IngestError: NaN, infinite or negative.
    """
    if payload_kg is None:
        return None
    value = float(payload_kg)
    if not math.isfinite(value) or value < 0:
        raise IngestError(
            f"{where} {payload_kg!r}: a payload must be a finite number of kg >= 0; leave it out when unknown"
        )
    return value


def resolve_streams(preset: Preset, source: BagSource) -> tuple[Preset, list[str]]:
    """Match the preset's topics to the bag's.

    A camera topic ``X`` also matches ``X/compressed`` when only that is in the bag. A missing
    required topic is an :class:`IngestError` that lists the bag's topics; a missing optional one is
    left out (its columns become NaN) with a warning.

    Returns:
        the preset restricted to what the bag has, and the warnings.
    """
    topics = source.topics
    streams = dict(preset.streams)
    notes: list[str] = []
    cam = streams["camera"]
    if cam.topic not in topics and f"{cam.topic}/compressed" in topics:
        streams["camera"] = cam.model_copy(
            update={"topic": f"{cam.topic}/compressed", "msgtype": "sensor_msgs/msg/CompressedImage"}
        )
    listing = ", ".join(f"{t} ({s.msgtype})" for t, s in sorted(topics.items())) or "none"
    for name, spec in list(streams.items()):
        if spec.topic not in topics:
            if spec.required:
                raise IngestError(
                    f"{source.path}: topic {spec.topic} (stream {name!r} of preset {preset.name!r}) is "
                    f"not in the bag; the bag has: {listing}. "
                    "Use --camera-topic or --topics FILE.yaml to map it."
                )
            notes.append(f"optional stream {name!r} ({spec.topic}) not in the bag")
            del streams[name]
            continue
        have = topics[spec.topic].msgtype
        if name == "camera":
            if have not in {"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"}:
                raise IngestError(f"{source.path}: camera topic {spec.topic} carries {have}, not an image")
        elif have != spec.msgtype and not (spec.kind == "twist" and have == "geometry_msgs/msg/TwistStamped"):
            raise IngestError(
                f"{source.path}: topic {spec.topic} (stream {name!r}) carries {have}, preset {preset.name!r} "
                f"expects {spec.msgtype}"
            )
    return preset.model_copy(update={"streams": streams}), notes


@dataclass
class _Events:
    """Falls, resets and metadata read before the main pass (they label frames before them)."""

    recorded: bool = False
    falls_ns: list[int] = field(default_factory=list)
    resets_ns: list[int] = field(default_factory=list)
    metadata: dict[str, Any] = field(default_factory=dict)

    def time_to_fall(self, t_ns: int) -> float:
        if not self.recorded:
            return math.nan
        i = bisect.bisect_left(self.falls_ns, t_ns)
        return (self.falls_ns[i] - t_ns) / _NS if i < len(self.falls_ns) else math.inf

    def fallen(self, t_ns: int) -> bool:
        """True between a fall and the next reset: the robot is down, not walking."""
        i = bisect.bisect_right(self.falls_ns, t_ns) - 1
        if i < 0:
            return False
        j = bisect.bisect_right(self.resets_ns, self.falls_ns[i])
        return j >= len(self.resets_ns) or self.resets_ns[j] > t_ns

    def resets_between(self, t0_ns: int, t1_ns: int) -> bool:
        return bisect.bisect_right(self.resets_ns, t1_ns) > bisect.bisect_right(self.resets_ns, t0_ns)


def _read_events(source: BagSource, preset: Preset) -> _Events:
    out = _Events()
    topics = {s.topic: n for n, s in preset.streams.items() if s.kind in ("events", "metadata")}
    if not topics:
        return out
    out.recorded = any(preset.streams[n].kind == "events" for n in topics.values())
    for topic, t, msg in source.messages(list(topics)):
        data = parse_json_string(msg)
        if data is None:
            continue
        if preset.streams[topics[topic]].kind == "metadata":
            out.metadata.update(data)
        elif data.get("event") == "fall":
            out.falls_ns.append(t)
        elif data.get("event") in ("reset", "start"):
            out.resets_ns.append(t)
    out.falls_ns.sort()
    out.resets_ns.sort()
    return out


@dataclass
class _Cursor:
    """Where the bag's kept frames are: segment number, last kept stamp, events already seen."""

    segment: int = 0
    last: int | None = None
    events_seen: int = 0
    gaps: int = 0


class _Shard:
    """Rows of the shard being filled."""

    def __init__(self) -> None:
        self.cols: dict[str, list[Any]] = {k: [] for k in COLUMNS if k != "bag"}

    def __len__(self) -> int:
        return len(self.cols["stamp_ns"])

    def add(
        self, segment: int, stamp: int, jpeg: Future[bytes], row: FrameRow, payload: float, ttf: float
    ) -> None:
        c = self.cols
        c["segment"].append(segment)
        c["stamp_ns"].append(stamp)
        c["image"].append(jpeg)
        c["proprio"].append(row.proprio)
        c["v_applied"].append(row.v_applied)
        c["v_command"].append(row.v_command)
        c["slip"].append(row.slip)
        c["effort_std"].append(row.effort_std)
        c["payload_kg"].append(payload)
        c["time_to_fall_s"].append(ttf)

    def columns(self, width: int, dropped: Counter[str]) -> dict[str, Any]:
        """The shard's columns, once every frame's JPEG is ready; undecodable frames are dropped."""
        images: list[bytes | None] = []
        for future in self.cols["image"]:
            try:
                images.append(future.result())
            except ImageDecodeError:
                images.append(None)
                dropped["bad_image"] += 1
        keep = [i for i, img in enumerate(images) if img is not None]
        out: dict[str, Any] = {
            k: np.asarray(v)[keep] for k, v in self.cols.items() if k not in ("image", "proprio")
        }
        out["image"] = [images[i] for i in keep]
        out["proprio"] = (
            np.stack([self.cols["proprio"][i] for i in keep]) if keep else np.zeros((0, width), np.float32)
        )
        return out


def schema_template(preset: Preset) -> DatasetSchema:
    """The dataset schema ingest writes for ``preset`` (feature names from the online view)."""
    sensors = OnlineSensors(preset)
    return DatasetSchema(
        proprio_features=sensors.feature_names,
        proprio_units=sensors.feature_units,
        image_size=preset.image_size,
        preset=preset.name,
        robot=preset.robot,
    )


#: Decode workers of one bag at most: its reading and aligning (~0.6 ms a frame) keeps about four
#: busy (~2.5 ms a frame each); more would only hold memory (~50 MB each).
MAX_DECODE_WORKERS = 4

#: Frames per task of a decode worker process. Each task costs the main process ~0.2 ms (pickling,
#: and the pool's feeder and result threads taking the GIL from the reading thread), ~1 ms a frame
#: under load when sent one by one: a quarter of that when sent four at a time.
BATCH_FRAMES = 4


def _distribute(frames: list[Future[bytes]], batch: Future[list[bytes | str]]) -> None:
    """Hand a decoded batch's results to its frames' futures (a pool thread calls this)."""
    if batch.cancelled():  # the pool was shut down on an error: nobody waits for these frames
        for frame in frames:
            frame.cancel()
        return
    error = batch.exception()
    if error is not None:
        for frame in frames:
            frame.set_exception(error)
        return
    for frame, got in zip(frames, batch.result(), strict=True):
        if isinstance(got, bytes):
            frame.set_result(got)
        else:
            frame.set_exception(ImageDecodeError(got))


class _Decoder:
    """Turns camera messages into stored JPEG bytes, inline, on threads or on worker processes.

    At most ``max_in_flight`` frames are decoding at once (submitting more waits for the oldest), so
    memory does not depend on how far reading runs ahead of decoding, whatever the bag's length.
    Worker processes get :data:`BATCH_FRAMES` frames a task; :meth:`flush` sends a partial batch
    (before waiting for the frames of a shard).

    Worker processes take ~0.5 s to start (the forkserver imports numpy and Pillow), as long as a
    20 s bag's whole decoding on two cores. They are started on a thread, and until every one of them
    is up the frames are decoded inline, so the start costs no time: this process decodes while the
    other core starts the workers.
    """

    def __init__(self, size: int, mode: str, workers: int = 1, max_in_flight: int = 32) -> None:
        self.size = size
        self.mode = mode
        self.max_in_flight = max_in_flight
        self.workers = workers
        self._flight: deque[tuple[Future[Any], int]] = deque()
        self._in_flight = 0
        self._batch: list[tuple[tuple[str, dict[str, Any]], Future[bytes]]] = []
        self._pool: Executor | None = None
        self._ready = threading.Event()
        self._starter: threading.Thread | None = None
        if mode == "threads":
            self._pool = ThreadPoolExecutor(max_workers=workers)
        elif mode == "processes":
            self._starter = threading.Thread(target=self._start_processes, name="panos-decode-start")
            self._starter.start()

    def _start_processes(self) -> None:
        try:
            pool = _process_pool(self.workers)
            # One trivial task per worker: it returns once that worker is forked and listening.
            for started in [pool.submit(abs, 0) for _ in range(self.workers)]:
                started.result()
            self._pool = pool
        except (RuntimeError, OSError):  # no processes here (e.g. an unguarded script): threads
            self._pool = None
        finally:
            self._ready.set()

    @staticmethod
    def _inline(msg: Any, size: int) -> Future[bytes]:
        done: Future[bytes] = Future()
        try:
            done.set_result(frame_to_jpeg(msg, size))
        except ImageDecodeError as exc:
            done.set_exception(exc)
        return done

    def _make_room(self, frames: int) -> None:
        while self._flight and self._in_flight + frames > self.max_in_flight:
            oldest, count = self._flight.popleft()
            wait([oldest])
            self._in_flight -= count

    def submit(self, msg: Any) -> Future[bytes]:
        """Start decoding one frame; the future raises :class:`ImageDecodeError` for a bad one."""
        if self.mode == "processes":
            if not self._ready.is_set():
                return self._inline(msg, self.size)
            if self._pool is None:
                self.mode, self._pool = "threads", ThreadPoolExecutor(max_workers=self.workers)
            else:
                frame: Future[bytes] = Future()
                self._batch.append((frame_payload(msg), frame))
                if len(self._batch) >= BATCH_FRAMES:
                    self.flush()
                return frame
        if self._pool is None:
            return self._inline(msg, self.size)
        self._make_room(1)
        future = self._pool.submit(frame_to_jpeg, msg, self.size)
        self._flight.append((future, 1))
        self._in_flight += 1
        return future

    def flush(self) -> None:
        """Send the frames still waiting for a full batch."""
        if not self._batch or self._pool is None:
            return
        batch, self._batch = self._batch, []
        self._make_room(len(batch))
        task = self._pool.submit(payloads_to_jpeg, [payload for payload, _ in batch], self.size)
        task.add_done_callback(functools.partial(_distribute, [frame for _, frame in batch]))
        self._flight.append((task, len(batch)))
        self._in_flight += len(batch)

    def close(self) -> None:
        """Stop the threads (a process pool is shared by the call and closed by it)."""
        if self._starter is not None:
            self._starter.join()  # before the call closes the pools, never after
        if self.mode == "threads" and self._pool is not None:
            self._pool.shutdown(wait=True)


_POOLS: dict[int, ProcessPoolExecutor] = {}


class _NoMainPopen(popen_forkserver.Popen):
    """Starts a forkserver child without importing the parent's ``__main__`` in it.

    A child normally re-imports the main module (``panos.cli``, which may import torch for other
    commands, or the user's script): seconds and hundreds of MB per worker that decoding frames
    never needs. The workers only run functions of importable ``panos.data`` modules.
    """

    def _launch(self, process_obj: Any) -> None:
        original = spawn.get_preparation_data

        def without_main(name: str) -> dict[str, Any]:
            data: dict[str, Any] = original(name)
            data.pop("init_main_from_name", None)
            data.pop("init_main_from_path", None)
            return data

        spawn.get_preparation_data = without_main  # type: ignore[assignment]
        try:
            super()._launch(process_obj)  # type: ignore[misc]
        finally:
            spawn.get_preparation_data = original  # type: ignore[assignment]


class _NoMainProcess(multiprocessing.context.ForkServerProcess):
    @staticmethod
    def _Popen(process_obj: Any) -> Any:
        return _NoMainPopen(process_obj)


class _NoMainContext(multiprocessing.context.ForkServerContext):
    """Forkserver context whose children skip the parent's ``__main__`` (see :class:`_NoMainPopen`)."""

    Process = _NoMainProcess  # type: ignore[assignment]


def _mp_context(preload: Sequence[str] = ("panos.data.images",)) -> multiprocessing.context.BaseContext:
    """The context of ingest's processes; ``preload``: modules the forkserver imports once for all
    of its children (when this call starts it)."""
    ctx = _NoMainContext()
    ctx.set_forkserver_preload(list(preload))
    return ctx


def _process_pool(workers: int) -> ProcessPoolExecutor:
    """Decode processes, started once per :func:`ingest` call (forkserver: light, and safe with the
    threads pyarrow and Pillow may have started in this process)."""
    pool = _POOLS.get(workers)
    if pool is None:
        pool = _POOLS[workers] = ProcessPoolExecutor(max_workers=workers, mp_context=_mp_context())
    return pool


def _close_pools() -> None:
    for pool in _POOLS.values():
        pool.shutdown(wait=True, cancel_futures=True)
    _POOLS.clear()


#: Bags with at least this many camera frames are decoded on worker processes (below it, starting
#: them costs more than it saves).
PROCESS_DECODE_FRAMES = 300


@dataclass
class _Plan:
    """A bag to ingest: where it goes in the dataset, decided before any reading."""

    path: Path
    result: BagResult
    name: str
    replaces: str | None = None


@dataclass
class _BagOutcome:
    """What reading one bag produced (returned by a ``--jobs`` worker to the parent)."""

    result: BagResult
    record: BagRecord | None = None
    shards: list[ShardRecord] = field(default_factory=list)
    final: dict[str, Any] = field(default_factory=dict)


class _Sink:
    """Where a bag's record and shards go: straight into the dataset, or (``--jobs``) into shard
    files the parent lists in the schema afterwards."""

    def __init__(self, root: Path, arrow: Any, writer: DatasetWriter | None) -> None:
        self.root = root
        self.arrow = arrow
        self.writer = writer
        self.outcome: _BagOutcome | None = None

    def begin(self, record: BagRecord, outcome: _BagOutcome) -> None:
        self.outcome = outcome
        outcome.record = record
        if self.writer is not None:
            self.writer.begin_bag(record)

    def write_shard(self, bag: str, rows: dict[str, Any]) -> int:
        assert self.outcome is not None and self.outcome.record is not None
        if self.writer is not None:
            return self.writer.write_shard(bag, rows)
        shard = write_shard_file(
            self.root, self.arrow, bag, len(self.outcome.shards), rows, self.outcome.record.payload_kg
        )
        if shard is None:
            return 0
        self.outcome.shards.append(shard)
        return shard.rows

    def finish(self, bag: str, **fields: Any) -> None:
        assert self.outcome is not None
        self.outcome.final = fields
        if self.writer is not None:
            self.writer.finish_bag(bag, **fields)


def ingest(
    bags: Sequence[str | Path],
    preset: Preset,
    out: str | Path,
    payload_kg: float | None = None,
    shard_rows: int = DEFAULT_SHARD_ROWS,
    log: Callable[[str], None] | None = None,
    jobs: int | None = None,
    decode: str = "auto",
) -> IngestReport:
    """Ingest ``bags`` into the dataset at ``out`` (created, or appended to).

    ``jobs`` is the number of CPU cores (processes) ingest may use in all. With several bags and
    ``jobs`` >= 2, up to ``jobs`` bags are read at once, one process each; a bag process left more
    than one core (``jobs`` > bags) decodes its frames on that many worker processes. With one bag,
    its frames are decoded on ``jobs`` worker processes (at most :data:`MAX_DECODE_WORKERS`) while
    this process reads and aligns (reading takes a fraction of a core). ``jobs=1`` does everything
    in this process, frames decoded inline. The rows are the same and in the order of ``bags``
    whatever ``jobs`` is.

    Args:
        bags: ROS 1 ``.bag`` files and/or ROS 2 bag directories (or ``.mcap``/``.db3`` files).
        preset: the robot preset, with any topic overrides applied.
        out: dataset directory.
        payload_kg: payload tag for every bag; else the bag's metadata (sim) or unknown (NaN).
        shard_rows: rows per Parquet shard.
        log: receives one line per notable event (warnings, bag summaries).
        jobs: CPU cores to use (above); None (default): the cores this process may run on
            (:func:`available_cores`).
        decode: where a bag's frames are decoded: ``auto`` (inline with one core; with more, worker
            processes for bags of at least :data:`PROCESS_DECODE_FRAMES` frames, else threads),
            or ``processes``, ``threads``, ``inline`` (benchmarks and tests compare them; a pool has
            as many workers as the bag has cores, at least one).

    Raises:
        DatasetError: the dataset exists with another preset or other feature names.
        IngestError: a payload that is not a finite number >= 0, or ``jobs`` < 1.
    """
    say = log or (lambda _msg: None)
    payload_kg = check_payload(payload_kg)
    if jobs is None:
        jobs = available_cores()
    if jobs < 1:
        raise IngestError(f"--jobs {jobs}: must be at least 1")
    if decode not in ("auto", "processes", "threads", "inline"):
        raise IngestError(f"decode {decode!r}: one of auto, processes, threads, inline")
    writer = DatasetWriter(out, schema_template(preset))
    report = IngestReport(dataset=str(out))
    plans: list[_Plan] = []
    for bag in bags:
        path = Path(bag)
        result = BagResult(path=str(bag), name=path.stem if path.is_file() else path.name)
        report.bags.append(result)
        try:
            plan = _plan(path, writer, result, plans)
        except (BagError, IngestError, DatasetError) as exc:
            result.error = str(exc)
            plan = None
        if plan is not None:
            plans.append(plan)

    def told(result: BagResult) -> None:
        for warning in result.warnings:
            say(f"warning: {warning}")
        if result.skipped:
            say(f"skipped: {result.skipped}")
        if result.error:
            say(f"error: {result.error}")

    try:
        if jobs == 1 or len(plans) <= 1:
            for plan in plans:
                sink = _Sink(writer.root, writer.arrow, writer)
                _run_plan(plan, preset, sink, payload_kg, shard_rows, decode, jobs)
            for result in report.bags:
                told(result)
        else:
            procs, cores = core_layout(jobs, len(plans))
            # Bag processes run this module: imported once in the forkserver, not once per bag.
            context = _mp_context(("panos.data.images", "panos.data.ingest"))
            with ProcessPoolExecutor(max_workers=procs, mp_context=context) as pool:
                futures = [
                    pool.submit(
                        _bag_worker,
                        plan,
                        preset,
                        writer.root,
                        writer.arrow,
                        payload_kg,
                        shard_rows,
                        decode,
                        cores,
                    )
                    for plan in plans
                ]
                done = {id(p.result): f for p, f in zip(plans, futures, strict=True)}
                for result in report.bags:  # in the order given: the dataset's row order is stable
                    future = done.get(id(result))
                    if future is not None:
                        _register(writer, result, future)
                    told(result)
    finally:
        _close_pools()
        if writer.remove_if_empty():
            say(f"note: nothing was written, so no dataset was left at {out}")
    return report


def _register(writer: DatasetWriter, result: BagResult, future: Future[_BagOutcome]) -> None:
    """List a ``--jobs`` worker's bag in the dataset (record, shards, final provenance)."""
    try:
        outcome = future.result()
    except Exception as exc:  # a worker that died: the bag is reported, the others go on
        result.error = f"{result.path}: unreadable ({type(exc).__name__}: {exc})"
        return
    vars(result).update(vars(outcome.result))
    if outcome.record is None:
        return
    writer.begin_bag(outcome.record)
    if outcome.shards:
        writer.add_shards(outcome.record.name, outcome.shards)
    if outcome.final:
        writer.finish_bag(outcome.record.name, **outcome.final)


def _bag_worker(
    plan: _Plan,
    preset: Preset,
    root: Path,
    arrow: Any,
    payload_kg: float | None,
    shard_rows: int,
    decode: str,
    cores: int,
) -> _BagOutcome:
    """One bag of a parallel ingest, in a worker process: shards written, nothing listed."""
    sink = _Sink(root, arrow, None)
    try:
        return _run_plan(plan, preset, sink, payload_kg, shard_rows, decode, cores)
    finally:
        _close_pools()  # this bag's own decode workers, if it had cores for them


def _run_plan(
    plan: _Plan,
    preset: Preset,
    sink: _Sink,
    payload_kg: float | None,
    shard_rows: int,
    decode: str,
    cores: int,
) -> _BagOutcome:
    result = plan.result
    outcome = _BagOutcome(result=result)
    try:
        _ingest_one(plan, preset, sink, payload_kg, shard_rows, outcome, decode, cores)
    except (BagError, IngestError, DatasetError) as exc:
        result.error = str(exc)
    except Exception as exc:  # unforeseen damage in one bag must not stop the others
        result.error = f"{plan.path}: unreadable ({type(exc).__name__}: {exc})"
    return outcome


def _plan(path: Path, writer: DatasetWriter, result: BagResult, planned: Sequence[_Plan]) -> _Plan | None:
    """Where the bag goes: its record name, the incomplete record it replaces; None when skipped.

    Bags are identified by content (:func:`~panos.data.bagfiles.bag_fingerprint`), also among the bags
    of this call. A record this bag replaces is dropped (with its shards) before reading starts.
    """
    from panos.data.bagfiles import bag_files, bag_fingerprint

    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if path.is_dir() and not (path / "metadata.yaml").is_file() and not bag_files(path):
        raise BagError(
            f"{path}: not a bag: the directory has no metadata.yaml and no .mcap/.db3 file "
            "(expected a ROS 2 bag directory, a .mcap/.db3 file or a ROS 1 .bag file)"
        )
    try:
        fingerprint = bag_fingerprint(path)
    except OSError as exc:
        raise BagError(f"{path}: cannot read: {exc.strerror or exc}") from None
    result.fingerprint = fingerprint
    name = result.name
    for other in planned:
        if other.result.fingerprint == fingerprint:
            result.skipped = f"{path}: identical to {other.path} (same content) given in this call; skipped"
            return None
    existing = writer.find_bag(fingerprint, name)
    if existing is not None and existing.complete:
        same = "the same bag" if existing.name == name else f"identical to bag {existing.name!r}"
        result.skipped = (
            f"{path}: {same} (same content, read from {existing.path}) is already in {writer.root}; skipped"
        )
        return None
    taken = {p.name for p in planned}
    if existing is not None:
        writer.drop_bag(existing.name)
        result.replaced = existing.name
        result.warnings.append(
            f"{path}: replaces the incomplete record {existing.name!r} of an earlier ingest"
        )
        name = existing.name
    else:
        name = writer.unique_name(name)
    base, k = name, 2
    while name in taken:
        name = f"{base}-{k}"
        k += 1
    result.name = name
    return _Plan(path=path, result=result, name=name, replaces=existing.name if existing else None)


def _ingest_one(
    plan: _Plan,
    preset: Preset,
    sink: _Sink,
    payload_arg: float | None,
    shard_rows: int,
    outcome: _BagOutcome,
    decode: str,
    cores: int,
) -> None:
    path, result, name = plan.path, plan.result, plan.name
    with BagSource(path, preset.spot_flavour) as source:
        resolved, notes = resolve_streams(preset, source)
        result.warnings += [f"{source.name}: {n}" for n in notes]
        events = _read_events(source, resolved)
        payload = payload_arg
        meta_payload = events.metadata.get("payload_kg")
        if payload is None and isinstance(meta_payload, (int, float)):
            if math.isfinite(meta_payload) and meta_payload >= 0:
                payload = float(meta_payload)
            else:
                result.warnings.append(
                    f"{source.name}: metadata payload_kg {meta_payload!r} ignored (not >= 0)"
                )
        camera_topic = resolved.streams["camera"].topic
        summary = source.topics.get(camera_topic)
        # The index (or summary) says how many frames there are; a scan only counts what it read.
        result.frames_expected = summary.count if summary is not None and source.indexed else None
        record = BagRecord(
            name=name,
            path=str(path),
            preset=preset.name,
            robot=preset.robot,
            payload_kg=payload,
            topics={n: s.topic for n, s in resolved.streams.items()},
            fingerprint=result.fingerprint,
        )
        sink.begin(record, outcome)
        frames_hint = summary.count if summary is not None else 0
        if decode == "auto":
            if cores < 2:
                decode = "inline"
            else:
                decode = "processes" if frames_hint >= PROCESS_DECODE_FRAMES else "threads"
        decoder = _Decoder(resolved.image_size, decode, workers=max(1, min(cores, MAX_DECODE_WORKERS)))
        payload_value = math.nan if payload is None else payload
        sensors = OnlineSensors(resolved)
        camera = resolved.streams["camera"]
        latency_ns = int(resolved.max_latency_s * _NS)
        gap_ns = int(resolved.gap_s * _NS)
        width = len(sensors.feature_names)
        dropped: Counter[str] = Counter()
        shard = _Shard()
        pending: deque[tuple[int, Any]] = deque()
        state = _Cursor()
        first_t: list[int] = []
        last_t = 0
        uninterpretable: dict[str, tuple[int, str]] = {}

        def flush() -> None:
            nonlocal shard
            decoder.flush()  # the shard's last frames may still wait for a full batch
            if len(shard):
                result.sequences += sink.write_shard(record.name, shard.columns(width, dropped))
                shard = _Shard()

        def frame(stamp: int, msg: Any) -> None:
            if events.fallen(stamp):
                dropped["fallen"] += 1
                return
            row = sensors.row(stamp)
            if isinstance(row, str):
                dropped[row] += 1
                return
            # Decoding, resizing and re-encoding the frame is most of ingest's work: it runs on the
            # other cores (worker processes for long bags) while this thread reads and aligns.
            jpeg = decoder.submit(msg)
            last = state.last
            if last is not None:
                jumped = len(sensors.clock_events) != state.events_seen
                if stamp - last > gap_ns:
                    state.gaps += 1
                if jumped or stamp <= last or stamp - last > gap_ns or events.resets_between(last, stamp):
                    state.segment += 1
            state.events_seen = len(sensors.clock_events)
            state.last = stamp
            shard.add(state.segment, stamp, jpeg, row, payload_value, events.time_to_fall(stamp))
            if len(shard) >= shard_rows:
                flush()

        try:
            for topic, t, msg in source.messages(sensors.topics):
                if not first_t:
                    first_t.append(t)
                last_t = t
                try:
                    sensors.push(topic, msg, t)
                except (AttributeError, TypeError, ValueError, IndexError, KeyError) as exc:
                    # A message that deserialised but does not have the fields its type should (a
                    # damaged embedded definition): the bag is not read completely.
                    count, reason = uninterpretable.get(topic, (0, f"{type(exc).__name__}: {exc}"))
                    uninterpretable[topic] = (count + 1, reason)
                    continue
                if topic == camera.topic:
                    result.frames_read += 1
                    pending.append((sample_stamp_ns(msg, camera, t), msg))
                while pending and pending[0][0] + latency_ns <= t:
                    frame(*pending.popleft())
            while pending:
                frame(*pending.popleft())
            flush()
        finally:
            decoder.close()

        result.segments = state.segment + 1 if result.sequences else 0
        for ev in sensors.clock_events:
            result.warnings.append(
                f"{source.name}: clock jump of {ev.jump_s:+.3f} s on stream {ev.stream!r} "
                f"at log time {ev.log_ns / _NS:.3f} s (new segment, no alignment across it)"
            )
        if state.gaps:
            result.warnings.append(
                f"{source.name}: {state.gaps} gap(s) longer than {resolved.gap_s} s between frames"
            )
        counts = sensors.stream_counts()
        for name, count in counts.items():
            if count == 0:
                result.warnings.append(f"{source.name}: stream {name!r} has no readable message")
        result.warnings = [*source.warnings, *result.warnings]
        result.dropped = dict(sorted(dropped.items()))
        if not result.sequences and not any(counts.values()):
            result.warnings.append(f"{source.name}: nothing readable")
        if result.frames_expected is not None:
            result.frames_lost = max(0, result.frames_expected - result.frames_read)
        problems = list(dict.fromkeys(source.damage))
        for topic, (count, reason) in uninterpretable.items():
            problems.append(f"{count} message(s) on {topic} could not be interpreted ({reason})")
        if result.frames_lost:
            problems.append(
                f"{result.frames_lost} of {result.frames_expected} camera frames in the index not read"
            )
        # Complete means every message was read; a damaged bag may be ingested again once repaired
        # (its record and rows are then replaced).
        result.complete = bool(first_t) and not problems
        error = "; ".join(problems) if problems else None
        sink.finish(
            record.name,
            dropped=result.dropped,
            warnings=result.warnings,
            duration_s=(last_t - first_t[0]) / _NS if first_t else None,
            complete=result.complete,
            frames_expected=result.frames_expected,
            frames_read=result.frames_read,
            frames_lost=result.frames_lost,
            error=error,
        )
        if not first_t:
            raise BagError(f"{path}: no message could be read")
        if error:
            result.warnings.append(
                f"{source.name}: read only in part ({error}); recorded as incomplete with "
                f"{result.sequences} sequence(s) kept; ingest it again (repaired or not) to replace it"
            )
