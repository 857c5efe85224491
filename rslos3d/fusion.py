"""Stage: fuse one object's masked depth views, in the gripper's frame, into a point cloud and a mesh.

The held object is rigid in the gripper, so every view's object pixels land in one frame once
they are carried there by forward kinematics: ``p_gripper = T_gripper_camera @ p_camera`` with
``T_gripper_camera = inv(T_base_gripper) @ T_base_camera``. Two fusions run side by side:

- **TSDF**: the masked depth (non-object pixels zeroed, so only the object is carved) is
  integrated into an ``open3d.t.geometry.VoxelBlockGrid`` (``ScalableTSDFVolume`` extracts
  nothing in Open3D 0.20); its zero level set gives the cloud (cleaned of statistical outliers)
  and a triangle mesh. Averaging the signed distance of the views that overlap is what removes
  the depth noise of each one.
- **points**: the back-projected object points of all views, averaged per voxel and cleaned of
  statistical outliers (a mislabelled fleck seen in one view).

Inputs are ``View`` dataclasses built by the caller (``clouds.py`` reads them from an output
folder); nothing here touches files.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import Camera
from .errors import check_choice, check_number
from .geometry import back_project
from .raycast import mask_box
from .transforms import inv_T

CLOUD_SOURCES = ("tsdf", "points")


@dataclass(frozen=True)
class FusionConfig:
    """How views are cleaned and fused (lengths in metres)."""

    voxel_size_m: float = 0.001
    """TSDF voxel edge. 1 mm against 1.5 mm on the 20-view YCB sweeps: mean Chamfer 2.54 vs 2.68 mm, precision at
    5 mm 0.995 vs 0.994 with ground-truth masks, integration 3.7 vs 3.2 ms a view (scripts/bench_fusion.py)."""
    trunc_voxels: float = 6.0
    """TSDF truncation in voxels (6 mm): above the synthetic structured-light noise at 0.6 m (about 1.5 mm),
    below the thickness of the objects' walls seen from both sides."""
    block_resolution: int = 8
    """Voxels per block edge of the VoxelBlockGrid (Open3D's default is 16; 8 wastes less on a small object)."""
    block_count: int = 10_000
    """Blocks the VoxelBlockGrid preallocates (8 mm blocks: a 30 cm object's surface band needs about 20k); it grows
    when full. Allocating 40k takes 0.33 s a sweep, 10k 0.07 s (measured on the 2-core machine)."""
    depth_max_m: float = 3.0
    """Readings farther than this are not integrated (beyond an arm's reach of the head camera)."""
    weight_threshold: float = 0.5
    """TSDF voxels with integration weight (views that saw them, 1 each) at or below this are not extracted.
    0.5 keeps what one view saw: a wrist sweep sees much of the surface once only (asking for 2 views
    cut YCB recall at 5 mm from 0.71 to 0.53 on the mug, measured with scripts/bench_fusion.py)."""
    mask_erode_px: int = 0
    """Object masks are eroded by this before fusion (boundary pixels mix object and background depth;
    the depth-edge test below already drops the flying ones, and eroding thin parts such as a
    spatula's handle loses them: 2 px cost the YCB spatula half its recall)."""
    max_depth_step_m: float = 0.01
    """A pixel farther than this from the median depth of its 3x3 neighbourhood sits on a depth edge
    (a flying pixel, or a boundary pixel whose neighbours are mostly background): dropped."""
    point_voxel_m: float = 0.0015
    """Point fusion averages the points of each voxel of this edge."""
    max_buffer_points: int = 500_000
    """Point fusion's buffer of view points is voxel-averaged whenever it passes this (24 MB of points and
    colours): a sweep of thousands of views stays in flat memory. Below it (a 20-view sweep of 640x480 frames
    buffers about 200k) one pass averages all points; beyond it voxels are averages of averages, within a
    voxel of the one-pass result."""
    outlier_neighbours: int = 20
    """Statistical outlier removal: neighbours per point (Open3D's remove_statistical_outlier)."""
    outlier_std_ratio: float = 2.0
    """... and points farther than mean + this many standard deviations of the neighbour distance are dropped."""
    use_robot_model: bool = True
    """Render the robot's visual meshes at each view's FK and keep its surface out (see ``robot_margin_m``)."""
    robot_margin_m: float = 0.01
    """A reading no nearer than the robot model's surface (rendered from the URDF at FK) less this is the
    robot, never the object, whatever its label says: a fingertip labelled object would otherwise fuse
    into every view of the gripper frame. Used where the ``View`` carries ``robot_depth_m``."""
    min_view_px: int = 100
    """A view needs this many object pixels with valid depth to be used (px at 640x480, scaled by image area)."""
    min_views: int = 3
    """An object with fewer usable views gets no cloud: one view cannot be told from its noise."""
    tsdf_outlier_removal: bool = False
    """Also clean the TSDF's points of statistical outliers (off by default: with ground-truth masks it only
    trims true boundary points, F@5mm 0.993 -> 0.982 on the YCB banana; ``points`` fusion always cleans)."""
    cloud_source: str = "tsdf"
    """Which fusion ``clouds/<object>.ply`` holds: ``tsdf`` (default: least noise) or ``points``."""

    def __post_init__(self) -> None:
        check_choice(self, "cloud_source", self.cloud_source, CLOUD_SOURCES)
        for name in ("voxel_size_m", "point_voxel_m", "trunc_voxels"):
            check_number(self, name, getattr(self, name), 0, low_open=True)

    @property
    def trunc_m(self) -> float:
        return self.voxel_size_m * self.trunc_voxels


