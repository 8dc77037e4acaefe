"""Exported graphs under onnxruntime (no torch on the control path): the one session factory, and
the head.

:func:`onnx_session` opens every graph the runtime runs (this head, the bundle's backbone and head).
:class:`OnnxHead` runs either head graph:

- the head alone (``RUN_DIR/model.onnx``, :func:`panos.runtime.export.export_onnx`): ``tokens``
  (B, n_v, d_v) float32 and ``proprio`` (B, d_P) float32 → ``speed`` (B,) and ``confidence`` (B,);
  a payload-aware head estimates the payload inside, from the one proprio vector;
- the head with its payload input (the bundle's ``head.onnx`` and the ``auto`` head's
  ``RUN_DIR/head_payload.onnx``, :func:`panos.runtime.export.export_payload_head`): the same and
  ``payload_kg`` (B,) float32, the windowed estimate, or the per-frame one :class:`OnnxHead`
  computes from :class:`PayloadFrame` (numpy, beside the graph) when none is given.

Inputs and outputs are matched by those names and, when the exporter named them otherwise, by
position (tokens first, speed first).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

#: Input and output names of the head exported alone.
HEAD_INPUTS = ("tokens", "proprio")
HEAD_OUTPUTS = ("speed", "confidence")
#: The third input of the head with its payload input.
PAYLOAD_INPUT = "payload_kg"


def onnx_session(path: str | Path, threads: int = 1) -> Any:
    """An onnxruntime session of ``path`` on the CPU with ``threads`` intra-op threads (1: the graphs
    are small and the control loop shares the CPU)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


class PayloadFrame(BaseModel):
    """The head's per-frame payload estimate (kg) from raw proprio: ``bias + p·w_lin + |p|·w_abs``.

    Used when no windowed estimate is there yet (before the first camera frame). The weights are the
    head's (``SpeedModel.estimate_payload``); a bundle stores them in ``bundle.json``.
    """

    model_config = ConfigDict(extra="forbid")

    bias: float
    w_lin: list[float]
    w_abs: list[float]


class OnnxHead:
    """A head with the ``SpeedPredictor.predict`` signature, backed by an ONNX file.

    With a payload input and ``payload_frame``, :meth:`predict` does what ``SpeedPredictor.predict``
    does for a payload-aware run: it feeds the windowed estimate it is given, else the per-frame
    estimate, and keeps the estimate it used in :attr:`payload_estimate_kg`.

    Args:
        path: the ``.onnx`` file.
        threads: intra-op threads (1: the head is tiny and the control loop shares the CPU).
        payload_frame: the head's per-frame payload estimator (None: the run has none; the payload
            input, if any, is then fed zeros unless a payload is given, and ignored by the graph).

    Raises:
        FileNotFoundError: no such file.
        ValueError: the graph does not have two or three inputs and at least two outputs.
    """

    def __init__(self, path: str | Path, threads: int = 1, payload_frame: PayloadFrame | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no exported head (run `panos export` first)")
        self.session = onnx_session(self.path, threads)
        inputs = [i.name for i in self.session.get_inputs()]
        outputs = [o.name for o in self.session.get_outputs()]
        if len(inputs) not in (2, 3) or len(outputs) < 2:
            raise ValueError(
                f"{self.path}: expected inputs (tokens, proprio[, payload_kg]) and outputs "
                "(speed, confidence)"
            )
        names = (*HEAD_INPUTS, PAYLOAD_INPUT)[: len(inputs)]
        matched = [n if n in inputs else inputs[i] for i, n in enumerate(names)]
        self._tokens, self._proprio = matched[:2]
        self._payload: str | None = matched[2] if len(matched) == 3 else None
        self._outputs = [n if n in outputs else outputs[i] for i, n in enumerate(HEAD_OUTPUTS)]
        self._frame = (
            None
            if payload_frame is None or self._payload is None
            else (
                payload_frame.bias,
                np.asarray(payload_frame.w_lin, np.float64),
                np.asarray(payload_frame.w_abs, np.float64),
            )
        )
        self.payload_estimate_kg: float | None = None
        """The payload estimate (kg) behind the latest :meth:`predict` (its batch mean); None without
        a payload input and estimator (a graph without the input estimates inside and does not
        expose it)."""

    @property
    def takes_payload(self) -> bool:
        """The graph has the ``payload_kg`` input."""
        return self._payload is not None

    def frame_payload_kg(self, proprio: np.ndarray) -> np.ndarray:
        """Per-frame payload estimate (B,) from raw proprio (0 without an estimator)."""
        p = np.asarray(proprio, np.float64)
        p = p[None] if p.ndim == 1 else p
        if self._frame is None:
            return np.zeros(len(p))
        bias, w_lin, w_abs = self._frame
        return np.asarray(bias + p @ w_lin + np.abs(p) @ w_abs)

    def predict(
        self, tokens: np.ndarray, proprio: np.ndarray, payload_kg: np.ndarray | float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Speed (B,) m/s and confidence (B,) for a batch (or a single sample).

        Args:
            tokens: (B, n_v, d_v) or (n_v, d_v).
            proprio: (B, d_P) or (d_P,), raw.
            payload_kg: the windowed payload estimate, scalar or (B,); None: the per-frame estimate
                from ``proprio``. Ignored by a graph without the payload input.
        """
        t = np.asarray(tokens, dtype=np.float32)
        p = np.asarray(proprio, dtype=np.float32)
        t = t[None] if t.ndim == 2 else t
        p = p[None] if p.ndim == 1 else p
        feeds = {self._tokens: t, self._proprio: p}
        if self._payload is not None:
            if payload_kg is None:
                m = self.frame_payload_kg(p).astype(np.float32)
            else:
                m = np.broadcast_to(np.asarray(payload_kg, np.float32).reshape(-1), (len(p),)).copy()
            if self._frame is not None:
                self.payload_estimate_kg = float(m.mean())
            feeds[self._payload] = m
        out: list[Any] = self.session.run(self._outputs, feeds)
        return np.asarray(out[0]).reshape(-1), np.asarray(out[1]).reshape(-1)
