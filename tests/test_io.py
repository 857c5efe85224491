"""Camera and sweep files: round trips, ROS CameraInfo import, lazy loading, and bad input named clearly."""

from __future__ import annotations

import json
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pytest

from rslos3d.camera import Camera, read_camera, read_ros_camera_info, write_camera
from rslos3d.errors import InputError
from rslos3d.imageio import write_png
from rslos3d.robot import RobotModel
from rslos3d.sweep import (
    FrameRecord,
    Sweep,
    find_sweeps,
    read_sweep,
    sweep_to_dict,
    write_sweep_json,
)

K = [[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]]


def _camera_dict(**changes) -> dict:
    data = {"format": "rslos3d.camera/1", "width": 64, "height": 48, "K": K, "distortion": [0, 0, 0, 0, 0],
            "depth_unit_m": 0.001, "mount": {"link": "base", "T_link_camera": np.eye(4).tolist()}}
    data.update(changes)
    return data


def _write_sweep(root: Path, urdf: Path, n_frames: int = 2, size=(64, 48), depth_dtype=np.uint16, joints=None) -> Path:
    (root / "calib").mkdir(parents=True, exist_ok=True)
    (root / "calib" / "cam.json").write_text(json.dumps(_camera_dict()))
    sweep_dir = root / "sweeps" / "arm_00"
    frames = []
    for i in range(n_frames):
        frame_id = f"{i:06d}"
        write_png(sweep_dir / "rgb" / f"{frame_id}.png", np.full((48, 64, 3), 100 + i, np.uint8))
        write_png(sweep_dir / "depth" / f"{frame_id}.png",
                  np.full((size[1], size[0]), (1000 + i) % np.iinfo(depth_dtype).max, depth_dtype))
        frames.append({"id": frame_id, "stamp_s": i * 0.1, "joints": joints or {"shoulder": 0.1 * i}})
    data = {"format": "rslos3d.sweep/1", "kind": "arm", "object": None,
            "robot": {"urdf": str(urdf), "gripper_link": "tip"}, "camera": "../../calib/cam.json", "frames": frames}
    (sweep_dir / "sweep.json").write_text(json.dumps(data))
    return sweep_dir


def test_camera_round_trip(tmp_path):
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.3]
    camera = Camera(64, 48, np.array(K), np.array([0.1, 0, 0, 0, 0]), 0.0005, "head", T)
    write_camera(tmp_path / "c.json", camera)
    back = read_camera(tmp_path / "c.json")
    assert (back.width, back.height, back.mount_link, back.depth_unit_m) == (64, 48, "head", 0.0005)
    np.testing.assert_allclose(back.K, camera.K)
    np.testing.assert_allclose(back.T_link_camera, T)
    assert json.loads((tmp_path / "c.json").read_text())["format"] == "rslos3d.camera/1"


def test_resized_camera_scales_intrinsics():
    camera = Camera(640, 480, np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]]))
    half = camera.resized(320, 240)
    np.testing.assert_allclose(half.K, [[262.5, 0, 159.5], [0, 262.5, 119.5], [0, 0, 1]])


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"format": "rslos3d.camera/2"}, r"c.json: field 'format': expected 'rslos3d.camera/1'"),
        ({"K": [[1, 2], [3, 4]]}, r"c.json: field 'K': expected a 3x3 array"),
        ({"K": [[0, 0, 1], [0, 5, 1], [0, 0, 1]]}, r"c.json: field 'K': expected .* fx, fy > 0"),
        ({"distortion": [1, 2, 3]}, r"c.json: field 'distortion': expected"),
        ({"depth_unit_m": -1}, r"c.json: field 'depth_unit_m': expected a positive number"),
        ({"width": "640"}, r"c.json: field 'width/height': expected positive integers"),
        ({"mount": {"link": "x", "T_link_camera": np.diag([2.0, 1, 1, 1]).tolist()}},
         r"c.json: field 'mount.T_link_camera': expected a rotation"),
        ({"mount": {"link": "x"}}, r"c.json: field 'mount': expected an object with 'link' and 'T_link_camera'"),
    ],
)
def test_bad_camera_files_name_file_and_field(tmp_path, changes, match):
    path = tmp_path / "c.json"
    path.write_text(json.dumps(_camera_dict(**changes)))
    with pytest.raises(InputError, match=match):
        read_camera(path)


