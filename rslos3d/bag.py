"""Bag import: ROS 1 and ROS 2 (sqlite3, MCAP) RGB-D recordings into a ``rslos3d.sweep/1`` folder.

Every depth message is a frame, stamped by its header. Every other topic is sampled at the newest
message whose stamp is at or before the depth stamp and no older than a named maximum age, never
at a message from the future; a frame without such a sample is dropped with its reason.

Reading (rosbags' ``AnyReader``) and writing live in ``import_bag``; what lies between is pure:
``resolve_topics`` (presets and overrides), ``StampIndex`` / ``plan_frames`` (synchronisation),
``decode_rgb`` / ``decode_depth_raw`` (message to array), ``camera_from_info`` (CameraInfo to
``Camera``) and ``mount_from_tf`` (tf edges to the mount's ``T_link_camera``).
"""

from __future__ import annotations

import math
import os
import tempfile
from array import array
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import cv2
import numpy as np

from .camera import DISTORTION_LENGTHS, Camera, read_camera, write_camera
from .errors import InputError
from .geometry import meters_to_depth_raw
from .imageio import write_json_atomic, write_png, write_text_atomic
from .sweep import SWEEP_FORMAT, SWEEP_KINDS, read_sweep
from .transforms import rotation_angle_rad

IMPORT_FORMAT = "rslos3d.bag_import/1"
IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
JOINTS_TYPE = "sensor_msgs/msg/JointState"
#: tf2's message, and ROS 1's pre-tf2 one (same layout).
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
STRING_TYPE = "std_msgs/msg/String"

#: REP 118 (depth images): 16UC1 depth is millimetres, 32FC1 is metres; 0 / NaN = no reading.
ROS_DEPTH_UNIT_M = 0.001
#: Colour encodings read: channels in the message and the channel order that gives RGB.
RGB_ENCODINGS: Mapping[str, tuple[int, tuple[int, int, int]]] = MappingProxyType({
    "rgb8": (3, (0, 1, 2)), "bgr8": (3, (2, 1, 0)), "rgba8": (4, (0, 1, 2)), "bgra8": (4, (2, 1, 0)),
    "mono8": (1, (0, 0, 0)),
})
#: Depth encodings read (``mono16`` is what some OpenNI drivers call 16UC1).
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Smallest quaternion norm accepted (unitless): below it the direction is float noise, not a rotation.
QUATERNION_MIN_NORM = 1e-12
ROLES = ("rgb", "depth", "info", "joints")


# --------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class BagTopics:
    """The topics one sweep is read from.

    Attributes:
        rgb: colour images, sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) or CompressedImage.
        depth: depth registered to ``rgb`` (same size and optical frame): sensor_msgs/Image 16UC1
            (millimetres) or 32FC1 (metres), or a 16-bit PNG CompressedImage (compressedDepth).
        info: sensor_msgs/CameraInfo of ``rgb``; its header.frame_id is the camera's optical frame.
            Only needed without a camera file.
        joints: sensor_msgs/JointState; its names are URDF joint names.
        rectified: True when the images are rectified (image_proc's ``image_rect*`` topics): the
            intrinsics are CameraInfo's ``P`` and the distortion is zero. False: ``K`` and ``D``.
        tf, tf_static: tf2_msgs/TFMessage topics that carry the camera mount.
        robot_description: std_msgs/String with the URDF (ROS 2's robot_state_publisher publishes it).
    """

    rgb: str
    depth: str
    info: str | None
    joints: str
    rectified: bool = False
    tf: str = "/tf"
    tf_static: str = "/tf_static"
    robot_description: str = "/robot_description"

    def __post_init__(self) -> None:
        if self.rgb == self.depth:
            raise InputError(None, "--rgb-topic/--depth-topic", "two different topics", self.rgb)


@dataclass(frozen=True)
class BagPreset:
    """Topic names one robot's drivers publish: per role, candidates in order of preference.

    The first candidate the bag has is used, so one preset covers a driver's variants.
    ``gripper_link`` is the robot's object-holding link when the preset knows it.
    """

    rgb: tuple[str, ...]
    depth: tuple[str, ...]
    info: tuple[str, ...]
    joints: tuple[str, ...]
    gripper_link: str | None = None


PRESETS: Mapping[str, BagPreset] = MappingProxyType({
    # Toyota HSR (hsrb_interface topics). Rectified colour pairs with the rectified registered
    # depth; the raw registered depth is the fallback. CameraInfo of the colour camera.
    "hsr": BagPreset(
        rgb=("/hsrb/head_rgbd_sensor/rgb/image_rect_color", "/hsrb/head_rgbd_sensor/rgb/image_rect_color/compressed",
             "/hsrb/head_rgbd_sensor/rgb/image_raw"),
        depth=("/hsrb/head_rgbd_sensor/depth_registered/image_rect_raw",
               "/hsrb/head_rgbd_sensor/depth_registered/image_raw"),
        info=("/hsrb/head_rgbd_sensor/rgb/camera_info",),
        joints=("/hsrb/joint_states",),
        gripper_link="hand_palm_link",
    ),
    # Intel RealSense (realsense-ros with align_depth; ROS 2 wrapper 4.x doubles the namespace).
    "realsense": BagPreset(
        rgb=("/camera/color/image_raw", "/camera/color/image_raw/compressed", "/camera/camera/color/image_raw"),
        depth=("/camera/aligned_depth_to_color/image_raw", "/camera/camera/aligned_depth_to_color/image_raw"),
        info=("/camera/color/camera_info", "/camera/camera/color/camera_info"),
        joints=("/joint_states",),
    ),
})


