"""Stage: the robot's visual meshes rendered at FK into a camera (Open3D ray casting): z-depth and link per pixel.

Used to subtract the arm by its model (``collect --arm-mask model``, for comparison with the
SRN) and, later, to compare model and measurement in the calibration check. The meshes are
concatenated once per robot (``RobotMesh``); each frame only moves their vertices by
``T_camera_link`` and casts one ray per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import open3d as o3d

from .camera import Camera
from .geometry import pixel_rays, project
from .robot import RobotModel
from .transforms import inv_T


@dataclass(frozen=True, eq=False)
class RobotMesh:
    """Every visual mesh of a robot in its link's frame, concatenated.

    vertices_link: (V, 3) float32 m, each in the frame of link ``links[vertex_link[i]]``;
    triangles: (T, 3) uint32; triangle_link: (T,) index into ``links``.
    """

    links: tuple[str, ...]
    vertices_link: np.ndarray
    vertex_link: np.ndarray
    triangles: np.ndarray

    @cached_property
    def triangle_link(self) -> np.ndarray:
        return self.vertex_link[self.triangles[:, 0]]


def robot_mesh(robot: RobotModel) -> RobotMesh | None:
    """The robot's visual meshes as one ``RobotMesh``; None when the URDF has no visual geometry."""
    visuals = robot.visual_meshes
    if not visuals:
        return None
    links = tuple(sorted({v.link for v in visuals}, key=robot.link_names.index))
    vertices, owners, triangles, offset = [], [], [], 0
    for visual in visuals:
        vertices.append(np.asarray(visual.mesh.vertices, np.float32))
        owners.append(np.full(len(visual.mesh.vertices), links.index(visual.link), np.int32))
        triangles.append(np.asarray(visual.mesh.faces, np.uint32) + offset)
        offset += len(visual.mesh.vertices)
    return RobotMesh(links, np.concatenate(vertices), np.concatenate(owners), np.concatenate(triangles))


@dataclass(frozen=True, eq=False)
class RobotRender:
    """depth_m: (H, W) float32 z-depth of the robot's surface, NaN where no link is hit; link: (H, W) int32
    index into ``RobotMesh.links`` (-1 = none)."""

    depth_m: np.ndarray
    link: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        return self.link >= 0


def posed_vertices(mesh: RobotMesh, T_frame_link: dict[str, np.ndarray]) -> np.ndarray:
    """(V, 3) float32: the mesh's vertices in the frame ``T_frame_link`` ((4, 4) per link of ``mesh.links``) maps into."""
    T = np.stack([T_frame_link[link] for link in mesh.links]).astype(np.float32)
    return np.einsum("vij,vj->vi", T[mesh.vertex_link, :3, :3], mesh.vertices_link) + T[mesh.vertex_link, :3, 3]


def mesh_scene(mesh: RobotMesh, vertices: np.ndarray, threads: int = 0) -> o3d.t.geometry.RaycastingScene:
    """An Open3D ray casting scene of the mesh at ``vertices`` (V, 3): for casting rays and closest points."""
    scene = o3d.t.geometry.RaycastingScene(nthreads=threads)
    scene.add_triangles(o3d.core.Tensor.from_numpy(np.ascontiguousarray(vertices, np.float32)),
                        o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.triangles)))
    return scene


def render_robot(mesh: RobotMesh, T_base_link: dict[str, np.ndarray], T_base_camera: np.ndarray, camera: Camera,
                 threads: int = 0) -> RobotRender:
    """Ray casts ``mesh`` posed by FK (``T_base_link`` (4, 4) per link) into ``camera`` at ``T_base_camera``."""
    T_camera_base = inv_T(T_base_camera)
    vertices = posed_vertices(mesh, {link: T_camera_base @ T_base_link[link] for link in mesh.links})
    return cast_robot(mesh, mesh_scene(mesh, vertices, threads), vertices, np.eye(4), camera, threads)


def cast_robot(mesh: RobotMesh, scene: o3d.t.geometry.RaycastingScene, vertices_scene: np.ndarray,
               T_scene_camera: np.ndarray, camera: Camera, threads: int = 0) -> RobotRender:
    """Renders a ``mesh_scene`` (vertices ``vertices_scene`` (V, 3) in the scene's frame) into ``camera`` placed at
    ``T_scene_camera`` (4, 4) in that frame: a scene built once serves every camera pose tried."""
    T = np.asarray(T_scene_camera, dtype=np.float64)
    R_camera_scene = T[:3, :3].T.astype(np.float32)
    vertices_camera = (vertices_scene - T[:3, 3].astype(np.float32)) @ R_camera_scene.T
    v0, v1, u0, u1 = _image_box(vertices_camera, camera)  # rays only where the model can be
    directions = pixel_rays(camera)[v0:v1, u0:u1]
    depth = np.full((camera.height, camera.width), np.nan, np.float32)
    link = np.full((camera.height, camera.width), -1, np.int32)
    if directions.size == 0:
        return RobotRender(depth, link)
    # Directions turned into the scene's frame keep their length: t stays the camera's z-depth (rays have z = 1).
    directions = directions @ T[:3, :3].T.astype(np.float32)
    origins = np.broadcast_to(T[:3, 3].astype(np.float32), directions.shape)
    rays = np.concatenate([origins, directions], axis=-1)
    result = scene.cast_rays(o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays)), nthreads=threads)
    t_hit = result["t_hit"].numpy()
    hit = np.isfinite(t_hit)
    box_link = np.full(t_hit.shape, -1, np.int32)
    box_link[hit] = mesh.triangle_link[result["primitive_ids"].numpy()[hit]]
    depth[v0:v1, u0:u1] = np.where(hit, t_hit, np.nan)
    link[v0:v1, u0:u1] = box_link
    return RobotRender(depth, link)


BOX_MARGIN_PX = 2
"""The image box rays are cast in is the projected vertices' bounding box grown by this (rounding, distortion)."""


def _image_box(vertices_camera: np.ndarray, camera: Camera) -> tuple[int, int, int, int]:
    """(v0, v1, u0, u1): the pixel rows and columns the posed mesh (V, 3) can cover; the whole image when a
    vertex is at or behind the camera plane (its projection bounds nothing)."""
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


def visible_robot_mask(render: RobotRender, depth_m: np.ndarray, occluder_margin_m: float) -> np.ndarray:
    """(H, W) bool: rendered robot pixels not hidden by something measured in front of the model.

    A pixel counts as robot where the model is hit and the measured depth is missing or not
    nearer than the model's by more than ``occluder_margin_m`` (a held object in front of the
    fingers is measured nearer, so it is not robot).
    """
    nearer = depth_m < render.depth_m - occluder_margin_m  # NaN compares False: a missing reading keeps the model
    return render.mask & ~nearer
