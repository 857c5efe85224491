"""Bad input: the exception types (they name the file or config, the field and what was expected) and configs' field
checks."""

from __future__ import annotations

import errno
import math
import numbers
from collections.abc import Sequence
from pathlib import Path


class InputError(ValueError):
    """Bad input a user can fix: a malformed file, a missing field, a wrong image.

    The message always starts with the file (when there is one) and names the field, what was
    expected and what was found, e.g.
    ``calib/head.json: field 'K': expected a 3x3 array of numbers, got [[1, 2]]``.
    """

    def __init__(self, source: str | Path | None, field: str | None, expected: str, got: object = None):
        self.source = None if source is None else str(source)
        self.field = field
        self.expected = expected
        self.got = got
        parts = []
        if self.source is not None:
            parts.append(f"{self.source}:")
        if field is not None:
            parts.append(f"field '{field}':")
        parts.append(f"expected {expected}")
        message = " ".join(parts)
        if got is not None:
            message += f", got {_short(got)}"
        super().__init__(message)


class ConfigError(InputError):
    """A config field out of its range, raised once when the config is built (a CLI flag's value, usually).

    ``ForegroundConfig: field 'segmenter': expected one of ('region', 'felzenszwalb'), got 'regoin'``.
    """

    def __init__(self, config: object, field: str, expected: str, got: object = None):
        name = config if isinstance(config, str) else type(config).__name__
        super().__init__(name, field, expected, repr(got))  # always said, strings quoted: got 'regoin', got None


#: Longest "got" shown: a value's repr (arrays, documents) is cut at the first, a message written for the user (a
#: string: paths, a library's error) at the second, so a path is not cut where a temporary folder's name is long.
GOT_REPR_LIMIT, GOT_TEXT_LIMIT = 120, 400


def _short(value: object) -> str:
    text, limit = (value, GOT_TEXT_LIMIT) if isinstance(value, str) else (repr(value), GOT_REPR_LIMIT)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_choice(config: object, name: str, value: object, allowed: Sequence[object]) -> None:
    """A config's ``__post_init__``: ``ConfigError`` naming ``config``'s field ``name`` unless ``value`` is one of
    ``allowed``."""
    if value not in allowed:
        raise ConfigError(config, name, f"one of {tuple(allowed)}", value)


def check_number(config: object, name: str, value: object, low: float | None = None, high: float | None = None, *,
                 low_open: bool = False, integer: bool = False) -> None:
    """A config's ``__post_init__``: ``ConfigError`` naming ``config``'s field ``name`` unless ``value`` is a finite
    number (an integer with ``integer``) in [``low``, ``high``] (``low_open``: above ``low``); None: no bound."""
    kind = "an integer" if integer else "a finite number"
    if low is not None and high is not None:
        expected = f"{kind} in {'(' if low_open else '['}{low:g}, {high:g}]"
    elif low is not None:
        expected = f"{kind} {'>' if low_open else '>='} {low:g}"
    else:
        expected = kind if high is None else f"{kind} <= {high:g}"
    ok = (isinstance(value, numbers.Integral if integer else numbers.Real) and not isinstance(value, bool)
          and math.isfinite(value)
          # typeshed's numbers.Real declares only < and <= (as the ABC does); every Real has > and >= at runtime
          and (low is None or (value > low if low_open else value >= low))  # type: ignore[operator]
          and (high is None or value <= high))
    if not ok:
        raise ConfigError(config, name, expected, value)


#: OSError numbers that mean "this output cannot be written here", not a bug: each with what the user can do.
CANNOT_WRITE_ERRNOS = {
    errno.ENOSPC: "free space (or choose another output folder)",
    errno.EDQUOT: "free space within the quota (or choose another output folder)",
    errno.EFBIG: "choose an output folder on a file system that takes larger files",
    errno.EROFS: "choose a writable output folder (the file system is mounted read-only)",
    errno.EACCES: "choose an output folder this user may write (or change its permissions)",
    errno.EPERM: "choose an output folder this user may write (or change its permissions)",
}


class OutputError(Exception):
    """An output file could not be written for a reason outside the program: the disk is full, the quota used up, the
    file system read-only, the folder not writable. Says the file, the system's reason and the space left::

        cannot write OUT/labels/arm_00/000007.png: No space left on device (0.0 MB free on the file system holding
        OUT); free space (or choose another output folder), then run the same command again: it resumes

    Not an ``OSError``: the ``except OSError`` of a step worth less than the labels (the view page) must not swallow
    it. ``exits.EXIT_CANNOT_WRITE``.
    """

    def __init__(self, path: str | Path, error: OSError):
        self.path, self.errno = Path(path), error.errno
        self.free_bytes = free_bytes(self.path)
        advice = CANNOT_WRITE_ERRNOS.get(error.errno or 0, "fix the output folder")
        free = "" if self.free_bytes is None else \
            f" ({self.free_bytes / 1e6:.1f} MB free on the file system holding {self.path.parent})"
        super().__init__(f"cannot write {self.path}: {error.strerror or error}{free}; {advice}, then run the same "
                         "command again: it resumes where it stopped")


def cannot_write(error: BaseException) -> bool:
    """Whether ``error`` is an ``OSError`` of ``CANNOT_WRITE_ERRNOS`` (the output's place, not the program)."""
    return isinstance(error, OSError) and error.errno in CANNOT_WRITE_ERRNOS


def free_bytes(path: str | Path) -> int | None:
    """Bytes free for this user on the file system holding ``path`` (its nearest existing folder); None if unknown."""
    import os

    folder = Path(path)
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        stat = os.statvfs(folder)
    except OSError:
        return None
    return stat.f_bavail * stat.f_frsize
