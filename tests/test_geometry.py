"""Back-projection and projection: round trips, known values, Open3D conversion."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rslos3d.camera import Camera
from rslos3d.geometry import (
    back_project,
    depth_to_meters,
    in_image,
    meters_to_depth_raw,
    pixel_rays,
    project,
    to_open3d_pointcloud,
)


def test_plane_back_projects_to_its_distance(small_camera):
    depth = np.full((48, 64), 1.25, np.float32)
    points = back_project(depth, small_camera)
    assert points.shape == (48, 64, 3)
    np.testing.assert_allclose(points[..., 2], 1.25)
    # The principal point (31.5, 23.5) lies between pixels: the four around it are symmetric.
    np.testing.assert_allclose(points[23, 31, :2], [-0.5 * 1.25 / 50, -0.5 * 1.25 / 50], atol=1e-7)


def test_invalid_depth_becomes_nan(small_camera):
    depth = np.ones((48, 64), np.float32)
    depth[3, 4] = np.nan
    depth[5, 6] = 0.0
    points = back_project(depth, small_camera)
    assert np.isnan(points[3, 4]).all() and np.isnan(points[5, 6]).all()
    assert np.isfinite(points[0, 0]).all()


@pytest.mark.parametrize("distortion", [np.zeros(5), np.array([-0.12, 0.05, 0.001, -0.002, 0.0])])
def test_project_back_project_round_trip(small_camera, distortion):
    camera = Camera(64, 48, small_camera.K, distortion)
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.3, 5.0, (48, 64)).astype(np.float32)
    points = back_project(depth, camera).reshape(-1, 3)
    uv, z = project(points, camera)
    v, u = np.mgrid[0:48, 0:64]
    np.testing.assert_allclose(uv[:, 0], u.ravel(), atol=1e-3)
    np.testing.assert_allclose(uv[:, 1], v.ravel(), atol=1e-3)
    np.testing.assert_allclose(z, depth.ravel(), rtol=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    fx=st.floats(100, 2000), fy=st.floats(100, 2000), cx=st.floats(0, 640), cy=st.floats(0, 480),
    x=st.floats(-2, 2), y=st.floats(-2, 2), z=st.floats(0.1, 10),
)
def test_projection_inverts_back_projection_property(fx, fy, cx, cy, x, y, z):
    camera = Camera(640, 480, np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]))
    uv, depth = project(np.array([[x, y, z]]), camera)
    ray = np.array([(uv[0, 0] - cx) / fx, (uv[0, 1] - cy) / fy, 1.0])
    np.testing.assert_allclose(ray * depth[0], [x, y, z], rtol=1e-9, atol=1e-9)


def test_points_behind_the_camera_do_not_project(small_camera):
    uv, z = project(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]), small_camera)
    assert np.isnan(uv[0]).all() and z[0] == -1.0
    assert in_image(uv, small_camera).tolist() == [False, True]


def test_depth_units_convert_once_and_back():
    raw = np.array([[0, 1000, 65535]], np.uint16)
    depth_m = depth_to_meters(raw, 0.001)
    assert np.isnan(depth_m[0, 0]) and depth_m[0, 1] == pytest.approx(1.0)
    np.testing.assert_array_equal(meters_to_depth_raw(depth_m, 0.001), raw)
    assert meters_to_depth_raw(np.array([[70.0, -1.0]]), 0.001).tolist() == [[0, 0]]


def test_rays_have_unit_z(small_camera):
    assert np.allclose(pixel_rays(small_camera)[..., 2], 1.0)


def test_open3d_pointcloud_drops_invalid_points(small_camera):
    depth = np.ones((48, 64), np.float32)
    depth[:10] = np.nan
    colors = np.full((48, 64, 3), 255, np.uint8)
    cloud = to_open3d_pointcloud(back_project(depth, small_camera), colors)
    assert len(cloud.points) == 38 * 64
    assert np.allclose(np.asarray(cloud.colors), 1.0)
