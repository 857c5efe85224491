"""Back-projection of depth images to organized point clouds, projection of points to pixels, Open3D helpers.

All functions are vectorised over pixels/points and work in the camera's OpenCV optical frame
(+x right, +y down, +z forward), metres. Pixel (u, v) = (column, row); pixel centres are integers.
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import cv2
import numpy as np

from .camera import Camera

if TYPE_CHECKING:  # open3d is imported only by the converters that need it
    import open3d as o3d


def pixel_rays(camera: Camera) -> np.ndarray:
    """Ray of every pixel centre, (H, W, 3) float32, camera frame, scaled so z = 1 (undistorted).

    A pixel at depth ``z`` metres is the point ``z * rays[v, u]``. Cached per intrinsics.
    """
    return _pixel_rays(camera.width, camera.height, camera.K.tobytes(), camera.distortion.tobytes())


def pixel_ray_lengths(camera: Camera) -> np.ndarray:
    """(H, W) float32 Euclidean length of each ``pixel_rays`` ray (range = z-depth * length). Cached."""
    return _pixel_ray_lengths(camera.width, camera.height, camera.K.tobytes(), camera.distortion.tobytes())


@lru_cache(maxsize=8)
def _pixel_ray_lengths(width: int, height: int, K_bytes: bytes, distortion_bytes: bytes) -> np.ndarray:
    rays = _pixel_rays(width, height, K_bytes, distortion_bytes)
    lengths = np.sqrt(np.einsum("hwi,hwi->hw", rays, rays))
    lengths.setflags(write=False)
    return lengths


@lru_cache(maxsize=8)
def _pixel_rays(width: int, height: int, K_bytes: bytes, distortion_bytes: bytes) -> np.ndarray:
    K = np.frombuffer(K_bytes, dtype=float).reshape(3, 3)
    distortion = np.frombuffer(distortion_bytes, dtype=float)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    if np.any(distortion != 0):
        pixels = np.stack([u, v], axis=-1).reshape(-1, 1, 2)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
        normalized = cv2.undistortPoints(pixels, K, distortion, criteria=criteria).reshape(height, width, 2)
        x, y = normalized[..., 0], normalized[..., 1]
    else:
        x = (u - K[0, 2] - K[0, 1] * (v - K[1, 2]) / K[1, 1]) / K[0, 0]
        y = (v - K[1, 2]) / K[1, 1]
    rays = np.stack([x, y, np.ones_like(x)], axis=-1).astype(np.float32)
    rays.setflags(write=False)
    return rays


def depth_to_meters(depth_raw: np.ndarray, depth_unit_m: float) -> np.ndarray:
    """Converts raw depth (H, W) uint16 to metres (H, W) float32, 0 (no reading) becoming NaN.

    This is the one place depth units are converted; everything downstream sees metres.
    """
    depth_m = depth_raw.astype(np.float32) * np.float32(depth_unit_m)
    depth_m[depth_raw == 0] = np.nan
    return depth_m


def meters_to_depth_raw(depth_m: np.ndarray, depth_unit_m: float) -> np.ndarray:
    """Converts metres (H, W) (NaN or <= 0 = no reading) to raw uint16 units, rounding; out of range → 0."""
    raw = np.rint(np.nan_to_num(depth_m, nan=0.0) / depth_unit_m)
    raw[(raw < 0) | (raw > np.iinfo(np.uint16).max)] = 0
    return raw.astype(np.uint16)


def back_project(depth_m: np.ndarray, camera: Camera) -> np.ndarray:
    """Organized point cloud (H, W, 3) float32 in the camera frame, metres; NaN where depth is NaN or <= 0.

    ``depth_m`` is (H, W) z-depth in metres, registered to the camera's image.
    """
    if depth_m.shape != (camera.height, camera.width):
        raise ValueError(f"depth is {depth_m.shape[1]}x{depth_m.shape[0]}, camera is {camera.width}x{camera.height}")
    depth = np.where(depth_m > 0, depth_m, np.nan).astype(np.float32)
    return pixel_rays(camera) * depth[..., None]


def project(points_camera: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Projects points (N, 3) in the camera frame (metres) to pixels.

    Returns ``(uv, z_m)``: (N, 2) float64 pixel coordinates (u column, v row, with distortion)
    and (N,) depth along the optical axis. Points with z <= 0 get uv = NaN.
    """
    points = np.asarray(points_camera, dtype=np.float64).reshape(-1, 3)
    z = points[:, 2]
    in_front = z > 0
    uv = np.full((len(points), 2), np.nan)
    if camera.has_distortion:
        if np.any(in_front):
            projected, _ = cv2.projectPoints(points[in_front], np.zeros(3), np.zeros(3), camera.K, camera.distortion)
            uv[in_front] = projected.reshape(-1, 2)
    else:
        K = camera.K
        x = points[in_front, 0] / z[in_front]
        y = points[in_front, 1] / z[in_front]
        uv[in_front, 0] = K[0, 0] * x + K[0, 1] * y + K[0, 2]
        uv[in_front, 1] = K[1, 1] * y + K[1, 2]
    return uv, z


def in_image(uv: np.ndarray, camera: Camera) -> np.ndarray:
    """(N,) bool: pixel coordinates (N, 2) that round to a pixel inside the image."""
    u = np.rint(uv[:, 0])
    v = np.rint(uv[:, 1])
    return (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)


def to_open3d_pointcloud(points: np.ndarray, colors_rgb: np.ndarray | None = None) -> o3d.geometry.PointCloud:
    """An ``open3d.geometry.PointCloud`` of the finite points of (N, 3) or organized (H, W, 3) ``points``.

    ``colors_rgb`` has the same leading shape, uint8 (0-255) or float (0-1).
    """
    import open3d as o3d

    flat = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    keep = np.all(np.isfinite(flat), axis=1)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(flat[keep]))
    if colors_rgb is not None:
        colors = np.asarray(colors_rgb).reshape(-1, 3)[keep]
        colors = colors / 255.0 if colors.dtype == np.uint8 else colors
        cloud.colors = o3d.utility.Vector3dVector(colors.astype(np.float64))
    return cloud


def to_open3d_intrinsic(camera: Camera) -> o3d.camera.PinholeCameraIntrinsic:
    """An ``open3d.camera.PinholeCameraIntrinsic`` of ``camera`` (distortion is not represented)."""
    import open3d as o3d

    return o3d.camera.PinholeCameraIntrinsic(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy)
