"""Validated PNG reading and atomic writing of images, text and JSON (RGB order at every interface)."""

from __future__ import annotations

import json
import os
import re
import tempfile
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from .errors import InputError, OutputError, cannot_write

if TYPE_CHECKING:  # matplotlib is imported only by the writer that needs it
    from matplotlib.figure import Figure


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
    """Writes ``image`` as PNG atomically: (H, W) uint8/uint16, (H, W, 3) uint8 RGB or (H, W, 4) uint8 RGBA.

    Huffman-only coding of camera images is ~1.5x faster than OpenCV's default and, on sensor
    noise, gives smaller files (measured: 16 vs 34 ms and 463 vs 529 KB for a 640x480 render).
    """
    write_bytes_atomic(path, encode_png(image, strategy, path))


def encode_png(image: np.ndarray, strategy: int = PNG_STRATEGY_PHOTO, path: str | Path | None = None) -> bytes:
    """``image`` as PNG bytes, as ``write_png`` writes them (compression level 1, zlib ``strategy``); ``path``: the
    file they are for, named in the error."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGBA2BGRA if image.shape[2] == 4 else cv2.COLOR_RGB2BGR)
    ok, encoded = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, strategy])
    if not ok:
        raise ValueError(f"{path or 'PNG'}: OpenCV could not encode an image of {_describe(image)} as PNG")
    return encoded.tobytes()


_UMASK = os.umask(0o022)
os.umask(_UMASK)


TEMP_PREFIX = "."
TEMP_SUFFIX = ".tmp"
#: Names ``write_bytes_atomic`` gives its temporaries: ``.<name>.<8 random chars of mkstemp>.tmp`` beside the target.
TEMP_NAME_PATTERN = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Writes ``data`` to ``path`` so that a reader sees the old file or the whole new one, never a part.

    The data goes to a temporary beside ``path`` (``TEMP_NAME_PATTERN``), renamed over ``path`` once whole.
    A process killed (SIGKILL, power loss) between the two leaves that temporary behind, never a part of
    ``path``; ``remove_temporaries`` clears such leftovers when the folder is next written.
    A full disk, a used-up quota or a read-only folder raise ``OutputError`` naming ``path`` and the space left (the
    temporary removed, an older ``path`` untouched).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{TEMP_PREFIX}{path.name}.", suffix=TEMP_SUFFIX)
    except OSError as error:
        if cannot_write(error):
            raise OutputError(path, error) from None
        raise
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; an output file gets the mode any new file would
        os.replace(tmp, path)
    except BaseException as error:
        Path(tmp).unlink(missing_ok=True)
        if cannot_write(error):
            raise OutputError(path, error) from None  # type: ignore[arg-type]  # cannot_write: an OSError
        raise


def temporaries(folder: str | Path) -> list[Path]:
    """Temporaries of ``write_bytes_atomic`` left under ``folder`` (recursively), sorted; [] when it does not exist."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.rglob(f"{TEMP_PREFIX}*{TEMP_SUFFIX}")
                  if p.is_file() and TEMP_NAME_PATTERN.match(p.name))


def remove_temporaries(folder: str | Path) -> list[Path]:
    """Deletes the temporaries a killed writer left under ``folder``; returns them.

    Call it only while no other process writes into ``folder`` (e.g. when a run that owns an output
    folder starts): a live writer's temporary would be deleted under it.
    """
    removed = temporaries(folder)
    for path in removed:
        path.unlink(missing_ok=True)
    return removed


