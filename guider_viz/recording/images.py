"""sensor_msgs/Image and CompressedImage <-> numpy.

Colour comes out as HxWx3 uint8 RGB; depth as HxW float32 metres with 0 where
there is no measurement (NaN, inf and negative values become 0).
Supported raw encodings: rgb8, bgr8, rgba8, bgra8, mono8, mono16/16UC1
(millimetres), 32FC1 (metres). Compressed: jpeg and png colour, and the
``compressedDepth`` PNG format of image_transport (16UC1 and quantised 32FC1).

Before anything is decoded, the image's size (a raw image's fields, the JPEG
frame header or the PNG IHDR) is checked against :class:`ImageLimits`: a pixel
limit and, when the recording has a CameraInfo, the camera's size. A 16x16 JPEG
whose header claims 32767x32767 is refused, not decoded into gigabytes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from guider_viz.config import MAX_IMAGE_PIXELS
from guider_viz.recording import messages

COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}
_COMPRESSED_DEPTH_HEADER = struct.Struct("<iff")  # format enum, depthQuantA, depthQuantB
_DEPTH_QUANTIZATION = 100.0
_DEPTH_MAX_M = 10.0
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_FRAME_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}  # SOF0..SOF15 (not DHT, JPG, DAC)


class ImageDecodeError(ValueError):
    """An image message that cannot be turned into an array; the text says why."""


@dataclass(frozen=True)
class ImageLimits:
    """What size an image may have before it is decoded."""

    max_pixels: int = MAX_IMAGE_PIXELS  # width x height of one frame
    width: int | None = None  # the CameraInfo's size, when known: no frame may be larger
    height: int | None = None

    def __post_init__(self) -> None:
        if self.max_pixels < 1:
            raise ValueError("max_pixels must be >= 1")

    def check(self, width: int, height: int, what: str) -> None:
        """ImageDecodeError unless a ``width`` x ``height`` image (described by ``what``) is within the limits."""
        if width <= 0 or height <= 0:
            raise ImageDecodeError(f"zero-sized {what} ({width}x{height})")
        if self.width and self.height and (width > self.width or height > self.height):
            raise ImageDecodeError(
                f"{what} claims {width}x{height} pixels, larger than the camera info's {self.width}x{self.height}"
            )
        if width * height > self.max_pixels:
            raise ImageDecodeError(
                f"{what} claims {width}x{height} pixels, more than the limit of {self.max_pixels} "
                "(max_image_pixels in [recording])"
            )


def compressed_size(data: bytes) -> tuple[str, int, int]:
    """Format (``"jpeg"`` or ``"png"``), width and height read from the header of compressed image ``data``."""
    if data.startswith(_PNG_SIGNATURE):
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise ImageDecodeError("PNG image has no IHDR header")
        width, height = struct.unpack_from(">II", data, 16)
        return "png", width, height
    if not data.startswith(b"\xff\xd8"):
        raise ImageDecodeError("compressed image is neither JPEG nor PNG")
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            raise ImageDecodeError(f"JPEG header is corrupt at byte {pos}")
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # no length
            pos += 2
            continue
        if marker in (0xD9, 0xDA):
            break
        (length,) = struct.unpack_from(">H", data, pos + 2)
        if marker in _JPEG_FRAME_MARKERS:
            if length < 8 or pos + 9 > len(data):
                raise ImageDecodeError("JPEG frame header is cut short")
            height, width = struct.unpack_from(">HH", data, pos + 5)
            return "jpeg", width, height
        pos += 2 + length
    raise ImageDecodeError("JPEG image has no frame header before its data")


def _pixels(msg: Any, dtype: type[np.generic], channels: int, limits: ImageLimits) -> np.ndarray:
    """The HxWxC pixel array of a raw Image, honouring ``step`` padding and endianness."""
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    limits.check(width, height, "image")
    itemsize = np.dtype(dtype).itemsize
    row_bytes = width * channels * itemsize
    if step < row_bytes:
        raise ImageDecodeError(f"step {step} is smaller than a row of {row_bytes} bytes")
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.size < step * height:
        raise ImageDecodeError(f"data has {data.size} bytes, expected {step * height} for {width}x{height}")
    rows = data[: step * height].reshape(height, step)[:, :row_bytes]
    order: Literal[">", "<"] = ">" if msg.is_bigendian else "<"
    typed = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order))
    return typed.reshape(height, width, channels).astype(np.dtype(dtype).newbyteorder("="), copy=False)


def decode_color(msg: Any, limits: ImageLimits = ImageLimits()) -> np.ndarray:
    """RGB uint8 HxWx3 from a raw sensor_msgs/Image."""
    encoding = msg.encoding.lower()
    if encoding not in _CHANNELS:
        raise ImageDecodeError(
            f"unsupported colour encoding {msg.encoding!r} (supported: {', '.join(COLOR_ENCODINGS)})"
        )
    px = _pixels(msg, np.uint8, _CHANNELS[encoding], limits)
    if encoding == "rgb8":
        return px
    if encoding == "bgr8":
        return px[:, :, ::-1].copy()
    if encoding == "rgba8":
        return px[:, :, :3].copy()
    if encoding == "bgra8":
        return px[:, :, 2::-1].copy()
    return np.repeat(px, 3, axis=2)


def _clean_depth(depth_m: np.ndarray) -> np.ndarray:
    depth = depth_m.astype(np.float32, copy=False)
    return np.where(np.isfinite(depth) & (depth > 0), depth, np.float32(0)).astype(np.float32)


def decode_depth(msg: Any, depth_unit_m: float = 0.001, limits: ImageLimits = ImageLimits()) -> np.ndarray:
    """Depth in metres (float32 HxW) from a raw sensor_msgs/Image: 16UC1 in ``depth_unit_m``
    steps (millimetres by ROS convention) or 32FC1 metres."""
    encoding = msg.encoding.upper()
    if encoding in ("16UC1", "MONO16"):
        return _pixels(msg, np.uint16, 1, limits)[:, :, 0].astype(np.float32) * np.float32(depth_unit_m)
    if encoding == "32FC1":
        return _clean_depth(_pixels(msg, np.float32, 1, limits)[:, :, 0])
    raise ImageDecodeError(f"unsupported depth encoding {msg.encoding!r} (supported: {', '.join(DEPTH_ENCODINGS)})")


def _imdecode(data: Any, flags: int, limits: ImageLimits) -> np.ndarray:
    buffer = np.asarray(data, dtype=np.uint8)
    if buffer.size == 0:
        raise ImageDecodeError("compressed image has no data")
    fmt, width, height = compressed_size(buffer.tobytes())
    limits.check(width, height, f"{fmt.upper()} header")
    image = cv2.imdecode(buffer, flags)
    if image is None:
        raise ImageDecodeError("compressed image data could not be decoded")
    return image


def decode_compressed_color(msg: Any, limits: ImageLimits = ImageLimits()) -> np.ndarray:
    """RGB uint8 HxWx3 from a sensor_msgs/CompressedImage (jpeg or png)."""
    image = _imdecode(msg.data, cv2.IMREAD_COLOR, limits)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def decode_compressed_depth(msg: Any, depth_unit_m: float = 0.001, limits: ImageLimits = ImageLimits()) -> np.ndarray:
    """Depth in metres from a ``compressedDepth`` CompressedImage (12-byte header + PNG), or from
    a plain 16-bit PNG CompressedImage in ``depth_unit_m`` steps."""
    fmt = msg.format.replace(" ", "")
    data = np.asarray(msg.data, dtype=np.uint8)
    if "compressedDepth" not in fmt:
        # Plain PNG depth (some drivers): 16-bit millimetres.
        raw = _imdecode(data, cv2.IMREAD_UNCHANGED, limits)
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise ImageDecodeError(f"depth image format {msg.format!r} is not a single-channel 16-bit PNG")
        return raw.astype(np.float32) * np.float32(depth_unit_m)
    if "rvl" in fmt.lower():
        raise ImageDecodeError("compressedDepth RVL is not supported (only the PNG variant)")
    if data.size <= _COMPRESSED_DEPTH_HEADER.size:
        raise ImageDecodeError("compressedDepth message is shorter than its header")
    _, quant_a, quant_b = _COMPRESSED_DEPTH_HEADER.unpack(data[: _COMPRESSED_DEPTH_HEADER.size].tobytes())
    raw = _imdecode(data[_COMPRESSED_DEPTH_HEADER.size :], cv2.IMREAD_UNCHANGED, limits)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise ImageDecodeError("compressedDepth PNG is not a single-channel 16-bit image")
    encoding = fmt.split(";")[0]
    if encoding == "32FC1":
        values = raw.astype(np.float32)
        with np.errstate(divide="ignore"):
            depth = np.where(raw > 0, quant_a / (values - quant_b), 0)
        return _clean_depth(depth)
    return raw.astype(np.float32) * np.float32(depth_unit_m)


# -- encoders (for the writer) -------------------------------------------------------
def encode_color(t_ns: int, frame_id: str, rgb: np.ndarray, encoding: str = "rgb8") -> Any:
    """A raw sensor_msgs/Image from an RGB uint8 array, in one of :data:`COLOR_ENCODINGS`."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    converted = {
        "rgb8": lambda: rgb,
        "bgr8": lambda: rgb[:, :, ::-1],
        "rgba8": lambda: np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)]),
        "bgra8": lambda: np.dstack([rgb[:, :, ::-1], np.full(rgb.shape[:2], 255, np.uint8)]),
        "mono8": lambda: cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)[:, :, None],
    }
    if encoding not in converted:
        raise ValueError(f"unsupported colour encoding {encoding!r}")
    px = np.ascontiguousarray(converted[encoding]())
    return _raw_image(t_ns, frame_id, px, encoding)


