"""evaluate's per-sweep table: frames scored per class, and a sweep with nothing to find shown as "–", not as 0."""

from __future__ import annotations

from rslos3d.evaluation import sweeps_markdown


def _sweep(kind: str, mean: dict, frames: int = 3) -> dict:
    return {"kind": kind, "object": "mug" if kind == "object" else None, "labelled": frames, "frames_with_gt": frames,
            "mean": mean}


def test_a_sweep_with_nothing_to_find_reads_as_not_scored_and_classes_count_their_frames():
    scores = {"iou": 0.5, "precision": 0.75, "recall": 0.6, "boundary_iou": 0.4, "boundary_f": 0.3, "images": 2}
    lines = sweeps_markdown({"background_00": _sweep("background", {}),
                             "arm_00": _sweep("arm", {"robot": scores}),
                             "old_arm": _sweep("arm", {"robot": {"iou": 1.0, "precision": 1.0, "recall": 1.0}})})
    rows = {line.split(" | ")[0].lstrip("| "): line for line in lines if line.startswith("| ") and "---" not in line}
    assert rows["background_00"] == "| background_00 | background |  | 3/3 | – | 0 | – | – | – | – | – |"
    assert rows["arm_00"] == "| arm_00 | arm |  | 3/3 | robot | 2 | 0.500 | 0.400 | 0.300 | 0.750 | 0.600 |"
    # An evaluation.json of a version before the boundary scores and the frame counts: "–" where a figure is missing.
    assert rows["old_arm"] == "| old_arm | arm |  | 3/3 | robot | – | 1.000 | – | – | 1.000 | 1.000 |"
    assert any("never 0" in line for line in lines)
