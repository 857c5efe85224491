"""Segmentation metrics against ground truth: per-image IoU, precision, recall and boundary IoU per class; the
paper's mIoU.

Classes are sets of label values: robot {1}, object {2}, foreground {1, 2} (arm + held object).
Pixels labelled 255 (ignore) in the ground truth are left out. A class is scored on an image
only when the ground truth has it; a missing prediction counts as empty.

Boundary IoU (Cheng, Girshick, Dollar, Berg, Kirillov, CVPR 2021) is the IoU of the two masks' inner bands: the
pixels of a mask within ``d`` px (chessboard distance) of its outline or the image's edge, ``d`` =
``BOUNDARY_DILATION_RATIO`` of the image diagonal, as their ``boundary-iou-api`` computes it (erosion by a 3x3 square
``d`` times after a 1 px zero pad). Region IoU hardly moves when an outline is jagged or a thin handle is lost;
boundary IoU does, which is what a detector trained on the labels learns from. On objects a few thousand pixels
large the band is most of the object and boundary IoU comes close to region IoU, so the outline is also scored
alone: the boundary F-score (Martin et al. 2004, DAVIS's ``F``) of the masks' 1 px outlines matched within
``BOUNDARY_F_TOLERANCE_RATIO`` of the diagonal (2 px at 640x480); the image's edge is no outline there.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import cv2
import numpy as np

from .contract import LABEL_IGNORE, LABEL_OBJECT, LABEL_ROBOT

CLASSES: dict[str, tuple[int, ...]] = {"robot": (LABEL_ROBOT,), "object": (LABEL_OBJECT,),
                                       "foreground": (LABEL_ROBOT, LABEL_OBJECT)}


BOUNDARY_DILATION_RATIO = 0.02
"""Boundary IoU's band width as a share of the image diagonal (Cheng et al. 2021: 0.02; 16 px at 640x480, 29 px at
1280x720)."""


def boundary_width_px(shape: tuple[int, ...]) -> int:
    """Boundary IoU's band width ``d`` (px, >= 1) for an image of ``shape`` (H, W, ...)."""
    return max(1, int(round(BOUNDARY_DILATION_RATIO * float(np.hypot(shape[0], shape[1])))))


