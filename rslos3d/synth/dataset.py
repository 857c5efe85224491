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

import cv2
import numpy as np
import trimesh

from ..camera import Camera, read_camera, write_camera
from ..geometry import meters_to_depth_raw
from ..imageio import write_json_atomic, write_png
from ..resources import DEMO_CAMERA, DEMO_OBJECTS, DEMO_ROBOT_URDF
from ..robot import RobotModel
from ..sweep import FrameRecord, RobotRef, Sweep, write_sweep_json
from ..transforms import inv_T
from .noise import DepthNoiseConfig, apply_depth_noise
from .objects import load_object, object_name
from .poses import aim_camera, grasp_for, grasp_point_base, grid_configs, set_fingers, stand_camera
from .profile import SynthProfile, profile_for
from .render import LightingConfig, Placed, render, render_surface_index
from .room import RoomConfig, build_room
from .surfaces import LABEL_ROBOT, Surface, robot_surfaces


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
    finger_gap_empty_m: float = 0.04
    """Finger gap in arm sweeps (nothing held), m."""
    background_tries: int = 40
    """Candidate views tried per background frame before taking the one showing least arm."""
    noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    lighting: LightingConfig = field(default_factory=LightingConfig)
    room: RoomConfig = field(default_factory=RoomConfig)
    package_paths: tuple[Path, ...] = ()


@dataclass(frozen=True)
class SynthSummary:
    """What ``make_dataset`` wrote and how long it took."""

    root: Path
    sweeps: tuple[str, ...]
    frames: int
    render_s: float
    contact_sheet: Path | None


