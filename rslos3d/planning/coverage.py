"""How much of an object's surface a set of views observes, and the next best views.

A surface point (gripper frame) is observed from a view when it faces the camera (its normal within
``PlanConfig.max_incidence_deg`` of the direction to the camera), projects into the image, is the first surface the
camera's ray meets (the surface's own ray casting scene) and no link of the robot lies before it (the robot's
meshes rendered at ``score_width_px``). An output's object is known by its fused model (``OUT/clouds``); what no
view saw of it is not in the model, so the surface counted is the model's convex hull, which closes over every
side nobody has seen (the grasped part too); the next best views are chosen by how much better they see it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import open3d as o3d

from ..robot_render import render_robot
from ..transforms import inv_T
from .kinematics import Views
from .planner import Dropped, Plan, PlannedView, Planner, fibonacci_sphere, order_for_path, reach_directions
from .views import scoring_camera


def hull_surface(points_gripper_m: np.ndarray, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray,
                                                                                      o3d.t.geometry.RaycastingScene]:
    """``count`` points (P, 3) and outward normals on the convex hull of ``points_gripper_m``, and the hull's ray
    casting scene."""
    import trimesh

    hull = trimesh.PointCloud(np.asarray(points_gripper_m, float)).convex_hull
    return surface_samples(np.asarray(hull.vertices), np.asarray(hull.faces), count, seed)


def surface_samples(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0
                    ) -> tuple[np.ndarray, np.ndarray, o3d.t.geometry.RaycastingScene]:
    """``count`` points and their faces' normals on a triangle mesh (gripper frame), with its ray casting scene."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    points, face = trimesh.sample.sample_surface_even(mesh, count, seed=seed)
    if len(points) < count // 2:  # a mesh too thin for even sampling
        points, face = trimesh.sample.sample_surface(mesh, count, seed=seed)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(faces, np.uint32)))
    return np.asarray(points), np.asarray(mesh.face_normals[face]), scene


def observed_by(planner: Planner, views: Views, points: np.ndarray, normals: np.ndarray,
                scene: o3d.t.geometry.RaycastingScene) -> np.ndarray:
    """(B, P) bool: which surface points (P, 3) each view of ``views`` observes (the module docstring)."""
    return incidence_by(planner, views, points, normals, scene) > np.cos(np.radians(planner.config.max_incidence_deg))


def incidence_by(planner: Planner, views: Views, points: np.ndarray, normals: np.ndarray,
                 scene: o3d.t.geometry.RaycastingScene) -> np.ndarray:
    """(B, P) float: the cosine of the angle between each surface point's normal and the direction to the camera of
    each view, where the view observes the point (``observed_by``); 0 where it does not."""
    config = planner.config
    camera = planner.robot.camera
    low = scoring_camera(camera, config)
    cos_max = np.cos(np.radians(config.max_incidence_deg))
    seen = np.zeros((len(views.object_camera_m), len(points)))
    for b in range(len(seen)):
        T_gripper_camera = inv_T(views.T_base_gripper[b]) @ views.T_base_camera[b]
        eye = T_gripper_camera[:3, 3]
        towards = eye - points
        distance = np.linalg.norm(towards, axis=1)
        cosine = np.sum(normals * towards, axis=1) / np.maximum(distance, 1e-9)
        facing = cosine > cos_max
        p = (points - eye) @ T_gripper_camera[:3, :3]  # camera frame
        z = np.maximum(p[:, 2], 1e-6)
        u = low.K[0, 0] * p[:, 0] / z + low.K[0, 2]
        v = low.K[1, 1] * p[:, 1] / z + low.K[1, 2]
        inside = facing & (p[:, 2] > 0) & (u >= 0) & (v >= 0) & (u < low.width) & (v < low.height)
        if not inside.any():
            continue
        index = np.flatnonzero(inside)
        rays = np.concatenate([np.repeat(eye[None], len(index), 0), -towards[index] / distance[index, None]], axis=1)
        hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy()
        first = hit >= distance[index] - 0.002
        if planner.mesh is not None:
            vv, uu = v[index].astype(int), u[index].astype(int)
            box = (int(vv.min()), int(vv.max()) + 1, int(uu.min()), int(uu.max()) + 1)
            render = render_robot(planner.mesh, {k: t[b] for k, t in views.T_base_link.items()},
                                  views.T_base_camera[b], low, within=box)
            robot_depth = render.depth_m[vv, uu]
            first &= ~(np.isfinite(robot_depth) & (robot_depth < z[index] - 0.01))
        seen[b, index[first]] = cosine[index[first]]
    return seen


