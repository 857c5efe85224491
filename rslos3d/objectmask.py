"""Stage: the object mask of a held-object frame, Mobject = open(Mfg AND NOT Marm, J3) (the paper's; collect's pass 1).

``Marm`` comes from the SRN (default) or from the robot's meshes rendered at FK
(``robot_render.visible_robot_mask``). The final label image is 2 on the object, 1 on the
rest of the foreground (the arm), 0 elsewhere.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .contract import LABEL_BACKGROUND, LABEL_OBJECT, LABEL_ROBOT
from .errors import check_number
from .no_reading import NoReadingConfig, colour_density, colour_index
from .refine import distance_px, inside_distance_px, scaled_kernel


@dataclass(frozen=True)
class ObjectConfig:
    """Parameters of the subtraction (pixel sizes at 640 px wide, scaled with the image width)."""

    open_px: int = 3
    """Opening kernel J3 applied to Mfg AND NOT Marm (paper)."""
    min_object_px: int = 50
    """An object mask smaller than this (px at 640x480, scaled by area) is reported, not labelled."""
    model_occluder_margin_m: float = 0.02
    """``--arm-mask model``: a reading this much nearer than the rendered arm is an occluder (the object), m."""
    halo_by_colour: bool = True
    """Where the camera spreads depth past outlines (its halo, measured on the robot's outline in the arm sweeps), the
    object's outline within that halo is decided by colour (``trim_halo``), in pass 1 and pass 2."""
    held_region_only: bool = True
    """Keep object pixels only where a held object can be (inside the foreground's held-object
    sphere in 3D). Beyond the paper: an arm pixel the SRN misses far from the hand is not object."""
    subtract_model_surface: bool = True
    """Where the URDF has meshes, the robot rendered at FK (the learned hand included) is arm wherever no reading is
    nearer than it by ``model_occluder_margin_m``, whatever ``Marm`` says (Marm = the SRN's OR the model's): an SRN
    trained on a few real arm frames misses parts of the arm next to the object, and an unmodelled tool is rendered
    once it is learned."""
    no_reading: NoReadingConfig = field(default_factory=NoReadingConfig)
    """Object pixels without a depth reading only on positive evidence (``no_reading``): pass 1 has no object model,
    so a pixel without a reading is object only inside the outline of the object's readings and of its colour."""

    def __post_init__(self) -> None:
        for name in ("open_px", "min_object_px"):
            check_number(self, name, getattr(self, name), 0, integer=True)
        check_number(self, "model_occluder_margin_m", self.model_occluder_margin_m, 0)


def object_mask(foreground: np.ndarray, arm: np.ndarray, config: ObjectConfig = ObjectConfig(),
                held_region: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool Mobject from the foreground Mfg, the arm mask Marm and (optionally) the held region, all (H, W)
    bool."""
    width = foreground.shape[1]
    remainder = foreground & ~arm
    if config.held_region_only and held_region is not None:
        remainder &= held_region
    remainder = remainder.astype(np.uint8)
    return cv2.morphologyEx(remainder, cv2.MORPH_OPEN, scaled_kernel(config.open_px, width)).astype(bool)


def compose_labels(foreground: np.ndarray, obj: np.ndarray) -> np.ndarray:
    """(H, W) uint8 labels: 2 on ``obj``, 1 on the rest of ``foreground``, 0 elsewhere."""
    labels = np.where(foreground, LABEL_ROBOT, LABEL_BACKGROUND).astype(np.uint8)
    labels[obj] = LABEL_OBJECT
    return labels


def trim_halo(obj: np.ndarray, rgb: np.ndarray, halo_px: float, robot_here: np.ndarray) -> np.ndarray:
    """``obj`` (h, w) bool (``rgb`` (h, w, 3) uint8, ``robot_here`` (h, w) bool: pixels never taken as background
    samples) without the pixels within ``halo_px`` of its outline whose colour is likelier the
    background's than the object's: a stereo camera spreads the object's depth that far onto the background, whose
    colour the pixels keep. The colour models are the object's core (deeper inside than the halo) and the ring just
    outside it (not on the robot), as smoothed RGB histograms; pixel by pixel, no smoothing term: a thin handle's
    own pixels stay. An object without a core (thinner than twice the halo) is left as it is."""
    inside = inside_distance_px(obj)
    outside = distance_px(obj, 2 * halo_px + 2)
    ring = obj & (inside <= halo_px)
    core = obj & (inside > halo_px)
    around = ~obj & (outside <= 2 * halo_px + 2) & ~robot_here
    if not ring.any() or core.sum() < 10 or around.sum() < 10:
        return obj
    index = colour_index(rgb)
    trimmed = obj.copy()
    trimmed[ring] = colour_density(index, core)[index[ring]] > colour_density(index, around)[index[ring]]
    return trimmed
