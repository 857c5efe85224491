"""COCO segmentations of masks and back (pure): compressed RLE encoded by pycocotools and decoded here, polygons
traced so that pycocotools' rasteriser gives back exactly the mask, any annotation's mask.

Polygons are traced on a 2x nearest-neighbour upsampling of the mask, so their vertices lie a quarter pixel inside the
pixel boundary and pycocotools' rasteriser (pixel centres) gives back exactly the mask (tested on disks, blobs, 1-pixel
lines).

pycocotools' ``mask.decode`` (and so ``COCO.annToMask``) emits a NumPy 2 DeprecationWarning on every call (its
``__array__`` lacks ``copy``), so masks are decoded here in NumPy (``rle_decode``, ``annotation_mask``); ``encode``,
``frPyObjects``, ``merge``, ``area``, ``toBbox``, ``iou`` and ``COCOeval`` are warning-free.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np
from pycocotools import mask as mask_utils


def rle_encode(mask: np.ndarray) -> dict:
    """COCO compressed RLE of an (H, W) bool/uint8 mask: ``{"size": [H, W], "counts": str}`` (JSON text)."""
    rle = mask_utils.encode(np.asfortranarray(mask, dtype=np.uint8))
    return {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")}


def rle_counts(counts: str | bytes) -> np.ndarray:
    """(n,) int64 run lengths of a compressed COCO RLE ``counts`` string (pycocotools' ``rleFrString``).

    Each count is coded in 5-bit groups, least significant first, as characters offset by 48;
    bit 0x20 says another group follows, bit 0x10 of the last group is the sign; from the third
    count on, each is stored as the difference to the count two before.
    """
    text = counts.decode("ascii") if isinstance(counts, bytes) else counts
    values: list[int] = []
    p, n = 0, len(text)
    while p < n:
        x, k, more = 0, 0, True
        while more:
            if p >= n:
                raise ValueError("truncated RLE counts string")
            c = ord(text[p]) - 48
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and c & 0x10:
                x |= -1 << (5 * k)
        if len(values) > 2:
            x += values[-2]
        values.append(x)
    return np.asarray(values, dtype=np.int64)


def rle_decode(rle: Mapping) -> np.ndarray:
    """(H, W) bool mask of a COCO RLE (compressed ``counts`` string or uncompressed list), in NumPy.

    Runs alternate 0, 1, 0, ... over the pixels in column-major order. ``ValueError`` when the
    runs do not add up to H x W.
    """
    height, width = (int(v) for v in rle["size"])
    counts = rle["counts"]
    runs = np.asarray(counts, dtype=np.int64) if isinstance(counts, list) else rle_counts(counts)
    if (runs < 0).any() or int(runs.sum()) != height * width:
        raise ValueError(f"RLE runs add up to {int(runs.sum())} px, expected {height}x{width} = {height * width}")
    flat = np.repeat((np.arange(len(runs)) % 2).astype(bool), runs)
    return flat.reshape(width, height).T


def polygons_to_rle(polygons: Sequence[Sequence[float]], height: int, width: int) -> dict:
    """The compressed RLE (bytes counts, as pycocotools returns) of the union of COCO ``polygons``."""
    valid = [list(map(float, p)) for p in polygons if len(p) >= 6 and len(p) % 2 == 0]
    if not valid:  # (a 4-number list would be read by frPyObjects as a box: never passed)
        return mask_utils.encode(np.zeros((height, width), np.uint8, order="F"))
    return mask_utils.merge(mask_utils.frPyObjects(valid, height, width))


def annotation_mask(annotation: Mapping, height: int, width: int) -> np.ndarray:
    """(H, W) bool mask of a COCO annotation's ``segmentation`` (polygons, RLE or uncompressed RLE).

    What ``COCO.annToMask`` gives, without pycocotools' decoder (and its DeprecationWarning).
    """
    segmentation = annotation["segmentation"]
    if isinstance(segmentation, list):
        return rle_decode(polygons_to_rle(segmentation, height, width))
    if isinstance(segmentation, dict) and "counts" in segmentation:
        size = [int(v) for v in segmentation.get("size", (height, width))]
        if size != [height, width]:
            raise ValueError(f"RLE size {size[1]}x{size[0]}, expected the image's {width}x{height}")
        return rle_decode(segmentation)
    raise ValueError("segmentation: expected a list of polygons or an RLE object")


def mask_polygons(mask: np.ndarray) -> tuple[list[list[float]], bool]:
    """COCO polygons of an (H, W) bool mask's outer boundaries, and whether the mask has holes.

    Contours are traced (``cv2.findContours``) on the mask upsampled 2x: each vertex is an
    upsampled boundary pixel's centre, ``(X + 0.5) / 2`` in image pixels, a quarter pixel inside
    the pixel edge, so every mask pixel's centre lies inside and every other one outside. Each
    polygon is a flat ``[x0, y0, x1, y1, ...]`` (u = column, v = row) with at least 3 points.
    """
    up = np.repeat(np.repeat(np.ascontiguousarray(mask, dtype=np.uint8), 2, axis=0), 2, axis=1)
    contours, hierarchy = cv2.findContours(up, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    polygons, holes = [], False
    for contour, (_, _, _, parent) in zip(contours, hierarchy[0] if hierarchy is not None else []):
        if parent >= 0:
            holes = True
            continue
        points = (contour.reshape(-1, 2).astype(np.float64) + 0.5) / 2.0
        if len(points) >= 3:
            polygons.append([float(v) for v in points.reshape(-1)])  # multiples of 0.25: exact in JSON
    return polygons, holes
