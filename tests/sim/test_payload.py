"""A load that changes on the way: parsing, the ramp, the physics it changes, the figures it adds."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from panos.sim.payload import PAYLOAD_BODY, parse_payload_change, schedule_of
from panos.sim.report import RunTrace, payload_follow_s
from panos.sim.session import SessionConfig, SimSession
from panos.sim.world import WorldConfig, world_for_run


def test_parse_payload_change() -> None:
    assert parse_payload_change("9:3") == parse_payload_change(" 9.0 : 3 ")
    change = parse_payload_change("9:3")
    assert (change.x_m, change.kg) == (9.0, 3.0)
    for bad in ("9", "9:x", "nan:1", "9:6", "9:-1"):
        with pytest.raises(ValueError, match="payload change"):
            parse_payload_change(bad)
    assert schedule_of([(9.0, 0.0), (3.0, 2.0)]) == ((3.0, 2.0), (9.0, 0.0))


def test_world_for_run_takes_the_walks_schedule_or_keeps_the_worlds() -> None:
    base = WorldConfig(course="mixed", payload_kg=1.0, seed=3, payload_schedule=((5.0, 2.0),), visual=True)
    walk = world_for_run(base, "test", 4.5, 7, [(9.0, 0.0), (2.0, 3.0)])
    assert (walk.course, walk.payload_kg, walk.seed, walk.visual) == ("test", 4.5, 7, True)
    assert walk.payload_schedule == ((2.0, 3.0), (9.0, 0.0))
    assert world_for_run(base, "test", 0.0, 1).payload_schedule == ((5.0, 2.0),)
    assert world_for_run(None, "test", 0.0, 1) == WorldConfig(course="test", seed=1)
    with pytest.raises(ValueError, match="payload change"):
        world_for_run(None, "test", 0.0, 1, [(9.0, 7.0)])


def test_pickup_ramps_the_mass_and_the_robot_carries_it() -> None:
    cfg = WorldConfig(course="test", payload_kg=0.0, seed=1, payload_schedule=((0.0, 3.0),))
    session = SimSession(SessionConfig(world=cfg, messages=True))
    session.reset(-1.0, 0.0, 0.0, np.random.default_rng(1))
    model, body = session.world.model, session.world.model.body(PAYLOAD_BODY).id
    geom = model.geom("payload_geom").id
    assert model.body_mass[body] == 0.0 and model.geom_contype[geom] == 0
    knee_before, knee_after, masses, vz, events = [], [], [], [], []
    for _ in range(250):
        out = session.tick(0.5, 0.0, session.steering())
        masses.append(out.payload_kg)
        vz.append(abs(float(out.v_body[2])))
        knees = np.abs(session.robot.applied[2::3]).mean()
        (knee_before if out.payload_kg == 0.0 else knee_after).append(knees)
        events += [json.loads(m.data) for t, m, _ in out.messages if t == "/sim/events"]
    session.close()
    change = [e for e in events if e["event"] == "payload_change"]
    assert len(change) == 1 and change[0]["to_kg"] == 3.0 and change[0]["x_m"] >= 0.0
    ramp = [m for m in masses if 0.0 < m < 3.0]
    assert len(ramp) == round(change[0]["ramp_s"] / session.control_dt) - 1  # a linear ramp
    assert np.all(np.diff(masses) >= 0) and masses[-1] == 3.0
    assert model.body_mass[body] == 3.0 and model.geom_contype[geom] == 1
    first = next(i for i, m in enumerate(masses) if m > 0.0)
    walking = max(vz[50:first])  # after the drop onto the ground at the reset
    assert max(vz[first : first + 50]) < walking + 0.1  # the load did not launch the robot
    assert np.mean(knee_after[-100:]) > np.mean(knee_before[:100]) + 0.5  # the legs carry it


def test_a_fall_reset_carries_the_load_of_its_place() -> None:
    cfg = WorldConfig(course="test", payload_kg=4.0, seed=1, payload_schedule=((1.0, 0.0),))
    session = SimSession(SessionConfig(world=cfg, messages=False))
    session.reset(2.0, 0.0, 0.0, np.random.default_rng(1))
    assert session.payload.mass_kg == 0.0
    session.reset(-1.0, 0.0, 0.0, np.random.default_rng(1))
    assert session.payload.mass_kg == 4.0
    session.close()


def test_follow_time_is_when_the_estimate_stays_close() -> None:
    trace = RunTrace.empty()
    trace.t = [0.1 * i for i in range(100)]
    est = [0.0] * 30 + [2.0] * 10 + [3.2] * 5 + [1.0] * 5 + [2.8] * 50  # settles at t = 5.0
    trace.payload_estimate = est
    for key in ("x", "y", "cmd", "target", "speed", "slip", "jerk", "payload"):
        setattr(trace, key, [0.0] * 100)
    assert payload_follow_s(trace, 3.0, 3.0) == pytest.approx(2.0)
    assert payload_follow_s(trace, 3.0, 0.0) is None  # never back near 0 kg
    assert payload_follow_s(trace, 3.0, 3.0, until_t_s=4.4) == pytest.approx(1.0)  # close at 4.0 until then
    assert payload_follow_s(trace, 3.0, 3.0, until_t_s=4.7) is None  # off again before the next change
    trace.payload_estimate = [float("nan")] * 100
    assert payload_follow_s(trace, 3.0, 3.0) is None


def test_run_course_records_the_schedule(tmp_path: Path) -> None:
    from panos.sim.runner import run_course

    metrics = run_course(
        "test", 0.0, "constant:0.5", 3, out_dir=tmp_path, payload_schedule=[(1.0, 2.5)], plot=False
    )
    assert metrics["payload_schedule"] == [[1.0, 2.5]]
    (change,) = metrics["payload_changes"]
    assert change["to_kg"] == 2.5 and change["from_kg"] == 0.0
    assert metrics["payload_follow_s"] is None  # a constant controller estimates nothing
    rows = list(csv.DictReader((tmp_path / "timeseries.csv").open()))
    assert rows[0]["payload_kg"] == "0" and rows[-1]["payload_kg"] == "2.5"
    assert all(r["payload_estimate_kg"] == "" for r in rows)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["payload_schedule"] == [[1.0, 2.5]]


def test_cli_refuses_a_bad_payload_change(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from panos.cli import app

    result = CliRunner().invoke(
        app,
        ["sim", "run", "--out", str(tmp_path / "r"), "--controller", "constant:0.5", "--payload-change", "9"],
    )
    assert result.exit_code != 0 and "--payload-change" in result.output
