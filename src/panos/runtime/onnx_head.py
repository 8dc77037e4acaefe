"""Exported graphs under onnxruntime (no torch on the control path): the one session factory, and
the head alone.

:func:`onnx_session` opens every graph the runtime runs (this head, the bundle's backbone and head).
The head exported alone (``RUN_DIR/model.onnx``, :func:`panos.runtime.export.export_onnx`) takes
``tokens`` (B, n_v, d_v) float32 and ``proprio`` (B, d_P) float32 and returns ``speed`` (B,) and
``confidence`` (B,). Inputs and outputs are matched by those names and, when the exporter named them
otherwise, by position (tokens first, speed first).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

#: Input and output names of the head exported alone.
HEAD_INPUTS = ("tokens", "proprio")
HEAD_OUTPUTS = ("speed", "confidence")


def onnx_session(path: str | Path, threads: int = 1) -> Any:
    """An onnxruntime session of ``path`` on the CPU with ``threads`` intra-op threads (1: the graphs
    are small and the control loop shares the CPU)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


class OnnxHead:
    """A head with the ``SpeedPredictor.predict`` signature, backed by an ONNX file.

    Args:
        path: the ``.onnx`` file.
        threads: intra-op threads (1: the head is tiny and the control loop shares the CPU).

    Raises:
        FileNotFoundError: no such file.
        ValueError: the graph does not have two inputs and at least two outputs.
    """

    payload_estimate_kg: float | None = None
    """None: the graph estimates the payload inside, per frame, and does not expose it."""

    def __init__(self, path: str | Path, threads: int = 1) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no exported head (run `panos export` first)")
        self.session = onnx_session(self.path, threads)
        inputs = [i.name for i in self.session.get_inputs()]
        outputs = [o.name for o in self.session.get_outputs()]
        if len(inputs) != 2 or len(outputs) < 2:
            raise ValueError(
                f"{self.path}: expected inputs (tokens, proprio) and outputs (speed, confidence)"
            )
        self._tokens, self._proprio = (n if n in inputs else inputs[i] for i, n in enumerate(HEAD_INPUTS))
        self._outputs = [n if n in outputs else outputs[i] for i, n in enumerate(HEAD_OUTPUTS)]

    def predict(self, tokens: np.ndarray, proprio: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Speed (B,) m/s and confidence (B,) for a batch (or a single sample)."""
        t = np.asarray(tokens, dtype=np.float32)
        p = np.asarray(proprio, dtype=np.float32)
        if t.ndim == 2:
            t = t[None]
        if p.ndim == 1:
            p = p[None]
        out: list[Any] = self.session.run(self._outputs, {self._tokens: t, self._proprio: p})
        return np.asarray(out[0]).reshape(-1), np.asarray(out[1]).reshape(-1)
