"""The 3D foreground and refinement: known scenes, the synthetic demo, and the real LBR Med7 frames."""

from __future__ import annotations

import numpy as np
import pytest

from rslos3d.camera import Camera
from rslos3d.contract import LABEL_BACKGROUND, LABEL_IGNORE
from rslos3d.foreground import ForegroundConfig, grow_regions, link_volumes, seed_links, segment_foreground
from rslos3d.geometry import back_project
from rslos3d.refine import REFINE_MODES, RefineConfig, dilate_mask, fill_holes, refine, scaled_kernel
from rslos3d.robot import RobotModel
from rslos3d.sweep import read_dataset, read_sweep
from rslos3d.synth.__main__ import main as synth_main
from rslos3d.testing import random_box_mask

CAMERA = Camera(64, 48, np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]]))


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return (a & b).sum() / max((a | b).sum(), 1)


def test_depth_test_seeds_only_where_the_reading_is_not_far_behind():
    depth = np.full((48, 64), 2.0, np.float32)
    origins = np.array([[0.0, 0.0, 1.9], [0.0, 0.0, 1.5], [0.0, 0.0, -1.0], [5.0, 0.0, 1.0]])
    tested, seeded, windows = seed_links(depth, origins, CAMERA, ForegroundConfig(lambda_m=0.2))
    # 2.0 <= 1.9 + 0.2 seeds; 2.0 > 1.5 + 0.2 does not; behind the camera / outside the image are not tested.
    assert tested.tolist() == [True, True, False, False]
    assert seeded.tolist() == [True, False, False, False]
    assert len(windows[0]) > 0 and len(windows[1]) == 0


def test_one_missing_reading_does_not_decide():
    depth = np.full((48, 64), 1.0, np.float32)
    depth[24, 32] = np.nan
    _, seeded, _ = seed_links(depth, np.array([[0.0, 0.0, 1.0]]), CAMERA)
    assert seeded[0]


def test_region_growing_stops_at_depth_discontinuities():
    depth = np.full((48, 64), 2.0, np.float32)
    depth[10:30, 10:30] = 1.0  # a box in front of a wall
    points = back_project(depth, CAMERA)
    everything = np.ones((48, 64), bool)
    grown = grow_regions(points, everything, np.array([[20, 20]]), CAMERA.fx)
    assert grown[10:30, 10:30].all() and grown.sum() == 400
    wall = grow_regions(points, everything, np.array([[40, 60]]), CAMERA.fx)
    assert wall.sum() == 48 * 64 - 400


def test_fill_holes_and_kernel_scaling():
    ring = np.zeros((20, 20), bool)
    ring[5:15, 5:15] = True
    ring[8:12, 8:12] = False
    assert fill_holes(ring)[9, 9] and not fill_holes(ring)[0, 0]
    assert scaled_kernel(75, 640).shape == (75, 75) and scaled_kernel(75, 320).shape == (39, 39)


def _bright_box_scene(height: int, width: int, box: tuple[slice, slice], seed: int):
    """A bright box 1 m away before a dark, noisy background 2 m away: (rgb, box mask, depth)."""
    rgb = np.random.default_rng(seed).integers(0, 60, (height, width, 3), dtype=np.uint8)
    truth = np.zeros((height, width), bool)
    truth[box] = True
    rgb[truth] = (230, 230, 220)
    return rgb, truth, np.where(truth, 1.0, 2.0).astype(np.float32)


@pytest.mark.parametrize("mode", REFINE_MODES)
def test_every_refinement_mode_keeps_a_clean_square(mode):
    rgb, m0, depth = _bright_box_scene(96, 128, (slice(30, 70), slice(40, 90)), seed=0)
    result = refine(m0, rgb, depth, RefineConfig(mode=mode))
    assert _iou(result, m0) > 0.95


def test_depth_gated_grabcut_fills_missing_readings_by_colour():
    rgb, truth, depth = _bright_box_scene(480, 640, (slice(150, 350), slice(200, 300)), seed=1)
    depth[150:350, 293:306] = np.nan  # the object's right edge and the background beside it have no reading
    m0 = truth & np.isfinite(depth)
    result = refine(m0, rgb, depth, RefineConfig(mode="depth_gated"))
    assert _iou(m0, truth) < 0.94 and _iou(result, truth) > 0.96


@pytest.fixture(scope="module")
def small_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("fg_demo")
    assert synth_main(["--out", str(out), "--frames", "4", "--size", "320x240", "--objects", "mug", "banana",
                       "--background-frames", "2"]) == 0
    return read_dataset(out)


