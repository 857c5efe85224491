"""The robot's unmodelled hand (a tool on the flange), learned from the arm sweeps before the object sweeps are
labelled: the frames' depth foreground near the grasp point that the URDF's meshes do not explain, fused and carved in
the gripper frame (``hand_model``), written to ``OUT/hand/<urdf>__<gripper>.ply``."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from ..contract import LABEL_BACKGROUND, LABEL_ROBOT
from ..errors import InputError
from ..foreground import segment_foreground
from ..hand_model import build_hand_model, unmodelled_labels
from ..imageio import write_bytes_atomic
from ..relabel_config import PassView
from ..robot import RobotModel
from ..robot_check import model_residuals
from ..robot_render import RobotMesh, render_robot
from ..sweep import Sweep, finite_joints
from ..transforms import inv_T
from .config import HAND_FOLDER, CollectConfig
from .frame import SweepContext, frame_halo_px
from .workers import worker_mesh


def hand_key(sweep: Sweep) -> tuple[str, str]:
    """What a learned hand belongs to: the robot (its URDF file) and the link it is fused in (the gripper)."""
    return str(sweep.robot.urdf), sweep.robot.gripper_link


def learn_hands(arm_contexts: list[SweepContext], out: Path, config: CollectConfig) -> dict[tuple[str, str], dict]:
    """Each robot's unmodelled hand learned from its arm sweeps (``hand_model``), written to
    ``OUT/hand/<urdf>__<gripper>.ply`` (gripper frame, m): by ``hand_key``, {path, views, triangles, reach_mm} or
    {path: None, reason}. Made again from the arm frames on every run (a resumed run gets the same hand)."""
    groups: dict[tuple[str, str], list[SweepContext]] = {}
    for context in arm_contexts:
        groups.setdefault(hand_key(context.sweep), []).append(context)
    hands: dict[tuple[str, str], dict] = {}
    for key, group in groups.items():
        robot = group[0].robot
        path = out / HAND_FOLDER / f"{Path(key[0]).stem}__{key[1]}.ply"
        mesh = worker_mesh(robot)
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

        # trimesh types export() for every format (dict | bytes | str): a PLY is bytes
        write_bytes_atomic(path, trimesh.Trimesh(model.vertices_m, model.triangles, process=False).export(  # type: ignore[arg-type]
            file_type="ply"))
        used = np.unique(model.triangles)
        hands[key] = {"path": path, "views": len(model.views), "triangles": len(model.triangles),
                      "reach_mm": round(float(model.vertices_m[used, 2].max()) * 1000, 1) if len(used) else 0.0}
    return hands


def _hand_views(group: list[SweepContext], robot: RobotModel, mesh: RobotMesh, config: CollectConfig) -> list[PassView]:
    """Up to ``hand.max_views`` frames of a robot's arm sweeps (evenly spaced) as the hand model's views: the depth
    foreground found as pass 1 finds it in an object frame (the held-object sphere and grasp seeds: an empty hand's
    "object"), its unmodelled readings near the grasp point as 2, the URDF's render as the robot depth."""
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


def hand_report(hands: dict[tuple[str, str], dict], out: Path) -> dict | None:
    """The report's ``hand`` section: per robot what was learned (paths relative to ``out``)."""
    if not hands:
        return None
    return {f"{Path(urdf).name} / {gripper}": {**entry, "path": str(entry["path"].relative_to(out))
                                               if entry.get("path") else None}
            for (urdf, gripper), entry in hands.items()}
