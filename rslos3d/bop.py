"""Stage and writer: every object sweep of a collect output as a BOP dataset (6D object pose, thodan/bop_toolkit).

rslos3d knows in every frame of an object sweep what a pose dataset asks for: the object fused in the gripper's frame
(``clouds/<object>_mesh.ply``), ``T_camera_gripper`` from forward kinematics, the visible label and K and depth.
Written under ``DIR`` (BOP-scenewise, ``docs/bop_datasets_format.md``):

- ``models/obj_%06d.ply``: the fused mesh in millimetres, origin at the centre of its 3D bounding box, with vertex
  normals and colours (ASCII PLY, as BOP ships its models); ``models/models_info.json`` (diameter, min_x/y/z,
  size_x/y/z, mm); ``object_ids.json``: object -> id and sweep -> scene number, kept across runs (new ones get the
  next numbers). An object held in several sweeps has a model per sweep (each fused in its own grasp), named as
  ``clouds/`` names them (``<object>-<sweep>``), each its own id;
- ``camera.json``; per object sweep a numeric scene folder ``SPLIT/%06d`` with ``scene_camera.json`` (``cam_K``
  row-wise, ``depth_scale``, ``cam_R_w2c`` / ``cam_t_w2c``: the robot base is the world), ``scene_gt.json``
  (``cam_R_m2c`` row-wise, ``cam_t_m2c`` mm), ``scene_gt_info.json`` (``bbox_obj``, ``bbox_visib``,
  ``px_count_all`` / ``valid`` / ``visib``, ``visib_fract``), ``rgb/``, ``depth/`` (the sweep's own 16-bit depth,
  ``depth_scale`` = its unit in mm), ``mask/`` (the model rendered at the pose: amodal) and ``mask_visib/`` (the
  labels), 0/255 PNGs named ``IMID_GTID.png``; frames whose object is not visible are kept with boxes
  ``[-1, -1, -1, -1]``, as BOP does;
- ``--split onboarding_dynamic`` (BOP 2024's model-free tasks): ``onboarding_dynamic/obj_%06d/`` per object with the
  same files, ``scene_gt.json`` holding the first frame's pose only (what those tasks give) and
  ``scene_gt_all.json`` every frame's;
- ``export.json``: per frame the exported model rendered at the exported pose against ``mask_visib`` (IoU) and
  against depth (median residual, mm), frames below ``BopConfig.min_pose_iou`` flagged; ``poses.png``: model outlines
  over RGB.

Frames: camera frame as OpenCV's; ``T_camera_model = inv(T_base_camera) @ T_base_gripper @ T_gripper_model``.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import trimesh
from tqdm import tqdm

from .camera import Camera
from .coco import sweep_entries
from .contract import LABEL_OBJECT
from .errors import InputError, check_choice, check_number
from .imageio import (
    PNG_STRATEGY_LABELS,
    read_json,
    read_label,
    write_bytes_atomic,
    write_json_atomic,
    write_png,
    write_text_atomic,
)
from .raycast import cast_mesh, mask_box, mesh_scene
from .relabel import close_render
from .robot import RobotModel
from .robot_render import render_robot, robot_mesh
from .sweep import Sweep, sweeps_by_name
from .transforms import inv_T

SPLITS = ("train", "test", "onboarding_dynamic")
"""``BopConfig.split``: BOP's training and test image sets, or BOP 2024's dynamic onboarding sequences."""
IDS_FILE = "object_ids.json"
EXPORT_FORMAT = "rslos3d.bop/1"
NO_BOX = [-1, -1, -1, -1]
"""BOP's box of a silhouette with no pixel."""


