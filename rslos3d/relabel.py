"""Stage (pass 2): every frame of an object sweep labelled again from the sweep's object model and the robot model.

Pass 1 labels each frame on its own (foreground minus arm). The held object is rigid in the
gripper, so the sweep as a whole knows it far better than any one frame does. Its object model
(``object_model``: pass 1's foreground fused in the gripper frame, carved by every view) and what its
views saw through (``object_model.FreeSpace``) are made first; then each frame is relabelled
(``relabel_frame``): the carved model ray cast at the frame's FK; a pixel is object
where the model is hit, no reading is nearer by more than ``occluder_margin_m`` (a finger, a
cable in front), none is farther by more than ``see_through_margin_m`` (the model overhangs the
real outline there) and the robot's rendered meshes are not in front. Pass-1 object pixels the
model confirms by depth near its outline, or that have no reading, join. Calibration and TSDF
error blur the outline by a few pixels, so a band of ``band_px`` each side of it is decided by
GrabCut (a reading on the model settles a pixel as object, one off it or on the robot as
background; colour decides the rest), and pixels without a reading up to ``no_depth_reach_px``
away by GrabCut's colour models pixel by pixel (thin or dark parts no view reads depth on).
The robot label (1) is the rendered robot where its meshes agree with depth, plus what pass 1 labelled
robot (the SRN, where no mesh explains it); pass-1 object pixels neither model explains are background.

Nothing here reads or writes files: ``pass2.py`` feeds it the views of a sweep and writes the labels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np

from .camera import Camera
from .contract import LABEL_BACKGROUND, LABEL_OBJECT, LABEL_ROBOT, REFERENCE_WIDTH_PX
from .errors import check_choice, check_number
from .fusion import FusionConfig, View
from .geometry import pixel_rays
from .no_reading import NoReadingConfig, supported_without_reading
from .objectmask import trim_halo
from .raycast import grow_box, mask_box, union_box
from .refine import GRABCUT_SEED, scaled_kernel
from .static_scene import SceneChange, extend_through_change
from .transforms import apply_T

if TYPE_CHECKING:  # object_model builds on this module's config and views: its types only for the annotations
    from .object_model import FreeSpace, ObjectModel

CARVE_PASS1_ROBOT = ("always", "no_meshes", "never")
MODEL_SOURCES = ("object", "foreground")


@dataclass(frozen=True)
class RelabelConfig:
    """Thresholds of pass 2 (lengths in metres, pixel sizes at 640 px wide and scaled with the image width)."""

    grasp_seed_radius_m: float = 0.03
    """Pass 1 of a sweep that pass 2 relabels also seeds readings within this of the approach axis beyond the grasp
    point (``ForegroundConfig.grasp_seed_radius_m``, m): an object held clear of the fingers is found at all; what
    such seeds add wrongly (a table behind the hand) is inconsistent in the gripper frame and carved here."""
    model: FusionConfig = field(default_factory=FusionConfig)
    """How the pass-1 object pixels are fused into the model (the TSDF of ``clouds/``, same defaults but the voxel)."""
    model_voxel_footprints: float = 1.5
    """The model's TSDF voxel edge in pixel footprints (z / f) at the gripper's median depth, at least the fusion's
    voxel: a voxel finer than a pixel's footprint leaves holes between a view's rays that rays of another view
    pass through (1.7 mm at 0.6 m with f = 525 px)."""
    model_block_count: int = 4000
    """Blocks the model's VoxelBlockGrid preallocates (it grows when full): at 1.7 mm voxels a 30 cm object's
    surface band needs about 7k; allocating the fusion's 40k takes 0.3 s a sweep."""
    model_trunc_voxels: float = 3.0
    """The model's TSDF truncation in its voxels (5 mm at 1.7 mm voxels, the fusion's 6 mm at its 1 mm): a
    truncation wider than half an object's thickness makes the SDFs of its two sides cancel."""
    surface_margin_m: float = 0.01
    """A reading within this of a model surface (object or robot) lies on it: the synthetic structured-light noise
    at 0.6-1 m (1.5-3 mm) plus TSDF error (1-2 mm) plus a real robot's calibration error (a few mm), with room."""
    free_margin_m: float = 0.02
    """Carving: a reading this much farther than the model's surface means the view saw through it there."""
    carve_voxel_m: float = 0.004
    """Evidence for and against the model is pooled in voxels of this edge at least (a few TSDF voxels, about two
    pixel footprints at 1 m with f = 525 px), so sub-pixel triangles are judged with their neighbours."""
    carve_voxel_footprints: float = 2.0
    """... and of at least this many pixel footprints at the gripper's median depth (``carve_voxel``): in small
    images (160x120) a fixed 4 mm is under one footprint, every edge ray sees past the coarse model and carving
    ate it (object mIoU 0.475 against pass 1's 0.860 on a 160x120 mug and banana sweep; 0.614 with the voxel
    scaled). At 640 px wide it is 4 mm up to 1 m, as before (the demo's labels are unchanged)."""
    carve_min_views: int = 2
    """A voxel is carved only when at least this many views contradict it: one view's noise never carves."""
    carve_min_agreement: float = 0.5
    """... and the share of views confirming it (a reading on it labelled object) among the views that saw it is
    below this: the majority of views decides."""
    min_piece_views: int = 2
    """A piece of the model (26-connected carving voxels) must be confirmed by at least this many views (a reading on
    it labelled object): a one-view mistake nobody else could see is not kept."""
    carve_pass1_robot: str = "no_meshes"
    """When a reading on the model that pass 1 labelled robot counts against it: ``always``, ``no_meshes`` (only
    for a robot without visual meshes, where nothing better says what is robot) or ``never``. The SRN takes dark
    or thin object parts for the arm: ``always`` carved them (object mIoU 0.572 against 0.602 on the demo robot's
    development sweeps, 0.686 against 0.706 on the Panda's)."""
    model_source: str = "foreground"
    """What of pass 1 is fused into the model: ``object`` (its object pixels) or ``foreground`` (all of its
    foreground in the held region, less the robot's rendered surface: moving arm links are carved away). The
    foreground does not depend on the SRN: object mIoU 0.602 against 0.498 (demo robot's development sweeps;
    thin objects the SRN takes for the arm have no model at all from ``object``), 0.706 against 0.688 (Panda)."""
    carve: bool = True
    """Carve the model at all (off: the TSDF of pass 1's foreground as it is). On the development sweeps, whose pass 1
    is mostly right, carving changed object mIoU by -0.014 (demo robot) and -0.001 (Panda): it is there for the
    views that are wrong (a patch of wall in one view, ``tests/test_relabel.py``)."""
    occluder_margin_m: float = 0.02
    """A reading this much nearer than the object model is something in front of it (a finger, a cable): not object
    (the 2 cm of ``--arm-mask model``)."""
    see_through_margin_m: float = 0.03
    """A reading this much farther than the object model shows the background through it: the rendered outline
    overhangs the real one there (calibration or TSDF error), not object."""
    keep_pass1_without_depth: bool = True
    """Pass-1 object pixels without a reading that join the rendered object (and that the robot's meshes do not
    claim) stay object: where no view reads depth (dark surfaces), pass 1's colour decision is all there is (the
    test fixture's dark mug, 3 frames: 0.64 -> 0.85; the development sweeps, without dark objects: -0.002 and
    -0.009)."""
    pass1_proximity_m: float = 0.015
    """Pass 1's object pixels whose reading lies within this of the model's surface in 3D are object, m (0: off): the
    calibration error between views (6.5 mm on the real Med7 frames, the check's own correction) and a stereo
    camera's noise at 1 m (5 mm measured on them) put a view's readings this far off the model fused from the
    others, and its render then misses them: pass 2 lost to pass 1 on objects composited into the real frames."""
    confirm_reach_px: int = 8
    """Pass-1 object pixels this close to the rendered outline (px at 640 wide) whose reading lies on the model's
    nearby surface (``surface_margin_m``) are object: the model's outline can be a voxel short of a view's own."""
    close_px: int = 5
    """Gaps in the rendered model up to this wide (px at 640 wide) are closed: holes of the TSDF's surface between
    sparse readings let rays through where the object is."""
    band_px: int = 4
    """Half-width of the band around the rendered outline that colour decides, px at 640 wide: the outline error of a
    few mm of calibration and TSDF error at 0.5-1.5 m (no band: object mIoU 0.566 against 0.602 on the demo robot's
    development sweeps, 0.643 against 0.706 on the Panda's)."""
    band_depth_margin_m: float = 0.03
    """In the band, a pixel whose reading is farther than this from the nearest model depth is background."""
    no_depth_reach_px: int = 60
    """Pixels without a reading this close to the object (px at 640 wide) are also decided by colour (the band's
    GrabCut colour models, object against background, pixel by pixel): thin or dark parts no view reads depth on.
    Chosen on the development sweeps (thin objects, two robots): 0 / 30 / 60 px gave object mIoU 0.602 / 0.634 /
    0.642 (demo robot) and 0.707 / 0.738 / 0.742 (Panda); a GrabCut of those pixels instead (its smoothing drops
    2 px shafts) gave 0.618 and 0.731 at 60 px, at 80 ms a frame more."""
    no_depth_odds: float = 1.0
    """... a pixel there is object when the object's colour model finds its colour this many times likelier than
    the background's (1 / 3 / 10 gave 0.643 / 0.641 / 0.629 on the demo robot's development sweeps, 0.742 / 0.738
    / 0.731 on the Panda's)."""
    no_depth_max_share: float = 0.5
    """... unless that would add more than this share of the object's pixels: then colour cannot tell the object from
    what lies around it without a reading (a grey spoon before a textureless white wall, which the stereo camera reads
    nothing on) and nothing is added. Thin parts without readings are a small share of an object; on the real-frame
    development sets the extension grew three views 3-10 fold (dev sets of scripts/bench_real.py)."""
    free_space_views: int = 12
    """Pixels without a reading that colour would add (``no_depth_reach_px``) are kept only if some depth along their
    ray, within the object's depth span in the frame, is not free space in the sweep's other views (a reading well
    behind that point, ``free_margin_m``, by at least ``carve_min_views`` views and a majority: the carving's rule);
    this many views, evenly spaced over the sweep, are asked (0: no check). A structured-light or stereo shadow on
    a table of the object's colour has no reading beside the object in one view, and other views see the table
    through the space it would be in; a thin part no view reads keeps a depth that no view sees through."""
    free_space_step_footprints: float = 1.0
    """Depths tried along such a ray are this many pixel footprints (z / f at the span's near end) apart: finer than
    a thin part (a 3 mm shaft is two footprints at 0.45 m with f = 300 px), which a try in front of or behind it would
    miss in the other views. A view sees through a point only where its 3x3 pixels around it all read farther: a
    thin part no view reads (its pixels have no reading) is not seen through by a rounding of its projection."""
    fill_holes_px: int = 20
    """Holes of the object mask up to this many px (at 640x480, scaled by area) are filled: single readings nearer
    than the model by noise; a real opening (a mug's handle) is larger."""
    grabcut_iterations: int = 4
    """GrabCut iterations on the band (its colour models start from the rendered interior and exterior)."""
    crop_margin_px: int = 12
    """Definite background kept around the band's box for GrabCut's background model, px at 640 wide."""
    flag_depth_agreement: float = 0.7
    """Frames whose visible model agrees with fewer of their readings than this share of their sweep's median are
    flagged in report.md (a wrong joint reading or a bumped camera puts the model off one frame's readings). Relative:
    a real stereo camera's sweeps agree with 0.6-0.96 of their readings where their labels score 0.9 and more (the
    real-frame development sets), so an absolute 0.7 flagged most frames of a good sweep."""
    expect_good_pass_agreement: float = 0.8
    """report.md expects a sweep's labels to be good where pass 1 and pass 2 agree on its object this well (median
    object IoU between the passes over its frames); on the real-frame development sets (``scripts/bench_real.py
    --sets dev``, its "what the signals predict" table) such sweeps scored object IoU 0.92 on average."""
    expect_poor_pass_agreement: float = 0.5
    """... and poor (to be checked by eye first) below this: such sweeps scored 0.56 there, none 0.8 or more."""
    min_object_px: int = 20
    """A rendered object smaller than this (px at 640x480, scaled by area) is too small to refine: kept as rendered."""
    zorder_sigmas: float = 0.0
    """Z-order with the hand (0: off, the default): where the object model rendered at the pose lies in front of the
    robot's meshes (the learned hand included) by more than this many of the sensor's noise sigmas at that range, and
    the reading agrees with the model as closely (without a reading: the model's interior, less its outline band), the
    pixel is object, not robot (a thin object between the flange and the camera). The noise is measured on the view's
    own robot (``sensor_sigma_m``) and grows as z^2, a stereo camera's sigma_z = z^2 sigma_d / (f B). Off by default:
    at 2.5 sigmas the development sets gave panda_far seed 0 object mIoU 0.646 against 0.712 off (the model's own
    errors beside the hand lie in front of its meshes too), the Med7 seed 0 set 0.856 either way, and the far front set
    (objects between hand and camera) was not yet one a labeller could call held when it was chosen."""
    zorder_min_m: float = 0.005
    """... never closer than this, m: a structured-light or synthetic camera's robot residual is mostly mesh error, not
    noise, and a model a few mm in front of a link's mesh is that mesh's own error."""
    sigma_min_px: int = 200
    """The noise is measured on at least this many of the robot's readings; fewer: ``zorder_min_m`` alone."""
    no_reading: NoReadingConfig = field(default_factory=NoReadingConfig)
    """The final object's pixels without a depth reading only on positive evidence (``no_reading``): the model rendered
    at the frame's pose covers them, or they lie inside the outline of the object's readings and are of its colour.
    GrabCut's band, pass 1's colour decisions and the no-depth extension propose; this disposes."""

    def __post_init__(self) -> None:
        for name in ("surface_margin_m", "free_margin_m", "carve_voxel_m", "occluder_margin_m", "see_through_margin_m",
                     "band_depth_margin_m", "free_space_step_footprints"):
            check_number(self, name, getattr(self, name), 0, low_open=True)
        # no_depth_max_share has no upper bound: a share above 1 never stops the extension
        for name in ("carve_voxel_footprints", "no_depth_max_share", "zorder_sigmas", "zorder_min_m"):
            check_number(self, name, getattr(self, name), 0)
        check_number(self, "carve_min_agreement", self.carve_min_agreement, 0, 1)
        for name in ("carve_min_views", "grabcut_iterations"):
            check_number(self, name, getattr(self, name), 1, integer=True)
        for name in ("free_space_views", "band_px", "sigma_min_px"):  # 0: no free-space check, no band, no noise
            check_number(self, name, getattr(self, name), 0, integer=True)
        check_choice(self, "carve_pass1_robot", self.carve_pass1_robot, CARVE_PASS1_ROBOT)
        check_choice(self, "model_source", self.model_source, MODEL_SOURCES)


