"""What the bag tests share: a synthetic arm sweep as arrays (``Synth``) and a bag writer over rosbags' own writers
(``Bag``, ``standard_bag``), so every bag here is made from frames whose pixels, joints and stamps are known exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.spatial.transform import Rotation

from rslos3d.bag import COMPRESSED_TYPE, IMAGE_TYPE
from rslos3d.imageio import read_depth_raw, read_rgb
from rslos3d.import_bag import main
from rslos3d.sweep import read_sweep
from rslos3d.synth.__main__ import main as synth_main
from rslos3d.transforms import inv_T, make_T

REPO = Path(__file__).resolve().parents[1]
T0_NS = 1_700_000_000 * 10**9  # a realistic epoch: stamps must survive being large
MS = 1_000_000
OPTICAL = "head_rgbd_sensor_rgb_optical_frame"

HSR = {"rgb": "/hsrb/head_rgbd_sensor/rgb/image_rect_color",
       "depth": "/hsrb/head_rgbd_sensor/depth_registered/image_raw",
       "info": "/hsrb/head_rgbd_sensor/rgb/camera_info", "joints": "/hsrb/joint_states"}
HSR_RECT = dict(HSR, depth="/hsrb/head_rgbd_sensor/depth_registered/image_rect_raw")
REALSENSE = {"rgb": "/camera/color/image_raw", "depth": "/camera/aligned_depth_to_color/image_raw",
             "info": "/camera/color/camera_info", "joints": "/joint_states"}


def rot(axis: str, angle: float) -> np.ndarray:
    return Rotation.from_euler(axis, angle).as_matrix()


@dataclass
class Synth:
    """The synthetic arm sweep as arrays: what every bag here is made from."""

    root: Path
    rgb: list[np.ndarray]        # (H, W, 3) uint8 RGB
    depth_mm: list[np.ndarray]   # (H, W) uint16 mm
    joints: list[dict]
    stamps_ns: list[int]
    camera: object
    camera_file: Path
    urdf: Path

    @property
    def T_link_mid(self) -> np.ndarray:
        """head_rgbd_sensor_link -> an intermediate (non-URDF) sensor frame, as a driver's static tf has it."""
        return make_T(rot("z", 0.3) @ rot("x", -0.2), [0.01, -0.02, 0.03])

    @property
    def T_mid_camera(self) -> np.ndarray:
        return inv_T(self.T_link_mid) @ self.camera.T_link_camera


def make_synth(root: Path) -> Synth:
    """The synthetic arm sweep (160x120, 3 frames) rendered into ``root`` and read back as arrays."""
    assert synth_main(["--out", str(root), "--frames", "3", "--size", "160x120", "--objects", "mug",
                       "--arm-sweeps", "1", "--background-frames", "1"]) == 0
    sweep = read_sweep(root / "sweeps" / "arm_00")
    frames = sweep.frames
    return Synth(
        root=root,
        rgb=[read_rgb(sweep.rgb_path(f.id)) for f in frames],
        depth_mm=[read_depth_raw(sweep.depth_path(f.id)) for f in frames],
        joints=[dict(f.joints) for f in frames],
        stamps_ns=[T0_NS + round(f.stamp_s * 1e9) for f in frames],
        camera=sweep.camera,
        camera_file=root / "calib" / "demo_head_camera.json",
        urdf=sweep.robot.urdf,
    )


