"""Fusion stage and cloud scores: a known sphere seen from known poses, too few views, the metrics themselves."""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d
import pytest
import trimesh

from rslos3d.camera import Camera
from rslos3d.clouds import observed_surface
from rslos3d.fusion import FusionConfig, View, fuse_views, pinhole_depth, usable_mask
from rslos3d.metrics import surface_scores
from rslos3d.transforms import inv_T, look_at

RADIUS_M = 0.05
CAMERA = Camera(320, 240, np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]))


def _sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=4, radius=RADIUS_M)


def _views(n: int, noise_m: float = 0.0, seed: int = 0) -> list[View]:
    """Ray-cast z-depth of a sphere at the gripper origin from ``n`` cameras on a circle 0.4 m away."""
    mesh = _sphere()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    rng = np.random.default_rng(seed)
    views = []
    for i, angle in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False)):
        eye = 0.4 * np.array([np.cos(angle), np.sin(angle), 0.3])
        T_gripper_camera = look_at(eye, np.zeros(3), np.array([0.0, 0.0, 1.0]))
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(CAMERA.K), o3d.core.Tensor(inv_T(T_gripper_camera)), CAMERA.width, CAMERA.height)
        depth = scene.cast_rays(rays)["t_hit"].numpy().astype(np.float32)
        hit = np.isfinite(depth)
        depth = np.where(hit, depth + rng.normal(0, noise_m, depth.shape) if noise_m else depth, 0).astype(np.float32)
        rgb = np.full((CAMERA.height, CAMERA.width, 3), 200, np.uint8)
        views.append(View(depth, rgb, hit, T_gripper_camera, CAMERA, f"s/{i:06d}"))
    return views


def test_views_of_a_known_sphere_fuse_onto_its_surface():
    fused, skipped = fuse_views(_views(8, noise_m=0.001))
    assert fused is not None and not skipped and len(fused.views) == 8
    for points in (fused.tsdf_points_m, fused.fused_points_m):
        radius = np.linalg.norm(points, axis=1)
        assert np.median(np.abs(radius - RADIUS_M)) < 0.001  # 1 mm noise per view, averaged
    assert (len(fused.mesh_faces) > 100
            and np.all(np.abs(np.linalg.norm(fused.mesh_vertices_m, axis=1) - RADIUS_M) < 0.004))
    mesh = _sphere()
    scores = surface_scores(fused.points_m, mesh.vertices, mesh.faces, (0.002, 0.005))
    assert scores["precision@5mm"] > 0.99 and scores["fscore@5mm"] > 0.8  # the poles are seen by no camera
    samples = np.asarray(mesh.sample(20_000, seed=3))
    observed = samples[observed_surface(samples, _views(8))]
    on_seen = surface_scores(fused.points_m, mesh.vertices, mesh.faces, (0.005,), surface_samples_m=observed)
    assert on_seen["recall@5mm"] > 0.98 and on_seen["recall@5mm"] > scores["recall@5mm"] and on_seen["chamfer_mm"] < 3


def test_too_few_usable_views_give_no_cloud_and_say_why():
    views = _views(4)
    views[1] = View(views[1].depth_m, views[1].rgb, np.zeros_like(views[1].mask), views[1].T_gripper_camera, CAMERA,
                    "s/1")
    views[2] = View(np.zeros_like(views[2].depth_m), views[2].rgb, views[2].mask, views[2].T_gripper_camera, CAMERA,
                    "s/2")
    fused, skipped = fuse_views(views)
    assert fused is None
    assert skipped[""] == "2 usable views (at least 3 needed)"
    assert skipped["s/1"].startswith("0 usable object pixels")


def test_depth_edges_and_out_of_range_readings_are_not_fused():
    view = _views(1)[0]
    config = FusionConfig()
    mask = usable_mask(view, config)
    assert mask.sum() > 0.8 * view.mask.sum()  # the sphere's rim is a depth edge: lost, the rest kept
    far = View(view.depth_m + config.depth_max_m, view.rgb, view.mask, view.T_gripper_camera, CAMERA)
    assert not usable_mask(far, config).any()