@dataclass(frozen=True, eq=False)
class PassView:
    """One frame of an object sweep as pass 2 sees it.

    Attributes:
        depth_m: (H, W) float32 z-depth, metres, NaN where there is no reading.
        rgb: (H, W, 3) uint8.
        labels: (H, W) uint8 pass-1 labels (0 / 1 robot / 2 object), or None where pass 1 skipped the frame.
        T_gripper_camera: (4, 4) float64, camera frame -> gripper frame (FK).
        camera: the frame's camera.
        robot_depth_m: (H, W) float32 z-depth of the robot's visual meshes rendered at FK (NaN where none is hit),
            or None when the URDF has no visual meshes.
        key: ``sweep/id``.
        held_region: (H, W) bool pass 1's foreground within the held-object sphere (where the model comes from and
            pass 2 works), or None.
        halo_px: the sensor's halo past an outline in this view (stereo foreground fattening, measured on the robot's
            outline: ``robot_check.halo_width_px``), px; 0 where there is none.
        change: the view against its fixed camera's static scene (``static_scene.SceneChange``), or None.
        reach: (H, W) bool where a held object can be: the held-object sphere's readings and its image disk's pixels
            without one (``foreground.held_object_region``); None where pass 1 skipped the frame.
    """

    depth_m: np.ndarray
    rgb: np.ndarray
    labels: np.ndarray | None
    T_gripper_camera: np.ndarray
    camera: Camera
    robot_depth_m: np.ndarray | None = None
    key: str = ""
    held_region: np.ndarray | None = None
    halo_px: float = 0.0
    change: SceneChange | None = None
    reach: np.ndarray | None = None

    def fusion_view(self, source: str = "object") -> View:
        """The view as fusion takes it: the pass-1 object pixels, or (``source='foreground'``) the whole pass-1
        foreground inside the held region (none where pass 1 skipped the frame)."""
        if self.labels is None:
            mask = np.zeros(self.depth_m.shape, bool)
        elif source == "foreground":
            mask = (self.labels != LABEL_BACKGROUND) & (self.held_region if self.held_region is not None else True)
        else:
            mask = self.labels == LABEL_OBJECT
        return View(self.depth_m, self.rgb, mask, self.T_gripper_camera, self.camera, self.key, self.robot_depth_m)


