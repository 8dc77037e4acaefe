"""Live view and flight recorder: every decision streamed to Foxglove and written to MCAP.

Channels (Foxglove's own schemas where one exists, JSON otherwise):

- ``/panos/camera`` (``foxglove.CompressedImage``, JPEG): the frame behind the newest visual tokens
  with the head's pointer attention over it (red, brighter = more weight), once per frame;
- ``/panos/decision`` (JSON): per control step the command sent, the regulator's request, the
  predicted speed, the confidence, the slip, the payload estimate when the model has one, the
  guard's intervention (or null) and the ages of image and proprioception;
- ``/panos/intervention`` (JSON): the steps at which the safety guard overrode the request.

:class:`DecisionView` serves them on a WebSocket (``foxglove-sdk``, ``127.0.0.1``; open
``ws://127.0.0.1:PORT`` in Foxglove) and/or records them (``--record FILE.mcap``) for ``panos run``
and ``panos sim run`` alike. Needs the ``view`` extra.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from panos.runtime.extras import require

DECISION_TOPIC = "/panos/decision"
CAMERA_TOPIC = "/panos/camera"
INTERVENTION_TOPIC = "/panos/intervention"

_DECISION_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "t_s": {"type": "number"},
        "sent_mps": {"type": "number"},
        "request_mps": {"type": ["number", "null"]},
        "predicted_mps": {"type": ["number", "null"]},
        "confidence": {"type": ["number", "null"]},
        "slip": {"type": ["number", "null"]},
        "payload_kg": {"type": ["number", "null"]},
        "intervention": {"type": ["string", "null"]},
        "image_age_s": {"type": ["number", "null"]},
        "proprio_age_s": {"type": ["number", "null"]},
    },
}


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def attention_overlay(image: np.ndarray, attention: np.ndarray | None) -> np.ndarray:
    """``image`` (H, W, 3) uint8 with a square token grid's attention blended in red."""
    if attention is None or attention.size == 0:
        return image
    grid = round(math.sqrt(attention.size))
    if grid * grid != attention.size:
        return image
    a = attention.reshape(grid, grid).astype(np.float32)
    a = a / max(float(a.max()), 1e-9)
    h, w = image.shape[:2]
    rows = np.minimum((np.arange(h) * grid) // h, grid - 1)
    cols = np.minimum((np.arange(w) * grid) // w, grid - 1)
    heat = a[rows][:, cols][..., None]
    red = np.zeros_like(image, dtype=np.float32)
    red[..., 0] = 255.0
    out = image.astype(np.float32) * (1.0 - 0.5 * heat) + red * 0.5 * heat
    return np.clip(out, 0, 255).astype(np.uint8)


def head_attention(controller: Any) -> np.ndarray | None:
    """The pointer attention (n_v,) of a torch-backed controller at its newest tokens, or None."""
    tokens = getattr(controller, "_tokens", None)
    encoder = getattr(controller, "encoder", None)
    model = getattr(getattr(encoder, "head", None), "model", None)
    if tokens is None or model is None:
        return None
    sensors = controller.sensors
    try:
        import torch

        proprio, _ = sensors.proprio(int(controller.last_decision.stamp_ns))
        if proprio is None:
            return None
        x = np.asarray(proprio, dtype=np.float32)[controller._index]
        if not np.isfinite(x).all():
            return None
        with torch.inference_mode():
            out = model(torch.as_tensor(tokens[1][None]).float(), torch.as_tensor(x[None]))
        return out.attention[0].cpu().numpy()
    except Exception:  # the view must never stop the control loop
        return None


class DecisionView:
    """Foxglove live server and/or MCAP recorder of the controller's decisions.

    Args:
        record: MCAP file to write (None: no recording).
        live: serve the channels on a WebSocket.
        host: server address (loopback by default).
        port: server port (0: any free port).
    """

    def __init__(
        self, record: str | Path | None = None, live: bool = True, host: str = "127.0.0.1", port: int = 8765
    ) -> None:
        foxglove = require("foxglove", "view")
        from foxglove.messages import CompressedImage, Timestamp

        self._CompressedImage, self._Timestamp = CompressedImage, Timestamp
        self.context = foxglove.Context()
        self.path = Path(record) if record else None
        self._mcap = (
            foxglove.open_mcap(str(self.path), allow_overwrite=True, context=self.context)
            if self.path
            else None
        )
        self.server = foxglove.start_server(host=host, port=port, context=self.context) if live else None
        schema = foxglove.Schema(
            name="panos.Decision", encoding="jsonschema", data=json.dumps(_DECISION_SCHEMA).encode()
        )
        self._decision = foxglove.Channel(
            DECISION_TOPIC, schema=schema, message_encoding="json", context=self.context
        )
        self._intervention = foxglove.Channel(
            INTERVENTION_TOPIC, schema=schema, message_encoding="json", context=self.context
        )
        from foxglove.channels import CompressedImageChannel

        self._camera = CompressedImageChannel(CAMERA_TOPIC, context=self.context)
        self._frames_seen = -1
        self.decisions = 0
        self.frames = 0

    @property
    def port(self) -> int | None:
        """The WebSocket port actually bound (None without a live server)."""
        return None if self.server is None else int(self.server.port)

    def record(self, controller: Any) -> None:
        """Publish the controller's newest decision (and the frame, when a new one was encoded)."""
        d = getattr(controller, "last_decision", None)
        if d is None:
            return
        payload = {
            "t_s": float(d.t_s),
            "sent_mps": float(d.sent_mps),
            "request_mps": _num(d.request_mps),
            "predicted_mps": _num(d.predicted_mps),
            "confidence": _num(d.confidence),
            "slip": _num(d.slip),
            "payload_kg": _num(d.payload_kg),
            "intervention": d.intervention,
            "image_age_s": _num(d.image_age_s),
            "proprio_age_s": _num(d.proprio_age_s),
        }
        data = json.dumps(payload).encode()
        self._decision.log(data, log_time=int(d.stamp_ns))
        self.decisions += 1
        if d.intervention is not None:
            self._intervention.log(data, log_time=int(d.stamp_ns))
        encoded = int(getattr(controller, "frames_encoded", 0))
        image = getattr(controller, "last_image", None)
        if image is not None and encoded != self._frames_seen:
            self._frames_seen = encoded
            self._log_frame(attention_overlay(np.asarray(image), head_attention(controller)), int(d.stamp_ns))

    def _log_frame(self, image: np.ndarray, stamp_ns: int) -> None:
        from PIL import Image

        sink = io.BytesIO()
        Image.fromarray(image).save(sink, format="JPEG", quality=85)
        stamp = self._Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)
        msg = self._CompressedImage(timestamp=stamp, frame_id="camera", data=sink.getvalue(), format="jpeg")
        self._camera.log(msg, log_time=stamp_ns)
        self.frames += 1

    def close(self) -> None:
        """Finish the MCAP file and stop the server."""
        if self._mcap is not None:
            self._mcap.close()
            self._mcap = None
        if self.server is not None:
            self.server.stop()
            self.server = None


class RecordedController:
    """A speed controller whose every decision also goes to a :class:`DecisionView` (``sim run``)."""

    def __init__(self, inner: Any, view: DecisionView) -> None:
        self.inner = inner
        self.view = view
        self.needs_camera = bool(getattr(inner, "needs_camera", False))
        if hasattr(inner, "needs_messages"):
            self.needs_messages = inner.needs_messages

    def reset(self, course: Any) -> None:
        """Reset the wrapped controller."""
        self.inner.reset(course)

    def command(self, obs: Any) -> float:
        """The wrapped controller's command, recorded."""
        v = float(self.inner.command(obs))
        self.view.record(self.inner)
        return v

    def summary(self) -> dict[str, Any]:
        """The wrapped controller's summary (if any)."""
        fn = getattr(self.inner, "summary", None)
        return fn() if fn is not None else {}

    def close(self) -> None:
        """Close the view and the wrapped controller."""
        self.view.close()
        fn = getattr(self.inner, "close", None)
        if fn is not None:
            fn()

    def __repr__(self) -> str:
        return repr(self.inner)
