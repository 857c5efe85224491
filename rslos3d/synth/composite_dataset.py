"""Writes a composite dataset: objects rendered into the hand of a recorded arm sweep, with ground truth
(``python -m rslos3d.synth composite ARM_SWEEP --objects MESH ... --out DATASET``).

The dataset is laid out like ``synth``'s (the data contract's dataset folder)::

    DATASET/calib/<camera>.json          the recording's camera
    DATASET/robots/<robot>/              the recording's URDF and meshes (copied where they live in its folder)
    DATASET/sweeps/arm_<name>/           the recorded arm sweep itself (gt/: its robot masks, or the URDF render's)
    DATASET/sweeps/object_<object>/      the same frames with the object composited in, gt/ with the object (2)
    DATASET/objects/<object>.ply         the true object meshes (object frame, m)
    DATASET/composite.json               provenance: source, seed, the measured sensor, every placement, skipped frames
    DATASET/contact_sheet.png            RGB | depth | ground truth, two frames a sweep

Object sweeps carry sweep.json's optional ``synth`` field (``object_mesh``, ``T_gripper_object``) as ``synth``'s do,
so ``evaluate`` scores the fused clouds too. Each sweep is written into a hidden folder and published by rename, its
sweep.json last: an interrupted run leaves no half sweep, and the rerun (deterministic in the seed) writes it again.
"""

from __future__ import annotations

import shutil
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np
import trimesh

from ..camera import write_camera
from ..errors import InputError
from ..geometry import meters_to_depth_raw
from ..imageio import PNG_STRATEGY_LABELS, write_bytes_atomic, write_json_atomic, write_png
from ..robot import RobotModel
from ..robot_render import render_robot, robot_mesh
from ..sweep import FrameRecord, RobotRef, Sweep, read_sweep, write_sweep_json
from ..transforms import inv_T
from .composite import (
    CompositeConfig,
    FrameSensor,
    Placement,
    composite_frame,
    hand_geometry,
    measure_frame,
    place_object,
    render_object,
    robot_gt,
    sweep_sensor,
)
from .contact_sheet import write_contact_sheet
from .objects import load_object, object_name
from .render import Placed, render
from .surfaces import Surface, robot_surfaces

COMPOSITE_FORMAT = "rslos3d.composite/1"
ROBOT_COPY_LIMIT_BYTES = 200 << 20
"""A URDF folder up to this size that holds every mesh the URDF names is copied into ``robots/``; a larger one, or a
URDF whose meshes live elsewhere (package:// paths), is referenced where it is."""


@dataclass(frozen=True)
class CompositeSummary:
    """What ``make_composite`` wrote: sweeps, frames per sweep, skipped source frames (id -> why), the sweep's
    sensor, each object's placement, the contact sheet and the seconds it took."""

    root: Path
    sweeps: tuple[str, ...]
    frames: int
    skipped: dict[str, str]
    sensor: FrameSensor
    placements: dict[str, Placement]
    contact_sheet: Path | None
    seconds: float
    sensors: dict[str, FrameSensor] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class _SourceFrame:
    """A usable frame of the recording: its record, FK, camera pose and measured sensor."""

    record: FrameRecord
    T_base_link: dict
    T_base_camera: np.ndarray
    sensor: FrameSensor


def _rng(seed: int, *keys: str | int) -> np.random.Generator:
    """A generator for (seed, keys): each object's placement and each frame's noise have their own stream, so adding
    an object changes no other."""
    words = [seed] + [k if isinstance(k, int) else zlib.crc32(k.encode()) for k in keys]
    return np.random.default_rng(words)


