"""One frame labelled: FK, the 3D foreground, refinement, the check against the robot's meshes, the arm subtracted
-> a label image (0 background, 1 robot, 2 object) and its outcome.

``label_frame`` is pass 1 of every frame; a frame that cannot be labelled (non-finite or out-of-limit joints, no
valid depth, robot out of view, nothing seeded, an empty or whole-image foreground, an unreadable image) comes back
skipped with its reason. ``check_sweep`` raises the errors that would hit every frame of a sweep before any work.
``SweepContext`` is what a sweep's frames share (the robot, its volumes and meshes, the arm mask); ``srn_arm_mask``
and ``model_arm_mask`` make the arm mask (Marm) from the SRN or from the URDF's meshes."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from ..browatzki import browatzki_mask
from ..camera import Camera
from ..contract import LABEL_BACKGROUND, LABEL_OBJECT, LABEL_ROBOT, REFERENCE_WIDTH_PX
from ..errors import InputError
from ..foreground import (
    Foreground,
    ForegroundConfig,
    LinkVolumes,
    grasp_pixel,
    held_object_region,
    mesh_seeds,
    segment_foreground,
    volumes_box,
)
from ..hand_model import in_tool_cylinder
from ..imageio import read_rgb
from ..no_reading import supported_without_reading
from ..objectmask import ObjectConfig, compose_labels, object_mask, trim_halo
from ..raycast import Box, grow_box, mask_box
from ..refine import refine
from ..report import FrameOutcome
from ..robot import RobotModel
from ..robot_check import ModelResiduals, check_robot_mask, halo_width_px, model_residuals, nearer_quantile_m
from ..robot_render import RobotMesh, render_robot, robot_mesh, visible_robot_mask
from ..srn.model import ArmSegmenter
from ..static_scene import SceneChange, extend_through_change, scene_change
from ..sweep import FrameData, FrameRecord, Sweep
from ..timing import StageTimer
from ..transforms import apply_T, inv_T
from .config import CollectConfig
from .measures import CameraMeasures

MESH_SEED_NEAREST_M = 0.05
"""Where the robot's meshes stand in for its seeds, only what lies at least this far before the lens is looked at (no
camera images nearer; the links around the camera's mount would otherwise make the whole image the robot's box)."""


class FrameLabels(NamedTuple):
    """``label_frame``'s result: the outcome, the label image (H, W) uint8 or None, the frame's images (overlays,
    pass 2) or None, the robot's render pass 1 made of it (the model check's: the image box (v0, v1, u0, u1)
    and the z-depth (m) inside it) or None where it made none, and for pass 2 (object sweeps) where a held object
    can be (``Foreground.held_region``) and the frame against its fixed camera's static scene, or None."""

    outcome: FrameOutcome
    labels: np.ndarray | None
    data: FrameData | None
    robot_render: tuple[Box, np.ndarray] | None = None
    held_region: np.ndarray | None = None
    change: SceneChange | None = None