@dataclass(frozen=True)
class BopConfig:
    """What ``export_bop`` writes and how it judges the poses."""

    split: str = "train"
    """One of ``SPLITS``."""
    objects: tuple[str, ...] | None = None
    """Only these objects' sweeps (None: all with a fused model)."""
    min_pose_iou: float = 0.7
    """A frame whose model, rendered at its exported pose (the part no reading hides), overlaps its visible label
    less than this (IoU) is flagged in export.json: a wrong joint reading, a bumped camera or a poor model."""
    occluder_margin_m: float = 0.02
    """A reading nearer than the rendered model by more than this hides the model there (the fingers), m: the
    pose check's visible render (``--arm-mask model``'s 2 cm)."""
    residual_band_m: float = 0.05
    """Depth residuals larger than this are not the object's surface (the background through a gap), m: left out
    of the median residual."""
    sheet_frames: int = 16
    """Frames drawn in ``poses.png``."""
    min_predicted_iou: float = 0.0
    """Frames whose predicted IoU (report.json's ``predicted_iou``, ``rslos3d.quality``) is below this are left out
    (counted per sweep in export.json's ``below_min_predicted_iou``); 0 keeps every labelled frame."""
    close_px: int = 5
    """Gaps of the rendered model up to this wide (px at 640 wide) are closed for ``mask/`` and the pose check: a
    TSDF mesh fused from partial views lets rays through between its pieces (pass 2's ``RelabelConfig.close_px``)."""

    def __post_init__(self) -> None:
        check_choice(self, "split", self.split, SPLITS)
        check_number(self, "min_pose_iou", self.min_pose_iou, 0, 1)
        check_number(self, "min_predicted_iou", self.min_predicted_iou, 0, 1)
        for name in ("occluder_margin_m", "residual_band_m"):
            check_number(self, name, getattr(self, name), 0, low_open=True)
        check_number(self, "sheet_frames", self.sheet_frames, 1, integer=True)
        check_number(self, "close_px", self.close_px, 0, integer=True)


@dataclass(frozen=True, eq=False)
class BopModel:
    """An object model as BOP wants it: vertices_mm (V, 3) float64 and normals (V, 3) in the model frame (origin at
    the centre of the 3D bounding box), colours (V, 3) uint8, faces (F, 3) int64; T_gripper_model (4, 4) float64,
    metres: where the model frame sits in the gripper frame (a translation)."""

    vertices_mm: np.ndarray
    normals: np.ndarray
    colours: np.ndarray
    faces: np.ndarray
    T_gripper_model: np.ndarray

    @property
    def vertices_m(self) -> np.ndarray:
        return self.vertices_mm / 1000.0


def bop_model(mesh: trimesh.Trimesh) -> BopModel:
    """``mesh`` (the fused object, gripper frame, metres) as a ``BopModel``."""
    vertices = np.asarray(mesh.vertices, np.float64)
    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    colours = np.full((len(vertices), 3), 128, np.uint8)
    visual = getattr(mesh, "visual", None)
    if visual is not None and getattr(visual, "kind", None) == "vertex":
        colours = np.asarray(visual.vertex_colors)[:, :3].astype(np.uint8)
    T = np.eye(4)
    T[:3, 3] = centre
    return BopModel((vertices - centre) * 1000.0, np.asarray(mesh.vertex_normals, np.float64), colours,
                    np.asarray(mesh.faces, np.int64), T)


