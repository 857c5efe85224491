"""Bag import: ROS 1 and ROS 2 (sqlite3, MCAP) RGB-D recordings into a ``rslos3d.sweep/1`` folder.

Every depth message is a frame, stamped by its header. Every other topic is sampled at the newest
message whose stamp is at or before the depth stamp and no older than a named maximum age, never
at a message from the future; a frame without such a sample is dropped with its reason.

One module per step; only ``reader`` and ``importer`` touch files, the rest is pure:

- ``topics``: what to read (``BagTopics``, driver ``PRESETS``, ``resolve_topics``), the thresholds
  (``SyncConfig``), the import's settings (``BagImportConfig``) and its result (``BagImportSummary``).
- ``sync``: ``StampIndex`` / ``plan_frames``, each depth stamp paired with rgb and joint readings.
- ``decode``: ``decode_rgb`` / ``decode_depth_raw``, Image and CompressedImage messages to arrays.
- ``camera_info``: ``camera_from_info``, a CameraInfo to a ``Camera``.
- ``tf``: tf edges over the bag and ``mount_from_tf``, the mount's ``T_link_camera``.
- ``reader``: ``open_bag`` (rosbags' ``AnyReader``), ``bag_topics``, ``messages``, ``check_topics``.
- ``importer``: ``import_bag``, the three reads and the writing of the sweep folder.

Rotation and quaternion math lives in ``rslos3d.transforms``. The names below are re-exported so that
``from rslos3d.bag import X`` works for every public name.
"""

from __future__ import annotations

from .camera_info import CameraInfoData, camera_from_info, camera_info_data, camera_info_difference
from .decode import (
    DEPTH_ENCODINGS,
    PNG_SIGNATURE,
    RGB_ENCODINGS,
    ROS_DEPTH_UNIT_M,
    FrameDropped,
    decode_depth_raw,
    decode_rgb,
    stamp_ns,
)
from .importer import import_bag
from .reader import bag_location, bag_topics, check_topics, messages, open_bag
from .sync import FramePlan, JointSeries, StampIndex, frame_id, plan_frames, sample_at
from .tf import Mount, T_from_transform, TfEdge, add_tf_message, mount_from_tf
from .topics import (
    COMPRESSED_TYPE,
    IMAGE_TYPE,
    IMPORT_FORMAT,
    INFO_TYPE,
    JOINTS_TYPE,
    PRESETS,
    ROLES,
    STRING_TYPE,
    TF_TYPES,
    BagImportConfig,
    BagImportSummary,
    BagPreset,
    BagTopics,
    SyncConfig,
    describe_topics,
    resolve_topics,
)

__all__ = [
    "COMPRESSED_TYPE", "DEPTH_ENCODINGS", "IMAGE_TYPE", "IMPORT_FORMAT", "INFO_TYPE", "JOINTS_TYPE", "PNG_SIGNATURE",
    "PRESETS", "RGB_ENCODINGS", "ROLES", "ROS_DEPTH_UNIT_M", "STRING_TYPE", "TF_TYPES",
    "BagImportConfig", "BagImportSummary", "BagPreset", "BagTopics", "CameraInfoData", "FrameDropped", "FramePlan",
    "JointSeries", "Mount", "StampIndex", "SyncConfig", "T_from_transform", "TfEdge",
    "add_tf_message", "bag_location", "bag_topics", "camera_from_info", "camera_info_data", "camera_info_difference",
    "check_topics", "decode_depth_raw", "decode_rgb", "describe_topics", "frame_id", "import_bag", "messages",
    "mount_from_tf", "open_bag", "plan_frames", "resolve_topics", "sample_at", "stamp_ns",
]
