"""Speed controllers for closed-loop runs, and the ``--controller SPEC`` parser.

Contract (docs/ARCHITECTURE.md): a :class:`SpeedController` has ``needs_camera``, ``reset(course)``
and ``command(obs) -> float`` (forward speed, m/s) called at 50 Hz with a
:class:`ControlObservation` holding the messages produced since its previous call.

Optional extensions: a controller with ``needs_messages = False`` (the built-in ones) lets the
runner skip building ROS messages; any controller without the attribute gets them. A controller
with ``topics`` (a collection of topic names) gets only the messages on those topics.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

from panos.sim.courses import Course
from panos.sim.messages import Message


@dataclass(frozen=True)
class ControlObservation:
    """What a controller sees at one control tick.

    Attributes:
        t_s: simulation time (s).
        x_m: progress along the course (m). Privileged: only schedule/oracle controllers may use it.
        messages: (topic, msg, stamp_ns) produced since the previous call, in time order.
        stamp_ns: current stamp (same clock as the messages).
    """

    t_s: float
    x_m: float
    messages: list[Message] = field(default_factory=list)
    stamp_ns: int = 0


@runtime_checkable
class SpeedController(Protocol):
    """A forward-speed controller (the online regulator, a constant command, an oracle)."""

    needs_camera: bool

    def reset(self, course: Course) -> None:
        """Prepare for a new run on ``course``."""
        ...

    def command(self, obs: ControlObservation) -> float:
        """Forward speed command (m/s) for this tick."""
        ...


class ConstantController:
    """The robot's own controller at a fixed command (the paper's "inbuilt")."""

    needs_camera = False
    needs_messages = False

    def __init__(self, speed_mps: float) -> None:
        if not speed_mps >= 0.0:
            raise ValueError(f"constant speed must be >= 0, got {speed_mps}")
        self.speed_mps = float(speed_mps)

    def reset(self, course: Course) -> None:
        """Nothing to reset."""
        del course

    def command(self, obs: ControlObservation) -> float:
        """The fixed speed."""
        del obs
        return self.speed_mps

    def __repr__(self) -> str:
        return f"constant:{self.speed_mps:g}"


class ScheduleController:
    """One speed per patch, from privileged knowledge of the patch layout (the terrain oracle).

    The command at x is ``min(v(x), v(x + lookahead))`` so the robot slows down just before a
    rougher patch and speeds up only once it is on an easier one.
    """

    needs_camera = False
    needs_messages = False

    def __init__(self, speeds_mps: list[float], lookahead_m: float = 0.5) -> None:
        if not speeds_mps or any(not v >= 0.0 for v in speeds_mps):
            raise ValueError(f"schedule needs non-negative speeds, got {speeds_mps}")
        self.speeds_mps = [float(v) for v in speeds_mps]
        self.lookahead_m = lookahead_m
        self._course: Course | None = None

    def reset(self, course: Course) -> None:
        """Check the schedule matches the course's patches."""
        if len(self.speeds_mps) != len(course.patches):
            raise ValueError(
                f"schedule has {len(self.speeds_mps)} speeds but course {course.name!r} has "
                f"{len(course.patches)} patches ({', '.join(p.name for p in course.patches)})"
            )
        self._course = course

    def command(self, obs: ControlObservation) -> float:
        """Speed of the current patch, or of the next one if it is slower and within lookahead."""
        if self._course is None:
            raise RuntimeError("ScheduleController.reset(course) was not called")
        here = self.speeds_mps[self._course.patch_index(obs.x_m)]
        ahead = self.speeds_mps[self._course.patch_index(obs.x_m + self.lookahead_m)]
        return min(here, ahead)

    def __repr__(self) -> str:
        return "schedule:" + ",".join(f"{v:g}" for v in self.speeds_mps)


def single_thread() -> None:
    """One compute thread in this simulation process: torch's default of one thread per core
    made a model run ~5× slower beside a second run or any other load (measured: 122 against
    23 CPU-s for one 70-s run with a neighbour), and the walking policy runs on one already."""
    import os

    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # torch is a dependency; tolerate its absence for constant-only runs
        pass


def _model_controller(run_dir: str, fall_cost_s: float | None = None) -> SpeedController:
    try:
        from panos.runtime import make_model_controller
    except ImportError as exc:
        raise RuntimeError(
            "controller 'model:' needs panos.runtime.make_model_controller, which is not available "
            f"in this installation ({exc})"
        ) from exc
    if not Path(run_dir).exists():
        raise FileNotFoundError(f"model run directory not found: {run_dir}")
    single_thread()
    # The runtime's controller reads only a structural subset of ControlObservation.
    controller: SpeedController = make_model_controller(run_dir, fall_cost_s=fall_cost_s)  # type: ignore[assignment]
    return controller


def parse_controller(spec: str, fall_cost_s: float | None = None) -> SpeedController:
    """Build a controller from ``constant:V``, ``schedule:V1,V2,...`` or ``model:RUN_DIR``.

    Raises:
        ValueError: malformed spec.
        RuntimeError: ``model:`` without the runtime package.
    """
    kind, sep, arg = spec.partition(":")
    if not sep or not arg:
        raise ValueError(
            f"controller spec must be KIND:ARG (constant:V, schedule:V1,..., model:DIR), got {spec!r}"
        )
    if fall_cost_s is not None and kind != "model":
        raise ValueError("a price of a fall (--fall-cost-s) applies to model:RUN_DIR controllers only")
    try:
        if kind == "constant":
            return ConstantController(float(arg))
        if kind == "schedule":
            return ScheduleController([float(v) for v in arg.split(",")])
    except ValueError as exc:
        raise ValueError(f"bad controller spec {spec!r}: {exc}") from exc
    if kind == "model":
        return _model_controller(arg, fall_cost_s)
    raise ValueError(f"unknown controller kind {kind!r} in {spec!r}; use constant, schedule or model")
