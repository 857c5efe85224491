"""``synth composite``: objects composited into a recorded arm sweep (the sensor measured, placement, occlusion, gt).

The "recording" is the tiny synthetic dataset's arm sweep (160x120, 3 frames, the demo robot with its fingers working):
its depth is what a recorded sweep's would be, and tests change its readings to know the answer (a nearer patch, a
bias). The real LBR Med7 frames check the measured sensor on a real ZED 2i.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest

from rslos3d.contract import LABEL_IGNORE, LABEL_OBJECT, LABEL_ROBOT
from rslos3d.errors import InputError
from rslos3d.geometry import meters_to_depth_raw
from rslos3d.imageio import write_png
from rslos3d.robot import RobotModel
from rslos3d.robot_render import posed_vertices, render_robot, robot_mesh
from rslos3d.sweep import read_dataset, read_sweep
from rslos3d.synth.composite import (
    CompositeConfig,
    FrameSensor,
    HandGeometry,
    _min_link_distance,
    composite_frame,
    render_object,
    robot_gt,
)
from rslos3d.synth.composite_dataset import make_composite
from rslos3d.synth.objects import load_object
from rslos3d.transforms import apply_T


@pytest.fixture
def recording(tiny_dataset, tmp_path) -> Path:
    """A writable copy of the tiny dataset's arm sweep (3 frames) with its calib/ and robots/ beside it."""
    source = tiny_dataset(3)
    for folder in ("calib", "robots"):
        shutil.copytree(source / folder, tmp_path / "rec" / folder)
    shutil.copytree(source / "sweeps" / "arm_00", tmp_path / "rec" / "sweeps" / "arm_00")
    return tmp_path / "rec" / "sweeps" / "arm_00"


def _object_alone(dataset: Path, name: str, frame_index: int):
    """(object z-depth (H, W) NaN off it, recorded depth, robot render depth) of one frame of ``object_<name>``."""
    sweep = read_sweep(dataset / "sweeps" / f"object_{name}")
    arm = read_sweep(dataset / "sweeps" / "arm_00")
    frame = sweep.frames[frame_index]
    robot = RobotModel(sweep.robot.urdf)
    T_base_link = robot.forward_kinematics(robot.joint_vector(frame.joints))
    T_base_camera = robot.camera_pose(T_base_link, sweep.camera)
    T_gripper_object = np.array(sweep.extra["synth"]["T_gripper_object"])
    surface = load_object(name)
    view = render_object(surface, T_base_link[sweep.robot.gripper_link] @ T_gripper_object, sweep.camera,
                         T_base_camera, np.random.default_rng(0))
    robot_depth = render_robot(robot_mesh(robot), T_base_link, T_base_camera, sweep.camera).depth_m
    return view.depth_m, arm.load_depth_m(arm.frames[frame_index]), robot_depth, sweep, frame


def test_a_composite_dataset_follows_the_contract_and_its_gt_is_the_object_rendered_alone(recording, tmp_path):
    out = tmp_path / "composite"
    summary = make_composite(recording, ["brick", "dice"], out, seed=3)
    dataset = read_dataset(out)
    assert [s.name for s in dataset.sweeps] == ["arm_00", "object_brick", "object_dice"]
    assert {s.kind for s in dataset.sweeps} == {"arm", "object"}
    assert (out / "calib").is_dir() and (out / "objects" / "brick.ply").is_file()
    assert (out / "contact_sheet.png").is_file()
    provenance = json.loads((out / "composite.json").read_text())
    assert provenance["format"] == "rslos3d.composite/1" and provenance["seed"] == 3
    assert set(provenance["placements"]) == {"brick", "dice"}
    for index in range(3):
        z_object, recorded, robot_depth, sweep, frame = _object_alone(out, "brick", index)
        bias = summary.sensors[frame.id].bias_m
        # Seen where no reading is nearer than the biased object and, without a reading, no robot mesh is nearer.
        expected = np.isfinite(z_object) & ~(recorded < z_object + bias) & \
            ~(~np.isfinite(recorded) & (robot_depth < z_object))
        gt = sweep.load_gt(frame)
        assert np.array_equal(gt == LABEL_OBJECT, expected)
        assert expected.sum() > 20
    # The arm sweep is the recording itself: same frames, same images.
    arm = read_sweep(out / "sweeps" / "arm_00")
    source = read_sweep(recording)
    for a, b in zip(arm.frames, source.frames):
        assert a.id == b.id and dict(a.joints) == dict(b.joints)
        assert np.array_equal(arm.load_rgb(a), source.load_rgb(b))
        assert np.array_equal(arm.load_gt(a), source.load_gt(b))  # the recording's own robot masks