def test_malformed_json_names_file_and_position(tmp_path):
    path = tmp_path / "c.json"
    path.write_text('{"format": "rslos3d.camera/1", "width": 64,,}')
    with pytest.raises(InputError, match=r"c.json: expected valid JSON, got Expecting property name .* line 1 column"):
        read_camera(path)


def test_missing_camera_file(tmp_path):
    with pytest.raises(InputError, match=r"absent.json: expected an existing file"):
        read_camera(tmp_path / "absent.json")


def test_ros2_camera_info_import(shared_assets):
    camera = read_ros_camera_info(shared_assets / "real/lbr_med7_zed2i/left_camera_info.yaml", "lbr_link_0")
    assert (camera.width, camera.height) == (960, 540)
    assert camera.fx == pytest.approx(534.6265, abs=1e-3) and camera.cx == pytest.approx(478.0846, abs=1e-3)
    assert camera.distortion.shape == (8,) and not camera.has_distortion


def test_ros1_camera_info_import(tmp_path):
    path = tmp_path / "head.yaml"
    path.write_text(
        "image_width: 640\nimage_height: 480\ncamera_name: head\n"
        "camera_matrix: {rows: 3, cols: 3, data: [525, 0, 319.5, 0, 525, 239.5, 0, 0, 1]}\n"
        "distortion_model: plumb_bob\n"
        "distortion_coefficients: {rows: 1, cols: 5, data: [0.1, -0.2, 0, 0, 0]}\n"
    )
    camera = read_ros_camera_info(path, "head_link", depth_unit_m=0.001)
    assert camera.fx == 525 and camera.distortion[1] == pytest.approx(-0.2) and camera.mount_link == "head_link"
    path.write_text("just: [a, list")
    with pytest.raises(InputError, match=r"head.yaml: expected valid YAML"):
        read_ros_camera_info(path, "head_link")


def test_sweep_round_trip(tmp_path, two_link_urdf):
    sweep_dir = _write_sweep(tmp_path, two_link_urdf, n_frames=3)
    sweep = read_sweep(sweep_dir)
    assert sweep.kind == "arm" and [f.id for f in sweep.frames] == ["000000", "000001", "000002"]
    assert sweep.robot.urdf == two_link_urdf.resolve() and sweep.camera.width == 64
    frame = sweep.load(sweep.frames[2])
    assert frame.rgb.shape == (48, 64, 3) and frame.rgb[0, 0, 0] == 102
    assert frame.depth_m.dtype == np.float32 and frame.depth_m[0, 0] == pytest.approx(1.002)
    assert frame.gt is None
    # Write it back (with an optional field) and read it again: the same sweep.
    extended = Sweep(sweep.root, sweep.kind, sweep.object, sweep.robot, sweep.camera, sweep.frames, sweep.camera_ref,
                     MappingProxyType({"recorded_by": "test"}))
    write_sweep_json(extended)
    again = read_sweep(sweep_dir)
    assert sweep_to_dict(again) == sweep_to_dict(extended)
    assert again.extra["recorded_by"] == "test"
    assert [dict(f.joints) for f in again.frames] == [dict(f.joints) for f in sweep.frames]


def test_dataset_and_sweep_folders_are_found(tmp_path, two_link_urdf):
    sweep_dir = _write_sweep(tmp_path, two_link_urdf)
    assert [s.name for s in find_sweeps([tmp_path])] == ["arm_00"]
    assert [s.name for s in find_sweeps([sweep_dir])] == ["arm_00"]
    with pytest.raises(InputError, match=r"expected a sweep folder .* or a dataset folder"):
        find_sweeps([tmp_path / "calib"])


def test_large_sweep_reads_lazily(tmp_path, two_link_urdf):
    """10,000 frames of metadata read without touching a single image."""
    sweep_dir = _write_sweep(tmp_path, two_link_urdf, n_frames=1)
    data = json.loads((sweep_dir / "sweep.json").read_text())
    data["frames"] = [{"id": f"{i:06d}", "stamp_s": i / 30, "joints": {"shoulder": 0.0}} for i in range(10_000)]
    (sweep_dir / "sweep.json").write_text(json.dumps(data))
    sweep = read_sweep(sweep_dir)
    assert len(sweep.frames) == 10_000
    assert sweep.load(sweep.frames[0]).rgb.shape == (48, 64, 3)
    with pytest.raises(InputError, match=r"rgb/000001.png: expected an existing image file"):
        sweep.load(sweep.frames[1])


