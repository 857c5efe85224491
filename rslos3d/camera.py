"""``Camera``: pinhole intrinsics, distortion, depth unit and mount; ``rslos3d.camera/1`` and ROS CameraInfo I/O."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .contract import REFERENCE_AREA_PX
from .errors import InputError
from .imageio import read_json, write_text_atomic
from .transforms import as_rigid_T

CAMERA_FORMAT = "rslos3d.camera/1"

#: Lengths OpenCV accepts for a distortion vector (plumb_bob is 5, rational_polynomial 8).
DISTORTION_LENGTHS = (4, 5, 8, 12, 14)


@dataclass(frozen=True, eq=False)
class Camera:
    """An RGB-D camera in the OpenCV optical frame (+x right, +y down, +z forward).

    Attributes:
        width, height: image size in pixels.
        K: (3, 3) float64 intrinsic matrix, pixels.
        distortion: (n,) float64 OpenCV (plumb_bob order) coefficients, n in ``DISTORTION_LENGTHS``.
        depth_unit_m: metres per unit of the 16-bit depth PNGs (0.001 for millimetres).
        mount_link: URDF link the camera is rigidly attached to.
        T_link_camera: (4, 4) float64, maps camera-frame points into ``mount_link``'s frame.
        source: file the camera came from, for error messages (None when built in code).
    """

    width: int
    height: int
    K: np.ndarray
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    depth_unit_m: float = 0.001
    mount_link: str = "base_link"
    T_link_camera: np.ndarray = field(default_factory=lambda: np.eye(4))
    source: str | None = None

    def __post_init__(self) -> None:
        src = self.source
        sizes = (self.width, self.height)
        if any(isinstance(v, bool) or not isinstance(v, int) for v in sizes) or self.width <= 0 or self.height <= 0:
            raise InputError(src, "width/height", "positive integers", (self.width, self.height))
        K = np.asarray(self.K, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise InputError(src, "K", "a 3x3 array of finite numbers", self.K)
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
            raise InputError(src, "K", "[[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0", K.tolist())
        distortion = np.asarray(self.distortion, dtype=float).ravel()
        if distortion.size not in DISTORTION_LENGTHS or not np.all(np.isfinite(distortion)):
            raise InputError(src, "distortion", f"{DISTORTION_LENGTHS} finite numbers (OpenCV order)",
                             distortion.tolist())
        if not (np.isfinite(self.depth_unit_m) and self.depth_unit_m > 0):
            raise InputError(src, "depth_unit_m", "a positive number of metres per depth unit", self.depth_unit_m)
        if not isinstance(self.mount_link, str) or not self.mount_link:
            raise InputError(src, "mount.link", "a URDF link name", self.mount_link)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "distortion", distortion)
        object.__setattr__(self, "depth_unit_m", float(self.depth_unit_m))
        object.__setattr__(self, "T_link_camera", as_rigid_T(self.T_link_camera, src, "mount.T_link_camera"))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height

    @property
    def area_scale(self) -> float:
        """The image area over 640x480: what pixel counts given at 640x480 are multiplied by for this camera."""
        return self.width * self.height / REFERENCE_AREA_PX

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.distortion != 0))

    def resized(self, width: int, height: int) -> Camera:
        """The same camera with images resampled to ``width`` x ``height`` (intrinsics scaled)."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0] *= sx
        K[1] *= sy
        # Pixel centres: OpenCV's convention puts pixel i's centre at i, so cx scales about -0.5.
        K[0, 2] = (self.cx + 0.5) * sx - 0.5
        K[1, 2] = (self.cy + 0.5) * sy - 0.5
        return Camera(width, height, K, self.distortion, self.depth_unit_m, self.mount_link, self.T_link_camera)

    def to_dict(self) -> dict:
        """The ``rslos3d.camera/1`` JSON object of this camera."""
        return {
            "format": CAMERA_FORMAT,
            "width": self.width,
            "height": self.height,
            "K": self.K.tolist(),
            "distortion": self.distortion.tolist(),
            "depth_unit_m": self.depth_unit_m,
            "mount": {"link": self.mount_link, "T_link_camera": self.T_link_camera.tolist()},
        }


def camera_from_dict(data: object, source: str | Path | None) -> Camera:
    """Builds a ``Camera`` from a parsed ``rslos3d.camera/1`` object; ``source`` names it in errors."""
    src = None if source is None else str(source)
    if not isinstance(data, dict):
        raise InputError(src, None, "a JSON object of format 'rslos3d.camera/1'", type(data).__name__)
    if data.get("format") != CAMERA_FORMAT:
        raise InputError(src, "format", f"'{CAMERA_FORMAT}'", data.get("format"))
    for key in ("width", "height", "K", "mount"):
        if key not in data:
            raise InputError(src, key, "to be present", "nothing")
    mount = data["mount"]
    if not isinstance(mount, dict) or "link" not in mount or "T_link_camera" not in mount:
        raise InputError(src, "mount", "an object with 'link' and 'T_link_camera'", mount)
    width, height = data["width"], data["height"]
    if isinstance(width, bool) or isinstance(height, bool) or not isinstance(width, int) or not isinstance(height, int):
        raise InputError(src, "width/height", "positive integers", (width, height))
    return Camera(
        width=width,
        height=height,
        K=_numbers(data["K"], src, "K"),
        distortion=_numbers(data.get("distortion", [0, 0, 0, 0, 0]), src, "distortion"),
        depth_unit_m=_number(data.get("depth_unit_m", 0.001), src, "depth_unit_m"),
        mount_link=mount["link"],
        T_link_camera=_numbers(mount["T_link_camera"], src, "mount.T_link_camera"),
        source=src,
    )


