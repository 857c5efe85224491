"""Synthetic sweeps: renderer and noise against known answers, and the synth CLI end to end."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import trimesh

from rslos3d.camera import Camera
from rslos3d.contract import LABEL_BACKGROUND, LABEL_OBJECT, LABEL_ROBOT
from rslos3d.geometry import pixel_rays, project
from rslos3d.robot import RobotModel
from rslos3d.sweep import read_dataset
from rslos3d.synth.__main__ import main as synth_main
from rslos3d.synth.noise import DepthNoiseConfig, apply_depth_noise, axial_sigma_m
from rslos3d.synth.render import Placed, projector_visibility, render
from rslos3d.synth.surfaces import Material, surface_from_parts
from rslos3d.transforms import apply_T, inv_T

CAMERA = Camera(160, 120, np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]]))


def _wall_at(z_m: float, size_m: float = 20.0) -> Placed:
    """A textured wall facing a camera at the origin (looking along +z), its front face at z = ``z_m``."""
    box = trimesh.creation.box(extents=(size_m, size_m, 0.02))
    box.apply_translation((0, 0, z_m + 0.01))
    wall = surface_from_parts("wall", LABEL_BACKGROUND, [(box, Material((0.6, 0.5, 0.4), "paint", 0.5, 1.0))])
    return Placed(wall, np.eye(4))


def _noisy_depth(placed, seed=0, config=DepthNoiseConfig()):
    view = render(placed, CAMERA, np.eye(4), np.random.default_rng(seed))
    depth = apply_depth_noise(view.depth_m, view.incidence_rad, view.projector_visible, view.albedo_luma,
                              CAMERA.fx, np.random.default_rng(seed), config)
    return view, np.round(depth * 1000) / 1000  # the millimetre quantisation of the PNG


def test_axial_noise_golden_values():
    # Nguyen et al. 2012 at 1 m, frontal: 0.0012 + 0.0019 * 0.6^2 = 0.001884 m.
    assert axial_sigma_m(np.float32(1.0), np.float32(0.0)) == pytest.approx(0.001884, rel=1e-5)
    assert axial_sigma_m(np.float32(3.0), np.float32(0.0)) > 4 * axial_sigma_m(np.float32(1.0), np.float32(0.0))
    assert axial_sigma_m(np.float32(1.0), np.float32(1.2)) > axial_sigma_m(np.float32(1.0), np.float32(0.0))


@pytest.mark.parametrize("z_m", [0.6, 1.5, 3.0])
def test_plane_at_known_distance_reads_within_noise_bounds(z_m):
    view, depth = _noisy_depth([_wall_at(z_m)])
    np.testing.assert_allclose(view.depth_m, z_m, atol=1e-5)  # exact render
    valid = np.isfinite(depth)
    assert valid.mean() > 0.9  # only random dropouts and small holes on a frontal plane
    config = DepthNoiseConfig()
    step_m = z_m**2 * config.disparity_step_px / (CAMERA.fx * config.baseline_m)
    bound = 4.5 * axial_sigma_m(np.float32(z_m), np.float32(0.0)) + step_m / 2 + 0.0005
    assert np.abs(depth[valid] - z_m).max() <= bound
    assert abs(np.mean(depth[valid]) - z_m) < 0.25 * bound


@pytest.mark.parametrize("z_m", [0.3, 5.0])
def test_out_of_range_planes_have_no_reading(z_m):
    _, depth = _noisy_depth([_wall_at(z_m)])
    assert not np.isfinite(depth).any()


def test_projector_shadow_lies_left_of_an_occluder_with_the_expected_width():
    depth = np.full((10, 160), 2.0, np.float32)
    depth[:, 80:100] = 1.0
    visible = projector_visibility(depth, focal_px=200.0, baseline_m=0.075)
    width_px = 200.0 * 0.075 * (1 / 1.0 - 1 / 2.0)  # 7.5 px
    shadow = np.flatnonzero(~visible[5])
    assert shadow.min() == pytest.approx(80 - width_px, abs=1) and shadow.max() == 79
    assert visible[:, 80:].all()


def test_grazing_surfaces_lose_their_readings():
    floor = trimesh.creation.box(extents=(20, 0.02, 40))
    floor.apply_translation((0, 0.5, 10))  # a floor 0.5 m below the camera, seen ever more obliquely
    floor_surface = surface_from_parts("floor", LABEL_BACKGROUND, [(floor, Material((0.5, 0.5, 0.5)))])
    view, depth = _noisy_depth([Placed(floor_surface, np.eye(4))])
    grazing = view.incidence_rad > np.deg2rad(80)
    assert grazing.any() and not np.isfinite(depth[grazing]).any()


@pytest.fixture(scope="module")
def demo_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert synth_main(["--out", str(out), "--frames", "3", "--size", "160x120", "--seed", "3"]) == 0
    return out


def test_demo_dataset_layout(demo_dataset):
    dataset = read_dataset(demo_dataset)
    kinds = [s.kind for s in dataset.sweeps]
    assert kinds.count("arm") >= 2 and kinds.count("background") == 1 and kinds.count("object") >= 4
    assert (demo_dataset / "contact_sheet.png").is_file()
    for sweep in dataset.sweeps:
        assert len(sweep.frames) == 3 and sweep.camera.size == (160, 120)
        assert sweep.robot.urdf.is_file() and sweep.robot.gripper_link == "hand_palm_link"
        frame = sweep.load(sweep.frames[0])
        assert frame.gt is not None and frame.depth_m.shape == (120, 160)
        if sweep.kind == "object":
            assert sweep.object and (demo_dataset / "objects" / f"{sweep.object}.ply").is_file()


def test_demo_frames_show_robot_and_object_near_the_centre(demo_dataset):
    dataset = read_dataset(demo_dataset)
    robot = RobotModel(dataset.sweeps[0].robot.urdf)
    for sweep in dataset.sweeps:
        for frame in sweep.frames:
            gt = sweep.load_gt(frame)
            if sweep.kind == "background":
                continue
            T = robot.forward_kinematics(robot.joint_vector(frame.joints))
            T_camera_gripper = inv_T(robot.camera_pose(T, sweep.camera)) @ T["hand_palm_link"]
            grasp_camera = apply_T(T_camera_gripper, np.array([0.0, 0.0, 0.075]))
            assert grasp_camera[2] > DepthNoiseConfig().min_range_m + 0.1  # beyond the sensor's minimum range
            uv, _ = project(grasp_camera[None], sweep.camera)
            assert np.linalg.norm(uv[0] - [80, 60]) < 30  # the head aims at the gripper (or the object)
            assert (gt == LABEL_ROBOT).sum() > 200
        if sweep.kind == "object":
            assert sum((sweep.load_gt(f) == LABEL_OBJECT).sum() > 20 for f in sweep.frames) >= 2


def test_background_frames_do_not_show_the_arm(demo_dataset):
    dataset = read_dataset(demo_dataset)
    robot = RobotModel(dataset.sweeps[0].robot.urdf)
    background = dataset.by_kind("background")[0]
    for frame in background.frames:
        T = robot.forward_kinematics(robot.joint_vector(frame.joints))
        T_camera_base = inv_T(robot.camera_pose(T, background.camera))
        hand = apply_T(T_camera_base, T["hand_palm_link"][:3, 3])
        uv, z = project(hand[None], background.camera)
        inside = z[0] > 0 and 0 <= uv[0, 0] < 160 and 0 <= uv[0, 1] < 120
        assert not inside


def test_gt_robot_pixels_lie_on_the_robot_surface(demo_dataset):
    """Every robot pixel's depth matches an independent ray cast of the FK-posed URDF meshes."""
    dataset = read_dataset(demo_dataset)
    sweep = dataset.by_kind("arm")[0]
    robot = RobotModel(sweep.robot.urdf)
    for frame in sweep.frames:
        data = sweep.load(frame)
        T = robot.forward_kinematics(robot.joint_vector(frame.joints))
        T_base_camera = robot.camera_pose(T, sweep.camera)
        scene = o3d.t.geometry.RaycastingScene()
        for _, mesh in robot.posed_visual_meshes(T):
            scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                                o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
        rays_camera = pixel_rays(sweep.camera).reshape(-1, 3)
        rays = np.concatenate([np.broadcast_to(T_base_camera[:3, 3], rays_camera.shape),
                               rays_camera @ T_base_camera[:3, :3].T], axis=1).astype(np.float32)
        robot_depth = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(120, 160)
        robot_px = data.gt == LABEL_ROBOT
        assert np.isfinite(robot_depth[robot_px]).all()
        measured = robot_px & np.isfinite(data.depth_m)
        assert measured.sum() > 0.5 * robot_px.sum()
        z = robot_depth[measured]
        bound = (4.5 * axial_sigma_m(z.astype(np.float32), np.float32(np.deg2rad(75)))
                 + z**2 * 0.125 / (sweep.camera.fx * 0.075))
        assert np.all(np.abs(data.depth_m[measured] - z) <= bound + 0.001)