def encode_depth(t_ns: int, frame_id: str, depth_m: np.ndarray, encoding: str = "16UC1") -> Any:
    """A raw depth sensor_msgs/Image: 16UC1 millimetres (rounded) or 32FC1 metres."""
    depth_m = np.asarray(depth_m, dtype=np.float32)
    if encoding == "16UC1":
        px = np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)
    elif encoding == "32FC1":
        px = depth_m
    else:
        raise ValueError(f"unsupported depth encoding {encoding!r}")
    return _raw_image(t_ns, frame_id, np.ascontiguousarray(px), encoding)


def encode_depth_mm(t_ns: int, frame_id: str, depth_mm: np.ndarray) -> Any:
    """A raw 16UC1 sensor_msgs/Image from millimetres as they are (no rounding)."""
    return _raw_image(t_ns, frame_id, np.ascontiguousarray(depth_mm, dtype=np.uint16), "16UC1")


def _raw_image(t_ns: int, frame_id: str, px: np.ndarray, encoding: str) -> Any:
    Image = messages.types()[messages.IMAGE]
    height, width = px.shape[:2]
    return Image(
        header=messages.make_header(t_ns, frame_id),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=px.strides[0],
        data=px.reshape(-1).view(np.uint8),
    )


def encode_compressed_color(t_ns: int, frame_id: str, rgb: np.ndarray, fmt: str = "jpeg", quality: int = 90) -> Any:
    """A sensor_msgs/CompressedImage (jpeg or png) as image_transport writes it."""
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if fmt == "jpeg" else []
    ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", bgr, params)
    if not ok:
        raise ValueError(f"cannot encode image as {fmt}")
    CompressedImage = messages.types()[messages.COMPRESSED_IMAGE]
    return CompressedImage(
        header=messages.make_header(t_ns, frame_id),
        format=f"rgb8; {fmt} compressed bgr8",
        data=buf.reshape(-1),
    )