@dataclass(frozen=True, eq=False)
class Relabelled:
    """Pass 2's answer for one frame.

    Attributes:
        labels: (H, W) uint8, 0 background, 1 robot, 2 object.
        amodal: (H, W) bool, the whole model silhouette (also where the fingers or anything else hide it).
        object_px: object pixels in ``labels``.
        depth_agreement: share of the visible rendered object pixels with a reading whose reading lies on the
            model (a frame with a wrong joint reading or a bumped camera scores low), None without such pixels.
        pass1_iou: IoU of the object in ``labels`` with pass 1's object, None where pass 1 skipped the frame
            or neither has any.
        unexplained_px: pass-1 foreground pixels where a held object can be (``PassView.held_region``) that neither
            the object model nor the robot's rendered meshes explain (an unmodelled tool or cable, the SRN's own
            mistakes); counted, labelled robot.
    """

    labels: np.ndarray
    amodal: np.ndarray
    object_px: int
    depth_agreement: float | None
    pass1_iou: float | None
    unexplained_px: int


MIN_RAY_DEPTH_M = 0.05
"""Depths along a ray nearer than this are not tried, and points nearer a view's camera than this are not asked of
it (a held object is never within 5 cm of the camera; a projection there is meaningless)."""
FREE_SPACE_CHUNK_POINTS = 500_000
"""Ray points asked of the views at once (``_seen_through``): bounds the memory of a frame with many candidates at a
wide depth span (about 12 MB per array of points)."""