def write_figure(path: str | Path, figure: Figure) -> None:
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
    """Parses a UTF-8 JSON file; a missing or unreadable file or a syntax error becomes an ``InputError``.

    Python's extensions ``NaN`` / ``Infinity`` are accepted (they parse to floats); the readers of each
    format decide what a non-finite number means in a field.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(path, None, "an existing file", "no such file") from None
    except IsADirectoryError:
        raise InputError(path, None, "a UTF-8 JSON file", "a folder") from None
    except UnicodeDecodeError as error:
        raise InputError(path, None, "a UTF-8 JSON file",
                         f"byte {error.object[error.start]:#04x} at offset {error.start}"
                         " is not UTF-8") from None
    except (OSError, ValueError) as error:  # permissions, a name too long, an embedded NUL
        raise InputError(path, None, "a readable file", getattr(error, "strerror", None) or str(error)) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise InputError(path, None, "valid JSON", f"{error.msg} at line {error.lineno} column {error.colno}") from None
    except ValueError as error:  # e.g. an integer of more than sys.get_int_max_str_digits() digits
        raise InputError(path, None, "valid JSON", str(error).split(";")[0]) from None
    except RecursionError:
        raise InputError(path, None, "JSON nested less deeply than Python's recursion limit",
                         "arrays or objects nested deeper") from None


def _opencv_max_image_pixels(default: int = 1 << 30) -> int:
    try:
        return int(os.environ.get("OPENCV_IO_MAX_IMAGE_PIXELS", default))
    except ValueError:
        return default


MAX_IMAGE_PIXELS = _opencv_max_image_pixels()
"""OpenCV's limit on decoded pixels (its ``CV_IO_MAX_IMAGE_PIXELS``: 2^30 unless that environment variable is set)."""

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _imread(path: str | Path) -> np.ndarray:
    path = Path(path)
    try:
        is_file = path.is_file()
    except OSError as error:  # pathlib lets some errors through, e.g. a name too long
        raise InputError(path, None, "an existing image file", error.strerror or type(error).__name__) from None
    if not is_file:
        raise InputError(path, None, "an existing image file", "no such file")
    _check_png_header(path)
    try:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except cv2.error as error:  # some headers make OpenCV raise instead of returning None
        detail = str(error).strip().splitlines()[-1].split("error: ")[-1]
        raise InputError(path, None, "a readable PNG image", f"a file OpenCV rejects: {detail}") from None
    if image is None:
        raise InputError(path, None, "a readable PNG image", "a file OpenCV cannot decode (corrupt or truncated?)")
    return image


def _check_png_header(path: Path) -> None:
    """A PNG's IHDR size checked before decoding: a corrupted header can claim more pixels than OpenCV allows."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(24)
    except OSError as error:
        raise InputError(path, None, "a readable image file", error.strerror or type(error).__name__) from None
    if len(head) < 24 or not head.startswith(_PNG_SIGNATURE) or head[12:16] != b"IHDR":
        return  # not a PNG, or a truncated one: OpenCV decides (and returns None)
    width, height = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if width * height > MAX_IMAGE_PIXELS:
        raise InputError(path, "IHDR", f"an image of at most {MAX_IMAGE_PIXELS} pixels (OpenCV's limit)",
                         f"{width}x{height} (a corrupted header?)")


def _describe(image: np.ndarray) -> str:
    channels = 1 if image.ndim == 2 else image.shape[2]
    bits = image.dtype.itemsize * 8
    return f"{bits}-bit {channels}-channel {image.shape[1]}x{image.shape[0]} ({image.dtype})"


class FileWriter:
    """Writes files on a thread of its own, at most ``in_flight`` writes queued (the caller waits beyond that, so the
    images held stay few), as a context manager: leaving it waits for every write and raises the first one's error.
    PNG encoding and file I/O release the GIL, so the caller's next frame runs beside the writes. ``seconds``: the
    writes' own time, summed (for the stage timings)."""

    def __init__(self, in_flight: int = 4) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self._pool = ThreadPoolExecutor(1, thread_name_prefix="writer")
        self._pending: deque = deque()
        self._in_flight = max(1, in_flight)
        self.seconds = 0.0

    def submit(self, write: Callable[..., None], *args: object) -> None:
        """Queues ``write(*args)``; raises an earlier write's error."""
        while len(self._pending) >= self._in_flight:
            self.seconds += self._pending.popleft().result()
        self._pending.append(self._pool.submit(_timed, write, *args))

    def __enter__(self) -> FileWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            while self._pending:
                future = self._pending.popleft()
                if exc[0] is None:
                    self.seconds += future.result()
                else:  # already failing: the writes end, their own errors give way to the first
                    future.exception()
        finally:
            self._pool.shutdown(wait=True)


def _timed(write: Callable[..., None], *args: object) -> float:
    start = time.perf_counter()
    write(*args)
    return time.perf_counter() - start
