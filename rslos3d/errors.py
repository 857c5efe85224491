"""The exception types for bad input: they name the file (or config), the field and what was expected."""

from __future__ import annotations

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
        super().__init__(name, field, expected, got)


def _short(value: object, limit: int = 120) -> str:
    text = repr(value) if not isinstance(value, str) else value
    return text if len(text) <= limit else text[: limit - 3] + "..."
