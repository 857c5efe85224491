"""Stage: the depth foreground checked against the robot's model (its visual meshes rendered at FK), and the residuals.

Depth alone gets a robot's outline wrong in two ways the model does not: stereo depth "bleeds" past
the arm's edge onto the background behind it (foreground fattening, a halo of 3-20 px at 1280x720
in front of bright, textureless walls), and dark or shiny parts read no depth at all (a black ring
near the base). Where the URDF has visual meshes, ``check_robot_mask`` therefore

1. **bounds** the refined foreground by the rendered silhouette grown by ``tolerance_px`` (rendering,
   mesh and calibration error): the halo outside it goes;
2. **keeps unmodelled parts** that touch the arm in 3D (a tool on the flange, a cable, the held
   object): foreground pieces reaching farther than ``attached_reach_px`` from the silhouette (farther
   than any halo) stay whole, with the pixels of the halo band next to them;
3. **fills** the silhouette where the sensor read nothing, or read the model's own surface (within
   ``agree_margin_m``), and nothing nearer hides it: the pixels depth could not give the region growing.

``model_residuals`` compares model and measurement per frame (silhouette IoU, median depth residual on
the silhouette): a bumped camera or a wrong joint reading shows as a frame far from its sweep's median
(``drift_flags``). Nothing here reads or writes files.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .contract import REFERENCE_WIDTH_PX
from .errors import ConfigError, check_number
from .refine import distance_px, scaled_kernel
from .robot_render import visible_silhouette

NO_DEPTH_M = 1e6
"""Stands for "no surface here" in min filters (OpenCV's morphology clamps infinities)."""


@dataclass(frozen=True)
class ModelCheckConfig:
    """How the robot model checks the depth foreground (pixel sizes at 640 px wide, scaled with the image width)."""

    enabled: bool = True
    """Check the foreground against the rendered robot where the URDF has visual meshes (``collect
    --no-model-prior`` turns it off: the depth foreground as it is, the paper's)."""
    tolerance_px: float = 1.0
    """The silhouette bound is the rendered silhouette grown by this (Euclidean), px: chosen on stereo synthetic arm
    sweeps (Panda, bright room; demo robot, side light) with the camera off by 2 mm / 0.2 and 4 mm / 0.4 degrees:
    0, 1, 1.5, 2, 3 px gave robot IoU 0.947, 0.945 (the best worst frames), 0.942, 0.934, 0.922."""
    attached_reach_px: float = 12.0
    """Foreground pieces reaching farther than this outside the bound are unmodelled parts touching the arm (kept),
    px: above the widest stereo halo (10 px at 640 wide, 20 at 1280x720 on the real frames)."""
    min_attached_px: int = 40
    """... and holding at least this many pixels beyond that reach (px at 640x480, scaled by area): specks of
    halo on a wall corner are not a tool."""
    agree_margin_m: float = 0.02
    """A reading within this of the rendered surface lies on the robot, m (stereo error at 1.5 m with 5 cm baseline
    is about 1.4 cm; structured light about 5 mm)."""
    occluder_margin_m: float = 0.02
    """A reading nearer than the rendered surface by more than this is something in front of the robot, m."""
    render_margin_px: int = 32
    """The robot is rendered only in the foreground's box grown by this, px at 640 wide (it is all the check needs)."""
    drift_iou_drop: float = 0.1
    """A frame whose silhouette IoU is this far below its sweep's median is flagged (unitless)."""
    halo_search_px: int = 16
    """The sensor's halo past the robot's outline (``halo_width_px``) is measured up to this far out, px at 640 wide
    (the stereo halo is 1.5-10 px at 640 wide: ``synth.noise.StereoNoiseConfig``)."""
    outline_by_colour: bool = True
    """Arm sweeps: the robot label's outline within the frame's measured halo plus ``tolerance_px`` is decided by
    colour (``objectmask.trim_halo``: the label's core against the ring outside it), as the object's is: the sensor's
    halo and the render's overhang (calibration and mesh error) keep depth's and the model's outline a few px too fat.
    Chosen on panda_far's arm sweep (synthetic stereo, 4.5 px halo, camera 4 mm / 0.3 deg off: robot IoU 0.908 ->
    0.947), checked on the real Med7 frames against their SAM2 masks (0.923 -> 0.932, worst frame 0.894 -> 0.908)."""
    drift_depth_m: float = 0.015
    """... or whose median depth residual is this far from the sweep's median, m (a bumped camera: about 1 cm
    per degree at 0.6 m)."""

    def __post_init__(self) -> None:
        for name in ("tolerance_px", "attached_reach_px", "agree_margin_m", "occluder_margin_m", "drift_iou_drop",
                     "drift_depth_m"):
            check_number(self, name, getattr(self, name), 0)
        if self.attached_reach_px < self.tolerance_px:  # a relation of two fields: the bound is named
            raise ConfigError(self, "attached_reach_px", f"a finite number >= tolerance_px ({self.tolerance_px:g})",
                              self.attached_reach_px)
        check_number(self, "min_attached_px", self.min_attached_px, 1, integer=True)
        for name in ("render_margin_px", "halo_search_px"):
            check_number(self, name, getattr(self, name), 0, integer=True)


@dataclass(frozen=True)
class ModelResiduals:
    """Model against measurement in one frame.

    silhouette_iou: IoU of the rendered, unoccluded silhouette with the measured foreground near it (unitless);
    depth_residual_m: median of measured minus rendered z-depth over the silhouette's readings that lie within
    ``occluder_margin_m`` in front of it or behind it (m; NaN when none); model_px: the silhouette's pixels.
    """

    silhouette_iou: float
    depth_residual_m: float
    model_px: int
    halo_px: float = 0.0
    """The sensor's halo past the silhouette (``halo_width_px``), px of this image; 0 where it was not measured."""
    hand_nearer_m: float = float("nan")
    """Arm sweeps: how much nearer than the rendered hand the empty hand's own readings come (``nearer_quantile_m``
    over the hand's readings, m): mesh error, noise and calibration together; NaN where not measured."""

    @classmethod
    def from_dict(cls, data: dict) -> ModelResiduals:
        """The inverse of ``to_dict`` (report.json's per-frame ``model``)."""
        depth, nearer = data["depth_residual_m"], data.get("hand_nearer_m")
        return cls(data["silhouette_iou"], float("nan") if depth is None else depth, data["model_px"],
                   float(data.get("halo_px") or 0.0), float("nan") if nearer is None else float(nearer))

    def to_dict(self) -> dict:
        fields = {"silhouette_iou": round(self.silhouette_iou, 4),
                  "depth_residual_m": None if not np.isfinite(self.depth_residual_m) else round(self.depth_residual_m,
                                                                                                5),
                  "model_px": self.model_px, "halo_px": round(self.halo_px, 2)}
        if np.isfinite(self.hand_nearer_m):
            fields["hand_nearer_m"] = round(self.hand_nearer_m, 5)
        return fields


def _grow(mask: np.ndarray, radius_px: float) -> np.ndarray:
    """``mask`` (H, W) bool grown by every pixel whose centre lies within ``radius_px`` (Euclidean) of it."""
    if radius_px <= 0 or not mask.any():
        return mask
    return distance_px(mask, radius_px) <= radius_px


def check_robot_mask(foreground: np.ndarray, model_depth_m: np.ndarray, depth_m: np.ndarray,
                     config: ModelCheckConfig = ModelCheckConfig(), keep: np.ndarray | None = None,
                     halo_px: float = 0.0) -> np.ndarray:
    """The refined foreground checked against the rendered robot (module docstring).

    Args:
        foreground: (H, W) bool, the refined depth foreground (robot and anything attached).
        model_depth_m: (H, W) float32 z-depth of the rendered robot (camera frame), NaN where no link is hit.
        depth_m: (H, W) float32 measured z-depth, m, NaN = no reading.
        keep: (H, W) bool or None: pixels the bound never removes (object sweeps: the held-object region), but for
            the sensor's halo: readings within ``halo_px`` (the camera's, px of this image) of the silhouette on the
            span of the robot's depths there.

    Returns:
        (H, W) bool: the checked foreground.
    """
    scale = foreground.shape[1] / REFERENCE_WIDTH_PX
    silhouette = np.isfinite(model_depth_m)
    if not silhouette.any():
        return foreground
    # One transform for the bound, the reach and the halo, exact as far as the farthest of them.
    distance = distance_px(silhouette, max(config.attached_reach_px * scale, halo_px + config.tolerance_px * scale))
    bound = distance <= config.tolerance_px * scale
    outside = foreground & ~bound
    checked = foreground & bound
    if outside.any():
        far = outside & (distance > config.attached_reach_px * scale)
        count, pieces, stats, _ = cv2.connectedComponentsWithStats(outside.astype(np.uint8), connectivity=8)
        if far.any() and count > 1:
            far_px = np.bincount(pieces[far], minlength=count)
            attached = far_px >= max(1, round(config.min_attached_px * scale * scale))
            attached[0] = False
            # An unmodelled part's pixels beyond the halo's reach stay, and the band between them and the arm (its
            # edge), not the rest of the piece: a halo ring round the whole arm joins the tool's piece too.
            parts = far & attached[pieces]
            checked |= parts | (outside & attached[pieces] & _grow(parts, config.attached_reach_px * scale))
        if keep is not None:
            kept = outside & keep
            if halo_px > 0:
                reach = int(np.ceil(halo_px + config.tolerance_px * scale))
                window = np.ones((2 * reach + 1, 2 * reach + 1), np.uint8)
                nearest = cv2.erode(np.where(silhouette, model_depth_m, NO_DEPTH_M).astype(np.float32), window)
                farthest = cv2.dilate(np.where(silhouette, model_depth_m, -NO_DEPTH_M).astype(np.float32), window)
                on_robot_depth = (depth_m >= nearest - config.agree_margin_m) & \
                    (depth_m <= farthest + config.agree_margin_m)
                kept &= ~((distance <= halo_px + config.tolerance_px * scale) & on_robot_depth)
            checked |= kept
    agree = np.abs(depth_m - model_depth_m) <= config.agree_margin_m
    no_reading = ~np.isfinite(depth_m)
    checked |= silhouette & (agree | no_reading)
    return checked


def model_residuals(foreground: np.ndarray, model_depth_m: np.ndarray, depth_m: np.ndarray,
                    config: ModelCheckConfig = ModelCheckConfig()) -> ModelResiduals:
    """Silhouette IoU and median depth residual of one frame (``ModelResiduals``; its halo is measured apart,
    ``halo_width_px``); arrays as in ``check_robot_mask``, ``foreground`` the measurement (before the check)."""
    scale = foreground.shape[1] / REFERENCE_WIDTH_PX
    visible = visible_silhouette(model_depth_m, depth_m, config.occluder_margin_m)
    near = foreground & _grow(np.isfinite(model_depth_m), config.attached_reach_px * scale)
    union = int((visible | near).sum())
    iou = float((visible & near).sum() / union) if union else float("nan")
    inner = visible & (cv2.erode(visible.astype(np.uint8), scaled_kernel(5, foreground.shape[1])) > 0)
    residual = (depth_m - model_depth_m)[inner & np.isfinite(depth_m)]
    residual = residual[residual <= 0.1]  # readings far behind the model are the background through a gap
    return ModelResiduals(iou, float(np.median(residual)) if residual.size else float("nan"), int(visible.sum()))


def nearer_quantile_m(depth_m: np.ndarray, robot_depth_m: np.ndarray, region: np.ndarray, quantile: float,
                      min_readings: int) -> float:
    """How much nearer than the rendered robot its own readings come inside ``region``: the ``quantile`` of rendered
    minus measured z-depth (m, positive = the reading in front of the mesh) over the region's readings on the render,
    NaN with fewer than ``min_readings`` of them. Measured on the empty hand of arm sweeps, it is what a reading in
    front of the hand's mesh can be without anything held: mesh error, the sensor's noise at that range and
    calibration, all at once. Arrays (H, W): ``depth_m`` / ``robot_depth_m`` float z-depth (NaN: none), ``region``
    bool."""
    nearer = (robot_depth_m - depth_m)[region & np.isfinite(robot_depth_m) & np.isfinite(depth_m)]
    if nearer.size < max(min_readings, 1):
        return float("nan")
    return float(np.quantile(nearer, quantile))


HALO_SECTORS = 8
"""Directions the robot's outline is split into for the halo (``halo_width_px``)."""


def halo_width_px(depth_m: np.ndarray, robot_depth_m: np.ndarray, region: np.ndarray, bias_m: float, search_px: int,
                  agree_m: float) -> float:
    """Equivalent width (px) of the sensor's halo past a rendered robot's outline inside ``region`` (stereo
    foreground fattening): over rings 1..``search_px`` px outside the silhouette (``robot_depth_m`` finite), the share
    of readings on the robot's depth (within ``agree_m`` of the span of rendered depths within ``search_px``, after
    ``bias_m``, the median measured minus rendered depth), less the same share far out (background that happens to
    lie at that depth), summed. The outline is split by the direction it faces into ``HALO_SECTORS`` sectors and the
    lower quartile over them is taken: a halo grows the measured outline on every side, a calibration offset only on
    the side it moves the robot to (the render overhangs the robot on the other side, where nothing grows).

    Args:
        depth_m: (H, W) float32 measured z-depth, m, NaN = no reading.
        robot_depth_m: (H, W) float32 rendered robot z-depth, NaN off the robot.
        region: (H, W) bool where the outline is looked at (rings are taken within ``search_px`` of it).
    """
    if not (region & np.isfinite(robot_depth_m)).any():
        return 0.0
    # Only the region's box grown by the search matters (the rest lies farther than search_px from its outline).
    rows, cols = np.flatnonzero(region.any(axis=1)), np.flatnonzero(region.any(axis=0))
    pad = 2 * search_px + 2
    crop = (slice(max(rows[0] - pad, 0), rows[-1] + 1 + pad), slice(max(cols[0] - pad, 0), cols[-1] + 1 + pad))
    depth_m, robot_depth_m, region = depth_m[crop], robot_depth_m[crop], region[crop]
    silhouette = np.isfinite(robot_depth_m)
    outside = cv2.distanceTransform((~silhouette).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    kernel = np.ones((2 * search_px + 1, 2 * search_px + 1), np.uint8)
    nearest = cv2.erode(np.where(silhouette, robot_depth_m, NO_DEPTH_M).astype(np.float32), kernel)
    farthest = cv2.dilate(np.where(silhouette, robot_depth_m, -NO_DEPTH_M).astype(np.float32), kernel)
    near_region = cv2.dilate(region.astype(np.uint8), kernel).astype(bool)
    valid = near_region & np.isfinite(depth_m) & ~silhouette & (outside <= search_px)
    # A halo pixel takes the depth of the nearer surface within its matching window: anywhere in the span of the
    # robot's depths around it (a link's front lies centimetres nearer than its outline).
    on_depth = valid & (depth_m - bias_m >= nearest - agree_m) & (depth_m - bias_m <= farthest + agree_m)
    if not valid.any():
        return 0.0
    # The direction each ring pixel lies in from the outline: the distance's gradient.
    angle = np.arctan2(cv2.Sobel(outside, cv2.CV_32F, 0, 1), cv2.Sobel(outside, cv2.CV_32F, 1, 0))
    sector = ((angle[valid] + np.pi) / (2 * np.pi) * HALO_SECTORS).astype(np.int64) % HALO_SECTORS
    ring = np.clip(np.ceil(outside[valid]).astype(np.int64), 1, search_px) - 1
    cell = sector * search_px + ring  # one bin per (sector, ring): counted in one pass
    counts = np.bincount(cell, minlength=HALO_SECTORS * search_px).reshape(HALO_SECTORS, search_px)
    hits = np.bincount(cell, weights=on_depth[valid], minlength=HALO_SECTORS * search_px).reshape(HALO_SECTORS,
                                                                                                    search_px)
    tail = max(1, search_px // 4)
    widths = []
    for k in range(HALO_SECTORS):
        shares = np.where(counts[k] >= 10, hits[k] / np.maximum(counts[k], 1), np.nan)
        if np.isnan(shares[:tail]).any() or np.isnan(shares[-tail:]).all():
            continue  # this side of the outline is not seen (cut by the image, no readings)
        floor = float(np.nanmean(shares[-tail:]))
        widths.append(float(np.nansum(np.maximum(shares - floor, 0.0))))
    return float(np.percentile(widths, 25)) if widths else 0.0


def drift_flags(residuals: dict[str, ModelResiduals], config: ModelCheckConfig = ModelCheckConfig()) -> dict[str, str]:
    """Frames of one sweep whose residuals lie far from the sweep's median: {frame id: why}."""
    ious = np.array([r.silhouette_iou for r in residuals.values()], float)
    depths = np.array([r.depth_residual_m for r in residuals.values()], float)
    if len(residuals) < 3:
        return {}
    median_iou = float(np.nanmedian(ious)) if np.isfinite(ious).any() else float("nan")
    median_depth = float(np.nanmedian(depths)) if np.isfinite(depths).any() else float("nan")
    flags = {}
    for frame_id, r in residuals.items():
        why = []
        if np.isfinite(r.silhouette_iou) and r.silhouette_iou < median_iou - config.drift_iou_drop:
            why.append(f"silhouette IoU {r.silhouette_iou:.2f} (sweep median {median_iou:.2f})")
        if np.isfinite(r.depth_residual_m) and abs(r.depth_residual_m - median_depth) > config.drift_depth_m:
            why.append(f"depth residual {r.depth_residual_m * 1000:+.1f} mm (sweep median "
                       f"{median_depth * 1000:+.1f} mm)")
        if why:
            flags[frame_id] = "; ".join(why)
    return flags

