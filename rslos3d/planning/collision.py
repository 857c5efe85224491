"""Collisions of a configuration: the robot's links with each other, the held object with the links, both with the
known scene (boxes).

Each link's visual mesh (``robot_render.RobotMesh``: the URDF's visual geometry, as pytorch-kinematics keeps it) is
sampled at ``PlanConfig.surface_points_per_link`` points; two links collide where a point of one lies within
``collision_clearance_m`` of the other's surface (Open3D's ``RaycastingScene.compute_distance``, both ways), checked
only where their bounding spheres meet. Pairs never checked: links joined by a fixed joint or by one joint
(adjacent), the gripper's own links (the fingers close on the object), and pairs in contact in nearly every random
configuration (``always_colliding_share``, as MoveIt's Setup Assistant disables them). The held object is a sphere
of ``object_size_m`` at the grasp point; it may touch the gripper's links, and the links it touches in nearly every
random configuration (the wrist behind a large object's grip), no others. A deep overlap that puts no surface
point of either link near the other's surface (a small link wholly inside a large one) is not seen.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import open3d as o3d

from ..errors import InputError
from ..imageio import read_json
from ..robot import RobotModel
from ..robot_render import RobotMesh
from .config import PlanConfig


@dataclass(frozen=True)
class Box:
    """A box of the known scene (a table, a stand): ``T_base_box`` (4, 4) its centre and axes, ``size_m`` (3,)."""

    name: str
    T_base_box: np.ndarray = field(repr=False)
    size_m: np.ndarray

    def distance_m(self, points_base: np.ndarray) -> np.ndarray:
        """(P,) distance of each point (P, 3) to the box (0 inside)."""
        local = (points_base - self.T_base_box[:3, 3]) @ self.T_base_box[:3, :3]
        outside = np.maximum(np.abs(local) - self.size_m / 2, 0.0)
        return np.linalg.norm(outside, axis=1)


def read_scene_boxes(path: str | Path) -> tuple[Box, ...]:
    """Boxes from ``{"boxes": [{"name": ..., "center_m": [x, y, z], "size_m": [sx, sy, sz], "rpy_rad": [r, p, y]
    (optional)}]}`` (base frame); ``InputError`` naming the file and field otherwise."""
    from ..transforms import make_T, rpy_to_R

    data = read_json(path)
    boxes = data.get("boxes") if isinstance(data, dict) else None
    if not isinstance(boxes, list):
        raise InputError(path, "boxes", "a list of boxes ({name, center_m, size_m, rpy_rad?})", json.dumps(data)[:80])
    out = []
    for i, box in enumerate(boxes):
        try:
            centre = np.asarray(box["center_m"], float).reshape(3)
            size = np.asarray(box["size_m"], float).reshape(3)
            rpy = np.asarray(box.get("rpy_rad", [0, 0, 0]), float).reshape(3)
        except (KeyError, TypeError, ValueError, AttributeError):
            raise InputError(path, f"boxes[{i}]", "center_m and size_m as 3 numbers each (metres)",
                             json.dumps(box)[:80]) from None
        if not (np.isfinite(centre).all() and np.isfinite(rpy).all() and (size > 0).all()):
            raise InputError(path, f"boxes[{i}]", "finite numbers and positive sizes", json.dumps(box)[:80])
        out.append(Box(str(box.get("name", f"box {i}")), make_T(rpy_to_R(rpy), centre), size))
    return tuple(out)


@dataclass(frozen=True, eq=False)
class CollisionModel:
    """The robot's links for collision checks (see the module docstring); ``pairs``: (i, j) indices into ``links``
    checked; ``hand``: the links the held object may touch."""

    links: tuple[str, ...]
    points_link: tuple[np.ndarray, ...] = field(repr=False)
    scenes: tuple[o3d.t.geometry.RaycastingScene, ...] = field(repr=False)
    centres_link: np.ndarray = field(repr=False)
    radii_m: np.ndarray = field(repr=False)
    pairs: tuple[tuple[int, int], ...]
    hand: frozenset[int]
    clearance_m: float

    def check(self, T_base_link: dict[str, np.ndarray], held: tuple[np.ndarray, float] | None = None,
              boxes: Sequence[Box] = ()) -> str | None:
        """Why the configuration (``T_base_link``: (4, 4) per link) collides, or None. ``held``: the object's centre
        (3,) in the base frame and its radius, m."""
        T = [np.asarray(T_base_link[link]) for link in self.links]
        centres = np.stack([t[:3, :3] @ c + t[:3, 3] for t, c in zip(T, self.centres_link)])
        for i, j in self.pairs:
            if np.linalg.norm(centres[i] - centres[j]) > self.radii_m[i] + self.radii_m[j] + self.clearance_m:
                continue
            if self._touch(T, i, j) or self._touch(T, j, i):
                return f"self-collision: {self.links[i]} and {self.links[j]}"
        if held is not None:
            centre, radius = held
            for i in range(len(self.links)):
                if i in self.hand or not self._held_touches(T, centres, i, centre, radius):
                    continue
                return f"the held object hits {self.links[i]}"
        for box in boxes:
            for i, t in enumerate(T):
                points = self.points_link[i] @ t[:3, :3].T + t[:3, 3]
                if (box.distance_m(points) < self.clearance_m).any():
                    return f"{self.links[i]} hits {box.name}"
            if held is not None and box.distance_m(np.asarray(held[0])[None])[0] < held[1]:
                return f"the held object hits {box.name}"
        return None

    def _held_touches(self, T: list[np.ndarray], centres: np.ndarray, i: int, centre: np.ndarray,
                      radius: float) -> bool:
        """Whether the held object's sphere (``centre`` (3,) base frame, ``radius`` m) reaches link i's surface."""
        if np.linalg.norm(centres[i] - centre) > self.radii_m[i] + radius:
            return False
        local = (np.asarray(centre) - T[i][:3, 3]) @ T[i][:3, :3]
        distance = self.scenes[i].compute_distance(o3d.core.Tensor(local[None].astype(np.float32))).numpy()
        return bool(distance[0] < radius)

    def _touch(self, T: list[np.ndarray], i: int, j: int) -> bool:
        """Whether a surface point of link i lies within the clearance of link j's surface."""
        T_j_i = np.linalg.inv(T[j]) @ T[i]
        points = (self.points_link[i] @ T_j_i[:3, :3].T + T_j_i[:3, 3]).astype(np.float32)
        near = np.linalg.norm(points - self.centres_link[j], axis=1) <= self.radii_m[j] + self.clearance_m
        if not near.any():
            return False
        distance = self.scenes[j].compute_distance(o3d.core.Tensor(points[near])).numpy()
        return bool((distance < self.clearance_m).any())