def _foreground_iou(sweep, refine_config=RefineConfig(), config=ForegroundConfig()):
    robot = RobotModel(sweep.robot.urdf)
    volumes = link_volumes(robot, config)
    ious = []
    for frame in sweep.frames:
        data = sweep.load(frame)
        T = robot.forward_kinematics(robot.joint_vector(frame.joints))
        fg = segment_foreground(data.depth_m, T, robot.camera_pose(T, sweep.camera), robot, volumes, sweep.camera,
                                sweep.robot.gripper_link, sweep.kind == "object", config)
        mask = refine(fg.mask, data.rgb, data.depth_m, refine_config)
        ious.append(_iou(mask, (data.gt != LABEL_BACKGROUND) & (data.gt != LABEL_IGNORE)))
    return np.array(ious)


def test_synthetic_arm_and_object_foreground(small_demo):
    """At 320x240 (the suite's size; the 640x480 targets are checked by scripts/bench_foreground.py)."""
    arm = np.concatenate([_foreground_iou(s) for s in small_demo.by_kind("arm")])
    held = np.concatenate([_foreground_iou(s) for s in small_demo.by_kind("object")])
    print(arm.mean(), held.mean())
    assert arm.mean() >= 0.93 and held.mean() >= 0.90


def test_felzenszwalb_variant_runs(small_demo):
    ious = _foreground_iou(small_demo.by_kind("arm")[0], config=ForegroundConfig(segmenter="felzenszwalb"))
    assert len(ious) == 4 and np.all((ious >= 0) & (ious <= 1))


@pytest.fixture(scope="module")
def med7_sweep(tmp_path_factory, shared_assets):
    from rslos3d.testing import write_med7_sweep

    return read_sweep(write_med7_sweep(shared_assets, tmp_path_factory.mktemp("med7")))


def test_real_med7_robot_iou_against_sam2(med7_sweep):
    """Real stereo depth (15-20 % missing, biased), a second unlabelled robot at the left edge."""
    ious = _foreground_iou(med7_sweep)
    assert ious.mean() >= 0.88 and ious.min() >= 0.80, ious


def test_real_med7_second_robot_is_not_labelled(med7_sweep):
    robot = RobotModel(med7_sweep.robot.urdf)
    volumes = link_volumes(robot)
    for frame in med7_sweep.frames:
        data = med7_sweep.load(frame)
        T = robot.forward_kinematics(robot.joint_vector(frame.joints))
        fg = segment_foreground(data.depth_m, T, robot.camera_pose(T, med7_sweep.camera), robot, volumes,
                                med7_sweep.camera, "lbr_link_ee", False)
        assert not fg.mask[:, :200].any()  # the other robot stands in the leftmost ~200 px
        assert set(fg.seeded_links) >= {"lbr_link_3", "lbr_link_5"}


def test_the_robot_rendered_link_by_link_is_the_posed_robot_rendered_whole(med7_sweep):
    """Each link cast in its own scene, built once, nearest hit kept (``render_robot``), against one scene of the
    posed robot per frame (``cast_robot`` over ``robot_scene``): the real Med7's poses, links hiding each other."""
    from rslos3d.robot_render import cast_robot, posed_vertices, render_robot, robot_mesh, robot_scene
    from rslos3d.transforms import inv_T

    robot = RobotModel(med7_sweep.robot.urdf)
    mesh, camera = robot_mesh(robot), med7_sweep.camera
    for frame in med7_sweep.frames:
        T_base_link = robot.forward_kinematics(robot.joint_vector(frame.joints))
        T_camera_base = inv_T(robot.camera_pose(T_base_link, camera))
        vertices = posed_vertices(mesh, {link: T_camera_base @ T_base_link[link] for link in mesh.links})
        whole = cast_robot(mesh, robot_scene(mesh, vertices), vertices, np.eye(4), camera)
        by_link = render_robot(mesh, T_base_link, inv_T(T_camera_base), camera)
        assert whole.mask.sum() > 10_000
        # Float rounding differs between the two frames' arithmetic: a ray grazing a triangle edge may flip.
        assert (whole.mask != by_link.mask).sum() <= 3
        both = whole.mask & by_link.mask
        assert (whole.link[both] != by_link.link[both]).sum() <= 3
        assert np.sum(np.abs(whole.depth_m[both] - by_link.depth_m[both]) > 1e-4) <= 3
        assert len(np.unique(by_link.link[by_link.mask])) >= 4


def _held_region_whole_frame(depth_m, camera, center, radius):
    """The held-object region computed over every pixel (the definition ``held_object_region`` must equal)."""
    from rslos3d.geometry import pixel_rays

    rays = pixel_rays(camera)
    points = rays * depth_m[..., None]
    inside = np.sum((points - center) ** 2, axis=-1) < radius ** 2
    cross = np.cross(rays, center.astype(np.float32))
    near_ray = np.sum(cross ** 2, axis=-1) < (radius ** 2) * np.sum(rays ** 2, axis=-1)
    return np.where(np.isfinite(depth_m), inside, near_ray & (center[2] > 0))


