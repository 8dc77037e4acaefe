"""The model-driven speed controller: sensors → tokens + proprioception → head → regulator.

One object serves the simulator (``sim run --controller model:RUN_DIR``, through
:func:`panos.runtime.factory.make_model_controller`) and a robot (the ROS 2, Go2 and Spot adapters
feed it the same messages; :func:`panos.runtime.factory.make_bundle_controller` builds it from a
bundle). What it is given is typed in :mod:`panos.runtime.protocols`.
Per control call:

1. every new message goes into :class:`panos.data.online.OnlineSensors` (the very extractors ingest
   used, so the head sees what it was trained on);
2. when a new camera frame is there, it is encoded to visual tokens: synchronously in the simulator
   (camera rate, not control rate), or on a worker thread on a robot (``async_encode=True``) so that
   a slow backbone never delays the control loop, which then uses the newest finished tokens
   (:mod:`panos.runtime.tokens`);
3. the head runs at control rate on the latest tokens and the latest proprioception;
4. :class:`panos.runtime.regulator.Regulator` smooths, applies caution and passes the result through
   the safety guard, with the tokens' frame age and the proprioception's age as staleness inputs.
"""

from __future__ import annotations

import inspect
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from panos.runtime.payload_feed import PayloadFeed
from panos.runtime.protocols import Encoder, Head, Observation, PayloadWindow, Sensors
from panos.runtime.regulator import Regulator
from panos.runtime.tokens import FrameDecode, TokenWorker

if TYPE_CHECKING:
    from panos.hazard.online import FallOdometer

_NS = 1_000_000_000


class SensorMismatchError(RuntimeError):
    """The live sensors do not match the run's preset: topics never seen or no proprio vector.

    Attributes:
        missing: the topics (or streams) that are missing.
    """

    def __init__(self, message: str, missing: Sequence[str]) -> None:
        super().__init__(message)
        self.missing = list(missing)


def feature_index(trained: Sequence[str], names: Sequence[str], preset: str | None = None) -> np.ndarray:
    """Positions in ``names`` (the live sensors' features) of the ``trained`` proprio features.

    Raises:
        SensorMismatchError: some trained feature is missing (named, with the sensors' preset).
    """
    position = {n: i for i, n in enumerate(names)}
    missing = [f for f in trained if f not in position]
    if missing:
        trained_on = f" (preset {preset!r})" if preset else ""
        raise SensorMismatchError(
            f"the sensors{trained_on} lack {len(missing)} proprio feature(s) the model was trained "
            f"on: {missing[:8]}; run the model on the robot (preset) it was trained for",
            missing,
        )
    return np.array([position[f] for f in trained], dtype=np.intp)


@dataclass
class Decision:
    """One control step as the live view and the flight recorder show it.

    Attributes:
        t_s: time of the step.
        stamp_ns: its wall/sim clock stamp.
        sent_mps: the command sent.
        request_mps: the regulator's request before the guard (NaN: none).
        predicted_mps: the head's speed (NaN: no prediction).
        confidence: the head's confidence (NaN: none).
        slip: the newest slip of the sensors (NaN: unknown).
        payload_kg: the model's payload estimate, when it has one.
        intervention: the guard's reason at this step, or None.
        image_age_s: age of the tokens' frame (None: no tokens).
        proprio_age_s: age of the proprioception (None: missing).
    """

    t_s: float
    stamp_ns: int
    sent_mps: float
    request_mps: float
    predicted_mps: float
    confidence: float
    slip: float
    payload_kg: float | None
    intervention: str | None
    image_age_s: float | None
    proprio_age_s: float | None