@dataclass(frozen=True, eq=False)
class View:
    """One frame of an object sweep, as fusion needs it.

    Attributes:
        depth_m: (H, W) float32 z-depth, metres, 0 or NaN where there is no reading.
        rgb: (H, W, 3) uint8.
        mask: (H, W) bool, the object's pixels.
        T_gripper_camera: (4, 4) float64, camera frame -> gripper frame.
        camera: the camera (intrinsics, distortion) of the frame.
        key: ``sweep/id``, for reports.
        robot_depth_m: (H, W) float32 z-depth of the robot model rendered at FK (NaN where it is not hit), or None.
    """

    depth_m: np.ndarray
    rgb: np.ndarray
    mask: np.ndarray
    T_gripper_camera: np.ndarray
    camera: Camera
    key: str = ""
    robot_depth_m: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class FusedObject:
    """The fused object, gripper frame, metres.

    Attributes:
        points_m, colors: (N, 3) float64 points and (N, 3) float64 RGB in 0..1 of the chosen ``cloud_source``.
        tsdf_points_m, tsdf_colors: the TSDF's zero-level points; ``fused_points_m``, ``fused_colors``: point fusion's.
        mesh_vertices_m, mesh_faces, mesh_colors: (V, 3), (F, 3) int, (V, 3) the TSDF mesh.
        views: keys of the views used; ``stage_ms``: milliseconds per used view, by stage.
    """

    points_m: np.ndarray
    colors: np.ndarray
    tsdf_points_m: np.ndarray
    tsdf_colors: np.ndarray
    fused_points_m: np.ndarray
    fused_colors: np.ndarray
    mesh_vertices_m: np.ndarray
    mesh_faces: np.ndarray
    mesh_colors: np.ndarray
    views: tuple[str, ...]
    stage_ms: dict[str, float]


def usable_mask(view: View, config: FusionConfig) -> np.ndarray:
    """(H, W) bool: object pixels fit to fuse — (eroded) mask, valid depth in range, not on a depth edge."""
    out = np.zeros(view.mask.shape, bool)
    v0, v1, u0, u1 = mask_box(view.mask)  # the work is done in the mask's box, with the context the filters need
    if v1 <= v0:
        return out
    context = config.mask_erode_px + 2
    v0, u0 = max(v0 - context, 0), max(u0 - context, 0)
    v1, u1 = min(v1 + context, out.shape[0]), min(u1 + context, out.shape[1])
    box = (slice(v0, v1), slice(u0, u1))
    depth = np.nan_to_num(np.asarray(view.depth_m[box], dtype=np.float32), nan=0.0)
    valid = (depth > 0) & (depth < config.depth_max_m)
    mask = view.mask[box] & valid
    if view.robot_depth_m is not None:
        mask &= ~(depth >= view.robot_depth_m[box] - config.robot_margin_m)  # NaN (no robot there) compares False
    if config.mask_erode_px > 0:
        size = 2 * config.mask_erode_px + 1
        mask = cv2.erode(mask.astype(np.uint8), np.ones((size, size), np.uint8)).astype(bool)
    # A flying pixel (a reading between two surfaces at a depth edge) is far from the median of its 3x3 neighbours.
    median = cv2.medianBlur(np.ascontiguousarray(depth), 3)
    edge = np.abs(depth - median) > config.max_depth_step_m
    out[box] = mask & ~edge
    return out


