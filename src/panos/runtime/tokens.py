"""Visual tokens off the control path: a camera frame decoded and encoded on a worker thread.

On a robot (``async_encode=True``) the controller hands the newest camera message to
:class:`TokenWorker` and reads the newest finished tokens back, so a slow backbone (or the JPEG decode
and resize) never delays the control loop.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from panos.runtime.protocols import Encoder


class FrameDecode:
    """A camera message to turn into the dataset's image (decode, resize, JPEG round trip) later."""

    def __init__(self, msg: Any, size: int) -> None:
        self.msg, self.size = msg, size

    def __call__(self) -> np.ndarray:
        from panos.data.images import decode_jpeg, frame_to_jpeg

        return decode_jpeg(frame_to_jpeg(self.msg, self.size))


class TokenWorker:
    """Encodes the newest frame on a background thread; older pending frames are dropped.

    The control loop calls :meth:`submit` (never blocks) and :meth:`latest` (the newest finished
    tokens and the stamp of their frame).
    """

    def __init__(self, encoder: Encoder) -> None:
        self._encoder = encoder
        self._cv = threading.Condition()
        self._pending: tuple[int, np.ndarray | FrameDecode] | None = None
        self.last_image: np.ndarray | None = None
        """The newest frame the worker decoded itself."""
        self._done: tuple[int, np.ndarray] | None = None
        self._stop = False
        self.errors = 0
        self._thread = threading.Thread(target=self._loop, name="panos-token-worker", daemon=True)
        self._thread.start()

    def submit(self, stamp_ns: int, image: np.ndarray | FrameDecode) -> None:
        """Queue ``image`` (or a frame to decode first), replacing any frame not yet started."""
        with self._cv:
            self._pending = (stamp_ns, image)
            self._cv.notify()

    def latest(self) -> tuple[int, np.ndarray] | None:
        """(frame stamp, tokens (n_v, d_v)) of the newest encoded frame."""
        with self._cv:
            return self._done

    def _loop(self) -> None:
        while True:
            with self._cv:
                while self._pending is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                assert self._pending is not None
                stamp, image = self._pending
                self._pending = None
            try:
                if isinstance(image, FrameDecode):
                    image = image()
                    self.last_image = image
                tokens = self._encoder.encode_images(image)[0]
            except Exception:  # a failed frame leaves the old tokens to age out (guard falls back)
                self.errors += 1
                continue
            with self._cv:
                if self._done is None or stamp > self._done[0]:
                    self._done = (stamp, tokens)

    def close(self) -> None:
        """Stop the thread."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(timeout=5.0)
