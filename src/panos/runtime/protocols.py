"""What flows into the model controller: its head, encoder, payload window, sensors and observations.

Structural types only (no implementation is imported): ``SpeedPredictor`` (torch), the bundle
(:mod:`panos.runtime.bundle`) and :class:`~panos.runtime.onnx_head.OnnxHead` are heads and encoders,
``panos.data.online.OnlineSensors`` the sensors, ``panos.sim.controllers.ControlObservation`` and
:class:`LiveObservation` (built by the robot adapters) the observations.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


class Head(Protocol):
    """What the controller needs from a trained head (``SpeedPredictor``, the bundle's graphs or
    :class:`panos.runtime.onnx_head.OnnxHead`).

    A head whose ``predict`` also takes ``payload_kg`` is given the controller's windowed payload
    estimate.
    """

    @property
    def payload_estimate_kg(self) -> float | None:
        """The payload estimate (kg) behind its latest ``predict`` (None: it has none); only read,
        so a plain attribute or a property (the bundle's, the priced rule's) will do."""

    def predict(self, tokens: np.ndarray, proprio: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class PayloadWindow(Protocol):
    """The run-time payload window (``panos.model.payload.PayloadTracker``)."""

    def reset(self) -> None: ...

    def update(self, stamp_ns: int, proprio: np.ndarray) -> float: ...

    @property
    def run_mean_kg(self) -> float | None: ...


class Encoder(Protocol):
    """Image → tokens (``SpeedPredictor.encode_images``)."""

    def encode_images(self, images: np.ndarray) -> np.ndarray: ...


class Sensors(Protocol):
    """The online sensor view (``panos.data.online.OnlineSensors``)."""

    feature_names: list[str]

    def push(self, topic: str, msg: Any, stamp_ns: int) -> None: ...

    def proprio(self, now_ns: int) -> tuple[np.ndarray | None, float]: ...

    def image(self, now_ns: int) -> tuple[np.ndarray | None, float]: ...


class Observation(Protocol):
    """The fields of ``panos.sim.controllers.ControlObservation`` the controller reads."""

    @property
    def t_s(self) -> float: ...

    @property
    def stamp_ns(self) -> int: ...

    @property
    def messages(self) -> Sequence[tuple[str, Any, int]]: ...


@dataclass
class LiveObservation:
    """An :class:`Observation` built by a robot adapter from the messages it received."""

    t_s: float
    stamp_ns: int
    messages: list[tuple[str, Any, int]] = field(default_factory=list)
    x_m: float = 0.0
    """Progress along a course; unknown on a robot (only privileged sim controllers read it)."""
