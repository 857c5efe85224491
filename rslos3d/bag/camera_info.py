"""Camera: a sensor_msgs/CameraInfo as plain arrays, and the ``Camera`` it gives (pure)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import DISTORTION_LENGTHS, Camera
from ..errors import InputError
from .decode import ROS_DEPTH_UNIT_M


@dataclass(frozen=True, eq=False)
class CameraInfoData:
    """A sensor_msgs/CameraInfo as plain arrays (ROS 1 names its fields K/D/P, ROS 2 k/d/p).

    Attributes:
        width, height: image size in pixels.
        K: (3, 3) float64 intrinsics of the raw image, pixels.
        D: (n,) float64 distortion coefficients in ``distortion_model``'s order.
        P: (3, 4) float64 projection of the rectified image, pixels.
        distortion_model: 'plumb_bob', 'rational_polynomial', 'equidistant', ...
        frame_id: the optical frame (header.frame_id, leading '/' removed).
        binned_or_cropped: binning > 1 or a region of interest is set (the intrinsics are of the full sensor).
    """

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    P: np.ndarray
    distortion_model: str
    frame_id: str
    binned_or_cropped: bool


def camera_info_data(message: object) -> CameraInfoData:
    """The fields of a deserialised CameraInfo message."""
    def get(name: str):
        return getattr(message, name) if hasattr(message, name) else getattr(message, name.upper())

    roi = message.roi
    cropped = bool(roi.width or roi.height or roi.x_offset or roi.y_offset) and not (
        int(roi.width) == int(message.width) and int(roi.height) == int(message.height))
    return CameraInfoData(
        width=int(message.width), height=int(message.height),
        K=np.asarray(get("k"), dtype=float).reshape(3, 3),
        D=np.asarray(get("d"), dtype=float).reshape(-1),
        P=np.asarray(get("p"), dtype=float).reshape(3, 4),
        distortion_model=str(message.distortion_model),
        frame_id=str(message.header.frame_id).lstrip("/"),
        binned_or_cropped=int(message.binning_x) > 1 or int(message.binning_y) > 1 or cropped,
    )


def camera_info_difference(a: CameraInfoData, b: CameraInfoData) -> float:
    """Largest difference of size (px), K, P (px) and D between two CameraInfos (inf when shapes differ)."""
    if (a.width, a.height) != (b.width, b.height) or a.D.shape != b.D.shape:
        return math.inf
    return float(max(np.max(np.abs(a.K - b.K)), np.max(np.abs(a.P - b.P)),
                     np.max(np.abs(a.D - b.D)) if a.D.size else 0.0))


def camera_from_info(
    info: CameraInfoData,
    rectified: bool,
    mount_link: str,
    T_link_camera: np.ndarray,
    source: str,
) -> tuple[Camera, tuple[str, ...]]:
    """The ``Camera`` (depth in millimetres) of ``info`` and notes on what was assumed.

    Rectified images use ``P``'s left 3x3 and no distortion (falling back to ``K`` when P is
    unset); raw images use ``K`` and ``D``, which must be an OpenCV pinhole model (plumb_bob,
    rational_polynomial) unless all zero. ``T_link_camera`` (4, 4) maps the optical frame into
    ``mount_link``.
    """
    notes = []
    if rectified:
        if not np.any(info.P):
            K, distortion = info.K, np.zeros(5)
            notes.append(f"{source}: P is unset; the rectified images use K")
        else:
            K, distortion = info.P[:, :3], np.zeros(5)
    else:
        K = info.K
        if info.D.size == 0 or not np.any(info.D):
            distortion = np.zeros(5)
        elif info.distortion_model in ("plumb_bob", "rational_polynomial") and info.D.size in DISTORTION_LENGTHS:
            distortion = info.D
        else:
            raise InputError(source, "distortion_model", "plumb_bob or rational_polynomial (OpenCV's pinhole model) "
                             "for raw images, or rectified image topics (--intrinsics rectified)",
                             f"{info.distortion_model!r} with {info.D.size} coefficients")
    if info.binned_or_cropped:
        notes.append(f"{source}: binning / region of interest set; the intrinsics are used as they are")
    camera = Camera(info.width, info.height, K, distortion, ROS_DEPTH_UNIT_M, mount_link, T_link_camera, source=source)
    return camera, tuple(notes)
