"""Triangle meshes ray cast into a camera (Open3D ``RaycastingScene``): z-depth and the triangle hit per pixel.

A scene is built once in some frame (a robot's meshes posed in the camera frame, an object model
in the gripper frame); each render turns the camera's pixel rays into that frame, so one scene
serves every camera pose. Rays are cast only inside the image box the mesh can cover, optionally
cut to a box the caller cares about (the held object's region), which is what keeps renders cheap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from .camera import Camera
from .geometry import pixel_rays, project

#: An image box ``(v0, v1, u0, u1)``: rows v0..v1-1 and columns u0..u1-1.
Box = tuple[int, int, int, int]

BOX_MARGIN_PX = 2
"""The image box rays are cast in is the projected vertices' bounding box grown by this (rounding, distortion)."""


@dataclass(frozen=True, eq=False)
class MeshRender:
    """depth_m: (H, W) float32 z-depth of the first surface hit, NaN where none; triangle: (H, W) int64 index
    of that triangle (-1 where none); box: the (v0, v1, u0, u1) rays were cast in (nothing is hit outside)."""

    depth_m: np.ndarray
    triangle: np.ndarray
    box: Box

    @property
    def mask(self) -> np.ndarray:
        return self.triangle >= 0


def mesh_scene(vertices: np.ndarray, triangles: np.ndarray, threads: int = 0) -> o3d.t.geometry.RaycastingScene:
    """An Open3D ray casting scene of the mesh ``vertices`` (V, 3) m, ``triangles`` (T, 3): for rays and closest
    points."""
    scene = o3d.t.geometry.RaycastingScene(nthreads=threads)
    scene.add_triangles(o3d.core.Tensor.from_numpy(np.ascontiguousarray(vertices, np.float32)),
                        o3d.core.Tensor.from_numpy(np.ascontiguousarray(triangles, np.uint32)))
    return scene


def cast_mesh(scene: o3d.t.geometry.RaycastingScene, vertices_scene: np.ndarray, T_scene_camera: np.ndarray,
              camera: Camera, threads: int = 0, within: Box | None = None) -> MeshRender:
    """Renders a ``mesh_scene`` (its vertices ``vertices_scene`` (V, 3) in the scene's frame) into ``camera`` placed
    at ``T_scene_camera`` (4, 4) in that frame; ``within``: cast only inside this box (the rest is not hit)."""
    T = np.asarray(T_scene_camera, dtype=np.float64)
    R_camera_scene = T[:3, :3].T.astype(np.float32)
    vertices_camera = (np.asarray(vertices_scene, np.float32) - T[:3, 3].astype(np.float32)) @ R_camera_scene.T
    box = image_box(vertices_camera, camera)  # rays only where the mesh can be
    if within is not None:
        box = intersect_boxes(box, within)
    v0, v1, u0, u1 = box
    depth = np.full((camera.height, camera.width), np.nan, np.float32)
    triangle = np.full((camera.height, camera.width), -1, np.int64)
    if v1 > v0 and u1 > u0:
        depth[v0:v1, u0:u1], triangle[v0:v1, u0:u1] = cast_box(scene, T, camera, box, threads)
    return MeshRender(depth, triangle, box)


def cast_box(scene: o3d.t.geometry.RaycastingScene, T_scene_camera: np.ndarray, camera: Camera, box: Box,
             threads: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The rays of the pixels in ``box`` (non-empty) cast into ``scene`` from ``camera`` at ``T_scene_camera``
    (4, 4): z-depth (v1 - v0, u1 - u0) float32 m (NaN: no hit) and the triangle hit (int64, -1: none)."""
    v0, v1, u0, u1 = box
    T = np.asarray(T_scene_camera, dtype=np.float64)
    # Directions turned into the scene's frame keep their length: t stays the camera's z-depth (rays have z = 1).
    directions = pixel_rays(camera)[v0:v1, u0:u1] @ T[:3, :3].T.astype(np.float32)
    origins = np.broadcast_to(T[:3, 3].astype(np.float32), directions.shape)
    rays = np.concatenate([origins, directions], axis=-1)
    result = scene.cast_rays(o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays)), nthreads=threads)
    t_hit = result["t_hit"].numpy()
    hit = np.isfinite(t_hit)
    return (np.where(hit, t_hit, np.nan).astype(np.float32, copy=False),
            np.where(hit, result["primitive_ids"].numpy().astype(np.int64), -1))


def image_box(vertices_camera: np.ndarray, camera: Camera) -> Box:
    """(v0, v1, u0, u1): the pixel rows and columns a mesh with vertices (V, 3) in the camera frame can cover; the
    whole image when a vertex is at or behind the camera plane (its projection bounds nothing)."""
    full = (0, camera.height, 0, camera.width)
    if len(vertices_camera) == 0:
        return (0, 0, 0, 0)
    if vertices_camera[:, 2].min() <= 0.01:
        return full
    uv, _ = project(vertices_camera, camera)
    lo, hi = np.floor(uv.min(axis=0)) - BOX_MARGIN_PX, np.ceil(uv.max(axis=0)) + BOX_MARGIN_PX + 1
    if camera.has_distortion and (np.any(lo < -camera.width) or np.any(hi > 2 * camera.width)):
        return full  # far outside the view a distortion model folds back: no bound
    u0, v0 = np.clip(lo, 0, [camera.width, camera.height]).astype(int)
    u1, v1 = np.clip(hi, 0, [camera.width, camera.height]).astype(int)
    return int(v0), int(v1), int(u0), int(u1)


def intersect_boxes(a: Box, b: Box) -> Box:
    """The common part of two boxes (empty boxes have v1 <= v0 or u1 <= u0)."""
    v0, u0 = max(a[0], b[0]), max(a[2], b[2])
    return v0, max(v0, min(a[1], b[1])), u0, max(u0, min(a[3], b[3]))


def union_box(a: Box, b: Box) -> Box:
    """The smallest box holding both (an empty box adds nothing)."""
    if a[1] <= a[0] or a[3] <= a[2]:
        return b
    if b[1] <= b[0] or b[3] <= b[2]:
        return a
    return min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3])


def grow_box(box: Box, margin_px: int, camera: Camera) -> Box:
    """``box`` grown by ``margin_px`` on every side, clipped to the image (an empty box stays empty)."""
    v0, v1, u0, u1 = box
    if v1 <= v0 or u1 <= u0:
        return box
    return (max(v0 - margin_px, 0), min(v1 + margin_px, camera.height),
            max(u0 - margin_px, 0), min(u1 + margin_px, camera.width))


def mask_box(mask: np.ndarray) -> Box:
    """The bounding box of a (H, W) bool mask's pixels; (0, 0, 0, 0) when it has none."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return (0, 0, 0, 0)
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