def test_ycb_mesh_renders_with_its_texture(tmp_path, shared_assets):
    out = tmp_path / "ycb"
    mesh = shared_assets / "ycb/mustard_bottle/textured.obj"
    assert synth_main(["--out", str(out), "--frames", "2", "--size", "160x120", "--arm-sweeps", "1",
                       "--background-frames", "1", "--objects", str(mesh)]) == 0
    sweep = [s for s in read_dataset(out).sweeps if s.kind == "object"][0]
    assert sweep.object == "mustard_bottle"
    colors = np.concatenate([sweep.load_rgb(f)[sweep.load_gt(f) == LABEL_OBJECT] for f in sweep.frames])
    assert len(colors) > 100
    # The mustard bottle is mostly yellow: red and green well above blue; its label adds variation.
    mean = colors.mean(axis=0)
    assert mean[0] > mean[2] + 40 and mean[1] > mean[2] + 20 and colors.std(axis=0).max() > 15


def test_panda_renders_on_a_stand_camera(tmp_path, shared_assets):
    out = tmp_path / "panda"
    assert synth_main(["--out", str(out), "--robot", str(shared_assets / "robots/panda/panda.urdf"),
                       "--frames", "2", "--size", "160x120", "--arm-sweeps", "1", "--background-frames", "1",
                       "--objects", "banana"]) == 0
    dataset = read_dataset(out)
    arm = dataset.by_kind("arm")[0]
    assert arm.camera.mount_link == "panda_link0" and arm.robot.gripper_link == "panda_hand"
    for frame in arm.frames:
        assert (arm.load_gt(frame) == LABEL_ROBOT).sum() > 300
    obj = dataset.by_kind("object")[0]
    assert any((obj.load_gt(f) == LABEL_OBJECT).sum() > 10 for f in obj.frames)