class SceneRenderer:
    """Renders frames of one robot in one room: robot and object posed by FK, noise applied."""

    def __init__(self, robot: RobotModel, camera: Camera, config: SynthConfig, rng: np.random.Generator):
        self.robot, self.camera, self.config, self.rng = robot, camera, config, rng
        self.room = build_room(rng, config.room)
        self.links = robot_surfaces(robot)
        camera_chain = set(robot.chain_to(camera.mount_link))
        #: Robot surfaces that move with the arm (not the camera's own chain: torso, head, base).
        self.arm_surface = np.array([link not in camera_chain for link, _ in self.links])

    def placed(self, q: np.ndarray, held: tuple[Surface, np.ndarray] | None = None) -> tuple[list[Placed], np.ndarray]:
        """The posed scene for joints ``q`` (n,) and ``T_base_camera``; ``held`` = (object, T_gripper_object)."""
        T_base_link = self.robot.forward_kinematics(q)
        placed = [Placed(s, np.eye(4)) for s in self.room]
        placed += [Placed(surface, T_base_link[link]) for link, surface in self.links]
        if held is not None:
            surface, T_gripper_object = held
            placed.append(Placed(surface, T_base_link[self.profile_gripper] @ T_gripper_object))
        return placed, self.robot.camera_pose(T_base_link, self.camera)

    profile_gripper: str = ""

    def frame(self, q: np.ndarray, held=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb (H, W, 3) uint8, depth raw (H, W) uint16, gt (H, W) uint8) for joints ``q``."""
        placed, T_base_camera = self.placed(q, held)
        view = render(placed, self.camera, T_base_camera, self.rng, self.config.lighting, self.config.noise.baseline_m)
        depth_m = apply_depth_noise(view.depth_m, view.incidence_rad, view.projector_visible, view.albedo_luma,
                                    self.camera.fx, self.rng, self.config.noise)
        return view.rgb, meters_to_depth_raw(depth_m, self.camera.depth_unit_m), view.label

    def arm_pixels(self, q: np.ndarray) -> int:
        """How many pixels show the arm (robot links outside the camera's own chain) at joints ``q``."""
        placed, T_base_camera = self.placed(q)
        index = render_surface_index(placed, self.camera, T_base_camera).ravel() - len(self.room)
        in_arm = (index >= 0) & (index < len(self.links))
        return int(self.arm_surface[index[in_arm]].sum())


def make_dataset(out: str | Path, config: SynthConfig = SynthConfig(),
                 progress: Callable[[int], None] | None = None) -> SynthSummary:
    """Renders a dataset into ``out`` (created; existing sweeps of the same names are replaced).

    ``progress`` is called with 1 after each frame (for a progress bar).
    """
    out = Path(out)
    rng = np.random.default_rng(config.seed)
    urdf = Path(config.robot_urdf) if config.robot_urdf is not None else DEMO_ROBOT_URDF
    robot = RobotModel(urdf, config.package_paths)
    profile = profile_for(robot, config.profile_path)
    objects = [load_object(name) for name in config.objects]

    # The robot: the demo's primitives URDF is copied in; other URDFs (with meshes) are referenced.
    if urdf.resolve() == DEMO_ROBOT_URDF.resolve():
        robot_dir = out / "robots" / DEMO_ROBOT_URDF.parent.name
        robot_dir.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(DEMO_ROBOT_URDF, robot_dir / "robot.urdf")
        shutil.copyfile(DEMO_ROBOT_URDF.parent / "synth_profile.json", robot_dir / "synth_profile.json")
        urdf_in_dataset = (robot_dir / "robot.urdf").resolve()
    else:
        urdf_in_dataset = urdf.resolve()

    template = read_camera(config.camera_path or DEMO_CAMERA).resized(*config.size)
    homes = profile.homes
    if profile.camera == "stand":
        target = grasp_point_base(robot, profile, grid_configs(robot, profile, 27, 3, homes[0])).mean(axis=0)
        camera = stand_camera(template, robot, profile, target)
        camera_name = "stand_camera"
    else:
        camera = Camera(template.width, template.height, template.K, template.distortion, template.depth_unit_m,
                        template.mount_link, template.T_link_camera)
        camera_name = Path(config.camera_path or DEMO_CAMERA).stem
    robot.camera_pose(robot.forward_kinematics(np.zeros(len(robot.joint_names))), camera)  # mount link exists
    camera_file = out / "calib" / f"{camera_name}.json"
    write_camera(camera_file, camera)

    renderer = SceneRenderer(robot, camera, config, rng)
    renderer.profile_gripper = profile.gripper_link
    head_joints = [j for j in robot.moving_joints_above(camera.mount_link)]
    n = config.frames_per_sweep

    plans: list[tuple[str, str, str | None, int, Surface | None]] = []
    for i in range(config.arm_sweeps):
        plans.append((f"arm_{i:02d}", "arm", None, i, None))
    plans.append(("background_00", "background", None, 0, None))
    for i, (name, surface) in enumerate(zip(config.objects, objects)):
        plans.append((f"object_{object_name(name)}", "object", object_name(name), i + config.arm_sweeps, surface))

    start = time.perf_counter()
    total = 0
    written = []
    for sweep_name, kind, obj, variant, surface in plans:
        root = out / "sweeps" / sweep_name
        if root.exists():
            shutil.rmtree(root)
        home = homes[variant % len(homes)]
        held, extra = None, {}
        if kind == "background":
            configs = [_background_config(renderer, robot, profile, head_joints, rng, config)
                       for _ in range(config.background_frames or n)]
        else:
            configs = list(grid_configs(robot, profile, n, config.positions_per_joint, home))
            if kind == "object":
                grasp = grasp_for(profile, surface)
                held = (surface, grasp.T_gripper_object)
                mesh_path = out / "objects" / f"{obj}.ply"
                _write_mesh(mesh_path, surface)
                extra = {"synth": {"object_mesh": f"../../objects/{obj}.ply",
                                   "T_gripper_object": grasp.T_gripper_object.tolist()}}
            gap = grasp.gap_m if kind == "object" else config.finger_gap_empty_m
            configs = [set_fingers(robot, profile, q, gap) for q in configs]
            configs = [_aimed(renderer, robot, profile, head_joints, q, held) for q in configs]
        frames = []
        for index, q in enumerate(configs):
            frame_id = f"{index:06d}"
            rgb, depth_raw, gt = renderer.frame(q, held)
            write_png(root / "rgb" / f"{frame_id}.png", rgb)
            write_png(root / "depth" / f"{frame_id}.png", depth_raw)
            write_png(root / "gt" / f"{frame_id}.png", gt)
            joints = {name: float(value) for name, value in zip(robot.joint_names, q)}
            frames.append(FrameRecord(frame_id, index / 10.0, MappingProxyType(joints)))
            total += 1
            if progress is not None:
                progress(1)
        sweep = Sweep(root.resolve(), kind, obj, RobotRef(urdf_in_dataset, profile.gripper_link),
                      camera, tuple(frames), f"../../calib/{camera_file.name}", MappingProxyType(extra))
        write_sweep_json(sweep)
        written.append(sweep_name)
    elapsed = time.perf_counter() - start
    write_json_atomic(out / "synth.json", {
        "format": "rslos3d.synth/1", "seed": config.seed, "robot": str(urdf), "objects": list(config.objects),
        "frames_per_sweep": n, "size": list(config.size), "sweeps": written,
    })
    from .contact_sheet import write_contact_sheet

    sheet = write_contact_sheet(out, out / "contact_sheet.png")
    return SynthSummary(out, tuple(written), total, elapsed, sheet)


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
    """Joints for a view with the arm out of sight: stowed arm, head turned (or arm moved) at random."""
    best, best_pixels = None, None
    stow = robot.joint_vector(profile.stow)
    for _ in range(config.background_tries):
        q = stow.copy()
        movable = head_joints if head_joints else [j for j in robot.moving_joints_above(profile.gripper_link)]
        for name in movable:
            i = robot.joint_names.index(name)
            lower, upper = robot.joint_lower[i], robot.joint_upper[i]
            lower, upper = (max(lower, -2.5), min(upper, 2.5)) if name not in head_joints else (max(lower, -2.5), min(upper, 1.5))
            if name in head_joints and robot.joint_types.get(name) == "revolute" and "tilt" in name:
                lower, upper = max(lower, -0.4), min(upper, 0.7)
            q[i] = rng.uniform(lower, upper)
        pixels = renderer.arm_pixels(q)
        if best_pixels is None or pixels < best_pixels:
            best, best_pixels = q, pixels
        if pixels == 0:
            break
    return best


def _write_mesh(path: Path, surface: Surface) -> None:
    from ..imageio import write_bytes_atomic

    mesh = trimesh.Trimesh(surface.vertices, surface.faces, process=False)
    write_bytes_atomic(path, mesh.export(file_type="ply"))