def make_composite(arm_sweep: str | Path, objects: Sequence[str], out: str | Path, seed: int = 0,
                   config: CompositeConfig = CompositeConfig(),
                   progress: Callable[[int], None] | None = None) -> CompositeSummary:
    """Writes the composite dataset of ``objects`` (built-in names or mesh files) held in ``arm_sweep``'s hand to
    ``out`` (module docstring). ``progress`` is called with 1 per source frame of each pass."""
    start = time.perf_counter()
    out = Path(out)
    sweep = read_sweep(arm_sweep)
    if sweep.kind != "arm":
        raise InputError(sweep.json_path, "kind", "an arm sweep ('arm': the robot with nothing in its hand)",
                         sweep.kind)
    robot = RobotModel(sweep.robot.urdf)
    mesh = robot_mesh(robot)
    if mesh is None:
        raise InputError(robot.urdf_path, "visual", "a URDF with visual meshes (its render decides occlusion and "
                         "measures the sensor)", "none")
    gripper = sweep.robot.gripper_link
    if gripper not in robot.link_names:
        raise InputError(sweep.json_path, "robot.gripper_link", f"a link of {robot.urdf_path.name}", gripper)
    for index, frame in enumerate(sweep.frames):
        robot.joint_vector(frame.joints, sweep.json_path, f"frames[{index}].joints")
    names = [object_name(o) for o in objects]
    if not names:
        raise InputError(None, "--objects", "at least one object (a built-in name or a mesh file)", "none")
    if len(set(names)) != len(names):
        raise InputError(None, "--objects", "objects with distinct names (one sweep each)", names)
    surfaces = [load_object(o) for o in objects]
    camera = sweep.camera
    links = robot_surfaces(robot)

    # Pass 1: FK, the robot rendered and shaded, the sensor measured near the hand.
    frames: list[_SourceFrame] = []
    skipped: dict[str, str] = {}
    for frame in sweep.frames:
        loaded = _load(sweep, frame, robot, skipped)
        if loaded is not None:
            rgb, depth_m, _ = loaded
            T_base_link = robot.forward_kinematics(robot.joint_vector(frame.joints))
            T_base_camera = robot.camera_pose(T_base_link, camera)
            shaded = _render_robot(links, T_base_link, camera, T_base_camera, config, seed, frame.id)
            T_camera_gripper = inv_T(T_base_camera) @ T_base_link[gripper]
            sensor = measure_frame(rgb, depth_m, shaded.depth_m, shaded.rgb, camera, T_camera_gripper, config)
            frames.append(_SourceFrame(frame, T_base_link, T_base_camera, sensor))
        if progress:
            progress(1)
    if not frames:
        raise InputError(sweep.json_path, "frames", "at least one frame with readable images and finite joints",
                         f"none ({len(skipped)} skipped)")
    median = sweep_sensor([f.sensor for f in frames])
    sensors = {f.record.id: (f.sensor if f.sensor.pixels > 0 else median) for f in frames}

    # Placement of every object, rigid at the hand over the whole sweep.
    hand = hand_geometry(mesh, [f.T_base_link for f in frames], gripper, set(robot.descendants(gripper)),
                         median.hand_reach_m, config.hand_reach_radius_m)
    T_camera_grippers = [inv_T(f.T_base_camera) @ f.T_base_link[gripper] for f in frames]
    placements: dict[str, Placement] = {}
    for name, surface in zip(names, surfaces):
        placement = place_object(surface, hand, T_camera_grippers, camera, _rng(seed, "place", name), config)
        if placement is None:
            raise InputError(None, "--objects", f"an object that fits at {gripper} without touching a link "
                             f"({config.placement_tries} placements tried)", name)
        placements[name] = placement

    # Pass 2: every frame written into the arm sweep and each object sweep.
    urdf = _place_robot(out, robot)
    camera_name = Path(camera.source).stem if camera.source else "camera"
    write_camera(out / "calib" / f"{camera_name}.json", camera)
    arm_name = sweep.name if sweep.name.startswith("arm") else f"arm_{sweep.name}"
    sweep_names = [arm_name] + [f"object_{n}" for n in names]
    staging = {n: _stage(out, n) for n in sweep_names}
    for source in frames:
        frame_id = source.record.id
        rgb, depth_m, recorded_gt = _load(sweep, source.record, robot, {})
        robot_depth = render_robot(mesh, source.T_base_link, source.T_base_camera, camera).depth_m
        gt_robot = robot_gt(robot_depth, depth_m, recorded_gt, config)
        _write_frame(staging[arm_name], frame_id, rgb, depth_m, gt_robot, camera.depth_unit_m)
        for name, surface in zip(names, surfaces):
            rng = _rng(seed, "frame", name, frame_id)
            T_base_object = source.T_base_link[gripper] @ placements[name].T_gripper_object
            view = render_object(surface, T_base_object, camera, source.T_base_camera, rng, config)
            result = composite_frame(rgb, depth_m, robot_depth, gt_robot, view, sensors[frame_id], camera, rng,
                                     config)
            _write_frame(staging[f"object_{name}"], frame_id, result.rgb, result.depth_m, result.gt,
                         camera.depth_unit_m)
        if progress:
            progress(1)

    records = tuple(f.record for f in frames)
    for name, surface in zip(names, surfaces):
        _write_mesh(out / "objects" / f"{name}.ply", surface)
    for sweep_name in sweep_names:
        root = _publish(staging[sweep_name], out / "sweeps" / sweep_name)
        kind, obj, extra = "arm", None, {}
        if sweep_name != arm_name:
            kind, obj = "object", sweep_name[len("object_"):]
            extra = {"synth": {"object_mesh": f"../../objects/{obj}.ply",
                               "T_gripper_object": placements[obj].T_gripper_object.tolist()},
                     "composite": {"source": str(sweep.root), "seed": seed, **placements[obj].to_dict()}}
        write_sweep_json(Sweep(root.resolve(), kind, obj, RobotRef(urdf, gripper), camera, records,
                               f"../../calib/{camera_name}.json", MappingProxyType(extra)))
    write_json_atomic(out / "composite.json", {
        "format": COMPOSITE_FORMAT, "source": str(sweep.root), "seed": seed, "objects": list(objects),
        "sweeps": sweep_names, "frames": [f.record.id for f in frames], "skipped": skipped,
        "sensor": median.to_dict(), "sensor_by_frame": {f.record.id: f.sensor.to_dict() for f in frames},
        "hand_reach_mm": round(hand.hand_z_m * 1000, 1),
        "placements": {name: p.to_dict() for name, p in placements.items()},
        **_config_provenance(config),
    })
    sheet = write_contact_sheet(out, out / "contact_sheet.png")
    return CompositeSummary(out, tuple(sweep_names), len(frames), skipped, median, placements, sheet,
                            time.perf_counter() - start, sensors)


