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

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import Camera
from .contract import LABEL_BACKGROUND, LABEL_OBJECT, LABEL_ROBOT, REFERENCE_WIDTH_PX
from .geometry import pixel_rays
from .no_reading import supported_without_reading
from .object_model import FreeSpace, ObjectModel
from .objectmask import trim_halo
from .raycast import grow_box, mask_box, union_box
from .refine import gmm_density, grabcut_resampled, scaled_kernel
from .relabel_config import MIN_RAY_DEPTH_M, PassView, RelabelConfig
from .static_scene import extend_through_change
from .transforms import apply_T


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
        uncertain: (H, W) bool, the pixels colour decided, not depth or the model (the outline band's GrabCut
            verdicts, the parts added without a reading): where a trainer may ignore the label.
        no_depth_px: object pixels in ``labels`` without a reading.
        in_front_px: object pixels in ``labels`` where the model lies in front of the robot's rendered meshes (an
            object held between the hand and the camera).
        object_depth_m: median z-depth (m) of the model over its object pixels, None without any.
    """

    labels: np.ndarray
    amodal: np.ndarray
    object_px: int
    depth_agreement: float | None
    pass1_iou: float | None
    unexplained_px: int
    uncertain: np.ndarray
    no_depth_px: int
    in_front_px: int
    object_depth_m: float | None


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
    obj[c], colours, undecided = _refine_band(visible, t, view.rgb[c], depth, robot_here[c], ambiguous,
                                              kept | before_robot, config, camera, halo_px)
    uncertain = np.zeros((H, W), bool)
    uncertain[c] = undecided
    if halo_px >= 1:
        obj[c] = trim_halo(obj[c], view.rgb[c], halo_px, robot_here[c])
    if config.no_depth_reach_px > 0 and colours is not None:
        visible_depths = t[obj[c] & np.isfinite(t)]
        span_m = (float(visible_depths.min()), float(visible_depths.max())) if visible_depths.size else None
        grown = _extend_without_depth(obj, view, robot_here, colours, config, free_space, span_m)
        uncertain |= grown & ~obj
        obj = grown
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
    on_model = obj[c] & np.isfinite(t)
    object_depth_m = float(np.median(t[on_model])) if on_model.any() else None
    return Relabelled(labels, full_amodal, int(obj.sum()), depth_agreement, pass1_iou, int(unexplained.sum()),
                      uncertain & (obj | (labels != LABEL_ROBOT)), int((obj & ~np.isfinite(view.depth_m)).sum()),
                      _in_front_of_robot(obj[c], t, view, c, config), object_depth_m)


def _in_front_of_robot(obj: np.ndarray, model_depth_m: np.ndarray, view: PassView, crop: tuple[slice, slice],
                       config: RelabelConfig) -> int:
    """Object pixels of ``obj`` (h, w) bool (the crop ``crop`` of ``view``) where the model (``model_depth_m``, the
    crop's) lies nearer than the robot's rendered meshes by more than ``surface_margin_m``: an object held between
    the hand and the camera."""
    if view.robot_depth_m is None:
        return 0
    with np.errstate(invalid="ignore"):
        return int((obj & (model_depth_m < view.robot_depth_m[crop] - config.surface_margin_m)).sum())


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
    likelier[candidates] = gmm_density(fgd, bgr) > config.no_depth_odds * gmm_density(bgd, bgr)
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
    # A ray is seen through only if every depth is free: the depths are tried coarse to fine (``_coarse_to_fine``),
    # a few at a time, and a ray leaves the test at its first depth that is not (most rays meet the object early),
    # so the cost follows the rays seen through, not the rays times the depths. The answer is that of trying all.
    order = depths[_coarse_to_fine(len(depths))]
    alive = np.arange(len(vv))
    per_chunk = max(1, FREE_SPACE_CHUNK_POINTS // SEEN_THROUGH_DEPTHS_AT_ONCE)
    for start in range(0, len(order), SEEN_THROUGH_DEPTHS_AT_ONCE):
        if len(alive) == 0:
            break
        tried = order[start:start + SEEN_THROUGH_DEPTHS_AT_ONCE]
        still = []
        for first in range(0, len(alive), per_chunk):
            rays_here = alive[first:first + per_chunk]
            points = (rays[rays_here, None, :] * tried[None, :, None]).reshape(-1, 3)
            free, occupied = free_space.votes(apply_T(T, points), config, skip=view.key)
            empty = (free >= config.carve_min_views) & (occupied < config.carve_min_agreement * (free + occupied))
            still.append(rays_here[empty.reshape(len(rays_here), len(tried)).all(1)])
        alive = np.concatenate(still)
    out[vv[alive], uu[alive]] = True
    return out


SEEN_THROUGH_DEPTHS_AT_ONCE = 8
"""Depths per ray asked of the other views at once by ``_seen_through`` (few: a ray leaves at its first occupied
depth; measured: more depths a call while few rays are left asks more points and saves nothing)."""


def _coarse_to_fine(count: int) -> np.ndarray:
    """(count,) a permutation of ``range(count)`` that spreads the first indices over the whole range and then fills
    in between (bit-reversed order): a stretch of depths the object occupies is met within a few tries."""
    bits = max(1, int(np.ceil(np.log2(max(count, 2)))))
    index = np.arange(1 << bits)
    reversed_index = np.zeros_like(index)
    for bit in range(bits):
        reversed_index |= ((index >> bit) & 1) << (bits - 1 - bit)
    return reversed_index[reversed_index < count]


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
                 camera: Camera, halo_px: float = 0.0
                 ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None, np.ndarray]:
    """The rendered object ``visible`` (h, w) bool with the band around its outline decided by GrabCut, GrabCut's
    fitted colour models (object, background: OpenCV's 5-component GMMs, BGR) or None where it did not run, and the
    band pixels colour decided ((h, w) bool: neither settled by depth nor outside the band). Band pixels
    whose reading lies on the model stay object, those whose reading is off it (or on the robot) background, and
    colour decides the rest (no reading, or a reading on the object's depth just outside the rendered outline).

    All (h, w) arrays of one crop of the frame: the model's depth, rgb, depth, where the robot's meshes are seen;
    ``ambiguous``: pixels that may be the robot though depth puts them on the model (pass 1 said robot and no mesh
    tells), or None; ``decided``: object pixels colour has decided already (pass 1's, where no view reads depth).
    Pixel sizes scale with the frame's (``camera``) width. ``halo_px``: the sensor's halo in this view (px): the band
    is at least that wide, and a reading on the model within it of the outline settles nothing (the halo carries the
    object's depth onto the background), so colour decides there too.
    """
    nothing_undecided = np.zeros(visible.shape, bool)
    if config.band_px == 0 or visible.sum() < config.min_object_px * camera.area_scale:
        return visible, None, nothing_undecided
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
    probable = (codes == cv2.GC_PR_FGD) | (codes == cv2.GC_PR_BGD)
    if not (codes == cv2.GC_FGD).any() or not probable.any():
        return visible, None, nothing_undecided
    image = np.ascontiguousarray(rgb[crop][..., ::-1])  # OpenCV wants BGR
    scale = min(1.0, config.grabcut_working_width_px / width) if config.grabcut_working_width_px else 1.0
    if min(codes.shape) * scale < config.grabcut_full_resolution_below_px:
        scale = 1.0  # a small crop is cheap at full resolution, and a working pixel would be much of it
    foreground, fgd, bgd = grabcut_resampled(image, codes, config.grabcut_iterations, scale)
    out = np.zeros(visible.shape, bool)
    out[crop] = foreground
    undecided = nothing_undecided.copy()
    undecided[crop] = probable
    return out, (fgd, bgd), undecided
