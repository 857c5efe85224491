"""Bag import: ROS 1, ROS 2 sqlite3 and MCAP bags written with rosbags from a synthetic sweep, read back exactly.

Feature tests build a bag from the synthetic arm sweep (rgb, depth, joints, camera, URDF) and run
the CLI end to end in ``tmp_path``; unit tests pin the pure steps (sampling, decoding, CameraInfo,
tf) on hand-made messages.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.spatial.transform import Rotation

from rslos3d.bag import (
    COMPRESSED_TYPE,
    IMAGE_TYPE,
    FrameDropped,
    StampIndex,
    SyncConfig,
    TfEdge,
    camera_from_info,
    camera_info_data,
    decode_depth_raw,
    decode_rgb,
    mount_from_tf,
    plan_frames,
    resolve_topics,
    sample_at,
)
from rslos3d.errors import InputError
from rslos3d.imageio import read_depth_raw, read_rgb
from rslos3d.import_bag import main
from rslos3d.robot import RobotModel
from rslos3d.sweep import find_sweeps, read_sweep, write_sweep_json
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


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> Synth:
    root = tmp_path_factory.mktemp("synth")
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


# --------------------------------------------------------------------------- bag writing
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


# --------------------------------------------------------------------------- feature: exact round trips
ROUND_TRIPS = [
    ("sqlite3", "16UC1", "rgb8", HSR, []),
    ("sqlite3", "32FC1", "png", HSR_RECT, ["--preset", "hsr"]),
    ("mcap", "16UC1", "bgr8", REALSENSE, ["--gripper-link", "hand_palm_link"]),
    ("mcap", "32FC1", "rgb8", HSR, []),
    ("ros1", "16UC1", "png", REALSENSE, ["--preset", "realsense", "--gripper-link", "hand_palm_link"]),
    ("ros1", "32FC1", "bgra8", HSR_RECT, []),
]


@pytest.mark.parametrize("fmt, depth_encoding, rgb_mode, topics, extra", ROUND_TRIPS,
                         ids=[f"{c[0]}-{c[1]}-{c[2]}-{c[3]['joints'].strip('/').split('/')[0]}" for c in ROUND_TRIPS])
def test_round_trip_is_exact(synth, tmp_path, fmt, depth_encoding, rgb_mode, topics, extra):
    bag = standard_bag(synth, fmt, topics, depth_encoding, rgb_mode).write(tmp_path / "bag")
    out = tmp_path / "sweep"
    assert run([bag, "--out", out, *extra]) == 0

    (sweep,) = find_sweeps([out])
    assert_frames_exact(sweep, synth, [0, 1, 2])
    camera = sweep.camera
    assert camera.size == (160, 120) and camera.depth_unit_m == 0.001
    assert np.array_equal(camera.K, synth.camera.K) and np.array_equal(camera.distortion, np.zeros(5))
    assert camera.mount_link == "head_rgbd_sensor_link"
    assert np.abs(camera.T_link_camera - synth.camera.T_link_camera).max() < 1e-9
    assert sweep.camera_ref == "camera.json"
    assert sweep.kind == "arm" and sweep.object is None
    assert sweep.robot.gripper_link == "hand_palm_link"
    assert sweep.robot.urdf == (out / "robot" / "robot.urdf").resolve()
    assert sweep.robot.urdf.read_text() == synth.urdf.read_text()
    robot = RobotModel(sweep.robot.urdf)
    assert robot.joint_vector(sweep.frames[0].joints).tolist() == [synth.joints[0][n] for n in robot.joint_names]

    report = json.loads((out / "import.json").read_text())
    assert (report["frames"], report["kept"], report["dropped"]) == (3, 3, {})
    assert report["used_topics"] == {**topics, "tf_static": "/tf_static", "robot_description": "/robot_description"}
    assert report["mount_chain"] == [OPTICAL, "head_rgbd_sensor_rgb_frame", "head_rgbd_sensor_link"]
    assert f"{topics['joints']}: joints not movable in the URDF were dropped: odom_x" in report["notes"]
    assert report["topics"][topics["depth"]] == {"type": "sensor_msgs/msg/Image", "messages": 3}


def test_sweep_json_has_the_import_layout_and_reads_back_to_the_same_bytes(synth, tmp_path):
    """sweep.json is written by ``rslos3d.sweep.write_sweep_json``: byte for byte the document the importer always
    wrote (each frame's stamp_ns next to its stamp_s, the source last), and a read and write back changes nothing."""
    bag = standard_bag(synth, "sqlite3", HSR).write(tmp_path / "bag")
    out = tmp_path / "sweep"
    assert run([bag, "--out", out]) == 0
    names = RobotModel(synth.urdf).joint_names
    expected = {
        "format": "rslos3d.sweep/1",
        "kind": "arm",
        "object": None,
        "robot": {"urdf": "robot/robot.urdf", "gripper_link": "hand_palm_link"},
        "camera": "camera.json",
        "frames": [{"id": f"{i:06d}", "stamp_s": synth.stamps_ns[i] / 1e9, "stamp_ns": synth.stamps_ns[i],
                    "joints": {name: synth.joints[i][name] for name in names}} for i in range(3)],
        "source": {"bag": str(bag.resolve()), "import": "import.json"},
    }
    written = (out / "sweep.json").read_bytes()
    assert written == (json.dumps(expected, indent=2) + "\n").encode()
    write_sweep_json(read_sweep(out))
    assert (out / "sweep.json").read_bytes() == written


def test_a_storage_file_inside_a_ros2_bag_folder_opens_the_folder(synth, tmp_path):
    bag = standard_bag(synth, "mcap", HSR).write(tmp_path / "bag")
    (storage,) = bag.glob("*.mcap")
    assert run([storage, "--out", tmp_path / "sweep"]) == 0
    assert len(read_sweep(tmp_path / "sweep").frames) == 3


# --------------------------------------------------------------------------- feature: synchronisation
def test_sync_never_uses_future_messages_and_drops_stale_frames(synth, tmp_path):
    bag = Bag("sqlite3")
    bag.string("/robot_description", T0_NS - 10**9, synth.urdf.read_text())
    bag.tf("/tf_static", T0_NS - 10**9, mount_edges(synth))
    t = [T0_NS, T0_NS + 100 * MS, T0_NS + 200 * MS, T0_NS + 350 * MS]
    decoy = [255 - image for image in synth.rgb]
    rgb_topic = HSR["rgb"]
    # rgb recorded 80 ms late, after its depth: the importer waits for it.
    late = 80 * MS
    bag.rgb(rgb_topic, t[0] - 10 * MS, synth.rgb[0], "rgb8", late)
    bag.rgb(rgb_topic, t[0] + 1 * MS, decoy[0], "rgb8", late)          # future: never used
    bag.rgb(rgb_topic, t[1] - 45 * MS, decoy[1], "rgb8", late)         # older than the right one
    bag.rgb(rgb_topic, t[1] - 30 * MS, synth.rgb[1], "rgb8", late)
    bag.rgb(rgb_topic, t[1] + 2 * MS, decoy[1], "rgb8", late)          # future
    bag.rgb(rgb_topic, t[2] - 60 * MS, decoy[2], "rgb8", late)         # too old at max age 0.05 s
    bag.rgb(rgb_topic, t[2] + 1 * MS, synth.rgb[2], "rgb8", late)      # future
    bag.rgb(rgb_topic, t[3] - 5 * MS, synth.rgb[0], "rgb8", late)
    for i in range(4):
        bag.info(HSR["info"], t[i], synth.camera)
        bag.depth(HSR["depth"], t[i], synth.depth_mm[i % 3], "16UC1")
    for i in range(3):
        right = synth.joints[i]
        bag.joints(HSR["joints"], t[i] - 20 * MS, {k: v - 0.25 for k, v in right.items()})  # older
        bag.joints(HSR["joints"], t[i] - 3 * MS, right)
        bag.joints(HSR["joints"], t[i] + 1 * MS, {k: v + 0.25 for k, v in right.items()})   # future
    path = bag.write(tmp_path / "bag")

    out = tmp_path / "sweep"
    assert run([path, "--out", out]) == 0
    sweep = read_sweep(out)
    assert_frames_exact(sweep, synth, [0, 1])
    report = json.loads((out / "import.json").read_text())
    assert report["dropped"] == {
        "000002": {"stamp_s": t[2] / 1e9,
                   "reason": "rgb: the newest image at or before the depth stamp is 0.060 s older (max age 0.050 s)"},
        "000003": {"stamp_s": t[3] / 1e9,
                   "reason": "joints: the newest head_pan_joint reading at or before the depth stamp is 0.149 s "
                             "older (max age 0.100 s) (and 9 more joints)"},
    }
    assert report["dropped_by_reason"] == {"rgb": 1, "joints": 1}

    # A longer max age admits the stale (decoy) image for frame 2, never the future one.
    assert run([path, "--out", out, "--max-age-s", "0.07", "--force"]) == 0
    sweep = read_sweep(out)
    assert [f.id for f in sweep.frames] == ["000000", "000001", "000002"]
    assert np.array_equal(sweep.load_rgb(sweep.frames[2]), decoy[2])
    assert dict(sweep.frames[2].joints) == synth.joints[2]

    # --force with nothing kept leaves no sweep.json naming the overwritten folder's images.
    assert run([path, "--out", out, "--max-age-s", "0", "--force"]) == 2
    assert not (out / "sweep.json").exists() and json.loads((out / "import.json").read_text())["kept"] == 0


def test_bad_images_drop_their_frames_with_reasons_and_compressed_depth_is_exact(synth, tmp_path):
    bag = Bag("mcap")
    bag.string("/robot_description", T0_NS - 10**9, synth.urdf.read_text())
    bag.tf("/tf_static", T0_NS - 10**9, mount_edges(synth))
    rgb_topic, depth_topic = "/cam/rgb/compressed", "/cam/depth/compressedDepth"
    small = cv2.imencode(".png", synth.rgb[2][::2, ::2, ::-1])[1].tobytes()
    rgb_payloads = [cv2.imencode(".png", synth.rgb[0][:, :, ::-1])[1].tobytes(), b"not an image", small]
    for i, stamp in enumerate(synth.stamps_ns):
        bag.info("/cam/info", stamp, synth.camera)
        bag.compressed(rgb_topic, stamp, rgb_payloads[i], "rgb8; png compressed bgr8")
        depth_png = cv2.imencode(".png", synth.depth_mm[i])[1].tobytes()
        bag.compressed(depth_topic, stamp, bytes(12) + depth_png, "16UC1; compressedDepth png")
        # A publisher that leaves header stamps at zero: the recording time stands in.
        bag.joints("/js", 0, synth.joints[i], bag_ns=stamp - 5 * MS)
    path = bag.write(tmp_path / "bag")

    out = tmp_path / "sweep"
    assert run([path, "--out", out, "--rgb-topic", rgb_topic, "--depth-topic", depth_topic, "--info-topic", "/cam/info",
                "--joints-topic", "/js", "--gripper-link", "hand_palm_link",
                "--kind", "object", "--object", "mug"]) == 0
    sweep = read_sweep(out)
    assert (sweep.kind, sweep.object) == ("object", "mug")
    assert_frames_exact(sweep, synth, [0])
    report = json.loads((out / "import.json").read_text())
    assert {k: v["reason"] for k, v in report["dropped"].items()} == {
        "000001": "rgb: a CompressedImage ('rgb8; png compressed bgr8', 12 bytes) OpenCV cannot decode",
        "000002": "size: rgb is 80x60, depth is 160x120",
    }
    assert "/js: 3 messages with a zero header stamp; their recording time was used" in report["notes"]


# --------------------------------------------------------------------------- feature: camera and robot sources
def test_camera_file_and_robot_file_replace_camera_info_tf_and_robot_description(synth, tmp_path):
    bag = standard_bag(synth, "sqlite3", REALSENSE, robot_description=False,
                       camera_topics=False).write(tmp_path / "bag")
    out = tmp_path / "sweep"
    assert run([bag, "--out", out, "--camera", synth.camera_file, "--robot", synth.urdf,
                "--gripper-link", "hand_grasp_link"]) == 0
    sweep = read_sweep(out)
    assert_frames_exact(sweep, synth, [0, 1, 2])
    assert np.array_equal(sweep.camera.K, synth.camera.K)
    assert np.array_equal(sweep.camera.T_link_camera, synth.camera.T_link_camera)
    assert sweep.camera.mount_link == synth.camera.mount_link
    assert sweep.robot.urdf == synth.urdf.resolve() and not (out / "robot").exists()
    assert sweep.robot.gripper_link == "hand_grasp_link"
    assert json.loads((out / "import.json").read_text())["camera"] == f"camera file {synth.camera_file}"


def test_mount_link_composes_the_tf_chain_and_refuses_moving_edges(synth, tmp_path, capsys):
    bag = standard_bag(synth, "ros1", HSR).write(tmp_path / "bag")
    out = tmp_path / "sweep"
    assert run([bag, "--out", out, "--mount-link", "head_tilt_link"]) == 0
    camera = read_sweep(out).camera
    assert camera.mount_link == "head_tilt_link"
    expected = make_T(t=[0.07, 0, 0]) @ synth.camera.T_link_camera
    assert np.abs(camera.T_link_camera - expected).max() < 1e-9

    capsys.readouterr()
    assert run([bag, "--out", tmp_path / "other", "--mount-link", "torso_link"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: {bag}: field 'tf': expected rigid edges")
    assert "/tf edge head_pan_link -> head_tilt_link moved by" in err
    assert not (tmp_path / "other").exists()

    assert run([bag, "--out", tmp_path / "other", "--mount-link", "camera_link"]) == 2
    assert "field '--mount-link': expected a link of robot.urdf: base_link, torso_link" in capsys.readouterr().err


def test_a_mount_published_on_tf_only_is_used_when_it_does_not_move(synth, tmp_path):
    bag = standard_bag(synth, "mcap", HSR)
    bag.items = [item for item in bag.items if item[1] != "/tf_static"]
    for stamp in synth.stamps_ns:  # a driver that republishes its frames on /tf
        bag.tf("/tf", stamp + 3 * MS, mount_edges(synth)[:2])
    path = bag.write(tmp_path / "bag")
    out = tmp_path / "sweep"
    assert run([path, "--out", out]) == 0
    camera = read_sweep(out).camera
    assert camera.mount_link == "head_rgbd_sensor_link"
    assert np.abs(camera.T_link_camera - synth.camera.T_link_camera).max() < 1e-9
    used = json.loads((out / "import.json").read_text())["used_topics"]
    assert used.get("tf") == "/tf" and "tf_static" not in used


# --------------------------------------------------------------------------- exceptions: one line, exit 2
def test_missing_topic_exits_2_with_one_line_listing_the_bag_topics(synth, tmp_path):
    bag = standard_bag(synth, "sqlite3", HSR)
    bag.items = [item for item in bag.items if item[1] != HSR["depth"]]
    path = bag.write(tmp_path / "bag")
    result = subprocess.run([sys.executable, "-m", "rslos3d.import_bag", str(path), "--out", str(tmp_path / "sweep"),
                             "--preset", "hsr"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stdout == ""
    assert result.stderr == (
        f"error: {path}: field '--depth-topic': expected a sensor_msgs/msg/Image or sensor_msgs/msg/CompressedImage "
        "topic of the bag; the bag has /hsrb/head_rgbd_sensor/rgb/camera_info "
        "(sensor_msgs/msg/CameraInfo, 3 messages), "
        "/hsrb/head_rgbd_sensor/rgb/image_rect_color (sensor_msgs/msg/Image, 3 messages), /hsrb/joint_states "
        "(sensor_msgs/msg/JointState, 3 messages), /robot_description (std_msgs/msg/String, 1 message), /tf "
        "(tf2_msgs/msg/TFMessage, 3 messages), /tf_static (tf2_msgs/msg/TFMessage, 1 message), "
        "got /hsrb/head_rgbd_sensor/depth_registered/image_rect_raw\n")
    assert not (tmp_path / "sweep").exists()


def test_configuration_errors_exit_2_before_writing(synth, tmp_path, capsys):
    bag = standard_bag(synth, "sqlite3", REALSENSE, robot_description=False).write(tmp_path / "bag")
    out = tmp_path / "sweep"
    cases = [
        ([], "field '--robot': expected a URDF file, or the URDF on /robot_description in the bag, got neither"),
        (["--robot", synth.urdf], "field '--gripper-link': expected the link of robot.urdf that holds objects, one of "
                                  "base_link, torso_link"),
        (["--robot", synth.urdf, "--gripper-link", "hand"], "field '--gripper-link': expected a link of robot.urdf"),
        (["--kind", "object"], "field '--object': expected the held object's name for an 'object' sweep, got nothing"),
        (["--max-age-s", "-1"], "field 'rgb_max_age_s': expected a finite number >= 0, got -1.0"),
        (["--preset", "none"], "field '--rgb-topic': expected a rgb topic (no preset matches this bag); the bag has "
                               "/camera/aligned_depth_to_color/image_raw"),
    ]
    for args, message in cases:
        capsys.readouterr()
        assert run([bag, "--out", out, *args]) == 2, args
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and err.count("\n") == 1, (args, err)
    assert not out.exists()  # a failed import writes nothing

    assert run([bag, "--out", out, "--robot", synth.urdf, "--gripper-link", "hand_palm_link"]) == 0
    capsys.readouterr()
    assert run([bag, "--out", out, "--robot", synth.urdf, "--gripper-link", "hand_palm_link"]) == 2
    assert "field '--out': expected a new or empty folder (or --force to overwrite the earlier import), got a folder " \
           "with sweep.json, import.json" in capsys.readouterr().err

    assert run([tmp_path / "nothing.bag", "--out", out]) == 2
    assert ("nothing.bag: expected an existing ROS 1 .bag file, ROS 2 bag folder or .mcap file, "
            "got no such file or folder") in \
        capsys.readouterr().err


def test_a_bag_without_a_single_usable_frame_says_why(synth, tmp_path, capsys):
    bag = standard_bag(synth, "sqlite3", HSR)
    bag.items = [item for item in bag.items if item[1] != HSR["rgb"]]
    bag.rgb(HSR["rgb"], synth.stamps_ns[2] + MS, synth.rgb[2], "rgb8")  # only a future image
    path = bag.write(tmp_path / "bag")
    out = tmp_path / "sweep"
    assert run([path, "--out", out]) == 2
    err = capsys.readouterr().err.splitlines()[-1]
    assert err == (f"error: {path}: field '{HSR['depth']}': expected at least one depth frame with rgb and joint "
                   f"readings in time (reasons in {out / 'import.json'}), got none of 3 kept: 3 rgb")
    reasons = {k: v["reason"] for k, v in json.loads((out / "import.json").read_text())["dropped"].items()}
    assert reasons == {f"{i:06d}": "rgb: no image at or before the depth stamp" for i in range(3)}
    assert not (out / "sweep.json").exists() and json.loads((out / "import.json").read_text())["kept"] == 0


# --------------------------------------------------------------------------- units: sampling
def test_sample_at_takes_the_newest_message_at_or_before_within_the_age():
    index = StampIndex.from_stamps([300, 100, 200, 200])  # bag order; two messages share stamp 200
    assert index.latest(99) is None
    assert index.latest(100) == (1, 0)
    assert index.latest(250) == (3, 50)   # the later of the equal stamps
    assert index.latest(10**6) == (0, 10**6 - 300)
    assert sample_at(index, 350, 50e-9, "rgb", "image") == (0, None)   # age == max age is kept
    assert sample_at(index, 351, 50e-9, "rgb", "image") == (
        None, "rgb: the newest image at or before the depth stamp is 0.000 s older (max age 0.000 s)")
    assert sample_at(index, 50, 1.0, "rgb", "image") == (None, "rgb: no image at or before the depth stamp")


def test_plan_frames_drops_duplicates_and_keeps_joints_exact():
    from rslos3d.bag import JointSeries

    rgb = StampIndex.from_stamps([0, 10 * MS, 20 * MS])
    joints = {"a": JointSeries(StampIndex.from_stamps([0, 15 * MS]), np.array([0.5, 1.25])),
              "b": JointSeries(StampIndex.from_stamps([5 * MS]), np.array([np.nan]))}
    plans = plan_frames([10 * MS, 10 * MS, 16 * MS, 3 * MS], rgb, joints, SyncConfig())
    assert [(p.id, p.rgb_index, p.reason) for p in plans] == [
        ("000000", None, "joints: the b reading at or before the depth stamp is nan"),
        ("000001", None, "duplicate: the same depth stamp as frame 000000"),
        ("000002", None, "joints: the b reading at or before the depth stamp is nan"),
        ("000003", None, "joints: no b reading at or before the depth stamp"),
    ]
    plans = plan_frames([16 * MS], rgb, {"a": joints["a"]}, SyncConfig())
    assert (plans[0].rgb_index, dict(plans[0].joints), plans[0].reason) == (1, {"a": 1.25}, None)


# --------------------------------------------------------------------------- units: decoding
def _image(encoding: str, pixels: np.ndarray, step_pad: int = 0, bigendian: bool = False):
    bag = Bag("sqlite3")
    bag.image("/x", 0, pixels, encoding, step_pad=step_pad, bigendian=bigendian)
    return bag.items[0][3]


def test_decode_rgb_reads_every_supported_encoding_and_row_padding():
    rgb = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    alpha = np.full((5, 7, 1), 9, np.uint8)
    cases = {"rgb8": rgb, "bgr8": rgb[:, :, ::-1], "rgba8": np.dstack([rgb, alpha]),
             "bgra8": np.dstack([rgb[:, :, ::-1], alpha])}
    for encoding, pixels in cases.items():
        decoded = decode_rgb(_image(encoding, np.ascontiguousarray(pixels), step_pad=3), IMAGE_TYPE)
        assert decoded.dtype == np.uint8 and np.array_equal(decoded, rgb), encoding
    gray = rgb[:, :, 0].copy()
    assert np.array_equal(decode_rgb(_image("mono8", gray), IMAGE_TYPE), np.dstack([gray] * 3))
    with pytest.raises(FrameDropped, match=r"^rgb: unsupported encoding 'yuv422' \(expected one of rgb8, bgr8"):
        decode_rgb(_image("yuv422", rgb[:, :, :2].copy()), IMAGE_TYPE)
    short = _image("rgb8", rgb)
    short.data = short.data[:-1]
    with pytest.raises(FrameDropped, match=r"^rgb: 104 bytes for a 7x5 rgb8 image with step 21 \(expected step >= 21 "
                                           r"and 105 bytes\)$"):
        decode_rgb(short, IMAGE_TYPE)


def test_decode_depth_converts_units_endianness_and_no_readings():
    depth_mm = np.array([[0, 1, 1234], [65535, 400, 7]], dtype=np.uint16)
    assert np.array_equal(decode_depth_raw(_image("16UC1", depth_mm.astype(">u2"), bigendian=True), IMAGE_TYPE, 0.001),
                          depth_mm)
    assert np.array_equal(decode_depth_raw(_image("16UC1", depth_mm, step_pad=2), IMAGE_TYPE, 0.0001),
                          [[0, 10, 12340], [0, 4000, 70]])  # 65.535 m does not fit in 0.1 mm units
    depth_m = np.array([[np.nan, 0.0, -1.0], [np.inf, 1.2344, 0.0015]], dtype=np.float32)
    assert np.array_equal(decode_depth_raw(_image("32FC1", depth_m), IMAGE_TYPE, 0.001), [[0, 0, 0], [0, 1234, 2]])
    with pytest.raises(FrameDropped, match=r"^depth: unsupported encoding '8UC1'"):
        decode_depth_raw(_image("8UC1", depth_mm.astype(np.uint8)), IMAGE_TYPE, 0.001)


# --------------------------------------------------------------------------- units: CameraInfo and tf
def _info(fmt: str, K, D, P, model="plumb_bob"):
    bag = Bag(fmt)
    camera = type("C", (), {"K": np.asarray(K, float), "width": 64, "height": 48})
    bag.info("/i", 0, camera, np.asarray(P, float))
    message = bag.items[0][3]
    setattr(message, "D" if bag.ros1 else "d", np.asarray(D, float))
    message.distortion_model = model
    return camera_info_data(message)


@pytest.mark.parametrize("fmt", ["sqlite3", "ros1"])
def test_camera_from_info_uses_P_for_rectified_and_K_D_for_raw_images(fmt):
    K = [[50.0, 0, 31.5], [0, 51.0, 23.5], [0, 0, 1]]
    P = [[48.0, 0, 30.0, 0], [0, 49.0, 22.0, 0], [0, 0, 1, 0]]
    D = [0.1, -0.2, 0.001, 0.002, 0.03]
    info = _info(fmt, K, D, P)
    assert info.frame_id == OPTICAL and (info.width, info.height) == (64, 48)
    rectified, notes = camera_from_info(info, True, "base", np.eye(4), "bag (/i)")
    assert rectified.K.tolist() == [row[:3] for row in P] and rectified.distortion.tolist() == [0] * 5 and notes == ()
    raw, _ = camera_from_info(info, False, "base", np.eye(4), "bag (/i)")
    assert raw.K.tolist() == K and raw.distortion.tolist() == D
    with pytest.raises(InputError, match=r"^bag \(/i\): field 'distortion_model': expected plumb_bob or "
                                         r"rational_polynomial .*, got 'equidistant' with 4 coefficients$"):
        camera_from_info(_info(fmt, K, D[:4], P, "equidistant"), False, "base", np.eye(4), "bag (/i)")


def test_mount_from_tf_stops_at_the_nearest_urdf_link_and_names_a_broken_chain():
    T_a_b = make_T(rot("x", 0.5), [1, 2, 3])
    T_b_c = make_T(rot("z", -1.0), [0.1, 0, 0])
    edges = {"b": TfEdge("a", "b", T_a_b, True), "c": TfEdge("b", "c", T_b_c, True)}
    mount = mount_from_tf("c", edges, {"a", "root"}, SyncConfig())
    assert mount.link == "a" and mount.chain == ("c", "b", "a")
    assert np.abs(mount.T_link_camera - T_a_b @ T_b_c).max() < 1e-15
    assert mount_from_tf("a", edges, {"a"}, SyncConfig()).T_link_camera.tolist() == np.eye(4).tolist()
    with pytest.raises(InputError, match=r"the chain c -> b -> a ends there; tf frames: a, b, c$"):
        mount_from_tf("c", edges, {"a"}, SyncConfig(), mount_link="root", source="bag")


def test_resolve_topics_detects_presets_and_applies_overrides():
    available = {t: ("x", 1) for t in HSR.values()}
    topics, name = resolve_topics("bag", available)
    assert name == "hsr" and (topics.rgb, topics.depth, topics.info, topics.joints) == tuple(HSR.values())
    assert topics.rectified  # image_rect_color
    topics, name = resolve_topics("bag", available, "realsense", {"rgb": "/camera/color/image_raw/compressed"})
    assert name == "realsense" and topics.rgb == "/camera/color/image_raw/compressed" and not topics.rectified
    assert topics.depth == "/camera/aligned_depth_to_color/image_raw"  # the first candidate when none is present
    assert resolve_topics("bag", {}, None, dict(HSR_RECT))[0].depth == HSR_RECT["depth"]


# --------------------------------------------------------------------------- feature: recordings cut short, plain .mcap
def long_synth(synth: Synth, frames: int) -> Synth:
    """``synth``'s 3 frames repeated to ``frames`` frames, 100 ms apart (a sweep long enough to cut in half)."""
    pick = [i % len(synth.rgb) for i in range(frames)]
    return replace(synth, rgb=[synth.rgb[i] for i in pick], depth_mm=[synth.depth_mm[i] for i in pick],
                   joints=[synth.joints[i] for i in pick], stamps_ns=[T0_NS + k * 100 * MS for k in range(frames)])


def _mcap_file(bag_folder: Path) -> Path:
    (storage,) = bag_folder.glob("*.mcap")
    return storage


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_a_half_mcap_imports_the_frames_before_the_cut_exactly(synth, tmp_path, compression, capsys):
    """A ROS 2 MCAP bag cut at 50 % of its bytes (a crash mid-recording): the frames before the cut are imported,
    identical to the same frames of the whole bag, and import.json / the console say what was lost."""
    frames = 20
    data = long_synth(synth, frames)
    bag = standard_bag(data, "mcap", HSR).write(tmp_path / "whole", zstd_chunks=compression == "zstd")
    assert run([bag, "--out", tmp_path / "whole_sweep"]) == 0
    whole = read_sweep(tmp_path / "whole_sweep")
    assert len(whole.frames) == frames

    cut = tmp_path / "cut"
    shutil.copytree(bag, cut)  # metadata.yaml and all: what the recorder left, rosbags refuses it (no end magic)
    storage = _mcap_file(bag).read_bytes()
    _mcap_file(cut).write_bytes(storage[: len(storage) // 2])
    capsys.readouterr()
    assert run([cut, "--out", tmp_path / "cut_sweep"]) == 0
    console = capsys.readouterr().out
    half = read_sweep(tmp_path / "cut_sweep")
    assert len(half.frames) >= 0.45 * frames
    assert [f.id for f in half.frames] == [f.id for f in whole.frames[: len(half.frames)]]
    for mine, theirs in zip(half.frames, whole.frames):
        assert mine.joints == theirs.joints and mine.stamp_s == theirs.stamp_s
        assert np.array_equal(half.load_rgb(mine), whole.load_rgb(theirs))
        assert np.array_equal(read_depth_raw(half.depth_path(mine.id)), read_depth_raw(whole.depth_path(theirs.id)))
    assert np.array_equal(half.camera.K, whole.camera.K)
    report = json.loads((tmp_path / "cut_sweep" / "import.json").read_text())
    (recovered,) = report["recovered"]
    assert recovered["file"] == str(_mcap_file(cut)) and "cut" in recovered["why"]
    assert recovered["last_s"] < whole.frames[-1].stamp_s
    assert "is cut short" in console and "frames after the cut are lost" in console


def test_a_plain_mcap_file_imports_like_its_bag_folder(synth, tmp_path):
    """A lone .mcap (as Foxglove and the mcap CLI write them, no metadata.yaml) is read front to back: the same sweep
    as rosbags gives for the bag folder, with the same topic options."""
    bag = standard_bag(synth, "mcap", REALSENSE).write(tmp_path / "bag")
    lone = tmp_path / "recording.mcap"
    shutil.copyfile(_mcap_file(bag), lone)
    assert run([bag, "--out", tmp_path / "from_folder", "--gripper-link", "hand_palm_link"]) == 0
    assert run([lone, "--out", tmp_path / "from_file", "--gripper-link", "hand_palm_link"]) == 0
    folder, file = read_sweep(tmp_path / "from_folder"), read_sweep(tmp_path / "from_file")
    for name in ("rgb", "depth"):
        assert [p.read_bytes() for p in sorted((tmp_path / "from_folder" / name).iterdir())] == \
               [p.read_bytes() for p in sorted((tmp_path / "from_file" / name).iterdir())]
    assert [f.joints for f in folder.frames] == [f.joints for f in file.frames]
    assert np.array_equal(folder.camera.T_link_camera, file.camera.T_link_camera)
    report = json.loads((tmp_path / "from_file" / "import.json").read_text())
    assert report["recovered"] == [] and report["topics"] == json.loads(
        (tmp_path / "from_folder" / "import.json").read_text())["topics"]
    assert run([lone, "--out", tmp_path / "x", "--rgb-topic", "/nope"]) == 2  # the same topic options and errors


def test_an_import_killed_at_any_point_leaves_the_sweep_whole_or_absent(synth, tmp_path):
    """kill -9 during an import (the bag read, frames written, the renames): the sweep folder is either absent or a
    whole sweep equal to a finished import's, and the next run finishes (what the killed one left is cleared)."""
    frames = 20
    bag = standard_bag(long_synth(synth, frames), "mcap", HSR).write(tmp_path / "bag")
    command = [sys.executable, "-m", "rslos3d.import_bag", str(bag), "--out"]
    started = time.monotonic()
    assert subprocess.run(command + [str(tmp_path / "whole")], capture_output=True).returncode == 0
    duration_s = time.monotonic() - started
    whole = read_sweep(tmp_path / "whole")
    for k, fraction in enumerate((0.4, 0.6, 0.75, 0.9, 0.97)):
        out = tmp_path / f"killed_{k}"
        process = subprocess.Popen(command + [str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(fraction * duration_s)
        process.send_signal(signal.SIGKILL)
        process.wait()
        if out.exists():  # finished before the kill: whole
            sweep = read_sweep(out)
            assert [f.id for f in sweep.frames] == [f.id for f in whole.frames]
            assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in (tmp_path / "whole").iterdir())
        assert subprocess.run(command + [str(out), "--force"], capture_output=True).returncode == 0
        assert len(read_sweep(out).frames) == frames
        assert not list(tmp_path.glob(f".killed_{k}.*"))  # nothing of the killed run is left behind


@pytest.mark.parametrize("fmt", ["sqlite3", "mcap"])
@pytest.mark.parametrize("metadata", ["missing", "stale"])
def test_a_ros2_bag_without_a_usable_metadata_yaml_imports_from_its_storage(synth, tmp_path, fmt, metadata):
    """The recorder died before (re)writing metadata.yaml: the storage files are read directly (sqlite3 through its
    tables, MCAP front to back), giving the sweep the whole bag gives, and import.json says why."""
    bag = standard_bag(synth, fmt, HSR).write(tmp_path / "bag")
    assert run([bag, "--out", tmp_path / "with_metadata"]) == 0
    (storage,) = [p for p in bag.iterdir() if p.suffix in (".db3", ".mcap")]
    if metadata == "missing":
        (bag / "metadata.yaml").unlink()
    else:  # a later split file the metadata of the earlier one does not list
        storage.rename(bag / f"later_split{storage.suffix}")
    assert run([bag, "--out", tmp_path / "without"]) == 0
    for name in ("rgb", "depth"):
        assert [p.read_bytes() for p in sorted((tmp_path / "with_metadata" / name).iterdir())] == \
               [p.read_bytes() for p in sorted((tmp_path / "without" / name).iterdir())]
    assert [f.joints for f in read_sweep(tmp_path / "with_metadata").frames] == \
           [f.joints for f in read_sweep(tmp_path / "without").frames]
    notes = json.loads((tmp_path / "without" / "import.json").read_text())["notes"]
    expected = "no metadata.yaml" if metadata == "missing" else "metadata.yaml is stale: it does not list later_split"
    assert any("read record by record, without its index or metadata" in n and expected in n for n in notes), notes


def test_a_ros1_bag_cut_short_is_reindexed_in_memory(synth, tmp_path, capsys):
    """A ROS 1 bag without its index (cut at 60 %: a crash before the recorder closed it) is read front to back, as
    ``rosbag reindex`` would: the frames before the cut come out as the whole bag's, import.json says what was cut."""
    frames = 12
    bag = standard_bag(long_synth(synth, frames), "ros1", HSR).write(tmp_path / "whole")
    assert run([bag, "--out", tmp_path / "whole_sweep"]) == 0
    whole = read_sweep(tmp_path / "whole_sweep")
    cut = tmp_path / "cut.bag"
    data = bag.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    assert run([cut, "--out", tmp_path / "cut_sweep"]) == 0
    part = read_sweep(tmp_path / "cut_sweep")
    assert 0.45 * frames <= len(part.frames) < frames
    for mine, theirs in zip(part.frames, whole.frames):
        assert mine.id == theirs.id and mine.joints == theirs.joints
        assert np.array_equal(part.load_rgb(mine), whole.load_rgb(theirs))
        assert np.array_equal(read_depth_raw(part.depth_path(mine.id)), read_depth_raw(whole.depth_path(theirs.id)))
    (recovered,) = json.loads((tmp_path / "cut_sweep" / "import.json").read_text())["recovered"]
    assert "cut inside" in recovered["why"] and recovered["last_s"] < whole.frames[-1].stamp_s


def test_the_storage_readers_register_message_types_rosbags_does_not_know(tmp_path):
    """A custom message type, recorded with its definition: read back from a sqlite3 folder without metadata.yaml
    (message_definitions table) and from a plain .mcap (channel schema), as rosbags' own reader gives it."""
    from rslos3d.bag import messages, open_bag

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg("float64 gain\nstring[] names", "my_pkg/msg/Tuning"))
    message = store.types["my_pkg/msg/Tuning"](gain=2.5, names=["a", "b"])
    read = {}
    for fmt in ("sqlite3", "mcap"):
        path = tmp_path / fmt
        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        with Writer2(path, version=9, storage_plugin=plugin) as writer:
            connection = writer.add_connection("/tuning", "my_pkg/msg/Tuning", typestore=store)
            writer.write(connection, 10**9, store.serialize_cdr(message, "my_pkg/msg/Tuning"))
        (path / "metadata.yaml").unlink()
        bag = path if fmt == "sqlite3" else next(path.glob("*.mcap"))
        with open_bag(bag) as reader:
            assert type(reader).__name__ != "AnyReader"  # the storage read directly
            ((topic, stamp, got, msgtype),) = list(messages(reader, ["/tuning"], bag))
        read[fmt] = (topic, stamp, got.gain, list(got.names), msgtype)
    assert read["sqlite3"] == read["mcap"] == ("/tuning", 10**9, 2.5, ["a", "b"], "my_pkg/msg/Tuning")
