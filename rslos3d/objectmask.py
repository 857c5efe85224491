"""Stage: the object mask of a held-object frame, Mobject = open(Mfg AND NOT Marm, J3) (the paper's; collect's pass 1).

``Marm`` comes from the SRN (default) or from the robot's meshes rendered at FK
(``robot_render.visible_robot_mask``). The final label image is 2 on the object, 1 on the
rest of the foreground (the arm), 0 elsewhere.
"""

from __future__ import annotations

from collections.abc import Sequence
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
    min_object_px: int = 20
    """An object mask smaller than this (px at 640x480, scaled by area) is reported, not labelled: what is left of
    nothing after the opening J3 (specks of a few px). 50 skipped a 15 mm cube 1 m from the demo robot's camera in
    most frames where it was found (30-45 px at 640x480); pass 2's own floor is the same (``RelabelConfig``)."""
    model_occluder_margin_m: float = 0.02
    """A reading this much nearer than the rendered arm is an occluder (the object), m: the most the margin is, and
    what it is where the arm sweeps measured none (``occluder_from_arm_sweeps``)."""
    occluder_from_arm_sweeps: bool = True
    """The occluder margin is what the camera's arm sweeps measured: the median over their frames of how much nearer
    than the rendered hand the empty hand's own readings come (``occluder_quantile``), within ``occluder_min_m`` ..
    ``model_occluder_margin_m``. With a fixed 2 cm, a 15 mm cube in the hand lay "within the margin" of the palm
    behind it and was taken for the arm in every frame (the demo robot's structured-light camera, whose hand readings
    lie within 1-3 mm of its meshes); a real camera's noise and mesh error at 1.5 m keep the margin at 2 cm."""
    occluder_quantile: float = 0.99
    """The share of the empty hand's readings the margin lies in front of (unitless): a reading in front of the
    meshes by more than 99 % of the hand's own is taken as something held."""
    occluder_min_m: float = 0.004
    """The margin is never below this, m: a mesh's tessellation error (a few mm on the demo robot's and the Panda's
    visual meshes)."""
    occluder_min_readings: int = 200
    """An arm frame's margin is measured on at least this many of the hand's readings (px at 640x480, scaled by area):
    fewer, none from that frame."""
    occluder_over_srn: bool = True
    """Where a reading lies in front of the rendered robot by more than the margin, the SRN's arm mask is overruled
    there (the robot cannot be nearer than its own meshes say): a small object inside the fingers looks like the hand
    to an SRN trained on the hand. Only for a camera whose every arm frame kept the empty hand's readings within
    ``model_occluder_margin_m`` of its meshes (``srn_overruled``): where some arm frame's readings came nearer (the
    real Med7's ZED at 1 m: 0.5-2.5 cm, mesh error and noise; a D435 at 1.75 m: 5-30 cm), a reading in front of the
    mesh is not proof of anything held, and overruling the SRN there cost the Med7 seed-0 set 0.856 -> 0.805 and the far
    small set 0.360 -> 0.329. On the demo robot's camera (hand within 5 mm) it finds a 17 mm cube the SRN calls the
    hand: 0.08 -> 0.55."""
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
        for name in ("model_occluder_margin_m", "occluder_min_m"):
            check_number(self, name, getattr(self, name), 0)
        check_number(self, "occluder_quantile", self.occluder_quantile, 0, 1)
        check_number(self, "occluder_min_readings", self.occluder_min_readings, 1, integer=True)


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


def occluder_margin_m(hand_nearer_m: Sequence[float], config: ObjectConfig = ObjectConfig()) -> float | None:
    """The object sweeps' occluder margin (m) from the arm sweeps' ``hand_nearer_m`` of the same camera (m, one per
    arm frame; ``robot_check.nearer_quantile_m``): their median within ``occluder_min_m`` ..
    ``model_occluder_margin_m``; None (the fixed margin) where none was measured or ``occluder_from_arm_sweeps`` is
    off."""
    values = [v for v in hand_nearer_m if np.isfinite(v)]
    if not config.occluder_from_arm_sweeps or not values:
        return None
    return float(np.clip(np.median(values), config.occluder_min_m, config.model_occluder_margin_m))


def srn_overruled(hand_nearer_m: Sequence[float], config: ObjectConfig = ObjectConfig()) -> bool:
    """Whether depth overrules the SRN in front of the rendered robot for the camera whose arm frames measured
    ``hand_nearer_m`` (m each): ``occluder_over_srn`` and every measured frame's hand within
    ``model_occluder_margin_m`` of its meshes."""
    values = [v for v in hand_nearer_m if np.isfinite(v)]
    return config.occluder_over_srn and bool(values) and max(values) < config.model_occluder_margin_m
