"""Writes a synthetic dataset folder (``rslos3d.sweep/1`` layout with ``gt/``) and its contact sheet.

A dataset has ``arm`` sweeps (the joint grid, nothing held), one ``background`` sweep (the arm
out of view) and one ``object`` sweep per object (the same grid, the object between the fingers).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType

import numpy as np
import trimesh

from ..camera import Camera, read_camera, write_camera
from ..errors import InputError
from ..geometry import in_image, meters_to_depth_raw, project
from ..imageio import (
    PNG_STRATEGY_LABELS,
    write_bytes_atomic,
    write_json_atomic,
    write_png,
)
from ..resources import DEMO_CAMERA, DEMO_OBJECTS, DEMO_ROBOT_URDF
from ..robot import RobotModel
from ..sweep import FrameRecord, RobotRef, Sweep, write_sweep_json
from ..timing import StageTimer
from ..transforms import apply_T, inv_T
from .contact_sheet import write_contact_sheet
from .noise import DepthNoiseConfig, SensorConfig, apply_sensor_noise
from .objects import load_object, object_name
from .poses import (
    aim_camera,
    grasp_for,
    grasp_point_base,
    grid_configs,
    set_fingers,
    stand_camera,
)
from .profile import SynthProfile, profile_for
from .render import LightingConfig, Placed, render
from .room import RoomConfig, build_room
from .scenes import SceneConfig, make_scenes, relative
from .surfaces import Surface, robot_surfaces


@dataclass(frozen=True)
class SynthConfig:
    """What to render. Paths None mean the embedded demo's."""

    robot_urdf: Path | None = None
    """URDF of the robot; default the demo HSR-like robot."""
    profile_path: Path | None = None
    """Synth profile JSON overriding the derived one (see ``synth.profile``)."""
    camera_path: Path | None = None
    """Camera file: the head camera for 'mount' profiles, the intrinsics template for 'stand' ones."""
    objects: tuple[str, ...] = DEMO_OBJECTS
    """Built-in object names or mesh files; one object sweep each."""
    frames_per_sweep: int = 24
    arm_sweeps: int = 2
    background_frames: int | None = None
    """Frames of the background sweep; default ``frames_per_sweep``."""
    positions_per_joint: int = 3
    """Grid positions per sweep joint (raised when the frame count needs more)."""
    size: tuple[int, int] = (640, 480)
    """Image (width, height) in pixels; intrinsics are scaled from the camera file."""
    seed: int = 0
    finger_gap_empty_m: tuple[float, float] = (0.0, 0.08)
    """Finger gap range in arm sweeps (nothing held), m, drawn per frame: a robot sweeping its arm
    also works its gripper, so the SRN sees the fingers as closed on an object as wide open."""
    held_clearance_m: float = 0.0
    """Object sweeps hold the object this far beyond the grasp point, touching no finger (0: between the fingers)."""
    background_tries: int = 40
    """Candidate views tried per background frame before taking the one showing least arm."""
    noise: SensorConfig = field(default_factory=DepthNoiseConfig)
    """The depth sensor model: structured light (default, ``DepthNoiseConfig``), stereo (``StereoNoiseConfig``) or a
    stereo sensor profile with its holes (``StereoHolesConfig``: ``noise.SENSORS``)."""
    lighting: LightingConfig = field(default_factory=LightingConfig)
    room: RoomConfig = field(default_factory=RoomConfig)
    package_paths: tuple[Path, ...] = ()
    scenes: int = 0
    """In-context scenes (objects resting on the table among clutter) written to ``scenes/``; 0 = none."""
    plan_path: Path | None = None
    """A plan (``python -m rslos3d.plan``'s PLAN.json): object sweeps record its views (joints as planned, fingers
    closed on the object, the camera the plan's: ``camera_path`` is its camera file, used as it is mounted)."""
    scene: SceneConfig = field(default_factory=SceneConfig)


@dataclass(frozen=True)
class SynthSummary:
    """What ``make_dataset`` wrote and how long it took."""

    root: Path
    sweeps: tuple[str, ...]
    frames: int
    render_s: float
    """Seconds spent making frames (poses, rendering, noise, writing), set-up and contact sheet excluded."""
    contact_sheet: Path | None
    setup_s: float
    """Seconds loading the robot, objects and room and planning poses."""
    stage_ms: dict[str, float]
    """Milliseconds per frame of each frame stage."""
    scenes: int = 0
    """In-context scenes written to ``scenes/`` (their COCO in ``scenes/coco.json``)."""


