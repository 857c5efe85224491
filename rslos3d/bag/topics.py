"""Configuration of a bag import: topics and their message types, driver presets, sync thresholds, the summary."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

from ..errors import InputError
from ..sweep import SWEEP_KINDS

IMPORT_FORMAT = "rslos3d.bag_import/1"
IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
JOINTS_TYPE = "sensor_msgs/msg/JointState"
#: tf2's message, and ROS 1's pre-tf2 one (same layout).
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
STRING_TYPE = "std_msgs/msg/String"

ROLES = ("rgb", "depth", "info", "joints")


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
        recovered: per storage file cut short (a crash, a full disk): where the readable part ends, the messages
            and time range read from it; empty for a whole bag.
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
    recovered: tuple[dict, ...] = ()

    def to_dict(self) -> dict:
        """The ``import.json`` object."""
        return {
            "format": IMPORT_FORMAT,
            "bag": str(self.bag),
            "frames": len(self.stamps_ns),
            "kept": len(self.kept),
            "dropped": {i: {"stamp_s": self.stamps_ns[i] / 1e9, "reason": r} for i, r in self.dropped.items()},
            "dropped_by_reason": dict(Counter(reason_kind(r) for r in self.dropped.values())),
            "used_topics": dict(self.used),
            "topics": {t: {"type": typ, "messages": n} for t, (typ, n) in self.topics.items()},
            "camera": self.camera_source,
            "mount_chain": list(self.mount_chain),
            "robot": self.robot_source,
            "notes": list(self.notes),
            "recovered": list(self.recovered),
        }


def reason_kind(reason: str) -> str:
    """The kind of a drop reason: its text before the first ':' ('rgb', 'joints', 'duplicate', 'size', ...)."""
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