def _stereo_edge(background_luma: float, texture: float, seed: int = 0):
    """A near square (1 m) before a far wall (2 m), the wall's luminance and texture contrast given; stereo noise."""
    from rslos3d.synth.noise import StereoNoiseConfig, apply_stereo_noise

    rng = np.random.default_rng(seed)
    depth = np.full((240, 320), 2.0, np.float32)
    depth[80:160, 100:220] = 1.0
    luma = np.clip(background_luma + texture * rng.standard_normal(depth.shape), 0, 1).astype(np.float32)
    luma[80:160, 100:220] = np.clip(0.5 + 0.2 * rng.standard_normal((80, 120)), 0, 1)
    config = StereoNoiseConfig(hole_fraction=0.0, dropout_probability=0.0)
    noisy = apply_stereo_noise(depth, np.zeros_like(depth), np.ones(depth.shape, bool), luma, 300.0, rng, config)
    near = np.isfinite(noisy) & (noisy < 1.5)
    right_edge = near[120, 220:].argmin()  # how far the near depth spreads right of the square's edge
    return noisy, near, int(right_edge)


def test_stereo_fattening_spreads_the_near_surface_farther_onto_bright_textureless_backgrounds():
    from rslos3d.synth.noise import StereoNoiseConfig

    config = StereoNoiseConfig()
    _, _, textured_dark = _stereo_edge(0.2, 0.3)
    _, near, plain_bright = _stereo_edge(0.95, 0.0)
    scale = 320 / 640
    assert textured_dark <= round(config.fattening_min_px * scale) + 1
    assert plain_bright >= round(config.fattening_max_px * scale) - 1 and plain_bright > textured_dark + 2
    assert not near[:60].any() and not near[:, :80].any()  # nothing spreads farther than the widest halo


def test_stereo_noise_grows_with_depth_squared_and_holes_follow_texture():
    from rslos3d.synth.noise import StereoNoiseConfig, apply_stereo_noise

    config = StereoNoiseConfig(dropout_probability=0.0)
    rng = np.random.default_rng(1)
    spreads = {}
    for z in (1.0, 2.0):
        depth = np.full((200, 200), z, np.float32)
        luma = np.clip(0.5 + 0.3 * rng.standard_normal(depth.shape), 0, 1).astype(np.float32)  # textured: no holes
        noisy = apply_stereo_noise(depth, np.zeros_like(depth), np.ones(depth.shape, bool), luma, 500.0, rng, config)
        assert np.isfinite(noisy).mean() > 0.99
        spreads[z] = float(np.std(noisy[np.isfinite(noisy)] - z))
        assert spreads[z] == pytest.approx(z * z * config.subpixel_sigma_px / (500.0 * config.baseline_m), rel=0.1)
    assert spreads[2.0] / spreads[1.0] == pytest.approx(4.0, rel=0.15)
    plain = apply_stereo_noise(np.full((200, 200), 1.0, np.float32), np.zeros((200, 200), np.float32),
                               np.ones((200, 200), bool), np.full((200, 200), 0.8, np.float32), 500.0, rng, config)
    assert 0.15 < 1 - np.isfinite(plain).mean() < 0.6  # a textureless wall loses blobs of readings
    near = apply_stereo_noise(np.full((50, 50), 0.2, np.float32), np.zeros((50, 50), np.float32),
                              np.ones((50, 50), bool), luma[:50, :50], 500.0, rng, config)
    assert not np.isfinite(near).any()  # nearer than the minimum range


def test_synth_stereo_sensor_option(tmp_path):
    data = tmp_path / "stereo"
    assert synth_main(["--out", str(data), "--frames", "1", "--size", "160x120", "--objects", "mug",
                       "--arm-sweeps", "1", "--background-frames", "1", "--sensor", "stereo"]) == 0
    dataset = read_dataset(data)
    sweep = dataset.by_kind("arm")[0]
    depth = sweep.load_depth_m(sweep.frames[0])
    assert np.isfinite(depth).mean() > 0.3