def test_held_object_region_in_its_box_equals_the_whole_frame_test():
    from rslos3d.foreground import held_object_region, sphere_roi

    camera = Camera(320, 240, np.array([[250.0, 0, 159.5], [0, 250.0, 119.5], [0, 0, 1]]))
    rng = np.random.default_rng(5)
    examined = 0
    for _ in range(60):
        depth = rng.uniform(0.3, 2.5, (240, 320)).astype(np.float32)
        depth[rng.uniform(size=depth.shape) < 0.2] = np.nan  # pixels without a reading use the ray test
        center = np.array([rng.uniform(-1.0, 1.0), rng.uniform(-0.8, 0.8), rng.uniform(-0.2, 2.0)])
        radius = float(rng.uniform(0.05, 0.4))
        expected = _held_region_whole_frame(depth, camera, center, radius)
        assert (held_object_region(depth, camera, center, radius) == expected).all()
        v0, v1, u0, u1 = sphere_roi(center, radius, camera)
        outside = np.ones(expected.shape, bool)
        outside[v0:v1, u0:u1] = False
        assert not expected[outside].any()
        examined += (v1 - v0) * (u1 - u0) < expected.size
    assert examined > 20  # most spheres examine only part of the frame


def test_candidate_mask_of_cylinders_reaching_behind_the_camera_equals_the_whole_frame_test():
    from rslos3d.foreground import _cylinder_roi, candidate_mask

    camera = Camera(160, 120, np.array([[120.0, 0, 79.5], [0, 120.0, 59.5], [0, 0, 1]]))
    rng = np.random.default_rng(8)
    config = ForegroundConfig(base_plane_margin_m=-10.0)  # no base plane: the cylinders alone decide
    T_camera_base = np.eye(4)
    bounded = 0
    for _ in range(40):
        depth = rng.uniform(0.4, 1.5, (120, 160)).astype(np.float32)
        points = back_project(depth, camera)
        a = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.4, 0.2)])  # behind or near
        b = a + np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.3, 1.0)])
        r = float(rng.uniform(0.03, 0.15))
        got = candidate_mask(points, T_camera_base, a[None], b[None], np.array([r]), camera, config)
        rel = points - a.astype(np.float32)
        ab = (b - a).astype(np.float32)
        t = (rel @ ab) / np.float32(ab @ ab)
        off = rel - t[..., None] * ab
        expected = (np.einsum("hwk,hwk->hw", off, off) <= np.float32(r * r)) & (t >= 0) & (t <= 1)
        assert (got == expected).all()
        v0, v1, u0, u1 = _cylinder_roi(a, b, r, camera, z_floor_m=float(depth.min()))
        bounded += (v1 - v0) * (u1 - u0) < 160 * 120
    assert bounded > 10  # cut at the nearest reading, most of these examine part of the frame only


def test_dilation_in_the_masks_box_is_the_whole_frames():
    """``dilate_mask`` works in the mask's box grown by the kernel: the very pixels of a whole-frame dilation, for
    masks at the image's edges and corners, several parts, none, and kernels wider than the image."""
    import cv2

    rng = np.random.default_rng(3)
    for _ in range(300):
        mask = random_box_mask(rng, (48, 80), 15, 25)
        kernel = scaled_kernel(int(rng.integers(1, 80)), 80 * int(rng.integers(1, 8)))
        whole = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)
        np.testing.assert_array_equal(dilate_mask(mask, kernel), whole)


def test_distances_in_the_masks_box_are_the_whole_frames():
    """``distance_px`` (to a mask, within a reach) and ``inside_distance_px`` (to a mask's outside) work in the mask's
    box: the whole-frame Euclidean transform's values (to float32 rounding), up to the reach, for masks at the
    image's edges and corners, several parts and none."""
    import cv2

    from rslos3d.refine import distance_px, inside_distance_px

    rng = np.random.default_rng(4)
    for _ in range(300):
        mask = random_box_mask(rng, (48, 80), 15, 25)
        reach = float(rng.uniform(0.5, 40))
        to_mask = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        ours = distance_px(mask, reach)
        near = to_mask <= reach
        if mask.any():
            np.testing.assert_allclose(ours[near], to_mask[near], atol=1e-4)  # float32 rounding of the square root
            assert np.all(ours[~near] > reach - 1e-4)
        else:
            assert np.all(np.isinf(ours))
        inside = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        np.testing.assert_allclose(inside_distance_px(mask), inside, atol=1e-4)