def test_the_same_seed_gives_the_same_dataset_and_another_seed_another_placement(recording, tmp_path):
    make_composite(recording, ["brick"], tmp_path / "a", seed=1)
    make_composite(recording, ["brick"], tmp_path / "b", seed=1)
    make_composite(recording, ["brick"], tmp_path / "c", seed=2)
    files = lambda root: {p.relative_to(root): p.read_bytes() for p in sorted((root / "sweeps").rglob("*.png"))}  # noqa
    assert files(tmp_path / "a") == files(tmp_path / "b")
    pose = lambda root: read_sweep(root / "sweeps" / "object_brick").extra["synth"]["T_gripper_object"]  # noqa
    assert pose(tmp_path / "a") != pose(tmp_path / "c")


def test_a_nearer_reading_occludes_the_object(recording, tmp_path):
    make_composite(recording, ["brick"], tmp_path / "before", seed=3)
    gt = read_sweep(tmp_path / "before" / "sweeps" / "object_brick")
    frame = gt.frames[0]
    seen = gt.load_gt(frame) == LABEL_OBJECT
    assert seen.sum() > 20
    # Something 10 cm in front of the camera over the left half of the object's pixels (a cable, a hand).
    sweep = read_sweep(recording)
    depth = sweep.load_depth_m(frame)
    cols = np.flatnonzero(seen.any(axis=0))
    patch = np.zeros_like(seen)
    patch[:, : (cols[0] + cols[-1]) // 2 + 1] = True
    depth[patch] = 0.10
    write_png(sweep.depth_path(frame.id), meters_to_depth_raw(depth, sweep.camera.depth_unit_m))
    make_composite(recording, ["brick"], tmp_path / "after", seed=3)
    after = read_sweep(tmp_path / "after" / "sweeps" / "object_brick")
    gt_after = after.load_gt(after.frames[0])
    assert not np.any(gt_after[patch] == LABEL_OBJECT)
    assert np.array_equal(gt_after[~patch] == LABEL_OBJECT, seen[~patch])  # the rest unchanged
    np.testing.assert_allclose(after.load_depth_m(after.frames[0])[patch], 0.10, atol=1e-3)


def test_the_sensor_bias_is_measured_and_applied_to_the_object(recording, tmp_path):
    base = make_composite(recording, ["brick"], tmp_path / "base", seed=3)
    sweep = read_sweep(recording)
    for frame in sweep.frames:  # a camera that reads 20 mm too far everywhere
        depth = sweep.load_depth_m(frame) + np.float32(0.020)
        write_png(sweep.depth_path(frame.id), meters_to_depth_raw(depth, sweep.camera.depth_unit_m))
    shifted = make_composite(recording, ["brick"], tmp_path / "shifted", seed=3)
    assert shifted.sensor.bias_m - base.sensor.bias_m == pytest.approx(0.020, abs=0.002)
    residuals, biases = [], []
    for index in range(3):
        z_object, _, _, composite, frame = _object_alone(tmp_path / "shifted", "brick", index)
        seen = composite.load_gt(frame) == LABEL_OBJECT
        residual = composite.load_depth_m(frame)[seen] - z_object[seen]
        residuals.append(residual[np.isfinite(residual)])
        biases.append(shifted.sensors[frame.id].bias_m)
    # Over the sweep's object readings (the measured noise, 3 mm here, is correlated over a few px: a frame's ~100
    # object px are few independent samples).
    assert np.median(np.concatenate(residuals)) == pytest.approx(np.mean(biases), abs=0.003)


def test_placements_intersect_no_link_in_any_frame(recording, tmp_path):
    config = CompositeConfig()
    make_composite(recording, ["brick", "dice", "spoon"], tmp_path / "c", seed=5, config=config)
    for name in ("brick", "dice", "spoon"):
        sweep = read_sweep(tmp_path / "c" / "sweeps" / f"object_{name}")
        robot = RobotModel(sweep.robot.urdf)
        mesh = robot_mesh(robot)
        T_gripper_object = np.array(sweep.extra["synth"]["T_gripper_object"])
        surface = load_object(name)
        for frame in sweep.frames:
            T_base_link = robot.forward_kinematics(robot.joint_vector(frame.joints))
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor.from_numpy(posed_vertices(mesh, T_base_link)),
                                o3d.core.Tensor.from_numpy(mesh.triangles))
            points = apply_T(T_base_link[sweep.robot.gripper_link] @ T_gripper_object, surface.vertices)
            distance = scene.compute_distance(o3d.core.Tensor.from_numpy(points.astype(np.float32))).numpy()
            assert distance.min() >= config.clearance_m * 0.99, (name, frame.id)