def next_best_views(planner: Planner, recorded: np.ndarray, points: np.ndarray, normals: np.ndarray,
                    scene: o3d.t.geometry.RaycastingScene, count: int) -> Plan:
    """The ``count`` views that add the most to how well the surface (``points``, ``normals``, gripper frame) is
    observed, after the ``recorded`` configurations (F, n): among the feasible samples and the views the IK reaches
    for directions facing the unobserved points, chosen greedily, ordered for a short path.

    A view's gain: the points it observes that no view did, plus ``nbv_incidence_weight`` times the sum of how much
    better it sees each point (the gain in its best incidence cosine, ``incidence_by``: the hull's faces over what
    nobody saw are seen at grazing angles from many views), so the choice never stops short of ``count``.
    ``Plan.coverage``: the observed share (points observed within ``max_incidence_deg``) before and after; each
    view's ``new_surface_share``: the points it observes first."""
    import time

    start = time.perf_counter()
    config = planner.config
    rng = np.random.default_rng(config.seed)
    cos_max = np.cos(np.radians(config.max_incidence_deg))
    best = incidence_by(planner, planner.robot.views(recorded), points, normals, scene).max(axis=0) \
        if len(recorded) else np.zeros(len(points))
    before = best > cos_max
    pool, dropped, feasible = candidate_views(planner, rng, unseen_directions(normals[best < 0.5],
                                                                              config.targets_per_view * count))
    incidence = incidence_by(planner, planner.robot.views(np.stack([v.joints for v in pool])), points, normals,
                             scene) if pool else np.zeros((0, len(points)))
    chosen: list[PlannedView] = []
    for _ in range(min(count, len(pool))):
        newly = ((incidence > cos_max) & (best <= cos_max)).sum(axis=1)
        gain = newly + config.nbv_incidence_weight * np.maximum(incidence - best, 0.0).sum(axis=1)
        pick = int(gain.argmax())
        new = (incidence[pick] > cos_max) & (best <= cos_max)
        chosen.append(replace(pool[pick], new_surface_share=float(new.mean())))
        best = np.maximum(best, incidence[pick])
        incidence[pick] = 0.0
    ordered = planner.free_order(order_for_path(chosen))
    coverage = {"points": len(points), "observed_before": round(float(before.mean()), 4),
                "observed_after": round(float((best > cos_max).mean()), 4)}
    return Plan(tuple(ordered), tuple(dropped), planner.path(ordered), feasible, time.perf_counter() - start, coverage)


def candidate_views(planner: Planner, rng: np.random.Generator, directions: np.ndarray | None = None
                    ) -> tuple[list[PlannedView], list[Dropped], int]:
    """Every usable view the planner finds: the feasible samples and the IK's views of requested ``directions``
    (gripper frame; default ``targets_per_view * views`` spread evenly); the directions dropped; how many samples
    were feasible."""
    config = planner.config
    q, views, qualities = planner.feasible(rng)
    pool = [PlannedView(q[b], views.T_base_gripper[b], views.T_base_camera[b], views.object_camera_m[b],
                        views.direction_gripper[b], qualities[b]) for b in range(len(q))]
    dropped: list[Dropped] = []
    if len(q):
        if directions is None or not len(directions):
            directions = fibonacci_sphere(config.targets_per_view * config.views)
        reached, dropped = reach_directions(planner, q, views, directions)
        pool = reached + pool
    return pool, dropped, len(q)


def unseen_directions(normals: np.ndarray, count: int) -> np.ndarray:
    """Up to ``count`` directions to look from at the unobserved surface: its points' outward normals (P, 3), the
    most common first, then each time the one furthest from those taken (farthest-point sampling on the sphere)."""
    if not len(normals):
        return np.zeros((0, 3))
    unit = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    density = (unit @ unit.T > np.cos(np.radians(30))).sum(axis=1)
    chosen = [int(density.argmax())]
    nearest = unit @ unit[chosen[0]]
    while len(chosen) < min(count, len(unit)):
        best = int(nearest.argmin())
        if nearest[best] > np.cos(np.radians(10)):  # every unobserved normal within 10 deg of one taken
            break
        chosen.append(best)
        nearest = np.maximum(nearest, unit @ unit[best])
    return unit[chosen]