class Bag:
    """Messages for one bag, written in recording-time order by rosbags' own writers."""

    def __init__(self, fmt: str):
        self.fmt = fmt
        self.ros1 = fmt == "ros1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if self.ros1:  # Noetic's store lacks tf2_msgs
            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                "tf2_msgs/msg/TFMessage"))
        self.T = self.ts.types
        self.items: list[tuple[int, str, str, object]] = []

    def header(self, stamp_ns: int, frame_id: str = OPTICAL):
        fields = {"stamp": self.T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                  "frame_id": frame_id}
        if self.ros1:
            fields["seq"] = 0
        return self.T["std_msgs/msg/Header"](**fields)

    def add(self, topic: str, msgtype: str, bag_ns: int, message) -> None:
        self.items.append((bag_ns, topic, msgtype, message))

    def image(self, topic, stamp_ns, pixels: np.ndarray, encoding: str, bag_delay_ns=20 * MS, step_pad=0,
              bigendian=False):
        height, width = pixels.shape[:2]
        row = pixels.reshape(height, -1).view(np.uint8)
        if step_pad:
            row = np.hstack([row, np.full((height, step_pad), 7, np.uint8)])
        message = self.T[IMAGE_TYPE](header=self.header(stamp_ns), height=height, width=width, encoding=encoding,
                                     is_bigendian=int(bigendian), step=row.shape[1],
                                     data=np.ascontiguousarray(row).reshape(-1))
        self.add(topic, IMAGE_TYPE, stamp_ns + bag_delay_ns, message)

    def compressed(self, topic, stamp_ns, data: bytes, fmt: str, bag_delay_ns=20 * MS):
        message = self.T[COMPRESSED_TYPE](header=self.header(stamp_ns), format=fmt,
                                          data=np.frombuffer(data, np.uint8).copy())
        self.add(topic, COMPRESSED_TYPE, stamp_ns + bag_delay_ns, message)

    def rgb(self, topic, stamp_ns, rgb: np.ndarray, mode: str, bag_delay_ns=20 * MS):
        if mode == "png":
            png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes()
            self.compressed(topic, stamp_ns, png, "rgb8; png compressed bgr8", bag_delay_ns)
        else:
            pixels = {"rgb8": rgb, "bgr8": rgb[:, :, ::-1],
                      "bgra8": np.dstack([rgb[:, :, ::-1], np.full(rgb.shape[:2], 255, np.uint8)])}[mode]
            self.image(topic, stamp_ns, np.ascontiguousarray(pixels), mode, bag_delay_ns)

    def depth(self, topic, stamp_ns, depth_mm: np.ndarray, encoding: str):
        if encoding == "16UC1":
            self.image(topic, stamp_ns, depth_mm.astype("<u2"), "16UC1")
        else:
            depth_m = np.where(depth_mm > 0, depth_mm * 0.001, np.nan).astype("<f4")
            self.image(topic, stamp_ns, depth_m, "32FC1")

    def info(self, topic, stamp_ns, camera, P=None):
        K = camera.K
        P = np.hstack([K, np.zeros((3, 1))]) if P is None else P
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        arrays = (np.zeros(5), K.reshape(-1).astype(float), np.eye(3).reshape(-1), P.reshape(-1).astype(float))
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        message = self.T["sensor_msgs/msg/CameraInfo"](
            header=self.header(stamp_ns), height=camera.height, width=camera.width, distortion_model="plumb_bob",
            binning_x=0, binning_y=0, roi=roi, **dict(zip(names, arrays)))
        self.add(topic, "sensor_msgs/msg/CameraInfo", stamp_ns + 20 * MS, message)

    def joints(self, topic, stamp_ns, values: dict, bag_ns=None):
        message = self.T["sensor_msgs/msg/JointState"](
            header=self.header(stamp_ns, ""), name=list(values), position=np.array(list(values.values()), float),
            velocity=np.zeros(0), effort=np.zeros(0))
        self.add(topic, "sensor_msgs/msg/JointState", stamp_ns + 2 * MS if bag_ns is None else bag_ns, message)

    def tf(self, topic, stamp_ns, edges):
        transforms = []
        for parent, child, T in edges:
            x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
            transform = self.T["geometry_msgs/msg/Transform"](
                translation=self.T["geometry_msgs/msg/Vector3"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                rotation=self.T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w))
            transforms.append(self.T["geometry_msgs/msg/TransformStamped"](
                header=self.header(stamp_ns, parent), child_frame_id=child, transform=transform))
        self.add(topic, "tf2_msgs/msg/TFMessage", stamp_ns, self.T["tf2_msgs/msg/TFMessage"](transforms=transforms))

    def string(self, topic, bag_ns, text):
        self.add(topic, "std_msgs/msg/String", bag_ns, self.T["std_msgs/msg/String"](data=text))

    def write(self, path: Path, zstd_chunks: bool = False) -> Path:
        items = sorted(self.items, key=lambda item: item[0])
        if self.ros1:
            path = path.with_suffix(".bag")
            writer = Writer1(path)
            serialize = self.ts.serialize_ros1
        else:
            plugin = StoragePlugin.MCAP if self.fmt == "mcap" else StoragePlugin.SQLITE3
            writer = Writer2(path, version=9, storage_plugin=plugin)
            if zstd_chunks:  # MCAP chunks compressed with zstd, as ros2 bag record's storage presets do
                writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            serialize = self.ts.serialize_cdr
        writer.open()
        connections = {}
        for bag_ns, topic, msgtype, message in items:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=self.ts)
            writer.write(connections[topic], bag_ns, serialize(message, msgtype))
        writer.close()
        return path


