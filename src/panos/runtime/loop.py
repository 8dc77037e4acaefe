"""The robot control loop shared by every adapter (``panos run --robot spot|ros2|go2``).

A :class:`RobotLink` hides the transport (bosdyn gRPC, ROS 2 DDS, the Unitree SDK): it delivers the
messages received since its last poll, in the shapes of the run's preset, and sends forward-speed
commands. :func:`run_robot` then

1. opens the link and waits (``startup_timeout_s``) until every topic the run's preset needs has
   delivered a message and the proprio vector can be built; otherwise it refuses to start
   (:class:`panos.runtime.controller.SensorMismatchError`, naming the missing topics) without having
   sent a single command;
2. runs the model controller at the control rate: poll → controller (regulator + safety guard: clamp,
   slew, NaN and staleness fallback) → send, and hands every decision to the live view / recorder;
3. on the end of ``duration_s``, SIGINT or SIGTERM sends the link's stop command, logs it and returns
   the run's summary (interventions included) so the command exits 0;
4. when the link is lost (no proprioceptive message, or every command failing, for
   ``link_timeout_s``: the robot powered off, the network gone) it stops commanding, tries the stop
   command once, closes the link (Spot: returns the lease if the robot still answers) and raises
   :class:`LinkLostError` naming the link, with the summary attached, so the command exits non-zero.
   Shorter outages are the safety guard's: the staleness fallback holds the robot slow meanwhile.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

from panos.runtime.controller import ModelController, SensorMismatchError
from panos.runtime.protocols import LiveObservation

log = logging.getLogger("panos.run")

_NS = 1_000_000_000
#: Sample-locked ticks (links with ``wait_for_sample``): window around the scheduled tick and the
#: least spacing of two ticks, in periods.
_EARLY, _LATE, _MIN_SPACING = 0.5, 0.5, 0.9


class LinkLostError(ConnectionError):
    """The robot link went silent (or refused every command) for longer than the link timeout.

    Attributes:
        summary: the run's summary up to the loss (``stop_reason`` ``"link_lost"``).
    """

    def __init__(self, message: str, summary: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.summary: dict[str, Any] = summary or {}


class RobotLink(Protocol):
    """A robot transport."""

    name: str

    def open(self) -> None:
        """Connect (and, for Spot, authenticate, time-sync, take the lease)."""
        ...

    def poll(self) -> list[tuple[str, Any, int]]:
        """Messages received since the previous call: (preset topic, message, receive time ns)."""
        ...

    def send(self, v_mps: float) -> None:
        """Command forward speed ``v_mps`` (lateral and yaw 0)."""
        ...

    def stop(self) -> None:
        """Command the robot to stand still."""
        ...

    def close(self) -> None:
        """Release everything (Spot: return the lease)."""
        ...


# A link may also offer ``wait_for_sample(timeout_s) -> bool``: wait until a joints sample arrived
# since the last poll (DDS links). The loop then ticks on sample arrival (see run_robot). Optional
# attributes ``address`` (where the robot is, for error lines) and ``close_note`` (what ``close`` did,
# e.g. with a lease) make a lost link's error line precise.


def _describe(link: RobotLink) -> str:
    address = getattr(link, "address", None)
    return f"{link.name} link ({address})" if address else f"{link.name} link"


class Viewer(Protocol):
    """Where decisions go (:class:`panos.runtime.view.DecisionView`)."""

    def record(self, controller: ModelController) -> None: ...

    def close(self) -> None: ...


class StopFlag:
    """Set by SIGINT/SIGTERM (or by the caller) to end the loop cleanly."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal: str | None = None

    def __call__(self, signum: int, frame: object) -> None:
        del frame
        self.signal = signal.Signals(signum).name
        self.event.set()