def _config_provenance(config: CompositeConfig) -> dict:
    """composite.json's record of the config fields a set may override (only those not at their defaults, so the
    provenance of a dataset made with the defaults reads as it did before they existed)."""
    default = CompositeConfig()
    out: dict = {}
    if config.sensor_holes is not None:
        out["sensor_holes"] = config.sensor_holes.name
    if config.placement != default.placement:
        out["placement"] = config.placement
    if config.touching_share != default.touching_share:
        out["touching_share"] = config.touching_share
    if config.gap_clear_m != default.gap_clear_m:
        out["gap_clear_mm"] = [round(v * 1000, 2) for v in config.gap_clear_m]
    return out


def _load(sweep: Sweep, frame: FrameRecord, robot: RobotModel,
          skipped: dict[str, str]) -> tuple[np.ndarray, np.ndarray, np.ndarray | None] | None:
    """(rgb, depth_m, gt or None) of a source frame, or None with its reason in ``skipped``."""
    if not all(np.isfinite(v) for v in frame.joints.values()):
        skipped[frame.id] = "non-finite joint reading"
        return None
    try:
        rgb, depth_m = sweep.load_rgb(frame), sweep.load_depth_m(frame)
        gt = sweep.load_gt(frame)
    except InputError as error:
        skipped[frame.id] = f"unreadable input: {error}"
        return None
    if not np.isfinite(depth_m).any():
        skipped[frame.id] = "no valid depth (every pixel is 0)"
        return None
    return rgb, depth_m, gt


def _render_robot(links: list[tuple[str, Surface]], T_base_link: dict, camera, T_base_camera: np.ndarray,
                  config: CompositeConfig, seed: int, frame_id: str):
    """The URDF's meshes rendered and shaded at FK with the object's lights (``render.Render``)."""
    placed = [Placed(surface, T_base_link[link]) for link, surface in links]
    return render(placed, camera, T_base_camera, _rng(seed, "robot", frame_id), config.lighting, 0.0)


def _stage(out: Path, sweep_name: str) -> Path:
    """A fresh hidden folder a sweep is written into before it is published."""
    staging = out / "sweeps" / f".{sweep_name}.partial"
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    return staging


def _publish(staging: Path, target: Path) -> Path:
    """``staging`` renamed to ``target`` (an earlier sweep of that name replaced); sweep.json is written after."""
    if target.exists():
        shutil.rmtree(target)
    staging.rename(target)
    return target


def _write_frame(root: Path, frame_id: str, rgb: np.ndarray, depth_m: np.ndarray, gt: np.ndarray,
                 depth_unit_m: float) -> None:
    write_png(root / "rgb" / f"{frame_id}.png", rgb)
    write_png(root / "depth" / f"{frame_id}.png", meters_to_depth_raw(depth_m, depth_unit_m))
    write_png(root / "gt" / f"{frame_id}.png", gt, PNG_STRATEGY_LABELS)


def _place_robot(out: Path, robot: RobotModel) -> Path:
    """The URDF the dataset's sweeps name: its folder copied into ``robots/`` when it holds every mesh the URDF uses
    (and is small), else the URDF where it is."""
    urdf = robot.urdf_path.resolve()
    folder = urdf.parent
    meshes = [spec.mesh_path.resolve() for spec in robot.visual_specs if spec.mesh_path is not None]
    if not all(folder in path.parents for path in meshes):
        return urdf
    size = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())
    if size > ROBOT_COPY_LIMIT_BYTES:
        return urdf
    target = out / "robots" / folder.name
    shutil.copytree(folder, target, dirs_exist_ok=True)
    return (target / urdf.name).resolve()


def _write_mesh(path: Path, surface: Surface) -> None:
    mesh = trimesh.Trimesh(surface.vertices, surface.faces, process=False)
    write_bytes_atomic(path, mesh.export(file_type="ply"))