def encode_compressed_depth(t_ns: int, frame_id: str, depth_m: np.ndarray, encoding: str = "16UC1") -> Any:
    """A ``compressedDepth`` CompressedImage (PNG) as compressed_depth_image_transport writes it."""
    depth_m = np.asarray(depth_m, dtype=np.float32)
    if encoding == "16UC1":
        raw = np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)
        quant_a = quant_b = 0.0
    elif encoding == "32FC1":
        quant_a = _DEPTH_QUANTIZATION * (_DEPTH_QUANTIZATION + 1.0)
        quant_b = 1.0 - quant_a / _DEPTH_MAX_M
        valid = (depth_m > 0) & np.isfinite(depth_m) & (depth_m < _DEPTH_MAX_M)
        with np.errstate(divide="ignore"):
            raw = np.where(valid, np.round(quant_a / np.where(valid, depth_m, 1) + quant_b), 0).astype(np.uint16)
    else:
        raise ValueError(f"unsupported depth encoding {encoding!r}")
    ok, buf = cv2.imencode(".png", raw)
    if not ok:
        raise ValueError("cannot encode depth as png")
    header = np.frombuffer(_COMPRESSED_DEPTH_HEADER.pack(0, quant_a, quant_b), dtype=np.uint8)
    CompressedImage = messages.types()[messages.COMPRESSED_IMAGE]
    return CompressedImage(
        header=messages.make_header(t_ns, frame_id),
        format=f"{encoding}; compressedDepth png",
        data=np.concatenate([header, buf.reshape(-1)]),
    )
