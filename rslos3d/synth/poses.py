"""Joint configurations of synthetic sweeps: the joint grid, head aiming, grasps, and the stand camera."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..robot import RobotModel
from ..transforms import apply_T, inv_T, look_at
from .profile import SynthProfile
from .surfaces import Surface


def grid_configs(robot: RobotModel, profile: SynthProfile, n_frames: int, positions_per_joint: int,
                 home: dict[str, float]) -> np.ndarray:
    """(n_frames, n) joint vectors permuting the sweep joints over a uniform grid of their ranges.

    Each sweep joint takes ``P`` evenly spaced positions across its range (``profile.sweep_ranges``
    or the URDF limits), ``P = max(positions_per_joint, ceil(n_frames ** (1 / k)))`` for ``k``
    sweep joints, so the grid has at least ``n_frames`` points; ``n_frames`` of them are taken at
    even spacing in grid order. Other joints hold ``home``.
    """
    k = len(profile.sweep_joints)
    P = max(positions_per_joint, math.ceil(n_frames ** (1.0 / k) - 1e-9))
    axes = []
    for name in profile.sweep_joints:
        i = robot.joint_names.index(name)
        lower, upper = profile.sweep_ranges.get(name, (robot.joint_lower[i], robot.joint_upper[i]))
        if not (np.isfinite(lower) and np.isfinite(upper)):
            lower, upper = -np.pi, np.pi
        axes.append(np.linspace(lower, upper, P))
    grid = np.array(list(itertools.product(*axes)))
    pick = np.unique(np.round(np.linspace(0, len(grid) - 1, n_frames)).astype(int))
    base = robot.joint_vector(home)
    configs = np.repeat(base[None], len(pick), axis=0)
    for column, name in enumerate(profile.sweep_joints):
        configs[:, robot.joint_names.index(name)] = grid[pick, column]
    return configs


def set_fingers(robot: RobotModel, profile: SynthProfile, q: np.ndarray, gap_m: float) -> np.ndarray:
    """``q`` with the finger joints set for a pad-to-pad gap of ``gap_m`` (clipped to the limits); mimics follow."""
    q = q.copy()
    for name in profile.finger_joints:
        i = robot.joint_names.index(name)
        q[i] = np.clip((gap_m - profile.finger_gap_at_zero_m) / 2, robot.joint_lower[i], robot.joint_upper[i])
    for mimic in robot.mimics:
        if mimic.joint in profile.finger_joints:
            q[robot.joint_names.index(mimic.name)] = (mimic.multiplier * q[robot.joint_names.index(mimic.joint)]
                                                      + mimic.offset)
    return q


def aim_camera(robot: RobotModel, camera: Camera, q: np.ndarray, target_base_m: np.ndarray,
               head_joints: list[str], iterations: int = 10) -> np.ndarray:
    """``q`` with ``head_joints`` moved so ``target_base_m`` (3,) projects to the image centre.

    Gauss-Newton on the target's normalised image coordinates, numeric Jacobian from one batched
    FK call per iteration; joint limits respected.
    """
    if not head_joints:
        return q
    index = [robot.joint_names.index(j) for j in head_joints]
    q = q.copy()
    eps = 1e-4
    for _ in range(iterations):
        batch = np.repeat(q[None], len(index) + 1, axis=0)
        for row, i in enumerate(index):
            batch[row + 1, i] += eps
        T_base_camera = robot.camera_pose(robot.forward_kinematics(batch), camera)
        residuals = []
        for T in T_base_camera:
            p = apply_T(inv_T(T), target_base_m)
            residuals.append(p[:2] / max(p[2], 1e-3))
        residuals = np.array(residuals)
        J = (residuals[1:] - residuals[0]).T / eps  # (2, n_head)
        step = np.linalg.lstsq(J, -residuals[0], rcond=None)[0]
        q[index] = np.clip(q[index] + step, robot.joint_lower[index], robot.joint_upper[index])
        if np.linalg.norm(residuals[0]) < 1e-4:
            break
    return q


@dataclass(frozen=True, eq=False)
class Grasp:
    """How an object sits in the gripper: ``T_gripper_object`` (4, 4) and the finger gap (m)."""

    T_gripper_object: np.ndarray
    gap_m: float


def grasp_for(profile: SynthProfile, surface: Surface, clearance_m: float = 0.0) -> Grasp:
    """The object closed between the fingers along its thinnest axis, extending away from the palm.

    The object's thinnest bounding-box axis goes along the closing axis, its longest remaining
    axis along the approach axis; it sits up to ``finger_length_m`` deep between the fingers.
    ``clearance_m`` > 0 instead holds it that far beyond the grasp point, touching nothing (the
    case of a thin handle with no depth reading inside the fingers, or fingertips hiding the contact).
    """
    lower, upper = surface.vertices.min(axis=0), surface.vertices.max(axis=0)
    extent = upper - lower
    center_object = (lower + upper) / 2
    closing_axis = int(np.argmin(extent))
    others = [a for a in range(3) if a != closing_axis]
    approach_axis = max(others, key=lambda a: extent[a])
    e_c, e_a = np.eye(3)[closing_axis], np.eye(3)[approach_axis]
    g_c = np.asarray(profile.closing_axis_gripper, float)
    g_a = np.asarray(profile.approach_axis_gripper, float)
    g_a = g_a - g_c * (g_a @ g_c)
    g_a /= np.linalg.norm(g_a)
    object_axes = np.stack([e_c, e_a, np.cross(e_c, e_a)], axis=1)
    gripper_axes = np.stack([g_c, g_a, np.cross(g_c, g_a)], axis=1)
    R_gripper_object = gripper_axes @ object_axes.T
    depth = -clearance_m if clearance_m > 0 else min(extent[approach_axis] / 2, profile.finger_length_m)
    center_gripper = np.asarray(profile.grasp_point_gripper_m) + g_a * (extent[approach_axis] / 2 - depth)
    T = np.eye(4)
    T[:3, :3] = R_gripper_object
    T[:3, 3] = center_gripper - R_gripper_object @ center_object
    return Grasp(T, float(extent[closing_axis]))


def stand_camera(template: Camera, robot: RobotModel, profile: SynthProfile, target_base_m: np.ndarray) -> Camera:
    """A camera on a stand (mounted on the root link) looking at ``target_base_m`` from the profile's placement."""
    direction = np.array([
        math.cos(profile.stand_azimuth_rad) * math.cos(profile.stand_elevation_rad),
        math.sin(profile.stand_azimuth_rad) * math.cos(profile.stand_elevation_rad),
        math.sin(profile.stand_elevation_rad),
    ])
    eye = np.asarray(target_base_m) + profile.stand_distance_m * direction
    T_base_camera = look_at(eye, target_base_m)
    return Camera(template.width, template.height, template.K, template.distortion, template.depth_unit_m,
                  robot.root_link, T_base_camera)


def grasp_point_base(robot: RobotModel, profile: SynthProfile, configs: np.ndarray) -> np.ndarray:
    """(N, 3) grasp point in the base frame for joint vectors ``configs`` (N, n)."""
    T_base_gripper = robot.forward_kinematics(configs)[profile.gripper_link]
    return (np.einsum("nij,j->ni", T_base_gripper[:, :3, :3], np.asarray(profile.grasp_point_gripper_m))
            + T_base_gripper[:, :3, 3])