def read_camera(path: str | Path) -> Camera:
    """Reads a ``rslos3d.camera/1`` JSON file."""
    path = Path(path)
    return camera_from_dict(read_json(path), path)


def write_camera(path: str | Path, camera: Camera) -> None:
    """Writes ``camera`` as ``rslos3d.camera/1`` JSON, atomically."""
    write_text_atomic(path, json.dumps(camera.to_dict(), indent=2) + "\n")


def read_ros_camera_info(
    path: str | Path,
    mount_link: str,
    T_link_camera: np.ndarray | None = None,
    depth_unit_m: float = 0.001,
) -> Camera:
    """Imports a ROS ``CameraInfo`` YAML file (ROS 1 calibration files or ROS 2 message dumps).

    ROS 1 ``camera_calibration`` files have ``image_width``, ``camera_matrix.data`` and
    ``distortion_coefficients.data``; ROS 2 ``ros2 topic echo`` dumps have ``width``, ``k``, ``d``.
    The mount is not part of CameraInfo and is given here (``T_link_camera`` defaults to identity).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(path, None, "an existing CameraInfo YAML file", "no such file") from None
    except UnicodeDecodeError as error:
        raise InputError(path, None, "a UTF-8 CameraInfo YAML file", f"byte {error.object[error.start]:#04x} at offset "
                         f"{error.start} is not UTF-8") from None
    except (OSError, ValueError) as error:  # a folder, permissions, a name too long
        raise InputError(path, None, "a readable CameraInfo YAML file",
                         getattr(error, "strerror", None) or str(error)) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise InputError(path, None, "valid YAML", str(error).splitlines()[0]) from None
    except RecursionError:
        raise InputError(path, None, "YAML nested less deeply than Python's recursion limit",
                         "deeper nesting") from None
    if not isinstance(data, dict):
        raise InputError(path, None, "a YAML mapping of CameraInfo fields", type(data).__name__)
    if "camera_matrix" in data:  # ROS 1 camera_calibration file
        fields = {"width/height": "image_width/image_height", "K": "camera_matrix.data",
                  "distortion": "distortion_coefficients.data"}
        width, height = data.get("image_width"), data.get("image_height")
        K = _ros_matrix(data["camera_matrix"], path, "camera_matrix")
        distortion = _ros_matrix(data.get("distortion_coefficients", {"data": [0] * 5}), path,
                                 "distortion_coefficients")
    elif "k" in data or "K" in data:  # ROS 2 sensor_msgs/CameraInfo dump
        k_key, d_key = ("k" if "k" in data else "K"), ("d" if "d" in data else "D")
        fields = {"width/height": "width/height", "K": k_key, "distortion": d_key}
        width, height = data.get("width"), data.get("height")
        K = _numbers(data[k_key], path, k_key)
        distortion = _numbers(data.get(d_key) or [0] * 5, path, d_key)
    else:
        raise InputError(path, "camera_matrix / k", "a CameraInfo intrinsic matrix", "neither key")
    if K.size != 9:
        raise InputError(path, fields["K"], "9 numbers (row-major 3x3)", f"{K.size} numbers")
    if isinstance(width, bool) or isinstance(height, bool) or not isinstance(width, int) or not isinstance(height, int):
        raise InputError(path, fields["width/height"], "positive integers", (width, height))
    try:
        return Camera(
            width=width,
            height=height,
            K=K.reshape(3, 3),
            distortion=distortion.ravel(),
            depth_unit_m=depth_unit_m,
            mount_link=mount_link,
            T_link_camera=np.eye(4) if T_link_camera is None else T_link_camera,
            source=str(path),
        )
    except InputError as error:  # the Camera's field names -> the ones this file uses
        if error.field not in fields:
            raise
        raise InputError(path, fields[error.field], error.expected, error.got) from None


def _numbers(value: object, source: str | Path | None, field_name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(source, field_name, "an array of numbers", value) from None
    except OverflowError:  # an integer beyond float range (JSON and YAML integers are unbounded)
        raise InputError(source, field_name, "an array of numbers within float range (|x| < 1.8e308)", value) from None
    if array.dtype == object:
        raise InputError(source, field_name, "an array of numbers", value)
    return array


def _number(value: object, source: str | Path | None, field_name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(source, field_name, "a number", value)
    try:
        return float(value)
    except OverflowError:  # an integer beyond float range
        raise InputError(source, field_name, "a number within float range (|x| < 1.8e308)", value) from None


def _ros_matrix(value: object, source: Path, field_name: str) -> np.ndarray:
    if not isinstance(value, dict) or "data" not in value:
        raise InputError(source, field_name, "a mapping with 'rows', 'cols' and 'data'", value)
    return _numbers(value["data"], source, f"{field_name}.data")