def test_a_link_inside_a_hollow_object_counts_as_an_intersection():
    from scipy.spatial import ConvexHull

    # A link (a 2 cm tetrahedron) inside a 10 cm box whose surface it never comes near.
    tetra = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0, 0, 0.02]], np.float32)
    faces = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]], np.uint32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor.from_numpy(tetra), o3d.core.Tensor.from_numpy(faces))
    hand = HandGeometry((scene,), (tetra,), 0.0)
    box = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.05, 0.05) for z in (-0.05, 0.05)], np.float32)
    assert _min_link_distance(box, hand, np.eye(4), ConvexHull(box)) == -1.0
    far = box + np.float32([0.3, 0, 0])
    assert _min_link_distance(far, hand, np.eye(4), ConvexHull(box)) > 0.2


def test_compositing_rules_on_a_known_scene():
    """A 40x30 frame: a wall at 2 m, the robot's render at 1 m on the left, an object square at 1.5 m in the middle."""
    from rslos3d.camera import Camera

    camera = Camera(40, 30, np.array([[40.0, 0, 19.5], [0, 40.0, 14.5], [0, 0, 1]]), np.zeros(5), 0.001, "base",
                    np.eye(4))
    rgb = np.full((30, 40, 3), 120, np.uint8)
    depth = np.full((30, 40), 2.0, np.float32)
    depth[:, 30:] = np.nan  # no reading on the right
    robot = np.full((30, 40), np.nan, np.float32)
    robot[:, 25:] = 1.0  # the robot's render in front, on the right
    z = np.full((30, 40), np.nan, np.float32)
    z[10:20, 15:35] = 1.5

    class View:
        depth_m = z
        rgb = np.full((30, 40, 3), 200, np.uint8)
        incidence_rad = np.zeros((30, 40), np.float32)

    sensor = FrameSensor(0.01, 0.0, 1.5, 0.0, 0.0, (0.5, 0.5, 0.5), 100)
    config = CompositeConfig(flying_share=0.0, blur_sigma_px=0.0, edge_alpha_sigma_px=0.0)
    result = composite_frame(rgb, depth, robot, np.zeros((30, 40), np.uint8), View, sensor, camera,
                             np.random.default_rng(0), config)
    # Seen against the wall (a farther reading) and over the robot's render where there is a reading (25-29);
    # hidden where there is no reading and the render is nearer (30-34).
    assert result.visible[10:20, 15:30].all() and not result.visible[10:20, 30:35].any()
    np.testing.assert_allclose(result.depth_m[10:20, 15:30], 1.51, atol=1e-6)  # the bias, no noise
    assert np.all(result.rgb[10:20, 15:30] == 100)  # 200 times the gain
    assert np.array_equal(result.gt == LABEL_OBJECT, result.visible)


def test_gt_from_the_urdf_render_has_an_ignore_band_on_the_outline():
    robot = np.full((60, 80), np.nan, np.float32)
    robot[20:40, 20:60] = 1.0
    gt = robot_gt(robot, np.full((60, 80), 2.0, np.float32), None, CompositeConfig(ignore_band_px=8))
    assert gt[30, 40] == LABEL_ROBOT and gt[5, 5] == 0
    # 8 px at 640 wide is 1 px at 80: the outline's row and the one outside it are ignored.
    assert gt[19, 40] == LABEL_IGNORE and gt[20, 40] == LABEL_IGNORE
    assert gt[21, 40] == LABEL_ROBOT and gt[18, 40] == 0


