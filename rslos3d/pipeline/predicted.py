"""The run's predicted IoU (``quality``): every object frame's and sweep's, put into the summary, and drawn in the
corner of the object sweeps' overlays."""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from ..errors import InputError
from ..imageio import read_rgb, write_bytes_atomic, write_json_atomic, write_png
from ..quality import QualityConfig, QualityModel, SweepQuality, predict_sweep, read_model, retention_curve
from ..report import FrameOutcome
from ..sweep import Sweep
from ..visualize import corner_text
from .summary import CollectSummary


def with_predictions(summary: CollectSummary, sweeps: Sequence[Sweep], config: QualityConfig,
                     model: QualityModel | None = None) -> CollectSummary:
    """``summary`` with each object frame's ``predicted_iou`` (and interval) and each object sweep's entry in
    ``quality``; the shipped model unless ``model`` is given. An unreadable model costs the predictions (said in
    ``quality``), never the run."""
    if model is None:
        try:
            model = read_model()
        except InputError as error:
            return replace(summary, quality={"error": str(error)})
    by_sweep: dict[str, list[FrameOutcome]] = {}
    for outcome in summary.outcomes:
        by_sweep.setdefault(outcome.sweep, []).append(outcome)
    predicted: dict[str, SweepQuality] = {}
    for sweep in sweeps:
        if sweep.kind == "object" and by_sweep.get(sweep.name):
            pass2 = (summary.pass2 or {}).get(sweep.name)
            predicted[sweep.name] = predict_sweep(by_sweep[sweep.name], pass2, sweep.camera.width, model, config)
    outcomes = []
    for outcome in summary.outcomes:
        frame = predicted[outcome.sweep].frames[outcome.id] if outcome.sweep in predicted else None
        if frame is not None:
            outcome = replace(outcome, predicted_iou=round(frame.predicted_iou, 4),
                              predicted_iou_interval=(round(frame.interval[0], 4), round(frame.interval[1], 4)))
        outcomes.append(outcome)
    return replace(summary, outcomes=tuple(outcomes), quality={name: q.to_dict() for name, q in predicted.items()})


def stamp_overlays(out: Path, summary: CollectSummary) -> int:
    """Writes each object frame's predicted IoU into the top-left corner of its overlay (``OUT/overlays``), where it
    has one; returns how many were stamped. An unreadable overlay is left as it is (a picture, never worth the run)."""
    stamped = 0
    for outcome in summary.outcomes:
        path = out / "overlays" / outcome.sweep / f"{outcome.id}.png"
        if outcome.predicted_iou is None or outcome.status != "labelled" or not path.exists():
            continue
        try:
            image = read_rgb(path)
        except InputError:
            continue
        low, high = outcome.predicted_iou_interval or (outcome.predicted_iou, outcome.predicted_iou)
        write_png(path, corner_text(image, f"predicted IoU {outcome.predicted_iou:.2f} [{low:.2f}, {high:.2f}]"))
        stamped += 1
    return stamped


RETENTION_FILE = "retention.json"
RETENTION_PLOT = "retention.png"


def write_retention(out: Path, summary: CollectSummary, truth: dict[tuple[str, str], float] | None) -> str | None:
    """``OUT/retention.json`` and ``.png``: for each ``--min-predicted-iou X`` the share of object frames kept and
    their mean predicted and (``truth``: (sweep, id) -> IoU against gt, where gt exists) true IoU; returns the plot's
    name, None without predictions."""
    frames = [o for o in summary.outcomes if o.predicted_iou is not None and o.status == "labelled"
              and o.object_px > 0]
    if not frames:
        return None
    true = [None if truth is None else truth.get((o.sweep, o.id)) for o in frames]
    rows = retention_curve([o.predicted_iou or 0.0 for o in frames], true)
    write_json_atomic(out / RETENTION_FILE, {"frames": len(frames), "rows": rows})
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [r["min_predicted_iou"] for r in rows]
    figure, axis = plt.subplots(figsize=(6, 4), dpi=100)
    axis.plot(x, [r["kept_share"] for r in rows], "k-", label="share of frames kept")
    axis.plot(x, [r["mean_predicted_iou"] for r in rows], "b--", label="mean predicted IoU of those kept")
    if any(r["mean_true_iou"] is not None for r in rows):
        axis.plot(x, [r["mean_true_iou"] for r in rows], "r-", label="mean true IoU of those kept (gt)")
    axis.set_xlabel("--min-predicted-iou X")
    axis.set_ylim(0, 1.02)
    axis.grid(alpha=0.3)
    axis.legend(loc="lower left", fontsize=8)
    axis.set_title(f"What each threshold keeps ({len(frames)} labelled object frames)")
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    plt.close(figure)
    write_bytes_atomic(out / RETENTION_PLOT, buffer.getvalue())
    return RETENTION_PLOT


def truth_of(evaluation_sweeps: dict | None) -> dict[tuple[str, str], float] | None:
    """(sweep, id) -> the object IoU DESIGN.md scores, from ``evaluate``'s ``sweeps`` (None without gt)."""
    if not evaluation_sweeps:
        return None
    return {(name, image["id"]): image["contract"]["object"]["iou"] for name, entry in evaluation_sweeps.items()
            if entry.get("kind") == "object" for image in entry["images"] if "object" in image["contract"]}