def collision_model(robot: RobotModel, mesh: RobotMesh, gripper_link: str, config: PlanConfig,
                    sample: np.ndarray, held_gripper_m: np.ndarray | None = None) -> CollisionModel:
    """The links of ``mesh`` ready for checks; ``sample``: random configurations (B, n) that find the pairs always in
    contact (``config.collision_samples`` of them are used), and the links the held object (its centre
    ``held_gripper_m`` (3,) in the gripper frame, ``object_size_m`` across) touches in nearly all of them (the wrist
    behind a large object's grip): those it may touch, as the gripper's own links."""
    import trimesh

    rng = np.random.default_rng(config.seed)
    links, points, scenes, centres, radii = [], [], [], [], []
    for index, link in enumerate(mesh.links):
        faces = mesh.triangles[mesh.triangle_link == index]
        if not len(faces):
            continue
        used, local = np.unique(faces, return_inverse=True)
        vertices = mesh.vertices_link[used].astype(np.float64)
        part = trimesh.Trimesh(vertices, local.reshape(faces.shape), process=False)
        surface, _ = trimesh.sample.sample_surface(part, config.surface_points_per_link,
                                                   seed=int(rng.integers(1 << 30)))
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                            o3d.core.Tensor(local.reshape(faces.shape).astype(np.uint32)))
        centre = vertices.mean(axis=0)
        links.append(link)
        points.append(np.asarray(surface, np.float64))
        scenes.append(scene)
        centres.append(centre)
        radii.append(float(np.linalg.norm(vertices - centre, axis=1).max()))
    hand = {i for i, link in enumerate(links) if link == gripper_link or link in robot.descendants(gripper_link)}
    bodies = _rigid_bodies(robot)
    adjacent = _adjacent_bodies(robot, bodies)
    candidates = []
    for i in range(len(links)):
        for j in range(i + 1, len(links)):
            a, b = bodies[links[i]], bodies[links[j]]
            if a == b or (a, b) in adjacent or (b, a) in adjacent or (i in hand and j in hand):
                continue
            candidates.append((i, j))
    model = CollisionModel(tuple(links), tuple(points), tuple(scenes), np.array(centres), np.array(radii),
                           tuple(candidates), frozenset(hand), config.collision_clearance_m)
    # Pairs in contact in nearly every random configuration (a link's cover on its neighbour's flange): never checked.
    counts = dict.fromkeys(candidates, 0)
    configurations = sample[: config.collision_samples]
    T_all = robot.forward_kinematics(configurations)
    for b in range(len(configurations)):
        T = [T_all[link][b] for link in links]
        for i, j in candidates:
            if model._touch(T, i, j) or model._touch(T, j, i):
                counts[(i, j)] += 1
    kept = tuple(p for p in candidates if counts[p] < config.always_colliding_share * len(configurations))
    hand = set(model.hand)
    if held_gripper_m is not None:
        touches = np.zeros(len(links))
        for b in range(len(configurations)):
            T = [T_all[link][b] for link in links]
            centres = np.stack([t[:3, :3] @ c + t[:3, 3] for t, c in zip(T, model.centres_link)])
            G = T_all[gripper_link][b]
            centre = G[:3, :3] @ held_gripper_m + G[:3, 3]
            for i in range(len(links)):
                touches[i] += model._held_touches(T, centres, i, centre, config.object_size_m / 2)
        hand |= {i for i in range(len(links)) if touches[i] >= config.always_colliding_share * len(configurations)}
    return CollisionModel(model.links, model.points_link, model.scenes, model.centres_link, model.radii_m, kept,
                          frozenset(hand), model.clearance_m)


def _rigid_bodies(robot: RobotModel) -> dict[str, int]:
    """Each link's rigid body: links joined by fixed joints share one (an index)."""
    parents = robot._parents  # child link -> parent link, every joint
    fixed = {j.find("child").get("link") for j in robot._xml.findall("joint")
             if j.get("type") == "fixed" and j.find("child") is not None}
    body: dict[str, int] = {}

    def root_of(link: str) -> str:
        while link in fixed and link in parents:
            link = parents[link]
        return link

    roots: dict[str, int] = {}
    for link in robot.link_names:
        body[link] = roots.setdefault(root_of(link), len(roots))
    return body


def _adjacent_bodies(robot: RobotModel, bodies: dict[str, int]) -> set[tuple[int, int]]:
    """Bodies joined by one movable joint."""
    return {(bodies[parent], bodies[child]) for child, parent in robot._parents.items()
            if child in bodies and parent in bodies}