#: Marm for one frame: (frame data, T_base_link, T_base_camera) -> (H, W) bool.
ArmMask = Callable[[FrameData, dict, np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class SweepContext:
    """What every frame of a sweep shares: the robot, its volumes, the sweep and (object sweeps) the arm mask."""

    sweep: Sweep
    robot: RobotModel
    volumes: LinkVolumes
    arm_mask: ArmMask | None = None
    mesh: RobotMesh | None = None
    """The robot's visual meshes where the foreground is checked against them (``CollectConfig.model_check``)."""


def check_sweep(sweep: Sweep, robot: RobotModel) -> None:
    """Configuration errors that would hit every frame, raised before any work (``InputError``)."""
    if sweep.camera.mount_link not in robot.link_names:
        raise InputError(sweep.camera.source or sweep.json_path, "mount.link",
                         f"a link of {robot.urdf_path.name}", sweep.camera.mount_link)
    if sweep.robot.gripper_link not in robot.link_names:
        raise InputError(sweep.json_path, "robot.gripper_link", f"a link of {robot.urdf_path.name}",
                         sweep.robot.gripper_link)
    for index, frame in enumerate(sweep.frames):
        robot.joint_vector(frame.joints, sweep.json_path, f"frames[{index}].joints")
    for frame in sweep.frames:  # the first readable image tells the sweep's size; a broken one is a frame's problem
        try:
            height, width = read_rgb(sweep.rgb_path(frame.id)).shape[:2]
        except InputError:
            continue
        if (width, height) != sweep.camera.size:
            raise InputError(sweep.camera.source or sweep.json_path, "width/height",
                             f"the size of the sweep's images ({width}x{height}, {sweep.rgb_path(frame.id).name})",
                             f"{sweep.camera.width}x{sweep.camera.height}")
        break


def label_frame(context: SweepContext, frame: FrameRecord, config: CollectConfig,
                timer: StageTimer, measures: CameraMeasures = CameraMeasures()) -> FrameLabels:
    """Labels one frame (``FrameLabels``). The robot's meshes are rendered once, in the box of its foreground: the
    model check, the URDF arm mask and pass 2 (``FrameLabels.robot_render``) all take that render.

    ``measures``: what the camera's arm sweeps measured (``CameraMeasures``; none known: the defaults): object sweeps
    keep its halo off the robot's outline and decide the object's outline within it by colour, take a reading nearer
    than the rendered robot by its occluder margin as something in front of the robot (and not arm whatever the SRN
    says, where ``srn_overruled``), and behind a fixed camera take the pixels that are not the static scene's colour as
    the object's evidence where depth has none."""
    sweep, robot = context.sweep, context.robot
    skip = lambda reason: FrameLabels(FrameOutcome(sweep.name, frame.id, "skipped", reason), None, None)  # noqa: E731
    if not all(math.isfinite(v) for v in frame.joints.values()):
        bad = sorted(k for k, v in frame.joints.items() if not math.isfinite(v))
        return skip(f"non-finite joint reading: {', '.join(bad)}")
    q = robot.joint_vector(frame.joints)
    outside = robot.joints_outside_limits(q, config.joint_limit_tolerance)
    if outside:
        return skip(f"joints outside their URDF limits: {', '.join(outside)}")
    with timer("read"):
        try:  # rgb and depth only: an unreadable optional gt/ file costs the metrics, never the label
            data = FrameData(frame, sweep.load_rgb(frame), sweep.load_depth_m(frame), None)
        except InputError as error:
            return skip(f"unreadable input: {error}")
    if not np.isfinite(data.depth_m).any():
        return skip("no valid depth (every pixel is 0)")
    with timer("kinematics"):
        T_base_link = robot.forward_kinematics(q)
        T_base_camera = robot.camera_pose(T_base_link, sweep.camera)
    if sweep.kind == "object" and config.method == "browatzki":
        return _label_browatzki(context, frame, data, T_base_link, T_base_camera, config, timer)
    foreground_config = config.pass1_foreground(sweep)
    with timer("foreground"):
        foreground = segment_foreground(data.depth_m, T_base_link, T_base_camera, robot, context.volumes, sweep.camera,
                                        sweep.robot.gripper_link, sweep.kind == "object", foreground_config)
        in_view, on_meshes = bool(foreground.tested_links), None
        if len(foreground.seed_pixels) == 0:
            # No link origin or axis point seeds: where the robot's link volumes project (an arm entering from the
            # image's edge, the robot's own body before the lens), its meshes tell what is robot instead.
            box = volumes_box(T_base_link, T_base_camera, context.volumes, sweep.camera, MESH_SEED_NEAREST_M)
            in_view |= box is not None
            if box is not None and context.mesh is not None and foreground_config.mesh_seed_margin_m > 0:
                foreground, on_meshes = _seeded_from_meshes(context, data, T_base_link, T_base_camera, box,
                                                            foreground, foreground_config)
    if (sweep.kind != "object" and len(foreground.seed_pixels) == 0 and on_meshes is not None
            and on_meshes.sum() >= config.min_foreground_px * sweep.camera.area_scale):
        # The robot without a reading (nearer than the sensor's range): its rendered meshes are its label.
        labels = np.where(on_meshes, LABEL_ROBOT, LABEL_BACKGROUND).astype(np.uint8)
        return FrameLabels(FrameOutcome(sweep.name, frame.id, "labelled", None, (), int(on_meshes.sum())), labels,
                           data)
    if sweep.kind == "background" and (not in_view or len(foreground.seed_pixels) == 0):
        # The robot's view with the arm out of sight: all background, as it should be.
        empty = np.zeros(data.depth_m.shape, np.uint8)
        return FrameLabels(FrameOutcome(sweep.name, frame.id, "labelled", None, (), 0), empty, data)
    if not in_view:
        return skip("robot out of view: none of its links' volumes projects into the image")
    if len(foreground.seed_pixels) == 0:
        return skip("nothing seeded: no link passed the depth test D <= z + lambda, no reading on its meshes")
    with timer("refine"):
        mask = refine(foreground.mask, data.rgb, data.depth_m, config.refine, foreground.held_region)
    residuals, on_model, in_front, robot_render = None, None, None, None
    halo_px = measures.halo_px
    occluder_margin_m = measures.occluder_margin_m
    if occluder_margin_m is None:
        occluder_margin_m = config.objects.model_occluder_margin_m
    if context.mesh is not None and mask.any():
        with timer("model_check"):
            camera = sweep.camera
            margin_px = round(config.model_check.render_margin_px * camera.width / REFERENCE_WIDTH_PX)
            box = grow_box(mask_box(mask), margin_px, camera)
            render = render_robot(context.mesh, T_base_link, T_base_camera, camera, threads=1, within=box)
            robot_render = (box, render.depth_m[box[0]:box[1], box[2]:box[3]])
            measured = model_residuals(mask, render.depth_m, data.depth_m, config.model_check)
            hand = None  # an arm frame's empty hand, where both the halo and the occluder margin are measured
            if foreground.held_region is None:
                hand = empty_hand(data.depth_m, render.depth_m, T_base_link, T_base_camera, sweep, config)
            measured = replace(measured, halo_px=frame_halo_px(data.depth_m, render.depth_m, measured,
                                                               foreground.held_region, T_base_link, T_base_camera,
                                                               sweep, config, hand))
            if sweep.kind == "arm" and hand is not None:
                measured = replace(measured, hand_nearer_m=frame_hand_nearer_m(render.depth_m, hand, sweep, config))
            residuals = measured.to_dict()
            mask = check_robot_mask(mask, render.depth_m, data.depth_m, config.model_check, foreground.held_region,
                                    halo_px)
            if sweep.kind != "object" and config.model_check.outline_by_colour:
                tolerance_px = config.model_check.tolerance_px * camera.width / REFERENCE_WIDTH_PX
                band_px = residuals["halo_px"] + tolerance_px  # the outline's uncertainty: halo, render overhang
                mask = trim_halo(mask, data.rgb, band_px, np.zeros_like(mask))
            # The rendered robot (its URDF meshes and the learned hand) where nothing measured is in front of it.
            on_model = visible_robot_mask(render, data.depth_m, occluder_margin_m)
            in_front = np.isfinite(render.depth_m) & ~on_model  # a reading that far in front of the meshes
    area_scale = sweep.camera.area_scale
    pixels = int(mask.sum())
    if pixels < config.min_foreground_px * area_scale:
        return skip(f"empty foreground ({pixels} px)")
    if pixels >= mask.size * config.max_foreground_fraction:
        return skip("foreground covers the whole image")
    if sweep.kind != "object":
        labels = np.where(mask, LABEL_ROBOT, LABEL_BACKGROUND).astype(np.uint8)
        return FrameLabels(FrameOutcome(sweep.name, frame.id, "labelled", None, foreground.seeded_links, pixels,
                                        model=residuals), labels, data)
    with timer(f"arm_{config.arm_mask}"):
        if config.arm_mask == "model" and on_model is not None:
            arm = on_model  # the URDF arm mask is the model check's render (the same meshes and occluder margin)
        else:
            assert context.arm_mask is not None  # every object sweep labelled by subtraction has one (workers)
            arm = context.arm_mask(data, T_base_link, T_base_camera)
            if on_model is not None and config.objects.subtract_model_surface:
                arm = arm | on_model
                if measures.srn_overruled and in_front is not None:
                    arm &= ~in_front
    with timer("object"):
        obj = object_mask(mask, arm, config.objects, foreground.held_region)
        if halo_px >= 1:
            obj = trim_halo(obj, data.rgb, halo_px, arm)
        change, scene = None, measures.scene()
        if scene is not None and config.static_scene.enabled:
            change = scene_change(data.rgb, scene, config.static_scene, foreground.held_region)
            if foreground.held_region is not None:
                obj = extend_through_change(obj, change, foreground.held_region, arm)
        supported = supported_without_reading(obj, data.depth_m, data.rgb, arm, config.objects.no_reading,
                                              change=change)
        mask = (mask & ~(obj & ~supported)) | supported  # a hole beside a link that is neither arm nor object: scene
        obj = supported
    object_px = int(obj.sum())
    if object_px < config.objects.min_object_px * area_scale:  # the labels go on to pass 2's model, if it follows
        return FrameLabels(FrameOutcome(sweep.name, frame.id, "skipped", f"all-robot foreground: {config.arm_mask} "
                                        f"arm mask leaves {object_px} object px of {pixels}", foreground.seeded_links,
                                        pixels, object_px, model=residuals), compose_labels(mask, obj), data,
                           robot_render, foreground.held_region, change)
    outcome = FrameOutcome(sweep.name, frame.id, "labelled", None, foreground.seeded_links, pixels, object_px,
                           model=residuals)
    return FrameLabels(outcome, compose_labels(mask, obj), data, robot_render, foreground.held_region, change)


def _seeded_from_meshes(context: SweepContext, data: FrameData, T_base_link: dict, T_base_camera: np.ndarray,
                        box: Box, foreground: Foreground,
                        config: ForegroundConfig) -> tuple[Foreground, np.ndarray | None]:
    """A frame no link origin or axis point seeded, seeded from the robot's meshes inside ``box`` (its link volumes'
    image box): (the foreground grown from the readings on the meshes (``mesh_seeds``) or ``foreground`` as it was,
    and where there is no such reading, the rendered meshes that no reading contradicts (H, W) bool, else None)."""
    assert context.mesh is not None  # the caller seeds from meshes only where it has them
    sweep = context.sweep
    hit_box = _rendered_box(context.mesh, T_base_link, T_base_camera, sweep.camera, box)
    if hit_box is None:
        return foreground, None
    render = render_robot(context.mesh, T_base_link, T_base_camera, sweep.camera, threads=1, within=hit_box)
    seeds = mesh_seeds(data.depth_m, render.depth_m, config.mesh_seed_margin_m)
    if len(seeds):
        return segment_foreground(data.depth_m, T_base_link, T_base_camera, context.robot, context.volumes,
                                  sweep.camera, sweep.robot.gripper_link, sweep.kind == "object", config,
                                  seeds), None
    off_meshes = np.abs(data.depth_m - render.depth_m) > config.mesh_seed_margin_m  # NaN (no reading) is not off
    return foreground, np.isfinite(render.depth_m) & ~off_meshes


MESH_SEED_PREVIEW_SCALE = 4
"""Where the meshes stand in for the seeds, they are first ray cast at 1/this of the resolution to find where they
are at all (the links around the camera's mount cover the whole image's box, and a frame with the arm out of view
would cost a full-resolution cast of each)."""


def _rendered_box(mesh: RobotMesh, T_base_link: dict, T_base_camera: np.ndarray, camera: Camera,
                  box: Box) -> Box | None:
    """The box (v0, v1, u0, u1) inside ``box`` where the robot's meshes are hit, from a cast at 1 /
    ``MESH_SEED_PREVIEW_SCALE`` of the resolution grown by one preview pixel; None where none is."""
    scale = MESH_SEED_PREVIEW_SCALE
    preview = camera.resized(max(1, camera.width // scale), max(1, camera.height // scale))
    sx, sy = preview.width / camera.width, preview.height / camera.height
    within = (int(box[0] * sy), int(np.ceil(box[1] * sy)), int(box[2] * sx), int(np.ceil(box[3] * sx)))
    hit = np.isfinite(render_robot(mesh, T_base_link, T_base_camera, preview, threads=1, within=within).depth_m)
    if not hit.any():
        return None
    v0, v1, u0, u1 = mask_box(hit)
    return (max(int((v0 - 1) / sy), 0), min(int(np.ceil((v1 + 1) / sy)), camera.height),
            max(int((u0 - 1) / sx), 0), min(int(np.ceil((u1 + 1) / sx)), camera.width))


def frame_halo_px(depth_m: np.ndarray, robot_depth_m: np.ndarray, residuals: ModelResiduals,
                  held_region: np.ndarray | None, T_base_link: dict, T_base_camera: np.ndarray, sweep: Sweep,
                  config: CollectConfig, hand: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """The sensor's halo past the robot's rendered outline in one frame (``robot_check.halo_width_px``), px: in arm
    sweeps on the robot within the held-object sphere (the hand, where objects will be: the halo depends on what
    lies behind), without the readings where an unmodelled tool can be (``hand_model.in_tool_cylinder``; ``hand``:
    that ``empty_hand`` when made already); in object sweeps away from the sphere (a held object would count as
    halo). 0 without a depth residual to measure from."""
    silhouette = np.isfinite(robot_depth_m)
    if not np.isfinite(residuals.depth_residual_m) or not silhouette.any():
        return 0.0
    if held_region is not None:
        region, depth = silhouette & ~held_region, depth_m
    else:
        region, depth = hand or empty_hand(depth_m, robot_depth_m, T_base_link, T_base_camera, sweep, config)
    search_px = max(1, round(config.model_check.halo_search_px * sweep.camera.width / REFERENCE_WIDTH_PX))
    return halo_width_px(depth, robot_depth_m, region, residuals.depth_residual_m, search_px,
                         config.model_check.agree_margin_m)


def frame_hand_nearer_m(robot_depth_m: np.ndarray, hand: tuple[np.ndarray, np.ndarray], sweep: Sweep,
                        config: CollectConfig) -> float:
    """Arm sweeps: how much nearer than the rendered hand (``robot_depth_m``) its own readings come in one frame (m,
    ``robot_check.nearer_quantile_m`` over ``hand``, the frame's ``empty_hand``); NaN with too few readings. The
    object sweeps' occluder margin is taken from it (``ObjectConfig``)."""
    region, depth = hand
    objects = config.objects
    return nearer_quantile_m(depth, robot_depth_m, region, objects.occluder_quantile,
                             round(objects.occluder_min_readings * sweep.camera.area_scale))


def empty_hand(depth_m: np.ndarray, robot_depth_m: np.ndarray, T_base_link: dict, T_base_camera: np.ndarray,
                sweep: Sweep, config: CollectConfig) -> tuple[np.ndarray, np.ndarray]:
    """An arm frame's rendered robot within the held-object sphere ((H, W) bool) and its depth (m) without the
    readings where an unmodelled tool can be (NaN there): the empty hand, as the object sweeps will hold things."""
    T_camera_gripper = inv_T(T_base_camera) @ T_base_link[sweep.robot.gripper_link]
    center = apply_T(T_camera_gripper, np.array([0.0, 0.0, config.foreground.grasp_offset_m]))
    region = held_object_region(robot_depth_m, sweep.camera, center, config.foreground.held_object_radius_m) & \
        np.isfinite(robot_depth_m)
    tool = in_tool_cylinder(depth_m, sweep.camera, T_camera_gripper, config.hand.tool_radius_m,
                            config.hand.tool_reach_m)
    return region, np.where(tool, np.nan, depth_m).astype(np.float32)


def _label_browatzki(context: SweepContext, frame: FrameRecord, data: FrameData, T_base_link: dict,
                     T_base_camera: np.ndarray, config: CollectConfig, timer: StageTimer) -> FrameLabels:
    """The baseline on one object frame: boxes at the projected grasp point, object = 2, the rest 0."""
    sweep = context.sweep
    uv = grasp_pixel(T_base_link, T_base_camera, sweep.robot.gripper_link, sweep.camera,
                     config.foreground.grasp_offset_m)
    if uv is None:
        return FrameLabels(FrameOutcome(sweep.name, frame.id, "skipped", "gripper out of view"), None, None)
    with timer("browatzki"):
        obj = browatzki_mask(data.rgb, (float(uv[0]), float(uv[1])), config.browatzki)
    labels = np.where(obj, LABEL_OBJECT, LABEL_BACKGROUND).astype(np.uint8)
    return FrameLabels(FrameOutcome(sweep.name, frame.id, "labelled", None, (), 0, int(obj.sum())), labels, data)


def srn_arm_mask(segmenter: ArmSegmenter) -> ArmMask:
    """Marm from the SRN: the network's robot mask of the frame's RGB."""
    return lambda data, T_base_link, T_base_camera: segmenter(data.rgb)


def model_arm_mask(robot: RobotModel, camera: Camera, config: ObjectConfig, mesh: RobotMesh | None = None) -> ArmMask:
    """Marm from the URDF's visual meshes (``mesh``: ``robot_mesh(robot)`` when made already) ray cast at FK,
    less what is measured in front of them."""
    mesh = mesh if mesh is not None else robot_mesh(robot)

    def arm(data: FrameData, T_base_link: dict, T_base_camera: np.ndarray) -> np.ndarray:
        assert mesh is not None  # collect refuses --arm-mask model for a URDF without visual meshes
        render = render_robot(mesh, T_base_link, T_base_camera, camera)
        return visible_robot_mask(render, data.depth_m, config.model_occluder_margin_m)
    return arm
