"""Test and benchmark helper (not a product feature): a collect output folder's files, for "identical outputs"."""

from __future__ import annotations

import json
from pathlib import Path

NOT_COMPARED = {"journal", "report.json", "report.md", "view.html"}
"""Top-level entries that differ between equal runs: timings (journal, reports) and the viewer page's random ids."""


def comparable_outputs(out: Path) -> dict[str, bytes]:
    """Every output file's bytes by path under ``out``, without ``NOT_COMPARED``; fusion.json without its
    per-view milliseconds."""
    files = {str(p.relative_to(out)): p.read_bytes() for p in sorted(Path(out).rglob("*"))
             if p.is_file() and p.relative_to(out).parts[0] not in NOT_COMPARED}
    if "clouds/fusion.json" in files:
        fusion = json.loads(files["clouds/fusion.json"])
        for entry in fusion["objects"].values():
            entry.pop("stage_ms_per_view", None)
        files["clouds/fusion.json"] = json.dumps(fusion, sort_keys=True).encode()
    return files
