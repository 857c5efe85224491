"""The robot's unmodelled hand, learned from its arm sweeps (``hand_model``): the solid hull, the candidates, the mesh
with the hand, and end to end a tool the URDF does not model kept out of the object labels."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import open3d as o3d
import pytest
import trimesh

from rslos3d.contract import LABEL_BACKGROUND, LABEL_OBJECT, LABEL_ROBOT
from rslos3d.hand_model import HandModelConfig, solid_hull, unmodelled_labels, with_hand
from rslos3d.imageio import read_label
from rslos3d.object_model import ObjectModel
from rslos3d.resources import DEMO_CAMERA, DEMO_ROBOT_URDF
from rslos3d.robot_render import RobotMesh


def test_the_solid_hull_closes_a_patchy_surface_and_covers_its_points():
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(4000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    surface = directions[directions[:, 2] < 0.6] * 0.03  # a 3 cm sphere seen from below: its cap is missing
    patchy = surface[rng.random(len(surface)) < 0.1]  # and sparse: a tenth of its readings
    hull = solid_hull(patchy, voxel_m=0.004, dilation_m=0.008)
    mesh = trimesh.Trimesh(hull.vertices_m, hull.triangles, process=False)
    assert mesh.is_watertight
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor.from_numpy(hull.vertices_m), o3d.core.Tensor.from_numpy(hull.triangles))
    inside = lambda points: scene.compute_occupancy(o3d.core.Tensor.from_numpy(  # noqa: E731
        np.asarray(points, np.float32))).numpy() > 0
    # The gaps between the sparse readings are closed: the surface is inside, wherever a reading lies within half the
    # dilation (at the open rim of the missing cap the nearest reading can be 7 mm away).
    from scipy.spatial import cKDTree

    covered = cKDTree(patchy).query(surface)[0] <= 0.004
    assert np.all(inside(surface[covered])) and inside(surface).mean() > 0.99
    assert np.abs(mesh.vertices).max() < 0.03 + 0.008 + 2 * 0.004  # no wider than the dilation (and a voxel)


def test_candidates_are_robot_readings_near_the_hand_the_urdf_does_not_explain():
    labels = np.array([[1, 1, 1, 0]], np.uint8)
    depth = np.array([[1.0, 1.0, np.nan, 1.0]], np.float32)
    urdf = np.array([[1.01, np.nan, np.nan, np.nan]], np.float32)
    near = np.array([[True, True, True, True]])
    out = unmodelled_labels(labels, depth, urdf, near, HandModelConfig(modelled_margin_m=0.02))
    # explained by the URDF: robot; unexplained: a candidate; no reading: robot; background stays background.
    assert out.tolist() == [[LABEL_ROBOT, LABEL_OBJECT, LABEL_ROBOT, LABEL_BACKGROUND]]
    far = unmodelled_labels(labels, depth, urdf, np.zeros_like(near))
    assert not (far == LABEL_OBJECT).any()


def test_the_hand_is_appended_to_the_robot_mesh_under_the_gripper_link():
    mesh = RobotMesh(("base", "upper"), np.zeros((3, 3), np.float32), np.array([0, 1, 1], np.int32),
                     np.array([[0, 1, 2]], np.uint32))
    hand = ObjectModel(np.ones((3, 3), np.float32), np.array([[0, 1, 2]], np.uint32), ())
    joined = with_hand(mesh, hand, "tip")
    assert joined.links == ("base", "upper", "tip")
    assert joined.vertex_link.tolist() == [0, 1, 1, 2, 2, 2]
    assert joined.triangles.tolist() == [[0, 1, 2], [3, 4, 5]]
    assert with_hand(mesh, hand, "upper").vertex_link.tolist() == [0, 1, 1, 1, 1, 1]


TOOL = ('  <joint name="camera_bracket_joint" type="fixed"><parent link="hand_palm_link"/>'
        '<child link="camera_bracket"/><origin xyz="0.05 0 0.02"/></joint>\n'
        '  <link name="camera_bracket"><visual><geometry><box size="0.04 0.05 0.06"/></geometry>'
        '<material name="dark"/></visual></link>\n</robot>')


@pytest.fixture(scope="module")
def unmodelled_tool(tmp_path_factory):
    """A demo-robot dataset rendered with a 4 x 5 x 6 cm bracket on the palm, its sweeps pointing at the URDF
    without it (what a real robot with a tool the URDF lacks looks like)."""
    from rslos3d.synth.__main__ import main as synth_main

    root = tmp_path_factory.mktemp("tool")
    robot_dir = root / "robot_with_tool"
    shutil.copytree(DEMO_ROBOT_URDF.parent, robot_dir)
    (robot_dir / "robot.urdf").write_text(re.sub(r"</robot>\s*$", TOOL, DEMO_ROBOT_URDF.read_text()))
    data = root / "data"
    assert synth_main(["--out", str(data), "--robot", str(robot_dir / "robot.urdf"), "--profile",
                       str(DEMO_ROBOT_URDF.parent / "synth_profile.json"), "--camera",
                       str(DEMO_CAMERA), "--objects", "brick",
                       "--frames", "6", "--size", "320x240", "--arm-sweeps", "1", "--background-frames", "1",
                       "--seed", "3"]) == 0
    for sweep_json in (data / "sweeps").glob("*/sweep.json"):
        sweep = json.loads(sweep_json.read_text())
        sweep["robot"]["urdf"] = str(DEMO_ROBOT_URDF)
        sweep_json.write_text(json.dumps(sweep))
    return data


def _tool_pixels_called_object(out, data) -> float:
    """Share of the bracket's visible pixels (gt robot, and not on the URDF's render) the labels call object."""
    from rslos3d.robot import RobotModel
    from rslos3d.robot_render import render_robot, robot_mesh
    from rslos3d.sweep import read_sweep

    sweep = read_sweep(data / "sweeps" / "object_brick")
    robot = RobotModel(DEMO_ROBOT_URDF)
    mesh = robot_mesh(robot)
    hits = total = 0
    for frame in sweep.frames:
        T_base_link = robot.forward_kinematics(robot.joint_vector(frame.joints))
        urdf = render_robot(mesh, T_base_link, robot.camera_pose(T_base_link, sweep.camera), sweep.camera).mask
        tool = (sweep.load_gt(frame) == LABEL_ROBOT) & ~urdf
        labels = read_label(out / "labels" / "object_brick" / f"{frame.id}.png")
        hits += int((tool & (labels == LABEL_OBJECT)).sum())
        total += int(tool.sum())
    assert total > 200  # the bracket is in view
    return hits / total


def test_a_tool_the_urdf_lacks_is_learned_from_the_arm_sweep_and_not_labelled_object(unmodelled_tool, tmp_path):
    from rslos3d.collect import main as collect_main

    data = unmodelled_tool
    assert collect_main([str(data), "--out", str(tmp_path / "hand"), "--arm-mask", "model"]) == 0
    assert collect_main([str(data), "--out", str(tmp_path / "urdf"), "--arm-mask", "model", "--no-hand-model"]) == 0
    report = json.loads((tmp_path / "hand" / "report.json").read_text())
    (entry,) = report["hand"].values()
    assert entry["path"] and entry["views"] >= 3
    hand = trimesh.load(tmp_path / "hand" / entry["path"], process=False)
    # The bracket spans x 3-7 cm, z -1 to 5 cm of the palm; the hull covers it (and a few mm more).
    low, high = hand.vertices.min(axis=0), hand.vertices.max(axis=0)
    assert low[0] < 0.04 and 0.065 < high[0] < 0.085 and high[2] > 0.035
    assert "unmodelled hand" in (tmp_path / "hand" / "report.md").read_text()
    assert json.loads((tmp_path / "urdf" / "report.json").read_text())["hand"] is None
    with_hand_share = _tool_pixels_called_object(tmp_path / "hand", data)
    without = _tool_pixels_called_object(tmp_path / "urdf", data)
    assert without > 0.3 and with_hand_share < without / 3


def test_synthetic_robots_whose_urdf_is_exact_learn_no_hand(tiny_dataset, tmp_path):
    from rslos3d.collect import main as collect_main

    assert collect_main([str(tiny_dataset(3)), "--out", str(tmp_path / "out"), "--arm-mask", "model"]) == 0
    (entry,) = json.loads((tmp_path / "out" / "report.json").read_text())["hand"].values()
    assert entry["path"] is None and "views" in entry
