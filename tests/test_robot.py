"""Robot model: FK against hand-computed transforms, URDF clean-up, visuals, meshes of real robots."""

from __future__ import annotations

import numpy as np
import pytest

from rslos3d.camera import Camera
from rslos3d.errors import InputError
from rslos3d.robot import RobotModel
from rslos3d.transforms import inv_T, rotation_about_axis
from rslos3d.urdf import clean_urdf, resolve_mesh_path


def test_two_link_fk_matches_hand_computation(two_link_urdf):
    robot = RobotModel(two_link_urdf)
    assert robot.joint_names == ("shoulder", "elbow")
    a, b = 0.7, -0.4
    T = robot.forward_kinematics(robot.joint_vector({"shoulder": a, "elbow": b}))
    Rz, Ry = rotation_about_axis([0, 0, 1], a), rotation_about_axis([0, 1, 0], b)
    # upper = Trans(0, 0, 0.5) Rz(a); lower = upper Trans(0.4, 0, 0) Ry(b); tip = lower Trans(0.3, 0, 0)
    upper_origin = np.array([0, 0, 0.5])
    lower_origin = upper_origin + Rz @ [0.4, 0, 0]
    tip_origin = lower_origin + Rz @ Ry @ [0.3, 0, 0]
    np.testing.assert_allclose(T["upper"][:3, 3], upper_origin, atol=1e-6)
    np.testing.assert_allclose(T["lower"][:3, :3], Rz @ Ry, atol=1e-6)
    np.testing.assert_allclose(T["tip"][:3, 3], tip_origin, atol=1e-6)
    assert T["tip"].dtype == np.float64


def test_batched_fk_equals_single(two_link_urdf):
    robot = RobotModel(two_link_urdf)
    q = np.array([[0.1, 0.2], [-1.0, 1.5], [2.0, -0.3]])
    batch = robot.forward_kinematics(q)["tip"]
    assert batch.shape == (3, 4, 4)
    for i in range(3):
        np.testing.assert_allclose(batch[i], robot.forward_kinematics(q[i])["tip"], atol=1e-12)


def test_camera_pose_through_mount_and_link_origins(two_link_urdf):
    robot = RobotModel(two_link_urdf)
    T_link_camera = np.eye(4)
    T_link_camera[:3, 3] = [0.0, 0.0, 0.1]
    camera = Camera(64, 48, np.array([[50.0, 0, 32], [0, 50, 24], [0, 0, 1]]), mount_link="tip",
                    T_link_camera=T_link_camera)
    T = robot.forward_kinematics(robot.joint_vector({"shoulder": 0.3}))
    T_base_camera = robot.camera_pose(T, camera)
    np.testing.assert_allclose(T_base_camera, T["tip"] @ T_link_camera)
    origins = robot.link_origins_camera(T, T_base_camera, ["tip", "base"])
    np.testing.assert_allclose(origins[0], [0, 0, -0.1], atol=1e-9)
    np.testing.assert_allclose(origins[1], (inv_T(T_base_camera) @ [0, 0, 0, 1])[:3], atol=1e-9)


def test_unknown_joint_name_is_an_error_naming_it(two_link_urdf):
    robot = RobotModel(two_link_urdf)
    with pytest.raises(InputError, match=r"sweep.json: field 'frames\[0\].joints.wrist'.*movable joint"):
        robot.joint_vector({"wrist": 1.0}, "sweep.json", "frames[0].joints")


def test_limits_and_violations(two_link_urdf):
    robot = RobotModel(two_link_urdf)
    np.testing.assert_allclose(robot.joint_lower, [-3, -2])
    assert robot.joints_outside_limits(np.array([0.0, 2.5])) == ["elbow"]


def test_transmission_with_reduction_is_stripped():
    text = ("<robot name='r'><link name='a'/><transmission "
            "name='t'><actuator><mechanicalReduction>5</mechanicalReduction></actuator></transmission></robot>")
    assert b"transmission" not in clean_urdf(text) and b"<link name='a'/>" in clean_urdf(text)


def test_every_visual_is_kept_posed(two_link_urdf):
    robot = RobotModel(two_link_urdf)
    assert [v.link for v in robot.visual_meshes] == ["upper", "lower", "lower"]
    posed = robot.posed_visual_meshes(robot.forward_kinematics(robot.joint_vector({})))
    sphere = posed[2][1]
    np.testing.assert_allclose(sphere.bounds.mean(axis=0), [0.7, 0, 0.5], atol=1e-3)
    box = posed[0][1]
    np.testing.assert_allclose(box.extents, [0.4, 0.05, 0.05], atol=1e-9)


def test_urdf_that_does_not_parse(tmp_path):
    path = tmp_path / "broken.urdf"
    path.write_text("<robot name='x'><link name='a'></robot>")
    with pytest.raises(InputError, match=r"broken.urdf: expected well-formed URDF XML, got mismatched tag"):
        RobotModel(path)


def test_urdf_missing_and_wrong_root(tmp_path):
    with pytest.raises(InputError, match=r"nothing.urdf: expected an existing URDF file"):
        RobotModel(tmp_path / "nothing.urdf")
    path = tmp_path / "sdf.urdf"
    path.write_text("<sdf><model/></sdf>")
    with pytest.raises(InputError, match=r"sdf.urdf: expected a <robot> root element, got <sdf>"):
        RobotModel(path)


def test_package_paths_resolve(tmp_path):
    mesh = tmp_path / "pkgs" / "my_robot" / "meshes" / "a.stl"
    mesh.parent.mkdir(parents=True)
    mesh.write_bytes(b"")
    urdf = tmp_path / "elsewhere" / "r.urdf"
    urdf.parent.mkdir()
    assert resolve_mesh_path("package://my_robot/meshes/a.stl", urdf, (tmp_path / "pkgs",)) == mesh.resolve()
    with pytest.raises(InputError, match=r"r.urdf: field 'mesh.filename'.*package://other/x.stl"):
        resolve_mesh_path("package://other/x.stl", urdf, (tmp_path / "pkgs",))


def test_panda_loads_with_all_meshes(shared_assets):
    robot = RobotModel(shared_assets / "robots/panda/panda.urdf")
    assert robot.joint_names[:7] == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert len(robot.visual_specs) == sum(1 for s in robot.visual_specs if s.mesh_path.is_file())
    meshes = robot.visual_meshes
    assert len({m.link for m in meshes}) == 11
    assert sum(len(m.mesh.faces) for m in meshes) > 50_000
    # Mimic: finger 2 follows finger 1.
    q = robot.joint_vector({"panda_finger_joint1": 0.03})
    assert q[robot.joint_names.index("panda_finger_joint2")] == pytest.approx(0.03)
    # The asset README: panda_hand at (0.088, 0, 0.926) m at zero configuration.
    np.testing.assert_allclose(robot.forward_kinematics(robot.joint_vector({}))["panda_hand"][:3, 3], [0.088, 0, 0.926],
                               atol=1e-3)


def test_med7_loads_dae_meshes(shared_assets):
    robot = RobotModel(shared_assets / "robots/lbr_med7/med7.urdf")
    assert robot.joint_names == tuple(f"lbr_A{i}" for i in range(1, 8))
    meshes = robot.visual_meshes
    assert len(meshes) >= 8
    T = robot.forward_kinematics(robot.joint_vector({}))
    top = max(mesh.bounds[1, 2] for _, mesh in robot.posed_visual_meshes(T))
    assert top == pytest.approx(1.266, abs=0.03)  # asset README: 1.266 m tall at zero config