def relabel_frame(model: ObjectModel, view: PassView, config: RelabelConfig = RelabelConfig(),
                  free_space: FreeSpace | None = None) -> Relabelled:
    """Labels one frame from the object model and the robot's rendered meshes (see the module docstring);
    ``free_space``: the sweep's other views, asked about the pixels without a reading colour would add."""
    camera = view.camera
    H, W = view.depth_m.shape
    render = model.render(view.T_gripper_camera, camera)
    robot_here = np.zeros((H, W), bool)
    if view.robot_depth_m is not None:
        robot_here = np.isfinite(view.robot_depth_m) & ~(view.depth_m < view.robot_depth_m - config.occluder_margin_m) \
            & ~(view.depth_m > view.robot_depth_m + config.see_through_margin_m)
    near_model = _near_model(model, view, robot_here, config)
    # Everything the object can become lies within the rendered box (and pass 1's pixels near the model) grown by the
    # widest reach below.
    reach_px = max(config.confirm_reach_px, config.band_px, config.close_px) + config.crop_margin_px
    v0, v1, u0, u1 = grow_box(union_box(mask_box(render.mask), mask_box(near_model)),
                              round(reach_px * W / REFERENCE_WIDTH_PX), camera)
    c = (slice(v0, v1), slice(u0, u1))
    t, amodal = close_render(render.depth_m[c], render.mask[c], config.close_px, W)
    depth = view.depth_m[c]
    labels1 = view.labels[c] if view.labels is not None else None
    valid = np.isfinite(depth)
    in_front = depth < t - config.occluder_margin_m  # NaN compares False: no reading hides nothing
    seen_through = depth > t + config.see_through_margin_m
    on_object = valid & (np.abs(depth - t) <= config.surface_margin_m)
    visible = amodal & ~in_front & ~seen_through
    if view.robot_depth_m is not None:
        robot = view.robot_depth_m
        # The robot's meshes in front of the object model hide it, unless the reading says the object is seen.
        visible &= ~((robot[c] < t - config.surface_margin_m) & ~on_object)
    if view.robot_depth_m is not None and config.zorder_sigmas > 0 and amodal.any():
        # The object model in front of the robot's meshes, and the reading not contradicting it beyond the sensor's
        # noise at that range: the object, not the hand it is in front of (a fork before the flange).
        robot = view.robot_depth_m[c]
        sigma = sensor_sigma_m(view.depth_m, view.robot_depth_m, config)
        tolerance = np.maximum(config.zorder_sigmas * _sigma_at(sigma, t), config.zorder_min_m)
        # A reading decides where there is one; where there is none, only the model's interior does (its outline is
        # uncertain by the band, and a stereo shadow beside the outline reads nothing either).
        interior = cv2.erode(render.mask[c].astype(np.uint8), scaled_kernel(2 * config.band_px + 1, W)).astype(bool)
        agrees = np.where(valid, amodal & (np.abs(depth - t) <= tolerance), interior)
        before_robot = (t < robot - tolerance) & agrees
        robot_here[c] &= ~before_robot
        visible |= before_robot
    else:
        before_robot = np.zeros(depth.shape, bool)
    covered = np.zeros((H, W), bool)  # the model rendered at the pose, where nothing measured hides it
    covered[c] = visible
    with_reading = visible & valid
    depth_agreement = float(on_object[with_reading].mean()) if with_reading.any() else None
    kept = np.zeros(depth.shape, bool)
    visible |= near_model[c]
    if labels1 is not None and visible.any():
        pass1_object = (labels1 == LABEL_OBJECT) & ~robot_here[c] & ~visible
        # Pass 1's object pixels next to the rendered outline whose reading lies on the model's nearby surface: the
        # model confirms them (its outline is a voxel short of a view's own silhouette).
        near = cv2.erode(np.where(visible, t, np.inf).astype(np.float32),
                         scaled_kernel(2 * config.confirm_reach_px + 1, W))
        visible = visible | (pass1_object & valid & (np.abs(depth - near) <= config.surface_margin_m))
        if config.keep_pass1_without_depth:
            # Where no view reads depth (a dark mug, a black handle) the model knows nothing: pass 1's colour
            # decision stands there, for the pixels that join the visible model.
            kept = _joined(pass1_object & ~valid, visible)
            visible = visible | kept
    ambiguous = labels1 == LABEL_ROBOT if view.robot_depth_m is None and labels1 is not None else None
    obj = np.zeros((H, W), bool)
    halo_px = view.halo_px
    obj[c], colours = _refine_band(visible, t, view.rgb[c], depth, robot_here[c], ambiguous, kept | before_robot,
                                   config, camera, halo_px)
    if halo_px >= 1:
        obj[c] = trim_halo(obj[c], view.rgb[c], halo_px, robot_here[c])
    if config.no_depth_reach_px > 0 and colours is not None:
        visible_depths = t[obj[c] & np.isfinite(t)]
        span_m = (float(visible_depths.min()), float(visible_depths.max())) if visible_depths.size else None
        obj = _extend_without_depth(obj, view, robot_here, colours, config, free_space, span_m)
    if view.change is not None and view.reach is not None and view.labels is not None:
        # Behind a fixed camera, pass 1's object pixels whose colour is not the scene's are no patch of the scene the
        # model should carve: they stay (off the robot), and the object grows from them through the scene changes.
        obj = extend_through_change(obj, view.change, view.reach, robot_here, view.labels == LABEL_OBJECT)
    obj = supported_without_reading(obj, view.depth_m, view.rgb, robot_here, config.no_reading, covered, view.change)
    if config.fill_holes_px > 0:
        obj = _fill_small_holes(obj, round(config.fill_holes_px * camera.area_scale))
    full_amodal = np.zeros((H, W), bool)
    full_amodal[c] = amodal
    foreground = view.labels != LABEL_BACKGROUND if view.labels is not None else np.zeros((H, W), bool)
    pass1_robot = view.labels == LABEL_ROBOT if view.labels is not None else np.zeros((H, W), bool)
    labels = np.where(pass1_robot | robot_here, LABEL_ROBOT, LABEL_BACKGROUND).astype(np.uint8)
    labels[obj] = LABEL_OBJECT
    unexplained = foreground & ~obj & ~robot_here
    if view.held_region is not None:  # where a held object can be: the robot's meshes are rendered only around it
        unexplained &= view.held_region
    pass1_iou = None
    if view.labels is not None:
        before = view.labels == LABEL_OBJECT
        union = int((before | obj).sum())
        pass1_iou = float((before & obj).sum() / union) if union else None
    return Relabelled(labels, full_amodal, int(obj.sum()), depth_agreement, pass1_iou, int(unexplained.sum()))


