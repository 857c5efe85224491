"""``PlanRobot``: the robot, camera and gripper a plan is for; joint sampling, batched view geometry from FK and the
view IK.

A view is fixed by two things (frames named as in ``transforms``): where the held object's centre lies in the camera
(``object_camera_m``, (3,) m) and from which direction the camera sees it in the gripper's frame
(``direction_gripper``, (3,) unit, from the object towards the camera). The roll about that direction is free, so a
view is a 5-D target: a 5-DOF arm (the demo robot's) reaches views as a 7-DOF one does. The IK is damped least
squares on that 5-D residual with a numeric Jacobian from batched FK (pytorch-kinematics), over every joint that
moves the gripper or the camera (a head camera's pan and tilt included), within the joint limits.
pytorch-kinematics' own ``PseudoInverseIK`` solves 6-D pose targets of one serial chain: it neither leaves the roll
free nor moves a camera that shares joints with the arm (the demo robot's torso lift).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..robot import RobotModel
from ..transforms import inv_T
from .config import PlanConfig


@dataclass(frozen=True, eq=False)
class Views:
    """The view geometry of a batch of configurations (B,): ``object_camera_m`` (B, 3), ``direction_gripper``
    (B, 3) unit, ``T_base_gripper`` / ``T_base_camera`` (B, 4, 4), ``T_base_link`` per link (B, 4, 4)."""

    object_camera_m: np.ndarray
    direction_gripper: np.ndarray
    T_base_gripper: np.ndarray
    T_base_camera: np.ndarray
    T_base_link: dict[str, np.ndarray]

    @property
    def distance_m(self) -> np.ndarray:
        return np.linalg.norm(self.object_camera_m, axis=1)


@dataclass(frozen=True, eq=False)
class PlanRobot:
    """What the planner moves and sees.

    ``moving``: the joints the planner sets (every joint above the gripper link and the camera's mount link), in
    ``robot.joint_names`` order; the others (fingers) hold ``fixed``. ``grasp_point_gripper_m`` (3,): the held
    object's centre in the gripper frame.
    """

    robot: RobotModel
    camera: Camera
    gripper_link: str
    grasp_point_gripper_m: np.ndarray
    moving: tuple[str, ...]
    head: tuple[str, ...]
    """The moving joints that move the camera alone (a head's pan and tilt): ``sample`` aims them at the object."""
    fixed: np.ndarray = field(repr=False)
    lower: np.ndarray = field(repr=False)
    upper: np.ndarray = field(repr=False)

    @classmethod
    def of(cls, robot: RobotModel, camera: Camera, gripper_link: str, grasp_point_gripper_m: np.ndarray,
           fixed: dict[str, float] | None = None) -> PlanRobot:
        if gripper_link not in robot.link_names:
            raise InputError(robot.urdf_path, "gripper link", f"a link of {robot.urdf_path.name}", gripper_link)
        robot.camera_pose(robot.forward_kinematics(robot.joint_vector({})), camera)  # its mount link exists
        arm = robot.moving_joints_above(gripper_link)
        head = robot.moving_joints_above(camera.mount_link)
        if camera.mount_link == gripper_link or camera.mount_link in robot.descendants(gripper_link):
            raise InputError(camera.source, "mount.link", "a camera that does not ride on the gripper (a plan "
                             "moves the object in front of the camera)", camera.mount_link)
        mimic = {m.name for m in robot.mimics}
        moving = tuple(j for j in robot.joint_names if (j in arm or j in head) and j not in mimic)
        if not any(j in arm for j in moving):
            raise InputError(robot.urdf_path, "joints", f"movable joints between the root and {gripper_link}", "none")
        lower, upper = robot.joint_lower.copy(), robot.joint_upper.copy()
        lower[~np.isfinite(lower)], upper[~np.isfinite(upper)] = -np.pi, np.pi  # continuous joints: one turn
        head_only = tuple(j for j in moving if j in head and j not in arm)
        return cls(robot, camera, gripper_link, np.asarray(grasp_point_gripper_m, float), moving, head_only,
                   robot.joint_vector(fixed or {}), lower, upper)

    @cached_property
    def index(self) -> np.ndarray:
        """Indices of ``moving`` in ``robot.joint_names``."""
        return np.array([self.robot.joint_names.index(j) for j in self.moving])

    def full(self, q_moving: np.ndarray) -> np.ndarray:
        """(B, n) joint vectors: ``fixed`` with the moving joints set from ``q_moving`` (B, m); mimics follow."""
        q = np.repeat(self.fixed[None], len(q_moving), axis=0)
        q[:, self.index] = q_moving
        for mimic in self.robot.mimics:
            master = self.robot.joint_names.index(mimic.joint)
            q[:, self.robot.joint_names.index(mimic.name)] = mimic.multiplier * q[:, master] + mimic.offset
        return q

    def sample(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """(count, n) configurations with the moving joints uniform within their limits; a head (``head``) is then
        turned to look at the object (``aim``), as a robot showing an object to its head camera does."""
        index = self.index
        q = self.full(rng.uniform(self.lower[index], self.upper[index], (count, len(index))))
        return self.aim(q) if self.head else q

    def aim(self, q: np.ndarray, iterations: int = 8) -> np.ndarray:
        """``q`` (B, n) with the ``head`` joints moved (Gauss-Newton, within limits) so the object's centre projects
        to the image centre."""
        index = np.array([self.robot.joint_names.index(j) for j in self.head])
        q = q.copy()
        h, eps = len(index), 1e-5
        for _ in range(iterations):
            batch = np.repeat(q[:, None], h + 1, axis=1)
            batch[:, 1:][:, np.arange(h), index] += eps
            p = self.views(batch.reshape(-1, q.shape[1])).object_camera_m.reshape(len(q), h + 1, 3)
            xy = p[..., :2] / np.maximum(p[..., 2:], 1e-3)  # (B, h + 1, 2) normalised image coordinates
            J = np.transpose((xy[:, 1:] - xy[:, :1]) / eps, (0, 2, 1))  # (B, 2, h)
            step = -np.einsum("bij,bj->bi", np.linalg.pinv(J), xy[:, 0])
            q[:, index] = np.clip(q[:, index] + np.clip(step, -0.5, 0.5), self.lower[index], self.upper[index])
        return q

    def views(self, q: np.ndarray) -> Views:
        """The view geometry of configurations ``q`` (B, n), one batched FK."""
        T = self.robot.forward_kinematics(np.atleast_2d(q))
        T_base_gripper = T[self.gripper_link]
        T_base_camera = self.robot.camera_pose(T, self.camera)
        centre_base = T_base_gripper[:, :3, :3] @ self.grasp_point_gripper_m + T_base_gripper[:, :3, 3]
        T_camera_base = inv_T(T_base_camera)
        object_camera = np.einsum("bij,bj->bi", T_camera_base[:, :3, :3], centre_base) + T_camera_base[:, :3, 3]
        towards_camera = T_base_camera[:, :3, 3] - centre_base
        towards_camera /= np.maximum(np.linalg.norm(towards_camera, axis=1, keepdims=True), 1e-9)
        direction = np.einsum("bji,bj->bi", T_base_gripper[:, :3, :3], towards_camera)
        return Views(object_camera, direction, T_base_gripper, T_base_camera, T)

    def solve(self, seeds: np.ndarray, object_camera_m: np.ndarray, direction_gripper: np.ndarray,
              config: PlanConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The view IK for B targets from B seed configurations (B, n): (configurations (B, n), position errors (B,)
        m, direction errors (B,) deg). Damped least squares on [object position in the camera - target (m), viewing
        direction in the gripper - target (unit vector)], numeric Jacobian (one batched FK per iteration), every
        step clipped to the joint limits; a target not reached within the tolerances is tried again from its seed
        moved at random (``PlanConfig.ik_restarts`` times, seeded), the best solution kept."""
        q, position, direction = self._descend(seeds, object_camera_m, direction_gripper, config)
        rng = np.random.default_rng(config.seed)
        index = self.index
        for _ in range(config.ik_restarts):
            missed = np.flatnonzero((position > config.ik_position_tolerance_m) |
                                    (direction > config.ik_direction_tolerance_deg))
            if not len(missed):
                break
            moved = seeds[missed].copy()
            moved[:, index] = np.clip(moved[:, index] + rng.normal(0.0, 0.5, (len(missed), len(index))),
                                      self.lower[index], self.upper[index])
            q2, position2, direction2 = self._descend(moved, object_camera_m[missed], direction_gripper[missed], config)
            better = position2 + 0.001 * direction2 < position[missed] + 0.001 * direction[missed]
            q[missed[better]], position[missed[better]], direction[missed[better]] = (q2[better], position2[better],
                                                                                     direction2[better])
        return q, position, direction

    def _descend(self, seeds: np.ndarray, object_camera_m: np.ndarray, direction_gripper: np.ndarray,
                 config: PlanConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        index = self.index
        q = seeds[:, index].astype(float).copy()
        lower, upper = self.lower[index], self.upper[index]
        m = len(index)
        eps = 1e-5
        target = np.concatenate([object_camera_m, direction_gripper], axis=1)  # (B, 6)
        for _ in range(config.ik_iterations):
            batch = np.repeat(q[:, None], m + 1, axis=1)  # (B, m + 1, m): q, then each joint nudged
            batch[:, 1:][:, np.arange(m), np.arange(m)] += eps
            views = self.views(self.full(batch.reshape(-1, m)))
            f = np.concatenate([views.object_camera_m, views.direction_gripper], axis=1).reshape(len(q), m + 1, 6)
            residual = target - f[:, 0]  # (B, 6)
            J = np.transpose((f[:, 1:] - f[:, :1]) / eps, (0, 2, 1))  # (B, 6, m)
            # Levenberg-Marquardt-like: the damping falls with the residual (Gauss-Newton's speed near the target).
            damping = config.ik_damping * np.minimum(1.0, np.linalg.norm(residual, axis=1) / 0.01)
            JJt = J @ np.transpose(J, (0, 2, 1)) + (damping ** 2 + 1e-10)[:, None, None] * np.eye(6)
            step = np.einsum("bji,bj->bi", J, np.linalg.solve(JJt, residual[..., None])[..., 0])
            longest = np.abs(step).max(axis=1, keepdims=True)
            step *= np.minimum(1.0, 0.3 / np.maximum(longest, 1e-12))  # at most 0.3 rad (or m) a step
            q = np.clip(q + step, lower, upper)
        reached = self.views(self.full(q))
        position_error = np.linalg.norm(reached.object_camera_m - object_camera_m, axis=1)
        cosine = np.clip(np.sum(reached.direction_gripper * direction_gripper, axis=1), -1.0, 1.0)
        return self.full(q), position_error, np.degrees(np.arccos(cosine))
