"""Detector training samples: crops at the test scale and copy-paste of labelled instances.

A detector trained on sweep frames sees every object in the gripper, in front of the arm; the
scenes it must work in have objects on tables among clutter. Two standard remedies, both using
only the training labels (so a wrong label mask pastes wrong pixels, and the comparison of label
sources stays fair):

- crops: a square window of each training frame around one of its instances (or anywhere when it
  has none), at the frame's resolution, so training costs a fraction of a full frame while objects
  keep the size they have in full test images (the model scales both alike, ``FinetuneConfig.image_scale``);
- copy-paste (Dwibedi et al. 2017, "Cut, Paste and Learn", for robot instance detection; Ghiasi et
  al. 2021, "Simple Copy-Paste"): instances cut out of other training frames with their label masks,
  scaled and mirrored at random, pasted into the crop; instances they cover lose those pixels and are
  dropped when too little of them stays visible.

Images are (H, W, 3) uint8 RGB, masks (N, H, W) bool, labels (N,) int, boxes derived from masks
(x0 y0 x1 y1 px, exclusive end) at the end, so they always agree with the masks.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import cv2
import numpy as np

from .errors import ConfigError, check_number


@dataclass(frozen=True)
class CopyPasteConfig:
    """Crop and copy-paste settings."""

    crop_px: int | None = None
    """Side of the square training crop, px of the frame (None: whole frames)."""
    paste_max: int = 0
    """Up to this many instances pasted per training image (uniformly 0..paste_max; 0: no copy-paste)."""
    paste_scale_range: tuple[float, float] = (0.75, 1.33)
    """Pasted instances are scaled by a factor drawn log-uniformly from this range (objects in the scenes are
    nearer or farther than in the sweeps)."""
    min_visible_fraction: float = 0.3
    """An instance keeps its label only while at least this fraction of its pixels stays uncovered and inside the
    crop (Ghiasi et al. drop fully occluded ones; a sliver is not a recognisable object)."""
    min_box_px: int = 2
    """Instances whose box is narrower or lower than this after cropping are dropped."""

    def __post_init__(self) -> None:
        if self.crop_px is not None:  # None: whole frames
            check_number(self, "crop_px", self.crop_px, 16, integer=True)
        check_number(self, "paste_max", self.paste_max, 0, integer=True)
        # a pair whose bounds relate (low <= high): by hand; NaN, inf and bools refused as check_number refuses them
        try:
            low, high = self.paste_scale_range
        except (TypeError, ValueError):  # not a pair
            low = high = None
        finite = all(isinstance(f, numbers.Real) and not isinstance(f, bool) and math.isfinite(f) for f in (low, high))
        if not (finite and 0 < low <= high):
            raise ConfigError(self, "paste_scale_range", "a pair (low, high) of finite numbers with 0 < low <= high",
                              self.paste_scale_range)
        check_number(self, "min_visible_fraction", self.min_visible_fraction, 0, 1)

    @property
    def active(self) -> bool:
        return self.crop_px is not None or self.paste_max > 0


@dataclass(frozen=True)
class Instance:
    """One labelled instance cut out of a training frame: its box's pixels and mask."""

    rgb: np.ndarray
    """(h, w, 3) uint8, the instance's bounding box in the frame."""
    mask: np.ndarray
    """(h, w) bool, the label mask within that box."""
    label: int


def cut_instances(rgb: np.ndarray, masks: np.ndarray, labels: np.ndarray) -> list[Instance]:
    """The instances of one frame as pasteable patches (empty masks skipped)."""
    out = []
    for mask, label in zip(masks, labels):
        ys, xs = np.nonzero(mask)
        if len(ys) == 0:
            continue
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        out.append(Instance(rgb[y0:y1, x0:x1].copy(), mask[y0:y1, x0:x1].copy(), int(label)))
    return out


def boxes_of(masks: np.ndarray) -> np.ndarray:
    """(N, 4) float32 x0 y0 x1 y1 px (exclusive end) of (N, H, W) bool masks; zeros for empty masks."""
    boxes = np.zeros((len(masks), 4), np.float32)
    for i, mask in enumerate(masks):
        rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
        if len(rows):
            boxes[i] = (cols[0], rows[0], cols[-1] + 1, rows[-1] + 1)
    return boxes


