"""Bag import: ROS 1, ROS 2 sqlite3 and MCAP bags written with rosbags from a synthetic sweep, read back exactly.

Feature tests build a bag from the synthetic arm sweep (rgb, depth, joints, camera, URDF; ``bag_writing``) and run the
CLI end to end in ``tmp_path``. The pure steps: tests/test_bag_units.py; recordings cut short, plain .mcap files and
killed imports: tests/test_bag_recovery.py.
"""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from bag_writing import (
    HSR,
    HSR_RECT,
    MS,
    OPTICAL,
    REALSENSE,
    REPO,
    T0_NS,
    Bag,
    assert_frames_exact,
    mount_edges,
    run,
    standard_bag,
)

from rslos3d.robot import RobotModel
from rslos3d.sweep import find_sweeps, read_sweep, write_sweep_json
from rslos3d.transforms import make_T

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