def boundary_band(mask: np.ndarray, width_px: int) -> np.ndarray:
    """(H, W) bool: the pixels of ``mask`` (H, W) bool within ``width_px`` (chessboard distance) of a pixel outside it
    or of the image's edge (``boundary-iou-api``'s ``mask_to_boundary``), computed in the mask's box (outside it
    nothing is eroded into)."""
    band = np.zeros(mask.shape, bool)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return band
    v0, v1, u0, u1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    crop = np.pad(mask[v0:v1, u0:u1].astype(np.uint8), 1)  # zeros past the box (or the image's edge) erode inward
    size = 2 * width_px + 1
    inner = cv2.erode(crop, np.ones((size, size), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    band[v0:v1, u0:u1] = (crop > inner)[1:-1, 1:-1]
    return band


def boundary_iou(prediction: np.ndarray, truth: np.ndarray, keep: np.ndarray | None = None,
                 width_px: int | None = None) -> float:
    """Boundary IoU of two (H, W) bool masks (module docstring), over the pixels ``keep`` (H, W) bool (None: all;
    the bands are taken from the whole masks, then the pixels not kept left out); ``width_px``: the band's width
    (None: ``boundary_width_px``). 1 when neither mask has a band pixel."""
    width = boundary_width_px(truth.shape) if width_px is None else width_px
    a, b = boundary_band(prediction, width), boundary_band(truth, width)
    if keep is not None:
        a, b = a & keep, b & keep
    union = int(np.sum(a | b))
    return float(np.sum(a & b) / union) if union else 1.0


BOUNDARY_F_TOLERANCE_RATIO = 0.0025
"""The boundary F-score's match tolerance as a share of the image diagonal: 2 px at 640x480, 4 px at 1280x720 (a
jagged halo one or two pixels wide fails it, an outline off by a pixel passes)."""


def outline(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels of ``mask`` (H, W) bool with a 4-neighbour outside it (not the image's edge)."""
    inner = cv2.erode(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)),
                      borderType=cv2.BORDER_REPLICATE)
    return mask & ~inner.astype(bool)


def boundary_fscore(prediction: np.ndarray, truth: np.ndarray, keep: np.ndarray | None = None,
                    tolerance_px: float | None = None) -> float:
    """Boundary F-score of two (H, W) bool masks (module docstring): the harmonic mean of the share of the
    prediction's outline within ``tolerance_px`` (None: ``BOUNDARY_F_TOLERANCE_RATIO`` of the diagonal) of the
    truth's outline and the reverse, outline pixels outside ``keep`` (H, W) bool left out. 1 when neither mask has an
    outline, 0 when only one has."""
    if tolerance_px is None:
        tolerance_px = BOUNDARY_F_TOLERANCE_RATIO * float(np.hypot(truth.shape[0], truth.shape[1]))
    a, b = outline(prediction), outline(truth)
    if keep is not None:
        a, b = a & keep, b & keep
    if not a.any() and not b.any():
        return 1.0
    if not a.any() or not b.any():
        return 0.0
    # In the box of both outlines: it holds every pixel of each, so a distance to the nearest of them is the same
    # as over the whole image (an exact Euclidean transform), at the cost of the outlines' pixels, not the frame's.
    rows, cols = np.flatnonzero((a | b).any(axis=1)), np.flatnonzero((a | b).any(axis=0))
    box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    a, b = a[box], b[box]
    to_a = cv2.distanceTransform((~a).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    to_b = cv2.distanceTransform((~b).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    precision = float(np.mean(to_b[a] <= tolerance_px))
    recall = float(np.mean(to_a[b] <= tolerance_px))
    return 2 * precision * recall / (precision + recall) if precision + recall else 0.0


def class_scores(prediction: np.ndarray, gt: np.ndarray, values: Iterable[int],
                 image_shape: tuple[int, ...] | None = None) -> dict[str, float] | None:
    """IoU, precision, recall, boundary IoU and boundary F of one class on one image, or None when ``gt`` lacks the
    class.

    ``prediction`` and ``gt`` are (H, W) uint8 label images. Precision is 0 when nothing was predicted. The boundary
    bands are the class's outlines in each image where it meets another known label (an ignore region is no
    outline), less the ignored pixels. ``image_shape``: the whole image's (H, W) where the two are a crop of it (the
    boundary widths follow its diagonal; ``image_scores``); None: theirs.
    """
    shape = image_shape or gt.shape
    width_px = boundary_width_px(shape)
    tolerance_px = BOUNDARY_F_TOLERANCE_RATIO * float(np.hypot(shape[0], shape[1]))
    values = tuple(values)
    keep = gt != LABEL_IGNORE
    in_gt = _of_class(gt, values)
    truth = in_gt & keep
    if not truth.any():
        return None
    in_prediction = _of_class(prediction, values)
    predicted = in_prediction & keep
    # An outline runs only where the class meets a known other label: against ignored pixels it is unknown (they
    # count as the class in both images for the bands and outlines, then leave them with ``keep``).
    whole_prediction, whole_truth = in_prediction | ~keep, in_gt | ~keep
    boundary = boundary_iou(whole_prediction, whole_truth, keep, width_px)
    outline_f = boundary_fscore(whole_prediction, whole_truth, keep, tolerance_px)
    tp = int(np.sum(truth & predicted))
    fp = int(np.sum(predicted & ~truth))
    fn = int(np.sum(truth & ~predicted))
    return {
        "iou": tp / (tp + fp + fn),
        "precision": tp / (tp + fp) if tp + fp else 0.0,
        "recall": tp / (tp + fn),
        "boundary_iou": boundary,
        "boundary_f": outline_f,
        "gt_px": int(truth.sum()),
    }


def _of_class(labels: np.ndarray, values: tuple[int, ...]) -> np.ndarray:
    """(H, W) bool: the pixels of ``labels`` whose value is one of ``values`` (one comparison for a single value:
    ``np.isin``'s sort is most of a frame's scoring at 1280x720)."""
    return labels == values[0] if len(values) == 1 else np.isin(labels, values)


def image_scores(prediction: np.ndarray, gt: np.ndarray) -> dict[str, dict[str, float]]:
    """Scores of every class present in ``gt``.

    Computed in the box of both images' labelled pixels (robot, object, ignored) grown past the boundary band's
    width: outside it both are background, which no class counts and no band or outline reaches, so the scores are
    the whole image's, at the cost of the robot's and the object's pixels (issue 34)."""
    if prediction.shape != gt.shape:
        raise ValueError(f"prediction is {prediction.shape}, ground truth {gt.shape}")
    labelled = (prediction != 0) | (gt != 0)
    rows, cols = np.flatnonzero(labelled.any(axis=1)), np.flatnonzero(labelled.any(axis=0))
    if len(rows) == 0:
        return {}  # no class in gt
    margin = boundary_width_px(gt.shape) + 2
    box = (slice(max(rows[0] - margin, 0), min(rows[-1] + 1 + margin, gt.shape[0])),
           slice(max(cols[0] - margin, 0), min(cols[-1] + 1 + margin, gt.shape[1])))
    scores = {}
    for name, values in CLASSES.items():
        result = class_scores(prediction[box], gt[box], values, gt.shape)
        if result is not None:
            scores[name] = result
    return scores


def mean_scores(per_image: Iterable[Mapping[str, Mapping[str, float]]]) -> dict[str, dict[str, float]]:
    """Per class, the mean IoU, precision, recall, boundary IoU and boundary F over the images that have it (and their
    count)."""
    sums: dict[str, dict[str, list[float]]] = {}
    for scores in per_image:
        for name, values in scores.items():
            entry = sums.setdefault(name, {"iou": [], "precision": [], "recall": [], "boundary_iou": [],
                                           "boundary_f": []})
            for key in entry:
                if key in values:  # an evaluation.json of a version before boundary IoU has none
                    entry[key].append(values[key])
    return {name: {**{k: float(np.mean(v)) for k, v in entry.items() if v}, "images": len(entry["iou"])}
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
