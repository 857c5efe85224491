"""In-context scenes: the dataset's objects resting on the table among clutter, seen from the robot's head.

The test set of the paper's re-recognition experiment (a detector fine-tuned on the robot's own
labels finds the objects again where they lie, not in the hand). Scenes are written beside the
sweeps, not among them, so the sweep contract (kinds arm / object / background) and
``collect`` are untouched::

    DATASET/scenes/rgb/<id>.png, depth/<id>.png  as in a sweep (the dataset's camera in calib/)
    DATASET/scenes/gt/<id>.png                   0 background (clutter too), 1 robot, 2 object
    DATASET/scenes/gt_instances/<id>.png         16-bit: 0 none, k = instance k of the scene's ``instances``
    DATASET/scenes/scenes.json                   rslos3d.scenes/1: per scene the robot's joints, T_world_base,
                                                 T_world_camera, its instances (object name, T_world_object,
                                                 visible px) and distractors
    DATASET/scenes/coco.json                     COCO instances from gt_instances (``file_name`` rgb/<id>.png)

Each scene: the room of the sweeps without its clutter, 1..k of the dataset's objects and a few
distractors (the built-in objects the dataset does not hold, boxes, cylinders; labelled
background) resting on the table top at random yaw, placed by rejection on bounding circles;
the robot stands before the table with its arm stowed (it may show at the image's edge) and
aims its head at the objects (a stand camera robot: a camera above its base looking at them).
COCO categories are the dataset's object names, sorted, as ``export_coco`` names them; an
instance visible on fewer than ``CocoConfig.min_area_px`` pixels is written ``iscrowd`` 1
(COCOeval ignores detections on it) and a hidden one (0 px) is left out.
"""

from __future__ import annotations

import colorsys
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import trimesh

from ..coco import CocoConfig, annotation_entry, categories_for, coco_document, mask_instance
from ..coco_masks import rle_encode
from ..contract import LABEL_BACKGROUND
from ..geometry import meters_to_depth_raw
from ..imageio import PNG_STRATEGY_LABELS, write_json_atomic, write_png
from ..transforms import inv_T, look_at, make_T
from .noise import apply_sensor_noise
from .objects import PROCEDURAL_OBJECTS, load_object
from .poses import aim_camera
from .render import Placed, render
from .surfaces import Material, Surface, surface_from_parts

SCENES_FORMAT = "rslos3d.scenes/1"


@dataclass(frozen=True)
class SceneConfig:
    """How in-context scenes are composed. Lengths in metres, angles in radians, world = room frame (z up)."""

    objects_per_scene: tuple[int, int] = (1, 3)
    """Dataset objects per scene, drawn uniformly in this range (capped by how many the dataset has)."""
    distractors_per_scene: tuple[int, int] = (2, 5)
    """Clutter per scene: built-in objects the dataset does not hold, boxes and cylinders."""
    clearance_m: float = 0.02
    """Least gap between the bounding circles of two things on the table."""
    table_margin_m: float = 0.04
    """Least gap between a bounding circle and the table's edge."""
    placement_tries: int = 200
    """Random positions tried per thing before it is left out (objects first, then distractors)."""
    standoff_m: tuple[float, float] = (0.5, 0.8)
    """The robot's base stands this far before the table's near edge (clear of it with the arm stowed)."""
    lateral_m: tuple[float, float] = (-0.25, 0.25)
    """... this far to the side of the table's centre line."""
    yaw_rad: tuple[float, float] = (-0.35, 0.35)
    """... turned this much from facing the table."""
    stand_eye_height_m: float = 1.2
    """Stand-camera robots (no head): the camera's height above the floor, over the robot's base."""
    distractor_size_m: tuple[float, float] = (0.04, 0.14)
    """Edge / diameter of box and cylinder distractors."""


@dataclass(frozen=True)
class ScenesSummary:
    """What ``make_scenes`` wrote."""

    folder: Path
    scenes: int
    instances: int
    """Instances in coco.json (crowd ones included)."""
    coco_json: Path


def bounding_circle(surface: Surface) -> tuple[np.ndarray, float]:
    """Centre (2,) of the surface's x-y bounding box and the radius of the circle about it holding every vertex, m."""
    xy = surface.vertices[:, :2]
    center = (xy.min(axis=0) + xy.max(axis=0)) / 2
    return center, float(np.linalg.norm(xy - center, axis=1).max())