def test_bad_input_names_the_file_and_field(tiny_dataset, tmp_path):
    dataset = tiny_dataset(3)
    with pytest.raises(InputError, match=r"sweep\.json: field 'kind': expected an arm sweep"):
        make_composite(dataset / "sweeps" / "object_mug", ["brick"], tmp_path / "x")
    with pytest.raises(InputError, match="--objects"):
        make_composite(dataset / "sweeps" / "arm_00", ["no_such_object.obj"], tmp_path / "y")


def test_the_cli_writes_a_dataset_that_collect_and_evaluate_read(recording, tmp_path, capsys):
    from rslos3d.collect import main as collect_main
    from rslos3d.evaluate import main as evaluate_main
    from rslos3d.synth.__main__ import main as synth_main

    assert synth_main(["composite", str(recording), "--objects", "brick", "--out", str(tmp_path / "d"),
                       "--seed", "4"]) == 0
    assert "sensor near the hand" in capsys.readouterr().out
    assert synth_main(["composite", str(tmp_path / "nowhere"), "--objects", "brick", "--out",
                       str(tmp_path / "e")]) == 2
    assert collect_main([str(tmp_path / "d"), "--out", str(tmp_path / "out"), "--arm-mask", "model"]) == 0
    assert evaluate_main([str(tmp_path / "out"), "--gt", str(tmp_path / "d")]) == 0
    evaluation = (tmp_path / "out" / "evaluation.md").read_text()
    assert "object_brick" in evaluation


def test_real_med7_frames_measure_a_zed_sensor_and_its_flange_tool(shared_assets, tmp_path):
    from rslos3d.testing import write_med7_sweep

    sweep = write_med7_sweep(shared_assets, tmp_path / "med7")
    mug = str(shared_assets / "ycb" / "mug" / "textured.obj")
    summary = make_composite(sweep, [mug, "dice"], tmp_path / "c", seed=0)
    sensor = summary.sensor
    # The README of the frames: on robot pixels measured is 4-9 mm farther than rendered with HT_left_dr.
    assert -0.015 < sensor.bias_m < 0.020
    assert 0.0005 < sensor.sigma_m < 0.02
    assert 0.0 < sensor.hole_share < 0.5
    # The unmodelled flange adapter (about 10 cm) is found, and objects go beyond it.
    provenance = json.loads((tmp_path / "c" / "composite.json").read_text())
    assert 60 < provenance["hand_reach_mm"] < 150
    for name, placement in summary.placements.items():
        assert len(placement.in_view) >= 4, name
    dice = read_sweep(tmp_path / "c" / "sweeps" / "object_dice")
    pixels = [int((dice.load_gt(f) == LABEL_OBJECT).sum()) for f in dice.frames]
    assert sum(p > 0 for p in pixels) >= 4 and max(pixels) < 2000  # a small object 1 m away
    arm = read_sweep(tmp_path / "c" / "sweeps" / "arm_med7_real")
    assert (arm.load_gt(arm.frames[0]) == LABEL_ROBOT).sum() == (
        cv2.imread(str(shared_assets / "real" / "lbr_med7_zed2i" / "mask_sam2_left_image_0.png"), 0) > 127).sum()


def test_a_stereo_recording_measures_its_halo_and_a_structured_light_one_none(tmp_path):
    """The halo (foreground fattening) past the robot's outline is the sensor's: the stereo model spreads 1.5-10 px
    at 640 wide, structured light leaves holes at edges instead."""
    from rslos3d.synth.__main__ import main as synth_main

    halos = {}
    for sensor in ("stereo", "structured-light"):
        out = tmp_path / sensor
        assert synth_main(["--out", str(out), "--frames", "3", "--size", "320x240", "--objects", "mug", "--arm-sweeps",
                           "1", "--background-frames", "1", "--sensor", sensor, "--seed", "2",
                           "--lighting", "bright"]) == 0
        halos[sensor] = make_composite(out / "sweeps" / "arm_00", ["brick"], tmp_path / f"{sensor}_c").sensor.halo_px
    assert halos["stereo"] >= 1.0 and halos["structured-light"] < 0.5 * halos["stereo"]
