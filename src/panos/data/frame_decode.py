"""The camera frames of a bag turned into stored JPEG bytes: inline, on threads or on a pool of
worker processes (forkserver children that skip the parent's ``__main__``)."""

from __future__ import annotations

import functools
import multiprocessing
import multiprocessing.context
import os
import threading
from collections import deque
from collections.abc import Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor, wait
from multiprocessing import popen_forkserver, spawn
from typing import Any

from panos.data.images import ImageDecodeError, frame_payload, frame_to_jpeg, payloads_to_jpeg
from panos.workers import exit_with_parent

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


class FrameDecoder:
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
            pool = process_pool(self.workers)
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


def mp_context(preload: Sequence[str] = ("panos.data.images",)) -> multiprocessing.context.BaseContext:
    """The context of ingest's processes; ``preload``: modules the forkserver imports once for all
    of its children (when this call starts it)."""
    ctx = _NoMainContext()
    ctx.set_forkserver_preload(list(preload))
    return ctx


def process_pool(workers: int) -> ProcessPoolExecutor:
    """Decode processes, started once per :func:`panos.data.ingest.ingest` call (forkserver: light,
    and safe with the threads pyarrow and Pillow may have started in this process)."""
    pool = _POOLS.get(workers)
    if pool is None:
        pool = _POOLS[workers] = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=mp_context(),
            initializer=exit_with_parent,
            initargs=(os.getpid(),),
        )
    return pool


def close_pools() -> None:
    for pool in _POOLS.values():
        pool.shutdown(wait=True, cancel_futures=True)
    _POOLS.clear()
