"""The hazard at run time: a model controller's predicted fall probability along what it drove."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from tests.runtime.test_controller import CAMERA, JOINTS, NS, FakeModel, FakeSensors

from panos.data.contexts import KMeans, trailing_contexts
from panos.hazard.model import HazardModel
from panos.hazard.online import FallOdometer, RunHazard
from panos.hazard.pace import Pace
from panos.runtime.controller import ModelController
from panos.runtime.protocols import LiveObservation
from panos.runtime.regulator import Regulator, RegulatorConfig

G0, SV = -9.0, 2.0  # log λ = G0 + SV·v in the one context


def _hazard() -> RunHazard:
    model = HazardModel(
        labels="falls+near-miss",
        clusters=1,
        near_a=[0.0],
        near_b=[0.0],
        near_c=[0.0],
        ell_mean=0.0,
        gamma0=G0,
        gamma1=0.0,
        delta=[0.0],
        slope_v=SV,
        slope_m=0.0,
        slope_m_k=[0.0],
        cov=[[0.0] * 5 for _ in range(5)],
        falls_fitted=1.0,
        near_misses_fitted=1.0,
        exposure_m=1.0,
    )
    kmeans = KMeans(mean=[0.0, 0.0], scale=[1.0, 1.0], components=[[1.0, 0.0]], norm=1.0, centroids=[[0.0]])
    return RunHazard(kmeans=kmeans, model=model, mode="falls+near-miss", fall_cost_s=1234.0)


class TwoTokenModel(FakeModel):
    """Two tokens per frame (a pooled std needs two)."""

    def encode_images(self, images: np.ndarray) -> np.ndarray:
        one = super().encode_images(images)
        return np.concatenate([one, one], axis=1)


def test_rate_is_the_model_posterior_mean() -> None:
    h = _hazard()
    assert h.rate(0, 0.7, 2.0) == pytest.approx(float(h.model.hazard(0, 0.7, 2.0)[0]))
    assert h.best_speed(0, 0.0) == pytest.approx(
        float(np.asarray(h.curve(0, 0.0)[0])[np.argmin(1 / h.curve(0, 0.0)[0] + 1234.0 * h.curve(0, 0.0)[1])])
    )


def test_controller_sums_the_hazard_over_the_frames_it_drove() -> None:
    model = TwoTokenModel()
    ctrl = ModelController(
        encoder=model,
        head=model,
        proprio_features=["a", "b"],
        sensors_factory=FakeSensors,
        regulator=Regulator(RegulatorConfig(caution=0.0)),
        fall_odometer=FallOdometer(_hazard()),
        fall_cost_s=1234.0,
    )
    ctrl.reset(None)
    out = []
    image = np.full((4, 4, 3), 102, np.uint8)
    for k in range(200):  # 4 s at 50 Hz, a frame every 5th step
        t = k * 0.02
        msgs = [(JOINTS, [9.0, 0.5], int(t * NS))] + ([(CAMERA, image, int(t * NS))] if k % 5 == 0 else [])
        out.append(ctrl.command(LiveObservation(t, int(t * NS), msgs)))
    # each frame's 0.1 s interval to the next, at the command in force when it came (no odometry
    # here: the command is the speed walked); the last frame's interval is still open
    commands = [0.0] + [out[5 * j - 1] for j in range(1, 40)]
    expected = sum(math.exp(G0 + SV * c) * c * 0.1 for c in commands[:39])
    assert ctrl.fall_odometer is not None
    assert ctrl.fall_odometer.expected_falls == pytest.approx(expected, rel=1e-9)
    assert ctrl.predicted_fall_prob == pytest.approx(-math.expm1(-expected), rel=1e-9)
    assert ctrl.fall_odometer.metres == pytest.approx(sum(c * 0.1 for c in commands[:39]))
    assert ctrl.fall_cost_s == 1234.0
    ctrl.reset(None)
    assert ctrl.predicted_fall_prob == 0.0


def test_a_controller_without_a_hazard_reports_none() -> None:
    model = FakeModel()
    ctrl = ModelController(
        encoder=model,
        head=model,
        proprio_features=["a", "b"],
        sensors_factory=FakeSensors,
        regulator=Regulator(RegulatorConfig()),
    )
    assert ctrl.predicted_fall_prob is None and ctrl.fall_cost_s is None


def _payload_hazard(slope_m: float = 0.5) -> RunHazard:
    """Like :func:`_hazard` with a payload slope: heavier is riskier."""
    h = _hazard()
    model = h.model.model_copy(update={"slope_m_k": [slope_m], "slope_m": slope_m})
    return RunHazard(kmeans=h.kmeans, model=model, mode=h.mode, fall_cost_s=h.fall_cost_s)


def test_priced_head_chooses_the_rule_speed_at_a_run_time_price() -> None:
    from panos.hazard.online import PricedHead

    h = _payload_hazard()
    model = TwoTokenModel()
    tokens = model.encode_images(np.full((4, 4, 3), 102, np.uint8))
    proprio = np.asarray([[0.5, 9.0]], np.float32)
    cheap = PricedHead(h, 100.0, head=model)
    dear = PricedHead(h, 1e5, head=model)
    s_cheap, conf = cheap.predict(tokens, proprio, payload_kg=0.0)
    s_dear, _ = dear.predict(tokens, proprio, payload_kg=0.0)
    # the rule on the live curve at the price given now, not the training price
    assert s_cheap[0] == pytest.approx(h.best_speed(0, 0.0, 100.0))
    assert s_dear[0] == pytest.approx(h.best_speed(0, 0.0, 1e5))
    assert s_dear[0] < s_cheap[0] and conf[0] == 1.0
    assert cheap.last_head_speed == pytest.approx(0.4 + 0.5, abs=1e-6)  # the head still reports
    # the payload is the level it was given (the tracker's mean since the load last changed: a
    # pick-up counts at once); the run mean of what it was given is still reported
    trained = PricedHead(h)  # the training price
    assert trained.fall_cost_s == 1234.0
    trained.predict(tokens, proprio, payload_kg=0.0)
    heavy, _ = trained.predict(tokens, proprio, payload_kg=4.0)
    assert trained.payload_run_mean_kg == pytest.approx(2.0)
    assert heavy[0] == pytest.approx(h.best_speed(0, 4.0)) and heavy[0] < h.best_speed(0, 0.0)
    # without a given level, the run mean of the head's own per-frame estimates
    blind = PricedHead(h, head=model)
    blind.predict(tokens, proprio)
    assert blind.payload_run_mean_kg == model.payload_estimate_kg
    trained.reset()
    assert trained.payload_run_mean_kg is None
    with pytest.raises(ValueError, match="positive"):
        PricedHead(h, -1.0)


def test_a_controller_driven_by_the_priced_head_follows_the_price() -> None:
    from panos.hazard.online import PricedHead

    h = _hazard()
    sent = {}
    for price in (100.0, 1e5):
        model = TwoTokenModel()
        ctrl = ModelController(
            encoder=model,
            head=PricedHead(h, price, head=model),
            proprio_features=["a", "b"],
            sensors_factory=FakeSensors,
            regulator=Regulator(RegulatorConfig(caution=0.0)),
        )
        ctrl.reset(None)
        image = np.full((4, 4, 3), 102, np.uint8)
        for k in range(400):
            t = k * 0.02
            msgs = [(JOINTS, [0.5, 9.0], int(t * NS))] + (
                [(CAMERA, image, int(t * NS))] if k % 5 == 0 else []
            )
            ctrl.command(LiveObservation(t, int(t * NS), msgs))
        sent[price] = ctrl.last_prediction[0]
    assert sent[100.0] == pytest.approx(h.best_speed(0, 0.0, 100.0))
    assert sent[1e5] == pytest.approx(h.best_speed(0, 0.0, 1e5)) and sent[1e5] < sent[100.0]


def test_the_run_price_comes_from_the_spec_then_the_report(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json

    from panos.hazard.online import run_fall_cost

    run = tmp_path / "run"
    run.mkdir()
    assert run_fall_cost(run) is None
    (run / "report.json").write_text(json.dumps({"hazard": {"fall_cost_s": 900.0}}))
    assert run_fall_cost(run) == 900.0  # a run trained before the spec carried it
    (run / "config.json").write_text(json.dumps({"fall_cost_s": 1500.0, "hazard": {"speed_step": 0.05}}))
    assert run_fall_cost(run) == 1500.0
    h = _hazard()
    (run / "hazard.json").write_text(
        json.dumps({"kmeans": h.kmeans.model_dump(), "models": {"falls+near-miss": h.model.model_dump()}})
    )
    loaded = RunHazard.from_run(run)
    assert loaded is not None and loaded.fall_cost_s == 1500.0
    at_run_time = RunHazard.from_run(run, fall_cost_s=50.0)
    assert at_run_time is not None and at_run_time.fall_cost_s == 50.0
    with pytest.raises(ValueError):
        RunHazard.from_run(run, fall_cost_s=0.0)


def test_a_price_per_payload_is_read_between_the_training_payloads() -> None:
    from panos.hazard.online import PricedHead
    from panos.hazard.speeds import price_at

    table = [(0.0, 100.0), (4.0, 10_000.0)]
    assert price_at(table, 2.0) == pytest.approx(1000.0)  # linear in log C
    assert price_at(table, -1.0) == pytest.approx(100.0) and price_at(table, 9.0) == pytest.approx(10_000.0)
    h = _hazard()
    h = RunHazard(kmeans=h.kmeans, model=h.model, mode=h.mode, fall_cost_s=1000.0, price_table=table)
    assert h.price(4.0) == pytest.approx(10_000.0)
    assert h.best_speed(0, 4.0) == pytest.approx(h.best_speed(0, 4.0, 10_000.0))
    assert h.best_speed(0, 0.0) == pytest.approx(h.best_speed(0, 0.0, 100.0))
    assert h.best_speed(0, 0.0) > h.best_speed(0, 4.0)  # the dearer fall under load is slower
    head = PricedHead(h)  # no price given: the run's own, per payload
    tokens = TwoTokenModel().encode_images(np.full((4, 4, 3), 102, np.uint8))
    heavy, _ = head.predict(tokens, np.zeros((1, 2)), payload_kg=4.0)
    assert heavy[0] == pytest.approx(h.best_speed(0, 4.0, 10_000.0))
    given = PricedHead(h, 100.0)  # a price given at run time holds at every payload
    assert given.predict(tokens, np.zeros((1, 2)), payload_kg=4.0)[0][0] == pytest.approx(
        h.best_speed(0, 4.0, 100.0)
    )


def test_a_run_hazard_travels_as_one_json_document() -> None:
    import json

    h = _payload_hazard()
    h = RunHazard(
        kmeans=h.kmeans, model=h.model, mode=h.mode, fall_cost_s=900.0, price_table=[(0.0, 50.0), (4.0, 5e3)]
    )
    back = RunHazard.from_json(json.loads(json.dumps(h.to_json())))
    assert back.price_table == h.price_table and back.fall_cost_s == 900.0 and back.mode == h.mode
    for m in (0.0, 2.0, 4.0):
        assert back.best_speed(0, m) == h.best_speed(0, m) and back.rate(0, 0.7, m) == h.rate(0, 0.7, m)
    # a hazard priced at the ground speed takes its pace along, and the robot side prices with it
    lagging = Pace(knots_mps=[0.3, 1.2], slopes=[1.0], base_mps=0.2, offset=[0.0], slope_shift=[0.0])
    paced = replace(h, model=h.model.model_copy(update={"pace": lagging}))
    back = RunHazard.from_json(json.loads(json.dumps(paced.to_json())))
    assert back.model.pace == lagging
    assert all(back.best_speed(0, m) == paced.best_speed(0, m) for m in (0.0, 2.0, 4.0))
    assert any(paced.best_speed(k, m) > h.best_speed(k, m) for k in range(1) for m in (0.0, 4.0))


def _two_contexts(lag_m: float) -> RunHazard:
    """Two contexts, by the sign of the tokens' mean; context 1 a thousand times as risky; fitted
    ``lag_m`` behind the frames."""
    model = _hazard().model.model_copy(
        update={
            "clusters": 2,
            "near_a": [0.0, 0.0],
            "near_b": [0.0, 0.0],
            "near_c": [0.0, 0.0],
            "delta": [0.0, math.log(1000.0)],
            "slope_v": 0.0,
            "slope_m_k": [0.0, 0.0],
            "cov": [[0.0] * 7 for _ in range(7)],
            "context_lag_m": lag_m,
        }
    )
    kmeans = KMeans(
        mean=[0.0, 0.0], scale=[1.0, 1.0], components=[[1.0, 0.0]], norm=1.0, centroids=[[-1.0], [1.0]]
    )
    return RunHazard(kmeans=kmeans, model=model, mode="m")


def test_the_odometer_prices_the_ground_under_the_feet_the_lag_behind_the_frame() -> None:
    safe, risky = np.full((2, 1), -1.0), np.full((2, 1), 1.0)
    lam0, lam1 = math.exp(G0), 1000.0 * math.exp(G0)

    def drive(lag_m: float) -> list[float]:
        odo, out = FallOdometer(_two_contexts(lag_m)), []
        # 10 frames a second at 1 m/s: 1 m of safe ground in view, then the risky ground comes into view
        for i in range(31):
            odo.frame(i * NS // 10, safe if i < 10 else risky, 1.0, 1.0, 0.0)
            out.append(odo.expected_falls)
        return out

    # (frame i's interval is the i-th difference; 0.95 m: clear of the frames' 0.1-m spacing)
    own, lagged = np.diff(drive(0.0)), np.diff(drive(0.95))
    # the frame's own context: the risky rate from the first risky frame's interval on
    assert own[:10] == pytest.approx(np.full(10, lam0 * 0.1))
    assert own[10:] == pytest.approx(np.full(20, lam1 * 0.1))
    # ~1 m behind: the feet reach the risky ground 10 frames (1 m) after it came into view
    assert lagged[:20] == pytest.approx(np.full(20, lam0 * 0.1))
    assert lagged[20:] == pytest.approx(np.full(10, lam1 * 0.1))


def test_the_odometer_and_training_agree_on_the_ground_along_any_walk() -> None:
    """The run time's trail of frames picks the context training fitted each row on
    (:func:`trailing_contexts`), through stops, repeated places and a first frame that is risky."""
    hazard = _two_contexts(0.7)
    rng = np.random.default_rng(5)
    n = 300
    contexts = (rng.random(n) < 0.3).astype(np.int64)
    contexts[0] = 1  # the first frame sees risky ground: the first 0.7 m are priced on it
    speeds = np.where(rng.random(n) < 0.15, 0.0, rng.choice([0.3, 0.5, 0.7, 1.0], n))  # stops, round speeds
    odo = FallOdometer(hazard)
    for _ in range(2):  # a second run after reset prices the same
        odo.reset()
        per_frame = []
        for i in range(n):
            before = odo.expected_falls
            odo.frame(i * NS // 10, np.full((2, 1), 1.0 if contexts[i] else -1.0), 1.0, float(speeds[i]), 0.0)
            per_frame.append(odo.expected_falls - before)
        # frame i's interval is added at frame i + 1: its rate tells the ground context used for it
        used = (np.asarray(per_frame[1:]) > 100 * math.exp(G0) * 0.01).astype(np.int64)
        moved = speeds[:-1] > 0
        walked = speeds * 0.1
        fitted = trailing_contexts(contexts, [np.arange(n)], walked, 0.7)
        np.testing.assert_array_equal(used[moved], fitted[:-1][moved])
        assert len(odo._trail) < 20  # bounded: one entry per place within the lag