def place_on_table(radii_m: Sequence[float], bounds_m: tuple[float, float, float, float], rng: np.random.Generator,
                   config: SceneConfig = SceneConfig()) -> list[np.ndarray | None]:
    """Positions (2,) in the world's x-y of circles ``radii_m`` inside ``bounds_m`` = (x0, x1, y0, y1), apart.

    Rejection sampling in order: each circle is tried up to ``placement_tries`` times at a uniform
    position at least ``table_margin_m`` inside the bounds and ``clearance_m`` from every circle
    placed before it; None where none fits.
    """
    x0, x1, y0, y1 = bounds_m
    placed: list[tuple[np.ndarray, float]] = []
    positions: list[np.ndarray | None] = []
    for radius in radii_m:
        inset = radius + config.table_margin_m
        found = None
        if x1 - x0 > 2 * inset and y1 - y0 > 2 * inset:
            for _ in range(config.placement_tries):
                candidate = np.array([rng.uniform(x0 + inset, x1 - inset), rng.uniform(y0 + inset, y1 - inset)])
                if all(np.linalg.norm(candidate - c) >= radius + r + config.clearance_m for c, r in placed):
                    found = candidate
                    break
        if found is not None:
            placed.append((found, radius))
        positions.append(found)
    return positions


def resting_pose(surface: Surface, xy_m: np.ndarray, yaw_rad: float, table_top_m: float) -> np.ndarray:
    """``T_world_object``: the surface's bounding-circle centre at ``xy_m``, turned ``yaw_rad`` about z,
    its lowest vertex on the table top."""
    center, _ = bounding_circle(surface)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T_object_centered = make_T(np.eye(3), np.array([-center[0], -center[1], -surface.vertices[:, 2].min()]))
    return make_T(R, np.array([xy_m[0], xy_m[1], table_top_m])) @ T_object_centered


def distractor_pool(held_names: Sequence[str]) -> list[str]:
    """Built-in objects the dataset does not hold (they become clutter), plus generic boxes and cylinders."""
    return [name for name in PROCEDURAL_OBJECTS if name not in set(held_names)] + ["box", "cylinder"]


def distractor_surface(name: str, rng: np.random.Generator, config: SceneConfig) -> Surface:
    """A distractor, labelled background: a built-in object, or a box / cylinder of random size and colour."""
    if name in PROCEDURAL_OBJECTS:
        return replace(load_object(name), label=LABEL_BACKGROUND)
    size = rng.uniform(*config.distractor_size_m)
    if name == "box":
        mesh = trimesh.creation.box(extents=(size, size * rng.uniform(0.5, 1.5), size * rng.uniform(0.5, 1.5)))
    else:
        mesh = trimesh.creation.cylinder(radius=size / 2, height=size * rng.uniform(0.8, 2.0), sections=24)
    mesh.apply_translation((0, 0, -mesh.bounds[0, 2]))
    color = colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.1, 0.9), rng.uniform(0.35, 0.9))
    pattern = str(rng.choice(["label", "stripes", "dots", "fabric", "paint"]))
    return surface_from_parts(name, LABEL_BACKGROUND, [(mesh, Material(color, pattern, 0.25, 0.8))])