class ModelController:
    """A :class:`panos.sim.controllers.SpeedController` driven by a trained head.

    Args:
        encoder: images → tokens.
        head: tokens + proprio → (speed, confidence).
        proprio_features: feature order the head expects.
        sensors_factory: builds a fresh sensor view per run (``OnlineSensors(preset)``).
        regulator: caution, smoothing and the safety guard.
        async_encode: encode on a worker thread (robots) instead of in the control call (sim).
        name: label for logs.
        payload_tracker: the run-time payload window (``SpeedPredictor.payload_tracker()``): updated
            once per camera frame with the proprio vector at the frame's stamp, its level (the
            mean of the 1-s estimates since the load last changed, as in training) is passed to a
            head whose ``predict`` takes ``payload_kg`` and to the fall odometer.
        fall_odometer: the run's own hazard along what it drives (``panos.hazard.online``); None:
            the run has no hazard model (``predicted_fall_prob`` is then None).
        fall_cost_s: the price of a fall (s) the head's targets were trained at (None: unknown).
        head_backend: what computes the head (``onnx``, ``torch``; None: not said), for the summary.
        head_fallback: why the head is not the one asked for (the ``auto`` head's export failed or
            missed parity, so torch runs), for the summary; None: it is.

    Attributes:
        payload_estimate_kg: the latest payload level, kg (None before the first frame or
            without an estimator); it is what ``payload_trace`` logs once per second.

    Raises:
        ValueError: the sensors do not provide every feature the head was trained on.
    """

    needs_camera = True

    def __init__(
        self,
        encoder: Encoder,
        head: Head,
        proprio_features: Sequence[str],
        sensors_factory: Callable[[], Sensors],
        regulator: Regulator,
        async_encode: bool = False,
        name: str = "model",
        payload_tracker: PayloadWindow | None = None,
        fall_odometer: FallOdometer | None = None,
        fall_cost_s: float | None = None,
        head_backend: str | None = None,
        head_fallback: str | None = None,
    ) -> None:
        self.encoder = encoder
        self.head = head
        self.proprio_features = list(proprio_features)
        self._sensors_factory = sensors_factory
        self.regulator = regulator
        self.async_encode = async_encode
        self.name = name
        self.sensors = sensors_factory()
        self._index = self._feature_index(self.sensors.feature_names)
        self._worker: TokenWorker | None = None
        self._tokens: tuple[int, np.ndarray] | None = None
        self._last_frame_ns: int | None = None
        self.last_prediction: tuple[float, float] = (math.nan, math.nan)
        self.frames_encoded = 0
        self._pred_sums = np.zeros(4)  # Σ speed, Σ confidence, Σ request, count (finite steps)
        self.startup_check_s: float | None = 1.0
        """In the simulator: after this much run time the sensors must match the preset (else
        :class:`SensorMismatchError`); None disables the check (a robot loop checks before starting)."""
        self.warn_after_s = 3.0
        """Sensors missing for longer than this are reported on the console (once per outage)."""
        self.warn: Callable[[str], None] = lambda text: print(text, file=sys.stderr, flush=True)
        self.last_decision: Decision | None = None
        self.last_image: np.ndarray | None = None
        """The frame behind the newest tokens (for the live view)."""
        self._seen: set[str] = set()
        self._wanted = self._topic_set()
        self._x = np.zeros((1, len(self._index)), dtype=np.float32)
        self._t_start: float | None = None
        self._stale_since: float | None = None
        self._warned = False
        self._checked = False

        self.payload_tracker = payload_tracker
        self.payload = PayloadFeed(payload_tracker, self._index)
        """The tracker fed at camera frames: the level, its log (:mod:`panos.runtime.payload_feed`)."""
        self.fall_odometer = fall_odometer
        self.fall_cost_s = fall_cost_s
        """The price of a fall (s) behind the head's targets (a run's ``metrics.json`` key)."""
        self._hazard_frame_ns: int | None = None
        self.head_backend = head_backend
        self.head_fallback = head_fallback
        try:
            self._head_takes_payload = "payload_kg" in inspect.signature(head.predict).parameters
        except (TypeError, ValueError):
            self._head_takes_payload = False

    @property
    def topics(self) -> frozenset[str] | None:
        """The topics this controller reads (None: every message); the simulator sends only these."""
        return None if self._wanted is None else frozenset(self._wanted)

    def _topic_set(self) -> set[str] | None:
        """Topics the sensor view reads (None: unknown, every message is pushed)."""
        topics = getattr(self.sensors, "topics", None)
        return None if topics is None else set(topics)

    def _feature_index(self, names: Sequence[str]) -> np.ndarray:
        preset = getattr(getattr(self.sensors, "preset", None), "name", None)
        return feature_index(self.proprio_features, names, preset)

    @property
    def caution(self) -> float:
        """The regulator's caution."""
        return self.regulator.config.caution

    def reset(self, course: object = None) -> None:
        """Start a run: fresh sensor view, no tokens, regulator filters and command reset."""
        del course  # the model sees the terrain only through the camera
        self.sensors = self._sensors_factory()
        self._wanted = self._topic_set()
        self._tokens = None
        self._last_frame_ns = None
        self.last_prediction = (math.nan, math.nan)
        self._pred_sums = np.zeros(4)
        self._seen = set()
        self._t_start = None
        self._stale_since = None
        self._warned = False
        self._checked = False
        self.last_decision = None
        self.payload.reset()
        if self.fall_odometer is not None:
            self.fall_odometer.reset()
        self._hazard_frame_ns = None
        head_reset = getattr(self.head, "reset", None)  # a head with a run state (the priced rule)
        if callable(head_reset):
            head_reset()
        self.regulator.reset()
        if self.async_encode and self._worker is None:
            self._worker = TokenWorker(self.encoder)

    def _raw_frame(self, now_ns: int) -> tuple[int, Any] | None:
        """Newest undecoded camera message at or before ``now_ns`` within the camera's tolerance
        (``OnlineSensors`` only; None when the view keeps no raw frames)."""
        frames = getattr(self.sensors, "_frames", None)
        spec = getattr(self.sensors, "camera_spec", None)
        if frames is None or spec is None:
            return None
        for stamp, msg in reversed(frames):
            if stamp <= now_ns:
                return (stamp, msg) if now_ns - stamp <= spec.tolerance_s * _NS else None
        return None

    def _update_tokens(self, now_ns: int) -> None:
        if self._worker is not None and hasattr(self.sensors, "_frames"):
            # Robot: even the JPEG decode and resize happen on the worker thread.
            raw = self._raw_frame(now_ns)
            if raw is None or raw[0] == self._last_frame_ns:
                return
            self._last_frame_ns = raw[0]
            self.frames_encoded += 1
            size = int(getattr(self.sensors, "image_size", 224))
            self._worker.submit(raw[0], FrameDecode(raw[1], size))
            self._update_payload(raw[0])
            return
        image, age = self.sensors.image(now_ns)
        if image is None or not math.isfinite(age):
            return
        frame_ns = now_ns - round(age * _NS)
        if self._last_frame_ns is not None and abs(frame_ns - self._last_frame_ns) < 1_000_000:
            return  # same frame as last time (ages are rounded to the ns; allow 1 ms)
        self._last_frame_ns = frame_ns
        self.frames_encoded += 1
        self.last_image = image
        self._update_payload(frame_ns)
        if self._worker is not None:
            self._worker.submit(frame_ns, image)
        else:
            self._tokens = (frame_ns, self.encoder.encode_images(image)[0])

    def _update_payload(self, frame_ns: int) -> None:
        self.payload.queue(frame_ns)

    def command(self, obs: Observation) -> float:
        """Forward-speed command for this control step (m/s)."""
        seen = self._seen
        wanted = self._wanted
        push = self.sensors.push
        for topic, msg, stamp in obs.messages:
            if wanted is None or topic in wanted:  # the simulator's IMUs etc. never reach the extractors
                seen.add(topic)
                push(topic, msg, stamp)
        now = int(obs.stamp_ns)
        t_s = float(obs.t_s)
        if self._t_start is None:
            self._t_start = t_s
        if (
            not self._checked
            and self.startup_check_s is not None
            and t_s - self._t_start >= self.startup_check_s
        ):
            self._checked = True
            self.check_sensors(now)
        self._update_tokens(now)
        self.payload.drain(self.sensors, now)
        if self._worker is not None:
            self._tokens = self._worker.latest()
            if self._worker.last_image is not None:
                self.last_image = self._worker.last_image
        if (
            self.fall_odometer is not None
            and self._tokens is not None
            and self._tokens[0] != self._hazard_frame_ns
        ):
            self._count_hazard(*self._tokens)
        proprio, proprio_age = self.sensors.proprio(now)
        speed: float | None = None
        conf: float | None = None
        image_age: float | None = None
        if self._tokens is not None:
            image_age = (now - self._tokens[0]) / _NS
        if self._tokens is not None and proprio is not None:
            x = self._x
            np.take(np.asarray(proprio, dtype=np.float32), self._index, out=x[0])  # no per-step allocation
            if np.isfinite(x).all():
                if self._head_takes_payload and self.payload_estimate_kg is not None:
                    s, c = self.head.predict(  # type: ignore[call-arg]
                        self._tokens[1][None], x, payload_kg=self.payload_estimate_kg
                    )
                else:
                    s, c = self.head.predict(self._tokens[1][None], x)
                speed, conf = float(np.asarray(s).reshape(-1)[0]), float(np.asarray(c).reshape(-1)[0])
            else:
                speed = math.nan  # NaN inputs: the guard's NaN path, logged as such
            self.last_prediction = (math.nan if speed is None else speed, math.nan if conf is None else conf)
        sent = self.regulator.step(
            float(obs.t_s),
            speed,
            conf,
            image_age,
            proprio_age if proprio is not None else None,
        )
        request = self.regulator.last_request_mps
        if speed is not None and conf is not None and math.isfinite(speed + conf + request):
            self._pred_sums += (speed, conf, request, 1.0)
        guard = self.regulator.guard
        intervention = guard.log[-1].reason if guard.log and guard.log[-1].t_s == t_s else None
        self._watch_staleness(t_s, intervention)
        self.last_decision = Decision(
            t_s=t_s,
            stamp_ns=now,
            sent_mps=sent,
            request_mps=request,
            predicted_mps=math.nan if speed is None else speed,
            confidence=math.nan if conf is None else conf,
            slip=self._slip(),
            payload_kg=self._payload(),
            intervention=intervention,
            image_age_s=image_age,
            proprio_age_s=proprio_age if proprio is not None else None,
        )
        return sent

    def _slip(self) -> float:
        src = getattr(self.sensors, "_slip_src", None)
        if src is None:
            return math.nan
        newest = src[0].buffer.newest()
        return math.nan if newest is None else float(newest[src[1]])

    def _payload(self) -> float | None:
        """The head's payload estimate (kg) behind its latest prediction, when it has one."""
        value = self.head.payload_estimate_kg
        return float(value) if value is not None and math.isfinite(value) else None

    def _watch_staleness(self, t_s: float, intervention: str | None) -> None:
        """Report on the console when the sensors stay missing for longer than ``warn_after_s``."""
        if intervention not in ("image_stale", "proprio_stale", "no_prediction"):
            if self._warned and self._stale_since is not None:
                self.warn(f"panos: sensors back after {t_s - self._stale_since:.1f} s")
            self._stale_since, self._warned = None, False
            return
        if self._stale_since is None:
            self._stale_since = t_s
        elif not self._warned and t_s - self._stale_since > self.warn_after_s:
            self._warned = True
            missing = ", ".join(self.missing_topics()) or "none (samples too old)"
            self.warn(
                f"panos: warning: sensors missing for {t_s - self._stale_since:.1f} s ({intervention}; "
                f"topics without data: {missing}); holding at most the fallback "
                f"{self.regulator.config.limits.fallback_mps:g} m/s"
            )

    def required_topics(self) -> list[str]:
        """Topics the run's preset needs: the camera and every required aligned stream."""
        preset = getattr(self.sensors, "preset", None)
        if preset is None:
            return []
        out = [preset.streams["camera"].topic]
        for spec in preset.aligned_streams().values():
            if spec.required and spec.topic not in out:
                out.append(spec.topic)
        return out

    def missing_topics(self, seen: Sequence[str] | set[str] | None = None) -> list[str]:
        """Required topics with no message so far (``seen``: topics seen elsewhere, e.g. a link)."""
        have = self._seen if seen is None else set(seen) | self._seen
        return [t for t in self.required_topics() if t not in have]

    def check_sensors(self, now_ns: int, seen: Sequence[str] | set[str] | None = None) -> None:
        """Refuse to drive unless the live topics match the run's preset and the proprio vector builds.

        Raises:
            SensorMismatchError: naming the missing topics (or the stream that keeps the proprio
                vector from being built).
        """
        preset = getattr(self.sensors, "preset", None)
        if preset is None:
            return
        missing = self.missing_topics(seen)
        if missing:
            raise SensorMismatchError(
                f"the model was trained on preset {preset.name!r}, but no message arrived on "
                f"{len(missing)} of its topics: {', '.join(missing)} (check the robot's topics, or "
                "retrain on this robot's preset)",
                missing,
            )
        proprio, _ = self.sensors.proprio(now_ns)
        if proprio is None:
            counts: dict[str, int] = getattr(self.sensors, "stream_counts", dict)()
            empty = [name for name, n in counts.items() if not n]
            raise SensorMismatchError(
                f"the proprio vector of preset {preset.name!r} cannot be built from the live messages "
                f"(streams without a usable sample: {', '.join(empty) or 'all samples stale'})",
                empty,
            )

    def summary(self) -> dict[str, Any]:
        """Interventions, settings and counters of the current/last run (JSON-ready)."""
        n = max(self._pred_sums[3], 1.0)
        return {
            **self.regulator.summary(),
            "mean_predicted_mps": float(self._pred_sums[0] / n) if self._pred_sums[3] else None,
            "mean_confidence": float(self._pred_sums[1] / n) if self._pred_sums[3] else None,
            "mean_request_mps": float(self._pred_sums[2] / n) if self._pred_sums[3] else None,
            "frames_encoded": self.frames_encoded,
            # which head ran: a silent fall-back to torch would only show as a slower run
            "head": self.head_backend,
            "head_fallback": self.head_fallback,
            **self.payload.summary(),
            "interventions_log": [i.as_dict() for i in list(self.regulator.guard.log)[-2000:]],
        }

    def _count_hazard(self, frame_ns: int, tokens: np.ndarray) -> None:
        """A new frame for the fall odometer: its context, the command in force, the odometry speed
        at the frame (the rows' exposure in training; the command when odometry is not there)."""
        assert self.fall_odometer is not None
        self._hazard_frame_ns = frame_ns
        # the command in force: the one sent on the previous step (none yet: standing)
        command = self.last_decision.sent_mps if self.last_decision is not None else 0.0
        v_applied = math.nan
        row = getattr(self.sensors, "row", None)
        if callable(row):
            got = row(frame_ns)
            v_applied = float(getattr(got, "v_applied", math.nan))
        if not math.isfinite(v_applied):
            v_applied = command
        # the level, not the run mean: after a pick-up the odometer prices the new load
        self.fall_odometer.frame(frame_ns, tokens, command, v_applied, self.payload_estimate_kg)

    @property
    def predicted_fall_prob(self) -> float | None:
        """Probability of a fall over the current/last run from the run's own hazard model, along
        the path and speeds it drove (None without a hazard model)."""
        return None if self.fall_odometer is None else self.fall_odometer.fall_probability

    @property
    def payload_estimate_kg(self) -> float | None:
        """The latest payload level, kg (None before the first frame or without an estimator)."""
        return self.payload.estimate_kg

    @property
    def payload_trace(self) -> list[tuple[float, float]]:
        """The level once per second of sensor time: (frame stamp s, kg)."""
        return self.payload.trace

    @property
    def payload_changes_s(self) -> list[float]:
        """Sensor-time stamps (s) at which the tracker found a change of the load this run."""
        return self.payload.changes_s

    @property
    def payload_estimate_run_mean_kg(self) -> float | None:
        """Mean of the 1-s window estimates of the current/last run (None without an estimator)."""
        return self.payload.run_mean_kg

    def __repr__(self) -> str:  # the simulator records repr(controller) as the run's spec
        return self.name

    def close(self) -> None:
        """Stop the encoder thread, if any."""
        if self._worker is not None:
            self._worker.close()
            self._worker = None
