"""Courses, terrain layout and world construction (no stepping)."""

from __future__ import annotations

import numpy as np
import pytest

from panos.sim.courses import COURSES, get_course
from panos.sim.terrain import GROUND_PRIORITY, TERRAINS
from panos.sim.world import WorldConfig, build_world


def test_mixed_layout_is_queryable() -> None:
    course = get_course("mixed")
    assert [p.terrain for p in course.patches] == ["concrete", "grass", "gravel", "pebble", "concrete"]
    assert [p.length_m for p in course.patches] == [6.0] * 5
    assert course.length_m == 30.0
    assert course.patches[2].x_start == 12.0 and course.patches[2].x_end == 18.0
    assert len({p.name for p in course.patches}) == 5
    assert get_course("flat").patches[0].terrain == "concrete"
    with pytest.raises(KeyError, match="known"):
        get_course("nope")


def test_patches_are_consecutive() -> None:
    for course in COURSES.values():
        assert course.patches[0].x_start == 0.0
        for a, b in zip(course.patches, course.patches[1:], strict=False):
            assert a.x_end == b.x_start
        assert course.patch_at(-1.0) is course.patches[0]
        assert course.patch_at(course.length_m + 1) is course.patches[-1]


def test_terrains_differ_in_contact_and_looks() -> None:
    frictions = {t.friction for t in TERRAINS.values()}
    looks = {t.look.rgb1 for t in TERRAINS.values()}
    assert len(frictions) == len(TERRAINS) and len(looks) == len(TERRAINS)


def test_same_seed_same_world_and_ground_priority() -> None:
    a = build_world(WorldConfig(course="mixed", seed=3))
    b = build_world(WorldConfig(course="mixed", seed=3))
    c = build_world(WorldConfig(course="mixed", seed=4))
    assert a.n_stones == b.n_stones
    np.testing.assert_array_equal(a.model.geom_pos, b.model.geom_pos)
    assert a.n_stones != c.n_stones or not np.array_equal(a.model.geom_pos, c.model.geom_pos)
    m = a.model
    terrain = np.nonzero(a.geom_is_terrain)[0]
    # ground geoms outrank the feet, so their friction/solref govern every foot contact
    assert (m.geom_priority[terrain] == GROUND_PRIORITY).all()
    assert (m.geom_priority[a.feet_geoms] < GROUND_PRIORITY).all()
    course = get_course("mixed")
    for gid in terrain:
        patch = course.patches[a.geom_patch[gid]]
        assert m.geom_friction[gid, 0] == pytest.approx(TERRAINS[patch.terrain].friction)


def test_payload_mass_and_limits() -> None:
    bare = build_world(WorldConfig(course="test", payload_kg=0.0))
    loaded = build_world(WorldConfig(course="test", payload_kg=4.0, payload_xy_m=(0.05, 0.0)))
    trunk = bare.trunk_body
    assert loaded.model.body_subtreemass[trunk] - bare.model.body_subtreemass[trunk] == pytest.approx(4.0)
    assert loaded.model.body("payload").pos[0] == pytest.approx(0.05)
    with pytest.raises(ValueError):
        build_world(WorldConfig(course="test", payload_kg=6.0))


def test_second_layout_reorders_the_same_terrains() -> None:
    a, b = get_course("mixed"), get_course("mixed-b")
    assert sorted(p.terrain for p in a.patches) == sorted(p.terrain for p in b.patches)
    assert [p.terrain for p in a.patches] != [p.terrain for p in b.patches]
    assert [p.length_m for p in a.patches] != [p.length_m for p in b.patches]
    assert b.length_m == 30.0 and b.patches[-1].terrain != "pebble"
    assert len({p.name for p in b.patches}) == len(b.patches)
    teleop = get_course("teleop")
    hard = [p for p in teleop.patches if p.terrain in ("gravel", "pebble")]
    assert len(hard) == 4 and all(p.length_m == 6.0 for p in hard)


def test_cap_height_ratio_clips_without_redrawing() -> None:
    from dataclasses import replace

    from panos.sim.terrain import make_stones

    spec = replace(TERRAINS["pebble"].stones, max_height_ratio=None)
    assert spec is not None and TERRAINS["pebble"].stones is not None
    free = make_stones(spec, 0.0, 6.0, 0.7, np.random.default_rng(0))
    clipped = make_stones(TERRAINS["pebble"].stones, 0.0, 6.0, 0.7, np.random.default_rng(0))
    ratio = TERRAINS["pebble"].stones.max_height_ratio
    assert ratio is not None
    np.testing.assert_array_equal(free.x, clipped.x)
    np.testing.assert_array_equal(free.a, clipped.a)
    assert (clipped.h <= ratio * clipped.a + 1e-12).all() and (clipped.h < free.h).any()
    assert (clipped.r >= clipped.h).all()  # no cap is more than a hemisphere


def test_visual_world_draws_caps_as_meshes_without_changing_physics() -> None:
    from panos.sim.session import SessionConfig, SimSession

    world = build_world(WorldConfig(course="test", seed=2, visual=True))
    m = world.model
    assert len(world.cap_geoms) >= 3 and world.cap_x.shape == (len(world.cap_geoms), 2)
    assert (m.geom_contype[world.cap_geoms] == 0).all() and (m.geom_conaffinity[world.cap_geoms] == 0).all()
    assert (m.geom_group[world.stone_geoms] == 3).all()
    qpos = []
    for visual in (False, True):
        s = SimSession(SessionConfig(world=WorldConfig(course="test", payload_kg=1.0, seed=2, visual=visual)))
        s.reset(-1.0, 0.0, 0.0, np.random.default_rng(0))
        for _ in range(100):
            s.tick(0.8, 0.0, s.steering())
        qpos.append(s.robot.data.qpos.copy())
        s.close()
    np.testing.assert_array_equal(qpos[0], qpos[1])
