"""Pass 2's models of a sweep, in the gripper frame: the held object as a mesh, and what the views saw through.

1. **Object model** (``build_model``): pass 1's foreground inside the held region (``model_source``;
   the SRN's mistakes do not matter to it) of every view fused in the gripper frame (``fusion``'s TSDF,
   with its flying-pixel and robot-surface tests, at a voxel of 1.5 pixel footprints), as a mesh.
2. **Carving** (``carve_model``): every view ray casts the model at its FK and checks each surface
   point it hits against its own reading there. A reading well behind the model (the view saw
   through it), a reading on it that lies on the robot's own rendered surface, or (a robot without
   meshes) one on it that pass 1 labelled robot counts against the model there; a reading on it
   labelled object counts for. Evidence is pooled per voxel over views (one vote per view); triangles
   of voxels that at least ``carve_min_views`` views contradict and fewer than ``carve_min_agreement``
   confirm are removed, and so are pieces fewer than ``min_piece_views`` views confirm. Moving arm
   links and a mislabelled view (the wall behind the hand) are outvoted by the others.

``FreeSpace``: the readings of some of the sweep's views, asked whether a point was seen through (free) or read on
(occupied); pass 2 asks it about pixels colour would add where the frame itself has no reading.

Nothing here reads or writes files; ``relabel`` labels the frames from these models.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace

import cv2
import numpy as np
import open3d as o3d

from .camera import Camera
from .contract import LABEL_OBJECT, LABEL_ROBOT
from .fusion import TsdfFusion, usable_mask
from .geometry import pixel_rays, project
from .raycast import Box, MeshRender, cast_mesh, mesh_scene
from .relabel_config import MIN_RAY_DEPTH_M, PassView, RelabelConfig
from .transforms import apply_T, inv_T


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """The held object as a triangle mesh in the gripper frame: vertices_m (V, 3) float32, triangles (T, 3) uint32.

    ``views``: keys of the views fused into it; ``carved``: triangles removed by carving (0 before).
    """

    vertices_m: np.ndarray
    triangles: np.ndarray
    views: tuple[str, ...]
    carved: int = 0

    def __post_init__(self) -> None:
        self._scene: o3d.t.geometry.RaycastingScene | None  # declared for the type checker; set below (frozen)
        object.__setattr__(self, "_scene", mesh_scene(self.vertices_m, self.triangles) if len(self.triangles) else None)

    def __reduce__(self) -> tuple:
        """Pickled as its arrays (sent to pass 2's workers); the ray-casting scene is built again where it lands."""
        return ObjectModel, (self.vertices_m, self.triangles, self.views, self.carved)

    def distance_m(self, points_m: np.ndarray) -> np.ndarray:
        """(N,) float32 distance of each point (N, 3) in the gripper frame to the model's surface, m."""
        if self._scene is None:
            return np.full(len(points_m), np.inf, np.float32)
        query = o3d.core.Tensor.from_numpy(np.ascontiguousarray(points_m, np.float32))
        return self._scene.compute_distance(query).numpy()

    def render(self, T_gripper_camera: np.ndarray, camera: Camera, within: Box | None = None) -> MeshRender:
        """The model ray cast into ``camera`` at ``T_gripper_camera`` (4, 4): z-depth and triangle per pixel."""
        if self._scene is None:
            empty = np.full((camera.height, camera.width), np.nan, np.float32)
            return MeshRender(empty, np.full(empty.shape, -1, np.int64), (0, 0, 0, 0))
        return cast_mesh(self._scene, self.vertices_m, T_gripper_camera, camera, within=within)


def pixel_footprint_m(views: Iterable[PassView]) -> float | None:
    """The median over ``views`` of a pixel's footprint (z / f, m) at the gripper's depth; None without views."""
    footprints = [inv_T(v.T_gripper_camera)[2, 3] / v.camera.fx for v in views]
    footprints = [f for f in footprints if f > 0]
    return float(np.median(footprints)) if footprints else None


def carve_voxel(footprint_m: float | None, config: RelabelConfig = RelabelConfig()) -> RelabelConfig:
    """``config`` with its ``carve_voxel_m`` at least ``carve_voxel_footprints`` pixel footprints (``pixel_footprint_m``
    of the sweep's views; None: unchanged)."""
    if footprint_m is None:
        return config
    return replace(config, carve_voxel_m=max(config.carve_voxel_m, config.carve_voxel_footprints * footprint_m))


def model_voxel_m(footprint_m: float | None, config: RelabelConfig = RelabelConfig()) -> float:
    """The model's TSDF voxel edge (m) for a sweep: ``model_voxel_footprints`` pixel footprints (``pixel_footprint_m``
    of its views; None: the fusion's voxel), never below the fusion's voxel."""
    if footprint_m is None:
        return config.model.voxel_size_m
    return max(config.model.voxel_size_m, config.model_voxel_footprints * footprint_m)


def build_model(views: Iterable[PassView], config: RelabelConfig = RelabelConfig(),
                voxel_m: float | None = None, fused_pixels: str = "pass-1 object pixels") -> tuple[ObjectModel | None,
                                                                                                 str]:
    """The object model from pass 1's labels of ``views``; (None, why) when too few views are usable.

    ``voxel_m``: the TSDF voxel edge (``model_voxel_m`` of the views; default the fusion config's); ``fused_pixels``:
    what the views' fused pixels are, for the reason (the hand model fuses the arm's unmodelled pixels).
    """
    fusion = config.model if voxel_m is None else replace(config.model, voxel_size_m=voxel_m,
                                                           trunc_voxels=config.model_trunc_voxels,
                                                           block_count=config.model_block_count)
    tsdf = TsdfFusion(fusion)
    used = []
    for view in views:
        fused = view.fusion_view(config.model_source)
        mask = usable_mask(fused, fusion)
        if mask.sum() < round(fusion.min_view_px * view.camera.area_scale):
            continue
        try:
            tsdf.integrate(fused, mask)
        except RuntimeError:  # Open3D: no voxel block touched (a pose putting the points behind the camera)
            continue
        used.append(view.key)
    if len(used) < fusion.min_views:
        return None, f"{len(used)} views with {fused_pixels} (at least {fusion.min_views} needed for a model)"
    _, _, vertices, faces, _ = tsdf.extract()
    if len(faces) == 0:
        return None, f"the fused {fused_pixels} hold no surface"
    return ObjectModel(vertices.astype(np.float32), faces.astype(np.uint32), tuple(used)), ""


@dataclass(frozen=True)
class CarveStats:
    """What carving found: voxels with evidence, carved voxels and triangles, the views that voted, and the
    triangles of pieces too few views confirmed."""

    voxels_seen: int
    voxels_carved: int
    triangles_carved: int
    views: int
    triangles_unconfirmed: int = 0


def model_votes(model: ObjectModel, view: PassView,
                config: RelabelConfig = RelabelConfig()) -> tuple[np.ndarray, np.ndarray]:
    """One view's evidence on the model: (voxel keys (K,) int64 it confirms, voxel keys (M,) int64 it contradicts),
    each voxel once (see the module docstring)."""
    render = model.render(view.T_gripper_camera, view.camera)
    hit = render.mask
    if not hit.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    t = render.depth_m
    depth = view.depth_m
    valid = hit & np.isfinite(depth)
    seen_through = valid & (depth > t + config.free_margin_m)
    on_model = valid & (np.abs(depth - t) <= config.surface_margin_m)
    against = seen_through.copy()
    if view.robot_depth_m is not None:
        against |= on_model & (np.abs(depth - view.robot_depth_m) <= config.surface_margin_m)  # NaN: not on the robot
    confirm = np.zeros_like(hit)
    if view.labels is not None:
        if config.carve_pass1_robot == "always" or (config.carve_pass1_robot == "no_meshes"
                                                    and view.robot_depth_m is None):
            against |= on_model & (view.labels == LABEL_ROBOT)
        confirm = on_model & (view.labels == LABEL_OBJECT) & ~against
    keys = _hit_voxels(render, view, model, config.carve_voxel_m)
    return np.unique(keys[confirm[hit]]), np.unique(keys[against[hit]])


def carve_model(model: ObjectModel, votes: Iterable[tuple[np.ndarray, np.ndarray]],
                config: RelabelConfig = RelabelConfig()) -> tuple[ObjectModel, CarveStats]:
    """The model without the triangles whose voxel the views' ``votes`` (``model_votes`` per view) contradict, and
    without the pieces (26-connected voxels) fewer than ``min_piece_views`` views confirm: a patch of wall pass 1
    took for object in one view lands where no other view looks, and only agreement can remove it."""
    confirm_keys, against_keys = [], []
    for confirm, against in votes:
        confirm_keys.append(confirm)
        against_keys.append(against)
    confirm_all = np.concatenate(confirm_keys) if confirm_keys else np.zeros(0, np.int64)
    against_all = np.concatenate(against_keys) if against_keys else np.zeros(0, np.int64)
    voxels, inverse = np.unique(np.concatenate([confirm_all, against_all]), return_inverse=True)
    n_confirm = np.bincount(inverse[:len(confirm_all)], minlength=len(voxels))
    n_against = np.bincount(inverse[len(confirm_all):], minlength=len(voxels))
    agreement = n_confirm / np.maximum(n_confirm + n_against, 1)
    carved_voxels = voxels[(n_against >= config.carve_min_views) & (agreement < config.carve_min_agreement)]
    keys = voxel_keys(model.vertices_m[model.triangles].mean(axis=1), config.carve_voxel_m)
    carved = np.isin(keys, carved_voxels)
    pieces, piece_of_key = _pieces(np.unique(keys[~carved]))
    views_per_piece = np.zeros(pieces, np.int64)
    for confirm in confirm_keys:  # each view counts once for every piece it confirms
        found = piece_of_key(confirm)
        views_per_piece[np.unique(found[found >= 0])] += 1
    lonely = ~carved & (views_per_piece[np.maximum(piece_of_key(keys), 0)] < config.min_piece_views)
    removed = carved | lonely
    kept = ObjectModel(model.vertices_m, model.triangles[~removed], model.views, int(removed.sum()))
    return kept, CarveStats(len(voxels), len(carved_voxels), int(carved.sum()), len(confirm_keys), int(lonely.sum()))


def _pieces(keys: np.ndarray) -> tuple[int, Callable[[np.ndarray], np.ndarray]]:
    """26-connected pieces of the voxels ``keys`` (K,) (``voxel_keys``): (count, key -> piece index or -1)."""
    from scipy.ndimage import label

    if len(keys) == 0:
        return 0, lambda query: np.full(len(query), -1, np.int64)
    cells = np.stack([(keys >> 42) & 0x1FFFFF, (keys >> 21) & 0x1FFFFF, keys & 0x1FFFFF], axis=1)
    lo = cells.min(axis=0)
    grid = np.zeros(tuple(cells.max(axis=0) - lo + 1), np.int32)
    grid[tuple((cells - lo).T)] = 1
    labelled, count = label(grid, structure=np.ones((3, 3, 3), bool))
    piece = labelled[tuple((cells - lo).T)] - 1

    def piece_of_key(query: np.ndarray) -> np.ndarray:
        index = np.searchsorted(keys, query)
        index = np.clip(index, 0, len(keys) - 1)
        return np.where(keys[index] == query, piece[index], -1)
    return count, piece_of_key


def voxel_keys(points_m: np.ndarray, voxel_m: float) -> np.ndarray:
    """(N,) int64 key of the ``voxel_m`` voxel holding each point (N, 3) (21 bits per axis: +-4 km at 4 mm)."""
    cells = np.floor(np.asarray(points_m, np.float64) / voxel_m).astype(np.int64) + (1 << 20)
    return (cells[:, 0] << 42) | (cells[:, 1] << 21) | cells[:, 2]


def _hit_voxels(render: MeshRender, view: PassView, model: ObjectModel, voxel_m: float) -> np.ndarray:
    """Voxel keys of the model points the render's hit pixels see, in their row-major order."""
    hit = render.mask
    points_camera = pixel_rays(view.camera)[hit] * render.depth_m[hit][:, None]
    T = view.T_gripper_camera
    return voxel_keys(apply_T(T, points_camera), voxel_m)


@dataclass(frozen=True, eq=False)
class FreeSpace:
    """What a sweep's views saw through, in the gripper frame: the readings of some of its views.

    depth_m: (V, H, W) float32 z-depth, NaN where no reading; behind_m: (V, H, W) float32, the nearest reading of
    each pixel's 3x3 neighbourhood, 0 where one of them has none (what a point there is certainly in front of);
    T_camera_gripper: (V, 4, 4) float64; keys: (V,) the views' ``PassView.key``; camera: theirs (one sweep, one
    camera)."""

    depth_m: np.ndarray
    behind_m: np.ndarray
    T_camera_gripper: np.ndarray
    keys: tuple[str, ...]
    camera: Camera

    @classmethod
    def of(cls, views: Iterable[PassView], count: int, total: int) -> FreeSpace | None:
        """``count`` of ``views`` (an iterable of ``total``, read once, one at a time) evenly spaced, their depths
        kept; None when fewer than two are kept."""
        if count <= 0 or total < 2:
            return None
        wanted = set(np.linspace(0, total - 1, min(count, total)).round().astype(int).tolist())
        chosen = [view for i, view in enumerate(views) if i in wanted]
        if len(chosen) < 2:
            return None
        return cls.of_depths(np.stack([v.depth_m for v in chosen]),
                             np.stack([inv_T(v.T_gripper_camera) for v in chosen]), tuple(v.key for v in chosen),
                             chosen[0].camera)

    @classmethod
    def of_depths(cls, depth_m: np.ndarray, T_camera_gripper: np.ndarray, keys: tuple[str, ...],
                  camera: Camera) -> FreeSpace:
        """From the views' depths (V, H, W) and poses (V, 4, 4) (``behind_m`` made from the depths)."""
        behind = np.stack([cv2.erode(np.nan_to_num(d, nan=0.0), np.ones((3, 3), np.uint8)) for d in depth_m])
        return cls(depth_m, behind, T_camera_gripper, keys, camera)

    def __reduce__(self) -> tuple:
        """Pickled without ``behind_m`` (sent to pass 2's workers: half the bytes), made again where it lands."""
        return FreeSpace.of_depths, (self.depth_m, self.T_camera_gripper, self.keys, self.camera)

    def votes(self, points_gripper: np.ndarray, config: RelabelConfig, skip: str = "") -> tuple[np.ndarray, np.ndarray]:
        """(free, occupied) (N,) int: per point (N, 3) in the gripper frame, the views (not ``skip``) whose readings
        around its pixel (``behind_m``) all lie more than ``free_margin_m`` behind it, and those whose reading lies
        within ``surface_margin_m`` of it."""
        free = np.zeros(len(points_gripper), np.int64)
        occupied = np.zeros(len(points_gripper), np.int64)
        H, W = self.depth_m.shape[1:]
        for depth, behind, T, key in zip(self.depth_m, self.behind_m, self.T_camera_gripper, self.keys):
            if key == skip:
                continue
            points = apply_T(T, points_gripper)
            ahead = points[:, 2] > MIN_RAY_DEPTH_M
            uv, _ = project(points[ahead], self.camera)
            u, v = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)  # pixel centres at integers
            inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
            index = np.flatnonzero(ahead)[inside]
            z = points[index, 2]
            free[index] += behind[v[inside], u[inside]] > z + config.free_margin_m
            occupied[index] += np.abs(depth[v[inside], u[inside]] - z) <= config.surface_margin_m  # NaN: no vote
        return free, occupied