def crop_window(shape: tuple[int, int], boxes: np.ndarray, crop_px: int,
                rng: np.random.Generator) -> tuple[int, int, int, int]:
    """(y0, x0, y1, x1) of a square window of side ``crop_px`` (clipped to the frame) holding the centre of one of
    ``boxes`` (N, 4 x0 y0 x1 y1) drawn at random, placed at random around it; anywhere when there are none."""
    height, width = shape
    side_y, side_x = min(crop_px, height), min(crop_px, width)
    if len(boxes):
        x0, y0, x1, y1 = boxes[rng.integers(len(boxes))]
        cy, cx = (y0 + y1) / 2, (x0 + x1) / 2
        top = int(np.clip(cy - rng.uniform(0.2, 0.8) * side_y, 0, height - side_y))
        left = int(np.clip(cx - rng.uniform(0.2, 0.8) * side_x, 0, width - side_x))
    else:
        top, left = int(rng.integers(0, height - side_y + 1)), int(rng.integers(0, width - side_x + 1))
    return top, left, top + side_y, left + side_x


def paste(rgb: np.ndarray, masks: np.ndarray, labels: np.ndarray, instance: Instance, scale: float, flip: bool,
          rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``instance`` scaled by ``scale`` (mirrored when ``flip``) pasted at a random place fully inside ``rgb``.

    Returns the new image, masks (the covered pixels taken from the others, the new one appended) and labels;
    the inputs unchanged when the scaled instance does not fit.
    """
    height, width = rgb.shape[:2]
    h = max(1, int(round(instance.rgb.shape[0] * scale)))
    w = max(1, int(round(instance.rgb.shape[1] * scale)))
    if h >= height or w >= width:
        return rgb, masks, labels
    patch = cv2.resize(instance.rgb, (w, h), interpolation=cv2.INTER_LINEAR)
    alpha = cv2.resize(instance.mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    if flip:
        patch, alpha = patch[:, ::-1], alpha[:, ::-1]
    if not alpha.any():
        return rgb, masks, labels
    top, left = int(rng.integers(0, height - h + 1)), int(rng.integers(0, width - w + 1))
    out = rgb.copy()
    region = out[top:top + h, left:left + w]
    region[alpha] = patch[alpha]
    new = np.zeros((height, width), bool)
    new[top:top + h, left:left + w] = alpha
    return out, np.concatenate([masks & ~new[None], new[None]]), np.append(labels, instance.label)


def training_sample(rgb: np.ndarray, masks: np.ndarray, labels: np.ndarray, bank: list[Instance],
                    config: CopyPasteConfig, rng: np.random.Generator
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One training sample: crop (``config.crop_px``), then 0..``paste_max`` instances from ``bank`` pasted.

    Args:
        rgb: (H, W, 3) uint8. masks: (N, H, W) bool. labels: (N,) int.
    Returns:
        (rgb, masks, labels, boxes): the sample, instances below ``min_visible_fraction`` or ``min_box_px`` removed,
        boxes (M, 4) float32 from the masks.
    """
    labels = np.asarray(labels, np.int64)
    areas = masks.sum(axis=(1, 2)).astype(np.float64)
    if config.crop_px is not None:
        top, left, bottom, right = crop_window(rgb.shape[:2], boxes_of(masks), config.crop_px, rng)
        rgb, masks = rgb[top:bottom, left:right], masks[:, top:bottom, left:right]
    if config.paste_max and bank:
        low, high = config.paste_scale_range
        for _ in range(int(rng.integers(0, config.paste_max + 1))):
            instance = bank[int(rng.integers(len(bank)))]
            scale = float(np.exp(rng.uniform(np.log(low), np.log(high))))
            before = len(masks)
            rgb, masks, labels = paste(rgb, masks, labels, instance, scale, bool(rng.uniform() < 0.5), rng)
            if len(masks) > before:
                areas = np.append(areas, masks[-1].sum())
    visible = masks.sum(axis=(1, 2))
    boxes = boxes_of(masks)
    keep = (visible >= config.min_visible_fraction * np.maximum(areas, 1)) & (visible > 0) & \
           (boxes[:, 2] - boxes[:, 0] >= config.min_box_px) & (boxes[:, 3] - boxes[:, 1] >= config.min_box_px)
    return np.ascontiguousarray(rgb), masks[keep], labels[keep], boxes[keep]
