"""Courses: straight strips of consecutive terrain patches along +x.

The layout is public (:func:`get_course`): the evaluation's privileged terrain oracle needs the
patch boundaries, and ``panos sim courses`` prints them.
"""

from __future__ import annotations

from dataclasses import dataclass

from panos.sim.terrain import Terrain, get_terrain


@dataclass(frozen=True)
class Patch:
    """One patch of a course: ``[x_start, x_end)`` of a single terrain."""

    name: str
    terrain: str
    x_start: float
    x_end: float

    @property
    def length_m(self) -> float:
        """Patch length along the course (m)."""
        return self.x_end - self.x_start

    @property
    def spec(self) -> Terrain:
        """The terrain's parameters."""
        return get_terrain(self.terrain)


@dataclass(frozen=True)
class Course:
    """A course; the robot walks +x from ``start_x_m`` (on a concrete run-up) to ``length_m``.

    Attributes:
        name: key in :data:`COURSES`.
        description: one line for ``panos sim courses``.
        patches: consecutive patches from x = 0 to the course end.
        stone_half_width_m: stones cover ``|y| < stone_half_width_m``.
        ground_half_width_m: the ground boxes span ``|y| < ground_half_width_m``.
        start_x_m: where a run starts (negative: on the run-up, so the robot is at speed at x = 0).
        run_out_m: concrete beyond the end, so the robot does not walk off the world.
    """

    name: str
    description: str
    patches: tuple[Patch, ...]
    stone_half_width_m: float = 0.7
    ground_half_width_m: float = 2.0
    start_x_m: float = -2.0
    run_out_m: float = 3.0

    @property
    def length_m(self) -> float:
        """x of the course end (the course starts at x = 0)."""
        return self.patches[-1].x_end

    def patch_index(self, x: float) -> int:
        """Index of the patch under ``x`` (clamped to the first/last patch off the course)."""
        for i, patch in enumerate(self.patches):
            if x < patch.x_end:
                return i
        return len(self.patches) - 1

    def patch_at(self, x: float) -> Patch:
        """The patch under ``x`` (run-up counts as the first patch, run-out as the last)."""
        return self.patches[self.patch_index(x)]


def _strip(pairs: tuple[tuple[str, str, float], ...]) -> tuple[Patch, ...]:
    """Consecutive patches from ``(name, terrain, length)`` triples starting at x = 0."""
    patches = []
    x = 0.0
    for name, terrain, length in pairs:
        patches.append(Patch(name=name, terrain=terrain, x_start=x, x_end=x + length))
        x += length
    return tuple(patches)


COURSES: dict[str, Course] = {
    "flat": Course(
        name="flat",
        description="30 m of concrete (the robot's nominal ground)",
        patches=_strip((("concrete", "concrete", 30.0),)),
    ),
    "mixed": Course(
        name="mixed",
        description="concrete, grass, gravel, pebble, concrete: 6 m each, 30 m",
        patches=_strip(
            (
                ("concrete", "concrete", 6.0),
                ("grass", "grass", 6.0),
                ("gravel", "gravel", 6.0),
                ("pebble", "pebble", 6.0),
                ("concrete2", "concrete", 6.0),
            )
        ),
    ),
    "mixed-b": Course(
        name="mixed-b",
        description=(
            "second benchmark layout (never collected on): grass 5, pebble 7, concrete 8, gravel 5, "
            "concrete 5 m, 30 m"
        ),
        patches=_strip(
            (
                ("grass", "grass", 5.0),
                ("pebble", "pebble", 7.0),
                ("concrete", "concrete", 8.0),
                ("gravel", "gravel", 5.0),
                ("concrete2", "concrete", 5.0),
            )
        ),
    ),
    "teleop": Course(
        name="teleop",
        description=(
            "training course (not benchmarked): 4 hazardous 6 m patches per 36 m lap, pebble after "
            "gravel and after grass, short easy patches between"
        ),
        patches=_strip(
            (
                ("concrete", "concrete", 3.0),
                ("gravel", "gravel", 6.0),
                ("pebble", "pebble", 6.0),
                ("grass", "grass", 3.0),
                ("pebble2", "pebble", 6.0),
                ("concrete2", "concrete", 3.0),
                ("gravel2", "gravel", 6.0),
                ("grass2", "grass", 3.0),
            )
        ),
    ),
    "tune-pebble": Course(
        name="tune-pebble",
        description="tuning: 2 m concrete, one 6 m pebble patch, 1 m concrete (per-crossing hazard)",
        patches=_strip((("concrete", "concrete", 2.0), ("pebble", "pebble", 6.0), ("exit", "concrete", 1.0))),
        start_x_m=-0.5,
    ),
    "tune-gravel": Course(
        name="tune-gravel",
        description="tuning: 2 m concrete, one 6 m gravel patch, 1 m concrete (per-crossing hazard)",
        patches=_strip((("concrete", "concrete", 2.0), ("gravel", "gravel", 6.0), ("exit", "concrete", 1.0))),
        start_x_m=-0.5,
    ),
    "test": Course(
        name="test",
        description="short course for tests: concrete, grass, gravel, pebble, 1.5 m each",
        patches=_strip(
            (
                ("concrete", "concrete", 1.5),
                ("grass", "grass", 1.5),
                ("gravel", "gravel", 1.5),
                ("pebble", "pebble", 1.5),
            )
        ),
        start_x_m=-1.0,
    ),
}


def get_course(name: str) -> Course:
    """Look up a course by name.

    Raises:
        KeyError: unknown course (the message lists the known ones).
    """
    try:
        return COURSES[name]
    except KeyError:
        raise KeyError(f"unknown course {name!r}; known: {sorted(COURSES)}") from None


def list_courses() -> list[Course]:
    """All courses, in declaration order."""
    return list(COURSES.values())
