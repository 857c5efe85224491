"""Segmentation metrics against ground truth: per-image IoU, precision, recall per class; the paper's mIoU.

Classes are sets of label values: robot {1}, object {2}, foreground {1, 2} (arm + held object).
Pixels labelled 255 (ignore) in the ground truth are left out. A class is scored on an image
only when the ground truth has it; a missing prediction counts as empty.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

CLASSES: dict[str, tuple[int, ...]] = {"robot": (1,), "object": (2,), "foreground": (1, 2)}
IGNORE = 255


def class_scores(prediction: np.ndarray, gt: np.ndarray, values: Iterable[int]) -> dict[str, float] | None:
    """IoU, precision and recall of one class on one image, or None when ``gt`` lacks the class.

    ``prediction`` and ``gt`` are (H, W) uint8 label images. Precision is 0 when nothing was predicted.
    """
    values = tuple(values)
    keep = gt != IGNORE
    truth = np.isin(gt, values) & keep
    if not truth.any():
        return None
    predicted = np.isin(prediction, values) & keep
    tp = int(np.sum(truth & predicted))
    fp = int(np.sum(predicted & ~truth))
    fn = int(np.sum(truth & ~predicted))
    return {
        "iou": tp / (tp + fp + fn),
        "precision": tp / (tp + fp) if tp + fp else 0.0,
        "recall": tp / (tp + fn),
        "gt_px": int(truth.sum()),
    }


def image_scores(prediction: np.ndarray, gt: np.ndarray) -> dict[str, dict[str, float]]:
    """Scores of every class present in ``gt``."""
    if prediction.shape != gt.shape:
        raise ValueError(f"prediction is {prediction.shape}, ground truth {gt.shape}")
    scores = {}
    for name, values in CLASSES.items():
        result = class_scores(prediction, gt, values)
        if result is not None:
            scores[name] = result
    return scores


def mean_scores(per_image: Iterable[Mapping[str, Mapping[str, float]]]) -> dict[str, dict[str, float]]:
    """Per class, the mean IoU, precision and recall over the images that have it (and their count)."""
    sums: dict[str, dict[str, list[float]]] = {}
    for scores in per_image:
        for name, values in scores.items():
            entry = sums.setdefault(name, {"iou": [], "precision": [], "recall": []})
            for key in entry:
                entry[key].append(values[key])
    return {name: {**{k: float(np.mean(v)) for k, v in entry.items()}, "images": len(entry["iou"])}
            for name, entry in sums.items()}
