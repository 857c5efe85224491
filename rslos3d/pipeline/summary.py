"""``CollectSummary``: what one ``collect`` run did, as the reports (``report_markdown``) and the caller read it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..report import FrameOutcome, SrnRecord, count_status


@dataclass(frozen=True)
class CollectSummary:
    """What ``collect`` did: outcomes of every frame and per-stage milliseconds per frame."""

    out: Path
    outcomes: tuple[FrameOutcome, ...]
    stage_ms: dict[str, float]
    resumed: int
    srn: SrnRecord | None = None
    """How the SRN was trained (or which checkpoint was given), for the report."""
    metrics: dict | None = None
    """``evaluate``'s overall figures, where the sweeps have ground truth."""
    clouds: dict | None = None
    """``clouds/fusion.json``: per object the views fused or why there is no cloud."""
    cloud_scores: dict | None = None
    """``evaluate``'s cloud scores against the true meshes, where the sweeps name them."""
    coco: dict | None = None
    """``coco/export.json``'s counts once written, or ``{"error": why not}``."""
    view_page: str | None = None
    """``view.html`` once written (the Meshcat scene as a static page), or why it was not."""
    pass2: dict | None = None
    """Per object sweep relabelled by pass 2: its model (views, triangles, carved) or why it has none."""
    calibration: dict | None = None
    """``collect --calibrate auto``: per camera file, the check's verdict, the correction and which camera labelled."""
    time_offset: dict | None = None
    """``collect --time-offset``: the offset applied (s), how it was found and the sweeps it moved."""
    hand: dict | None = None
    """Per robot (URDF, gripper link): the learned unmodelled hand (views, triangles, reach) or why there is none."""
    wall_s: dict | None = None
    """Where the run's wall time went, s (``report.CollectReport.wall_s``), once the run has ended."""
    cameras: dict | None = None
    """Per camera file of the object sweeps: what its arm sweeps measured (``measures.CameraMeasures.to_dict``)."""
    quality: dict | None = None
    """Per object sweep its predicted IoU (``quality.SweepQuality.to_dict``); ``{"error": why}`` where the quality
    model could not be read."""
    engine: dict | None = None
    """What befell the engine's workers (``engines.EngineEvents.to_dict``, with the engine's name and size)."""

    @property
    def labelled(self) -> int:
        return count_status(self.outcomes, "labelled")

    @property
    def skipped(self) -> int:
        return count_status(self.outcomes, "skipped")