def make_scenes(folder: Path, renderer, profile, objects: Sequence[Surface], object_names: Sequence[str],
                camera_ref: str, robot_ref: dict, count: int, seed: int, config: SceneConfig = SceneConfig(),
                coco: CocoConfig = CocoConfig(), progress: Callable[[int], None] | None = None) -> ScenesSummary:
    """Renders ``count`` in-context scenes into ``folder`` (replaced) with ``renderer``'s robot, room and camera.

    ``objects`` / ``object_names`` are the dataset's held objects; ``camera_ref`` and ``robot_ref``
    are what scenes.json names (relative to ``folder``). Seeded by ``seed`` alone, so adding
    scenes never changes the sweeps.
    """
    folder = Path(folder)
    if not objects:
        raise ValueError("in-context scenes need at least one dataset object")
    if folder.exists():
        shutil.rmtree(folder)
    rng = np.random.default_rng([seed, 5])
    robot, camera, synth = renderer.robot, renderer.camera, renderer.config
    room = [Placed(s, np.eye(4)) for s in renderer.room if s.name != "clutter"]
    table = synth.room
    bounds = (table.table_near_x_m, table.table_near_x_m + table.table_depth_m,
              -table.table_width_m / 2, table.table_width_m / 2)
    head_joints = robot.moving_joints_above(camera.mount_link)
    q_stow = robot.joint_vector(profile.stow)
    categories = categories_for(object_names)
    category_id = {c["name"]: c["id"] for c in categories}
    pool = distractor_pool(object_names)
    images, annotations, records = [], [], []
    for index in range(count):
        frame_id = f"{index:06d}"
        n_objects = min(int(rng.integers(config.objects_per_scene[0], config.objects_per_scene[1] + 1)), len(objects))
        chosen = list(rng.choice(len(objects), size=max(n_objects, 1), replace=False))
        n_distractors = int(rng.integers(config.distractors_per_scene[0], config.distractors_per_scene[1] + 1))
        distractors = [distractor_surface(str(rng.choice(pool)), rng, config) for _ in range(n_distractors)]
        things = [objects[i] for i in chosen] + distractors
        positions = place_on_table([bounding_circle(s)[1] for s in things], bounds, rng, config)
        placed_things = []
        for k, (surface, xy) in enumerate(zip(things, positions)):
            if xy is not None:
                name = object_names[chosen[k]] if k < len(chosen) else surface.name
                pose = resting_pose(surface, xy, rng.uniform(0, 2 * np.pi), table.table_height_m)
                placed_things.append((k < len(chosen), name, surface, pose))
        targets = [t for t in placed_things if t[0]]
        center_xy = np.mean([t[3][:2, 3] for t in targets] if targets else [np.mean(np.reshape(bounds, (2, 2)), 1)],
                            axis=0)
        target_world = np.array([center_xy[0], center_xy[1], table.table_height_m + 0.05])

        yaw = rng.uniform(*config.yaw_rad)
        base_xy = np.array([bounds[0] - rng.uniform(*config.standoff_m), rng.uniform(*config.lateral_m)])
        c, s = np.cos(yaw), np.sin(yaw)
        T_world_base = make_T(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.array([*base_xy, 0.0]))
        q = q_stow
        if head_joints:
            target_base = (inv_T(T_world_base) @ np.append(target_world, 1.0))[:3]
            q = aim_camera(robot, camera, q_stow, target_base, head_joints)
        T_base_link = robot.forward_kinematics(q)
        if profile.camera == "stand" or not head_joints:
            eye = (T_world_base @ np.array([0.0, 0.0, config.stand_eye_height_m, 1.0]))[:3]
            T_world_camera = look_at(eye, target_world)
        else:
            T_world_camera = T_world_base @ robot.camera_pose(T_base_link, camera)

        placed = list(room)
        placed += [Placed(surface, T_world_base @ T_base_link[link]) for link, surface in renderer.links]
        first_thing = len(placed)
        placed += [Placed(t[2], t[3]) for t in placed_things]
        view = render(placed, camera, T_world_camera, rng, synth.lighting, synth.noise.baseline_m)
        depth_m = apply_sensor_noise(view.depth_m, view.incidence_rad, view.projector_visible, view.albedo_luma,
                                     view.rgb, camera.fx, rng, synth.noise, view.shiny)
        instance_map = np.zeros(view.label.shape, np.uint16)
        instances, distractor_records = [], []
        for k, (is_target, name, _, pose) in enumerate(placed_things):
            if not is_target:
                distractor_records.append({"name": name, "T_world_object": pose.tolist()})
                continue
            number = len(instances) + 1
            mask = view.surface_index == first_thing + k
            instance_map[mask] = number
            instances.append({"instance": number, "object": name, "T_world_object": pose.tolist(),
                              "visible_px": int(mask.sum())})
            annotation = _scene_annotation(mask, coco, len(annotations) + 1, index + 1, category_id[name])
            if annotation is not None:
                annotations.append(annotation)
        write_png(folder / "rgb" / f"{frame_id}.png", view.rgb)
        write_png(folder / "depth" / f"{frame_id}.png", meters_to_depth_raw(depth_m, camera.depth_unit_m))
        write_png(folder / "gt" / f"{frame_id}.png", view.label, PNG_STRATEGY_LABELS)
        write_png(folder / "gt_instances" / f"{frame_id}.png", instance_map, PNG_STRATEGY_LABELS)
        images.append({"id": index + 1, "file_name": f"rgb/{frame_id}.png", "width": camera.width,
                       "height": camera.height, "scene": frame_id})
        records.append({"id": frame_id, "joints": {n: float(v) for n, v in zip(robot.joint_names, q)},
                        "T_world_base": T_world_base.tolist(), "T_world_camera": T_world_camera.tolist(),
                        "instances": instances, "distractors": distractor_records})
        if progress is not None:
            progress(1)
    coco_json = folder / "coco.json"
    write_json_atomic(coco_json, coco_document(images, annotations, categories,
                                               "rslos3d synth in-context scenes (ground truth)"))
    write_json_atomic(folder / "scenes.json", {
        "format": SCENES_FORMAT, "camera": camera_ref, "robot": robot_ref, "seed": seed,
        "table": {"x_m": list(bounds[:2]), "y_m": list(bounds[2:]), "top_m": table.table_height_m},
        "categories": [c["name"] for c in categories], "scenes": records,
    })
    return ScenesSummary(folder, count, len(annotations), coco_json)


def _scene_annotation(mask: np.ndarray, coco: CocoConfig, annotation_id: int, image_id: int,
                      category_id: int) -> dict | None:
    """The instance's COCO annotation; one too small to keep becomes a crowd region (ignored); a hidden one None."""
    if not mask.any():
        return None
    instance = mask_instance(mask, coco)
    if instance.dropped is None:
        return annotation_entry(instance, annotation_id, image_id, category_id)
    from pycocotools import mask as mask_utils

    rle = rle_encode(mask)
    return {"id": annotation_id, "image_id": image_id, "category_id": category_id, "segmentation": rle,
            "area": float(mask_utils.area(rle)), "bbox": [float(v) for v in mask_utils.toBbox(rle)], "iscrowd": 1}


def relative(target: Path, start: Path) -> str:
    """``target`` as a path relative to the folder ``start`` (POSIX separators)."""
    return Path(os.path.relpath(Path(target).resolve(), Path(start).resolve())).as_posix()