def mount_edges(synth: Synth) -> list:
    """/tf_static: the camera's driver frames under head_rgbd_sensor_link, plus URDF fixed joints
    (robot_state_publisher)."""
    return [("head_rgbd_sensor_link", "head_rgbd_sensor_rgb_frame", synth.T_link_mid),
            ("head_rgbd_sensor_rgb_frame", OPTICAL, synth.T_mid_camera),
            ("head_tilt_link", "head_rgbd_sensor_link", make_T(t=[0.07, 0, 0])),
            ("base_link", "torso_link", make_T(t=[-0.04, 0, 0.26]))]


def standard_bag(synth: Synth, fmt: str, topics: dict, depth_encoding="16UC1", rgb_mode="rgb8", *,
                 robot_description=True, camera_topics=True) -> Bag:
    """The arm sweep as a robot records it: rgb 10 ms before depth, joints 5 ms before, a foreign joint, moving
    head tf."""
    bag = Bag(fmt)
    if robot_description:
        bag.string("/robot_description", T0_NS - 10**9, synth.urdf.read_text())
    if camera_topics:
        bag.tf("/tf_static", T0_NS - 10**9, mount_edges(synth))
    for i, stamp in enumerate(synth.stamps_ns):
        joints = synth.joints[i]
        if camera_topics:
            bag.info(topics["info"], stamp, synth.camera)
            pan = make_T(rot("z", joints["head_pan_joint"]), [0, 0, 0.96])
            tilt = make_T(rot("y", joints["head_tilt_joint"]), [0, 0, 0.08])
            bag.tf("/tf", stamp, [("torso_link", "head_pan_link", pan), ("head_pan_link", "head_tilt_link", tilt)])
        bag.depth(topics["depth"], stamp, synth.depth_mm[i], depth_encoding)
        bag.rgb(topics["rgb"], stamp - 10 * MS, synth.rgb[i], rgb_mode)
        bag.joints(topics["joints"], stamp - 5 * MS, {**joints, "odom_x": 1.5})
    return bag


def run(args: list) -> int:
    return main([str(a) for a in args])


def assert_frames_exact(sweep, synth: Synth, indices, ids=None) -> None:
    assert [f.id for f in sweep.frames] == (ids or [f"{i:06d}" for i in indices])
    for frame, i in zip(sweep.frames, indices):
        rgb = sweep.load_rgb(frame)
        raw = read_depth_raw(sweep.depth_path(frame.id))
        assert rgb.dtype == np.uint8 and np.array_equal(rgb, synth.rgb[i])
        assert raw.dtype == np.uint16 and np.array_equal(raw, synth.depth_mm[i])
        assert dict(frame.joints) == synth.joints[i]
        assert frame.extra["stamp_ns"] == synth.stamps_ns[i]
        assert frame.stamp_s == synth.stamps_ns[i] / 1e9
        sweep.load_depth_m(frame)  # sizes match the camera
