"""The labelling pipeline over sweeps: per frame FK, 3D foreground, refinement, label PNG; journal, report.

``collect`` writes the contract's output folder::

    OUT/labels/<sweep>/<id>.png   0 background, 1 robot, 2 object (object sweeps: pass 2's)
    OUT/pass1/<sweep>/<id>.png    pass 1's labels of the object sweeps pass 2 relabelled
    OUT/amodal/<sweep>/<id>.png   the object model's whole silhouette (2) in each frame (pass 2)
    OUT/overlays/<sweep>/<id>.png labels over RGB for a sample of frames
    OUT/srn/srn.pt                the SRN trained on the arm sweeps (and srn.pt.resume, its training state)
    OUT/journal/<sweep>.jsonl     one line per finished frame (what makes a rerun resume)
    OUT/clouds/<object>.ply       each object fused over its sweep in the gripper frame (+ _mesh.ply, fusion.json)
    OUT/coco/                     COCO instances of the object labels (train/val.json, images/, export.json)
    OUT/view.html                 the clouds and one frame in 3D (Meshcat, a self-contained page)
    OUT/report.json, report.md    per-frame status and reasons, per-stage timings

Order of work: arm and background sweeps are labelled first (the kinematic foreground Mfg is
the arm label); the SRN is trained on them (or given with ``srn_checkpoint``); then each object
sweep frame gets Mobject = open(Mfg AND NOT Msrn, J3) (pass 1, into ``OUT/pass1/``), and with
``passes=2`` (the default) the whole sweep is labelled again from its fused, carved object model
(``relabel``, ``pass2``: ``OUT/labels/``, ``OUT/amodal/``), which also fuses its cloud.
``method='browatzki'`` labels object sweeps with the pixel-model baseline instead;
``arm_mask='model'`` subtracts the arm rendered from the URDF's meshes instead of the SRN's.

A frame that cannot be labelled (no valid depth, joints outside limits or NaN, robot out of
view, nothing seeded, empty foreground, an unreadable image) is skipped with its reason; the
run goes on. Errors that would hit every frame (unknown joint names, a camera whose size
disagrees with the images, a mount link the URDF lacks) stop the run before any work.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from .browatzki import BrowatzkiConfig, browatzki_mask
from .calibration_check import camera_source
from .camera import write_camera
from .clouds import cloud_names, fuse_outputs, fuse_sweep
from .coco import CocoConfig, export_coco
from .contract import LABEL_BACKGROUND, LABEL_OBJECT, LABEL_ROBOT, REFERENCE_WIDTH_PX
from .engines import EngineConfig, make_engine
from .errors import ConfigError, InputError
from .foreground import (
    ForegroundConfig,
    LinkVolumes,
    grasp_pixel,
    held_object_region,
    link_volumes,
    segment_foreground,
)
from .fusion import FusionConfig
from .hand_model import HandModelConfig, build_hand_model, in_tool_cylinder, unmodelled_labels, with_hand
from .imageio import (
    PNG_STRATEGY_LABELS,
    read_rgb,
    remove_temporaries,
    write_bytes_atomic,
    write_json_atomic,
    write_png,
    write_text_atomic,
)
from .metrics import BOUNDARY_F_TOLERANCE_RATIO
from .objectmask import ObjectConfig, compose_labels, object_mask, trim_halo
from .pass2 import PASS1_FOLDER, FramePass2, Pass1Frame, fits_in_memory, relabel_sweep
from .raycast import Box, grow_box, mask_box
from .refine import RefineConfig, refine
from .relabel import ObjectModel, PassView, RelabelConfig
from .report import REPORT_FORMAT, CollectReport, FrameOutcome, SrnRecord, SweepReport, write_report
from .robot import RobotModel
from .robot_check import (
    ModelCheckConfig,
    ModelResiduals,
    check_robot_mask,
    drift_flags,
    halo_width_px,
    model_residuals,
)
from .robot_render import (
    RobotMesh,
    render_robot,
    robot_mesh,
    visible_robot_mask,
)
from .srn.model import ArmSegmenter, check_compatible, read_checkpoint
from .srn.train import TrainConfig, TrainSummary, resolve_device, train_from_sweeps
from .sweep import FrameData, FrameRecord, Sweep, finite_joints
from .time_offset import TimeOffsetConfig, estimate_time_offset, has_stamps, joints_at, shift_frames
from .timing import StageTimer
from .visualize import overlay_labels

METHODS = ("rslos", "browatzki")
ARM_MASKS = ("srn", "model")
PASSES = (1, 2)
CALIBRATE = ("off", "auto")
CALIB_FOLDER = "calib"
SRN_FILE = Path("srn") / "srn.pt"
HAND_FOLDER = "hand"
VIEW_PAGE = "view.html"
OUTPUT_ONLY_FIELDS = ("fusion", "coco", "view_page", "engine")
"""CollectConfig fields that shape what is made from the labels (or where the work runs), not the labels: a
resumed run may change them."""


class FrameLabels(NamedTuple):
    """``label_frame``'s result: the outcome, the label image (H, W) uint8 or None, the frame's images (overlays,
    pass 2) or None, and the robot's render pass 1 made of it (the model check's: the image box (v0, v1, u0, u1)
    and the z-depth (m) inside it), or None where it made none."""

    outcome: FrameOutcome
    labels: np.ndarray | None
    data: FrameData | None
    robot_render: tuple[Box, np.ndarray] | None = None


#: Marm for one frame: (frame data, T_base_link, T_base_camera) -> (H, W) bool.
ArmMask = Callable[[FrameData, dict, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class CollectConfig:
    """Everything that decides the outputs (a rerun resumes only with the same labelling settings)."""

    method: str = "rslos"
    """``rslos`` (foreground minus arm) or ``browatzki`` (the paper's baseline) for object sweeps."""
    arm_mask: str = "srn"
    """Marm from the ``srn`` (default) or the URDF's meshes rendered at FK (``model``)."""
    foreground: ForegroundConfig = field(default_factory=ForegroundConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    model_check: ModelCheckConfig = field(default_factory=ModelCheckConfig)
    """The refined foreground checked against the robot's rendered meshes, where the URDF has them (``robot_check``;
    ``enabled=False``: ``collect --no-model-prior``, the depth foreground as it is)."""
    hand: HandModelConfig = field(default_factory=HandModelConfig)
    """The robot's unmodelled hand (a tool on the flange) learned from the arm sweeps and added to its meshes for the
    object sweeps (``hand_model``; ``enabled=False``: ``collect --no-hand-model``)."""
    objects: ObjectConfig = field(default_factory=ObjectConfig)
    browatzki: BrowatzkiConfig = field(default_factory=BrowatzkiConfig)
    srn: TrainConfig = field(default_factory=TrainConfig)
    """How the SRN is trained when no checkpoint is given."""
    calibrate: str = "off"
    """``auto``: the calibration check (``calib check``) runs on each camera's arm and object sweeps first; a camera
    that fails it is replaced by its correction, written to ``OUT/calib/<camera>.corrected.json`` (the original file is
    never touched), and every sweep of that camera is labelled with it. ``off``: the cameras as recorded."""
    time_offset: float | str = 0.0
    """Camera-joint clock offset, s: an image stamped t shows the joints at t + offset (every frame's joints are
    interpolated there; sweeps with increasing stamps only). ``"auto"``: estimated by aligning the robot's rendered
    silhouette with the depth foreground over the sweeps (``time_offset``), reported, then applied."""
    time_search: TimeOffsetConfig = field(default_factory=TimeOffsetConfig)
    """How ``time_offset="auto"`` searches."""
    passes: int = 2
    """Object sweeps: 1 labels each frame on its own (the paper's subtraction); 2 (default) then labels every frame
    again from the sweep's object model and the robot's meshes (``relabel``), pass 1's labels kept in ``pass1/``."""
    relabel: RelabelConfig = field(default_factory=RelabelConfig)
    """Pass 2's model, carving and relabelling thresholds."""
    fusion: FusionConfig = field(default_factory=FusionConfig)
    """How each object sweep's labelled frames are fused into ``clouds/``."""
    coco: CocoConfig | None = field(default_factory=CocoConfig)
    """COCO export of the labels into ``OUT/coco`` (``rslos3d.coco``); None: no export."""
    view_page: bool = True
    """Write ``view.html``: the Meshcat scene of the clouds and one frame, a self-contained page."""
    engine: EngineConfig = field(default_factory=EngineConfig)
    """Where the per-frame stages run (this process, local workers, Ray actors): never changes the outputs."""
    overlays_per_sweep: int = 6
    """Frames per sweep drawn as overlays (evenly spaced)."""
    joint_limit_tolerance: float = 1e-3
    """Joint readings this far outside the URDF limits are still accepted (rad or m)."""
    min_foreground_px: int = 50
    """A foreground smaller than this (px at 640x480, scaled by area) is reported, not labelled."""
    max_foreground_fraction: float = 0.98
    """A foreground covering more of the image than this is reported, not labelled (a wall at arm's length)."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(self, "method", f"one of {METHODS}", self.method)
        if self.arm_mask not in ARM_MASKS:
            raise ConfigError(self, "arm_mask", f"one of {ARM_MASKS}", self.arm_mask)
        if self.passes not in PASSES:
            raise ConfigError(self, "passes", f"one of {PASSES}", self.passes)
        if self.time_offset != "auto" and not (isinstance(self.time_offset, (int, float))
                                                and math.isfinite(self.time_offset)):
            raise ConfigError(self, "time_offset", "'auto' or a number of seconds", self.time_offset)
        if self.calibrate not in CALIBRATE:
            raise ConfigError(self, "calibrate", f"one of {CALIBRATE}", self.calibrate)

    def pass1_foreground(self, sweep: Sweep) -> ForegroundConfig:
        """The foreground settings pass 1 labels ``sweep`` with: seeds along the approach axis too where pass 2
        follows (it carves away what they wrongly add); ``passes`` 1 keeps ``foreground`` as given (the paper's)."""
        if not self.relabels(sweep) or self.foreground.grasp_seed_radius_m > 0:
            return self.foreground
        return replace(self.foreground, grasp_seed_radius_m=self.relabel.grasp_seed_radius_m)

    def relabels(self, sweep: Sweep) -> bool:
        """Whether pass 2 relabels ``sweep`` (object sweeps labelled by subtraction, with ``passes`` 2)."""
        return self.passes == 2 and self.method == "rslos" and sweep.kind == "object"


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
                timer: StageTimer, halo_px: float = 0.0) -> FrameLabels:
    """Labels one frame (``FrameLabels``). The robot's meshes are rendered once, in the box of its foreground: the
    model check, the URDF arm mask and pass 2 (``FrameLabels.robot_render``) all take that render.

    ``halo_px``: the camera's halo past outlines (measured on the arm sweeps' robot at the hand; 0: none known):
    object sweeps keep it off the robot's outline and decide the object's outline within it by colour."""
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
    with timer("foreground"):
        foreground = segment_foreground(data.depth_m, T_base_link, T_base_camera, robot, context.volumes, sweep.camera,
                                        sweep.robot.gripper_link, sweep.kind == "object",
                                        config.pass1_foreground(sweep))
    if sweep.kind == "background" and (not foreground.tested_links or len(foreground.seed_pixels) == 0):
        # The robot's view with the arm out of sight: all background, as it should be.
        empty = np.zeros(data.depth_m.shape, np.uint8)
        return FrameLabels(FrameOutcome(sweep.name, frame.id, "labelled", None, (), 0), empty, data)
    if not foreground.tested_links:
        return skip("robot out of view: no link origin projects into the image")
    if len(foreground.seed_pixels) == 0:
        return skip("nothing seeded: no link passed the depth test D <= z + lambda")
    with timer("refine"):
        mask = refine(foreground.mask, data.rgb, data.depth_m, config.refine, foreground.held_region)
    residuals, on_model, robot_render = None, None, None
    if context.mesh is not None and mask.any():
        with timer("model_check"):
            camera = sweep.camera
            margin_px = round(config.model_check.render_margin_px * camera.width / REFERENCE_WIDTH_PX)
            box = grow_box(mask_box(mask), margin_px, camera)
            render = render_robot(context.mesh, T_base_link, T_base_camera, camera, threads=1, within=box)
            robot_render = (box, render.depth_m[box[0]:box[1], box[2]:box[3]])
            residuals = model_residuals(mask, render.depth_m, data.depth_m, config.model_check)
            residuals = replace(residuals, halo_px=frame_halo_px(data.depth_m, render.depth_m, residuals,
                                                                 foreground.held_region, T_base_link, T_base_camera,
                                                                 sweep, config)).to_dict()
            mask = check_robot_mask(mask, render.depth_m, data.depth_m, config.model_check, foreground.held_region,
                                    halo_px)
            # The rendered robot (its URDF meshes and the learned hand) where nothing measured is in front of it.
            on_model = visible_robot_mask(render, data.depth_m, config.objects.model_occluder_margin_m)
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
            arm = context.arm_mask(data, T_base_link, T_base_camera)
            if on_model is not None and config.objects.subtract_model_surface:
                arm = arm | on_model
    with timer("object"):
        obj = object_mask(mask, arm, config.objects, foreground.held_region)
        if halo_px >= 1:
            obj = trim_halo(obj, data.rgb, halo_px, arm)
    object_px = int(obj.sum())
    if object_px < config.objects.min_object_px * area_scale:  # the labels go on to pass 2's model, if it follows
        return FrameLabels(FrameOutcome(sweep.name, frame.id, "skipped", f"all-robot foreground: {config.arm_mask} "
                                        f"arm mask leaves {object_px} object px of {pixels}", foreground.seeded_links,
                                        pixels, object_px, model=residuals), compose_labels(mask, obj), data,
                           robot_render)
    outcome = FrameOutcome(sweep.name, frame.id, "labelled", None, foreground.seeded_links, pixels, object_px,
                           model=residuals)
    return FrameLabels(outcome, compose_labels(mask, obj), data, robot_render)


def frame_halo_px(depth_m: np.ndarray, robot_depth_m: np.ndarray, residuals: ModelResiduals,
                  held_region: np.ndarray | None, T_base_link: dict, T_base_camera: np.ndarray, sweep: Sweep,
                  config: CollectConfig) -> float:
    """The sensor's halo past the robot's rendered outline in one frame (``robot_check.halo_width_px``), px: in arm
    sweeps on the robot within the held-object sphere (the hand, where objects will be: the halo depends on what
    lies behind), without the readings where an unmodelled tool can be (``hand_model.in_tool_cylinder``); in object
    sweeps away from the sphere (a held object would count as halo). 0 without a depth residual to measure from."""
    silhouette = np.isfinite(robot_depth_m)
    if not np.isfinite(residuals.depth_residual_m) or not silhouette.any():
        return 0.0
    from .transforms import apply_T, inv_T

    T_camera_gripper = inv_T(T_base_camera) @ T_base_link[sweep.robot.gripper_link]
    if held_region is not None:
        region, depth = silhouette & ~held_region, depth_m
    else:
        center = apply_T(T_camera_gripper, np.array([0.0, 0.0, config.foreground.grasp_offset_m]))
        region = held_object_region(robot_depth_m, sweep.camera, center, config.foreground.held_object_radius_m) & \
            silhouette
        tool = in_tool_cylinder(depth_m, sweep.camera, T_camera_gripper, config.hand.tool_radius_m,
                                config.hand.tool_reach_m)
        depth = np.where(tool, np.nan, depth_m).astype(np.float32)
    search_px = max(1, round(config.model_check.halo_search_px * sweep.camera.width / REFERENCE_WIDTH_PX))
    return halo_width_px(depth, robot_depth_m, region, residuals.depth_residual_m, search_px,
                         config.model_check.agree_margin_m)


def _label_browatzki(context: SweepContext, frame: FrameRecord, data: FrameData, T_base_link: dict,
                     T_base_camera: np.ndarray, config: CollectConfig, timer: StageTimer):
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


def model_arm_mask(robot: RobotModel, camera, config: ObjectConfig, mesh=None) -> ArmMask:
    """Marm from the URDF's visual meshes (``mesh``: ``robot_mesh(robot)`` when made already) ray cast at FK,
    less what is measured in front of them."""
    mesh = mesh if mesh is not None else robot_mesh(robot)

    def arm(data: FrameData, T_base_link: dict, T_base_camera: np.ndarray) -> np.ndarray:
        render = render_robot(mesh, T_base_link, T_base_camera, camera)
        return visible_robot_mask(render, data.depth_m, config.model_occluder_margin_m)
    return arm


class Journal:
    """Append-only record of finished frames per sweep; a torn last line (a killed run) is ignored."""

    def __init__(self, out: Path):
        self.folder = out / "journal"
        self.folder.mkdir(parents=True, exist_ok=True)

    def read(self, sweep: str) -> dict[str, dict]:
        path = self.folder / f"{sweep}.jsonl"
        done: dict[str, dict] = {}
        if not path.exists():
            return done
        for line in path.read_text().splitlines():
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # the line a killed run left half-written
            done[record["id"]] = record
        return done

    def append(self, outcome: FrameOutcome) -> None:
        path = self.folder / f"{outcome.sweep}.jsonl"
        line = json.dumps(asdict(outcome)) + "\n"
        if path.exists() and path.stat().st_size:
            with open(path, "rb") as handle:  # a killed run's torn last line must not swallow this one
                handle.seek(-1, 2)
                if handle.read(1) != b"\n":
                    line = "\n" + line
        with open(path, "a") as handle:
            handle.write(line)
            handle.flush()


@dataclass(frozen=True)
class CollectSummary:
    """What ``collect`` did: outcomes of every frame and per-stage milliseconds per frame."""

    out: Path
    outcomes: tuple[FrameOutcome, ...]
    stage_ms: dict[str, float]
    resumed: int
    srn: SrnRecord | None = None
    """How the SRN was trained (or which checkpoint was given), for the report."""
    metrics: dict | None = None
    """``evaluate``'s overall figures, where the sweeps have ground truth."""
    clouds: dict | None = None
    """``clouds/fusion.json``: per object the views fused or why there is no cloud."""
    cloud_scores: dict | None = None
    """``evaluate``'s cloud scores against the true meshes, where the sweeps name them."""
    coco: dict | None = None
    """``coco/export.json``'s counts once written, or ``{"error": why not}``."""
    view_page: str | None = None
    """``view.html`` once written (the Meshcat scene as a static page), or why it was not."""
    pass2: dict | None = None
    """Per object sweep relabelled by pass 2: its model (views, triangles, carved) or why it has none."""
    calibration: dict | None = None
    """``collect --calibrate auto``: per camera file, the check's verdict, the correction and which camera labelled."""
    time_offset: dict | None = None
    """``collect --time-offset``: the offset applied (s), how it was found and the sweeps it moved."""
    hand: dict | None = None
    """Per robot (URDF, gripper link): the learned unmodelled hand (views, triangles, reach) or why there is none."""

    @property
    def labelled(self) -> int:
        return sum(o.status == "labelled" for o in self.outcomes)

    @property
    def skipped(self) -> int:
        return sum(o.status == "skipped" for o in self.outcomes)


def collect(sweeps: Sequence[Sweep], out: str | Path, config: CollectConfig = CollectConfig(),
            progress: Callable[[int], None] | None = None, force: bool = False, srn_checkpoint: Path | None = None,
            train_progress: Callable[[str, int, int], None] | None = None) -> CollectSummary:
    """Labels every frame of ``sweeps`` into ``out``; frames already in the journal are kept (resume).

    Arm and background sweeps first, then (for object sweeps, method ``rslos`` with the SRN) the
    SRN is trained into ``out/srn/srn.pt`` unless ``srn_checkpoint`` is given, then object sweeps.
    ``progress(n)`` counts frames; ``train_progress`` is passed to the SRN training.
    """
    out = Path(out)
    names = [s.name for s in sweeps]
    if len(set(names)) != len(names):
        duplicate = next(n for n in names if names.count(n) > 1)
        raise InputError(None, "sweeps", "sweep folders with distinct names", f"'{duplicate}' twice")
    for sweep in sweeps:  # configuration errors first, before any frame is touched
        robot, volumes = robot_and_volumes(sweep.robot.urdf, config.foreground)  # labelling in this process reuses them
        check_sweep(sweep, robot)
    calibration = None
    if config.calibrate == "auto":
        sweeps, calibration = calibrate_cameras(sweeps, Path(out))
    time_offset = None
    if config.time_offset != 0:
        sweeps, time_offset = apply_time_offset(sweeps, config)
    contexts = [SweepContext(sweep, *robot_and_volumes(sweep.robot.urdf, config.foreground)) for sweep in sweeps]
    object_sweeps = [c.sweep for c in contexts if c.sweep.kind == "object"]
    needs_srn = bool(object_sweeps) and config.method == "rslos" and config.arm_mask == "srn"
    checkpoint = None
    if needs_srn and srn_checkpoint is None and not any(s.kind == "arm" for s in sweeps):
        raise InputError(object_sweeps[0].json_path, "kind", "arm sweeps among the inputs to train the SRN on, "
                         "or a trained SRN (--srn CKPT)",
                         f"only object/background sweeps ({len(object_sweeps)} object)")
    if needs_srn and srn_checkpoint is not None:
        checkpoint, _ = read_checkpoint(srn_checkpoint)
        for sweep in object_sweeps:
            check_compatible(checkpoint, sweep.camera.size, sweep.json_path)
    elif needs_srn:
        arm_sizes = {s.camera.size for s in sweeps if s.kind == "arm"}
        for sweep in object_sweeps:
            if sweep.camera.size not in arm_sizes:
                raise InputError(sweep.camera.source or sweep.json_path, "width/height",
                                 "the image size of the arm sweeps the SRN is trained on (" +
                                 ", ".join(f"{w}x{h}" for w, h in sorted(arm_sizes)) + ")",
                                 f"{sweep.camera.width}x{sweep.camera.height}")
    if bool(object_sweeps) and config.method == "rslos" and config.arm_mask == "model":
        for context in contexts:
            if context.sweep.kind == "object" and not context.robot.visual_meshes:
                raise InputError(context.robot.urdf_path, "visual", "visual meshes (needed by --arm-mask model)",
                                 "none")

    out.mkdir(parents=True, exist_ok=True)
    remove_temporaries(out)  # what a killed run's writer left half-way (before any worker of this run starts)
    labelling = {k: v for k, v in asdict(config).items() if k not in OUTPUT_ONLY_FIELDS}
    settings = {"format": REPORT_FORMAT, "config": _jsonable(labelling),
                "srn_checkpoint": _file_digest(srn_checkpoint) if srn_checkpoint else None}
    settings_path = out / "journal" / "settings.json"
    journal = Journal(out)
    if force:
        for path in journal.folder.glob("*.jsonl"):
            path.unlink()
        for path in (out / SRN_FILE, out / SRN_FILE.with_name(SRN_FILE.name + ".resume")):
            path.unlink(missing_ok=True)
    elif settings_path.exists() and json.loads(settings_path.read_text()) != settings:
        raise InputError(out, "journal/settings.json", "the settings of the run being resumed (use --force "
                         "to relabel, or another --out)", "different settings")
    write_json_atomic(settings_path, settings)

    timer = StageTimer()
    outcomes: list[FrameOutcome] = []
    with make_engine(config.engine) as engine:
        pass2: dict[str, dict] = {}
        fused: dict[str, dict] = {}
        hands: dict[tuple[str, str], dict] = {}
        resumed, srn_report = _label_all(contexts, out, config, engine, journal, timer, outcomes, progress,
                                         needs_srn, checkpoint, srn_checkpoint, train_progress, pass2, fused, hands)
    processed = len(outcomes) - resumed
    clouds = None
    later = [c for c in contexts if c.sweep.kind == "object"]
    if later:  # recomputed from the label files on every run: a resumed run fuses what is there now
        with timer("fusion"):
            clouds = fuse_outputs(out, [c.sweep for c in later], config.fusion, fused=fused)
    with_gt = [s for s in sweeps if any(s.gt_path(f.id).exists() for f in s.frames[:1])]
    summary = CollectSummary(out, tuple(outcomes), timer.per_frame_ms(processed), resumed, srn_report, None,
                             clouds, None, pass2=pass2 or None, calibration=calibration,
                             time_offset=time_offset, hand=_hand_report(hands, out))
    write_reports(summary, sweeps, config)  # first: the COCO export and the viewer read report.json's sweeps
    # The scores against gt (where there is any), the COCO export and the view page only read the outputs: they run
    # side by side, the scores in threads of their own, and the report is written again with all of them.
    with ThreadPoolExecutor(2, thread_name_prefix="scores") as pool:
        scores = _submit_scores(pool, out, with_gt, bool(pass2))
        if config.coco is not None and any(s.kind == "object" for s in sweeps):
            summary = replace(summary, coco=_coco_entry(out, config, sweeps))
        if config.view_page:
            summary = replace(summary, view_page=_view_page(out))
        metrics, cloud_scores = _scores_result(scores)
    summary = replace(summary, metrics=metrics, cloud_scores=cloud_scores)
    write_reports(summary, sweeps, config)
    return summary


def _submit_scores(pool: ThreadPoolExecutor, out: Path, with_gt: list[Sweep], pass1_too: bool) -> tuple | None:
    """The scores against gt of ``with_gt``'s sweeps submitted to ``pool``: the labels' (with the clouds') and, where
    pass 2 relabelled, pass 1's (for the side-by-side table); None without gt."""
    if not with_gt:
        return None
    from .evaluation import evaluate  # the metrics DESIGN asks the report to carry where ground truth exists

    return (pool.submit(evaluate, out, with_gt),
            pool.submit(evaluate, out, with_gt, PASS1_FOLDER) if pass1_too else None)


def _scores_result(scores: tuple | None) -> tuple[dict | None, dict | None]:
    """(metrics, cloud scores) of ``_submit_scores``; a broken gt/ file costs the metrics, never the labels."""
    if scores is None:
        return None, None
    labels, pass1 = scores
    try:
        evaluation = labels.result()
        metrics, cloud_scores = dict(evaluation["overall"]), evaluation.get("clouds")
        if pass1 is not None:
            metrics["pass1"] = dict(pass1.result()["overall"])
    except (InputError, ValueError) as error:
        return {"error": str(error)}, None
    return metrics, cloud_scores


def _coco_entry(out: Path, config: CollectConfig, sweeps: Sequence[Sweep]) -> dict:
    """The COCO export of the labels and the report's entry for it (or the error: made from the labels, never worth
    them)."""
    try:
        export = export_coco(out, config.coco, sweeps)
    except (InputError, OSError) as error:
        return {"error": str(error)}
    return {"folder": str(export.folder.relative_to(out)), "train_images": export.train_images,
            "val_images": export.val_images, "annotations": export.annotations,
            "categories": list(export.categories), "rle_for_holes": export.rle_for_holes,
            "dropped": dict(export.dropped), "not_exported": dict(export.not_exported)}


def _view_page(out: Path) -> str:
    """Writes the 3D view page; the report's entry (its name, or why not: a picture of the results, never worth
    them)."""
    from .viewer.meshcat_scene import write_static_html

    try:
        write_static_html(out, out / VIEW_PAGE)
    except (InputError, OSError, RuntimeError) as error:
        return f"not written: {error}"
    return VIEW_PAGE


def _label_all(contexts: list[SweepContext], out: Path, config: CollectConfig, engine, journal: Journal,
               timer: StageTimer, outcomes: list[FrameOutcome], progress, needs_srn: bool, checkpoint,
               srn_checkpoint: Path | None, train_progress, pass2: dict[str, dict],
               fused: dict[str, dict], hands: dict[tuple[str, str], dict]) -> tuple[int, dict | None]:
    """Arm and background sweeps, the learned hand of each robot (``hands``, by ``_hand_key``), the SRN (trained
    here unless given), then object sweeps, each relabelled by pass 2 after its pass 1 when ``config.passes`` is 2
    (``pass2`` gets each sweep's summary, ``fused`` its cloud's ``fusion.json`` entry, fused from the views pass 2
    holds): (resumed, SRN report).

    A sweep's pass 2 runs in a thread of this process while the workers label the next sweep's pass 1 (one pass 2
    at a time, so at most two sweeps' frames are held); its outcomes are folded in when it ends. Neither pass
    depends on the other's timing: the files are those of one pass after the other."""
    resumed = 0
    first = [c for c in contexts if c.sweep.kind != "object"]
    later = [c for c in contexts if c.sweep.kind == "object"]
    names = cloud_names([c.sweep for c in later])
    for context in first:
        resumed += _label_sweep(_sweep_job(context, out, config), engine, journal, timer, outcomes, progress,
                                context.sweep.frames)
    arm_halos: dict[str, list[float]] = {}  # the sensor's halo at the hand, per camera file, from the arm sweeps
    names_of = {c.sweep.name: c.sweep for c in first if c.sweep.kind == "arm"}
    for outcome in outcomes:
        if outcome.sweep in names_of and outcome.model and "halo_px" in outcome.model:
            arm_halos.setdefault(camera_source(names_of[outcome.sweep]), []).append(outcome.model["halo_px"])
    if later and config.hand.enabled and config.method == "rslos":
        with timer("hand_model"):
            hands.update(learn_hands([c for c in first if c.sweep.kind == "arm"], out, config))
    srn_report = None
    if later:
        no_srn = None
        pending = any(_pending_frames(c, out, journal, config) for c in later)
        if needs_srn and checkpoint is None and not pending and (out / SRN_FILE).exists():
            # A resumed run whose object frames are all done: the trained SRN is reported, not retrained.
            checkpoint, _ = read_checkpoint(out / SRN_FILE)
            srn_report = _trained_report(out, checkpoint)
        elif needs_srn and checkpoint is None:
            try:
                training = train_from_sweeps([c.sweep for c in first], out / "labels", out / SRN_FILE, config.srn,
                                             train_progress, config.foreground.grasp_offset_m)
            except InputError as error:  # e.g. every arm frame was skipped: the object frames say so, the run ends
                no_srn = f"no SRN to subtract the arm: {error}"
            else:
                srn_report = _training_report(training, out)
        elif checkpoint is not None:
            srn_report = SrnRecord(str(srn_checkpoint), True, checkpoint.val_iou, checkpoint.epoch, checkpoint.kind)
        running: tuple[Future, SweepContext, int] | None = None  # the sweep whose pass 2 runs
        with ThreadPoolExecutor(1, thread_name_prefix="pass2") as pass2_thread:
            for context in later:
                if no_srn:
                    for frame in context.sweep.frames:  # not journaled: a rerun with usable arm sweeps labels them
                        outcomes.append(FrameOutcome(context.sweep.name, frame.id, "skipped", no_srn))
                        if progress:
                            progress(1)
                    continue
                arm = config.arm_mask if config.method == "rslos" else "none"
                hand_mesh = hands.get(_hand_key(context.sweep), {}).get("path")
                camera_halos = arm_halos.get(camera_source(context.sweep), ())
                halo_px = float(np.median(camera_halos)) if camera_halos and config.objects.halo_by_colour else 0.0
                srn = (srn_checkpoint or out / SRN_FILE) if arm == "srn" else None
                job = _sweep_job(context, out, config, arm, srn, hand_mesh, halo_px)
                handed: dict[str, Pass1Frame] = {}
                resumed += _label_sweep(job, engine, journal, timer, outcomes, progress, context.sweep.frames, handed)
                if config.relabels(context.sweep):
                    first_of_sweep = len(outcomes) - len(context.sweep.frames)
                    pass1_labelled = frozenset(o.id for o in outcomes[first_of_sweep:] if o.status == "labelled")
                    if running is not None:  # one pass 2 at a time: the previous sweep's ends first
                        _fold_pass2(*running, outcomes, pass2, fused)
                    future = pass2_thread.submit(
                        relabel_sweep, context.sweep, context.robot,
                        _worker_mesh(context.robot, hand_mesh, context.sweep.robot.gripper_link), out, config.relabel,
                        config.foreground, job.overlay_ids, progress, timer, pass1_labelled, handed,
                        lambda views, context=context: fuse_sweep(out, context.sweep, views, config.fusion,
                                                                  names[context.sweep.name]),
                        halo_px)
                    running = (future, context, first_of_sweep)
            if running is not None:
                _fold_pass2(*running, outcomes, pass2, fused)
    return resumed, srn_report


def _fold_pass2(future: Future, context: SweepContext, first_of_sweep: int, outcomes: list[FrameOutcome],
                pass2: dict[str, dict], fused: dict[str, dict]) -> None:
    """A sweep's pass 2 (``future`` of ``relabel_sweep``), once it ends, folded into the run's records: its frames'
    outcomes (from index ``first_of_sweep``), its summary and its cloud's entry."""
    result = future.result()
    fused[context.sweep.name] = result.fusion
    end = first_of_sweep + len(context.sweep.frames)
    outcomes[first_of_sweep:end] = [_with_pass2(o, result.frames[o.id]) for o in outcomes[first_of_sweep:end]]
    pass2[context.sweep.name] = result.summary()


def _hand_key(sweep: Sweep) -> tuple[str, str]:
    return str(sweep.robot.urdf), sweep.robot.gripper_link


def learn_hands(arm_contexts: list[SweepContext], out: Path, config: CollectConfig) -> dict[tuple[str, str], dict]:
    """Each robot's unmodelled hand learned from its arm sweeps (``hand_model``), written to
    ``OUT/hand/<urdf>__<gripper>.ply`` (gripper frame, m): by ``_hand_key``, {path, views, triangles, reach_mm} or
    {path: None, reason}. Made again from the arm frames on every run (a resumed run gets the same hand)."""
    groups: dict[tuple[str, str], list[SweepContext]] = {}
    for context in arm_contexts:
        groups.setdefault(_hand_key(context.sweep), []).append(context)
    hands = {}
    for key, group in groups.items():
        robot = group[0].robot
        path = out / HAND_FOLDER / f"{Path(key[0]).stem}__{key[1]}.ply"
        mesh = _worker_mesh(robot)
        if mesh is None:
            hands[key] = {"path": None, "reason": f"{robot.urdf_path.name} has no visual meshes to tell it from"}
            continue
        views = _hand_views(group, robot, mesh, config)
        model, reason = build_hand_model(views, config.hand)
        if model is None:
            path.unlink(missing_ok=True)
            hands[key] = {"path": None, "reason": reason, "views": len(views)}
            continue
        import trimesh

        write_bytes_atomic(path, trimesh.Trimesh(model.vertices_m, model.triangles, process=False).export(
            file_type="ply"))
        used = np.unique(model.triangles)
        hands[key] = {"path": path, "views": len(model.views), "triangles": len(model.triangles),
                      "reach_mm": round(float(model.vertices_m[used, 2].max()) * 1000, 1) if len(used) else 0.0}
    return hands


def _hand_views(group: list[SweepContext], robot: RobotModel, mesh: RobotMesh, config: CollectConfig) -> list[PassView]:
    """Up to ``hand.max_views`` frames of a robot's arm sweeps (evenly spaced) as the hand model's views: the depth
    foreground found as pass 1 finds it in an object frame (the held-object sphere and grasp seeds: an empty hand's
    "object"), its unmodelled readings near the grasp point as 2, the URDF's render as the robot depth."""
    from .transforms import inv_T

    frames = [(c, f) for c in group for f in c.sweep.frames if finite_joints(f)]
    if len(frames) > config.hand.max_views:
        frames = [frames[i] for i in np.linspace(0, len(frames) - 1, config.hand.max_views).astype(int)]
    views = []
    for context, frame in frames:
        sweep = context.sweep
        try:
            rgb, depth_m = sweep.load_rgb(frame), sweep.load_depth_m(frame)
        except InputError:
            continue  # the frame's own problem, reported where it was labelled
        T_base_link = robot.forward_kinematics(robot.joint_vector(frame.joints))
        T_base_camera = robot.camera_pose(T_base_link, sweep.camera)
        foreground = segment_foreground(depth_m, T_base_link, T_base_camera, robot, context.volumes, sweep.camera,
                                        sweep.robot.gripper_link, True,
                                        config.pass1_foreground(replace(sweep, kind="object")))
        if not foreground.mask.any():
            continue
        labels = np.where(foreground.mask, LABEL_ROBOT, LABEL_BACKGROUND).astype(np.uint8)
        urdf_depth = render_robot(mesh, T_base_link, T_base_camera, sweep.camera).depth_m
        # The sensor's halo past the URDF's outline is the robot's depth spread onto the background, not a tool.
        halo_px = frame_halo_px(depth_m, urdf_depth, model_residuals(foreground.mask, urdf_depth, depth_m,
                                                                     config.model_check),
                                None, T_base_link, T_base_camera, sweep, config)
        silhouette = np.isfinite(urdf_depth)
        outside_px = cv2.distanceTransform((~silhouette).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        halo_ring = ~silhouette & (outside_px <= halo_px + config.model_check.tolerance_px)
        T_gripper_camera = inv_T(T_base_link[sweep.robot.gripper_link]) @ T_base_camera
        views.append(PassView(depth_m, rgb, unmodelled_labels(labels, depth_m, urdf_depth,
                                                              foreground.held_region & ~halo_ring, config.hand),
                              T_gripper_camera, sweep.camera, urdf_depth, f"{sweep.name}/{frame.id}"))
    return views


def _hand_report(hands: dict[tuple[str, str], dict], out: Path) -> dict | None:
    """The report's ``hand`` section: per robot what was learned (paths relative to ``out``)."""
    if not hands:
        return None
    return {f"{Path(urdf).name} / {gripper}": {**entry, "path": str(entry["path"].relative_to(out))
                                               if entry.get("path") else None}
            for (urdf, gripper), entry in hands.items()}


def _with_pass2(outcome: FrameOutcome, frame: FramePass2) -> FrameOutcome:
    """A frame's pass-1 outcome with pass 2's verdict on top (pass 1's kept under ``pass1``)."""
    if frame.status is None:  # no model: pass 1's verdict stands
        return replace(outcome, pass2={"note": frame.reason})
    return replace(outcome, status=frame.status, reason=frame.reason, object_px=frame.object_px,
                   pass1={"status": outcome.status, "reason": outcome.reason, "object_px": outcome.object_px},
                   pass2={"depth_agreement": frame.depth_agreement, "pass1_iou": frame.pass1_iou,
                          "amodal_px": frame.amodal_px, "unexplained_px": frame.unexplained_px})


@dataclass(frozen=True)
class SweepJob:
    """What a worker needs to label frames of one sweep (picklable: sent to worker processes and Ray actors).

    sweep: the sweep without its frame list (frames travel one by one); arm: how object frames subtract
    the arm, ``none`` (arm / background sweeps, the baseline), ``srn`` (the checkpoint at ``srn_checkpoint``)
    or ``model``; overlay_ids: frames also drawn as overlays.
    """

    sweep: Sweep
    config: CollectConfig
    out: Path
    arm: str = "none"
    srn_checkpoint: Path | None = None
    device: str = "cpu"
    overlay_ids: frozenset[str] = frozenset()
    labels_folder: str = "labels"
    """Where the frames' labels go: ``labels`` (final), or ``pass1`` when pass 2 relabels the sweep afterwards
    (then a frame left without object keeps its labels too, for pass 2's model, and pass 2 draws the overlays)."""
    hand_over: bool = False
    """Return each frame's rgb, depth and labels to the caller (pass 2 follows and the sweep fits in memory)."""
    hand_mesh: Path | None = None
    """The robot's learned unmodelled hand (``OUT/hand/*.ply``, gripper frame), added to its meshes; None: none."""
    halo_px: float = 0.0
    """The camera's halo past outlines (median over its arm sweep frames, at the hand), px; 0: none known."""

    def label_path(self, frame_id: str) -> Path:
        return self.out / self.labels_folder / self.sweep.name / f"{frame_id}.png"


def robot_and_volumes(urdf: Path, foreground: ForegroundConfig) -> tuple[RobotModel, LinkVolumes]:
    """The robot model and link volumes of a URDF, built once per process and file version (collect's checks
    and every worker's sweeps share them)."""
    stat = Path(urdf).stat() if Path(urdf).is_file() else None  # a missing file: RobotModel says so
    return _robot_and_volumes(urdf, (stat.st_mtime_ns, stat.st_size) if stat else None, foreground)


@lru_cache(maxsize=4)
def _robot_and_volumes(urdf: Path, stamp, foreground: ForegroundConfig) -> tuple[RobotModel, LinkVolumes]:
    robot = RobotModel(urdf)
    return robot, link_volumes(robot, foreground)


def _worker_mesh(robot: RobotModel, hand_mesh: Path | None = None, gripper_link: str | None = None):
    """A worker's concatenated visual meshes of the robot, with the learned hand (``hand_mesh``, a PLY in the frame
    of ``gripper_link``) where there is one; once per robot model and hand file version."""
    stat = hand_mesh.stat() if hand_mesh is not None and hand_mesh.is_file() else None
    return _robot_mesh_with_hand(robot, hand_mesh if stat else None, (stat.st_mtime_ns, stat.st_size) if stat else None,
                                 gripper_link)


@lru_cache(maxsize=4)
def _robot_mesh_with_hand(robot: RobotModel, hand_mesh: Path | None, stamp, gripper_link: str | None):
    mesh = robot_mesh(robot)
    if mesh is None or hand_mesh is None:
        return mesh
    import trimesh

    hand = trimesh.load(hand_mesh, process=False)
    return with_hand(mesh, ObjectModel(np.asarray(hand.vertices, np.float32), np.asarray(hand.faces, np.uint32), ()),
                     gripper_link)


@lru_cache(maxsize=2)
def _worker_segmenter(checkpoint: Path, stamp: tuple[int, int], device: str) -> ArmSegmenter:
    """A worker's SRN, loaded once per checkpoint file version (``stamp``: mtime, size; a retrained SRN anew)."""
    return ArmSegmenter(read_checkpoint(checkpoint)[0], device)


def _worker_context(job: SweepJob) -> SweepContext:
    """The sweep's context in this worker: the robot, its volumes and (object sweeps) the arm mask."""
    robot, volumes = robot_and_volumes(job.sweep.robot.urdf, job.config.foreground)
    arm = None
    if job.arm == "srn":
        stat = job.srn_checkpoint.stat()
        arm = srn_arm_mask(_worker_segmenter(job.srn_checkpoint, (stat.st_mtime_ns, stat.st_size), job.device))
    elif job.arm == "model":
        arm = model_arm_mask(robot, job.sweep.camera, job.config.objects,
                             _worker_mesh(robot, job.hand_mesh, job.sweep.robot.gripper_link))
    mesh = _worker_mesh(robot, job.hand_mesh, job.sweep.robot.gripper_link) if job.config.model_check.enabled else None
    return SweepContext(job.sweep, robot, volumes, arm, mesh)


def label_and_write(job: SweepJob, frame: FrameRecord) -> tuple[FrameOutcome, dict[str, float], Pass1Frame | None]:
    """Labels one frame and writes its label (and overlay) file atomically: (outcome, seconds per stage, and for a
    sweep pass 2 relabels, the frame's rgb, depth and labels so pass 2 need not read them again).

    The unit of work every engine runs; it depends on nothing but its inputs (no state carried from the
    frames a worker labelled before), so every engine writes the same files.
    """
    timer = StageTimer()
    start = time.perf_counter()
    sweep = job.sweep
    try:
        outcome, labels, data, robot_render = label_frame(_worker_context(job), frame, job.config, timer,
                                                          job.halo_px)
    except Exception as error:  # one bad frame never stops a sweep: it is reported instead
        outcome, labels, data, robot_render = FrameOutcome(sweep.name, frame.id, "skipped",
                                                           f"failed: {type(error).__name__}: {error}"), None, None, None
    if labels is not None and (outcome.status == "labelled" or job.labels_folder == PASS1_FOLDER):
        with timer("write"):
            write_png(job.label_path(frame.id), labels, PNG_STRATEGY_LABELS)
            if frame.id in job.overlay_ids and job.labels_folder == "labels":
                write_png(job.out / "overlays" / sweep.name / f"{frame.id}.png", overlay_labels(data.rgb, labels))
    outcome = replace(outcome, timings_ms={"total": 1000 * (time.perf_counter() - start)})
    handed = None
    if job.hand_over and data is not None:
        handed = Pass1Frame(data.rgb, data.depth_m, labels, *(robot_render or (None, None)))
    return outcome, dict(timer.seconds), handed


def _label_sweep(job: SweepJob, engine, journal: Journal, timer: StageTimer, outcomes: list[FrameOutcome],
                 progress: Callable[[int], None] | None, frames: Sequence[FrameRecord],
                 handed: dict[str, Pass1Frame] | None = None) -> int:
    """Labels the sweep's ``frames`` not yet in the journal on ``engine``; appends every outcome in frame order;
    returns how many were resumed. Workers write the label files; only this process writes the journal.
    ``handed`` collects what the workers hand over for pass 2 (``SweepJob.hand_over``), by frame id."""
    sweep = job.sweep
    done = journal.read(sweep.name)
    finished = {f.id for f in frames if _finished(done.get(f.id), job.label_path(f.id))}
    # Frames travel with plain dicts (a FrameRecord's read-only mappings do not pickle).
    results = engine.map(label_and_write, job, (replace(f, joints=dict(f.joints), extra=dict(f.extra))
                                                for f in frames if f.id not in finished))
    for frame in frames:
        if frame.id in finished:
            record = done[frame.id]
            outcome = FrameOutcome.from_dict(record, journal.folder, "journal")
        else:
            outcome, seconds, frame_images = next(results)
            if handed is not None and frame_images is not None:
                handed[frame.id] = frame_images
            for stage, value in seconds.items():
                timer.seconds[stage] += value
            if not (outcome.reason or "").startswith("failed:"):  # an unexpected error may pass: a rerun retries it
                journal.append(outcome)  # after the label file: a journal line means the frame is finished
        outcomes.append(outcome)
        if progress:
            progress(1)
    return len(finished)


def _sweep_job(context: SweepContext, out: Path, config: CollectConfig, arm: str = "none",
               srn_checkpoint: Path | None = None, hand_mesh: Path | None = None, halo_px: float = 0.0) -> SweepJob:
    sweep = context.sweep
    ids = ([sweep.frames[i].id for i in np.linspace(0, len(sweep.frames) - 1,
                                                    min(config.overlays_per_sweep, len(sweep.frames))).astype(int)]
           if sweep.frames else [])
    relabels = config.relabels(sweep)
    return SweepJob(replace(sweep, frames=(), extra={}), config, out, arm, srn_checkpoint,
                    str(resolve_device(config.srn.device)), frozenset(ids),
                    PASS1_FOLDER if relabels else "labels", relabels and fits_in_memory(sweep), hand_mesh, halo_px)


def _pending_frames(context: SweepContext, out: Path, journal: Journal, config: CollectConfig) -> list[FrameRecord]:
    """Frames of the sweep not finished by an earlier run (no journal line, or a label file lost since)."""
    done = journal.read(context.sweep.name)
    job = _sweep_job(context, out, config)
    return [f for f in context.sweep.frames if not _finished(done.get(f.id), job.label_path(f.id))]


def _finished(record: dict | None, label_path: Path) -> bool:
    """A journaled frame is finished when it was skipped, or labelled and its label file is still there (a skipped
    frame's labels kept for pass 2 are written before its journal line, like every label)."""
    return record is not None and (record["status"] == "skipped" or label_path.exists())


def _trained_report(out: Path, checkpoint) -> SrnRecord:
    """The record of an SRN trained by an earlier run (from its resume state when present)."""
    record = SrnRecord(str(SRN_FILE), False, checkpoint.val_iou, checkpoint.epoch, epochs_run=checkpoint.epoch,
                       minutes=float("nan"))
    resume = out / SRN_FILE.with_name(SRN_FILE.name + ".resume")
    if resume.exists():
        state = json.loads(read_checkpoint(resume)[1]["progress"])
        record = replace(record, epochs_run=state["epoch"], minutes=state["seconds"] / 60,
                         history=tuple(state["history"]), stopped_early=state.get("stopped_early", False))
    return record


def _training_report(training: TrainSummary, out: Path) -> SrnRecord:
    return SrnRecord(str((out / SRN_FILE).relative_to(out)), False, training.best_val_iou, training.best_epoch,
                     epochs_run=training.epochs_run, minutes=training.seconds / 60,
                     stopped_early=training.stopped_early, train_frames=training.train_frames,
                     val_frames=training.val_frames, history=tuple(training.history))


def _file_digest(path: Path) -> dict:
    import hashlib

    return {"path": str(Path(path).resolve()), "sha256": hashlib.sha256(Path(path).read_bytes()).hexdigest()}


def calibrate_cameras(sweeps: Sequence[Sweep], out: Path) -> tuple[list[Sweep], dict]:
    """``collect --calibrate auto``: the calibration check on each camera file's arm and object sweeps; a camera that
    fails it (with a model-based correction) is replaced, in every sweep that uses it, by the corrected camera, written
    to ``out/calib/<camera>.corrected.json``. Returns the sweeps to label and, per camera file, what was decided."""
    from .calibration_check import check

    seen = [s for s in sweeps if s.kind != "background"]
    if not seen:
        return list(sweeps), {}
    decided, replaced = {}, {}
    for result in check(seen):
        source, model = result["camera"], result.get("model_based")
        entry = {"verdict": result["verdict"], "used": source, "frames": len(result["frames_used"])}
        if model:
            thresholds = result["thresholds"]
            entry.update(translation_mm=model["translation_mm"], rotation_deg=model["rotation_deg"],
                         silhouette_iou_before=model["mean"]["before"]["silhouette_iou"],
                         silhouette_iou_after=model["mean"]["after"]["silhouette_iou"])
            size = (f"correction {model['translation_mm']:.1f} mm / {model['rotation_deg']:.2f} deg (thresholds "
                    f"{thresholds['max_translation_mm']:g} mm / {thresholds['max_rotation_deg']:g} deg)")
        acceptance = (model or {}).get("acceptance", {})
        if result["verdict"] == "fail" and model and acceptance.get("apply"):
            original = next(s.camera for s in sweeps if camera_source(s) == source)
            path = out / CALIB_FOLDER / f"{Path(source).stem}.corrected.json"
            corrected = replace(original, T_link_camera=np.array(model["T_link_camera_corrected"]), source=str(path))
            write_camera(path, corrected)
            replaced[source] = corrected
            entry.update(used=str(path), acceptance=acceptance,
                         why=f"the check failed: {size}; correction {acceptance['why']}; labelled with the corrected "
                             "camera")
        elif result["verdict"] == "fail" and model:
            entry.update(acceptance=acceptance, why=f"the check failed: {size}; correction {acceptance['why']}; "
                                                    "labelled with the camera as recorded")
        elif result["verdict"] == "pass":
            entry["why"] = f"the check passed: {size}; labelled with the camera as recorded"
        else:
            entry["why"] = f"{result.get('reason') or 'the check failed'}; labelled with the camera as recorded"
        decided[source] = entry
    return [replace(s, camera=replaced.get(camera_source(s), s.camera)) for s in sweeps], decided


def apply_time_offset(sweeps: Sequence[Sweep], config: CollectConfig) -> tuple[list[Sweep], dict]:
    """``collect --time-offset``: the sweeps with every frame's joints read at its stamp + the offset (given, or
    estimated over the arm and object sweeps with ``"auto"``), and what was done (report.json ``time_offset``)."""
    stamped = [s for s in sweeps if has_stamps(s)]
    report: dict = {"mode": "auto" if config.time_offset == "auto" else "given", "sweeps_shifted": []}
    offset = 0.0 if config.time_offset == "auto" else float(config.time_offset)
    if config.time_offset == "auto":
        found = estimate_sweeps_time_offset([s for s in stamped if s.kind != "background"], config)
        if isinstance(found, str):
            report["why"] = found
        else:
            offset = found.offset_s
            report.update(frames=found.frames, iou_by_offset={f"{k:+.3f}": v for k, v in found.iou_by_offset.items()},
                          gain=found.gain)
            report["why"] = (f"mean silhouette IoU {found.iou_by_offset[round(offset, 6)]:.4f} at {offset * 1000:+.0f} "
                             f"ms against {found.iou_by_offset[0.0]:.4f} at 0 over {found.frames} frames")
    report["offset_s"] = offset
    if offset == 0:
        return list(sweeps), report
    report["sweeps_shifted"] = [s.name for s in stamped]
    return [shift_frames(s, offset) for s in sweeps], report


def estimate_sweeps_time_offset(sweeps: Sequence[Sweep], config: CollectConfig):
    """``TimeOffset`` over up to ``time_search.max_frames`` frames spread over ``sweeps`` (one robot), or why none."""
    if not sweeps:
        return "no arm or object sweep with increasing stamps"
    robot, volumes = robot_and_volumes(sweeps[0].robot.urdf, config.foreground)
    mesh = _worker_mesh(robot)
    if mesh is None:
        return f"{robot.urdf_path.name} has no visual meshes to align with"
    candidates = [(s, f) for s in sweeps for f in s.frames if all(math.isfinite(v) for v in f.joints.values())]
    picks = [candidates[i] for i in np.unique(np.linspace(0, len(candidates) - 1,
                                                          min(config.time_search.max_frames,
                                                              len(candidates))).astype(int))]
    loaded = []
    for sweep, frame in picks:
        try:
            loaded.append((sweep, frame, sweep.load_depth_m(frame)))
        except InputError:
            continue

    def measured(offset_s: float) -> list:
        """The depth foreground of each sampled frame, found with the joints at its stamp + ``offset_s``."""
        samples = []
        for sweep, frame, depth_m in loaded:
            q = joints_at(sweep.frames, np.array([frame.stamp_s + offset_s]))[0]
            T_base_link = robot.forward_kinematics(robot.joint_vector(q))
            T_base_camera = robot.camera_pose(T_base_link, sweep.camera)
            foreground = segment_foreground(depth_m, T_base_link, T_base_camera, robot, volumes, sweep.camera,
                                            sweep.robot.gripper_link, sweep.kind == "object", config.foreground).mask
            if foreground.any():
                samples.append((sweep, frame, depth_m, foreground))
        return samples

    def score_against(samples: list):
        def score(joints: list[dict[str, float]]) -> float:
            ious = []
            for (sweep, _, depth_m, foreground), q in zip(samples, joints):
                T_base_link = robot.forward_kinematics(robot.joint_vector(q))
                render = render_robot(mesh, T_base_link, robot.camera_pose(T_base_link, sweep.camera), sweep.camera)
                ious.append(model_residuals(foreground, render.depth_m, depth_m, config.model_check).silhouette_iou)
            return float(np.nanmean(ious)) if np.isfinite(ious).any() else 0.0
        return score

    # The foreground is found around the links posed by FK, so it leans towards the joints it was found with: each
    # further round finds it again at the last estimate's joints and searches again (as the calibration's outline
    # rounds do), until the estimate stays.
    found, offset = None, 0.0
    for _ in range(config.time_search.rounds):
        samples = measured(offset)
        if not samples:
            return "no sampled frame with the robot in the depth foreground"
        found = estimate_time_offset([f for _, f, _, _ in samples], [s.frames for s, _, _, _ in samples],
                                     score_against(samples), config.time_search)
        if found.offset_s == offset:
            break
        offset = found.offset_s
    return found


def write_reports(summary: CollectSummary, sweeps: Sequence[Sweep], config: CollectConfig) -> None:
    """``report.json`` (every frame's status) and ``report.md`` (a summary a person reads)."""
    by_sweep: dict[str, list[FrameOutcome]] = {}
    for outcome in summary.outcomes:
        by_sweep.setdefault(outcome.sweep, []).append(outcome)
    notes = [
        f"Foreground: 3D ({config.foreground.segmenter} segmenter), refinement mode '{config.refine.mode}' "
        "(the default: best on both the synthetic structured-light demo and the real stereo Med7 frames).",
    ]
    if any(s.kind == "object" for s in sweeps):
        if config.method == "browatzki":
            notes.append("Object sweeps: the Browatzki baseline (one Gaussian of the ring between the "
                         f"{config.browatzki.outer_box_px} and {config.browatzki.inner_box_px} px boxes around the "
                         f"grasp point; likelihood < {config.browatzki.likelihood_threshold:g} is object, "
                         "2); no robot label.")
        else:
            source = "the SRN" if config.arm_mask == "srn" else "the URDF's meshes rendered at FK"
            notes.append(f"Object sweeps: object (2) = open(Mfg AND NOT Marm, J{config.objects.open_px}) with Marm "
                         f"from {source}; the rest of the foreground is robot (1).")
    model_check = model_check_summary(by_sweep, config.model_check)
    if model_check:
        notes.append(f"Robot mask: the refined depth foreground bounded by the robot's rendered silhouette grown by "
                     f"{config.model_check.tolerance_px:g} px, unmodelled parts reaching beyond "
                     f"{config.model_check.attached_reach_px:g} px kept, the silhouette filled where depth is missing "
                     "or on the model (robot_check).")
    elif config.model_check.enabled:
        notes.append("Robot mask: the depth foreground as it is (the URDF has no visual meshes to check it against).")
    else:
        notes.append("Robot mask: the depth foreground as it is (--no-model-prior).")
    if summary.srn and not summary.srn.given and summary.srn.stopped_early:
        notes.append(f"SRN training stopped at its time limit ({config.srn.max_minutes} min) after "
                     f"{summary.srn.epochs_run} of {config.srn.epochs} epochs.")
    report = CollectReport(
        {s.name: SweepReport(s.name, str(s.root), s.kind, s.object, len(s.frames), tuple(by_sweep.get(s.name, ())))
         for s in sweeps},
        summary.stage_ms, summary.resumed, summary.srn, summary.metrics, summary.clouds, summary.coco,
        summary.view_page, summary.cloud_scores, summary.pass2, model_check or None, summary.calibration,
        summary.time_offset, tuple(notes), _jsonable(asdict(config)), hand=summary.hand)
    write_report(summary.out, report)
    lines = ["# rslos3d collect report", "", f"{summary.labelled} frames labelled, {summary.skipped} skipped"
             f" ({summary.resumed} taken from an earlier run).", "",
             "| sweep | kind | object | frames | labelled | skipped |",
             "|---|---|---|---|---|---|"]
    for name, entry in report.sweeps.items():
        lines.append(f"| {name} | {entry.kind} | {entry.object or ''} | {entry.frames} | {entry.labelled} | "
                     f"{entry.skipped} |")
    if summary.metrics and "error" in summary.metrics:
        lines += ["", "## Against ground truth (gt/)", "", f"Not scored: {summary.metrics['error']}"]
    elif summary.metrics:
        m = summary.metrics
        fmt = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
        lines += ["", "## Against ground truth (gt/)", "", "| metric | value |", "|---|---|",
                  f"| object mIoU (mean of per-object means) | {fmt(m['object_miou'])} |",
                  f"| robot mIoU (arm sweeps) | {fmt(m['robot_miou_arm_sweeps'])} |",
                  f"| arm + object foreground mIoU (object sweeps) | {fmt(m['foreground_miou_object_sweeps'])} |"]
        lines += [f"| object mIoU, every frame scored (DESIGN.md's rule) | {fmt(m['contract']['object_miou'])} |",
                  f"| object boundary IoU (Cheng et al. 2021) | {fmt(m.get('object_boundary_iou'))} |",
                  f"| object boundary F (outlines within {100 * BOUNDARY_F_TOLERANCE_RATIO:g} % of the diagonal) | "
                  f"{fmt(m.get('object_boundary_f'))} |"]
        lines += [f"| object IoU, {name} (boundary IoU) | {fmt(v)} ({fmt(m['per_object'][name].get('boundary_iou'))}) |"
                  for name, v in m["per_object_iou"].items()]
        if "pass1" in m:
            from .evaluation import passes_markdown

            lines += [""] + passes_markdown({"overall": m}, {"overall": m["pass1"]})[:-1]
    if summary.pass2:
        lines += pass2_markdown(summary, config.relabel)
    if model_check:
        lines += model_check_markdown(model_check, config.model_check)
    if summary.hand:
        lines += ["", "## The robot's unmodelled hand (learned from the arm sweeps)", "",
                  "Robot-labelled readings near the hand that the URDF's meshes do not explain (a tool, a flange "
                  "adapter), fused in the gripper frame over the arm sweeps and carved by the views that see through "
                  "them; object sweeps render it with the robot.", "",
                  "| robot / gripper link | views | triangles | reach along z mm | mesh |", "|---|---|---|---|---|"]
        for name, entry in summary.hand.items():
            if entry.get("path"):
                lines.append(f"| {name} | {entry['views']} | {entry['triangles']} | {entry['reach_mm']:.0f} | "
                             f"[{entry['path']}]({entry['path']}) |")
            else:
                lines.append(f"| {name} | {entry.get('views', 0)} | – | – | none: {entry['reason']} |")
    if summary.time_offset:
        t = summary.time_offset
        moved = ", ".join(t["sweeps_shifted"]) or "none"
        lines += ["", "## Camera-joint time offset", "",
                  f"{t['mode']}: {t['offset_s'] * 1000:+.1f} ms applied (joints read at each image's stamp + the "
                  f"offset); sweeps moved: {moved}." + (f" {t['why']}." if t.get("why") else "")]
    if summary.calibration:
        lines += ["", "## Cameras (collect --calibrate auto)", "",
                  "| camera file | check | correction mm / deg | silhouette IoU before / after | labelled with | why |",
                  "|---|---|---|---|---|---|"]
        for source, entry in summary.calibration.items():
            size = (f"{entry['translation_mm']:.1f} / {entry['rotation_deg']:.2f}" if "translation_mm" in entry
                    else "–")
            iou = (f"{entry['silhouette_iou_before']:.3f} / {entry['silhouette_iou_after']:.3f}"
                   if "silhouette_iou_before" in entry else "–")
            lines.append(f"| {source} | {entry['verdict']} | {size} | {iou} | {entry['used']} | {entry['why']} |")
    if summary.srn:
        srn = summary.srn
        lines += ["", "## SRN", ""]
        if srn.given:
            lines.append(f"Given checkpoint {srn.checkpoint} ({srn.kind}, validation IoU {srn.val_iou:.3f}).")
        else:
            frames = f" on {srn.train_frames} arm frames" if srn.train_frames is not None else ""
            held_out = f", {srn.val_frames} held-out frames" if srn.val_frames is not None else ""
            lines.append(f"Trained {srn.epochs_run} epochs in {srn.minutes:.1f} min{frames}; best validation IoU "
                         f"{srn.val_iou:.3f} (epoch {srn.epoch}{held_out}, against collect's labels) -> "
                         f"{srn.checkpoint}.")
    if summary.clouds:
        lines += ["", "## Fused object clouds (clouds/, gripper frame)", "",
                  "| object | sweep | views fused | points | cloud | mesh |", "|---|---|---|---|---|---|"]
        for name, entry in summary.clouds["objects"].items():
            if entry["cloud"] is None:
                lines.append(f"| {name} | {entry['sweep']} | no cloud: {entry['reason']} | | | |")
            else:
                lines.append(f"| {name} | {entry['sweep']} | {entry['views_used']} of {entry['frames']} | "
                             f"{entry['points']} | {entry['cloud']} | {entry['mesh'] or '–'} |")
        if summary.cloud_scores:
            from .evaluation import clouds_markdown

            lines += [""] + clouds_markdown(summary.cloud_scores)[:-1]
    if summary.coco:
        c = summary.coco
        lines += ["", "## COCO export (coco/)", ""]
        if "error" in c:
            lines.append(f"Not exported: {c['error']}")
        else:
            dropped = ", ".join(f"{n} {why}" for why, n in c["dropped"].items()) or "none"
            lines.append(f"{c['annotations']} instances of {len(c['categories'])} categories in {c['train_images']} "
                         f"train + {c['val_images']} val images ({c['rle_for_holes']} with holes written as RLE); "
                         f"dropped: {dropped}; {sum(c['not_exported'].values())} frames not exported "
                         "(coco/export.json says why).")
    if summary.view_page:
        lines += ["", "## 3D view", "",
                  f"[{summary.view_page}]({summary.view_page}): the fused clouds, one frame's robot, "
                  "camera and labelled points in Meshcat (open it in a browser; `python -m rslos3d.view OUT` "
                  "serves it live)."
                  if summary.view_page == VIEW_PAGE else f"view.html {summary.view_page}"]
    skipped = [o for o in summary.outcomes if o.status == "skipped"]
    if skipped:
        lines += ["", "## Skipped frames", "", "| sweep | frame | reason |", "|---|---|---|"]
        lines += [f"| {o.sweep} | {o.id} | {o.reason} |" for o in skipped]
    if summary.stage_ms:
        lines += ["", "## Time per frame (ms)", "", "| " + " | ".join(summary.stage_ms) + " |",
                  "|" + "---|" * len(summary.stage_ms),
                  "| " + " | ".join(f"{v:.1f}" for v in summary.stage_ms.values()) + " |"]
    lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    write_text_atomic(summary.out / "report.md", "\n".join(lines) + "\n")


def model_check_summary(by_sweep: dict[str, list[FrameOutcome]], config: ModelCheckConfig) -> dict:
    """Per sweep whose frames the robot model checked: the median residuals and the frames far from them (drift
    monitor: a bumped camera, a wrong joint reading)."""
    summary = {}
    for name, outcomes in by_sweep.items():
        residuals = {o.id: ModelResiduals.from_dict(o.model) for o in outcomes if o.model is not None}
        if not residuals:
            continue
        ious = [r.silhouette_iou for r in residuals.values() if np.isfinite(r.silhouette_iou)]
        depths = [r.depth_residual_m for r in residuals.values() if np.isfinite(r.depth_residual_m)]
        summary[name] = {"frames": len(residuals),
                         "median_silhouette_iou": float(np.median(ious)) if ious else None,
                         "median_depth_residual_m": float(np.median(depths)) if depths else None,
                         "flagged": drift_flags(residuals, config)}
    return summary


def model_check_markdown(model_check: dict, config: ModelCheckConfig) -> list[str]:
    """report.md's section on the robot model against the measurement: medians per sweep and the frames flagged."""
    lines = ["", "## Robot model against measurement (drift monitor)", "",
             "Per frame: IoU of the robot's rendered silhouette (at FK, with the camera it was labelled with) with the "
             "measured depth foreground near it, and the median of measured minus rendered depth on it. Frames whose "
             f"IoU is {config.drift_iou_drop:g} below their sweep's median, or whose depth residual is "
             f"{config.drift_depth_m * 1000:g} mm from it, are flagged: a bumped camera, a wrong joint reading, a "
             "time offset.", "",
             "| sweep | frames checked | median silhouette IoU | median depth residual mm | flagged |",
             "|---|---|---|---|---|"]
    flagged = []
    for name, entry in model_check.items():
        iou = "–" if entry["median_silhouette_iou"] is None else f"{entry['median_silhouette_iou']:.3f}"
        depth = "–" if entry["median_depth_residual_m"] is None else f"{entry['median_depth_residual_m'] * 1000:+.1f}"
        lines.append(f"| {name} | {entry['frames']} | {iou} | {depth} | {len(entry['flagged'])} |")
        flagged += [(name, frame_id, why) for frame_id, why in entry["flagged"].items()]
    if flagged:
        lines += ["", "| sweep | frame | why flagged |", "|---|---|---|"]
        lines += [f"| {name} | {frame_id} | {why} |" for name, frame_id, why in flagged]
    return lines


def expected_quality(pass_agreement: float | None, config: RelabelConfig) -> str:
    """What a sweep's own signal says of its labels, without gt: ``good``, ``check`` or ``poor`` from the median
    object IoU between pass 1 and pass 2 over its frames (``RelabelConfig.expect_*_pass_agreement``)."""
    if pass_agreement is None or pass_agreement < config.expect_poor_pass_agreement:
        return "poor"
    return "good" if pass_agreement >= config.expect_good_pass_agreement else "check"


def pass2_markdown(summary: CollectSummary, config: RelabelConfig) -> list[str]:
    """report.md's pass-2 section: each sweep's model, frames labelled by pass 1 and 2, what its signals predict, the
    frames flagged."""
    fmt = lambda v: "–" if v is None else f"{v:.2f}"  # noqa: E731
    lines = ["", "## Pass 2 (every object frame relabelled from the sweep's object model)", "",
             "| sweep | model views | triangles | carved | labelled pass 1 -> 2 | median object IoU with pass 1 | "
             "expected | median depth agreement | median unexplained px |", "|---|---|---|---|---|---|---|---|---|"]
    flagged = []
    for name, entry in summary.pass2.items():
        outcomes = [o for o in summary.outcomes if o.sweep == name]
        before = sum(o.pass1 is not None and o.pass1["status"] == "labelled" for o in outcomes)
        ious = [o.pass2["pass1_iou"] for o in outcomes if o.pass2 and o.pass2.get("pass1_iou") is not None]
        agreements = [o.pass2["depth_agreement"] for o in outcomes
                      if o.pass2 and o.pass2.get("depth_agreement") is not None]
        median_agreement = float(np.median(agreements)) if agreements else None
        if median_agreement is not None:
            flagged += [o for o in outcomes if o.pass2 and o.pass2.get("depth_agreement") is not None
                        and o.pass2["depth_agreement"] < config.flag_depth_agreement * median_agreement]
        if entry["reason"]:
            lines.append(f"| {name} | no model: {entry['reason']} | | | pass 1's labels kept | | | | |")
            continue
        unexplained = [o.pass2["unexplained_px"] for o in outcomes if o.pass2 and "unexplained_px" in o.pass2]
        pass_agreement = float(np.median(ious)) if ious else None
        lines.append(f"| {name} | {entry['model_views']} | {entry['model_triangles']} | {entry['carved_triangles']} | "
                     f"{before} -> {entry['labelled']} of {entry['frames']} | {fmt(pass_agreement)} | "
                     f"{expected_quality(pass_agreement, config)} | {fmt(median_agreement)} | "
                     f"{int(np.median(unexplained)) if unexplained else '–'} |")
    lines += ["", f"Expected: what the sweep's own signals say without ground truth. Where pass 1 (each frame on its "
              f"own) and pass 2 (the sweep's model) agree on the object (median IoU >= "
              f"{config.expect_good_pass_agreement:.2f}) the labels are likely good; below "
              f"{config.expect_poor_pass_agreement:.2f} look at the overlays first. On the real-frame development sets "
              "(`scripts/bench_real.py --sets dev`, objects composited into recorded arm sweeps) sweeps expected good "
              "scored object IoU 0.92 on average, 'check' 0.86, 'poor' 0.56. Depth agreement: the share of a "
              f"frame's visible model pixels whose reading lies on the model (within "
              f"{config.surface_margin_m * 1000:.0f} mm); a real stereo camera's good sweeps show 0.6-0.96, so it says "
              "little on its own. Unexplained: pass 1's foreground where a held object can be that neither the object "
              "model nor the robot's meshes explain (an unmodelled tool or cable, the SRN's mistakes; labelled robot "
              f"where pass 1 said so). Frames below {config.flag_depth_agreement:.2f} of their sweep's median depth "
              "agreement (a bumped camera, a wrong joint reading, a model gone wrong):"]
    lines += [f"- {o.sweep}/{o.id}: {o.pass2['depth_agreement']:.2f}" for o in flagged] or ["- none"]
    return lines


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value