def models_info(model: BopModel) -> dict:
    """BOP's ``models_info`` entry: diameter (the largest distance between two vertices: over the convex hull's),
    min_x/y/z and size_x/y/z, mm."""
    vertices = model.vertices_mm
    try:
        hull = vertices[np.unique(trimesh.convex.convex_hull(vertices).faces)]
    except Exception:  # noqa: BLE001 - a flat or degenerate model has no 3D hull: every vertex is a candidate
        hull = vertices
    diameter = 0.0
    for start in range(0, len(hull), 1024):  # exact, 1024 rows of the distance matrix at a time
        block = hull[start:start + 1024]
        diameter = max(diameter, float(np.sqrt(((block[:, None, :] - hull[None, :, :]) ** 2).sum(-1)).max()))
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    return {"diameter": diameter, "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
            "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]), "size_z": float(hi[2] - lo[2])}


def model_ply(model: BopModel) -> bytes:
    """The model as an ASCII PLY (what BOP ships and its ``inout.load_ply`` reads): x y z nx ny nz (float, mm),
    red green blue (uchar), triangles."""
    header = ["ply", "format ascii 1.0", "comment rslos3d: fused object model, mm, origin at its bounding box centre",
              f"element vertex {len(model.vertices_mm)}", "property float x", "property float y", "property float z",
              "property float nx", "property float ny", "property float nz", "property uchar red",
              "property uchar green", "property uchar blue", f"element face {len(model.faces)}",
              "property list uchar int vertex_indices", "end_header"]
    rows = [f"{x:.4f} {y:.4f} {z:.4f} {a:.5f} {b:.5f} {c:.5f} {r} {g} {bl}" for (x, y, z), (a, b, c), (r, g, bl)
            in zip(model.vertices_mm, model.normals, model.colours.astype(int))]
    faces = [f"3 {i} {j} {k}" for i, j, k in model.faces]
    return ("\n".join(header + rows + faces) + "\n").encode()


def box_xywh(mask: np.ndarray) -> list[int]:
    """BOP's box ``[x, y, width, height]`` of a (H, W) bool mask's pixels; ``[-1, -1, -1, -1]`` when it has none."""
    v0, v1, u0, u1 = mask_box(mask)
    if v1 == v0:
        return list(NO_BOX)
    return [u0, v0, u1 - u0, v1 - v0]


def gt_info(amodal: np.ndarray, visible: np.ndarray, depth_valid: np.ndarray) -> dict:
    """BOP's ``scene_gt_info`` entry from the (H, W) bool silhouette ``amodal`` (the model at the pose), the visible
    label and where depth is valid."""
    all_px, visib_px = int(amodal.sum()), int(visible.sum())
    return {"bbox_obj": box_xywh(amodal), "bbox_visib": box_xywh(visible), "px_count_all": all_px,
            "px_count_valid": int((amodal & depth_valid).sum()), "px_count_visib": visib_px,
            "visib_fract": float(visib_px / all_px) if all_px else 0.0}


@dataclass(frozen=True)
class PoseQuality:
    """The exported model rendered at a frame's exported pose against that frame: iou with mask_visib of the render's
    unhidden part (None when neither has a pixel), the median |reading - render| over mask_visib, mm (None without
    readings there), and whether it is flagged (below ``min_pose_iou``)."""

    iou: float | None
    depth_residual_mm: float | None
    flagged: bool

    def to_dict(self) -> dict:
        return {"iou": None if self.iou is None else round(self.iou, 4),
                "depth_residual_mm": None if self.depth_residual_mm is None else round(self.depth_residual_mm, 2),
                "flagged": self.flagged}


def pose_quality(model_depth_m: np.ndarray, visible: np.ndarray, depth_m: np.ndarray,
                 config: BopConfig = BopConfig(), robot_depth_m: np.ndarray | None = None) -> PoseQuality:
    """``PoseQuality`` of one frame: ``model_depth_m`` (H, W) the model rendered at the pose (NaN off it),
    ``visible`` (H, W) bool the label, ``depth_m`` (H, W) the readings (NaN: none), ``robot_depth_m`` (H, W) the
    robot's meshes rendered at FK (NaN off them; None: not known): a reading or a finger in front hides the model."""
    rendered = np.isfinite(model_depth_m) & ~(depth_m < model_depth_m - config.occluder_margin_m)
    if robot_depth_m is not None:
        rendered &= ~(robot_depth_m < model_depth_m)
    union = int((rendered | visible).sum())
    iou = float((rendered & visible).sum() / union) if union else None
    both = visible & np.isfinite(model_depth_m) & np.isfinite(depth_m)
    residual = np.abs(depth_m[both] - model_depth_m[both])
    residual = residual[residual <= config.residual_band_m]
    residual_mm = float(np.median(residual) * 1000.0) if residual.size else None
    return PoseQuality(iou, residual_mm, iou is not None and iou < config.min_pose_iou)


def object_ids(names: Sequence[str], earlier: dict[str, int]) -> dict[str, int]:
    """Object name -> BOP id: ``earlier``'s ids kept, new names numbered after the largest in sorted order."""
    ids = {name: int(i) for name, i in earlier.items()}
    next_id = max(ids.values(), default=0) + 1
    for name in sorted(set(names) - set(ids)):
        ids[name] = next_id
        next_id += 1
    return ids


@dataclass(frozen=True)
class BopSummary:
    """What ``export_bop`` wrote: its folder, objects (name -> id), scenes (sweep -> folder), frames, flagged frames,
    mean pose IoU and median depth residual over the frames, and what was not exported, with reasons."""

    folder: Path
    objects: dict[str, int]
    scenes: dict[str, str]
    frames: int
    flagged: int
    mean_pose_iou: float | None
    median_residual_mm: float | None
    not_exported: dict[str, str] = field(default_factory=dict)


def export_bop(out: str | Path, folder: str | Path | None = None, config: BopConfig = BopConfig(),
               sweeps: Sequence[Sweep | str | Path] | None = None) -> BopSummary:
    """Writes the object sweeps of the collect output ``out`` as a BOP dataset into ``folder`` (default
    ``out/bop``; module docstring). ``sweeps``: where report.json names no sweep folder, as ``export_coco``.

    Raises ``InputError`` naming the file when ``out`` has no fused object models (``clouds/fusion.json``) or no
    amodal masks (``amodal/``, pass 2's), or no object sweep has both."""
    out = Path(out)
    folder = Path(folder) if folder is not None else out / "bop"
    fusion_path = out / "clouds" / "fusion.json"
    if not fusion_path.is_file():
        raise InputError(fusion_path, None, "collect's fused object models (clouds/fusion.json; run collect with "
                         "fusion on)", "no such file")
    if not (out / "amodal").is_dir():
        raise InputError(out / "amodal", None, "pass 2's amodal masks (collect --passes 2, the default)",
                         "no such folder")
    fusion = read_json(fusion_path)
    given = sweeps_by_name(sweeps)
    entries = [e for e in sweep_entries(out, given, []) if e.kind == "object"]
    # fusion.json names a cloud by its object, or by "<object>-<sweep>" when several sweeps hold the object
    # (``clouds.cloud_names``): each sweep's own model, in its own grasp's gripper frame, is its own BOP object.
    by_sweep = {record.get("sweep"): (key, record) for key, record in (fusion.get("objects") or {}).items()}
    not_exported: dict[str, str] = {}
    models: dict[str, tuple[str, BopModel, Sweep]] = {}  # sweep -> (model name, model, sweep)
    left_out: dict[str, set[str]] = {}  # sweep -> labelled frames below min_predicted_iou (or without a prediction)
    for entry in entries:
        if config.min_predicted_iou > 0:
            left_out[entry.name] = {frame_id for frame_id, o in entry.outcomes.items() if o.status == "labelled"
                                    and (o.predicted_iou is None or o.predicted_iou < config.min_predicted_iou)}
        name = entry.object or entry.name
        if config.objects is not None and name not in config.objects:
            continue
        key, record = by_sweep.get(entry.name, (name, {}))
        if entry.sweep is None:
            not_exported[entry.name] = entry.problem or "sweep folder unknown"
        elif not record.get("mesh") or not (out / "clouds" / record["mesh"]).is_file():
            not_exported[entry.name] = f"no fused model: {record.get('reason') or 'clouds/ has none for ' + name}"
        else:
            mesh = trimesh.load(out / "clouds" / record["mesh"], process=False)
            if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
                not_exported[entry.name] = f"empty fused model {record['mesh']}"
                continue
            models[entry.name] = (key, bop_model(mesh), entry.sweep)
    if not models:
        raise InputError(out / "clouds", None, "an object sweep with a fused model and its sweep folder",
                         "none: " + "; ".join(f"{k}: {v}" for k, v in not_exported.items()) if not_exported
                         else "no object sweeps")
    folder.mkdir(parents=True, exist_ok=True)
    earlier = read_json(folder / IDS_FILE) if (folder / IDS_FILE).is_file() else {}
    ids = object_ids([key for key, _, _ in models.values()], earlier.get("objects", earlier))
    scene_ids = object_ids(list(models), earlier.get("scenes", {}))  # sweep -> scene number, kept the same way
    write_json_atomic(folder / IDS_FILE, {"objects": ids, "scenes": scene_ids})
    _write_models(folder, {ids[key]: model for key, model, _ in models.values()})
    first = next(iter(models.values()))[2].camera
    write_json_atomic(folder / "camera.json", _camera_json(first))
    scenes, quality, frames_total = {}, {}, 0
    sheet: list[np.ndarray] = []
    progress = tqdm(total=sum(len(s.frames) for _, _, s in models.values()), desc="export_bop", unit="frame")
    for name, (key, model, sweep) in sorted(models.items()):
        obj_id = ids[key]
        scene_dir = (folder / "onboarding_dynamic" / f"obj_{obj_id:06d}" if config.split == "onboarding_dynamic"
                     else folder / config.split / f"{scene_ids[name]:06d}")
        scenes[name] = str(scene_dir.relative_to(folder))
        quality[name] = _write_scene(out, scene_dir, sweep, model, obj_id, config, progress, sheet,
                                     frozenset(left_out.get(name, ())))
        frames_total += len(quality[name])
    progress.close()
    ious = [f["pose"]["iou"] for q in quality.values() for f in q.values() if f["pose"]["iou"] is not None]
    residuals = [f["pose"]["depth_residual_mm"] for q in quality.values() for f in q.values()
                 if f["pose"]["depth_residual_mm"] is not None]
    flagged = sum(f["pose"]["flagged"] for q in quality.values() for f in q.values())
    summary = BopSummary(folder, ids, scenes, frames_total, flagged, float(np.mean(ious)) if ious else None,
                         float(np.median(residuals)) if residuals else None, not_exported)
    write_json_atomic(folder / "export.json", {
        "format": EXPORT_FORMAT, "out": str(out), "split": config.split, "objects": ids, "scenes": scenes,
        "frames": frames_total, "flagged_frames": flagged, "min_pose_iou": config.min_pose_iou,
        "mean_pose_iou": summary.mean_pose_iou, "median_depth_residual_mm": summary.median_residual_mm,
        "not_exported": not_exported, "min_predicted_iou": config.min_predicted_iou,
        "below_min_predicted_iou": {name: len(left_out[name]) for name in models if name in left_out},
        "distortion_ignored": bool(np.any(first.distortion != 0)),
        "per_frame": quality})
    if sheet:
        write_png(folder / "poses.png", _contact_sheet(sheet))
    write_text_atomic(folder / "README.md", _readme(summary, config))
    return summary


def _camera_json(camera: Camera) -> dict:
    return {"cx": float(camera.K[0, 2]), "cy": float(camera.K[1, 2]), "fx": float(camera.K[0, 0]),
            "fy": float(camera.K[1, 1]), "width": camera.width, "height": camera.height,
            "depth_scale": camera.depth_unit_m * 1000.0}


def _write_models(folder: Path, models: dict[int, BopModel]) -> None:
    info = {}
    for obj_id, model in sorted(models.items()):
        write_bytes_atomic(folder / "models" / f"obj_{obj_id:06d}.ply", model_ply(model))
        info[str(obj_id)] = models_info(model)
    write_json_atomic(folder / "models" / "models_info.json", info)


def _write_scene(out: Path, scene_dir: Path, sweep: Sweep, model: BopModel, obj_id: int, config: BopConfig,
                 progress: tqdm, sheet: list[np.ndarray], left_out: frozenset[str] = frozenset()) -> dict[str, dict]:
    """One sweep as a BOP scene folder, built beside it and swapped in whole (a rerun leaves no file of an earlier
    export; an interrupted one leaves the earlier folder); returns frame id -> {image id, pose quality}. Frames
    without a label file (collect skipped them) and those in ``left_out`` are not written."""
    building = scene_dir.with_name(scene_dir.name + ".building")
    shutil.rmtree(building, ignore_errors=True)
    quality = _fill_scene(out, building, sweep, model, obj_id, config, progress, sheet, left_out)
    old = scene_dir.with_name(scene_dir.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if scene_dir.exists():
        scene_dir.rename(old)
    building.rename(scene_dir)
    shutil.rmtree(old, ignore_errors=True)
    return quality


def _fill_scene(out: Path, scene_dir: Path, sweep: Sweep, model: BopModel, obj_id: int, config: BopConfig,
                progress: tqdm, sheet: list[np.ndarray], left_out: frozenset[str] = frozenset()) -> dict[str, dict]:
    """``_write_scene``'s files, into ``scene_dir``."""
    robot = RobotModel(sweep.robot.urdf)
    meshes = robot_mesh(robot)
    camera = sweep.camera
    scene = mesh_scene(model.vertices_m, model.faces.astype(np.uint32))
    K = [float(v) for v in camera.K.ravel()]
    scene_camera, scene_gt, scene_gt_info, quality = {}, {}, {}, {}
    every = max(1, len(sweep.frames) // max(1, config.sheet_frames // 4))
    numeric = [int(f.id) if f.id.isdigit() else None for f in sweep.frames]
    if None in numeric or len(set(numeric)) != len(numeric):
        numeric = list(range(len(sweep.frames)))  # BOP's image ids are integers: the frames' order where ids are not
    for index, frame in enumerate(sweep.frames):
        progress.update(1)
        label_path = out / "labels" / sweep.name / f"{frame.id}.png"
        if not label_path.is_file() or frame.id in left_out:
            continue
        image_id = numeric[index]
        T_base_link = robot.forward_kinematics(robot.joint_vector(frame.joints))
        T_base_camera = robot.camera_pose(T_base_link, camera)
        T_camera_base = inv_T(T_base_camera)
        T_camera_model = T_camera_base @ T_base_link[sweep.robot.gripper_link] @ model.T_gripper_model
        render = cast_mesh(scene, model.vertices_m, inv_T(T_camera_model), camera)
        model_depth, amodal = close_render(render.depth_m, render.mask, config.close_px, camera.width)
        visible = read_label(label_path) == LABEL_OBJECT
        depth_m = sweep.load_depth_m(frame)
        robot_depth = (render_robot(meshes, T_base_link, T_base_camera, camera, within=render.box).depth_m
                       if meshes is not None else None)
        pose = pose_quality(model_depth, visible, depth_m, config, robot_depth)
        key = str(image_id)
        scene_camera[key] = {"cam_K": K, "depth_scale": camera.depth_unit_m * 1000.0,
                             "cam_R_w2c": [float(v) for v in T_camera_base[:3, :3].ravel()],
                             "cam_t_w2c": [float(v) * 1000.0 for v in T_camera_base[:3, 3]]}
        scene_gt[key] = [{"obj_id": obj_id, "cam_R_m2c": [float(v) for v in T_camera_model[:3, :3].ravel()],
                          "cam_t_m2c": [float(v) * 1000.0 for v in T_camera_model[:3, 3]]}]
        scene_gt_info[key] = [gt_info(amodal, visible, np.isfinite(depth_m))]
        name = f"{image_id:06d}"
        _link_or_copy(sweep.rgb_path(frame.id), scene_dir / "rgb" / f"{name}{sweep.rgb_path(frame.id).suffix}")
        _link_or_copy(sweep.depth_path(frame.id), scene_dir / "depth" / f"{name}.png")
        for subfolder, mask in (("mask", amodal), ("mask_visib", visible)):
            write_png(scene_dir / subfolder / f"{name}_000000.png", mask.astype(np.uint8) * 255, PNG_STRATEGY_LABELS)
        quality[frame.id] = {"image_id": image_id, "pose": pose.to_dict()}
        if index % every == 0 and len(sheet) < config.sheet_frames:
            sheet.append(_outline_tile(sweep.load_rgb(frame), amodal, visible, f"{sweep.name} {frame.id}", pose))
    if config.split == "onboarding_dynamic":
        write_json_atomic(scene_dir / "scene_gt_all.json", scene_gt)
        first = next((k for k in scene_gt if scene_gt_info[k][0]["px_count_visib"] > 0), None)
        scene_gt = {first: scene_gt[first]} if first is not None else {}
    write_json_atomic(scene_dir / "scene_camera.json", scene_camera)
    write_json_atomic(scene_dir / "scene_gt.json", scene_gt)
    write_json_atomic(scene_dir / "scene_gt_info.json",
                      {k: v for k, v in scene_gt_info.items() if k in scene_gt} if config.split ==
                      "onboarding_dynamic" else scene_gt_info)
    return quality


def _link_or_copy(source: Path, target: Path) -> None:
    """``target`` the same bytes as ``source``: a hard link where the file system allows, a copy otherwise (a
    rerun replaces what is there)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = target.with_name(target.name + ".tmp")
    temporary.unlink(missing_ok=True)
    try:
        os.link(source, temporary)
    except OSError:
        shutil.copyfile(source, temporary)
    os.replace(temporary, target)


def _outline_tile(rgb: np.ndarray, amodal: np.ndarray, visible: np.ndarray, title: str,
                  pose: PoseQuality) -> np.ndarray:
    """A 320 px wide tile: the model's outline at the exported pose (green) and the label's (magenta) over RGB."""
    image = np.ascontiguousarray(rgb.copy())
    for mask, colour in ((visible, (255, 0, 255)), (amodal, (0, 255, 0))):
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(image, contours, -1, colour, max(1, rgb.shape[1] // 320))
    scale = 320 / rgb.shape[1]
    tile = cv2.resize(image, (320, max(1, round(rgb.shape[0] * scale))), interpolation=cv2.INTER_AREA)
    iou = "-" if pose.iou is None else f"{pose.iou:.2f}"
    cv2.putText(tile, f"{title} IoU {iou}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def _contact_sheet(tiles: list[np.ndarray], columns: int = 4) -> np.ndarray:
    height = max(t.shape[0] for t in tiles)
    padded = [np.pad(t, ((0, height - t.shape[0]), (0, 0), (0, 0))) for t in tiles]
    while len(padded) % columns:
        padded.append(np.zeros_like(padded[0]))
    rows = [np.concatenate(padded[i:i + columns], axis=1) for i in range(0, len(padded), columns)]
    return np.concatenate(rows, axis=0)


def _readme(summary: BopSummary, config: BopConfig) -> str:
    fmt = lambda v, p=3: "-" if v is None else f"{v:.{p}f}"  # noqa: E731
    return "\n".join([
        "# BOP dataset written by rslos3d (`python -m rslos3d.export_bop`)", "",
        f"Split `{config.split}`; {len(summary.objects)} objects; {summary.frames} frames; models in mm with their "
        "origin at their 3D bounding box's centre (models/); poses from the robot's forward kinematics.", "",
        f"Pose check (export.json): the model at the exported pose against mask_visib, mean IoU "
        f"{fmt(summary.mean_pose_iou)}, median depth residual {fmt(summary.median_residual_mm, 2)} mm; "
        f"{summary.flagged} frames below IoU {config.min_pose_iou:g} flagged. Outlines: poses.png.", "",
        "| object | id |", "|---|---|", *[f"| {name} | {i} |" for name, i in summary.objects.items()], "",
        "| sweep | scene folder |", "|---|---|", *[f"| {name} | {scene} |" for name, scene in summary.scenes.items()],
        ""])