class SceneRenderer:
    """Renders frames of one robot in one room: robot and object posed by FK, noise applied."""

    def __init__(self, robot: RobotModel, camera: Camera, config: SynthConfig, rng: np.random.Generator,
                 gripper_link: str, timer: StageTimer | None = None):
        self.robot, self.camera, self.config, self.rng = robot, camera, config, rng
        self.gripper_link = gripper_link
        self.timer = timer or StageTimer()
        self.room = build_room(rng, config.room)
        self.links = robot_surfaces(robot)
        camera_chain = set(robot.chain_to(camera.mount_link))
        #: Up to 500 vertices per surface that moves with the arm (not the camera's own chain: base, torso, head).
        self._arm_samples = [(link, surface.vertices[:: max(1, len(surface.vertices) // 500)])
                             for link, surface in self.links if link not in camera_chain]

    def placed(self, q: np.ndarray, held: tuple[Surface, np.ndarray] | None = None) -> tuple[list[Placed], np.ndarray]:
        """The posed scene for joints ``q`` (n,) and ``T_base_camera``; ``held`` = (object, T_gripper_object)."""
        T_base_link = self.robot.forward_kinematics(q)
        placed = [Placed(s, np.eye(4)) for s in self.room]
        placed += [Placed(surface, T_base_link[link]) for link, surface in self.links]
        if held is not None:
            surface, T_gripper_object = held
            placed.append(Placed(surface, T_base_link[self.gripper_link] @ T_gripper_object))
        return placed, self.robot.camera_pose(T_base_link, self.camera)

    def frame(self, q: np.ndarray, held=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb (H, W, 3) uint8, depth raw (H, W) uint16, gt (H, W) uint8) for joints ``q``."""
        with self.timer("kinematics"):
            placed, T_base_camera = self.placed(q, held)
        with self.timer("render"):
            view = render(placed, self.camera, T_base_camera, self.rng, self.config.lighting,
                          self.config.noise.baseline_m)
        with self.timer("depth_noise"):
            depth_m = apply_sensor_noise(view.depth_m, view.incidence_rad, view.projector_visible, view.albedo_luma,
                                         view.rgb, self.camera.fx, self.rng, self.config.noise, view.shiny)
            depth_raw = meters_to_depth_raw(depth_m, self.camera.depth_unit_m)
        return view.rgb, depth_raw, view.label

    def arm_points_in_view(self, q: np.ndarray) -> int:
        """How many sampled arm surface points (links outside the camera's own chain) project into the image.

        Occlusion is ignored (conservative: an arm behind a wall counts as seen), which makes this
        a projection of a few thousand vertices instead of a ray cast.
        """
        T_base_link = self.robot.forward_kinematics(q)
        T_camera_base = inv_T(self.robot.camera_pose(T_base_link, self.camera))
        count = 0
        for link, points_link in self._arm_samples:
            points_camera = apply_T(T_camera_base @ T_base_link[link], points_link)
            uv, z = project(points_camera, self.camera)
            count += int(np.sum(in_image(uv, self.camera) & (z > 0)))
        return count


@dataclass(frozen=True, eq=False)
class SweepPlan:
    """One sweep to render: its folder name, kind, held object, and the presentation pose it uses."""

    name: str
    kind: str
    object_name: str | None = None
    surface: Surface | None = None
    variant: int = 0


def sweep_plans(config: SynthConfig, objects: list[Surface]) -> list[SweepPlan]:
    """Arm sweeps, one background sweep, then one object sweep per object (each a different presentation pose)."""
    plans = [SweepPlan(f"arm_{i:02d}", "arm", variant=i) for i in range(config.arm_sweeps)]
    plans.append(SweepPlan("background_00", "background"))
    for i, (name, surface) in enumerate(zip(config.objects, objects)):
        plans.append(SweepPlan(f"object_{object_name(name)}", "object", object_name(name), surface,
                               config.arm_sweeps + i))
    return plans


def make_dataset(out: str | Path, config: SynthConfig = SynthConfig(),
                 progress: Callable[[int], None] | None = None) -> SynthSummary:
    """Renders a dataset into ``out`` (created; existing sweeps of the same names are replaced).

    ``progress`` is called with 1 after each frame (for a progress bar).
    """
    start = time.perf_counter()
    out = Path(out)
    rng = np.random.default_rng(config.seed)
    urdf = Path(config.robot_urdf) if config.robot_urdf is not None else DEMO_ROBOT_URDF
    robot = RobotModel(urdf, config.package_paths)
    profile = profile_for(robot, config.profile_path)
    planned = None
    if config.plan_path is not None:
        from ..planning.plan_file import read_plan

        planned = (config.plan_path, read_plan(config.plan_path))
        if planned[1]["robot"]["gripper_link"] != profile.gripper_link:
            raise InputError(config.plan_path, "robot.gripper_link", f"the synth profile's gripper link "
                             f"{profile.gripper_link}", planned[1]["robot"]["gripper_link"])
        profile = replace(profile, camera="mount")  # the plan's camera file, mounted as it says
    objects = [load_object(name) for name in config.objects]
    urdf_in_dataset = _place_robot(out, urdf)
    camera, camera_file = _place_camera(out, config, robot, profile)

    timer = StageTimer()
    renderer = SceneRenderer(robot, camera, config, rng, profile.gripper_link, timer)
    setup_s = time.perf_counter() - start
    frame_start = time.perf_counter()
    total = 0
    plans = sweep_plans(config, objects)
    for plan in plans:
        root = out / "sweeps" / plan.name
        if root.exists():
            shutil.rmtree(root)
        with timer("poses"):
            configs, held, extra = _plan_joints(renderer, profile, plan, out, rng, planned)
        frames = []
        for index, q in enumerate(configs):
            frame_id = f"{index:06d}"
            rgb, depth_raw, gt = renderer.frame(q, held)
            with timer("write_png"):
                write_png(root / "rgb" / f"{frame_id}.png", rgb)
                write_png(root / "depth" / f"{frame_id}.png", depth_raw)
                write_png(root / "gt" / f"{frame_id}.png", gt, PNG_STRATEGY_LABELS)
            joints = {name: float(value) for name, value in zip(robot.joint_names, q)}
            frames.append(FrameRecord(frame_id, index / 10.0, MappingProxyType(joints)))
            total += 1
            if progress is not None:
                progress(1)
        # sweep.json last: a sweep folder is complete once it has one.
        write_sweep_json(Sweep(root.resolve(), plan.kind, plan.object_name,
                               RobotRef(urdf_in_dataset, profile.gripper_link),
                               camera, tuple(frames), f"../../calib/{camera_file.name}", MappingProxyType(extra)))
    elapsed = time.perf_counter() - frame_start
    synth_json = {
        "format": "rslos3d.synth/1", "seed": config.seed, "robot": str(urdf), "objects": list(config.objects),
        "frames_per_sweep": config.frames_per_sweep, "size": list(config.size),
        "sweeps": [plan.name for plan in plans],
    }
    if config.scenes > 0:  # after the sweeps and from its own seed: the sweeps are the same with or without
        scenes_dir = out / "scenes"
        make_scenes(scenes_dir, renderer, profile, objects, [object_name(n) for n in config.objects],
                    relative(camera_file, scenes_dir), {"urdf": relative(urdf_in_dataset, scenes_dir),
                                                        "gripper_link": profile.gripper_link},
                    config.scenes, config.seed, config.scene, progress=progress)
        synth_json["scenes"] = config.scenes
    write_json_atomic(out / "synth.json", synth_json)
    sheet = write_contact_sheet(out, out / "contact_sheet.png")
    return SynthSummary(out, tuple(plan.name for plan in plans), total, elapsed, sheet, setup_s,
                        timer.per_frame_ms(total), config.scenes)


def _place_robot(out: Path, urdf: Path) -> Path:
    """The URDF path sweeps will name: the demo's primitives URDF is copied in, others (with meshes) referenced."""
    if urdf.resolve() != DEMO_ROBOT_URDF.resolve():
        return urdf.resolve()
    robot_dir = out / "robots" / DEMO_ROBOT_URDF.parent.name
    robot_dir.mkdir(parents=True, exist_ok=True)
    for name in ("robot.urdf", "synth_profile.json"):
        shutil.copyfile(DEMO_ROBOT_URDF.parent / name, robot_dir / name)
    return (robot_dir / "robot.urdf").resolve()


def _place_camera(out: Path, config: SynthConfig, robot: RobotModel, profile: SynthProfile) -> tuple[Camera, Path]:
    """The dataset's camera (the head camera file, or a stand camera aimed at the workspace), written to calib/."""
    source = Path(config.camera_path or DEMO_CAMERA)
    template = read_camera(source).resized(*config.size)
    if profile.camera == "stand":
        target = grasp_point_base(robot, profile, grid_configs(robot, profile, 27, 3, profile.homes[0])).mean(axis=0)
        camera, name = stand_camera(template, robot, profile, target), "stand_camera"
    else:
        camera, name = template, source.stem
    robot.camera_pose(robot.forward_kinematics(np.zeros(len(robot.joint_names))), camera)  # the mount link exists
    path = out / "calib" / f"{name}.json"
    write_camera(path, camera)
    return read_camera(path), path


def _plan_joints(renderer: SceneRenderer, profile: SynthProfile, plan: SweepPlan, out: Path,
                 rng: np.random.Generator, planned: tuple[Path, dict] | None = None
                 ) -> tuple[list[np.ndarray], tuple | None, dict]:
    """Joint vectors of a sweep's frames, the held object (surface, T_gripper_object) and sweep.json extras;
    ``planned``: (PLAN.json, its document) whose views object sweeps record (fingers closed on the object, no head
    aiming: the plan's joints as they are)."""
    robot, config = renderer.robot, renderer.config
    head_joints = robot.moving_joints_above(renderer.camera.mount_link)
    if plan.kind == "background":
        count = config.background_frames or config.frames_per_sweep
        return [_background_config(renderer, robot, profile, head_joints, rng, config) for _ in range(count)], None, {}
    home = profile.homes[plan.variant % len(profile.homes)]
    if plan.kind == "object" and planned is not None:
        path, document = planned
        configs = [robot.joint_vector(view["joints"], path, f"views[{i}].joints")
                   for i, view in enumerate(document["views"])]
        grasp = grasp_for(profile, plan.surface, config.held_clearance_m)
        _write_mesh(out / "objects" / f"{plan.object_name}.ply", plan.surface)
        extra = {"synth": {"object_mesh": f"../../objects/{plan.object_name}.ply",
                           "T_gripper_object": grasp.T_gripper_object.tolist()},
                 "plan": {"file": str(Path(path).resolve()), "views": len(configs)}}
        return ([set_fingers(robot, profile, q, grasp.gap_m) for q in configs], (plan.surface, grasp.T_gripper_object),
                extra)
    configs = list(grid_configs(robot, profile, config.frames_per_sweep, config.positions_per_joint, home))
    held, extra = None, {}
    gaps = rng.uniform(*config.finger_gap_empty_m, len(configs))
    if plan.kind == "object":
        grasp = grasp_for(profile, plan.surface, config.held_clearance_m)
        held, gaps = (plan.surface, grasp.T_gripper_object), np.full(len(configs), grasp.gap_m)
        _write_mesh(out / "objects" / f"{plan.object_name}.ply", plan.surface)
        # Optional fields (contract extension): the true object mesh and its pose in the gripper, for evaluation.
        extra = {"synth": {"object_mesh": f"../../objects/{plan.object_name}.ply",
                           "T_gripper_object": grasp.T_gripper_object.tolist()}}
    configs = [set_fingers(robot, profile, q, gap) for q, gap in zip(configs, gaps)]
    return [_aimed(renderer, robot, profile, head_joints, q, held) for q in configs], held, extra


def _aimed(renderer: SceneRenderer, robot: RobotModel, profile: SynthProfile, head_joints: list[str],
           q: np.ndarray, held) -> np.ndarray:
    """``q`` with the head aimed at the held object's centre, or at the grasp point."""
    T_base_gripper = robot.forward_kinematics(q)[profile.gripper_link]
    if held is not None:
        surface, T_gripper_object = held
        center = (surface.vertices.min(0) + surface.vertices.max(0)) / 2
        target = (T_base_gripper @ T_gripper_object @ np.append(center, 1.0))[:3]
    else:
        target = (T_base_gripper @ np.append(profile.grasp_point_gripper_m, 1.0))[:3]
    return aim_camera(robot, renderer.camera, q, target, head_joints)


def _background_config(renderer: SceneRenderer, robot: RobotModel, profile: SynthProfile, head_joints: list[str],
                       rng: np.random.Generator, config: SynthConfig) -> np.ndarray:
    """Joints for a view with the arm out of sight: stowed arm, head turned (or arm moved) at random.

    Up to ``background_tries`` random candidates; the first with no arm point in view, else the one with fewest.
    """
    best, best_pixels = None, None
    stow = robot.joint_vector(profile.stow)
    for _ in range(config.background_tries):
        q = stow.copy()
        movable = head_joints if head_joints else [j for j in robot.moving_joints_above(profile.gripper_link)]
        for name in movable:
            i = robot.joint_names.index(name)
            lower, upper = robot.joint_lower[i], robot.joint_upper[i]
            lower, upper = ((max(lower, -2.5), min(upper, 2.5)) if name not in head_joints
                            else (max(lower, -2.5), min(upper, 1.5)))
            if name in head_joints and robot.joint_types.get(name) == "revolute" and "tilt" in name:
                lower, upper = max(lower, -0.4), min(upper, 0.7)
            q[i] = rng.uniform(lower, upper)
        pixels = renderer.arm_points_in_view(q)
        if best_pixels is None or pixels < best_pixels:
            best, best_pixels = q, pixels
        if pixels == 0:
            break
    return best


def _write_mesh(path: Path, surface: Surface) -> None:
    mesh = trimesh.Trimesh(surface.vertices, surface.faces, process=False)
    write_bytes_atomic(path, mesh.export(file_type="ply"))
