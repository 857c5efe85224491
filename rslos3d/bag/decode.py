"""Decoding: sensor_msgs Image / CompressedImage messages to RGB and raw-depth arrays (pure)."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

import cv2
import numpy as np

from ..geometry import meters_to_depth_raw
from .topics import COMPRESSED_TYPE

#: REP 118 (depth images): 16UC1 depth is millimetres, 32FC1 is metres; 0 / NaN = no reading.
ROS_DEPTH_UNIT_M = 0.001
#: Colour encodings read: channels in the message and the channel order that gives RGB.
RGB_ENCODINGS: Mapping[str, tuple[int, tuple[int, int, int]]] = MappingProxyType({
    "rgb8": (3, (0, 1, 2)), "bgr8": (3, (2, 1, 0)), "rgba8": (4, (0, 1, 2)), "bgra8": (4, (2, 1, 0)),
    "mono8": (1, (0, 0, 0)),
})
#: Depth encodings read (``mono16`` is what some OpenNI drivers call 16UC1).
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


class FrameDropped(ValueError):
    """A message that cannot become (part of) a frame; the text is the reason in import.json."""


def stamp_ns(header: object) -> int:
    """A std_msgs/Header's stamp in integer nanoseconds (ROS 1 and ROS 2 both read as sec / nanosec)."""
    stamp = header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def decode_rgb(message: object, msgtype: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) or CompressedImage.

    Alpha is dropped, mono is repeated into three channels. Raises ``FrameDropped`` with the reason.
    """
    if msgtype == COMPRESSED_TYPE:
        data = np.asarray(message.data, dtype=np.uint8).reshape(-1)
        bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        if bgr is None:
            raise FrameDropped(f"rgb: a CompressedImage ({message.format!r}, {data.size} bytes) OpenCV cannot decode")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    encoding = message.encoding
    if encoding not in RGB_ENCODINGS:
        raise FrameDropped(f"rgb: unsupported encoding {encoding!r} (expected one of {', '.join(RGB_ENCODINGS)})")
    channels, order = RGB_ENCODINGS[encoding]
    pixels = _pixels(message, np.dtype(np.uint8), channels, "rgb")
    return np.ascontiguousarray(pixels[:, :, list(order)])


def decode_depth_raw(message: object, msgtype: str, depth_unit_m: float) -> np.ndarray:
    """(H, W) uint16 depth in units of ``depth_unit_m`` (0 = no reading) of a depth message.

    16UC1 is millimetres and 32FC1 metres (REP 118); NaN, inf and values <= 0 are no reading, and
    depths beyond the 16-bit range of the unit become 0. With ``depth_unit_m`` = 0.001 16UC1 is
    copied exactly and 32FC1 is rounded to the millimetre. A CompressedImage must hold a 16-bit
    PNG (compressed_depth_image_transport's 16UC1 format, after its 12-byte header, or a plain PNG).
    """
    if msgtype == COMPRESSED_TYPE:
        fmt = str(message.format)
        if "32FC1" in fmt:
            raise FrameDropped(f"depth: compressed 32FC1 ({fmt!r}: quantised inverse depth) is not supported; "
                               "record the raw depth topic")
        data = bytes(np.asarray(message.data, dtype=np.uint8).reshape(-1))
        start = data.find(PNG_SIGNATURE)
        image = None if start < 0 else cv2.imdecode(np.frombuffer(data[start:], np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None or image.dtype != np.uint16 or image.ndim != 2:
            raise FrameDropped(f"depth: a CompressedImage ({fmt!r}, {len(data)} bytes) that is no 16-bit "
                               "single-channel PNG")
        depth_mm = image
    else:
        encoding = message.encoding
        if encoding == "32FC1":
            depth_m = _pixels(message, np.dtype(np.float32), 1, "depth")[:, :, 0].astype(np.float64)
            valid = np.isfinite(depth_m) & (depth_m > 0)
            return meters_to_depth_raw(np.where(valid, depth_m, np.nan), depth_unit_m)
        if encoding not in DEPTH_ENCODINGS:
            raise FrameDropped(f"depth: unsupported encoding {encoding!r} (expected one of "
                               f"{', '.join(DEPTH_ENCODINGS)})")
        depth_mm = _pixels(message, np.dtype(np.uint16), 1, "depth")[:, :, 0]
    if depth_unit_m == ROS_DEPTH_UNIT_M:
        return np.ascontiguousarray(depth_mm, dtype=np.uint16)
    depth_m = np.where(depth_mm > 0, depth_mm.astype(np.float64) * ROS_DEPTH_UNIT_M, np.nan)
    return meters_to_depth_raw(depth_m, depth_unit_m)


def _pixels(message: object, dtype: np.dtype, channels: int, role: str) -> np.ndarray:
    """(H, W, channels) array of ``dtype`` (native byte order) from a sensor_msgs/Image, honouring step and
    endianness."""
    height, width, step = int(message.height), int(message.width), int(message.step)
    data = np.asarray(message.data, dtype=np.uint8).reshape(-1)
    row_bytes = width * channels * dtype.itemsize
    if height <= 0 or width <= 0:
        raise FrameDropped(f"{role}: an empty {width}x{height} image")
    if step < row_bytes or data.size < step * height:
        raise FrameDropped(f"{role}: {data.size} bytes for a {width}x{height} {message.encoding} image with step "
                           f"{step} (expected step >= {row_bytes} and {step * height} bytes)")
    rows = np.ascontiguousarray(data[: step * height].reshape(height, step)[:, :row_bytes])
    wire = dtype.newbyteorder(">" if message.is_bigendian else "<") if dtype.itemsize > 1 else dtype
    return rows.view(wire).reshape(height, width, channels).astype(dtype, copy=False)
