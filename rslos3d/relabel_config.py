"""Pass 2's settings and its view of a frame: ``RelabelConfig`` (every threshold of pass 2, its unit and source) and
``PassView`` (one frame of an object sweep as pass 2 sees it). Apart from ``relabel`` so that the object model
(``object_model``) and the hand model build on them without importing the relabelling that uses both."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .camera import Camera
from .contract import LABEL_BACKGROUND, LABEL_OBJECT
from .errors import check_choice, check_number
from .fusion import FusionConfig, View
from .no_reading import NoReadingConfig
from .static_scene import SceneChange

MIN_RAY_DEPTH_M = 0.05
"""Depths along a ray nearer than this are not tried, and points nearer a view's camera than this are not asked of
it (a held object is never within 5 cm of the camera; a projection there is meaningless)."""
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
    grabcut_working_width_px: int = 0
    """The band's GrabCut may fit its colour models at this working resolution (the frame's width scaled to it, never
    up) and then cut once at full resolution with them (``refine.grabcut_resampled``): the fitting's cost follows the
    working pixels (issue 34). 0 (the default): the frame's own resolution. Measured at 640: 60 ms less a 1280x720
    frame, the dev sets within 0.005 (panda_far seed 0 0.7314 -> 0.733, Med7 seed 0 0.8578 -> 0.8562, far D435 clear
    / small / dark +0.003 / 0.000 / +0.007), but the panda_far check set (seed 10) 0.8116 -> 0.8023 (0.8115 at full
    resolution): the default keeps the labels."""
    grabcut_full_resolution_below_px: int = 48
    """... unless the band's crop would be narrower than this (px) at the working resolution: a small object's crop
    is cheap at full resolution (refine's ``grabcut_min_width_px``)."""
    flag_depth_agreement: float = 0.7
    """Frames whose visible model agrees with fewer of their readings than this share of their sweep's median are
    flagged in report.md (a wrong joint reading or a bumped camera puts the model off one frame's readings). Relative:
    a real stereo camera's sweeps agree with 0.6-0.96 of their readings where their labels score 0.9 and more (the
    real-frame development sets), so an absolute 0.7 flagged most frames of a good sweep."""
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
        for name in ("free_space_views", "band_px", "sigma_min_px", "grabcut_working_width_px",
                     "grabcut_full_resolution_below_px"):  # 0: no free-space check, no band, no noise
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

    def __reduce__(self) -> tuple:
        """Pickled (sent to pass 2's workers) with its mostly empty full-frame arrays (the robot's render, the held
        regions, the scene change) as the box of their content: the same arrays where it lands, a fraction of the
        bytes at 1280x720."""
        fields = (self.depth_m, self.rgb, self.labels, self.T_gripper_camera, self.camera,
                  boxed(self.robot_depth_m, np.nan), self.key, boxed(self.held_region, False), self.halo_px,
                  boxed_change(self.change), boxed(self.reach, False))
        return _unpickled_view, fields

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


Boxed = tuple[tuple[int, ...], tuple[int, int, int, int], np.ndarray, object]
"""A full-frame array as (its shape, the box (v0, v1, u0, u1) of what is not ``fill``, that box's values, fill)."""


def boxed(array: np.ndarray | None, fill: object) -> Boxed | np.ndarray | None:
    """``array`` (H, W) as ``Boxed`` when most of it is ``fill`` (NaN or False), else as it is."""
    if array is None:
        return None
    content = np.isfinite(array) if isinstance(fill, float) and np.isnan(fill) else array != fill
    rows, cols = np.flatnonzero(content.any(axis=1)), np.flatnonzero(content.any(axis=0))
    box = (int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1) if len(rows) else (0, 0, 0, 0)
    if (box[1] - box[0]) * (box[3] - box[2]) > array.shape[0] * array.shape[1] // 2:
        return array
    return array.shape, box, array[box[0]:box[1], box[2]:box[3]].copy(), fill


def unboxed(value: Boxed | np.ndarray | None) -> np.ndarray | None:
    """The full-frame array ``boxed`` packed."""
    if value is None or isinstance(value, np.ndarray):
        return value
    shape, (v0, v1, u0, u1), inside, fill = value
    array = np.full(shape, fill, inside.dtype)
    array[v0:v1, u0:u1] = inside
    return array


def _unpickled_view(depth_m: np.ndarray, rgb: np.ndarray, labels: np.ndarray | None, T_gripper_camera: np.ndarray,
                    camera: Camera, robot_depth_m: Boxed | np.ndarray | None, key: str,
                    held_region: Boxed | np.ndarray | None, halo_px: float, change: tuple | None,
                    reach: Boxed | np.ndarray | None) -> PassView:
    """A ``PassView`` from what its ``__reduce__`` gave."""
    return PassView(depth_m, rgb, labels, T_gripper_camera, camera, unboxed(robot_depth_m), key,
                    unboxed(held_region), halo_px, unboxed_change(change), unboxed(reach))


def boxed_change(change: SceneChange | None) -> tuple | None:
    """A ``SceneChange`` packed as ``boxed`` packs its arrays (``unboxed_change`` unpacks it)."""
    if change is None:
        return None
    return boxed(change.changed, False), boxed(change.known, False), change.robot_margin_px


def unboxed_change(packed: tuple | None) -> SceneChange | None:
    """The ``SceneChange`` ``boxed_change`` packed."""
    if packed is None:
        return None
    changed, known = unboxed(packed[0]), unboxed(packed[1])
    assert changed is not None and known is not None  # boxed_change packs two arrays
    return SceneChange(changed, known, packed[2])
