"""Validated PNG reading and atomic writing of images, text and JSON (RGB order at every interface)."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError


def read_rgb(path: str | Path) -> np.ndarray:
    """Reads an 8-bit RGB or RGBA PNG as (H, W, 3) uint8 RGB (alpha ignored)."""
    image = _imread(path)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] not in (3, 4):
        raise InputError(path, None, "an 8-bit RGB or RGBA image", _describe(image))
    return cv2.cvtColor(image[:, :, :3], cv2.COLOR_BGR2RGB)


def read_depth_raw(path: str | Path) -> np.ndarray:
    """Reads a 16-bit single-channel depth PNG as (H, W) uint16 raw units (0 = no reading)."""
    image = _imread(path)
    if image.dtype != np.uint16 or image.ndim != 2:
        raise InputError(path, None, "a 16-bit single-channel depth PNG", _describe(image))
    return image


def read_label(path: str | Path) -> np.ndarray:
    """Reads an 8-bit single-channel label PNG as (H, W) uint8 (0 bg, 1 robot, 2 object, 255 ignore)."""
    image = _imread(path)
    if image.dtype != np.uint8 or image.ndim != 2:
        raise InputError(path, None, "an 8-bit single-channel label PNG", _describe(image))
    return image


#: zlib strategies for ``write_png``: camera images (noisy: LZ77 finds little) and label masks (long runs).
PNG_STRATEGY_PHOTO = cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY
PNG_STRATEGY_LABELS = cv2.IMWRITE_PNG_STRATEGY_RLE


def write_png(path: str | Path, image: np.ndarray, strategy: int = PNG_STRATEGY_PHOTO) -> None:
    """Writes ``image`` as PNG atomically: (H, W) uint8/uint16 or (H, W, 3) uint8 RGB.

    Huffman-only coding of camera images is ~1.5x faster than OpenCV's default and, on sensor
    noise, gives smaller files (measured: 16 vs 34 ms and 463 vs 529 KB for a 640x480 render).
    """
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, encoded = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, strategy])
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode an image of {_describe(image)} as PNG")
    write_bytes_atomic(path, encoded.tobytes())


_UMASK = os.umask(0o022)
os.umask(_UMASK)


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Writes ``data`` to ``path`` so that a reader sees the old file or the whole new one, never a part."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; an output file gets the mode any new file would
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_figure(path: str | Path, figure) -> None:
    """Writes a matplotlib ``figure`` as PNG to ``path`` atomically, then closes it."""
    import io

    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    plt.close(figure)
    write_bytes_atomic(path, buffer.getvalue())


def write_text_atomic(path: str | Path, text: str) -> None:
    """Writes UTF-8 ``text`` to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | Path, data: object) -> None:
    """Writes ``data`` as indented JSON to ``path`` atomically."""
    write_text_atomic(path, json.dumps(data, indent=2) + "\n")


def read_json(path: str | Path) -> object:
    """Parses a JSON file, turning a missing file or a syntax error into an ``InputError``."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(path, None, "an existing file", "no such file") from None
    except (IsADirectoryError, UnicodeDecodeError) as error:
        raise InputError(path, None, "a UTF-8 JSON file", type(error).__name__) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise InputError(path, None, "valid JSON", f"{error.msg} at line {error.lineno} column {error.colno}") from None


def _imread(path: str | Path) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "an existing image file", "no such file")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(path, None, "a readable PNG image", "a file OpenCV cannot decode (corrupt or truncated?)")
    return image


def _describe(image: np.ndarray) -> str:
    channels = 1 if image.ndim == 2 else image.shape[2]
    bits = image.dtype.itemsize * 8
    return f"{bits}-bit {channels}-channel {image.shape[1]}x{image.shape[0]} ({image.dtype})"