def sensor_sigma_m(depth_m: np.ndarray, robot_depth_m: np.ndarray, config: RelabelConfig) -> tuple[float, float] | None:
    """The sensor's depth noise measured on the view's own robot: (sigma_m, at_depth_m), the robust standard
    deviation (1.4826 MAD) of measured minus rendered z-depth over the rendered robot's readings within
    ``see_through_margin_m`` of it, and their median rendered depth; None with fewer than ``sigma_min_px`` such
    readings. Arrays (H, W) float32 m, NaN = none. A stereo camera's noise grows as z^2 / (f B) (``_sigma_at``)."""
    residual = depth_m - robot_depth_m
    near = np.isfinite(residual) & (np.abs(residual) <= config.see_through_margin_m)
    if near.sum() < config.sigma_min_px:
        return None
    values = residual[near]
    sigma = 1.4826 * float(np.median(np.abs(values - np.median(values))))
    return sigma, float(np.median(robot_depth_m[near]))


def _sigma_at(sigma: tuple[float, float] | None, depth_m: np.ndarray) -> np.ndarray | float:
    """The measured noise (``sensor_sigma_m``) at z-depths ``depth_m`` (m): sigma (z / z_measured)^2, 0 unknown."""
    if sigma is None:
        return 0.0
    with np.errstate(invalid="ignore"):
        return sigma[0] * (np.nan_to_num(depth_m, nan=sigma[1]) / sigma[1]) ** 2


