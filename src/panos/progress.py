"""Progress of long commands, on a terminal and off it (a log file, CI, ``make demo > log``).

On a terminal (stderr is a TTY) a rich progress bar; anywhere else one plain line on stderr when the
work starts, then at most every ``interval_s`` (10 s), and one when it ends::

    [panos] train: 3/10 epochs (30%), 0:31 elapsed, ~1:12 left, loss 0.1234

A heartbeat thread repeats the last line when no update came for ``interval_s`` (a long epoch, a
bag being read), so a log never stays silent for minutes.

Use::

    from panos.progress import progress

    with progress("train", total=epochs, unit="epochs") as bar:
        for epoch in range(1, epochs + 1):
            ...
            bar.update(epoch, note=f"loss {loss:.4f}")

Commands with stages (``panos evaluate``) pass :meth:`Progress.stage` where a
``(label, done, total)`` callback is wanted: one bar (or one plain line) per label::

    with progress("evaluate") as bar:
        result = run_evaluation(cfg, out, jobs=jobs, progress=bar.stage)

``(done, total)`` callbacks (``panos.features.cache.extract_tokens``) take :meth:`Progress.update`.
``PANOS_PROGRESS`` = ``rich`` | ``plain`` | ``off`` overrides the choice;
``PANOS_PROGRESS_INTERVAL`` (seconds) the interval. Progress goes to stderr, so stdout stays
parseable (``--json``).
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Literal, TextIO

Mode = Literal["rich", "plain", "off"]

DEFAULT_INTERVAL_S = 10.0
"""Seconds between plain progress lines."""


def choose_mode(stream: TextIO | None = None) -> Mode:
    """``PANOS_PROGRESS`` if set, else rich on a terminal and plain lines elsewhere."""
    forced = os.environ.get("PANOS_PROGRESS", "").strip().lower()
    if forced in {"rich", "plain", "off"}:
        return forced  # type: ignore[return-value]
    target = stream if stream is not None else sys.stderr
    try:
        return "rich" if target.isatty() else "plain"
    except (AttributeError, ValueError):  # a closed or exotic stream
        return "plain"


def _interval() -> float:
    try:
        value = float(os.environ.get("PANOS_PROGRESS_INTERVAL", DEFAULT_INTERVAL_S))
    except ValueError:
        return DEFAULT_INTERVAL_S
    return value if math.isfinite(value) and value >= 0 else DEFAULT_INTERVAL_S


def _clock(seconds: float) -> str:
    whole = round(seconds)
    hours, rest = divmod(whole, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


class Progress:
    """One command's progress: a rich bar on a terminal, plain lines every ``interval_s`` elsewhere.

    Args:
        label: what is being done (``"train"``, ``"collect test 2 kg"``).
        total: units of work, when known.
        unit: name of a unit (``"epochs"``, ``"ticks"``), shown in plain lines.
        mode: ``rich``, ``plain`` or ``off``; default :func:`choose_mode`.
        interval_s: seconds between plain lines; default 10 (``PANOS_PROGRESS_INTERVAL``).
        stream: where to write (stderr).
        heartbeat: repeat the last plain line when no update came for ``interval_s``.
        start: units already done (a resumed run).
    """

    def __init__(
        self,
        label: str,
        total: int | float | None = None,
        *,
        unit: str = "",
        mode: Mode | None = None,
        interval_s: float | None = None,
        stream: TextIO | None = None,
        heartbeat: bool = True,
        start: int | float = 0,
    ) -> None:
        self.label = label
        """The current label (the last one given to :meth:`update`)."""
        self.unit = unit
        """Unit name for plain lines."""
        self.stream: TextIO = stream if stream is not None else sys.stderr
        """Where progress goes."""
        self.mode: Mode = mode or choose_mode(self.stream)
        """How progress is shown."""
        self.interval_s = _interval() if interval_s is None else float(interval_s)
        """Seconds between plain lines."""
        self._heartbeat = heartbeat
        self._state: dict[str, tuple[float, float | None, str]] = {label: (float(start), total, "")}
        self._base = {label: float(start)}  # units done before this process started (ETA)
        self._started: dict[str, float] = {}
        self._lock = threading.Lock()
        self._last_print = -math.inf
        self._finished: set[str] = set()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rich: Any = None
        self._tasks: dict[str, Any] = {}
        self._t0 = time.monotonic()

    # -- lifecycle -------------------------------------------------------------------------------
    def __enter__(self) -> Progress:
        self._t0 = time.monotonic()
        self._started[self.label] = self._t0
        if self.mode == "rich":
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
            from rich.progress import Progress as RichProgress

            self._rich = RichProgress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                console=Console(file=self.stream),
            )
            self._rich.__enter__()
            done, total, _ = self._state[self.label]
            self._tasks[self.label] = self._rich.add_task(self.label, total=total, completed=done)
        elif self.mode == "plain":
            self._emit(self.label, started=True)
            if self._heartbeat and self.interval_s > 0:
                self._thread = threading.Thread(target=self._beat, name="panos-progress", daemon=True)
                self._thread.start()
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._rich is not None:
            self._rich.__exit__(exc_type, exc, tb)
            self._rich = None
        elif self.mode == "plain" and (exc_type is not None or self.label not in self._finished):
            with self._lock:
                done, total, note = self._state[self.label]
                word = "done" if exc_type is None else "stopped"
                self._write(f"{self._describe(self.label, done, total, note, final=True)} ({word})")

    # -- updates ---------------------------------------------------------------------------------
    def update(
        self,
        done: int | float,
        total: int | float | None = None,
        label: str | None = None,
        note: str = "",
    ) -> None:
        """Record ``done`` of ``total`` units under ``label`` (default: the current one).

        Also usable as a ``(done, total)`` callback.
        """
        name = label or self.label
        with self._lock:
            previous = self._state.get(name)
            if total is None and previous is not None:
                total = previous[1]
            self._state[name] = (float(done), None if total is None else float(total), note)
            self._started.setdefault(name, time.monotonic())
            self.label = name
        if self._rich is not None:
            if name not in self._tasks:
                self._tasks[name] = self._rich.add_task(name, total=total)
            description = f"{name} {note}".strip()
            self._rich.update(self._tasks[name], completed=done, total=total, description=description)
        elif self.mode == "plain":
            finished = total is not None and done >= total
            changed_label = previous is None
            if finished and name in self._finished:
                return
            if changed_label or finished or time.monotonic() - self._last_print >= self.interval_s:
                self._emit(name)
                if finished:
                    self._finished.add(name)

    def stage(self, label: str, done: int | float, total: int | float | None) -> None:
        """A ``(label, done, total)`` callback: one bar (or plain line) per stage label."""
        self.update(done, total, label=label)

    def log(self, line: str) -> None:
        """Print a line without breaking the bar."""
        if self._rich is not None:
            self._rich.console.print(line, markup=False, highlight=False)
        else:
            with self._lock:
                self._write(line)

    # -- internals -------------------------------------------------------------------------------
    def _beat(self) -> None:
        while not self._stop.wait(self.interval_s):
            if time.monotonic() - self._last_print >= self.interval_s * 0.999:
                self._emit(self.label)

    def _emit(self, name: str, started: bool = False) -> None:
        with self._lock:
            done, total, note = self._state.get(name, (0.0, None, ""))
            line = self._describe(name, done, total, note)
            self._write(f"{line}, started" if started else line)

    def _describe(self, name: str, done: float, total: float | None, note: str, final: bool = False) -> str:
        elapsed = time.monotonic() - self._started.get(name, self._t0)
        unit = f" {self.unit}" if self.unit and name == self._first_label() else ""
        if total is None:  # nothing to count: elapsed time only (a heartbeat)
            parts = [f"[panos] {name}: {f'{done:g}{unit}, ' if done else ''}{_clock(elapsed)} elapsed"]
            if note:
                parts.append(note)
            return ", ".join(parts)
        parts = [f"[panos] {name}: {done:g}/{total:g}{unit}"]
        if total:
            parts[0] += f" ({100.0 * min(done / total, 1.0):.0f}%)"
        parts.append(f"{_clock(elapsed)} elapsed")
        base = self._base.get(name, 0.0)
        if total and base < done < total and not final:
            parts.append(f"~{_clock(elapsed * (total - done) / (done - base))} left")
        if note:
            parts.append(note)
        return ", ".join(parts)

    def _first_label(self) -> str:
        return next(iter(self._state))

    def _write(self, line: str) -> None:
        self._last_print = time.monotonic()
        try:
            self.stream.write(line + "\n")
            self.stream.flush()
        except (OSError, ValueError):  # a closed pipe must not stop the work
            pass


@contextmanager
def progress(
    label: str,
    total: int | float | None = None,
    *,
    unit: str = "",
    enabled: bool = True,
    mode: Mode | None = None,
    interval_s: float | None = None,
    stream: TextIO | None = None,
    heartbeat: bool = True,
    start: int | float = 0,
) -> Iterator[Progress]:
    """A :class:`Progress` as a context manager; ``enabled=False`` gives one that prints nothing."""
    bar = Progress(
        label,
        total,
        unit=unit,
        mode=mode if enabled else "off",
        interval_s=interval_s,
        stream=stream,
        heartbeat=heartbeat,
        start=start,
    )
    with bar:
        yield bar