def test_eight_bit_depth_is_rejected(tmp_path, two_link_urdf):
    sweep = read_sweep(_write_sweep(tmp_path, two_link_urdf, depth_dtype=np.uint8))
    with pytest.raises(InputError, match=r"depth/000000.png: expected a 16-bit single-channel depth PNG, got 8-bit"):
        sweep.load_depth_m(sweep.frames[0])


def test_size_mismatch_between_rgb_and_depth(tmp_path, two_link_urdf):
    sweep = read_sweep(_write_sweep(tmp_path, two_link_urdf, size=(32, 24)))
    sweep.load_rgb(sweep.frames[0])
    with pytest.raises(InputError, match=r"depth/000000.png: expected 64x48 pixels as .*cam.json says, got 32x24"):
        sweep.load_depth_m(sweep.frames[0])


def test_corrupt_png(tmp_path, two_link_urdf):
    sweep = read_sweep(_write_sweep(tmp_path, two_link_urdf))
    sweep.rgb_path("000000").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(InputError, match=r"rgb/000000.png: expected a readable PNG image"):
        sweep.load_rgb(sweep.frames[0])


def test_unknown_joint_name_in_a_sweep(tmp_path, two_link_urdf):
    sweep = read_sweep(_write_sweep(tmp_path, two_link_urdf, joints={"wrist_roll_joint": 1.0}))
    robot = RobotModel(sweep.robot.urdf)
    with pytest.raises(InputError,
                       match=r"sweep.json: field 'frames\[0\].joints.wrist_roll_joint': expected a movable joint"):
        robot.joint_vector(sweep.frames[0].joints, sweep.json_path, "frames[0].joints")


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d.update(kind="hand"), r"field 'kind': expected one of \('arm', 'object', 'background'\), got hand"),
        (lambda d: d.update(kind="object"), r"field 'object': expected the held object's name"),
        (lambda d: d.pop("robot"), r"field 'robot': expected an object with strings 'urdf' and 'gripper_link'"),
        (lambda d: d["frames"][1].update(id="000000"), r"field 'frames\[1\].id': expected ids unique"),
        (lambda d: d["frames"][0].update(id="../x"), r"field 'frames\[0\].id': expected a string of letters"),
        (lambda d: d["frames"][0]["joints"].update(shoulder="fast"),
         r"field 'frames\[0\].joints.shoulder': expected a number"),
        (lambda d: d.update(camera=3), r"field 'camera': expected a camera file path or an inline camera object"),
    ],
)
def test_bad_sweep_files_name_the_field(tmp_path, two_link_urdf, edit, match):
    sweep_dir = _write_sweep(tmp_path, two_link_urdf)
    data = json.loads((sweep_dir / "sweep.json").read_text())
    edit(data)
    (sweep_dir / "sweep.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"sweep.json: " + match):
        read_sweep(sweep_dir)


def test_inline_camera(tmp_path, two_link_urdf):
    sweep_dir = _write_sweep(tmp_path, two_link_urdf)
    data = json.loads((sweep_dir / "sweep.json").read_text())
    data["camera"] = _camera_dict()
    (sweep_dir / "sweep.json").write_text(json.dumps(data))
    sweep = read_sweep(sweep_dir)
    assert sweep.camera_ref is None and sweep.camera.width == 64
    assert sweep_to_dict(sweep)["camera"]["format"] == "rslos3d.camera/1"


def test_frame_record_is_read_only():
    frame = FrameRecord("0", 0.0, MappingProxyType({"a": 1.0}))
    with pytest.raises(TypeError):
        frame.joints["a"] = 2.0


def test_the_file_writer_writes_everything_before_it_is_left_and_raises_the_first_error(tmp_path):
    from rslos3d.imageio import FileWriter, read_label

    images = [np.full((40, 60), i, np.uint8) for i in range(10)]
    with FileWriter(in_flight=2) as writer:
        for i, image in enumerate(images):
            writer.submit(write_png, tmp_path / f"{i}.png", image)
    assert all(np.array_equal(read_label(tmp_path / f"{i}.png"), images[i]) for i in range(10))
    assert writer.seconds > 0

    def full_disk(path: Path) -> None:
        raise OSError(28, "No space left on device", str(path))

    with pytest.raises(OSError, match="No space left"):
        with FileWriter() as writer:
            writer.submit(full_disk, tmp_path / "a.png")
            writer.submit(write_png, tmp_path / "b.png", images[1])
    assert (tmp_path / "b.png").exists()  # the writes queued after a failed one still ran: nothing half-written
