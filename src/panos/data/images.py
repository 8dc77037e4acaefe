"""Camera frames: decode ``sensor_msgs/Image`` / ``CompressedImage``, resize once, store as JPEG.

The online view returns exactly what a reader of the dataset decodes (the JPEG round trip included),
so a model sees the same pixels in training and on the robot.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np
from PIL import Image

#: Quality of the stored JPEG; high enough that the round trip does not blur terrain texture.
JPEG_QUALITY = 90

#: ``sensor_msgs/Image`` encodings understood → (channels, Pillow mode of the raw bytes).
_RAW_ENCODINGS: dict[str, tuple[int, str]] = {
    "rgb8": (3, "RGB"),
    "bgr8": (3, "BGR"),
    "mono8": (1, "L"),
    "8uc1": (1, "L"),
    "rgba8": (4, "RGBA"),
    "bgra8": (4, "BGRA"),
    "8uc3": (3, "BGR"),  # OpenCV's default channel order
}


class ImageDecodeError(ValueError):
    """A frame that cannot be decoded (unknown encoding, truncated data)."""


def _raw_to_pil(msg: Any) -> Image.Image:
    encoding = str(msg.encoding).lower()
    if encoding not in _RAW_ENCODINGS:
        raise ImageDecodeError(
            f"unsupported image encoding {msg.encoding!r}; known: {sorted(_RAW_ENCODINGS)}"
        )
    channels, mode = _RAW_ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < width * channels or data.size < height * step:
        raise ImageDecodeError(f"image data too short: {data.size} bytes for {width}x{height} step {step}")
    # Rows may be padded (step > width*channels): view the rows, then keep the pixels.
    pixels = (
        data[: height * step].reshape(height, step)[:, : width * channels].reshape(height, width, channels)
    )
    if mode == "BGR":
        pixels = pixels[..., ::-1]
    elif mode == "BGRA":
        pixels = pixels[..., [2, 1, 0, 3]]
    if channels == 1:
        return Image.fromarray(np.ascontiguousarray(pixels[..., 0]), "L")
    return Image.fromarray(np.ascontiguousarray(pixels), "RGBA" if channels == 4 else "RGB")


def frame_to_pil(msg: Any, size: int) -> Image.Image:
    """Decode a camera message to an RGB image of ``size`` × ``size``.

    JPEG frames are decoded with Pillow's draft mode (DCT scaling), which decodes at the smallest
    power-of-two reduction still at least ``size`` on each side: several times faster and no blurrier
    than a full decode followed by the same resize.
    """
    image: Image.Image
    if hasattr(msg, "format"):  # CompressedImage
        try:
            image = Image.open(io.BytesIO(np.asarray(msg.data, dtype=np.uint8).tobytes()))
            if image.format == "JPEG":
                image.draft("RGB", (size, size))  # type: ignore[attr-defined]
            image.load()
        except (OSError, ValueError, SyntaxError) as exc:
            raise ImageDecodeError(f"cannot decode compressed frame ({msg.format!r}): {exc}") from None
    else:
        image = _raw_to_pil(msg)
    if image.mode != "RGB":
        image = image.convert("RGB")
    if image.size != (size, size):
        image = image.resize((size, size), Image.Resampling.BILINEAR)
    return image


def frame_to_jpeg(msg: Any, size: int) -> bytes:
    """A camera message as the JPEG bytes that go in the dataset's ``image`` column."""
    sink = io.BytesIO()
    frame_to_pil(msg, size).save(sink, format="JPEG", quality=JPEG_QUALITY)
    return sink.getvalue()


def decode_jpeg(data: bytes) -> np.ndarray:
    """Stored image bytes → (H, W, 3) uint8 RGB (same decoder as :meth:`Dataset.decode_image`)."""
    with Image.open(io.BytesIO(data)) as image:
        return np.asarray(image.convert("RGB"))


class _FrameFields:
    """The fields of a camera message that decoding reads, as plain picklable values."""

    def __init__(self, fields: dict[str, Any]) -> None:
        self.__dict__.update(fields)


def frame_payload(msg: Any) -> tuple[str, dict[str, Any]]:
    """A camera message reduced to what :func:`payload_to_jpeg` needs (cheap to send to a process)."""
    data = np.asarray(msg.data, dtype=np.uint8).tobytes()
    if hasattr(msg, "format"):
        return "compressed", {"format": str(msg.format), "data": data}
    return "raw", {
        "encoding": str(msg.encoding),
        "height": int(msg.height),
        "width": int(msg.width),
        "step": int(msg.step),
        "data": data,
    }


def payload_to_jpeg(payload: tuple[str, dict[str, Any]], size: int) -> bytes:
    """:func:`frame_to_jpeg` of a :func:`frame_payload` (runs in a decode worker process)."""
    kind, fields = payload
    if kind not in ("compressed", "raw"):
        raise ImageDecodeError(f"unknown frame payload {kind!r}")
    fields = dict(fields)
    fields["data"] = np.frombuffer(fields["data"], dtype=np.uint8)
    return frame_to_jpeg(_FrameFields(fields), size)


def payloads_to_jpeg(payloads: list[tuple[str, dict[str, Any]]], size: int) -> list[bytes | str]:
    """:func:`payload_to_jpeg` of several frames (one task of a decode worker): each frame's JPEG
    bytes, or the message of its :class:`ImageDecodeError` (one bad frame never fails the others)."""
    out: list[bytes | str] = []
    for payload in payloads:
        try:
            out.append(payload_to_jpeg(payload, size))
        except ImageDecodeError as exc:
            out.append(str(exc) or "undecodable frame")
    return out