def wait_for_sensors(
    link: RobotLink,
    controller: ModelController,
    timeout_s: float,
    stop: threading.Event,
    clock: Callable[[], int] = time.time_ns,
) -> bool:
    """Poll until the preset's topics have all delivered and the proprio vector builds.

    The messages go straight into the controller's sensor view (no command is sent meanwhile).

    Returns:
        True when they did, False when ``stop`` was set first (a signal while waiting).

    Raises:
        SensorMismatchError: after ``timeout_s`` without them (naming the missing topics).
    """
    seen: set[str] = set()
    deadline = time.monotonic() + timeout_s
    while True:
        batch = link.poll()
        for topic, msg, stamp in batch:
            seen.add(topic)
            controller.sensors.push(topic, msg, stamp)
        try:
            controller.check_sensors(clock(), seen)
            return True
        except SensorMismatchError:
            if stop.is_set():
                return False
            if time.monotonic() >= deadline:
                raise
        time.sleep(0.02)


def run_robot(
    link: RobotLink,
    controller: ModelController,
    *,
    duration_s: float | None = None,
    control_hz: float = 50.0,
    startup_timeout_s: float = 10.0,
    view: Viewer | None = None,
    stop: StopFlag | None = None,
    install_signals: bool = True,
    link_timeout_s: float = 3.0,
) -> dict[str, Any]:
    """Drive ``link`` with ``controller`` until ``duration_s``, SIGINT or SIGTERM.

    Args:
        link: the robot transport.
        controller: the model controller (``async_encode=True`` on a robot).
        duration_s: stop after this long (None: until a signal).
        control_hz: control rate.
        startup_timeout_s: how long to wait for the preset's topics before refusing.
        view: live view / flight recorder.
        stop: a stop flag (one is made, and bound to SIGINT/SIGTERM with ``install_signals``).
        install_signals: bind SIGINT/SIGTERM to the stop flag (main thread only).
        link_timeout_s: no proprioceptive message (any topic but the camera's), or no command
            accepted, for this long ends the run with :class:`LinkLostError`.

    Returns:
        The controller's summary plus ``steps``, ``duration_s``, ``rate_hz``, ``stop_reason``,
        ``stop_sent``, ``link``, ``send_errors`` and ``step_errors``.

    Raises:
        SensorMismatchError: the live topics do not match the run's preset (nothing was sent).
        LinkLostError: the link went silent for ``link_timeout_s`` (the summary is attached).
    """
    flag = stop or StopFlag()
    previous: dict[signal.Signals, Any] = {}
    if install_signals and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, flag)
    controller.startup_check_s = None  # checked below, before the first command
    period = 1.0 / control_hz
    steps = 0
    send_errors = 0
    step_errors = 0
    stop_reason = "duration"
    stop_sent = False
    opened = False
    lost: str | None = None
    camera = _camera_topic(controller)
    logged_estimates = 0
    try:
        link.open()
        opened = True
        controller.reset(None)
        if wait_for_sensors(link, controller, startup_timeout_s, flag.event):
            log.info("%s: sensors match preset; regulating at %g Hz", link.name, control_hz)
        t0 = time.monotonic()
        end = math.inf if duration_s is None else t0 + duration_s
        next_tick = t0
        waiter: Callable[[float], bool] | None = getattr(link, "wait_for_sample", None)
        heard = t0  # last proprioceptive message from the robot
        accepted = t0  # last command the link took
        last_send_error = ""
        while not flag.event.is_set():
            now = time.monotonic()
            if now >= end:
                break
            msgs = link.poll()
            if any(topic != camera for topic, _, _ in msgs):
                heard = now
            elif now - heard > link_timeout_s:
                lost = f"no robot state for {now - heard:.1f} s"
                break
            if now - accepted > link_timeout_s:
                lost = f"every command refused for {now - accepted:.1f} s ({last_send_error})"
                break
            try:
                v = controller.command(LiveObservation(now - t0, time.time_ns(), msgs))
            except Exception as exc:  # a malformed message must not stop the loop: guard fallback
                step_errors += 1
                if step_errors == 1 or step_errors % 50 == 0:
                    log.warning("%s: control step failed (%d so far): %s", link.name, step_errors, exc)
                v = controller.regulator.step(now - t0, None, None, None, None)
            try:
                link.send(v)
                accepted = time.monotonic()
            except Exception as exc:  # a lost command: the robot's own timeout stops it
                send_errors += 1
                kind = type(exc).__name__
                text = " ".join(str(exc).split()).removeprefix(f"{kind}: ")[:200]
                last_send_error = f"{kind}: {text}"
                if send_errors == 1 or send_errors % 50 == 0:
                    log.warning("%s: command failed (%d so far): %s", link.name, send_errors, exc)
            steps += 1
            trace: list[tuple[float, float]] = getattr(controller, "payload_trace", [])
            if len(trace) > logged_estimates:  # once per second of sensor time
                logged_estimates = len(trace)
                log.info("%s: payload estimate %.2f kg, command %.2f m/s", link.name, trace[-1][1], v)
            if view is not None:
                view.record(controller)
            next_tick += period
            if waiter is not None:
                # Sample-aligned ticks on a fixed schedule: within half a period either side of
                # the scheduled tick (never sooner than 0.9 periods after this one: the guard's
                # slew limit counts ticks), a joints sample that arrived since the poll triggers
                # the tick at once. With sensors at the control rate the ticks settle onto the
                # samples (2 ms a step), so a fresh sample goes out when it arrives instead of up
                # to a period later; the schedule never moves, so the rate is the control rate.
                opens = max(next_tick - _EARLY * period, now + _MIN_SPACING * period)
                pause = opens - time.monotonic()
                if pause > 0:
                    flag.event.wait(pause)
                waiter(max(0.0, next_tick + _LATE * period - time.monotonic()))
                if time.monotonic() - next_tick > 5 * period:
                    next_tick = time.monotonic()  # fell far behind: do not burst to catch up
                continue
            delay = next_tick - time.monotonic()
            if delay > 0:
                flag.event.wait(delay)
            elif delay < -5 * period:
                next_tick = time.monotonic()  # fell far behind: do not burst to catch up
        if flag.signal:
            stop_reason = flag.signal
        if lost is not None:
            stop_reason = "link_lost"
            log.error("%s lost: %s; no more commands", _describe(link), lost)
        elapsed = time.monotonic() - t0
    except SensorMismatchError:
        elapsed = 0.0
        stop_reason = "refused"
        raise
    finally:
        try:
            if opened and stop_reason != "refused":
                try:
                    link.stop()
                    stop_sent = True
                    log.info("%s: stop command sent (%s)", link.name, stop_reason)
                except Exception as exc:
                    if lost is None:
                        raise
                    # a lost link refuses this too: the robot's own command timeout stops it
                    log.warning("%s: stop command not delivered: %s", link.name, exc)
        finally:
            link.close()
            controller.close()
            if view is not None:
                view.close()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    summary = controller.summary()
    if lost is not None:
        summary["link_error"] = lost
    summary.update(
        {
            "link": link.name,
            "steps": steps,
            "duration_s": elapsed,
            "rate_hz": steps / elapsed if elapsed > 0 else 0.0,
            "stop_reason": stop_reason,
            "stop_sent": stop_sent,
            "send_errors": send_errors,
            "step_errors": step_errors,
        }
    )
    if lost is not None:
        note = getattr(link, "close_note", "")
        raise LinkLostError(
            f"{_describe(link)} lost: {lost}; stopped commanding"
            + (", stop command sent" if stop_sent else ", stop command not delivered")
            + (f", {note}" if note else ""),
            summary,
        )
    return summary


def _camera_topic(controller: ModelController) -> str | None:
    """The preset's camera topic: frames alone do not show that the robot's state still arrives."""
    preset = getattr(controller.sensors, "preset", None)
    streams = getattr(preset, "streams", {})
    return streams["camera"].topic if "camera" in streams else None
