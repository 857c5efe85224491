"""Stage: no reading, no guess -- a pixel without a depth reading is labelled object only on positive evidence.

Real stereo depth has bands without a reading beside every depth edge: the background just beside a near surface is
seen by the reference imager but not by the second one (about f B (1/z_near - 1/z_far) px: 8 px for a 50 mm baseline,
a link at 1.75 m before a wall at 3 m), and dark, shiny or grazing surfaces read nothing. Beside the flange such a band
lies inside the held-object region; grown into by GrabCut's smoothing or a region growing through holes it becomes
"held object", and at 1.5-2 m, where an object is a few hundred to a few thousand pixels, a band beside a link is as
large as the object. So (both passes) a candidate object pixel without a reading stays object only where

1. the sweep's object model, rendered at the frame's pose, covers it (pass 2's ``covered``), or
2. behind a fixed camera whose static scene is known there (``static_scene``): its colour is not the scene's (a pixel
   showing the scene's own colour is the scene, whatever else says), or, where the scene is unknown,
3. it lies inside the outline of the candidate's pixels that *have* readings (their closing by ``outline_close_px``,
   holes filled: a dark stripe across a mug, a specular spot; and the rim ``outline_band_px`` wide that a depth edge
   costs on the object's own side) **and** its colour is likelier the object's (learned
   from those pixels with readings) than the local background's (the ring around the candidate, off the robot).

A pixel that fails these is not object. Pure functions over arrays; the thresholds are ``NoReadingConfig``'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .contract import REFERENCE_WIDTH_PX
from .errors import check_number
from .refine import fill_holes, grown_mask_box, scaled_kernel
from .static_scene import SceneChange

MIN_OUTLINE_BAND_PX = 2.0
"""The rim band is never narrower than this in the image's own pixels: a depth edge costs a reading on each side of it
whatever the image size (a 1 px rim at 160x120 is 4 px at 640, where ``outline_band_px`` says 3)."""
COLOUR_BINS = 8
"""Bins per RGB channel of the colour histograms (this rule's and the halo trim's, ``objectmask.trim_halo``)."""


@dataclass(frozen=True)
class NoReadingConfig:
    """When a pixel without a reading may be object (pixel sizes at 640 px wide, scaled with the image width)."""

    enabled: bool = True
    """Apply the rule (off: pixels without a reading are decided as before, by GrabCut and colour alone)."""
    outline_close_px: int = 9
    """The object's pixels with readings are closed by this kernel before their holes are filled: a gap between them
    up to this wide (a dark stripe, a specular spot, a stereo hole on the object's own face) is inside its outline, px
    at 640 wide. A shadow band beside a link lies outside the object, open to the background: not inside."""
    outline_band_px: float = 3.0
    """... and so is a pixel within this of that closed outline, px at 640 wide, at least 2 px: a depth edge costs the
    readings on both sides of it (structured light's correlation window, stereo's matching window: 1-2 px at 640;
    grazing incidence on a curved object's rim), so an object's own rim has none; at 160x120 that rim is a third of a
    small object's pixels. Colour decides it, as the rest."""
    background_ring_px: int = 12
    """The local background's colour is sampled in a ring this wide around the candidate object (off the robot), px
    at 640 wide: what a pixel without a reading would be if it were not object."""
    colour_odds: float = 1.0
    """A pixel inside the outline is object when the object's colour histogram finds its colour this many times
    likelier than the background ring's (1: the likelier one wins, as in ``objectmask.trim_halo``)."""
    min_samples_px: int = 10
    """Fewer object pixels with readings (or background ring pixels) than this make no colour model: then the outline
    alone decides (a small object 2 m away has a few dozen pixels; none at all of them with a reading: none kept)."""

    def __post_init__(self) -> None:
        for name in ("outline_close_px", "background_ring_px", "min_samples_px"):
            check_number(self, name, getattr(self, name), 0, integer=True)
        check_number(self, "colour_odds", self.colour_odds, 0, low_open=True)
        check_number(self, "outline_band_px", self.outline_band_px, 0)


def colour_index(rgb: np.ndarray) -> np.ndarray:
    """(H, W) int32 histogram bin of every pixel of ``rgb`` (H, W, 3) uint8 (``COLOUR_BINS`` per channel)."""
    bins = (rgb // (256 // COLOUR_BINS)).astype(np.int32)
    return (bins[..., 0] * COLOUR_BINS + bins[..., 1]) * COLOUR_BINS + bins[..., 2]


def colour_density(index: np.ndarray, where: np.ndarray) -> np.ndarray:
    """(COLOUR_BINS**3,) smoothed, normalised colour histogram of the pixels ``where`` (bool, ``index``'s shape)."""
    counts = np.bincount(index[where], minlength=COLOUR_BINS ** 3).astype(np.float64) + 0.5
    smoothed = cv2.GaussianBlur(counts.reshape(COLOUR_BINS, COLOUR_BINS ** 2), (3, 3), 0).ravel()
    return smoothed / smoothed.sum()


def supported_without_reading(obj: np.ndarray, depth_m: np.ndarray, rgb: np.ndarray, robot_here: np.ndarray,
                              config: NoReadingConfig = NoReadingConfig(),
                              covered: np.ndarray | None = None, change: SceneChange | None = None) -> np.ndarray:
    """``obj`` (H, W) bool less its pixels without a reading that have no positive evidence (module docstring).

    Args:
        obj: (H, W) bool candidate object pixels.
        depth_m: (H, W) float32 z-depth, m, NaN = no reading.
        rgb: (H, W, 3) uint8 the frame's image.
        robot_here: (H, W) bool pixels never sampled as background (the robot: its rendered meshes, the arm mask).
        covered: (H, W) bool where the object model rendered at the frame's pose covers the image (pass 2), or None.
        change: where the frame's colour is not the static scene's, and where that scene is known
            (``static_scene.scene_change``), or None (a moving camera).

    Returns:
        (H, W) bool, a subset of ``obj``: every pixel with a reading kept, a pixel without one kept where covered, or
        (scene known) not the scene's colour, or (scene unknown) inside the outline of the readings and likelier the
        object's colour.
    """
    if not config.enabled or not obj.any():
        return obj
    width = obj.shape[1]
    scale = width / REFERENCE_WIDTH_PX
    ring_px = max(1, round(config.background_ring_px * scale))
    close_kernel = scaled_kernel(config.outline_close_px, width)
    reach = ring_px + max(close_kernel.shape) + round(config.outline_band_px * scale) + 2
    v0, v1, u0, u1 = grown_mask_box(obj, reach)
    c = (slice(v0, v1), slice(u0, u1))
    candidate = obj[c]
    valid = np.isfinite(depth_m[c])
    without = candidate & ~valid
    if not without.any():
        return obj
    with_reading = candidate & valid
    keep = with_reading.copy()
    if covered is not None:
        keep |= without & covered[c]
    if change is not None:  # behind a fixed camera: the scene's colour decides wherever it is known
        keep |= without & change.changed[c]
        without = without & ~change.known[c]
    if with_reading.any() and without.any():
        closed = cv2.morphologyEx(with_reading.astype(np.uint8), cv2.MORPH_CLOSE, close_kernel).astype(bool)
        band_px = max(MIN_OUTLINE_BAND_PX, config.outline_band_px * scale)
        outline = cv2.distanceTransform((~fill_holes(closed)).astype(np.uint8), cv2.DIST_L2, 3) <= band_px
        inside = outline & without & ~keep
        outside = cv2.distanceTransform((~candidate).astype(np.uint8), cv2.DIST_L2, 3)
        ring = ~candidate & (outside <= ring_px) & ~robot_here[c]
        if inside.any() and with_reading.sum() >= config.min_samples_px and ring.sum() >= config.min_samples_px:
            index = colour_index(rgb[c])
            keep[inside] = colour_density(index, with_reading)[index[inside]] \
                > config.colour_odds * colour_density(index, ring)[index[inside]]
        else:  # too few samples for a colour model (a small object at 2 m): the outline alone decides
            keep |= inside
    out = obj.copy()
    out[c] = keep
    return out

