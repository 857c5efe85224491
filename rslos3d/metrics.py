"""Segmentation metrics against ground truth: per-image IoU, precision, recall per class; the paper's mIoU.

Classes are sets of label values: robot {1}, object {2}, foreground {1, 2} (arm + held object).
Pixels labelled 255 (ignore) in the ground truth are left out. A class is scored on an image
only when the ground truth has it; a missing prediction counts as empty.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from .contract import LABEL_IGNORE, LABEL_OBJECT, LABEL_ROBOT

CLASSES: dict[str, tuple[int, ...]] = {"robot": (LABEL_ROBOT,), "object": (LABEL_OBJECT,),
                                       "foreground": (LABEL_ROBOT, LABEL_OBJECT)}


def class_scores(prediction: np.ndarray, gt: np.ndarray, values: Iterable[int]) -> dict[str, float] | None:
    """IoU, precision and recall of one class on one image, or None when ``gt`` lacks the class.

    ``prediction`` and ``gt`` are (H, W) uint8 label images. Precision is 0 when nothing was predicted.
    """
    values = tuple(values)
    keep = gt != LABEL_IGNORE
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


def surface_scores(points_m: np.ndarray, vertices_m: np.ndarray, faces: np.ndarray,
                   thresholds_m: Iterable[float] = (0.005,), samples: int = 100_000, seed: int = 0,
                   surface_samples_m: np.ndarray | None = None) -> dict:
    """A fused cloud against the true surface: precision, recall, F-score at each threshold, Chamfer (mm).

    ``points_m`` (N, 3) and the true mesh (``vertices_m`` (V, 3), ``faces`` (F, 3)) in the same frame, metres.
    Precision: share of fused points within the threshold of the true surface (exact point-to-mesh
    distance, Open3D's RaycastingScene). Recall: share of ``samples`` points spread uniformly over
    the true surface with a fused point within the threshold; F is their harmonic mean. Chamfer is
    the sum of the two mean nearest-neighbour distances (fused -> surface samples and back, Open3D's
    ``compute_point_cloud_distance``), and ``chamfer_mean_mm`` their mean.
    The whole surface counts for recall, also the part the gripper hides in every view, unless
    ``surface_samples_m`` (M, 3) gives the surface points to score recall on (e.g. the observed ones).
    """
    if surface_samples_m is None:
        import open3d as o3d

        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(np.asarray(vertices_m, dtype=np.float32))
        mesh.triangle.indices = o3d.core.Tensor(np.asarray(faces, dtype=np.int32))
        o3d.utility.random.seed(seed)
        surface_samples_m = np.asarray(mesh.to_legacy().sample_points_uniformly(samples).points)
    return surface_scores_on(points_m, vertices_m, faces, surface_samples_m, [None], thresholds_m)[0]


def surface_scores_on(points_m: np.ndarray, vertices_m: np.ndarray, faces: np.ndarray, samples_m: np.ndarray,
                      subsets: Sequence[np.ndarray | None], thresholds_m: Iterable[float] = (0.005,)) -> list[dict]:
    """``surface_scores`` of one fused cloud (N, 3) against each of several subsets of the true-surface samples
    ``samples_m`` (M, 3) (``subsets``: (M,) bool each, None = all; e.g. the whole surface and its observed part):
    its distance to the mesh and the samples' distance to it computed once."""
    import open3d as o3d

    thresholds_m = tuple(thresholds_m)
    points = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        empty = {"points": 0, "chamfer_mm": None, "chamfer_mean_mm": None,
                 **{f"{key}@{1000 * t:g}mm": 0.0 for t in thresholds_m for key in ("precision", "recall", "fscore")}}
        return [dict(empty) for _ in subsets]
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices_m, dtype=np.float32)),
                        o3d.core.Tensor(np.asarray(faces, dtype=np.uint32)))
    to_surface = scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
    fused = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    samples_m = np.asarray(samples_m, np.float64).reshape(-1, 3)
    samples_to_fused = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(samples_m))
                                  .compute_point_cloud_distance(fused))
    results = []
    for subset in subsets:
        truth = samples_m if subset is None else samples_m[subset]
        to_fused = samples_to_fused if subset is None else samples_to_fused[subset]
        sampled = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(truth))
        to_samples = np.asarray(fused.compute_point_cloud_distance(sampled))
        scores = {"points": int(len(points)), "chamfer_mm": 1000 * float(to_samples.mean() + to_fused.mean()),
                  "chamfer_mean_mm": 500 * float(to_samples.mean() + to_fused.mean()),
                  "surface_distance_median_mm": 1000 * float(np.median(to_surface))}
        for t in thresholds_m:
            precision = float(np.mean(to_surface < t))
            recall = float(np.mean(to_fused < t))
            f = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
            scores.update({f"precision@{1000 * t:g}mm": precision, f"recall@{1000 * t:g}mm": recall,
                           f"fscore@{1000 * t:g}mm": f})
        results.append(scores)
    return results