def test_distorted_depth_is_resampled_to_the_pinhole_image():
    distorted = Camera(CAMERA.width, CAMERA.height, CAMERA.K, np.array([-0.3, 0.1, 0, 0, 0]))
    depth = np.zeros((CAMERA.height, CAMERA.width), np.float32)
    depth[26:35, 286:295] = 0.7  # a patch around distorted pixel (290, 30)
    resampled, K = pinhole_depth(depth, distorted)
    assert np.array_equal(K, CAMERA.K) and resampled.shape == depth.shape
    assert set(np.unique(resampled)) == {0.0, np.float32(0.7)}  # nearest neighbour: readings are not blended
    u, v = cv2.undistortPoints(np.array([[[290.0, 30.0]]]), CAMERA.K, distorted.distortion, P=CAMERA.K)[0, 0]
    assert abs(u - 290) + abs(v - 30) > 5 and resampled[round(v), round(u)] == np.float32(0.7)
    assert pinhole_depth(depth, CAMERA)[0] is depth


def test_surface_scores_of_the_truth_and_of_a_grown_copy():
    mesh = _sphere()
    on_surface = np.asarray(mesh.sample(20_000, seed=1))
    exact = surface_scores(on_surface, mesh.vertices, mesh.faces, (0.005,))
    assert exact["precision@5mm"] == 1.0 and exact["recall@5mm"] > 0.99 and exact["chamfer_mm"] < 1.0
    shifted = surface_scores(on_surface * 1.2, mesh.vertices, mesh.faces, (0.005,))  # 1 cm off everywhere
    assert shifted["precision@5mm"] == 0.0 and shifted["chamfer_mm"] > 15
    half = surface_scores(on_surface[on_surface[:, 0] > 0], mesh.vertices, mesh.faces, (0.005,))
    assert half["precision@5mm"] == 1.0 and half["recall@5mm"] == pytest.approx(0.5, abs=0.05)
    assert surface_scores(np.zeros((0, 3)), mesh.vertices, mesh.faces)["points"] == 0


def test_one_view_observes_the_near_half_of_a_sphere():
    samples = np.asarray(_sphere().sample(20_000, seed=2))
    view = _views(1)[0]
    seen = observed_surface(samples, [view])
    camera_dir = view.T_gripper_camera[:3, 3] / np.linalg.norm(view.T_gripper_camera[:3, 3])
    facing = samples @ camera_dir > 0.2 * RADIUS_M
    assert seen[facing].mean() > 0.9 and not seen[samples @ camera_dir < 0].any()


def test_readings_on_the_robot_models_surface_are_not_object():
    view = _views(1)[0]
    config = FusionConfig()
    left = np.zeros_like(view.mask)
    left[:, : CAMERA.width // 2] = True
    # the model 5 mm behind: within the margin
    on_model = np.where(left, view.depth_m + 0.005, np.nan).astype(np.float32)
    kept = usable_mask(View(view.depth_m, view.rgb, view.mask, view.T_gripper_camera, CAMERA, robot_depth_m=on_model),
                       config)
    assert not (kept & left).any() and (kept & ~left).sum() == (usable_mask(view, config) & ~left).sum()
    behind = np.where(left, view.depth_m + 0.05, np.nan).astype(np.float32)  # the object held 5 cm before the fingers
    assert np.array_equal(usable_mask(View(view.depth_m, view.rgb, view.mask, view.T_gripper_camera, CAMERA,
                                           robot_depth_m=behind), config), usable_mask(view, config))


def test_a_full_voxel_block_grid_grows_instead_of_dropping_surface():
    views = _views(8)
    small, _ = fuse_views(views, FusionConfig(block_count=100))
    default, _ = fuse_views(views)
    assert len(small.points_m) == len(default.points_m) > 10_000
