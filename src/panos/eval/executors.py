"""Executors: where the benchmark's jobs run.

:class:`LocalExecutor` (the default) is a spawn-context process pool on this machine (inline for one
job); :class:`RayExecutor` sends each job to a Ray cluster (``panos evaluate --executor ray
[--address ADDR]``; a local Ray instance without an address). Both take the same picklable jobs
and return their results; the evaluation sorts the rows, so ``results.json`` is the same whichever
executor ran it. A failed job never throws the others away: failures are collected and the next
call redoes them (finished runs are found on disk).
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from functools import partial
from multiprocessing import get_context
from typing import Any

from panos.workers import exit_with_parent

#: ``(stage label, done, total)``.
Progress = Callable[[str, int, int], None]


class _Tally:
    """One :meth:`Executor.map` call's results, error lines and progress.

    Every executor hands each finished job to :meth:`take`, so that a result, a failure's line and
    the progress count are kept the same way wherever the job ran.

    Args:
        label: the stage's label (progress and the failure message).
        total: how many jobs.
        progress: told ``(label, 0, total)`` now and ``(label, done, total)`` after each job.
        unwrap: describe a failure by its ``cause`` where it has one (Ray's task errors wrap the
            job's exception).
    """

    def __init__(self, label: str, total: int, progress: Progress | None, unwrap: bool = False) -> None:
        self.label = label
        self.total = total
        self.progress = progress
        self.unwrap = unwrap
        self.results: list[Any] = []
        self.errors: list[str] = []
        self.done = 0
        if progress:
            progress(label, 0, total)

    def take(self, item: Any, result: Callable[[], Any]) -> None:
        """Count ``item``'s job: keep what ``result()`` returns, or a line naming what it raised."""
        self.done += 1
        try:
            self.results.append(result())
        except Exception as exc:
            cause = (getattr(exc, "cause", None) or exc) if self.unwrap else exc
            self.errors.append(f"{item}: {type(cause).__name__}: {cause}")
        if self.progress:
            self.progress(self.label, self.done, self.total)

    def finish(self, strict: bool, failures: list[str]) -> list[Any]:
        """The results; with ``strict`` the failures raised, else added to ``failures``.

        Raises:
            RuntimeError: ``strict`` and a job failed (the first ten failures listed).
        """
        if self.errors and strict:
            raise RuntimeError(
                f"{len(self.errors)} of {self.total} {self.label} failed:\n" + "\n".join(self.errors[:10])
            )
        failures += self.errors
        return self.results


class Executor(ABC):
    """Runs a function over jobs; a context manager that owns its workers.

    :meth:`map` is the one place a call's results, failures and progress are kept (a
    :class:`_Tally`); an executor only says how the jobs run and hands each finished one to the
    tally (:meth:`_feed`).
    """

    jobs: int
    failures: list[str]
    #: describe a failure by its ``cause`` (see :class:`_Tally`).
    _unwrap: bool = False

    @abstractmethod
    def __enter__(self) -> Executor: ...

    @abstractmethod
    def __exit__(self, *exc: object) -> None: ...

    def map(
        self,
        fn: Callable[[Any], Any],
        items: Sequence[Any],
        label: str,
        progress: Progress | None,
        strict: bool = True,
    ) -> list[Any]:
        """``fn`` over ``items``; with ``strict`` failures are raised once every item finished, else
        kept in :attr:`failures` and the successful results returned.

        Raises:
            RuntimeError: ``strict`` and a job failed.
        """
        tally = _Tally(label, len(items), progress, unwrap=self._unwrap)
        self._feed(fn, items, tally)
        return tally.finish(strict, self.failures)

    @abstractmethod
    def _feed(self, fn: Callable[[Any], Any], items: Sequence[Any], tally: _Tally) -> None:
        """Run ``fn`` on every item and hand each finished job to ``tally.take``."""


class LocalExecutor(Executor):
    """A spawn-context process pool (or inline execution for ``jobs == 1``)."""

    def __init__(self, jobs: int) -> None:
        self.jobs = jobs
        self._ex: ProcessPoolExecutor | None = None
        self.failures: list[str] = []

    def __enter__(self) -> LocalExecutor:
        if self.jobs > 1:
            self._ex = ProcessPoolExecutor(
                max_workers=self.jobs,
                mp_context=get_context("spawn"),
                initializer=exit_with_parent,
                initargs=(os.getpid(),),
            )
        return self

    def __exit__(self, *exc: object) -> None:
        if self._ex is not None:
            self._ex.shutdown(wait=True, cancel_futures=True)

    def _feed(self, fn: Callable[[Any], Any], items: Sequence[Any], tally: _Tally) -> None:
        if self._ex is None:
            for item in items:
                tally.take(item, partial(fn, item))
        else:
            owner: dict[Future[Any], Any] = {self._ex.submit(fn, it): it for it in items}
            pending: set[Future[Any]] = set(owner)
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in finished:
                    tally.take(owner.get(f), f.result)


def _probe(address: str, timeout_s: float = 5.0) -> None:
    """Refuse a Ray address where nothing listens, within ``timeout_s``.

    Raises:
        RuntimeError: naming the address (``auto``/``local`` and addresses without a port are left
            to Ray).
    """
    import socket

    target = address.removeprefix("ray://")
    host, sep, port = target.rpartition(":")
    if not sep or not port.isdigit() or not host:
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise RuntimeError(
            f"no Ray cluster answers at --address {address} ({exc.strerror or exc}); start one there "
            "(`ray start --head`) or give the head node's address"
        ) from None


class RayExecutor(Executor):
    """Each job a Ray task of one CPU, on the cluster at ``address`` (a local instance when None).

    Args:
        jobs: CPUs of the local instance (ignored with an address: the cluster has its own).
        address: a Ray cluster address (``ray://host:10001`` or ``host:6379``), or None.
        shutdown: shut Ray down on exit when this executor started it.
    """

    _unwrap = True  # Ray's task errors wrap the job's exception

    def __init__(self, jobs: int | None = None, address: str | None = None, shutdown: bool = True) -> None:
        self.jobs = jobs or 1
        self.address = address
        self.failures: list[str] = []
        self._shutdown = shutdown
        self._started = False

    def __enter__(self) -> RayExecutor:
        try:
            import ray
        except ImportError as exc:
            raise RuntimeError("--executor ray needs Ray: pip install 'panos[ray]'") from exc
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if self.address:
                _probe(self.address)  # Ray waits for a dead address for minutes before it gives up
                kwargs["address"] = self.address
            else:
                kwargs["num_cpus"] = self.jobs
            ray.init(**kwargs)
            self._started = True
        cpus = int(ray.cluster_resources().get("CPU", self.jobs))
        self.jobs = max(1, cpus)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._started and self._shutdown:
            import ray

            ray.shutdown()

    def _feed(self, fn: Callable[[Any], Any], items: Sequence[Any], tally: _Tally) -> None:
        import ray

        remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        owner = {remote.remote(it): it for it in items}
        pending = list(owner)
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            for ref in finished:
                tally.take(owner[ref], partial(ray.get, ref))


def make_executor(kind: str, jobs: int, address: str | None = None) -> Executor:
    """The executor named ``kind`` (``local`` or ``ray``).

    Raises:
        ValueError: another name.
    """
    if kind == "local":
        if address:
            raise ValueError("--address is for --executor ray")
        return LocalExecutor(jobs)
    if kind == "ray":
        return RayExecutor(jobs, address)
    raise ValueError(f"unknown executor {kind!r}; known: local, ray")
