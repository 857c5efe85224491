"""The resume journal: ``OUT/journal/<sweep>.jsonl``, one line per finished frame, appended after its label file is
written; a rerun keeps what it lists (a torn last line, left by a killed run, is ignored)."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from ..errors import OutputError, cannot_write
from ..report import FrameOutcome


class Journal:
    """Append-only record of finished frames per sweep; a torn last line (a killed run) is ignored."""

    def __init__(self, out: Path):
        self.folder = out / "journal"
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            if cannot_write(error):
                raise OutputError(self.folder, error) from None
            raise

    def read(self, sweep: str) -> dict[str, dict]:
        path = self.folder / f"{sweep}.jsonl"
        done: dict[str, dict] = {}
        if not path.exists():
            return done
        for line in path.read_text().splitlines():
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # the line a killed run left half-written
            done[record["id"]] = record
        return done

    def append(self, outcome: FrameOutcome) -> None:
        path = self.folder / f"{outcome.sweep}.jsonl"
        line = json.dumps(asdict(outcome)) + "\n"
        if path.exists() and path.stat().st_size:
            with open(path, "rb") as handle:  # a killed run's torn last line must not swallow this one
                handle.seek(-1, 2)
                if handle.read(1) != b"\n":
                    line = "\n" + line
        try:
            with open(path, "a") as handle:
                handle.write(line)
                handle.flush()
        except OSError as error:  # a full disk may leave a torn line: read ignores it, the next append starts anew
            if cannot_write(error):
                raise OutputError(path, error) from None
            raise


def is_finished(record: dict | None, label_path: Path) -> bool:
    """A journaled frame is finished when it was skipped, or labelled and its label file is still there (a skipped
    frame's labels kept for pass 2 are written before its journal line, like every label)."""
    return record is not None and (record["status"] == "skipped" or label_path.exists())
