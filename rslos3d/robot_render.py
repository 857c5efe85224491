"""Stage: the robot's visual meshes rendered at FK into a camera (Open3D ray casting): z-depth and link per pixel.

Used to subtract the arm by its model (``collect --arm-mask model``, for comparison with the
SRN) and, later, to compare model and measurement in the calibration check. The meshes are
concatenated once per robot (``RobotMesh``). Per-frame renders cast each link's rays into a scene of that link
built once in its own frame (``RobotMesh.link_scenes``: no acceleration structure is rebuilt per frame), inside the
image box the link's bounding box covers, and keep the nearest hit.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import open3d as o3d

from .camera import Camera
from .raycast import Box, cast_box, cast_mesh, image_box, intersect_boxes, mesh_scene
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

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("_link_scenes", None)  # Open3D scenes do not pickle: a worker process builds its own
        return state

    @property
    def link_scenes(self) -> tuple[LinkScene, ...]:
        """One ray casting scene per link with triangles, in the link's frame: built on first use, once per process,
        and shared by every frame and thread after that."""
        with _LINK_SCENES_LOCK:
            if "_link_scenes" not in self.__dict__:
                object.__setattr__(self, "_link_scenes", tuple(_link_scene(self, i) for i in range(len(self.links))
                                                               if np.any(self.triangle_link == i)))
        return self.__dict__["_link_scenes"]


@dataclass(frozen=True, eq=False)
class LinkScene:
    """The triangles of link ``links[link]`` as a ray casting scene in its frame; corners_link: (8, 3) float32 m,
    the corners of their bounding box (where the link can be in an image)."""

    link: int
    scene: o3d.t.geometry.RaycastingScene
    corners_link: np.ndarray


_LINK_SCENES_LOCK = threading.Lock()


def _link_scene(mesh: RobotMesh, link: int) -> LinkScene:
    triangles = mesh.triangles[mesh.triangle_link == link]
    used, local = np.unique(triangles, return_inverse=True)
    vertices = mesh.vertices_link[used]
    scene = mesh_scene(vertices, local.reshape(triangles.shape).astype(np.uint32))
    # Embree builds its hierarchy on the first query: built here, under the lock, not by two threads at once.
    scene.cast_rays(o3d.core.Tensor(np.zeros((1, 6), np.float32)))
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])],
                       np.float32)
    return LinkScene(link, scene, corners)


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
    """(V, 3) float32: the mesh's vertices in the frame ``T_frame_link`` ((4, 4) per link of ``mesh.links``) maps
    into."""
    T = np.stack([T_frame_link[link] for link in mesh.links]).astype(np.float32)
    return np.einsum("vij,vj->vi", T[mesh.vertex_link, :3, :3], mesh.vertices_link) + T[mesh.vertex_link, :3, 3]


def robot_scene(mesh: RobotMesh, vertices: np.ndarray, threads: int = 0) -> o3d.t.geometry.RaycastingScene:
    """An Open3D ray casting scene of the robot mesh at ``vertices`` (V, 3): for casting rays and closest points."""
    return mesh_scene(vertices, mesh.triangles, threads)


def render_robot(mesh: RobotMesh, T_base_link: dict[str, np.ndarray], T_base_camera: np.ndarray, camera: Camera,
                 threads: int = 0, within: Box | None = None) -> RobotRender:
    """Ray casts ``mesh`` posed by FK (``T_base_link`` (4, 4) per link) into ``camera`` at ``T_base_camera``;
    ``within``: only inside this image box (a caller that needs the robot in one region only).

    Each link's scene (``RobotMesh.link_scenes``) is cast in the box its bounding box covers; the nearest hit wins."""
    T_camera_base = inv_T(T_base_camera)
    depth = np.full((camera.height, camera.width), np.inf, np.float32)
    link = np.full((camera.height, camera.width), -1, np.int32)
    for part in mesh.link_scenes:
        T_camera_link = T_camera_base @ np.asarray(T_base_link[mesh.links[part.link]], np.float64)
        corners_camera = part.corners_link @ T_camera_link[:3, :3].T.astype(np.float32) + T_camera_link[:3, 3]
        box = image_box(corners_camera, camera)
        if within is not None:
            box = intersect_boxes(box, within)
        v0, v1, u0, u1 = box
        if v1 <= v0 or u1 <= u0:
            continue
        part_depth, _ = cast_box(part.scene, inv_T(T_camera_link), camera, box, threads)
        nearer = part_depth < depth[v0:v1, u0:u1]  # NaN (no hit) is never nearer
        depth[v0:v1, u0:u1][nearer] = part_depth[nearer]
        link[v0:v1, u0:u1][nearer] = part.link
    depth[link < 0] = np.nan
    return RobotRender(depth, link)


def cast_robot(mesh: RobotMesh, scene: o3d.t.geometry.RaycastingScene, vertices_scene: np.ndarray,
               T_scene_camera: np.ndarray, camera: Camera, threads: int = 0, within: Box | None = None) -> RobotRender:
    """Renders a ``robot_scene`` (vertices ``vertices_scene`` (V, 3) in the scene's frame) into ``camera`` placed at
    ``T_scene_camera`` (4, 4) in that frame: a scene built once serves every camera pose tried."""
    render = cast_mesh(scene, vertices_scene, T_scene_camera, camera, threads, within)
    link = np.full(render.triangle.shape, -1, np.int32)
    hit = render.mask
    link[hit] = mesh.triangle_link[render.triangle[hit]]
    return RobotRender(render.depth_m, link)


def visible_robot_mask(render: RobotRender, depth_m: np.ndarray, occluder_margin_m: float) -> np.ndarray:
    """(H, W) bool: rendered robot pixels not hidden by something measured in front of the model.

    A pixel counts as robot where the model is hit and the measured depth is missing or not
    nearer than the model's by more than ``occluder_margin_m`` (a held object in front of the
    fingers is measured nearer, so it is not robot).
    """
    return visible_silhouette(render.depth_m, depth_m, occluder_margin_m)


def visible_silhouette(model_depth_m: np.ndarray, depth_m: np.ndarray, occluder_margin_m: float) -> np.ndarray:
    """(H, W) bool: pixels a model was rendered on (``model_depth_m`` finite) that no reading nearer than it by more
    than ``occluder_margin_m`` hides (NaN compares False: a missing reading keeps the model)."""
    return np.isfinite(model_depth_m) & ~(depth_m < model_depth_m - occluder_margin_m)