def view_points(view: View, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The view's ``mask`` pixels as gripper-frame points (N, 3) float64 m and their colours (N, 3) in 0..1."""
    points_camera = back_project(np.where(mask, view.depth_m, 0).astype(np.float32), view.camera)[mask]
    points_gripper = points_camera @ view.T_gripper_camera[:3, :3].T + view.T_gripper_camera[:3, 3]
    return points_gripper.astype(np.float64), view.rgb[mask].astype(np.float64) / 255.0


def pinhole_depth(depth_m: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Depth resampled to the camera's undistorted pinhole image (the TSDF projects with K alone), and that K.

    Without distortion the inputs come back unchanged. Nearest-neighbour resampling: depth is not blended across edges.
    """
    if not camera.has_distortion:
        return depth_m, camera.K
    map_u, map_v = cv2.initUndistortRectifyMap(camera.K, camera.distortion, None, camera.K,
                                               camera.size, cv2.CV_32FC1)
    return cv2.remap(depth_m.astype(np.float32), map_u, map_v, cv2.INTER_NEAREST), camera.K


class TsdfFusion:
    """A VoxelBlockGrid (tsdf, weight, color) in the gripper frame, integrated one ``View`` at a time."""

    def __init__(self, config: FusionConfig):
        import open3d as o3d
        import open3d.core as o3c

        self._o3d, self._o3c, self.config = o3d, o3c, config
        self.device = o3c.Device("CPU:0")
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1,), (1,), (3,)), voxel_size=config.voxel_size_m,
            block_resolution=config.block_resolution, block_count=config.block_count, device=self.device)

    def integrate(self, view: View, mask: np.ndarray) -> None:
        """Adds the ``mask`` pixels of ``view`` (the rest of its depth is zeroed: only the object is carved)."""
        o3d, o3c = self._o3d, self._o3c
        depth = np.where(mask, np.nan_to_num(view.depth_m, nan=0.0), 0).astype(np.float32)
        depth, K = pinhole_depth(depth, view.camera)
        depth_image = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth)))
        color_image = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(view.rgb.astype(np.float32) / 255.0)))
        intrinsic = o3c.Tensor(np.asarray(K, dtype=np.float64))
        T_camera_gripper = o3c.Tensor(inv_T(view.T_gripper_camera))
        blocks = self.grid.compute_unique_block_coordinates(depth_image, intrinsic, T_camera_gripper, 1.0,
                                                            self.config.depth_max_m, float(self.config.trunc_voxels))
        self.grid.integrate(blocks, depth_image, color_image, intrinsic, T_camera_gripper, 1.0,
                            self.config.depth_max_m, float(self.config.trunc_voxels))

    def extract(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(points (N, 3), colors (N, 3), mesh vertices (V, 3), faces (F, 3), vertex colors (V, 3))."""
        threshold = self.config.weight_threshold
        cloud = self.grid.extract_point_cloud(threshold)
        points = _attribute(cloud.point, "positions", 3)
        colors = np.clip(_attribute(cloud.point, "colors", 3), 0, 1)
        mesh = self.grid.extract_triangle_mesh(threshold)
        vertices = _attribute(mesh.vertex, "positions", 3)
        vertex_colors = np.clip(_attribute(mesh.vertex, "colors", 3), 0, 1)
        faces = (mesh.triangle.indices.numpy().astype(np.int64) if "indices" in mesh.triangle
                 else np.zeros((0, 3), np.int64))
        return points, colors, vertices, faces, vertex_colors


def _attribute(table, name: str, channels: int) -> np.ndarray:
    return table[name].numpy().astype(np.float64).reshape(-1, channels) if name in table else np.zeros((0, channels))


def point_fusion(points_m: np.ndarray, colors: np.ndarray, config: FusionConfig) -> tuple[np.ndarray, np.ndarray]:
    """Voxel-averaged (``point_voxel_m``) points of all views, statistical outliers removed; (N, 3) each."""
    return remove_outliers(points_m, colors, config, config.point_voxel_m)


def _voxel_average(points_m: np.ndarray, colors: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) points and colours averaged per ``voxel_m`` voxel (Open3D's voxel_down_sample)."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_m))
    cloud.colors = o3d.utility.Vector3dVector(colors)
    cloud = cloud.voxel_down_sample(voxel_m)
    return np.asarray(cloud.points), np.asarray(cloud.colors)


def remove_outliers(points_m: np.ndarray, colors: np.ndarray, config: FusionConfig,
                    voxel_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) points and colours, averaged per ``voxel_m`` voxel first when given, without statistical outliers."""
    import open3d as o3d

    if len(points_m) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    if voxel_m is not None:
        points_m, colors = _voxel_average(points_m, colors, voxel_m)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_m))
    cloud.colors = o3d.utility.Vector3dVector(colors)
    if len(cloud.points) > config.outlier_neighbours:
        cloud, _ = cloud.remove_statistical_outlier(config.outlier_neighbours, config.outlier_std_ratio)
    return np.asarray(cloud.points), np.asarray(cloud.colors)


def _canonical(points: np.ndarray, colors: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
               vertex_colors: np.ndarray) -> tuple[np.ndarray, ...]:
    """The TSDF's points and mesh in a fixed order (sorted by x, y, z; faces re-indexed and sorted): its hash map
    hands blocks out in an order that varies from run to run, which would make equal clouds differ as files."""
    order = np.lexsort(points.T[::-1])
    vertex_order = np.lexsort(vertices.T[::-1])
    new_index = np.empty(len(vertex_order), np.int64)
    new_index[vertex_order] = np.arange(len(vertex_order))
    faces = new_index[faces] if len(faces) else faces
    faces = faces[np.lexsort(faces.T[::-1])] if len(faces) else faces
    return points[order], colors[order], vertices[vertex_order], faces, vertex_colors[vertex_order]


def fuse_views(views, config: FusionConfig = FusionConfig(),
               progress=None) -> tuple[FusedObject | None, dict[str, str]]:
    """Fuses ``views`` (an iterable of ``View``); returns (the fused object or None, skipped view key -> reason).

    None when fewer than ``config.min_views`` views are usable; the reason is under key ``""``.
    ``progress(1)`` is called per view. ``FusedObject.stage_ms`` holds milliseconds per used view by stage.
    """
    from .timing import StageTimer

    timer = StageTimer()
    tsdf = TsdfFusion(config)
    all_points, all_colors, used, skipped, buffered = [], [], [], {}, 0
    for view in views:
        with timer("mask"):
            mask = usable_mask(view, config)
        if progress:
            progress(1)
        count = int(mask.sum())
        min_px = round(config.min_view_px * view.camera.area_scale)
        if count < min_px:
            skipped[view.key] = f"{count} usable object pixels (< {min_px})"
            continue
        with timer("points"):
            points, colors = view_points(view, mask)
        try:
            with timer("integrate"):
                tsdf.integrate(view, mask)
        except RuntimeError as error:  # Open3D: e.g. no voxel block touched (a pose that puts the points behind it)
            skipped[view.key] = f"not integrated: {str(error).strip()[-160:]}"
            continue
        all_points.append(points)
        all_colors.append(colors)
        buffered += len(points)
        if buffered > config.max_buffer_points:  # a long sweep: condense what is buffered, memory stays flat
            with timer("point_fusion"):
                condensed = _voxel_average(np.concatenate(all_points), np.concatenate(all_colors), config.point_voxel_m)
            all_points, all_colors, buffered = [condensed[0]], [condensed[1]], len(condensed[0])
        used.append(view.key)
    if len(used) < config.min_views:
        skipped[""] = f"{len(used)} usable views (at least {config.min_views} needed)"
        return None, skipped
    with timer("extract"):
        tsdf_points, tsdf_colors, vertices, faces, vertex_colors = tsdf.extract()
        tsdf_points, tsdf_colors, vertices, faces, vertex_colors = _canonical(tsdf_points, tsdf_colors, vertices,
                                                                              faces, vertex_colors)
        if config.tsdf_outlier_removal:
            tsdf_points, tsdf_colors = remove_outliers(tsdf_points, tsdf_colors, config)
    with timer("point_fusion"):
        fused_points, fused_colors = point_fusion(np.concatenate(all_points), np.concatenate(all_colors), config)
    chosen = (tsdf_points, tsdf_colors) if config.cloud_source == "tsdf" else (fused_points, fused_colors)
    return FusedObject(chosen[0], chosen[1], tsdf_points, tsdf_colors, fused_points, fused_colors,
                       vertices, faces, vertex_colors, tuple(used), timer.per_frame_ms(len(used))), skipped