@dataclass(frozen=True)
class SyncConfig:
    """Synchronisation and consistency thresholds of a bag import.

    Attributes:
        rgb_max_age_s: seconds; the rgb image used for a depth frame is the newest one stamped at
            or before it and at most this much older. 0.05 s is 1.5 periods of a 30 Hz camera:
            the colour image of the same exposure (registered depth carries the colour stamp, age
            0) or, with jittered stamps, the one before; an older one shows a moved arm.
        joints_max_age_s: seconds; the same for each joint's reading. 0.1 s is one period of ROS
            joint_state_publisher's default 10 Hz; robot drivers publish faster.
        intrinsics_tolerance_px: pixels; CameraInfo messages of one bag whose K / P / D differ by
            more are a calibration change mid-bag (an error: a sweep has one camera). Drivers
            republish identical floats, so any real change exceeds 1e-6.
        moving_tf_tolerance_m, moving_tf_tolerance_rad: metres / radians; a /tf edge whose samples
            stray this far from its first is moving, and a mount may not cross it (the mount must be
            rigid). Republished static transforms repeat the same floats; 0.1 mm / 0.1 mrad is
            far below any joint motion worth modelling.
    """

    rgb_max_age_s: float = 0.05
    joints_max_age_s: float = 0.1
    intrinsics_tolerance_px: float = 1e-6
    moving_tf_tolerance_m: float = 1e-4
    moving_tf_tolerance_rad: float = 1e-4

    def __post_init__(self) -> None:
        for name in ("rgb_max_age_s", "joints_max_age_s", "intrinsics_tolerance_px", "moving_tf_tolerance_m",
                     "moving_tf_tolerance_rad"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise InputError(None, name, "a finite number >= 0", value)


@dataclass(frozen=True)
class BagImportConfig:
    """One bag import: where to read, what the sweep is, and how to find robot and camera.

    Attributes:
        topics: the topics (``resolve_topics`` applies presets and overrides).
        sync: synchronisation thresholds.
        kind: the sweep kind, one of ``rslos3d.sweep.SWEEP_KINDS``.
        object: the held object's name (required for kind 'object').
        robot_urdf: URDF file; None: the bag's robot_description topic (written to ``robot/robot.urdf``).
        gripper_link: the URDF link that holds objects (required: sweep.json names it).
        camera_file: an ``rslos3d.camera/1`` file (intrinsics, depth unit, mount) used instead of
            CameraInfo and tf; None: CameraInfo plus the tf chain.
        mount_link: URDF link the camera mount is expressed in; None: the nearest URDF link above
            the camera's optical frame in tf (the link the camera is rigid on).
        force: overwrite an earlier import in the output folder.
    """

    topics: BagTopics
    sync: SyncConfig = field(default_factory=SyncConfig)
    kind: str = "arm"
    object: str | None = None
    robot_urdf: Path | None = None
    gripper_link: str | None = None
    camera_file: Path | None = None
    mount_link: str | None = None
    force: bool = False

    def __post_init__(self) -> None:
        if self.kind not in SWEEP_KINDS:
            raise InputError(None, "--kind", f"one of {', '.join(SWEEP_KINDS)}", self.kind)
        if self.kind == "object" and not self.object:
            raise InputError(None, "--object", "the held object's name for an 'object' sweep", "nothing")
        if self.camera_file is not None and self.mount_link is not None:
            raise InputError(self.camera_file, "--mount-link", "either --camera FILE (which has its mount) or "
                             "--mount-link, not both", self.mount_link)
        if self.camera_file is None and not self.topics.info:
            raise InputError(None, "--info-topic", "a CameraInfo topic, or --camera FILE", "neither")


@dataclass(frozen=True)
class BagImportSummary:
    """What an import did (also written as ``import.json``).

    Attributes:
        bag, out: the bag read and the sweep folder written.
        kept: ids of the frames written, in bag order.
        dropped: frame id to the reason it was not written.
        stamps_ns: frame id (kept and dropped) to its depth header stamp, nanoseconds.
        topics: every topic of the bag to (message type, message count).
        used: role ('rgb', 'depth', 'info', 'joints', 'tf', 'tf_static', 'robot_description') to topic.
        camera_source, robot_source: where the camera and the URDF came from, in words.
        mount_chain: tf frames from the camera's optical frame up to the mount link (empty with a camera file).
        notes: things the user should know that did not stop the import.
    """

    bag: Path
    out: Path
    kept: tuple[str, ...]
    dropped: Mapping[str, str]
    stamps_ns: Mapping[str, int]
    topics: Mapping[str, tuple[str | None, int]]
    used: Mapping[str, str]
    camera_source: str
    robot_source: str
    mount_chain: tuple[str, ...]
    notes: tuple[str, ...]

    def to_dict(self) -> dict:
        """The ``import.json`` object."""
        return {
            "format": IMPORT_FORMAT,
            "bag": str(self.bag),
            "frames": len(self.stamps_ns),
            "kept": len(self.kept),
            "dropped": {i: {"stamp_s": self.stamps_ns[i] / 1e9, "reason": r} for i, r in self.dropped.items()},
            "dropped_by_reason": dict(Counter(_reason_kind(r) for r in self.dropped.values())),
            "used_topics": dict(self.used),
            "topics": {t: {"type": typ, "messages": n} for t, (typ, n) in self.topics.items()},
            "camera": self.camera_source,
            "mount_chain": list(self.mount_chain),
            "robot": self.robot_source,
            "notes": list(self.notes),
        }


def _reason_kind(reason: str) -> str:
    return reason.split(":", 1)[0]


def resolve_topics(
    bag: str | Path,
    available: Mapping[str, tuple[str | None, int]],
    preset: str | None = "auto",
    overrides: Mapping[str, str | None] = MappingProxyType({}),
    rectified: bool | None = None,
    need_info: bool = True,
) -> tuple[BagTopics, str | None]:
    """The topics to read and the preset used (None when none applies).

    Args:
        bag: the bag, for error messages.
        available: the bag's topics to (message type, count) (``bag_topics``).
        preset: a key of ``PRESETS``; 'auto': the first preset whose rgb and depth topics the bag
            has; None: no preset (every role must be overridden).
        overrides: role ('rgb', 'depth', 'info', 'joints') to a topic that replaces the preset's.
        rectified: images rectified (intrinsics from P)? None: inferred from the rgb topic's name
            (image_proc names rectified images ``image_rect*``).
        need_info: False when a camera file replaces CameraInfo.
    """
    chosen: BagPreset | None
    if preset == "auto":
        name = next((n for n, p in PRESETS.items() if _first_present(p.rgb, available) and
                     _first_present(p.depth, available)), None)
    else:
        name = preset
    if name is not None and name not in PRESETS:
        raise InputError(None, "--preset", f"one of auto, {', '.join(PRESETS)}", name)
    chosen = PRESETS[name] if name is not None else None
    resolved: dict[str, str | None] = {}
    for role in ROLES:
        topic = overrides.get(role)
        if topic is None and chosen is not None:
            candidates = getattr(chosen, role)
            topic = _first_present(candidates, available) or candidates[0]
        if topic is None and (role != "info" or need_info):
            raise InputError(bag, f"--{role}-topic", f"a {role} topic (no preset matches this bag); the bag has "
                             f"{describe_topics(available)}", None)
        resolved[role] = topic
    if rectified is None:
        rectified = _looks_rectified(resolved["rgb"])
    return BagTopics(resolved["rgb"], resolved["depth"], resolved["info"], resolved["joints"], rectified), name


def _first_present(candidates: Sequence[str], available: Mapping[str, object]) -> str | None:
    return next((t for t in candidates if t in available), None)


def _looks_rectified(topic: str) -> bool:
    parts = [p for p in topic.split("/") if p]
    if parts and parts[-1] in ("compressed", "compressedDepth"):
        parts = parts[:-1]
    return bool(parts) and parts[-1].startswith("image_rect")


def describe_topics(available: Mapping[str, tuple[str | None, int]]) -> str:
    """One line listing topics with their types and message counts."""
    if not available:
        return "no topics"
    return ", ".join(f"{t} ({typ or 'mixed types'}, {n} message{'' if n == 1 else 's'})"
                     for t, (typ, n) in sorted(available.items()))


# --------------------------------------------------------------------------- synchronisation
@dataclass(frozen=True, eq=False)
class StampIndex:
    """The messages of one topic by stamp, for sampling at a query stamp.

    Attributes:
        stamps_ns: (n,) int64 message stamps in nanoseconds, ascending (equal stamps in bag order).
        order: (n,) int64 bag-order index of each entry of ``stamps_ns``.
    """

    stamps_ns: np.ndarray
    order: np.ndarray

    @classmethod
    def from_stamps(cls, stamps_ns: Sequence[int] | np.ndarray) -> "StampIndex":
        """Builds the index from (n,) stamps in nanoseconds given in bag order."""
        stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        order = np.argsort(stamps, kind="stable")
        return cls(stamps[order], order.astype(np.int64))

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def latest(self, query_ns: int) -> tuple[int, int] | None:
        """(bag index, age in ns) of the newest message stamped at or before ``query_ns``, or None.

        Among equal stamps the one recorded last wins (a republished message replaces the first).
        """
        i = int(np.searchsorted(self.stamps_ns, query_ns, side="right")) - 1
        if i < 0:
            return None
        return int(self.order[i]), int(query_ns - self.stamps_ns[i])


def sample_at(index: StampIndex, query_ns: int, max_age_s: float, kind: str, what: str) -> tuple[int | None, str | None]:
    """(bag index, None) of the message to use at ``query_ns``, or (None, reason).

    The reason reads ``'<kind>: ...'`` and names ``what`` (e.g. 'rgb', 'image').
    """
    found = index.latest(query_ns)
    if found is None:
        return None, f"{kind}: no {what} at or before the depth stamp"
    bag_index, age_ns = found
    if age_ns > round(max_age_s * 1e9):
        return None, (f"{kind}: the newest {what} at or before the depth stamp is {age_ns / 1e9:.3f} s older "
                      f"(max age {max_age_s:.3f} s)")
    return bag_index, None


@dataclass(frozen=True, eq=False)
class JointSeries:
    """The readings of one joint: ``index`` over their stamps, ``positions`` (n,) float64 in bag order (rad or m)."""

    index: StampIndex
    positions: np.ndarray


@dataclass(frozen=True)
class FramePlan:
    """What one depth message becomes.

    Attributes:
        id: the frame id (the depth message's index in the bag, 6 digits).
        depth_index: index of the depth message among the depth topic's messages, bag order.
        stamp_ns: the depth header stamp, nanoseconds.
        rgb_index: index of the rgb message sampled for it (bag order), None when dropped.
        joints: URDF joint name to reading (rad / m), None when dropped.
        reason: why the frame is dropped, None when it is kept (so far: decoding may still drop it).
    """

    id: str
    depth_index: int
    stamp_ns: int
    rgb_index: int | None
    joints: Mapping[str, float] | None
    reason: str | None


def frame_id(depth_index: int) -> str:
    """The frame id of the ``depth_index``-th depth message: file-name safe and sortable."""
    return f"{depth_index:06d}"


def plan_frames(
    depth_stamps_ns: Sequence[int] | np.ndarray,
    rgb: StampIndex,
    joints: Mapping[str, JointSeries],
    sync: SyncConfig,
) -> tuple[FramePlan, ...]:
    """Pairs every depth message with an rgb message and joint readings at or before its stamp.

    Args:
        depth_stamps_ns: (n,) depth header stamps in bag order, nanoseconds.
        rgb: the rgb topic's messages by stamp.
        joints: URDF joint name to its readings; every frame needs a recent reading of each
            (a joint missing from a frame would silently take the URDF zero).
        sync: the maximum ages.
    """
    plans = []
    first_with_stamp: dict[int, str] = {}
    for depth_index, stamp in enumerate(np.asarray(depth_stamps_ns, dtype=np.int64).tolist()):
        fid = frame_id(depth_index)
        reason = None
        rgb_index = None
        values: dict[str, float] | None = None
        if stamp in first_with_stamp:
            reason = f"duplicate: the same depth stamp as frame {first_with_stamp[stamp]}"
        else:
            first_with_stamp[stamp] = fid
            rgb_index, reason = sample_at(rgb, stamp, sync.rgb_max_age_s, "rgb", "image")
        if reason is None:
            values, reason = _sample_joints(joints, stamp, sync.joints_max_age_s)
        if reason is not None:
            rgb_index, values = None, None
        plans.append(FramePlan(fid, depth_index, stamp, rgb_index,
                               None if values is None else MappingProxyType(values), reason))
    return tuple(plans)


def _sample_joints(joints: Mapping[str, JointSeries], stamp_ns: int, max_age_s: float) -> tuple[dict | None, str | None]:
    values: dict[str, float] = {}
    failures: list[str] = []
    for name, series in joints.items():
        index, reason = sample_at(series.index, stamp_ns, max_age_s, "joints", f"{name} reading")
        if reason is not None:
            failures.append(reason)
            continue
        value = float(series.positions[index])
        if not math.isfinite(value):
            failures.append(f"joints: the {name} reading at or before the depth stamp is {value}")
            continue
        values[name] = value
    if failures:
        more = f" (and {len(failures) - 1} more joints)" if len(failures) > 1 else ""
        return None, failures[0] + more
    return values, None


# --------------------------------------------------------------------------- decoding
class FrameDropped(ValueError):
    """A message that cannot become (part of) a frame; the text is the reason in import.json."""


def stamp_ns(header: object) -> int:
    """A std_msgs/Header's stamp in integer nanoseconds (ROS 1 and ROS 2 both read as sec / nanosec)."""
    stamp = header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def decode_rgb(message: object, msgtype: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) or CompressedImage.

    Alpha is dropped, mono is repeated into three channels. Raises ``FrameDropped`` with the reason.
    """
    if msgtype == COMPRESSED_TYPE:
        data = np.asarray(message.data, dtype=np.uint8).reshape(-1)
        bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        if bgr is None:
            raise FrameDropped(f"rgb: a CompressedImage ({message.format!r}, {data.size} bytes) OpenCV cannot decode")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    encoding = message.encoding
    if encoding not in RGB_ENCODINGS:
        raise FrameDropped(f"rgb: unsupported encoding {encoding!r} (expected one of {', '.join(RGB_ENCODINGS)})")
    channels, order = RGB_ENCODINGS[encoding]
    pixels = _pixels(message, np.dtype(np.uint8), channels, "rgb")
    return np.ascontiguousarray(pixels[:, :, list(order)])


def decode_depth_raw(message: object, msgtype: str, depth_unit_m: float) -> np.ndarray:
    """(H, W) uint16 depth in units of ``depth_unit_m`` (0 = no reading) of a depth message.

    16UC1 is millimetres and 32FC1 metres (REP 118); NaN, inf and values <= 0 are no reading, and
    depths beyond the 16-bit range of the unit become 0. With ``depth_unit_m`` = 0.001 16UC1 is
    copied exactly and 32FC1 is rounded to the millimetre. A CompressedImage must hold a 16-bit
    PNG (compressed_depth_image_transport's 16UC1 format, after its 12-byte header, or a plain PNG).
    """
    if msgtype == COMPRESSED_TYPE:
        fmt = str(message.format)
        if "32FC1" in fmt:
            raise FrameDropped(f"depth: compressed 32FC1 ({fmt!r}: quantised inverse depth) is not supported; "
                               "record the raw depth topic")
        data = bytes(np.asarray(message.data, dtype=np.uint8).reshape(-1))
        start = data.find(PNG_SIGNATURE)
        image = None if start < 0 else cv2.imdecode(np.frombuffer(data[start:], np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None or image.dtype != np.uint16 or image.ndim != 2:
            raise FrameDropped(f"depth: a CompressedImage ({fmt!r}, {len(data)} bytes) that is no 16-bit "
                               "single-channel PNG")
        depth_mm = image
    else:
        encoding = message.encoding
        if encoding == "32FC1":
            depth_m = _pixels(message, np.dtype(np.float32), 1, "depth")[:, :, 0].astype(np.float64)
            valid = np.isfinite(depth_m) & (depth_m > 0)
            return meters_to_depth_raw(np.where(valid, depth_m, np.nan), depth_unit_m)
        if encoding not in DEPTH_ENCODINGS:
            raise FrameDropped(f"depth: unsupported encoding {encoding!r} (expected one of {', '.join(DEPTH_ENCODINGS)})")
        depth_mm = _pixels(message, np.dtype(np.uint16), 1, "depth")[:, :, 0]
    if depth_unit_m == ROS_DEPTH_UNIT_M:
        return np.ascontiguousarray(depth_mm, dtype=np.uint16)
    depth_m = np.where(depth_mm > 0, depth_mm.astype(np.float64) * ROS_DEPTH_UNIT_M, np.nan)
    return meters_to_depth_raw(depth_m, depth_unit_m)


def _pixels(message: object, dtype: np.dtype, channels: int, role: str) -> np.ndarray:
    """(H, W, channels) array of ``dtype`` (native byte order) from a sensor_msgs/Image, honouring step and endianness."""
    height, width, step = int(message.height), int(message.width), int(message.step)
    data = np.asarray(message.data, dtype=np.uint8).reshape(-1)
    row_bytes = width * channels * dtype.itemsize
    if height <= 0 or width <= 0:
        raise FrameDropped(f"{role}: an empty {width}x{height} image")
    if step < row_bytes or data.size < step * height:
        raise FrameDropped(f"{role}: {data.size} bytes for a {width}x{height} {message.encoding} image with step "
                           f"{step} (expected step >= {row_bytes} and {step * height} bytes)")
    rows = np.ascontiguousarray(data[: step * height].reshape(height, step)[:, :row_bytes])
    wire = dtype.newbyteorder(">" if message.is_bigendian else "<") if dtype.itemsize > 1 else dtype
    return rows.view(wire).reshape(height, width, channels).astype(dtype, copy=False)


# --------------------------------------------------------------------------- camera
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


# --------------------------------------------------------------------------- tf
def R_from_quaternion(x: float, y: float, z: float, w: float) -> np.ndarray:
    """(3, 3) rotation of a quaternion in ROS order (x, y, z, w); normalised first."""
    q = np.array([x, y, z, w], dtype=float)
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm < QUATERNION_MIN_NORM:
        raise ValueError(f"quaternion {q.tolist()} has no direction")
    x, y, z, w = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def T_from_transform(transform: object) -> np.ndarray:
    """(4, 4) ``T_parent_child`` of a geometry_msgs/Transform (translation in metres)."""
    t, r = transform.translation, transform.rotation
    T = np.eye(4)
    T[:3, :3] = R_from_quaternion(r.x, r.y, r.z, r.w)
    T[:3, 3] = [t.x, t.y, t.z]
    return T


@dataclass(frozen=True, eq=False)
class TfEdge:
    """One tf edge over the whole bag.

    Attributes:
        parent, child: frame names (leading '/' removed).
        T_parent_child: (4, 4) float64, maps child-frame points into the parent frame (metres):
            the last sample for /tf_static, the first for /tf.
        static: from /tf_static.
        samples: how many messages carried the edge.
        max_translation_m, max_rotation_rad: how far any sample strayed from ``T_parent_child``.
    """

    parent: str
    child: str
    T_parent_child: np.ndarray
    static: bool
    samples: int = 1
    max_translation_m: float = 0.0
    max_rotation_rad: float = 0.0

    def with_sample(self, parent: str, T_parent_child: np.ndarray, static: bool) -> "TfEdge":
        """This edge after one more message: a static one replaces it, a dynamic one widens the spread."""
        if static or parent != self.parent:
            return TfEdge(parent, self.child, T_parent_child, static)
        translation = float(np.linalg.norm(T_parent_child[:3, 3] - self.T_parent_child[:3, 3]))
        rotation = rotation_angle_rad(self.T_parent_child[:3, :3].T @ T_parent_child[:3, :3])
        return TfEdge(self.parent, self.child, self.T_parent_child, False, self.samples + 1,
                      max(self.max_translation_m, translation), max(self.max_rotation_rad, rotation))


def add_tf_message(edges: dict[str, TfEdge], message: object, static: bool) -> None:
    """Adds a TFMessage's transforms to ``edges`` (child frame to edge); /tf_static wins over /tf."""
    for stamped in message.transforms:
        child = str(stamped.child_frame_id).lstrip("/")
        parent = str(stamped.header.frame_id).lstrip("/")
        T = T_from_transform(stamped.transform)
        known = edges.get(child)
        if known is None:
            edges[child] = TfEdge(parent, child, T, static)
        elif static or not known.static:
            edges[child] = known.with_sample(parent, T, static)


@dataclass(frozen=True, eq=False)
class Mount:
    """The camera's mount: ``T_link_camera`` (4, 4) maps optical-frame points into ``link``; ``chain`` the tf frames crossed."""

    link: str
    T_link_camera: np.ndarray
    chain: tuple[str, ...]


def mount_from_tf(
    camera_frame: str,
    edges: Mapping[str, TfEdge],
    urdf_links: frozenset[str] | set[str],
    sync: SyncConfig,
    mount_link: str | None = None,
    source: str | None = None,
) -> Mount:
    """Walks tf from ``camera_frame`` up to ``mount_link`` (default: the first URDF link reached).

    The default stops at the nearest URDF link, the one the camera is rigid on; a link further up
    would bake the joint angles of one instant into the mount. Every edge crossed must be rigid:
    /tf_static, or a /tf edge that did not move (``sync.moving_tf_tolerance_*``).
    """
    target = mount_link
    frame, chain, T_frame_camera = camera_frame, [camera_frame], np.eye(4)
    while not (frame == target if target is not None else frame in urdf_links):
        edge = edges.get(frame)
        if edge is None:
            goal = f"--mount-link '{target}'" if target is not None else "a link of the URDF"
            known = ", ".join(sorted(set(edges) | {e.parent for e in edges.values()})) or "none"
            raise InputError(source, "tf", f"a tf chain (/tf_static, /tf) from the camera frame '{camera_frame}' "
                             f"(CameraInfo header.frame_id) up to {goal}, or --camera FILE",
                             f"the chain {' -> '.join(chain)} ends there; tf frames: {known}")
        if not edge.static and (edge.max_translation_m > sync.moving_tf_tolerance_m
                                or edge.max_rotation_rad > sync.moving_tf_tolerance_rad):
            raise InputError(source, "tf", f"rigid edges between the camera frame and the mount link (moving_tf_tolerance "
                             f"{sync.moving_tf_tolerance_m} m / {sync.moving_tf_tolerance_rad} rad); pass a --mount-link "
                             f"below '{edge.parent}'",
                             f"/tf edge {edge.parent} -> {edge.child} moved by {edge.max_translation_m:.4g} m / "
                             f"{edge.max_rotation_rad:.4g} rad")
        T_frame_camera = edge.T_parent_child @ T_frame_camera
        frame = edge.parent
        if frame in chain:
            raise InputError(source, "tf", "a tree of frames", f"a cycle: {' -> '.join(chain + [frame])}")
        chain.append(frame)
    return Mount(frame, T_frame_camera, tuple(chain))


# --------------------------------------------------------------------------- reading
def bag_location(path: str | Path) -> Path:
    """The path rosbags opens: a ROS 1 ``.bag`` file or a ROS 2 folder (a storage file inside one also works)."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, None, "an existing ROS 1 .bag file or ROS 2 bag folder", "no such file or folder")
    if path.is_file() and path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return path.parent
    if path.is_file() and path.suffix != ".bag":
        raise InputError(path, None, "a ROS 1 bag named *.bag, or a ROS 2 bag folder with metadata.yaml",
                         f"a {path.suffix or 'suffixless'} file")
    return path


@contextmanager
def open_bag(path: str | Path) -> Iterator[object]:
    """An open rosbags ``AnyReader`` of ``path``; rosbags' errors become ``InputError`` naming the bag."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    location = bag_location(path)
    try:
        # The typestore serves old ROS 2 bags without embedded message definitions.
        reader = AnyReader([location], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as error:  # rosbags raises many types for an unreadable bag; all mean the same here
        raise InputError(path, None, "a bag rosbags can open (ROS 1 .bag, ROS 2 sqlite3 or MCAP folder)",
                         f"{type(error).__name__}: {error}") from None
    try:
        yield reader
    finally:
        with suppress(Exception):
            reader.close()


def _topics(reader: object) -> dict[str, tuple[str | None, int]]:
    return {name: (info.msgtype, int(info.msgcount)) for name, info in reader.topics.items()}


def bag_topics(path: str | Path) -> dict[str, tuple[str | None, int]]:
    """Every topic of the bag at ``path`` to (message type, message count)."""
    with open_bag(path) as reader:
        return _topics(reader)


def _messages(reader: object, topics: Sequence[str], path: Path) -> Iterator[tuple[str, int, object, str]]:
    """(topic, bag time ns, message, type) of ``topics`` in bag order; rosbags' errors become ``InputError``."""
    connections = [c for c in reader.connections if c.topic in topics]
    if not connections:  # rosbags reads every topic when given none
        return
    iterator = reader.messages(connections=connections)
    while True:
        try:
            connection, bag_ns, raw = next(iterator)
        except StopIteration:
            return
        except Exception as error:  # a truncated or corrupt storage file
            raise InputError(path, ", ".join(topics), "messages rosbags can read", f"{type(error).__name__}: {error}") from None
        try:
            message = reader.deserialize(raw, connection.msgtype)
        except Exception as error:
            raise InputError(path, connection.topic, f"{connection.msgtype} messages rosbags can deserialise",
                             f"{type(error).__name__}: {error}") from None
        yield connection.topic, int(bag_ns), message, connection.msgtype


def _check_type(path: Path, available: Mapping[str, tuple[str | None, int]], topic: str, role: str,
                types: Sequence[str], required: bool = True) -> bool:
    if topic not in available:
        if required:
            raise InputError(path, f"--{role}-topic", f"a {' or '.join(types)} topic of the bag; the bag has "
                             f"{describe_topics(available)}", topic)
        return False
    msgtype = available[topic][0]
    if msgtype not in types:
        raise InputError(path, f"--{role}-topic", f"a topic of type {' or '.join(types)}", f"{topic} of type {msgtype}")
    return True


def check_topics(bag: str | Path, available: Mapping[str, tuple[str | None, int]],
                 config: BagImportConfig) -> dict[str, bool]:
    """Checks that the bag has ``config``'s topics with the right types; returns topic to present.

    rgb, depth and joints are required, CameraInfo unless a camera file is given; tf, tf_static
    and robot_description are optional. A missing required topic raises ``InputError`` listing the
    bag's topics.
    """
    bag, topics = Path(bag), config.topics
    present = {
        topics.rgb: _check_type(bag, available, topics.rgb, "rgb", (IMAGE_TYPE, COMPRESSED_TYPE)),
        topics.depth: _check_type(bag, available, topics.depth, "depth", (IMAGE_TYPE, COMPRESSED_TYPE)),
        topics.joints: _check_type(bag, available, topics.joints, "joints", (JOINTS_TYPE,)),
    }
    if config.camera_file is None:
        present[topics.info] = _check_type(bag, available, topics.info, "info", (INFO_TYPE,))
    for topic in (topics.tf, topics.tf_static):
        present[topic] = _check_type(bag, available, topic, topic.strip("/"), TF_TYPES, required=False)
    present[topics.robot_description] = _check_type(bag, available, topics.robot_description, "robot-description",
                                                    (STRING_TYPE,), required=False)
    return present


def _header_stamp(message: object, bag_ns: int, zero_counts: Counter, topic: str) -> int:
    # Some publishers leave header stamps at zero; their recording time is the only clock left.
    stamp = stamp_ns(message.header)
    if stamp == 0:
        zero_counts[topic] += 1
        return bag_ns
    return stamp


# --------------------------------------------------------------------------- the import
def import_bag(
    bag: str | Path,
    out: str | Path,
    config: BagImportConfig,
    progress: Callable[[int], None] | None = None,
) -> BagImportSummary:
    """Reads ``bag`` and writes the sweep folder ``out`` (sweep.json, rgb/, depth/, camera.json, import.json).

    The bag is read three times: small topics (CameraInfo, joints, tf, robot_description), then
    rgb and depth stamps (to synchronise without holding images), then rgb and depth images, each
    depth frame written once its rgb message is seen. ``progress(1)`` is called per depth message
    of the last read. Raises ``InputError`` for a bag that cannot give a sweep (missing topic,
    no URDF, no mount, no frame kept: import.json still says why).
    """
    bag, out = Path(bag), Path(out)
    topics, sync = config.topics, config.sync
    _check_out(out, config.force)
    notes: list[str] = []
    with open_bag(bag) as reader:
        available = _topics(reader)
        present = check_topics(bag, available, config)
        has_description = present[topics.robot_description]
        used = {"rgb": topics.rgb, "depth": topics.depth, "joints": topics.joints}

        # Read 1: the small topics (/tf only later, if /tf_static does not reach the mount link).
        small = [topics.joints] + [t for t in (topics.info, topics.tf_static) if present.get(t)]
        small += [topics.robot_description] if has_description and config.robot_urdf is None else []
        infos: list[CameraInfoData] = []
        joint_stamps: dict[str, array] = defaultdict(lambda: array("q"))     # ns, per joint name
        joint_positions: dict[str, array] = defaultdict(lambda: array("d"))  # rad or m
        joint_message_count = 0
        edges: dict[str, TfEdge] = {}
        description: str | None = None
        zero_stamps: Counter = Counter()
        for topic, bag_ns, message, _ in _messages(reader, small, bag):
            if topic == topics.joints:
                joint_message_count += 1
                stamp = _header_stamp(message, bag_ns, zero_stamps, topic)
                positions = message.position
                for i, name in enumerate(message.name):
                    if i < len(positions):  # a JointState may carry efforts only
                        joint_stamps[name].append(stamp)
                        joint_positions[name].append(float(positions[i]))
            elif topic == topics.info:
                infos.append(camera_info_data(message))
            elif topic == topics.tf_static:
                _add_tf(bag, topic, edges, message, static=True)
            else:
                description = str(message.data)

        robot, urdf_label = _robot(bag, config, description, has_description, notes)
        if config.robot_urdf is None:
            used["robot_description"] = topics.robot_description
            robot_source = f"{topics.robot_description} in the bag, written to {out / 'robot' / 'robot.urdf'}"
        else:
            robot_source = f"--robot {config.robot_urdf}"
        joint_series = _joint_series(bag, topics.joints, joint_stamps, joint_positions, joint_message_count, robot,
                                     notes)
        gripper_link = _gripper_link(config, robot, urdf_label)

        if config.camera_file is not None:
            camera = read_camera(config.camera_file)
            if camera.mount_link not in robot.link_names:
                raise InputError(config.camera_file, "mount.link", f"a link of {urdf_label}", camera.mount_link)
            camera_source, chain = f"camera file {config.camera_file}", ()
        else:
            used["info"] = topics.info

            def read_tf() -> dict[str, TfEdge]:
                with_tf = dict(edges)
                for topic, _, message, _ in _messages(reader, [topics.tf] if present[topics.tf] else [], bag):
                    _add_tf(bag, topic, with_tf, message, static=False)
                return with_tf

            camera, chain, camera_source = _camera_from_bag(bag, topics, infos, edges, read_tf, robot, urdf_label,
                                                            config, used, notes)

        # Read 2: rgb and depth stamps.
        rgb_stamps, depth_stamps = [], []
        depth_frames: set[str] = set()
        for topic, bag_ns, message, _ in _messages(reader, [topics.rgb, topics.depth], bag):
            stamp = _header_stamp(message, bag_ns, zero_stamps, topic)
            if topic == topics.depth:
                depth_stamps.append(stamp)
                depth_frames.add(str(message.header.frame_id).lstrip("/"))
            else:
                rgb_stamps.append(stamp)
        plans = plan_frames(depth_stamps, StampIndex.from_stamps(rgb_stamps), joint_series, sync)
        if config.camera_file is None and chain and depth_frames - {chain[0]}:
            notes.append(f"{topics.depth}: frame_id {', '.join(sorted(depth_frames))} is not the camera frame "
                         f"{chain[0]} of {topics.info}; the depth is assumed registered to the rgb image anyway")
        for topic, count in sorted(zero_stamps.items()):
            notes.append(f"{topic}: {count} messages with a zero header stamp; their recording time was used")

        # Read 3: images. An earlier sweep.json (--force) goes first: it would name overwritten images.
        (out / "sweep.json").unlink(missing_ok=True)
        reasons = {p.id: p.reason for p in plans if p.reason is not None}
        written = _write_frames(reader, bag, out, topics, plans, camera, camera_source, reasons, progress)

    kept = tuple(p.id for p in plans if p.id in written)
    summary = BagImportSummary(
        bag=bag, out=out, kept=kept, dropped=MappingProxyType(reasons),
        stamps_ns=MappingProxyType({p.id: p.stamp_ns for p in plans}),
        topics=MappingProxyType(available), used=MappingProxyType(used),
        camera_source=camera_source, robot_source=robot_source, mount_chain=chain, notes=tuple(notes),
    )
    write_json_atomic(out / "import.json", summary.to_dict())
    if not kept:
        counts = Counter(_reason_kind(r) for r in reasons.values())
        raise InputError(bag, topics.depth, f"at least one depth frame with rgb and joint readings in time (reasons "
                         f"in {out / 'import.json'})", f"none of {len(plans)} kept: "
                         + ", ".join(f"{n} {kind}" for kind, n in counts.most_common()))
    if config.robot_urdf is None:
        urdf_path = out / "robot" / "robot.urdf"
        write_text_atomic(urdf_path, description)
    else:
        urdf_path = config.robot_urdf
    write_camera(out / "camera.json", camera)
    frames = [{"id": p.id, "stamp_s": p.stamp_ns / 1e9, "stamp_ns": p.stamp_ns, "joints": dict(p.joints)}
              for p in plans if p.id in written]
    sweep = {
        "format": SWEEP_FORMAT,
        "kind": config.kind,
        "object": config.object if config.kind == "object" else None,
        "robot": {"urdf": _relative(urdf_path, out), "gripper_link": gripper_link},
        "camera": "camera.json",
        "frames": frames,
        "source": {"bag": str(bag.resolve()), "import": "import.json"},
    }
    write_json_atomic(out / "sweep.json", sweep)  # written last: its presence marks a complete sweep
    read_sweep(out)  # the contract reader accepts what was written
    return summary


def _check_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise InputError(out, "--out", "a folder for the sweep", "a file")
    earlier = [name for name in ("sweep.json", "import.json") if (out / name).exists()]
    if earlier and not force:
        raise InputError(out, "--out", "a new or empty folder (or --force to overwrite the earlier import)",
                         f"a folder with {', '.join(earlier)}")


def _relative(target: Path, root: Path) -> str:
    return os.path.relpath(Path(target).resolve(), Path(root).resolve())


def _robot(bag: Path, config: BagImportConfig, description: str | None, has_description: bool, notes: list):
    """The ``RobotModel`` and the name errors give its URDF; nothing is written yet (a failed import leaves no files)."""
    from .robot import RobotModel  # torch: imported only once the bag is known to be usable

    topic = config.topics.robot_description
    if config.robot_urdf is not None:
        if has_description:
            notes.append(f"--robot {config.robot_urdf} used; the bag's {topic} ignored")
        return RobotModel(config.robot_urdf), config.robot_urdf.name
    if description is None or not description.strip():
        raise InputError(bag, "--robot", f"a URDF file, or the URDF on {topic} in the bag", "neither")
    label = f"{bag} ({topic})"
    if "package://" in description:
        notes.append(f"{topic}: mesh paths are package:// URIs; give later tools --package-path to render them")
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "robot.urdf"
        path.write_text(description)
        try:
            return RobotModel(path), "robot.urdf"
        except InputError as error:
            raise InputError(label, error.field, error.expected, error.got) from None


def _joint_series(bag: Path, topic: str, stamps: Mapping[str, array], positions: Mapping[str, array],
                  message_count: int, robot, notes: list) -> dict[str, JointSeries]:
    """The readings of the URDF's movable joints; other names are dropped with a note."""
    foreign = sorted(name for name in stamps if name not in robot.joint_names)
    stamps = {name: values for name, values in stamps.items() if name in robot.joint_names}
    if foreign:
        fixed = [n for n in foreign if n in robot.joint_types]
        notes.append(f"{topic}: joints not movable in the URDF were dropped: {', '.join(foreign)}"
                     + (f" ({', '.join(sorted(fixed))} fixed)" if fixed else ""))
    if not stamps:
        raise InputError(bag, topic, f"JointState positions named by movable joints of the URDF "
                         f"({', '.join(robot.joint_names)})", f"{message_count} messages naming "
                         f"{', '.join(foreign) or 'nothing'}")
    missing = [n for n in robot.joint_names if n not in stamps]
    if missing:
        notes.append(f"{topic}: no readings of {', '.join(missing)}; they keep the URDF zero")
    return {name: JointSeries(StampIndex.from_stamps(np.frombuffer(stamps[name], np.int64)),
                              np.frombuffer(positions[name], np.float64).copy())
            for name in robot.joint_names if name in stamps}


def _gripper_link(config: BagImportConfig, robot, urdf_label: str) -> str:
    link = config.gripper_link
    if link is None:
        raise InputError(None, "--gripper-link", f"the link of {urdf_label} that holds objects, one of "
                         f"{', '.join(robot.link_names)}", "nothing (no --preset knows this robot's)")
    if link not in robot.link_names:
        raise InputError(None, "--gripper-link", f"a link of {urdf_label}: {', '.join(robot.link_names)}", link)
    return link


def _add_tf(bag: Path, topic: str, edges: dict[str, TfEdge], message: object, static: bool) -> None:
    try:
        add_tf_message(edges, message, static)
    except ValueError as error:
        raise InputError(bag, topic, "transforms with unit quaternions", str(error)) from None


def _camera_from_bag(bag, topics: BagTopics, infos, edges, read_tf, robot, urdf_label: str, config: BagImportConfig,
                     used: dict, notes: list):
    source = f"{bag} ({topics.info})"
    if not infos:
        raise InputError(bag, topics.info, "at least one CameraInfo message (or --camera FILE)", "none")
    first = infos[0]
    for i, info in enumerate(infos[1:], start=1):
        difference = camera_info_difference(first, info)
        if difference > config.sync.intrinsics_tolerance_px:
            raise InputError(bag, topics.info, f"one calibration for the whole bag (CameraInfo messages within "
                             f"intrinsics_tolerance_px {config.sync.intrinsics_tolerance_px})",
                             f"message {i} differs from the first by {difference:.6g}")
    if not first.frame_id:
        raise InputError(bag, f"{topics.info} header.frame_id", "the camera's optical frame (or --camera FILE)", "''")
    links = frozenset(robot.link_names)
    if config.mount_link is not None and config.mount_link not in links:
        raise InputError(None, "--mount-link", f"a link of {urdf_label}: {', '.join(robot.link_names)}",
                         config.mount_link)
    try:
        mount = mount_from_tf(first.frame_id, edges, links, config.sync, config.mount_link, str(bag))
    except InputError:  # static edges alone do not reach the mount link: add /tf's
        edges = read_tf()
        mount = mount_from_tf(first.frame_id, edges, links, config.sync, config.mount_link, str(bag))
    for child in mount.chain[:-1]:
        if edges[child].static:
            used["tf_static"] = topics.tf_static
        else:
            used["tf"] = topics.tf
    camera, info_notes = camera_from_info(first, topics.rectified, mount.link, mount.T_link_camera, source)
    notes.extend(info_notes)
    intrinsics = "P (rectified)" if topics.rectified else "K, D (raw)"
    return camera, mount.chain, f"{topics.info} ({intrinsics}), mount {' -> '.join(mount.chain)} from tf"


def _write_frames(reader, bag: Path, out: Path, topics: BagTopics, plans: Sequence[FramePlan], camera: Camera,
                  camera_source: str, reasons: dict[str, str], progress) -> set[str]:
    """Writes rgb/ and depth/ PNGs of the planned frames; drops undecodable ones into ``reasons``."""
    uses = Counter(p.rgb_index for p in plans if p.reason is None)
    rgb_cache: dict[int, tuple[object, str]] = {}
    waiting: dict[int, list[tuple[FramePlan, object, str]]] = defaultdict(list)
    written: set[str] = set()
    depth_count = rgb_count = 0

    def finish(plan: FramePlan, depth: tuple[object, str], rgb: tuple[object, str]) -> None:
        try:
            rgb_image = decode_rgb(*rgb)
            depth_raw = decode_depth_raw(*depth, camera.depth_unit_m)
            if rgb_image.shape[:2] != depth_raw.shape:
                raise FrameDropped(f"size: rgb is {_size(rgb_image)}, depth is {_size(depth_raw)}")
            if (depth_raw.shape[1], depth_raw.shape[0]) != camera.size:
                raise FrameDropped(f"size: depth is {_size(depth_raw)}, the camera ({camera_source}) is "
                                   f"{camera.width}x{camera.height}")
        except FrameDropped as error:
            reasons[plan.id] = str(error)
        else:
            write_png(out / "rgb" / f"{plan.id}.png", rgb_image)
            write_png(out / "depth" / f"{plan.id}.png", depth_raw)
            written.add(plan.id)
        uses[plan.rgb_index] -= 1
        if uses[plan.rgb_index] == 0:
            rgb_cache.pop(plan.rgb_index, None)

    for topic, _, message, msgtype in _messages(reader, [topics.rgb, topics.depth], bag):
        if topic == topics.depth:
            plan = plans[depth_count]
            depth_count += 1
            if plan.reason is None:
                if plan.rgb_index in rgb_cache:
                    finish(plan, (message, msgtype), rgb_cache[plan.rgb_index])
                else:
                    waiting[plan.rgb_index].append((plan, message, msgtype))
            if progress is not None:
                progress(1)
        else:
            index = rgb_count
            rgb_count += 1
            if uses[index] > 0:
                rgb = rgb_cache[index] = (message, msgtype)
                for plan, depth_message, depth_type in waiting.pop(index, []):
                    finish(plan, (depth_message, depth_type), rgb)
    for pending in waiting.values():  # only if the bag changed between reads
        for plan, _, _ in pending:
            reasons[plan.id] = "rgb: the sampled message was not found on the second read"
    return written


def _size(image: np.ndarray) -> str:
    return f"{image.shape[1]}x{image.shape[0]}"
