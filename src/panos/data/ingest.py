"""``panos ingest``: robot bags → a PANOS dataset (one sequence per camera frame).

Every message of the needed topics goes, in log order, through the same
:class:`~panos.data.online.OnlineSensors` the runtime uses; each camera frame is aligned once the
bag's log time has passed its stamp by the preset's ``max_latency_s`` (so samples stamped before the
frame but logged a little after it are seen, as they would be online). A frame whose required
streams have no sample at or before its stamp within tolerance is dropped and counted by reason.
Consecutive kept frames further apart than ``gap_s``, a clock jump, or a reset after a fall start a
new ``segment``; nothing is interpolated across one.

Rows are written in shards of ``shard_rows`` (memory stays flat however long the bag), each shard and
the schema atomically (:class:`~panos.data.writer.DatasetWriter`); a bag is marked complete only after
its last shard, so a killed ingest never leaves a dataset that looks whole.

``jobs`` is the number of cores ingest may use (:func:`ingest`; by default all this process may run
on). Decoding, resizing and re-encoding the camera frames is most of the work; several bags are read
in parallel, one process each, and a single bag's frames are decoded on worker processes while the
main process reads and aligns. Which of these runs never changes the rows or their order.

The pieces: what is reported (:mod:`panos.data.ingest_report`), a bag's streams and events
(:mod:`panos.data.bag_streams`), the frame decoding (:mod:`panos.data.frame_decode`) and one bag's
reading into shards (:mod:`panos.data.ingest_worker`); here, the planning of a call and its bags.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path

from panos.data.bagfiles import BagError
from panos.data.frame_decode import close_pools, mp_context
from panos.data.ingest_report import BagResult, IngestError, IngestReport, check_payload
from panos.data.ingest_worker import BagOutcome, BagPlan, Sink, bag_worker, run_plan
from panos.data.online import OnlineSensors
from panos.data.presets import Preset
from panos.data.store import DatasetError, DatasetSchema
from panos.data.writer import DatasetWriter
from panos.workers import exit_with_parent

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


def core_layout(jobs: int, bags: int) -> tuple[int, int]:
    """How ``jobs`` cores are spread over ``bags`` bags: ``(bags read at once, cores per bag)``.

    Bags go in parallel, one process each, up to ``jobs`` at once; cores left over when there are
    fewer bags than cores go to the bags' frame decoding (a lone bag gets them all).
    """
    if jobs < 1:
        raise IngestError(f"--jobs {jobs}: must be at least 1")
    procs = max(1, min(jobs, bags))
    return procs, jobs // procs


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
    its frames are decoded on ``jobs`` worker processes (at most
    :data:`~panos.data.frame_decode.MAX_DECODE_WORKERS`) while this process reads and aligns
    (reading takes a fraction of a core). ``jobs=1`` does everything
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
            processes for bags of at least :data:`~panos.data.ingest_worker.PROCESS_DECODE_FRAMES`
            frames, else threads),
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
    plans: list[BagPlan] = []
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
                sink = Sink(writer.root, writer.arrow, writer)
                run_plan(plan, preset, sink, payload_kg, shard_rows, decode, jobs)
            for result in report.bags:
                told(result)
        else:
            procs, cores = core_layout(jobs, len(plans))
            # Bag processes run the worker module: imported once in the forkserver, not once per bag.
            context = mp_context(("panos.data.images", "panos.data.ingest_worker"))
            with ProcessPoolExecutor(
                max_workers=procs, mp_context=context, initializer=exit_with_parent, initargs=(os.getpid(),)
            ) as pool:
                futures = [
                    pool.submit(
                        bag_worker,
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
        close_pools()
        if writer.remove_if_empty():
            say(f"note: nothing was written, so no dataset was left at {out}")
    return report


def _register(writer: DatasetWriter, result: BagResult, future: Future[BagOutcome]) -> None:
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


def _plan(path: Path, writer: DatasetWriter, result: BagResult, planned: Sequence[BagPlan]) -> BagPlan | None:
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
    return BagPlan(path=path, result=result, name=name, replaces=existing.name if existing else None)