def _near_model(model: ObjectModel, view: PassView, robot_here: np.ndarray, config: RelabelConfig) -> np.ndarray:
    """(H, W) bool: pass 1's object pixels (not on the robot's meshes) whose reading lies within
    ``pass1_proximity_m`` of the model's surface in 3D, wherever the model is seen from: the model confirms them even
    where its render misses them (a hole between sparse views, a thin part a few mm off after the calibration error
    between views). A reading on a wall behind the object lies far from every surface of the model."""
    near = np.zeros(view.depth_m.shape, bool)
    if view.labels is None or config.pass1_proximity_m <= 0 or model.triangles.size == 0:
        return near
    candidates = (view.labels == LABEL_OBJECT) & np.isfinite(view.depth_m) & ~robot_here
    if not candidates.any():
        return near
    points_camera = pixel_rays(view.camera)[candidates] * view.depth_m[candidates][:, None]
    T = view.T_gripper_camera
    points = apply_T(T, points_camera).astype(np.float32)
    near[candidates] = model.distance_m(points) <= config.pass1_proximity_m
    return near


def _fill_small_holes(mask: np.ndarray, max_px: int) -> np.ndarray:
    """``mask`` (H, W) bool with its holes of at most ``max_px`` pixels filled (a larger hole, a mug's handle,
    stays)."""
    count, components, stats, _ = cv2.connectedComponentsWithStats((~mask).astype(np.uint8), connectivity=4)
    border = np.unique(np.concatenate([components[0], components[-1], components[:, 0], components[:, -1]]))
    small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] <= max_px)
    small = small[~np.isin(small, border)]
    return mask | np.isin(components, small) if len(small) else mask


def _extend_without_depth(obj: np.ndarray, view: PassView, robot_here: np.ndarray,
                          colours: tuple[np.ndarray, np.ndarray], config: RelabelConfig,
                          free_space: FreeSpace | None = None,
                          span_m: tuple[float, float] | None = None) -> np.ndarray:
    """The object ``obj`` (H, W) bool grown into pixels without a reading within ``no_depth_reach_px`` of it (not on
    the robot's meshes) whose colour is likelier under the object's colour model than the background's (the
    band's GrabCut models, ``colours``), and (with ``free_space`` and the object's depth span ``span_m`` (near, far)
    in this view) that the other views do not see through at every depth of the span (``free_space_views``), where
    they join it: thin or dark parts no view reads depth on. No smoothing term, so a 2 px shaft survives."""
    camera = view.camera
    reach_px = config.no_depth_reach_px * camera.width / REFERENCE_WIDTH_PX
    v0, v1, u0, u1 = grow_box(mask_box(obj), int(np.ceil(reach_px)) + 1, camera)
    crop = (slice(v0, v1), slice(u0, u1))
    near = cv2.distanceTransform((~obj[crop]).astype(np.uint8), cv2.DIST_L2, 3) <= reach_px
    candidates = near & ~obj[crop] & ~np.isfinite(view.depth_m[crop]) & ~robot_here[crop]
    if view.robot_depth_m is None and view.labels is not None:
        candidates &= view.labels[crop] != LABEL_ROBOT
    if not candidates.any():
        return obj
    bgr = view.rgb[crop][candidates][:, ::-1].astype(np.float64)
    fgd, bgd = colours
    likelier = np.zeros(candidates.shape, bool)
    likelier[candidates] = _gmm_density(fgd, bgr) > config.no_depth_odds * _gmm_density(bgd, bgr)
    joined = _joined(likelier, obj[crop])
    if joined.sum() > config.no_depth_max_share * obj.sum():
        return obj  # colour does not tell the object from what lies around it (a grey tool before a white wall)
    if free_space is not None and span_m is not None and joined.any():  # it only takes away from what colour adds
        joined = _joined(joined & ~_seen_through(joined, (v0, u0), view, free_space, span_m, config), obj[crop])
    grown = obj.copy()
    grown[crop] |= joined
    return grown


