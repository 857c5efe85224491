"""Bad input: the exception types (they name the file or config, the field and what was expected) and configs' field
checks."""

from __future__ import annotations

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