def _seen_through(pixels: np.ndarray, origin: tuple[int, int], view: PassView, free_space: FreeSpace,
                  span_m: tuple[float, float], config: RelabelConfig) -> np.ndarray:
    """(h, w) bool: of ``pixels`` (h, w) bool (a crop of ``view`` whose top-left pixel is ``origin`` (v, u)), those
    whose ray is free space in the other views (``FreeSpace.votes``: at least ``carve_min_views`` see through and
    fewer than ``carve_min_agreement`` of those with a word confirm) at every depth tried over ``span_m`` (near,
    far) grown each side by what ``no_depth_reach_px`` spans there (a thin part reaching that far sideways can
    recede as far), ``free_space_step_footprints`` apart."""
    f_px = float(view.camera.K[0, 0])
    reach_m = config.no_depth_reach_px * view.camera.width / REFERENCE_WIDTH_PX * span_m[1] / f_px
    near, far = max(span_m[0] - reach_m, MIN_RAY_DEPTH_M), span_m[1] + reach_m
    out = np.zeros(pixels.shape, bool)
    if far <= near:
        return out  # no depth to try: nothing is known to be free
    depths = np.arange(near, far + 1e-9, config.free_space_step_footprints * near / f_px, dtype=np.float64)
    vv, uu = np.nonzero(pixels)
    rays = pixel_rays(view.camera)[vv + origin[0], uu + origin[1]].astype(np.float64)  # (N, 3), z = 1
    T = view.T_gripper_camera
    per_chunk = max(1, FREE_SPACE_CHUNK_POINTS // len(depths))
    for start in range(0, len(vv), per_chunk):
        chunk = rays[start:start + per_chunk]
        points = (chunk[:, None, :] * depths[None, :, None]).reshape(-1, 3)
        free, occupied = free_space.votes(apply_T(T, points), config, skip=view.key)
        empty = (free >= config.carve_min_views) & (occupied < config.carve_min_agreement * (free + occupied))
        out[vv[start:start + per_chunk], uu[start:start + per_chunk]] = empty.reshape(len(chunk), len(depths)).all(1)
    return out


def _gmm_density(model: np.ndarray, bgr: np.ndarray) -> np.ndarray:
    """(N,) density of colours (N, 3) BGR 0-255 under an OpenCV GrabCut GMM ``model`` (1, 65): 5 weights, 5 means
    (3), 5 covariances (3x3), as ``cv2.grabCut`` leaves them."""
    model = model.reshape(-1)
    weights, means, covariances = model[:5], model[5:20].reshape(5, 3), model[20:65].reshape(5, 3, 3)
    density = np.zeros(len(bgr))
    for weight, mean, covariance in zip(weights, means, covariances):
        if weight <= 0:
            continue
        covariance = covariance + np.eye(3) * 0.01  # OpenCV's own regularisation of a flat component
        inverse = np.linalg.inv(covariance)
        offset = bgr - mean
        mahalanobis = np.einsum("ni,ij,nj->n", offset, inverse, offset)
        density += weight * np.exp(-0.5 * mahalanobis) / np.sqrt((2 * np.pi) ** 3 * np.linalg.det(covariance))
    return density


def _joined(candidates: np.ndarray, region: np.ndarray) -> np.ndarray:
    """(H, W) bool: the ``candidates`` pixels 8-connected (through candidates) to ``region``, both (H, W) bool."""
    if not candidates.any() or not region.any():
        return np.zeros(candidates.shape, bool)
    grown = cv2.dilate(region.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    count, components = cv2.connectedComponents(candidates.astype(np.uint8), connectivity=8)
    touching = np.unique(components[candidates & grown])
    return np.isin(components, touching[touching > 0])


def close_render(depth_m: np.ndarray, hit: np.ndarray, close_px: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The rendered object with gaps up to ``close_px`` (at 640 wide) closed: (depth (H, W) with the nearest
    surface's depth in the closed gaps, mask (H, W) bool). A real gap (a mug's handle) shows the background through
    it and is opened again by the see-through test."""
    if close_px <= 0 or not hit.any():
        return depth_m, hit
    kernel = scaled_kernel(close_px, width)
    closed = cv2.morphologyEx(hit.astype(np.uint8), cv2.MORPH_CLOSE, kernel).astype(bool)
    gaps = closed & ~hit
    if not gaps.any():
        return depth_m, hit
    nearest = cv2.erode(np.where(hit, depth_m, np.inf).astype(np.float32), kernel)  # min filter: the nearer surface
    return np.where(gaps, nearest, depth_m).astype(np.float32), closed


NO_MODEL_M = 1e6
"""Stands for "no model here" in the band's min and max filters (OpenCV's morphology clamps infinities)."""


def _refine_band(visible: np.ndarray, model_depth_m: np.ndarray, rgb: np.ndarray, depth_m: np.ndarray,
                 robot_here: np.ndarray, ambiguous: np.ndarray | None, decided: np.ndarray, config: RelabelConfig,
                 camera: Camera, halo_px: float = 0.0) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """The rendered object ``visible`` (h, w) bool with the band around its outline decided by GrabCut, and GrabCut's
    fitted colour models (object, background: OpenCV's 5-component GMMs, BGR) or None where it did not run. Band pixels
    whose reading lies on the model stay object, those whose reading is off it (or on the robot) background, and
    colour decides the rest (no reading, or a reading on the object's depth just outside the rendered outline).

    All (h, w) arrays of one crop of the frame: the model's depth, rgb, depth, where the robot's meshes are seen;
    ``ambiguous``: pixels that may be the robot though depth puts them on the model (pass 1 said robot and no mesh
    tells), or None; ``decided``: object pixels colour has decided already (pass 1's, where no view reads depth).
    Pixel sizes scale with the frame's (``camera``) width. ``halo_px``: the sensor's halo in this view (px): the band
    is at least that wide, and a reading on the model within it of the outline settles nothing (the halo carries the
    object's depth onto the background), so colour decides there too.
    """
    if config.band_px == 0 or visible.sum() < config.min_object_px * camera.area_scale:
        return visible, None
    width = camera.width
    kernel = scaled_kernel(2 * config.band_px + 1, width)
    if 2 * np.ceil(halo_px) + 1 > kernel.shape[0]:
        size = 2 * int(np.ceil(halo_px)) + 1
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    outer = cv2.dilate(visible.astype(np.uint8), kernel).astype(bool)
    inner = cv2.erode(visible.astype(np.uint8), kernel).astype(bool)
    pad = round(config.crop_margin_px * width / REFERENCE_WIDTH_PX)
    v0, v1, u0, u1 = mask_box(outer)
    v0, v1, u0, u1 = (max(v0 - pad, 0), min(v1 + pad, visible.shape[0]), max(u0 - pad, 0),
                      min(u1 + pad, visible.shape[1]))
    crop = (slice(v0, v1), slice(u0, u1))
    depth = depth_m[crop]
    # The model's depths around each band pixel span [near, far] (the rendered depth min- and max-filtered over the
    # band): at a curved object's outline the surface recedes fast, so the edge lies centimetres behind its nearest
    # point, and a reading is off the object only outside that span.
    rendered = model_depth_m[crop]
    near = cv2.erode(np.where(np.isfinite(rendered), rendered, NO_MODEL_M).astype(np.float32), kernel)
    far = cv2.dilate(np.where(np.isfinite(rendered), rendered, -NO_MODEL_M).astype(np.float32), kernel)
    off_object = np.isfinite(depth) & ~((depth >= near - config.band_depth_margin_m)
                                        & (depth <= far + config.band_depth_margin_m))
    band = outer[crop] & ~inner[crop]
    codes = np.full(depth.shape, cv2.GC_BGD, np.uint8)
    codes[band & visible[crop]] = cv2.GC_PR_FGD
    codes[band & ~visible[crop]] = cv2.GC_PR_BGD
    codes[band & (off_object | (robot_here[crop] & ~visible[crop]))] = cv2.GC_BGD
    # A reading on the model's surface settles a rendered pixel, unless it may be the robot: colour decides only
    # where depth cannot.
    settled = visible[crop] & (depth >= near - config.surface_margin_m) & (depth <= far + config.surface_margin_m) \
        & ~robot_here[crop]
    if ambiguous is not None:
        settled &= ~ambiguous[crop]
    if halo_px >= 1:
        inside = cv2.distanceTransform(visible[crop].astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        settled &= inside > halo_px
    settled |= decided[crop]
    codes[band & settled] = cv2.GC_FGD
    codes[inner[crop]] = cv2.GC_FGD
    if not (codes == cv2.GC_FGD).any() or not ((codes == cv2.GC_PR_FGD) | (codes == cv2.GC_PR_BGD)).any():
        return visible, None
    image = np.ascontiguousarray(rgb[crop][..., ::-1])  # OpenCV wants BGR
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(GRABCUT_SEED)
    cv2.grabCut(image, codes, None, bgd, fgd, config.grabcut_iterations, cv2.GC_INIT_WITH_MASK)
    out = np.zeros(visible.shape, bool)
    out[crop] = (codes == cv2.GC_FGD) | (codes == cv2.GC_PR_FGD)
    return out, (fgd, bgd)
